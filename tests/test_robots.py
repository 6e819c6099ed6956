"""The robot library: every paper's robot loads, refuses bad files, and its physics agrees with
theory (Euler-Bernoulli statics, the cantilever's first frequency, the stated blocked moment,
the swimmer's travelling-wave propulsion, IMU readings)."""

from __future__ import annotations

import ast
import dataclasses
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.hil_sim import robot_config as rc
from host.hil_sim.robot_config import ROBOTS_DIR, RobotConfigError, list_robots, load_robot, toml_lines

pytest.importorskip("pybullet")

from host.hil_sim.chain import ChainSim, SimulationUnstableError  # noqa: E402
from host.hil_sim.robot_config import ChainRobotConfig  # noqa: E402
from host.loop.plant import quiet_c_output  # noqa: E402

ALL = ["planar_arm", "swimmer", "six_input_arm", "tendon_arm", "eight_chamber_arm"]


def _sim(cfg_or_name, **kw) -> ChainSim:
    with quiet_c_output():
        return ChainSim(cfg_or_name, **kw)


def _variant(tmp_path, name: str, subs: list[tuple[str, str]]) -> ChainRobotConfig:
    """A robot variant: the shipped file with some lines replaced (a variant is a new file)."""
    text = (ROBOTS_DIR / f"{name}.toml").read_text()
    for pat, rep in subs:
        text, n = re.subn(pat, rep, text, flags=re.M)
        assert n > 0, pat
    f = tmp_path / f"{name}_variant.toml"
    f.write_text(text)
    return load_robot(f)


# --------------------------------------------------------------------------- the library


def test_five_robots_are_shipped_with_the_papers_inputs_and_outputs():
    assert set(ALL) <= set(list_robots())
    sw = load_robot("swimmer")
    assert len(sw.robot.inputs) == 6 and len(sw.robot.outputs) == 40          # m = 6, p = 40
    assert [p for p in sw.actuation.antagonistic_pairs] == [("s1_left", "s1_right"), ("s2_left", "s2_right"),
                                                            ("s3_left", "s3_right")]
    assert [s.name for s in sw.segments] == ["head", "s1", "s2", "s3", "tail"]
    assert {c.segment for c in sw.chambers} == {"s1", "s2", "s3"}            # head and tail passive
    six = load_robot("six_input_arm")
    assert len(six.robot.inputs) == 6 and (six.camera.width, six.camera.height, six.camera.grey) == (128, 128, True)
    assert all(c.sonic_scale == 2 for c in six.chambers)                      # chamber pairs
    ten = load_robot("tendon_arm")
    assert ten.robot.actuator == "motor" and ten.robot.inputs == ("extension", "bend_x", "bend_y")
    assert len(ten.rods) == 4 and ten.aruco is not None and ten.segments[0].extensible
    eight = load_robot("eight_chamber_arm")
    assert len(eight.chambers) == 8 and len(eight.imus) == 2
    assert [s.twist_deg for s in eight.segments] == [0.0, 45.0]


def test_softloop_robots_lists_them_as_text_and_json():
    out = subprocess.run([sys.executable, "-m", "host.cli", "robots", "--json"], capture_output=True, text=True,
                         check=True).stdout
    rows = {r["name"]: r for r in json.loads(out)}
    assert set(ALL) <= set(rows)
    assert rows["tendon_arm"]["mode"] == "position" and rows["tendon_arm"]["input_unit"] == "m"
    assert len(rows["swimmer"]["outputs"]) == 40 and rows["swimmer"]["antagonistic_pairs"][0] == ["s1_left", "s1_right"]
    assert any("camera 128x128 grey" in s for s in rows["six_input_arm"]["sensors"])
    assert sum("IMU" in s for s in rows["eight_chamber_arm"]["sensors"]) == 2
    text = subprocess.run([sys.executable, "-m", "host.cli", "robots"], capture_output=True, text=True,
                          check=True).stdout
    for name in ALL:
        assert f"{name}:" in text


def test_every_chain_parameter_is_commented_with_a_source():
    for name in ("swimmer", "six_input_arm", "tendon_arm", "eight_chamber_arm"):
        for ln in (ROBOTS_DIR / f"{name}.toml").read_text().splitlines():
            if re.match(r"^[a-z_]+\s*=", ln) and not ln.startswith(("name", "description", "model", "kind")):
                assert "#" in ln, f"{name}: {ln}"


