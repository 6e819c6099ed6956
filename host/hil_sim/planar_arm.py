"""The planar two-chamber soft arm in PyBullet (SoMo-style rigid-link chain), with its pneumatics,
pressure sensors and motion capture; the robot of the DeePC paper (seeds/004).

Model
-----
The arm (length ``L``, ``n`` = ``arm.n_links``, ``l = L/n``) is a chain of rigid links joined by
``n`` revolute joints about the y axis, hanging from a fixed base at the origin along -z under
gravity (-z). Joint ``i`` sits at arc length ``(i + 1/2) l``: a half-length stub is fixed to the
base, links ``0 .. n-2`` are ``l`` long and the last link is ``l/2`` long and carries
``arm.tip_mass_kg`` at the tip. Each joint lumps the bending stiffness of the ``l``-long beam
segment centred on it (midpoint rule)::

    k = E I / l                       (N m/rad, beam theory)

so a tip force F gives the tip deflection ``F L^3/(3 E I) * (1 - 1/(4 n^2))`` (small angles):
the discretisation converges to Euler-Bernoulli as O(1/n^2), -0.25 % at n = 10. The first
natural frequency converges likewise; the highest chain mode grows like n^2, which bounds n for
the 1 ms explicit step (checked at construction).

Joint angle ``q_i`` > 0 bends toward +x (joint axis -y). Joint torques, applied with
TORQUE_CONTROL every tick (PyBullet's default velocity motors are disabled)::

    tau_i = -k q_i - c qdot_i + sum_chambers side_c * k_bend * p_c   (joints the chamber spans)
            + (r_tip - r_i) x F_tip                                   (apply_tip_force)

A uniform moment on every joint of a segment bends it with constant curvature. ``c`` is
``arm.joint_damping_nms_per_rad`` (material damping; stiffness-proportional, it damps the high
chain modes). On top, PyBullet's link damping (linear and angular, coefficient ``alpha``) gives
mass-proportional damping, ``-alpha * m * v * (1 + |v|)`` per link (Bullet's form, linear plus a
small quadratic part), with ``alpha`` chosen so that the first bending mode about the hanging
rest has ``arm.damping_ratio``.

Tick
----
``step(inlet_open_s, exhaust_open_s)``: the chambers integrate their valve flows over the tick
(:class:`host.hil_sim.pneumatics.Chamber`), then the joint torques from the new pressures and the
state at the start of the tick are applied and PyBullet advances one ``sim.dt_s``. The joint
state is read once per tick, after stepping, and cached for the next tick and for the
observation methods.
"""

from __future__ import annotations

import math
import random
import weakref
from typing import Sequence

import numpy as np
import pybullet as p


from .pneumatics import Chamber, PressureSensor
from .robot_config import RobotConfig, load_robot

__all__ = ["PlanarArmSim", "SimulationUnstableError"]

_MAX_JOINT_VELOCITY = 1000.0  # rad/s, PyBullet's clamp (set per joint; its default is 100)


from .errors import SimulationUnstableError  # noqa: E402 - re-exported here


def _disconnect(cid: int) -> None:
    try:
        if p.isConnected(physicsClientId=cid):
            p.disconnect(physicsClientId=cid)
    except Exception:  # interpreter shutdown
        pass


