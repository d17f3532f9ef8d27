"""An axis' units between the joint (rad, m; N·m, N) and its motor (counts, motor N·m),
shared by every motion driver that talks to encoders and amplifiers.

- position: q = direction · counts / counts_per_rev · 2π / gear_ratio (revolute), or
  · lead_m / gear_ratio (prismatic, `lead_m` metres per screw revolution);
- torque: τ_motor = direction · τ / gear_ratio (revolute), or
  direction · F · lead_m / (2π · gear_ratio) (prismatic).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from drivers.errors import DriverConfigError


@dataclass(frozen=True)
class AxisUnits:
    counts_per_rev: float
    gear_ratio: float = 1.0
    direction: int = 1
    kind: str = "revolute"          # or "prismatic"
    lead_m: float = 0.0             # prismatic: metres per screw revolution

    @classmethod
    def names(cls) -> set[str]:
        return {f.name for f in fields(cls)}

    @classmethod
    def from_options(cls, where: str, d, extra: set[str] = frozenset()) -> AxisUnits:
        """From a config mapping; `extra` are keys the caller takes itself. Every
        problem is named with `where` (e.g. "canopen402 axes[1]")."""
        if not isinstance(d, dict):
            raise DriverConfigError(f"{where}: must be a mapping of axis options")
        known = cls.names() | set(extra)
        unknown = set(d) - known
        if unknown:
            raise DriverConfigError(f"{where}: unknown option(s) {', '.join(sorted(unknown))} "
                                    f"(options: {', '.join(sorted(known))})")
        if "counts_per_rev" not in d:
            raise DriverConfigError(f"{where}: counts_per_rev is needed")
        a = cls(**{k: d[k] for k in d if k in cls.names()})
        problems = []
        if not (_number(a.counts_per_rev) and a.counts_per_rev > 0):
            problems.append("counts_per_rev must be a positive number")
        if not (_number(a.gear_ratio) and a.gear_ratio > 0):
            problems.append("gear_ratio must be a positive number")
        if a.direction not in (1, -1):
            problems.append("direction must be 1 or -1")
        if a.kind not in ("revolute", "prismatic"):
            problems.append("kind must be revolute or prismatic")
        if a.kind == "prismatic" and not (_number(a.lead_m) and a.lead_m > 0):
            problems.append("a prismatic axis needs lead_m > 0 (metres per revolution)")
        if problems:
            raise DriverConfigError(f"{where}: {'; '.join(problems)}")
        return a

    def joint_per_count(self) -> float:
        per_rev = 2.0 * math.pi if self.kind == "revolute" else self.lead_m
        return self.direction * per_rev / (self.counts_per_rev * self.gear_ratio)

    def motor_per_joint_torque(self) -> float:
        if self.kind == "revolute":
            return self.direction / self.gear_ratio
        return self.direction * self.lead_m / (2.0 * math.pi * self.gear_ratio)


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