BAD = [
    ("negative stiffness", "six_input_arm", r"^youngs_modulus_pa = 2.5e5", "youngs_modulus_pa = -2.5e5",
     "segments[0].youngs_modulus_pa", "must be > 0"),
    ("zero mass", "eight_chamber_arm", r"^mass_kg = 0.117 ", "mass_kg = 0.0 ", "segments[0].mass_kg", "must be > 0"),
    ("chamber without a segment", "six_input_arm", r'^segment = "seg2"', 'segment = "seg3"',
     "chambers[3].segment", "not a segment"),
    ("unknown parameter", "swimmer", r"^tangential_drag_n_s_per_m2", "tangental_drag_n_s_per_m2",
     "fluid.tangental_drag_n_s_per_m2", "did you mean"),
    ("missing parameter", "tendon_arm", r"^gear_ratio = 150.0 .*$", "", "motor.gear_ratio", "is missing"),
    ("rod map of the wrong size", "tendon_arm", r"^input_map = \[1.0, -1.0, 0.0\]", "input_map = [1.0, -1.0]",
     "rods[0].input_map", "one weight per robot input"),
    ("planar bending direction", "swimmer", r"^direction_deg = 180 ", "direction_deg = 90 ",
     "chambers[1].direction_deg", "must be 0 or 180"),
    ("floating base without mass", "swimmer", r"^mass_kg = 0.04 .*$", "", "base.mass_kg", "is missing"),
]


@pytest.mark.parametrize("case", BAD, ids=[b[0] for b in BAD])
def test_bad_chain_file_is_refused_with_its_name_and_line(tmp_path, case):
    _, robot, pat, rep, param, msg = case
    text = (ROBOTS_DIR / f"{robot}.toml").read_text()
    new, n = re.subn(pat, rep, text, count=1, flags=re.M)
    assert n == 1
    f = tmp_path / "bad.toml"
    f.write_text(new)
    with pytest.raises(RobotConfigError) as ei:
        load_robot(f)
    e = ei.value
    assert e.parameter == param and msg in str(e), str(e)
    assert e.line is not None and f"bad.toml:{e.line}:" in str(e)
    lines = new.splitlines()
    key = param.rpartition(".")[2]
    # the line named is the parameter's own, or (missing) its table's header
    assert key in lines[e.line - 1] or lines[e.line - 1].startswith("[")


# --------------------------------------------------------------------------- the schema


def _nth_line(text: str, pattern: str, n: int = 0) -> int:
    """1-based line of the nth line matching ``pattern`` (regex, at line start)."""
    return [i for i, ln in enumerate(text.splitlines(), 1) if re.match(pattern, ln)][n]


def _refused(tmp_path, robot: str, pattern: str, new: str, nth: int = 0) -> tuple[str, RobotConfigError]:
    """The shipped robot with its nth line matching ``pattern`` replaced by ``new`` (a line, or
    nothing): the edited text and the error loading it raises."""
    text = (ROBOTS_DIR / f"{robot}.toml").read_text()
    lines = text.splitlines()
    at = _nth_line(text, pattern, nth) - 1
    lines[at:at + 1] = [new] if new else []
    text = "\n".join(lines) + "\n"
    f = tmp_path / f"{robot}.toml"
    f.write_text(text)
    with pytest.raises(RobotConfigError) as ei:
        load_robot(f)
    return text, ei.value


