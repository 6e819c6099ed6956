"""Neural-ODE forward kinematics from 25 points and its Jacobian controller (seeds/002):
host/learn/node.py and host/control/node_control.py, the rigs of host/loop/node_rig.py. Light: one
thread, < 90 s in all."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")
torch.set_num_threads(1)

from host.control.node_control import (NodeController, STATIC_TARGETS_SMALL,  # noqa: E402
                                       damped_pinv, run_static_targets, run_task, trajectory)
from host.learn.errors import DataError  # noqa: E402
from host.learn.node import (Demonstrations, MLPConfig, NodeConfig, TrainingPoints,  # noqa: E402
                             central_jacobian, load_model, pick_indices,
                             train_fnn, train_narx, train_node, training_points)
from host.loop.node_rig import AnalyticPlant, KinematicLoop  # noqa: E402

LO, HI = [-5e-3] * 3, [5e-3] * 3


def f_analytic(u):
    """A smooth 3-D map of the arm's size: +-8 mm in x, y, +-3 mm in z over u in +-3 mm."""
    u = np.atleast_2d(u) / 3e-3
    x = np.stack([8e-3 * np.sin(u[:, 1]) + 1e-3 * u[:, 0] * u[:, 1],
                  8e-3 * np.sin(u[:, 2]),
                  -0.1 - 3e-3 * u[:, 0] + 0.6e-3 * (u[:, 1] ** 2 + u[:, 2] ** 2)], axis=1)
    return x


def j_analytic(u):
    a, b, c = np.asarray(u, float) / 3e-3
    return np.array([[1e-3 * b, 8e-3 * np.cos(b) + 1e-3 * a, 0.0],
                     [0.0, 0.0, 8e-3 * np.cos(c)],
                     [-3e-3, 1.2e-3 * b, 1.2e-3 * c]]) / 3e-3


FAST = NodeConfig(iterations=600, step_size=0.5, lr=3e-3)


@pytest.fixture(scope="module")
def analytic_node():
    rng = np.random.default_rng(0)
    U = rng.uniform(-3e-3, 3e-3, (25, 3))
    model, info = train_node(TrainingPoints(U, f_analytic(U), f_analytic(np.zeros(3))[0], "mocap"), FAST)
    return model, info


def test_fewer_than_25_points_are_refused():
    rng = np.random.default_rng(1)
    U = rng.uniform(-3e-3, 3e-3, (24, 3))
    with pytest.raises(DataError, match="fewer than the points asked for"):
        train_node(TrainingPoints(U, f_analytic(U), f_analytic(np.zeros(3))[0]), FAST)
    # a record with only 10 camera frames cannot give 25 camera points
    n = 60
    xc = np.full((n, 3), np.nan)
    xc[:10] = 0.0
    demo = Demonstrations(rng.uniform(-3e-3, 3e-3, (n, 3)), np.zeros((n, 3)), xc, np.zeros(3), np.zeros(3))
    with pytest.raises(DataError, match="fewer than the points asked for"):
        training_points(demo, 25, tip="camera")
    assert len(training_points(demo, 25, tip="mocap").u) == 25
    with pytest.raises(DataError, match="fewer than the points asked for"):
        pick_indices(20, 25)


def test_node_fits_a_smooth_3d_map_from_25_points(analytic_node, tmp_path):
    model, info = analytic_node
    rng = np.random.default_rng(7)
    Ut = rng.uniform(-3e-3, 3e-3, (400, 3))
    err = np.linalg.norm(model.predict(Ut) - f_analytic(Ut), axis=1)
    rmse = float(np.sqrt(np.mean(err ** 2)))
    # the map spans ~16 mm; a linear least-squares fit of the same 25 points is much worse
    U = rng.uniform(-3e-3, 3e-3, (25, 3))
    A = np.c_[U, np.ones(25)]
    W = np.linalg.lstsq(A, f_analytic(U), rcond=None)[0]
    lin = float(np.sqrt(np.mean(np.sum((np.c_[Ut, np.ones(len(Ut))] @ W - f_analytic(Ut)) ** 2, axis=1))))
    assert rmse < 0.4e-3, rmse
    assert rmse < 0.5 * lin, (rmse, lin)
    assert np.allclose(model.predict(np.zeros(3)), f_analytic(np.zeros(3))[0], atol=1e-12)  # "path": x(0) = x0
    # save / load (atomic: no temporary file left) gives the same predictions
    p = model.save(tmp_path / "node.pt")
    assert [q.name for q in tmp_path.iterdir()] == ["node.pt"]
    m2 = load_model(p)
    assert np.allclose(m2.predict(Ut[:5]), model.predict(Ut[:5]), atol=1e-12)


