"""Scheduled actions of a run (fault injection, mode changes): a small typed schedule.

``RunConfig.events`` is a list of ``(t_s, action)``; an action is one of the classes here or,
at the edge (the CLI, older callers), its text: ``"heartbeat_off"``, ``"heartbeat_on"``,
``"mode:idle|vent|pressure|clear|..."``, ``"corrupt"``. :func:`parse_event` turns the text into
the class once, before the run; the loop only calls :meth:`Event.apply`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from host.errors import SoftLoopError
from host.protocol.codec import Codec

__all__ = ["Event", "HeartbeatOff", "HeartbeatOn", "SetMode", "CorruptFrame", "parse_event", "EventSchedule",
           "corrupt_frame"]


class Event:
    """One action on a running :class:`~host.loop.session.Session`."""

    def apply(self, session) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


@dataclass(frozen=True)
class HeartbeatOff(Event):
    """The host stops sending HOST_HEARTBEAT (the firmware's heartbeat timeout then vents)."""

    def apply(self, session) -> None:
        session.heartbeat_on = False


@dataclass(frozen=True)
class HeartbeatOn(Event):
    """The host sends HOST_HEARTBEAT again."""

    def apply(self, session) -> None:
        session.heartbeat_on = True


@dataclass(frozen=True)
class SetMode(Event):
    """MODE_CMD ``mode`` (idle, vent, pressure, clear, ...)."""

    mode: str

    def apply(self, session) -> None:
        session.fw.set_mode(self.mode)


@dataclass(frozen=True)
class CorruptFrame(Event):
    """One corrupted MODE_CMD VENT frame on the link: the firmware must count and ignore it."""

    def apply(self, session) -> None:
        corrupt_frame(session.bus, session.fw.codec, session.transport)


def parse_event(action) -> Event:
    """An :class:`Event` from itself or from its text (see the module's text)."""
    if isinstance(action, Event):
        return action
    if not isinstance(action, str):
        raise SoftLoopError(f"unknown run event {action!r}")
    if action == "heartbeat_off":
        return HeartbeatOff()
    if action == "heartbeat_on":
        return HeartbeatOn()
    if action == "corrupt":
        return CorruptFrame()
    if action.startswith("mode:"):
        from host.target.firmware import MODES

        mode = action[5:]
        if mode not in MODES:
            raise SoftLoopError(f"unknown mode in run event {action!r}: use one of {sorted(MODES)}")
        return SetMode(mode)
    raise SoftLoopError(f"unknown run event {action!r}")


class EventSchedule:
    """``(t_s, action)`` pairs as tick-indexed events, in time order (ties keep their order)."""

    def __init__(self, events, dt: float):
        items = []
        for ev in events:
            try:
                t, action = ev
            except (TypeError, ValueError):
                raise SoftLoopError(f"a run event is (t_s, action), got {ev!r}") from None
            if not (isinstance(t, (int, float)) and math.isfinite(t)):
                raise SoftLoopError(f"run event {action!r}: time {t!r} is not a number of seconds")
            items.append((int(round(t / dt)), parse_event(action)))
        items.sort(key=lambda e: e[0])
        self._items = items
        self._i = 0
        #: the tick of the next event (inf: none left)
        self.next_tick = items[0][0] if items else math.inf

    def run_due(self, k: int, session) -> None:
        """Apply every event due at or before tick ``k``."""
        items = self._items
        while self._i < len(items) and items[self._i][0] <= k:
            items[self._i][1].apply(session)
            self._i += 1
        self.next_tick = items[self._i][0] if self._i < len(items) else math.inf


def corrupt_frame(bus, codec: Codec, transport: str) -> None:
    """Put one corrupted MODE_CMD VENT frame on the link (it must be counted and ignored)."""
    msg = codec.encode("MODE_CMD", MODE=1)
    if transport in ("serial", "serial-socket"):
        from host.protocol.framing import cobs_encode, crc16_ccitt_false

        raw = bytes([1, 0xEE, msg.arbitration_id >> 8, msg.arbitration_id & 0xFF, len(msg.data)]) + bytes(msg.data)
        crc = crc16_ccitt_false(raw) ^ 0x5A5A  # wrong CRC
        bus.send_raw(cobs_encode(raw + bytes([crc >> 8, crc & 0xFF])) + b"\x00")
    elif transport == "slcan":
        # a frame line with a non-hex data byte: malformed, counted by the firmware
        bus.serialPortOrig.write(b"t0201Z1\r")
        bus.serialPortOrig.flush()
    else:
        raise SoftLoopError(f"cannot inject a corrupted frame on a {transport} link")
