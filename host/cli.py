"""softloop: the SoftLoop host command line.

Every command works against the emulated target (fw_emu) and the HIL simulator by default.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from pathlib import Path

from host.errors import SoftLoopError

DEFAULT_OUT = Path("out")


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
                        "can:slcan:PATH | can:socketcan:IFACE | serial:PATH use an existing device")
    p.add_argument("--duration", type=POS_FLOAT, default=None, metavar="S",
                   help="simulated seconds (default 10; with --controller: pre-roll + warm-up + one reference period)")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed (default 0)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where the log (CSV), plot (PNG) and metrics (JSON) go (default out/run-ROBOT-LINK)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


DEFAULT_MODEL = DEFAULT_OUT / "models" / "deepc.npz"
#: --can-log's default: a trace in the run's output folder
DEFAULT_CAN_LOG = "default"


def _can_log_path(value, folder: Path, default_name: str = "can.log") -> Path | None:
    """--can-log: ``none`` records nothing; the default is ``folder / default_name``; else the
    path given (.asc / .blf / .log: the suffix picks the format)."""
    if value is None or str(value).lower() == "none":
        return None
    if value == DEFAULT_CAN_LOG:
        return Path(folder) / default_name
    path = Path(value)
    from host.protocol.trace import check_path

    check_path(path)  # a wrong suffix is refused before the run
    return path


def _add_can_log_arg(p: argparse.ArgumentParser, where: str) -> None:
    p.add_argument("--can-log", default=DEFAULT_CAN_LOG, metavar="FILE",
                   help="record every CAN frame both ways (python-can's can.Logger; .asc, .blf or .log by the "
                        "suffix; time stamps in simulated time in lockstep) in FILE (default: " + where +
                        "; 'none': no trace)")
DEFAULT_HEADER = DEFAULT_OUT / "models" / "deepc.h"


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split()) or type(e).__name__


def load_model(path):
    """:func:`host.learn.model.load_artifact`, with a damaged file (truncated, a bad member, meta
    that is not a JSON object, an object array) refused as a ModelError naming it."""
    import zipfile
    import zlib

    from host.learn.errors import ModelError
    from host.learn.model import load_artifact

    path = Path(path)
    if path.is_dir():
        raise ModelError(f"{path} is a folder, not a model artifact (.npz, softloop train)")
    try:
        art = load_artifact(path)
    except SoftLoopError:
        raise
    except (OSError, EOFError, ValueError, KeyError, TypeError, AttributeError, zipfile.BadZipFile, zlib.error) as e:
        raise ModelError(f"{path}: not a readable model artifact ({type(e).__name__}: {_one_line(e)}); write it "
                         "again with softloop train") from None
    if not isinstance(art.get("meta"), dict):
        raise ModelError(f"{path}: its 'meta' is not a JSON object: not a SoftLoop model artifact")
    return art


def cmd_run_predictive(args) -> int:
    from host.fileio import check_writable
    from host.loop.predictive import require_hash, run_tracking

    for what, path, how in (("model artifact", args.model, "softloop train deepc --dataset DATA --out"),
                            ("model header", args.header, "softloop codegen MODEL --out")):
        if not Path(path).is_file():
            raise SoftLoopError(f"no {what} at {path}: make it with `{how} {path}` "
                                "(then `softloop flash --target emu --header HEADER`)")
    art = load_model(args.model)
    kind = art["meta"].get("kind")
    want = args.controller.replace("-", "_")
    if kind != want:
        raise SoftLoopError(f"--controller {args.controller} but {args.model} is a {kind} model")
    require_hash(art["meta"], args.model)
    out = args.out or DEFAULT_OUT / f"run-{args.robot}-{args.controller}"
    check_writable(out)  # before the runs, not after them
    m = run_tracking(args.robot, args.link, args.header, art["meta"], duration_s=args.duration,
                     period_s=args.period, seed=args.seed, baseline=not args.no_baseline,
                     progress=not args.no_progress and sys.stderr.isatty(), out=out,
                     can_log=_can_log_path(getattr(args, "can_log", DEFAULT_CAN_LOG), out))
    if args.json:
        print(json.dumps(m))
        return 0
    print(f"robot {m['robot']}  link {m['link']}  {m['controller']} in the firmware (model {m['model_hash']}, "
          f"{m['model_dt_s'] * 1e3:.0f} ms steps), sine reference period {args.period:g} s, "
          f"{m['duration_s']:.1f} simulated s")
    print(f"  tracking error from {m['tracking_from_s']:.2f} s: mean {_fmt(m['mean_tracking_error_mm'], '.2f')} mm, "
          f"max {_fmt(m['max_tracking_error_mm'], '.2f')} mm")
    if "baseline" in m:
        b = m["baseline"]
        print(f"  open-loop baseline (pressure PID on the feed-forward): mean {_fmt(b['mean_tracking_error_mm'], '.2f')}"
              f" mm, max {_fmt(b['max_tracking_error_mm'], '.2f')} mm")
    print(f"  predictive steps {m['predictive_steps']}: {m['solver_status_counts']}; mean iterations "
          f"{_fmt(m['solve_iterations_mean'], '.1f')}; held {m['held_steps']}")
    print(f"  final state {m['final_state']}; faults: {[f['name'] for f in m['faults']] or 'none'}; "
          f"real-time factor {m['real_time_factor']:.1f}")
    for k, v in m.get("files", {}).items():
        print(f"  {k}: {v}")
    return 0


def cmd_run(args) -> int:
    from host import fileio
    from host.loop import runner
    from host.loop.program import CsvProgram
    from host.hil_sim.robot_config import load_robot
    from host.loop.runner import RunConfig, plot_run, write_json, write_log_csv

    if getattr(args, "controller", "pressure") != "pressure":
        return cmd_run_predictive(args)
    if args.duration is None:
        args.duration = 10.0
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise SoftLoopError(f"--duration must be a positive number of seconds, got {args.duration}")
    cfg = load_robot(args.robot)
    kind = "position" if getattr(cfg.robot, "actuator", "pneumatic") == "motor" else "pressure"
    mode = getattr(args, "mode", None)
    if mode is not None and mode != kind:
        raise SoftLoopError(f"{cfg.robot.name} has {'motors' if kind == 'position' else 'pressure chambers'}: "
                            f"use --mode {kind} (got --mode {mode})")
    program, label = None, "steps+sine"
    if args.setpoints:
        if kind == "position":
            raise SoftLoopError("--setpoints takes chamber pressures; it is not available for a motor robot")
        program = CsvProgram(args.setpoints, len(cfg.chambers), [c.setpoint_max_pa for c in cfg.chambers])
        label = str(args.setpoints)
    out = args.out or DEFAULT_OUT / f"run-{cfg.robot.name}-{args.link.replace(':', '_').replace('/', '_')}"
    can_log = _can_log_path(getattr(args, "can_log", DEFAULT_CAN_LOG), out)
    rc = RunConfig(robot=args.robot, link=args.link, duration_s=args.duration, program=program,
                   program_label=label, seed=args.seed, progress=not args.no_progress and sys.stderr.isatty(),
                   can_log=can_log)
    from host.hil_sim.errors import SimulationUnstableError

    fileio.check_writable(out)  # a folder that cannot be written is refused before the run, not after
    try:
        res = runner.run_hil(rc)
    except SimulationUnstableError as exc:
        part = getattr(exc, "result", None)
        if part is not None:
            files = fileio.write_results(out, {"log.csv": lambda p: write_log_csv(part.log, p),
                                               "metrics.json": lambda p: write_json(dict(part.metrics), p)},
                                         "partial results")
            raise SoftLoopError(f"the simulation went unstable and was stopped: {exc}; the log up to then is in "
                                f"{files['log.csv']}") from None
        raise
    n = len(cfg.chambers)
    png = "position.png" if kind == "position" else "pressure.png"
    m = dict(res.metrics)

    def metrics(path):
        m["files"] = {"log": str(path.parent / "log.csv"), "plot": str(path.parent / png), "metrics": str(path)}
        if can_log is not None:
            m["files"]["can_log"] = str(can_log)
        write_json(m, path)

    fileio.write_results(out, {"log.csv": lambda p: write_log_csv(res.log, p),
                               png: lambda p: plot_run(res.log, n, p, f"{cfg.robot.name}: HIL {kind} run over {args.link}"),
                               "metrics.json": metrics}, "run's log, plot and metrics")
    if args.json:
        print(json.dumps(m))
    else:
        _print_run(m)
    return 0


def _fmt(v, spec=".3f"):
    return "n/a" if v is None else format(v, spec)


def _print_run(m: dict) -> None:
    print(f"robot {m['robot']}  link {m['link']}  {m['duration_s']} simulated s  program {m['program']}")
    st = m["settle_step"]
    motor = m.get("actuator") == "motor"
    unit = "mm" if motor else "kpa"
    if st:
        print(f"  step {st['from_' + unit]:.{2 if motor else 0}f} -> {st['to_' + unit]:.{2 if motor else 0}f} "
              f"{'mm' if motor else 'kPa'} at {st['t_s']:.2f} s: "
              f"settled within {m['settle_band'] * 100:.0f} % in {_fmt(m['settle_time_s'])} s")
    if motor:
        print("  position RMSE (mm): " + ", ".join(f"motor {i} {_fmt(v, '.4f')}" for i, v in enumerate(m["position_rmse_mm"])))
        print(f"  travel exceeded: {m['travel_exceeded_samples']} samples; frames dropped: {m['frames_dropped']}; "
              f"final state {m['final_state']}; faults: {[f['name'] for f in m['faults']] or 'none'}")
    else:
        print("  pressure RMSE (kPa): " + ", ".join(f"chamber {i} {_fmt(v)}" for i, v in enumerate(m["pressure_rmse_kpa"])))
        print(f"  cap exceeded: {m['cap_exceeded_samples']} samples; frames dropped: {m['frames_dropped']}; "
              f"final state {m['final_state']}; faults: {[f['name'] for f in m['faults']] or 'none'}")
    if "base_displacement_m" in m:
        print("  base displacement (mm): " + ", ".join(f"{v * 1e3:.1f}" for v in m["base_displacement_m"]))
    print(f"  real-time factor {m['real_time_factor']:.1f} (wall {m['wall_s']:.2f} s)")
    for k, v in m["files"].items():
        print(f"  {k}: {v}")


def cmd_bench(args) -> int:
    from host.bench import bench_hil  # noqa: F401 - also the learn bench below

    if args.what == "hil":
        links = [args.link] if args.link else ["serial-socket", "serial", "slcan"]
        res = bench_hil(args.robot, args.duration, links, seed=args.seed, repeats=args.repeats)
    elif args.what == "learn":
        from host.bench import bench_learn

        res = bench_learn(repeats=args.repeats)
    elif args.what == "solver":
        from host.bench import bench_solver

        res = bench_solver(args)
    else:  # pragma: no cover - argparse restricts choices
        raise SoftLoopError(f"unknown benchmark {args.what}")
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")
    return 0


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
    data, model, header = out / "deepc" / "babble_8hz.npz", out / "deepc" / "deepc.npz", out / "deepc" / "deepc.h"
    print(f"\nDeePC in the firmware: babbling data ({d['trials']} x {d['duration_s']:.0f} s at {d['sample_hz']:.0f} Hz), "
          f"softloop train deepc, codegen, flash --target emu, run --controller deepc --reference sine", flush=True)
    steps = [
        ["collect", "--robot", "planar_arm", "--duration", str(d["duration_s"]), "--trials", str(d["trials"]),
         "--sample-hz", str(d["sample_hz"]), "--out", str(data)] + (["--no-progress"] if args.no_progress else []),
        ["train", "deepc", "--dataset", str(data), "--t-ini", str(d["t_ini"]), "--horizon", str(d["horizon"]),
         "--r", str(d["r"]), "--q", d["q"], "--r-weight", d["r_weight"], "--lambda-y", str(d["lambda_y"]),
         "--lambda-g", str(d["lambda_g"]), "--u-min", d["u_min"], "--u-max", d["u_max"], "--out", str(model)],
        ["codegen", str(model), "--out", str(header)],
        ["flash", "--target", "emu", "--header", str(header)],
        ["run", "--robot", "planar_arm", "--controller", "deepc", "--reference", "sine", "--model", str(model),
         "--header", str(header), "--link", args.link, "--out", str(out / "deepc" / "run")]
        + (["--no-progress"] if args.no_progress else []),
    ]
    for argv in steps:
        print("$ softloop " + " ".join(argv), flush=True)
        rc = main(argv)
        if rc != 0:
            return rc
    print(f"demo done: {out / 'pressure'} (pressure run) and {out / 'deepc' / 'run'} (DeePC tracking)")
    return 0


def _parse_options(items) -> dict:
    """--option k=v pairs; values parsed as int, float, bool or left as strings."""
    out = {}
    for item in items or []:
        if "=" not in item:
            raise SoftLoopError(f"--option takes KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        for conv in (int, float):
            try:
                out[k] = conv(v)
                break
            except ValueError:
                continue
        else:
            out[k] = {"true": True, "false": False, "none": None}.get(v.lower(), v)
    return out


def robots_table() -> list[dict]:
    """Every shipped robot with its actuators, inputs, outputs and sensors."""
    from host.hil_sim.actuation import InputSpace
    from host.hil_sim.robot_config import ChainRobotConfig
    from host.hil_sim.robot_config import list_robots, load_robot

    out = []
    for name in list_robots():
        cfg = load_robot(name)
        sp = InputSpace(cfg)
        chain = isinstance(cfg, ChainRobotConfig)
        motor = chain and cfg.robot.actuator == "motor"
        sensors = [f"motion capture {cfg.mocap.rate_hz:g} Hz"]
        if chain and cfg.mocap.points == "centerline":
            sensors[0] += f" ({cfg.mocap.n_points} centerline points)"
        if not motor:
            sensors.append(f"pressure {cfg.sensor.model or 'sensor'} x{cfg.n_chambers}")
        else:
            sensors.append(f"encoders x{len(cfg.rods)} ({cfg.motor.m_per_count * 1e9:.1f} nm/count)")
        if chain and cfg.camera is not None:
            c = cfg.camera
            sensors.append(f"camera {c.width}x{c.height} {'grey' if c.grey else 'RGB'} {c.rate_hz:g} Hz")
        if chain and cfg.aruco is not None:
            sensors.append(f"ArUco marker {cfg.aruco.size_m * 1e3:g} mm on the tip")
        if chain:
            for im in cfg.imus:
                sensors.append(f"IMU {im.name} at {im.segment}'s tip {im.rate_hz:g} Hz")
        entry = {
            "name": name,
            "description": cfg.robot.description,
            "actuator": "motor" if motor else "pneumatic",
            "mode": "position" if motor else "pressure",
            "channels": cfg.n_chambers,
            "inputs": list(cfg.robot.inputs),
            "input_unit": sp.unit,
            "input_range": [[lo, hi] for lo, hi in zip(sp.lo, sp.hi)],
            "outputs": list(cfg.robot.outputs),
            "sensors": sensors,
            "segments": [s.name for s in cfg.segments] if chain else ["arm"],
            "file": cfg.source,
        }
        if sp.pairs:
            entry["antagonistic_pairs"] = [[cfg.chambers[a].name, cfg.chambers[b].name] for a, b in sp.pairs]
            entry["fill_pressure_pa"] = sp.bias
        out.append(entry)
    return out


def cmd_robots(args) -> int:
    rows = robots_table()
    if args.json:
        print(json.dumps(rows))
        return 0
    for r in rows:
        outs = r["outputs"]
        out_s = ", ".join(outs) if len(outs) <= 6 else f"{', '.join(outs[:4])}, ... {outs[-1]} ({len(outs)})"
        print(f"{r['name']}: {r['description']}")
        print(f"  actuator {r['actuator']} ({r['channels']} channels, run --mode {r['mode']}); "
              f"inputs ({r['input_unit']}): {', '.join(r['inputs'])}")
        if "antagonistic_pairs" in r:
            print(f"  antagonistic pairs {r['antagonistic_pairs']} about {r['fill_pressure_pa'] / 1e3:g} kPa")
        print(f"  outputs: {out_s}")
        print(f"  sensors: {'; '.join(r['sensors'])}")
    return 0


def cmd_collect(args) -> int:
    from host.fileio import check_target, write_results
    from host.hil_sim.robot_config import load_robot
    from host.loop.collect import collect, trial_can_logs
    from host.learn.datasets import save_dataset
    from host.learn.errors import DataError

    out = args.out
    if out is not None:  # refused before the trials run, not after them
        if out.suffix != ".npz":
            raise DataError(f"dataset files end in .npz (got --out {out})")
        check_target(out)
    else:
        from host.fileio import check_writable

        check_writable(DEFAULT_OUT / "datasets")
    target = out or DEFAULT_OUT / "datasets" / f"{load_robot(args.robot).robot.name}_babble.npz"
    can_log = _can_log_path(args.can_log, target.parent, default_name=f"{target.stem}_can.log")
    ds = collect(robot=args.robot, duration_s=args.duration, trials=args.trials, val_trials=args.val_trials,
                 sample_hz=args.sample_hz, link=args.link, seed=args.seed, max_fraction=args.max_fraction,
                 progress=not args.no_progress, images=args.images, full_state=not args.no_state, can_log=can_log)
    out = target
    path = write_results(out.parent, {out.name: lambda p: save_dataset(ds, p)}, "dataset")[out.name]
    n = sum(len(tr) for tr in ds.trials)
    info = {"dataset": str(path), "robot": ds.robot, "trials": len(ds.trials), "train": len(ds.train),
            "val": len(ds.val), "samples": n, "dt": ds.dt, "inputs": ds.input_names,
            "outputs": ds.output_names, "states": len(ds.state_names),
            "images": list(ds.trials[0].images.shape[1:]) if ds.has_images else None,
            "can_logs": [str(p) for p in trial_can_logs(can_log, args.trials)] if can_log is not None else None}
    print(json.dumps(info) if args.json else
          f"wrote {path}: {len(ds.train)} train + {len(ds.val)} val trials, {n} samples at {1 / ds.dt:.0f} Hz, "
          f"inputs {ds.input_names}, outputs {ds.output_names if len(ds.output_names) <= 6 else str(len(ds.output_names)) + ' outputs'}, "
          f"{len(ds.state_names)} state components"
          + (f", images {ds.trials[0].images.shape[1:]}" if ds.has_images else ""))
    if can_log is not None and not args.json:
        print(f"CAN traces (one per trial): {', '.join(info['can_logs'])}")
    return 0


def _table(res: dict) -> str:
    units = res.get("units", "")
    lines = [f"{res['method']}: open-loop RMSE on {res['n_val_trials']} validation trials, "
             f"{res['n_windows']} windows ({units})",
             "| horizon | seconds | model | persistence | ARX |", "|---|---|---|---|---|"]
    for h in res["horizons"]:
        lines.append(f"| {h['steps']} | {h['seconds']:.3f} | {h['rmse']:.4g} | {h['persistence_rmse']:.4g} | "
                     f"{h['arx_rmse']:.4g} |")
    return "\n".join(lines)


def cmd_evaluate(args) -> int:
    from host.learn import METHODS, fit
    from host.learn.datasets import load_dataset
    from host.learn.evaluate import evaluate
    from host.learn.model import save_artifact

    horizons = None
    if args.horizons:
        try:
            horizons = [int(h) for h in args.horizons.split(",")]
        except ValueError:
            raise SoftLoopError(f"--horizons takes comma-separated step counts, got {args.horizons!r}") from None
        if min(horizons) < 1:
            raise SoftLoopError(f"--horizons takes step counts >= 1, got {args.horizons!r}")
    if args.save_model:
        from host.fileio import check_target

        check_target(args.save_model)
    ds = load_dataset(args.dataset)
    methods = list(METHODS) if args.method == "all" else [args.method]
    opts = _parse_options(args.option)
    results = []
    for m in methods:
        model = fit(m, ds, **(opts if args.method != "all" else {}))
        res = evaluate(model, ds, horizons=horizons, stride=args.stride)
        res["state_source"] = model.meta.get("state_source", model.state_kind)
        results.append(res)
        if args.save_model:
            save_artifact(model.to_artifact(), args.save_model)
        if not args.json:
            print(_table(res) + "\n")
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else results))
    return 0


def _import_pybullet_quietly() -> None:
    """Import PyBullet (through the chain simulator) with its build banner kept off stdout, where
    it would precede a table or the JSON."""
    from host.loop.plant import quiet_c_output

    with quiet_c_output():
        import host.hil_sim.chain  # noqa: F401


@contextlib.contextmanager
def _stdout_to_stderr():
    """Send everything written to stdout meanwhile -- Python's and C's (OSQP prints its
    polishing notes there, through sys.stdout and fd 1) -- to stderr, so that stdout holds only
    the command's own table or JSON."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def cmd_experiment(args) -> int:
    if args.name.startswith("visuo-"):
        return cmd_experiment_visuo(args)
    if args.name == "node":
        _import_pybullet_quietly()
        from host.experiments.node_experiment import run_node_experiment

        res = run_node_experiment(args.out or DEFAULT_OUT / "node", seed=args.seed, quick=args.quick,
                                  progress=not args.no_progress, loop=args.loop, feedback=args.feedback,
                                  period_s=args.period)
        if args.json:
            print(json.dumps(res["rows"], default=lambda o: None))
        else:
            print(Path(res["paths"]["md"]).read_text() if "md" in res.get("paths", {}) else res.get("goal", ""))
            for k, v in res.get("paths", {}).items():
                print(f"{k}: {v}")
        return 0
    if args.name == "deepc-table":
        _import_pybullet_quietly()
        from host.experiments.deepc_table import run_deepc_table

        out = args.out or DEFAULT_OUT / "deepc-table"
        if args.seeds:
            from host.experiments.deepc_table import run_deepc_table_seeds

            if args.dataset is not None:
                raise SoftLoopError("--seeds collects new babbling data for every seed: drop --dataset")
            try:
                seeds = [int(v) for v in args.seeds.split(",") if v.strip()]
            except ValueError:
                raise SoftLoopError(f"--seeds takes comma-separated integers, got {args.seeds!r}") from None
            with _stdout_to_stderr():
                summ = run_deepc_table_seeds(out, seeds, quick=args.quick, link=args.link,
                                             progress=not args.no_progress)
            if args.json:
                print(json.dumps({k: v for k, v in summ.items() if k != "markdown"}, default=lambda o: None))
            else:
                print(summ["markdown"])
                for k, v in summ["paths"].items():
                    print(f"{k}: {v}")
            return 0
        with _stdout_to_stderr():
            res = run_deepc_table(out, quick=args.quick, seed=args.seed,
                                  link=args.link, dataset=args.dataset, progress=not args.no_progress)
        if args.json:
            print(json.dumps({k: res.get(k) for k in ("rows", "goal", "reference", "static_curve")},
                             default=lambda o: None))
        else:
            print(Path(res["paths"]["md"]).read_text())
            for k, v in res["paths"].items():
                print(f"{k}: {v}")
        return 0
    if args.name == "hybrid":
        _import_pybullet_quietly()
        from host.experiments.hybrid import run_hybrid_experiment

        res = run_hybrid_experiment(args.out or DEFAULT_OUT / "hybrid", seed=args.seed, quick=args.quick,
                                    progress=not args.no_progress)
        if args.json:
            print(json.dumps(res["rows"]))
        else:
            print(res["table"])
            for k, v in res.get("files", {}).items():
                print(f"{k}: {v}")
        return 0
    if args.name != "rom-sweep":  # pragma: no cover - argparse restricts choices
        raise SoftLoopError(f"unknown experiment {args.name}")
    from host.loop.collect import collect
    from host.learn.datasets import load_dataset, save_dataset
    from host.learn.sweep import plot_sweep, rom_sweep, sweep_table
    from host.loop.runner import write_json

    from host.fileio import check_writable

    out = args.out or DEFAULT_OUT / f"rom-sweep-{args.robot}"
    try:
        ranks = [int(r) for r in args.ranks.split(",")]
        fractions = [float(f) for f in args.fractions.split(",")]
    except ValueError:
        raise SoftLoopError(f"--ranks takes comma-separated integers and --fractions comma-separated numbers, "
                            f"got --ranks {args.ranks!r} --fractions {args.fractions!r}") from None
    if min(ranks) < 1:
        raise SoftLoopError(f"--ranks must be >= 1, got {args.ranks!r}")
    if not all(0 < f <= 1 for f in fractions):  # also refuses nan
        raise SoftLoopError(f"--fractions must lie in (0, 1], got {args.fractions!r}")
    check_writable(out)
    if args.dataset:
        ds = load_dataset(args.dataset)
    else:
        print(f"rom-sweep: collecting {args.trials} babbling trials of {args.duration:.0f} s on {args.robot} "
              "(give --dataset to reuse one)", file=sys.stderr)
        ds = collect(robot=args.robot, duration_s=args.duration, trials=args.trials, val_trials=1,
                     progress=not args.no_progress)
        save_dataset(ds, out / "dataset.npz")
    bar = None
    if not args.no_progress and sys.stderr.isatty():
        from tqdm import tqdm

        bar = tqdm(total=(len(ranks) + len(fractions)) * 4, unit="fit", file=sys.stderr, leave=False)
    res = rom_sweep(ds, ranks=ranks, fractions=fractions, fraction_rank=args.fraction_rank,
                    progress=(lambda: bar.update(1)) if bar else None)
    if bar:
        bar.close()
    res["dataset"] = str(args.dataset or out / "dataset.npz")
    plot_sweep(res, out / "rom_sweep.png", f"ROM sweep on {ds.robot}")
    res["plot"] = str(out / "rom_sweep.png")
    write_json(res, out / "rom_sweep.json")
    if args.json:
        print(json.dumps(res))
    else:
        print(sweep_table(res))
        print(f"\nplot: {res['plot']}\ntable: {out / 'rom_sweep.json'}")
    return 0


