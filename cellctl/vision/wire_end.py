"""Where a wire's mask ends: the free end along the wire, and the tip at its cap.

The free end is found along the wire, not by straight-line distance (a wire that
bends back has points farther from the sheath than its end): the mask is pooled onto
a coarse grid whose cells form a graph — 8-neighbours joined at their distance, each
two pieces (runs of cells cut where another wire hides this one) joined by their
closest pair of cells at GAP_COST times its length — and the cell farthest from the
sheath exit along it (scipy's Dijkstra) is the free end. Joining pieces once rather
than every cell to every cell within reach keeps the graph sparse: Dijkstra then
costs ~0.1 ms rather than ~1 ms a wire.

The tip from the cap. Seen from the end back along the wire, the mask pixels within
one wire radius r of its farthest extent form the round cut end, a half-disk whose
centroid lies 4r/(3π) beyond the centre line's end T; so T = centroid − 0.424·r·u,
u the wire's direction at its end. Moments of that band give sub-pixel precision.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

CAP_CENTROID = 4.0 / (3.0 * math.pi)

CELL = 4            # mask px per cell of the coarse grid the free end is searched on
GAP_CELLS = 40.0    # the longest stretch a wire may be hidden (e.g. under another)
MIN_PIECE = 8       # cells: smaller pieces are specks of a similar colour, not wire
GAP_COST = 3.0      # a jump across a gap costs this many times its length

_K3 = np.ones((3, 3), np.uint8)
# right, down-left, down, down-right: with their mirrors, all eight neighbours
_HALF_NEIGHBOURHOOD = ((1, 0), (-1, 1), (0, 1), (1, 1))


def free_end(m: np.ndarray, start_xy) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """((x, y) of the free end's cell centre, (x, y) a few cells back along the
    wire), in the mask's pixels; None when the wire is not in the mask. `start_xy`:
    the sheath exit in the mask's pixels (the search starts at the cell nearest it)."""
    c = CELL
    h, w = m.shape
    hc, wc = h // c, w // c
    pooled = cv2.resize(m[: hc * c, : wc * c], (wc, hc), interpolation=cv2.INTER_AREA)
    core = (pooled >= 64).astype(np.uint8)  # a cell is wire when a quarter of it is
    _n, labels, stats, _ = cv2.connectedComponentsWithStats(core, connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= MIN_PIECE
    keep[0] = False                          # label 0 is the background
    # A tube's highlight can split its mask into two strips joined at the cap; along
    # them the farthest cell is the far strip's other end, back towards the sheath.
    # Closing the kept cells by one cell (specks are gone by now) makes it one band.
    core = cv2.morphologyEx(keep[labels].astype(np.uint8), cv2.MORPH_CLOSE, _K3)
    _n, labels = cv2.connectedComponents(core, connectivity=8)
    ys, xs = np.nonzero(core)
    n = len(xs)
    if n < 3:
        return None
    pts = np.column_stack([xs, ys]).astype(float)
    index = np.full(core.shape, -1, np.int32)
    index[ys, xs] = np.arange(n, dtype=np.int32)
    rows, cols, costs = [], [], []
    for dx, dy in _HALF_NEIGHBOURHOOD:      # each neighbour pair once; mirrored below
        x2, y2 = xs + dx, ys + dy
        inside = (x2 >= 0) & (x2 < wc) & (y2 >= 0) & (y2 < hc)
        j = np.full(n, -1, np.int32)
        j[inside] = index[y2[inside], x2[inside]]
        linked = np.nonzero(j >= 0)[0]
        rows.append(linked)
        cols.append(j[linked])
        costs.append(np.full(len(linked), math.hypot(dx, dy)))
    piece = labels[ys, xs]
    members = [np.nonzero(piece == k)[0] for k in np.unique(piece)]
    for a, ia in enumerate(members):
        tree = cKDTree(pts[ia])
        for ib in members[a + 1:]:
            d, k = tree.query(pts[ib], distance_upper_bound=GAP_CELLS)
            q = int(np.argmin(d))
            if np.isfinite(d[q]):
                rows.append(np.array([ia[k[q]]]))
                cols.append(np.array([ib[q]]))
                costs.append(np.array([GAP_COST * d[q]]))
    r, cc, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(costs)
    graph = csr_matrix((np.concatenate([wt, wt]), (np.concatenate([r, cc]),
                                                   np.concatenate([cc, r]))), shape=(n, n))
    sx, sy = (start_xy[0] + 0.5) / c - 0.5, (start_xy[1] + 0.5) / c - 0.5
    start = int(np.argmin((xs - sx) ** 2 + (ys - sy) ** 2))
    dist, pred = dijkstra(graph, indices=start, return_predecessors=True)
    reach = np.isfinite(dist)
    if reach.sum() < 3:
        return None
    last = int(np.argmax(np.where(reach, dist, -1.0)))
    back = last
    for _ in range(6):
        p = pred[back]
        if p < 0:
            break
        back = int(p)

    def centre(k):
        return ((pts[k, 0] + 0.5) * c - 0.5, (pts[k, 1] + 0.5) * c - 0.5)

    return centre(last), centre(back)


@dataclass
class Cap:
    """A wire's end in mask pixels: tip T, direction u, the cap band's pixels."""
    tx: float
    ty: float
    ux: float
    uy: float
    band_xs: np.ndarray
    band_ys: np.ndarray
    fill: float          # the band's pixels over a half-disk's: the tip's confidence


def principal_axis(xs: np.ndarray, ys: np.ndarray) -> tuple[float, float, float, float]:
    """(mean x, mean y, ux, uy): the points' centroid and unit principal axis."""
    mx, my = xs.mean(), ys.mean()
    cxx, cyy = ((xs - mx) ** 2).mean(), ((ys - my) ** 2).mean()
    cxy = ((xs - mx) * (ys - my)).mean()
    ang = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
    return float(mx), float(my), math.cos(ang), math.sin(ang)


def cap(xs: np.ndarray, ys: np.ndarray, ex: float, ey: float, hint_x: float,
        hint_y: float, r: float) -> Cap:
    """The tip of a wire whose pixels (xs, ys) end near (ex, ey), heading roughly
    (hint_x, hint_y). The direction is the principal axis of the pixels within three
    radii of the end (the wire near its end, not its bends), turned along the hint;
    with too few of them, the hint itself."""
    nh = math.hypot(hint_x, hint_y) or 1.0
    ux, uy = hint_x / nh, hint_y / nh
    near = (xs - ex) ** 2 + (ys - ey) ** 2 <= (3.0 * r) ** 2
    if near.sum() >= max(3.0, 0.5 * r * r):
        xs, ys = xs[near], ys[near]
        _mx, _my, ax, ay = principal_axis(xs, ys)
        ux, uy = (ax, ay) if ax * ux + ay * uy >= 0 else (-ax, -ay)
    along = xs * ux + ys * uy
    band = along >= float(along.max()) - r
    bxs, bys = xs[band], ys[band]
    cx, cy = bxs.mean(), bys.mean()
    fill = min(1.0, len(bxs) / (0.5 * math.pi * r * r))
    return Cap(float(cx - CAP_CENTROID * r * ux), float(cy - CAP_CENTROID * r * uy), ux, uy,
               bxs, bys, fill)
