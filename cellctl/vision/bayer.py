"""Bayer raw frames: full demosaicing and fast 2×2 binning.

GenICam names a Bayer pattern by its first two pixels (BayerBG8: row 0 is B G B G);
OpenCV names it by the 2×2 cell starting at pixel (1, 1). So GenICam BayerBG8 is
OpenCV's COLOR_BayerRG2BGR — tested against a known frame in tests/test_vision_bayer.py.
"""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.errors import CellctlError

OPENCV_DEMOSAIC = {
    "BayerBG8": cv2.COLOR_BayerRG2BGR,
    "BayerRG8": cv2.COLOR_BayerBG2BGR,
    "BayerGB8": cv2.COLOR_BayerGR2BGR,
    "BayerGR8": cv2.COLOR_BayerGB2BGR,
}
# CLI spelling (docs/design.md 3.1): --bayer BG|RG|GB|GR
SHORT = {"BG": "BayerBG8", "RG": "BayerRG8", "GB": "BayerGB8", "GR": "BayerGR8"}
# (row, col) of B and R in the 2×2 cell of each GenICam pattern; G are the other two
_BR = {"BayerBG8": ((0, 0), (1, 1)), "BayerRG8": ((1, 1), (0, 0)),
       "BayerGB8": ((0, 1), (1, 0)), "BayerGR8": ((1, 0), (0, 1))}


class ImageFormatError(CellctlError, ValueError):
    """An image that cannot be what the configuration says it is."""


def pattern_name(name: str) -> str:
    name = SHORT.get(name, name)
    if name not in OPENCV_DEMOSAIC:
        raise ImageFormatError(f"unknown Bayer pattern {name!r}; use BG, RG, GB or GR")
    return name


def demosaic(raw: np.ndarray, pattern: str) -> np.ndarray:
    """Full-resolution BGR from a single-channel 8-bit raw frame."""
    if raw.ndim != 2 or raw.dtype != np.uint8:
        raise ImageFormatError(f"a Bayer frame is one 8-bit channel, got shape {raw.shape} "
                               f"{raw.dtype}")
    return cv2.cvtColor(raw, OPENCV_DEMOSAIC[pattern_name(pattern)])


def bin2x2(raw: np.ndarray, pattern: str, r0: int = 0, c0: int = 0, r1: int | None = None,
           c1: int | None = None) -> np.ndarray:
    """Half-resolution BGR of the window [r0:r1, c0:c1] (full-res, snapped to even):
    each 2×2 Bayer cell becomes one pixel (B, mean of the two G, R). No interpolation,
    so a window costs a few strided copies."""
    h, w = raw.shape
    r0, c0 = r0 & ~1, c0 & ~1
    r1 = h if r1 is None else min(h, r1) & ~1
    c1 = w if c1 is None else min(w, c1) & ~1
    cell = raw[r0:r1, c0:c1]
    (br, bc), (rr, rc) = _BR[pattern_name(pattern)]
    g1 = (br, 1 - bc)
    g2 = (1 - br, bc)
    out = np.empty(((r1 - r0) // 2, (c1 - c0) // 2, 3), np.uint8)
    out[..., 0] = cell[br::2, bc::2]
    out[..., 2] = cell[rr::2, rc::2]
    # (g1 + g2) / 2 without overflow
    out[..., 1] = ((cell[g1[0]::2, g1[1]::2].astype(np.uint16)
                    + cell[g2[0]::2, g2[1]::2]) >> 1).astype(np.uint8)
    return out
