r"""The DeePC paper's model-based benchmark (seeds/004, section IV-B, eqs. 15-16): the planar arm as
one PCC segment, its model identified from data, feedback linearisation with a PID on theta.

The arm as one piecewise-constant-curvature segment of length L hanging from the base (0, 0)
along -z, bending angle theta (> 0 toward +x). A point at arc length s is
r(s) = (L/theta) (1 - cos(theta s/L), -sin(theta s/L)), the tip r(L); the chord to the tip makes
the angle theta/2 with the vertical, so theta = 2 atan2(x_tip, -z_tip) from the mocap tip.
Euler-Lagrange for this one coordinate with the arm's mass spread along the arc and its tip
mass (masses and L from the robot file, as one would weigh and measure them):

    M(theta) theta'' + V(theta, theta') + D theta' + G(theta) + K theta = A p          (paper eq. 15)

    M(theta) = m/L int_0^L |dr/dtheta|^2 ds + m_tip |dr(L)/dtheta|^2
    V = 1/2 M'(theta) theta'^2,   G = g (m dz_com/dtheta + m_tip dz_tip/dtheta)

(z_com = -(L/theta^2)(1 - cos theta), z_tip = -(L/theta) sin theta). The unknowns -- the
pressure-to-torque gain A, damping D, stiffness K and an offset -- are identified from data by
least squares on

    p_f(k) = (1/A) [M theta'' + V + G] + (D/A) theta' + (K/A) theta + c

(bounded: 1/A > 0, D/A >= 0, K/A >= 0) where theta', theta'' are central differences of theta (5-sample moving mean) from a 100 Hz
babbling record and p_f is the pressure set-point (through the same moving mean) and a first-order lag (the firmware's pressure loop) whose time
constant is picked from a grid by the smallest residual. The control law is the paper's
eq. 16, feedback linearisation with a PID on theta:

    tau = M(theta) (theta_d'' + k_d (theta_d' - theta') + k_p (theta_d - theta) + k_i int (theta_d - theta)) + h
    h   = V + D theta' + G + K theta,     p = tau / A + c, clipped to [0, 90 psi]

theta_d from the reference tip by the same chord relation, theta' from a filtered difference of
the measured theta; it runs at the mocap rate (100 Hz).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import lsq_linear

from host.errors import SoftLoopError

__all__ = ["PCCModel", "PCCModelBased", "identify_pcc", "chord_theta"]


def chord_theta(x, z) -> float:
    """Bending angle of a constant-curvature arm hanging along -z from its tip (x, z)."""
    return 2.0 * math.atan2(x, -z)


class PCCModel:
    """One-segment PCC dynamics of a hanging arm (module docstring): M, V, G from geometry and
    masses; A, D, K, c identified (:func:`identify_pcc`)."""

    def __init__(self, length_m: float, mass_kg: float, tip_mass_kg: float, g: float = 9.81, n_s: int = 40):
        self.L, self.m, self.mt, self.g = float(length_m), float(mass_kg), float(tip_mass_kg), float(g)
        self.s = (np.arange(n_s) + 0.5) / n_s * self.L   # midpoint rule along the arc
        self.A = self.D = self.K = None
        self.c = 0.0
        self.tau_s = 0.0

    def _r(self, th, s):
        th = th if abs(th) > 1e-6 else 1e-6
        a = th * s / self.L
        return (self.L / th) * (1.0 - np.cos(a)), -(self.L / th) * np.sin(a)

    def _dr(self, th, s, h=1e-5):
        xp, zp = self._r(th + h, s)
        xm, zm = self._r(th - h, s)
        return (xp - xm) / (2 * h), (zp - zm) / (2 * h)

    def tip(self, th):
        x, z = self._r(th, np.array([self.L]))
        return float(x[0]), float(z[0])

    def M(self, th) -> float:
        dx, dz = self._dr(th, self.s)
        tx, tz = self._dr(th, np.array([self.L]))
        return float(self.m * np.mean(dx * dx + dz * dz) + self.mt * (tx[0] ** 2 + tz[0] ** 2))

    def dM(self, th, h=1e-4) -> float:
        return (self.M(th + h) - self.M(th - h)) / (2 * h)

    def G(self, th, h=1e-5) -> float:
        def U(t):
            _, z = self._r(t, self.s)
            _, zt = self._r(t, np.array([self.L]))
            return self.g * (self.m * float(np.mean(z)) + self.mt * float(zt[0]))
        return (U(th + h) - U(th - h)) / (2 * h)

    def inertial(self, th, thd, thdd) -> float:
        """M theta'' + V + G: the part of the torque the geometry gives."""
        return self.M(th) * thdd + 0.5 * self.dM(th) * thd * thd + self.G(th)

    def pressure(self, th, thd, tau_inertial: float) -> float:
        """The pressure for an inertial torque tau_inertial = M v + V + G (the identified model:
        A (p - c) = tau_inertial + D theta' + K theta)."""
        return (tau_inertial + self.D * thd + self.K * th) / self.A + self.c

    def torque(self, th, thd, p: float) -> float:
        """The inertial torque M v + V + G a pressure gives (the inverse of :meth:`pressure`)."""
        return self.A * (p - self.c) - self.D * thd - self.K * th

    def describe(self) -> dict:
        return {"length_m": self.L, "mass_kg": self.m, "tip_mass_kg": self.mt,
                "A_nm_per_pa": self.A, "D_nms_per_rad": self.D, "K_nm_per_rad": self.K,
                "offset_pa": self.c, "pressure_lag_s": self.tau_s}


def _lag(u, dt, tau):
    if tau <= 0:
        return np.asarray(u, float).copy()
    a = dt / (tau + dt)
    out = np.empty(len(u))
    acc = float(u[0])
    for i, v in enumerate(u):
        acc += a * (float(v) - acc)
        out[i] = acc
    return out


def identify_pcc(ds, model: PCCModel, taus=(0.0, 0.02, 0.05, 0.08, 0.12, 0.18, 0.25, 0.35)) -> dict:
    """Least squares for 1/A, D/A, K/A, c on the training trials of a 100 Hz dataset (module
    docstring); the pressure lag from ``taus`` by the smallest residual. Sets them on ``model``."""
    dt = float(ds.dt)
    if dt > 0.02:
        raise SoftLoopError(f"PCC identification needs theta'' by differences: sample at >= 50 Hz (got {1 / dt:g} Hz)")
    if not {"tip_x", "tip_z"} <= set(ds.output_names):
        raise SoftLoopError(f"PCC identification needs tip_x and tip_z outputs, the dataset has {ds.output_names}")
    xi, zi = ds.output_names.index("tip_x"), ds.output_names.index("tip_z")
    per_trial = []
    for tr in ds.train:
        th = np.array([chord_theta(x, z) for x, z in zip(tr.y[:, xi], tr.y[:, zi])])
        # light smoothing before differencing (mocap noise), then central differences
        k = np.ones(5) / 5
        ths = np.convolve(th, k, mode="same")
        thd = np.gradient(ths, dt)
        thdd = np.gradient(thd, dt)
        sl = slice(5, len(th) - 5)
        th_s, thd_s = ths[sl], thd[sl]
        inert = np.array([model.inertial(a, b, c) for a, b, c in zip(th_s, thd_s, thdd[sl])])
        per_trial.append((tr.u[:, 0], th_s, thd_s, inert, sl, k))
    if not per_trial:
        raise SoftLoopError("the identification dataset has no training trials")
    best = None
    for tau in taus:
        X, y = [], []
        for u, th, thd, inert, sl, k in per_trial:
            # the pressure through the same smoothing as theta: both sides filtered alike
            pf = np.convolve(_lag(u, dt, tau), k, mode="same")[sl]
            X.append(np.column_stack([inert, thd, th, np.ones_like(th)]))
            y.append(pf)
        X, y = np.vstack(X), np.concatenate(y)
        # bounded least squares: 1/A > 0 and the damping and stiffness physical (>= 0)
        sol = lsq_linear(X, y, bounds=([1e-12, 0.0, 0.0, -np.inf], [np.inf, np.inf, np.inf, np.inf]))
        coef = sol.x
        res = float(np.sqrt(np.mean((X @ coef - y) ** 2)))
        if best is None or res < best[0]:
            best = (res, tau, coef)
    res, tau, (inv_a, d_a, k_a, c) = best
    if not inv_a > 0:
        raise SoftLoopError(f"PCC identification gave a non-positive pressure-to-torque gain (1/A = {inv_a:g})")
    model.A = 1.0 / inv_a
    model.D = d_a * model.A
    model.K = k_a * model.A
    model.c = float(c)
    model.tau_s = float(tau)
    return {"residual_rms_pa": res, "samples": int(sum(len(t[1]) for t in per_trial)), **model.describe()}


class PCCModelBased:
    """Feedback linearisation + PID on theta (paper eq. 16), one step per call at ``dt``.

    ``start_pa``: bumpless start. None (eq. 16 as printed): the integral starts at 0, so the
    first command is the model's own pressure for the reference, and the model's static error
    is worked off by the integral. A pressure: the integral is preset on the first call so that
    the first command equals it (the pressure the arm is held at when the controller takes
    over); from then on the same law.
    """

    def __init__(self, model: PCCModel, dt: float, kp: float, kd: float, ki: float, u_min: float, u_max: float,
                 rate_tau_s: float = 0.03, start_pa: float | None = None):
        if start_pa is not None and (not math.isfinite(start_pa) or ki <= 0):
            raise SoftLoopError("a bumpless start needs a finite start pressure and ki > 0")
        self.start_pa = None if start_pa is None else float(start_pa)
        self.model, self.dt = model, float(dt)
        self.kp, self.kd, self.ki = float(kp), float(kd), float(ki)
        self.u_lo, self.u_hi = float(u_min), float(u_max)
        self.rate_tau = float(rate_tau_s)
        self.integral = 0.0
        self.th_prev = None
        self.thd = 0.0
        self.saturated = 0
        self.steps = 0

    def __call__(self, tip_xz, th_d: float, thd_d: float, thdd_d: float) -> float:
        th = chord_theta(*tip_xz)
        if self.th_prev is not None:  # filtered difference
            a = self.dt / (self.rate_tau + self.dt)
            self.thd += a * ((th - self.th_prev) / self.dt - self.thd)
        self.th_prev = th
        e = th_d - th
        md = self.model
        v_pd = thdd_d + self.kd * (thd_d - self.thd) + self.kp * e
        h = 0.5 * md.dM(th) * self.thd ** 2 + md.G(th)
        if self.steps == 0 and self.start_pa is not None:
            # the integral for which the law's first pressure is start_pa
            v0 = (md.torque(th, self.thd, self.start_pa) - h) / md.M(th)
            self.integral = (v0 - v_pd) / self.ki
        v = v_pd + self.ki * self.integral
        p = md.pressure(th, self.thd, md.M(th) * v + h)
        self.steps += 1
        if p < self.u_lo or p > self.u_hi:
            self.saturated += 1
        else:
            self.integral += e * self.dt  # no wind-up while saturated
        return float(min(max(p, self.u_lo), self.u_hi))
