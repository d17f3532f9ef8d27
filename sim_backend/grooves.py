"""The groove fixture: a pressed-in wire is held until pulled out.

A free (not held) wire tip that comes within `capture_radius_m` of an empty groove
is caught by it; the world then holds the tip there with a constraint whose force
may not exceed the retention force. Pulled harder, the wire escapes.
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
        """Catch a free wire near an empty groove; returns the groove index."""
        if wire in self.groove_of:
            return None
        r = self.cfg.capture_radius_m
        for j, (gx, gy) in enumerate(self.xy):
            if self.occupant[j] is None and math.hypot(tip_xy[0] - gx, tip_xy[1] - gy) <= r:
                self.occupant[j] = wire
                self.groove_of[wire] = j
                return j
        return None

    def release(self, wire: int) -> int:
        j = self.groove_of.pop(wire)
        self.occupant[j] = None
        return j
