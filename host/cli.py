"""softloop: the SoftLoop host command line.

Every command works against the emulated target (fw_emu) and the HIL simulator by default.

Conventions (:data:`EXIT_STATUS` is the ``--help`` epilog, the README says the same):

- exit status 0 success; 1 a refused input (a file, a robot, a model, a value the data refuses)
  or a failed run, one line ``softloop: error: ...`` on stderr; 2 a usage error: argparse's own
  (an unknown option, a missing argument, a value of the wrong type or range) and the options
  checked after parsing (:func:`check_usage`: options that exclude each other, lists such as
  ``--ranks``), the usage and ``softloop CMD: error: ...``; 130 interrupted (Ctrl-C).
  :func:`main` returns the status (argparse's ``SystemExit`` included), the entry point exits with it.
- stdout holds the command's output (a table, or one JSON document with ``--json``, written by
  :func:`host.jsonout.dumps`: strict, a value it cannot write is an error, exit 1); everything
  else goes to stderr through :mod:`logging`: the ``host`` logger, lines ``softloop: LEVEL:
  message``. Default level INFO (the progress lines a user saw before: what is being collected or
  run, an experiment's steps), ``-q/--quiet`` WARNING (warnings and errors only, and no progress
  bars: it implies ``--no-progress``), ``-v/--verbose`` DEBUG (fw_emu's command line and pid,
  timings, the arguments), ``-vv`` also other libraries' debug records (python-can, canopen, ...).
- ``--version``: the package version and the protocol versions the host speaks (the DBC's
  ``VERSION``, from which the firmware's CAN code is generated, and the serial frame version).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
import time
from pathlib import Path

from host.errors import SoftLoopError
from host.commands.common import DEFAULT_CAN_LOG, DEFAULT_HEADER, DEFAULT_MODEL, DEFAULT_OUT, fmt_value, one_line
from host.commands.experiment import cmd_experiment
from host.commands.learn import cmd_codegen, cmd_evaluate, cmd_flash, cmd_train
from host.commands.run import cmd_bench, cmd_collect, cmd_robots, cmd_run
from host.commands.robot_sim import add_robot_sim_parser
from host.commands.static_curve import cmd_static_curve


def _number(kind=float, low=None, low_open=True, high=None):
    """An argparse type: a finite ``kind`` (float or int) above ``low`` (or at it, where not
    ``low_open``) and at most ``high``; argparse turns the ValueError into a usage error naming
    the option (exit 2)."""
    def conv(text):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{'an integer' if kind is int else 'a number'} is needed, "
                                             f"got {text!r}") from None
        if kind is float and not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"a finite number is needed, got {text!r}")
        if low is not None and (v <= low if low_open else v < low):
            raise argparse.ArgumentTypeError(f"must be {'>' if low_open else '>='} {low:g}, got {text!r}")
        if high is not None and v > high:
            raise argparse.ArgumentTypeError(f"must be <= {high:g}, got {text!r}")
        return v
    conv.__name__ = kind.__name__  # argparse names the type in "invalid <name> value" messages
    return conv


POS_FLOAT = _number(float, 0.0)  # finite, > 0 (durations, periods, rates)
NONNEG_FLOAT = _number(float, 0.0, low_open=False)  # finite, >= 0 (weights)
POS_INT = _number(int, 0)  # >= 1
NONNEG_INT = _number(int, 0, low_open=False)  # >= 0
FRACTION = _number(float, 0.0, high=1.0)  # (0, 1]


def _number_list(kind=int, low=None, low_open=False, high=None, what="integers"):
    """An argparse type for a comma-separated list: each item through :func:`_number`; the
    option's value stays the text (the handlers parse it), so argparse only checks it (a bad
    item is a usage error naming the option, exit 2)."""
    item = _number(kind, low, low_open, high)

    def conv(text):
        parts = [v.strip() for v in str(text).split(",")]
        if not parts or any(not v for v in parts):
            raise argparse.ArgumentTypeError(f"comma-separated {what} are needed, got {text!r}")
        for v in parts:
            try:
                item(v)
            except argparse.ArgumentTypeError as e:
                raise argparse.ArgumentTypeError(f"comma-separated {what} are needed, got {text!r}: {e}") from None
        return text
    conv.__name__ = f"list of {what}"
    return conv


INT_LIST = _number_list(int, what="integers")  # --seeds
POS_INT_LIST = _number_list(int, 0, low_open=True, what="integers >= 1")  # --ranks, --horizons
FRACTION_LIST = _number_list(float, 0.0, low_open=True, high=1.0, what="numbers in (0, 1]")  # --fractions

#: the --help epilog; the README's "Exit status" says the same
EXIT_STATUS = """exit status:
  0    success
  1    a refused input (a missing or damaged file, a robot or model the command refuses, a value
       the data rules out) or a failed run: one line "softloop: error: ..." on stderr
  2    a usage error: an unknown option, a missing argument, a value of the wrong type or range,
       options that exclude each other (the usage, then "softloop COMMAND: error: ...")
  130  interrupted (Ctrl-C)

output: the command's table, or its JSON with --json (strict JSON: NaN and infinity as null), on
stdout; progress and diagnostics on stderr ("softloop: info: ...", -q for none, -v for more)."""


def package_version() -> str:
    """The installed distribution's version (``importlib.metadata``), else pyproject.toml's."""
    from importlib import metadata

    try:
        return metadata.version("softloop")
    except metadata.PackageNotFoundError:  # a checkout on PYTHONPATH, not installed
        import tomllib

        pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
        try:
            return tomllib.loads(pyproject.read_text())["project"]["version"]
        except (OSError, KeyError, tomllib.TOMLDecodeError):
            return "unknown"


def protocol_versions() -> dict:
    """The protocol the host speaks to the firmware: ``can``, protocol/softloop.dbc's ``VERSION``
    (the firmware's CAN packing code is generated from the same file) and ``serial_frame``, the
    framed serial link's version byte (host.protocol.framing.FRAME_VERSION, SL_FRAME_VERSION in
    firmware/src/comm/frame.h)."""
    from host.protocol.dbc import load_db
    from host.protocol.framing import FRAME_VERSION

    try:
        can = load_db().version or "unversioned"
    except (OSError, ValueError) as e:  # no checkout beside the package: say so, not a traceback
        can = f"unknown ({one_line(e)})"
    return {"can": can, "serial_frame": FRAME_VERSION}


def version_text() -> str:
    """``softloop --version``: e.g. ``softloop 0.1.0 (protocol softloop-1, serial frame version 1)``."""
    pv = protocol_versions()
    return f"softloop {package_version()} (protocol {pv['can']}, serial frame version {pv['serial_frame']})"


class _VersionAction(argparse.Action):
    """--version, its text made when asked (it reads the DBC), printed on stdout, exit 0."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0, help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        print(version_text())
        parser.exit(0)


