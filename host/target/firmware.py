"""The host side of the SoftLoop protocol over any python-can Bus.

:class:`FirmwareLink` sends commands, set-points, parameters and heartbeats, keeps the latest
telemetry, and drives the firmware's tick in HIL lockstep (:meth:`FirmwareLink.lockstep_tick`):
the simulator sends the HIL sensor frames for tick k, the firmware runs tick k and answers with
its HIL actuator frames, and only then does the simulator step its physics.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import can

from host.errors import FirmwareRebooted, LinkError, LockstepTimeout
from host.protocol.codec import Codec
from host.protocol.imu import ImuAssembler, ImuEncoder
from host.protocol.enums import Fault, Mode, ParamStatus, SolverStatus, State, name_of, names

#: MODE_CMD resent at most this often by FirmwareLink.keep_mode
MODE_RESEND_LIMIT = 5
#: the FW_HEARTBEAT.STATE an active MODE_CMD leads to
_MODE_STATE = {"pressure": State.PRESSURE.name, "position": State.PRESSURE.name,
               "predictive": State.PREDICTIVE.name}
#: FW_HEARTBEAT.STATE names by value (the DBC's value table, :class:`host.protocol.enums.State`)
STATES = names(State)
#: MODE_CMD values (:class:`host.protocol.enums.Mode`) by the host's lower-case mode names.
#: "pressure" is the set-point mode of either actuator kind (pressure PID for chambers, position
#: PID for motors); "position" is its alias for ACTUATOR_KIND MOTOR; "clear" is CLEAR_FAULT.
MODES = {**{m.name.lower(): int(m) for m in Mode if m is not Mode.CLEAR_FAULT},
         "clear": int(Mode.CLEAR_FAULT), "position": int(Mode.PRESSURE)}
#: ACTUATOR_KIND parameter values (a parameter's value, not a DBC value table: the DBC's
#: PARAM_SET comment names them)
ACTUATOR_KINDS = {"pneumatic": 0, "motor": 1}
#: PARAM_VALUE.STATUS names by value (:class:`host.protocol.enums.ParamStatus`)
PARAM_STATUS = names(ParamStatus)
#: FAULT.CODE -> name (:class:`host.protocol.enums.Fault`)
FAULT_NAMES = {int(f): f.name for f in Fault}
#: SOLVER_STATUS.STATUS names by value (:class:`host.protocol.enums.SolverStatus`; the firmware's
#: predict/predictor.h sl_pred_status_t)
SOLVER_STATUS = names(SolverStatus)


@dataclass
class Telemetry:
    """Latest values reported by the firmware."""

    state: str = "UNKNOWN"
    fault_bits: int = 0
    uptime_ms: int = 0
    heartbeat_seq: int = -1
    heartbeats: int = 0
    heartbeat_gaps: int = 0
    n_chambers: int = 0
    pressure_pa: dict = field(default_factory=dict)
    duty_pct: dict = field(default_factory=dict)
    #: ACTUATOR_KIND MOTOR (MOTOR_TELEMETRY): position (m) and signed H-bridge duty (%) by channel
    position_m: dict = field(default_factory=dict)
    motor_duty_pct: dict = field(default_factory=dict)
    motor_telemetry_count: int = 0
    faults: list = field(default_factory=list)
    rx_ok: int = 0
    rx_dropped: int = 0
    #: LINK_STATUS.RESYNC: times the firmware's receiver discarded bytes to find a frame boundary
    resync: int = 0
    tx_dropped: int = 0
    link_status_count: int = 0
    model: dict = field(default_factory=dict)
    #: frames with an id the DBC does not know (or an extended id)
    unknown_frames: int = 0
    #: frames of a known id that do not decode (wrong length, multiplexer outside the table):
    #: counted and ignored
    bad_frames: int = 0
    #: FW_HEARTBEAT.BOOT_ID of the firmware heard (0: none heard yet, or a firmware without one)
    boot_id: int = 0
    #: reboots seen: {"old_boot_id", "new_boot_id", "old_uptime_ms", "new_uptime_ms", "t_s"}
    reboots: list = field(default_factory=list)
    #: predictive steps: one dict per SOLVER_STATUS (step, status, error, iterations, fail_streak,
    #: held, t_s) and the inputs each step gave (PREDICT_INPUT), by step
    solver: list = field(default_factory=list)
    predict_u: dict = field(default_factory=dict)
    #: IMU_TELEMETRY: the latest sample of each IMU the firmware forwarded, by index:
    #: ``{"imu", "counter", "status" ("OK", "SATURATED", "STALE"), "accel_m_s2" (3),
    #: "gyro_rad_s" (3), "t_s"}`` (t_s: the link's ``now_s`` when the sample's second half came)
    imu: dict = field(default_factory=dict)
    #: complete IMU samples received (STALE reports included)
    imu_samples: int = 0

    def solver_status_counts(self) -> dict:
        out: dict = {}
        for r in self.solver:
            out[r["status"]] = out.get(r["status"], 0) + 1
        return out


class FirmwareLink:
    """Talk to a SoftLoop firmware (fw_emu or a board) over a python-can Bus."""

    def __init__(self, bus: can.BusABC, codec: Codec | None = None):
        self.bus = bus
        self.codec = codec or Codec()
        self.tm = Telemetry()
        self._hb_seq = 0
        self._param_replies: dict[int, tuple[int, float]] = {}
        self._ids = self.codec.id
        self.retransmits = 0
        #: PARAM_SET / PARAM_GET sent again after a try got no answer
        self.param_retries = 0
        #: MEASUREMENT pairs not sent because an element was not finite or out of range
        self.measurements_skipped = 0
        #: the active mode last commanded (None: none) and the heartbeats seen when it was sent;
        #: MODE_CMD sent again by :meth:`keep_mode` because a later heartbeat still said IDLE
        self._want_mode: str | None = None
        self._mode_hb = 0
        self.mode_resends = 0
        #: set once a reboot is seen: from then on only MODE_CMD VENT / IDLE may be sent
        self.rebooted: FirmwareRebooted | None = None
        #: the caller's clock (simulated seconds in a HIL run), stamped on received faults
        #: and IMU samples
        self.now_s = 0.0
        #: IMU_TELEMETRY halves paired into samples (its ``lost`` / ``unpaired`` counters)
        self.imu_assembler = ImuAssembler(self.codec.db)
        #: HIL_IMU encoding (its ``skipped`` / ``saturated`` counters)
        self.imu_encoder = ImuEncoder(self.codec.db)

    # ------------------------------------------------------------------ sending
    def send(self, name: str, **signals) -> None:
        if self.rebooted is not None and not (name == "MODE_CMD" and signals.get("MODE") in (0, 1)):
            # never command (or parameterise) a board that rebooted under the run
            raise self.rebooted
        self.bus.send(self.codec.encode(name, **signals))

    def accept_reboot(self) -> None:
        """Let the caller command the firmware again after a :class:`FirmwareRebooted` (it must
        upload the parameters again first)."""
        self.rebooted = None

    def heartbeat(self) -> None:
        self.send("HOST_HEARTBEAT", SEQ=self._hb_seq)
        self._hb_seq = (self._hb_seq + 1) & 0xFF

    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
        self.send("MODE_CMD", MODE=MODES[mode])
        self._want_mode = mode if mode in _MODE_STATE else None
        self._mode_hb = self.tm.heartbeats

    def keep_mode(self) -> bool:
        """Send the last active MODE_CMD again if it was lost on the wire; True if it was sent.

        A MODE_CMD lost to line noise would leave the firmware where it was (IDLE: a run becomes
        a quiet idle hold). Called after each host heartbeat: while the state the command asks
        for has not been seen, no fault is latched and the second FW_HEARTBEAT since the command
        (the later one left the firmware after the command arrived; 10 Hz) still shows IDLE or
        PRESSURE, the command is sent again, at most MODE_RESEND_LIMIT times. Once the state was
        seen the command took effect, and whatever the firmware does next is its own decision.
        """
        tm, want = self.tm, self._want_mode
        if want is None:
            return False
        if tm.state == _MODE_STATE[want]:
            self._want_mode = None  # took effect
            return False
        if (tm.state not in ("IDLE", "PRESSURE") or tm.fault_bits or tm.heartbeats < self._mode_hb + 2
                or self.mode_resends >= MODE_RESEND_LIMIT):
            return False
        self.mode_resends += 1
        self.set_mode(want)
        return True

    def set_setpoints(self, pa) -> None:
        """Pressure set-points in Pa (gauge), one per chamber."""
        n = len(pa)
        for g in range((n + 2) // 3):
            sig = {"GROUP": g}
            for j in range(3):
                c = 3 * g + j
                sig[f"SETPOINT_{c}"] = round(float(pa[c]) / 10.0) * 10.0 if c < n else 0.0
            self.send("PRESSURE_SETPOINT", **sig)

    def set_positions(self, metres) -> None:
        """Position set-points in m (ACTUATOR_KIND MOTOR), one per motor channel, 1 um resolution.

        Sent as POSITION_SETPOINT, three channels per group; the firmware clamps each to its
        +-POSITION_MAX_M_c. Raises ValueError for a non-finite value, one outside +-0.524 m,
        or more than 8 channels.
        """
        for sig in self.codec.position_setpoint_signals(metres):
            self.send("POSITION_SETPOINT", **sig)

    def send_measurement(self, y) -> None:
        """Measurement vector y (m), two elements per MEASUREMENT frame.

        A pair with an element that is not finite or outside MEASUREMENT's range (+-8 m) is not
        sent (counted in :attr:`measurements_skipped`): the firmware then has no fresh
        measurement for that step and holds its input (SOLVER_STATUS NO_MEASUREMENT), as when a
        mocap sample is lost. Clamping it would hand the controller a false measurement;
        stopping the run would turn one bad mocap sample into a lost run.
        """
        n = len(y)
        lo, hi = self.codec.measurement_range
        for i in range((n + 1) // 2):
            a = float(y[2 * i])
            b = float(y[2 * i + 1]) if 2 * i + 1 < n else 0.0
            if not (lo <= a <= hi and lo <= b <= hi):  # False for NaN
                self.measurements_skipped += 1
                continue
            self.send("MEASUREMENT", INDEX=i, **{f"Y_{2 * i}": round(a, 6), f"Y_{2 * i + 1}": round(b, 6)})

    def send_hil_imu(self, samples) -> None:
        """IMU samples ``(index, counter, accel_m_s2 (3), gyro_rad_s (3))`` as HIL_IMU frames
        (ACCEL, then GYRO, per sample; :class:`host.protocol.imu.ImuEncoder`: saturated at the
        registers' full scale, a non-finite sample left out and counted). In lockstep they go
        before the tick's HIL_SENSOR frames; the firmware answers each complete sample with
        IMU_TELEMETRY (:attr:`Telemetry.imu`)."""
        if self.rebooted is not None:
            raise self.rebooted
        bus = self.bus
        fast = getattr(bus, "send_frame", None)
        for fid, d in self.imu_encoder.frames(samples):
            if fast is not None:
                fast(fid, d)
            else:
                bus.send(can.Message(arbitration_id=fid, data=d, is_extended_id=False))

    def send_reference(self, step: int, y_ref) -> None:
        """Reference y_ref (m) for predictive step ``step`` (counted from entering PREDICTIVE),
        two outputs per REFERENCE frame. The firmware keeps a ring of upcoming steps."""
        n = len(y_ref)
        for i in range((n + 1) // 2):
            a = float(y_ref[2 * i])
            b = float(y_ref[2 * i + 1]) if 2 * i + 1 < n else 0.0
            self.send("REFERENCE", STEP=int(step) & 0xFFFF, PAIR=i, Y_A=round(a, 6), Y_B=round(b, 6))

    def set_param(self, name: str, value: float, timeout: float = 0.5, retries: int = 3) -> float:
        """Write a firmware parameter and wait for its PARAM_VALUE; returns the value it holds.

        A PARAM_SET that gets no answer within ``timeout`` wall seconds (lost to line noise) is
        sent again, up to ``retries`` times (counted in :attr:`param_retries`; writing the same
        value twice is harmless). Raises LinkError if the firmware refuses the value (the
        message names it and the reason) or never answers.
        """
        if name not in self.codec.param_ids:
            raise LinkError(f"unknown firmware parameter {name!r}")
        pid = self.codec.param_ids[name]
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise LinkError(f"parameter {name} must be a number, got {value!r}") from None
        status, held = self._param_exchange("PARAM_SET", pid, timeout, retries, ID=pid, VALUE=value)
        if status != 0:
            raise LinkError(f"firmware refused {name}={value}: {name_of(ParamStatus, status, str(status))}")
        return held

    def get_param(self, name: str, timeout: float = 0.5, retries: int = 3) -> float:
        """Read a firmware parameter (PARAM_GET, retried as :meth:`set_param`)."""
        if name not in self.codec.param_ids:
            raise LinkError(f"unknown firmware parameter {name!r}")
        pid = self.codec.param_ids[name]
        status, held = self._param_exchange("PARAM_GET", pid, timeout, retries, ID=pid)
        if status != 0:
            raise LinkError(f"firmware could not read {name}: status {status}")
        return held

    def _param_exchange(self, msg: str, pid: int, timeout: float, retries: int, **signals):
        reopen = getattr(self.bus, "reopen", None)  # slcan: noise may have closed the channel
        for attempt in range(retries + 1):
            if attempt:
                self.param_retries += 1
                if reopen is not None:
                    reopen()
            self._param_replies.pop(pid, None)
            self.send(msg, **signals)
            got = self._wait_param(pid, timeout)
            if got is not None:
                return got
        raise LinkError(f"no PARAM_VALUE answer for parameter id {pid} within {timeout} s, {retries + 1} tries: "
                        "is the firmware running on this link?")

    def _wait_param(self, pid: int, timeout: float):
        deadline = time.monotonic() + timeout
        while pid not in self._param_replies:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            msg = self.bus.recv(timeout=remaining)
            if msg is not None:
                self.handle(msg)
        return self._param_replies.pop(pid)

    # ------------------------------------------------------------------ receiving
    def handle(self, msg: can.Message) -> None:
        """Update the telemetry from one received message."""
        if msg.is_extended_id:
            self.tm.unknown_frames += 1
            return
        self.handle_raw(msg.arbitration_id, msg.data)

    def handle_raw(self, msg_id: int, data: bytes) -> None:
        """Update the telemetry from one received message given as id and payload."""
        dec = self.codec.decode_raw(msg_id, data)
        if dec is None:  # never raises: a bad frame is counted and ignored
            if self.codec.knows(msg_id):
                self.tm.bad_frames += 1
            else:
                self.tm.unknown_frames += 1
            return
        name, s = dec
        tm = self.tm
        if name == "PRESSURE_TELEMETRY":
            g = int(s["GROUP"])
            for j in range(2):
                c = 2 * g + j
                if f"PRESSURE_{c}" in s:
                    tm.pressure_pa[c] = float(s[f"PRESSURE_{c}"])
                    tm.duty_pct[c] = float(s[f"DUTY_{c}"])
        elif name == "MOTOR_TELEMETRY":
            g = int(s["GROUP"])
            tm.motor_telemetry_count += 1
            for j in range(2):
                c = 2 * g + j
                if f"POSITION_{c}" in s:
                    tm.position_m[c] = float(s[f"POSITION_{c}"])
                    tm.motor_duty_pct[c] = float(s[f"DUTY_{c}"])
        elif name == "FW_HEARTBEAT":
            prev = (tm.boot_id, tm.uptime_ms, tm.heartbeats > 0)
            seq = int(s["SEQ"])
            if tm.heartbeat_seq >= 0 and seq != (tm.heartbeat_seq + 1) & 0xFF:
                tm.heartbeat_gaps += 1
            tm.heartbeat_seq = seq
            tm.heartbeats += 1
            st = int(s["STATE"])
            tm.state = name_of(State, st, f"STATE_{st}")
            tm.fault_bits = int(s["FAULT_BITS"])
            tm.uptime_ms = int(s["UPTIME_MS"])
            tm.n_chambers = int(s["N_CHAMBERS"])
            self._check_reboot(prev, int(s.get("BOOT_ID", 0)), tm.uptime_ms)
        elif name == "FAULT":
            code = int(s["CODE"])
            tm.faults.append({"code": code, "name": name_of(Fault, code, str(code)),
                              "chamber": int(s["CHAMBER"]), "value": int(s["VALUE"]),
                              "fault_bits": int(s["FAULT_BITS"]), "t_s": self.now_s})
            tm.fault_bits = int(s["FAULT_BITS"])
        elif name == "LINK_STATUS":
            tm.link_status_count += 1
            tm.rx_ok = int(s["RX_OK"])
            tm.rx_dropped = int(s["RX_DROPPED"])
            tm.resync = int(s.get("RESYNC", 0))
            tm.tx_dropped = int(s["TX_DROPPED"])
        elif name == "PARAM_VALUE":
            self._param_replies[int(s["ID"])] = (int(s["STATUS"]), float(s["VALUE"]))
        elif name == "MODEL_INFO":
            tm.model = {k.lower(): int(v) for k, v in s.items()}
        elif name == "SOLVER_STATUS":
            st = int(s["STATUS"])
            tm.solver.append({"step": int(s["STEP"]), "status": name_of(SolverStatus, st, str(st)),
                              "error": int(s["ERROR"]), "iterations": int(s["ITERATIONS"]),
                              "fail_streak": int(s["FAIL_STREAK"]), "held": bool(s["HELD"]), "t_s": self.now_s})
        elif name == "IMU_TELEMETRY":
            sample = self.imu_assembler.add(s, self.now_s)
            if sample is not None:
                tm.imu[sample["imu"]] = sample
                tm.imu_samples += 1
        elif name == "PREDICT_INPUT":
            tm.predict_u.setdefault(int(s["STEP"]), {})[int(s["INDEX"])] = float(s["VALUE"])

    def _check_reboot(self, prev: tuple, boot_id: int, uptime_ms: int) -> None:
        """``prev`` = (boot id, uptime, any heartbeat heard) before this heartbeat. A BOOT_ID that
        changes from a nonzero one, or UPTIME_MS going back (not a 2^32 ms wrap), is a reboot:
        recorded in :attr:`Telemetry.reboots`, and raised as :class:`FirmwareRebooted` (then
        every later command but MODE_CMD VENT / IDLE raises it too). The heartbeat's state and
        uptime are in :attr:`tm` already."""
        tm = self.tm
        old_id, old_up, seen = prev
        changed = old_id != 0 and boot_id != old_id
        back = seen and uptime_ms < old_up and old_up - uptime_ms < (1 << 31)
        if boot_id:
            tm.boot_id = boot_id
        if not (changed or back):
            return
        tm.reboots.append({"old_boot_id": old_id, "new_boot_id": boot_id, "old_uptime_ms": old_up,
                           "new_uptime_ms": uptime_ms, "t_s": self.now_s})
        self.rebooted = FirmwareRebooted(
            f"the firmware rebooted at t = {self.now_s:.3f} s (boot id {old_id} -> {boot_id}, uptime "
            f"{old_up} ms -> {uptime_ms} ms): it is back in IDLE on its default parameters, so the "
            "run was stopped and nothing more was commanded but a vent; start the run again",
            (old_id, old_up), (boot_id, uptime_ms))
        raise self.rebooted

    def require_model(self, meta_or_hash, timeout: float = 3.0) -> dict:
        """Wait for MODEL_INFO and check that the firmware runs the expected model.

        Parameters
        ----------
        meta_or_hash : int, str or dict
            The expected SL_MODEL_HASH (int, or text such as ``"0x3E986345"``), or a dict with
            ``hash`` and optionally ``nu``, ``ny``, ``nx`` (an artifact's meta, the summary of
            ``softloop codegen`` / ``softloop flash`` with its ``dims``, or a
            :class:`~host.target.flash.ModelHeader`'s ``summary()``).
        timeout : float
            Wall seconds to wait for a MODEL_INFO (the firmware sends one at boot and every
            1000 ms), when none has been received yet.

        Returns
        -------
        dict
            The MODEL_INFO signals (``kind``, ``nu``, ``ny``, ``nx``, ``hash``).

        Raises
        ------
        LinkError
            No MODEL_INFO within ``timeout``; the firmware reports no model (KIND NONE); or its
            hash or dimensions differ from the expected ones (the message names both).
        """
        want = self._expected_model(meta_or_hash)
        deadline = time.monotonic() + timeout
        while not self.tm.model:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LinkError(f"no MODEL_INFO from the firmware within {timeout} s (expected model "
                                f"{_fmt_model(want)})")
            msg = self.bus.recv(timeout=min(remaining, 0.1))
            if msg is not None:
                self.handle(msg)
        got = dict(self.tm.model)
        if got.get("kind", 0) == 0:
            raise LinkError(f"the firmware reports no model (MODEL_INFO KIND NONE), expected {_fmt_model(want)}: "
                            "build and flash the image with that header (softloop flash)")
        diff = [k for k in ("hash", "nu", "ny", "nx") if k in want and int(got.get(k, -1)) != want[k]]
        if diff:
            raise LinkError(f"the firmware runs model {_fmt_model(got)}, expected {_fmt_model(want)} "
                            f"(differ: {', '.join(diff)}): flash the image built with the expected header")
        return got

    @staticmethod
    def _expected_model(meta_or_hash) -> dict:
        def as_hash(v) -> int:
            if isinstance(v, str):
                try:
                    return int(v, 16)  # hashes are written in hex, with or without 0x
                except ValueError:
                    raise LinkError(f"expected model hash {v!r} is not a number") from None
            return int(v)

        if isinstance(meta_or_hash, dict):
            m = meta_or_hash
            if m.get("hash") is None:
                raise LinkError(f"expected model has no 'hash': {sorted(m)}")
            want = {"hash": as_hash(m["hash"])}
            dims = m.get("dims") if isinstance(m.get("dims"), dict) else m
            for k in ("nu", "ny", "nx"):
                if dims.get(k) is not None:
                    want[k] = int(dims[k])
            return want
        return {"hash": as_hash(meta_or_hash)}

    def drain(self, timeout: float = 0.0) -> int:
        """Handle every message already received; returns how many."""
        n = 0
        while True:
            msg = self.bus.recv(timeout=timeout)
            if msg is None:
                return n
            self.handle(msg)
            n += 1
            timeout = 0.0

    # ------------------------------------------------------------------ lockstep
    def lockstep_tick(self, tick: int, counts, timeout: float = 1.0, retries: int = 3, *,
                      encoders=None):
        """Run firmware tick ``tick`` with these ADC counts (and encoder counts).

        Parameters
        ----------
        tick : int
            The tick number (sent modulo 65536).
        counts : sequence of int, or None
            Raw ADC counts per chamber (HIL_SENSOR). With ``encoders`` it may be None (or
            empty): zeros, one per encoder (motor channels have no pressure sensor; HIL_SENSOR's
            LAST frame still runs the tick).
        encoders : sequence of int, optional
            Signed encoder counts per motor channel (ACTUATOR_KIND MOTOR), sent as HIL_ENCODER
            frames before the HIL_SENSOR frames (and again with them on a retry).

        Returns ``(inlet_us, exhaust_us)``: lists, per channel, of the microseconds each valve
        (for a motor: the forward / reverse H-bridge output) is on during the tick. Messages
        that arrive meanwhile update :attr:`tm`. If the answer does not come within ``timeout``
        wall seconds the frames are sent again (the firmware answers a repeated tick without
        running it twice), up to ``retries`` times.
        """
        if encoders is not None and not counts:
            counts = [0] * len(encoders)
        n = len(counts)
        payloads = self.codec.hil_sensor_payloads(tick, counts)
        if encoders is not None:
            enc_id = self.codec.encoder_id
            frames = [(enc_id, d) for d in self.codec.hil_encoder_payloads(tick, encoders)]
        else:
            frames = []
        sensor_id = self.codec.sensor_id
        inlet = [0] * n
        exhaust = [0] * n
        want = tick & 0xFFFF
        act_id = self.codec.actuator_id
        decode = self.codec.decode_actuator
        bus = self.bus
        if self.rebooted is not None:
            raise self.rebooted
        # a bus with the raw fast path (the framed serial link) skips python-can Message objects
        fast = hasattr(bus, "recv_frame")
        batch = getattr(bus, "send_frames", None)  # the serial link: the tick's frames in one write
        if batch is not None:
            frames = frames + [(sensor_id, d) for d in payloads]
        reopen = getattr(bus, "reopen", None)  # slcan: re-send O after noise (idempotent)
        for attempt in range(retries + 1):
            if attempt and reopen is not None:
                reopen()
            if batch is not None:
                batch(frames)  # HIL_ENCODER first: the HIL_SENSOR LAST frame runs the tick
            else:
                for fid, d in frames:  # HIL_ENCODER first: the HIL_SENSOR LAST frame runs the tick
                    if fast:
                        bus.send_frame(fid, d)
                    else:
                        bus.send(can.Message(arbitration_id=fid, data=d, is_extended_id=False))
                for d in payloads:
                    if fast:
                        bus.send_frame(sensor_id, d)
                    else:
                        bus.send(can.Message(arbitration_id=sensor_id, data=d, is_extended_id=False))
            deadline = time.monotonic() + timeout
            while True:
                remaining = max(0.0, deadline - time.monotonic())
                if fast:
                    got = bus.recv_frame(remaining)
                    if got is None:  # nothing yet (or only noise): wait out the deadline
                        if remaining <= 0.0:
                            break
                        continue
                    msg_id, data = got
                else:
                    msg = bus.recv(timeout=remaining)
                    if msg is None:
                        if remaining <= 0.0:
                            break
                        continue
                    msg_id, data = msg.arbitration_id, msg.data
                if msg_id != act_id:
                    self.handle_raw(msg_id, data)
                    continue
                s = decode(data)
                if s is None:
                    self.tm.bad_frames += 1
                    continue
                if s["TICK"] != want:
                    continue  # a stale answer to an earlier, repeated tick
                g = s["GROUP"]
                for j in range(2):
                    c = 2 * g + j
                    if c < n:
                        inlet[c] = s[f"INLET_ON_US_{c}"]
                        exhaust[c] = s[f"EXHAUST_ON_US_{c}"]
                if s["LAST"]:
                    return inlet, exhaust
            self.retransmits += 1
        raise LockstepTimeout(
            f"the firmware did not answer HIL tick {tick} within {timeout} s ({retries} retries)")


def _fmt_model(m: dict) -> str:
    """``hash 0x3E986345 (NU 1, NY 2, NX 0)`` for an expected or reported model."""
    h = m.get("hash")
    dims = ", ".join(f"{k.upper()} {m[k]}" for k in ("nu", "ny", "nx") if k in m)
    return (f"hash 0x{int(h):08X}" if h is not None else "hash ?") + (f" ({dims})" if dims else "")
