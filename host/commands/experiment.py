"""``softloop experiment NAME``: the papers' experiments and the ROM sweep."""

from __future__ import annotations

import logging
from pathlib import Path

from host.errors import SoftLoopError
from host.jsonout import dumps
from host.commands.common import DEFAULT_OUT, import_pybullet_quietly, stdout_to_stderr

__all__ = ["cmd_experiment", "cmd_experiment_visuo"]

log = logging.getLogger(__name__)


def cmd_experiment(args) -> int:
    if args.name.startswith("visuo-"):
        return cmd_experiment_visuo(args)
    if args.name == "node":
        import_pybullet_quietly()
        from host.experiments.node_experiment import run_node_experiment
        from host.loop.drives import drives_link
        from host.loop.node_rig import motor_loop

        drives = drives_link(getattr(args, "drives", None))   # CiA 402 drives instead of the firmware's motor loop
        if drives is not None and drives.split(":")[1:2] not in ([], ["virtual"]):
            raise SoftLoopError(f"--drives {drives}: the experiment runs on the simulated arm; real drives move a "
                                f"real one (use --drives epos4)")
        with motor_loop(drives):
            res = run_node_experiment(args.out or DEFAULT_OUT / "node", seed=args.seed, quick=args.quick,
                                      progress=not args.no_progress, loop=args.loop, feedback=args.feedback,
                                      period_s=args.period, device=getattr(args, "device", "auto"))
        if args.json:
            print(dumps(res["rows"]))
        else:
            print(Path(res["paths"]["md"]).read_text() if "md" in res.get("paths", {}) else res.get("goal", ""))
            for k, v in res.get("paths", {}).items():
                print(f"{k}: {v}")
        return 0
    if args.name == "deepc-table":
        import_pybullet_quietly()
        from host.experiments.deepc_table import run_deepc_table

        out = args.out or DEFAULT_OUT / "deepc-table"
        if args.seeds:
            from host.sweep.routes import deepc_table_seeds  # each seed a point of a sweep (Ray)

            if args.dataset is not None:
                raise SoftLoopError("--seeds collects new babbling data for every seed: drop --dataset")
            try:
                seeds = [int(v) for v in args.seeds.split(",") if v.strip()]
            except ValueError:
                raise SoftLoopError(f"--seeds takes comma-separated integers, got {args.seeds!r}") from None
            with stdout_to_stderr():
                summ = deepc_table_seeds(out, seeds, quick=args.quick, link=args.link,
                                         progress=not args.no_progress, **_sweep_options(args))
            if args.json:
                print(dumps({k: v for k, v in summ.items() if k != "markdown"}))
            else:
                print(summ["markdown"])
                for k, v in summ["paths"].items():
                    print(f"{k}: {v}")
            return 0
        with stdout_to_stderr():
            res = run_deepc_table(out, quick=args.quick, seed=args.seed,
                                  link=args.link, dataset=args.dataset, progress=not args.no_progress)
        if args.json:
            print(dumps({k: res.get(k) for k in ("rows", "goal", "reference", "static_curve")}))
        else:
            print(Path(res["paths"]["md"]).read_text())
            for k, v in res["paths"].items():
                print(f"{k}: {v}")
        return 0
    if args.name == "robustness":
        return cmd_experiment_robustness(args)
    if args.name == "hybrid":
        import_pybullet_quietly()
        from host.experiments.hybrid import run_hybrid_experiment

        res = run_hybrid_experiment(args.out or DEFAULT_OUT / "hybrid", seed=args.seed, quick=args.quick,
                                    progress=not args.no_progress)
        if args.json:
            print(dumps(res["rows"]))
        else:
            print(res["table"])
            for k, v in res.get("files", {}).items():
                print(f"{k}: {v}")
        return 0
    if args.name != "rom-sweep":  # pragma: no cover - argparse restricts choices
        raise SoftLoopError(f"unknown experiment {args.name}")
    from host.loop.collect import collect
    from host.learn.datasets import load_dataset, save_dataset
    from host.learn.sweep import plot_sweep, sweep_table
    from host.sweep.routes import rom_sweep_points
    from host.loop.runner import write_json

    from host.fileio import check_writable

    out = args.out or DEFAULT_OUT / f"rom-sweep-{args.robot}"
    try:
        ranks = [int(r) for r in args.ranks.split(",")]
        fractions = [float(f) for f in args.fractions.split(",")]
    except ValueError:
        raise SoftLoopError(f"--ranks takes comma-separated integers and --fractions comma-separated numbers, "
                            f"got --ranks {args.ranks!r} --fractions {args.fractions!r}") from None
    if min(ranks) < 1:
        raise SoftLoopError(f"--ranks must be >= 1, got {args.ranks!r}")
    if not all(0 < f <= 1 for f in fractions):  # also refuses nan
        raise SoftLoopError(f"--fractions must lie in (0, 1], got {args.fractions!r}")
    check_writable(out)
    if args.dataset:
        ds = load_dataset(args.dataset)
    else:
        log.info(f"rom-sweep: collecting {args.trials} babbling trials of {args.duration:.0f} s on {args.robot} "
                 "(give --dataset to reuse one)")
        ds = collect(robot=args.robot, duration_s=args.duration, trials=args.trials, val_trials=1,
                     progress=not args.no_progress)
        save_dataset(ds, out / "dataset.npz")
    # each fit a point of a sweep (Ray): OUT/points/<fit>/, a rerun keeps the fits it finished
    res = rom_sweep_points(args.dataset or out / "dataset.npz", ranks, fractions, out / "points",
                           fraction_rank=args.fraction_rank, progress=not args.no_progress, **_sweep_options(args))
    res["dataset"] = str(args.dataset or out / "dataset.npz")
    plot_sweep(res, out / "rom_sweep.png", f"ROM sweep on {ds.robot}", robot=ds.robot)
    res["plot"] = str(out / "rom_sweep.png")
    write_json(res, out / "rom_sweep.json")
    if args.json:
        print(dumps(res))
    else:
        print(sweep_table(res))
        print(f"\nplot: {res['plot']}\ntable: {out / 'rom_sweep.json'}")
    return 0