# ------------------------------------------------------------------------------------ logging

#: the package's logger; every module logs to a child (logging.getLogger(__name__))
LOG = logging.getLogger("host")
log = logging.getLogger("host.cli")  # (not __name__: that is __main__ under python -m host.cli)


class _Stderr(logging.StreamHandler):
    """Writes each record to the ``sys.stderr`` of the moment (a redirect or a test's capture
    included), as logging's own last-resort handler does."""

    def __init__(self):
        super().__init__(sys.stderr)

    @property
    def stream(self):
        return sys.stderr

    @stream.setter
    def stream(self, value):  # StreamHandler.__init__ sets it
        pass


class _Format(logging.Formatter):
    """``softloop: info: message``; at DEBUG the logger's name too (``softloop: debug: host.x: ...``)."""

    def format(self, record):
        msg = record.getMessage()
        if record.levelno <= logging.DEBUG:
            msg = f"{record.name}: {msg}"
        if record.exc_info:
            msg += "\n" + self.formatException(record.exc_info)
        return f"softloop: {record.levelname.lower()}: {msg}"


def configure_logging(verbosity: int = 0) -> None:
    """The CLI's logging: -1 (``-q``) WARNING, 0 INFO, 1 (``-v``) DEBUG for the ``host`` logger;
    2 (``-vv``) also DEBUG for every other library's logger. One handler on stderr, installed
    once (``main`` may run many times in one process); the ``host`` logger still propagates, so
    a test's log capture sees its records."""
    global _root_level
    level = logging.WARNING if verbosity < 0 else logging.INFO if verbosity == 0 else logging.DEBUG
    root = logging.getLogger()
    for lg in (LOG, root):
        for h in [h for h in lg.handlers if isinstance(h, _Stderr)]:
            lg.removeHandler(h)
    if _root_level is not None:  # an earlier -vv in this process
        root.setLevel(_root_level)
        _root_level = None
    h = _Stderr()
    h.setFormatter(_Format())
    LOG.setLevel(level)
    if verbosity >= 2:  # everything: the handler on the root, host's records reach it by propagation
        _root_level = root.level
        root.addHandler(h)
        root.setLevel(logging.DEBUG)
    else:
        LOG.addHandler(h)


_root_level = None


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="planar_arm", help="robot name or TOML path (default: planar_arm)")
    p.add_argument("--link", default="slcan",
                   help="slcan | serial | serial-socket | socketcan:IFACE start fw_emu on that link "
                        "(default slcan; slcan and serial are ptys, serial-socket a Unix socket); "
                        "serial:PATH | can:INTERFACE:CHANNEL use an existing device (any python-can interface: "
                        "can:pcan:PCAN_USBBUS1, can:kvaser:0, can:gs_usb:0, can:socketcan:can0, "
                        "can:slcan:/dev/ttyACM0, can:virtual:NAME; options as ,KEY=VALUE, e.g. ,bitrate=500000)")
    p.add_argument("--duration", type=POS_FLOAT, default=None, metavar="S",
                   help="simulated seconds (default 10; with --controller: pre-roll + warm-up + one reference period)")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed (default 0)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where the log (CSV), plot (PNG) and metrics (JSON) go (default out/run-ROBOT-LINK)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_can_log_arg(p: argparse.ArgumentParser, where: str) -> None:
    p.add_argument("--can-log", default=DEFAULT_CAN_LOG, metavar="FILE",
                   help="record every CAN frame both ways (python-can's can.Logger; .asc, .blf or .log by the "
                        "suffix; time stamps in simulated time in lockstep) in FILE (default: " + where +
                        "; 'none': no trace)")


def cmd_demo(args) -> int:
    out = args.out
    print(f"SoftLoop demo: planar arm, fw_emu in lockstep over {args.link}, {args.duration} simulated s", flush=True)
    run_args = argparse.Namespace(robot="planar_arm", link=args.link, duration=args.duration, seed=0,
                                  out=out / "pressure", json=False, no_progress=args.no_progress,
                                  setpoints=None, controller="pressure", mode="pressure")
    cmd_run(run_args)
    print(f"pressure run done: plot, log and metrics are in {out / 'pressure'}", flush=True)
    if args.no_deepc:
        return 0
    from host.codegen.deepc_artifact import DEMO_DEEPC

    d = DEMO_DEEPC
    dd = out / "deepc"
    data, curve = dd / "babble_8hz.npz", dd / "static_curve.json"
    progress = ["--no-progress"] if args.no_progress else []
    print(f"\nDeePC in the firmware: babbling data ({d['trials']} x {d['duration_s']:.0f} s at {d['sample_hz']:.0f} Hz), "
          f"the curve the arm settles on (static-curve), then two DeePC models (the paper's form and the offset-free "
          f"one), each through train, codegen, flash --target emu, run --controller deepc --reference sine on that "
          f"curve, beside the open-loop feed-forward", flush=True)
    steps = [
        ["collect", "--robot", "planar_arm", "--duration", str(d["duration_s"]), "--trials", str(d["trials"]),
         "--sample-hz", str(d["sample_hz"]), "--out", str(data)] + progress,
        ["static-curve", "--dataset", str(data), "--out", str(curve), "--link", args.link] + progress,
    ]
    runs = {}
    for tag, extra, label in (("paper", [], "DeePC, the paper's form (SVD r 200)"),
                              ("offset_free", ["--offset-free"], "offset-free DeePC (SVD r 200)")):
        model, header, run = dd / f"deepc_{tag}.npz", dd / f"deepc_{tag}.h", dd / f"run_{tag}"
        steps += [
            ["train", "deepc", "--dataset", str(data), "--t-ini", str(d["t_ini"]), "--horizon", str(d["horizon"]),
             "--r", str(d["r"]), "--q", d["q"], "--r-weight", d["r_weight"], "--lambda-y", str(d["lambda_y"]),
             "--lambda-g", str(d["lambda_g"]), "--u-min", d["u_min"], "--u-max", d["u_max"],
             "--static-curve", str(curve), "--out", str(model)] + extra,
            ["codegen", str(model), "--out", str(header)],
            ["flash", "--target", "emu", "--header", str(header)],
            ["run", "--robot", "planar_arm", "--controller", "deepc", "--reference", "sine", "--model", str(model),
             "--header", str(header), "--link", args.link, "--out", str(run)]
            + ([] if tag == "paper" else ["--no-baseline"]) + progress,
        ]
        runs[tag] = (label, run)
    # each step as a command line of its own, with this one's -q / -v
    verbosity = ["-q"] if getattr(args, "quiet", False) else ["-v"] * getattr(args, "verbose", 0)
    for argv in steps:
        print("$ softloop " + " ".join(argv), flush=True)
        rc = main(verbosity + argv)
        if rc != 0:
            return rc
    print(demo_summary(runs))
    from host.loop.pil_check import pil_demo_lines

    print("\nprocessor in the loop: the board images in their emulators against fw_emu, in lockstep", flush=True)
    for line in pil_demo_lines(out, pressure_s=args.duration):
        print(line, flush=True)
    print(f"demo done: {out / 'pressure'} (pressure run), {runs['paper'][1]} and {runs['offset_free'][1]} "
          f"(DeePC tracking, plots and metrics)")
    return 0


