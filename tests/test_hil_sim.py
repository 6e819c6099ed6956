"""HIL simulator: robot config loader, pneumatics, pressure sensor, planar arm in PyBullet."""

from __future__ import annotations

import dataclasses
import math
import random
import re

import numpy as np
import pybullet as p
import pytest
from scipy.integrate import solve_ivp

from host.hil_sim.pneumatics import (
    LAMINAR_RATIO,
    R_AIR,
    Chamber,
    PressureSensor,
    counts_to_pa,
    orifice_mass_flow,
    pa_to_counts,
)
from host.hil_sim.chain import ChainSim, SimulationUnstableError, make_simulator
from host.hil_sim.robot_config import (
    ROBOTS_DIR,
    RobotConfigError,
    list_robots,
    load_robot,
)

SHIPPED = ROBOTS_DIR / "planar_arm.toml"
TEXT = SHIPPED.read_text()


@pytest.fixture(scope="module")
def cfg():
    return load_robot("planar_arm")


def _line_of(text: str, pattern: str) -> int:
    """1-based line of the only line matching ``pattern`` (regex, at line start)."""
    hits = [i for i, ln in enumerate(text.splitlines(), 1) if re.match(pattern, ln)]
    assert len(hits) == 1, (pattern, hits)
    return hits[0]


def _nth_line_of(text: str, pattern: str, n: int) -> int:
    hits = [i for i, ln in enumerate(text.splitlines(), 1) if re.match(pattern, ln)]
    return hits[n]


def _replace_line(text: str, pattern: str, new: str, nth: int = 0) -> tuple[str, int]:
    """Replace the nth line matching ``pattern``; returns the new text and that line (1-based)."""
    lines = text.splitlines()
    hits = [i for i, ln in enumerate(lines) if re.match(pattern, ln)]
    lines[hits[nth]] = new
    return "\n".join(lines) + "\n", hits[nth] + 1


# --------------------------------------------------------------------------- config


def test_shipped_robot_loads_with_si_values(cfg):
    assert "planar_arm" in list_robots()
    assert cfg.robot.name == "planar_arm"
    assert cfg.n_chambers == 2
    assert [c.side for c in cfg.chambers] == [1, -1]
    assert cfg.robot.inputs == ("plus_x",)
    assert cfg.robot.outputs == ("tip_x", "tip_z")
    assert cfg.sensor.p_max_pa == pytest.approx(689476.0)          # 100 psi
    assert cfg.chambers[0].setpoint_max_pa == pytest.approx(90 * 6894.757, rel=1e-5)
    assert cfg.arm.second_moment_m4 == pytest.approx(0.03 * 0.02 ** 3 / 12)
    assert cfg.arm.bending_stiffness_nm2 == pytest.approx(0.03)
    assert cfg.arm.joint_stiffness_nm_per_rad == pytest.approx(0.03 / (0.37 / 10))
    assert cfg.chambers[0].joints == (0, cfg.arm.n_links - 1)
    assert cfg.sim.dt_s == 0.001
    for c in cfg.chambers:
        assert c.setpoint_max_pa <= c.cap_pa <= cfg.sensor.p_max_pa
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.arm.length_m = 1.0  # type: ignore[misc]


def test_load_by_path_equals_load_by_name(cfg, tmp_path):
    f = tmp_path / "copy.toml"
    f.write_text(TEXT)
    assert load_robot(f) == cfg
    assert load_robot(str(f)) == cfg


def test_unknown_robot_name_lists_the_shipped_ones():
    with pytest.raises(RobotConfigError, match="no such robot file.*planar_arm"):
        load_robot("no_such_robot")


