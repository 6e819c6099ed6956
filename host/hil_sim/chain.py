"""Chain robots in PyBullet: segments of rigid links with spring-damper joints (SoMo-style),
pneumatic chambers or lead-screw motors with rods, water drag, motion capture, IMUs, a camera.

Discretisation
--------------
Segment ``s`` (length ``L_s``, ``n_s`` links, cell ``l_s = L_s / n_s``) has its joints ("nodes") at
arc lengths ``(i + 1/2) l_s`` from its start (the midpoint rule of the planar arm, whose static
tip deflection converges to Euler-Bernoulli as O(1/n^2)); rigid links join consecutive nodes, a
stub joins the base to the first node and the last link ends at the tip. Each node has:

- ``bending = "planar"``: one revolute joint about -y (q > 0 bends toward +x of the link frame);
- ``bending = "3d"``: that joint and a second one about +x (q > 0 bends toward +y), with a tiny
  gimbal link between them;
- ``extensible``: first a prismatic joint along the link axis (q > 0 lengthens).

Joint stiffness ``k = E I / l_s`` per bending joint and ``n_s k_axial`` per prismatic joint (the
segment's spring rate, springs in series); damping from ``joint_damping_nms_per_rad`` (and
``axial_damping_ns_per_m``).

Actuators: a chamber with blocked moment ``k_b`` (N m/Pa) pushing its segment toward the direction
``phi = direction_deg + twist_deg`` applies ``k_b p (cos phi, sin phi)`` on the (x, y) bending
joints of every node of its segment: a uniform moment, so the segment bends with constant
curvature. Rods (the tendon arm) run from the base, at radius ``r`` and angle ``psi``, to the tip:
the path length along the chain is ``L0 + G q`` with ``G = [1 (prismatic), -r cos psi, -r sin psi]``
per node; a rod whose motor has pushed it by ``x`` stores ``U = k_rod (G q - x)^2 / 2``, which gives
the joint torques ``-G^T k_rod (G q - x)`` and the force ``k_rod (G q - x)`` on the motor's
carriage. Each motor is a DC motor (R, K_t = K_e, rotor inertia J, gear N, lead-screw lead,
efficiency) on an H-bridge: ``V = V_supply (forward_on - reverse_on) / dt``.

Integration
-----------
A fixed-base chain is integrated with PyBullet's semi-implicit Euler step, its springs and
dampers made implicit: with the joint-space mass matrix ``M`` and bias forces ``b`` (Coriolis and
gravity) of PyBullet at the start of the tick, ``v+`` solves
``(M + h (C + h K)) v+ = M v + h (tau - b - K q)`` and PyBullet is given the torque
``tau - K q - (C + h K) v+``, which makes its own step land on ``v+``. Stiff, light links are then
stable at the 1 ms tick. A floating base (the swimmer) uses explicit torques, and the
construction refuses a chain whose tick would be unstable.

Water (``[fluid]``): resistive-force theory per link, ``F = -(c_t v_t + c_n v_n) l`` with the
link's tangential and normal velocity components at its centre of mass.
"""

from __future__ import annotations

import dataclasses
import math
import random
import weakref
from typing import Sequence

import numpy as np
import pybullet as p

from .chain_config import ChainRobotConfig
from .planar_arm import SimulationUnstableError, _disconnect
from .pneumatics import Chamber, PressureSensor
from .robot_config import load_robot

__all__ = ["ChainSim", "SimulationUnstableError"]

_MAX_JOINT_VELOCITY = 1000.0
_GIMBAL_MASS_FRACTION = 1e-3


@dataclasses.dataclass
class _Dof:
    kind: str        # "ext", "bx", "by"
    node: int
    segment: int
    stiffness: float
    damping: float