def demo_summary(runs: dict) -> str:
    """The demo's table: tracking error on the settled curve of the feed-forward and both DeePC forms,
    read back from the runs' metrics.json."""
    import json

    ms = {tag: json.loads((run / "metrics.json").read_text()) for tag, (_, run) in runs.items()}
    rows = [("open-loop feed-forward (pressure PID)", ms["paper"]["baseline"], None)]
    rows += [(label, ms[tag], ms[tag]) for tag, (label, _) in runs.items()]
    lines = ["", "tracking the sine on the curve the arm settles on (100 s period, planar arm in lockstep):",
             f"  {'controller':<40} {'mean mm':>8} {'max mm':>8}  steps solved"]
    for label, m, pm in rows:
        if pm is None:
            solved = ""
        else:  # the warm-up steps (the past window filling) are not solves
            c = pm["solver_status_counts"]
            solved = f"{c.get('SOLVED', 0)} of {pm['predictive_steps'] - c.get('WARMUP', 0)}"
        # (a metric that measured no finite number is null in metrics.json: n/a)
        lines.append(f"  {label:<40} {fmt_value(m['mean_tracking_error_mm'], '8.2f'):>8} "
                     f"{fmt_value(m['max_tracking_error_mm'], '8.2f'):>8}  {solved}".rstrip())
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="softloop",
        description="SoftLoop host stack: run the emulated firmware against the HIL simulator,\n"
                    "measure it, and benchmark it.",
        epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action=_VersionAction,
                   help="print the package version and the firmware protocol version it speaks, and exit")
    _add_verbosity_args(p, top=True)
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND", required=True)

    r = sub.add_parser("run", help="closed-loop HIL run: fw_emu (or a board image in its emulator) against the "
                                   "simulated robot, or a real robot",
                       description="Start fw_emu (or, with --target, a board's image in QEMU / simavr), run a "
                                   "pressure set-point sequence in lockstep with the simulator, write a log (CSV), "
                                   "a plot (PNG) and metrics (JSON). With --link serial:PATH | can:... and --sensor "
                                   "SPEC: a board on a real robot, in real time, no simulator.")
    _add_run_args(r)
    r.add_argument("--sensor", default=None, metavar="SPEC",
                   help="a real robot (no simulator): with --link serial:PATH | can:..., the board runs on its own "
                        "clock and the host on the wall clock; SPEC is where the measurements come from: "
                        "mocap:TYPE:HOST:BODY, camera:DEVICE_OR_FILE or wire:PATH (softloop robot-sim's wiring "
                        "file); scoring is then on the measured tip (there is no true tip)")
    r.add_argument("--baud", type=POS_INT, default=None, metavar="N",
                   help="serial line rate of --link serial:PATH (default 1000000; a pty ignores it; a CAN link takes none)")
    r.add_argument("--target", choices=["fw_emu", "qemu-stm32f405", "simavr-atmega2560"], default=None,
                   help="the firmware in the loop: fw_emu (default), or the board's HIL image (make targets) in "
                        "qemu-system-arm (STM32F405, netduinoplus2) or simavr (ATmega2560), in lockstep on its "
                        "framed serial link whichever emulated --link is named")
    r.add_argument("--drives", default=None, metavar="epos4[:virtual[:NAME]]",
                   help="a motor robot's rods on CiA 402 drives (maxon EPOS4, profile position over CANopen) "
                        "instead of the firmware's motor loop (no fw_emu; --link is not used): epos4 or "
                        "epos4:virtual[:NAME] = simulated drives on python-can's virtual bus, in lockstep with "
                        "the simulator (the tendon arm); a drive that faults (EMCY) or stops answering "
                        "(heartbeat) stops the run, the others quick-stopped, exit 1")
    r.add_argument("--mode", choices=["pressure", "position"], default=None,
                   help="pressure: the firmware's pressure PID follows set-points (pneumatic robots); position: "
                        "its motor position PID follows rod set-points (the tendon arm); default: the robot's kind")
    r.add_argument("--images", action="store_true",
                   help="robots with a camera: render its frames at the camera's rate onto run.mcap's /camera "
                        "(foxglove.CompressedImage, PNG); off by default (rendering costs 0.1-3 s per simulated "
                        "second and the frames are held in memory)")
    r.add_argument("--setpoints", type=Path, default=None, metavar="CSV",
                   help="set-points from a CSV (header t_s,chamber_0_kpa,...; zero-order hold) "
                        "instead of the default steps and sine")
    r.add_argument("--controller", choices=["pressure", "deepc", "rom-mpc"], default="pressure",
                   help="pressure: set-points from the host (default); deepc / rom-mpc: the firmware's own "
                        "predictive controller (fw_emu built by softloop flash with --header) tracks --reference, "
                        "then the same run with the pressure PID alone on the open-loop feed-forward")
    r.add_argument("--reference", choices=["sine"], default="sine",
                   help="sine: the DeePC paper's Z = 25 sin(0.02 pi t) + 280 mm, X from the Z-X coupling "
                        "measured in the training data, scaled to the arm's workspace (default)")
    r.add_argument("--period", type=POS_FLOAT, default=100.0, metavar="S",
                   help="period of the sine reference (default 100 s, the paper's 0.02 pi rad/s)")
    r.add_argument("--model", type=Path, default=DEFAULT_MODEL, metavar="FILE",
                   help=f"model artifact (softloop train; default {DEFAULT_MODEL})")
    r.add_argument("--header", type=Path, default=DEFAULT_HEADER, metavar="HEADER",
                   help=f"the header the firmware image was flashed with (default {DEFAULT_HEADER})")
    r.add_argument("--no-baseline", action="store_true", help="skip the open-loop baseline run")
    _add_can_log_arg(r, "can.log (candump format, for cantools decode) in the run's --out folder; with "
                        "--controller also can-baseline.log for the baseline")
    r.set_defaults(fn=cmd_run)

    b = sub.add_parser("bench", help="benchmarks (JSON with --json)",
                       description="hil: real-time factor of the lockstep HIL run and callgrind "
                                   "instructions per firmware tick.")
    b.add_argument("what", choices=["hil", "learn", "solver"],
                   help="hil: lockstep HIL loop and firmware tick; learn: fit time of each estimator; solver: "
                        "the firmware's DeePC step at the paper's size against OSQP embedded (instructions on the "
                        "Cortex-M4 in QEMU and on the host in callgrind)")
    b.add_argument("--robot", default="planar_arm", help="robot (default planar_arm)")
    b.add_argument("--duration", type=POS_FLOAT, default=5.0, metavar="S", help="simulated seconds per run (default 5)")
    b.add_argument("--link", default=None,
                   help="only this link (default: serial-socket, then the serial and slcan ptys)")
    b.add_argument("--repeats", type=POS_INT, default=None,
                   help="hil: runs per link, the median and the spread (min, max) are reported (default 5); "
                        "learn: fits per method, the best is reported (default 3)")
    b.add_argument("--load", action=argparse.BooleanOptionalAction, default=True,
                   help="hil, learn: also measure each figure beside one CPU-bound process (a python busy "
                        "loop, killed after): the loaded figures and their ratio to the unloaded ones "
                        "(default on; --no-load skips them)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--json", action="store_true", help="print one JSON object")
    from host.bench import add_bench_solver_args

    add_bench_solver_args(b)
    b.set_defaults(fn=cmd_bench)

    rb = sub.add_parser("robots", help="list the simulated robots with their inputs, outputs and sensors",
                        description="Every robot file in host/hil_sim/robots/: its actuators (pressure chambers "
                                    "or motors), inputs (name and unit), outputs and sensors.")
    rb.add_argument("--json", action="store_true", help="print a JSON list")
    rb.set_defaults(fn=cmd_robots)

    c = sub.add_parser("collect", help="motor babbling through the firmware into a dataset",
                       description="Lockstep HIL runs whose inputs babble (random targets over random 1-5 s "
                                   "ramps, the visuo-dynamic paper's procedure; antagonistic pairs move together, "
                                   "motors in the input space); writes a dataset (.npz, or HDF5 .h5 by --out's "
                                   "suffix and by default with --images) with u, y, the full state "
                                   "and, with --images, camera frames. With --link serial:PATH | can:... and "
                                   "--sensor SPEC: a real robot in real time through its board (no state x; the "
                                   "sensor's jitter in the dataset's meta).")
    c.add_argument("--robot", default="planar_arm", help="robot (default planar_arm)")
    c.add_argument("--duration", type=POS_FLOAT, default=30.0, metavar="S", help="seconds per trial, simulated (wall seconds on a real robot) (default 30)")
    c.add_argument("--trials", type=POS_INT, default=4, help="trials (default 4)")
    c.add_argument("--val-trials", type=POS_INT, default=1, help="of which the last N are validation (default 1)")
    c.add_argument("--sample-hz", type=POS_FLOAT, default=None,
                   help="dataset sample rate (default 100 Hz; with --images the camera's rate)")
    c.add_argument("--images", action="store_true",
                   help="also record a camera frame per sample (robots with a camera: six_input_arm, tendon_arm)")
    c.add_argument("--no-state", action="store_true", help="leave the simulator's full state x out of the dataset")
    c.add_argument("--max-fraction", type=FRACTION, default=1.0,
                   help="babble up to this fraction of each chamber's set-point limit (default 1)")
    c.add_argument("--link", default="serial-socket",
                   help="emulator link (default serial-socket: lockstep against the simulator), or a board: "
                        "serial:PATH or can:INTERFACE:CHANNEL (a real robot, in real time; needs --sensor)")
    c.add_argument("--drives", default=None, metavar="epos4[:virtual[:NAME]]",
                   help="a motor robot's rods on CiA 402 drives (maxon EPOS4, profile position over CANopen) "
                        "instead of the firmware's motor loop (no fw_emu; --link is not used): epos4 or "
                        "epos4:virtual[:NAME] = simulated drives on python-can's virtual bus, in lockstep with "
                        "the simulator (the tendon arm)")
    c.add_argument("--sensor", default=None, metavar="SPEC",
                   help="a real robot: the board on --link runs on its own clock, the host babbles in real time "
                        "(--duration in wall seconds, 1 s at rest before each trial) and y comes from SPEC: "
                        "mocap:TYPE:HOST:BODY, camera:DEVICE_OR_FILE or wire:PATH (softloop robot-sim), resampled "
                        "to --sample-hz; no state x; the sensor's measured jitter goes into the dataset's meta "
                        "(default --out out/datasets/ROBOT_real_babble.npz; a collect that stops keeps its finished "
                        "trials in DATASET.partial.npz)")
    c.add_argument("--baud", type=POS_INT, default=None, metavar="N",
                   help="serial line rate of --link serial:PATH (default 1000000; a pty ignores it; a CAN link takes none)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--out", type=Path, default=None, metavar="FILE",
                   help="dataset file; its suffix picks the format: .npz (arrays and JSON meta, loaded whole: small "
                        "data) or .h5 (HDF5, chunked and compressed, frames read lazily in training) (default "
                        "out/datasets/ROBOT_babble.npz, ROBOT_babble.h5 with --images)")
    c.add_argument("--json", action="store_true", help="print a JSON summary")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_can_log_arg(c, "DATASET_can.log beside the dataset, one file per trial: DATASET_can-trial0.log, ...")
    c.set_defaults(fn=cmd_collect)

    e = sub.add_parser("evaluate", help="open-loop prediction error of a learned model, beside persistence and ARX",
                       description="Fit METHOD on the training trials and report the RMSE of the Euclidean "
                                   "output error on the validation trials at several horizons (default 1, 5, "
                                   "10 steps and 1 s), with persistence and least-squares ARX on the same windows.")
    e.add_argument("--dataset", required=True, type=Path, help="a .npz dataset (softloop collect) or the soft arm's .mat")
    e.add_argument("--method", required=True, choices=["era", "dmdc", "opinf", "lopinf", "edmd", "all"],
                   help="estimator, or all (a table for each)")
    e.add_argument("--horizons", type=POS_INT_LIST, default=None, help="comma-separated horizons in steps (default 1,5,10 and 1 s)")
    e.add_argument("--stride", type=POS_INT, default=1, help="use every Nth start point (default 1)")
    e.add_argument("--option", action="append", metavar="KEY=VALUE", help="estimator option, e.g. r=6 (repeatable)")
    e.add_argument("--save-model", type=Path, default=None, metavar="FILE", help="also write the model artifact (.npz)")
    e.add_argument("--json", action="store_true", help="print the result as JSON")
    e.set_defaults(fn=cmd_evaluate)

    t = sub.add_parser("train", help="train a predictive model from a dataset into a model artifact (.npz)",
                       description="deepc: DeePC data (mosaic Hankel matrices) from the training trials, optional SVD "
                                   "reduction, the condensed QP in the future inputs, written as an artifact for "
                                   "softloop codegen. Defaults are the DeePC paper's (section IV-C): T_ini 30, N 45, "
                                   "r 200, lambda_y 1000, lambda_g 300, Q 0.1, R 1e-5; the weights act in the "
                                   "dataset's units. Input bounds default to the training inputs' range.")
    t.add_argument("method", choices=["deepc", "rom-mpc", "visuo"],
                   help="deepc: DeePC data matrices, condensed; rom-mpc: a reduced model (ERA or DMDc) + observer + "
                        "condensed MPC (pass --horizon and --r: their defaults are DeePC's); visuo: the visuo-dynamic "
                        "image model (LSTM + Gaussian latent + transposed-CNN decoder, torch) from a dataset with "
                        "images (softloop collect --robot six_input_arm --images)")
    t.add_argument("--dataset", required=True, type=Path,
                   help="a .npz or .h5 dataset (softloop collect; an .h5's frames are read lazily) or the soft arm's .mat")
    t.add_argument("--t-ini", type=NONNEG_INT, default=30, help="past samples T_ini (default 30)")
    t.add_argument("--horizon", type=POS_INT, default=45, help="prediction horizon N in samples (default 45)")
    t.add_argument("--r", type=NONNEG_INT, default=None,
                   help="SVD reduction to r columns; 0: none (default: 200 when the data matrix allows it, else none)")
    t.add_argument("--truncate", type=POS_INT, default=None, metavar="TR",
                   help="keep only the first TR Hankel columns instead of an SVD reduction (the DeePC paper's "
                        "comparison; implies --r 0)")
    t.add_argument("--offset-free", action="store_true",
                   help="deepc: the offset-free DeePC, the same problem on the input and output increments (no "
                        "steady offset where the plant's static map is curved; R then weighs the input steps); "
                        "the firmware needs one more past sample (T_ini + 1)")
    t.add_argument("--static-curve", type=Path, default=None, metavar="JSON",
                   help="deepc: the sine reference's X = f(Z) from the curve the arm settles on (softloop "
                        "static-curve) instead of the cubic fit of the training data's Z-X coupling")
    t.add_argument("--lambda-y", type=NONNEG_FLOAT, default=1000.0, help="slack weight lambda_y (default 1000)")
    t.add_argument("--lambda-g", type=NONNEG_FLOAT, default=300.0, help="g regularisation lambda_g (default 300)")
    t.add_argument("--q", default="0.1", help="output weight Q: one value or one per output (default 0.1)")
    t.add_argument("--r-weight", default="1e-5", help="input weight R: one value or one per input (default 1e-5)")
    t.add_argument("--u-min", default=None, help="input lower bound(s) (default: the training inputs' minimum)")
    t.add_argument("--u-max", default=None, help="input upper bound(s) (default: the training inputs' maximum)")
    t.add_argument("--du-max", default=None, help="rate limit |u(k) - u(k-1)| per step (default: none)")
    t.add_argument("--outputs", default=None, help="comma-separated output names or indices (default: all)")
    t.add_argument("--n", type=POS_INT, default=None,
                   help="state dimension for the persistency check of order T_ini + N + n (default: order T_ini + N)")
    t.add_argument("--out", default=None, type=Path, metavar="FILE",
                   help="model artifact to write (.npz; required for deepc and rom-mpc); visuo: the output folder "
                        "(default out/visuo: model.pt, checkpoint.pt, history.json, frames.png)")
    t.add_argument("--json", action="store_true", help="print a JSON summary")
    v = t.add_argument_group("visuo")
    v.add_argument("--image-size", type=int, choices=[128, 64], default=None,
                   help="visuo: frame size the model predicts (default 128, the paper's; 64 for fast runs)")
    v.add_argument("--epochs", type=POS_INT, default=None, help="visuo: epochs (default: the documented default's)")
    v.add_argument("--tiny", action="store_true", help="visuo: the tiny configuration the tests use (seconds)")
    v.add_argument("--resume", action="store_true", help="visuo: continue from the output folder's checkpoint")
    v.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                   help="visuo: where torch trains: auto (default: a CUDA GPU where torch sees one, else the CPU), "
                        "cpu, or cuda (refused where torch sees no GPU); the device used is printed and stored "
                        "in history.json and model.pt")
    v.add_argument("--seed", type=int, default=0, help="visuo: seed (same seed, same weights on the CPU)")
    v.add_argument("--time-limit", type=POS_FLOAT, default=None, metavar="S",
                   help="visuo: stop after the epoch that passes S wall seconds (not reproducible across machines)")
    v.add_argument("--no-progress", action="store_true", help="visuo: no progress bar")
    from host.commands.train_rom import add_train_rom_args

    add_train_rom_args(t)
    t.set_defaults(fn=cmd_train)

    sc = sub.add_parser("static-curve", help="the quasi-static curve a one-input arm settles on, through the firmware",
                        description="Step the input of a one-input arm up and down over the range of a dataset's "
                                    "inputs in lockstep through fw_emu, hold each level, average the motion capture; "
                                    "writes the settled points as JSON for softloop train deepc --static-curve.")
    sc.add_argument("--dataset", required=True, type=Path, help="the babbling dataset whose input range is swept (.npz)")
    sc.add_argument("--out", required=True, type=Path, metavar="JSON", help="the static curve to write (.json)")
    sc.add_argument("--levels", type=POS_INT, default=24, help="levels up (and back down) (default 24)")
    sc.add_argument("--settle", type=POS_FLOAT, default=4.0, metavar="S", help="seconds held before averaging (default 4)")
    sc.add_argument("--average", type=POS_FLOAT, default=1.0, metavar="S", help="seconds averaged per level (default 1)")
    sc.add_argument("--link", default="serial-socket", help="fw_emu's link (default serial-socket)")
    sc.add_argument("--seed", type=int, default=11, help="simulator noise seed (default 11: deepc-table's sweep)")
    sc.add_argument("--no-progress", action="store_true", help="no progress bar")
    sc.set_defaults(fn=cmd_static_curve)

    g = sub.add_parser("codegen", help="model artifact -> firmware model header (C99, fixed sizes, hash)",
                       description="Write the model header the firmware's predict/ code includes: dimension macros, "
                                   "float32 arrays (const; PROGMEM on AVR), units, the FNV-1a content hash, the "
                                   "generator version. Refuses non-finite, mis-sized or unstable models and a "
                                   "Hessian that is not symmetric positive definite; writes atomically.")
    g.add_argument("model", type=Path, help="model artifact (.npz, softloop train)")
    g.add_argument("--out", required=True, type=Path, metavar="HEADER", help="header to write (.h)")
    g.add_argument("--name", default=None, help="model name in the header's comment (default: the header's file stem)")
    g.add_argument("--json", action="store_true", help="print a JSON summary")
    g.set_defaults(fn=cmd_codegen)

    f = sub.add_parser("flash", help="build a firmware image with a model header; program an attached board",
                       description="Check the model header (macros, array sizes, hash), build the image with it "
                                   "and, for a board, print the size report and program it: emu builds fw_emu in "
                                   "build/emu-<hash>/ (use it with SOFTLOOP_FW_EMU=...); atmega2560 and stm32f405 "
                                   "build in build/<target>-<hash>/ and run avrdude (a /dev/ttyACM* or "
                                   "/dev/ttyUSB* port) or openocd (an ST-Link) when a board is attached, else "
                                   "print the command and say 'no board attached'. DeePC models do not fit the "
                                   "ATmega2560.")
    f.add_argument("--target", required=True, choices=["emu", "atmega2560", "stm32f405"], help="what to build")
    f.add_argument("--header", required=True, type=Path, metavar="HEADER", help="model header (softloop codegen)")
    f.add_argument("--build-dir", type=Path, default=None, metavar="DIR",
                   help="build dir (default build/<target>-<hash>; never build/host or build/<target>)")
    f.add_argument("--json", action="store_true",
                   help="print a JSON summary (target, image, sizes, hash, command, ran, ...)")
    f.set_defaults(fn=cmd_flash)

    x = sub.add_parser("experiment", help="rerun a paper's experiment and print its table",
                       description="rom-sweep: prediction error against ROM dimension r and against the amount "
                                   "of training data for ERA, DMDc, OpInf and LOpInf (the ROM paper's Fig. 4a/4b), "
                                   "as a table (JSON with --json) and a PNG. visuo-static / visuo-dynamic / "
                                   "visuo-obstacle: the visuo-dynamic paper's shape control on the six-input arm "
                                   "(targets: held-out frame, drawn PNG shape, tip point, constraints; a sequence of "
                                   "shapes; a box to go around and a gap between walls): dual annealing on the "
                                   "model, then the inputs through the firmware on the simulator; a table of target, "
                                   "predicted MSE, achieved MSE, time to optimise, and PNGs. visuo-analysis: decay "
                                   "to steady state and the limit-cycle test, model against simulator. hybrid: the "
                                   "hybrid paper's PCC feedforward and Gaussian-process correction on the "
                                   "eight-chamber arm (IMU sensing, stiffness line fit, A(q)), circular tip paths at "
                                   "10, 12 and 15 degrees: RMS errors of feedforward alone and hybrid, a box plot. "
                                   "node: the Neural-ODE paper's tables (static targets, trajectories, tip loads, "
                                   "seen/unseen) for the Neural-ODE, FNN and NARX controllers on the tendon arm "
                                   "through the firmware (HIL: fw_emu in lockstep with the simulator; --loop "
                                   "kinematic: quasi-static, each step's rods settled before the tip is measured), the "
                                   "camera's ArUco tip as feedback for the "
                                   "static targets and seen/unseen (--feedback), errors scored on the true tip; the "
                                   "paper's tasks scaled to this arm (x-y 0.5, z 0.4), 30 s periods (--period); a full "
                                   "run takes ~35-40 min. deepc-table: the DeePC paper's Table I and Fig. 7 on the planar "
                                   "arm's sinusoid: the firmware's DeePC with full-size Hankel matrices of several "
                                   "sizes, truncated ones and SVD-reduced ones (r = 225, 200, 150), the offset-free "
                                   "DeePC (the same problem on increments; full size and r = 200), KMPC (EDMD + MPC) "
                                   "and a PCC model-based controller with feedback linearisation on the host (eq. 16 as "
                                   "printed, and with a bumpless start); mean "
                                   "Euclidean error of each, compute time against r, the goal ratio (DeePC / "
                                   "model-based <= 0.5, for the paper's DeePC and the offset-free one); the reference's X = f(Z) and feed-forward through a static "
                                   "sweep's settled points (a path the arm can hold); --dataset reuses an 8 Hz "
                                   "planar_arm babbling set; --seeds 0,1,2 reruns it per seed and says how often the "
                                   "goal holds (a full run is ~6 min per seed). robustness: DeePC (the paper's form), "
                                   "the offset-free DeePC, KMPC and the model-based controller, trained once on the "
                                   "nominal planar arm, each run on a grid of changed arms (bending stiffness x "
                                   "0.7..1.4, a payload of 0-30 g at the tip, sensor noise x1..x5; two maps: "
                                   "stiffness x payload at the smallest noise, stiffness x noise at the smallest "
                                   "payload) through the sweep engine (Ray; --address for a cluster): mean and max "
                                   "tracking error and solver status per cell, beside each cell's reachable-curve "
                                   "floor (a static sweep of the changed arm: the reference's distance to the tips it "
                                   "can hold), a table and one heat map PNG per controller (the default grid: 25 "
                                   "cells x 4 controllers, about an hour on 2 cores; --stiffness, --payload-g, "
                                   "--noise choose another).")
    x.add_argument("name", choices=["rom-sweep", "visuo-static", "visuo-dynamic", "visuo-obstacle", "visuo-analysis",
                                    "hybrid", "node", "deepc-table", "robustness"],
                   help="the experiment")
    x.add_argument("--robot", default="planar_arm", help="robot to collect data from (default planar_arm)")
    x.add_argument("--dataset", type=Path, default=None, help="use this dataset instead of collecting one")
    x.add_argument("--duration", type=POS_FLOAT, default=30.0, metavar="S", help="seconds per collected trial (default 30)")
    x.add_argument("--trials", type=POS_INT, default=4, help="collected trials, the last one for validation (default 4)")
    x.add_argument("--ranks", type=POS_INT_LIST, default="2,4,6,8,10,12", help="ROM dimensions (default 2,4,6,8,10,12)")
    x.add_argument("--fractions", type=FRACTION_LIST, default="0.1,0.25,0.5,1.0", help="fractions of the training data (default 0.1,0.25,0.5,1)")
    x.add_argument("--fraction-rank", type=POS_INT, default=6, help="r used in the training-data sweep (default 6)")
    x.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default out/rom-sweep-ROBOT; out/NAME for the others, e.g. out/deepc-table)")
    x.add_argument("--json", action="store_true", help="print the table as JSON")
    x.add_argument("--no-progress", action="store_true", help="no progress bars")
    nx = x.add_argument_group("node")
    nx.add_argument("--loop", choices=["firmware", "kinematic"], default=None,
                    help="node: the control loop, both through fw_emu (default firmware: the rods moving while the "
                         "controller runs; --quick: kinematic, each step settled before the tip is measured)")
    nx.add_argument("--drives", default=None, metavar="epos4[:virtual[:NAME]]",
                    help="node: the rods on simulated CiA 402 drives (maxon EPOS4, profile position over CANopen "
                         "on python-can's virtual bus) instead of the firmware's motor loop, in either --loop")
    nx.add_argument("--feedback", choices=["split", "camera", "mocap"], default=None,
                    help="node: tip feedback (default split: camera for Tables II and IV, mocap for III and III-b; "
                         "--quick: mocap)")
    nx.add_argument("--period", type=POS_FLOAT, default=None, metavar="S",
                    help="node: trajectory period in s (default 30; --quick 6)")
    nx.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto",
                    help="node: where torch trains the NODE, FNN and NARX: auto (default: a CUDA GPU where torch "
                         "sees one, else the CPU), cpu, or cuda (refused where torch sees no GPU); the device used "
                         "is printed and stored in node.json (models_info)")
    vx = x.add_argument_group("visuo-*")
    vx.add_argument("--model", type=Path, default=None,
                    help="visuo: the trained model (default out/visuo/model.pt, softloop train visuo)")
    vx.add_argument("--knots", type=POS_INT, default=4, help="visuo: knots per input of the piecewise-linear inputs (default 4)")
    vx.add_argument("--horizon-s", type=POS_FLOAT, default=3.0, help="visuo: control horizon after the 100 settle steps (default 3 s)")
    vx.add_argument("--maxiter", type=POS_INT, default=20, help="visuo: dual annealing iterations (default 20)")
    vx.add_argument("--maxfun", type=POS_INT, default=600, help="visuo: model evaluations per target at most (default 600)")
    vx.add_argument("--seed", type=int, default=0, help="visuo: optimiser seed; node, hybrid, deepc-table: run seed; robustness: the data's and the runs' seed")
    vx.add_argument("--seeds", type=INT_LIST, default=None, metavar="S1,S2,...",
                    help="deepc-table: run the whole comparison once per seed (out/deepc-table/seed_N) and "
                         "summarise the main rows and the goal over them (deepc_table_seeds.md / .json)")
    vx.add_argument("--link", default="serial-socket",
                    help="visuo, deepc-table, robustness: emulator link for closing the loop (default serial-socket)")
    vx.add_argument("--no-loop", action="store_true", help="visuo: only optimise on the model, do not run the simulator")
    rx = x.add_argument_group("robustness")
    rx.add_argument("--controllers", default="deepc,offset-free,kmpc,model-based", metavar="C1,C2,...",
                    help="robustness: the controllers, of deepc, offset-free, kmpc, model-based (default all four)")
    rx.add_argument("--stiffness", type=_number_list(float, 0.0, low_open=True, what="numbers > 0"),
                    default="0.7,0.85,1,1.2,1.4", metavar="F1,F2,...",
                    help="robustness: factors on the arm's Young's modulus, i.e. on E I (default 0.7,0.85,1,1.2,1.4)")
    rx.add_argument("--payload-g", type=_number_list(float, 0.0, what="numbers >= 0"), default="0,15,30",
                    metavar="G1,G2,...", help="robustness: masses added at the tip in g, on top of the file's 15 g "
                                              "(default 0,15,30)")
    rx.add_argument("--noise", type=_number_list(float, 0.0, low_open=True, what="numbers > 0"), default="1,3,5",
                    metavar="F1,F2,...", help="robustness: factors on the pressure sensors' and the mocap's noise "
                                              "(default 1,3,5)")
    rx.add_argument("--address", default=None, metavar="ADDR",
                    help="robustness, deepc-table --seeds, rom-sweep: a Ray cluster to run the points on "
                         "(default: $RAY_ADDRESS if set, else a local Ray on this machine)")
    rx.add_argument("--num-cpus", type=POS_INT, default=None, metavar="N",
                    help="robustness, deepc-table --seeds, rom-sweep: local Ray's CPUs, i.e. points run at once "
                         "(default: the sweep engine's)")
    rx.add_argument("--no-resume", action="store_true",
                    help="robustness, deepc-table --seeds, rom-sweep: rerun every point (default: points finished in "
                         "--out are kept)")
    rx.add_argument("--no-floor", action="store_true",
                    help="robustness: skip each cell's reachable-curve floor (a static sweep of the changed arm: "
                         "the reference's distance to the tips it can hold)")
    x.add_argument("--quick", action="store_true",
                   help="hybrid: the 10-degree path only, fewer points; node: few samples and tasks (seconds); "
                        "deepc-table: T_ini 10, N 15, a 30 s period, one variant per family (minutes); "
                        "robustness: the models and runs at deepc-table's --quick settings")
    x.set_defaults(fn=cmd_experiment)

    from host.commands.sensors import add_sensor_args  # calibrate-camera, sensor-check

    add_sensor_args(sub, POS_FLOAT)
    from host.commands.logs import add_log_parser; add_log_parser(sub)  # noqa: E702 - softloop log summary

    add_robot_sim_parser(sub, POS_FLOAT)
    from host.commands.sweep import add_sweep_parser; add_sweep_parser(sub)  # noqa: E702 - softloop sweep

    d = sub.add_parser("demo", help="the whole loop on the emulated target and the simulator",
                       description="Planar arm, fw_emu in lockstep: a HIL pressure run, then the firmware's own "
                                   "DeePC: babbling data, the curve the arm settles on (static-curve), and two "
                                   "models, the paper's form and the offset-free one (train, codegen, flash, run "
                                   "--controller deepc --reference sine on that curve), beside the open-loop "
                                   "feed-forward; prints their tracking errors and where the plots, logs and "
                                   "metrics are.")
    d.add_argument("--out", type=Path, default=DEFAULT_OUT / "demo", metavar="DIR", help="output folder (default out/demo)")
    d.add_argument("--link", default="slcan", help="slcan, serial or serial-socket (default slcan)")
    d.add_argument("--duration", type=POS_FLOAT, default=10.0, metavar="S", help="simulated seconds (default 10)")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.add_argument("--no-deepc", action="store_true", help="only the pressure run (skip the DeePC part)")
    d.set_defaults(fn=cmd_demo)
    _add_verbosity_to_commands(p)
    return p


