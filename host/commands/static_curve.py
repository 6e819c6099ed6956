"""``softloop static-curve``: the quasi-static curve a one-input arm settles on, measured through
the firmware, for the sine reference of ``softloop train deepc --static-curve``."""

from __future__ import annotations

import json

from host.errors import SoftLoopError
from host.jsonout import dumps as json_dumps
from host.learn.errors import DataError

__all__ = ["cmd_static_curve", "read_static_curve"]


def cmd_static_curve(args) -> int:
    from host.control.reference import workspace_from_data, with_static_curve
    from host.fileio import atomic_write_text, check_target
    from host.learn.datasets import load_dataset
    from host.loop.sweep import static_sweep

    if args.out.suffix != ".json":
        raise SoftLoopError(f"the static curve is written as JSON (got --out {args.out})")
    check_target(args.out)
    ds = load_dataset(args.dataset)
    if ds.m != 1:
        raise DataError(f"{args.dataset}: a static curve is measured on a one-input arm ({ds.m} inputs in the data)")
    # the input range the babbling data covered: the sinusoid's reference lives there
    ws = workspace_from_data([t.u for t in ds.train], [t.y for t in ds.train], ds.output_names)
    lo, hi = float(ws["u_min"][0]), float(ws["u_max"][0])
    print(f"static sweep of {ds.robot} through the firmware: {args.levels} levels over [{lo / 1e3:.1f}, "
          f"{hi / 1e3:.1f}] kPa up and down, {args.settle:g} s to settle and {args.average:g} s averaged at each",
          flush=True)
    sweep = static_sweep(ds.robot, u_range=(lo, hi), levels=args.levels, settle_s=args.settle,
                         average_s=args.average, link=args.link, seed=args.seed, progress=not args.no_progress)
    with_static_curve(ws, sweep)  # refuses a sweep that is not single-valued in z or misses the range
    sweep["dataset"] = str(args.dataset)
    sweep["seed"] = int(args.seed)
    atomic_write_text(args.out, json_dumps(sweep, indent=1))
    print(f"wrote {args.out}: {len(sweep['u'])} settled points (train deepc --static-curve {args.out})")
    return 0


def read_static_curve(path) -> dict:
    """A static curve written by ``softloop static-curve``, refused with a clear error when it is not one."""
    try:
        with open(path, encoding="utf-8") as f:
            sweep = json.load(f)
    except FileNotFoundError:
        raise DataError(f"{path}: no such static curve (softloop static-curve writes one)") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DataError(f"{path}: not a static curve (not JSON: {e})") from None
    if not isinstance(sweep, dict) or "u" not in sweep or "y" not in sweep:
        raise DataError(f"{path}: not a static curve (softloop static-curve writes one with 'u' and 'y')")
    return sweep
