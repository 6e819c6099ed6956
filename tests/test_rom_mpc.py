"""ROM-MPC and the Luenberger observer on known LTI systems."""

from __future__ import annotations

import numpy as np
import pytest

from host.control.observer import Observer, kalman_gain, place_gain
from host.control.rom_mpc import ROMMPC, antagonistic_map
from host.learn.errors import ModelError
from host.learn.lti import DiscreteLTI


def plant(seed=0, n=4, m=2, p=2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.95 / max(abs(np.linalg.eigvals(A)))
    return DiscreteLTI(A, rng.standard_normal((n, m)), rng.standard_normal((p, n)), np.zeros((p, m)), 0.05)


@pytest.mark.parametrize("kind", ["place", "kalman"])
def test_observer_error_converges(kind):
    sys = plant(1)
    L = place_gain(sys, [0.3, 0.35, 0.4, 0.45]) if kind == "place" else kalman_gain(sys)
    obs = Observer(sys, L)
    if kind == "place":
        np.testing.assert_allclose(np.sort(np.abs(np.linalg.eigvals(sys.A - L @ sys.C))), [0.3, 0.35, 0.4, 0.45],
                                   atol=1e-9)
    rng = np.random.default_rng(2)
    x = rng.standard_normal(4) * 5
    errs = []
    for k in range(60):
        u = rng.standard_normal(2)
        y = sys.C @ x + sys.D @ u
        obs.update(u, y)
        x = sys.A @ x + sys.B @ u
        errs.append(np.linalg.norm(x - obs.x))
    assert errs[-1] < 1e-6 * errs[0]  # exponential convergence, no noise
    # the decay follows the error dynamics' spectral radius
    assert errs[40] / errs[20] < (obs.error_spectral_radius + 0.05) ** 20 * 10


def test_observer_refuses_bad_poles_and_unobservable_systems():
    sys = plant(3)
    with pytest.raises(ModelError, match="inside the unit circle"):
        place_gain(sys, [0.5, 0.5, 0.5, 1.2])
    unobs = DiscreteLTI(np.diag([0.5, 0.6]), np.eye(2), np.array([[1.0, 0.0]]), np.zeros((1, 2)), 0.1)
    with pytest.raises(ModelError, match="not observable"):
        place_gain(unobs, [0.1, 0.2])
    with pytest.raises(ModelError, match="unstable"):
        Observer(sys, np.zeros((4, 2)) + 10.0)


def test_mpc_keeps_bounds_and_tracks_a_feasible_reference():
    sys = plant(4)
    mpc = ROMMPC(sys, N=15, Wy=10.0, Wu=1e-3, Wdu=1e-2, u_max=1.0, du_max=0.3)
    # a feasible reference: the steady output of a constant input inside the bounds
    u_ss = np.array([0.4, -0.2])
    x_ss = np.linalg.solve(np.eye(4) - sys.A, sys.B @ u_ss)
    y_ss = sys.C @ x_ss
    x = np.zeros(4)
    u_prev = np.zeros(2)
    applied = []
    for k in range(120):
        U, info = mpc.solve(x, np.tile(y_ss, (15, 1)), u_prev)
        assert info["status"] == "solved"
        u = U[0]
        applied.append(u)
        x = sys.A @ x + sys.B @ u
        u_prev = u
    applied = np.array(applied)
    assert np.abs(applied).max() <= 1.0 + 1e-6
    assert np.abs(np.diff(np.vstack([np.zeros(2), applied]), axis=0)).max() <= 0.3 + 1e-6
    assert np.linalg.norm(sys.C @ x - y_ss) < 1e-2 * max(1.0, np.linalg.norm(y_ss))


def test_mpc_bounds_are_active_when_the_reference_is_out_of_reach():
    sys = plant(5)
    mpc = ROMMPC(sys, N=10, Wy=1.0, Wu=1e-4, u_max=0.5, du_max=None)
    U, _ = mpc.solve(np.zeros(4), np.full((10, 2), 100.0))
    assert np.abs(U).max() == pytest.approx(0.5, abs=1e-6)


def test_mpc_matches_a_direct_unconstrained_solution():
    sys = plant(6)
    mpc = ROMMPC(sys, N=8, Wy=2.0, Wu=0.1, Wdu=0.5)
    rng = np.random.default_rng(7)
    x0, yref, up = rng.standard_normal(4), rng.standard_normal((8, 2)), rng.standard_normal(2)
    U, _ = mpc.solve(x0, yref, up)
    # minimise the cost directly over U with least squares
    N, m, p = 8, 2, 2
    Y0 = mpc.Phi @ x0 - yref.ravel()
    S = np.eye(N * m) - np.eye(N * m, k=-m)
    e = np.zeros(N * m)
    e[:m] = up
    Aq = np.vstack([np.sqrt(2.0) * mpc.Gamma, np.sqrt(0.1) * np.eye(N * m), np.sqrt(0.5) * S])
    bq = np.concatenate([-np.sqrt(2.0) * Y0, np.zeros(N * m), np.sqrt(0.5) * e])
    U_ls, *_ = np.linalg.lstsq(Aq, bq, rcond=None)
    np.testing.assert_allclose(U.ravel(), U_ls, atol=1e-6)


def test_antagonistic_coupling_holds_in_every_solution():
    rng = np.random.default_rng(8)
    n, m = 6, 6
    A = rng.standard_normal((n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    sys = DiscreteLTI(A, rng.standard_normal((n, m)), rng.standard_normal((4, n)), np.zeros((4, m)), 0.05)
    T = antagonistic_map(6, [(0, 1), (2, 3), (4, 5)])
    assert T.shape == (6, 3)
    mpc = ROMMPC(sys, N=12, Wy=1.0, Wu=1e-3, Wdu=1e-3, u_max=2.0, du_max=0.5, T=T)
    U, _ = mpc.solve(rng.standard_normal(n), rng.standard_normal((12, 4)))
    np.testing.assert_allclose(U[:, 0::2], -U[:, 1::2], atol=1e-9)
    assert np.abs(U).max() <= 2.0 + 1e-6
    with pytest.raises(ModelError):
        antagonistic_map(6, [(0, 1), (1, 2)])


def test_mpc_refuses_bad_input():
    sys = plant(9)
    with pytest.raises(ModelError, match="not positive definite"):
        ROMMPC(sys, N=5, Wy=0.0, Wu=0.0, Wdu=0.0)
    mpc = ROMMPC(sys, N=5, Wu=1e-3)
    with pytest.raises(ModelError, match="y_ref must be"):
        mpc.solve(np.zeros(4), np.zeros((4, 2)))
    with pytest.raises(ModelError, match="non-finite"):
        mpc.solve(np.array([np.nan, 0, 0, 0]), np.zeros((5, 2)))
    with pytest.raises(ModelError, match="must be > 0"):
        ROMMPC(sys, N=5, Wu=1e-3, u_max=0.0)
