"""Where a wire's mask ends: wire-like evidence, and the free end along the wire.

What counts as wire (`wire_evidence`): mask pixels of about a wire's width, once the
gap its specular stripe leaves is closed. A band
thinner than half a wire (the rings that anti-aliased edges of dark things leave in
black's band, a label's printed lines) and an area wider than ~1.7 wires (a label,
a fixture plate in the colour's band) are not wire, and are removed whole.

The free end is found along the wire, not by straight-line distance (a wire that
bends back has points farther from the sheath than its end): the mask is pooled onto
a coarse grid whose cells form a graph — 8-neighbours joined at their distance — and
the cell farthest from the sheath exit along it (scipy's Dijkstra) is the free end.
The search starts only near the sheath exit (from each piece seen there; the longest
path wins), or from a piece the other wires reach from the exit without a break: a
wire not seen leaving the sheath is not found, rather than found on something else of
its colour.

Pieces (runs of cells cut where something hides the wire) are joined only where a
wire could run on unseen: across a gap that something covers (another wire, the
gripper's disk) or a short one, and along a consistent direction — the gap, from one
piece's centre line to the other's near their ends, heads along both pieces' own axes
there (a covered gap, however short, with a covered gap's tolerance). A jump to an
unrelated blob of the same colour would lengthen the path and win the farthest-cell
test; this is what keeps it out. A gap longer than LONG_GAP_CELLS needs both pieces
long enough to show their direction: a seated wire under the wires laid along it
later was traced out along its body to a speck near its groove, then 30 cells back
under them to the bit seen at the sheath, and reported there — 300 px from its end.

The tip itself is located on the image, not the mask: cellctl.vision.tip.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

CELL = 4            # mask px per cell of the coarse grid the free end is searched on
MIN_PIECE = 8       # cells: smaller pieces are specks of a similar colour, not wire
GAP_COST = 3.0      # a jump across a gap costs this many times its length
COVERED_GAP_CELLS = 40.0   # the longest gap bridged where something covers it
OPEN_GAP_CELLS = 3.5       # the longest gap bridged where nothing is seen over it
# the gap against each piece's axis at its end: a wire may bend where it is covered
OPEN_GAP_COS = math.cos(math.radians(35.0))
COVERED_GAP_COS = math.cos(math.radians(60.0))
MIN_WIRE_AREA_R2 = 6.0     # a piece of wire covers at least this many radii squared
MIN_PATH_CELLS = 6.0       # a path from the sheath shorter than this found no wire
START_CELLS = 18.0         # the search's first cell lies this near the sheath exit
# a gap longer than this (160 px) is bridged only between two pieces long enough to
# show their own directions: a speck is joined only across a shorter one
LONG_GAP_CELLS = 20.0
# a piece first seen this far from the exit may be where a wire covered from the sheath
# on comes out (under cover all the way): about a wire's length (20 mm, 400 px here)
FAR_START_CELLS = 56.0

_K3 = np.ones((3, 3), np.uint8)
# right, down-left, down, down-right: with their mirrors, all eight neighbours
_HALF_NEIGHBOURHOOD = ((1, 0), (-1, 1), (0, 1), (1, 1))


def disk(radius: float) -> np.ndarray:
    k = 2 * math.ceil(radius) + 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))


def wire_evidence(m: np.ndarray, r: float, others: np.ndarray | None = None) -> np.ndarray:
    """The pixels of mask m (0/255) that are wire-like for a wire of radius r px
    (module docstring). A thin band that runs along `others` (the other wires' pixels)
    is kept: it is this wire, mostly covered by one lying along it. Worked out in the
    box around m's pixels only (a colour covers a small part of the frame)."""
    x, y, w, h = cv2.boundingRect(m)
    if w == 0 or h == 0:
        return m
    pad = int(2 * r) + 4
    x0, y0 = max(0, x - pad), max(0, y - pad)
    x1, y1 = min(m.shape[1], x + w + pad), min(m.shape[0], y + h + pad)
    out = np.zeros_like(m)
    def crop(a):
        return None if a is None else np.ascontiguousarray(a[y0:y1, x0:x1])

    out[y0:y1, x0:x1] = _wire_evidence(crop(m), r, crop(others))
    return out


def _wire_evidence(m: np.ndarray, r: float, others: np.ndarray | None) -> np.ndarray:
    # a tube's specular stripe splits its colour's mask into two thin strips: closed
    # first, they are one wire-wide band again
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, disk(max(1.0, 0.45 * r)))
    dist = cv2.distanceTransform(m, cv2.DIST_L2, 3)
    wide = dist > 1.7 * r
    seeds = dist >= 0.35 * r
    if wide.any():
        wide_area = cv2.dilate(wide.astype(np.uint8), disk(1.7 * r + 1.0)).astype(bool)
        seeds &= ~wide_area
        m = np.where(wide_area, 0, m).astype(np.uint8)
    # the opening's second half: the wire's own edges and end grow back around the core
    grown = cv2.dilate(seeds.astype(np.uint8), disk(0.35 * r + 1.5))
    out = cv2.bitwise_and(m, m, mask=grown)
    if others is not None and others.any():
        thin = cv2.bitwise_and(m, cv2.bitwise_not(out))
        n, labels = cv2.connectedComponents(thin, connectivity=8)
        if n > 1:
            # alongside another wire, over a wire's width or more of its length: not
            # a bare conductor meeting a wire end-on, nor a ring touching it
            near = cv2.dilate(others, _K3, iterations=2) > 0
            contact = np.bincount(labels[near & (labels > 0)], minlength=n)
            touching = np.nonzero(contact >= 2.5 * r)[0]
            touching = touching[touching > 0]
            if len(touching):
                out |= np.isin(labels, touching).astype(np.uint8) * 255
    return out