SCHEMA_BAD = [
    # (robot, line to edit, its nth match, replacement, parameter, line named: the edited one
    #  (None) or the nth match of a pattern, message after the parameter)
    ("planar_arm", r"cap_pa\s*=", 1, "cap_pa = -5.0", "chambers[1].cap_pa", None,
     "must be > 0 (got -5.0)"),
    ("six_input_arm", r"n_links\s*=", 0, "n_links = 0", "segments[0].n_links", None,
     "must be in [1, 60] (got 0)"),
    ("planar_arm", r"cap_pa\s*=", 1, "", "chambers[1].cap_pa", (r"\[\[chambers\]\]", 1),
     "is missing (required in [chambers[1]])"),
    ("eight_chamber_arm", r"twist_deg\s*=", 1, "twist_degs = 45", "segments[1].twist_degs", None,
     "is not a known parameter (did you mean segments[1].twist_deg?)"),
    ("six_input_arm", r"width\s*=", 0, 'width = "128"', "camera.width", None,
     "must be an integer (got str '128')"),
    ("tendon_arm", r"eye\s*=", 0, "eye = [0.0, 0.0]", "camera.eye", None,
     "must be a list of three numbers [x, y, z] (got [0.0, 0.0])"),
    ("swimmer", r"inputs\s*=", 0, 'inputs = ["s1_left", 2]', "robot.inputs", None,
     "must be a list of strings (got ['s1_left', 2])"),
    ("tendon_arm", r"kind\s*=", 0, 'kind = "snake"', "robot.kind", None,
     "must be one of planar, chain (got 'snake')"),
    ("eight_chamber_arm", r"pwm_period_s\s*=", 0, "pwm_period_s = 0.2", "board.pwm_period_s", None,
     "must be in [0.001, 0.1] (got 0.2)"),
    ("six_input_arm", r"\[mocap\]", 0, "[motor]", "motor", None,
     'belongs to a motor robot; this one has [robot] actuator = "pneumatic"'),
]


@pytest.mark.parametrize("case", SCHEMA_BAD, ids=[f"{c[0]}:{c[4]}" for c in SCHEMA_BAD])
def test_schema_error_names_the_file_the_key_path_and_its_line(tmp_path, case):
    """Every error of the one schema, for a key at any depth (arrays of tables included): the
    file, the dotted key path and the line -- its own, or its table's when it is missing."""
    robot, pattern, nth, new, param, at, message = case
    text, e = _refused(tmp_path, robot, pattern, new, nth)
    line = _nth_line(text, re.escape(new)) if at is None else _nth_line(text, *at)
    assert (e.path, e.parameter, e.line) == (str(tmp_path / f"{robot}.toml"), param, line)
    assert str(e) == f"{robot}.toml:{line}: {param} {message}"


def test_a_misspelt_parameter_is_named_before_the_missing_one(tmp_path):
    _, e = _refused(tmp_path, "tendon_arm", r"gear_ratio\s*=", "gear_rato = 150.0")
    assert e.parameter == "motor.gear_rato" and "did you mean motor.gear_ratio?" in str(e)


def test_toml_lines_come_from_the_parser():
    text = "\n".join([
        'top = 1',                          # 1
        '[a.b]',                            # 2  (a has no header of its own)
        'x = 1',                            # 3
        'y.z = 2',                          # 4  dotted key
        '[[c]]',                            # 5
        'n = 1',                            # 6
        '[c.sub]',                          # 7  a table of c[0]
        'm = """two',                       # 8
        'lines"""',                         # 9
        '[[c]]',                            # 10
        'n = [1,',                          # 11
        '  2]',                             # 12
        'p = [{q = 1},',                    # 13
        '     {q = 2}]',                    # 14
        '[a]',                              # 15
        'w = 1',                            # 16
    ]) + "\n"
    assert toml_lines(text) == {
        "top": 1, "a": 15, "a.b": 2, "a.b.x": 3, "a.b.y": 4, "a.b.y.z": 4, "a.w": 16,
        "c": 5, "c[0]": 5, "c[0].n": 6, "c[0].sub": 7, "c[0].sub.m": 8, "c[1]": 10,
        "c[1].n": 11, "c[1].p": 13, "c[1].p[0]": 13, "c[1].p[0].q": 13, "c[1].p[1]": 14,
        "c[1].p[1].q": 14}


@pytest.mark.parametrize("robot", ALL)
def test_loaded_robots_are_frozen_dataclasses_of_tuples(robot):
    """The loaded config (not the pydantic models): frozen dataclasses, tuples for sequences."""
    cfg = load_robot(robot)
    assert cfg.source == str(ROBOTS_DIR / f"{robot}.toml") and cfg.line_of("sim.dt_s") is not None

    def walk(v, where):
        if dataclasses.is_dataclass(v):
            assert v.__dataclass_params__.frozen, where
            for f in dataclasses.fields(v):
                if f.name != "lines":
                    walk(getattr(v, f.name), f"{where}.{f.name}")
        elif isinstance(v, tuple):
            for i, x in enumerate(v):
                walk(x, f"{where}[{i}]")
        else:
            assert v is None or isinstance(v, (str, int, float, bool)), (where, type(v))

    walk(cfg, robot)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.board.pid.kp = 0.0  # type: ignore[misc]


