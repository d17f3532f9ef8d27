"""How much CPU this guest's host took over a stretch of a test: the `steal` column of
/proc/stat (time a vCPU was ready to run and the hypervisor ran something else).

The hardware-in-the-loop tests run four processes against one emulated bus on a
2-core VM; where the host steals a large share of the CPU their link falls behind,
which is this development machine's limit and not the code's. They fail as usual on a
host that steals less than STEAL_LIMIT, and are reported as known failures above it.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

STEAL_LIMIT = 0.10


def _cpu_times() -> tuple[int, int] | None:
    """(steal, total) jiffies over all CPUs, or None where /proc/stat is not there."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()
        values = [int(v) for v in fields[1:9]]
        return values[7], sum(values)
    return None


class StolenCpu:
    """`with StolenCpu() as s: ...` then `s.fraction`: the share stolen meanwhile."""

    def __init__(self) -> None:
        self.fraction = 0.0
        self._start: tuple[int, int] | None = None

    def __enter__(self) -> StolenCpu:
        self._start = _cpu_times()
        return self

    def __exit__(self, *exc) -> None:
        end = _cpu_times()
        if self._start is not None and end is not None and end[1] > self._start[1]:
            self.fraction = (end[0] - self._start[0]) / (end[1] - self._start[1])


def known_if_stolen(stolen: StolenCpu, check, *args) -> None:
    """Run `check(*args)`; an AssertionError is reported as a known failure (pytest's
    xfail) where the host stole STEAL_LIMIT or more of the CPU, else raised."""
    import pytest

    try:
        check(*args)
    except AssertionError:
        if stolen.fraction >= STEAL_LIMIT:
            pytest.xfail(f"the host stole {stolen.fraction:.0%} of the CPU (issue 9)")
        raise
