"""DeePC: Hankel / mosaic data, the fundamental lemma, persistency check, SVD reduction, and the
condensed QP against the paper's uncondensed one (OSQP both), tracking on a known LTI, bad input;
the offset-free DeePC on increments (its data, its QP against the increment form, its prediction,
no offset on a curved plant where the paper's DeePC keeps one)."""

from __future__ import annotations

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from host.learn.datasets import Dataset, Trial
from host.control.deepc import OSQP_SETTINGS, DeePC, IncrementalDeePC
from host.learn.deepc import check_persistency, deepc_data, estimate_order, hankel, incremental_data, svd_reduce
from host.learn.errors import DataError, ModelError, NotPersistentlyExcitingError
from host.learn.lti import DiscreteLTI

N_STATE, M_IN, P_OUT = 4, 1, 2
T_INI, N_HOR = 6, 10
L = T_INI + N_HOR


@pytest.fixture(scope="module")
def lti():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((N_STATE, N_STATE))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    return DiscreteLTI(A, rng.standard_normal((N_STATE, M_IN)), rng.standard_normal((P_OUT, N_STATE)),
                       np.zeros((P_OUT, M_IN)), 0.1)


def record(sys, T, seed, noise=0.0, x0_scale=0.0):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((T, sys.m))
    _, y = sys.simulate(x0_scale * rng.standard_normal(sys.n), u)
    return u, y + noise * rng.standard_normal(y.shape)


@pytest.fixture(scope="module")
def data_clean(lti):
    return deepc_data([record(lti, 300, 1)], T_INI, N_HOR, n=N_STATE)


@pytest.fixture(scope="module")
def data_noisy(lti):
    return deepc_data([record(lti, 300, 2, noise=0.02)], T_INI, N_HOR, n=N_STATE)


def stacked(u, y):
    """A length-L trajectory in the layout of [U_p; U_f; Y_p; Y_f] (time-major blocks)."""
    return np.concatenate([u.reshape(-1), y.reshape(-1)])


# ---------------------------------------------------------------------------------- (a) Hankel

def test_hankel_shape_and_entries():
    T, q, Ld = 9, 2, 4
    w = np.arange(T * q, dtype=float).reshape(T, q)
    H = hankel(w, Ld)
    assert H.shape == (q * Ld, T - Ld + 1)
    for i in range(Ld):
        for j in range(T - Ld + 1):
            np.testing.assert_array_equal(H[i * q:(i + 1) * q, j], w[i + j])
    assert hankel(np.arange(5.0), 5).shape == (5, 1)
    with pytest.raises(DataError, match="1 <= L <= T"):
        hankel(w, T + 1)


def test_mosaic_over_trials_never_crosses_a_boundary(lti):
    t1, t2 = record(lti, 40, 3), record(lti, 25, 4)
    d = deepc_data([t1, t2], 2, 3, check=False)
    Ld = 5
    assert d.trial_columns == [40 - Ld + 1, 25 - Ld + 1]
    assert d.columns == 36 + 21
    assert d.Up.shape == (2, 57) and d.Uf.shape == (3, 57) and d.Yp.shape == (4, 57) and d.Yf.shape == (6, 57)
    H = d.H
    want = np.hstack([np.vstack([hankel(t[0], Ld), hankel(t[1], Ld)]) for t in (t1, t2)])
    np.testing.assert_array_equal(H, want)
    # the windows that would cross the boundary of the concatenated signal are absent
    uc, yc = np.vstack([t1[0], t2[0]]), np.vstack([t1[1], t2[1]])
    Hc = np.vstack([hankel(uc, Ld), hankel(yc, Ld)])
    assert Hc.shape[1] == d.columns + Ld - 1
    for j in range(40 - Ld + 1, 40):
        assert np.min(np.abs(H - Hc[:, [j]]).max(axis=0)) > 1e-6
    # a Dataset and Trials give the same matrices (training split only)
    ds = Dataset([Trial(np.arange(40.0), *t1), Trial(np.arange(25.0), *t2),
                  Trial(np.arange(30.0), *record(lti, 30, 5), split="val")], dt=0.1)
    np.testing.assert_array_equal(deepc_data(ds, 2, 3, check=False).H, H)


# ------------------------------------------------------------------------- (b) fundamental lemma

@pytest.mark.parametrize("mosaic", [False, True])
def test_fundamental_lemma_every_trajectory_in_range(lti, mosaic):
    if mosaic:  # five trials, each too short to be persistently exciting alone
        trials = [record(lti, 30, 10 + i, x0_scale=1.0) for i in range(5)]
        with pytest.raises(NotPersistentlyExcitingError):
            check_persistency([trials[0][0]], L + N_STATE)
    else:
        trials = [record(lti, 200, 10)]
    d = deepc_data(trials, T_INI, N_HOR, n=N_STATE)
    H = d.H
    rng = np.random.default_rng(7)
    for _ in range(5):
        u = rng.standard_normal((L, M_IN))
        _, y = lti.simulate(rng.standard_normal(N_STATE), u)
        w = stacked(u, y)
        g, *_ = np.linalg.lstsq(H, w, rcond=None)
        assert np.linalg.norm(H @ g - w) <= 1e-10 * np.linalg.norm(w)
    # an input/output pair that is not a trajectory is not in the range
    w_bad = w + 1e-2 * rng.standard_normal(w.shape)
    g, *_ = np.linalg.lstsq(H, w_bad, rcond=None)
    assert np.linalg.norm(H @ g - w_bad) > 1e-4 * np.linalg.norm(w_bad)
    assert np.linalg.matrix_rank(H) == M_IN * L + N_STATE
    assert estimate_order(trials, L) == N_STATE


