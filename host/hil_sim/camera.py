"""A simulated fixed camera (PyBullet's CPU tiny renderer) and an ArUco marker body.

Camera
------
:class:`Camera` renders the PyBullet scene of a client with ``p.getCameraImage(...,
renderer=p.ER_TINY_RENDERER)``: a software rasteriser, no GL context, so it runs in a
``p.DIRECT`` client on any machine. Frames are ``uint8``, ``(H, W)`` grey (ITU-R BT.601 luma,
rounded) or ``(H, W, 3)`` RGB, with optional Gaussian pixel noise drawn from the camera's own
``numpy.random.Generator`` (the same seed gives the same frames).

Background: the tiny renderer clears its colour buffer to its own colour (white in PyBullet
3.2.7) and its depth buffer to 1.0 (the far plane). Every pixel whose depth is still 1.0 after
rendering was hit by nothing, and is painted ``cfg.background_rgb`` exactly: the "controlled
plain background" of the visuo-dynamic paper (seeds/001), whatever PyBullet's clear colour. The
depth buffer comes with every call, so this costs no extra rendering (the segmentation mask is
switched off with ``ER_NO_SEGMENTATION_MASK``). A scene object beyond ``far_m`` is background.

Camera model (OpenCV convention, what :meth:`Camera.project` uses and what ``render`` draws)::

    x_cam = R @ x_world + t          camera axes: x right, y down, z forward (the view direction)
    [u, v, 1]^T ~ K @ x_cam          K = [[f, 0, cx], [0, f, cy], [0, 0, 1]]
    f = (H / 2) / tan(fov_deg / 2)   (vertical field of view, square pixels)
    cx = W / 2,  cy = H / 2 - 1      (pixel centres at integer coordinates)
    with supersample s:  cx = W / 2 - (s - 1) / (2 s),  cy = H / 2 - (s + 1) / (2 s)

The principal point is where the tiny renderer samples: it rasterises at integer screen
coordinates ``x_s = (ndc_x + 1) W / 2`` and flips the rows, ``row = H - 1 - (ndc_y + 1) H / 2``,
which gives the ``cx``, ``cy`` above (measured to 0.05 px with a sphere, and tested). There is
no lens distortion (:meth:`Camera.distortion` is zeros).

Speed: the view and projection matrices are computed once; each frame makes one
``getCameraImage`` call with shadows off, a fixed light direction and no segmentation mask, and
numpy does the grey conversion, background and noise. Measured with PyBullet 3.2.7 on one core
(``taskset -c 0``), a 20-link box chain, :func:`camera_fps`: 128x128 grey about 1800 frames per
second (the bare ``getCameraImage`` call 2600; the segmentation flag makes no measurable
difference), with noise 1300, RGB 1300, 480x480 grey about 100. ``supersample=2`` at 128x128
drops to about 170: the tiny renderer's cost grows faster than its pixel count.

ArUco marker
------------
:class:`ArucoMarkerBody` is a visual-only body (mass 0, no collision shape): a thin square
plate whose front face carries an ArUco marker (``cv2.aruco.generateImageMarker``) with a white
quiet zone around it, as a printed marker has. PyBullet's own ``GEOM_BOX`` is no use for a
texture: its faces do not map the texture's full extent (in PyBullet 3.2.7 each face of a
small box shows only a patch of it, a single colour of a four-colour test texture), so the plate
is a small OBJ box, written once to the cache, whose front face (local +z) maps the whole
texture upright (image top row at +y, left column at -x) and whose other faces map a
quiet-zone (white) texel. tests/test_aruco.py checks the corner order against the projection of
the marker's true corners, spun about its normal by 0/90/180/270 degrees.

Marker frame (the body frame), as OpenCV's ArUco pose convention: origin at the centre of the
marker's front face, x to the right of the marker image, y up the marker image, z out of the
front face (toward a camera that sees the marker). The plate extends from z = -thickness to
z = 0. The corners in OpenCV's order (top-left, top-right, bottom-right, bottom-left of the
marker image) sit at ``(-s/2, s/2, 0), (s/2, s/2, 0), (s/2, -s/2, 0), (-s/2, -s/2, 0)``, with
``s = size_m`` the side of the black square (OpenCV's ``markerLength``).

Files (the marker PNG, the plate OBJ) are written atomically (temporary file, then
``os.replace``) to ``$SOFTLOOP_CACHE/aruco``, else ``~/.cache/softloop/aruco``, else a folder
in the system temporary directory when the home cache cannot be written.
"""

