"""The controller in closed loop with the nominal rigid model of eq. (2).

With the exact model, eq. (14) says V̇ ≤ 0: outside the weight transitions (a fixed
target) V must never increase, and x → x_o. Then the whole two-level sequence with
point wires: colour order, a wire lost from the gripper, a wire escaped from its groove.
"""

import math

import numpy as np
import pytest
from nominal import rk4, run_point_wires

from cellctl.control import TwoLevelController
from cellctl.model import ScaraArm


def fixed_target_run(ctrl, plant_arm, alpha, v_max, t_end=1.5):
    ctrl.reset()
    ctrl.gains.alpha = alpha
    ctrl.gains.v_max = v_max
    wires = ctrl.grooves_px.copy()          # every wire seated: x_o = x_r, a fixed target
    robot = ctrl.robot
    q = robot.q_at_pixel(ctrl.home_px + np.array([-250.0, 180.0]), 0.006)
    qd = np.array([0.05, -0.1, 0.01])
    V, err = [], []
    t = 0.0
    while t < t_end:
        out = ctrl.step(t, q, qd, wires, False)
        assert not out.saturated
        V.append(out.V)
        err.append(np.linalg.norm(out.x - out.x_o))
        q, qd = rk4(plant_arm, q, qd, out.tau, 1e-3)
        t += 1e-3
    return np.array(V), np.array(err), q


@pytest.mark.parametrize("alpha,v_max", [(15.0, 1500.0), (4.0, math.inf)],
                         ids=["speed-limited", "paper-eq9"])
def test_lyapunov_V_never_increases_and_x_converges(cfg, alpha, v_max):
    ctrl = TwoLevelController.from_config(cfg)
    V, err, q = fixed_target_run(ctrl, ctrl.robot.arm, alpha, v_max, t_end=3.0)
    assert V[0] > 1e-3
    assert np.max(np.diff(V)) <= 1e-9 * V[0]
    assert err[0] > 200 and err[-1] < 0.01
    assert q[2] == pytest.approx(cfg.controller.z_work_m, abs=1e-6)  # null space holds Z


def test_lyapunov_check_would_catch_a_wrong_model(cfg):
    """The same test against a plant whose inertia differs: V does increase somewhere."""
    ctrl = TwoLevelController.from_config(cfg)
    p = ctrl.robot.arm.p
    wrong = ScaraArm(p.scaled({"m2": 3.0, "m3": 3.0, "I2": 3.0}))
    V, _, _ = fixed_target_run(ctrl, wrong, 4.0, math.inf)
    assert np.max(np.diff(V)) > 1e-6 * V[0]


def decisions(log, kind):
    return [(t, i) for t, k, i in log["events"] if k == kind]


WIRES0 = np.array([[400.0, 500.0], [380.0, 600.0], [420.0, 680.0], [390.0, 740.0]])


def test_colour_order_and_home(cfg):
    ctrl = TwoLevelController.from_config(cfg)
    log, wires = run_point_wires(ctrl, WIRES0, t_end=5.0)
    assert [i for _, i in decisions(log, "seated")] == [0, 1, 2, 3]
    assert [i for _, i in decisions(log, "grasped")] == [0, 1, 2, 3]
    assert decisions(log, "home")
    tol = cfg.controller.grip.seat_tol_px
    assert np.all(np.linalg.norm(wires - ctrl.grooves_px, axis=1) <= tol)
    assert np.linalg.norm(log["x"][-1] - ctrl.home_px) < 2.0


def test_eight_wires_t568b_order(cfg):
    ctrl = TwoLevelController.from_config(cfg, "lan8")
    rng = np.random.default_rng(3)
    wires0 = ctrl.grooves_px + rng.uniform([-180, -20], [-80, 20], (8, 2))
    log, _wires = run_point_wires(ctrl, wires0, t_end=9.0)
    assert [i for _, i in decisions(log, "seated")] == list(range(8))
    assert decisions(log, "home")


def test_lost_wire_is_regrasped(cfg):
    """Experiment 2 in miniature: Green falls out of the gripper on its way."""
    ctrl = TwoLevelController.from_config(cfg)
    state = {"done": False}

    def pull_green(t, wires, held):
        if held == 2 and not state["done"]:
            d = np.linalg.norm(wires[2] - ctrl.grooves_px[2])
            if d < 80:                    # half way: the wire slips and springs back
                state["done"] = True
                wires[2] += np.array([-90.0, 40.0])
                return None
        return held

    log, _wires = run_point_wires(ctrl, WIRES0, t_end=6.0, disturb=pull_green)
    assert state["done"]
    assert decisions(log, "lost_grip") and decisions(log, "lost_grip")[0][1] == 2
    grasped = [i for _, i in decisions(log, "grasped")]
    assert grasped == [0, 1, 2, 2, 3]
    assert [i for _, i in decisions(log, "seated")] == [0, 1, 2, 3]


