"""The robots in PyBullet: one chain simulator for every robot file. A robot is a chain of
segments of rigid links with spring-damper joints (SoMo-style), with pneumatic chambers or
lead-screw motors with rods, water drag, motion capture, IMUs, a camera. The planar arm (the
``robot_config`` schema, the robot of the DeePC paper) is a one-segment planar chain.

Use :func:`make_simulator` (or :class:`ChainSim`) for any loaded robot config.

Discretisation
--------------
Segment ``s`` (length ``L_s``, ``n_s`` links, cell ``l_s = L_s / n_s``) has its joints ("nodes") at
arc lengths ``(i + 1/2) l_s`` from its start (the midpoint rule, whose static tip deflection
converges to Euler-Bernoulli as O(1/n^2): ``F L^3/(3 E I) (1 - 1/(4 n^2))``, -0.25 % at n = 10);
rigid links join consecutive nodes, a stub joins the base to the first node and the last link
ends at the tip. Each node has:

- ``bending = "planar"``: one revolute joint about -y (q > 0 bends toward +x of the link frame);
- ``bending = "3d"``: that joint and a second one about +x (q > 0 bends toward +y), with a tiny
  gimbal link between them;
- ``extensible``: first a prismatic joint along the link axis (q > 0 lengthens).

Joint stiffness ``k = E I / l_s`` per bending joint (the bending stiffness of the ``l_s``-long beam
cell centred on the node) and ``n_s k_axial`` per prismatic joint (the segment's spring rate,
springs in series); damping from ``joint_damping_nms_per_rad`` (and ``axial_damping_ns_per_m``).

Actuators: a chamber with blocked moment ``k_b`` (N m/Pa) pushing its segment toward the direction
``phi = direction_deg + twist_deg`` applies ``k_b p (cos phi, sin phi)`` on the (x, y) bending
joints of every node of its segment: a uniform moment, so the segment bends with constant
curvature. Rods (the tendon arm) run from the base, at radius ``r`` and angle ``psi``, to the tip:
the path length along the chain is ``L0 + G q`` with ``G = [1 (prismatic), -r cos psi, -r sin psi]``
per node; a rod whose motor has pushed it by ``x`` stores ``U = k_rod (G q - x)^2 / 2``, which gives
the joint torques ``-G^T k_rod (G q - x)`` and the force ``k_rod (G q - x)`` on the motor's
carriage. Each motor is a DC motor (R, K_t = K_e, rotor inertia J, gear N, lead-screw lead,
efficiency) on an H-bridge: ``V = V_supply (forward_on - reverse_on) / dt``.

The planar arm
--------------
Its file (``[arm]``, ``[[chambers]]`` with ``side`` and ``joints``) is read as one planar segment
hanging from a fixed base at the origin along -z: ``arm.n_links`` nodes, link lengths ``l`` (``l =
L/n``) and ``l/2`` for the last, which carries ``arm.tip_mass_kg`` at the tip; chamber ``c`` applies
``side_c k_b p_c`` on the joints it spans (``joints``, inclusive; all by default). Its damping is
given as a ratio of the first bending mode: ``joint_damping_nms_per_rad`` (material damping,
stiffness-proportional, it damps the high chain modes) plus PyBullet's link damping
(coefficient ``alpha``, ``-alpha m v (1 + |v|)`` per link, Bullet's form), mass-proportional, with
``alpha`` chosen so that the first mode about the hanging rest (gravity included) has
``arm.damping_ratio``. Its points are reported in its plane: ``tip_position()``, ``mocap()`` and
``centerline()`` give ``(x, z)``; its states are named ``q0 .. q{n-1}, qd0 ..``.

Integration
-----------
A fixed-base chain is integrated with PyBullet's semi-implicit Euler step, its springs and
dampers made implicit: with the joint-space mass matrix ``M`` and bias forces ``b`` (Coriolis and
gravity) of PyBullet at the start of the tick, ``v+`` solves
``(M + h (C + h K)) v+ = M v + h (tau - b - K q)`` and PyBullet is given the torque
``tau - K q - (C + h K) v+``, which makes its own step land on ``v+``. Stiff, light links are then
stable at the 1 ms tick. A floating base (the swimmer) and the planar arm (whose link damping is
PyBullet's own) use explicit torques ``tau - K q - C qdot``; the construction refuses a chain
whose explicit tick would be unstable (spectral radius of the linearised tick >= 1), naming the
parameters to change.

Tick: ``step(on_a_s, on_b_s)``: per channel, the seconds the inlet / exhaust valve (pneumatic) or
the forward / reverse H-bridge (motor) was on, the first that many seconds of the tick. The
chambers integrate their valve flows over the tick (:class:`host.hil_sim.pneumatics.Chamber`) or
the motors move their carriages, then the joint torques from the new pressures (rod positions)
and the state at the start of the tick are applied and PyBullet advances one ``sim.dt_s``. The
joint state is read once per tick, after stepping.

Water (``[fluid]``): resistive-force theory per link, ``F = -(c_t v_t + c_n v_n) l`` with the
link's tangential and normal velocity components at its centre of mass.
"""

from __future__ import annotations

import dataclasses
import math
import os
import random
import weakref
from typing import TYPE_CHECKING, Sequence

import numpy as np
import pybullet as p

from .errors import SimulationUnstableError
from .pneumatics import Chamber, PressureSensor
from .robot_config import load_robot

if TYPE_CHECKING:
    from .robot_config import ChainRobotConfig
    from .robot_config import RobotConfig

__all__ = ["ChainSim", "make_simulator", "SimulationUnstableError"]

_MAX_JOINT_VELOCITY = 1000.0  # rad/s (m/s), PyBullet's clamp (set per joint; its default is 100)
_GIMBAL_MASS_FRACTION = 1e-3


def _disconnect(cid: int) -> None:
    try:
        if p.isConnected(physicsClientId=cid):
            p.disconnect(physicsClientId=cid)
    except Exception:  # interpreter shutdown
        pass


def make_simulator(cfg: "ChainRobotConfig | RobotConfig | str | os.PathLike", seed: int = 0,
                   camera: bool = False) -> "ChainSim":
    """The simulator of any robot: a loaded config (the planar arm's or a chain robot's) or a
    robot name / TOML path.

    Parameters
    ----------
    cfg : robot config, str or Path
    seed : int
        Seed of every sensor's noise; the same seed gives the same run.
    camera : bool
        Build the robot file's camera (and ArUco marker), if it has one.

    Returns
    -------
    ChainSim
    """
    return ChainSim(cfg, seed=seed, camera=camera)


@dataclasses.dataclass
class _Dof:
    kind: str        # "ext", "bx", "by"
    node: int
    segment: int
    stiffness: float
    damping: float
    label: str = ""  # state names: "q" + label, "qd" + label
    desc: str = ""   # in messages: "joint " + desc


class _PlanarArmGeometry:
    """Link lengths, masses, centres of mass and inertias of the planar arm's chain."""

    def __init__(self, cfg: "RobotConfig"):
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