def test_every_table_model_declares_its_configs_parameters():
    """Schema and loaded configs in step: each table's model declares every parameter of the
    dataclass it loads into (but the derived ones)."""
    derived = {rc.ChainRobotInfo: {"outputs"}, rc.ChainChamberConfig: {"sonic_scale"}}
    pairs = [(rc.PlanarRobotTable, rc.RobotInfo), (rc.ArmTable, rc.ArmConfig),
             (rc.ValveTable, rc.ValveConfig), (rc.PneumaticsTable, rc.PneumaticsConfig),
             (rc.ChamberTable, rc.ChamberConfig), (rc.SensorTable, rc.SensorConfig),
             (rc.MocapTable, rc.MocapConfig), (rc.PidTable, rc.PidConfig),
             (rc.BoardTable, rc.BoardConfig), (rc.SimTable, rc.SimConfig),
             (rc.ChainRobotTable, rc.ChainRobotInfo), (rc.BaseTable, rc.BaseConfig),
             (rc.SegmentTable, rc.SegmentConfig), (rc.ChainChamberTable, rc.ChainChamberConfig),
             (rc.ActuationTable, rc.ActuationConfig), (rc.MotorTable, rc.MotorConfig),
             (rc.RodTable, rc.RodConfig), (rc.FluidTable, rc.FluidConfig),
             (rc.ChainMocapTable, rc.ChainMocapConfig), (rc.CameraTable, rc.CameraSpec),
             (rc.ArucoTable, rc.ArucoSpec), (rc.ImuTable, rc.ImuConfig)]
    for table, config in pairs:
        names = {f.name for f in dataclasses.fields(config)} - derived.get(config, set())
        assert names <= set(table.model_fields), (table.__name__, names - set(table.model_fields))


def test_the_schema_is_one_module_that_imports_no_other_robot_module():
    """One schema for every robot: chain_config.py is gone, and robot_config imports nothing of
    host.hil_sim (no cycle can go through it)."""
    here = Path(rc.__file__)
    assert not (here.parent / "chain_config.py").exists()
    for node in ast.walk(ast.parse(here.read_text())):
        if isinstance(node, ast.ImportFrom):
            assert node.level == 0 and not (node.module or "").startswith("host.hil_sim"), node.module
        elif isinstance(node, ast.Import):
            assert not any(a.name.startswith("host.hil_sim") for a in node.names)


# --------------------------------------------------------------------------- statics and dynamics


@pytest.mark.parametrize("robot", ["six_input_arm", "eight_chamber_arm", "swimmer"])
def test_static_tip_deflection_of_a_passive_chain_matches_euler_bernoulli(tmp_path, robot):
    """A small tip load on the unpressurised, weightless robot: within 10 % of F L^3 / (3 E I).
    Material damping raised (a variant file) so that the statics settle quickly."""
    base = load_robot(robot)
    k = base.segments[0].joint_stiffness_nm_per_rad
    if robot == "swimmer":   # a fixed head, one uniform body: the cantilever; the water damps it
        subs = [(r"^fixed = false", "fixed = true"), (r"^width_m = 0.04 ", "width_m = 0.05 "),
                (r"^thickness_m = 0.015 ", "thickness_m = 0.03 "), (r"^mass_kg = 0.07 ", "mass_kg = 0.084 ")]
    else:                    # stiffness-proportional damping, time constant 50 ms
        subs = [(r"^joint_damping_nms_per_rad = \S+", f"joint_damping_nms_per_rad = {0.05 * k:.6g}")]
    cfg = _variant(tmp_path, robot, subs)
    EI = {s.bending_stiffness_nm2 for s in cfg.segments}
    assert len(EI) == 1
    EI = EI.pop()
    with _sim(cfg, camera=False) as s:
        s.set_gravity(False)
        # the cantilever's length: the base is the clamp, and the whole chain from it (the rigid stub
        # to the first node included) bends, so L is the robot's length -- the unloaded tip lies L
        # from the base along the body axis
        L = s.cfg.length_m
        tip0 = np.asarray(s.tip_position(), float) - np.asarray(cfg.base.position_m, float)
        assert np.linalg.norm(tip0) == pytest.approx(L, rel=1e-6)
        F = 0.02 * EI / L ** 2                 # small: tip slope ~ 0.01 rad
        s.apply_tip_force(F, 0.0, 0.0)
        z = [0.0] * s.n_channels
        axis = 2 if cfg.base.body_axis == "-x" else 0   # the swimmer lies along -x: load it along z
        f = [0.0, 0.0, 0.0]
        f[axis] = F
        s.apply_tip_force(*f)
        tips = []
        for k in range(5000):
            s.step(z, z)
            if k >= 4000:                     # the mean over the last second
                tips.append(s.tip_position()[axis])
        defl = float(np.mean(tips)) - cfg.base.position_m[axis]
    eb = F * L ** 3 / (3 * EI)
    assert defl == pytest.approx(eb, rel=0.10), (defl, eb)


