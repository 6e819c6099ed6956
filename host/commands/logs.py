"""``softloop log summary FILE``: what a run's file holds, read with the tools a robotics lab uses.

- ``.mcap`` (``run.mcap``, ``log_<run>.mcap``; :mod:`host.loop.mcap_log`): read with ``mcap``'s
  reader: profile and library, each channel's topic, schema (name and encoding), message
  encoding and message count, the time span of the messages, the metadata records;
- ``.csv`` (``log.csv``, ``log_<run>.csv``): the columns with the units their names end in
  (``t_s``, ``p_0_pa``, ``duty_0_pct``, ``tip_x_m``: :data:`UNITS`), the rows, the time span of
  the ``t_s`` column (a log from before the units: ``t``);
- ``.asc`` / ``.blf`` / ``.log`` (``can.log``: a CAN trace, :mod:`host.protocol.trace`): read with
  python-can's reader, each frame decoded with the project's DBC (``protocol/softloop.dbc``,
  cantools): frames per message name, sent (Tx) and received (Rx), frames of an id the DBC does
  not know or that do not decode, the time span.

A file that cannot be read as its suffix says (cut short, not that format), or whose suffix is
none of these, is refused with a one-line error (:class:`LogFileError`; exit 1).
"""

from __future__ import annotations

import csv
import datetime as _dt
from pathlib import Path

from host.errors import SoftLoopError

__all__ = ["LogFileError", "UNITS", "summarize", "format_summary", "cmd_log_summary", "add_log_parser"]

#: the unit a CSV column's name ends in (``_s``, ``_pa``, ...) -> the unit
UNITS = {"s": "s", "ms": "ms", "pa": "Pa", "kpa": "kPa", "m": "m", "mm": "mm", "pct": "%", "rad": "rad",
         "deg": "deg", "hz": "Hz"}

#: what ``softloop log summary`` reads, by suffix
SUFFIXES = {".mcap": "MCAP", ".csv": "CSV log", ".asc": "CAN trace (Vector ASC)",
            ".blf": "CAN trace (Vector BLF)", ".log": "CAN trace (candump -L)"}


class LogFileError(SoftLoopError):
    """A file ``softloop log summary`` cannot read (the message names it and why)."""


def _why(e: BaseException) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def summarize(path) -> dict:
    """What ``path`` holds (a JSON-able dict; ``format`` says which reader read it)."""
    path = Path(path)
    if path.is_dir():
        raise LogFileError(f"{path} is a folder: give one of its files (run.mcap, log.csv, can.log)")
    if not path.is_file():
        raise LogFileError(f"no file at {path}")
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise LogFileError(f"{path}: unknown file type {suffix or '(no suffix)'}: log summary reads "
                           + ", ".join(f"{s} ({n})" for s, n in SUFFIXES.items()))
    if suffix == ".mcap":
        return summarize_mcap(path)
    if suffix == ".csv":
        return summarize_csv(path)
    return summarize_can(path)


