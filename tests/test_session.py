"""host.loop.session: the one loop (a plant and the firmware stepped by a clock)."""

from __future__ import annotations

import math
import threading

import can
import pytest

from host.errors import SoftLoopError
from host.loop.clock import LockstepClock, WallClock
from host.loop.plant import Actuators, Measurement, Plant, SimPlant
from host.loop.session import HEARTBEAT_PERIOD_TICKS, SETPOINT_PERIOD_TICKS, Session
from host.protocol.codec import Codec


def test_pressure_session_follows_setpoints_and_closes():
    with Session("planar_arm") as s:
        assert s.n == 2 and not s.motor and s.t == 0.0
        rest = s.mocap()
        s.set_setpoints([2.0e5, 0.0])
        s.advance(2.0)
        assert s.k == 2000 and s.t == pytest.approx(2.0)
        assert s.state == "PRESSURE"
        assert s.fw.tm.pressure_pa[0] == pytest.approx(2.0e5, rel=0.03)
        tip = s.tip_position()
        assert tip[0] > rest[0] + 0.02  # the actuated chamber bends the arm toward +x
        assert math.dist(s.mocap(), tip) < 2e-3  # mocap: the true tip plus sub-mm noise
        with pytest.raises(SoftLoopError, match="2 channels"):
            s.set_setpoints([1e5])
        with pytest.raises(SoftLoopError, match="finite"):
            s.set_setpoints([float("nan"), 0.0])
        emu = s._emu
    assert s.sim is None and emu.proc.poll() is not None  # the firmware process is gone


def test_motor_session_moves_the_rods_through_the_firmware():
    with Session("tendon_arm") as s:
        assert s.motor and s.n == 4
        s.advance(0.5)
        x0 = s.tip_position()[0]
        s.set_inputs([0.0, 2e-3, 0.0])  # bend_x 2 mm of rod travel
        s.advance(2.0)
        assert s.state == "PRESSURE"
        assert s.tip_position()[0] - x0 > 3e-3
        rods = s.space.to_channels([0.0, 2e-3, 0.0])
        got = [s.fw.tm.position_m.get(c) for c in range(4)]
        assert got == pytest.approx(rods, abs=5e-5)  # the motor PID reached its rod set-points


def test_run_hil_is_a_program_over_the_same_session():
    """Lockstep is deterministic and run_hil drives the session's own schedule: a session held at
    the same set-points from t = 0 ends in the very same state as run_hil's last log row."""
    from host.loop.runner import RunConfig, run_hil

    sp = [3.0e4, 1.0e4]
    r = run_hil(RunConfig(link="serial-socket", duration_s=0.5, program=lambda t: list(sp), seed=4))
    with Session("planar_arm", seed=4, setpoints=sp) as s:
        s.advance(0.5)
        p = s.plant.channel_values()
        assert [p[0], p[1]] == [r.log["p_0"][-1], r.log["p_1"][-1]]
        assert s.mocap() == [r.log["mocap_x"][-1], r.log["mocap_z"][-1]]


# ------------------------------------------------------------------------------------------
# the seam: a plant that is a real robot, on a wall clock, over a mock link
# ------------------------------------------------------------------------------------------


class FakeRobot(Plant):
    """A real robot as the session sees it: its sensors are on the board (nothing to send), its
    valves are driven by the board (apply only records), its time passes by itself, and a mocap
    stream delivers samples when they arrive (here: a list of (arrival time, sample))."""

    steppable = False

    def __init__(self, cfg, stream):
        self.cfg, self.n, self.dt = cfg, len(cfg.chambers), float(cfg.sim.dt_s)
        self.stream = list(stream)
        self.applied: list = []
        self.steps = 0
        self.closed = False

    def reset(self):
        pass

    def sensors(self, t):
        return None

    def apply(self, actuators):
        self.applied.append(actuators)

    def step(self, dt):
        self.steps += 1

    def measurements(self, t):
        out = []
        while self.stream and self.stream[0][0] <= t + 1e-12:
            ta, y = self.stream.pop(0)
            out.append(Measurement("mocap", ta, y))
        return out

    def close(self):
        self.closed = True


