"""`cellctl bench service`: the whole service as it runs on the line — `cellctl run` on
the simulated cell with rendered vision, an MES order of N cables, the soldering
hand-off answered at once — measured from outside, as the line sees it:

- cables per hour over the order (first cable in → last cable out) and its outcomes;
- REST latency under a fixed request rate from a second process (rest_load.py), in
  alternate windows with and without that load;
- the control loop's wake-up lateness in the same windows (its 1 µs histograms, read
  over REST at each window's edges), so the load's effect on the loop is seen in the
  same run;
- Zenoh `state`: how long after the tick it describes a subscriber in another process
  has it (the sample carries the tick's CLOCK_MONOTONIC time), for two subscribers in
  processes of their own (state_probe.py): one at the normal scheduler, one at the
  telemetry's SCHED_FIFO priority.
"""

from __future__ import annotations

import itertools
import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cellctl.bench.stats import percentiles
from cellctl.config import load_config
from cellctl.netutil import free_port
from cellctl.runtime.channels import HIST_BINS
from cellctl.runtime.histogram import hist_stats
from cellctl.runtime.rt import keep_off_cpu, loop_cpu


def _hist(d: dict) -> np.ndarray:
    h = np.zeros(HIST_BINS)
    for k, v in d["lateness_hist"].items():
        h[int(k)] = v
    return h


class _StateProbe:
    """A state_probe.py process: subscribed when constructed, its figures at finish()."""

    def __init__(self, endpoint: str, key: str, sched_fifo_priority: int):
        self.proc = subprocess.Popen([sys.executable, "-m", "cellctl.bench.state_probe",
                                      endpoint, key, str(sched_fifo_priority)],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError("bench service: the Zenoh state probe did not start")

    def finish(self) -> dict:
        out, _ = self.proc.communicate(timeout=30)
        return json.loads(out.strip().splitlines()[-1])

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


def run(config_path: str, cables: int = 200, rate_hz: float = 200.0, window_s: float = 30.0,
        first_seed: int = 1) -> dict:
    import httpx

    cfg = load_config(config_path)
    telemetry_priority = cfg.zenoh.sched_fifo_priority
    # The bench's own processes (this one, the REST load, the Zenoh probes) keep off the
    # control loop's core, as other programs on a cell PC should (docs/runtime.md); the
    # service they start puts its control process there itself.
    keep_off_cpu(loop_cpu(cfg.loop.cpu))
    token = secrets.token_urlsafe(24)
    api, zport = free_port(), free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("CELLCTL__")}
    env.update({"CELLCTL__API__PORT": str(api),
                "CELLCTL__ZENOH__LISTEN": f'["tcp/127.0.0.1:{zport}"]',
                "CELLCTL__PRODUCTION__SIMULATED_SOLDER_S": "0",
                "CELLCTL__API__TOKENS__MES": token})
    url = f"http://127.0.0.1:{api}/api/v1"
    with tempfile.TemporaryDirectory() as tmp:
        err = open(Path(tmp) / "stderr.txt", "w")  # noqa: SIM115 (closed below)
        out = open(Path(tmp) / "stdout.txt", "w")  # noqa: SIM115 (closed below)
        proc = subprocess.Popen([sys.executable, "-m", "cellctl.cli", "run", "--config",
                                 config_path, "--data-dir", str(Path(tmp) / "data"),
                                 "--first-seed", str(first_seed)], env=env,
                                stdout=out, stderr=err)
        probes: dict[str, _StateProbe] = {}
        zenoh_ms: dict[str, dict] = {}
        try:
            c = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"},
                             timeout=10.0)
            _wait_ready(c, proc)
            endpoint, key = f"tcp/127.0.0.1:{zport}", "cellctl/*/*/state"
            probes["plain"] = _StateProbe(endpoint, key, 0)
            probes["at_priority"] = _StateProbe(endpoint, key, telemetry_priority)
            time.sleep(2.0)                                  # the subscriber has met the cell
            r = c.post("/production/start", json={"order_id": "bench", "count": cables})
            if r.status_code != 202:
                raise RuntimeError(f"bench service: the order was refused: {r.text}")
            windows = _alternate(c, url, token, rate_hz, window_s)
            zenoh_ms = {name: p.finish() for name, p in probes.items()}
            _, items = _all_cycles(c)
            c.close()
        finally:
            for p in probes.values():
                p.kill()
            proc.send_signal(signal.SIGTERM)
            proc.wait(30)
            err.close()
            out.close()
        wire_out = _done_with_a_wire_out(Path(tmp) / "stdout.txt")
    res = _summary(cables, items, windows, rate_hz)
    res["done_with_a_wire_out"] = wire_out
    res["zenoh_state_ms"] = zenoh_ms
    return res


