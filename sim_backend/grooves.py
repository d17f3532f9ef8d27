"""The groove fixture: a pressed-in wire is held until pulled out.

A wire the gripper releases with its tip within `capture_radius_m` of an empty
groove is pressed into it (the nearest); the world then holds the tip there with a
constraint whose force may not exceed the retention force. Pulled harder, the wire
escapes.
"""

from __future__ import annotations

import math

from cellctl.config import SimGrooveConfig


class GrooveFixture:
    def __init__(self, cfg: SimGrooveConfig, grooves_xy):
        self.cfg = cfg
        self.retention_n = cfg.retention_force_n
        self.xy = [tuple(map(float, g)) for g in grooves_xy]
        self.reset()

    def reset(self) -> None:
        self.occupant: list[int | None] = [None] * len(self.xy)
        self.groove_of: dict[int, int] = {}

    def capture(self, wire: int, tip_xy) -> int | None:
        """Press a released wire into the nearest empty groove in reach; its index."""
        if wire in self.groove_of:
            return None
        r = self.cfg.capture_radius_m
        best, best_d = None, r
        for j, (gx, gy) in enumerate(self.xy):
            d = math.hypot(tip_xy[0] - gx, tip_xy[1] - gy)
            if self.occupant[j] is None and d <= best_d:
                best, best_d = j, d
        if best is not None:
            self.occupant[best] = wire
            self.groove_of[wire] = best
        return best


    def release(self, wire: int) -> int:
        j = self.groove_of.pop(wire)
        self.occupant[j] = None
        return j