def _add_verbosity_args(p: argparse.ArgumentParser, top: bool = False) -> None:
    """-v/--verbose (repeatable) and -q/--quiet: on the top parser with their defaults, on every
    command's parser with ``default=SUPPRESS`` (so ``softloop run -q`` works too, and a command
    line that gives them before the command keeps them)."""
    p.add_argument("-v", "--verbose", action="count", default=0 if top else argparse.SUPPRESS,
                   help="more detail on stderr: -v the host's debug lines (fw_emu's command line and pid, "
                        "timings), -vv also other libraries' (python-can, canopen, ...)")
    p.add_argument("-q", "--quiet", action="store_true", default=False if top else argparse.SUPPRESS,
                   help="only warnings and errors on stderr, no progress bars (implies --no-progress); "
                        "the command's output on stdout is the same")


def _add_verbosity_to_commands(p: argparse.ArgumentParser) -> None:
    for a in p._actions:
        if isinstance(a, argparse._SubParsersAction):
            for sp in a.choices.values():
                if not any("--quiet" in x.option_strings for x in sp._actions):
                    _add_verbosity_args(sp)
                _add_verbosity_to_commands(sp)


def command_parser(parser: argparse.ArgumentParser, args) -> argparse.ArgumentParser:
    """The parser of the command ``args`` was parsed for (its prog names it in a usage error)."""
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction) and getattr(args, a.dest, None) in a.choices:
            return a.choices[getattr(args, a.dest)]
    return parser


