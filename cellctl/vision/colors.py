"""Taught wire colours in a lighting-normalised CIE-Lab space.

Every frame is first normalised by the table, the dominant background: each channel
is scaled so that the table's median comes out neutral grey at `REF_GREY`. That
removes exposure (±30 %) and white-balance shifts at once; what remains is compared
in CIE-Lab (OpenCV's 8-bit Lab: L 0–255, a and b offset by 128) against each
colour's taught centre with a per-axis tolerance (a box, so OpenCV's inRange does
the work). A new insulation batch is taught (`cellctl vision teach`), not coded.

Raw sensor data is linear in light, so Lab is computed from *linear* BGR
(COLOR_LBGR2Lab): the sRGB variant would linearise once more and crush the darks,
where the black wire, the dark fixture and its slots lie a few levels apart.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from cellctl.config import Recipe
from cellctl.errors import CellctlError

REF_GREY = 90.0  # low enough that a white wire on the table keeps headroom below 255
SHEATH = "sheath"
_MIN_TOL = np.array([10.0, 7.0, 7.0])   # L, a, b: noise and shading of a shiny tube
# A binned channel at or above CLIP_DN is at the sensor's limit, and its true value is
# lost: on a white wire lit brighter in one channel than the table (a white-balance
# shift with more exposure) that channel clips while the table's does not, and the
# normalisation pulls it down, tinting the white towards the colour a saturated pixel
# takes in this frame (bench vision, lighting 4: white not found on 7 of 40 cables).
CLIP_DN = 250


@dataclass
class ColorRef:
    name: str
    lab: np.ndarray      # (3,) centre, OpenCV 8-bit Lab of the normalised image
    tol: np.ndarray      # (3,) half-widths of the accepted box

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lo = self.lab - self.tol
        hi = self.lab + self.tol
        if self.is_white:
            # brighter only makes a white wire whiter (and a saturated sensor clips it)
            hi[0] = 255.0
            lo[0] = self.lab[0] - max(self.tol[0], 40.0)
        return (np.clip(lo, 0, 255).astype(np.uint8), np.clip(hi, 0, 255).astype(np.uint8))

    @property
    def is_white(self) -> bool:
        return self.name == "white" or self.name.startswith("white-")

    def clipped_bounds(self, saturated_lab: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The box for this colour's pixels that have a clipped channel, given the
        colour (normalised Lab) that a pixel saturated in every channel takes in this
        frame: for a white, its own box stretched in a and b to take that colour in
        too; None for any other colour (a clipped highlight on it is not the wire's
        colour). Not a wider box all round: a green tube's clipped highlight lies just
        outside white's box on the green side (lighting 2, +30 % exposure)."""
        if not self.is_white:
            return None
        lo, hi = self.bounds()
        sat = np.asarray(saturated_lab, float)
        lo[1:] = np.clip(np.minimum(lo[1:], sat[1:] - self.tol[1:]), 0, 255)
        hi[1:] = np.clip(np.maximum(hi[1:], sat[1:] + self.tol[1:]), 0, 255)
        return lo, hi


class ColorTableError(CellctlError, ValueError):
    pass