class ChainSim:
    """PyBullet HIL simulator of a chain robot (any ``kind = "chain"`` robot file).

    Parameters
    ----------
    cfg : ChainRobotConfig or str
        The robot, or its name / path.
    seed : int
        Seed of every sensor's noise (independent streams per sensor).
    camera : bool
        Build the camera (and the ArUco marker) of the robot file, if it has one.

    The tick is ``step(forward_or_inlet_s, reverse_or_exhaust_s)``, as for the planar arm:
    per channel (chamber or motor), the seconds each valve (or H-bridge direction) was on.
    """

    def __init__(self, cfg: ChainRobotConfig | str, seed: int = 0, camera: bool = True):
        if not isinstance(cfg, ChainRobotConfig):
            cfg = load_robot(cfg)
            if not isinstance(cfg, ChainRobotConfig):
                raise TypeError(f"{cfg.robot.name} is not a chain robot (use PlanarArmSim)")
        self.cfg = cfg
        self.dt = float(cfg.sim.dt_s)
        self.actuator = cfg.robot.actuator
        self.n_chambers = self.n_channels = cfg.n_channels
        self.output_names = cfg.robot.outputs
        self._g = cfg.sim.gravity_m_s2
        self._lim = cfg.sim.max_joint_angle_rad
        root = random.Random(seed)
        self._rng_sensor = random.Random(root.getrandbits(64))
        self._rng_mocap = random.Random(root.getrandbits(64))
        self._np_imu = np.random.default_rng(root.getrandbits(63))
        self._cam_seed = root.getrandbits(31)
        self._ticks = 0
        self._tip_force = np.zeros(3)

        self._layout()
        self._actuators()

        self.client_id = cid = p.connect(p.DIRECT)
        if cid < 0:
            raise RuntimeError("PyBullet: could not open a DIRECT physics client")
        self._finalizer = weakref.finalize(self, _disconnect, cid)
        try:
            self._build()
            self._stability_check()
            self.camera = None
            self.marker = None
            if camera and cfg.camera is not None:
                self._build_camera()
        except Exception:
            self.close()
            raise
        self._read_state()
        self._imu_prev: dict = {}
        self._imu_last: dict = {}
        seg_index = {sg.name: i for i, sg in enumerate(cfg.segments)}
        self._imu_link = [self._seg_tip[seg_index[im.segment]][0] for im in cfg.imus]
        self._imu_every = [max(1, int(round(1.0 / (im.rate_hz * self.dt)))) for im in cfg.imus]

    # ------------------------------------------------------------------ layout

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
        cfg = self.cfg
        p.resetSimulation(physicsClientId=cid)
        p.setPhysicsEngineParameter(fixedTimeStep=self.dt, numSubSteps=0, physicsClientId=cid)
        p.setGravity(0.0, 0.0, -self._g, physicsClientId=cid)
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
        n_links = len(masses)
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
        fixed = cfg.base.fixed
        base_mass = 0.0 if fixed else cfg.base.mass_kg + self._stub_mass
        self.body_id = p.createMultiBody(
            baseMass=base_mass,
            baseCollisionShapeIndex=-1,
            baseVisualShapeIndex=base_vis,
            basePosition=list(cfg.base.position_m),
            baseOrientation=orn,
            baseInertialFramePosition=[0, 0, -self._stub_len / 2],
            linkMasses=masses,
            linkCollisionShapeIndices=[-1] * n_links,
            linkVisualShapeIndices=vis,
            linkPositions=pos,
            linkOrientations=[[0, 0, 0, 1]] * n_links,
            linkInertialFramePositions=inert_pos,
            linkInertialFrameOrientations=[[0, 0, 0, 1]] * n_links,
            linkParentIndices=parents,
            linkJointTypes=jtypes,
            linkJointAxis=axes,
            useMaximalCoordinates=False,
            physicsClientId=cid)
        b = self.body_id
        p.changeDynamics(b, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
        p.changeDynamics(b, -1, activationState=p.ACTIVATION_STATE_DISABLE_SLEEPING, physicsClientId=cid)
        if not fixed:
            L0 = self._stub_len
            ib = base_mass * (L0 ** 2 + (2 * r0) ** 2) / 12 + 1e-9
            p.changeDynamics(b, -1, localInertiaDiagonal=[ib, ib, base_mass * r0 * r0 * 0.5 + 1e-9],
                             physicsClientId=cid)
        for j in range(n_links):
            p.changeDynamics(b, j, jointDamping=0.0, maxJointVelocity=_MAX_JOINT_VELOCITY,
                             linearDamping=0.0, angularDamping=0.0, physicsClientId=cid)
            p.changeDynamics(b, j, localInertiaDiagonal=list(inertia[j]), physicsClientId=cid)
        p.setJointMotorControlArray(b, list(range(n_links)), p.VELOCITY_CONTROL,
                                    forces=[0.0] * n_links, physicsClientId=cid)
        self._n_pb_links = n_links
        self._joints = list(range(n_links))
        self._fixed = fixed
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
        for si, s in enumerate(cfg.segments):
            ni = self._seg_last_link[si]
            end = self._seg_start[si] + s.length_m
            self._seg_tip.append((self._real_link_index[ni], end - self._nodes[ni][0]))

    def _stability_check(self) -> None:
        """Implicit springs for a fixed base; explicit (floating base): refuse an unstable tick."""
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
        if self.implicit:
            return
        h = self.dt
        n = self.n_dof
        Minv = np.linalg.inv(M)
        A = np.zeros((2 * n, 2 * n))
        Av_q = -h * Minv @ self._K
        Av_v = np.eye(n) - h * Minv @ self._C
        A[n:, :n] = Av_q
        A[n:, n:] = Av_v
        A[:n, :n] = np.eye(n) + h * Av_q
        A[:n, n:] = h * Av_v
        rho = float(np.max(np.abs(np.linalg.eigvals(A))))
        self.step_spectral_radius = rho
        if not rho < 1.0 + 1e-9:
            w = 2 * math.pi * self.natural_frequencies_hz[-1]
            raise self.cfg.error("segments", f"make the explicit {h * 1e3:g} ms step of this floating "
                                             f"chain unstable (highest mode {w:.0f} rad/s, w*dt = "
                                             f"{w * h:.2f}, tick spectral radius {rho:.4f}): fewer "
                                             f"links, softer joints or more joint damping")

    def _build_camera(self) -> None:
        from .camera import ArucoMarkerBody, Camera, CameraConfig

        c = self.cfg.camera
        cc = CameraConfig(width=c.width, height=c.height, fov_deg=c.fov_deg, eye=c.eye, target=c.target,
                          up=c.up, near_m=c.near_m, far_m=c.far_m, grey=c.grey, noise_std=c.noise_std,
                          rate_hz=c.rate_hz, background_rgb=c.background_rgb, supersample=c.supersample)
        self.camera = Camera(self.client_id, cc, seed=self._cam_seed)
        if self.cfg.aruco is not None:
            a = self.cfg.aruco
            self.marker = ArucoMarkerBody(self.client_id, a.size_m, marker_id=a.marker_id,
                                          dictionary=a.dictionary)
            self._place_marker()

    # ------------------------------------------------------------------ state

    def _read_state(self) -> None:
        st = p.getJointStates(self.body_id, self._joints, physicsClientId=self.client_id)
        dj = self._dof_joint
        self._q = np.array([st[j][0] for j in dj])
        self._qd = np.array([st[j][1] for j in dj])
        s = float(self._q.sum() + self._qd.sum())
        if not math.isfinite(s) or np.abs(self._q).max() > self._lim or \
                np.abs(self._qd).max() > 0.99 * _MAX_JOINT_VELOCITY:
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
        for d, q, qd in zip(self._dofs, self._q, self._qd):
            name = f"node {d.node} ({self.cfg.segments[d.segment].name}) {d.kind}"
            if not math.isfinite(q) or not math.isfinite(qd):
                raise SimulationUnstableError(f"t = {t:.3f} s: joint {name} state is non-finite "
                                              f"(q {q}, qdot {qd})")
            lim = self._lim
            if d.kind != "ext" and abs(q) > lim:
                raise SimulationUnstableError(
                    f"t = {t:.3f} s: joint {name} angle {q:.3f} rad exceeds the sanity limit "
                    f"sim.max_joint_angle_rad = {lim:g} rad")
            if abs(qd) > 0.99 * _MAX_JOINT_VELOCITY:
                raise SimulationUnstableError(f"t = {t:.3f} s: joint {name} velocity {qd:.1f} reached "
                                              f"PyBullet's joint velocity limit")
        # prismatic beyond the angle limit in metres is allowed (extension), nothing else failed

    # ------------------------------------------------------------------ tick

    def sensor_counts(self) -> list[int]:
        """ADC counts of each chamber's pressure sensor (pneumatic); zeros for a motor robot."""
        if self.actuator != "pneumatic":
            return [0] * self.n_channels
        pa = self._pa
        return [s.counts(c.P - pa) for s, c in zip(self._sensors, self._chambers)]

    def encoder_counts(self) -> list[int]:
        """Quadrature encoder counts of each motor (motor robots)."""
        if self.actuator != "motor":
            return []
        mpc = self._m_per_count
        return [int(math.floor(x / mpc + 0.5)) for x in self._x]

    def step(self, on_a_s: Sequence[float], on_b_s: Sequence[float]) -> None:
        """One tick. Pneumatic: inlet / exhaust valve seconds per chamber; motor: forward /
        reverse H-bridge seconds per motor."""
        n = self.n_channels
        if len(on_a_s) != n or len(on_b_s) != n:
            raise ValueError(f"step() needs {n} and {n} on-times (got {len(on_a_s)} and {len(on_b_s)})")
        h = self.dt
        tol = h * 1.000001
        for i, (a, b) in enumerate(zip(on_a_s, on_b_s)):
            if not (0.0 <= a <= tol and 0.0 <= b <= tol):
                raise ValueError(f"step(): on-time [{i}] = ({a!r}, {b!r}) s, each must be in [0, dt = {h:g}] s")
        q, qd = self._q, self._qd
        tau = np.zeros(self.n_dof)
        if self.actuator == "pneumatic":
            pg = np.empty(n)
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
        if self.cfg.fluid is not None:
            self._apply_drag()
        forces = [0.0] * self._n_pb_links
        for dj, t in zip(self._dof_joint, torque.tolist()):
            forces[dj] = t
        p.setJointMotorControlArray(self.body_id, self._joints, p.TORQUE_CONTROL, forces=forces,
                                    physicsClientId=cid)
        p.stepSimulation(physicsClientId=cid)
        self._ticks += 1
        self._read_state()
        if self._imu_every:
            due = [k for k, e in enumerate(self._imu_every) if self._ticks % e == 0]
            if due:
                self._sample_imus(due)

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

    def centerline(self) -> np.ndarray:
        """World points (k, 3) from the base joint through every node to the tip."""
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
            return np.array(self.cfg.base.position_m, dtype=float)
        com, orn = self._base[0], self._base[1]
        R = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        return np.array(com) - R @ np.array([0.0, 0.0, -self._stub_len / 2])

    def tip_position(self) -> tuple[float, float, float]:
        """True tip position (x, y, z), m."""
        st = p.getLinkState(self.body_id, self._tip_link, computeForwardKinematics=1,
                            physicsClientId=self.client_id)
        R = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return tuple((np.array(st[4]) + R @ np.array(self._tip_offset)).tolist())

    def tip_pose(self) -> tuple[np.ndarray, tuple]:
        st = p.getLinkState(self.body_id, self._tip_link, computeForwardKinematics=1,
                            physicsClientId=self.client_id)
        R = np.array(p.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        return np.array(st[4]) + R @ np.array(self._tip_offset), st[5]

    def outputs(self) -> list[float]:
        """The robot's outputs without noise (the [mocap] points, in output order)."""
        mc = self.cfg.mocap
        ax = [0, 2] if mc.axes == "xz" else [0, 1, 2]
        if mc.points == "tip":
            tip = self.tip_position()
            return [tip[a] for a in ax]
        pts = self.centerline()
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        want = np.linspace(0.0, s[-1], mc.n_points)
        out = []
        for w in want:
            i = min(int(np.searchsorted(s, w, side="right")) - 1, len(seg) - 1)
            f = (w - s[i]) / seg[i] if seg[i] > 0 else 0.0
            pt = pts[i] + f * (pts[i + 1] - pts[i])
            out.extend(float(pt[a]) for a in ax)
        return out

    def mocap(self) -> tuple[float, ...]:
        """The outputs with Gaussian noise ``mocap.noise_m`` per coordinate."""
        y = self.outputs()
        s = self.cfg.mocap.noise_m
        if s > 0:
            g = self._rng_mocap.gauss
            y = [v + g(0.0, s) for v in y]
        return tuple(y)

    def joint_state(self) -> tuple[list[float], list[float]]:
        return self._q.tolist(), self._qd.tolist()

    def state(self) -> list[float]:
        """The full state: joint positions and rates, then (floating base) base position,
        quaternion, linear and angular velocity, then (motors) rod positions and rates."""
        out = self._q.tolist() + self._qd.tolist()
        if not self._fixed:
            pos, orn, lin, ang = self._base
            out += list(pos) + list(orn) + list(lin) + list(ang)
        if self.actuator == "motor":
            out += self._x.tolist() + self._xd.tolist()
        return out

    def state_names(self) -> list[str]:
        names = [f"q{i}_{d.kind}" for i, d in enumerate(self._dofs)]
        names += [f"qd{i}_{d.kind}" for i, d in enumerate(self._dofs)]
        if not self._fixed:
            names += ["base_x", "base_y", "base_z", "base_qx", "base_qy", "base_qz", "base_qw",
                      "base_vx", "base_vy", "base_vz", "base_wx", "base_wy", "base_wz"]
        if self.actuator == "motor":
            names += [f"rod_{r.name}" for r in self.cfg.rods] + [f"rod_{r.name}_v" for r in self.cfg.rods]
        return names

    def base_position(self) -> tuple[float, float, float]:
        return tuple(self._base_frame_origin().tolist())

    def _sample_imus(self, due: list[int]) -> None:
        cid = self.client_id
        g = np.array([0.0, 0.0, -self._g])
        t = self.time
        for k in due:
            im = self.cfg.imus[k]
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
        bias and white noise, its time ``t`` and (for tests) the true orientation."""
        missing = [k for k in range(len(self.cfg.imus)) if k not in self._imu_last]
        if missing:
            self._sample_imus(missing)
        return [dict(self._imu_last[k]) for k in range(len(self.cfg.imus))]

    #: the marker's face sits this far beyond the tip, along the arm's axis (the plate's thickness)
    MARKER_STANDOFF_M = 0.001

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
        if self.camera is None or self.cfg.aruco is None:
            raise ValueError(f"{self.cfg.robot.name} has no camera with an ArUco marker")
        from host.sense.aruco import ArucoTracker

        a = self.cfg.aruco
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
        """A camera frame (uint8; grey (H, W) or RGB (H, W, 3)); the marker follows the tip."""
        if self.camera is None:
            raise ValueError(f"{self.cfg.robot.name} has no [camera] (or it was built with camera=False)")
        self._place_marker()
        return self.camera.render()

    # ------------------------------------------------------------------ loads and settings

    def apply_tip_force(self, fx: float, fy: float, fz: float = None) -> None:
        """A persistent world-frame force (N) on the tip; (0, 0, 0) removes it. With two
        arguments, (fx, fz) as for the planar arm."""
        if fz is None:
            fx, fy, fz = fx, 0.0, fy
        f = np.array([fx, fy, fz], dtype=float)
        if not np.all(np.isfinite(f)):
            raise ValueError(f"apply_tip_force: force must be finite (got {f})")
        self._tip_force = f

    def set_gravity(self, enabled: bool) -> None:
        self._g = self.cfg.sim.gravity_m_s2 if enabled else 0.0
        p.setGravity(0.0, 0.0, -self._g, physicsClientId=self.client_id)

    def set_chamber_pressures(self, pa: Sequence[float]) -> None:
        """Set each chamber's gauge pressure directly (tests, calibration): no valve flow."""
        for c, v in zip(self._chambers, pa):
            c.p = float(v)

    def close(self) -> None:
        self._finalizer()

    def __enter__(self) -> "ChainSim":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
