r"""DeePC (Data-EnablEd Predictive Control) and the offset-free DeePC: the problem, its condensed
QP (the one the firmware solves) and the solves on the host. The data matrices come from
:mod:`host.learn.deepc` (Hankel matrices, persistency, SVD reduction).

The DeePC problem (eqs. 9 / 13)
-------------------------------
With z_ini = [u_ini; y_ini] (T_ini (m + p)) and c columns of data (c = r when reduced)::

    min_{g,u,y,s}  ||y - y_r||_Q^2 + ||u - u_r||_R^2 + lambda_y ||s||^2 + lambda_g ||g||^2
    s.t.           U_p g = u_ini,  U_f g = u,  Y_p g = y_ini + s,  Y_f g = y,
                   u_min <= u <= u_max,  |u_k - u_{k-1}| <= du_max (u_{-1} = u_prev),
                   y_min <= y <= y_max

u_r is an optional input reference (default 0, as in the paper); with it the input cost is an
offset penalty ||u - u_r||_R^2, useful to track a reference whose steady input is known.
:meth:`DeePC.solve_uncondensed` solves exactly this with OSQP (variables g, u, y, s).

Condensation (derivation)
-------------------------
Eliminate y = Y_f g and s = Y_p g - y_ini. With A = [U_p; U_f] (m L, c) and b = [u_ini; u], the
problem is  min_u min_g { g^T K g - 2 h^T g + (u - u_r)^T R (u - u_r) : A g = b } + const, where

    K = Y_f^T Q Y_f + lambda_y Y_p^T Y_p + lambda_g I       (c, c), positive definite (lambda_g > 0)
    h = Y_f^T Q y_r + lambda_y Y_p^T y_ini                  (c,)

For fixed u the inner problem is an equality-constrained least squares; its KKT conditions
2 K g - 2 h + A^T nu = 0, A g = b give, with S = A K^{-1} A^T (m L, m L; positive definite when A
has full row rank m L, which the persistency check and r >= m L + n ensure),

    g*(u) = K^{-1} h + K^{-1} A^T S^{-1} (b - A K^{-1} h)
          = G_u u + G_ini z_ini + G_ref y_r                 (affine in u)

    G_b = K^{-1} A^T S^{-1} = [G_bp | G_bf]   (columns for u_ini | u)
    G_u = G_bf,   G_ini = [G_bp | lambda_y P Y_p^T],   G_ref = P Y_f^T Q,   P = K^{-1} - G_b A K^{-1}

Substituting: K g* - h = A^T S^{-1} (b - A K^{-1} h) and A G_u = E_f (the selector of the u
block of b), so G_u^T K G_u = E_f^T S^{-1} E_f and G_u^T (K g0 - h) = E_f^T S^{-1} (b0 - A K^{-1} h)
with g0 = g*(0), b0 = [u_ini; 0]. Writing Si = S^{-1} with blocks (p | f) for (u_ini | u) rows /
columns, the reduced cost is  1/2 u^T H u + u^T q + const  with

    H      = 2 (Si_ff + R)                                  (N m, N m), symmetric positive definite
    q      = F_ini z_ini + F_ref y_r + F_uref u_r
    F_ini  = [2 Si_fp | -2 lambda_y W Y_p^T]                (N m, T_ini (m + p))
    F_ref  = -2 W Y_f^T Q                                   (N m, N p)
    F_uref = -2 R                                           (N m, N m)
    W      = Si_f: A K^{-1}                                 (N m, c)

and the prediction y = Y_f g*(u) = M u + M_ini z_ini + M_ref y_r (M = Y_f G_u, M_ini = Y_f G_ini,
M_ref = Y_f G_ref). Note M_ref: with the slack and lambda_g the optimal g for a given u depends
on the reference too (the inner problem trades the tracking error against the regularisers).
u_prev enters only the bounds of the rate rows (the cost has no rate term, so no F_prev):

    box:    u_min <= u <= u_max                         rows I                 (N m)
    rate:   -du + e u_prev <= D u <= du + e u_prev      D = I - shift, e = [I_m; 0]   (N m)
    output: y_min - M_ini z - M_ref y_r <= M u <= y_max - M_ini z - M_ref y_r      (N p)

(the first rate row is unbounded when u_prev is not given). Minimising over g first is exact for
box and rate limits, which involve u only: the condensed and the uncondensed problems have the
same optimal u. Output bounds are imposed on y = Y_f g*(u); the uncondensed problem may pick
any g with Y_f g in bounds. So with output bounds the condensed problem is a *restriction*
(feasible for the uncondensed one, cost >= the uncondensed optimum), identical whenever no
output bound is active at the uncondensed optimum.

Offset-free (incremental) DeePC
-------------------------------
The paper's DeePC predicts with a linear map of the absolute signals. On a plant whose static
map is curved (the arm's tip along its settled curve) that map predicts, at a true equilibrium
off its own static line, a drift towards the line; with no integral action the closed loop
keeps the corresponding offset. :func:`incremental_data` and :class:`IncrementalDeePC` apply
the same problem (same weights, regularisers, SVD reduction) to the increments
du(k) = u(k) - u(k-1), dy(k) = y(k) - y(k-1): a rest (du = dy = 0 over the past window) then
predicts a rest at any operating point, so a constant reference is tracked without offset. The
future output block is the running sum of the future increments, so the tracked quantity is
y(t+i) - y(t-1) = Y_f^cum g against y_r(t+i) - y(t-1); the input cost R weighs du.

The firmware keeps solving in the absolute inputs U (same box and rate rows): with du = D U - e
u_prev (D the rate matrix, e = [I_m; 0]) the increment QP 1/2 du^T H_d du + q_d^T du becomes::

    H = D^T H_d D,   q = F_ini z_d + F_ref (y_r - 1 (x) y(t-1)) + F_prev u_prev
    F_ini = D^T F_ini,d,   F_ref = D^T F_ref,d,   F_prev = -D^T H_d e
    z_d = [du(t-T_ini) .. du(t-1); dy(t-T_ini) .. dy(t-1)]   (from T_ini + 1 past samples)
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from host.learn.datasets import Dataset, select_outputs
from host.learn.deepc import DeePCData, deepc_data, incremental_data, svd_reduce, truncate_columns
from host.learn.errors import DataError, ModelError

__all__ = ["DeePC", "IncrementalDeePC", "OSQP_SETTINGS", "OSQP_SETTINGS_UNCONDENSED", "PAPER_DEFAULTS", "fit_deepc"]

#: DeePC paper, section IV-C (weights in the units of its data)
PAPER_DEFAULTS = dict(T_ini=30, N=45, r=200, lambda_y=1000.0, lambda_g=300.0, Q=0.1, R=1e-5)

#: OSQP settings of the condensed solve: tight tolerances and polishing
OSQP_SETTINGS = dict(eps_abs=1e-10, eps_rel=1e-10, polishing=True, polish_refine_iter=10, max_iter=200000,
                     verbose=False, warm_starting=True)
#: OSQP settings of the uncondensed solve. Its equality rows [U_p; U_f; Y_p; Y_f] g = ... are
#: (nearly) linearly dependent (rank (m L + n) of (m + p) L rows for LTI data), and ADMM stalls
#: near 1e-8 ('solved inaccurate' after max_iter); at 1e-7 it stops in a few hundred iterations,
#: and polishing (an exact solve of the KKT system on the detected active set, status_polish 1)
#: then gives the solution to ~1e-11.
OSQP_SETTINGS_UNCONDENSED = dict(OSQP_SETTINGS, eps_abs=1e-7, eps_rel=1e-7, max_iter=50000)



# ----------------------------------------------------------------------------------------------
# controller
# ----------------------------------------------------------------------------------------------

def _weight(W, k: int, horizon: int, name: str) -> np.ndarray:
    """A weight as the full (horizon k, horizon k) matrix: scalar, (k,) diagonal, (k, k) per step
    (block diagonal over the horizon) or the full matrix."""
    W = np.asarray(W, dtype=float)
    K = horizon * k
    if W.ndim == 0:
        Wf = float(W) * np.eye(K)
    elif W.ndim == 1 and W.shape == (k,):
        Wf = np.kron(np.eye(horizon), np.diag(W))
    elif W.shape == (k, k):
        Wf = np.kron(np.eye(horizon), W)
    elif W.shape == (K, K):
        Wf = W.copy()
    else:
        raise ModelError(f"{name} must be a scalar, ({k},), ({k}, {k}) or ({K}, {K}); got shape {W.shape}")
    if not np.all(np.isfinite(Wf)):
        raise ModelError(f"{name} has non-finite entries")
    if not np.allclose(Wf, Wf.T, rtol=0, atol=1e-12 * max(1.0, np.abs(Wf).max())):
        raise ModelError(f"{name} must be symmetric")
    Wf = 0.5 * (Wf + Wf.T)
    if np.linalg.eigvalsh(Wf).min() < -1e-12 * max(1.0, np.abs(Wf).max()):
        raise ModelError(f"{name} must be positive semidefinite")
    return Wf


def _bound(b, k: int, horizon: int, name: str, default: float) -> np.ndarray:
    if b is None:
        return np.full(horizon * k, default)
    b = np.asarray(b, dtype=float)
    if b.ndim == 0:
        b = np.full(k, float(b))
    if b.shape == (k,):
        b = np.tile(b, horizon)
    if b.shape != (horizon * k,):
        raise ModelError(f"{name} must be a scalar, ({k},) or ({horizon * k},); got shape {b.shape}")
    if np.any(np.isnan(b)):
        raise ModelError(f"{name} has NaN entries")
    return b


def _input_box(u_min, u_max, m: int, horizon: int):
    """(u_min, u_max) tiled over the horizon (N m,); refuses u_min > u_max."""
    lo = _bound(u_min, m, horizon, "u_min", -np.inf)
    hi = _bound(u_max, m, horizon, "u_max", np.inf)
    if np.any(lo > hi):
        j = int(np.argmax(lo > hi))
        raise ModelError(f"infeasible input bounds: u_min > u_max at entry {j} ({lo[j]} > {hi[j]})")
    return lo, hi


def _rate_limit(du_max, m: int, horizon: int):
    """du_max tiled over the horizon (N m,), or None; refuses a negative or NaN limit."""
    if du_max is None:
        return None
    d = np.asarray(du_max, dtype=float)
    d = np.full(m, float(d)) if d.ndim == 0 else d
    if d.shape != (m,) or np.any(np.isnan(d)) or np.any(d < 0):
        raise ModelError(f"du_max must be a non-negative scalar or ({m},); got {du_max!r}")
    return np.tile(d, horizon)


def _rate_bounds(du_max, m: int, up):
    """The rate rows' bounds -+du_max (N m,), the first m shifted by u_prev (unbounded without it)."""
    e = np.zeros(len(du_max))
    lo, hi = -du_max.copy(), du_max.copy()
    if up is None:
        lo[:m], hi[:m] = -np.inf, np.inf
    else:
        e[:m] = up
    return lo + e, hi + e


