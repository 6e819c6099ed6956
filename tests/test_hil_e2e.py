"""End to end: fw_emu in lockstep against the simulated planar arm, over the slcan pty and the
serial pty. A few simulated seconds each; every assertion is on measured numbers."""

from __future__ import annotations

import pytest

from host.hil_sim.robot_config import load_robot
from host.loop.runner import RunConfig, run_hil
from host.protocol.bus import socketcan_available

LINKS = ["slcan", "serial", "serial-socket"]
CFG = load_robot("planar_arm")
CAPS = [c.cap_pa for c in CFG.chambers]
FAULT = 4  # FW_HEARTBEAT.STATE value table

# Bands this project states (README, issue #2):
SETTLE_BOUND_S = 0.25      # a 30 kPa step settles within 2 % in under 0.25 s
STEADY_RMSE_KPA = 0.5      # after settling, RMS pressure error under 0.5 kPa
VENT_BOUND_S = 1.0         # after the watchdog trips, every chamber below 5 kPa within 1 s


def step30(t):
    return [30e3 if t >= 0.5 else 0.0, 0.0]


@pytest.mark.parametrize("link", LINKS)
def test_step_settles_within_band(link):
    r = run_hil(RunConfig(link=link, duration_s=2.0, program=step30))
    m = r.metrics
    assert m["settle_step"]["to_kpa"] == pytest.approx(30.0)
    assert m["settle_time_s"] is not None and 0.0 < m["settle_time_s"] < SETTLE_BOUND_S
    assert m["pressure_rmse_kpa"][0] < STEADY_RMSE_KPA
    # the last half second holds the set-point within 2 % on the true pressure
    tail = [p for t, p in zip(r.log["t"], r.log["p_0"]) if t >= 1.5]
    assert max(abs(p - 30e3) for p in tail) < 0.02 * 30e3
    # the firmware's own reading (telemetry) agrees with the simulator within two ADC counts
    fw_tail = [p for t, p in zip(r.log["t"], r.log["fw_p_0"]) if t >= 1.5]
    assert abs(sum(fw_tail) / len(fw_tail) - 30e3) < 2 * CFG.sensor.pa_per_count
    assert m["cap_exceeded_samples"] == 0
    assert m["frames_dropped"] == 0
    assert m["final_state"] == "PRESSURE" and m["faults"] == []
    # lockstep: one logged row per 1 kHz tick of the 2 s, and the firmware's own clock (UPTIME_MS of
    # its last heartbeat, 1 ms per tick it ran) has run every one of them and no more than the host
    # sent: after the run the host ticks on until the next LINK_STATUS (at most 1100, Session.finish)
    assert len(r.log["t"]) == 2000 and r.log["t"][0] == pytest.approx(1e-3) and r.log["t"][-1] == pytest.approx(2.0)
    assert 2000 <= r.telemetry.uptime_ms <= 2000 + 1100
    # a FW_HEARTBEAT every 100 ms of firmware time, every one received (none lost, none extra)
    assert m["fw_heartbeats"] == r.telemetry.uptime_ms // 100 and m["fw_heartbeat_gaps"] == 0
    assert m["real_time_factor"] == pytest.approx(m["duration_s"] / m["wall_s"])


@pytest.mark.parametrize("link", LINKS)
def test_cap_never_exceeded_when_asking_for_more(link):
    # ask for 700 kPa: the firmware clamps to setpoint_max (620.5 kPa), below the 655 kPa cap
    r = run_hil(RunConfig(link=link, duration_s=2.5, program=lambda t: [700e3 if t >= 0.2 else 0.0, 0.0]))
    m = r.metrics
    assert m["cap_exceeded_samples"] == 0
    assert max(r.log["p_0"]) < CAPS[0]
    assert max(r.log["p_0"]) == pytest.approx(CFG.chambers[0].setpoint_max_pa, rel=0.01)
    assert m["faults"] == []


