"""Vision on rendered frames of the simulated cell, and the tip estimator."""

import math
from pathlib import Path

import numpy as np
import pytest

from cellctl.vision.bayer import ImageFormatError, bin2x2, demosaic, pattern_name
from cellctl.vision.colors import ColorTable, ColorTableError
from cellctl.vision.estimator import TipEstimator
from cellctl.vision.pipeline import WireDetector
from sim_backend.render import CameraRenderer, Lighting, mosaic
from sim_backend.scenarios import build
from sim_backend.world import SimWorld

LIGHTS = [Lighting(), Lighting(gain=0.7), Lighting(gain=1.3),
          Lighting(white_balance=(1.2, 1.0, 0.85)),
          Lighting(white_balance=(0.85, 1.0, 1.2), gain=1.15),
          Lighting(noise_dn=3.0, blur_px=1.2)]    # more sensor noise, a softer lens


def test_genicam_bayer_names_against_a_known_frame():
    """A frame of four colour patches, mosaicked as each GenICam pattern, comes back."""
    bgr = np.zeros((8, 8, 3), np.uint8)
    bgr[:4, :4] = (30, 40, 200)     # red
    bgr[:4, 4:] = (40, 180, 40)     # green
    bgr[4:, :4] = (190, 60, 30)     # blue
    bgr[4:, 4:] = (220, 220, 220)   # white
    for short in ("BG", "RG", "GB", "GR"):
        name = pattern_name(short)
        raw = mosaic(bgr, name)
        back = demosaic(raw, name)
        assert np.abs(back[1:3, 1:3].astype(int) - (30, 40, 200)).max() < 12, name
        b = bin2x2(raw, name)
        assert np.abs(b[0, 0].astype(int) - (30, 40, 200)).max() <= 1, name
        assert np.abs(b[3, 3].astype(int) - (220, 220, 220)).max() <= 1, name


def test_bad_images_are_named_errors(cfg):
    det = WireDetector(ColorTable.from_recipe(cfg.load_recipe()), "BayerBG8")
    with pytest.raises(ImageFormatError, match="single-channel"):
        det.detect(np.zeros((10, 10, 3), np.uint8))
    with pytest.raises(ImageFormatError, match="8-bit"):
        det.detect(np.zeros((10, 10), np.uint16))
    with pytest.raises(ImageFormatError, match="unknown Bayer pattern"):
        pattern_name("XY")


@pytest.fixture(scope="module")
def frames(cfg):
    recipe = cfg.load_recipe()
    out = []
    for seed in range(4):
        layout = build("random", cfg, recipe, seed).layout
        world = SimWorld(cfg, recipe, layout, seed=seed)
        for k, light in enumerate(LIGHTS):
            out.append(CameraRenderer(cfg, recipe, layout, seed=10 * seed + k,
                                      lighting=light).render(world, 0.0))
    return recipe, out


def test_every_colour_found_and_tips_accurate_over_lighting(cfg, frames):
    """The issue's targets on the tips the estimator is given (at or above
    vision.min_confidence): ≤ 1 px RMS, ≤ 3 px worst; every wire found, and hardly any
    reported unsure (an unsure tip may be off: that is what its confidence says)."""
    recipe, fs = frames
    errs = {"re-acquire": [], "tracking": []}
    unsure = 0
    for f in fs:
        det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                           sheath_px=cfg.sim.sheath_exit_px)
        full = det.detect(f.image)
        tracked = det.detect(f.image, predicted=f.truth.tips_px + 4.0)
        for mode, tips in (("re-acquire", full), ("tracking", tracked)):
            assert [t.color for t in tips] == recipe.colors
            assert all(t.visible for t in tips), mode   # colour identity: every wire found
            for t, (u, v), hidden in zip(tips, f.truth.tips_px, f.truth.covered, strict=True):
                if hidden:
                    continue
                if t.confidence < cfg.vision.min_confidence:
                    unsure += 1
                    continue
                errs[mode].append(math.hypot(t.x - u, t.y - v))
    for mode, e in errs.items():
        e = np.array(e)
        assert np.sqrt(np.mean(e ** 2)) <= 1.0 and e.max() <= 3.0, (mode, e.max())
    assert unsure <= 0.03 * sum(len(e) for e in errs.values())


def test_tracking_windows_give_the_same_tips(cfg, frames):
    recipe, fs = frames
    f = fs[0]
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                       sheath_px=cfg.sim.sheath_exit_px)
    full = det.detect(f.image)
    tracked = det.detect(f.image, predicted=f.truth.tips_px + 6.0)
    assert det.last_reacquired == []
    for a, b in zip(full, tracked, strict=True):
        assert math.hypot(a.x - b.x, a.y - b.y) < 1.0


def test_a_tip_at_the_image_edge_is_tracked_in_its_clipped_window(cfg):
    """Random cable 33: Black's tip lies 9 px from the bottom of the picture. Its
    window is cut by the image's edge, which is not where the wire enters the window:
    no whole-frame re-acquire (~8 ms) for it."""
    from scenes import scene

    recipe, _world, _r, f = scene(cfg, 33, render_seed=3300)
    assert f.truth.tips_px[3][1] > 1024 - 12
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                       sheath_px=cfg.sim.sheath_exit_px)
    det.detect(f.image)
    tips = det.detect(f.image, predicted=f.truth.tips_px + 4.0)
    assert det.last_reacquired == []
    u, v = f.truth.tips_px[3]
    assert math.hypot(tips[3].x - u, tips[3].y - v) < 1.5


def _white_under_another(cfg):
    """Random cable 1 and White's body: the scene, truth, White's index, a fresh
    detector (one whole frame seen) and White's body points in pixels."""
    from scenes import scene

    recipe, world, r, f = scene(cfg, 1)
    i = 1
    body = r.camera.project(np.column_stack([world.wire_points_xy(i),
                                             np.full(len(world.wire_points_xy(i)), 0.0005)]))

    def detector():
        d = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                         sheath_px=cfg.sim.sheath_exit_px)
        d.detect(f.image)
        return d

    return f, i, detector, body


def test_a_tracked_end_under_another_wire_is_looked_for_beyond_it(cfg):
    """Unseen cable 57070: Green, seated, was pulled out of its groove under Black;
    tracked where it was seated, its window showed it running under Black and the end
    there (0.3, never sure) stood for good while its own end lay 100 px on, in the
    open, where the whole-frame search found it at 0.84. A tracked end under another
    wire is looked for on the whole frame (every COVERED_SEARCH_EVERY frames), and an
    end found out beyond the cover is then tracked there, frame after frame, with no
    more whole-frame looks — though the prediction stays where the wire was (unseen
    cable 68723: Green, pulled out, seen sure 100 px on once every 0.4 s and tracked
    back at its groove in between; done with Green out)."""
    from cellctl.vision.pipeline import COVERED_SEARCH_EVERY

    f, i, detector, body = _white_under_another(cfg)
    truth = f.truth.tips_px

    def at_end(t):
        return (t.visible and t.confidence >= 0.5
                and math.hypot(t.x - truth[i][0], t.y - truth[i][1]) < 3.0)

    # a place on White's body where its window shows it running under another wire:
    # there the whole-frame look finds the end, and the end is followed from then on
    for p in body[2:-2]:
        predicted = truth.copy()
        predicted[i] = p
        det = detector()
        seq, looked = [], []
        for _ in range(2 * COVERED_SEARCH_EVERY + 1):
            seq.append(det.detect(f.image, predicted=predicted)[i])
            looked.append(i in det.last_reacquired)
        if looked[0] and all(at_end(t) for t in seq) and not any(looked[1:]):
            break
    else:
        pytest.fail("no place on White's body from which its end was found and followed")


