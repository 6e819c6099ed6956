"""Benchmarks (``softloop bench``): JSON out, instruction counts where the machine is noisy."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

from host.learn.datasets import SOFT_ARM_MAT
from host.link.emulator import find_fw_emu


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


def bench_hil(robot: str, duration_s: float, links: list[str], seed: int = 0, repeats: int = 3) -> dict:
    """Real-time factor of the lockstep HIL run (simulated s per wall s, 1 kHz tick) per link.

    Each link runs ``repeats`` times and reports the median (this machine is a small virtual
    machine whose scheduling varies from run to run) with every run's value beside it.
    ``real_time_factor`` is the first link's median.
    """
    from statistics import median

    from host.hil_sim.runner import RunConfig, run_hil

    out: dict = {"robot": robot, "duration_s": duration_s, "tick_hz": 1000, "repeats": repeats}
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
    out["goal_real_time_factor"] = 10.0
    out.update(tick_instructions())
    return out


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
    from host.link.dbc import REPO_ROOT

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
