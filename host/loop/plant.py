"""The plant: what the firmware's outputs drive and its sensors read.

A :class:`~host.loop.session.Session` steps a plant and a target (the firmware) together. The
plant is everything outside the board: the robot's chambers or motors, the board's own sensors
on it (pressure sensors, encoders) and the instruments that report to the host from outside the
board (motion capture, a camera, IMUs).

:class:`Plant` is the seam. Two sides of it, told apart by :attr:`Plant.steppable`:

- a simulated plant (:class:`SimPlant`, the simulator of a robot config) owns time: the session
  reads :meth:`~Plant.sensors` for tick k, sends them to the firmware (HIL_SENSOR /
  HIL_ENCODER), hands the firmware's outputs to :meth:`~Plant.apply` and :meth:`~Plant.step`\\ s
  the plant one tick (:class:`~host.loop.clock.LockstepClock`);
- a real robot: its sensors are wired to the board, which reads them on its own clock
  (:meth:`~Plant.sensors` returns None: nothing to send), the board drives its own valves
  (:meth:`~Plant.apply` only records what the firmware reported), time passes by itself
  (:meth:`~Plant.step` returns at once) and :meth:`~Plant.measurements` returns what arrived
  from the mocap stream since the last call (:class:`~host.loop.clock.WallClock`).

The session never asks which one it has: the same per-tick schedule drives both.
"""

from __future__ import annotations

import abc
import contextlib
import os
import sys
from typing import NamedTuple, Sequence

from host.errors import SoftLoopError

__all__ = ["Sensors", "Actuators", "Measurement", "Plant", "SimPlant", "RobotPlant", "make_simulator",
           "quiet_c_output"]


class Sensors(NamedTuple):
    """What the board's own sensors read this tick.

    adc: raw ADC counts per chamber (HIL_SENSOR); for a motor robot zeros (it has no pressure
    sensors; HIL_SENSOR's LAST frame still runs the tick). encoders: signed quadrature counts
    per motor (HIL_ENCODER), None for a pneumatic robot. imu: the IMU samples taken since the
    last tick, ``(index, counter, accel_m_s2 (3), gyro_rad_s (3))`` each (HIL_IMU, sent before
    HIL_SENSOR), None when none was taken."""

    adc: Sequence[int]
    encoders: Sequence[int] | None = None
    imu: Sequence[tuple] | None = None


class Actuators(NamedTuple):
    """The firmware's outputs for one tick, per channel, in microseconds of the tick.

    Pneumatic: ``a_us`` inlet valve open, ``b_us`` exhaust valve open. Motor: ``a_us`` forward,
    ``b_us`` reverse H-bridge output on (the signed duty as two on-times)."""

    a_us: Sequence[float]
    b_us: Sequence[float]


class Measurement(NamedTuple):
    """One sample that reaches the host from outside the board.

    kind: ``"mocap"`` (the robot's outputs, m, in its config's ``robot.outputs`` order: the
    session forwards it to the firmware as MEASUREMENT frames); other kinds (a camera frame,
    ...) are kept in :attr:`Session.latest <host.loop.session.Session.latest>`; t: the time it
    was taken (s, the plant's clock); value: the sample."""

    kind: str
    t: float
    value: object


class Plant(abc.ABC):
    """The robot side of a session (see the module's text).

    Attributes every plant has: ``cfg`` (the robot config), ``n`` (actuator channels), ``dt``
    (the firmware's control tick, s), ``actuator`` (``"pneumatic"`` or ``"motor"``) and
    ``steppable`` (True: the plant owns time, a lockstep clock may drive it; False: a real
    robot whose time passes by itself).
    """

    cfg: object
    n: int
    dt: float
    actuator: str = "pneumatic"
    steppable: bool = True

    @abc.abstractmethod
    def reset(self) -> None:
        """Back to the start of a run (a simulator: its initial state; a robot: nothing to do
        but forget buffered measurements)."""

    @abc.abstractmethod
    def sensors(self, t: float) -> Sensors | None:
        """What the firmware's own sensors read at tick time ``t`` (before this tick's step);
        None when the board reads its sensors itself (a real robot)."""

    @abc.abstractmethod
    def apply(self, actuators: Actuators) -> None:
        """The firmware's outputs for the coming tick (held until the next call)."""

    @abc.abstractmethod
    def step(self, dt: float) -> None:
        """Advance the plant ``dt`` seconds (a whole number of ticks) with the outputs last
        applied. A real robot returns at once: its time passes by itself."""

    @abc.abstractmethod
    def measurements(self, t: float) -> Sequence[Measurement]:
        """The samples that reached the host by time ``t`` since the last call (often none)."""

    def close(self) -> None:
        """Release what the plant holds (a simulator's physics client)."""


