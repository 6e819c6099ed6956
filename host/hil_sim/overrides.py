"""A robot file with some parameters changed: set or scaled by dotted key, comments kept.

A sweep over plant changes (a stiffer arm, a heavier tip, noisier sensors) runs each point on
its own copy of a robot file::

    path = robot_with_overrides("planar_arm", out_dir,
                                set={"arm.tip_mass_kg": 0.03},
                                scale={"arm.youngs_modulus_pa": 0.7, "mocap.noise_m": 3.0})
    cfg = load_robot(path)

Keys are the robot loader's dotted names (``arm.tip_mass_kg``, ``chambers[1].cap_pa``,
``segments[0].youngs_modulus_pa``); ``[*]`` stands for every element of an array of tables
(``segments[*].youngs_modulus_pa``). ``set`` replaces a value (or adds one the file leaves out,
if the schema knows it); ``scale`` multiplies a number, or each number of an array, by a factor.
The copy keeps the file's comments and layout (tomlkit), is written whole
(:func:`host.fileio.atomic_write_text`) as ``out_dir/<robot>.toml`` and only after the robot
loader accepted it: a value the loader refuses raises its :class:`RobotConfigError` (naming the
key and the line) and leaves no file. A key that is not in the file (and, for ``set``, not in
the schema either) is refused naming it, as is scaling something that is not a number.
"""

from __future__ import annotations

import difflib
import math
import numbers
import re
import tempfile
from pathlib import Path
from typing import Any

import tomlkit
import tomlkit.items

from host.fileio import atomic_write_text
from host.hil_sim.robot_config import RobotConfigError, _resolve, load_robot

__all__ = ["OverrideError", "robot_with_overrides", "parse_key"]

_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_\-]*)(?:\[(\d+|\*)\])?$")


class OverrideError(RobotConfigError):
    """An override names a key the robot file does not have, or scales something that is not a
    number (``parameter`` is the key as given)."""


def parse_key(key: str) -> list[tuple[str, int | str | None]]:
    """``"chambers[1].cap_pa"`` -> ``[("chambers", 1), ("cap_pa", None)]``; ``[*]`` -> ``"*"``."""
    if not isinstance(key, str) or not key:
        raise OverrideError(f"override key {key!r}: not a dotted parameter name", parameter=str(key))
    parts = []
    for piece in key.split("."):
        m = _PART.match(piece)
        if not m:
            raise OverrideError(f"override key {key!r}: {piece!r} is not a parameter name "
                                "(expected e.g. arm.tip_mass_kg or chambers[1].cap_pa)", parameter=key)
        idx = m.group(2)
        parts.append((m.group(1), None if idx is None else ("*" if idx == "*" else int(idx))))
    return parts


def _known_keys(node, prefix: str = "") -> list[str]:
    """Every dotted key of leaf values in a tomlkit document (for suggestions)."""
    out = []
    if isinstance(node, (tomlkit.items.AoT, list)) and node and all(isinstance(x, dict) for x in node):
        for i, item in enumerate(node):
            out += _known_keys(item, f"{prefix}[{i}]")
        return out
    if isinstance(node, dict):
        for k, v in node.items():
            out += _known_keys(v, f"{prefix}.{k}" if prefix else str(k))
        return out
    return [prefix]


def _unknown(key: str, doc, robot: str, why: str = "") -> OverrideError:
    close = difflib.get_close_matches(key, _known_keys(doc), n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]}?)" if close else ""
    return OverrideError(f"{robot}: unknown key {key}{why}{hint}", parameter=key)


def _targets(doc, key: str, robot: str, *, create: bool) -> list[tuple[Any, str, str]]:
    """(container, leaf name, concrete dotted key) for every value ``key`` names."""
    parts = parse_key(key)
    nodes: list[tuple[Any, str]] = [(doc, "")]
    for depth, (name, idx) in enumerate(parts):
        last = depth == len(parts) - 1
        nxt = []
        for node, at in nodes:
            here = f"{at}.{name}" if at else name
            if not isinstance(node, dict):
                raise _unknown(key, doc, robot, f": {at} is a value, not a table")
            if last and idx is None:
                if name not in node and not create:
                    raise _unknown(key, doc, robot, " (scale needs a value in the file)")
                if name in node and isinstance(node[name], dict):
                    raise OverrideError(f"{robot}: {here} is a table, not a value: name one of its "
                                        "parameters", parameter=key)
                nxt.append((node, name, here))
                continue
            if name not in node:
                raise _unknown(key, doc, robot)
            child = node[name]
            if idx is None:
                nxt.append((child, here))
                continue
            if not isinstance(child, (list, tomlkit.items.AoT)):
                raise _unknown(key, doc, robot, f": {here} is not an array")
            if idx == "*":
                picks = list(range(len(child)))
            elif idx < len(child):
                picks = [idx]
            else:
                raise _unknown(key, doc, robot, f": {here} has {len(child)} elements")
            if last:
                raise OverrideError(f"{robot}: {key}: name a parameter of an array element, or "
                                    "the array itself without an index", parameter=key)
            nxt += [(child[i], f"{here}[{i}]") for i in picks]
        nodes = nxt
    return nodes  # type: ignore[return-value]


