"""The service's processes for real: control (SCHED_FIFO where allowed) and vision as
their own interpreters, talking through shared memory; faults injected into the
running simulated cell, `cellctl run` from the command line, SIGTERM."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from ports import service_env

from cellctl.runtime.channels import Command
from cellctl.runtime.service import CellService, ServiceOptions
from cellctl.runtime.supervision import Mode
from drivers.base import MotionFault

TRUTH = {"CELLCTL__SIM__SERVICE_VISION": "truth"}
# The fault-injection service below stands a burst of late ticks three times as long as
# the default: once, on a loaded host, 20 late ticks in a row faulted it 0.3 s into a
# cable, before the CPU hog it was waiting to inject (the threshold itself is tested in
# test_runtime_loop.py; the hog still trips it: its 1 s stall is beyond loop.max_stall_s).
FAULT_SERVICE = {**TRUTH, "CELLCTL__LOOP__MAX_MISSED_IN_ROW": "60"}


def wait_for(pred, timeout_s: float, step_s: float = 0.005):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        v = pred()
        if v:
            return v
        time.sleep(step_s)
    return pred()


@pytest.fixture(scope="module")
def svc(tmp_path_factory):
    lines = []
    s = CellService(ServiceOptions(environ=FAULT_SERVICE, first_seed=1, log=lines.append,
                                   data_dir=str(tmp_path_factory.mktemp("data"))))
    s.lines = lines
    s.start()
    yield s
    s.shutdown()


def run_a_while(svc, seconds=1.2):
    """A new cable, controlled for a while (the recorder fills)."""
    assert svc.mode() is Mode.IDLE
    svc.start_cable()
    assert wait_for(lambda: svc.mode() is Mode.RUNNING, 10.0)
    assert wait_for(lambda: svc.state("t_s") > seconds, 10.0)


def expect_stop(svc, name, timeout_s=3.0):
    """The fault named, the arm stopped with zero torque, the recorder kept."""
    stopped = wait_for(lambda: svc.mode() is Mode.STOPPED, timeout_s)
    svc.collect()
    assert stopped, f"no controlled stop for {name} (mode {svc.mode().name})"
    assert svc.faults and svc.faults[-1].fault.name == name, [f.as_json() for f in svc.faults]
    sf = svc.faults[-1]
    st = svc._read_state()
    off = svc.ch.state.layout.offset("tau_nm")
    assert np.all(st[off:off + 3] == 0.0)            # torque off after the ramp
    rec = np.load(sf.recorder_file)["recorder"]
    assert len(rec) >= 1000 and rec["t_s"][-1] > 1.0  # the cycles before the fault
    return sf


def reset(svc):
    svc.send(Command.RESET)
    assert wait_for(lambda: svc.mode() is Mode.IDLE, 2.0)


def test_runs_a_cable_and_reports_it(svc):
    svc.start_cable()
    recs = wait_for(lambda: svc.collect()[0] or None, 20.0, 0.05)
    assert recs and recs[0].outcome == "done" and recs[0].seated_truth == 4
    assert 2.0 < recs[0].cycle_time_s < 10.0
    assert svc.state("rt_cpu") >= 0


def test_drive_fault_flag_stops_the_cell(svc):
    run_a_while(svc)
    svc.send(Command.INJECT, float(MotionFault.DRIVE_FAULT))
    expect_stop(svc, "drive_fault")
    svc.send(Command.START_CABLE, 99)              # stopped: nothing starts by itself
    time.sleep(0.1)
    assert svc.mode() is Mode.STOPPED
    svc.send(Command.INJECT, 0.0)
    reset(svc)


def test_nan_estimate_stops_the_cell(svc):
    run_a_while(svc)
    svc.send(Command.POISON, to="vision")
    expect_stop(svc, "nonfinite_vision")
    reset(svc)


def test_frozen_camera_holds_then_stops(svc):
    run_a_while(svc)
    svc.send(Command.FREEZE, 1.0, to="vision")
    assert wait_for(lambda: svc.mode() is Mode.HOLD, 1.0)
    expect_stop(svc, "vision_lost", timeout_s=4.0)
    svc.send(Command.FREEZE, 0.0, to="vision")
    reset(svc)


def test_cpu_hog_in_the_loop_process_is_a_deadline_fault(svc):
    run_a_while(svc)
    svc.send(Command.HOG, 1.0)
    expect_stop(svc, "deadline_miss", timeout_s=5.0)
    time.sleep(1.0)
    reset(svc)


def test_vision_process_killed_is_seen_within_100_ms(svc):
    run_a_while(svc)
    os.kill(svc.procs["vision"].pid, signal.SIGKILL)
    t0 = time.monotonic()
    dead = None
    while dead is None and time.monotonic() - t0 < 1.0:
        dead = svc.watch(0.005)
    assert dead == "vision" and time.monotonic() - t0 < 0.1
    assert svc._child_died(dead) == 1
    expect_stop(svc, "vision_process_died")


def cellctl(*args, env=None, **kw):
    e = dict(os.environ, **service_env(), **(env or {}))
    return subprocess.Popen([sys.executable, "-m", "cellctl.cli", *args], env=e,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_cellctl_run_three_cables_with_rendered_vision(tmp_path):
    p = cellctl("run", "--cables", "3", "--first-seed", "1", "--data-dir", str(tmp_path))
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    lines = [json.loads(x) for x in out.splitlines()]
    cables = [x for x in lines if x["event"] == "cable"]
    assert [c["seed"] for c in cables] == [1, 2, 3]
    assert all(c["outcome"] == "done" and c["seated_truth"] == 4 for c in cables)
    assert {"cycle_time_s", "regrasps", "realigns", "fault"} <= set(cables[0])
    assert lines[0]["event"] == "started" and lines[-1]["event"] == "stopped"
    last = lines[-1]          # the stopped line of docs/design.md 3.8, kept
    assert last["cables"] == 3 and last["done"] == 3 and last["faults"] == []
    assert last["exit_code"] == 0


def test_a_cable_with_a_wire_out_is_not_done_while_the_vision_doubts_it(tmp_path):
    """Unseen cable 1052: Black, released short, lies on the dark fixture, seen there
    only unsure; eq. (8) went home before those sightings counted, and the service
    reported the cable done with Black out, on every run. It waits at home while the
    vision process doubts a seated wire, and a doubt that outlasts the wait calls the
    wire out (before, the cable was then done anyway: Black out on 2 of 4 runs on
    session nine's machine, 3 of 3 on session eleven's). Beside CPU hogs it was still
    done with Black out (5 of 6 runs, session twelve): the verdict judged a frame taken
    before home, and a called-out Black was grasped at its empty groove. No doubt now
    counts only on frames exposed after home, and a called-out wire is grasped where it
    is seen (0 of 8 runs done with Black out beside two hogs). Since session nineteen
    the detector reads 1052's Black right and it is seated at once (2 of 2 service runs),
    so cable 1058 stands in: seated Green is pulled out of its groove while Black is
    handled (realigned on 2 of 2 runs). The doubt at home itself is built in one process
    in tests/test_verdict.py."""
    p = cellctl("run", "--cables", "1", "--first-seed", "1058", "--data-dir", str(tmp_path))
    out, err = p.communicate(timeout=120)
    assert p.returncode in (0, 1), err              # 1: the cable was rejected
    cable = next(c for c in map(json.loads, out.splitlines()) if c["event"] == "cable")
    assert cable["realigns"] >= 1                   # Green's escape was seen
    assert cable["outcome"] != "done" or cable["seated_truth"] == cable["n_wires"]


def test_the_carried_offset_starts_where_the_wire_was_taken_up(tmp_path):
    """Cable 13: the arm moves off with Black at once, 19 px before the vision process
    sees its next frame. Its offset had been started against the gripper at that frame
    (the carrier flag is sampled once a frame): 19 px off, the wire was taken for lost
    and let go, then released 2.9 mm from its groove and reported done with three wires
    seated (or timed out) — 6 of 6 runs; the in-process loop did it right. The control
    process now says when it took the wire up (`carried_since`).

    Done with four wires seated on one of at most two runs, and never done with a wire
    out: the service's timing is the host's, and on a busy one cable 13 now and then
    costs re-grasps or is rejected (a re-grasp once in a fresh-clone run of the suite,
    rejected once in a `make test` run; beside one CPU hog 6 of 6 done, as on the build
    before; beside three CPU-bound processes 2 of 20 rejected, and on the build before
    2 of 12 rejected and one done with Black out). The bug failed every run."""
    cables = []
    for attempt in range(2):
        p = cellctl("run", "--cables", "1", "--first-seed", "13",
                    "--data-dir", str(tmp_path / f"run{attempt}"))
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        cables.append(next(json.loads(x) for x in out.splitlines() if '"cable"' in x))
        if cables[-1]["outcome"] == "done":
            break
    assert all(c["outcome"] != "done" or c["seated_truth"] == 4 for c in cables), cables
    assert cables[-1]["outcome"] == "done", cables
    cable = cables[-1]
    # what `bench service` counts as done with a wire out: none here; the line the old
    # build printed for this cable, one
    from cellctl.bench.service import _done_with_a_wire_out

    log = tmp_path / "stdout.txt"
    log.write_text(out)
    assert _done_with_a_wire_out(log) == []
    log.write_text(out + json.dumps({**cable, "seated_truth": 3}) + "\n")
    assert _done_with_a_wire_out(log) == [{"cable_id": cable["cable_id"], "seed": 13,
                                           "seated_truth": 3, "n_wires": 4}]


def test_sigterm_mid_cable_stops_within_2_s(tmp_path):
    p = cellctl("run", "--cables", "5", "--first-seed", "5", "--data-dir", str(tmp_path),
                env=TRUTH)
    first = json.loads(p.stdout.readline())
    assert first["event"] == "started"
    time.sleep(1.0)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    out, _ = p.communicate(timeout=10)
    assert time.monotonic() - t0 < 2.0 and p.returncode == 0
    lines = [json.loads(x) for x in out.splitlines()]
    assert lines[-1]["event"] == "stopped"
    assert any(x["event"] == "cable" and x["outcome"] == "stopped" for x in lines)
    # the cable in work is on record as aborted, and the order ended with the stop
    assert any(x["event"] == "cycle" and x["outcome"] == "aborted" for x in lines)
    assert any(x["event"] == "production" and x.get("reason") == "stopped" for x in lines)
