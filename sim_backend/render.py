"""The simulated camera: the world through the configured pinhole camera, as a
colour Basler camera delivers it (BayerBG8 raw by default), 1280×1024 at 60 fps.

What is drawn: the table (with a lighting gradient), the dark groove fixture and its
slots, the cable sheath, each wire as a shaded tube with its cut end and any bare
conductor (sim_backend.tube), and the gripper seen from above, occluding what lies
under it; in the scene's style (sim_backend.scene_style: cut shapes, fixture and
gripper materials, shadows, labels and a neighbour's wire), through the configured
lens (camera.distortion). Then exposure and white balance, optical blur, sensor
noise, the Bayer mosaic.
Deterministic for a seed. Ground truth (tips, their visibility, the tool point)
rides beside every frame.

Speed: render only what changed. The static scene is rendered once. The first frame
draws the box around the wires and the gripper over it; each later frame redraws only
the box around what moved since the frame before — the points of a wire's centre line
that moved (by 1/16 px, OpenCV's drawing resolution), the gripper if it moved or its
jaws changed — with its shadows, the anti-aliasing and the optical blur's reach, into
the noise-free raw frame kept from the last frame; then that frame's sensor noise is
added. Inside a box every wire and the gripper are drawn again (clipped to it), in
their order, so what covers what is as in a whole redraw; in the closed loop one
wire moves at a time, and the box is about a fifth of the whole scene's (median).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from cellctl.config import CellConfig, Recipe
from cellctl.vision.threads import opencv_on_calling_thread
from drivers.base import Frame
from sim_backend.scene_style import SceneStyle
from sim_backend.tube import draw_tube, end_direction

# GenICam Bayer name → (row, col) offsets of B, G1, G2, R in the 2×2 cell
BAYER_CELLS = {
    "BayerBG8": {"B": (0, 0), "G1": (0, 1), "G2": (1, 0), "R": (1, 1)},
    "BayerRG8": {"R": (0, 0), "G1": (0, 1), "G2": (1, 0), "B": (1, 1)},
    "BayerGB8": {"G1": (0, 0), "B": (0, 1), "R": (1, 0), "G2": (1, 1)},
    "BayerGR8": {"G1": (0, 0), "R": (0, 1), "B": (1, 0), "G2": (1, 1)},
}


def mosaic(bgr: np.ndarray, pattern: str, out: np.ndarray | None = None,
           origin: tuple[int, int] = (0, 0)) -> np.ndarray:
    """Sample a BGR image into a single-channel Bayer raw frame of `pattern`.

    `origin` is the (row, col) of bgr[0, 0] in the full frame, so that an ROI keeps
    the full frame's colour phase."""
    h, w = bgr.shape[:2]
    if out is None:
        out = np.empty((h, w), np.uint8)
    r0, c0 = origin
    ch = {"B": 0, "G1": 1, "G2": 1, "R": 2}
    for name, (dr, dc) in BAYER_CELLS[pattern].items():
        rr = (dr - r0) % 2
        cc = (dc - c0) % 2
        out[rr::2, cc::2] = bgr[rr::2, cc::2, ch[name]]
    return out


@dataclass
class Lighting:
    """Exposure and colour of the light: the knobs the vision must be robust to."""

    gain: float = 1.0                       # ±30 % in the tests
    white_balance: tuple[float, float, float] = (1.0, 1.0, 1.0)   # B, G, R gains
    noise_dn: float = 2.0                   # σ of the sensor noise, digital numbers
    blur_px: float = 0.8                    # σ of the optical blur
    table_bgr: tuple[int, int, int] = (112, 118, 122)


@dataclass(frozen=True)
class FrameTruth:
    """What the renderer knows of a frame besides its picture (`Frame.truth`)."""

    tips_px: np.ndarray        # (N, 2)
    visible: np.ndarray        # (N,) tip not under the gripper
    covered: np.ndarray        # (N,) tip under a wire drawn later
    tool_px: np.ndarray        # (2,)


SHADOW_SIGMA_PX = 3.0     # the soft shadows' blur


@dataclass(frozen=True)
class _Drawn:
    """What the kept frame shows, at OpenCV's drawing resolution (1/16 px): each wire's
    centre line, the tool point, and whether the jaws were shut. It changes only with
    a redraw, so a wire creeping by less than 1/32 px a frame is redrawn once its
    creep adds up. (What is derived from the centre line — the stripe, the rim's
    trimmed end — can round to another 1/16 px step without the centre line doing
    so: a kept edge pixel may then differ from a whole redraw by a few DN, under the
    sensor's noise.)"""

    wires: list
    tool: np.ndarray
    closed: bool


