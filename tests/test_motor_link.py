"""ACTUATOR_KIND MOTOR end to end: fw_emu in lockstep on the slcan pty and on the serial pty,
switched to DC motors with encoders by PARAM_SET, closes its position PID per motor against a
small motor-plus-lead-screw model here (HIL_ENCODER in, HIL_ACTUATOR H-bridge on-times out) and
reports the positions in MOTOR_TELEMETRY.

The model (as firmware/tests/test_motor.cpp): x'' = (F - b x') / m_eff, F = f_max * duty,
duty = (forward_us - reverse_us) / 1000; m_eff 20 kg, b 2000 N s/m (10 ms mechanical time
constant), f_max 10 N: 5 mm/s at full duty; encoder 1 um per count.
"""

from __future__ import annotations

import math

import pytest

from host.errors import LinkError
from host.protocol.bus import open_bus
from host.protocol.codec import Codec
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

M_EFF, B, F_MAX = 20.0, 2000.0, 10.0
M_PER_COUNT = 1e-6


class Motor:
    def __init__(self):
        self.x = 0.0
        self.v = 0.0

    def step(self, forward_us: int, reverse_us: int) -> None:
        f = F_MAX * (forward_us - reverse_us) / 1000.0
        for _ in range(10):  # 0.1 ms substeps of the 1 ms tick
            self.v += (f - B * self.v) / M_EFF * 1e-4
            self.x += self.v * 1e-4

    def counts(self) -> int:
        return math.floor(self.x / M_PER_COUNT + 0.5)


def test_codec_hil_encoder_frames_group_last_and_saturation():
    c = Codec()
    frames = c.hil_encoder_frames(65537, [1, -2, 3_000_000])  # tick wraps; 3e6 saturates
    assert len(frames) == 2 and all(f.arbitration_id == c.encoder_id == 258 for f in frames)
    db = c.message("HIL_ENCODER")
    a, b = (db.decode(bytes(f.data), decode_choices=False) for f in frames)
    assert (a["TICK"], a["GROUP"], a["LAST"], a["COUNTS_0"], a["COUNTS_1"]) == (1, 0, 0, 1, -2)
    assert (b["GROUP"], b["LAST"], b["COUNTS_2"], b["COUNTS_3"]) == (1, 1, 2097151, 0)


def test_codec_position_setpoints_and_motor_params_from_the_dbc():
    c = Codec()
    sig = c.position_setpoint_signals([0.0021234567, -0.5, 0.0, 0.1])
    assert [s["GROUP"] for s in sig] == [0, 1]
    assert sig[0]["POSITION_0"] == pytest.approx(0.002123, abs=1e-12)
    assert sig[0]["POSITION_1"] == -0.5 and sig[1]["POSITION_3"] == 0.1
    raw = c.message("POSITION_SETPOINT").encode(sig[0], strict=True)
    back = c.message("POSITION_SETPOINT").decode(raw, decode_choices=False, scaling=False)
    assert back["POSITION_0"] == 2123 and back["POSITION_1"] == -500000
    for bad in ([0.6], [float("nan")], [0.0] * 9):
        with pytest.raises(ValueError):
            c.position_setpoint_signals(bad)
    assert c.param_ids["ACTUATOR_KIND"] == 32
    assert c.param_ids["MOTOR_KP"] == 34
    assert c.param_ids["TRAVEL_MAX_M_0"] == 38
    assert c.param_names[53] == "POSITION_MAX_M_7"
    assert c.message("FAULT").get_signal_by_name("CODE").choices[7] == "OVER_TRAVEL"


def configure_motors(fw: FirmwareLink, n: int) -> None:
    # an H-bridge PWM with one period per control tick and a 20 us shortest pulse
    fw.set_param("PWM_MIN_PULSE_S", 2e-5)
    fw.set_param("PWM_PERIOD_S", 1e-3)
    fw.set_param("N_CHAMBERS", n)
    assert fw.set_param("ACTUATOR_KIND", 1) == 1


@pytest.mark.parametrize("transport", ["slcan", "serial"])
def test_motor_position_loop_in_lockstep(transport):
    """Steps of +2, -1, +0.5 and 0 mm on four rods: within 10 um after 2 simulated s."""
    sp = [0.002, -0.001, 0.0005, 0.0]
    tol = 10e-6
    with Emulator(transport, lockstep=True) as emu:
        bus = open_bus(transport, emu.path)
        try:
            fw = FirmwareLink(bus)
            configure_motors(fw, len(sp))
            assert fw.get_param("MOTOR_KP") == pytest.approx(8000.0)
            fw.heartbeat()
            fw.set_mode("position")
            fw.set_positions(sp)
            motors = [Motor() for _ in sp]
            t90 = None
            for k in range(1, 2001):
                if k % 100 == 0:
                    fw.heartbeat()
                fwd, rev = fw.lockstep_tick(k, None, encoders=[m.counts() for m in motors])
                assert len(fwd) == len(sp)
                for m, f, r in zip(motors, fwd, rev):
                    assert f == 0 or r == 0  # never both H-bridge halves
                    m.step(f, r)
                if t90 is None and motors[0].x >= 0.9 * sp[0]:
                    t90 = k
            fw.drain(0.05)
            assert fw.tm.state == "PRESSURE" and fw.tm.fault_bits == 0
            for c, m in enumerate(motors):
                assert m.x == pytest.approx(sp[c], abs=tol), c
                assert fw.tm.position_m[c] == pytest.approx(sp[c], abs=tol), c
                assert abs(fw.tm.motor_duty_pct[c]) <= 5.0, c  # holding, not driving
            assert t90 is not None and t90 < 450  # 2 mm at 5 mm/s: ~0.37 s
            assert fw.tm.motor_telemetry_count >= 2 * 190  # 2 groups every 10 ms
            assert fw.tm.pressure_pa == {}  # MOTOR_TELEMETRY instead of PRESSURE_TELEMETRY
            # parameters are refused while running; predictive control is pneumatic-only
            with pytest.raises(LinkError, match="BUSY"):
                fw.set_param("ACTUATOR_KIND", 0)
            # VENT stops the motors (a pneumatic VENT would open the exhausts)
            fw.set_positions([0.01, 0.01, 0.01, 0.01])
            fwd, rev = fw.lockstep_tick(2001, None, encoders=[m.counts() for m in motors])
            assert fwd[0] == 1000  # driving forward toward 10 mm
            fw.set_mode("vent")
            fwd, rev = fw.lockstep_tick(2002, None, encoders=[m.counts() for m in motors])
            assert fwd == [0] * 4 and rev == [0] * 4
        finally:
            bus.shutdown()


def test_motor_over_travel_faults_over_serial():
    with Emulator("serial", lockstep=True) as emu:
        bus = open_bus("serial", emu.path)
        try:
            fw = FirmwareLink(bus)
            configure_motors(fw, 2)
            fw.heartbeat()
            fw.set_mode("pressure")
            fw.set_positions([0.001, 0.0])
            fw.lockstep_tick(1, None, encoders=[0, 0])
            fwd, rev = fw.lockstep_tick(2, None, encoders=[0, 60_000])  # 60 mm > TRAVEL_MAX_M_1
            assert fwd == [0, 0] and rev == [0, 0]
            fw.drain(0.05)
            assert [f["name"] for f in fw.tm.faults] == ["OVER_TRAVEL"]
            assert fw.tm.faults[0]["chamber"] == 1 and fw.tm.faults[0]["value"] == 60_000
        finally:
            bus.shutdown()
