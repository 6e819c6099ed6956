"""A sweep's spec (TOML) -> the points to run.

::

    target = "run"                  # run, deepc-table, rom-sweep, robustness, or module:function
    out = "out/sweep-tip-mass"      # optional (--out wins); relative to the current folder
    retries = 1                     # optional: runs of a failed point after the first (default 1)
    columns = ["settle_time_s"]     # optional: the metrics the table shows (dotted names)

    [fixed]                         # parameters every point takes
    robot = "planar_arm"
    duration_s = 1.0
    [fixed.set]                     # robot-file values every point sets (dotted keys, quoted)
    "mocap.noise_m" = 0.0005

    [grid]                          # every combination of these values
    seed = [0, 1]
    "set.arm.tip_mass_kg" = [0.0, 0.03]    # a robot-file value set per point
    "scale.mocap.noise_m" = [1.0, 3.0]     # a robot-file value multiplied per point

    [random]                        # and/or: n points drawn with their own seed
    n = 8
    seed = 0
    [random.uniform]                # a number from [low, high] (a whole number if both are)
    "scale.arm.youngs_modulus_pa" = [0.7, 1.4]
    [random.choice]                 # one of the values, each as likely
    period_s = [60.0, 100.0]

With both ``[grid]`` and ``[random]`` every grid combination runs with every random draw;
with neither, the sweep is the one point of ``[fixed]``. A ``set.KEY`` / ``scale.KEY`` axis goes
into the point's ``set`` / ``scale`` table (the robot-file overrides of
:func:`host.hil_sim.overrides.robot_with_overrides`). The points come in order: the grid's last
axis changes fastest, the random draws within each grid combination.

A spec is refused before anything runs, with a one-line error naming the key: an unknown
target or top-level key, an empty axis, a value of the wrong type for the target
(:data:`host.sweep.points.PARAMS`), a parameter given twice, or a robot-file key the robot does
not have (each robot / override combination is checked with the robot loader).
"""

from __future__ import annotations

import itertools
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from host.sweep.errors import SweepError

__all__ = ["SweepSpec", "load_spec", "parse_spec", "expand"]

_TOP = ("target", "out", "retries", "columns", "fixed", "grid", "random")
_RANDOM = ("n", "seed", "uniform", "choice")


@dataclass
class SweepSpec:
    target: str
    points: list[dict]
    out: str | None = None
    retries: int = 1
    columns: list[str] | None = None
    source: str = ""
    axes: list[str] = field(default_factory=list)


