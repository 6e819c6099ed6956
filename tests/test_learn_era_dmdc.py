"""ERA (on OKID Markov parameters) and DMDc: exact recovery, PyDMD as oracle, bad data, the real arm."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from host.learn.datasets import Dataset, Trial, load_dataset, SOFT_ARM_MAT
from host.learn.dmdc import DMDc, dmdc_operators
from host.learn.errors import DataError, ModelError, NotPersistentlyExcitingError
from host.learn.era import ERA, ERAModel, era_from_markov, okid_markov
from host.learn.evaluate import evaluate
from host.learn.lti import DiscreteLTI
from host.learn.model import load_artifact, save_artifact

ARM = SOFT_ARM_MAT


def random_lti(n=4, m=2, p=2, seed=0, rho=0.9, D=False):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= rho / max(abs(np.linalg.eigvals(A)))
    Dm = rng.standard_normal((p, m)) if D else np.zeros((p, m))
    return DiscreteLTI(A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), Dm, 0.1)


def make_dataset(sys, N=400, trials=3, seed=1, state=True, x0_scale=0.0, u_offset=0.0, c=None, embed=None,
                 noise=0.0):
    """Trials of ``sys`` driven by white noise (last one 'val'); optional affine term c (n,) in
    x[k+1] = A x + B u + c, state embedding z = embed @ x, output noise."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(trials):
        u = u_offset + rng.standard_normal((N, sys.m))
        x = np.empty((N, sys.n))
        x[0] = x0_scale * rng.standard_normal(sys.n)
        for k in range(N - 1):
            x[k + 1] = sys.A @ x[k] + sys.B @ u[k] + (0 if c is None else c)
        y = x @ sys.C.T + u @ sys.D.T + noise * rng.standard_normal((N, sys.p))
        xs = x if embed is None else x @ embed.T
        out.append(Trial(t=np.arange(N) * sys.dt, u=u, y=y, x=xs if state else None, name=f"t{i}",
                         split="val" if i == trials - 1 else "train"))
    return Dataset(trials=out, dt=sys.dt, robot="synthetic", input_names=[f"in{j}" for j in range(sys.m)]).validate()


def rmses(model, ds, horizons=(1, 5, 10)):
    return [h["rmse"] for h in evaluate(model, ds, horizons=list(horizons))["horizons"]]


# ------------------------------------------------------------------------------------------------ ERA

def test_okid_markov_parameters_exact_from_noise_free_data():
    sys = random_lti(n=4, m=2, p=2)
    ds = make_dataset(sys, x0_scale=1.0)   # nonzero initial states: OKID's observer absorbs them
    ok = okid_markov(ds.train, order=4, n_markov=40)
    np.testing.assert_allclose(ok.h, sys.markov(40), atol=1e-9)
    assert np.all(ok.rms_residual < 1e-10)


def test_era_recovers_known_system_exactly():
    sys = random_lti(n=4, m=2, p=2)
    ds = make_dataset(sys)
    model = ERA(r=4).fit(ds)
    assert isinstance(model, ERAModel) and model.lti.n == 4
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(model.lti.A)),
                               np.sort_complex(np.linalg.eigvals(sys.A)), atol=1e-9)
    np.testing.assert_allclose(model.lti.markov(60), sys.markov(60), atol=1e-9)
    # the default rank finds the order from the Hankel singular values
    auto = ERA().fit(ds)
    assert auto.lti.n == 4
    assert auto.hankel_sv[4] < 1e-10 * auto.hankel_sv[0]
    # open-loop predictions on the validation trial are exact at every horizon
    assert max(rmses(auto, ds, (1, 5, 10, 30))) < 1e-8


def test_era_realization_is_balanced():
    sys = random_lti(n=5, m=2, p=3, seed=3)
    lti, sv = era_from_markov(sys.markov(62), r=5, dt=sys.dt, rows=30, cols=30)
    O = lti.observability(30)
    Ctr = np.hstack([np.linalg.matrix_power(lti.A, k) @ lti.B for k in range(30)])
    # finite-horizon gramians equal and diagonal: O^T O = Ctr Ctr^T = diag(sv[:5])
    np.testing.assert_allclose(O.T @ O, np.diag(sv[:5]), atol=1e-8 * sv[0])
    np.testing.assert_allclose(Ctr @ Ctr.T, np.diag(sv[:5]), atol=1e-8 * sv[0])
    np.testing.assert_allclose(lti.markov(40), sys.markov(40), atol=1e-10)


