"""The packers compiled from the DBC (host/protocol/packers.py) against cantools, bit-exact.

For every message of the DBC that compiles: random raw values in each field's range encode to
cantools' bytes, and random payloads (multiplexer values inside and outside the table) decode to
cantools' dict -- same keys in the same order, same values of the same type (scaled values are
computed as cantools computes them, so floats compare bit for bit) -- or to None where cantools
raises. The codec's hot path (HIL_SENSOR / HIL_ENCODER payloads, HIL_ACTUATOR and telemetry
decoding) against the cantools path it replaced.
"""

from __future__ import annotations

import math
import random

import pytest
from cantools.database.errors import DecodeError

from host.protocol.codec import Codec
from host.protocol.dbc import load_db
from host.protocol.packers import compile_database, compile_message, why_not

DB = load_db()
PACKERS = compile_database(DB)
#: the messages the per-tick path uses: these must compile (else the hot path is cantools again)
HOT = ("HIL_SENSOR", "HIL_ACTUATOR", "HIL_ENCODER", "PRESSURE_TELEMETRY", "MOTOR_TELEMETRY",
       "FW_HEARTBEAT", "LINK_STATUS", "IMU_TELEMETRY")
COMPILED = sorted((p.name for p in PACKERS.values()))


def _typed(d):
    """Keys in order, each value's type and value (a float by its exact bits: float.hex)."""
    return None if d is None else [(k, type(v), v.hex() if isinstance(v, float) else v) for k, v in d.items()]


def _field_range(sig):
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


def test_the_hot_messages_compile_and_the_others_say_why_not():
    assert set(HOT) <= set(COMPILED)
    for m in DB.messages:
        if m.frame_id not in PACKERS:
            assert why_not(m)  # a reason: e.g. a float signal
        else:
            assert why_not(m) is None


@pytest.mark.parametrize("name", COMPILED)
def test_encode_matches_cantools_on_random_raw_values(name):
    msg = DB.get_message_by_name(name)
    p = PACKERS[msg.frame_id]
    rng = random.Random(name)
    for mux, names in p.signals.items():
        enc = p.encoder(mux)
        sigs = [msg.get_signal_by_name(n) for n in names]
        for k in range(300):
            # the range's ends, then random values inside it
            vals = [(_field_range(s)[k % 2] if k < 2 else rng.randint(*_field_range(s))) for s in sigs]
            raw = dict(zip(names, vals))
            if mux is not None:
                raw[p.multiplexer] = mux
            want = msg.encode(raw, scaling=False, strict=False)
            assert enc(*vals) == want
            assert p.encode(raw) == want


@pytest.mark.parametrize("name", COMPILED)
def test_decode_matches_cantools_on_random_payloads(name):
    msg = DB.get_message_by_name(name)
    p = PACKERS[msg.frame_id]
    rng = random.Random(name + "decode")
    mux_sig = None if p.multiplexer is None else msg.get_signal_by_name(p.multiplexer)
    for k in range(2000):
        data = bytearray(rng.getrandbits(8) for _ in range(msg.length))
        if mux_sig is not None and k % 2 == 0:  # half of them with a multiplexer value of the table
            x = int.from_bytes(data, "little")
            mask = ((1 << mux_sig.length) - 1) << mux_sig.start
            x = (x & ~mask) | (rng.choice(list(p.signals)) << mux_sig.start)
            data = bytearray(x.to_bytes(msg.length, "little"))
        data = bytes(data)
        for scaling in (False, True):
            try:
                want = msg.decode(data, decode_choices=False, scaling=scaling)
            except DecodeError:
                want = None
            assert _typed(p.decode(data, scaling)) == _typed(want), (data.hex(), scaling)
    assert p.decode(bytes(msg.length + 1)) is None and p.decode(bytes(max(0, msg.length - 1))) is None


def test_out_of_range_raw_values_raise_as_cantools_does():
    msg = DB.get_message_by_name("HIL_SENSOR")
    enc = PACKERS[msg.frame_id].encoder(0)
    for bad in ((1, 0, 4096, 0, 0), (1, 0, -1, 0, 0), (65536, 0, 0, 0, 0), (0, 2, 0, 0, 0)):
        with pytest.raises(OverflowError):
            enc(*bad)
        raw = dict(zip(PACKERS[msg.frame_id].signals[0], bad), GROUP=0)
        with pytest.raises(OverflowError):
            msg.encode(raw, scaling=False, strict=False)
    with pytest.raises(KeyError, match="no multiplexer value 3"):
        PACKERS[msg.frame_id].encoder(3)
    enc = PACKERS[DB.get_message_by_name("HIL_ENCODER").frame_id].encoder(1)
    with pytest.raises(OverflowError):
        enc(0, 0, 1 << 21, 0)
    assert enc(0, 0, -(1 << 21), (1 << 21) - 1)


