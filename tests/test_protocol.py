"""Protocol tests: the DBC, the byte vectors in protocol/vectors/, and host.protocol.framing."""

from __future__ import annotations

import csv
import math
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cantools
import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from host.protocol import dbc
from host.protocol import framing  # noqa: E402
from host.protocol.framing import FrameError, FrameStream  # noqa: E402

VECTORS = ROOT / "protocol" / "vectors"

REQUIRED_FAMILIES = (
    "FW_HEARTBEAT",
    "HOST_HEARTBEAT",
    "MODE_CMD",
    "PRESSURE_SETPOINT",
    "PRESSURE_TELEMETRY",
    "MEASUREMENT",
    "MODEL_INFO",
    "SOLVER_STATUS",
    "FAULT",
    "HIL_SENSOR",
    "HIL_ACTUATOR",
    "POSITION_SETPOINT",
    "MOTOR_TELEMETRY",
    "HIL_ENCODER",
)


def read_tsv(name: str) -> list[dict[str, str]]:
    with open(VECTORS / name, newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f, delimiter="\t", quoting=csv.QUOTE_NONE))
    assert rows, f"{name}: no vectors"
    return rows


def parse_assignments(text: str) -> dict[str, str]:
    out = {}
    for item in text.split(";"):
        name, _, value = item.partition("=")
        out[name] = value
    return out


def number(text: str) -> int | float:
    try:
        return int(text)
    except ValueError:
        return float(text)


# ------------------------------------------------------------------------------------------
# DBC
# ------------------------------------------------------------------------------------------


def test_dbc_loads_strict_with_required_families():
    db = cantools.database.load_file(str(dbc.DBC_PATH), strict=True)
    names = {m.name for m in db.messages}
    missing = [f for f in REQUIRED_FAMILIES if f not in names]
    assert not missing, f"DBC lacks message families {missing}"
    for m in db.messages:
        assert not m.is_extended_frame, m.name
        assert 0 <= m.frame_id <= 0x7FF, m.name
        assert 1 <= m.length <= 8, m.name
    assert len({m.frame_id for m in db.messages}) == len(db.messages)


def test_param_id_tables_agree_and_cover_the_id_signal():
    db = dbc.load_db()
    tables = []
    for name in ("PARAM_SET", "PARAM_GET", "PARAM_VALUE"):
        sig = db.get_message_by_name(name).get_signal_by_name("ID")
        ids = {int(k): str(v) for k, v in sig.choices.items()}
        assert sorted(ids) == list(range(len(ids))), name  # dense, from 0
        assert sig.maximum == max(ids), name
        tables.append(ids)
    assert tables[0] == tables[1] == tables[2]
    assert tables[0][32] == "ACTUATOR_KIND" and tables[0][53] == "POSITION_MAX_M_7"


