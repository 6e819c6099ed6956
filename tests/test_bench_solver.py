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


# ------------------------------------------------- issue 20: rate limits, ROM-MPC, OSQP grid --

SHORT = 5  # steps of the short problem sets below


def test_qp_exact_matches_osqp_polished():
    """The host's exact optimum (dense primal active set, double) on a small QP with box and
    bidiagonal rate rows agrees with OSQP polished at eps 1e-10 (both KKT solutions of a strictly
    convex QP: unique; 1e-6 of the span covers OSQP's tolerance)."""
    import numpy as np
    import osqp
    import scipy.sparse as sp

    from host.codegen.solver_bench import qp_exact

    rng = np.random.default_rng(3)
    n = 12
    M = rng.standard_normal((n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    q = 20 * rng.standard_normal(n)
    D = np.eye(n) - np.eye(n, k=-1)
    dlo, dhi = np.full(n, -0.3), np.full(n, 0.3)
    lb, ub = np.full(n, -1.0), np.full(n, 1.0)
    x, y = qp_exact(H, q, lb, ub, D, dlo, dhi, np.zeros(n))
    s = osqp.OSQP()
    s.setup(P=sp.triu(sp.csc_matrix(H), format="csc"), q=q, A=sp.vstack([sp.csc_matrix(D), sp.eye(n)], format="csc"),
            l=np.concatenate([dlo, lb]), u=np.concatenate([dhi, ub]), eps_abs=1e-10, eps_rel=1e-10,
            polishing=True, max_iter=200000, verbose=False)
    r = s.solve()
    assert np.max(np.abs(x - r.x)) < 1e-6 * 2.0
    assert np.sum(np.abs(y) > 0) > 0, "the test QP should have active rows"


def test_rate_problem_set():
    _need("cmake")
    info = bench.solver_bench_generate(BROOT / "solver-bench" / "gen-deepc-rate", SHORT, 0, "deepc-rate")
    assert (info["case"], info["n"], info["m"], info["du_max"]) == ("deepc-rate", 45, 45, 31e3)
    assert info["rate_bidiagonal_rows"] == 44  # row 0 is u(t) - u_prev
    assert info["active_rate_steps"] > 0, "the sequence should exercise the rate rows"
    # the condensation agrees with the uncondensed eq. 13 problem, rate rows included
    assert info["uncondensed_exact_max_diff_rel"] < 1e-5
    names = [p["name"] for p in info["osqp_grid"]]
    assert len(names) == 12 and len(set(names)) == 12
    for p in info["osqp_grid"]:
        st = p["settings"]
        assert st["warm_starting"] == 1 and st["scaling"] == 10 and st["eps_abs"] == st["eps_rel"]
        assert st["adaptive_rho"] == (1 if p["mode"] == "matrices" else 0)


def test_bench_solver_json_shape():
    """softloop bench solver --json's shape (C4) on a short rate-limited set, our solver alone."""
    import argparse

    _need("cmake")
    args = argparse.Namespace(case="deepc-rate", problems=SHORT, seed=0, no_osqp=True, no_callgrind=True,
                              no_whole_horizon=True, build_root=str(BROOT), firmware_src=None, no_tinympc=True,
                              no_m4=shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None)
    res = bench.bench_solver(args)
    assert isinstance(res["cases"], list) and [c["name"] for c in res["cases"]] == ["deepc-rate"]
    c = res["cases"][0]
    for k in ("name", "m4_instructions_mean", "m4_instructions_max", "unsolved_steps", "steps", "u0_error_max",
              "osqp_ratio_matched_mean", "osqp_ratio_matched_max", "osqp_settings"):
        assert k in c, k
    assert c["steps"] == SHORT and c["osqp_ratio_matched_mean"] is None  # --no-osqp
    assert set(res["osqp_grid"]) >= {"eps_abs_eq_eps_rel", "check_termination", "points", "table"}
    assert "whole_horizon" in res
    if not args.no_m4:
        assert c["m4_instructions_max"] >= c["m4_instructions_mean"] > 0
        assert 0 <= c["unsolved_steps"] <= SHORT
        assert c["u0_error_max"] is not None and math.isfinite(c["u0_error_max"])


def test_osqp_grid_points_on_rom_mpc():
    """Two OSQP grid points (fixed rho, adaptive rho) on a short swimmer-size ROM-MPC set, in QEMU:
    counts per step, and the matched flag is the 1e-3 test on the applied input."""
    _need("cmake", "arm-none-eabi-gcc", "qemu-system-arm")
    info = bench.solver_bench_generate(BROOT / "solver-bench" / "gen-rom-mpc-swimmer", 3, 0, "rom-mpc-swimmer")
    assert (info["n"], info["m"], info["nx"], info["ny"], info["nu"], info["nu_phys"]) == (30, 30, 18, 40, 3, 6)
    rows = bench.solver_bench_grid("rom-mpc-swimmer", BROOT, info, points=["v-e3-c25", "m-e3-c10"])
    assert [r["name"] for r in rows] == ["v-e3-c25", "m-e3-c10"]
    for r in rows:
        assert r["m4_instructions_max"] >= r["m4_instructions_mean"] > 0
        assert r["matched"] == (r["u0_error_max"] < bench.MATCHED_U0)
        assert 1 <= r["iterations_mean"] <= r["settings"]["max_iter"]
    assert rows[1]["adaptive_rho"] and not rows[0]["adaptive_rho"]
