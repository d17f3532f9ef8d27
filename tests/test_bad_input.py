"""Bad input, as a new user gives it: configs, images, calibration samples and command
line arguments. What used to hang, crash, or pass and break a run later is refused,
with the file, line, field or option named."""

import json
import subprocess
import sys
import time

import pytest

from cellctl.config import ConfigError, load_config


def write(tmp_path, text: str, name="c.yaml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.fixture
def base(root):
    return (root / "config" / "sim.yaml").read_text()


def test_nan_and_inf_are_refused_in_float_fields(tmp_path, base, root):
    base = base.replace("recipes_dir: recipes", f"recipes_dir: {root / 'config' / 'recipes'}")
    for old, new, field in (("  fps: 60", "  fps: .inf", "camera.fps"),
                            ("  fps: 60", "  fps: 1e300", "camera.fps"),
                            ("  latency_s: 0.015", "  latency_s: .nan", "camera.latency_s")):
        with pytest.raises(ConfigError) as e:
            load_config(write(tmp_path, base.replace(old, new)))
        assert field in str(e.value)
    text = base.replace("home_px: [820.0, 620.0]", "home_px: [.nan, 620.0]")
    with pytest.raises(ConfigError, match=r"controller.home_px.0"):
        load_config(write(tmp_path, text))


def test_nested_aliases_are_refused_quickly(tmp_path):
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 9)]
    p = write(tmp_path, "\n".join(lines) + "\n")
    t0 = time.monotonic()
    with pytest.raises(ConfigError, match="aliases"):
        load_config(p)
    assert time.monotonic() - t0 < 2.0


def test_duplicate_keys_binary_and_non_utf8_files_are_named(tmp_path, base):
    base = base.replace("recipes_dir: recipes", "recipes_dir: /nonexistent")
    with pytest.raises(ConfigError, match=r"duplicate key 'fps' \(first on line \d+\)"):
        load_config(write(tmp_path, base.replace("  fps: 60", "  fps: 60\n  fps: 30")))
    p = tmp_path / "b.yaml"
    p.write_bytes(b"\x7fELF\x02\x01\x01\x00\x00\x00")
    with pytest.raises(ConfigError, match="binary file"):
        load_config(p)
    p.write_bytes("camera: caf\u00e9".encode("latin-1"))
    with pytest.raises(ConfigError, match="not UTF-8"):
        load_config(p)


def test_config_check_names_the_problem_and_exits_1(tmp_path, base):
    p = write(tmp_path, base.replace("  fps: 60", "  fps: .inf"))
    r = subprocess.run([sys.executable, "-m", "cellctl.cli", "config", "check", str(p)],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 1 and "camera.fps" in r.stderr and "Traceback" not in r.stderr


def cellctl(*args, cwd=None, timeout=30):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


@pytest.mark.parametrize("args, says", [
    (["bench", "controller", "--recipe", "nope"], "--recipe"),
    (["bench", "cycle", "--seeds", "0"], "--seeds: 0 is outside"),
    (["bench", "cycle", "--jobs", "999"], "--jobs"),
    (["bench", "loop", "--duration", "-3"], "--duration"),
    (["calibrate", "intrinsics", "a.png", "--square-mm", "0", "-o", "x.yaml"], "--square-mm"),
    (["sim", "exp1", "--plot", "/nonexistent/x.png"], "--plot /nonexistent/x.png: no folder"),
    (["sim", "exp1", "--record", "/"], "--record /: is a folder"),
])
def test_command_line_errors_name_the_option_and_exit_2(args, says):
    t0 = time.monotonic()
    r = cellctl(*args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert says in r.stderr and "Traceback" not in r.stderr
    assert time.monotonic() - t0 < 10


def test_images_too_small_or_odd_are_named_and_the_others_still_processed(cfg, tmp_path):
    import cv2
    from scenes import scene

    _, _, _, f = scene(cfg, 3)
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), f.image)
    tiny = tmp_path / "tiny.png"
    cv2.imwrite(str(tiny), f.image[:1, :1])
    odd = tmp_path / "odd.png"
    cv2.imwrite(str(odd), f.image[:1023, :1279])
    r = cellctl("vision", "detect", "--json", "--bayer", "BG", str(tiny), str(good), str(odd))
    assert r.returncode == 1
    assert "tiny.png: 1x1" in r.stderr and "odd.png: 1279x1023" in r.stderr
    assert "Traceback" not in r.stderr
    objs = [json.loads(line) for line in r.stdout.splitlines()]
    assert [o["image"] for o in objs] == [str(good)]


def test_degenerate_handeye_samples_are_refused(tmp_path):
    p = tmp_path / "samples.csv"
    p.write_text("\n".join(["-0.6,1.3,0.001,640,512"] * 10) + "\n")
    r = cellctl("calibrate", "handeye", str(p), "-o", str(tmp_path / "cal.yaml"))
    assert r.returncode == 1 and "distinct samples" in r.stderr
    assert not (tmp_path / "cal.yaml").exists()
