"""Whose time a session runs on: the plant's (lockstep) or the wall's (a real robot).

A :class:`Clock` makes the one exchange between plant and firmware that ends each tick of a
:class:`~host.loop.session.Session` (the host's own traffic for the tick -- heartbeat,
set-points, measurements -- is the session's schedule, the same on either clock):

:class:`LockstepClock`
    the plant owns time (a simulator). Tick k: the plant's sensor readings go to the firmware
    as HIL_SENSOR frames (HIL_ENCODER for motors and HIL_IMU for IMU samples first) and run its
    tick k (:meth:`FirmwareLink.lockstep_tick
    <host.target.firmware.FirmwareLink.lockstep_tick>`), the firmware's HIL_ACTUATOR answer is
    applied to the plant and the plant steps one tick. No wall-clock time enters the loop, so a
    run is reproducible for a given seed. fw_emu is started with ``--lockstep``.

:class:`WallClock`
    the firmware runs on its own clock (a board, or fw_emu without ``--lockstep``) and never
    waits for the host. Tick k: the plant's sensor readings, if it has any to give (a simulated
    plant; a real robot's sensors are wired to the board), are sent as HIL_SENSOR frames the
    free-running firmware reads at its next tick (they run no tick); what the firmware reported
    meanwhile is read; its outputs as last reported (PRESSURE_TELEMETRY / MOTOR_TELEMETRY duty,
    100 Hz: a free-running firmware sends no HIL_ACTUATOR) are applied to the plant; the plant
    steps (a real robot: returns at once); then the host sleeps until the tick's wall time.
    A host that falls behind runs the late ticks back to back (counted in
    :attr:`WallClock.late_ticks`) rather than skip the schedule's traffic.
    The session's :class:`~host.loop.watchdog.TelemetryWatch` stamps every frame the board
    sends; a board silent for longer than :attr:`WallClock.board_silent_s`, or whose link fails
    while it is read, stops the run with :class:`~host.errors.BoardSilent` (the session then
    sends a vent, where the board is still reachable).
"""

from __future__ import annotations

import abc
import time
from typing import Callable

import can

from host.errors import BoardSilent, LinkError, SoftLoopError
from host.loop.plant import Actuators

__all__ = ["Clock", "LockstepClock", "WallClock", "send_sensor_frames", "MIN_BOARD_SILENT_S"]

#: the shortest silence of the board that stops a wall-clock run (s): the firmware sends its
#: FW_HEARTBEAT at 10 Hz and its telemetry at 100 Hz, so this is ten missed heartbeats; the
#: board keeps its own watchdog (a silent host: it vents), so the host's need not be tighter
#: than what a loaded host machine can keep without false alarms
MIN_BOARD_SILENT_S = 1.0


class Clock(abc.ABC):
    """How a session's ticks meet the plant and the firmware (see the module's text)."""

    #: fw_emu is started with --lockstep for this clock
    lockstep: bool = True

    @abc.abstractmethod
    def bind(self, session) -> Callable[[int, float], None]:
        """The per-tick exchange ``f(k, t)`` of ``session`` (its firmware link and plant bound
        once: this is the loop's hot path)."""


class LockstepClock(Clock):
    """The plant owns time: every tick is one HIL_SENSOR -> tick -> HIL_ACTUATOR round trip."""

    lockstep = True

    def bind(self, session):
        plant = session.plant
        if not getattr(plant, "steppable", True):
            raise SoftLoopError(f"a lockstep clock needs a plant that can be stepped (a simulator); "
                                f"{type(plant).__name__} runs on its own time: use a WallClock")
        lockstep_tick = session.fw.lockstep_tick
        sensors, apply, step = plant.sensors, plant.apply, plant.step
        dt = session.dt

        imu_frames = session.fw.send_hil_imu

        def exchange(k: int, t: float) -> None:
            s = sensors(t)
            if s.imu:
                imu_frames(s.imu)
            if s.encoders is not None:
                a, b = lockstep_tick(k, s.adc, encoders=s.encoders)
            else:
                a, b = lockstep_tick(k, s.adc)
            apply(Actuators(a, b))
            step(dt)

        return exchange

    def __repr__(self) -> str:
        return "LockstepClock()"


