"""A wire drawn as a shaded tube with its cut end: round, flat or angled, and the bare
conductor beyond it.

Every shape ends its insulation on the centre line at the polyline's last point T,
the tip the world (and the ground truth) knows: a round end is a half-disk reaching
T; a flat end is a face through T across the wire; an angled one the same face
turned by its angle. Layers, bottom up: the bare conductor, the dark rim (the tube's
silhouette), the body colour, the specular stripe (off the axis, away from the
light, as a cylinder lit from the top-left shows it).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

LIGHT_DIR = np.array([1.0, 1.0]) / math.sqrt(2.0)   # light falls towards +x, +y
_SUB = 16                                           # cv2 fixed-point shift 4
# measured: the half-way edge of OpenCV's anti-aliased shapes lies this far outside their
# geometry (a thick line's round cap; a filled polygon)
LINE_AA_GROWTH_PX = 0.65
POLY_AA_GROWTH_PX = 0.75
RIM_CLEAR_PX = 2.0    # how far short of a cut face the dark rim stops


def _fixed(pts: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(pts) * _SUB).astype(np.int32).reshape(-1, 1, 2)


def trim_end(pts: np.ndarray, d: float) -> np.ndarray:
    """The polyline shortened by arc length d at its end (at least its first point)."""
    if d <= 0:
        return pts
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    left = d
    k = len(pts) - 1
    while k > 0 and seg[k - 1] <= left:
        left -= seg[k - 1]
        k -= 1
    if k == 0:
        return pts[:1]
    a, b = pts[k - 1], pts[k]
    p = b + (a - b) * (left / seg[k - 1])
    return np.vstack([pts[:k], p[None, :]])


def end_direction(pts: np.ndarray) -> np.ndarray:
    d = pts[-1] - pts[-2]
    return d / (np.linalg.norm(d) or 1.0)


def _layer(img, pts, half: float, bgr, cut: str, angle: float) -> None:
    """One layer of the tube, `half` its half-width, ending at pts[-1] in `cut`."""
    th = max(1, round(2 * half))
    if cut == "round" or len(pts) < 2:
        # its round line cap (anti-aliasing included) reaches the tip on the axis
        body = trim_end(pts, half + LINE_AA_GROWTH_PX)
        if len(body) >= 2:
            cv2.polylines(img, [_fixed(body)], False, bgr, th, cv2.LINE_AA, shift=4)
        return
    u = end_direction(pts)
    tip = pts[-1] - POLY_AA_GROWTH_PX * u     # its anti-aliased face then lies at the tip
    n = np.array([-u[1], u[0]])
    body = trim_end(pts, 2.0 * half)    # its round cap stays inside the quad below
    c = body[-1]
    slant = half * math.tan(angle) if cut == "angled" else 0.0
    quad = np.array([c + n * half, tip + n * half + u * slant,
                     tip - n * half - u * slant, c - n * half])
    if len(body) >= 2:
        cv2.polylines(img, [_fixed(body)], False, bgr, th, cv2.LINE_AA, shift=4)
    cv2.fillConvexPoly(img, _fixed(quad), bgr, cv2.LINE_AA, shift=4)


def _stripe_offset(pts: np.ndarray, dist: float) -> np.ndarray:
    """Each point moved `dist` towards the light, across the wire only."""
    u = np.gradient(pts, axis=0)
    u /= np.maximum(np.linalg.norm(u, axis=1, keepdims=True), 1e-9)
    across = -LIGHT_DIR + np.outer(u @ LIGHT_DIR, np.ones(2)) * u
    return pts + dist * across


def draw_tube(img: np.ndarray, pts: np.ndarray, width_px: float, bgr, cut: str = "round",
              angle_rad: float = 0.0, highlight: float = 0.6, conductor_px: float = 0.0,
              conductor_bgr=(62, 118, 192)) -> None:
    """The wire whose centre line is `pts` (px, base first), `width_px` across."""
    half = width_px / 2.0
    if conductor_px > 0:
        u = end_direction(pts)
        cw = max(2, round(0.55 * width_px))
        # its round end (and the anti-aliasing) within the conductor's length
        reach = conductor_px - 0.5 * cw - LINE_AA_GROWTH_PX   # < 0: under the insulation
        core = np.array([pts[-1] - 2.0 * half * u, pts[-1] + reach * u])
        dark = tuple(int(c * 0.55) for c in conductor_bgr)
        shine = tuple(int(min(255, c * 0.7 + 80)) for c in conductor_bgr)
        cv2.polylines(img, [_fixed(core)], False, dark, cw, cv2.LINE_AA, shift=4)
        cv2.polylines(img, [_fixed(core)], False, conductor_bgr, max(1, cw - 2), cv2.LINE_AA,
                      shift=4)
        cv2.polylines(img, [_fixed(_stripe_offset(core, 0.15 * cw))], False, shine,
                      max(1, cw // 4), cv2.LINE_AA, shift=4)
    rim = tuple(int(c * 0.45) for c in bgr)
    # A cut face shows the insulation's colour to its edge: the rim is the tube's
    # silhouette along its sides (and around a round end), so it stops short of a
    # flat or angled face rather than darken its edge.
    rim_end = pts if cut == "round" else trim_end(pts, RIM_CLEAR_PX)
    _layer(img, rim_end, half + 0.5, rim, cut, angle_rad)
    _layer(img, pts, half - 1.5, bgr, cut, angle_rad)
    hi = tuple(int(c + (255 - c) * 0.75 * highlight) for c in bgr)
    stripe = trim_end(_stripe_offset(pts, 0.22 * width_px), half + 1.5)
    if len(stripe) >= 2:
        cv2.polylines(img, [_fixed(stripe)], False, hi, max(1, round(width_px / 5)),
                      cv2.LINE_AA, shift=4)