def test_era_feedthrough_and_operating_point():
    sys = random_lti(n=3, m=2, p=2, seed=5, D=True)
    ds = make_dataset(sys, u_offset=2.0)   # inputs around 2, outputs around the steady state
    model = ERA(r=3, fit_D=True).fit(ds)
    np.testing.assert_allclose(model.lti.D, sys.D, atol=1e-9)
    np.testing.assert_allclose(model.lti.markov(30), sys.markov(30), atol=1e-9)
    u_ref = np.vstack([tr.u for tr in ds.train]).mean(axis=0)
    dc_gain = sys.C @ np.linalg.solve(np.eye(3) - sys.A, sys.B) + sys.D
    np.testing.assert_allclose(model.u_ref, u_ref, atol=1e-12)
    np.testing.assert_allclose(model.y_ref, dc_gain @ u_ref, atol=1e-8)
    assert max(rmses(model, ds)) < 1e-8
    # without D the model is strictly proper and is no longer exact for this system
    assert np.all(ERA(r=3).fit(ds).lti.D == 0)


def test_era_state_estimate_is_the_least_squares_history_fit():
    sys = random_lti(n=4, m=2, p=2, seed=2)
    ds = make_dataset(sys, noise=0.01)
    model = ERA(r=4, order=6).fit(ds)
    tr = ds.val[0]
    k, L = 50, model.n_past
    x_fast = model.estimate_state(tr.y[k - L: k + 1], tr.u[k - L: k + 1])
    x_ref = model.lti.state_from_history(tr.y[k - L: k + 1] - model.y_ref, tr.u[k - L: k + 1] - model.u_ref)
    np.testing.assert_allclose(x_fast, x_ref, atol=1e-10)


def test_era_with_output_noise_is_close():
    sys = random_lti(n=4, m=2, p=2, seed=0)
    ds = make_dataset(sys, N=3000, noise=0.02)
    model = ERA(r=4).fit(ds)
    eig = np.sort_complex(np.linalg.eigvals(model.lti.A))
    np.testing.assert_allclose(eig, np.sort_complex(np.linalg.eigvals(sys.A)), atol=0.03)
    np.testing.assert_allclose(model.lti.markov(20), sys.markov(20), atol=0.03)


def test_era_artifact_round_trip(tmp_path):
    sys = random_lti()
    model = ERA(r=4).fit(make_dataset(sys, state=False))
    art = model.to_artifact()
    assert art["meta"]["method"] == "era" and art["meta"]["state_kind"] == "abstract"
    assert art["meta"]["r"] == 4 and art["meta"]["n_past"] == model.n_past
    assert "no full state" in art["meta"]["note"]
    assert art["arrays"]["est_Y"].shape == (4, (model.n_past + 1) * 2)
    back = load_artifact(save_artifact(art, tmp_path / "era.npz"))
    for k in ("A", "B", "C", "D", "u_ref", "y_ref", "est_Y", "est_U"):
        np.testing.assert_array_equal(back["arrays"][k], art["arrays"][k])


