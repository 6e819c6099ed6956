"""Rigs of the Neural-ODE experiments (seeds/002) on the simulated tendon arm.

Data collection and the control loops' plants; the models are in :mod:`host.learn.node`, the
Jacobian controller and its tasks in :mod:`host.control.node_control`.

Every rig below takes the session's ``link``; without one, the rigs built inside a
:func:`motor_loop` block use its link: the firmware's motor loop (the default), or the rods on
simulated CiA 402 drives (``motor_loop("epos4")``, :mod:`host.loop.drives`: EPOS4s in profile
position over CANopen, no fw_emu; ``softloop experiment node --drives epos4``). The numbers
below are the firmware's.

Data collection goes through the firmware like every other run: :class:`NodeRig` holds a
:class:`host.loop.session.Session` (fw_emu in lockstep with the simulator), sends rod set-points
(``set_inputs(u)``: the robot's ``InputSpace`` maps the three inputs to the four rods) and lets
the firmware's motor position PID drive the rods (P only, ``kp`` 8000 duty/m: the duty saturates
at 0.125 mm of error, so a rod moves at most ~2.55 mm/s; a 1 mm step settles in ~0.5 s). What it
records is what a real rig records: the rod positions the firmware reports (MOTOR_TELEMETRY,
1 um resolution, every 10 ms), the mocap sample (100 Hz) and, when asked, the ArUco tip of a
camera frame (``session.sim.render()``).

- :func:`collect_demonstrations`: slow random input trajectories within +-3 mm (the paper's
  demonstration region): cosine-eased ramps between random way-points, each lasting a random time
  in ``segment_s``, the rods' set-points updated at ``setpoint_hz`` (100 Hz, the rate the session
  refreshes them) and sampled at ``rate_hz`` (15 Hz). A sample's input ``u`` is the input the
  rods REACHED (least squares of the reported rod positions on the input map), not the set-point
  (``u_setpoint``): the motors lag a fast ramp (up to ~19 mm/s of rod demanded at a 1 s segment's
  peak, 2.55 mm/s delivered; measured on 240 samples: 0.89 mm RMS behind, 2.7 mm at most), and
  the models learn the map from where the rods are. Samples are
  taken on the mocap's 10 ms grid nearest the 15 Hz instants (intervals 60 or 70 ms, mean
  1/15 s), where the firmware's position report and the mocap sample are of the same instant
  (both are sent on the ticks that are multiples of 10 ms) and the camera frame 1 ms later.
- :func:`collect_static`: the settled tip for each input of a list (the quasi-static map).

Settle rule (:meth:`NodeRig.settle`), on the firmware's reported rod positions only (what a real
rig has): at least ``settle_min_s`` after the set-point (0.1 s: the arm follows its rods within
~0.1 s, measured), then until every reported rod position has stayed within ``settle_tol_m``
(2 um, two telemetry steps) over the last ``settle_window_s`` (0.1 s); at most ``settle_max_s``
(8 s: a 10 mm rod move takes ~4 s), else :class:`SoftLoopError`. Measured on a 2 mm step: settled
~0.15 s after the rods arrive, the true tip then within 1 um of its final position.

Plants of the control loops (``lo``, ``hi``, ``dt``, ``reset() -> x``, ``apply(u)``,
``measure() -> x``; the simulator's also ``truth()``, ``sim``, ``missed_frames``,
``set_feedback()``, ``close()``):

- :class:`FirmwareLoop`: the arm through the firmware (the session; the motor PID drives the
  rods);
- :class:`KinematicLoop`: the arm at the kinematic (quasi-static) level, through the firmware
  too (a :class:`NodeRig`): each control step's rod set-points are reached (the settle rule, with
  a shorter window from the PID's measured step response) before the tip is measured (the quick
  experiment's loop);
- :class:`AnalyticPlant`: a known function (tests).
"""

from __future__ import annotations

import contextlib
import contextvars
import math
from collections import deque

import numpy as np

from host.errors import SoftLoopError
from host.learn.errors import DataError
from host.learn.node import DEMO_HALF_RANGE_M, Demonstrations
from host.loop.session import Session

