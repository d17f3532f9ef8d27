"""`cellctl bench cycle`: the closed loop over many seeds of the `random` scenario.

Each seed is a different cable (sheath position, wire shapes) with at least one
disturbance. `--vision pipeline` renders every frame and runs the wire-tip detector
on it instead of taking the simulator's truth (about five times slower). Prints the
success rate, cycle-time median and tail, cables per hour at the median, and how
much faster than real time the loop ran (one core per job).
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from cellctl.config import load_config


def _one(args) -> dict:
    config_path, scenario, recipe, seed, vision, scenes = args
    from cellctl.simrun import run

    cfg = load_config(config_path)
    if scenes is not None:
        cfg = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"scenes": scenes})})
    s = run(cfg, scenario, recipe, seed, vision=vision).summary
    unseated_without_fault = (not s["success"]) and not any(
        e["kind"] == "fault" for e in s["events"])
    return {"seed": seed, "success": s["success"], "cycle_time_s": s["cycle_time_s"],
            "rt": s["sim_time_s"] / max(s["wall_time_s"], 1e-9), "fault": s["fault"],
            "silent_failure": unseated_without_fault,
            "done_with_wire_out": s["fault"] == "done_with_wire_out",
            "seat_error_mm": [w["mm"] for w in s["seat_error"] if w["seated"]],
            "releases": s["releases"]}


def run(config_path: str, recipe: str = "usb4", seeds: int = 200, scenario: str = "random",
        jobs: int = 1, first_seed: int = 0, vision: str = "truth",
        scenes: str | None = None) -> dict:
    """`scenes` (classic | varied) replaces the config's `sim.scenes` when given."""
    if vision not in ("truth", "pipeline"):
        raise ValueError(f"--vision must be truth or pipeline, not {vision!r}")
    tasks = [(config_path, scenario, recipe, s, vision, scenes)
             for s in range(first_seed, first_seed + seeds)]
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            rows = list(ex.map(_one, tasks, chunksize=4))
    else:
        rows = [_one(t) for t in tasks]
    ok = [r for r in rows if r["success"]]
    ct = np.array([r["cycle_time_s"] for r in ok]) if ok else np.array([np.nan])
    rt = np.array([r["rt"] for r in rows])
    med = float(np.median(ct))
    return {
        "bench": "cycle", "recipe": recipe, "scenario": scenario, "seeds": seeds,
        "first_seed": first_seed, "vision": vision,
        "scenes": scenes or load_config(config_path).sim.scenes,
        "success_rate": round(len(ok) / len(rows), 4),
        "cycle_time_s": {"median": round(med, 3), "p95": round(float(np.percentile(ct, 95)), 3),
                         "max": round(float(np.max(ct)), 3)},
        "cables_per_hour": round(3600.0 / med, 1) if ok else 0.0,
        "realtime_factor": {"median": round(float(np.median(rt)), 1),
                            "min": round(float(np.min(rt)), 1)},
        "failures": [{"seed": r["seed"], "fault": r["fault"]} for r in rows if not r["success"]],
        "seat_error_mm": _seat_stats([e for r in rows for e in r["seat_error_mm"]]),
        "release": _release_stats([e for r in rows for e in r["releases"]]),
        "silent_failures": sum(r["silent_failure"] for r in rows),
        # called done by the service's verdict at home with a wire out of its groove
        # (the simulator's truth): cables the service would have passed on
        "done_with_wire_out": sum(r["done_with_wire_out"] for r in rows),
        "jobs": jobs, "cpus": os.cpu_count(),
    }


def _seat_stats(errors_mm: list[float]) -> dict:
    """Seat error of every seated wire (true tip against its groove's x_d)."""
    if not errors_mm:
        return {"wires": 0, "median": None, "p99": None, "max": None}
    a = np.asarray(errors_mm)
    return {"wires": len(a), "median": round(float(np.median(a)), 3),
            "p99": round(float(np.percentile(a, 99)), 3), "max": round(float(a.max()), 3)}


def _release_stats(releases: list[dict]) -> dict:
    """Every placing release of the jaws (the controller opening them at a groove;
    not a deliberate let-go): the true tip against the wire's own groove's centre
    (the placement error, before the groove pulls the wire in), and where it went."""
    placed = [r for r in releases if r["placed"]]
    own = [r["error_mm"] for r in placed if r["into"] == r["wire"]]
    a = np.asarray(own) if own else np.array([np.nan])
    return {"releases": len(placed), "let_go": len(releases) - len(placed),
            "into_own": len(own),
            "into_other": sum(1 for r in placed if r["into"] not in (None, r["wire"])),
            "loose": sum(1 for r in placed if r["into"] is None),
            "error_mm": {"median": round(float(np.median(a)), 3) if own else None,
                         "p99": round(float(np.percentile(a, 99)), 3) if own else None,
                         "max": round(float(a.max()), 3) if own else None}}


def render(res: dict) -> str:
    c = res["cycle_time_s"]
    se = res["seat_error_mm"]
    scenes = f", {res['scenes']} scenes" if res["vision"] == "pipeline" else ""
    lines = [f"cycle bench: {res['scenario']}, {res['seeds']} seeds, recipe {res['recipe']}, "
             f"{res['vision']} vision{scenes}",
             f"  success            {100 * res['success_rate']:.2f} %  "
             f"({len(res['failures'])} failed, {res['silent_failures']} without a fault event, "
             f"{res['done_with_wire_out']} done with a wire out)",
             f"  cycle time         median {c['median']:.2f} s   p95 {c['p95']:.2f} s   "
             f"max {c['max']:.2f} s",
             f"  cables per hour    {res['cables_per_hour']:.0f} (at the median)",
             f"  faster than real   median {res['realtime_factor']['median']:.1f}x   "
             f"min {res['realtime_factor']['min']:.1f}x  (one core per job, {res['jobs']} jobs)",
             f"  seat error         median {se['median']} mm   p99 {se['p99']} mm   "
             f"max {se['max']} mm  ({se['wires']} seated wires)"]
    rl = res.get("release")
    if rl is not None:
        e = rl["error_mm"]
        lines.append(f"  release error      median {e['median']} mm   p99 {e['p99']} mm   "
                     f"max {e['max']} mm  ({rl['into_own']} of {rl['releases']} releases "
                     f"into their own groove, {rl['into_other']} into another's, "
                     f"{rl['loose']} outside every groove; {rl['let_go']} let go)")
    for f in res["failures"][:10]:
        lines.append(f"  failed: seed {f['seed']} ({f['fault']})")
    return "\n".join(lines)
