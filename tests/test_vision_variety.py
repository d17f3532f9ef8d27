"""A line's variety in the simulated camera, and the detector on it (issue 11).

The renderer: every cut shape ends its insulation at the world's tip; bare conductor
is drawn beyond it; the per-seed style covers every cut, fixture, metal and
distractor. The detector: on varied scenes it reports no tip confidently on something
else, finds flat and angled ends on their insulation's end (the old cap model put them
9–10 px inside), and does not take bright jaws or tinned copper for white insulation.
"""

import math

import numpy as np
import pytest

from cellctl.bench.vision import cable_lens
from cellctl.vision.colors import ColorTable
from cellctl.vision.pipeline import WireDetector
from sim_backend.render import CameraRenderer, Lighting
from sim_backend.scenarios import build
from sim_backend.scene_style import CUTS, FIXTURE_DARK, JAWS, SceneStyle, for_cable
from sim_backend.tube import draw_tube
from sim_backend.world import SimWorld

TABLE = 116


def _axis_edge(img: np.ndarray, row: int, x_from: int, x_to: int, inside: float) -> float:
    """Where the grey level along a row first crosses halfway from `inside` to the
    table, scanning right (sub-pixel, linear between pixels)."""
    prof = img[row, x_from:x_to].mean(axis=1)
    f = (prof - inside) / (TABLE - inside)
    k = int(np.nonzero(f >= 0.5)[0][0])
    return x_from + k - 1 + (0.5 - f[k - 1]) / (f[k] - f[k - 1])


@pytest.mark.parametrize("cut", CUTS)
def test_every_cut_ends_its_insulation_at_the_tip(cut):
    img = np.full((100, 200, 3), TABLE, np.uint8)
    tip_x = 150.3
    draw_tube(img, np.array([[20.0, 50.0], [100.0, 50.0], [tip_x, 50.0]]), 20.0,
              (28, 28, 30), cut, 0.4, highlight=0.0)
    assert _axis_edge(img, 50, 130, 170, 28.0) == pytest.approx(tip_x, abs=0.3)


def test_bare_conductor_is_drawn_beyond_the_insulation():
    img = np.full((100, 200, 3), TABLE, np.uint8)
    draw_tube(img, np.array([[20.0, 50.0], [100.0, 50.0], [140.0, 50.0]]), 20.0,
              (35, 30, 200), "flat", 0.0, highlight=0.0, conductor_px=24.0,
              conductor_bgr=(62, 118, 192))
    assert tuple(img[50, 136]) == (35, 30, 200)           # insulation up to the tip
    assert abs(int(img[53, 150][0]) - 62) < 12 and abs(int(img[53, 150][2]) - 192) < 12
    assert (img[50, 168] == TABLE).all()                  # and no further than its length
    assert (img[38, 150] == TABLE).all()                  # half as wide as the wire


def test_random_styles_cover_the_variety():
    colors = [(35, 30, 200), (228, 232, 232), (60, 150, 35), (30, 28, 28)]
    styles = [SceneStyle.random(s, 4, colors) for s in range(60)]
    assert {c for st in styles for c in st.cuts} == set(CUTS)
    assert any(st.copper(0) > 0 for st in styles) and any(st.copper(0) == 0 for st in styles)
    assert {st.fixture == FIXTURE_DARK for st in styles} == {True, False}
    assert {st.jaws_bgr for st in styles} >= {JAWS["bright"], JAWS["dark"]}
    kinds = {d.kind for st in styles for d in st.distractors}
    assert kinds == {"label", "wire"}
    assert any(st.shadow > 0 for st in styles) and len({st.diameter_scale for st in styles}) > 50
    # a seed is a style: the same cable looks the same each time
    assert SceneStyle.random(7, 4, colors) == SceneStyle.random(7, 4, colors)


TWO_LIGHTS = (Lighting(), Lighting(gain=1.3, noise_dn=3.0))


def _varied_frames(cfg, seeds, lights=TWO_LIGHTS):
    recipe = cfg.load_recipe()
    for seed in seeds:
        layout = build("random", cfg, recipe, seed).layout
        style = for_cable(cfg, recipe, seed)
        cable_cfg = cfg.model_copy(update={"camera": cfg.camera.model_copy(
            update={"distortion": cable_lens(seed)})})
        world = SimWorld(cable_cfg, recipe, layout, seed=seed)
        for k, light in enumerate(lights):
            r = CameraRenderer(cable_cfg, recipe, layout, seed=100 * seed + k, lighting=light,
                               style=style)
            yield cable_cfg, recipe, style, r.render(world, 0.0)


@pytest.fixture(scope="module")
def varied(cfg):
    """Tips over six varied cables not used while tuning (2100–2105), two lightings."""
    rows = []
    for cable_cfg, recipe, style, f in _varied_frames(cfg, range(2100, 2106)):
        det = WireDetector.from_config(cable_cfg, recipe, colors=ColorTable.from_recipe(recipe))
        for i, t in enumerate(det.detect(f.image)):
            if f.truth.covered[i]:
                continue
            u, v = f.truth.tips_px[i]
            e = math.hypot(t.x - u, t.y - v) if t.visible else math.inf
            rows.append((style.cut(i)[0], t.confidence, e))
    return rows


