"""Robot descriptions for the HIL simulator: TOML file -> validated, frozen dataclasses.

A robot is one TOML file in ``host/hil_sim/robots/`` (or anywhere, given by path). Every value is
SI (Pa, m, s, kg, K); pressures are gauge unless the name says ``atmosphere``. The loader refuses,
with a :class:`RobotConfigError` that names the parameter (dotted, e.g. ``arm.youngs_modulus_pa``)
and the line of the file where it is (or where its table starts, when it is missing):

- a missing required parameter or table,
- an unknown parameter or table (a typo; the message suggests the closest known name),
- a wrong type (a string where a number belongs, a float where an integer belongs, ...),
- a non-finite or non-physical value (negative stiffness, zero mass, length or volume, ...),
- an inconsistent set (a chamber's cap above the sensor range, its set-point limit above its cap,
  a PWM minimum pulse longer than the period, ...).

Example::

    cfg = load_robot("planar_arm")
    cfg.arm.bending_stiffness_nm2      # E*I, N m^2
    cfg.chambers[0].cap_pa

Sections (see ``robots/planar_arm.toml`` for every parameter, its unit and source):
``[robot]``, ``[arm]``, ``[pneumatics]`` with ``[pneumatics.inlet_valve]`` and
``[pneumatics.exhaust_valve]``, ``[[chambers]]``, ``[sensor]``, ``[mocap]``, ``[board]`` with
``[board.pid]``, ``[sim]``.
"""

from __future__ import annotations

import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from host.errors import SoftLoopError

__all__ = [
    "RobotConfigError",
    "RobotInfo",
    "ArmConfig",
    "ValveConfig",
    "PneumaticsConfig",
    "ChamberConfig",
    "SensorConfig",
    "MocapConfig",
    "PidConfig",
    "BoardConfig",
    "SimConfig",
    "RobotConfig",
    "ROBOTS_DIR",
    "load_robot",
    "list_robots",
]

ROBOTS_DIR = Path(__file__).resolve().parent / "robots"


class RobotConfigError(SoftLoopError):
    """A robot file is missing, malformed, or describes a non-physical robot.

    Attributes
    ----------
    path : str
        The file (as given or resolved).
    line : int or None
        1-based line of the offending parameter (or of its table when it is missing).
    parameter : str or None
        Dotted parameter name, e.g. ``"arm.youngs_modulus_pa"`` or ``"chambers[1].cap_pa"``.
    """

    def __init__(self, message: str, *, path: str = "", line: int | None = None,
                 parameter: str | None = None):
        super().__init__(message)
        self.path = path
        self.line = line
        self.parameter = parameter


# --------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class RobotInfo:
    name: str
    description: str
    inputs: tuple[str, ...]   # actuated chambers (names from [[chambers]]), in input order
    outputs: tuple[str, ...]  # measured outputs, e.g. ("tip_x", "tip_z")


@dataclass(frozen=True)
class ArmConfig:
    length_m: float
    n_links: int
    width_m: float            # along y (out of the bending plane)
    thickness_m: float        # along x (in the bending plane)
    second_moment_m4: float   # I about the bending axis; w*t^3/12 unless given
    youngs_modulus_pa: float
    mass_kg: float            # distributed mass of the arm (tip mass excluded)
    tip_mass_kg: float        # lumped at the tip (end cap, mocap marker)
    damping_ratio: float      # of the first bending mode, realised as mass-proportional damping
    joint_damping_nms_per_rad: float  # material (Kelvin-Voigt) damping at each joint

    @property
    def bending_stiffness_nm2(self) -> float:
        """E*I in N m^2."""
        return self.youngs_modulus_pa * self.second_moment_m4

    @property
    def link_length_m(self) -> float:
        return self.length_m / self.n_links

    @property
    def joint_stiffness_nm_per_rad(self) -> float:
        """Beam-theory joint stiffness k = E*I / l_link."""
        return self.bending_stiffness_nm2 / self.link_length_m