class ColorTable:
    def __init__(self, recipe: str, wires: list[ColorRef], sheath: ColorRef,
                 table_bgr: np.ndarray | None = None):
        self.recipe = recipe
        self.wires = wires
        self.sheath = sheath
        self.table_bgr = table_bgr  # the table colour at teach time (information only)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.wires]

    # ---- construction -----------------------------------------------------------
    @classmethod
    def from_recipe(cls, recipe: Recipe, sheath_rgb=(72, 72, 70),
                    table_bgr=(112, 118, 122)) -> ColorTable:
        """Nominal colours from the recipe's display_rgb, seen on the nominal table.
        Good enough for the simulated cell; a real line teaches its own."""
        table = np.array(table_bgr, float)
        refs = []
        for w in recipe.wires:
            rgb = w.display_rgb or (128, 128, 128)
            refs.append(ColorRef(w.color, lab_of_bgr(np.array(rgb[::-1], float), table),
                                 _default_tol(w.color)))
        sheath = ColorRef(SHEATH, lab_of_bgr(np.array(sheath_rgb[::-1], float), table),
                          np.array([14.0, 6.0, 6.0]))
        return cls(recipe.name, refs, sheath, table)

    @classmethod
    def teach(cls, lab_half: np.ndarray, recipe: Recipe, points: dict[str, tuple[float, float]],
              patch_px: int = 1) -> ColorTable:
        """Colours sampled around operator-clicked points (full-resolution x, y) of a
        frame as the detector sees it (`WireDetector.lab_image`: binned, normalised
        Lab). `points` maps colour names (recipe colours, optionally 'sheath')."""
        unknown = set(points) - set(recipe.colors) - {SHEATH}
        if unknown:
            raise ColorTableError(f"--at names colours not in recipe {recipe.name}: "
                                  f"{sorted(unknown)} (recipe: {', '.join(recipe.colors)})")
        missing = [c for c in recipe.colors if c not in points]
        if missing:
            raise ColorTableError(f"no point given for {', '.join(missing)}: teach every "
                                  f"wire colour of recipe {recipe.name}")
        lab = lab_half
        base = cls.from_recipe(recipe)
        refs = []
        h, w = 2 * lab.shape[0], 2 * lab.shape[1]
        for name in [*recipe.colors, SHEATH]:
            if name not in points:
                refs.append(base.sheath)
                continue
            x, y = points[name]
            if not (0 <= x < w and 0 <= y < h):
                raise ColorTableError(f"point for {name} ({x}, {y}) is outside the "
                                      f"{w}x{h} image")
            xi, yi = round((x - 0.5) / 2), round((y - 0.5) / 2)
            patch = lab[max(0, yi - patch_px): yi + patch_px + 1,
                        max(0, xi - patch_px): xi + patch_px + 1].reshape(-1, 3).astype(float)
            # median and MAD: the tube's specular highlight and the sample's edges are a
            # minority of the patch and must not widen the colour's box
            centre = np.median(patch, axis=0)
            spread = 3.0 * 1.4826 * np.median(np.abs(patch - centre), axis=0)
            d = _default_tol(name)
            refs.append(ColorRef(name, centre, np.clip(spread, d, 1.5 * d)))
        return cls(recipe.name, refs[:-1], refs[-1], None)

    # ---- files --------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        doc = {"schema": 1, "recipe": self.recipe, "space": "normalised OpenCV Lab (8-bit)",
               "table_bgr": None if self.table_bgr is None else
               [round(float(v), 1) for v in self.table_bgr],
               "colors": {c.name: {"lab": [round(float(v), 2) for v in c.lab],
                                   "tol": [round(float(v), 2) for v in c.tol]}
                          for c in [*self.wires, self.sheath]}}
        Path(path).write_text(yaml.safe_dump(doc, sort_keys=False))

    @classmethod
    def load(cls, path: str | Path, recipe: Recipe) -> ColorTable:
        p = Path(path)
        try:
            doc = yaml.safe_load(p.read_text())
        except (OSError, yaml.YAMLError) as e:
            raise ColorTableError(f"{p}: cannot read colour file: {e}") from None
        if not isinstance(doc, dict) or "colors" not in doc:
            raise ColorTableError(f"{p}: not a colour file (no 'colors' mapping)")
        colors = doc["colors"]
        missing = [c for c in recipe.colors if c not in colors]
        if missing:
            raise ColorTableError(f"{p}: no taught colour for {', '.join(missing)} "
                                  f"(recipe {recipe.name})")
        base = cls.from_recipe(recipe)

        def ref(name):
            try:
                c = colors[name]
                lab, tol = np.array(c["lab"], float), np.array(c["tol"], float)
                if lab.shape != (3,) or tol.shape != (3,) or np.any(tol <= 0):
                    raise ValueError
            except (KeyError, TypeError, ValueError):
                raise ColorTableError(f"{p}: colors.{name} needs lab: [L, a, b] and "
                                      f"tol: [>0, >0, >0]") from None
            return ColorRef(name, lab, tol)

        sheath = ref(SHEATH) if SHEATH in colors else base.sheath
        return cls(recipe.name, [ref(c) for c in recipe.colors], sheath)


def _default_tol(name: str) -> np.ndarray:
    # Achromatic colours are told apart by lightness, chromatic ones by a and b. Black
    # needs a tight band: the dark fixture lies just above it and its slots just below.
    if name == "black":
        return np.array([4.5, 5.0, 5.0])
    if name == "white":
        # told from the table by lightness; a clipped channel tints it, so a and b
        # get more room
        return np.array([16.0, 10.0, 10.0])
    if name in ("grey", "gray", SHEATH):
        return np.array([16.0, 6.0, 6.0])
    if name.startswith("white-"):
        return np.array([14.0, 7.0, 7.0])
    return np.array([26.0, 14.0, 14.0])


def background_bgr(bgr: np.ndarray) -> np.ndarray:
    """The table's colour: the median of a coarse grid over the image."""
    s = bgr[:: max(1, bgr.shape[0] // 48), :: max(1, bgr.shape[1] // 48)].reshape(-1, 3)
    return np.median(s, axis=0).astype(float)


def normalise_lut(table_bgr: np.ndarray) -> list[np.ndarray]:
    """Per-channel lookup tables that make the table neutral grey at REF_GREY."""
    luts = []
    for c in range(3):
        g = REF_GREY / max(1.0, float(table_bgr[c]))
        luts.append(np.clip(np.arange(256) * g, 0, 255).astype(np.uint8))
    return luts


def lab_of_bgr(bgr, table_bgr) -> np.ndarray:
    px = np.array(bgr, float).reshape(1, 1, 3)
    g = REF_GREY / np.maximum(1.0, np.asarray(table_bgr, float))
    norm = np.clip(px * g, 0, 255).astype(np.uint8)
    return cv2.cvtColor(norm, cv2.COLOR_BGR2Lab).reshape(3).astype(float)