class FakeBoard:
    """The board's side of a python-can virtual bus: answers PARAM_SET, records every frame."""

    def __init__(self, channel):
        self.codec = Codec()
        self.bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.frames: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self):
        pset = self.codec.id["PARAM_SET"]
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.02)
            if msg is None:
                continue
            self.frames.append((msg.arbitration_id, bytes(msg.data)))
            if msg.arbitration_id == pset:
                name, sig = self.codec.decode_raw(msg.arbitration_id, msg.data)
                self.bus.send(self.codec.encode("PARAM_VALUE", ID=sig["ID"], STATUS=0, VALUE=sig["VALUE"]))

    def stop(self):
        self._stop.set()
        self._thread.join()
        while True:  # what arrived after the thread's last read
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                break
            self.frames.append((msg.arbitration_id, bytes(msg.data)))
        self.bus.shutdown()

    def named(self, name):
        fid = self.codec.id[name]
        return [self.codec.decode_raw(i, d)[1] for i, d in self.frames if i == fid]


class FakeWall:
    """A wall clock that moves only when slept on (no real time in the test)."""

    def __init__(self):
        self.now_s = 100.0
        self.sleeps: list = []

    def now(self):
        return self.now_s

    def sleep(self, s):
        assert s > 0
        self.sleeps.append(s)
        self.now_s += s


def test_a_real_robot_plant_runs_on_the_wall_clock_with_no_change_to_the_loop():
    from host.hil_sim.robot_config import load_robot

    cfg = load_robot("planar_arm")
    # a mocap stream at ~100 Hz whose samples arrive with jitter, not on tick boundaries
    stream = [(0.0103 * i + 0.0004 * (i % 3), (0.01 * i, 0.2 + 0.001 * i)) for i in range(1, 40)]
    plant = FakeRobot(cfg, stream)
    board = FakeBoard("session_wallclock")
    wall = FakeWall()
    try:
        s = Session("planar_arm", link="can:virtual:session_wallclock", plant=plant,
                    clock=WallClock(now=wall.now, sleep=wall.sleep))
        with s:
            assert s._emu is None and s.sim is None  # no emulator, no simulator
            s.fw.tm.duty_pct.update({0: 40.0, 1: -25.0})  # what the board reported last
            s.set_setpoints([5e4, 0.0])
            s.run(400)
            assert s.k == 400 and s.t == pytest.approx(0.4)
            with pytest.raises(SoftLoopError, match="only a simulated plant"):
                s.tip_position()
            assert s.mocap() == list(stream[37][1])  # the last sample that arrived by t = 0.4
        assert plant.closed
    finally:
        board.stop()
    # the wall clock: one tick per millisecond of (fake) wall time, never a lockstep round trip
    assert wall.now_s == pytest.approx(100.0 + 0.4)
    assert board.named("HIL_SENSOR") == [] and board.named("HIL_ENCODER") == []
    assert plant.steps == 400
    # the board's outputs as the plant saw them: duty as on-time per 1 ms tick
    assert plant.applied[-1] == Actuators([400.0, 0.0], [0.0, 250.0])
    # the schedule, the same as in lockstep: heartbeats at 10 Hz, set-points at 100 Hz
    assert len(board.named("HOST_HEARTBEAT")) == 1 + 400 // HEARTBEAT_PERIOD_TICKS
    sps = board.named("PRESSURE_SETPOINT")
    assert len(sps) == 2 + 400 // SETPOINT_PERIOD_TICKS  # at the start, set_setpoints, then every 10 ticks
    assert all(f["SETPOINT_0"] == 5e4 for f in sps[1:])
    # every mocap sample that arrived went on to the firmware once, in order, as it arrived
    ys = [(f["Y_0"], f["Y_1"]) for f in board.named("MEASUREMENT")]
    assert ys == [pytest.approx(y, abs=1e-6) for _, y in stream[:38]]


def test_a_lockstep_clock_refuses_a_plant_that_cannot_be_stepped():
    from host.hil_sim.robot_config import load_robot

    cfg = load_robot("planar_arm")
    plant = FakeRobot(cfg, [])
    board = FakeBoard("session_lockstep_refused")
    try:
        with pytest.raises(SoftLoopError, match="cannot|can be stepped"):
            Session("planar_arm", link="can:virtual:session_lockstep_refused", plant=plant, clock=LockstepClock())
        assert plant.closed  # the session closed what it was given
    finally:
        board.stop()


