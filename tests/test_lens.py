"""Lens distortion: the detector reports pinhole pixels from a distorted image."""

import math

import cv2
import numpy as np
import pytest
from scenes import scene

from cellctl.vision.colors import ColorTable
from cellctl.vision.lens import LensModel
from cellctl.vision.pipeline import WireDetector

# Far stronger than the cell's 35 mm lens (whose distortion moves a tip by well under
# a pixel), so that leaving it out is visible at the tips' ~300 px from the centre.
K1, K2, P1, P2 = 6.0, 0.0, 0.002, -0.001


def _lens(cfg) -> LensModel:
    k = cfg.camera.intrinsics
    return LensModel(k.fx_px, k.fy_px, k.cx_px, k.cy_px, [K1, K2, P1, P2])


def test_distort_and_undistort_are_inverse(cfg):
    lens = _lens(cfg)
    rng = np.random.default_rng(1)
    pts = rng.uniform([0, 0], [1280, 1024], (200, 2))
    back = lens.undistort(lens.distort(pts))
    assert np.abs(back - pts).max() < 1e-3
    shifted = np.linalg.norm(lens.distort(pts) - pts, axis=1)
    assert shifted.max() > 5.0                      # the lens does move points
    nan = lens.undistort([[np.nan, np.nan], [640.0, 512.0]])
    assert np.isnan(nan[0]).all() and np.allclose(nan[1], [640.0, 512.0])


def test_no_distortion_means_no_lens_model(cfg):
    assert LensModel.from_config(cfg.camera) is None
    cam = cfg.camera.model_copy(update={"distortion": [0.1, 0.0, 0.0, 0.0, 0.0]})
    assert isinstance(LensModel.from_config(cam), LensModel)
    with pytest.raises(ValueError, match="at most 5"):
        LensModel(1.0, 1.0, 0.0, 0.0, [0.0] * 6)


def _distorted_image(bgr: np.ndarray, lens: LensModel) -> np.ndarray:
    """What the lens makes of a pinhole picture: each raw pixel samples the pinhole
    image where its ray lands."""
    h, w = bgr.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    src = lens.undistort(np.column_stack([xs.ravel(), ys.ravel()])).astype(np.float32)
    return cv2.remap(bgr, src[:, 0].reshape(h, w), src[:, 1].reshape(h, w),
                     cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def test_tips_from_a_distorted_image_land_on_the_pinhole_truth(cfg):
    cfg_bgr = cfg.model_copy(update={"camera": cfg.camera.model_copy(
        update={"pixel_format": "BGR8"})})
    recipe, _world, _renderer, frame = scene(cfg_bgr, seed=3)
    lens = _lens(cfg)
    raw = _distorted_image(frame.image, lens)
    colors = ColorTable.from_recipe(recipe)
    truth = frame.truth.tips_px
    err = {}
    for name, lm in (("pinhole", None), ("lens", lens)):
        # the sheath exit moves with the lens too; the detector re-locates it
        tips = WireDetector(colors, "BGR8", lens=lm).detect(raw)
        assert all(t.visible for t in tips)
        err[name] = [math.hypot(t.x - u, t.y - v) for t, (u, v) in zip(tips, truth,
                                                                        strict=True)]
    assert max(err["pinhole"]) > 2.0, err        # left out, the lens costs pixels
    assert max(err["lens"]) < 1.5, err           # taken in, the tips are pinhole again
