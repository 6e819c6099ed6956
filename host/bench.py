"""Benchmarks (``softloop bench``): JSON out, instruction counts where the machine is noisy."""

from __future__ import annotations

import contextlib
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


#: the loaded figures of ``bench hil`` and ``bench learn``: this many CPU-bound processes beside
#: the measurement (a python busy loop each, killed after)
LOAD_PROCESSES = 1
#: the issue's goal under load: the loaded real-time factor at least this fraction of the unloaded
LOADED_RATIO_GOAL = 0.5


@contextlib.contextmanager
def cpu_load(processes: int = LOAD_PROCESSES):
    """Run ``processes`` CPU-bound processes (``python -c "while True: pass"``) while the block
    runs; they are killed when it ends, however it ends."""
    import sys
    import time

    procs = []
    try:
        for _ in range(processes):
            procs.append(subprocess.Popen([sys.executable, "-c", "while True: pass"],
                                          stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL))
        time.sleep(0.05)  # let them start spinning
        yield procs
    finally:
        for p in procs:
            p.kill()
        for p in procs:
            p.wait()


def _spread(values: list) -> dict:
    from statistics import median

    return {"real_time_factor": median(values), "runs": list(values), "min": min(values), "max": max(values)}


def bench_hil(robot: str, duration_s: float, links: list[str], seed: int = 0, repeats: int = 5,
              load: bool = True) -> dict:
    """Real-time factor of the lockstep HIL run (simulated s per wall s, 1 kHz tick) per link:
    :func:`host.loop.runner.run_hil`, a program over :class:`host.loop.session.Session`.

    Each link runs ``repeats`` times and reports the median, the spread (``min``, ``max``) and
    every run's value (this machine is a small virtual machine whose scheduling varies from run
    to run). With ``load`` each run is followed by the same run beside :data:`LOAD_PROCESSES`
    CPU-bound process(es) (:func:`cpu_load`), so that the two figures see the same machine:
    ``loaded`` holds the loaded runs' median and spread and ``ratio``, the loaded median over the
    unloaded one (the goal: at least :data:`LOADED_RATIO_GOAL`, i.e. within 2x). ``real_time_factor``
    is the first link's median. A robot with a camera also reports ``camera_fps``: frames
    rendered per wall second at its own resolution and at 128x128 grey.
    """
    from host.hil_sim.robot_config import load_robot
    from host.loop.runner import RunConfig, run_hil

    cfg = load_robot(robot)
    out: dict = {"robot": cfg.robot.name, "duration_s": duration_s, "tick_hz": 1000, "repeats": repeats,
                 "load": ({"processes": LOAD_PROCESSES, "process": "python busy loop (while True: pass)"}
                          if load else None)}

    def run():
        return run_hil(RunConfig(robot=robot, link=link, duration_s=duration_s, seed=seed)).metrics

    per_link = {}
    for link in links:
        alone, loaded = [], []
        for _ in range(repeats):
            alone.append(run())
            if load:
                with cpu_load():
                    loaded.append(run())
        row = _spread([m["real_time_factor"] for m in alone])
        row["us_per_tick"] = 1e6 / 1000.0 / row["real_time_factor"]
        row["frames_dropped"] = sum(m["frames_dropped"] for m in alone)
        if load:
            lrow = _spread([m["real_time_factor"] for m in loaded])
            lrow["frames_dropped"] = sum(m["frames_dropped"] for m in loaded)
            lrow["ratio"] = lrow["real_time_factor"] / row["real_time_factor"]
            row["loaded"] = lrow
        per_link[link] = row
    out["real_time_factor_by_link"] = per_link
    out["link"] = links[0]
    out["real_time_factor"] = per_link[links[0]]["real_time_factor"]
    goal = HIL_GOALS.get(cfg.robot.name)
    out["goal_real_time_factor"] = goal
    out["meets_goal"] = None if goal is None else out["real_time_factor"] >= goal
    out["goal_loaded_ratio"] = LOADED_RATIO_GOAL
    out["loaded_ratio"] = per_link[links[0]]["loaded"]["ratio"] if load else None
    out["loaded_meets_goal"] = None if not load else out["loaded_ratio"] >= LOADED_RATIO_GOAL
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


def blas_threads() -> list[dict]:
    """The BLAS libraries loaded in this process and their thread counts (threadpoolctl)."""
    from threadpoolctl import threadpool_info

    return [{"library": i.get("prefix"), "version": i.get("version"), "threads": i.get("num_threads")}
            for i in threadpool_info() if i.get("user_api") == "blas"]


