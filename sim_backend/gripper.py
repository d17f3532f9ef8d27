"""Solenoid gripper: a valve with closing/opening times and a friction clamp.

The jaws take `close_time_s` to shut after the valve is commanded. At that instant
the tip of a wire lying between the jaws (within `capture_radius_m` of the tool
point) is caught — unless the gripper is moving faster than `capture_speed_m_s`,
when the jaws miss. A caught wire is held by a stiff spring-damper (the jaws'
compliance) whose force may not exceed friction × clamp force (3.7 N in the
paper): pull harder and the wire slips out.
"""

from __future__ import annotations

import math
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

    def try_capture(self, tool_xy, tool_speed: float, tips_xy, free: list[bool]) -> int | None:
        """The wire whose tip lies between the shut jaws, if the jaws did not miss it."""
        if tool_speed > self.cfg.capture_speed_m_s:
            return None
        best, best_d = None, self.cfg.capture_radius_m
        for i, (x, y) in enumerate(tips_xy):
            if not free[i]:
                continue
            d = math.hypot(x - tool_xy[0], y - tool_xy[1])
            if d <= best_d:
                best, best_d = i, d
        return best
