"""Snapshots for the state-based methods, and the model that maps them to its reduced state.

Where a dataset has a full state, the snapshot at sample k is that state, z[k] = x[k]. Where it
has none (the real arm), the state-based methods work on outputs and their delays instead::

    z[k] = [y[k], y[k-1], ..., y[k-d], u[k-1], ..., u[k-d]]      (d = n_delays)

which is a state of any ARX-like system of order d: z[k+1] depends only on z[k] and u[k].
:func:`snapshot_pairs` returns (Z, Z_next, U) over all trials (pairs never cross a trial
boundary), and :class:`SnapshotModel` estimates its state as x0 = V^T (z[k] - z_ref).
"""

from __future__ import annotations

import numpy as np

from host.learn.datasets import Dataset, Trial
from host.learn.errors import DataError
from host.learn.lti import DiscreteLTI
from host.learn.model import LinearModel


def delay_vector(y_hist: np.ndarray, u_hist: np.ndarray, d: int) -> np.ndarray:
    """z[k] from a history window ending at k: y_hist (>= d+1, p), u_hist (>= d+1, m) (u_hist[-1] = u[k] is unused)."""
    ys = [y_hist[-1 - i] for i in range(d + 1)]
    us = [u_hist[-2 - i] for i in range(d)]
    return np.concatenate(ys + us) if us else np.concatenate(ys)


def trial_snapshots(tr: Trial, source: str, d: int) -> tuple[np.ndarray, np.ndarray]:
    """(Z, U) of one trial: Z rows are z[k] for k = d..N-1 (delay) or 0..N-1 (full); U the inputs at those k."""
    if source == "full":
        if tr.x is None:
            raise DataError(f"trial {tr.name}: no full state x; use source='delay'")
        return tr.x, tr.u
    N = len(tr.y)
    if N <= d + 1:
        raise DataError(f"trial {tr.name}: {N} samples is too few for {d} delays (need more than {d + 1})")
    cols = [tr.y[d - i: N - i] for i in range(d + 1)] + [tr.u[d - 1 - i: N - 1 - i] for i in range(d)]
    return np.hstack(cols), tr.u[d:]


def snapshot_pairs(trials: list[Trial], source: str = "full", d: int = 0):
    """Stacked (Z, Z_next, U, Y, Y_next) over trials, shapes (K, nz), (K, nz), (K, m), (K, p), (K, p).

    Each row pairs z[k] with z[k+1], u[k], y[k], y[k+1] of the same trial.
    """
    Zs, Zn, Us, Ys, Yn = [], [], [], [], []
    for tr in trials:
        Z, U = trial_snapshots(tr, source, d)
        off = 0 if source == "full" else d
        Y = tr.y[off:]
        Zs.append(Z[:-1]); Zn.append(Z[1:]); Us.append(U[:-1]); Ys.append(Y[:-1]); Yn.append(Y[1:])
    if not Zs:
        raise DataError("no trials to build snapshots from")
    return tuple(np.vstack(a) for a in (Zs, Zn, Us, Ys, Yn))


def pick_source(ds: Dataset, source: str | None) -> str:
    """'full' if the dataset has a state (unless 'delay' is asked), else 'delay'."""
    if source is None:
        return "full" if ds.has_state else "delay"
    if source not in ("full", "delay"):
        raise DataError(f"state source must be 'full' or 'delay', got {source!r}")
    if source == "full" and not ds.has_state:
        raise DataError("this dataset has no full state: use the outputs and their delays (source='delay')")
    return source


class SnapshotModel(LinearModel):
    """Reduced linear model on snapshots: x = V^T (z - z_ref), z the full state or delay vector.

    Parameters
    ----------
    V : ndarray (nz, r)     basis (identity for an unreduced model)
    z_ref : ndarray (nz,)   snapshot mean
    source : "full" | "delay"
    n_delays : int
    """

    def __init__(self, method, lti: DiscreteLTI, V, z_ref, source: str, n_delays: int = 0, **kw):
        super().__init__(method, lti, n_past=n_delays if source == "delay" else 0, **kw)
        self.V = np.asarray(V, dtype=float)
        self.z_ref = np.asarray(z_ref, dtype=float)
        self.source = source
        self.n_delays = int(n_delays)
        self.state_kind = source
        self.meta.setdefault("state_source", source)
        self.meta.setdefault("n_delays", self.n_delays)
        if source == "delay":
            self.meta.setdefault("note", "no full state in the dataset: the state is built from outputs and their delays")

    def snapshot(self, y_hist, u_hist, x_now=None) -> np.ndarray:
        if self.source == "full":
            if x_now is None:
                raise DataError(f"{self.method}: this model needs the full state at the start point")
            return np.asarray(x_now, dtype=float)
        return delay_vector(np.asarray(y_hist), np.asarray(u_hist), self.n_delays)

    def estimate_state(self, y_hist, u_hist, x_now=None) -> np.ndarray:
        return self.V.T @ (self.snapshot(y_hist, u_hist, x_now) - self.z_ref)

    def extra_arrays(self) -> dict:
        return {"V": self.V, "z_ref": self.z_ref}
