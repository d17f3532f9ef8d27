"""The simulated cell: MuJoCo physics of the arm and wires, gripper, grooves, hands.

One `step()` advances the world by one physics timestep with the torque and
gripper command last written. Ground truth (tips, events) is kept for the runner
and the camera; the controller only ever sees what a camera and encoders give.

A wire's tip is tied to the gripper, to a groove or to an operator's hand by a
MuJoCo connect constraint (see sim_backend.mjcf); each step the planar part of
the constraint force is compared with the clamp's holding force and the groove's
retention force: beyond them the wire slips out of the gripper or escapes the groove.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import mujoco
import numpy as np

from cellctl.config import CellConfig, Recipe
from cellctl.model.camera import PinholeCamera
from cellctl.model.scara import ScaraArm
from sim_backend.disturbances import Hand
from sim_backend.gripper import Jaw, SolenoidGripper
from sim_backend.grooves import GrooveFixture
from sim_backend.layout import CellLayout
from sim_backend.mjcf import build_mjcf, initial_wire_qpos, true_arm_params

# an int: comparing a numpy integer with MuJoCo's enum costs ~4 µs, with an int 0.15 µs
EQUALITY = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)
_log = logging.getLogger("cellctl.sim")


def _mujoco_warning(message: str) -> None:
    """MuJoCo's warnings into the log, not into MUJOCO_LOG.TXT in the working folder."""
    _log.warning("MuJoCo: %s", message)


mujoco.set_mju_user_warning(_mujoco_warning)


@dataclass(frozen=True)
class WorldEvent:
    t: float
    kind: str          # grasped | released | seated | lost_grip | escaped | misseated
    wire: int


@dataclass(frozen=True)
class Release:
    """A wire let go by the jaws: where its true tip was against its own groove, and
    the groove that caught it (None: it lies loose, outside every groove's reach)."""

    t: float
    wire: int
    error_m: float               # true tip to its own groove's centre, on the plane
    groove: int | None


