"""Baselines every model is reported beside: persistence and least-squares ARX."""

from __future__ import annotations

import numpy as np

from host.learn.datasets import Dataset
from host.learn.errors import DataError


class Persistence:
    """y[k+h] = y[k]."""

    method = "persistence"
    n_past = 0

    def estimate_state(self, y_hist, u_hist, x_now=None):
        return np.asarray(y_hist[-1], dtype=float)

    def predict(self, x0, u_seq):
        return np.repeat(np.asarray(x0)[None, :], len(u_seq) - 1, axis=0)


class ARX:
    """y[k+1] = sum_i A_i y[k-i] + sum_j B_j u[k-j] + c, i < na, j < nb, least squares over the
    training trials; predicted recursively with the known future inputs."""

    method = "arx"

    def __init__(self, na: int = 2, nb: int = 2, ridge: float = 1e-8):
        if na < 1 or nb < 1:
            raise DataError(f"ARX needs na >= 1 and nb >= 1 (got na={na}, nb={nb})")
        self.na, self.nb, self.ridge = na, nb, ridge
        self.n_past = max(na, nb) - 1
        self.theta = None

    def _regressor(self, y_hist, u_hist):
        # y_hist ends at y[k], u_hist ends at u[k]
        ys = [y_hist[-1 - i] for i in range(self.na)]
        us = [u_hist[-1 - j] for j in range(self.nb)]
        return np.concatenate(ys + us + [np.ones(1)])

    def fit(self, ds: Dataset) -> "ARX":
        rows, targets = [], []
        s = self.n_past
        for tr in ds.train:
            if len(tr.y) <= s + 1:
                raise DataError(f"trial {tr.name}: {len(tr.y)} samples is too few for ARX({self.na},{self.nb})")
            for k in range(s, len(tr.y) - 1):
                rows.append(self._regressor(tr.y[k - s: k + 1], tr.u[k - s: k + 1]))
                targets.append(tr.y[k + 1])
        X, Y = np.asarray(rows), np.asarray(targets)
        G = X.T @ X + self.ridge * np.eye(X.shape[1])
        self.theta = np.linalg.solve(G, X.T @ Y)
        return self

    def estimate_state(self, y_hist, u_hist, x_now=None):
        return (np.asarray(y_hist, dtype=float)[-(self.n_past + 1):].copy(),
                np.asarray(u_hist, dtype=float)[-(self.n_past + 1):].copy())

    def predict(self, x0, u_seq):
        yh, uh = (list(a) for a in x0)
        out = []
        for j in range(len(u_seq) - 1):
            uh[-1] = u_seq[j]
            yn = self._regressor(np.asarray(yh), np.asarray(uh)) @ self.theta
            out.append(yn)
            yh = yh[1:] + [yn]
            uh = uh[1:] + [u_seq[j + 1]]
        return np.asarray(out)
