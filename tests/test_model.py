"""Robot and camera model: dynamics properties (ii, iii) and the image Jacobian of eq. (1)."""

import numpy as np
import pytest

from cellctl.model import VisualRobot

RNG = np.random.default_rng(7)


@pytest.fixture(scope="module")
def robot(cfg):
    return VisualRobot.from_config(cfg)


def random_states(robot, n=200):
    for _ in range(n):
        x = RNG.uniform([100, 100], [1180, 920])
        q = robot.q_at_pixel(x, RNG.uniform(0.0, 0.03))
        q[:2] += RNG.normal(0, 0.2, 2)
        yield q, RNG.normal(0, 2.0, 3)


def test_mass_matrix_symmetric_positive_definite(robot):
    for q, _ in random_states(robot):
        M = robot.mass(q)
        assert np.allclose(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0


def test_mdot_minus_2c_is_skew_symmetric(robot):
    arm = robot.arm
    for q, qd in random_states(robot):
        # Ṁ by finite differences along q̇, not from the model's own formula
        h = 1e-7
        Md = (arm.mass(q + h * qd) - arm.mass(q - h * qd)) / (2 * h)
        assert np.allclose(Md, arm.mass_dot(q, qd), atol=1e-6)
        S = Md - 2 * arm.coriolis(q, qd)
        assert np.allclose(S, -S.T, atol=1e-6)


def test_coriolis_matches_christoffel_symbols(robot):
    """C_kj = Σ_i ½(∂M_kj/∂q_i + ∂M_ki/∂q_j − ∂M_ij/∂q_k) q̇_i, from numeric ∂M."""
    arm = robot.arm
    for q, qd in list(random_states(robot))[:30]:
        h = 1e-6
        dM = np.stack([(arm.mass(q + h * e) - arm.mass(q - h * e)) / (2 * h) for e in np.eye(3)])
        C = np.zeros((3, 3))
        for k in range(3):
            for j in range(3):
                C[k, j] = sum(0.5 * (dM[i, k, j] + dM[j, k, i] - dM[k, i, j]) * qd[i]
                              for i in range(3))
        assert np.allclose(C, arm.coriolis(q, qd), atol=1e-6)


def test_gravity_only_on_z(robot, cfg):
    g = robot.gravity(np.zeros(3))
    assert g[0] == 0 and g[1] == 0
    assert g[2] == pytest.approx(cfg.robot.z_mass_kg * cfg.robot.gravity_m_s2)


def test_jacobian_against_finite_differences(robot):
    for q, _ in random_states(robot):
        h = 1e-7
        num = np.stack([(robot.image_point(q + h * e) - robot.image_point(q - h * e)) / (2 * h)
                        for e in np.eye(3)], axis=1)
        assert np.allclose(robot.jacobian(q), num, rtol=1e-6, atol=1e-3)


def test_jacobian_dot_against_finite_differences(robot):
    for q, qd in random_states(robot):
        h = 1e-7
        num = (robot.jacobian(q + h * qd) - robot.jacobian(q - h * qd)) / (2 * h)
        assert np.allclose(robot.jacobian_dot(q, qd), num, rtol=1e-5, atol=1e-2)


def test_image_velocity_is_eq1(robot):
    for q, qd in list(random_states(robot))[:20]:
        _u, _v, _, _, ud, vd = robot.image_kinematics(*q, *qd)
        assert np.allclose([ud, vd], robot.jacobian(q) @ qd)


def test_pseudo_inverse(robot):
    for q, _ in random_states(robot):
        J, Jp = robot.jacobian(q), robot.jacobian_pinv(q)
        assert np.allclose(J @ Jp, np.eye(2), atol=1e-9)
        assert np.allclose(Jp, np.linalg.pinv(J), rtol=1e-8, atol=1e-12)


def test_inverse_kinematics_round_trip(robot):
    for _ in range(100):
        x = RNG.uniform([0, 0], [1280, 1024])
        z = RNG.uniform(0.0, 0.04)
        q = robot.q_at_pixel(x, z)
        assert np.allclose(robot.image_point(q), x, atol=1e-6)
        assert q[2] == z


def test_camera_scale_is_about_20_px_per_mm(robot):
    assert robot.camera.px_per_m(0.0) == pytest.approx(20_000, rel=0.01)
    p = robot.camera.backproject(100.0, 900.0, 0.0)
    assert p[2] == pytest.approx(0.0)
    assert np.allclose(robot.camera.project(p), [100.0, 900.0])


def test_out_of_reach_is_an_error(robot):
    with pytest.raises(ValueError, match="out of the arm's reach"):
        robot.arm.ik(2.0, 0.0, 0.0)
