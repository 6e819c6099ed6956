"""CAN traces of lockstep runs, read back as a CAN engineer would.

A short lockstep exchange with fw_emu (the firmware link and open_bus(can_log=...), no
simulator), a run_hil run and ``softloop run --can-log`` each leave a trace; it is decoded with
``cantools decode protocol/softloop.dbc < run.log`` (candump -L text) or, for .asc / .blf, read
with python-can's can.LogReader and decoded frame by frame with the DBC through cantools.
Every frame must decode, and the counts both ways must match the run's own counters: the
firmware's heartbeats and LINK_STATUS reports, one HIL_SENSOR out and one HIL_ACTUATOR back per
tick, and the firmware's RX_OK -- its count of the frames it accepted -- against the host's
frames before each LINK_STATUS.
"""

from __future__ import annotations

import collections
import re
import subprocess
import sys
import time

import can
import pytest

from host.errors import OutputError
from host.protocol.bus import open_bus
from host.protocol.dbc import DBC_PATH, load_db
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

TICKS = 1100  # one LINK_STATUS (every 1000 ms) and eleven FW_HEARTBEATs (every 100 ms)


def _lockstep(transport: str, log, ticks: int = TICKS, interrupt_at: int | None = None):
    """A lockstep exchange with fw_emu, traced into ``log`` with the simulated time; returns the
    FirmwareLink and the trace (closed)."""
    with Emulator(transport, lockstep=True) as emu:
        k = [0]
        bus = open_bus(transport, emu.path, can_log=log, clock=lambda: k[0] * 1e-3)
        trace = bus.can_trace
        try:
            fw = FirmwareLink(bus)
            fw.set_param("PID_KP", 3e-5)
            fw.heartbeat()
            fw.set_mode("pressure")
            fw.set_setpoints([30e3, 0.0])
            for i in range(1, ticks + 1):
                k[0] = i
                if i == interrupt_at:
                    raise KeyboardInterrupt
                if i % 100 == 0:
                    fw.heartbeat()
                fw.lockstep_tick(i, [410, 410])
        finally:
            bus.shutdown()
    assert trace.closed
    return fw, trace


def read_trace(path) -> list[tuple[float, bool, str, dict]]:
    """``(timestamp, is_rx, message name, signals)`` per frame of an .asc / .blf / .log trace,
    read with can.LogReader and decoded with the DBC (strict: a frame that does not decode
    raises)."""
    db = load_db()
    out = []
    # an .asc trace holds its start date in its header and times relative to it
    reader = (can.ASCReader(str(path), relative_timestamp=False) if str(path).endswith(".asc")
              else can.LogReader(str(path)))
    for m in reader:
        msg = db.get_message_by_frame_id(m.arbitration_id)
        out.append((m.timestamp, m.is_rx, msg.name, db.decode_message(m.arbitration_id, bytes(m.data))))
    return out


def cantools_decode(path) -> list[tuple[bool, str]]:
    """``cantools decode protocol/softloop.dbc < path`` exactly as typed on a shell; returns
    ``(is_rx, message name)`` per frame. Fails on a frame cantools does not decode (it prints
    "Unknown frame id ..." or the decode error after the frame's ``::``)."""
    with open(path) as f:
        out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(DBC_PATH)], stdin=f,
                             capture_output=True, text=True, check=True).stdout
    db = load_db()
    lines = out.splitlines()
    frames = []
    i = 0
    while i < len(lines):
        m = re.fullmatch(r"\(\d+\.\d+\) \S+ ([0-9A-F]{3})#([0-9A-F]*) ([TR]) ::(.*)", lines[i])
        assert m, f"not a candump -L frame line: {lines[i]!r}"
        assert m.group(4) == "", f"cantools did not decode: {lines[i]!r}"
        name = re.fullmatch(r"(\w+)\(", lines[i + 1]).group(1)
        assert name == db.get_message_by_frame_id(int(m.group(1), 16)).name
        frames.append((m.group(3) == "R", name))
        i += 2
        while i < len(lines) and not lines[i].startswith("("):  # the signals, then ")"
            i += 1
    return frames