class SimWorld:
    def __init__(self, cfg: CellConfig, recipe: Recipe, layout: CellLayout, seed: int = 0):
        self.cfg = cfg
        self.recipe = recipe
        self.layout = layout
        self.n_wires = len(recipe.wires)
        rng = np.random.default_rng([seed, 0x5EED])
        self.arm_params = true_arm_params(cfg, rng)
        self.xml = build_mjcf(cfg, layout, self.arm_params)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.dt = self.model.opt.timestep
        self.camera = PinholeCamera.from_config(cfg.camera)
        self.gripper = SolenoidGripper(cfg.sim.gripper)
        self.grooves = GrooveFixture(cfg.sim.groove, layout.grooves_xy)
        m = self.model
        n = self.n_wires
        self._tool = m.site("tool").id
        self._quill = m.body("quill").id
        self._tip_sites = np.array([m.site(f"w{i}tip").id for i in range(n)])
        segs = cfg.sim.wire.segments
        self._tip_bodies = [m.body(f"w{i}s{segs - 1}").id for i in range(n)]
        self._seg_bodies = [[m.body(f"w{i}s{k}").id for k in range(segs)] for i in range(n)]
        self._wire_qadr = [m.jnt_qposadr[m.joint(f"w{i}j0").id] for i in range(n)]
        self._eq_grip = [m.equality(f"grip{i}").id for i in range(n)]
        self._eq_pads = [(m.equality(f"pad{i}a").id, m.equality(f"pad{i}b").id)
                         for i in range(n)]
        self._eq_groove = [m.equality(f"groove{i}").id for i in range(n)]
        self._eq_hand = [m.equality(f"hand{i}").id for i in range(n)]
        # Views of MjData's fixed-size arrays, made once: every attribute access of
        # MjData builds a new numpy view (~0.5 µs), and these are read each millisecond.
        d = self.data
        self._arm_q, self._arm_qd = d.qpos[0:3], d.qvel[0:3]
        self._arm_tau, self._ctrl = d.actuator_force, d.ctrl
        self._tool_xy = d.site_xpos[self._tool, 0:2]
        self._eq_on = d.eq_active
        self.hands: list[Hand] = []
        self.reset()

    # ---- set-up ----------------------------------------------------------------
    def reset(self) -> None:
        d = self.data
        mujoco.mj_resetData(self.model, d)
        for adr, angles in zip(self._wire_qadr, initial_wire_qpos(self.layout), strict=True):
            d.qpos[adr:adr + len(angles)] = angles
        arm = ScaraArm(self.arm_params)
        home = self.layout.home_xy
        d.qpos[0:3] = arm.ik(home[0], home[1], self.cfg.controller.z_work_m)
        d.eq_active[:] = 0
        mujoco.mj_forward(self.model, d)
        self._solve_layouts: dict[bytes, tuple[int, ...]] = {}
        self._solve = _LastSolve(self._eq_on, d, self._solve_layouts)
        self.t = 0.0
        self.gripper.reset()
        self.grooves.reset()
        self.events: list[WorldEvent] = []
        self.releases: list[Release] = []
        self._tool_prev = tuple(d.site_xpos[self._tool, :2].tolist())
        self._tool_speed = 0.0
        self._listeners = []
        self._hand_on: dict[int, Hand] = {}
        # per wire: where the jaws last caught it, (segment, fraction along it)
        self.grasp_points: list[tuple[int, float] | None] = [None] * self.n_wires

    def on_event(self, fn) -> None:
        """fn(t, (kind, wire)) for every world event (used to arm disturbances)."""
        self._listeners.append(fn)

    def _event(self, kind: str, wire: int) -> None:
        self.events.append(WorldEvent(round(self.t, 4), kind, wire))
        for fn in self._listeners:
            fn(self.t, (kind, wire))

    # ---- the devices' side -------------------------------------------------------
    def arm_state(self) -> tuple[np.ndarray, np.ndarray]:
        return self.data.qpos[0:3].copy(), self.data.qvel[0:3].copy()

    def arm_lists(self) -> tuple[list[float], list[float], list[float]]:
        """(q, q̇, τ as applied after ctrlrange) of the arm's three axes, as plain lists:
        the motion driver's read, each millisecond."""
        return self._arm_q.tolist(), self._arm_qd.tolist(), self._arm_tau.tolist()

    def write_torque(self, tau) -> None:
        self._ctrl[:] = tau

    def write_gripper(self, close: bool) -> None:
        self.gripper.command(self.t, bool(close))

    @property
    def gripper_closed(self) -> bool:
        return self.gripper.sensor_closed

    # ---- ground truth -------------------------------------------------------------
    def tips_xy(self) -> np.ndarray:
        return self.data.site_xpos[self._tip_sites, :2]

    def tips_px(self) -> np.ndarray:
        return self.camera.project(self.data.site_xpos[self._tip_sites])

    def tool_px(self) -> np.ndarray:
        return self.camera.project(self.data.site_xpos[self._tool])

    def wire_points_xy(self, i: int) -> np.ndarray:
        """The centre line of wire i (joint positions and tip), world m."""
        pts = self.data.xpos[self._seg_bodies[i], :2]
        return np.vstack([pts, self.data.site_xpos[self._tip_sites[i], :2]])

    def tip_dirs_px(self) -> np.ndarray:
        """(N, 2) unit vectors along each wire's last segment towards its tip, in the
        image (the direction a detector measures at the tip)."""
        d = self.data
        ends = self.camera.project(d.site_xpos[self._tip_sites])
        roots = self.camera.project(d.xpos[self._tip_bodies])
        v = ends - roots
        return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)

    def seated(self) -> list[bool]:
        """Wire i lies in groove i."""
        return [self.grooves.groove_of.get(i) == i and self.gripper.held != i
                for i in range(self.n_wires)]

    # ---- constraints ---------------------------------------------------------------
    def _tie(self, eq: int, anchor_b2) -> None:
        """Activate a tip constraint with its body-2 anchor where the tip is now."""
        self.model.eq_data[eq, 3:6] = anchor_b2
        self.data.eq_active[eq] = 1

    def _planar_force(self, eq: int) -> float:
        """|x, y| of the force in an active connect constraint, from the last step."""
        return math.hypot(*self._planar_force_xy(eq))

    def _planar_force_xy(self, eq: int) -> tuple[float, float]:
        """(x, y) of the force in an active connect constraint (world axes), from the
        last step's solve (`_LastSolve`, read at the top of this step)."""
        return self._solve.planar_xy(eq)

    def _in_quill(self, p_world: np.ndarray) -> np.ndarray:
        d = self.data
        return d.xmat[self._quill].reshape(3, 3).T @ (p_world - d.xpos[self._quill])

    PAD_M = 0.001   # length of wire the jaws' pads hold

    def _clamp(self, i: int, segment: int, fraction: float) -> None:
        """Tie wire i to the quill where the jaws caught it: `fraction` along its
        segment `segment`. A wire caught by its very end is held at that one point
        (it pivots between the pads); caught along its length, it is held at two
        points a pad's length apart, so its heading is held too and the end beyond
        the jaws bends on the wire's own stiffness (a compliant end that swings and
        lags the jaws)."""
        seg_m = self.layout.wires[i].segment_m
        x_m = fraction * seg_m
        body = self._seg_bodies[i][segment]
        if fraction >= 1.0 and segment == len(self._seg_bodies[i]) - 1:
            self._anchor(self._eq_grip[i], body, x_m)
            return
        pad = x_m - self.PAD_M if x_m >= self.PAD_M else min(seg_m, x_m + self.PAD_M)
        a, b = self._eq_pads[i]
        self._anchor(a, body, x_m)
        self._anchor(b, body, pad)

    def _anchor(self, eq: int, body: int, x_m: float) -> None:
        """Activate connect `eq` between the point x_m along `body` and the quill."""
        m, d = self.model, self.data
        local = np.array([x_m, 0.0, 0.0])
        m.eq_obj1id[eq] = body
        m.eq_data[eq, 0:3] = local
        p_world = d.xpos[body] + d.xmat[body].reshape(3, 3) @ local
        self._tie(eq, self._in_quill(p_world))

    def _unclamp(self, i: int) -> None:
        d = self.data
        d.eq_active[self._eq_grip[i]] = 0
        a, b = self._eq_pads[i]
        d.eq_active[a] = d.eq_active[b] = 0

    def _clamp_slips(self, i: int, hold_n: float) -> bool:
        """The jaws' friction gives way: the wire pulled out (the net force beyond the
        holding force), or — held over the pads — turned between them (the couple
        beyond what friction over a pad's length resists, μN·L/4: the second point
        is let go, and the wire pivots where it is held, as an end caught at its tip)."""
        on = self._eq_on
        if on[self._eq_grip[i]]:
            return self._planar_force(self._eq_grip[i]) > hold_n
        a, b = self._eq_pads[i]
        fa = self._planar_force_xy(a)
        if not on[b]:
            return math.hypot(*fa) > hold_n
        fb = self._planar_force_xy(b)
        if math.hypot(fa[0] + fb[0], fa[1] + fb[1]) > hold_n:
            return True
        if 0.5 * math.hypot(fa[0] - fb[0], fa[1] - fb[1]) > 0.25 * hold_n:
            on[b] = 0
        return False

    # ---- one physics step ----------------------------------------------------------
    def step(self) -> None:
        d = self.data
        t = self.t
        # the last solve's constraint rows, before this step's events switch any on or off
        self._solve = _LastSolve(self._eq_on, d, self._solve_layouts)
        # plain floats: this runs every millisecond (the tips are read only when needed)
        tx, ty = self._tool_xy.tolist()
        px, py = self._tool_prev
        self._tool_speed = math.hypot(tx - px, ty - py) / self.dt
        self._tool_prev = (tx, ty)
        tool = (tx, ty)
        g = self.gripper

        change = g.advance(t)
        if change == "shut":
            catch = g.try_capture(tool, self._tool_speed,
                                  [self.wire_points_xy(k) for k in range(self.n_wires)])
            if catch is not None:
                i = g.held = catch.wire
                self.grasp_points[i] = (catch.segment, catch.fraction)
                self._clamp(i, catch.segment, catch.fraction)
                if i in self.grooves.groove_of:
                    self.grooves.release(i)
                    d.eq_active[self._eq_groove[i]] = 0
                self._event("grasped", i)
        elif g.jaw is Jaw.OPENING and g.held is not None:
            # The jaws part as soon as the valve switches: the wire is free, and pressed
            # into the groove it was brought to, if any (a groove catches only what the
            # gripper presses in, not a loose wire sweeping across the fixture).
            i, g.held = g.held, None
            self._unclamp(i)
            self._event("released", i)
            tip = self.tips_xy()[i]
            j = self.grooves.capture(i, tip)
            gx, gy = self.grooves.xy[i]
            self.releases.append(Release(round(t, 4), i,
                                         math.hypot(tip[0] - gx, tip[1] - gy), j))
            if j is not None:
                gx, gy = self.grooves.xy[j]
                self._tie(self._eq_groove[i], (gx, gy, self.layout.z_m))
                self._event("seated" if j == i else "misseated", i)

        # Forces of the last step against the clamp's and the grooves' limits.
        if g.held is not None and self._clamp_slips(g.held, g.hold_force_n):
            i, g.held = g.held, None
            self._unclamp(i)
            self._event("lost_grip", i)
        for i, j in list(self.grooves.groove_of.items()):
            if self._planar_force(self._eq_groove[i]) > self.grooves.retention_n:
                self.grooves.release(i)
                d.eq_active[self._eq_groove[i]] = 0
                self._event("escaped" if j == i else "unseated", i)
        if self.hands:
            self._hands(t, self.tips_xy())
        mujoco.mj_step(self.model, d)
        self.t = t + self.dt

    def _hands(self, t: float, tips) -> None:
        d = self.data
        for h in self.hands:
            pos = h.position(t, tips[h.wire])
            eq = self._eq_hand[h.wire]
            if pos is None:
                if self._hand_on.get(h.wire) is h:
                    d.eq_active[eq] = 0
                    del self._hand_on[h.wire]
                continue
            d.mocap_pos[0] = (pos[0], pos[1], self.layout.z_m)
            if self._hand_on.get(h.wire) is not h:
                self._hand_on[h.wire] = h
                self._tie(eq, (0.0, 0.0, 0.0))


