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
    recipe, _, _, f = scene(cfg, 3)
    d = tmp_path_factory.mktemp("img")
    cv2.imwrite(str(d / "raw.png"), f.image)
    cv2.imwrite(str(d / "frame.jpg"), demosaic(f.image, "BayerBG8"),
                [cv2.IMWRITE_JPEG_QUALITY, 95])
    return d, f.truth.tips_px, recipe


def test_detect_json_one_object_per_image(images, root):
    d, truth, recipe = images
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
    d, _, _ = images
    r = cli("detect", str(d / "missing.png"), str(d / "raw.png"), cwd=root)
    assert r.returncode == 1
    assert "missing.png: no such file" in r.stderr
    assert "raw.png: a single-channel image" in r.stderr and "--bayer" in r.stderr


def test_teach_then_detect_with_the_taught_colours(images, root, tmp_path):
    d, truth, recipe = images
    at = []
    for c, (u, v) in zip(recipe.colors, truth, strict=True):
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
