#!/usr/bin/env python3
"""Regenerate the byte-exact protocol test vectors in protocol/vectors/ (deterministically).

    python protocol/vectors/make_vectors.py           # (re)write the TSV files
    python protocol/vectors/make_vectors.py --check   # exit 1, naming each file, if they differ

The oracles are independent of the code under test: message payloads come from cantools
(the DBC loaded with strict=True), CRCs from crccheck's Crc16CcittFalse, and COBS from the
straightforward byte-by-byte encoder below (not host.protocol.framing). Files are written
atomically (temporary file, then os.replace). Every file is a TSV whose first line names the
columns; byte strings are lowercase hex without separators; ids and sequence numbers are
decimal. See protocol/SERIAL.md, section "Test vectors".
"""

from __future__ import annotations

import argparse
import math
import os
import struct
import sys
import tempfile
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

import cantools
from crccheck.crc import Crc16CcittFalse

HERE = Path(__file__).resolve().parent
REPO_ROOT = HERE.parents[1]
DBC_PATH = REPO_ROOT / "protocol" / "softloop.dbc"

FRAME_VERSION = 1
MAX_PAYLOAD = 8


# ------------------------------------------------------------------------------------------
# Oracles
# ------------------------------------------------------------------------------------------


def cobs_encode_ref(data: bytes) -> bytes:
    """Byte-by-byte COBS encoder (the reference algorithm of Cheshire & Baker)."""
    out = bytearray([0])  # placeholder for the first code byte
    code_at = 0
    code = 1
    for i, b in enumerate(data):
        if b == 0:
            out[code_at] = code
            code_at = len(out)
            out.append(0)
            code = 1
            continue
        out.append(b)
        code += 1
        if code == 0xFF:
            out[code_at] = code
            code = 1
            if i + 1 < len(data):  # another block follows
                code_at = len(out)
                out.append(0)
            else:
                return bytes(out)
    out[code_at] = code
    return bytes(out)


def cobs_decode_ref(block: bytes) -> bytes:
    out = bytearray()
    i = 0
    while i < len(block):
        code = block[i]
        assert code != 0 and i + code <= len(block), "bad COBS in an oracle round trip"
        out += block[i + 1 : i + code]
        i += code
        if code != 0xFF and i < len(block):
            out.append(0)
    return bytes(out)


def crc16(data: bytes) -> int:
    return Crc16CcittFalse.calc(data)


def raw_frame(version: int, seq: int, msg_id: int, length: int, payload: bytes, crc: int | None = None) -> bytes:
    """Raw frame with a free length byte and, unless given, the correct CRC."""
    body = bytes([version, seq, (msg_id >> 8) & 0xFF, msg_id & 0xFF, length]) + payload
    if crc is None:
        crc = crc16(body)
    return body + bytes([crc >> 8, crc & 0xFF])


def wire(raw: bytes) -> bytes:
    """A COBS block and its trailing delimiter: what a receiver decodes (bad_frames.tsv)."""
    enc = cobs_encode_ref(raw)
    assert cobs_decode_ref(enc) == raw
    return enc + b"\x00"


def tx_wire(raw: bytes) -> bytes:
    """What a transmitter sends (frames.tsv): a leading delimiter, the block, the trailing one."""
    return b"\x00" + wire(raw)


# ------------------------------------------------------------------------------------------
# TSV
# ------------------------------------------------------------------------------------------


def tsv(columns: list[str], rows: list[list[str]]) -> str:
    for r in rows:
        assert len(r) == len(columns), (columns, r)
        for field in r:
            assert "\t" not in field and "\n" not in field, field
    return "".join("\t".join(r) + "\n" for r in [columns] + rows)


# ------------------------------------------------------------------------------------------
# cobs.tsv, crc.tsv
# ------------------------------------------------------------------------------------------


