"""ArUco marker body (simulator) and ArucoTracker (host sensing): ids, corners, pose accuracy."""

from __future__ import annotations

import itertools
import math

import cv2
import numpy as np
import pybullet as p
import pytest

from host.errors import SoftLoopError
from host.hil_sim.camera import ArucoMarkerBody, Camera, CameraConfig, marker_pose_on_frame
from host.sense import ArucoDetection, ArucoTracker, SensingError

SIZE = 0.02                                               # black square, m
# 480x480, 40 deg: a 20 mm marker 0.2-0.3 m away is 44-66 px wide
CFG = CameraConfig(width=480, height=480, fov_deg=40, eye=(0.0, -0.25, 0.0),
                   target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0))
FACING = np.column_stack([[1, 0, 0], [0, 0, 1], [0, -1, 0]])   # marker z = -y: toward the eye


def _quat(Rm):
    from host.hil_sim.camera import _quat_from_matrix
    return _quat_from_matrix(np.asarray(Rm))


def _rot(axis, deg):
    a = np.asarray(axis, float)
    return cv2.Rodrigues(a / np.linalg.norm(a) * math.radians(deg))[0]


def _angle_deg(Ra, Rb):
    return math.degrees(math.acos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1, 1)))


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("SOFTLOOP_CACHE", str(tmp_path_factory.mktemp("cache")))
    cid = p.connect(p.DIRECT)
    cam = Camera(cid, CFG)
    marker = ArucoMarkerBody(cid, SIZE, marker_id=7)
    tracker = ArucoTracker(cam.intrinsics(), cam.distortion(), SIZE, marker_id=7,
                           camera_pose=cam.extrinsics())
    yield cid, cam, marker, tracker
    p.disconnect(physicsClientId=cid)
    mp.undo()


# poses: a 3x3x3 grid over 10 cm (depth 0.2-0.3 m), tilts 0/15/30 deg about varied axes, spun
# 0/20/40/60 deg about the marker normal. A marker whose edges run exactly along the pixel rows
# and columns is the renderer's worst case (one sample per pixel: each edge lands on the sample
# grid, +-0.5 px, coherently along the edge): see test_pixel_aligned_marker_supersampled.
AXES = [(1, 0, 0), (0, 0, 1), (1, 0, 1), (1, 0, -1)]
POSES = [(np.array(pos), _rot(AXES[k % 4], (0, 15, 30)[k % 3]) @ FACING
          @ _rot((0, 0, 1), 20 * (k % 4)))
         for k, pos in enumerate(itertools.product((-0.05, 0.0, 0.05), repeat=3))]
POS_BOUND_M = 1.5e-3    # max world position error over POSES (measured 1.19 mm)
MEAN_BOUND_M = 0.5e-3   # (measured 0.24 mm)
CORNER_BOUND_PX = 1.0   # each detected corner vs the projected true corner (measured 0.7 px)


# ---------------------------------------------------------------------- marker body

def test_marker_texture_and_mesh_are_cached(scene):
    _, _, marker, _ = scene
    tex = cv2.imread(str(marker.texture_path), cv2.IMREAD_GRAYSCALE)
    assert tex.shape == (8 * 16, 8 * 16)                  # 4x4 bits + border + quiet zone
    assert np.all(tex[:16] == 255) and np.all(tex[:, -16:] == 255)      # white quiet zone
    assert np.all(tex[16:32, 16:-16] == 0)                 # black border
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    np.testing.assert_array_equal(tex[16:-16, 16:-16],
                                  cv2.aruco.generateImageMarker(d, 7, 96, borderBits=1))
    assert marker.plate_size_m == pytest.approx(SIZE * 8 / 6)
    assert marker.mesh_path.read_text().startswith("# softloop ArUco marker plate")
    assert not list(marker.texture_path.parent.glob("*.tmp"))
    before = marker.texture_path.stat().st_mtime_ns
    again = ArucoMarkerBody(scene[0], SIZE, marker_id=7)  # same file, not rewritten
    assert again.texture_path == marker.texture_path
    assert again.texture_path.stat().st_mtime_ns == before
    p.removeBody(again.body_id, physicsClientId=scene[0])


def test_marker_body_is_massless_and_collision_free(scene):
    cid, _, marker, _ = scene
    assert p.getDynamicsInfo(marker.body_id, -1, physicsClientId=cid)[0] == 0.0
    assert p.getCollisionShapeData(marker.body_id, -1, physicsClientId=cid) == ()


@pytest.mark.parametrize("kw", [dict(size_m=0.0), dict(marker_id=50), dict(dictionary="X"),
                                dict(border_bits=0), dict(thickness_m=-1.0)])
def test_marker_body_rejects_bad_arguments(scene, kw):
    args = dict(size_m=SIZE) | kw
    with pytest.raises(ValueError):
        ArucoMarkerBody(scene[0], **args)


