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

from host.errors import LinkError, LockstepTimeout
from host.link.codec import Codec

STATES = ("BOOT", "IDLE", "PRESSURE", "VENT", "FAULT", "PREDICTIVE")
#: MODE_CMD values. "pressure" is the set-point mode of either actuator kind (pressure PID for
#: chambers, position PID for motors); "position" is its alias for ACTUATOR_KIND MOTOR.
MODES = {"idle": 0, "vent": 1, "pressure": 2, "clear": 3, "predictive": 4, "position": 2}
#: ACTUATOR_KIND parameter values
ACTUATOR_KINDS = {"pneumatic": 0, "motor": 1}
PARAM_STATUS = ("OK", "UNKNOWN_ID", "OUT_OF_RANGE", "NOT_FINITE", "BUSY")
FAULT_NAMES = {1: "OVERPRESSURE", 2: "HEARTBEAT_LOST", 3: "SENSOR_RANGE", 4: "NONFINITE", 5: "HIL_SEQUENCE",
               6: "SOLVER", 7: "OVER_TRAVEL"}
#: SOLVER_STATUS.STATUS (the DBC's value table; predict/predictor.h sl_pred_status_t)
SOLVER_STATUS = ("UNSOLVED", "SOLVED", "MAX_ITER_REACHED", "DEADLINE_REACHED", "PRIMAL_INFEASIBLE",
                 "DUAL_INFEASIBLE", "WARMUP", "NO_MEASUREMENT", "NO_REFERENCE", "REFUSED")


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
    tx_dropped: int = 0
    link_status_count: int = 0
    model: dict = field(default_factory=dict)
    unknown_frames: int = 0
    #: predictive steps: one dict per SOLVER_STATUS (step, status, error, iterations, fail_streak,
    #: held, t_s) and the inputs each step gave (PREDICT_INPUT), by step
    solver: list = field(default_factory=list)
    predict_u: dict = field(default_factory=dict)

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
        #: the caller's clock (simulated seconds in a HIL run), stamped on received faults
        self.now_s = 0.0

    # ------------------------------------------------------------------ sending
    def send(self, name: str, **signals) -> None:
        self.bus.send(self.codec.encode(name, **signals))

    def heartbeat(self) -> None:
        self.send("HOST_HEARTBEAT", SEQ=self._hb_seq)
        self._hb_seq = (self._hb_seq + 1) & 0xFF

    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
        self.send("MODE_CMD", MODE=MODES[mode])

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
        """Measurement vector y (m), two elements per MEASUREMENT frame."""
        n = len(y)
        for i in range((n + 1) // 2):
            a = float(y[2 * i])
            b = float(y[2 * i + 1]) if 2 * i + 1 < n else 0.0
            self.send("MEASUREMENT", INDEX=i, **{f"Y_{2 * i}": round(a, 6), f"Y_{2 * i + 1}": round(b, 6)})

    def send_reference(self, step: int, y_ref) -> None:
        """Reference y_ref (m) for predictive step ``step`` (counted from entering PREDICTIVE),
        two outputs per REFERENCE frame. The firmware keeps a ring of upcoming steps."""
        n = len(y_ref)
        for i in range((n + 1) // 2):
            a = float(y_ref[2 * i])
            b = float(y_ref[2 * i + 1]) if 2 * i + 1 < n else 0.0
            self.send("REFERENCE", STEP=int(step) & 0xFFFF, PAIR=i, Y_A=round(a, 6), Y_B=round(b, 6))

    def set_param(self, name: str, value: float, timeout: float = 2.0) -> float:
        """Write a firmware parameter and wait for its PARAM_VALUE; returns the value it holds."""
        if name not in self.codec.param_ids:
            raise LinkError(f"unknown firmware parameter {name!r}")
        pid = self.codec.param_ids[name]
        self._param_replies.pop(pid, None)
        self.send("PARAM_SET", ID=pid, VALUE=float(value))
        status, held = self._wait_param(pid, timeout)
        if status != 0:
            raise LinkError(f"firmware refused {name}={value}: {PARAM_STATUS[status] if status < len(PARAM_STATUS) else status}")
        return held

    def get_param(self, name: str, timeout: float = 2.0) -> float:
        pid = self.codec.param_ids[name]
        self._param_replies.pop(pid, None)
        self.send("PARAM_GET", ID=pid)
        status, held = self._wait_param(pid, timeout)
        if status != 0:
            raise LinkError(f"firmware could not read {name}: status {status}")
        return held

    def _wait_param(self, pid: int, timeout: float):
        deadline = time.monotonic() + timeout
        while pid not in self._param_replies:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LinkError(f"no PARAM_VALUE answer for parameter id {pid} within {timeout} s: "
                                "is the firmware running on this link?")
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
        if dec is None:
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
            seq = int(s["SEQ"])
            if tm.heartbeat_seq >= 0 and seq != (tm.heartbeat_seq + 1) & 0xFF:
                tm.heartbeat_gaps += 1
            tm.heartbeat_seq = seq
            tm.heartbeats += 1
            st = int(s["STATE"])
            tm.state = STATES[st] if st < len(STATES) else f"STATE_{st}"
            tm.fault_bits = int(s["FAULT_BITS"])
            tm.uptime_ms = int(s["UPTIME_MS"])
            tm.n_chambers = int(s["N_CHAMBERS"])
        elif name == "FAULT":
            code = int(s["CODE"])
            tm.faults.append({"code": code, "name": FAULT_NAMES.get(code, str(code)),
                              "chamber": int(s["CHAMBER"]), "value": int(s["VALUE"]),
                              "fault_bits": int(s["FAULT_BITS"]), "t_s": self.now_s})
            tm.fault_bits = int(s["FAULT_BITS"])
        elif name == "LINK_STATUS":
            tm.link_status_count += 1
            tm.rx_ok = int(s["RX_OK"])
            tm.rx_dropped = int(s["RX_DROPPED"])
            tm.tx_dropped = int(s["TX_DROPPED"])
        elif name == "PARAM_VALUE":
            self._param_replies[int(s["ID"])] = (int(s["STATUS"]), float(s["VALUE"]))
        elif name == "MODEL_INFO":
            tm.model = {k.lower(): int(v) for k, v in s.items()}
        elif name == "SOLVER_STATUS":
            st = int(s["STATUS"])
            tm.solver.append({"step": int(s["STEP"]), "status": SOLVER_STATUS[st] if st < len(SOLVER_STATUS) else str(st),
                              "error": int(s["ERROR"]), "iterations": int(s["ITERATIONS"]),
                              "fail_streak": int(s["FAIL_STREAK"]), "held": bool(s["HELD"]), "t_s": self.now_s})
        elif name == "PREDICT_INPUT":
            tm.predict_u.setdefault(int(s["STEP"]), {})[int(s["INDEX"])] = float(s["VALUE"])

    def require_model(self, meta_or_hash, timeout: float = 3.0) -> dict:
        """Wait for MODEL_INFO and check that the firmware runs the expected model.

        Parameters
        ----------
        meta_or_hash : int, str or dict
            The expected SL_MODEL_HASH (int, or text such as ``"0x3E986345"``), or a dict with
            ``hash`` and optionally ``nu``, ``ny``, ``nx`` (an artifact's meta, the summary of
            ``softloop codegen`` / ``softloop flash`` with its ``dims``, or a
            :class:`~host.codegen.flash.ModelHeader`'s ``summary()``).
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
        # a bus with the raw fast path (the framed serial link) skips python-can Message objects
        fast = hasattr(bus, "recv_frame")
        for attempt in range(retries + 1):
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
                    if got is None:
                        break
                    msg_id, data = got
                else:
                    msg = bus.recv(timeout=remaining)
                    if msg is None:
                        break
                    msg_id, data = msg.arbitration_id, msg.data
                if msg_id != act_id:
                    self.handle_raw(msg_id, data)
                    continue
                s = decode(data)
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