def make_cobs() -> str:
    run254 = bytes(range(1, 255))  # 01..fe
    run255 = bytes(range(1, 256))  # 01..ff
    cases = [
        ("empty input", b""),
        ("one zero", b"\x00"),
        ("two zeros", b"\x00\x00"),
        ("zero inside", bytes.fromhex("11220033")),
        ("no zero", bytes.fromhex("11223344")),
        ("zeros at the end", bytes.fromhex("11000000")),
        ("leading zero", bytes.fromhex("0011")),
        ("254 non-zero bytes 01..fe", run254),
        ("zero then 254 non-zero bytes", b"\x00" + bytes(range(1, 255))),
        ("255 non-zero bytes 01..ff", run255),
        ("254 non-zero bytes then zero", bytes(range(2, 256)) + b"\x00"),
        ("253 non-zero bytes, zero, 01", bytes(range(3, 256)) + b"\x00\x01"),
        ("508 non-zero bytes (two full blocks)", bytes([0x5A]) * 508),
        ("raw frame of 15 bytes with zeros", bytes.fromhex("01000100080000000000000000abcd")),
    ]
    rows = []
    for name, data in cases:
        enc = cobs_encode_ref(data)
        assert cobs_decode_ref(enc) == data and b"\x00" not in enc
        rows.append([data.hex(), enc.hex(), name])
    # the published examples (Wikipedia, "Consistent Overhead Byte Stuffing"), checked literally
    published = {
        "00": "0101",
        "0000": "010101",
        "11220033": "0311220233",
        "11223344": "0511223344",
        "11000000": "02110101 01".replace(" ", ""),
        run254.hex(): "ff" + run254.hex(),
        run255.hex(): "ff" + run254.hex() + "02ff",
        (bytes(range(2, 256)) + b"\x00").hex(): "ff" + bytes(range(2, 256)).hex() + "0101",
        (bytes(range(3, 256)) + b"\x00\x01").hex(): "fe" + bytes(range(3, 256)).hex() + "0201",
    }
    got = {r[0]: r[1] for r in rows}
    for k, v in published.items():
        assert got[k] == v, (k, got[k], v)
    return tsv(["decoded", "encoded", "description"], rows)


def make_crc() -> str:
    cases = [
        ("check value", b"123456789"),
        ("empty input (init value)", b""),
        ("one zero byte", b"\x00"),
        ("one 0xff byte", b"\xff"),
        ("ASCII A", b"A"),
        ("256 bytes 00..ff", bytes(range(256))),
        ("frame header + payload", bytes.fromhex("0100001001aabbccdd11223344")),
    ]
    rows = [[d.hex(), f"{crc16(d):04x}", name] for name, d in cases]
    assert rows[0][1] == "29b1"
    assert rows[1][1] == "ffff"
    return tsv(["data", "crc", "description"], rows)


# ------------------------------------------------------------------------------------------
# messages.tsv
# ------------------------------------------------------------------------------------------


def _raw_bounds(sig) -> tuple[int, int]:
    """Raw integer range of a signal: its bit capacity intersected with the DBC min/max."""
    if sig.is_signed:
        lo, hi = -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    else:
        lo, hi = 0, (1 << sig.length) - 1
    scale = Fraction(str(sig.scale))
    offset = Fraction(str(sig.offset))
    if sig.minimum is not None:
        lo = max(lo, math.ceil((Fraction(str(sig.minimum)) - offset) / scale))
    if sig.maximum is not None:
        hi = min(hi, math.floor((Fraction(str(sig.maximum)) - offset) / scale))
    assert lo <= hi, sig.name
    return lo, hi


def _phys_str(sig, raw) -> str:
    """Exact decimal text of raw * scale + offset."""
    if sig.is_float:
        return repr(raw)
    v = Decimal(raw) * Decimal(repr(sig.scale)) + Decimal(repr(sig.offset))
    s = format(v.normalize(), "f")
    return "0" if s in ("-0", "") else s


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _f32_inward(x: float, lo: float, hi: float) -> float:
    """x rounded to float32, then stepped toward zero one ulp at a time until inside [lo, hi]."""
    y = _f32(x)
    while (y > hi or y < lo) and y != 0.0:
        bits = struct.unpack("<I", struct.pack("<f", y))[0]
        y = struct.unpack("<f", struct.pack("<I", bits - 1))[0]  # one ulp toward zero (either sign)
    return y


