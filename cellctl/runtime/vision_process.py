"""The vision process: camera `latest()` → detector → estimator → shared memory.

On the simulated cell the control process publishes the world's geometry at each
exposure instant; this process renders the frame from it (the `sim` camera driver
over a WorldView), detects the tips, and hands them to its TipEstimator when the
camera's latency has passed on the cell's clock — as the camera would deliver them.
The estimator's state (positions, velocities, capture times, the carried wire's
offset) is then published; the control loop predicts from it at its own ticks.
Camera faults of the cable's scenario (frames dropped, late, a wire hidden) act
here. `sim.service_vision: truth` skips rendering and takes the projected tips.
"""

from __future__ import annotations

import collections
import math
import signal
import sys
import time
from dataclasses import dataclass

import numpy as np

from cellctl.config import CellConfig, load_config
from cellctl.runtime.channels import Channels, Command, CommandReader
from cellctl.runtime.rt import keep_off_cpu, loop_cpu
from cellctl.runtime.verdict import doubted_wires, off_groove_px
from cellctl.vision.estimator import TipEstimator


def gripper_in_ring(ring: np.ndarray, head: int, t: float) -> tuple[float, float] | None:
    """The gripper's image point at t interpolated in the loop's ring of (t, x, y) rows,
    `head` the newest; None when t is before the oldest row (the newest is held
    beyond the newest row: the loop is ahead of every exposure)."""
    r = ring[np.roll(np.arange(len(ring)), -(head + 1))]
    r = r[r[:, 0] > 0]
    if len(r) == 0 or t < r[0, 0] - 1e-9:
        return None
    return float(np.interp(t, r[:, 0], r[:, 1])), float(np.interp(t, r[:, 0], r[:, 2]))


@dataclass
class _PendingFrame:
    """A detected frame waiting out the camera's latency on the cell's clock."""

    due: float              # when it is delivered (cell clock)
    t_cap: float            # its exposure
    tips: list              # (N, 5) rows: x, y, ux, uy, at_jaws
    carrier: int            # the carried wire at the exposure (-1: none)
    carried_since: float    # the tick the controller took it up at


