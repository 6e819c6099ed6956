"""Lagrangian operator inference (LOpInf): a second-order reduced model with structure.

Following Sharma & Kramer (Physica D 462, 2024), used by the ROM paper for the soft robot: the
positions are projected on a POD basis V (np, r), q = V^T (p - p_ref), and a linear second-order
model with unit mass matrix in those coordinates is fitted::

    q'' + D_damp q' + K q = B (u - u_ref) + c,     K = K^T > 0,  D_damp = D_damp^T >= 0

Positions p
    * full-state dataset, state = [positions; velocities]: by default the first n/2 state
      components are positions and the last n/2 their velocities. When the dataset's
      ``state_names`` pair every position with its velocity by name ("q0"/"qd0", "x"/"x_dot",
      "x"/"dx", "x"/"xdot", "x"/"x_d") those pairs are used instead. Explicit ``positions`` /
      ``velocities`` (state indices or names) override both. The recorded velocities are used
      only to estimate the state at a prediction's start point (``x_now``).
    * no full state (the real arm) or ``source="delay"``: the outputs and ``n_delays`` of their
      delays are the positions, p[k] = [y[k], y[k-1], ..., y[k-d]] (d = 0: the outputs alone).

Derivatives: second-order central differences on each trial's reduced positions, at its
interior samples: q'[k] = (q[k+1] - q[k-1]) / (2 dt), q''[k] = (q[k+1] - 2 q[k] + q[k-1]) / dt^2.
Under a zero-order hold the central second difference averages the acceleration over the two
intervals around k, so the regression pairs it with the averaged input (u[k-1] + u[k]) / 2.

Structure: the least-squares problem is solved exactly in the set of symmetric K and D_damp
(symmetric parametrisation, Tikhonov ``ridge`` on every entry). If that solution violates
K >= k_floor I or D_damp >= d_floor I (floors 1e-8 resp. 1e-12 times max(1, ||.||_2), so that
rounding never shows a negative eigenvalue), the convex constrained problem (least squares over
the cones, B and c free) is solved by a log-barrier interior-point method (damped Newton on
t f - log det(K - k_floor I) - log det(D_damp - d_floor I), t *= 10 until the duality gap is
1e-10 of the objective). So K is symmetric positive definite and D_damp symmetric positive
semi-definite by construction, for every fit.

Discretisation: exact zero-order hold on u of the first-order form [q; q'] via the matrix
exponential, giving (A, B) for the MPC; y = C [q; q'] + y_ref by least squares on the
training samples (central-difference velocities). The constant c is folded into the operating
point (the static equilibrium q_e = K^{-1} c).

State estimate (the returned model is a :class:`~host.learn.snapshots.SnapshotModel`, x = W^T
(z - z_ref), W (nz, 2r)): full state: q from the positions of ``x_now``, q' from its velocities;
outputs: from the history, either (``velocity="model"``, the default, n_past = d + 1) the
velocity the discrete model itself implies from q[k-1], q[k] and u[k-1] (a model-consistent
two-point difference: exact for data from a linear second-order system, and on the real arm
0.065 cm instead of 0.070 cm RMSE at one step), or (``velocity="fd"``, n_past = d + 2) the
second-order backward difference (3 q[k] - 4 q[k-1] + q[k-2]) / (2 dt).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from host.learn.datasets import Dataset
from host.learn.errors import DataError, ModelError
from host.learn.lti import DiscreteLTI
from host.learn.opinf import check_excitation, pod_basis, ridge_lstsq
from host.learn.snapshots import SnapshotModel, pick_source

#: Cap on the default r (2r states): the constrained fit's cost grows like r^6 (an explicit r is not capped).
R_MAX_DEFAULT = 20
#: K >= K_FLOOR_REL * max(1, ||K_ls||_2) I (the stiffness floor that makes K definite).
K_FLOOR_REL = 1e-8
#: D_damp >= D_FLOOR_REL * max(1, ||D_ls||_2) I where the cone binds (so that rounding after the
#: projection never shows a negative eigenvalue).
D_FLOOR_REL = 1e-12


class LagrangianModel(SnapshotModel):
    """A :class:`SnapshotModel` that also carries the second-order operators.

    Attributes
    ----------
    K : ndarray (r, r)          stiffness, symmetric positive definite
    D_damp : ndarray (r, r)     damping, symmetric positive semi-definite
    B_cont : ndarray (r, m)     continuous input matrix (q'' = -K q - D_damp q' + B_cont du)
    V_pos : ndarray (np, r)     POD basis of the positions
    p_ref : ndarray (np,)       position operating point (static equilibrium at u_ref)
    """

    def __init__(self, *args, K, D_damp, B_cont, V_pos, p_ref, **kw):
        super().__init__(*args, **kw)
        self.K, self.D_damp, self.B_cont = K, D_damp, B_cont
        self.V_pos, self.p_ref = V_pos, p_ref

    def continuous_eigenvalues(self) -> np.ndarray:
        """Eigenvalues of [[0, I], [-K, -D_damp]], shape (2r,)."""
        r = self.K.shape[0]
        Ac = np.block([[np.zeros((r, r)), np.eye(r)], [-self.K, -self.D_damp]])
        return np.linalg.eigvals(Ac)

    def extra_arrays(self) -> dict:
        return {**super().extra_arrays(), "K": self.K, "D_damp": self.D_damp, "B_cont": self.B_cont,
                "V_pos": self.V_pos, "p_ref": self.p_ref}


# -- positions ------------------------------------------------------------------------------------

_VEL_PATTERNS = (lambda a: a + "_dot", lambda a: a + "dot", lambda a: a + "_d", lambda a: "d" + a,
                 lambda a: re.sub(r"^([A-Za-z_]+)", r"\1d", a))


def _resolve(idx, names: list[str], n: int, what: str) -> list[int]:
    out = []
    for i in idx:
        if isinstance(i, str):
            if i not in names:
                raise DataError(f"{what}: state name {i!r} is not in the dataset's state_names {names}")
            out.append(names.index(i))
        else:
            if not 0 <= int(i) < n:
                raise DataError(f"{what}: state index {i} out of range (state dimension {n})")
            out.append(int(i))
    return out


def position_layout(ds: Dataset, positions=None, velocities=None) -> tuple[list[int], list[int], str]:
    """(position indices, velocity indices, how they were chosen) in the dataset's full state."""
    n = ds.trials[0].x.shape[1]
    names = list(ds.state_names) if len(ds.state_names) == n else []
    if positions is not None:
        pos = _resolve(positions, names, n, "positions")
        if velocities is None:
            vel = []
            for i in pos:
                cands = [f(names[i]) for f in _VEL_PATTERNS] if names else []
                hit = [names.index(c) for c in cands if c in names]
                if not hit:
                    raise DataError(f"positions given, but no velocity of state {i} found by name: "
                                    "pass velocities= (state indices or names) too")
                vel.append(hit[0])
        else:
            vel = _resolve(velocities, names, n, "velocities")
        how = "given"
    else:
        pos = vel = None
        if names:
            pairs = {}
            for i, a in enumerate(names):
                for f in _VEL_PATTERNS:
                    b = f(a)
                    if b in names and b != a:
                        pairs[i] = names.index(b)
                        break
            if pairs and 2 * len(pairs) == n and not set(pairs) & set(pairs.values()):
                pos, vel, how = list(pairs), list(pairs.values()), "state_names"
        if pos is None:
            if n % 2:
                raise DataError(f"the state has odd dimension {n}, so it is not [positions; velocities]: "
                                "pass positions= and velocities= (state indices or names)")
            pos, vel, how = list(range(n // 2)), list(range(n // 2, n)), "first half of the state"
    if len(pos) != len(vel) or not pos:
        raise DataError(f"need as many velocities as positions (got {len(pos)} and {len(vel)})")
    if set(pos) & set(vel) or len(set(pos)) != len(pos) or len(set(vel)) != len(vel):
        raise DataError("positions and velocities must be distinct state components")
    return pos, vel, how


def _trial_positions(tr, src: str, pos: list[int], d: int) -> np.ndarray:
    """Positions p[k] of one trial, (M, np): x[:, pos] (full) or [y[k..k-d]] for k = d..N-1."""
    if src == "full":
        return tr.x[:, pos]
    N = len(tr.y)
    return np.hstack([tr.y[d - i: N - i] for i in range(d + 1)])


# -- the constrained regression -------------------------------------------------------------------

def _sym_param(r: int, q: int) -> sp.csr_matrix:
    """P with vec(Theta) = P theta, Theta (r, q) = [K, D, rest], K and D symmetric (column-major vec)."""
    rows, cols = [], []
    t = 0
    for blk in (0, 1):
        for i in range(r):
            for j in range(i, r):
                for (a, b) in {(i, j), (j, i)}:
                    rows.append((blk * r + b) * r + a)   # Theta[a, blk*r + b]
                    cols.append(t)
                t += 1
    for col in range(2 * r, q):
        for a in range(r):
            rows.append(col * r + a)
            cols.append(t)
            t += 1
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(r * q, t))


def _barrier_newton(Nm, rhs, theta, P, r, fk, fd, f_const, tol, max_iter):
    """min theta^T Nm theta - 2 rhs^T theta s.t. K(theta) > fk I, D(theta) > fd I (log barrier).

    theta = [vech K, vech D, rest] as in :func:`_sym_param`; the start is the symmetric least
    squares solution, moved into the cone. Path following: minimise t f - log det(K - fk I) -
    log det(D - fd I) by damped Newton steps, t *= 10, until the duality gap 2r / t is below
    ``tol`` times the objective. Returns (theta, Newton steps).
    """
    nk = r * (r + 1) // 2
    PK = P[:r * r, :nk].toarray()                         # vech -> vec of one symmetric block
    I = np.eye(r)

    def blocks(th):
        v = P[:2 * r * r] @ th
        return v[:r * r].reshape((r, r), order="F") - fk * I, v[r * r:].reshape((r, r), order="F") - fd * I

    def logdet(X):
        try:
            Lc = np.linalg.cholesky(X)
        except np.linalg.LinAlgError:
            return None
        return 2.0 * np.sum(np.log(np.diag(Lc)))

    def f(th):
        return float(th @ (Nm @ th) - 2 * rhs @ th + f_const)

    # strictly feasible start: clip the eigenvalues of the LS blocks above the floors
    th = theta.copy()
    for b, fl in ((0, fk), (1, fd)):
        X = blocks(th)[b] + fl * I
        w, E = np.linalg.eigh(0.5 * (X + X.T))
        margin = 1e-2 * max(np.abs(w).max(), fl, 1e-300)
        Xc = (E * np.maximum(w, fl + margin)) @ E.T
        th[b * nk:(b + 1) * nk] = Xc[np.triu_indices(r)]   # vech order of _sym_param
    nu = 2.0 * r
    f_ls = f(theta)                                       # the unconstrained symmetric optimum (a lower bound)
    t = nu / max(f(th) - f_ls, 1e-12 * max(abs(f_ls), 1.0))
    steps = 0
    while True:
        for _ in range(100):                              # centering
            Xk, Xd = blocks(th)
            iK, iD = np.linalg.inv(Xk), np.linalg.inv(Xd)
            iK, iD = 0.5 * (iK + iK.T), 0.5 * (iD + iD.T)
            g = t * (2 * (Nm @ th) - 2 * rhs)
            g[:nk] -= PK.T @ iK.ravel(order="F")
            g[nk:2 * nk] -= PK.T @ iD.ravel(order="F")
            Hs = 2 * t * Nm
            Hs[:nk, :nk] += PK.T @ np.kron(iK, iK) @ PK
            Hs[nk:2 * nk, nk:2 * nk] += PK.T @ np.kron(iD, iD) @ PK
            Hs = 0.5 * (Hs + Hs.T)
            try:
                step = -np.linalg.solve(Hs, g)
            except np.linalg.LinAlgError:                 # rounding near the boundary: eigen-solve
                w, E = np.linalg.eigh(Hs)
                w = np.maximum(w, 1e-14 * w[-1])
                step = -(E @ ((E.T @ g) / w))
            dec = float(-g @ step)
            steps += 1
            if dec / 2 <= 1e-10 or steps >= max_iter:
                break
            # damped step; f differences in closed form (no cancellation of t f at large t)
            lk0, ld0 = logdet(Xk), logdet(Xd)
            gf = 2 * (Nm @ th - rhs)
            a, accepted = 1.0, False
            while a > 1e-12:
                dl = a * step
                lk, ld = logdet(blocks(th + dl)[0]), logdet(blocks(th + dl)[1])
                if lk is not None and ld is not None:
                    dphi = t * float(gf @ dl + dl @ (Nm @ dl)) - (lk - lk0) - (ld - ld0)
                    if dphi <= -0.25 * a * dec:
                        accepted = True
                        break
                a *= 0.5
            if not accepted:
                break
            th = th + dl
        if nu / t <= tol * max(f(th), 1e-300) or steps >= max_iter:
            return th, steps
        t *= 10.0


def second_order_lstsq(Q: np.ndarray, Qd: np.ndarray, Qdd: np.ndarray, U: np.ndarray, ridge: float,
                       max_iter: int = 500, tol: float = 1e-10) -> dict:
    """Fit Qdd ~ -Q K - Qd D + U B^T + c with K = K^T >= floor I and D = D^T >= 0.

    Parameters
    ----------
    Q, Qd, Qdd : ndarray, shape (N, r)   reduced positions, velocities, accelerations
    U : ndarray, shape (N, m)            inputs (deviations)
    ridge : float                        Tikhonov weight on every entry of [K, D, B, c]

    Returns
    -------
    dict with K (r, r), D (r, r), B (r, m), c (r,), k_floor, constrained (bool), iterations.
    """
    N, r = Q.shape
    m = U.shape[1]
    Phi = np.hstack([-Q, -Qd, U, np.ones((N, 1))])       # (N, q)
    q = Phi.shape[1]
    # block-scalar column scaling keeps the cones invariant and conditions the problem
    rms = lambda a: float(np.sqrt(np.mean(a ** 2))) or 1.0  # noqa: E731
    s = np.concatenate([np.full(r, 1 / rms(Q)), np.full(r, 1 / rms(Qd)),
                        [1 / rms(U[:, j]) for j in range(m)], [1.0]])
    Ps = Phi * s                                         # (N, q)
    G = Ps.T @ Ps + ridge * np.diag(s ** 2)              # ridge on the unscaled entries
    H = Qdd.T @ Ps                                       # (r, q)

    # exact least squares over symmetric K, D: vec(Theta~ G) = (G kron I_r) vec(Theta~)
    P = _sym_param(r, q)
    Gk = sp.kron(sp.csr_matrix(G), sp.identity(r, format="csr"), format="csr")
    Nm = (P.T @ Gk @ P).toarray()
    rhs = P.T @ H.ravel(order="F")
    theta = np.linalg.solve(Nm, rhs)
    Th = (P @ theta).reshape((r, q), order="F")

    def unscale(T):
        Tu = T * s
        return Tu[:, :r], Tu[:, r:2 * r], Tu[:, 2 * r:2 * r + m], Tu[:, -1]

    K, D, B, c = unscale(Th)
    k_floor = K_FLOOR_REL * max(1.0, float(np.linalg.norm(K, 2)))
    d_floor = D_FLOOR_REL * max(1.0, float(np.linalg.norm(D, 2)))
    iters, constrained = 0, False
    if np.linalg.eigvalsh(K).min() < k_floor or np.linalg.eigvalsh(D).min() < d_floor:
        constrained = True
        theta, iters = _barrier_newton(Nm, rhs, theta, P, r, k_floor / s[0], d_floor / s[r],
                                       float(np.sum(Qdd ** 2)), tol, max_iter)
        K, D, B, c = unscale((P @ theta).reshape((r, q), order="F"))
    K, D = 0.5 * (K + K.T), 0.5 * (D + D.T)
    return {"K": K, "D": D, "B": B, "c": c, "k_floor": k_floor, "d_floor": d_floor, "constrained": constrained,
            "iterations": iters}


def discretize_zoh(K: np.ndarray, D: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH discretisation of [q; q']' = [[0, I], [-K, -D]] [q; q'] + [0; B] u -> (A (2r, 2r), Bd (2r, m))."""
    r, m = B.shape
    n = 2 * r
    M = np.zeros((n + m, n + m))
    M[:r, r:n] = np.eye(r)
    M[r:n, :r] = -K
    M[r:n, r:n] = -D
    M[r:n, n:] = B
    E = sla.expm(M * dt)
    return E[:n, :n], E[:n, n:]


# -- the estimator --------------------------------------------------------------------------------

def fit_lopinf(ds: Dataset, r: int | None = None, source: str | None = None, n_delays: int = 2,
               ridge: float = 1e-6, velocity: str = "model", positions: Sequence | None = None,
               velocities: Sequence | None = None) -> LagrangianModel:
    """Lagrangian operator inference on the training trials of ``ds``.

    Parameters
    ----------
    ds : Dataset
        Validated here (non-finite samples, mismatched lengths -> DataError naming trial and field).
    r : int or None
        POD dimension of the positions (the model has 2r states). None: smallest r capturing
        99.99 % of the centred positions' energy, capped at their rank and at 20; an explicit r
        beyond the positions' dimension, count or rank is refused (DataError).
    source : {"full", "delay"} or None
        "full" (default with a full state): positions from the state. "delay" (default without
        one, e.g. the real arm): the outputs and ``n_delays`` delays are the positions.
    n_delays : int
        d for the output positions p[k] = [y[k..k-d]] (ignored for "full").
    ridge : float
        Tikhonov weight on [K, D_damp, B, c] and on the output map.
    velocity : {"model", "fd"}
        How the output-based state estimate gets q' at the start point: implied by the discrete
        model from q[k-1], q[k], u[k-1] (default), or a 2nd-order backward difference.
    positions, velocities : sequence of int or str, optional
        State components (indices or state_names) that are positions and their velocities
        (full source only; default: by state_names, else first / second half of the state).

    Returns
    -------
    LagrangianModel
        method "lopinf"; 2r states [q; q'], lti (A (2r, 2r), B (2r, m), C (p, 2r), D = 0);
        K, D_damp, B_cont; meta {"state_source": "full" | "delay", "position_source", ...}.
    """
    ds.validate()
    src = pick_source(ds, source)
    if velocity not in ("model", "fd"):
        raise DataError(f"velocity must be 'model' or 'fd' (got {velocity!r})")
    d = int(n_delays) if src == "delay" else 0
    if d < 0:
        raise DataError(f"n_delays must be >= 0 (got {n_delays})")
    dt = float(ds.dt)
    if src == "full":
        pos, vel, how = position_layout(ds, positions, velocities)
        pos_desc = f"state components {pos} ({how}); velocities {vel}"
    else:
        if positions is not None or velocities is not None:
            raise DataError("positions=/velocities= select state components: they need source='full'")
        pos, vel, how = [], [], ""
        pos_desc = (f"outputs y as positions, with {d} delays: p[k] = [y[k..k-{d}]]" if d
                    else "outputs y as positions (no full state)")

    # positions, central differences, averaged inputs, per trial
    Ps, Pc, Pd, Pdd, Us, Ys = [], [], [], [], [], []
    for i, tr in enumerate(ds.train):
        if src == "delay" and len(tr.y) < d + 3:
            raise DataError(f"trial {tr.name or i}: {len(tr.y)} samples is too few for {d} delays and "
                            f"central differences (need at least {d + 3}); drop the trial or lower n_delays")
        if src == "full" and len(tr.t) < 3:
            raise DataError(f"trial {tr.name or i}: {len(tr.t)} samples is too few for central differences "
                            "(need at least 3)")
        P = _trial_positions(tr, src, pos, d)            # (M, np)
        off = 0 if src == "full" else d
        u, y = tr.u[off:], tr.y[off:]
        Ps.append(P)
        Pc.append(P[1:-1])
        Pd.append((P[2:] - P[:-2]) / (2 * dt))
        Pdd.append((P[2:] - 2 * P[1:-1] + P[:-2]) / dt ** 2)
        Us.append(0.5 * (u[:-2] + u[1:-1]))
        Ys.append(y[1:-1])
    Pall = np.vstack(Ps)
    Pc, Pd, Pdd, Ub, Y = (np.vstack(a) for a in (Pc, Pd, Pdd, Us, Ys))
    Nn, npos = Pc.shape
    m, p = Ub.shape[1], Y.shape[1]

    p_mean = Pall.mean(axis=0)
    u_ref = Ub.mean(axis=0)
    what = "position" if src == "full" else "output-position"
    V, s, r = pod_basis(Pall - p_mean, r, what, r_max=R_MAX_DEFAULT)
    Q, Qd, Qdd = (Pc - p_mean) @ V, Pd @ V, Pdd @ V
    dU = Ub - u_ref
    labels = [f"q{i}" for i in range(r)] + [f"q'{i}" for i in range(r)] + [f"u{j}" for j in range(m)] + ["1"]
    cond = check_excitation(np.hstack([Q, Qd, dU, np.ones((Nn, 1))]), labels,
                            f"lopinf on {Nn} samples", ds.input_names, m, 2 * r)

    fit = second_order_lstsq(Q, Qd, Qdd, dU, ridge)
    K, Dd, Bc, c = fit["K"], fit["D"], fit["B"], fit["c"]
    wK, wD = np.linalg.eigvalsh(K), np.linalg.eigvalsh(Dd)
    if not (wK.min() > 0 and wD.min() >= 0):  # guaranteed by construction; never return a bad model
        raise ModelError(f"lopinf: structure lost (min eig K {wK.min():.3g}, D_damp {wD.min():.3g})")
    q_e = np.linalg.solve(K, c)                          # static equilibrium at u_ref
    A, Bd = discretize_zoh(K, Dd, Bc, dt)

    # output map from [q - q_e; q'] (+ constant)
    X = np.hstack([Q - q_e, Qd])
    Wy = ridge_lstsq(np.hstack([X, np.ones((Nn, 1))]), Y, ridge).T
    C, y_ref = Wy[:, :2 * r], Wy[:, -1]
    lti = DiscreteLTI(A, Bd, C, np.zeros((p, m)), dt)
    p_ref = p_mean + V @ q_e

    # state map x = W^T (z - z_ref) on the snapshot z the model estimates from
    if src == "full":
        n = ds.trials[0].x.shape[1]
        Wm = np.zeros((n, 2 * r))
        Wm[pos, :r] = V
        Wm[vel, r:] = V
        z_ref = np.zeros(n)
        z_ref[pos] = p_ref
        n_snap = 0
    else:
        Wm, z_ref, n_snap = _delay_state_map(V, p_ref, u_ref, A, Bd, d, p, m, dt, velocity)

    energy = float(np.sum(s[:r] ** 2) / np.sum(s ** 2))
    meta = {
        "state_source": src,
        "n_delays": n_snap,
        "position_delays": d,
        "position_source": pos_desc,
        "r": r,
        "n_states": 2 * r,
        "pod_energy": energy,
        "ridge": float(ridge),
        "velocity_estimate": "state velocities (x_now)" if src == "full" else velocity,
        "derivatives": "central differences on reduced positions (2nd order); inputs averaged (u[k-1]+u[k])/2",
        "structure": "q'' + D_damp q' + K q = B (u - u_ref), M = I; K = K^T > 0, D_damp = D_damp^T >= 0; "
                     "symmetric least squares, log-barrier Newton when the constraints bind",
        "constraints_active": bool(fit["constrained"]),
        "newton_steps": int(fit["iterations"]),
        "k_floor": fit["k_floor"],
        "K_eig_min": float(wK.min()),
        "D_damp_eig_min": float(wD.min()),
        "discretization": "exact zero-order hold (matrix exponential)",
        "regression_condition": cond,
        "n_train_trials": len(ds.train),
        "n_samples": Nn,
    }
    if src == "delay":
        meta["note"] = ("no full state used: the outputs" + (f" and {d} delays" if d else "")
                        + " are the positions; the state is estimated from the output history")
    return LagrangianModel("lopinf", lti, Wm, z_ref, src, n_snap, u_ref=u_ref, y_ref=y_ref, meta=meta,
                           K=K, D_damp=Dd, B_cont=Bc, V_pos=V, p_ref=p_ref)


def _delay_state_map(V, p_ref, u_ref, A, Bd, d, p, m, dt, velocity):
    """W (nz, 2r), z_ref (nz,) and the snapshot delays d' with x = W^T (z - z_ref), z the delay
    vector [y[k..k-d'], u[k-1..k-d']] (see :func:`host.learn.snapshots.delay_vector`)."""
    r = V.shape[1]
    dp = d + 2 if velocity == "fd" else d + 1
    nz = p * (dp + 1) + m * dp

    def S(j):  # (np, nz) selects p[k-j] = [y[k-j..k-j-d]]
        M = np.zeros((p * (d + 1), nz))
        M[:, j * p:(j + d + 1) * p] = np.eye(p * (d + 1))
        return M

    Su1 = np.zeros((m, nz))                              # selects u[k-1]
    Su1[:, p * (dp + 1): p * (dp + 1) + m] = np.eye(m)
    # x = L z + l0 with q[k-j] = V^T (S_j z - p_ref)
    Lq0, lq0 = V.T @ S(0), -V.T @ p_ref
    if velocity == "fd":
        Lv = V.T @ (3 * S(0) - 4 * S(1) + S(2)) / (2 * dt)
        lv = np.zeros(r)                                 # 3 - 4 + 1 = 0: the reference cancels
    else:
        Aqq, Aqv, Avq, Avv = A[:r, :r], A[:r, r:], A[r:, :r], A[r:, r:]
        Bq, Bv = Bd[:r], Bd[r:]
        iAqv = np.linalg.inv(Aqv)
        Lq1, lq1 = V.T @ S(1), -V.T @ p_ref
        # v[k-1] = Aqv^-1 (q[k] - Aqq q[k-1] - Bq du[k-1]);  v[k] = Avq q[k-1] + Avv v[k-1] + Bv du[k-1]
        Lvm = iAqv @ (Lq0 - Aqq @ Lq1 - Bq @ Su1)
        lvm = iAqv @ (lq0 - Aqq @ lq1 + Bq @ u_ref)
        Lv = Avq @ Lq1 + Avv @ Lvm + Bv @ Su1
        lv = Avq @ lq1 + Avv @ lvm - Bv @ u_ref
    L = np.vstack([Lq0, Lv])                             # (2r, nz)
    l0 = np.concatenate([lq0, lv])
    z_ref, *_ = np.linalg.lstsq(L, -l0, rcond=None)      # L z_ref = -l0 (L has full row rank)
    if np.linalg.norm(L @ z_ref + l0) > 1e-9 * (1 + np.linalg.norm(l0)):
        raise ModelError("lopinf: the state map has no consistent operating point (rank-deficient)")
    return L.T.copy(), z_ref, dp