def test_era_refuses_bad_data():
    sys = random_lti()
    ds = make_dataset(sys)
    ds.trials[1].y[9, 0] = np.inf
    with pytest.raises(DataError, match=r"trial 1 \(t1, train\): 'y' has 1 non-finite values"):
        ERA().fit(ds)
    ds = make_dataset(sys)
    ds.trials[0].u = ds.trials[0].u[:-1]
    with pytest.raises(DataError, match=r"trial 0 .*'u' has 399 samples but 't' has 400"):
        ERA().fit(ds)
    # a trial too short for the observer order, named
    ds = make_dataset(sys)
    short = ds.trials[1]
    ds.trials[1] = Trial(t=short.t[:8], u=short.u[:8], y=short.y[:8], x=short.x[:8], name="short", split="train")
    with pytest.raises(DataError, match=r"training trial 1 \(short\): 8 samples is too few for OKID order 10"):
        ERA().fit(ds)
    # too few samples overall for the unknowns
    tiny = make_dataset(sys, N=40, trials=2)
    with pytest.raises(DataError, match=r"30 regression rows are too few for OKID order 10"):
        ERA().fit(tiny)
    # rank beyond what the Hankel matrix / data support
    with pytest.raises(DataError, match=r"r=80 is out of range"):
        ERA(r=80).fit(ds := make_dataset(sys))
    with pytest.raises(DataError, match=r"r=6 exceeds the numerical rank of the Hankel matrix \(4\)"):
        ERA(r=6).fit(ds)
    with pytest.raises(DataError, match="n_markov=10 is too few"):
        ERA(n_markov=10)
    # a history window too short to observe the state
    with pytest.raises(ModelError, match=r"order 4 is not observable from 1 samples of 2 outputs: raise n_past"):
        ERA(r=4, n_past=0).fit(ds)


def test_era_refuses_inputs_not_persistently_exciting():
    sys = random_lti()
    ds = make_dataset(sys)
    for tr in ds.train:
        tr.u[:, 1] = 0.5
    with pytest.raises(NotPersistentlyExcitingError, match=r"input 1 \(in1\) is constant"):
        ERA().fit(ds)
    # a single sine on each input is exciting of order 2 only
    ds = make_dataset(sys)
    for tr in ds.train:
        k = np.arange(len(tr.u))
        tr.u[:, 0] = np.sin(0.3 * k)
        tr.u[:, 1] = np.cos(0.7 * k)
    with pytest.raises(NotPersistentlyExcitingError, match=r"not persistently exciting of order 10: .*20 columns .*numerical rank 5"):
        ERA(order=10).fit(ds)


# ----------------------------------------------------------------------------------------------- DMDc

def test_dmdc_full_state_exact():
    sys = random_lti(n=4, m=2, p=2)
    ds = make_dataset(sys, x0_scale=1.0)
    model = DMDc().fit(ds)
    assert model.source == "full" and model.lti.n == 4
    V = model.V
    np.testing.assert_allclose(model.lti.A, V.T @ sys.A @ V, atol=1e-10)
    np.testing.assert_allclose(model.lti.B, V.T @ sys.B, atol=1e-10)
    np.testing.assert_allclose(model.lti.C, sys.C @ V, atol=1e-10)
    assert max(rmses(model, ds, (1, 5, 10, 30))) < 1e-8


def test_dmdc_affine_system_operating_point():
    """x[k+1] = A x + B u + c: the centred fit folds c into the operating point and stays exact."""
    sys = random_lti(n=4, m=2, p=2, seed=4)
    c = np.array([0.5, -1.0, 0.3, 2.0])
    ds = make_dataset(sys, c=c, u_offset=1.0)
    model = DMDc().fit(ds)
    assert max(rmses(model, ds, (1, 10, 30))) < 1e-8
    # (z_ref, u_ref) is an equilibrium: A_full z_ref + B u_ref + c = z_ref
    np.testing.assert_allclose(sys.A @ model.z_ref + sys.B @ model.u_ref + c, model.z_ref, atol=1e-9)
    assert model.meta["offset_residual"] < 1e-9
    # without centring (plain DMDc, no intercept) the offset is not modelled
    assert rmses(DMDc(center=False).fit(ds), ds, (10,))[0] > 1e-3


def test_dmdc_on_outputs_and_delays_when_no_state():
    sys = random_lti(n=4, m=2, p=2, seed=6)
    ds = make_dataset(sys, state=False)
    model = DMDc(n_delays=3).fit(ds)
    assert model.source == "delay" and model.n_past == 3
    art = model.to_artifact()
    assert art["meta"]["state_source"] == "delay" and art["meta"]["n_delays"] == 3
    assert "outputs and their delays" in art["meta"]["note"]
    assert art["arrays"]["V"].shape == (4 * 2 + 3 * 2, model.lti.n)
    # (y, 3 delays of y and u) is a state of this system: predictions exact
    assert max(rmses(model, ds, (1, 5, 10, 30))) < 1e-8
    with pytest.raises(DataError, match="no full state"):
        DMDc(source="full").fit(ds)