@pytest.mark.parametrize("robot", ["six_input_arm", "eight_chamber_arm"])
def test_first_free_vibration_frequency_matches_the_cantilever(tmp_path, robot):
    """Gravity off, no tip masses, light damping: the free decay after a released tip load rings
    at the Euler-Bernoulli cantilever's 1.875^2 / (2 pi L^2) sqrt(E I / (rho A)), within 15 %."""
    cfg = _variant(tmp_path, robot, [(r"^tip_mass_kg = \S+", "tip_mass_kg = 0.0"),
                                     (r"^joint_damping_nms_per_rad = \S+", "joint_damping_nms_per_rad = 1e-5")])
    seg = cfg.segments[0]
    L = cfg.length_m
    rho_a = sum(s.mass_kg for s in cfg.segments) / L
    f_theory = 1.875104 ** 2 / (2 * math.pi * L ** 2) * math.sqrt(seg.bending_stiffness_nm2 / rho_a)
    with _sim(cfg, camera=False) as s:
        s.set_gravity(False)
        s.apply_tip_force(0.01 * seg.bending_stiffness_nm2 / L ** 2, 0.0, 0.0)
        z = [0.0] * s.n_channels
        for _ in range(300):
            s.step(z, z)
        s.apply_tip_force(0.0, 0.0, 0.0)
        n = int(4.0 / f_theory / s.dt)
        x = []
        for _ in range(n):
            s.step(z, z)
            x.append(s.tip_position()[0])
    x = np.array(x) - np.mean(x)
    up = np.nonzero((x[:-1] < 0) & (x[1:] >= 0))[0]
    assert len(up) >= 3
    f_sim = (len(up) - 1) / ((up[-1] - up[0]) * cfg.sim.dt_s)
    assert f_sim == pytest.approx(f_theory, rel=0.15), (f_sim, f_theory)


@pytest.mark.parametrize("robot,chamber", [("six_input_arm", "a1"), ("six_input_arm", "b2"),
                                           ("eight_chamber_arm", "A1"), ("eight_chamber_arm", "A6")])
