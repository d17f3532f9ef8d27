"""Detect only what changed: a tracking window whose pixels are the same as when its
tip was measured, to within the sensor's noise, gives the same tip; it is not worked
out again.

Most windows of the closed loop look at wires that lie still — the seated ones in
their grooves, the loose ones waiting to be grasped — and the tip search in a window
(cellctl.vision.tip) costs about ten times the comparison. The test is on the raw
pixels (Bayer or BGR, before any normalisation): a pixel changed when it moved by
more than CHANGE_DN, several times the frame-to-frame spread of sensor noise (σ of 2–4
DN at 8 bits, ~3–6 DN between two frames); a window changed when more than
CHANGE_PIXELS did (a hot pixel may blink). A sub-pixel shift of a wire's edge that
stays under that threshold moves its tip by less than ~0.3 px, within the noise of
one measurement; and the comparison is with the pixels the tip was measured on, not
the last frame's, so a slow creep adds up until it shows.

A kept tip is measured again after REUSE_FRAMES frames whatever the pixels show, and
whenever the gripper moved near the window, the window moved, or the lighting
normalisation changed by more than LUT_LEVELS levels (it is estimated again from each
whole frame searched: from the same table, with fresh noise, it moves by a level or
so).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np

CHANGE_DN = 30          # a pixel moved by more than this changed
CHANGE_PIXELS = 4       # a window with more changed pixels than this changed
REUSE_FRAMES = 30       # a kept tip is measured again after this many frames (0.5 s)
GRIPPER_MOVED_PX = 0.25   # binned px: the gripper moved near the window
LUT_LEVELS = 2          # a re-estimated normalisation this near the last is the same


@dataclass
class WindowMemo:
    """What one wire's tracking window gave at `frame`: its place and raw pixels, the
    gripper's binned position if it was near, the normalisation in force, the tip."""

    window: tuple[int, int, int, int]    # c0, r0, c1, r1 full-res
    pixels: np.ndarray
    gripper: tuple[float, float] | None
    luts: np.ndarray | None
    frame: int
    tip: object                          # WireTip

    def still_valid(self, window, pixels: np.ndarray, gripper, luts, frame: int) -> bool:
        if (window != self.window or frame - self.frame > REUSE_FRAMES
                or not _same_normalisation(luts, self.luts)):
            return False
        if (gripper is None) != (self.gripper is None):
            return False
        if gripper is not None and max(abs(gripper[0] - self.gripper[0]),
                                       abs(gripper[1] - self.gripper[1])) > GRIPPER_MOVED_PX:
            return False
        return unchanged(pixels, self.pixels)

    def kept_tip(self):
        """A copy of the tip (the caller adjusts its confidence and undistorts it)."""
        return dataclasses.replace(self.tip)


def unchanged(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two crops of raw pixels differ by no more than the sensor's noise."""
    if a.shape != b.shape:
        return False
    diff = cv2.absdiff(a, b)
    return int(np.count_nonzero(diff > CHANGE_DN)) <= CHANGE_PIXELS


def _same_normalisation(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    if a is b:
        return True
    if a is None or b is None:
        return False
    return int(cv2.absdiff(a, b).max()) <= LUT_LEVELS
