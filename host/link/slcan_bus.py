"""python-can's slcan Bus with a buffered reader.

The stock :class:`can.interfaces.slcan.slcanBus` reads the port one byte per call, which
costs more than the whole firmware tick in a 1 kHz lockstep loop. This subclass keeps its
protocol handling (commands, parsing, sending) and only replaces ``_read`` with one that takes
every byte the port has in one call and splits it on the slcan terminators.
"""

from __future__ import annotations

import os
import select
import time

from can.interfaces.slcan import slcanBus


class BufferedSlcanBus(slcanBus):
    """slcan over a serial device (or fw_emu's pty), reading in blocks."""

    def __init__(self, channel: str, **kwargs):
        kwargs.setdefault("sleep_after_open", 0.0)
        self._pending: list[str] = []
        super().__init__(channel, **kwargs)
        self._fd = self.serialPortOrig.fileno()

    def _read(self, timeout):
        if self._pending:
            return self._pending.pop(0)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            r, _, _ = select.select([self.serialPortOrig.fileno()], [], [], remaining)
            if r:
                try:
                    chunk = os.read(self.serialPortOrig.fileno(), 65536)
                except BlockingIOError:
                    chunk = b""
                if chunk:
                    self._buffer.extend(chunk)
                    self._split()
                    if self._pending:
                        return self._pending.pop(0)
            if deadline is not None and time.monotonic() >= deadline:
                return None

    def _split(self) -> None:
        buf = self._buffer
        start = 0
        for i, b in enumerate(buf):
            if b == 13 or b == 7:  # '\r' OK / '\a' error end a reply or a frame
                self._pending.append(buf[start : i + 1].decode("ascii", "replace"))
                start = i + 1
        del buf[:start]
