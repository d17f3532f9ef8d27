"""Calibrated pinhole camera above the work plane: world point → image pixel.

The camera frame is given by its position and roll-pitch-yaw in the world
(R_wc = Rz(yaw)·Ry(pitch)·Rx(roll)); a world point P is seen at
P_c = R_wcᵀ (P − p_c) and projected to u = fx·X_c/Z_c + cx, v = fy·Y_c/Z_c + cy
(u along image columns, v along rows, as OpenCV and the paper's pixel figures use).
"""

from __future__ import annotations

import math

import numpy as np

from cellctl.config import CameraConfig


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1.0]])
    ry = np.array([[cp, 0, sp], [0, 1.0, 0], [-sp, 0, cp]])
    rx = np.array([[1.0, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


class PinholeCamera:
    def __init__(self, fx: float, fy: float, cx: float, cy: float,
                 position_m, rpy_rad, width_px: int = 1280, height_px: int = 1024):
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        self.width_px, self.height_px = int(width_px), int(height_px)
        self.position = np.asarray(position_m, dtype=float)
        self.R_wc = rpy_matrix(*rpy_rad)
        self.R_cw = self.R_wc.T  # world → camera
        # Row-major floats for the scalar kernels.
        self.r = tuple(float(v) for v in self.R_cw.ravel())

    @classmethod
    def from_config(cls, cc: CameraConfig) -> PinholeCamera:
        i = cc.intrinsics
        return cls(i.fx_px, i.fy_px, i.cx_px, i.cy_px, cc.pose.position_m, cc.pose.rpy_rad,
                   cc.width_px, cc.height_px)

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    def to_camera(self, p_world) -> np.ndarray:
        return self.R_cw @ (np.asarray(p_world, float) - self.position)

    def project(self, p_world) -> np.ndarray:
        """World point(s) (..., 3) → pixels (..., 2)."""
        pw = np.asarray(p_world, float)
        pc = (pw - self.position) @ self.R_cw.T
        z = pc[..., 2]
        if np.any(z <= 0):
            raise ValueError("point behind the camera")
        return np.stack([self.fx * pc[..., 0] / z + self.cx,
                         self.fy * pc[..., 1] / z + self.cy], axis=-1)

    def backproject(self, u: float, v: float, plane_z_m: float) -> np.ndarray:
        """The world point on the horizontal plane z = plane_z_m seen at pixel (u, v)."""
        ray = self.R_wc @ np.array([(u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0])
        if abs(ray[2]) < 1e-12:
            raise ValueError("ray parallel to the plane")
        lam = (plane_z_m - self.position[2]) / ray[2]
        if lam <= 0:
            raise ValueError("plane behind the camera")
        return self.position + lam * ray

    def px_per_m(self, plane_z_m: float = 0.0) -> float:
        """Mean image scale on a horizontal plane, px/m (for converting tolerances)."""
        depth = abs(self.position[2] - plane_z_m)
        return 0.5 * (self.fx + self.fy) / depth
