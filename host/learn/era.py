"""Eigensystem realization (ERA) from Markov parameters that OKID estimates from input-output data.

Two steps, each a public function, and an estimator that chains them on a :class:`Dataset`:

1. :func:`okid_markov` -- observer/Kalman identification (Juang et al. 1993). A least-squares
   ARX model of order ``L`` over all training trials (pairs never cross a trial boundary),
   on deviations from the data means and with an intercept::

       y[k] = sum_{i=1..L} a_i y[k-i] + sum_{i=s..L} b_i u[k-i] + c      (s = 0 with D, else 1)

   It is the observer form of the system with a deadbeat observer, so it is exact for noise-free
   data of an order-n system once ``L p >= n``. The system's Markov parameters follow from the
   recursion ``h_k = b_k + sum_{i=1..min(k,L)} a_i h_{k-i}`` (``b_k = 0`` for ``k > L``), and the
   operating point from the intercept: ``u_ref`` is the input mean and ``y_ref`` the model's
   steady output there, so the realization maps ``u - u_ref`` to ``y - y_ref`` with no offset.
2. :func:`era_from_markov` -- ERA (Juang & Pappa 1985): block Hankel matrices ``H0[i, j] =
   h[i+j+1]``, ``H1[i, j] = h[i+j+2]``; ``H0 = U S V^T`` truncated to rank ``r``; the balanced
   realization ``A = S^-1/2 U^T H1 V S^-1/2``, ``B`` the first m columns of ``S^1/2 V^T``,
   ``C`` the first p rows of ``U S^1/2``, ``D = h[0]``.

The state of the result is abstract (ERA's balanced coordinates); :class:`ERAModel` estimates it
by least squares over a window of past outputs and inputs (:meth:`DiscreteLTI.state_from_history`,
precomputed as two matrices that the artifact carries). ERA needs outputs and inputs only, so it
works alike on datasets with and without a full state.
"""

from __future__ import annotations

import math

import numpy as np

from host.learn.datasets import Dataset, Trial
from host.learn.errors import DataError, ModelError, NotPersistentlyExcitingError
from host.learn.lti import DiscreteLTI
from host.learn.model import LinearModel

__all__ = ["ERA", "ERAModel", "OKIDResult", "okid_markov", "era_from_markov", "hankel_matrices"]

#: relative singular-value tolerance below which an input Hankel matrix counts as rank deficient
PE_RTOL = 1e-8


class OKIDResult:
    """Markov parameters and operating point estimated by :func:`okid_markov`.

    Attributes
    ----------
    h : ndarray, shape (n_markov, p, m)   h[0] = D, h[k] = C A^(k-1) B
    u_ref : ndarray, shape (m,)            input mean over the training samples
    y_ref : ndarray, shape (p,)            steady output of the ARX model at u_ref
    a : ndarray, shape (L, p, p)           ARX output coefficients a_1..a_L
    b : ndarray, shape (L+1, p, m)         ARX input coefficients b_0..b_L (b_0 = 0 without D)
    rms_residual : ndarray, shape (p,)     one-step residual of the ARX fit, per output
    offset_residual : float                norm of the intercept no operating point could absorb
    n_rows : int                           regression rows used
    """

    def __init__(self, h, u_ref, y_ref, a, b, rms_residual, offset_residual, n_rows):
        self.h, self.u_ref, self.y_ref, self.a, self.b = h, u_ref, y_ref, a, b
        self.rms_residual, self.offset_residual, self.n_rows = rms_residual, offset_residual, n_rows


def _check_trials(trials: list[Trial], need: int, what: str) -> None:
    if not trials:
        raise DataError("the dataset has no training trials (split 'train')")
    for i, tr in enumerate(trials):
        if len(tr.y) < need:
            raise DataError(f"training trial {i} ({tr.name or 'unnamed'}): {len(tr.y)} samples is too few "
                            f"for {what} (needs at least {need}); lower it or drop the trial")