def test_no_confident_tip_on_something_else(cfg, varied):
    sure = [e for _cut, c, e in varied if c >= cfg.vision.min_confidence]
    assert len(sure) >= 0.75 * len(varied)          # most tips are reported as sure
    assert max(sure) <= 5.0
    assert math.sqrt(np.mean(np.square(sure))) <= 1.5


def test_flat_and_angled_ends_are_found_on_their_insulation(cfg, varied):
    cut_ends = [e for cut, c, e in varied if cut != "round" and c >= cfg.vision.min_confidence]
    assert len(cut_ends) >= 10 and np.median(cut_ends) <= 1.5


def test_bright_jaws_in_a_still_image_are_not_a_white_tip(cfg):
    """A bright metal gripper in view and no pose given (a still image): white's tip is
    not reported with confidence on the jaws."""
    recipe = cfg.load_recipe()
    layout = build("random", cfg, recipe, 5).layout
    world = SimWorld(cfg, recipe, layout, seed=5)
    style = SceneStyle(jaws_bgr=JAWS["bright"], body_bgr=(206, 208, 210))
    f = CameraRenderer(cfg, recipe, layout, seed=5, style=style).render(world, 0.0)
    det = WireDetector.from_config(cfg, recipe, colors=ColorTable.from_recipe(recipe))
    white = det.detect(f.image)[recipe.colors.index("white")]
    tool = f.truth.tool_px
    on_jaws = white.visible and math.hypot(white.x - tool[0], white.y - tool[1]) < 60
    assert not (on_jaws and white.confidence >= cfg.vision.min_confidence)
    u, v = f.truth.tips_px[recipe.colors.index("white")]
    assert white.visible and math.hypot(white.x - u, white.y - v) < 3.0


def test_an_end_read_turned_from_its_heading_is_unsure(cfg):
    """A black wire whose end lies against a dark groove slot's end (bench vision cable
    2028, its white-balance lighting): the mask runs into the slot, and the end's axis
    came out across the wire, the tip 17 px off at 1.0. An end whose axis turns that
    far from the heading the wire came in on is not sure to be the wire's own."""
    from cellctl.bench.vision import _frames

    # the bench's own frame: its renderer's seed goes with the lighting's index (3)
    _seed, cable_cfg, recipe, f, _k, _style = next(
        fr for fr in _frames(cfg, 1, 2028, varied=True) if fr[4] == 3)
    det = WireDetector.from_config(cable_cfg, recipe, colors=ColorTable.from_recipe(recipe))
    black = recipe.colors.index("black")
    t = det.detect(f.image)[black]
    u, v = f.truth.tips_px[black]
    assert t.visible
    off_px = math.hypot(t.x - u, t.y - v)
    assert off_px <= 5.0 or t.confidence < cfg.vision.min_confidence, (off_px, t.confidence)


def test_an_end_where_a_wire_leaves_the_picture_is_not_a_sure_tip(cfg):
    """Bench vision cable 13036 (unseen, its first lighting): Red's path from the
    sheath bridged along Black, laid over it, to a neighbouring cable's wire entering
    the view, and Red's end was read where that wire leaves the picture, 722 px from
    Red's tip, at 0.53. An end at the image's border is where a wire leaves the view,
    not a tip seen; no tip is sure there."""
    from cellctl.bench.vision import _frames

    _seed, cable_cfg, recipe, f, _k, _style = next(
        fr for fr in _frames(cfg, 1, 13036, varied=True) if fr[4] == 0)
    det = WireDetector.from_config(cable_cfg, recipe, colors=ColorTable.from_recipe(recipe))
    h, w = f.image.shape[:2]
    tips = det.detect(f.image)
    for t, (u, v) in zip(tips, f.truth.tips_px, strict=True):
        if t.visible and t.confidence >= cfg.vision.min_confidence:
            assert math.hypot(t.x - u, t.y - v) <= 5.0, t
    red = tips[recipe.colors.index("red")]
    near_edge = min(red.x, red.y, w - 1 - red.x, h - 1 - red.y) < det.wire_width_px
    assert not near_edge or red.confidence < cfg.vision.min_confidence, red


def test_a_white_wire_with_a_clipped_channel_is_still_white(cfg):
    """Bench vision cable 1000 in its bluish, brighter lighting (index 4): the white
    wire's green and red channels clip while the table's do not, the normalisation
    tints what is left, and white was not found at all. A clipped pixel is given the
    colour a saturated one takes in that frame as white's too."""
    from cellctl.bench.vision import _frames

    _seed, cable_cfg, recipe, f, _k, _style = next(
        fr for fr in _frames(cfg, 1, 1000, varied=True) if fr[4] == 4)
    det = WireDetector.from_config(cable_cfg, recipe, colors=ColorTable.from_recipe(recipe))
    tips = det.detect(f.image)
    white = recipe.colors.index("white")
    u, v = f.truth.tips_px[white]
    t = tips[white]
    assert t.visible and t.confidence >= cfg.vision.min_confidence, t
    assert math.hypot(t.x - u, t.y - v) < 2.0
    # and no other wire read wrong for it: a sure tip is on its own wire
    for tp, (tu, tv) in zip(tips, f.truth.tips_px, strict=True):
        assert tp.confidence < cfg.vision.min_confidence or math.hypot(
            tp.x - tu, tp.y - tv) < 3.0, tp


