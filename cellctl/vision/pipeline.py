"""Wire-tip detection in camera frames (docs/design.md 3.3).

For each frame: (1) 2×2-bin the Bayer cells of the region needed (no demosaicing);
(2) normalise by the table and convert to Lab (cellctl.vision.colors); (3) segment
each wire by its taught colour; (4) find the tip: the end of the wire's centre line
farthest from where the wires leave the sheath.

Only wire-like evidence counts (a wire's width: no thin rings, no wide areas of the
colour), the free end is found along the wire (a graph over a coarse grid of its
mask, from the sheath exit, bridging gaps only where a wire can run on unseen:
cellctl.vision.wire_end), and the tip where the insulation's colour ends on the
centre line, whatever the cut (cellctl.vision.tip).

Tracking. With predicted tips (the estimator's), only a window around each tip is
binned and segmented; in it only the piece of mask the predicted tip lies on counts,
and its end is the pixel farthest from where it enters the window. A wire not found
there (crossing the window, or running off its edge) is re-acquired on the whole
binned frame, which also re-locates the sheath (at most every SHEATH_EVERY frames
while tracking: the cable lies still while its wires are handled). A wire the estimator has no
prediction for (it saw the wire only unsure, or not lately) is first tracked where
the detector itself saw it in the last OWN_SIGHTING_FRAMES frames; a wire the
whole-frame search did not find (under another wire, under the gripper) is searched
for again every LOST_SEARCH_EVERY frames, not at every frame — sooner when the frame
is searched anyway for another wire. A whole-frame search costs several tracking
windows, and in the closed loop most of them were for wires that were not there.
A window whose raw pixels did not change since its tip was measured beyond the sensor's
noise keeps the tip it gave (cellctl.vision.reuse): most windows look at wires lying
still.

The gripper. Its image position at the frame's exposure is known from the robot;
a disk around it is masked out. A wire whose far end disappears under that disk is
reported at the grasp point (the tool point), with lower confidence, when it is the
wire the jaws hold; any other wire (or any wire under open jaws) is occluded there:
not visible, and the estimator holds where it was last seen. An end that runs into
another wire is reported with a low confidence (cellctl.vision.occlusion). A wire
not seen is reported not visible, never guessed.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from cellctl.vision.bayer import bin2x2, pattern_name
from cellctl.vision.colors import CLIP_DN, ColorTable, background_bgr, normalise_lut
from cellctl.vision.lens import LensModel
from cellctl.vision.occlusion import COVERED_END_CONFIDENCE, touches, under_another_wire
from cellctl.vision.reuse import WindowMemo
from cellctl.vision.threads import opencv_on_calling_thread
from cellctl.vision.tip import STUB_CONFIDENCE, insulation_end
from cellctl.vision.wire_end import CELL, free_end, lying_wires, wire_evidence

NEAR_GRIPPER_WIDTHS = 2.0       # wire widths beyond the gripper's silhouette
NEAR_GRIPPER_CONFIDENCE = 0.3
EDGE_OF_PICTURE_CONFIDENCE = 0.3   # an end at the image's border: the wire leaves the view
OWN_SIGHTING_FRAMES = 3         # the detector's own sighting stands in for a prediction
LOST_SEARCH_EVERY = 4           # frames between whole-frame searches for a wire not found
# frames between whole-frame searches for a wire tracked to an end under another wire,
# when no other wire needs one (a search for another takes it along at once)
COVERED_SEARCH_EVERY = 24
# frames between whole-frame looks for the wire in the shut jaws, to see it has not
# been left lying where it was (WireDetector._left_behind): a carry lasts 15-25 frames
HELD_LOOK_EVERY = 6
# the most an end found apart from the sheath, where the path from it stopped at the
# wire's root, can have: below what counts for a wire seen before (SteadySightings)
ROOTLESS_CONFIDENCE = 0.19
# frames between two locations of the sheath exit on whole-frame searches: the cable
# lies still while its wires are handled (a still image, predicted=None, locates it)
SHEATH_EVERY = 30
# a free end's tip is worked out from the pieces of mask within this many radii of
# the cell the path ended on (_pieces_near), not from everything of its colour nearby
END_PIECE_R = 3.0


@dataclass
class WireTip:
    color: str
    x: float | None
    y: float | None
    visible: bool
    confidence: float
    at_gripper: bool = False
    # the wire's direction at its tip, a unit vector towards the tip (None: unknown)
    ux: float | None = None
    uy: float | None = None
    # the end found runs on under another wire: the wire's own end may lie beyond it
    covered: bool = False

    def as_json(self) -> dict:
        def r(v):
            return None if v is None else round(float(v), 2)

        return {"color": self.color, "x": r(self.x), "y": r(self.y), "visible": self.visible,
                "confidence": round(float(self.confidence), 3)}


class WireDetector:
    def __init__(self, colors: ColorTable, pixel_format: str = "BayerBG8",
                 wire_width_px: float = 20.0, window_px: int = 72,
                 gripper_radius_px: float = 48.0, sheath_px=(250.0, 630.0),
                 lens: LensModel | None = None, keep_confidence: float = 0.5):
        opencv_on_calling_thread()
        self.colors = colors
        # a tracking window's tip is kept while its pixels do not change only if it is
        # at least this sure (vision.min_confidence): an unsure one, measured again,
        # may come out sure
        self.keep_confidence = keep_confidence
        self.lens = lens    # None: the raw image is the pinhole image
        self.raw = pixel_format.startswith("Bayer")
        self.pattern = pattern_name(pixel_format) if self.raw else None
        self.r_bin = wire_width_px / 4.0            # wire radius in binned px
        self.window = int(window_px)                # full-res half-size of a tracking window
        self.grip_r_bin = (gripper_radius_px + 4.0) / 2.0
        # a loose wire's tip this near the gripper may be cut short by its silhouette,
        # the shadow it casts or the jaws' edge: reported with NEAR_GRIPPER_CONFIDENCE
        self.near_gripper_px = gripper_radius_px + NEAR_GRIPPER_WIDTHS * wire_width_px
        self.sheath_px = np.array(sheath_px, float)   # full-res; re-located on re-acquire
        # the sheath's box (full-res x0, y0, x1, y1) once seen: no wire ends at it
        self.sheath_box_px: tuple[float, float, float, float] | None = None
        self.wire_width_px = float(wire_width_px)
        self._bounds = [c.bounds() for c in colors.wires]
        self._clipped_bounds: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._sheath_bounds = colors.sheath.bounds()
        self._luts = None
        self._table = None
        self.last_reacquired: list[int] = []
        self._frame_no = 0
        n = len(colors.wires)
        self._seen: list[tuple[float, float, int] | None] = [None] * n   # x, y, frame
        self._missed_at: list[int | None] = [None] * n   # whole-frame search, not found
        self._covered_searched = [-COVERED_SEARCH_EVERY] * n  # frame of the last look
        self._out_beyond: list[int | None] = [None] * n   # followed: last seen there (frame)
        self._held_looked = -HELD_LOOK_EVERY   # frame of the last look for the held wire
        self._memo: list[WindowMemo | None] = [None] * n   # the last tracking window's tip
        self.timing_ms: dict[str, float] = {}
        self._sheath_at: int | None = None   # the frame the sheath exit was located on

    def forget(self) -> None:
        """A new cable: forget where the last one's wires were seen, which were not
        found, every tracking window's kept tip, and where its sheath lay (its box
        too: an end at the last cable's sheath is no root of this one's)."""
        self._seen = [None] * len(self._seen)
        self._missed_at = [None] * len(self._missed_at)
        self._covered_searched = [-COVERED_SEARCH_EVERY] * len(self._covered_searched)
        self._out_beyond = [None] * len(self._out_beyond)
        self._held_looked = -HELD_LOOK_EVERY
        self._memo = [None] * len(self._memo)
        self._sheath_at = None
        self.sheath_box_px = None    # the next cable's sheath lies elsewhere

    # ---- public -------------------------------------------------------------------

    @classmethod
    def from_config(cls, cfg, recipe, colors: ColorTable | None = None,
                    pixel_format: str | None = None, **overrides) -> WireDetector:
        """The detector of a cell: the `vision` section's sizes and first sheath guess,
        the camera's pixel format and lens model, and the taught colours of
        `vision.colors_file` (relative to the config's folder), else the recipe's. The one
        construction site; `colors`, `pixel_format` and `overrides` (the simulated
        camera's true sizes) replace what the config says."""
        from pathlib import Path

        v = cfg.vision
        if colors is None:
            colors = (ColorTable.load(Path(cfg.source_dir) / v.colors_file, recipe)
                      if v.colors_file else ColorTable.from_recipe(recipe))
        opts = {"wire_width_px": v.wire_width_px, "window_px": v.window_px,
                "gripper_radius_px": v.gripper_radius_px, "sheath_px": tuple(v.sheath_px),
                "lens": LensModel.from_config(cfg.camera),
                "keep_confidence": v.min_confidence, **overrides}
        return cls(colors, pixel_format or cfg.camera.pixel_format, **opts)
    def detect(self, image: np.ndarray, predicted=None, gripper_px=None,
               held: int | None = None) -> list[WireTip]:
        """Tips of every recipe wire in one full-resolution frame.

        `predicted`: (N, 2) expected tips (NaN rows: unknown) to track in windows;
        None re-acquires everything. `gripper_px`: the gripper's image point; `held`:
        the index of the wire in its shut jaws, if any (its tip is the grasp point).
        With a `lens`, points given and tips returned are pinhole pixels
        (cellctl.vision.lens); the search itself runs on the raw image."""
        t0 = time.perf_counter()
        self._check(image)
        n = len(self.colors.wires)
        self._frame_no += 1
        if predicted is not None and self._table is not None:
            predicted = self._with_own_sightings(predicted)   # pinhole px, as they are
        if self.lens is not None:
            if predicted is not None:
                predicted = self.lens.distort(predicted)
            if gripper_px is not None:
                gripper_px = self.lens.distort([gripper_px])[0]
        # the gripper on the binned image (pixel i at full-res 2i + 0.5)
        g = None if gripper_px is None else (np.asarray(gripper_px, float) - 0.5) / 2.0
        tips: list[WireTip | None] = [None] * n
        if predicted is not None and self._table is not None:
            for i, p in enumerate(predicted):
                if np.all(np.isfinite(p)):
                    tips[i] = self._track(image, i, p, g)
        todo = [i for i in range(n) if tips[i] is None]
        if predicted is not None and not any(self._search_due(i) for i in todo):
            for i in todo:
                tips[i] = WireTip(self.colors.wires[i].name, None, None, False, 0.0)
            todo = []
        recheck = self._covered_due(tips, searching=bool(todo))
        behind = self._held_look_due(tips, held, searching=bool(todo or recheck))
        t1 = time.perf_counter()
        if todo or recheck or behind:
            if predicted is None:
                self._sheath_at = None
            full = self._reacquire(image, todo + recheck + behind, g)
            if behind:
                self._held_looked = self._frame_no
                if self._left_behind(held, full[held], gripper_px):
                    tips[held] = full[held]
                    self._out_beyond[held] = self._frame_no   # followed there
            for i in todo:
                tips[i] = full[i]
                found = full[i].visible and not full[i].at_gripper
                self._missed_at[i] = None if found else self._frame_no
            for i in recheck:
                self._covered_searched[i] = self._recheck_looked(full[i])
                if self._comes_out_beyond(tips[i], full[i]):
                    tips[i] = full[i]
                    if full[i].confidence >= self.keep_confidence:
                        self._out_beyond[i] = self._frame_no   # followed: _follow_out_beyond
        self.last_reacquired = sorted(todo + recheck + behind)
        tips = [WireTip(t.color, None, None, False, 0.0) if t.at_gripper and i != held else t
                for i, t in enumerate(tips)]
        if gripper_px is not None:
            self._doubt_near_gripper(tips, gripper_px, held)
        self._drop_roots(tips)
        self._doubt_at_picture_edge(tips, image.shape)
        shared_ends_covered(tips, self.wire_width_px)
        if self.lens is not None:
            self._undistort(tips)
        for i, t in enumerate(tips):
            if t.visible and not t.at_gripper:
                self._seen[i] = (t.x, t.y, self._frame_no)
        self._follow_out_beyond(tips)
        t2 = time.perf_counter()
        self.timing_ms = {"track": (t1 - t0) * 1e3, "reacquire": (t2 - t1) * 1e3,
                          "total": (t2 - t0) * 1e3}
        return tips

    # ---- internals --------------------------------------------------------------
    def _with_own_sightings(self, predicted) -> np.ndarray:
        """The predicted tips, with the detector's own recent sighting (pinhole px) where
        the estimator has none, or where the wire's end was last seen coming out
        beyond the cover its tracked end ran under (`_follow_out_beyond`)."""
        out = np.array(predicted, float, copy=True)
        for i, seen in enumerate(self._seen):
            if seen is None or self._frame_no - seen[2] > OWN_SIGHTING_FRAMES:
                continue
            if not np.all(np.isfinite(out[i])) or self._out_beyond[i] is not None:
                out[i] = seen[:2]
        return out

    def _follow_out_beyond(self, tips: list[WireTip]) -> None:
        """A wire whose end a whole-frame look found, sure, out beyond the cover its
        tracked end runs under is tracked there on the next frames, not at the
        prediction, for as long as its end is seen there sure. The prediction of a
        seated wire is its groove: tracked there again, its covered end was all the
        estimator got between looks 24 frames apart (unseen cable 68723: Green pulled
        out of its groove under Black, seen sure 100 px on once every 0.4 s, the jump
        never confirmed; the cable was done with Green out). Only a sure end is
        followed: an unsure one found beyond (where seated Red's body dived under
        Green, 0.30) was read there as an open end by the window, a doubt at home, and
        Red was called out (unseen cable 69188: `reseat_limit:0`)."""
        for i, t in enumerate(tips):
            k = self._out_beyond[i]
            if k is None or k == self._frame_no:    # not followed, or found this frame
                continue
            sure = t.visible and not t.at_gripper and t.confidence >= self.keep_confidence
            self._out_beyond[i] = self._frame_no if sure else None

    def _covered_due(self, tips: list[WireTip | None], searching: bool) -> list[int]:
        """The wires tracked to an end that runs on under another wire, due a look on
        the whole frame: the wire may come out beyond it, its own end in the open
        (unseen cable 57070: Green pulled out of its groove under Black, tracked at its
        groove at 0.3 for good while its end lay 100 px on, found at 0.84 by the
        whole-frame search). Along with a search for another wire (`searching`: the
        frame is binned and segmented anyway), else every COVERED_SEARCH_EVERY frames:
        most such ends are a seated wire's under the wires laid over it later, and a
        search of its own for each made the closed loop ~10 % slower."""
        return [i for i, t in enumerate(tips)
                if t is not None and t.covered
                and (searching
                     or self._frame_no - self._covered_searched[i] >= COVERED_SEARCH_EVERY)]

    def _recheck_looked(self, found: WireTip) -> int:
        """The frame a covered end's whole-frame look counts as taken on: this one,
        unless the path ran into the gripper's silhouette — its end was not seen, so
        it is looked for again LOST_SEARCH_EVERY frames on, as a wire not found is
        (unseen cable 68723: Green pulled out of its groove, its end under the gripper
        on its way home at the one look; the next was due 0.4 s on, after the cell had
        been called done with Green out)."""
        if found.at_gripper:
            return self._frame_no - COVERED_SEARCH_EVERY + LOST_SEARCH_EVERY
        return self._frame_no

    def _comes_out_beyond(self, covered: WireTip, found: WireTip) -> bool:
        """Whether the whole-frame search's end `found` is the wire coming out beyond
        the cover its tracked end `covered` runs under: surer, and more than two wire
        widths from it. Nearer, it is the same end read without the window's view of
        the crossing: seated Red, tracked at its groove under White (0.27), was read
        17 px off at 1.0 by the search, called out and re-seated until `reseat_limit`
        (unseen cable 62474)."""
        if not found.visible or found.at_gripper or found.confidence <= covered.confidence:
            return False
        far = 2.0 * self.wire_width_px
        return (found.x - covered.x) ** 2 + (found.y - covered.y) ** 2 > far * far

    def _held_look_due(self, tips: list[WireTip | None], held: int | None,
                       searching: bool) -> list[int]:
        """[held] when the wire in the shut jaws, reported at them, is due a look on the
        whole frame: along with a search for another wire, else every HELD_LOOK_EVERY
        frames. The jaws cover a held tip; only the whole frame shows the wire still
        lying where it was, not taken up (`_left_behind`)."""
        if held is None:
            return []
        t = tips[held]
        if t is None or not t.at_gripper:
            return []
        if searching or self._frame_no - self._held_looked >= HELD_LOOK_EVERY:
            return [held]
        return []

    def _left_behind(self, held: int, found: WireTip, gripper_px) -> bool:
        """Whether the whole-frame look found the held wire still lying where it was
        seen before the jaws shut: sure, clear of the gripper, and within two wire
        widths of that last sighting. The jaws then hold another wire, or nothing
        (unseen cable 75094: White, lost and unseen under Black, its end 10 px from
        Black's, was caught by jaws shut on Black's end, carried into Black's groove
        and released there; Black, reported in the jaws all the while, was seen lying
        where it was at 0.94 by the whole frame, then taken to its taken groove again
        and again until `reseat_limit`)."""
        seen = self._seen[held]
        if (seen is None or gripper_px is None or not found.visible or found.at_gripper
                or found.confidence < self.keep_confidence):
            return False
        sx, sy = seen[0], seen[1]
        if self.lens is not None:      # the sighting is kept in pinhole px, found is raw
            sx, sy = self.lens.distort([(sx, sy)])[0]
        near = 2.0 * self.wire_width_px
        clear = self.near_gripper_px
        return ((found.x - sx) ** 2 + (found.y - sy) ** 2 <= near * near
                and (found.x - gripper_px[0]) ** 2 + (found.y - gripper_px[1]) ** 2
                > clear * clear)

    def _search_due(self, i: int) -> bool:
        """Whether wire i is due a whole-frame search: found by the last one, or not
        looked for on the whole frame for LOST_SEARCH_EVERY frames."""
        missed = self._missed_at[i]
        return missed is None or self._frame_no - missed >= LOST_SEARCH_EVERY

    def _doubt_near_gripper(self, tips: list[WireTip], gripper_px, held: int | None) -> None:
        """Lower the confidence of loose wires' tips near the gripper (raw pixels):
        as the gripper closes in on a tip, its silhouette and shadow eat the wire's
        end first, and the tip seen moves back along the wire (~12 px at 1 wire width
        from the silhouette, measured). The estimator keeps the tip seen before."""
        gx, gy = float(gripper_px[0]), float(gripper_px[1])
        r2 = self.near_gripper_px ** 2
        for i, t in enumerate(tips):
            if i == held or not t.visible or t.at_gripper:
                continue
            if (t.x - gx) ** 2 + (t.y - gy) ** 2 < r2:
                t.confidence *= NEAR_GRIPPER_CONFIDENCE

    def _drop_roots(self, tips: list[WireTip]) -> None:
        """An end found at the sheath (raw pixels, within a wire's width of its box) is
        where the wire comes out of it, not its tip: the path from the sheath stopped
        short (at a crossing it could not bridge), and the farthest point of the piece
        it had was the root. Reported, it was sure (0.76) and 300 px from the truth:
        a seated White taken for out, grasped at its root and pulled out of its groove
        (unseen cable 62248). Not seen, rather than seen there."""
        for i, t in enumerate(tips):
            if t.visible and not t.at_gripper and self._at_sheath(t.x, t.y):
                tips[i] = WireTip(t.color, None, None, False, 0.0)

    def _doubt_at_picture_edge(self, tips: list[WireTip], shape) -> None:
        """An end within a wire's width of the image's border (raw pixels) is where the
        wire leaves the picture, not its tip: at most EDGE_OF_PICTURE_CONFIDENCE.
        (Unseen bench vision cable 13036: Red's path from the sheath bridged along
        Black, laid over it, to a neighbouring cable's wire entering the view, and its
        end was read where that wire left the picture, 722 px from Red's tip, at 0.53.)"""
        h, w = shape[:2]
        m = self.wire_width_px
        for t in tips:
            if t.visible and not t.at_gripper and (
                    t.x < m or t.y < m or t.x > w - 1 - m or t.y > h - 1 - m):
                t.confidence = min(t.confidence, EDGE_OF_PICTURE_CONFIDENCE)

    def _undistort(self, tips: list[WireTip]) -> None:
        """Tips and their directions from raw to pinhole pixels (a direction through
        a point a few wire widths along it)."""
        seen = [t for t in tips if t.visible]
        if not seen:
            return
        pts = [(t.x, t.y) for t in seen]
        ahead = [(t.x + 40.0 * (t.ux or 0.0), t.y + 40.0 * (t.uy or 0.0)) for t in seen]
        und = self.lens.undistort(pts + ahead)
        for k, t in enumerate(seen):
            (x, y), (ax, ay) = und[k], und[k + len(seen)]
            t.x, t.y = float(x), float(y)
            if t.ux is not None:
                n = math.hypot(ax - x, ay - y)
                if n > 0.0:
                    t.ux, t.uy = float((ax - x) / n), float((ay - y) / n)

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
        return cv2.cvtColor(self._normalised(bgr), cv2.COLOR_BGR2Lab)

    def _normalised(self, bgr: np.ndarray) -> np.ndarray:
        # one 3-channel table lookup: no split into channels and merge back
        return cv2.LUT(bgr, self._luts)

    def _normalise_to(self, table_bgr: np.ndarray) -> None:
        """Take `table_bgr` as this frame's table: the normalising tables, and the
        boxes for clipped pixels, which depend on what the normalisation makes of a
        saturated one."""
        self._table = table_bgr
        self._luts = _lut3(normalise_lut(table_bgr))
        saturated = cv2.cvtColor(self._normalised(np.full((1, 1, 3), 255, np.uint8)),
                                 cv2.COLOR_BGR2Lab).reshape(3)
        self._clipped_bounds = {k: b for k, c in enumerate(self.colors.wires)
                                if (b := c.clipped_bounds(saturated)) is not None}

    def lab_image(self, image: np.ndarray) -> np.ndarray:
        """The whole frame as the detector classifies it (binned, normalised Lab):
        what colours are taught from (cellctl.vision.colors.ColorTable.teach)."""
        self._check(image)
        bgr = self._binned(image)
        self._normalise_to(background_bgr(bgr))
        return self._lab(bgr)

    def _reacquire(self, image, todo: list[int], g) -> dict[int, WireTip]:
        """The whole frame, binned 2×2: all wires' masks, the sheath, then the tips."""
        bgr = self._binned(image)
        self._normalise_to(background_bgr(bgr))
        norm = self._normalised(bgr)
        lab = cv2.cvtColor(norm, cv2.COLOR_BGR2Lab)
        banded = self._bands(lab, bgr)
        raw = [self._clean(b, g, scale=2) for b in banded]
        union_raw = np.bitwise_or.reduce(raw) if raw else np.zeros(lab.shape[:2], np.uint8)
        if self._sheath_at is None or self._frame_no - self._sheath_at >= SHEATH_EVERY:
            self._locate_sheath(lab, union_raw)
            self._sheath_at = self._frame_no
        # Only the box around what is in the wires' colours (and the sheath exit and the
        # gripper) is searched: the rest of the frame is table.
        start = (self.sheath_px - 0.5) / 2.0
        x0, y0, x1, y1 = _search_box(union_raw, start, g, self.grip_r_bin,
                                     pad=int(3 * CELL + 8 * self.r_bin))
        origin = np.array([x0, y0], float)
        raw = [np.ascontiguousarray(m[y0:y1, x0:x1]) for m in raw]
        banded = [m[y0:y1, x0:x1] for m in banded]
        union_raw = np.ascontiguousarray(union_raw[y0:y1, x0:x1])
        norm = np.ascontiguousarray(norm[y0:y1, x0:x1])
        g_box = None if g is None else np.asarray(g, float) - origin
        gripper = self._gripper_disk(union_raw.shape, g_box)
        out = {}
        for i in todo:
            # what may lie over this wire: the other wires, the gripper
            cover = cv2.bitwise_and(union_raw, cv2.bitwise_not(raw[i]))
            mask = wire_evidence(raw[i], self.r_bin, cover)
            if gripper is not None:
                cover |= gripper
            end = free_end(mask, start - origin, cover)
            if end is None:
                out[i] = WireTip(self.colors.wires[i].name, None, None, False, 0.0)
                continue
            (ex, ey), back = end
            if g_box is not None and math.hypot(ex - g_box[0], ey - g_box[1]) <= (
                    self.grip_r_bin + 2.0 * CELL):
                # the wire's path ends at the gripper's silhouette: it runs on under it
                out[i] = WireTip(self.colors.wires[i].name, 2.0 * g[0] + 0.5,
                                 2.0 * g[1] + 0.5, True, 0.5, at_gripper=True)
                continue
            lying = self._lying_over_end(union_raw, mask, banded, i)
            tip = self._refine_end(i, mask, norm, ex, ey, back, g_box, others=lying,
                                   origin=origin)
            if tip.visible and self._at_sheath(tip.x, tip.y):
                tip = self._end_apart_from_sheath(i, mask, norm, start - origin, g_box,
                                                  lying, origin)
            out[i] = tip
        return out

    def _lying_over_end(self, union_raw: np.ndarray, mask: np.ndarray,
                        banded: list[np.ndarray], i: int) -> np.ndarray:
        """What may lie over the end of wire i (evidence `mask`), cleaned: every wire's
        cleaned colour but this evidence — its own colour beyond it counts too (the
        wire runs on there: unseen cable 64346, Red's evidence cut short beside held
        White) — and the others' bands (_lying_over). The evidence is taken out before
        the small pieces are: joined to it, the bare conductor beyond its end, in
        white's band, was a piece big enough to lie over that end (unseen cable 81531:
        Green, out of the jaws, read covered by its own tin on every look)."""
        beyond = cv2.bitwise_and(union_raw, cv2.bitwise_not(mask))
        return lying_wires(beyond, self.r_bin) | self._lying_over(banded, i)

    def _lying_over(self, banded: list[np.ndarray], i: int) -> np.ndarray:
        """What may lie over wire i's end: the other wires in their colours' bands as
        they are, before the median that cleans a wire's own mask — as the tracking
        window tests it. The median drops a black tube's two-pixel dark rims on a dark
        fixture (its highlight is in no band), and a wire diving under it was read
        as ending there, sure (unseen cables 64002, 64013: a seated White read 80-100 px
        off its groove, re-seated until `reseat_limit`)."""
        return lying_wires(_others_than(banded, i), self.r_bin)

    def _end_apart_from_sheath(self, i: int, mask: np.ndarray, norm: np.ndarray, start,
                               g, others, origin) -> WireTip:
        """Wire i's end when the path from the sheath got no farther than its root:
        the far extremity of the largest piece of its mask clear of the sheath, as
        ROOTLESS_CONFIDENCE at most — a place to grasp a wire never seen, and nothing
        more for one seen before (unseen cable 62424: Red's root at the sheath, then
        a crossing the path could not bridge; not seen at all, the cell waited for it
        until its timeout)."""
        name = self.colors.wires[i].name
        n_cc, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        # the grown sheath box on the binned search box
        bx0, by0, bx1, by1 = self._sheath_box_grown()
        sx0, sy0 = bx0 / 2.0 - origin[0], by0 / 2.0 - origin[1]
        sx1, sy1 = bx1 / 2.0 - origin[0], by1 / 2.0 - origin[1]
        best, best_area = None, 4.0 * self.r_bin * self.r_bin
        for k in range(1, n_cc):
            x, y, w, h, area = stats[k]
            touches_sheath = x <= sx1 and x + w >= sx0 and y <= sy1 and y + h >= sy0
            if not touches_sheath and area > best_area:
                best, best_area = k, area
        if best is None:
            return WireTip(name, None, None, False, 0.0)
        piece = labels == best
        ys, xs = np.nonzero(piece)
        near, far = _extremities(xs, ys, float(start[0]), float(start[1]))
        tip = self._refine_end(i, piece.astype(np.uint8) * 255, norm,
                               float(xs[far]), float(ys[far]),
                               (float(xs[near]), float(ys[near])), g, others=others,
                               origin=origin)
        if tip.visible and not tip.at_gripper:
            tip.confidence = min(tip.confidence, ROOTLESS_CONFIDENCE)
        return tip

    def _sheath_box_grown(self) -> tuple[float, float, float, float]:
        """The sheath's box (raw px) grown by a wire's width: where no end is a tip."""
        x0, y0, x1, y1 = self.sheath_box_px
        m = self.wire_width_px
        return x0 - m, y0 - m, x1 + m, y1 + m

    def _at_sheath(self, x: float, y: float) -> bool:
        """Whether the raw point (x, y) lies in the grown sheath box (once the sheath
        has been seen)."""
        if self.sheath_box_px is None:
            return False
        x0, y0, x1, y1 = self._sheath_box_grown()
        return x0 <= x <= x1 and y0 <= y <= y1

    def _refine_end(self, i: int, m: np.ndarray, norm: np.ndarray, ex: float, ey: float,
                    back, g, others: np.ndarray | None = None, origin=(0.0, 0.0)) -> WireTip:
        """The sub-pixel tip from the binned mask around the free end found on the grid;
        the path's last steps give the heading (they may be a jump across a gap, so
        only as a hint: the wire's own pixels give the direction). `origin`: where the
        mask's pixel (0, 0) lies on the binned frame."""
        ox, oy = origin
        name = self.colors.wires[i].name
        r = self.r_bin
        half = int(3 * CELL + 7 * r)     # the tip may lie six radii behind (tip.py)
        x0, y0 = max(0, int(ex) - half), max(0, int(ey) - half)
        sub = _pieces_near(m[y0: int(ey) + half + 1, x0: int(ex) + half + 1],
                           ex - x0, ey - y0, END_PIECE_R * r)
        ys, xs = np.nonzero(sub)
        if len(xs) < max(3.0, 0.5 * r * r):
            return WireTip(name, None, None, False, 0.0)
        end = insulation_end(xs + x0, ys + y0, ex, ey, ex - back[0], ey - back[1], r, norm)
        conf = end.fill
        if g is not None and touches(end.band_xs, end.band_ys, g[0], g[1],
                                     self.grip_r_bin + 1.5):
            return WireTip(name, 2.0 * (g[0] + ox) + 0.5, 2.0 * (g[1] + oy) + 0.5, True,
                           0.6 * conf, at_gripper=True)
        covered = _runs_under(others, m, end, r)
        if covered:
            conf *= COVERED_END_CONFIDENCE
        return WireTip(name, 2.0 * (end.tx + ox) + 0.5, 2.0 * (end.ty + oy) + 0.5, True, conf,
                       ux=end.ux, uy=end.uy, covered=covered)

    def _track(self, image, i: int, p, g) -> WireTip | None:
        if g is not None:
            pb = (np.asarray(p, float) - 0.5) / 2.0
            if math.hypot(pb[0] - g[0], pb[1] - g[1]) <= self.grip_r_bin:
                # the expected tip lies under the gripper: occluded there, or the grasp
                # point if held (decided in detect); no whole-frame search for it
                name = self.colors.wires[i].name
                return WireTip(name, 2.0 * g[0] + 0.5, 2.0 * g[1] + 0.5, True, 0.5,
                               at_gripper=True)
        window = self._window(image, i, p)
        if window is None:
            return None
        c0, r0, c1, r1 = window
        pixels = image[r0:r1, c0:c1]
        g_near = self._gripper_near(g, window)
        memo = self._memo[i]
        if memo is not None and memo.still_valid(window, pixels, g_near, self._luts,
                                                 self._frame_no):
            return memo.kept_tip()
        tip = self._track_in(image, i, p, g, window)
        keep = tip is not None and (tip.at_gripper or tip.confidence >= self.keep_confidence)
        self._memo[i] = WindowMemo(window, pixels.copy(), g_near, self._luts,
                                   self._frame_no, tip) if keep else None
        return None if tip is None else dataclasses.replace(tip)

    def _window(self, image, i: int, p) -> tuple[int, int, int, int] | None:
        """Wire i's tracking window around p (full-res c0, r0, c1, r1, even corner),
        None off the image. It stays where it was while p stays within two pixels of
        the tip it gave, so that a still wire's window does not step with the noise."""
        memo = self._memo[i]
        if memo is not None and memo.tip.x is not None and not memo.tip.at_gripper and (
                abs(p[0] - memo.tip.x) <= 2.0 and abs(p[1] - memo.tip.y) <= 2.0):
            return memo.window
        w = self.window
        h_img, w_img = image.shape[:2]
        c0, r0 = max(0, int(p[0]) - w) & ~1, max(0, int(p[1]) - w) & ~1
        c1, r1 = min(w_img, int(p[0]) + w), min(h_img, int(p[1]) + w)
        if c1 - c0 < 8 or r1 - r0 < 8:
            return None
        return c0, r0, c1, r1

    def _gripper_near(self, g, window) -> tuple[float, float] | None:
        """The gripper's binned position if its disk (and the margin its tests use)
        reaches the window, else None: where it is then does not matter here."""
        if g is None:
            return None
        c0, r0, c1, r1 = window
        reach = self.grip_r_bin + 3.0   # the disk masked, and the touch test's margin
        if (g[0] < c0 / 2 - reach or g[0] > c1 / 2 + reach or g[1] < r0 / 2 - reach
                or g[1] > r1 / 2 + reach):
            return None
        return float(g[0]), float(g[1])

    def _track_in(self, image, i: int, p, g, window) -> WireTip | None:
        """Wire i's tip in its tracking window, worked out from the pixels."""
        c0, r0, c1, r1 = window
        h_img, w_img = image.shape[:2]
        bgr = self._binned(image, r0, c0, r1, c1)
        norm = self._normalised(bgr)
        lab = cv2.cvtColor(norm, cv2.COLOR_BGR2Lab)
        banded = self._bands(lab, bgr)
        gw = None if g is None else g - [c0 / 2, r0 / 2]
        m = self._clean(banded[i], gw, scale=2)
        others = _others_than(banded, i)   # does this one run on under them?
        m = wire_evidence(m, self.r_bin, cv2.bitwise_and(others, cv2.bitwise_not(m)))
        others = lying_wires(others, self.r_bin)
        # the window's sides that are the image's own edges: a wire meets those where it
        # leaves the picture, not where it enters the window
        open_sides = (c0 > 0, r0 > 0, c1 < w_img, r1 < h_img)   # left, top, right, bottom
        return self._tip_from_mask(i, m, norm, c0 // 2, r0 // 2, g,
                                   window=(m.shape[1], m.shape[0]), scale=2, predicted=p,
                                   others=others, open_sides=open_sides)

    def _bands(self, lab: np.ndarray, bgr: np.ndarray) -> list[np.ndarray]:
        """Each wire colour's pixels (255) in a normalised Lab image; `bgr` is the same
        image before normalisation, where a clipped channel shows (colors.CLIP_DN)."""
        banded = [cv2.inRange(lab, lo, hi) for lo, hi in self._bounds]
        if self._clipped_bounds:
            clipped = cv2.inRange(bgr, (CLIP_DN, 0, 0), (255, 255, 255))
            clipped |= cv2.inRange(bgr, (0, CLIP_DN, 0), (255, 255, 255))
            clipped |= cv2.inRange(bgr, (0, 0, CLIP_DN), (255, 255, 255))
            for k, (lo, hi) in self._clipped_bounds.items():
                banded[k] |= cv2.inRange(lab, lo, hi) & clipped
        return banded

    def _gripper_disk(self, shape, g) -> np.ndarray | None:
        """The gripper's disk (as masked out, and a little more) on a binned image."""
        if g is None:
            return None
        disk = np.zeros(shape, np.uint8)
        cv2.circle(disk, (round(g[0]), round(g[1])), round(self.grip_r_bin + 2.0), 255, -1)
        return disk

    def _clean(self, m: np.ndarray, g, scale: int) -> np.ndarray:
        # A 3×3 median, not an opening: it drops specks and the one-pixel rings that
        # anti-aliased edges leave in a colour's band (the fixture's slots in black's),
        # and keeps the three or four pixels of black below its tube's highlight,
        # which an opening breaks into dots under sensor noise.
        m = cv2.medianBlur(m, 3)
        if g is not None:
            r = self.grip_r_bin * 2.0 / scale
            cv2.circle(m, (round(g[0]), round(g[1])), round(r), 0, -1)
        return m

    def _locate_sheath(self, lab, wires_union) -> None:
        """Where the wires leave the sheath: the sheath's point nearest the wires' mean.

        On every other binned pixel (4 full-res px apart): the exit point is the
        graph search's start, which needs the right cell (16 full-res px), not a
        sub-pixel point, and a quarter of the pixels is a quarter of the time."""
        lo, hi = self._sheath_bounds
        s = cv2.medianBlur(cv2.inRange(np.ascontiguousarray(lab[::2, ::2]), lo, hi), 3)
        n, labels, stats, _ = cv2.connectedComponentsWithStats(s, connectivity=8)
        if n <= 1:
            return  # not seen: keep the last (or configured) exit point
        k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[k, cv2.CC_STAT_AREA] < 50:
            return
        x0, y0 = stats[k, cv2.CC_STAT_LEFT], stats[k, cv2.CC_STAT_TOP]
        x1, y1 = x0 + stats[k, cv2.CC_STAT_WIDTH], y0 + stats[k, cv2.CC_STAT_HEIGHT]
        ys, xs = np.nonzero(labels[y0:y1, x0:x1] == k)
        wy, wx = np.nonzero(wires_union[::4, ::4])
        if len(wx) == 0:
            return
        # both grids subsample binned pixels: every 4th there is every 2nd here
        mx, my = 2.0 * wx.mean(), 2.0 * wy.mean()
        j = int(np.argmin((xs + x0 - mx) ** 2 + (ys + y0 - my) ** 2))
        # pixel i here is binned pixel 2i, whose centre is full-res 4i + 0.5
        self.sheath_px = np.array([4.0 * (xs[j] + x0) + 0.5, 4.0 * (ys[j] + y0) + 0.5])
        self.sheath_box_px = (4.0 * x0, 4.0 * y0, 4.0 * x1, 4.0 * y1)

    def _tip_from_mask(self, i: int, m: np.ndarray, norm: np.ndarray, ox: int, oy: int, g,
                       window: tuple[int, int], scale: int, predicted,
                       others: np.ndarray | None = None,
                       open_sides=(True, True, True, True)) -> WireTip | None:
        """Tip of wire i in a tracking window's mask m, whose pixel (0, 0) is (ox, oy)
        on an image of `scale` full-res px per pixel; g the gripper on that image;
        `predicted` the full-res tip the window was placed around.
        None when the tip is not in the window (the caller re-acquires)."""
        name = self.colors.wires[i].name
        r = self.r_bin * 2.0 / scale
        min_px = max(3.0, 0.5 * r * r)
        off = (scale - 1) / 2.0    # full-res position of a pixel is scale·i + off
        ww, wh = window
        # Only the piece of mask the predicted tip is on: a window also holds bits of
        # other things in the colour's band (the fixture's slot edges for black).
        n_cc, labels = cv2.connectedComponents(m, connectivity=8)
        if n_cc <= 1:
            return None
        ys, xs = np.nonzero(labels)
        px, py = (predicted[0] - off) / scale - ox, (predicted[1] - off) / scale - oy
        d2 = (xs - px) ** 2 + (ys - py) ** 2
        j = int(np.argmin(d2))
        if d2[j] > (3.0 * r) ** 2:
            return None
        piece = labels[ys, xs] == labels[ys[j], xs[j]]
        xs, ys = xs[piece], ys[piece]
        if len(xs) < min_px:
            return None
        # Where the wire comes into the window, from the sheath's side: its pixels on
        # the window's edge. Entering along more than ~two widths of edge, it crosses
        # the window or runs along its edge: no clear end here, re-acquire.
        left, top, right, bottom = open_sides
        edge = (((xs <= 0) & left) | ((ys <= 0) & top) | ((xs >= ww - 1) & right)
                | ((ys >= wh - 1) & bottom))
        if edge.any():
            exs, eys = xs[edge], ys[edge]
            if math.hypot(np.ptp(exs), np.ptp(eys)) > 5.0 * r:
                return None
            ex, ey = float(exs.mean()), float(eys.mean())
            # The end: the piece's pixel farthest from the entry, heading away from it.
            far = int(np.argmax((xs - ex) ** 2 + (ys - ey) ** 2))
        else:
            # The whole piece lies inside (a bit of wire seen between a cover and its
            # end): of its two extremities, the one nearer the predicted tip, heading
            # away from the other.
            far, other = _extremities(xs, ys, px, py)
            ex, ey = float(xs[other]), float(ys[other])
        fx, fy = float(xs[far]), float(ys[far])
        end = insulation_end(xs, ys, fx, fy, fx - ex, fy - ey, r, norm)
        if len(end.band_xs) == 0:
            return None
        bx, by = end.band_xs.mean(), end.band_ys.mean()
        # The wire runs on past the window's edge: the tip is not in this window. Within
        # a wire's radius of the edge, not only on it: where the wire leaves across a
        # corner, the sliver of it left in the window is too narrow for wire_evidence,
        # and the piece seems to end a radius short of the edge (unseen cable 74898:
        # Black, out of its groove, tracked around the groove and read 57 px short of
        # its tip where it left the dark fixture; grasped there, carried with its tip
        # 3 mm beyond the jaws, released off its groove six times). The piece's far
        # pixel too: the tip worked out from the sections behind it may lie farther in.
        if (_near_open_side(bx, by, ww, wh, open_sides, 1.5)
                or _near_open_side(end.tx, end.ty, ww, wh, open_sides, r)
                or _near_open_side(fx, fy, ww, wh, open_sides, r)):
            return None
        conf = end.fill
        if g is not None:
            # The wire's far end touches the gripper's silhouette: the wire runs on under
            # it (held, or occluded), so its own end is not what we see.
            rg = self.grip_r_bin * 2.0 / scale
            if touches(end.band_xs, end.band_ys, g[0] - ox, g[1] - oy, rg + 1.5):
                gx, gy = scale * g[0] + off, scale * g[1] + off
                return WireTip(name, gx, gy, True, 0.6 * conf, at_gripper=True)
        covered = _runs_under(others, m, end, r)
        if covered:
            conf *= COVERED_END_CONFIDENCE
        return WireTip(name, scale * (end.tx + ox) + off, scale * (end.ty + oy) + off, True,
                       conf, ux=end.ux, uy=end.uy, covered=covered)


def _near_open_side(x: float, y: float, ww: int, wh: int, open_sides, margin: float
                    ) -> bool:
    """(x, y) lies within `margin` of one of the window's open sides (left, top,
    right, bottom: those that are not the image's own edges)."""
    left, top, right, bottom = open_sides
    return ((left and x < margin) or (top and y < margin)
            or (right and ww - 1 - x < margin) or (bottom and wh - 1 - y < margin))


def _others_than(masks: list[np.ndarray], i: int) -> np.ndarray:
    """The union of every mask but wire i's: the other wires, in their colours' bands."""
    others = np.zeros_like(masks[i])
    for j, m in enumerate(masks):
        if j != i:
            others |= m
    return others


def _runs_under(others: np.ndarray | None, m: np.ndarray, end, r: float) -> bool:
    """Whether the end found in mask m runs on under another wire (`others`: what may
    lie over it; None: nothing does)."""
    return others is not None and under_another_wire(others, m, end, r)


def _search_box(mask: np.ndarray, start, g, grip_r: float, pad: int) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1): the box around the mask's pixels, the sheath exit `start` and
    the gripper's disk, grown by `pad` and clipped to the mask."""
    h, w = mask.shape
    x, y, bw, bh = cv2.boundingRect(mask)
    xs, ys = [float(start[0])], [float(start[1])]
    if bw and bh:
        xs += [x, x + bw]
        ys += [y, y + bh]
    if g is not None:
        xs += [g[0] - grip_r, g[0] + grip_r]
        ys += [g[1] - grip_r, g[1] + grip_r]
    return (max(0, int(min(xs)) - pad), max(0, int(min(ys)) - pad),
            min(w, int(max(xs)) + pad + 1), min(h, int(max(ys)) + pad + 1))


def _extremities(xs: np.ndarray, ys: np.ndarray, px: float, py: float) -> tuple[int, int]:
    """(index of the piece's extremity nearer (px, py), index of the other): the pixel
    farthest from the centroid, and the pixel farthest from that one."""
    cx, cy = xs.mean(), ys.mean()
    a = int(np.argmax((xs - cx) ** 2 + (ys - cy) ** 2))
    b = int(np.argmax((xs - xs[a]) ** 2 + (ys - ys[a]) ** 2))
    if (xs[a] - px) ** 2 + (ys[a] - py) ** 2 <= (xs[b] - px) ** 2 + (ys[b] - py) ** 2:
        return a, b
    return b, a


def shared_ends_covered(tips: list[WireTip], width_px: float) -> None:
    """Two wires' ends within `width_px` (a wire's width) of each other: one runs on
    under the other there, and which one is not known — both become covered ends
    (in place). Seated Red ran on under seated White's end; its probes beyond the cap
    found White there on most frames but not all, and three frames read Red at
    White's tip at up to 0.99: called out of its groove and re-seated until
    `reseat_limit` (unseen cable 62456)."""
    seen = [t for t in tips if t.visible and not t.at_gripper]
    near2 = width_px * width_px
    for a, ti in enumerate(seen):
        for tj in seen[a + 1:]:
            if (ti.x - tj.x) ** 2 + (ti.y - tj.y) ** 2 < near2:
                for t in (ti, tj):
                    if not t.covered:
                        t.covered = True
                        t.confidence *= COVERED_END_CONFIDENCE


def predicted_with_seated(predicted, seated, grooves_px) -> np.ndarray:
    """The estimator's predicted tips, with a seated wire it has lost (NaN: its
    sightings were unsure, so none were taken) looked for in its groove: tracked in a
    window there, rather than searched for on the whole frame at every frame."""
    out = np.array(predicted, float, copy=True)
    for i, s in enumerate(seated):
        if s and not np.all(np.isfinite(out[i])):
            out[i] = grooves_px[i]
    return out


def measurements(tips: list[WireTip], min_confidence: float = 0.0,
                 strict=None) -> list[tuple[float, float]]:
    """The tips as the estimator takes them: (x, y), or NaNs for a wire not seen.

    A tip below `min_confidence` (config vision.min_confidence: typically an end that
    runs on under another wire) is dropped for the wires flagged in `strict` and kept
    for the others. The caller flags the seated wires, which such a sighting would call
    out of their grooves, and the wires seen before, which it would pull away from
    where they were seen well; a wire never yet seen keeps it: where it is seen is a
    place to grasp it. strict=None: dropped for every wire."""
    out = []
    for i, t in enumerate(tips):
        # a held wire at the grasp point is where the jaws are, whatever its confidence
        unsure = (t.confidence < min_confidence and not t.at_gripper
                  and (strict is None or strict[i]))
        out.append((t.x, t.y) if t.visible and not unsure else (math.nan, math.nan))
    return out


class SteadySightings:
    """Measurement rows (`measurement_rows`) in which an unsure tip seen in one place
    for `frames` frames counts as sure for a wire held to sure sightings (seated, or
    seen well before). A wire lying on the dark fixture shows one silhouette edge and
    little contrast (confidence 0.1-0.45, with the noise): never sure, its sightings
    were never given to the estimator, and a wire pulled out of the jaws stayed
    "seated" for good (unseen cables 52030, 52051: carried as an empty gripper to the
    groove, then seen lying 110-150 px away, within a pixel, every frame). A frame
    counts towards it when its confidence is above `floor` (0.35): unsure for a reason
    every frame shares — a covered end, a stub, a tip near the gripper (each x0.3, so at
    most 0.3), a sliver of a seated wire beside the wires over it — never does, and
    such a sighting elsewhere does not break the count either (unseen cable 1052: Black
    on the fixture, read 0.45 at its end and 0.14 a few pixels off, frame about frame,
    and the cell went home with it out); a sighting above the floor more than
    `radius_px` from the mean of those counted starts the count again (one edge on a
    dark fixture gives the end within ±4 px, not one).

    Far from its groove (`grooves_px`, more than `far_px`), a seated wire's sighting
    that is neither covered nor in the jaws counts from `far_floor` (0.2) up: no sliver
    of a seated wire lies there, and a wire pulled out and lying still reads 0.24-0.30
    where the end meets the fixture's edge or a groove's end (unseen cables 62100,
    62126: sure of nothing, the cell went home with the wire out)."""

    # the most a tip scaled down for such a reason can have
    UNSURE_FOR_GOOD = max(COVERED_END_CONFIDENCE, STUB_CONFIDENCE, NEAR_GRIPPER_CONFIDENCE)
    # a frame counts above this: a seated wire's sliver beside the wires over it reads
    # about as much (0.30-0.31, unseen cable 59120: steady, taken for out, re-grasped)
    COUNTS_ABOVE = UNSURE_FOR_GOOD + 0.05

    FAR_PX = 60.0
    FAR_FLOOR = 0.2

    def __init__(self, n_wires: int, min_confidence: float,
                 floor: float = COUNTS_ABOVE, frames: int = 12, radius_px: float = 8.0,
                 grooves_px=None, far_px: float = FAR_PX, far_floor: float = FAR_FLOOR):
        self.min_confidence = min_confidence
        self.floor = floor
        self.grooves_px = None if grooves_px is None else np.asarray(grooves_px, float)
        self.far2 = far_px * far_px
        self.near2 = (0.5 * far_px) ** 2   # a seated wire's end seen this near: in its groove
        self.far_floor = far_floor
        self.frames = frames            # 0.2 s at 60 fps
        self.radius2 = radius_px * radius_px
        self._at: list[tuple[float, float] | None] = [None] * n_wires
        self._count = [0] * n_wires
        self._frame = 0
        # per wire: where and when its end was last seen covered, and how often it was
        # seen there covered and clear since (`_cover_remembered`)
        self._covered = [_CoveredEnd() for _ in range(n_wires)]
        # per wire: taken for seated by the controller, and whether its end has been
        # seen in its groove since (`unseen_in_groove`)
        self._seated = [False] * n_wires
        self._seen_in_groove = [False] * n_wires
        self._seen_off_at: list[int | None] = [None] * n_wires   # frame, uncovered, far

    def forget(self) -> None:
        """A new cable."""
        self._at = [None] * len(self._at)
        self._count = [0] * len(self._count)
        self._covered = [_CoveredEnd() for _ in self._covered]
        self._seated = [False] * len(self._seated)
        self._seen_in_groove = [False] * len(self._seen_in_groove)
        self._seen_off_at = [None] * len(self._seen_off_at)

    SEEN_OFF_FRAMES = 30    # 0.5 s at 60 fps

    def unseen_in_groove(self, i: int) -> bool:
        """Whether wire i is taken for seated while its end has not been seen in its
        groove (within half of `far_px`, at any confidence, covered or not) on any
        frame since it was, and has been seen, uncovered, more than `far_px` from it
        within SEEN_OFF_FRAMES. The controller seats a wire when the jaws open over its
        groove; one that was not in them, or sprang out as they opened, lies elsewhere
        (unseen cable 79149: Black, caught a millimetre behind its tip and released
        with its tip 30 px short of its groove, sprang back to lie on the dark fixture
        110 px away, read there at 0.04-0.15 only, and the cell went home with it
        out). Not a wire seen nowhere: a black one in its dark groove slot can show
        nothing at all, and doubted, it was called out and seated again until
        `reseat_limit` (unseen cable 79000, on a build that doubted that too: 21 more
        failures in 800 cables)."""
        seen_off = self._seen_off_at[i]
        return (self._seated[i] and not self._seen_in_groove[i] and seen_off is not None
                and self._frame - seen_off <= self.SEEN_OFF_FRAMES)

    def _groove_d2(self, i: int, t: WireTip) -> float:
        """Squared distance (px²) of sighting t from wire i's groove."""
        gx, gy = self.grooves_px[i]
        return (t.x - gx) ** 2 + (t.y - gy) ** 2

    def _note_in_groove(self, tips: list[WireTip], seated) -> None:
        """Keep, per seated wire, whether its end was seen in its groove since it was
        seated, and the last frame it was seen uncovered far off it."""
        if seated is None or self.grooves_px is None:
            return
        for i, t in enumerate(tips):
            if not seated[i]:
                self._seated[i] = self._seen_in_groove[i] = False
                self._seen_off_at[i] = None
                continue
            self._seated[i] = True
            if not t.visible or t.at_gripper or self._seen_in_groove[i]:
                continue
            d2 = self._groove_d2(i, t)
            self._seen_in_groove[i] = d2 <= self.near2
            if d2 > self.far2 and not t.covered:
                self._seen_off_at[i] = self._frame

    def counting_off(self, i: int, x: float, y: float, off_px: float) -> bool:
        """Whether wire i's unsure sightings are being counted at a place farther than
        `off_px` from (x, y) (its groove): a promotion may be on its way."""
        at = self._at[i]
        return (self._count[i] > 0 and at is not None
                and (at[0] - x) ** 2 + (at[1] - y) ** 2 > off_px * off_px)

    def _still_in_groove(self, i: int, t: WireTip, seated) -> bool:
        """A seated wire seen at its groove running under the wires laid over it: a
        wire does not end in two places, so an unsure place counted elsewhere is not
        it (unseen cables 72795, 73036: White seen in its groove at 0.22-0.27, covered,
        and on the frames between read at its body's bend 70 px off at 0.45 by the
        whole-frame search; counted, it was called out, re-grasped and released 3 mm
        off until `reseat_limit`). Only a covered sighting: an empty groove's own
        edges may read as a dark wire's end, but not as one running under another."""
        if seated is None or not seated[i] or self.grooves_px is None or not t.covered:
            return False
        return self._groove_d2(i, t) <= self.near2

    def _floor(self, i: int, t: WireTip, seated) -> float:
        """The confidence above which wire i's sighting t counts."""
        if seated is None or not seated[i] or self.grooves_px is None or t.covered:
            return self.floor
        return self.far_floor if self._groove_d2(i, t) > self.far2 else self.floor

    COVER_MEMORY_FRAMES = 30    # 0.5 s at 60 fps

    def _cover_remembered(self, i: int, t: WireTip, seated) -> WireTip:
        """A seated wire's end seen sure and uncovered where it was seen covered within
        COVER_MEMORY_FRAMES is that covered end still, its cover missed on this frame
        (unseen cable 77905: seated Red, running under White to its groove, read 61 px
        off it where it goes under, covered at 0.3 for 10 frames, then uncovered at 1.0
        for three — taken for out, grasped there by its body, carried and released 3 mm
        off its groove, until `reseat_limit`). Not once the end has been seen there clear
        more often than covered: a wire pulled out of its groove and lying in the open,
        read covered on one frame in seven, stayed "seated" on the frames between
        (unseen cable 81334, varied scenes: Green 446 px from its groove, read there at
        1.0, and the cell went home with it out)."""
        if not t.visible or t.at_gripper:
            return t
        c = self._covered[i]
        here = c.holds(t.x, t.y, self._frame - self.COVER_MEMORY_FRAMES, self.radius2)
        if t.covered:
            c.seen_covered(t.x, t.y, self._frame, again=here)
            return t
        if seated is None or not seated[i] or not here or c.seen_clear():
            return t
        return dataclasses.replace(t, covered=True,
                                   confidence=min(t.confidence, COVERED_END_CONFIDENCE))

    def rows(self, tips: list[WireTip], strict, seated=None,
             lost_track=None) -> list[list[float]]:
        """`strict`: the wires held to sure sightings; `seated`: those the controller
        takes for seated (None: none, or no grooves given); `lost_track`: the wires the
        controller lost track of (cellctl.control.TwoLevelController.lost_track), held
        to sure sightings no more (None: none).

        At home the service calls out a wire whose doubt outlasted the wait
        (cellctl.runtime.verdict); still held to sure sightings, its count began again
        at every sighting 8 px from the last and the estimate stayed at the groove:
        beside CPU hogs, unseen cable 1052's Black was grasped at its empty groove,
        released 41 ms later and the cable done with Black lying out. Let go to realign
        another, unseen cable 67403's Black sprang back 200 px, was seen there only
        unsure, and its estimate stayed where the jaws had let it go, inside its groove
        region: done with it out. Not every unseated wire: one whose escape was seen is
        where its estimate went, and holding it to sure sightings keeps misreads away
        from it (unseen cable 67432, lost when that was let go at every unseating)."""
        held_to_sure = list(strict) if lost_track is None else [
            bool(s) and not lost for s, lost in zip(strict, lost_track, strict=True)]
        self._frame += 1
        self._note_in_groove(tips, seated)
        tips = [self._cover_remembered(i, t, seated) for i, t in enumerate(tips)]
        for i, t in enumerate(tips):
            if not t.visible or t.at_gripper or self._still_in_groove(i, t, seated):
                self._at[i], self._count[i] = None, 0
                continue
            at = self._at[i]
            away = at is None or (t.x - at[0]) ** 2 + (t.y - at[1]) ** 2 > self.radius2
            if t.covered and not away:
                # the place counted, seen running on under another wire: a covered end
                # whose cover is not found on every frame (unseen cable 78038: seated
                # White read 95 px off its groove where Green's end lies over it, at
                # 0.22 and 0.07 on alternate frames, counted from the far floor, called
                # out, and chased between two such places until the timeout)
                self._at[i], self._count[i] = None, 0
                continue
            floor = self._floor(i, t, seated)
            if t.confidence <= floor:
                if away:
                    continue        # unsure for good, elsewhere: says nothing either way
            elif away:
                self._at[i], self._count[i] = (t.x, t.y), 0
            if floor < t.confidence < self.min_confidence:
                # the place is the mean of the sightings counted: one edge on a dark
                # fixture puts the end ±4 px from frame to frame
                k = self._count[i] = self._count[i] + 1
                ax, ay = self._at[i]
                self._at[i] = (ax + (t.x - ax) / k, ay + (t.y - ay) / k)
            if self._count[i] >= self.frames:
                held_to_sure[i] = False
        return measurement_rows(tips, self.min_confidence, held_to_sure)


@dataclass
class _CoveredEnd:
    """Where and on which frame a wire's end was last seen covered (frame None: never),
    and how often it was seen at that place covered, and clear (uncovered) since."""

    x: float = 0.0
    y: float = 0.0
    frame: int | None = None
    covered: int = 0
    clear: int = 0

    def holds(self, x: float, y: float, since_frame: int, radius2: float) -> bool:
        """Whether (x, y) is within sqrt(radius2) of the place, seen covered on
        `since_frame` or later."""
        return (self.frame is not None and self.frame >= since_frame
                and (x - self.x) ** 2 + (y - self.y) ** 2 <= radius2)

    def seen_covered(self, x: float, y: float, frame: int, again: bool) -> None:
        """A covered sighting: at the same place (`again`), or at a new one."""
        self.x, self.y, self.frame = x, y, frame
        self.covered, self.clear = (self.covered + 1, self.clear) if again else (1, 0)

    def seen_clear(self) -> bool:
        """A clear sighting at the place; whether clear ones now outnumber covered."""
        self.clear += 1
        return self.clear > self.covered


def measurement_rows(tips: list[WireTip], min_confidence: float = 0.0,
                     strict=None) -> list[list[float]]:
    """The tips as `measurements` gives them, each row extended with the wire's
    direction at its tip and whether it was seen running under the gripper's jaws:
    (x, y, ux, uy, at_jaws), NaN where not measured (at_jaws 0 or 1)."""
    rows = []
    for (x, y), t in zip(measurements(tips, min_confidence, strict), tips, strict=True):
        known = t.ux is not None and not t.at_gripper and x == x
        rows.append([x, y, t.ux if known else math.nan, t.uy if known else math.nan,
                     1.0 if t.at_gripper else 0.0])
    return rows


def _pieces_near(m: np.ndarray, x: float, y: float, radius: float) -> np.ndarray:
    """The pieces of mask m (8-connected) that come within `radius` of (x, y), the
    rest cleared. Around a free end the mask may hold other things of its colour: a
    neighbour's bare conductor in white's band, its tip beyond the end along the
    wire's heading, was taken for the end's farthest point and the tip read there,
    48 px off (bench vision cable 2000)."""
    n, labels = cv2.connectedComponents(m, connectivity=8)
    if n <= 2:
        return m
    near = np.zeros(labels.shape, np.uint8)
    cv2.circle(near, (round(x), round(y)), max(1, round(radius)), 1, -1)
    keep = np.unique(labels[(near > 0) & (labels > 0)])
    return np.where(np.isin(labels, keep), m, 0).astype(np.uint8)


def _lut3(luts: list[np.ndarray]) -> np.ndarray:
    """Three per-channel tables as the (1, 256, 3) table cv2.LUT applies per channel."""
    return np.ascontiguousarray(np.stack(luts, axis=-1).reshape(1, 256, 3))