class _ChainGeometry:
    """Link lengths, masses, centres of mass and inertias of the discretised arm."""

    def __init__(self, cfg: RobotConfig):
        arm = cfg.arm
        n = arm.n_links
        l = arm.length_m / n
        rho = arm.mass_kg / arm.length_m
        t, w = arm.thickness_m, arm.width_m
        self.n = n
        self.l = l
        self.lens = [l] * (n - 1) + [0.5 * l]
        self.masses, self.com, self.inertia = [], [], []
        for i, li in enumerate(self.lens):
            mr = rho * li
            zr = -0.5 * li
            mt = arm.tip_mass_kg if i == n - 1 else 0.0
            m = mr + mt
            zc = (mr * zr - mt * li) / m                   # tip mass at z = -li
            ix = mr * (li * li + w * w) / 12 + mr * (zr - zc) ** 2 + mt * (li + zc) ** 2
            iy = mr * (li * li + t * t) / 12 + mr * (zr - zc) ** 2 + mt * (li + zc) ** 2
            iz = mr * (w * w + t * t) / 12
            self.masses.append(m)
            self.com.append(zc)                             # along the link, from its joint
            self.inertia.append((ix, iy, iz))

    def linear_modes(self, k: float, c: float, g: float):
        """Mass, stiffness, damping matrices (joint space) of the chain linearised about hanging.

        Returns
        -------
        M, K, C : ndarray, shape (n, n)
        """
        n = self.n
        lens = np.array(self.lens)
        m = np.array(self.masses)
        dc = -np.array(self.com)                            # CoM distance from its joint, > 0
        A = np.zeros((n, n))                                # x_com = A @ phi (absolute angles)
        for i in range(n):
            A[i, :i] = lens[:i]
            A[i, i] = dc[i]
        m_phi = (A.T * m) @ A + np.diag([iy for _, iy, _ in self.inertia])
        kg = np.array([g * (m[j + 1:].sum() * lens[j] + m[j] * dc[j]) for j in range(n)])
        S = np.tril(np.ones((n, n)))                        # phi = S @ q
        M = S.T @ m_phi @ S
        K = k * np.eye(n) + S.T @ np.diag(kg) @ S
        C = c * np.eye(n)
        return M, K, C