def test_a_neighbours_bare_conductor_beyond_an_end_is_not_its_tip(cfg):
    """Bench vision cable 2000: Red's tinned conductor, in white's band, lies beyond
    White's end along White's heading, two wire widths aside. Everything of white's
    colour around the end went into the tip's analysis, and White's tip was read on
    Red's conductor, 100 px off (unsure), with Red made unsure too for sharing it.
    Only the pieces of mask at the end count."""
    from cellctl.bench.vision import _frames

    _seed, cable_cfg, recipe, f, _k, _style = next(_frames(cfg, 1, 2000, varied=True))
    det = WireDetector.from_config(cable_cfg, recipe, colors=ColorTable.from_recipe(recipe))
    tips = det.detect(f.image)
    for name in ("white", "red"):
        k = recipe.colors.index(name)
        u, v = f.truth.tips_px[k]
        t = tips[k]
        assert t.visible and t.confidence >= cfg.vision.min_confidence, t
        assert math.hypot(t.x - u, t.y - v) < 2.0, t


def test_a_half_masked_black_end_is_read_on_its_axis(cfg):
    """Bench vision cable 1029: Black's lit side is out of black's band, so only half
    its width is mask, and near its end the wire bends. Two sections behind the end show
    both silhouette edges; the two farther back show one each, and the half-width added
    to it put their centres where the bend and the shade moved that edge: the line
    through all four tilted ~25°, and the flat cut was read at its corner, 10-11 px
    off at 0.8-0.9, in five lightings of six. With two sections that show both edges,
    the axis is fitted through those alone."""
    _sure_and_near(cfg, 1029, 0, "black", 2.0)


def _sure_and_near(cfg, seed: int, light: int, name: str, within_px: float) -> None:
    """Wire `name` of bench vision cable `seed` in lighting `light` is read sure and
    within `within_px` of its tip."""
    from cellctl.bench.vision import _frames

    for _seed, cable_cfg, recipe, f, k, _style in _frames(cfg, 1, seed, varied=True):
        if k != light:
            continue
        det = WireDetector.from_config(cable_cfg, recipe, colors=ColorTable.from_recipe(recipe))
        i = recipe.colors.index(name)
        t = det.detect(f.image)[i]
        u, v = f.truth.tips_px[i]
        assert t.visible and t.confidence >= cfg.vision.min_confidence, t
        assert math.hypot(t.x - u, t.y - v) < within_px, t
        return
    raise AssertionError(f"no frame in lighting {light}")


@pytest.mark.parametrize(("seed", "light", "name"), [(7026, 0, "white"), (7031, 1, "black")])
def test_a_round_end_is_read_at_its_tip_not_where_it_narrows(cfg, seed, light, name):
    """Bench vision cable 7026: White's round end over tinned copper; 7031: Black's
    round end on the dark fixture. A round end is less than 70 % of a wire's width for
    its last ~0.7 radii, so the mask narrows there and the crossing to what lies beyond
    is that far on; half-way to it the cap is narrower than a wire, and the crossing
    was taken for a bare conductor's end: both read 7 px short of their tips at 0.3.
    The section a quarter of the way, wider than a conductor, tells them apart."""
    _sure_and_near(cfg, seed, light, name, 2.5)


@pytest.mark.parametrize("seed", [6016, 6022])
def test_an_end_whose_mask_leans_is_read_on_the_wire_s_own_axis(cfg, seed):
    """Bench vision cables 6016 and 6022 in the blurred, noisy sixth lighting: Black's
    lit side is out of its band and the end's mask is lopsided, so the mask's axis is
    ~30° off the wire's; the sections' centres gave the wire's, but too far from the
    mask's to be believed, and the tip was read 10 px across from it at 0.92. Measured
    straight across, every section shows the wire's width: that axis is taken."""
    _sure_and_near(cfg, seed, 5, "black", 2.5)


def test_a_conductor_of_a_colour_between_insulation_and_table_is_not_insulation(cfg):
    """Bench vision cable 9009, second lighting: White's angled end with a millimetre of
    tinned copper beyond it. Along the axis the colour steps from white to the
    conductor's grey, holds there, then falls to the table's; half-way from white to
    the table lies on the conductor, and the tip was read there, 8 px out, at 1.0. A
    level held part-way before the half-way crossing is something beyond the
    insulation: the tip is the first step."""
    _sure_and_near(cfg, 9009, 1, "white", 2.5)
