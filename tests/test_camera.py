"""Simulated camera (PyBullet tiny renderer): frames, background, noise, camera model."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from host.hil_sim.camera import Camera, CameraConfig, camera_fps


@pytest.fixture
def client():
    cid = p.connect(p.DIRECT)
    yield cid
    p.disconnect(physicsClientId=cid)


def _box(cid, pos, half=(0.01, 0.01, 0.01), rgba=(0.9, 0.3, 0.1, 1.0)):
    vis = p.createVisualShape(p.GEOM_BOX, halfExtents=list(half), rgbaColor=list(rgba),
                              physicsClientId=cid)
    return p.createMultiBody(0.0, -1, vis, basePosition=list(pos), physicsClientId=cid)


def _sphere(cid, pos, r=0.006):
    vis = p.createVisualShape(p.GEOM_SPHERE, radius=r, rgbaColor=[0.1, 0.1, 0.1, 1],
                              physicsClientId=cid)
    return p.createMultiBody(0.0, -1, vis, basePosition=list(pos), physicsClientId=cid)


def _chain(cid, n=20):
    """A 20-link box chain, as the arms of host.hil_sim are built."""
    vis = [p.createVisualShape(p.GEOM_BOX, halfExtents=[0.005, 0.01, 0.01],
                               visualFramePosition=[0, 0, -0.01],
                               rgbaColor=[0.9, 0.6 if i % 2 else 0.5, 0.2, 1],
                               physicsClientId=cid) for i in range(n)]
    b = p.createMultiBody(
        0.0, -1, -1, [0, 0, 0], linkMasses=[0.01] * n, linkCollisionShapeIndices=[-1] * n,
        linkVisualShapeIndices=vis, linkPositions=[[0, 0, -0.02]] * n,
        linkOrientations=[[0, 0, 0, 1]] * n, linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=list(range(n)),
        linkJointTypes=[p.JOINT_REVOLUTE] * n, linkJointAxis=[[0, -1, 0]] * n,
        physicsClientId=cid)
    for j in range(n):
        p.resetJointState(b, j, 0.06, physicsClientId=cid)
    return b


CFG = CameraConfig(width=128, height=128, fov_deg=45, eye=(0.0, -0.8, -0.2),
                   target=(0.0, 0.0, -0.2), up=(0.0, 0.0, 1.0))


# ---------------------------------------------------------------------- frames

def test_grey_and_rgb_shape_dtype(client):
    _chain(client)
    g = Camera(client, CFG).render()
    assert g.shape == (128, 128) and g.dtype == np.uint8
    c = Camera(client, CameraConfig(width=96, height=64, grey=False, eye=CFG.eye,
                                    target=CFG.target)).render()
    assert c.shape == (64, 96, 3) and c.dtype == np.uint8
    assert (g != 255).sum() > 50                         # the arm is in the picture


def test_grey_is_bt601_of_rgb(client):
    _chain(client)
    g = Camera(client, CFG).render().astype(int)
    rgb = Camera(client, CameraConfig(**{**CFG.__dict__, "grey": False})).render().astype(float)
    expect = np.floor(rgb @ np.array([0.299, 0.587, 0.114]) + 0.5 + 1e-9).astype(int)
    np.testing.assert_array_equal(g, expect)


def test_deterministic_for_a_seed(client):
    _chain(client)
    cfg = CameraConfig(**{**CFG.__dict__, "noise_std": 4.0})
    a = [Camera(client, cfg, seed=3).render() for _ in range(1)][0]
    cam1, cam2 = Camera(client, cfg, seed=3), Camera(client, cfg, seed=3)
    for _ in range(3):
        np.testing.assert_array_equal(cam1.render(), cam2.render())
    np.testing.assert_array_equal(Camera(client, cfg, seed=3).render(), a)
    assert not np.array_equal(Camera(client, cfg, seed=4).render(), a)
    clean = Camera(client, CFG)
    np.testing.assert_array_equal(clean.render(), clean.render())


def test_noise_statistics(client):
    # an empty scene on a mid-grey background: every pixel is 128 + noise
    cfg = CameraConfig(width=200, height=150, background_rgb=(0.5, 0.5, 0.5), noise_std=3.0)
    img = Camera(client, cfg, seed=1).render().astype(float)
    d = img - 128.0
    n = d.size
    assert abs(d.mean()) < 4 * 3.0 / math.sqrt(n)
    # std of the rounded noise: sqrt(3^2 + 1/12)
    assert d.std() == pytest.approx(math.sqrt(9.0 + 1.0 / 12.0), rel=0.02)
    rgb = Camera(client, CameraConfig(**{**cfg.__dict__, "grey": False}), seed=1).render()
    assert rgb.shape == (150, 200, 3)
    assert rgb.astype(float).std(axis=(0, 1)) == pytest.approx([3.01] * 3, rel=0.03)


@pytest.mark.parametrize("grey", [True, False])
def test_background_uniform_where_empty(client, grey):
    bg = (0.2, 0.4, 0.6)
    cfg = CameraConfig(**{**CFG.__dict__, "grey": grey, "background_rgb": bg})
    cam = Camera(client, cfg)
    want = (np.array([51, 102, 153]) if not grey
            else np.array((51 * 299 + 102 * 587 + 153 * 114 + 500) // 1000))   # BT.601
    empty = cam.render()
    assert np.all(empty == want)                          # nothing in the scene: all background
    _box(client, (0.0, 0.0, -0.2), half=(0.03, 0.03, 0.03))
    img = cam.render()
    uv = cam.project([(0.0, -0.03, -0.2)])[0]
    mask = np.ones(img.shape[:2], bool)                   # all pixels away from the box
    r = 0.06 * cam.intrinsics()[0, 0] / 0.77 + 3
    vv, uu = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    mask[(uu - uv[0]) ** 2 + (vv - uv[1]) ** 2 < r * r] = False
    assert np.all(img[mask] == want)
    assert np.any(img[~mask] != want)                     # the box is drawn, not background


def test_supersampled_frame_matches_at_the_centre(client):
    _box(client, (0.0, 0.0, -0.2), half=(0.05, 0.05, 0.05))
    a = Camera(client, CFG).render()
    b = Camera(client, CameraConfig(**{**CFG.__dict__, "supersample": 2})).render()
    assert b.shape == a.shape
    assert abs(int(a[64, 64]) - int(b[64, 64])) <= 1


# ---------------------------------------------------------------------- camera model

def test_intrinsics_extrinsics_distortion(client):
    cam = Camera(client, CameraConfig(width=160, height=120, fov_deg=50, eye=(0.3, -0.4, 0.2),
                                      target=(0.0, 0.05, -0.1), up=(0, 0, 1)))
    K = cam.intrinsics()
    f = 60 / math.tan(math.radians(25))
    np.testing.assert_allclose(K, [[f, 0, 80], [0, f, 59], [0, 0, 1]])
    R, t = cam.extrinsics()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    fwd = np.subtract((0.0, 0.05, -0.1), (0.3, -0.4, 0.2))
    np.testing.assert_allclose(R[2], fwd / np.linalg.norm(fwd))   # z forward
    assert R[1] @ (0, 0, 1) < 0                                   # y down (world up is -y)
    np.testing.assert_allclose(R @ (0.3, -0.4, 0.2) + t, 0, atol=1e-12)
    np.testing.assert_allclose(cam.project([(0.0, 0.05, -0.1)]), [[K[0, 2], K[1, 2]]])
    np.testing.assert_array_equal(cam.distortion(), np.zeros(5))
    behind = cam.project([(0.6, -0.85, 0.5)])                     # eye - (target - eye)
    assert np.all(np.isnan(behind))
    with pytest.raises(ValueError, match="shape"):
        cam.project(np.zeros((2, 2)))


@pytest.mark.parametrize("size,ss", [((401, 301), 1), ((320, 240), 1), ((200, 150), 3)])
def test_project_matches_rendered_centroid(client, size, ss):
    cfg = CameraConfig(width=size[0], height=size[1], fov_deg=40, eye=(0.01, -0.5, 0.05),
                       target=(0, 0, 0), up=(0, 0, 1), supersample=ss)
    cam = Camera(client, cfg)
    body = _sphere(client, (0, 0, 0))
    for pt in [(0, 0, 0), (0.05, 0, 0.03), (-0.06, 0.02, -0.04), (0.08, -0.1, 0.05)]:
        p.resetBasePositionAndOrientation(body, pt, (0, 0, 0, 1), physicsClientId=client)
        w = (255.0 - cam.render()) / 255.0                         # darkness, (H, W)
        vv, uu = np.mgrid[0:w.shape[0], 0:w.shape[1]]
        cu, cv = (w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()
        u, v = cam.project([pt])[0]
        # a sphere's image centroid is the projected centre to well under 0.1 px here
        assert abs(cu - u) < 0.5 and abs(cv - v) < 0.5, (pt, cu - u, cv - v)


# ---------------------------------------------------------------------- config

@pytest.mark.parametrize("field,value", [
    ("width", 0), ("height", -3), ("width", 12.5), ("fov_deg", 0.0), ("fov_deg", 180.0),
    ("near_m", 0.0), ("far_m", 0.005), ("noise_std", -1.0), ("rate_hz", 0.0),
    ("background_rgb", (1.2, 0, 0)), ("background_rgb", (1, 1)), ("eye", (0, 0, float("nan"))),
    ("supersample", 0), ("light_direction", (0, 0, 0)),
])
def test_config_rejects_bad_field(field, value):
    with pytest.raises(ValueError, match=field):
        CameraConfig(**{field: value})


def test_config_rejects_degenerate_view():
    with pytest.raises(ValueError, match="target"):
        CameraConfig(eye=(0, 0, 1), target=(0, 0, 1))
    with pytest.raises(ValueError, match="up"):
        CameraConfig(eye=(0, 0, 1), target=(0, 0, 0), up=(0, 0, 2))
    with pytest.raises(ValueError, match="far_m"):
        CameraConfig(near_m=0.5, far_m=0.5)
    cfg = CameraConfig(eye=[0, -1, 0], rate_hz=25)
    assert cfg.eye == (0.0, -1.0, 0.0) and cfg.period_s == pytest.approx(0.04)


def test_camera_needs_a_connected_client():
    cid = p.connect(p.DIRECT)
    p.disconnect(physicsClientId=cid)
    with pytest.raises(ValueError, match="not connected"):
        Camera(cid, CFG)


def test_camera_fps_runs(client):
    _chain(client)
    assert camera_fps(Camera(client, CFG), n_frames=3) > 0.0   # a benchmark helper only