_FLOAT_MID = [1.5, -0.25, 1234.5, -98765.0, 0.0078125, 3.0e-3]


def _raw_value(sig, k: int, kind: str):
    """Deterministic raw value for signal number k of a vector of the given kind."""
    if sig.is_float:
        lo = sig.minimum if sig.minimum is not None else -3.4e38
        hi = sig.maximum if sig.maximum is not None else 3.4e38
        if kind == "mid":
            return _f32(_FLOAT_MID[k % len(_FLOAT_MID)])
        want_hi = (k % 2 == 1) if kind == "lo_hi" else (k % 2 == 0)
        return _f32_inward(hi if want_hi else lo, lo, hi)
    lo, hi = _raw_bounds(sig)
    if kind == "mid":
        frac = Fraction((k * 61 + 17) % 101, 100)
        frac = min(frac, Fraction(1))
        return lo + int((hi - lo) * frac)
    want_hi = (k % 2 == 1) if kind == "lo_hi" else (k % 2 == 0)
    return hi if want_hi else lo


def _mux_groups(msg) -> list[tuple[int | None, list]]:
    """[(mux value or None, signals present)] for a message."""
    mux = [s for s in msg.signals if s.is_multiplexer]
    if not mux:
        return [(None, list(msg.signals))]
    assert len(mux) == 1, f"{msg.name}: only one multiplexer level is supported"
    ids = sorted({i for s in msg.signals if s.multiplexer_ids for i in s.multiplexer_ids})
    groups = []
    for v in ids:
        sigs = [s for s in msg.signals if s.is_multiplexer or not s.multiplexer_ids or v in s.multiplexer_ids]
        groups.append((v, sigs))
    return groups


def make_messages(db) -> str:
    rows = []
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        for mux_value, sigs in _mux_groups(msg):
            for kind in ("mid", "lo_hi", "hi_lo"):
                raws = {}
                k = 0
                for s in sigs:
                    if s.is_multiplexer:
                        raws[s.name] = mux_value
                        continue
                    raws[s.name] = _raw_value(s, k, kind)
                    k += 1
                phys_txt = {s.name: _phys_str(s, raws[s.name]) for s in sigs}
                values = {n: (float(t) if "." in t or "e" in t.lower() else int(t)) for n, t in phys_txt.items()}
                payload = db.encode_message(msg.frame_id, values, strict=True)
                assert len(payload) == msg.length
                # the payload must decode back to the very raw values chosen
                back_raw = db.decode_message(msg.frame_id, payload, decode_choices=False, scaling=False)
                assert set(back_raw) == set(raws), (msg.name, back_raw, raws)
                for n, r in raws.items():
                    assert back_raw[n] == r, (msg.name, n, back_raw[n], r)
                back = db.decode_message(msg.frame_id, payload, decode_choices=False)
                for n, v in values.items():
                    assert math.isclose(back[n], v, rel_tol=1e-12, abs_tol=1e-12), (msg.name, n, back[n], v)
                rows.append(
                    [
                        msg.name,
                        str(msg.frame_id),
                        "" if mux_value is None else str(mux_value),
                        kind,
                        ";".join(f"{s.name}={phys_txt[s.name]}" for s in sigs),
                        ";".join(f"{s.name}={raws[s.name]!r}" for s in sigs),
                        payload.hex(),
                    ]
                )
    return tsv(["message", "id", "mux", "kind", "values", "raw", "payload"], rows)


# ------------------------------------------------------------------------------------------
# frames.tsv, bad_frames.tsv
# ------------------------------------------------------------------------------------------