def test_a_covered_ends_look_that_ran_into_the_gripper_is_taken_again_soon(cfg):
    """The whole-frame look for a covered end whose path runs into the gripper's
    silhouette did not see the end: it is taken again LOST_SEARCH_EVERY frames on,
    not COVERED_SEARCH_EVERY (unseen cable 68723: Green's end under the gripper on its
    way home at the one look, the next 0.4 s later)."""
    from cellctl.vision.pipeline import COVERED_SEARCH_EVERY, LOST_SEARCH_EVERY

    f, i, detector, body = _white_under_another(cfg)
    truth = f.truth.tips_px
    gripper = truth[i] + [0.0, 4.0]            # over White's end
    for p in body[2:-2]:
        predicted = truth.copy()
        predicted[i] = p
        det = detector()
        first = det.detect(f.image, predicted=predicted, gripper_px=gripper)[i]
        if i in det.last_reacquired and first.covered:
            break
    else:
        pytest.fail("no place on White's body under another wire")
    looks = []
    for _ in range(COVERED_SEARCH_EVERY):
        det.detect(f.image, predicted=predicted, gripper_px=gripper)
        looks.append(i in det.last_reacquired)
    assert looks.index(True) == LOST_SEARCH_EVERY - 1, looks


def _detected_in_closed_loop(cfg, monkeypatch, seed: int, t_s: float) -> dict:
    """The whole-frame detection of random cable `seed` as it lies `t_s` into its closed
    loop with true tips (deterministic), with the truth and what the world has seated."""
    import cellctl.simrun as simrun

    seen: dict = {}
    build = simrun.build_sim_loop

    def capturing(cfg_, ctrl, cell, wires):
        loop = build(cfg_, ctrl, cell, wires)
        tick = loop.tick

        def tick_and_look(t):
            if not seen and t >= t_s:
                r = CameraRenderer(cfg_, cell.recipe, cell.scenario.layout, seed=seed)
                det = simrun.sim_detector(cfg_, cell.recipe, r)
                world = cell.world
                seen["tips"] = det.detect(r.render(world, t).image,
                                          gripper_px=world.tool_px())
                seen["truth"] = world.tips_px().copy()
                seen["seated"] = list(world.seated())
            return tick(t)

        loop.tick = tick_and_look
        return loop

    monkeypatch.setattr(simrun, "build_sim_loop", capturing)
    short = cfg.model_copy(update={"sim": cfg.sim.model_copy(update={"max_time_s": t_s + 0.1})})
    simrun.run(short, "random", None, seed, vision="truth")
    return seen


def test_an_end_found_at_the_sheath_is_not_taken_for_a_tip(cfg, monkeypatch):
    """Unseen cable 62248: with Green and Black laid over seated White, the path from
    the sheath stopped at a crossing just outside it, and the farthest point of what
    it had — White's root, at the sheath — was reported at 0.71-0.79, 300 px from its
    tip: White was taken for out, grasped at its root and pulled out of its groove.
    An end at the sheath is not a tip: the wire is looked for apart from the sheath,
    and what is found there has at most ROOTLESS_CONFIDENCE, which never counts for a
    wire seen before. (The cable as it lies 2.5 s into its closed loop
    with true tips, which is deterministic.)"""
    from cellctl.vision.pipeline import ROOTLESS_CONFIDENCE

    seen = _detected_in_closed_loop(cfg, monkeypatch, 62248, 2.5)
    tips, truth = seen["tips"], seen["truth"]
    white = tips[1]
    assert not white.visible or white.confidence <= ROOTLESS_CONFIDENCE or math.hypot(
        white.x - truth[1][0], white.y - truth[1][1]) < 5.0
    assert tips[3].visible and tips[3].confidence >= 0.5   # Black, over it, still seen


def test_a_wire_diving_under_a_black_tube_on_the_dark_fixture_is_covered_there(
        cfg, monkeypatch):
    """Unseen cables 64002 and 64013: seated White runs under Black where Black lies on
    the dark fixture. There Black's tube shows in black's band only as two dark rims of
    two pixels (its highlight is in no band); the whole-frame search tested coverage
    against the wires' median-cleaned masks, which drop such rims, and reported where
    White disappears, ~100 px from its tip, as sure and uncovered (1.0): White was taken
    for out and re-seated until `reseat_limit`. The search now tests against the bands
    as they are, as the tracking window does. (The cable 3.2 s into its closed loop with
    true tips, which is deterministic.)"""
    from cellctl.vision.occlusion import COVERED_END_CONFIDENCE

    seen = _detected_in_closed_loop(cfg, monkeypatch, 64013, 3.2)
    white, truth = seen["tips"][1], seen["truth"][1]
    assert seen["seated"][1]
    off = math.hypot(white.x - truth[0], white.y - truth[1]) if white.visible else 0.0
    # where White disappears, 99 px from its tip: covered, and unsure
    assert off < 5.0 or (white.covered and white.confidence <= COVERED_END_CONFIDENCE), (
        off, white)


def test_a_wire_with_its_side_under_a_neighbour_is_read_to_its_end(cfg, monkeypatch):
    """Unseen cable 65037: Black, seated last, lies over the side of seated Green for
    Green's last ~13 px. Green's mask narrows there to half its width, and the tip step
    took the narrowing for insulation ending in bare conductor: Green was read 21 px
    short of its tip, at up to 0.8 in the tracking window, taken for out of its groove
    and re-seated until `reseat_limit`. One edge running straight on while the other
    steps in is a side under a neighbour, not a conductor (which is concentric). (The
    cable 5.6 s into its closed loop with true tips, which is deterministic.)"""
    seen = _detected_in_closed_loop(cfg, monkeypatch, 65037, 5.6)
    green, truth = seen["tips"][2], seen["truth"][2]
    assert seen["seated"][2] and seen["seated"][3]
    assert green.visible
    assert math.hypot(green.x - truth[0], green.y - truth[1]) < 8.0, (green, truth)


def test_a_wire_going_under_a_neighbour_along_its_side_is_not_read_sure_there(
        cfg, monkeypatch):
    """Unseen cable 66058: seated Green runs on to its groove along the right side of
    seated Black, which covers more and more of it (the wire bends there, so the edge
    that stays bends too). Its end was read where the narrowing began, 86 px from the
    tip, at up to 1.0 on frames where the gripper, bringing Red to its groove, hid
    the part of Black beside it: taken for out, and Red grasped in its place again and
    again until `reseat_limit`. Followed on to where it is covered, it is a covered end,
    unsure. (The cable 3.65 s into its closed loop with true tips, which is
    deterministic: the gripper beside it.)"""
    seen = _detected_in_closed_loop(cfg, monkeypatch, 66058, 3.65)
    green, truth = seen["tips"][2], seen["truth"][2]
    assert seen["seated"][2] and seen["seated"][3]
    off = math.hypot(green.x - truth[0], green.y - truth[1]) if green.visible else 0.0
    assert off < 8.0 or green.confidence < cfg.vision.min_confidence, (off, green)


