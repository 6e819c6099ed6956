r"""DeePC's data library: Hankel and mosaic Hankel matrices, the persistency check, the data
matrices of the absolute and the incremental (offset-free) problem, SVD reduction and truncation.

The controller that solves the DeePC problem with these matrices is :mod:`host.control.deepc`.


Data (paper eqs. 3-5)
---------------------
The Hankel matrix of depth L of a signal w (T, q) is (eq. 3)::

    H_L(w) = [w(0)   w(1)  ... w(T-L)  ]        (q L, T - L + 1)
             [w(1)   w(2)  ... w(T-L+1)]        rows time-major: block i holds w(i + j)
             [ ...                     ]
             [w(L-1) w(L)  ... w(T-1)  ]

With L = T_ini + N the data matrix is ``[U_p; U_f; Y_p; Y_f] = [H_L(u); H_L(y)]`` split after
the first T_ini block rows of each. Several trials give a *mosaic* Hankel matrix: each trial's
own Hankel matrix, columns concatenated; no column is a window across a trial boundary.

Persistency of excitation: the fundamental lemma (also in its multi-trajectory form for mosaic
Hankel matrices) needs the input Hankel matrix of depth L + n to have full row rank m (L + n),
n the state dimension; :func:`check_persistency` refuses data that does not, with the numbers.

Plain truncation (:func:`truncate_columns`) keeps the first tr columns instead, the paper's
comparison for the reduction.

SVD reduction (eqs. 11-12): ``H = W Sigma V^T``, ``H_bar = H V_1 = W_1 Sigma_1`` (q1, r) replaces
H and g_bar (r,) replaces g; with r >= rank H the range, hence the behaviour, is unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from host.learn.datasets import Dataset, Trial
from host.learn.errors import DataError, ModelError, NotPersistentlyExcitingError

__all__ = ["hankel", "mosaic_hankel", "check_persistency", "estimate_order", "deepc_data", "svd_reduce",
           "truncate_columns", "DeePCData", "incremental_data"]


# ----------------------------------------------------------------------------------------------
# data matrices
# ----------------------------------------------------------------------------------------------

def _as_signal(w, name: str = "signal") -> np.ndarray:
    w = np.asarray(w, dtype=float)
    if w.ndim == 1:
        w = w[:, None]
    if w.ndim != 2:
        raise DataError(f"{name} must be (samples, channels), got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        k = int(np.argwhere(~np.isfinite(w))[0][0])
        raise DataError(f"{name} has {int((~np.isfinite(w)).sum())} non-finite values (first at sample {k}); "
                        "remove or repair them")
    return w


def hankel(w, L: int) -> np.ndarray:
    """Hankel matrix of depth L (eq. 3).

    Parameters
    ----------
    w : ndarray, shape (T, q) or (T,)
    L : int, 1 <= L <= T

    Returns
    -------
    ndarray, shape (q L, T - L + 1); block row i (rows i q .. i q + q - 1) holds w(i .. i + T - L)
    """
    w = _as_signal(w)
    T, q = w.shape
    L = int(L)
    if L < 1 or L > T:
        raise DataError(f"Hankel depth L={L} needs 1 <= L <= T (the signal has T={T} samples)")
    cols = T - L + 1
    # windows: (cols, L, q) -> rows (L q) time-major
    idx = np.arange(L)[None, :] + np.arange(cols)[:, None]
    return w[idx].reshape(cols, L * q).T.copy()


def _trial_signals(trials) -> list[tuple[np.ndarray, np.ndarray]]:
    """(u, y) pairs from a Dataset (its training trials), a Trial, a list of Trials or of (u, y)."""
    if isinstance(trials, Dataset):
        trials = trials.train
    if isinstance(trials, Trial) or (isinstance(trials, tuple) and len(trials) == 2
                                     and not isinstance(trials[0], (Trial, tuple))):
        trials = [trials]
    out = []
    for i, tr in enumerate(trials):
        if isinstance(tr, Trial):
            u, y = tr.u, tr.y
        else:
            try:
                u, y = tr
            except (TypeError, ValueError):
                raise DataError(f"trial {i}: expected a Trial or a (u, y) pair, got {type(tr).__name__}") from None
        u = _as_signal(u, f"trial {i}: u")
        y = _as_signal(y, f"trial {i}: y")
        if len(u) != len(y):
            raise DataError(f"trial {i}: u has {len(u)} samples but y has {len(y)}")
        if out and (u.shape[1], y.shape[1]) != (out[0][0].shape[1], out[0][1].shape[1]):
            raise DataError(f"trial {i}: (inputs, outputs) = {(u.shape[1], y.shape[1])}, but trial 0 has "
                            f"{(out[0][0].shape[1], out[0][1].shape[1])}")
        out.append((u, y))
    if not out:
        raise DataError("no trials given")
    return out


def mosaic_hankel(signals, L: int) -> np.ndarray:
    """Mosaic Hankel matrix: each signal's own depth-L Hankel matrix, columns concatenated.

    Signals shorter than L contribute no column. Returns shape (q L, sum(T_i - L + 1)).
    """
    blocks = [hankel(w, L) for w in signals if len(w) >= L]
    if not blocks:
        raise DataError(f"no trial has the {L} samples a depth-{L} Hankel matrix needs")
    return np.hstack(blocks)


def check_persistency(u_trials, order: int, rtol: float | None = None) -> dict:
    """Refuse inputs that are not persistently exciting of ``order`` (mosaic over trials).

    The fundamental lemma needs order L + n (L = T_ini + N, n the state dimension): the input
    (mosaic) Hankel matrix of that depth must have full row rank m * order.

    Parameters
    ----------
    u_trials : list of ndarray (T_i, m), or one ndarray
    order : int
    rtol : float or None   singular values below rtol * s_max count as zero (None: numpy's
                           default max(rows, cols) * eps)

    Returns
    -------
    dict: rank, rank_needed, rows, columns, singular_values (descending)

    Raises
    ------
    NotPersistentlyExcitingError  with the rank found, the rank needed and what to change; the
                                  column count is checked before any matrix is built.
    """
    if isinstance(u_trials, np.ndarray):
        u_trials = [u_trials]
    us = [_as_signal(u, f"trial {i}: u") for i, u in enumerate(u_trials)]
    if not us:
        raise DataError("no input trials given")
    m = us[0].shape[1]
    order = int(order)
    if order < 1:
        raise DataError(f"persistency order must be >= 1, got {order}")
    rows = m * order
    lengths = [len(u) for u in us]
    cols = sum(max(T - order + 1, 0) for T in lengths)
    if cols < rows:
        need_T = (m + 1) * order - 1
        raise NotPersistentlyExcitingError(
            f"too little data for persistency of excitation of order {order}: the input Hankel matrix of depth "
            f"{order} would have {cols} columns but needs at least {rows} (= m * order = {m} * {order}) for "
            f"rank {rows}; trial lengths {lengths}. Record longer trials (one trial needs T >= (m+1)*order - 1 "
            f"= {need_T} samples), add trials, or lower T_ini / N (or the assumed state dimension)")
    Hu = mosaic_hankel(us, order)
    s = np.linalg.svd(Hu, compute_uv=False)
    tol = (rtol if rtol is not None else max(Hu.shape) * np.finfo(float).eps) * (s[0] if s.size else 0.0)
    rank = int(np.sum(s > tol)) if s.size and s[0] > 0 else 0
    info = {"rank": rank, "rank_needed": rows, "rows": rows, "columns": cols, "singular_values": s}
    if rank < rows:
        const = [j for j in range(m) if all(np.ptp(u[:, j]) == 0 for u in us)]
        hint = f" (input channel(s) {const} are constant)" if const else ""
        raise NotPersistentlyExcitingError(
            f"the inputs are not persistently exciting of order {order}{hint}: the {rows} x {cols} input Hankel "
            f"matrix has rank {rank}, needs {rows} (= m * order = {m} * {order}). Use richer inputs (random "
            "levels, steps, chirps on every channel), longer or more trials, or lower T_ini / N")
    return info


@dataclass
class DeePCData:
    """DeePC data matrices (columns = Hankel windows, or SVD directions when reduced).

    Attributes
    ----------
    Up : (m T_ini, c)   Uf : (m N, c)   Yp : (p T_ini, c)   Yf : (p N, c)
    T_ini, N, m, p : int
    trial_columns : list of int   columns each trial contributed (before any reduction)
    singular_values : ndarray or None   all singular values of [H_L(u); H_L(y)] (after svd_reduce)
    r : int or None   columns kept by the SVD reduction
    pe : dict or None   the persistency check's result
    """

    Up: np.ndarray
    Uf: np.ndarray
    Yp: np.ndarray
    Yf: np.ndarray
    T_ini: int
    N: int
    m: int
    p: int
    trial_columns: list = field(default_factory=list)
    singular_values: np.ndarray | None = None
    r: int | None = None
    pe: dict | None = None

    @property
    def L(self) -> int:
        return self.T_ini + self.N

    @property
    def columns(self) -> int:
        return self.Up.shape[1]

    @property
    def H(self) -> np.ndarray:
        """[U_p; U_f; Y_p; Y_f], shape ((m + p) L, c)."""
        return np.vstack([self.Up, self.Uf, self.Yp, self.Yf])


def deepc_data(trials, T_ini: int, N: int, n: int | None = None, check: bool = True) -> DeePCData:
    """[U_p; U_f; Y_p; Y_f] from one or several trials (mosaic Hankel matrix, eq. 5).

    Parameters
    ----------
    trials : Dataset (its training trials), Trial, list of Trial, or list of (u (T, m), y (T, p))
    T_ini, N : int   past and future lengths, L = T_ini + N
    n : int or None  state dimension for the persistency check of order L + n (None: order L, a
                     necessary condition only; see :func:`estimate_order`)
    check : bool     run :func:`check_persistency` (before the data matrix is built)
    """
    T_ini, N = int(T_ini), int(N)
    if T_ini < 1 or N < 1:
        raise DataError(f"T_ini and N must be >= 1 (got T_ini={T_ini}, N={N})")
    if n is not None and int(n) < 0:
        raise DataError(f"state dimension n must be >= 0, got {n}")
    sig = _trial_signals(trials)
    m, p = sig[0][0].shape[1], sig[0][1].shape[1]
    L = T_ini + N
    pe = None
    if check:
        pe = check_persistency([u for u, _ in sig], L + (int(n) if n is not None else 0))
    used = [(u, y) for u, y in sig if len(u) >= L]
    if not used:
        raise DataError(f"no trial has the L = T_ini + N = {L} samples one Hankel column needs "
                        f"(trial lengths {[len(u) for u, _ in sig]})")
    Hu = mosaic_hankel([u for u, _ in used], L)
    Hy = mosaic_hankel([y for _, y in used], L)
    return DeePCData(Up=Hu[:m * T_ini], Uf=Hu[m * T_ini:], Yp=Hy[:p * T_ini], Yf=Hy[p * T_ini:],
                     T_ini=T_ini, N=N, m=m, p=p,
                     trial_columns=[max(len(u) - L + 1, 0) for u, _ in sig], pe=pe)


def incremental_data(trials, T_ini: int, N: int, n: int | None = None, check: bool = True) -> DeePCData:
    """The data matrices of the offset-free DeePC (:class:`IncrementalDeePC`): the mosaic Hankel
    matrix of each trial's increments du(k) = u(k) - u(k-1), dy(k) = y(k) - y(k-1), with Y_f
    replaced by its running sums over the horizon (block i of a column's future outputs holds
    y(k+i) - y(k-1), not dy(k+i)). A trial of T samples gives T - 1 increments. Same arguments as
    :func:`deepc_data` (the persistency check is on the input increments)."""
    sig = _trial_signals(trials)
    inc = [(np.diff(u, axis=0), np.diff(y, axis=0)) for u, y in sig]
    d = deepc_data(inc, T_ini, N, n=n, check=check)
    c = d.columns
    return replace(d, Yf=np.cumsum(d.Yf.reshape(d.N, d.p, c), axis=0).reshape(d.N * d.p, c))


def estimate_order(trials, L: int, rtol: float = 1e-8) -> int:
    """State dimension from the data: rank([H_L(u); H_L(y)]) - m L (exact for noise-free LTI
    data that is persistently exciting of order L + n; with noise it is an upper estimate)."""
    sig = _trial_signals(trials)
    m = sig[0][0].shape[1]
    H = np.vstack([mosaic_hankel([u for u, _ in sig], L), mosaic_hankel([y for _, y in sig], L)])
    s = np.linalg.svd(H, compute_uv=False)
    return int(max(np.sum(s > rtol * s[0]) - m * L, 0))


def svd_reduce(data: DeePCData, r: int) -> DeePCData:
    """SVD reduction (eqs. 11-12): H_bar = H V_1 = W_1 Sigma_1, shape ((m + p) L, r).

    r must satisfy 1 <= r <= min(rows, columns). The result carries all singular values of H.
    """
    H = data.H
    rows, cols = H.shape
    if isinstance(r, (bool, np.bool_)) or not isinstance(r, (int, np.integer)):
        raise ModelError(f"r must be an integer, got {r!r}")
    r = int(r)
    if r < 1 or r > min(rows, cols):
        raise ModelError(f"SVD reduction r={r} is out of range: the data matrix is {rows} x {cols}, so "
                         f"1 <= r <= {min(rows, cols)}")
    W, s, _ = np.linalg.svd(H, full_matrices=False)
    Hb = W[:, :r] * s[:r]
    mT, mL, pT = data.m * data.T_ini, data.m * data.L, data.p * data.T_ini
    return DeePCData(Up=Hb[:mT], Uf=Hb[mT:mL], Yp=Hb[mL:mL + pT], Yf=Hb[mL + pT:], T_ini=data.T_ini, N=data.N,
                     m=data.m, p=data.p, trial_columns=list(data.trial_columns), singular_values=s, r=r,
                     pe=data.pe)


def truncate_columns(data: DeePCData, tr: int) -> DeePCData:
    """Plain truncation: the first ``tr`` columns of the data matrix, H_L[:, :tr] (the DeePC
    paper's baseline for its SVD reduction, section IV-C). With a mosaic matrix the first
    columns are the first trials' windows, so a short truncation sees only the start of the data.
    """
    if isinstance(tr, (bool, np.bool_)) or not isinstance(tr, (int, np.integer)):
        raise ModelError(f"truncation must be an integer number of columns, got {tr!r}")
    tr = int(tr)
    if tr < 1 or tr > data.columns:
        raise ModelError(f"truncation to {tr} columns is out of range: the data matrix has {data.columns} columns")
    kept, left = [], tr
    for c in data.trial_columns:
        kept.append(min(c, left))
        left -= kept[-1]
    return DeePCData(Up=data.Up[:, :tr], Uf=data.Uf[:, :tr], Yp=data.Yp[:, :tr], Yf=data.Yf[:, :tr],
                     T_ini=data.T_ini, N=data.N, m=data.m, p=data.p, trial_columns=kept, pe=data.pe)
