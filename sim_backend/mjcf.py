"""The MJCF model of the simulated cell, built from the config and a layout.

Nothing collides: the arm moves above the fixture, and the wires bend in the table
plane (hinges about the vertical), so contact detection would only cost time. The
table's drag on a wire is part of its joint damping; the gripper's clamp and the
grooves act through forces (sim_backend.gripper, sim_backend.grooves).
"""

from __future__ import annotations

import math

import numpy as np

from cellctl.config import CellConfig
from cellctl.model.scara import ScaraParams
from sim_backend.layout import CellLayout


def true_arm_params(cfg: CellConfig, rng: np.random.Generator) -> ScaraParams:
    """The simulated arm's real parameters: nominal × (1 + e), e ~ N(0, param_error)."""
    nominal = ScaraParams.from_config(cfg.robot)
    e = cfg.sim.param_error
    keys = ("m1", "m2", "m3", "I1", "I2", "I3", "lc1", "lc2")
    return nominal.scaled({k: float(1.0 + np.clip(rng.normal(0, e), -3 * e, 3 * e))
                           for k in keys})


def _f(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(v))


def build_mjcf(cfg: CellConfig, layout: CellLayout, arm: ScaraParams) -> str:
    sc = cfg.sim
    w = sc.wire
    tm = cfg.robot.tau_max
    dmp, fr = sc.arm_damping, sc.arm_friction
    nocol = 'contype="0" conaffinity="0"'
    seg_mass = w.mass_kg_per_m * w.length_m / w.segments
    zr = cfg.robot.z_range_m
    parts = [f"""<mujoco model="cellctl-cell">
  <compiler angle="radian"/>
  <option timestep="{sc.timestep_s}" integrator="implicitfast" gravity="0 0 {-arm.g0}"/>
  <worldbody>
    <geom name="table" type="box" pos="{_f(layout.home_xy)} -0.002" size="0.06 0.06 0.002" {nocol}
          rgba="0.25 0.27 0.3 1"/>
    <body name="link1" pos="{arm.base_x} {arm.base_y} 0.06">
      <joint name="shoulder" type="hinge" axis="0 0 1" damping="{dmp[0]}" frictionloss="{fr[0]}"/>
      <inertial pos="{arm.lc1} 0 0" mass="{arm.m1}" diaginertia="{arm.I1} {arm.I1} {arm.I1}"/>
      <geom type="capsule" fromto="0 0 0 {arm.l1} 0 0" size="0.02" {nocol} mass="0"/>
      <body name="link2" pos="{arm.l1} 0 0">
        <joint name="elbow" type="hinge" axis="0 0 1" damping="{dmp[1]}" frictionloss="{fr[1]}"/>
        <inertial pos="{arm.lc2} 0 0" mass="{arm.m2}" diaginertia="{arm.I2} {arm.I2} {arm.I2}"/>
        <geom type="capsule" fromto="0 0 0 {arm.l2} 0 0" size="0.015" {nocol} mass="0"/>
        <body name="quill" pos="{arm.l2} 0 -0.06">
          <joint name="z" type="slide" axis="0 0 1" damping="{dmp[2]}" frictionloss="{fr[2]}"
                 range="{zr[0] - 0.01} {zr[1] + 0.01}"/>
          <inertial pos="0 0 0" mass="{arm.m3}" diaginertia="{_f([max(arm.I3, 1e-6)] * 3)}"/>
          <geom type="cylinder" fromto="0 0 0.004 0 0 0.05" size="0.004" {nocol} mass="0"/>
          <site name="tool" pos="0 0 0" size="0.0005"/>
        </body>
      </body>
    </body>
    <body name="hand" mocap="true" pos="{_f(layout.home_xy)} 0.05"/>
"""]
    for i, lay in enumerate(layout.wires):
        seg = lay.segment_m
        rel = np.diff(np.concatenate([[0.0], lay.angles]))
        xml = []
        for k in range(len(lay.angles)):
            pos = f"{lay.base_xy[0]} {lay.base_xy[1]} {layout.z_m}" if k == 0 else f"{seg} 0 0"
            ref = lay.angles[0] if k == 0 else rel[k]
            xml.append(f'<body name="w{i}s{k}" pos="{pos}">'
                       f'<joint name="w{i}j{k}" type="hinge" axis="0 0 1" '
                       f'stiffness="{w.bend_stiffness_nm_rad}" springref="{ref:.9g}" '
                       f'damping="{w.damping_nms_rad}" armature="{w.armature_kgm2}"/>'
                       f'<geom type="capsule" fromto="0 0 0 {seg} 0 0" size="{w.radius_m}" '
                       f'mass="{seg_mass:.9g}" {nocol}/>')
        xml.append(f'<site name="w{i}tip" pos="{seg} 0 0" size="0.0003"/>')
        xml.append("</body>" * len(lay.angles))
        parts.append("    " + "".join(xml) + "\n")
    # Per wire: the gripper's clamp, the groove's hold and an operator's hand, each a
    # connect constraint switched on at run time (sim_backend.world). Solved implicitly
    # by MuJoCo, they stay stable on the chain's very light tip where a spring would not.
    last = sc.wire.segments - 1
    soft = f'solref="{2 * sc.timestep_s:g} 1"'  # as stiff as the timestep allows
    stiff = 'solimp="0.99 0.999 0.0001"'   # a rigid hold: ~0.01 mm under a newton
    eqs = []
    for i, lay in enumerate(layout.wires):
        tip = f'body1="w{i}s{last}" anchor="{lay.segment_m} 0 0" active="false" {soft}'
        eqs.append(f'<connect name="grip{i}" {tip} body2="quill"/>')
        # the jaws' pads hold a wire caught along its length at two points (its
        # heading too), stiffly; the body and anchors are set where it is caught
        eqs.append(f'<connect name="pad{i}a" {tip} body2="quill" {stiff}/>')
        eqs.append(f'<connect name="pad{i}b" {tip} body2="quill" {stiff}/>')
        # a groove gives a little (~0.3 mm under the wire's own pull): a seated tip
        # is not pinned to the groove's centre line
        eqs.append(f'<connect name="groove{i}" {tip}/>')
        eqs.append(f'<connect name="hand{i}" {tip} body2="hand"/>')
    parts.append(f"""  </worldbody>
  <equality>
    {chr(10).join("    " + e for e in eqs).strip()}
  </equality>
  <actuator>
    <motor name="m_shoulder" joint="shoulder" ctrlrange="{-tm[0]} {tm[0]}" ctrllimited="true"/>
    <motor name="m_elbow" joint="elbow" ctrlrange="{-tm[1]} {tm[1]}" ctrllimited="true"/>
    <motor name="m_z" joint="z" ctrlrange="{-tm[2]} {tm[2]}" ctrllimited="true"/>
  </actuator>
</mujoco>
""")
    return "".join(parts)


def initial_wire_qpos(layout: CellLayout) -> list[np.ndarray]:
    """Joint angles that put each chain in its rest shape."""
    return [np.diff(np.concatenate([[0.0], lay.angles])) for lay in layout.wires]


__all__ = ["build_mjcf", "initial_wire_qpos", "math", "true_arm_params"]