def bench_learn(repeats: int = 3, load: bool = True) -> dict:
    """Fit time of each method (default options) on the real arm's training trials and on
    10,000 snapshots of a 300-dimensional state: best of ``repeats``, seconds.

    With ``load`` each method is fitted again beside :data:`LOAD_PROCESSES` CPU-bound
    process(es) (:func:`cpu_load`): ``fit_s_loaded``, best of ``repeats``. The BLAS threads
    are what the process has (``softloop`` sets one OpenBLAS thread at start, see
    ``host/cli.py``); ``blas_threads`` reports them.
    """
    import time

    from host.learn import METHODS, fit
    from host.learn.datasets import load_dataset

    arm_path = SOFT_ARM_MAT
    sets = {"soft_arm_train": load_dataset(arm_path), "synthetic_300x10000": synthetic_dataset()}
    # default options everywhere, except EDMD's degree-2 polynomial lift of a 300-dim state
    # (45,451 observables for 10,000 snapshots: refused): RBF observables there
    options = {"synthetic_300x10000": {"edmd": {"observables": "rbf"}}}
    out: dict = {"goal_fit_s": 2.0, "repeats": repeats, "datasets": {},
                 "load": ({"processes": LOAD_PROCESSES, "process": "python busy loop (while True: pass)"}
                          if load else None)}

    def best_of(method, ds, opts):
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            model = fit(method, ds, **opts)
            best = min(best, time.perf_counter() - t0)
        return best, model

    for label, ds in sets.items():
        row = {"train_samples": sum(len(tr) for tr in ds.train),
               "state_dim": ds.trials[0].x.shape[1] if ds.has_state else None,
               "options": options.get(label, {}), "fit_s": {}, "model_dim": {}}
        if load:
            row["fit_s_loaded"] = {}
        for method in METHODS:
            opts = options.get(label, {}).get(method, {})
            row["fit_s"][method], model = best_of(method, ds, opts)
            row["model_dim"][method] = model.lti.n
            if load:
                with cpu_load():
                    row["fit_s_loaded"][method], _ = best_of(method, ds, opts)
        row["all_under_goal"] = all(v < out["goal_fit_s"] for v in row["fit_s"].values())
        if load:
            row["all_under_goal_loaded"] = all(v < out["goal_fit_s"] for v in row["fit_s_loaded"].values())
        out["datasets"][label] = row
    out["blas_threads"] = blas_threads()
    return out


# ---------------------------------------------------------------------------------- solver --

SOLVER_BENCH_DIR = Path(__file__).resolve().parents[1] / "firmware" / "bench" / "solver"

#: the benchmark's problem sets (host.codegen.solver_bench --case)
SOLVER_CASES = ("deepc-box", "deepc-rate", "rom-mpc-swimmer")
#: matched accuracy: every step's applied input u(t) within this fraction of the input range of
#: the exact optimum
MATCHED_U0 = 1e-3


def add_bench_solver_args(p) -> None:
    """Options of ``softloop bench solver`` (beside --json, --repeats, --seed)."""
    p.add_argument("--problems", type=int, default=100, help="closed-loop steps per problem set (default 100)")
    p.add_argument("--case", choices=SOLVER_CASES, default=None,
                   help="only this problem set (default: all of " + ", ".join(SOLVER_CASES) + ")")
    p.add_argument("--no-osqp", action="store_true",
                   help="our solver alone: no OSQP build, grid or ratio (e.g. to count our instructions quickly)")
    p.add_argument("--no-whole-horizon", action="store_true",
                   help="skip the whole-horizon comparison (OSQP at eps 1e-7 on deepc-box: about 10 G "
                        "instructions in QEMU)")
    p.add_argument("--build-root", default=None,
                   help="where the generated sources and the builds go (default build/: "
                        "build/solver-bench/gen[-CASE], build/solver-bench-{host,m4}-CASE-{ours,grid}, "
                        "build/solver-bench-{host,m4} for the whole-horizon image)")
    p.add_argument("--firmware-src", default=None, metavar="DIR",
                   help="firmware source directory with predict/ and core/ (default firmware/src: the tree's "
                        "qp.c, deepc.c, rom_mpc.c)")
    p.add_argument("--no-tinympc", action="store_true", help="skip TinyMPC on the ROM-MPC problem set")
    p.add_argument("--no-m4", action="store_true", help="skip the Cortex-M4 builds and QEMU runs")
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


def solver_bench_generate(gen: Path, problems: int, seed: int, case: str = "deepc-box") -> dict:
    """Runs host.codegen.solver_bench into ``gen`` unless it already holds this problem set
    (same case, problems and seed, and newer than the generator's sources)."""
    import json
    import sys

    info_path = gen / "problems.json"
    here = Path(__file__).resolve().parent / "codegen"
    sources = [here / "solver_bench.py", here / "header.py", here / "rom_artifact.py", here / "deepc_artifact.py"]
    newest = max(f.stat().st_mtime for f in sources if f.is_file())
    if info_path.is_file():
        info = json.loads(info_path.read_text())
        if (info.get("problems") == problems and info.get("seed") == seed
                and info.get("case", "deepc-box") == case
                and info_path.stat().st_mtime >= newest
                and (gen / "osqp" / "sb_workspace.c").is_file()):
            return info
    root = Path(__file__).resolve().parents[1]
    _run([sys.executable, "-m", "host.codegen.solver_bench", "--out", gen, "--problems", problems, "--seed", seed,
          "--case", case], cwd=root, timeout=900)
    return json.loads(info_path.read_text())


#: the firmware sources the harness compiles (``--firmware-src``); None: the tree's firmware/src
SOLVER_FW_SRC: list = [None]


