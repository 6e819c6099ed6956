"""What every learned linear predictor offers the evaluation and the code generator.

A model predicts open loop from a state it estimates from data *before* the start point::

    x0 = model.estimate_state(y_hist, u_hist, x_now)   # history up to and including sample k
    y  = model.predict(x0, u_seq)                      # u_seq = u[k..k+h] -> y[k+1..k+h]

``y_hist`` is (n_past+1, p) = y[k-n_past..k], ``u_hist`` (n_past+1, m) = u[k-n_past..k] (the
last input, u[k], is the first one the prediction applies), ``x_now`` the dataset's full state at
k where it has one. Models work on deviations from operating points ``u_ref``/``y_ref``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from host.learn.datasets import atomic_savez
from host.learn.errors import ModelError
from host.learn.lti import DiscreteLTI

ARTIFACT_VERSION = 1


class LinearModel:
    """A discrete LTI predictor in some state coordinates (subclasses choose how x0 is found).

    Attributes
    ----------
    method : str
    lti : DiscreteLTI
    n_past : int            history samples estimate_state needs before k
    u_ref, y_ref : ndarray  operating point (the LTI maps u - u_ref to y - y_ref)
    meta : dict             method options and provenance, stored in the artifact
    """

    state_kind = "abstract"  # "full" (from the dataset's state), "delay" (outputs/inputs history), "abstract"

    def __init__(self, method: str, lti: DiscreteLTI, n_past: int, u_ref=None, y_ref=None, meta=None):
        self.method = method
        self.lti = lti
        self.n_past = int(n_past)
        self.u_ref = np.zeros(lti.m) if u_ref is None else np.asarray(u_ref, dtype=float).reshape(lti.m)
        self.y_ref = np.zeros(lti.p) if y_ref is None else np.asarray(y_ref, dtype=float).reshape(lti.p)
        self.meta = dict(meta or {})

    # -- to override -----------------------------------------------------------------------------
    def estimate_state(self, y_hist: np.ndarray, u_hist: np.ndarray, x_now: np.ndarray | None = None) -> np.ndarray:
        """Least squares over the history window (abstract state coordinates)."""
        return self.lti.state_from_history(y_hist - self.y_ref, u_hist - self.u_ref)

    # -- shared -----------------------------------------------------------------------------------
    def predict(self, x0: np.ndarray, u_seq: np.ndarray) -> np.ndarray:
        """Outputs y[k+1..k+h] for inputs u[k..k+h] (shape (h+1, m)) from x0 = x[k]."""
        A, B, C, D = self.lti.A, self.lti.B, self.lti.C, self.lti.D
        du = np.asarray(u_seq, dtype=float) - self.u_ref
        h = len(du) - 1
        out = np.empty((h, self.lti.p))
        x = np.asarray(x0, dtype=float)
        for j in range(h):
            x = A @ x + B @ du[j]
            out[j] = C @ x + D @ du[j + 1]
        return out + self.y_ref

    def to_artifact(self) -> dict:
        """Arrays and metadata for ``softloop codegen`` (see :func:`save_artifact`)."""
        return {
            "arrays": {"A": self.lti.A, "B": self.lti.B, "C": self.lti.C, "D": self.lti.D,
                       "u_ref": self.u_ref, "y_ref": self.y_ref, **self.extra_arrays()},
            "meta": {"format": "softloop-model", "version": ARTIFACT_VERSION, "kind": "lti",
                     "method": self.method, "state_kind": self.state_kind, "dt": self.lti.dt,
                     "n": self.lti.n, "m": self.lti.m, "p": self.lti.p, "n_past": self.n_past,
                     "stable": bool(self.lti.is_stable()), "spectral_radius": self.lti.spectral_radius(),
                     **self.meta},
        }

    def extra_arrays(self) -> dict:
        """Arrays a subclass needs besides (A, B, C, D) to estimate its state (e.g. a POD basis)."""
        return {}


def save_artifact(artifact: dict, path: str | Path) -> Path:
    """Write a model artifact as ``.npz`` (arrays + JSON meta), atomically; refuses non-finite."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ModelError(f"model artifacts end in .npz (got {path.name})")
    arrays = {}
    for k, v in artifact["arrays"].items():
        a = np.asarray(v)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ModelError(f"model array {k} has non-finite entries: not written")
        arrays[k] = a
    arrays["meta"] = np.array(json.dumps(artifact["meta"], default=float))
    atomic_savez(path, arrays, compressed=False)
    return path


def load_artifact(path: str | Path) -> dict:
    """Read an artifact written by :func:`save_artifact`: {"arrays": {...}, "meta": {...}}."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"model artifact {path} does not exist")
    with np.load(path, allow_pickle=False) as z:
        if "meta" not in z:
            raise ModelError(f"{path}: no 'meta': not a SoftLoop model artifact")
        meta = json.loads(str(z["meta"]))
        arrays = {k: z[k] for k in z.files if k != "meta"}
    if meta.get("format") != "softloop-model":
        raise ModelError(f"{path}: not a softloop-model artifact")
    return {"arrays": arrays, "meta": meta}
