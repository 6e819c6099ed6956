"""A run's log as an MCAP file (``run.mcap``; a predictive run's ``log_<run>.mcap``) that Foxglove
and the ``mcap`` tools open as they are.

Every message is JSON (message encoding ``json``) on a channel whose schema is a JSON Schema
(schema encoding ``jsonschema``), as Foxglove's conventions want: each message has a
``timestamp`` ``{sec, nsec}`` in the run's simulated time (seconds since the run started; on a
real robot, wall-clock seconds since it started), and its MCAP log time and publish time are
the same instant in nanoseconds. A value that was not measured (the firmware's telemetry
before its first report: NaN in ``log.csv``) is ``null``. Foxglove's own schemas are used where
one fits (``foxglove.PoseInFrame`` for the tip, ``foxglove.CompressedImage`` for camera frames:
PNG bytes in base64, as Foxglove's JSON encoding writes bytes), SoftLoop's otherwise.

Topics: ``/pressures`` (``/positions``) has one message per ``log.csv`` row (every 1 ms tick), at
the row's ``t_s``; the other row topics one per row at a multiple of 10 ms (100 Hz: the rate of
the firmware's telemetry and of the host's set-points; the values are the row's, as in
``log.csv``); ``/solver_status`` and ``/camera`` one per report or frame:

=====================  ============================  ===========================================
topic                  schema                        what
=====================  ============================  ===========================================
``/setpoints``         ``softloop.Setpoints``        set-points per chamber (Pa): the host's, or
                                                     in a predictive run the firmware's own
                       ``softloop.MotorSetpoints``   a motor robot's: rod positions (m)
``/pressures``         ``softloop.Pressures``        chamber pressures (Pa, gauge): the
                                                     simulator's (a real robot: the board's
                                                     readings) and the firmware's telemetry
``/positions``         ``softloop.RodPositions``     a motor robot's rod positions (m), instead
``/valve_duties``      ``softloop.ValveDuties``      valve duty per chamber, % (+inlet, -exhaust)
``/motor_duties``      ``softloop.MotorDuties``      a motor robot's H-bridge duty, %, instead
``/tip``               ``softloop.Tip``              the tip (m, motion-capture frame): true
                                                     (simulator) and measured (motion capture)
``/tip/pose``          ``foxglove.PoseInFrame``      the same tip (true; a real robot: measured)
                                                     for Foxglove's 3D panel, frame ``mocap``
                                                     (a planar arm's y: 0, its plane)
``/firmware_state``    ``softloop.FirmwareState``    FW_HEARTBEAT.STATE (10 Hz, held between)
``/reference``         ``softloop.Reference``        predictive runs: the tip reference y_ref
                                                     and the tip's distance to it
``/solver_status``     ``softloop.SolverStatus``     predictive runs: one per SOLVER_STATUS
                                                     frame, at the tick it came
``/camera``            ``foxglove.CompressedImage``  robots with a camera, when the run
                                                     recorded frames: one per frame
=====================  ============================  ===========================================

A metadata record ``softloop.run`` holds what the run was (robot, link, program, seed, ...),
and each channel's metadata its unit and channel names. The file is written whole or not at all
(:func:`host.fileio.atomic_file`): a run or a write interrupted leaves no partial file.
"""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path
from typing import Callable, Iterable

from host import jsonout
from host.errors import SoftLoopError
from host.fileio import atomic_file

__all__ = ["SCHEMAS", "TOPICS", "write_run_mcap", "write_result_mcap", "tracking_reference", "encode_image"]

#: the rate of every topic but the channel values': the firmware's telemetry (and the host's
#: set-points, the motion capture of the shipped robots) come at 100 Hz, and a 1 kHz message on
#: each topic would cost as much time to write as the run takes (mcap's writer, ~20 us a message)
TELEMETRY_HZ = 100.0

#: the library string in the MCAP header
LIBRARY = "softloop (mcap-python)"

_TIME = {"type": "object", "title": "time",
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
         "required": ["sec", "nsec"]}


def _time(desc: str) -> dict:
    return {**_TIME, "description": desc}


_NUMS = {"type": "array", "items": {"type": ["number", "null"]}}


def _channels(title: str, desc: str, unit: str, values: str, firmware: str | None = None) -> dict:
    props = {"timestamp": _time("simulated time of the log row"),
             "unit": {"type": "string", "const": unit, "description": "unit of the values"},
             "values": {**_NUMS, "description": values}}
    req = ["timestamp", "unit", "values"]
    if firmware is not None:
        props["firmware"] = {**_NUMS, "description": firmware}
        req.append("firmware")
    return {"title": title, "description": desc, "type": "object", "properties": props, "required": req}


