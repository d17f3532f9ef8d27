"""`cellctl sim SCENARIO`: one closed-loop run of the simulated cell (docs/design.md 3.1, 3.2).

Each 1 ms: camera frames due by now reach the estimator → the estimator predicts
tips at now → TwoLevelController.step → torque and gripper to the world → one
physics step. Events come from the world's ground truth (what physically
happened: grasped, released, seated, lost_grip, escaped) plus the controller's
`home` and any `fault`. The run ends as the service ends a cable: when its verdict
at home calls the cable done (cellctl.runtime.verdict), at a fault, or at
`sim.max_time_s` with a `fault` event (timeout). Done with a wire out of its groove
by the world's truth is the failure `done_with_wire_out` (with a `fault` event), so
no wire ever ends unseated without a fault.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from cellctl.config import DEFAULT_CONFIG, CellConfig, load_config
from cellctl.control import Decision, Phase, TwoLevelController
from cellctl.runtime.faults import Fault
from cellctl.runtime.loop import ControlLoop
from cellctl.runtime.recorder import FlightRecorder
from cellctl.runtime.supervision import Supervisor
from cellctl.runtime.verdict import HomeVerdict, doubted_wires, off_groove_px
from cellctl.runtime.wires import FeedWires
from cellctl.vision.estimator import TipEstimator
from sim_backend.camera_feed import CameraFeed
from sim_backend.cell import SimCell
from sim_backend.drivers import SimGripper, SimMotion


@dataclass
class Trace:
    """What --plot and --record need, sampled at the camera rate."""

    t: list = field(default_factory=list)
    tips_px: list = field(default_factory=list)
    tool_px: list = field(default_factory=list)
    x_o: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    tau: list = field(default_factory=list)


@dataclass
class RunResult:
    summary: dict
    trace: Trace
    grooves_px: np.ndarray
    colors: list
    cell_fault: Fault | None = None   # a cell fault, with the flight recorder attached


def run(cfg: CellConfig, scenario: str, recipe_name: str | None = None, seed: int = 0,
        vision: str = "truth", realtime: bool = False, trace: bool = False) -> RunResult:
    """One cable on the simulated cell, through the same ControlLoop as the service,
    ticked on the simulated clock: the cell and its camera → the ticks until home with
    every wire seated, a fault or `sim.max_time_s` → the summary."""
    if vision not in ("truth", "pipeline"):
        raise ValueError(f"--vision must be truth or pipeline, not {vision!r}")
    recipe = cfg.load_recipe(recipe_name)
    cell = SimCell(cfg, recipe, scenario)
    sc = cell.load(seed)
    world = cell.world
    ctrl = TwoLevelController.from_config(cfg, recipe)
    rng = np.random.default_rng([seed, 0xCA3E7A])
    cam = cfg.camera
    est = TipEstimator.from_config(cfg, len(recipe.wires))
    measure = doubts = None
    if vision == "pipeline":
        measure, doubts = _pipeline_measure(cfg, recipe, sc.layout, world, ctrl, est, seed,
                                            scenario)
    feed = CameraFeed(world, cam.fps, cam.latency_s, cfg.sim.camera_latency_jitter_s,
                      cfg.sim.camera_noise_px, rng, sc.camera_faults, measure)
    tr = Trace()
    wires = FeedWires(feed, est, _tracer(tr, ctrl, world) if trace else None, doubts)
    loop = build_sim_loop(cfg, ctrl, cell, wires)
    verdict = HomeVerdict.from_config(cfg)
    tally = _tick_cable(loop, ctrl, world, verdict, cfg.sim.max_time_s, realtime)
    summary = {
        "scenario": scenario, "seed": seed, "recipe": recipe.name,
        **_outcome(world, recipe, tally),
        "vision": vision, "disturbance": sc.description, "fault": tally.fault,
        "frames_dropped": feed.dropped,
        "seat_error": seat_errors(world, ctrl.grooves_px, recipe.colors, sc.layout.z_m),
        "releases": releases(world, recipe.colors, tally.placed),
    }
    return RunResult(summary, tr, ctrl.grooves_px, recipe.colors, loop.fault)


def _tracer(tr: Trace, ctrl: TwoLevelController, world):
    """The FeedWires callback that samples the trace at each delivered frame."""
    def on_frame(t_cap: float, truth) -> None:
        out = ctrl.out
        tr.t.append(t_cap)
        tr.tips_px.append(truth)
        tr.tool_px.append(world.tool_px())
        tr.x_o.append(out.x_o)
        tr.phase.append(out.phase.value)
        tr.tau.append(out.tau)
    return on_frame


@dataclass
class _Tally:
    """What the ticks of one cable leave for its summary."""

    t: float = 0.0
    wall_s: float = 0.0
    t_home: float | None = None
    fault: str | None = None
    max_tau: list = field(default_factory=lambda: [0.0, 0.0, 0.0])
    ctrl_events: list = field(default_factory=list)   # (t, kind, wire | None)
    placed: list = field(default_factory=list)   # per world release: placing (or letting go)


def _tick_cable(loop: ControlLoop, ctrl: TwoLevelController, world, verdict: HomeVerdict,
                t_end: float, realtime: bool) -> _Tally:
    """Tick until the cable is done (the service's verdict at home), a fault, or t_end
    (a `timeout`). Done with a wire out of its groove, by the simulator's truth, is the
    failure `done_with_wire_out`: the service would have passed that cable on."""
    k = _Tally()
    wall0 = time.perf_counter()
    done = False
    loop.begin_cable(k.t)
    while k.t < t_end and not done:
        decision = loop.tick(k.t)
        if len(world.releases) > len(k.placed):
            k.placed += [ctrl.seq.phase is Phase.RELEASE] * (len(world.releases)
                                                               - len(k.placed))
        for j, a in enumerate(loop.tau_nm):
            k.max_tau[j] = max(k.max_tau[j], abs(a))
        if decision is not None:
            kind = decision[0]
            verdict.decided(k.t, kind is Decision.HOME)
            if kind is Decision.HOME:
                k.ctrl_events.append((round(k.t, 4), "home", None))
            elif kind is Decision.FAULT:
                k.ctrl_events.append((round(k.t, 4), "fault", None))
                done = True
        new_fault = loop.pop_fault()
        if new_fault is not None and k.fault is None:
            k.fault = new_fault.label
            done = True
        if not done and verdict.judge(k.t, loop.wires, ctrl):
            done = True
            if all(world.seated()):
                k.t_home = k.t
            else:
                k.fault = "done_with_wire_out"
        k.t = world.t
        if realtime:
            lag = k.t - (time.perf_counter() - wall0)
            if lag > 0.005:
                time.sleep(lag)
    k.wall_s = time.perf_counter() - wall0
    if not done:
        k.fault = "timeout"
        k.ctrl_events.append((round(k.t, 4), "fault", None))
    if k.fault is not None and not any(e[1] == "fault" for e in k.ctrl_events):
        k.ctrl_events.append((round(k.t, 4), "fault", None))
    return k


def _outcome(world, recipe, k: _Tally) -> dict:
    """docs/design.md 3.2's fields of the summary: success, the order the wires ended
    seated in, the world's and the controller's events in time order, the counts."""
    colors = recipe.colors
    seated = world.seated()
    events = [{"t": e.t, "kind": e.kind, "wire": colors[e.wire]} for e in world.events]
    events += [{"t": te, "kind": kd, "wire": None if w is None else colors[w]}
               for te, kd, w in k.ctrl_events]
    events.sort(key=lambda e: e["t"])
    order = [e["wire"] for e in events if e["kind"] == "seated"]
    final_order = []
    for w in reversed(order):          # the last seat of each wire, in time order
        if w not in final_order:
            final_order.insert(0, w)
    grasps = sum(1 for e in events if e["kind"] == "grasped")
    return {
        "success": bool(all(seated) and k.t_home is not None),
        "aligned_order": [w for w in final_order if seated[colors.index(w)]],
        "events": events,
        "cycle_time_s": round(k.t_home, 3) if k.t_home is not None else None,
        "regrasps": max(0, grasps - len(recipe.wires)),
        "realigns": sum(1 for e in events if e["kind"] == "escaped"),
        "max_abs_torque_nm": [round(float(v), 3) for v in k.max_tau],
        "sim_time_s": round(k.t, 3), "wall_time_s": round(k.wall_s, 3),
    }


def seat_errors(world, grooves_px, colors: list[str], plane_z_m: float) -> list[dict]:
    """Each wire's true tip at the end against its groove's target x_d, in image pixels
    and in mm on the wires' plane (the camera's scale there)."""
    tips = world.tips_px()
    seated = world.seated()
    mm_per_px = 1e3 / world.camera.px_per_m(plane_z_m)
    out = []
    for i, c in enumerate(colors):
        e_px = float(np.hypot(*(tips[i] - np.asarray(grooves_px[i], float))))
        out.append({"wire": c, "seated": bool(seated[i]), "px": round(e_px, 2),
                    "mm": round(e_px * mm_per_px, 3)})
    return out


def releases(world, colors: list[str], placed: list[bool]) -> list[dict]:
    """Every release of the jaws: whether the controller was placing the wire at its
    groove (`placed`; else it let go: to re-align another, or after a lost grip), where
    the wire's true tip was against its own groove's centre (mm on the plane), and
    which groove caught it — its own, another's, or none (`into`: null)."""
    return [{"t": r.t, "wire": colors[r.wire], "placed": p,
             "error_mm": round(r.error_m * 1e3, 3),
             "into": None if r.groove is None else colors[r.groove]}
            for r, p in zip(world.releases, placed, strict=True)]


