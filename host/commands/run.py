"""``softloop run`` (pressure / position runs and the firmware's predictive runs), ``collect``,
``bench`` and ``robots``.

``softloop run --link serial:PATH|can:... --sensor SPEC [--baud N]`` runs a real robot: no
simulator, the board on its own clock, the host on the wall clock (:mod:`host.loop.runner`);
the output says that the scoring is on the measured tip and gives the live runtime's counts."""

from __future__ import annotations

import logging
import math
import sys
from pathlib import Path

from host.errors import SoftLoopError
from host.jsonout import dumps as json_dumps
from host.commands.common import DEFAULT_CAN_LOG, DEFAULT_OUT, can_log_path, fmt_value, print_run, load_model

__all__ = ["cmd_run_predictive", "cmd_run", "cmd_bench", "robots_table", "cmd_robots", "cmd_collect"]

log = logging.getLogger(__name__)


def print_live(m: dict) -> None:
    """A real robot's run: what the scoring is on, late ticks, telemetry, the measurement stream."""
    if not m.get("live"):
        return
    print(f"  real robot: scored on {m['scored_on']}; channel values from {m['channel_values_from']}")
    tel = m.get("telemetry") or {}
    late = ", ".join(f"{k} {v} late / {tel['missing'][k]} missing of {tel['received'][k]}"
                     for k, v in tel.get("late", {}).items())
    print(f"  host ticks late {m['late_ticks']} (max {fmt_value((m['max_late_s'] or 0.0) * 1e3, '.1f')} ms); "
          f"telemetry: {late or 'none watched'}; longest board silence "
          f"{fmt_value(tel.get('max_silence_s', 0.0) * 1e3, '.1f')} ms (limit {tel.get('silent_limit_s', 0):g} s)")
    ms = m.get("measurement_stream")
    if ms:
        iv, lat, src = ms["forward_interval"], ms["latency"], ms["source"]
        print(f"  measurement stream: {ms['samples']} samples to the firmware, interval mean "
              f"{fmt_value(_ms(iv['mean_s']), '.2f')} ms std {fmt_value(_ms(iv['std_s']), '.2f')} ms max "
              f"{fmt_value(_ms(iv['max_s']), '.2f')} ms; latency mean {fmt_value(_ms(lat['mean_s']), '.2f')} ms max "
              f"{fmt_value(_ms(lat['max_s']), '.2f')} ms; stale {src.get('stale')}, dropouts {src.get('dropouts')}")


def _ms(v):
    return None if v is None else v * 1e3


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
    log.debug("%s run of %s (model %s, header %s) on %s, output in %s", args.controller, args.robot, args.model,
              args.header, args.link, out)
    m = run_tracking(args.robot, args.link, args.header, art["meta"], duration_s=args.duration,
                     period_s=args.period, seed=args.seed, baseline=not args.no_baseline,
                     progress=not args.no_progress and sys.stderr.isatty(), out=out,
                     can_log=can_log_path(getattr(args, "can_log", DEFAULT_CAN_LOG), out),
                     sensor=getattr(args, "sensor", None), baud=getattr(args, "baud", None),
                     **({"target": args.target} if getattr(args, "target", None) not in (None, "fw_emu") else {}))
    if args.json:
        print(json_dumps(m))
        return 0
    print(f"robot {m['robot']}  link {m['link']}  {m['controller']} in the firmware (model {m['model_hash']}, "
          f"{m['model_dt_s'] * 1e3:.0f} ms steps), sine reference period {args.period:g} s, "
          f"{m['duration_s']:.1f} {'wall' if getattr(args, 'sensor', None) else 'simulated'} s")
    print(f"  tracking error from {m['tracking_from_s']:.2f} s: mean {fmt_value(m['mean_tracking_error_mm'], '.2f')} mm, "
          f"max {fmt_value(m['max_tracking_error_mm'], '.2f')} mm")
    if "baseline" in m:
        b = m["baseline"]
        print(f"  open-loop baseline (pressure PID on the feed-forward): mean {fmt_value(b['mean_tracking_error_mm'], '.2f')}"
              f" mm, max {fmt_value(b['max_tracking_error_mm'], '.2f')} mm")
    print(f"  predictive steps {m['predictive_steps']}: {m['solver_status_counts']}; mean iterations "
          f"{fmt_value(m['solve_iterations_mean'], '.1f')}; held {m['held_steps']}")
    print(f"  final state {m['final_state']}; faults: {[f['name'] for f in m['faults']] or 'none'}; "
          f"real-time factor {m['real_time_factor']:.1f}")
    if getattr(args, "sensor", None):
        print_live({**m, "channel_values_from": "the board's telemetry (its own sensors)"})
    for k, v in m.get("files", {}).items():
        print(f"  {k}: {v}")
    return 0