def _embedded_problem(noise, seed=0, n=6, m=2, nz=30, N=300):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    Q, _ = np.linalg.qr(rng.standard_normal((nz, n)))
    u = rng.standard_normal((N, m))
    x = np.zeros((N, n))
    x[0] = rng.standard_normal(n)
    for k in range(N - 1):
        x[k + 1] = A @ x[k] + B @ u[k]
    Z = x @ Q.T + noise * rng.standard_normal((N, nz))
    y = Z[:, :2].copy()
    tr = Trial(t=np.arange(N) * 0.05, u=u, y=y, x=Z, name="run", split="train")
    return Dataset(trials=[tr], dt=0.05).validate(), Z, u


@pytest.mark.parametrize("r", [3, 5])
def test_dmdc_matches_pydmd_reduced_operators(r):
    """Noisy 30-dimensional snapshots of a 6-state system, truncated to r: same operators as PyDMD."""
    pydmd = pytest.importorskip("pydmd")
    ds, Z, u = _embedded_problem(noise=1e-2)
    ref = pydmd.DMDc(svd_rank=r, svd_rank_omega=-1).fit(Z.T, u[:-1].T)
    model = DMDc(r=r, center=False).fit(ds)
    Ur = ref.basis                                          # (nz, r), columns up to sign
    S = np.diag(np.sign(np.sum(Ur * model.V, axis=0)))
    np.testing.assert_allclose(model.V @ S, Ur, atol=1e-10)
    np.testing.assert_allclose(S @ model.lti.A @ S, ref.operator.as_numpy_array, atol=1e-10)
    np.testing.assert_allclose(model.V @ model.lti.B, ref.B, atol=1e-10)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(model.lti.A)), np.sort_complex(ref.eigs), atol=1e-10)
    # same predictions of the snapshot over 50 steps from the projected initial snapshot
    x0 = model.estimate_state(None, None, Z[0])
    xs, _ = model.lti.simulate(x0, u[:50])
    ours = model.z_ref + xs @ model.V.T
    xr = Ur.T @ Z[0]
    theirs = [Ur @ xr]
    Bt = Ur.T @ ref.B
    for k in range(50):
        xr = ref.operator.as_numpy_array @ xr + Bt @ u[k]
        theirs.append(Ur @ xr)
    np.testing.assert_allclose(ours, np.asarray(theirs), atol=1e-9 * np.abs(Z).max())


@pytest.mark.filterwarnings("ignore:Input data condition number")
def test_dmdc_matches_pydmd_reconstruction_on_low_rank_data():
    pydmd = pytest.importorskip("pydmd")
    ds, Z, u = _embedded_problem(noise=0.0)
    ref = pydmd.DMDc(svd_rank=6, svd_rank_omega=-1).fit(Z.T, u[:-1].T)
    model = DMDc(r=6, center=False).fit(ds)
    theirs = np.real(ref.reconstructed_data()).T            # (N, nz)
    xs, _ = model.lti.simulate(model.estimate_state(None, None, Z[0]), u[:-1])
    ours = model.z_ref + xs @ model.V.T
    np.testing.assert_allclose(ours, theirs, atol=1e-8 * np.abs(Z).max())
    np.testing.assert_allclose(ours, Z, atol=1e-8 * np.abs(Z).max())


def test_dmdc_operators_rank_by_energy():
    _, Z, u = _embedded_problem(noise=0.0)
    ops = dmdc_operators(Z[:-1], Z[1:], u[:-1], r=None)
    assert ops["A"].shape == (6, 6)                         # numerical rank of noise-free data
    ops = dmdc_operators(Z[:-1], Z[1:], u[:-1], r=0.9)
    assert 1 <= ops["A"].shape[0] < 6
    s = ops["sv"]
    k = ops["A"].shape[0]
    assert np.sum(s[:k] ** 2) >= 0.9 * np.sum(s ** 2) > np.sum(s[:k - 1] ** 2)


