"""Table I of the paper, row by row, and its extension to N = 8 (eq. 8)."""

import itertools

import numpy as np
import pytest

from cellctl.control.composite import CompositeState, evaluate

GROOVES = [(531.0, 535.0), (538.0, 610.0), (530.0, 665.0), (531.0, 719.0)]
HOME = (820.0, 620.0)
RNG = np.random.default_rng(1)


def wire_at(groove, a_value):
    """A wire position whose a_i (eq. 7) is exactly 1 (far) or 0 (in its groove)."""
    if a_value == 1:
        ang = RNG.uniform(0, 2 * np.pi)
        d = RNG.uniform(40, 300)
        return (groove[0] + d * np.cos(ang), groove[1] + d * np.sin(ang))
    return (groove[0] + RNG.uniform(-10, 10), groove[1] + RNG.uniform(-10, 10))


def x_o_for(a_values, grooves, gripper):
    n = len(grooves)
    wires = [wire_at(g, a) for g, a in zip(grooves, a_values, strict=True)]
    st = CompositeState(n)
    evaluate(st, gripper[0], gripper[1], 0.0, 0.0, wires, [(0.0, 0.0)] * n, grooves, HOME,
             [True] * n, [0] * n, 15.0, 0.7, 30.0, 0.7)
    return st, wires


# Table I: (a_1, a_2, a_3, a_4) → x_o; None = N.A. (any value)
TABLE_I = [
    ((1, None, None, None), 0),
    ((0, 1, None, None), 1),
    ((0, 0, 1, None), 2),
    ((0, 0, 0, 1), 3),
    ((0, 0, 0, 0), None),  # x_r: return home
]


@pytest.mark.parametrize("row,expected", TABLE_I)
@pytest.mark.parametrize("grasped", [False, True])
def test_table_one(row, expected, grasped):
    n = len(GROOVES)
    # Every N.A. entry is tried with both values: the row must not depend on it.
    choices = [(v,) if v is not None else (0, 1) for v in row]
    for a_values in itertools.product(*choices):
        wires = [wire_at(g, a) for g, a in zip(GROOVES, a_values, strict=True)]
        # grasped: the gripper sits on the wire (w = 1, x_c = x_d); else it is far away
        gripper = wires[expected] if (grasped and expected is not None) else (100.0, 100.0)
        st = CompositeState(n)
        evaluate(st, gripper[0], gripper[1], 0.0, 0.0, wires, [(0.0, 0.0)] * n, GROOVES, HOME,
                 [True] * n, [0] * n, 15.0, 0.7, 30.0, 0.7)
        assert st.a == [float(a) for a in a_values]
        if expected is None:
            assert st.x_o == pytest.approx(list(HOME)) and st.target is None
        elif grasped:
            assert st.x_o == pytest.approx(list(GROOVES[expected]))  # x_c = x_d: manipulation
            assert st.target == expected
        else:
            assert st.x_o == pytest.approx(list(wires[expected]))    # x_c = x_i: grasping
            assert st.target == expected


def test_grip_gate_keeps_grasping_until_closed():
    st, wires = x_o_for((1, 1, 1, 1), GROOVES, (0.0, 0.0))
    n = 4
    evaluate(st, wires[0][0], wires[0][1], 0.0, 0.0, wires, [(0.0, 0.0)] * n, GROOVES, HOME,
             [False] * n, [0] * n, 15.0, 0.7, 30.0, 0.7)
    assert st.raw_w[0] == 1.0 and st.w[0] == 0.0
    assert st.x_o == pytest.approx(list(wires[0]))


def test_priority_order_n8():
    grooves = [(531.0, 420.0 + 50 * k) for k in range(8)]
    for first_unaligned in range(9):
        a_values = [0] * first_unaligned + [1] * (8 - first_unaligned)
        st, wires = x_o_for(a_values, grooves, (0.0, 0.0))
        if first_unaligned == 8:
            assert st.x_o == pytest.approx(list(HOME)) and st.target is None
        else:
            assert st.x_o == pytest.approx(list(wires[first_unaligned]))
            assert st.target == first_unaligned


def test_xo_derivative_is_analytic():
    """ẋ_o from evaluate() equals the finite difference of x_o along a motion."""
    n = 4
    # Red 25 px from its groove (inside a_1's band), the gripper 12 px from Red (inside
    # w_1's band), White 26 px from its groove: every ẇ, ȧ term of ẋ_o is non-zero.
    wires = np.array([[556.0, 535.0], [538.0, 636.0], [420.0, 680.0], [390.0, 740.0]])
    vel = np.array([[-30.0, 12.0], [5.0, -8.0], [20.0, 0.0], [0.0, 3.0]])
    x, xd = np.array([565.0, 543.0]), np.array([-25.0, 10.0])

    def at(t):
        s = CompositeState(n)
        w = wires + vel * t
        p = x + xd * t
        evaluate(s, p[0], p[1], xd[0], xd[1], w.tolist(), vel.tolist(), GROOVES, HOME,
                 [True] * n, [0] * n, 15.0, 0.7, 30.0, 0.7)
        return s

    st = at(0.0)
    assert 0.0 < st.raw_a[0] < 1.0 and 0.0 < st.raw_w[0] < 1.0 and 0.0 < st.raw_a[1] < 1.0
    h = 1e-6
    num = (np.array(at(h).x_o) - np.array(at(-h).x_o)) / (2 * h)
    assert np.allclose(st.xd_o, num, rtol=1e-5, atol=1e-5)