@dataclass(frozen=True)
class ValveConfig:
    sonic_conductance_m3_per_s_pa: float  # ISO 6358 C (1 dm^3/(s bar) = 1e-8 m^3/(s Pa))
    critical_pressure_ratio: float        # ISO 6358 b


@dataclass(frozen=True)
class PneumaticsConfig:
    supply_pa: float                 # gauge
    atmosphere_pa: float             # absolute
    temperature_k: float
    polytropic_index: float          # 1.0 = isothermal chamber gas
    chamber_volume_m3: float         # V0 at 0 Pa gauge
    chamber_compliance_m3_per_pa: float  # dV/dp
    bending_moment_nm_per_pa: float  # blocked moment per Pa of chamber pressure
    inlet_valve: ValveConfig
    exhaust_valve: ValveConfig


@dataclass(frozen=True)
class ChamberConfig:
    name: str
    side: int                  # +1: bends the arm toward +x, -1: toward -x
    cap_pa: float              # hard cap (the firmware supervisor vents and faults above it)
    setpoint_max_pa: float     # set-points are clamped to this
    joints: tuple[int, int]    # first, last joint the chamber spans (inclusive)


@dataclass(frozen=True)
class SensorConfig:
    model: str
    p_max_pa: float            # gauge pressure at the v_max_frac output
    adc_bits: int
    v_min_frac: float          # output at 0 Pa, fraction of the (ratiometric) supply
    v_max_frac: float          # output at p_max_pa
    noise_pa: float            # standard deviation of the Gaussian pressure noise

    @property
    def full_scale_counts(self) -> int:
        return (1 << self.adc_bits) - 1

    @property
    def pa_per_count(self) -> float:
        """Quantisation step p_max / ((v_max - v_min) * (2**bits - 1))."""
        return self.p_max_pa / ((self.v_max_frac - self.v_min_frac) * self.full_scale_counts)


@dataclass(frozen=True)
class MocapConfig:
    rate_hz: float
    noise_m: float


@dataclass(frozen=True)
class PidConfig:
    kp: float               # duty per Pa
    ki: float               # duty per (Pa s)
    kd: float               # duty per (Pa/s)
    d_filter_tau_s: float


@dataclass(frozen=True)
class BoardConfig:
    pwm_period_s: float
    min_pulse_s: float
    dead_band: float
    heartbeat_timeout_ms: int
    pid: PidConfig


@dataclass(frozen=True)
class SimConfig:
    dt_s: float
    max_substep_s: float        # longest pneumatic integration sub-step
    gravity_m_s2: float
    max_joint_angle_rad: float  # sanity limit: beyond it the simulation is declared unstable


class LocatedConfig:
    """Mixin of a loaded robot: errors about a parameter located at its line in the source file
    (needs ``source`` and ``lines``: dotted parameter -> line)."""

    def line_of(self, parameter: str) -> int | None:
        """Line of ``parameter`` (dotted) in the source file, or of its table; None if unknown."""
        while parameter:
            if parameter in self.lines:
                return self.lines[parameter]
            parameter = parameter.rpartition(".")[0]
        return None

    def error(self, parameter: str, problem: str) -> RobotConfigError:
        """A RobotConfigError about ``parameter`` located in this config's source file."""
        return _error(self.source, self.line_of(parameter), parameter, problem)


@dataclass(frozen=True)
class RobotConfig(LocatedConfig):
    robot: RobotInfo
    arm: ArmConfig
    pneumatics: PneumaticsConfig
    chambers: tuple[ChamberConfig, ...]
    sensor: SensorConfig
    mocap: MocapConfig
    board: BoardConfig
    sim: SimConfig
    source: str = field(default="", compare=False)
    # dotted parameter -> line in the source file (for error messages raised later)
    lines: dict[str, int] = field(default_factory=dict, compare=False, repr=False, hash=False)

    @property
    def n_chambers(self) -> int:
        return len(self.chambers)



# --------------------------------------------------------------------------- schema

_Check = Callable[[Any], "str | None"]


def _gt(lo: float) -> _Check:
    return lambda v: None if v > lo else f"must be > {lo:g}"


def _ge(lo: float) -> _Check:
    return lambda v: None if v >= lo else f"must be >= {lo:g}"