def test_motor_messages_layout():
    """POSITION_SETPOINT: 3 per group, 8 channels, 1 um, at least +-0.5 m; HIL_ENCODER: signed
    counts of at least 21 bits; MOTOR_TELEMETRY at PRESSURE_TELEMETRY's cycle time."""
    db = dbc.load_db()
    ps = db.get_message_by_name("POSITION_SETPOINT")
    pos = [s for s in ps.signals if s.name.startswith("POSITION_")]
    assert len(pos) == 8
    for s in pos:
        assert s.is_signed and s.scale == 1e-6 and s.minimum <= -0.5 and s.maximum >= 0.5, s.name
        assert s.multiplexer_ids == [int(s.name.split("_")[1]) // 3], s.name
    enc = db.get_message_by_name("HIL_ENCODER")
    counts = [s for s in enc.signals if s.name.startswith("COUNTS_")]
    assert len(counts) == 8 and all(s.is_signed and s.length >= 21 and s.scale == 1 for s in counts)
    mt = db.get_message_by_name("MOTOR_TELEMETRY")
    assert {s.name for s in mt.signals} >= {f"POSITION_{c}" for c in range(8)} | {f"DUTY_{c}" for c in range(8)}
    assert mt.cycle_time == db.get_message_by_name("PRESSURE_TELEMETRY").cycle_time
    assert enc.cycle_time == db.get_message_by_name("HIL_SENSOR").cycle_time
    assert db.get_message_by_name("FAULT").get_signal_by_name("CODE").choices[7] == "OVER_TRAVEL"


def test_load_db_is_cached_and_lengths_match():
    a = dbc.load_db()
    assert a is dbc.load_db()
    lengths = dbc.message_lengths()
    assert lengths == {m.frame_id: m.length for m in a.messages}
    lengths.clear()  # a fresh dict: callers may modify it
    assert dbc.message_lengths()


# ------------------------------------------------------------------------------------------
# messages.tsv (cantools)
# ------------------------------------------------------------------------------------------

MESSAGE_ROWS = read_tsv("messages.tsv")


def test_every_message_and_mux_value_has_a_vector():
    db = dbc.load_db()
    have = {(r["message"], r["mux"]) for r in MESSAGE_ROWS}
    for m in db.messages:
        mux = [s for s in m.signals if s.is_multiplexer]
        if not mux:
            assert (m.name, "") in have, f"no messages.tsv vector for {m.name}"
            continue
        ids = {i for s in m.signals if s.multiplexer_ids for i in s.multiplexer_ids}
        for v in ids:
            assert (m.name, str(v)) in have, f"no messages.tsv vector for {m.name} mux {v}"


@pytest.mark.parametrize("row", MESSAGE_ROWS, ids=lambda r: f"{r['message']}-{r['mux']}-{r['kind']}")
def test_message_vector_cantools_byte_exact(row):
    db = dbc.load_db()
    msg = db.get_message_by_name(row["message"])
    assert msg.frame_id == int(row["id"])
    values = {k: number(v) for k, v in parse_assignments(row["values"]).items()}
    raws = {k: number(v) for k, v in parse_assignments(row["raw"]).items()}
    payload = bytes.fromhex(row["payload"])
    assert len(payload) == msg.length
    assert msg.encode(values, strict=True) == payload
    back = msg.decode(payload, decode_choices=False)
    assert set(back) == set(values)
    for k, v in values.items():
        assert math.isclose(back[k], v, rel_tol=1e-12, abs_tol=1e-12), k
    assert msg.decode(payload, decode_choices=False, scaling=False) == raws


# ------------------------------------------------------------------------------------------
# COBS, CRC
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("row", read_tsv("cobs.tsv"), ids=lambda r: r["description"])
def test_cobs_vectors(row):
    dec, enc = bytes.fromhex(row["decoded"]), bytes.fromhex(row["encoded"])
    assert framing.cobs_encode(dec) == enc
    assert framing.cobs_decode(enc) == dec


def test_cobs_published_examples():
    assert framing.cobs_encode(b"\x00") == bytes.fromhex("0101")
    assert framing.cobs_encode(b"\x00\x00") == bytes.fromhex("010101")
    assert framing.cobs_encode(bytes.fromhex("11220033")) == bytes.fromhex("0311220233")
    assert framing.cobs_encode(bytes.fromhex("11223344")) == bytes.fromhex("0511223344")
    assert framing.cobs_encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255))
    assert framing.cobs_encode(bytes(range(1, 256))) == b"\xff" + bytes(range(1, 255)) + b"\x02\xff"


def test_cobs_round_trip_lengths():
    for n in list(range(0, 20)) + [253, 254, 255, 256, 507, 508, 509]:
        for fill in (0x00, 0x01, 0xFF):
            data = bytes([fill]) * n
            enc = framing.cobs_encode(data)
            assert b"\x00" not in enc
            assert len(enc) <= n + n // 254 + 1
            assert framing.cobs_decode(enc) == data


def test_cobs_decode_rejects_zero_and_overrun():
    for block in (b"\x03\x11\x00", b"\x05\x11\x22", b"\xff\x01"):
        with pytest.raises(FrameError) as e:
            framing.cobs_decode(block)
        assert e.value.reason == "cobs_error"


@pytest.mark.parametrize("row", read_tsv("crc.tsv"), ids=lambda r: r["description"])
def test_crc_vectors(row):
    assert framing.crc16_ccitt_false(bytes.fromhex(row["data"])) == int(row["crc"], 16)


def test_crc_check_value():
    assert framing.crc16_ccitt_false(b"123456789") == 0x29B1


# ------------------------------------------------------------------------------------------
# Frames
# ------------------------------------------------------------------------------------------

FRAME_ROWS = read_tsv("frames.tsv")
BAD_ROWS = read_tsv("bad_frames.tsv")


