"""The sliding vector (9), the torque law with dynamic compensation (10) and V (12).

    q̇_r = J⁺ (ẋ_o − sat(αΔx)) + (I − J⁺J) q̇_n         reference velocity
    s   = q̇ − q̇_r                                        (9)
    τ   = −K_s s − Jᵀ K_p Δx − k_g sgn(s)
          + M(q) q̈_r + C(q̇, q) q̇_r + g(q)                (10)
    V   = ½ sᵀ M(q) s + ½ Δxᵀ K_p Δx                      (12)

Two additions to the paper, both keeping its proof (14) intact:
- sat(αΔx) limits the commanded image speed to v_max (α|Δx| otherwise); since
  sat(αΔx) is parallel to Δx, the term −α·ΔxᵀK_pΔx of (14) becomes
  −sat(αΔx)ᵀK_pΔx ≤ 0. With v_max = ∞ this is exactly eq. (9).
- q̇_n = (0, 0, −k_n (z − z_work)) projected into the null space of J holds the
  redundant Z axis at its working height; J(I − J⁺J) = 0, so Δẋ = J s − sat(αΔx)
  as in the paper and (14) is unchanged.
- J⁺ is the right inverse weighted by W = diag(1, 1, z_scale²):
  J⁺_W = W⁻¹Jᵀ(JW⁻¹Jᵀ)⁻¹. The plain Jᵀ(JJᵀ)⁻¹ weighs radians against metres and
  sends ~6 % of every image move into Z (90 mm/s of Z for 1500 px/s); weighting Z
  as if in millimetres (z_scale = 1000) keeps it at its working height. The proof
  needs only J J⁺ = I and J(I − J⁺J) = 0, which every weighted right inverse has.
  It is computed in scaled joints q̃ = (θ1, θ2, z_scale·z), where it is the plain one.
sgn(s) is the sign function smoothed inside a boundary layer |s| < φ (against
chattering at 1 kHz); sᵀ·sat(s/φ) ≥ 0 keeps the k_g term dissipative.

q̈_r is analytic given ẍ_o: with e = v_r − J q̇_n, G = (JJᵀ)⁻¹ and J⁺ = JᵀG,
    q̈_r = q̈_n + J̇ᵀGe + J⁺[ė − J J̇ᵀGe − J̇ J⁺e]
(the derivative of J⁺ = Jᵀ(JJᵀ)⁻¹). ẍ_o, which the paper notes needs an observer,
comes from a filtered derivative of the analytic ẋ_o (cellctl.control.controller).
"""

from __future__ import annotations

import math

from cellctl.model.visual_robot import damp_near_singular


class SlidingGains:
    __slots__ = ("Kp", "Ks", "alpha", "k_null", "kg", "packed", "phi", "v_max", "z_scale",
                 "z_work")

    def __init__(self, alpha: float, Ks, Kp, kg: float, phi: float, v_max: float,
                 k_null: float, z_work: float, z_scale: float = 1000.0):
        self.alpha = float(alpha)
        self.Ks = tuple(float(v) for v in Ks)
        self.Kp = tuple(float(v) for v in Kp)
        self.kg = float(kg)
        self.phi = float(phi)
        self.v_max = float(v_max)
        self.k_null = float(k_null)
        self.z_work = float(z_work)
        self.z_scale = float(z_scale)

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)
        if name in ("Ks", "Kp", "kg", "phi") and all(
                hasattr(self, k) for k in ("Ks", "Kp", "kg", "phi")):
            # (K_s0, K_s1, K_s2, K_p0, K_p1, k_g, 1/φ): one tuple read in the hot path
            object.__setattr__(self, "packed", (*self.Ks, *self.Kp, self.kg, 1.0 / self.phi))