def test_a_wire_tapering_under_a_neighbour_is_not_read_sure_on_its_side():
    """Unseen cable 77184: seated Black lies across seated Green's last few mm at a
    slant, so Green's mask tapers under it. In the tracking window the tip step fitted
    Green's axis to the taper, 26° off, and read the end on Green's far edge, 42 px
    from its groove, at 0.73 and not covered (the cap's band, away from Black, touched
    nothing): Green was called out, the jaws shut on nothing there, and the cell went
    round until `reseat_limit`. The mask running on past the tip beside another wire
    makes the end a covered one. (The window's mask, image and the other wires' mask,
    recorded from that run.)"""
    from cellctl.vision.occlusion import COVERED_END_CONFIDENCE, under_another_wire
    from cellctl.vision.tip import insulation_end

    d = np.load(Path(__file__).parent / "data" / "green_tapering_under_black.npz")
    mask, r = d["mask"], float(d["r"])
    ys, xs = np.nonzero(mask)
    (ex, ey), (fx, fy) = d["entry"], d["far"]
    cap = insulation_end(xs, ys, fx, fy, fx - ex, fy - ey, r, d["norm"])
    off = math.hypot(cap.tx - d["tip_truth"][0], cap.ty - d["tip_truth"][1])
    covered = under_another_wire(d["others"], mask, cap, r)
    confidence = cap.fill * (COVERED_END_CONFIDENCE if covered else 1.0)
    assert off < 2.5 or confidence < 0.5, (off, cap.fill, covered)
    assert covered    # Green does run on under Black, wherever its tip is read


def test_a_wire_whose_path_stops_at_its_root_is_looked_for_apart_from_the_sheath(cfg):
    """Unseen cable 62424: Red's path from the sheath got no farther than its root (a
    crossing just outside the sheath it could not bridge). Reported there (0.01,
    333 px off) or not at all, the cell waited for it until its timeout; the far end
    of its largest piece apart from the sheath is its tip, offered as unsure."""
    from cellctl.simrun import scene_style, sim_detector
    from cellctl.vision.pipeline import ROOTLESS_CONFIDENCE
    from sim_backend.cell import SimCell

    recipe = cfg.load_recipe()
    cell = SimCell(cfg, recipe, "random")
    layout = cell.load(62424).layout
    r = CameraRenderer(cfg, recipe, layout, seed=62424,
                       style=scene_style(cfg, recipe, "random", 62424))
    world = cell.world
    red = sim_detector(cfg, recipe, r).detect(r.render(world, 0.0).image,
                                              gripper_px=world.tool_px())[0]
    truth = world.tips_px()[0]
    assert red.visible and math.hypot(red.x - truth[0], red.y - truth[1]) < 2.0
    assert 0.0 < red.confidence <= ROOTLESS_CONFIDENCE


def test_a_new_cable_forgets_the_last_ones_sheath(cfg):
    """The service's detector runs cable after cable, and the sheath's box is where
    an end counts as a root. Kept from the last cable, five of `cellctl run --cables
    100` timed out holding a wire taut short of its groove; forgotten, none did."""
    recipe = cfg.load_recipe()
    layout = build("random", cfg, recipe, 3).layout
    r = CameraRenderer(cfg, recipe, layout, seed=3)
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                       sheath_px=cfg.sim.sheath_exit_px)
    det.detect(r.render(SimWorld(cfg, recipe, layout, seed=3), 0.0).image)
    assert det.sheath_box_px is not None
    det.forget()
    assert det.sheath_box_px is None


def test_two_ends_at_one_place_are_both_covered_ends():
    """Cable 62456: Red read at seated White's tip. Ends within a wire's width of each
    other are both covered (one runs on under the other); others and a tip in the
    jaws are left as they are."""
    from cellctl.vision.occlusion import COVERED_END_CONFIDENCE
    from cellctl.vision.pipeline import WireTip, shared_ends_covered

    tips = [WireTip("red", 545.6, 613.0, True, 0.99), WireTip("white", 537.3, 614.5, True, 0.8),
            WireTip("green", 534.0, 668.0, True, 0.9),
            WireTip("black", 540.0, 620.0, True, 0.5, at_gripper=True)]
    shared_ends_covered(tips, 20.0)
    assert tips[0].covered and tips[0].confidence == pytest.approx(0.99 * COVERED_END_CONFIDENCE)
    assert tips[1].covered and tips[1].confidence == pytest.approx(0.8 * COVERED_END_CONFIDENCE)
    assert not tips[2].covered and tips[2].confidence == 0.9
    assert not tips[3].covered and tips[3].confidence == 0.5


def _bar(shape, x0, x1, y0, y1) -> np.ndarray:
    m = np.zeros(shape, np.uint8)
    m[y0:y1, x0:x1] = 255
    return m


def _synthetic_end(r: float = 5.0):
    """A wire of radius r along +x, its insulation ending at x = 40 (binned px): its
    mask, and the end's Cap as the tip step gives it on a plain image of it."""
    import cv2

    from cellctl.vision.tip import insulation_end

    own = _bar((60, 80), 0, 40, 25, 35)
    img = np.full((60, 80, 3), 40, np.uint8)
    img[own > 0] = (40, 160, 40)
    img = cv2.GaussianBlur(img, (3, 3), 0.8)
    ys, xs = np.nonzero(own)
    return own, insulation_end(xs, ys, 39.0, 30.0, 1.0, 0.0, r, img)


def test_a_wires_own_shadow_round_its_end_is_not_a_cover():
    """A piece of another colour's mask lying all round the wire's outline, seen whole,
    is its shadow or its edge's blend with the fixture (unseen cable 81448: Green on
    the dark fixture, its shadow wrapped round its end); cut by the mask's border (a
    tracking window's) it may be another wire that runs on beyond, laid along it
    (unseen cable 77184); and a wire that crosses the end runs on away from it."""
    import cv2

    from cellctl.vision.occlusion import under_another_wire

    r = 5.0
    own, cap = _synthetic_end(r)
    ring = cv2.dilate(own, np.ones((9, 9), np.uint8))
    ring[:, :6] = 0                                      # seen whole: off the border
    ring[own > 0] = 0
    ring[:31] = 0                                        # the lower side and round the end
    assert not under_another_wire(ring, own, cap, r)
    cut = ring.copy()
    cut[36:, 6:] = 0
    cut[31:36, 6:] = ring[31:36, 6:]
    cut[31:36, 0:6] = 255                                # the same, run on to the border
    assert under_another_wire(cut, own, cap, r)
    across = np.zeros_like(own)                          # a wire over the end at a slant
    for y in range(8, 52):
        x = round(28 + 0.5 * y)
        across[y, x - 5:x + 5] = 255
    across[own > 0] = 0
    assert under_another_wire(across, own, cap, r)


def test_a_tip_is_read_on_the_insulation_not_beyond_its_bare_conductor():
    """A flat cut with a bare conductor as wide as most of the wire under the blur,
    lighter than the insulation and than what lies beyond (tin on Green, on the dark
    fixture: unseen cable 81448): the tip is where the insulation ends, and sure.
    Read where the tin ended, it was 8 px beyond the insulation's end at 0.15."""
    import cv2

    from cellctl.vision.tip import insulation_end

    r = 5.0
    own = _bar((60, 80), 0, 40, 25, 35)
    img = np.full((60, 80, 3), 35, np.uint8)
    img[own > 0] = (40, 160, 40)
    img[26:34, 40:44] = (200, 205, 205)      # the tin: 0.8 of the wire's width, 0.8 r long
    img = cv2.GaussianBlur(img, (0, 0), 1.2)
    ys, xs = np.nonzero(own)
    cap = insulation_end(xs, ys, 39.0, 30.0, 1.0, 0.0, r, img)
    assert abs(cap.tx - 40.0) < 1.5, cap.tx
    assert cap.fill > 0.8


def test_a_hidden_wire_is_not_visible_rather_than_guessed(cfg):
    recipe = cfg.load_recipe()
    layout = build("random", cfg, recipe, 2).layout
    world = SimWorld(cfg, recipe, layout, seed=2)
    r = CameraRenderer(cfg, recipe, layout, seed=1)
    r.colors[2] = r.light.table_bgr            # green painted out: not in the picture
    f = r.render(world, 0.0)
    tips = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                        sheath_px=cfg.sim.sheath_exit_px).detect(f.image)
    assert not tips[2].visible and tips[2].x is None and tips[2].confidence == 0.0
    assert all(t.visible for i, t in enumerate(tips) if i != 2)


