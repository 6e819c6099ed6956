"""IMUs as DBC messages: HIL_IMU (simulator -> firmware) and IMU_TELEMETRY (firmware -> host).

host/protocol/imu.py against cantools (scale, saturation, non-finite samples), then fw_emu in
lockstep: each sample sent as HIL_IMU comes back as IMU_TELEMETRY with the same counts
(FirmwareLink's ``tm.imu``), a saturated one marked SATURATED, a missing one counted lost, an
IMU that goes quiet reported STALE once; and the eight-chamber arm's two IMUs through a loop
Session at their 100 Hz, equal to the simulator's samples within one count.
"""

from __future__ import annotations

import math

import pytest

from host.protocol.bus import open_bus
from host.protocol.codec import Codec
from host.protocol.dbc import load_db
from host.protocol.imu import ImuAssembler, ImuEncoder, imu_frames
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

DB = load_db()
HIL = DB.get_message_by_name("HIL_IMU")
TM = DB.get_message_by_name("IMU_TELEMETRY")
A_LSB = HIL.get_signal_by_name("ACCEL_X").scale
G_LSB = HIL.get_signal_by_name("GYRO_X").scale


def test_the_scales_are_an_mpu6050s_registers_at_4_g_and_500_deg_per_s():
    assert A_LSB == pytest.approx(9.80665 / 8192, rel=1e-12)
    assert G_LSB == pytest.approx(math.radians(1.0) / 65.5, rel=1e-9)
    for m in (HIL, TM):
        for name in ("ACCEL_X", "ACCEL_Y", "ACCEL_Z", "GYRO_X", "GYRO_Y", "GYRO_Z"):
            s = m.get_signal_by_name(name)
            assert s.is_signed and s.length == 16, (m.name, name)
            assert round(s.minimum / s.scale) == -32768 and round(s.maximum / s.scale) == 32767
    assert HIL.cycle_time == TM.cycle_time == 10       # the IMUs' 100 Hz
    assert TM.get_signal_by_name("STATUS").choices == {0: "OK", 1: "SATURATED", 2: "STALE"}


def test_encoder_rounds_to_counts_saturates_and_skips_non_finite_samples():
    enc = ImuEncoder()
    a, g = [0.05, -9.81, 1.0], [0.001, -0.5, 2.0]
    pl = enc.payloads(1, 300, a, g)
    assert len(pl) == 2
    da = HIL.decode(pl[0], decode_choices=False)
    dg = HIL.decode(pl[1], decode_choices=False)
    assert (da["KIND"], da["IMU"], da["COUNTER"]) == (0, 1, 300 & 0xFF)
    assert (dg["KIND"], dg["IMU"], dg["COUNTER"]) == (1, 1, 300 & 0xFF)
    for ax, v in zip("XYZ", a):
        assert da[f"ACCEL_{ax}"] == pytest.approx(v, abs=A_LSB / 2 + 1e-12)
    for ax, v in zip("XYZ", g):
        assert dg[f"GYRO_{ax}"] == pytest.approx(v, abs=G_LSB / 2 + 1e-12)
    # beyond the full scale: the register's limit, counted
    assert enc.counts("ACCEL", [100.0, -100.0, 0.0]) == [32767, -32768, 0]
    assert enc.counts("GYRO", [9.0, 0.0, -9.0]) == [32767, 0, -32768]
    assert enc.saturated == 4
    # a non-finite sample is not sent (its counter is used up: the firmware counts it lost)
    frames = enc.frames([(0, 1, [0.0, 0.0, float("nan")], [0.0] * 3), (0, 2, [0.0, 0.0, 9.8], [0.0] * 3)])
    assert enc.skipped == 1 and len(frames) == 2
    assert HIL.decode(frames[0][1])["COUNTER"] == 2 and frames[0][0] == HIL.frame_id
    with pytest.raises(ValueError, match="IMU index 4"):
        enc.payloads(4, 0, a, g)
    with pytest.raises(ValueError, match="3 axes"):
        enc.payloads(0, 0, [1.0, 2.0], g)


def test_imu_frames_takes_samples_or_a_simulator():
    class FakeSim:
        def imu(self):
            return [{"accel_m_s2": [0.0, 0.0, 9.81], "gyro_rad_s": [0.0, 0.0, 0.01]},
                    {"accel_m_s2": [0.1, 0.0, 9.8], "gyro_rad_s": [0.0, 0.02, 0.0]}]

    f = imu_frames(FakeSim(), counters=[5, 6])
    assert [HIL.decode(d)["IMU"] for _, d in f] == [0, 0, 1, 1]
    assert [HIL.decode(d)["COUNTER"] for _, d in f] == [5, 5, 6, 6]
    assert imu_frames([(0, 5, [0.0, 0.0, 9.81], [0.0, 0.0, 0.01])]) == f[:2]
    with pytest.raises(Exception, match="sample counters"):
        imu_frames(FakeSim())