def lying_wires(m: np.ndarray, r: float) -> np.ndarray:
    """The pieces of an evidence mask big enough to be a wire lying over another's
    end (at least MIN_WIRE_AREA_R2 radii squared): a bare conductor's stub in this
    colour's band (tinned copper in white's) is not one. A short piece of a wire seen
    between two covers is still this colour's evidence (wire_evidence keeps it)."""
    _n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] < MIN_WIRE_AREA_R2 * r * r
    small[0] = False
    if not small.any():
        return m
    return np.where(small[labels], 0, m).astype(np.uint8)


def _end_line(pts: np.ndarray, members: np.ndarray, k: int
              ) -> tuple[np.ndarray, np.ndarray] | None:
    """(centroid, unit axis) of a piece's cells within 4 cells of its cell k: a point
    on the wire's centre line near that end, and its direction there; None for a piece
    too short to have one (a bit of wire seen between two covers)."""
    near = members[np.sum((pts[members] - pts[k]) ** 2, axis=1) <= 16.0]
    if len(near) < 3 or np.ptp(pts[members], axis=0).max() < 5:
        return None
    mx, my, ux, uy = principal_axis(pts[near, 0], pts[near, 1])
    return np.array([mx, my]), np.array([ux, uy])


def _bridge(pts, ia, ib, tree_a, cover, cover_labels) -> tuple[int, int, float] | None:
    """The join of two pieces (cell indices ia, ib) where a wire may run on unseen
    from one to the other, or None (module docstring). `cover`: the coarse grid's
    cells where something lies over the wire's colour; `cover_labels`: the pieces of
    cover and wire together. A long gap counts as covered when most of its chord
    lies under cover, or when a covering wire runs on from one end to the other
    (along a bend the chord leaves it) and covers some of the chord."""
    d, k = tree_a.query(pts[ib], distance_upper_bound=COVERED_GAP_CELLS)
    q = int(np.argmin(d))
    gap = float(d[q])
    if not np.isfinite(gap):
        return None
    a, b = int(ia[k[q]]), int(ib[q])
    if gap <= 1.5:
        return a, b, gap
    covered = _covered_line(pts[a], pts[b], cover)
    if gap > OPEN_GAP_CELLS:
        la = cover_labels[int(pts[a, 1]), int(pts[a, 0])]
        lb = cover_labels[int(pts[b, 1]), int(pts[b, 0])]
        if covered < 0.6 and not (covered >= 0.3 and la == lb and la > 0):
            return None
    # a wire may bend where something covers it, however short the cover
    min_cos = COVERED_GAP_COS if gap > OPEN_GAP_CELLS or covered >= 0.6 else OPEN_GAP_COS
    line_a, line_b = _end_line(pts, ia, a), _end_line(pts, ib, b)
    ends = [e for e in (line_a, line_b) if e is not None]
    if not ends and gap > OPEN_GAP_CELLS:
        return None     # two specks far apart: nothing says a wire runs between them
    if len(ends) < 2 and gap > LONG_GAP_CELLS:
        return None     # a speck far off: nothing says it is this wire's
    # The way the wire would run across the gap: from centre line to centre line. The
    # nearest cells are corners of the cut where a wire crosses over at a slant, and
    # the chord between them heads across the wire (unseen cable 1000: red under
    # green, its two pieces at 63° and 69° to that chord, 32° and 37° to this one).
    both = line_a is not None and line_b is not None
    chord = line_b[0] - line_a[0] if both else pts[b] - pts[a]
    length = float(np.hypot(chord[0], chord[1]))
    v = chord / length if length > 0.5 else (pts[b] - pts[a]) / gap
    if any(abs(float(axis @ v)) < min_cos for _c, axis in ends):
        return None
    return a, b, gap