# ------------------------------------------------------------------------------- (c) PE check

def test_pe_refuses_constant_input():
    u = np.ones((300, 1))
    with pytest.raises(NotPersistentlyExcitingError, match=r"constant.*has rank 1, needs 20") as e:
        check_persistency([u], 20)
    assert "richer inputs" in str(e.value) and "lower T_ini / N" in str(e.value)
    with pytest.raises(NotPersistentlyExcitingError, match="rank 1, needs 20"):
        deepc_data([(u, np.zeros((300, 2)))], T_INI, N_HOR, n=N_STATE)


def test_pe_refuses_too_short_data_before_building(lti):
    u, y = record(lti, 30, 1)
    order = L + N_STATE  # 20: needs 20 columns, 30 samples give 11
    with pytest.raises(NotPersistentlyExcitingError, match=r"would have 11 columns but needs at least 20") as e:
        check_persistency([u], order)
    assert "T >= (m+1)*order - 1 = 39" in str(e.value) and "lower T_ini / N" in str(e.value)
    info = check_persistency([record(lti, 39, 1)[0]], order)
    assert info["rank"] == info["rank_needed"] == 20 and info["columns"] == 20
    with pytest.raises(NotPersistentlyExcitingError, match="needs at least 20"):
        deepc_data([(u, y)], T_INI, N_HOR, n=N_STATE)


def test_pe_low_rank_periodic_input():
    u = np.tile([[1.0], [-1.0], [0.5]], (100, 1))      # period 3: rank 3
    with pytest.raises(NotPersistentlyExcitingError, match="has rank 3, needs 8"):
        check_persistency(u, 8)


# -------------------------------------------------------------------------------- SVD reduction

def test_svd_reduce_keeps_range_and_reports_singular_values(lti, data_clean):
    rank = M_IN * L + N_STATE
    d = svd_reduce(data_clean, rank)
    assert d.columns == rank and d.r == rank
    s = d.singular_values
    assert s.shape == (min(data_clean.H.shape),) and np.all(np.diff(s) <= 0)
    assert s[rank - 1] > 1e-6 * s[0] and s[rank] < 1e-10 * s[0]        # the n + m L gap
    np.testing.assert_allclose(d.H, data_clean.H @ np.linalg.svd(data_clean.H)[2][:rank].T, atol=1e-9 * s[0])
    rng = np.random.default_rng(3)
    u = rng.standard_normal((L, 1))
    _, y = lti.simulate(rng.standard_normal(N_STATE), u)
    w = stacked(u, y)
    gb, *_ = np.linalg.lstsq(d.H, w, rcond=None)
    assert np.linalg.norm(d.H @ gb - w) <= 1e-10 * np.linalg.norm(w)
    rows, cols = data_clean.H.shape
    for bad in (0, min(rows, cols) + 1, 2.5):
        with pytest.raises(ModelError, match="r"):
            svd_reduce(data_clean, bad)


# --------------------------------------------------------------- (d) condensed == uncondensed

def _active(u, u_min, u_max, du, u_prev, tol=1e-7):
    u = u.reshape(-1)
    box = bool(np.any(u <= u_min + tol) or np.any(u >= u_max - tol))
    du_seq = np.diff(np.concatenate([[u_prev] if u_prev is not None else [], u]))
    rate = bool(np.any(np.abs(du_seq) >= du - tol)) if du_seq.size else False
    if u_prev is None:
        rate = bool(np.any(np.abs(np.diff(u)) >= du - tol))
    return box, rate


# The reference: the paper's uncondensed QP solved EXACTLY, independent of OSQP and of the
# condensation. OSQP cannot serve as the reference at the tolerances compared here: it stops on
# residuals eps_abs + eps_rel * scale, and on the uncondensed problem (cond(K) ~ 1e9 for clean data)
# it ends 'solved inaccurate' after max_iter at eps 1e-7, costs off by ~1e-7 relative.

def _deepc_qp(ctl, ui, yi, yr, u_prev, y_bounds=True):
    """The paper's DeePC QP in x = [g, u] (y = Y_f g, sigma_y = Y_p g - y_ini substituted):
    min 1/2 x'Px + q'x  s.t.  E x = b,  lo <= C x <= hi."""
    d, c, N, m = ctl.data, ctl.c, ctl.N, ctl.m
    Nm = N * m
    K = d.Yf.T @ ctl.Q @ d.Yf + ctl.lambda_y * d.Yp.T @ d.Yp + ctl.lambda_g * np.eye(c)
    h = d.Yf.T @ ctl.Q @ yr + ctl.lambda_y * d.Yp.T @ yi
    P = np.block([[2 * K, np.zeros((c, Nm))], [np.zeros((Nm, c)), 2 * ctl.R]])
    q = np.concatenate([-2 * h, np.zeros(Nm)])
    E = np.block([[d.Up, np.zeros((len(ui), Nm))], [d.Uf, -np.eye(Nm)]])
    b = np.concatenate([ui, np.zeros(Nm)])
    Z = np.zeros((Nm, c))
    C, lo, hi = [np.hstack([Z, np.eye(Nm)])], [ctl.u_min], [ctl.u_max]
    if ctl.du_max is not None:
        l_r, h_r = -ctl.du_max.copy(), ctl.du_max.copy()
        if u_prev is None:
            l_r[:m], h_r[:m] = -np.inf, np.inf
        else:
            l_r[:m] += np.ravel(u_prev)
            h_r[:m] += np.ravel(u_prev)
        C.append(np.hstack([Z, np.eye(Nm) - np.eye(Nm, k=-m)]))
        lo.append(l_r)
        hi.append(h_r)
    if y_bounds and ctl.has_y_bounds:
        C.append(np.hstack([d.Yf, np.zeros((len(ctl.y_min), Nm))]))
        lo.append(ctl.y_min)
        hi.append(ctl.y_max)
    return P, q, E, b, np.vstack(C), np.concatenate(lo), np.concatenate(hi)


