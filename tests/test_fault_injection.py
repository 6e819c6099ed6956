"""Fault injection on the host side of a HIL run (issue 21): the host falls silent, the host
process is killed, the pressure sensor gives NaN or out-of-range values. Each case asserts the
safe outcome (the firmware latches the fault in time and vents: every inlet shut, every exhaust
open) and what the user is told (the FAULT the firmware reports, the run's metrics and summary).
Link noise, reordered / duplicated lockstep frames and a firmware restart are in the link tests;
bad CLI input and a full disk in the CLI tests.

A few simulated seconds per run; the lockstep runs are deterministic (no wall clock enters them),
the killed-host case runs fw_emu on its real-time clock and asserts only on what the firmware
reports."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

import pytest

from host.commands.common import print_run
from host.hil_sim.chain import make_simulator
from host.hil_sim.robot_config import load_robot
from host.loop.plant import quiet_c_output
from host.loop.runner import RunConfig, run_hil
from host.loop.session import HEARTBEAT_PERIOD_TICKS
from host.protocol.bus import open_bus
from host.protocol.dbc import REPO_ROOT
from host.target.emulator import Emulator
from host.target.firmware import FirmwareLink

CFG = load_robot("planar_arm")
DT = 1e-3                                   # the 1 kHz tick
TICK_US = 1000                              # a valve open for the whole tick
TIMEOUT_MS = CFG.board.heartbeat_timeout_ms
FULL = (1 << CFG.sensor.adc_bits) - 1       # 4095
ADC_MIN, ADC_MAX = math.floor(0.05 * FULL), math.ceil(0.95 * FULL)   # host.loop.session.firmware_params' band
FAULT_STATE = 4                             # FW_HEARTBEAT.STATE value table
BIT = {"HEARTBEAT_LOST": 1 << 1, "SENSOR_RANGE": 1 << 2}   # FAULT_BITS: bit (CODE - 1)
VENT_BOUND_S = 1.0   # the project's band (tests/test_hil_e2e.py): every chamber below 5 kPa within 1 s


def surge_before(t_fault):
    """Chambers 0 / 1 to 60 / 20 kPa at 0.2 s; 30 ms before ``t_fault`` chamber 0 is asked for
    250 kPa, so its inlet is open the whole tick when the fault comes (a fault that vents only at
    the end of the PWM period leaves it open: the test sees it)."""
    def prog(t):
        return [250e3 if t >= t_fault - 0.03 else (60e3 if t >= 0.2 else 0.0), 20e3 if t >= 0.2 else 0.0]
    return prog


class Recorder:
    """The planar arm, recording each tick's valve on-times (s) as the firmware commanded them, and
    optionally replacing the sensor's ADC counts from a given tick on (``counts(k, true_counts)``)."""

    def __init__(self, cfg, seed, counts=None):
        with quiet_c_output():               # pybullet's banner
            self.sim = make_simulator(cfg, seed=seed)
        self.k = 0                       # the tick whose counts were read last
        self.inlet, self.exhaust = [], []
        self._counts = counts

    def __getattr__(self, name):
        return getattr(self.sim, name)

    def sensor_counts(self):
        self.k += 1
        c = self.sim.sensor_counts()
        return c if self._counts is None else self._counts(self.k, c)

    def step(self, inlet_s, exhaust_s):
        self.inlet.append(list(inlet_s))
        self.exhaust.append(list(exhaust_s))
        self.sim.step(inlet_s, exhaust_s)


def run_recorded(duration_s, prog, events=(), counts=None):
    box = {}

    def factory(cfg, seed):
        box["sim"] = Recorder(cfg, seed, counts)
        return box["sim"]

    r = run_hil(RunConfig(link="serial-socket", duration_s=duration_s, program=prog, events=list(events),
                          sim_factory=factory))
    return r, box["sim"]


