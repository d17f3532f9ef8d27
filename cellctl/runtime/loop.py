"""The control loop's cycle: read → update → write (ros2_control's controller
manager), the same code for the simulated and the real cell.

`ControlLoop.tick(t, late_s)` is one cycle: the drives' and the gripper's state are
read, the supervisor checks them, the wire estimates are predicted to t, the
controller (or the supervisor's hold / stop ramp) computes the torque, and the
gripper and then the drives are written (the simulated drive steps its physics in
`write`). The loop owns no timing: a runner calls `tick` — `cellctl sim` on the
simulated clock, the control process (cellctl.runtime.control_process) on
absolute 1 kHz deadlines — as libfranka's control loop calls the control callback.
"""

from __future__ import annotations

from cellctl.control import Decision, Phase, TwoLevelController
from cellctl.runtime.faults import Fault
from cellctl.runtime.recorder import FlightRecorder
from cellctl.runtime.supervision import Mode, Supervisor, VisionHealth
from drivers.base import GripperDriver, MotionDriver
from drivers.errors import DriverError

PHASE_CODE: dict[Phase, int] = {p: i for i, p in enumerate(Phase)}


class ControlLoop:
    def __init__(self, ctrl: TwoLevelController, motion: MotionDriver,
                 gripper: GripperDriver, wires, supervisor: Supervisor,
                 recorder: FlightRecorder):
        self.ctrl = ctrl
        self.motion = motion
        self.gripper = gripper
        self.wires = wires
        self.sup = supervisor
        self.recorder = recorder
        self.ticks = 0
        self.tau_nm: tuple[float, ...] = (0.0, 0.0, 0.0)   # applied this tick
        self.grip = False
        self.new_fault: Fault | None = None    # raised and not yet taken (pop_fault)
        self.cable_fault: Fault | None = None  # the cable in work was given up
        self.compute_us = 0.0                  # of the previous tick, for the recorder
        self.last_state = motion.read(0.0) if motion.state.value == "active" else None
        self._robot = ctrl.robot

    @property
    def mode(self) -> Mode:
        return self.sup.mode

    @property
    def fault(self) -> Fault | None:
        """The cell fault that stopped the loop, with the flight recorder attached."""
        return self.sup.fault

    # ---- cables and stops ---------------------------------------------------------
    def begin_cable(self, t: float) -> None:
        """A new cable in the fixture: the controller starts over and takes the arm."""
        self.ctrl.reset()
        self.wires.reset(t)
        self.cable_fault = None
        if self.sup.mode is not Mode.STOPPED:
            self.sup.mode = Mode.RUNNING

    def end_cable(self, q) -> None:
        """The cable is done or given up: hold where the arm is."""
        if self.sup.mode in (Mode.RUNNING, Mode.HOLD):
            self.sup.mode = Mode.IDLE
            self.sup.hold_here(q)

    def pop_fault(self) -> Fault | None:
        """The fault raised since the last call (a tick's or a stop request's)."""
        f, self.new_fault = self.new_fault, None
        return f

    def request_stop(self, t: float, name: str = "stop_requested") -> None:
        self._raise(Fault(name, t))

    def reset(self, q) -> None:
        """After a stop: drives enabled again and holding; nothing moves by itself."""
        if self.sup.mode is Mode.STOPPED and self.motion.state.value == "inactive":
            self.motion.activate()
        self.sup.reset()
        self.sup.hold_here(q)
        self.wires.fault_name = None

    def _raise(self, fault: Fault, t: float | None = None) -> None:
        if self.sup.mode in (Mode.STOPPING, Mode.STOPPED):
            return
        fault.recorder = self.recorder.snapshot()
        self.new_fault = fault
        self.sup.begin_stop(fault, fault.t_s, self.tau_nm)

    # ---- one cycle --------------------------------------------------------------
    def tick(self, t: float, late_s: float = 0.0):
        """One cycle; returns the controller's decision this tick, or None."""
        sup = self.sup
        if sup.mode is Mode.STOPPED:
            self._record(t, late_s, self.motion.read(t) if self._motion_readable() else None)
            return None
        try:
            js = self.motion.read(t)
            gs = self.gripper.read(t)
        except DriverError as e:
            self._raise(Fault("driver_error", t, detail=str(e)))
            self._stop_step(t, None)
            return None
        self.last_state = js
        fault = sup.check_state(t, js)
        if fault is None and gs.fault is not None:
            # a valve that cannot be switched, or jaws whose switch is not heard, would
            # have the controller grasp and release blind
            fault = Fault("gripper_fault", t, detail=gs.fault)
        if fault is None and (late_s > 0.0 or sup.missed_in_row):
            fault = sup.check_deadline(t, late_s)
        ctrl = self.ctrl
        wires = self.wires
        pos, vel = wires.at(t, ctrl.carried_wire)
        if fault is None and wires.fault_name is not None:
            fault = Fault(wires.fault_name, t)
        if fault is not None:
            self._raise(fault)
        mode = sup.mode
        if (mode is Mode.RUNNING or mode is Mode.HOLD) and (
                t - wires.t_last_frame > sup.stale_s or mode is Mode.HOLD):
            mode = self._vision_gate(t, js.q)
        event = None
        if mode is Mode.RUNNING:
            out = ctrl.step(t, js.q, js.qd, pos, gs.closed, vel, wires.dirs)
            x, xd = out.x_px, out.xd_px_s
            wires.record_gripper(t, x[0], x[1], xd[0], xd[1])
            event = out.event
            if out.fault is not None:
                self._controller_fault(t, out.fault, js.q)
                tau = self.tau_nm if sup.mode is Mode.STOPPING else sup.hold_torque(js.q, js.qd)
            else:
                tau, self.grip = out.tau_nm, out.grip
        elif mode is Mode.IDLE or mode is Mode.HOLD:
            u, v = self._robot.image_point(js.q)
            wires.record_gripper(t, float(u), float(v), 0.0, 0.0)
            tau = sup.hold_torque(js.q, js.qd)
        else:
            self._stop_step(t, js)
            return event
        self.tau_nm = tau
        self.gripper.write(t, self.grip)
        self.motion.write(t, tau)
        self._record(t, late_s, js)
        self.ticks += 1
        return event

    def _vision_gate(self, t: float, q) -> Mode:
        sup = self.sup
        health = sup.vision(t, self.wires.t_last_frame)
        if health is VisionHealth.LOST:
            self._raise(Fault("vision_lost", t, detail=f"last frame at "
                              f"{self.wires.t_last_frame:.3f} s"))
        elif health is VisionHealth.STALE:
            if sup.mode is Mode.RUNNING:
                sup.mode = Mode.HOLD
                sup.hold_here(q)
        elif sup.mode is Mode.HOLD:
            sup.mode = Mode.RUNNING
        return sup.mode

    def _controller_fault(self, t: float, label: str, q) -> None:
        f = Fault.parse(label, t)
        if f.is_cable_fault:
            f.recorder = self.recorder.snapshot()
            self.new_fault = self.cable_fault = f
            self.end_cable(q)
        else:
            self._raise(f)

    def _stop_step(self, t: float, js) -> None:
        """STOPPING: the ramp; at zero the drives are disabled."""
        tau, done = self.sup.ramp(t)
        self.tau_nm = tau
        try:
            self.gripper.write(t, self.grip)
            self.motion.write(t, tau)
            if done:
                self.motion.deactivate()
                self.sup.mode = Mode.STOPPED
        except DriverError:
            self.sup.mode = Mode.STOPPED
        self._record(t, 0.0, js)
        self.ticks += 1

    def _motion_readable(self) -> bool:
        return self.motion.state.value in ("inactive", "active")

    def _record(self, t: float, late_s: float, js) -> None:
        out = self.ctrl.out
        tau = self.tau_nm
        if js is None:
            q = qd = (float("nan"),) * 3
            age = float("nan")
        else:
            q, qd, age = js.q, js.qd, js.age_s
        x, xo = out.x_px, out.xo_px
        self.recorder.record((
            self.ticks, t, late_s * 1e6, self.compute_us,
            q[0], q[1], q[2], qd[0], qd[1], qd[2], tau[0], tau[1], tau[2],
            x[0], x[1], xo[0], xo[1], PHASE_CODE[out.phase],
            -1 if out.target is None else out.target, out.V, 1.0 if self.grip else 0.0,
            int(self.sup.mode), age * 1e3))


__all__ = ["ControlLoop", "Decision"]
