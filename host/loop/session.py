"""One loop: a :class:`Session` steps a plant and a target (the firmware) together.

Every HIL run goes through it -- ``softloop run`` (:func:`host.loop.runner.run_hil`), data
collection, the predictive runs, the static sweep and the host-side controllers of the
experiments, which advance it one control period at a time and read the measurement in between.

Per tick k (t = k dt, dt the firmware's 1 kHz control tick), written once in :meth:`Session.run`:

1. the program's ``before(k, t)`` (set-points from a program, scheduled events, a predictive
   driver's REFERENCE uploads);
2. HOST_HEARTBEAT at 10 Hz, each followed by :meth:`FirmwareLink.keep_mode
   <host.target.firmware.FirmwareLink.keep_mode>` (a MODE_CMD lost on the wire is sent again);
3. the held set-points at 100 Hz (``SETPOINT_PERIOD_TICKS``): Pa per chamber, or m of rod travel
   for motor robots (the firmware's position PID drives the motors);
4. what reached the host from outside the board (:meth:`Plant.measurements
   <host.loop.plant.Plant.measurements>`: the mocap sample at its rate) -- the mocap sample goes
   on to the firmware as MEASUREMENT frames;
5. the clock's exchange of the plant and the firmware (:mod:`host.loop.clock`: lockstep, the
   plant's sensors run the firmware's tick and its outputs step the plant; wall clock, the
   firmware runs by itself);
6. the program's ``after(k, t)`` (logging, scoring).

After a run, :meth:`Session.finish` keeps ticking until the firmware's next LINK_STATUS (once a
second), so frames dropped in the run's last second are counted too.

    with Session("tendon_arm") as s:
        s.set_setpoints(s.space.to_channels([0.0, 1e-3, 0.0]))
        s.advance(1 / 15)
        tip = s.tip_position()
"""

from __future__ import annotations

import math

import can

from host.errors import BoardSilent, FirmwareRebooted, LinkError, SoftLoopError
from host.protocol.bus import open_bus, parse_link
from host.protocol.codec import Codec
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

from host.loop.clock import Clock, LockstepClock
from host.loop.plant import Plant, SimPlant, quiet_c_output

__all__ = ["Session", "SETPOINT_PERIOD_TICKS", "HEARTBEAT_PERIOD_TICKS", "LINK_STATUS_WAIT_TICKS",
           "firmware_params", "motor_firmware_params", "upload_params"]

SETPOINT_PERIOD_TICKS = 10   # the host refreshes set-points at 100 Hz
HEARTBEAT_PERIOD_TICKS = 100  # host heartbeat at 10 Hz
#: ticks :meth:`Session.finish` waits at most for a LINK_STATUS (the firmware sends one a second)
LINK_STATUS_WAIT_TICKS = 1100


def firmware_params(cfg) -> dict:
    """Firmware parameters for this robot, from its TOML (sent with PARAM_SET before a run)."""
    if getattr(cfg.robot, "actuator", "pneumatic") == "motor":
        return motor_firmware_params(cfg)
    b, s = cfg.board, cfg.sensor
    full = (1 << s.adc_bits) - 1
    params = {
        "N_CHAMBERS": len(cfg.chambers),
        "PWM_PERIOD_S": b.pwm_period_s,
        "PWM_MIN_PULSE_S": b.min_pulse_s,
        "PWM_DEAD_BAND": b.dead_band,
        "PID_KP": b.pid.kp,
        "PID_KI": b.pid.ki,
        "PID_KD": b.pid.kd,
        "PID_D_TAU_S": b.pid.d_filter_tau_s,
        "HEARTBEAT_TIMEOUT_MS": b.heartbeat_timeout_ms,
        "SENSOR_P_MAX_PA": s.p_max_pa,
        "SENSOR_ADC_BITS": s.adc_bits,
        "SENSOR_V_MIN_FRAC": s.v_min_frac,
        "SENSOR_V_MAX_FRAC": s.v_max_frac,
        "ADC_MIN_COUNTS": math.floor(0.05 * full),
        "ADC_MAX_COUNTS": math.ceil(0.95 * full),
    }
    for i, ch in enumerate(cfg.chambers):
        # the set-point limit first: the firmware refuses a cap below the current limit
        params[f"SETPOINT_MAX_PA_{i}"] = ch.setpoint_max_pa
        params[f"CAP_PA_{i}"] = ch.cap_pa
    return params


