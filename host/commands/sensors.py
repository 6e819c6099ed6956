"""The sensor commands: ``softloop calibrate-camera`` (ChArUco images -> intrinsics file) and
``softloop sensor-check`` (open a --sensor spec, read it a few seconds, print what came)."""

from __future__ import annotations

import re
import time
from pathlib import Path

from host.jsonout import dumps as json_dumps
from host.errors import SoftLoopError

__all__ = ["board_size", "cmd_calibrate_camera", "cmd_sensor_check", "add_sensor_args"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def board_size(text: str) -> tuple[int, int]:
    """``COLSxROWS`` (argparse type)."""
    import argparse

    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 2 or int(m.group(2)) < 2:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS squares, each >= 2, e.g. 7x5 (got {text!r})")
    return int(m.group(1)), int(m.group(2))


def _images(paths) -> list[Path]:
    from host.sense.calibrate import CalibrationError

    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise CalibrationError(f"{p} is a folder with no images ({', '.join(IMAGE_SUFFIXES)})")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise CalibrationError(f"image {p} not found")
    return out


def _origin(text: str | None):
    from host.sense.calibrate import CalibrationError

    if text is None:
        return (0.0, 0.0, 0.0)
    try:
        v = tuple(float(x) / 1e3 for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise CalibrationError(f"--world-origin must be X,Y,Z in mm (got {text!r})")
    return v


def cmd_calibrate_camera(args) -> int:
    """ChArUco board images -> intrinsics file (JSON), written whole or not at all."""
    from host.fileio import check_target
    from host.sense.calibrate import board_axes, board_pose, calibrate_charuco, world_pose_from_board, write_intrinsics

    cols, rows = args.board
    R_wb = board_axes(args.world_axes)
    origin = _origin(args.world_origin)
    images = _images(args.images)
    check_target(args.out)
    res = calibrate_charuco(images, cols, rows, args.square / 1e3, args.marker / 1e3, dictionary=args.dict,
                            legacy=args.legacy)
    pose = None
    if args.world_image is not None:
        R_cb, t_cb = board_pose(args.world_image, res.K, res.dist, cols, rows, args.square / 1e3,
                                args.marker / 1e3, dictionary=args.dict, legacy=args.legacy)
        pose = world_pose_from_board(R_cb, t_cb, origin, R_wb)
    write_intrinsics(args.out, res.K, res.dist, res.image_size, rms_px=res.rms_px, camera_pose=pose,
                     board=res.board, images_used=[str(u) for u in res.used],
                     images_skipped=[str(u) for u in res.skipped], corners=res.corners,
                     std_px=dict(zip(("fx", "fy", "cx", "cy"), res.std_px)))
    K = res.K
    summary = {"out": str(args.out), "image_size": list(res.image_size), "images": len(images),
               "used": len(res.used), "corners": res.corners, "rms_reprojection_px": res.rms_px,
               "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2],
               "std_px": dict(zip(("fx", "fy", "cx", "cy"), res.std_px)), "dist_coeffs": res.dist.tolist(),
               "camera_pose": pose is not None}
    if args.json:
        print(json_dumps(summary, indent=1))
        return 0
    sd = dict(zip(("fx", "fy", "cx", "cy"), res.std_px))
    print(f"calibrated {res.image_size[0]}x{res.image_size[1]} from {len(res.used)} of {len(images)} images "
          f"({res.corners} corners)")
    for k, v in (("fx", K[0, 0]), ("fy", K[1, 1]), ("cx", K[0, 2]), ("cy", K[1, 2])):
        print(f"  {k} = {v:.2f} +- {sd.get(k, float('nan')):.2f} px")
    print("  dist (k1 k2 p1 p2 k3) = " + " ".join(f"{d:.4g}" for d in res.dist[:5]))
    print(f"RMS reprojection error {res.rms_px:.3f} px")
    if res.skipped:
        print(f"no board (or fewer than 6 corners) in: {', '.join(map(str, res.skipped))}")
    print(f"wrote {args.out}" + (" (with the camera pose from the world image)" if pose is not None else ""))
    return 0


def cmd_sensor_check(args) -> int:
    """Open a --sensor spec, poll it for --duration seconds, print its statistics."""
    from host.sense.source import open_sensor

    cfg = None
    if args.robot is not None:
        from host.hil_sim.robot_config import load_robot

        cfg = load_robot(args.robot)
    src = open_sensor(args.spec, cfg)
    last = None
    try:
        t_end = time.monotonic() + args.duration
        while time.monotonic() < t_end:
            got = src.poll()
            if got:
                last = got[-1]
            time.sleep(0.002)
    finally:
        src.close()
    st = src.stats()
    st["outputs"] = list(src.outputs)
    st["last"] = None if last is None else list(last.value)
    if args.json:
        print(json_dumps(st, indent=1))
        return 0
    ms = lambda v: "-" if v is None else f"{v * 1e3:.2f} ms"  # noqa: E731
    print(f"{st['sensor']}: {st['samples']} samples in {args.duration:g} s ({st['frames']} frames; "
          f"{st['dropouts']} dropouts, {st['stale']} stale, {st['repeats']} repeats, {st['overruns']} overruns"
          + (f", {st['outliers']} outliers" if "outliers" in st else "") + ")")
    print(f"  latency mean {ms(st['latency_mean_s'])}, max {ms(st['latency_max_s'])}; age at poll mean "
          f"{ms(st['age_mean_s'])}, max {ms(st['age_max_s'])}")
    print(f"  interval mean {ms(st['interval_mean_s'])}, jitter (std) {ms(st['interval_std_s'])}")
    if last is not None:
        print("  last: " + ", ".join(f"{n} = {v * 1e3:.1f} mm" for n, v in zip(src.outputs, last.value)))
    if st["samples"] == 0:
        raise SoftLoopError(f"{st['sensor']}: no sample in {args.duration:g} s")
    return 0


def add_sensor_args(sub, pos_float) -> None:
    """The subparsers calibrate-camera and sensor-check (called by host.cli.build_parser)."""
    c = sub.add_parser("calibrate-camera", help="ChArUco board images -> camera intrinsics file (JSON)",
                       description="Find a ChArUco board (OpenCV's CharucoDetector) in each image, calibrate the "
                                   "camera (cv2.calibrateCamera: fx, fy, cx, cy and 5 distortion coefficients), print "
                                   "the RMS reprojection error and write the intrinsics file that --sensor "
                                   "camera:DEVICE,intrinsics=FILE reads (atomically: whole or not at all). Take "
                                   "10-20 sharp views of the flat board, tilted up to ~40 degrees, covering the "
                                   "image. --world-image adds the camera's pose in the robot's frame.")
    c.add_argument("images", nargs="+", type=Path, metavar="IMAGES",
                   help="board images (files, or folders of .png/.jpg/...)")
    c.add_argument("--board", required=True, type=board_size, metavar="COLSxROWS",
                   help="squares across and down, e.g. 7x5")
    c.add_argument("--square", required=True, type=pos_float, metavar="MM", help="side of a chessboard square, mm")
    c.add_argument("--marker", required=True, type=pos_float, metavar="MM",
                   help="side of an ArUco marker, mm (smaller than --square)")
    c.add_argument("--dict", default="DICT_4X4_50", metavar="NAME",
                   help="the markers' cv2.aruco dictionary (default DICT_4X4_50)")
    c.add_argument("--legacy", action="store_true",
                   help="a board made by OpenCV before 4.6 (its pattern differs with an even number of rows)")
    c.add_argument("--out", required=True, type=Path, metavar="FILE", help="intrinsics file to write (.json)")
    c.add_argument("--world-image", type=Path, default=None, metavar="IMG",
                   help="an image of the board at a known place in the robot's frame (--world-axes, "
                        "--world-origin): the file gets the camera's pose in the robot's world frame, and the "
                        "camera sensor then reports the tip in it")
    c.add_argument("--world-axes", default="x,-y,-z", metavar="AX,AY,AZ",
                   help="with --world-image: the robot-frame directions of the board's x (along its columns), y "
                        "(down its rows) and z (into the board); default x,-y,-z: flat, face up, its top edge "
                        "toward the robot's +y; x,y,z: face down (a camera looking up); one that starts with a minus "
                        "needs the = form: --world-axes=-x,y,-z")
    c.add_argument("--world-origin", default=None, metavar="X,Y,Z",
                   help="with --world-image: where the board's top-left corner is in the robot's frame, mm "
                        "(default 0,0,0)")
    c.add_argument("--json", action="store_true", help="print a JSON summary")
    c.set_defaults(fn=cmd_calibrate_camera)

    s = sub.add_parser("sensor-check", help="read a --sensor (mocap or camera) for a few seconds and print its "
                                            "samples, dropouts, latency and jitter",
                       description="Open SPEC (mocap:TYPE:HOST:BODY[,k=v], camera:DEVICE_OR_FILE,intrinsics=FILE"
                                   "[,k=v], wire:PATH), poll it for --duration seconds and print the counts "
                                   "(samples, dropouts, stale, repeats), the latency (capture to result), the "
                                   "age at poll, the interval's mean and jitter and the last value in the "
                                   "robot's outputs. Exits 1 on a sensor error or when no sample came.")
    s.add_argument("spec", metavar="SPEC", help="the sensor, as softloop run --sensor takes it")
    s.add_argument("--robot", default=None, help="robot name or TOML: its outputs and [aruco] marker "
                                                 "(default: none, x, y, z)")
    s.add_argument("--duration", type=pos_float, default=3.0, metavar="S", help="seconds to read (default 3)")
    s.add_argument("--json", action="store_true", help="print the statistics as JSON")
    s.set_defaults(fn=cmd_sensor_check)