def solver_bench_build(gen: Path, bdir: Path, m4: bool = False, with_osqp: bool = True, grid: bool = False,
                       src: Path | None = None, points: list[str] | None = None) -> Path:
    """Configures and builds the harness (host, or Cortex-M4 with the STM32F405 toolchain); returns the
    executable (``grid``: the build directory, holding sb_osqp_NAME[.elf] per grid point).
    ``with_osqp`` False: our solver alone (-DSB_WITH_OSQP=OFF). ``src``: the firmware sources
    (default :data:`SOLVER_FW_SRC`, else the tree's firmware/src)."""
    root = Path(__file__).resolve().parents[1]
    src = Path(src or SOLVER_FW_SRC[0] or (root / "firmware" / "src")).resolve()
    if not (src / "predict" / "qp.c").is_file():
        raise FileNotFoundError(f"{src}/predict/qp.c not found (--firmware-src)")
    gen_args = ["-G", "Ninja"] if shutil.which("ninja") else []
    cfg = ["cmake", "-S", SOLVER_BENCH_DIR, "-B", bdir, *gen_args, f"-DSB_GEN_DIR={gen}", f"-DSB_SRC_DIR={src}",
           f"-DSB_WITH_OSQP={'ON' if with_osqp else 'OFF'}", f"-DSB_OSQP_GRID={'ON' if grid else 'OFF'}",
           f"-DSB_OSQP_POINTS={';'.join(points or [])}"]
    if m4:
        cfg.append(f"-DCMAKE_TOOLCHAIN_FILE={root / 'firmware' / 'cmake' / 'toolchain-stm32f405.cmake'}")
    _run(cfg, timeout=300)
    _run(["cmake", "--build", bdir, "-j", "2"], timeout=1800)
    if grid:
        return bdir
    return bdir / ("solver_bench_m4.elf" if m4 else "solver_bench_host")


def solver_bench_run_host(exe: Path, timeout: float = 1800) -> dict:
    """Runs the host harness: its JSON line (its exit status is 1 when a step was not solved:
    that is a result here, not an error)."""
    proc = subprocess.run([str(exe)], capture_output=True, text=True, timeout=timeout)
    out = _json_line(proc.stdout + proc.stderr)
    if "error" in out:
        raise RuntimeError(f"{exe}: {out}")
    out["exit_ok"] = proc.returncode == 0
    return out


def solver_bench_run_m4(elf: Path, timeout: float = 900) -> dict:
    """Runs the M4 image in qemu-system-arm (netduinoplus2, semihosting, -icount shift=0)."""
    proc = subprocess.run(["qemu-system-arm", "-M", "netduinoplus2", "-display", "none", "-monitor", "none",
                           "-serial", "null", "-icount", "shift=0", "-semihosting-config", "enable=on,target=native",
                           "-kernel", str(elf)], capture_output=True, text=True, timeout=timeout)
    out = _json_line(proc.stdout + proc.stderr)
    if "error" in out:
        raise RuntimeError(f"{elf} in QEMU: {out}")
    out["exit_ok"] = proc.returncode == 0
    return out