_POINT = {"type": "object", "properties": {a: {"type": "number"} for a in "xyz"}, "required": ["x", "z"]}

#: schema name -> JSON Schema (draft 2020-12; Foxglove's well-known ones as Foxglove publishes
#: them, with ``required`` lists added)
SCHEMAS: dict[str, dict] = {
    "softloop.Setpoints": _channels(
        "softloop.Setpoints", "Set-point per channel", "Pa",
        "set-point per channel in channel order: chamber pressure (Pa, gauge)"),
    "softloop.MotorSetpoints": _channels(
        "softloop.MotorSetpoints", "Rod position set-point per motor", "m", "set-point per motor (m)"),
    "softloop.Pressures": _channels(
        "softloop.Pressures", "Chamber pressures", "Pa",
        "pressure per chamber (Pa, gauge): the simulator's (a real robot: the board's readings)",
        "the firmware's pressure telemetry per chamber (Pa, 100 Hz, held between reports; null before the first)"),
    "softloop.RodPositions": _channels(
        "softloop.RodPositions", "Rod positions of a motor robot", "m",
        "rod position per motor (m): the simulator's (a real robot: the board's readings)",
        "the firmware's position telemetry per motor (m, 100 Hz, held between reports; null before the first)"),
    "softloop.ValveDuties": _channels(
        "softloop.ValveDuties", "Valve duty per chamber (the firmware's telemetry, 100 Hz)", "%",
        "valve duty per chamber, % of the PWM period (+ inlet, - exhaust)"),
    "softloop.MotorDuties": _channels(
        "softloop.MotorDuties", "H-bridge duty per motor (the firmware's telemetry, 100 Hz)", "%",
        "H-bridge duty per motor, % (+ forward, - reverse)"),
    "softloop.Tip": {
        "title": "softloop.Tip", "description": "The robot's tip in the motion-capture frame (m)",
        "type": "object",
        "properties": {
            "timestamp": _time("simulated time of the log row"),
            "frame_id": {"type": "string", "description": "frame of the positions"},
            "true": {"oneOf": [_POINT, {"type": "null"}],
                     "description": "the simulator's tip (m); null on a real robot (there is no true tip). "
                                    "A planar arm's has x and z only"},
            "measured": {"oneOf": [_POINT, {"type": "null"}],
                         "description": "the latest motion-capture sample (m; the tip markers' position as "
                                        "the firmware received it); null where the robot has no tip sample"}},
        "required": ["timestamp", "frame_id", "true", "measured"]},
    "softloop.FirmwareState": {
        "title": "softloop.FirmwareState", "description": "The firmware's state (FW_HEARTBEAT.STATE, 10 Hz)",
        "type": "object",
        "properties": {"timestamp": _time("simulated time of the log row"),
                       "state": {"type": "string", "description": "state name (the DBC's value table); "
                                                                   "UNKNOWN before the first heartbeat"},
                       "code": {"type": "integer", "description": "state code; -1 before the first heartbeat"}},
        "required": ["timestamp", "state", "code"]},
    "softloop.Reference": {
        "title": "softloop.Reference",
        "description": "The tip reference of a predictive run and the tip's distance to it",
        "type": "object",
        "properties": {"timestamp": _time("simulated time of the log row"),
                       "tau_s": {"type": "number", "description": "reference time (s): simulated time less "
                                                                  "the first solvable predictive step's"},
                       "scored": {"type": "boolean", "description": "the row counts in the tracking error "
                                                                    "(tau_s >= 0)"},
                       "x": {"type": "number", "description": "reference tip x (m); held at its start before tau 0"},
                       "z": {"type": "number", "description": "reference tip z (m)"},
                       "error_m": {"type": ["number", "null"],
                                   "description": "Euclidean distance of the tip (x, z) to the reference (m)"}},
        "required": ["timestamp", "tau_s", "scored", "x", "z", "error_m"]},
    "softloop.SolverStatus": {
        "title": "softloop.SolverStatus", "description": "One predictive step of the firmware (SOLVER_STATUS)",
        "type": "object",
        "properties": {"timestamp": _time("simulated time of the tick the frame arrived"),
                       "step": {"type": "integer", "minimum": 0},
                       "status": {"type": "string", "description": "SOLVED, WARMUP, ... (the DBC's value table)"},
                       "error": {"type": "integer"}, "iterations": {"type": "integer", "minimum": 0},
                       "fail_streak": {"type": "integer", "minimum": 0},
                       "held": {"type": "boolean", "description": "the step held its last input"}},
        "required": ["timestamp", "step", "status", "error", "iterations", "fail_streak", "held"]},
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame", "description": "A timestamped pose for an object or reference frame in 3D space",
        "$comment": "Foxglove's well-known schema (https://github.com/foxglove/schemas), required lists added",
        "type": "object",
        "properties": {
            "timestamp": _time("Timestamp of pose"),
            "frame_id": {"type": "string", "description": "Frame of reference for pose position and orientation"},
            "pose": {"title": "foxglove.Pose", "description": "Pose in 3D space", "type": "object",
                     "properties": {
                         "position": {"title": "foxglove.Vector3", "type": "object",
                                      "properties": {a: {"type": "number"} for a in "xyz"},
                                      "required": ["x", "y", "z"]},
                         "orientation": {"title": "foxglove.Quaternion", "type": "object",
                                         "properties": {a: {"type": "number"} for a in "xyzw"},
                                         "required": ["x", "y", "z", "w"]}},
                     "required": ["position", "orientation"]}},
        "required": ["timestamp", "frame_id", "pose"]},
    "foxglove.CompressedImage": {
        "title": "foxglove.CompressedImage", "description": "A compressed image",
        "$comment": "Foxglove's well-known schema (https://github.com/foxglove/schemas), required lists added",
        "type": "object",
        "properties": {
            "timestamp": _time("Timestamp of image"),
            "frame_id": {"type": "string", "description": "Frame of reference for the image"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
            "format": {"type": "string", "description": "Image format: png"}},
        "required": ["timestamp", "frame_id", "data", "format"]},
}

