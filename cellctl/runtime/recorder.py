"""The flight recorder: the last cycles of the control loop, kept in a ring.

One tuple per tick in a preallocated ring (libfranka attaches the last cycles to
every ControlException; here every Fault carries them). `snapshot()` returns the
rows oldest first as a structured array with named columns; the control process
copies it into shared memory when a fault happens, for the service to keep.
"""

from __future__ import annotations

import numpy as np

COLUMNS: tuple[str, ...] = (
    "tick", "t_s", "late_us", "compute_us",
    "q0", "q1", "q2", "qd0", "qd1", "qd2", "tau0_nm", "tau1_nm", "tau2_nm",
    "x_px", "y_px", "xo_px", "yo_px", "phase", "target", "V", "grip", "mode", "age_ms",
)
COL = {name: i for i, name in enumerate(COLUMNS)}
DTYPE = np.dtype([(c, "f8") for c in COLUMNS])


class FlightRecorder:
    """A ring of the last `capacity` ticks. A tick stores a reference to its tuple
    (no conversion in the hot path); `snapshot()` builds the array when asked, after
    a fault or for a person."""

    def __init__(self, capacity: int):
        if capacity < 2:
            raise ValueError("flight recorder capacity must be at least 2 rows")
        self.capacity = capacity
        self._ring: list = [None] * capacity
        self.count = 0

    def record(self, row: tuple) -> None:
        """One tick: a tuple in COLUMNS order."""
        self._ring[self.count % self.capacity] = row
        self.count += 1

    def snapshot(self) -> np.ndarray:
        """The recorded ticks, oldest first, as a structured array (named columns)."""
        n, cap = self.count, self.capacity
        k = min(n, cap)
        start = n % cap if n > cap else 0
        rows = [self._ring[(start + i) % cap] for i in range(k)]
        raw = np.array(rows, float).reshape(k, len(COLUMNS))
        return to_structured(raw)


def to_structured(raw: np.ndarray) -> np.ndarray:
    """(k, len(COLUMNS)) floats → a structured array with COLUMNS as fields."""
    out = np.empty(len(raw), DTYPE)
    for c, i in COL.items():
        out[c] = raw[:, i]
    return out