def _reaches(line: np.ndarray, margin: float, box) -> bool:
    """Whether anything drawn within `margin` px of the polyline may fall in the box
    (c0, r0, c1, r1): its points' bounds grown by the margin overlap the box."""
    c0, r0, c1, r1 = box
    lo, hi = line.min(axis=0) - margin, line.max(axis=0) + margin
    return bool(lo[0] < c1 and hi[0] > c0 and lo[1] < r1 and hi[1] > r0)


def _fixed16(px: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(px, float) * 16).astype(np.int64)


_NOISE_BANKS: dict[tuple, list] = {}


def _noise_bank(shape: tuple, noise_dn: float) -> list:
    """Six noise fields, one chosen at random per frame, each kept as its positive and
    negative parts so that OpenCV's saturating add/subtract apply it (Gaussian noise for
    a whole frame each time would cost more than the rest of the frame). Drawn once per
    process from a fixed seed and shared by every cable's renderer: building them took
    most of the ~160 ms a new cable's scene cost between two cables."""
    key = (shape, round(noise_dn, 6))
    bank = _NOISE_BANKS.get(key)
    if bank is None:
        rng = np.random.default_rng([0x5EED, int(noise_dn * 1000)])
        bank = []
        for _ in range(6 if noise_dn > 0 else 0):
            z = np.clip(np.round(rng.normal(0, noise_dn, shape)), -40, 40)
            bank.append((np.maximum(z, 0).astype(np.uint8), np.maximum(-z, 0).astype(np.uint8)))
        _NOISE_BANKS[key] = bank
    return bank