def _check_excitation(Ulag: np.ndarray, m: int, L: int, input_names: list[str], what: str) -> None:
    """Refuse inputs whose lagged-input regressor (K, (L+1) m) is (nearly) rank deficient."""
    std = Ulag[:, :m].std(axis=0)
    scale = max(float(np.abs(Ulag).max()), 1e-300)
    for j in range(m):
        if std[j] <= PE_RTOL * scale or std[j] == 0.0:
            name = input_names[j] if j < len(input_names) else f"u[{j}]"
            raise NotPersistentlyExcitingError(
                f"input {j} ({name}) is constant over the training data: {what} cannot identify its effect; "
                "excite it (steps, chirps or random levels) or remove the channel")
    s = np.linalg.svd(Ulag / np.maximum(Ulag.std(axis=0), 1e-300), compute_uv=False)
    ratio = float(s[-1] / s[0])
    if ratio < PE_RTOL:
        rank = int(np.sum(s > PE_RTOL * s[0]))
        raise NotPersistentlyExcitingError(
            f"the inputs are not persistently exciting of order {L + 1}: the lagged-input matrix of "
            f"{Ulag.shape[1]} columns ({L + 1} lags x {m} inputs) has numerical rank {rank} "
            f"(smallest/largest singular value {ratio:.1e}); use richer inputs (more frequencies, random "
            f"steps) or lower {what}")


def _steady_offset(M: np.ndarray, c: np.ndarray, rcond: float = 1e-8) -> tuple[np.ndarray, float]:
    """x* with M x* = c in least squares (M near-singular directions dropped), and the residual norm."""
    x, *_ = np.linalg.lstsq(M, c, rcond=rcond)
    return x, float(np.linalg.norm(M @ x - c))


def okid_markov(trials: list[Trial], order: int, n_markov: int, fit_D: bool = False, ridge: float = 0.0,
                input_names: list[str] | None = None) -> OKIDResult:
    """Markov parameters h[0..n_markov-1] of the system behind ``trials``, by OKID.

    Parameters
    ----------
    trials : list of Trial            each with u (N, m), y (N, p); N > order for every trial
    order : int                       ARX / observer order L >= 1 (needs L p >= system order)
    n_markov : int                    how many Markov parameters to return (>= 1)
    fit_D : bool                      estimate the direct feedthrough b_0 = D (else D = 0)
    ridge : float                     Tikhonov weight on the (standardised) ARX coefficients
    input_names : list of str         names used in error messages

    Returns
    -------
    OKIDResult                        h of shape (n_markov, p, m), u_ref (m,), y_ref (p,), ...

    Raises
    ------
    DataError                         a trial too short for the order, too few rows for the unknowns
    NotPersistentlyExcitingError      inputs constant or not rich enough for the order
    """
    L = int(order)
    if L < 1:
        raise DataError(f"OKID order must be >= 1 (got {order})")
    if n_markov < 1:
        raise DataError(f"n_markov must be >= 1 (got {n_markov})")
    _check_trials(trials, L + 2, f"OKID order {L}")
    m, p = trials[0].u.shape[1], trials[0].y.shape[1]
    s0 = 0 if fit_D else 1
    u_mean = np.mean(np.vstack([tr.u for tr in trials]), axis=0)
    y_mean = np.mean(np.vstack([tr.y for tr in trials]), axis=0)
    Ylag, Ulag, Yt = [], [], []
    for tr in trials:
        du, dy = tr.u - u_mean, tr.y - y_mean
        N = len(dy)
        Ylag.append(np.hstack([dy[L - i: N - i] for i in range(1, L + 1)]))          # (N-L, L p)
        Ulag.append(np.hstack([du[L - i: N - i] for i in range(s0, L + 1)]))         # (N-L, (L+1-s0) m)
        Yt.append(dy[L:])
    Ylag, Ulag, Yt = np.vstack(Ylag), np.vstack(Ulag), np.vstack(Yt)
    K = len(Yt)
    n_unknown = L * p + Ulag.shape[1] + 1
    if K < n_unknown + 1:
        raise DataError(f"{K} regression rows are too few for OKID order {L} ({n_unknown} unknowns per "
                        f"output): record more samples or lower the order")
    _check_excitation(Ulag, m, L - s0, input_names or [], f"OKID order {L}")
    Phi = np.hstack([Ylag, Ulag, np.ones((K, 1))])
    scale = np.maximum(Phi.std(axis=0), 1e-12)
    scale[-1] = 1.0
    Phis = Phi / scale
    if ridge > 0:
        G = Phis.T @ Phis + ridge * K * np.diag(np.r_[np.ones(Phi.shape[1] - 1), 0.0])
        theta = np.linalg.solve(G, Phis.T @ Yt)
    else:
        theta, *_ = np.linalg.lstsq(Phis, Yt, rcond=None)
    theta = theta / scale[:, None]                                                    # (n_unknown, p)
    resid = Yt - Phi @ theta
    a = np.stack([theta[(i - 1) * p: i * p].T for i in range(1, L + 1)])              # (L, p, p)
    b = np.zeros((L + 1, p, m))
    off = L * p
    for j, i in enumerate(range(s0, L + 1)):
        b[i] = theta[off + j * m: off + (j + 1) * m].T
    c = theta[-1]
    h = np.zeros((n_markov, p, m))
    for k in range(n_markov):
        hk = b[k].copy() if k <= L else np.zeros((p, m))
        for i in range(1, min(k, L) + 1):
            hk += a[i - 1] @ h[k - i]
        h[k] = hk
    dy_star, off_res = _steady_offset(np.eye(p) - a.sum(axis=0), c)
    if not np.all(np.isfinite(h)):
        raise ModelError(f"OKID order {L}: the Markov parameters diverge (unstable observer); "
                         "lower the order or add a ridge")
    return OKIDResult(h=h, u_ref=u_mean, y_ref=y_mean + dy_star, a=a, b=b,
                      rms_residual=np.sqrt(np.mean(resid ** 2, axis=0)), offset_residual=off_res, n_rows=K)


