"""The tip: where a wire's insulation ends on its centre line, whatever the cut.

Given the wire's mask pixels near its free end and the lighting-normalised image:

1. A first direction: the principal axis of the mask within three radii of the end,
   turned along the search's heading; a first centre line through the section behind
   the end.
2. Where the insulation ends, roughly: the mask's width across the centre line, over
   six radii back; the insulation ends after the last step at 70 % of the wire's
   width. Bare conductor beyond it is about half as wide, so it is not taken for
   insulation even when its colour falls in the wire's band (tinned copper in white's).
   A narrowing from one side only that keeps its width is the wire running on with a
   side under a neighbour: not an end.
3. The axis from the silhouette: across the wire at 1.2–3.6 radii behind that end,
   each edge where the colour, coming in from beside the wire, steps towards the
   insulation's (its steepest rise: a soft shadow beside it ramps slowly); a line
   through the sections' middles (those with both edges, where two have them). The
   mask alone would not do: shading or the specular stripe can leave one side of a
   tube out of its colour's band (black's), and the wire's end then looks shifted
   sideways. With one edge against something as dark as the wire (black on the
   fixture), that edge and the wire's half-width, with less confidence. The line may
   turn from the mask's direction by up to ~25°, or ~45° where every section measured
   straight across it shows the wire's width (the mask's axis leans where a side of
   the wire is out of its band).
4. Exactly: the image's colour along the axis crosses halfway from the insulation's
   colour to whatever lies beyond it (where the axis shows no clean crossing, the
   mean of two lines a third of a radius either side). A straight edge blurred by the
   optics crosses halfway at the edge, so this needs no model of the cut's shape:
   flat, angled and round ends, on the table, the fixture or bare copper, all come
   out on the insulation's end. A crossing well beyond the narrowing of step 2 counts
   only if the silhouette there is still a wire's width — or, within 0.85 radii of it
   (a round end narrows ~0.7 radii before its tip), wider than a bare conductor a
   quarter of the way. Where the colour, before its half-way crossing, holds a level
   part-way for half a radius (a conductor whose colour lies between the insulation's
   and the table's: tinned copper beyond white), the tip is the first step, onto it.

The confidence says how much the end looks like a wire's own end: the end region's
fill of a wire's width, the contrast of the crossing, the width of the section behind
it against the wire's, and how the axis was found (both edges, one, or the mask).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from cellctl.vision.wire_end import principal_axis

NARROW = 0.7           # the width, relative to the wire's, below which insulation ended
ONE_EDGE_CONFIDENCE = 0.45   # the wire's axis from one silhouette edge and its radius
ONE_EDGE_MEASURED_CONFIDENCE = 0.8   # ... and its width measured a little further back
MASK_AXIS_CONFIDENCE = 0.45  # from the mask alone (shading may leave a side out)
SEARCH_BACK_R = 6.0    # how far back (radii) from the mask's far end the insulation may end
# a wire seen for less than this (radii) behind its end — the rest under another wire —
# gives its axis, and so its tip, from a stub's outline: reported unsure (a seated wire
# under the one laid over it was read 12 px into its groove, sure, and taken again and
# again: unseen cable 51089)
STUB_R = 2.5
STUB_CONFIDENCE = 0.3
# an end whose axis turns more than ~37° from the heading the wire came in on (the
# path's last steps, or the tracking window's entry) is not clearly this wire's end:
# a black wire's end against a dark groove slot's end was read with the slot's
# direction, 15-17 px off at 1.0 (bench vision cable 2028)
TURNED_COS = 0.8
TURNED_CONFIDENCE = 0.3
MIN_CONTRAST = 8.0     # normalised levels from insulation to what lies beyond: ~3σ of noise
EDGE_CONTRAST = 20.0   # the same for a silhouette edge, whose place sets the axis
TAIL_R = 0.5           # mask this far (radii) past the tip is more than the cap's rounding


def _median(a, axis=None):
    """np.median without its overhead on the few samples here: the middle of the
    sorted values (the upper middle for an even count)."""
    a = np.asarray(a)
    if axis is None:
        a = a.ravel()
        return np.partition(a, len(a) // 2)[len(a) // 2]
    return np.sort(a, axis=0)[a.shape[0] // 2]


@dataclass
class Cap:
    """A wire's end in mask pixels: tip T, direction u, the end region's pixels, and
    the confidence that this is the wire's own end."""

    tx: float
    ty: float
    ux: float
    uy: float
    band_xs: np.ndarray
    band_ys: np.ndarray
    fill: float
    # the mask's pixels more than TAIL_R radii past the tip, wherever across: bare
    # conductor in the colour's band, or the wire running on with a side under a
    # neighbour (empty for an end seen whole)
    tail_xs: np.ndarray
    tail_ys: np.ndarray