def load_spec(path) -> SweepSpec:
    """Read and check the spec file at ``path`` (see the module's docstring)."""
    try:
        import tomllib
    except ImportError:  # pragma: no cover - Python < 3.11
        import tomli as tomllib
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SweepError(f"no sweep spec at {path}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SweepError(f"cannot read the sweep spec {path}: {e}") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SweepError(f"{path}: not valid TOML: {e}") from None
    return parse_spec(doc, source=str(path))


def _err(source: str, where: str, msg: str) -> SweepError:
    return SweepError(f"{source}: {where}: {msg}" if source else f"{where}: {msg}")


def _split(key: str):
    """A parameter name -> ("set" | "scale" | None, name)."""
    for kind in ("set", "scale"):
        if key.startswith(kind + "."):
            return kind, key[len(kind) + 1:]
    return None, key


def _place(point: dict, key: str, value, where: str, source: str) -> None:
    kind, name = _split(key)
    if kind is None:
        if key in point:
            raise _err(source, where, f"parameter {key!r} is given twice (in [fixed] and an axis, or two axes)")
        point[key] = value
        return
    if not name:
        raise _err(source, where, f"{key!r} names no robot-file key (expected e.g. {kind}.arm.tip_mass_kg)")
    table = point.setdefault(kind, {})
    if not isinstance(table, dict):
        raise _err(source, where, f"{kind} must be a table of dotted robot-file keys")
    if name in table:
        raise _err(source, where, f"robot-file key {kind}.{name} is given twice")
    table[name] = value


def parse_spec(doc: dict, source: str = "") -> SweepSpec:
    """A parsed TOML document -> a :class:`SweepSpec` with its points (refused with one line
    naming the key where it is wrong)."""
    from host.sweep.points import POINTS, PARAMS, resolve

    for k in doc:
        if k not in _TOP:
            raise _err(source, k, f"unknown key (a spec has {', '.join(_TOP)})")
    target = doc.get("target")
    if not isinstance(target, str) or not target:
        raise _err(source, "target", f"give the sweep's target: one of {', '.join(POINTS)} or module:function")
    try:
        resolve(target)
    except SweepError as e:
        raise _err(source, "target", str(e)) from None
    out = doc.get("out")
    if out is not None and (not isinstance(out, str) or not out):
        raise _err(source, "out", f"must be a folder path (a string), got {out!r}")
    retries = doc.get("retries", 1)
    if not isinstance(retries, int) or isinstance(retries, bool) or retries < 0:
        raise _err(source, "retries", f"must be a whole number >= 0, got {retries!r}")
    columns = doc.get("columns")
    if columns is not None and (not isinstance(columns, list) or not all(isinstance(c, str) for c in columns)):
        raise _err(source, "columns", "must be a list of metric names (strings)")
    fixed = doc.get("fixed", {})
    if not isinstance(fixed, dict):
        raise _err(source, "fixed", "must be a table of parameters")
    base: dict = {}
    for k, v in fixed.items():
        if k in ("set", "scale") and isinstance(v, dict):
            for kk, vv in _dotted(v).items():
                _place(base, f"{k}.{kk}", vv, f"fixed.{k}.{kk}", source)
        else:
            _place(base, k, v, f"fixed.{k}", source)
    axes: list[tuple[str, list]] = []
    grid = doc.get("grid", {})
    if not isinstance(grid, dict):
        raise _err(source, "grid", "must be a table of axes (name = [values])")
    for k, vals in _dotted(grid).items():
        if not isinstance(vals, list):
            raise _err(source, f"grid.{k}", f"an axis is a list of values, got {vals!r}")
        if not vals:
            raise _err(source, f"grid.{k}", "empty axis: give at least one value")
        axes.append((k, vals))
    draws = [{}]
    rnd = doc.get("random")
    if rnd is not None:
        draws = _random(rnd, source)
    combos = [dict(zip([k for k, _ in axes], c)) for c in itertools.product(*[v for _, v in axes])]
    points = []
    known = PARAMS.get(target)
    for combo in combos:
        for draw in draws:
            p = _copy(base)
            for k, v in {**combo, **draw}.items():
                where = f"grid.{k}" if k in combo else f"random.{k}"
                _place(p, k, v, where, source)
            points.append(p)
    if known is not None:
        _check_types(points, known, target, base, dict(axes), draws, source)
    _check_overrides(points, target, source)
    return SweepSpec(target=target, points=points, out=out, retries=retries, columns=columns, source=source,
                     axes=[k for k, _ in axes] + (sorted(draws[0]) if rnd is not None else []))


def _dotted(d: dict, prefix: str = "") -> dict:
    """A table's keys as dotted names: ``set.arm.tip_mass_kg = [..]`` unquoted (TOML nests it)
    reads as the quoted ``"set.arm.tip_mass_kg"``."""
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_dotted(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _copy(d: dict) -> dict:
    return {k: dict(v) if isinstance(v, dict) else v for k, v in d.items()}


def _random(rnd, source: str) -> list[dict]:
    import numpy as np

    if not isinstance(rnd, dict):
        raise _err(source, "random", "must be a table (n, seed, [random.uniform], [random.choice])")
    for k in rnd:
        if k not in _RANDOM:
            raise _err(source, f"random.{k}", f"unknown key (random has {', '.join(_RANDOM)})")
    n = rnd.get("n")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise _err(source, "random.n", f"the number of draws, a whole number >= 1, got {n!r}")
    seed = rnd.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise _err(source, "random.seed", f"must be a whole number >= 0, got {seed!r}")
    uni, cho = rnd.get("uniform", {}), rnd.get("choice", {})
    for name, t in (("uniform", uni), ("choice", cho)):
        if not isinstance(t, dict):
            raise _err(source, f"random.{name}", "must be a table of parameters")
    uni, cho = _dotted(uni), _dotted(cho)
    if not uni and not cho:
        raise _err(source, "random", "draws nothing: give [random.uniform] ranges or [random.choice] values")
    for k, v in uni.items():
        num = all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v) \
            if isinstance(v, list) else False
        if not (num and len(v) == 2 and v[0] <= v[1]):
            raise _err(source, f"random.uniform.{k}", f"a range is [low, high] of two numbers, low <= high, got {v!r}")
        if k in cho:
            raise _err(source, f"random.choice.{k}", "is drawn in random.uniform already")
    for k, v in cho.items():
        if not isinstance(v, list):
            raise _err(source, f"random.choice.{k}", f"a list of values to choose from, got {v!r}")
        if not v:
            raise _err(source, f"random.choice.{k}", "empty axis: give at least one value")
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(n):
        d = {}
        for k, (lo, hi) in uni.items():
            if isinstance(lo, int) and isinstance(hi, int):
                d[k] = int(rng.integers(lo, hi + 1))
            else:
                d[k] = float(rng.uniform(lo, hi))
        for k, v in cho.items():
            d[k] = v[int(rng.integers(len(v)))]
        draws.append(d)
    return draws


def _check_types(points, known: dict, target: str, base: dict, axes: dict, draws: list, source: str) -> None:
    from host.sweep.targets import type_name, type_ok

    def where_of(k):
        for kind in ("set", "scale"):
            if k == kind:
                for ax in list(axes) + (list(draws[0]) if draws and draws[0] else []):
                    if ax.startswith(kind + "."):
                        return f"grid.{ax}" if ax in axes else f"random.{ax}"
                return f"fixed.{kind}"
        if k in axes:
            return f"grid.{k}"
        if draws and k in draws[0]:
            return f"random.{k}"
        return f"fixed.{k}"

    for p in points:
        for k, v in p.items():
            if k not in known:
                raise _err(source, where_of(k), f"{target} takes no parameter {k!r} "
                                                f"(it takes {', '.join(sorted(known))})")
            if not type_ok(v, known[k]):
                raise _err(source, where_of(k), f"{target} parameter {k!r} must be {type_name(known[k])}, got {v!r}")
        for kind in ("set", "scale"):
            for kk, vv in (p.get(kind) or {}).items():
                w = f"{kind}.{kk}"
                if kind == "scale" and not (isinstance(vv, (int, float)) and not isinstance(vv, bool)):
                    raise _err(source, w, f"a scale factor is a number, got {vv!r}")


def _check_overrides(points, target: str, source: str) -> None:
    """Every (robot, set, scale) combination through the robot loader, so a key the robot does
    not have (or a value it refuses) stops the sweep before it starts."""
    from host.sweep.points import PARAMS

    known = PARAMS.get(target) or {}
    if "set" not in known and "scale" not in known:
        return
    from host.hil_sim.overrides import robot_with_overrides
    from host.hil_sim.robot_config import RobotConfigError
    from host.jsonout import dumps

    seen = set()
    with tempfile.TemporaryDirectory(prefix="softloop-spec-") as tmp:
        for p in points:
            if not p.get("set") and not p.get("scale"):
                continue
            robot = p.get("robot", "planar_arm")
            key = dumps([robot, p.get("set"), p.get("scale")], sort_keys=True)
            if key in seen:
                continue
            seen.add(key)
            try:
                robot_with_overrides(robot, Path(tmp) / str(len(seen)), set=p.get("set") or None,
                                     scale=p.get("scale") or None)
            except RobotConfigError as e:
                raise _err(source, "robot-file overrides", " ".join(str(e).split())) from None


def expand(spec: SweepSpec) -> list[dict]:
    """The spec's points (a copy)."""
    return [_copy(p) for p in spec.points]
