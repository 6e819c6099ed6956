"""Benchmarks (``softloop bench``): JSON out, instruction counts where the machine is noisy."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from host.learn.datasets import SOFT_ARM_MAT
from host.target.emulator import find_fw_emu


def tick_instructions(n_ticks: int = 20000) -> dict:
    """Instructions per firmware control tick (2 chambers, pressure mode), from callgrind.

    Runs ``fw_emu --bench-ticks N`` under ``valgrind --tool=callgrind`` collecting only inside
    ``fw_tick`` (inclusive: sensors, supervisor, PID, PWM, telemetry packing).
    """
    if shutil.which("valgrind") is None:
        return {"tick_instructions": None, "tick_instructions_error": "valgrind is not installed"}
    exe = find_fw_emu()
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "callgrind.out"
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}",
               "--toggle-collect=fw_tick", str(exe), "--bench-ticks", str(n_ticks)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        if proc.returncode != 0:
            return {"tick_instructions": None,
                    "tick_instructions_error": f"callgrind run failed: {proc.stderr.strip()[-300:]}"}
        text = out.read_text()
    m = re.search(r"^summary:\s+(\d+)", text, re.M) or re.search(r"^totals:\s+(\d+)", text, re.M)
    if not m:
        return {"tick_instructions": None, "tick_instructions_error": "no totals in callgrind output"}
    total = int(m.group(1))
    return {"tick_instructions": total / n_ticks, "tick_instructions_ticks": n_ticks,
            "tick_instructions_tool": "valgrind --tool=callgrind (Ir, inclusive of fw_tick)"}


#: the issue's real-time goals at the 1 kHz lockstep tick (simulated s per wall s)
HIL_GOALS = {"planar_arm": 10.0, "swimmer": 2.0}
CAMERA_FPS_GOAL = 100.0


def bench_hil(robot: str, duration_s: float, links: list[str], seed: int = 0, repeats: int = 3) -> dict:
    """Real-time factor of the lockstep HIL run (simulated s per wall s, 1 kHz tick) per link:
    :func:`host.loop.runner.run_hil`, a program over :class:`host.loop.session.Session`.

    Each link runs ``repeats`` times and reports the median (this machine is a small virtual
    machine whose scheduling varies from run to run) with every run's value beside it.
    ``real_time_factor`` is the first link's median. A robot with a camera also reports
    ``camera_fps``: frames rendered per wall second at its own resolution and at 128x128 grey.
    """
    from statistics import median

    from host.hil_sim.robot_config import load_robot
    from host.loop.runner import RunConfig, run_hil

    cfg = load_robot(robot)
    out: dict = {"robot": cfg.robot.name, "duration_s": duration_s, "tick_hz": 1000, "repeats": repeats}
    per_link = {}
    for link in links:
        runs = [run_hil(RunConfig(robot=robot, link=link, duration_s=duration_s, seed=seed)).metrics
                for _ in range(repeats)]
        rtf = [m["real_time_factor"] for m in runs]
        per_link[link] = {"real_time_factor": median(rtf), "runs": rtf,
                          "us_per_tick": 1e6 / 1000.0 / median(rtf),
                          "frames_dropped": sum(m["frames_dropped"] for m in runs)}
    out["real_time_factor_by_link"] = per_link
    out["link"] = links[0]
    out["real_time_factor"] = per_link[links[0]]["real_time_factor"]
    goal = HIL_GOALS.get(cfg.robot.name)
    out["goal_real_time_factor"] = goal
    out["meets_goal"] = None if goal is None else out["real_time_factor"] >= goal
    if getattr(cfg, "camera", None) is not None:
        out.update(bench_camera(cfg, seed=seed))
    out.update(tick_instructions())
    return out


def bench_camera(cfg, seed: int = 0, n_frames: int = 200) -> dict:
    """Camera frames per wall second: the robot's own camera, and the same view at 128x128 grey
    (the issue's goal: 100 frames per second)."""
    import dataclasses

    from host.hil_sim.camera import Camera, camera_fps
    from host.loop.plant import make_simulator

    sim = make_simulator(cfg, seed=seed, camera=True)
    try:
        sim.render()
        own = camera_fps(sim.camera, n_frames=n_frames)
        c = sim.camera.cfg
        small = Camera(sim.client_id, dataclasses.replace(c, width=128, height=128, grey=True, supersample=1),
                       seed=seed)
        fps128 = camera_fps(small, n_frames=n_frames)
    finally:
        sim.close()
    cam = cfg.camera
    return {"camera_fps": own, "camera": f"{cam.width}x{cam.height} {'grey' if cam.grey else 'RGB'}"
                                         f"{f' x{cam.supersample} supersampled' if cam.supersample > 1 else ''}",
            "camera_fps_128_grey": fps128, "goal_camera_fps_128": CAMERA_FPS_GOAL,
            "camera_meets_goal": fps128 >= CAMERA_FPS_GOAL}


def synthetic_dataset(n: int = 300, m: int = 3, p: int = 2, samples: int = 10_000, seed: int = 0):
    """A random stable n-state LTI driven by white noise: ``samples`` training snapshots of the
    full state plus one short validation trial."""
    import numpy as np

    from host.learn.datasets import Dataset, Trial
    from host.learn.lti import DiscreteLTI

    rng = np.random.default_rng(seed)
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = Q @ np.diag(rng.uniform(0.5, 0.98, n)) @ Q.T
    sys = DiscreteLTI(A, rng.standard_normal((n, m)) * 0.1, rng.standard_normal((p, n)) / np.sqrt(n),
                      np.zeros((p, m)), 0.01)
    trials = []
    for name, N, split in (("train", samples + 1, "train"), ("val", 500, "val")):
        u = rng.standard_normal((N, m))
        x, y = sys.simulate(np.zeros(n), u)
        trials.append(Trial(t=np.arange(N) * 0.01, u=u, y=y, x=x[:-1], name=name, split=split))
    return Dataset(trials=trials, dt=0.01, robot=f"synthetic-{n}").validate()


def bench_learn(repeats: int = 3) -> dict:
    """Fit time of each method (default options) on the real arm's training trials and on
    10,000 snapshots of a 300-dimensional state: best of ``repeats``, seconds."""
    import time

    from host.learn import METHODS, fit
    from host.learn.datasets import load_dataset
    from host.protocol.dbc import REPO_ROOT

    arm_path = SOFT_ARM_MAT
    sets = {"soft_arm_train": load_dataset(arm_path), "synthetic_300x10000": synthetic_dataset()}
    # default options everywhere, except EDMD's degree-2 polynomial lift of a 300-dim state
    # (45,451 observables for 10,000 snapshots: refused): RBF observables there
    options = {"synthetic_300x10000": {"edmd": {"observables": "rbf"}}}
    out: dict = {"goal_fit_s": 2.0, "repeats": repeats, "datasets": {}}
    for label, ds in sets.items():
        row = {"train_samples": sum(len(tr) for tr in ds.train),
               "state_dim": ds.trials[0].x.shape[1] if ds.has_state else None,
               "options": options.get(label, {}), "fit_s": {}, "model_dim": {}}
        for method in METHODS:
            opts = options.get(label, {}).get(method, {})
            best = float("inf")
            for _ in range(repeats):
                t0 = time.perf_counter()
                model = fit(method, ds, **opts)
                best = min(best, time.perf_counter() - t0)
            row["fit_s"][method] = best
            row["model_dim"][method] = model.lti.n
        row["all_under_goal"] = all(v < out["goal_fit_s"] for v in row["fit_s"].values())
        out["datasets"][label] = row
    return out


# ---------------------------------------------------------------------------------- solver --

SOLVER_BENCH_DIR = Path(__file__).resolve().parents[1] / "firmware" / "bench" / "solver"


def add_bench_solver_args(p) -> None:
    """Options of ``softloop bench solver`` (beside --json, --repeats, --seed)."""
    p.add_argument("--problems", type=int, default=100, help="DeePC steps in the problem sequence (default 100)")
    p.add_argument("--build-root", default=None,
                   help="where the generated sources and both builds go (default build/, as "
                        "build/solver-bench/gen, build/solver-bench-host, build/solver-bench-m4)")
    p.add_argument("--no-m4", action="store_true", help="skip the Cortex-M4 build and QEMU run")
    p.add_argument("--no-callgrind", action="store_true", help="skip the host callgrind counts")


def _run(cmd, **kw):
    proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, **kw)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(str(c) for c in cmd)} failed ({proc.returncode}):\n"
                           f"{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return proc