def summarize_mcap(path: Path) -> dict:
    """An MCAP file's header, channels (topic, schema, message count), time span and metadata,
    from its summary section (the statistics record); its last chunk is read too (CRC and
    compression checked). A file without a summary (cut short: every SoftLoop writer ends its
    files with one) or that does not parse is refused."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            header = reader.get_header()
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise LogFileError(f"{path}: an MCAP file with no summary section (cut short, or written "
                                   "without statistics): not a whole file")
            st = summary.statistics
            channels = []
            for cid, ch in sorted(summary.channels.items()):
                sc = summary.schemas.get(ch.schema_id)
                channels.append({"topic": ch.topic, "schema": sc.name if sc else None,
                                 "schema_encoding": sc.encoding if sc else None,
                                 "message_encoding": ch.message_encoding,
                                 "messages": int(st.channel_message_counts.get(cid, 0)),
                                 "metadata": dict(ch.metadata)})
            metadata = [{"name": m.name, "metadata": dict(m.metadata)} for m in reader.iter_metadata()]
            # the last chunk read whole (its CRC and compression checked): a file damaged
            # inside its data fails here, not only one whose footer is broken
            for _ in reader.iter_messages(starting_at=st.message_end_time):
                pass
    except LogFileError:
        raise
    except Exception as e:  # mcap raises its own errors, struct / zstd / lz4 / EOF ones on a damaged file
        raise LogFileError(f"{path}: not a readable MCAP file ({_why(e)})") from None
    n = int(st.message_count)
    return {"file": str(path), "format": "mcap", "profile": header.profile, "library": header.library,
            "messages": n, "channels": channels, "metadata": metadata,
            "start_s": st.message_start_time / 1e9 if n else None,
            "end_s": st.message_end_time / 1e9 if n else None,
            "duration_s": (st.message_end_time - st.message_start_time) / 1e9 if n else None}


def _unit(name: str) -> str | None:
    head, _, tail = name.rpartition("_")
    return UNITS.get(tail.lower()) if head else None


def summarize_csv(path: Path) -> dict:
    """A CSV log's columns (name, unit from its suffix), rows and the time span of its ``t_s``
    (or ``t``) column; a row of another width than the header, or a time that is not a number,
    is refused naming its line."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rd = csv.reader(f)
            header = next(rd, None)
            if not header or not any(h.strip() for h in header):
                raise LogFileError(f"{path}: empty, no header: not a CSV log")
            tcol = next((i for i, h in enumerate(header) if h in ("t_s", "t")), None)
            rows = 0
            first = last = None
            for row in rd:
                if not row:
                    continue
                if len(row) != len(header):
                    raise LogFileError(f"{path} line {rd.line_num}: {len(row)} fields, the header has "
                                       f"{len(header)}: not a whole CSV log")
                rows += 1
                if tcol is not None:
                    try:
                        t = float(row[tcol])
                    except ValueError:
                        raise LogFileError(f"{path} line {rd.line_num}: time {row[tcol]!r} is not a number") from None
                    if first is None:
                        first = t
                    last = t
    except LogFileError:
        raise
    except (UnicodeDecodeError, csv.Error) as e:
        raise LogFileError(f"{path}: not a CSV text file ({_why(e)})") from None
    cols = [{"name": h, "unit": _unit(h)} for h in header]
    return {"file": str(path), "format": "csv", "columns": cols, "rows": rows,
            "time_column": header[tcol] if tcol is not None else None,
            "units_in_header": any(c["unit"] for c in cols),
            "start_s": first, "end_s": last,
            "duration_s": (last - first) if first is not None else None}


def summarize_can(path: Path) -> dict:
    """A CAN trace read with python-can, each frame decoded with the project's DBC: frames per
    message name (Tx: sent by the host, Rx: received), ids the DBC does not know, frames that do
    not decode, and the time span."""
    import can

    from host.protocol.dbc import load_db

    db = load_db()
    per: dict = {}
    unknown: dict = {}
    bad = 0
    frames = 0
    first = last = None
    try:
        for m in can.LogReader(str(path)):
            frames += 1
            ts = float(m.timestamp)
            first = ts if first is None else first
            last = ts
            direction = "rx" if m.is_rx else "tx"
            try:
                msg = db.get_message_by_frame_id(m.arbitration_id)
            except KeyError:
                key = f"0x{m.arbitration_id:03X}"
                unknown[key] = unknown.get(key, 0) + 1
                continue
            try:
                msg.decode(bytes(m.data))
            except Exception:  # cantools: a wrong length or a multiplexer value outside the DBC's
                bad += 1
            c = per.setdefault(msg.name, {"tx": 0, "rx": 0})
            c[direction] += 1
    except Exception as e:  # python-can's readers: ValueError on a bad .log line, BLFParseError, ...
        raise LogFileError(f"{path}: not a readable {SUFFIXES[path.suffix.lower()]} "
                           f"(after {frames} frames: {_why(e)})") from None
    if frames == 0:
        raise LogFileError(f"{path}: no CAN frames in it: not a {SUFFIXES[path.suffix.lower()]}, or empty")
    start_utc = None
    if first is not None and first > 1e8:  # an absolute time (the run's date), not seconds from 0
        start_utc = _dt.datetime.fromtimestamp(first, _dt.timezone.utc).isoformat(timespec="milliseconds")
    return {"file": str(path), "format": SUFFIXES[path.suffix.lower()], "frames": frames,
            "messages": dict(sorted(per.items())), "unknown_ids": dict(sorted(unknown.items())),
            "undecodable": bad, "start": first, "start_utc": start_utc,
            "duration_s": (last - first) if first is not None else None}


def _span(d: dict) -> str:
    if d.get("duration_s") is None:
        return "no time span (no rows)"
    if "start_s" in d:
        return f"{d['start_s']:.3f} .. {d['end_s']:.3f} s ({d['duration_s']:.3f} s)"
    return f"{d['duration_s']:.3f} s from {d['start_utc'] or d['start']}"