def _first_payloads(db) -> dict[str, bytes]:
    """One payload per message: cantools encoding of the 'mid' vector of its first mux value."""
    out = {}
    text = make_messages(db).splitlines()[1:]
    for line in text:
        name, _id, _mux, kind, _v, _r, payload = line.split("\t")
        if kind == "mid" and name not in out:
            out[name] = bytes.fromhex(payload)
    return out


def make_frames(db) -> str:
    payloads = _first_payloads(db)
    rows = []
    for i, msg in enumerate(sorted(db.messages, key=lambda m: m.frame_id)):
        seq = (i * 37 + 1) & 0xFF
        p = payloads[msg.name]
        rows.append([msg.name, str(seq), str(msg.frame_id), p.hex(), tx_wire(raw_frame(FRAME_VERSION, seq, msg.frame_id, len(p), p)).hex()])
    by_len = {}
    for msg in sorted(db.messages, key=lambda m: m.frame_id):
        by_len.setdefault(msg.length, msg)
    m8 = by_len[max(by_len)]
    m_short = by_len[min(by_len)]
    extra = [
        (m8, 0, bytes(m8.length), "all-zero payload, seq 0"),
        (m8, 255, b"\xff" * m8.length, "all-0xff payload, seq 255"),
        (m_short, 128, bytes(m_short.length), "shortest message"),
    ]
    for msg, seq, p, _note in extra:
        rows.append([msg.name, str(seq), str(msg.frame_id), p.hex(), tx_wire(raw_frame(FRAME_VERSION, seq, msg.frame_id, len(p), p)).hex()])
    return tsv(["message", "seq", "id", "payload", "wire"], rows)