def _json_line(text: str) -> dict:
    import json

    for line in text.splitlines():
        line = line.strip()
        if line.startswith("{") and line.endswith("}"):
            return json.loads(line)
    raise RuntimeError(f"no JSON line in the harness output:\n{text[-2000:]}")


def solver_bench_generate(gen: Path, problems: int, seed: int) -> dict:
    """Runs host.codegen.solver_bench into ``gen`` unless it already holds this problem set."""
    import json
    import sys

    info_path = gen / "problems.json"
    script = Path(__file__).resolve().parent / "codegen" / "solver_bench.py"
    if info_path.is_file():
        info = json.loads(info_path.read_text())
        if (info.get("problems") == problems and info.get("seed") == seed
                and info_path.stat().st_mtime >= script.stat().st_mtime
                and (gen / "osqp" / "sb_workspace.c").is_file()):
            return info
    root = Path(__file__).resolve().parents[1]
    _run([sys.executable, "-m", "host.codegen.solver_bench", "--out", gen, "--problems", problems, "--seed", seed],
         cwd=root, timeout=900)
    return json.loads(info_path.read_text())


def solver_bench_build(gen: Path, bdir: Path, m4: bool = False) -> Path:
    """Configures and builds the harness (host, or Cortex-M4 with the STM32F405 toolchain); returns the
    executable."""
    root = Path(__file__).resolve().parents[1]
    gen_args = ["-G", "Ninja"] if shutil.which("ninja") else []
    cfg = ["cmake", "-S", SOLVER_BENCH_DIR, "-B", bdir, *gen_args, f"-DSB_GEN_DIR={gen}"]
    if m4:
        cfg.append(f"-DCMAKE_TOOLCHAIN_FILE={root / 'firmware' / 'cmake' / 'toolchain-stm32f405.cmake'}")
    _run(cfg, timeout=300)
    _run(["cmake", "--build", bdir], timeout=900)
    return bdir / ("solver_bench_m4.elf" if m4 else "solver_bench_host")


