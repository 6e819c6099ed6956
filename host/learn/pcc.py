"""Piecewise-constant-curvature (PCC) model of the two-segment eight-chamber arm (seeds/003,
Sections 3 and 5): kinematics, IMU tip sensing, stiffness and actuation identification.

Configuration ``q = [phi1, theta1, phi2, theta2]`` (the paper's eq. 1): per segment the bending
plane ``phi_i`` and the bending angle ``theta_i >= 0``, no elongation. The arm hangs along ``-z``
from the origin; segment ``i``'s ``(phi_i, theta_i)`` are expressed in the frame of the previous
segment's tip (segment 1: the world), so ``phi1 = phi2`` with ``theta = theta1 + theta2`` is one
planar arc of total bend ``theta`` (the paper's Section 4 set-points).

Kinematics
    A segment of length ``L`` bent by ``theta`` toward ``d = (cos phi, sin phi, 0)``: its tip is at
    ``L / theta * ((1 - cos theta) d - sin theta z)`` (``-L z`` when straight) and its tip frame
    is the base frame rotated by ``theta`` about ``(sin phi, -cos phi, 0)`` (the axis that takes
    ``-z`` toward ``d``; the simulator's "bx" joint axis for ``phi = 0``). No torsion.

IMU sensing (:class:`ComplementaryFilter`, :class:`ImuTipSensor`)
    Per IMU an orientation-level complementary filter: the gyro (bias removed at a rest
    calibration) is integrated, ``R <- R exp([w] dt)``, then the tilt is pulled toward the
    accelerometer's gravity direction: the predicted "up" in the body, ``g_b = R^T z``, moves a
    fraction ``1 - alpha`` of the way to the measured ``u = f / |f|`` (``R <- R exp([c (u x g_b)])``,
    ``c = (1 - alpha) * asin|u x g_b| / |u x g_b|``). The gain ``alpha = tau / (tau + dt)``;
    default ``tau = 0.25 s`` at the IMU's 100 Hz (``alpha = 0.25 / 0.26 = 0.962``): the gyro carries the
    4.5 Hz swing of the arm, the accelerometer removes the gyro's drift and sets the tilt within
    a quarter second. The yaw (not seen by gravity) is the gyro's alone, and drifts a few
    degrees over many moves (coning of the 100 Hz samples of the ringing arm), so ``phi2`` (in
    segment 1's tip frame) is sensed to a few degrees while the tilts (``theta1``, the total
    ``theta``) stay within ~0.1-0.2 degrees once the ringing has decayed. Then
    ``(phi1, theta1)`` from ``R1`` and ``(phi2, theta2)`` from ``R1^T R2``
    (:func:`pcc_from_rotation`: the tip axis ``t = R (0, 0, -1)``, ``theta = acos(-t_z)``,
    ``phi = atan2(t_y, t_x)``). The rest calibration (arm hanging straight, pressures 0) removes
    the residual accelerometer and gyro biases of the robot file; the accelerometer is trusted
    only within 30 % of 1 g (with the simulator's gravity off the filters are blind and are
    re-zeroed afterwards, :meth:`ImuTipSensor.reset_straight`).

Stiffness (:func:`stiffness_load_test`, the paper's Section 5.1 and Table 1)
    Pressures 0, a known horizontal tip force ``F`` per load (gravity on, as on the bench), the
    static bend of each segment sensed by the IMUs; ``k_i = sum (theta_i - mean)(F - mean) /
    sum (theta_i - mean)^2`` (N/rad, the paper's line fit). Conversion to the PCC joint stiffness
    ``K_theta_i`` (N m/rad, moment per bend of segment ``i``): a tip force on a cantilever loads
    segment ``i`` with the moment ``F (s_tip - s)`` along it; the bend is ``theta_i = F lever_i
    L_i / (E I)`` with the mean lever ``lever_i = (distance from the segment's middle to the
    tip)``, i.e. ``1.5 L`` for segment 1 and ``0.5 L`` for segment 2; so ``K_theta_i = k_i
    lever_i`` (exact for Euler-Bernoulli; the simulator's true value is ``E I / L_i``). With gravity
    on the hanging arm is also a pendulum: the fit includes its restoring moment (stiffer, the
    bias the paper's assumption A2 ignores; reported, and zero with ``gravity=False``).

Actuation map (:class:`ActuationMap`, :func:`identify_actuation`, the paper's Section 5.2)
    Each chamber ``j`` of segment ``i`` alone at a few pressure levels: the sensed bend direction
    ``psi_j`` and the slope ``dtheta_i / dp``, scaled by the identified stiffness to a gain
    ``g_j = K_theta_i dtheta_i/dp`` (N m/Pa). The generalised forces of pressure ``p_j`` on
    ``(phi_i, theta_i)`` (the moment ``g_j p_j (cos psi_j, sin psi_j)`` projected on the PCC
    coordinates) give the paper's 4 x 8 ``A(q)`` column ``[theta_i sin(psi_j - phi_i),
    cos(phi_i - psi_j)] g_j`` in segment ``i``'s rows; the segment-2 directions are 45 degrees
    shifted (the twist). Inverse with ``P >= 0``: a non-negative least-squares solve of
    ``A P = tau`` with a tiny ridge, ``min |A P - tau|^2 + lam |P|^2, P >= 0`` (scipy
    ``nnls`` on the stacked system; the unique minimum-norm non-negative solution, which for
    these antagonistic pairs is the pseudo-inverse ``A^+ tau`` shifted along the null space
    ``p_j = p_(j+2)`` until the negative chamber reaches 0), then clipped to
    ``[0, setpoint_max]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

__all__ = [
    "segment_transform", "forward_kinematics", "pcc_from_rotation", "pcc_from_rotations",
    "bending_of_rotation", "ComplementaryFilter", "ImuTipSensor", "mean_q", "line_fit_slope",
    "stiffness_load_test", "ActuationMap", "identify_actuation", "true_stiffness",
]

_Z = np.array([0.0, 0.0, 1.0])
_DOWN = np.array([0.0, 0.0, -1.0])


# ----------------------------------------------------------------------------- kinematics


def _rot(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: rotation by ``angle`` about the unit ``axis``."""
    x, y, z = axis
    c, s = math.cos(angle), math.sin(angle)
    C = 1.0 - c
    return np.array([[c + x * x * C, x * y * C - z * s, x * z * C + y * s],
                     [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
                     [z * x * C - y * s, z * y * C + x * s, c + z * z * C]])


def _exp(w: np.ndarray) -> np.ndarray:
    a = float(np.linalg.norm(w))
    if a < 1e-15:
        return np.eye(3)
    return _rot(w / a, a)


def segment_transform(phi: float, theta: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    """(R, p): the tip frame and tip position of one PCC segment in its base frame."""
    d = np.array([math.cos(phi), math.sin(phi), 0.0])
    if abs(theta) < 1e-9:
        pos = length * (_DOWN + 0.5 * theta * d)
    else:
        pos = length / theta * ((1.0 - math.cos(theta)) * d - math.sin(theta) * _Z)
    R = _rot(np.array([math.sin(phi), -math.cos(phi), 0.0]), theta)
    return R, pos


def forward_kinematics(q: Sequence[float], lengths: Sequence[float] = (0.11, 0.11),
                       full: bool = False):
    """Tip position (3,) of the chain for ``q = [phi1, theta1, phi2, theta2, ...]``; with
    ``full`` also the list of (R, p) of every segment's tip in the world."""
    q = list(q)
    R = np.eye(3)
    p = np.zeros(3)
    frames = []
    for i, L in enumerate(lengths):
        Ri, pi = segment_transform(q[2 * i], q[2 * i + 1], L)
        p = p + R @ pi
        R = R @ Ri
        frames.append((R.copy(), p.copy()))
    return (p, frames) if full else p


def pcc_from_rotation(R: np.ndarray) -> tuple[float, float]:
    """(phi, theta) of a (torsion-free) bend: from the tip axis ``t = R (0, 0, -1)``."""
    t = np.asarray(R) @ _DOWN
    theta = math.acos(max(-1.0, min(1.0, -float(t[2]))))
    phi = math.atan2(float(t[1]), float(t[0])) if theta > 1e-12 else 0.0
    return phi, theta


def pcc_from_rotations(R1: np.ndarray, R2: np.ndarray) -> np.ndarray:
    """q = [phi1, theta1, phi2, theta2] from the two segment-tip orientations (world)."""
    p1, t1 = pcc_from_rotation(R1)
    p2, t2 = pcc_from_rotation(np.asarray(R1).T @ np.asarray(R2))
    # phi2 is in the previous segment's tip frame (as in forward_kinematics)
    return np.array([p1, t1, p2, t2])


def bending_of_rotation(R: np.ndarray) -> float:
    """The total bending angle (rad) of a tip frame: the angle between its axis and -z."""
    return pcc_from_rotation(R)[1]


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ----------------------------------------------------------------------------- IMU sensing


class ComplementaryFilter:
    """Orientation of one IMU from its accelerometer (tilt) and gyro (integrated); see the module
    docstring. ``alpha = tau / (tau + dt)``: the weight on the gyro-propagated estimate per sample."""

    def __init__(self, dt: float = 0.01, tau_s: float = 0.25, g: float = 9.81):
        self.dt = float(dt)
        self.tau_s = float(tau_s)
        self.alpha = self.tau_s / (self.tau_s + self.dt)
        self.g = float(g)
        self.gate = 0.3
        self.R = np.eye(3)
        self.accel_bias = np.zeros(3)
        self.gyro_bias = np.zeros(3)
        self._init = False

    def calibrate(self, accel: np.ndarray, gyro: np.ndarray) -> None:
        """At rest, hanging straight (identity orientation): the mean readings less the expected
        ones are the residual biases."""
        accel = np.atleast_2d(np.asarray(accel, float))
        gyro = np.atleast_2d(np.asarray(gyro, float))
        self.accel_bias = accel.mean(0) - np.array([0.0, 0.0, self.g])
        self.gyro_bias = gyro.mean(0)
        self.R = np.eye(3)
        self._init = True

    def reset_to_tilt(self, accel: np.ndarray) -> None:
        u = np.asarray(accel, float) - self.accel_bias
        u = u / np.linalg.norm(u)
        # the rotation taking the body's up (u, in body) onto the world z, yaw 0
        axis = np.cross(u, _Z)
        s = np.linalg.norm(axis)
        self.R = np.eye(3) if s < 1e-12 else _rot(axis / s, math.atan2(s, float(u @ _Z)))
        self._init = True

    def update(self, accel: Sequence[float], gyro: Sequence[float], dt: float | None = None) -> np.ndarray:
        dt = self.dt if dt is None else float(dt)
        a = np.asarray(accel, float) - self.accel_bias
        if not self._init:
            self.reset_to_tilt(a + self.accel_bias)
            return self.R
        w = np.asarray(gyro, float) - self.gyro_bias
        R = self.R @ _exp(w * dt)
        n = np.linalg.norm(a)
        # gate: trust the accelerometer's direction only near 1 g (no tilt information when it
        # reads mostly acceleration, or nothing, e.g. with the simulator's gravity switched off)
        if abs(n - self.g) < self.gate * self.g:
            u = a / n
            gb = R.T @ _Z
            c = np.cross(u, gb)
            s = float(np.linalg.norm(c))
            if s > 1e-12:
                ang = math.atan2(s, float(u @ gb))
                alpha = self.tau_s / (self.tau_s + dt)
                R = R @ _exp((1.0 - alpha) * ang * c / s)
        # keep it a rotation
        U, _, Vt = np.linalg.svd(R)
        self.R = U @ Vt
        return self.R


class ImuTipSensor:
    """Both IMUs' complementary filters: ``q()`` = [phi1, theta1, phi2, theta2] and ``bending()``
    the total bend (rad) of the tip (IMU 2) from -z."""

    def __init__(self, n: int = 2, dt: float = 0.01, tau_s: float = 0.25, g: float = 9.81):
        self.filters = [ComplementaryFilter(dt, tau_s, g) for _ in range(n)]
        self._t = None

    @property
    def alpha(self) -> float:
        return self.filters[0].alpha

    def calibrate(self, samples: list[list[dict]]) -> None:
        for k, f in enumerate(self.filters):
            f.calibrate([s[k]["accel_m_s2"] for s in samples], [s[k]["gyro_rad_s"] for s in samples])

    def update(self, reading: list[dict]) -> bool:
        """Feed one reading: a dict per IMU with its sample time ``t`` (s), ``accel_m_s2`` and
        ``gyro_rad_s`` (what the firmware's IMU telemetry carries); only a new sample (its
        ``t``) is used."""
        t = reading[0]["t"]
        if self._t is not None and t <= self._t:
            return False
        dt = None if self._t is None else t - self._t
        self._t = t
        for f, r in zip(self.filters, reading):
            f.update(r["accel_m_s2"], r["gyro_rad_s"], dt)
        return True

    def reset_straight(self) -> None:
        """The arm is known to hang straight (pressures 0, at rest): orientations to identity."""
        for f in self.filters:
            f.R = np.eye(3)
            f._init = True

    def rotations(self) -> list[np.ndarray]:
        return [f.R for f in self.filters]

    def q(self) -> np.ndarray:
        return pcc_from_rotations(self.filters[0].R, self.filters[1].R)

    def bending(self) -> float:
        return bending_of_rotation(self.filters[-1].R)


# ----------------------------------------------------------------------------- rigs
#
# The procedures below take a *rig*: the arm with its IMUs behind static moves. What they use of
# it: ``cfg`` (the robot config), ``lengths``, ``n`` (chambers), ``P`` (the chamber pressures or
# set-points it holds, Pa), ``sensor`` (an :class:`ImuTipSensor` fed from the IMUs), ``tick()``
# (one control tick; a new IMU sample goes to ``sensor``), ``move(P, move_s, hold_s, avg_s)``
# (blend, hold, average: a dict with ``q_imu``, ``theta_imu``, ``q_true``, ``theta_true``,
# ``tip``) and ``sim`` (where the bench loads the arm: ``apply_tip_force``, ``set_gravity``).
# The hybrid experiment's rig runs the arm through the firmware on the loop's session
# (host/experiments/hybrid_rig.py); this module imports no simulator.


def mean_q(qs: list[np.ndarray]) -> np.ndarray:
    """Mean of configurations, the bending planes averaged as vectors (theta (cos, sin) phi)."""
    qs = np.asarray(qs)
    out = np.zeros(qs.shape[1])
    for i in range(0, qs.shape[1], 2):
        x = np.mean(qs[:, i + 1] * np.cos(qs[:, i]))
        y = np.mean(qs[:, i + 1] * np.sin(qs[:, i]))
        out[i] = math.atan2(y, x)
        out[i + 1] = math.hypot(x, y)
    return out


# ----------------------------------------------------------------------------- stiffness


def line_fit_slope(x: Sequence[float], y: Sequence[float]) -> float:
    """The paper's line of best fit: ``sum (x - mean)(y - mean) / sum (x - mean)^2``."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    dx = x - x.mean()
    return float(np.sum(dx * (y - y.mean())) / np.sum(dx * dx))


def true_stiffness(cfg) -> list[float]:
    """The simulator's PCC stiffness per segment, ``E I / L_i`` (N m/rad)."""
    return [s.bending_stiffness_nm2 / s.length_m for s in cfg.segments]


def stiffness_load_test(rig, forces_n: Sequence[float] = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2),
                        gravity: bool = True, direction_deg: float = 0.0, hold_s: float = 1.5,
                        use_imu: bool | None = None) -> dict:
    """The paper's Section 5.1 on the simulator: pressures 0, a known horizontal tip force per
    load (ramped on, held), the static bends ``theta_i`` sensed by the IMUs; the line fit
    ``k_i`` (N/rad) of F against ``theta_i`` and ``K_theta_i = k_i lever_i`` (N m/rad).
    ``gravity=False`` (a check of the simulator's E I / L, not a bench procedure): the
    accelerometers then see no tilt, so the bends come from the true orientations
    (``use_imu`` defaults to ``gravity``)."""
    if use_imu is None:
        use_imu = gravity
    sim = rig.sim
    L = rig.lengths
    levers = [sum(L[i + 1:]) + 0.5 * L[i] for i in range(len(L))]
    sim.set_gravity(gravity)
    rig.P = np.zeros(rig.n)
    c, s = math.cos(math.radians(direction_deg)), math.sin(math.radians(direction_deg))
    thetas, F_used = [], []
    F_prev = 0.0
    try:
        for F in forces_n:
            nm = 300
            for k in range(nm):   # ramp the load on
                f = F_prev + (F - F_prev) * (0.5 - 0.5 * math.cos(math.pi * (k + 1) / nm))
                sim.apply_tip_force(f * c, f * s, 0.0)
                rig.tick()
            F_prev = F
            m = rig.move(None, move_s=0.0, hold_s=hold_s, avg_s=min(0.66, hold_s))
            q = m["q_imu"] if use_imu else m["q_true"]
            thetas.append([q[1], q[3]])
            F_used.append(F)
        for k in range(300):      # and off again
            f = F_prev * (0.5 + 0.5 * math.cos(math.pi * (k + 1) / 300))
            sim.apply_tip_force(f * c, f * s, 0.0)
            rig.tick()
        sim.apply_tip_force(0.0, 0.0, 0.0)
        rig.move(None, move_s=0.0, hold_s=1.0)
    finally:
        sim.apply_tip_force(0.0, 0.0, 0.0)
        if not gravity:       # back to 1 g, at rest and straight: re-zero the filters
            sim.set_gravity(True)
            rig.move(None, move_s=0.0, hold_s=0.5)
            rig.sensor.reset_straight()
        sim.set_gravity(True)
    thetas = np.array(thetas)
    k = [line_fit_slope(thetas[:, i], F_used) for i in range(thetas.shape[1])]
    K = [ki * lv for ki, lv in zip(k, levers)]
    true = true_stiffness(rig.cfg)
    return {"forces_n": list(map(float, F_used)), "theta_rad": thetas.tolist(), "k_n_per_rad": k,
            "levers_m": levers, "K_theta_nm_per_rad": K, "K_true_nm_per_rad": true,
            "rel_error": [Ki / t - 1.0 for Ki, t in zip(K, true)], "gravity": bool(gravity)}


# ----------------------------------------------------------------------------- actuation


@dataclass
class ActuationMap:
    """The paper's ``tau = A(q) P``: chamber ``j`` belongs to segment ``segment[j]``, pushes
    toward ``psi[j]`` (rad, in its segment's base frame) with gain ``gain[j]`` (N m/Pa)."""

    segment: list[int]
    psi: list[float]
    gain: list[float]
    p_max: list[float] = field(default_factory=list)
    ridge: float = 1e-9

    @property
    def n(self) -> int:
        return len(self.segment)

    def A(self, q: Sequence[float]) -> np.ndarray:
        """The 4 x 8 actuation matrix at ``q = [phi1, theta1, phi2, theta2]``."""
        nseg = max(self.segment) + 1
        A = np.zeros((2 * nseg, self.n))
        for j, (i, psi, g) in enumerate(zip(self.segment, self.psi, self.gain)):
            phi, th = q[2 * i], q[2 * i + 1]
            A[2 * i, j] = g * th * math.sin(psi - phi)
            A[2 * i + 1, j] = g * math.cos(phi - psi)
        return A

    def pressures(self, q: Sequence[float], tau: Sequence[float], clip: bool = True) -> np.ndarray:
        """``P >= 0`` with ``A(q) P = tau``: non-negative least squares with a tiny ridge
        (the minimum-norm non-negative solution), then clipped to ``[0, p_max]``."""
        from scipy.optimize import nnls

        A = self.A(q)
        tau = np.asarray(tau, float)
        # scale columns to pressure in units of 1e5 Pa for conditioning
        S = 1e5
        As = A * S
        lam = math.sqrt(self.ridge) * max(1e-12, float(np.abs(As).max()))
        M = np.vstack([As, lam * np.eye(self.n)])
        b = np.concatenate([tau, np.zeros(self.n)])
        x, _ = nnls(M, b, maxiter=50 * self.n)
        P = x * S
        if clip and self.p_max:
            P = np.minimum(P, np.asarray(self.p_max))
        return P

    def pinv_pressures(self, q: Sequence[float], tau: Sequence[float]) -> np.ndarray:
        """The plain pseudo-inverse ``A^+ tau`` (may be negative; for comparison)."""
        return np.linalg.pinv(self.A(q)) @ np.asarray(tau, float)

    def to_dict(self) -> dict:
        return {"segment": self.segment, "psi_deg": [math.degrees(x) for x in self.psi],
                "gain_nm_per_pa": self.gain, "p_max_pa": list(self.p_max)}


def identify_actuation(rig, K_theta: Sequence[float],
                       levels_pa: Sequence[float] = (25e3, 50e3, 75e3, 100e3),
                       gravity: bool = True, hold_s: float = 1.0,
                       use_imu: bool | None = None) -> tuple[ActuationMap, dict]:
    """Section 5.2 on the simulator: each chamber alone at each level (blended on, held), its
    segment's sensed bend; ``psi_j`` = the mean bend direction, ``gain_j = K_theta_i *
    slope(theta_i, p)`` (the line fit over all levels and p = 0). ``gravity=False``: the
    gravity-free map (the model's physical blocked moment), sensed from the true orientations."""
    if use_imu is None:
        use_imu = gravity
    cfg = rig.cfg
    seg_index = {s.name: i for i, s in enumerate(cfg.segments)}
    rig.sim.set_gravity(gravity)
    segs, psis, gains, raw = [], [], [], []
    try:
        for j, ch in enumerate(cfg.chambers):
            i = seg_index[ch.segment]
            th, vx, vy = [0.0], 0.0, 0.0
            ps = [0.0]
            for p in levels_pa:
                P = np.zeros(rig.n)
                P[j] = p
                m = rig.move(P, move_s=0.4, hold_s=hold_s, avg_s=0.3)
                q = m["q_imu"] if use_imu else m["q_true"]
                phi = q[0] if i == 0 else q[2]
                th.append(q[2 * i + 1])
                ps.append(p)
                vx += q[2 * i + 1] * math.cos(phi)
                vy += q[2 * i + 1] * math.sin(phi)
            rig.move(np.zeros(rig.n), move_s=0.4, hold_s=0.6)
            slope = line_fit_slope(ps, th)
            segs.append(i)
            psis.append(math.atan2(vy, vx))
            gains.append(K_theta[i] * slope)
            raw.append({"chamber": ch.name, "pressures_pa": ps, "theta_rad": th})
    finally:
        rig.sim.set_gravity(True)
        if not gravity:
            rig.move(np.zeros(rig.n), move_s=0.0, hold_s=0.5)
            rig.sensor.reset_straight()
    amap = ActuationMap(segs, psis, gains, p_max=[c.setpoint_max_pa for c in cfg.chambers])
    return amap, {"chambers": raw, **amap.to_dict()}