def _solve_condensed_qp(solver, C: dict, v: dict):
    """One condensed solve with OSQP (C: condense()'s H, A_con; v: q, l, u): set up on the first
    call, then only the vectors updated (warm start). Returns (solver, result, solve seconds)."""
    import osqp

    if solver is None:
        solver = osqp.OSQP()
        solver.setup(P=sp.triu(sp.csc_matrix(C["H"]), format="csc"), q=v["q"], A=sp.csc_matrix(C["A_con"]),
                     l=v["l"], u=v["u"], **OSQP_SETTINGS)
    else:
        solver.update(q=v["q"], l=v["l"], u=v["u"])
    t0 = time.perf_counter()
    res = solver.solve(raise_error=False)
    return solver, res, time.perf_counter() - t0


def _vec(v, k: int, horizon: int, name: str, allow_constant: bool = False) -> np.ndarray:
    """A trajectory (horizon, k) or flat (horizon k,) (or (k,) constant) as a flat vector."""
    v = np.asarray(v, dtype=float)
    if allow_constant and v.shape == (k,) and horizon > 1:
        v = np.tile(v, horizon)
    if v.shape == (horizon, k):
        v = v.reshape(-1)
    if v.shape != (horizon * k,):
        shapes = f"({horizon}, {k}) or ({horizon * k},)" + (f" or ({k},) constant" if allow_constant else "")
        raise ModelError(f"{name} must have shape {shapes}; got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise DataError(f"{name} has non-finite entries")
    return v


#: OSQP statuses accepted as a solution (info["status"] tells which)
_STATUS_SOLVED = ("solved", "solved inaccurate")


class DeePC:
    """Regularised DeePC (eqs. 9 / 13) with input box and rate limits and optional output bounds.

    Parameters
    ----------
    data : DeePCData, or trials accepted by :func:`deepc_data` (built with ``T_ini``, ``N``)
    T_ini, N : int
    Q : weight on y - y_r: scalar, (p,), (p, p) per step or (N p, N p)
    R : weight on u (- u_r): scalar, (m,), (m, m) per step or (N m, N m)
    lambda_y, lambda_g : float > 0   slack and g regularisation weights
    u_min, u_max : scalar, (m,) or (N m,); None = unbounded
    y_min, y_max : optional output bounds, scalar, (p,) or (N p,)
    du_max : optional rate limit |u_k - u_{k-1}| <= du_max, scalar or (m,) (u_{-1} = u_prev)
    r : int or None   SVD reduction to r columns (eq. 12)

    Attributes
    ----------
    data : DeePCData   the matrices used (reduced when r is given); ``data.singular_values``
    c : int            columns of the data matrix (length of g or g_bar)
    """

    def __init__(self, data, T_ini: int, N: int, Q, R, lambda_y: float, lambda_g: float, u_min, u_max,
                 y_min=None, y_max=None, du_max=None, r: int | None = None):
        if not isinstance(data, DeePCData):
            data = deepc_data(data, T_ini, N)
        if (data.T_ini, data.N) != (int(T_ini), int(N)):
            raise ModelError(f"the data matrices were built for T_ini={data.T_ini}, N={data.N}, not "
                             f"T_ini={T_ini}, N={N}; rebuild them with deepc_data")
        for nm, M in (("Up", data.Up), ("Uf", data.Uf), ("Yp", data.Yp), ("Yf", data.Yf)):
            if not np.all(np.isfinite(M)):
                raise DataError(f"data matrix {nm} has non-finite entries")
        if r is not None:
            data = svd_reduce(data, r)
        self.data = data
        self.T_ini, self.N, self.m, self.p = data.T_ini, data.N, data.m, data.p
        m, p, Ti, Nh = self.m, self.p, self.T_ini, self.N
        self.c = data.columns
        for nm, lam in (("lambda_y", lambda_y), ("lambda_g", lambda_g)):
            if not (np.isscalar(lam) and np.isfinite(lam) and lam > 0):
                raise ModelError(f"{nm} must be a positive number (got {lam!r}); the paper uses lambda_y=1000, "
                                 "lambda_g=300")
        self.lambda_y, self.lambda_g = float(lambda_y), float(lambda_g)
        self.Q = _weight(Q, p, Nh, "Q")
        self.R = _weight(R, m, Nh, "R")
        self.u_min, self.u_max = _input_box(u_min, u_max, m, Nh)
        self.has_y_bounds = y_min is not None or y_max is not None
        self.y_min = _bound(y_min, p, Nh, "y_min", -np.inf)
        self.y_max = _bound(y_max, p, Nh, "y_max", np.inf)
        if np.any(self.y_min > self.y_max):
            j = int(np.argmax(self.y_min > self.y_max))
            raise ModelError(f"infeasible output bounds: y_min > y_max at entry {j} ({self.y_min[j]} > "
                             f"{self.y_max[j]})")
        self.du_max = _rate_limit(du_max, m, Nh)
        # u must be freely assignable: [U_p; U_f] of full row rank m L
        A = np.vstack([data.Up, data.Uf])
        sA = np.linalg.svd(A, compute_uv=False)
        rankA = int(np.sum(sA > max(A.shape) * np.finfo(float).eps * sA[0])) if sA.size and sA[0] > 0 else 0
        if rankA < m * data.L:
            raise ModelError(f"[U_p; U_f] has rank {rankA} < m L = {m * data.L}: not every input sequence is "
                             f"representable ({self.c} data columns{', r=' + str(data.r) if data.r else ''}); use "
                             "more / richer data or a larger r (r >= m L + n)")
        self._cond = None
        self._osqp_u = None
        self._osqp_c = None

    # -------------------------------------------------------------------------------- inputs
    def _args(self, u_ini, y_ini, y_ref, u_prev, u_ref):
        m, p, Ti, Nh = self.m, self.p, self.T_ini, self.N
        ui = _vec(u_ini, m, Ti, "u_ini")
        yi = _vec(y_ini, p, Ti, "y_ini")
        yr = _vec(y_ref, p, Nh, "y_ref", allow_constant=True)
        ur = np.zeros(Nh * m) if u_ref is None else _vec(u_ref, m, Nh, "u_ref", allow_constant=True)
        up = None
        if u_prev is not None:
            up = np.asarray(u_prev, dtype=float).reshape(-1)
            if up.shape != (m,):
                raise ModelError(f"u_prev must have shape ({m},); got {np.shape(u_prev)}")
            if not np.all(np.isfinite(up)):
                raise DataError("u_prev has non-finite entries")
        return ui, yi, yr, up, ur

    def _rate_bounds(self, up):
        return _rate_bounds(self.du_max, self.m, up)

    def _rate_matrix(self) -> sp.csc_matrix:
        Nm = self.N * self.m
        return (sp.eye(Nm) - sp.eye(Nm, k=-self.m)).tocsc()

    def cost(self, g, u, y_ini, y_ref, u_ref=None) -> float:
        """The DeePC cost of (g, u) with y = Y_f g and sigma_y = Y_p g - y_ini (flat vectors)."""
        d = self.data
        ur = np.zeros_like(u) if u_ref is None else u_ref
        ey, s, eu = d.Yf @ g - y_ref, d.Yp @ g - y_ini, u - ur
        return float(ey @ self.Q @ ey + eu @ self.R @ eu + self.lambda_y * s @ s + self.lambda_g * g @ g)

    @staticmethod
    def _status_check(res, which: str):
        st = res.info.status
        if st not in _STATUS_SOLVED:
            raise ModelError(f"{which} DeePC QP not solved: OSQP status '{st}' after {res.info.iter} iterations "
                             "(infeasible bounds / rate limits for this u_prev, or too few iterations)")

    # ------------------------------------------------------------------------- uncondensed
    def _setup_uncondensed(self):
        import osqp

        d, m, p, Ti, Nh, c = self.data, self.m, self.p, self.T_ini, self.N, self.c
        Nm, Np, Tp, Tm = Nh * m, Nh * p, Ti * p, Ti * m
        nx = c + Nm + Np + Tp                                 # x = [g, u, y, sigma]
        P = sp.block_diag([2 * self.lambda_g * sp.eye(c), 2 * sp.csc_matrix(self.R), 2 * sp.csc_matrix(self.Q),
                           2 * self.lambda_y * sp.eye(Tp)], format="csc")
        Z = lambda r, k: sp.csc_matrix((r, k))  # noqa: E731
        rows = [sp.hstack([sp.csc_matrix(d.Up), Z(Tm, Nm), Z(Tm, Np), Z(Tm, Tp)]),          # U_p g = u_ini
                sp.hstack([sp.csc_matrix(d.Uf), -sp.eye(Nm), Z(Nm, Np), Z(Nm, Tp)]),         # U_f g - u = 0
                sp.hstack([sp.csc_matrix(d.Yp), Z(Tp, Nm), Z(Tp, Np), -sp.eye(Tp)]),         # Y_p g - s = y_ini
                sp.hstack([sp.csc_matrix(d.Yf), Z(Np, Nm), -sp.eye(Np), Z(Np, Tp)]),         # Y_f g - y = 0
                sp.hstack([Z(Nm, c), sp.eye(Nm), Z(Nm, Np), Z(Nm, Tp)])]                     # box on u
        if self.du_max is not None:
            rows.append(sp.hstack([Z(Nm, c), self._rate_matrix(), Z(Nm, Np), Z(Nm, Tp)]))
        if self.has_y_bounds:
            rows.append(sp.hstack([Z(Np, c), Z(Np, Nm), sp.eye(Np), Z(Np, Tp)]))
        Aq = sp.vstack(rows, format="csc")
        l, u = self._uncondensed_bounds(np.zeros(Tm), np.zeros(Tp), None)
        solver = osqp.OSQP()
        solver.setup(P=sp.triu(P, format="csc"), q=np.zeros(nx), A=Aq, l=l, u=u, **OSQP_SETTINGS_UNCONDENSED)
        self._osqp_u = solver

    def _uncondensed_bounds(self, ui, yi, up):
        Nm, Np = self.N * self.m, self.N * self.p
        l = [ui, np.zeros(Nm), yi, np.zeros(Np), self.u_min]
        u = [ui, np.zeros(Nm), yi, np.zeros(Np), self.u_max]
        if self.du_max is not None:
            lo, hi = self._rate_bounds(up)
            l.append(lo)
            u.append(hi)
        if self.has_y_bounds:
            l.append(self.y_min)
            u.append(self.y_max)
        return np.concatenate(l), np.concatenate(u)

    def solve_uncondensed(self, u_ini, y_ini, y_ref, u_prev=None, u_ref=None):
        """The paper's DeePC QP (eq. 9 / 13) in (g, u, y, sigma_y), solved with OSQP.

        Parameters
        ----------
        u_ini : (T_ini, m) or (T_ini m,)   past inputs, oldest first
        y_ini : (T_ini, p) or (T_ini p,)   past outputs
        y_ref : (N, p), (N p,) or (p,) constant
        u_prev : (m,) or None              last applied input (first rate-limit row)
        u_ref : (N, m), (N m,), (m,) or None   optional input reference of the R term

        Returns
        -------
        u : ndarray (N, m)
        info : dict with g (c,), y (N, p) predicted, sigma_y (T_ini, p), cost, status, iter,
               solve_time (s, wall clock of the OSQP call), status_polish
        """
        ui, yi, yr, up, ur = self._args(u_ini, y_ini, y_ref, u_prev, u_ref)
        if self._osqp_u is None:
            self._setup_uncondensed()
        c, Nm, Np = self.c, self.N * self.m, self.N * self.p
        q = np.concatenate([np.zeros(c), -2 * self.R @ ur, -2 * self.Q @ yr, np.zeros(self.T_ini * self.p)])
        l, u = self._uncondensed_bounds(ui, yi, up)
        self._osqp_u.update(q=q, l=l, u=u)
        t0 = time.perf_counter()
        res = self._osqp_u.solve(raise_error=False)
        dt = time.perf_counter() - t0
        self._status_check(res, "uncondensed")
        x = res.x
        g, uu, yy, s = x[:c], x[c:c + Nm], x[c + Nm:c + Nm + Np], x[c + Nm + Np:]
        return uu.reshape(self.N, self.m), {
            "g": g, "y": yy.reshape(self.N, self.p), "sigma_y": s.reshape(self.T_ini, self.p),
            "cost": self.cost(g, uu, yi, yr, ur), "status": res.info.status, "iter": res.info.iter,
            "status_polish": res.info.status_polish, "solve_time": dt}

    # ---------------------------------------------------------------------------- condensed
    def condense(self) -> dict:
        """The condensed QP in the future inputs u (N m) only (derivation in the module docstring).

        Returns
        -------
        dict (cached) with
            H (N m, N m)            Hessian, 1/2 u^T H u; symmetric positive definite (checked)
            F_ini (N m, T_ini (m+p)), F_ref (N m, N p), F_uref (N m, N m)
                                    q = F_ini [u_ini; y_ini] + F_ref y_ref + F_uref u_ref
            M (N p, N m), M_ini (N p, T_ini (m+p)), M_ref (N p, N p)
                                    predicted y = M u + M_ini z_ini + M_ref y_ref
            G_u (c, N m), G_ini (c, T_ini (m+p)), G_ref (c, N p)
                                    optimal g = G_u u + G_ini z_ini + G_ref y_ref
            D (N m, N m)            rate rows u_k - u_{k-1} (u_{-1} from u_prev in the bounds)
            u_min, u_max (N m,), du_max (N m,) or None, y_min, y_max (N p,)
            A_con (n_con, N m)      stacked [I; D (if du_max); M (if output bounds)]
            eig_H (min, max), cond_H
        """
        if self._cond is not None:
            return self._cond
        d, m, p, Ti, Nh, c = self.data, self.m, self.p, self.T_ini, self.N, self.c
        Tm, Nm = Ti * m, Nh * m
        A = np.vstack([d.Up, d.Uf])                                              # (m L, c)
        K = d.Yf.T @ self.Q @ d.Yf + self.lambda_y * d.Yp.T @ d.Yp + self.lambda_g * np.eye(c)
        Kc = sla.cho_factor(K)
        KiAt = sla.cho_solve(Kc, A.T)                                            # (c, m L)
        S = A @ KiAt
        S = 0.5 * (S + S.T)
        try:
            Sc = sla.cho_factor(S)
        except np.linalg.LinAlgError:
            raise ModelError("S = A K^-1 A^T is not positive definite: [U_p; U_f] is rank deficient; use richer "
                             "data or a larger r") from None
        Si = sla.cho_solve(Sc, np.eye(m * d.L))
        Si = 0.5 * (Si + Si.T)
        G_b = KiAt @ Si                                                          # (c, m L)
        E_y = self.lambda_y * d.Yp.T                                             # (c, T_ini p)
        E_r = d.Yf.T @ self.Q                                                    # (c, N p)
        KiE = sla.cho_solve(Kc, np.hstack([E_y, E_r]))
        PE = KiE - G_b @ (A @ KiE)                                               # P [E_y, E_r]
        G_u = G_b[:, Tm:]
        G_ini = np.hstack([G_b[:, :Tm], PE[:, :Ti * p]])
        G_ref = PE[:, Ti * p:]
        W = Si[Tm:, :] @ KiAt.T                                                  # (N m, c) = Si_f: A K^-1
        H = 2 * (Si[Tm:, Tm:] + self.R)
        H = 0.5 * (H + H.T)
        F_ini = np.hstack([2 * Si[Tm:, :Tm], -2 * W @ E_y])
        F_ref = -2 * W @ E_r
        F_uref = -2 * self.R
        ev = np.linalg.eigvalsh(H)
        if not ev[0] > 0:
            raise ModelError(f"condensed Hessian is not positive definite (smallest eigenvalue {ev[0]:.3e})")
        M, M_ini, M_ref = d.Yf @ G_u, d.Yf @ G_ini, d.Yf @ G_ref
        D = self._rate_matrix().toarray()
        blocks = [np.eye(Nm)] + ([D] if self.du_max is not None else []) + ([M] if self.has_y_bounds else [])
        self._cond = {"H": H, "F_ini": F_ini, "F_ref": F_ref, "F_uref": F_uref, "M": M, "M_ini": M_ini,
                      "M_ref": M_ref, "G_u": G_u, "G_ini": G_ini, "G_ref": G_ref, "D": D,
                      "u_min": self.u_min, "u_max": self.u_max, "du_max": self.du_max, "y_min": self.y_min,
                      "y_max": self.y_max, "A_con": np.vstack(blocks), "eig_H": (float(ev[0]), float(ev[-1])),
                      "cond_H": float(ev[-1] / ev[0])}
        return self._cond

    def condensed_qp(self, u_ini, y_ini, y_ref, u_prev=None, u_ref=None) -> dict:
        """The condensed QP's vectors for one step: q (N m,), l, u (n_con,) (A = condense()['A_con'])."""
        ui, yi, yr, up, ur = self._args(u_ini, y_ini, y_ref, u_prev, u_ref)
        return self._condensed_vectors(ui, yi, yr, up, ur)

    def _condensed_vectors(self, ui, yi, yr, up, ur):
        C = self.condense()
        z = np.concatenate([ui, yi])
        q = C["F_ini"] @ z + C["F_ref"] @ yr + C["F_uref"] @ ur
        lo, hi = [self.u_min], [self.u_max]
        if self.du_max is not None:
            a, b = self._rate_bounds(up)
            lo.append(a)
            hi.append(b)
        if self.has_y_bounds:
            y0 = C["M_ini"] @ z + C["M_ref"] @ yr
            lo.append(self.y_min - y0)
            hi.append(self.y_max - y0)
        return {"q": q, "l": np.concatenate(lo), "u": np.concatenate(hi), "z_ini": z}

    def solve_condensed(self, u_ini, y_ini, y_ref, u_prev=None, u_ref=None):
        """The condensed QP (in u only) solved with OSQP; same arguments and returns as
        :meth:`solve_uncondensed` (g, y and sigma_y recovered from the affine maps)."""
        ui, yi, yr, up, ur = self._args(u_ini, y_ini, y_ref, u_prev, u_ref)
        C = self.condense()
        v = self._condensed_vectors(ui, yi, yr, up, ur)
        self._osqp_c, res, dt = _solve_condensed_qp(self._osqp_c, C, v)
        self._status_check(res, "condensed")
        uu = res.x.copy()
        g = C["G_u"] @ uu + C["G_ini"] @ v["z_ini"] + C["G_ref"] @ yr
        return uu.reshape(self.N, self.m), {
            "g": g, "y": (self.data.Yf @ g).reshape(self.N, self.p),
            "sigma_y": (self.data.Yp @ g - yi).reshape(self.T_ini, self.p),
            "cost": self.cost(g, uu, yi, yr, ur), "status": res.info.status, "iter": res.info.iter,
            "status_polish": res.info.status_polish, "solve_time": dt}

    def condensed_nbytes(self, dtype=np.float32) -> dict:
        """Bytes of H and the maps the firmware needs (H, F_ini, F_ref, M, M_ini, M_ref) in ``dtype``."""
        C = self.condense()
        item = np.dtype(dtype).itemsize
        sizes = {k: int(C[k].size * item) for k in ("H", "F_ini", "F_ref", "F_uref", "M", "M_ini", "M_ref")}
        sizes["total_cost"] = sizes["H"] + sizes["F_ini"] + sizes["F_ref"]
        sizes["total_with_output_maps"] = sizes["total_cost"] + sizes["M"] + sizes["M_ini"] + sizes["M_ref"]
        return sizes


class IncrementalDeePC:
    """Offset-free DeePC: the DeePC problem (eq. 13, same weights and regularisers) on the input
    and output increments (:func:`incremental_data`; derivation in the module docstring), solved
    in the absolute inputs U with the same box and rate limits as :class:`DeePC`.

    Parameters as :class:`DeePC`; ``data`` is a DeePCData from :func:`incremental_data` or trials
    (absolute signals, differenced here). R weighs the input increments du. The past window is
    T_ini + 1 samples (``window``): T_ini increments need one more sample.

    Attributes: ``inner`` (the :class:`DeePC` on the increments, no bounds), ``data``, ``c``,
    ``window``.
    """

    def __init__(self, data, T_ini: int, N: int, Q, R, lambda_y: float, lambda_g: float, u_min, u_max,
                 du_max=None, r: int | None = None):
        if not isinstance(data, DeePCData):
            data = incremental_data(data, T_ini, N)
        self.inner = DeePC(data, T_ini, N, Q, R, lambda_y, lambda_g, u_min=None, u_max=None, r=r)
        self.data = self.inner.data
        self.T_ini, self.N, self.m, self.p, self.c = self.inner.T_ini, self.inner.N, self.inner.m, self.inner.p, \
            self.inner.c
        self.window = self.T_ini + 1
        self.lambda_y, self.lambda_g, self.Q, self.R = (self.inner.lambda_y, self.inner.lambda_g, self.inner.Q,
                                                        self.inner.R)
        m, Nh = self.m, self.N
        self.u_min, self.u_max = _input_box(u_min, u_max, m, Nh)
        self.du_max = _rate_limit(du_max, m, Nh)
        self.has_y_bounds = False
        self._cond = None
        self._osqp = None

    def condense(self) -> dict:
        """The absolute-input QP the firmware solves (cached).

        H (N m, N m), F_ini (N m, T_ini (m+p)), F_ref (N m, N p), F_prev (N m, m), F_uref
        (N m, N m; a reference on du, unused by the firmware): q = F_ini z_d + F_ref (y_r - 1 (x)
        y(t-1)) + F_prev u_prev; predicted y = 1 (x) y(t-1) + M U + M_prev u_prev + M_ini z_d +
        M_ref (y_r - 1 (x) y(t-1)); D, A_con ([I; D if du_max]), u_min, u_max, du_max, eig_H,
        cond_H; ``inner``: the increment form's condense().
        """
        if self._cond is not None:
            return self._cond
        Ci = self.inner.condense()
        m, Nm = self.m, self.N * self.m
        D = Ci["D"]
        e = np.zeros((Nm, m))
        e[:m] = np.eye(m)
        H = D.T @ Ci["H"] @ D
        H = 0.5 * (H + H.T)
        ev = np.linalg.eigvalsh(H)
        if not ev[0] > 0:
            raise ModelError(f"condensed Hessian is not positive definite (smallest eigenvalue {ev[0]:.3e})")
        blocks = [np.eye(Nm)] + ([D] if self.du_max is not None else [])
        self._cond = {"H": H, "F_ini": D.T @ Ci["F_ini"], "F_ref": D.T @ Ci["F_ref"], "F_prev": -D.T @ Ci["H"] @ e,
                      "F_uref": D.T @ Ci["F_uref"], "M": Ci["M"] @ D, "M_prev": -Ci["M"] @ e, "M_ini": Ci["M_ini"],
                      "M_ref": Ci["M_ref"], "D": D, "u_min": self.u_min, "u_max": self.u_max,
                      "du_max": self.du_max, "A_con": np.vstack(blocks), "eig_H": (float(ev[0]), float(ev[-1])),
                      "cond_H": float(ev[-1] / ev[0]), "inner": Ci}
        return self._cond

    def _args(self, u_win, y_win, y_ref, u_prev):
        m, p, W, Nh = self.m, self.p, self.window, self.N
        uw = _vec(u_win, m, W, "u_win").reshape(W, m)
        yw = _vec(y_win, p, W, "y_win").reshape(W, p)
        yr = _vec(y_ref, p, Nh, "y_ref", allow_constant=True)
        if u_prev is None:
            up = uw[-1].copy()
        else:
            up = np.asarray(u_prev, dtype=float).reshape(-1)
            if up.shape != (m,):
                raise ModelError(f"u_prev must have shape ({m},); got {np.shape(u_prev)}")
            if not np.all(np.isfinite(up)):
                raise DataError("u_prev has non-finite entries")
        z = np.concatenate([np.diff(uw, axis=0).reshape(-1), np.diff(yw, axis=0).reshape(-1)])
        r_dev = yr - np.tile(yw[-1], Nh)
        return z, r_dev, up, yw[-1]

    def qp_vectors(self, u_win, y_win, y_ref, u_prev=None) -> dict:
        """q (N m,), the bounds l, u of A_con's rows, z_d and the reference deviation for one step.
        u_win (T_ini + 1, m), y_win (T_ini + 1, p): u(t-T_ini-1) .. u(t-1), y(t-T_ini-1) .. y(t-1);
        u_prev: u(t-1) (default u_win[-1])."""
        z, r_dev, up, y_last = self._args(u_win, y_win, y_ref, u_prev)
        C = self.condense()
        q = C["F_ini"] @ z + C["F_ref"] @ r_dev + C["F_prev"] @ up
        lo, hi = [self.u_min], [self.u_max]
        if self.du_max is not None:
            a, b = _rate_bounds(self.du_max, self.m, up)
            lo.append(a)
            hi.append(b)
        return {"q": q, "l": np.concatenate(lo), "u": np.concatenate(hi), "z_ini": z, "r_dev": r_dev,
                "u_prev": up, "y_last": y_last}

    def solve(self, u_win, y_win, y_ref, u_prev=None):
        """The absolute-input QP (the firmware's) with OSQP: U (N, m) and info (y: the predicted
        outputs (N, p), du (N, m), status, iter, solve_time)."""
        C = self.condense()
        v = self.qp_vectors(u_win, y_win, y_ref, u_prev)
        self._osqp, res, dt = _solve_condensed_qp(self._osqp, C, v)
        DeePC._status_check(res, "offset-free")
        U = res.x.copy()
        y = (np.tile(v["y_last"], self.N) + C["M"] @ U + C["M_prev"] @ v["u_prev"] + C["M_ini"] @ v["z_ini"]
             + C["M_ref"] @ v["r_dev"])
        du = C["D"] @ U
        du[:self.m] -= v["u_prev"]
        return U.reshape(self.N, self.m), {"y": y.reshape(self.N, self.p), "du": du.reshape(self.N, self.m),
                                           "status": res.info.status, "iter": res.info.iter, "solve_time": dt}

    def solve_increments(self, u_win, y_win, y_ref, u_prev=None):
        """The same problem posed in the increments du (the increment form's condensed QP, the
        box as running-sum rows, the rate limit as a box on du), with OSQP: U (N, m) = u_prev +
        running sums of du. A cross-check of :meth:`solve` (tests), not used in a loop."""
        import osqp

        Ci = self.condense()["inner"]
        m, Nm = self.m, self.N * self.m
        z, r_dev, up, _ = self._args(u_win, y_win, y_ref, u_prev)
        q = Ci["F_ini"] @ z + Ci["F_ref"] @ r_dev
        S = np.kron(np.tril(np.ones((self.N, self.N))), np.eye(m))
        up_t = np.tile(up, self.N)
        rows, lo, hi = [S], [self.u_min - up_t], [self.u_max - up_t]
        if self.du_max is not None:
            rows.append(np.eye(Nm))
            lo.append(-self.du_max)
            hi.append(self.du_max)
        solver = osqp.OSQP()
        solver.setup(P=sp.triu(sp.csc_matrix(Ci["H"]), format="csc"), q=q, A=sp.csc_matrix(np.vstack(rows)),
                     l=np.concatenate(lo), u=np.concatenate(hi), **OSQP_SETTINGS)
        res = solver.solve(raise_error=False)
        DeePC._status_check(res, "offset-free (increments)")
        return (up_t + S @ res.x).reshape(self.N, m), {"du": res.x.reshape(self.N, m), "status": res.info.status}


# ----------------------------------------------------------------------------------------------
# training
# ----------------------------------------------------------------------------------------------

def _per_channel(v, k: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(k, float(a[0]))
    if a.shape != (k,):
        raise ModelError(f"{name} must be one value or {k} values (one per channel), got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{name} must be finite, got {a.tolist()}")
    return a


def fit_deepc(ds: Dataset, T_ini: int = 30, N: int = 45, r="auto", lambda_y: float = 1000.0,
                lambda_g: float = 300.0, Q=0.1, R=1e-5, u_min=None, u_max=None, du_max=None, outputs=None,
                n: int | None = None, truncate: int | None = None, incremental: bool = False):
    """DeePC from the training trials of ``ds``; returns (controller, settings, extra).

    Parameters
    ----------
    ds : Dataset
    T_ini, N : int          past and future lengths
    r : "auto", int or None SVD reduction to r columns; "auto": 200 (the paper) when the data
                            matrix has more than 200 rows and columns, else none; None / 0: none
    lambda_y, lambda_g : float > 0
    Q : scalar or (p,)      output weight;  R : scalar or (m,) input weight
    u_min, u_max : scalar, (m,) or None (None: the training inputs' range)
    du_max : scalar, (m,) or None (no rate limit)
    outputs : list of names / indices or None (all)
    n : int or None         state dimension for the persistency check (order T_ini + N + n)
    truncate : int or None  keep only the first ``truncate`` Hankel columns (plain truncation, the
                            paper's comparison for the SVD reduction; not with r)
    incremental : bool      the offset-free DeePC (host.control.deepc.IncrementalDeePC): the same
                            problem on the input and output increments; the header then has
                            SL_MODEL_DEEPC_INCREMENTAL 1 and the array F_prev

    Raises NotPersistentlyExcitingError (too little / too poor data, with the ranks), ModelError.
    """
    train = ds.train
    if not train:
        raise DataError("the dataset has no training trials")
    oi = select_outputs(ds, outputs)
    trials = [(tr.u, tr.y[:, oi]) for tr in train]
    m = ds.m
    data = (incremental_data if incremental else deepc_data)(trials, T_ini, N, n=n)
    rows, cols = data.H.shape
    r_given = r
    if truncate is not None:
        if r not in (None, 0, "auto"):
            raise ModelError("truncation and SVD reduction are alternatives: give --truncate or --r, not both")
        data = truncate_columns(data, truncate)
        r = None
    if r == "auto":
        r = PAPER_DEFAULTS["r"] if min(rows, cols) > PAPER_DEFAULTS["r"] else None
    elif r is not None and int(r) == 0:
        r = None
    u_all = np.vstack([tr.u for tr in train])
    lo = u_all.min(axis=0) if u_min is None else _per_channel(u_min, m, "u_min")
    hi = u_all.max(axis=0) if u_max is None else _per_channel(u_max, m, "u_max")
    dmax = None if du_max is None else _per_channel(du_max, m, "du_max")
    ctl = (IncrementalDeePC if incremental else DeePC)(data, T_ini, N, Q=Q, R=R, lambda_y=lambda_y,
                                                       lambda_g=lambda_g, u_min=lo, u_max=hi, du_max=dmax,
                                                       r=None if r is None else int(r))
    settings = {"T_ini": int(T_ini), "N": int(N), "r": None if r is None else int(r),
                "r_requested": r_given if r_given in (None, "auto") else int(r_given),
                "lambda_y": float(lambda_y), "lambda_g": float(lambda_g),
                "Q": np.asarray(Q, dtype=float).tolist(), "R": np.asarray(R, dtype=float).tolist(),
                "u_min": lo.tolist(), "u_max": hi.tolist(), "du_max": None if dmax is None else dmax.tolist(),
                "n_check": n, "truncate": None if truncate is None else int(truncate)}
    if incremental:
        settings["incremental"] = True
    extra = {"hankel_rows": int(rows), "hankel_columns": int(cols), "trial_columns": data.trial_columns,
             "train_trials": len(train), "output_index": oi,
             "pe_rank": None if data.pe is None else int(data.pe["rank"])}
    return ctl, settings, extra
