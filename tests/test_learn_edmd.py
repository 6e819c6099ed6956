"""EDMD with inputs (host.learn.edmd): exact lifts, the real arm, seeds, bad input, PyKoopman, artifacts."""

from __future__ import annotations

import importlib.util
import json
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from host.learn.baselines import ARX
from host.learn.datasets import Dataset, Trial, load_dataset, SOFT_ARM_MAT
from host.learn.edmd import EDMDModel, fit_edmd, poly_exponents
from host.learn.errors import DataError, NotPersistentlyExcitingError
from host.learn.evaluate import evaluate
from host.learn.model import load_artifact, save_artifact
from host.learn.snapshots import snapshot_pairs

ARM = SOFT_ARM_MAT


@pytest.fixture(scope="module")
def arm():
    return load_dataset(ARM)


# -- a system with an exact finite Koopman lift -------------------------------------------------------
# x1+ = a x1,  x2+ = b x2 + c x1^2 + u.  span{1, x1, x2, x1^2} is invariant with the input entering
# linearly: (x1^2)+ = a^2 x1^2. (An input on x1 would not do: (x1+)^2 = a^2 x1^2 + 2 a x1 u + u^2 is
# bilinear in the input, which no lifted linear model reproduces.)
A1, B2, C12 = 0.9, 0.7, 0.5


def quadratic_trial(rng, N, name, split):
    u = rng.uniform(-1, 1, (N, 1))
    x = np.empty((N, 2))
    x[0] = rng.uniform(-2, 2, 2)
    for k in range(N - 1):
        x[k + 1] = [A1 * x[k, 0], B2 * x[k, 1] + C12 * x[k, 0] ** 2 + u[k, 0]]
    return Trial(t=np.arange(N) * 0.05, u=u, y=x.copy(), x=x, name=name, split=split)


def quadratic_dataset(n_train=20, N=60, seed=0):
    rng = np.random.default_rng(seed)
    trials = [quadratic_trial(rng, N, f"q{i}", "train") for i in range(n_train)]
    trials += [quadratic_trial(rng, N, f"v{i}", "val") for i in range(2)]
    return Dataset(trials=trials, dt=0.05, robot="quadratic", input_names=["u"], output_names=["x1", "x2"]).validate()


def test_exact_finite_koopman_lift_is_recovered():
    ds = quadratic_dataset()
    model = fit_edmd(ds, observables="poly", degree=2, ridge=0.0)
    assert model.meta["state_source"] == "full" and model.meta["lifted_dim"] == 6  # [x1, x2, 1, x1^2, x1x2, x2^2]
    assert model.lti.n == 5 and model.n_past == 0
    # the invariant block's eigenvalues a, b, a^2 are those of the lifted A
    ev = np.linalg.eigvals(model.lti.A)
    for lam in (A1, B2, A1 ** 2):
        assert np.min(np.abs(ev - lam)) < 1e-9
    # open-loop predictions over 50 steps from every start of both validation trials
    worst = 0.0
    for tr in ds.val:
        for k in range(0, len(tr.t) - 51):
            x0 = model.estimate_state(tr.y[k:k + 1], tr.u[k:k + 1], tr.x[k])
            yhat = model.predict(x0, tr.u[k:k + 51])
            worst = max(worst, float(np.max(np.abs(yhat - tr.y[k + 1:k + 51]))))
    assert worst < 1e-8, worst


def test_delay_observables_are_arx_of_the_same_order(arm):
    # z = [y[k], y[k-1], y[k-2], u[k-1], u[k-2]] plus the constant, with u[k] through B: exactly the
    # regressor of ARX(3, 3) with its intercept, so the two least-squares fits give the same predictor.
    small = arm.subset(arm.train[:4] + arm.val[:1])
    model = fit_edmd(small, observables="delay", n_delays=2, ridge=0.0)
    arx = ARX(3, 3, ridge=0.0).fit(small)
    tr = small.val[0]
    worst = 0.0
    for k in range(2, len(tr.t) - 13, 7):
        yh = model.predict(model.estimate_state(tr.y[k - 2:k + 1], tr.u[k - 2:k + 1]), tr.u[k:k + 13])
        ya = arx.predict(arx.estimate_state(tr.y[k - 2:k + 1], tr.u[k - 2:k + 1]), tr.u[k:k + 13])
        worst = max(worst, float(np.max(np.abs(yh - ya))))
    assert worst < 1e-8, worst  # cm; measured about 1e-12