def test_an_end_running_under_another_wire_has_a_low_confidence(cfg):
    """Random cable 37: red's end lies under the black wire. What is seen is where red
    disappears, some pixels short of its end: reported, but below min_confidence, so
    the estimator does not take it; the uncovered tips keep a high confidence."""
    from scenes import scene

    from cellctl.vision.pipeline import measurements

    recipe, _world, _r, f = scene(cfg, 37, render_seed=3700)
    assert list(f.truth.covered) == [True, False, False, False]
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                       sheath_px=cfg.sim.sheath_exit_px)
    for tips in (det.detect(f.image), det.detect(f.image, predicted=f.truth.tips_px + 4.0)):
        assert tips[0].visible and tips[0].confidence < cfg.vision.min_confidence
        assert all(t.confidence > 0.6 for t in tips[1:])
        m = measurements(tips, cfg.vision.min_confidence)
        assert np.isnan(m[0]).all() and np.isfinite(m[1:]).all()
        # not yet seated, the seen part is a place to grasp red: kept
        m = measurements(tips, cfg.vision.min_confidence, strict=[False] * 4)
        assert np.isfinite(m).all()


def test_a_wire_under_the_gripper_is_reported_at_the_grasp_point(cfg):
    import mujoco

    from cellctl.model.scara import ScaraArm

    recipe = cfg.load_recipe()
    layout = build("random", cfg, recipe, 1).layout
    world = SimWorld(cfg, recipe, layout, seed=1)
    tip = world.tips_xy()[0].copy()
    world.data.qpos[0:3] = ScaraArm(world.arm_params).ik(tip[0], tip[1], 0.0005)
    mujoco.mj_forward(world.model, world.data)
    f = CameraRenderer(cfg, recipe, layout, seed=1).render(world, 0.0)
    assert not f.truth.visible[0]
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                       sheath_px=cfg.sim.sheath_exit_px)
    tips = det.detect(f.image, gripper_px=f.truth.tool_px, held=0)
    assert tips[0].visible and tips[0].at_gripper
    assert math.hypot(tips[0].x - f.truth.tool_px[0], tips[0].y - f.truth.tool_px[1]) < 1.0
    assert tips[0].confidence < 1.0
    # under open jaws (or the jaws of another wire) the same tip is occluded, not moved
    for held in (None, 2):
        t0 = det.detect(f.image, gripper_px=f.truth.tool_px, held=held)[0]
        assert not t0.visible and t0.x is None


def test_a_loose_tip_near_the_gripper_is_doubted_and_rows_carry_direction(cfg):
    """A loose wire's tip within two wire widths of the gripper's silhouette is
    reported with a lowered confidence (its shadow and edge eat the end first); each
    measurement row carries the tip's direction and whether it is in the jaws."""
    from scenes import scene

    from cellctl.vision.pipeline import NEAR_GRIPPER_CONFIDENCE, measurement_rows

    recipe, world, _renderer, f = scene(cfg, 1)
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                       sheath_px=cfg.sim.sheath_exit_px)
    free = det.detect(f.image)
    tip = np.array([free[0].x, free[0].y])
    u = np.array([free[0].ux, free[0].uy])
    truth_u = world.tip_dirs_px()[0]
    assert float(u @ truth_u) > math.cos(math.radians(5.0))   # the direction measured
    near = tip + 70.0 * np.array([-u[1], u[0]])               # beside the end, not on it
    doubted = det.detect(f.image, gripper_px=tuple(near))[0]
    assert doubted.visible
    assert doubted.confidence == pytest.approx(NEAR_GRIPPER_CONFIDENCE * free[0].confidence,
                                               rel=0.2)
    rows = measurement_rows(free, cfg.vision.min_confidence, strict=[True] * 4)
    assert len(rows[0]) == 5 and rows[0][4] == 0.0
    assert rows[0][2] == pytest.approx(u[0]) and rows[0][3] == pytest.approx(u[1])
    held = det.detect(f.image, gripper_px=tuple(tip), held=0)
    jaws = measurement_rows(held, cfg.vision.min_confidence)[0]
    assert jaws[4] == 1.0 and math.isnan(jaws[2])              # in the jaws: no direction


def test_colour_file_round_trip_and_errors(tmp_path, cfg, frames):
    recipe, fs = frames
    f = fs[0]
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8")
    lab = det.lab_image(f.image)
    pts = {c: tuple(p) for c, p in zip(recipe.colors, f.truth.tips_px, strict=True)}
    t = ColorTable.teach(lab, recipe, pts)
    path = tmp_path / "colors.yaml"
    t.save(path)
    back = ColorTable.load(path, recipe)
    assert back.names == recipe.colors
    assert np.allclose(back.wires[0].lab, t.wires[0].lab, atol=0.01)
    with pytest.raises(ColorTableError, match="not in recipe"):
        ColorTable.teach(lab, recipe, {**pts, "purple": (1, 1)})
    with pytest.raises(ColorTableError, match="no point given for black"):
        ColorTable.teach(lab, recipe, {k: v for k, v in pts.items() if k != "black"})
    with pytest.raises(ColorTableError, match="outside"):
        ColorTable.teach(lab, recipe, {**pts, "red": (5000, 10)})
    (tmp_path / "bad.yaml").write_text("colors: {red: {lab: [1, 2]}}")
    with pytest.raises(ColorTableError, match="no taught colour for white"):
        ColorTable.load(tmp_path / "bad.yaml", recipe)


def test_estimator_compensates_latency_on_a_moving_wire():
    est = TipEstimator(1, 1 / 60)
    v = np.array([900.0, -400.0])  # px/s
    latency = 0.015
    errs = []
    t = 0.0
    next_frame = 0.0
    pending = []
    while t < 1.0:
        if t >= next_frame - 1e-9:
            pending.append((next_frame + latency, next_frame, v * next_frame + 300.0))
            next_frame += 1 / 60
        while pending and pending[0][0] <= t + 1e-9:
            _, tc, z = pending.pop(0)
            est.update(tc, [z.tolist()])
        pos, _ = est.predict(t)
        if t > 0.3:
            errs.append(np.hypot(*(np.array(pos[0]) - (v * t + 300.0))))
        t += 0.001
    errs = np.array(errs)
    # a naive "last detection" would lag by |v| × (latency + frame age) ≈ 15–30 px
    assert errs.max() < 1.0


def test_estimator_goes_stale_and_follows_a_carried_wire():
    est = TipEstimator(2, 1 / 60, stale_frames=3)
    est.update(0.0, [[100.0, 100.0], [200.0, 200.0]])
    assert np.isfinite(est.predict(0.01)[0][0][0])
    assert math.isnan(est.predict(0.2)[0][0][0])          # 12 frames without a detection
    # carried: detections 5 px off the gripper → predicted at gripper + offset, no lag
    est = TipEstimator(1, 1 / 60)
    est.set_carrier(0)
    for k in range(200):
        t = k * 0.001
        est.record_gripper(t, 400.0 + 1000.0 * t, 300.0, 1000.0, 0.0)
        if k % 17 == 0 and k >= 17:
            tc = t - 0.015
            est.update(tc, [[400.0 + 1000.0 * tc + 5.0, 300.0]])
    pos, _ = est.predict(0.2)
    assert abs(pos[0][0] - (400.0 + 200.0 + 5.0)) < 1.5