def test_assembler_pairs_halves_counts_lost_and_unpaired():
    asm = ImuAssembler()

    def half(kind, counter, status=0, v=(1.0, 2.0, 3.0)):
        p = "ACCEL" if kind == 0 else "GYRO"
        sig = {"KIND": kind, "IMU": 2, "STATUS": status, "COUNTER": counter,
               f"{p}_X": v[0] * (A_LSB if kind == 0 else G_LSB), f"{p}_Y": v[1] * (A_LSB if kind == 0 else G_LSB),
               f"{p}_Z": v[2] * (A_LSB if kind == 0 else G_LSB)}
        return TM.decode(TM.encode(sig, strict=True), decode_choices=False)

    assert asm.add(half(0, 10), 0.1) is None
    s = asm.add(half(1, 10), 0.1)
    assert s["imu"] == 2 and s["counter"] == 10 and s["status"] == "OK" and s["t_s"] == 0.1
    assert s["accel_m_s2"] == pytest.approx([A_LSB, 2 * A_LSB, 3 * A_LSB])
    assert s["gyro_rad_s"] == pytest.approx([G_LSB, 2 * G_LSB, 3 * G_LSB])
    assert asm.add(half(0, 13), 0.2) is None           # 11, 12 lost
    assert asm.add(half(1, 13, status=1), 0.2)["status"] == "SATURATED"
    assert asm.lost == 2
    assert asm.add(half(0, 14), 0.3) is None
    assert asm.add(half(0, 15), 0.3) is None            # counter 14's gyro never came
    assert asm.unpaired == 1


def _pneumatic_tick(fw, k):
    return fw.lockstep_tick(k, [410, 410])


def test_fw_emu_forwards_every_sample_checks_it_and_reports_a_quiet_imu_stale():
    with Emulator("serial", lockstep=True) as emu:
        bus = open_bus("serial", emu.path)
        try:
            fw = FirmwareLink(bus, Codec())
            fw.set_param("N_CHAMBERS", 2)
            k = 0
            sent = []
            for n in range(20):                    # 100 Hz: one sample of each IMU per 10 ticks
                for j in range(10):
                    k += 1
                    fw.now_s = k * 1e-3
                    if j == 0:
                        a = [0.01 * n, -0.02 * n, 9.80665]
                        g = [0.001 * n, 0.0, -0.003 * n]
                        sample = [(0, n, a, g), (1, n, [-x for x in a], g)]
                        fw.send_hil_imu(sample)
                        sent.append(sample)
                    _pneumatic_tick(fw, k)
            fw.drain(0.05)
            assert fw.tm.imu_samples == 40
            for i in (0, 1):
                got = fw.tm.imu[i]
                _, c, a, g = sent[-1][i]
                assert got["counter"] == c and got["status"] == "OK"
                assert got["accel_m_s2"] == pytest.approx(a, abs=A_LSB / 2 + 1e-9)
                assert got["gyro_rad_s"] == pytest.approx(g, abs=G_LSB / 2 + 1e-9)
                assert got["t_s"] == pytest.approx((k - 9) * 1e-3)
            # a saturated axis comes back marked, a skipped counter counts as lost
            k += 1
            fw.send_hil_imu([(0, 22, [50.0, 0.0, 9.8], [0.0, 0.0, 0.0])])
            _pneumatic_tick(fw, k)
            fw.drain(0.05)
            assert fw.tm.imu[0]["status"] == "SATURATED" and fw.tm.imu[0]["counter"] == 22
            assert fw.tm.imu[0]["accel_m_s2"][0] == pytest.approx(32767 * A_LSB)
            assert fw.imu_assembler.lost == 2           # counters 20, 21
            # no more samples: past the firmware's 50 ms both IMUs are reported stale, once
            before = fw.tm.imu_samples
            for _ in range(200):
                k += 1
                _pneumatic_tick(fw, k)
            fw.drain(0.05)
            assert {fw.tm.imu[i]["status"] for i in (0, 1)} == {"STALE"}
            assert fw.tm.imu_samples == before + 2
            assert fw.tm.imu[1]["counter"] == 19         # its last sample's values and counter
            assert fw.tm.state == "IDLE" and fw.tm.fault_bits == 0   # no fault, no vent
        finally:
            bus.shutdown()


def test_eight_chamber_arm_imus_reach_the_host_through_the_firmware():
    """A loop Session on the eight-chamber arm: both IMUs' samples at 100 Hz in ``fw.tm.imu``,
    each equal to the simulator's sample within half a count."""
    from host.loop.session import Session

    with Session("eight_chamber_arm") as s:
        s.set_setpoints([60e3, 0, 0, 0, 0, 0, 50e3, 0])
        s.advance(0.5)
        s.advance(s.dt)   # the sample of the last step went out with this tick
        tm = s.fw.tm
        assert sorted(tm.imu) == [0, 1]
        assert 95 <= tm.imu_samples <= 101             # 2 IMUs x 100 Hz x 0.5 s
        truth = s.sim.imu()
        for i in (0, 1):
            got = tm.imu[i]
            assert got["status"] == "OK"
            assert got["accel_m_s2"] == pytest.approx(truth[i]["accel_m_s2"], abs=A_LSB / 2 + 1e-9)
            assert got["gyro_rad_s"] == pytest.approx(truth[i]["gyro_rad_s"], abs=G_LSB / 2 + 1e-9)
            assert got["accel_m_s2"][2] == pytest.approx(9.81, abs=0.5)
        assert s.fw.imu_assembler.lost == 0 and s.fw.imu_assembler.unpaired == 0