def test_a_message_outside_the_supported_kind_is_not_compiled():
    # a float signal (PARAM_SET.VALUE): cantools handles it
    msg = DB.get_message_by_name("PARAM_SET")
    assert compile_message(msg) is None and "float" in why_not(msg)


def _reference_sensor_payloads(codec, tick, counts):
    """HIL_SENSOR payloads through cantools' generic encode (the path the packers replaced)."""
    n = len(counts)
    groups = (n + 2) // 3
    lo, hi = codec.adc_range
    out = []
    for g in range(groups):
        sig = {"TICK": tick & 0xFFFF, "GROUP": g, "LAST": int(g == groups - 1)}
        for j in range(3):
            c = 3 * g + j
            v = 0
            if c < n:
                x = counts[c]
                v = int(x) if lo <= x <= hi else (hi if x > hi else lo)
            sig[f"ADC_{c}"] = v
        out.append(codec.message("HIL_SENSOR").encode(sig, scaling=False, strict=False))
    return out


def test_codec_hot_path_equals_the_cantools_path():
    codec = Codec()
    rng = random.Random(7)
    for k in range(500):
        n = rng.randint(1, 9)
        counts = [rng.choice([rng.randint(0, 4095), rng.uniform(0, 4095), -3, 5000, math.nan, math.inf])
                  for _ in range(n)]
        tick = rng.randint(0, 200_000)
        before = codec.adc_saturated
        assert codec.hil_sensor_payloads(tick, counts) == _reference_sensor_payloads(codec, tick, counts)
        assert codec.adc_saturated - before == sum(not (0 <= c <= 4095) for c in counts)
        enc = [rng.randint(-3_000_000, 3_000_000) for _ in range(rng.randint(1, 8))]
        lo, hi = codec.encoder_range
        want = []
        groups = (len(enc) + 1) // 2
        for g in range(groups):
            sig = {"TICK": tick & 0xFFFF, "GROUP": g, "LAST": int(g == groups - 1)}
            for j in range(2):
                c = 2 * g + j
                sig[f"COUNTS_{c}"] = min(max(enc[c], lo), hi) if c < len(enc) else 0
            want.append(codec.message("HIL_ENCODER").encode(sig, scaling=False, strict=False))
        assert codec.hil_encoder_payloads(tick, enc) == want
    with pytest.raises(Exception, match="multiplexer"):
        codec.hil_sensor_payloads(0, [100] * 10)  # a fourth group: not in the DBC's table
    act = codec.message("HIL_ACTUATOR")
    for k in range(500):
        data = bytes(rng.getrandbits(8) for _ in range(act.length))
        try:
            want = act.decode(data, decode_choices=False, scaling=False)
        except DecodeError:
            want = None
        assert _typed(codec.decode_actuator(data)) == _typed(want)
        for m in DB.messages:  # decode_raw: compiled or cantools, the same answer
            d = bytes(rng.getrandbits(8) for _ in range(m.length))
            try:
                w = (m.name, m.decode(d, decode_choices=False))
            except DecodeError:
                w = None
            got = codec.decode_raw(m.frame_id, d)
            assert (got is None and w is None) or (got[0] == w[0] and _typed(got[1]) == _typed(w[1]))


def test_codec_without_packers_gives_the_same_answers():
    """The cantools fallback the codec keeps (a DBC whose hot layout differed): same results."""
    fast, slow = Codec(), Codec()
    slow.packers, slow._sensor_enc, slow._encoder_enc, slow._actuator_decode = {}, {}, {}, None
    rng = random.Random(11)
    for _ in range(200):
        counts = [rng.choice([rng.randint(0, 4095), 5000, math.nan]) for _ in range(rng.randint(1, 9))]
        tick = rng.randint(0, 1 << 20)
        assert fast.hil_sensor_payloads(tick, counts) == slow.hil_sensor_payloads(tick, counts)
        enc = [rng.randint(-3_000_000, 3_000_000) for _ in range(rng.randint(1, 8))]
        assert fast.hil_encoder_payloads(tick, enc) == slow.hil_encoder_payloads(tick, enc)
        for m in DB.messages:
            d = bytes(rng.getrandbits(8) for _ in range(m.length))
            a, b = fast.decode_raw(m.frame_id, d), slow.decode_raw(m.frame_id, d)
            assert (a is None and b is None) or (a[0] == b[0] and _typed(a[1]) == _typed(b[1]))
        d = bytes(rng.getrandbits(8) for _ in range(8))
        assert _typed(fast.decode_actuator(d)) == _typed(slow.decode_actuator(d))
    assert fast.adc_saturated == slow.adc_saturated > 0