def test_central_difference_jacobian_matches_the_analytic_one(analytic_node):
    for u in ([0.0, 0.0, 0.0], [1e-3, -2e-3, 2.5e-3], [-3e-3, 3e-3, -1e-3]):
        J = central_jacobian(f_analytic, u, 1e-5)
        assert np.allclose(J, j_analytic(u), rtol=1e-6, atol=1e-7), (J, j_analytic(u))
    model, _ = analytic_node
    u = [1e-3, 1e-3, -1e-3]
    assert np.abs(model.jacobian(u) - j_analytic(u)).max() < 0.2      # learned: within 0.2 of gains ~2.7


class _Exact:
    """The analytic map as a model (predict + central-difference Jacobian)."""
    kind = "exact"

    def predict(self, u):
        u = np.asarray(u, float)
        x = f_analytic(u)
        return x[0] if u.ndim == 1 else x

    def jacobian(self, u, x=None):
        return central_jacobian(self.predict, u, 1e-5)


def test_controller_drives_an_analytic_plant_to_a_static_target(analytic_node):
    plant = AnalyticPlant(f_analytic, LO, HI, dt=1 / 15)
    x0 = f_analytic(np.zeros(3))[0]
    target = x0 + np.array([5e-3, -4e-3, 1e-3])
    model, _ = analytic_node
    for m in (_Exact(), model):       # the exact map, and the NODE learned from 25 points
        r = run_task(m, "static", plant, target=target, duration_s=10.0)
        assert r["status"] == "ok" and r["reachable"], r
        assert r["sse_norm"] < 0.05e-3, r
        assert max(r["settling_s"]) < 4.0, r
    # a circle on the analytic plant with the NODE
    r = run_task(model, "circle", plant, radius=4e-3, period_s=20.0, lead_s=3.0)
    assert r["status"] == "ok" and max(r["rmse"]) < 0.1e-3, r


def test_fnn_and_narx_baselines_close_the_loop_on_an_analytic_plant(tmp_path):
    """Both baselines, trained by MSE on a slow 600-sample record of the analytic map (NARX:
    x_{t+1} = f(u_t)), reach a static target; nine static targets with the exact map."""
    rng = np.random.default_rng(2)
    way = rng.uniform(-3e-3, 3e-3, (21, 3))
    s = np.linspace(0, 1, 30, endpoint=False)
    U = np.concatenate([a + (b - a) * (0.5 - 0.5 * np.cos(np.pi * s))[:, None] for a, b in zip(way[:-1], way[1:])])
    X = np.vstack([f_analytic(np.zeros(3)), f_analytic(U[:-1])])
    demo = Demonstrations(U, X, np.full_like(X, np.nan), f_analytic(np.zeros(3))[0], np.full(3, np.nan))
    cfg = MLPConfig(iterations=1500)
    fnn, _ = train_fnn(demo, cfg)
    narx, _ = train_narx(demo, MLPConfig(iterations=1500, x_noise_m=3e-4))
    assert isinstance(load_model(narx.save(tmp_path / "narx.pt")), type(narx))
    plant = AnalyticPlant(f_analytic, LO, HI, dt=1 / 15)
    target = f_analytic(np.zeros(3))[0] + np.array([4e-3, 3e-3, -1e-3])
    for m in (fnn, narx):
        r = run_task(m, "static", plant, target=target, duration_s=10.0)
        assert r["status"] == "ok" and r["sse_norm"] < 0.05e-3, (m.kind, r)
    t = run_static_targets(_Exact(), plant, offsets=STATIC_TARGETS_SMALL, duration_s=8.0)
    assert t["n_run"] == 9 and max(t["sse"]) < 0.05e-3 and max(t["settling_s"]) < 4.0, t


