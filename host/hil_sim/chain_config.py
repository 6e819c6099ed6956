"""Chain robots: the TOML schema of every robot but the planar arm (``[robot] kind = "chain"``).

A chain robot is one or more soft segments in series, each discretised SoMo-style into rigid
links joined by spring-damper joints whose stiffness comes from beam theory (k = E I / l per
joint, l the link length). A segment bends in a plane (one revolute joint per node, the swimmer)
or in 3-D (two revolute joints per node), optionally extends (a prismatic joint per node, the
tendon arm's spring backbone). The actuators are either pneumatic chambers (each bending its
segment toward a direction of the cross-section with a blocked moment per Pa) or lead-screw DC
motors pushing rods fixed at the tip (``[robot] actuator``). Sensors: motion capture of the tip or
of equally spaced centerline points, a camera, an ArUco marker on the tip, IMUs at segment tips.

Every value is SI. A missing, unknown, wrongly typed or non-physical parameter is refused with
its dotted name and line (:class:`~host.hil_sim.robot_config.RobotConfigError`), as for the
planar arm. See ``robots/*.toml`` for every parameter with its unit and source.

Tables: ``[robot]`` (kind, actuator, inputs), ``[base]``, ``[[segments]]``, ``[pneumatics]`` with
its two valves, ``[[chambers]]``, ``[actuation]``, ``[sensor]`` (pneumatic); ``[motor]`` and
``[[rods]]`` (motor); ``[fluid]`` (optional drag); ``[mocap]``, ``[camera]``, ``[aruco]``,
``[[imus]]``; ``[board]`` with ``[board.pid]``; ``[sim]``.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, field

from .robot_config import (
    _FLOAT_GE0,
    _FLOAT_GT0,
    _SCHEMA,
    BoardConfig,
    LocatedConfig,
    PidConfig,
    PneumaticsConfig,
    SensorConfig,
    SimConfig,
    ValveConfig,
    _error,
    _gt,
    _in,
    _nonempty,
    _one_of,
    _P,
    _Reader,
)

__all__ = [
    "BaseConfig", "SegmentConfig", "ChainChamberConfig", "ActuationConfig", "MotorConfig",
    "RodConfig", "FluidConfig", "ChainMocapConfig", "CameraSpec", "ArucoSpec", "ImuConfig",
    "ChainRobotInfo", "ChainRobotConfig", "load_chain",
]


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



_CHAIN: dict[str, dict[str, _P]] = {
    "robot": {
        "name": _P("str", _nonempty),
        "description": _P("str", required=False, default=""),
        "kind": _P("str", _one_of("chain")),
        "actuator": _P("str", _one_of("pneumatic", "motor")),
        "inputs": _P("strlist", _nonempty),
    },
    "base": {
        "fixed": _P("bool"),
        "position_m": _P("vec3", required=False, default=(0.0, 0.0, 0.0)),
        "body_axis": _P("str", _one_of("-z", "-x"), required=False, default="-z"),
        "mass_kg": _P("float", _gt(0), required=False, default=None),
    },
    "segments": {
        "name": _P("str", _nonempty),
        "length_m": _FLOAT_GT0,
        "n_links": _P("int", _in(1, 60)),
        "bending": _P("str", _one_of("planar", "3d")),
        "diameter_m": _P("float", _gt(0), required=False),
        "width_m": _P("float", _gt(0), required=False),
        "thickness_m": _P("float", _gt(0), required=False),
        "second_moment_m4": _P("float", _gt(0), required=False),
        "youngs_modulus_pa": _FLOAT_GT0,
        "mass_kg": _FLOAT_GT0,
        "tip_mass_kg": _P("float", _in(0, 100), required=False, default=0.0),
        "joint_damping_nms_per_rad": _FLOAT_GE0,
        "twist_deg": _P("float", _in(-360, 360), required=False, default=0.0),
        "extensible": _P("bool", required=False, default=False),
        "axial_stiffness_n_per_m": _P("float", _gt(0), required=False),
        "axial_damping_ns_per_m": _P("float", _in(0, 1e9), required=False, default=0.0),
    },
    "pneumatics": _SCHEMA["pneumatics"],   # as the planar arm's
    "pneumatics.inlet_valve": _SCHEMA["pneumatics.inlet_valve"],
    "pneumatics.exhaust_valve": _SCHEMA["pneumatics.exhaust_valve"],
    "chambers": {
        "name": _P("str", _nonempty),
        "segment": _P("str", _nonempty),
        "direction_deg": _P("float", _in(-360, 360)),
        "cap_pa": _FLOAT_GT0,
        "setpoint_max_pa": _FLOAT_GT0,
        "bending_moment_nm_per_pa": _P("float", _gt(0), required=False),
        "chamber_volume_m3": _P("float", _gt(0), required=False),
        "chambers_per_valve": _P("int", _in(1, 4), required=False, default=1),
    },
    "actuation": {
        "antagonistic_pairs": _P("pairlist"),
        "bias_pa": _FLOAT_GE0,
    },
    "sensor": _SCHEMA["sensor"],
    "motor": {
        "supply_v": _FLOAT_GT0,
        "resistance_ohm": _FLOAT_GT0,
        "torque_constant_nm_per_a": _FLOAT_GT0,
        "rotor_inertia_kg_m2": _FLOAT_GT0,
        "gear_ratio": _FLOAT_GT0,
        "lead_m": _FLOAT_GT0,
        "efficiency": _P("float", _in(0, 1, lo_open=True)),
        "carriage_mass_kg": _FLOAT_GT0,
        "viscous_n_s_per_m": _FLOAT_GE0,
        "encoder_counts_per_rev": _P("int", _in(4, 1 << 20)),
        "travel_m": _FLOAT_GT0,
        "setpoint_max_m": _FLOAT_GT0,
    },
    "rods": {
        "name": _P("str", _nonempty),
        "angle_deg": _P("float", _in(-360, 360)),
        "radius_m": _FLOAT_GT0,
        "stiffness_n_per_m": _FLOAT_GT0,
        "input_map": _P("floatlist"),
    },
    "fluid": {
        "normal_drag_n_s_per_m2": _FLOAT_GT0,
        "tangential_drag_n_s_per_m2": _FLOAT_GT0,
    },
    "mocap": {
        "rate_hz": _FLOAT_GT0,
        "noise_m": _FLOAT_GE0,
        "points": _P("str", _one_of("tip", "centerline"), required=False, default="tip"),
        "n_points": _P("int", _in(1, 24), required=False, default=1),
        "axes": _P("str", _one_of("xz", "xyz"), required=False, default="xyz"),
    },
    "camera": {
        "width": _P("int", _in(16, 2048)),
        "height": _P("int", _in(16, 2048)),
        "fov_deg": _P("float", _in(1, 179)),
        "eye": _P("vec3"),
        "target": _P("vec3"),
        "up": _P("vec3", required=False, default=(0.0, 0.0, 1.0)),
        "near_m": _P("float", _gt(0), required=False, default=0.01),
        "far_m": _P("float", _gt(0), required=False, default=5.0),
        "grey": _P("bool", required=False, default=True),
        "noise_std": _P("float", _in(0, 255), required=False, default=0.0),
        "rate_hz": _FLOAT_GT0,
        "background_rgb": _P("vec3", required=False, default=(1.0, 1.0, 1.0)),
        "supersample": _P("int", _in(1, 4), required=False, default=1),
    },
    "aruco": {
        "size_m": _FLOAT_GT0,
        "marker_id": _P("int", _in(0, 49), required=False, default=0),
        "dictionary": _P("str", _one_of("DICT_4X4_50"), required=False, default="DICT_4X4_50"),
    },
    "imus": {
        "name": _P("str", _nonempty),
        "segment": _P("str", _nonempty),
        "rate_hz": _FLOAT_GT0,
        "accel_noise_m_s2": _FLOAT_GE0,
        "gyro_noise_rad_s": _FLOAT_GE0,
        "accel_bias_m_s2": _P("vec3", required=False, default=(0.0, 0.0, 0.0)),
        "gyro_bias_rad_s": _P("vec3", required=False, default=(0.0, 0.0, 0.0)),
    },
    "board": _SCHEMA["board"],
    "board.pid": _SCHEMA["board.pid"],
    "sim": _SCHEMA["sim"],
}

_TOP = ("robot", "base", "segments", "pneumatics", "chambers", "actuation", "sensor", "motor",
        "rods", "fluid", "mocap", "camera", "aruco", "imus", "board", "sim")
_ARRAYS = ("segments", "chambers", "rods", "imus")


def _tab(r: _Reader, data: dict, key: str, *, required: bool = True, subtables=()) -> dict | None:
    if key not in data:
        if required:
            raise _error(r.path, 1, key, f"is missing (required table [{key}])")
        return None
    return r.table(r.sub(data, key, key), key, key, subtables=subtables, schema=_CHAIN[key])


def _arr(r: _Reader, data: dict, key: str, *, required: bool = True) -> list[dict]:
    if key not in data:
        if required:
            raise _error(r.path, 1, key, f"is missing (required array of tables [[{key}]])")
        return []
    lst = r.sub(data, key, key, kind=list)
    if required and not lst:
        raise r.fail(key, f"must have at least one [[{key}]] entry")
    return [r.table(d, key, f"{key}[{i}]", schema=_CHAIN[key]) for i, d in enumerate(lst)]


def load_chain(data: dict, r: _Reader, spath: str) -> ChainRobotConfig:
    """Validate a parsed chain-robot TOML (see the module docstring)."""
    for key in data:
        if key not in _TOP:
            hint = difflib.get_close_matches(key, _TOP, n=1)
            sugg = f" (did you mean [{hint[0]}]?)" if hint else f" (known: {', '.join(_TOP)})"
            raise r.fail(key, f"is not a known table{sugg}")
    robot = _tab(r, data, "robot")
    actuator = robot["actuator"]
    base = _tab(r, data, "base")
    segs_raw = _arr(r, data, "segments")
    board_data = r.sub(data, "board", "board")
    board = r.table(board_data, "board", "board", subtables=("pid",), schema=_CHAIN["board"])
    pid = r.table(r.sub(board_data, "pid", "board.pid"), "board.pid", "board.pid",
                  schema=_CHAIN["board.pid"])
    sim = _tab(r, data, "sim")
    mocap = _tab(r, data, "mocap")
    fluid = _tab(r, data, "fluid", required=False)
    camera = _tab(r, data, "camera", required=False)
    aruco = _tab(r, data, "aruco", required=False)
    imus_raw = _arr(r, data, "imus", required=False)

    # ---- base
    if not base["fixed"] and base["mass_kg"] is None:
        raise r.fail("base.mass_kg", "is missing (required for a floating base: [base] fixed = false)")

    # ---- segments
    segments: list[SegmentConfig] = []
    seg_names: set[str] = set()
    for i, s in enumerate(segs_raw):
        d = f"segments[{i}]"
        if s["name"] in seg_names:
            raise r.fail(f"{d}.name", f"repeats the segment name {s['name']!r}")
        seg_names.add(s["name"])
        dia, w, t = s["diameter_m"], s["width_m"], s["thickness_m"]
        if dia is not None and (w is not None or t is not None):
            raise r.fail(f"{d}.diameter_m", "give either diameter_m (round) or width_m and "
                                            "thickness_m (rectangular), not both")
        if dia is None and (w is None or t is None):
            raise _error(r.path, r.line(d), f"{d}.diameter_m",
                         "is missing: give diameter_m, or width_m and thickness_m")
        if dia is not None:
            w = t = dia
            inertia = math.pi * dia ** 4 / 64.0
        else:
            inertia = w * t ** 3 / 12.0
        if s["second_moment_m4"] is not None:
            inertia = s["second_moment_m4"]
        for key, v in (("diameter_m" if dia is not None else "thickness_m", t),):
            if v >= s["length_m"]:
                raise r.fail(f"{d}.{key}", f"must be < {d}.length_m = {s['length_m']:g} m, a slender "
                                           f"segment (got {v:g})")
        if s["bending"] == "planar" and s["extensible"]:
            raise r.fail(f"{d}.extensible", "is only supported with bending = \"3d\"")
        if s["extensible"] and s["axial_stiffness_n_per_m"] is None:
            raise r.fail(f"{d}.axial_stiffness_n_per_m",
                         "is missing (required for an extensible segment)")
        segments.append(SegmentConfig(
            name=s["name"], length_m=s["length_m"], n_links=s["n_links"], bending=s["bending"],
            diameter_m=dia or 0.0, width_m=w, thickness_m=t, second_moment_m4=inertia,
            youngs_modulus_pa=s["youngs_modulus_pa"], mass_kg=s["mass_kg"],
            tip_mass_kg=s["tip_mass_kg"], joint_damping_nms_per_rad=s["joint_damping_nms_per_rad"],
            twist_deg=s["twist_deg"], extensible=s["extensible"],
            axial_stiffness_n_per_m=s["axial_stiffness_n_per_m"] or 0.0,
            axial_damping_ns_per_m=s["axial_damping_ns_per_m"]))
    planar = {sg.bending for sg in segments}
    if len(planar) > 1:
        raise r.fail("segments", "mixes planar and 3d segments; a chain bends one way")
    if segments[0].bending == "planar" and mocap["axes"] == "xyz":
        raise r.fail("mocap.axes", 'must be "xz" for a planar chain (it moves in the x-z plane)')
    if sum(sg.n_links for sg in segments) > 60:
        raise r.fail("segments", "have more than 60 links in all; PyBullet's tick would not keep "
                                 "up at 1 kHz")

    pneumatics = sensor = actuation = motor = None
    chambers: list[ChainChamberConfig] = []
    rods: list[RodConfig] = []
    if actuator == "pneumatic":
        for key in ("motor", "rods"):
            if key in data:
                raise r.fail(key, 'belongs to a motor robot; this one has [robot] actuator = "pneumatic"')
        pn_data = r.sub(data, "pneumatics", "pneumatics")
        pn = r.table(pn_data, "pneumatics", "pneumatics", subtables=("inlet_valve", "exhaust_valve"),
                     schema=_CHAIN["pneumatics"])
        valves = {}
        for v in ("inlet_valve", "exhaust_valve"):
            dd = f"pneumatics.{v}"
            valves[v] = ValveConfig(**r.table(r.sub(pn_data, v, dd), dd, dd, schema=_CHAIN[dd]))
        pneumatics = PneumaticsConfig(**pn, **valves)
        sensor = SensorConfig(**_tab(r, data, "sensor"))
        if sensor.v_max_frac <= sensor.v_min_frac:
            raise r.fail("sensor.v_max_frac", f"must be > sensor.v_min_frac = {sensor.v_min_frac:g}")
        names: set[str] = set()
        for i, c in enumerate(_arr(r, data, "chambers")):
            d = f"chambers[{i}]"
            if c["name"] in names:
                raise r.fail(f"{d}.name", f"repeats the chamber name {c['name']!r}")
            names.add(c["name"])
            if c["segment"] not in seg_names:
                raise r.fail(f"{d}.segment", f"names {c['segment']!r}, which is not a segment "
                                             f"(segments: {', '.join(s.name for s in segments)})")
            seg = next(s for s in segments if s.name == c["segment"])
            if seg.bending == "planar":
                dirn = c["direction_deg"] % 360.0
                if not (math.isclose(dirn, 0.0, abs_tol=1e-9) or math.isclose(dirn, 180.0)):
                    raise r.fail(f"{d}.direction_deg", f"must be 0 or 180 on the planar segment "
                                                       f"{seg.name!r} (got {c['direction_deg']:g})")
            if c["cap_pa"] > sensor.p_max_pa:
                raise r.fail(f"{d}.cap_pa", f"must be <= sensor.p_max_pa = {sensor.p_max_pa:g} Pa, "
                                            f"the sensor cannot see above it (got {c['cap_pa']:g})")
            if c["setpoint_max_pa"] > c["cap_pa"]:
                raise r.fail(f"{d}.setpoint_max_pa", f"must be <= {d}.cap_pa = {c['cap_pa']:g} Pa "
                                                     f"(got {c['setpoint_max_pa']:g})")
            if c["setpoint_max_pa"] >= pneumatics.supply_pa:
                raise r.fail(f"{d}.setpoint_max_pa", f"must be < pneumatics.supply_pa = "
                                                     f"{pneumatics.supply_pa:g} Pa")
            chambers.append(ChainChamberConfig(
                name=c["name"], segment=c["segment"], direction_deg=c["direction_deg"],
                cap_pa=c["cap_pa"], setpoint_max_pa=c["setpoint_max_pa"],
                bending_moment_nm_per_pa=(c["bending_moment_nm_per_pa"]
                                          or pneumatics.bending_moment_nm_per_pa),
                chamber_volume_m3=c["chamber_volume_m3"] or pneumatics.chamber_volume_m3,
                sonic_scale=float(c["chambers_per_valve"])))
        if len(chambers) > 8:
            raise r.fail("chambers", f"has {len(chambers)} entries; the firmware drives at most 8")
        for nm in robot["inputs"]:
            if nm not in names:
                raise r.fail("robot.inputs", f"names {nm!r}, which is not a chamber "
                                             f"(chambers: {', '.join(sorted(names))})")
        act = _tab(r, data, "actuation", required=False)
        if act is not None:
            used: set[str] = set()
            for a, b in act["antagonistic_pairs"]:
                for nm in (a, b):
                    if nm not in names:
                        raise r.fail("actuation.antagonistic_pairs",
                                     f"names {nm!r}, which is not a chamber")
                    if nm in used:
                        raise r.fail("actuation.antagonistic_pairs", f"uses {nm!r} twice")
                    used.add(nm)
            for i, c in enumerate(chambers):
                if c.name in used and not act["bias_pa"] < c.setpoint_max_pa:
                    raise r.fail("actuation.bias_pa", f"must be < chambers[{i}].setpoint_max_pa = "
                                                      f"{c.setpoint_max_pa:g} Pa")
            actuation = ActuationConfig(antagonistic_pairs=act["antagonistic_pairs"],
                                        bias_pa=act["bias_pa"])
    else:
        for key in ("pneumatics", "chambers", "sensor", "actuation"):
            if key in data:
                raise r.fail(key, 'belongs to a pneumatic robot; this one has [robot] actuator = "motor"')
        m = _tab(r, data, "motor")
        if m["setpoint_max_m"] > m["travel_m"]:
            raise r.fail("motor.setpoint_max_m", f"must be <= motor.travel_m = {m['travel_m']:g} m "
                                                 f"(got {m['setpoint_max_m']:g})")
        motor = MotorConfig(**m)
        n_in = len(robot["inputs"])
        rnames: set[str] = set()
        for i, rd in enumerate(_arr(r, data, "rods")):
            d = f"rods[{i}]"
            if rd["name"] in rnames:
                raise r.fail(f"{d}.name", f"repeats the rod name {rd['name']!r}")
            rnames.add(rd["name"])
            if len(rd["input_map"]) != n_in:
                raise r.fail(f"{d}.input_map", f"must have one weight per robot input ({n_in}: "
                                               f"{', '.join(robot['inputs'])}), got "
                                               f"{len(rd['input_map'])}")
            rods.append(RodConfig(**rd))
        if len(rods) > 8:
            raise r.fail("rods", f"has {len(rods)} entries; the firmware drives at most 8 motors")
        if not any(sg.extensible for sg in segments) and not all(sg.bending == "3d" for sg in segments):
            raise r.fail("rods", "need 3d segments")

    # ---- sensors
    if mocap["points"] == "tip" and mocap["n_points"] != 1:
        raise r.fail("mocap.n_points", "must be 1 with points = \"tip\"")
    if mocap["rate_hz"] > 1.0 / sim["dt_s"]:
        raise r.fail("mocap.rate_hz", f"must be <= 1 / sim.dt_s = {1.0 / sim['dt_s']:g} Hz")
    axes = mocap["axes"]
    if mocap["points"] == "tip":
        outputs = tuple(f"tip_{a}" for a in axes)
    else:
        outputs = tuple(f"c{i}_{a}" for i in range(mocap["n_points"]) for a in axes)
    cam = None
    if camera is not None:
        if camera["near_m"] >= camera["far_m"]:
            raise r.fail("camera.far_m", f"must be > camera.near_m = {camera['near_m']:g}")
        if camera["eye"] == camera["target"]:
            raise r.fail("camera.target", "must differ from camera.eye")
        if any(not 0.0 <= c <= 1.0 for c in camera["background_rgb"]):
            raise r.fail("camera.background_rgb", "must be three values in [0, 1]")
        cam = CameraSpec(**camera)
    if aruco is not None and cam is None:
        raise r.fail("aruco", "needs a [camera] to be seen")
    imus = []
    for i, im in enumerate(imus_raw):
        if im["segment"] not in seg_names:
            raise r.fail(f"imus[{i}].segment", f"names {im['segment']!r}, which is not a segment")
        if im["rate_hz"] > 1.0 / sim["dt_s"]:
            raise r.fail(f"imus[{i}].rate_hz", f"must be <= 1 / sim.dt_s = {1.0 / sim['dt_s']:g} Hz")
        imus.append(ImuConfig(**im))

    if board["min_pulse_s"] > board["pwm_period_s"] / 2:
        raise r.fail("board.min_pulse_s", f"must be <= board.pwm_period_s / 2 = "
                                          f"{board['pwm_period_s'] / 2:g} s")
    if board["pwm_period_s"] < sim["dt_s"]:
        raise r.fail("board.pwm_period_s", f"must be >= sim.dt_s = {sim['dt_s']:g} s")
    if sim["max_substep_s"] > sim["dt_s"]:
        raise r.fail("sim.max_substep_s", f"must be <= sim.dt_s = {sim['dt_s']:g} s")

    return ChainRobotConfig(
        robot=ChainRobotInfo(name=robot["name"], description=robot["description"],
                             actuator=actuator, inputs=robot["inputs"], outputs=outputs),
        base=BaseConfig(**base),
        segments=tuple(segments),
        board=BoardConfig(**board, pid=PidConfig(**pid)),
        sim=SimConfig(**sim),
        mocap=ChainMocapConfig(**mocap),
        pneumatics=pneumatics, chambers=tuple(chambers), actuation=actuation, sensor=sensor,
        motor=motor, rods=tuple(rods),
        fluid=FluidConfig(**fluid) if fluid is not None else None,
        camera=cam,
        aruco=ArucoSpec(**aruco) if aruco is not None else None,
        imus=tuple(imus),
        source=spath, lines=dict(r.lines))