def _drives_link(args, cmd: str):
    """``--drives``: the session link of the CiA 402 drives (:mod:`host.loop.drives`), which takes
    --link's place; None without it. The options that need the firmware are refused with it."""
    from host.loop.drives import drives_link, parse_drives

    link = drives_link(getattr(args, "drives", None))
    if link is None:
        return None
    for opt, bad in (("--sensor", getattr(args, "sensor", None) is not None),
                     ("--target", getattr(args, "target", None) not in (None, "fw_emu")),
                     ("--controller", getattr(args, "controller", "pressure") != "pressure"),
                     ("--baud", getattr(args, "baud", None) is not None)):
        if bad:
            raise SoftLoopError(f"--drives {link} runs the rods without the firmware: {opt} needs the firmware "
                                f"(softloop {cmd} without --drives)")
    if not parse_drives(link).virtual:
        raise SoftLoopError(f"--drives {link}: softloop {cmd} drives the simulated arm (--drives epos4); real "
                            f"drives need a real robot's measurements, which the {cmd} command does not yet pass "
                            f"to them (the master, host.target.cia402, opens any python-can interface)")
    return link


def cmd_run(args) -> int:
    from host import fileio
    from host.loop import runner
    from host.loop.program import CsvProgram
    from host.hil_sim.robot_config import load_robot
    from host.loop.runner import RunConfig, plot_run, write_json, write_log_csv
    from host.loop.mcap_log import write_result_mcap

    drives = _drives_link(args, "run")
    if drives is not None:
        args.link = drives   # the session runs the drives (CiA 402 over CANopen) instead of fw_emu
    if getattr(args, "baud", None) is not None and not args.link.startswith("serial:"):
        raise SoftLoopError(f"--baud is the line rate of a serial board (--link serial:PATH), not of {args.link}")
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
    can_log = can_log_path(getattr(args, "can_log", DEFAULT_CAN_LOG), out)
    sensor = getattr(args, "sensor", None)
    baud = getattr(args, "baud", None)
    images = bool(getattr(args, "images", False))
    if images and (getattr(cfg, "camera", None) is None or sensor is not None):
        raise SoftLoopError(f"--images renders the simulated camera: {cfg.robot.name} has none"
                            if sensor is None else "--images renders the simulated camera, not a real robot's")
    rc = RunConfig(robot=args.robot, link=args.link, duration_s=args.duration, program=program,
                   program_label=label, seed=args.seed, progress=not args.no_progress and sys.stderr.isatty(),
                   can_log=can_log, sensor=sensor, baud=baud, target=getattr(args, "target", None),
                   images=images, sample_hz=cfg.camera.rate_hz if images else None)
    from host.hil_sim.errors import SimulationUnstableError

    log.debug("run %s, output in %s", rc, out)
    fileio.check_writable(out)  # a folder that cannot be written is refused before the run, not after
    try:
        res = runner.run_hil(rc)
    except SimulationUnstableError as exc:
        part = getattr(exc, "result", None)
        if part is not None:
            files = fileio.write_results(out, {"log.csv": lambda p: write_log_csv(part.log, p),
                                               "run.mcap": lambda p: write_result_mcap(p, part, cfg),
                                               "metrics.json": lambda p: write_json(dict(part.metrics), p)},
                                         "partial results")
            raise SoftLoopError(f"the simulation went unstable and was stopped: {exc}; the log up to then is in "
                                f"{files['log.csv']}") from None
        raise
    n = len(cfg.rods) if kind == "position" else len(cfg.chambers)  # rods on a motor robot
    png = "position.png" if kind == "position" else "pressure.png"
    m = dict(res.metrics)

    def metrics(path):
        m["files"] = {"log": str(path.parent / "log.csv"), "mcap": str(path.parent / "run.mcap"),
                      "plot": str(path.parent / png), "metrics": str(path)}
        if can_log is not None:
            m["files"]["can_log"] = str(can_log)
        write_json(m, path)

    fileio.write_results(out, {"log.csv": lambda p: write_log_csv(res.log, p),
                               "run.mcap": lambda p: write_result_mcap(p, res, cfg),
                               png: lambda p: plot_run(res.log, n, p, f"{cfg.robot.name}: "
                                                       f"{'live' if sensor else 'HIL'} {kind} run over {args.link}",
                                                       robot=cfg.robot.name, model_hash=None,
                                                       controller=(f"EPOS4 drives (CiA 402 profile position), "
                                                                   f"program {label}" if drives else
                                                                   f"firmware {kind} loop, program {label}")),
                               "metrics.json": metrics}, "run's log, plot and metrics")
    if args.json:
        print(json_dumps(m))
    else:
        print_run(m)
        print_live(m)
    return 0