__all__ = ["NodeRig", "motor_loop", "MOTOR_LINK", "collect_demonstrations", "collect_static", "FirmwareLoop",
           "KinematicLoop", "AnalyticPlant", "SETTLE_MIN_S", "SETTLE_WINDOW_S", "SETTLE_TOL_M", "SETTLE_MAX_S",
           "STEP_SETTLE_MIN_S", "STEP_SETTLE_WINDOW_S", "STEP_SETTLE_MAX_S", "RESET_MIN_S"]

#: the rigs' link when none is given: fw_emu on the serial socket (the firmware's motor loop), or
#: CiA 402 drives (``epos4``...: :mod:`host.loop.drives`) inside a :func:`motor_loop` block
MOTOR_LINK = contextvars.ContextVar("node_rig_motor_link", default="serial-socket")


@contextlib.contextmanager
def motor_loop(link: str | None):
    """The rigs built inside the block run their motors on ``link`` (None: the firmware's motor
    loop, fw_emu on the serial socket; ``epos4`` / ``epos4:...``: CiA 402 drives instead)."""
    token = MOTOR_LINK.set(link or "serial-socket")
    try:
        yield
    finally:
        MOTOR_LINK.reset(token)


SETTLE_MIN_S = 0.1        # the arm follows its rods within ~0.1 s (measured)
SETTLE_WINDOW_S = 0.1     # the reported rod positions stay within SETTLE_TOL_M this long ...
SETTLE_TOL_M = 2e-6       # ... (two 1 um telemetry steps)
SETTLE_MAX_S = 8.0        # a 10 mm rod move at the motors' ~2.5 mm/s takes ~4 s
_SETTLE_STEP_S = 0.02     # how often the settle rule looks at the reported positions (at most)
#: a control step's settle in :class:`KinematicLoop` (from the motor PID's measured step
#: response, see there): the rods have started moving 30 ms after a set-point ...
STEP_SETTLE_MIN_S = 0.05
#: ... and the error decays with ~29 ms: still within SETTLE_TOL_M over 30 ms (4 reports) = arrived
STEP_SETTLE_WINDOW_S = 0.03
#: ... and may take as long as a rod's whole set-point range needs: -10 -> +10 mm at the motors'
#: ~2.55 mm/s is 7.8 s, plus the ~0.2 s tail (a lost-control run asks for it: 7.96 s measured)
STEP_SETTLE_MAX_S = 10.0
#: :meth:`KinematicLoop.reset` runs at least this long before the settle rule (the arm's ring-down
#: after a tip load is applied while the rods are still)
RESET_MIN_S = 0.5