def test_damped_pseudo_inverse_at_a_singular_jacobian_is_counted():
    J = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]])    # rank 2
    Jp, damped = damped_pinv(J)
    assert damped and np.all(np.isfinite(Jp))
    _, damped = damped_pinv(np.eye(3))
    assert not damped

    class Singular(_Exact):
        def jacobian(self, u, x=None):
            return J * 1e-1

    ctl = NodeController(Singular(), LO, HI, 1 / 15)
    u = np.zeros(3)
    for _ in range(3):
        u, _ = ctl.step(u, np.zeros(3), np.array([1e-3, 0, 0]), np.zeros(3))
    assert ctl.damped_events == 3 and np.all(np.isfinite(u))


def test_unreachable_target_is_reported_not_chased():
    plant = AnalyticPlant(f_analytic, LO, HI, dt=1 / 15)
    far = f_analytic(np.zeros(3))[0] + np.array([30e-3, 0.0, 0.0])      # x spans only +-8 mm
    r = run_task(_Exact(), "static", plant, target=far, duration_s=5.0)
    assert r["status"] == "unreachable" and not r["reachable"] and r["reach_residual_m"] > 10e-3
    assert "sse" not in r                                                 # not run
    r = run_task(_Exact(), "static", plant, target=far, duration_s=6.0, chase_unreachable=True)
    assert r["saturated"] and r["status"] == "saturated" and r["saturated_steps"] > 0
    with pytest.raises(Exception, match="no parameter"):
        trajectory("circle", np.zeros(3), side=1.0)


def test_closed_loop_static_target_on_the_simulated_tendon_arm():
    """25 camera points from a short demonstration record (through the firmware: fw_emu in
    lockstep, the motor PID moving the rods), the NODE, and the kinematic loop (through the
    firmware too: each 1/15 s control step's rod set-points reached before the mocap tip is
    measured) reach a static target within 0.3 mm."""
    pytest.importorskip("pybullet")
    pytest.importorskip("cv2")
    from host.loop.node_rig import NodeRig, collect_demonstrations
    from host.target.emulator import find_fw_emu

    try:
        find_fw_emu()
    except Exception as exc:    # not built here: `make firmware`
        pytest.skip(str(exc))
    n = 150
    with NodeRig("tendon_arm", camera=True) as rig:
        demo = collect_demonstrations(rig, n, seed=3, camera_idx=pick_indices(n, 25, seed=4))
    assert np.isfinite(demo.x_cam).all(axis=1).sum() == 25
    pts = training_points(demo, 25, tip="camera")
    node, _ = train_node(pts, FAST)
    fnn, _ = train_fnn(demo.subset(np.arange(n)), None)
    with KinematicLoop(feedback="mocap") as loop:
        for model in (node, fnn):
            r = run_task(model, "static", loop, offset=(5e-3, -4e-3, -1e-3), duration_s=6.0)
            assert r["status"] == "ok", r
            assert np.linalg.norm(r["final_error"]) < 0.3e-3, r
            assert max(r["sse"]) < 0.3e-3, r
        assert run_task(node, "static", loop, offset=(40e-3, 0, 0))["status"] == "unreachable"


