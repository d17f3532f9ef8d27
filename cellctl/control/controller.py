"""TwoLevelController: the paper's controller as a library (docs/design.md 3.4).

One `step()` is one 1 kHz cycle: read (q, q̇, wire tips, gripper state) → eqs. (3)–(12)
→ gripper sequencing → output stage. The hot path is plain float arithmetic on
preallocated state: `out` is the same object every step, overwritten in place
(take `out.copy()` to keep one).

Derivatives the paper's terms do not give in closed form are filtered:
- ẋ_i, the wire velocities, when the caller does not pass them (`wires_vel_px`):
  a first-order filtered difference with time constant `wire_vel_filter_s`.
- ẍ_o, needed by q̈_r: the filtered difference of the analytic ẋ_o
  (`accel_filter_s`), clamped to `xo_accel_max_px_s2`, and reset when a gate
  switches (a switch is a step in x_o, not a derivative).
"""

from __future__ import annotations

import math

import numpy as np

from cellctl.config import CellConfig, Recipe
from cellctl.control.composite import FREE, HOLD, SKIP, CompositeState, evaluate
from cellctl.control.gains import resolve_gains
from cellctl.control.grip import GripSequencer
from cellctl.control.phases import Decision, Phase
from cellctl.control.sliding import SlidingGains, sliding_torque
from cellctl.model.visual_robot import VisualRobot


class ControlOutput:
    """One step's result, as public named fields.

    The hot path stores plain floats and tuples (`tau_nm`, `x_px`, ...); the array
    attributes of docs/design.md 3.4 (`tau`, `x`, `x_o`, `xd_o`, `w`, `a`, `s`) are built
    as fresh numpy arrays when read. The object itself is reused by the next step:
    `copy()` keeps a snapshot."""

    __slots__ = ("_sliding", "a_values", "event", "fault", "grip", "phase", "target",
                 "tau_nm", "w_values", "x_px", "xd_px_s", "xdo_px_s", "xo_px")

    def __init__(self, n: int, n_wires: int):
        self.tau_nm: tuple[float, ...] = (0.0,) * n   # limited, per axis (N·m, N·m, N)
        self._sliding = (0.0,) * 7   # sliding_torque's result: τ of eq. (10), s, V
        self.x_px = self.xo_px = (0.0, 0.0)           # gripper image point, eq. (8)
        self.xd_px_s = self.xdo_px_s = (0.0, 0.0)     # their velocities
        self.w_values = [0.0] * n_wires                # eq. (4) after the grip gate
        self.a_values = [1.0] * n_wires                # eq. (7) after the hold gate
        self.grip = False
        self.target: int | None = None
        self.phase = Phase.WAIT
        self.event: tuple | None = None    # (Decision, wire index | None) made this step
        self.fault: str | None = None      # latched until reset()

    tau_cmd_nm = property(lambda self: self._sliding[:3], doc="eq. (10) before limiting")
    s_rad_s = property(lambda self: self._sliding[3:6], doc="eq. (9)")
    V = property(lambda self: self._sliding[6], doc="eq. (12)")
    saturated = property(lambda self: self.tau_nm != self._sliding[:3],
                         doc="some axis was clipped by the output stage this step")
    tau = property(lambda self: np.array(self.tau_nm), doc="(n,) N·m / N, limited")
    s = property(lambda self: np.array(self._sliding[3:6]), doc="(n,) eq. (9)")
    x = property(lambda self: np.array(self.x_px), doc="(2,) px, gripper image point")
    xd = property(lambda self: np.array(self.xd_px_s), doc="(2,) px/s, gripper velocity")
    x_o = property(lambda self: np.array(self.xo_px), doc="(2,) px, eq. (8)")
    xd_o = property(lambda self: np.array(self.xdo_px_s), doc="(2,) px/s")
    w = property(lambda self: np.array(self.w_values), doc="(N,) eq. (4) after the grip gate")
    a = property(lambda self: np.array(self.a_values), doc="(N,) eq. (7) after the hold gate")

    @property
    def tau_tuple(self) -> tuple:
        """τ as floats (the name the first drivers used; `tau_nm` is the same)."""
        return self.tau_nm

    def copy(self) -> ControlOutput:
        c = ControlOutput(len(self.tau_nm), len(self.w_values))
        for k in self.__slots__:
            setattr(c, k, getattr(self, k))
        c.w_values, c.a_values = list(self.w_values), list(self.a_values)
        return c

    def __repr__(self) -> str:
        return (f"ControlOutput(phase={self.phase.value}, target={self.target}, "
                f"grip={self.grip}, tau={self.tau_nm}, x={self.x_px}, x_o={self.xo_px}, "
                f"V={self.V:.4g}, fault={self.fault})")


