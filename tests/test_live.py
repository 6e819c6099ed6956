"""The live runtime: a board on its own clock, the host on the wall clock, the robot real-time.

Without hardware: fw_emu on its real-time 1 kHz timer with ``--wire PATH`` is the board (its
HAL reads the ADC counts from the wiring file at its own ticks and writes its valve on-times
there), ``softloop robot-sim --wire PATH`` is the robot (the simulator stepped on the wall clock,
its chambers driven by those on-times, its mocap written to the file), and the host talks to
fw_emu exactly as to a board: ``--link serial:PTY``, measurements from ``--sensor wire:PATH``,
no HIL frame, no simulator in the host.

Nothing here asserts a time: the settling time is measured on the run's own time stamps and
compared with the lockstep figure of the same robot and step (the issue's check: within 2x), the
DeePC's tracking error has a generous bound (see the test), and the heartbeat timeouts are 5 s
where the test is not about them, so that a host starved of CPU on a loaded machine is not what
is tested.
"""

from __future__ import annotations

import contextlib
import json
import os
import pty
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from host.errors import BoardSilent
from host.protocol.dbc import REPO_ROOT
from host.target.emulator import find_fw_emu

#: on the wall clock (fw_emu on its own timer): make test runs these by themselves, after the others
pytestmark = pytest.mark.alone

SOFTLOOP = [sys.executable, "-m", "host.cli"]
STEP_PA = 3.0e4


def robot_file(tmp_path: Path, timeout_ms: int = 5000) -> Path:
    src = (REPO_ROOT / "host/hil_sim/robots/planar_arm.toml").read_text()
    assert "heartbeat_timeout_ms = 300" in src
    path = tmp_path / f"planar_arm_{timeout_ms}.toml"
    path.write_text(src.replace("heartbeat_timeout_ms = 300", f"heartbeat_timeout_ms = {timeout_ms}"))
    return path


def _first_line(proc: subprocess.Popen, what: str, timeout: float = 30.0) -> str:
    fd = proc.stdout.fileno()
    buf = b""
    deadline = time.monotonic() + timeout
    while b"\n" not in buf:
        left = deadline - time.monotonic()
        r, _, _ = select.select([fd], [], [], max(0.0, left))
        if not r:
            raise AssertionError(f"{what} printed nothing within {timeout} s")
        chunk = os.read(fd, 4096)
        if not chunk:
            raise AssertionError(f"{what} exited ({proc.wait()}): {proc.stderr.read().decode(errors='replace')}")
        buf += chunk
    return buf.split(b"\n", 1)[0].decode().strip()


