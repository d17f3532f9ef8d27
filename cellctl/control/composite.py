"""Composite vectors: x_ci of eq. (5) per wire and x_o of eq. (8) over N wires.

    x_ci = w_i x_di + (1 − w_i) x_i                                       (5)
    x_o  = Σ_i [Π_{j<i} (1 − a_j)] a_i x_ci + [Π_j (1 − a_j)] x_r            (8)

Eq. (8) is written for four wires; the same nested product extends to any N (a LAN
cable's eight). Its time derivative ẋ_o is computed analytically from ẇ_i, ȧ_i
and ẋ_i as the paper does below eq. (5) and eq. (8).

The gripper is sent to grasp a wire at its approach point (`approach`): its tip, or
a point behind the tip along the wire when the jaws close there
(controller.grip.grasp_behind_m); eq. (3) is evaluated there for a wire not held.
For the held wire, x in eq. (3) is where the gripper holds it: the tool point less
the grasp offset frozen when manipulation started (`held`, `hox`, `hoy`). A jaw
catches a tip up to a capture radius off its centre; measured from the tool point,
such a wire would sit in w_i's transition band for the whole move.

Two gates, set by the gripper sequencer, hold the transitions that the paper's
weights would otherwise make before the valve has switched (docs/design.md 7):
`grip_ok[i]` False keeps w_i = 0 (grasping, not manipulating, until the gripper is
closed). `a_gate[i]` overrides eq. (7): HOLD keeps a_i = 1 (wire i stays the target
until it is released); SKIP sets a_i = 0 — wire i's groove is occupied by another
wire (the chain passes on until that wire has been carried to its own groove), or
wire i is deferred while a lower-priority wire is in the jaws (only an escaped wire
interrupts the wire being handled: the paper's suspension).
"""

from __future__ import annotations

from cellctl.control.weights import region_sigma

FREE, HOLD, SKIP = 0, 1, 2   # a_gate values


class CompositeState:
    """Preallocated per-wire results of one evaluation (no allocation per step)."""

    __slots__ = ("a", "raw_a", "raw_w", "target", "w", "x_o", "xd_o")

    def __init__(self, n: int):
        self.w = [0.0] * n        # w_i as used in eq. (5) (after the grip gate)
        self.a = [0.0] * n        # a_i as used in eq. (8) (after the hold gate)
        self.raw_w = [0.0] * n    # eq. (4) itself
        self.raw_a = [0.0] * n    # eq. (7) itself
        self.target: int | None = None  # the dominant term of eq. (8) (Table I); None = x_r
        self.x_o = [0.0, 0.0]
        self.xd_o = [0.0, 0.0]


def evaluate(st: CompositeState, x: float, y: float, xd: float, yd: float,
             wires: list, wires_vel: list, grooves: list, home: tuple[float, float],
             grip_ok: list, a_gate: list,
             delta_I: float, kappa_I: float, delta_II: float, kappa_II: float,
             held: int = -1, hox: float = 0.0, hoy: float = 0.0,
             approach: list | None = None) -> None:
    """Eqs. (3)–(8) and ẋ_o into `st`. (x, y), (xd, yd): gripper image point and velocity;
    `approach`: where each wire is grasped (None: at its tip)."""
    if approach is None:
        approach = wires
    dI2, dII2 = delta_I * delta_I, delta_II * delta_II
    raw_w, raw_a, w_used, a_used = st.raw_w, st.raw_a, st.w, st.a
    P, Pd = 1.0, 0.0            # Π_{j<i}(1 − a_j) and its time derivative
    xo = yo = xdo = ydo = 0.0
    target, best = None, -1.0
    for i, ((wx, wy), (wvx, wvy), (gx, gy)) in enumerate(
            zip(wires, wires_vel, grooves, strict=True)):
        # eq. (3)-(4): grasp status of wire i. Outside the region (f_i ≥ 0) w_i = 0.
        if i == held:
            ex, ey = x - wx - hox, y - wy - hoy
        else:
            px, py = approach[i]
            ex, ey = x - px, y - py
        r2 = ex * ex + ey * ey
        if r2 >= dI2:
            w = 0.0
        else:
            sig, dsig = region_sigma(r2, delta_I, kappa_I)
            w = 1.0 - sig                               # eq. (4): w_i = 1 − σ(f_i)
        raw_w[i] = w
        if w > 0.0 and grip_ok[i]:
            wdot = -dsig * 2.0 * (ex * (xd - wvx) + ey * (yd - wvy))
            # eq. (5) and its derivative
            xc = w * gx + (1.0 - w) * wx
            yc = w * gy + (1.0 - w) * wy
            xcd = wdot * (gx - wx) + (1.0 - w) * wvx
            ycd = wdot * (gy - wy) + (1.0 - w) * wvy
        elif i == held:
            w = 0.0
            xc, yc, xcd, ycd = wx, wy, wvx, wvy
        else:
            w = 0.0          # not in the jaws: x_ci = x_i, the place to grasp it
            xc, yc, xcd, ycd = px, py, wvx, wvy
        w_used[i] = w
        # eq. (6)-(7): alignment status of wire i. Outside the region (h_i ≥ 0) a_i = 1.
        hx, hy = wx - gx, wy - gy
        r2 = hx * hx + hy * hy
        if r2 >= dII2:
            a, da = 1.0, 0.0
        else:
            a, da = region_sigma(r2, delta_II, kappa_II)   # eq. (7): a_i = σ(h_i)
        raw_a[i] = a
        gate = a_gate[i]
        if gate == FREE:
            adot = da * 2.0 * (hx * wvx + hy * wvy)
        elif gate == HOLD:
            a, adot = 1.0, 0.0
        else:
            a, adot = 0.0, 0.0
        a_used[i] = a
        # eq. (8): this wire's term of the nested product
        beta = P * a                        # the weight of x_ci in eq. (8)
        betad = Pd * a + P * adot
        if beta > best:
            target, best = i, beta
        xo += beta * xc
        yo += beta * yc
        xdo += betad * xc + beta * xcd
        ydo += betad * yc + beta * ycd
        P, Pd = P * (1.0 - a), Pd * (1.0 - a) - P * adot
    hx0, hy0 = home
    st.target = None if best <= P else target
    st.x_o[0] = xo + P * hx0
    st.x_o[1] = yo + P * hy0
    st.xd_o[0] = xdo + Pd * hx0
    st.xd_o[1] = ydo + Pd * hy0
