"""`softloop collect` on a real robot, without hardware: the board is fw_emu on its own real-time
clock with its HAL wired (`--wire`) to `softloop robot-sim`, the simulator on the wall clock as the
robot; the host babbles through the board's serial pty and takes y from the robot's mocap
(`--sensor wire:PATH`).

Checked: the dataset's shape (no state x), the inputs within the robot file's limits, the measured
sample-time jitter in its meta, `softloop train deepc` and `softloop evaluate --method era` accept
it, and a collect whose sensor is lost stops in one line, keeping the trials finished before it in a
separate `.partial.npz`. Nothing is timed: every bound below is what the code guarantees, stated
beside it.
"""
from __future__ import annotations

import json
import os
import select
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from host.hil_sim.actuation import InputSpace
from host.hil_sim.robot_config import load_robot
from host.learn.datasets import load_dataset
from host.loop.collect import dataset_meta
from host.target.emulator import find_fw_emu

#: on the wall clock (fw_emu on its own timer): make test runs these by themselves, after the others
pytestmark = pytest.mark.alone

ROOT = Path(__file__).resolve().parents[1]
#: the planar arm with a 2 s host-silence timeout instead of its 300 ms: on a loaded shared CI
#: machine the host (or fw_emu) can stall for longer than 300 ms, which the board rightly treats as
#: a lost host (HEARTBEAT_LOST, vent); that behaviour is the live runtime's test, not this one's
HEARTBEAT_TIMEOUT_MS = 2000


@pytest.fixture
def robot(tmp_path) -> str:
    src = (ROOT / "host" / "hil_sim" / "robots" / "planar_arm.toml").read_text()
    line = next(ln for ln in src.splitlines() if ln.startswith("heartbeat_timeout_ms"))
    path = tmp_path / "planar_arm.toml"
    path.write_text(src.replace(line, f"heartbeat_timeout_ms = {HEARTBEAT_TIMEOUT_MS}"))
    return str(path)


