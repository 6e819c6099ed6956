"""The discrete LTI model every linear estimator returns.

    x[k+1] = A x[k] + B u[k]
    y[k]   = C x[k] + D u[k]

with A (n, n), B (n, m), C (p, n), D (p, m) and the sample time dt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from host.learn.errors import ModelError


@dataclass
class DiscreteLTI:
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float

    def __post_init__(self):
        self.A = np.atleast_2d(np.asarray(self.A, dtype=float))
        self.B = np.asarray(self.B, dtype=float).reshape(self.A.shape[0], -1)
        self.C = np.asarray(self.C, dtype=float).reshape(-1, self.A.shape[0])
        self.D = np.asarray(self.D, dtype=float).reshape(self.C.shape[0], self.B.shape[1])
        n = self.A.shape[0]
        if self.A.shape != (n, n):
            raise ModelError(f"A must be square, got {self.A.shape}")
        for name in ("A", "B", "C", "D"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ModelError(f"{name} has non-finite entries")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ModelError(f"dt must be > 0, got {self.dt}")

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    @property
    def p(self) -> int:
        return self.C.shape[0]

    def spectral_radius(self) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.A)))) if self.n else 0.0

    def is_stable(self, margin: float = 0.0) -> bool:
        """All eigenvalues of A strictly inside the circle of radius 1 - margin."""
        return self.spectral_radius() < 1.0 - margin

    def simulate(self, x0: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """States x[0..N] and outputs y[0..N-1] for inputs u (N, m) from x0 (n,)."""
        u = np.asarray(u, dtype=float).reshape(-1, self.m)
        N = len(u)
        x = np.empty((N + 1, self.n))
        x[0] = x0
        for k in range(N):
            x[k + 1] = self.A @ x[k] + self.B @ u[k]
        y = x[:N] @ self.C.T + u @ self.D.T
        return x, y

    def markov(self, k: int) -> np.ndarray:
        """Markov parameters h[0..k-1]: h[0] = D, h[i] = C A^(i-1) B; shape (k, p, m)."""
        h = np.empty((k, self.p, self.m))
        if k:
            h[0] = self.D
        AiB = self.B.copy()
        for i in range(1, k):
            h[i] = self.C @ AiB
            AiB = self.A @ AiB
        return h

    def observability(self, k: int) -> np.ndarray:
        """[C; C A; ...; C A^(k-1)], shape (k p, n)."""
        blocks, M = [], self.C.copy()
        for _ in range(k):
            blocks.append(M)
            M = M @ self.A
        return np.vstack(blocks) if blocks else np.zeros((0, self.n))

    def state_from_history(self, y_hist: np.ndarray, u_hist: np.ndarray) -> np.ndarray:
        """Least-squares state at the last sample of a history window.

        y_hist (L+1, p) are y[k-L..k]; u_hist (L+1, m) are u[k-L..k] (u[k] enters only
        through D). Fits x[k-L] to the window, then propagates it to x[k].
        """
        y_hist = np.asarray(y_hist, dtype=float).reshape(-1, self.p)
        u_hist = np.asarray(u_hist, dtype=float).reshape(-1, self.m)
        L1 = len(y_hist)
        if len(u_hist) != L1:
            raise ModelError(f"history needs as many inputs as outputs ({len(u_hist)} vs {L1})")
        O = self.observability(L1)
        # forced response of the window from x = 0
        _, y_forced = self.simulate(np.zeros(self.n), u_hist)
        resid = (y_hist - y_forced).ravel()
        x_start, *_ = np.linalg.lstsq(O, resid, rcond=None)
        x, _ = self.simulate(x_start, u_hist[:-1])
        return x[-1]

    def to_mpc_form(self) -> dict:
        """The matrices the MPC / codegen read, with their dimensions."""
        return {"A": self.A, "B": self.B, "C": self.C, "D": self.D, "dt": self.dt,
                "n": self.n, "m": self.m, "p": self.p}