def make_simulator(cfg, seed: int = 0, camera: bool = False):
    """The simulator of a robot config (:func:`host.hil_sim.chain.make_simulator`), with
    pybullet's banner kept off the terminal."""
    with quiet_c_output():  # pybullet's banner: queued at import, written at connect
        from host.hil_sim.chain import make_simulator as factory

        return factory(cfg, seed=seed, camera=camera)


@contextlib.contextmanager
def quiet_c_output():
    """Keep pybullet's build banner (written by C code on connect) off the terminal."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        try:  # C stdio may still hold it in a buffer: flush into /dev/null before restoring
            import ctypes

            ctypes.CDLL(None).fflush(None)
        except OSError:
            pass
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


class SimPlant(Plant):
    """The simulator as the plant (steppable: the session's lockstep clock owns time).

    Parameters
    ----------
    cfg : robot config (:func:`host.hil_sim.robot_config.load_robot`)
    seed : simulator noise seed
    camera : build the simulator with its camera (``sim.render()``)
    sim : an already built simulator (or any object with the simulator's methods: a recorder
        wrapping one); default :func:`make_simulator`
    imu : hand the IMUs' samples to the firmware at their rates (robots with ``[[imus]]``; the
        IMUs are wired to the board: :attr:`Sensors.imu`)

    ``.sim`` is the simulator, for scoring and rendering only (the true tip, joint states, a
    camera frame): nothing a real robot would not give flows through it into the loop.
    """

    steppable = True

    def __init__(self, cfg, seed: int = 0, camera: bool = False, sim=None, imu: bool = True):
        self.cfg = cfg
        self.seed = seed
        self.camera = camera
        self.sim = sim if sim is not None else make_simulator(cfg, seed=seed, camera=camera)
        self._setup(imu)

    def _setup(self, imu: bool) -> None:
        sim = self.sim
        self.n = sim.n_chambers
        self.dt = float(sim.dt)
        self.actuator = getattr(sim, "actuator", "pneumatic")
        self.motor = self.actuator == "motor"
        self._inv_dt = 1.0 / self.dt
        self.mocap_every = max(1, int(round(1.0 / (self.cfg.mocap.rate_hz * self.dt))))
        imus = list(getattr(self.cfg, "imus", None) or []) if imu and hasattr(sim, "imu") else []
        self.imu_every = [max(1, int(round(1.0 / (im.rate_hz * self.dt)))) for im in imus]
        self._imu_first = max(self.imu_every) if self.imu_every else 0  # every IMU has a sample from then on
        self._imu_counter = [0] * len(imus)
        self._sensor_counts = sim.sensor_counts
        self._encoder_counts = sim.encoder_counts if self.motor else None
        self._sim_step = sim.step
        zeros = [0] * self.n
        self._act = (zeros, zeros)

    # ------------------------------------------------------------------ the seam
    def reset(self) -> None:
        """A fresh simulator with the same seed (and camera)."""
        self.sim.close()
        self.sim = make_simulator(self.cfg, seed=self.seed, camera=self.camera)
        self._setup(bool(self.imu_every))

    def sensors(self, t: float) -> Sensors:
        enc = self._encoder_counts
        imu = self._imu_samples(t) if self.imu_every else None
        if enc is not None:
            return Sensors(self._sensor_counts(), enc(), imu)
        return Sensors(self._sensor_counts(), None, imu)

    def _imu_samples(self, t: float):
        """The samples the simulator's IMUs took at the end of the last step (their own rates)."""
        done = int(t * self._inv_dt + 0.5) - 1  # steps done before this tick
        if done < self._imu_first:
            return None
        due = [i for i, e in enumerate(self.imu_every) if done % e == 0]
        if not due:
            return None
        last = self.sim.imu()
        out = []
        for i in due:
            c = self._imu_counter[i]
            self._imu_counter[i] = (c + 1) & 0xFF
            out.append((i, c, tuple(last[i]["accel_m_s2"]), tuple(last[i]["gyro_rad_s"])))
        return out

    def apply(self, actuators: Actuators) -> None:
        self._act = actuators

    def step(self, dt: float) -> None:
        a, b = self._act
        a_s = [u * 1e-6 for u in a]
        b_s = [u * 1e-6 for u in b]
        if dt == self.dt:  # the lockstep hot path: one tick
            self._sim_step(a_s, b_s)
            return
        ticks = int(round(dt * self._inv_dt))
        if ticks < 1 or abs(ticks * self.dt - dt) > 1e-9 * max(1.0, dt):
            raise SoftLoopError(f"the simulator steps whole ticks of {self.dt:g} s, not {dt!r} s")
        step = self._sim_step
        for _ in range(ticks):
            step(a_s, b_s)

    def measurements(self, t: float) -> Sequence[Measurement]:
        if int(t * self._inv_dt + 0.5) % self.mocap_every == 0:
            return (Measurement("mocap", t, self.sim.mocap()),)
        return ()

    def close(self) -> None:
        sim, self.sim = self.sim, None
        if sim is not None:
            sim.close()

    # ------------------------------------------------------------------ truth (scoring only)
    def channel_values(self) -> list:
        """True gauge pressure (Pa) per chamber, or rod position (m) per motor."""
        return self.sim.pressures_pa()

    def tip_position(self):
        return self.sim.tip_position()


