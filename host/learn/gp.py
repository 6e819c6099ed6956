"""Gaussian-process correction of seeds/003 (the hybrid controller's learned part): a GPR
``(theta* [deg], tau_T [N m]) -> theta [deg]`` over the static bends a test torque produces, and the
torque whose predicted bend is the set-point (eq. 13), with the extrapolation flag.

scikit-learn ``GaussianProcessRegressor`` with ``C * RBF (one length scale per input) +
WhiteKernel``, ``normalize_y=True``, over the inputs scaled to ``[0, 1]`` by the training ranges;
at run time 100 candidates ``tau_T`` linearly spaced in ``[-tau_max, tau_max]``. The controller
that uses it is :class:`host.control.hybrid.HybridController`; the experiment
:mod:`host.experiments.hybrid`.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ["GPCorrection", "TAU_MAX_NM", "N_CANDIDATES"]

#: the paper's range of the test torque on segment 2 (N m)
TAU_MAX_NM = 0.03
N_CANDIDATES = 100


class GPCorrection:
    """GPR ``(theta* [deg], tau_T [N m]) -> theta [deg]`` with the extrapolation flag."""

    def __init__(self, tau_max: float = TAU_MAX_NM, n_candidates: int = N_CANDIDATES, seed: int = 0):
        self.tau_max = float(tau_max)
        self.n_candidates = int(n_candidates)
        self.seed = seed
        self.gp = None
        self.theta_range = (math.nan, math.nan)
        self.n_queries = 0
        self.n_extrapolated = 0
        self.fit_warnings: list[str] = []

    def _scale(self, X: np.ndarray) -> np.ndarray:
        lo, hi = self.theta_range
        X = np.atleast_2d(np.asarray(X, float))
        return np.column_stack([(X[:, 0] - lo) / (hi - lo), X[:, 1] / self.tau_max])

    def fit(self, theta_star_deg: Sequence[float], tau: Sequence[float], theta_deg: Sequence[float]) -> "GPCorrection":
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

        ts = np.asarray(theta_star_deg, float)
        self.theta_range = (float(ts.min()), float(ts.max()))
        X = self._scale(np.column_stack([ts, np.asarray(tau, float)]))
        y = np.asarray(theta_deg, float)
        kernel = (ConstantKernel(1.0, (1e-3, 1e4)) * RBF([1.0, 1.0], (1e-2, 1e3))
                  + WhiteKernel(1e-3, (1e-8, 1e0)))
        self.gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=2,
                                           random_state=self.seed)
        import warnings

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            self.gp.fit(X, y)
        # hyper-parameters at a bound (e.g. a nearly linear response wants an endless length
        # scale): kept, and reported in the experiment's JSON rather than printed
        self.fit_warnings = [str(w.message) for w in caught]
        return self

    def is_extrapolation(self, theta_star_deg: float, tau: float | None = None, tol_deg: float = 1e-6) -> bool:
        lo, hi = self.theta_range
        out = not (lo - tol_deg <= theta_star_deg <= hi + tol_deg)
        if tau is not None:
            out = out or abs(tau) > self.tau_max * (1 + 1e-9)
        return bool(out)

    def predict(self, theta_star_deg: float, tau: Sequence[float]) -> tuple[np.ndarray, np.ndarray, bool]:
        """(theta_p [deg], std [deg], extrapolated) for one set-point and several torques."""
        tau = np.atleast_1d(np.asarray(tau, float))
        ext = self.is_extrapolation(theta_star_deg) or bool(np.any(np.abs(tau) > self.tau_max * (1 + 1e-9)))
        X = self._scale(np.column_stack([np.full(len(tau), theta_star_deg), tau]))
        m, s = self.gp.predict(X, return_std=True)
        return m, s, ext

    def choose(self, theta_star_deg: float) -> dict:
        """Eq. 13: the candidate ``tau_T`` whose predicted bend is closest to ``theta*``."""
        cand = np.linspace(-self.tau_max, self.tau_max, self.n_candidates)
        m, s, ext = self.predict(theta_star_deg, cand)
        k = int(np.argmin(np.abs(m - theta_star_deg)))
        self.n_queries += 1
        self.n_extrapolated += int(ext)
        return {"tau_L": float(cand[k]), "theta_p_deg": float(m[k]), "std_deg": float(s[k]),
                "extrapolated": ext, "at_bound": k in (0, len(cand) - 1)}

    def kernel_text(self) -> str:
        return str(self.gp.kernel_) if self.gp is not None else ""
