"""Writes the committed seed corpora of the fuzz harnesses (firmware/fuzz/corpus/<harness>/) from
the protocol vectors (protocol/vectors/*.tsv) and a valid message sequence built with the DBC.

    .venv/bin/python firmware/fuzz/make_corpus.py

A handful of small files per harness: libFuzzer grows its own corpus from them in make fuzz
(into a scratch copy under build/fuzz/, never into these directories). A crashing input found
later is added here by hand (as crash-<what>) once the bug is fixed, as a regression seed."""
from __future__ import annotations

import csv
import struct
import sys
from pathlib import Path

import cantools

ROOT = Path(__file__).resolve().parents[2]
VEC = ROOT / "protocol" / "vectors"
OUT = Path(__file__).resolve().parent / "corpus"


def rows(name: str) -> list[dict[str, str]]:
    with open(VEC / name, newline="") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def write(harness: str, name: str, data: bytes) -> None:
    d = OUT / harness
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data)


def main() -> int:
    db = cantools.database.load_file(str(ROOT / "protocol" / "softloop.dbc"))
    cobs = rows("cobs.tsv")
    frames = rows("frames.tsv")
    bad = rows("bad_frames.tsv")

    # COBS: encoded blocks (decode path) and decoded data (encode path), a few of each
    for i, r in enumerate(cobs[:6]):
        write("cobs", f"enc-{i}", bytes.fromhex(r["encoded"]))
        write("cobs", f"dec-{i}", bytes.fromhex(r["decoded"]))

    # framing: single good blocks (without the delimiter), a stream of them, bad frames
    wires = [bytes.fromhex(r["wire"]) for r in frames]
    for i, w in enumerate(wires[:4]):
        write("frame", f"good-{i}", w.strip(b"\x00"))
    write("frame", "stream", b"".join(wires[:8]))
    for i, r in enumerate(bad[:4]):
        write("frame", f"bad-{i}", bytes.fromhex(r["wire"]))

    # link: byte 0 bit 0 picks serial (1) or slcan (0)
    write("link", "serial-stream", b"\x01" + b"".join(wires[:8]))
    write("link", "serial-noise", b"\x01\x13\x37\xff" + b"\x00".join(wires[:3]) + b"\x42")
    lines = [b"O"]
    for r in frames[:8]:
        payload = bytes.fromhex(r["payload"])
        lines.append(b"t%03X%d%s" % (int(r["id"]), len(payload), payload.hex().upper().encode()))
    lines += [b"V", b"S6", b"C"]
    write("link", "slcan-lines", b"\x00" + b"\r".join(lines) + b"\r")
    write("link", "slcan-closed", b"\x00" + b"\r".join(lines[1:4]) + b"\r")

    # dispatch: ops of fuzz_dispatch.c (byte 0 bit 0: lockstep)
    def msg(name: str, **sig) -> bytes:
        m = db.get_message_by_name(name)
        ids = [0x11, 0x20, 0x30, 0x50, 0x32, 0x80, 0x81, 0x100, 0x31, 0x102]  # k_ids of fuzz_dispatch.c
        data = m.encode(sig, strict=False)
        return bytes([ids.index(m.frame_id)]) + data.ljust(8, b"\x00")

    def ticks(n: int) -> bytes:  # n in 1..32 or a multiple of 64 up to 2048
        return bytes([0x80 | 0x20 | (n // 64 - 1)]) if n >= 64 else bytes([0x80 | (n - 1)])

    def adc(c: int, counts: int) -> bytes:
        return bytes([0xC0 | c]) + struct.pack(">H", counts)

    hb = msg("HOST_HEARTBEAT", SEQ=1)
    run = (hb + msg("MODE_CMD", MODE=2) + msg("PRESSURE_SETPOINT", GROUP=0, SETPOINT_0=50000, SETPOINT_1=80000, SETPOINT_2=0)
           + ticks(32) + hb + ticks(32))
    over = adc(0, 4000) + ticks(2)
    clear = msg("MODE_CMD", MODE=3) + msg("MODE_CMD", MODE=0)
    params = (msg("PARAM_SET", ID=0, VALUE=3.0) + msg("PARAM_SET", ID=8, VALUE=50.0)
              + msg("PARAM_GET", ID=1))
    for clock in (0, 1):
        c = bytes([clock])
        write("dispatch", f"run-{clock}", c + run + msg("MODE_CMD", MODE=1) + ticks(4))
        write("dispatch", f"overpressure-{clock}", c + run + over + clear + ticks(4))
        write("dispatch", f"watchdog-{clock}", c + params + run + ticks(128))
        write("dispatch", f"nohb-{clock}", c + msg("MODE_CMD", MODE=2) + ticks(64))
    motor = (msg("PARAM_SET", ID=32, VALUE=1.0) + hb + msg("MODE_CMD", MODE=2)
             + msg("POSITION_SETPOINT", GROUP=0, POSITION_0=0.01, POSITION_1=-0.01, POSITION_2=0.0)
             + bytes([0xE0]) + struct.pack(">i", 100) + ticks(16))
    write("dispatch", "motor-0", b"\x00" + motor)
    write("dispatch", "motor-1", b"\x01" + motor)
    write("dispatch", "predictive-1", b"\x01" + run + msg("MODE_CMD", MODE=4) + ticks(32))
    print(f"make_corpus: wrote {sum(1 for _ in OUT.rglob('*') if _.is_file())} files under {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
