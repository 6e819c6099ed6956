"""softloop: the SoftLoop host command line.

Every command works against the emulated target (fw_emu) and the HIL simulator by default.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from host.errors import SoftLoopError
from host.commands.common import DEFAULT_CAN_LOG, DEFAULT_HEADER, DEFAULT_MODEL, DEFAULT_OUT, one_line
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
    for argv in steps:
        print("$ softloop " + " ".join(argv), flush=True)
        rc = main(argv)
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
        lines.append(f"  {label:<40} {m['mean_tracking_error_mm']:8.2f} {m['max_tracking_error_mm']:8.2f}  {solved}".rstrip())
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="softloop",
        description="SoftLoop host stack: run the emulated firmware against the HIL simulator, "
                    "measure it, and benchmark it.")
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
    r.add_argument("--mode", choices=["pressure", "position"], default=None,
                   help="pressure: the firmware's pressure PID follows set-points (pneumatic robots); position: "
                        "its motor position PID follows rod set-points (the tendon arm); default: the robot's kind")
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
                                   "motors in the input space); writes a dataset (.npz) with u, y, the full state "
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
                   help="dataset file (.npz; default out/datasets/ROBOT_babble.npz)")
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
    e.add_argument("--horizons", default=None, help="comma-separated horizons in steps (default 1,5,10 and 1 s)")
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
    t.add_argument("--dataset", required=True, type=Path, help="a .npz dataset (softloop collect) or the soft arm's .mat")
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
    v.add_argument("--device", default="cpu", help="visuo: cpu (default) or cuda (where an accelerator is present)")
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
                                   "goal holds (a full run is ~6 min per seed).")
    x.add_argument("name", choices=["rom-sweep", "visuo-static", "visuo-dynamic", "visuo-obstacle", "visuo-analysis",
                                    "hybrid", "node", "deepc-table"],
                   help="the experiment")
    x.add_argument("--robot", default="planar_arm", help="robot to collect data from (default planar_arm)")
    x.add_argument("--dataset", type=Path, default=None, help="use this dataset instead of collecting one")
    x.add_argument("--duration", type=POS_FLOAT, default=30.0, metavar="S", help="seconds per collected trial (default 30)")
    x.add_argument("--trials", type=POS_INT, default=4, help="collected trials, the last one for validation (default 4)")
    x.add_argument("--ranks", default="2,4,6,8,10,12", help="ROM dimensions (default 2,4,6,8,10,12)")
    x.add_argument("--fractions", default="0.1,0.25,0.5,1.0", help="fractions of the training data (default 0.1,0.25,0.5,1)")
    x.add_argument("--fraction-rank", type=POS_INT, default=6, help="r used in the training-data sweep (default 6)")
    x.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output folder (default out/rom-sweep-ROBOT; out/NAME for the others, e.g. out/deepc-table)")
    x.add_argument("--json", action="store_true", help="print the table as JSON")
    x.add_argument("--no-progress", action="store_true", help="no progress bars")
    nx = x.add_argument_group("node")
    nx.add_argument("--loop", choices=["firmware", "kinematic"], default=None,
                    help="node: the control loop, both through fw_emu (default firmware: the rods moving while the "
                         "controller runs; --quick: kinematic, each step settled before the tip is measured)")
    nx.add_argument("--feedback", choices=["split", "camera", "mocap"], default=None,
                    help="node: tip feedback (default split: camera for Tables II and IV, mocap for III and III-b; "
                         "--quick: mocap)")
    nx.add_argument("--period", type=POS_FLOAT, default=None, metavar="S",
                    help="node: trajectory period in s (default 30; --quick 6)")
    vx = x.add_argument_group("visuo-*")
    vx.add_argument("--model", type=Path, default=None,
                    help="visuo: the trained model (default out/visuo/model.pt, softloop train visuo)")
    vx.add_argument("--knots", type=int, default=4, help="visuo: knots per input of the piecewise-linear inputs (default 4)")
    vx.add_argument("--horizon-s", type=POS_FLOAT, default=3.0, help="visuo: control horizon after the 100 settle steps (default 3 s)")
    vx.add_argument("--maxiter", type=POS_INT, default=20, help="visuo: dual annealing iterations (default 20)")
    vx.add_argument("--maxfun", type=POS_INT, default=600, help="visuo: model evaluations per target at most (default 600)")
    vx.add_argument("--seed", type=int, default=0, help="visuo: optimiser seed; node, hybrid, deepc-table: run seed")
    vx.add_argument("--seeds", default=None, metavar="S1,S2,...",
                    help="deepc-table: run the whole comparison once per seed (out/deepc-table/seed_N) and "
                         "summarise the main rows and the goal over them (deepc_table_seeds.md / .json)")
    vx.add_argument("--link", default="serial-socket",
                    help="visuo, deepc-table: emulator link for closing the loop (default serial-socket)")
    vx.add_argument("--no-loop", action="store_true", help="visuo: only optimise on the model, do not run the simulator")
    x.add_argument("--quick", action="store_true",
                   help="hybrid: the 10-degree path only, fewer points; node: few samples and tasks (seconds); "
                        "deepc-table: T_ini 10, N 15, a 30 s period, one variant per family (minutes)")
    x.set_defaults(fn=cmd_experiment)

    from host.commands.sensors import add_sensor_args  # calibrate-camera, sensor-check

    add_sensor_args(sub, POS_FLOAT)

    add_robot_sim_parser(sub, POS_FLOAT)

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
    return p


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
    from host.hil_sim.robot_config import RobotConfigError

    set_blas_threads()
    args = build_parser().parse_args(argv)  # a usage error exits 2 (argparse)
    try:
        return args.fn(args)
    except (SoftLoopError, RobotConfigError) as e:  # a refused input or a failed run: exit 1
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
