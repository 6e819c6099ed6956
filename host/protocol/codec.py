"""Encode and decode SoftLoop messages through cantools and the DBC.

Every message is described once, in ``protocol/softloop.dbc``; this module only binds names to
the cantools database and offers python-can :class:`can.Message` objects. The per-tick path
(HIL_SENSOR / HIL_ENCODER encoding, HIL_ACTUATOR and telemetry decoding in :meth:`decode_raw`)
uses packers compiled from the same DBC, once per database (:mod:`host.protocol.packers`,
bit-exact with cantools); a message they do not cover stays on cantools' encode / decode.
"""

from __future__ import annotations

import can
from cantools.database.errors import DecodeError

from host.protocol.dbc import load_db
from host.protocol.packers import compile_database


class Codec:
    """cantools-backed codec for the SoftLoop DBC.

    Parameters
    ----------
    db : cantools Database, optional
        Defaults to :func:`host.protocol.dbc.load_db`.
    """

    def __init__(self, db=None):
        self.db = db if db is not None else load_db()
        self._by_name = {m.name: m for m in self.db.messages}
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self.id = {m.name: m.frame_id for m in self.db.messages}
        pset = self._by_name["PARAM_SET"].get_signal_by_name("ID")
        #: parameter name -> id, from the DBC's PARAM_SET.ID value table
        self.param_ids = {str(name): int(i) for i, name in pset.choices.items()}
        self.param_names = {i: n for n, i in self.param_ids.items()}
        self._sensor = self._by_name["HIL_SENSOR"]
        self._actuator_id = self.id["HIL_ACTUATOR"]
        self._actuator = self._by_id[self._actuator_id]
        self._encoder = self._by_name["HIL_ENCODER"]
        self._motor_tm = self._by_name["MOTOR_TELEMETRY"]
        self._position_sp = self._by_name["POSITION_SETPOINT"]
        sig = self._encoder.get_signal_by_name("COUNTS_0")
        #: raw range of one HIL_ENCODER count (22-bit signed)
        self.encoder_range = (int(sig.minimum), int(sig.maximum))
        sig = self._position_sp.get_signal_by_name("POSITION_0")
        #: physical range of one POSITION_SETPOINT position, m
        self.position_range = (float(sig.minimum), float(sig.maximum))
        sig = self._sensor.get_signal_by_name("ADC_0")
        #: raw range of one HIL_SENSOR ADC count (12 bits)
        self.adc_range = (int(sig.minimum), int(sig.maximum))
        #: ADC counts sent saturated (non-finite or outside :attr:`adc_range`)
        self.adc_saturated = 0
        sig = self._by_name["MEASUREMENT"].get_signal_by_name("Y_0")
        #: physical range of one MEASUREMENT element, m
        self.measurement_range = (float(sig.minimum), float(sig.maximum))
        #: frame id -> the packers compiled from the DBC (:mod:`host.protocol.packers`) for every
        #: message they cover; :meth:`decode_raw` and the HIL hot path use them (shared between
        #: codecs of the same database: do not modify)
        self.packers = compile_database(self.db)
        act = self.packers.get(self._actuator_id)
        self._actuator_decode = act.decode_raw if act is not None else None
        # the HIL encoders called positionally, where the DBC's layout is the one the hot path
        # passes (else, or for a group outside the table, cantools' encode)
        self._sensor_enc = self._positional(self._sensor, lambda g: ("TICK", "LAST") + tuple(
            f"ADC_{3 * g + j}" for j in range(3)))
        self._encoder_enc = self._positional(self._encoder, lambda g: ("TICK", "LAST") + tuple(
            f"COUNTS_{2 * g + j}" for j in range(2)))

    def _positional(self, message, names_of) -> dict:
        """``{group: encoder}`` of a HIL message's compiled packers whose call order is
        ``names_of(group)``; {} when the message did not compile or its layout differs."""
        p = self.packers.get(message.frame_id)
        if p is None or p.multiplexer != "GROUP":
            return {}
        if any(p.signals[g] != names_of(g) for g in p.signals):
            return {}
        return {g: p.encoder(g) for g in p.signals}

    def message(self, name: str):
        """The cantools message object of ``name``."""
        return self._by_name[name]

    def encode(self, name: str, **signals) -> can.Message:
        """Encode physical signal values (strict: out-of-range values raise)."""
        m = self._by_name[name]
        data = m.encode(signals, strict=True)
        return can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=False)

    def decode(self, msg: can.Message):
        """Return ``(name, signals)``, or ``None`` for an id the DBC does not know, an extended
        id, or a payload that is not a valid instance of the message (see :meth:`decode_raw`)."""
        if msg.is_extended_id:
            return None
        return self.decode_raw(msg.arbitration_id, msg.data)

    def knows(self, msg_id: int) -> bool:
        """True if ``msg_id`` is a message of the DBC."""
        return msg_id in self._by_id

    def decode_raw(self, msg_id: int, data: bytes):
        """``(name, signals)`` for an id and a payload, or ``None`` -- never an exception -- when
        the id is not in the DBC, the payload's length is not the DBC's length for it (as the
        firmware's dispatch checks), or a multiplexer value is outside the message's table."""
        p = self.packers.get(msg_id)
        if p is not None:  # compiled from the DBC: the same result as cantools' decode below
            s = p.decode_scaled(data)
            return None if s is None else (p.name, s)
        m = self._by_id.get(msg_id)
        if m is None:
            return None
        data = bytes(data)
        if len(data) != m.length:
            return None
        try:
            return m.name, m.decode(data, decode_choices=False)
        except (DecodeError, ValueError, KeyError):
            return None  # a multiplexer value outside the table

    # --- HIL hot path: raw integer signals (scale 1) ---

    def hil_sensor_payloads(self, tick: int, counts) -> list[bytes]:
        """HIL_SENSOR payloads for one tick: three ADC readings per group, LAST on the final one.

        A count is what an ADC would read, so it saturates as a real one does: a value beyond the
        12-bit signal reads its rail (0 or 4095), and a non-finite one (NaN: the simulated sensor
        has no value) reads 0. Both lie outside the firmware's ADC_MIN_COUNTS..ADC_MAX_COUNTS band,
        so the firmware latches SENSOR_RANGE and vents, as with a broken sensor wire. Each such
        count is counted in :attr:`adc_saturated`; nothing raises.
        """
        n = len(counts)
        groups = (n + 2) // 3
        out = []
        lo, hi = self.adc_range
        tick &= 0xFFFF
        encs = self._sensor_enc
        for g in range(groups):
            v = [0, 0, 0]
            for j in range(3):
                c = 3 * g + j
                if c < n:
                    x = counts[c]
                    if lo <= x <= hi:  # False for NaN
                        v[j] = int(x)
                    else:
                        v[j] = hi if x > hi else lo  # NaN compares False: the bottom rail
                        self.adc_saturated += 1
            last = int(g == groups - 1)
            enc = encs.get(g)
            if enc is not None:
                out.append(enc(tick, last, v[0], v[1], v[2]))
            else:  # cantools (a group the DBC has no table for raises its EncodeError)
                sig = {"TICK": tick, "GROUP": g, "LAST": last}
                sig.update({f"ADC_{3 * g + j}": v[j] for j in range(3)})
                out.append(self._sensor.encode(sig, scaling=False, strict=False))
        return out

    def hil_sensor_frames(self, tick: int, counts) -> list[can.Message]:
        """The HIL_SENSOR frames of :meth:`hil_sensor_payloads` as python-can messages."""
        fid = self._sensor.frame_id
        return [can.Message(arbitration_id=fid, data=d, is_extended_id=False)
                for d in self.hil_sensor_payloads(tick, counts)]

    @property
    def sensor_id(self) -> int:
        return self._sensor.frame_id

    def hil_encoder_payloads(self, tick: int, counts) -> list[bytes]:
        """HIL_ENCODER payloads for one tick (ACTUATOR_KIND MOTOR): two signed encoder counts
        per group, LAST on the final one. Counts beyond the 22-bit signal saturate (the firmware
        then sees the channel past any travel limit and latches OVER_TRAVEL)."""
        n = len(counts)
        lo, hi = self.encoder_range
        out = []
        tick &= 0xFFFF
        encs = self._encoder_enc
        groups = (n + 1) // 2
        for g in range(groups):
            v = [0, 0]
            for j in range(2):
                c = 2 * g + j
                if c < n:
                    x = int(counts[c])
                    v[j] = lo if x < lo else hi if x > hi else x
            last = int(g == groups - 1)
            enc = encs.get(g)
            if enc is not None:
                out.append(enc(tick, last, v[0], v[1]))
            else:  # cantools (a group the DBC has no table for raises its EncodeError)
                sig = {"TICK": tick, "GROUP": g, "LAST": last}
                sig.update({f"COUNTS_{2 * g + j}": v[j] for j in range(2)})
                out.append(self._encoder.encode(sig, scaling=False, strict=False))
        return out

    def hil_encoder_frames(self, tick: int, counts) -> list[can.Message]:
        """The HIL_ENCODER frames of :meth:`hil_encoder_payloads` as python-can messages."""
        fid = self._encoder.frame_id
        return [can.Message(arbitration_id=fid, data=d, is_extended_id=False)
                for d in self.hil_encoder_payloads(tick, counts)]

    @property
    def encoder_id(self) -> int:
        return self._encoder.frame_id

    def position_setpoint_signals(self, metres) -> list[dict]:
        """POSITION_SETPOINT signal dicts (physical, m at 1 um), three channels per group.

        Raises
        ------
        ValueError
            A position is not finite or outside the message's range (+-0.524 m).
        """
        n = len(metres)
        lo, hi = self.position_range
        out = []
        names = {s.name for s in self._position_sp.signals}
        for g in range((n + 2) // 3):
            sig = {"GROUP": g}
            for j in range(3):
                c = 3 * g + j
                name = f"POSITION_{c}"
                if name not in names:
                    if c < n:
                        raise ValueError(f"POSITION_SETPOINT carries channels 0..{c - 1}, got {n} positions")
                    continue
                x = float(metres[c]) if c < n else 0.0
                if not (lo <= x <= hi):
                    raise ValueError(f"position set-point {c} = {x!r} m is outside POSITION_SETPOINT's "
                                     f"range [{lo}, {hi}] m")
                sig[name] = round(x * 1e6) / 1e6
            out.append(sig)
        return out

    def decode_actuator(self, data: bytes):
        """Raw signals of a HIL_ACTUATOR payload, or None (never an exception) for a payload of
        the wrong length or a GROUP outside the table."""
        if self._actuator_decode is not None:  # compiled from the DBC: cantools' result
            return self._actuator_decode(data)
        data = bytes(data)
        if len(data) != self._actuator.length:
            return None
        try:
            return self._actuator.decode(data, decode_choices=False, scaling=False)
        except (DecodeError, ValueError, KeyError):
            return None

    @property
    def actuator_id(self) -> int:
        return self._actuator_id