class CameraRenderer:
    GRIPPER_RADIUS_M = 0.0022     # jaws + quill as seen from above
    JAW_HALF_M = (0.0018, 0.0006)
    SHADOW_OFFSET_PX = (np.array([6.0, 8.0]), np.array([16.0, 21.0]))  # wires, gripper

    def __init__(self, cfg: CellConfig, recipe: Recipe, layout, seed: int = 0,
                 lighting: Lighting | None = None, style: SceneStyle | None = None):
        opencv_on_calling_thread()
        self.cfg = cfg
        self.cam_cfg = cfg.camera
        self.w, self.h = cfg.camera.width_px, cfg.camera.height_px
        self.pattern = cfg.camera.pixel_format
        self.layout = layout
        self.recipe = recipe
        self.rng = np.random.default_rng([seed, 0x1AB5])
        from cellctl.model.camera import PinholeCamera
        from cellctl.vision.lens import LensModel

        self.camera = PinholeCamera.from_config(cfg.camera)
        self.lens = LensModel.from_config(cfg.camera)   # None: a distortion-free lens
        self.style = style or SceneStyle.classic()
        self.px_per_m = self.camera.px_per_m(layout.z_m)
        self.wire_px = max(3.0, 2 * cfg.sim.wire.radius_m * self.px_per_m
                           * self.style.diameter_scale)
        self.colors = [self.style.insulation_bgr(i, (w.display_rgb or (128, 128, 128))[::-1])
                       for i, w in enumerate(recipe.wires)]
        self.frame_id = 0
        # the box the last frame redrew (c0, r0, c1, r1 px), None: nothing had moved
        self.last_box: tuple[int, int, int, int] | None = None
        self.set_lighting(lighting or Lighting())

    # ---- the static scene ------------------------------------------------------
    def set_lighting(self, lighting: Lighting) -> None:
        self.light = lighting
        self._static_bgr = self._draw_static()
        self._static_bgr_lit = self._expose(self._static_bgr.copy())
        raw = self._static_bgr_lit
        if self.pattern.startswith("Bayer"):
            raw = mosaic(raw, self.pattern)
        self._static_raw = raw
        self._noise = _noise_bank(raw.shape, max(0.0, lighting.noise_dn))
        self.redraw_all()

    def redraw_all(self) -> None:
        """Forget what the last frame showed: the next one is drawn whole."""
        self._clean_raw = self._static_raw.copy()     # the last frame, before noise
        self._drawn: _Drawn | None = None   # what it showed

    def _proj(self, xy) -> np.ndarray:
        """World plane points → the raw image's pixels (through the lens)."""
        pts = np.column_stack([np.asarray(xy, float), np.full(len(xy), self.layout.z_m)])
        return self._through_lens(self.camera.project(pts))

    def _through_lens(self, px: np.ndarray) -> np.ndarray:
        return px if self.lens is None else self.lens.distort(px)

    def _draw_static(self) -> np.ndarray:
        """The table, the fixture, the sheath and the distractors, drawn in pinhole
        pixels and then seen through the lens."""
        L, st = self.light, self.style
        img = _lit_table(self.h, self.w, tuple(L.table_bgr)).copy()
        grooves = np.array([w.groove_px for w in self.recipe.wires])
        # the groove fixture: a dark anodised plate around the grooves, with slots
        plate, slot = st.fixture
        u0, u1 = grooves[:, 0].min() - 30, grooves[:, 0].max() + 110
        v0, v1 = grooves[:, 1].min() - 45, grooves[:, 1].max() + 45
        cv2.rectangle(img, (int(u0), int(v0)), (int(u1), int(v1)), plate, -1)
        for gu, gv in grooves:
            cv2.line(img, (int(gu - 8), int(gv)), (int(u1 - 8), int(gv)), slot,
                     round(self.wire_px) + 4, cv2.LINE_AA)
        # the cable sheath, from the left edge to where the wires leave it
        bases = self.camera.project(np.column_stack([
            [w.base_xy for w in self.layout.wires], np.full(len(self.layout.wires),
                                                            self.layout.z_m)]))
        exit_px = bases.mean(axis=0)
        half = (bases[:, 1].max() - bases[:, 1].min()) / 2 + self.wire_px * 1.5
        cv2.rectangle(img, (0, int(exit_px[1] - half)), (int(exit_px[0] + 4),
                      int(exit_px[1] + half)), (70, 72, 74), -1)
        cv2.rectangle(img, (0, int(exit_px[1] - half)), (int(exit_px[0] + 4),
                      int(exit_px[1] + half)), (50, 52, 54), 3)
        for d in st.distractors:
            self._draw_distractor(img, d)
        return img if self.lens is None else _lens_remap(img, self.lens)

    def _draw_distractor(self, img: np.ndarray, d) -> None:
        pts = np.array(d.points_px, float)
        if d.kind == "label":
            cv2.fillConvexPoly(img, np.round(pts * 16).astype(np.int32), d.bgr,
                               cv2.LINE_AA, shift=4)
            # three printed lines of text: thin black strokes on the paper
            a, b, c = pts[0], pts[1], pts[3]
            for k in (0.3, 0.5, 0.7):
                p0 = a + (c - a) * k + (b - a) * 0.12
                p1 = a + (c - a) * k + (b - a) * (0.5 + 0.35 * k)
                cv2.line(img, tuple(np.round(p0).astype(int)), tuple(np.round(p1).astype(int)),
                         (30, 30, 32), 3, cv2.LINE_AA)
        else:
            draw_tube(img, pts, self.wire_px, d.bgr, "flat", 0.0, self.style.highlight)

    def _expose(self, bgr: np.ndarray) -> np.ndarray:
        L = self.light
        gains = np.array(L.white_balance, np.float32) * L.gain
        if not np.allclose(gains, 1.0):
            bgr = np.clip(bgr.astype(np.float32) * gains, 0, 255).astype(np.uint8)
        if L.blur_px > 0:
            k = 2 * int(np.ceil(2.5 * L.blur_px)) + 1   # ±2.5σ: the blur the optics give
            bgr = cv2.GaussianBlur(bgr, (k, k), L.blur_px)
        return bgr

    # ---- one frame ------------------------------------------------------------
    def render(self, world, t: float) -> Frame:
        """The camera's picture of `world` as it is now (exposure time t)."""
        self.frame_id += 1
        n = world.n_wires
        pinhole = [self.camera.project(np.column_stack([
            world.wire_points_xy(i), np.full(len(world.wire_points_xy(i)), self.layout.z_m)]))
            for i in range(n)]
        wires_px = [self._through_lens(p) for p in pinhole]
        tool_true = world.tool_px()
        tool = self._through_lens(tool_true[None, :])[0]
        r_grip = self.GRIPPER_RADIUS_M * self.px_per_m
        drawn = _Drawn([_fixed16(w) for w in wires_px], _fixed16(tool), world.gripper_closed)
        box = self.last_box = self._dirty_box(wires_px, tool, r_grip, drawn)
        if box is not None:
            self._redraw(box, wires_px, tool, r_grip, world.gripper_closed)
            self._drawn = drawn
        if self._noise:
            plus, minus = self._noise[int(self.rng.integers(0, len(self._noise)))]
            out = cv2.add(self._clean_raw, plus)
            cv2.subtract(out, minus, dst=out)
        else:
            out = self._clean_raw.copy()
        tips = np.array([w[-1] for w in pinhole])
        visible = np.linalg.norm(tips - tool_true, axis=1) > r_grip
        # wires are drawn in order, so a later one covers an earlier one's end
        reach = (self.wire_px + 2) / 2.0
        covered = np.array([any(_distance_to_polyline(tips[i], pinhole[j]) < reach
                                for j in range(i + 1, n)) for i in range(n)])
        return Frame(out, t, self.frame_id, self.pattern,
                     truth=FrameTruth(tips, visible, covered, tool_true))

    def _dirty_box(self, wires_px: list, tool: np.ndarray, r_grip: float,
                   drawn: _Drawn) -> tuple[int, int, int, int] | None:
        """(c0, r0, c1, r1): the box the frame must redraw, None if nothing moved; the
        whole scene's on the first frame (or when the wires' shapes changed)."""
        last = self._drawn
        pts: list[np.ndarray] = []
        whole = last is None or len(last.wires) != len(drawn.wires)
        for i, w in enumerate(wires_px):
            if whole or last.wires[i].shape != drawn.wires[i].shape:
                moved = np.arange(len(w))
                old = None
            else:
                moved = np.nonzero(np.any(last.wires[i] != drawn.wires[i], axis=1))[0]
                old = last.wires[i] / 16.0
            if len(moved) == 0:
                continue
            # a moved point changes the segments on both sides of it (and the stripe's
            # offset, taken from its neighbours)
            lo, hi = max(0, moved.min() - 2), min(len(w), moved.max() + 3)
            pts += [w[lo:hi]] + ([] if old is None else [old[lo:hi]])
            if hi == len(w):   # its end: the cut face and any bare conductor beyond
                r = self.style.copper(i) * self.px_per_m
                pts.append((w[-1] + (r + 2) * end_direction(w))[None, :])
                if old is not None:
                    pts.append((old[-1] + (r + 2) * end_direction(old))[None, :])
        if self.style.shadow and pts:
            pts += [p + self.SHADOW_OFFSET_PX[0] for p in pts]
        if whole or not np.array_equal(last.tool, drawn.tool) or last.closed != drawn.closed:
            shadow_pad = self.SHADOW_OFFSET_PX[1] if self.style.shadow else np.zeros(2)
            for c in [tool] + ([] if whole else [last.tool / 16.0]):
                pts += [c[None, :] - r_grip, c[None, :] + r_grip + shadow_pad]
        if not pts:
            return None
        p = np.vstack(pts)
        pad = self.wire_px + 8 + (12 if self.style.shadow else 0)
        c0 = int(max(0, math.floor(p[:, 0].min()) - pad)) & ~1
        r0 = int(max(0, math.floor(p[:, 1].min()) - pad)) & ~1
        c1 = int(min(self.w, math.ceil(p[:, 0].max()) + pad))
        r1 = int(min(self.h, math.ceil(p[:, 1].max()) + pad))
        return (c0, r0, c1, r1) if c1 > c0 and r1 > r0 else None

    def _redraw(self, box, wires_px: list, tool: np.ndarray, r_grip: float,
                closed: bool) -> None:
        """Draw the scene over the static one in `box` (and the margin the blur and the
        soft shadows reach in from) into the noise-free raw frame."""
        c0, r0, c1, r1 = box
        m = self._blur_margin()
        d0, e0 = max(0, c0 - m) & ~1, max(0, r0 - m) & ~1
        d1, e1 = min(self.w, c1 + m), min(self.h, r1 + m)
        roi = self._static_bgr[e0:e1, d0:d1].copy()
        off = np.array([d0, e0], float)
        n = len(wires_px)
        if self.style.shadow:
            self._shade(roi, [w - off + self.SHADOW_OFFSET_PX[0] for w in wires_px], None)
        for i in range(n):
            reach = self.style.copper(i) * self.px_per_m
            if not _reaches(wires_px[i], self.wire_px + reach + 4.0, (d0, e0, d1, e1)):
                continue      # wholly outside: nothing of it to draw here
            cut, angle = self.style.cut(i)
            draw_tube(roi, wires_px[i] - off, self.wire_px, self.colors[i], cut, angle,
                      self.style.highlight, reach, self.style.copper_bgr)
        if self.style.shadow:
            self._shade(roi, [], tool - off + self.SHADOW_OFFSET_PX[1], r_grip)
        self._draw_gripper(roi, tool - off, r_grip, closed)
        roi = self._expose(roi)[r0 - e0:r1 - e0, c0 - d0:c1 - d0]
        if self.pattern.startswith("Bayer"):
            mosaic(roi, self.pattern, self._clean_raw[r0:r1, c0:c1], origin=(r0, c0))
        else:
            self._clean_raw[r0:r1, c0:c1] = roi

    def _blur_margin(self) -> int:
        """How far (px) a change reaches through the optical blur and the shadows' own."""
        blur = int(np.ceil(2.5 * self.light.blur_px)) + 1 if self.light.blur_px > 0 else 0
        return blur + (int(3 * SHADOW_SIGMA_PX) + 1 if self.style.shadow else 0) + 2

    def _shade(self, img: np.ndarray, lines: list, disk, r: float = 0.0) -> None:
        """Darken `img` under a soft shadow of the given centre lines (wire-wide) or
        of a disk of radius r at `disk`."""
        mask = np.zeros(img.shape[:2], np.uint8)
        for p in lines:
            cv2.polylines(mask, [np.round(p * 16).astype(np.int32).reshape(-1, 1, 2)], False,
                          255, round(self.wire_px), cv2.LINE_AA, shift=4)
        if disk is not None:
            cv2.circle(mask, (round(disk[0]), round(disk[1])), round(r), 255, -1, cv2.LINE_AA)
        mask = cv2.GaussianBlur(mask, (0, 0), SHADOW_SIGMA_PX)
        keep = 1.0 - self.style.shadow * mask.astype(np.float32) / 255.0
        img[:] = (img * keep[..., None]).astype(np.uint8)

    def _draw_gripper(self, img: np.ndarray, c: np.ndarray, r: float, closed: bool) -> None:
        cx, cy = float(c[0]), float(c[1])
        body = self.style.body_bgr
        edge = tuple(int(v * 0.63) for v in body)
        cv2.circle(img, (round(cx), round(cy)), round(r), body, -1, cv2.LINE_AA)
        cv2.circle(img, (round(cx), round(cy)), round(r), edge, 2, cv2.LINE_AA)
        jx, jy = (v * self.px_per_m for v in self.JAW_HALF_M)
        gap = 0.15 * jy if closed else 1.6 * jy
        for s in (-1, 1):
            y0 = cy + s * (gap + jy)
            cv2.rectangle(img, (round(cx - jx), round(y0 - jy)), (round(cx + jx), round(y0 + jy)),
                          self.style.jaws_bgr, -1)