def hankel_matrices(h: np.ndarray, rows: int, cols: int) -> tuple[np.ndarray, np.ndarray]:
    """ERA's block Hankel matrices H0, H1 of shape (rows p, cols m) from h (>= rows+cols+1, p, m)."""
    _, p, m = h.shape
    H0 = np.empty((rows * p, cols * m))
    H1 = np.empty((rows * p, cols * m))
    for i in range(rows):
        for j in range(cols):
            H0[i * p:(i + 1) * p, j * m:(j + 1) * m] = h[i + j + 1]
            H1[i * p:(i + 1) * p, j * m:(j + 1) * m] = h[i + j + 2]
    return H0, H1


def era_from_markov(h: np.ndarray, r: int | None, dt: float, rows: int | None = None, cols: int | None = None,
                    rtol: float = 1e-3) -> tuple[DiscreteLTI, np.ndarray]:
    """Balanced realization of order r from Markov parameters.

    Parameters
    ----------
    h : ndarray, shape (K, p, m)    h[0] = D, h[k] = C A^(k-1) B; K >= rows + cols + 2
    r : int or None                 model order; None: the singular values of H0 above
                                    ``rtol`` times the largest
    dt : float                      sample time of the result
    rows, cols : int or None        block rows / columns of the Hankel matrices (default: split
                                    the available K - 2 parameters evenly)
    rtol : float                    relative singular-value threshold when r is None

    Returns
    -------
    lti : DiscreteLTI               A (r, r), B (r, m), C (p, r), D (p, m)
    sv : ndarray, shape (min(rows p, cols m),)   Hankel singular values of H0
    """
    h = np.asarray(h, dtype=float)
    if h.ndim != 3:
        raise DataError(f"Markov parameters must be (K, p, m), got shape {h.shape}")
    K, p, m = h.shape
    if rows is None and cols is None:
        rows = (K - 2) // 2
        cols = K - 2 - rows
    elif rows is None:
        rows = K - 2 - cols
    elif cols is None:
        cols = K - 2 - rows
    if rows < 1 or cols < 1 or rows + cols + 2 > K:
        raise DataError(f"ERA with a {rows} x {cols} block Hankel matrix needs {rows + cols + 2} Markov "
                        f"parameters, got {K}: estimate more or shrink the Hankel matrix")
    H0, H1 = hankel_matrices(h, rows, cols)
    U, s, Vt = np.linalg.svd(H0, full_matrices=False)
    if r is None:
        r = int(np.sum(s > rtol * s[0])) if s[0] > 0 else 0
    r = int(r)
    rmax = min(rows * p, cols * m)
    if r < 1 or r > rmax:
        raise DataError(f"ERA order r={r} is out of range: a {rows} x {cols} block Hankel matrix "
                        f"({rows * p} x {cols * m}) supports 1..{rmax}; lower r or enlarge the Hankel matrix")
    if s[r - 1] <= 1e-14 * max(s[0], 1e-300):
        raise DataError(
            f"ERA order r={r} exceeds the numerical rank of the Hankel matrix "
            f"({int(np.sum(s > 1e-14 * s[0]))}): the data only supports a lower order; lower r")
    sq = np.sqrt(s[:r])
    Ur, Vr = U[:, :r], Vt[:r].T
    A = (Ur.T @ H1 @ Vr) / np.outer(sq, sq)
    B = (sq[:, None] * Vr.T)[:, :m]
    C = (Ur * sq[None, :])[:p, :]
    return DiscreteLTI(A, B, C, h[0], dt), s


