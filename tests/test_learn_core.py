"""Learning-stack core: datasets, the LTI model, baselines and the evaluation."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io as sio

from host.loop.babble import Babble
from host.learn.baselines import ARX, Persistence
from host.learn.datasets import Dataset, Trial, load_dataset, save_dataset, SOFT_ARM_MAT
from host.learn.errors import DataError, ModelError
from host.learn.evaluate import default_horizons, evaluate
from host.learn.lti import DiscreteLTI
from host.learn.model import LinearModel, load_artifact, save_artifact

ARM = SOFT_ARM_MAT


def random_lti(n=4, m=2, p=2, seed=0, rho=0.9):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= rho / max(abs(np.linalg.eigvals(A)))
    return DiscreteLTI(A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), np.zeros((p, m)), 0.1)


def lti_dataset(sys, N=400, trials=3, seed=1):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(trials):
        u = rng.standard_normal((N, sys.m))
        x, y = sys.simulate(np.zeros(sys.n), u)
        out.append(Trial(t=np.arange(N) * sys.dt, u=u, y=y, x=x[:-1], name=f"t{i}",
                         split="val" if i == trials - 1 else "train"))
    return Dataset(trials=out, dt=sys.dt, robot="synthetic").validate()


def test_dataset_round_trip(tmp_path):
    ds = lti_dataset(random_lti())
    p = save_dataset(ds, tmp_path / "d.npz")
    back = load_dataset(p)
    assert [tr.name for tr in back.trials] == ["t0", "t1", "t2"]
    assert [tr.split for tr in back.trials] == ["train", "train", "val"]
    for a, b in zip(ds.trials, back.trials):
        np.testing.assert_array_equal(a.u, b.u)
        np.testing.assert_array_equal(a.x, b.x)
    assert back.dt == ds.dt and back.has_state


def test_dataset_refuses_bad_data_naming_trial_and_field(tmp_path):
    ds = lti_dataset(random_lti())
    ds.trials[1].y[7, 1] = np.nan
    with pytest.raises(DataError, match=r"trial 1 \(t1, train\): 'y' has 1 non-finite values \(first at sample 7\)"):
        ds.validate()
    ds = lti_dataset(random_lti())
    ds.trials[2].u = ds.trials[2].u[:-3]
    with pytest.raises(DataError, match=r"trial 2 .*'u' has 397 samples but 't' has 400"):
        ds.validate()
    # nothing is written for an invalid dataset
    with pytest.raises(DataError):
        save_dataset(ds, tmp_path / "bad.npz")
    assert not list(tmp_path.iterdir())


def test_real_arm_mat_file():
    ds = load_dataset(ARM)
    assert (len(ds.train), len(ds.val), ds.m, ds.p) == (13, 4, 3, 2)
    assert ds.dt == pytest.approx(0.083, abs=0.001)
    assert not ds.has_state and ds.units["y"] == "cm"
    assert [len(tr) for tr in ds.val] == [123, 2894, 725, 364]


def test_mat_file_without_fields_is_refused(tmp_path):
    f = tmp_path / "x.mat"
    sio.savemat(f, {"train": {"t": np.arange(3.0), "u": np.ones((3, 1))}, "val": {"t": np.arange(3.0)}})
    with pytest.raises(DataError, match="no field 'y'"):
        load_dataset(f)
    sio.savemat(f, {"training": np.ones(3)})
    with pytest.raises(DataError, match="no struct array 'train'"):
        load_dataset(f)


def test_lti_markov_and_state_from_history():
    sys = random_lti(seed=3)
    h = sys.markov(4)
    np.testing.assert_allclose(h[2], sys.C @ sys.A @ sys.B)
    rng = np.random.default_rng(0)
    u = rng.standard_normal((30, 2))
    x, y = sys.simulate(rng.standard_normal(4), u)
    est = sys.state_from_history(y[10:21], u[10:21])  # y[10..20], u[10..20]
    np.testing.assert_allclose(est, x[20], atol=1e-9)
    assert sys.is_stable() and sys.spectral_radius() == pytest.approx(0.9)
    with pytest.raises(ModelError, match="non-finite"):
        DiscreteLTI(np.array([[np.nan]]), [[1.0]], [[1.0]], [[0.0]], 0.1)


def test_linear_model_predicts_exactly_and_round_trips(tmp_path):
    sys = random_lti(seed=4)
    ds = lti_dataset(sys)
    model = LinearModel("truth", sys, n_past=6)
    res = evaluate(model, ds, horizons=[1, 5, 20], stride=7)
    for h in res["horizons"]:
        assert h["rmse"] < 1e-8  # the true model, state from 6 past samples
        assert h["persistence_rmse"] > 0.1
    art = model.to_artifact()
    p = save_artifact(art, tmp_path / "m.npz")
    back = load_artifact(p)
    np.testing.assert_array_equal(back["arrays"]["A"], sys.A)
    assert back["meta"]["method"] == "truth" and back["meta"]["stable"] is True
    art["arrays"]["A"] = np.full((4, 4), np.inf)
    with pytest.raises(ModelError, match="non-finite"):
        save_artifact(art, tmp_path / "bad.npz")
    assert not (tmp_path / "bad.npz").exists()


def test_arx_recovers_an_arx_system():
    rng = np.random.default_rng(5)
    trials = []
    for i in range(3):
        u = rng.standard_normal((500, 1))
        y = np.zeros((500, 1))
        for k in range(1, 499):
            y[k + 1] = 1.2 * y[k] - 0.5 * y[k - 1] + 0.3 * u[k] + 0.1 * u[k - 1] + 0.05
        trials.append(Trial(t=np.arange(500) * 0.1, u=u, y=y, name=str(i), split="val" if i == 2 else "train"))
    ds = Dataset(trials=trials, dt=0.1).validate()
    arx = ARX(2, 2).fit(ds)
    res = evaluate(arx, ds, horizons=[1, 10])
    assert all(h["arx_rmse"] < 1e-8 and h["rmse"] < 1e-8 for h in res["horizons"])
    assert Persistence().predict(np.array([1.0, 2.0]), np.zeros((4, 1))).tolist() == [[1.0, 2.0]] * 3


def test_default_horizons_and_errors():
    assert default_horizons(0.083) == [1, 5, 10, 12]
    assert default_horizons(0.01) == [1, 5, 10, 100]
    ds = lti_dataset(random_lti(), N=30)
    with pytest.raises(DataError, match="no validation trial is longer"):
        evaluate(Persistence(), ds, horizons=[50])


def test_babble_ramps_between_targets_deterministically():
    a, b = Babble(2, [0], [0.0], [100e3], seed=7), Babble(2, [0], [0.0], [100e3], seed=7)
    ts = np.arange(0, 60, 0.01)
    va = np.array([a(t) for t in ts])
    vb = np.array([b(t) for t in ts])
    np.testing.assert_array_equal(va, vb)
    assert va[:, 1].max() == 0.0  # chamber 1 is not actuated
    assert 0.0 <= va[:, 0].min() and va[:, 0].max() <= 100e3
    slope = np.abs(np.diff(va[:, 0])) / 0.01
    assert slope.max() <= 100e3 / 1.0 + 1e-6  # no ramp shorter than 1 s over the full range
