"""Point functions for tests/test_sweep.py (imported by name in the Ray workers: the engine puts
this folder on the workers' PYTHONPATH as it is on the test's sys.path).

Each counts its executions in its folder (``runs.txt``, a line appended per start), so a test
sees which points ran, and how often, from the files alone."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path


def _count(out_dir: Path) -> int:
    with open(out_dir / "runs.txt", "a") as f:
        f.write(f"{os.getpid()}\n")
    return len((out_dir / "runs.txt").read_text().splitlines())


def counting_point(params: dict, out_dir: Path) -> dict:
    """``x`` -> {"double": 2 x, "runs": n}. ``fail_times``: the first that many executions raise.
    ``interrupt_pid``: the first execution writes a part of its files, then sends that process
    (the sweep's driver) SIGTERM, as a Ctrl-C or ``kill`` would, and waits to be stopped."""
    n = _count(out_dir)
    if n <= params.get("fail_times", 0):
        raise RuntimeError(f"planned failure {n} of {params['fail_times']}")
    if params.get("interrupt_pid") and n == 1:
        (out_dir / "partial.csv").write_text("t,x\n0.0,")  # a file cut short, as a killed point leaves it
        os.kill(params["interrupt_pid"], signal.SIGTERM)
        time.sleep(60)  # stopped by the driver (its tasks cancelled) long before this
    (out_dir / "result.txt").write_text(str(2 * params["x"]))
    return {"double": 2 * params["x"], "runs": n}


def fake_deepc_seed(params: dict, out_dir: Path) -> dict:
    """A DeePC-table seed's result (rows and goal as run_deepc_table returns them) without the
    runs: full-size DeePC 1.0 + seed mm against the model-based controller's 3.0 mm."""
    from host.experiments.deepc_table import _goal

    _count(out_dir)
    sd = params["seed"]
    rows = [{"family": "full", "g_dim": 1624, "variant": "full-size 1624", "mean_error_mm": 1.0 + sd,
             "mean_error_after_start_mm": 1.0 + sd},
            {"family": "model", "g_dim": 0, "variant": "model-based", "mean_error_mm": 3.0,
             "mean_error_after_start_mm": 3.0}]
    return {"rows": rows, "goal": _goal(rows, 1624)}
