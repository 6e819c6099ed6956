"""softloop bench solver: parity of our DeePC step and of OSQP embedded with the host's double optimum.

Builds the solver bench (firmware/bench/solver, host.codegen.solver_bench) on a short problem
sequence (paper-size model, 10 steps) into build/test-solver-bench/, runs the host harness and,
where arm-none-eabi-gcc and qemu-system-arm are installed, the Cortex-M4 image in QEMU. Speed is
a benchmark (``softloop bench solver``), never asserted here: only parity, sanity of the counts,
and that OSQP's sources are generated into the build directory, not committed.
"""
from __future__ import annotations

import math
import os
import shutil
import subprocess
from pathlib import Path

import pytest

from host import bench

ROOT = Path(__file__).resolve().parents[1]
BROOT = ROOT / "build" / "test-solver-bench"
GEN = BROOT / "solver-bench" / "gen"
PROBLEMS = 10
PARITY = 1e-3  # of the input range, over the whole horizon

_state: dict = {}


def _need(*tools):
    for t in tools:
        if shutil.which(t) is None:
            pytest.skip(f"{t} is not installed: cannot build / run the solver bench")


def generated() -> dict:
    if "info" not in _state:
        _need("cmake")
        _state["info"] = bench.solver_bench_generate(GEN, PROBLEMS, 0)
    return _state["info"]


def host_result() -> dict:
    if "host" not in _state:
        generated()
        exe = bench.solver_bench_build(GEN, BROOT / "solver-bench-host")
        proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        _state["host"] = bench._json_line(proc.stdout)
    return _state["host"]


def _check_parity(res: dict, where: str):
    assert res["problems"] == PROBLEMS and res["n"] == 45 and res["t_ini"] == 30 and res["horizon"] == 45
    assert res["z_ini_consistent"] == 1, f"{where}: the firmware's past window differs from the problem's z_ini"
    assert res["ours_not_solved"] == 0, f"{where}: our DeePC step did not solve every problem"
    for backend in ("ours", "osqp"):
        d = res[f"{backend}_max_diff_rel"]
        assert d is not None and d < PARITY, f"{where}: {backend} max |U - U*| = {d} of the input range"
        assert res[f"{backend}_max_diff_rel_u0"] < PARITY


def test_problem_set_is_paper_size():
    info = generated()
    assert (info["n"], info["T_ini"], info["N"], info["r"], info["nu"], info["ny"], info["m"]) == \
        (45, 30, 45, 200, 1, 2, 0)
    assert info["u_max"] == pytest.approx(90 * 6894.757, rel=1e-6) and info["u_min"] == 0.0
    assert info["active_bound_steps"] > 0, "the sequence should exercise the box"
    # the condensation agrees with the uncondensed eq. 13 problem (exact KKT solve per step)
    assert info["uncondensed_exact_max_diff_rel"] < 1e-5


def test_host_parity_both_backends():
    _check_parity(host_result(), "host")


def test_osqp_sources_generated_not_committed():
    generated()
    osqp_dir = GEN / "osqp"
    for f in ("src/osqp_api.c", "src/qdldl.c", "sb_workspace.c", "osqp_configure.h"):
        assert (osqp_dir / f).is_file(), f"{f} was not generated into {osqp_dir}"
    names = ("osqp_api.c", "qdldl.c", "sb_workspace.c", "osqp_configure.h", "osqp_api_functions.h")
    tracked = None
    if shutil.which("git") and (ROOT / ".git").exists() and not os.environ.get("SL_TEST_NO_GIT"):
        r = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
        if r.returncode == 0:
            tracked = r.stdout.splitlines()
    if tracked is None:  # no git: no OSQP source anywhere in the tree outside build/ and .venv/
        tracked = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*")
                   if p.is_file() and p.parts[len(ROOT.parts)] not in ("build", ".venv", "out", ".git")]
    bad = [t for t in tracked if Path(t).name in names]
    assert not bad, f"OSQP sources are in the repository: {bad}"


def test_m4_parity_in_qemu():
    _need("arm-none-eabi-gcc", "qemu-system-arm")
    generated()
    elf = bench.solver_bench_build(GEN, BROOT / "solver-bench-m4", m4=True)
    res = bench.solver_bench_run_m4(elf, timeout=600)
    assert res["exit_ok"], res
    _check_parity(res, "m4")
    for backend in ("ours", "osqp"):
        for k in ("insn_sum", "insn_max", "insn_min"):
            v = res[f"{backend}_{k}"]
            assert isinstance(v, int) and v > 0 and math.isfinite(v), f"{backend}_{k} = {v}"