def _eqp(P, q, E, b, C, lo, hi, W):
    """KKT solve with the rows in the working set W (+1 at hi, -1 at lo) as equalities."""
    act = np.flatnonzero(W)
    A = np.vstack([E, C[act]])
    kkt = np.block([[P, A.T], [A, np.zeros((len(A), len(A)))]])
    rhs = np.concatenate([-q, b, np.where(W[act] > 0, hi[act], lo[act])])
    sol = np.linalg.solve(kkt, rhs)
    n = len(q)
    return sol[:n], sol[n + len(E):], act, float(np.abs(kkt @ sol - rhs).max() / (1 + np.abs(rhs).max()))


def _kkt_point(P, q, E, b, C, lo, hi, W, tol):
    """(x, lam, act, residual) if the KKT solve on W is primal feasible with multipliers of the right
    sign (then x is THE optimum: P > 0, the problem is strictly convex), else None."""
    x, lam, act, res = _eqp(P, q, E, b, C, lo, hi, W)
    Cx = C @ x
    sign_tol = tol * (1 + np.abs(lam).max(initial=0.0))
    if np.any(Cx > hi + tol) or np.any(Cx < lo - tol) or np.any(lam * W[act] < -sign_tol):
        return None
    return x, lam, act, res


#: feasibility / multiplier-sign tolerance of the certificate: rounding level. The constraint values
#: are O(1) and the KKT solve is backward stable (relative residual ~1e-14, checked by the callers)
CERT_TOL = 1e-10


def exact_deepc(ctl, u_ini, y_ini, y_ref, u_prev=None, guesses=(), y_bounds=True, tol=CERT_TOL):
    """The paper's (uncondensed) DeePC QP solved exactly in float64 by OSQP-free linear algebra: the KKT
    system with the active rows as equalities. The active set is read off approximate solutions
    (``guesses``, each x = [g, u]), reduced to linearly independent rows and corrected (drop a row
    whose multiplier has the wrong sign, add the most violated one) until the KKT point is certified:
    primal feasible to ``tol``, every multiplier of the right sign. P is positive definite, so a
    certified KKT point is THE optimum, exact up to the rounding of one linear solve (residual
    returned), whatever the guess was."""
    ui, yi, yr = (np.asarray(v, float).reshape(-1) for v in (u_ini, y_ini, y_ref))
    P, q, E, b, C, lo, hi = _deepc_qp(ctl, ui, yi, yr, u_prev, y_bounds)
    out = None
    for guess in guesses:
        Cx = C @ guess
        W = np.zeros(len(lo), int)
        with np.errstate(invalid="ignore"):
            W[Cx >= hi - 1e-6 * (1 + np.abs(hi))] = 1
            W[Cx <= lo + 1e-6 * (1 + np.abs(lo))] = -1
        # a degenerate optimum (a box and a rate row active at the same u_k) makes the rows dependent:
        # keep an independent subset
        for _ in range(20):
            kept, A_k = [], E
            for i in np.flatnonzero(W):
                A_t = np.vstack([A_k, C[i]])
                if np.linalg.matrix_rank(A_t) == len(A_t):
                    kept.append(i)
                    A_k = A_t
            W[np.setdiff1d(np.flatnonzero(W), kept)] = 0
            out = _kkt_point(P, q, E, b, C, lo, hi, W, tol)
            if out is not None:
                break
            x, lam, act, _ = _eqp(P, q, E, b, C, lo, hi, W)
            wrong = lam * W[act]
            Cx = C @ x
            with np.errstate(invalid="ignore"):
                viol = np.nan_to_num(np.maximum(lo - Cx, Cx - hi), nan=-np.inf)
            if wrong.size and wrong.min() < -tol * (1 + np.abs(lam).max()):
                W[act[int(np.argmin(wrong))]] = 0
            else:
                j = int(np.argmax(viol))
                W[j] = 1 if Cx[j] > hi[j] else -1
        if out is not None:
            break
    assert out is not None, "no certified optimum from the guesses' active sets"
    x, lam, act, res = out
    c = ctl.c
    g, u = x[:c], x[c:]
    return u.reshape(ctl.N, ctl.m), {"g": g, "u": u, "y": (ctl.data.Yf @ g).reshape(ctl.N, ctl.p),
                                     "cost": ctl.cost(g, u, yi, yr), "kkt_residual": res,
                                     "active": act, "lam": lam,
                                     "grad_u": -(C[act].T @ lam)[c:]}


#: the OSQP settings of the condensed solve (host.control.deepc.OSQP_SETTINGS): its termination test
EPS_ABS, EPS_REL = OSQP_SETTINGS["eps_abs"], OSQP_SETTINGS["eps_rel"]