def build_sim_loop(cfg: CellConfig, ctrl: TwoLevelController, cell: SimCell,
                   wires) -> ControlLoop:
    """The control loop on the `sim` drivers: one construction site for `cellctl sim`,
    `bench cycle` and the control process on the simulated cell."""
    motion, gripper = SimMotion(cell), SimGripper(cell)
    for d in (motion, gripper):
        d.configure()
        d.activate()
    rec = FlightRecorder(int(cfg.loop.recorder_s * cfg.loop.rate_hz))
    return ControlLoop(ctrl, motion, gripper, wires, Supervisor(cfg, ctrl.robot.arm), rec)


def _pipeline_measure(cfg: CellConfig, recipe, layout, world, ctrl, est, seed: int,
                      scenario: str = "random"):
    """Render the frame the camera exposes now and run the vision pipeline on it,
    tracking around the estimator's prediction, with the gripper masked where the
    encoders put it."""
    from cellctl.vision.pipeline import SteadySightings, predicted_with_seated
    from sim_backend.render import CameraRenderer

    renderer = CameraRenderer(cfg, recipe, layout, seed=seed, style=scene_style(cfg, recipe,
                                                                              scenario, seed))
    detector = sim_detector(cfg, recipe, renderer)
    steady = SteadySightings(len(recipe.wires), cfg.vision.min_confidence,
                             grooves_px=ctrl.grooves_px)
    off_px = off_groove_px(cfg)

    def measure(t: float):
        frame = renderer.render(world, t)
        predicted, _ = est.predict(t)
        predicted = predicted_with_seated(predicted, ctrl.seated, ctrl.grooves_px)
        held = ctrl.held_wire if world.gripper_closed else None
        tips = detector.detect(frame.image, predicted=predicted, gripper_px=ctrl.out.x_px,
                               held=held)
        # unsure sightings only for a wire never yet seen well
        strict = [s or k for s, k in zip(ctrl.seated, ctrl.wires_known, strict=True)]
        return steady.rows(tips, strict, ctrl.seated, ctrl.lost_track)

    def doubts() -> list[int]:
        return doubted_wires(ctrl.seated, ctrl.grooves_px, steady, est, off_px)

    return measure, doubts