def test_task_sizes_are_the_papers_scaled_and_the_square_helix():
    from host.control.node_control import SCALE_XY, SCALE_Z, TASK_DEFAULTS

    # the paper's sizes (m) times this arm's scale: x-y 0.5, z 0.4
    assert (SCALE_XY, SCALE_Z) == (0.5, 0.4)
    assert TASK_DEFAULTS["circle"]["radius"] == pytest.approx(0.015)
    assert TASK_DEFAULTS["square"]["side"] == pytest.approx(0.030)
    assert TASK_DEFAULTS["eight"]["a"] == pytest.approx(0.015) and TASK_DEFAULTS["eight"]["b"] == pytest.approx(0.025)
    assert TASK_DEFAULTS["helix"]["pitch"] == pytest.approx(0.008)
    assert TASK_DEFAULTS["square_helix"]["side"] == pytest.approx(0.020)
    assert TASK_DEFAULTS["square_helix"]["pitch"] == pytest.approx(0.004)
    c = np.array([0.01, -0.02, -0.1])
    p, T = trajectory("square_helix", c, side=0.03, pitch=0.004, period_s=40.0)
    sq, _ = trajectory("square", c, side=0.03, period_s=40.0)
    assert T == 40.0
    ts = np.linspace(0.0, 40.0, 161)
    P = np.array([p(t) for t in ts])
    S = np.array([sq(t) for t in ts])
    assert np.allclose(P[:, :2], S[:, :2], atol=1e-12)                     # the square in x-y ...
    assert np.allclose(P[:, 2], c[2] + 0.004 * (ts / 40.0 - 0.5), atol=1e-12)   # ... z linear, one pitch a turn
    # on the square's edges: max(|dx|, |dy|) = side / 2 everywhere, the corners visited
    d = P[:, :2] - c[:2]
    assert np.allclose(np.abs(d).max(axis=1), 0.015, atol=1e-12)
    assert np.allclose(P[0, :2] - c[:2], [0.015, -0.015]) and np.allclose(p(10.0)[:2] - c[:2], [0.015, 0.015])
    assert np.allclose(p(20.0)[:2] - c[:2], [-0.015, 0.015]) and np.allclose(p(30.0)[:2] - c[:2], [-0.015, -0.015])
    with pytest.raises(Exception, match="no parameter"):
        trajectory("square_helix", c, radius=0.01)
    with pytest.raises(Exception, match="choose one of"):
        trajectory("round_square", c)


class _BiasedPlant(AnalyticPlant):
    """The analytic map as the truth; the measurement has a constant offset and a 10 % scale
    error about the rest tip (a miscalibrated camera)."""

    def truth(self):
        return np.asarray(self.f(self.u), float).ravel()

    def measure(self):
        x = self.truth()
        x0 = np.asarray(self.f(np.zeros(3)), float).ravel()
        return x + np.array([1e-3, -2e-3, 0.5e-3]) + 0.1 * (x - x0)


def test_errors_are_scored_on_the_true_tip_not_the_measurement():
    plant = _BiasedPlant(f_analytic, LO, HI, dt=1 / 15)
    off = np.array([5e-3, -4e-3, 1e-3])
    r = run_task(_Exact(), "static", plant, offset=off, duration_s=10.0)
    assert r["scored_on"] == "true" and r["status"] == "ok"
    # the controller drives its (scaled) measurement onto the target: the true tip stops short by
    # off * (1 - 1/1.1); the constant offset at rest is a calibration constant, not counted
    assert np.allclose(r["home_meas_error"], [1e-3, -2e-3, 0.5e-3], atol=1e-9)
    assert max(r["sse_meas"]) < 0.02e-3, r["sse_meas"]
    assert np.allclose(r["sse"], np.abs(off) * (1 - 1 / 1.1), rtol=0.05, atol=0.01e-3), r["sse"]
    assert np.allclose(np.abs(r["meas_error_mean"]), np.abs(off) * (1 - 1 / 1.1), rtol=0.05, atol=0.01e-3)
    # a plant without truth(): the measurement is scored
    r = run_task(_Exact(), "static", AnalyticPlant(f_analytic, LO, HI), offset=off, duration_s=6.0)
    assert r["scored_on"] == "measured" and "sse_meas" not in r and "meas_error_rms" not in r


def _linear_arm():
    """A crude linear model of the tendon arm (about the rest pose): x = 3.8 u_bx, y = 3.8 u_by,
    z = -u_ext (the simulator's gains at small inputs), enough for the Jacobian controller."""
    J = np.array([[0.0, 3.82, 0.0], [0.0, 0.0, 3.82], [-1.0, 0.0, 0.0]])

    class Linear:
        kind = "linear"

        def predict(self, u):
            u = np.asarray(u, float)
            return u @ J.T + np.array([0.0, 0.0, -0.1])

        def jacobian(self, u, x=None):
            return J

    return Linear()


