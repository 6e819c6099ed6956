"""A camera through OpenCV (``cv2.VideoCapture``: a device or a video file) with ArUco tip tracking.

``--sensor camera:DEVICE_OR_FILE[,k=v...]``: an integer is a device index (``camera:0``, V4L2 on
Linux), anything else a path or URL OpenCV opens (``camera:run.avi``). Each frame goes through
:class:`host.sense.aruco.ArucoTracker` with the calibration of the intrinsics file
(:mod:`host.sense.calibrate`, ``softloop calibrate-camera``); the tip is the marker's centre less
``standoff`` along the marker's normal, in the robot's world frame when the file has a
``camera_pose`` (else in the camera's frame: x right, y down, z forward), as the robot's outputs.

A reader thread grabs, detects and queues (see :mod:`host.sense.source`):

- a device: ``t_capture`` = the time the frame was grabbed less the option ``latency_ms`` (exposure
  and transfer, if known; default 0), ``t_receive`` = when the detection was done, so
  ``Sample.latency_s`` is grab (plus that latency) to result;
- a video file, played in real time from the open: ``t_capture`` = the open time plus the frame's
  time in the file (``CAP_PROP_POS_MSEC``), ``t_receive`` = when its detection was done; with
  ``realtime=0`` as fast as it decodes (``t_capture`` = when it was decoded).

A frame without the marker is a dropout; a detection whose reprojection error is above
``max_reproj_px`` (default 2) an outlier; neither is forwarded. A camera that gives no frame
(cannot be opened, or its first read fails) is refused at the open: ``SensorError: camera DEVICE
returned no frame``; a read that fails later (unplugged; the end of a video file) is raised by the
next poll, after the samples before it.

Options: ``intrinsics=PATH`` (required), ``marker_id=N``, ``size_mm=S``, ``dict=NAME`` (default:
the robot file's ``[aruco]``), ``standoff_mm=D`` (default 0), ``refinement=apriltag|subpix|...``,
``latency_ms``, ``realtime=0|1``, ``max_reproj_px``, ``width``/``height``/``fps`` (asked of a
device), and ``max_age_ms``, ``lost_s``, ``queue``.
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from host.sense.aruco import ArucoTracker, SensingError
from host.sense.calibrate import Intrinsics, read_intrinsics
from host.sense.measurement import MeasurementSource, SensorError, common_options, output_axes, take_float

__all__ = ["CameraSource"]


def _open_quietly(cv2, device):
    """``cv2.VideoCapture(device)`` without OpenCV's own warnings on stderr (a missing device is
    reported as one SensorError line instead)."""
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    old = log.getLogLevel() if log is not None else None
    if log is not None:
        log.setLogLevel(log.LOG_LEVEL_ERROR)
    try:
        return cv2.VideoCapture(device if isinstance(device, str) else int(device))
    finally:
        if log is not None:
            log.setLogLevel(old)


class CameraSource(MeasurementSource):
    """The tip from an ArUco marker seen by an OpenCV camera.

    Parameters
    ----------
    device : int or str
        A device index or a path / URL.
    intrinsics : Intrinsics
        The camera's calibration (:func:`host.sense.calibrate.read_intrinsics`); its image size must
        be the camera's.
    marker_size_m : float
    marker_id : int or None
    dictionary : str
    cfg : robot config or None
        Its ``robot.outputs`` pick the components (None: x, y, z).
    standoff_m : float
        The tip is this far behind the marker's face, along its normal.
    latency_s, realtime, max_reproj_px, refinement, width, height, fps
        See the module docstring.
    max_age_s, lost_after_s, queue_size
        See :class:`~host.sense.source.MeasurementSource`.
    """

    kind = "camera"

    def __init__(self, device, intrinsics: Intrinsics, marker_size_m: float, marker_id: int | None = None,
                 dictionary: str = "DICT_4X4_50", cfg=None, *, standoff_m: float = 0.0, latency_s: float = 0.0,
                 realtime: bool = True, max_reproj_px: float = 2.0, refinement: str = "apriltag",
                 width: int | None = None, height: int | None = None, fps: float | None = None,
                 max_age_s: float = 0.1, lost_after_s: float = 1.0, queue_size: int = 256):
        import cv2

        self.device = device
        label = f"camera {device}"
        outputs, self._axes = output_axes(cfg, label)
        super().__init__(label, len(self._axes), max_age_s=max_age_s, lost_after_s=lost_after_s,
                         queue_size=queue_size, outputs=outputs)
        self._outliers = 0
        try:
            self.tracker = ArucoTracker(intrinsics.K, intrinsics.dist, marker_size_m, dictionary=dictionary,
                                        marker_id=marker_id, camera_pose=intrinsics.camera_pose,
                                        refinement=refinement)
        except SensingError as e:
            raise SensorError(f"{label}: {e}") from None
        self.intrinsics = intrinsics
        self.standoff_m = float(standoff_m)
        self.latency_s = float(latency_s)
        self.max_reproj_px = float(max_reproj_px)
        self.is_file = not isinstance(device, int)
        self.realtime = bool(realtime)
        if self.is_file and "://" not in str(device) and not Path(device).is_file():
            raise SensorError(f"{label} returned no frame (no such file)")
        cap = _open_quietly(cv2, device)
        if not cap.isOpened():
            cap.release()
            raise SensorError(f"{label} returned no frame (OpenCV could not open it"
                              f"{'' if self.is_file else ': is it plugged in, and is the index right?'})")
        for prop, v in ((cv2.CAP_PROP_FRAME_WIDTH, width), (cv2.CAP_PROP_FRAME_HEIGHT, height),
                        (cv2.CAP_PROP_FPS, fps)):
            if v is not None:
                cap.set(prop, float(v))
        ok, frame = cap.read()
        t = time.monotonic()
        if not ok or frame is None:
            cap.release()
            raise SensorError(f"{label} returned no frame")
        W, H = intrinsics.image_size
        if (frame.shape[1], frame.shape[0]) != (W, H):
            cap.release()
            raise SensorError(f"{label} gives {frame.shape[1]}x{frame.shape[0]} frames; the intrinsics file "
                              f"{intrinsics.path} is for {W}x{H}: calibrate this camera mode (softloop "
                              f"calibrate-camera) or ask the camera for {W}x{H} (width=, height=)")
        self._cv2 = cv2
        self._cap = cap
        self._first = (frame, t, cap.get(cv2.CAP_PROP_POS_MSEC))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"softloop-camera-{device}")
        self._thread.start()

    @classmethod
    def from_spec(cls, rest: str, opts: dict, cfg=None) -> "CameraSource":
        what = f"--sensor camera:{rest}"
        if not rest:
            raise SensorError(f"{what}: expected camera:DEVICE_OR_FILE (a device index or a video file)")
        device = int(rest) if rest.strip().isdigit() else rest
        kw = common_options(opts, what)
        path = opts.pop("intrinsics", None)
        if not path:
            raise SensorError(f"{what}: give intrinsics=PATH (the camera's calibration: softloop calibrate-camera)")
        intr = read_intrinsics(path)
        a = getattr(cfg, "aruco", None)
        size = take_float(opts, "size_mm", a.size_m * 1e3 if a is not None else math.nan, what) / 1e3
        if not math.isfinite(size):
            raise SensorError(f"{what}: the robot file has no [aruco] marker: give size_mm= (and marker_id=)")
        mid = opts.pop("marker_id", None)
        try:
            mid = int(mid) if mid is not None else (a.marker_id if a is not None else None)
        except ValueError:
            raise SensorError(f"{what}: marker_id={mid!r} must be an integer") from None
        dictionary = opts.pop("dict", a.dictionary if a is not None else "DICT_4X4_50")
        standoff = take_float(opts, "standoff_mm", 0.0, what, low=-math.inf) / 1e3
        lat = take_float(opts, "latency_ms", 0.0, what, open_low=False) / 1e3
        reproj = take_float(opts, "max_reproj_px", 2.0, what)
        rt = opts.pop("realtime", "1")
        if rt not in ("0", "1"):
            raise SensorError(f"{what}: realtime={rt!r} must be 0 or 1")
        refinement = opts.pop("refinement", "apriltag")
        dev = {}
        for k in ("width", "height", "fps"):
            if k in opts:
                dev[k] = take_float(opts, k, 0.0, what)
        if opts:
            raise SensorError(f"{what}: unknown option(s) {', '.join(sorted(opts))} (see softloop run --help: "
                              f"intrinsics, marker_id, size_mm, dict, standoff_mm, latency_ms, realtime, ...)")
        return cls(device, intr, size, mid, dictionary, cfg, standoff_m=standoff, latency_s=lat,
                   realtime=rt == "1", max_reproj_px=reproj, refinement=refinement, **dev, **kw)

    # ------------------------------------------------------------------ reader thread

    def _run(self) -> None:
        cv2, cap = self._cv2, self._cap
        frame, t_grab, pos = self._first
        self._first = None
        seq, t0, last_pos = 0, None, None
        try:
            while not self._stop.is_set():
                if frame is None:
                    ok, frame = cap.read()
                    t_grab = time.monotonic()
                    if not ok or frame is None:
                        end = f" (end of the video after {seq} frames)" if self.is_file else ""
                        self._fail(SensorError(f"{self.name} returned no frame{end}"))
                        return
                    pos = cap.get(cv2.CAP_PROP_POS_MSEC)
                if self.is_file and self.realtime:
                    if t0 is None:
                        t0 = t_grab - pos / 1e3
                    t_cap = t0 + pos / 1e3
                    if self._stop.wait(max(0.0, t_cap - time.monotonic())):
                        return
                elif not self.is_file and pos and pos == last_pos:
                    frame = None            # the driver handed the same buffer again: not a new frame
                    continue
                else:
                    t_cap = t_grab - self.latency_s
                last_pos = pos
                det = self.tracker.detect(frame)
                t_res = time.monotonic()
                frame = None
                seq += 1
                if det is None:
                    self._dropout(seq, t_res)
                    continue
                if det.reprojection_error_px > self.max_reproj_px:
                    self._outlier()
                    continue
                p = det.position_world if det.position_world is not None else det.position_cam
                rot = det.rotation_world if det.rotation_world is not None else det.rotation_cam
                tip = np.asarray(p) - self.standoff_m * np.asarray(rot)[:, 2]
                self._offer(seq, t_cap, t_res, tuple(tip[a] for a in self._axes))
        except Exception as e:  # an OpenCV error mid-stream
            self._fail(SensorError(f"{self.name}: {' '.join(str(e).split())}"))

    def _lost_message(self, silent_s: float) -> str:
        m = "any marker" if self.tracker.marker_id is None else f"marker {self.tracker.marker_id}"
        return (f"{self.name}: {m} ({self.tracker.dictionary}) not seen for {silent_s:.1f} s "
                f"({self._frames} frames, {self._n['dropouts']} without it): is it in view and lit?")

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        if not self._thread.is_alive():
            self._cap.release()
        super().close()