def test_dmdc_refuses_bad_data():
    sys = random_lti()
    ds = make_dataset(sys)
    ds.trials[0].x[3, 2] = np.nan
    with pytest.raises(DataError, match=r"trial 0 \(t0, train\): 'x' has 1 non-finite values \(first at sample 3\)"):
        DMDc().fit(ds)
    # rank beyond the data's
    with pytest.raises(DataError, match=r"r=6 is out of range.*numerical rank 4"):
        DMDc(r=6).fit(make_dataset(sys))
    # too few snapshots for the delays asked for
    ds = make_dataset(sys, state=False)
    with pytest.raises(DataError, match=r"training trial 0 \(t0\): 400 samples is too few for 500 delays"):
        DMDc(n_delays=500).fit(ds)
    with pytest.raises(DataError, match=r"snapshot pairs are too few for DMDc on 158-dimensional snapshots"):
        DMDc(n_delays=39).fit(make_dataset(sys, N=60, state=False))


def test_dmdc_refuses_inputs_not_persistently_exciting():
    sys = random_lti()
    ds = make_dataset(sys)
    for tr in ds.train:
        tr.u[:, 0] = 1.0
    with pytest.raises(NotPersistentlyExcitingError, match=r"input 0 \(in0\) is constant"):
        DMDc().fit(ds)
    # closed loop: u = K x exactly -> B cannot be told apart from A
    rng = np.random.default_rng(0)
    K = 0.1 * rng.standard_normal((2, 4))
    trials = []
    for i in range(2):
        x = np.zeros((300, 4))
        x[0] = rng.standard_normal(4)
        for k in range(299):
            x[k + 1] = (sys.A + sys.B @ K) @ x[k]
        u = x @ K.T
        trials.append(Trial(t=np.arange(300) * 0.1, u=u, y=x @ sys.C.T, x=x, name=f"cl{i}"))
    with pytest.raises(NotPersistentlyExcitingError, match="linear function of the snapshots"):
        DMDc().fit(Dataset(trials=trials, dt=0.1))


def test_dmdc_artifact_round_trip(tmp_path):
    ds, Z, u = _embedded_problem(noise=1e-3)
    model = DMDc(r=6).fit(ds)
    art = model.to_artifact()
    assert art["meta"]["method"] == "dmdc" and art["meta"]["state_kind"] == "full"
    assert art["meta"]["r"] == 6 and art["meta"]["snapshot_dim"] == 30
    back = load_artifact(save_artifact(art, tmp_path / "dmdc.npz"))
    np.testing.assert_array_equal(back["arrays"]["V"], model.V)
    np.testing.assert_array_equal(back["arrays"]["z_ref"], model.z_ref)


# ------------------------------------------------------------------------------------------ real arm

@pytest.fixture(scope="module")
def arm():
    if not ARM.is_file():
        pytest.skip(f"real-arm dataset not found at {ARM}")
    return load_dataset(ARM)


@pytest.mark.parametrize("estimator", [ERA, DMDc], ids=["era", "dmdc"])
def test_default_fit_on_the_real_arm(arm, estimator):
    """Defaults on the real arm (no full state): clearly better than persistence, at least as good as
    ARX(2,2) beyond one step. Measured: ERA 0.057/0.097/0.127/0.143 cm, DMDc 0.057/0.098/0.129/0.142 cm
    at 1/5/10/12 steps (ARX(2,2) 0.056/0.14/0.20/0.23, persistence 0.082/0.33/0.63/0.75)."""
    model = estimator().fit(arm)
    assert model.lti.is_stable()
    res = evaluate(model, arm, stride=3)
    hs = {h["steps"]: h for h in res["horizons"]}
    assert sorted(hs) == [1, 5, 10, 12]
    assert hs[1]["rmse"] < 0.065
    for h in (5, 10, 12):
        assert hs[h]["rmse"] < 0.4 * hs[h]["persistence_rmse"]
        assert hs[h]["rmse"] < 0.8 * hs[h]["arx_rmse"]
    assert hs[12]["rmse"] < 0.17
    meta = model.to_artifact()["meta"]
    assert "no full state" in meta["note"] or "outputs and their delays" in meta["note"]