def test_pressure_bends_its_segment_with_the_stated_blocked_moment(tmp_path, robot, chamber):
    """One chamber at a fixed pressure (valves closed, gravity off): its segment alone bends,
    with constant curvature, toward direction_deg + twist_deg, by theta = M L_s / (E I) where M
    is the file's blocked moment (bending_moment_nm_per_pa x p x chambers per valve), within 5 %."""
    k = load_robot(robot).segments[0].joint_stiffness_nm_per_rad
    cfg = _variant(tmp_path, robot, [(r"^joint_damping_nms_per_rad = \S+", f"joint_damping_nms_per_rad = {0.05 * k:.6g}")])
    names = [c.name for c in cfg.chambers]
    ci = names.index(chamber)
    ch = cfg.chambers[ci]
    si = [s.name for s in cfg.segments].index(ch.segment)
    seg = cfg.segments[si]
    pres = 0.3 * ch.setpoint_max_pa
    M = ch.bending_moment_nm_per_pa * ch.sonic_scale * pres
    with _sim(cfg, camera=False) as s:
        s.set_gravity(False)
        pr = [0.0] * s.n_channels
        pr[ci] = pres
        z = [0.0] * s.n_channels
        for _ in range(3000):
            s.set_chamber_pressures(pr)
            s.step(z, z)
        q, _ = s.joint_state()
        kinds = [(d.kind, d.segment) for d in s._dofs]
    q = np.array(q)
    bx = np.array([v for v, (k, sg) in zip(q, kinds) if k == "bx" and sg == si])
    by = np.array([v for v, (k, sg) in zip(q, kinds) if k == "by" and sg == si])
    others = np.array([v for v, (k, sg) in zip(q, kinds) if sg != si])
    theta = math.hypot(bx.sum(), by.sum())
    assert theta == pytest.approx(M * seg.length_m / seg.bending_stiffness_nm2, rel=0.05)
    assert np.ptp(bx) < 0.05 * abs(bx).max() + 1e-9                 # constant curvature
    assert np.abs(others).max() < 0.02 * theta                       # the other segment stays straight
    direction = math.degrees(math.atan2(by.sum(), bx.sum()))
    want = (ch.direction_deg + seg.twist_deg + 180) % 360 - 180
    assert abs((direction - want + 180) % 360 - 180) < 2.0, (direction, want)


def _swim(s: ChainSim, direction: int, seconds: float = 3.0) -> float:
    bias = s.cfg.actuation.bias_pa
    period = 1.0
    z = [0.0] * 6
    x0 = s.base_position()[0]
    for k in range(int(seconds / s.dt)):
        t = k * s.dt
        pr = []
        for j in range(3):
            d = 50e3 * math.sin(2 * math.pi * t / period - direction * j * math.pi / 2)
            pr += [bias + d, bias - d]
        s.set_chamber_pressures(pr)
        s.step(z, z)
    return s.base_position()[0] - x0


def test_swimmer_swims_forward_under_a_travelling_wave_and_back_when_it_is_reversed():
    """The head-to-tail travelling wave of an anguilliform swimmer pushes it head first (+x);
    the reversed wave (tail to head) pushes it tail first. Anisotropic resistive drag."""
    with _sim("swimmer") as s:
        fwd = _swim(s, +1)
    with _sim("swimmer") as s:
        back = _swim(s, -1)
    assert fwd > 0.05            # > 5 cm in 3 s (about 0.1 body lengths per wave cycle)
    assert back < -0.05
    assert abs(fwd + back) < 0.5 * fwd


def test_swimmer_without_anisotropic_drag_does_not_swim(tmp_path):
    cfg = _variant(tmp_path, "swimmer", [(r"^tangential_drag_n_s_per_m2 = 0.3", "tangential_drag_n_s_per_m2 = 3.0")])
    with _sim(cfg) as s:
        d = _swim(s, +1)
    assert abs(d) < 0.02          # the anisotropic swimmer covers > 0.05 m


def test_swimmer_outputs_are_20_equally_spaced_centerline_points():
    with _sim("swimmer") as s:
        y = np.array(s.outputs()).reshape(20, 2)
    L = s.cfg.length_m
    assert y[0] == pytest.approx([0.0, 0.0], abs=1e-9)            # the head's front
    assert y[-1] == pytest.approx([-L, 0.0], abs=1e-6)             # the tail's end
    assert np.diff(y[:, 0]) == pytest.approx(np.full(19, -L / 19), rel=1e-6)