def _main_hil(args) -> int:
    from cellctl import hilrun

    if args.vision != "pipeline" and args.vision_given:
        print("cellctl sim --hil: the HIL camera is always rendered and detected "
              "(--vision pipeline)", file=sys.stderr)
        return 2
    if args.plot or args.record or args.realtime:
        print("cellctl sim --hil: --plot, --record and --realtime are for the in-process "
              "simulation", file=sys.stderr)
        return 2
    config = None if args.config == str(DEFAULT_CONFIG) else args.config
    s = hilrun.run(args.scenario, args.seed, config)
    if args.json:
        print(json.dumps(s))
    else:
        ct = "—" if s["cycle_time_s"] is None else f"{s['cycle_time_s']:.2f} s"
        print(f"{s['scenario']} seed {s['seed']} over HIL: "
              f"{'SUCCESS' if s['success'] else 'FAILED'}  cycle {ct}  "
              f"commissioning {s['hil']['commissioning_s']:.2f} s (service start-up "
              f"{s['hil']['service_start_s']:.2f} s)  late device cycles "
              f"{s['hil']['late_device_cycles']} (of {s['hil']['syncs']} SYNCs, per drive)")
        for e in s["events"]:
            print(f"  {e['t']:7.3f}  {e['kind']:<10} {e['wire'] or ''}")
    return 0 if s["success"] else 1


