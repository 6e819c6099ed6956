"""The live runtime's watch on the board: late or missing telemetry, and a silent board.

On a wall clock (:class:`~host.loop.clock.WallClock`) the board runs by itself and the host only
hears it. :class:`TelemetryWatch` wraps the firmware link's receive path and stamps every frame
with the wall time it was handled:

- per watched message kind (PRESSURE_TELEMETRY or MOTOR_TELEMETRY at 100 Hz, FW_HEARTBEAT at
  10 Hz, SOLVER_STATUS once per model step while the firmware is PREDICTIVE), an arrival more
  than 1.5 periods after the one before is *late*, and the periods it skipped are *missing*
  (counted, reported in the run's metrics);
- a board from which no frame at all arrived for longer than ``silent_s`` is *silent*:
  :meth:`check` raises :class:`~host.errors.BoardSilent` (the session then vents).

Only the first group of a multi-frame kind is timed (the others follow it in the same tick).
"""

from __future__ import annotations

import time

from host.errors import BoardSilent

__all__ = ["TelemetryWatch", "LATE_FACTOR"]

#: an arrival this many periods after the previous one is late
LATE_FACTOR = 1.5


class TelemetryWatch:
    """Arrival times of the board's frames (see the module's text).

    Parameters
    ----------
    fw : the :class:`~host.target.firmware.FirmwareLink` (its ``handle_raw`` is wrapped)
    motor : the robot has motors (MOTOR_TELEMETRY instead of PRESSURE_TELEMETRY)
    silent_s : a board silent this long stops the run
    link : the link's name, for the error message
    now : the wall clock (default ``time.monotonic``)
    """

    def __init__(self, fw, motor: bool, silent_s: float, link: str = "the link", now=time.monotonic):
        self.fw = fw
        self.silent_s = float(silent_s)
        self.link = link
        self.now = now
        ids = fw.codec.id
        tel = "MOTOR_TELEMETRY" if motor else "PRESSURE_TELEMETRY"
        #: watched kinds: name -> period (s); SOLVER_STATUS is added by :meth:`expect`
        self.periods = {tel: 0.01, "FW_HEARTBEAT": 0.1}
        self._ids = {ids[k]: k for k in self.periods if k in ids}
        self._solver_id = ids.get("SOLVER_STATUS")
        self.late = {k: 0 for k in self.periods}
        self.missing = {k: 0 for k in self.periods}
        self.received = {k: 0 for k in self.periods}
        self.max_gap_s = {k: 0.0 for k in self.periods}
        self._last: dict = {}
        self.last_frame = None   # wall time of the last frame handled
        self.max_silence_s = 0.0
        self.started = None
        inner = fw.handle_raw
        ids_watched, group0 = self._ids, self._group0

        def handle_raw(msg_id, data):
            t = self.now()
            if self.last_frame is not None and t - self.last_frame > self.max_silence_s:
                self.max_silence_s = t - self.last_frame
            self.last_frame = t
            kind = ids_watched.get(msg_id)
            if kind is not None and group0(kind, data):
                self._arrived(kind, t)
            inner(msg_id, data)

        fw.handle_raw = handle_raw

    @staticmethod
    def _group0(kind: str, data: bytes) -> bool:
        if kind in ("PRESSURE_TELEMETRY", "MOTOR_TELEMETRY"):
            # GROUP: PRESSURE_TELEMETRY's first byte (0|8), MOTOR_TELEMETRY's low nibble (0|4)
            return len(data) > 0 and (data[0] if kind == "PRESSURE_TELEMETRY" else data[0] & 0x0F) == 0
        return True

    def expect(self, kind: str, period_s: float) -> None:
        """Watch ``kind`` too (SOLVER_STATUS at the model's sample time while PREDICTIVE)."""
        self.periods[kind] = float(period_s)
        for d in (self.late, self.missing, self.received):
            d.setdefault(kind, 0)
        self.max_gap_s.setdefault(kind, 0.0)
        if kind == "SOLVER_STATUS" and self._solver_id is not None:
            self._ids[self._solver_id] = kind

    def _arrived(self, kind: str, t: float) -> None:
        if kind == "SOLVER_STATUS" and self.fw.tm.state != "PREDICTIVE":
            self._last.pop(kind, None)  # not predicting: no steps expected
            return
        self.received[kind] += 1
        prev = self._last.get(kind)
        self._last[kind] = t
        if prev is None:
            return
        gap = t - prev
        period = self.periods[kind]
        if gap > self.max_gap_s[kind]:
            self.max_gap_s[kind] = gap
        if gap > LATE_FACTOR * period:
            self.late[kind] += 1
            self.missing[kind] += max(0, int(round(gap / period)) - 1)

    def start(self) -> None:
        """The run starts now: silence is counted from here (the parameter upload is over)."""
        self.started = self.now()
        if self.last_frame is None:
            self.last_frame = self.started

    def check(self) -> None:
        """Raise :class:`~host.errors.BoardSilent` if nothing came for longer than ``silent_s``."""
        t = self.now()
        last = self.last_frame if self.last_frame is not None else self.started
        if last is not None and t - last > self.silent_s:
            raise BoardSilent(f"the board on {self.link} sent nothing for {t - last:.2f} s (limit {self.silent_s:g} s): "
                              "the run was stopped and a vent sent; check the board's power and cable")

    def report(self) -> dict:
        return {"silent_limit_s": self.silent_s, "max_silence_s": self.max_silence_s,
                "late": dict(self.late), "missing": dict(self.missing), "received": dict(self.received),
                "max_gap_s": dict(self.max_gap_s), "periods_s": dict(self.periods)}
