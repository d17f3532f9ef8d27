"""`cellctl bench controller`: time per TwoLevelController.step() with 4 and 8 wires.

The state is varied every step along a closed-loop trajectory recorded from the
nominal model (so every branch of the weights and the sequencer is exercised),
and each step is timed alone with perf_counter_ns. The garbage collector is
frozen, as in the 1 kHz loop (docs/design.md 4).
"""

from __future__ import annotations

import gc
import time

import numpy as np

from cellctl.bench.stats import percentiles_us
from cellctl.config import CellConfig
from cellctl.control import TwoLevelController
from cellctl.model.visual_robot import VisualRobot


def _trajectory(ctrl: TwoLevelController, n_steps: int, seed: int):
    """States along a smooth random path around the work area, and wires near it."""
    rng = np.random.default_rng(seed)
    robot: VisualRobot = ctrl.robot
    centre = ctrl.grooves_px.mean(axis=0)
    t = np.arange(n_steps) * 1e-3
    path = centre + np.stack([220 * np.sin(0.7 * t), 180 * np.sin(1.1 * t + 0.5)], axis=1)
    q_list, qd_list = [], []
    for p in path[:: max(1, n_steps // 2000)]:
        q_list.append(robot.q_at_pixel(p, 0.002))
    q_coarse = np.array(q_list)
    idx = np.linspace(0, len(q_coarse) - 1, n_steps)
    q = np.stack([np.interp(idx, np.arange(len(q_coarse)), q_coarse[:, j]) for j in range(3)], 1)
    qd_list = np.gradient(q, 1e-3, axis=0)
    wires = ctrl.grooves_px[None, :, :] + rng.normal(0, 120, (1, ctrl.n_wires, 2))
    wires = np.repeat(wires, 50, axis=0)
    return q, qd_list, wires


def bench_one(cfg: CellConfig, recipe: str, n_steps: int, seed: int = 0) -> dict:
    ctrl = TwoLevelController.from_config(cfg, recipe)
    q, qd, wires = _trajectory(ctrl, n_steps, seed)
    samples = np.empty(n_steps, dtype=np.int64)
    # The arguments are made before the clock starts: only step() is timed (a numpy row
    # view alone costs ~0.2 µs).
    q_rows, qd_rows = list(q), list(qd)
    w_rows = [wires[k % 50] for k in range(50)]
    times = [k * 1e-3 for k in range(n_steps)]
    closed = [k % 7 == 0 for k in range(n_steps)]
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        clock = time.perf_counter_ns
        step = ctrl.step
        for k in range(n_steps):
            t, qk, qdk, w, c = times[k], q_rows[k], qd_rows[k], w_rows[k % 50], closed[k]
            t0 = clock()
            out = step(t, qk, qdk, w, c)
            samples[k] = clock() - t0
            if out.fault is not None:
                ctrl.reset()
    finally:
        gc.enable()
        gc.unfreeze()
    return {"wires": ctrl.n_wires, "recipe": recipe, "steps": n_steps, **percentiles_us(samples)}


def run(cfg: CellConfig, steps: int = 100_000) -> dict:
    results = [bench_one(cfg, "usb4", steps), bench_one(cfg, "lan8", steps)]
    return {"bench": "controller", "results": results}


def render(res: dict) -> str:
    lines = ["TwoLevelController.step()  (µs per step, one core)",
             f"{'wires':>5} {'steps':>8} {'median':>8} {'p99':>8} {'p99.9':>8} {'max':>8}"]
    for r in res["results"]:
        lines.append(f"{r['wires']:>5} {r['steps']:>8} {r['median_us']:>8.2f} {r['p99_us']:>8.2f}"
                     f" {r['p999_us']:>8.2f} {r['max_us']:>8.1f}")
    return "\n".join(lines)