def _covered_line(p0, p1, cover: np.ndarray) -> float:
    """The fraction of the straight line p0 → p1 (cells) that lies on `cover`."""
    n = max(3, int(math.hypot(p1[0] - p0[0], p1[1] - p0[1])))
    steps = np.linspace(0.0, 1.0, n)[1:-1]
    line = np.round(np.asarray(p0) + np.outer(steps, np.subtract(p1, p0))).astype(int)
    h, w = cover.shape
    inside = (line[:, 0] >= 0) & (line[:, 0] < w) & (line[:, 1] >= 0) & (line[:, 1] < h)
    hits = cover[line[inside, 1], line[inside, 0]]
    return float(hits.mean()) if hits.size else 0.0


def _start_offset(pts, k: int, d: float, under_cover: np.ndarray | None) -> float | None:
    """How far along the wire a piece's cell k nearest the sheath exit lies: d when
    near the exit; for a piece farther away (tried when no piece near the exit leads
    anywhere: the wire runs bunched under the others from the sheath), the bridged
    gap's cost if the other wires (and this one) run without a break from the exit
    to it, so that it may have run under them; None: not our wire's start."""
    if d <= START_CELLS:
        return d
    if d > FAR_START_CELLS or under_cover is None:
        return None
    x, y = int(pts[k, 0]), int(pts[k, 1])
    return GAP_COST * d if under_cover[y, x] else None


def _reached_under_cover(core: np.ndarray, cover: np.ndarray, exit_xy) -> np.ndarray | None:
    """The cells joined to the sheath exit through this wire's and the other wires'
    cells; None when the exit itself lies on neither."""
    both = (core > 0) | cover
    _n, labels = cv2.connectedComponents(both.astype(np.uint8), connectivity=8)
    h, w = both.shape
    ex, ey = round(exit_xy[0]), round(exit_xy[1])
    y0, y1, x0, x1 = max(0, ey - 3), min(h, ey + 4), max(0, ex - 3), min(w, ex + 4)
    seen = np.unique(labels[y0:y1, x0:x1])
    seen = seen[seen > 0]
    if len(seen) == 0:
        return None
    return np.isin(labels, seen)


