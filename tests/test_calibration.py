"""Calibration on synthetic data whose answer is known: checkerboard views rendered
through a known pinhole camera, and gripper points seen by the configured camera."""

import subprocess
import sys

import cv2
import numpy as np
import pytest

from cellctl.calibration import CalibrationError, calibrate_handeye, calibrate_intrinsics
from cellctl.config import load_config
from cellctl.model import VisualRobot

K_TRUE = np.array([[1500.0, 0, 652.0], [0, 1500.0, 498.0], [0, 0, 1]])


def board_view(rvec, tvec, cols=9, rows=6, sq=0.01, size=(1280, 1024)):
    """A white-bordered checkerboard seen through K_TRUE (squares as filled polygons)."""
    img = np.full(size[::-1], 40, np.uint8)
    corners = np.array([[-sq, -sq, 0], [(cols + 1) * sq, -sq, 0],
                        [(cols + 1) * sq, (rows + 1) * sq, 0], [-sq, (rows + 1) * sq, 0]])
    pts, _ = cv2.projectPoints(corners, rvec, tvec, K_TRUE, None)
    cv2.fillConvexPoly(img, np.round(pts.reshape(-1, 2) * 16).astype(np.int32), 235,
                       cv2.LINE_AA, shift=4)
    for i in range(cols + 1):
        for j in range(rows + 1):
            if (i + j) % 2:
                continue
            sqr = np.array([[i, j, 0], [i + 1, j, 0], [i + 1, j + 1, 0], [i, j + 1, 0]]) * sq
            p, _ = cv2.projectPoints(sqr - [sq, sq, 0], rvec, tvec, K_TRUE, None)
            cv2.fillConvexPoly(img, np.round(p.reshape(-1, 2) * 16).astype(np.int32), 15,
                               cv2.LINE_AA, shift=4)
    return cv2.GaussianBlur(img, (0, 0), 0.7)


@pytest.fixture(scope="module")
def views():
    rng = np.random.default_rng(4)
    out = []
    for _ in range(10):
        rvec = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), rng.uniform(-0.3, 0.3)])
        tvec = np.array([rng.uniform(-0.06, -0.02), rng.uniform(-0.05, -0.02),
                         rng.uniform(0.25, 0.35)])
        out.append(board_view(rvec, tvec))
    return out


def test_intrinsics_recovered_from_checkerboard_views(views):
    res = calibrate_intrinsics(views, (8, 5), 0.01)
    k = res["intrinsics"]
    assert k["fx_px"] == pytest.approx(1500, rel=0.01)
    assert k["fy_px"] == pytest.approx(1500, rel=0.01)
    assert abs(k["cx_px"] - 652) < 8 and abs(k["cy_px"] - 498) < 8
    assert res["reprojection_rms_px"] < 0.5 and len(res["views_used"]) >= 8


def test_intrinsics_needs_the_board(views):
    with pytest.raises(CalibrationError, match="found in 0 of 2 images"):
        calibrate_intrinsics([np.zeros((100, 100), np.uint8)] * 2, (8, 5), 0.01)


def test_handeye_recovers_the_camera_pose_and_config_reads_it(cfg, tmp_path, root):
    robot = VisualRobot.from_config(cfg)
    rng = np.random.default_rng(2)
    q, uv = [], []
    for _ in range(24):
        qi = robot.q_at_pixel(rng.uniform([150, 150], [1130, 900]), rng.choice([0.0, 0.015, 0.03]))
        q.append(qi)
        uv.append(robot.image_point(qi) + rng.normal(0, 0.3, 2))
    res = calibrate_handeye(cfg, np.array(q), np.array(uv))
    assert np.allclose(res["pose"]["position_m"], cfg.camera.pose.position_m, atol=2e-3)
    assert np.allclose(res["pose"]["rpy_rad"], cfg.camera.pose.rpy_rad, atol=5e-3)
    assert res["reprojection_rms_px"] < 0.6
    # through the CLI and into a config
    csv = tmp_path / "samples.csv"
    np.savetxt(csv, np.column_stack([q, uv]), delimiter=",", header="q0,q1,q2,u,v")
    out = tmp_path / "cam_cal.yaml"
    r = subprocess.run([sys.executable, "-m", "cellctl.cli", "calibrate", "handeye", str(csv),
                        "-o", str(out)], capture_output=True, text=True, cwd=root)
    assert r.returncode == 0, r.stderr
    text = (root / "config" / "sim.yaml").read_text()
    text = text.replace(
        "    rpy_rad: [3.1316, 0.012, 0.018]   # looking down, within a degree of plumb",
        f"    rpy_rad: [3.14159, 0.0, 0.0]\n  calibration_file: {out}")
    text = text.replace("recipes_dir: recipes", f"recipes_dir: {root / 'config' / 'recipes'}")
    cfg_file = tmp_path / "cell.yaml"
    cfg_file.write_text(text)
    merged = load_config(cfg_file)
    assert np.allclose(merged.camera.pose.rpy_rad, cfg.camera.pose.rpy_rad, atol=5e-3)


def test_handeye_rejects_too_few_samples(cfg):
    with pytest.raises(CalibrationError, match="at least 6"):
        calibrate_handeye(cfg, np.zeros((3, 3)), np.zeros((3, 2)))


def test_intrinsics_refuses_one_view_repeated_and_mixed_sizes(views):
    with pytest.raises(CalibrationError, match="same place in every view"):
        calibrate_intrinsics([views[0]] * 4, (8, 5), 0.01)
    with pytest.raises(CalibrationError, match="different sizes"):
        calibrate_intrinsics([views[0], views[1][:512, :640]], (8, 5), 0.01)
    with pytest.raises(CalibrationError, match="must be positive"):
        calibrate_intrinsics(views, (8, 5), 0.0)
