"""Where things lie in the simulated cell: sheath exit, loose wire shapes, grooves.

World frame: metres, z up, the table at z = 0; the wires' centre line lies at
z = the wire radius. Positions given in pixels (recipe grooves, sheath exit) are
back-projected through the configured camera onto that plane.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from cellctl.config import CellConfig, Recipe
from cellctl.model.camera import PinholeCamera


@dataclass(frozen=True)
class WireLayout:
    color: str
    base_xy: tuple[float, float]   # sheath exit, world m
    angles: tuple[float, ...]      # absolute heading of each segment, rad (the rest shape)
    segment_m: float

    def points(self) -> np.ndarray:
        """Joint positions along the chain, base first, tip last: (segments + 1, 2);
        read-only, worked out once (the layout's rejection sampling asks for them tens
        of thousands of times a cable)."""
        return self._points

    @cached_property
    def _points(self) -> np.ndarray:
        p = [np.array(self.base_xy)]
        for a in self.angles:
            p.append(p[-1] + self.segment_m * np.array([math.cos(a), math.sin(a)]))
        pts = np.array(p)
        pts.flags.writeable = False
        return pts

    @property
    def tip_xy(self) -> np.ndarray:
        return self.points()[-1]


@dataclass(frozen=True)
class CellLayout:
    z_m: float
    wires: tuple[WireLayout, ...]
    grooves_xy: np.ndarray          # (N, 2) world m
    home_xy: np.ndarray


def plane_point(camera: PinholeCamera, px, z_m: float) -> np.ndarray:
    return camera.backproject(float(px[0]), float(px[1]), z_m)[:2]


def _clear_of(p: np.ndarray, wire: WireLayout, clearance_m: float) -> bool:
    """Point p lies farther than `clearance_m` from every segment of `wire`."""
    pts = wire.points()
    a, b = pts[:-1], pts[1:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
    d = np.linalg.norm(a + t[:, None] * ab - p, axis=1)
    return bool(d.min() > clearance_m)


def random_layout(cfg: CellConfig, recipe: Recipe, rng: np.random.Generator,
                  min_groove_clearance_px: float = 60.0,
                  tip_clearance_m: float = 0.0015) -> CellLayout:
    """Loose wires of random shape leaving a randomly placed sheath.

    Each wire starts from the sheath roughly towards its groove, then bends with a
    random curvature, so that its tip lies loose, short of the grooves and clear of
    each of them by more than `min_groove_clearance_px`."""
    sc = cfg.sim
    cam = PinholeCamera.from_config(cfg.camera)
    z = sc.wire.radius_m
    n_seg = sc.wire.segments
    seg = sc.wire.length_m / n_seg
    grooves_px = np.array([w.groove_px for w in recipe.wires])
    grooves = np.array([plane_point(cam, g, z) for g in grooves_px])
    exit_px = np.array(sc.sheath_exit_px) + rng.uniform(-1, 1, 2) * sc.sheath_jitter_px
    n = len(recipe.wires)
    # The wires leave the sheath side by side, in the order the cable happens to have.
    spread_px = min(60.0, 12.0 * n)
    offsets = np.linspace(-spread_px / 2, spread_px / 2, n)
    rng.shuffle(offsets)
    wires: list[WireLayout] = []
    for i, spec in enumerate(recipe.wires):
        base = plane_point(cam, exit_px + np.array([0.0, offsets[i]]), z)
        to_groove = grooves[i] - base
        heading0 = math.atan2(to_groove[1], to_groove[0])
        for _attempt in range(200):
            a0 = heading0 + rng.uniform(-0.6, 0.6)
            curv = rng.uniform(-1.0, 1.0) * 0.55       # rad per segment, total bend
            wiggle = rng.normal(0, 0.12, n_seg)
            angles = a0 + np.cumsum(np.full(n_seg, curv / n_seg * 2.0) + wiggle) - curv / n_seg
            lay = WireLayout(spec.color, (float(base[0]), float(base[1])),
                             tuple(float(a) for a in angles), seg)
            tip_px = cam.project(np.array([*lay.tip_xy, z]))
            clear = np.min(np.linalg.norm(grooves_px - tip_px, axis=1))
            inside = 40 < tip_px[0] < cam.width_px - 40 and 40 < tip_px[1] < cam.height_px - 40
            reach = np.linalg.norm(lay.tip_xy - base) / sc.wire.length_m
            # A stripped cable's wires are fanned out: no tip lies on another wire, nor
            # under a tip laid before (wires do not collide in this world).
            fanned = all(_clear_of(lay.tip_xy, other, tip_clearance_m) and
                         _clear_of(other.tip_xy, lay, tip_clearance_m) for other in wires)
            if (clear > min_groove_clearance_px and inside and reach < 0.9
                    and tip_px[0] < 500 and fanned):
                break
        wires.append(lay)
    home = plane_point(cam, cfg.controller.home_px, z)
    return CellLayout(z, tuple(wires), grooves, home)
