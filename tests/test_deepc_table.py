"""The DeePC paper's comparison (issue 7, item 5): truncation, the two benchmark controllers and
``softloop experiment deepc-table``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from host.codegen.deepc_artifact import train_deepc
from host.control.koopman_mpc import KoopmanMPC
from host.control.pcc_model_based import PCCModel, PCCModelBased, chord_theta, identify_pcc
from host.learn.datasets import Dataset, Trial
from host.learn.deepc import deepc_data, truncate_columns
from host.learn.edmd import fit_edmd
from host.learn.errors import ModelError


def _lti_dataset(n_trials=3, T=300, seed=0, dt=0.125):
    """A stable 2-output, 1-input LTI plant (the planar arm's shape), babbled with random steps."""
    rng = np.random.default_rng(seed)
    A = np.array([[0.9, 0.1], [-0.1, 0.8]])
    B = np.array([[1e-6], [0.5e-6]])
    C = np.array([[1.0, 0.0], [0.3, 1.0]])
    trials = []
    for i in range(n_trials):
        u = np.repeat(rng.uniform(0, 6e5, T // 10 + 1), 10)[:T, None]
        x = np.zeros(2)
        y = np.zeros((T, 2))
        for k in range(T):
            y[k] = C @ x + np.array([0.1, -0.3])
            x = A @ x + B @ u[k]
        trials.append(Trial(t=np.arange(T) * dt, u=u, y=y, x=None, name=f"t{i}",
                            split="val" if i == n_trials - 1 else "train"))
    return Dataset(trials=trials, dt=dt, robot="lti", input_names=["u"], output_names=["tip_x", "tip_z"],
                   units={"t": "s", "u": "Pa", "y": "m"}), (A, B, C)


def test_truncation_keeps_the_first_columns_and_refuses_bad_sizes():
    ds, _ = _lti_dataset()
    trials = [(t.u, t.y) for t in ds.train]
    data = deepc_data(trials, 5, 10)
    assert data.columns == 2 * (300 - 15 + 1)
    tr = truncate_columns(data, 300)
    assert tr.columns == 300
    np.testing.assert_array_equal(tr.Yf, data.Yf[:, :300])
    assert tr.trial_columns == [286, 14]  # the whole first trial, then 14 windows of the second
    with pytest.raises(ModelError, match="out of range"):
        truncate_columns(data, data.columns + 1)
    with pytest.raises(ModelError, match="not both"):
        train_deepc(ds, T_ini=5, N=10, r=50, truncate=100)
    art, ctl = train_deepc(ds, T_ini=5, N=10, truncate=100)
    assert ctl.c == 100 and art["meta"]["settings"]["truncate"] == 100


def test_pcc_kinematics_chord_angle_inverts_the_tip():
    m = PCCModel(0.37, 0.15, 0.015)
    for th in (0.05, 0.4, 1.2, -0.7):
        x, z = m.tip(th)
        assert chord_theta(x, z) == pytest.approx(th, abs=1e-9)
    # straight arm: tip at (0, -L); the gravity torque restores toward theta = 0
    assert m.tip(1e-9) == pytest.approx((0.0, -0.37), abs=1e-6)
    assert m.G(0.3) > 0 and m.G(-0.3) < 0
    # inertia of the straight arm about the base, for small bending: positive and finite
    assert 0 < m.M(0.01) < (0.15 + 0.015) * 0.37 ** 2


def _pcc_dataset(model, A, D, K, c, seconds=40.0, dt=0.01, seed=1):
    """Simulate the identified model's own equation (p = (M th'' + V + G + D th' + K th) / A + c)."""
    rng = np.random.default_rng(seed)
    sub = 10
    h = dt / sub
    th, thd = 0.0, 0.0
    levels = np.repeat(rng.uniform(0, 6e5, int(seconds) + 1), int(1 / dt))
    trials = []
    ys, us = [], []
    for k in range(int(seconds / dt)):
        p = levels[k]
        for _ in range(sub):
            thdd = (A * (p - c) - D * thd - K * th - 0.5 * model.dM(th) * thd ** 2 - model.G(th)) / model.M(th)
            thd += h * thdd
            th += h * thd
        ys.append(model.tip(th))
        us.append([p])
    n = len(us)
    for i, sl in enumerate((slice(0, n // 2), slice(n // 2, n))):
        trials.append(Trial(t=np.arange(len(us[sl])) * dt, u=np.array(us[sl]), y=np.array(ys[sl]), x=None,
                            name=f"s{i}", split="train" if i == 0 else "val"))
    return Dataset(trials=trials, dt=dt, robot="pcc", input_names=["p"], output_names=["tip_x", "tip_z"])


def test_pcc_identification_recovers_the_parameters_of_its_own_model():
    truth = PCCModel(0.37, 0.15, 0.015)
    A, D, K, c = 7e-7, 0.02, 0.2, 3000.0
    ds = _pcc_dataset(truth, A, D, K, c)
    est = PCCModel(0.37, 0.15, 0.015)
    info = identify_pcc(ds, est)
    # theta'' from smoothed differences biases the estimate a little (noise-free data)
    assert est.A == pytest.approx(A, rel=0.1)
    assert est.K == pytest.approx(K, rel=0.1)
    assert est.D == pytest.approx(D, rel=0.25)
    assert info["pressure_lag_s"] == 0.0  # the data has no lag: the grid's smallest residual is at 0
    # feedback linearisation on the exact model: a constant target is reached (PID on theta)
    ctl = PCCModelBased(est, 0.01, kp=25.0, kd=10.0, ki=5.0, u_min=0.0, u_max=6.2e5)
    th, thd, target = 0.0, 0.0, 0.6
    for _ in range(1500):  # 15 s
        p = ctl(truth.tip(th), target, 0.0, 0.0)
        for _ in range(10):
            thdd = (A * (p - c) - D * thd - K * th - 0.5 * truth.dM(th) * thd ** 2 - truth.G(th)) / truth.M(th)
            thd += 1e-3 * thdd
            th += 1e-3 * thd
    assert th == pytest.approx(target, abs=5e-3)


def test_pcc_bumpless_start_commands_the_held_pressure_first_then_reaches_the_target():
    m = PCCModel(0.37, 0.15, 0.015)
    A, D, K, c = 7e-7, 0.02, 0.2, 3000.0
    m.A, m.D, m.K, m.c = A, D, K, c
    th0 = 0.3
    held = (K * th0 + m.G(th0)) / A + c  # the pressure that holds th0 at rest
    plain = PCCModelBased(m, 0.01, kp=25.0, kd=10.0, ki=5.0, u_min=0.0, u_max=6.2e5)
    bumpless = PCCModelBased(m, 0.01, kp=25.0, kd=10.0, ki=5.0, u_min=0.0, u_max=6.2e5, start_pa=held)
    # target 0.5 rad away from where the arm is held: eq. 16 jumps, the bumpless start does not
    assert plain(m.tip(th0), 0.5, 0.0, 0.0) > held + 1e4
    th, thd = th0, 0.0
    p = bumpless(m.tip(th), 0.5, 0.0, 0.0)
    assert p == pytest.approx(held, rel=1e-9)
    for _ in range(2000):  # 20 s, the same law from then on
        for _ in range(10):
            thdd = (A * (p - c) - D * thd - K * th - 0.5 * m.dM(th) * thd ** 2 - m.G(th)) / m.M(th)
            thd += 1e-3 * thdd
            th += 1e-3 * thd
        p = bumpless(m.tip(th), 0.5, 0.0, 0.0)
    assert th == pytest.approx(0.5, abs=5e-3)
    with pytest.raises(Exception, match="bumpless"):
        PCCModelBased(m, 0.01, kp=25.0, kd=10.0, ki=0.0, u_min=0.0, u_max=6.2e5, start_pa=held)


def test_pcc_identification_refuses_slow_data():
    ds, _ = _lti_dataset()
    with pytest.raises(Exception, match="50 Hz"):
        identify_pcc(ds, PCCModel(0.37, 0.15, 0.015))


def test_kmpc_tracks_a_reachable_point_on_a_linear_plant():
    ds, (A, B, C) = _lti_dataset(n_trials=4, T=400)
    md = fit_edmd(ds, observables="poly", degree=1, n_delays=2, source="delay")
    ctl = KoopmanMPC(md, 20, Q=1e5, R=2.1e-13, u_min=0.0, u_max=6e5, R_du=1e-9)
    u_star = 3.5e5
    x_ss = np.linalg.solve(np.eye(2) - A, B[:, 0] * u_star)
    y_star = C @ x_ss + np.array([0.1, -0.3])
    x = np.zeros(2)
    ys, us = [C @ x + np.array([0.1, -0.3])] * 3, [np.array([0.0])] * 3
    for _ in range(80):
        u = ctl(np.array(ys[-3:]), np.array(us[-2:]), [y_star] * 20)
        assert 0.0 <= u[0] <= 6e5
        x = A @ x + B @ u
        us.append(u)
        ys.append(C @ x + np.array([0.1, -0.3]))
    assert np.linalg.norm(ys[-1] - y_star) < 1e-3 * np.linalg.norm(y_star)
    assert ctl.not_solved == 0 and ctl.solves == 80


def test_deepc_table_refuses_a_dataset_it_cannot_use(tmp_path):
    from host.experiments.deepc_table import run_deepc_table
    from host.errors import SoftLoopError
    from host.learn.datasets import save_dataset

    ds, _ = _lti_dataset()
    save_dataset(ds, tmp_path / "lti.npz")
    with pytest.raises(SoftLoopError, match="planar_arm dataset at 8 Hz"):
        run_deepc_table(tmp_path / "out", quick=True, dataset=tmp_path / "lti.npz", progress=False)
    assert not (tmp_path / "out" / "deepc_table.md").exists()


@pytest.mark.alone  # ~500 simulated s of lockstep runs: 1 min alone, 4.7 min beside another test
def test_experiment_deepc_table_quick(tmp_path, capsys):
    from host.cli import main

    rc = main(["experiment", "deepc-table", "--quick", "--json", "--no-progress", "--out", str(tmp_path)])
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    rows = res["rows"]
    fams = {r["family"] for r in rows}
    assert {"full", "truncated", "svd", "offset_free", "offset_free_svd", "kmpc", "model", "model_bumpless",
            "baseline"} <= fams
    for r in rows:
        assert r["mean_error_mm"] is not None and math.isfinite(r["mean_error_mm"]), r
        assert r["max_error_mm"] >= r["mean_error_mm"] > 0
    dee = [r for r in rows if r["family"] in ("full", "truncated", "svd")]
    of = [r for r in rows if r["family"] in ("offset_free", "offset_free_svd")]
    for r in dee + of:  # the firmware solved every step it was asked to; its QP is N m whatever the columns
        assert r["fw_qp_variables"] == 15
        assert r["solver_status"].get("SOLVED", 0) >= 200 and set(r["solver_status"]) <= {"SOLVED", "WARMUP"}
    for r in dee:
        if r["uncondensed_not_converged"] < r["uncondensed_windows"]:
            assert r["uncondensed_ms"] > 0
            assert r["uncondensed_vs_condensed_psi"] < 0.5  # the same minimiser in psi as in Pa
    assert sum(r["uncondensed_ms"] is not None for r in dee) >= 2
    full = next(r for r in dee if r["family"] == "full")
    svd = next(r for r in dee if r["family"] == "svd")
    assert svd["g_dim"] == 60 and full["g_dim"] > 400
    # the offset-free rows: one increment fewer per training trial, one more warm-up step (its
    # reference starts one model step later), the same QP; and no untimed row claims a time
    from host.learn.datasets import load_dataset

    n_train = len(load_dataset(tmp_path / "babble_8hz.npz").train)
    of_full = next(r for r in of if r["family"] == "offset_free")
    assert of_full["g_dim"] == full["g_dim"] - n_train and of_full["variant"] == f"offset-free full-size {of_full['g_dim']}"
    assert next(r for r in of if r["family"] == "offset_free_svd")["g_dim"] == 60
    for r in of:
        assert r["solver_status"]["WARMUP"] == full["solver_status"]["WARMUP"] + 1
        assert r["t_ref0"] == pytest.approx(full["t_ref0"] + 1 / 8)
        assert r.get("uncondensed_ms") is None
    # the goal line is computed from the rows
    model = next(r for r in rows if r["family"] == "model")
    assert res["goal"]["ratio"] == pytest.approx(full["mean_error_mm"] / model["mean_error_mm"])
    assert res["goal"]["met"] == (res["goal"]["ratio"] <= 0.5)
    assert res["goal"]["offset_free"]["ratio"] == pytest.approx(of_full["mean_error_mm"] / model["mean_error_mm"])
    assert res["goal"]["offset_free"]["met"] == (res["goal"]["offset_free"]["ratio"] <= 0.5)
    bumpless = next(r for r in rows if r["family"] == "model_bumpless")
    assert res["goal"]["ratio_bumpless"] == pytest.approx(full["mean_error_mm"] / bumpless["mean_error_mm"])
    assert res["goal"]["ratio_after_start"] == pytest.approx(full["mean_error_after_start_mm"]
                                                             / model["mean_error_after_start_mm"])
    # the after-start column: from the run's own log, the same scoring as the whole-run mean
    # (eq. 16's start is the worst part of its run: removing it lowers its mean)
    for r in rows:
        assert r["mean_error_after_start_mm"] is not None and r["mean_error_after_start_mm"] > 0, r
    assert model["mean_error_after_start_mm"] < model["mean_error_mm"]
    # the reference is on the arm's settled curve: the open-loop feed-forward through the static
    # sweep's input map holds the slow sinusoid to within a millimetre (the cubic through the
    # babbling lies millimetres beside that curve)
    sc = res["static_curve"]
    assert sc["levels"] == 12 and sc["hysteresis_max_m"] < 1e-3 and sc["cubic_offset_mean_m"] > 1e-3
    base = next(r for r in rows if r["family"] == "baseline")
    assert base["mean_error_mm"] < 1.0
    assert res["reference"]["curve"].startswith("static sweep")
    sweep = json.loads((tmp_path / "static_sweep.json").read_text())
    assert len(sweep["u"]) == 23 and sweep["output_names"] == ["tip_x", "tip_z"]
    for f in ("deepc_table.md", "deepc_table.json", "compute_time.png", "tracking.png", "kmpc/log.csv", "static_sweep.json",
              "model_based/log.csv", "model_based_bumpless/log.csv"):
        assert (tmp_path / f).stat().st_size > 0
    md = (tmp_path / "deepc_table.md").read_text()
    assert "| DeePC (firmware) | SVD r=60 |" in md and "Goal" in md
    assert "| offset-free DeePC (firmware) | offset-free SVD r=60 |" in md and "Offset-free DeePC (full size" in md


def _fake_result(seed, deepc, model, bumpless, offset_free=None):
    rows = [{"family": "full", "g_dim": 1624, "variant": "full-size 1624", "mean_error_mm": deepc,
             "mean_error_after_start_mm": deepc},
            {"family": "full", "g_dim": 800, "variant": "full-size 800", "mean_error_mm": 9.0,
             "mean_error_after_start_mm": 9.0},
            {"family": "svd", "g_dim": 225, "variant": "SVD r=225", "mean_error_mm": deepc,
             "mean_error_after_start_mm": deepc},
            {"family": "svd", "g_dim": 200, "variant": "SVD r=200", "mean_error_mm": 1.4 * deepc,
             "mean_error_after_start_mm": deepc},
            {"family": "svd", "g_dim": 150, "variant": "SVD r=150", "mean_error_mm": 40.0,
             "mean_error_after_start_mm": 40.0},
            {"family": "model", "g_dim": None, "variant": "eq. 16", "mean_error_mm": model,
             "mean_error_after_start_mm": 0.8 * model},
            {"family": "model_bumpless", "g_dim": None, "variant": "bumpless", "mean_error_mm": bumpless,
             "mean_error_after_start_mm": bumpless}]
    if offset_free is not None:
        rows.append({"family": "offset_free", "g_dim": 1619, "variant": "offset-free full-size 1619",
                     "mean_error_mm": offset_free, "mean_error_after_start_mm": offset_free})
    from host.experiments.deepc_table import _goal

    return {"rows": rows, "goal": _goal(rows, 1624)}


def test_deepc_table_seeds_runs_every_seed_and_counts_the_goal(tmp_path, monkeypatch):
    import host.experiments.deepc_table as dt
    from host.errors import SoftLoopError

    fake = {0: (1.3, 3.0, 1.7, 0.13), 1: (0.15, 1.5, 1.0, 0.9), 2: (1.2, 1.5, 1.2, 0.15)}
    calls = []

    def run(out_dir, quick, seed, link, progress):
        calls.append((str(out_dir), seed, quick))
        return _fake_result(seed, *fake[seed])

    monkeypatch.setattr(dt, "run_deepc_table", run)
    summ = dt.run_deepc_table_seeds(tmp_path, [0, 1, 2], quick=True, progress=False)
    assert calls == [(str(tmp_path / f"seed_{s}"), s, True) for s in (0, 1, 2)]
    assert (summ["met"], summ["of"], summ["all_met"]) == (2, 3, False)  # 0.43, 0.10 met; 0.80 not
    per = {e["seed"]: e for e in summ["seeds"]}
    assert per[2]["ratio"] == pytest.approx(1.2 / 1.5) and not per[2]["goal_met"]
    assert per[0]["ratio_after_start"] == pytest.approx(1.3 / 2.4)
    assert per[1]["ratio_bumpless"] == pytest.approx(0.15 / 1.0)
    assert summ["ratio_median"] == pytest.approx(1.3 / 3.0)
    # the smallest r within 1.5 x the full matrix's error (r = 150 lost the path)
    assert per[0]["rows"]["svd"]["variant"] == "SVD r=200" and per[0]["rows"]["full"]["mean_error_mm"] == 1.3
    assert "kmpc" not in per[0]["rows"]  # a row a run does not have is left out, not invented
    # the offset-free row counted apart: 0.04 and 0.10 met, 0.60 not
    assert per[0]["ratio_offset_free"] == pytest.approx(0.13 / 3.0) and per[0]["offset_free_met"]
    assert not per[1]["offset_free_met"] and per[2]["offset_free_met"]
    assert (summ["offset_free_met"], summ["offset_free_all_met"]) == (2, False)
    assert summ["offset_free_ratio_median"] == pytest.approx(0.15 / 1.5)
    assert per[0]["rows"]["offset_free"]["variant"] == "offset-free full-size 1619"
    md = (tmp_path / "deepc_table_seeds.md").read_text()
    assert "met at 2 of 3 seeds" in md and "| 2 | 1.20 |" in md and "NOT met" in md
    assert "offset-free DeePC (full size) <= 0.5 x model-based met at 2 of 3 seeds" in md and "| 0.60 NOT met |" in md
    assert json.loads((tmp_path / "deepc_table_seeds.json").read_text())["met"] == 2
    with pytest.raises(SoftLoopError, match="at least two different seeds"):
        dt.run_deepc_table_seeds(tmp_path, [3, 3], progress=False)


def test_experiment_deepc_table_seeds_refuses_bad_arguments(tmp_path, capsys):
    from host.cli import main

    assert main(["experiment", "deepc-table", "--seeds", "0,x", "--out", str(tmp_path)]) != 0
    assert "comma-separated integers" in capsys.readouterr().err
    assert main(["experiment", "deepc-table", "--seeds", "0,1", "--dataset", str(tmp_path / "d.npz"),
                 "--out", str(tmp_path)]) != 0
    assert "drop --dataset" in capsys.readouterr().err
    assert main(["experiment", "deepc-table", "--seeds", "4", "--out", str(tmp_path)]) != 0
    assert "at least two different seeds" in capsys.readouterr().err
    assert not (tmp_path / "deepc_table_seeds.md").exists()