_LENS_MAPS: dict[tuple, tuple] = {}


def _lens_remap(img: np.ndarray, lens) -> np.ndarray:
    """The pinhole picture as the lens shows it: each raw pixel samples the pinhole
    image where its ray lands. The maps are built once per lens and image size."""
    h, w = img.shape[:2]
    key = (h, w, tuple(np.round(lens.dist, 9)), tuple(np.round(lens.K.ravel(), 6)))
    maps = _LENS_MAPS.get(key)
    if maps is None:
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        src = lens.undistort(np.column_stack([xs.ravel(), ys.ravel()])).astype(np.float32)
        maps = (src[:, 0].reshape(h, w), src[:, 1].reshape(h, w))
        _LENS_MAPS.clear()       # one lens at a time: each map pair is ~10 MB
        _LENS_MAPS[key] = maps
    return cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _distance_to_polyline(p: np.ndarray, line: np.ndarray) -> float:
    """Shortest distance from point p to the polyline through `line`'s points."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(
        np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))


@lru_cache(maxsize=8)
def _lit_table(h: int, w: int, table_bgr: tuple) -> np.ndarray:
    """The table under its soft lighting gradient (brighter top-left), read-only: the
    same for every cable of a lighting, and a third of a new scene's set-up time when
    worked out anew (full-frame float arithmetic)."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    shade = 1.08 - 0.16 * (xx / w * 0.6 + yy / h * 0.4)
    img = np.empty((h, w, 3), np.float32)
    img[:] = np.array(table_bgr, np.float32)
    img *= shade[..., None]
    out = img.clip(0, 255).astype(np.uint8)
    out.flags.writeable = False
    return out