def _image_handedness(camera, z_m: float) -> float:
    """+1 when a turn about the vertical turns the image the same way (u, v), −1 when
    the camera shows the table mirrored."""
    c = camera.backproject(camera.cx, camera.cy, z_m)
    o, ex, ey = camera.project(np.array([c, c + [1e-3, 0.0, 0.0], c + [0.0, 1e-3, 0.0]]))
    a, b = ex - o, ey - o
    return 1.0 if a[0] * b[1] - a[1] * b[0] >= 0.0 else -1.0


def _three(v) -> list:
    """Three floats from an array, a list or a tuple (a driver's state is a list)."""
    tv = type(v)
    if tv is list and len(v) == 3:
        return v
    if tv is np.ndarray:
        return v.tolist()
    return _floats(v, 3)


def _floats(v, n: int) -> list:
    vals = v.tolist() if isinstance(v, np.ndarray) else [float(e) for e in v]
    if len(vals) != n:
        raise ValueError(f"expected {n} values, got {len(vals)}")
    return vals


class TwoLevelController:
    def __init__(self, robot: VisualRobot, gains: SlidingGains, recipe: Recipe,
                 home_px, cfg: CellConfig):
        cc = cfg.controller
        self.robot = robot
        self.gains = gains
        self.recipe = recipe
        self.wires = recipe.colors
        self.n_wires = len(self.wires)
        self.grooves_px = np.array([w.groove_px for w in recipe.wires], dtype=float)
        self.home_px = np.array(home_px, dtype=float)
        self._grooves = [tuple(g) for g in self.grooves_px.tolist()]
        self._home = (float(self.home_px[0]), float(self.home_px[1]))
        self._dI, self._kI = cc.delta_I_px, cc.kappa_I
        self._dII, self._kII = cc.delta_II_px, cc.kappa_II
        self._tau_max = tuple(float(v) for v in robot.tau_max)
        self._tau_vel = cc.wire_vel_filter_s
        self._tau_acc = cc.accel_filter_s
        self._acc_max = cc.xo_accel_max_px_s2
        self._tau_off = cc.grasp_offset_filter_s
        # the jaws close this far behind the tip, along the wire (px on the wire plane)
        self._behind_px = cc.grip.grasp_behind_m * robot.camera.px_per_m(cc.z_work_m)
        self._image_turn = _image_handedness(robot.camera, cc.z_work_m)
        v_ff = gains.v_max if cc.feedforward_max_px_s is None else cc.feedforward_max_px_s
        self._vff2 = v_ff * v_ff
        self._targets = list(self._grooves)
        # another wire this near a groove occupies it (the groove's mouth, κ_II·δ_II)
        self._block_r2 = (cc.kappa_II * cc.delta_II_px) ** 2
        self._unblock_r2 = 2.25 * self._block_r2
        self._dt_nominal = 1.0 / cfg.loop.rate_hz
        self.seq = GripSequencer(self.n_wires, cc.grip)
        self._kinematics = robot.image_kinematics   # bound once: the hot path's kernel
        self._arm = robot.arm
        self._st = CompositeState(self.n_wires)
        n = robot.n
        self.out = ControlOutput(n, self.n_wires)
        self.reset()

    @classmethod
    def from_config(cls, cfg: CellConfig, recipe: Recipe | str | None = None
                    ) -> TwoLevelController:
        if not isinstance(recipe, Recipe):
            recipe = cfg.load_recipe(recipe)
        return cls(VisualRobot.from_config(cfg), resolve_gains(cfg.controller), recipe,
                   cfg.controller.home_px, cfg)

    @property
    def carried_wire(self) -> int | None:
        """The wire the gripper holds and moves (manipulation or release), else None."""
        seq = self.seq
        ph = seq.phase
        return seq.held if ph is Phase.MANIPULATE or ph is Phase.RELEASE else None

    @property
    def held_wire(self) -> int | None:
        """The wire the jaws were closed on (closing, manipulating, releasing), else None."""
        return self.seq.held

    @property
    def seated(self) -> list[bool]:
        """Per wire: released at its groove and not seen to escape since."""
        return list(self.seq.seated)

    def call_out(self, i: int) -> None:
        """Take seated wire i for out of its groove from the next step on, as an escape
        seen (the service's verdict at home: the vision doubted it for too long)."""
        self.seq.call_out(i)

    @property
    def lost_track(self) -> list[bool]:
        """Per wire: left where only the vision can say where it lies — called out of its
        groove (call_out), or let go on its way there to realign another — until it is
        grasped or seated again. The vision then follows its sightings, sure or not
        (cellctl.vision.pipeline.SteadySightings)."""
        return list(self.seq.lost_track)

    @property
    def wires_known(self) -> list[bool]:
        """Per wire: seen at least once since reset() (its last position holds)."""
        return list(self._known)

    def reset(self) -> None:
        """Start a new cable: forget wires, release, clear a latched fault."""
        n = self.n_wires
        self._wire_pos = [list(self._home) for _ in range(n)]
        self._wire_vel = [[0.0, 0.0] for _ in range(n)]
        self._wire_dir = [[math.nan, math.nan] for _ in range(n)]
        self._approach = [list(self._home) for _ in range(n)]
        self._behind = [False] * n    # per wire: grasped behind its tip (else at it)
        self._known = [False] * n
        self._seen = [False] * n     # a position given this step (not NaN)
        self._seen_version = 0       # bumped when any of those changes
        self._gk_seen = -1
        self._t_prev: float | None = None
        self._xdo_prev = [0.0, 0.0]
        self._xddo = [0.0, 0.0]
        self._acc_dt, self._acc_k = -1.0, 0.0
        self._vel_dt, self._vel_k = -1.0, 0.0
        self._fault: str | None = None
        self._switches_seen = -1
        self._grasp_off = [0.0, 0.0]
        self._grasp_off0 = (0.0, 0.0)
        self._heading0 = 0.0
        self._manip_seen = False
        self._blocked = [False] * n
        self._any_blocked = False
        self._frozen = False
        self._freeze_at = (0.0, 0.0)
        self._pushing = False        # the last tick's torque was clipped on some axis
        self._block_tick = 0
        self._block_target: int | None = -1
        self._block_version = 0
        self._a_gate = [FREE] * n
        self._gk_switches = self._gk_blocks = -1
        self.seq.reset()

    # ---- one 1 kHz cycle ----------------------------------------------------------
    def step(self, t: float, q, qd, wires_px, gripper_closed: bool,
             wires_vel_px=None, wires_dir=None) -> ControlOutput:
        """One cycle, in named stages: the state in → eq. (1) → the wires and where to
        grasp them → the grasp offset → groove blocking and the a-gates → eqs. (3)–(8)
        → hold still → feed-forward limit → the gripper sequencer → ẍ_o →
        eqs. (9)–(12) → the output stage.

        `wires_dir`: (N, 2) unit vectors along each wire towards its tip, as measured
        (NaN rows: not measured, the last holds); with grip.grasp_behind_m > 0 the
        jaws close that far behind the tip along it. None: every wire is grasped at
        its tip."""
        out = self.out
        dt = self._dt_nominal if self._t_prev is None else t - self._t_prev
        if not dt > 0.0:
            dt = self._dt_nominal
        self._t_prev = t
        q0, q1, q2 = _three(q)
        qd0, qd1, qd2 = _three(qd)
        chk = q0 + q1 + q2 + qd0 + qd1 + qd2
        if chk - chk != 0.0 and self._fault is None:  # NaN or ±Inf somewhere
            self._fault = "nonfinite_state"
        if self._fault is not None:
            return self._faulted(out, t)

        u, v, J, Jd, ud, vd = self._kinematics(q0, q1, q2, qd0, qd1, qd2)   # eq. (1)
        self._update_wires(dt, wires_px, wires_vel_px)
        approach = self._wire_pos
        if self._behind_px > 0.0 and wires_dir is not None:
            approach = self._update_approach(wires_dir)
        seq = self.seq
        held = seq.held
        if held is not None or self._manip_seen:
            targets, hidx, hox, hoy = self._grasp_offset(dt, held, u, v, ud, vd, q0 + q1)
        else:
            targets, hidx, hox, hoy = self._grooves, -1, 0.0, 0.0
        self._gates(held)
        st = self._st
        evaluate(st, u, v, ud, vd, self._wire_pos, self._wire_vel, targets, self._home,
                 seq.grip_ok, self._a_gate, self._dI, self._kI, self._dII, self._kII,
                 hidx, hox, hoy, approach)                                # eqs. (3)–(8)
        if held is not None:
            targets[held] = self._grooves[held]
            self._hold_still(held, u, v)
        elif self._frozen:
            self._hold_still(held, u, v)
        xdo0, xdo1 = self._limit_feedforward()
        target = st.target
        hx, hy = u - self._home[0], v - self._home[1]
        event = seq.update(t, u, v, math.sqrt(ud * ud + vd * vd), target, self._wire_pos,
                           self._grooves, self._known, st, gripper_closed,
                           hx * hx + hy * hy, approach, self._pushing)
        self._filter_xo_accel(dt, xdo0, xdo1)
        if seq.fault is not None:
            self._fault = seq.fault
            return self._faulted(out, t)
        r = sliding_torque(self.gains, self._arm, q1, q2, qd0, qd1, qd2, u, v, J, Jd, ud, vd,
                           st.x_o, st.xd_o, self._xddo)                   # eqs. (9)–(12)
        tau = self._limit_torque(r)
        if tau is None:
            self._fault = "nonfinite_torque"
            return self._faulted(out, t)
        # an axis at its limit this tick: the sequencer's stall check sees it next tick
        self._pushing = tau[0] != r[0] or tau[1] != r[1] or tau[2] != r[2]
        out.tau_nm = tau
        out._sliding = r
        out.grip = seq.grip
        out.x_px = (u, v)
        out.xd_px_s = (ud, vd)
        out.xo_px = (st.x_o[0], st.x_o[1])
        out.xdo_px_s = (xdo0, xdo1)
        out.w_values = st.w
        out.a_values = st.a
        out.target = target
        out.phase = seq.phase
        out.event = event
        out.fault = None
        return out

    # ---- the stages of step() --------------------------------------------------------
    # A wire is grasped behind its tip only when its end points towards its groove
    # (within ~55°, with hysteresis): held behind the tip, the end keeps its heading in
    # the jaws, so an end pointing away would have to be carried past the groove by
    # its own length, beyond where the wire reaches. Pointing elsewhere, it is grasped
    # at the tip and pivots in the jaws to follow.
    BEHIND_ON_COS, BEHIND_OFF_COS = 0.6, 0.4

    def _update_approach(self, wires_dir) -> list:
        """Where each wire is to be grasped: `grasp_behind_m` behind its tip along its
        measured direction (the last one measured holds) when its end points towards
        its groove; at the tip otherwise, or when no direction was ever measured."""
        rows = wires_dir.tolist() if type(wires_dir) is np.ndarray else wires_dir
        d_px = self._behind_px
        behind = self._behind
        for i, (tip, last, ap) in enumerate(zip(self._wire_pos, self._wire_dir,
                                                self._approach, strict=True)):
            ux, uy = rows[i]
            c = ux + uy
            if c - c == 0.0:
                last[0], last[1] = ux, uy
            ux, uy = last
            c = ux + uy
            if c - c != 0.0:
                ap[0], ap[1] = tip
                continue
            gx, gy = self._grooves[i]
            dx, dy = gx - tip[0], gy - tip[1]
            dist = math.sqrt(dx * dx + dy * dy)
            if dist > 0.0:
                cos = (ux * dx + uy * dy) / dist
                behind[i] = cos > (self.BEHIND_OFF_COS if behind[i] else self.BEHIND_ON_COS)
            if behind[i]:
                ap[0], ap[1] = tip[0] - d_px * ux, tip[1] - d_px * uy
            else:
                ap[0], ap[1] = tip
        return self._approach

    def _grasp_offset(self, dt: float, held: int | None, u: float, v: float, ud: float,
                      vd: float, heading_rad: float) -> tuple[list, int, float, float]:
        """The held wire's offset from the tool point; returns the targets of eq. (5)
        (the held wire's groove shifted by the offset) and eq. (3)'s grasp point.

        Paper Sec. IV: "an offsetted desired position". The jaws hold the wire a few px
        from the tool point: the gripper is aimed so that the *wire* lands on x_di, at
        x_di + (x − x_i) filtered over `grasp_offset_filter_s`; eq. (3) is evaluated at
        the grasp point, the tool point less the offset frozen when manipulation began,
        turned with the jaws: on a SCARA the gripper turns with the arm (shoulder +
        elbow, `heading_rad`), and a wire held behind its tip turns its tip with it."""
        seq = self.seq
        manip = held is not None and seq.grip_ok[held]
        if manip is not self._manip_seen:
            self._manip_seen = manip
            if manip:
                wp = self._wire_pos[held]
                self._grasp_off0 = (u - wp[0], v - wp[1])
                self._grasp_off[0], self._grasp_off[1] = self._grasp_off0
                self._heading0 = heading_rad
                if self._behind_px > 0.0:
                    self.seq.reach_px = math.hypot(*self._grasp_off0) + self._dI
        if not manip:
            return self._grooves, -1, 0.0, 0.0
        off = self._grasp_off
        wp = self._wire_pos[held]
        if not self._seen[held]:
            # The wire in shut jaws, not seen (under another wire, say): it goes where
            # the jaws go. Held where last seen, it would fall behind the moving gripper
            # and read as slipped out; slipping is seen, not assumed.
            wv = self._wire_vel[held]
            wp[0], wp[1] = u - off[0], v - off[1]
            wv[0], wv[1] = ud, vd
        k = dt / (self._tau_off + dt)
        off[0] += k * (u - wp[0] - off[0])
        off[1] += k * (v - wp[1] - off[1])
        gx, gy = self._grooves[held]
        targets = self._targets
        targets[held] = (gx + off[0], gy + off[1])
        if self._behind_px > 0.0:
            # Held behind its tip, the end swings and lags the jaws: eq. (3) at the
            # offset as measured (filtered), and the sequencer calls the wire lost
            # only when its tip is farther from the jaws than the wire between them.
            return targets, held, off[0], off[1]
        hox, hoy = self._grasp_off0
        turn = self._image_turn * (heading_rad - self._heading0)
        if turn != 0.0:
            c, sn = math.cos(turn), math.sin(turn)
            hox, hoy = c * hox - sn * hoy, sn * hox + c * hoy
        return targets, held, hox, hoy

    def _gates(self, held: int | None) -> None:
        """Groove blocking and the a-gates of eq. (8). Grooves are blocked and cleared
        on the camera's time scale: a look every 8 steps, and at once when eq. (8)'s
        target changes; the gates are recomposed only when an input to them changed."""
        tgt = self._st.target
        self._block_tick += 1
        if self._block_tick >= 8 or tgt != self._block_target:
            self._block_tick = 0
            self._block_target = tgt
            self._update_blocked(tgt, held)
        seq = self.seq
        if (seq.switches != self._gk_switches or self._block_version != self._gk_blocks
                or self._seen_version != self._gk_seen):
            self._gk_switches, self._gk_blocks = seq.switches, self._block_version
            self._gk_seen = self._seen_version
            self._compose_gates()

    def _hold_still(self, held: int | None, u: float, v: float) -> None:
        """x_o frozen where the gripper is, while a held wire must not move.

        Eq. (8) prefers another wire while one is in the jaws: hold still while the
        sequencer decides to let go, so the held wire is dropped here rather than
        dragged on towards the new target (across other grooves). And while the valve
        closes, stay on the tip the gripper closed on: a jump of the measured tip (the
        gripper's silhouette creeping over it) must not move it."""
        st = self._st
        freeze = False
        if held is not None:
            phase = self.seq.phase
            freeze = phase is Phase.CLOSE or (st.target != held and phase is Phase.MANIPULATE)
            if freeze:
                st.x_o[0], st.x_o[1] = self._freeze_at if self._frozen else (u, v)
                st.xd_o[0] = st.xd_o[1] = 0.0
                if not self._frozen:
                    self._freeze_at = (u, v)
        if freeze is not self._frozen:
            self._frozen = freeze
            self._switches_seen = -1   # restart the ẍ_o filter

    def _limit_feedforward(self) -> tuple[float, float]:
        """|ẋ_o| limited like sat(αΔx): inside a weight's transition band
        ẇ_i(x_di − x_i) of eq. (5) reaches 10⁴ px/s when the tip lags the gripper."""
        xd_o = self._st.xd_o
        xdo0, xdo1 = xd_o
        nff = xdo0 * xdo0 + xdo1 * xdo1
        if nff > self._vff2:
            f = math.sqrt(self._vff2 / nff)
            xdo0 *= f
            xdo1 *= f
            xd_o[0], xd_o[1] = xdo0, xdo1
        return xdo0, xdo1

    def _filter_xo_accel(self, dt: float, xdo0: float, xdo1: float) -> None:
        """ẍ_o for q̈_r: the filtered difference of the analytic ẋ_o, clamped, and
        restarted when a gate switches (a switch is a step in x_o, not a derivative)."""
        acc, prev = self._xddo, self._xdo_prev
        if self.seq.switches != self._switches_seen:
            self._switches_seen = self.seq.switches
            acc[0] = acc[1] = 0.0
        else:
            if dt != self._acc_dt:
                self._acc_dt, self._acc_k = dt, dt / (self._tau_acc + dt)
            k = self._acc_k
            am = self._acc_max
            f0 = acc[0] + k * ((xdo0 - prev[0]) / dt - acc[0])
            f1 = acc[1] + k * ((xdo1 - prev[1]) / dt - acc[1])
            acc[0] = am if f0 > am else (-am if f0 < -am else f0)
            acc[1] = am if f1 > am else (-am if f1 < -am else f1)
        prev[0], prev[1] = xdo0, xdo1

    def _limit_torque(self, r: tuple) -> tuple[float, float, float] | None:
        """The output stage: None for a non-finite torque (the caller latches the
        fault); otherwise each axis clipped to ±tau_max on its own, as a drive does."""
        t0_, t1_, t2_ = r[0], r[1], r[2]
        chk = t0_ + t1_ + t2_
        if chk - chk != 0.0:
            return None
        m0, m1, m2 = self._tau_max
        return ((m0 if t0_ > m0 else (-m0 if t0_ < -m0 else t0_)),
                (m1 if t1_ > m1 else (-m1 if t1_ < -m1 else t1_)),
                (m2 if t2_ > m2 else (-m2 if t2_ < -m2 else t2_)))

    def _compose_gates(self) -> None:
        """One a-gate per wire from the sequencer's hold/defer and the blocked marks.

        A wire not seen this step is taken to be in its groove (SKIP) when it is seated,
        or when it was last seen inside eq. (7)'s region around its groove (a_i < 1).
        That last sighting may have been a misreading near other wires or the gripper,
        and a position that stopped inside the region would hold x_o between that wire
        and home for ever. When the wire is seen again, eq. (7) acts on it.

        A wire the seat check found off its groove while eq. (7) still calls it
        aligned (`off_groove`) counts as not aligned (HOLD: a_i = 1) until it is seated
        again: else home is reached with it out (a_i = 0), or x_o stays between it and
        home for ever (0 < a_i < ½: unseen cable 50169 parked 25 px short of home for
        17 s, Green's end read 23 px from its groove). A wire let go short of its
        groove that strayed out of eq. (7)'s region (`strayed`, cellctl.control.grip)
        is not aligned either, unless its groove is blocked or it is deferred."""
        seq, g, seen = self.seq, self._a_gate, self._seen
        dII2 = self._dII * self._dII
        for i in range(self.n_wires):
            unseen_home = not seen[i] and (seq.seated[i] or self._near_groove(i, dII2))
            if seq.hold[i] or seq.off_groove[i]:
                g[i] = HOLD
            elif self._blocked[i] or seq.defer[i]:
                g[i] = SKIP
            elif seq.strayed[i]:
                g[i] = HOLD
            elif unseen_home:
                g[i] = SKIP
            else:
                g[i] = FREE

    def _near_groove(self, i: int, r2: float) -> bool:
        (px, py), (gx, gy) = self._wire_pos[i], self._grooves[i]
        return (px - gx) ** 2 + (py - gy) ** 2 < r2

    def _update_blocked(self, target: int | None, held: int | None) -> None:
        """Mark the target's groove blocked when another wire lies in it (and clear
        marks whose groove has come free). Only the target and marked wires are looked
        at, so a step costs O(N) distance checks, not O(N²). A mark is set within
        κ_II·δ_II by a wire that is not held (a held one is passing through on its way
        to its own groove), and cleared only when every other wire, held or not, is
        beyond 1.5 times that — so the blocker carried away clears it, and noise at the
        edge cannot make it flicker."""
        blocked, wires, grooves = self._blocked, self._wire_pos, self._grooves
        cand = [i for i in range(self.n_wires) if blocked[i]] if self._any_blocked else []
        if target is not None and target != held and not blocked[target]:
            cand.append(target)
        any_b = False
        for i in cand:
            gx, gy = grooves[i]
            was = blocked[i]
            r2 = self._unblock_r2 if was else self._block_r2
            occupied = False
            for j, (wx, wy) in enumerate(wires):
                if j != i and (was or j != held) and self._known[j]:
                    dx, dy = wx - gx, wy - gy
                    if dx * dx + dy * dy <= r2:
                        occupied = True
                        break
            if blocked[i] != occupied:
                blocked[i] = occupied
                self._block_version += 1
            any_b = any_b or occupied
        self._any_blocked = any_b or (self._any_blocked and any(blocked))

    def _faulted(self, out: ControlOutput, t: float) -> ControlOutput:
        first = out.phase is not Phase.FAULT
        out.tau_nm = (0.0,) * self.robot.n
        out._sliding = (0.0,) * 7
        out.grip = self.seq.grip  # a fault does not drop a held wire; the supervisor decides
        out.phase = Phase.FAULT
        out.fault = self._fault
        out.event = (Decision.FAULT, None) if first else None
        return out

    def _update_wires(self, dt: float, wires_px, wires_vel_px) -> None:
        """Wire positions (NaN row: not seen, the last position holds) and velocities:
        the estimator's when given, else a filtered difference of the positions."""
        rows = wires_px.tolist() if type(wires_px) is np.ndarray else wires_px
        if len(rows) != self.n_wires:
            raise ValueError(f"wires_px has {len(rows)} rows, the recipe {self.n_wires} wires")
        known, seen = self._known, self._seen
        pos_all, vel_all = self._wire_pos, self._wire_vel
        if dt != self._vel_dt:
            self._vel_dt, self._vel_k = dt, dt / (self._tau_vel + dt)
        k = self._vel_k
        vels = None
        if wires_vel_px is not None:
            vels = wires_vel_px.tolist() if type(wires_vel_px) is np.ndarray else wires_vel_px
        idt = 1.0 / dt
        for i in range(self.n_wires):
            px, py = rows[i]
            vel = vel_all[i]
            c = px + py
            if c - c != 0.0:              # not seen this frame: its velocity decays
                if seen[i]:
                    seen[i] = False
                    self._seen_version += 1
                vel[0] -= k * vel[0]
                vel[1] -= k * vel[1]
                continue
            if not seen[i]:
                seen[i] = True
                self._seen_version += 1
            pos = pos_all[i]
            if vels is not None:          # the estimator's velocity, when it has one
                vx, vy = vels[i]
                c = vx + vy
                if c - c == 0.0:
                    vel[0], vel[1] = vx, vy
            elif known[i]:
                vel[0] += k * ((px - pos[0]) * idt - vel[0])
                vel[1] += k * ((py - pos[1]) * idt - vel[1])
            known[i] = True
            pos[0], pos[1] = px, py