def _in(lo: float, hi: float, lo_open: bool = False, hi_open: bool = False) -> _Check:
    def check(v):
        ok_lo = v > lo if lo_open else v >= lo
        ok_hi = v < hi if hi_open else v <= hi
        if ok_lo and ok_hi:
            return None
        return f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    return check


def _one_of(*allowed) -> _Check:
    return lambda v: None if v in allowed else f"must be one of {', '.join(map(str, allowed))}"


def _nonempty(v) -> str | None:
    return None if len(v) > 0 else "must not be empty"


@dataclass(frozen=True)
class _P:
    """One parameter: type ('float', 'int', 'str', 'strlist', 'intpair'), check, default."""
    kind: str
    check: _Check | None = None
    required: bool = True
    default: Any = None


_FLOAT_GT0 = _P("float", _gt(0))
_FLOAT_GE0 = _P("float", _ge(0))

_SCHEMA: dict[str, dict[str, _P]] = {
    "robot": {
        "name": _P("str", _nonempty),
        "description": _P("str", required=False, default=""),
        "inputs": _P("strlist", _nonempty),
        "outputs": _P("strlist", _nonempty),
        "kind": _P("str", _one_of("planar"), required=False, default="planar"),
    },
    "arm": {
        "length_m": _FLOAT_GT0,
        "n_links": _P("int", _in(2, 100)),
        "width_m": _FLOAT_GT0,
        "thickness_m": _FLOAT_GT0,
        "second_moment_m4": _P("float", _gt(0), required=False),
        "youngs_modulus_pa": _FLOAT_GT0,
        "mass_kg": _FLOAT_GT0,
        "tip_mass_kg": _P("float", _ge(0), required=False, default=0.0),
        "damping_ratio": _P("float", _in(0, 2)),
        "joint_damping_nms_per_rad": _FLOAT_GE0,
    },
    "pneumatics": {
        "supply_pa": _FLOAT_GT0,
        "atmosphere_pa": _P("float", _in(1e3, 2e5)),
        "temperature_k": _P("float", _in(200, 400)),
        "polytropic_index": _P("float", _in(1.0, 1.4)),
        "chamber_volume_m3": _FLOAT_GT0,
        "chamber_compliance_m3_per_pa": _FLOAT_GE0,
        "bending_moment_nm_per_pa": _FLOAT_GT0,
    },
    "pneumatics.inlet_valve": {
        "sonic_conductance_m3_per_s_pa": _FLOAT_GT0,
        "critical_pressure_ratio": _P("float", _in(0, 1, lo_open=False, hi_open=True)),
    },
    "pneumatics.exhaust_valve": {
        "sonic_conductance_m3_per_s_pa": _FLOAT_GT0,
        "critical_pressure_ratio": _P("float", _in(0, 1, lo_open=False, hi_open=True)),
    },
    "chambers": {  # array of tables
        "name": _P("str", _nonempty),
        "side": _P("int", _one_of(1, -1)),
        "cap_pa": _FLOAT_GT0,
        "setpoint_max_pa": _FLOAT_GT0,
        "joints": _P("intpair", required=False),
    },
    "sensor": {
        "model": _P("str", required=False, default=""),
        "p_max_pa": _FLOAT_GT0,
        "adc_bits": _P("int", _in(8, 16)),
        "v_min_frac": _P("float", _in(0, 1)),
        "v_max_frac": _P("float", _in(0, 1)),
        "noise_pa": _FLOAT_GE0,
    },
    "mocap": {
        "rate_hz": _FLOAT_GT0,
        "noise_m": _FLOAT_GE0,
    },
    "board": {
        "pwm_period_s": _P("float", _in(0.001, 0.1)),  # the firmware's PWM_PERIOD_S bound (params.c)
        "min_pulse_s": _FLOAT_GE0,
        "dead_band": _P("float", _in(0, 1, hi_open=True)),
        "heartbeat_timeout_ms": _P("int", _in(10, 60000)),
    },
    "board.pid": {
        "kp": _FLOAT_GE0,
        "ki": _FLOAT_GE0,
        "kd": _FLOAT_GE0,
        "d_filter_tau_s": _FLOAT_GE0,
    },
    "sim": {
        "dt_s": _P("float", _in(0, 0.01, lo_open=True)),
        "max_substep_s": _FLOAT_GT0,
        "gravity_m_s2": _FLOAT_GE0,
        "max_joint_angle_rad": _P("float", _in(0, math.pi, lo_open=True)),
    },
}
_ARRAY_TABLES = {"chambers"}
_TOP_TABLES = ("robot", "arm", "pneumatics", "chambers", "sensor", "mocap", "board", "sim")


