"""3-axis SCARA arm: forward/inverse kinematics and the rigid-body dynamics of eq. (2).

Joints q = (θ1 shoulder, θ2 elbow, z prismatic), all about/along the vertical; SI units.
The quill + gripper (mass m3) moves in Z at the end of link 2 and turns with it.

    M(q) = [[a + 2b·cos θ2, d + b·cos θ2, 0],
            [d + b·cos θ2,  d,            0],
            [0,             0,           m3]]
    a = I1 + m1·lc1² + I2 + m2(l1² + lc2²) + I3 + m3(l1² + l2²)
    b = (m2·lc2 + m3·l2)·l1,   d = I2 + m2·lc2² + I3 + m3·l2²

C(q, q̇) is built from the Christoffel symbols of M, so Ṁ − 2C is skew-symmetric
(property iii of the paper); g(q) = (0, 0, m3·g0) because the arm turns in a
horizontal plane and only Z lifts a load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cellctl.config import RobotConfig


@dataclass(frozen=True)
class ScaraParams:
    l1: float
    l2: float
    m1: float
    m2: float
    m3: float
    lc1: float
    lc2: float
    I1: float
    I2: float
    I3: float
    base_x: float
    base_y: float
    g0: float
    tau_max: tuple[float, float, float]
    z_min: float
    z_max: float
    elbow_sign: float  # +1: elbow-right branch (θ2 > 0), -1: elbow-left

    @classmethod
    def from_config(cls, rc: RobotConfig) -> ScaraParams:
        return cls(
            l1=rc.link1.length_m, l2=rc.link2.length_m,
            m1=rc.link1.mass_kg, m2=rc.link2.mass_kg, m3=rc.z_mass_kg,
            lc1=rc.link1.com_m, lc2=rc.link2.com_m,
            I1=rc.link1.inertia_kgm2, I2=rc.link2.inertia_kgm2, I3=rc.z_inertia_kgm2,
            base_x=rc.base_xy_m[0], base_y=rc.base_xy_m[1], g0=rc.gravity_m_s2,
            tau_max=tuple(rc.tau_max), z_min=rc.z_range_m[0], z_max=rc.z_range_m[1],
            elbow_sign=1.0 if rc.elbow == "right" else -1.0,
        )

    def scaled(self, factors: dict[str, float]) -> ScaraParams:
        """A copy with some parameters multiplied (used by the simulator's model error)."""
        values = {k: getattr(self, k) * f for k, f in factors.items()}
        return ScaraParams(**{**self.__dict__, **values})


class ScaraArm:
    """Closed-form kinematics and dynamics; no I/O, no allocation in the scalar kernels."""

    def __init__(self, p: ScaraParams):
        self.p = p
        self.a = (p.I1 + p.m1 * p.lc1**2 + p.I2 + p.m2 * (p.l1**2 + p.lc2**2)
                  + p.I3 + p.m3 * (p.l1**2 + p.l2**2))
        self.b = (p.m2 * p.lc2 + p.m3 * p.l2) * p.l1
        self.d = p.I2 + p.m2 * p.lc2**2 + p.I3 + p.m3 * p.l2**2
        self.g3 = p.m3 * p.g0
        self.tau_max = np.array(p.tau_max, dtype=float)
        self.dyn = (self.a, self.b, self.d, p.m3, self.g3)  # the hot path's constants

    @classmethod
    def from_config(cls, rc: RobotConfig) -> ScaraArm:
        return cls(ScaraParams.from_config(rc))

    n_joints = 3

    # ---- kinematics -------------------------------------------------------------
    def fk(self, q) -> np.ndarray:
        """Tool point in the world frame, m."""
        p = self.p
        c1, s1 = math.cos(q[0]), math.sin(q[0])
        c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
        return np.array([p.base_x + p.l1 * c1 + p.l2 * c12,
                         p.base_y + p.l1 * s1 + p.l2 * s12, float(q[2])])

    def ik(self, x_m: float, y_m: float, z_m: float) -> np.ndarray:
        """Joint positions that put the tool point at (x, y, z) on the configured branch."""
        p = self.p
        dx, dy = x_m - p.base_x, y_m - p.base_y
        c2 = (dx * dx + dy * dy - p.l1**2 - p.l2**2) / (2 * p.l1 * p.l2)
        if not -1.0 <= c2 <= 1.0:
            raise ValueError(f"point ({x_m:.4f}, {y_m:.4f}) m is out of the arm's reach")
        q2 = p.elbow_sign * math.acos(c2)
        q1 = math.atan2(dy, dx) - math.atan2(p.l2 * math.sin(q2), p.l1 + p.l2 * math.cos(q2))
        return np.array([q1, q2, z_m])

    # ---- dynamics, eq. (2) ---------------------------------------------------------
    def mass_scalar(self, q1: float) -> tuple[float, float, float]:
        """(M11, M12, M22) of the planar block; M33 = m3 and the rest are zero."""
        bc = self.b * math.cos(q1)
        return self.a + 2.0 * bc, self.d + bc, self.d

    def mass(self, q) -> np.ndarray:
        m11, m12, m22 = self.mass_scalar(float(q[1]))
        return np.array([[m11, m12, 0.0], [m12, m22, 0.0], [0.0, 0.0, self.p.m3]])

    def coriolis(self, q, qd) -> np.ndarray:
        """C(q, q̇) in Christoffel form: C q̇ is the centripetal and Coriolis torque."""
        h = -self.b * math.sin(float(q[1]))
        return np.array([[h * qd[1], h * (qd[0] + qd[1]), 0.0],
                         [-h * qd[0], 0.0, 0.0],
                         [0.0, 0.0, 0.0]])

    def mass_dot(self, q, qd) -> np.ndarray:
        """Ṁ(q, q̇), for checking the skew-symmetry of Ṁ − 2C."""
        k = -self.b * math.sin(float(q[1])) * qd[1]
        return np.array([[2 * k, k, 0.0], [k, 0.0, 0.0], [0.0, 0.0, 0.0]])

    def gravity(self, q) -> np.ndarray:
        return np.array([0.0, 0.0, self.g3])

    def forward_dynamics(self, q, qd, tau) -> np.ndarray:
        """q̈ = M⁻¹(τ − C q̇ − g), for the nominal closed loop in tests."""
        m = self.mass(q)
        qd = np.asarray(qd, float)
        rhs = np.asarray(tau, float) - self.coriolis(q, qd) @ qd - self.gravity(q)
        return np.linalg.solve(m, rhs)
