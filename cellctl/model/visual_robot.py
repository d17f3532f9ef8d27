"""The robot as the controller sees it: joints → gripper image point, eq. (1).

x = π(FK(q)) is the gripper's tool point in pixels; J(q) = ∂x/∂q (2×3) is the image
Jacobian of eq. (1), J̇ its time derivative and J⁺ = Jᵀ(JJᵀ)⁻¹ its pseudo-inverse,
all in closed form. The Z axis is redundant in image space (it only changes the
perspective scale a little): the controller holds it at its working height with
a null-space term (cellctl.control.sliding).

`image_kinematics` is the scalar kernel the 1 kHz loop calls: plain floats in,
a tuple of floats out — no numpy, no allocation beyond the tuple.
"""

from __future__ import annotations

import math

import numpy as np

from cellctl.config import CellConfig
from cellctl.model.camera import PinholeCamera
from cellctl.model.scara import ScaraArm


class VisualRobot:
    def __init__(self, arm: ScaraArm, camera: PinholeCamera):
        self.arm = arm
        self.camera = camera
        self.n = arm.n_joints
        self.tau_max = arm.tau_max
        p = arm.p
        self._l1, self._l2, self._bx, self._by = p.l1, p.l2, p.base_x, p.base_y
        self._c = tuple(float(v) for v in camera.position)

    @classmethod
    def from_config(cls, cfg: CellConfig) -> VisualRobot:
        return cls(ScaraArm.from_config(cfg.robot), PinholeCamera.from_config(cfg.camera))

    # ---- the scalar kernel ------------------------------------------------------
    def image_kinematics(self, q0: float, q1: float, q2: float,
                         qd0: float, qd1: float, qd2: float) -> tuple:
        """(u, v, J (6, row-major), J̇ (6, row-major), u̇, v̇) at (q, q̇)."""
        l1, l2 = self._l1, self._l2
        c1, s1 = math.cos(q0), math.sin(q0)
        c12, s12 = math.cos(q0 + q1), math.sin(q0 + q1)
        w12 = qd0 + qd1
        # Tool point and its Jacobian dP/dq in the world (rows X, Y; Z is q2 itself).
        px = self._bx + l1 * c1 + l2 * c12 - self._c[0]
        py = self._by + l1 * s1 + l2 * s12 - self._c[1]
        pz = q2 - self._c[2]
        ax0, ax1 = -l1 * s1 - l2 * s12, -l2 * s12
        ay0, ay1 = l1 * c1 + l2 * c12, l2 * c12
        # d/dt of dP/dq
        bx0, bx1 = -l1 * c1 * qd0 - l2 * c12 * w12, -l2 * c12 * w12
        by0, by1 = -l1 * s1 * qd0 - l2 * s12 * w12, -l2 * s12 * w12
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self.camera.r
        # Camera coordinates, their Jacobian A = R dP/dq and Ȧ = R d/dt(dP/dq).
        X = r00 * px + r01 * py + r02 * pz
        Y = r10 * px + r11 * py + r12 * pz
        Z = r20 * px + r21 * py + r22 * pz
        aX0, aX1, aX2 = r00 * ax0 + r01 * ay0, r00 * ax1 + r01 * ay1, r02
        aY0, aY1, aY2 = r10 * ax0 + r11 * ay0, r10 * ax1 + r11 * ay1, r12
        aZ0, aZ1, aZ2 = r20 * ax0 + r21 * ay0, r20 * ax1 + r21 * ay1, r22
        dX0, dX1 = r00 * bx0 + r01 * by0, r00 * bx1 + r01 * by1
        dY0, dY1 = r10 * bx0 + r11 * by0, r10 * bx1 + r11 * by1
        dZ0, dZ1 = r20 * bx0 + r21 * by0, r20 * bx1 + r21 * by1
        Xd = aX0 * qd0 + aX1 * qd1 + aX2 * qd2
        Yd = aY0 * qd0 + aY1 * qd1 + aY2 * qd2
        Zd = aZ0 * qd0 + aZ1 * qd1 + aZ2 * qd2
        # A point at or behind the camera has no image: NaN, which the output stage rejects.
        iz = 1.0 / Z if Z > 1e-9 else math.nan
        fx, fy = self.camera.fx, self.camera.fy
        xn, yn = X * iz, Y * iz  # normalised image coordinates
        xnd, ynd = (Xd - xn * Zd) * iz, (Yd - yn * Zd) * iz
        fiz = fx * iz
        giz = fy * iz
        # J_uj = fx/Z (A_Xj − xn A_Zj);  J_vj = fy/Z (A_Yj − yn A_Zj)
        J00, J01, J02 = fiz * (aX0 - xn * aZ0), fiz * (aX1 - xn * aZ1), fiz * (aX2 - xn * aZ2)
        J10, J11, J12 = giz * (aY0 - yn * aZ0), giz * (aY1 - yn * aZ1), giz * (aY2 - yn * aZ2)
        # J̇_uj = fx/Z (Ȧ_Xj − ẋn A_Zj − xn Ȧ_Zj) − J_uj Ż/Z   (Ȧ of column 2 is zero)
        zr = Zd * iz
        Jd00 = fiz * (dX0 - xnd * aZ0 - xn * dZ0) - J00 * zr
        Jd01 = fiz * (dX1 - xnd * aZ1 - xn * dZ1) - J01 * zr
        Jd02 = fiz * (-xnd * aZ2) - J02 * zr
        Jd10 = giz * (dY0 - ynd * aZ0 - yn * dZ0) - J10 * zr
        Jd11 = giz * (dY1 - ynd * aZ1 - yn * dZ1) - J11 * zr
        Jd12 = giz * (-ynd * aZ2) - J12 * zr
        u = fx * xn + self.camera.cx
        v = fy * yn + self.camera.cy
        return (u, v, (J00, J01, J02, J10, J11, J12), (Jd00, Jd01, Jd02, Jd10, Jd11, Jd12),
                fx * xnd, fy * ynd)

    # ---- the docs/design.md 3.4 model API (numpy, for everyone but the hot path) ----
    def _k(self, q, qd=(0.0, 0.0, 0.0)):
        q = [float(v) for v in q]
        qd = [float(v) for v in qd]
        return self.image_kinematics(q[0], q[1], q[2], qd[0], qd[1], qd[2])

    def image_point(self, q) -> np.ndarray:
        u, v, *_ = self._k(q)
        return np.array([u, v])

    def jacobian(self, q) -> np.ndarray:
        return np.array(self._k(q)[2]).reshape(2, 3)

    def jacobian_dot(self, q, qd) -> np.ndarray:
        return np.array(self._k(q, qd)[3]).reshape(2, 3)

    def jacobian_pinv(self, q) -> np.ndarray:
        """J⁺ = Jᵀ(JJᵀ)⁻¹ in closed form (3×2)."""
        return np.array(pinv_2x3(self._k(q)[2])).reshape(3, 2)

    def mass(self, q) -> np.ndarray:
        return self.arm.mass(q)

    def coriolis(self, q, qd) -> np.ndarray:
        return self.arm.coriolis(q, qd)

    def gravity(self, q) -> np.ndarray:
        return self.arm.gravity(q)

    def q_at_pixel(self, x_px, z_m: float) -> np.ndarray:
        """Joint positions that put the tool point, at height z, on pixel x (for placing)."""
        p = self.camera.backproject(float(x_px[0]), float(x_px[1]), z_m)
        return self.arm.ik(p[0], p[1], z_m)