def test_imu_reads_gravity_and_rotation_with_its_bias_and_noise():
    """At rest the accelerometer reads +g along the frame's axis; tilted by a chamber, its
    reading tilts with the true segment orientation; the gyro reads its bias."""
    cfg = load_robot("eight_chamber_arm")
    with _sim(cfg) as s:
        z = [0.0] * 8
        for _ in range(100):
            s.step(z, z)
        acc, gyr = [], []
        for k in range(300):
            s.step(z, z)
            if k % 10 == 0:
                r = s.imu()
                acc.append(r[1]["accel_m_s2"])
                gyr.append(r[1]["gyro_rad_s"])
        acc, gyr = np.array(acc[1:]), np.array(gyr[1:])
        im = cfg.imus[1]
        assert acc.mean(0) == pytest.approx(np.array([0, 0, 9.81]) + im.accel_bias_m_s2, abs=0.03)
        assert acc.std(0) == pytest.approx([im.accel_noise_m_s2] * 3, rel=0.4)
        assert gyr.mean(0) == pytest.approx(im.gyro_bias_rad_s, abs=6e-4)
        # bend segment 1 toward +x: segment 2's IMU sees gravity tilted by the tip angle
        pr = [0.0] * 8
        pr[0] = 80e3
        for _ in range(3000):
            s.set_chamber_pressures(pr)
            s.step(z, z)
        s.imu()
        reads = []
        for k in range(200):
            s.step(z, z)
            if k % 10 == 0:
                reads.append(s.imu()[1])
        a = np.mean([r["accel_m_s2"] for r in reads[1:]], axis=0) - im.accel_bias_m_s2
        R = np.array(reads[-1]["orientation_true"])
        want = R.T @ np.array([0, 0, 9.81])
        ang = math.degrees(math.acos(np.dot(a, want) / np.linalg.norm(a) / np.linalg.norm(want)))
        tilt = math.degrees(math.acos(R[2, 2]))
        assert tilt > 3.0 and ang < 0.5


def test_unstable_chain_raises_a_clear_error(tmp_path):
    cfg = _variant(tmp_path, "six_input_arm", [(r"^bending_moment_nm_per_pa = 4.3e-8", "bending_moment_nm_per_pa = 4.3e-4")])
    with _sim(cfg, camera=False) as s:
        pr = [0.0] * 6
        pr[0] = 50e3
        z = [0.0] * 6
        with pytest.raises(SimulationUnstableError, match="sanity limit|velocity limit"):
            for _ in range(2000):
                s.set_chamber_pressures(pr)
                s.step(z, z)


def test_step_rejects_bad_on_times():
    with _sim("six_input_arm", camera=False) as s:
        with pytest.raises(ValueError, match="needs 6"):
            s.step([0.0] * 5, [0.0] * 6)
        with pytest.raises(ValueError, match="must be in"):
            s.step([0.002] + [0.0] * 5, [0.0] * 6)


def test_six_input_arm_camera_sees_the_arm_bend():
    """128x128 grey frames of the black arm on the plain white background; pressurising a
    chamber moves the arm's pixels the way the arm moves."""
    with _sim("six_input_arm") as s:
        im0 = s.render()
        assert im0.shape == (128, 128) and im0.dtype == np.uint8
        dark0 = im0 < 100
        assert 100 < dark0.sum() < 2000
        assert np.median(im0[~dark0]) > 240                      # the background is plain white
        pr = [0.0] * 6
        pr[0] = 40e3                                             # a1: bends seg1 toward +x
        z = [0.0] * 6
        for _ in range(1500):
            s.set_chamber_pressures(pr)
            s.step(z, z)
        tip = s.tip_position()
        im1 = s.render()
    cols = np.nonzero(im1 < 100)[1]
    u_tip = s.camera.project(np.array([tip]))[0][0]
    # the camera looks along +y: world +x is image right
    assert tip[0] > 0.02 and cols.max() > np.nonzero(dark0)[1].max() + 5
    assert abs(cols.max() - u_tip) < 6


def test_aruco_marker_on_the_tendon_arm_gives_the_tip_through_the_camera_calibration():
    """The RGB frame's ArUco marker, found with OpenCV and turned into a 3-D position with the
    camera's intrinsics and pose, gives the tip within 1.5 mm over bent and extended poses."""
    errs = []
    with _sim("tendon_arm") as s:
        z = [0.0] * 4
        tracker = s.aruco_tracker()
        for a, b, e in [(0, 0, 0), (2e-3, 1e-3, 0), (-3e-3, 2e-3, 1e-3), (0, -4e-3, -2e-3), (4e-3, 4e-3, 2e-3)]:
            s._x = np.array([e - a, e - b, e + a, e + b])      # rods held by the (unpowered) screws
            for _ in range(1500):
                s.step(z, z)
            det = tracker.detect(s.render())
            assert det is not None and det.id == s.cfg.aruco.marker_id
            errs.append(np.linalg.norm(s.tip_from_marker(det) - np.array(s.tip_position())))
        tips = s.tip_position()
    assert max(errs) < 1.5e-3, errs
    assert tips[2] > -0.11
