"""`python -m sim_backend serve`: the simulated cell as the devices of a real cell,
for hardware-in-the-loop (docs/hil.md).

In this process: the MuJoCo world of one cable; one emulated CiA 402 drive per axis
and a CiA 401 I/O module for the valve (sim_backend.canopen_devices) on a python-can
`virtual` bus, which python-can-remote's RemoteServer serves on 127.0.0.1 so that the
service's `canopen402`/`cia401` drivers connect with `interface: remote`; and the
camera: the world rendered at the camera's rate and written, with its exposure time
(host monotonic clock), into shared memory for the service's `shm` camera driver.

The devices mirror the service's config (its `drivers.motion` axes and
`drivers.gripper` module): node ids, EDS, units and rated torques are read from the
same file, so what the drivers commission is what is emulated. The world steps once
per SYNC: a master at 1 kHz runs it in real time, a master that stops stops it.
At SIGTERM (or SIGINT) the world's events are written to `--events FILE` as JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from cellctl.config import CellConfig, load_config
from cellctl.runtime.rt import fifo_threads
from drivers.axes import AxisUnits
from drivers.camera_shm import ShmCameraWriter
from sim_backend.canopen_devices import EmulatedDrive, EmulatedIO, SyncHub
from sim_backend.cell import SimCell

BUS_CHANNEL = "cellctl-hil"


class WorldPlant:
    """The MuJoCo world as the drives' plant: torques per axis, `substeps` physics steps
    per SYNC.

    Each step's host time is the master's clock: the master dates the drives' answers
    to SYNC k at the time it sent SYNC k (as a real drive samples on receiving it), and
    here the world after SYNC k's steps is the state those answers carry. So the state
    after the i-th of n steps is dated t_sync − (n − i)·dt — what the camera's frames
    of it are stamped with. Dated on arrival instead, a frame was later than the
    master's view of the same state by the link's delay: over HIL the gripper in the
    image lagged where the master had it by 3 ms (median, 4.5 px at speed), more on a
    loaded host, and a carried wire looked like slipping in the jaws."""

    def __init__(self, cell: SimCell, on_step=None, substeps: int = 1):
        self.cell = cell
        self.tau = [0.0, 0.0, 0.0]
        self.on_step = on_step
        self.substeps = substeps
        self._t_sync = 0.0
        self._i = 0

    def apply(self, axis: int, tau: float) -> None:
        self.tau[axis] = tau

    def begin_sync(self, t_sync: float) -> None:
        """The SYNC's timestamp: the master's send time where it came with it (the
        server keeps senders' timestamps; the same host's monotonic clock, so within a
        second of now), else now."""
        now = time.monotonic()
        self._t_sync = t_sync if 0.0 <= now - t_sync < 1.0 else now
        self._i = 0

    def step(self) -> None:
        w = self.cell.world
        w.write_torque(self.tau)
        w.step()
        self._i += 1
        if self.on_step is not None:
            self.on_step(w, self._t_sync - (self.substeps - self._i) * w.dt)

    def joint(self, axis: int) -> tuple[float, float, float]:
        d = self.cell.world.data
        return float(d.qpos[axis]), float(d.qvel[axis]), float(d.actuator_force[axis])


class HilCamera:
    """The camera: at each frame instant of the world's clock the SYNC handler takes a
    snapshot of the geometry (a few hundred floats) and hands it to a render process,
    which draws the frame and publishes it after the camera's latency. Rendering runs in
    its own process so that it never holds this process' interpreter while CAN frames
    wait: on two cores, a render thread here made the drives' answers tens of ms late."""

    def __init__(self, cfg: CellConfig, cell: SimCell, seed: int):
        import multiprocessing as mp

        self.period = 1.0 / cfg.camera.fps
        self.next_t = 0.0
        ctx = mp.get_context("spawn")         # a fresh interpreter: no threads carried over
        self.q = ctx.Queue(maxsize=2)
        self._frames = ctx.Value("q", 0)
        self.proc = ctx.Process(target=_render_process, name="hil-camera", daemon=True,
                                args=(cfg, cell.recipe, cell.scenario.layout, seed, self.q,
                                      self._frames))
        self.proc.start()

    @property
    def frames(self) -> int:
        return int(self._frames.value)

    def on_step(self, world, t_host: float) -> None:
        """In the SYNC handler: at a frame instant, a snapshot of the geometry, exposed
        at `t_host` (WorldPlant: the master's clock)."""
        if world.t + 1e-9 < self.next_t:
            return
        self.next_t += self.period
        pts = np.stack([world.wire_points_xy(i) for i in range(world.n_wires)])
        snap = (t_host, world.t, world.tool_px(), world.gripper_closed, pts,
                world.tips_px())
        with contextlib.suppress(queue.Full):   # the renderer is behind: the frame is lost
            self.q.put_nowait(snap)

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.q.put(None, timeout=0.5)
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(1.0)


