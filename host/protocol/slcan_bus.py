"""python-can's slcan Bus with a buffered, noise-proof reader.

The stock :class:`can.interfaces.slcan.slcanBus` reads the port one byte per call, which
costs more than the whole firmware tick in a 1 kHz lockstep loop, and parses every line that
starts with a frame letter with ``int(...)``: one line of line noise raises ``ValueError`` out
of ``recv``. This subclass keeps python-can's commands and sending, and

- reads every byte the port has in one call and splits it on the slcan terminators
  (``\\r`` OK / ``\\a`` error, and ``\\n``);
- passes on only well-formed lines: a standard frame ``tIIIL`` + 2L hex digits, or an
  adapter answer (``Vhhss``, ``vxxxx``, ``Nxxxx``, ``Fxx``, a bare ``\\r`` / ``\\a``). Empty
  lines (the leading CR of every line) are skipped silently; any other line is noise, dropped
  and counted in :attr:`resync` (as is a line longer than :data:`LINE_MAX`, dropped unread);
- writes a CR before every line it sends (``\\rt01112B\\r``), so whatever noise the adapter
  holds ends before the line starts (protocol/SERIAL.md section 2).
"""

from __future__ import annotations

import os
import re
import select
import time

from can.interfaces.slcan import slcanBus

#: Longest line kept (a standard frame is 21 characters); a longer run is noise.
LINE_MAX = 64
_FRAME = re.compile(rb"t[0-7][0-9A-Fa-f]{2}([0-8])((?:[0-9A-Fa-f]{2})*)")
_ANSWER = re.compile(rb"V[0-9]{4}|v[0-9A-Za-z]{4}|N[0-9A-Za-z]{4}|F[0-9A-Fa-f]{2}")


class BufferedSlcanBus(slcanBus):
    """slcan over a serial device (or fw_emu's pty), reading in blocks."""

    def __init__(self, channel: str, **kwargs):
        kwargs.setdefault("sleep_after_open", 0.0)
        self._pending: list[str] = []
        #: lines discarded as noise (not a frame, not an answer, or over-long)
        self.resync = 0
        self._overlong = False
        super().__init__(channel, **kwargs)
        self._fd = self.serialPortOrig.fileno()

    def _write(self, string: str) -> None:
        # a CR before the line: it ends any noise the adapter holds; an empty line is ignored
        super()._write("\r" + string)

    def reopen(self) -> None:
        """Send ``O`` again (idempotent): after noise the adapter may have seen a stray command."""
        self.open()

    def _read(self, timeout):
        if self._pending:
            return self._pending.pop(0)
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            r, _, _ = select.select([self._fd], [], [], remaining)
            if r:
                try:
                    chunk = os.read(self._fd, 65536)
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
        n = len(buf)
        i = 0
        while i < n:
            b = buf[i]
            if b == 13 or b == 7 or b == 10:  # '\r' OK / '\a' error / '\n' end a line
                self._line(bytes(buf[start:i]), b)
                start = i + 1
            i += 1
        del buf[:start]
        if len(buf) > LINE_MAX:  # a run with no terminator: noise; drop it, count it once
            if not self._overlong:
                self.resync += 1
            self._overlong = True
            buf.clear()

    def _line(self, line: bytes, end: int) -> None:
        if self._overlong:  # the end of a dropped over-long run
            self._overlong = False
            return
        if not line:
            if end == 7:
                self._pending.append("\a")  # an error answer
            return  # an empty line (a leading CR, an OK answer): nothing to pass on
        m = _FRAME.fullmatch(line)
        if m is not None and len(m.group(2)) == 2 * int(m.group(1)):
            self._pending.append(line.decode("ascii") + "\r")
        elif _ANSWER.fullmatch(line):
            self._pending.append(line.decode("ascii") + "\r")
        else:
            self.resync += 1
