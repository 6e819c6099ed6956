"""The framed serial link as a python-can Bus: one message model, two transports.

Frames are COBS + CRC-16 (``protocol/SERIAL.md``, :mod:`host.protocol.framing`); the port is
opened and configured with pyserial (raw, no flow control). Every frame is sent as
``0x00 COBS(raw) 0x00``; malformed frames are counted in ``rejected`` (per reason) and dropped,
never delivered, and the noise among them in ``resync``.
"""

from __future__ import annotations

import collections
import errno
import os
import select
import socket
import time

import can
import serial

from host.errors import LinkError
from host.protocol.framing import FrameStream, encode_frame


#: the default spin on a Unix socket (fw_emu's lockstep link), seconds: about one read
SPIN_S_SOCKET = 5e-6
#: at most this many reads per spin, whatever the clock says
SPIN_READS_MAX = 256
#: how long to retry connecting to a Unix socket whose server is not listening yet, seconds
CONNECT_TIMEOUT_S = 5.0


class FramedSerialBus(can.BusABC):
    """python-can Bus over the SoftLoop serial framing.

    Parameters
    ----------
    channel : str
        Serial device path (a board's ``/dev/ttyACM0`` or fw_emu's pty), or ``unix:PATH`` for
        fw_emu's Unix-socket serial link.
    baudrate : int
        Line rate for a real UART; ignored by ptys and sockets.
    spin_s : float, optional
        Read without sleeping for at most this long (and :data:`SPIN_READS_MAX` reads) before
        sleeping in select: spin briefly, then block (default :data:`SPIN_S_SOCKET` on a Unix
        socket, 0 on a tty, whose kernel flush work dominates anyway). Kept short on purpose: on
        shared cores a reader that spins keeps the core the writer's wake-up was placed on, and
        a spinner that is preempted waits a scheduler slice (milliseconds) where a sleeper is
        woken at once.
    connect_timeout_s : float
        On a Unix socket, keep retrying a refused connection for this long before giving up
        (default :data:`CONNECT_TIMEOUT_S`): an emulator binds its socket file before it
        listens on it, so a client that connects in between is refused. A missing socket file
        fails at once.
    """

    def __init__(self, channel: str, baudrate: int = 1_000_000, spin_s: float | None = None,
                 connect_timeout_s: float = CONNECT_TIMEOUT_S, **kwargs):
        self._port = None
        self._sock = None
        if channel.startswith("unix:"):
            path = channel[len("unix:"):]
            self._sock = self._connect(path, connect_timeout_s)
            self._fd = self._sock.fileno()
            self.spin_s = SPIN_S_SOCKET if spin_s is None else spin_s
        else:
            if not os.path.exists(channel):
                raise LinkError(f"serial device {channel} does not exist")
            try:
                self._port = serial.Serial(channel, baudrate=baudrate, timeout=0, exclusive=False)
            except (serial.SerialException, OSError) as e:
                raise LinkError(f"cannot open serial device {channel}: {e}") from None
            self._fd = self._port.fileno()
            self.spin_s = 0.0 if spin_s is None else spin_s
        os.set_blocking(self._fd, False)
        self._stream = FrameStream()
        self._raw: collections.deque[tuple[int, bytes]] = collections.deque()
        self._seq = 0
        self.channel_info = f"SoftLoop framed serial on {channel}"
        self.sequence_gaps = 0
        self._last_rx_seq: int | None = None
        super().__init__(channel=channel, **kwargs)

    @staticmethod
    def _connect(path: str, timeout_s: float) -> socket.socket:
        """Connect to a Unix stream socket, retrying "connection refused" until timeout_s."""
        deadline = time.monotonic() + timeout_s
        while True:
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                sock.connect(path)
                return sock
            except OSError as e:
                sock.close()
                retry = e.errno == errno.ECONNREFUSED
                if not retry or time.monotonic() >= deadline:
                    waited = f" (retried for {timeout_s:g} s)" if retry and timeout_s > 0 else ""
                    raise LinkError(f"cannot connect to serial socket {path}: {e.strerror}{waited}") from None
            time.sleep(0.01)

    @property
    def rejected(self) -> dict[str, int]:
        """Malformed frames dropped so far, by reason."""
        return self._stream.rejected

    @property
    def resync(self) -> int:
        """Times the receiver discarded bytes that were not a frame to find the next boundary."""
        return self._stream.resync

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.send_raw(encode_frame(msg.arbitration_id, bytes(msg.data), self._seq))
        self._seq = (self._seq + 1) & 0xFF

    def send_raw(self, data: bytes) -> None:
        """Write bytes as they are (tests use it to inject corrupted frames)."""
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._fd, view)
            except BlockingIOError:
                select.select([], [self._fd], [], 0.1)
                continue
            except OSError as e:
                raise LinkError(f"serial write failed: {e}") from None
            view = view[n:]

    def _read_available(self, timeout: float | None) -> None:
        fd = self._fd
        data = b""
        try:
            if self.spin_s > 0.0:
                clock = time.perf_counter
                end = clock() + (self.spin_s if timeout is None else min(self.spin_s, timeout))
                for _ in range(SPIN_READS_MAX):
                    try:
                        data = os.read(fd, 65536)
                        break
                    except BlockingIOError:
                        if clock() >= end:
                            break
            if not data:
                r, _, _ = select.select([fd], [], [], timeout)
                if not r:
                    return
                data = os.read(fd, 65536)
        except BlockingIOError:
            return
        except OSError as e:
            raise LinkError(f"serial read failed: {e}") from None
        if not data:
            raise LinkError("the serial link was closed by the other end")
        raw = self._raw
        for seq, msg_id, payload in self._stream.feed(data):
            if self._last_rx_seq is not None and seq != (self._last_rx_seq + 1) & 0xFF:
                self.sequence_gaps += 1
            self._last_rx_seq = seq
            raw.append((msg_id, payload))

    def recv_frame(self, timeout: float | None):
        """Fast path for the lockstep loop: ``(id, payload)`` or None, no Message object."""
        raw = self._raw
        if not raw:
            self._read_available(timeout)
            if not raw:
                return None
        return raw.popleft()

    def send_frame(self, msg_id: int, data: bytes) -> None:
        """Fast path for the lockstep loop: send one message given as id and payload."""
        self.send_raw(encode_frame(msg_id, data, self._seq))
        self._seq = (self._seq + 1) & 0xFF

    def send_frames(self, frames) -> None:
        """Fast path for the lockstep loop: several messages, given as ``(id, payload)``, in one
        write (one wake-up of the reader per tick); the bytes of :meth:`send_frame` each."""
        seq = self._seq
        wire = []
        for msg_id, data in frames:
            wire.append(encode_frame(msg_id, data, seq))
            seq = (seq + 1) & 0xFF
        self.send_raw(b"".join(wire))
        self._seq = seq

    def _recv_internal(self, timeout: float | None):
        raw = self._raw
        deadline = None if timeout is None else time.monotonic() + timeout
        while not raw:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            self._read_available(remaining)
            if not raw and deadline is not None and time.monotonic() >= deadline:
                return None, False
        msg_id, payload = raw.popleft()
        return can.Message(arbitration_id=msg_id, data=payload, is_extended_id=False, check=False), False

    def shutdown(self) -> None:
        super().shutdown()
        try:
            if self._port is not None:
                self._port.close()
            if self._sock is not None:
                self._sock.close()
        except Exception:  # noqa: BLE001 - closing a vanished pty
            pass
