"""``softloop bench hil`` / ``bench learn``: the median and spread of the runs, the loaded figures
beside a CPU-bound process, and the BLAS threads the command line sets. The numbers are
benchmarks: only their presence, their arithmetic and where they were measured are tested,
never a speed.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import subprocess
import sys
from statistics import median
from types import SimpleNamespace

import pytest

import host.bench as bench
from host.cli import BLAS_THREADS_DEFAULT, set_blas_threads


def test_cpu_load_runs_busy_processes_and_kills_them_however_the_block_ends():
    with bench.cpu_load(2) as procs:
        assert len(procs) == 2 and all(p.poll() is None for p in procs)
    assert all(p.poll() is not None for p in procs)
    with pytest.raises(RuntimeError):
        with bench.cpu_load() as procs:
            raise RuntimeError("a failed measurement")
    assert len(procs) == bench.LOAD_PROCESSES and all(p.poll() is not None for p in procs)


def test_bench_hil_interleaves_loaded_runs_and_reports_median_and_spread(monkeypatch):
    state = {"loaded": False, "k": 0}
    calls = []

    @contextlib.contextmanager
    def load():
        state["loaded"] = True
        yield []
        state["loaded"] = False

    def fake_run_hil(rc):
        state["k"] += 1
        calls.append((rc.link, state["loaded"]))
        rtf = (2.0 if state["loaded"] else 10.0) + state["k"]  # every run a different figure
        return SimpleNamespace(metrics={"real_time_factor": rtf, "frames_dropped": 0})

    monkeypatch.setattr("host.loop.runner.run_hil", fake_run_hil)
    monkeypatch.setattr(bench, "cpu_load", load)
    monkeypatch.setattr(bench, "tick_instructions", lambda: {})
    d = bench.bench_hil("planar_arm", 0.1, ["serial-socket", "serial"], repeats=5)
    # alone, loaded, alone, loaded, ...: each loaded run right after its unloaded one, per link
    assert calls == [(link, loaded) for link in ("serial-socket", "serial") for _ in range(5)
                     for loaded in (False, True)]
    for link, row in d["real_time_factor_by_link"].items():
        assert len(row["runs"]) == 5 and len(row["loaded"]["runs"]) == 5
        for r in (row, row["loaded"]):
            assert r["real_time_factor"] == median(r["runs"])
            assert (r["min"], r["max"]) == (min(r["runs"]), max(r["runs"]))
        assert row["loaded"]["ratio"] == row["loaded"]["real_time_factor"] / row["real_time_factor"]
        assert row["us_per_tick"] == pytest.approx(1e3 / row["real_time_factor"])
    assert d["repeats"] == 5 and d["load"]["processes"] == bench.LOAD_PROCESSES
    sock = d["real_time_factor_by_link"]["serial-socket"]
    assert d["loaded_ratio"] == sock["loaded"]["ratio"] and d["goal_loaded_ratio"] == 0.5
    assert d["loaded_meets_goal"] == (d["loaded_ratio"] >= 0.5)
    calls.clear()
    d = bench.bench_hil("planar_arm", 0.1, ["serial-socket"], repeats=2, load=False)
    assert calls == [("serial-socket", False)] * 2
    assert d["load"] is None and d["loaded_ratio"] is None and d["loaded_meets_goal"] is None
    assert "loaded" not in d["real_time_factor_by_link"]["serial-socket"]


def test_bench_learn_fits_each_method_alone_and_beside_the_load(monkeypatch):
    import numpy as np

    import host.learn
    import host.learn.datasets

    state = {"loaded": False}
    fits = []

    @contextlib.contextmanager
    def load():
        state["loaded"] = True
        yield []
        state["loaded"] = False

    def fake_fit(method, ds, **opts):
        fits.append((ds, method, state["loaded"], opts))
        return SimpleNamespace(lti=SimpleNamespace(n=3))

    fake_ds = SimpleNamespace(train=[np.zeros(4)], trials=[SimpleNamespace(x=np.zeros((4, 2)))], has_state=True)
    monkeypatch.setattr(host.learn, "fit", fake_fit)
    monkeypatch.setattr(host.learn.datasets, "load_dataset", lambda p: fake_ds)
    monkeypatch.setattr(bench, "synthetic_dataset", lambda: fake_ds)
    monkeypatch.setattr(bench, "cpu_load", load)
    d = bench.bench_learn(repeats=2)
    methods = list(host.learn.METHODS)
    for label, row in d["datasets"].items():
        assert set(row["fit_s"]) == set(row["fit_s_loaded"]) == set(methods)
        assert all(math.isfinite(v) and v >= 0 for v in [*row["fit_s"].values(), *row["fit_s_loaded"].values()])
        assert row["all_under_goal_loaded"] == all(v < 2.0 for v in row["fit_s_loaded"].values())
    # per data set and method: the repeats alone, then the repeats under load
    assert [(m, loaded) for _, m, loaded, _ in fits] == [
        (m, loaded) for _ in range(2) for m in methods for loaded in (False, False, True, True)]
    assert all(o == ({"observables": "rbf"} if m == "edmd" and i >= len(fits) // 2 else {})
               for i, (_, m, _, o) in enumerate(fits))
    assert isinstance(d["blas_threads"], list) and d["load"]["processes"] == bench.LOAD_PROCESSES
    fits.clear()
    d = bench.bench_learn(repeats=1, load=False)
    assert not any(loaded for _, _, loaded, _ in fits) and d["load"] is None
    assert all("fit_s_loaded" not in row for row in d["datasets"].values())


def test_set_blas_threads_keeps_the_users_choice():
    env = {}
    set_blas_threads(env)
    assert env == {"OPENBLAS_NUM_THREADS": BLAS_THREADS_DEFAULT} and BLAS_THREADS_DEFAULT == "1"
    for var in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS"):
        env = {var: "4"}
        set_blas_threads(env)
        assert env == {var: "4"}


def test_the_command_line_runs_numpy_and_scipy_blas_on_one_thread():
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")}
    code = ("import json, sys; from host import cli; cli.set_blas_threads(); import numpy, scipy.linalg; "
            "from host.bench import blas_threads; print(json.dumps(blas_threads()))")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    libs = json.loads(out.stdout)
    assert len(libs) >= 2  # NumPy's OpenBLAS and SciPy's
    assert all(lib["threads"] == 1 for lib in libs)
