"""Every robot closes its loop through the firmware (fw_emu in lockstep) over both emulated
links, its data can be collected, and a run that goes unstable stops with its log kept."""

from __future__ import annotations

import csv
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.hil_sim.robot_config import ROBOTS_DIR, load_robot

pytest.importorskip("pybullet")

from host.loop.runner import RunConfig, run_hil  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
FW = ROOT / "build" / "host" / "fw_emu"
pytestmark = pytest.mark.skipif(not FW.exists(), reason="fw_emu not built (make firmware)")

CHAIN = ["swimmer", "six_input_arm", "tendon_arm", "eight_chamber_arm"]


def _at(log, name, t):
    i = min(range(len(log["t"])), key=lambda j: abs(log["t"][j] - t))
    return log[name][i]


@pytest.mark.parametrize("link", ["slcan", "serial"])
@pytest.mark.parametrize("robot", CHAIN)
def test_each_robot_runs_its_default_program_through_the_firmware(robot, link):
    """3 simulated seconds of the default program (a step on the first input at 0.5 s): the
    firmware's inner loop (pressure PID, or the motor position PID) settles the first channel
    and holds it, no fault, no frame lost, and the robot moves."""
    cfg = load_robot(robot)
    res = run_hil(RunConfig(robot=robot, link=link, duration_s=3.0))
    m, log = res.metrics, res.log
    assert m["final_state"] == "PRESSURE" and m["faults"] == []
    assert m["frames_dropped"] == 0
    motor = cfg.robot.actuator == "motor"
    assert m["actuator"] == ("motor" if motor else "pneumatic")
    assert m["settle_time_s"] is not None and m["settle_time_s"] < (1.0 if motor else 0.5)
    v = "x" if motor else "p"
    sp, got = _at(log, "sp_0", 2.9), _at(log, f"{v}_0", 2.9)
    fw = _at(log, f"fw_{v}_0", 2.9)
    if motor:
        assert got == pytest.approx(sp, abs=20e-6)           # 20 um of a 1 mm step
        assert fw == pytest.approx(got, abs=2e-6)            # MOTOR_TELEMETRY = encoder position
        assert m["travel_exceeded_samples"] == 0
    else:
        assert got == pytest.approx(sp, rel=0.03)
        assert fw == pytest.approx(got, abs=0.01 * sp + 500)  # PRESSURE_TELEMETRY
        assert m["cap_exceeded_samples"] == 0
    moved = math.dist([log["tip_x"][0], log["tip_y"][0], log["tip_z"][0]],
                      [log["tip_x"][-1], log["tip_y"][-1], log["tip_z"][-1]])
    assert moved > 5e-4, moved


def test_run_cli_checks_the_mode_and_writes_its_files(tmp_path):
    bad = subprocess.run([sys.executable, "-m", "host.cli", "run", "--robot", "tendon_arm", "--mode", "pressure",
                          "--duration", "0.5"], capture_output=True, text=True)
    assert bad.returncode == 1 and "use --mode position" in bad.stderr
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "host.cli", "run", "--robot", "tendon_arm", "--mode", "position",
                        "--duration", "1.5", "--link", "serial", "--json", "--out", str(out), "--no-progress"],
                       capture_output=True, text=True, check=True)
    m = json.loads(r.stdout)
    assert m["actuator"] == "motor" and len(m["position_rmse_mm"]) == 4
    assert (out / "position.png").stat().st_size > 10_000 and (out / "log.csv").exists()
    r = subprocess.run([sys.executable, "-m", "host.cli", "run", "--robot", "swimmer", "--duration", "1.0",
                        "--out", str(tmp_path / "sw"), "--no-progress"], capture_output=True, text=True, check=True)
    assert "base displacement (mm)" in r.stdout and "pressure RMSE" in r.stdout


def test_unstable_run_stops_with_a_clear_message_and_keeps_its_log(tmp_path):
    text = (ROBOTS_DIR / "six_input_arm.toml").read_text()
    text = re.sub(r"^bending_moment_nm_per_pa = 4.3e-8", "bending_moment_nm_per_pa = 4.3e-4", text, flags=re.M)
    f = tmp_path / "unstable_arm.toml"
    f.write_text(text)
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "host.cli", "run", "--robot", str(f), "--duration", "3",
                        "--out", str(out), "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 1
    assert "went unstable" in r.stderr and "log.csv" in r.stderr
    assert re.search("sanity limit|velocity limit", r.stderr)
    rows = list(csv.DictReader((out / "log.csv").open()))
    assert 10 < len(rows) < 3000                            # up to the moment it stopped
    assert all(math.isfinite(float(rw["tip_x_m"])) for rw in rows)
    m = json.loads((out / "metrics.json").read_text())
    assert re.search("sanity limit|velocity limit", m["aborted"])