#: topic -> the schema(s) its messages have (which topics a file has depends on the run)
TOPICS = {"/setpoints": ("softloop.Setpoints", "softloop.MotorSetpoints"), "/pressures": ("softloop.Pressures",),
          "/positions": ("softloop.RodPositions",), "/valve_duties": ("softloop.ValveDuties",),
          "/motor_duties": ("softloop.MotorDuties",), "/tip": ("softloop.Tip",),
          "/tip/pose": ("foxglove.PoseInFrame",), "/firmware_state": ("softloop.FirmwareState",),
          "/reference": ("softloop.Reference",), "/solver_status": ("softloop.SolverStatus",),
          "/camera": ("foxglove.CompressedImage",)}


def _ns(t: float) -> int:
    return int(round(t * 1e9))


def _stamp(ns: int) -> dict:
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _num(v):
    """A finite float, or None (NaN / inf: not measured)."""
    v = float(v)
    return v if math.isfinite(v) else None


def _point(axes, vals):
    if any(not math.isfinite(v) for v in vals):
        return None
    return dict(zip(axes, (float(v) for v in vals)))


def encode_image(frame) -> bytes:
    """A camera frame (H x W grey or H x W x 3 RGB, uint8) as PNG bytes (lossless)."""
    import cv2
    import numpy as np

    a = np.asarray(frame)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] not in (1, 3)):
        raise SoftLoopError(f"a camera frame must be H x W or H x W x 3 uint8, got {a.shape} {a.dtype}")
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_RGB2BGR)  # OpenCV writes BGR
    ok, buf = cv2.imencode(".png", a)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 image
        raise SoftLoopError("OpenCV could not encode a camera frame as PNG")
    return buf.tobytes()


def tracking_reference(ref, t0: float, idx) -> Callable[[float], tuple]:
    """A predictive run's reference for :func:`write_run_mcap`: ``t -> (x, z, tau_s)``, y_ref at
    reference time tau = t - t0 (held at its start before 0), ``idx`` = (x index, z index) of the
    reference's outputs (as :func:`host.loop.predictive.run_tracking` scores it)."""
    xi, zi = idx

    def at(t: float) -> tuple:
        tau = t - t0
        y = ref(max(0.0, tau))
        return float(y[xi]), float(y[zi]), tau

    return at


