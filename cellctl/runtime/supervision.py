"""Supervision inside the control loop: what stops the cell, and how it stops.

Checked every tick, in this order: the drives' named fault flags and a non-finite
state (`JointState`), joint ranges and measured torques, the loop's own deadline
misses in a row, and the camera's freshness. A fault starts a controlled stop: the
torque of the last good tick is ramped to zero over `loop.stop_ramp_s`, then the
drives are disabled; the gripper is left as it is (a held wire is not dropped).
Recovery is an explicit reset, never automatic.

Stale vision (no new frame for `loop.vision_stale_frames` frame periods) is not a
fault at first: the arm holds its position and no new grasp starts; a camera that
stays silent for `loop.vision_lost_s` is the fault `vision_lost`.

This is not a safety function. The cell's emergency stop is hardwired (STO on the
drives); the software here requests and reports stops.
"""

from __future__ import annotations

import enum
import math

from cellctl.config import CellConfig
from cellctl.model.scara import ScaraArm
from cellctl.runtime.faults import Fault
from drivers.base import JointState, MotionFault

_FLAG_FAULTS: tuple[tuple[MotionFault, str], ...] = (
    (MotionFault.DRIVE_FAULT, "drive_fault"),
    (MotionFault.HEARTBEAT_LOST, "heartbeat_lost"),
    (MotionFault.BUS_ERROR, "bus_error"),
    # before state_stale: a drive whose frames are all of the wrong length is stale too
    (MotionFault.BAD_FRAME, "bad_frame"),
    (MotionFault.STATE_STALE, "state_stale"),
    (MotionFault.JOINT_LIMIT, "joint_limit"),
    (MotionFault.FOLLOWING_ERROR, "following_error"),
    (MotionFault.EMERGENCY, "emergency"),
    (MotionFault.DISABLED, "drive_disabled"),
)


class Mode(enum.IntEnum):
    """The loop's mode, as published (its value is the code in shared memory)."""

    IDLE = 0        # no cable in work: hold position
    RUNNING = 1     # the controller has the arm
    HOLD = 2        # vision stale: hold position, start nothing new
    STOPPING = 3    # controlled stop: torque ramping to zero
    STOPPED = 4     # drives disabled after a stop or fault; reset to leave


class VisionHealth(enum.IntEnum):
    FRESH = 0
    STALE = 1
    LOST = 2