def _condensed_tolerances(ctl, v, ref):
    """Error bounds of the condensed OSQP solution against the exact optimum ``ref``, from what OSQP
    guarantees at status 'solved' (v: condensed_qp()'s vectors, ref: exact_deepc()'s info).

    OSQP stops when the dual residual ||H u + q + A'y||_inf <= eps_d = eps_abs + eps_rel max(||H u||,
    ||A'y||, ||q||) and the primal one ||A u - z||_inf <= eps_p = eps_abs + eps_rel max(||A u||, ||z||),
    z within the bounds. At the optimum A'y* = -grad J(u*), so the scales are known from the exact
    solution. The condensed gradient H u + q differs from the paper's reduced gradient by the rounding
    of the condensation, delta = ||H u* + q - grad J(u*)||_inf (measured at the exact optimum). With
    the active set identified (what OSQP's polish step works on; the measured errors, <= 1e-10 against
    bounds ~4e-9, say it was), the reduced cost is strongly convex with modulus lambda_min(H) there,
    so a stationarity error e moves the solution by at most ||e||_2 / lambda_min(H) <= sqrt(N m) e_inf
    / lambda_min(H), and the primal residual moves it by at most eps_p along the active rows:
        |u - u*|_inf <= tol_u = sqrt(N m) (eps_d + delta) / lambda_min(H) + eps_p.
    The cost is quadratic in u with Hessian H, so exactly J(u) - J(u*) = grad J*' du + du'H du / 2:
        |J(u) - J(u*)| <= tol_J = ||grad J*||_2 sqrt(N m) tol_u + lambda_max(H) N m tol_u^2 / 2
    plus the rounding of evaluating the cost (a sum of ~c + N (m + p) squares in float64: ~n eps |J|
    ~ 1e-13 |J|; 1e-12 (1 + |J|) allows a factor 10)."""
    C = ctl.condense()
    H, A = C["H"], C["A_con"]
    u = ref["u"]
    grad = ref["grad_u"]
    n = H.shape[0]
    eps_d = EPS_ABS + EPS_REL * max(np.abs(H @ u).max(), np.abs(grad).max(), np.abs(v["q"]).max())
    z = A @ u
    eps_p = EPS_ABS + EPS_REL * np.abs(z).max()
    delta = float(np.abs(H @ u + v["q"] - grad).max())
    lo, hi = C["eig_H"]
    tol_u = np.sqrt(n) * (eps_d + delta) / lo + eps_p
    tol_J = np.linalg.norm(grad) * np.sqrt(n) * tol_u + 0.5 * hi * n * tol_u ** 2 + 1e-12 * (1 + abs(ref["cost"]))
    return tol_u, tol_J, eps_p


@pytest.mark.parametrize("which", ["clean", "noisy"])
@pytest.mark.parametrize("r", [None, 30])
def test_condensed_equals_uncondensed(lti, data_clean, data_noisy, which, r):
    data = data_clean if which == "clean" else data_noisy
    u_lo, u_hi, du = -0.5, 0.5, 0.3
    # noisy data make H full row rank: with a small lambda_g, g would absorb the perturbation of
    # y_ini instead of the slack, so lambda_g is larger there
    lam_g = 1e-2 if which == "clean" else 1.0
    ctl = DeePC(data, T_INI, N_HOR, Q=np.diag([1.0, 0.5]), R=0.1, lambda_y=1e3, lambda_g=lam_g, u_min=u_lo,
                u_max=u_hi, du_max=du, r=r)
    assert ctl.c == (30 if r else data.columns)
    assert r is None or data.columns > 30                 # r = 30 is a real reduction of the columns
    C = ctl.condense()
    H = C["H"]
    assert H.shape == (N_HOR, N_HOR) and np.allclose(H, H.T) and np.linalg.eigvalsh(H).min() > 0
    rng = np.random.default_rng(100)
    draws, worst, worst_osqp, n_box, n_rate, n_any, tightest = 60, 0.0, 0.0, 0, 0, 0, np.inf
    slack = {False: [], True: []}
    with threadpool_limits(1):       # many small dense solves: BLAS threads only add contention
        for k in range(draws):
            x0 = rng.standard_normal(N_STATE)
            u_ini = rng.uniform(u_lo, u_hi, (T_INI, 1))
            _, y_ini = lti.simulate(x0, u_ini)
            perturbed = k % 2 == 1
            if perturbed:
                y_ini = y_ini + 0.2 * rng.standard_normal(y_ini.shape)
            y_ref = rng.uniform(0.2, 1.5) * rng.standard_normal((N_HOR, P_OUT))
            u_prev = None if k % 5 == 4 else u_ini[-1]
            # the paper's QP with OSQP (its active set seeds the exact solve) and exactly
            u1, i1 = ctl.solve_uncondensed(u_ini, y_ini, y_ref, u_prev=u_prev)
            assert i1["status"] in ("solved", "solved inaccurate")
            u2, i2 = ctl.solve_condensed(u_ini, y_ini, y_ref, u_prev=u_prev)
            # any guess gives the same certified optimum; the condensed one is only a second seed
            ue, ie = exact_deepc(ctl, u_ini, y_ini, y_ref, u_prev,
                                 guesses=[np.concatenate([i["g"], v.ravel()]) for i, v in ((i1, u1), (i2, u2))])
            assert ie["kkt_residual"] <= 1e-12
            assert i2["status"] == "solved"
            assert u1.shape == u2.shape == ue.shape == (N_HOR, M_IN)
            tol_u, tol_J, _ = _condensed_tolerances(ctl, ctl.condensed_qp(u_ini, y_ini, y_ref, u_prev=u_prev), ie)
            err = float(np.abs(ue - u2).max())
            worst, worst_osqp = max(worst, err), max(worst_osqp, float(np.abs(ue - u1).max()))
            tightest = min(tightest, tol_u)
            assert err <= tol_u, f"draw {k}: |u_condensed - u_exact| = {err:.2e} > {tol_u:.2e}"
            assert abs(i2["cost"] - ie["cost"]) <= tol_J, (k, i2["cost"], ie["cost"], tol_J)
            box, rate = _active(ue, u_lo, u_hi, du, None if u_prev is None else float(u_prev[0]))
            n_box += box
            n_rate += rate
            n_any += box or rate
            slack[perturbed].append(float(np.linalg.norm(i2["sigma_y"])))
    print(f"\n[{which}, r={r}] max |u_condensed - u_exact| over {draws} draws = {worst:.2e} (bound >= {tightest:.1e}) "
          f"(OSQP uncondensed: {worst_osqp:.2e}); active: box {n_box}, rate {n_rate}, any {n_any}; median "
          f"|sigma_y| consistent {np.median(slack[False]):.1e}, perturbed {np.median(slack[True]):.1e}")
    assert n_any / draws >= 0.2 and n_box >= 1 and n_rate >= 1, (n_box, n_rate, n_any)
    # the perturbed y_ini make the slack active: it takes (a part of) the perturbation
    assert np.median(slack[True]) >= 3 * np.median(slack[False]) and np.median(slack[True]) > 1e-3