@pytest.mark.parametrize("row", FRAME_ROWS, ids=lambda r: f"{r['message']}-seq{r['seq']}")
def test_good_frames(row):
    seq, msg_id, payload = int(row["seq"]), int(row["id"]), bytes.fromhex(row["payload"])
    wire = bytes.fromhex(row["wire"])
    # sent as 0x00 COBS(raw) 0x00 (SERIAL.md 1.3): a delimiter before and after the block
    assert wire[0] == 0 and wire.endswith(b"\x00") and b"\x00" not in wire[1:-1]
    assert len(wire) <= framing.WIRE_MAX
    assert framing.encode_frame(msg_id, payload, seq) == wire
    assert framing.decode_frame(wire[1:-1]) == (seq, msg_id, payload)


@pytest.mark.parametrize("row", BAD_ROWS, ids=lambda r: f"{r['reason']}-{r['description']}")
def test_bad_frames(row):
    wire = bytes.fromhex(row["wire"])
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert row["reason"] in framing.REASONS
    with pytest.raises(FrameError) as e:
        framing.decode_frame(wire[:-1])
    assert e.value.reason == row["reason"]


def test_bad_frames_cover_every_reason():
    assert {r["reason"] for r in BAD_ROWS} == set(framing.REASONS)


def test_decode_empty_block_is_truncated():
    with pytest.raises(FrameError) as e:
        framing.decode_frame(b"")
    assert e.value.reason == "truncated"


def test_encode_frame_rejects_bad_arguments():
    with pytest.raises(FrameError) as e:
        framing.encode_frame(0x10, bytes(9), 0)
    assert e.value.reason == "oversized"
    with pytest.raises(ValueError):
        framing.encode_frame(0x800, b"", 0)
    with pytest.raises(ValueError):
        framing.encode_frame(0x10, bytes(8), 256)


def test_decode_frame_with_custom_lengths():
    wire = framing.encode_frame(0x7FF, b"\x01\x02", 9)
    with pytest.raises(FrameError) as e:
        framing.decode_frame(wire[1:-1])
    assert e.value.reason == "unknown_id"
    assert framing.decode_frame(wire[1:-1], lengths={0x7FF: 2}) == (9, 0x7FF, b"\x01\x02")


# ------------------------------------------------------------------------------------------
# Stream decoder
# ------------------------------------------------------------------------------------------


def _mixed_stream() -> tuple[bytes, list[tuple[int, int, bytes]], Counter]:
    good = [(int(r["seq"]), int(r["id"]), bytes.fromhex(r["payload"])) for r in FRAME_ROWS]
    goods = [bytes.fromhex(r["wire"]) for r in FRAME_ROWS]
    bads = [bytes.fromhex(r["wire"]) for r in BAD_ROWS]
    out = bytearray(b"\x00")  # a leading delimiter, as a transmitter sends to resynchronise
    expect = []
    for i in range(max(len(goods), len(bads))):
        if i < len(goods):
            out += goods[i]
            expect.append(good[i])
        if i < len(bads):
            out += bads[i]
        if i % 5 == 0:
            out += b"\x00\x00"  # empty frames are skipped
    return bytes(out), expect, Counter(r["reason"] for r in BAD_ROWS)


def _counts(s: FrameStream) -> Counter:
    return Counter({k: v for k, v in s.rejected.items() if v})


def test_stream_whole():
    data, expect, reasons = _mixed_stream()
    s = FrameStream()
    assert s.feed(data) == expect
    assert _counts(s) == reasons
    assert s.accepted == len(expect)
    assert set(s.rejected) == set(framing.REASONS)


def test_stream_split_at_every_byte_boundary():
    data, expect, reasons = _mixed_stream()
    for k in range(len(data) + 1):
        s = FrameStream()
        got = s.feed(data[:k]) + s.feed(data[k:])
        assert got == expect, f"split at byte {k}"
        assert _counts(s) == reasons, f"split at byte {k}"


def test_stream_byte_by_byte():
    data, expect, reasons = _mixed_stream()
    s = FrameStream()
    got = []
    for i in range(len(data)):
        got += s.feed(data[i : i + 1])
    assert got == expect
    assert _counts(s) == reasons


def test_stream_garbage_before_first_delimiter_then_resync():
    good = bytes.fromhex(FRAME_ROWS[0]["wire"])
    expect = (int(FRAME_ROWS[0]["seq"]), int(FRAME_ROWS[0]["id"]), bytes.fromhex(FRAME_ROWS[0]["payload"]))
    s = FrameStream()
    # the tail of a frame we joined half-way: rejected once, then the next frame decodes
    assert s.feed(good[5:] + good) == [expect]
    assert sum(s.rejected.values()) == 1
    assert s.accepted == 1


