"""``softloop robot-sim``: the simulated robot on the wall clock, wired to fw_emu --wire."""

from __future__ import annotations

import sys

from host.jsonout import dumps as json_dumps

__all__ = ["cmd_robot_sim", "add_robot_sim_parser"]


def cmd_robot_sim(args) -> int:
    from host.loop.robot_sim import RobotSim

    rs = RobotSim(args.robot, args.wire, seed=args.seed)
    try:
        print(f"robot-sim: {rs.cfg.robot.name} on the wall clock, wired through {args.wire} "
              f"({rs.n} channels, mocap {rs.cfg.mocap.rate_hz:g} Hz); SIGINT / SIGTERM stop it", flush=True)
        summary = rs.run(duration_s=args.duration)
    finally:
        rs.close()
    print(json_dumps(summary) if args.json else
          f"robot-sim stopped: {summary['steps']} steps ({summary['simulated_s']:.2f} s), {summary['late_steps']} late "
          f"(max {summary['max_late_s'] * 1e3:.1f} ms), {summary['mocap_samples']} mocap samples, "
          f"board ticks seen {summary['board_ticks']}", file=sys.stdout, flush=True)
    return 0


def add_robot_sim_parser(sub, pos_float) -> None:
    rs = sub.add_parser("robot-sim", help="the simulated robot on the wall clock, wired to fw_emu --wire",
                        description="Run the robot's simulator in real time (1 kHz steps on the wall clock) as "
                                    "the robot of a live run: its chambers (or motors) are driven by the valve "
                                    "(H-bridge) outputs an emulated board (fw_emu --serial pty --wire PATH, real "
                                    "time) writes into the wiring file PATH, its sensor counts are written there "
                                    "for the board's HAL, and its motion capture too, at the robot's mocap rate "
                                    "with its capture time (read by softloop run --sensor wire:PATH). Runs until "
                                    "SIGINT / SIGTERM (or --duration), then prints its step counts.")
    rs.add_argument("--robot", default="planar_arm", help="robot name or TOML path (default: planar_arm)")
    rs.add_argument("--wire", required=True, metavar="PATH",
                    help="the wiring file shared with fw_emu --wire PATH (created if it does not exist)")
    rs.add_argument("--seed", type=int, default=0, help="simulator noise seed (default 0)")
    rs.add_argument("--duration", type=pos_float, default=None, metavar="S",
                    help="stop after S wall seconds (default: run until SIGINT / SIGTERM)")
    rs.add_argument("--json", action="store_true", help="the final summary as one JSON object")
    rs.set_defaults(fn=cmd_robot_sim)