def cli(args, timeout=180):
    return subprocess.run([sys.executable, "-m", "host.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout)


def _first_line(proc, timeout_s: float) -> str:
    """The first stdout line of ``proc`` (fw_emu prints its pty, robot-sim its banner)."""
    buf = b""
    fd = proc.stdout.fileno()
    deadline = time.monotonic() + timeout_s
    while b"\n" not in buf:
        left = deadline - time.monotonic()
        assert left > 0, f"{proc.args} printed nothing within {timeout_s} s"
        r, _, _ = select.select([fd], [], [], left)
        if r:
            chunk = os.read(fd, 4096)
            assert chunk, f"{proc.args} exited: {proc.stderr.read().decode(errors='replace')}"
            buf += chunk
    return buf.split(b"\n", 1)[0].decode().strip()


class Bench:
    """fw_emu --serial pty --wire PATH (the board) and softloop robot-sim --wire PATH (the robot)."""

    def __init__(self, tmp: Path, robot: str, robot_duration_s: float | None = None):
        self.wire = tmp / "wire"
        self.procs = []
        emu = subprocess.Popen([str(find_fw_emu()), "--serial", "pty", "--wire", str(self.wire)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, stdin=subprocess.DEVNULL)
        self.procs.append(emu)
        self.pty = _first_line(emu, 20)
        argv = [sys.executable, "-m", "host.cli", "robot-sim", "--robot", robot, "--wire", str(self.wire)]
        if robot_duration_s is not None:
            argv += ["--duration", str(robot_duration_s)]
        self.sim = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    stdin=subprocess.DEVNULL)
        self.procs.append(self.sim)
        _first_line(self.sim, 60)  # printed once the simulator is built, just before it steps

    def close(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                p.terminate()
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            for f in (p.stdout, p.stderr):
                f.close()


@pytest.fixture
def bench(tmp_path, robot):
    b = Bench(tmp_path, robot)
    yield b
    b.close()


def test_two_trial_real_time_collect_then_train_and_evaluate(bench, robot, tmp_path):
    ds_path = tmp_path / "real.npz"
    duration, hz = 8.0, 8.0
    p = cli(["collect", "--robot", robot, "--link", f"serial:{bench.pty}", "--sensor", f"wire:{bench.wire}",
             "--trials", "2", "--duration", str(duration), "--sample-hz", str(hz), "--out", str(ds_path),
             "--json", "--no-progress"])
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    n = int(duration * hz)
    assert (info["train"], info["val"], info["samples"], info["states"]) == (1, 1, 2 * n, 0)

    cfg = load_robot(robot)
    space = InputSpace(cfg)
    ds = load_dataset(ds_path)
    assert ds.dt == pytest.approx(1 / hz) and not ds.has_state and ds.state_names == []
    assert ds.input_names == list(cfg.robot.inputs) and ds.output_names == list(cfg.robot.outputs)
    for tr in ds.trials:
        assert tr.x is None
        assert tr.u.shape == (n, space.m) and tr.y.shape == (n, len(cfg.robot.outputs))
        # the babble's inputs, within the robot file's limits (the set-points sent, exactly)
        assert np.all(tr.u >= np.array(space.lo)) and np.all(tr.u <= np.array(space.hi))
        assert np.ptp(tr.u) > 0.05 * (max(space.hi) - min(space.lo))  # it babbles, it does not hold
        assert np.all(np.isfinite(tr.y)) and np.ptp(tr.y, axis=0).max() > 1e-3  # the tip moved (m)

    timing = dataset_meta(ds_path)["timing"]
    iv, st, lat = timing["sensor_intervals"], timing["sensor_stats"], timing["latency"]
    nominal = 1.0 / cfg.mocap.rate_hz
    assert iv["nominal_interval_s"] == pytest.approx(nominal)
    # robot-sim stamps each mocap sample with its step's scheduled wall time t0 + k dt, every
    # 1 / rate: every interval is a whole number of nominal periods (one, unless a sample was lost)
    assert iv["interval_min_s"] >= 0.99 * nominal
    assert iv["interval_mean_s"] >= 0.99 * nominal and iv["interval_std_s"] >= 0.0
    assert iv["interval_max_s"] >= iv["interval_mean_s"]
    # the collect ran at least its trials' wall time: at least half the samples of it arrived
    assert iv["samples"] >= 0.5 * 2 * duration / nominal
    assert st["dropouts"] == 0  # the simulated mocap always sees the tip
    assert st["samples"] == iv["samples"]
    # a sample older than the source's max age (100 ms) at poll time is stale, never returned: so
    # no returned sample was received more than that after its capture
    assert 0.0 <= lat["latency_mean_s"] <= lat["latency_max_s"] <= 0.1
    assert timing["wall_clock"]["late_ticks"] >= 0
    assert timing["board"]["telemetry"]["received"]["PRESSURE_TELEMETRY"] > 0
    for tr in timing["trials"]:
        assert tr["grid_points_held"] == 0  # every sample time lies between two captures

    model = tmp_path / "deepc.npz"
    p = cli(["train", "deepc", "--dataset", str(ds_path), "--t-ini", "2", "--horizon", "2", "--r", "0",
             "--out", str(model), "--json"])
    assert p.returncode == 0, p.stderr
    assert model.stat().st_size > 0
    p = cli(["evaluate", "--dataset", str(ds_path), "--method", "era", "--option", "order=2", "--horizons", "1,4",
             "--json"])
    assert p.returncode == 0, p.stderr
    ev = json.loads(p.stdout)
    assert ev["n_val_trials"] == 1 and [h["steps"] for h in ev["horizons"]] == [1, 4]
    assert all(np.isfinite(h["rmse"]) for h in ev["horizons"])


def test_a_lost_sensor_stops_the_collect_and_keeps_the_finished_trials(tmp_path, robot):
    # the robot stops after 12 wall s; the collect (5 trials of 1 s rest + 2 s) started once it
    # steps has then run 12 s less its own start-up (a few s): at least one trial, never all five
    b = Bench(tmp_path, robot, robot_duration_s=12)
    try:
        ds_path = tmp_path / "lost.npz"
        p = cli(["collect", "--robot", robot, "--link", f"serial:{b.pty}", "--sensor", f"wire:{b.wire}",
                 "--trials", "5", "--duration", "2", "--sample-hz", "10", "--out", str(ds_path), "--no-progress"])
    finally:
        b.close()
    assert p.returncode != 0
    err = p.stderr.strip().splitlines()
    assert len(err) == 1 and "the collect stopped during trial" in err[0] and "no mocap sample" in err[0], p.stderr
    assert not ds_path.exists()  # the dataset's own path is never a partial dataset
    partial = tmp_path / "lost.partial.npz"
    assert partial.exists(), err[0]
    ds = load_dataset(partial)
    assert 1 <= len(ds.trials) < 5 and all(len(tr) == 20 for tr in ds.trials)
    assert "stopped" in dataset_meta(partial)["timing"]


def test_bad_real_robot_arguments_are_one_line_errors(tmp_path, robot):
    for args, want in (
        (["--sensor", f"wire:{tmp_path / 'w'}"], "--sensor is for a real robot"),  # the emulator's link
        (["--link", f"serial:{tmp_path / 'ttyNONE'}", "--sensor", f"wire:{tmp_path / 'w'}"], "no board at"),
        (["--link", f"serial:{tmp_path / 'ttyNONE'}"], "--sensor"),
    ):
        p = cli(["collect", "--robot", robot, "--trials", "2", "--duration", "1", "--no-progress",
                 "--out", str(tmp_path / "x.npz"), *args])
        assert p.returncode != 0
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and want in lines[0], (args, p.stderr)
        assert not (tmp_path / "x.npz").exists()
    # --baud without a board's serial link: options that do not go together, a usage error (the
    # usage, then the one line naming --baud; exit 2)
    p = cli(["collect", "--robot", robot, "--trials", "2", "--duration", "1", "--no-progress",
             "--out", str(tmp_path / "x.npz"), "--baud", "115200"])
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and "--baud" in lines[-1] and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "x.npz").exists()
