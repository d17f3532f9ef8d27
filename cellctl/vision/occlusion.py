"""Is a wire's seen end its own end? Tests against what may lie over it.

A wire whose seen end runs into another wire may go on under it: its true end is
hidden, and what is reported is where it disappears, with its confidence scaled by
COVERED_END_CONFIDENCE. The gripper's silhouette is the other cover: an end touching
it runs on under the jaws (cellctl.vision.pipeline decides held or occluded).
All coordinates are mask pixels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import cv2
import numpy as np

from cellctl.vision.wire_end import disk

if TYPE_CHECKING:
    from cellctl.vision.tip import Cap

COVERED_END_CONFIDENCE = 0.3
# binned px past the end where a covering wire is looked for: out to ~3 radii, as a
# covering tube's dark rim and shading (a radius and more) fall outside every colour's
# band and only its body beyond shows in its own
PROBE_STEPS = (1.0, 2.5, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0)
# a piece of another colour's mask with no more than OUTLINE_AWAY_R2 radii squared of
# its pixels beyond OUTLINE_R radii of the wire's own mask runs along its outline (a
# wire lying over the end has a wire's width times its length beyond)
OUTLINE_R = 1.5
OUTLINE_AWAY_R2 = 2.0


def end_covered(others: np.ndarray, own: np.ndarray, tx: float, ty: float, ux: float,
                uy: float, r: float) -> bool:
    """Another wire lies just beyond the end at (tx, ty) (the insulation's end on the
    axis; direction u, radius r): probes 1–14 px past it, on the axis and r/2 either
    side. A covering
    tube shows few pixels in its own colour's band near its edge — a dark rim, then
    its shading, then a highlight — so the probes reach across it."""
    h, w = others.shape
    hits = 0
    for k in PROBE_STEPS:
        fx, fy = tx + k * ux, ty + k * uy
        for s in (-0.5 * r, 0.0, 0.5 * r):
            x, y = round(fx - s * uy), round(fy + s * ux)
            if 0 <= x < w and 0 <= y < h and others[y, x] and not own[y, x]:
                hits += 1
    return hits >= 2


def end_flanked(others: np.ndarray, own: np.ndarray, bxs, bys, r: float) -> bool:
    """Another wire touches the end cap's pixels (bxs, bys) along a wire radius or more
    of its outline: an end cut at a slant by a wire lying over it, which probes
    straight ahead miss."""
    if len(bxs) == 0:
        return False
    h, w = others.shape
    pad = 3
    x0, y0 = max(0, int(bxs.min()) - pad), max(0, int(bys.min()) - pad)
    x1, y1 = min(w, int(bxs.max()) + pad + 1), min(h, int(bys.max()) + pad + 1)
    oy, ox = np.nonzero((others[y0:y1, x0:x1] > 0) & (own[y0:y1, x0:x1] == 0))
    if len(ox) < r:
        return False
    d2 = (ox[:, None] + x0 - bxs[None, :]) ** 2 + (oy[:, None] + y0 - bys[None, :]) ** 2
    return int((d2.min(axis=1) <= pad * pad).sum()) >= r


def under_another_wire(others: np.ndarray, own: np.ndarray, end: Cap, r: float) -> bool:
    """The end found (`end`, cellctl.vision.tip) runs on under another wire: into one
    ahead, along its side, or with the mask running on past the tip beside one — the
    narrowing that ended the insulation may then be the wire going under it by a side,
    not its end (unseen cable 77184: seated Green tapering under Black laid across it
    at a slant; the axis fitted to the taper tilted 26°, and the tip, read on Green's
    far edge 42 px from its groove at 0.73, called it out; the jaws shut on nothing
    there, carried "it" to its groove and home, again and again until
    `reseat_limit`)."""
    if not _touched_by_another(others, own, end, r):
        return False
    return _touched_by_another(_without_own_outline(others, own, r), own, end, r)


def _touched_by_another(others: np.ndarray, own: np.ndarray, end: Cap, r: float) -> bool:
    return (end_covered(others, own, end.tx, end.ty, end.ux, end.uy, r)
            or end_flanked(others, own, end.band_xs, end.band_ys, r)
            or end_flanked(others, own, end.tail_xs, end.tail_ys, r))


def _without_own_outline(others: np.ndarray, own: np.ndarray, r: float) -> np.ndarray:
    """`others` less the pieces that lie all along the wire's own outline, within
    OUTLINE_R radii of its mask but for a few pixels: the wire's soft shadow, or the
    blend of its edge with a dark fixture, in black's band. Another wire lying over
    the end runs on away from it. (Unseen cable 81448: Green thrown out of its groove
    onto the dark fixture, its shadow wrapped round its end read as a wire over it;
    81531: Green pulled out of the jaws to the fixture's edge, the blend along its
    side joined to a groove's rim. Covered on every frame, never sure, each cable was
    called done with Green out.) Only a piece seen whole counts. Computed only for an
    end found touched: one labelling of the mask."""
    near = cv2.dilate(own, disk(OUTLINE_R * r)) > 0
    n, labels = cv2.connectedComponents(cv2.bitwise_and(others, cv2.bitwise_not(own)),
                                        connectivity=8)
    away = np.bincount(labels[~near], minlength=n)
    along_outline = away <= OUTLINE_AWAY_R2 * r * r
    # a piece cut by the mask's border (a tracking window's) may run on away beyond it:
    # seated Black laid over Green's end at a shallow slant lies along Green's outline
    # across a whole window (unseen cable 77184)
    border = np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])
    along_outline[border] = False
    along_outline[0] = False
    if not along_outline.any():
        return others
    return np.where(along_outline[labels], 0, others).astype(others.dtype)


def touches(xs, ys, gx: float, gy: float, radius: float) -> bool:
    """Some of the points lie within `radius` of (gx, gy)."""
    if len(xs) == 0:
        return False
    return bool(((xs - gx) ** 2 + (ys - gy) ** 2).min() <= radius * radius)
