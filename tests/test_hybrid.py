"""The PCC + GPR hybrid of seeds/003 on the simulated eight-chamber arm (issue 7 item 4):
host/learn/pcc.py (kinematics, IMU complementary filter, stiffness and actuation
identification), host/learn/gp.py (GP correction), host/control/hybrid.py (feedforward + correction)
and host/experiments/hybrid.py (the experiment)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from host.control.hybrid import HybridController, desired_q
from host.experiments.hybrid import run_hybrid_experiment
from host.learn.gp import GPCorrection
from host.experiments.hybrid_rig import SessionRig
from host.learn.pcc import (ActuationMap, ComplementaryFilter, forward_kinematics,
                            line_fit_slope, pcc_from_rotations, segment_transform,
                            stiffness_load_test, true_stiffness)

L = (0.11, 0.11)

#: pressure-bent poses (gauge Pa, chambers A1-A8): one chamber, two segments, a diagonal
POSES = [
    [70e3, 0, 0, 0, 0, 0, 0, 0],
    [0, 0, 0, 0, 0, 80e3, 0, 0],
    [50e3, 30e3, 0, 0, 0, 40e3, 40e3, 0],
    [0, 0, 0, 90e3, 0, 0, 0, 90e3],
]


@pytest.fixture(scope="module")
def poses():
    """Each pose blended on and held 1.5 s (gravity on): the sensed and true configuration."""
    out = []
    with SessionRig(seed=3) as rig:
        for P in POSES:
            m = rig.move(np.array(P, float), move_s=0.6, hold_s=1.5, avg_s=0.22)
            out.append(m)
    return out


def test_pcc_forward_kinematics_closed_forms():
    assert forward_kinematics([0, 0, 0, 0], L) == pytest.approx([0, 0, -0.22], abs=1e-12)
    # one planar arc of 20 degrees over both segments: radius 0.22 / theta
    th = math.radians(20)
    r = 0.22 / th
    tip = forward_kinematics([0.3, th / 2, 0.3, th / 2], L)
    want = np.array([r * (1 - math.cos(th)) * math.cos(0.3), r * (1 - math.cos(th)) * math.sin(0.3),
                     -r * math.sin(th)])
    assert tip == pytest.approx(want, abs=1e-12)
    # orientations give q back
    q = [0.4, 0.1, -1.2, 0.07]
    _, frames = forward_kinematics(q, L, full=True)
    assert pcc_from_rotations(frames[0][0], frames[1][0]) == pytest.approx(q, abs=1e-9)
    R, p = segment_transform(0.0, 0.1, 0.11)
    assert p[0] > 0 and R[0, 2] < 0          # bends toward +x: the tip axis -z tilts to +x


def test_pcc_kinematics_of_the_true_segment_orientations_gives_the_simulator_tip(poses):
    """q from the true IMU-frame orientations (segment tips), PCC tip within 0.5 mm of the
    simulator's (5 links per segment, gravity bends the segments slightly non-uniformly)."""
    for m in poses:
        err = np.linalg.norm(forward_kinematics(m["q_true"], L) - m["tip"])
        assert err < 0.5e-3, (m["q_true"], err)
    assert max(m["q_true"][1] for m in poses) > math.radians(4)


def test_complementary_filter_angles_match_the_true_orientation(poses):
    """Held poses: each segment's bend from the IMUs within 0.3 deg of the truth, the total tip
    bend within 0.2 deg, the tip through the sensed q within 1 mm."""
    for m in poses:
        dq = np.degrees(m["q_imu"] - m["q_true"])
        assert abs(dq[1]) < 0.3 and abs(dq[3]) < 0.3, dq
        assert abs(math.degrees(m["theta_imu"] - m["theta_true"])) < 0.2
        assert np.linalg.norm(forward_kinematics(m["q_imu"], L) - m["tip"]) < 1e-3
    f = ComplementaryFilter(dt=0.01, tau_s=0.25)
    assert f.alpha == pytest.approx(0.25 / 0.26)
    # a tilted static reading: the filter converges to that tilt
    R = segment_transform(0.5, 0.2, 0.11)[0]
    fz = R.T @ np.array([0, 0, 9.81])
    for _ in range(300):
        f.update(fz, np.zeros(3))
    assert math.degrees(math.acos(np.clip((f.R @ [0, 0, -1]) @ (R @ [0, 0, -1]), -1, 1))) < 0.01


def test_line_fit_is_the_papers_formula_and_the_load_test_recovers_the_stiffness():
    """The paper's Table 1 slope (its formula equals least squares); the simulated load test
    recovers E I / L within 3 % with gravity off (tip bends up to 6 degrees), and with gravity on reads stiffer by the
    hanging arm's pendulum moment (0..15 %, what the paper's A2 neglects)."""
    th = [15, 30, 45, 60, 75, 90]
    F = [2.5, 4.9, 7.6, 8.8, 9.3, 11.3]
    assert line_fit_slope(th, F) == pytest.approx(np.polyfit(th, F, 1)[0], rel=1e-12)
    with SessionRig(seed=1) as rig:
        true = true_stiffness(rig.cfg)
        off = stiffness_load_test(rig, (0.3, 0.6, 0.9, 1.2), gravity=False, hold_s=1.0)
        on = stiffness_load_test(rig, (0.3, 0.6, 0.9, 1.2), gravity=True, hold_s=1.5)
    assert true == pytest.approx([0.2 / 0.11] * 2)
    assert off["K_theta_nm_per_rad"] == pytest.approx(true, rel=0.03)
    for e in on["rel_error"]:
        assert 0.0 < e < 0.15, on["rel_error"]


