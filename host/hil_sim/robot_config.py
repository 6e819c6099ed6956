"""Robot descriptions for the HIL simulator: one TOML schema -> validated, frozen dataclasses.

A robot is one TOML file in ``host/hil_sim/robots/`` (or anywhere, given by path). Every value is
SI (Pa, m, s, kg, K); pressures are gauge unless the name says ``atmosphere``. Two kinds share
one schema (:data:`RobotFile`, pydantic models discriminated by ``[robot] kind``) and its common
tables (``[pneumatics]`` with its two valves, ``[sensor]``, ``[mocap]``, ``[board]`` with
``[board.pid]``, ``[sim]``):

- the planar arm (``kind = "planar"``, the default): ``[robot]``, ``[arm]``, ``[pneumatics]``,
  ``[[chambers]]`` (each bending the arm toward +x or -x), ``[sensor]``, ``[mocap]``,
  ``[board]``, ``[sim]``; loaded as :class:`RobotConfig`;
- a chain robot (``kind = "chain"``): one or more soft segments in series, each discretised
  SoMo-style into rigid links joined by spring-damper joints whose stiffness comes from beam
  theory (k = E I / l per joint, l the link length). A segment bends in a plane (one revolute
  joint per node, the swimmer) or in 3-D (two per node), optionally extends (a prismatic joint
  per node, the tendon arm's spring backbone). The actuators are pneumatic chambers (each
  bending its segment toward a direction of the cross-section with a blocked moment per Pa) or
  lead-screw DC motors pushing rods fixed at the tip (``[robot] actuator``). Tables:
  ``[robot]`` (kind, actuator, inputs), ``[base]``, ``[[segments]]``; ``[pneumatics]``,
  ``[[chambers]]``, ``[actuation]``, ``[sensor]`` (pneumatic); ``[motor]`` and ``[[rods]]``
  (motor); ``[fluid]`` (optional drag); ``[mocap]``, ``[camera]``, ``[aruco]``, ``[[imus]]``;
  ``[board]``, ``[sim]``; loaded as :class:`ChainRobotConfig`.

The loader refuses, with a :class:`RobotConfigError` that names the file, the parameter (dotted,
e.g. ``arm.youngs_modulus_pa`` or ``chambers[1].cap_pa``) and the line where it is (or where its
table starts, when it is missing) -- ``"planar_arm.toml:42: chambers[1].cap_pa must be > 0 (got
-1)"``:

- a missing required parameter or table,
- an unknown parameter or table (a typo; the message suggests the closest known name),
- a wrong type (a string where a number belongs, a float where an integer belongs, ...),
- a non-finite or non-physical value (negative stiffness, zero mass, length or volume, ...),
- an inconsistent set (a chamber's cap above the sensor range, its set-point limit above its cap,
  a PWM minimum pulse longer than half the period, ...).

The data come from tomllib, the lines from tomlkit's parser (:func:`toml_lines`), the checks
from the pydantic models below: types, bounds and defaults of each table, and the rules that
relate parameters, each a validator of the table that holds them.

Example::

    cfg = load_robot("planar_arm")
    cfg.arm.bending_stiffness_nm2      # E*I, N m^2
    cfg.chambers[0].cap_pa

See ``robots/*.toml`` for every parameter, its unit and source.
"""

import bisect
import dataclasses
import difflib
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal, Union, get_args

import tomlkit.exceptions
import tomlkit.items
import tomlkit.parser
from annotated_types import Interval, MinLen
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    ConfigDict,
    Discriminator,
    Strict,
    Tag,
    TypeAdapter,
    ValidationError,
    model_validator,
)
from pydantic_core import PydanticCustomError

from host.errors import SoftLoopError

