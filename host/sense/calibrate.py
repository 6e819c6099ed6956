"""Camera calibration from ChArUco board images, and the intrinsics file the camera sensor reads.

:func:`calibrate_charuco` finds the board in each image (``cv2.aruco.CharucoDetector``: the ArUco
markers, then the chessboard corners between them, interpolated and refined to sub-pixel), keeps
the views with at least ``min_corners`` corners, matches them to the board's 3-D corners
(``CharucoBoard.matchImagePoints``) and runs ``cv2.calibrateCameraExtended`` (the pinhole model
with OpenCV's 5 distortion coefficients k1, k2, p1, p2, k3). Its RMS reprojection error says how
well the model fits the corners (well under a pixel for a sharp, flat board), and the standard
deviations of fx, fy, cx, cy (from the residuals) how well the views determine them.

Board: ``COLS x ROWS`` squares of ``square`` side with markers of ``marker`` side from a
``cv2.aruco`` dictionary (print one with ``cv2.aruco.CharucoBoard.generateImage``; boards printed
by OpenCV before 4.6 with an even number of rows need ``legacy=True``).

Intrinsics file (JSON, written whole or not at all, :func:`host.fileio.atomic_write_text`)::

    {"format": "softloop-camera-intrinsics", "version": 1,
     "image_size": [W, H], "camera_matrix": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
     "dist_coeffs": [k1, k2, p1, p2, k3], "rms_reprojection_px": 0.21,
     "camera_pose": {"R": [[...]], "t": [...]} or null,      world -> camera, x_cam = R x + t
     "board": {...}, "images_used": [...], "corners": N}

``camera_pose`` (optional) is the robot's world frame seen from the camera; without it the camera
sensor reports the tip in the camera's frame. :func:`world_pose_from_board` gets it from one image
of the board at a known place (flat on the robot's table, face up, by default; see its docstring).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from host.fileio import atomic_write_text
from host.jsonout import dumps as json_dumps
from host.sense.measurement import SensorError

__all__ = ["CalibrationError", "Intrinsics", "CalibrationResult", "calibrate_charuco", "make_board",
           "board_pose", "board_axes", "world_pose_from_board", "write_intrinsics", "read_intrinsics", "FORMAT"]

FORMAT = "softloop-camera-intrinsics"


class CalibrationError(SensorError):
    """Calibration input that gives no calibration (no board found, too few views, unreadable image)
    or an intrinsics file that is not one."""


@dataclass(frozen=True)
class Intrinsics:
    K: np.ndarray                      # (3, 3)
    dist: np.ndarray                   # (n,)
    image_size: tuple[int, int]        # (W, H)
    camera_pose: tuple | None = None   # (R (3, 3), t (3,)) world -> camera
    rms_px: float | None = None
    path: str = ""


@dataclass
class CalibrationResult:
    K: np.ndarray
    dist: np.ndarray
    rms_px: float
    image_size: tuple[int, int]
    used: list[str]
    skipped: list[str]
    corners: int
    std_px: tuple = ()        # standard deviations of fx, fy, cx, cy (OpenCV's, from the residuals)
    board: dict = field(default_factory=dict)


def _dictionary(name: str):
    import cv2

    code = getattr(cv2.aruco, str(name), None)
    if not str(name).startswith("DICT_") or not isinstance(code, int):
        raise CalibrationError(f"unknown ArUco dictionary {name!r} (use a cv2.aruco name such as DICT_4X4_50)")
    return cv2.aruco.getPredefinedDictionary(code)


def make_board(cols: int, rows: int, square_m: float, marker_m: float, dictionary: str = "DICT_4X4_50",
               legacy: bool = False):
    """The ``cv2.aruco.CharucoBoard`` (COLS x ROWS squares), with the sizes checked."""
    import cv2

    if not (isinstance(cols, int) and isinstance(rows, int) and cols >= 2 and rows >= 2 and cols * rows >= 6):
        raise CalibrationError(f"--board must be COLSxROWS squares, each >= 2 (got {cols}x{rows})")
    if not (math.isfinite(square_m) and math.isfinite(marker_m) and 0 < marker_m < square_m):
        raise CalibrationError(f"the marker ({marker_m * 1e3:g} mm) must be smaller than the square "
                               f"({square_m * 1e3:g} mm), both > 0")
    d = _dictionary(dictionary)
    need = (cols * rows) // 2
    if need > d.bytesList.shape[0]:
        raise CalibrationError(f"a {cols}x{rows} board needs {need} markers; {dictionary} has "
                               f"{d.bytesList.shape[0]}: use a larger dictionary")
    board = cv2.aruco.CharucoBoard((cols, rows), float(square_m), float(marker_m), d)
    if legacy:
        board.setLegacyPattern(True)
    return board


def _detector(board):
    import cv2

    cp = cv2.aruco.CharucoParameters()
    cp.minMarkers = 2
    dp = cv2.aruco.DetectorParameters()
    dp.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.CharucoDetector(board, cp, dp)


def _grey(image, name: str) -> np.ndarray:
    import cv2

    if isinstance(image, (str, Path)):
        g = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
        if g is None:
            raise CalibrationError(f"cannot read image {image} (missing, or not an image OpenCV reads)")
        return g
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim not in (2, 3):
        raise CalibrationError(f"image {name}: expected uint8 grey or BGR (got {a.dtype} {a.shape})")
    return a if a.ndim == 2 else cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)


def _board_points(board, detector, g):
    ch_corners, ch_ids, _, _ = detector.detectBoard(g)
    if ch_ids is None or len(ch_ids) == 0:
        return None, None
    obj, img = board.matchImagePoints(ch_corners, ch_ids)
    return np.asarray(obj, np.float32).reshape(-1, 3), np.asarray(img, np.float32).reshape(-1, 2)


def calibrate_charuco(images, cols: int, rows: int, square_m: float, marker_m: float,
                      dictionary: str = "DICT_4X4_50", legacy: bool = False, min_corners: int = 6,
                      min_views: int = 3) -> CalibrationResult:
    """Intrinsics from ChArUco board images (paths or uint8 arrays, all the same size).

    Raises
    ------
    CalibrationError
        An unreadable image, images of different sizes, the board in none of them, or fewer than
        ``min_views`` views with ``min_corners`` corners.
    """
    import cv2

    board = make_board(cols, rows, square_m, marker_m, dictionary, legacy)
    det = _detector(board)
    images = list(images)
    if not images:
        raise CalibrationError("no images given")
    objs, imgs, used, skipped, size = [], [], [], [], None
    for k, im in enumerate(images):
        name = str(im) if isinstance(im, (str, Path)) else f"#{k}"
        g = _grey(im, name)
        s = (g.shape[1], g.shape[0])
        if size is None:
            size = s
        elif s != size:
            raise CalibrationError(f"image {name} is {s[0]}x{s[1]}, the first was {size[0]}x{size[1]}: "
                                   f"calibrate one camera mode at a time")
        o, i = _board_points(board, det, g)
        if o is None or len(o) < min_corners:
            skipped.append(name)
            continue
        objs.append(o)
        imgs.append(i)
        used.append(name)
    what = f"ChArUco board {cols}x{rows} ({dictionary}, {square_m * 1e3:g}/{marker_m * 1e3:g} mm)"
    if not used:
        raise CalibrationError(f"no {what} found in any of the {len(images)} images: check --board, --dict, "
                               f"--legacy and that the whole board is sharp and in view")
    if len(used) < min_views:
        raise CalibrationError(f"the {what} was found in {len(used)} of the {len(images)} images; at least "
                               f"{min_views} views (tilted differently) are needed")
    rms, K, dist, _, _, sd, _, _ = cv2.calibrateCameraExtended(objs, imgs, size, None, None)
    if not (math.isfinite(rms) and np.all(np.isfinite(K)) and np.all(np.isfinite(dist))):
        raise CalibrationError(f"the calibration diverged (RMS {rms}): more views, tilted differently")
    return CalibrationResult(K=np.asarray(K, float), dist=np.asarray(dist, float).ravel(), rms_px=float(rms),
                             image_size=size, used=used, skipped=skipped, corners=int(sum(len(o) for o in objs)),
                             std_px=tuple(float(v) for v in np.asarray(sd).ravel()[:4]),
                             board=dict(cols=cols, rows=rows, square_m=square_m, marker_m=marker_m,
                                        dictionary=dictionary, legacy=bool(legacy)))


def board_pose(image, K, dist, cols: int, rows: int, square_m: float, marker_m: float,
               dictionary: str = "DICT_4X4_50", legacy: bool = False, min_corners: int = 6):
    """The board's pose in one image: ``(R, t)``, board -> camera (``x_cam = R x_board + t``).

    The board's frame is OpenCV's: origin at its top-left outer corner, x along the columns, y
    down the rows, z into the board."""
    import cv2

    board = make_board(cols, rows, square_m, marker_m, dictionary, legacy)
    o, i = _board_points(board, _detector(board), _grey(image, "world image"))
    if o is None or len(o) < min_corners:
        raise CalibrationError(f"no ChArUco board {cols}x{rows} ({dictionary}) found in the world image "
                               f"{image if isinstance(image, (str, Path)) else ''}".rstrip())
    ok, rvec, tvec = cv2.solvePnP(o, i, np.asarray(K, float), np.asarray(dist, float))
    if not ok:  # pragma: no cover (an iterative PnP on >= 6 points returns a pose)
        raise CalibrationError("solvePnP found no pose for the board in the world image")
    return cv2.Rodrigues(rvec)[0], tvec.ravel()


#: robot world <- board: the board face up, its columns along the robot's +x, its top edge toward +y
R_WORLD_BOARD = np.diag([1.0, -1.0, -1.0])


def board_axes(text: str) -> np.ndarray:
    """``"x,-y,-z"`` -> the rotation robot world <- board: the robot-frame directions of the board's
    x (along its columns), y (down its rows) and z (into the board), each a signed axis name."""
    names = [a.strip().lower() for a in str(text).split(",")]
    cols = []
    for a in names:
        sign, ax = (-1.0, a[1:]) if a.startswith("-") else (1.0, a.lstrip("+"))
        if ax not in ("x", "y", "z"):
            break
        v = np.zeros(3)
        v["xyz".index(ax)] = sign
        cols.append(v)
    R = np.column_stack(cols) if len(cols) == 3 == len(names) else None
    if R is None or abs(np.linalg.det(R) - 1.0) > 1e-9:
        raise CalibrationError(f"board axes {text!r}: give the robot-frame directions of the board's x (columns), "
                               f"y (rows) and z (into the board), e.g. x,-y,-z (flat, face up) or x,y,z (face "
                               f"down): three different signed axes of a right-handed frame")
    return R


def world_pose_from_board(R_cb, t_cb, origin_m=(0.0, 0.0, 0.0), R_wb=R_WORLD_BOARD):
    """The camera pose (world -> camera) from the board's pose (board -> camera) in an image of the
    board at a known place: ``R_wb`` the board's axes in the robot's world frame (default
    :data:`R_WORLD_BOARD`: flat, face up, its columns along the robot's +x and its top edge toward
    the robot's +y, so its rows run toward -y and its z, into the board, is the robot's -z;
    :func:`board_axes` reads others), its top-left corner at ``origin_m`` in the robot's frame::

        p_world = R_wb p_board + origin
    """
    R_cb = np.asarray(R_cb, float)
    o = np.asarray(origin_m, float).ravel()
    R = R_cb @ np.asarray(R_wb, float).T
    t = np.asarray(t_cb, float).ravel() - R @ o
    return R, t


def write_intrinsics(path, K, dist, image_size, rms_px=None, camera_pose=None, **extra) -> Path:
    """The intrinsics file (see the module docstring), atomically."""
    K = np.asarray(K, float)
    doc = {"format": FORMAT, "version": 1, "image_size": [int(image_size[0]), int(image_size[1])],
           "camera_matrix": K.tolist(), "dist_coeffs": np.asarray(dist, float).ravel().tolist(),
           "rms_reprojection_px": None if rms_px is None else float(rms_px),
           "camera_pose": None if camera_pose is None else
           {"R": np.asarray(camera_pose[0], float).tolist(), "t": np.asarray(camera_pose[1], float).ravel().tolist()}}
    doc.update(extra)
    return atomic_write_text(path, json_dumps(doc, indent=1) + "\n")


def read_intrinsics(path) -> Intrinsics:
    """An intrinsics file (:func:`write_intrinsics`); :class:`CalibrationError` naming what is wrong."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"intrinsics file {path} not found (write one with softloop calibrate-camera)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CalibrationError(f"intrinsics file {path} is not readable JSON ({' '.join(str(e).split())})") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibrationError(f"{path} is not a softloop intrinsics file (format {FORMAT!r}, "
                               f"softloop calibrate-camera)")
    try:
        K = np.asarray(doc["camera_matrix"], float)
        dist = np.asarray(doc["dist_coeffs"], float).ravel()
        W, H = (int(v) for v in doc["image_size"])
        pose = doc.get("camera_pose")
        if pose is not None:
            pose = (np.asarray(pose["R"], float), np.asarray(pose["t"], float).ravel())
        rms = doc.get("rms_reprojection_px")
    except (KeyError, TypeError, ValueError) as e:
        raise CalibrationError(f"intrinsics file {path}: missing or malformed {e}") from None
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or dist.size not in (4, 5, 8, 12, 14) or W <= 0 or H <= 0:
        raise CalibrationError(f"intrinsics file {path}: camera_matrix must be 3x3, dist_coeffs 4/5/8/12/14 "
                               f"values, image_size positive")
    if pose is not None and (pose[0].shape != (3, 3) or pose[1].shape != (3,)):
        raise CalibrationError(f"intrinsics file {path}: camera_pose needs R (3x3) and t (3)")
    return Intrinsics(K=K, dist=dist, image_size=(W, H), camera_pose=pose,
                      rms_px=None if rms is None else float(rms), path=str(path))