@pytest.mark.parametrize("noise_len", [1, 3, 15, 16, 17, 200])
def test_stream_noise_right_before_a_frame_costs_only_itself(noise_len):
    # noise with no 0x00 in it, then a frame as encode_frame sends it: its leading delimiter
    # ends the noise (one rejection, one resync) and the frame decodes. Without the leading
    # delimiter the noise merges into the frame's block and the frame is lost.
    noise = bytes(0x80 + (i * 37) % 127 for i in range(noise_len))
    s = FrameStream()
    assert s.feed(noise + framing.encode_frame(0x11, b"\x2b", 7)) == [(7, 0x11, b"\x2b")]
    assert sum(s.rejected.values()) == 1
    assert s.resync == 1


def test_stream_resync_counts_only_what_was_not_a_frame():
    # a well-formed frame of an unknown id is refused but is no resync; noise is
    s = FrameStream()
    s.feed(framing.encode_frame(0x7FF, b"\x01", 1) + b"\x05\x11\x00" + b"\x07" * 40 + b"\x00")
    assert s.rejected["unknown_id"] == 1
    assert s.rejected["cobs_error"] == 1 and s.rejected["oversized"] == 1
    assert s.resync == 2


def test_stream_overflow_is_oversized_then_resync():
    good = bytes.fromhex(FRAME_ROWS[1]["wire"])
    expect = (int(FRAME_ROWS[1]["seq"]), int(FRAME_ROWS[1]["id"]), bytes.fromhex(FRAME_ROWS[1]["payload"]))
    s = FrameStream()
    assert s.feed(b"\x07" * 100) == []  # no delimiter yet: nothing kept beyond the block limit
    assert s.feed(b"\x07" * 1000) == []
    assert s.feed(b"\x00" + good) == [expect]
    assert s.rejected["oversized"] == 1
    # a long block inside one chunk, too
    assert s.feed(b"\x05" * 40 + b"\x00" + good + good) == [expect, expect]
    assert s.rejected["oversized"] == 2
    # exactly BLOCK_MAX bytes is decoded (and here fails its checks); one more is oversized
    s = FrameStream()
    s.feed(b"\x10" + b"\x01" * (framing.BLOCK_MAX - 1) + b"\x00")
    assert s.rejected["oversized"] == 1 and sum(s.rejected.values()) == 1  # decoded: raw 15, length byte 1
    s = FrameStream()
    s.feed(b"\x05" * framing.BLOCK_MAX + b"\x00")
    assert s.rejected["cobs_error"] == 1  # decoded: a COBS error, as sl_frame_decode says
    s.feed(b"\x05" * (framing.BLOCK_MAX + 1) + b"\x00")
    assert s.rejected["oversized"] == 1  # not decoded


def test_stream_only_delimiters():
    s = FrameStream()
    assert s.feed(b"\x00" * 10) == []
    assert sum(s.rejected.values()) == 0


def test_stream_round_trip_every_message():
    db = dbc.load_db()
    s = FrameStream()
    sent = []
    data = bytearray()
    for seq, m in enumerate(db.messages):
        p = bytes((seq * 7 + i) & 0xFF for i in range(m.length))
        data += framing.encode_frame(m.frame_id, p, seq)
        sent.append((seq, m.frame_id, p))
    assert s.feed(bytes(data)) == sent


# ------------------------------------------------------------------------------------------
# Vectors are what make_vectors.py writes
# ------------------------------------------------------------------------------------------


def test_make_vectors_check_passes():
    r = subprocess.run(
        [sys.executable, str(VECTORS / "make_vectors.py"), "--check"],
        capture_output=True,
        text=True,
        cwd=str(ROOT),
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_make_vectors_check_names_a_stale_file(tmp_path):
    for p in VECTORS.glob("*.tsv"):
        (tmp_path / p.name).write_bytes(p.read_bytes())
    (tmp_path / "crc.tsv").write_text("data\tcrc\tdescription\n00\t0000\twrong\n")
    r = subprocess.run(
        [sys.executable, str(VECTORS / "make_vectors.py"), "--check", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert r.returncode != 0
    assert "crc.tsv" in r.stderr
    assert "messages.tsv" not in r.stderr.split("stale vectors:")[0]