# ---------------------------------------------------------------------- detection and pose

def test_detects_id_corners_and_world_position(scene):
    cid, cam, marker, tracker = scene
    errs, corner_errs = [], []
    for pos, Rm in POSES:
        marker.set_pose(pos, _quat(Rm))
        det = tracker.detect(cam.render())
        assert isinstance(det, ArucoDetection), pos
        assert det.id == 7
        # corner order and texture orientation: each detected corner is the true corner
        corner_errs.append(np.abs(det.corners - cam.project(marker.corners_world())).max())
        errs.append(np.linalg.norm(det.position_world - pos))
        assert det.reprojection_error_px < 1.0
        R, t = cam.extrinsics()
        np.testing.assert_allclose(det.position_cam, R @ det.position_world + t, atol=1e-12)
    errs = np.array(errs)
    assert max(corner_errs) < CORNER_BOUND_PX, max(corner_errs)
    assert errs.max() < POS_BOUND_M, errs.max()
    assert errs.mean() < MEAN_BOUND_M, errs.mean()


def test_orientation_about_the_normal_is_recovered(scene):
    cid, cam, marker, tracker = scene
    pos = np.array([0.01, 0.0, -0.01])
    for deg in (0, 90, 180, 270, 33):
        Rm = FACING @ _rot((0, 0, 1), deg)                # spin about the marker's own z
        marker.set_pose(pos, _quat(Rm))
        det = tracker.detect(cam.render())
        assert det is not None and det.id == 7
        assert np.abs(det.corners - cam.project(marker.corners_world())).max() < CORNER_BOUND_PX
        # the spin about the normal is well determined even where IPPE's tilt is not
        x = det.rotation_world[:, 0] - (det.rotation_world[:, 0] @ Rm[:, 2]) * Rm[:, 2]
        assert x @ Rm[:, 0] / np.linalg.norm(x) > math.cos(math.radians(2)), deg
        assert det.rotation_world[:, 2] @ Rm[:, 2] > math.cos(math.radians(15)), deg


def test_pixel_aligned_marker_supersampled(scene):
    # edges along the pixel grid, no spin: supersample=3 bounds the aliasing error
    cid, _, marker, tracker = scene
    cam = Camera(cid, CameraConfig(**{**CFG.__dict__, "supersample": 3}))
    errs = []
    for pos, _ in POSES[::3]:                            # the untilted, unspun poses
        marker.set_pose(pos, _quat(FACING))
        det = tracker.detect(cam.render())
        assert det is not None and det.id == 7
        errs.append(np.linalg.norm(det.position_world - pos))
    assert max(errs) < 2.0e-3, max(errs)                 # measured 1.36 mm (3.9 mm unsampled)


def test_tilted_marker_orientation(scene):
    cid, cam, marker, tracker = scene
    Rm = _rot((1, 0, 0), 30) @ FACING
    marker.set_pose((0.0, 0.0, 0.0), _quat(Rm))
    det = tracker.detect(cam.render())
    assert _angle_deg(det.rotation_world, Rm) < 3.0


def test_bgr_and_noisy_frames(scene):
    cid, _, marker, tracker = scene
    marker.set_pose((0.02, 0.01, 0.0), _quat(FACING))
    cam = Camera(cid, CameraConfig(**{**CFG.__dict__, "grey": False, "noise_std": 2.0}), seed=5)
    rgb = cam.render()
    det = tracker.detect(rgb[:, :, ::-1].copy())          # BGR, as OpenCV frames are
    assert det is not None and det.id == 7
    assert np.linalg.norm(det.position_world - (0.02, 0.01, 0.0)) < POS_BOUND_M
    assert tracker.detect(rgb[:, :, :1]) is not None      # (H, W, 1)


def test_not_visible_gives_none(scene):
    cid, cam, marker, tracker = scene
    marker.set_pose((0.5, 0.0, 0.0), _quat(FACING))       # out of the field of view
    assert tracker.detect(cam.render()) is None
    marker.set_pose((0.0, 0.0, 0.0), _quat(_rot((0, 0, 1), 180) @ FACING))  # back to camera
    assert tracker.detect(cam.render()) is None
    assert tracker.detect(np.full((100, 120), 200, np.uint8)) is None
    assert tracker.detect_all(np.zeros((50, 50), np.uint8)) == []


def test_marker_id_filter(scene):
    cid, cam, marker, _ = scene
    marker.set_pose((0.0, 0.0, 0.0), _quat(FACING))
    img = cam.render()
    other = ArucoTracker(cam.intrinsics(), None, SIZE, marker_id=3)
    assert other.detect(img) is None
    anyid = ArucoTracker(cam.intrinsics(), None, SIZE)
    det = anyid.detect(img)
    assert det.id == 7 and det.position_world is None and det.rotation_world is None
    assert [d.id for d in anyid.detect_all(img)] == [7]