def solver_bench_callgrind(exe: Path, timeout: float = 1800) -> dict:
    """Inclusive Ir of sb_ours_step and sb_osqp_step (all calls) from one callgrind run."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "callgrind.out"
        proc = subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", str(exe)],
                              capture_output=True, text=True, timeout=timeout)
        if not out.is_file():
            raise RuntimeError(f"callgrind on {exe} failed ({proc.returncode}): {proc.stderr[-1000:]}")
        ann = _run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", out]).stdout
    res = {}
    for fn in ("sb_ours_step", "sb_osqp_step"):
        m = re.search(r"^\s*([\d,]+)\s+\([^)]*\)\s+\S*:" + fn + r"\b", ann, re.M) or \
            re.search(r"^\s*([\d,]+)\s+.*\b" + fn + r"\b", ann, re.M)
        res[fn] = int(m.group(1).replace(",", "")) if m else None
    return res


def _gen_dir(broot: Path, case: str) -> Path:
    return broot / "solver-bench" / ("gen" if case == "deepc-box" else f"gen-{case}")


def _m4_tools_missing() -> list[str]:
    return [t for t in ("arm-none-eabi-gcc", "qemu-system-arm") if shutil.which(t) is None]


def _timed(times: dict, key: str, fn, *a, **kw):
    import time

    t0 = time.perf_counter()
    try:
        return fn(*a, **kw)
    finally:
        times[key] = round(times.get(key, 0.0) + time.perf_counter() - t0, 1)


def solver_bench_ours(case: str, broot: Path, problems: int, seed: int, m4: bool = True,
                      callgrind: bool = True, times: dict | None = None) -> dict:
    """Our predictive step alone on one problem set: the M4 image (QEMU -icount) and the host
    image (callgrind), each built with -DSB_WITH_OSQP=OFF into ``broot/solver-bench-{m4,host}-CASE-ours``."""
    times = {} if times is None else times
    gen = _gen_dir(broot, case)
    info = _timed(times, "generate_s", solver_bench_generate, gen, problems, seed, case)
    out: dict = {"name": case, "problem": {k: v for k, v in info.items() if k not in ("osqp_grid",)},
                 "steps": info["problems"]}
    P = info["problems"]
    tag = f"{case}-ours"
    exe = _timed(times, "build_host_s", solver_bench_build, gen, broot / f"solver-bench-host-{tag}", with_osqp=False)
    host = solver_bench_run_host(exe)
    out["host_u0_error_max"] = host["ours_max_diff_rel_u0"]
    out["host_unsolved_steps"] = host["ours_not_solved"]
    out["host_instructions_mean"] = None
    if not callgrind or shutil.which("valgrind") is None:
        out["host_instructions_error"] = "skipped" if not callgrind else "valgrind is not installed"
    else:
        cg = _timed(times, "callgrind_s", solver_bench_callgrind, exe)
        out["host_instructions_mean"] = cg["sb_ours_step"] / P if cg["sb_ours_step"] else None
        out["host_instructions_tool"] = ("valgrind --tool=callgrind, Ir inclusive of sb_ours_step (x86-64, gcc -O2), "
                                         "mean over the steps")
    for k in ("m4_instructions_mean", "m4_instructions_max", "m4_instructions_min", "unsolved_steps",
              "u0_error_max", "u0_error_max_all_steps", "horizon_error_max", "iterations_mean",
              "active_set_iterations_mean"):
        out[k] = None
    missing = _m4_tools_missing()
    if not m4 or missing:
        out["m4_error"] = "skipped" if not m4 else f"{', '.join(missing)} not installed"
        return out
    elf = _timed(times, "build_m4_s", solver_bench_build, gen, broot / f"solver-bench-m4-{tag}", m4=True,
                 with_osqp=False)
    r = _timed(times, "qemu_s", solver_bench_run_m4, elf)
    out.update({"m4_instructions_mean": r["ours_insn_sum"] / P, "m4_instructions_max": r["ours_insn_max"],
                "m4_instructions_min": r["ours_insn_min"], "unsolved_steps": r["ours_not_solved"],
                "u0_error_max": r["ours_max_diff_rel_u0"], "u0_error_max_all_steps": r["ours_max_diff_rel_u0_all"],
                "horizon_error_max": r["ours_max_diff_rel"],
                "iterations_mean": r["ours_iter_sum"] / P, "iterations_max": r["ours_iter_max"],
                "active_set_iterations_mean": r["ours_as_iter_sum"] / P,
                "m4_exit_ok": r["exit_ok"], "z_ini_consistent": bool(r.get("z_ini_consistent", 1)),
                "m4_count_overhead_subtracted": r["count_overhead"]})
    return out


def solver_bench_grid(case: str, broot: Path, info: dict, times: dict | None = None,
                      points: list[str] | None = None) -> list[dict]:
    """OSQP embedded over the stated grid (host.codegen.solver_bench.osqp_grid_points) on one
    problem set: one OSQP-only M4 image per grid point (the solver sources compiled once per code
    generation mode), each run in QEMU; per point the instructions per step (mean, max), iterations,
    steps not OSQP_SOLVED, the applied input's largest error (fraction of the input range) and
    whether it meets the matched accuracy (:data:`MATCHED_U0` on every step)."""
    times = {} if times is None else times
    gen = _gen_dir(broot, case)
    bdir = _timed(times, "build_grid_s", solver_bench_build, gen, broot / f"solver-bench-m4-{case}-grid", m4=True,
                  grid=True, points=points)
    P = info["problems"]
    rows = []
    capped: dict = {}   # (mode, check) -> the row of a looser eps that ran every step to max_iter
    for pt in info["osqp_grid"]:
        if points and pt["name"] not in points:
            continue
        st = pt["settings"]
        key = (pt["mode"], st["check_termination"])
        if key in capped:
            # eps only decides when to stop: a looser eps that never stopped before max_iter on any
            # step means this point's iterates, counts and errors are the same (not run again)
            rows.append({**capped[key], "name": pt["name"], "eps": st["eps_abs"], "settings": st,
                         "inferred_from": capped[key]["name"]})
            continue
        r = _timed(times, "qemu_s", solver_bench_run_m4, bdir / f"sb_osqp_{pt['name']}.elf")
        rows.append({"name": pt["name"], "mode": pt["mode"], "eps": st["eps_abs"],
                     "check_termination": st["check_termination"], "adaptive_rho": bool(st["adaptive_rho"]),
                     "m4_instructions_mean": r["osqp_insn_sum"] / P, "m4_instructions_max": r["osqp_insn_max"],
                     "iterations_mean": r["osqp_iter_sum"] / P, "iterations_max": r["osqp_iter_max"],
                     "not_solved_steps": r["osqp_not_solved"], "u0_error_max": r["osqp_max_diff_rel_u0"],
                     "horizon_error_max": r["osqp_max_diff_rel"],
                     "matched": r["osqp_max_diff_rel_u0"] is not None and r["osqp_max_diff_rel_u0"] < MATCHED_U0,
                     "settings": st, "osqp_version": pt["osqp_version"], "float": pt["float"]})
        if r["osqp_iter_sum"] == P * st["max_iter"]:
            capped[key] = rows[-1]
    return rows


def _grid_table(case: str, rows: list[dict], ours: dict) -> list[str]:
    lines = [f"{case}: ours {ours.get('m4_instructions_mean') or 0:,.0f} mean, {ours.get('m4_instructions_max') or 0:,} max "
             f"M4 instructions per step",
             f"  {'point':<10} {'mode':<8} {'eps':>6} {'check':>5} {'rho':>8} {'mean':>12} {'max':>12} {'iters':>7} "
             f"{'unsolved':>8} {'u0 err':>9} matched ratio(mean/max)"]
    for r in rows:
        rm = (r["m4_instructions_mean"] / ours["m4_instructions_mean"]) if ours.get("m4_instructions_mean") else None
        rx = (r["m4_instructions_max"] / ours["m4_instructions_max"]) if ours.get("m4_instructions_max") else None
        lines.append(f"  {r['name']:<10} {r['mode']:<8} {r['eps']:>6.0e} {r['check_termination']:>5} "
                     f"{'adaptive' if r['adaptive_rho'] else 'fixed':>8} {r['m4_instructions_mean']:>12,.0f} "
                     f"{r['m4_instructions_max']:>12,} {r['iterations_mean']:>7.1f} {r['not_solved_steps']:>8} "
                     f"{r['u0_error_max']:>9.2e} {'yes' if r['matched'] else 'no ':<7} "
                     + (f"{rm:.2f} / {rx:.2f}" if rm is not None else "-")
                     + (f"  (= {r['inferred_from']}: every step at max_iter)" if r.get("inferred_from") else ""))
    return lines


def solver_bench_whole_horizon(broot: Path, problems: int, seed: int, times: dict | None = None) -> dict:
    """Today's (pre-issue-20) comparison, kept and labelled: deepc-box, our step vs OSQP in one
    image with the settings that meet a whole-horizon parity (max |U - U*| over all 45 inputs
    < 1e-3 of the range): eps 1e-7, scaling off, rho 0.1 fixed, max_iter 4000 (solver_bench.OSQP_EMB)."""
    times = {} if times is None else times
    gen = _gen_dir(broot, "deepc-box")
    info = solver_bench_generate(gen, problems, seed, "deepc-box")
    elf = _timed(times, "build_m4_s", solver_bench_build, gen, broot / "solver-bench-m4", m4=True)
    r = _timed(times, "qemu_s", solver_bench_run_m4, elf)
    P = info["problems"]
    ours, osq = r["ours_insn_sum"] / P, r["osqp_insn_sum"] / P
    return {"label": "whole-horizon parity: OSQP tuned to bring every input of the horizon within 1e-3 of the "
                     "range (eps 1e-7, scaling off, rho 0.1 fixed; runs to its 4,000-iteration cap); not the "
                     "matched-u(t) comparison",
            "case": "deepc-box", "osqp_settings": info["osqp"], "m4_instructions_mean": ours,
            "osqp_m4_instructions_mean": osq, "osqp_m4_instructions_max": r["osqp_insn_max"],
            "osqp_ratio_mean": osq / ours if ours else None,
            "osqp_iterations_mean": r["osqp_iter_sum"] / P, "osqp_not_solved_steps": r["osqp_not_solved"],
            "osqp_horizon_error_max": r["osqp_max_diff_rel"], "osqp_u0_error_max": r["osqp_max_diff_rel_u0"],
            "ours_horizon_error_max": r["ours_max_diff_rel"]}


def bench_solver(args) -> dict:
    """``softloop bench solver``: our predictive step vs OSQP embedded tuned as a user would.

    Problem sets (host.codegen.solver_bench --case): the paper-size DeePC, box only and with a
    rate limit of 31 kPa per step, and a ROM-MPC of the swimmer's size. For each: our step alone
    on the Cortex-M4 (QEMU -icount) and the host (callgrind), against the host's exact
    double-precision optimum; OSQP embedded (the pinned package's code generation, warm start,
    default scaling, over a stated grid of eps, check interval and code-generation mode: fixed
    rho in vectors mode, adaptive rho in matrices mode), each grid point counted the same way;
    the ratio is taken at the cheapest grid point whose applied input u(t) is within 1e-3 of
    the input range of the exact optimum on every step (matched accuracy). The whole-horizon
    comparison of the earlier benchmark is kept, labelled.
    """
    import datetime
    import time

    problems = int(getattr(args, "problems", 100) or 100)
    seed = int(getattr(args, "seed", 0) or 0)
    root = Path(__file__).resolve().parents[1]
    broot = Path(getattr(args, "build_root", None) or (root / "build"))
    case = getattr(args, "case", None)
    names = [case] if case else list(SOLVER_CASES)
    m4 = not getattr(args, "no_m4", False) and not _m4_tools_missing()
    callgrind = not getattr(args, "no_callgrind", False)
    osqp = not getattr(args, "no_osqp", False)
    SOLVER_FW_SRC[0] = getattr(args, "firmware_src", None)
    t_all = time.perf_counter()
    out: dict = {"measured_at_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M:%S"),
                 "firmware_src": str(SOLVER_FW_SRC[0] or "firmware/src"),
                 "problems": problems, "seed": seed, "matched_accuracy_rel": MATCHED_U0,
                 "matched_accuracy": "every step's applied input u(t) within 1e-3 of the input range of the exact "
                                     "optimum (host, double, KKT-checked)",
                 "goal_m4_instructions_mean": 60_000, "goal_m4_instructions_max": 100_000,
                 "goal_osqp_ratio": 8.0, "cases": []}
    from host.codegen.solver_bench import OSQP_GRID_CHECK, OSQP_GRID_EPS, OSQP_GRID_MODES, OSQP_USER

    out["osqp_grid"] = {"eps_abs_eq_eps_rel": list(OSQP_GRID_EPS), "check_termination": list(OSQP_GRID_CHECK),
                        "modes": {"vectors": "fixed rho (OSQP_EMBEDDED_MODE 1 compiles adaptive rho out)",
                                  "matrices": "adaptive rho (OSQP_EMBEDDED_MODE 2, refactorisation in place)"},
                        "mode_order": list(OSQP_GRID_MODES),
                        "user_settings": {**{k: v for k, v in OSQP_USER.items() if k != "verbose"},
                                          "rest": "the package's defaults (scaling 10, rho 0.1, sigma 1e-6, alpha 1.6, "
                                                  "max_iter 4000, check_dualgap on)"},
                        "points": {}, "table": []}
    out["build_times_s"] = {}
    for name in names:
        times: dict = {}
        c = solver_bench_ours(name, broot, problems, seed, m4=m4, callgrind=callgrind, times=times)
        for k in ("osqp_ratio_matched_mean", "osqp_ratio_matched_max", "osqp_settings",
                  "osqp_m4_instructions_mean", "osqp_m4_instructions_max"):
            c[k] = None
        if osqp and m4:
            info = solver_bench_generate(_gen_dir(broot, name), problems, seed, name)
            rows = solver_bench_grid(name, broot, info, times)
            out["osqp_grid"]["points"][name] = rows
            out["osqp_grid"]["table"] += _grid_table(name, rows, c)
            matched = [r for r in rows if r["matched"]]
            c["osqp_grid_matched_points"] = len(matched)
            if matched and c["m4_instructions_mean"]:
                best = min(matched, key=lambda r: r["m4_instructions_mean"])
                best_max = min(matched, key=lambda r: r["m4_instructions_max"])
                c["osqp_ratio_matched_mean"] = best["m4_instructions_mean"] / c["m4_instructions_mean"]
                c["osqp_ratio_matched_max"] = best["m4_instructions_max"] / c["m4_instructions_max"]
                c["osqp_ratio_matched_max_best_point"] = best_max["m4_instructions_max"] / c["m4_instructions_max"]
                c["osqp_settings"] = {"point": best["name"], "mode": best["mode"], **best["settings"]}
                c["osqp_m4_instructions_mean"] = best["m4_instructions_mean"]
                c["osqp_m4_instructions_max"] = best["m4_instructions_max"]
                c["osqp_u0_error_max"] = best["u0_error_max"]
                c["osqp_not_solved_steps"] = best["not_solved_steps"]
            elif not matched:
                c["osqp_error"] = "no grid point meets the matched accuracy on every step"
        if name == "rom-mpc-swimmer" and m4 and not getattr(args, "no_tinympc", False):
            c["tinympc"] = solver_bench_tinympc(broot, c, times, callgrind=callgrind)
        out["build_times_s"][name] = times
        out["cases"].append(c)
    if osqp and m4 and not getattr(args, "no_whole_horizon", False) and (case in (None, "deepc-box")):
        times = {}
        out["whole_horizon"] = solver_bench_whole_horizon(broot, problems, seed, times)
        out["build_times_s"]["whole_horizon"] = times
    else:
        out["whole_horizon"] = None
    out["bench_s"] = round(time.perf_counter() - t_all, 1)
    out["ok"] = all(c["unsolved_steps"] in (0, None) and (c["u0_error_max"] is None or c["u0_error_max"] < MATCHED_U0)
                    for c in out["cases"])
    return out


#: TinyMPC's grid on the ROM-MPC case: rho (its ADMM penalty; its cached Riccati terminal cost
#: P_inf depends on it) x abs primal = dual tolerance; check_termination 1 and max_iter 1000 (its
#: defaults), adaptive rho off
TINYMPC_GRID_RHO = (0.1, 1.0, 10.0)
TINYMPC_GRID_TOL = (1e-3, 1e-4)


#: TinyMPC's pinned release: only its C++ sources are used (the bench's second anchor), taken from
#: its sdist (downloaded once into build/, never installed: installing builds its pybind11 module
#: and it declares scipy<1.12, which the lock does not hold)
TINYMPC_VERSION = "0.0.8"


def _tinympc_sources(broot: Path | None = None) -> Path | None:
    """TinyMPC's C++ sources (its codegen_src folder): from an installed tinympc package of the
    pinned version if there is one, else from its sdist, downloaded with pip into
    ``broot/tinympc-sdist`` and unpacked there once. None when neither works (offline)."""
    import importlib.util
    import sys
    import tarfile

    spec = importlib.util.find_spec("tinympc")
    if spec is not None and spec.submodule_search_locations:
        d = Path(list(spec.submodule_search_locations)[0]) / "codegen" / "codegen_src"
        if (d / "tinympc" / "admm.cpp").is_file():
            return d
    root = Path(broot or Path(__file__).resolve().parents[1] / "build") / "tinympc-sdist"
    d = root / f"tinympc-{TINYMPC_VERSION}" / "src" / "tinympc" / "codegen" / "codegen_src"
    if (d / "tinympc" / "admm.cpp").is_file():
        return d
    root.mkdir(parents=True, exist_ok=True)
    sdist = root / f"tinympc-{TINYMPC_VERSION}.tar.gz"
    if not sdist.is_file():
        proc = subprocess.run([sys.executable, "-m", "pip", "download", f"tinympc=={TINYMPC_VERSION}", "--no-deps",
                               "--no-binary", ":all:", "-q", "-d", str(root)], capture_output=True, text=True,
                              timeout=900)
        if proc.returncode != 0 or not sdist.is_file():
            return None
    with tarfile.open(sdist) as tf:
        members = [m for m in tf.getmembers() if "/codegen/codegen_src/" in m.name and m.isfile()]
        tf.extractall(root, members=members, filter="data")
    return d if (d / "tinympc" / "admm.cpp").is_file() else None


def solver_bench_tinympc(broot: Path, case: dict, times: dict | None = None, callgrind: bool = True) -> dict:
    """TinyMPC (the pinned tinympc package's C++ sources, Eigen as it bundles) on the ROM-MPC
    problem set in its form (solver_bench.export_tinympc), on the host: g++ -O2, float (tinytype
    float, as on a Cortex-M4), the package's per-solve "Solver converged" print removed; per grid
    point (:data:`TINYMPC_GRID_RHO` x :data:`TINYMPC_GRID_TOL`) instructions per step from callgrind
    (tb_step inclusive: the step's data into its form, set x0 / x_ref, tiny_solve) and the applied
    input's error against TinyMPC's own converged solution at that rho (double, tolerance 1e-9),
    which differs from our QP's optimum by TinyMPC's terminal cost (P_inf): that distance is stated.

    Not on the Cortex-M4: the package's C++ uses dynamic-size Eigen matrices (heap allocation in
    setup and per solve, e.g. ``tinyMatrix v_prev = vnew``) and iostream, which the bare-metal
    harness (no heap, no libstdc++ I/O) does not provide; so the count is the host's, labelled."""
    import json as _json

    times = {} if times is None else times
    src = _tinympc_sources(broot)
    if src is None:
        return {"error": f"TinyMPC {TINYMPC_VERSION}'s sources: no tinympc package installed and its sdist "
                         "could not be downloaded (pip download tinympc, offline?)"}
    if shutil.which("g++") is None:
        return {"error": "g++ is not installed"}
    gen = _gen_dir(broot, "rom-mpc-swimmer")
    prob = gen / "tinympc" / "problem.h"
    if not prob.is_file():
        return {"error": f"{prob} is missing"}
    bdir = broot / "solver-bench-tinympc"
    harness = SOLVER_BENCH_DIR.parent / "tinympc" / "tb_harness.cpp"
    objs: dict = {}
    import time as _time

    t0 = _time.perf_counter()
    import hashlib

    for ttype in ("double", "float"):
        d = bdir / f"src-{ttype}"
        # the patched sources, compiled once: reused while the package's sources are the same
        files = {}
        for f in sorted((src / "tinympc").iterdir()):
            if f.is_file():
                files[f.name] = f.read_text()
        txt = files["admm.cpp"]
        files["admm.cpp"] = re.sub(r'^(\s*)std::cout << "Solver converged in ".*$',
                                   r"\1/* per-solve print removed (softloop bench) */", txt, flags=re.M)
        if files["admm.cpp"] == txt:
            raise RuntimeError("tinympc admm.cpp: the per-solve print to remove was not found")
        if "typedef double tinytype;" not in files["types.hpp"]:
            raise RuntimeError("tinympc types.hpp: no 'typedef double tinytype;'")
        files["types.hpp"] = files["types.hpp"].replace("typedef double tinytype;", f"typedef {ttype} tinytype;")
        key = hashlib.sha256("".join(k + v for k, v in files.items()).encode()).hexdigest()
        names = ("admm.cpp", "tiny_api.cpp", "rho_benchmark.cpp")
        objs[ttype] = [d / (f[:-4] + ".o") for f in names]
        stamp = d / "content.sha256"
        if stamp.is_file() and stamp.read_text() == key and all(o.is_file() for o in objs[ttype]):
            continue
        if d.exists():
            shutil.rmtree(d)
        (d / "tinympc").mkdir(parents=True)
        for k, v in files.items():
            (d / "tinympc" / k).write_text(v)
        for f, o in zip(names, objs[ttype]):
            _run(["g++", "-O2", "-g", "-std=c++17", "-DNDEBUG", f"-I{src / 'include' / 'Eigen'}", f"-I{d}", "-c",
                  d / "tinympc" / f, "-o", o], timeout=900)
        stamp.write_text(key)

    exes = {}
    for ttype in ("double", "float"):
        exes[ttype] = bdir / f"tb_harness_{ttype}"
        _run(["g++", "-O2", "-g", "-std=c++17", "-DNDEBUG", f"-I{src / 'include' / 'Eigen'}",
              f"-I{bdir / f'src-{ttype}'}", f"-I{prob.parent}", harness, *objs[ttype], "-o", exes[ttype]], timeout=900)
    times["build_tinympc_s"] = round(_time.perf_counter() - t0, 1)

    def build_run(ttype, name, rho, tol, max_iter, cg):
        exe = exes[ttype]
        argv = [exe, repr(float(rho)), repr(float(tol)), str(int(max_iter))]
        res = _json.loads(_run(argv, timeout=600).stdout.strip().splitlines()[-1])
        if "error" in res:
            raise RuntimeError(f"{name}: {res}")
        if cg and shutil.which("valgrind"):
            with tempfile.TemporaryDirectory() as tdir:
                out = Path(tdir) / "cg.out"
                _run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", *argv], timeout=1800)
                ann = _run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", out]).stdout
            m = re.search(r"^\s*([\d,]+)\s+.*\btb_step\b", ann, re.M)
            res["host_instructions_sum"] = int(m.group(1).replace(",", "")) if m else None
        return res

    import numpy as np

    rows = []
    P = None
    for rho in TINYMPC_GRID_RHO:
        ref = _timed(times, "tinympc_runs_s", build_run, "double", f"ref-r{rho:g}", rho, 1e-9, 200000, False)
        uref = np.array(ref["u0"]).reshape(ref["problems"], -1)
        P = ref["problems"]
        for tol in TINYMPC_GRID_TOL:
            r = _timed(times, "tinympc_runs_s", build_run, "float", f"r{rho:g}-t{tol:g}", rho, tol, 1000, callgrind)
            u = np.array(r["u0"]).reshape(P, -1)
            err = float(np.max(np.abs(u - uref))) / (2.0 * 75.0e3)
            hi = r.get("host_instructions_sum")
            rows.append({"name": f"r{rho:g}-t{tol:g}", "rho": rho, "abs_tol": tol, "check_termination": 1,
                         "max_iter": 1000, "tinytype": "float", "iterations_mean": r["iter_sum"] / P,
                         "iterations_max": r["iter_max"], "not_solved_steps": r["not_solved"],
                         "u0_error_max_vs_own_converged": err, "matched": err < MATCHED_U0,
                         "u0_error_max_vs_our_qp_optimum": r["u0_err_vs_ours_exact"],
                         "reference_not_solved_steps": ref["not_solved"],
                         "reference_u0_distance_to_our_qp_optimum": ref["u0_err_vs_ours_exact"],
                         "host_instructions_mean": None if hi is None else hi / P})
    out = {"label": "TinyMPC on the host (callgrind, x86-64 g++ -O2, float), not the Cortex-M4",
           "m4_error": "not built for the M4: the package's C++ uses dynamic-size Eigen (heap allocation in setup "
                       "and per solve) and iostream, which the bare-metal harness does not provide",
           "form": "state-space MPC, states z = V^T x (diagonal Q) plus nu_prev, input increments: box and rate "
                   "limits as box constraints; TinyMPC's terminal cost P_inf (its cached Riccati solution)",
           "grid": rows}
    matched = [r for r in rows if r["matched"] and r["host_instructions_mean"]]
    ours = case.get("host_instructions_mean")
    if matched:
        best = min(matched, key=lambda r: r["host_instructions_mean"])
        out["best"] = best["name"]
        out["host_instructions_mean"] = best["host_instructions_mean"]
        out["host_ratio_to_ours_mean"] = best["host_instructions_mean"] / ours if ours else None
    else:
        out["best"] = None
        out["host_ratio_to_ours_mean"] = None
    return out


def _main(argv=None) -> int:
    import argparse

    from host.jsonout import dumps

    ap = argparse.ArgumentParser(prog="python -m host.bench", description="softloop benchmarks")
    sub = ap.add_subparsers(dest="what", required=True)
    p = sub.add_parser("solver", help="our predictive step vs OSQP embedded (instructions, matched accuracy)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--seed", type=int, default=0)
    add_bench_solver_args(p)
    args = ap.parse_args(argv)
    res = bench_solver(args)
    if args.json:
        print(dumps(res))
    else:
        print(dumps({k: v for k, v in res.items() if k != "osqp_grid"}, indent=2))
        print("\n".join(res["osqp_grid"]["table"]))
    return 0 if res["ok"] else 1


if __name__ == "__main__":
    raise SystemExit(_main())
