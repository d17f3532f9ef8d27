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

EQUALITY = mujoco.mjtConstraint.mjCNSTR_EQUALITY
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
        self._wire_qadr = [m.jnt_qposadr[m.joint(f"w{i}j0").id] for i in range(n)]
        self._eq_grip = [m.equality(f"grip{i}").id for i in range(n)]
        self._eq_groove = [m.equality(f"groove{i}").id for i in range(n)]
        self._eq_hand = [m.equality(f"hand{i}").id for i in range(n)]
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
        self.t = 0.0
        self.gripper.reset()
        self.grooves.reset()
        self.events: list[WorldEvent] = []
        self._tool_prev = tuple(d.site_xpos[self._tool, :2].tolist())
        self._tool_speed = 0.0
        self._listeners = []
        self._hand_on: dict[int, Hand] = {}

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

    def write_torque(self, tau) -> None:
        self.data.ctrl[:] = tau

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
        segs = self.cfg.sim.wire.segments
        ids = [self.model.body(f"w{i}s{k}").id for k in range(segs)]
        pts = self.data.xpos[ids, :2]
        return np.vstack([pts, self.data.site_xpos[self._tip_sites[i], :2]])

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
        """|x, y| of the force in an active connect constraint, from the last step.

        MuJoCo puts equality rows first, three per active connect in id order, so the
        rows are found by counting; the type/id check guards that assumption."""
        d = self.data
        r = 3 * sum(d.eq_active[:eq].tolist())    # a Python sum: 10x cheaper than numpy's
        if r + 1 < d.nefc and d.efc_type[r] == EQUALITY and d.efc_id[r] == eq:
            return math.hypot(d.efc_force[r], d.efc_force[r + 1])
        rows = np.flatnonzero((d.efc_type == EQUALITY) & (d.efc_id == eq))
        return math.hypot(*d.efc_force[rows[:2]]) if len(rows) >= 2 else 0.0

    def _tip_in_quill(self, i: int) -> np.ndarray:
        d = self.data
        rel = d.site_xpos[self._tip_sites[i]] - d.xpos[self._quill]
        return d.xmat[self._quill].reshape(3, 3).T @ rel

    # ---- one physics step ----------------------------------------------------------
    def step(self) -> None:
        d = self.data
        t = self.t
        # plain floats: this runs every millisecond (the tips are read only when needed)
        tx, ty = d.site_xpos[self._tool, 0:2].tolist()
        px, py = self._tool_prev
        self._tool_speed = math.hypot(tx - px, ty - py) / self.dt
        self._tool_prev = (tx, ty)
        tool = (tx, ty)
        g = self.gripper

        change = g.advance(t)
        if change == "shut":
            i = g.try_capture(tool, self._tool_speed, self.tips_xy(), [True] * self.n_wires)
            if i is not None:
                g.held = i
                self._tie(self._eq_grip[i], self._tip_in_quill(i))
                if i in self.grooves.groove_of:
                    self.grooves.release(i)
                    d.eq_active[self._eq_groove[i]] = 0
                self._event("grasped", i)
        elif g.jaw is Jaw.OPENING and g.held is not None:
            # The jaws part as soon as the valve switches: the wire is free, and pressed
            # into the groove it was brought to, if any (a groove catches only what the
            # gripper presses in, not a loose wire sweeping across the fixture).
            i, g.held = g.held, None
            d.eq_active[self._eq_grip[i]] = 0
            self._event("released", i)
            j = self.grooves.capture(i, self.tips_xy()[i])
            if j is not None:
                gx, gy = self.grooves.xy[j]
                self._tie(self._eq_groove[i], (gx, gy, self.layout.z_m))
                self._event("seated" if j == i else "misseated", i)

        # Forces of the last step against the clamp's and the grooves' limits.
        if g.held is not None and self._planar_force(self._eq_grip[g.held]) > g.hold_force_n:
            i, g.held = g.held, None
            d.eq_active[self._eq_grip[i]] = 0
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
