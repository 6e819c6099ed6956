"""Neural-ODE forward kinematics from 25 points and its Jacobian controller (seeds/002):
host/learn/node.py and host/control/node_control.py. Light: one thread, < 60 s in all."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchdiffeq")
torch.set_num_threads(1)

from host.control.node_control import (AnalyticPlant, KinematicLoop, NodeController,  # noqa: E402
                                       damped_pinv, run_static_targets, run_task, trajectory)
from host.learn.errors import DataError  # noqa: E402
from host.learn.node import (Demonstrations, MLPConfig, NodeConfig, TrainingPoints,  # noqa: E402
                             central_jacobian, collect_demonstrations, load_model, pick_indices,
                             train_fnn, train_narx, train_node, training_points)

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
    t = run_static_targets(_Exact(), plant, duration_s=8.0)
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
    """25 camera points from a short demonstration record, the NODE, and the kinematic loop
    (rods set directly each 1/15 s, mocap feedback) reach a static target within 0.3 mm."""
    pytest.importorskip("pybullet")
    pytest.importorskip("cv2")
    from host.hil_sim.chain import ChainSim

    sim = ChainSim("tendon_arm")
    n = 150
    demo = collect_demonstrations(n, seed=3, camera_idx=pick_indices(n, 25, seed=4), sim=sim,
                                  settle_ticks=800)
    assert np.isfinite(demo.x_cam).all(axis=1).sum() == 25
    pts = training_points(demo, 25, tip="camera")
    node, _ = train_node(pts, FAST)
    fnn, _ = train_fnn(demo.subset(np.arange(n)), None)
    loop = KinematicLoop(sim=sim, feedback="mocap", settle_ticks=800)
    for model in (node, fnn):
        r = run_task(model, "static", loop, offset=(5e-3, -4e-3, -1e-3), duration_s=6.0)
        assert r["status"] == "ok", r
        assert np.linalg.norm(r["final_error"]) < 0.3e-3, r
        assert max(r["sse"]) < 0.3e-3, r
    assert run_task(node, "static", loop, offset=(40e-3, 0, 0))["status"] == "unreachable"