def fault_tick(fault) -> int:
    """The tick during which the firmware's FAULT frame arrived (the runner sets now_s = k dt)."""
    return int(round(fault["t_s"] / DT))


def assert_vented_from(sim, k_fault):
    """Chamber 0's inlet open the whole tick before ``k_fault``; every tick from ``k_fault`` on:
    every inlet shut, every exhaust open the whole tick."""
    n = len(sim.inlet)
    assert n > k_fault
    assert sim.inlet[k_fault - 2][0] == pytest.approx(TICK_US * 1e-6)     # it was filling
    for k in range(k_fault, n + 1):
        inl, exh = sim.inlet[k - 1], sim.exhaust[k - 1]
        assert all(v == 0.0 for v in inl), f"tick {k} (fault at {k_fault}): inlet open {inl} s"
        assert all(v == pytest.approx(TICK_US * 1e-6) for v in exh), f"tick {k}: exhaust {exh} s"


def vent_time(r, k_fault) -> float:
    """Seconds from the fault until every chamber is below 5 kPa (inf: not within the run)."""
    t, p0, p1 = r.log["t"], r.log["p_0"], r.log["p_1"]
    return next((t[i] - k_fault * DT for i in range(k_fault - 1, len(t)) if max(p0[i], p1[i]) < 5e3), math.inf)


def summary(capsys, m) -> str:
    capsys.readouterr()
    print_run({**m, "files": {}})
    return capsys.readouterr().out


# ------------------------------------------------------------------------------- host silent

T_OFF = 0.5   # the host stops its heartbeats at this simulated time


def test_host_silent_mid_run_vents_within_the_timeout_and_reports_it(capsys):
    """Heartbeats stop at T_OFF while the ticks go on: HEARTBEAT_LOST latches one timeout after
    the last heartbeat, the valves vent from that tick on, and the host reports the fault."""
    k_off = int(round(T_OFF / DT))
    last_hb = (k_off - 1) // HEARTBEAT_PERIOD_TICKS * HEARTBEAT_PERIOD_TICKS
    r, sim = run_recorded(T_OFF + TIMEOUT_MS / 1e3 + VENT_BOUND_S, surge_before((last_hb + TIMEOUT_MS) * DT),
                          events=[(T_OFF, "heartbeat_off")])
    m = r.metrics
    # the firmware was pressurising chamber 0 before (its inlet was driven) ...
    assert sum(1 for row in sim.inlet[:k_off] if row[0] > 0) > 50
    lost = [f for f in m["faults"] if f["name"] == "HEARTBEAT_LOST"]
    assert len(lost) == 1
    # the last heartbeat went with the last multiple of HEARTBEAT_PERIOD_TICKS before k_off (the
    # event stops the one of tick k_off); the watchdog trips when more than the timeout has passed:
    # its ms of silence and the tick it latched at are within the timeout plus the tick that
    # carries the heartbeat and the tick that sees the timeout passed (1 ms each)
    assert TIMEOUT_MS < lost[0]["value"] <= TIMEOUT_MS + 2
    k_f = fault_tick(lost[0])
    assert last_hb + TIMEOUT_MS <= k_f <= last_hb + TIMEOUT_MS + 2, (k_f, last_hb)
    assert lost[0]["fault_bits"] & BIT["HEARTBEAT_LOST"]
    # ... and vents at once from the tick it latched (not at the end of a PWM period)
    assert_vented_from(sim, k_f)
    assert m["final_state"] == "FAULT"
    i = next(j for j, s in enumerate(r.log["state"]) if s == FAULT_STATE)
    assert r.log["t"][i] <= (k_f + 100) * DT           # on the next FW heartbeat (10 Hz)
    assert vent_time(r, k_f) < VENT_BOUND_S
    out = summary(capsys, m)
    assert "final state FAULT; faults: ['HEARTBEAT_LOST']" in out


# ------------------------------------------------------------------------------- host killed