def test_condensed_maps_against_a_direct_kkt_solve(lti, data_noisy):
    """No bounds: the condensed optimum -H^-1 q and the maps for g, y equal the closed-form optimum
    of the full equality-constrained QP (numpy KKT solve), an oracle independent of OSQP."""
    ctl = DeePC(data_noisy, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=100.0, lambda_g=0.5, u_min=None, u_max=None)
    C = ctl.condense()
    d, c = ctl.data, ctl.c
    rng = np.random.default_rng(5)
    u_ini, y_ini, y_ref, u_ref = (rng.standard_normal(k) for k in (T_INI, 2 * T_INI, 2 * N_HOR, N_HOR))
    z = np.concatenate([u_ini, y_ini])
    u_c = -np.linalg.solve(C["H"], C["F_ini"] @ z + C["F_ref"] @ y_ref + C["F_uref"] @ u_ref)
    # full KKT in x = [g, u]: min g'Kg - 2h'g + (u-ur)'R(u-ur)  s.t. Up g = u_ini, Uf g - u = 0
    K = d.Yf.T @ d.Yf + 100.0 * d.Yp.T @ d.Yp + 0.5 * np.eye(c)
    h = d.Yf.T @ y_ref + 100.0 * d.Yp.T @ y_ini
    P = np.block([[2 * K, np.zeros((c, N_HOR))], [np.zeros((N_HOR, c)), 2 * ctl.R]])
    qv = np.concatenate([-2 * h, -2 * ctl.R @ u_ref])
    Aeq = np.block([[d.Up, np.zeros((T_INI, N_HOR))], [d.Uf, -np.eye(N_HOR)]])
    beq = np.concatenate([u_ini, np.zeros(N_HOR)])
    kkt = np.block([[P, Aeq.T], [Aeq, np.zeros((Aeq.shape[0], Aeq.shape[0]))]])
    sol = np.linalg.solve(kkt, np.concatenate([-qv, beq]))
    g_ref, u_ref_sol = sol[:c], sol[c:c + N_HOR]
    np.testing.assert_allclose(u_c, u_ref_sol, atol=1e-9)
    g = C["G_u"] @ u_c + C["G_ini"] @ z + C["G_ref"] @ y_ref
    np.testing.assert_allclose(g, g_ref, atol=1e-9 * max(1, np.abs(g_ref).max()))
    np.testing.assert_allclose(C["M"] @ u_c + C["M_ini"] @ z + C["M_ref"] @ y_ref, d.Yf @ g_ref, atol=1e-8)
    np.testing.assert_allclose(d.Up @ g, u_ini, atol=1e-9)        # U_p g = u_ini holds for any u
    u_o, info = ctl.solve_condensed(u_ini, y_ini, y_ref, u_ref=u_ref)
    np.testing.assert_allclose(u_o.ravel(), u_c, atol=1e-8)