def _nominal_map(rig) -> ActuationMap:
    cfg = rig.cfg
    si = {s.name: i for i, s in enumerate(cfg.segments)}
    seg = [si[c.segment] for c in cfg.chambers]
    psi = [math.radians(c.direction_deg + cfg.segments[si[c.segment]].twist_deg) for c in cfg.chambers]
    return ActuationMap(seg, psi, [c.bending_moment_nm_per_pa for c in cfg.chambers],
                        p_max=[c.setpoint_max_pa for c in cfg.chambers])


def test_actuation_inverse_is_nonnegative_reproduces_the_torque_and_bends_the_arm():
    """A(q) P = tau with P >= 0 (the plain pseudo-inverse would need negative pressures); with
    gravity off those pressures give the desired total bend within 0.1 deg."""
    with SessionRig(seed=2) as rig:
        amap = _nominal_map(rig)
        K = true_stiffness(rig.cfg)
        ctrl = HybridController(K, amap)
        q = desired_q(math.radians(10), math.radians(30))
        tau = ctrl.feedforward_torque(q)
        P = ctrl.pressures(q)
        assert np.all(P >= 0) and np.all(P <= 100e3)
        assert amap.A(q) @ P == pytest.approx(tau, abs=1e-6 * np.abs(tau).max())
        assert amap.A(q).shape == (4, 8)
        assert np.any(amap.pinv_pressures(q, tau) < -1e3)
        # structure: segment 1's columns in rows 0-1 only, the 45-degree shift in segment 2
        A = amap.A(q)
        assert np.all(A[2:, :4] == 0) and np.all(A[:2, 4:] == 0)
        assert math.degrees(amap.psi[4]) == pytest.approx(45.0)
        rig.sim.set_gravity(False)
        rig.move(P, move_s=0.5, hold_s=1.5)
        R = rig.true_rotations()
        qt = pcc_from_rotations(R[0], R[1])
    assert math.degrees(qt[1] + qt[3]) == pytest.approx(10.0, abs=0.1)
    assert math.degrees(qt[0]) == pytest.approx(30.0, abs=0.5)


def test_gpr_chooses_the_correcting_torque_and_flags_extrapolation():
    """Synthetic data theta = 0.95 theta* + 20 tau (deg, N m): the chosen tau_L makes
    theta_p = theta*, i.e. tau = 0.05 theta* / 20; a set-point outside the training range is
    flagged and counted."""
    rng = np.random.default_rng(0)
    ts, tau = np.meshgrid(np.linspace(8, 17, 7), np.linspace(-0.03, 0.03, 9))
    ts, tau = ts.ravel(), tau.ravel()
    th = 0.95 * ts + 20 * tau + rng.normal(0, 0.01, ts.size)
    gp = GPCorrection(0.03, 100).fit(ts, tau, th)
    c = gp.choose(12.0)
    assert not c["extrapolated"]
    assert c["tau_L"] == pytest.approx(0.05 * 12 / 20, abs=0.002)
    assert gp.n_queries == 1 and gp.n_extrapolated == 0
    far = gp.choose(25.0)
    assert far["extrapolated"] and gp.n_extrapolated == 1 and gp.n_queries == 2
    assert gp.is_extrapolation(12.0, 0.05) and not gp.is_extrapolation(12.0, 0.02)
    _, _, ext = gp.predict(5.0, [0.0])
    assert ext


@pytest.mark.alone  # a long lockstep experiment (see pyproject.toml)
def test_quick_hybrid_experiment_writes_finite_rows_and_the_gp_helps(tmp_path):
    res = run_hybrid_experiment(tmp_path, seed=0, quick=True, progress=False)
    assert res["rows"]
    for r in res["rows"]:
        for k, v in r.items():
            if isinstance(v, float):
                assert math.isfinite(v), (k, v)
        assert r["gp_extrapolated"] == 0
    r = res["rows"][0]
    assert r["path_deg"] == 10.0 and r["identification"] == "model"
    # the gravity-free model undershoots (A2); the GP makes up most of the bending-angle error
    assert r["mean_theta_err_ff_deg"] < -0.2
    assert r["ratio_theta"] < 0.8 and r["ratio_tip"] < 1.0
    files = res["files"]
    assert json.loads(open(files["json"]).read())["rows"] == json.loads(json.dumps(res["rows"]))
    assert open(files["boxplot"], "rb").read(8) == b"\x89PNG\r\n\x1a\n"
    assert "ratio theta" in open(files["table"]).read()
    assert not list(tmp_path.glob(".*.tmp"))
