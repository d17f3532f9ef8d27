"""The control process: the 1 kHz loop on absolute deadlines, and nothing else.

Per tick: wake at the deadline → a new command? (one integer comparison) →
`ControlLoop.tick` (read → controller → write) → state into shared memory → at
each camera exposure instant of the simulated cell, its geometry for the vision
process. Between cables (the simulated conveyor brings a new one) the schedule is
paused and re-anchored: building the new world is not a missed deadline.

The loop never logs, never waits on a lock and does no I/O but its drivers'; the
few messages it has (real-time set-up refused) are printed before it starts.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import threading
import time

import numpy as np

from cellctl.config import CellConfig, load_config
from cellctl.control import Decision, TwoLevelController
from cellctl.runtime.channels import (
    CYCLE_FIELDS,
    OUTCOMES,
    RING,
    Channels,
    Command,
    CommandReader,
    EventKind,
)
from cellctl.runtime.faults import FAULT_CODE, Fault
from cellctl.runtime.loop import PHASE_CODE, ControlLoop
from cellctl.runtime.recorder import COLUMNS
from cellctl.runtime.rt import Deadlines, loop_cpu, make_realtime, prioritize_io_threads
from cellctl.runtime.supervision import Mode
from cellctl.runtime.verdict import HomeVerdict
from cellctl.runtime.wires import SharedWires
from cellctl.vision.estimator import TipEstimator
from drivers.base import MotionFault

_DECISION_EVENT = {Decision.GRASPED: EventKind.GRASPED, Decision.LOST_GRIP: EventKind.LOST_GRIP,
                   Decision.SEATED: EventKind.SEATED, Decision.ESCAPED: EventKind.ESCAPED,
                   Decision.REALIGN: EventKind.REALIGN, Decision.HOME: EventKind.HOME,
                   Decision.FAULT: EventKind.FAULT,
                   Decision.CLOSE_GRIPPER: EventKind.CLOSE_GRIPPER}


class CableBook:
    """What the control process counts for the cable in work."""

    def __init__(self) -> None:
        self.cable_id = 0
        self.seed = 0
        self.active = False
        self.regrasps = 0
        self.realigns = 0
        self.late0 = 0
        self.frames0 = 0
        self.t_start = 0.0
        self.late_dev0 = 0
        self.max_tau = [0.0, 0.0, 0.0]


class ControlProcess:
    def __init__(self, cfg: CellConfig, ch: Channels, scenario: str, recipe_name: str | None):
        from cellctl.simrun import build_sim_loop
        from sim_backend.cell import SimCell

        self.cfg = cfg
        self.ch = ch
        recipe = cfg.load_recipe(recipe_name)
        self.recipe = recipe
        self.n = len(recipe.wires)
        self.period = 1.0 / cfg.loop.rate_hz
        self.t = 0.0
        self.t_read = 0.0     # the time of the last tick's read (the gripper ring's)
        self.simulated = cfg.drivers.simulated
        self.ctrl = TwoLevelController.from_config(cfg, recipe)
        est = TipEstimator.from_config(cfg, self.n)
        self.wires = SharedWires(ch.vision, est)
        self.cell = None
        self.configure_s = self.activate_s = 0.0   # the devices' commissioning
        if self.simulated:
            if abs(cfg.sim.timestep_s - self.period) > 1e-12:
                raise ValueError(f"sim.timestep_s ({cfg.sim.timestep_s}) must equal the loop "
                                 f"period 1/loop.rate_hz ({self.period}) on the simulated cell")
            self.cell = SimCell(cfg, recipe, scenario)
            self.cell.load(0)   # an empty fixture would do; the arm needs a world to stand in
            self.loop: ControlLoop = build_sim_loop(cfg, self.ctrl, self.cell, self.wires)
        else:
            t0 = time.perf_counter()
            self.loop = build_device_loop(cfg, self.ctrl, self.wires)
            self.configure_s = time.perf_counter() - t0
        if self.simulated:
            self.loop.sup.hold_here(self._q())
        self.origin = time.monotonic()      # t = 0 of the devices' clock (not simulated)
        self.cmds = CommandReader(ch.cmd_control)
        self.book = CableBook()
        self.verdict = HomeVerdict.from_config(cfg)
        self.t = 0.0
        self.frame_period = 1.0 / cfg.camera.fps
        self.next_frame_t = 0.0
        self.frame_k = 0
        self.max_time_s = cfg.sim.max_time_s
        self.stop_flag = False
        self.exit_after_stop = False
        self.suspended = False
        self.late_1ms = 0
        self.fault_seq = 0
        self._state_off = ch.state.layout.offset("tick")
        self._hog_until = 0.0
        tm = ch.timing
        self._late_hist = tm.field("late_hist")
        self._comp_hist = tm.field("compute_hist")
        self._per_hist = tm.field("period_hist")
        self._work_hist = tm.field("work_hist")
        self._tticks = tm.field("ticks")
        self._ppid = os.getppid()
        self._ring = ch.world.field("ring")
        self._ring_head = ch.world.field("ring_head")
        self._ring_k = 0
        self._tick_info = 0
        # the wire the controller carries and the tick it took it up at: the vision
        # process starts the carried offset against the gripper then (at rest on the
        # wire), not at the first frame after, by when the arm may have moved off
        self._carried: int | None = None
        self._carried_since = 0.0

    # ---- commands -----------------------------------------------------------------
    def handle(self, cid: int, kind: Command, arg: float, deadlines: Deadlines) -> None:
        loop = self.loop
        if kind is Command.START_CABLE:
            if loop.mode is Mode.IDLE and not self.book.active:
                self._start_cable(int(arg))
                deadlines.reanchor()
        elif kind is Command.STOP:
            name = _fault_name(int(arg)) or "stop_requested"
            loop.request_stop(self.t, name)
            self._take_fault()
        elif kind is Command.RESET:
            loop.reset(self._q())
        elif kind is Command.SHUTDOWN:
            self.suspended = False
            deadlines.reanchor()
            loop.request_stop(self.t)
            self._take_fault()
            self._end_cable_if_active("stopped", loop.fault)
            self.exit_after_stop = True
        elif kind is Command.INJECT:
            loop.motion.inject(MotionFault(int(arg)))
        elif kind is Command.HOG:
            self._hog(arg)
        elif kind is Command.SUSPEND:
            self.suspended = True
        elif kind is Command.RESUME:
            self.suspended = False
            deadlines.reanchor()
        self.ch.state.put(self.ch.state.layout.offset("cmd_ack"), (float(cid),))

    def _hog(self, seconds: float) -> None:
        """A CPU hog inside this process (fault-injection test): a thread that holds
        the interpreter, as a runaway library call would."""
        until = time.monotonic() + seconds

        def spin() -> None:
            x = 0
            while time.monotonic() < until:
                for _ in range(200_000):
                    x += 1

        threading.Thread(target=spin, daemon=True).start()

    def _q(self) -> list[float]:
        """The joints where they are now (for holding them)."""
        return list(self.loop.motion.read(self.t).q)

    def _start_cable(self, seed: int) -> None:
        book = self.book
        book.cable_id += 1
        book.seed = seed
        book.active = True
        book.regrasps = book.realigns = 0
        book.late0 = self.late_1ms
        book.frames0 = self.wires.frames
        book.late_dev0 = self.loop.last_state.late_cycles
        book.max_tau = [0.0, 0.0, 0.0]
        self.verdict.reset()
        self.wires.cable_id = float(book.cable_id)
        if self.simulated:
            # the simulated conveyor: a new world, time from 0, the camera on it; the
            # vision process is told first, so it builds its scene while the world loads
            self._announce_cable()
            self.cell.load(seed)
            self.loop.sup.hold_here(self._q())
            self.t = 0.0
            self.next_frame_t = 0.0
            # the controller starts over before the world is shown: the first frame of
            # the new cable must not carry the last one's seated wires
            self.loop.begin_cable(self.t)
            self._publish_world(force=True)
            self._wait_vision_on_cable()
        else:
            self.loop.begin_cable(self.t)
        book.t_start = self.t

    def _announce_cable(self) -> None:
        """The next cable's id and seed in the world block, its frame -1: not a view of
        the world yet (the vision process renders nothing from it)."""
        blk, lay = self.ch.world, self.ch.world.layout
        blk.begin()
        for name, v in (("cable_id", self.book.cable_id), ("seed", self.book.seed),
                        ("frame", -1.0)):
            blk.data[lay.offset(name)] = float(v)
        blk.end()

    def _wait_vision_on_cable(self, timeout_s: float = 10.0) -> None:
        """The simulated conveyor has indexed when the camera sees the new cable: wait
        (outside the cyclic timing, on the simulated cell only, where the world does
        not move meanwhile) until the vision process has built its scene for it."""
        blk = self.ch.vision
        off = blk.layout.offset("cable_id")
        t0 = time.monotonic()
        while blk.data[off] != self.book.cable_id and time.monotonic() - t0 < timeout_s:
            time.sleep(0.001)

    # ---- bookkeeping after a tick ---------------------------------------------------
    def after_tick(self, decision) -> None:
        loop, book = self.loop, self.book
        carried = self.ctrl.carried_wire
        if carried != self._carried:
            self._carried, self._carried_since = carried, self.t
        if book.active:
            m, tau = book.max_tau, loop.tau_nm
            for j in range(3):
                a = tau[j] if tau[j] >= 0.0 else -tau[j]
                if a > m[j]:
                    m[j] = a
        if decision is not None:
            kind, wire = decision
            self.ch.events.append((book.cable_id, self.t, float(_DECISION_EVENT[kind]),
                                   -1.0 if wire is None else float(wire)))
            if kind is Decision.LOST_GRIP:
                book.regrasps += 1
            elif kind is Decision.ESCAPED:
                book.realigns += 1
            # Eq. (8) chose x_r: every a_i = 0, every wire seen inside its groove region
            # — the cable is aligned once the vision has no doubt left (cellctl.runtime.
            # verdict; on the simulated cell `seated_truth` in the record says what the
            # world holds)
            self.verdict.decided(self.t, kind is Decision.HOME)
        if book.active:
            self._judge_at_home()
        self._take_fault()
        if book.active and self.t - book.t_start >= self.max_time_s:
            f = Fault("timeout", self.t, recorder=loop.recorder.snapshot())
            loop.cable_fault = f
            loop.end_cable(self._q())
            self._publish_fault(f)
            self._finish("rejected", f)

    def _judge_at_home(self) -> None:
        """At home: the cable done once the vision, on frames of the cell at home, doubts
        no seated wire; a doubt that outlasts the wait calls the doubted wires out
        (cellctl.runtime.verdict)."""
        if self.verdict.judge(self.t, self.wires, self.ctrl):
            self._finish("done", None)

    def _take_fault(self) -> None:
        """A fault raised by a tick or a command: published with its recorder, and
        the cable in work ends with it."""
        f = self.loop.pop_fault()
        if f is None:
            return
        self._publish_fault(f)
        if self.book.active:
            self._finish("rejected" if f.is_cable_fault else "stopped", f)

    def _end_cable_if_active(self, outcome: str, fault: Fault | None) -> None:
        if self.book.active:
            self._finish(outcome, fault)

    def _finish(self, outcome: str, fault: Fault | None) -> None:
        book = self.book
        book.active = False
        if outcome == "done":
            self.loop.end_cable(self._q())
        code, arg = fault.encode() if fault is not None else (0.0, -1.0)
        truth = sum(self.cell.world.seated()) if self.cell is not None else -1
        row = {"cable_id": book.cable_id, "seed": book.seed,
               "outcome": OUTCOMES.index(outcome),
               "cycle_time_s": self.t - book.t_start if outcome == "done" else math.nan,
               "regrasps": book.regrasps, "realigns": book.realigns, "fault_code": code,
               "fault_arg": arg, "t_end_s": self.t, "seated_truth": truth, "n_wires": self.n,
               "late_1ms": self.late_1ms - book.late0,
               "vision_frames": self.wires.frames - book.frames0,
               "late_device": self.loop.last_state.late_cycles - book.late_dev0,
               "max_tau0": book.max_tau[0], "max_tau1": book.max_tau[1],
               "max_tau2": book.max_tau[2]}
        self.ch.cycles.append([float(row[k]) for k in CYCLE_FIELDS])

    def _publish_fault(self, fault: Fault) -> None:
        """The flight recorder into shared memory first, then the fault that names it."""
        if fault.recorder is not None:
            rec = fault.recorder
            raw = np.column_stack([rec[c] for c in COLUMNS]).ravel()
            blk = self.ch.recorder
            blk.begin()
            blk.field("rows")[:len(raw)] = raw
            blk.field("count")[0] = len(rec)
            blk.end()
        code, arg = fault.encode()
        self.fault_seq += 1
        st = self.ch.state
        st.put(st.layout.offset("fault_code"), (code, arg, fault.t_s, float(self.fault_seq)))

    # ---- publishing ---------------------------------------------------------------
    def publish_state(self, late_s: float, compute_us: float) -> None:
        loop, out, book = self.loop, self.ctrl.out, self.book
        js = loop.last_state
        q, qd = js.q, js.qd
        tau = loop.tau_nm
        x, xo = out.x_px, out.xo_px
        self.ch.state.put(self._state_off, (
            float(loop.ticks), self.t, time.monotonic(), float(book.cable_id), float(book.seed),
            float(int(loop.mode)), float(PHASE_CODE[out.phase]),
            -1.0 if out.target is None else float(out.target), 1.0 if loop.grip else 0.0,
            q[0], q[1], q[2], qd[0], qd[1], qd[2], tau[0], tau[1], tau[2],
            x[0], x[1], xo[0], xo[1], out.V, late_s * 1e6, compute_us,
            float(self.late_1ms), float(loop.sup.missed_in_row), float(self.wires.frames),
            *out.w_values, *out.a_values))

    def _publish_control_info(self) -> None:
        """Devices' cell: what the vision process needs of the loop — the gripper's
        image point on a ring of recent ticks (it interpolates at each exposure), the
        held and carried wire, seated and known wires, the cable — every few ticks."""
        out, ctrl = self.ctrl.out, self.ctrl
        blk = self.ch.world
        k = self._ring_k = (self._ring_k + 1) % RING
        x, xd = out.x_px, out.xd_px_s
        blk.begin()
        ring = self._ring
        # dated when the state it comes from was read (the simulated cell's clock has
        # moved a period on since)
        ring[3 * k:3 * k + 3] = (self.t_read, x[0], x[1])
        self._ring_head[0] = k
        self._tick_info += 1
        if self._tick_info >= 5:
            self._tick_info = 0
            held = ctrl.held_wire if self.loop.grip else None
            carried = ctrl.carried_wire
            vals = [self.t, float(self.book.cable_id), float(self.book.seed),
                    float(self.frame_k), 0.0, 0.0, 0.0,
                    -1.0 if held is None else float(held),
                    -1.0 if carried is None else float(carried), self._carried_since,
                    x[0], x[1], xd[0], xd[1],
                    *[float(v) for v in ctrl.seated], *[float(v) for v in ctrl.wires_known],
                    *[float(c) for c in ctrl.lost_track]]
            blk.data[:len(vals)] = vals
        blk.end()

    def _publish_world(self, force: bool = False) -> None:
        """The simulated cell as the camera exposes it, once per frame period."""
        if not self.simulated:
            self._publish_control_info()
            return
        if not force and self.t + 1e-9 < self.next_frame_t:
            return
        self.next_frame_t = (math.floor(self.t / self.frame_period + 1e-9) + 1) * self.frame_period
        self.frame_k += 1
        w = self.cell.world
        ctrl, out = self.ctrl, self.ctrl.out
        held = ctrl.held_wire if w.gripper_closed else None
        carried = ctrl.carried_wire
        pts = np.concatenate([w.wire_points_xy(i).ravel() for i in range(self.n)])
        vals = [self.t, float(self.book.cable_id), float(self.book.seed), float(self.frame_k),
                *w.tool_px().tolist(), 1.0 if w.gripper_closed else 0.0,
                -1.0 if held is None else float(held), -1.0 if carried is None else float(carried),
                self._carried_since, *out.x_px, *out.xd_px_s, *[float(s) for s in ctrl.seated],
                *[float(k) for k in ctrl.wires_known], *[float(c) for c in ctrl.lost_track],
                *w.tips_px().ravel().tolist(),
                *w.tip_dirs_px().ravel().tolist()]
        blk = self.ch.world
        blk.begin()
        blk.data[:len(vals)] = vals
        off = blk.layout.offset("points_m")
        blk.data[off:off + len(pts)] = pts
        blk.end()

    def _timing(self, late_us: float, tick_us: float, period_us: float | None,
                work_us: float) -> None:
        """Histograms in 1 µs bins (the last bin takes the rest): O(1), no allocation."""
        b = len(self._late_hist) - 1
        self._late_hist[min(int(late_us), b)] += 1
        self._comp_hist[min(int(tick_us), b)] += 1
        if period_us is not None:
            self._per_hist[min(int(period_us), b)] += 1
        self._work_hist[min(int(work_us), b)] += 1
        self._tticks[0] += 1

    # ---- the loop -----------------------------------------------------------------
    def run(self, rt_report) -> int:
        if not self.simulated:
            t0 = time.perf_counter()
            for d in (self.loop.motion, self.loop.gripper):
                d.activate()
            self.activate_s = time.perf_counter() - t0
            self.loop.last_state = self.loop.motion.read(0.0)
            self.loop.sup.hold_here(self._q())
        st = self.ch.state
        st.put(st.layout.offset("configure_s"), (self.configure_s, self.activate_s))
        st.put(st.layout.offset("rt_fifo"), (1.0 if rt_report.fifo else 0.0,
                                             1.0 if rt_report.memory_locked else 0.0,
                                             -1.0 if rt_report.cpu is None else rt_report.cpu))
        st.put(st.layout.offset("pid"), (float(os.getpid()),))
        st.put(st.layout.offset("origin"), (self.origin,))
        dl = Deadlines(self.period, self.cfg.loop.spin_us * 1e-6)
        st.put(st.layout.offset("deadline_t0_s"), (dl.t0,))   # its grid: kept from here on
        self._publish_world(force=True)
        self.publish_state(0.0, 0.0)
        st.put(st.layout.offset("ready"), (1.0,))
        mono = time.monotonic
        poll = self.cmds.poll
        loop = self.loop
        dl.reanchor()                 # the schedule starts now, not at construction
        prev_wake = mono()
        pauses = dl.pauses
        check_parent = 0
        while True:
            if self.suspended:
                time.sleep(0.005)
                cmd = poll()
                if cmd is not None:
                    self.handle(*cmd, dl)
                prev_wake = mono()
                continue
            late = dl.wait()
            wake = mono()
            if not self.simulated:
                # the tick's time is when it woke to read the drives (the state is
                # carried to then); it was the end of the tick before, ~0.8 ms earlier
                self.t = wake - self.origin
            # a period that spans a pause (the simulated cell building the next cable's
            # world, a bench's suspension) is not the loop's: it is not in the histogram
            period_us = (wake - prev_wake) * 1e6 if dl.pauses == pauses else None
            pauses = dl.pauses
            prev_wake = wake
            cmd = poll()
            if cmd is not None:
                self.handle(*cmd, dl)
            if self.stop_flag:
                self.stop_flag = False
                loop.request_stop(self.t)
                self._take_fault()
                self._end_cable_if_active("stopped", loop.fault)
                self.exit_after_stop = True
            t_tick = mono()
            self.t_read = self.t
            decision = loop.tick(self.t, late)
            tick_us = (mono() - t_tick) * 1e6
            self.after_tick(decision)
            if late > 1e-3:
                self.late_1ms += 1
            if self.simulated:
                # its clock is its tick count: the world has stepped a period in write
                self.t = self.t + self.period
            self._publish_world()
            loop.compute_us = tick_us
            self.publish_state(late, tick_us)
            self._timing(late * 1e6, tick_us, period_us, (mono() - wake) * 1e6)
            if self.exit_after_stop and loop.mode is Mode.STOPPED:
                return 0
            check_parent += 1
            if check_parent >= 50:
                check_parent = 0
                if os.getppid() != self._ppid:   # the service died: stop, then exit
                    self.stop_flag = True


GIL_SWITCH_S = 0.0002


def make_driver(kind: str, choice, base_dir: str):
    """A driver from the config's `drivers.<kind>`; relative files are resolved against
    the config's folder for the drivers that take `base_dir`."""
    import inspect

    from drivers import registry

    opts = dict(choice.options)
    if "base_dir" in inspect.signature(registry.driver_class(kind, choice.name)).parameters:
        opts.setdefault("base_dir", base_dir)
    return registry.make(kind, choice.name, **opts)