def test_output_bounds_condensed_is_a_feasible_restriction(lti, data_noisy):
    """Output bounds act on y = Y_f g*(u): the condensed solution is feasible for the paper's
    problem and costs at least its optimum; without active output bounds the two coincide."""
    rng = np.random.default_rng(11)
    x0 = rng.standard_normal(N_STATE)
    u_ini = rng.uniform(-0.5, 0.5, (T_INI, 1))
    _, y_ini = lti.simulate(x0, u_ini)
    y_ref = np.tile([1.5, -1.0], (N_HOR, 1))
    free = DeePC(data_noisy, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-2, u_max=2)

    def exact(c):      # the paper's QP exactly (seeded by both OSQP solves), and the condensed OSQP one
        u1, i1 = c.solve_uncondensed(u_ini, y_ini, y_ref)
        u2, i2 = c.solve_condensed(u_ini, y_ini, y_ref)
        assert i2["status"] == "solved"
        ue, ie = exact_deepc(c, u_ini, y_ini, y_ref, guesses=[np.concatenate([i["g"], v.ravel()])
                                                              for i, v in ((i1, u1), (i2, u2))])
        assert ie["kkt_residual"] <= 1e-12
        return ue, ie, u2, i2, _condensed_tolerances(c, c.condensed_qp(u_ini, y_ini, y_ref), ie)

    _, e0, *_ = exact(free)
    # cuts the free optimum; a deeper cut (0.2) leaves the uncondensed problem feasible (g moves in
    # directions of the noisy data that u does not see) but the condensed one infeasible
    y_hi = float(np.max(e0["y"][:, 0])) - 0.05
    ctl = DeePC(data_noisy, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-2, u_max=2,
                y_min=[-10, -10], y_max=[y_hi, 10])
    _, e1, u2, i2, (_, _, eps_p) = exact(ctl)
    n_u = N_HOR * M_IN * (2 if ctl.du_max is not None else 1)       # the u rows before the y rows
    assert np.any(e1["active"] >= n_u)                              # an output bound is active ...
    assert np.max(e1["y"][:, 0]) == pytest.approx(y_hi, abs=CERT_TOL)   # ... the cut one, in the paper's QP
    # OSQP's primal residual: the condensed output rows M u are within their bounds to eps_p (see
    # _condensed_tolerances), and y = M u + y_0 is recomputed in float64 (1e-12 allows ~1e4 eps |y|)
    assert np.max(i2["y"][:, 0]) <= y_hi + eps_p + 1e-12
    # a feasible restriction costs at least the optimum. For a point that satisfies the equalities and
    # violates the inequalities by at most eps_p, the Lagrangian gives J >= J* - ||lambda*||_1 eps_p
    assert i2["cost"] >= e1["cost"] - np.abs(e1["lam"]).sum() * eps_p - 1e-12 * (1 + e1["cost"])
    loose = DeePC(data_noisy, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-2, u_max=2,
                  y_min=-100, y_max=100)
    ue, el, ub, _, (tol_u, _, _) = exact(loose)
    assert not np.any(el["active"] >= n_u)                          # no output bound active ...
    assert np.abs(ue - ub).max() <= tol_u                            # ... and the two coincide


# ------------------------------------------------------------------------------ (e) tracking

def test_prediction_matches_the_system(lti, data_clean):
    ctl = DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=1e-3, lambda_y=1e6, lambda_g=1e-6, u_min=-1, u_max=1)
    rng = np.random.default_rng(21)
    for _ in range(5):
        x0 = rng.standard_normal(N_STATE)
        u_ini = rng.uniform(-1, 1, (T_INI, 1))
        _, y_ini = lti.simulate(x0, u_ini)
        y_ref = rng.standard_normal((N_HOR, P_OUT))
        for solve in (ctl.solve_condensed, ctl.solve_uncondensed):
            u, info = solve(u_ini, y_ini, y_ref)
            _, y_sys = lti.simulate(x0, np.vstack([u_ini, u]))
            scale = max(1.0, np.abs(y_sys).max())
            assert np.abs(info["y"] - y_sys[T_INI:]).max() <= 1e-4 * scale
            assert np.abs(info["sigma_y"]).max() <= 1e-4


def test_receding_horizon_tracks_a_constant_reference(lti, data_clean):
    ctl = DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=1e-6, lambda_y=1e5, lambda_g=1e-5, u_min=-1, u_max=1,
                du_max=0.2)
    u_s = 0.4                                                          # a feasible steady input
    G1 = lti.C @ np.linalg.solve(np.eye(N_STATE) - lti.A, lti.B) + lti.D
    y_s = (G1 * u_s).ravel()
    rng = np.random.default_rng(3)
    x = np.zeros(N_STATE)
    us, ys = [], []
    for _ in range(T_INI):                                             # a random start-up window
        u = rng.uniform(-0.2, 0.2, 1)
        ys.append(lti.C @ x + lti.D @ u)
        us.append(u)
        x = lti.A @ x + lti.B @ u
    for _ in range(60):
        u_opt, _ = ctl.solve_condensed(np.array(us[-T_INI:]), np.array(ys[-T_INI:]), y_s, u_prev=us[-1])
        u = u_opt[0]
        assert -1 - 1e-8 <= u[0] <= 1 + 1e-8 and abs(u[0] - us[-1][0]) <= 0.2 + 1e-8
        ys.append(lti.C @ x + lti.D @ u)
        us.append(u)
        x = lti.A @ x + lti.B @ u
    err = np.abs(np.array(ys[-10:]) - y_s).max()
    assert err <= 1e-3 * max(1.0, np.abs(y_s).max()), err


# ---------------------------------------------------------------------------- (f) bad input

