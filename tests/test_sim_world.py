"""The simulated cell's physics (MuJoCo): gripper, clamp, grooves, wires, model error."""

import numpy as np
import pytest

from cellctl.model.scara import ScaraParams
from sim_backend.disturbances import Hand, Trigger
from sim_backend.gripper import Jaw
from sim_backend.scenarios import build
from sim_backend.world import SimWorld


@pytest.fixture
def world(cfg):
    recipe = cfg.load_recipe()
    return SimWorld(cfg, recipe, build("exp1", cfg, recipe, 0).layout, seed=0)


def hold_arm_at(world, target_xy, steps, close_at=None):
    """A stiff joint-space PD that puts the tool point over target_xy (no controller)."""
    from cellctl.model.scara import ScaraArm

    arm = ScaraArm(world.arm_params)
    q_goal = arm.ik(target_xy[0], target_xy[1], world.cfg.controller.z_work_m)
    for k in range(steps):
        q, qd = world.arm_state()
        tau = 60.0 * (q_goal - q) - 8.0 * qd
        tau[2] = 800.0 * (q_goal[2] - q[2]) - 40.0 * qd[2] + world.arm_params.m3 * 9.81
        world.write_torque(np.clip(tau, -np.array([12, 6, 30]), [12, 6, 30]))
        if close_at is not None and k == close_at:
            world.write_gripper(True)
        world.step()


def test_wires_are_chains_that_rest_where_they_lie(world, cfg):
    pts = world.wire_points_xy(0)
    assert len(pts) == cfg.sim.wire.segments + 1
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert np.allclose(seg, cfg.sim.wire.length_m / cfg.sim.wire.segments, rtol=1e-6)
    tips0 = world.tips_px().copy()
    hold_arm_at(world, world.layout.home_xy, 300)
    assert np.allclose(world.tips_px(), tips0, atol=1e-3)   # loose wires stay put


def test_true_dynamics_differ_from_the_nominal_model(world, cfg):
    nominal = ScaraParams.from_config(cfg.robot)
    true = world.arm_params
    rel = [abs(getattr(true, k) / getattr(nominal, k) - 1) for k in ("m1", "m2", "m3", "I1")]
    assert max(rel) > 1e-3 and max(rel) <= 3 * cfg.sim.param_error + 1e-12


def test_valve_timing_and_sensor(world, cfg):
    g = world.gripper
    world.write_gripper(True)
    steps = round(cfg.sim.gripper.close_time_s / world.dt)
    for _ in range(steps - 1):
        world.step()
        assert not world.gripper_closed
    for _ in range(3):
        world.step()
    assert world.gripper_closed and g.jaw is Jaw.CLOSED


def test_grasp_carry_and_slip_when_pulled_harder_than_the_clamp_holds(world):
    tip = world.tips_xy()[0].copy()
    hold_arm_at(world, tip, 1000, close_at=800)
    assert world.gripper.held == 0
    assert [e.kind for e in world.events] == ["grasped"]
    # carry it 3 mm: the tip moves with the tool (keeping its grasp offset)
    tool0 = world.data.site_xpos[world._tool, :2].copy()
    tip0 = world.tips_xy()[0].copy()
    hold_arm_at(world, tip + [0.003, 0.0], 800)
    moved_tool = world.data.site_xpos[world._tool, :2] - tool0
    moved_tip = world.tips_xy()[0] - tip0
    assert np.linalg.norm(moved_tip) > 0.0025
    # it stays between the jaws (the grasp offset turns with the quill as the arm moves)
    gap = np.linalg.norm(world.tips_xy()[0] - world.data.site_xpos[world._tool, :2])
    assert gap < world.cfg.sim.gripper.capture_radius_m
    assert np.linalg.norm(moved_tip - moved_tool) < 5e-4
    # an operator's hand pulls it 5 mm away: more than friction × 3.7 N → it slips out
    world.hands = [Hand(0, (-0.005, 0.0), Trigger(at_s=world.t))]
    hold_arm_at(world, tip + [0.003, 0.0], 200)
    assert world.events[-1].kind == "lost_grip" and world.gripper.held is None


def test_jaws_miss_a_wire_when_closing_while_moving(world):
    tip = world.tips_xy()[0].copy()
    hold_arm_at(world, tip + [0.004, 0.0], 400)
    # sweep across the tip while the valve shuts
    for k in range(80):
        world.write_torque([2.0 if k < 40 else -2.0, 0.0, world.arm_params.m3 * 9.81])
        if k == 20:
            world.write_gripper(True)
        world.step()
    assert world.gripper.held is None


