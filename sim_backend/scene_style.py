"""How a cable and its cell look to the simulated camera: the variety of a real line.

`SceneStyle.classic()` is the look the renderer always had (round cut ends, no bare
conductor, the nominal fixture and gripper). `SceneStyle.random(seed)` draws one line's
worth of variety from a seed:

- cut ends flat, angled (±15–35°) or round, wire by wire;
- bare conductor (copper, or tinned) beyond the insulation, 0 to `copper_max_m`;
- the cable's wire diameter (±12 %) and each insulation batch's colour shift;
- a fixture whose plate and grooves are darker than black insulation;
- the gripper's metal: bright polished jaws, dark anodised ones, or both;
- soft shadows and a stronger specular highlight;
- a label, and a neighbouring cable's wire, entering the view from an edge.

Lens distortion is the camera's (`camera.distortion` in the config), not the scene's:
the renderer draws through the configured lens, and `cellctl bench vision` varies it.

Whatever the style, the ground truth of a tip is the end of its insulation on the
wire's centre line: the world's wire tip.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CUTS = ("round", "flat", "angled")

# BGR, as drawn before exposure
FIXTURE_CLASSIC = ((38, 38, 42), (18, 18, 20))   # plate, groove slots
FIXTURE_DARK = ((17, 17, 18), (9, 9, 10))         # both darker than black insulation
COPPER_BGR = (62, 118, 192)
TINNED_BGR = (178, 180, 182)
JAWS = {"classic": (60, 62, 66), "bright": (214, 218, 222), "dark": (22, 22, 24)}
BODY = {"classic": (150, 152, 155), "bright": (206, 208, 210), "dark": (70, 71, 73)}


@dataclass(frozen=True)
class Distractor:
    """Something that is not our cable's wire, entering the view from an image edge:
    a label (`kind` "label": a paper rectangle with printed lines) or a neighbouring
    cable's wire ("wire": a bent tube of `bgr` with its own cut end)."""

    kind: str
    points_px: tuple[tuple[float, float], ...]   # label: 4 corners; wire: centre line
    bgr: tuple[int, int, int]
    width_px: float = 0.0


@dataclass(frozen=True)
class SceneStyle:
    cuts: tuple[str, ...] = ()                 # per wire; empty: all round
    cut_angles_rad: tuple[float, ...] = ()     # per wire, for "angled"
    copper_m: tuple[float, ...] = ()           # bare conductor beyond the insulation
    copper_bgr: tuple[int, int, int] = COPPER_BGR
    diameter_scale: float = 1.0
    batch_bgr_shift: tuple[tuple[int, int, int], ...] = ()
    fixture: tuple[tuple[int, int, int], tuple[int, int, int]] = FIXTURE_CLASSIC
    jaws_bgr: tuple[int, int, int] = JAWS["classic"]
    body_bgr: tuple[int, int, int] = BODY["classic"]
    shadow: float = 0.0                        # darkening under the soft shadows, 0–1
    highlight: float = 0.6                     # the specular stripe's strength
    distractors: tuple[Distractor, ...] = field(default_factory=tuple)

    @classmethod
    def classic(cls) -> SceneStyle:
        return cls()

    def cut(self, i: int) -> tuple[str, float]:
        if i >= len(self.cuts):
            return "round", 0.0
        return self.cuts[i], self.cut_angles_rad[i]

    def copper(self, i: int) -> float:
        return self.copper_m[i] if i < len(self.copper_m) else 0.0

    def insulation_bgr(self, i: int, nominal) -> tuple[int, int, int]:
        if i >= len(self.batch_bgr_shift):
            return tuple(nominal)
        return tuple(int(np.clip(c + d, 0, 255)) for c, d in
                     zip(nominal, self.batch_bgr_shift[i], strict=True))

    @property
    def names(self) -> dict:
        """What this style shows, for reports (`cellctl bench vision`)."""
        return {"cuts": sorted(set(self.cuts)) or ["round"],
                "copper": any(c > 0 for c in self.copper_m),
                "dark_fixture": self.fixture == FIXTURE_DARK,
                "jaws": next((k for k, v in JAWS.items() if v == self.jaws_bgr), "custom"),
                "distractors": sorted({d.kind for d in self.distractors})}

    @classmethod
    def random(cls, seed: int, n_wires: int, wire_colors_bgr, size_px=(1280, 1024),
               copper_max_m: float = 0.0015, keep_clear_px=None) -> SceneStyle:
        """One line's variety for cable `seed`. `keep_clear_px` ((x0, y0, x1, y1)):
        the work area a label may not cover (the cable, its wires and the grooves:
        a label over them hides what the cell needs, which is a stop, not a scene)."""
        rng = np.random.default_rng([seed, 0x571E])
        cuts = tuple(str(rng.choice(CUTS)) for _ in range(n_wires))
        angles = tuple(float(rng.choice([-1, 1]) * rng.uniform(0.26, 0.61))
                       for _ in range(n_wires))
        copper = tuple(float(rng.uniform(0.0, copper_max_m)) if rng.random() < 0.6 else 0.0
                       for _ in range(n_wires))
        # a batch moves a colour by a few per cent of its level, darks by a few counts:
        # within what one teach-in covers (a batch beyond it is taught anew)
        shifts = tuple(tuple(round(rng.uniform(-1, 1) * (2 + 0.04 * c)) for c in bgr)
                       for bgr in wire_colors_bgr)
        jaws, body = {0: ("bright", "dark"), 1: ("dark", "bright"), 2: ("bright", "bright"),
                      3: ("classic", "classic")}[int(rng.integers(0, 4))]
        w, h = size_px
        distractors = []
        if rng.random() < 0.7:
            distractors.append(_label(rng, w, h, keep_clear_px))
        if rng.random() < 0.7:
            distractors.append(_neighbour_wire(rng, w, h, wire_colors_bgr))
        return cls(cuts=cuts, cut_angles_rad=angles, copper_m=copper,
                   copper_bgr=COPPER_BGR if rng.random() < 0.6 else TINNED_BGR,
                   diameter_scale=float(rng.uniform(0.88, 1.12)), batch_bgr_shift=shifts,
                   fixture=FIXTURE_DARK if rng.random() < 0.5 else FIXTURE_CLASSIC,
                   jaws_bgr=JAWS[jaws], body_bgr=BODY[body],
                   shadow=float(rng.uniform(0.12, 0.3)) if rng.random() < 0.7 else 0.0,
                   highlight=float(rng.uniform(0.5, 0.95)), distractors=tuple(distractors))