def test_bad_input_refused(data_clean):
    ctl = DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-1, u_max=1)
    ui, yi, yr = np.zeros((T_INI, 1)), np.zeros((T_INI, 2)), np.zeros((N_HOR, 2))
    with pytest.raises(ModelError, match=r"u_ini must have shape \(6, 1\) or \(6,\)"):
        ctl.solve_condensed(np.zeros(5), yi, yr)
    with pytest.raises(ModelError, match="y_ini must have shape"):
        ctl.solve_uncondensed(ui, np.zeros((T_INI, 3)), yr)
    with pytest.raises(ModelError, match="y_ref must have shape"):
        ctl.solve_condensed(ui, yi, np.zeros((N_HOR + 1, 2)))
    with pytest.raises(ModelError, match="u_prev"):
        ctl.solve_condensed(ui, yi, yr, u_prev=[0.0, 1.0])
    bad = yi.copy()
    bad[2, 1] = np.nan
    for solve in (ctl.solve_condensed, ctl.solve_uncondensed):
        with pytest.raises(DataError, match="non-finite"):
            solve(ui, bad, yr)
    with pytest.raises(ModelError, match=r"r=\d+ is out of range"):
        DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-1, u_max=1, r=10 ** 4)
    with pytest.raises(ModelError, match="rank .* < m L = 16"):                   # r too small for any u
        DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-1, u_max=1, r=10)
    with pytest.raises(ModelError, match="infeasible input bounds: u_min > u_max"):
        DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=1, u_max=-1)
    with pytest.raises(ModelError, match="infeasible output bounds"):
        DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-1, u_max=1,
              y_min=1.0, y_max=0.0)
    with pytest.raises(ModelError, match="lambda_g must be a positive number"):
        DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=0.0, u_min=-1, u_max=1)
    with pytest.raises(ModelError, match="Q must be"):
        DeePC(data_clean, T_INI, N_HOR, Q=np.eye(3), R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-1, u_max=1)
    with pytest.raises(ModelError, match="T_ini=6, N=10"):
        DeePC(data_clean, 5, 10, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-1, u_max=1)
    with pytest.raises(DataError, match="non-finite"):
        deepc_data([(np.full((50, 1), np.nan), np.zeros((50, 2)))], T_INI, N_HOR)
    with pytest.raises(DataError, match="u has 50 samples but y has 49"):
        deepc_data([(np.zeros((50, 1)), np.zeros((49, 2)))], T_INI, N_HOR)
    # rate limit that the last applied input makes infeasible: a status error, not a crash
    rc = DeePC(data_clean, T_INI, N_HOR, Q=1.0, R=0.1, lambda_y=1e3, lambda_g=1e-2, u_min=-1, u_max=1,
               du_max=0.1)
    with pytest.raises(ModelError, match="primal infeasible"):
        rc.solve_condensed(ui, yi, yr, u_prev=[3.0])


# ------------------------------------------------------------------------------ paper's size

def test_paper_size_condensed_matrices(lti):
    """T_ini = 30, N = 45, m = 1, p = 2, r = 200 (section IV-C): the firmware's matrices."""
    u, y = record(lti, 1200, 9, noise=0.01)
    d = deepc_data([(90 * (u - u.min()) / np.ptp(u), y)], 30, 45, n=N_STATE)
    ctl = DeePC(d, 30, 45, Q=0.1, R=1e-5, lambda_y=1000, lambda_g=300, u_min=0, u_max=90, r=200)
    C = ctl.condense()
    assert ctl.c == 200 and d.H.shape == (225, 1126)
    assert C["H"].shape == (45, 45) and C["eig_H"][0] > 0
    assert C["F_ini"].shape == (45, 90) and C["F_ref"].shape == (45, 90)
    assert C["M"].shape == (90, 45) and C["M_ini"].shape == (90, 90) and C["M_ref"].shape == (90, 90)
    nb = ctl.condensed_nbytes()
    assert nb["H"] == 45 * 45 * 4 == 8100
    assert nb["total_cost"] == (45 * 45 + 2 * 45 * 90) * 4 == 40500


# ------------------------------------------------------------------ (g) offset-free (increments)

def _wiener(lti, u, y0=(0.3, -0.2), curve=2.0):
    """The LTI's outputs through a curved static map plus an offset: y = v + curve v^2 + y0."""
    _, v = lti.simulate(np.zeros(lti.n), u)
    return v + curve * v ** 2 + np.asarray(y0)


def test_incremental_data_holds_the_increments_and_running_sums(lti):
    u, y = record(lti, 120, 5)
    d = incremental_data([(u, y)], T_INI, N_HOR)
    du, dy = np.diff(u, axis=0), np.diff(y, axis=0)
    assert d.columns == len(du) - L + 1
    j = 17  # column j: increments du(j) .. du(j+L-1), i.e. of samples j+1 .. j+L
    np.testing.assert_allclose(d.Up[:, j], du[j:j + T_INI].ravel())
    np.testing.assert_allclose(d.Uf[:, j], du[j + T_INI:j + L].ravel())
    np.testing.assert_allclose(d.Yp[:, j], dy[j:j + T_INI].ravel())
    # future block i: y(k+i) - y(k-1) with k the first future sample (j + T_INI + 1)
    k = j + T_INI + 1
    want = (y[k:k + N_HOR] - y[k - 1]).ravel()
    np.testing.assert_allclose(d.Yf[:, j], want, atol=1e-12)


@pytest.mark.parametrize("r", [None, 30])
def test_incremental_absolute_qp_equals_the_increment_form(lti, r):
    """The firmware's absolute-input QP (H = D'H_d D, F_prev) and the increment QP with the box
    as running-sum rows give the same inputs, with and without active box and rate limits."""
    u, _ = record(lti, 300, 6)
    u = 0.9 * np.tanh(u)  # inside the box, so that every window's u_prev is feasible
    _, y = lti.simulate(np.zeros(lti.n), u)
    y = y + 0.01 * np.random.default_rng(7).standard_normal(y.shape)
    ctl = IncrementalDeePC([(u, y)], T_INI, N_HOR, Q=1.0, R=1e-3, lambda_y=1e3, lambda_g=1e-2, u_min=-1.0,
                           u_max=1.0, du_max=0.25, r=r)
    rng = np.random.default_rng(8)
    n_active = 0
    for trial in range(6):
        k = int(rng.integers(T_INI + 1, 250))
        uw, yw = u[k - T_INI - 1:k], y[k - T_INI - 1:k]
        y_ref = yw[-1] + rng.normal(0, 1.0 + 2 * trial, size=(N_HOR, P_OUT))  # some out of reach
        U1, info = ctl.solve(uw, yw, y_ref)
        U2, _ = ctl.solve_increments(uw, yw, y_ref)
        np.testing.assert_allclose(U1, U2, atol=1e-6)
        assert np.all(U1 >= -1 - 1e-7) and np.all(U1 <= 1 + 1e-7)
        steps = np.diff(np.vstack([uw[-1:], U1]), axis=0)
        assert np.all(np.abs(steps) <= 0.25 + 1e-7)
        n_active += bool(np.any(np.abs(np.abs(U1) - 1) < 1e-6) or np.any(np.abs(np.abs(steps) - 0.25) < 1e-6))
        np.testing.assert_allclose(info["du"], steps, atol=1e-9)
    assert n_active >= 2, "the draws must make box or rate limits active"