def _render_process(cfg: CellConfig, recipe, layout, seed: int, q, frames) -> None:
    """The HIL camera's process: snapshots in, frames into the shared-memory block."""
    import signal as _signal

    from sim_backend.render import CameraRenderer
    from sim_backend.world_view import WorldView

    _signal.signal(_signal.SIGINT, _signal.SIG_IGN)    # the server decides when to stop
    cam = cfg.camera
    renderer = CameraRenderer(cfg, recipe, layout, seed=seed)
    view = WorldView(len(recipe.wires), cfg.sim.wire.segments + 1)
    writer = ShmCameraWriter(cfg.hil.camera_shm, cam.width_px, cam.height_px,
                             3 if cam.pixel_format == "BGR8" else 1)
    lat = cam.latency_s
    import os

    parent = os.getppid()
    try:
        while True:
            try:
                snap = q.get(timeout=0.5)
            except queue.Empty:
                if os.getppid() != parent:
                    return            # the server is gone (killed): so is its camera
                continue
            if snap is None:
                return
            t_mono, t_world, tool, closed, pts, tips = snap
            view.update(t_world, tool, closed, pts, tips)
            frame = renderer.render(view, t_world)
            wait = t_mono + lat - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            with frames.get_lock():
                frames.value += 1
                n = frames.value
            writer.write(frame.image, t_mono, n, frame.pixel_format)
    finally:
        writer.close()


def _remote_server_class():
    """python-can-remote's server, with TCP_NODELAY on each client's socket (small CAN
    frames must not wait for Nagle's algorithm)."""
    import socket

    from can_remote.server import RemoteServer

    class NoDelayServer(RemoteServer):
        def get_request(self):
            sock, addr = super().get_request()
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            return sock, addr

    return NoDelayServer


