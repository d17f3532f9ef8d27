"""Region functions (eqs. 3, 6) and weighting functions (eqs. 4, 7).

Both weights share one shape. With r² the squared distance, δ the region radius,
κ ∈ (0, 1) and c = (κδ)² − δ² < 0, the paper writes for f = r² − δ²:

    σ(f) = {min[0, min(0, f)⁴ − c⁴]}⁴ / c¹⁶

σ = 1 outside the region (r ≥ δ), σ = 0 deep inside (r ≤ κδ), and the transition is
C² (the paper picks the 4th power for that). Then

    w_i = 1 − σ(f_i)      eq. (4): 1 when the gripper holds wire i
    a_i = σ(h_i)          eq. (7): 1 while wire i is away from its groove

Each function also returns dσ/d(r²), so that ẇ_i and ȧ_i (and so ẋ_o) are
computed analytically: dσ/df = 16·u³·f³ / c¹⁶ with u = f⁴ − c⁴, inside the band.
"""

from __future__ import annotations


def region(r2: float, delta: float) -> float:
    """f_i of eq. (3) (or h_i of eq. (6)): squared distance minus δ²."""
    return r2 - delta * delta


def region_sigma(r2: float, delta: float, kappa: float) -> tuple[float, float]:
    """σ of eqs. (4)/(7) and dσ/d(r²). Plain floats: called 2N times per 1 kHz step."""
    f = r2 - delta * delta                  # eq. (3)/(6)
    if f >= 0.0:
        return 1.0, 0.0
    c = (kappa * delta) ** 2 - delta * delta
    c4 = c * c * c * c
    f3 = f * f * f
    u = f3 * f - c4
    if u >= 0.0:                            # r ≤ κδ
        return 0.0, 0.0
    c16 = c4 * c4 * c4 * c4
    u3 = u * u * u
    return u3 * u / c16, 16.0 * u3 * f3 / c16


def grasp_weight(r2: float, delta_I: float, kappa_I: float) -> tuple[float, float]:
    """w_i of eq. (4) and dw_i/d(r²), r² = ‖x − x_i‖²."""
    s, ds = region_sigma(r2, delta_I, kappa_I)
    return 1.0 - s, -ds


def align_weight(r2: float, delta_II: float, kappa_II: float) -> tuple[float, float]:
    """a_i of eq. (7) and da_i/d(r²), r² = ‖x_i − x_di‖²."""
    return region_sigma(r2, delta_II, kappa_II)
