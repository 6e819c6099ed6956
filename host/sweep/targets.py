"""The point functions this package ships (:data:`host.sweep.points.POINTS`).

Each is ``fn(params, out_dir) -> metrics`` and runs in a Ray worker, in the point's own folder:

- :func:`run_point` -- one closed-loop run as ``softloop run`` makes it (its own ``fw_emu`` and
  simulator), on a robot file with parameters set or scaled (``set`` / ``scale``:
  :func:`host.hil_sim.overrides.robot_with_overrides`, the copy written into the folder);
- :func:`deepc_table_point` -- one seed of ``softloop experiment deepc-table``;
- :func:`rom_sweep_point` -- one fit of ``softloop experiment rom-sweep``.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

__all__ = ["check_params", "run_point", "deepc_table_point", "rom_sweep_point", "file_sha256"]


def check_params(target: str, params: dict) -> None:
    """Refuse a parameter ``target`` does not take, or one of the wrong type, naming it."""
    from host.sweep.errors import SweepError
    from host.sweep.points import PARAMS

    known = PARAMS.get(target)
    if known is None:
        return
    for k, v in params.items():
        if k not in known:
            raise SweepError(f"{target} takes no parameter {k!r} (it takes {', '.join(sorted(known))})")
        if not type_ok(v, known[k]):
            raise SweepError(f"{target} parameter {k!r} must be {type_name(known[k])}, got {v!r}")


def type_ok(v, want) -> bool:
    if want is float:
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    if want is int:
        return isinstance(v, int) and not isinstance(v, bool)
    return isinstance(v, want)


def type_name(want) -> str:
    return {float: "a number", int: "a whole number", str: "a string", bool: "true or false",
            dict: "a table of dotted robot-file keys"}.get(want, str(want))


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


# ------------------------------------------------------------------ a closed-loop run

def run_point(params: dict, out_dir: Path) -> dict:
    """One ``softloop run`` in ``out_dir``: parameters ``robot`` (name or TOML path, default
    planar_arm), ``set`` / ``scale`` (robot-file overrides by dotted key), ``duration_s`` (default
    10; a predictive run: its own default), ``seed`` (0), ``link`` (serial-socket),
    ``controller`` (pressure; deepc / rom-mpc with ``model`` and ``header`` as ``softloop run
    --controller``, ``period_s`` 100, ``baseline`` true), ``can_log`` (true: ``can.log``),
    ``plot`` (true). Writes ``log.csv``, ``metrics.json``, the plot, the CAN trace (a predictive
    run: what :func:`host.loop.predictive.run_tracking` writes) and the robot file it ran on;
    returns the run's metrics (with ``tip_end_mm``, the simulated tip's last position in mm, for
    a pressure run)."""
    from host.sweep.errors import SweepError

    check_params("run", params)
    out = Path(out_dir)
    robot = params.get("robot", "planar_arm")
    if params.get("set") or params.get("scale"):
        from host.hil_sim.overrides import robot_with_overrides

        robot = str(robot_with_overrides(robot, out, set=params.get("set"), scale=params.get("scale")))
    controller = params.get("controller", "pressure")
    link = params.get("link", "serial-socket")
    seed = int(params.get("seed", 0))
    duration = params.get("duration_s")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise SweepError(f"run parameter 'duration_s' must be a positive number of seconds, got {duration}")
    can_log = str(out / "can.log") if params.get("can_log", True) else None
    if controller == "pressure":
        for k in ("model", "header", "period_s", "baseline"):
            if k in params:
                raise SweepError(f"run parameter {k!r} is for a predictive controller (controller deepc or rom-mpc)")
        return _pressure_run(robot, link, 10.0 if duration is None else float(duration), seed, can_log,
                             bool(params.get("plot", True)), out)
    if controller not in ("deepc", "rom-mpc"):
        raise SweepError(f"run parameter 'controller' must be pressure, deepc or rom-mpc, got {controller!r}")
    return _predictive_run(robot, link, controller, params, duration, seed, can_log, out)


def _pressure_run(robot, link, duration, seed, can_log, plot, out: Path) -> dict:
    from host import fileio
    from host.hil_sim.robot_config import load_robot
    from host.loop.runner import RunConfig, plot_run, run_hil, write_json, write_log_csv
    from host.loop.mcap_log import write_result_mcap

    cfg = load_robot(robot)
    kind = "position" if getattr(cfg.robot, "actuator", "pneumatic") == "motor" else "pressure"
    res = run_hil(RunConfig(robot=robot, link=link, duration_s=duration, seed=seed, progress=False, can_log=can_log))
    m = dict(res.metrics)
    tips = [k for k in res.log if k.startswith("tip_")]
    if tips and res.log[tips[0]]:
        m["tip_end_mm"] = [float(res.log[k][-1]) * 1e3 for k in tips]
    png = "position.png" if kind == "position" else "pressure.png"
    m["files"] = {"log": str(out / "log.csv"), "mcap": str(out / "run.mcap"), "metrics": str(out / "metrics.json")}
    if plot:
        m["files"]["plot"] = str(out / png)
    if can_log is not None:
        m["files"]["can_log"] = can_log
    if robot != cfg.robot.name:
        m["files"]["robot"] = str(robot)
    writers = {"log.csv": lambda p: write_log_csv(res.log, p), "run.mcap": lambda p: write_result_mcap(p, res, cfg)}
    if plot:
        writers[png] = lambda p: plot_run(res.log, len(cfg.rods) if kind == "position" else len(cfg.chambers), p, f"{cfg.robot.name}: HIL {kind} run over {link}",
                                          robot=cfg.robot.name, controller=kind)
    writers["metrics.json"] = lambda p: write_json(m, p)
    fileio.write_results(out, writers, "run's log, plot and metrics")
    return m


def _predictive_run(robot, link, controller, params, duration, seed, can_log, out: Path) -> dict:
    from host.learn.model import load_artifact
    from host.loop.predictive import require_hash, run_tracking
    from host.sweep.errors import SweepError

    model, header = params.get("model"), params.get("header")
    for what, path in (("model", model), ("header", header)):
        if not path or not Path(path).is_file():
            raise SweepError(f"a {controller} run needs parameter {what!r}: the {'model artifact' if what == 'model' else 'model header'} "
                             f"file (softloop train / codegen), got {path!r}")
    art = load_artifact(model)
    kind = art["meta"].get("kind")
    if kind != controller.replace("-", "_"):
        raise SweepError(f"controller {controller} but {model} is a {kind} model")
    require_hash(art["meta"], model)
    m = run_tracking(robot, link, header, art["meta"], duration_s=duration,
                     period_s=float(params.get("period_s", 100.0)), seed=seed,
                     baseline=bool(params.get("baseline", True)), progress=False, out=out,
                     can_log=None if can_log is None else Path(can_log))
    return m


# ------------------------------------------------------------------ one seed of the DeePC table

def deepc_table_point(params: dict, out_dir: Path) -> dict:
    """One seed of ``softloop experiment deepc-table`` (new babbling, identification record,
    sweep and run noise) in ``out_dir``: parameters ``seed`` (0), ``quick`` (false), ``link``
    (serial-socket). Returns its rows, goal, files and wall time, as ``deepc_table.json`` holds
    them."""
    from host.experiments.deepc_table import run_deepc_table
    from host.jsonout import to_jsonable

    check_params("deepc-table", params)
    res = run_deepc_table(out_dir, quick=bool(params.get("quick", False)), seed=int(params.get("seed", 0)),
                          link=params.get("link", "serial-socket"), progress=True)
    keep = {k: res.get(k) for k in ("rows", "goal", "paths", "reference", "tracking_from_s", "wall_s")}
    return to_jsonable(keep, "deepc-table")


# ------------------------------------------------------------------ one fit of the ROM sweep

def rom_sweep_point(params: dict, out_dir: Path) -> dict:
    """One fit of the ROM sweep on the dataset file ``dataset``: ``method`` (era, dmdc, opinf,
    lopinf) at rank ``r``, or at ``fraction_rank`` (6) on the first ``fraction`` of each training
    trial; ``horizon`` (steps, default 1 s) and ``stride`` (5) as :func:`host.learn.sweep.rom_sweep`;
    ``dataset_sha256`` (optional) must match the file, so a resumed sweep never reuses fits of
    other data. Returns {"rmse" (None: refused), "reason", "train_samples", "horizon_steps",
    "horizon_s", "units"}."""
    from host.learn.datasets import load_dataset
    from host.learn.sweep import SWEEP_METHODS, rom_point
    from host.sweep.errors import SweepError

    check_params("rom-sweep", params)
    path = params.get("dataset")
    if not path:
        raise SweepError("a rom-sweep point needs parameter 'dataset' (a dataset file)")
    want = params.get("dataset_sha256")
    if want is not None and file_sha256(path) != want:
        raise SweepError(f"{path} changed since the sweep was planned (its SHA-256 differs)")
    method = params.get("method")
    if method not in SWEEP_METHODS:
        raise SweepError(f"rom-sweep parameter 'method' must be one of {', '.join(SWEEP_METHODS)}, got {method!r}")
    return rom_point(load_dataset(path), method, r=params.get("r"), fraction=params.get("fraction"),
                     fraction_rank=params.get("fraction_rank", 6), horizon=params.get("horizon"),
                     stride=params.get("stride", 5))