def motor_firmware_params(cfg) -> dict:
    """A motor robot's parameters: actuator kind MOTOR, encoder scale, travel limits, the
    motor position PID ([board.pid], duty per m) and the H-bridge PWM."""
    b, m = cfg.board, cfg.motor
    params = {   # in an order the firmware accepts from its defaults (each set stays consistent)
        "N_CHAMBERS": len(cfg.rods),
        "ACTUATOR_KIND": 1,
        "PWM_MIN_PULSE_S": b.min_pulse_s,
        "PWM_PERIOD_S": b.pwm_period_s,
        "PWM_DEAD_BAND": b.dead_band,
        "MOTOR_KP": b.pid.kp,
        "MOTOR_KI": b.pid.ki,
        "MOTOR_KD": b.pid.kd,
        "MOTOR_D_TAU_S": b.pid.d_filter_tau_s,
        "HEARTBEAT_TIMEOUT_MS": b.heartbeat_timeout_ms,
        "ENCODER_M_PER_COUNT": m.m_per_count,
    }
    for i in range(len(cfg.rods)):
        params[f"POSITION_MAX_M_{i}"] = m.setpoint_max_m
        params[f"TRAVEL_MAX_M_{i}"] = m.travel_m
    return params


def upload_params(fw: FirmwareLink, params: dict) -> None:
    """PARAM_SET every parameter. The firmware refuses a value that would make the whole set
    inconsistent (a cap below the current set-point limit, say), so a refused one is retried
    after the others; what is still refused then is an error."""
    pending = dict(params)
    for _ in range(3):
        refused = {}
        for name, value in pending.items():
            try:
                fw.set_param(name, value)
            except LinkError as exc:
                if "OUT_OF_RANGE" not in str(exc):
                    raise
                refused[name] = (value, exc)
        if not refused:
            return
        if len(refused) == len(pending):
            break
        pending = {k: v for k, (v, _) in refused.items()}
    name, (value, exc) = next(iter(refused.items()))
    raise exc


def _bus_options(can_log, clock) -> dict:
    """``can_log`` / ``clock`` for :func:`open_bus` (a CAN trace of every frame both ways); none
    when there is no trace to write, so the bus is opened exactly as without one."""
    if can_log is None:
        return {}
    return {"can_log": can_log, "clock": clock}


