"""``softloop sweep SPEC.toml``: a grid or random search of runs or fits, each point a Ray task.

The spec format is :mod:`host.sweep.spec`'s (the ``--help`` text says it in short); the engine
is :func:`host.sweep.engine.run_points`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from host.commands.common import DEFAULT_OUT

__all__ = ["add_sweep_parser", "cmd_sweep", "SPEC_HELP"]

SPEC_HELP = """\
spec (TOML):
  target = "run"               run | deepc-table | rom-sweep | robustness | module:function
  out = "out/sweep-tip-mass"   optional (--out wins)
  retries = 1                  optional: runs of a failed point after its first
  columns = ["settle_time_s"]  optional: the metrics of the table
  [fixed]                      parameters of every point, e.g. robot = "planar_arm", duration_s = 1.0
  [fixed.set]                  robot-file values of every point: "arm.tip_mass_kg" = 0.02
  [grid]                       every combination: seed = [0, 1]
                               "set.arm.tip_mass_kg" = [0.0, 0.03]   (robot-file value set)
                               "scale.mocap.noise_m" = [1.0, 3.0]    (robot-file value multiplied)
  [random]                     n = 8, seed = 0; [random.uniform] key = [low, high];
                               [random.choice] key = [values]  (crossed with the grid)
  robot-file keys are the loader's dotted names (arm.tip_mass_kg, "chambers[1].cap_pa",
  "segments[*].youngs_modulus_pa"), quoted or not; a bad key, type or empty axis is refused
  before anything runs, naming it.

parameters of run: robot, duration_s, seed, link, controller (pressure | deepc | rom-mpc, with
model, header, period_s, baseline), can_log, plot, set, scale; of deepc-table: seed, quick, link;
of rom-sweep: dataset, method, r | fraction, fraction_rank, horizon, stride.

Each point runs in its own folder OUT/point_NNNN (its own fw_emu and simulator), as a Ray task:
a local Ray instance by default, the cluster at --address (or $RAY_ADDRESS) otherwise. The
results: OUT/results.json, results.md, results.csv. A failed point runs once more (retries),
then is reported with its error (traceback in its error.txt). Run the same command again after
an interruption: finished points (done.json in their folder) are kept, the rest run; --fresh
runs every point again. Examples: host/sweep/specs/*.toml."""


def _int_at_least(low: int):
    def conv(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"an integer is needed, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {text!r}")
        return v
    conv.__name__ = "int"
    return conv


_pos_int = _int_at_least(1)


def add_sweep_parser(sub) -> None:
    """Register ``softloop sweep`` on the CLI's sub-parsers."""
    s = sub.add_parser("sweep", help="a grid or random search of runs or fits from a TOML spec, each point a Ray task",
                       description="Run every point of a sweep spec (a grid and/or random search over robot-file "
                                   "parameters, controller weights, seeds and methods) as a task on Ray, each in its "
                                   "own folder, and gather the results in one table (markdown and CSV) and JSON. "
                                   "Interrupted (Ctrl-C, a killed process), the same command resumes: finished "
                                   "points are not run again.",
                       epilog=SPEC_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("spec", type=Path, help="the sweep's spec (TOML; format below)")
    s.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="the sweep's folder (default: the spec's out, else out/sweep-<spec name>)")
    s.add_argument("--address", default=None, metavar="HOST:PORT",
                   help="run on this Ray cluster (ray.init(address=...); every node needs this checkout, built, "
                        "at the same path; default: $RAY_ADDRESS if set, else a local Ray instance)")
    s.add_argument("--fresh", "--no-resume", dest="fresh", action="store_true",
                   help="run every point again, also those a previous run of the sweep finished")
    s.add_argument("--num-cpus", type=_pos_int, default=None, metavar="N",
                   help="CPUs of the local Ray instance (default: all); a point takes one")
    s.add_argument("--max-parallel", type=_pos_int, default=None, metavar="N",
                   help="at most N points at once (default: as many as Ray's CPUs take)")
    s.add_argument("--retries", type=_int_at_least(0), default=None, metavar="N",
                   help="runs of a failed point after its first (default: the spec's retries, else 1)")
    s.add_argument("--dry-run", action="store_true", help="list the points and exit (no Ray, nothing run)")
    s.add_argument("--json", action="store_true", help="print the results (results.json's content) as one JSON object")
    s.add_argument("--no-progress", action="store_true", help="no line per finished point")
    s.set_defaults(fn=cmd_sweep)


def cmd_sweep(args) -> int:
    from host.jsonout import dumps
    from host.sweep.engine import SweepError, plan_markdown, run_points
    from host.sweep.spec import load_spec

    spec = load_spec(args.spec)
    retries = spec.retries if args.retries is None else args.retries
    out = args.out or (Path(spec.out) if spec.out else DEFAULT_OUT / f"sweep-{args.spec.stem}")
    if args.dry_run:
        if args.json:
            print(dumps({"target": spec.target, "out_dir": str(out), "points": spec.points}))
        else:
            print(f"{len(spec.points)} points of {spec.target} into {out}:\n")
            print(plan_markdown(spec.points), end="")
        return 0
    res = run_points(spec.target, spec.points, out, address=args.address, resume=not args.fresh, retries=retries,
                     progress=not args.no_progress, num_cpus=args.num_cpus, max_parallel=args.max_parallel,
                     columns=spec.columns)
    if args.json:
        print(dumps(res))
    else:
        print(Path(res["files"]["md"]).read_text(), end="")
        for k, v in res["files"].items():
            print(f"{k}: {v}")
    sys.stdout.flush()
    if res["failed"]:
        raise SweepError(f"{res['failed']} of {res['points']} points failed (errors in the table; the tracebacks in "
                         f"each failed point's error.txt)")
    return 0