def _send(bus, fid: int, data: bytes) -> None:
    fast = getattr(bus, "send_frame", None)
    if fast is not None:
        fast(fid, data)
    else:
        bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))


def send_sensor_frames(fw, k: int, sensors) -> None:
    """The plant's readings as HIL_IMU, HIL_ENCODER then HIL_SENSOR frames, for tick ``k`` (a
    free-running firmware keeps the counts for its next tick; in lockstep the LAST frame would run
    it)."""
    codec, bus = fw.codec, fw.bus
    if sensors.imu:
        fw.send_hil_imu(sensors.imu)
    if sensors.encoders is not None:
        for d in codec.hil_encoder_payloads(k, sensors.encoders):
            _send(bus, codec.encoder_id, d)
    adc = sensors.adc if sensors.adc else [0] * len(sensors.encoders or ())
    for d in codec.hil_sensor_payloads(k, adc):
        _send(bus, codec.sensor_id, d)


class WallClock(Clock):
    """A real robot's time: ticks at their wall-clock times, never a lockstep round trip.

    Parameters
    ----------
    now, sleep : the wall clock and the way to wait (default ``time.monotonic`` and
        ``time.sleep``; tests give a fake pair)
    board_silent_s : a board that sends nothing for this long stops the run (default: the
        robot file's ``[board] heartbeat_timeout_ms``, the time the board itself gives a silent
        host before it vents, and at least :data:`MIN_BOARD_SILENT_S`)

    After a run: :attr:`late_ticks` (ticks that started more than one tick after their time)
    and :attr:`max_late_s`.
    """

    lockstep = False

    def __init__(self, now: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 board_silent_s: float | None = None):
        self.now = now
        self.sleep = sleep
        self.board_silent_s = board_silent_s
        self.t0: float | None = None  # wall time of the session's t = 0
        self.late_ticks = 0
        self.max_late_s = 0.0

    def bind(self, session):
        fw, plant, dt = session.fw, session.plant, session.dt
        tm = fw.tm
        n = session.n
        motor = session.motor
        tick_us = dt * 1e6
        sensors, apply, step = plant.sensors, plant.apply, plant.step
        drain = fw.drain
        now, sleep = self.now, self.sleep
        watch = getattr(session, "watch", None)
        link = getattr(session, "link", "the link")

        def read_board() -> None:
            try:
                drain()
            except LinkError as exc:  # a board unplugged, a pty whose emulator died
                raise BoardSilent(f"the board on {link} stopped answering: {exc}; the run was stopped "
                                  "(a vent was tried); check the board's power and cable") from None
            if watch is not None:
                watch.check()

        def outputs() -> Actuators:
            duty = tm.motor_duty_pct if motor else tm.duty_pct  # signed %: + inlet / forward
            a = [0.0] * n
            b = [0.0] * n
            for c in range(n):
                d = duty.get(c, 0.0)
                if d > 0.0:
                    a[c] = min(d, 100.0) * 0.01 * tick_us
                elif d < 0.0:
                    b[c] = min(-d, 100.0) * 0.01 * tick_us
            return Actuators(a, b)

        def exchange(k: int, t: float) -> None:
            if self.t0 is None:
                self.t0 = now() - (t - dt)  # tick k ends at t0 + t
                if watch is not None:
                    watch.start()
            late = now() - (self.t0 + t - dt)
            if late > dt:
                self.late_ticks += 1
                if late > self.max_late_s:
                    self.max_late_s = late
            s = sensors(t)
            if s is not None:
                send_sensor_frames(fw, k, s)
            read_board()
            apply(outputs())
            step(dt)
            wait = self.t0 + t - now()
            if wait > 0.0:
                sleep(wait)

        return exchange

    def __repr__(self) -> str:
        return "WallClock()"