def _longest_path(graph, pts, starts, d2, cover):
    """(length, farthest cell, predecessors) of the longest path from any of the
    starts (cell, piece members) that may be the wire's start (`cover`: the cells
    reached from the exit under cover, or None); None if none is."""
    best = None
    for k, _ia in starts:
        offset = _start_offset(pts, k, math.sqrt(d2[k]), cover)
        if offset is None:
            continue
        dist, pred = dijkstra(graph, indices=k, return_predecessors=True)
        reach = np.isfinite(dist)
        far = int(np.argmax(np.where(reach, dist, -1.0)))
        if reach.sum() >= 3 and (best is None or offset + dist[far] > best[0]):
            best = (offset + float(dist[far]), far, pred)
    return best


def _nearest_per_chain(graph, starts, d2) -> list:
    """Of the starts (cell, piece members) whose pieces the bridges join into one
    chain, only the one nearest the sheath exit: a wire that comes out from under
    cover runs on away from the exit, so its chain begins where it lies nearest. From
    a piece farther along, the search would walk back along the chain towards the
    exit, its straight-line offset counted as well, and end there (unseen cable
    73367: Red pulled out of its groove onto the fixture, seen in two pieces beyond
    White; the longer path started at the far piece and ended at the near one's back
    end under White, a covered end 80 px from the tip; the cell went home with Red
    out)."""
    if len(starts) < 2:
        return starts
    _n, chain = connected_components(graph, directed=False)
    nearest: dict[int, tuple] = {}
    for start in starts:
        c = int(chain[start[0]])
        if c not in nearest or d2[start[0]] < d2[nearest[c][0]]:
            nearest[c] = start
    return [s for s in starts if nearest[int(chain[s[0]])] is s]


def _pooled(m: np.ndarray) -> np.ndarray:
    """The mask on the coarse grid: a cell is set where a quarter of it is."""
    c = CELL
    hc, wc = m.shape[0] // c, m.shape[1] // c
    pooled = cv2.resize(m[: hc * c, : wc * c], (wc, hc), interpolation=cv2.INTER_AREA)
    return (pooled >= 64).astype(np.uint8)


