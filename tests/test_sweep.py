"""softloop sweep on local Ray: a 2 x 2 grid of closed-loop runs gathered in one table; an
interrupted sweep resumed without rerunning its finished points; a failing point retried once and
reported; bad specs refused naming the key; deepc-table --seeds and rom-sweep through the engine.

One Ray instance for the module (``ray_session``: every run_points inside uses it). Which points
ran, and how often, is read from the files they leave (``runs.txt`` of tests/sweep_points.py,
``point.log``'s header line per execution)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from host.sweep.engine import MARKER, ray_session, run_points
from host.sweep.errors import SweepError
from host.sweep.spec import load_spec, parse_spec

GRID = """
target = "run"
columns = ["settle_time_s", "tip_end_mm", "final_state"]
[fixed]
robot = "planar_arm"
duration_s = 1.0
plot = false
can_log = false
[grid]
seed = [0, 1]
"set.arm.tip_mass_kg" = [0.0, 0.03]
"""


@pytest.fixture(scope="module")
def ray_local():
    with ray_session(num_cpus=2) as ray:
        yield ray


def _runs(folder: Path) -> int:
    f = folder / "runs.txt"
    return len(f.read_text().splitlines()) if f.is_file() else 0


def test_a_2x2_grid_of_runs_runs_and_gathers(ray_local, tmp_path, capsys):
    from host.cli import main

    spec = tmp_path / "grid.toml"
    spec.write_text(GRID)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "sw"), "--json", "--no-progress"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert (res["points"], res["done"], res["failed"], res["interrupted"]) == (4, 4, 0, False)
    rows = res["rows"]
    assert [(r["params"]["seed"], r["params"]["set"]["arm.tip_mass_kg"]) for r in rows] == \
        [(0, 0.0), (0, 0.03), (1, 0.0), (1, 0.03)]
    for r in rows:
        d = Path(r["dir"])
        assert r["status"] == "done" and r["attempts"] == 1 and r["error"] is None
        assert r["metrics"]["final_state"] == "PRESSURE" and r["metrics"]["duration_s"] == 1.0
        assert (d / "log.csv").stat().st_size > 0 and (d / MARKER).is_file()
        # the run used its own copy of the robot file, with the point's tip mass
        assert f"tip_mass_kg = {r['params']['set']['arm.tip_mass_kg']}" in (d / "planar_arm.toml").read_text()
    # the override reached the plant: for each seed the two tip masses leave the tip at different
    # places after 1 s (2.1 mm apart when measured; 0.5 mm is far above the run-to-run noise of a
    # fixed seed, which is none: a seed repeats its run exactly)
    for a, b in ((0, 1), (2, 3)):
        assert abs(rows[a]["metrics"]["tip_end_mm"][0] - rows[b]["metrics"]["tip_end_mm"][0]) > 0.5
    md = (tmp_path / "sw" / "results.md").read_text()
    assert md.count("| done |") == 4 and "tip_end_mm" in md and "set.arm.tip_mass_kg" in md
    csv_lines = (tmp_path / "sw" / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 5 and csv_lines[0].startswith("point,status,attempts,")
    # a rerun of the finished sweep runs nothing: each point's log has one execution in it
    assert main(["sweep", str(spec), "--out", str(tmp_path / "sw"), "--json", "--no-progress"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["resumed"] == 4 and all(r["resumed"] for r in again["rows"])
    for r in rows:
        assert sum(ln.startswith("--- ") for ln in (Path(r["dir"]) / "point.log").read_text().splitlines()) == 1


def test_an_interrupted_sweep_resumes_without_rerunning_finished_points(ray_local, tmp_path):
    """Point 1 interrupts the sweep (SIGTERM to the driver, as ``kill`` or Ctrl-C) in the middle
    of its files; the sweep stops, keeps point 0, leaves 2 and 3 unrun. What a killed process
    also leaves (a temporary file of a marker write cut short) is added by hand. Resumed, only
    points 1, 2 and 3 run."""
    pts = [{"x": i} for i in range(4)]
    pts[1]["interrupt_pid"] = os.getpid()
    out = tmp_path / "sw"
    with pytest.raises(KeyboardInterrupt):
        run_points("sweep_points:counting_point", pts, out, progress=False, max_parallel=1)
    p = [out / f"point_{i:04d}" for i in range(4)]
    assert [_runs(d) for d in p] == [1, 1, 0, 0]
    assert (p[0] / MARKER).is_file() and not (p[1] / MARKER).exists()
    assert (p[1] / "partial.csv").is_file() and not (p[1] / "result.txt").exists()
    summary = json.loads((out / "results.json").read_text())
    assert summary["interrupted"] and summary["done"] == 1
    assert [r["status"] for r in summary["rows"]] == ["done", "pending", "pending", "pending"]
    (p[1] / f"{MARKER}.x1y2.tmp").write_text('{"target": "sweep_poi')  # a marker write cut short

    res = run_points("sweep_points:counting_point", pts, out, progress=False)
    assert [r["status"] for r in res["rows"]] == ["done"] * 4 and not res["interrupted"]
    assert [r["resumed"] for r in res["rows"]] == [True, False, False, False]
    assert [_runs(d) for d in p] == [1, 2, 1, 1]  # point 0 not again; point 1 once more
    assert [r["metrics"]["double"] for r in res["rows"]] == [0, 2, 4, 6]
    assert not list(p[1].glob("*.tmp"))
    # --fresh (resume=False) runs every point again
    res = run_points("sweep_points:counting_point", pts[:1], out, progress=False, resume=False)
    assert _runs(p[0]) == 2 and not res["rows"][0]["resumed"]


def test_a_failing_point_is_retried_once_and_reported(ray_local, tmp_path):
    pts = [{"x": 1, "fail_times": 1}, {"x": 2, "fail_times": 9}, {"x": 3}]
    res = run_points("sweep_points:counting_point", pts, tmp_path / "sw", progress=False)
    ok, bad, plain = res["rows"]
    assert (ok["status"], ok["attempts"], ok["metrics"]["runs"], ok["error"]) == ("done", 2, 2, None)
    assert not (Path(ok["dir"]) / "error.txt").exists()  # the retry cleared the first attempt's error
    assert (bad["status"], bad["attempts"], bad["metrics"]) == ("failed", 2, None)
    assert bad["error"] == "RuntimeError: planned failure 2 of 9"
    tb = (Path(bad["dir"]) / "error.txt").read_text()
    assert "Traceback" in tb and "sweep_points.py" in tb and not (Path(bad["dir"]) / MARKER).exists()
    assert (plain["status"], plain["attempts"]) == ("done", 1)
    assert _runs(Path(bad["dir"])) == 2 and (res["done"], res["failed"]) == (2, 1)
    assert "planned failure 2 of 9" in (tmp_path / "sw" / "results.md").read_text()
    # resumed: the failed point runs again (retried once more), the finished ones do not
    res = run_points("sweep_points:counting_point", pts, tmp_path / "sw", progress=False, retries=0)
    assert [_runs(Path(r["dir"])) for r in res["rows"]] == [2, 3, 1]


@pytest.mark.parametrize("text, where", [
    ('target = "nope"', "target: unknown sweep target 'nope'"),
    ('target = "run"\n[grid]\nseed = []', "grid.seed: empty axis"),
    ('target = "run"\n[grid]\nduration_s = [1.0, "long"]', "grid.duration_s: run parameter 'duration_s' must be a number"),
    ('target = "run"\n[fixed]\nspeed = 3', "fixed.speed: run takes no parameter 'speed'"),
    ('target = "run"\n[grid]\nseed = 3', "grid.seed: an axis is a list of values"),
    ('target = "run"\ngrids = 1', "grids: unknown key"),
    ('target = "run"\n[random]\nn = 2\n[random.uniform]\n"scale.arm.youngs_modulus_pa" = [1.4, 0.7]',
     "random.uniform.scale.arm.youngs_modulus_pa: a range is [low, high]"),
    ('target = "run"\n[grid]\n"set.arm.tip_mas_kg" = [0.01]', "arm.tip_mas_kg"),
])
def test_a_bad_spec_is_refused_naming_the_key(text, where):
    import tomllib

    with pytest.raises(SweepError) as e:
        parse_spec(tomllib.loads(text), source="s.toml")
    assert where in str(e.value) and "\n" not in str(e.value)


def test_the_cli_refuses_a_bad_spec_and_lists_points_without_running(tmp_path, capsys):
    from host.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text('target = "run"\n[grid]\nseed = []\n')
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert "grid.seed: empty axis" in err and "Traceback" not in err and not (tmp_path / "o").exists()
    spec = tmp_path / "r.toml"
    spec.write_text('target = "run"\n[fixed]\nduration_s = 1.0\n[grid]\nseed = [0, 1]\n'
                    '[random]\nn = 3\nseed = 4\n[random.uniform]\n"scale.mocap.noise_m" = [1.0, 5.0]\n')
    assert main(["sweep", str(spec), "--dry-run", "--json", "--out", str(tmp_path / "o")]) == 0
    pts = json.loads(capsys.readouterr().out)["points"]
    assert len(pts) == 6 and [p["seed"] for p in pts] == [0, 0, 0, 1, 1, 1]
    noise = [p["scale"]["mocap.noise_m"] for p in pts]
    assert all(1.0 <= v <= 5.0 for v in noise) and noise[:3] == noise[3:] and len(set(noise[:3])) == 3
    assert not (tmp_path / "o").exists()  # a dry run runs and writes nothing
    assert load_spec(Path(__file__).parents[1] / "host/sweep/specs/tip_mass_seeds.toml").points[3] == {
        "robot": "planar_arm", "duration_s": 1.0, "link": "serial-socket", "seed": 1, "set": {"arm.tip_mass_kg": 0.03}}


def test_deepc_table_seeds_and_rom_sweep_run_through_the_engine(ray_local, tmp_path, monkeypatch):
    """deepc-table --seeds: each seed a point in OUT/seed_N (a stand-in for the comparison, which
    takes minutes: the engine runs what POINTS names), the same summary files; rom-sweep: each fit
    a point, the result the serial rom_sweep's."""
    from host.learn.sweep import rom_sweep
    from host.learn.datasets import save_dataset
    from host.learn.synthetic import synthetic_dataset
    from host.sweep import points
    from host.sweep.routes import deepc_table_seeds, rom_sweep_points

    monkeypatch.setitem(points.POINTS, "deepc-table", "sweep_points:fake_deepc_seed")
    summ = deepc_table_seeds(tmp_path / "dt", [0, 1], quick=True, progress=False)
    assert (summ["met"], summ["of"]) == (1, 2)  # 1/3 met, 2/3 not
    assert [_runs(tmp_path / "dt" / f"seed_{s}") for s in (0, 1)] == [1, 1]
    assert "met at 1 of 2 seeds" in (tmp_path / "dt" / "deepc_table_seeds.md").read_text()
    assert json.loads((tmp_path / "dt" / "deepc_table_seeds.json").read_text())["met"] == 1

    ds = synthetic_dataset()
    save_dataset(ds, tmp_path / "syn.npz")
    got = rom_sweep_points(tmp_path / "syn.npz", [2, 3], [0.5, 1.0], tmp_path / "rs", fraction_rank=2, progress=False)
    want = rom_sweep(ds, ranks=[2, 3], fractions=[0.5, 1.0], fraction_rank=2)
    assert {k: got[k] for k in ("horizon_steps", "horizon_s", "units", "methods", "failures")} == \
        {k: want[k] for k in ("horizon_steps", "horizon_s", "units", "methods", "failures")}
    for g, w in zip(got["by_rank"] + got["by_data"], want["by_rank"] + want["by_data"]):
        assert g.keys() == w.keys()
        for k in g:  # the same fits in another process: equal to rounding (BLAS threads may sum in another order)
            assert g[k] == (pytest.approx(w[k], rel=1e-9) if isinstance(w[k], float) else w[k])


def test_a_point_on_another_node_sends_its_files_back(ray_local, tmp_path, monkeypatch):
    """On a cluster a point may run where the sweep's folder is not: it runs in a temporary folder
    there and its files come back with its result (here the worker is told the driver is on
    another node)."""
    import host.sweep.engine as engine

    monkeypatch.setattr(engine, "_driver_node", lambda ray: "a-node-that-is-not-this-one")
    res = run_points("sweep_points:counting_point", [{"x": 5}], tmp_path / "sw", progress=False)
    d = Path(res["rows"][0]["dir"])
    assert res["rows"][0]["metrics"] == {"double": 10, "runs": 1}
    assert (d / "result.txt").read_text() == "10" and _runs(d) == 1 and (d / MARKER).is_file()
    assert "--- " in (d / "point.log").read_text()
