"""Serial framing of SoftLoop messages (protocol/SERIAL.md): COBS + CRC-16/CCITT-FALSE.

A frame carries one CAN-style message (11-bit id, 0..8 payload bytes)::

    raw  = [version, seq, id_hi, id_lo, length, payload(length), crc_hi, crc_lo]
    crc  = CRC-16/CCITT-FALSE over version..payload, big-endian
    wire = b"\\x00" + COBS(raw) + b"\\x00"

The leading delimiter ends whatever the receiver holds (noise, a frame cut short) before the
frame starts, so garbage on the line costs only itself, never the next frame.

:func:`decode_frame` rejects a block (a frame without its delimiter) with a
:class:`FrameError` whose ``reason`` is the first failing check, in this order (the firmware's
``sl_frame_decode`` uses the same order):

1. ``cobs_error``  -- a 0x00 inside the block, or a code byte that runs past its end
2. ``truncated`` / ``oversized`` -- raw length checks: raw shorter than header + CRC (7) is
   ``truncated``; raw longer than 15 or length byte > 8 is ``oversized``; raw length !=
   7 + length byte is ``truncated`` if short, ``oversized`` if long
3. ``bad_crc``
4. ``bad_version``
5. ``unknown_id``  -- id not in the DBC
6. ``bad_length``  -- length differs from the DBC's length for that id

:class:`FrameStream` splits a byte stream on 0x00 (one ``bytes.split`` per call, no per-byte
Python loop). Empty frames are skipped silently; a block longer than :data:`BLOCK_MAX` is
rejected ``oversized`` without decoding, exactly as the firmware's fixed-size stream buffer does.
A rejection for one of :data:`RESYNC_REASONS` (the bytes were not a frame) is also counted as a
resynchronisation (``FrameStream.resync``; the firmware's LINK_STATUS.RESYNC).
"""

from __future__ import annotations

from binascii import crc_hqx
from typing import Mapping

from .dbc import message_lengths

#: Frame format version (first raw byte).
FRAME_VERSION = 1
#: Largest payload (classic CAN).
MAX_PAYLOAD = 8
#: version, seq, id_hi, id_lo, length.
HEADER_LEN = 5
#: CRC bytes at the end of the raw frame.
CRC_LEN = 2
#: Smallest raw frame (empty payload).
RAW_MIN = HEADER_LEN + CRC_LEN  # 7
#: Largest raw frame.
RAW_MAX = HEADER_LEN + MAX_PAYLOAD + CRC_LEN  # 15
#: Largest COBS block of a valid frame (without delimiter): RAW_MAX + RAW_MAX // 254 + 1.
BLOCK_MAX = RAW_MAX + RAW_MAX // 254 + 1  # 16
#: Largest wire form: leading 0x00, the block, trailing 0x00.
WIRE_MAX = BLOCK_MAX + 2  # 18
#: Largest 11-bit standard id.
ID_MAX = 0x7FF

#: Every rejection reason, in the order the checks run.
REASONS = (
    "cobs_error",
    "truncated",
    "oversized",
    "bad_crc",
    "bad_version",
    "unknown_id",
    "bad_length",
)
#: Rejections that mean the bytes were not a frame (noise, a frame cut short, an over-long run):
#: the receiver discarded them to find the next frame boundary (a resynchronisation). The other
#: reasons are well-formed frames it refuses.
RESYNC_REASONS = ("cobs_error", "truncated", "oversized", "bad_crc")


class FrameError(ValueError):
    """A frame was rejected (or could not be encoded); ``reason`` is one of :data:`REASONS`."""

    def __init__(self, reason: str, message: str):
        super().__init__(f"{reason}: {message}")
        self.reason = reason


# --------------------------------------------------------------------------------------------
# COBS
# --------------------------------------------------------------------------------------------