def solver_bench_run_m4(elf: Path, timeout: float = 900) -> dict:
    """Runs the M4 image in qemu-system-arm (netduinoplus2, semihosting, -icount shift=0)."""
    proc = subprocess.run(["qemu-system-arm", "-M", "netduinoplus2", "-display", "none", "-monitor", "none",
                           "-serial", "null", "-icount", "shift=0", "-semihosting-config", "enable=on,target=native",
                           "-kernel", str(elf)], capture_output=True, text=True, timeout=timeout)
    out = _json_line(proc.stdout + proc.stderr)
    out["exit_ok"] = proc.returncode == 0
    return out


def solver_bench_callgrind(exe: Path, timeout: float = 1800) -> dict:
    """Inclusive Ir of sb_ours_step and sb_osqp_step (all calls) from one callgrind run."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "callgrind.out"
        _run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", exe], timeout=timeout)
        ann = _run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", out]).stdout
    res = {}
    for fn in ("sb_ours_step", "sb_osqp_step"):
        m = re.search(r"^\s*([\d,]+)\s+\([^)]*\)\s+\S*:" + fn + r"\b", ann, re.M) or \
            re.search(r"^\s*([\d,]+)\s+.*\b" + fn + r"\b", ann, re.M)
        res[fn] = int(m.group(1).replace(",", "")) if m else None
    return res


def bench_solver(args) -> dict:
    """``softloop bench solver``: our DeePC step vs OSQP embedded on the paper-size DeePC problem set.

    Generates the problem set and OSQP's embedded code (host.codegen.solver_bench), builds the
    harness (firmware/bench/solver) for the host and the Cortex-M4, counts instructions per step
    (callgrind on the host, QEMU -icount on the M4) and checks both back-ends against the host's
    double-precision optimum (parity: max |U - U*| over the whole horizon < 1e-3 of the input range).
    """
    problems = int(getattr(args, "problems", 100) or 100)
    seed = int(getattr(args, "seed", 0) or 0)
    root = Path(__file__).resolve().parents[1]
    broot = Path(getattr(args, "build_root", None) or (root / "build"))
    gen = broot / "solver-bench" / "gen"
    info = solver_bench_generate(gen, problems, seed)
    out: dict = {"problems": problems, "n": info["n"], "T_ini": info["T_ini"], "N": info["N"], "r": info["r"],
                 "nu": info["nu"], "ny": info["ny"], "m_rows": info["m"], "active_bound_steps": info["active_bound_steps"],
                 "active_bounds_total": info["active_bounds_total"],
                 "active_first_input_steps": info["active_first_input_steps"], "cond_H": info["cond_H"],
                 "cost_scale": info["cost_scale"], "uncondensed_exact_max_diff_rel": info["uncondensed_exact_max_diff_rel"],
                 "osqp_settings": info["osqp"], "parity_limit_rel": 1e-3,
                 "goal_m4_instructions": 100_000, "goal_osqp_ratio": 8.0}

    exe = solver_bench_build(gen, broot / "solver-bench-host")
    host = _json_line(_run([exe], timeout=1800).stdout)
    P = host["problems"]

    def backend(prefix, res, tag):
        return {f"{tag}max_input_diff_rel": res[prefix + "max_diff_rel"],
                f"{tag}max_input_diff_rel_u0": res[prefix + "max_diff_rel_u0"],
                f"{tag}iterations_mean": res[prefix + "iter_sum"] / P,
                f"{tag}not_solved_steps": res[prefix + "not_solved"]}

    out["host"] = {**backend("ours_", host, ""), **{"osqp_" + k: v for k, v in backend("osqp_", host, "").items()},
                   "active_set_iterations_mean": host["ours_as_iter_sum"] / P,
                   "z_ini_consistent": bool(host["z_ini_consistent"])}
    out["max_input_diff_rel"] = host["ours_max_diff_rel"]
    out["osqp_max_input_diff_rel"] = host["osqp_max_diff_rel"]
    out["iterations_mean"] = host["ours_iter_sum"] / P
    out["active_set_iterations_mean"] = host["ours_as_iter_sum"] / P
    out["osqp_iterations_mean"] = host["osqp_iter_sum"] / P

    out["host_instructions"] = out["osqp_host_instructions"] = out["osqp_ratio_host"] = None
    if getattr(args, "no_callgrind", False) or shutil.which("valgrind") is None:
        out["host_instructions_error"] = "skipped" if getattr(args, "no_callgrind", False) else "valgrind is not installed"
    else:
        cg = solver_bench_callgrind(exe)
        if cg["sb_ours_step"] and cg["sb_osqp_step"]:
            out["host_instructions"] = cg["sb_ours_step"] / P
            out["osqp_host_instructions"] = cg["sb_osqp_step"] / P
            out["osqp_ratio_host"] = out["osqp_host_instructions"] / out["host_instructions"]
        out["host_instructions_tool"] = ("valgrind --tool=callgrind, Ir inclusive of sb_ours_step / sb_osqp_step "
                                         "(x86-64, gcc -O2), mean over the steps")

    out["m4_instructions"] = out["m4_instructions_max"] = out["osqp_m4_instructions"] = out["osqp_ratio"] = None
    missing = [t for t in ("arm-none-eabi-gcc", "qemu-system-arm") if shutil.which(t) is None]
    if getattr(args, "no_m4", False) or missing:
        out["m4_error"] = "skipped" if getattr(args, "no_m4", False) else f"{', '.join(missing)} not installed"
    else:
        elf = solver_bench_build(gen, broot / "solver-bench-m4", m4=True)
        m4 = solver_bench_run_m4(elf)
        out["m4_instructions"] = m4["ours_insn_sum"] / P
        out["m4_instructions_max"] = m4["ours_insn_max"]
        out["m4_instructions_min"] = m4["ours_insn_min"]
        out["osqp_m4_instructions"] = m4["osqp_insn_sum"] / P
        out["osqp_m4_instructions_max"] = m4["osqp_insn_max"]
        out["osqp_ratio"] = out["osqp_m4_instructions"] / out["m4_instructions"] if m4["ours_insn_sum"] else None
        out["m4"] = {**backend("ours_", m4, ""), **{"osqp_" + k: v for k, v in backend("osqp_", m4, "").items()},
                     "active_set_iterations_mean": m4["ours_as_iter_sum"] / P, "exit_ok": m4["exit_ok"],
                     "count_overhead_subtracted": m4["count_overhead"]}
        out["m4_max_input_diff_rel"] = m4["ours_max_diff_rel"]
        out["osqp_m4_max_input_diff_rel"] = m4["osqp_max_diff_rel"]
        out["m4_instructions_tool"] = ("qemu-system-arm -M netduinoplus2 -icount shift=0 (SysTick calibrated "
                                       "against a loop of known length, empty-measurement overhead subtracted), "
                                       "arm-none-eabi-gcc -O2 -mcpu=cortex-m4 -mfpu=fpv4-sp-d16 -mfloat-abi=hard")
        out["m4_goal_met"] = out["m4_instructions"] <= out["goal_m4_instructions"]
        out["osqp_ratio_goal_met"] = out["osqp_ratio"] is not None and out["osqp_ratio"] >= out["goal_osqp_ratio"]
    out["parity_ok"] = all(v is not None and v < 1e-3 for v in
                           (out["max_input_diff_rel"], out["osqp_max_input_diff_rel"],
                            out.get("m4_max_input_diff_rel", 0.0), out.get("osqp_m4_max_input_diff_rel", 0.0)))
    return out


def _main(argv=None) -> int:
    import argparse
    import json

    ap = argparse.ArgumentParser(prog="python -m host.bench", description="softloop benchmarks")
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("solver", help="our DeePC step vs OSQP embedded (instructions, parity)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    add_bench_solver_args(p)
    args = ap.parse_args(argv)
    res = bench_solver(args)
    print(json.dumps(res, indent=None if args.json else 2, default=float))
    return 0 if res["parity_ok"] else 1


if __name__ == "__main__":
    raise SystemExit(_main())
