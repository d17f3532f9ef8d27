"""Composite vectors: x_ci of eq. (5) per wire and x_o of eq. (8) over N wires.

    x_ci = w_i x_di + (1 − w_i) x_i                                       (5)
    x_o  = Σ_i [Π_{j<i} (1 − a_j)] a_i x_ci + [Π_j (1 − a_j)] x_r            (8)

Eq. (8) is written for four wires; the same nested product extends to any N (a LAN
cable's eight). Its time derivative ẋ_o is computed analytically from ẇ_i, ȧ_i
and ẋ_i as the paper does below eq. (5) and eq. (8).

Two gates, set by the gripper sequencer, hold the transitions that the paper's
weights would otherwise make before the valve has switched (DESIGN.md 7):
`grip_ok[i]` False keeps w_i = 0 (grasping, not manipulating, until the gripper is
closed); `hold[i]` True keeps a_i = 1 (wire i stays the target until it is released).
"""

from __future__ import annotations

from cellctl.control.weights import region_sigma


class CompositeState:
    """Preallocated per-wire results of one evaluation (no allocation per step)."""

    __slots__ = ("a", "adot", "beta", "beta_home", "raw_a", "raw_w", "w", "x_o", "xd_o")

    def __init__(self, n: int):
        self.w = [0.0] * n        # w_i as used in eq. (5) (after the grip gate)
        self.a = [0.0] * n        # a_i as used in eq. (8) (after the hold gate)
        self.raw_w = [0.0] * n    # eq. (4) itself
        self.raw_a = [0.0] * n    # eq. (7) itself
        self.adot = [0.0] * n
        self.beta = [0.0] * n     # weight of x_ci in eq. (8): Π_{j<i}(1 − a_j)·a_i
        self.beta_home = 0.0
        self.x_o = [0.0, 0.0]
        self.xd_o = [0.0, 0.0]


def evaluate(st: CompositeState, x: float, y: float, xd: float, yd: float,
             wires: list, wires_vel: list, grooves: list, home: tuple[float, float],
             grip_ok: list, hold: list,
             delta_I: float, kappa_I: float, delta_II: float, kappa_II: float) -> None:
    """Eqs. (3)–(8) and ẋ_o into `st`. (x, y), (xd, yd): gripper image point and velocity."""
    P, Pd = 1.0, 0.0            # Π_{j<i}(1 − a_j) and its time derivative
    xo = yo = xdo = ydo = 0.0
    for i in range(len(wires)):
        wx, wy = wires[i]
        wvx, wvy = wires_vel[i]
        gx, gy = grooves[i]
        # eq. (3)-(4): grasp status of wire i
        ex, ey = x - wx, y - wy
        sig, dsig = region_sigma(ex * ex + ey * ey, delta_I, kappa_I)
        w, dw = 1.0 - sig, -dsig                       # eq. (4): w_i = 1 − σ(f_i)
        st.raw_w[i] = w
        if grip_ok[i]:
            wdot = dw * 2.0 * (ex * (xd - wvx) + ey * (yd - wvy))
        else:
            w = wdot = 0.0
        st.w[i] = w
        # eq. (5) and its derivative
        xc = w * gx + (1.0 - w) * wx
        yc = w * gy + (1.0 - w) * wy
        xcd = wdot * (gx - wx) + (1.0 - w) * wvx
        ycd = wdot * (gy - wy) + (1.0 - w) * wvy
        # eq. (6)-(7): alignment status of wire i
        hx, hy = wx - gx, wy - gy
        a, da = region_sigma(hx * hx + hy * hy, delta_II, kappa_II)   # eq. (7): a_i = σ(h_i)
        st.raw_a[i] = a
        if hold[i]:
            a, adot = 1.0, 0.0
        else:
            adot = da * 2.0 * (hx * wvx + hy * wvy)
        st.a[i] = a
        st.adot[i] = adot
        # eq. (8): this wire's term of the nested product
        beta = P * a
        betad = Pd * a + P * adot
        st.beta[i] = beta
        xo += beta * xc
        yo += beta * yc
        xdo += betad * xc + beta * xcd
        ydo += betad * yc + beta * ycd
        P, Pd = P * (1.0 - a), Pd * (1.0 - a) - P * adot
    hx0, hy0 = home
    st.beta_home = P
    st.x_o[0] = xo + P * hx0
    st.x_o[1] = yo + P * hy0
    st.xd_o[0] = xdo + Pd * hx0
    st.xd_o[1] = ydo + Pd * hy0