def _plain(value, key: str):
    """A value tomlkit can write: numpy scalars/arrays -> Python, tuples -> lists."""
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        value = value.tolist()
    if isinstance(value, tuple):
        value = list(value)
    if isinstance(value, list):
        return [_plain(v, key) for v in value]
    if isinstance(value, (bool, int, float, str)):
        return value
    raise OverrideError(f"override {key}: cannot write {type(value)} into a TOML file", parameter=key)


def _number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _scaled(old, factor: float, key: str, robot: str):
    if _number(old):
        new = old * factor
        if isinstance(old, int) and isinstance(factor, int):
            return int(new)
        return float(f"{new:.12g}")  # 0.0006, not 0.0006000000000000001 (12 digits: exact enough)
    if isinstance(old, list) and old and all(_number(x) or isinstance(x, list) for x in old):
        return [_scaled(x, factor, key, robot) for x in old]
    raise OverrideError(f"{robot}: cannot scale {key}: it is {type(old).__name__} "
                        f"{old!r}, not a number or an array of numbers", parameter=key)


def robot_with_overrides(robot: str | Path, out_dir: Path, set: dict | None = None,
                         scale: dict | None = None) -> Path:
    """Write a copy of a robot file with parameters set and/or scaled; returns its path.

    Parameters
    ----------
    robot : str or Path
        A robot name of ``host/hil_sim/robots`` (``"planar_arm"``) or a TOML path.
    out_dir : Path
        The folder the copy goes into, as ``<robot>.toml`` (created if missing).
    set : dict, optional
        Dotted key -> new value (a number, string, bool or array; numpy values are accepted).
    scale : dict, optional
        Dotted key -> factor: the file's number (or each number of an array) times the factor.
        A key in both is set first, then scaled.

    Raises
    ------
    OverrideError
        A key the file does not have (``set`` may add a parameter the schema knows), a key that
        names a table, or scaling a value that is not numeric; the message names the key.
    RobotConfigError
        The changed file is refused by the robot loader (a non-physical value, ...): its
        message names the parameter and line. No file is written then.
    """
    src = _resolve(robot)
    load_robot(src)                                  # the original must be a valid robot file
    text = src.read_text(encoding="utf-8")
    doc = tomlkit.parse(text)
    name = src.stem
    out_dir = Path(out_dir)
    out = out_dir / f"{name}.toml"
    if out.resolve() == src.resolve():
        raise OverrideError(f"{robot}: the copy would overwrite the robot file itself ({src}): "
                            "choose another out_dir", path=str(src))
    added = []
    for key, value in (set or {}).items():
        value = _plain(value, key)
        for node, leaf, at in _targets(doc, key, name, create=True):
            if leaf not in node:
                added.append(at)
            node[leaf] = value
    for key, factor in (scale or {}).items():
        if not _number(factor) or not math.isfinite(float(factor)):
            raise OverrideError(f"{name}: scale factor of {key} must be a finite number (got {factor!r})",
                                parameter=key)
        factor = _plain(factor, key)
        for node, leaf, at in _targets(doc, key, name, create=False):
            old = node[leaf]
            old = old.unwrap() if hasattr(old, "unwrap") else old
            node[leaf] = _scaled(old, factor, key, name)
    new_text = tomlkit.dumps(doc)
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_dir, prefix=".override-") as tmp:
        trial = Path(tmp) / out.name
        trial.write_text(new_text, encoding="utf-8")
        try:
            load_robot(trial)
        except RobotConfigError as exc:
            if exc.parameter in added:               # a parameter the schema does not know
                hint = re.search(r"\(did you mean [^)]*\)", str(exc))
                raise OverrideError(f"{name}: unknown key {exc.parameter}"
                                    + (f" {hint.group(0)}" if hint else ""),
                                    parameter=exc.parameter) from None
            raise RobotConfigError(f"override of {name}: {exc}", path=str(out), line=exc.line,
                                   parameter=exc.parameter) from None
    atomic_write_text(out, new_text)
    return out
