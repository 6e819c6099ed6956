"""Fault injection on the link: line noise at three rates on both pty links, a lost parameter
upload, a duplicated and a reordered lockstep frame, NaN and out-of-range sensor values, and a
firmware reboot under a running host. Each test asserts the safe outcome and what the user is
told. The noise comes from tests/fault_link_proxy.py, a relay between the host and fw_emu's pty
(local only, bounded in time)."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import can
import pytest

from host.errors import FirmwareRebooted, LinkError
from host.loop.runner import RunConfig, run_hil
from host.protocol.bus import open_bus
from host.protocol.codec import Codec
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

PROXY = Path(__file__).with_name("fault_link_proxy.py")
STEP_KPA = 30.0
FAULT_NAMES = {"HIL_SEQUENCE": 5, "SENSOR_RANGE": 3}


def step30(t):
    return [STEP_KPA * 1e3 if t >= 0.3 else 0.0, 0.0]


def _link_spec(transport: str, path: str) -> str:
    return f"serial:{path}" if transport == "serial" else f"can:slcan:{path}"


class Noisy:
    """fw_emu in lockstep behind the noise proxy; ``link`` is the --link of the proxy's end."""

    def __init__(self, transport: str, rate: float, seed: int = 1):
        self.emu = Emulator(transport, lockstep=True)
        self.proxy = subprocess.Popen([sys.executable, str(PROXY), self.emu.path, str(rate), str(seed), "120"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                      text=True)
        self.link = _link_spec(transport, self.proxy.stdout.readline().strip())
        self.garbage = None

    def close(self):
        self.proxy.stdin.close()
        out = self.proxy.stderr.read().split()
        self.proxy.wait(timeout=10)
        self.emu.stop()
        self.garbage = tuple(int(x) for x in out[-2:]) if len(out) >= 2 else None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ------------------------------------------------------------------------------------------
# Line noise
# ------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clean_run():
    """The reference: the same run with no noise (through the proxy, at rate 0)."""
    with Noisy("serial", 0.0) as n:
        r = run_hil(RunConfig(link=n.link, duration_s=1.0, program=step30))
    return r


@pytest.mark.parametrize("transport", ["serial", "slcan"])
@pytest.mark.parametrize("rate", [2_000, 20_000, 200_000])
def test_noise_on_the_line_costs_no_run(transport, rate, clean_run):
    # Before the leading delimiters 6 of 6 such runs died (LinkError in the parameter upload on
    # serial, python-can's ValueError on a noise line on slcan; LockstepTimeout when the noise
    # began after the upload).
    with Noisy(transport, rate) as n:
        r = run_hil(RunConfig(link=n.link, duration_s=1.0, program=step30))
    m, ref = r.metrics, clean_run.metrics
    assert n.garbage[0] > 0 and n.garbage[1] > 0  # noise reached both ends
    # the same end state as the clean run: still in PRESSURE, no fault, holding the step
    assert m["final_state"] == ref["final_state"] == "PRESSURE"
    assert m["faults"] == ref["faults"] == []
    # the last 0.2 s hold 30 kPa within the 2 % band of tests/test_hil_e2e.py on the true pressure
    tail = [p for t, p in zip(r.log["t"], r.log["p_0"]) if t >= 0.8]
    assert max(abs(p - STEP_KPA * 1e3) for p in tail) < 0.02 * STEP_KPA * 1e3
    # the noise was seen and survived: the firmware resynchronised (LINK_STATUS.RESYNC) and so did
    # the host; the clean run had none
    assert ref["fw_resync"] == 0 and ref["host_resync"] == 0
    assert m["fw_resync"] > 0
    assert m["host_resync"] > 0
    # Noise lands between frames, so the leading delimiter saves every frame on serial (0
    # retransmits measured at all three rates). slcan has no CRC and one-letter commands: a noise
    # line that is exactly "C" closes the channel (measured: 2-6 retransmits per 1.5 s run at
    # 2 kB/s, where the proxy writes many one-byte bursts; 0 with the byte 'C' taken out of the
    # noise), and each costs one lockstep timeout before the host re-opens it (O) and resends
    assert m["lockstep_retransmits"] <= (3 if transport == "serial" else 12)
    assert m["param_retries"] <= (3 if transport == "serial" else 12)


class _DropFirst:
    """Wraps a bus: the first message with id ``drop_id`` is corrupted on the wire (serial: one
    byte of its frame flipped, so its CRC fails; slcan: a non-hex digit), as a noise burst
    hitting that frame would."""

    def __init__(self, bus, drop_id: int):
        self._bus, self._id, self.dropped = bus, drop_id, 0

    def send(self, msg, timeout=None):
        if msg.arbitration_id == self._id and not self.dropped:
            self.dropped += 1
            if hasattr(self._bus, "send_raw"):
                from host.protocol.framing import encode_frame

                w = bytearray(encode_frame(msg.arbitration_id, bytes(msg.data), 0xEE))
                w[3] ^= 0x40
                self._bus.send_raw(bytes(w))
            else:
                self._bus.serialPortOrig.write(b"\rt" + f"{msg.arbitration_id:03X}".encode() + b"8ZZ\r")
            return
        self._bus.send(msg, timeout)

    def __getattr__(self, name):
        return getattr(self._bus, name)


def test_lost_mode_command_is_sent_again(monkeypatch):
    # Before: the runner sent MODE_CMD PRESSURE once; lost on the wire, the firmware stayed in
    # IDLE and the run became a quiet idle hold (final state IDLE, pressure 0). The runner now
    # confirms the mode from FW_HEARTBEAT.STATE and sends it again.
    real = FirmwareLink.send
    lost = []

    def send(self, name, **signals):
        if name == "MODE_CMD" and not lost:
            lost.append(signals["MODE"])  # the first MODE_CMD never reaches the firmware
            return
        real(self, name, **signals)

    monkeypatch.setattr(FirmwareLink, "send", send)
    with Emulator("serial", lockstep=True) as emu:
        r = run_hil(RunConfig(link=f"serial:{emu.path}", duration_s=1.0, program=step30))
    m = r.metrics
    assert lost == [2]  # MODE_CMD PRESSURE
    # resent once, at the second heartbeat that still said IDLE (0.2 s), before the 0.3 s step
    assert m["mode_resends"] == 1
    assert m["final_state"] == "PRESSURE" and m["faults"] == []
    tail = [p for t, p in zip(r.log["t"], r.log["p_0"]) if t >= 0.8]
    assert max(abs(p - STEP_KPA * 1e3) for p in tail) < 0.02 * STEP_KPA * 1e3


@pytest.mark.parametrize("transport", ["serial", "slcan"])
def test_lost_param_set_is_sent_again(transport):
    # Before: set_param had no retry, and a PARAM_SET lost to noise aborted the run with
    # "no PARAM_VALUE answer".
    codec = Codec()
    with Emulator(transport, lockstep=True) as emu:
        bus = open_bus(transport, emu.path)
        try:
            wrapped = _DropFirst(bus, codec.id["PARAM_SET"])
            fw = FirmwareLink(wrapped, codec)
            assert fw.set_param("PID_KP", 3e-5) == pytest.approx(3e-5, rel=1e-6)  # float32 round trip
            assert wrapped.dropped == 1 and fw.param_retries == 1
            assert fw.get_param("PID_KP") == pytest.approx(3e-5, rel=1e-6)
            assert fw.param_retries == 1  # the read needed no retry
        finally:
            bus.shutdown()


def test_param_set_that_is_never_answered_is_a_clear_error():
    bus = can.Bus(interface="virtual", channel="fault_link_silent", receive_own_messages=False)
    try:
        fw = FirmwareLink(bus, Codec())
        with pytest.raises(LinkError, match=r"no PARAM_VALUE answer for parameter id 0 within 0.05 s, 3 tries"):
            fw.set_param("N_CHAMBERS", 2, timeout=0.05, retries=2)
        assert fw.param_retries == 2
    finally:
        bus.shutdown()


# ------------------------------------------------------------------------------------------
# Duplicated and reordered lockstep frames
# ------------------------------------------------------------------------------------------


def _lockstep(transport="serial"):
    emu = Emulator(transport, lockstep=True)
    bus = open_bus(transport, emu.path)
    return emu, bus, FirmwareLink(bus, Codec())


def _run_ticks(fw, ticks, counts=(800, 800)):
    out = None
    for k in ticks:
        if k % 100 == 0:
            fw.heartbeat()  # 10 Hz, as the runner
        out = fw.lockstep_tick(k, list(counts))
    return out


def test_duplicated_lockstep_frame_is_answered_again_not_run_twice():
    emu, bus, fw = _lockstep()
    try:
        fw.heartbeat()
        _run_ticks(fw, range(1, 121))
        first = fw.lockstep_tick(120, [800, 800])
        again = [fw.lockstep_tick(120, [3000, 3000]) for _ in range(3)]  # other counts: ignored
        assert again == [first] * 3
        _run_ticks(fw, range(121, 351))
        tm = fw.tm
        # 350 ticks ran, not 353: the heartbeat's uptime is the firmware's tick count (100 ms
        # heartbeat period: the last at tick 300), and nothing was flagged
        assert tm.uptime_ms == 300
        assert tm.faults == [] and tm.state == "IDLE"
        assert fw.retransmits == 0
    finally:
        bus.shutdown()
        emu.stop()


@pytest.mark.parametrize("order", ["skipped", "reordered"])
def test_out_of_order_lockstep_frame_faults_and_vents(order):
    emu, bus, fw = _lockstep()
    try:
        fw.heartbeat()
        fw.set_mode("pressure")
        fw.set_setpoints([20e3, 0.0])
        _run_ticks(fw, range(1, 50))
        if order == "skipped":
            inlet, exhaust = fw.lockstep_tick(51, [800, 800])
            bad = 51
        else:  # 51 before 50
            fw.lockstep_tick(51, [800, 800])
            inlet, exhaust = fw.lockstep_tick(50, [800, 800])
            bad = 51
        _run_ticks(fw, range(52, 160))
        inlet, exhaust = fw.lockstep_tick(160, [800, 800])
        # the user is told: a FAULT frame HIL_SEQUENCE naming the first tick out of order, and
        # FAULT in the heartbeat; the safe outcome: inlets shut, exhausts open the whole tick
        seq = [f for f in fw.tm.faults if f["code"] == FAULT_NAMES["HIL_SEQUENCE"]]
        assert len(seq) == 1 and seq[0]["name"] == "HIL_SEQUENCE" and seq[0]["value"] == bad
        assert fw.tm.state == "FAULT"
        assert inlet == [0, 0] and exhaust == [1000, 1000]
    finally:
        bus.shutdown()
        emu.stop()


# ------------------------------------------------------------------------------------------
# NaN and out-of-range values
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("bad", [float("nan"), 5000.0, -3.0])
def test_nan_and_out_of_range_adc_saturate_and_the_firmware_faults(bad):
    # Before: int(nan) raised ValueError out of the loop (and an out-of-range count was encoded
    # unchecked). Now the count saturates as a real ADC does and the firmware's band check trips.
    emu, bus, fw = _lockstep()
    try:
        fw.heartbeat()
        fw.set_mode("pressure")
        _run_ticks(fw, range(1, 20))
        fw.lockstep_tick(20, [bad, 800])
        assert fw.codec.adc_saturated == 1
        _run_ticks(fw, range(21, 130))  # through the next heartbeat
        # the user is told: SENSOR_RANGE latched (heartbeat FAULT_BITS) and a FAULT frame on
        # chamber 0 with the count read. NaN and -3 read the bottom rail, 0 counts (below
        # ADC_MIN_COUNTS 204); 5000 reads the top rail, 4095 (above ADC_MAX_COUNTS 3891). 4095
        # would convert to 776 kPa, above the 655 kPa cap, but a reading outside the band says
        # nothing about the pressure: SENSOR_RANGE alone, no OVERPRESSURE
        bits = fw.tm.fault_bits
        assert bits == 1 << (FAULT_NAMES["SENSOR_RANGE"] - 1)
        rail = 4095 if bad > 0 else 0
        assert [(f["name"], f["chamber"], f["value"]) for f in fw.tm.faults] == [("SENSOR_RANGE", 0, rail)]
        assert fw.tm.state == "FAULT"
        inlet, exhaust = fw.lockstep_tick(130, [800, 800])
        assert inlet == [0, 0] and exhaust == [1000, 1000]  # vented
    finally:
        bus.shutdown()
        emu.stop()


def test_adc_counts_saturate_at_the_signal_rails():
    c = Codec()
    lo, hi = c.adc_range
    assert (lo, hi) == (0, 4095)
    payloads = c.hil_sensor_payloads(7, [float("nan"), -5, 5000, float("inf"), float("-inf"), 1234.7])
    got = []
    for p in payloads:
        s = c.message("HIL_SENSOR").decode(p, decode_choices=False, scaling=False)
        got += [s[k] for k in sorted(s) if k.startswith("ADC_")]
    assert got == [0, 0, 4095, 4095, 0, 1234]
    assert c.adc_saturated == 5


def test_nonfinite_or_out_of_range_measurement_is_not_sent():
    bus = can.Bus(interface="virtual", channel="fault_link_meas", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="fault_link_meas", receive_own_messages=False)
    try:
        fw = FirmwareLink(bus, Codec())
        fw.send_measurement([float("nan"), 0.1, 0.2, 0.3, 9.0, 0.0, 0.4, float("inf"), 0.5])
        got = []
        while (m := rx.recv(timeout=0.2)) is not None:
            got.append(fw.codec.decode(m)[1])
        # pairs 0 (NaN), 2 (9 m > 8 m) and 3 (inf) are skipped; 1 and 4 are sent
        assert [int(s["INDEX"]) for s in got] == [1, 4]
        assert got[0]["Y_2"] == pytest.approx(0.2, abs=1e-6) and got[1]["Y_8"] == pytest.approx(0.5, abs=1e-6)
        assert fw.measurements_skipped == 3
    finally:
        bus.shutdown()
        rx.shutdown()


# ------------------------------------------------------------------------------------------
# Firmware reboot under a running host
# ------------------------------------------------------------------------------------------


def _emu_handles_sigusr1() -> bool:
    src = Path(__file__).resolve().parents[1] / "firmware" / "src" / "hal" / "host" / "main_emu.c"
    return "SIGUSR1" in src.read_text()


@pytest.mark.parametrize("transport", ["serial", "slcan"])
def test_firmware_reboot_stops_the_run_with_a_clear_error(transport, monkeypatch):
    assert _emu_handles_sigusr1(), "fw_emu has no soft reboot on SIGUSR1"
    import host.loop.session as session_mod  # the session opens the bus

    sent: list = []  # (id, rebooted already seen)
    seen = {}

    real_open = session_mod.open_bus

    def recording_open(tr, target):
        bus = real_open(tr, target)
        send, send_frame = bus.send, getattr(bus, "send_frame", None)
        bus.send = lambda msg, timeout=None: (sent.append((msg.arbitration_id, bool(seen))), send(msg, timeout))[1]
        if send_frame is not None:
            bus.send_frame = lambda i, d: (sent.append((i, bool(seen))), send_frame(i, d))[1]
        return bus

    real_check = FirmwareLink._check_reboot

    def check(self, prev, boot_id, uptime_ms):
        try:
            real_check(self, prev, boot_id, uptime_ms)
        except FirmwareRebooted:
            seen.setdefault("t", self.now_s)
            seen["fw"] = self
            raise

    monkeypatch.setattr(session_mod, "open_bus", recording_open)
    monkeypatch.setattr(FirmwareLink, "_check_reboot", check)
    with Emulator(transport, lockstep=True) as emu:
        kicked = {}

        def prog(t):
            if t >= 0.5 and not kicked:
                kicked["t"] = t
                os.kill(emu.proc.pid, signal.SIGUSR1)
            return step30(t)

        with pytest.raises(FirmwareRebooted) as e:
            run_hil(RunConfig(link=_link_spec(transport, emu.path), duration_s=2.0, program=prog))
        assert emu.alive()  # a soft reboot, not a crash
    msg = str(e.value)
    old, new = e.value.old, e.value.new
    assert old[0] != 0 and new[0] != 0 and old[0] != new[0]  # BOOT_ID never 0 once booted
    assert new[1] < old[1]  # uptime back near 0
    assert f"boot id {old[0]} -> {new[0]}" in msg and "default parameters" in msg
    assert "\n" not in msg  # the CLI prints it as one line
    # seen at the first heartbeat after the reboot: one heartbeat period (0.1 s) after the signal,
    # plus the ticks the signal takes to be handled (bounded by a second heartbeat period)
    assert 0.0 < seen["t"] - kicked["t"] <= 0.2
    tm = seen["fw"].tm
    assert len(tm.reboots) == 1 and tm.reboots[0]["new_boot_id"] == new[0]
    assert tm.state == "IDLE"  # what the rebooted board reports: no active mode
    sp_ids = {Codec().id["PRESSURE_SETPOINT"], Codec().id["PARAM_SET"]}
    after = [i for i, late in sent if late]
    assert not [i for i in after if i in sp_ids]  # nothing commanded the unparameterised board
    mode = Codec().id["MODE_CMD"]
    assert after == [mode]  # only the VENT


def _heartbeat(codec, boot_id, uptime_ms, seq=0, state=2):
    m = codec.encode("FW_HEARTBEAT", STATE=state, N_CHAMBERS=2, SEQ=seq, FAULT_BITS=0, BOOT_ID=boot_id,
                     UPTIME_MS=uptime_ms)
    return m.arbitration_id, bytes(m.data)


def test_reboot_detection_rules():
    bus = can.Bus(interface="virtual", channel="fault_link_reboot", receive_own_messages=False)
    rx = can.Bus(interface="virtual", channel="fault_link_reboot", receive_own_messages=False)
    try:
        c = Codec()
        fw = FirmwareLink(bus, c)
        fw.handle_raw(*_heartbeat(c, 0, 5000))
        with pytest.raises(FirmwareRebooted, match=r"uptime 5000 ms -> 100 ms"):
            fw.handle_raw(*_heartbeat(c, 0, 100))  # no boot id: uptime going back is a reboot
        fw = FirmwareLink(bus, c)
        fw.handle_raw(*_heartbeat(c, 0, 2**32 - 50))
        fw.handle_raw(*_heartbeat(c, 0, 50))  # a 2^32 ms wrap (49.7 days) is not
        fw.handle_raw(*_heartbeat(c, 7, 150))
        fw.handle_raw(*_heartbeat(c, 7, 250))  # the same boot id: nothing
        assert fw.tm.reboots == [] and fw.rebooted is None
        with pytest.raises(FirmwareRebooted, match=r"boot id 7 -> 9.*default parameters"):
            fw.handle_raw(*_heartbeat(c, 9, 300, state=1))  # a new boot id, even with uptime on
        assert fw.tm.reboots[0]["old_boot_id"] == 7 and fw.tm.state == "IDLE"
        # from now on nothing but a vent (or idle) reaches the board
        for call in (lambda: fw.set_setpoints([1e4, 0.0]), lambda: fw.set_mode("pressure"),
                     lambda: fw.set_param("PID_KP", 1e-5), lambda: fw.heartbeat(),
                     lambda: fw.lockstep_tick(1, [800, 800])):
            with pytest.raises(FirmwareRebooted):
                call()
        fw.set_mode("vent")
        got = [rx.recv(timeout=0.2) for _ in range(2)]
        assert got[1] is None and c.decode(got[0]) == ("MODE_CMD", {"MODE": 1})
    finally:
        bus.shutdown()
        rx.shutdown()