def _tick_spectral_radius(M: np.ndarray, K: np.ndarray, D: np.ndarray, h: float) -> float:
    """Spectral radius of Bullet's semi-implicit Euler tick linearised about rest:
    ``v += h M^-1 (-K q - D v); q += h v``."""
    n = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.zeros((2 * n, 2 * n))
    Av_q = -h * Minv @ K
    Av_v = np.eye(n) - h * Minv @ D
    A[n:, :n] = Av_q
    A[n:, n:] = Av_v
    A[:n, :n] = np.eye(n) + h * Av_q
    A[:n, n:] = h * Av_v
    return float(np.max(np.abs(np.linalg.eigvals(A))))


class ChainSim:
    """PyBullet HIL simulator of any robot (a chain robot file, or the planar arm's).

    Parameters
    ----------
    cfg : robot config, str or Path
        A loaded robot (:func:`host.hil_sim.robot_config.load_robot`: the planar arm's or a
        chain robot's config), or its name / path.
    seed : int
        Seed of every sensor's noise (independent streams: pressure sensors, motion capture,
        IMUs, camera); the same seed gives the same run.
    camera : bool
        Build the camera (and the ArUco marker) of the robot file, if it has one.

    The tick is ``step(on_a_s, on_b_s)``: per channel (chamber or motor), the seconds each valve
    (or H-bridge direction) was on.

    Attributes
    ----------
    cfg : the robot config
    dt : float
        Tick, s (``cfg.sim.dt_s``).
    actuator : str
        ``"pneumatic"`` or ``"motor"``.
    n_channels, n_chambers : int
        Firmware channels: chambers or motors (the same number under both names).
    channel_names : tuple of str
        The chambers' (pneumatic) or rods' (motor) names, in channel order.
    chamber_names : tuple of str
        The chambers' names (empty for a motor robot).
    output_names : tuple of str
        The robot's outputs, in the order of :meth:`mocap` and :meth:`outputs`.
    tip_axes : tuple of str
        The axes of :meth:`tip_position`: ``("x", "z")`` for the planar arm, ``("x", "y", "z")``
        for a chain robot.
    n_dof : int
        Joint coordinates (:meth:`joint_state`).
    client_id, body_id : int
        The PyBullet client (DIRECT) and the robot's multibody, e.g. for a camera.
    camera, marker
        The robot's camera and ArUco marker body, or None.
    natural_frequencies_hz : tuple of float
        Of the chain about its rest (the planar arm: linearised about hanging, with gravity),
        lowest first.
    implicit : bool
        The springs and dampers are integrated implicitly (a fixed-base chain robot).
    damping_alpha : float
        Mass-proportional (PyBullet link) damping coefficient, 1/s (0 but for the planar arm).
    step_spectral_radius : float or None
        Of the linearised explicit tick (None when implicit).
    """

    #: the marker's face sits this far beyond the tip, along the arm's axis (the plate's thickness)
    MARKER_STANDOFF_M = 0.001

    def __init__(self, cfg: "ChainRobotConfig | RobotConfig | str | os.PathLike", seed: int = 0,
                 camera: bool = True):
        if isinstance(cfg, (str, os.PathLike)):
            cfg = load_robot(cfg)
        if hasattr(cfg, "segments"):
            self._planar_arm = False
        elif hasattr(cfg, "arm"):
            self._planar_arm = True
        else:
            raise TypeError(f"ChainSim needs a robot config (load_robot) or a robot name or path, "
                            f"not a {type(cfg).__name__}")
        self.cfg = cfg
        self.dt = float(cfg.sim.dt_s)
        self.actuator = "pneumatic" if self._planar_arm else cfg.robot.actuator
        self.n_chambers = self.n_channels = cfg.n_chambers
        self.output_names = cfg.robot.outputs
        self.chamber_names = tuple(c.name for c in cfg.chambers)
        self.channel_names = (self.chamber_names if self.actuator == "pneumatic"
                              else tuple(r.name for r in cfg.rods))
        self._g = cfg.sim.gravity_m_s2
        self._lim = cfg.sim.max_joint_angle_rad
        self._vmax = 0.99 * _MAX_JOINT_VELOCITY
        # independent random streams (each unaffected by how often the others are sampled)
        root = random.Random(seed)
        self._rng_sensor = random.Random(root.getrandbits(64))
        self._rng_mocap = random.Random(root.getrandbits(64))
        self._np_imu = np.random.default_rng(root.getrandbits(63))
        self._cam_seed = root.getrandbits(31)
        self._ticks = 0
        self._tip_force = np.zeros(3)
        self._fx = self._fz = 0.0

        if self._planar_arm:
            self._layout_planar_arm()
        else:
            self._layout()
            self._actuators()

        self.client_id = cid = p.connect(p.DIRECT)
        if cid < 0:
            raise RuntimeError("PyBullet: could not open a DIRECT physics client")
        self._finalizer = weakref.finalize(self, _disconnect, cid)
        try:
            self._build()
            if not self._planar_arm:
                self._stability_check()
            self.camera = None
            self.marker = None
            if camera and self._camera_spec is not None:
                self._build_camera()
        except Exception:
            self.close()
            raise
        self._read_state()
        self._imu_prev: dict = {}
        self._imu_last: dict = {}
        seg_index = {name: i for i, name in enumerate(self._segment_names)}
        self._imu_link = [self._seg_tip[seg_index[im.segment]][0] for im in self._imus]
        self._imu_every = [max(1, int(round(1.0 / (im.rate_hz * self.dt)))) for im in self._imus]

    # ------------------------------------------------------------------ layout

    def _layout_planar_arm(self) -> None:
        """The planar arm's file as a one-segment planar chain (see the module's docstring)."""
        cfg = self.cfg
        arm = cfg.arm
        self._geo = geo = _PlanarArmGeometry(cfg)
        n = geo.n
        self._n = n
        self._k = k = arm.joint_stiffness_nm_per_rad
        self._c = c = arm.joint_damping_nms_per_rad
        self._dofs = [_Dof("bx", j, 0, k, c, label=str(j), desc=str(j)) for j in range(n)]
        self.n_dof = n
        self._nodes = [((j + 0.5) * geo.l, 0) for j in range(n)]
        self._link_len = list(geo.lens)
        self._stub_len = 0.5 * geo.l
        self._segment_names = ("arm",)
        self._seg_end = [arm.length_m]
        self._seg_last_link = [n - 1]
        self._fixed = True
        self._base_pos = (0.0, 0.0, 0.0)
        self._fluid = None
        self._imus = ()
        self._camera_spec = None
        self._aruco = None
        self.tip_axes = ("x", "z")
        self._mocap_points = "tip"
        self._out_axes = (0, 1)
        self._n_mocap_points = 1
        # joint -> ((chamber index, side * k_bend), ...)
        kb = cfg.pneumatics.bending_moment_nm_per_pa
        per_joint = [tuple((ci, ch.side * kb) for ci, ch in enumerate(cfg.chambers)
                           if ch.joints[0] <= j <= ch.joints[1]) for j in range(n)]
        self._uniform = all(pj == per_joint[0] for pj in per_joint)
        self._per_joint = per_joint
        self._moment_coef = per_joint[0]
        self._B = np.zeros((n, cfg.n_chambers))
        for j, pj in enumerate(per_joint):
            for ci, coef in pj:
                self._B[j, ci] = coef
        self._chambers = [Chamber(cfg.pneumatics, cfg.sim) for _ in cfg.chambers]
        self._sensors = [PressureSensor(cfg.sensor, self._rng_sensor) for _ in cfg.chambers]
        self._pa = cfg.pneumatics.atmosphere_pa
        self._G = np.zeros((0, n))
        self._Krod = np.zeros((n, n))
        self._K = k * np.eye(n)
        self._C = c * np.eye(n)
        self._damping_and_stability_check(geo)

    def _damping_and_stability_check(self, geo: _PlanarArmGeometry) -> None:
        """The planar arm: ``alpha`` for ``arm.damping_ratio`` and the explicit tick's stability,
        from the chain linearised about hanging (before the multibody is built: it needs
        ``alpha``)."""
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
        self.implicit = False
        h = self.dt
        rho = _tick_spectral_radius(M, K, C + self.damping_alpha * M, h)
        self.step_spectral_radius = rho
        if not rho < 1.0:
            n = geo.n
            raise cfg.error("arm.n_links",
                            f"= {n} with the stiffness, damping and mass given makes the explicit "
                            f"{h * 1e3:g} ms step unstable (highest chain mode "
                            f"{w[-1]:.0f} rad/s, w*dt = {w[-1] * h:.2f}, tick spectral radius "
                            f"{rho:.4f} >= 1): lower arm.n_links or "
                            f"arm.joint_damping_nms_per_rad, or sim.dt_s")

    def _layout(self) -> None:
        cfg = self.cfg
        nodes = []      # (arc position, segment index)
        for si, s in enumerate(cfg.segments):
            start = sum(x.length_m for x in cfg.segments[:si])
            for i in range(s.n_links):
                nodes.append((start + (i + 0.5) * s.link_length_m, si))
        self._nodes = nodes
        L = cfg.length_m
        self._seg_start = [sum(x.length_m for x in cfg.segments[:si]) for si in range(len(cfg.segments))]
        dofs: list[_Dof] = []
        for ni, (a, si) in enumerate(nodes):
            s = cfg.segments[si]
            if s.extensible:
                dofs.append(_Dof("ext", ni, si, s.axial_stiffness_n_per_m * s.n_links,
                                 s.axial_damping_ns_per_m * s.n_links))
            dofs.append(_Dof("bx", ni, si, s.joint_stiffness_nm_per_rad, s.joint_damping_nms_per_rad))
            if s.bending == "3d":
                dofs.append(_Dof("by", ni, si, s.joint_stiffness_nm_per_rad,
                                 s.joint_damping_nms_per_rad))
        for i, d in enumerate(dofs):
            d.label = f"{i}_{d.kind}"
            d.desc = f"node {d.node} ({cfg.segments[d.segment].name}) {d.kind}"
        self._dofs = dofs
        self.n_dof = len(dofs)
        # real links: from node i to node i+1 (or the tip)
        ends = [a for a, _ in nodes[1:]] + [L]
        self._link_len = [e - a for (a, _), e in zip(nodes, ends)]
        self._stub_len = nodes[0][0]
        # mass per real link: density integrated over [a_i, end_i]
        def mass_between(a0: float, a1: float) -> tuple[float, float]:
            m = mz = 0.0
            for si, s in enumerate(cfg.segments):
                lo, hi = self._seg_start[si], self._seg_start[si] + s.length_m
                x0, x1 = max(a0, lo), min(a1, hi)
                if x1 > x0:
                    dm = s.mass_kg / s.length_m * (x1 - x0)
                    m += dm
                    mz += dm * (0.5 * (x0 + x1) - a0)
            return m, (mz / m if m > 0 else 0.5 * (a1 - a0))
        self._link_mass, self._link_com = [], []
        for (a, si), e in zip(nodes, ends):
            m, c = mass_between(a, e)
            self._link_mass.append(m)
            self._link_com.append(c)
        # lumped tip masses at each segment's end
        self._point_masses = []   # (link index, distance from its joint, mass)
        for si, s in enumerate(cfg.segments):
            if s.tip_mass_kg > 0:
                end = self._seg_start[si] + s.length_m
                li = max(i for i, (a, _) in enumerate(nodes) if a < end)
                self._point_masses.append((li, end - nodes[li][0], s.tip_mass_kg))
        self._stub_mass = mass_between(0.0, self._stub_len)[0]
        self._seg_last_link = [max(i for i, (_, sj) in enumerate(nodes) if sj == si)
                               for si in range(len(cfg.segments))]
        self._segment_names = tuple(s.name for s in cfg.segments)
        self._seg_end = [self._seg_start[si] + s.length_m for si, s in enumerate(cfg.segments)]
        self._fixed = cfg.base.fixed
        self._base_pos = tuple(cfg.base.position_m)
        self._fluid = cfg.fluid
        self._imus = tuple(cfg.imus)
        self._camera_spec = cfg.camera
        self._aruco = cfg.aruco
        self.tip_axes = ("x", "y", "z")
        mc = cfg.mocap
        self._mocap_points = mc.points
        self._out_axes = (0, 2) if mc.axes == "xz" else (0, 1, 2)
        self._n_mocap_points = mc.n_points
        self.damping_alpha = 0.0

    def _actuators(self) -> None:
        cfg = self.cfg
        n = self.n_dof
        seg_index = {s.name: i for i, s in enumerate(cfg.segments)}
        if self.actuator == "pneumatic":
            B = np.zeros((n, len(cfg.chambers)))
            for ci, ch in enumerate(cfg.chambers):
                si = seg_index[ch.segment]
                phi = math.radians(ch.direction_deg + cfg.segments[si].twist_deg)
                kb = ch.bending_moment_nm_per_pa * ch.sonic_scale
                for di, d in enumerate(self._dofs):
                    if d.segment != si:
                        continue
                    if d.kind == "bx":
                        B[di, ci] = kb * math.cos(phi)
                    elif d.kind == "by":
                        B[di, ci] = kb * math.sin(phi)
            B[np.abs(B) < 1e-15 * max(1e-300, np.abs(B).max())] = 0.0
            self._B = B
            pn = cfg.pneumatics
            self._chambers = []
            for ch in cfg.chambers:
                scale = ch.sonic_scale
                pc = dataclasses.replace(pn, chamber_volume_m3=ch.chamber_volume_m3 * scale,
                                         chamber_compliance_m3_per_pa=pn.chamber_compliance_m3_per_pa * scale)
                self._chambers.append(Chamber(pc, cfg.sim))
            self._sensors = [PressureSensor(cfg.sensor, self._rng_sensor) for _ in cfg.chambers]
            self._pa = pn.atmosphere_pa
            self._G = np.zeros((0, n))
            self._Krod = np.zeros((n, n))
        else:
            G = np.zeros((len(cfg.rods), n))
            for ri, rod in enumerate(cfg.rods):
                psi = math.radians(rod.angle_deg)
                for di, d in enumerate(self._dofs):
                    if d.kind == "ext":
                        G[ri, di] = 1.0
                    elif d.kind == "bx":
                        G[ri, di] = -rod.radius_m * math.cos(psi)
                    elif d.kind == "by":
                        G[ri, di] = -rod.radius_m * math.sin(psi)
            G[np.abs(G) < 1e-15] = 0.0
            self._G = G
            self._krod = np.array([r.stiffness_n_per_m for r in cfg.rods])
            self._Krod = G.T @ (self._krod[:, None] * G)
            m = cfg.motor
            ratio = 2.0 * math.pi * m.gear_ratio / m.lead_m          # motor rad per rod metre
            self._motor_ratio = ratio
            self._m_eff = m.carriage_mass_kg + m.rotor_inertia_kg_m2 * ratio ** 2
            self._f_per_v = m.force_per_torque * m.torque_constant_nm_per_a / m.resistance_ohm
            self._b_motor = m.viscous_n_s_per_m + m.force_per_torque * m.torque_constant_nm_per_a ** 2 * ratio / m.resistance_ohm
            self._x = np.zeros(len(cfg.rods))
            self._xd = np.zeros(len(cfg.rods))
            self._m_per_count = m.m_per_count
            self._B = np.zeros((n, 0))
        self._K = np.diag([d.stiffness for d in self._dofs]) + self._Krod
        self._C = np.diag([d.damping for d in self._dofs])

    # ------------------------------------------------------------------ construction

    def _build(self) -> None:
        cid = self.client_id
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=0, physicsClientId=cid)
        p.setGravity(0.0, 0.0, -self._g, physicsClientId=cid)
        body, inertia, base_inertia = (self._planar_arm_body(cid) if self._planar_arm
                                       else self._chain_body(cid))
        n_links = len(body["linkMasses"])
        self.body_id = b = p.createMultiBody(
            baseCollisionShapeIndex=-1,
            linkCollisionShapeIndices=[-1] * n_links,
            linkOrientations=[[0, 0, 0, 1]] * n_links,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n_links,
            useMaximalCoordinates=False,
            physicsClientId=cid,
            **body)
        # body-level settings (PyBullet applies link damping to the whole multibody)
        alpha = self.damping_alpha
        p.changeDynamics(b, -1, linearDamping=alpha, angularDamping=alpha, physicsClientId=cid)
        p.changeDynamics(b, -1, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=cid)
        if base_inertia is not None:
            p.changeDynamics(b, -1, localInertiaDiagonal=base_inertia, physicsClientId=cid)
        # inertias in a call of their own: PyBullet 3.2 drops localInertiaDiagonal when it comes
        # with damping or activation-state arguments
        for j in range(n_links):
            p.changeDynamics(b, j, jointDamping=0.0, maxJointVelocity=_MAX_JOINT_VELOCITY,
                             linearDamping=alpha, angularDamping=alpha, physicsClientId=cid)
            p.changeDynamics(b, j, localInertiaDiagonal=list(inertia[j]), physicsClientId=cid)
        for j in range(n_links):
            got = p.getDynamicsInfo(b, j, physicsClientId=cid)[2]
            if any(abs(a - e) > 1e-9 * max(1.0, e) for a, e in zip(got, inertia[j])):
                raise RuntimeError(f"PyBullet did not take the inertia of link {j}: {got}")
        p.setJointMotorControlArray(b, list(range(n_links)), p.VELOCITY_CONTROL,
                                    forces=[0.0] * n_links, physicsClientId=cid)
        self._n_pb_links = n_links
        self._joints = list(range(n_links))
        self._pb_link_len = []   # per PyBullet link: length of geometry (0 for gimbals)
        real = set(self._real_link_index)
        k = 0
        for j in range(n_links):
            if j in real:
                self._pb_link_len.append(self._link_len[k])
                k += 1
            else:
                self._pb_link_len.append(0.0)
        self._tip_link = n_links - 1
        self._tip_offset = [0.0, 0.0, -self._link_len[-1]]
        # per segment: the PyBullet index of its last real link (its tip frame) and distal offset
        self._seg_tip = []
        for si, end in enumerate(self._seg_end):
            ni = self._seg_last_link[si]
            self._seg_tip.append((self._real_link_index[ni], end - self._nodes[ni][0]))

    def _planar_arm_body(self, cid: int) -> tuple[dict, list, None]:
        """The planar arm's multibody: one revolute link per node (createMultiBody's arguments,
        the links' inertias, no base inertia)."""
        geo = self._geo
        arm = self.cfg.arm
        n, l = geo.n, geo.l
        hx, hy = arm.thickness_m / 2, arm.width_m / 2
        base_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, l / 4],
                                       visualFramePosition=[0, 0, -l / 4],
                                       rgbaColor=[0.3, 0.3, 0.3, 1], physicsClientId=cid)
        vis = []
        for i, li in enumerate(geo.lens):
            vis.append(p.createVisualShape(p.GEOM_BOX, halfExtents=[hx, hy, li / 2],
                                           visualFramePosition=[0, 0, -li / 2],
                                           rgbaColor=[0.9, 0.6 if i % 2 else 0.5, 0.2, 1],
                                           physicsClientId=cid))
        self._real_link_index = list(range(n))
        self._dof_joint = list(range(n))
        self._base_orn = [0, 0, 0, 1]
        body = dict(
            baseMass=0.0,
            baseVisualShapeIndex=base_vis,
            basePosition=[0, 0, 0],
            linkMasses=geo.masses,
            linkVisualShapeIndices=vis,
            linkPositions=[[0, 0, -l / 2]] + [[0, 0, -l]] * (n - 1),
            linkInertialFramePositions=[[0, 0, zc] for zc in geo.com],
            linkParentIndices=list(range(n)),
            linkJointTypes=[p.JOINT_REVOLUTE] * n,
            linkJointAxis=[[0, -1, 0]] * n)
        return body, geo.inertia, None

    def _chain_body(self, cid: int) -> tuple[dict, list, list | None]:
        """A chain robot's multibody: per node its joints (a gimbal link between two), the real
        link last (createMultiBody's arguments, the links' inertias, the floating base's)."""
        cfg = self.cfg
        masses, vis, pos, inert_pos, inertia, parents, jtypes, axes = [], [], [], [], [], [], [], []
        self._real_link_index = []
        self._dof_joint = []
        colours = [(0.15, 0.15, 0.15, 1), (0.25, 0.25, 0.25, 1)]
        parent = 0   # PyBullet parent index: 0 = base, k = link k-1
        nodes = self._nodes
        for ni, (a, si) in enumerate(nodes):
            s = cfg.segments[si]
            prev_len = self._stub_len if ni == 0 else self._link_len[ni - 1]
            kinds = [d.kind for d in self._dofs if d.node == ni]
            li_len = self._link_len[ni]
            m_real = self._link_mass[ni]
            r = 0.5 * (s.diameter_m or s.thickness_m)
            for k, kind in enumerate(kinds):
                last = k == len(kinds) - 1
                first = k == 0
                jpos = [0.0, 0.0, -prev_len] if first else [0.0, 0.0, 0.0]
                if last:
                    mt = sum(pm for li, _, pm in self._point_masses if li == ni)
                    dt_ = [d for li, d, _ in self._point_masses if li == ni]
                    m = m_real + mt
                    zc_r = -self._link_com[ni]
                    zc = (m_real * zc_r + sum(-d * pm for li, d, pm in self._point_masses if li == ni)) / m
                    w, t = (s.width_m, s.thickness_m)
                    ix = m_real * (li_len ** 2 + w ** 2) / 12 + m_real * (zc_r - zc) ** 2
                    iy = m_real * (li_len ** 2 + t ** 2) / 12 + m_real * (zc_r - zc) ** 2
                    for d in dt_:
                        ix += mt * (zc + d) ** 2
                        iy += mt * (zc + d) ** 2
                    iz = m_real * (w ** 2 + t ** 2) / 12 + 1e-12
                    masses.append(m)
                    inert_pos.append([0.0, 0.0, zc])
                    inertia.append((ix, iy, iz))
                    if s.diameter_m:
                        v = p.createVisualShape(p.GEOM_CYLINDER, radius=r, length=li_len,
                                                visualFramePosition=[0, 0, -li_len / 2],
                                                rgbaColor=colours[ni % 2], physicsClientId=cid)
                    else:
                        v = p.createVisualShape(p.GEOM_BOX, halfExtents=[s.thickness_m / 2, s.width_m / 2, li_len / 2],
                                                visualFramePosition=[0, 0, -li_len / 2],
                                                rgbaColor=colours[ni % 2], physicsClientId=cid)
                    vis.append(v)
                    self._real_link_index.append(len(masses) - 1)
                else:
                    mg = max(m_real * _GIMBAL_MASS_FRACTION, 1e-7)
                    masses.append(mg)
                    inert_pos.append([0.0, 0.0, 0.0])
                    ig = mg * r * r * 0.4 + 1e-14
                    inertia.append((ig, ig, ig))
                    vis.append(-1)
                pos.append(jpos)
                parents.append(parent)
                parent = len(masses)
                if kind == "ext":
                    jtypes.append(p.JOINT_PRISMATIC)
                    axes.append([0, 0, -1])
                elif kind == "bx":
                    jtypes.append(p.JOINT_REVOLUTE)
                    axes.append([0, -1, 0])
                else:
                    jtypes.append(p.JOINT_REVOLUTE)
                    axes.append([1, 0, 0])
                self._dof_joint.append(len(masses) - 1)
        s0 = cfg.segments[0]
        r0 = 0.5 * (s0.diameter_m or s0.thickness_m)
        base_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[r0 * 1.4, r0 * 1.4, max(self._stub_len / 2, 1e-3)],
                                       visualFramePosition=[0, 0, -self._stub_len / 2],
                                       rgbaColor=[0.1, 0.1, 0.1, 1], physicsClientId=cid)
        if cfg.base.body_axis == "-z":
            orn = [0, 0, 0, 1]
        else:  # local -z -> world -x: rotation about +y by +90 degrees
            orn = list(p.getQuaternionFromEuler([0, math.pi / 2, 0]))
        self._base_orn = orn
        fixed = self._fixed
        base_mass = 0.0 if fixed else cfg.base.mass_kg + self._stub_mass
        base_inertia = None
        if not fixed:
            L0 = self._stub_len
            ib = base_mass * (L0 ** 2 + (2 * r0) ** 2) / 12 + 1e-9
            base_inertia = [ib, ib, base_mass * r0 * r0 * 0.5 + 1e-9]
        body = dict(
            baseMass=base_mass,
            baseVisualShapeIndex=base_vis,
            basePosition=list(cfg.base.position_m),
            baseOrientation=orn,
            baseInertialFramePosition=[0, 0, -self._stub_len / 2],
            linkMasses=masses,
            linkVisualShapeIndices=vis,
            linkPositions=pos,
            linkInertialFramePositions=inert_pos,
            linkParentIndices=parents,
            linkJointTypes=jtypes,
            linkJointAxis=axes)
        return body, inertia, base_inertia

    def _stability_check(self) -> None:
        """A chain robot: implicit springs for a fixed base; explicit (floating base): refuse an
        unstable tick."""
        q0 = [0.0] * self.n_dof
        if self._fixed:
            M = np.array(p.calculateMassMatrix(self.body_id, q0, physicsClientId=self.client_id))
        else:
            M = np.array(p.calculateMassMatrix(self.body_id, [0.0] * (self.n_dof + 7),
                                               physicsClientId=self.client_id))
            M = M[6:, 6:] if M.shape[0] == self.n_dof + 6 else M[-self.n_dof:, -self.n_dof:]
        w2 = np.linalg.eigvals(np.linalg.solve(M, self._K)).real
        self.natural_frequencies_hz = tuple(sorted(float(math.sqrt(max(x, 0.0)) / (2 * math.pi)) for x in w2))
        self.implicit = self._fixed
        self.step_spectral_radius = None
        if self.implicit:
            return
        h = self.dt
        rho = _tick_spectral_radius(M, self._K, self._C, h)
        self.step_spectral_radius = rho
        if not rho < 1.0 + 1e-9:
            w = 2 * math.pi * self.natural_frequencies_hz[-1]
            raise self.cfg.error("segments", f"make the explicit {h * 1e3:g} ms step of this floating "
                                             f"chain unstable (highest mode {w:.0f} rad/s, w*dt = "
                                             f"{w * h:.2f}, tick spectral radius {rho:.4f}): fewer "
                                             f"links, softer joints or more joint damping")

    def _build_camera(self) -> None:
        from .camera import ArucoMarkerBody, Camera, CameraConfig

        c = self._camera_spec
        cc = CameraConfig(width=c.width, height=c.height, fov_deg=c.fov_deg, eye=c.eye, target=c.target,
                          up=c.up, near_m=c.near_m, far_m=c.far_m, grey=c.grey, noise_std=c.noise_std,
                          rate_hz=c.rate_hz, background_rgb=c.background_rgb, supersample=c.supersample)
        self.camera = Camera(self.client_id, cc, seed=self._cam_seed)
        if self._aruco is not None:
            a = self._aruco
            self.marker = ArucoMarkerBody(self.client_id, a.size_m, marker_id=a.marker_id,
                                          dictionary=a.dictionary)
            self._place_marker()

    # ------------------------------------------------------------------ state

    def _read_state(self) -> None:
        if self._planar_arm:
            # one revolute joint per link: the joint states as Python floats (the hot path)
            st = p.getJointStates(self.body_id, self._joints, physicsClientId=self.client_id)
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
            return
        st = p.getJointStates(self.body_id, self._joints, physicsClientId=self.client_id)
        dj = self._dof_joint
        self._q = np.array([st[j][0] for j in dj])
        self._qd = np.array([st[j][1] for j in dj])
        s = float(self._q.sum() + self._qd.sum())
        if not math.isfinite(s) or np.abs(self._q).max() > self._lim or \
                np.abs(self._qd).max() > self._vmax:
            self._diagnose()
        if not self._fixed:
            pos, orn = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client_id)
            lin, ang = p.getBaseVelocity(self.body_id, physicsClientId=self.client_id)
            self._base = (pos, orn, lin, ang)
            if not all(math.isfinite(v) for v in (*pos, *lin, *ang)):
                raise SimulationUnstableError(f"t = {self.time:.3f} s: non-finite base state "
                                              f"(position {pos}, velocity {lin})")

    def _diagnose(self) -> None:
        t = self.time
        lim = self._lim
        for d, q, qd in zip(self._dofs, self._q, self._qd):
            name = d.desc
            ext = d.kind == "ext"
            if not math.isfinite(q):
                raise SimulationUnstableError(f"t = {t:.3f} s: joint {name} "
                                              f"{'extension' if ext else 'angle'} is {q}")
            if not math.isfinite(qd):
                raise SimulationUnstableError(f"t = {t:.3f} s: joint {name} velocity is {qd}")
            if not ext and abs(q) > lim:
                raise SimulationUnstableError(
                    f"t = {t:.3f} s: joint {name} angle {q:.3f} rad exceeds the sanity limit "
                    f"sim.max_joint_angle_rad = {lim:g} rad")
            if abs(qd) > self._vmax:
                unit = "m/s" if ext else "rad/s"
                raise SimulationUnstableError(
                    f"t = {t:.3f} s: joint {name} velocity {qd:.1f} {unit} reached the joint "
                    f"velocity limit ({_MAX_JOINT_VELOCITY:g} {unit}, PyBullet clamps there)")
        # a prismatic joint beyond the angle limit in metres is allowed (extension): nothing failed

    # ------------------------------------------------------------------ tick

    def sensor_counts(self) -> list[int]:
        """ADC counts of each chamber's pressure sensor now (noise and quantisation); zeros for
        a motor robot."""
        if self.actuator != "pneumatic":
            return [0] * self.n_channels
        pa = self._pa
        return [s.counts(c.P - pa) for s, c in zip(self._sensors, self._chambers)]

    def encoder_counts(self) -> list[int]:
        """Quadrature encoder counts of each motor (motor robots); empty for a pneumatic one."""
        if self.actuator != "motor":
            return []
        mpc = self._m_per_count
        return [int(math.floor(x / mpc + 0.5)) for x in self._x]

    def step(self, on_a_s: Sequence[float], on_b_s: Sequence[float]) -> None:
        """Advance the actuators and the physics by one tick ``dt``.

        Parameters
        ----------
        on_a_s, on_b_s : sequence of float, length n_channels
            Pneumatic: seconds each chamber's inlet / exhaust valve was open during this tick;
            motor: seconds each motor's H-bridge drove forward / reverse. Each in ``[0, dt]``, on
            for the first that many seconds of the tick.

        Raises
        ------
        ValueError
            Wrong length, a negative, non-finite or longer-than-dt on-time (nothing is stepped).
        SimulationUnstableError
            The physics state became non-finite or left the sanity limits.
        """
        n = self.n_channels
        pneumatic = self.actuator == "pneumatic"
        if len(on_a_s) != n or len(on_b_s) != n:
            what = ("inlet", "exhaust", "opening times") if pneumatic else ("forward", "reverse", "on-times")
            raise ValueError(f"step() needs {n} {what[0]} and {n} {what[1]} {what[2]} "
                             f"(got {len(on_a_s)} and {len(on_b_s)})")
        tol = self.dt * 1.000001
        for a, b in zip(on_a_s, on_b_s):
            if not (0.0 <= a <= tol and 0.0 <= b <= tol):
                self._bad_on_time(on_a_s, on_b_s)
        if self._planar_arm:
            self._step_planar_arm(on_a_s, on_b_s)
        else:
            self._step_chain(on_a_s, on_b_s)
        self._ticks += 1
        self._read_state()
        if self._imu_every:
            due = [k for k, e in enumerate(self._imu_every) if self._ticks % e == 0]
            if due:
                self._sample_imus(due)

    def _bad_on_time(self, on_a, on_b) -> None:
        if self.actuator == "pneumatic":
            names, what = ("inlet_open_s", "exhaust_open_s"), "seconds the valve was open this tick"
        else:
            names, what = ("forward_on_s", "reverse_on_s"), "seconds the H-bridge drove this tick"
        for name, seq in zip(names, (on_a, on_b)):
            for i, t in enumerate(seq):
                if not (0.0 <= t <= self.dt * 1.000001):
                    raise ValueError(f"step(): {name}[{i}] = {t!r} s, must be in [0, dt = "
                                     f"{self.dt:g}] s ({what})")

    def _step_planar_arm(self, inlet_open_s, exhaust_open_s) -> None:
        """The planar arm's tick: explicit joint torques in Python floats (springs, dampers and
        chamber moments from the state at the start of the tick; PyBullet's link damping)."""
        chambers = self._chambers
        for c, ti, te in zip(chambers, inlet_open_s, exhaust_open_s):
            c.step(ti, te)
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
            self._add_planar_tip_force(tau)
        cid = self.client_id
        p.setJointMotorControlArray(self.body_id, self._joints, p.TORQUE_CONTROL, forces=tau,
                                    physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)

    def _add_planar_tip_force(self, tau: list[float]) -> None:
        # generalised force of a world-frame tip force: tau_j = -Fx dz_j + Fz dx_j with
        # d_j = r_tip - r_joint_j (joint axis -y; a force along y has none)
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

    def _step_chain(self, on_a_s, on_b_s) -> None:
        h = self.dt
        q, qd = self._q, self._qd
        tau = np.zeros(self.n_dof)
        if self.actuator == "pneumatic":
            pg = np.empty(self.n_channels)
            pa = self._pa
            for i, (c, a, b) in enumerate(zip(self._chambers, on_a_s, on_b_s)):
                c.step(a, b)
                pg[i] = c.P - pa
            tau += self._B @ pg
        else:
            tau += self._motor_step(on_a_s, on_b_s)
        if self._tip_force.any():
            tau += self._tip_generalised_force()
        cid = self.client_id
        if self.implicit:
            qs = q.tolist()
            M = np.array(p.calculateMassMatrix(self.body_id, qs, physicsClientId=cid))
            bias = np.array(p.calculateInverseDynamics(self.body_id, qs, qd.tolist(), [0.0] * self.n_dof,
                                                       physicsClientId=cid))
            D = self._C + h * self._K
            A = M + h * D
            v_next = np.linalg.solve(A, M @ qd + h * (tau - bias - self._K @ q))
            torque = tau - self._K @ q - D @ v_next
        else:
            torque = tau - self._K @ q - self._C @ qd
        if self._fluid is not None:
            self._apply_drag()
        forces = [0.0] * self._n_pb_links
        for dj, t in zip(self._dof_joint, torque.tolist()):
            forces[dj] = t
        p.setJointMotorControlArray(self.body_id, self._joints, p.TORQUE_CONTROL, forces=forces,
                                    physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)

    def _motor_step(self, fwd, rev) -> np.ndarray:
        h = self.dt
        m = self.cfg.motor
        v = m.supply_v * (np.asarray(fwd, float) - np.asarray(rev, float)) / h
        T = self._krod * (self._G @ self._q - self._x)          # rod tension, N (>0 stretched)
        # carriage: m x'' = f_v V + T - b x' (back-EMF and viscous damping implicit)
        xd = (self._xd + h * (self._f_per_v * v + T) / self._m_eff) / (1.0 + h * self._b_motor / self._m_eff)
        self._xd = xd
        self._x = self._x + h * xd
        lim = 1.5 * m.travel_m
        if np.abs(self._x).max() > lim:
            i = int(np.argmax(np.abs(self._x)))
            raise SimulationUnstableError(f"t = {self.time:.3f} s: rod {self.cfg.rods[i].name} at "
                                          f"{self._x[i] * 1e3:.2f} mm ran past its lead screw "
                                          f"(1.5 x motor.travel_m = {lim * 1e3:.1f} mm)")
        # the rods' joint torques at the new carriage positions; their stiffness part K_rod q is
        # in self._K (implicit), the motor part is the explicit -G^T k (-x)
        return self._G.T @ (self._krod * self._x)

    def _tip_generalised_force(self) -> np.ndarray:
        cid = self.client_id
        n = self.n_dof
        qs = self._q.tolist()
        zero = [0.0] * n
        # the point is given in the link frame (checked: the static deflection then matches
        # Euler-Bernoulli to 0.3 %; in the centre-of-mass frame it would be half a link short)
        jl, _ = p.calculateJacobian(self.body_id, self._tip_link, self._tip_offset, qs, zero, zero,
                                    physicsClientId=cid)
        J = np.array(jl)
        if J.shape[1] != n:
            J = J[:, -n:]
        # PyBullet's Jacobian is expressed in the base frame: rotate the world force into it
        orn = self._base[1] if not self._fixed else self._base_orn
        R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return J.T @ (R.T @ self._tip_force)

    def _apply_drag(self) -> None:
        fl = self.cfg.fluid
        cn, ct = fl.normal_drag_n_s_per_m2, fl.tangential_drag_n_s_per_m2
        cid = self.client_id
        b = self.body_id
        states = p.getLinkStates(b, self._real_link_index, computeLinkVelocity=1, physicsClientId=cid)
        for li, st in zip(self._real_link_index, states):
            pos, orn, v = st[0], st[1], st[6]
            length = self._pb_link_len[li]
            # link axis: local -z in world
            x, y, z, w = orn
            tx = -(2 * (x * z + w * y))
            ty = -(2 * (y * z - w * x))
            tz = -(1 - 2 * (x * x + y * y))
            vt = v[0] * tx + v[1] * ty + v[2] * tz
            vn = (v[0] - vt * tx, v[1] - vt * ty, v[2] - vt * tz)
            f = (-(ct * vt * tx + cn * vn[0]) * length, -(ct * vt * ty + cn * vn[1]) * length,
                 -(ct * vt * tz + cn * vn[2]) * length)
            p.applyExternalForce(b, li, f, pos, p.WORLD_FRAME, physicsClientId=cid)
        if self._fixed:
            return
        # the base (head's rigid couple and stub)
        pos, orn, lin, _ = self._base
        lb = max(self._stub_len, 1e-3)
        x, y, z, w = orn
        tx, ty, tz = -(2 * (x * z + w * y)), -(2 * (y * z - w * x)), -(1 - 2 * (x * x + y * y))
        vt = lin[0] * tx + lin[1] * ty + lin[2] * tz
        f = tuple(-(ct * vt * t_ + cn * (v_ - vt * t_)) * lb for t_, v_ in zip((tx, ty, tz), lin))
        com = p.getBasePositionAndOrientation(b, physicsClientId=cid)[0]
        p.applyExternalForce(b, -1, f, com, p.WORLD_FRAME, physicsClientId=cid)

    # ------------------------------------------------------------------ observations

    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self._ticks * self.dt

    def channel_values(self) -> list[float]:
        """True gauge pressure (Pa) of each chamber, or position (m) of each motor's rod."""
        if self.actuator == "pneumatic":
            return [c.P - self._pa for c in self._chambers]
        return self._x.tolist()

    pressures_pa = channel_values

    def _link_frames(self) -> list:
        return p.getLinkStates(self.body_id, self._real_link_index, computeForwardKinematics=1,
                               physicsClientId=self.client_id)

    def centerline(self):
        """The base joint, every node and the tip, from the base outward: world points, an
        ndarray (k, 3); the planar arm: a list of (x, z) in its plane (base at the origin)."""
        if self._planar_arm:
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
        pts = [self._base_frame_origin()]
        frames = self._link_frames()
        for st in frames:
            pts.append(np.array(st[4]))
        last = frames[-1]
        R = np.array(p.getMatrixFromQuaternion(last[5])).reshape(3, 3)
        pts.append(np.array(last[4]) + R @ np.array(self._tip_offset))
        return np.array(pts)

    def _base_frame_origin(self) -> np.ndarray:
        """The base frame's origin (PyBullet reports the base's centre of mass)."""
        if self._fixed:
            return np.array(self._base_pos, dtype=float)
        com, orn = self._base[0], self._base[1]
        R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.array(com) - R @ np.array([0.0, 0.0, -self._stub_len / 2])

    def tip_position(self) -> tuple[float, ...]:
        """True tip position, m: (x, y, z) in the world; the planar arm: (x, z) in its plane
        (base frame, hanging rest (0, -length))."""
        if self._planar_arm:
            phi = 0.0
            x = 0.0
            z = -0.5 * self._geo.l
            for q, li in zip(self._q, self._geo.lens):
                phi += q
                x += li * math.sin(phi)
                z -= li * math.cos(phi)
            return (x, z)
        st = p.getLinkState(self.body_id, self._tip_link, computeForwardKinematics=1,
                            physicsClientId=self.client_id)
        R = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return tuple((np.array(st[4]) + R @ np.array(self._tip_offset)).tolist())

    def tip_pose(self) -> tuple[np.ndarray, tuple]:
        """The tip's world position (3,) and orientation (quaternion x, y, z, w) from PyBullet's
        forward kinematics (every robot, the planar arm too)."""
        st = p.getLinkState(self.body_id, self._tip_link, computeForwardKinematics=1,
                            physicsClientId=self.client_id)
        R = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return np.array(st[4]) + R @ np.array(self._tip_offset), st[5]

    def outputs(self) -> list[float]:
        """The robot's outputs without noise (the motion-capture points, in output order: the
        tip's coordinates or equally spaced centerline points; the planar arm: tip x, z)."""
        ax = self._out_axes
        if self._mocap_points == "tip":
            tip = self.tip_position()
            return [tip[a] for a in ax]
        pts = self.centerline()
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        want = np.linspace(0.0, s[-1], self._n_mocap_points)
        out = []
        for w in want:
            i = min(int(np.searchsorted(s, w, side="right")) - 1, len(seg) - 1)
            f = (w - s[i]) / seg[i] if seg[i] > 0 else 0.0
            pt = pts[i] + f * (pts[i + 1] - pts[i])
            out.extend(float(pt[a]) for a in ax)
        return out

    def mocap(self) -> tuple[float, ...]:
        """The outputs with Gaussian noise ``mocap.noise_m`` per coordinate (the planar arm:
        the tip (x, z)). The caller samples it at ``cfg.mocap.rate_hz``."""
        y = self.outputs()
        s = self.cfg.mocap.noise_m
        if s > 0:
            g = self._rng_mocap.gauss
            y = [v + g(0.0, s) for v in y]
        return tuple(y)

    def joint_state(self) -> tuple[list[float], list[float]]:
        """(q, qdot): joint positions (rad; m for a prismatic joint) and rates, base outward
        (the planar arm: one angle per joint, > 0 bends toward +x)."""
        return list(map(float, self._q)), list(map(float, self._qd))

    def state(self) -> list[float]:
        """The full state: joint positions and rates, then (floating base) base position,
        quaternion, linear and angular velocity, then (motors) rod positions and rates."""
        q, qd = self.joint_state()
        out = q + qd
        if not self._fixed:
            pos, orn, lin, ang = self._base
            out += list(pos) + list(orn) + list(lin) + list(ang)
        if self.actuator == "motor":
            out += self._x.tolist() + self._xd.tolist()
        return out

    def state_names(self) -> list[str]:
        """Names of :meth:`state`'s components (the planar arm: q0 .. q{n-1}, qd0 .. qd{n-1})."""
        names = [f"q{d.label}" for d in self._dofs]
        names += [f"qd{d.label}" for d in self._dofs]
        if not self._fixed:
            names += ["base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw",
                      "base_vx", "base_vy", "base_vz", "base_wx", "base_wy", "base_wz"]
        if self.actuator == "motor":
            names += [f"rod_{r.name}" for r in self.cfg.rods] + [f"rod_{r.name}_v" for r in self.cfg.rods]
        return names

    def base_position(self) -> tuple[float, float, float]:
        """The base frame's origin in the world, m (fixed: the robot file's base position)."""
        return tuple(self._base_frame_origin().tolist())

    def _sample_imus(self, due: list[int]) -> None:
        cid = self.client_id
        g = np.array([0.0, 0.0, -self._g])
        t = self.time
        for k in due:
            im = self._imus[k]
            li = self._imu_link[k]
            st = p.getLinkState(self.body_id, li, computeLinkVelocity=1, computeForwardKinematics=1,
                                physicsClientId=cid)
            R = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
            v = np.array(st[6])
            w = np.array(st[7])
            prev = self._imu_prev.get(k)
            # acceleration: the velocity difference over the IMU's own sample period
            a = (v - prev[1]) / (t - prev[0]) if prev is not None and t > prev[0] else np.zeros(3)
            self._imu_prev[k] = (t, v)
            f = R.T @ (a - g) + np.array(im.accel_bias_m_s2)
            gy = R.T @ w + np.array(im.gyro_bias_rad_s)
            if im.accel_noise_m_s2 > 0:
                f = f + self._np_imu.normal(0.0, im.accel_noise_m_s2, 3)
            if im.gyro_noise_rad_s > 0:
                gy = gy + self._np_imu.normal(0.0, im.gyro_noise_rad_s, 3)
            self._imu_last[k] = {"name": im.name, "t": t, "accel_m_s2": f.tolist(), "gyro_rad_s": gy.tolist(),
                                 "orientation_true": R.tolist()}

    def imu(self) -> list[dict]:
        """The latest sample of each IMU (taken every 1 / rate_hz of simulated time, held in
        between): specific force (m/s^2) and angular rate (rad/s) in its segment-tip frame, with
        bias and white noise, its time ``t`` and (for tests) the true orientation. Empty for a
        robot without IMUs (the planar arm)."""
        missing = [k for k in range(len(self._imus)) if k not in self._imu_last]
        if missing:
            self._sample_imus(missing)
        return [dict(self._imu_last[k]) for k in range(len(self._imus))]

    def _place_marker(self) -> None:
        if self.marker is None:
            return
        from .camera import marker_pose_on_frame

        st = p.getLinkState(self.body_id, self._tip_link, computeForwardKinematics=1,
                            physicsClientId=self.client_id)
        # on the tip spacer, its face looking out along the arm (the link's -z), image x = link x
        pos, quat = marker_pose_on_frame(st[4], st[5],
                                         offset_local=(0.0, 0.0, self._tip_offset[2] - self.MARKER_STANDOFF_M),
                                         normal_local=(0.0, 0.0, -1.0), x_local=(1.0, 0.0, 0.0))
        self.marker.set_pose(pos, quat)

    def aruco_tracker(self):
        """A :class:`host.sense.aruco.ArucoTracker` with this camera's calibration (intrinsics,
        no distortion, its pose in the world) and the robot's marker."""
        if self.camera is None or self._aruco is None:
            raise ValueError(f"{self.cfg.robot.name} has no camera with an ArUco marker")
        from host.sense.aruco import ArucoTracker

        a = self._aruco
        return ArucoTracker(self.camera.intrinsics(), self.camera.distortion(), a.size_m,
                            dictionary=a.dictionary, marker_id=a.marker_id,
                            camera_pose=self.camera.extrinsics())

    def tip_from_marker(self, detection) -> np.ndarray:
        """The tip position (world, m) from an ArUco detection: the marker's centre less its
        standoff along the marker's normal."""
        if detection is None or detection.position_world is None:
            raise ValueError("tip_from_marker needs a detection with a world position (camera_pose given)")
        n = np.asarray(detection.rotation_world)[:, 2]
        return np.asarray(detection.position_world) - self.MARKER_STANDOFF_M * n

    def render(self) -> np.ndarray:
        """A camera frame (uint8; grey (H, W) or RGB (H, W, 3)); the marker follows the tip.
        Raises ValueError for a robot without a camera (or built with camera=False)."""
        if self.camera is None:
            raise ValueError(f"{self.cfg.robot.name} has no [camera] (or it was built with camera=False)")
        self._place_marker()
        return self.camera.render()

    # ------------------------------------------------------------------ loads and settings

    def apply_tip_force(self, fx: float, fy: float, fz: float | None = None) -> None:
        """A persistent world-frame force (N) on the tip, until changed; (0, 0, 0) removes it.
        With two arguments, (fx, fz), as for the planar arm (on which a y force does nothing)."""
        if fz is None:
            fx, fy, fz = fx, 0.0, fy
        f = np.array([fx, fy, fz], dtype=float)
        if not np.all(np.isfinite(f)):
            raise ValueError(f"apply_tip_force: force must be finite (got {fx!r}, {fy!r}, {fz!r})")
        self._tip_force = f
        self._fx, self._fz = float(fx), float(fz)

    def set_gravity(self, enabled: bool) -> None:
        """Switch gravity (cfg.sim.gravity_m_s2 along -z) on or off."""
        self._g = self.cfg.sim.gravity_m_s2 if enabled else 0.0
        p.setGravity(0.0, 0.0, -self._g, physicsClientId=self.client_id)

    def set_chamber_pressures(self, pa: Sequence[float]) -> None:
        """Set each chamber's gauge pressure directly (tests, calibration): no valve flow."""
        if self.actuator != "pneumatic":
            raise ValueError(f"{self.cfg.robot.name} has no chambers (its actuators are motors)")
        if len(pa) != len(self._chambers):
            raise ValueError(f"set_chamber_pressures needs {len(self._chambers)} pressures (got {len(pa)})")
        for c, v in zip(self._chambers, pa):
            c.p = float(v)

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        self._finalizer()

    def __enter__(self) -> "ChainSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