def test_incremental_prediction_is_exact_on_noise_free_lti_data(lti):
    """With noise-free LTI data and tiny regularisation the increment predictor is the system's
    own (fundamental lemma on the increments), offsets in u and y notwithstanding."""
    u, y = record(lti, 300, 9)
    y = y + np.array([0.5, -1.5])  # a constant output offset: the increments do not see it
    ctl = IncrementalDeePC([(u, y)], T_INI, N_HOR, Q=1e-6, R=1e-9, lambda_y=1e6, lambda_g=1e-6, u_min=None,
                           u_max=None)
    u2, y2 = record(lti, 80, 10)
    y2 = y2 + np.array([0.5, -1.5])
    k = 40
    uw, yw = u2[k - T_INI - 1:k], y2[k - T_INI - 1:k]
    C = ctl.condense()
    U = u2[k:k + N_HOR].ravel()
    z = np.concatenate([np.diff(uw, axis=0).ravel(), np.diff(yw, axis=0).ravel()])
    r_dev = np.zeros(N_HOR * P_OUT)
    # with Q tiny against lambda_y the reference does not move g; the prediction is the data's
    y_pred = np.tile(yw[-1], N_HOR) + C["M"] @ U + C["M_prev"] @ uw[-1] + C["M_ini"] @ z + C["M_ref"] @ r_dev
    np.testing.assert_allclose(y_pred, y2[k:k + N_HOR].ravel(), atol=1e-5)


def test_incremental_deepc_tracks_a_curved_plant_without_offset(lti):
    """On a plant with a curved static map (Wiener: LTI then y = v + 2 v^2 + y0) the paper's DeePC
    keeps a steady offset at a constant reference (its linear predictor's static line is not the
    curve); the offset-free DeePC from the same data and weights reaches it."""
    rng = np.random.default_rng(11)
    u = rng.uniform(-0.5, 0.5, (400, 1))
    y = _wiener(lti, u)
    kw = dict(Q=1.0, R=1e-4, lambda_y=1e4, lambda_g=1e-3, u_min=-2.0, u_max=2.0, du_max=0.3)
    paper = DeePC(deepc_data([(u, y)], T_INI, N_HOR), T_INI, N_HOR, **kw)
    offset_free = IncrementalDeePC([(u, y)], T_INI, N_HOR, **kw)
    u_s = np.array([0.35])  # a reachable set point: the plant's steady output at u_s
    G1 = lti.C @ np.linalg.solve(np.eye(lti.n) - lti.A, lti.B)
    v_s = (G1 @ u_s).ravel()
    y_s = v_s + 2.0 * v_s ** 2 + np.array([0.3, -0.2])
    errs = {}
    for name, ctl in (("paper", paper), ("offset-free", offset_free)):
        x = np.zeros(lti.n)
        us, ys = [], []
        for _ in range(T_INI + 1):  # a short random start-up window
            uk = rng.uniform(-0.1, 0.1, 1)
            v = lti.C @ x
            ys.append(v + 2.0 * v ** 2 + np.array([0.3, -0.2]))
            us.append(uk)
            x = lti.A @ x + lti.B @ uk
        for _ in range(120):
            if name == "paper":
                U, _ = ctl.solve_condensed(np.array(us[-T_INI:]), np.array(ys[-T_INI:]), y_s, u_prev=us[-1])
            else:
                U, _ = ctl.solve(np.array(us[-T_INI - 1:]), np.array(ys[-T_INI - 1:]), y_s)
            uk = U[0]
            v = lti.C @ x
            ys.append(v + 2.0 * v ** 2 + np.array([0.3, -0.2]))
            us.append(uk)
            x = lti.A @ x + lti.B @ uk
        errs[name] = float(np.abs(np.array(ys[-10:]) - y_s).max())
    print(errs)
    assert errs["offset-free"] < 1e-4, errs
    assert errs["paper"] > 20 * errs["offset-free"] and errs["paper"] > 1e-3, errs


def test_incremental_refuses_bad_windows(lti):
    u, y = record(lti, 200, 12)
    ctl = IncrementalDeePC([(u, y)], T_INI, N_HOR, Q=1.0, R=1e-3, lambda_y=1e3, lambda_g=1e-2, u_min=-1,
                           u_max=1)
    assert ctl.window == T_INI + 1
    with pytest.raises(ModelError, match="u_win"):
        ctl.solve(u[:T_INI], y[:T_INI + 1], np.zeros(P_OUT))      # T_ini samples: one increment short
    bad = y[:T_INI + 1].copy()
    bad[3, 0] = np.nan
    with pytest.raises(DataError):
        ctl.solve(u[:T_INI + 1], bad, np.zeros(P_OUT))
    with pytest.raises(DataError):
        ctl.solve(u[:T_INI + 1], y[:T_INI + 1], np.zeros(P_OUT), u_prev=[np.inf])
    with pytest.raises(ModelError, match="u_min > u_max"):
        IncrementalDeePC([(u, y)], T_INI, N_HOR, Q=1.0, R=1e-3, lambda_y=1e3, lambda_g=1e-2, u_min=1, u_max=-1)