def scene_style(cfg: CellConfig, recipe, scenario: str, seed: int):
    """How the simulated camera draws this cable: a `random` cable in the line's variety
    when `sim.scenes` is `varied`, else the renderer's plain look (None)."""
    if scenario != "random" or cfg.sim.scenes != "varied":
        return None
    from sim_backend.scene_style import for_cable

    return for_cable(cfg, recipe, seed)


def sim_detector(cfg: CellConfig, recipe, renderer):
    """The wire detector for the simulated camera (its wire and gripper sizes)."""
    from cellctl.vision.colors import ColorTable
    from cellctl.vision.pipeline import WireDetector

    px_m = renderer.px_per_m
    return WireDetector.from_config(cfg, recipe, colors=ColorTable.from_recipe(recipe),
                                    wire_width_px=2 * cfg.sim.wire.radius_m * px_m,
                                    gripper_radius_px=renderer.GRIPPER_RADIUS_M * px_m,
                                    sheath_px=cfg.sim.sheath_exit_px)


def main(args) -> int:
    if getattr(args, "hil", False):
        return _main_hil(args)
    cfg = load_config(args.config)
    for opt, path in (("--plot", args.plot), ("--record", args.record)):
        problem = _unwritable(path)
        if problem:
            print(f"cellctl sim: {opt} {path}: {problem}", file=sys.stderr)
            return 2
    try:
        res = run(cfg, args.scenario, args.recipe, args.seed, args.vision, args.realtime,
                  trace=bool(args.plot or args.record))
    except ValueError as e:
        print(f"cellctl sim: {e}", file=sys.stderr)
        return 2
    s = res.summary
    failed_outputs = []
    if args.plot:
        from cellctl.plots import plot_errors

        try:
            plot_errors(res, args.plot)
        except (OSError, ValueError) as e:
            failed_outputs.append(f"--plot {args.plot}: {e}")
    if args.record:
        tr = res.trace
        try:
            np.savez_compressed(args.record, t=np.array(tr.t), tips_px=np.array(tr.tips_px),
                                tool_px=np.array(tr.tool_px), x_o=np.array(tr.x_o),
                                tau=np.array(tr.tau), phase=np.array(tr.phase),
                                grooves_px=res.grooves_px, colors=np.array(res.colors),
                                summary=json.dumps(s))
        except OSError as e:
            failed_outputs.append(f"--record {args.record}: {e}")
    if args.json:
        print(json.dumps(s))
    else:
        ct = "—" if s["cycle_time_s"] is None else f"{s['cycle_time_s']:.2f} s"
        print(f"{s['scenario']} seed {s['seed']} ({s['recipe']}): "
              f"{'SUCCESS' if s['success'] else 'FAILED'}  cycle {ct}  "
              f"sim {s['sim_time_s']:.2f} s in {s['wall_time_s']:.2f} s wall "
              f"({s['sim_time_s'] / max(s['wall_time_s'], 1e-9):.1f}x real time)")
        if s["disturbance"]:
            print(f"  disturbance: {s['disturbance']}")
        for e in s["events"]:
            print(f"  {e['t']:7.3f}  {e['kind']:<10} {e['wire'] or ''}")
        if s["fault"]:
            print(f"  fault: {s['fault']}")
    for f in failed_outputs:
        print(f"cellctl sim: not written: {f}", file=sys.stderr)
    return 0 if s["success"] and not failed_outputs else 1


def _unwritable(path: str | None) -> str | None:
    """Why an output file cannot be written there, checked before the run starts."""
    import os
    from pathlib import Path

    if not path:
        return None
    p = Path(path)
    if p.is_dir():
        return "is a folder"
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        return f"no folder {parent}"
    if not os.access(parent, os.W_OK):
        return f"folder {parent} is not writable"
    return None


__all__ = ["RunResult", "main", "run"]