def format_summary(d: dict) -> str:
    """The summary as text (a few lines)."""
    lines = []
    if d["format"] == "mcap":
        lines.append(f"{d['file']}: MCAP, {len(d['channels'])} channels, {d['messages']} messages, "
                     f"time {_span(d)}; library {d['library']!r}" + (f", profile {d['profile']!r}" if d["profile"] else ""))
        w = max((len(c["topic"]) for c in d["channels"]), default=5)
        s = max((len(c["schema"] or "-") for c in d["channels"]), default=6)
        for c in d["channels"]:
            unit = c["metadata"].get("unit")
            lines.append(f"  {c['topic']:<{w}}  {c['schema'] or '-':<{s}}  {c['messages']:>8} messages  "
                         f"({c['message_encoding']}, {c['schema_encoding'] or 'no schema'})" + (f"  {unit}" if unit else ""))
        for m in d["metadata"]:
            lines.append(f"  metadata {m['name']}: " + ", ".join(f"{k} {v}" for k, v in m["metadata"].items()))
    elif d["format"] == "csv":
        cols = ", ".join(f"{c['name']} [{c['unit']}]" if c["unit"] else c["name"] for c in d["columns"])
        lines.append(f"{d['file']}: CSV, {len(d['columns'])} columns, {d['rows']} rows, time {_span(d)}"
                     + ("" if d["units_in_header"] else "; no units in its header (a log from before units)"))
        lines.append(f"  columns: {cols}")
    else:
        lines.append(f"{d['file']}: {d['format']}, {d['frames']} frames, {_span(d)}")
        w = max((len(k) for k in d["messages"]), default=4)
        for name, c in d["messages"].items():
            lines.append(f"  {name:<{w}}  Tx {c['tx']:>7}  Rx {c['rx']:>7}")
        if d["unknown_ids"]:
            lines.append("  ids not in the DBC: " + ", ".join(f"{k} x{v}" for k, v in d["unknown_ids"].items()))
        if d["undecodable"]:
            lines.append(f"  frames that do not decode with the DBC: {d['undecodable']}")
    return "\n".join(lines)


def _dumps(obj) -> str:
    from host.jsonout import dumps

    return dumps(obj)


def cmd_log_summary(args) -> int:
    d = summarize(args.file)
    print(_dumps(d) if args.json else format_summary(d))
    return 0


DESCRIPTION = """\
Print what a run's file holds. Every run writes, in its --out folder:

  log.csv   (log_predictive.csv, log_baseline.csv) one row per 1 ms tick; units in the column
            names: t_s (simulated time), sp_<c>_pa set-points, p_<c>_pa the simulator's chamber
            pressures (gauge), fw_p_<c>_pa the firmware's telemetry, duty_<c>_pct valve duty,
            tip_x_m / tip_z_m (tip_y_m) the true tip, mocap_*_m the motion capture, state the
            firmware's state code (FW_HEARTBEAT.STATE); a motor robot's x_<c>_m, fw_x_<c>_m and
            sp_<c>_m instead (rod positions)
  run.mcap  (log_<run>.mcap) the same run for Foxglove and the mcap tools: JSON messages with
            jsonschema schemas, timestamps {sec, nsec} in simulated time; /pressures every tick,
            /setpoints, /valve_duties, /tip (true and measured), /tip/pose (foxglove.PoseInFrame),
            /firmware_state at 100 Hz; predictive runs /reference and /solver_status; a camera's
            frames on /camera (foxglove.CompressedImage, PNG)
  can.log   every CAN frame both ways (candump -L; --can-log FILE.asc / .blf for Vector's
            formats), decoded here with protocol/softloop.dbc

For .mcap: channels, schemas, message counts, time span, metadata. For .csv: columns with their
units, rows, time span. For a CAN trace (.asc, .blf, .log): frames per DBC message name, sent
(Tx) and received (Rx), and the time span. A file that is cut short or not what its suffix
says: a one-line error, exit 1."""


def add_log_parser(sub) -> None:
    """``softloop log summary FILE [--json]``."""
    import argparse

    lg = sub.add_parser("log", help="what a run's log files hold (log summary FILE: .mcap, .csv, CAN trace)",
                        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    lsub = lg.add_subparsers(dest="log_cmd", metavar="ACTION", required=True)
    s = lsub.add_parser("summary", help="print what FILE holds: an MCAP file's channels, a CSV log's columns "
                                        "and units, a CAN trace's frames per message",
                        description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("file", type=Path, metavar="FILE",
                   help="a run's run.mcap / log_<run>.mcap, log.csv / log_<run>.csv, or CAN trace (.log, .asc, .blf)")
    s.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    s.set_defaults(fn=cmd_log_summary)
