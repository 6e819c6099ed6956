"""A step-by-step lockstep HIL session, for host-side feedback controllers.

:func:`host.loop.runner.run_hil` runs a whole program (set-points as a function of time).
A controller on the host that reads the robot's measurement and decides the next set-points
(a Jacobian controller, Koopman MPC, a model-based controller) needs the loop turned inside
out: the host advances the lockstep clock by one control period at a time and sees the
measurement in between. :class:`LockstepSession` does that with the same firmware, link and
simulator as ``run_hil`` and the same per-tick traffic:

- heartbeat at 10 Hz, the current set-points re-sent at 100 Hz (``SETPOINT_PERIOD_TICKS``),
- the mocap sample to the firmware at the robot's mocap rate,
- HIL_SENSOR (and HIL_ENCODER for motor robots) every tick, the firmware's valve / motor
  outputs into the simulator.

Set-points are per channel, in the firmware's units: Pa for pneumatic chambers, m of rod
travel for motor robots (the firmware's position PID then drives the motors).

    with LockstepSession("tendon_arm") as s:
        s.set_setpoints(s.space.to_channels([0.0, 1e-3, 0.0]))
        s.advance(1 / 15)
        tip = s.tip_position()
"""

from __future__ import annotations

import math

from host.errors import FirmwareRebooted, LinkError, SoftLoopError
from host.protocol.bus import open_bus, parse_link
from host.protocol.codec import Codec
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

from host.loop.runner import HEARTBEAT_PERIOD_TICKS, SETPOINT_PERIOD_TICKS

__all__ = ["LockstepSession"]


class LockstepSession:
    """fw_emu in lockstep with a robot's simulator, advanced by the caller.

    robot: a shipped robot name; link: ``serial-socket`` (default), ``serial``, ``slcan``;
    camera: build the simulator with its camera (``render()``, ArUco); fw_binary: a firmware
    image (default build/host/fw_emu); spin_s: the host's busy-poll per lockstep round trip on
    a serial link (default 0: sleep in select at once -- busy-polling both ends of the link on
    shared cores slows the loop several times, and costs nothing measurable on an idle machine;
    None: the bus's own default).
    """

    def __init__(self, robot: str, link: str = "serial-socket", seed: int = 0, camera: bool = False,
                 fw_binary: str | None = None, spin_s: float | None = 0.0):
        from host.hil_sim.actuation import InputSpace
        from host.hil_sim.robot_config import load_robot
        from host.loop.runner import firmware_params, make_sim, quiet_c_output, upload_params

        with quiet_c_output():
            import host.hil_sim.planar_arm  # noqa: F401  (pybullet's banner, queued at import)
        self.cfg = load_robot(robot)
        self.robot = robot
        spec = parse_link(link)
        if not spec.emulated:
            raise SoftLoopError(f"a lockstep session needs an emulated target (fw_emu), not {link!r}")
        self._emu = self._bus = self.sim = None
        try:
            self._emu = Emulator(spec.transport, iface=spec.target, lockstep=True, binary=fw_binary)
            target = self._emu.path if spec.transport != "socketcan" else spec.target
            self._bus = open_bus(spec.transport, target)
            if spin_s is not None and hasattr(self._bus, "spin_s"):
                self._bus.spin_s = float(spin_s)
            self.fw = FirmwareLink(self._bus, Codec())
            upload_params(self.fw, firmware_params(self.cfg))
            self.sim = make_sim(self.cfg, seed=seed, camera=camera)
        except BaseException:
            self.close()
            raise
        self.motor = getattr(self.sim, "actuator", "pneumatic") == "motor"
        self.space = InputSpace(self.cfg)
        self.n = self.sim.n_chambers
        self.dt = self.sim.dt
        self.k = 0
        self.mocap_every = max(1, int(round(1.0 / (self.cfg.mocap.rate_hz * self.dt))))
        self._send = self.fw.set_positions if self.motor else self.fw.set_setpoints
        self._send_y = len(self.cfg.robot.outputs) <= 48
        self.setpoints = [0.0] * self.n
        self._mocap = self.sim.mocap()
        self.fw.heartbeat()
        self.fw.set_mode("pressure")
        self._send(self.setpoints)

    # ------------------------------------------------------------------ clock
    @property
    def t(self) -> float:
        """Simulated time (s)."""
        return self.k * self.dt

    def set_setpoints(self, sp) -> None:
        """New per-channel set-points (Pa, or m for motors), sent now and held."""
        sp = [float(v) for v in sp]
        if len(sp) != self.n:
            raise SoftLoopError(f"{self.robot} has {self.n} channels, got {len(sp)} set-points")
        if not all(math.isfinite(v) for v in sp):
            raise SoftLoopError(f"set-points must be finite, got {sp}")
        self.setpoints = sp
        self._send(sp)

    def set_inputs(self, u) -> None:
        """Set-points from the robot's inputs (``InputSpace``: pairs, rod maps)."""
        self.set_setpoints(self.space.to_channels([float(v) for v in u]))

    def advance(self, seconds: float) -> None:
        """Run the lockstep clock ``seconds`` (a whole number of ticks, at least one).

        Raises :class:`~host.errors.FirmwareRebooted` if the firmware rebooted meanwhile (after
        a best-effort MODE_CMD VENT; no set-point is sent to it any more)."""
        try:
            self._advance(seconds)
        except FirmwareRebooted:
            try:
                self.fw.set_mode("vent")
            except (LinkError, OSError):
                pass
            raise

    def _advance(self, seconds: float) -> None:
        fw, sim = self.fw, self.sim
        ticks = max(1, int(round(seconds / self.dt)))
        inv_us = 1e-6
        for _ in range(ticks):
            self.k += 1
            k = self.k
            fw.now_s = k * self.dt
            if k % HEARTBEAT_PERIOD_TICKS == 0:
                fw.heartbeat()
                fw.keep_mode()
            if k % SETPOINT_PERIOD_TICKS == 0:
                self._send(self.setpoints)
            if k % self.mocap_every == 0:
                self._mocap = sim.mocap()
                if self._send_y:
                    fw.send_measurement(self._mocap)
            if self.motor:
                inlet_us, exhaust_us = fw.lockstep_tick(k, sim.sensor_counts(), encoders=sim.encoder_counts())
            else:
                inlet_us, exhaust_us = fw.lockstep_tick(k, sim.sensor_counts())
            sim.step([u * inv_us for u in inlet_us], [u * inv_us for u in exhaust_us])
        st = fw.tm.state
        if st in ("FAULT", "VENT"):
            raise SoftLoopError(f"the firmware left its loop at t = {self.t:.3f} s: state {st}, "
                                f"faults {fw.tm.faults}")

    # ------------------------------------------------------------------ measurements
    def mocap(self) -> list:
        """The latest mocap sample (the one the firmware received)."""
        return list(self._mocap)

    def tip_position(self) -> list:
        """The simulator's true tip (for scoring, not for feedback)."""
        return list(self.sim.tip_position())

    @property
    def state(self) -> str:
        return self.fw.tm.state

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        bus, sim, emu = self._bus, self.sim, self._emu
        self._bus = self.sim = self._emu = None
        try:
            if bus is not None:
                bus.shutdown()
        finally:
            try:
                if sim is not None:
                    sim.close()
            finally:
                if emu is not None:
                    emu.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