def cmd_bench(args) -> int:
    from host.bench import bench_hil  # noqa: F401 - also the learn bench below

    if args.what == "hil":
        links = [args.link] if args.link else ["serial-socket", "serial", "slcan"]
        reps = {} if args.repeats is None else {"repeats": args.repeats}
        res = bench_hil(args.robot, args.duration, links, seed=args.seed, load=args.load, **reps)
    elif args.what == "learn":
        from host.bench import bench_learn

        res = bench_learn(load=args.load, **({} if args.repeats is None else {"repeats": args.repeats}))
    elif args.what == "solver":
        from host.bench import bench_solver

        res = bench_solver(args)
    else:  # pragma: no cover - argparse restricts choices
        raise SoftLoopError(f"unknown benchmark {args.what}")
    if args.json:
        print(json_dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")
    return 0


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
        print(json_dumps(rows))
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
    from host.learn.datasets import H5_SUFFIXES, SUFFIXES, default_suffix, save_dataset
    from host.learn.errors import DataError

    out = args.out
    if out is not None:  # refused before the trials run, not after them
        if out.suffix not in SUFFIXES:
            raise DataError(f"dataset files end in .npz or .h5 (got --out {out}): .npz for small data, .h5 "
                            "(HDF5, frames read lazily) for datasets with images")
        check_target(out)
    else:
        from host.fileio import check_writable

        check_writable(DEFAULT_OUT / "datasets")
    # the container follows --out's suffix; by default HDF5 with --images, .npz without
    target = out or DEFAULT_OUT / "datasets" / f"{load_robot(args.robot).robot.name}_babble{default_suffix(args.images)}"
    from host.protocol.bus import parse_link

    drives = _drives_link(args, "collect")
    if drives is not None:
        args.link = drives   # the session runs the drives (CiA 402 over CANopen) instead of fw_emu
    elif getattr(args, "sensor", None) is not None or not parse_link(args.link).emulated:
        if out is not None and out.suffix in H5_SUFFIXES:
            raise DataError(f"--out {out}: a real robot's dataset holds no camera frames and is written as .npz "
                            "(with its measured timing): give a .npz file")
        if out is None:  # beside, not over, a simulated robot's dataset
            target = target.with_name(f"{target.stem.removesuffix('_babble')}_real_babble.npz")
        return _collect_real(args, target)
    if getattr(args, "baud", None) is not None:
        raise SoftLoopError(f"--baud is the line rate of a board's serial link (--link serial:PATH), not of "
                            f"--link {args.link}")
    can_log = can_log_path(args.can_log, target.parent, default_name=f"{target.stem}_can.log")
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
    print(json_dumps(info) if args.json else
          f"wrote {path}: {len(ds.train)} train + {len(ds.val)} val trials, {n} samples at {1 / ds.dt:.0f} Hz, "
          f"inputs {ds.input_names}, outputs {ds.output_names if len(ds.output_names) <= 6 else str(len(ds.output_names)) + ' outputs'}, "
          f"{len(ds.state_names)} state components"
          + (f", images {ds.trials[0].images.shape[1:]}" if ds.has_images else ""))
    if can_log is not None and not args.json:
        print(f"CAN traces (one per trial): {', '.join(info['can_logs'])}")
    return 0


def _collect_real(args, target: Path) -> int:
    """``softloop collect --link serial:PATH|can:... --sensor SPEC``: babbling on a real robot in
    real time (:func:`host.loop.collect.collect_real`), the dataset with its measured timing."""
    from host.fileio import write_results
    from host.loop.collect import RealCollectError, collect_real, save_real_dataset

    if args.sensor is None:
        raise SoftLoopError(f"--link {args.link} is a board: a real robot's outputs come from --sensor SPEC "
                            "(mocap:TYPE:HOST:BODY, camera:DEVICE_OR_FILE, or wire:PATH for softloop robot-sim)")
    if args.images:
        raise SoftLoopError("--images records the simulator's camera; on a real robot the camera is a sensor "
                            "(--sensor camera:DEVICE_OR_FILE tracks the tip), and no frames are stored")
    can_log = can_log_path(args.can_log, target.parent, default_name=f"{target.stem}_can.log")
    partial = target.with_name(f"{target.stem}.partial.npz")
    try:
        ds, timing = collect_real(robot=args.robot, link=args.link, sensor=args.sensor, duration_s=args.duration,
                                  trials=args.trials, val_trials=args.val_trials, sample_hz=args.sample_hz,
                                  seed=args.seed, max_fraction=args.max_fraction, progress=not args.no_progress,
                                  baud=args.baud, can_log=can_log, partial_path=partial)
    except RealCollectError as exc:
        if args.json and exc.partial is not None:
            print(json_dumps({"partial": str(exc.partial), "trials": exc.trials_done, "error": str(exc)}))
        raise
    path = write_results(target.parent, {target.name: lambda p: save_real_dataset(ds, p, timing)},
                         "dataset")[target.name]
    n = sum(len(tr) for tr in ds.trials)
    iv, lat = timing["sensor_intervals"], timing["latency"]
    st = timing["sensor_stats"]
    info = {"dataset": str(path), "robot": ds.robot, "trials": len(ds.trials), "train": len(ds.train),
            "val": len(ds.val), "samples": n, "dt": ds.dt, "inputs": ds.input_names, "outputs": ds.output_names,
            "states": 0, "images": None, "can_log": str(can_log) if can_log is not None else None,
            "timing": timing}
    if args.json:
        print(json_dumps(info))
        return 0

    def ms(v):
        return "n/a" if v is None else f"{v * 1e3:.2f}"

    print(f"wrote {path}: {len(ds.train)} train + {len(ds.val)} val trials, {n} samples at {1 / ds.dt:.0f} Hz "
          f"(real time over {args.link}), inputs {ds.input_names}, outputs "
          f"{ds.output_names if len(ds.output_names) <= 6 else str(len(ds.output_names)) + ' outputs'}, no state")
    print(f"  sensor {args.sensor}: {iv['samples']} samples, interval mean {ms(iv['interval_mean_s'])} ms, "
          f"std {ms(iv['interval_std_s'])} ms, max {ms(iv['interval_max_s'])} ms (nominal "
          f"{iv['nominal_interval_s'] * 1e3:.2f} ms), {iv['gaps']} gaps; dropouts {st.get('dropouts')}, "
          f"stale {st.get('stale')}; latency mean {ms(lat['latency_mean_s'])} ms, max {ms(lat['latency_max_s'])} ms; "
          f"late host ticks {timing['wall_clock']['late_ticks']}")
    if can_log is not None:
        print(f"CAN trace: {can_log}")
    return 0