def _positive(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise SoftLoopError(f"{name} must be a positive number, got {v!r}")
    return float(v)


# ============================================================================ data collection

class NodeRig:
    """The tendon arm through the firmware, for data collection (see the module's text).

    ``robot``: a motor robot (rod set-points); ``camera``: build the simulator's camera (ArUco
    tips); ``seed``, ``link``, ``fw_binary``, ``spin_s``: the :class:`Session`'s. The settle rule's
    numbers: ``settle_min_s``, ``settle_window_s``, ``settle_tol_m``, ``settle_max_s``. Close it
    (``close()`` or a ``with`` block): it owns an fw_emu process. ``frames`` / ``missed_frames``
    count the camera frames taken and those without the marker."""

    def __init__(self, robot: str = "tendon_arm", *, seed: int = 0, camera: bool = False,
                 link: str | None = None, fw_binary: str | None = None, spin_s: float | None = 0.0,
                 settle_min_s: float = SETTLE_MIN_S, settle_window_s: float = SETTLE_WINDOW_S,
                 settle_tol_m: float = SETTLE_TOL_M, settle_max_s: float = SETTLE_MAX_S):
        self.settle_min_s = _positive("settle_min_s", settle_min_s)
        self.settle_window_s = _positive("settle_window_s", settle_window_s)
        self.settle_tol_m = _positive("settle_tol_m", settle_tol_m)
        self.settle_max_s = _positive("settle_max_s", settle_max_s)
        link = MOTOR_LINK.get() if link is None else link   # (motor_loop: the firmware's, or drives)
        self.session = Session(robot, link=link, seed=seed, camera=camera, fw_binary=fw_binary, spin_s=spin_s)
        try:
            s = self.session
            if not s.motor:
                raise SoftLoopError(f"{robot} is not a motor robot: the Neural-ODE rig sets rod positions")
            self.space = s.space
            self.lo = np.array(s.space.lo, float)
            self.hi = np.array(s.space.hi, float)
            m = len(self.lo)
            # the input map (channels = A u), from the space itself: any linear map works
            c0 = np.array(s.space.to_channels([0.0] * m), float)
            self.A = np.column_stack([np.array(s.space.to_channels(list(e)), float) - c0 for e in np.eye(m)])
            self._c0 = c0
            if np.linalg.matrix_rank(self.A) < m:
                raise SoftLoopError(f"{robot}'s input map has rank < {m}: the inputs cannot be read back "
                                    f"from the rod positions")
            if len(s.mocap()) != 3:
                raise SoftLoopError(f"{robot}'s mocap gives {len(s.mocap())} numbers, not the tip's x, y, z")
            sim = s.sim
            self._tracker = sim.aruco_tracker() if getattr(sim, "camera", None) is not None else None
        except BaseException:
            self.session.close()
            raise
        self.frames = 0
        self.missed_frames = 0

    # ------------------------------------------------------------------ clock and set-points
    @property
    def dt(self) -> float:
        return self.session.dt

    @property
    def k(self) -> int:
        """The session's tick count."""
        return self.session.k

    @property
    def t(self) -> float:
        return self.session.t

    @property
    def mocap_every(self) -> int:
        """Ticks between mocap samples (10 at the tendon arm's 100 Hz)."""
        return self.session.mocap_every

    @property
    def sim(self):
        """The simulated plant's simulator (rendering, scoring); None once closed."""
        return self.session.sim

    @property
    def has_camera(self) -> bool:
        return self._tracker is not None

    def set_inputs(self, u) -> None:
        """Rod set-points for inputs ``u`` (m), refused outside the input box."""
        u = np.asarray(u, float).ravel()
        if u.shape != self.lo.shape or not np.all(np.isfinite(u)):
            raise SoftLoopError(f"inputs must be {len(self.lo)} finite numbers, got {u.tolist()}")
        if np.any(u < self.lo - 1e-12) or np.any(u > self.hi + 1e-12):
            raise SoftLoopError(f"inputs {u.tolist()} m outside the input box [{self.lo[0]:g}, {self.hi[0]:g}] m")
        self.session.set_inputs(u.tolist())

    def advance(self, seconds: float) -> None:
        self.session.advance(seconds)

    # ------------------------------------------------------------------ measurements
    def rod_positions(self) -> np.ndarray:
        """The rod positions (m) the firmware last reported (MOTOR_TELEMETRY); NaN where none yet."""
        pos = self.session.fw.tm.position_m
        return np.array([pos.get(c, math.nan) for c in range(len(self._c0))], float)

    def measured_inputs(self) -> np.ndarray:
        """The inputs the rods are at: least squares of the reported rod positions on the input map."""
        p = self.rod_positions()
        if not np.all(np.isfinite(p)):
            raise SoftLoopError("the firmware has not reported every rod position yet (MOTOR_TELEMETRY)")
        return np.linalg.lstsq(self.A, p - self._c0, rcond=None)[0]

    def mocap_tip(self) -> np.ndarray:
        """The latest mocap sample (the one the firmware received)."""
        return np.asarray(self.session.mocap(), float)

    def camera_tip(self) -> np.ndarray:
        """The ArUco tip of a camera frame rendered now; NaN where the marker is not found."""
        if self._tracker is None:
            raise SoftLoopError("no camera: build the rig with camera=True")
        sim = self.sim
        self.frames += 1
        det = self._tracker.detect(sim.render())
        if det is None or det.position_world is None:
            self.missed_frames += 1
            return np.full(3, np.nan)
        return np.asarray(sim.tip_from_marker(det), float)

    def truth(self) -> np.ndarray:
        """The simulator's true tip (scoring only)."""
        return np.asarray(self.session.tip_position(), float)

    # ------------------------------------------------------------------ settle rule
    def settle(self, *, min_s: float | None = None, window_s: float | None = None, tol_m: float | None = None,
               max_s: float | None = None) -> float:
        """Advance until settled (the module's settle rule); return the seconds it took. Raises
        :class:`SoftLoopError` if the reported rod positions are not still after
        ``settle_max_s``. ``min_s`` / ``window_s`` / ``tol_m`` / ``max_s``: this call's rule
        instead of the rig's ``settle_min_s`` / ``settle_window_s`` / ``settle_tol_m`` /
        ``settle_max_s``. The positions are looked at every ``min(0.02 s, window / 3)`` (at
        least one tick)."""
        min_s = self.settle_min_s if min_s is None else _positive("min_s", min_s)
        window = self.settle_window_s if window_s is None else _positive("window_s", window_s)
        tol = self.settle_tol_m if tol_m is None else _positive("tol_m", tol_m)
        max_s = self.settle_max_s if max_s is None else _positive("max_s", max_s)
        step = max(self.dt, min(_SETTLE_STEP_S, window / 3.0))
        t0 = self.t
        self.advance(min_s)
        hist: deque = deque()
        while True:
            hist.append((self.t, self.rod_positions()))
            while hist and hist[0][0] < self.t - window - 1e-9:
                hist.popleft()
            if self.t - hist[0][0] >= window - 1e-9:
                P = np.array([p for _, p in hist])
                if np.all(np.isfinite(P)) and float((P.max(axis=0) - P.min(axis=0)).max()) <= tol:
                    return self.t - t0
            if self.t - t0 >= max_s:
                raise SoftLoopError(f"the rods did not settle within {max_s:g} s (set-points "
                                    f"{self.session.setpoints}, reported {self.rod_positions().tolist()})")
            self.advance(step)

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _camera_set(camera_idx, n: int) -> set:
    if isinstance(camera_idx, str):
        if camera_idx != "all":
            raise DataError(f"camera_idx {camera_idx!r}: pass indices or 'all'")
        return set(range(n))
    return set(int(i) for i in (camera_idx if camera_idx is not None else ()))


def collect_demonstrations(rig: NodeRig, n: int = 3000, seed: int = 0, half_range_m: float = DEMO_HALF_RANGE_M,
                           rate_hz: float = 15.0, segment_s: tuple[float, float] = (1.0, 3.0), camera_idx=None,
                           setpoint_hz: float = 100.0, rod_speed_m_s: float | None = None) -> Demonstrations:
    """``n`` samples at ``rate_hz`` of slow random input trajectories within ``+-half_range_m``
    per input through the firmware (the module's text). Before them the rods are sent to
    ``u = 0`` and settled (:meth:`NodeRig.settle`): the rest tip. The mocap tip and the reached
    input are recorded at every sample, the camera (ArUco) tip at the samples in ``camera_idx``
    (``"all"`` for every sample: ~0.17 s a frame). ``u_setpoint`` holds the set-point at each
    sample, ``t`` the sample times (s since the first set-point of the trajectory).

    ``rod_speed_m_s``: stretch a segment whose cosine ramp would move a rod's set-point faster
    than this (peak ``pi/2 * step / T``), so that the motors keep up (measured at 2e-3 on 240
    samples: the rods 0.06 mm RMS behind their set-points instead of 0.89 mm, but half as many
    way-points, the quick record's extension never negative). Default None: the segments as drawn
    (the set-points' region, the rods' lag recorded in ``u`` vs ``u_setpoint``)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise DataError(f"n must be a positive whole number of samples, got {n!r}")
    rate_hz = _positive("rate_hz", rate_hz)
    setpoint_hz = _positive("setpoint_hz", setpoint_hz)
    half = _positive("half_range_m", half_range_m)
    if half > float(np.min(rig.hi)) or -half < float(np.max(rig.lo)):
        raise DataError(f"half_range_m {half:g} m: beyond the input box [{rig.lo[0]:g}, {rig.hi[0]:g}] m")
    if not (len(segment_s) == 2 and 0 < segment_s[0] <= segment_s[1] and math.isfinite(segment_s[1])):
        raise DataError(f"segment_s must be (shortest, longest) s, 0 < shortest <= longest, got {segment_s!r}")
    cam = _camera_set(camera_idx, n)
    if cam and not rig.has_camera:
        raise DataError(f"{rig.session.robot}: no camera, cannot take camera tips (build the rig with camera=True)")
    if rod_speed_m_s is not None:
        rod_speed_m_s = _positive("rod_speed_m_s", rod_speed_m_s)
    rng = np.random.default_rng(seed)
    m = len(rig.lo)

    def seg_time(a, b):
        T = rng.uniform(*segment_s)
        if rod_speed_m_s is None:
            return T
        # a cosine ramp's peak speed is pi/2 * step / T: stretch it to the rods' speed
        return max(T, 0.5 * math.pi * float(np.abs(rig.A @ (b - a)).max()) / rod_speed_m_s)

    rig.set_inputs(np.zeros(m))
    rig.settle()
    x0m = rig.mocap_tip()
    x0c = rig.camera_tip() if rig.has_camera else np.full(3, np.nan)
    dt = rig.dt
    period = 1.0 / (rate_hz * dt)                        # ticks a sample (66.7 at 15 Hz)
    me = rig.mocap_every
    snap = me if me <= period else 1                     # on the mocap's grid where it is finer
    sp_every = max(1, int(round(1.0 / (setpoint_hz * dt))))
    k0 = rig.k
    U = np.zeros((n, m))
    US = np.zeros((n, m))
    XM = np.zeros((n, 3))
    XC = np.full((n, 3), np.nan)
    TS = np.zeros(n)
    a = np.zeros(m)
    b = rng.uniform(-half, half, m)
    T = seg_time(a, b)
    t_seg = 0.0
    tick = 0            # ticks since the trajectory's start
    pending = 0         # ticks computed but not yet run
    u_sp = np.zeros(m)
    k = 0
    next_tick = max(1, snap * int(round((k0 + period) / snap)) - k0)
    while k < n:
        if t_seg >= T:
            a, b, t_seg = b, rng.uniform(-half, half, m), 0.0
            T = seg_time(a, b)
        if tick % sp_every == 0:
            w = 0.5 - 0.5 * math.cos(math.pi * min(1.0, t_seg / T))
            if pending:
                rig.advance(pending * dt)
                pending = 0
            u_sp = a + (b - a) * w
            rig.set_inputs(u_sp)
        pending += 1
        t_seg += dt
        tick += 1
        if tick == next_tick:
            rig.advance(pending * dt)
            pending = 0
            U[k] = rig.measured_inputs()
            US[k] = u_sp
            XM[k] = rig.mocap_tip()
            TS[k] = tick * dt
            if k in cam:
                XC[k] = rig.camera_tip()
            k += 1
            nt = snap * int(round((k0 + (k + 1) * period) / snap)) - k0
            next_tick = max(tick + 1, nt)
    return Demonstrations(U, XM, XC, x0m, x0c, rate_hz, rig.session.robot, u_setpoint=US, t=TS)


def collect_static(rig: NodeRig, u_list, camera: bool = False) -> np.ndarray:
    """Settled tips (mocap, or the camera's ArUco tip if ``camera``; NaN where the frame misses
    the marker) for each input in ``u_list`` (the quasi-static map, e.g. for held-out points
    outside the demonstration region): set-points, then :meth:`NodeRig.settle`."""
    if camera and not rig.has_camera:
        raise DataError("camera tips need the rig built with camera=True")
    out = []
    for u in np.atleast_2d(np.asarray(u_list, float)):
        rig.set_inputs(u)
        rig.settle()
        out.append(rig.camera_tip() if camera else rig.mocap_tip())
    return np.array(out)


# ============================================================================ control-loop plants

class AnalyticPlant:
    """A known static map ``x = f(u)`` (plus optional Gaussian noise) as a loop."""

    def __init__(self, f, lo, hi, dt: float = 1 / 15, noise_m: float = 0.0, seed: int = 0):
        self.f = f
        self.lo = np.asarray(lo, float)
        self.hi = np.asarray(hi, float)
        self.dt = dt
        self.noise = noise_m
        self.rng = np.random.default_rng(seed)
        self.u = np.zeros(len(self.lo))

    def reset(self):
        self.u = np.zeros(len(self.lo))
        return self.measure()

    def apply(self, u):
        self.u = np.clip(np.asarray(u, float), self.lo, self.hi)

    def measure(self):
        x = np.asarray(self.f(self.u), float).ravel()
        return x + (self.rng.normal(0, self.noise, x.shape) if self.noise else 0.0)


def _check_feedback(feedback: str) -> None:
    if feedback not in ("mocap", "camera"):
        raise SoftLoopError(f"feedback {feedback!r}: use 'mocap' or 'camera'")


class _TipFeedback:
    """The measurement half of a loop: the mocap tip or the camera's ArUco tip (the last one
    when a frame misses the marker, counted in ``missed_frames``), switchable between tasks
    by :meth:`set_feedback` when the simulator has its camera."""

    def _init_feedback(self, feedback: str) -> None:
        _check_feedback(feedback)
        self.feedback = feedback
        self._tracker = self.sim.aruco_tracker() if getattr(self.sim, "camera", None) is not None else None
        if feedback == "camera" and self._tracker is None:
            raise SoftLoopError("feedback 'camera' needs the simulator built with its camera")
        self._last = None
        self.missed_frames = 0
        self.frames = 0

    def set_feedback(self, feedback: str) -> None:
        """Switch the feedback ('mocap' / 'camera'; the camera needs the simulator's camera)."""
        _check_feedback(feedback)
        if feedback == "camera" and self._tracker is None:
            raise SoftLoopError("feedback 'camera' needs the simulator built with its camera "
                                "(camera=True)")
        self.feedback = feedback

    def _camera_tip(self):
        self.frames += 1
        det = self._tracker.detect(self.sim.render())
        if det is None or det.position_world is None:
            self.missed_frames += 1
            if self._last is None:
                raise SoftLoopError("the camera does not see the tip marker")
            return self._last
        self._last = np.asarray(self.sim.tip_from_marker(det), float)
        return self._last


class KinematicLoop(_TipFeedback):
    """The simulated tendon arm at the kinematic (quasi-static) level, through the firmware: each
    control step's inputs are reached before the tip is measured. A :class:`NodeRig` (fw_emu in
    lockstep with the simulator): ``apply(u)`` sends the rod set-points ``input_map . u``
    (clipped to the input box), lets the firmware's motor position PID move the rods and waits
    for them to settle (:meth:`NodeRig.settle`, on the reported rod positions); ``measure()`` is
    then the mocap tip or (``feedback="camera"``) the ArUco tip of a camera frame (the last one
    when a frame misses the marker); ``truth()`` the simulator's true tip (scoring only). ``dt``
    is the controller's step (``1/rate``), not the simulated time a step takes (the settle's):
    the lockstep clock runs as long as the rods need (``t``; ``settle_s_total`` /
    ``settle_s_max`` / ``steps`` count it). Compare :class:`FirmwareLoop`, which measures every
    ``1/rate`` s whether the rods have arrived or not.

    A control step's settle (``settle_min_s``, ``settle_window_s``, ``settle_tol_m``,
    ``settle_max_s``) is shorter than the rig's default (0.1 s + a 0.1 s window), from the motor
    PID's measured step response (P only, kp 8000 duty/m; rod 67 um and 270 um steps, reported
    positions every 10 ms): the first report after the set-point still shows the rod where it
    was, the one 30 ms after it has moved (67 -> 50 um), so ``settle_min_s`` = 0.05 s; the error
    then decays with a time constant of ~29 ms (67 um -> 1 um in 0.12 s, no overshoot beyond
    the 1 um resolution, no steady-state error), so reports that stay within 2 um over
    ``settle_window_s`` = 0.03 s (four reports, looked at every 10 ms) mean the rod is within
    ~2 um of its end position; the true tip is then within ~3 um of its final position (the arm
    rings for ~0.1 s more at that level: 1.5-3 um measured 0.13-0.19 s after those steps,
    < 0.1 um by 0.3 s). A step of 0.1 mm of input settles in ~0.16 s (measured). ``settle_max_s``
    (10 s) covers a rod's whole set-point range (-10 -> +10 mm at ~2.55 mm/s: 7.8 s), which a
    loop that lost control asks for. ``reset()`` sends ``u = 0``, runs at least
    ``reset_min_s`` (the arm's ring-down after a tip load is applied, with the rods already
    still) and settles with the rig's default rule (``NodeRig``'s 0.1 s window).
    After each settle the loop runs on to the next mocap sample (at most 10 ms) and ``truth()``
    is the true tip at that sample's instant (mocap feedback), so that the mocap's own error is
    its noise only (none here), not the creep of a just-settled tip over its age.

    ``camera``: build the simulator with its camera even for mocap feedback (to switch with
    ``set_feedback`` later); default: only for camera feedback. ``seed``, ``link``,
    ``fw_binary``, ``spin_s``: the session's. Close it (``close()`` or a ``with`` block): it
    owns an fw_emu process."""

    def __init__(self, robot: str = "tendon_arm", rate_hz: float = 15.0, feedback: str = "mocap",
                 camera: bool | None = None, seed: int = 0, link: str | None = None,
                 fw_binary: str | None = None, spin_s: float | None = 0.0,
                 settle_min_s: float = STEP_SETTLE_MIN_S, settle_window_s: float = STEP_SETTLE_WINDOW_S,
                 settle_tol_m: float = SETTLE_TOL_M, settle_max_s: float = STEP_SETTLE_MAX_S,
                 reset_min_s: float = RESET_MIN_S):
        _check_feedback(feedback)
        rate_hz = _positive("rate_hz", rate_hz)
        self.reset_min_s = _positive("reset_min_s", reset_min_s)
        cam = (feedback == "camera") if camera is None else bool(camera or feedback == "camera")
        self._closed = False
        self.rig = NodeRig(robot, seed=seed, camera=cam, link=link, fw_binary=fw_binary, spin_s=spin_s,
                           settle_min_s=settle_min_s, settle_window_s=settle_window_s,
                           settle_tol_m=settle_tol_m, settle_max_s=settle_max_s)
        try:
            self.session = self.rig.session
            self.space = self.rig.space
            self.lo = self.rig.lo.copy()
            self.hi = self.rig.hi.copy()
            self.ticks = max(1, int(round(1.0 / (rate_hz * self.rig.dt))))
            self.dt = self.ticks * self.rig.dt
            self._init_feedback(feedback)
        except BaseException:
            self.close()
            raise
        self._truth_sample = None
        self.steps = 0
        self.settle_s_total = 0.0
        self.settle_s_max = 0.0

    @property
    def sim(self):
        """The simulated plant's simulator (rendering, tip loads, scoring); None once closed."""
        return self.rig.sim

    @property
    def t(self) -> float:
        """The lockstep clock (simulated s)."""
        return self.rig.t

    def _take_sample(self) -> None:
        """Run on to the next mocap sample: the ticks before it, the true tip there (the state the
        sample is taken of: the session samples a tick's measurements before it steps the
        plant), then the sample's tick."""
        rig = self.rig
        ahead = (-(rig.k + 1)) % rig.mocap_every      # ticks until the next one is a mocap tick
        if ahead:
            rig.advance(ahead * rig.dt)
        self._truth_sample = rig.truth()
        rig.advance(rig.dt)

    def reset(self):
        rig = self.rig
        rig.set_inputs(np.zeros(len(self.lo)))
        rig.advance(self.reset_min_s)
        rig.settle(min_s=SETTLE_MIN_S, window_s=SETTLE_WINDOW_S)
        self._take_sample()
        return self.measure()

    def apply(self, u):
        self.rig.set_inputs(np.clip(np.asarray(u, float), self.lo, self.hi))
        s = self.rig.settle()
        self._take_sample()
        self.steps += 1
        self.settle_s_total += s
        self.settle_s_max = max(self.settle_s_max, s)

    def measure(self):
        if self.feedback == "mocap":
            return self.rig.mocap_tip()
        return self._camera_tip()

    def truth(self):
        """The true tip at the measurement's instant: for the mocap, its sample's (taken after the
        settle, on the session's mocap tick); for the camera, now (a frame renders the current
        state)."""
        if self.feedback == "mocap" and self._truth_sample is not None:
            return self._truth_sample.copy()
        return self.rig.truth()

    def close(self) -> None:
        self._closed = True
        rig = getattr(self, "rig", None)
        if rig is not None:
            rig.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


class FirmwareLoop(_TipFeedback):
    """The simulated tendon arm through the firmware (HIL): a :class:`Session` (fw_emu in
    lockstep with the simulator). ``apply(u)`` sends the rod set-points ``input_map . u``
    (``set_inputs``) and runs the lockstep clock ``1/rate`` s, the firmware's motor position PID
    driving the DC motors (speed-limited: ~2.5 mm/s of rod, a 1 mm step settles in ~0.42 s);
    ``measure()`` is the ArUco tip of a camera frame taken after the step
    (``feedback="camera"``, the last one when a frame misses the marker, counted in
    ``missed_frames``) or the latest mocap sample the firmware received (``"mocap"``);
    ``truth()`` the simulator's true tip.

    ``camera``: build the simulator with its camera also for mocap feedback, to switch between
    tasks with ``set_feedback`` (default: only for camera feedback).

    ``reset()`` sends ``u = 0`` and runs the clock until the tip is still (at least
    ``settle_min_s``, at most ``settle_max_s``: the motors need ~2 s to bring a rod back from
    5 mm). A firmware fault raises :class:`SoftLoopError` (from ``advance``). Close it
    (``close()``, or use it as a context manager): it owns an fw_emu process.

    ``spin_s``: the host's busy-poll per lockstep round trip (the serial-socket bus's
    ``spin_s``; 0 = sleep in select at once). The default 0 keeps the loop fast when the
    machine's cores are shared (busy-polling both ends on a contended core costs ~8x),
    at no cost on an idle machine; ``None`` keeps the bus's own default.
    """

    def __init__(self, robot: str = "tendon_arm", rate_hz: float = 15.0, feedback: str = "camera",
                 seed: int = 0, link: str | None = None, fw_binary: str | None = None,
                 settle_min_s: float = 1.0, settle_max_s: float = 8.0, settle_tol_m: float = 2e-6,
                 spin_s: float | None = 0.0, camera: bool | None = None):
        _check_feedback(feedback)
        if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
            raise SoftLoopError(f"rate_hz must be a positive number, got {rate_hz!r}")
        cam = (feedback == "camera") if camera is None else bool(camera or feedback == "camera")
        link = MOTOR_LINK.get() if link is None else link   # (motor_loop: the firmware's, or drives)
        self.session = Session(robot, link=link, seed=seed, camera=cam, fw_binary=fw_binary, spin_s=spin_s)
        self._closed = False
        try:
            s = self.session
            self.space = s.space
            self.lo = np.array(self.space.lo, float)
            self.hi = np.array(self.space.hi, float)
            self.ticks = max(1, int(round(1.0 / (rate_hz * s.dt))))
            self.dt = self.ticks * s.dt
            self._mocap_is_tip = len(s.mocap()) == 3
            if feedback == "mocap" and not self._mocap_is_tip:
                raise SoftLoopError(f"{robot}'s mocap gives {len(s.mocap())} numbers, not the tip's x, y, z: "
                                    f"use feedback='camera'")
            self._init_feedback(feedback)
        except BaseException:
            self.close()
            raise
        self.settle_min_s = float(settle_min_s)
        self.settle_max_s = float(settle_max_s)
        self.settle_tol_m = float(settle_tol_m)

    @property
    def sim(self):
        """The simulated plant's simulator (rendering, tip loads, scoring); None once closed."""
        return self.session.sim

    @property
    def t(self) -> float:
        """The lockstep clock (simulated s)."""
        return self.session.t

    def reset(self):
        s = self.session
        s.set_inputs(np.zeros(len(self.lo)))
        s.advance(self.settle_min_s)
        t_end = s.t + max(0.0, self.settle_max_s - self.settle_min_s)
        prev = self.truth()
        while s.t < t_end:
            s.advance(0.1)
            x = self.truth()
            if np.linalg.norm(x - prev) < self.settle_tol_m:
                break
            prev = x
        return self.measure()

    def apply(self, u):
        self.session.set_inputs(np.clip(np.asarray(u, float), self.lo, self.hi))
        self.session.advance(self.dt)

    def set_feedback(self, feedback: str) -> None:
        if feedback == "mocap" and not self._mocap_is_tip:
            raise SoftLoopError("this robot's mocap is not the tip's x, y, z: use feedback='camera'")
        super().set_feedback(feedback)

    def measure(self):
        if self.feedback == "mocap":
            return np.asarray(self.session.mocap(), float)
        return self._camera_tip()

    def truth(self):
        return np.asarray(self.session.tip_position(), float)

    def close(self) -> None:
        self._closed = True
        self.session.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