def cmd_experiment_robustness(args) -> int:
    """``softloop experiment robustness``: the models once, the grid through the sweep engine."""
    import_pybullet_quietly()
    from host.experiments.robustness import CONTROLLERS, run_robustness
    from host.sweep.engine import run_points

    ctl = [c.strip() for c in args.controllers.split(",") if c.strip()]
    bad = [c for c in ctl if c not in CONTROLLERS]
    if bad or not ctl or len(set(ctl)) != len(ctl):
        raise SoftLoopError(f"--controllers takes distinct names of {', '.join(CONTROLLERS)}, got {args.controllers!r}")
    floats = {k: sorted({float(v) for v in getattr(args, k).split(",")}) for k in ("stiffness", "payload_g", "noise")}
    out = args.out or DEFAULT_OUT / "robustness"
    with stdout_to_stderr():
        res = run_robustness(out, run_points=run_points, quick=args.quick, controllers=ctl,
                             stiffness=floats["stiffness"], payload_kg=[v / 1e3 for v in floats["payload_g"]],
                             noise=floats["noise"], seed=args.seed, link=args.link, progress=not args.no_progress,
                             address=args.address, num_cpus=args.num_cpus, resume=not args.no_resume,
                             floor=not args.no_floor)
    if args.json:
        print(dumps({k: res[k] for k in ("quick", "seed", "controllers", "grid", "cells", "summary", "paths")}))
    else:
        print(Path(res["paths"]["md"]).read_text())
        for k, v in res["paths"].items():
            print(f"{k}: {', '.join(v.values()) if isinstance(v, dict) else v}")
    return 0


def _sweep_options(args) -> dict:
    """The experiment's sweep-engine options (--address, --num-cpus, --no-resume) where given."""
    return {"address": getattr(args, "address", None), "num_cpus": getattr(args, "num_cpus", None),
            "resume": not getattr(args, "no_resume", False)}


def cmd_experiment_visuo(args) -> int:
    from host.experiments.visuo_experiments import ExperimentOptions, run_visuo_experiment

    if args.knots < 1:
        raise SoftLoopError(f"--knots must be >= 1 (got {args.knots})")
    opts = ExperimentOptions(model=args.model or DEFAULT_OUT / "visuo" / "model.pt",
                             dataset=args.dataset or DEFAULT_OUT / "datasets" / "six_input_arm_images.npz",
                             out=args.out or DEFAULT_OUT / args.name, knots=args.knots, horizon_s=args.horizon_s,
                             maxiter=args.maxiter, maxfun=args.maxfun, seed=args.seed, link=args.link,
                             loop=not args.no_loop, progress=not args.no_progress)
    res = run_visuo_experiment(args.name, opts)
    if args.json:
        print(dumps(res["rows"]))
    else:
        print(res["table"])
        for k, v in res["files"].items():
            print(f"{k}: {', '.join(v) if isinstance(v, list) else v}")
    return 0
