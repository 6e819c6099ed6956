"""softloop: the SoftLoop host command line.

Every command works against the emulated target (fw_emu) and the HIL simulator by default.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from host.errors import SoftLoopError

DEFAULT_OUT = Path("out")


def _add_run_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="planar_arm", help="robot name or TOML path (default: planar_arm)")
    p.add_argument("--link", default="slcan",
                   help="slcan | serial | serial-socket | socketcan:IFACE start fw_emu on that link "
                        "(default slcan; slcan and serial are ptys, serial-socket a Unix socket); "
                        "can:slcan:PATH | can:socketcan:IFACE | serial:PATH use an existing device")
    p.add_argument("--duration", type=float, default=10.0, metavar="S", help="simulated seconds (default 10)")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed (default 0)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="where the log (CSV), plot (PNG) and metrics (JSON) go (default out/run-ROBOT-LINK)")
    p.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def cmd_run(args) -> int:
    from host.hil_sim.program import CsvProgram
    from host.hil_sim.robot_config import load_robot
    from host.hil_sim.runner import RunConfig, plot_run, run_hil, write_json, write_log_csv

    if args.duration <= 0:
        raise SoftLoopError("--duration must be > 0")
    cfg = load_robot(args.robot)
    program, label = None, "steps+sine"
    if args.setpoints:
        program, label = CsvProgram(args.setpoints, len(cfg.chambers)), str(args.setpoints)
    rc = RunConfig(robot=args.robot, link=args.link, duration_s=args.duration, program=program,
                   program_label=label, seed=args.seed, progress=not args.no_progress and sys.stderr.isatty())
    res = run_hil(rc)
    out = args.out or DEFAULT_OUT / f"run-{cfg.robot.name}-{args.link.replace(':', '_').replace('/', '_')}"
    n = len(cfg.chambers)
    write_log_csv(res.log, out / "log.csv")
    plot_run(res.log, n, out / "pressure.png", f"{cfg.robot.name}: HIL pressure run over {args.link}")
    m = dict(res.metrics)
    m["files"] = {"log": str(out / "log.csv"), "plot": str(out / "pressure.png"), "metrics": str(out / "metrics.json")}
    write_json(m, out / "metrics.json")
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
    if st:
        print(f"  step {st['from_kpa']:.0f} -> {st['to_kpa']:.0f} kPa at {st['t_s']:.2f} s: "
              f"settled within {m['settle_band'] * 100:.0f} % in {_fmt(m['settle_time_s'])} s")
    print("  pressure RMSE (kPa): " + ", ".join(f"chamber {i} {_fmt(v)}" for i, v in enumerate(m["pressure_rmse_kpa"])))
    print(f"  cap exceeded: {m['cap_exceeded_samples']} samples; frames dropped: {m['frames_dropped']}; "
          f"final state {m['final_state']}; faults: {[f['name'] for f in m['faults']] or 'none'}")
    print(f"  real-time factor {m['real_time_factor']:.1f} (wall {m['wall_s']:.2f} s)")
    for k, v in m["files"].items():
        print(f"  {k}: {v}")


def cmd_bench(args) -> int:
    from host.bench import bench_hil

    if args.what == "hil":
        links = [args.link] if args.link else ["serial-socket", "serial", "slcan"]
        res = bench_hil(args.robot, args.duration, links, seed=args.seed, repeats=args.repeats)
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
                                  setpoints=None)
    cmd_run(run_args)
    print(f"demo done: plot, log and metrics are in {out / 'pressure'}")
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
    r.add_argument("--mode", choices=["pressure"], default="pressure",
                   help="pressure: the firmware's pressure PID follows set-points (default)")
    r.add_argument("--setpoints", type=Path, default=None, metavar="CSV",
                   help="set-points from a CSV (header t_s,chamber_0_kpa,...; zero-order hold) "
                        "instead of the default steps and sine")
    r.set_defaults(fn=cmd_run)

    b = sub.add_parser("bench", help="benchmarks (JSON with --json)",
                       description="hil: real-time factor of the lockstep HIL run and callgrind "
                                   "instructions per firmware tick.")
    b.add_argument("what", choices=["hil"], help="hil: lockstep HIL loop and firmware tick")
    b.add_argument("--robot", default="planar_arm", help="robot (default planar_arm)")
    b.add_argument("--duration", type=float, default=5.0, metavar="S", help="simulated seconds per run (default 5)")
    b.add_argument("--link", default=None,
                   help="only this link (default: serial-socket, then the serial and slcan ptys)")
    b.add_argument("--repeats", type=int, default=3, help="runs per link; the median is reported (default 3)")
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--json", action="store_true", help="print one JSON object")
    b.set_defaults(fn=cmd_bench)

    d = sub.add_parser("demo", help="the whole loop on the emulated target and the simulator",
                       description="Planar arm, fw_emu in lockstep, HIL pressure run; prints where the "
                                   "plot, log and metrics are.")
    d.add_argument("--out", type=Path, default=DEFAULT_OUT / "demo", metavar="DIR", help="output folder (default out/demo)")
    d.add_argument("--link", default="slcan", help="slcan, serial or serial-socket (default slcan)")
    d.add_argument("--duration", type=float, default=10.0, metavar="S", help="simulated seconds (default 10)")
    d.add_argument("--no-progress", action="store_true", help="no progress bar")
    d.set_defaults(fn=cmd_demo)
    return p


def main(argv=None) -> int:
    from host.hil_sim.robot_config import RobotConfigError

    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (SoftLoopError, RobotConfigError) as e:
        print(f"softloop: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("softloop: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