@pytest.mark.parametrize("robot", ["planar_arm", *CHAIN])
def test_collect_babbles_every_robot_into_a_dataset(tmp_path, robot):
    from host.hil_sim.actuation import InputSpace
    from host.loop.collect import collect
    from host.learn.datasets import load_dataset, save_dataset

    cfg = load_robot(robot)
    ds = collect(robot=robot, duration_s=2.0, trials=2, val_trials=1, sample_hz=50.0, progress=False)
    path = save_dataset(ds, tmp_path / f"{robot}.npz")
    ds = load_dataset(path)
    sp = InputSpace(cfg)
    assert [len(ds.train), len(ds.val)] == [1, 1]
    for tr in ds.trials:
        assert tr.u.shape == (100, len(cfg.robot.inputs)) and tr.y.shape == (100, len(cfg.robot.outputs))
        assert tr.x is not None and tr.x.shape[1] == len(ds.state_names) > 0
        assert np.all(tr.u >= np.array(sp.lo) - 1e-9) and np.all(tr.u <= np.array(sp.hi) + 1e-9)
        assert np.ptp(tr.u, axis=0).max() > 0                     # it babbles
        assert np.ptp(tr.y, axis=0).max() > 1e-4                  # and the robot moves
        if sp.pairs:                                              # u[2j] - bias = -(u[2j+1] - bias)
            for a, b in sp.pairs:
                assert np.allclose(tr.u[:, a] - sp.bias, -(tr.u[:, b] - sp.bias))
    assert ds.units["u"] == sp.unit


def test_collect_with_images_records_one_camera_frame_per_sample(tmp_path):
    from host.loop.collect import collect
    from host.learn.datasets import load_dataset, save_dataset

    ds = collect(robot="six_input_arm", duration_s=1.0, trials=2, val_trials=1, images=True, progress=False)
    assert ds.dt == pytest.approx(1 / 30)                         # the camera's rate
    ds = load_dataset(save_dataset(ds, tmp_path / "img.npz"))
    for tr in ds.trials:
        assert tr.images.shape == (30, 128, 128) and tr.images.dtype == np.uint8
        dark = (tr.images < 100).reshape(30, -1).sum(1)
        assert (dark > 50).all()                                  # the black arm on white
    with pytest.raises(Exception, match="no camera"):
        collect(robot="swimmer", duration_s=1.0, trials=2, images=True, progress=False)


@pytest.mark.parametrize("robot", ["swimmer", "six_input_arm"])
def test_bench_hil_reports_each_robots_real_time_factor_and_camera_rate(robot):
    """The benchmark's JSON for a robot (numbers are benchmarks; only their presence and sanity
    are tested, never a speed)."""
    r = subprocess.run([sys.executable, "-m", "host.cli", "bench", "hil", "--robot", robot, "--json",
                        "--link", "serial-socket", "--repeats", "1", "--duration", "0.5"],
                       capture_output=True, text=True, check=True)
    d = json.loads(r.stdout)
    assert d["robot"] == robot and d["tick_hz"] == 1000
    link = d["real_time_factor_by_link"]["serial-socket"]
    assert d["link"] == "serial-socket" and link["frames_dropped"] == 0
    # the numbers are what they say: one run, so its factor is the median and the headline, and
    # us_per_tick is the wall time of one 1 kHz tick at that factor; the goal verdict follows them
    assert len(link["runs"]) == 1 and link["real_time_factor"] == link["runs"][0] == d["real_time_factor"]
    assert math.isfinite(d["real_time_factor"])
    assert link["us_per_tick"] == pytest.approx(1e3 / d["real_time_factor"])
    goal = d["goal_real_time_factor"]
    assert d["meets_goal"] == (None if goal is None else d["real_time_factor"] >= goal)
    if robot == "swimmer":
        assert d["goal_real_time_factor"] == 2.0 and "camera_fps" not in d
    else:
        assert d["camera"] == "128x128 grey" and d["goal_camera_fps_128"] == 100.0
        assert math.isfinite(d["camera_fps"]) and math.isfinite(d["camera_fps_128_grey"])
        assert d["camera_meets_goal"] == (d["camera_fps_128_grey"] >= d["goal_camera_fps_128"])