def check_usage(parser: argparse.ArgumentParser, args) -> None:
    """What argparse cannot check alone, refused as a usage error (``parser.error``: the usage
    and one line, exit 2) before the command runs: options that exclude each other or need
    another. (Values that only the data or a file can refuse are the command's: exit 1.)"""
    cp = command_parser(parser, args)
    if args.verbose and args.quiet:
        cp.error("-q/--quiet and -v/--verbose exclude each other")
    cmd = getattr(args, "cmd", None)
    if cmd == "experiment" and getattr(args, "seeds", None) and getattr(args, "dataset", None) is not None:
        cp.error("--seeds collects new babbling data for every seed: drop --dataset")
    if cmd in ("run", "collect") and getattr(args, "baud", None) is not None \
            and not str(getattr(args, "link", "")).startswith("serial:"):
        cp.error(f"--baud is the line rate of a board's serial link (--link serial:PATH), not of --link {args.link}")
    if cmd == "train" and getattr(args, "offset_free", False) and args.method != "deepc":
        cp.error(f"--offset-free is an option of train deepc, not of train {args.method}")


#: BLAS threads for the host's numerical work, set at start unless the user chose: one OpenBLAS
#: thread. The problems are small (least squares on 10^4 x 10^2 snapshots, DeePC's dense solves
#: of a few hundred unknowns): a threaded BLAS gains little on them even on an idle machine and,
#: on cores shared with other work, its spinning threads made `softloop bench learn` 2.5-7x slower.
#: OPENBLAS_NUM_THREADS (or GOTO_NUM_THREADS / OMP_NUM_THREADS, which OpenBLAS also reads) in the
#: environment keeps the user's choice; torch's own threads are not touched.
BLAS_THREADS_DEFAULT = "1"


