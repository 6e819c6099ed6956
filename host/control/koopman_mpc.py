r"""KMPC, the DeePC paper's learned-model benchmark (seeds/004, section IV-B): EDMD + MPC.

EDMD with inputs (:func:`host.learn.edmd.fit_edmd`, Korda & Mezic's algorithm, the paper's
ref. [30]) on the babbling data: base state z = [y_k, y_{k-1}, ..., u_{k-1}, ...] (outputs and
their delays: only the tip is measured), polynomial observables, x+ = A x + B (u - u_ref),
y - y_ref = C x. MPC over the same horizon as DeePC (N = 45 at 8 Hz) with the same weights
(Q on the tip error, R on the input), condensed (:class:`host.control.rom_mpc.ROMMPC`, OSQP),
input bounds [0, 90 psi] as |u - u_ref| <= min(u_ref, u_max - u_ref) plus a clip.
"""

from __future__ import annotations

import time

import numpy as np

from host.errors import SoftLoopError

__all__ = ["KoopmanMPC"]


class KoopmanMPC:
    """EDMD lifted model + condensed MPC, one solve per model sample (``dt``)."""

    def __init__(self, model, N: int, Q: float, R: float, u_min: float, u_max: float, R_du: float = 0.0):
        from host.control.rom_mpc import ROMMPC
        from host.control.rom_mpc import auto_cost_scale

        self.model = model
        self.N = int(N)
        self.dt = float(model.lti.dt)
        self.u_ref = np.asarray(model.u_ref, float)
        self.y_ref = np.asarray(model.y_ref, float)
        self.u_lo, self.u_hi = float(u_min), float(u_max)
        dev = float(min(self.u_ref[0] - u_min, u_max - self.u_ref[0]))
        if dev <= 0:
            raise SoftLoopError(f"the EDMD model's input mean {self.u_ref[0]:g} is outside [{u_min:g}, {u_max:g}]")
        self._u_dev = dev
        probe = ROMMPC(model.lti, self.N, Wy=Q, Wu=R, Wdu=R_du, u_max=dev)
        s = auto_cost_scale(probe.H)  # same minimiser, H of order 1 for OSQP
        self.mpc = ROMMPC(model.lti, self.N, Wy=Q * s, Wu=R * s, Wdu=R_du * s, u_max=dev)
        self.n_past = int(model.n_past)
        self.solves = 0
        self.solve_s: list[float] = []
        self.not_solved = 0

    def __call__(self, y_hist, u_past, y_ref_seq):
        """u (m,) from the outputs y[k-n_past..k] (n_past+1 rows), the inputs applied before now
        u[k-n_past..k-1] (n_past rows, at least one) and the next N references (N, p)."""
        u_past = np.asarray(u_past, float).reshape(-1, len(self.u_ref))
        # the model's history convention: a window ending at k whose last input row (u[k]) is unused
        x0 = self.model.estimate_state(np.asarray(y_hist, float), np.vstack([u_past, u_past[-1:]]))
        yr = np.asarray(y_ref_seq, float) - self.y_ref
        u_prev = u_past[-1] - self.u_ref
        t0 = time.perf_counter()
        U, info = self.mpc.solve(x0, yr, u_prev, eps=1e-6)
        self.solve_s.append(time.perf_counter() - t0)
        self.solves += 1
        if info["status"] not in ("solved", "solved inaccurate"):
            self.not_solved += 1
        u = U[0] + self.u_ref
        return np.clip(u, self.u_lo, self.u_hi)
