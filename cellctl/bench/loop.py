"""`cellctl bench loop`: the 1 kHz loop under the full simulated service, and a C
`clock_nanosleep` loop built on the spot, in the same run (docs/design.md 3.6).

1. `cellctl run`'s service on the simulated cell (control process at its real-time
   settings, vision process rendering and detecting every frame at 60 fps,
   production of random cables) for `duration` s; the control process keeps
   histograms (1 µs bins) of its wake-up lateness, tick compute time (read →
   controller → write, the MuJoCo step inside the sim driver's write) and period.
2. The control process is paused; the vision process goes on rendering and
   detecting at 60 fps, so the machine carries the same load; the C loop runs for
   as long at the same SCHED_FIFO priority and CPU, its samples binned as the Python
   loop's.
The two alternate in windows of about 10 s (up to six), so that a slow minute of this
shared machine falls on both alike; the histograms of all windows are summed.

Over HIL (`--hil`) the Python loop cannot be paused (the drives would stop on the
master's silence), so the C loop runs beside it for the whole cable, on the same core,
its deadlines half a period off the Python loop's grid (published by the control
process) and one priority above it: it takes a few µs a period, between two of the
Python loop's ticks, and what the core's kernel and hypervisor do to one loop in that
run they do to the other.

Both are printed with the same keys: p50/p99/p99.9/max of the wake-up lateness
(how long after its absolute deadline the loop was running) and `late`, the ticks
late by more than 1 ms; and the period jitter |period − 1 ms| beside it.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cellctl.runtime.channels import HIST_BINS, Command
from cellctl.runtime.histogram import hist_stats
from cellctl.runtime.service import CellService, ServiceOptions

C_SOURCE = Path(__file__).with_name("rtloop.c")


def _jitter_hist(period_hist: np.ndarray, nominal_us: int) -> np.ndarray:
    idx = np.abs(np.arange(len(period_hist)) - nominal_us)
    out = np.zeros(len(period_hist))
    np.add.at(out, idx, period_hist)
    return out


def build_c_loop(workdir: Path) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("bench loop: no C compiler (cc) to build the reference loop")
    exe = workdir / "rtloop"
    subprocess.run([cc, "-O2", "-o", str(exe), str(C_SOURCE)], check=True)
    return exe


def _c_hist(values_ns: list[int]) -> np.ndarray:
    """The C loop's samples in the Python loop's 1 µs bins (the last bin: the rest)."""
    us = np.minimum(np.asarray(values_ns, dtype=np.int64) // 1000, HIST_BINS - 1)
    return np.bincount(np.maximum(us, 0), minlength=HIST_BINS).astype(float)


def _c_hists(c: dict, period_us: int) -> tuple[np.ndarray, np.ndarray]:
    """The C loop's output as histograms: wake-up lateness, period jitter."""
    jitter = np.abs(np.asarray(c["period_ns"], dtype=np.int64) - period_us * 1000)
    return _c_hist(c["lateness_ns"]), _c_hist(jitter)