@pytest.mark.parametrize("link", LINKS)
def test_heartbeat_loss_vents_reports_and_clear_recovers(link):
    events = [(1.0, "heartbeat_off"), (2.5, "heartbeat_on"), (2.6, "mode:clear"), (2.7, "mode:pressure")]
    prog = lambda t: [60e3 if t >= 0.2 else 0.0, 20e3 if t >= 0.2 else 0.0]  # noqa: E731
    r = run_hil(RunConfig(link=link, duration_s=4.0, events=events, program=prog))
    m = r.metrics
    t, st, p0, p1 = r.log["t"], r.log["state"], r.log["p_0"], r.log["p_1"]
    # the firmware reported the fault: a FAULT frame HEARTBEAT_LOST, and FAULT in its heartbeat
    lost = [f for f in m["faults"] if f["name"] == "HEARTBEAT_LOST"]
    assert len(lost) == 1
    timeout_ms = CFG.board.heartbeat_timeout_ms
    assert timeout_ms < lost[0]["value"] <= timeout_ms + 2  # ms of silence when it tripped
    # last heartbeat at 0.9 s: trips at 0.9 s + timeout, seen on the next FW heartbeat
    i_fault = next(i for i in range(len(t)) if st[i] == FAULT)
    assert 0.9 + timeout_ms / 1e3 <= t[i_fault] <= 0.9 + timeout_ms / 1e3 + 0.11
    i_vented = next(i for i in range(i_fault, len(t)) if max(p0[i], p1[i]) < 5e3)
    assert t[i_vented] - (0.9 + timeout_ms / 1e3) < VENT_BOUND_S
    # stays vented while faulted
    assert all(max(p0[i], p1[i]) < 5e3 for i in range(i_vented, len(t)) if t[i] < 2.6)
    # clear + pressure brought it back: set-points tracked again by the end
    assert m["final_state"] == "PRESSURE"
    assert abs(p0[-1] - 60e3) < 0.02 * 60e3 and abs(p1[-1] - 20e3) < 0.02 * 20e3


@pytest.mark.parametrize("link", LINKS)
def test_corrupted_frames_are_counted_and_ignored(link):
    # each corrupted frame is a MODE_CMD VENT with a broken CRC (serial) or broken hex (slcan):
    # acting on one would vent the arm
    events = [(0.6, "corrupt"), (0.7, "corrupt"), (0.8, "corrupt"), (1.95, "corrupt")]
    r = run_hil(RunConfig(link=link, duration_s=2.0, events=events, program=step30))
    m = r.metrics
    assert m["fw_rx_dropped"] == 4  # the last one after the last in-run LINK_STATUS (1.5 s) too
    assert m["frames_dropped"] == 4
    assert m["final_state"] == "PRESSURE" and m["faults"] == []
    tail = [p for t, p in zip(r.log["t"], r.log["p_0"]) if t >= 1.0]
    assert min(tail) > 0.98 * 30e3  # never vented
    assert m["fw_rx_ok"] > 1000  # the run went on: HIL frames kept being accepted


def test_runs_are_reproducible_for_a_seed():
    a = run_hil(RunConfig(link="serial", duration_s=0.8, program=step30, seed=3))
    b = run_hil(RunConfig(link="slcan", duration_s=0.8, program=step30, seed=3))
    assert a.log["p_0"] == b.log["p_0"]
    assert a.log["tip_x"] == b.log["tip_x"]


@pytest.mark.skipif(not socketcan_available("vcan0"),
                    reason="no SocketCAN interface vcan0 on this machine (this kernel has no SocketCAN); "
                           "create one with: ip link add dev vcan0 type vcan && ip link set up vcan0")
def test_socketcan_vcan0():
    r = run_hil(RunConfig(link="socketcan:vcan0", duration_s=1.5, program=step30))
    assert r.metrics["settle_time_s"] is not None and r.metrics["settle_time_s"] < SETTLE_BOUND_S
    assert r.metrics["cap_exceeded_samples"] == 0