def _wire_cells(m: np.ndarray) -> np.ndarray:
    """The wire's cells: pieces of at least MIN_PIECE cells, closed by one cell."""
    core = _pooled(m)
    _n, labels, stats, _ = cv2.connectedComponentsWithStats(core, connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= MIN_PIECE
    keep[0] = False                          # label 0 is the background
    # A tube's highlight can split its mask into two strips joined at the cap; along
    # them the farthest cell is the far strip's other end, back towards the sheath.
    # Closing the kept cells by one cell (specks are gone by now) makes it one band.
    return cv2.morphologyEx(keep[labels].astype(np.uint8), cv2.MORPH_CLOSE, _K3)


def _cover_cells(cover: np.ndarray | None, shape) -> np.ndarray:
    """Where something lies over the wire's colour, on the grid. A wire under another
    runs anywhere across the other's width, and may show along its edge: the cover is
    taken a wire's width (two cells) wide around what is seen."""
    if cover is None:
        return np.zeros(shape, bool)
    return cv2.dilate(_pooled(cover), _K3, iterations=2) > 0


def _neighbour_edges(xs, ys, shape) -> tuple[list, list, list]:
    """(rows, cols, costs): each pair of 8-neighbour cells once, at their distance."""
    n = len(xs)
    index = np.full(shape, -1, np.int32)
    index[ys, xs] = np.arange(n, dtype=np.int32)
    rows, cols, costs = [], [], []
    for dx, dy in _HALF_NEIGHBOURHOOD:      # each neighbour pair once; mirrored later
        x2, y2 = xs + dx, ys + dy
        inside = (x2 >= 0) & (x2 < shape[1]) & (y2 >= 0) & (y2 < shape[0])
        j = np.full(n, -1, np.int32)
        j[inside] = index[y2[inside], x2[inside]]
        linked = np.nonzero(j >= 0)[0]
        rows.append(linked)
        cols.append(j[linked])
        costs.append(np.full(len(linked), math.hypot(dx, dy)))
    return rows, cols, costs


def _path_graph(core, pts, members, cover_cells) -> csr_matrix:
    """The cells' graph: neighbours at their distance, the bridges between pieces at
    GAP_COST times their length (module docstring)."""
    xs, ys = pts[:, 0].astype(int), pts[:, 1].astype(int)
    rows, cols, costs = _neighbour_edges(xs, ys, core.shape)
    _nl, cover_labels = cv2.connectedComponents((cover_cells | (core > 0)).astype(np.uint8),
                                               connectivity=8)
    for a, ia in enumerate(members):
        tree = cKDTree(pts[ia])
        for ib in members[a + 1:]:
            join = _bridge(pts, ia, ib, tree, cover_cells, cover_labels)
            if join is not None:
                rows.append(np.array([join[0]]))
                cols.append(np.array([join[1]]))
                costs.append(np.array([GAP_COST * join[2]]))
    r, cc, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(costs)
    n = len(pts)
    return csr_matrix((np.concatenate([wt, wt]), (np.concatenate([r, cc]),
                                                  np.concatenate([cc, r]))), shape=(n, n))


def _walk_back(pred: np.ndarray, k: int, steps: int) -> int:
    """The cell `steps` cells back from k along the path's predecessors."""
    for _ in range(steps):
        p = pred[k]
        if p < 0:
            break
        k = int(p)
    return k


def free_end(m: np.ndarray, start_xy, cover: np.ndarray | None = None
             ) -> tuple[tuple[float, float], tuple[float, float]] | None:
    """((x, y) of the free end's cell centre, (x, y) a few cells back along the
    wire), in the mask's pixels; None when the wire is not in the mask, or not near
    `start_xy` (the sheath exit in the mask's pixels, where the search starts).
    `cover` (same shape as m, nonzero where something lies over the wire's colour:
    the other wires, the gripper) allows the longer bridges."""
    c = CELL
    core = _wire_cells(m)
    _n, labels = cv2.connectedComponents(core, connectivity=8)
    ys, xs = np.nonzero(core)
    if len(xs) < 3:
        return None
    pts = np.column_stack([xs, ys]).astype(float)
    piece = labels[ys, xs]
    members = [np.nonzero(piece == k)[0] for k in np.unique(piece)]
    cover_cells = _cover_cells(cover, core.shape)
    graph = _path_graph(core, pts, members, cover_cells)
    sx, sy = (start_xy[0] + 0.5) / c - 0.5, (start_xy[1] + 0.5) / c - 0.5
    d2 = (xs - sx) ** 2 + (ys - sy) ** 2
    # Near the sheath the wires bunch and cover each other: a bit of this colour seen
    # there may not join the rest. Each piece near the exit starts a search from its
    # cell nearest the exit; the wire is the longest path found.
    starts = [(int(ia[np.argmin(d2[ia])]), ia) for ia in members]
    near = [(k, ia) for k, ia in starts if d2[k] <= START_CELLS ** 2]
    far_off = [(k, ia) for k, ia in starts if d2[k] > START_CELLS ** 2]
    best = _longest_path(graph, pts, near, d2, None)
    if best is None or best[0] < MIN_PATH_CELLS:
        reached = _reached_under_cover(core, cover_cells, (sx, sy))
        best = _longest_path(graph, pts, _nearest_per_chain(graph, far_off, d2), d2,
                             reached) or best
    if best is None:
        return None
    _length, last, pred = best
    back = _walk_back(pred, last, 6)

    def centre(k):
        return ((pts[k, 0] + 0.5) * c - 0.5, (pts[k, 1] + 0.5) * c - 0.5)

    return centre(last), centre(back)


def principal_axis(xs: np.ndarray, ys: np.ndarray) -> tuple[float, float, float, float]:
    """(mean x, mean y, ux, uy): the points' centroid and unit principal axis."""
    mx, my = xs.mean(), ys.mean()
    cxx, cyy = ((xs - mx) ** 2).mean(), ((ys - my) ** 2).mean()
    cxy = ((xs - mx) * (ys - my)).mean()
    ang = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
    return float(mx), float(my), math.cos(ang), math.sin(ang)