class Supervisor:
    def __init__(self, cfg: CellConfig, arm: ScaraArm):
        lc = cfg.loop
        self.arm = arm
        self.tau_max = tuple(float(v) for v in cfg.robot.tau_max)
        self.limits = [tuple(r) for r in cfg.robot.joint_limits]
        self.max_missed = lc.max_missed_in_row
        self.max_stall_s = lc.max_stall_s
        self.period_s = 1.0 / lc.rate_hz
        self.ramp_s = lc.stop_ramp_s
        self.stale_s = lc.vision_stale_frames / cfg.camera.fps
        self.lost_s = lc.vision_lost_s
        self.kp = tuple(lc.hold_kp)
        self.kd = tuple(lc.hold_kd)
        self.torque_margin = lc.torque_limit_margin
        self._tau_trip = tuple(self.torque_margin * v for v in self.tau_max)
        self.mode = Mode.IDLE
        self.fault: Fault | None = None
        self.missed_in_row = 0
        self.q_hold = (0.0, 0.0, 0.0)
        self._ramp_from = (0.0, 0.0, 0.0)
        self._t_stop = 0.0

    # ---- checks ----------------------------------------------------------------
    def check_state(self, t: float, js: JointState) -> Fault | None:
        if js.faults:
            for flag, name in _FLAG_FAULTS:
                if js.faults & flag:
                    return Fault(name, t, detail=f"drive flags {js.faults!r}")
        q0, q1, q2 = js.q
        qd0, qd1, qd2 = js.qd
        c = q0 + q1 + q2 + qd0 + qd1 + qd2
        if c - c != 0.0:
            return Fault("nonfinite_state", t, detail=f"q={js.q} qd={js.qd}")
        (l0, h0), (l1, h1), (l2, h2) = self.limits
        t0, t1, t2 = js.tau_nm
        m0, m1, m2 = self._tau_trip
        if (l0 <= q0 <= h0 and l1 <= q1 <= h1 and l2 <= q2 <= h2
                and -m0 <= t0 <= m0 and -m1 <= t1 <= m1 and -m2 <= t2 <= m2):
            return None
        return self._limit_fault(t, js)

    def _limit_fault(self, t: float, js: JointState) -> Fault:
        for j, (lo, hi) in enumerate(self.limits):
            if not lo <= js.q[j] <= hi:
                return Fault("joint_limit", t, j, f"q{j}={js.q[j]:.4f} outside [{lo}, {hi}]")
        j = next(j for j in range(3) if abs(js.tau_nm[j]) > self._tau_trip[j])
        return Fault("torque_limit", t, j, f"tau{j}={js.tau_nm[j]:.3f} beyond "
                     f"{self.torque_margin:g} x {self.tau_max[j]}")

    def check_deadline(self, t: float, late_s: float) -> Fault | None:
        """A tick that starts more than a period late missed its deadline; N such
        ticks in a row are a fault, and so is one stall longer than `max_stall_s`.

        A stall counts once: the deadline clock re-anchors after it (rt.Deadlines).
        Counting each period of a stall as a miss would fault this development VM
        about once a second (its hypervisor stalls a vCPU for 20–100 ms; the C loop
        of `cellctl bench loop` sees the same); a real cell sets `max_stall_s` to
        what its drives tolerate."""
        if late_s > self.period_s:
            self.missed_in_row += 1
            if self.missed_in_row >= self.max_missed:
                return Fault("deadline_miss", t, detail=f"{self.missed_in_row} in a row")
            if late_s > self.max_stall_s:
                return Fault("deadline_miss", t, detail=f"one tick {late_s * 1e3:.0f} ms late")
        else:
            self.missed_in_row = 0
        return None

    def vision(self, t: float, t_last_frame: float) -> VisionHealth:
        age = t - t_last_frame
        if age > self.lost_s:
            return VisionHealth.LOST
        if age > self.stale_s:
            return VisionHealth.STALE
        return VisionHealth.FRESH

    # ---- torques that are not the controller's ------------------------------------
    def hold_torque(self, q, qd) -> tuple[float, float, float]:
        """Joint-space PD on the held position, gravity compensated, within tau_max."""
        g = self.arm.gravity(q)
        h, kp, kd, m = self.q_hold, self.kp, self.kd, self.tau_max
        tau = [float(g[j]) + kp[j] * (h[j] - q[j]) - kd[j] * qd[j] for j in range(3)]
        return tuple(max(-m[j], min(m[j], tau[j])) for j in range(3))

    def hold_here(self, q) -> None:
        self.q_hold = (float(q[0]), float(q[1]), float(q[2]))

    # ---- controlled stop --------------------------------------------------------
    def begin_stop(self, fault: Fault, t: float, tau_now) -> None:
        """Start the ramp from the last torque applied (a fault's own torque may be
        the bad value: the caller passes the last good one)."""
        if self.mode in (Mode.STOPPING, Mode.STOPPED):
            return
        self.fault = fault
        self.mode = Mode.STOPPING
        self._t_stop = t
        self._ramp_from = tuple(v if math.isfinite(v) else 0.0 for v in tau_now)

    def ramp(self, t: float) -> tuple[tuple[float, float, float], bool]:
        """The stop ramp's torque now, and whether it has reached zero."""
        f = 1.0 - (t - self._t_stop) / self.ramp_s if self.ramp_s > 0 else 0.0
        if f <= 0.0:
            return (0.0, 0.0, 0.0), True
        a = self._ramp_from
        return (a[0] * f, a[1] * f, a[2] * f), False

    def reset(self) -> None:
        self.fault = None
        self.missed_in_row = 0
        self.mode = Mode.IDLE