def write_run_mcap(path, log: dict, *, channel_names: Iterable[str] | None = None, live: bool = False,
                   solver: list | None = None, reference: Callable[[float], tuple] | None = None,
                   images: list | None = None, image_times: list | None = None,
                   info: dict | None = None, rate_hz: float | None = TELEMETRY_HZ) -> Path:
    """Write a run's log (:class:`~host.loop.runner.RunResult`'s ``log``: the columns of
    ``log.csv``) as an MCAP file at ``path``, atomically; see the module's docstring for the topics.

    channel_names : the chambers' (or motors') names, for the channels' metadata
    live : a real robot's log (its ``tip_*`` are the measured tip: no true tip)
    solver : a predictive run's SOLVER_STATUS records (``Telemetry.solver``: step, status, ...,
        ``t_s``), written on ``/solver_status``
    reference : ``t -> (x, z, tau_s)`` (:func:`tracking_reference`), written on ``/reference``
    images, image_times : camera frames and their simulated times (s), on ``/camera`` as PNG
    info : what the run was (robot, link, program, seed, ...), the ``softloop.run`` metadata
    rate_hz : the topics other than ``/pressures`` (``/positions``) take the rows at multiples of
        1 / rate_hz s (default :data:`TELEMETRY_HZ`); None: every row
    """
    from mcap.writer import CompressionType, Writer

    every = None if rate_hz is None else float(rate_hz)  # rows at multiples of 1 / rate_hz s
    t = log.get("t")
    if t is None:
        raise SoftLoopError("this log has no 't' column: it is not a run's log (RunResult.log)")
    n_rows = len(t)
    motor = "x_0" in log
    v = "x" if motor else "p"
    n = sum(1 for c in log if c.startswith(f"{v}_") and c[2:].isdigit())
    names = list(channel_names) if channel_names is not None else [str(c) for c in range(n)]
    sp_cols = [log[f"sp_{c}"] for c in range(n)]
    val_cols = [log[f"{v}_{c}"] for c in range(n)]
    fw_cols = [log[f"fw_{v}_{c}"] for c in range(n)]
    duty_cols = [log[f"duty_{c}"] for c in range(n)]
    axes = [a for a in ("x", "y", "z") if f"tip_{a}" in log]
    tip_cols = [log[f"tip_{a}"] for a in axes]
    # the measured tip: mocap_x / mocap_z (planar arm) or mocap_tip_x ... (a chain robot's tip outputs)
    m_axes, m_cols = [], []
    for a in ("x", "y", "z"):
        for c in (f"mocap_{a}", f"mocap_tip_{a}"):
            if c in log:
                m_axes.append(a)
                m_cols.append(log[c])
    if m_axes and m_axes != axes:
        m_axes, m_cols = [], []  # the motion capture does not sample the tip itself
    state = log.get("state", [])
    if images and (image_times is None or len(image_times) != len(images)):
        raise SoftLoopError(f"{len(images)} camera frames but {0 if image_times is None else len(image_times)} "
                            "frame times")
    from host.protocol.enums import State

    state_name = {int(s): s.name for s in State}
    unit = "m" if motor else "Pa"
    what = "motor" if motor else "chamber"
    meta = {"unit": unit, "channels": ",".join(names), "channel_kind": what}
    dumps = json.JSONEncoder(allow_nan=False, separators=(",", ":")).encode  # strict: a NaN left is a bug

    with atomic_file(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start(profile="", library=LIBRARY)
        schema_ids: dict = {}

        def channel(topic: str, schema: str, md: dict | None = None) -> int:
            if schema not in schema_ids:
                schema_ids[schema] = w.register_schema(schema, "jsonschema", json.dumps(SCHEMAS[schema]).encode())
            return w.register_channel(topic, "json", schema_ids[schema], metadata=md or {})

        if info:
            w.add_metadata("softloop.run", {str(k): val if isinstance(val, str) else jsonout.dumps(val)
                                            for k, val in info.items()})
        ch_sp = channel("/setpoints", "softloop.MotorSetpoints" if motor else "softloop.Setpoints", meta)
        ch_val = channel("/positions" if motor else "/pressures",
                         "softloop.RodPositions" if motor else "softloop.Pressures", meta)
        ch_duty = channel("/motor_duties" if motor else "/valve_duties",
                          "softloop.MotorDuties" if motor else "softloop.ValveDuties", {**meta, "unit": "%"})
        ch_tip = channel("/tip", "softloop.Tip", {"unit": "m", "frame_id": "mocap"}) if axes else None
        ch_pose = channel("/tip/pose", "foxglove.PoseInFrame", {"unit": "m", "frame_id": "mocap"}) if axes else None
        ch_state = channel("/firmware_state", "softloop.FirmwareState") if state else None
        ch_ref = channel("/reference", "softloop.Reference", {"unit": "m"}) if reference is not None else None
        ch_solver = channel("/solver_status", "softloop.SolverStatus") if solver else None
        ch_cam = channel("/camera", "foxglove.CompressedImage", {"format": "png"}) if images else None
        add = w.add_message
        seq: dict = {}

        def put(ch: int, ns: int, msg: dict) -> None:
            s = seq[ch] = seq.get(ch, -1) + 1
            add(ch, ns, dumps(msg).encode(), ns, s)

        # the per-row messages, with the solver reports and camera frames merged in time order
        extra: list = []
        for r in solver or ():
            extra.append((_ns(r["t_s"]), 0, r))
        for ti, im in zip(image_times or (), images or ()):
            extra.append((_ns(ti), 1, im))
        extra.sort(key=lambda e: (e[0], e[1]))
        j = 0
        ident = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}

        def put_extra(e_ns: int, kind: int, item) -> None:
            if kind == 0:
                put(ch_solver, e_ns, {"timestamp": _stamp(e_ns), "step": int(item["step"]),
                                      "status": str(item["status"]), "error": int(item["error"]),
                                      "iterations": int(item["iterations"]),
                                      "fail_streak": int(item["fail_streak"]), "held": bool(item["held"])})
            else:
                put(ch_cam, e_ns, {"timestamp": _stamp(e_ns), "frame_id": "camera",
                                   "data": base64.b64encode(encode_image(item)).decode("ascii"), "format": "png"})

        for i in range(n_rows):
            ns = _ns(t[i])
            while j < len(extra) and extra[j][0] <= ns:
                put_extra(*extra[j])
                j += 1
            ts = _stamp(ns)
            put(ch_val, ns, {"timestamp": ts, "unit": unit, "values": [_num(col[i]) for col in val_cols],
                             "firmware": [_num(col[i]) for col in fw_cols]})
            if every is not None and abs(t[i] * every - round(t[i] * every)) > 1e-6:
                continue  # the rest at the telemetry rate
            put(ch_sp, ns, {"timestamp": ts, "unit": unit, "values": [_num(col[i]) for col in sp_cols]})
            put(ch_duty, ns, {"timestamp": ts, "unit": "%", "values": [_num(col[i]) for col in duty_cols]})
            if ch_tip is not None:
                measured = _point(m_axes, [col[i] for col in m_cols]) if m_axes else None
                true = None if live else _point(axes, [col[i] for col in tip_cols])
                put(ch_tip, ns, {"timestamp": ts, "frame_id": "mocap", "true": true, "measured": measured})
                shown = measured if live else true
                if shown is not None:  # a pose needs a position: rows without one are left out
                    put(ch_pose, ns, {"timestamp": ts, "frame_id": "mocap",
                                      "pose": {"position": {"x": shown["x"], "y": shown.get("y", 0.0),
                                                            "z": shown["z"]}, "orientation": ident}})
            if ch_state is not None:
                code = int(state[i])
                put(ch_state, ns, {"timestamp": ts, "state": state_name.get(code, "UNKNOWN"), "code": code})
            if ch_ref is not None:
                x, z, tau = reference(t[i])
                tx, tz = log["tip_x"][i], log["tip_z"][i]
                put(ch_ref, ns, {"timestamp": ts, "tau_s": float(tau), "scored": tau >= 0.0, "x": x, "z": z,
                                 "error_m": _num(math.hypot(tx - x, tz - z))})
        for e in extra[j:]:  # reports that came after the last row (a step of the run's last tick)
            put_extra(*e)
        w.finish()
    return Path(path)


#: the run metrics that go into the ``softloop.run`` metadata record, when present
RUN_INFO_KEYS = ("robot", "actuator", "link", "program", "controller", "model_hash", "duration_s", "seed", "live")


def write_result_mcap(path, res, cfg=None, *, info: dict | None = None, **kw) -> Path:
    """:func:`write_run_mcap` of a :class:`~host.loop.runner.RunResult`: its log, its camera
    frames (``res.images``, at its samples' times) and, from ``res.metrics``, what the run was
    (:data:`RUN_INFO_KEYS`, updated with ``info``); ``cfg``: the robot (its chamber names)."""
    m = res.metrics
    meta = {k: m[k] for k in RUN_INFO_KEYS if k in m}
    meta.update(info or {})
    names = [c.name for c in cfg.chambers] if cfg is not None and hasattr(cfg, "chambers") else None
    images = list(res.images or [])
    times = [s[0] for s in res.samples[:len(images)]] if images else None
    return write_run_mcap(path, res.log, channel_names=names, live=bool(m.get("live")), images=images or None,
                          image_times=times, info=meta, **kw)