def cmd_experiment_visuo(args) -> int:
    from host.experiments.visuo_experiments import ExperimentOptions, run_visuo_experiment

    if args.knots < 1:
        raise SoftLoopError(f"--knots must be >= 1 (got {args.knots})")
    opts = ExperimentOptions(model=args.model or DEFAULT_OUT / "visuo" / "model.pt",
                             dataset=args.dataset or DEFAULT_OUT / "datasets" / "six_input_arm_images.npz",
                             out=args.out or DEFAULT_OUT / args.name, knots=args.knots, horizon_s=args.horizon_s,
                             maxiter=args.maxiter, maxfun=args.maxfun, seed=args.seed, link=args.link,
                             loop=not args.no_loop, progress=not args.no_progress)
    res = run_visuo_experiment(args.name, opts)
    if args.json:
        print(json.dumps(res["rows"]))
    else:
        print(res["table"])
        for k, v in res["files"].items():
            print(f"{k}: {', '.join(v) if isinstance(v, list) else v}")
    return 0


def cmd_train_visuo(args) -> int:
    from host.learn.datasets import load_dataset
    from host.learn.visuo import VisuoConfig, train_visuo

    cfg = VisuoConfig.tiny() if args.tiny else VisuoConfig.default()
    kw = {"seed": args.seed, "device": args.device}
    if args.image_size is not None:
        kw["image_size"] = args.image_size
    if args.epochs is not None:
        kw["epochs"] = args.epochs
    if args.time_limit is not None:
        kw["time_limit_s"] = args.time_limit
    cfg = cfg.replace(**kw)
    out = args.out or DEFAULT_OUT / "visuo"
    from host.fileio import check_writable

    check_writable(out)  # before the training, not after it
    ds = load_dataset(args.dataset)
    res = train_visuo(ds, cfg, out_dir=out, resume=args.resume, progress=not args.no_progress)
    info = {"model": str(res.paths["model"]), "checkpoint": str(res.paths["checkpoint"]),
            "history": str(res.paths["history"]), "frames_png": str(res.paths["frames"]),
            "epochs": len(res.history), "val_mse": res.val_mse, "train_mse": res.history[-1]["train_mse"],
            "baseline_mean_image_mse": res.baseline_mean_image_mse, "image_size": cfg.image_size,
            "seconds": sum(h["seconds"] for h in res.history)}
    if args.json:
        print(json.dumps(info))
        return 0
    print("| epoch | train MSE | val MSE | s |\n|---|---|---|---|")
    for h in res.history:
        print(f"| {h['epoch']} | {h['train_mse']:.5f} | {h['val_mse']:.5f} | {h['seconds']:.1f} |")
    print(f"validation MSE {res.val_mse:.5f} (the paper's satisfactory threshold 0.05; the mean image of the "
          f"training frames scores {res.baseline_mean_image_mse:.5f})")
    for k in ("model", "frames_png", "history"):
        print(f"{k}: {info[k]}")
    return 0


