"""The command line as a user meets it: help, JSON output, files, and clear errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from host.learn.datasets import SOFT_ARM_MAT
from host.protocol.dbc import REPO_ROOT
from host.target.emulator import find_fw_emu

SOFTLOOP = [sys.executable, "-m", "host.cli"]


def run(args, **kw):
    return subprocess.run(SOFTLOOP + args, capture_output=True, text=True, cwd=REPO_ROOT, timeout=300, **kw)


def _subcommands():
    import argparse

    from host.cli import build_parser

    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return sorted(sub.choices)


def test_every_subcommand_is_listed_and_has_help():
    subs = _subcommands()
    assert {"run", "bench", "demo", "collect", "evaluate", "experiment", "train", "codegen"} <= set(subs)
    top = run(["--help"])
    assert top.returncode == 0
    for s in subs:
        assert s in top.stdout
        p = run([s, "--help"])
        assert p.returncode == 0, (s, p.stderr)
        assert f"usage: softloop {s}" in p.stdout


@pytest.mark.parametrize("args", [["run"], ["bench"], ["demo"]])
def test_help_names_the_options(args):
    p = run(args + ["--help"])
    assert p.returncode == 0, p.stderr
    for word in {("run",): ["--link", "--duration", "--setpoints", "--json"],
                 ("bench",): ["hil", "learn", "--json"], ("demo",): ["--out"]}[tuple(args)]:
        assert word in p.stdout


def test_run_json_and_files(tmp_path):
    sp = tmp_path / "sp.csv"
    sp.write_text("t_s,chamber_0_kpa,chamber_1_kpa\n0.0,0,0\n0.3,30,10\n")
    p = run(["run", "--robot", "planar_arm", "--mode", "pressure", "--link", "serial", "--duration", "1.2",
             "--setpoints", str(sp), "--out", str(tmp_path / "o"), "--json", "--no-progress"])
    assert p.returncode == 0, p.stderr
    m = json.loads(p.stdout)  # stdout is exactly one JSON object
    for key in ("pressure_rmse_kpa", "settle_time_s", "cap_exceeded_samples", "frames_dropped", "real_time_factor"):
        assert key in m
    assert len(m["pressure_rmse_kpa"]) == 2
    assert m["settle_step"] == {"t_s": pytest.approx(0.3, abs=0.011), "from_kpa": 0.0, "to_kpa": 30.0}
    assert m["cap_exceeded_samples"] == 0
    for f in ("log.csv", "pressure.png", "metrics.json"):
        assert (tmp_path / "o" / f).stat().st_size > 0
    header = (tmp_path / "o" / "log.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["t_s", "sp_0_pa", "sp_1_pa"]  # the units in the names (issue 22)
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["settle_time_s"] == m["settle_time_s"]


@pytest.mark.parametrize("link,message", [
    ("serial:/dev/does-not-exist", "does not exist"),
    ("can:slcan:/dev/does-not-exist", "does not exist"),
    ("can:socketcan:nosuchcan0", "does not exist"),
    ("carrier-pigeon", "unknown link"),
])
def test_a_link_that_does_not_exist_is_an_error_not_a_traceback(link, message, tmp_path):
    p = run(["run", "--link", link, "--duration", "1", "--out", str(tmp_path), "--no-progress"])
    assert p.returncode != 0
    assert message in p.stderr
    assert "Traceback" not in p.stderr


def test_bad_robot_file_names_the_parameter(tmp_path):
    src = (REPO_ROOT / "host/hil_sim/robots/planar_arm.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(src.replace("youngs_modulus_pa = 1.5e6", "youngs_modulus_pa = -3.0"))
    p = run(["run", "--robot", str(bad), "--duration", "1", "--out", str(tmp_path), "--no-progress"])
    assert p.returncode != 0
    assert "arm.youngs_modulus_pa" in p.stderr
    assert "Traceback" not in p.stderr


def test_bad_setpoint_csv_is_refused_with_its_line(tmp_path):
    sp = tmp_path / "sp.csv"
    sp.write_text("t_s,chamber_0_kpa\n0.0,0\n0.5,abc\n")
    p = run(["run", "--link", "serial", "--setpoints", str(sp), "--out", str(tmp_path), "--no-progress"])
    assert p.returncode != 0
    assert "sp.csv:3" in p.stderr and "Traceback" not in p.stderr


def test_fw_emu_unknown_option_prints_usage_and_fails():
    p = subprocess.run([str(find_fw_emu()), "--frobnicate"], capture_output=True, text=True, timeout=10)
    assert p.returncode == 2
    assert "usage: fw_emu" in p.stderr
    p = subprocess.run([str(find_fw_emu())], capture_output=True, text=True, timeout=10)
    assert p.returncode == 2 and "give exactly one link" in p.stderr
    p = subprocess.run([str(find_fw_emu()), "--can", "socketcan:nosuchcan0"], capture_output=True, text=True, timeout=10)
    assert p.returncode == 1 and "nosuchcan0" in p.stderr


def test_fw_emu_prints_its_pty_first():
    proc = subprocess.Popen([str(find_fw_emu()), "--serial", "pty"], stdout=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline().strip()
        assert line.startswith("/dev/pts/") and os.path.exists(line)
    finally:
        proc.terminate()
        assert proc.wait(timeout=5) == 0


def test_fw_emu_serial_socket_prints_its_path_and_removes_it():
    import stat

    proc = subprocess.Popen([str(find_fw_emu()), "--serial", "socket", "--lockstep"], stdout=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.endswith(".sock") and stat.S_ISSOCK(os.stat(path).st_mode)
    finally:
        proc.terminate()
        assert proc.wait(timeout=5) == 0
    assert not os.path.exists(path)


ARM_MAT = SOFT_ARM_MAT


def test_evaluate_json_on_the_real_arm():
    p = run(["evaluate", "--dataset", str(ARM_MAT), "--method", "era", "--stride", "4", "--json"])
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["method"] == "era"
    assert [h["steps"] for h in r["horizons"]] == [1, 5, 10, 12]  # 1, 5, 10 steps and 1 s at 12 Hz
    for h in r["horizons"]:
        assert set(h) == {"steps", "seconds", "rmse", "persistence_rmse", "arx_rmse"}
        assert h["rmse"] < h["persistence_rmse"]
    assert r["horizons"][3]["seconds"] == pytest.approx(1.0, abs=0.01)


def test_evaluate_refuses_unknown_options_and_bad_datasets(tmp_path):
    p = run(["evaluate", "--dataset", str(ARM_MAT), "--method", "dmdc", "--option", "rank=3"])
    assert p.returncode == 1 and "dmdc has no option rank" in p.stderr and "Traceback" not in p.stderr
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not a zip")
    p = run(["evaluate", "--dataset", str(bad), "--method", "era"])
    assert p.returncode == 1 and "not a readable .npz dataset" in p.stderr and "Traceback" not in p.stderr


def test_collect_then_rom_sweep(tmp_path):
    ds = tmp_path / "babble.npz"
    p = run(["collect", "--robot", "planar_arm", "--duration", "6", "--trials", "3", "--out", str(ds),
             "--json", "--no-progress"])
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert (info["train"], info["val"], info["samples"], info["states"]) == (2, 1, 1800, 20)
    p = run(["experiment", "rom-sweep", "--dataset", str(ds), "--ranks", "2,6", "--fractions", "0.5,1.0",
             "--fraction-rank", "4", "--out", str(tmp_path / "sweep"), "--json", "--no-progress"])
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert [row["r"] for row in r["by_rank"]] == [2, 6]
    assert [row["fraction"] for row in r["by_data"]] == [0.5, 1.0]
    assert r["by_data"][0]["train_samples"] == 600 and r["by_data"][1]["train_samples"] == 1200
    for row in r["by_rank"] + r["by_data"]:
        for m in ("era", "dmdc", "opinf", "lopinf"):
            assert row[m] is not None and 0 < row[m] < 0.2, (row, r["failures"])  # metres, at 1 s
    assert r["failures"] == []
    assert (tmp_path / "sweep" / "rom_sweep.png").stat().st_size > 0


def test_demo_pressure_part_runs_as_the_readme_says(tmp_path):
    """`softloop demo --no-deepc`: the HIL pressure run of make demo (the DeePC part is covered
    by tests/test_predictive.py and tests/test_deepc.py)."""
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "host.cli", "demo", "--no-deepc", "--duration", "1.5", "--out",
                        str(tmp_path), "--no-progress"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "pressure run done" in r.stdout
    for f in ("pressure.png", "log.csv", "metrics.json"):
        assert (tmp_path / "pressure" / f).exists()


def test_static_curve_then_train_deepc_on_it(tmp_path):
    """`softloop static-curve` measures the settled curve through fw_emu; `train deepc
    --static-curve` puts it in the artifact's reference (not in its hash); a file that is not a
    curve is refused in one line."""
    ds, curve = tmp_path / "babble.npz", tmp_path / "curve.json"
    p = run(["collect", "--robot", "planar_arm", "--duration", "6", "--trials", "3", "--sample-hz", "8",
             "--out", str(ds), "--no-progress"])
    assert p.returncode == 0, p.stderr
    p = run(["static-curve", "--dataset", str(ds), "--out", str(curve), "--levels", "4", "--settle", "0.5",
             "--average", "0.2", "--no-progress"])
    assert p.returncode == 0, p.stderr
    sweep = json.loads(curve.read_text())
    assert sweep["direction"] == ["up"] * 4 + ["down"] * 3 and len(sweep["y"]) == 7
    base = ["train", "deepc", "--dataset", str(ds), "--t-ini", "4", "--horizon", "4", "--r", "0", "--json"]
    p = run(base + ["--out", str(tmp_path / "plain.npz")])
    assert p.returncode == 0, p.stderr
    plain = json.loads(p.stdout)
    p = run(base + ["--static-curve", str(curve), "--out", str(tmp_path / "settled.npz")])
    assert p.returncode == 0, p.stderr
    settled = json.loads(p.stdout)
    assert (plain["reference_curve"], settled["reference_curve"]) == ("cubic fit", "static")
    assert settled["hash"] == plain["hash"]  # the same model; only its reference differs
    from host.learn.model import load_artifact

    ws = load_artifact(tmp_path / "settled.npz")["meta"]["workspace"]
    assert ws["curve"]["source"] == "static sweep" and len(ws["curve"]["z"]) == 4  # up and down averaged per level
    bad = tmp_path / "bad.json"
    bad.write_text('{"levels": 3}')
    p = run(base + ["--static-curve", str(bad), "--out", str(tmp_path / "x.npz")])
    assert p.returncode == 1 and "not a static curve" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "x.npz").exists()