def set_blas_threads(environ=None) -> None:
    """Set :data:`BLAS_THREADS_DEFAULT` for OpenBLAS in ``environ`` (default ``os.environ``)
    unless a thread count is set there already; takes effect for the BLAS libraries loaded after
    it (``softloop`` calls it before NumPy is imported) and in child processes."""
    env = os.environ if environ is None else environ
    if not any(env.get(k) for k in ("OPENBLAS_NUM_THREADS", "GOTO_NUM_THREADS", "OMP_NUM_THREADS")):
        env["OPENBLAS_NUM_THREADS"] = BLAS_THREADS_DEFAULT


def main(argv=None) -> int:
    """Parse ``argv`` (default ``sys.argv[1:]``), run the command, return the exit status (see
    :data:`EXIT_STATUS`): argparse's exits (a usage error 2, --help and --version 0) are returned
    too, not raised, so the status is the return value wherever main is called from."""
    from host.hil_sim.robot_config import RobotConfigError

    set_blas_threads()
    argv = sys.argv[1:] if argv is None else [str(a) for a in argv]
    if argv[:1] == ["--version"]:  # what argparse would do, without building every command's parser
        print(version_text())
        return 0
    try:
        parser = build_parser()
        args = parser.parse_args(argv)  # a usage error: the usage and one line, status 2
        check_usage(parser, args)
    except SystemExit as e:
        return e.code if isinstance(e.code, int) else 0 if e.code is None else 2
    except KeyboardInterrupt:  # (the parser imports the command modules: seconds on a busy machine)
        print("softloop: interrupted", file=sys.stderr)
        return 130
    configure_logging(-1 if args.quiet else args.verbose)
    if args.quiet and hasattr(args, "no_progress"):
        args.no_progress = True
    log.debug("%s; python %s (%s); argv %s", version_text(), sys.version.split()[0], sys.executable, argv)
    t0 = time.perf_counter()
    try:
        rc = args.fn(args)
        log.debug("%s finished in %.2f s, exit status %s", args.cmd, time.perf_counter() - t0, rc)
        return rc
    except (SoftLoopError, RobotConfigError) as e:  # a refused input or a failed run: exit 1
        log.debug("%s failed after %.2f s", args.cmd, time.perf_counter() - t0, exc_info=True)
        print(f"softloop: error: {one_line(e)}", file=sys.stderr)
        return 1
    except OSError as e:  # an I/O error no writer or reader above turned into a message
        where = " -> ".join(str(f) for f in (e.filename, e.filename2) if f)
        print(f"softloop: error: {where + ': ' if where else ''}{e.strerror or e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("softloop: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