class ERAModel(LinearModel):
    """An ERA realization; its state is estimated from the last ``n_past + 1`` outputs and inputs.

    ``estimate_state`` returns exactly :meth:`DiscreteLTI.state_from_history` of the deviations,
    precomputed as ``x[k] = est_Y vec(y_hist - y_ref) + est_U vec(u_hist - u_ref)`` with
    est_Y (n, (n_past+1) p) and est_U (n, (n_past+1) m), both stored in the artifact.
    """

    state_kind = "abstract"

    def __init__(self, method, lti, n_past, u_ref=None, y_ref=None, meta=None, hankel_sv=None):
        super().__init__(method, lti, n_past, u_ref=u_ref, y_ref=y_ref, meta=meta)
        self.hankel_sv = np.asarray(hankel_sv if hankel_sv is not None else [], dtype=float)
        L1, p, m = self.n_past + 1, lti.p, lti.m
        O = lti.observability(L1)
        if np.linalg.matrix_rank(O) < lti.n:
            raise ModelError(f"ERA model of order {lti.n} is not observable from {L1} samples of {p} outputs: "
                             f"raise n_past (now {self.n_past}) or lower r")
        # state_from_history is linear in (y_hist, u_hist): tabulate it on unit windows
        self.est_Y = np.empty((lti.n, L1 * p))
        self.est_U = np.empty((lti.n, L1 * m))
        zy, zu = np.zeros((L1, p)), np.zeros((L1, m))
        for j in range(L1 * p):
            e = zy.copy().ravel(); e[j] = 1.0
            self.est_Y[:, j] = lti.state_from_history(e.reshape(L1, p), zu)
        for j in range(L1 * m):
            e = zu.copy().ravel(); e[j] = 1.0
            self.est_U[:, j] = lti.state_from_history(zy, e.reshape(L1, m))

    def estimate_state(self, y_hist, u_hist, x_now=None) -> np.ndarray:
        """State x[k] (n,) from y_hist (n_past+1, p) = y[k-n_past..k] and u_hist (n_past+1, m)."""
        L1 = self.n_past + 1
        y = np.asarray(y_hist, dtype=float)[-L1:] - self.y_ref
        u = np.asarray(u_hist, dtype=float)[-L1:] - self.u_ref
        if len(y) < L1 or len(u) < L1:
            raise DataError(f"{self.method}: the state estimate needs {L1} past samples, got {len(y)} outputs "
                            f"and {len(u)} inputs")
        return self.est_Y @ y.ravel() + self.est_U @ u.ravel()

    def extra_arrays(self) -> dict:
        return {"est_Y": self.est_Y, "est_U": self.est_U, "hankel_sv": self.hankel_sv}


