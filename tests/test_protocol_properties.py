"""Properties of the host codec and framing (hypothesis): what must hold for every input, not
only for the vectors. Derandomized and bounded, so a run is reproducible and takes seconds."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from host.errors import FirmwareRebooted
from host.protocol import framing
from host.protocol.codec import Codec
from host.protocol.dbc import load_db
from host.target.firmware import FirmwareLink
from host.protocol.framing import FrameStream, cobs_decode, cobs_encode, decode_frame, encode_frame
from host.protocol.slcan_bus import BufferedSlcanBus

CI = settings(max_examples=200, deadline=None, derandomize=True, database=None)
DB = load_db()
CODEC = Codec(DB)
MESSAGES = sorted(DB.messages, key=lambda m: m.frame_id)
KNOWN_IDS = [m.frame_id for m in MESSAGES]


def _raw_bounds(sig) -> tuple[int, int]:
    """The raw integers a signal may carry: its physical [minimum, maximum] mapped through
    scale and offset, inside what its bit width holds."""
    if sig.is_signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, (1 << sig.length) - 1
    if sig.minimum is not None:
        lo = max(lo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9))
    if sig.maximum is not None:
        hi = min(hi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9))
    return lo, hi


def _f32_inward(x, direction: int):
    """The float32 nearest ``x`` on the inside of a range bound (None: no bound)."""
    if x is None:
        return None
    f = np.float32(x)
    if (direction > 0 and float(f) < x) or (direction < 0 and float(f) > x):
        f = np.nextafter(f, np.float32(direction * np.inf))
    return float(f)


def _mux_values(msg) -> list:
    ids = set()
    for s in msg.signals:
        ids.update(s.multiplexer_ids or [])
    return sorted(ids) or [None]


@st.composite
def message_instances(draw):
    """(message, raw signal dict) with every signal inside its DBC range, one mux value."""
    msg = draw(st.sampled_from(MESSAGES))
    mux = draw(st.sampled_from(_mux_values(msg)))
    sig = {}
    for s in msg.signals:
        if s.is_multiplexer:
            sig[s.name] = mux
            continue
        if s.multiplexer_ids and mux not in s.multiplexer_ids:
            continue
        if s.is_float:  # IEEE float32 (scale 1): any finite float32 in range survives exactly
            sig[s.name] = draw(st.floats(_f32_inward(s.minimum, +1), _f32_inward(s.maximum, -1), width=32,
                                         allow_nan=False, allow_infinity=False))
            continue
        lo, hi = _raw_bounds(s)
        sig[s.name] = draw(st.integers(lo, hi))
    return msg, sig


@CI
@given(message_instances())
def test_every_message_round_trips_within_its_ranges(inst):
    msg, raw = inst
    data = msg.encode(raw, scaling=False, strict=True)
    assert len(data) == msg.length
    assert msg.decode(data, decode_choices=False, scaling=False) == raw
    # the physical values: exactly raw * scale + offset, and what Codec.decode_raw returns
    name, phys = CODEC.decode_raw(msg.frame_id, data)
    assert name == msg.name and set(phys) == set(raw)
    for k, v in raw.items():
        s = msg.get_signal_by_name(k)
        assert phys[k] == v * s.scale + s.offset
        assert s.minimum is None or phys[k] >= s.minimum - abs(s.scale) * 1e-9
        assert s.maximum is None or phys[k] <= s.maximum + abs(s.scale) * 1e-9


@CI
@given(st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF), st.integers(-5, 1 << 30)),
       st.binary(max_size=12))
def test_decode_raw_never_raises(msg_id, data):
    got = CODEC.decode_raw(msg_id, data)
    if got is not None:
        name, sig = got
        m = DB.get_message_by_name(name)
        assert m.frame_id == msg_id and len(data) == m.length and isinstance(sig, dict)
    elif msg_id in KNOWN_IDS and len(data) == DB.get_message_by_frame_id(msg_id).length:
        # the right length and still None: only a multiplexer value outside the table
        assert DB.get_message_by_frame_id(msg_id).is_multiplexed()


@CI
@given(st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x7FF)), st.binary(max_size=12))
def test_handle_raw_counts_bad_frames_and_never_raises(msg_id, data):
    fw = FirmwareLink(bus=None, codec=CODEC)
    before = fw.tm.unknown_frames + fw.tm.bad_frames
    try:
        fw.handle_raw(msg_id, data)
    except FirmwareRebooted:  # pragma: no cover - a first heartbeat is never a reboot
        raise AssertionError("a first heartbeat cannot be a reboot") from None
    decoded = CODEC.decode_raw(msg_id, data) is not None
    assert fw.tm.unknown_frames + fw.tm.bad_frames == before + (0 if decoded else 1)


@CI
@given(st.binary(max_size=600))
def test_cobs_round_trip(data):
    enc = cobs_encode(data)
    assert b"\x00" not in enc
    assert len(enc) <= len(data) + len(data) // 254 + 1
    assert cobs_decode(enc) == data


@st.composite
def frames(draw):
    msg = draw(st.sampled_from(MESSAGES))
    return draw(st.integers(0, 255)), msg.frame_id, draw(st.binary(min_size=msg.length, max_size=msg.length))


@CI
@given(frames())
def test_frame_round_trip(fr):
    seq, msg_id, payload = fr
    wire = encode_frame(msg_id, payload, seq)
    assert wire[0] == 0 and wire[-1] == 0 and b"\x00" not in wire[1:-1]
    assert len(wire) <= framing.WIRE_MAX
    assert decode_frame(wire[1:-1]) == fr
    assert FrameStream().feed(wire) == [fr]


@CI
@given(st.binary(max_size=200), frames(), st.lists(st.integers(0, 400), max_size=4))
def test_garbage_then_a_frame_yields_that_frame(garbage, fr, cuts):
    seq, msg_id, payload = fr
    data = garbage + encode_frame(msg_id, payload, seq)
    s = FrameStream()
    got = []
    last = 0
    for c in sorted(min(c, len(data)) for c in cuts) + [len(data)]:  # in arbitrary chunks
        got += s.feed(data[last:c])
        last = c
    assert got and got[-1] == fr
    # whatever the garbage held: at most one rejected block per 0x00 in it, plus its tail
    assert sum(s.rejected.values()) <= garbage.count(0) + 1
    assert s.resync <= sum(s.rejected.values())


@CI
@given(st.lists(st.binary(max_size=64), max_size=8))
def test_stream_never_raises_on_any_bytes(chunks):
    s = FrameStream()
    for c in chunks:
        for seq, msg_id, payload in s.feed(c):
            assert DB.get_message_by_frame_id(msg_id).length == len(payload) and 0 <= seq <= 255
    assert s.resync <= sum(s.rejected.values())


def _slcan_reader() -> BufferedSlcanBus:
    """The line handling of BufferedSlcanBus without a port."""
    b = BufferedSlcanBus.__new__(BufferedSlcanBus)
    b._buffer = bytearray()
    b._pending = []
    b.resync = 0
    b._overlong = False
    return b


@CI
@given(st.binary(max_size=200), frames(), st.lists(st.integers(0, 400), max_size=4))
def test_slcan_garbage_then_a_line_yields_that_line(garbage, fr, cuts):
    _, msg_id, payload = fr
    line = f"t{msg_id:03X}{len(payload)}{payload.hex().upper()}"
    data = garbage + b"\r" + line.encode() + b"\r"  # the leading CR every line is sent with
    b = _slcan_reader()
    last = 0
    for c in sorted(min(c, len(data)) for c in cuts) + [len(data)]:
        b._buffer.extend(data[last:c])
        b._split()
        last = c
    assert b._pending and b._pending[-1] == line + "\r"
    for p in b._pending:  # python-can parses every line passed on without raising
        assert p == "\a" or p[0] in "tVvNF"