def test_sightings_held_back_far_off_do_not_keep_the_old_place_fresh():
    """Unseen cable 198: Red pulled out of its groove was seen 120 px away, now and
    then, while nothing was seen at its groove any more. Each sighting held back at the
    gate kept the old place 'seen', and the controller grasped Red at its groove —
    where it no longer was. The old place now goes stale; three sightings that agree
    start the track where the wire is."""
    est = TipEstimator(1, 1 / 60, stale_frames=6)
    for k in range(5):
        est.update(k / 60, [[531.0, 535.0]])               # seated, seen in its groove
    t = 5 / 60
    for k, t_k in enumerate((t + 0.2, t + 0.33, t + 0.35)):    # out there, now and then
        est.update(t_k, [[615.0, 450.0]])
        pos, _ = est.predict(t_k + 0.001)
        if k < 2:
            assert math.isnan(pos[0][0]), k     # not where it was, not yet where it is
    assert pos[0] == pytest.approx([615.0, 450.0])
    # one misread among sightings in place is still ignored, and the track kept fresh
    est = TipEstimator(1, 1 / 60, stale_frames=6)
    for k in range(12):
        est.update(k / 60, [[615.0, 450.0] if k == 6 else [531.0, 535.0]])
    assert est.predict(12 / 60)[0][0] == pytest.approx([531.0, 535.0])


def test_a_place_seen_only_every_other_frame_is_not_taken_for_a_jump():
    """A wire that moved is seen where it went frame after frame; a far place read on
    frames between which the wire was not seen at all is a misreading (unseen cable
    72459: White read 110 px off its tip on three frames of five while the jaws closed
    on it, taken for its tip and carried by a wrong offset)."""
    est = TipEstimator(1, 1 / 60, stale_frames=6)
    est.update(0.0, [[680.0, 664.0]])
    nan = [math.nan, math.nan]
    for k in range(1, 12):
        est.update(k / 60, [[577.0, 629.0] if k % 2 else nan])
    assert est.pos[0] == pytest.approx([680.0, 664.0])     # kept where it was seen
    for k in range(12, 15):                                 # three in a row: it moved
        est.update(k / 60, [[577.0, 629.0]])
    assert est.pos[0] == pytest.approx([577.0, 629.0])


def _carrying(est, t_end, tip_at, at_jaws_every=0, misread=None, speed=1000.0):
    """The gripper moving at `speed` px/s; a frame every 17 ms, 15 ms old, giving
    `tip_at(t)` (a sighting in the jaws every `at_jaws_every` frames, a misread
    (t0, t1, xy) far off)."""
    n = 0
    for k in range(int(t_end * 1000)):
        t = k * 0.001
        est.record_gripper(t, 400.0 + speed * t, 300.0, speed, 0.0)
        if k % 17 == 0 and k >= 17:
            tc = t - 0.015
            n += 1
            jaws = at_jaws_every and n % at_jaws_every == 0
            z = [400.0 + speed * tc, 300.0] if jaws else list(tip_at(tc))
            if misread is not None and misread[0] <= tc <= misread[1]:
                z, jaws = list(misread[2]), False
            est.update(tc, [z], None, [jaws])


def test_a_carried_wire_starts_where_it_was_last_seen_and_keeps_its_offset_in_the_jaws():
    """Taken up, the held wire's offset is where its tip was last seen against the
    gripper; sightings of it running under the jaws say it is held, not where."""
    est = TipEstimator(1, 1 / 60)
    est.record_gripper(0.0, 400.0, 300.0, 0.0, 0.0)
    est.update(-0.02, [[406.0, 297.0]])             # seen before the jaws covered it
    est.set_carrier(0)
    _carrying(est, 0.2, None, at_jaws_every=1)     # only ever seen in the jaws
    pos, _ = est.predict(0.2)
    assert pos[0][0] == pytest.approx(400.0 + 200.0 + 6.0, abs=1.0)
    assert pos[0][1] == pytest.approx(297.0, abs=1.0)


def test_an_offset_clear_of_the_jaws_gives_way_to_sightings_in_them():
    """Cable 3 of the service, once: the held wire's offset started 129 px off (the tip
    put out in the open) while every later sighting saw the wire run under the jaws; the
    offset was kept, and the arm pulled a wire taut for 20 s. Sightings in the jaws now
    move an offset that puts the tip clear of them — when three agree, not on one."""
    est = TipEstimator(1, 1 / 60, jaws_px=44.0)
    est.record_gripper(0.0, 400.0, 300.0, 0.0, 0.0)
    est.update(-0.02, [[391.0, 429.0]])             # a last sighting far off the jaws
    est.set_carrier(0)
    _carrying(est, 0.04, None, at_jaws_every=1)     # two sightings in the jaws
    pos, _ = est.predict(0.04)
    assert pos[0][1] == pytest.approx(429.0, abs=1.0)     # two are not enough
    _carrying(est, 0.2, None, at_jaws_every=1)
    pos, _ = est.predict(0.2)
    assert pos[0] == pytest.approx([400.0 + 200.0, 300.0], abs=1.0)   # at the jaws
    # an offset within the jaws' reach is kept (where in the jaws is not seen)
    est = TipEstimator(1, 1 / 60, jaws_px=44.0)
    est.record_gripper(0.0, 400.0, 300.0, 0.0, 0.0)
    est.update(-0.02, [[430.0, 320.0]])
    est.set_carrier(0)
    _carrying(est, 0.2, None, at_jaws_every=1)
    pos, _ = est.predict(0.2)
    assert pos[0] == pytest.approx([400.0 + 200.0 + 30.0, 320.0], abs=1.0)


def test_a_sighting_in_the_jaws_does_not_move_a_wire_not_yet_carried():
    """Shut on a wire before it is carried (the valve's last milliseconds): seeing it
    run under the jaws does not put its tip at the jaws' centre."""
    est = TipEstimator(1, 1 / 60)
    est.update(0.0, [[406.0, 297.0]])
    est.update(0.017, [[400.0, 300.0]], None, [True])
    pos, _ = est.predict(0.02)
    assert pos[0] == pytest.approx([406.0, 297.0], abs=0.5)


def test_one_misread_frame_does_not_move_a_carried_wire_but_a_slip_does():
    est = TipEstimator(1, 1 / 60)
    est.set_carrier(0)
    held = lambda tc: (400.0 + 1000.0 * tc + 5.0, 300.0)       # noqa: E731
    _carrying(est, 0.3, held, misread=(0.15, 0.16, (250.0, 600.0)))
    pos, _ = est.predict(0.3)
    assert pos[0][0] == pytest.approx(705.0, abs=1.5)          # the misread ignored
    est = TipEstimator(1, 1 / 60)
    est.set_carrier(0)
    slipped = lambda tc: held(tc) if tc < 0.15 else (560.0, 420.0)   # noqa: E731
    _carrying(est, 0.3, slipped)
    pos, _ = est.predict(0.3)
    # three frames agree: the offset follows (it is where the wire lies, not held)
    assert pos[0][1] == pytest.approx(420.0, abs=1.5)


def test_from_config_is_the_one_construction_site(cfg):
    """Sizes, first sheath guess, pixel format and lens model come from the config;
    the device path once left the lens model and the tracking window out."""
    from cellctl.vision.pipeline import WireDetector

    recipe = cfg.load_recipe()
    cam = cfg.camera.model_copy(update={"distortion": [-0.12, 0.03, 0.0, 0.0, 0.0]})
    lensed = cfg.model_copy(update={
        "camera": cam, "vision": cfg.vision.model_copy(update={"window_px": 96})})
    det = WireDetector.from_config(lensed, recipe)
    assert det.lens is not None and det.window == 96 and det.raw
    plain = WireDetector.from_config(cfg, recipe, pixel_format="BGR8", wire_width_px=12.0)
    assert plain.lens is None and not plain.raw and plain.r_bin == 3.0


def _spy_measured(monkeypatch) -> list[int]:
    """The wires whose tracking window the detector works out from its pixels."""
    measured: list[int] = []
    real = WireDetector._track_in

    def spy(self, image, i, *args):
        measured.append(i)
        return real(self, image, i, *args)

    monkeypatch.setattr(WireDetector, "_track_in", spy)
    return measured


