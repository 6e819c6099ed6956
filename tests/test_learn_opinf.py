"""Operator inference (host.learn.opinf) and Lagrangian operator inference (host.learn.lopinf).

Oracle: the ``opinf`` package (test-only dependency, pinned opinf==0.6.0).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from host.learn.datasets import Dataset, Trial, load_dataset, SOFT_ARM_MAT
from host.learn.errors import DataError, NotPersistentlyExcitingError
from host.learn.evaluate import evaluate
from host.learn.lopinf import LagrangianModel, fit_lopinf
from host.learn.model import load_artifact, save_artifact
from host.learn.opinf import fit_opinf
from host.learn.snapshots import snapshot_pairs

ARM = SOFT_ARM_MAT


# -- data ---------------------------------------------------------------------------------------

def random_lti(n=6, m=2, p=3, rho=0.9, seed=0):
    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    lam = rho * rng.uniform(0.3, 1.0, n) * np.sign(rng.standard_normal(n))
    T = rng.standard_normal((n, n)) + 3 * np.eye(n)
    A = T @ (Q @ np.diag(lam) @ Q.T) @ np.linalg.inv(T)
    A *= rho / max(abs(np.linalg.eigvals(A)))
    return A, rng.standard_normal((n, m)), rng.standard_normal((p, n))


def lti_dataset(A, B, C, n_trials=4, N=400, seed=1, noise=0.0, dt=0.05):
    rng = np.random.default_rng(seed)
    n, m = B.shape
    trials = []
    for i in range(n_trials):
        u = rng.uniform(-1, 1, (N, m))
        x = np.empty((N, n))
        x[0] = rng.standard_normal(n)
        for k in range(N - 1):
            x[k + 1] = A @ x[k] + B @ u[k]
        y = x @ C.T
        xs = x + noise * rng.standard_normal(x.shape)
        trials.append(Trial(t=np.arange(N) * dt, u=u, y=y, x=xs, name=f"lti{i}",
                            split="val" if i == n_trials - 1 else "train"))
    return Dataset(trials=trials, dt=dt, robot="test_lti")


def chain_operators(nm=4, k=20.0, c=0.3):
    """Unit masses in a chain fixed to a wall: SPD stiffness, PSD (here PD) damping, 2 forces."""
    K = np.zeros((nm, nm))
    for i in range(nm):                      # spring i joins mass i-1 (or the wall) and mass i
        K[i, i] += k
        if i > 0:
            K[i - 1, i - 1] += k
            K[i - 1, i] -= k
            K[i, i - 1] -= k
    D = c * K / k + 0.05 * np.eye(nm)
    B = np.zeros((nm, 2))
    B[-1, 0] = 1.0
    B[1, 1] = 1.0
    return K, D, B


def simulate_chain(K, D, B, dt, N, rng, sub=20):
    """Fine RK4 (sub steps per sample), inputs held (ZOH) over each sample; x = [q; q']."""
    nm = K.shape[0]

    def f(x, u):
        return np.concatenate([x[nm:], -K @ x[:nm] - D @ x[nm:] + B @ u])

    u = rng.uniform(-1, 1, (N, B.shape[1]))
    x = np.zeros((N, 2 * nm))
    xc = np.zeros(2 * nm)
    h = dt / sub
    for kk in range(N):
        x[kk] = xc
        for _ in range(sub):
            k1 = f(xc, u[kk])
            k2 = f(xc + h / 2 * k1, u[kk])
            k3 = f(xc + h / 2 * k2, u[kk])
            k4 = f(xc + h * k3, u[kk])
            xc = xc + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return u, x


@pytest.fixture(scope="module")
def chain_ds():
    K, D, B = chain_operators()
    nm = K.shape[0]
    dt, rng = 0.01, np.random.default_rng(3)
    trials = []
    for i in range(4):
        u, x = simulate_chain(K, D, B, dt, 1500, rng)
        trials.append(Trial(t=np.arange(1500) * dt, u=u, y=x[:, :nm].copy(), x=x, name=f"chain{i}",
                            split="val" if i == 3 else "train"))
    ds = Dataset(trials=trials, dt=dt, robot="mass_spring_chain",
                 state_names=[f"q{j}" for j in range(nm)] + [f"qd{j}" for j in range(nm)])
    return ds, (K, D, B)


@pytest.fixture(scope="module")
def arm():
    return load_dataset(ARM)


def assert_structure(model: LagrangianModel):
    K, Dd = model.K, model.D_damp
    assert np.array_equal(K, K.T) and np.array_equal(Dd, Dd.T)
    assert np.linalg.eigvalsh(K).min() > 0
    assert np.linalg.eigvalsh(Dd).min() >= 0


# -- (a) exact recovery of a known LTI ------------------------------------------------------------

def test_opinf_recovers_known_lti_exactly():
    A, B, C = random_lti()
    ds = lti_dataset(A, B, C)
    model = fit_opinf(ds, r=6, ridge=0.0)
    assert model.meta["state_source"] == "full" and model.lti.n == 6
    # eigenvalues (similarity invariant) to 1e-8
    ev_true = np.sort_complex(np.linalg.eigvals(A))
    ev = np.sort_complex(np.linalg.eigvals(model.lti.A))
    assert np.max(np.abs(ev - ev_true)) < 1e-8
    # transfer (Markov parameters C A^i B) likewise
    assert np.allclose(model.lti.markov(10)[1:], np.array([C @ np.linalg.matrix_power(A, i) @ B for i in range(9)]),
                       atol=1e-8, rtol=0)
    # 50-step open-loop prediction from a validation state
    tr = ds.val[0]
    k = 100
    x0 = model.estimate_state(tr.y[k:k + 1], tr.u[k:k + 1], tr.x[k])
    yhat = model.predict(x0, tr.u[k:k + 51])
    ytrue = tr.y[k + 1:k + 51]
    assert np.max(np.abs(yhat - ytrue)) < 1e-8 * np.max(np.abs(ytrue))
    # the default ridge (1e-6) perturbs this only slightly
    ev_r = np.sort_complex(np.linalg.eigvals(fit_opinf(ds, r=6).lti.A))
    assert np.max(np.abs(ev_r - ev_true)) < 1e-6


def test_opinf_default_rank_and_delay_source():
    A, B, C = random_lti(n=6)
    ds = lti_dataset(A, B, C)
    m = fit_opinf(ds)                         # 99.99 % energy of a generic 6-d state: all 6
    assert m.meta["r"] == 6 and 0.9999 <= m.meta["pod_energy"] <= 1.0
    # output-only: z[k] = [y[k..k-3], u[k-1..k-3]] (18-d) is linear in (x[k-3], u[k-3..k-1]), so
    # the delay snapshots span exactly 6 + 6 = 12 dimensions and are a (non-minimal) state
    with pytest.raises(DataError, match="span only 12 dimensions"):
        fit_opinf(ds, source="delay", n_delays=3, r=13)
    md = fit_opinf(ds, source="delay", n_delays=3, r=12, ridge=0.0)
    assert md.meta["state_source"] == "delay" and md.n_past == 3 and "delays" in md.meta["note"]
    ev = np.linalg.eigvals(md.lti.A)
    ev = np.sort_complex(ev[np.argsort(-np.abs(ev))[:6]])          # the other 6 are shift modes at 0
    assert np.max(np.abs(ev - np.sort_complex(np.linalg.eigvals(A)))) < 1e-7
    res = evaluate(md, ds, horizons=[1, 10])
    for h in res["horizons"]:
        assert h["rmse"] < 1e-7


# -- (b) LOpInf on a damped mass-spring chain -----------------------------------------------------

def test_lopinf_recovers_mass_spring_chain(chain_ds):
    ds, (K, D, B) = chain_ds
    nm = K.shape[0]
    model = fit_lopinf(ds, r=nm)
    assert_structure(model)
    assert model.meta["state_source"] == "full" and "state_names" in model.meta["position_source"]
    assert not model.meta["constraints_active"]          # the true operators are inside the cones
    Ac = np.block([[np.zeros((nm, nm)), np.eye(nm)], [-K, -D]])
    ev_true = np.sort_complex(np.linalg.eigvals(Ac))
    ev = np.sort_complex(model.continuous_eigenvalues())
    # central differences are O(dt^2): measured 3e-4 relative at dt = 0.01 s (omega dt <= 0.084)
    assert np.max(np.abs(ev - ev_true) / np.abs(ev_true)) < 2e-3
    # the reduced operators equal the true ones in the (orthonormal) POD coordinates
    V = model.V_pos
    assert np.allclose(V.T @ K @ V, model.K, rtol=0, atol=5e-3 * np.linalg.norm(K, 2))
    # predictions over 1 s (100 steps) from the recorded state: measured RMSE 8e-6 (signal ~0.07)
    res = evaluate(model, ds, horizons=[1, 100], stride=5)
    one_s = res["horizons"][-1]
    assert one_s["steps"] == 100 and one_s["rmse"] < 1e-3 * one_s["persistence_rmse"] + 1e-6
    # explicit positions (by name; velocities found by name) give the same fit
    m2 = fit_lopinf(ds, r=nm, positions=["q0", "q1", "q2", "q3"])
    assert np.allclose(m2.K, model.K, rtol=1e-10, atol=1e-10) and m2.meta["position_source"].startswith("state components [0, 1, 2, 3] (given")
    # discretisation is the exact ZOH of the identified continuous model
    import scipy.linalg as sla
    Acm = np.block([[np.zeros((nm, nm)), np.eye(nm)], [-model.K, -model.D_damp]])
    assert np.allclose(model.lti.A, sla.expm(Acm * ds.dt), atol=1e-12)


def test_lopinf_chain_from_outputs_only(chain_ds):
    ds, (K, D, B) = chain_ds
    nm = K.shape[0]
    model = fit_lopinf(ds, r=nm, source="delay", n_delays=0)       # y = the positions
    assert_structure(model)
    assert model.meta["state_source"] == "delay" and model.n_past == 1
    Ac = np.block([[np.zeros((nm, nm)), np.eye(nm)], [-K, -D]])
    ev = np.sort_complex(model.continuous_eigenvalues())
    ev_true = np.sort_complex(np.linalg.eigvals(Ac))
    assert np.max(np.abs(ev - ev_true) / np.abs(ev_true)) < 2e-3
    # state from the output history (model-implied velocity): measured 1 s RMSE ~1e-3 (persistence 0.07)
    res = evaluate(model, ds, horizons=[1, 100], stride=5)
    for h in res["horizons"]:
        assert h["rmse"] < 0.05 * h["persistence_rmse"]
    fd = fit_lopinf(ds, r=nm, source="delay", n_delays=0, velocity="fd")
    assert fd.n_past == 2
    for h in evaluate(fd, ds, horizons=[1, 100], stride=5)["horizons"]:
        assert h["rmse"] < 0.1 * h["persistence_rmse"]


def test_lopinf_enforces_cones_when_data_disagree():
    # a chain with a circulatory (non-symmetric) stiffness and negative damping: the symmetric
    # least-squares solution has an indefinite D_damp, so the cone constraints bind
    K, _, B = chain_operators(nm=3)
    K = K + np.array([[0, 4.0, 0], [-4.0, 0, 2.0], [0, -2.0, 0]])
    D = np.diag([-0.08, 0.1, 0.3])
    rng = np.random.default_rng(9)
    trials = []
    for i in range(3):
        u, x = simulate_chain(K, D, B, 0.01, 800, rng, sub=5)
        trials.append(Trial(t=np.arange(800) * 0.01, u=u, y=x[:, :3].copy(), x=x, name=f"nc{i}"))
    ds = Dataset(trials=trials, dt=0.01)
    m = fit_lopinf(ds, r=3, ridge=0.0)
    assert m.meta["constraints_active"] and m.meta["newton_steps"] > 0
    assert m.meta["position_source"].startswith("state components [0, 1, 2] (first half")
    assert_structure(m)
    # D_damp sits on the cone's boundary, and the result is optimal over the cones: no feasible
    # perturbation (B, c refitted) lowers the least-squares residual
    assert np.linalg.eigvalsh(m.D_damp).min() < 1e-6 * np.linalg.norm(m.D_damp, 2)
    from host.learn.lopinf import second_order_lstsq
    from host.learn.opinf import ridge_lstsq
    dt, V = 0.01, m.V_pos
    p_mean = np.vstack([tr.x[:, :3] for tr in ds.trials]).mean(axis=0)
    Q = np.vstack([(tr.x[1:-1, :3] - p_mean) @ V for tr in ds.trials])
    Qd = np.vstack([(tr.x[2:, :3] - tr.x[:-2, :3]) @ V / (2 * dt) for tr in ds.trials])
    Qdd = np.vstack([(tr.x[2:, :3] - 2 * tr.x[1:-1, :3] + tr.x[:-2, :3]) @ V / dt ** 2 for tr in ds.trials])
    U = np.vstack([0.5 * (tr.u[:-2] + tr.u[1:-1]) for tr in ds.trials]) - m.u_ref
    best = second_order_lstsq(Q, Qd, Qdd, U, 0.0)
    assert np.allclose(best["K"], m.K) and np.allclose(best["D"], m.D_damp, atol=1e-9)

    def cost(Kc, Dc):
        T = Qdd + Q @ Kc + Qd @ Dc
        W = ridge_lstsq(np.hstack([U, np.ones((len(U), 1))]), T, 0.0)
        return np.sum((T - np.hstack([U, np.ones((len(U), 1))]) @ W) ** 2)

    f0 = cost(best["K"], best["D"])
    prng = np.random.default_rng(0)
    for _ in range(20):
        S1, S2 = prng.standard_normal((2, 3, 3)) * 1e-3
        w, E = np.linalg.eigh(best["D"] + S2 + S2.T)
        Dp = (E * np.maximum(w, 0)) @ E.T
        assert cost(best["K"] + S1 + S1.T, Dp) >= f0 * (1 - 1e-12)


# -- (c) structure on the real arm ----------------------------------------------------------------

@pytest.mark.parametrize("d", [0, 1, 2, 3])
def test_lopinf_structure_on_real_arm(arm, d):
    m = fit_lopinf(arm, n_delays=d)
    assert_structure(m)
    assert m.meta["state_source"] == "delay" and "outputs" in m.meta["position_source"]
    assert m.lti.is_stable()
    art = m.to_artifact()
    assert art["meta"]["state_source"] == "delay"
    for name in ("K", "D_damp", "B_cont", "V", "z_ref"):
        assert name in art["arrays"]


# -- (d) bad input ------------------------------------------------------------------------------

def _small_lti_ds(**kw):
    A, B, C = random_lti()
    return lti_dataset(A, B, C, **kw)


def test_nan_sample_names_trial_and_field():
    ds = _small_lti_ds()
    ds.trials[1].u[17, 1] = np.nan
    for fit in (fit_opinf, fit_lopinf):
        with pytest.raises(DataError, match=r"lti1.*'u'.*non-finite.*sample 17"):
            fit(ds)


def test_rank_too_large_is_refused():
    ds = _small_lti_ds()
    with pytest.raises(DataError, match="exceeds the dimension of the state"):
        fit_opinf(ds, r=7)
    with pytest.raises(DataError, match="exceeds the dimension"):
        fit_lopinf(ds, r=4)                       # 3 positions
    # more modes than snapshots
    tiny = _small_lti_ds(n_trials=2, N=5)         # 4 training pairs
    with pytest.raises(DataError, match="number of state snapshots"):
        fit_opinf(tiny, r=5)
    # more modes than the data span: states confined to a 3-d subspace
    ds3 = _small_lti_ds()
    P = np.linalg.qr(np.random.default_rng(0).standard_normal((6, 3)))[0]
    for tr in ds3.trials:
        tr.x = tr.x @ P @ P.T
    with pytest.raises(DataError, match="span only 3 dimensions"):
        fit_opinf(ds3, r=5)
    assert fit_opinf(ds3).meta["r"] == 3           # the default caps at what the data support


def test_too_few_samples_for_delays():
    ds = _small_lti_ds()
    short = ds.subset(ds.trials[:1] + [Trial(t=np.arange(3) * 0.05, u=np.zeros((3, 2)), y=np.zeros((3, 3)),
                                             x=None, name="stub", split="train")] + ds.trials[3:])
    for tr in short.trials:
        tr.x = None
    with pytest.raises(DataError, match="trial stub: 3 samples is too few for 2 delays"):
        fit_opinf(short)
    with pytest.raises(DataError, match="trial stub: 3 samples is too few for 2 delays"):
        fit_lopinf(short)


def test_mismatched_lengths():
    ds = _small_lti_ds()
    ds.trials[0].y = ds.trials[0].y[:-3]
    for fit in (fit_opinf, fit_lopinf):
        with pytest.raises(DataError, match=r"lti0.*'y' has 397 samples but 't' has 400"):
            fit(ds)


def test_not_persistently_exciting():
    ds = _small_lti_ds()
    for tr in ds.trials:
        tr.u[:, 1] = 0.5                          # channel 1 never moves
    for fit in (fit_opinf, fit_lopinf):
        with pytest.raises(NotPersistentlyExcitingError, match="input channel 1.*constant"):
            fit(ds)
    # input = a state feedback: [x, u] is rank deficient
    A, B, C = random_lti()
    F = np.random.default_rng(2).standard_normal((2, 6)) * 0.1
    rng = np.random.default_rng(4)
    trials = []
    for i in range(3):
        x = np.empty((200, 6)); u = np.empty((200, 2))
        x[0] = rng.standard_normal(6)
        for k in range(200):
            u[k] = F @ x[k]
            if k < 199:
                x[k + 1] = A @ x[k] + B @ u[k]
        trials.append(Trial(t=np.arange(200) * 0.05, u=u, y=x @ C.T, x=x, name=f"fb{i}"))
    with pytest.raises(NotPersistentlyExcitingError, match="rank"):
        fit_opinf(Dataset(trials=trials, dt=0.05), r=6)


# -- (e) oracle: the opinf package ----------------------------------------------------------------

def _opinf_oracle(ds, source, d, r, ridge):
    opinf = pytest.importorskip("opinf")
    Z, Zn, U, _, _ = snapshot_pairs(ds.train, source, d)
    zbar, ubar = Z.mean(axis=0), U.mean(axis=0)
    basis = opinf.basis.PODBasis(num_vectors=r).fit((Z - zbar).T)
    rom = opinf.models.DiscreteModel("cAB", solver=opinf.lstsq.L2Solver(regularizer=math.sqrt(ridge)))
    rom.fit(basis.compress((Z - zbar).T), basis.compress((Zn - zbar).T), (U - ubar).T)
    return basis, rom, zbar, ubar


@pytest.mark.parametrize("case", ["noisy_truncated_full", "real_arm_delay"])
def test_opinf_matches_opinf_package(case, request):
    if case == "noisy_truncated_full":
        A, B, C = random_lti(n=12, m=3, p=2, seed=7)
        ds = lti_dataset(A, B, C, noise=0.05, N=600, seed=8)
        source, d, r, ridge = "full", 0, 7, 1e-2
    else:
        ds = request.getfixturevalue("arm")
        source, d, r, ridge = "delay", 2, None, 1e-6
    model = fit_opinf(ds, r=r, source=source, n_delays=d, ridge=ridge)
    r = model.lti.n
    basis, rom, zbar, ubar = _opinf_oracle(ds, source, d, r, ridge)
    Vop = basis.entries
    # same basis up to the sign of each vector
    S = np.diag(np.sign(np.diag(model.V.T @ Vop)))
    assert np.allclose(model.V @ S, Vop, atol=1e-8)
    # same operators (in the same signed coordinates) to 1e-8 relative
    A_op, B_op, c_op = rom.operators[1].entries, rom.operators[2].entries, rom.operators[0].entries
    tol = 1e-8
    assert np.linalg.norm(S @ model.lti.A @ S - A_op) <= tol * np.linalg.norm(A_op)
    assert np.linalg.norm(S @ model.lti.B - B_op) <= tol * np.linalg.norm(B_op)
    # the folded constant: z_ref = zbar + V x_e with (I - A) x_e = c
    x_e = model.V.T @ (model.z_ref - zbar)
    c = (np.eye(r) - model.lti.A) @ x_e
    assert np.linalg.norm(S @ c - c_op) <= tol * max(np.linalg.norm(c_op), 1e-12) + 1e-12
    assert np.allclose(model.u_ref, ubar)
    # same 50-step predictions of the snapshot (lifted back to full dimension)
    tr = ds.val[0]
    Zv, Uv = snapshot_pairs([tr], source, d)[0], snapshot_pairs([tr], source, d)[2]
    z0, useq = Zv[10], Uv[10:60]
    x_op = rom.predict(basis.compress(z0 - zbar), 51, (useq - ubar).T)     # (r, 51)
    z_op = zbar[:, None] + Vop @ x_op
    x = model.V.T @ (z0 - model.z_ref)
    z_mine = [model.z_ref + model.V @ x]
    for j in range(50):
        x = model.lti.A @ x + model.lti.B @ (useq[j] - model.u_ref)
        z_mine.append(model.z_ref + model.V @ x)
    z_mine = np.array(z_mine).T
    assert np.max(np.abs(z_mine - z_op)) <= tol * np.max(np.abs(z_op))


# -- (f) default options on the real arm ----------------------------------------------------------

def test_opinf_default_on_real_arm_beats_persistence(arm):
    m = fit_opinf(arm)
    assert m.meta["state_source"] == "delay" and m.meta["n_delays"] == 2
    res = evaluate(m, arm)
    h = {e["steps"]: e for e in res["horizons"]}
    # measured: RMSE 0.067 / 0.140 / 0.194 / 0.215 cm at 1 / 5 / 10 / 12 steps (r = 6 of 12);
    # persistence 0.083 / 0.331 / 0.629 / 0.746; ARX(2,2) 0.057 / 0.141 / 0.205 / 0.227
    assert h[1]["rmse"] < h[1]["persistence_rmse"]
    assert h[10]["rmse"] < h[10]["persistence_rmse"]
    assert h[10]["rmse"] < 0.5 * h[10]["persistence_rmse"]


def test_lopinf_default_on_real_arm_beats_persistence(arm):
    m = fit_lopinf(arm)
    assert_structure(m)
    res = evaluate(m, arm)
    h = {e["steps"]: e for e in res["horizons"]}
    # measured: RMSE 0.065 / 0.193 / 0.308 / 0.344 cm at 1 / 5 / 10 / 12 steps (r = 4, 8 states);
    # persistence 0.083 / 0.331 / 0.629 / 0.745
    assert h[1]["rmse"] < h[1]["persistence_rmse"]
    assert h[10]["rmse"] < h[10]["persistence_rmse"]


def test_artifacts_round_trip(arm, tmp_path):
    for fit in (fit_opinf, fit_lopinf):
        m = fit(arm)
        art = m.to_artifact()
        assert art["meta"]["state_source"] == "delay" and art["meta"]["method"] == fit.__name__[4:]
        p = save_artifact(art, tmp_path / f"{fit.__name__}.npz")
        back = load_artifact(p)
        assert back["meta"]["state_source"] == "delay"
        assert np.array_equal(back["arrays"]["A"], m.lti.A)