# -- the real arm, default options --------------------------------------------------------------------
# Measured (13 train / 4 val trials, stride 1, RMSE in cm at 1 / 5 / 10 / 12 steps = 1 s):
#   poly (default)  0.0542 / 0.112 / 0.151 / 0.167      lifted_dim 91, spectral radius 0.9924
#   rbf             0.0563 / 0.128 / 0.184 / 0.206      lifted_dim 43, spectral radius 0.9982
#   delay           0.0564 / 0.129 / 0.185 / 0.205      lifted_dim 13, spectral radius 0.9685
#   persistence     0.0828 / 0.331 / 0.629 / 0.746;     ARX(2,2) 0.0572 / 0.141 / 0.205 / 0.227
@pytest.mark.parametrize("observables", ["poly", "rbf", "delay"])
def test_each_observable_kind_fits_the_arm_and_beats_persistence(arm, observables):
    model = fit_edmd(arm, observables=observables)
    assert model.meta["state_source"] == "delay" and model.n_past == 2
    assert model.lti.is_stable()
    rep = evaluate(model, arm, horizons=[1, 10], stride=3)
    h1, h10 = rep["horizons"]
    assert h1["rmse"] < 0.75 * h1["persistence_rmse"]
    assert h10["rmse"] < 0.35 * h10["persistence_rmse"]
    if observables == "poly":  # the default lift also beats ARX(2,2) at 10 steps (0.151 vs 0.205)
        assert h10["rmse"] < 0.85 * h10["arx_rmse"]


# -- RBF centres ----------------------------------------------------------------------------------------

@pytest.mark.parametrize("centres", ["kmeans", "random"])
def test_rbf_centres_are_deterministic_under_a_seed(centres):
    ds = quadratic_dataset(n_train=10)
    a = fit_edmd(ds, observables="rbf", n_rbf=12, centres=centres, seed=3)
    b = fit_edmd(ds, observables="rbf", n_rbf=12, centres=centres, seed=3)
    c = fit_edmd(ds, observables="rbf", n_rbf=12, centres=centres, seed=4)
    np.testing.assert_array_equal(a.lift.centres, b.lift.centres)
    np.testing.assert_array_equal(a.lti.A, b.lti.A)
    assert a.lift.centres.shape == (12, 2)
    assert not np.allclose(a.lift.centres, c.lift.centres)
    if centres == "random":  # a subset of the normalised training snapshots
        Z = snapshot_pairs(ds.train, "full")[0]
        Zs = (Z - a.lift.z_mean) / a.lift.z_std
        for cen in a.lift.centres:
            assert np.min(np.linalg.norm(Zs - cen, axis=1)) == 0.0


# -- bad input --------------------------------------------------------------------------------------------

def test_unknown_observables_and_bad_degree_are_refused():
    ds = quadratic_dataset(n_train=3)
    with pytest.raises(DataError, match=r"unknown observables 'fourier': use one of poly, rbf, delay"):
        fit_edmd(ds, observables="fourier")
    for bad in (0, -2, 1.5):
        with pytest.raises(DataError, match=rf"integer degree >= 1 \(got {bad}\)"):
            fit_edmd(ds, observables="poly", degree=bad)
    with pytest.raises(DataError, match=r"n_rbf >= 1"):
        fit_edmd(ds, observables="rbf", n_rbf=0)
    with pytest.raises(DataError, match=r"rbf_width must be a positive number"):
        fit_edmd(ds, observables="rbf", rbf_width=-1.0)
    with pytest.raises(DataError, match=r"ridge must be a number >= 0"):
        fit_edmd(ds, ridge=-1e-3)
    with pytest.raises(DataError, match=r"n_delays must be an integer >= 0"):
        fit_edmd(ds, n_delays=-1)


def test_nan_in_data_names_the_trial_and_field():
    ds = quadratic_dataset(n_train=3)
    ds.trials[1].u[5, 0] = np.nan
    with pytest.raises(DataError, match=r"trial 1 \(q1, train\): 'u' has 1 non-finite values \(first at sample 5\)"):
        fit_edmd(ds)
    ds = quadratic_dataset(n_train=3)
    ds.trials[2].x[9, 1] = np.inf
    with pytest.raises(DataError, match=r"trial 2 \(q2, train\): 'x' has 1 non-finite"):
        fit_edmd(ds)


def test_too_few_samples_for_the_lift_are_refused_with_the_numbers():
    ds = quadratic_dataset(n_train=1, N=20)  # 19 pairs; degree 5 in 2 variables lifts to 21 observables
    with pytest.raises(DataError, match=r"poly degree 5 .* 21 observables; .* 22 unknowns .* only 19 snapshot pairs: "
                                        r"lower degree / n_rbf / n_delays, or add training data"):
        fit_edmd(ds, observables="poly", degree=5)
    assert fit_edmd(ds, observables="poly", degree=3).meta["lifted_dim"] == 10