def make_bad_frames(db) -> str:
    ids = {m.frame_id: m.length for m in db.messages}
    msgs = sorted(db.messages, key=lambda m: m.frame_id)
    m8 = next(m for m in msgs if m.length == 8)
    m1 = next(m for m in msgs if m.length == 1)
    m7 = next(m for m in msgs if m.length == 7)
    p8 = bytes.fromhex("0102030405060708")
    unknown = [i for i in (0x7FF, 0x000, 0x7F0) if i not in ids]
    assert len(unknown) >= 2
    good8 = raw_frame(1, 5, m8.frame_id, 8, p8)
    cases: list[tuple[str, bytes, str]] = []

    def add(reason: str, w: bytes, note: str) -> None:
        assert w.endswith(b"\x00") and b"\x00" not in w[:-1]
        cases.append((reason, w, note))

    # COBS errors (blocks kept <= 16 bytes so that the stream decoder reaches the same verdict)
    add("cobs_error", bytes.fromhex("051122") + b"\x00", "code byte 05 runs past the end of a 3-byte block")
    add("cobs_error", bytes.fromhex("ff01") + b"\x00", "code byte ff runs past the end")
    good_enc = bytearray(cobs_encode_ref(good8))
    last_code = 0
    while last_code + good_enc[last_code] < len(good_enc):
        last_code += good_enc[last_code]
    good_enc[last_code] += 1
    add("cobs_error", bytes(good_enc) + b"\x00", "last code byte of a good frame made to run one past the end")
    # raw length checks
    add("truncated", bytes.fromhex("01") + b"\x00", "decodes to an empty raw frame")
    add("truncated", wire(raw_frame(1, 1, m1.frame_id, 1, b"\x2a")[:6]), "6 raw bytes: shorter than header + CRC")
    add("truncated", wire(good8[:-3] + good8[-2:]), "length byte 8 but 7 payload bytes (raw 14 != 15)")
    add("truncated", wire(raw_frame(1, 2, m7.frame_id, 7, bytes(7), crc=0x1234)[:-3] + b"\x12\x34"), "short and bad CRC: truncated wins")
    add("oversized", wire(good8[:-2] + b"\x09" + good8[-2:]), "16 raw bytes: longer than 15")
    add("oversized", wire(raw_frame(1, 3, m8.frame_id, 9, p8)), "length byte 9 with 8 payload bytes (raw 15)")
    add("oversized", wire(raw_frame(1, 3, m1.frame_id, 0x20, b"\x01")), "length byte 0x20 > 8")
    add("oversized", wire(raw_frame(1, 4, m1.frame_id, 1, b"\x01")[:-2] + b"\x02\x03" + raw_frame(1, 4, m1.frame_id, 1, b"\x01")[-2:]), "length byte 1 with 3 payload bytes (raw 10 != 8)")
    long_run = bytes(range(1, 30))
    add("oversized", cobs_encode_ref(long_run) + b"\x00", "30-byte block: longer than any frame")
    # CRC
    bad = bytearray(good8)
    bad[-1] ^= 0x01
    add("bad_crc", wire(bytes(bad)), "last CRC bit flipped")
    bad = bytearray(good8)
    bad[6] ^= 0x80
    add("bad_crc", wire(bytes(bad)), "payload bit flipped")
    add("bad_crc", wire(raw_frame(2, 0, 0x7FF, 3, b"abc", crc=0)), "bad CRC, bad version, unknown id, bad length: CRC wins")
    # version
    add("bad_version", wire(raw_frame(0, 7, m8.frame_id, 8, p8)), "version 0")
    add("bad_version", wire(raw_frame(2, 7, m8.frame_id, 8, p8)), "version 2")
    add("bad_version", wire(raw_frame(0xFF, 7, unknown[0], 3, b"abc")), "bad version and unknown id: version wins")
    # unknown id
    add("unknown_id", wire(raw_frame(1, 8, unknown[0], 8, p8)), f"id 0x{unknown[0]:03x} not in the DBC")
    add("unknown_id", wire(raw_frame(1, 8, unknown[1], 0, b"")), f"id 0x{unknown[1]:03x} not in the DBC, empty payload")
    add("unknown_id", wire(raw_frame(1, 8, 0x0800 | m8.frame_id, 8, p8)), "id above 11 bits (0x800 | a known id)")
    # DBC length
    add("bad_length", wire(raw_frame(1, 9, m1.frame_id, 2, b"\x01\x02")), f"{m1.name} with 2 bytes (DBC {m1.length})")
    add("bad_length", wire(raw_frame(1, 9, m8.frame_id, 7, p8[:7])), f"{m8.name} with 7 bytes (DBC {m8.length})")
    add("bad_length", wire(raw_frame(1, 9, m7.frame_id, 0, b"")), f"{m7.name} with 0 bytes (DBC {m7.length})")
    rows = [[reason, w.hex(), note] for reason, w, note in cases]
    return tsv(["reason", "wire", "description"], rows)


# ------------------------------------------------------------------------------------------


def generate() -> dict[str, str]:
    db = cantools.database.load_file(str(DBC_PATH), database_format="dbc", strict=True)
    return {
        "cobs.tsv": make_cobs(),
        "crc.tsv": make_crc(),
        "messages.tsv": make_messages(db),
        "frames.tsv": make_frames(db),
        "bad_frames.tsv": make_bad_frames(db),
    }


def write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=str(path.parent))
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--check", action="store_true", help="compare with the committed files; write nothing")
    ap.add_argument("--out", type=Path, default=HERE, help="directory (default: this script's)")
    args = ap.parse_args(argv)
    files = generate()
    if args.check:
        stale = []
        for name, text in files.items():
            p = args.out / name
            try:
                have = p.read_text(encoding="utf-8")
            except FileNotFoundError:
                have = None
            if have != text:
                stale.append(name)
                why = "missing" if have is None else "differs from what make_vectors.py writes"
                print(f"{p}: {why}", file=sys.stderr)
        if stale:
            print(f"stale vectors: {', '.join(stale)}; regenerate with: python {Path(__file__).relative_to(REPO_ROOT)}", file=sys.stderr)
            return 1
        print(f"vectors up to date: {', '.join(files)}")
        return 0
    for name, text in files.items():
        p = args.out / name
        if p.exists() and p.read_text(encoding="utf-8") == text:
            continue
        write_atomic(p, text)
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
