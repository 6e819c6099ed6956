"""Reduced-order-model MPC (the ROM paper): condensed QP in the independent inputs.

At step k, with the observer's state x0 and the last applied input u_prev, over horizon N::

    min  sum_{i=1..N} ||y_i - y*_i||^2_Wy + ||u_i||^2_Wu + ||u_i - u_{i-1}||^2_Wdu
    s.t. x_{i+1} = A x_i + B u_i,  y_i = C x_i + D u_i,     (x_1 = A x0 + B u_0 ... see below)
         |u_i| <= u_max,  |u_i - u_{i-1}| <= du_max,  u_i = T v_i

Indexing: the decision inputs are u_0..u_{N-1} (u_0 is applied now); the predicted outputs
are y_1..y_N, y_i = C x_i + D u_i with u_N := u_{N-1} (the last input is held). The
antagonistic coupling u[2j] = -u[2j+1] of the eel robot is eliminated by parametrising
u = T v with T (m, n_v) (:func:`antagonistic_map`), so the QP is in V = (v_0..v_{N-1}) only.

Condensed: Y = Phi x0 + Gamma U with U = (I_N kron T) V, so the QP is
``1/2 V^T H V + V^T (F_x x0 + F_r Y* + F_p u_prev)`` with the constant Hessian H and the
linear-term maps F_* precomputed here, and linear constraints ``l <= G V <= h`` for the
bounds and rate limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from host.learn.errors import ModelError
from host.learn.lti import DiscreteLTI


def antagonistic_map(m: int, pairs: list[tuple[int, int]]) -> np.ndarray:
    """T (m, n_v): each pair (a, b) shares one independent input with u[b] = -u[a]; inputs in
    no pair stay independent."""
    used = [i for pr in pairs for i in pr]
    if len(set(used)) != len(used) or any(not 0 <= i < m for i in used):
        raise ModelError(f"antagonistic pairs must be distinct inputs in 0..{m - 1}, got {pairs}")
    cols = []
    for a, b in pairs:
        c = np.zeros(m)
        c[a], c[b] = 1.0, -1.0
        cols.append(c)
    for i in range(m):
        if i not in used:
            c = np.zeros(m)
            c[i] = 1.0
            cols.append(c)
    return np.column_stack(cols)


@dataclass
class MPCWeights:
    Wy: np.ndarray  # (p,) diagonal output weights
    Wu: np.ndarray  # (m,) diagonal input weights
    Wdu: np.ndarray  # (m,) diagonal input-rate weights


class ROMMPC:
    """Condensed ROM-MPC for ``sys`` over horizon N.

    Parameters
    ----------
    sys : DiscreteLTI
    N : int                   horizon (outputs y_1..y_N)
    Wy, Wu, Wdu : (p,), (m,), (m,) diagonal weights (scalars broadcast)
    u_max : float or (m,)     bound on |u|
    du_max : float or (m,) or None   bound on |u_i - u_{i-1}|
    T : (m, n_v) or None      input parametrisation (antagonistic coupling)
    """

    def __init__(self, sys: DiscreteLTI, N: int, Wy=1.0, Wu=0.0, Wdu=0.0, u_max=np.inf, du_max=None, T=None):
        if N < 1:
            raise ModelError(f"horizon N must be >= 1, got {N}")
        m, p, n = sys.m, sys.p, sys.n
        self.sys, self.N = sys, N
        self.T = np.eye(m) if T is None else np.asarray(T, dtype=float)
        if self.T.shape[0] != m:
            raise ModelError(f"T must have {m} rows (one per input), got {self.T.shape}")
        nv = self.T.shape[1]
        self.nv = nv
        w = MPCWeights(*(np.broadcast_to(np.asarray(x, dtype=float), (k,)).copy()
                         for x, k in ((Wy, p), (Wu, m), (Wdu, m))))
        if any(np.any(~np.isfinite(a)) or np.any(a < 0) for a in (w.Wy, w.Wu, w.Wdu)):
            raise ModelError("MPC weights must be finite and >= 0")
        self.w = w
        self.u_max = np.broadcast_to(np.asarray(u_max, dtype=float), (m,)).copy()
        self.du_max = None if du_max is None else np.broadcast_to(np.asarray(du_max, dtype=float), (m,)).copy()
        if np.any(self.u_max <= 0) or (self.du_max is not None and np.any(self.du_max <= 0)):
            raise ModelError("u_max and du_max must be > 0 (a zero bound leaves no feasible input)")
        # prediction: x_i = A^i x0 + sum_{j<i} A^{i-1-j} B u_j, y_i = C x_i + D u_{min(i, N-1)}
        A, B, C, D = sys.A, sys.B, sys.C, sys.D
        Phi = np.zeros((N * p, n))
        Gam = np.zeros((N * p, N * m))
        Ai = np.eye(n)
        powers = [np.eye(n)]
        for _ in range(N):
            powers.append(A @ powers[-1])
        for i in range(1, N + 1):
            Phi[(i - 1) * p: i * p] = C @ powers[i]
            for j in range(i):
                Gam[(i - 1) * p: i * p, j * m:(j + 1) * m] += C @ powers[i - 1 - j] @ B
            jd = min(i, N - 1)
            Gam[(i - 1) * p: i * p, jd * m:(jd + 1) * m] += D
        del Ai
        self.Phi, self.Gamma = Phi, Gam
        TT = np.kron(np.eye(N), self.T)  # U = TT V
        S = np.eye(N * m) - np.eye(N * m, k=-m)  # (S U)_i = u_i - u_{i-1}; u_{-1} enters the linear term
        E = np.zeros((N * m, m))
        E[:m] = np.eye(m)  # S U - E u_prev = rate sequence
        Wy_b = np.tile(w.Wy, N)
        Wu_b = np.tile(w.Wu, N)
        Wdu_b = np.tile(w.Wdu, N)
        G = Gam @ TT
        H = 2.0 * (G.T @ (Wy_b[:, None] * G) + TT.T @ (Wu_b[:, None] * TT) + (S @ TT).T @ (Wdu_b[:, None] * (S @ TT)))
        self.H = 0.5 * (H + H.T)
        ev = np.linalg.eigvalsh(self.H)
        if ev.min() <= 1e-12 * max(1.0, ev.max()):
            raise ModelError(f"the condensed Hessian is not positive definite (smallest eigenvalue {ev.min():.3g}): "
                             "give the inputs a weight (Wu or Wdu > 0) or weight outputs the inputs reach")
        # linear term q = F_x x0 + F_r Y* + F_p u_prev
        self.F_x = 2.0 * G.T @ (Wy_b[:, None] * Phi)
        self.F_r = -2.0 * G.T * Wy_b[None, :]
        self.F_p = -2.0 * (S @ TT).T @ (Wdu_b[:, None] * E)
        # constraints on U: -u_max <= TT V <= u_max; -du_max <= S TT V - E u_prev <= du_max
        rows = [TT]
        if self.du_max is not None:
            rows.append(S @ TT)
        self.Gc = np.vstack(rows)
        self._TT, self._S, self._E = TT, S, E
        self._solver = None

    def bounds(self, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo = [-np.tile(self.u_max, self.N)]
        hi = [np.tile(self.u_max, self.N)]
        if self.du_max is not None:
            shift = self._E @ u_prev
            lo.append(-np.tile(self.du_max, self.N) + shift)
            hi.append(np.tile(self.du_max, self.N) + shift)
        return np.concatenate(lo), np.concatenate(hi)

    def linear_term(self, x0, y_ref, u_prev) -> np.ndarray:
        return self.F_x @ x0 + self.F_r @ np.asarray(y_ref, dtype=float).ravel() + self.F_p @ u_prev

    def solve(self, x0, y_ref, u_prev=None, eps: float = 1e-9):
        """Optimal U (N, m) for state x0, reference y_ref (N, p) and last input u_prev (m,).

        Returns (U, info) with info = {"status", "iterations", "objective"}.
        """
        m = self.sys.m
        x0 = np.asarray(x0, dtype=float).reshape(self.sys.n)
        u_prev = np.zeros(m) if u_prev is None else np.asarray(u_prev, dtype=float).reshape(m)
        y_ref = np.asarray(y_ref, dtype=float)
        if y_ref.shape != (self.N, self.sys.p):
            raise ModelError(f"y_ref must be ({self.N}, {self.sys.p}), got {y_ref.shape}")
        for name, a in (("x0", x0), ("y_ref", y_ref), ("u_prev", u_prev)):
            if not np.all(np.isfinite(a)):
                raise ModelError(f"{name} has non-finite entries")
        q = self.linear_term(x0, y_ref, u_prev)
        lo, hi = self.bounds(u_prev)
        if self._solver is None:
            self._solver = osqp.OSQP()
            self._solver.setup(P=sp.csc_matrix(np.triu(self.H)), q=q, A=sp.csc_matrix(self.Gc), l=lo, u=hi,
                               eps_abs=eps, eps_rel=eps, max_iter=200000, polishing=True, verbose=False)
        else:
            self._solver.update(q=q, l=lo, u=hi)
        res = self._solver.solve(raise_error=False)
        status = res.info.status
        if res.x is None or not np.all(np.isfinite(res.x)):
            raise ModelError(f"ROM-MPC QP not solved: {status}")
        U = (self._TT @ res.x).reshape(self.N, m)
        return U, {"status": status, "iterations": int(res.info.iter), "objective": float(res.info.obj_val)}

    def predict_outputs(self, x0, U) -> np.ndarray:
        """Y (N, p) the model predicts for inputs U (N, m) from x0."""
        return (self.Phi @ np.asarray(x0, dtype=float) + self.Gamma @ np.asarray(U, dtype=float).ravel()).reshape(
            self.N, self.sys.p)


def auto_cost_scale(H: np.ndarray) -> float:
    """The power of ten s with s * mean(diag H) nearest to 1 (in decades)."""
    d = float(np.mean(np.diag(H)))
    if not (np.isfinite(d) and d > 0):
        raise ModelError(f"the condensed Hessian's mean diagonal is {d}: cannot scale the cost")
    return float(10.0 ** -round(np.log10(d)))