def _direction(xs, ys, ex, ey, hint_x, hint_y, r) -> tuple[float, float]:
    nh = math.hypot(hint_x, hint_y) or 1.0
    ux, uy = hint_x / nh, hint_y / nh
    near = (xs - ex) ** 2 + (ys - ey) ** 2 <= (3.0 * r) ** 2
    if near.sum() >= max(3.0, 0.5 * r * r):
        _mx, _my, ax, ay = principal_axis(xs[near], ys[near])
        ux, uy = (ax, ay) if ax * ux + ay * uy >= 0 else (-ax, -ay)
    return ux, uy


def _sample(img: np.ndarray, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Bilinear samples of a 3-channel image at float points: (K, 3) float."""
    mx = px.astype(np.float32).reshape(1, -1)
    my = py.astype(np.float32).reshape(1, -1)
    out = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(-1, 3).astype(np.float32)


def _crossing(profile: np.ndarray, s: np.ndarray, c_in: np.ndarray,
              outside: np.ndarray, s_from: float, plateau_len: float = math.inf
              ) -> tuple[float, float, np.ndarray] | None:
    """(s where the profile first crosses halfway from the insulation's colour c_in to
    what lies beyond it, from s_from on; the contrast between the two; the profile as
    the fraction of the way from one to the other), or None: no
    crossing, or the line does not start on the insulation's colour (it runs on the
    specular stripe, whose end is not the wire's). A level held part-way for
    `plateau_len` before that crossing moves it back to the first step (_first_step)."""
    c_out = _median(profile[outside], axis=0)
    d = c_out - c_in
    contrast = float(np.linalg.norm(d))
    if contrast < 1e-6:
        return None
    f = (profile - c_in) @ d / (contrast * contrast)
    start = int(np.searchsorted(s, s_from))
    if start >= len(s) or f[start] >= 0.3:
        return None
    k = np.nonzero(f[start:] >= 0.5)[0]
    if len(k) == 0:
        return None
    j = start + int(k[0])
    level = 0.5
    first = _first_step(f, s, start, j, plateau_len)
    if first is not None:
        j, level = first
    f0, f1 = f[j - 1], f[j]
    t = 0.0 if f1 == f0 else (level - f0) / (f1 - f0)
    return float(s[j - 1] + t * (s[j] - s[j - 1])), contrast, f


PLATEAU_F = (0.2, 0.5)   # a level between the insulation's colour and what lies beyond
PLATEAU_R = 0.5          # ... held this long (radii) before the crossing


def _first_step(f: np.ndarray, s: np.ndarray, start: int, j: int, plateau_len: float
                ) -> tuple[int, float] | None:
    """Where the profile steps off the insulation when, before crossing half-way at j,
    it holds a level part-way for `plateau_len` or more: something between insulation
    and background — a bare conductor of a colour between the two (tinned copper on
    white) — lies beyond the insulation's end. (sample index after the step, the
    level it crosses: half the plateau's), or None."""
    lo, hi = PLATEAU_F
    up = f[start:j] >= lo
    if not up.any():
        return None
    k0 = start + int(np.argmax(up))
    run = f[k0:j]
    if s[j - 1] - s[k0] < plateau_len or (run >= hi).any() or (run < lo).any():
        return None
    level = 0.5 * float(np.median(run))
    step = start + int(np.argmax(f[start:j] >= level))
    # a clean step up through that level, after the line's start on the insulation
    return (step, level) if step > start and f[step - 1] < level <= f[step] else None


def _edges_from(f: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Where each row of f (0 outside the wire, 1 on its insulation) steps up first,
    scanning from its first sample on, at q (positions, one row per row of f): its
    steepest rise around the first half-way crossing (a soft shadow beside the wire
    ramps slowly and does not move it); NaN where a row never reaches one half."""
    n_rows, n = f.shape
    rows = np.arange(n_rows)
    above = f >= 0.5
    j = np.argmax(above, axis=1)
    ok = above[rows, j] & (j > 0)
    lo = np.maximum(1, j - 3)
    last = np.minimum(n - 1, j + 3) - lo          # the rises around the crossing: 0..last
    k = lo[:, None] + np.arange(7)
    kc = np.minimum(k, n - 1)
    rise = np.where(np.arange(7) <= last[:, None], f[rows[:, None], kc] - f[rows[:, None], kc - 1],
                    -np.inf).astype(f.dtype)
    m = np.argmax(rise, axis=1)
    # the step lies between samples lo+m−1 and lo+m; a parabola through the rises
    # around it puts it to a fraction of a sample
    inner = (m > 0) & (m < last)
    a_ = rise[rows, np.maximum(m - 1, 0)]
    b_ = rise[rows, m]
    c_ = rise[rows, np.minimum(m + 1, 6)]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        den = a_ - 2 * b_ + c_
        frac = np.clip(0.5 * (a_ - c_) / den, -0.5, 0.5)
    frac = np.where(inner & (den != 0), frac, 0.0).astype(np.float64)
    pos = lo + m - 0.5 + frac
    i0 = np.floor(pos).astype(int)
    t = pos - i0
    q0 = q[rows, np.clip(i0, 0, n - 1)]
    q1 = q[rows, np.clip(i0 + 1, 0, n - 1)]
    return np.where(ok, q0 + t * (q1 - q0), np.nan)


def _silhouette_edges(image, s_at: list[float], ux: float, uy: float, q_guess: float,
                      r: float, c_in: np.ndarray) -> list[tuple[float | None, float | None]]:
    """The wire's two silhouette edges across it at each of s_at along u (None where a
    side has no contrast): each where the colour, coming in from what lies beside the
    wire, steps towards the insulation's. The first thing met coming in is the tube's
    edge, so a stripe or shading inside it (which may leave one side out of the
    colour's band) does not move the result. All sections in one image lookup."""
    q = q_guess + np.arange(-2.2 * r, 2.2 * r + 0.01, 0.25)
    n_s, n_q = len(s_at), len(q)
    s = np.asarray(s_at, float)[:, None]
    c = _sample(image, (s * ux - q * uy).ravel(), (s * uy + q * ux).ravel())
    c = c.reshape(n_s, n_q, 3)
    # each side seen coming in from beside the wire: the low side as sampled, the high
    # side reversed (rows 0..S-1 and S..2S-1); its background is its own outer part
    cs = np.concatenate([c, c[:, ::-1]])
    qs = np.concatenate([np.broadcast_to(q, (n_s, n_q)), np.broadcast_to(q[::-1], (n_s, n_q))])
    bg = np.concatenate([_median(c[:, q <= q_guess - 1.7 * r].swapaxes(0, 1), axis=0),
                         _median(c[:, q >= q_guess + 1.7 * r].swapaxes(0, 1), axis=0)])
    d = c_in - bg
    n2 = (d * d).sum(axis=1)
    f = np.matmul(cs - bg[:, None, :], d[:, :, None])[:, :, 0] / np.maximum(n2, 1e-12)[:, None]
    e = _edges_from(f, qs)
    e[(n2 < MIN_CONTRAST ** 2) | ~(np.abs(e - q_guess) <= 1.8 * r)] = np.nan
    strong = n2 >= EDGE_CONTRAST ** 2
    result = []
    for k in range(n_s):
        low_weak, high_weak = _or_none(e[k]), _or_none(e[n_s + k])
        low = low_weak if strong[k] else None
        high = high_weak if strong[n_s + k] else None
        # A side against something nearly as dark as the wire (black on the fixture)
        # has a weak edge: taken only where it makes the wire's width with the other
        # side's.
        if low is None and high is not None and _plausible(low_weak, high, r, tight=True):
            low = low_weak
        if high is None and low is not None and _plausible(low, high_weak, r, tight=True):
            high = high_weak
        result.append((low, high))
    return result


def _or_none(v) -> float | None:
    return None if v != v else float(v)


def _plausible(low, high, r, tight: bool = False) -> bool:
    """Edges a wire's width apart (within its diameter's spread and the rims)."""
    lo, hi = (1.8 * r, 2.6 * r) if tight else (1.5 * r, 2.8 * r)
    return low is not None and high is not None and lo <= high - low <= hi


def _centre(low, high, half: float) -> float | None:
    """The middle of the edges; with one edge seen (the other side lies against
    something as dark or as bright as the wire: a fixture, a neighbour), that edge
    and the half-width."""
    if low is not None and high is not None:
        return 0.5 * (low + high)
    if low is not None:
        return low + half
    if high is not None:
        return high - half
    return None


SECTIONS_R = (1.2, 2.0, 2.8, 3.6)   # where the silhouette is measured, radii behind the end


def _silhouette_axis(image, ux, uy, q0, s_end, r, c_in):
    """The wire's axis from its silhouette across it at SECTIONS_R behind the end, a
    line fitted through the sections' centres: (ux, uy, q0, s_end) in the refined
    frame (the mask's if not seen), and how sure it is: 1 with both edges seen at the
    section nearest the end, less with one (its half-width measured at another
    section, or else the nominal radius), less still from the mask alone."""
    s_at = [s_end - k * r for k in SECTIONS_R]
    sections = list(zip(s_at, _silhouette_edges(image, s_at, ux, uy, q0, r, c_in),
                        strict=True))
    widths = [hi - lo for _s, (lo, hi) in sections if _plausible(lo, hi, r)]
    half = 0.5 * float(np.median(widths)) if widths else r + 0.25
    near = sections[0][1]
    if _plausible(*near, r):
        sure = 1.0
    elif near.count(None) == 1:
        sure = ONE_EDGE_MEASURED_CONFIDENCE if widths else ONE_EDGE_CONFIDENCE
    else:
        return ux, uy, q0, s_end, MASK_AXIS_CONFIDENCE
    # With two sections that show both edges, the line goes through those alone: a
    # one-edged section's centre is that edge and the half-width, and it moves with
    # whatever moves the edge — a bend, a side in shade (bench vision cable 1029: Black
    # half in its band, read at its flat cut's corner 10 px off, sure)
    pts = []
    for s_at, (lo, hi) in sections:
        if _plausible(lo, hi, r) or (len(widths) < 2 and (lo is None) != (hi is None)):
            q = _centre(lo, hi, half)
            pts.append((s_at * ux - q * uy, s_at * uy + q * ux))
    pts = np.array(pts)
    origin = pts[0]
    end = np.array([s_end * ux - q0 * uy, s_end * uy + q0 * ux])   # before u turns
    if len(pts) >= 2:
        _mx, _my, ax, ay = principal_axis(pts[:, 0], pts[:, 1])
        if ax * ux + ay * uy < 0:
            ax, ay = -ax, -ay
        cos = ax * ux + ay * uy
        if cos > 0.9 or (cos > TURN_CHECK_COS
                         and _straight_across(image, ax, ay, pts.mean(axis=0), end, r, c_in)):
            ux, uy = ax, ay
            origin = pts.mean(axis=0)
    q_new = float(-origin[0] * uy + origin[1] * ux)
    return ux, uy, q_new, float(end @ np.array([ux, uy])), sure


# A round end narrows below NARROW of the wire's width ~0.7 radii before its tip (a
# half-disk is 70 % wide there), so its crossing lies that far beyond the narrowing,
# and half-way to it the cap is only ~1.4 radii wide: less than a wire's width, yet
# wider than a bare conductor (~1.0-1.1 measured). A crossing this close is insulation where the
# section a quarter of the way there is wider than a conductor. (Unseen bench vision
# cables 7013, 7016, 7026: white round ends over tinned copper read 6-7 px short at
# 0.3; 7031: black round end on the dark fixture.)
ROUND_END_R = 0.85       # the farthest (radii) a round end's crossing lies past its narrowing
ROUND_END_WIDTH_R = 1.25  # its width (radii) a quarter of the way: a conductor's is ~1.0


# The mask's own axis can be ~30° off where a side of the wire is out of its band (a
# black wire's lit side in a blurred, noisy frame) and the end's mask is lopsided; the
# line through the sections' centres is then the wire's, but farther from the mask's
# than a neighbour's edge could pull it. Taken where, measured straight across it, every
# section shows both edges a wire's width apart. (Unseen bench vision cables 6016 and
# 6022: Black read 10 px across from its tip, sure, in the sixth lighting.)
TURN_CHECK_COS = 0.7


def _straight_across(image, ax: float, ay: float, through, end, r: float, c_in) -> bool:
    """Whether the silhouette across direction (ax, ay), on the line through `through`,
    is a wire's width at every section SECTIONS_R behind `end`."""
    s_end = float(end[0] * ax + end[1] * ay)
    q0 = float(-through[0] * ay + through[1] * ax)
    edges = _silhouette_edges(image, [s_end - k * r for k in SECTIONS_R], ax, ay, q0, r,
                              c_in)
    return all(_plausible(lo, hi, r, tight=True) for lo, hi in edges)


def _insulation_between(image, f: np.ndarray, s: np.ndarray, s_from: float, s_to: float,
                        ux, uy, q0, r, c_in) -> bool:
    """Insulation runs on from s_from, where the mask narrowed, to the crossing at
    s_to: the silhouette midway is a wire's width (a bare conductor is about half of
    it, whatever its colour: tinned copper on white looks white when it saturates),
    or the crossing is close enough to be a round end's and the silhouette a quarter
    of the way is wider than a conductor, or, where the silhouette shows no edges, the
    colour on the way (f: 0 on the insulation's colour, 1 on what lies beyond) stays
    the insulation's."""
    quarter, mid = _silhouette_edges(image, [s_from + 0.25 * (s_to - s_from),
                                             0.5 * (s_from + s_to)], ux, uy, q0, r, c_in)
    low, high = mid
    if low is not None and high is not None:
        if high - low >= 1.5 * r:
            return True
        q_low, q_high = quarter
        return (s_to - s_from <= ROUND_END_R * r and q_low is not None and q_high is not None
                and q_high - q_low >= ROUND_END_WIDTH_R * r)
    span = (s >= s_from) & (s <= s_to - 0.3 * r)
    return not (span.any() and float(f[span].mean()) > 0.15)


CONDUCTOR_OFF = 0.5   # a conductor's colour lies this far (of the contrast beyond) off
                      # the insulation's, and as far off what lies beyond, and at least
                      # a silhouette edge's contrast off both
CONDUCTOR_SHORT_R = 2.0   # longer, the colour beyond the end (0.8-1.6 r on) is its own


def _conductor_between(image, s_from: float, s_to: float, ux, uy, q0, r,
                       c_in) -> bool:
    """Whether what runs on from s_from, where the mask narrowed, to the crossing at
    s_to is a bare conductor of a colour of its own: midway, across the middle of the
    wire, the colour is as far from the insulation's as from what lies beyond the
    crossing (unseen cable 81448: Green's flat cut on the dark fixture, its tin as wide
    as a wire under the blur and lighter than both; the crossing was taken at the
    tin's far end, 8 px beyond the insulation's, at 0.15 and covered — so, pulled out,
    Green was never seen sure and the cable was called done). Only a short one: a
    longer conductor is what the crossing's far side saw, and the crossing is onto it.
    A shade of the insulation's colour is not one (bench vision cable 12003: Black on
    the dark fixture, its mask run on past its end; taken for tin, the end was read
    15 px off, sure)."""
    if s_to - s_from > CONDUCTOR_SHORT_R * r:
        return False
    mid = 0.5 * (s_from + s_to)
    q = q0 + np.linspace(-0.5 * r, 0.5 * r, 5)
    c_mid = _median(_sample(image, mid * ux - q * uy, mid * uy + q * ux), axis=0)
    s_out = s_to + np.linspace(0.8 * r, 1.2 * r, 3)
    c_out = _median(_sample(image, s_out * ux - q0 * uy, s_out * uy + q0 * ux), axis=0)
    off = max(CONDUCTOR_OFF * float(np.linalg.norm(c_out - c_in)), EDGE_CONTRAST)
    return (float(np.linalg.norm(c_mid - c_in)) > off
            and float(np.linalg.norm(c_mid - c_out)) > off)


def _onto_conductor(profile: np.ndarray, s: np.ndarray, c_in: np.ndarray, s_from: float,
                    s_to: float, r: float) -> tuple[float, float, np.ndarray] | None:
    """The crossing from the insulation onto the bare conductor that runs from about
    s_from to s_to (its colour taken over its middle), as _crossing gives it."""
    on = (s >= s_from + 0.25 * r) & (s <= s_to - 0.25 * r)
    if on.sum() < 2:
        return None
    return _crossing(profile, s, c_in, on, s_from - 0.5 * r)


def _off_insulation(hit, profile, image, s, s_end: float, ux, uy, q0, r, c_in):
    """A line's crossing `hit`, as the insulation's end: kept, moved back onto a bare
    conductor, or None. A crossing well beyond where the mask narrowed (s_end) lies
    past a bare conductor of another colour than the insulation (copper, or tin on a
    coloured wire: the crossing onto it is the tip), or of about its colour (tinned
    copper on white: the insulation ended at the narrowing, and the line shows no
    tip). Over the insulation's own colour it is a mask narrowed by shading: black's,
    beside its stripe."""
    if hit[0] <= s_end + 0.6 * r:
        return hit
    if _conductor_between(image, s_end, hit[0], ux, uy, q0, r, c_in):
        return _onto_conductor(profile, s, c_in, s_end, hit[0], r)
    if _insulation_between(image, hit[2], s, s_end, hit[0], ux, uy, q0, r, c_in):
        return hit
    return None


ONE_SIDE_R = 1.5      # the shortest narrowing (radii) taken for a side under a neighbour


def _cut_off_one_side(bins: np.ndarray, q: np.ndarray, width: np.ndarray, last_wide: int,
                      w_body: float, r: float) -> bool:
    """Whether the mask's narrowing after bin `last_wide` is the wire running on with
    one side under a neighbour laid over it, not its insulation ending: one silhouette
    edge runs straight on while the other steps in, and the narrow part keeps its width
    for a stretch. Bare conductor narrows from both sides (it is concentric); an angled
    cut narrows from one side but tapers to its point. (Unseen cable 65037: seated
    Green with its side under Black for its last 13 px was read ending there, 21 px
    short, sure — taken for out of its groove and re-seated until `reseat_limit`.
    Unseen cable 66058: Green bending along Black's side, the edge that stays moving
    in by a third of the other's step; read 86 px short at 1.0 where the gripper hid
    Black beside it.) `bins`, `q`: each pixel's step along the wire and offset across
    it."""
    n = len(width)
    seen = np.nonzero(width > 0)[0]
    cap = math.ceil(0.5 * r)          # the narrow part's own end rounds off
    run = np.arange(last_wide + 1, max(last_wide + 1, int(seen[-1]) + 1 - cap))
    run = run[width[run] > 0]
    if len(run) < ONE_SIDE_R * r:
        return False
    lo, hi = np.full(n, np.inf), np.full(n, -np.inf)
    ok = bins >= 0
    np.minimum.at(lo, bins[ok], q[ok])
    np.maximum.at(hi, bins[ok], q[ok])
    # the edges just before the step and just after it: over a short stretch a
    # direction a little off does not tilt them much
    step = round(0.8 * r)
    before = np.arange(max(0, last_wide - step), last_wide)
    before = before[width[before] > 0]
    after = run[:step]
    w_run = np.sort(width[run])
    steady = w_run[int(0.8 * (len(w_run) - 1))] - w_run[int(0.2 * (len(w_run) - 1))]
    if len(before) == 0 or steady > 0.3 * w_body:
        return False
    d_lo = float(np.median(lo[after]) - np.median(lo[before]))  # > 0: that edge stepped in
    d_hi = float(np.median(hi[before]) - np.median(hi[after]))
    small, large = sorted((d_lo, d_hi))
    # concentric conductor: both edges step in alike (small ≈ large)
    return large >= 0.25 * w_body and small <= 0.4 * large


def insulation_end(xs: np.ndarray, ys: np.ndarray, ex: float, ey: float, hint_x: float,
                   hint_y: float, r: float, image: np.ndarray) -> Cap:
    """The tip of the wire whose mask pixels (xs, ys) end near (ex, ey), heading
    roughly (hint_x, hint_y); r its radius in pixels; `image` the normalised BGR
    image the mask was segmented from (same pixel grid)."""
    ux, uy = _direction(xs, ys, ex, ey, hint_x, hint_y, r)
    along = xs * ux + ys * uy
    across = -xs * uy + ys * ux
    s_far = float(along.max())
    body = (along >= s_far - 3.0 * r) & (along <= s_far - 1.2 * r)
    if body.sum() < r:
        body = along >= s_far - 3.0 * r
    q0 = float(_median(across[body]))
    near = np.abs(across - q0) <= 1.6 * r
    # The mask's width across the centre line per unit step along it, over up to six
    # radii back: a bare conductor in the colour's band can be three radii long. The
    # insulation's width is the wider part's; it ends after the last step that wide.
    back = SEARCH_BACK_R * r
    bins = np.floor(along[near] - (s_far - back)).astype(int)
    width = np.bincount(bins[bins >= 0], minlength=int(back) + 2).astype(float)
    s_bins = s_far - back + np.arange(len(width)) + 0.5
    seen = width > 0
    w_body = (float(np.sort(width[seen])[int(0.75 * (seen.sum() - 1))]) if seen.any()
              else 2.0 * r)
    wide = np.nonzero(width >= NARROW * w_body)[0]
    s_end = float(s_bins[wide[-1]]) + 0.5 if len(wide) else s_far
    if len(wide) and _cut_off_one_side(bins, across[near] - q0, width, wide[-1], w_body, r):
        s_end = s_far
    # the insulation's colour: the median over its section behind the end (the
    # specular stripe is a minority of it)
    sec = np.nonzero(body & near)[0][::3]     # every third pixel is plenty for a median
    c_in = _median(_sample(image, xs[sec].astype(float), ys[sec].astype(float)), axis=0)
    # twice: the second pass measures straight across the wire, whatever the first
    # direction (from the mask) was, so that the result does not depend on it
    for _ in range(2):
        ux, uy, q0, s_end, axis_sure = _silhouette_axis(image, ux, uy, q0, s_end, r, c_in)
    # the colour along the centre line and two lines a third of a radius either side
    s = np.arange(s_end - r, s_end + 1.8 * r, 0.25)
    outside = (s >= s_end + 0.8 * r) & (s <= s_end + 1.6 * r)
    # the centre line's crossing is the tip; where it shows none, the mean of the side
    # lines' stands in for it (an angled face crosses them symmetrically about the
    # tip; a round one a little short)
    lines = []      # (the crossing, the line's profile) on each line that shows one
    for offsets in ((0.0,), (-r / 3.0, r / 3.0)):
        for dq in offsets:
            q = q0 + dq
            px, py = s * ux - q * uy, s * uy + q * ux
            profile = _sample(image, px, py)
            hit = _crossing(profile, s, c_in, outside, s_end - 0.5 * r, PLATEAU_R * r)
            if hit is not None:
                lines.append((hit, profile))
        if lines:
            break
    found = [h for h in (_off_insulation(hit, profile, image, s, s_end, ux, uy, q0, r, c_in)
                         for hit, profile in lines) if h is not None]
    if found:
        s_tip = float(np.mean([h[0] for h in found]))
        sharp = min(1.0, float(_median([h[1] for h in found])) / MIN_CONTRAST)
    else:
        s_tip, sharp = s_end, 0.3
    tx, ty = s_tip * ux - q0 * uy, s_tip * uy + q0 * ux
    along = xs * ux + ys * uy                 # in the silhouette's frame
    near = np.abs(-xs * uy + ys * ux - q0) <= 1.6 * r
    band = near & (along >= s_tip - r)
    bxs, bys = xs[band], ys[band]
    tail = along > s_tip + TAIL_R * r
    fill = min(1.0, len(bxs) / (0.5 * math.pi * r * r))
    wire_like = 1.0 if 0.4 * 2 * r <= w_body <= 1.6 * 2 * r else 0.3
    seen_back = s_tip - float(along[near].min()) if near.any() else 0.0
    stub = STUB_CONFIDENCE if seen_back < STUB_R * r else 1.0
    turned = TURNED_CONFIDENCE if _turned(ux, uy, hint_x, hint_y) else 1.0
    return Cap(float(tx), float(ty), ux, uy, bxs, bys,
               fill * sharp * wire_like * axis_sure * stub * turned, xs[tail], ys[tail])


def _turned(ux: float, uy: float, hint_x: float, hint_y: float) -> bool:
    """Whether the end's axis u turns away from the heading the wire came in on by
    more than TURNED_COS allows (no heading given: it does not)."""
    nh = math.hypot(hint_x, hint_y)
    return nh > 0.0 and (ux * hint_x + uy * hint_y) / nh < TURNED_COS
