"""The simulated camera: deterministic BayerBG8 frames with ground truth beside them."""

import cv2
import numpy as np
import pytest

from sim_backend.render import BAYER_CELLS, CameraRenderer, Lighting, mosaic
from sim_backend.scenarios import build
from sim_backend.world import SimWorld


@pytest.fixture(scope="module")
def scene(cfg):
    recipe = cfg.load_recipe()
    layout = build("exp1", cfg, recipe, 3).layout
    return recipe, layout, SimWorld(cfg, recipe, layout, seed=3)


def test_frames_are_raw_bayer_full_resolution_and_deterministic(cfg, scene):
    recipe, layout, world = scene
    a = CameraRenderer(cfg, recipe, layout, seed=5).render(world, 0.0)
    b = CameraRenderer(cfg, recipe, layout, seed=5).render(world, 0.0)
    c = CameraRenderer(cfg, recipe, layout, seed=6).render(world, 0.0)
    assert a.image.shape == (1024, 1280) and a.image.dtype == np.uint8
    assert a.pixel_format == "BayerBG8"
    assert np.array_equal(a.image, b.image) and not np.array_equal(a.image, c.image)
    assert a.truth.tips_px.shape == (4, 2) and a.truth.visible.all()
    assert np.allclose(a.truth.tips_px, world.tips_px())


def test_bayer_phase_matches_genicam_names():
    """A pure red image: BayerBG8 has R only at odd row, odd column."""
    bgr = np.zeros((4, 4, 3), np.uint8)
    bgr[..., 2] = 200
    raw = mosaic(bgr, "BayerBG8")
    assert raw[1, 1] == 200 and raw[0, 0] == 0 and raw[0, 1] == 0 and raw[1, 0] == 0
    for name, cells in BAYER_CELLS.items():
        r = mosaic(bgr, name)
        rr, rc = cells["R"]
        assert r[rr, rc] == 200 and r.sum() == 200 * 4, name
    # and an ROI keeps the full frame's phase
    out = np.zeros((4, 4), np.uint8)
    mosaic(bgr[1:, 1:], "BayerBG8", out[1:, 1:], origin=(1, 1))
    assert out[1, 1] == 200 and out[1, 2] == 0


def test_wire_colours_at_the_tips(cfg, scene):
    recipe, layout, world = scene
    f = CameraRenderer(cfg, recipe, layout, seed=1, lighting=Lighting(noise_dn=0)).render(world, 0)
    # GenICam BayerBG8 is OpenCV's BayerRG (OpenCV names the pattern from pixel (1, 1))
    bgr = cv2.cvtColor(f.image, cv2.COLOR_BayerRG2BGR)
    for i in range(len(f.truth.tips_px)):
        # a little back from the tip, along the wire, is its body colour
        pts = world.wire_points_xy(i)
        back = world.camera.project(np.r_[pts[-2], world.layout.z_m])
        d = back - f.truth.tips_px[i]
        p = f.truth.tips_px[i] + 10 * d / np.linalg.norm(d)
        b, g, r = bgr[round(p[1]), round(p[0])].astype(int)
        want = recipe.wires[i].display_rgb
        assert abs(r - want[0]) < 60 and abs(g - want[1]) < 60 and abs(b - want[2]) < 60, (
            recipe.wires[i].color, (r, g, b))


def test_the_gripper_occludes_what_is_under_it(cfg, scene):
    recipe, layout, world = scene
    r = CameraRenderer(cfg, recipe, layout, seed=1)
    tip = world.tips_xy()[0].copy()
    from cellctl.model.scara import ScaraArm

    world.data.qpos[0:3] = ScaraArm(world.arm_params).ik(tip[0], tip[1], 0.0005)
    import mujoco

    mujoco.mj_forward(world.model, world.data)
    f = r.render(world, 0.0)
    assert not f.truth.visible[0] and f.truth.visible[1:].all()


def test_each_frame_redraws_only_what_moved_and_looks_as_if_drawn_whole(cfg):
    """Through the first 1.5 s of experiment 1 (the arm reaching for Red, grasping it,
    carrying it), a renderer that keeps its last frame and redraws only what moved
    gives the picture a whole redraw gives — to within a few DN on a few edge pixels
    (a stripe's vertex may round to the next 1/16 px step without its centre line
    doing so) — and its box is smaller than the whole scene on most frames."""
    from cellctl.control.controller import TwoLevelController
    from cellctl.runtime.wires import FeedWires
    from cellctl.simrun import build_sim_loop
    from cellctl.vision.estimator import TipEstimator
    from sim_backend.camera_feed import CameraFeed
    from sim_backend.cell import SimCell

    recipe = cfg.load_recipe()
    cell = SimCell(cfg, recipe, "exp1")
    sc = cell.load(0)
    ctrl = TwoLevelController.from_config(cfg, recipe)
    feed = CameraFeed(cell.world, cfg.camera.fps, cfg.camera.latency_s, 0.0, 0.0,
                      np.random.default_rng(0))
    loop = build_sim_loop(cfg, ctrl, cell, FeedWires(feed, TipEstimator(4, 1 / 60)))
    loop.begin_cable(0.0)
    quiet = Lighting(noise_dn=0.0)
    kept = CameraRenderer(cfg, recipe, sc.layout, seed=1, lighting=quiet)
    whole = CameraRenderer(cfg, recipe, sc.layout, seed=1, lighting=quiet)
    boxes, worst, off_px = [], 0, 0
    world = cell.world
    while world.t < 1.5:
        if round(world.t * 1000) % 17 == 0:
            a = kept.render(world, world.t).image
            whole.redraw_all()
            b = whole.render(world, world.t).image
            d = np.abs(a.astype(int) - b.astype(int))
            worst, off_px = max(worst, int(d.max())), max(off_px, int((d > 1).sum()))
            boxes.append(kept.last_box)
        loop.tick(world.t)
    assert world.gripper_closed or any(e.kind == "grasped" for e in world.events)
    assert worst <= 12 and off_px <= 400, (worst, off_px)
    whole_area = whole.last_box[2] - whole.last_box[0]
    smaller = [b is None or (b[2] - b[0]) * (b[3] - b[1]) < 0.5 * whole_area
               * (whole.last_box[3] - whole.last_box[1]) for b in boxes[1:]]
    assert sum(smaller) >= 0.6 * len(smaller)
