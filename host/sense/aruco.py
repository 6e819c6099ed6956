"""ArUco marker detection and pose: the tip tracker of the Neural-ODE paper (seeds/002, III).

Independent of the simulator: it takes any ``uint8`` frame (a real camera's or
:class:`host.hil_sim.camera.Camera`'s) with the camera's intrinsics.

Marker frame (OpenCV's convention): origin at the centre of the marker's face, x to the right
of the marker image, y up, z out of the face toward the camera. The corner model, in OpenCV's
detection order (top-left, top-right, bottom-right, bottom-left of the marker image), is::

    (-s/2, s/2, 0), (s/2, s/2, 0), (s/2, -s/2, 0), (-s/2, -s/2, 0)      s = marker_size_m

and the pose is ``cv2.solvePnP(..., flags=cv2.SOLVEPNP_IPPE_SQUARE)`` on it (the planar-square
solver; of its two candidate poses it keeps the one with the smaller reprojection error). With
``camera_pose = (R, t)`` (world -> camera, ``x_cam = R x_world + t``) the detection carries the
marker's world position and orientation too.

Detection uses ``cv2.aruco.ArucoDetector`` with a lower minimum marker perimeter than OpenCV's
default (markers of ~20 px still count) and a corner refinement (``refinement``):

- ``"apriltag"`` (default): AprilTag's edge fit (``CORNER_REFINE_APRILTAG``), the most accurate
  here. AprilTag puts pixel centres at (0.5, 0.5) where OpenCV puts them at (0, 0)
  (AprilRobotics/apriltag issue 121); the tracker subtracts 0.5 px from its corners so that they
  are in OpenCV's convention, the one K is in.
- ``"subpix"``: ``cornerSubPix`` on the corners (``CORNER_REFINE_SUBPIX``); unbiased on average
  but noisier on small markers, whose 1-cell black border lets the inner bits into its window.
- ``"contour"``, ``"none"``: OpenCV's other choices.

Measured on simulated 480x480 frames (40 deg field of view) of a 20 mm marker 0.2-0.3 m away,
27 poses over a 10 cm cube, tilted up to 30 deg (tests/test_aruco.py): ``"apriltag"`` corner
error 0.25 px RMS, world position error 0.24 mm mean, 1.2 mm max; ``"subpix"`` 0.42 px,
1.1 mm mean, 3.0 mm max. The error is mostly along the line of sight (the marker's apparent
size).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from host.errors import SoftLoopError

__all__ = ["ArucoDetection", "ArucoTracker", "SensingError"]


class SensingError(SoftLoopError, ValueError):
    """A sensing input (image, camera model, marker) is not what the sensor needs."""


@dataclass(frozen=True)
class ArucoDetection:
    """One detected marker.

    Attributes
    ----------
    id : int
    corners : ndarray, shape (4, 2)
        Sub-pixel (u, v) of the corners, OpenCV's order (TL, TR, BR, BL of the marker image).
    position_cam : ndarray, shape (3,)
        Marker centre in the camera frame (x right, y down, z forward), m.
    rotation_cam : ndarray, shape (3, 3)
        Marker axes in the camera frame (columns: marker x, y, z).
    reprojection_error_px : float
        RMS distance between the detected corners and the pose's reprojected corner model.
    position_world : ndarray, shape (3,), or None
        Marker centre in the world frame (None without ``camera_pose``).
    rotation_world : ndarray, shape (3, 3), or None
    """

    id: int
    corners: np.ndarray
    position_cam: np.ndarray
    rotation_cam: np.ndarray
    reprojection_error_px: float
    position_world: np.ndarray | None = None
    rotation_world: np.ndarray | None = None


def _matrix(name: str, value, shape) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SensingError(f"ArucoTracker: {name} must be a numeric array of shape {shape}")
    if a.shape != shape:
        raise SensingError(f"ArucoTracker: {name} must have shape {shape} (got {a.shape})")
    if not np.all(np.isfinite(a)):
        raise SensingError(f"ArucoTracker: {name} must be finite")
    return a


class ArucoTracker:
    """Detects one ArUco marker in camera frames and estimates its pose.

    Parameters
    ----------
    K : array_like, shape (3, 3)
        Camera matrix (pixels): ``[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``.
    dist : array_like or None
        Distortion coefficients in OpenCV's order (4, 5, 8, 12 or 14 values); None: none.
    marker_size_m : float
        Side of the marker's black square, m.
    dictionary : str
        A ``cv2.aruco`` predefined dictionary name.
    marker_id : int or None
        The marker to track; None: the largest marker seen.
    camera_pose : (R (3, 3), t (3,)) or None
        World -> camera transform, ``x_cam = R @ x_world + t``.
    refinement : {"apriltag", "subpix", "contour", "none"}
        Corner refinement (see the module docstring).

    Raises
    ------
    SensingError
        A malformed K, dist, camera pose, size or dictionary.
    """

    def __init__(self, K, dist, marker_size_m: float, dictionary: str = "DICT_4X4_50",
                 marker_id: int | None = None, camera_pose=None, refinement: str = "apriltag"):
        import cv2

        self._cv2 = cv2
        self.K = _matrix("K", K, (3, 3))
        if not (self.K[0, 0] > 0 and self.K[1, 1] > 0 and self.K[2, 2] == 1.0
                and self.K[1, 0] == 0 and self.K[2, 0] == 0 and self.K[2, 1] == 0):
            raise SensingError(f"ArucoTracker: K must be a camera matrix [[fx, s, cx], "
                               f"[0, fy, cy], [0, 0, 1]] with fx, fy > 0 (got {self.K.tolist()})")
        if dist is None:
            self.dist = np.zeros(5)
        else:
            d = np.asarray(dist, dtype=float).ravel()
            if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
                raise SensingError(f"ArucoTracker: dist must be 4, 5, 8, 12 or 14 finite "
                                   f"coefficients (got {d.size})")
            self.dist = d
        try:
            size = float(marker_size_m)
        except (TypeError, ValueError):
            size = float("nan")
        if not (np.isfinite(size) and size > 0):
            raise SensingError(f"ArucoTracker: marker_size_m must be a positive length, m "
                               f"(got {marker_size_m!r})")
        self.marker_size_m = size
        code = getattr(cv2.aruco, str(dictionary), None)
        if not isinstance(code, int) or not str(dictionary).startswith("DICT_"):
            raise SensingError(f"ArucoTracker: unknown dictionary {dictionary!r} (use a "
                               f"cv2.aruco predefined name such as 'DICT_4X4_50')")
        self.dictionary = str(dictionary)
        if marker_id is not None and (isinstance(marker_id, bool) or int(marker_id) != marker_id
                                      or marker_id < 0):
            raise SensingError(f"ArucoTracker: marker_id must be a non-negative integer or "
                               f"None (got {marker_id!r})")
        self.marker_id = None if marker_id is None else int(marker_id)
        if camera_pose is None:
            self._Rcw = self._tcw = None
        else:
            try:
                R, t = camera_pose
            except (TypeError, ValueError):
                raise SensingError("ArucoTracker: camera_pose must be a pair (R (3, 3), t (3,))")
            R = _matrix("camera_pose R", R, (3, 3))
            t = _matrix("camera_pose t", np.ravel(t), (3,))
            if np.abs(R @ R.T - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0:
                raise SensingError("ArucoTracker: camera_pose R must be a rotation matrix "
                                   "(orthonormal, det +1)")
            self._Rcw, self._tcw = R, t
        h = 0.5 * size
        self._model = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        methods = {"apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
                   "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
                   "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
                   "none": cv2.aruco.CORNER_REFINE_NONE}
        if refinement not in methods:
            raise SensingError(f"ArucoTracker: refinement must be one of {sorted(methods)} "
                               f"(got {refinement!r})")
        self.refinement = refinement
        # AprilTag's pixel centres are at (0.5, 0.5), OpenCV's at (0, 0)
        self._corner_shift = -0.5 if refinement == "apriltag" else 0.0
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = methods[refinement]
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.01
        params.minMarkerPerimeterRate = 0.01
        self._detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(code),
                                                 params)

    # ------------------------------------------------------------------ detection

    def _grey(self, image) -> np.ndarray:
        if not isinstance(image, np.ndarray):
            raise SensingError(f"ArucoTracker.detect: image must be a numpy array "
                               f"(got {type(image).__name__})")
        if image.dtype != np.uint8:
            raise SensingError(f"ArucoTracker.detect: image must be uint8 (got {image.dtype}); "
                               f"convert it, e.g. to 8-bit grey")
        if image.ndim == 3 and image.shape[2] == 1:
            image = image[:, :, 0]
        if image.ndim == 2:
            g = image
        elif image.ndim == 3 and image.shape[2] == 3:
            g = self._cv2.cvtColor(image, self._cv2.COLOR_BGR2GRAY)
        else:
            raise SensingError(f"ArucoTracker.detect: image must have shape (H, W) grey or "
                               f"(H, W, 3) BGR (got {image.shape})")
        if g.shape[0] < 8 or g.shape[1] < 8:
            raise SensingError(f"ArucoTracker.detect: image {g.shape} is too small")
        return np.ascontiguousarray(g)

    def detect_all(self, image) -> list[ArucoDetection]:
        """All markers of the dictionary in the frame (each with its pose), largest first."""
        g = self._grey(image)
        corners, ids, _ = self._detector.detectMarkers(g)
        if ids is None or len(ids) == 0:
            return []
        out = [self._pose(int(i), np.asarray(c, dtype=float).reshape(4, 2) + self._corner_shift)
               for c, i in zip(corners, ids.ravel())]
        out.sort(key=lambda d: -_perimeter(d.corners))
        return out

    def detect(self, image) -> ArucoDetection | None:
        """The tracked marker in ``image`` (``uint8``, (H, W) grey or (H, W, 3) BGR).

        Returns
        -------
        ArucoDetection or None
            None when the marker (``marker_id``, or any marker when that is None) is not seen.

        Raises
        ------
        SensingError
            The image is not a uint8 array of shape (H, W), (H, W, 1) or (H, W, 3).
        """
        g = self._grey(image)
        corners, ids, _ = self._detector.detectMarkers(g)
        if ids is None or len(ids) == 0:
            return None
        ids = ids.ravel()
        shift = self._corner_shift
        cand = [(np.asarray(c, dtype=float).reshape(4, 2) + shift, int(i))
                for c, i in zip(corners, ids)
                if self.marker_id is None or int(i) == self.marker_id]
        if not cand:
            return None
        c, i = max(cand, key=lambda ci: _perimeter(ci[0]))
        return self._pose(i, c)

    def _pose(self, marker_id: int, corners: np.ndarray) -> ArucoDetection:
        cv2 = self._cv2
        ok, rvec, tvec = cv2.solvePnP(self._model, corners, self.K, self.dist,
                                      flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not ok:  # pragma: no cover (IPPE_SQUARE always returns a pose for 4 points)
            raise SensingError("ArucoTracker: solvePnP found no pose for the marker corners")
        R, _ = cv2.Rodrigues(rvec)
        t = tvec.ravel()
        proj, _ = cv2.projectPoints(self._model, rvec, tvec, self.K, self.dist)
        err = float(np.sqrt(np.mean(np.sum((proj.reshape(4, 2) - corners) ** 2, axis=1))))
        pw = Rw = None
        if self._Rcw is not None:
            pw = self._Rcw.T @ (t - self._tcw)
            Rw = self._Rcw.T @ R
        return ArucoDetection(id=marker_id, corners=corners, position_cam=t, rotation_cam=R,
                              reprojection_error_px=err, position_world=pw, rotation_world=Rw)


def _perimeter(c: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)))