def test_firmware_loop_drives_the_tip_through_the_firmware_and_closes():
    """A short HIL session (fw_emu in lockstep): the motor PID moves the rods, the Jacobian
    controller brings the TRUE tip to a static target; the session (and fw_emu) is closed on
    leaving the block, also when a task raises."""
    pytest.importorskip("pybullet")
    from host.loop.node_rig import FirmwareLoop
    from host.errors import SoftLoopError
    from host.target.emulator import find_fw_emu

    try:
        find_fw_emu()
    except Exception as exc:    # not built here: `make firmware`
        pytest.skip(str(exc))
    with pytest.raises(SoftLoopError, match="feedback"):
        FirmwareLoop(feedback="lidar")
    with FirmwareLoop(feedback="mocap", settle_max_s=3.0) as loop:
        emu = loop.session._emu
        assert loop.dt == pytest.approx(0.067) and np.allclose(loop.hi, 5e-3)
        x0 = loop.reset()
        assert np.allclose(x0, loop.truth(), atol=2e-5) and abs(x0[2] + 0.1) < 1e-3
        t0 = loop.t
        off = np.array([4e-3, -3e-3, 1e-3])
        r = run_task(_linear_arm(), "static", loop, offset=off, duration_s=4.0, window_s=1.0, keep_log=True)
        assert loop.t - t0 >= 4.0                                     # simulated through the lockstep clock
        assert r["loop"] == "FirmwareLoop" and r["scored_on"] == "true" and r["status"] == "ok", r
        err0 = np.linalg.norm(off)
        err = np.linalg.norm(r["final_error"])
        assert err < 0.25e-3 < err0, r["final_error"]                # 5.1 mm -> under 0.25 mm
        # the rods moved through the firmware's motor PID (encoders), bending toward +x and -y
        rods = np.array(loop.sim.encoder_counts()) * loop.sim.cfg.motor.m_per_count
        assert np.abs(rods).max() > 0.5e-3, rods
        # the rods follow a set-point jump at the motors' limited speed (~2.5 mm/s): a 3 mm jump of
        # bend_x moves rod px by < 0.3 mm in one control step, and is there within 0.05 mm after 2 s
        mpc = loop.sim.cfg.motor.m_per_count
        px0 = loop.sim.encoder_counts()[0] * mpc
        u = np.array(r["log"]["u"][-1]) + np.array([0.0, -3e-3, 0.0])     # rod px = ext - bend_x
        loop.apply(u)
        px1 = loop.sim.encoder_counts()[0] * mpc
        assert 0.02e-3 < px1 - px0 < 0.3e-3, (px0, px1)
        loop.session.advance(2.0)
        want = loop.space.to_channels(list(u))[0]
        assert abs(loop.sim.encoder_counts()[0] * mpc - want) < 0.05e-3
        with pytest.raises(RuntimeError, match="task failed"):
            with loop:
                raise RuntimeError("task failed")
        assert loop.closed and emu.proc.poll() is not None           # fw_emu has exited
    assert loop.closed


def test_firmware_loop_camera_feedback_sees_the_tip():
    pytest.importorskip("pybullet")
    pytest.importorskip("cv2")
    from host.loop.node_rig import FirmwareLoop
    from host.errors import SoftLoopError
    from host.target.emulator import find_fw_emu

    try:
        find_fw_emu()
    except Exception as exc:
        pytest.skip(str(exc))
    with FirmwareLoop(feedback="mocap", camera=True, settle_max_s=2.0) as loop:
        loop.reset()
        loop.set_feedback("camera")
        for _ in range(3):
            loop.apply([0.0, 1e-3, 0.0])
            xc, xt = loop.measure(), loop.truth()
            assert np.linalg.norm(xc - xt) < 1.5e-3, (xc, xt)        # the ArUco tip, within ~1 mm
        assert loop.frames == 3 and loop.missed_frames == 0
        with pytest.raises(SoftLoopError, match="feedback"):
            loop.set_feedback("sonar")
    with FirmwareLoop(feedback="mocap", settle_max_s=2.0) as loop:
        with pytest.raises(SoftLoopError, match="camera"):
            loop.set_feedback("camera")
