"""Disturbances of the simulated cell: an operator's hand pulling a wire, and
camera faults (dropped frames, late frames, a wire hidden for a while).

A `Hand` takes one wire's tip, moves it a few millimetres and lets go: pulled out
of the gripper (experiment 2) it exceeds the clamp's holding force, pulled out of
a groove (experiment 3) the retention force.
Each disturbance is armed by a trigger — a time, or an event of the world
(e.g. the Green wire grasped) plus a delay.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class Trigger:
    after_event: tuple[str, int] | None = None  # (kind, wire), e.g. ("grasped", 2)
    at_s: float | None = None                   # or an absolute time
    delay_s: float = 0.0
    t_fire: float | None = None                 # set when armed

    def arm(self, t: float, event: tuple[str, int]) -> None:
        if self.t_fire is None and self.after_event is not None and event == self.after_event:
            self.t_fire = t + self.delay_s

    def due(self, t: float) -> bool:
        if self.t_fire is None and self.at_s is not None:
            self.t_fire = self.at_s + self.delay_s
        return self.t_fire is not None and t >= self.t_fire


@dataclass
class Hand:
    """An operator's fingers take wire `wire`'s tip and move it by `offset_m` (from
    where it is when the pull starts) within `move_s`, hold it, and let go at
    `duration_s`. The world realises this with a constraint to a mocap body, so the
    hand is as strong as needed: the clamp's or the groove's force limit decides
    whether the wire comes out."""

    wire: int
    offset_m: tuple[float, float]
    trigger: Trigger
    duration_s: float = 0.10
    move_s: float = 0.05
    kind: str = "pull"
    t_start: float | None = None
    start: tuple[float, float] | None = None
    done: bool = False

    def position(self, t: float, tip_xy) -> tuple[float, float] | None:
        """Where the fingers are at t, or None when the hand is not on the wire."""
        if self.done:
            return None
        if self.t_start is None:
            if not self.trigger.due(t):
                return None
            self.t_start = t
            self.start = (float(tip_xy[0]), float(tip_xy[1]))
        el = t - self.t_start
        if el > self.duration_s:
            self.done = True
            return None
        f = min(1.0, el / self.move_s)
        f = f * f * (3 - 2 * f)  # smooth start and stop
        return (self.start[0] + f * self.offset_m[0], self.start[1] + f * self.offset_m[1])


@dataclass
class CameraFault:
    """Frames dropped, delivered late, or one wire hidden, during [start, start + dur)."""

    kind: str                  # "drop" | "late" | "hide"
    trigger: Trigger
    duration_s: float
    wire: int | None = None    # for "hide"
    extra_latency_s: float = 0.03  # for "late"
    t_start: float | None = field(default=None)

    def active(self, t: float) -> bool:
        """Whether the fault acts on a frame exposed at t: from the first frame at or
        after its trigger, for `duration_s` — never before that start, should a frame
        come with an earlier time."""
        if self.t_start is None:
            if not self.trigger.due(t):
                return False
            self.t_start = t
        return 0.0 <= t - self.t_start < self.duration_s
