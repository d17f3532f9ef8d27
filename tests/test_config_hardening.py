"""Config files a person edits by hand: what used to hang, or pass and break a run
later, is now refused at load with the file, line and field named."""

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
