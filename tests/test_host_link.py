"""Host link layer: link specs, the DBC codec, set-point programs, the lockstep client against
fw_emu with no simulator, and parameters over both transports."""

from __future__ import annotations

import math

import pytest

from host.errors import LinkError, SoftLoopError
from host.loop.program import CsvProgram, StepSine
from host.protocol.bus import open_bus, parse_link
from host.protocol.codec import Codec
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink


def test_parse_link_forms():
    assert parse_link("slcan").emulated and parse_link("serial").emulated
    s = parse_link("socketcan:vcan0")
    assert (s.transport, s.target, s.emulated) == ("socketcan", "vcan0", True)
    s = parse_link("serial:/dev/ttyACM0")
    assert (s.transport, s.target, s.emulated) == ("serial", "/dev/ttyACM0", False)
    s = parse_link("can:slcan:/dev/ttyUSB0")
    assert (s.transport, s.target, s.emulated) == ("slcan", "/dev/ttyUSB0", False)
    # can:kvaser:0 was refused here before issue 16: any python-can interface is a link now
    # (test_parse_link_any_python_can_interface)
    for bad in ("", "can:", "can:kvaser", "can:kvaser:", "serial:", "socketcan:"):
        with pytest.raises(LinkError):
            parse_link(bad)


@pytest.mark.parametrize("spec,transport,target", [
    ("can:pcan:PCAN_USBBUS1", "can:pcan", "PCAN_USBBUS1"),
    ("can:kvaser:0", "can:kvaser", "0"),
    ("can:gs_usb:0", "can:gs_usb", "0"),
    ("can:vector:0,app_name=CANalyzer", "can:vector", "0,app_name=CANalyzer"),
    ("can:serial:/dev/ttyUSB0", "can:serial", "/dev/ttyUSB0"),  # python-can's serial, not SoftLoop's
    ("can:virtual:bench", "virtual", "bench"),
    ("can:socketcan:can0", "socketcan", "can0"),
    ("can:no_such_interface:1", "can:no_such_interface", "1"),  # python-can decides when it opens
])
def test_parse_link_any_python_can_interface(spec, transport, target):
    s = parse_link(spec)
    assert (s.transport, s.target, s.emulated) == (transport, target, False)
    if transport.startswith("can:"):
        assert s.label == spec


def test_parse_link_refuses_a_malformed_can_link():
    for bad in ("can:pcan", "can:pcan:", "can::0", "can:p can:0", "can:pcan:,bitrate=1"):
        with pytest.raises(LinkError, match="can:INTERFACE:CHANNEL"):
            parse_link(bad)


def test_virtual_can_link_both_ways():
    """can:virtual:NAME (python-can's in-process bus, no network): the host's firmware link talks
    to a peer on the same channel -- a PARAM_GET out and its PARAM_VALUE back, FW_HEARTBEATs in."""
    import threading

    import can

    spec = parse_link("can:virtual:softloop-test-link-both-ways")
    bus = open_bus(spec.transport, spec.target)
    peer = can.Bus(interface="virtual", channel=spec.target)
    codec = Codec()
    stop = threading.Event()
    seen = []

    def board():  # answers every PARAM_GET with the id times 10 and sends a heartbeat
        seq = 0
        while not stop.is_set():
            msg = peer.recv(0.05)
            if msg is None:
                continue
            name, sig = codec.decode(msg)
            seen.append(name)
            if name == "PARAM_GET":
                peer.send(codec.encode("PARAM_VALUE", ID=sig["ID"], STATUS=0, VALUE=10.0 * sig["ID"]))
                peer.send(codec.encode("FW_HEARTBEAT", STATE=1, N_CHAMBERS=2, SEQ=seq, FAULT_BITS=0,
                                       BOOT_ID=3, UPTIME_MS=100 * seq))
                seq += 1

    t = threading.Thread(target=board, daemon=True)
    t.start()
    try:
        fw = FirmwareLink(bus, codec)
        assert fw.get_param("PID_KP") == 10.0 * codec.param_ids["PID_KP"]
        assert fw.get_param("CAP_PA_0") == 10.0 * codec.param_ids["CAP_PA_0"]
        fw.heartbeat()
        fw.drain(0.2)
        assert fw.tm.state == "IDLE" and fw.tm.heartbeats == 2 and fw.tm.boot_id == 3
    finally:
        stop.set()
        t.join(2.0)
        bus.shutdown()
        peer.shutdown()
    assert seen == ["PARAM_GET", "PARAM_GET", "HOST_HEARTBEAT"]