def test_groove_holds_until_pulled_out(world):
    groove = world.layout.grooves_xy[0]
    tip = world.tips_xy()[0].copy()
    hold_arm_at(world, tip, 1000, close_at=800)
    hold_arm_at(world, groove, 1500)
    world.write_gripper(False)
    hold_arm_at(world, groove, 100)
    kinds = [e.kind for e in world.events]
    assert kinds[-2:] == ["released", "seated"] and world.seated()[0]
    (r,) = world.releases              # where the tip was when the jaws let it go
    assert r.wire == 0 and r.groove == 0
    assert 0.0 <= r.error_m < world.cfg.sim.groove.capture_radius_m
    hold_arm_at(world, world.layout.home_xy, 600)    # the groove keeps it while we leave
    assert world.seated()[0]
    world.hands = [Hand(0, (-0.003, -0.002), Trigger(at_s=world.t))]
    hold_arm_at(world, world.layout.home_xy, 300)
    assert world.events[-1].kind == "escaped" and not world.seated()[0]


def test_jaws_catch_a_wire_where_it_runs_between_them_and_hold_its_heading(world):
    """Closed over a wire 1.5 mm behind its tip, the jaws hold it there, at two points
    a pad's length apart: its heading turns with the quill, not on its own."""
    pts = world.wire_points_xy(0)
    tip, root_side = pts[-1], pts[-2]
    u = (tip - root_side) / np.linalg.norm(tip - root_side)
    grasp = tip - 0.0015 * u
    hold_arm_at(world, grasp, 1000, close_at=800)
    assert world.gripper.held == 0
    seg, frac = world.grasp_points[0]
    assert seg == world.cfg.sim.wire.segments - 1 and 0.0 < frac < 1.0
    a, b = world._eq_pads[0]
    assert world.data.eq_active[a] and world.data.eq_active[b]
    assert not world.data.eq_active[world._eq_grip[0]]
    # carried 2 mm sideways, gently: the end keeps its place against the jaws
    rel0 = world.tips_xy()[0] - world.data.site_xpos[world._tool, :2]
    hold_arm_at(world, grasp + [0.0, 0.002], 800)
    rel = world.tips_xy()[0] - world.data.site_xpos[world._tool, :2]
    assert np.linalg.norm(rel) == pytest.approx(np.linalg.norm(rel0), abs=2e-4)
    assert np.linalg.norm(rel) > 0.001     # the tip is ahead of the jaws, not under them


def test_a_wire_turned_harder_than_the_pads_resist_pivots_in_the_jaws(world):
    """The bending couple beyond what friction over a pad's length holds lets the wire
    turn between the jaws (one point held), before it pulls out."""
    pts = world.wire_points_xy(0)
    u = (pts[-1] - pts[-2]) / np.linalg.norm(pts[-1] - pts[-2])
    grasp = pts[-1] - 0.0015 * u
    hold_arm_at(world, grasp, 1000, close_at=800)
    a, b = world._eq_pads[0]
    normal = np.array([-u[1], u[0]])
    # swing the jaws round the wire's root, well past its rest shape
    for k in range(1, 9):
        hold_arm_at(world, grasp + 0.0012 * k * normal, 150)
        if not world.data.eq_active[b]:
            break
    assert world.data.eq_active[a] and not world.data.eq_active[b]


def test_an_end_between_the_jaws_is_caught_by_its_tip(world):
    tip = world.tips_xy()[0].copy()
    hold_arm_at(world, tip, 1000, close_at=800)
    assert world.grasp_points[0] == (world.cfg.sim.wire.segments - 1, 1.0)
    assert world.data.eq_active[world._eq_grip[0]]


def test_a_camera_fault_acts_only_from_its_start_for_its_duration():
    """A frame exposed before the fault's start is not dropped, whichever order frames
    come in. `bench loop`'s free-run frames (the camera's load while the control loop
    was suspended) ran seconds ahead of the cable and started its frame drop there;
    every frame after the resume until then counted as inside the drop, and the cell
    stopped with `vision_lost` (cable seeds 5 and 11)."""
    from sim_backend.disturbances import CameraFault, Trigger

    drop = CameraFault("drop", Trigger(at_s=0.96), duration_s=0.066)
    assert not drop.active(0.5)                # before its trigger
    assert drop.active(10.0)                   # a frame far ahead starts it there
    assert not drop.active(1.0)                # ... so one exposed earlier is not in it
    assert drop.active(10.05) and not drop.active(10.07)