def _check_counts(frames, fw, trace, ticks):
    """frames: (is_rx, name, signals or None) in file order."""
    n = collections.Counter((rx, name) for rx, name, _ in frames)
    assert sum(not rx for rx, _, _ in frames) == trace.tx
    assert sum(rx for rx, _, _ in frames) == trace.rx
    assert n[(True, "FW_HEARTBEAT")] == fw.tm.heartbeats
    assert n[(True, "LINK_STATUS")] == fw.tm.link_status_count >= 1
    # two chambers: one HIL_SENSOR frame a tick, sent again on a retransmit; one HIL_ACTUATOR back
    assert n[(False, "HIL_SENSOR")] == ticks + fw.retransmits
    assert n[(True, "HIL_ACTUATOR")] == ticks if fw.retransmits == 0 else n[(True, "HIL_ACTUATOR")] >= ticks
    assert n[(False, "HOST_HEARTBEAT")] == 1 + ticks // 100
    assert n[(False, "PARAM_SET")] == 1 + fw.param_retries
    assert n[(True, "PARAM_VALUE")] >= 1
    # the firmware's RX_OK: the frames it accepted, so every host frame before its LINK_STATUS
    # but the HIL_SENSOR whose handler ran that tick (counted once the handler returns)
    sent = 0
    checked = 0
    for rx, name, sig in frames:
        if not rx:
            sent += 1
        elif name == "LINK_STATUS" and sig is not None:
            assert sig["RX_OK"] == (sent - 1) % (1 << 24)
            assert sig["RX_DROPPED"] == 0
            checked += 1
    return checked


@pytest.mark.parametrize("transport,suffix", [("serial-socket", ".log"), ("serial-socket", ".asc"),
                                              ("serial-socket", ".blf"), ("slcan", ".log"), ("slcan", ".blf")])
def test_lockstep_trace_decodes_and_counts_both_ways(tmp_path, transport, suffix):
    log = tmp_path / f"run{suffix}"
    wall0 = time.time()
    fw, trace = _lockstep(transport, log)
    assert trace.tx > TICKS and trace.rx > TICKS
    frames = read_trace(log)
    assert _check_counts([(rx, name, sig) for _, rx, name, sig in frames], fw, trace, TICKS) == fw.tm.link_status_count
    # timestamps: the wall clock at the start, advancing with the simulated time (1 ms a tick)
    first = {}
    for t, rx, name, sig in frames:
        if name == "HIL_SENSOR":
            first.setdefault(sig["TICK"], t)  # a retransmitted tick keeps its first time
    sensor_t = [first[k] for k in sorted(first)]
    assert len(sensor_t) == TICKS
    assert 0.0 <= frames[0][0] - wall0 < 600.0  # a date of this run, not 1970
    # (each timestamp is written to the microsecond: a step is 1 ms within two roundings)
    assert all(abs((b - a) - 1e-3) <= 2.1e-6 for a, b in zip(sensor_t, sensor_t[1:]))
    assert sensor_t[-1] - sensor_t[0] == pytest.approx((TICKS - 1) * 1e-3, abs=1e-5)
    if suffix == ".log":  # the command line a CAN engineer types
        decoded = cantools_decode(log)
        assert len(decoded) == len(frames)
        assert decoded == [(rx, name) for _, rx, name, _ in frames]


def test_interrupted_run_leaves_a_whole_trace(tmp_path):
    """A run stopped by Ctrl-C: the bus's shutdown (in the caller's finally) writes the rest and
    closes the file; every frame up to the interrupt is in it and decodes."""
    for suffix in (".blf", ".asc", ".log"):
        log = tmp_path / f"cut{suffix}"
        with pytest.raises(KeyboardInterrupt):
            _lockstep("serial-socket", log, interrupt_at=300)
        frames = read_trace(log)
        acts = [f for f in frames if f[2] == "HIL_ACTUATOR"]
        assert len(acts) >= 299 and acts[-1][3]["TICK"] == 299, suffix
        if suffix == ".asc":
            assert log.read_text().rstrip().endswith("End TriggerBlock")


def test_no_trace_leaves_the_bus_untouched():
    """Tracing off costs nothing: open_bus returns the bus with its own methods."""
    with Emulator("serial-socket", lockstep=True) as emu:
        bus = open_bus("serial-socket", emu.path)
        try:
            assert not hasattr(bus, "can_trace")
            for name in ("send", "recv", "send_frame", "recv_frame", "shutdown"):
                assert name not in vars(bus), name
        finally:
            bus.shutdown()


def test_bad_trace_path_is_refused_before_the_link_opens(tmp_path):
    with pytest.raises(OutputError, match=r"\.asc.*\.blf.*\.log"):
        open_bus("serial", "/nonexistent/tty", can_log=tmp_path / "run.txt")  # no LinkError: checked first
    (tmp_path / "file").write_text("")
    bus_name = "softloop-test-trace"
    with pytest.raises(OutputError, match="cannot write the CAN log"):
        open_bus("virtual", bus_name, can_log=tmp_path / "file" / "run.asc")  # a folder under a file