def _error(path: str, line: int | None, parameter: str, problem: str) -> RobotConfigError:
    where = f"{Path(path).name}:{line}" if line is not None else Path(path).name
    return RobotConfigError(f"{where}: {parameter} {problem}", path=path, line=line,
                            parameter=parameter)


# --------------------------------------------------------------------------- line scanner

_HEADER = re.compile(r"^\s*(\[\[?)\s*([^\[\]]+?)\s*(\]\]?)\s*(#.*)?$")
_KEY = re.compile(r"""^\s*((?:[A-Za-z0-9_\-]+|"[^"]*"|'[^']*')"""
                  r"""(?:\s*\.\s*(?:[A-Za-z0-9_\-]+|"[^"]*"|'[^']*'))*)\s*=""")


def _split_key(raw: str) -> list[str]:
    parts = re.findall(r"""[A-Za-z0-9_\-]+|"[^"]*"|'[^']*'""", raw)
    return [p[1:-1] if p[:1] in "\"'" else p for p in parts]


def _scan_lines(text: str) -> dict[str, int]:
    """Map each table and key to its 1-based line: 'arm', 'arm.length_m', 'chambers[1].cap_pa'.

    A light scanner, not a TOML parser (tomllib has parsed the file already): it tracks table
    headers, arrays of tables and ``key =`` lines, and skips the continuation lines of multi-line
    arrays and strings.
    """
    lines: dict[str, int] = {}
    counters: dict[str, int] = {}
    prefix = ""
    depth = 0           # open brackets/braces of a multi-line value
    in_mlstring = None  # '"""' or "'''" while inside a multi-line string
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw
        if in_mlstring is not None:
            if in_mlstring in line:
                in_mlstring = None
            continue
        if depth > 0:
            depth += _bracket_delta(line)
            continue
        m = _HEADER.match(line)
        if m and len(m.group(1)) == len(m.group(3)):
            name = ".".join(_split_key(m.group(2)))
            if m.group(1) == "[[":
                idx = counters.get(name, -1) + 1
                counters[name] = idx
                prefix = f"{name}[{idx}]"
                lines.setdefault(name, lineno)
            else:
                prefix = name
            lines.setdefault(prefix, lineno)
            continue
        m = _KEY.match(line)
        if m:
            dotted = ".".join(_split_key(m.group(1)))
            full = f"{prefix}.{dotted}" if prefix else dotted
            lines.setdefault(full, lineno)
            rest = line[m.end():]
            for q in ('"""', "'''"):
                if rest.count(q) == 1:
                    in_mlstring = q
                    break
            else:
                depth = max(0, _bracket_delta(rest))
    return lines