#: one-byte bytes objects, by value (the COBS code bytes)
_BYTE = tuple(bytes((i,)) for i in range(256))


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (Cheshire & Baker); the result holds no 0x00 and no delimiter.

    A final run of 254 non-zero bytes ends with its 0xFF block (no trailing 0x01), as in the
    reference encoder.
    """
    data = bytes(data)
    if len(data) < 254:  # every frame: no run reaches a full block, each segment is code + bytes
        return b"".join([_BYTE[len(seg) + 1] + seg for seg in data.split(b"\x00")])
    out = bytearray()
    segments = data.split(b"\x00")
    last = len(segments) - 1
    for k, seg in enumerate(segments):
        n = len(seg)
        i = 0
        while n - i >= 254:
            out.append(0xFF)
            out += seg[i : i + 254]
            i += 254
        if i == n and n > 0 and k == last:
            break  # the last segment ended on a full block: no implied zero, no empty block
        out.append(n - i + 1)
        out += seg[i:]
    return bytes(out)


def cobs_decode(block: bytes) -> bytes:
    """Decode one COBS block given without its delimiter.

    Raises
    ------
    FrameError
        ``cobs_error`` if the block holds a 0x00 or a code byte runs past its end.
    """
    if b"\x00" in block:
        raise FrameError("cobs_error", "0x00 inside a COBS block")
    n = len(block)
    # Runs joined by the implied zeros: a zero follows every run but the last, except after a
    # full 0xFF run, whose successor continues it (rare: frames are shorter than 254 bytes).
    parts = []
    joined = False  # the previous run was a full 0xFF run: no zero between it and this one
    i = 0
    while i < n:
        code = block[i]
        end = i + code
        if end > n:
            raise FrameError(
                "cobs_error", f"COBS code byte 0x{code:02x} at offset {i} runs past the end ({n} bytes)"
            )
        if joined:
            parts[-1] += block[i + 1 : end]
        else:
            parts.append(block[i + 1 : end])
        joined = code == 0xFF
        i = end
    return b"\x00".join(parts)


# --------------------------------------------------------------------------------------------
# CRC
# --------------------------------------------------------------------------------------------


def crc16_ccitt_false(data: bytes) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, not reflected, xorout 0.

    ``crc16_ccitt_false(b"123456789") == 0x29B1``. (binascii's CRC-CCITT with init 0xFFFF.)
    """
    return crc_hqx(data, 0xFFFF)


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------

_LENGTHS: dict[int, int] | None = None


def _dbc_lengths() -> dict[int, int]:
    global _LENGTHS
    if _LENGTHS is None:
        _LENGTHS = message_lengths()
    return _LENGTHS


def encode_frame(msg_id: int, data: bytes, seq: int) -> bytes:
    """Encode one message as a wire frame: ``0x00 + COBS(raw) + 0x00`` (both delimiters).

    Parameters
    ----------
    msg_id : int
        11-bit standard CAN id (0..0x7FF). Not checked against the DBC (the receiver does).
    data : bytes
        Payload, 0..8 bytes.
    seq : int
        Sender's sequence number, 0..255.

    Raises
    ------
    FrameError
        ``oversized`` for a payload longer than 8 bytes.
    ValueError
        For an id outside 0..0x7FF or a sequence number outside 0..255.
    """
    if not 0 <= msg_id <= ID_MAX:
        raise ValueError(f"message id {msg_id!r} is not an 11-bit standard id (0..0x7FF)")
    if not 0 <= seq <= 0xFF:
        raise ValueError(f"sequence number {seq!r} is outside 0..255")
    n = len(data)
    if n > MAX_PAYLOAD:
        raise FrameError("oversized", f"payload of {n} bytes; a frame carries at most {MAX_PAYLOAD}")
    body = bytes((FRAME_VERSION, seq, msg_id >> 8, msg_id & 0xFF, n)) + bytes(data)
    crc = crc_hqx(body, 0xFFFF)
    return b"\x00" + cobs_encode(body + bytes((crc >> 8, crc & 0xFF))) + b"\x00"