class Rig:
    """robot-sim and fw_emu --wire, started; ``pty`` is the board's serial link."""

    def __init__(self, tmp_path: Path, robot: Path, fw_emu=None):
        self.wire = tmp_path / f"wire-{time.monotonic_ns()}"
        self.robot = robot
        self.robot_sim = subprocess.Popen([*SOFTLOOP, "robot-sim", "--robot", str(robot), "--wire", str(self.wire),
                                           "--json"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                          stdin=subprocess.DEVNULL)
        self.fw = None
        try:
            assert "on the wall clock" in _first_line(self.robot_sim, "robot-sim")
            self.fw = subprocess.Popen([str(fw_emu or find_fw_emu()), "--serial", "pty", "--wire", str(self.wire)],
                                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
            self.pty = _first_line(self.fw, "fw_emu")
        except BaseException:
            self.stop()
            raise
        self.link = f"serial:{self.pty}"
        self.sensor = f"wire:{self.wire}"

    def wire_file(self):
        from host.sense.wire import WireFile

        return WireFile(self.wire, create=False)

    def stop(self) -> dict:
        summary = {}
        for p in (self.fw, self.robot_sim):
            if p is None:
                continue
            if p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGCONT)
                p.terminate()
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        if self.robot_sim is not None and self.robot_sim.stdout is not None:
            out = self.robot_sim.stdout.read().decode(errors="replace").strip().splitlines()
            if out:
                with contextlib.suppress(ValueError):
                    summary = json.loads(out[-1])
        for p in (self.fw, self.robot_sim):
            if p is not None:
                for f in (p.stdout, p.stderr):
                    if f:
                        f.close()
        return summary


@contextlib.contextmanager
def rig(tmp_path, robot, fw_emu=None):
    r = Rig(tmp_path, robot, fw_emu)
    try:
        yield r
    finally:
        r.summary = r.stop()


def step(t: float) -> list:
    return [STEP_PA if t >= 0.5 else 0.0, 0.0]


#: the settling band on the board's reading: it carries the pressure sensor's noise (the
#: firmware's readings of a held 30 kPa spread over about +-600 Pa, 2 % of the step), so within
#: 2 % the last noise excursion decides, not the step (1.9 s in both runs, long after the
#: chamber got there); 5 % measures the step
SETTLE_BAND = 0.05


def fw_settle(log: dict, key: str = "fw_p", band: float = SETTLE_BAND) -> float | None:
    """Settling of the step on the firmware's own pressure reading (its telemetry, the log's
    ``fw_p_c``; a real robot's log has it as ``p_c``): the one value a real robot's run has, so
    the lockstep figure is taken on it too."""
    from host.loop.runner import compute_metrics

    lg = {"t": log["t"], "sp_0": log["sp_0"], "p_0": log[f"{key}_0"], "sp_1": log["sp_1"], "p_1": log[f"{key}_1"]}
    return compute_metrics(lg, 2, log["t"][1] - log["t"][0], band)["settle_time_s"]


# ------------------------------------------------------------------------------------------
# the wiring file
# ------------------------------------------------------------------------------------------


def test_the_wiring_file_layout_is_the_c_struct():
    """One layout: the Python mirror's size, offsets, magic and version are fw_emu's."""
    from host.sense import wire

    out = subprocess.run([str(find_fw_emu()), "--wire-layout"], capture_output=True, text=True, check=True).stdout
    c = json.loads(out)
    assert c["size"] == wire.SIZE and c["magic"] == wire.MAGIC and c["version"] == wire.VERSION
    assert c["channels"] == wire.CHANNELS and c["mocap_max"] == wire.MOCAP_MAX
    assert c["offsets"] == wire.OFFSETS


def test_wire_mocap_returns_each_fresh_sample_once_and_never_a_stale_one(tmp_path):
    from host.hil_sim.robot_config import load_robot
    from host.sense.source import SensorError
    from host.sense.wire import WireFile, WireMocap

    cfg = load_robot("planar_arm")
    with pytest.raises(SensorError, match="no wiring file"):
        WireMocap(tmp_path / "none", cfg)
    robot = WireFile(tmp_path / "w")
    src = WireMocap(tmp_path / "w", cfg)
    try:
        assert src.kind == "mocap" and src.dim == 2 and src.poll() == []
        now = time.monotonic()
        robot.write_mocap([0.01, -0.3], int((now - 0.002) * 1e9))
        got = src.poll(now)
        assert [s.value for s in got] == [(0.01, -0.3)] and got[0].seq == 1
        assert got[0].t_capture == pytest.approx(now - 0.002, abs=1e-6)
        assert src.poll(now + 0.001) == []          # the same sample is not returned twice
        robot.write_mocap([0.02, -0.3], int(now * 1e9))
        assert src.poll(now + 0.5) == []  # read half a second after its capture: stale, never returned
        robot.write_mocap([0.03, -0.3], int((now + 0.51) * 1e9))
        robot.write_mocap([0.04, -0.3], int((now + 0.52) * 1e9))  # the one before was overwritten unread
        assert [s.value for s in src.poll(now + 0.521)] == [(0.04, -0.3)]
        st = src.stats()
        assert st["samples"] == 2 and st["stale"] == 1 and st["missed"] == 1
        assert st["interval_mean_s"] == pytest.approx(0.522, abs=1e-6)  # captures at now - 2 ms and now + 520 ms
    finally:
        src.close()
        robot.close()
    (tmp_path / "bad").write_bytes(b"x" * 100)
    with pytest.raises(SensorError, match="not a wiring file"):
        WireMocap(tmp_path / "bad", cfg)


def test_the_watch_counts_late_and_missing_telemetry_and_a_silent_board():
    """TelemetryWatch on a fake clock: a PRESSURE_TELEMETRY 30 ms after the one before is one
    late arrival and two missing periods; its second group is not timed; SOLVER_STATUS only
    counts while PREDICTIVE; silence past the limit raises BoardSilent naming the link."""
    from host.loop.watchdog import TelemetryWatch
    from host.protocol.codec import Codec
    from host.target.firmware import FirmwareLink

    class NoBus:
        def send(self, msg):
            pass

    clock = [10.0]
    fw = FirmwareLink(NoBus(), Codec())
    w = TelemetryWatch(fw, motor=False, silent_s=1.0, link="serial:/dev/ttyACM0", now=lambda: clock[0])
    w.expect("SOLVER_STATUS", 0.125)
    c = fw.codec

    def frame(name, **sig):
        m = c.encode(name, **sig)
        fw.handle(m)

    def tel(group):
        frame("PRESSURE_TELEMETRY", GROUP=group, **{f"PRESSURE_{2 * group + j}": 0.0 for j in range(2)},
              **{f"DUTY_{2 * group + j}": 0 for j in range(2)})

    w.start()
    for t in (10.00, 10.01, 10.02, 10.05, 10.06):
        clock[0] = t
        tel(0)
        tel(1)  # the second group follows in the same tick: not timed
    assert w.received["PRESSURE_TELEMETRY"] == 5
    assert w.late["PRESSURE_TELEMETRY"] == 1 and w.missing["PRESSURE_TELEMETRY"] == 2
    assert w.max_gap_s["PRESSURE_TELEMETRY"] == pytest.approx(0.03)
    solver = dict(STATUS=1, ERROR=0, ITERATIONS=0, STEP=0, FAIL_STREAK=0, HELD=0)
    frame("SOLVER_STATUS", **solver)
    clock[0] = 10.5
    frame("SOLVER_STATUS", **solver)  # not PREDICTIVE (no heartbeat said so): not counted
    assert w.received["SOLVER_STATUS"] == 0
    w.check()  # 0.44 s since the last frame: under the limit
    clock[0] = 11.6
    with pytest.raises(BoardSilent, match=r"serial:/dev/ttyACM0 sent nothing for 1\.10 s \(limit 1 s\)"):
        w.check()
    assert w.report()["late"]["PRESSURE_TELEMETRY"] == 1


# ------------------------------------------------------------------------------------------
# fw_emu real time + robot-sim + the host on the wall clock
# ------------------------------------------------------------------------------------------


def test_a_pressure_step_settles_in_real_time_as_in_lockstep_and_the_jitter_is_reported(tmp_path):
    """(a) and (d). The same robot and 30 kPa step, in lockstep and live; the settling is
    measured on each run's own time stamps (the firmware's pressure reading, 5 % band:
    SETTLE_BAND), a measure, not a timed assertion."""
    from host.loop.runner import RunConfig, run_hil

    robot = robot_file(tmp_path)
    lock = run_hil(RunConfig(robot=str(robot), link="serial-socket", duration_s=2.5, program=step))
    t_lock = fw_settle(lock.log)
    assert t_lock is not None and t_lock > 0
    # a run the machine disturbed (a gap of more than 50 ms in the board's telemetry: fw_emu
    # starved of CPU and its ticks lost; or the host more than 50 ms late) measures the machine,
    # not the loop: it says so in its own metrics, and is run again (three tries; the last one
    # is asserted on)
    for attempt in range(3):
        with rig(tmp_path, robot) as r:
            live = run_hil(RunConfig(robot=str(robot), link=r.link, duration_s=2.5, program=step,
                                     sensor=r.sensor, can_log=str(tmp_path / "live.log")))
        tel = live.metrics["telemetry"]
        gap = tel["max_gap_s"]["PRESSURE_TELEMETRY"]
        if gap < 0.05 and live.metrics["max_late_s"] < 0.05:
            break
        print(f"\nlive run {attempt + 1} disturbed by the machine: the board's telemetry {gap * 1e3:.0f} ms apart, "
              f"the host {live.metrics['max_late_s'] * 1e3:.0f} ms late at most")
    m = live.metrics
    t_live = fw_settle(live.log, "p")  # the live log's channel values are the board's readings
    print(f"\n30 kPa step, {SETTLE_BAND:.0%} band: settles in {t_live} s live (fw_emu real time + robot-sim), "
          f"{t_lock} s in lockstep (the firmware's reading in both; the simulator's true pressure in lockstep: "
          f"{fw_settle(lock.log, 'p')} s; 2 % band: {m['settle_time_s']} s live, {fw_settle(lock.log, band=0.02)} s "
          "lockstep)")
    assert t_live is not None, "the live step never settled"
    assert t_live <= 2.0 * t_lock  # the issue's check, on the runs' own time stamps (not a timed assertion)
    assert m["final_state"] == "PRESSURE" and m["faults"] == [] and m["frames_dropped"] == 0
    assert live.log["p_0"][-1] == pytest.approx(STEP_PA, rel=0.05)  # the board's own reading
    assert r.summary["steps"] > 2000 and r.summary["board_ticks"] > 2000  # both ran in real time beside the host
    # what a real robot's run reports: the scoring's basis, late ticks, telemetry, the stream
    assert m["live"] is True and "no true tip" in m["scored_on"]
    assert m["late_ticks"] >= 0
    tel = m["telemetry"]
    assert tel["received"]["PRESSURE_TELEMETRY"] > 100 and tel["received"]["FW_HEARTBEAT"] > 10
    assert set(tel["late"]) == set(tel["missing"]) == {"PRESSURE_TELEMETRY", "FW_HEARTBEAT"}
    ms = m["measurement_stream"]
    print(f"measurement stream: {json.dumps(ms)}; late host ticks {m['late_ticks']}; telemetry late "
          f"{tel['late']} missing {tel['missing']}; robot-sim late steps {r.summary['late_steps']}")
    assert ms["samples"] > 100 and ms["source"]["stale"] >= 0
    # robot-sim stamps each sample at its step's wall time, k ms after its start: 10 ms apart
    # (or a multiple, for a sample the host missed), so the capture intervals' mean is >= 10 ms
    assert ms["capture_interval"]["mean_s"] >= 0.01 - 1e-6
    assert ms["latency"]["mean_s"] >= 0.0 and ms["latency"]["max_s"] >= ms["latency"]["mean_s"]
    for k in ("mean_s", "std_s", "max_s"):
        assert ms["forward_interval"][k] is not None
    # the host sent no HIL frame: the board read its sensors through its HAL
    from host.protocol.codec import Codec

    ids = {f"{Codec().id[n]:03X}" for n in ("HIL_SENSOR", "HIL_ENCODER")}
    sent = [ln.split()[2].split("#")[0] for ln in (tmp_path / "live.log").read_text().splitlines() if "#" in ln]
    assert sent and not ids & set(sent)


def _board_state(link: str, seconds: float = 0.6) -> str:
    """The state a board reports (its FW_HEARTBEAT), read on a fresh connection."""
    from host.protocol.bus import open_bus
    from host.target.firmware import FirmwareLink

    bus = open_bus("serial", link.split(":", 1)[1])
    try:
        fw = FirmwareLink(bus)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and fw.tm.heartbeats < 2:
            fw.drain(0.05)
        return fw.tm.state
    finally:
        bus.shutdown()


def _vented(r: Rig, n: int = 2) -> bool:
    w = r.wire_file()
    try:
        for _ in range(3):
            got = w._read("out_seq", ("inlet_us", "exhaust_us"))
            if got is not None:
                a, b = got
                return all(x == 0 for x in a[:n]) and all(x == 1000 for x in b[:n])
            time.sleep(0.01)
        return False
    finally:
        w.close()


def test_host_silence_makes_the_board_vent_and_fault(tmp_path):
    """(b) The host stops its heartbeats: the board (on its own clock) latches HEARTBEAT_LOST,
    goes to FAULT and vents: its exhaust valves open the whole tick, in the wiring file."""
    from host.hil_sim.robot_config import load_robot
    from host.loop.clock import WallClock
    from host.loop.plant import RobotPlant
    from host.loop.session import Session
    from host.sense.wire import WireMocap

    robot = robot_file(tmp_path, timeout_ms=300)
    cfg = load_robot(str(robot))
    with rig(tmp_path, robot) as r:
        # the host's own watch on the board generous (5 s): this test is about the board's
        with Session(str(robot), link=r.link, plant=RobotPlant(cfg, WireMocap(r.wire, cfg)),
                     clock=WallClock(board_silent_s=5.0), setpoints=[STEP_PA, 0.0]) as s:
            s.run(300)
            s.heartbeat_on = False
            for _ in range(30):  # at most 3 s on the wall clock; the board needs its 0.3 s timeout
                s.run(100)
                if s.state == "FAULT":
                    break
            assert s.state == "FAULT"
            assert "HEARTBEAT_LOST" in [f["name"] for f in s.fw.tm.faults]
            time.sleep(0.05)
            assert _vented(r)


def test_a_board_gone_silent_stops_the_run_with_a_clear_error_and_a_vent(tmp_path):
    """(c) fw_emu frozen (SIGSTOP: the board alive but silent) for longer than the silence limit:
    BoardSilent, and the vent the host sent is what the board does once it runs again; fw_emu
    killed: BoardSilent at once (the link failed)."""
    from host.hil_sim.robot_config import load_robot
    from host.loop.clock import WallClock
    from host.loop.plant import RobotPlant
    from host.loop.session import Session
    from host.sense.wire import WireMocap

    robot = robot_file(tmp_path)
    cfg = load_robot(str(robot))
    with rig(tmp_path, robot) as r:
        with Session(str(robot), link=r.link, plant=RobotPlant(cfg, WireMocap(r.wire, cfg)),
                     clock=WallClock(board_silent_s=1.0), setpoints=[STEP_PA, 0.0]) as s:
            s.run(300)
            assert s.state == "PRESSURE"
            os.kill(r.fw.pid, signal.SIGSTOP)
            with pytest.raises(BoardSilent, match=r"sent nothing for .* \(limit 1 s\).*vent"):
                s.run(20000)
            os.kill(r.fw.pid, signal.SIGCONT)
        deadline = time.monotonic() + 5.0
        while not _vented(r) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _vented(r)  # the vent sent while the board was frozen reached it
        assert _board_state(r.link) == "VENT"
    with rig(tmp_path, robot) as r:
        with Session(str(robot), link=r.link, plant=RobotPlant(cfg, WireMocap(r.wire, cfg)), clock=WallClock(),
                     setpoints=[STEP_PA, 0.0]) as s:
            s.run(300)
            r.fw.kill()
            r.fw.wait()
            with pytest.raises(BoardSilent, match="stopped answering|sent nothing"):
                s.run(20000)


# ------------------------------------------------------------------------------------------
# the command line: softloop run --link serial:PTY --sensor wire:PATH, and its bad input
# ------------------------------------------------------------------------------------------


def run_cli(*argv, timeout=120, env=None):
    return subprocess.run([*SOFTLOOP, *argv], capture_output=True, text=True, timeout=timeout,
                          env={**os.environ, **(env or {})})


def error_line(p) -> str:
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 1 and lines and "Traceback" not in p.stderr, p.stderr
    return lines[-1]


@pytest.fixture(scope="module")
def demo_deepc(tmp_path_factory):
    """The demo's DeePC (DEMO_DEEPC: T_ini 30, N 45, r 200, 8 Hz, its weights and input box) from
    a shorter babbling set (one training trial of 40 s instead of five of 60: 246 Hankel
    columns, enough for r 200), codegen and an fw_emu image of it (softloop flash)."""
    from host.cli import main
    from host.codegen.deepc_artifact import DEMO_DEEPC as d

    out = tmp_path_factory.mktemp("deepc")
    steps = [
        ["collect", "--robot", "planar_arm", "--duration", "40", "--trials", "2", "--sample-hz", str(d["sample_hz"]),
         "--out", str(out / "data.npz"), "--no-progress", "--can-log", "none"],
        ["train", "deepc", "--dataset", str(out / "data.npz"), "--t-ini", str(d["t_ini"]), "--horizon",
         str(d["horizon"]), "--r", str(d["r"]), "--q", d["q"], "--r-weight", d["r_weight"], "--lambda-y",
         str(d["lambda_y"]), "--lambda-g", str(d["lambda_g"]), "--u-min", d["u_min"], "--u-max", d["u_max"],
         "--out", str(out / "m.npz")],
        ["codegen", str(out / "m.npz"), "--out", str(out / "m.h")],
    ]
    for argv in steps:
        assert main(argv) == 0, argv
    from host.target import flash as flash_mod

    return out, flash_mod.flash("emu", out / "m.h")["image"]


def test_the_demos_deepc_closes_the_loop_in_real_time(tmp_path, demo_deepc):
    """(e) The firmware's paper-size DeePC on the wall clock: every step after the T_ini warm-up
    solved, the loop closed through the wire's mocap; the tracking error beside lockstep's.

    The bound is generous on purpose: the reference spans more than 20 mm (its amplitude), and
    lockstep tracks it within 2 mm here (test_predictive's smaller model: within 5 mm); the wall
    clock of a loaded machine is not reproducible (late host ticks, a measurement a tick late),
    so the live error is bounded by 5 mm -- four times less than the reference's swing, so that
    sitting still fails -- and its ratio to lockstep's is reported, not asserted."""
    d, image = demo_deepc
    robot = robot_file(tmp_path)
    common = ["--robot", str(robot), "--controller", "deepc", "--reference", "sine", "--period", "20",
              "--duration", "10", "--model", str(d / "m.npz"), "--header", str(d / "m.h"), "--no-baseline",
              "--json", "--no-progress"]
    p = run_cli("run", *common, "--link", "serial-socket", "--out", str(tmp_path / "lock"))
    assert p.returncode == 0, p.stderr
    lock = json.loads(p.stdout)
    for attempt in range(2):
        # a run the machine disturbed (robot-sim or the host more than 50 ms late, or a gap of
        # more than 50 ms in the board's telemetry: a measurement may then miss a model step)
        # says so in its own numbers and is run again; the last one is asserted on
        with rig(tmp_path, robot, fw_emu=image) as r:
            p = run_cli("run", *common, "--link", r.link, "--sensor", r.sensor, "--out", str(tmp_path / "live"))
        if p.returncode != 0:
            break
        live = json.loads(p.stdout)
        lates = (r.summary.get("max_late_s", 1.0), live["max_late_s"],
                 max(live["telemetry"]["max_gap_s"]["PRESSURE_TELEMETRY"] - 0.01, 0.0))
        if max(lates) < 0.05:
            break
        print(f"\nlive run {attempt + 1} disturbed by the machine: robot-sim, host, board late by "
              f"{', '.join(f'{x * 1e3:.0f}' for x in lates)} ms at most")
    assert p.returncode == 0, p.stderr
    live = json.loads(p.stdout)
    print(f"\nDeePC (T_ini 30, N 45, r 200, 8 Hz), sine of 20 s: mean tracking error {live['mean_tracking_error_mm']:.2f} mm "
          f"live (max {live['max_tracking_error_mm']:.2f}), {lock['mean_tracking_error_mm']:.2f} mm lockstep "
          f"(max {lock['max_tracking_error_mm']:.2f}); robot-sim late steps {r.summary.get('late_steps')}")
    for m in (lock, live):
        counts = m["solver_status_counts"]
        assert counts.get("WARMUP") == 30  # T_ini steps
        assert counts.get("SOLVED", 0) == m["predictive_steps"] - 30, counts  # every step after them
        assert m["final_state"] == "PREDICTIVE" and m["faults"] == []
    assert live["live"] is True and "no true tip" in live["scored_on"]
    assert live["measurement_stream"]["samples"] > 100 and "SOLVER_STATUS" in live["telemetry"]["received"]
    assert live["telemetry"]["received"]["SOLVER_STATUS"] > 0
    assert live["reference"]["pz_amplitude_m"] > 0.01
    assert 0 < live["mean_tracking_error_mm"] < 5.0


def test_bad_input_on_a_real_robots_run_one_line_each(tmp_path, demo_deepc):
    """Unplugged board, wrong baud rate (a pty that only carries noise), a board without a model
    asked for DeePC (left venting), and --sensor with an emulated link."""
    d, _ = demo_deepc
    robot = robot_file(tmp_path)
    base = ["--robot", str(robot), "--duration", "2", "--no-progress", "--out", str(tmp_path / "o")]
    line = error_line(run_cli("run", *base, "--link", "serial:/dev/ttyACM97", "--sensor", "wire:/tmp/none"))
    assert "no board at /dev/ttyACM97" in line and "plugged in" in line
    line = error_line(run_cli("run", *base, "--link", "serial", "--sensor", "wire:/tmp/none"))
    assert "real robot" in line and "serial:PATH" in line

    master, slave = pty.openpty()
    name = os.ttyname(slave)
    stop = threading.Event()

    def noise():  # what a UART at another rate reads like: bytes, never a valid frame
        k = 0
        os.set_blocking(master, False)
        while not stop.is_set():
            with contextlib.suppress(OSError):
                os.write(master, bytes((37 * (k + i)) & 0xFF or 1 for i in range(48)))
            with contextlib.suppress(OSError):
                os.read(master, 4096)
            k += 1
            time.sleep(0.01)

    from host.sense.wire import WireFile

    WireFile(tmp_path / "wire").close()  # a wiring file no robot writes: the sensor opens, the board is next
    th = threading.Thread(target=noise, daemon=True)
    th.start()
    try:
        line = error_line(run_cli("run", *base, "--link", f"serial:{name}", "--baud", "9600", "--sensor",
                                  f"wire:{tmp_path / 'wire'}"))
    finally:
        stop.set()
        th.join()
        os.close(master)
        os.close(slave)
    assert line.endswith(f"no telemetry at 9600 baud from {name}: check --baud and the cable")

    with rig(tmp_path, robot) as r:  # fw_emu without a model
        line = error_line(run_cli("run", *base, "--duration", "10", "--controller", "deepc", "--model", str(d / "m.npz"), "--header",
                                  str(d / "m.h"), "--no-baseline", "--link", r.link, "--sensor", r.sensor))
        assert f"the board on {r.link} has no model built in" in line and "softloop flash" in line
        time.sleep(0.05)
        assert _vented(r)  # left venting: exhaust open the whole tick (VENT, or FAULT once no host is heard)