def test_a_window_that_did_not_change_keeps_its_tip_and_one_that_did_is_measured(
        cfg, monkeypatch):
    """The same scene again with fresh sensor noise: no window is worked out again,
    and the tips are those of the frame before. Wire 1's end painted over: its window
    alone is measured again, and its tip moves. After REUSE_FRAMES frames every window
    is measured again, changed or not; an unsure tip is measured again at every frame."""
    from scenes import scene

    from cellctl.vision.reuse import REUSE_FRAMES

    recipe, world, r, f = scene(cfg, 5)
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                       sheath_px=cfg.sim.sheath_exit_px)
    det.detect(f.image)
    measured = _spy_measured(monkeypatch)
    pred = f.truth.tips_px + 2.0
    first = det.detect(f.image, predicted=pred)
    assert sorted(measured) == [0, 1, 2, 3]
    measured.clear()
    again = r.render(world, 1 / 60).image
    assert not np.array_equal(again, f.image)
    kept = det.detect(again, predicted=pred)
    assert measured == []
    assert [(t.x, t.y, t.confidence) for t in kept] == [(t.x, t.y, t.confidence)
                                                        for t in first]
    painted = again.copy()
    u, v = np.round(f.truth.tips_px[1]).astype(int)
    painted[v - 14:v + 14, u - 14:u + 14] = 118      # the table's grey, every Bayer cell
    moved = det.detect(painted, predicted=pred)
    assert measured == [1]
    assert math.hypot(moved[1].x - first[1].x, moved[1].y - first[1].y) > 3.0
    assert moved[1].confidence >= cfg.vision.min_confidence     # sure: kept from now on
    measured.clear()
    for _ in range(REUSE_FRAMES):
        det.detect(painted, predicted=pred)
    assert sorted(measured) == [0, 2, 3]
    measured.clear()
    det.keep_confidence = 1.01           # nothing is sure enough to be kept
    det.forget()
    for _ in range(3):
        det.detect(painted, predicted=pred)
    assert sorted(measured) == [0, 0, 0, 1, 1, 1, 2, 2, 2, 3, 3, 3]


def test_a_wire_not_found_is_searched_for_on_the_whole_frame_every_few_frames(cfg):
    """Green painted out: the first search does not find it; it is searched for again
    after LOST_SEARCH_EVERY frames (not at each), and at once after forget() (a new
    cable). The wires the estimator has no prediction for but the detector saw are
    tracked where it saw them, with no whole-frame search."""
    from cellctl.vision.pipeline import LOST_SEARCH_EVERY

    recipe = cfg.load_recipe()
    layout = build("random", cfg, recipe, 2).layout
    world = SimWorld(cfg, recipe, layout, seed=2)
    r = CameraRenderer(cfg, recipe, layout, seed=1)
    r.colors[2] = r.light.table_bgr
    f = r.render(world, 0.0)
    det = WireDetector(ColorTable.from_recipe(recipe), "BayerBG8",
                       sheath_px=cfg.sim.sheath_exit_px)
    full = det.detect(f.image)
    assert det.last_reacquired == [0, 1, 2, 3] and not full[2].visible
    unknown = np.full((4, 2), np.nan)
    searched = []
    for _ in range(LOST_SEARCH_EVERY):
        tips = det.detect(f.image, predicted=unknown)
        searched.append(det.last_reacquired)
        assert not tips[2].visible
        for a, b in zip(full, tips, strict=True):
            assert a.visible == b.visible
            if a.visible:
                assert math.hypot(a.x - b.x, a.y - b.y) < 1.0
    assert searched == [[]] * (LOST_SEARCH_EVERY - 1) + [[2]]
    det.detect(f.image, predicted=unknown)
    assert det.last_reacquired == []
    det.forget()
    det.detect(f.image, predicted=unknown)
    assert det.last_reacquired == [0, 1, 2, 3]


# ---- the free end on masks recorded in the closed loop -------------------------------
# Red's mask (binned px, the whole-frame search's box), the other wires and the
# gripper over it, and the sheath exit the search starts from, as the detector had
# them on two frames of unseen cables (cellctl sim random --vision pipeline).
DATA = Path(__file__).parent / "data"


def _recorded_mask(name: str):
    d = np.load(DATA / name)
    return d["mask"], tuple(d["start"]), d["cover"]


def test_a_wire_laid_along_itself_does_not_end_beside_the_sheath():
    """Cable 50059, frame 214: seated Red lies under Black and White, laid along it
    later; its mask is three pieces — a bit at the sheath, its body, a bit near the
    groove. The path ran out along the body to the bit near the groove (too short to
    show a direction), jumped 30 cells back from it under the covering wires to the
    bit at the sheath and ended there: Red reported 300 px from its end, sure enough
    to be taken as escaped, and the loop grasped it by its root. A gap that long needs
    both pieces' directions."""
    from cellctl.vision.wire_end import free_end

    mask, start, cover = _recorded_mask("red_laid_along_itself.npz")
    (ex, ey), _back = free_end(mask, start, cover)
    assert math.hypot(ex - start[0], ey - start[1]) > 100.0
    assert 185.0 <= ex <= 205.0 and 100.0 <= ey <= 130.0      # the bit near the groove


def test_a_wire_covered_from_the_sheath_to_near_its_end_is_found():
    """Cable 50100, frame 1: Black lies over Red from the sheath to 20 px before Red's
    end; of Red only the end is seen, 47 grid cells (≈ 380 px) from the exit under
    Black all the way. A piece that far was not tried as a start (40 cells at most):
    Red was never found, and the loop waited 20 s for it."""
    from cellctl.vision.wire_end import free_end

    mask, start, cover = _recorded_mask("red_covered_from_the_sheath.npz")
    end = free_end(mask, start, cover)
    assert end is not None
    (ex, ey), _back = end
    assert 280.0 <= ex <= 305.0 and 205.0 <= ey <= 235.0      # Red's visible end


def test_a_wire_under_another_at_a_slant_is_followed_to_its_end():
    """Unseen cable 1000, at home: Red, pulled out of its groove, lies loose with Green
    over it at a slant. The nearest cells of its two pieces are corners of the slanted
    cut, and the chord between them ran 63° and 69° off the pieces' axes: no bridge,
    Red read at the crossing (0.41, never sure) for good, and the cell went home with
    it out. From centre line to centre line the gap runs 32° and 37° off them."""
    from cellctl.vision.wire_end import free_end

    mask, start, cover = _recorded_mask("red_under_green_at_a_slant.npz")
    (ex, ey), _back = free_end(mask, start, cover)
    assert 135.0 <= ex <= 155.0 and 245.0 <= ey <= 270.0      # Red's end, not (145, 177)


def test_a_wire_seen_only_beyond_a_cover_is_followed_away_from_the_sheath():
    """Unseen cable 73367, at home: Red pulled out of its groove by an operator lies
    under Green and White from the sheath on, and is seen only in two pieces beyond
    White, 23 and 38 cells from the exit, joined across the cover. The search from the
    far piece walked back along them towards the exit and, its straight-line offset
    counted too, was the longer: Red was read at the near piece's back end under
    White (a covered end, 0.23) 80 px from its tip, and the cell went home with it
    out. Only the start nearest the exit of a joined chain is tried."""
    from cellctl.vision.wire_end import free_end

    mask, start, cover = _recorded_mask("red_pulled_out_beyond_white.npz")
    (ex, ey), _back = free_end(mask, start, cover)
    assert 228.0 <= ex <= 245.0 and 45.0 <= ey <= 60.0       # Red's tip, not (145, 101)