# (description, line pattern to edit, replacement, nth match, expected parameter,
#  line pattern the error must point at (None: the edited line), nth match of that, message part)
BAD = [
    ("missing", r"youngs_modulus_pa\s*=", "", 0, "arm.youngs_modulus_pa", r"\[arm\]", 0,
     "is missing"),
    ("unknown", r"mass_kg\s*=", "mass_kgs = 0.15", 0, "arm.mass_kgs", None, 0,
     "did you mean arm.mass_kg"),
    ("negative modulus", r"youngs_modulus_pa\s*=", "youngs_modulus_pa = -3", 0,
     "arm.youngs_modulus_pa", None, 0, "must be > 0 (got -3)"),
    ("zero mass", r"mass_kg\s*=", "mass_kg = 0.0", 0, "arm.mass_kg", None, 0,
     "must be > 0 (got 0.0)"),
    ("setpoint above cap", r"setpoint_max_pa\s*=", "setpoint_max_pa = 660000.0", 1,
     "chambers[1].setpoint_max_pa", None, 1, "must be <= chambers[1].cap_pa"),
    ("cap above sensor range", r"cap_pa\s*=", "cap_pa = 700000.0", 0,
     "chambers[0].cap_pa", None, 0, "must be <= sensor.p_max_pa"),
    ("wrong type", r"length_m\s*=", 'length_m = "0.37"', 0, "arm.length_m", None, 0,
     "must be a number"),
    ("float for int", r"n_links\s*=", "n_links = 10.0", 0, "arm.n_links", None, 0,
     "must be an integer"),
    ("negative stiffness damping", r"joint_damping_nms_per_rad\s*=",
     "joint_damping_nms_per_rad = -1e-4", 0, "arm.joint_damping_nms_per_rad", None, 0,
     "must be >= 0"),
    ("zero volume", r"chamber_volume_m3\s*=", "chamber_volume_m3 = 0", 0,
     "pneumatics.chamber_volume_m3", None, 0, "must be > 0"),
    ("missing in subtable", r"kd\s*=", "", 0, "board.pid.kd", r"\[board\.pid\]", 0,
     "is missing"),
    ("unknown in array table", r"side\s*=", "sides = 1", 1, "chambers[1].sides", None, 1,
     "did you mean chambers[1].side"),
    ("bad side", r"side\s*=", "side = 2", 0, "chambers[0].side", None, 0, "must be one of"),
    ("sensor fractions swapped", r"v_max_frac\s*=", "v_max_frac = 0.05", 0,
     "sensor.v_max_frac", None, 0, "must be > sensor.v_min_frac"),
    ("min pulse too long", r"min_pulse_s\s*=", "min_pulse_s = 0.008", 0, "board.min_pulse_s",
     None, 0, "pwm_period_s / 2"),
]


@pytest.mark.parametrize("case", BAD, ids=[b[0] for b in BAD])
def test_bad_file_is_refused_with_parameter_and_line(tmp_path, case):
    _, pattern, new, nth, param, at, at_nth, message = case
    text, edited = _replace_line(TEXT, pattern, new, nth)
    f = tmp_path / "planar_arm.toml"
    f.write_text(text)
    expected_line = edited if at is None else _nth_line_of(text, at, at_nth)
    with pytest.raises(RobotConfigError) as ei:
        load_robot(f)
    err = ei.value
    assert err.parameter == param
    assert err.line == expected_line
    assert str(err).startswith(f"planar_arm.toml:{expected_line}: {param} ")
    assert message in str(err)