class RobotPlant(Plant):
    """A real robot as the plant (not steppable: a :class:`~host.loop.clock.WallClock` session).

    Parameters
    ----------
    cfg : the robot config (its channels, tick and mocap rate)
    source : the :class:`~host.sense.source.MeasurementSource` its measurements come from (a
        motion-capture system, a camera tracker, or ``wire:PATH``: the simulated robot of
        ``softloop robot-sim``); the plant closes it

    Its sensors are wired to the board, which reads them on its own clock (:meth:`sensors` is
    None), the board drives its valves (:meth:`apply` records the outputs the firmware reported,
    nothing else), time passes by itself (:meth:`step` returns at once), and
    :meth:`measurements` turns the fresh samples of ``source.poll()`` into
    :class:`Measurement`\\ s (the source never returns a stale or repeated sample). There is
    no true tip: scoring is on the measured one.

    :meth:`stream_stats` is the jitter of the measurement stream the host forwarded to the
    firmware: intervals between samples (capture stamps and forwarding times) and their latency
    (forwarded less captured).
    """

    steppable = False

    def __init__(self, cfg, source):
        self.cfg = cfg
        self.source = source
        self.actuator = getattr(cfg.robot, "actuator", "pneumatic")
        self.n = len(cfg.rods) if self.actuator == "motor" else len(cfg.chambers)
        self.dt = float(cfg.sim.dt_s)
        self.applied: Actuators | None = None
        self._t0 = None   # host monotonic time of the session's t = 0
        self._cap: list = []    # capture stamps (host monotonic s) of the samples forwarded
        self._fwd: list = []    # when each was handed to the session (host monotonic s)

    def reset(self) -> None:
        self.source.poll()  # forget what arrived meanwhile
        self._cap.clear()
        self._fwd.clear()

    def sensors(self, t: float) -> None:
        return None

    def apply(self, actuators: Actuators) -> None:
        self.applied = actuators

    def step(self, dt: float) -> None:
        return None

    def measurements(self, t: float) -> Sequence[Measurement]:
        import time

        now = time.monotonic()
        if self._t0 is None:
            self._t0 = now - t
        samples = self.source.poll(now)
        if not samples:
            return ()
        kind = getattr(self.source, "kind", "mocap")
        out = []
        for smp in samples:
            self._cap.append(smp.t_capture)
            self._fwd.append(now)
            out.append(Measurement(kind, smp.t_capture - self._t0, tuple(smp.value)))
        return out

    def stream_stats(self) -> dict:
        """Jitter and latency of the measurements forwarded so far (s), with the source's stats."""
        import math

        def spread(xs):
            if not xs:
                return {"mean_s": None, "std_s": None, "max_s": None}
            m = sum(xs) / len(xs)
            return {"mean_s": m, "std_s": math.sqrt(sum((x - m) ** 2 for x in xs) / len(xs)), "max_s": max(xs)}

        cap, fwd = self._cap, self._fwd
        return {"samples": len(cap),
                "capture_interval": spread([b - a for a, b in zip(cap, cap[1:])]),
                "forward_interval": spread([b - a for a, b in zip(fwd, fwd[1:])]),
                "latency": spread([f - c for c, f in zip(cap, fwd)]),
                "source": self.source.stats()}

    def close(self) -> None:
        src, self.source = self.source, None
        if src is not None:
            src.close()