from __future__ import annotations

import hashlib
import math
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pybullet as p

__all__ = ["CameraConfig", "Camera", "ArucoMarkerBody", "camera_fps", "marker_pose_on_frame"]

# ITU-R BT.601 luma weights, in thousandths (0.299, 0.587, 0.114)
_W601 = np.array([299, 587, 114], dtype=np.uint32)


def _vec3(name: str, value) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in value)
    except TypeError:
        raise ValueError(f"CameraConfig.{name} must be a sequence of 3 numbers (got {value!r})")
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise ValueError(f"CameraConfig.{name} must be 3 finite numbers (got {value!r})")
    return v


@dataclass(frozen=True)
class CameraConfig:
    """A fixed pinhole camera.

    Parameters
    ----------
    width, height : int
        Image size, pixels.
    fov_deg : float
        Vertical field of view, degrees, in (0, 180).
    eye, target, up : 3 floats
        Camera position, a point it looks at, and the world direction that appears up in the
        image (metres, world frame). ``up`` must not be parallel to ``target - eye``.
    near_m, far_m : float
        Clipping distances, 0 < near < far. Nothing is drawn outside them.
    grey : bool
        True: 8-bit single-channel frames (BT.601 luma); False: 8-bit RGB.
    noise_std : float
        Standard deviation of Gaussian per-pixel noise, grey levels (0: none).
    rate_hz : float
        Frame rate; the caller samples ``render()`` every ``period_s`` of simulated time.
    background_rgb : 3 floats in [0, 1]
        Colour of every pixel that sees nothing.
    light_direction : 3 floats or None
        Direction toward the light (world frame); None: from the target toward the eye (light
        at the camera, no face seen by the camera is unlit).
    supersample : int
        Anti-aliasing: render ``supersample`` times larger in each direction and average each
        ``supersample x supersample`` block (a real sensor integrates over its pixel; the tiny
        renderer samples one point per pixel, so edges are stair-stepped at 1, and an edge along
        the pixel grid is placed only to +-0.5 px). Slower (about 10x at 2, 128x128); it helps
        where a marker's edges run along the pixel rows (ArUco position error 3.9 -> 1.4 mm
        max, tests/test_aruco.py), not on average.
    """

    width: int = 128
    height: int = 128
    fov_deg: float = 45.0
    eye: tuple[float, float, float] = (0.0, -0.8, -0.25)
    target: tuple[float, float, float] = (0.0, 0.0, -0.25)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    near_m: float = 0.01
    far_m: float = 5.0
    grey: bool = True
    noise_std: float = 0.0
    rate_hz: float = 30.0
    background_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    light_direction: tuple[float, float, float] | None = None
    supersample: int = 1

    def __post_init__(self):
        s = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731 (frozen)
        for name in ("width", "height", "supersample"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"CameraConfig.{name} must be a positive integer "
                                 f"(got {v!r})")
            s(name, int(v))
        for name in ("fov_deg", "near_m", "far_m", "noise_std", "rate_hz"):
            v = getattr(self, name)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise ValueError(f"CameraConfig.{name} must be a number (got {v!r})")
            if not math.isfinite(v):
                raise ValueError(f"CameraConfig.{name} must be finite (got {v!r})")
            s(name, v)
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError(f"CameraConfig.fov_deg must be in (0, 180) degrees "
                             f"(got {self.fov_deg:g})")
        if not self.near_m > 0.0:
            raise ValueError(f"CameraConfig.near_m must be > 0 (got {self.near_m:g})")
        if not self.near_m < self.far_m:
            raise ValueError(f"CameraConfig.far_m must be greater than near_m = "
                             f"{self.near_m:g} (got {self.far_m:g})")
        if self.noise_std < 0.0:
            raise ValueError(f"CameraConfig.noise_std must be >= 0 grey levels "
                             f"(got {self.noise_std:g})")
        if not self.rate_hz > 0.0:
            raise ValueError(f"CameraConfig.rate_hz must be > 0 (got {self.rate_hz:g})")
        for name in ("eye", "target", "up"):
            s(name, _vec3(name, getattr(self, name)))
        bg = _vec3("background_rgb", self.background_rgb)
        if not all(0.0 <= c <= 1.0 for c in bg):
            raise ValueError(f"CameraConfig.background_rgb must be 3 values in [0, 1] "
                             f"(got {self.background_rgb!r})")
        s("background_rgb", bg)
        s("grey", bool(self.grey))
        view = np.subtract(self.target, self.eye)
        dist = float(np.linalg.norm(view))
        if dist == 0.0:
            raise ValueError(f"CameraConfig.target must differ from eye (both {self.eye})")
        up = np.asarray(self.up)
        nu = float(np.linalg.norm(up))
        if nu == 0.0 or np.linalg.norm(np.cross(view / dist, up / nu)) < 1e-6:
            raise ValueError(f"CameraConfig.up = {self.up} is zero or parallel to the view "
                             f"direction target - eye = {tuple(view.tolist())}: give an up "
                             f"direction across the view")
        if self.light_direction is not None:
            ld = _vec3("light_direction", self.light_direction)
            if not any(ld):
                raise ValueError("CameraConfig.light_direction must be non-zero (or None)")
            s("light_direction", ld)

    @property
    def period_s(self) -> float:
        """Time between frames, s (``1 / rate_hz``)."""
        return 1.0 / self.rate_hz