def _label(rng: np.random.Generator, w: int, h: int, keep_clear) -> Distractor:
    """A paper label coming in from the top or bottom edge, clear of the work area."""
    lw, lh = rng.uniform(140, 260), rng.uniform(70, 120)
    top = rng.random() < 0.5
    for _ in range(50):
        cx = rng.uniform(0.1 * w, 0.95 * w)
        cy = rng.uniform(-0.3 * lh, 0.4 * lh) if top else h - rng.uniform(-0.3 * lh, 0.4 * lh)
        if keep_clear is None:
            break
        x0, y0, x1, y1 = keep_clear
        if cx + lw < x0 or cx - lw > x1 or cy + lw < y0 or cy - lw > y1:
            break
    a = rng.uniform(-0.4, 0.4)
    c, s = np.cos(a), np.sin(a)
    corners = [(cx + c * dx - s * dy, cy + s * dx + c * dy)
               for dx, dy in ((-lw / 2, -lh / 2), (lw / 2, -lh / 2), (lw / 2, lh / 2),
                              (-lw / 2, lh / 2))]
    paper = tuple(int(v) for v in rng.uniform([214, 222, 226], [240, 244, 246]))
    return Distractor("label", tuple(corners), paper)


def _neighbour_wire(rng: np.random.Generator, w: int, h: int, colors) -> Distractor:
    """A wire of one of our colours from a neighbouring cable, entering from the right
    or the top/bottom edge of the view, bent, with its own cut end in view."""
    side = int(rng.integers(0, 3))
    if side == 0:
        start, heading = np.array([w + 10.0, rng.uniform(0.15, 0.85) * h]), np.pi
    elif side == 1:
        start, heading = np.array([rng.uniform(0.45, 0.95) * w, -10.0]), np.pi / 2
    else:
        start, heading = np.array([rng.uniform(0.45, 0.95) * w, h + 10.0]), -np.pi / 2
    heading += rng.uniform(-0.5, 0.5)
    length = rng.uniform(150, 380)
    n = 12
    bend = rng.uniform(-0.08, 0.08)
    pts = [start]
    for _ in range(n):
        heading += bend
        pts.append(pts[-1] + length / n * np.array([np.cos(heading), np.sin(heading)]))
    bgr = tuple(int(v) for v in colors[int(rng.integers(0, len(colors)))])
    return Distractor("wire", tuple((float(x), float(y)) for x, y in pts), bgr)


def for_cable(cfg, recipe, seed: int) -> SceneStyle:
    """The varied scene of cable `seed` of `recipe`: its labels kept off the sheath,
    the wires' reach and the grooves (a label over them is a stop, not a scene to
    read). One construction site for `bench vision`, `cellctl sim random` and the
    simulated service with `sim.scenes: varied`."""
    grooves = np.array([w.groove_px for w in recipe.wires])
    clear = (0.0, float(grooves[:, 1].min()) - 420.0, float(grooves[:, 0].max()) + 150.0,
             float(grooves[:, 1].max()) + 320.0)
    return SceneStyle.random(seed, len(recipe.wires),
                             [tuple(w.display_rgb or (128, 128, 128))[::-1]
                              for w in recipe.wires],
                             size_px=(cfg.camera.width_px, cfg.camera.height_px),
                             keep_clear_px=clear)
