"""`cellctl vision detect` / `teach` on image files written from the simulated camera."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from scenes import scene

from cellctl.vision.bayer import demosaic


def cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", "vision", *args],
                          capture_output=True, text=True, cwd=cwd)


@pytest.fixture(scope="module")
def images(cfg, tmp_path_factory):
    recipe, world, renderer, f = scene(cfg, 3)
    d = tmp_path_factory.mktemp("img")
    cv2.imwrite(str(d / "raw.png"), f.image)
    cv2.imwrite(str(d / "frame.jpg"), demosaic(f.image, "BayerBG8"),
                [cv2.IMWRITE_JPEG_QUALITY, 95])
    return d, f.truth.tips_px, recipe, _on_the_wires(world, renderer)


def _on_the_wires(world, renderer) -> list:
    """A point on each wire's insulation a wire width behind its tip (the tip is the
    insulation's very end), off the specular stripe (which runs on the side towards
    the light): where an operator clicks to teach its colour."""
    from sim_backend.tube import LIGHT_DIR

    out = []
    for i in range(world.n_wires):
        xy = world.wire_points_xy(i)
        px = renderer.camera.project(np.column_stack([xy, np.full(len(xy), world.layout.z_m)]))
        u = (px[-1] - px[-2]) / np.linalg.norm(px[-1] - px[-2])
        n = np.array([-u[1], u[0]])
        away = n if n @ LIGHT_DIR > 0 else -n
        out.append(px[-1] - renderer.wire_px * u + 0.25 * renderer.wire_px * away)
    return out


def test_detect_json_one_object_per_image(images, root):
    d, truth, recipe, _points = images
    r = cli("detect", "--json", "--bayer", "BG", str(d / "raw.png"), cwd=root)
    assert r.returncode == 0, r.stderr
    r2 = cli("detect", "--json", str(d / "frame.jpg"), cwd=root)
    assert r2.returncode == 0, r2.stderr
    for line, tol in ((r.stdout, 3.0), (r2.stdout, 3.5)):
        objs = [json.loads(s) for s in line.strip().splitlines()]
        assert len(objs) == 1 and set(objs[0]) == {"image", "wires", "elapsed_ms"}
        wires = objs[0]["wires"]
        assert [w["color"] for w in wires] == recipe.colors
        for w, (u, v) in zip(wires, truth, strict=True):
            assert w["visible"] and set(w) == {"color", "x", "y", "visible", "confidence"}
            assert np.hypot(w["x"] - u, w["y"] - v) < tol


def test_detect_errors_name_the_file(images, root):
    d, _, _, _ = images
    r = cli("detect", str(d / "missing.png"), str(d / "raw.png"), cwd=root)
    assert r.returncode == 1
    assert "missing.png: no such file" in r.stderr
    assert "raw.png: a single-channel image" in r.stderr and "--bayer" in r.stderr


def test_teach_then_detect_with_the_taught_colours(images, root, tmp_path):
    d, _truth, recipe, points = images
    at = []
    for c, (u, v) in zip(recipe.colors, points, strict=True):
        at += ["--at", f"{c}={u:.0f},{v:.0f}"]
    out = tmp_path / "batch7.yaml"
    r = cli("teach", str(d / "raw.png"), "--bayer", "BG", "--recipe", "usb4", *at,
            "-o", str(out), cwd=root)
    assert r.returncode == 0, r.stderr
    r = cli("detect", "--json", "--bayer", "BG", "--colors", str(out), str(d / "raw.png"),
            cwd=root)
    wires = json.loads(r.stdout)["wires"]
    assert all(w["visible"] for w in wires)
    bad = cli("teach", str(d / "raw.png"), "--bayer", "BG", "--recipe", "usb4",
              "--at", "red=10", "-o", str(out), cwd=root)
    assert bad.returncode == 1 and "expected COLOR=X,Y" in bad.stderr


def test_detect_with_the_gripper_in_view(images, root):
    """--tool-px masks the gripper as the loop does: open jaws over the red wire's end
    hide it; shut jaws hold it and report it at the grasp point; the others unchanged."""
    d, truth, recipe, _points = images
    u, v = truth[0]
    raw = ["--json", "--bayer", "BG", str(d / "raw.png")]
    free = json.loads(cli("detect", *raw, cwd=root).stdout)["wires"]
    r = cli("detect", "--tool-px", f"{u:.1f},{v:.1f}", *raw, cwd=root)
    assert r.returncode == 0, r.stderr
    open_ = json.loads(r.stdout)["wires"]
    assert not open_[0]["visible"]
    r = cli("detect", "--tool-px", f"{u:.1f},{v:.1f},closed", *raw, cwd=root)
    held = json.loads(r.stdout)["wires"]
    assert held[0]["visible"] and np.hypot(held[0]["x"] - u, held[0]["y"] - v) < 6.0
    far = [i for i in range(1, len(recipe.colors))
           if np.hypot(truth[i][0] - u, truth[i][1] - v) > 150]
    for i in far:
        assert open_[i]["visible"] and abs(open_[i]["x"] - free[i]["x"]) < 1.0
    bad = cli("detect", "--tool-px", "1,2,3", *raw, cwd=root)
    assert bad.returncode == 2 and "--tool-px '1,2,3': expected X,Y or X,Y,closed" in bad.stderr