def test_inputs_that_do_not_excite_are_refused():
    ds = quadratic_dataset(n_train=3)
    for tr in ds.trials:
        tr.u[:] = 0.3
    with pytest.raises(NotPersistentlyExcitingError, match=r"input u is constant \(0.3\)"):
        fit_edmd(ds)
    # u[k] = -0.4 x2[k]: state feedback, so the input is a linear function of the lifted state
    rng = np.random.default_rng(5)
    trials = []
    for i in range(4):
        x = np.empty((80, 2))
        u = np.empty((80, 1))
        x[0] = rng.uniform(-2, 2, 2)
        for k in range(80):
            u[k] = -0.4 * x[k, 1]
            if k < 79:
                x[k + 1] = [A1 * x[k, 0], B2 * x[k, 1] + C12 * x[k, 0] ** 2 + u[k, 0]]
        trials.append(Trial(t=np.arange(80) * 0.05, u=u, y=x.copy(), x=x, name=f"fb{i}"))
    ds = Dataset(trials=trials, dt=0.05, input_names=["u"]).validate()
    with pytest.raises(NotPersistentlyExcitingError, match=r"input u is \(almost\) a linear function of the lifted state"):
        fit_edmd(ds, observables="poly", degree=2)


# -- PyKoopman as the oracle --------------------------------------------------------------------------------
# PyKoopman 1.2.1's package __init__ imports its neural-network regressor (torch, lightning) and HAVOK
# (optht); it is installed without those (pip install --no-deps), and only the modules EDMDc and the
# observables live in are loaded, which need numpy, scipy and scikit-learn. Its Polynomial reads
# `n_input_features_`, which scikit-learn >= 1.2 calls `n_features_in_`: set by hand after fit.

def _pykoopman():
    spec = importlib.util.find_spec("pykoopman")
    if spec is None:
        pytest.skip("pykoopman (test-only oracle, pip install --no-deps pykoopman==1.2.1) is not installed")
    root = Path(spec.origin).parent
    saved = {k: v for k, v in sys.modules.items() if k == "pykoopman" or k.startswith("pykoopman.")}
    try:
        for name, sub in (("pykoopman", ""), ("pykoopman.regression", "regression"),
                          ("pykoopman.observables", "observables")):
            mod = types.ModuleType(name)
            mod.__path__ = [str(root / sub)]
            sys.modules[name] = mod
        from pykoopman.observables._polynomial import Polynomial
        from pykoopman.observables._radial_basis_functions import RadialBasisFunction
        from pykoopman.regression._edmdc import EDMDc
    finally:
        for k in [k for k in sys.modules if k == "pykoopman" or k.startswith("pykoopman.")]:
            del sys.modules[k]
        sys.modules.update(saved)
    return Polynomial, RadialBasisFunction, EDMDc


# Tolerances per case, with the measured differences. PyKoopman's EDMDc solves the normal equations,
# [A B] = (W V^T) pinv(V V^T) (no SVD truncation of its own; pinv's default cut-off 1e-15), so its error
# grows with cond(V V^T): about 1e3 for the lift of y[k] alone (n_delays=0), 7.5e9 for the default
# delay vector (y[k], y[k-1] and y[k-2] are nearly collinear). We solve the same least squares by SVD
# (ridge 0), and agree with numpy's lstsq on PyKoopman's own lifted data to 1e-9 in every case.
ORACLE_CASES = [
    # observables, options, tol on A_f / B_f (abs), tol on 12-step predictions (cm)
    ("poly", {"degree": 2, "n_delays": 0}, 1e-10, 1e-10),        # measured 4.5e-14 / 5.8e-13
    ("poly", {"degree": 2}, 1e-5, 1e-4),                         # measured 8.7e-7 (max |A| 10) / 2.3e-5
    ("rbf", {"n_rbf": 15, "rbf_kind": "thinplate"}, 1e-6, 1e-7),  # measured 3.3e-8 / 3.4e-9
    ("rbf", {"n_rbf": 15, "rbf_kind": "gauss"}, 1e-8, 1e-7),      # measured 8.9e-10 / 3.3e-9
]