class _LastSolve:
    """The constraint forces of MuJoCo's last solve, read once a step: each access to an
    MjData array builds a new view (about a microsecond), and the clamp's and grooves'
    checks read rows of them for every held or seated wire each millisecond.

    Where a constraint's rows sit in the solve depends only on which constraints were
    active in it (MuJoCo puts the equality rows first, in id order), so they are
    searched for once per set of active constraints and kept in `layouts`, the world's
    cache. The set is taken as in that solve: this step's events change it after. A
    constraint that was not in the solve (switched on since) has no force."""

    __slots__ = ("_d", "_force", "_key", "_layouts", "_n", "_rows")
    MAX_LAYOUTS = 256   # distinct sets of active constraints kept (a few dozen in a run)

    def __init__(self, eq_active, d, layouts: dict):
        self._d = d
        self._key = eq_active.tobytes()
        self._n = len(eq_active)
        self._layouts = layouts
        self._rows: tuple[int, ...] | None = None   # looked up on the first check, if any
        self._force = None

    def _layout(self) -> tuple[int, ...]:
        rows = self._layouts.get(self._key)
        if rows is None:
            if len(self._layouts) >= self.MAX_LAYOUTS:
                self._layouts.clear()
            rows = self._layouts[self._key] = self._locate()
        return rows

    def _locate(self) -> tuple[int, ...]:
        """Per equality constraint, the first of its force rows in the solve (-1: none)."""
        d = self._d
        is_eq = d.efc_type == EQUALITY
        ids = d.efc_id
        rows = []
        for eq in range(self._n):
            found = np.flatnonzero(is_eq & (ids == eq))
            rows.append(int(found[0]) if len(found) >= 2 else -1)
        return tuple(rows)

    def planar_xy(self, eq: int) -> tuple[float, float]:
        if self._rows is None:
            self._rows = self._layout()
            self._force = self._d.efc_force
        r = self._rows[eq]
        if r < 0:
            return 0.0, 0.0
        f = self._force
        return float(f[r]), float(f[r + 1])
