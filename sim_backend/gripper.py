"""Solenoid gripper: a valve with closing/opening times and a friction clamp.

The jaws take `close_time_s` to shut after the valve is commanded. At that instant
a wire's tip within `capture_radius_m` of the tool point is caught by its tip; else
a wire whose centre line runs that near is caught where it runs — unless the gripper
is moving faster than `capture_speed_m_s`, when the jaws miss. A caught wire is held
there by constraints (sim_backend.world) whose force may not exceed friction × clamp
force (3.7 N in the paper): pull harder and the wire slips out. Held behind its tip,
the wire's free end beyond the jaws swings on its own bending stiffness, as a real
one does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from cellctl.config import SimGripperConfig


class Jaw(Enum):
    OPEN = "open"
    CLOSING = "closing"
    CLOSED = "closed"
    OPENING = "opening"


class SolenoidGripper:
    def __init__(self, cfg: SimGripperConfig):
        self.cfg = cfg
        self.hold_force_n = cfg.friction * cfg.clamp_force_n
        self.reset()

    def reset(self) -> None:
        self.jaw = Jaw.OPEN
        self.commanded = False
        self.t_switch = 0.0
        self.held: int | None = None

    @property
    def sensor_closed(self) -> bool:
        """The jaw switch: on from the moment the jaws shut until they are fully open."""
        return self.jaw in (Jaw.CLOSED, Jaw.OPENING)

    def command(self, t: float, close: bool) -> None:
        if close == self.commanded:
            return
        self.commanded = close
        self.t_switch = t
        self.jaw = Jaw.CLOSING if close else Jaw.OPENING

    def advance(self, t: float) -> str | None:
        """Valve timing; returns 'shut' or 'opened' on the step the jaws get there."""
        if self.jaw is Jaw.CLOSING and t - self.t_switch >= self.cfg.close_time_s:
            self.jaw = Jaw.CLOSED
            return "shut"
        if self.jaw is Jaw.OPENING and t - self.t_switch >= self.cfg.open_time_s:
            self.jaw = Jaw.OPEN
            return "opened"
        return None

    def try_capture(self, tool_xy, tool_speed: float, wires_points) -> Catch | None:
        """Where the shut jaws caught a wire, if they did not miss: the tip nearest
        the tool point within the capture radius, else the nearest centre line within
        it. `wires_points`: per wire, its centre line from root to tip, (K+1, 2) m."""
        if tool_speed > self.cfg.capture_speed_m_s:
            return None
        r = self.cfg.capture_radius_m
        tx, ty = float(tool_xy[0]), float(tool_xy[1])
        # An end between the jaws is caught by its end (the jaws close on its tip)...
        best, best_d = None, r
        for i, pts in enumerate(wires_points):
            x, y = pts[-1]
            d = math.hypot(x - tx, y - ty)
            if d <= best_d:
                best, best_d = Catch(i, len(pts) - 2, 1.0), d
        if best is not None:
            return best
        # ...else a wire running between them, where it runs.
        for i, pts in enumerate(wires_points):
            seg, frac, d = _nearest_on_polyline((tx, ty), pts)
            if d <= best_d:
                best, best_d = Catch(i, seg, frac), d
        return best


@dataclass(frozen=True)
class Catch:
    """A wire caught by the jaws: on its segment `segment` (0 at the root), at
    `fraction` of that segment's length from its start (1.0 on the last: the tip)."""

    wire: int
    segment: int
    fraction: float


def _nearest_on_polyline(p, pts) -> tuple[int, float, float]:
    """(segment, fraction along it, distance) of the point of a polyline nearest p.
    Ties go to the segment nearer the tip (the jaws reach a wire from its free end)."""
    px, py = float(p[0]), float(p[1])
    best = (0, 0.0, math.inf)
    rows = pts.tolist() if hasattr(pts, "tolist") else pts
    for k in range(len(rows) - 1):
        (ax, ay), (bx, by) = rows[k], rows[k + 1]
        dx, dy = bx - ax, by - ay
        L2 = dx * dx + dy * dy
        f = 0.0 if L2 <= 0.0 else min(1.0, max(0.0, ((px - ax) * dx + (py - ay) * dy) / L2))
        d = math.hypot(ax + f * dx - px, ay + f * dy - py)
        if d <= best[2]:
            best = (k, f, d)
    return best