def _bracket_delta(s: str) -> int:
    """Net count of [ { minus ] } outside strings and comments."""
    d = 0
    quote = None
    i = 0
    while i < len(s):
        c = s[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 2
                continue
            if c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        elif c == "#":
            break
        elif c in "[{":
            d += 1
        elif c in "]}":
            d -= 1
        i += 1
    return d


# --------------------------------------------------------------------------- loader


class _Reader:
    def __init__(self, path: str, lines: dict[str, int]):
        self.path = path
        self.lines = lines

    def line(self, dotted: str) -> int:
        d = dotted
        while d:
            if d in self.lines:
                return self.lines[d]
            d = d.rpartition(".")[0]
        return 1

    def fail(self, dotted: str, problem: str) -> RobotConfigError:
        return _error(self.path, self.line(dotted), dotted, problem)

    def table(self, data: dict, schema_name: str, dotted: str,
              subtables: tuple[str, ...] = (), schema: dict | None = None) -> dict[str, Any]:
        """Validate one table: unknown keys, missing keys, types, single-value checks."""
        schema = _SCHEMA[schema_name] if schema is None else schema
        known = set(schema) | set(subtables)
        for key in data:
            if key not in known:
                hint = difflib.get_close_matches(key, sorted(known), n=1)
                sugg = f" (did you mean {dotted}.{hint[0]}?)" if hint else \
                    f" (known: {', '.join(sorted(known))})"
                raise self.fail(f"{dotted}.{key}", f"is not a known parameter{sugg}")
        out: dict[str, Any] = {}
        for key, spec in schema.items():
            name = f"{dotted}.{key}"
            if key not in data:
                if spec.required:
                    raise _error(self.path, self.line(dotted), name,
                                 f"is missing (required in [{dotted}])")
                out[key] = spec.default
                continue
            value = self._typed(name, spec.kind, data[key])
            if spec.check is not None:
                problem = spec.check(value)
                if problem:
                    raise self.fail(name, f"{problem} (got {data[key]!r})")
            out[key] = value
        return out

    def _typed(self, name: str, kind: str, v: Any) -> Any:
        if kind == "float":
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise self.fail(name, f"must be a number (got {type(v).__name__} {v!r})")
            v = float(v)
            if not math.isfinite(v):
                raise self.fail(name, f"must be finite (got {v!r})")
            return v
        if kind == "int":
            if isinstance(v, bool) or not isinstance(v, int):
                raise self.fail(name, f"must be an integer (got {type(v).__name__} {v!r})")
            return v
        if kind == "str":
            if not isinstance(v, str):
                raise self.fail(name, f"must be a string (got {type(v).__name__} {v!r})")
            return v
        if kind == "strlist":
            if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
                raise self.fail(name, f"must be a list of strings (got {v!r})")
            if len(set(v)) != len(v):
                raise self.fail(name, f"must not repeat a name (got {v!r})")
            return tuple(v)
        if kind == "bool":
            if not isinstance(v, bool):
                raise self.fail(name, f"must be true or false (got {type(v).__name__} {v!r})")
            return v
        if kind in ("vec3", "floatlist"):
            if (not isinstance(v, list) or (kind == "vec3" and len(v) != 3)
                    or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)):
                what = "a list of three numbers [x, y, z]" if kind == "vec3" else "a list of numbers"
                raise self.fail(name, f"must be {what} (got {v!r})")
            if not all(math.isfinite(float(x)) for x in v):
                raise self.fail(name, f"must be finite (got {v!r})")
            return tuple(float(x) for x in v)
        if kind == "pairlist":
            if (not isinstance(v, list) or not all(
                    isinstance(pr, list) and len(pr) == 2 and all(isinstance(x, str) for x in pr)
                    for pr in v)):
                raise self.fail(name, f"must be a list of [name, name] pairs (got {v!r})")
            return tuple((a, b) for a, b in v)
        if kind == "intpair":
            if (not isinstance(v, list) or len(v) != 2
                    or not all(isinstance(x, int) and not isinstance(x, bool) for x in v)):
                raise self.fail(name, f"must be a list of two integers [first, last] (got {v!r})")
            return (v[0], v[1])
        raise AssertionError(kind)

    def sub(self, data: dict, key: str, dotted: str, kind: type = dict) -> Any:
        if key not in data:
            what = "array of tables [[" if kind is list else "table ["
            close = "]]" if kind is list else "]"
            parent_line = self.line(dotted.rpartition(".")[0]) if "." in dotted else 1
            raise _error(self.path, parent_line, dotted,
                         f"is missing (required {what}{dotted}{close})")
        v = data[key]
        if kind is list:
            if not isinstance(v, list) or not all(isinstance(x, dict) for x in v):
                raise self.fail(dotted, f"must be an array of tables [[{dotted}]]")
        elif not isinstance(v, dict):
            raise self.fail(dotted, f"must be a table [{dotted}] (got {type(v).__name__} {v!r})")
        return v


