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


def test_a_setting_that_does_nothing_loads_with_a_note_naming_it(tmp_path, base, root, caplog):
    base = base.replace("recipes_dir: recipes", f"recipes_dir: {root / 'config' / 'recipes'}")
    assert "stiffness_n_m" not in base
    assert "\nsim:\n" in base and "\n  groove:" not in base
    p = write(tmp_path, base.replace("\nsim:\n", "\nsim:\n  groove:\n    stiffness_n_m: 3000\n"))
    with caplog.at_level("WARNING", logger="cellctl.config"):
        load_config(p)
    assert "sim.groove.stiffness_n_m: ignored" in caplog.text
    r = subprocess.run([sys.executable, "-m", "cellctl.cli", "config", "check", str(p)],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    assert "note: sim.groove.stiffness_n_m: ignored" in r.stdout
    assert "sim.gripper.stiffness_n_m" not in r.stdout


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
    (["run", "--port", "99999"], "--port: 99999 is outside"),
    (["run", "--cables", "0"], "--cables must be at least 1"),
    (["bench", "service", "--rate", "-1"], "--rate"),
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


def _cfg_with(tmp_path, root, base, *edits, recipe=None):
    text = base.replace("recipes_dir: recipes", f"recipes_dir: {tmp_path}")
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    usb4 = (root / "config" / "recipes" / "usb4.yaml").read_text()
    (tmp_path / "usb4.yaml").write_text(recipe(usb4) if recipe else usb4)
    return write(tmp_path, text)


@pytest.mark.parametrize("edits, recipe, says", [
    ([("position_m: [0.35, 0.0, 0.33]", "position_m: [0.35, 0.0, -0.33]")], None,
     "camera.pose.position_m"),
    ([("rpy_rad: [3.1316, 0.012, 0.018]", "rpy_rad: [0.0, 0.0, 0.0]")], None,
     "does not look down"),
    ([("z_range_m: [0.0, 0.05]", "z_range_m: [0.05, 0.0]")], None, "z_range_m: min 0.05"),
    ([("width_px: 1280", "width_px: 40000")], None, "camera.width_px"),
    ([("home_px: [820.0, 620.0]", "home_px: [5000.0, 620.0]")], None, "outside the 1280x1024"),
    ([], lambda r: r.replace("[538.0, 610.0]", "[531.0, 536.0]"), "grooves must be at least"),
    ([], lambda r: r.replace("[530.0, 665.0]", "[1530.0, 665.0]"),
     "wires.2.groove_px (green)"),
    ([("multicast_scouting: false", "multicast_scouting: false\n  sched_fifo_priority: 80")],
     None, "zenoh.sched_fifo_priority (80) must be below loop.sched_fifo_priority (80)"),
    ([("rate_hz: 1000", "rate_hz: 1000\n  io_thread_priority: 85")],
     None, "loop.io_thread_priority (85) must be below loop.sched_fifo_priority (80)"),
    ([("rate_hz: 1000", "rate_hz: 1000\n  sched_fifo_priority: 55\n  io_thread_priority: 30")],
     None, "hil.sched_fifo_priority (60) must be below loop.sched_fifo_priority (55)"),
])
def test_cross_field_problems_are_named(tmp_path, root, base, edits, recipe, says):
    with pytest.raises(ConfigError) as e:
        load_config(_cfg_with(tmp_path, root, base, *edits, recipe=recipe))
    assert says in str(e.value)


def test_config_check_opens_the_colour_file_and_builds_the_drivers(tmp_path, root):
    hil = (root / "config" / "hil.yaml").read_text()
    hil = hil.replace("recipes_dir: recipes", f"recipes_dir: {root / 'config' / 'recipes'}")
    hil = hil.replace("eds/cellctl_cia401_io.eds", "eds/missing.eds")
    bad = write(tmp_path, hil + "\n".replace("\n", ""), name="hil.yaml")
    (tmp_path / "colors.yaml").write_text("not: a colour table\n")
    r = cellctl("config", "check", str(bad))
    assert r.returncode == 1 and "drivers.gripper (cia401)" in r.stderr
    assert "missing.eds" in r.stderr


# ---- property: any YAML of the schema's shape loads or is a ConfigError ------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_leaf = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                  st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
_value = st.recursive(_leaf, lambda kids: st.lists(kids, max_size=4)
                      | st.dictionaries(st.text(max_size=6), kids, max_size=4), max_leaves=12)
_PATHS = [("camera", "fps"), ("camera", "width_px"), ("camera", "intrinsics"),
          ("camera", "pose", "position_m"), ("robot", "link1"), ("robot", "tau_max"),
          ("controller", "home_px"), ("controller", "grip"), ("loop",), ("sim", "wire"),
          ("vision", "window_px"), ("recipe",), ("drivers", "motion"), ("cell", "name"),
          ("robot", "joint_limits"), ("controller", "kappa_I")]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(edits=st.lists(st.tuples(st.sampled_from(_PATHS), _value), min_size=1, max_size=3))
def test_load_config_on_random_yaml_loads_or_names_a_problem(tmp_path, root, edits):
    import yaml

    data = yaml.safe_load((root / "config" / "sim.yaml").read_text())
    data["recipes_dir"] = str(root / "config" / "recipes")
    for path, value in edits:
        cur = data
        for key in path[:-1]:
            if not isinstance(cur.get(key), dict):
                cur[key] = {}
            cur = cur[key]
        cur[path[-1]] = value
    p = tmp_path / "random.yaml"
    p.write_text(yaml.safe_dump(data))
    t0 = time.monotonic()
    try:
        load_config(p)
    except ConfigError as e:
        assert str(e)
    assert time.monotonic() - t0 < 5


def test_mujoco_warnings_go_to_the_log_not_to_a_file(tmp_path, monkeypatch, caplog):
    import math

    import mujoco

    import sim_backend.world  # noqa: F401  (installs the handler)

    monkeypatch.chdir(tmp_path)
    m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><body><joint type="slide"/>'
                                       '<geom size="0.1"/></body></worldbody></mujoco>')
    d = mujoco.MjData(m)
    d.qpos[0] = math.nan
    with caplog.at_level("WARNING", logger="cellctl.sim"):
        mujoco.mj_step(m, d)
    assert any("MuJoCo: Nan" in r.message for r in caplog.records)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_every_option_has_help_text():
    import argparse

    from cellctl.cli import build_parser

    missing = []

    def walk(p, path):
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sub in a.choices.items():
                    walk(sub, [*path, name])
            elif not a.help and a.dest != "help":
                missing.append(f"{' '.join(path)} {a.option_strings or a.dest}")

    walk(build_parser(), ["cellctl"])
    assert missing == []


@pytest.mark.parametrize("text, mode, says", [
    ("mes=0123456789abcdefgh\n", 0o644, "readable by others (chmod 600"),
    ("boss=0123456789abcdefgh\n", 0o600, "line 1: expected role=token"),
    ("mes=short\n", 0o600, "line 1: the mes token is shorter than 16 characters"),
    ("", 0o600, None),
])
def test_a_bad_tokens_file_is_named_before_anything_starts(tmp_path, text, mode, says):
    f = tmp_path / "tokens"
    f.write_text(text)
    f.chmod(mode)
    if says is None:         # an empty file: no tokens, so no listening beyond loopback
        r = cellctl("run", "--tokens-file", str(f), "--host", "0.0.0.0",
                    "--data-dir", str(tmp_path))
        assert r.returncode == 2 and "no API tokens configured" in r.stderr
        return
    r = cellctl("run", "--tokens-file", str(f), "--data-dir", str(tmp_path))
    assert r.returncode == 1 and says in r.stderr and "Traceback" not in r.stderr
