"""Lens distortion between the camera's raw pixels and the model's pinhole pixels.

The robot/camera model (cellctl.model.camera) is a pinhole: x = K·(X/Z, Y/Z). A
real lens bends that by OpenCV's radial–tangential model (k1 k2 p1 p2 k3, from
`cellctl calibrate intrinsics`). The detector works on the raw image, so its tips
are undistorted on the way out and the points it is given (predicted tips, the
gripper) are distorted on the way in; everything the controller sees, the recipe's
groove map included, is in pinhole pixels of the full-resolution image.

Undistorting a point is cv2.undistortPoints (an iterative inverse, run to
convergence); distorting one is the forward model, cv2.projectPoints of its
normalised ray. Both are per point, a few µs for a handful of tips: no image is
remapped.
"""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.config import CameraConfig

# undistortPoints' default 5 iterations leave ~0.01 px at a strong lens's corners
_ITERATE = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)


class LensModel:
    def __init__(self, fx: float, fy: float, cx: float, cy: float, distortion):
        coeffs = np.zeros(5)
        d = np.asarray(list(distortion), float).ravel()
        if d.size > 5:
            raise ValueError(f"camera.distortion: at most 5 coefficients (k1 k2 p1 p2 k3), "
                             f"got {d.size}")
        coeffs[: d.size] = d
        self.K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        self.dist = coeffs

    @classmethod
    def from_config(cls, cam: CameraConfig) -> LensModel | None:
        """None for a lens with no (or all-zero) distortion: nothing to convert."""
        if not any(cam.distortion):
            return None
        k = cam.intrinsics
        return cls(k.fx_px, k.fy_px, k.cx_px, k.cy_px, cam.distortion)

    def undistort(self, pts_px) -> np.ndarray:
        """Raw image pixels → pinhole pixels; (N, 2), NaN rows stay NaN."""
        p = np.asarray(pts_px, float).reshape(-1, 2)
        out = np.full_like(p, np.nan)
        ok = np.all(np.isfinite(p), axis=1)
        if ok.any():
            und = cv2.undistortPoints(p[ok].reshape(-1, 1, 2), self.K, self.dist, R=None,
                                      P=self.K, criteria=_ITERATE)
            out[ok] = und.reshape(-1, 2)
        return out

    def distort(self, pts_px) -> np.ndarray:
        """Pinhole pixels → raw image pixels; (N, 2), NaN rows stay NaN."""
        p = np.asarray(pts_px, float).reshape(-1, 2)
        out = np.full_like(p, np.nan)
        ok = np.all(np.isfinite(p), axis=1)
        if ok.any():
            q = p[ok]
            rays = np.column_stack([(q[:, 0] - self.K[0, 2]) / self.K[0, 0],
                                    (q[:, 1] - self.K[1, 2]) / self.K[1, 1],
                                    np.ones(len(q))])
            img, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), self.K, self.dist)
            out[ok] = img.reshape(-1, 2)
        return out
