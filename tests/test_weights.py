"""Eqs. (3)–(7): values at the regions, range, C² smoothness and analytic derivatives."""

import numpy as np
import pytest

from cellctl.control.weights import align_weight, grasp_weight, region, region_sigma

D, K = 15.0, 0.7


def w_of_r(r, delta=D, kappa=K):
    return grasp_weight(r * r, delta, kappa)[0]


def test_region_functions():
    assert region(16.0 ** 2, 15.0) > 0
    assert region(15.0 ** 2, 15.0) == 0
    assert region(3.0 ** 2, 15.0) < 0


@pytest.mark.parametrize("delta,kappa", [(15.0, 0.7), (30.0, 0.7), (10.0, 0.3), (50.0, 0.95)])
def test_zero_outside_one_inside(delta, kappa):
    for r in np.linspace(delta, 5 * delta, 50):
        assert grasp_weight(r * r, delta, kappa)[0] == 0.0  # eq. (4): f_i ≥ 0 → w_i = 0
        assert align_weight(r * r, delta, kappa)[0] == 1.0  # eq. (7): h_i ≥ 0 → a_i = 1
    for r in np.linspace(0, kappa * delta, 50):
        assert grasp_weight(r * r, delta, kappa)[0] == 1.0
        assert align_weight(r * r, delta, kappa)[0] == 0.0


def test_range_and_monotone():
    r = np.linspace(0, 2 * D, 4001)
    w = np.array([w_of_r(v) for v in r])
    assert np.all((w >= 0) & (w <= 1))
    assert np.all(np.diff(w) <= 1e-15)  # w_i falls as the gripper leaves the wire
    a = np.array([align_weight(v * v, 30.0, 0.7)[0] for v in np.linspace(0, 60, 4001)])
    assert np.all(np.diff(a) >= -1e-15)


def test_formula_matches_the_paper_literally():
    c = (K * D) ** 2 - D**2
    for r in np.linspace(0, 2 * D, 301):
        f = r * r - D * D
        paper_w = 1 - (min(0.0, min(0.0, f) ** 4 - c**4)) ** 4 / c**16
        assert w_of_r(r) == pytest.approx(paper_w, abs=1e-12)
        assert align_weight(r * r, D, K)[0] == pytest.approx(1 - paper_w, abs=1e-12)


@pytest.mark.parametrize("edge", [K * D, D])
def test_c2_across_the_transition(edge):
    """First and second derivatives are continuous at both ends of the band."""
    h = 1e-3
    for side in (-1, 1):
        r0 = edge + side * 4 * h
        d1 = (w_of_r(r0 + h) - w_of_r(r0 - h)) / (2 * h)
        d2 = (w_of_r(r0 + h) - 2 * w_of_r(r0) + w_of_r(r0 - h)) / h**2
        # both sides of the edge tend to the outer value 0: no jump in slope or curvature
        assert abs(d1) < 1e-4
        assert abs(d2) < 1e-1
    # and away from the edges the curvature is O(1/δ²), so the test above can fail
    mid = 0.5 * (K * D + D)
    d1_mid = (w_of_r(mid + h) - w_of_r(mid - h)) / (2 * h)
    assert abs(d1_mid) > 0.05


def test_analytic_derivative_against_finite_difference():
    for r2 in np.linspace((K * D) ** 2 + 1e-3, D * D - 1e-3, 40):
        _s, ds = region_sigma(r2, D, K)
        e = 1e-5
        num = (region_sigma(r2 + e, D, K)[0] - region_sigma(r2 - e, D, K)[0]) / (2 * e)
        assert ds == pytest.approx(num, rel=1e-4, abs=1e-9)
        assert grasp_weight(r2, D, K)[1] == pytest.approx(-num, rel=1e-4, abs=1e-9)
