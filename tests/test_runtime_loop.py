"""The control loop's cycle and its supervision, in one process on the sim drivers:
the same ControlLoop the control process runs, ticked on the simulated clock."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cellctl.config import REPO_ROOT
from cellctl.control import TwoLevelController
from cellctl.runtime.faults import ControlFault, Fault
from cellctl.runtime.recorder import COLUMNS, FlightRecorder
from cellctl.runtime.supervision import Mode
from cellctl.runtime.wires import FeedWires
from cellctl.simrun import build_sim_loop, run
from cellctl.vision.estimator import TipEstimator
from drivers.base import MotionFault
from sim_backend.camera_feed import CameraFeed
from sim_backend.cell import SimCell

GOLDEN = json.loads((Path(__file__).parent / "data" / "golden_events.json").read_text())


def sim_loop(cfg, seed=1):
    recipe = cfg.load_recipe()
    cell = SimCell(cfg, recipe, "exp1")
    cell.load(seed)
    ctrl = TwoLevelController.from_config(cfg, recipe)
    feed = CameraFeed(cell.world, cfg.camera.fps, cfg.camera.latency_s, 0.0, 0.0,
                      np.random.default_rng(seed))
    wires = FeedWires(feed, TipEstimator(len(recipe.wires), 1.0 / cfg.camera.fps))
    loop = build_sim_loop(cfg, ctrl, cell, wires)
    loop.begin_cable(0.0)
    return loop, cell


def tick_until(loop, cell, t_end, every=None):
    while cell.world.t < t_end:
        t = cell.world.t
        loop.tick(t)
        if every is not None:
            every(t)
        if loop.mode is Mode.STOPPED:
            break


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_one_loop_gives_the_same_events_as_before(cfg, name):
    """`cellctl sim` runs through ControlLoop on the sim drivers; the events of the
    experiments and of random cables are pinned to the millisecond: first those of the
    loop the runtime replaced; regenerated (tests/data/golden_events.json) when the
    cell's behaviour was changed on purpose — when the carried wire's offset came to
    start from its last sighting (same events, cycle times within 1.5 %), and for exp3
    when a seated wire seen out in the open came to count as escaped while the gripper
    works by its groove (Red's escape seen sooner: every event 11-15 ms earlier), and
    when a cable in one process came to end on the service's verdict at home, once a
    frame exposed after home is in (same events, cycle times 17-28 ms later), and when
    no doubt at home came to count only after `loop.home_clear_s` without a break and a
    wire let go short of its groove that strays out of its region came to be the
    target until seated (session seventeen: every cycle time 50 ms later; random2's
    White, let go to re-align, grasped again 91 ms later and the rest alike after it),
    and when a carried wire seen lying still at one place came to be predicted there
    (session eighteen: exp2's Green, slipped out of the jaws, grasped again 66 ms
    sooner, random2's White 48 ms sooner; the same events)."""
    scenario, seed = (name, 0) if name.startswith("exp") else ("random", int(name[6:]))
    s = run(cfg, scenario, seed=seed).summary
    assert s["events"] == GOLDEN[name]["events"]
    assert s["cycle_time_s"] == GOLDEN[name]["cycle_time_s"]


def test_a_drive_fault_ramps_the_torque_to_zero_then_disables(cfg):
    loop, cell = sim_loop(cfg)
    tick_until(loop, cell, 2.5)
    assert loop.mode is Mode.RUNNING
    tau_before = loop.tau_nm
    loop.motion.inject(MotionFault.DRIVE_FAULT)
    t_fault = cell.world.t
    taus = []
    tick_until(loop, cell, t_fault + 0.5, every=lambda t: taus.append(loop.tau_nm))
    f = loop.fault
    assert f is not None and f.name == "drive_fault"
    assert loop.mode is Mode.STOPPED and loop.motion.state.value == "inactive"
    ramp = np.abs(np.array(taus))
    n_ramp = int(cfg.loop.stop_ramp_s * cfg.loop.rate_hz)
    # the ramp starts at the last good torque and falls monotonically to zero
    assert np.allclose(ramp[0], np.abs(tau_before), rtol=0.05, atol=1e-3)
    assert np.all(np.diff(ramp[: n_ramp - 1], axis=0) <= 1e-9)
    assert np.all(ramp[-1] == 0.0) and np.all(ramp[n_ramp + 1:] == 0.0)
    # the flight recorder holds the 2.5 s before the fault, named columns
    rec = f.recorder
    assert rec.dtype.names == COLUMNS and len(rec) >= 2000
    assert rec["t_s"][-1] == pytest.approx(t_fault, abs=2e-3)
    assert np.all(np.diff(rec["t_s"]) > 0)
    assert str(ControlFault(f)).startswith("drive_fault at t=")


def test_stopped_means_stopped_until_an_explicit_reset(cfg):
    loop, cell = sim_loop(cfg)
    tick_until(loop, cell, 0.5)
    loop.request_stop(cell.world.t)
    tick_until(loop, cell, 1.0)
    assert loop.mode is Mode.STOPPED and loop.fault.name == "stop_requested"
    q_stop = cell.world.data.qpos[:3].copy()
    loop.begin_cable(cell.world.t)           # a new cable does not restart the arm
    assert loop.mode is Mode.STOPPED
    loop.reset(cell.world.data.qpos[:3].tolist())
    assert loop.mode is Mode.IDLE and loop.motion.state.value == "active"
    tick_until(loop, cell, cell.world.t + 0.3)
    assert loop.mode is Mode.IDLE          # holding, not moving by itself
    # (Z is left out: a wire in the jaws, fixed in the table plane, carries the quill)
    assert np.allclose(cell.world.data.qpos[:2], q_stop[:2], atol=1e-4)


def test_missed_deadlines_in_a_row_are_a_fault_single_ones_are_not(cfg):
    loop, cell = sim_loop(cfg)
    n = cfg.loop.max_missed_in_row
    for k in range(3 * n):                   # every other tick late: never n in a row
        loop.tick(cell.world.t, late_s=0.0 if k % 2 else 0.0015)
    assert loop.mode is Mode.RUNNING
    for _ in range(n - 1):
        loop.tick(cell.world.t, late_s=0.0015)
    assert loop.mode is Mode.RUNNING
    loop.tick(cell.world.t, late_s=0.0015)
    assert loop.fault is not None and loop.fault.name == "deadline_miss"
    # one stall counts once, unless it is longer than max_stall_s
    loop2, cell2 = sim_loop(cfg)
    loop2.tick(cell2.world.t, late_s=0.1)
    loop2.tick(cell2.world.t)
    assert loop2.mode is Mode.RUNNING
    loop2.tick(cell2.world.t, late_s=cfg.loop.max_stall_s + 0.01)
    assert loop2.fault is not None and loop2.fault.name == "deadline_miss"


def test_joint_limit_and_nonfinite_state_are_named_faults(cfg):
    loop, cell = sim_loop(cfg)
    tick_until(loop, cell, 0.2)
    cell.world.data.qpos[1] = 3.0            # beyond the elbow's range
    loop.tick(cell.world.t)
    assert loop.fault.name == "joint_limit" and loop.fault.arg == 1
    loop2, cell2 = sim_loop(cfg)
    tick_until(loop2, cell2, 0.2)
    cell2.world.data.qvel[0] = math.nan
    loop2.tick(cell2.world.t)
    assert loop2.fault.name == "nonfinite_state"
    assert all(math.isfinite(v) for v in loop2.tau_nm)


def test_stale_vision_holds_and_starts_no_grasp_then_lost_is_a_fault(cfg):
    loop, cell = sim_loop(cfg)
    tick_until(loop, cell, 0.6)
    assert loop.mode is Mode.RUNNING
    loop.wires.feed.next_capture = math.inf  # the camera stops delivering
    grips = []
    t0 = cell.world.t
    tick_until(loop, cell, t0 + 0.5, every=lambda t: grips.append((loop.mode, loop.grip)))
    modes = [m for m, _ in grips]
    assert Mode.HOLD in modes
    hold_grips = {g for m, g in grips if m is Mode.HOLD}
    assert len(hold_grips) == 1              # no gripper change while holding
    q_hold = cell.world.data.qpos[:2].copy()
    tick_until(loop, cell, t0 + cfg.loop.vision_lost_s + 0.1)
    assert np.allclose(cell.world.data.qpos[:2], q_hold, atol=2e-3)
    tick_until(loop, cell, t0 + cfg.loop.vision_lost_s + 0.6)
    assert loop.fault.name == "vision_lost" and loop.mode is Mode.STOPPED


def test_a_gripper_fault_is_a_named_controlled_stop(cfg):
    """A gripper driver's fault (a valve output not sent, the jaw switch not heard)
    stops the cell like a drive's: until session fifteen it was reported by the
    drivers and read by no one, and the controller went on grasping blind."""
    loop, cell = sim_loop(cfg)
    tick_until(loop, cell, 0.3)
    assert loop.mode is Mode.RUNNING
    loop.gripper.inject("jaw feedback: no input PDO from the I/O module")
    tick_until(loop, cell, 0.302)
    f = loop.pop_fault()
    assert f is not None and f.name == "gripper_fault" and "jaw feedback" in f.detail
    assert f.recorder is not None and loop.mode in (Mode.STOPPING, Mode.STOPPED)


def test_flight_recorder_keeps_the_newest_rows_in_order():
    rec = FlightRecorder(5)
    for k in range(12):
        rec.record(tuple([float(k)] + [0.0] * (len(COLUMNS) - 1)))
    snap = rec.snapshot()
    assert snap["tick"].tolist() == [7.0, 8.0, 9.0, 10.0, 11.0]


def test_fault_labels_round_trip():
    f = Fault.parse("regrasp_limit:2", 1.5)
    assert f.is_cable_fault and f.label == "regrasp_limit:2"
    g = Fault.decode(*f.encode(), 1.5)
    assert g.label == "regrasp_limit:2"
    assert not Fault("drive_fault", 0.0).is_cable_fault


def test_the_runtime_views_phase_names_follow_the_controllers():
    """The REST/Zenoh view names phases without importing the controller: its table
    must stay the controller's PHASE_CODE order."""
    from cellctl.control.phases import Phase
    from cellctl.runtime.loop import PHASE_CODE
    from cellctl.runtime.view import PHASES

    assert [PHASES[PHASE_CODE[p]] for p in Phase] == [p.value for p in Phase]


_IO_THREADS_PROBE = """
import os, sys, threading
from cellctl.runtime.rt import prioritize_io_threads
go = threading.Event()
t = threading.Thread(target=go.wait, daemon=True)
t.start()
warnings = prioritize_io_threads(5, 1)
tid = t.native_id
print(os.sched_getscheduler(tid) == os.SCHED_FIFO, os.sched_getparam(tid).sched_priority,
      str(sorted(os.sched_getaffinity(tid))).replace(" ", ""),
      os.sched_getscheduler(0) == os.SCHED_FIFO,
      warnings)
go.set()
"""


@pytest.mark.skipif(os.geteuid() != 0 or (os.cpu_count() or 1) < 2,
                    reason="SCHED_FIFO needs root, and moving off the loop's core two cores")
def test_the_drivers_threads_run_fifo_off_the_loops_core_and_the_caller_is_left_alone():
    """The control process' bus receivers (started when the drivers were configured)
    get SCHED_FIFO and leave the loop's core; the loop's own thread is not touched."""
    r = subprocess.run([sys.executable, "-c", _IO_THREADS_PROBE], capture_output=True,
                       text=True, timeout=30, cwd=REPO_ROOT)
    assert r.returncode == 0, r.stderr
    off_loop = str(sorted(set(range(os.cpu_count() or 1)) - {1})).replace(" ", "")
    fifo, prio, cpus, caller_fifo, _ = r.stdout.split(maxsplit=4)
    assert (fifo, prio, caller_fifo) == ("True", "5", "False"), r.stdout
    assert cpus == off_loop
    assert r.stdout.strip().endswith("[]")


def test_the_gripper_ring_interpolates_across_its_wrap_and_refuses_older_exposures():
    """The vision process looks up where the gripper was at each frame's exposure in
    the loop's ring of recent ticks: interpolated across the ring's wrap-around; an
    exposure older than the ring is None (not the oldest point, which was off by the
    gripper's speed times the difference), and the ring spans what a loaded host's
    vision lag needs (a frame up to 89 ms late was measured over HIL)."""
    from cellctl.runtime.channels import RING
    from cellctl.runtime.vision_process import gripper_in_ring

    assert RING >= 256
    ring = np.zeros((8, 3))
    # ticks 1..8 ms written at slots 5,6,7,0,1,2,3,4 (head = 4: the newest)
    for k in range(8):
        t = 0.001 * (k + 1)
        ring[(5 + k) % 8] = (t, 100.0 + 1000.0 * t, 50.0)
    x, y = gripper_in_ring(ring, 4, 0.0035)
    assert x == pytest.approx(103.5) and y == pytest.approx(50.0)
    assert gripper_in_ring(ring, 4, 0.0080) == pytest.approx((108.0, 50.0))
    assert gripper_in_ring(ring, 4, 0.0095) == pytest.approx((108.0, 50.0))  # newest held
    assert gripper_in_ring(ring, 4, 0.0005) is None                          # too old
    assert gripper_in_ring(np.zeros((8, 3)), 0, 0.001) is None


def test_the_deadline_clock_keeps_one_grid_and_skips_what_a_stall_missed():
    """rt.Deadlines skips whole periods after a pause or a stall of more than a period
    (no burst of catch-up ticks), so its deadlines stay on t0 mod period for the life
    of the process (`bench loop --hil` sets its C loop half a period off that grid) and
    the next deadline is within a period."""
    import time

    from cellctl.runtime.rt import Deadlines

    period = 0.002
    dl = Deadlines(period, 0.0002)
    phase = dl.t0 % period

    def on_grid(deadline: float) -> float:
        off = (deadline - phase) % period
        return min(off, period - off)

    def next_deadline() -> float:
        return dl.t0 + dl.k * period

    dl.reanchor()
    for _ in range(3):
        dl.wait()
    time.sleep(0.02)                                   # a pause the caller knows of
    dl.reanchor()
    assert period <= next_deadline() - time.monotonic() < 2 * period
    for stall_s in (0.03, 0.007):                      # 15 and 3.5 periods missed
        dl.wait()
        time.sleep(stall_s)
        skips = dl.reanchors
        assert dl.wait() > period and dl.reanchors == skips + 1
        assert 0 < next_deadline() - time.monotonic() <= period
        assert on_grid(next_deadline()) < 1e-9 and on_grid(dl.t0) < 1e-9