CHILD_HOST = r'''
import sys
from host.protocol.bus import open_bus
from host.target.firmware import FirmwareLink
fw = FirmwareLink(open_bus(sys.argv[3], sys.argv[1]))
fw.set_param("HEARTBEAT_TIMEOUT_MS", float(sys.argv[2]))
told = False
while True:
    fw.heartbeat()
    fw.set_mode("pressure")
    fw.set_setpoints([50e3, 0.0])
    fw.drain(0.05)
    if not told and fw.tm.state == "PRESSURE" and fw.tm.duty_pct.get(0, 0.0) > 0:
        print("PRESSURE", flush=True)
        told = True
'''


def kill_host_after(expect, script, *args):
    """Run ``script`` as a host process; once it prints the line ``expect``, SIGKILL it (as a
    crashed host dies: no goodbye on the link). Returns the reaped process."""
    child = subprocess.Popen([sys.executable, "-c", script, *args], stdout=subprocess.PIPE, text=True,
                             cwd=REPO_ROOT)
    try:
        line = child.stdout.readline()
        assert line.strip() == expect, f"the host child did not get to {expect}: {line!r}"
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
        child.stdout.close()
    return child


@pytest.mark.alone
@pytest.mark.parametrize("transport", ["serial-socket", "serial"])
def test_killed_host_leaves_the_firmware_vented_and_faulted(transport):
    """A host process driving fw_emu (real-time clock, pressure mode, inlet 0 open) is SIGKILLed:
    the firmware notices the silence after its heartbeat timeout, latches HEARTBEAT_LOST and vents.
    Observed afterwards on a new connection: to the same socket (fw_emu takes the newest client), or
    the pty reopened (fw_emu ignores the EIO of a pty without a reader and carries on)."""
    timeout_ms = 2500   # long enough for the observer to connect before it trips, even on a busy machine
    with Emulator(transport, lockstep=False) as emu:
        child = kill_host_after("PRESSURE", CHILD_HOST, emu.path, str(timeout_ms), transport)
        assert child.returncode == -signal.SIGKILL
        bus = open_bus(transport, emu.path)
        try:
            fw = FirmwareLink(bus)          # an observer: it sends nothing
            deadline = time.monotonic() + 10.0
            while time.monotonic() < deadline and not (fw.tm.faults and fw.tm.state == "FAULT"
                                                       and len(fw.tm.duty_pct) == 2):
                fw.drain(0.05)
            fw.tm.duty_pct.clear()
            fw.drain(0.3)                   # the telemetry after the fault (100 Hz)
        finally:
            bus.shutdown()
        assert emu.alive()
    assert [f["name"] for f in fw.tm.faults] == ["HEARTBEAT_LOST"]
    f = fw.tm.faults[0]
    assert timeout_ms < f["value"] <= timeout_ms + 2       # ms of silence when it tripped
    assert fw.tm.state == "FAULT" and fw.tm.fault_bits & BIT["HEARTBEAT_LOST"]
    # PRESSURE_TELEMETRY's signed duty: -100 % is the exhaust open the whole period, inlet shut
    assert fw.tm.duty_pct == {0: -100.0, 1: -100.0}


CHILD_NO_HEARTBEAT = r'''
import sys
from host.protocol.bus import open_bus
from host.target.firmware import FirmwareLink
fw = FirmwareLink(open_bus("serial-socket", sys.argv[1]))
fw.set_param("HEARTBEAT_TIMEOUT_MS", float(sys.argv[2]))
beats = None
while True:   # commands PRESSURE and a set-point, never a heartbeat
    fw.set_mode("pressure")
    fw.set_setpoints([50e3, 0.0])
    fw.drain(0.05)
    if beats is None and fw.tm.heartbeats:
        beats = fw.tm.heartbeats
    if beats is not None and fw.tm.heartbeats >= beats + 5 and len(fw.tm.duty_pct) == 2:
        print("SENT", flush=True)   # half a second of FW heartbeats after the commands
'''