def test_virtual_bus_trace_both_ways(tmp_path):
    """Any python-can bus is traced the same way: here python-can's in-process virtual bus."""
    log = tmp_path / "v.log"
    chan = "softloop-test-trace-both-ways"
    host = open_bus("virtual", chan, can_log=log)
    peer = can.Bus(interface="virtual", channel=chan)
    try:
        db = load_db()
        hb = db.get_message_by_name("HOST_HEARTBEAT")
        fwh = db.get_message_by_name("FW_HEARTBEAT")
        for i in range(5):
            host.send(can.Message(arbitration_id=hb.frame_id, data=hb.encode({"SEQ": i}), is_extended_id=False))
            got = peer.recv(1.0)
            assert got is not None and hb.decode(got.data)["SEQ"] == i
            peer.send(can.Message(arbitration_id=fwh.frame_id, is_extended_id=False, data=fwh.encode(
                {"STATE": 1, "N_CHAMBERS": 2, "SEQ": i, "FAULT_BITS": 0, "BOOT_ID": 7, "UPTIME_MS": 100 * i})))
            back = host.recv(1.0)
            assert back is not None and fwh.decode(back.data)["SEQ"] == i
    finally:
        host.shutdown()
        peer.shutdown()
    decoded = cantools_decode(log)
    assert decoded == [(False, "HOST_HEARTBEAT"), (True, "FW_HEARTBEAT")] * 5


def _frames_of(path):
    if str(path).endswith(".log"):
        names = cantools_decode(path)
        sigs = [sig for _, _, _, sig in read_trace(path)]
        return [(rx, name, sig) for (rx, name), sig in zip(names, sigs)]
    return [(rx, name, sig) for _, rx, name, sig in read_trace(path)]


def _check_run(frames, m):
    n = collections.Counter((rx, name) for rx, name, _ in frames)
    assert n[(True, "FW_HEARTBEAT")] == m["fw_heartbeats"]
    # planar arm, two chambers: one HIL_SENSOR a tick (again on a retransmit), one HIL_ACTUATOR back
    ticks = {sig["TICK"] for rx, name, sig in frames if name == "HIL_SENSOR"}
    assert {sig["TICK"] for rx, name, sig in frames if name == "HIL_ACTUATOR"} == ticks
    assert len(ticks) >= 1000 * m["duration_s"]
    assert n[(False, "HIL_SENSOR")] == len(ticks) + m["lockstep_retransmits"]
    sent, last_ok = 0, None
    for rx, name, sig in frames:
        if not rx:
            sent += 1
        elif name == "LINK_STATUS":
            assert sig["RX_OK"] == (sent - 1) % (1 << 24)
            last_ok = sig["RX_OK"]
    assert last_ok == m["fw_rx_ok"]  # the run's own counter: the last LINK_STATUS it heard


def test_run_hil_leaves_a_trace(tmp_path):
    from host.loop.runner import RunConfig, run_hil

    log = tmp_path / "run.log"
    res = run_hil(RunConfig(robot="planar_arm", link="serial-socket", duration_s=1.0, can_log=str(log)))
    m = res.metrics
    assert m["frames_dropped"] == 0
    _check_run(_frames_of(log), m)


def test_run_hil_interrupted_leaves_a_readable_trace(tmp_path):
    from host.loop.program import StepSine
    from host.loop.runner import RunConfig, run_hil

    log = tmp_path / "cut.blf"
    step = StepSine(2)

    def program(t):
        if t >= 0.3:
            raise KeyboardInterrupt
        return step(t)

    with pytest.raises(KeyboardInterrupt):
        run_hil(RunConfig(robot="planar_arm", link="serial-socket", duration_s=2.0, program=program,
                          can_log=str(log)))
    frames = read_trace(log)
    ticks = [sig["TICK"] for _, rx, name, sig in frames if name == "HIL_ACTUATOR"]
    assert len(ticks) >= 290 and ticks == sorted(ticks)


def test_softloop_run_can_log_decodes_with_cantools(tmp_path):
    """``softloop run ... --can-log run.log`` then ``cantools decode protocol/softloop.dbc <
    run.log``: every frame decodes, and the counts match the run's metrics."""
    import json

    log = tmp_path / "run.log"
    r = subprocess.run([sys.executable, "-m", "host.cli", "run", "--robot", "planar_arm", "--link", "serial-socket",
                        "--duration", "1", "--out", str(tmp_path / "out"), "--can-log", str(log), "--json",
                        "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert m["frames_dropped"] == 0
    _check_run(_frames_of(log), m)