def test_missing_table_and_unknown_table(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text(TEXT.replace("[mocap]", "[mocaps]"))
    with pytest.raises(RobotConfigError, match=r"r\.toml:\d+: mocaps is not a known table "
                                               r"\(did you mean \[mocap\]\?\)"):
        load_robot(f)
    lines = TEXT.splitlines()
    start = _line_of(TEXT, r"\[mocap\]") - 1
    end = _line_of(TEXT, r"\[board\]") - 1
    f.write_text("\n".join(lines[:start] + lines[end:]) + "\n")
    with pytest.raises(RobotConfigError, match=r"mocap is missing \(required table \[mocap\]\)"):
        load_robot(f)


def test_toml_syntax_error_reports_its_line(tmp_path):
    text, _ = _replace_line(TEXT, r"mass_kg\s*=", "mass_kg = = 0.15")
    f = tmp_path / "r.toml"
    f.write_text(text)
    with pytest.raises(RobotConfigError) as ei:
        load_robot(f)
    assert ei.value.line == _line_of(text, r"mass_kg = =")
    assert "not valid TOML" in str(ei.value)


def test_every_parameter_is_commented_with_a_source():
    for ln in TEXT.splitlines():
        if re.match(r"^[a-z_]+\s*=", ln) and not ln.startswith(("name", "description",
                                                                  "model", "inputs", "outputs")):
            assert "#" in ln, ln


# --------------------------------------------------------------------------- pneumatics


def _chamber(cfg, p0=0.0):
    return Chamber(cfg.pneumatics, cfg.sim, p0)


def test_orifice_flow_regimes():
    C, b = 1e-9, 0.3
    up = 500e3
    choked = orifice_mass_flow(up, 0.2 * up, C, b)
    assert choked == pytest.approx(C * 1.185 * up)                    # T = T0
    assert orifice_mass_flow(up, 0.29 * up, C, b) == pytest.approx(choked)
    sub = orifice_mass_flow(up, 0.65 * up, C, b)
    assert sub == pytest.approx(choked * math.sqrt(1 - 0.25))          # ((0.65-0.3)/0.7)^2
    assert orifice_mass_flow(0.65 * up, up, C, b) == pytest.approx(-sub)   # direction
    assert orifice_mass_flow(up, up, C, b) == 0.0
    # continuous at the laminar boundary, linear beyond it
    r = LAMINAR_RATIO
    a = orifice_mass_flow(up, r * up * (1 - 1e-12), C, b)
    c = orifice_mass_flow(up, r * up * (1 + 1e-12), C, b)
    assert a == pytest.approx(c, rel=1e-6)
    half = orifice_mass_flow(up, (1 + r) / 2 * up, C, b)
    assert half == pytest.approx(a / 2, rel=1e-6)


def test_inlet_fills_monotonically_toward_supply_never_above(cfg):
    ch = _chamber(cfg)
    dt = cfg.sim.dt_s
    ps = [ch.step(dt, 0.0) for _ in range(4000)]
    supply = cfg.pneumatics.supply_pa
    assert all(b >= a for a, b in zip(ps, ps[1:]))
    assert max(ps) <= supply + 1e-6
    assert ps[-1] == pytest.approx(supply, rel=1e-3)
    assert ps[30] > 10e3                         # 30 ms of full inlet: well above 10 kPa


def test_exhaust_vents_monotonically_toward_zero_never_below(cfg):
    ch = _chamber(cfg, 500e3)
    dt = cfg.sim.dt_s
    ps = [ch.step(0.0, dt) for _ in range(6000)]
    assert all(b <= a for a, b in zip(ps, ps[1:]))
    assert min(ps) >= -1e-6
    assert ps[-1] < 200.0                         # within 200 Pa of atmosphere after 6 s


def test_both_valves_closed_hold_pressure(cfg):
    ch = _chamber(cfg, 123456.0)
    for _ in range(1000):
        ch.step(0.0, 0.0)
    assert ch.p == pytest.approx(123456.0, abs=1e-9)


def _reference_pressure(cfg, schedule, p0):
    """Independent fine solution: solve_ivp on dP/dt from orifice_mass_flow, split at the valve
    switching instants (rtol 1e-10)."""
    pn = cfg.pneumatics
    pa, ps = pn.atmosphere_pa, pn.supply_pa + pn.atmosphere_pa
    iv, ev = pn.inlet_valve, pn.exhaust_valve
    T = pn.temperature_k
    dt = cfg.sim.dt_s

    def rhs(_t, y, inlet, exhaust):
        P = y[0]
        q = 0.0
        if inlet:
            q += orifice_mass_flow(ps, P, iv.sonic_conductance_m3_per_s_pa,
                                   iv.critical_pressure_ratio, T)
        if exhaust:
            q -= orifice_mass_flow(P, pa, ev.sonic_conductance_m3_per_s_pa,
                                   ev.critical_pressure_ratio, T)
        V = pn.chamber_volume_m3 + pn.chamber_compliance_m3_per_pa * (P - pa)
        n = pn.polytropic_index
        return [n * R_AIR * T * q / (V + n * pn.chamber_compliance_m3_per_pa * P)]

    P = p0 + pa
    out = []
    for ti, te in schedule:
        cuts = sorted({0.0, ti, te, dt})
        for a, b in zip(cuts, cuts[1:]):
            mid = 0.5 * (a + b)
            inlet, exhaust = mid < ti, mid < te
            if inlet or exhaust:
                sol = solve_ivp(rhs, (a, b), [P], args=(inlet, exhaust), rtol=1e-10,
                                atol=1e-6, method="DOP853")
                P = sol.y[0, -1]
        out.append(P - pa)
    return out


def test_substepped_tick_matches_fine_reference_within_1_percent(cfg):
    dt = cfg.sim.dt_s
    rng = random.Random(3)
    schedule = []
    for _ in range(60):                              # 60 PWM periods of 10 ms, random duties
        u = rng.uniform(-1.0, 1.0)
        on = abs(u) * 0.010
        for k in range(10):
            t = min(max(on - k * dt, 0.0), dt)
            schedule.append((t, 0.0) if u > 0 else (0.0, t))
    # coarse sub-steps: one Heun step per valve-state piece, the shipped default and a fine one
    for h in (dt, cfg.sim.max_substep_s):
        sim_cfg = dataclasses.replace(cfg.sim, max_substep_s=h)
        ch = Chamber(cfg.pneumatics, sim_cfg, 200e3)
        got = [ch.step(ti, te) for ti, te in schedule]
        ref = _reference_pressure(cfg, schedule, 200e3)
        err = max(abs(a - b) for a, b in zip(got, ref))
        swing = max(ref) - min(ref)
        assert swing > 50e3
        assert err < 0.01 * swing, (h, err, swing)
        assert max(abs(a - b) / b for a, b in zip(got, ref)) < 0.01


def test_valve_open_for_first_part_of_tick_only(cfg):
    dt = cfg.sim.dt_s
    a = _chamber(cfg)
    a.step(0.4 * dt, 0.0)
    b = _chamber(cfg)
    sim_cfg = dataclasses.replace(cfg.sim, dt_s=0.4 * dt, max_substep_s=0.4 * dt)
    c = Chamber(cfg.pneumatics, sim_cfg)
    c.step(0.4 * dt, 0.0)
    assert a.p == pytest.approx(c.p, rel=1e-9)
    b.step(dt, 0.0)
    assert 0.3 * b.p < a.p < 0.5 * b.p


def test_sensor_transfer_function_and_quantisation(cfg):
    s = dataclasses.replace(cfg.sensor, noise_pa=0.0)
    n = 2 ** s.adc_bits - 1
    assert pa_to_counts(0.0, s) == round(0.1 * n)
    assert pa_to_counts(s.p_max_pa, s) == round(0.9 * n)
    assert pa_to_counts(-1e6, s) == 0 and pa_to_counts(10 * s.p_max_pa, s) == n
    step = s.p_max_pa / (0.8 * n)
    assert s.pa_per_count == pytest.approx(step)
    for c in (500, 1234, 3000):
        assert counts_to_pa(c + 1, s) - counts_to_pa(c, s) == pytest.approx(step)
    assert counts_to_pa(0.1 * n, s) == pytest.approx(0.0, abs=1e-9)
    assert counts_to_pa(0.9 * n, s) == pytest.approx(s.p_max_pa)
    for pa in np.linspace(0, s.p_max_pa, 37):
        assert abs(counts_to_pa(pa_to_counts(pa, s), s) - pa) <= step / 2 + 1e-9
    sensor = PressureSensor(s, random.Random(0))
    assert sensor.counts(0.0) == round(0.1 * n)
    assert sensor.counts(s.p_max_pa) == round(0.9 * n)
    # 10-bit variant: the paper's Arduino
    s10 = dataclasses.replace(s, adc_bits=10)
    assert counts_to_pa(501, s10) - counts_to_pa(500, s10) == pytest.approx(689476.0 / (0.8 * 1023))


def test_sensor_noise_statistics(cfg):
    s = cfg.sensor
    sensor = PressureSensor(s, random.Random(1))
    p0 = 100e3
    vals = np.array([counts_to_pa(sensor.counts(p0), s) for _ in range(20000)])
    assert vals.mean() == pytest.approx(p0, abs=10.0)
    q = s.pa_per_count
    assert vals.std() == pytest.approx(math.sqrt(s.noise_pa ** 2 + q * q / 12), rel=0.05)


# --------------------------------------------------------------------------- planar arm


@pytest.fixture
def sim(cfg):
    with make_simulator(cfg, seed=0) as s:
        yield s


def _run(sim, seconds, inlet=None, exhaust=None):
    n = sim.n_chambers
    inlet = inlet or [0.0] * n
    exhaust = exhaust or [0.0] * n
    for _ in range(int(round(seconds / sim.dt))):
        sim.step(inlet, exhaust)


def _pressurise(sim, chamber, target_pa):
    """Bang-bang on the true pressure: inlet open whole ticks, then the part of a tick needed."""
    n = sim.n_chambers
    zeros = [0.0] * n
    while sim.pressures_pa()[chamber] < target_pa:
        inlet = list(zeros)
        inlet[chamber] = sim.dt
        sim.step(inlet, zeros)


def test_api_basics(sim, cfg):
    assert sim.dt == cfg.sim.dt_s
    assert sim.n_chambers == 2
    assert sim.time == 0.0
    counts = sim.sensor_counts()
    assert len(counts) == 2 and all(isinstance(c, int) for c in counts)
    assert all(abs(counts_to_pa(c, cfg.sensor)) < 5 * cfg.sensor.noise_pa + cfg.sensor.pa_per_count
               for c in counts)
    _run(sim, 0.25)
    assert sim.time == pytest.approx(0.25)
    q, qd = sim.joint_state()
    assert len(q) == len(qd) == cfg.arm.n_links
    assert sim.pressures_pa() == [0.0, 0.0]
    assert len(sim.centerline()) == cfg.arm.n_links + 2
    assert sim.centerline()[-1] == pytest.approx(sim.tip_position())


def test_step_rejects_bad_valve_times(sim):
    with pytest.raises(ValueError, match="needs 2 inlet"):
        sim.step([0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"inlet_open_s\[1\] = -0.0001"):
        sim.step([0.0, -1e-4], [0.0, 0.0])
    with pytest.raises(ValueError, match=r"exhaust_open_s\[0\] = 0.002"):
        sim.step([0.0, 0.0], [0.002, 0.0])
    with pytest.raises(ValueError, match=r"inlet_open_s\[0\] = nan"):
        sim.step([float("nan"), 0.0], [0.0, 0.0])
    assert sim.time == 0.0


def test_hanging_rest_position(sim, cfg):
    _run(sim, 1.0)
    x, z = sim.tip_position()
    assert abs(x) < 1e-3
    assert abs(z + cfg.arm.length_m) < 1e-3


def test_tip_position_matches_pybullet_kinematics(sim):
    _pressurise(sim, 0, 200e3)
    _run(sim, 0.3)
    cid, body = sim.client_id, sim.body_id
    last = sim.cfg.arm.n_links - 1
    ls = p.getLinkState(body, last, computeForwardKinematics=True, physicsClientId=cid)
    R = np.array(p.getMatrixFromQuaternion(ls[5])).reshape(3, 3)
    tip = np.array(ls[4]) + R @ np.array([0.0, 0.0, -0.5 * sim.cfg.arm.link_length_m])
    x, z = sim.tip_position()
    assert x == pytest.approx(tip[0], abs=1e-6)                 # PyBullet's float quaternions
    assert z == pytest.approx(tip[2], abs=1e-6)
    assert abs(tip[1]) < 1e-9                                  # planar


def test_static_tip_deflection_matches_euler_bernoulli(sim, cfg):
    sim.set_gravity(False)
    F = 0.02                                                     # N, ~3 % of L deflection
    ramp = int(1.5 / sim.dt)                                     # quasi-static: cosine ramp
    for k in range(ramp):
        sim.apply_tip_force(F * 0.5 * (1 - math.cos(math.pi * k / ramp)), 0.0)
        sim.step([0.0, 0.0], [0.0, 0.0])
    sim.apply_tip_force(F, 0.0)
    _run(sim, 1.5)
    x, z = sim.tip_position()
    L, EI = cfg.arm.length_m, cfg.arm.bending_stiffness_nm2
    expected = F * L ** 3 / (3 * EI)
    assert x == pytest.approx(expected, rel=0.10)
    # actual accuracy: -1/(4 n^2) = -0.25 % from the discretisation, -0.1 % geometric
    assert x == pytest.approx(expected * (1 - 1 / (4 * cfg.arm.n_links ** 2)), rel=1e-2)
    assert z == pytest.approx(-L, abs=1e-3)


def _fill_smoothly(sim, chamber, seconds=1.5, peak_duty=0.15):
    """Quasi-static fill: inlet duty peak_duty * sin^2(pi t / seconds), an S-shaped pressure
    rise that hardly excites the arm's modes (~100 kPa with the defaults)."""
    zeros = [0.0] * sim.n_chambers
    n = int(round(seconds / sim.dt))
    for k in range(n):
        inlet = list(zeros)
        inlet[chamber] = peak_duty * math.sin(math.pi * k / n) ** 2 * sim.dt
        sim.step(inlet, zeros)


def _mean_joint_angles(sim, seconds):
    """Joint angles averaged over ``seconds`` (about one period of the first mode): removes
    the residual oscillation of a quasi-static load without waiting for it to decay."""
    acc = None
    n = int(round(seconds / sim.dt))
    for _ in range(n):
        sim.step([0.0] * sim.n_chambers, [0.0] * sim.n_chambers)
        q, _ = sim.joint_state()
        acc = list(q) if acc is None else [a + b for a, b in zip(acc, q)]
    return np.array(acc) / n


def test_uniform_moment_gives_constant_curvature(sim, cfg):
    sim.set_gravity(False)
    _fill_smoothly(sim, 0)
    _run(sim, 0.5)
    p0 = sim.pressures_pa()[0]
    assert 50e3 < p0 < 200e3
    q = _mean_joint_angles(sim, 1.0)
    expected = cfg.pneumatics.bending_moment_nm_per_pa * p0 / cfg.arm.joint_stiffness_nm_per_rad
    assert np.allclose(q, expected, rtol=5e-3)


def test_chamber_spanning_part_of_the_arm_bends_only_its_joints(cfg):
    chambers = (dataclasses.replace(cfg.chambers[0], joints=(5, 9)), cfg.chambers[1])
    part = dataclasses.replace(cfg, chambers=chambers)
    with make_simulator(part) as s:
        s.set_gravity(False)
        _fill_smoothly(s, 0)
        _run(s, 0.5)
        q = _mean_joint_angles(s, 1.0)
        p0 = s.pressures_pa()[0]
    expected = cfg.pneumatics.bending_moment_nm_per_pa * p0 / cfg.arm.joint_stiffness_nm_per_rad
    assert np.allclose(q[:5], 0.0, atol=5e-3 * expected)
    assert np.allclose(q[5:], expected, rtol=5e-3)


def test_chambers_bend_in_opposite_directions_growing_with_pressure(cfg):
    deflections = {}
    for chamber in (0, 1):
        xs = []
        with make_simulator(cfg, seed=0) as s:
            for target in (100e3, 250e3, 400e3):
                _pressurise(s, chamber, target)
                _run(s, 1.0)
                xs.append(s.tip_position()[0])
            assert s.pressures_pa()[1 - chamber] == 0.0
        deflections[chamber] = xs
    x0, x1 = deflections[0], deflections[1]
    assert all(x > 0.02 for x in x0)                    # chamber 0 (side +1): toward +x
    assert all(x < -0.02 for x in x1)                   # chamber 1 (side -1): toward -x
    assert x0[0] < x0[1] < x0[2]
    assert x1[0] > x1[1] > x1[2]
    assert np.allclose(x0, [-v for v in x1], rtol=1e-6)  # mirror-symmetric


def test_same_seed_same_run_different_seed_different_noise(cfg):
    def run(seed):
        counts, tips, mocap = [], [], []
        with make_simulator(cfg, seed=seed) as s:
            for k in range(600):
                counts.append(s.sensor_counts())
                on = s.dt if (k % 10) < 4 else 0.0
                s.step([on, 0.0], [0.0, 0.3 * on])
                tips.append(s.tip_position())
                if k % 10 == 0:
                    mocap.append(s.mocap())
        return counts, tips, mocap

    a, b, c = run(7), run(7), run(8)
    assert a == b
    assert a[0] != c[0]                                 # noise differs
    assert a[1] == c[1]                                 # physics does not depend on the seed
    assert a[2] != c[2]


def test_mocap_noise_level(cfg):
    with make_simulator(cfg, seed=2) as s:
        x0, z0 = s.tip_position()
        m = np.array([s.mocap() for _ in range(4000)])
    assert m[:, 0].mean() == pytest.approx(x0, abs=3e-5)
    assert m[:, 1].std() == pytest.approx(cfg.mocap.noise_m, rel=0.05)


def test_unstable_state_raises(cfg):
    with make_simulator(cfg) as s:
        s.set_gravity(False)
        s.apply_tip_force(50.0, 0.0)                     # far beyond any pneumatic load
        with pytest.raises(SimulationUnstableError, match=r"t = \d+\.\d+ s: joint \d+ "):
            _run(s, 2.0)


def test_too_fine_chain_for_the_tick_is_refused(cfg):
    arm = dataclasses.replace(cfg.arm, n_links=30)
    chambers = tuple(dataclasses.replace(c, joints=(0, 29)) for c in cfg.chambers)
    bad = dataclasses.replace(cfg, arm=arm, chambers=chambers)
    with pytest.raises(RobotConfigError, match=r"arm\.n_links .*unstable"):
        make_simulator(bad)


def test_close_disconnects(cfg):
    with make_simulator(cfg) as s:
        cid = s.client_id
        assert p.isConnected(physicsClientId=cid)
    assert not p.isConnected(physicsClientId=cid)
    s.close()                                            # idempotent


# --------------------------------------------------------------------------- one simulator


UNIFORM_METHODS = ("step", "sensor_counts", "encoder_counts", "pressures_pa", "channel_values", "tip_position",
                   "tip_pose", "outputs", "mocap", "joint_state", "state", "state_names", "centerline", "imu",
                   "base_position", "render", "apply_tip_force", "set_gravity", "set_chamber_pressures", "close")


@pytest.mark.parametrize("robot", ["planar_arm", "eight_chamber_arm", "tendon_arm"])
def test_every_robot_is_one_simulator_with_one_interface(robot):
    """The planar arm (a one-segment planar chain) and the chain robots come from the same class
    and answer the same interface, so a caller needs no test of which robot it has."""
    cfg = load_robot(robot)
    with make_simulator(cfg, seed=0) as s:
        assert type(s) is ChainSim
        for name in UNIFORM_METHODS:
            assert callable(getattr(s, name)), name
        assert s.dt == cfg.sim.dt_s and s.time == 0.0
        assert s.n_chambers == s.n_channels == len(s.channel_names)
        assert s.actuator in ("pneumatic", "motor") and s.camera is None and s.marker is None
        zeros = [0.0] * s.n_channels
        s.step(zeros, zeros)
        assert s.time == pytest.approx(s.dt)
        assert len(s.sensor_counts()) == s.n_channels and len(s.pressures_pa()) == s.n_channels
        assert len(s.encoder_counts()) == (s.n_channels if s.actuator == "motor" else 0)
        assert len(s.tip_position()) == len(s.tip_axes)
        assert len(s.mocap()) == len(s.outputs()) == len(s.output_names)
        q, qd = s.joint_state()
        assert len(q) == len(qd) == s.n_dof
        assert len(s.state()) == len(s.state_names()) >= 2 * s.n_dof
        assert s.state()[:2 * s.n_dof] == q + qd
        assert len(s.imu()) == len(getattr(cfg, "imus", ()))
        assert len(s.base_position()) == 3 and len(s.tip_pose()[0]) == 3
        assert len(s.centerline()) >= 3
        assert len(s.natural_frequencies_hz) == s.n_dof and s.damping_alpha >= 0.0
        with pytest.raises(ValueError, match="has no \\[camera\\]"):
            s.render()
        s.apply_tip_force(0.0, 0.0)
        s.apply_tip_force(0.0, 0.0, 0.0)
        s.set_gravity(True)


def test_the_planar_arm_answers_the_chain_interface_in_its_plane(cfg):
    with make_simulator(cfg, seed=0) as s:
        assert s.tip_axes == ("x", "z") and s.actuator == "pneumatic" and not s.implicit
        assert s.output_names == cfg.robot.outputs and s.channel_names == ("plus_x", "minus_x")
        n = cfg.arm.n_links
        assert s.state_names() == [f"q{j}" for j in range(n)] + [f"qd{j}" for j in range(n)]
        _pressurise(s, 0, 200e3)
        _run(s, 0.2)
        q, qd = s.joint_state()
        assert s.state() == q + qd and max(abs(v) for v in qd) > 0
        x, z = s.tip_position()
        assert s.outputs() == [x, z]
        pos, _ = s.tip_pose()                                   # PyBullet's kinematics, 3-D
        assert pos[0] == pytest.approx(x, abs=1e-6) and pos[2] == pytest.approx(z, abs=1e-6)
        assert abs(pos[1]) < 1e-9
        assert s.base_position() == (0.0, 0.0, 0.0) and s.imu() == [] and s.encoder_counts() == []
        s.set_chamber_pressures([0.0, 0.0])
        assert s.pressures_pa() == [0.0, 0.0]
        with pytest.raises(ValueError, match="needs 2 pressures"):
            s.set_chamber_pressures([0.0])


def test_make_simulator_takes_a_name_and_refuses_what_is_no_robot():
    with make_simulator("planar_arm") as s:
        assert s.cfg.robot.name == "planar_arm"
    with pytest.raises(TypeError, match="needs a robot config"):
        make_simulator(42)