def test_an_end_seen_only_as_a_stub_is_unsure():
    """Cable 51089: seated Red under Green laid over it showed a stub of 2 radii above
    Green; its axis came from the stub's outline (80° off), the tip 12 px into the
    groove with confidence 0.89 — taken for out, and re-seated until reseat_limit. Seen
    for less than 2.5 radii behind its end, a wire's tip is unsure; seen longer, not."""
    import cv2

    from cellctl.vision.tip import insulation_end

    def confidence(visible_px: int) -> float:
        image = np.full((100, 120, 3), 128, np.uint8)
        mask = np.zeros((100, 120), np.uint8)
        cv2.line(image, (60 - visible_px, 50), (60, 50), (40, 40, 200), 10)
        cv2.line(mask, (60 - visible_px, 50), (60, 50), 255, 10)
        ys, xs = np.nonzero(mask)
        cap = insulation_end(xs, ys, 62.0, 50.0, 10.0, 0.0, 5.0,
                             cv2.GaussianBlur(image, (3, 3), 0.8))
        assert cap.tx == pytest.approx(65.0, abs=0.5)        # the end itself is found
        return cap.fill

    assert confidence(40) >= 0.5          # 9 radii of wire behind the end
    assert confidence(4) >= 0.5           # 2.8 radii (the round cap's included)
    assert confidence(2) < 0.5            # 2.4 radii: a stub


def test_an_unsure_tip_steady_in_one_place_counts_for_a_seated_wire():
    """Cables 52030, 52051: Black pulled out of the jaws lay on the dark fixture, seen
    within a pixel every frame at 0.1-0.45 — never sure, so never given to the
    estimator for a wire taken for seated, and the cell went home with it out. Twelve
    frames above 0.35 in one place (within 8 px) count as sure; a covered end (at most
    0.3) or a sliver beside a cover (~0.31) never does, nor breaks the count; a sighting
    that moves never does."""
    from cellctl.vision.pipeline import SteadySightings, WireTip

    def run(confidences, step_px=0.0, strict=True):
        steady = SteadySightings(1, min_confidence=0.5)
        given = []
        for k, c in enumerate(confidences):
            tip = WireTip("black", 634.0 + k * step_px, 610.0, True, c)
            given.append(math.isfinite(steady.rows([tip], [strict])[0][0]))
        return given

    noisy = [0.44, 0.12, 0.43, 0.38, 0.32, 0.39] * 4
    given = run(noisy)
    assert not any(given[:17]) and all(given[17:])    # the 12th above 0.35 is frame 18
    assert not any(run([0.3, 0.27, 0.29] * 10))       # a covered end's confidence
    assert not any(run([0.31, 0.02, 0.05] * 10))      # a sliver beside a cover (59120)
    assert not any(run([0.4] * 30, step_px=4.0))      # a sighting that moves
    assert all(run([0.2] * 5, strict=False))          # never seen well: taken as it is

    def alternating(c_off, off_px=14.0, jitter_px=2.0):
        """Cable 1052: 0.45 at the end (within a few px), every other frame `c_off`
        `off_px` away (a covered end is read a few px off the end)."""
        steady = SteadySightings(1, min_confidence=0.5)
        given = []
        for k in range(40):
            x = 630.0 + (off_px if k % 2 else jitter_px * (k % 4 == 0))
            c = c_off if k % 2 else 0.45
            given.append(math.isfinite(steady.rows([WireTip("black", x, 647.0, True, c)],
                                                    [True])[0][0]))
        return given

    assert any(alternating(0.14))       # a covered end's misreads do not break the count
    assert not any(alternating(0.40))   # two places above the floor: neither is steady


def test_a_seated_wire_still_seen_in_its_groove_under_others_is_not_counted_out():
    """A wire does not end in two places: while a seated wire is seen at its groove
    running under the wires over it, an unsure place read elsewhere on the frames
    between is not it (unseen cables 72795, 73036: White called out by its body's bend,
    read 70 px off at 0.45, and released 3 mm off its groove until `reseat_limit`). An
    uncovered sighting at the groove, which an empty groove's edges may give, stops
    nothing."""
    from cellctl.vision.pipeline import SteadySightings, WireTip

    groove = (538.0, 610.0)
    far = WireTip("white", 572.0, 665.0, True, 0.45)

    def promoted(at_groove, frames=40):
        steady = SteadySightings(1, min_confidence=0.5, grooves_px=[groove])
        out = []
        for k in range(frames):
            tip = at_groove if (at_groove is not None and k % 2) else far
            out.append(math.isfinite(steady.rows([tip], [True], [True])[0][0]))
        return any(out)

    assert promoted(None)                      # seen only out there: called out, as before
    assert not promoted(WireTip("white", 543.0, 605.0, True, 0.25, covered=True))
    assert promoted(WireTip("white", 543.0, 605.0, True, 0.25, covered=False))


def test_a_seated_wire_seen_steady_far_from_its_groove_counts_from_a_lower_floor():
    """Unseen cables 62100, 62126: a wire pulled out and lying still where its end
    meets the fixture's edge read 0.24-0.30, under the 0.35 floor, and the cell went
    home with it out. More than 60 px from its groove, a seated wire's sightings that
    are not covered count from 0.2; near it, and covered ones anywhere, as before."""
    from cellctl.vision.pipeline import SteadySightings, WireTip

    groove = (530.0, 665.0)

    def given(at_px, confidence, covered=False, seated=True):
        steady = SteadySightings(1, min_confidence=0.5, grooves_px=[groove])
        out = []
        for _ in range(20):
            tip = WireTip("green", at_px[0], at_px[1], True, confidence, covered=covered)
            out.append(math.isfinite(steady.rows([tip], [True], [seated])[0][0]))
        return out

    far = (640.0, 742.0)                      # 134 px off its groove
    assert not any(given(far, 0.3)[:11]) and all(given(far, 0.3)[11:])
    assert not any(given(far, 0.15))          # below even the lower floor
    assert not any(given(far, 0.3, covered=True))
    assert not any(given(far, 0.3, seated=False))   # a loose wire: the floor as before
    assert not any(given((560.0, 690.0), 0.3))      # 39 px off: a sliver may lie there


def test_an_end_seen_covered_on_alternate_frames_is_not_counted():
    """Unseen cable 78038: seated White was read 95 px off its groove, where Green's
    end lies over it, at 0.22 uncovered and 0.07 covered on alternate frames; counted
    from the far floor, it was called out and chased until the timeout. A covered
    sighting at the place being counted ends the count; elsewhere it does not."""
    from cellctl.vision.pipeline import SteadySightings, WireTip

    groove, at = (538.0, 610.0), (523.7, 700.7)

    def given(covered_every: int, covered_at=at):
        steady = SteadySightings(1, min_confidence=0.5, grooves_px=[groove])
        out = []
        for k in range(40):
            if k % covered_every == covered_every - 1:
                tip = WireTip("white", *covered_at, True, 0.07, covered=True)
            else:
                tip = WireTip("white", *at, True, 0.22)
            out.append(math.isfinite(steady.rows([tip], [True], [True])[0][0]))
        return out

    assert not any(given(2))                       # 78038: never counted
    assert not any(given(5))
    assert any(given(2, covered_at=(600.0, 760.0)))   # covered elsewhere: counted


