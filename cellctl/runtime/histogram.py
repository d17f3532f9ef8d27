"""Order statistics of values kept in 1 µs bins (the control process' timing
histograms: O(1) per tick to keep, any percentile afterwards)."""

from __future__ import annotations

import numpy as np


def hist_stats(hist: np.ndarray, late_us: float = 1000.0) -> dict:
    """p50/p99/p99.9/max and the count beyond `late_us` of values in 1 µs bins."""
    total = float(hist.sum())
    if total == 0:
        return {"p50_us": None, "p99_us": None, "p999_us": None, "max_us": None, "late": 0}
    cum = np.cumsum(hist)

    def q(p: float) -> float:
        return float(np.searchsorted(cum, p * total))

    nz = np.flatnonzero(hist)
    return {"p50_us": q(0.5), "p99_us": q(0.99), "p999_us": q(0.999),
            "max_us": float(nz[-1]), "late": int(hist[int(late_us) + 1:].sum())}