def _floats(text, name):
    """'0.1' or '1,0.5' -> a float or a list of floats (one per channel)."""
    if text is None:
        return None
    try:
        vals = [float(v) for v in str(text).split(",")]
    except ValueError:
        raise SoftLoopError(f"--{name} takes a number or comma-separated numbers (one per channel), got {text!r}") from None
    if not all(math.isfinite(v) for v in vals):
        raise SoftLoopError(f"--{name} takes finite numbers, got {text!r}")
    return vals[0] if len(vals) == 1 else vals


def cmd_train(args) -> int:
    from host.codegen.deepc_artifact import train_deepc
    from host.learn.datasets import load_dataset
    from host.learn.model import save_artifact

    if getattr(args, "offset_free", False) and args.method != "deepc":
        raise SoftLoopError(f"--offset-free is an option of train deepc, not of train {args.method}")
    if args.method == "visuo":
        return cmd_train_visuo(args)
    if args.out is None:
        raise SoftLoopError(f"train {args.method} needs --out FILE (the model artifact to write)")
    from host.fileio import check_target, write_results

    if args.out.suffix != ".npz":
        raise SoftLoopError(f"model artifacts end in .npz (got --out {args.out})")
    check_target(args.out)
    if args.method == "rom-mpc":
        from host.commands.train_rom import cmd_train_rom

        return cmd_train_rom(args)
    if args.method != "deepc":  # pragma: no cover - argparse restricts choices
        raise SoftLoopError(f"unknown training method {args.method}")
    ds = load_dataset(args.dataset)
    r = "auto" if args.r is None else args.r
    outputs = [o for o in args.outputs.split(",") if o.strip()] if args.outputs else None
    art, ctl = train_deepc(ds, T_ini=args.t_ini, N=args.horizon, r=r, lambda_y=args.lambda_y,
                           lambda_g=args.lambda_g, Q=_floats(args.q, "q"), R=_floats(args.r_weight, "r-weight"),
                           u_min=_floats(args.u_min, "u-min"), u_max=_floats(args.u_max, "u-max"),
                           du_max=_floats(args.du_max, "du-max"), outputs=outputs, n=args.n,
                           truncate=args.truncate, incremental=args.offset_free)
    path = write_results(args.out.parent, {args.out.name: lambda p: save_artifact(art, p)}, "model")[args.out.name]
    meta = art["meta"]
    info = {"model": str(path), "kind": "deepc", "dataset": str(args.dataset), "hash": meta["hash"],
            "nu": meta["nu"], "ny": meta["ny"], "t_ini": meta["t_ini"], "horizon": meta["horizon"],
            "qp_n": meta["qp_n"], "qp_m": meta["qp_m"], "columns": meta["columns"],
            "hankel_columns": meta["hankel_columns"], "train_trials": meta["train_trials"],
            "outputs": meta["output_names"], "units": meta["units"], "settings": meta["settings"],
            "eig_H": meta["eig_H"], "cond_H": meta["cond_H"]}
    if args.json:
        print(json.dumps(info))
    else:
        st = meta["settings"]
        red = f"r {st['r']}" if st["r"] else (f"truncated to {st['truncate']}" if st.get("truncate")
                                              else "no SVD reduction")
        print(f"wrote {path}: {'offset-free ' if st.get('incremental') else ''}DeePC from {meta['train_trials']} training trials ({meta['hankel_columns']} Hankel "
              f"columns, {red}), T_ini {meta['t_ini']}, N {meta['horizon']}, outputs {meta['output_names']}; "
              f"QP {meta['qp_n']} variables, {meta['qp_m']} rate rows; H eigenvalues "
              f"{meta['eig_H'][0]:.3g} .. {meta['eig_H'][1]:.3g}; hash {meta['hash']}")
    return 0


