"""Order statistics for benchmark figures."""

from __future__ import annotations

import numpy as np


def percentiles_us(samples_ns, qs=(50, 99, 99.9)) -> dict[str, float]:
    a = np.asarray(samples_ns, dtype=float) / 1e3
    out = {}
    for q in qs:
        key = "median_us" if q == 50 else f"p{str(q).replace('.', '')}_us"
        out[key] = round(float(np.percentile(a, q)), 2)
    out["max_us"] = round(float(a.max()), 2)
    return out


def percentiles(a, qs=(50, 99)) -> dict[str, float | None]:
    """{"p50": …, "p99": …} of the samples, rounded to 3 decimals (None where empty)."""
    if len(a) == 0:
        return {f"p{q}": None for q in qs}
    return {f"p{q}": round(float(np.percentile(a, q)), 3) for q in qs}
