"""The framed serial link as a python-can Bus: one message model, two transports.

Frames are COBS + CRC-16 (``protocol/SERIAL.md``, :mod:`host.link.framing`); the port is
opened and configured with pyserial (raw, no flow control). Malformed frames are counted in
``rejected`` (per reason) and dropped, never delivered.
"""

from __future__ import annotations

import collections
import os
import select
import time

import can
import serial

from host.errors import LinkError
from host.link.framing import FrameStream, encode_frame


class FramedSerialBus(can.BusABC):
    """python-can Bus over the SoftLoop serial framing.

    Parameters
    ----------
    channel : str
        Serial device path (a board's ``/dev/ttyACM0`` or fw_emu's pty).
    baudrate : int
        Line rate for a real UART; ignored by ptys.
    """

    def __init__(self, channel: str, baudrate: int = 1_000_000, **kwargs):
        if not os.path.exists(channel):
            raise LinkError(f"serial device {channel} does not exist")
        try:
            self._port = serial.Serial(channel, baudrate=baudrate, timeout=0, exclusive=False)
        except (serial.SerialException, OSError) as e:
            raise LinkError(f"cannot open serial device {channel}: {e}") from None
        self._fd = self._port.fileno()
        os.set_blocking(self._fd, False)
        self._stream = FrameStream()
        self._rx: collections.deque[can.Message] = collections.deque()
        self._seq = 0
        self.channel_info = f"SoftLoop framed serial on {channel}"
        self.sequence_gaps = 0
        self._last_rx_seq: int | None = None
        super().__init__(channel=channel, **kwargs)

    @property
    def rejected(self) -> dict[str, int]:
        """Malformed frames dropped so far, by reason."""
        return self._stream.rejected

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
        try:
            r, _, _ = select.select([self._fd], [], [], timeout)
            if not r:
                return
            data = os.read(self._fd, 65536)
        except BlockingIOError:
            return
        except OSError as e:
            raise LinkError(f"serial read failed: {e}") from None
        for seq, msg_id, payload in self._stream.feed(data):
            if self._last_rx_seq is not None and seq != (self._last_rx_seq + 1) & 0xFF:
                self.sequence_gaps += 1
            self._last_rx_seq = seq
            self._rx.append(can.Message(arbitration_id=msg_id, data=payload, is_extended_id=False,
                                        check=False))

    def _recv_internal(self, timeout: float | None):
        if self._rx:
            return self._rx.popleft(), False
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            self._read_available(remaining)
            if self._rx:
                return self._rx.popleft(), False
            if deadline is not None and time.monotonic() >= deadline:
                return None, False

    def shutdown(self) -> None:
        super().shutdown()
        try:
            self._port.close()
        except Exception:  # noqa: BLE001 - closing a vanished pty
            pass