class ERA:
    """ERA on OKID Markov parameters, fitted on a dataset's training trials.

    Parameters
    ----------
    r : int or None          model order; None: Hankel singular values above ``rtol`` x the largest
    order : int              OKID (ARX observer) order L; needs L p >= the system's order
    n_markov : int or None   Markov parameters to estimate; default 2 * hankel + 2
    hankel : int             block rows = block columns of the ERA Hankel matrix
    n_past : int or None     history samples for the state estimate; default max(order, ceil(r / p))
    fit_D : bool             estimate a direct feedthrough D (default: D = 0, strictly proper)
    ridge : float            Tikhonov weight of the OKID least squares (0: plain least squares)
    rtol : float             rank threshold when r is None

    ``ERA(...).fit(ds)`` returns an :class:`ERAModel`.
    """

    method = "era"

    def __init__(self, r: int | None = None, order: int = 10, n_markov: int | None = None, hankel: int = 25,
                 n_past: int | None = None, fit_D: bool = False, ridge: float = 0.0, rtol: float = 1e-3):
        if r is not None and int(r) < 1:
            raise DataError(f"ERA order r must be >= 1 (got {r})")
        if hankel < 1:
            raise DataError(f"hankel must be >= 1 block (got {hankel})")
        if n_markov is not None and n_markov < 2 * hankel + 2:
            raise DataError(f"n_markov={n_markov} is too few for a {hankel} x {hankel} block Hankel matrix "
                            f"(needs {2 * hankel + 2})")
        if n_past is not None and n_past < 0:
            raise DataError(f"n_past must be >= 0 (got {n_past})")
        if ridge < 0 or not math.isfinite(ridge):
            raise DataError(f"ridge must be a finite number >= 0 (got {ridge})")
        self.r, self.order, self.hankel, self.fit_D, self.ridge, self.rtol = r, int(order), int(hankel), fit_D, ridge, rtol
        self.n_markov = int(n_markov) if n_markov is not None else 2 * self.hankel + 2
        self.n_past = n_past

    def fit(self, ds: Dataset) -> ERAModel:
        """Fit on ``ds.train`` (u (N, m), y (N, p) per trial; any full state is ignored)."""
        ds.validate()
        trials = ds.train
        okid = okid_markov(trials, self.order, self.n_markov, fit_D=self.fit_D, ridge=self.ridge,
                           input_names=ds.input_names)
        lti, sv = era_from_markov(okid.h, self.r, ds.dt, rows=self.hankel, cols=self.hankel, rtol=self.rtol)
        n_past = self.n_past if self.n_past is not None else max(self.order, math.ceil(lti.n / lti.p))
        n_samples = sum(len(tr.y) for tr in trials)
        meta = {"options": {"r": self.r, "order": self.order, "n_markov": self.n_markov, "hankel": self.hankel,
                            "n_past": self.n_past, "fit_D": self.fit_D, "ridge": self.ridge, "rtol": self.rtol},
                "r": lti.n, "markov_estimator": "okid", "n_train_trials": len(trials),
                "n_train_samples": n_samples, "okid_rows": okid.n_rows,
                "okid_rms_residual": okid.rms_residual.tolist(), "offset_residual": okid.offset_residual,
                "hankel_sv_retained": float(np.sum(sv[:lti.n]) / np.sum(sv)) if np.sum(sv) > 0 else 1.0,
                "robot": ds.robot, "input_names": ds.input_names, "output_names": ds.output_names,
                "units": ds.units,
                "note": "state is abstract (ERA balanced coordinates), estimated from past outputs and inputs"
                        + ("" if ds.has_state else "; the dataset has no full state")}
        return ERAModel(self.method, lti, n_past, u_ref=okid.u_ref, y_ref=okid.y_ref, meta=meta, hankel_sv=sv)