@pytest.mark.alone
def test_killed_host_that_never_sent_a_heartbeat_left_nothing_pressurised():
    """A host that commands PRESSURE without ever sending a heartbeat, then is killed: the firmware
    must not be left pressurising with no watchdog (issue 21, finding 1): not in an active mode, no
    inlet open, as reported on a new connection."""
    timeout_ms = 300
    with Emulator("serial-socket", lockstep=False) as emu:
        kill_host_after("SENT", CHILD_NO_HEARTBEAT, emu.path, str(timeout_ms))
        bus = open_bus("serial-socket", emu.path)
        try:
            fw = FirmwareLink(bus)
            deadline = time.monotonic() + 10.0
            # three timeouts and more of silence, seen in the FW heartbeats (UPTIME_MS, its own clock)
            while time.monotonic() < deadline and not (fw.tm.heartbeats >= 10 and len(fw.tm.duty_pct) == 2):
                fw.drain(0.05)
        finally:
            bus.shutdown()
    assert fw.tm.state in ("IDLE", "VENT", "FAULT"), fw.tm.state
    assert all(d <= 0.0 for d in fw.tm.duty_pct.values()), fw.tm.duty_pct      # no inlet open


# ------------------------------------------------------------------- NaN / out-of-range sensor

T_BAD = 0.5   # the sensor of chamber 0 goes bad at this simulated time (its inlet open: surge_before)

SENSOR_CASES = {
    # name: (value chamber 0's sensor gives, the ADC count the firmware gets)
    "nan": (float("nan"), 0),                 # no value: the codec sends the bottom rail
    "above_12_bits": (1e9, FULL),             # beyond the ADC: saturates at the top rail
    "above_band": (ADC_MAX + 50, ADC_MAX + 50),
    "below_band": (ADC_MIN - 50, ADC_MIN - 50),
    "negative": (-30.0, 0),
}


# Before: a reading above the band latched SENSOR_RANGE and OVERPRESSURE (computed from the bad
# reading) in one tick and the one FAULT frame named OVERPRESSURE; the supervisor now checks the
# pressure only of a reading inside the band.
@pytest.mark.parametrize("case", list(SENSOR_CASES))
def test_bad_sensor_value_latches_sensor_range_vents_and_ends_cleanly(capsys, case):
    bad, count = SENSOR_CASES[case]
    k_bad = int(round(T_BAD / DT))

    def counts(k, c):
        return [bad, *c[1:]] if k >= k_bad else c

    # run_hil returns: no exception, no traceback
    r, sim = run_recorded(T_BAD + VENT_BOUND_S, surge_before(T_BAD), counts=counts)
    m = r.metrics
    names = [f["name"] for f in m["faults"]]
    # the reading is out of the sensor's band: SENSOR_RANGE, the cause, and only it is reported
    # (a reading above the band would convert to a pressure above the cap, which is not checked)
    assert names == ["SENSOR_RANGE"], f"the firmware reported {m['faults']}, not the bad sensor alone"
    got = m["faults"][names.index("SENSOR_RANGE")]
    assert got["chamber"] == 0 and got["value"] == count          # the ADC count it read
    assert got["fault_bits"] & BIT["SENSOR_RANGE"]
    k_f = fault_tick(got)
    assert k_f == k_bad                        # on the first bad reading
    assert_vented_from(sim, k_f)
    assert m["final_state"] == "FAULT"
    # the codec counts each count it had to saturate (every tick from k_bad, none retransmitted)
    assert m["lockstep_retransmits"] == 0
    assert m["adc_saturated"] == (0 if case in ("above_band", "below_band") else len(sim.inlet) - k_bad + 1)
    assert vent_time(r, k_f) < VENT_BOUND_S
    out = summary(capsys, m)
    assert "final state FAULT; faults: [" in out and "'SENSOR_RANGE'" in out