class HilServer:
    def __init__(self, cfg: CellConfig, scenario: str, seed: int):
        import canopen

        self.cfg = cfg
        recipe = cfg.load_recipe()
        self.cell = SimCell(cfg, recipe, scenario)
        self.scenario = self.cell.load(seed)
        self.camera = HilCamera(cfg, self.cell, seed)
        sync = cfg.drivers.motion.options.get("sync_period_s") or 1.0 / cfg.loop.rate_hz
        self.substeps = max(1, round(sync / cfg.sim.timestep_s))
        self.plant = WorldPlant(self.cell, self.camera.on_step, self.substeps)
        self.net = canopen.Network()
        self.net.NOTIFIER_CYCLE = 0.1
        self.net.connect(interface="virtual", channel=BUS_CHANNEL, receive_own_messages=False)
        self.drives, self.io = self._devices()
        self.hub = SyncHub(self.net, self.plant, [*self.drives, self.io], self.substeps)
        # each client's frames keep the timestamp its sender gave them (the master's
        # SYNC: WorldPlant)
        self.server = _remote_server_class()(cfg.hil.host, cfg.hil.port, interface="virtual",
                                             channel=BUS_CHANNEL, receive_own_messages=False,
                                             preserve_timestamps=True)
        self.thread = threading.Thread(target=self.server.serve_forever, name="hil-can",
                                       daemon=True)
        self.thread.start()

    def _devices(self):
        mo = self.cfg.drivers.motion
        if mo.name != "canopen402":
            raise SystemExit("sim_backend serve: the config's drivers.motion must be "
                             f"canopen402 (it is {mo.name!r})")
        base = Path(self.cfg.source_dir)
        master = mo.options.get("master_node_id", 127)
        drives = []
        for i, ax in enumerate(mo.options.get("axes", [])):
            units = AxisUnits.from_options(f"drivers.motion.options.axes[{i}]", ax, extra={
                "node_id", "eds", "rated_torque_mnm", "max_torque_permille", "sdo"})
            eds = ax["eds"] if Path(ax["eds"]).is_absolute() else str(base / ax["eds"])
            drives.append(EmulatedDrive(self.net, ax["node_id"], eds, units,
                                        float(ax.get("rated_torque_mnm") or 1000), self.plant,
                                        i, master))
        gr = self.cfg.drivers.gripper
        if gr.name != "cia401":
            raise SystemExit("sim_backend serve: the config's drivers.gripper must be cia401")
        go = gr.options
        out_mask = 1 << go.get("output_bit", 0)
        fb = go.get("feedback_bit")
        eds = go["eds"] if Path(go["eds"]).is_absolute() else str(base / go["eds"])
        world = self.cell.world

        def on_output(bits: int) -> None:
            world.write_gripper(bool(bits & out_mask))

        def inputs() -> int:
            return (1 << fb) if fb is not None and world.gripper_closed else 0

        io = EmulatedIO(self.net, go.get("node_id", 10), eds, on_output, inputs)
        return drives, io

    def events(self) -> dict:
        w = self.cell.world
        colors = self.cell.recipe.colors
        return {"events": [{"t": e.t, "kind": e.kind, "wire": colors[e.wire]}
                           for e in w.events],
                "seated": w.seated(), "sim_time_s": round(w.t, 3),
                "syncs": self.hub.syncs, "frames": self.camera.frames,
                "disturbance": self.scenario.description}

    def close(self) -> None:
        self.server.shutdown()
        self.server.server_close()
        self.camera.close()
        self.net.disconnect()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_backend serve",
                                 description="the simulated cell as CAN devices and a camera "
                                 "(hardware-in-the-loop)")
    ap.add_argument("command", choices=["serve"])
    ap.add_argument("--config", default="config/hil.yaml", help="the service's HIL config")
    ap.add_argument("--scenario", default="exp1", choices=["exp1", "exp2", "exp3", "random"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--port", type=int, default=None, help="override hil.port")
    ap.add_argument("--events", default=None, help="write the world's events here at exit")
    a = ap.parse_args(argv)
    env = {"CELLCTL__HIL__PORT": str(a.port)} if a.port else None
    import os

    cfg = load_config(a.config, {**os.environ, **(env or {})})
    # CAN frames are handled on several threads (bus, WebSocket, heartbeats, camera):
    # hand the interpreter over more often than every 5 ms
    sys.setswitchinterval(0.0005)
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    srv = HilServer(cfg, a.scenario, a.seed)
    if cfg.hil.sched_fifo_priority > 0:
        # after the render process has started (it stays under the normal scheduler)
        for w in fifo_threads(cfg.hil.sched_fifo_priority, None, skip_caller=False,
                              who="the emulated devices"):
            print(f"sim_backend serve: warning: {w}", file=sys.stderr, flush=True)
    print(json.dumps({"event": "hil_ready", "port": cfg.hil.port, "camera": cfg.hil.camera_shm,
                      "scenario": a.scenario, "seed": a.seed}), flush=True)
    try:
        while not stop.wait(0.1):
            pass
    finally:
        ev = srv.events()
        srv.close()
        if a.events:
            Path(a.events).write_text(json.dumps(ev))
    return 0


__all__ = ["HilServer", "main"]
