"""Wire-tip detection in camera frames (DESIGN.md 3.3).

For each frame: (1) 2×2-bin the Bayer cells of the region needed (no demosaicing);
(2) normalise by the table and convert to Lab (cellctl.vision.colors); (3) segment
each wire by its taught colour; (4) find the tip: the end of the wire's centre line
farthest from where the wires leave the sheath.

Tip from a mask. The mask pixels within one wire radius r of the farthest extent
form the round cut end, a half-disk whose centroid lies 4r/(3π) beyond the centre
line's end T; so T = centroid − 0.424·r·u, u the direction from the sheath exit.
Moments of that band give sub-pixel precision on the binned image.

Tracking. With predicted tips (the estimator's), only a window around each tip is
binned and segmented; a wire not found there (or running off the window's outer
edge) is re-acquired on the whole binned frame, which also re-locates the sheath.

The gripper. Its image position at the frame's exposure is known from the robot;
a disk around it is masked out. A wire whose far end disappears under that disk is
reported at the grasp point (the tool point), with lower confidence, when it is the
wire the jaws hold; any other wire (or any wire under open jaws) is occluded there:
not visible, and the estimator holds where it was last seen. A wire not seen is
reported not visible, never guessed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from cellctl.vision.bayer import bin2x2, pattern_name
from cellctl.vision.colors import ColorTable, background_bgr, normalise_lut

CAP_CENTROID = 4.0 / (3.0 * math.pi)


@dataclass
class WireTip:
    color: str
    x: float | None
    y: float | None
    visible: bool
    confidence: float
    at_gripper: bool = False

    def as_json(self) -> dict:
        def r(v):
            return None if v is None else round(float(v), 2)

        return {"color": self.color, "x": r(self.x), "y": r(self.y), "visible": self.visible,
                "confidence": round(float(self.confidence), 3)}


class WireDetector:
    def __init__(self, colors: ColorTable, pixel_format: str = "BayerBG8",
                 wire_width_px: float = 20.0, window_px: int = 72,
                 gripper_radius_px: float = 48.0, sheath_px=(250.0, 630.0)):
        self.colors = colors
        self.raw = pixel_format.startswith("Bayer")
        self.pattern = pattern_name(pixel_format) if self.raw else None
        self.r_bin = wire_width_px / 4.0            # wire radius in binned px
        self.window = int(window_px)                # full-res half-size of a tracking window
        self.grip_r_bin = (gripper_radius_px + 4.0) / 2.0
        self.sheath_px = np.array(sheath_px, float)   # full-res; re-located on re-acquire
        self._bounds = [c.bounds() for c in colors.wires]
        self._sheath_bounds = colors.sheath.bounds()
        self._luts = None
        self._table = None
        self.last_reacquired: list[int] = []
        self.timing_ms: dict[str, float] = {}

    # ---- public -------------------------------------------------------------------
    def detect(self, image: np.ndarray, predicted=None, gripper_px=None,
               held: int | None = None) -> list[WireTip]:
        """Tips of every recipe wire in one full-resolution frame.

        `predicted`: (N, 2) expected tips (NaN rows: unknown) to track in windows;
        None re-acquires everything. `gripper_px`: the gripper's image point; `held`:
        the index of the wire in its shut jaws, if any (its tip is the grasp point)."""
        t0 = time.perf_counter()
        self._check(image)
        n = len(self.colors.wires)
        # the gripper on the binned image (pixel i at full-res 2i + 0.5)
        g = None if gripper_px is None else (np.asarray(gripper_px, float) - 0.5) / 2.0
        tips: list[WireTip | None] = [None] * n
        if predicted is not None and self._table is not None:
            for i, p in enumerate(np.asarray(predicted, float)):
                if np.all(np.isfinite(p)):
                    tips[i] = self._track(image, i, p, g)
        todo = [i for i in range(n) if tips[i] is None]
        t1 = time.perf_counter()
        if todo:
            full = self._reacquire(image, todo, g)
            for i in todo:
                tips[i] = full[i]
        self.last_reacquired = todo
        tips = [WireTip(t.color, None, None, False, 0.0) if t.at_gripper and i != held else t
                for i, t in enumerate(tips)]
        t2 = time.perf_counter()
        self.timing_ms = {"track": (t1 - t0) * 1e3, "reacquire": (t2 - t1) * 1e3,
                          "total": (t2 - t0) * 1e3}
        return tips

    # ---- internals --------------------------------------------------------------
    def _check(self, image: np.ndarray) -> None:
        from cellctl.vision.bayer import ImageFormatError

        if image.dtype != np.uint8:
            raise ImageFormatError(f"expected 8-bit pixels, got {image.dtype}")
        if self.raw and image.ndim != 2:
            raise ImageFormatError(f"expected a single-channel {self.pattern} frame, got "
                                   f"shape {image.shape}")
        if not self.raw and (image.ndim != 3 or image.shape[2] != 3):
            raise ImageFormatError(f"expected a 3-channel BGR image, got shape {image.shape}")

    def _binned(self, image, r0=0, c0=0, r1=None, c1=None) -> np.ndarray:
        if self.raw:
            return bin2x2(image, self.pattern, r0, c0, r1, c1)
        r0, c0 = r0 & ~1, c0 & ~1
        sub = image[r0:r1, c0:c1]
        h, w = sub.shape[:2]
        return cv2.resize(sub[: h & ~1, : w & ~1], (w // 2, h // 2),
                          interpolation=cv2.INTER_AREA)

    def _lab(self, bgr: np.ndarray) -> np.ndarray:
        norm = cv2.merge([cv2.LUT(np.ascontiguousarray(bgr[..., c]), self._luts[c])
                          for c in range(3)])
        return cv2.cvtColor(norm, cv2.COLOR_BGR2Lab)

    def lab_image(self, image: np.ndarray) -> np.ndarray:
        """The whole frame as the detector classifies it (binned, normalised Lab):
        what colours are taught from (cellctl.vision.colors.ColorTable.teach)."""
        self._check(image)
        bgr = self._binned(image)
        self._luts = normalise_lut(background_bgr(bgr))
        return self._lab(bgr)

    def _reacquire(self, image, todo: list[int], g) -> dict[int, WireTip]:
        """The whole frame, binned 2×2: all wires' masks, the sheath, then the tips."""
        bgr = self._binned(image)
        self._table = background_bgr(bgr)
        self._luts = normalise_lut(self._table)
        lab = self._lab(bgr)
        masks = {}
        union = np.zeros(lab.shape[:2], np.uint8)
        for i in range(len(self.colors.wires)):
            lo, hi = self._bounds[i]
            m = self._clean(cv2.inRange(lab, lo, hi), g, scale=2)
            masks[i] = m
            union |= m
        self._locate_sheath(lab, union)
        return {i: self._tip_from_mask(i, masks[i], 0, 0, g, window=None, scale=2)
                for i in todo}

    def _track(self, image, i: int, p, g) -> WireTip | None:
        if g is not None:
            pb = (np.asarray(p, float) - 0.5) / 2.0
            if math.hypot(pb[0] - g[0], pb[1] - g[1]) <= self.grip_r_bin:
                # the expected tip lies under the gripper: occluded there, or the grasp
                # point if held (decided in detect); no whole-frame search for it
                name = self.colors.wires[i].name
                return WireTip(name, 2.0 * g[0] + 0.5, 2.0 * g[1] + 0.5, True, 0.5,
                               at_gripper=True)
        w = self.window
        h_img, w_img = image.shape[:2]
        c0, r0 = max(0, int(p[0]) - w) & ~1, max(0, int(p[1]) - w) & ~1
        c1, r1 = min(w_img, int(p[0]) + w), min(h_img, int(p[1]) + w)
        if c1 - c0 < 8 or r1 - r0 < 8:
            return None
        lab = self._lab(self._binned(image, r0, c0, r1, c1))
        lo, hi = self._bounds[i]
        gw = None if g is None else g - [c0 / 2, r0 / 2]
        m = self._clean(cv2.inRange(lab, lo, hi), gw, scale=2)
        return self._tip_from_mask(i, m, c0 // 2, r0 // 2, g, window=(m.shape[1], m.shape[0]),
                                   scale=2)

    def _clean(self, m: np.ndarray, g, scale: int) -> np.ndarray:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _K3)   # the wire is ~10 px wide when binned
        if g is not None:
            r = self.grip_r_bin * 2.0 / scale
            cv2.circle(m, (round(g[0]), round(g[1])), round(r), 0, -1)
        return m

    def _locate_sheath(self, lab, wires_union) -> None:
        """Where the wires leave the sheath: the sheath's point nearest the wires
        (on the binned image, 2 px per pixel)."""
        lo, hi = self._sheath_bounds
        s = cv2.morphologyEx(cv2.inRange(lab, lo, hi), cv2.MORPH_OPEN, _K3)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(s, connectivity=8)
        if n <= 1:
            return  # not seen: keep the last (or configured) exit point
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[k, cv2.CC_STAT_AREA] < 200:
            return
        x0, y0 = stats[k, cv2.CC_STAT_LEFT], stats[k, cv2.CC_STAT_TOP]
        x1, y1 = x0 + stats[k, cv2.CC_STAT_WIDTH], y0 + stats[k, cv2.CC_STAT_HEIGHT]
        ys, xs = np.nonzero(labels[y0:y1, x0:x1] == k)
        ys += y0
        xs += x0
        wy, wx = np.nonzero(wires_union[::2, ::2])
        wy *= 2
        wx *= 2
        if len(wx) == 0:
            return
        d = (xs - wx.mean()) ** 2 + (ys - wy.mean()) ** 2
        j = int(np.argmin(d))
        self.sheath_px = np.array([2.0 * xs[j] + 0.5, 2.0 * ys[j] + 0.5])

    def _tip_from_mask(self, i: int, m: np.ndarray, ox: int, oy: int, g,
                       window, scale: int) -> WireTip | None:
        """Tip of wire i in mask m, whose pixel (0, 0) is (ox, oy) on an image of
        `scale` full-res px per pixel; g the gripper on that image."""
        name = self.colors.wires[i].name
        ys, xs = np.nonzero(m)
        r = self.r_bin * 2.0 / scale
        min_px = max(3.0, 0.5 * r * r)
        if len(xs) < min_px:
            return None if window is not None else WireTip(name, None, None, False, 0.0)
        if window is None and len(xs) > 50:
            # Drop small blobs (stray pixels of a similar colour must not be the tip) but
            # keep every sizeable piece: a wire crossed by another falls apart in two.
            _n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
            areas = stats[1:, cv2.CC_STAT_AREA]
            keep = 1 + np.flatnonzero(areas >= max(4.0 * r * r, 0.15 * areas.max()))
            # only look inside the kept blobs' bounding box (a whole-frame scan costs ms)
            x0 = int(stats[keep, cv2.CC_STAT_LEFT].min())
            y0 = int(stats[keep, cv2.CC_STAT_TOP].min())
            x1 = int((stats[keep, cv2.CC_STAT_LEFT] + stats[keep, cv2.CC_STAT_WIDTH]).max())
            y1 = int((stats[keep, cv2.CC_STAT_TOP] + stats[keep, cv2.CC_STAT_HEIGHT]).max())
            sel = np.isin(labels[y0:y1, x0:x1], keep)
            ys, xs = np.nonzero(sel)
            ys += y0
            xs += x0
            if len(xs) < min_px:
                return WireTip(name, None, None, False, 0.0)
        off = (scale - 1) / 2.0    # full-res position of a pixel is scale·i + off
        ex = (self.sheath_px[0] - off) / scale - ox
        ey = (self.sheath_px[1] - off) / scale - oy
        dx, dy = xs - ex, ys - ey
        d = np.sqrt(dx * dx + dy * dy)
        dmax = float(d.max())
        band = d >= dmax - r
        bx, by = xs[band].mean(), ys[band].mean()
        ux, uy = bx - ex, by - ey
        nu = math.hypot(ux, uy) or 1.0
        tx = bx - CAP_CENTROID * r * ux / nu
        ty = by - CAP_CENTROID * r * uy / nu
        if window is not None:
            ww, wh = window
            # the wire runs on past the window's edge: the tip is not in this window
            if min(bx, by, ww - 1 - bx, wh - 1 - by) < 1.5:
                return None
        conf = min(1.0, int(band.sum()) / (0.5 * math.pi * r * r))
        x_full, y_full = scale * (tx + ox) + off, scale * (ty + oy) + off
        if g is not None:
            # the far end runs into the gripper's silhouette: it is held (or about to be)
            rg = self.grip_r_bin * 2.0 / scale
            # (within one and a half wire widths of its edge: where a cut-off wire ends)
            if math.hypot(tx + ox - g[0], ty + oy - g[1]) <= rg + 3.0 * r:
                gx, gy = scale * g[0] + off, scale * g[1] + off
                return WireTip(name, gx, gy, True, 0.6 * conf, at_gripper=True)
        return WireTip(name, x_full, y_full, True, conf)


_K3 = np.ones((3, 3), np.uint8)
