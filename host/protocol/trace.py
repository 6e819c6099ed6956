"""CAN traces: every frame a bus sends and receives, written by python-can's ``can.Logger``.

A run's trace is a file a CAN engineer opens with the usual tools: the format follows the
suffix -- ``.asc`` (Vector ASCII), ``.blf`` (Vector binary logging format) or ``.log``
(``candump -L``: ``cantools decode protocol/softloop.dbc < run.log`` decodes it line by line).
Frames the host sent are marked Tx (``is_rx`` False), frames it received Rx.

:func:`attach` taps one open python-can Bus: its ``send`` and ``recv`` (and, on the framed
serial link, the lockstep fast paths ``send_frame`` / ``send_frames`` / ``recv_frame``) record each frame after it
went out / came in, and its ``shutdown`` closes the file. A bus without a trace is not touched,
so the hot path costs nothing when tracing is off.

Cost: a recorded frame is a tuple appended to a list; the frames are handed to python-can's
writer right after the next frame the host sends (while the firmware works on it, off the
lockstep round trip) or when :attr:`CanTrace.PENDING_MAX` received frames wait, and
``shutdown`` writes the rest. A run stopped by an exception or Ctrl-C therefore leaves a whole,
readable trace once its ``finally`` shuts the bus down; a killed process loses the frames not yet
written (at most PENDING_MAX and the writer's file buffer).

Timestamps: with no clock, the wall clock (``time.time()``). With a clock (a callable giving
seconds, in lockstep the simulated time), the wall-clock time of the first frame plus the clock's
advance since then: the file carries the run's real date, and frames are spaced by simulated
time (1 ms per lockstep tick), whatever the host's speed.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import can

from host.errors import OutputError

#: trace formats by suffix (python-can's writers)
FORMATS = {".asc": "Vector ASC", ".blf": "Vector BLF", ".log": "candump -L (SocketCAN log)"}


def check_path(path: str | os.PathLike) -> Path:
    """``path`` as a Path if its suffix names a trace format; OutputError naming them if not."""
    p = Path(path)
    if p.suffix.lower() not in FORMATS:
        raise OutputError(f"CAN log {p}: the suffix picks the format, one of "
                          + ", ".join(f"{s} ({n})" for s, n in FORMATS.items()), path=p)
    return p


class CanTrace:
    """One trace file being written.

    Parameters
    ----------
    path : str or Path
        The file; its suffix picks the format (:data:`FORMATS`). Its folder is made if missing.
    clock : callable, optional
        Seconds (simulated time in lockstep); see the module's docstring. Default: wall clock.
    channel : str, optional
        The channel name written into a ``.log`` trace (default ``can0``); ``.asc`` and
        ``.blf`` traces use channel 1.

    Raises
    ------
    OutputError
        The suffix names no format, or the file cannot be created.
    """

    def __init__(self, path, clock=None, channel: str = "can0"):
        self.path = check_path(path)
        self.clock = clock
        #: frames recorded, sent by the host / received by it
        self.tx = 0
        self.rx = 0
        self._base: float | None = None
        kw = {"channel": channel} if self.path.suffix.lower() == ".log" else {}
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = can.Logger(str(self.path), **kw)
        except OSError as e:
            raise OutputError(f"cannot write the CAN log {self.path}: {e.strerror or e}", path=self.path) from None
        self._write = self._writer.on_message_received
        # frames recorded but not written yet, in order: (timestamp, id, payload, is_rx) or a
        # can.Message. They are written after the next frame the host sends -- while the
        # firmware works on it, off the lockstep round trip -- or once PENDING_MAX are waiting.
        self._pending: list = []
        # the one Message the id-and-payload frames are written through (the writers of
        # FORMATS format a message at once and keep nothing of it)
        self._msg = can.Message(is_extended_id=False, check=False)
        self.closed = False

    #: frames received that may wait for the next one sent before they are written
    PENDING_MAX = 256

    def now(self) -> float:
        """The timestamp a frame recorded now gets."""
        clock = self.clock
        if clock is None:
            return time.time()
        t = clock()
        if self._base is None:
            self._base = time.time() - t
        return self._base + t

    def sent(self, msg_id: int, data) -> None:
        """Record a standard-id data frame the host sent, given as id and payload."""
        self.tx += 1
        self._pending.append((self.now(), msg_id, bytes(data), False))
        self.flush()

    def received(self, msg_id: int, data) -> None:
        """Record a standard-id data frame the host received, given as id and payload."""
        self.rx += 1
        pending = self._pending
        pending.append((self.now(), msg_id, bytes(data), True))
        if len(pending) >= self.PENDING_MAX:
            self.flush()

    def message(self, msg: can.Message, is_rx: bool) -> None:
        """Record a python-can message as sent (``is_rx`` False) or received (True); the
        message itself is left as it is."""
        copy = can.Message(timestamp=self.now(), arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                           is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                           is_error_frame=msg.is_error_frame, is_fd=msg.is_fd, dlc=msg.dlc,
                           bitrate_switch=msg.bitrate_switch,
                           error_state_indicator=msg.error_state_indicator, is_rx=is_rx, check=False)
        pending = self._pending
        pending.append(copy)
        if is_rx:
            self.rx += 1
            if len(pending) >= self.PENDING_MAX:
                self.flush()
        else:
            self.tx += 1
            self.flush()

    def flush(self) -> None:
        """Hand every recorded frame to the writer (python-can's writers buffer the file)."""
        pending = self._pending
        if not pending or self.closed:
            return
        write, m = self._write, self._msg
        for item in pending:
            if type(item) is tuple:
                m.timestamp, m.arbitration_id, m.data, m.is_rx = item
                m.dlc = len(m.data)
                write(m)
            else:
                write(item)
        pending.clear()

    def close(self) -> None:
        """Write the rest and close the file (idempotent)."""
        if not self.closed:
            self.flush()
            self.closed = True
            self._writer.stop()


def attach(bus: can.BusABC, trace: CanTrace) -> can.BusABC:
    """Record every frame ``bus`` sends and receives in ``trace``; returns the same bus.

    The bus's ``send`` / ``recv`` (and ``send_frame`` / ``send_frames`` / ``recv_frame`` where it
    has them) are replaced on the instance by recording ones, its ``shutdown`` closes the trace after the bus,
    and ``bus.can_trace`` is the trace. A frame is recorded once it was sent (a send that raises
    put nothing on the wire) or once ``recv`` handed it over.
    """
    sent, received, message = trace.sent, trace.received, trace.message

    send = bus.send

    def traced_send(msg, timeout=None):
        send(msg, timeout)
        message(msg, False)

    recv = bus.recv

    def traced_recv(timeout=None):
        msg = recv(timeout)
        if msg is not None:
            message(msg, True)
        return msg

    bus.send = traced_send
    bus.recv = traced_recv
    if hasattr(bus, "send_frame"):
        send_frame = bus.send_frame

        def traced_send_frame(msg_id, data):
            send_frame(msg_id, data)
            sent(msg_id, data)

        bus.send_frame = traced_send_frame
    if hasattr(bus, "send_frames"):
        send_frames = bus.send_frames

        def traced_send_frames(frames):
            frames = list(frames)
            send_frames(frames)
            for msg_id, data in frames:
                sent(msg_id, data)

        bus.send_frames = traced_send_frames
    if hasattr(bus, "recv_frame"):
        recv_frame = bus.recv_frame

        def traced_recv_frame(timeout):
            got = recv_frame(timeout)
            if got is not None:
                received(got[0], got[1])
            return got

        bus.recv_frame = traced_recv_frame
    shutdown = bus.shutdown

    def traced_shutdown():
        try:
            shutdown()
        finally:
            trace.close()

    bus.shutdown = traced_shutdown
    bus.can_trace = trace
    return bus
