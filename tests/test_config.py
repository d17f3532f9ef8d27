"""Configuration: the embedded default loads, and a broken file names file, line, field."""

import subprocess
import sys
import textwrap

import pytest

from cellctl.config import ConfigError, load_config, load_recipe


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cellctl.cli", *args], capture_output=True,
                          text=True, env=env)


def test_embedded_default_is_valid(root):
    r = _cli("config", "check", str(root / "config" / "sim.yaml"))
    assert r.returncode == 0, r.stderr
    assert "recipe usb4: red, white, green, black" in r.stdout


def test_paper_defaults(cfg):
    c = cfg.controller
    assert (c.delta_I_px, c.delta_II_px, c.kappa_I, c.kappa_II) == (15.0, 30.0, 0.7, 0.7)
    recipe = cfg.load_recipe()
    assert recipe.colors == ["red", "white", "green", "black"]
    assert [w.groove_px for w in recipe.wires] == [[531, 535], [538, 610], [530, 665], [531, 719]]


def test_lan8_is_t568b(cfg):
    assert cfg.load_recipe("lan8").colors == [
        "white-orange", "orange", "white-green", "blue",
        "white-blue", "green", "white-brown", "brown"]


BROKEN = """\
robot:
  link1: {length_m: 0.25, mass_kg: -3.0, com_m: 0.125, inertia_kgm2: 0.020}
  link2: {length_m: 0.20, mass_kg: 1.8, com_m: 0.090, inertia_kgm2: 0.008}
  z_mass_kg: 0.6
  tau_max: [12.0, 6.0, 30.0]
camera:
  intrinsics: {fx_px: 6600.0, fy_px: 6600.0, cx_px: 640.0, cy_px: 512.0}
  pose: {position_m: [0.35, 0.0, 0.33], rpy_rad: [3.14, 0, 0]}
controller:
  kapa_I: 0.7
recipes_dir: RECIPES
"""


@pytest.fixture
def broken(tmp_path, root):
    p = tmp_path / "broken.yaml"
    p.write_text(BROKEN.replace("RECIPES", str(root / "config" / "recipes")))
    return p


def test_check_names_file_line_field_and_reason(broken):
    r = _cli("config", "check", str(broken))
    assert r.returncode == 1
    err = r.stderr
    assert f"{broken}: line 2: robot.link1.mass_kg: Input should be greater than 0" in err
    assert f"{broken}: line 10: controller.kapa_I: unknown field" in err
    assert "2 problem(s)" in err


def test_model_level_rules_are_checked(tmp_path, root):
    text = (root / "config" / "sim.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("com_m: 0.090", "com_m: 0.9").replace(
        "recipes_dir: recipes", f"recipes_dir: {root / 'config' / 'recipes'}"))
    with pytest.raises(ConfigError) as e:
        load_config(bad)
    assert "robot.link2" in str(e.value) and "lies beyond length_m" in str(e.value)


def test_yaml_syntax_error_names_the_line(tmp_path):
    p = tmp_path / "syntax.yaml"
    p.write_text("robot:\n  link1: [1, 2\ncamera: {}\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "YAML syntax" in str(e.value) and "line 3" in str(e.value)


def test_missing_file_and_missing_recipe(tmp_path, root):
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "nope.yaml")
    text = (root / "config" / "sim.yaml").read_text().replace("recipe: usb4", "recipe: usb9")
    text = text.replace("recipes_dir: recipes", f"recipes_dir: {root / 'config' / 'recipes'}")
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError, match="no recipe file"):
        load_config(p)


def test_environment_overrides(root):
    cfg = load_config(root / "config" / "sim.yaml",
                      environ={"CELLCTL__API__PORT": "9090",
                               "CELLCTL__API__TOKENS__MES": "s3cret-0123456789ab"})
    assert cfg.api.port == 9090 and cfg.api.tokens["mes"] == "s3cret-0123456789ab"
    with pytest.raises(ConfigError) as e:
        load_config(root / "config" / "sim.yaml", environ={"CELLCTL__API__PORT": "http"})
    assert "api.port (from environment CELLCTL__API__PORT)" in str(e.value)


def test_recipe_errors(tmp_path):
    p = tmp_path / "r.yaml"
    p.write_text(textwrap.dedent("""\
        name: twice
        wires:
          - {color: red, groove_px: [1, 2]}
          - {color: red, groove_px: [1]}
        """))
    with pytest.raises(ConfigError) as e:
        load_recipe(p)
    msg = str(e.value)
    assert "line 4: wires.1.groove_px" in msg