@pytest.mark.alone
def test_wall_clock_against_a_free_running_fw_emu(tmp_path):
    """fw_emu without --lockstep ticks on its own 1 kHz timer; the session never lockstep-ticks it.
    The simulated plant's sensor counts reach it as HIL_SENSOR frames it reads at its own ticks,
    and its outputs (PRESSURE_TELEMETRY duty) reach the plant: the chamber fills toward its
    set-point and the firmware reads it filling. No assertion on time (the heartbeat timeout is
    raised to 5 s so that a host starved of CPU by other work is not what is tested)."""
    from host.protocol.dbc import REPO_ROOT

    src = (REPO_ROOT / "host/hil_sim/robots/planar_arm.toml").read_text()
    assert "heartbeat_timeout_ms = 300" in src
    robot = tmp_path / "planar_arm.toml"
    robot.write_text(src.replace("heartbeat_timeout_ms = 300", "heartbeat_timeout_ms = 5000"))
    with Session(str(robot), clock=WallClock(), setpoints=[3.0e4, 0.0]) as s:
        assert "--lockstep" not in s._emu.argv
        assert isinstance(s.plant, SimPlant)
        s.advance(1.5)
        assert s.state == "PRESSURE"
        assert s.fw.retransmits == 0
        assert s.plant.channel_values()[0] > 1.0e4      # the firmware's valve outputs filled the chamber
        assert s.fw.tm.pressure_pa.get(0, 0.0) > 1.0e4  # and its own sensor reading (our counts) saw it


def test_the_imus_reach_the_firmware_as_board_sensors():
    """The eight-chamber arm's IMUs are wired to the board: their samples go to the firmware as
    HIL_IMU frames at the IMUs' own rate (both halves of each sample) before the tick's
    HIL_SENSOR, and the firmware forwards each complete sample to the host (IMU_TELEMETRY)."""
    codec = Codec()
    if "HIL_IMU" not in codec.id:
        pytest.skip("this DBC has no HIL_IMU")
    seen = []
    with Session("eight_chamber_arm") as s:
        n_imu = len(s.cfg.imus)
        every = s.plant.imu_every
        real = s.fw.handle_raw

        def handle_raw(msg_id, data):
            if msg_id == codec.id["IMU_TELEMETRY"]:
                seen.append(codec.decode_raw(msg_id, data)[1])
            real(msg_id, data)

        s.fw.handle_raw = handle_raw
        s.advance(0.1)
        s.fw.drain(0.05)
    # samples taken at the end of steps 10, 20, ... (a 100 Hz IMU), handed over on the next tick
    want = sum(len(range(e, 100, e)) for e in every)
    assert n_imu == len(every) >= 1 and len(seen) == 2 * want
    assert {int(f["IMU"]) for f in seen} == set(range(n_imu))
    assert all(int(f["STATUS"]) == 0 for f in seen)  # OK: complete, not saturated


def test_softloop_run_leaves_a_can_trace_in_its_folder_by_default(tmp_path, capsys):
    import json

    from host import cli

    out = tmp_path / "run"
    assert cli.main(["run", "--link", "serial-socket", "--duration", "0.3", "--out", str(out), "--no-progress"]) == 0
    printed = capsys.readouterr().out
    trace = out / "can.log"
    assert trace.stat().st_size > 0 and f"can_log: {trace}" in printed
    assert json.loads((out / "metrics.json").read_text())["files"]["can_log"] == str(trace)
    out2 = tmp_path / "quiet"
    assert cli.main(["run", "--link", "serial-socket", "--duration", "0.3", "--out", str(out2), "--no-progress",
                     "--can-log", "none", "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    assert "can_log" not in m["files"] and not list(out2.glob("can*"))
    assert cli.main(["run", "--duration", "0.3", "--out", str(out2), "--can-log", str(tmp_path / "x.txt")]) != 0
    assert ".asc" in capsys.readouterr().err


def test_a_write_that_meets_a_dead_link_on_the_wall_clock_stops_the_run_as_a_silent_board():
    """On the wall clock a set-point write can meet the dead link before the reader does (a board
    unplugged): the run stops with BoardSilent, as the reader's does, after a vent is tried."""
    from host.errors import BoardSilent, LinkError
    from host.hil_sim.robot_config import load_robot
    from host.target.firmware import MODES

    cfg = load_robot("planar_arm")
    board = FakeBoard("session_dead_write")
    wall = FakeWall()
    try:
        s = Session("planar_arm", link="can:virtual:session_dead_write", plant=FakeRobot(cfg, []),
                    clock=WallClock(now=wall.now, sleep=wall.sleep))
        with s:
            s.run(5)

            def unplugged(sp):
                raise LinkError("serial write failed: [Errno 5] Input/output error")

            s._send = unplugged  # the next set-point write (tick 10) meets the dead link
            with pytest.raises(BoardSilent, match="stopped answering: serial write failed"):
                s.run(100)
            assert s.k < 20
    finally:
        board.stop()
    assert board.named("MODE_CMD")[-1]["MODE"] == MODES["vent"]  # the vent was tried
