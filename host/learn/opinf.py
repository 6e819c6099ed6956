"""Discrete linear operator inference with input (OpInf), on a POD basis of the snapshots.

The snapshots z[k] are the dataset's full state where it has one, else the outputs and their
delays (:mod:`host.learn.snapshots`). With the snapshot mean z_ref, the input mean u_ref and a
POD basis V (nz, r) of the centred snapshots, the reduced coordinates x[k] = V^T (z[k] - z_ref)
are fitted by Tikhonov-regularised least squares to::

    x[k+1] = A x[k] + B (u[k] - u_ref) + c          (the opinf package's "cAB" structure)
    y[k]   = C x[k] + D (u[k] - u_ref) + y0         (D = 0 unless feedthrough=True)

i.e. ``min ||[X, dU, 1] [A, B, c]^T - X_next||_F^2 + ridge ||[A, B, c]||_F^2`` (the same problem
as ``opinf.lstsq.L2Solver(regularizer=sqrt(ridge))``). The constant c is then folded into the
operating point: x_e = (I - A)^{-1} c moves z_ref to z_ref + V x_e and y0 to y_ref = y0 + C x_e,
so that the returned model is the plain LTI x[k+1] = A x[k] + B (u[k] - u_ref) of
:class:`~host.learn.model.LinearModel`.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from host.learn.datasets import Dataset
from host.learn.errors import DataError, NotPersistentlyExcitingError
from host.learn.lti import DiscreteLTI
from host.learn.snapshots import SnapshotModel, pick_source, snapshot_pairs

#: Default POD energy: smallest r with sum(s[:r]^2) / sum(s^2) >= ENERGY.
ENERGY = 0.9999
#: Cap on the default r (an explicit r is not capped): the firmware's solver is sized by r.
R_MAX_DEFAULT = 50
#: Relative singular value below which a regression matrix counts as rank deficient.
EXCITATION_TOL = 1e-10


def pod_basis(Zc: np.ndarray, r: int | None, what: str, energy: float = ENERGY,
              r_max: int = R_MAX_DEFAULT) -> tuple[np.ndarray, np.ndarray, int]:
    """POD basis of centred snapshots.

    Parameters
    ----------
    Zc : ndarray, shape (K, nz)
        Centred snapshots, one per row.
    r : int or None
        Basis dimension; None picks the smallest r capturing ``energy`` of sum(s^2), capped
        at the numerical rank and at ``r_max``.
    what : str
        What the snapshots are (for error messages).

    Returns
    -------
    V : ndarray, shape (nz, r)   orthonormal columns (left singular vectors of Zc^T)
    s : ndarray, shape (min(K, nz),)   singular values of Zc, descending
    r : int
    """
    K, nz = Zc.shape
    if r is not None:
        r = int(r)
        if r < 1:
            raise DataError(f"r must be >= 1 (got {r})")
        if r > nz:
            raise DataError(f"r={r} exceeds the dimension of the {what} ({nz}): ask for r <= {nz}")
        if r > K:
            raise DataError(f"r={r} exceeds the number of {what} snapshots ({K}): ask for r <= {K} "
                            "or add training data")
    # thin SVD through the R factor (K >> nz is the usual shape: much faster, equally accurate)
    _, s, Wt = np.linalg.svd(np.linalg.qr(Zc, mode="r") if K > nz else Zc, full_matrices=False)
    if s.size == 0 or s[0] == 0.0:
        raise DataError(f"the {what} snapshots are all equal: there is nothing to fit")
    rank = int(np.sum(s > s[0] * max(K, nz) * np.finfo(float).eps))
    if r is None:
        cum = np.cumsum(s ** 2) / np.sum(s ** 2)
        r = int(np.searchsorted(cum, energy)) + 1
        r = max(1, min(r, rank, r_max))
    elif r > rank:
        raise DataError(f"r={r} exceeds what the data supports: the {what} snapshots span only "
                        f"{rank} dimensions (numerical rank); ask for r <= {rank}")
    return Wt[:r].T.copy(), s, r


def check_excitation(Phi: np.ndarray, labels: list[str], what: str, input_names: list[str] | None = None,
                     n_inputs: int = 0, first_input: int = 0) -> float:
    """Refuse a rank-deficient regression matrix; returns its column-normalised condition number.

    Parameters
    ----------
    Phi : ndarray, shape (K, q)   regression matrix (rows = samples)
    labels : list of str, length q   what each column is (for the message)
    n_inputs, first_input : int   the input columns are Phi[:, first_input:first_input + n_inputs]
    """
    K, q = Phi.shape
    if K < q:
        raise NotPersistentlyExcitingError(
            f"{what}: {K} samples for {q} unknowns per equation ({', '.join(labels[:3])}, ...): "
            f"add training data (at least {q} samples) or lower r / n_delays")
    norms = np.linalg.norm(Phi, axis=0)
    for j in range(first_input, first_input + n_inputs):
        col = Phi[:, j]
        if norms[j] <= 1e-12 * (1.0 + np.max(np.abs(col))) or np.ptp(col) <= 1e-12 * (1.0 + np.max(np.abs(col))):
            i = j - first_input
            name = input_names[i] if input_names and i < len(input_names) else f"u{i}"
            raise NotPersistentlyExcitingError(
                f"{what}: input channel {i} ({name}) is constant over the training trials, so its "
                "effect cannot be identified: excite every input (e.g. random babbling) or drop the channel")
    zero = norms == 0.0
    if zero.any():
        j = int(np.argmax(zero))
        raise NotPersistentlyExcitingError(f"{what}: regressor {labels[j]} is identically zero")
    s = np.linalg.svd(np.linalg.qr(Phi / norms, mode="r"), compute_uv=False)
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    if not s[-1] > EXCITATION_TOL * s[0]:
        rank = int(np.sum(s > EXCITATION_TOL * s[0]))
        raise NotPersistentlyExcitingError(
            f"{what}: the regression matrix [{', '.join(_short(labels))}] has rank {rank} < {q} "
            f"(condition number {cond:.3g}): the inputs do not excite the reduced state independently; "
            "use richer inputs (random, independent per channel) or lower r")
    return cond


def _short(labels: list[str]) -> list[str]:
    return labels if len(labels) <= 8 else labels[:3] + ["..."] + labels[-3:]


def ridge_lstsq(Phi: np.ndarray, T: np.ndarray, ridge: float) -> np.ndarray:
    """argmin_W ||Phi W - T||_F^2 + ridge ||W||_F^2; Phi (K, q), T (K, t) -> W (q, t)."""
    if ridge < 0 or not np.isfinite(ridge):
        raise DataError(f"ridge must be a finite number >= 0 (got {ridge})")
    q = Phi.shape[1]
    if ridge > 0:
        Phi = np.vstack([Phi, np.sqrt(ridge) * np.eye(q)])
        T = np.vstack([T, np.zeros((q, T.shape[1]))])
    if Phi.shape[0] > q:
        # one QR of [Phi, T]: R11 W = R12 is the least-squares solution (R11 = R of Phi)
        R = np.linalg.qr(np.hstack([Phi, T]), mode="r")
        d = np.abs(np.diag(R[:q, :q]))
        if d.min() > 1e-13 * d.max():
            return sla.solve_triangular(R[:q, :q], R[:q, q:])
    W, *_ = np.linalg.lstsq(Phi, T, rcond=None)
    return W


def fold_offset(A: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, float]:
    """x_e with (I - A) x_e = c (least squares if I - A is singular) and the residual norm."""
    M = np.eye(A.shape[0]) - A
    x_e, *_ = np.linalg.lstsq(M, c, rcond=None)
    return x_e, float(np.linalg.norm(M @ x_e - c))


def fit_opinf(ds: Dataset, r: int | None = None, source: str | None = None, n_delays: int = 2,
              ridge: float = 1e-6, feedthrough: bool = False) -> SnapshotModel:
    """Discrete linear operator inference with input on the training trials of ``ds``.

    Parameters
    ----------
    ds : Dataset
        Validated here (non-finite samples, mismatched lengths -> DataError naming trial and field).
    r : int or None
        POD basis dimension. None: the smallest r capturing 99.99 % of the centred snapshots'
        energy, capped at their numerical rank and at 50. An explicit r is honoured, or refused
        (DataError) when it exceeds the snapshot dimension, the snapshot count or their rank.
    source : {"full", "delay"} or None
        Snapshots: the full state x (default where the dataset has one), or outputs and their
        delays z[k] = [y[k..k-d], u[k-1..k-d]] (default otherwise, e.g. the real arm).
    n_delays : int
        d for source="delay" (ignored for "full").
    ridge : float
        Tikhonov weight on ||[A, B, c]||_F^2 and on ||[C, (D), y0]||_F^2 (absolute; the opinf
        package's L2Solver regularizer is sqrt(ridge)).
    feedthrough : bool
        Fit D in y = C x + D u (default False: D = 0, a strictly proper sampled system).

    Returns
    -------
    SnapshotModel
        method "opinf"; state x = V^T (z - z_ref), V (nz, r); lti (A (r, r), B (r, m), C (p, r),
        D (p, m)); meta {"state_source": "full" | "delay", "r", "pod_energy", "ridge", ...}.
    """
    ds.validate()
    src = pick_source(ds, source)
    d = int(n_delays) if src == "delay" else 0
    if d < 0:
        raise DataError(f"n_delays must be >= 0 (got {n_delays})")
    Z, Zn, U, Y, _ = snapshot_pairs(ds.train, src, d)
    K, nz = Z.shape
    m, p = U.shape[1], Y.shape[1]
    what = "state" if src == "full" else f"delay-vector ({d} delays)"

    z_ref = Z.mean(axis=0)
    u_ref = U.mean(axis=0)
    V, s, r = pod_basis(Z - z_ref, r, what)
    X = (Z - z_ref) @ V                     # (K, r)
    Xn = (Zn - z_ref) @ V                   # (K, r)
    dU = U - u_ref                          # (K, m)
    ones = np.ones((K, 1))
    Phi = np.hstack([X, dU, ones])          # (K, r + m + 1)
    labels = [f"x{i}" for i in range(r)] + [f"u{j}" for j in range(m)] + ["1"]
    cond = check_excitation(Phi, labels, f"opinf on {K} snapshot pairs", ds.input_names, m, r)

    Theta = ridge_lstsq(Phi, Xn, ridge).T   # (r, r + m + 1) = [A, B, c]
    A, B, c = Theta[:, :r], Theta[:, r:r + m], Theta[:, -1]
    x_e, off_res = fold_offset(A, c)

    Psi = np.hstack([X, dU, ones]) if feedthrough else np.hstack([X, ones])
    W = ridge_lstsq(Psi, Y, ridge).T         # (p, r [+ m] + 1)
    C = W[:, :r]
    D = W[:, r:r + m] if feedthrough else np.zeros((p, m))
    y0 = W[:, -1]

    lti = DiscreteLTI(A, B, C, D, ds.dt)
    energy = float(np.sum(s[:r] ** 2) / np.sum(s ** 2))
    meta = {
        "state_source": src,
        "n_delays": d,
        "r": r,
        "snapshot_dim": nz,
        "pod_energy": energy,
        "ridge": float(ridge),
        "feedthrough": bool(feedthrough),
        "n_train_trials": len(ds.train),
        "n_pairs": K,
        "regression_condition": cond,
        "offset_residual": off_res,
        "structure": "x[k+1] = A x[k] + B (u[k] - u_ref) (+ c, folded into z_ref / y_ref), "
                     "y[k] = C x[k] + D (u[k] - u_ref) + y_ref; x = V^T (z - z_ref), V a POD basis",
    }
    if src == "delay":
        meta["note"] = (f"no full state used: snapshots are outputs and their delays "
                        f"z[k] = [y[k..k-{d}], u[k-1..k-{d}]]")
    return SnapshotModel("opinf", lti, V, z_ref + V @ x_e, src, d, u_ref=u_ref, y_ref=y0 + C @ x_e, meta=meta)