def test_missing_python_can_interface_fails_with_python_cans_message():
    """can:pcan:PCAN_USBBUS1 with no PCAN driver (or no adapter): a LinkError that carries what
    python-can said, not a traceback."""
    import can

    try:
        can.Bus(interface="pcan", channel="PCAN_USBBUS1", bitrate=1_000_000).shutdown()
    except Exception as e:  # noqa: BLE001 - whatever python-can raises here
        said = str(e)
    else:
        pytest.skip("a PCAN adapter is attached")
    spec = parse_link("can:pcan:PCAN_USBBUS1")
    with pytest.raises(LinkError) as exc:
        open_bus(spec.transport, spec.target)
    assert said in str(exc.value) and "'pcan'" in str(exc.value) and "PCAN_USBBUS1" in str(exc.value)
    with pytest.raises(LinkError, match='Unknown interface type "no_such_interface"'):
        open_bus(*(lambda s: (s.transport, s.target))(parse_link("can:no_such_interface:0")))
    with pytest.raises(LinkError, match="KEY=VALUE"):
        open_bus("can:pcan", "PCAN_USBBUS1,bitrate")


def test_cli_run_on_a_missing_interface_exits_1_with_python_cans_message(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "host.cli", "run", "--link", "can:pcan:PCAN_USBBUS1",
                        "--duration", "0.5", "--out", str(tmp_path / "run")], capture_output=True, text=True)
    assert r.returncode == 1, r.stderr
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot open CAN interface 'pcan' channel 'PCAN_USBBUS1' with python-can" in lines[0]


def test_codec_param_ids_come_from_the_dbc():
    c = Codec()
    assert c.param_ids["N_CHAMBERS"] == 0
    assert c.param_ids["CAP_PA_0"] == 16
    assert c.param_names[31] == "SETPOINT_MAX_PA_7"


def test_codec_hil_sensor_frames_group_and_last():
    c = Codec()
    frames = c.hil_sensor_frames(70000, [100, 200, 300, 400])  # tick wraps at 16 bits
    assert len(frames) == 2
    db = c.message("HIL_SENSOR")
    a, b = (db.decode(bytes(f.data), decode_choices=False) for f in frames)
    assert (a["TICK"], a["GROUP"], a["LAST"], a["ADC_0"], a["ADC_2"]) == (70000 & 0xFFFF, 0, 0, 100, 300)
    assert (b["GROUP"], b["LAST"], b["ADC_3"]) == (1, 1, 400)


def test_codec_refuses_out_of_range_values():
    with pytest.raises(Exception):
        Codec().encode("PRESSURE_SETPOINT", GROUP=0, SETPOINT_0=2e6, SETPOINT_1=0, SETPOINT_2=0)


def test_step_sine_program():
    p = StepSine(2)
    assert p(0.0) == [0.0, 0.0]
    assert p(1.0) == [30e3, 0.0]
    assert p(2.0) == [30e3, 15e3]
    assert p(4.0)[0] == 60e3
    assert p(5.5)[0] == pytest.approx(40e3 + 20e3 * math.sin(math.pi * 0.5))


def test_csv_program_zero_order_hold(tmp_path):
    f = tmp_path / "sp.csv"
    f.write_text("t_s,chamber_1_kpa\n0.5,10\n1.0,20\n")
    p = CsvProgram(f, 2)
    assert p(0.0) == [0.0, 0.0]
    assert p(0.7) == [0.0, 10e3]
    assert p(3.0) == [0.0, 20e3]


@pytest.mark.parametrize("text,where", [
    ("time,chamber_0_kpa\n0,1\n", "header"),
    ("t_s,chamber_5_kpa\n0,1\n", "chambers 0..1"),
    ("t_s,chamber_0_kpa\n1,1\n0.5,2\n", ":3: times must increase"),
    ("t_s,chamber_0_kpa\n0,nan\n", ":2: non-finite"),
    ("t_s,chamber_0_kpa\n", "no set-point rows"),
])
def test_csv_program_errors(tmp_path, text, where):
    f = tmp_path / "sp.csv"
    f.write_text(text)
    with pytest.raises(SoftLoopError, match=where.replace(".", r"\.")):
        CsvProgram(f, 2)