def _resolve(name_or_path: str | Path) -> Path:
    s = str(name_or_path)
    if isinstance(name_or_path, Path) or "/" in s or "\\" in s or s.endswith(".toml"):
        return Path(name_or_path)
    return ROBOTS_DIR / f"{s}.toml"


def list_robots() -> list[str]:
    """Names of the robots shipped in ``host/hil_sim/robots/`` (sorted)."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))


def load_robot(name_or_path: str | Path) -> RobotConfig:
    """Load and validate a robot description.

    Parameters
    ----------
    name_or_path : str or Path
        A robot name (``"planar_arm"`` -> ``host/hil_sim/robots/planar_arm.toml``) or a path to a
        TOML file (anything containing a path separator or ending in ``.toml``).

    Returns
    -------
    RobotConfig

    Raises
    ------
    RobotConfigError
        The file does not exist, is not valid TOML, or a parameter is missing, unknown, of the
        wrong type, or non-physical; the message names the parameter and its line.
    """
    path = _resolve(name_or_path)
    spath = str(path)
    if not path.is_file():
        known = ", ".join(list_robots()) or "none"
        raise RobotConfigError(f"{spath}: no such robot file (robots shipped: {known})",
                               path=spath)
    text = path.read_text(encoding="utf-8")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        line = int(m.group(1)) if m else None
        where = f"{path.name}:{line}" if line else path.name
        raise RobotConfigError(f"{where}: not valid TOML: {exc}", path=spath, line=line) from None
    r = _Reader(spath, _scan_lines(text))
    kind = data.get("robot", {}).get("kind", "planar") if isinstance(data.get("robot"), dict) else "planar"
    if kind == "chain":
        from .chain_config import load_chain

        return load_chain(data, r, spath)
    if kind != "planar":
        raise r.fail("robot.kind", f"must be one of planar, chain (got {kind!r})")

    for key in data:
        if key not in _TOP_TABLES:
            hint = difflib.get_close_matches(key, _TOP_TABLES, n=1)
            sugg = (f" (did you mean [{hint[0]}]?)" if hint
                    else f" (known: {', '.join(_TOP_TABLES)})")
            raise r.fail(key, f"is not a known table{sugg}")

    robot = r.table(r.sub(data, "robot", "robot"), "robot", "robot")
    arm = r.table(r.sub(data, "arm", "arm"), "arm", "arm")
    pn_data = r.sub(data, "pneumatics", "pneumatics")
    pn = r.table(pn_data, "pneumatics", "pneumatics", subtables=("inlet_valve", "exhaust_valve"))
    valves = {}
    for v in ("inlet_valve", "exhaust_valve"):
        d = f"pneumatics.{v}"
        valves[v] = ValveConfig(**r.table(r.sub(pn_data, v, d), d, d))
    ch_list = r.sub(data, "chambers", "chambers", kind=list)
    if not ch_list:
        raise r.fail("chambers", "must have at least one [[chambers]] entry")
    chambers_raw = [r.table(c, "chambers", f"chambers[{i}]") for i, c in enumerate(ch_list)]
    sensor = r.table(r.sub(data, "sensor", "sensor"), "sensor", "sensor")
    mocap = r.table(r.sub(data, "mocap", "mocap"), "mocap", "mocap")
    b_data = r.sub(data, "board", "board")
    board = r.table(b_data, "board", "board", subtables=("pid",))
    pid = r.table(r.sub(b_data, "pid", "board.pid"), "board.pid", "board.pid")
    sim = r.table(r.sub(data, "sim", "sim"), "sim", "sim")

    # ---- cross-parameter checks (reported at the parameter that must change)
    if arm["second_moment_m4"] is None:
        arm["second_moment_m4"] = arm["width_m"] * arm["thickness_m"] ** 3 / 12.0
    if sensor["v_max_frac"] <= sensor["v_min_frac"]:
        raise r.fail("sensor.v_max_frac",
                     f"must be > sensor.v_min_frac = {sensor['v_min_frac']:g} "
                     f"(got {sensor['v_max_frac']:g})")
    n_links = arm["n_links"]
    chambers = []
    names = set()
    for i, c in enumerate(chambers_raw):
        d = f"chambers[{i}]"
        if c["name"] in names:
            raise r.fail(f"{d}.name", f"repeats the chamber name {c['name']!r}")
        names.add(c["name"])
        if c["cap_pa"] > sensor["p_max_pa"]:
            raise r.fail(f"{d}.cap_pa", f"must be <= sensor.p_max_pa = {sensor['p_max_pa']:g} Pa, "
                                        f"the sensor cannot see above it (got {c['cap_pa']:g})")
        if c["setpoint_max_pa"] > c["cap_pa"]:
            raise r.fail(f"{d}.setpoint_max_pa",
                         f"must be <= {d}.cap_pa = {c['cap_pa']:g} Pa "
                         f"(got {c['setpoint_max_pa']:g})")
        if c["setpoint_max_pa"] >= pn["supply_pa"]:
            raise r.fail(f"{d}.setpoint_max_pa",
                         f"must be < pneumatics.supply_pa = {pn['supply_pa']:g} Pa, the supply "
                         f"could never reach it (got {c['setpoint_max_pa']:g})")
        joints = c["joints"] if c["joints"] is not None else (0, n_links - 1)
        if not (0 <= joints[0] <= joints[1] <= n_links - 1):
            raise r.fail(f"{d}.joints", f"must satisfy 0 <= first <= last <= arm.n_links - 1 = "
                                        f"{n_links - 1} (got {list(joints)})")
        chambers.append(ChamberConfig(name=c["name"], side=c["side"], cap_pa=c["cap_pa"],
                                      setpoint_max_pa=c["setpoint_max_pa"], joints=joints))
    for key in ("inputs",):
        for nm in robot[key]:
            if nm not in names:
                raise r.fail(f"robot.{key}", f"names {nm!r}, which is not a chamber "
                                             f"(chambers: {', '.join(sorted(names))})")
    for nm in robot["outputs"]:
        if nm not in ("tip_x", "tip_z"):
            raise r.fail("robot.outputs", f"names {nm!r}; known outputs: tip_x, tip_z")
    if board["min_pulse_s"] > board["pwm_period_s"] / 2:
        raise r.fail("board.min_pulse_s", f"must be <= board.pwm_period_s / 2 = "
                                          f"{board['pwm_period_s'] / 2:g} s "
                                          f"(got {board['min_pulse_s']:g})")
    if board["pwm_period_s"] < sim["dt_s"]:
        raise r.fail("board.pwm_period_s", f"must be >= sim.dt_s = {sim['dt_s']:g} s "
                                           f"(got {board['pwm_period_s']:g})")
    if sim["max_substep_s"] > sim["dt_s"]:
        raise r.fail("sim.max_substep_s", f"must be <= sim.dt_s = {sim['dt_s']:g} s "
                                          f"(got {sim['max_substep_s']:g})")
    if mocap["rate_hz"] > 1.0 / sim["dt_s"]:
        raise r.fail("mocap.rate_hz", f"must be <= 1 / sim.dt_s = {1.0 / sim['dt_s']:g} Hz "
                                      f"(got {mocap['rate_hz']:g})")
    for key in ("thickness_m", "width_m"):
        if arm[key] >= arm["length_m"]:
            raise r.fail(f"arm.{key}", f"must be < arm.length_m = {arm['length_m']:g} m, a slender "
                                       f"beam (got {arm[key]:g})")

    return RobotConfig(
        robot=RobotInfo(**{k: v for k, v in robot.items() if k != "kind"}),
        arm=ArmConfig(**arm),
        pneumatics=PneumaticsConfig(**pn, **valves),
        chambers=tuple(chambers),
        sensor=SensorConfig(**sensor),
        mocap=MocapConfig(**mocap),
        board=BoardConfig(**board, pid=PidConfig(**pid)),
        sim=SimConfig(**sim),
        source=spath,
        lines=dict(r.lines),
    )
