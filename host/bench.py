"""Benchmarks (``softloop bench``): JSON out, instruction counts where the machine is noisy."""

from __future__ import annotations

import re
import shutil
import subprocess
import tempfile
from pathlib import Path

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