def test_marker_pose_on_frame_follows_a_link():
    # a tip frame rotated 90 deg about z; the marker on its +x face, 5 mm out, image x = frame y
    q = p.getQuaternionFromEuler((0, 0, math.pi / 2))
    pos, quat = marker_pose_on_frame((1.0, 2.0, 3.0), q, offset_local=(0.005, 0, 0),
                                     normal_local=(1, 0, 0), x_local=(0, 1, 0))
    np.testing.assert_allclose(pos, (1.0, 2.005, 3.0), atol=1e-12)
    Rm = np.array(p.getMatrixFromQuaternion(quat)).reshape(3, 3)
    np.testing.assert_allclose(Rm[:, 2], (0, 1, 0), atol=1e-9)     # normal: frame x -> world y
    np.testing.assert_allclose(Rm[:, 0], (-1, 0, 0), atol=1e-9)    # image x: frame y -> -x
    with pytest.raises(ValueError, match="parallel"):
        marker_pose_on_frame((0, 0, 0), (0, 0, 0, 1), normal_local=(1, 0, 0), x_local=(2, 0, 0))


# ---------------------------------------------------------------------- errors

def test_bad_images_raise_sensing_error(scene):
    tracker = scene[3]
    assert issubclass(SensingError, SoftLoopError)
    with pytest.raises(SensingError, match="uint8"):
        tracker.detect(np.zeros((64, 64), np.float32))
    with pytest.raises(SensingError, match="shape"):
        tracker.detect(np.zeros((64, 64, 4), np.uint8))
    with pytest.raises(SensingError, match="shape"):
        tracker.detect(np.zeros(64, np.uint8))
    with pytest.raises(SensingError, match="numpy"):
        tracker.detect([[0, 1], [2, 3]])


@pytest.mark.parametrize("kw,match", [
    (dict(K=np.eye(4)), "K"), (dict(K=[[0, 0, 1], [0, 1, 1], [0, 0, 1]]), "K"),
    (dict(dist=np.zeros(3)), "dist"), (dict(marker_size_m=-0.01), "marker_size_m"),
    (dict(dictionary="DICT_NOPE"), "dictionary"), (dict(marker_id=-1), "marker_id"),
    (dict(camera_pose=(np.eye(3) * 2, np.zeros(3))), "rotation"),
    (dict(camera_pose=np.eye(3)), "camera_pose"), (dict(refinement="magic"), "refinement"),
])
def test_tracker_rejects_bad_arguments(kw, match):
    args = dict(K=[[500, 0, 320], [0, 500, 240], [0, 0, 1]], dist=None, marker_size_m=0.02) | kw
    with pytest.raises(SensingError, match=match):
        ArucoTracker(**args)


def test_marker_on_the_planar_arm_tip(tmp_path, monkeypatch):
    """The simulator use: the marker kept on the tip link's -y face each frame, as it bends."""
    from host.hil_sim.chain import make_simulator

    monkeypatch.setenv("SOFTLOOP_CACHE", str(tmp_path))
    with make_simulator("planar_arm") as sim:
        cid, n = sim.client_id, sim.cfg.arm.n_links
        l = sim.cfg.arm.length_m / n
        cam = Camera(cid, CameraConfig(width=480, height=480, fov_deg=40,
                                       eye=(0.0, -0.4, -0.3), target=(0.0, 0.0, -0.3)))
        marker = ArucoMarkerBody(cid, SIZE, marker_id=1)
        tracker = ArucoTracker(cam.intrinsics(), cam.distortion(), SIZE, marker_id=1,
                               camera_pose=cam.extrinsics())
        # face centre on the last link's -y face (just proud of it), the plate's far edge at the tip
        off = (0.0, -sim.cfg.arm.width_m / 2 - 1e-4, -0.5 * l + 0.5 * marker.plate_size_m)
        xs = []
        for k in range(400):
            sim.step([sim.dt] + [0.0] * (sim.n_chambers - 1), [0.0] * sim.n_chambers)
            if k % 100 == 99:
                ls = p.getLinkState(sim.body_id, n - 1, physicsClientId=cid)
                pos, q = marker_pose_on_frame(ls[4], ls[5], off, normal_local=(0, -1, 0),
                                              x_local=(1, 0, 0))
                marker.set_pose(pos, q)
                det = tracker.detect(cam.render())
                assert det is not None and det.id == 1
                assert np.linalg.norm(det.position_world - pos) < POS_BOUND_M   # measured 1.0 mm
                xs.append(det.position_world[0])
        assert xs[-1] > xs[0] + 0.03                          # it saw the arm bend toward +x