def run(config_path: str | None, duration_s: float = 10.0, environ=None,
        windows: int | None = None) -> dict:
    """`duration_s` of each loop, in alternating windows (Python, then C, ...), so that
    the machine's slow minutes fall on both alike; the histograms are summed."""
    lines: list[dict] = []
    svc = CellService(ServiceOptions(config_path=config_path, environ=environ,
                                     log=lines.append, first_seed=0))
    cfg = svc.cfg
    period_us = round(1e6 / cfg.loop.rate_hz)
    n_win = windows or max(1, min(6, int(duration_s // 5)))
    win_s = duration_s / n_win
    keys = ("late_hist", "compute_hist", "period_hist", "work_hist")
    h = {k: np.zeros(HIST_BINS) for k in keys}
    c_late, c_period = np.zeros(HIST_BINS), np.zeros(HIST_BINS)
    c_fifo = False
    with tempfile.TemporaryDirectory() as tmp:
        exe = build_c_loop(Path(tmp))
        svc.start()
        try:
            worker = threading.Thread(target=svc.produce, daemon=True)
            worker.start()
            time.sleep(1.0)                    # the first cable under way
            tm = svc.ch.timing
            cpu = int(svc.state("rt_cpu"))
            py_fifo = bool(svc.state("rt_fifo"))
            prio = cfg.loop.sched_fifo_priority if py_fifo else 0
            for _ in range(n_win):
                h0 = {k: tm.field(k).copy() for k in keys}
                time.sleep(win_s)
                for k in keys:
                    h[k] += tm.field(k) - h0[k]
                svc.send(Command.SUSPEND)
                svc.send(Command.FREERUN, 1.0, to="vision")
                res = subprocess.run([str(exe), str(period_us * 1000),
                                      str(int(win_s * cfg.loop.rate_hz)), str(prio),
                                      str(max(cpu, 0)), "raw"], capture_output=True,
                                     text=True, check=True, timeout=win_s * 3 + 30)
                c = json.loads(res.stdout)
                c_fifo = c["fifo"]
                late_h, jitter_h = _c_hists(c, period_us)
                c_late += late_h
                c_period += jitter_h
                svc.send(Command.FREERUN, 0.0, to="vision")
                svc.send(Command.RESUME)
            svc.stop_requested = True
            worker.join(5.0)
        finally:
            svc.shutdown()
    comp = hist_stats(h["compute_hist"])
    work = hist_stats(h["work_hist"])
    cables = [r for r in svc.records if r.outcome == "done"]
    return {
        "bench": "loop", "duration_s": duration_s, "windows": n_win,
        "python": hist_stats(h["late_hist"]), "c": hist_stats(c_late),
        "period_jitter": {"python": hist_stats(_jitter_hist(h["period_hist"], period_us)),
                          "c": hist_stats(c_period)},
        "compute_us": {"median": comp["p50_us"], "p99": comp["p99_us"], "max": comp["max_us"]},
        "tick_work_us": {"median": work["p50_us"], "p99": work["p99_us"]},
        "ticks": {"python": int(h["late_hist"].sum()), "c": int(c_late.sum())},
        "sched_fifo": {"python": py_fifo, "c": c_fifo},
        "cables_done": len(cables), "vision": cfg.sim.service_vision,
        "cables_not_done": _not_done(svc.records),
    }


def _not_done(records) -> list[dict]:
    """The cables that ended otherwise than done — but the one the bench's own stop
    ended: a fault that stops the cell leaves the loop ticking stopped (a read, nothing
    else) for the rest of the run, and its figures are then not those of a working
    cell."""
    return [{"seed": r.seed, "outcome": r.outcome, "fault": r.fault}
            for r in records if r.outcome != "done"
            and not (r.outcome == "stopped" and r.fault in (None, "stop_requested"))]


def run_hil(config_path: str | None = None, scenario: str = "exp1", seed: int = 0) -> dict:
    """The 1 kHz loop over HIL (config/hil.yaml): the service with the device drivers
    against the simulated cell served as CANopen devices, for the whole of one cable,
    and the C loop beside it on the same core, half a period off its grid."""
    from cellctl import hilrun

    config = str(config_path or hilrun.HIL_CONFIG)
    keys = ("late_hist", "compute_hist", "period_hist", "work_hist")
    with tempfile.TemporaryDirectory() as tmp:
        exe = build_c_loop(Path(tmp))
        with hilrun.hil_service(config, scenario, seed, lambda _line: None) as (
                svc, start_s, _world):
            commissioned = hilrun.commissioning(svc)
            tm = svc.ch.timing
            period_us = round(1e6 / svc.cfg.loop.rate_hz)
            py_fifo = bool(svc.state("rt_fifo"))
            c_loop = _start_beside(exe, svc, period_us, py_fifo)
            h0 = {k: tm.field(k).copy() for k in keys}
            t0 = time.perf_counter()
            try:
                svc.produce()
                duration_s = time.perf_counter() - t0
                h = {k: tm.field(k) - h0[k] for k in keys}   # before the C loop reports
            finally:
                c = _stop_beside(c_loop)
    c_late, c_period = _c_hists(c, period_us)
    rec = svc.records[0] if svc.records else None
    comp, work = hist_stats(h["compute_hist"]), hist_stats(h["work_hist"])
    return {
        "bench": "loop", "duration_s": round(duration_s, 2), "windows": 1,
        "python": hist_stats(h["late_hist"]), "c": hist_stats(c_late),
        "period_jitter": {"python": hist_stats(_jitter_hist(h["period_hist"], period_us)),
                          "c": hist_stats(c_period)},
        "compute_us": {"median": comp["p50_us"], "p99": comp["p99_us"], "max": comp["max_us"]},
        "tick_work_us": {"median": work["p50_us"], "p99": work["p99_us"]},
        "ticks": {"python": int(h["late_hist"].sum()), "c": int(c_late.sum())},
        "sched_fifo": {"python": py_fifo, "c": c["fifo"]},
        "c_beside": {"priority": c_loop.priority, "cpu": c_loop.cpu,
                     "grid_offset_us": c["grid_offset_us"]},
        "cables_done": int(rec is not None and rec.outcome == "done"), "vision": "pipeline",
        "hil": {"scenario": scenario, "seed": seed, **commissioned,
                "service_start_s": round(start_s, 3),
                "late_device_cycles": rec.late_device if rec else None,
                "cable": rec.outcome if rec else None},
    }


@dataclass
class _CBeside:
    proc: subprocess.Popen
    priority: int
    cpu: int
    period_ns: int
    grid_ns: int


def _start_beside(exe: Path, svc, period_us: int, py_fifo: bool) -> _CBeside:
    """The C loop on the Python loop's core, one priority above it (it must not wait on
    the Python loop's ticks to measure the core), half a period off its grid."""
    cpu = max(int(svc.state("rt_cpu")), 0)
    prio = min(svc.cfg.loop.sched_fifo_priority + 1, 99) if py_fifo else 0
    grid_ns = round(svc.state("deadline_t0_s") * 1e9)
    max_ticks = 600 * round(1e6 / period_us)      # ten minutes: past any cable's timeout
    proc = subprocess.Popen([str(exe), str(period_us * 1000), str(max_ticks), str(prio),
                             str(cpu), "raw", str(grid_ns)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return _CBeside(proc, prio, cpu, period_us * 1000, grid_ns)


def _stop_beside(c: _CBeside) -> dict:
    c.proc.send_signal(signal.SIGTERM)
    out, err = c.proc.communicate(timeout=30)
    if c.proc.returncode != 0:
        raise RuntimeError(f"bench loop: the C loop failed ({c.proc.returncode}): {err}")
    res = json.loads(out)
    res["grid_offset_us"] = ((res["first_deadline_ns"] - c.grid_ns) % c.period_ns) / 1000
    return res


def render(res: dict) -> str:
    def row(name: str, d: dict) -> str:
        return (f"  {name:<8} p50 {d['p50_us']:>7.1f}  p99 {d['p99_us']:>7.1f}  "
                f"p99.9 {d['p999_us']:>7.1f}  max {d['max_us']:>8.1f} µs   "
                f"late >1 ms: {d['late']}")

    c = res["compute_us"]
    hil = res.get("hil")
    if hil is not None:
        head = (f"loop bench over HIL: one {hil['scenario']} cable ({hil['cable']}), "
                f"{res['duration_s']:.1f} s, {res['ticks']['python']} ticks; commissioning "
                f"{hil['commissioning_s']:.2f} s (service start-up "
                f"{hil['service_start_s']:.2f} s); "
                f"late drive cycles (SYNCs a drive left "
                f"unanswered until the next, counted per drive) {hil['late_device_cycles']}; "
                f"the C loop beside it on CPU {res['c_beside']['cpu']} at priority "
                f"{res['c_beside']['priority']}, {res['c_beside']['grid_offset_us']:.0f} µs "
                f"off its deadlines, {res['ticks']['c']} ticks")
    else:
        head = (f"loop bench: {res['duration_s']:.0f} s each in {res['windows']} alternating "
                f"windows, {res['ticks']['python']} Python and {res['ticks']['c']} C ticks, "
                f"under the simulated service ({res['vision']} vision, {res['cables_done']} "
                f"cables done)")
    rows = [("python", res["python"], res["period_jitter"]["python"])]
    if res["c"] is not None:
        rows.append(("c", res["c"], res["period_jitter"]["c"]))
    bad = res.get("cables_not_done") or []
    if bad:
        head += ("\nnot done: " + ", ".join(f"seed {b['seed']} {b['outcome']}"
                                             f"{' (' + b['fault'] + ')' if b['fault'] else ''}"
                                             for b in bad)
                 + " — a cell fault leaves the loop ticking stopped: those ticks are in the "
                   "figures below")
    return "\n".join([
        head,
        "wake-up lateness after the absolute deadline",
        *[row(name, late) for name, late, _j in rows],
        "period jitter |period - 1 ms|",
        *[row(name, jit) for name, _l, jit in rows],
        f"compute per tick (read + controller + write incl. MuJoCo step): median "
        f"{c['median']:.0f} µs, p99 {c['p99']:.0f} µs; whole tick's work median "
        f"{res['tick_work_us']['median']:.0f} µs",
    ])
