"""The hybrid controller of seeds/003: PCC feedforward ``tau_F = K_theta q*`` (eq. 9), pressures
``P = A^+(q*) tau`` (non-negative, clipped to the set-point range), plus a Gaussian-process
correction ``tau_L`` on segment 2's bending torque (:class:`host.learn.gp.GPCorrection`, eq. 13).
The experiment that identifies, trains and runs it is :mod:`host.experiments.hybrid`.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from host.learn.gp import GPCorrection
from host.learn.pcc import ActuationMap

__all__ = ["HybridController", "desired_q"]


def desired_q(theta_total: float, phi: float) -> np.ndarray:
    """The paper's set-point: both segments in the plane ``phi``, each bent ``theta / 2``."""
    return np.array([phi, 0.5 * theta_total, phi, 0.5 * theta_total])


class HybridController:
    """``P(q*) = A^+(q*) (K_theta q* + [0, 0, 0, tau_L])``, ``P`` in ``[0, setpoint_max]``."""

    def __init__(self, K_theta: Sequence[float], amap: ActuationMap, gp: GPCorrection | None = None):
        self.K_theta = [float(k) for k in K_theta]
        self.amap = amap
        self.gp = gp

    def feedforward_torque(self, q: Sequence[float]) -> np.ndarray:
        """Eq. 9: ``tau_F = K_theta q`` with ``K_theta = diag(0, k1, 0, k2)``."""
        return np.array([0.0, self.K_theta[0] * q[1], 0.0, self.K_theta[1] * q[3]])

    def pressures(self, q: Sequence[float], tau_L: float = 0.0) -> np.ndarray:
        tau = self.feedforward_torque(q)
        tau[3] += tau_L
        return self.amap.pressures(q, tau)

    def hybrid(self, theta_total: float, phi: float) -> tuple[np.ndarray, dict]:
        q = desired_q(theta_total, phi)
        if self.gp is None:
            return self.pressures(q), {"tau_L": 0.0, "extrapolated": False}
        c = self.gp.choose(math.degrees(theta_total))
        return self.pressures(q, c["tau_L"]), c