def cmd_codegen(args) -> int:
    from host.codegen.header import write_header

    art = load_model(args.model)
    name = args.name or args.out.stem
    summary = write_header(art, args.out, source=args.model.name, name=name)
    summary["model"] = str(args.model)
    summary["name"] = name
    if args.json:
        print(json.dumps(summary))
    else:
        d = summary["dims"]
        print(f"wrote {args.out}: {summary['kind']} model {name}, hash {summary['hash']}, NU {d['nu']}, NY {d['ny']}, "
              f"T_ini {d['t_ini']}, N {d['horizon']}, QP {d['qp_n']} x {d['qp_n']}, {d['qp_m']} rate rows")
        for k, b in summary["bytes"].items():
            print(f"  {k}: {b} bytes")
        print(f"  total: {summary['total_bytes']} bytes of float32 arrays")
    return 0


def cmd_flash(args) -> int:
    from host.target.flash import flash, format_summary

    summary = flash(args.target, args.header, build_dir=args.build_dir,
                    log=None if args.json else (lambda s: print(s, flush=True)))
    if args.json:
        print(json.dumps(summary))
    else:
        print(format_summary(summary))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="softloop",
        description="SoftLoop host stack: run the emulated firmware against the HIL simulator, "
                    "measure it, and benchmark it.")
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND", required=True)

    r = sub.add_parser("run", help="closed-loop HIL run: fw_emu (or a board) against the simulated robot",
                       description="Start fw_emu, run a pressure set-point sequence in lockstep with the "
                                   "simulator, write a log (CSV), a plot (PNG) and metrics (JSON).")
    _add_run_args(r)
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
    b.add_argument("--repeats", type=POS_INT, default=3, help="runs per link; the median is reported (default 3)")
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
                                   "and, with --images, camera frames.")
    c.add_argument("--robot", default="planar_arm", help="robot (default planar_arm)")
    c.add_argument("--duration", type=POS_FLOAT, default=30.0, metavar="S", help="simulated seconds per trial (default 30)")
    c.add_argument("--trials", type=POS_INT, default=4, help="trials (default 4)")
    c.add_argument("--val-trials", type=POS_INT, default=1, help="of which the last N are validation (default 1)")
    c.add_argument("--sample-hz", type=POS_FLOAT, default=None,
                   help="dataset sample rate (default 100 Hz; with --images the camera's rate)")
    c.add_argument("--images", action="store_true",
                   help="also record a camera frame per sample (robots with a camera: six_input_arm, tendon_arm)")
    c.add_argument("--no-state", action="store_true", help="leave the simulator's full state x out of the dataset")
    c.add_argument("--max-fraction", type=FRACTION, default=1.0,
                   help="babble up to this fraction of each chamber's set-point limit (default 1)")
    c.add_argument("--link", default="serial-socket", help="emulator link (default serial-socket)")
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

    d = sub.add_parser("demo", help="the whole loop on the emulated target and the simulator",
                       description="Planar arm, fw_emu in lockstep: a HIL pressure run, then the firmware's own "
                                   "DeePC (babbling data, train, codegen, flash, run --controller deepc "
                                   "--reference sine against the open-loop baseline); prints where the "
                                   "plots, logs and metrics are.")
    d.add_argument("--out", type=Path, default=DEFAULT_OUT / "demo", metavar="DIR", help="output folder (default out/demo)")
    d.add_argument("--link", default="slcan", help="slcan, serial or serial-socket (default slcan)")
    d.add_argument("--duration", type=POS_FLOAT, default=10.0, metavar="S", help="simulated seconds (default 10)")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.add_argument("--no-deepc", action="store_true", help="only the pressure run (skip the DeePC part)")
    d.set_defaults(fn=cmd_demo)
    return p


def main(argv=None) -> int:
    from host.hil_sim.robot_config import RobotConfigError

    args = build_parser().parse_args(argv)  # a usage error exits 2 (argparse)
    try:
        return args.fn(args)
    except (SoftLoopError, RobotConfigError) as e:  # a refused input or a failed run: exit 1
        print(f"softloop: error: {_one_line(e)}", file=sys.stderr)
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