def _done_with_a_wire_out(stdout_path: Path) -> list[dict]:
    """The cables the service reported done while the simulated world held fewer wires
    in their grooves (its `cable` lines' `seated_truth`): what a line would have
    soldered with a wire out. Only the simulated cell knows this."""
    out = []
    for line in stdout_path.read_text().splitlines():
        try:
            ev = json.loads(line)
        except ValueError:
            continue
        if (ev.get("event") == "cable" and ev.get("outcome") == "done"
                and 0 <= ev.get("seated_truth", -1) < ev.get("n_wires", 0)):
            out.append({"cable_id": ev["cable_id"], "seed": ev["seed"],
                        "seated_truth": ev["seated_truth"], "n_wires": ev["n_wires"]})
    return out


def _wait_ready(c, proc, timeout_s: float = 120.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if proc.poll() is not None:
            raise RuntimeError("bench service: the service exited while starting")
        try:
            if c.get("/ready").status_code == 200:
                return
        except Exception:  # not listening yet
            pass
        time.sleep(0.1)
    raise RuntimeError("bench service: the service did not become ready")


def _alternate(c, url: str, token: str, rate_hz: float, window_s: float) -> dict:
    """Windows with and without REST load until the order is done."""
    out = {"load": {"hist": np.zeros(HIST_BINS), "lat": [], "rate": [], "errors": 0,
                    "spans": []},
           "idle": {"hist": np.zeros(HIST_BINS), "spans": []}}
    loaded = rate_hz > 0          # --rate 0: production alone, no REST load at all
    while c.get("/status").json()["order"] is not None:
        h0 = _hist(c.get("/diagnostics/loop", params={"histogram": True}).json())
        t_start = time.time()
        if loaded:
            r = subprocess.run([sys.executable, "-m", "cellctl.bench.rest_load", url, token,
                                str(rate_hz), str(window_s)], capture_output=True, text=True,
                               timeout=window_s * 3 + 30, check=True)
            res = json.loads(r.stdout)
            w = out["load"]
            w["lat"] += res["latency_ms"]
            w["rate"].append(res["rate_hz"])
            w["errors"] += res["errors"]
        else:
            t_end = time.monotonic() + window_s
            while time.monotonic() < t_end and c.get("/status").json()["order"] is not None:
                time.sleep(0.5)
        h1 = _hist(c.get("/diagnostics/loop", params={"histogram": True}).json())
        out["load" if loaded else "idle"]["hist"] += h1 - h0
        out["load" if loaded else "idle"]["spans"].append((t_start, time.time()))
        loaded = not loaded and rate_hz > 0
    return out


def _all_cycles(c) -> tuple[int, list[dict]]:
    items: list[dict] = []
    while True:
        page = c.get("/cycles", params={"limit": 1000, "offset": len(items)}).json()
        items += page["items"]
        if len(items) >= page["total"] or not page["items"]:
            return page["total"], items


def _summary(cables: int, items: list[dict], w: dict, rate_hz: float) -> dict:
    outcomes = {k: sum(i["outcome"] == k for i in items) for k in ("soldered", "rejected",
                                                                    "aborted")}
    span = (items[-1]["finished_unix"] - items[0]["started_unix"]) if items else float("nan")
    ct = [i["cycle_time_s"] for i in items]
    load = w["load"]
    gaps = [b["started_unix"] - a["finished_unix"] for a, b in itertools.pairwise(items)]
    return {
        "bench": "service", "cables": len(items), "ordered": cables, "outcomes": outcomes,
        "cables_per_hour": round(len(items) / span * 3600, 1) if items else None,
        "cycle_time_s": {**{k: round(v, 3) for k, v in percentiles(ct, (50, 95)).items()},
                         "mean": round(float(np.mean(ct)), 3)} if ct else None,
        "between_cables_s": percentiles(gaps, (50, 99)),
        "cables_per_hour_by_window": {k: _rate_in(items, w[k]["spans"])
                                      for k in ("load", "idle")},
        "not_soldered": [{"cable_id": i["cable_id"], "seed": i["seed"], "outcome": i["outcome"],
                          "reason": i["reason"], "cycle_time_s": round(i["cycle_time_s"], 2)}
                         for i in items if i["outcome"] != "soldered"],
        "rest": {"target_rate_hz": rate_hz,
                 "rate_hz": round(float(np.median(load["rate"])), 1) if load["rate"] else None,
                 "requests": len(load["lat"]), "errors": load["errors"],
                 "latency_ms": percentiles(load["lat"], (50, 99, 99.9))},
        "loop_lateness": {"with_rest_load": hist_stats(load["hist"]),
                          "without": hist_stats(w["idle"]["hist"])},
    }


def _rate_in(items: list[dict], spans: list[tuple[float, float]]) -> float | None:
    """Cables per hour over the windows of one kind, by each cable's finish time."""
    total = sum(b - a for a, b in spans)
    n = sum(any(a <= i["finished_unix"] < b for a, b in spans) for i in items)
    return round(n / total * 3600, 1) if total > 0 else None


def render(res: dict) -> str:
    r, lo = res["rest"], res["loop_lateness"]

    def late(d):
        return (f"p50 {d['p50_us']} µs  p99 {d['p99_us']} µs  p99.9 {d['p999_us']} µs  "
                f"max {d['max_us']} µs  late>1ms {d['late']}")
    return "\n".join([
        f"service: {res['cables']} cables ({res['outcomes']}), "
        f"{res['cables_per_hour']} cables/h, cycle median {res['cycle_time_s']['p50']} s "
        f"p95 {res['cycle_time_s']['p95']} s mean {res['cycle_time_s']['mean']} s; between "
        f"cables p50 {res['between_cables_s']['p50']} s; cables/h in windows with REST "
        f"load {res['cables_per_hour_by_window']['load']}, without "
        f"{res['cables_per_hour_by_window']['idle']}",
        *[f"  not soldered: cable {x['cable_id']} (seed {x['seed']}): {x['outcome']} "
          f"{x['reason']} after {x['cycle_time_s']} s" for x in res["not_soldered"]],
        f"done with a wire out of its groove (the simulated world's truth): "
        f"{len(res.get('done_with_a_wire_out', []))}"
        + "".join(f"; cable {x['cable_id']} (seed {x['seed']}) {x['seated_truth']}/"
                  f"{x['n_wires']} seated" for x in res.get("done_with_a_wire_out", [])),
        f"REST at {r['rate_hz']} req/s ({r['requests']} requests, {r['errors']} errors): "
        f"p50 {r['latency_ms']['p50']} ms  p99 {r['latency_ms']['p99']} ms  "
        f"p99.9 {r['latency_ms']['p99.9']} ms",
        f"loop with REST load:    {late(lo['with_rest_load'])}",
        f"loop without REST load: {late(lo['without'])}",
        *[_zenoh_line(name, z) for name, z in res["zenoh_state_ms"].items()],
    ])


def _zenoh_line(name: str, z: dict) -> str:
    who = (f"subscriber at SCHED_FIFO {z['sched_fifo_priority']}" if z["sched_fifo_priority"]
           else "subscriber at the normal scheduler")
    return (f"Zenoh state, tick → {who}: p50 {z['p50']} ms  p99 {z['p99']} ms "
            f"({z['samples']} samples); sampled → subscriber: p50 {z['from_sampling']['p50']} "
            f"ms p99 {z['from_sampling']['p99']} ms; put → subscriber: p50 "
            f"{z['from_put']['p50']} ms p99 {z['from_put']['p99']} ms")


__all__ = ["render", "run"]