def sliding_torque(gn: SlidingGains, arm, q1: float, q2: float, qd0: float, qd1: float,
                   qd2: float, x0: float, x1: float, J, Jd, xdot0: float, xdot1: float,
                   x_o, xd_o, xdd_o) -> tuple:
    """Eqs. (9), (10), (12), in plain floats (q0 does not enter: the arm turns freely).
    J, J̇: row-major 6-tuples; x_o, ẋ_o, ẍ_o: 2-sequences. Returns
    (tau0, tau1, tau2, s0, s1, s2, V, dx0, dx1). `arm` supplies M, C and g."""
    J00, J01, J02u, J10, J11, J12u = J
    Jd00, Jd01, Jd02, Jd10, Jd11, Jd12 = Jd
    # Scaled joints q̃ = (θ1, θ2, z_scale·z): J̃ = J·diag(1, 1, 1/z_scale).
    zs = gn.z_scale
    J02, J12 = J02u / zs, J12u / zs
    Jd02, Jd12 = Jd02 / zs, Jd12 / zs
    # Δx = x − x_o and Δẋ
    dx0, dx1 = x0 - x_o[0], x1 - x_o[1]
    ddx0, ddx1 = xdot0 - xd_o[0], xdot1 - xd_o[1]
    # sat(αΔx) and its time derivative
    al = gn.alpha
    nrm = math.sqrt(dx0 * dx0 + dx1 * dx1)
    if al * nrm <= gn.v_max:
        sg0, sg1 = al * dx0, al * dx1
        sgd0, sgd1 = al * ddx0, al * ddx1
    else:
        k = gn.v_max / nrm
        proj = (dx0 * ddx0 + dx1 * ddx1) / (nrm * nrm)
        sg0, sg1 = k * dx0, k * dx1
        sgd0, sgd1 = k * (ddx0 - dx0 * proj), k * (ddx1 - dx1 * proj)
    # Image-space reference velocity v_r = ẋ_o − sat(αΔx) and its derivative
    vr0, vr1 = xd_o[0] - sg0, xd_o[1] - sg1
    vrd0, vrd1 = xdd_o[0] - sgd0, xdd_o[1] - sgd1
    # Null-space velocity that holds Z at its working height (scaled joints)
    qn2 = -gn.k_null * (q2 - gn.z_work) * zs
    qnd2 = -gn.k_null * qd2 * zs
    # e = v_r − J q̇_n, ė = v̇_r − J̇ q̇_n − J q̈_n
    e0, e1 = vr0 - J02 * qn2, vr1 - J12 * qn2
    ed0 = vrd0 - Jd02 * qn2 - J02 * qnd2
    ed1 = vrd1 - Jd12 * qn2 - J12 * qnd2
    # G = (JJᵀ)⁻¹
    a = J00 * J00 + J01 * J01 + J02 * J02
    b = J00 * J10 + J01 * J11 + J02 * J12
    c = J10 * J10 + J11 * J11 + J12 * J12
    a, c = damp_near_singular(a, b, c)
    det = a * c - b * b
    idet = 1.0 / det if det != 0.0 else math.nan  # underflowed J: the output stage faults
    g00, g01, g11 = c * idet, -b * idet, a * idet
    # q̇_r = q̇_n + Jᵀ G e
    ge0, ge1 = g00 * e0 + g01 * e1, g01 * e0 + g11 * e1
    p0 = J00 * ge0 + J10 * ge1
    p1 = J01 * ge0 + J11 * ge1
    p2 = J02 * ge0 + J12 * ge1
    qr0, qr1, qr2 = p0, p1, (qn2 + p2) / zs
    # q̈_r = q̈_n + J̇ᵀGe + JᵀG[ė − J(J̇ᵀGe) − J̇ p]
    m0 = Jd00 * ge0 + Jd10 * ge1
    m1 = Jd01 * ge0 + Jd11 * ge1
    m2 = Jd02 * ge0 + Jd12 * ge1
    z0 = ed0 - (J00 * m0 + J01 * m1 + J02 * m2) - (Jd00 * p0 + Jd01 * p1 + Jd02 * p2)
    z1 = ed1 - (J10 * m0 + J11 * m1 + J12 * m2) - (Jd10 * p0 + Jd11 * p1 + Jd12 * p2)
    gz0, gz1 = g00 * z0 + g01 * z1, g01 * z0 + g11 * z1
    qrd0 = m0 + J00 * gz0 + J10 * gz1
    qrd1 = m1 + J01 * gz0 + J11 * gz1
    qrd2 = (qnd2 + m2 + J02 * gz0 + J12 * gz1) / zs
    # eq. (9)
    s0, s1, s2 = qd0 - qr0, qd1 - qr1, qd2 - qr2
    # eq. (2) terms of the nominal model, closed form (cellctl.model.scara: a, b, d, m3, g)
    ma, mb, md, M33, g3 = arm.dyn
    bc = mb * math.cos(q1)
    M11, M12, M22 = ma + 2.0 * bc, md + bc, md
    h = -mb * math.sin(q1)
    # eq. (10); sgn(s) smoothed as sat(s/φ)
    Ks0, Ks1, Ks2, Kp0, Kp1, kg, iphi = gn.packed
    kp0, kp1 = Kp0 * dx0, Kp1 * dx1
    g0, g1, g2 = s0 * iphi, s1 * iphi, s2 * iphi
    g0 = 1.0 if g0 > 1.0 else (-1.0 if g0 < -1.0 else g0)
    g1 = 1.0 if g1 > 1.0 else (-1.0 if g1 < -1.0 else g1)
    g2 = 1.0 if g2 > 1.0 else (-1.0 if g2 < -1.0 else g2)
    tau0 = (-Ks0 * s0 - (J00 * kp0 + J10 * kp1) - kg * g0
            + M11 * qrd0 + M12 * qrd1 + h * qd1 * qr0 + h * (qd0 + qd1) * qr1)
    tau1 = (-Ks1 * s1 - (J01 * kp0 + J11 * kp1) - kg * g1
            + M12 * qrd0 + M22 * qrd1 - h * qd0 * qr0)
    tau2 = (-Ks2 * s2 - (J02u * kp0 + J12u * kp1) - kg * g2
            + M33 * qrd2 + g3)
    # eq. (12)
    V = 0.5 * (s0 * (M11 * s0 + M12 * s1) + s1 * (M12 * s0 + M22 * s1) + M33 * s2 * s2
               + dx0 * kp0 + dx1 * kp1)
    return tau0, tau1, tau2, s0, s1, s2, V, dx0, dx1
