"""Gain presets for eq. (10).

`paper`: the experiment section's α = 1, K_s = 0.1·I₃, K_p = 0.5·I₂ verbatim. The paper
does not state the units of its J (and so of K_p); on our SI/pixel model these numbers
give a 1 s time constant per move and saturate the torque at large errors. Kept so
that the paper's figures can be reproduced in shape.

`tuned`: our defaults for the SCARA of config/sim.yaml (20 px/mm, J ≈ 9·10³ px/rad):
- α = 15 /s with the commanded image speed limited to 1500 px/s (75 mm/s): a move
  settles in ~0.3 s instead of the paper's ~4 s, and the camera's lag (speed × 25 ms)
  stays within the grasp region δ_I, where docs/design.md 7 warns it would not at 2000 px/s.
- K_s ≈ M(q)·50 /s per axis: the sliding surface converges in ~20 ms, well under the
  camera period, and K_s·dt ≪ 2 so the 1 kHz discretisation stays stable.
- K_p = 3·10⁻⁷ N·m·rad/px²: Jᵀ K_p Δx ≈ 1 N·m at 400 px, a spring that helps without
  fighting the speed limit.
- k_g = 0.15 N·m ≥ the interaction torque b_e of a 3.7 N clamp pulling a wire a few mm
  off its path at the 0.45 m reach (the theorem's k_g ≥ b_e), smoothed over |s| < φ.
"""

from __future__ import annotations

import math

from cellctl.config import ControllerConfig
from cellctl.control.sliding import SlidingGains

PRESETS: dict[str, dict] = {
    "paper": {"alpha": 1.0, "Ks": (0.1, 0.1, 0.1), "Kp": (0.5, 0.5), "kg": 0.0,
              "v_max": math.inf},
    "tuned": {"alpha": 15.0, "Ks": (15.0, 2.5, 30.0), "Kp": (3e-7, 3e-7), "kg": 0.15,
              "v_max": 1500.0},
}


def resolve_gains(cc: ControllerConfig) -> SlidingGains:
    """The preset's values, overridden by any gain set explicitly in the config."""
    p = PRESETS[cc.preset]
    return SlidingGains(
        alpha=cc.alpha_per_s if cc.alpha_per_s is not None else p["alpha"],
        Ks=cc.K_s if cc.K_s is not None else p["Ks"],
        Kp=cc.K_p if cc.K_p is not None else p["Kp"],
        kg=cc.k_g if cc.k_g is not None else p["kg"],
        phi=cc.sgn_boundary,
        v_max=cc.v_max_px_s if cc.v_max_px_s is not None else p["v_max"],
        k_null=cc.k_null_per_s,
        z_work=cc.z_work_m,
        z_scale=cc.z_weight_scale,
    )