@pytest.mark.parametrize("transport", ["slcan", "serial", "serial-socket"])
def test_params_and_lockstep_without_simulator(transport):
    with Emulator(transport, lockstep=True) as emu:
        bus = open_bus(transport, emu.path)
        try:
            fw = FirmwareLink(bus)
            assert fw.set_param("PID_KP", 3e-5) == pytest.approx(3e-5, rel=1e-6)
            assert fw.get_param("N_CHAMBERS") == 2
            with pytest.raises(LinkError, match="OUT_OF_RANGE"):
                fw.set_param("N_CHAMBERS", 9)
            with pytest.raises(LinkError, match="NOT_FINITE"):
                fw.set_param("PID_KI", float("nan"))
            fw.heartbeat()
            fw.set_mode("pressure")
            fw.set_setpoints([30e3, 0.0])
            on = None
            for k in range(1, 251):
                if k % 100 == 0:
                    fw.heartbeat()
                on = fw.lockstep_tick(k, [410, 410])  # sensors at 0 Pa: chamber 0 must fill
            assert fw.tm.state == "PRESSURE" and fw.tm.heartbeats == 2
            assert fw.tm.duty_pct[0] == 100.0  # saturated inlet
            assert on[0][0] == 1000 and on[1][0] == 0  # inlet open the whole tick, exhaust shut
            # parameters are refused while the supervisor is not idle
            with pytest.raises(LinkError, match="BUSY"):
                fw.set_param("PID_KP", 1e-5)
        finally:
            bus.shutdown()


def test_firmware_defaults_are_the_planar_arm_toml():
    """The image's compiled-in parameters equal planar_arm.toml's [board], caps and sensor."""
    from host.hil_sim.robot_config import load_robot
    from host.loop.session import firmware_params

    want = firmware_params(load_robot("planar_arm"))
    with Emulator("serial", lockstep=True) as emu:
        bus = open_bus("serial", emu.path)
        try:
            fw = FirmwareLink(bus)
            for name, value in want.items():
                assert fw.get_param(name) == pytest.approx(value, rel=1e-6), name
        finally:
            bus.shutdown()


def test_decode_raw_returns_none_for_every_wrong_length_and_mux_outside_the_table():
    # Before: cantools' DecodeError escaped decode_raw for both, although its docstring promised
    # a tuple or None, and any such frame reaching FirmwareLink.handle_raw aborted the run.
    c = Codec()
    n_wrong = 0
    for m in c.db.messages:
        for n in range(0, 13):
            if n != m.length:
                assert c.decode_raw(m.frame_id, bytes([0xFF]) * n) is None, (m.name, n)
                n_wrong += 1
    assert n_wrong == 12 * len(c.db.messages)
    # PRESSURE_TELEMETRY.GROUP is 0..3: 0xFF is outside the table
    pt = c.message("PRESSURE_TELEMETRY")
    assert c.decode_raw(pt.frame_id, b"\xff" + bytes(pt.length - 1)) is None
    assert c.decode_raw(pt.frame_id, bytes(pt.length))[0] == "PRESSURE_TELEMETRY"
    assert c.decode_raw(0x7FF, b"") is None  # an id not in the DBC
    assert c.decode_actuator(b"\x00") is None


def test_handle_raw_counts_and_ignores_bad_frames():
    fw = FirmwareLink(bus=None)
    pt = fw.codec.message("PRESSURE_TELEMETRY")
    fw.handle_raw(pt.frame_id, b"\x00\x01")           # wrong length
    fw.handle_raw(pt.frame_id, b"\xff" + bytes(pt.length - 1))  # GROUP outside the table
    fw.handle_raw(0x7FF, b"\x00")                    # not in the DBC
    assert (fw.tm.bad_frames, fw.tm.unknown_frames) == (2, 1)
    assert fw.tm.pressure_pa == {}  # nothing taken from them
