"""Hardware-in-the-loop: `python -m sim_backend serve` as its own process — emulated
CiA 402 drives and a CiA 401 module behind python-can-remote on 127.0.0.1, the camera
in shared memory — and the service's device drivers against it from this process:
commissioning with read-back over the link between processes, the cyclic exchange
moving the simulated arm, the valve and its jaw switch, and the camera's frames."""

import json
import os
import secrets
import time
from pathlib import Path

import pytest

pytest.importorskip("can_remote")

from hostload import StolenCpu, known_if_stolen

from cellctl import hilrun
from cellctl.config import load_config
from cellctl.netutil import free_port
from cellctl.runtime.control_process import make_driver
from drivers.base import MotionFault


@pytest.fixture(scope="module")
def hil(tmp_path_factory):
    port = free_port()
    camera = f"cellctl_hil_test_{secrets.token_hex(3)}"
    env = hilrun.hil_environ(port, camera)
    events = str(tmp_path_factory.mktemp("hil") / "events.json")
    server = hilrun.start_server(str(hilrun.HIL_CONFIG), "exp1", 0, env, events)
    cfg = load_config(hilrun.HIL_CONFIG, {**os.environ, **env})
    yield cfg, events
    server.terminate()
    server.wait(10)


def test_drives_and_valve_commission_over_the_link_and_move_the_simulated_arm(hil):
    cfg, _events = hil
    motion = make_driver("motion", cfg.drivers.motion, cfg.source_dir)
    gripper = make_driver("gripper", cfg.drivers.gripper, cfg.source_dir)
    t0 = time.monotonic()
    motion.configure()
    gripper.configure()
    commissioning_s = time.monotonic() - t0
    motion.activate()
    gripper.activate()
    try:
        assert set(motion.commissioned) == {1, 2, 3}
        assert motion.commissioned[3]["0x6060:0"] == 10
        assert gripper.commissioned[10]["0x1017:0"] == 100
        assert commissioning_s < 10.0
        q0 = motion.read(0.0).q
        # a small shoulder torque with Z's weight held, for 0.3 s at the loop's rate
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            s = motion.read(0.0)
            motion.write(0.0, (0.3, 0.0, 5.9))
            gripper.write(0.0, True)
            time.sleep(0.001)
        s = motion.read(0.0)
        assert not s.faults & (MotionFault.DRIVE_FAULT | MotionFault.HEARTBEAT_LOST
                               | MotionFault.BUS_ERROR | MotionFault.EMERGENCY)
        assert s.q[0] > q0[0] + 1e-4                 # the world moved with the torque
        assert s.late_cycles >= 0
        g = gripper.read(0.0)
        assert g.commanded_closed and g.closed        # the jaw switch of the world
    finally:
        gripper.cleanup()
        motion.cleanup()


def test_the_camera_delivers_rendered_frames_with_exposure_times(hil):
    cfg, _ = hil
    cam = make_driver("camera", cfg.drivers.camera, cfg.source_dir)
    cam.configure()
    cam.activate()
    try:
        # frames come as the world steps: drive it with a master's SYNCs
        motion = make_driver("motion", cfg.drivers.motion, cfg.source_dir)
        motion.configure()
        motion.activate()
        frames = []
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            motion.read(0.0)
            motion.write(0.0, (0.0, 0.0, 5.9))
            f = cam.latest()
            if f is not None and (not frames or f.id != frames[-1].id):
                frames.append(f)
            time.sleep(0.001)
        motion.cleanup()
        assert len(frames) >= 5
        assert frames[0].image.shape == (cfg.camera.height_px, cfg.camera.width_px)
        assert frames[0].pixel_format == "BayerBG8"
        ts = [f.t for f in frames]
        assert ts == sorted(ts) and ts[-1] <= time.monotonic()
    finally:
        cam.cleanup()


def test_the_world_after_a_sync_is_dated_by_the_masters_clock():
    """The emulated cell's steps for SYNC k are dated as the master dates the drives'
    answers to it — at the time it sent SYNC k, carried in the frame — the i-th of n
    steps at t_sync - (n - i)·dt; the camera stamps its frames so. A SYNC without the
    master's time (not within a second of now on this host's clock) is dated now."""
    from sim_backend.cell import SimCell
    from sim_backend.hil import WorldPlant

    cfg = load_config(hilrun.HIL_CONFIG)
    cell = SimCell(cfg, cfg.load_recipe(), "exp1")
    cell.load(0)
    stamps = []
    plant = WorldPlant(cell, lambda _w, t: stamps.append(t), substeps=4)
    dt = cell.world.dt
    t_sync = time.monotonic() - 0.010
    plant.begin_sync(t_sync)
    for _ in range(4):
        plant.step()
    assert stamps == pytest.approx([t_sync - 3 * dt, t_sync - 2 * dt, t_sync - dt, t_sync],
                                   abs=1e-12)
    stamps.clear()
    plant.begin_sync(1.7e9)                    # python-can's wall-clock default
    plant.step()
    assert abs(stamps[0] + 3 * dt - time.monotonic()) < 0.5