class VisionProcess:
    def __init__(self, cfg: CellConfig, ch: Channels, scenario: str, recipe_name: str | None):
        self.cfg = cfg
        self.ch = ch
        self.recipe = cfg.load_recipe(recipe_name)
        self.grooves_px = np.array([w.groove_px for w in self.recipe.wires], float)
        self.off_groove_px = off_groove_px(cfg)
        self.scenario = scenario
        self.n = len(self.recipe.wires)
        self.ppw = cfg.sim.wire.segments + 1
        self.mode = cfg.sim.service_vision
        self.est = TipEstimator.from_config(cfg, self.n)
        from cellctl.vision.pipeline import SteadySightings

        self.steady = SteadySightings(self.n, cfg.vision.min_confidence,
                                      grooves_px=self.grooves_px)
        self.cmds = CommandReader(ch.cmd_vision)
        from sim_backend.world_view import WorldView

        self.view = WorldView(self.n, self.ppw)
        self.cable_id = -1
        self.camera = None
        self.detector = None
        self.faults: list = []
        self.pending: collections.deque = collections.deque()
        self.frozen = False
        self.poison = False
        self.freerun = False          # bench: load as in production, with the loop paused
        self._next_free = 0.0
        self.rng = np.random.default_rng(0)
        self.frames = 0
        self.too_old = 0          # device frames exposed before the gripper ring's span
        self._wbuf = np.zeros(ch.world.layout.size)
        self._wversion = -1
        lay = ch.world.layout
        self._w = {k: lay.slots[k] for k in lay.slots}
        self._t_off = ch.state.layout.offset("t_s")
        self._pos = [0.0] * (2 * self.n)
        self._vel = [0.0] * (2 * self.n)
        self._tm = [0.0] * self.n
        self._ts = [0.0] * self.n
        self._conf = [0.0] * self.n        # the detector's confidence per wire, newest frame
        self._dir = [math.nan] * (2 * self.n)   # each wire's direction at its tip

    def _wv(self, name: str) -> np.ndarray:
        off, size = self._w[name]
        return self._wbuf[off:off + size]

    # ---- per cable ----------------------------------------------------------------
    def _new_cable(self, cable_id: int, seed: int) -> None:
        from cellctl.simrun import scene_style, sim_detector
        from drivers.camera_sim import SimCamera
        from sim_backend.render import CameraRenderer
        from sim_backend.scenarios import build

        sc = build(self.scenario, self.cfg, self.recipe, seed)
        self.faults = sc.camera_faults
        self.est.reset()
        self.steady.forget()
        self.pending.clear()
        self.rng = np.random.default_rng([seed, 0xCA3E7A])
        if self.mode == "pipeline":
            renderer = CameraRenderer(self.cfg, self.recipe, sc.layout, seed=seed,
                                      style=scene_style(self.cfg, self.recipe, self.scenario,
                                                        seed))
            self.detector = sim_detector(self.cfg, self.recipe, renderer)
            self.camera = SimCamera(world=self.view, renderer=renderer, fps=self.cfg.camera.fps)
            self.camera.configure()
            self.camera.activate()
        self.cable_id = cable_id
        self._publish(-1e9, frame=-1.0)   # "on the new cable" for the control process

    # ---- per frame --------------------------------------------------------------
    def _freerun_frame(self) -> None:
        """While the control loop is suspended (`bench loop`'s C window): the frame
        rendered and detected, as the camera's load, and nothing else — its time runs
        on ahead of the cable's, so it must not start the cable's camera faults, reach
        the estimator or count sightings. (Free-run frames once did all three: a
        simulated frame drop due later in the cable was started at a free-run time
        seconds ahead, and after the resume every frame until then was dropped — the
        cell stopped with `vision_lost`, on 4 of 6 `bench loop` runs, cable seeds 5
        and 11.) Called only with a camera, which only the pipeline has."""
        frame = self.camera.latest()
        predicted, _ = self.est.predict(self.view.t)
        self.detector.detect(frame.image, predicted=predicted,
                             gripper_px=tuple(self._wv("gripper_px")))

    def _frame(self) -> None:
        from cellctl.vision.pipeline import predicted_with_seated

        v = self.view
        t_cap = v.t
        if self.frozen:
            return
        latency = self.cfg.camera.latency_s + self.rng.uniform(
            -self.cfg.sim.camera_latency_jitter_s, self.cfg.sim.camera_latency_jitter_s)
        if any(f.kind == "drop" and f.active(t_cap) for f in self.faults):
            return
        if self.mode == "pipeline":
            frame = self.camera.latest()
            predicted, _ = self.est.predict(t_cap)
            predicted = predicted_with_seated(predicted, self._wv("seated") > 0.5,
                                              self.grooves_px)
            held = int(self._wv("held")[0])
            tips = self.detector.detect(frame.image, predicted=predicted,
                                        gripper_px=tuple(self._wv("gripper_px")),
                                        held=None if held < 0 else held)
            self._conf = [t.confidence if t.visible else 0.0 for t in tips]
            seated = self._wv("seated") > 0.5
            known = self._wv("known") > 0.5
            strict = [bool(s or k) for s, k in zip(seated, known, strict=True)]
            tips = np.array(self.steady.rows(tips, strict, seated, self._wv("lost_track")),
                            float)
        else:
            truth = self._wv("tips_px").reshape(self.n, 2)
            tips = np.hstack([
                truth + self.rng.normal(0.0, self.cfg.sim.camera_noise_px, truth.shape),
                self._wv("tip_dirs").reshape(self.n, 2), np.zeros((self.n, 1))])
            self._conf = [1.0 if math.isfinite(x) else 0.0 for x in tips[:, 0]]
        for f in self.faults:
            if f.active(t_cap):
                if f.kind == "late":
                    latency += f.extra_latency_s
                elif f.kind == "hide" and f.wire is not None:
                    tips[f.wire] = math.nan
        due = t_cap + latency
        if self.pending and self.pending[-1].due > due:
            due = self.pending[-1].due   # frames keep their order, as a queue would
        self.pending.append(_PendingFrame(due, t_cap, tips.tolist(),
                                          int(self._wv("carrier")[0]),
                                          float(self._wv("carried_since")[0])))
        # the gripper where the encoders put it at the exposure (carried-wire mode)
        g, gv = self._wv("gripper_px"), self._wv("gripper_vel")
        self.est.record_gripper(t_cap, float(g[0]), float(g[1]), float(gv[0]), float(gv[1]))

    def _deliver(self, now_t: float) -> None:
        est = self.est
        while self.pending and self.pending[0].due <= now_t + 1e-9:
            f = self.pending.popleft()
            # taken up at `carried_since` (a tick), not at this frame's exposure
            est.set_carrier(None if f.carrier < 0 else f.carrier, f.carried_since)
            est.update(f.t_cap, [r[:2] for r in f.tips], [r[2:4] for r in f.tips],
                       [r[4] > 0.5 for r in f.tips])
            self.frames += 1
            self._publish(f.t_cap)

    def _publish(self, t_cap: float, frame: float | None = None) -> None:
        est = self.est
        carrier, ox, oy, ok = est.export_state(self._pos, self._vel, self._tm, self._ts,
                                               self._dir)
        valid = [1.0 if math.isfinite(self._pos[2 * i]) else 0.0 for i in range(self.n)]
        pos = self._pos
        if self.poison:
            self.poison = False
            pos = list(pos)
            pos[0] = math.nan
            valid[0] = 1.0
        fid = float(self.frames) if frame is None else frame
        vals = [fid, t_cap, float(self.cable_id), time.monotonic(), float(carrier), ox, oy, ok,
                *pos, *self._vel, *self._tm, *self._ts, *valid, *self._conf, *self._dir,
                *self._doubts()]
        self.ch.vision.put(0, vals)

    def _doubts(self) -> list[float]:
        """Per wire, 1 where a seated wire may be out of its groove and the estimate does
        not say so yet (cellctl.runtime.verdict.doubted_wires). The control process does
        not end a cable at home while any is set."""
        seated = [s > 0.5 for s in self._wv("seated")]
        doubted = doubted_wires(seated, self.grooves_px, self.steady, self.est,
                                self.off_groove_px)
        return [1.0 if i in doubted else 0.0 for i in range(self.n)]

    # ---- the loop -----------------------------------------------------------------
    # ---- a camera of the devices (HIL, a real cell) ---------------------------------
    def _open_camera(self) -> None:
        from cellctl.runtime.control_process import make_driver
        from cellctl.vision.pipeline import WireDetector

        cfg = self.cfg
        self.camera = make_driver("camera", cfg.drivers.camera, cfg.source_dir)
        self.camera.configure()
        self.camera.activate()
        # the config's sizes, colours and lens model (before, this path left the lens
        # model and the tracking window out)
        self.detector = WireDetector.from_config(cfg, self.recipe)
        self._last_frame_id = -1

    def _gripper_at(self, t: float) -> tuple[float, float] | None:
        """The gripper's image point at time t, from the loop's ring of recent ticks;
        None for a frame exposed before the ring's oldest tick."""
        ring = self._wv("ring").reshape(-1, 3)
        if not (ring[:, 0] > 0).any():
            g = self._wv("gripper_px")
            return float(g[0]), float(g[1])
        return gripper_in_ring(ring, int(self._wv("ring_head")[0]), t)

    def _device_frame(self) -> None:
        """One frame of a real (or HIL) camera: stamped by the camera, mapped to the
        loop's clock, detected, and given to the estimator at once (its latency is real)."""
        from cellctl.vision.pipeline import predicted_with_seated

        frame = self.camera.latest()
        if frame is None or frame.id == self._last_frame_id or self.frozen:
            return
        self._last_frame_id = frame.id
        origin = float(self.ch.state.data[self._origin_off])
        t_cap = frame.t - origin
        predicted, _ = self.est.predict(t_cap)
        predicted = predicted_with_seated(predicted, self._wv("seated") > 0.5, self.grooves_px)
        held = int(self._wv("held")[0])
        at = self._gripper_at(t_cap)
        if at is None:
            self.too_old += 1      # exposed before the ring's span: where the jaws were
            return                 # is not known, and the frame is too old to steer by
        gx, gy = at
        tips = self.detector.detect(frame.image, predicted=predicted, gripper_px=(gx, gy),
                                    held=None if held < 0 else held)
        self._conf = [t.confidence if t.visible else 0.0 for t in tips]
        seated = self._wv("seated") > 0.5
        strict = [bool(s or k) for s, k in zip(seated, self._wv("known") > 0.5, strict=True)]
        rows = self.steady.rows(tips, strict, seated, self._wv("lost_track"))
        gv = self._wv("gripper_vel")
        self.est.record_gripper(t_cap, gx, gy, float(gv[0]), float(gv[1]))
        carrier = int(self._wv("carrier")[0])
        self.est.set_carrier(None if carrier < 0 else carrier,
                             float(self._wv("carried_since")[0]))
        self.est.update(t_cap, [r[:2] for r in rows], [r[2:4] for r in rows],
                        [r[4] > 0.5 for r in rows])
        self.frames += 1
        self._publish(t_cap)

    def run(self) -> int:
        import os

        if not self.cfg.drivers.simulated:
            return self._run_devices()

        world, state = self.ch.world, self.ch.state
        ppid, k = os.getppid(), 0
        while True:
            k += 1
            if k % 200 == 0 and os.getppid() != ppid:
                return 0          # the service is gone
            cmd = self.cmds.poll()
            if cmd is not None:
                _cid, kind, arg = cmd
                if kind is Command.SHUTDOWN:
                    return 0
                if kind is Command.FREEZE:
                    self.frozen = arg > 0.5
                elif kind is Command.POISON:
                    self.poison = True
                elif kind is Command.FREERUN:
                    self.freerun = arg > 0.5
            if self.freerun and self.camera is not None:
                now = time.monotonic()
                if now >= self._next_free:
                    self._next_free = now + 1.0 / self.cfg.camera.fps
                    self.view.t += 1.0 / self.cfg.camera.fps   # a new frame of the same scene
                    self._freerun_frame()
            v = world.version()
            if v != self._wversion and world.read(self._wbuf):
                self._wversion = v
                cid = int(self._wv("cable_id")[0])
                if cid != self.cable_id:
                    self._new_cable(cid, int(self._wv("seed")[0]))
                if self._wv("frame")[0] < 0:
                    continue          # a cable announced, its world not loaded yet
                self.view.update(self._wv("t_s")[0], self._wv("tool_px"),
                                 self._wv("gripper_closed")[0] > 0.5, self._wv("points_m"),
                                 self._wv("tips_px"))
                self._frame()
            self._deliver(float(state.data[self._t_off]))
            time.sleep(0.0005)


    def _run_devices(self) -> int:
        import os

        self._open_camera()
        self._origin_off = self.ch.state.layout.offset("origin")
        world = self.ch.world
        ppid, k = os.getppid(), 0
        try:
            while True:
                k += 1
                if k % 200 == 0 and os.getppid() != ppid:
                    return 0
                cmd = self.cmds.poll()
                if cmd is not None:
                    if cmd[1] is Command.SHUTDOWN:
                        return 0
                    if cmd[1] is Command.FREEZE:
                        self.frozen = cmd[2] > 0.5
                    elif cmd[1] is Command.POISON:
                        self.poison = True
                if world.read(self._wbuf):
                    cid = int(self._wv("cable_id")[0])
                    if cid != self.cable_id:
                        self.cable_id = cid
                        self.est.reset()
                        self.steady.forget()
                        self.detector.forget()
                        self._publish(-1e9, frame=-1.0)
                self._device_frame()
                time.sleep(0.0005)
        finally:
            self.camera.cleanup()


def main(config_path: str | None, prefix: str, scenario: str, recipe: str | None = None,
         environ: dict[str, str] | None = None) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(SystemExit(0)))
    cfg = load_config(config_path, environ)
    keep_off_cpu(loop_cpu(cfg.loop.cpu))
    n = len(cfg.load_recipe(recipe).wires)
    ch = Channels(prefix, n, cfg.sim.wire.segments + 1,
                  int(cfg.loop.recorder_s * cfg.loop.rate_hz))
    try:
        return VisionProcess(cfg, ch, scenario, recipe).run()
    finally:
        ch.close()


if __name__ == "__main__":
    from cellctl.runtime.channels import child_args

    sys.exit(main(*child_args("vision")))
