"""Encode and decode SoftLoop messages through cantools and the DBC.

Every message is described once, in ``protocol/softloop.dbc``; this module only binds names to
the cantools database and offers python-can :class:`can.Message` objects.
"""

from __future__ import annotations

import can

from host.link.dbc import load_db


class Codec:
    """cantools-backed codec for the SoftLoop DBC.

    Parameters
    ----------
    db : cantools Database, optional
        Defaults to :func:`host.link.dbc.load_db`.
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

    def message(self, name: str):
        """The cantools message object of ``name``."""
        return self._by_name[name]

    def encode(self, name: str, **signals) -> can.Message:
        """Encode physical signal values (strict: out-of-range values raise)."""
        m = self._by_name[name]
        data = m.encode(signals, strict=True)
        return can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=False)

    def decode(self, msg: can.Message):
        """Return ``(name, signals)`` or ``None`` for an id the DBC does not know."""
        m = self._by_id.get(msg.arbitration_id)
        if m is None or msg.is_extended_id:
            return None
        return m.name, m.decode(bytes(msg.data), decode_choices=False)

    def decode_raw(self, msg_id: int, data: bytes):
        """Like :meth:`decode`, for an id and a payload."""
        m = self._by_id.get(msg_id)
        if m is None:
            return None
        return m.name, m.decode(bytes(data), decode_choices=False)

    # --- HIL hot path: raw integer signals (scale 1), values clipped by the simulator ---

    def hil_sensor_payloads(self, tick: int, counts) -> list[bytes]:
        """HIL_SENSOR payloads for one tick: three ADC readings per group, LAST on the final one."""
        n = len(counts)
        groups = (n + 2) // 3
        out = []
        encode = self._sensor.encode
        for g in range(groups):
            sig = {"TICK": tick & 0xFFFF, "GROUP": g, "LAST": int(g == groups - 1)}
            for j in range(3):
                c = 3 * g + j
                sig[f"ADC_{c}"] = int(counts[c]) if c < n else 0
            out.append(encode(sig, scaling=False, strict=False))
        return out

    def hil_sensor_frames(self, tick: int, counts) -> list[can.Message]:
        """The HIL_SENSOR frames of :meth:`hil_sensor_payloads` as python-can messages."""
        fid = self._sensor.frame_id
        return [can.Message(arbitration_id=fid, data=d, is_extended_id=False)
                for d in self.hil_sensor_payloads(tick, counts)]

    @property
    def sensor_id(self) -> int:
        return self._sensor.frame_id

    def decode_actuator(self, data: bytes) -> dict:
        """Raw signals of a HIL_ACTUATOR payload."""
        return self._actuator.decode(bytes(data), decode_choices=False, scaling=False)

    @property
    def actuator_id(self) -> int:
        return self._actuator_id