class Camera:
    """A fixed camera rendering a PyBullet client with the CPU tiny renderer.

    Parameters
    ----------
    client_id : int
        The PyBullet client (e.g. ``ChainSim.client_id``). The camera does not own it.
    cfg : CameraConfig, optional
        Default ``CameraConfig()``.
    seed : int
        Seed of the pixel noise.
    """

    def __init__(self, client_id: int, cfg: CameraConfig | None = None, seed: int = 0):
        if cfg is None:
            cfg = CameraConfig()
        if not isinstance(cfg, CameraConfig):
            raise TypeError(f"Camera: cfg must be a CameraConfig (got {type(cfg).__name__})")
        if not p.isConnected(physicsClientId=client_id):
            raise ValueError(f"Camera: PyBullet client {client_id} is not connected")
        self.client_id = int(client_id)
        self.cfg = cfg
        self._rng = np.random.default_rng(seed)
        W, H, ss = cfg.width, cfg.height, cfg.supersample
        self._view = p.computeViewMatrix(cfg.eye, cfg.target, cfg.up,
                                         physicsClientId=client_id)
        self._proj = p.computeProjectionMatrixFOV(cfg.fov_deg, W / H, cfg.near_m, cfg.far_m,
                                                  physicsClientId=client_id)
        eye = np.asarray(cfg.eye)
        fwd = np.asarray(cfg.target) - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, cfg.up)
        right /= np.linalg.norm(right)
        up_img = np.cross(right, fwd)
        self._R = np.stack([right, -up_img, fwd])            # (3, 3) world -> camera rows
        self._t = -self._R @ eye                              # (3,)
        # tiny renderer at ss x the size: samples at u_s = f_s x/z + ss W/2,
        # v_s = f_s y/z + ss H/2 - 1; block j averages u_s = ss j .. ss j + ss - 1
        f = 0.5 * H / math.tan(math.radians(cfg.fov_deg) / 2)
        cx = 0.5 * W - (ss - 1) / (2.0 * ss)
        cy = 0.5 * H - (ss + 1) / (2.0 * ss)
        self._K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        light = cfg.light_direction if cfg.light_direction is not None else tuple(-fwd)
        self._kwargs = dict(
            width=W * ss, height=H * ss, viewMatrix=self._view, projectionMatrix=self._proj,
            shadow=0, lightDirection=list(light),
            flags=p.ER_NO_SEGMENTATION_MASK, renderer=p.ER_TINY_RENDERER,
            physicsClientId=client_id)
        bg = np.asarray(cfg.background_rgb) * 255.0
        self._bg_rgb = np.rint(bg).astype(np.uint8)                           # (3,)
        self._bg_grey = np.uint8((int(self._bg_rgb @ _W601) + 500) // 1000)  # as render()

    # ------------------------------------------------------------------ rendering

    def render(self) -> np.ndarray:
        """Render one frame.

        Returns
        -------
        ndarray of uint8, shape (H, W) if ``cfg.grey`` else (H, W, 3) RGB
        """
        cfg = self.cfg
        H, W, ss = cfg.height, cfg.width, cfg.supersample
        _, _, rgba, depth, _ = p.getCameraImage(**self._kwargs)
        rgba = np.asarray(rgba, dtype=np.uint8).reshape(H * ss, W * ss, 4)
        empty = np.asarray(depth).reshape(H * ss, W * ss) >= 1.0             # (sH, sW) bool
        if ss == 1 and cfg.grey:
            # BT.601 luma rounded half up: (299 R + 587 G + 114 B + 500) // 1000
            img = ((rgba[:, :, :3] @ _W601 + 500) // 1000).astype(np.uint8)
            img[empty] = self._bg_grey
        elif ss == 1:
            img = np.ascontiguousarray(rgba[:, :, :3])
            img[empty] = self._bg_rgb
        else:
            rgb = np.array(rgba[:, :, :3])                                   # (sH, sW, 3)
            rgb[empty] = self._bg_rgb
            mean = rgb.reshape(H, ss, W, ss, 3).mean(axis=(1, 3))           # (H, W, 3)
            if cfg.grey:
                mean = mean @ (_W601 / 1000.0)                               # (H, W)
            img = np.rint(mean).astype(np.uint8)
        if cfg.noise_std > 0.0:
            noise = self._rng.standard_normal(img.shape, dtype=np.float32)
            noise *= cfg.noise_std
            noise += img
            np.rint(noise, out=noise)
            np.clip(noise, 0.0, 255.0, out=noise)
            img = noise.astype(np.uint8)
        return img

    # ------------------------------------------------------------------ camera model

    def intrinsics(self) -> np.ndarray:
        """Camera matrix K, shape (3, 3) (OpenCV convention, pixels)."""
        return self._K.copy()

    def extrinsics(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t), shapes (3, 3), (3,): ``x_cam = R @ x_world + t`` (x right, y down, z forward)."""
        return self._R.copy(), self._t.copy()

    def distortion(self) -> np.ndarray:
        """Lens distortion coefficients (k1, k2, p1, p2, k3): zeros, shape (5,)."""
        return np.zeros(5)

    def project(self, points_world) -> np.ndarray:
        """Pixel coordinates (u, v) of world points, as :meth:`render` draws them.

        Parameters
        ----------
        points_world : array_like, shape (N, 3) or (3,)

        Returns
        -------
        ndarray, shape (N, 2)
            (u, v) = (column, row), pixel centres at integers; NaN for a point at or behind the
            camera plane.
        """
        pts = np.atleast_2d(np.asarray(points_world, dtype=float))
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"project(): points_world must have shape (N, 3) "
                             f"(got {np.shape(points_world)})")
        pc = pts @ self._R.T + self._t                                       # (N, 3)
        uvw = pc @ self._K.T
        z = uvw[:, 2:3]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.where(z > 0, uvw[:, :2] / np.where(z > 0, z, 1.0), np.nan)
        return uv


def camera_fps(camera: Camera, n_frames: int = 200) -> float:
    """Wall-clock frames per second of ``camera.render()`` (a benchmark, not for assertions)."""
    if n_frames < 1:
        raise ValueError(f"camera_fps: n_frames must be >= 1 (got {n_frames})")
    camera.render()                                                          # warm-up
    t0 = time.perf_counter()
    for _ in range(n_frames):
        camera.render()
    return n_frames / (time.perf_counter() - t0)


# ---------------------------------------------------------------------- ArUco marker body

def _cache_dir() -> Path:
    env = os.environ.get("SOFTLOOP_CACHE")
    candidates = ([Path(env) / "aruco"] if env else []) + [
        Path.home() / ".cache" / "softloop" / "aruco",
        Path(tempfile.gettempdir()) / f"softloop-{os.getuid() if hasattr(os, 'getuid') else 0}"
        / "aruco"]
    for d in candidates:
        try:
            d.mkdir(parents=True, exist_ok=True)
            if os.access(d, os.W_OK):
                return d
        except OSError:
            continue
    raise OSError(f"ArucoMarkerBody: no writable cache folder among {candidates}; set "
                  f"SOFTLOOP_CACHE to a writable folder")


def _write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` unless it already holds exactly that (temp file + replace)."""
    if path.exists() and path.read_bytes() == data:
        return
    from host.fileio import atomic_write_bytes

    atomic_write_bytes(path, data)


def _plate_obj(u_white: float, v_white: float) -> str:
    """Unit plate x, y in [-1/2, 1/2], z in [-1, 0]; front face z = 0 maps the whole texture
    upright (texture top at +y, left at -x), every other face the white texel (u, v)."""
    v = ["v -0.5 -0.5 0", "v 0.5 -0.5 0", "v 0.5 0.5 0", "v -0.5 0.5 0",
         "v -0.5 -0.5 -1", "v 0.5 -0.5 -1", "v 0.5 0.5 -1", "v -0.5 0.5 -1"]
    vt = ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", f"vt {u_white:.6f} {v_white:.6f}"]
    vn = ["vn 0 0 1", "vn 0 0 -1", "vn 1 0 0", "vn -1 0 0", "vn 0 1 0", "vn 0 -1 0"]
    w = 5
    f = ["f 1/1/1 2/2/1 3/3/1", "f 1/1/1 3/3/1 4/4/1",                      # front, +z
         f"f 5/{w}/2 7/{w}/2 6/{w}/2", f"f 5/{w}/2 8/{w}/2 7/{w}/2",        # back, -z
         f"f 2/{w}/3 6/{w}/3 7/{w}/3", f"f 2/{w}/3 7/{w}/3 3/{w}/3",        # +x
         f"f 1/{w}/4 4/{w}/4 8/{w}/4", f"f 1/{w}/4 8/{w}/4 5/{w}/4",        # -x
         f"f 4/{w}/5 3/{w}/5 7/{w}/5", f"f 4/{w}/5 7/{w}/5 8/{w}/5",        # +y
         f"f 1/{w}/6 5/{w}/6 6/{w}/6", f"f 1/{w}/6 6/{w}/6 2/{w}/6"]        # -y
    return "# softloop ArUco marker plate (host/hil_sim/camera.py)\n" + "\n".join(
        v + vt + vn + f) + "\n"


def _quat_from_matrix(Rm: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w), PyBullet's order, of a rotation matrix."""
    m = Rm
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, \
            (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, \
            (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, \
            (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, \
            (m[1, 2] + m[2, 1]) / s, 0.25 * s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    return (x / n, y / n, z / n, w / n)


def marker_pose_on_frame(frame_position, frame_quaternion, offset_local=(0.0, 0.0, 0.0),
                         normal_local=(0.0, 0.0, 1.0), x_local=(1.0, 0.0, 0.0)):
    """World pose of a marker stuck on a frame (e.g. the tip link's), for :meth:`set_pose`.

    Parameters
    ----------
    frame_position : 3 floats
        The frame's origin, world (e.g. ``p.getLinkState(...)[4]``).
    frame_quaternion : 4 floats
        Its orientation (x, y, z, w), world.
    offset_local : 3 floats
        The marker face centre in the frame, metres.
    normal_local : 3 floats
        The marker face's outward normal (marker +z) in the frame.
    x_local : 3 floats
        The marker image's right direction (marker +x) in the frame; its part along the normal
        is removed.

    Returns
    -------
    position : ndarray, shape (3,)
    quaternion : tuple of 4 floats (x, y, z, w)
    """
    n = np.asarray(normal_local, dtype=float)
    n = n / np.linalg.norm(n)
    x = np.asarray(x_local, dtype=float)
    x = x - (x @ n) * n
    nx = np.linalg.norm(x)
    if nx < 1e-9:
        raise ValueError("marker_pose_on_frame: x_local must not be parallel to normal_local")
    x /= nx
    R_fm = np.column_stack([x, np.cross(n, x), n])                 # marker axes in the frame
    R_wf = np.array(p.getMatrixFromQuaternion(frame_quaternion)).reshape(3, 3)
    pos = np.asarray(frame_position, dtype=float) + R_wf @ np.asarray(offset_local, float)
    return pos, _quat_from_matrix(R_wf @ R_fm)


class ArucoMarkerBody:
    """A printed ArUco marker as a massless, collision-free visual body in a PyBullet client.

    Parameters
    ----------
    client_id : int
    size_m : float
        Side of the marker's black square (OpenCV's ``markerLength``), metres.
    marker_id : int
    dictionary : str
        A ``cv2.aruco`` predefined dictionary name, e.g. ``"DICT_4X4_50"``.
    border_bits : int
        Width of the black border, in cells.
    quiet_zone_bits : int
        Width of the white margin around the black border, in cells (the plate is
        ``size_m * (n + 2 border + 2 quiet) / (n + 2 border)`` wide, n the marker's bits).
    thickness_m : float
        Plate thickness (behind the face).
    cell_px : int
        Texture pixels per marker cell.

    Attributes
    ----------
    body_id : int
    plate_size_m : float
    texture_path, mesh_path : Path
    """

    def __init__(self, client_id: int, size_m: float, marker_id: int = 0,
                 dictionary: str = "DICT_4X4_50", border_bits: int = 1,
                 quiet_zone_bits: int = 1, thickness_m: float = 0.0005, cell_px: int = 16):
        import cv2  # optional at import time of the simulator

        try:
            size_m = float(size_m)
        except (TypeError, ValueError):
            size_m = float("nan")
        if not (math.isfinite(size_m) and size_m > 0):
            raise ValueError(f"ArucoMarkerBody: size_m must be a positive length, m "
                             f"(got {size_m!r})")
        if not (isinstance(thickness_m, (int, float)) and math.isfinite(thickness_m)
                and thickness_m > 0):
            raise ValueError(f"ArucoMarkerBody: thickness_m must be > 0 (got {thickness_m!r})")
        for name, v, lo in (("border_bits", border_bits, 1),
                            ("quiet_zone_bits", quiet_zone_bits, 0),
                            ("cell_px", cell_px, 1), ("marker_id", marker_id, 0)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise ValueError(f"ArucoMarkerBody: {name} must be an integer >= {lo} "
                                 f"(got {v!r})")
        code = getattr(cv2.aruco, str(dictionary), None)
        if not isinstance(code, int) or not str(dictionary).startswith("DICT_"):
            raise ValueError(f"ArucoMarkerBody: unknown dictionary {dictionary!r} (use a "
                             f"cv2.aruco predefined name such as 'DICT_4X4_50')")
        d = cv2.aruco.getPredefinedDictionary(code)
        n_markers = d.bytesList.shape[0]
        if marker_id >= n_markers:
            raise ValueError(f"ArucoMarkerBody: marker_id {marker_id} is not in {dictionary} "
                             f"(ids 0..{n_markers - 1})")
        if not p.isConnected(physicsClientId=client_id):
            raise ValueError(f"ArucoMarkerBody: PyBullet client {client_id} is not connected")
        self.client_id = cid = int(client_id)
        self.size_m = float(size_m)
        self.marker_id = int(marker_id)
        self.dictionary = str(dictionary)
        self.thickness_m = float(thickness_m)
        bits = d.markerSize
        cells_marker = bits + 2 * border_bits
        cells = cells_marker + 2 * quiet_zone_bits
        self.plate_size_m = self.size_m * cells / cells_marker
        img = cv2.aruco.generateImageMarker(d, self.marker_id, cells_marker * cell_px,
                                            borderBits=border_bits)
        q = quiet_zone_bits * cell_px
        tex = np.full((cells * cell_px, cells * cell_px), 255, np.uint8)
        tex[q:q + img.shape[0], q:q + img.shape[1]] = img
        ok, png = cv2.imencode(".png", tex)
        if not ok:  # pragma: no cover
            raise RuntimeError("ArucoMarkerBody: cv2 could not encode the marker PNG")
        png = png.tobytes()
        folder = _cache_dir()
        digest = hashlib.sha1(png).hexdigest()[:12]
        self.texture_path = folder / (f"{self.dictionary}_id{self.marker_id}_b{border_bits}"
                                      f"_q{quiet_zone_bits}_c{cell_px}_{digest}.png")
        _write_atomic(self.texture_path, png)
        # a white texel: the middle of the quiet zone, or of the texture's top-left corner cell
        # when there is no quiet zone (a black border cell: the edges are then black)
        half = 0.5 * max(q, 1) / tex.shape[0]
        obj = _plate_obj(half, 1.0 - half).encode()
        self.mesh_path = folder / f"plate_{hashlib.sha1(obj).hexdigest()[:12]}.obj"
        _write_atomic(self.mesh_path, obj)

        self._tex_id = p.loadTexture(str(self.texture_path), physicsClientId=cid)
        if self._tex_id < 0:  # pragma: no cover
            raise RuntimeError(f"PyBullet could not load the texture {self.texture_path}")
        ps = self.plate_size_m
        vis = p.createVisualShape(p.GEOM_MESH, fileName=str(self.mesh_path),
                                  meshScale=[ps, ps, self.thickness_m],
                                  rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
        if vis < 0:  # pragma: no cover
            raise RuntimeError(f"PyBullet could not load the plate mesh {self.mesh_path}")
        self.body_id = p.createMultiBody(baseMass=0.0, baseCollisionShapeIndex=-1,
                                         baseVisualShapeIndex=vis, physicsClientId=cid)
        p.changeVisualShape(self.body_id, -1, textureUniqueId=self._tex_id,
                            rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
        self._pos = np.zeros(3)
        self._R = np.eye(3)

    def set_pose(self, position: Sequence[float], quaternion: Sequence[float]) -> None:
        """Place the marker: ``position`` the face centre (world, m), ``quaternion`` (x, y, z, w)
        the marker frame's orientation (x right, y up the marker image, z out of the face)."""
        pos = [float(v) for v in position]
        quat = [float(v) for v in quaternion]
        if len(pos) != 3 or len(quat) != 4:
            raise ValueError(f"set_pose: position needs 3 values and quaternion 4 (x, y, z, w) "
                             f"(got {len(pos)} and {len(quat)})")
        nq = math.sqrt(sum(v * v for v in quat))
        if not (all(math.isfinite(v) for v in pos + quat) and nq > 0):
            raise ValueError(f"set_pose: non-finite position or zero quaternion "
                             f"({position!r}, {quaternion!r})")
        quat = [v / nq for v in quat]
        p.resetBasePositionAndOrientation(self.body_id, pos, quat,
                                          physicsClientId=self.client_id)
        self._pos = np.array(pos)
        self._R = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)

    def corners_world(self) -> np.ndarray:
        """The black square's corners, world, OpenCV's order (TL, TR, BR, BL): shape (4, 3)."""
        h = 0.5 * self.size_m
        local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        return self._pos + local @ self._R.T

    def pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,), rotation matrix (3, 3)) of the marker frame, world."""
        return self._pos.copy(), self._R.copy()
