"""Luenberger observer for a discrete LTI model (the ROM paper's closed-loop state estimate).

    x_hat[k+1] = A x_hat[k] + B u[k] + L (y[k] - C x_hat[k] - D u[k])

The estimation error e = x - x_hat obeys e[k+1] = (A - L C) e[k]; the gain L places the
eigenvalues of A - L C (pole placement) or is the steady-state Kalman gain for process and
measurement noise covariances (discrete algebraic Riccati equation).
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.signal as ssig

from host.learn.errors import ModelError
from host.learn.lti import DiscreteLTI


def observability_rank(sys: DiscreteLTI) -> int:
    return int(np.linalg.matrix_rank(sys.observability(sys.n)))


def place_gain(sys: DiscreteLTI, poles) -> np.ndarray:
    """L (n, p) with eig(A - L C) = poles (each |pole| < 1)."""
    poles = np.asarray(poles, dtype=complex)
    if poles.shape != (sys.n,):
        raise ModelError(f"pole placement needs {sys.n} poles, got {poles.shape[0] if poles.ndim else 0}")
    if np.any(np.abs(poles) >= 1.0):
        raise ModelError(f"observer poles must lie inside the unit circle, got |p| up to {np.abs(poles).max():.3f}")
    if observability_rank(sys) < sys.n:
        raise ModelError(f"(A, C) is not observable (rank {observability_rank(sys)} of {sys.n}): "
                         "no gain can place every observer pole")
    res = ssig.place_poles(sys.A.T, sys.C.T, poles)
    return res.gain_matrix.T


def kalman_gain(sys: DiscreteLTI, Q=None, R=None) -> np.ndarray:
    """Steady-state (predictor-form) Kalman gain L = A P C^T (C P C^T + R)^-1, P from the DARE."""
    n, p = sys.n, sys.p
    Q = np.eye(n) if Q is None else np.asarray(Q, dtype=float)
    R = np.eye(p) if R is None else np.asarray(R, dtype=float)
    if Q.shape != (n, n) or R.shape != (p, p):
        raise ModelError(f"Kalman weights must be Q ({n}, {n}) and R ({p}, {p}), got {Q.shape} and {R.shape}")
    try:
        P = sla.solve_discrete_are(sys.A.T, sys.C.T, Q, R)
    except (np.linalg.LinAlgError, ValueError) as e:
        raise ModelError(f"no stabilising Kalman gain (DARE failed: {e}); is (A, C) detectable?") from None
    return sys.A @ P @ sys.C.T @ np.linalg.inv(sys.C @ P @ sys.C.T + R)


class Observer:
    """x_hat update of a Luenberger observer with gain L (n, p)."""

    def __init__(self, sys: DiscreteLTI, L: np.ndarray, x0=None):
        self.sys = sys
        self.L = np.asarray(L, dtype=float).reshape(sys.n, sys.p)
        rho = float(np.max(np.abs(np.linalg.eigvals(sys.A - self.L @ sys.C))))
        if rho >= 1.0:
            raise ModelError(f"observer is unstable: spectral radius of A - L C is {rho:.4f} >= 1")
        self.error_spectral_radius = rho
        self.x = np.zeros(sys.n) if x0 is None else np.asarray(x0, dtype=float).copy()

    def update(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Correct with y[k] (measured with u[k] applied), predict x_hat[k+1]; returns it."""
        s = self.sys
        innov = np.asarray(y, dtype=float) - s.C @ self.x - s.D @ np.asarray(u, dtype=float)
        self.x = s.A @ self.x + s.B @ u + self.L @ innov
        return self.x
