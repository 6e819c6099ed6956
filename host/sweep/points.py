"""The point functions a sweep can run, by name: ``POINTS[target] = "module:function"``.

A point function is ``fn(params: dict, out_dir: Path) -> dict``: it runs one point of a sweep
(a complete closed-loop run with its own ``fw_emu`` and simulator, or one fit) from the point's
parameters, writes its own files under ``out_dir`` (a folder per point that the engine makes)
and returns the point's metrics (JSON-able: :func:`host.jsonout.dumps` writes them). An
exception is a failed point. The module is imported only in the worker that runs the point.

A target may also be given as ``"module:function"`` itself (any importable function with that
signature), e.g. for a study of one's own.

``PARAMS[target]`` names each parameter a target takes and its type (``float`` also takes an
int; ``dict`` is a table of dotted robot-file keys: ``set`` / ``scale`` of
:func:`host.hil_sim.overrides.robot_with_overrides`); a spec giving a parameter it does not
name, or one of the wrong type, is refused before any point runs. A target without an entry
(a ``module:function`` one) is not checked. ``COLUMNS[target]``: the metrics its table shows by
default (every scalar metric where absent).
"""

from __future__ import annotations

__all__ = ["POINTS", "PARAMS", "COLUMNS", "resolve"]

POINTS: dict[str, str] = {
    "run": "host.sweep.targets:run_point",
    "deepc-table": "host.sweep.targets:deepc_table_point",
    "rom-sweep": "host.sweep.targets:rom_sweep_point",
    "robustness": "host.experiments.robustness:robustness_point",
}

#: parameter -> type (or a tuple of types) per target; see the module's docstring
PARAMS: dict[str, dict[str, type | tuple]] = {
    # a closed-loop run: softloop run's pressure run, or a predictive run (controller deepc /
    # rom-mpc with model + header, as softloop run --controller)
    "run": {"robot": str, "duration_s": float, "seed": int, "link": str, "controller": str,
            "model": str, "header": str, "period_s": float, "baseline": bool, "can_log": bool,
            "plot": bool, "set": dict, "scale": dict},
    # one seed of softloop experiment deepc-table
    "deepc-table": {"seed": int, "quick": bool, "link": str},
    # one fit of the ROM sweep: method at rank r, or at fraction_rank on a fraction of the data
    "rom-sweep": {"dataset": str, "method": str, "r": int, "fraction": float, "fraction_rank": int,
                  "horizon": int, "stride": int, "dataset_sha256": str},
    # one cell x controller of softloop experiment robustness (prepared: its trained models' folder)
    "robustness": {"controller": str, "stiffness": float, "payload_kg": float, "noise": float,
                   "prepared": str, "seed": int, "link": str,
                   "floor_levels": int, "floor_settle_s": float, "floor_average_s": float},
}

#: the metrics each target's table shows (dotted names into the metrics)
COLUMNS: dict[str, list[str]] = {
    "run": ["mean_tracking_error_mm", "max_tracking_error_mm", "settle_time_s", "pressure_rmse_kpa",
            "max_pressure_kpa", "tip_end_mm", "final_state", "real_time_factor", "wall_s"],
    "deepc-table": ["goal.ratio", "goal.met", "wall_s"],
    "rom-sweep": ["rmse", "train_samples", "reason"],
    "robustness": ["mean_error_mm", "mean_error_settled_mm", "max_error_mm", "static_offset_mm", "outcome",
                   "wall_s"],
}


def resolve(target: str) -> str:
    """The ``"module:function"`` of ``target`` (a registered name, or such a string itself);
    raises :class:`~host.sweep.engine.SweepError` naming the target otherwise."""
    from host.sweep.errors import SweepError

    if target in POINTS:
        spec = POINTS[target]
    elif isinstance(target, str) and target.count(":") == 1 and all(target.split(":")):
        spec = target
    else:
        raise SweepError(f"unknown sweep target {target!r}: one of {', '.join(POINTS)} or module:function")
    import importlib.util

    mod = spec.split(":")[0]
    try:
        found = importlib.util.find_spec(mod) is not None
    except (ImportError, ValueError):
        found = False
    if not found:
        raise SweepError(f"sweep target {target!r}: no module {mod} to import")
    return spec