class PlanarArmSim:
    """PyBullet HIL simulator of the planar two-chamber arm.

    Parameters
    ----------
    cfg : RobotConfig or str or Path
        The robot (a loaded config, or a name/path for :func:`load_robot`).
    seed : int
        Seed of the sensor and motion-capture noise; the same seed gives the same run.

    Attributes
    ----------
    dt : float
        Tick, s (``cfg.sim.dt_s``).
    n_chambers : int
    cfg : RobotConfig
    client_id, body_id : int
        The PyBullet client (DIRECT) and the arm's multibody, e.g. for a camera.
    damping_alpha : float
        Mass-proportional damping coefficient, 1/s.
    natural_frequencies_hz : tuple of float
        Of the linearised chain about the hanging rest (with gravity), lowest first.
    """

    def __init__(self, cfg: RobotConfig | str, seed: int = 0):
        if not isinstance(cfg, RobotConfig):
            cfg = load_robot(cfg)
        self.cfg = cfg
        self.dt = float(cfg.sim.dt_s)
        self.n_chambers = cfg.n_chambers
        self.chamber_names = tuple(c.name for c in cfg.chambers)
        arm = cfg.arm
        self._geo = geo = _ChainGeometry(cfg)
        self._n = n = arm.n_links
        self._k = arm.joint_stiffness_nm_per_rad
        self._c = arm.joint_damping_nms_per_rad
        self._g = cfg.sim.gravity_m_s2
        self._lim = cfg.sim.max_joint_angle_rad
        self._vmax = 0.99 * _MAX_JOINT_VELOCITY

        self._damping_and_stability_check(geo)

        # random streams: one for the pressure sensors, one for the mocap (independent of how
        # often the other is sampled)
        root = random.Random(seed)
        self._rng_sensor = random.Random(root.getrandbits(64))
        self._rng_mocap = random.Random(root.getrandbits(64))

        self._chambers = [Chamber(cfg.pneumatics, cfg.sim) for _ in cfg.chambers]
        self._sensors = [PressureSensor(cfg.sensor, self._rng_sensor) for _ in cfg.chambers]
        self._pa = cfg.pneumatics.atmosphere_pa
        # joint -> ((chamber index, side * k_bend), ...)
        kb = cfg.pneumatics.bending_moment_nm_per_pa
        per_joint = [tuple((ci, ch.side * kb) for ci, ch in enumerate(cfg.chambers)
                           if ch.joints[0] <= j <= ch.joints[1]) for j in range(n)]
        self._uniform = all(pj == per_joint[0] for pj in per_joint)
        self._per_joint = per_joint
        self._moment_coef = per_joint[0]
        self._fx = 0.0
        self._fz = 0.0
        self._ticks = 0

        self.client_id = cid = p.connect(p.DIRECT)
        if cid < 0:
            raise RuntimeError("PyBullet: could not open a DIRECT physics client")
        self._finalizer = weakref.finalize(self, _disconnect, cid)
        try:
            self._build(geo)
        except Exception:
            self.close()
            raise
        self._joints = list(range(n))
        self._get_states = p.getJointStates
        self._set_array = p.setJointMotorControlArray
        self._step_sim = p.stepSimulation
        self._read_state()

    # ------------------------------------------------------------------ construction

    def _damping_and_stability_check(self, geo: _ChainGeometry) -> None:
        cfg = self.cfg
        M, K, C = geo.linear_modes(self._k, self._c, self._g)
        w2, vecs = np.linalg.eig(np.linalg.solve(M, K))
        order = np.argsort(w2.real)
        w = np.sqrt(np.maximum(w2.real[order], 0.0))
        self.natural_frequencies_hz = tuple(float(x) / (2 * math.pi) for x in w)
        psi = vecs[:, order[0]].real
        psi = psi / math.sqrt(float(psi @ M @ psi))
        # 2 zeta w1 = psi^T (C + alpha M) psi = psi^T C psi + alpha
        alpha = 2.0 * cfg.arm.damping_ratio * w[0] - float(psi @ C @ psi)
        self.damping_alpha = max(alpha, 0.0)
        # linearised tick of Bullet's semi-implicit Euler:
        #   v += h M^-1 (-K q - (C + alpha M) v);  q += h v
        h = self.dt
        n = geo.n
        Minv = np.linalg.inv(M)
        D = C + self.damping_alpha * M
        A = np.zeros((2 * n, 2 * n))
        Av_q = -h * Minv @ K
        Av_v = np.eye(n) - h * Minv @ D
        A[n:, :n] = Av_q
        A[n:, n:] = Av_v
        A[:n, :n] = np.eye(n) + h * Av_q
        A[:n, n:] = h * Av_v
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        self.step_spectral_radius = rho
        if not rho < 1.0:
            raise cfg.error("arm.n_links",
                            f"= {n} with the stiffness, damping and mass given makes the explicit "
                            f"{h * 1e3:g} ms step unstable (highest chain mode "
                            f"{w[-1]:.0f} rad/s, w*dt = {w[-1] * h:.2f}, tick spectral radius "
                            f"{rho:.4f} >= 1): lower arm.n_links or "
                            f"arm.joint_damping_nms_per_rad, or sim.dt_s")

    def _build(self, geo: _ChainGeometry) -> None:
        cid = self.client_id
        arm = self.cfg.arm
        n, l = geo.n, geo.l
        hx, hy = arm.thickness_m / 2, arm.width_m / 2
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=0, physicsClientId=cid)
        p.setGravity(0.0, 0.0, -self._g, physicsClientId=cid)
        base_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, l / 4],
                                       visualFramePosition=[0, 0, -l / 4],
                                       rgbaColor=[0.3, 0.3, 0.3, 1], physicsClientId=cid)
        vis = []
        for i, li in enumerate(geo.lens):
            vis.append(p.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, li / 2],
                                           visualFramePosition=[0, 0, -li / 2],
                                           rgbaColor=[0.9, 0.6 if i % 2 else 0.5, 0.2, 1],
                                           physicsClientId=cid))
        self.body_id = p.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=base_vis,
            basePosition=[0, 0, 0],
            linkMasses=geo.masses,
            linkCollisionShapeIndices=[-1] * n,
            linkVisualShapeIndices=vis,
            linkPositions=[[0, 0, -l / 2]] + [[0, 0, -l]] * (n - 1),
            linkOrientations=[[0, 0, 0, 1]] * n,
            linkInertialFramePositions=[[0, 0, zc] for zc in geo.com],
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n,
            linkParentIndices=list(range(n)),
            linkJointTypes=[p.JOINT_REVOLUTE] * n,
            linkJointAxis=[[0, -1, 0]] * n,
            useMaximalCoordinates=False,
            physicsClientId=cid)
        b = self.body_id
        # body-level settings (PyBullet applies link damping to the whole multibody)
        p.changeDynamics(b, -1, linearDamping=self.damping_alpha,
                         angularDamping=self.damping_alpha, physicsClientId=cid)
        p.changeDynamics(b, -1, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING,
                         physicsClientId=cid)
        # inertias in a call of their own: PyBullet 3.2 drops localInertiaDiagonal when it comes
        # with damping or activation-state arguments
        for j in range(n):
            p.changeDynamics(b, j, jointDamping=0.0, maxJointVelocity=_MAX_JOINT_VELOCITY,
                             physicsClientId=cid)
            p.changeDynamics(b, j, localInertiaDiagonal=list(geo.inertia[j]), physicsClientId=cid)
        for j in range(n):
            got = p.getDynamicsInfo(b, j, physicsClientId=cid)[2]
            if any(abs(a - e) > 1e-9 * max(1.0, e) for a, e in zip(got, geo.inertia[j])):
                raise RuntimeError(f"PyBullet did not take the inertia of link {j}: {got}")
        p.setJointMotorControlArray(b, list(range(n)), p.VELOCITY_CONTROL, forces=[0.0] * n,
                                    physicsClientId=cid)

    # ------------------------------------------------------------------ hot path

    def _read_state(self) -> None:
        st = self._get_states(self.body_id, self._joints, physicsClientId=self.client_id)
        qs, qds, _, _ = zip(*st)
        self._q = qs
        self._qd = qds
        lim = self._lim
        vmax = self._vmax
        s = sum(qs) + sum(qds)
        # max/min catch the limits; the sum catches NaN and inf (NaN - NaN, inf - inf are NaN)
        if (max(qs) > lim or min(qs) < -lim or max(qds) > vmax or min(qds) < -vmax
                or s - s != 0.0):
            self._diagnose()

    def _diagnose(self) -> None:
        t = self.time
        for j, (q, qd) in enumerate(zip(self._q, self._qd)):
            if not math.isfinite(q):
                raise SimulationUnstableError(f"t = {t:.3f} s: joint {j} angle is {q}")
            if not math.isfinite(qd):
                raise SimulationUnstableError(f"t = {t:.3f} s: joint {j} velocity is {qd}")
            if abs(q) > self._lim:
                raise SimulationUnstableError(
                    f"t = {t:.3f} s: joint {j} angle {q:.3f} rad exceeds the sanity limit "
                    f"sim.max_joint_angle_rad = {self._lim:g} rad")
            if abs(qd) > _MAX_JOINT_VELOCITY * 0.99:
                raise SimulationUnstableError(
                    f"t = {t:.3f} s: joint {j} velocity {qd:.1f} rad/s reached the joint "
                    f"velocity limit ({_MAX_JOINT_VELOCITY:g} rad/s, PyBullet clamps there)")
        raise SimulationUnstableError(f"t = {t:.3f} s: non-finite joint state")  # pragma: no cover

    def sensor_counts(self) -> list[int]:
        """ADC counts of each chamber's pressure sensor now (noise and quantisation)."""
        pa = self._pa
        return [s.counts(c.P - pa) for s, c in zip(self._sensors, self._chambers)]

    def step(self, inlet_open_s: Sequence[float], exhaust_open_s: Sequence[float]) -> None:
        """Advance pneumatics and physics by one tick ``dt``.

        Parameters
        ----------
        inlet_open_s, exhaust_open_s : sequence of float, length n_chambers
            Seconds each chamber's inlet / exhaust valve was open during this tick, in
            ``[0, dt]``; the valve is open for the first that many seconds of the tick.

        Raises
        ------
        ValueError
            Wrong length, a negative, non-finite or longer-than-dt opening time.
        SimulationUnstableError
            The physics state became non-finite or left the sanity limits.
        """
        chambers = self._chambers
        if len(inlet_open_s) != len(chambers) or len(exhaust_open_s) != len(chambers):
            raise ValueError(f"step() needs {len(chambers)} inlet and {len(chambers)} exhaust "
                             f"opening times (got {len(inlet_open_s)} and {len(exhaust_open_s)})")
        dt_tol = self.dt * 1.000001
        for c, ti, te in zip(chambers, inlet_open_s, exhaust_open_s):
            if not (0.0 <= ti <= dt_tol and 0.0 <= te <= dt_tol):
                self._bad_opening(inlet_open_s, exhaust_open_s)
            c.step(ti, te)
        # joint torques: springs, dampers, chamber moments (state at the start of the tick)
        k, cj = self._k, self._c
        if self._uniform:
            m = 0.0
            for ci, coef in self._moment_coef:
                m += coef * (chambers[ci].P - self._pa)
            tau = [m - k * q - cj * qd for q, qd in zip(self._q, self._qd)]
        else:
            pg = [c.P - self._pa for c in chambers]
            tau = [sum(coef * pg[ci] for ci, coef in pj) - k * q - cj * qd
                   for pj, q, qd in zip(self._per_joint, self._q, self._qd)]
        if self._fx != 0.0 or self._fz != 0.0:
            self._add_tip_force(tau)
        cid = self.client_id
        self._set_array(self.body_id, self._joints, p.TORQUE_CONTROL, forces=tau,
                        physicsClientId=cid)
        self._step_sim(physicsClientId=cid)
        self._ticks += 1
        self._read_state()

    def _bad_opening(self, inlet, exhaust) -> None:
        for name, seq in (("inlet_open_s", inlet), ("exhaust_open_s", exhaust)):
            for i, t in enumerate(seq):
                if not (0.0 <= t <= self.dt * 1.000001):
                    raise ValueError(f"step(): {name}[{i}] = {t!r} s, must be in [0, dt = "
                                     f"{self.dt:g}] s (seconds the valve was open this tick)")

    def _add_tip_force(self, tau: list[float]) -> None:
        # generalised force of a world-frame tip force: tau_j = -Fx dz_j + Fz dx_j with
        # d_j = r_tip - r_joint_j (joint axis -y)
        phi = 0.0
        sx, cz = [], []
        for q, li in zip(self._q, self._geo.lens):
            phi += q
            sx.append(li * math.sin(phi))
            cz.append(-li * math.cos(phi))
        dx = dz = 0.0
        fx, fz = self._fx, self._fz
        for j in range(self._n - 1, -1, -1):
            dx += sx[j]
            dz += cz[j]
            tau[j] += -fx * dz + fz * dx

    # ------------------------------------------------------------------ observations

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._ticks * self.dt

    def pressures_pa(self) -> list[float]:
        """True gauge pressure of each chamber, Pa."""
        return [c.P - self._pa for c in self._chambers]

    def tip_position(self) -> tuple[float, float]:
        """True tip position (x, z) in metres, base frame (hanging rest: (0, -length))."""
        phi = 0.0
        x = 0.0
        z = -0.5 * self._geo.l
        for q, li in zip(self._q, self._geo.lens):
            phi += q
            x += li * math.sin(phi)
            z -= li * math.cos(phi)
        return (x, z)

    def centerline(self) -> list[tuple[float, float]]:
        """(x, z) of the base, every joint and the tip, metres, from the base outward."""
        pts = [(0.0, 0.0)]
        phi = 0.0
        x, z = 0.0, -0.5 * self._geo.l
        pts.append((x, z))
        for q, li in zip(self._q, self._geo.lens):
            phi += q
            x += li * math.sin(phi)
            z -= li * math.cos(phi)
            pts.append((x, z))
        return pts

    def mocap(self) -> tuple[float, float]:
        """Tip position (x, z) with Gaussian noise ``cfg.mocap.noise_m`` per axis.

        The caller samples it at ``cfg.mocap.rate_hz``.
        """
        x, z = self.tip_position()
        s = self.cfg.mocap.noise_m
        g = self._rng_mocap.gauss
        return (x + g(0.0, s), z + g(0.0, s)) if s > 0 else (x, z)

    def joint_state(self) -> tuple[list[float], list[float]]:
        """(q, qdot): joint angles (rad, > 0 bends toward +x) and rates (rad/s), base outward."""
        return list(self._q), list(self._qd)

    # ------------------------------------------------------------------ loads and settings

    def apply_tip_force(self, fx: float, fz: float) -> None:
        """Apply a persistent world-frame force (N) at the tip, until changed (0, 0 removes it)."""
        if not (math.isfinite(fx) and math.isfinite(fz)):
            raise ValueError(f"apply_tip_force: force must be finite (got {fx!r}, {fz!r})")
        self._fx, self._fz = float(fx), float(fz)

    def set_gravity(self, enabled: bool) -> None:
        """Switch gravity (cfg.sim.gravity_m_s2 along -z) on or off."""
        g = self._g if enabled else 0.0
        p.setGravity(0.0, 0.0, -g, physicsClientId=self.client_id)

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        self._finalizer()

    def __enter__(self) -> "PlanarArmSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