def test_escaped_wire_is_realigned_first(cfg):
    """Experiment 3 in miniature: Red leaves its groove while Green is handled."""
    ctrl = TwoLevelController.from_config(cfg)
    state = {"done": False}

    def pull_red(t, wires, held):
        if held == 2 and not state["done"]:
            state["done"] = True
            wires[0] += np.array([-120.0, -30.0])
        return held

    log, wires = run_point_wires(ctrl, WIRES0, t_end=7.0, disturb=pull_red)
    ev = [(k, i) for _, k, i in log["events"] if k in ("escaped", "seated", "grasped")]
    assert ("escaped", 0) in ev
    k_esc = ev.index(("escaped", 0))
    after = ev[k_esc:]
    # Red is re-grasped and re-seated before Black is grasped
    assert after.index(("seated", 0)) < after.index(("grasped", 3))
    tol = cfg.controller.grip.seat_tol_px
    assert np.all(np.linalg.norm(wires - ctrl.grooves_px, axis=1) <= tol)


def test_vdot_equals_eq14_at_random_states(cfg):
    """V̇ along the exact plant equals −sᵀK_s s − sat(αΔx)ᵀK_pΔx − k_g sᵀsgn(s) (eq. 14).

    Unlike the sign of V̇ this identity holds at any state, fast ones included, so a
    wrong M, C, g, J, J̇ or q̈_r term in eq. (10) shows up as a mismatch."""
    big = cfg.model_copy(update={"robot": cfg.robot.model_copy(update={"tau_max": [1e6] * 3})})
    ctrl = TwoLevelController.from_config(big)
    arm, g = ctrl.robot.arm, ctrl.gains
    rng = np.random.default_rng(11)
    grooves = ctrl.grooves_px

    def at(q, qd):
        ctrl.reset()
        return ctrl.step(0.0, q, qd, grooves, False)

    checked = 0
    for _ in range(60):
        q = ctrl.robot.q_at_pixel(rng.uniform([150, 150], [1130, 900]), rng.uniform(0, 0.03))
        qd = rng.normal(0, [1.5, 2.0, 0.05])
        out = at(q, qd)
        s = out.s
        dx = out.x - out.x_o
        n = np.linalg.norm(dx)
        sig = g.alpha * dx * min(1.0, g.v_max / (g.alpha * n))
        predicted = (-s @ (np.array(g.Ks) * s) - sig @ (np.array(g.Kp) * dx)
                     - g.kg * np.sum(s * np.clip(s / g.phi, -1, 1)))
        qdd = arm.forward_dynamics(q, qd, out.tau)
        h = 1e-6
        Vp = at(q + h * qd + 0.5 * h * h * qdd, qd + h * qdd).V
        Vm = at(q - h * qd + 0.5 * h * h * qdd, qd - h * qdd).V
        numeric = (Vp - Vm) / (2 * h)
        assert numeric == pytest.approx(predicted, rel=1e-4, abs=1e-6)
        checked += 1
    assert checked == 60


def test_a_wire_lying_in_another_groove_is_moved_first(cfg):
    """Green lies in White's groove: White is skipped (blocked) until Green is seated."""
    ctrl = TwoLevelController.from_config(cfg)
    wires0 = WIRES0.copy()
    wires0[2] = ctrl.grooves_px[1] + [3.0, -2.0]
    log, wires = run_point_wires(ctrl, wires0, t_end=6.0)
    assert [i for _, i in decisions(log, "seated")] == [0, 2, 1, 3]
    tol = cfg.controller.grip.seat_tol_px
    assert np.all(np.linalg.norm(wires - ctrl.grooves_px, axis=1) <= tol)


def test_a_wire_that_keeps_slipping_ends_in_a_named_fault(cfg):
    ctrl = TwoLevelController.from_config(cfg)
    state = {"since": None}

    def slippery_white(t, wires, held):
        if held == 1:
            state["since"] = state["since"] or t
            if t - state["since"] > 0.08:
                state["since"] = None
                wires[1] += np.array([-60.0, 30.0])
                return None
        return held

    log, _ = run_point_wires(ctrl, WIRES0, t_end=10.0, disturb=slippery_white)
    lost = decisions(log, "lost_grip")
    # max_regrasps re-grasps are allowed; the loss after them is reported as the fault
    assert len(lost) == cfg.controller.grip.max_regrasps and {i for _, i in lost} == {1}
    assert decisions(log, "fault")
    assert ctrl.out.fault == "regrasp_limit:1" and np.all(ctrl.out.tau == 0.0)