def test_a_seated_end_seen_covered_then_sure_at_that_place_stays_covered():
    """Unseen cable 77905: seated Red runs under White to its groove; where it goes
    under, 61 px from the groove, it was read covered at 0.3 for 10 frames, then
    uncovered at 1.0 for three — taken for out, grasped there by its body and carried
    3 mm off its groove, until `reseat_limit`. A seated wire's sure sighting where its
    end was seen covered within half a second is that covered end; a loose wire's, one
    seen elsewhere, or one long after, is taken as it is."""
    from cellctl.vision.pipeline import SteadySightings, WireTip

    groove, at = (531.0, 535.0), (524.0, 595.5)

    def sure_rows(seated: bool, gap_frames: int = 0, sure_at=at):
        steady = SteadySightings(1, min_confidence=0.5, grooves_px=[groove])
        for _ in range(10):
            steady.rows([WireTip("red", *at, True, 0.3, covered=True)], [True], [seated])
        for _ in range(gap_frames):
            steady.rows([WireTip("red", None, None, False, 0.0)], [True], [seated])
        return [math.isfinite(steady.rows([WireTip("red", *sure_at, True, 1.0)], [True],
                                          [seated])[0][0]) for _ in range(3)]

    assert not any(sure_rows(seated=True))                      # 77905
    assert all(sure_rows(seated=False))
    assert all(sure_rows(seated=True, sure_at=(560.0, 640.0)))  # elsewhere
    assert all(sure_rows(seated=True, gap_frames=40))           # long after


def test_a_seated_end_seen_clear_more_often_than_covered_is_not_covered():
    """Unseen cable 81334 (varied scenes): Green pulled out of its groove lay 446 px
    from it in the open, read there at 1.0 on six frames in seven and covered at 0.3 on
    the seventh. Each covered frame renewed the memory of a covered end, so every sure
    sighting between was taken for it: Green stayed "seated" and the cell went home
    with it out. Once an end is seen clear at the place more often than covered there,
    the sure sightings are given as they are."""
    from cellctl.vision.pipeline import SteadySightings, WireTip

    groove, at = (530.0, 665.0), (271.0, 301.4)
    steady = SteadySightings(1, min_confidence=0.5, grooves_px=[groove])
    given = []
    for k in range(70):
        covered = k < 6 or k % 7 == 6
        tip = (WireTip("green", *at, True, 0.3, covered=True) if covered
               else WireTip("green", *at, True, 1.0))
        given.append(math.isfinite(steady.rows([tip], [True], [True])[0][0]))
    # the first clear sightings after six covered ones are still the covered end ...
    assert not any(given[6:12])
    # ... and once they outnumber the covered ones, the sure ones reach the estimator
    assert all(g for k, g in enumerate(given[40:], 40) if k % 7 != 6)


class _Posed:
    """The world as one frame of a closed-loop run saw it (wire shapes in metres on the
    table, the tool's image point, the jaws), recorded from that run, for the renderer:
    the frame is drawn again in its cable's scene without running the cable up to it."""

    def __init__(self, path: Path):
        d = np.load(path)
        self.seed = int(d["seed"])
        self._wires = [d[f"wire{i}"] for i in range(len(d["tips_px"]))]
        self.n_wires = len(self._wires)
        self._tool = d["tool_px"]
        self.gripper_closed = bool(d["closed"])
        self.tips = d["tips_px"]

    def wire_points_xy(self, i: int) -> np.ndarray:
        return self._wires[i]

    def tool_px(self) -> np.ndarray:
        return self._tool.copy()


def _posed_frame(cfg, name: str):
    """(world, frame, a fresh detector) for a recorded pose of a `random` cable,
    drawn in that cable's scene as `cellctl sim random` draws it."""
    from cellctl.simrun import scene_style, sim_detector

    world = _Posed(Path(__file__).parent / "data" / name)
    recipe = cfg.load_recipe()
    layout = build("random", cfg, recipe, world.seed).layout
    r = CameraRenderer(cfg, recipe, layout, seed=world.seed,
                       style=scene_style(cfg, recipe, "random", world.seed))
    return world, r.render(world, 0.0), sim_detector(cfg, recipe, r)


def test_a_wire_leaving_its_window_across_a_corner_is_not_read_short_there(cfg):
    """Unseen cable 74898: Black, out of its groove, was tracked around the groove; it
    left the window across its corner, whose sliver of wire is too narrow to count as
    wire, and its piece seemed to end there, on the dark fixture's edge: read 57 px
    short of its tip, grasped there, carried with its tip 3 mm beyond the jaws and
    released off its groove until `reseat_limit`. A piece ending within a wire's
    radius of an open side runs on: the wire is looked for on the whole frame."""
    world, f, det = _posed_frame(cfg, "black_out_across_the_window_corner.npz")
    det.detect(f.image)
    predicted = np.array(world.tips, float)
    predicted[3] = cfg.load_recipe().wires[3].groove_px     # seated, as the loop says
    tip = det.detect(f.image, predicted=predicted, gripper_px=world.tool_px())[3]
    assert 3 in det.last_reacquired
    assert tip.visible and math.hypot(tip.x - world.tips[3][0], tip.y - world.tips[3][1]) < 3.0


def test_a_held_wire_left_lying_where_it_was_is_seen_there(cfg):
    """Unseen cable 75094: the jaws shut on Black's end also caught White, lost and
    unseen under Black, and carried it; Black, reported in the jaws all the while, lay
    where it was (0.94 on the whole frame). The held wire is looked for on the whole
    frame every few frames; seen sure where it was before the jaws shut and clear of
    them, it is reported there, and tracked there on the next frames."""
    from cellctl.vision.pipeline import HELD_LOOK_EVERY

    world, f, det = _posed_frame(cfg, "black_left_lying_white_carried.npz")
    g = world.tool_px()
    lying = world.tips[3]
    assert math.hypot(*(lying - g)) > 80.0
    first = det.detect(f.image, gripper_px=g)[3]     # before: seen where it lies
    assert math.hypot(first.x - lying[0], first.y - lying[1]) < 3.0
    predicted = np.array(world.tips, float)
    predicted[3] = g                                   # the jaws carry it, says the loop
    got = [det.detect(f.image, predicted=predicted, gripper_px=g, held=3)[3]
           for _ in range(HELD_LOOK_EVERY + 3)]
    seen = [k for k, t in enumerate(got) if not t.at_gripper]
    assert seen and seen[0] <= HELD_LOOK_EVERY
    assert all(not t.at_gripper and math.hypot(t.x - lying[0], t.y - lying[1]) < 3.0
               for t in got[seen[0]:])


def test_a_held_wire_taken_up_is_still_reported_in_the_jaws(cfg):
    """The look for a held wire left lying does not move a wire the jaws did take up:
    its end, seen before the grasp far from where the jaws now are, is gone from there."""
    from cellctl.vision.pipeline import HELD_LOOK_EVERY

    world, f, det = _posed_frame(cfg, "black_left_lying_white_carried.npz")
    g = world.tool_px()
    det.detect(f.image, gripper_px=g)
    predicted = np.array(world.tips, float)
    predicted[1] = g      # White is the one in the jaws
    got = [det.detect(f.image, predicted=predicted, gripper_px=g, held=1)[1]
           for _ in range(HELD_LOOK_EVERY + 3)]
    assert all(t.at_gripper for t in got)


def test_a_carried_wire_seen_lying_still_is_predicted_where_it_lies():
    """Moving jaws did not take the wire up: its sightings stay at one image point
    while their offset from the jaws changes by more than the gate every frame, so no
    slip is ever confirmed. Three sightings at one place: predicted there, and not as
    carried (the exported state has no carried offset)."""
    est = TipEstimator(1, 1 / 60)
    est.set_carrier(0)
    lies = (560.0, 420.0)
    seen = lambda tc: (400.0 + 2400.0 * tc, 300.0) if tc < 0.05 else lies   # noqa: E731
    _carrying(est, 0.3, seen, speed=2400.0)
    pos, _ = est.predict(0.3)
    assert pos[0] == pytest.approx(list(lies), abs=1.0)
    flat = [0.0] * 2
    assert est.export_state(list(flat), list(flat), [0.0], [0.0])[3] == 0.0