@pytest.mark.parametrize("observables,kw,tol_ab,tol_y", ORACLE_CASES)
def test_lifted_model_matches_pykoopman_edmdc(arm, observables, kw, tol_ab, tol_y):
    Polynomial, RadialBasisFunction, EDMDc = _pykoopman()
    ds = arm.subset(arm.train + arm.val[1:2])
    model = fit_edmd(ds, observables=observables, ridge=0.0, **kw)  # ridge 0: PyKoopman's EDMDc has none
    lift, nz, d = model.lift, model.lift.nz, model.n_delays
    Z, Zn, U, _, _ = snapshot_pairs(ds.train, "delay", d)
    Zs, Zsn = (Z - lift.z_mean) / lift.z_std, (Zn - lift.z_mean) / lift.z_std  # our normalisation, made explicit
    if observables == "poly":
        # PyKoopman: [1, zs, monomials] (scikit-learn order); ours: [zs, 1, the same monomials]
        obs = Polynomial(degree=2).fit(Zs)
        obs.n_input_features_ = obs.n_features_in_
        Ppk, Ppk_n = obs.transform(Zs), obs.transform(Zsn)
        perm = [nz] + list(range(nz)) + list(range(nz + 1, lift.n_psi))
        np.testing.assert_array_equal(obs.powers_, poly_exponents(nz, 2)[perm])
    else:
        # PyKoopman: [zs, rbf] with our centres (as columns); its gauss is exp(-kernel_width^2 r^2), so
        # kernel_width = 1 / our width; it has no constant observable, so one is appended: [zs, rbf, 1]
        obs = RadialBasisFunction(kw["rbf_kind"], n_centers=15, centers=lift.centres.T.copy(),
                                  kernel_width=1.0 / lift.rbf_width, include_state=True).fit(Zs)
        with np.errstate(divide="ignore", invalid="ignore"):  # its thin plate at r = 0
            Ppk = np.hstack([obs.transform(Zs), np.ones((len(Zs), 1))])
            Ppk_n = np.hstack([obs.transform(Zsn), np.ones((len(Zs), 1))])
        perm = list(range(nz)) + list(range(nz + 1, lift.n_psi)) + [nz]
    # the same observables, value for value
    np.testing.assert_allclose(lift(Z)[:, perm], Ppk, rtol=1e-12, atol=1e-12)
    # the same lifted operators (PyKoopman fits the constant's row too: it comes out as [0 .. 1 .. 0])
    reg = EDMDc().fit(Ppk, y=Ppk_n, u=U)
    Af, Bf, Cf = model.lifted_matrices()
    Af, Bf, Cf = Af[np.ix_(perm, perm)], Bf[perm], Cf[:, perm]
    assert np.max(np.abs(Af - reg.state_matrix_)) < tol_ab
    assert np.max(np.abs(Bf - reg.control_matrix_)) < tol_ab
    M = np.linalg.lstsq(np.hstack([Ppk, U]), Ppk_n, rcond=None)[0].T  # the same problem by SVD
    assert np.max(np.abs(np.hstack([Af, Bf]) - M)) < 1e-9 * max(1.0, np.max(np.abs(M)))
    # and the same predictions over 12 steps (1 s) on a validation trial
    tr, worst = ds.val[0], 0.0
    for k in range(d, len(tr.t) - 13, 10):
        z0 = model.snapshot(tr.y[k - d:k + 1], tr.u[k - d:k + 1])
        psi = lift(z0)[perm]
        ypk = []
        for j in range(12):
            psi = reg.state_matrix_ @ psi + reg.control_matrix_ @ tr.u[k + j]
            ypk.append(Cf @ psi)
        ours = model.predict(model.estimate_state(tr.y[k - d:k + 1], tr.u[k - d:k + 1]), tr.u[k:k + 13])
        worst = max(worst, float(np.max(np.abs(ours - np.asarray(ypk)))))
    assert worst < tol_y, worst


# -- artifacts -------------------------------------------------------------------------------------------

@pytest.mark.parametrize("observables", ["poly", "rbf", "delay"])
def test_artifact_round_trip(tmp_path, arm, observables):
    ds = arm.subset(arm.train[:3] + arm.val[:1])
    model = fit_edmd(ds, observables=observables, n_rbf=10)
    art = model.to_artifact()
    meta = art["meta"]
    assert meta["method"] == "edmd" and meta["observables"] == observables and meta["state_source"] == "delay"
    assert meta["lifted_dim"] == {"poly": 91, "rbf": 23, "delay": 13}[observables] == meta["n"] + 1
    assert "outputs and their delays" in meta["note"]
    expect = {"A", "B", "C", "D", "u_ref", "y_ref", "z_mean", "z_std", "psi_offset"}
    expect |= {"poly": {"exponents"}, "rbf": {"centres", "rbf_width"}, "delay": set()}[observables]
    assert set(art["arrays"]) == expect
    back = load_artifact(save_artifact(art, tmp_path / f"edmd_{observables}.npz"))
    assert set(back["arrays"]) == expect
    for k, v in art["arrays"].items():
        np.testing.assert_array_equal(back["arrays"][k], v)
    assert back["meta"] == json.loads(json.dumps(meta, default=float))
    # the rebuilt model predicts the same
    again = EDMDModel.from_artifact(back)
    tr = ds.val[0]
    x0 = model.estimate_state(tr.y[10:13], tr.u[10:13])
    np.testing.assert_array_equal(again.estimate_state(tr.y[10:13], tr.u[10:13]), x0)
    np.testing.assert_array_equal(again.predict(x0, tr.u[12:25]), model.predict(x0, tr.u[12:25]))
