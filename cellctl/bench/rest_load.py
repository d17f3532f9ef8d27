"""A REST load generator for `cellctl bench service`, run as its own process so that
it does not share the service's interpreter: requests at a fixed rate (an open loop:
each is sent at its scheduled time, or at once when the previous one ran late), a mix
of what the MES and dashboards read. Prints one JSON object of latencies in ms.

    python -m cellctl.bench.rest_load URL TOKEN RATE_HZ SECONDS
"""

from __future__ import annotations

import json
import sys
import time

import httpx
import numpy as np

PATHS = ("/status", "/status", "/counters", "/handoff", "/cycles?limit=10", "/production",
         "/status", "/faults?limit=5", "/status", "/metrics")


def main(url: str, token: str, rate_hz: float, seconds: float) -> dict:
    lat_ms: list[float] = []
    errors = 0
    behind = 0
    period = 1.0 / rate_hz
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"},
                      timeout=5.0) as c:
        c.get("/status")                                    # connect outside the timing
        t0 = time.perf_counter()
        n = int(seconds * rate_hz)
        for k in range(n):
            due = t0 + k * period
            now = time.perf_counter()
            if now < due:
                time.sleep(due - now)
            else:
                behind += now - due > period
            t = time.perf_counter()
            try:
                r = c.get(PATHS[k % len(PATHS)])
                if r.status_code != 200:
                    errors += 1
            except httpx.HTTPError:
                errors += 1
            lat_ms.append((time.perf_counter() - t) * 1e3)
        wall = time.perf_counter() - t0
    a = np.asarray(lat_ms)
    return {"requests": len(a), "rate_hz": len(a) / wall, "errors": errors, "behind": behind,
            "latency_ms": a.round(3).tolist()}


if __name__ == "__main__":
    u, tok, rate, secs = sys.argv[1:5]
    print(json.dumps(main(u, tok, float(rate), float(secs))))