class Session:
    """A plant and a target stepped together by one clock (see the module's text).

    Parameters
    ----------
    robot : a shipped robot name or a robot TOML path
    link : ``serial-socket`` (default), ``serial``, ``slcan``, ``socketcan:IFACE`` (fw_emu is
        started, ``--lockstep`` for a lockstep clock) or a device (``serial:PATH``,
        ``can:slcan:PATH``, ...: a board, or an fw_emu someone else started); or CiA 402 drives
        instead of the firmware (``epos4``, ``epos4:virtual[:NAME]``: simulated EPOS4 drives on
        python-can's virtual bus; ``epos4:INTERFACE:CHANNEL``: real ones; :mod:`host.loop.drives`)
    seed : the simulated plant's noise seed
    camera : build the simulated plant with its camera (``plant.sim.render()``)
    fw_binary : the fw_emu to start (default build/host/fw_emu; a model image for predictive runs)
    plant : the :class:`~host.loop.plant.Plant` (default: a :class:`~host.loop.plant.SimPlant`
        of the robot), or a callable ``cfg -> Plant`` called once the firmware holds its
        parameters. The session closes it.
    clock : :class:`~host.loop.clock.LockstepClock` (default) or
        :class:`~host.loop.clock.WallClock`
    can_log : a CAN trace of every frame both ways (path; .asc / .blf / .log by suffix), time
        stamped with the session's time (simulated seconds in lockstep; a wall clock: the wall's);
        None: none. :func:`host.protocol.bus.open_bus` writes it (python-can's ``can.Logger``) and
        closes it with the bus
    spin_s : the host's busy-poll per lockstep round trip on a serial link (default 0: sleep in
        select at once -- busy-polling both ends of the link on shared cores slows the loop
        several times, and costs nothing measurable on an idle machine; None: the bus's own
        default)
    setpoints : the set-points sent with the first MODE_CMD (default zeros)
    check_firmware : called with the :class:`~host.target.firmware.FirmwareLink` before the
        parameters are uploaded (a predictive run checks the firmware's model)
    baud : the line rate of a ``serial:PATH`` link (default the serial bus's 1 Mbaud; ptys
        ignore it)
    target : None or ``fw_emu`` (default), or a board's HIL image in its emulator in lockstep
        (processor in the loop, :class:`host.target.pil.PilEmulator`: ``qemu-stm32f405``,
        ``simavr-atmega2560``) on its framed serial link, whichever emulated ``link`` is given;
        ``fw_binary`` is then that HIL image (default ``make targets``' build)

    Attributes: ``cfg robot fw bus codec transport plant space n dt k t setpoints state motor
    heartbeat_on`` (False: no heartbeats, a fault test), ``send_setpoints`` (False: the firmware
    computes its own, PREDICTIVE), ``latest`` (the last measurement of each kind).
    """

    def __init__(self, robot, link: str = "serial-socket", *, seed: int = 0, camera: bool = False,
                 fw_binary: str | None = None, plant=None, clock: Clock | None = None, can_log=None,
                 spin_s: float | None = 0.0, setpoints=None, check_firmware=None,
                 baud: int | None = None, target: str | None = None):
        from host.hil_sim.robot_config import load_robot

        with quiet_c_output():
            import host.hil_sim.chain  # noqa: F401  (pybullet's banner, queued at import)
        self.clock = clock if clock is not None else LockstepClock()
        if isinstance(plant, Plant):
            self.cfg = plant.cfg
        else:
            self.cfg = load_robot(robot)
        self.robot = robot
        if isinstance(link, str) and link.split(":", 1)[0] == "epos4":
            # CiA 402 drives instead of the firmware's motor loop (host.loop.drives): no fw_emu
            from host.loop.drives import start_drives

            start_drives(self, link, plant=plant, seed=seed, camera=camera, can_log=can_log, setpoints=setpoints)
            return
        spec = parse_link(link)
        self.link = link
        self.transport = spec.transport
        self.k = 0
        self.can_log = None
        self._emu = self.bus = self.plant = None
        self._vented = False
        try:
            if target not in (None, "fw_emu"):
                # processor in the loop: the board image in QEMU / simavr speaks the framed
                # serial link on its UART (a Unix socket or a pty), whatever emulated link was named
                from host.protocol.bus import LinkSpec
                from host.target.pil import PilEmulator

                if not spec.emulated:
                    raise SoftLoopError(f"--target {target} starts the board image in its emulator: it takes no "
                                        f"device link (got --link {link})")
                self._emu = PilEmulator(target, image=fw_binary, lockstep=self.clock.lockstep)
                spec = LinkSpec(self._emu.transport, None, True)
                self.transport = spec.transport
                target = self._emu.path
            elif spec.emulated:
                self._emu = Emulator(spec.transport, iface=spec.target, lockstep=self.clock.lockstep,
                                     binary=fw_binary)
                target = self._emu.path if spec.transport != "socketcan" else spec.target
            else:
                target = spec.target
            log_clock = self._log_time if self.clock.lockstep else None  # wall clock: the logger's own time
            opts = _bus_options(can_log, log_clock)
            #: the CAN trace being written (None: none)
            self.can_log = opts.get("can_log")
            if baud is not None:
                opts["baudrate"] = baud
            self.bus = open_bus(spec.transport, target, **opts)
            if spin_s is not None and hasattr(self.bus, "spin_s"):
                self.bus.spin_s = float(spin_s)
            self.codec = Codec()
            self.fw = FirmwareLink(self.bus, self.codec)
            if check_firmware is not None:
                check_firmware(self.fw)
            upload_params(self.fw, firmware_params(self.cfg))
            if plant is None:
                plant = SimPlant(self.cfg, seed=seed, camera=camera)
            elif not isinstance(plant, Plant):
                plant = plant(self.cfg)
            self.plant = plant
        except BaseException as exc:
            if isinstance(plant, Plant) and self.plant is None:
                self.plant = plant
            self._abort(exc)
            raise
        try:
            self._start(plant, setpoints)
        except BaseException as exc:
            self._abort(exc)
            raise

    def _abort(self, exc: BaseException) -> None:
        """A failed start: a vent if the firmware rebooted meanwhile, then everything closed."""
        try:
            if isinstance(exc, FirmwareRebooted) and getattr(self, "fw", None) is not None:
                self.vent_after_reboot()
        finally:
            self.close()

    def _start(self, plant, setpoints) -> None:
        from host.hil_sim.actuation import InputSpace

        self.motor = plant.actuator == "motor"
        self.space = InputSpace(self.cfg)
        self.n = plant.n
        self.dt = plant.dt
        self.mocap_every = max(1, int(round(1.0 / (self.cfg.mocap.rate_hz * self.dt))))
        self._send = self.fw.set_positions if self.motor else self.fw.set_setpoints
        self._send_y = len(self.cfg.robot.outputs) <= 48
        self.heartbeat_on = True
        self.send_setpoints = True
        self.latest: dict = {}
        self._mocap = None
        for m in plant.measurements(0.0):  # what the host knows at t = 0 (not sent: no tick ran yet)
            self.latest[m.kind] = m
            if m.kind == "mocap":
                self._mocap = m.value
        #: the live runtime's watch on the board (:mod:`host.loop.watchdog`): a wall clock only
        self.watch = None
        if not self.clock.lockstep:
            import time

            from host.loop.clock import MIN_BOARD_SILENT_S
            from host.loop.watchdog import TelemetryWatch

            silent = getattr(self.clock, "board_silent_s", None)
            if silent is None:
                silent = max(MIN_BOARD_SILENT_S, self.cfg.board.heartbeat_timeout_ms / 1000.0)
            self.watch = TelemetryWatch(self.fw, self.motor, silent, link=self.link,
                                        now=getattr(self.clock, "now", time.monotonic))
        self._exchange = self.clock.bind(self)
        sp = [0.0] * self.n if setpoints is None else list(setpoints)
        if len(sp) != self.n:
            raise SoftLoopError(f"{self.robot} has {self.n} channels, got {len(sp)} set-points")
        self.setpoints = sp
        self.fw.heartbeat()
        self.fw.set_mode("pressure")  # confirmed by keep_mode() after each heartbeat (lost on a noisy link)
        self._send(sp)

    # ------------------------------------------------------------------ clock
    @property
    def t(self) -> float:
        """The session's time (s): simulated in lockstep, since the first tick on a wall clock."""
        return self.k * self.dt

    def _log_time(self) -> float:
        return self.k * getattr(self, "dt", 0.0)  # before the plant exists (parameter upload): t = 0

    @property
    def sim(self):
        """The simulator of a simulated plant (scoring, rendering); None after :meth:`close`."""
        return getattr(self.plant, "sim", None)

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
        """Run the clock ``seconds`` (a whole number of ticks, at least one).

        Raises SoftLoopError if the firmware left its loop (FAULT or VENT) and
        :class:`~host.errors.FirmwareRebooted` if it rebooted meanwhile (after a best-effort
        MODE_CMD VENT; no set-point is sent to it any more)."""
        self.run(max(1, int(round(seconds / self.dt))))
        st = self.fw.tm.state
        if st in ("FAULT", "VENT"):
            raise SoftLoopError(f"the firmware left its loop at t = {self.t:.3f} s: state {st}, "
                                f"faults {self.fw.tm.faults}")

    def run(self, ticks: int, before=None, after=None) -> None:
        """Run ``ticks`` ticks of the schedule (the module's text), with a program's hooks
        ``before(k, t)`` and ``after(k, t)``. On a reboot of the firmware: a best-effort
        MODE_CMD VENT, then :class:`~host.errors.FirmwareRebooted`."""
        try:
            self._run(ticks, before, after)
        except FirmwareRebooted:
            self.vent_after_reboot()
            raise
        except BoardSilent:
            self.vent()
            raise
        except LinkError as exc:
            if self.clock.lockstep:
                raise
            # on the wall clock a write can meet the dead link before a read does (a board
            # unplugged, a pty whose emulator died): the same stop as the reader's
            self.vent()
            raise BoardSilent(f"the board on {self.link} stopped answering: {exc}; the run was stopped "
                              "(a vent was tried); check the board's power and cable") from None
        except BaseException:
            if not self.clock.lockstep:
                self.vent()  # a run on the wall clock (a real robot) stopped: leave the board venting
            raise

    def finish(self, before=None, measurements: bool = False, max_ticks: int = LINK_STATUS_WAIT_TICKS) -> int:
        """Tick on (heartbeats, no set-points, not timed or logged) until the firmware's next
        LINK_STATUS, at most ``max_ticks``; ``measurements``: the plant's measurements still go to
        the firmware (a predictive firmware keeps its own loop). Returns the ticks run."""
        tm = self.fw.tm
        seen = tm.link_status_count
        k0 = self.k
        try:
            self._run(max_ticks, before, None, stop=lambda: tm.link_status_count != seen, tail=True,
                      measurements=measurements)
        except FirmwareRebooted:
            self.vent_after_reboot()
            raise
        return self.k - k0

    def vent(self) -> None:
        """MODE_CMD VENT, best effort (a board that went silent or whose link failed)."""
        try:
            self.fw.set_mode("vent")
        except (LinkError, OSError, can.CanError):
            pass

    def vent_after_reboot(self) -> None:
        """The firmware rebooted: it is back on its default parameters, so nothing but a vent is
        sent to it (once, best effort)."""
        if self._vented:
            return
        self._vented = True
        try:
            self.fw.set_mode("vent")
        except (LinkError, OSError, can.CanError):
            pass

    def _run(self, ticks: int, before, after, stop=None, tail: bool = False, measurements: bool = True) -> None:
        # the hot path: everything bound to locals once
        fw = self.fw
        dt = self.dt
        exchange = self._exchange
        heartbeat, keep_mode = fw.heartbeat, fw.keep_mode
        send = self._send
        plant_measurements = self.plant.measurements if measurements else None
        send_y = self._send_y or tail
        send_measurement = fw.send_measurement
        latest = self.latest
        hb_every, sp_every = HEARTBEAT_PERIOD_TICKS, SETPOINT_PERIOD_TICKS
        k = self.k
        for _ in range(ticks):
            k += 1
            self.k = k
            t = k * dt
            if not tail:
                fw.now_s = t
            if before is not None:
                before(k, t)
            if self.heartbeat_on and k % hb_every == 0:
                heartbeat()
                if not tail:
                    keep_mode()
            if not tail and k % sp_every == 0 and self.send_setpoints:
                send(self.setpoints)
            if plant_measurements is not None:
                for m in plant_measurements(t):
                    latest[m.kind] = m
                    if m.kind == "mocap":
                        self._mocap = m.value
                        if send_y:
                            send_measurement(m.value)
            exchange(k, t)
            if after is not None:
                after(k, t)
            if stop is not None and stop():
                return

    # ------------------------------------------------------------------ measurements
    def mocap(self) -> list:
        """The latest mocap sample (the one the firmware received)."""
        if self._mocap is None:
            raise SoftLoopError("no mocap sample has reached the host yet")
        return list(self._mocap)

    def tip_position(self) -> list:
        """The simulated plant's true tip (for scoring, not for feedback)."""
        tip = getattr(self.plant, "tip_position", None)
        if tip is None:
            raise SoftLoopError(f"{type(self.plant).__name__} has no true tip: only a simulated plant knows it")
        return list(tip())

    @property
    def state(self) -> str:
        return self.fw.tm.state

    # ------------------------------------------------------------------ teardown
    def close(self) -> None:
        """Close the link, the plant and fw_emu (also after a failed start); idempotent."""
        bus, plant, emu = self.bus, self.plant, self._emu
        self.bus = self.plant = self._emu = None
        try:
            if bus is not None:
                bus.shutdown()
        finally:
            try:
                if plant is not None:
                    plant.close()
            finally:
                if emu is not None:
                    emu.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
