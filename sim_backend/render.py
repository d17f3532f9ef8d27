"""The simulated camera: the world through the configured pinhole camera, as a
colour Basler camera delivers it (BayerBG8 raw by default), 1280×1024 at 60 fps.

What is drawn: the table (with a lighting gradient), the dark groove fixture and its
slots, the cable sheath, each wire as a shaded tube (dark edge, body colour,
specular highlight), and the gripper seen from above, occluding what lies under
it. Then exposure and white balance, optical blur, sensor noise, the Bayer mosaic.
Deterministic for a seed. Ground truth (tips, their visibility, the tool point)
rides beside every frame.

Speed: the static scene is rendered once; per frame only the box around the wires
and the gripper is redrawn and mosaicked into a copy of the static raw frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from cellctl.config import CellConfig, Recipe
from drivers.base import Frame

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

    def __init__(self, cfg: CellConfig, recipe: Recipe, layout, seed: int = 0,
                 lighting: Lighting | None = None):
        self.cfg = cfg
        self.cam_cfg = cfg.camera
        self.w, self.h = cfg.camera.width_px, cfg.camera.height_px
        self.pattern = cfg.camera.pixel_format
        self.layout = layout
        self.recipe = recipe
        self.rng = np.random.default_rng([seed, 0x1AB5])
        from cellctl.model.camera import PinholeCamera

        self.camera = PinholeCamera.from_config(cfg.camera)
        self.px_per_m = self.camera.px_per_m(layout.z_m)
        self.wire_px = max(3, round(2 * cfg.sim.wire.radius_m * self.px_per_m))
        self.colors = [tuple(int(c) for c in (w.display_rgb or (128, 128, 128))[::-1])
                       for w in recipe.wires]
        self.frame_id = 0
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

    def _proj(self, xy) -> np.ndarray:
        pts = np.column_stack([np.asarray(xy, float), np.full(len(xy), self.layout.z_m)])
        return self.camera.project(pts)

    def _draw_static(self) -> np.ndarray:
        L = self.light
        img = np.empty((self.h, self.w, 3), np.float32)
        # table with a soft lighting gradient (brighter top-left)
        yy, xx = np.mgrid[0:self.h, 0:self.w].astype(np.float32)
        shade = 1.08 - 0.16 * (xx / self.w * 0.6 + yy / self.h * 0.4)
        img[:] = np.array(L.table_bgr, np.float32)
        img *= shade[..., None]
        img = img.clip(0, 255).astype(np.uint8)
        grooves = np.array([w.groove_px for w in self.recipe.wires])
        # the groove fixture: a dark anodised plate around the grooves, with slots
        u0, u1 = grooves[:, 0].min() - 30, grooves[:, 0].max() + 110
        v0, v1 = grooves[:, 1].min() - 45, grooves[:, 1].max() + 45
        cv2.rectangle(img, (int(u0), int(v0)), (int(u1), int(v1)), (38, 38, 42), -1)
        for gu, gv in grooves:
            cv2.line(img, (int(gu - 8), int(gv)), (int(u1 - 8), int(gv)), (18, 18, 20),
                     self.wire_px + 4, cv2.LINE_AA)
        # the cable sheath, from the left edge to where the wires leave it
        bases = self._proj([w.base_xy for w in self.layout.wires])
        exit_px = bases.mean(axis=0)
        half = (bases[:, 1].max() - bases[:, 1].min()) / 2 + self.wire_px * 1.5
        cv2.rectangle(img, (0, int(exit_px[1] - half)), (int(exit_px[0] + 4),
                      int(exit_px[1] + half)), (70, 72, 74), -1)
        cv2.rectangle(img, (0, int(exit_px[1] - half)), (int(exit_px[0] + 4),
                      int(exit_px[1] + half)), (50, 52, 54), 3)
        return img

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
        wires_px = [self._proj(world.wire_points_xy(i)) for i in range(n)]
        tool = world.tool_px()
        r_grip = self.GRIPPER_RADIUS_M * self.px_per_m
        pts = np.vstack(wires_px + [tool[None, :] + [[-r_grip, -r_grip]],
                                    tool[None, :] + [[r_grip, r_grip]]])
        pad = self.wire_px + 8
        c0 = int(max(0, math.floor(pts[:, 0].min()) - pad)) & ~1
        r0 = int(max(0, math.floor(pts[:, 1].min()) - pad)) & ~1
        c1 = int(min(self.w, math.ceil(pts[:, 0].max()) + pad))
        r1 = int(min(self.h, math.ceil(pts[:, 1].max()) + pad))
        roi = self._static_bgr[r0:r1, c0:c1].copy()
        off = np.array([c0, r0], float)
        for i in range(n):
            self._draw_wire(roi, wires_px[i] - off, self.colors[i])
        self._draw_gripper(roi, tool - off, r_grip, world.gripper_closed)
        roi = self._expose(roi)
        out = self._static_raw.copy()
        if self.pattern.startswith("Bayer"):
            mosaic(roi, self.pattern, out[r0:r1, c0:c1], origin=(r0, c0))
        else:
            out[r0:r1, c0:c1] = roi
        if self._noise:
            plus, minus = self._noise[int(self.rng.integers(0, len(self._noise)))]
            cv2.add(out, plus, dst=out)
            cv2.subtract(out, minus, dst=out)
        tips = np.array([w[-1] for w in wires_px])
        visible = np.linalg.norm(tips - tool, axis=1) > r_grip
        # wires are drawn in order, so a later one covers an earlier one's end
        reach = (self.wire_px + 2) / 2.0
        covered = np.array([any(_distance_to_polyline(tips[i], wires_px[j]) < reach
                                for j in range(i + 1, n)) for i in range(n)])
        return Frame(out, t, self.frame_id, self.pattern,
                     truth=FrameTruth(tips, visible, covered, tool))

    def _draw_wire(self, img: np.ndarray, pts: np.ndarray, bgr) -> None:
        p = np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2)
        th = self.wire_px
        dark = tuple(int(c * 0.45) for c in bgr)
        hi = tuple(int(min(255, c * 0.6 + 110)) for c in bgr)
        cv2.polylines(img, [p], False, dark, th + 2, cv2.LINE_AA, shift=4)
        cv2.polylines(img, [p], False, bgr, th - 2, cv2.LINE_AA, shift=4)
        # specular highlight along the tube, off the axis towards the light
        hp = np.round((pts + [-th * 0.18, -th * 0.18]) * 16).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [hp], False, hi, max(1, th // 5), cv2.LINE_AA, shift=4)
        # the cut end: a round cap in the body colour
        tip = np.round(pts[-1]).astype(int)
        cv2.circle(img, (int(tip[0]), int(tip[1])), th // 2, bgr, -1, cv2.LINE_AA)

    def _draw_gripper(self, img: np.ndarray, c: np.ndarray, r: float, closed: bool) -> None:
        cx, cy = float(c[0]), float(c[1])
        cv2.circle(img, (round(cx), round(cy)), round(r), (150, 152, 155), -1, cv2.LINE_AA)
        cv2.circle(img, (round(cx), round(cy)), round(r), (95, 96, 98), 2, cv2.LINE_AA)
        jx, jy = (v * self.px_per_m for v in self.JAW_HALF_M)
        gap = 0.15 * jy if closed else 1.6 * jy
        for s in (-1, 1):
            y0 = cy + s * (gap + jy)
            cv2.rectangle(img, (round(cx - jx), round(y0 - jy)), (round(cx + jx), round(y0 + jy)),
                          (60, 62, 66), -1)


def _distance_to_polyline(p: np.ndarray, line: np.ndarray) -> float:
    """Shortest distance from point p to the polyline through `line`'s points."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(
        np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - p, axis=1)))