def test_the_server_reports_the_worlds_events_at_exit(tmp_path):
    port = free_port()
    env = hilrun.hil_environ(port, f"cellctl_hil_test_{secrets.token_hex(3)}")
    events = tmp_path / "events.json"
    server = hilrun.start_server(str(hilrun.HIL_CONFIG), "exp2", 3, env, str(events))
    server.terminate()
    server.wait(10)
    ev = json.loads(events.read_text())
    assert ev["disturbance"].startswith("green pulled out") and ev["seated"] == [False] * 4


def _children(pid: int) -> list[int]:
    kids = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d))
    return kids


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root")
def test_the_emulated_devices_run_fifo_below_the_loop_and_the_renderer_does_not(tmp_path):
    """Real drives have CPUs of their own: the server's threads (bus, WebSocket, SYNC
    handler, heartbeats) run SCHED_FIFO below the control loop; its renderer, heavy,
    stays under the normal scheduler beside the detector."""
    port = free_port()
    env = hilrun.hil_environ(port, f"cellctl_hil_test_{secrets.token_hex(3)}")
    server = hilrun.start_server(str(hilrun.HIL_CONFIG), "exp1", 0, env,
                                 str(tmp_path / "events.json"))
    try:
        cfg = load_config(hilrun.HIL_CONFIG, {**os.environ, **env})
        want = cfg.hil.sched_fifo_priority
        assert 0 < want < cfg.loop.sched_fifo_priority
        tids = [int(t) for t in os.listdir(f"/proc/{server.pid}/task")]
        # at least the main thread, the devices' bus listener and the WebSocket
        # server's (a fourth, multiprocessing's, comes and goes: `> 3` failed once)
        assert len(tids) >= 3
        assert all(os.sched_getscheduler(t) == os.SCHED_FIFO for t in tids)
        assert {os.sched_getparam(t).sched_priority for t in tids} == {want}
        renderers = _children(server.pid)
        assert renderers, "the render process"
        assert all(os.sched_getscheduler(p) == os.SCHED_OTHER for p in renderers)
    finally:
        server.terminate()
        server.wait(10)


def test_experiment_1_over_hil_succeeds():
    """The paper's experiment 1 through the real cell's code path (canopen402, cia401,
    the shm camera, the control and vision processes) against the HIL server: every
    wire seated in R-W-G-B order, no fault, and the link's late cycles counted.

    Until session fourteen a known failure whenever the host stole CPU (state_stale,
    joint_limit:2); with the bus threads and the emulated devices at SCHED_FIFO and the
    gripper ring at 512 ticks it passed every run on hosts stealing up to 13 %. It is
    reported as a known failure only if the host stole STEAL_LIMIT or more meanwhile."""
    with StolenCpu() as stolen:
        r = hilrun.run("exp1", 0)
    known_if_stolen(stolen, _experiment_1_as_specified, r)


def _experiment_1_as_specified(r: dict) -> None:
    assert r["success"], (r["fault"], r["hil"])
    assert r["aligned_order"] == ["red", "white", "green", "black"]
    assert r["fault"] is None and r["hil"]["service_faults"] == []
    assert r["hil"]["syncs"] > 500 and r["hil"]["frames"] > 100
    # commissioning as the control process timed it: SDO with read-back, then enable
    hil = r["hil"]
    assert hil["configure_s"] > 0 and hil["activate_s"] > 0
    assert hil["commissioning_s"] == pytest.approx(hil["configure_s"] + hil["activate_s"],
                                                   abs=2e-3)
    assert hil["service_start_s"] > hil["commissioning_s"]
    # SYNC cycles a drive left unanswered until the next: some on this link, not most
    # (counting ticks without a new TPDO gave three in four with SYNC every 4 ticks)
    assert 0 <= r["hil"]["late_device_cycles"] < 0.5 * 3 * r["hil"]["syncs"], r["hil"]
    json.dumps(r)                                  # the JSON of `cellctl sim --hil`