__all__ = [
    "RobotConfigError",
    # the planar arm
    "RobotInfo",
    "ArmConfig",
    "ChamberConfig",
    "MocapConfig",
    "RobotConfig",
    # shared by both kinds
    "ValveConfig",
    "PneumaticsConfig",
    "SensorConfig",
    "PidConfig",
    "BoardConfig",
    "SimConfig",
    "LocatedConfig",
    # chain robots
    "ChainRobotInfo",
    "BaseConfig",
    "SegmentConfig",
    "ChainChamberConfig",
    "ActuationConfig",
    "MotorConfig",
    "RodConfig",
    "FluidConfig",
    "ChainMocapConfig",
    "CameraSpec",
    "ArucoSpec",
    "ImuConfig",
    "ChainRobotConfig",
    # the schema and the loader
    "RobotFile",
    "ROBOTS_DIR",
    "load_robot",
    "list_robots",
    "toml_lines",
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


def _error(path: str, line: int | None, parameter: str, problem: str) -> RobotConfigError:
    where = f"{Path(path).name}:{line}" if line is not None else Path(path).name
    return RobotConfigError(f"{where}: {parameter} {problem}", path=path, line=line,
                            parameter=parameter)


def _line_of(lines: dict[str, int], parameter: str) -> int | None:
    """Line of ``parameter`` (dotted) in ``lines``, or of the nearest table holding it
    (``chambers[1].cap_pa`` -> ``chambers[1]`` -> ``chambers``)."""
    while parameter:
        if parameter in lines:
            return lines[parameter]
        head, dot, _ = parameter.rpartition(".")
        if not dot and parameter.endswith("]"):
            head = parameter[:parameter.rindex("[")]
        parameter = head
    return None


# --------------------------------------------------------------------------- loaded configs
# (frozen dataclasses: what the simulator, the loop and the CLI read)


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
        return _line_of(self.lines, parameter)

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


@dataclass(frozen=True)
class ChainRobotInfo:
    name: str
    description: str
    actuator: str                  # "pneumatic" or "motor"
    inputs: tuple[str, ...]        # pneumatic: chamber names; motor: input names (rod maps)
    outputs: tuple[str, ...]       # derived from [mocap]: tip_x, tip_z / c0_x, c0_z, ...
    kind: str = "chain"


@dataclass(frozen=True)
class BaseConfig:
    fixed: bool
    position_m: tuple[float, float, float]
    body_axis: str                 # "-z": hanging down; "-x": lying along -x (the swimmer)
    mass_kg: float                 # floating base only (the head's rigid couple)


@dataclass(frozen=True)
class SegmentConfig:
    name: str
    length_m: float
    n_links: int
    bending: str                   # "planar" (about y) or "3d" (about x and y)
    diameter_m: float              # round cross-section; 0 when width/thickness are given
    width_m: float                 # along y
    thickness_m: float             # along x (the bending direction of a planar segment)
    second_moment_m4: float        # I about a bending axis
    youngs_modulus_pa: float
    mass_kg: float
    tip_mass_kg: float
    joint_damping_nms_per_rad: float
    twist_deg: float               # rotation of the chamber layout about the segment axis
    extensible: bool
    axial_stiffness_n_per_m: float  # spring rate of the whole segment (extensible only)
    axial_damping_ns_per_m: float

    @property
    def link_length_m(self) -> float:
        return self.length_m / self.n_links

    @property
    def bending_stiffness_nm2(self) -> float:
        return self.youngs_modulus_pa * self.second_moment_m4

    @property
    def joint_stiffness_nm_per_rad(self) -> float:
        """Beam-theory joint stiffness k = E I / l_link."""
        return self.bending_stiffness_nm2 / self.link_length_m


@dataclass(frozen=True)
class ChainChamberConfig:
    name: str
    segment: str
    direction_deg: float           # bends the segment toward this direction of its cross-section
    cap_pa: float
    setpoint_max_pa: float
    bending_moment_nm_per_pa: float
    chamber_volume_m3: float
    sonic_scale: float             # number of chambers fed by this valve pair (a chamber pair: 2)


@dataclass(frozen=True)
class ActuationConfig:
    antagonistic_pairs: tuple[tuple[str, str], ...]
    bias_pa: float                 # fill pressure of an antagonistic pair; u about it is +-


@dataclass(frozen=True)
class MotorConfig:
    supply_v: float
    resistance_ohm: float
    torque_constant_nm_per_a: float
    rotor_inertia_kg_m2: float
    gear_ratio: float
    lead_m: float
    efficiency: float
    carriage_mass_kg: float
    viscous_n_s_per_m: float
    encoder_counts_per_rev: int    # quadrature counts per motor revolution
    travel_m: float                # hard travel limit |x| of every rod (firmware faults beyond)
    setpoint_max_m: float          # set-points are clamped to |x| <= this

    @property
    def m_per_count(self) -> float:
        return self.lead_m / (self.gear_ratio * self.encoder_counts_per_rev)

    @property
    def force_per_torque(self) -> float:
        """Rod force per motor torque, 2 pi N eta / lead (1/m)."""
        return 2.0 * math.pi * self.gear_ratio * self.efficiency / self.lead_m


@dataclass(frozen=True)
class RodConfig:
    name: str
    angle_deg: float
    radius_m: float
    stiffness_n_per_m: float       # axial stiffness of the rod over the arm's length
    input_map: tuple[float, ...]   # rod set-point = input_map . u (u: the robot's inputs, m)


@dataclass(frozen=True)
class FluidConfig:
    normal_drag_n_s_per_m2: float      # resistive-force coefficients per unit body length
    tangential_drag_n_s_per_m2: float


@dataclass(frozen=True)
class ChainMocapConfig:
    rate_hz: float
    noise_m: float
    points: str                    # "tip" or "centerline"
    n_points: int
    axes: str                      # "xz" or "xyz"


@dataclass(frozen=True)
class CameraSpec:
    width: int
    height: int
    fov_deg: float
    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    near_m: float
    far_m: float
    grey: bool
    noise_std: float
    rate_hz: float
    background_rgb: tuple[float, float, float]
    supersample: int = 1


@dataclass(frozen=True)
class ArucoSpec:
    size_m: float
    marker_id: int
    dictionary: str


@dataclass(frozen=True)
class ImuConfig:
    name: str
    segment: str
    rate_hz: float
    accel_noise_m_s2: float
    gyro_noise_rad_s: float
    accel_bias_m_s2: tuple[float, float, float]
    gyro_bias_rad_s: tuple[float, float, float]


@dataclass(frozen=True)
class ChainRobotConfig(LocatedConfig):
    robot: ChainRobotInfo
    base: BaseConfig
    segments: tuple[SegmentConfig, ...]
    board: BoardConfig
    sim: SimConfig
    mocap: ChainMocapConfig
    pneumatics: PneumaticsConfig | None = None
    chambers: tuple[ChainChamberConfig, ...] = ()
    actuation: ActuationConfig | None = None
    sensor: SensorConfig | None = None
    motor: MotorConfig | None = None
    rods: tuple[RodConfig, ...] = ()
    fluid: FluidConfig | None = None
    camera: CameraSpec | None = None
    aruco: ArucoSpec | None = None
    imus: tuple[ImuConfig, ...] = ()
    source: str = field(default="", compare=False)
    lines: dict[str, int] = field(default_factory=dict, compare=False, repr=False, hash=False)

    @property
    def n_channels(self) -> int:
        """Firmware channels: chambers (pneumatic) or motors (one per rod)."""
        return len(self.chambers) if self.robot.actuator == "pneumatic" else len(self.rods)

    @property
    def n_chambers(self) -> int:
        return self.n_channels

    @property
    def length_m(self) -> float:
        return sum(s.length_m for s in self.segments)


# --------------------------------------------------------------------------- the schema
# One pydantic model per table of the file. A field's type says what the value must be (the
# words of the error message ride along as _Kind), its Interval the bounds; a table's
# model_validator checks the rules that relate its parameters (raising _refuse); the two robot
# kinds are the members of RobotFile, told apart by [robot] kind.


@dataclass(frozen=True)
class _Kind:
    """What a value must be, in the words of the error message ("a number"); ``typed``: the
    message also names the type of the wrong value."""

    text: str
    typed: bool = True


_F = Annotated[float, Strict(), AllowInfNan(False)]  # an integer is taken, a bool or str is not
Number = Annotated[_F, _Kind("a number")]
Integer = Annotated[int, Strict(), _Kind("an integer")]
String = Annotated[str, Strict(), _Kind("a string")]
Flag = Annotated[bool, Strict(), _Kind("true or false")]
Name = Annotated[String, MinLen(1)]


def _num(*, gt=None, ge=None, lt=None, le=None):
    """A finite number within the given bounds."""
    return Annotated[Number, Interval(gt=gt, ge=ge, lt=lt, le=le)]


def _int(*, ge: int, le: int):
    """An integer in [ge, le]."""
    return Annotated[Integer, Interval(ge=ge, le=le)]


Positive = _num(gt=0)
NonNegative = _num(ge=0)


def _refuse(at: str, problem: str) -> PydanticCustomError:
    """A problem found by a validator, about its table's parameter ``at`` (dotted, relative to
    the table the validator checks; "" for the value an AfterValidator checks). ``{here}`` in
    ``problem`` stands for that table's dotted name (``segments[2]``)."""
    return PydanticCustomError("robot", "{problem}", {"at": at, "problem": problem})


def _distinct(v: tuple) -> tuple:
    if len(set(v)) != len(v):
        raise _refuse("", f"must not repeat a name (got {list(v)!r})")
    return v


def _one_of(*allowed):
    def check(v):
        if v not in allowed:
            raise _refuse("", f"must be one of {', '.join(map(str, allowed))} (got {v!r})")
        return v
    return AfterValidator(check)


Names = Annotated[tuple[String, ...], MinLen(1), AfterValidator(_distinct),
                  _Kind("a list of strings", typed=False)]
Vec3 = Annotated[tuple[_F, _F, _F], _Kind("a list of three numbers [x, y, z]", typed=False)]
Numbers = Annotated[tuple[_F, ...], _Kind("a list of numbers", typed=False)]
NamePairs = Annotated[tuple[tuple[String, String], ...],
                      _Kind("a list of [name, name] pairs", typed=False)]
IntPair = Annotated[tuple[Integer, Integer],
                    _Kind("a list of two integers [first, last]", typed=False)]


class _Table(BaseModel):
    """A table of the file: every parameter is declared (an unknown one is refused)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


# An optional parameter or table is declared `X = None`: TOML has no null, so None only ever
# means "absent" (and pydantic does not validate defaults).

# ---- tables of both kinds


class ValveTable(_Table):
    sonic_conductance_m3_per_s_pa: Positive
    critical_pressure_ratio: _num(ge=0, lt=1)


class PneumaticsTable(_Table):
    supply_pa: Positive
    atmosphere_pa: _num(ge=1e3, le=2e5)
    temperature_k: _num(ge=200, le=400)
    polytropic_index: _num(ge=1.0, le=1.4)
    chamber_volume_m3: Positive
    chamber_compliance_m3_per_pa: NonNegative
    bending_moment_nm_per_pa: Positive
    inlet_valve: ValveTable
    exhaust_valve: ValveTable


class SensorTable(_Table):
    model: String = ""
    p_max_pa: Positive
    adc_bits: _int(ge=8, le=16)
    v_min_frac: _num(ge=0, le=1)
    v_max_frac: _num(ge=0, le=1)
    noise_pa: NonNegative

    @model_validator(mode="after")
    def _fractions(self):
        if self.v_max_frac <= self.v_min_frac:
            raise _refuse("v_max_frac", f"must be > {{here}}.v_min_frac = {self.v_min_frac:g} "
                                        f"(got {self.v_max_frac:g})")
        return self


class MocapTable(_Table):
    rate_hz: Positive
    noise_m: NonNegative


class PidTable(_Table):
    kp: NonNegative
    ki: NonNegative
    kd: NonNegative
    d_filter_tau_s: NonNegative


class BoardTable(_Table):
    pwm_period_s: _num(ge=0.001, le=0.1)  # the firmware's PWM_PERIOD_S bound (params.c)
    min_pulse_s: NonNegative
    dead_band: _num(ge=0, lt=1)
    heartbeat_timeout_ms: _int(ge=10, le=60000)
    pid: PidTable

    @model_validator(mode="after")
    def _pulse(self):
        if self.min_pulse_s > self.pwm_period_s / 2:
            raise _refuse("min_pulse_s", f"must be <= {{here}}.pwm_period_s / 2 = "
                                         f"{self.pwm_period_s / 2:g} s (got {self.min_pulse_s:g})")
        return self


class SimTable(_Table):
    dt_s: _num(gt=0, le=0.01)
    max_substep_s: Positive
    gravity_m_s2: NonNegative
    max_joint_angle_rad: _num(gt=0, le=math.pi)

    @model_validator(mode="after")
    def _substep(self):
        if self.max_substep_s > self.dt_s:
            raise _refuse("max_substep_s", f"must be <= {{here}}.dt_s = {self.dt_s:g} s "
                                           f"(got {self.max_substep_s:g})")
        return self


def _check_chamber_pressures(at: str, c, sensor: SensorTable, pn: PneumaticsTable) -> None:
    """A chamber's cap within the sensor's range, its set-point limit below its cap and below
    the supply (either kind)."""
    if c.cap_pa > sensor.p_max_pa:
        raise _refuse(f"{at}.cap_pa", f"must be <= sensor.p_max_pa = {sensor.p_max_pa:g} Pa, "
                                      f"the sensor cannot see above it (got {c.cap_pa:g})")
    if c.setpoint_max_pa > c.cap_pa:
        raise _refuse(f"{at}.setpoint_max_pa", f"must be <= {at}.cap_pa = {c.cap_pa:g} Pa "
                                               f"(got {c.setpoint_max_pa:g})")
    if c.setpoint_max_pa >= pn.supply_pa:
        raise _refuse(f"{at}.setpoint_max_pa",
                      f"must be < pneumatics.supply_pa = {pn.supply_pa:g} Pa, the supply could "
                      f"never reach it (got {c.setpoint_max_pa:g})")


def _check_rates(board: BoardTable, sim: SimTable, mocap: MocapTable) -> None:
    """The PWM period at least one tick, motion capture at most once a tick (either kind)."""
    if board.pwm_period_s < sim.dt_s:
        raise _refuse("board.pwm_period_s", f"must be >= sim.dt_s = {sim.dt_s:g} s "
                                            f"(got {board.pwm_period_s:g})")
    if mocap.rate_hz > 1.0 / sim.dt_s:
        raise _refuse("mocap.rate_hz", f"must be <= 1 / sim.dt_s = {1.0 / sim.dt_s:g} Hz "
                                       f"(got {mocap.rate_hz:g})")


def _check_unique(at: str, what: str, items) -> set[str]:
    """The names of ``items`` (an array of tables ``at``), none repeated."""
    names: set[str] = set()
    for i, it in enumerate(items):
        if it.name in names:
            raise _refuse(f"{at}[{i}].name", f"repeats the {what} name {it.name!r}")
        names.add(it.name)
    return names


# ---- the planar arm


class PlanarRobotTable(_Table):
    name: Name
    description: String = ""
    inputs: Names            # actuated chambers, in input order
    outputs: Names
    kind: Literal["planar"] = "planar"


class ArmTable(_Table):
    length_m: Positive
    n_links: _int(ge=2, le=100)
    width_m: Positive
    thickness_m: Positive
    second_moment_m4: Positive = None  # default width_m * thickness_m**3 / 12
    youngs_modulus_pa: Positive
    mass_kg: Positive
    tip_mass_kg: NonNegative = 0.0
    damping_ratio: _num(ge=0, le=2)
    joint_damping_nms_per_rad: NonNegative

    @model_validator(mode="after")
    def _slender(self):
        for key in ("thickness_m", "width_m"):
            v = getattr(self, key)
            if v >= self.length_m:
                raise _refuse(key, f"must be < {{here}}.length_m = {self.length_m:g} m, a slender "
                                   f"beam (got {v:g})")
        return self


class ChamberTable(_Table):
    name: Name
    side: Annotated[Integer, _one_of(1, -1)]
    cap_pa: Positive
    setpoint_max_pa: Positive
    joints: IntPair = None   # default: every joint of the arm


class PlanarArmFile(_Table):
    """A planar arm's file (``[robot] kind = "planar"``, the default)."""

    robot: PlanarRobotTable
    arm: ArmTable
    pneumatics: PneumaticsTable
    chambers: Annotated[tuple[ChamberTable, ...], MinLen(1)]
    sensor: SensorTable
    mocap: MocapTable
    board: BoardTable
    sim: SimTable

    @model_validator(mode="after")
    def _consistent(self):
        last = self.arm.n_links - 1
        names = _check_unique("chambers", "chamber", self.chambers)
        for i, c in enumerate(self.chambers):
            at = f"chambers[{i}]"
            _check_chamber_pressures(at, c, self.sensor, self.pneumatics)
            if c.joints is not None and not 0 <= c.joints[0] <= c.joints[1] <= last:
                raise _refuse(f"{at}.joints", f"must satisfy 0 <= first <= last <= arm.n_links "
                                              f"- 1 = {last} (got {list(c.joints)})")
        for nm in self.robot.inputs:
            if nm not in names:
                raise _refuse("robot.inputs", f"names {nm!r}, which is not a chamber "
                                              f"(chambers: {', '.join(sorted(names))})")
        for nm in self.robot.outputs:
            if nm not in ("tip_x", "tip_z"):
                raise _refuse("robot.outputs", f"names {nm!r}; known outputs: tip_x, tip_z")
        _check_rates(self.board, self.sim, self.mocap)
        return self


# ---- chain robots


class ChainRobotTable(_Table):
    name: Name
    description: String = ""
    kind: Literal["chain"]
    actuator: Literal["pneumatic", "motor"]
    inputs: Names            # pneumatic: chamber names; motor: input names (rod maps)


class BaseTable(_Table):
    fixed: Flag
    position_m: Vec3 = (0.0, 0.0, 0.0)
    body_axis: Literal["-z", "-x"] = "-z"
    mass_kg: Positive = None   # a floating base only

    @model_validator(mode="after")
    def _floating(self):
        if not self.fixed and self.mass_kg is None:
            raise _refuse("mass_kg", "is missing (required for a floating base: [base] fixed = "
                                     "false)")
        return self


class SegmentTable(_Table):
    name: Name
    length_m: Positive
    n_links: _int(ge=1, le=60)
    bending: Literal["planar", "3d"]
    diameter_m: Positive = None        # round; or width_m and thickness_m (rectangular)
    width_m: Positive = None
    thickness_m: Positive = None
    second_moment_m4: Positive = None  # default from the cross-section
    youngs_modulus_pa: Positive
    mass_kg: Positive
    tip_mass_kg: _num(ge=0, le=100) = 0.0
    joint_damping_nms_per_rad: NonNegative
    twist_deg: _num(ge=-360, le=360) = 0.0
    extensible: Flag = False
    axial_stiffness_n_per_m: Positive = None   # required when extensible
    axial_damping_ns_per_m: _num(ge=0, le=1e9) = 0.0

    def cross_section(self) -> tuple[float, float, float]:
        """(width, thickness, second moment) of the checked segment: a round one's width and
        thickness are its diameter, I = pi d^4 / 64; a rectangle's I = w t^3 / 12; a given
        second_moment_m4 wins."""
        if self.diameter_m is not None:
            w = t = self.diameter_m
            inertia = math.pi * self.diameter_m ** 4 / 64.0
        else:
            w, t = self.width_m, self.thickness_m
            inertia = w * t ** 3 / 12.0
        if self.second_moment_m4 is not None:
            inertia = self.second_moment_m4
        return w, t, inertia

    @model_validator(mode="after")
    def _shape(self):
        if self.diameter_m is not None and (self.width_m is not None
                                            or self.thickness_m is not None):
            raise _refuse("diameter_m", "give either diameter_m (round) or width_m and "
                                        "thickness_m (rectangular), not both")
        if self.diameter_m is None and (self.width_m is None or self.thickness_m is None):
            raise _refuse("diameter_m", "is missing: give diameter_m, or width_m and thickness_m")
        key = "diameter_m" if self.diameter_m is not None else "thickness_m"
        t = getattr(self, key)
        if t >= self.length_m:
            raise _refuse(key, f"must be < {{here}}.length_m = {self.length_m:g} m, a "
                               f"slender segment (got {t:g})")
        if self.bending == "planar" and self.extensible:
            raise _refuse("extensible", 'is only supported with bending = "3d"')
        if self.extensible and self.axial_stiffness_n_per_m is None:
            raise _refuse("axial_stiffness_n_per_m",
                          "is missing (required for an extensible segment)")
        return self


class ChainChamberTable(_Table):
    name: Name
    segment: Name
    direction_deg: _num(ge=-360, le=360)
    cap_pa: Positive
    setpoint_max_pa: Positive
    bending_moment_nm_per_pa: Positive = None  # default [pneumatics]'
    chamber_volume_m3: Positive = None         # default [pneumatics]'
    chambers_per_valve: _int(ge=1, le=4) = 1


class ActuationTable(_Table):
    antagonistic_pairs: NamePairs
    bias_pa: NonNegative


class MotorTable(_Table):
    supply_v: Positive
    resistance_ohm: Positive
    torque_constant_nm_per_a: Positive
    rotor_inertia_kg_m2: Positive
    gear_ratio: Positive
    lead_m: Positive
    efficiency: _num(gt=0, le=1)
    carriage_mass_kg: Positive
    viscous_n_s_per_m: NonNegative
    encoder_counts_per_rev: _int(ge=4, le=1 << 20)
    travel_m: Positive
    setpoint_max_m: Positive

    @model_validator(mode="after")
    def _travel(self):
        if self.setpoint_max_m > self.travel_m:
            raise _refuse("setpoint_max_m", f"must be <= {{here}}.travel_m = {self.travel_m:g} m "
                                            f"(got {self.setpoint_max_m:g})")
        return self


class RodTable(_Table):
    name: Name
    angle_deg: _num(ge=-360, le=360)
    radius_m: Positive
    stiffness_n_per_m: Positive
    input_map: Numbers


class FluidTable(_Table):
    normal_drag_n_s_per_m2: Positive
    tangential_drag_n_s_per_m2: Positive


class ChainMocapTable(MocapTable):
    points: Literal["tip", "centerline"] = "tip"
    n_points: _int(ge=1, le=24) = 1
    axes: Literal["xz", "xyz"] = "xyz"

    @model_validator(mode="after")
    def _tip(self):
        if self.points == "tip" and self.n_points != 1:
            raise _refuse("n_points", 'must be 1 with points = "tip"')
        return self


class CameraTable(_Table):
    width: _int(ge=16, le=2048)
    height: _int(ge=16, le=2048)
    fov_deg: _num(ge=1, le=179)
    eye: Vec3
    target: Vec3
    up: Vec3 = (0.0, 0.0, 1.0)
    near_m: Positive = 0.01
    far_m: Positive = 5.0
    grey: Flag = True
    noise_std: _num(ge=0, le=255) = 0.0
    rate_hz: Positive
    background_rgb: Vec3 = (1.0, 1.0, 1.0)
    supersample: _int(ge=1, le=4) = 1

    @model_validator(mode="after")
    def _view(self):
        if self.near_m >= self.far_m:
            raise _refuse("far_m", f"must be > {{here}}.near_m = {self.near_m:g} "
                                   f"(got {self.far_m:g})")
        if self.eye == self.target:
            raise _refuse("target", "must differ from {here}.eye")
        if any(not 0.0 <= c <= 1.0 for c in self.background_rgb):
            raise _refuse("background_rgb", f"must be three values in [0, 1] "
                                            f"(got {list(self.background_rgb)})")
        return self


class ArucoTable(_Table):
    size_m: Positive
    marker_id: _int(ge=0, le=49) = 0
    dictionary: Literal["DICT_4X4_50"] = "DICT_4X4_50"


class ImuTable(_Table):
    name: Name
    segment: Name
    rate_hz: Positive
    accel_noise_m_s2: NonNegative
    gyro_noise_rad_s: NonNegative
    accel_bias_m_s2: Vec3 = (0.0, 0.0, 0.0)
    gyro_bias_rad_s: Vec3 = (0.0, 0.0, 0.0)


class ChainFile(_Table):
    """A chain robot's file (``[robot] kind = "chain"``). The actuator's tables are declared
    optional and required by the validator: pneumatic robots have [pneumatics], [sensor] and
    [[chambers]] (and may have [actuation]), motor robots [motor] and [[rods]]."""

    robot: ChainRobotTable
    base: BaseTable
    segments: Annotated[tuple[SegmentTable, ...], MinLen(1)]
    pneumatics: PneumaticsTable = None
    chambers: Annotated[tuple[ChainChamberTable, ...], MinLen(1)] = None
    actuation: ActuationTable = None
    sensor: SensorTable = None
    motor: MotorTable = None
    rods: Annotated[tuple[RodTable, ...], MinLen(1)] = None
    fluid: FluidTable = None
    mocap: ChainMocapTable
    camera: CameraTable = None
    aruco: ArucoTable = None
    imus: tuple[ImuTable, ...] = ()
    board: BoardTable
    sim: SimTable

    @model_validator(mode="before")
    @classmethod
    def _actuator_tables(cls, data: Any) -> Any:
        """None of the other actuator's tables (refused as a whole, before they are checked)."""
        robot = data.get("robot") if isinstance(data, dict) else None
        actuator = robot.get("actuator") if isinstance(robot, dict) else None
        if not isinstance(actuator, str) or actuator not in _ACTUATOR_TABLES:
            return data      # the [robot] table's own check says what is wrong
        other = "motor" if actuator == "pneumatic" else "pneumatic"
        for key in _ACTUATOR_TABLES[other]:
            if key in data:
                raise _refuse(key, f"belongs to a {other} robot; this one has [robot] actuator = "
                                   f'"{actuator}"')
        return data

    @model_validator(mode="after")
    def _consistent(self):
        segs = {s.name: s for s in self.segments}
        _check_unique("segments", "segment", self.segments)
        if len({s.bending for s in self.segments}) > 1:
            raise _refuse("segments", "mixes planar and 3d segments; a chain bends one way")
        if self.segments[0].bending == "planar" and self.mocap.axes == "xyz":
            raise _refuse("mocap.axes", 'must be "xz" for a planar chain (it moves in the x-z '
                                        'plane)')
        if sum(s.n_links for s in self.segments) > 60:
            raise _refuse("segments", "have more than 60 links in all; PyBullet's tick would not "
                                      "keep up at 1 kHz")
        for key, array in _ACTUATOR_TABLES[self.robot.actuator].items():
            if array is not None and getattr(self, key) is None:
                raise _refuse(key, f"is missing (required array of tables [[{key}]])" if array
                              else f"is missing (required table [{key}])")
        if self.robot.actuator == "pneumatic":
            self._check_pneumatic(segs)
        else:
            self._check_motor()
        _check_rates(self.board, self.sim, self.mocap)
        if self.aruco is not None and self.camera is None:
            raise _refuse("aruco", "needs a [camera] to be seen")
        for i, im in enumerate(self.imus):
            if im.segment not in segs:
                raise _refuse(f"imus[{i}].segment", f"names {im.segment!r}, which is not a "
                                                    f"segment")
            if im.rate_hz > 1.0 / self.sim.dt_s:
                raise _refuse(f"imus[{i}].rate_hz", f"must be <= 1 / sim.dt_s = "
                                                    f"{1.0 / self.sim.dt_s:g} Hz "
                                                    f"(got {im.rate_hz:g})")
        return self

    def _check_pneumatic(self, segs: dict[str, SegmentTable]) -> None:
        names = _check_unique("chambers", "chamber", self.chambers)
        for i, c in enumerate(self.chambers):
            at = f"chambers[{i}]"
            if c.segment not in segs:
                raise _refuse(f"{at}.segment", f"names {c.segment!r}, which is not a segment "
                                               f"(segments: {', '.join(segs)})")
            seg = segs[c.segment]
            if seg.bending == "planar":
                dirn = c.direction_deg % 360.0
                if not (math.isclose(dirn, 0.0, abs_tol=1e-9) or math.isclose(dirn, 180.0)):
                    raise _refuse(f"{at}.direction_deg", f"must be 0 or 180 on the planar "
                                                         f"segment {seg.name!r} "
                                                         f"(got {c.direction_deg:g})")
            _check_chamber_pressures(at, c, self.sensor, self.pneumatics)
        if len(self.chambers) > 8:
            raise _refuse("chambers", f"has {len(self.chambers)} entries; the firmware drives "
                                      f"at most 8")
        for nm in self.robot.inputs:
            if nm not in names:
                raise _refuse("robot.inputs", f"names {nm!r}, which is not a chamber "
                                              f"(chambers: {', '.join(sorted(names))})")
        act = self.actuation
        if act is not None:
            used: set[str] = set()
            for a, b in act.antagonistic_pairs:
                for nm in (a, b):
                    if nm not in names:
                        raise _refuse("actuation.antagonistic_pairs",
                                      f"names {nm!r}, which is not a chamber")
                    if nm in used:
                        raise _refuse("actuation.antagonistic_pairs", f"uses {nm!r} twice")
                    used.add(nm)
            for i, c in enumerate(self.chambers):
                if c.name in used and not act.bias_pa < c.setpoint_max_pa:
                    raise _refuse("actuation.bias_pa", f"must be < chambers[{i}].setpoint_max_pa "
                                                       f"= {c.setpoint_max_pa:g} Pa "
                                                       f"(got {act.bias_pa:g})")

    def _check_motor(self) -> None:
        _check_unique("rods", "rod", self.rods)
        n_in = len(self.robot.inputs)
        for i, rd in enumerate(self.rods):
            if len(rd.input_map) != n_in:
                raise _refuse(f"rods[{i}].input_map",
                              f"must have one weight per robot input ({n_in}: "
                              f"{', '.join(self.robot.inputs)}), got {len(rd.input_map)}")
        if len(self.rods) > 8:
            raise _refuse("rods", f"has {len(self.rods)} entries; the firmware drives at most 8 "
                                  f"motors")
        if (not any(s.extensible for s in self.segments)
                and not all(s.bending == "3d" for s in self.segments)):
            raise _refuse("rods", "need 3d segments")


# each actuator's tables: True an array of tables, False a table (required), None optional
_ACTUATOR_TABLES: dict[str, dict[str, bool | None]] = {
    "pneumatic": {"pneumatics": False, "sensor": False, "chambers": True, "actuation": None},
    "motor": {"motor": False, "rods": True},
}


def _robot_kind(data: Any) -> str | None:
    """The member of RobotFile a parsed file is: its [robot] kind ("planar" when not given)."""
    robot = data.get("robot") if isinstance(data, dict) else None
    kind = robot.get("kind", "planar") if isinstance(robot, dict) else "planar"
    return kind if isinstance(kind, str) else None


RobotFile = Annotated[
    Union[Annotated[PlanarArmFile, Tag("planar")], Annotated[ChainFile, Tag("chain")]],
    Discriminator(_robot_kind),
]
"""The schema of a robot file: a planar arm or a chain robot, by ``[robot] kind``."""

_FILES: dict[str, type[_Table]] = {"planar": PlanarArmFile, "chain": ChainFile}
_ROBOT_FILE = TypeAdapter(RobotFile)


# --------------------------------------------------------------------------- lines of the file


class _LocatingParser(tomlkit.parser.Parser):
    """tomlkit's parser, noting the line where each table header and each ``key = value``
    starts: the two parser methods that begin one at the current position are wrapped
    (tomlkit is pinned in requirements.lock; tests/test_robots.py checks the lines)."""

    def __init__(self, text: str):
        super().__init__(text)
        self._newlines = [i for i, ch in enumerate(text) if ch == "\n"]
        self.line_of: dict[int, int] = {}   # id(item) -> line
        self._items: list[Any] = []         # keeps every noted item alive (its id stays its own)

    def _note(self, item: Any, line: int) -> None:
        if id(item) not in self.line_of:
            self._items.append(item)
            self.line_of[id(item)] = line

    def _here(self) -> int:
        return bisect.bisect_left(self._newlines, self._idx) + 1

    def _parse_key_value(self, parse_comment: bool = False):
        line = self._here()
        key, value = super()._parse_key_value(parse_comment)
        self._note(value, line)
        return key, value

    def _parse_table(self, parent_name=None, parent=None):
        line = self._here()
        key, value = super()._parse_table(parent_name, parent)
        self._note(value, line)
        # [a.b] without [a]: the header made the implicit table a and, in it, b
        t = value
        while isinstance(t, tomlkit.items.Table) and t.is_super_table():
            inner = [v for k, v in t.value.body if k is not None
                     and isinstance(v, (tomlkit.items.Table, tomlkit.items.AoT))]
            if not inner:
                break
            t = inner[-1]
            self._note(t, line)
        if isinstance(t, tomlkit.items.AoT) and t.body:
            self._note(t.body[0], line)
        return key, value


def toml_lines(text: str) -> dict[str, int]:
    """The 1-based line of every table and key of a (valid) TOML document, dotted: ``"arm"``,
    ``"arm.length_m"``, ``"chambers"`` (the first ``[[chambers]]``), ``"chambers[1]"``,
    ``"chambers[1].cap_pa"``, ``"board.pid.kp"`` -- from tomlkit's parser.

    Raises tomlkit's ``TOMLKitError`` if tomlkit cannot parse the text.
    """
    parser = _LocatingParser(text)
    doc = parser.parse()
    lines: dict[str, int] = {}
    implicit: set[str] = set()   # paths whose line came from an implicit table ([a.b] -> a)

    def put(path: str, line: int | None, explicit: bool) -> None:
        if line is None:
            return
        if path not in lines or (explicit and path in implicit):
            lines[path] = line
            implicit.discard(path)
            if not explicit:
                implicit.add(path)

    def walk(container, prefix: str) -> int | None:
        """Note the lines under ``container``; returns the first of them."""
        first = None
        for key, item in container.body:
            if key is None:          # whitespace, comments
                continue
            path = f"{prefix}.{key.key}" if prefix else key.key
            line = parser.line_of.get(id(item))
            explicit = True
            if isinstance(item, tomlkit.items.AoT):
                for i, t in enumerate(item.body):
                    tl = parser.line_of.get(id(t))
                    inner = walk(t.value, f"{path}[{i}]")
                    put(f"{path}[{i}]", tl if tl is not None else inner, True)
                    line = line if line is not None else (tl if tl is not None else inner)
            elif isinstance(item, tomlkit.items.Array):   # inline tables in it: chambers = [{..}]
                for i, el in enumerate(item.value):
                    if isinstance(el, tomlkit.items.InlineTable):
                        put(f"{path}[{i}]", walk(el.value, f"{path}[{i}]"), True)
            elif isinstance(item, (tomlkit.items.Table, tomlkit.items.InlineTable)):
                inner = walk(item.value, path)
                if isinstance(item, tomlkit.items.Table) and item.is_super_table():
                    explicit = False
                if line is None:     # a table made by a dotted key (a.b = 1)
                    line, explicit = inner, False
            put(path, line, explicit)
            if line is not None:
                first = line if first is None else min(first, line)
        return first

    walk(doc, "")
    return lines


# --------------------------------------------------------------------------- errors


_ABSENT = object()


def _table_in(annotation) -> tuple[type[_Table] | None, bool]:
    """The table model a field holds, and whether it is an array of such tables."""
    if isinstance(annotation, type) and issubclass(annotation, _Table):
        return annotation, False
    args = get_args(annotation)
    if (getattr(annotation, "__origin__", None) is tuple and len(args) == 2
            and args[1] is Ellipsis and isinstance(args[0], type)
            and issubclass(args[0], _Table)):
        return args[0], True
    return None, False


@dataclass
class _Where:
    path: str          # dotted: the deepest table, array element or field the location reaches
    field_path: str    # the last field on the way (``chambers`` for ``chambers[1]``)
    parent: str        # the table holding that field
    owner: Any         # the model at ``path`` when it is a table or an element, else None
    info: Any          # pydantic's FieldInfo of the last field (None at the top)
    rest: tuple        # what is left of the location: an unknown key, or a place inside a value
    raw: Any           # the file's value of the last field (_ABSENT: not in the file)


def _locate(root: type[_Table], data: dict, loc: tuple) -> _Where:
    path = field_path = parent = ""
    owner, info, raw, i = root, None, data, 0
    while i < len(loc) and owner is not None:
        key = loc[i]
        if not isinstance(key, str) or key not in owner.model_fields:
            break
        parent, path = path, f"{path}.{key}" if path else key
        field_path = path
        info = owner.model_fields[key]
        raw = raw.get(key, _ABSENT) if isinstance(raw, dict) else _ABSENT
        i += 1
        model, array = _table_in(info.annotation)
        owner = model
        if array:
            if i < len(loc) and isinstance(loc[i], int):
                path += f"[{loc[i]}]"
                element = raw[loc[i]] if isinstance(raw, list) and loc[i] < len(raw) else _ABSENT
                if isinstance(element, dict):
                    raw = element
                i += 1
            else:
                owner = None
    return _Where(path, field_path, parent, owner, info, tuple(loc[i:]), raw)


def _bounds(info) -> str:
    iv = next(m for m in info.metadata if isinstance(m, Interval))
    lo, lo_open = (iv.gt, True) if iv.gt is not None else (iv.ge, False)
    hi, hi_open = (iv.lt, True) if iv.lt is not None else (iv.le, False)
    if hi is None:
        return f"must be {'>' if lo_open else '>='} {lo:g}"
    if lo is None:
        return f"must be {'<' if hi_open else '<='} {hi:g}"
    return f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def _problem(err: dict, data: dict) -> tuple[str, str]:
    """(dotted parameter, problem) of one pydantic error about a parsed robot file."""
    kind, loc, ctx = err["type"], err["loc"], err.get("ctx") or {}
    if kind in ("union_tag_invalid", "union_tag_not_found"):
        got = data.get("robot", {}).get("kind")
        return "robot.kind", f"must be one of {', '.join(_FILES)} (got {got!r})"
    w = _locate(_FILES[loc[0]], data, loc[1:])
    if kind == "robot":      # a validator's finding (_refuse)
        at = ctx["at"]
        return (f"{w.path}.{at}" if w.path and at else w.path or at,
                ctx["problem"].replace("{here}", w.path))
    if kind == "extra_forbidden":
        key = w.rest[0]
        known = list(w.owner.model_fields)
        if not w.path:
            hint = difflib.get_close_matches(key, known, n=1)
            return key, "is not a known table" + (f" (did you mean [{hint[0]}]?)" if hint else
                                                  f" (known: {', '.join(known)})")
        hint = difflib.get_close_matches(key, sorted(known), n=1)
        return (f"{w.path}.{key}", "is not a known parameter"
                + (f" (did you mean {w.path}.{hint[0]}?)" if hint
                   else f" (known: {', '.join(sorted(known))})"))
    info, raw = w.info, w.raw
    if info is None:         # not about a parameter of the schema (not seen from a TOML file)
        return w.path or "robot", err["msg"]
    model, array = _table_in(info.annotation)
    name = w.field_path
    if model is not None:    # about a table or an array of tables itself
        if kind == "missing":
            return name, (f"is missing (required array of tables [[{name}]])" if array
                          else f"is missing (required table [{name}])")
        if kind == "too_short":
            return name, f"must have at least one [[{name}]] entry"
        if array:
            return name, f"must be an array of tables [[{name}]]"
        return name, f"must be a table [{name}] (got {type(raw).__name__} {raw!r})"
    if kind == "finite_number":
        return name, f"must be finite (got {raw!r})"
    if not w.rest:
        if kind == "missing":
            return name, f"is missing (required in [{w.parent}])"
        if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
            return name, f"{_bounds(info)} (got {raw!r})"
        if kind == "literal_error":
            return name, (f"must be one of {', '.join(map(str, get_args(info.annotation)))} "
                          f"(got {raw!r})")
        if kind in ("too_short", "string_too_short") and any(isinstance(m, MinLen)
                                                             for m in info.metadata):
            return name, f"must not be empty (got {raw!r})"
    what = next((m for m in info.metadata if isinstance(m, _Kind)), None)
    if what is None:
        return name, f"is not valid: {err['msg']} (got {raw!r})"
    if what.typed:
        return name, f"must be {what.text} (got {type(raw).__name__} {raw!r})"
    return name, f"must be {what.text} (got {raw!r})"


# --------------------------------------------------------------------------- loaded values


def _dc(cls, table: _Table, **given):
    """The dataclass ``cls`` from the table's parameters of the same names (``given`` first)."""
    return cls(**{f.name: given[f.name] if f.name in given else getattr(table, f.name)
                  for f in dataclasses.fields(cls)})


def _pneumatics(t: PneumaticsTable) -> PneumaticsConfig:
    return _dc(PneumaticsConfig, t, inlet_valve=_dc(ValveConfig, t.inlet_valve),
               exhaust_valve=_dc(ValveConfig, t.exhaust_valve))


def _board(t: BoardTable) -> BoardConfig:
    return _dc(BoardConfig, t, pid=_dc(PidConfig, t.pid))


def _planar(f: PlanarArmFile, source: str, lines: dict[str, int]) -> RobotConfig:
    arm = f.arm
    inertia = arm.second_moment_m4
    if inertia is None:
        inertia = arm.width_m * arm.thickness_m ** 3 / 12.0
    every = (0, arm.n_links - 1)
    return RobotConfig(
        robot=_dc(RobotInfo, f.robot),
        arm=_dc(ArmConfig, arm, second_moment_m4=inertia),
        pneumatics=_pneumatics(f.pneumatics),
        chambers=tuple(_dc(ChamberConfig, c, joints=c.joints if c.joints is not None else every)
                       for c in f.chambers),
        sensor=_dc(SensorConfig, f.sensor),
        mocap=_dc(MocapConfig, f.mocap),
        board=_board(f.board),
        sim=_dc(SimConfig, f.sim),
        source=source,
        lines=lines,
    )


def _segment(s: SegmentTable) -> SegmentConfig:
    w, t, inertia = s.cross_section()
    return _dc(SegmentConfig, s, diameter_m=s.diameter_m or 0.0, width_m=w, thickness_m=t,
               second_moment_m4=inertia, axial_stiffness_n_per_m=s.axial_stiffness_n_per_m or 0.0)


def _chain(f: ChainFile, source: str, lines: dict[str, int]) -> ChainRobotConfig:
    m = f.mocap
    if m.points == "tip":
        outputs = tuple(f"tip_{a}" for a in m.axes)
    else:
        outputs = tuple(f"c{i}_{a}" for i in range(m.n_points) for a in m.axes)
    pneumatic = f.robot.actuator == "pneumatic"
    pn = f.pneumatics
    chambers = tuple(
        _dc(ChainChamberConfig, c,
            bending_moment_nm_per_pa=c.bending_moment_nm_per_pa or pn.bending_moment_nm_per_pa,
            chamber_volume_m3=c.chamber_volume_m3 or pn.chamber_volume_m3,
            sonic_scale=float(c.chambers_per_valve))
        for c in (f.chambers if pneumatic else ()))
    return ChainRobotConfig(
        robot=_dc(ChainRobotInfo, f.robot, outputs=outputs),
        base=_dc(BaseConfig, f.base),
        segments=tuple(_segment(s) for s in f.segments),
        board=_board(f.board),
        sim=_dc(SimConfig, f.sim),
        mocap=_dc(ChainMocapConfig, m),
        pneumatics=_pneumatics(pn) if pneumatic else None,
        chambers=chambers,
        actuation=(_dc(ActuationConfig, f.actuation)
                   if pneumatic and f.actuation is not None else None),
        sensor=_dc(SensorConfig, f.sensor) if pneumatic else None,
        motor=None if pneumatic else _dc(MotorConfig, f.motor),
        rods=() if pneumatic else tuple(_dc(RodConfig, r) for r in f.rods),
        fluid=_dc(FluidConfig, f.fluid) if f.fluid is not None else None,
        camera=_dc(CameraSpec, f.camera) if f.camera is not None else None,
        aruco=_dc(ArucoSpec, f.aruco) if f.aruco is not None else None,
        imus=tuple(_dc(ImuConfig, im) for im in f.imus),
        source=source,
        lines=lines,
    )


# --------------------------------------------------------------------------- loader


def _resolve(name_or_path: str | Path) -> Path:
    s = str(name_or_path)
    if isinstance(name_or_path, Path) or "/" in s or "\\" in s or s.endswith(".toml"):
        return Path(name_or_path)
    return ROBOTS_DIR / f"{s}.toml"


def list_robots() -> list[str]:
    """Names of the robots shipped in ``host/hil_sim/robots/`` (sorted)."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))


def load_robot(name_or_path: str | Path) -> RobotConfig | ChainRobotConfig:
    """Load and validate a robot description.

    Parameters
    ----------
    name_or_path : str or Path
        A robot name (``"planar_arm"`` -> ``host/hil_sim/robots/planar_arm.toml``) or a path to a
        TOML file (anything containing a path separator or ending in ``.toml``).

    Returns
    -------
    RobotConfig or ChainRobotConfig
        The planar arm (``[robot] kind = "planar"``, the default) or a chain robot
        (``kind = "chain"``).

    Raises
    ------
    RobotConfigError
        The file does not exist, is not valid TOML, or a parameter is missing, unknown, of the
        wrong type, or non-physical; the message names the file, the parameter and its line.
        Of several problems, an unknown name is reported first, else the earliest in the file.
    """
    path = _resolve(name_or_path)
    spath = str(path)
    if not path.is_file():
        known = ", ".join(list_robots()) or "none"
        raise RobotConfigError(f"{spath}: no such robot file (robots shipped: {known})",
                               path=spath)
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise RobotConfigError(f"{path.name}: not UTF-8 text: {exc}", path=spath) from None
    try:
        data = tomllib.loads(text)
        lines = toml_lines(text)
    except (tomllib.TOMLDecodeError, tomlkit.exceptions.TOMLKitError) as exc:
        m = re.search(r"line (\d+)", str(exc))
        line = int(m.group(1)) if m else None
        where = f"{path.name}:{line}" if line else path.name
        raise RobotConfigError(f"{where}: not valid TOML: {exc}", path=spath, line=line) from None
    try:
        parsed = _ROBOT_FILE.validate_python(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        # a list too short because its items failed: the items' errors say it
        errors = [e for e in errors if not (e["type"] == "too_short" and any(
            len(o["loc"]) > len(e["loc"]) and o["loc"][:len(e["loc"])] == e["loc"]
            for o in errors))]
        found = []
        for err in errors:
            parameter, problem = _problem(err, data)
            found.append((err["type"] != "extra_forbidden",
                          _error(spath, _line_of(lines, parameter) or 1, parameter, problem)))
        # an unknown name first (a misspelt parameter is also a missing one), then file order
        raise min(found, key=lambda f: (f[0], f[1].line))[1] from None
    if isinstance(parsed, PlanarArmFile):
        return _planar(parsed, spath, lines)
    return _chain(parsed, spath, lines)
