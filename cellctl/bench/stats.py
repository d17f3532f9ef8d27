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