def build_device_loop(cfg: CellConfig, ctrl: TwoLevelController, wires) -> ControlLoop:
    """The control loop on the configured devices, commissioned here (configure); they
    are enabled (activate) right before the first tick, so the drives' watch on the
    master's heartbeat starts with the cyclic loop. A device that cannot be
    commissioned is a DriverError naming it."""
    from cellctl.runtime.recorder import FlightRecorder
    from cellctl.runtime.supervision import Supervisor

    motion = make_driver("motion", cfg.drivers.motion, cfg.source_dir)
    gripper = make_driver("gripper", cfg.drivers.gripper, cfg.source_dir)
    for d in (motion, gripper):
        d.configure()
    rec = FlightRecorder(int(cfg.loop.recorder_s * cfg.loop.rate_hz))
    return ControlLoop(ctrl, motion, gripper, wires, Supervisor(cfg, ctrl.robot.arm), rec)


def _fault_name(code: int) -> str | None:
    for name, c in FAULT_CODE.items():
        if c == code:
            return name
    return None


def main(config_path: str | None, prefix: str, scenario: str, recipe: str | None = None,
         environ: dict[str, str] | None = None) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the service decides on Ctrl-C
    cfg = load_config(config_path, environ)
    n = len(cfg.load_recipe(recipe).wires)
    ch = Channels(prefix, n, cfg.sim.wire.segments + 1, int(cfg.loop.recorder_s *
                                                            cfg.loop.rate_hz))
    proc = ControlProcess(cfg, ch, scenario, recipe)

    def on_term(_sig, _frm) -> None:
        proc.stop_flag = True

    signal.signal(signal.SIGTERM, on_term)
    rep = make_realtime(cfg.loop.sched_fifo_priority, cfg.loop.cpu, cfg.loop.cpu_dma_latency_us)
    # A bus thread that has a burst of frames to take holds the interpreter until asked
    # to let go, by default after 5 ms: the loop waking meanwhile would wait that long.
    # Over HIL, 0.2 ms lowered the loop's wake-up lateness p99 in 3 of 3 paired runs
    # (504/140/687 µs → 438/58/239 µs; `cellctl bench loop --hil`).
    sys.setswitchinterval(GIL_SWITCH_S)
    if cfg.loop.io_thread_priority > 0:
        rep.warnings += prioritize_io_threads(cfg.loop.io_thread_priority, loop_cpu(cfg.loop.cpu))
    for w in rep.warnings:
        print(f"cellctl control: warning: {w}", file=sys.stderr, flush=True)
    try:
        return proc.run(rep)
    finally:
        for d in (proc.loop.gripper, proc.loop.motion):
            with contextlib.suppress(Exception):   # closing: a device already gone is fine
                d.cleanup()
        ch.close()


if __name__ == "__main__":
    from cellctl.runtime.channels import child_args

    sys.exit(main(*child_args("control")))
