"""Camera calibration: intrinsics from checkerboard images, and the camera's pose in
the robot's world frame from gripper positions and where they were seen ("hand-eye").

Both write a calibration file (YAML with `intrinsics:` and/or `pose:`, in the units
of config/sim.yaml's camera section) that a cell config names in
`camera.calibration_file`; load_config merges it over the camera section, so the
robot/camera model uses it.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import yaml

from cellctl.config import CellConfig
from cellctl.errors import CellctlError
from cellctl.model.camera import PinholeCamera
from cellctl.model.scara import ScaraArm


class CalibrationError(CellctlError, ValueError):
    pass


def calibrate_intrinsics(images: list[np.ndarray], board: tuple[int, int],
                         square_m: float) -> dict:
    """fx, fy, cx, cy (px) and distortion from ≥ 3 views of a checkerboard with
    `board` = (columns, rows) inner corners."""
    cols, rows = board
    obj = np.zeros((cols * rows, 3), np.float32)
    obj[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    obj_pts, img_pts, size, used = [], [], None, []
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    if not (square_m > 0):
        raise CalibrationError(f"square size {square_m} m: must be positive")
    if cols < 3 or rows < 3:
        raise CalibrationError(f"a {cols}x{rows} board: at least 3x3 inner corners")
    sizes = {img.shape[:2] for img in images}
    if len(sizes) > 1:
        raise CalibrationError(f"the images have different sizes {sorted(sizes)}: one camera, "
                               "one resolution")
    for k, img in enumerate(images):
        grey = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        size = grey.shape[::-1]
        ok, corners = cv2.findChessboardCorners(grey, (cols, rows))
        if not ok:
            continue
        corners = cv2.cornerSubPix(grey, corners, (7, 7), (-1, -1), crit)
        obj_pts.append(obj)
        img_pts.append(corners)
        used.append(k)
    if len(obj_pts) < 3:
        raise CalibrationError(f"the {cols}x{rows} checkerboard was found in {len(obj_pts)} "
                               f"of {len(images)} images; at least 3 are needed")
    centres = np.array([c.reshape(-1, 2).mean(axis=0) for c in img_pts])
    if len(np.unique(np.round(centres, 0), axis=0)) < 3:
        raise CalibrationError("the board is in the same place in every view: move or tilt "
                               "it between the images (at least 3 different views)")
    rms, K, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    if not np.isfinite(K).all() or rms > 2.0:
        raise CalibrationError(f"reprojection RMS {rms:.2f} px (more than 2 px): the views do "
                               "not determine the intrinsics; take sharper, more varied ones")
    if not (0 < K[0, 2] < size[0] and 0 < K[1, 2] < size[1]):
        raise CalibrationError(f"the principal point ({K[0, 2]:.0f}, {K[1, 2]:.0f}) lies "
                               "outside the image: a degenerate fit")
    return {"intrinsics": {"fx_px": float(K[0, 0]), "fy_px": float(K[1, 1]),
                           "cx_px": float(K[0, 2]), "cy_px": float(K[1, 2])},
            "distortion": [float(v) for v in dist.ravel()[:5]],
            "reprojection_rms_px": float(rms), "views_used": used}


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of cellctl.model.camera.rpy_matrix (R = Rz(yaw)·Ry(pitch)·Rx(roll))."""
    pitch = -math.asin(max(-1.0, min(1.0, R[2, 0])))
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def calibrate_handeye(cfg: CellConfig, q: np.ndarray, uv: np.ndarray) -> dict:
    """The camera pose in the world from joint positions q (N, 3) and the image points
    uv (N, 2) where the gripper's tool point was seen, with the intrinsics of `cfg`.
    Vary Z between samples: points in one plane leave the pose less well determined."""
    q, uv = np.ascontiguousarray(q, float), np.ascontiguousarray(uv, float)
    if q.ndim != 2 or q.shape[1] != 3 or uv.shape != (len(q), 2):
        raise CalibrationError(f"expected Nx3 joint positions and Nx2 image points, got "
                               f"{q.shape} and {uv.shape}")
    if len(q) < 6:
        raise CalibrationError(f"{len(q)} samples; at least 6 are needed (20 recommended)")
    if not (np.isfinite(q).all() and np.isfinite(uv).all()):
        raise CalibrationError("a sample has NaN or an infinite value")
    distinct = len(np.unique(np.round(np.hstack([q, uv]), 6), axis=0))
    if distinct < 6:
        raise CalibrationError(f"only {distinct} distinct samples of {len(q)}; move the arm "
                               "to at least 6 different poses")
    arm = ScaraArm.from_config(cfg.robot)
    pts = np.array([arm.fk(qi) for qi in q])
    spread_uv = uv.max(axis=0) - uv.min(axis=0)
    if min(spread_uv) < 0.2 * min(cfg.camera.width_px, cfg.camera.height_px):
        raise CalibrationError(f"the tool point spans only {spread_uv[0]:.0f} x "
                               f"{spread_uv[1]:.0f} px of the image; spread the poses over "
                               "at least a fifth of it in both directions")
    if np.ptp(pts[:, 2]) < 0.005:
        raise CalibrationError(f"Z varies by {1e3 * np.ptp(pts[:, 2]):.1f} mm only; vary it "
                               "by at least 5 mm between samples")
    cam = PinholeCamera.from_config(cfg.camera)
    ok, rvec, tvec = cv2.solvePnP(pts, uv, cam.K, None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError("solvePnP found no camera pose for these samples")
    R_cw, _ = cv2.Rodrigues(rvec)
    R_wc = R_cw.T
    position = (-R_wc @ tvec).ravel()
    proj, _ = cv2.projectPoints(pts, rvec, tvec, cam.K, None)
    err = np.linalg.norm(proj.reshape(-1, 2) - uv, axis=1)
    rms = float(np.sqrt(np.mean(err ** 2)))
    z_table = float(np.mean(pts[:, 2]))
    if position[2] <= z_table:
        raise CalibrationError(f"the fitted camera lies at z = {position[2]:.3f} m, not above "
                               f"the work plane (z = {z_table:.3f} m): the samples do not "
                               "determine the pose")
    if rms > 5.0:
        raise CalibrationError(f"reprojection RMS {rms:.1f} px (more than 5 px): the samples "
                               "or the intrinsics do not fit")
    return {"pose": {"position_m": [float(v) for v in position],
                     "rpy_rad": [float(v) for v in rpy_from_matrix(R_wc)]},
            "reprojection_rms_px": float(np.sqrt(np.mean(err ** 2))),
            "samples": len(q)}


def write(path: str | Path, result: dict, source: str) -> None:
    doc = {"schema": 1, "source": source}
    doc.update({k: v for k, v in result.items() if k in ("intrinsics", "pose", "distortion")})
    doc["quality"] = {k: v for k, v in result.items()
                      if k in ("reprojection_rms_px", "views_used", "samples")}
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False))


def read_samples(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A CSV of hand-eye samples: q0_rad,q1_rad,q2_m,u_px,v_px per line (# comments)."""
    try:
        data = np.loadtxt(path, delimiter=",", comments="#", ndmin=2)
    except (OSError, ValueError) as e:
        raise CalibrationError(f"{path}: cannot read samples: {e}") from None
    if data.shape[1] != 5:
        raise CalibrationError(f"{path}: {data.shape[1]} columns; expected "
                               f"q0_rad,q1_rad,q2_m,u_px,v_px")
    return data[:, :3], data[:, 3:]
