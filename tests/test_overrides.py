"""host.hil_sim.overrides: a robot file with parameters set or scaled by dotted key."""

import numpy as np
import pytest

from host.hil_sim.overrides import OverrideError, robot_with_overrides
from host.hil_sim.robot_config import ROBOTS_DIR, RobotConfigError, load_robot


def test_set_and_scale_change_the_loaded_robot(tmp_path):
    base = load_robot("planar_arm")
    path = robot_with_overrides("planar_arm", tmp_path, set={"arm.tip_mass_kg": 0.03},
                                scale={"arm.youngs_modulus_pa": 0.7, "mocap.noise_m": 3.0,
                                       "sensor.noise_pa": np.float64(5.0)})
    assert path == tmp_path / "planar_arm.toml"
    cfg = load_robot(path)
    assert cfg.arm.tip_mass_kg == 0.03
    # scaled values are written to 12 significant digits (overrides._scaled)
    assert cfg.arm.bending_stiffness_nm2 == pytest.approx(0.7 * base.arm.bending_stiffness_nm2, rel=1e-11)
    assert cfg.mocap.noise_m == pytest.approx(3.0 * base.mocap.noise_m, rel=1e-11)
    assert cfg.sensor.noise_pa == pytest.approx(5.0 * base.sensor.noise_pa, rel=1e-11)
    # everything else as it was
    assert cfg.arm.mass_kg == base.arm.mass_kg and cfg.chambers == base.chambers
    # the shipped file is untouched
    assert load_robot("planar_arm").arm.tip_mass_kg == base.arm.tip_mass_kg


def test_comments_and_layout_kept(tmp_path):
    path = robot_with_overrides("planar_arm", tmp_path, set={"arm.tip_mass_kg": 0.03})
    old = (ROBOTS_DIR / "planar_arm.toml").read_text().splitlines()
    new = path.read_text().splitlines()
    assert len(new) == len(old)
    changed = [(a, b) for a, b in zip(old, new) if a != b]
    assert len(changed) == 1
    line = changed[0][1]
    assert line.startswith("tip_mass_kg = 0.03") and "# kg; chosen: 3D-printed end cap" in line
    # the comment-only lines (the file's header, a continuation comment) are all still there
    assert [l for l in old if l.lstrip().startswith("#")] == [l for l in new if l.lstrip().startswith("#")]


def test_arrays_scaled_element_wise_and_star_index(tmp_path):
    base = load_robot("tendon_arm")
    path = robot_with_overrides("tendon_arm", tmp_path, scale={"rods[0].input_map": 2.0})
    assert load_robot(path).rods[0].input_map == tuple(2.0 * x for x in base.rods[0].input_map)
    sw = load_robot("swimmer")
    path = robot_with_overrides("swimmer", tmp_path, scale={"segments[*].youngs_modulus_pa": 1.4})
    got = load_robot(path)
    assert [s.youngs_modulus_pa for s in got.segments] == pytest.approx(
        [1.4 * s.youngs_modulus_pa for s in sw.segments], rel=1e-11)


@pytest.mark.parametrize("kw, named", [
    ({"set": {"arm.tip_mas_kg": 0.03}}, "arm.tip_mas_kg"),          # a typo: not in the schema
    ({"scale": {"arm.tip_mas_kg": 2.0}}, "arm.tip_mas_kg"),         # scale: not in the file
    ({"scale": {"mocapp.noise_m": 2.0}}, "mocapp.noise_m"),         # no such table
    ({"scale": {"chambers[5].cap_pa": 2.0}}, "chambers[5].cap_pa"),  # no such element
])
def test_unknown_key_refused_naming_it(tmp_path, kw, named):
    with pytest.raises(OverrideError, match="unknown key " + named.replace("[", r"\[")) as e:
        robot_with_overrides("planar_arm", tmp_path, **kw)
    assert e.value.parameter == named
    assert not (tmp_path / "planar_arm.toml").exists()


def test_typo_suggests_the_known_key(tmp_path):
    with pytest.raises(OverrideError, match=r"did you mean arm\.tip_mass_kg"):
        robot_with_overrides("planar_arm", tmp_path, set={"arm.tip_mas_kg": 0.03})


def test_set_adds_an_optional_parameter_the_schema_knows(tmp_path):
    path = robot_with_overrides("planar_arm", tmp_path, set={"arm.second_moment_m4": 4.0e-8})
    cfg = load_robot(path)
    assert cfg.arm.bending_stiffness_nm2 == pytest.approx(cfg.arm.youngs_modulus_pa * 4.0e-8)


def test_loader_validates_the_result_and_no_file_is_left(tmp_path):
    with pytest.raises(RobotConfigError, match=r"arm\.tip_mass_kg must be >= 0") as e:
        robot_with_overrides("planar_arm", tmp_path, set={"arm.tip_mass_kg": -0.01})
    assert e.value.parameter == "arm.tip_mass_kg" and e.value.line == 29
    # the loader's consistency rules hold too: halving the caps puts the set-point limits above them
    with pytest.raises(RobotConfigError, match=r"setpoint_max_pa must be <="):
        robot_with_overrides("planar_arm", tmp_path, scale={"chambers[*].cap_pa": 0.5})
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("kw, match", [
    ({"scale": {"robot.name": 2.0}}, "cannot scale robot.name"),
    ({"scale": {"robot.inputs": 2.0}}, "cannot scale robot.inputs"),
    ({"scale": {"arm": 2.0}}, "arm is a table"),
    ({"scale": {"arm.mass_kg": float("nan")}}, "must be a finite number"),
    ({"set": {"arm..mass_kg": 1.0}}, "not a parameter name"),
])
def test_bad_overrides_refused(tmp_path, kw, match):
    with pytest.raises(OverrideError, match=match):
        robot_with_overrides("planar_arm", tmp_path, **kw)


def test_refuses_to_overwrite_the_source(tmp_path):
    src = tmp_path / "arm.toml"
    src.write_text((ROBOTS_DIR / "planar_arm.toml").read_text())
    with pytest.raises(OverrideError, match="overwrite the robot file itself"):
        robot_with_overrides(src, tmp_path, set={"arm.tip_mass_kg": 0.02})
    out = robot_with_overrides(src, tmp_path / "copy", set={"arm.tip_mass_kg": 0.02})
    assert out.name == "arm.toml" and load_robot(out).arm.tip_mass_kg == 0.02