def pinv_2x3(J: tuple) -> tuple:
    """J⁺ = Jᵀ(JJᵀ)⁻¹ of a full-row-rank 2×3 (row-major in, 3×2 row-major out)."""
    J00, J01, J02, J10, J11, J12 = J
    a = J00 * J00 + J01 * J01 + J02 * J02
    b = J00 * J10 + J01 * J11 + J02 * J12
    c = J10 * J10 + J11 * J11 + J12 * J12
    a, c = damp_near_singular(a, b, c)
    det = a * c - b * b
    if det == 0.0:
        raise ValueError("image Jacobian has no full row rank")
    i00, i01, i11 = c / det, -b / det, a / det
    return (J00 * i00 + J10 * i01, J00 * i01 + J10 * i11,
            J01 * i00 + J11 * i01, J01 * i01 + J11 * i11,
            J02 * i00 + J12 * i01, J02 * i01 + J12 * i11)


# det(JJᵀ)/trace² is ¼ for orthogonal rows of equal length and 0 at a singularity
# (stretched arm). Below this ratio JJᵀ is damped (damped least squares) instead of
# inverted exactly; the whole image of config/sim.yaml stays far above it (≥ 0.07).
SINGULAR_RATIO = 1e-4


def damp_near_singular(a: float, b: float, c: float) -> tuple[float, float]:
    """Diagonal of JJᵀ = [[a, b], [b, c]], damped by λ² only near a singularity."""
    tr = a + c
    if a * c - b * b >= SINGULAR_RATIO * tr * tr:
        return a, c
    lam2 = SINGULAR_RATIO * tr + 1e-12
    return a + lam2, c + lam2