def decode_frame(block: bytes, lengths: Mapping[int, int] | None = None) -> tuple[int, int, bytes]:
    """Decode one frame given without its 0x00 delimiter.

    Parameters
    ----------
    block : bytes
        The COBS-encoded frame.
    lengths : mapping, optional
        ``{id: length}`` of the known messages; default the DBC's
        (:func:`host.protocol.dbc.message_lengths`).

    Returns
    -------
    (seq, msg_id, data) : (int, int, bytes)

    Raises
    ------
    FrameError
        With ``reason`` the first failing check, in the order of :data:`REASONS`.
    """
    raw = cobs_decode(block)
    n = len(raw)
    if n < RAW_MIN:
        raise FrameError("truncated", f"raw frame of {n} bytes is shorter than header + CRC ({RAW_MIN})")
    if n > RAW_MAX:
        raise FrameError("oversized", f"raw frame of {n} bytes is longer than {RAW_MAX}")
    length = raw[4]
    if length > MAX_PAYLOAD:
        raise FrameError("oversized", f"length byte {length} > {MAX_PAYLOAD}")
    if n != RAW_MIN + length:
        if n < RAW_MIN + length:
            raise FrameError("truncated", f"raw frame of {n} bytes, length byte {length} needs {RAW_MIN + length}")
        raise FrameError("oversized", f"raw frame of {n} bytes, length byte {length} needs {RAW_MIN + length}")
    crc = crc_hqx(raw[:-2], 0xFFFF)
    if crc != (raw[-2] << 8) | raw[-1]:
        raise FrameError("bad_crc", f"CRC 0x{(raw[-2] << 8) | raw[-1]:04x} on the wire, 0x{crc:04x} computed")
    if raw[0] != FRAME_VERSION:
        raise FrameError("bad_version", f"frame version {raw[0]}, this link speaks {FRAME_VERSION}")
    msg_id = (raw[2] << 8) | raw[3]
    known = _dbc_lengths() if lengths is None else lengths
    want = known.get(msg_id)
    if want is None:
        raise FrameError("unknown_id", f"id 0x{msg_id:03x} is not in the DBC")
    if length != want:
        raise FrameError("bad_length", f"id 0x{msg_id:03x} carries {length} bytes, the DBC says {want}")
    return raw[1], msg_id, raw[5 : 5 + length]


class FrameStream:
    """Incremental decoder for a 0x00-delimited frame stream.

    ``feed(data)`` returns the frames completed by ``data`` as ``(seq, msg_id, payload)``.
    Rejected frames are counted in ``rejected`` (a dict with every reason of :data:`REASONS`
    as a key) and dropped; the stream resynchronises at the next delimiter. Empty frames (two
    delimiters in a row) are skipped. A frame that grows past :data:`BLOCK_MAX` bytes before its
    delimiter is rejected ``oversized`` at its delimiter, and its bytes are not kept. ``resync``
    counts the rejections for one of :data:`RESYNC_REASONS`. ``feed`` never raises on any bytes.

    Parameters
    ----------
    lengths : mapping, optional
        ``{id: length}`` of the known messages; default the DBC's.
    """

    def __init__(self, lengths: Mapping[int, int] | None = None):
        self._lengths = dict(_dbc_lengths() if lengths is None else lengths)
        self._buf = b""
        self._overflow = False
        self.accepted = 0
        self.rejected: dict[str, int] = {r: 0 for r in REASONS}

    @property
    def resync(self) -> int:
        """Times the stream discarded bytes that were not a frame to find the next boundary."""
        return sum(self.rejected[r] for r in RESYNC_REASONS)

    def reset(self) -> None:
        """Drop any partial frame (counters are kept)."""
        self._buf = b""
        self._overflow = False

    def feed(self, data: bytes) -> list[tuple[int, int, bytes]]:
        """Consume ``data``; return the frames it completes, in order."""
        if b"\x00" not in data:
            if not self._overflow:
                buf = self._buf + data
                if len(buf) > BLOCK_MAX:
                    self._overflow = True
                    buf = b""
                self._buf = buf
            return []
        parts = (self._buf + data).split(b"\x00")
        tail = parts.pop()
        out: list[tuple[int, int, bytes]] = []
        rejected = self.rejected
        lengths = self._lengths
        if self._overflow:
            # the first part closes the frame that overflowed (its start was already dropped)
            parts[0] = b""
            rejected["oversized"] += 1
            self._overflow = False
        for block in parts:
            if not block:
                continue
            if len(block) > BLOCK_MAX:
                rejected["oversized"] += 1
                continue
            try:
                out.append(decode_frame(block, lengths))
            except FrameError as e:
                rejected[e.reason] += 1
        self.accepted += len(out)
        if len(tail) > BLOCK_MAX:
            self._overflow = True
            tail = b""
        self._buf = tail
        return out
