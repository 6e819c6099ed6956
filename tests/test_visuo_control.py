"""The visuo-dynamic controller (host.control.visuo_control / visuo_targets) on an analytic fake.

The fake model (:class:`FakeArm`) has the interface of host.learn.visuo's model
(predict_batch (B, T, m) Pa -> (B, T, H, W) float images, image_size, n_inputs, dt,
input_range): a two-segment stick figure hanging from the image's top centre, drawn with cv2,
whose two bend angles follow a first-order lag (tau = 0.15 s) of linear combinations of the six
pressures::

    theta1* = (u0 - u1 + (u2 - u3) / 2) / u_max        (rad, upper segment from the vertical)
    theta2* = ((u2 - u3) / 2 + 2 (u4 - u5)) / u_max    (rad, lower segment relative to the upper)

so every target below is known to be producible (or not), and where the optimiser must land.
"""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from host.control.visuo_control import (ControlError, PiecewiseLinearInputs, VisuoModel, VisuoObjective,
                                        compare_run, markdown_table, optimise_inputs, plot_target_prediction_result, program_for,
                                        rows_json, setpoint_program, write_rows_json)
from host.control.visuo_targets import (SequenceTarget, ShapeTarget, TipTarget, box_obstacle, gap_obstacle,
                                        otsu_mask, read_png_mask, tip_pixel, write_png_mask)
from host.errors import SoftLoopError

N = 64
U_MAX = 50e3
DT = 1.0 / 30


class FakeArm:
    """Two-segment stick figure, bend angles a first-order lag of linear combinations of u."""

    def __init__(self, image_size=N, dt=DT, tau=0.15, u_max=U_MAX, thickness=3, seg_frac=0.35, fold_gain=2.0):
        self.image_size, self.n_inputs, self.dt = image_size, 6, dt
        self.input_range = (np.zeros(6), np.full(6, u_max))
        self.A = np.array([[1, -1, 0.5, -0.5, 0, 0], [0, 0, 0.5, -0.5, fold_gain, -fold_gain]]) / u_max
        self.alpha = dt / tau
        self.base = ((image_size - 1) / 2.0, 1.0)
        self.L = seg_frac * image_size
        self.thickness = thickness
        self.calls = 0

    def angles(self, U):
        """(B, T, 2): the angles after each step's input (frame k shows the state after u_k)."""
        U = np.asarray(U, float)
        B, T, _ = U.shape
        th, out, goal = np.zeros((B, 2)), np.empty((B, T, 2)), U @ self.A.T
        for k in range(T):
            th = th + self.alpha * (goal[:, k] - th)
            out[:, k] = th
        return out

    def points(self, th):
        b = np.array(self.base)
        e = b + self.L * np.array([math.sin(th[0]), math.cos(th[0])])
        t = e + self.L * np.array([math.sin(th[0] + th[1]), math.cos(th[0] + th[1])])
        return b, e, t

    def render(self, th):
        img = np.full((self.image_size, self.image_size), 240, np.uint8)
        pts = np.array([np.round(p * 16) for p in self.points(th)], np.int32)
        cv2.polylines(img, [pts], False, 15, self.thickness, cv2.LINE_8, 4)
        return img.astype(np.float32) / 255.0

    def predict_batch(self, U):
        self.calls += 1
        th = self.angles(U)
        B, T, _ = th.shape
        out = np.empty((B, T, self.image_size, self.image_size), np.float32)
        for b in range(B):
            prev = None
            for k in range(T):
                key = (round(th[b, k, 0], 5), round(th[b, k, 1], 5))
                if key != prev:
                    img, prev = self.render(th[b, k]), key
                out[b, k] = img
        return out

    def final_frame(self, u, steps=130):
        U = np.zeros((1, steps, 6))
        U[0, 100:] = u
        return self.predict_batch(U)[0, -1]


class FakeArmTimes(FakeArm):
    """The fake with host.learn.visuo's ``times=`` (decode only those steps) and ``u_range`` name."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.u_range = self.input_range
        del self.input_range
        self.rendered = 0

    def predict_batch(self, U, times=None):
        self.calls += 1
        th = self.angles(U)
        idx = range(th.shape[1]) if times is None else list(times)
        out = np.empty((th.shape[0], len(idx), self.image_size, self.image_size), np.float32)
        for b in range(th.shape[0]):
            for j, k in enumerate(idx):
                out[b, j] = self.render(th[b, k])
                self.rendered += 1
        return out


def u_for(theta1=0.0, theta2=0.0):
    """A constant input whose steady state is (theta1, theta2), using u0/u1 and u4/u5 only."""
    u = np.zeros(6)
    u[0 if theta1 >= 0 else 1] = abs(theta1) * U_MAX
    u[4 if theta2 >= 0 else 5] = abs(theta2) * U_MAX / 2.0
    return u


@pytest.fixture(scope="module")
def arm():
    return FakeArm()


@pytest.fixture(scope="module")
def tip_run(arm):
    """Unconstrained tip tracking to a point two elbow configurations reach (shared by two tests)."""
    tgt = TipTarget(N, point=TIP_POINT)
    inp = PiecewiseLinearInputs(2, 30, 6, U_MAX)
    return tgt, inp, optimise_inputs(arm, tgt, inp, disabled=[2, 3], maxiter=40, seed=0)


OUT_PNG = None  # set to a path to look at the comparison figure
TIP_POINT = (40.0, 35.0)
# the tip at TIP_POINT: elbow right (theta = (0.925, -1.36)) or elbow left (theta = (-0.435, 1.36));
# a box on each configuration's elbow
ELBOW_BOXES = {"right": (46, 11, 52, 17), "left": (19, 18, 25, 24)}


# ------------------------------------------------------------------------------------ inputs

def test_fake_model_has_the_interface(arm):
    assert isinstance(arm, VisuoModel)


def test_knots_interpolate_linearly_and_hold_the_last():
    inp = PiecewiseLinearInputs(3, 30, 2, U_MAX, settle_steps=5)
    x = np.array([[10.0, 0.0], [40.0, 20.0], [25.0, 5.0]]).ravel() * 1e3  # knot-major
    U = inp.to_sequence(x)
    assert U.shape == (35, 2)
    H = U[5:]
    assert inp.knot_steps.tolist() == [0.0, 10.0, 20.0]
    np.testing.assert_allclose(H[0], [10e3, 0.0])
    np.testing.assert_allclose(H[5], [25e3, 10e3])      # half way from knot 0 to knot 1
    np.testing.assert_allclose(H[10], [40e3, 20e3])
    np.testing.assert_allclose(H[15], [32.5e3, 12.5e3])
    np.testing.assert_allclose(H[20:], np.tile([25e3, 5e3], (10, 1)))  # held to the end
    # one knot: a step held over the whole horizon
    U1 = PiecewiseLinearInputs(1, 8, 2, U_MAX, settle_steps=2).to_sequence([3e3, 4e3])
    np.testing.assert_allclose(U1, [[0, 0]] * 2 + [[3e3, 4e3]] * 8)
    # (n_knots, m) accepted too, and the batch form agrees
    np.testing.assert_allclose(inp.to_sequence(x.reshape(3, 2)), U)
    X = np.random.default_rng(1).uniform(0, U_MAX, (4, 6))
    np.testing.assert_allclose(inp.to_sequences(X), np.stack([inp.to_sequence(r) for r in X]))


def test_settle_steps_are_zero_and_default_to_the_papers_100():
    inp = PiecewiseLinearInputs(2, 20, 6, U_MAX)
    assert inp.settle_steps == 100 and inp.total_steps == 120
    U = inp.to_sequence(np.full(12, 7e3))
    assert np.all(U[:100] == 0.0) and np.all(U[100:] == 7e3)


def test_zero_knots_and_bad_shapes_are_refused():
    with pytest.raises(ControlError, match="at least one knot"):
        PiecewiseLinearInputs(0, 30, 6, U_MAX)
    assert issubclass(ControlError, SoftLoopError)
    with pytest.raises(ControlError, match="do not fit"):
        PiecewiseLinearInputs(31, 30, 6, U_MAX)
    with pytest.raises(ControlError, match="n_knots"):
        PiecewiseLinearInputs(2, 30, 6, U_MAX).to_sequence(np.zeros(11))


# ------------------------------------------------------------------------------------ masks

def test_otsu_mask_is_the_dark_robot_and_blank_is_empty(arm):
    img = arm.render(np.array([0.3, -0.2]))
    noisy = np.clip(img + np.random.default_rng(0).normal(0, 0.03, img.shape), 0, 1)
    m = otsu_mask(noisy)
    assert np.array_equal(m, img < 0.5)
    assert not otsu_mask(np.full((N, N), 0.95)).any()
    assert np.array_equal(otsu_mask((noisy * 255).astype(np.uint8)), m)  # 8-bit frames too
    tip = tip_pixel(m, arm.base)
    assert np.hypot(tip[0] - arm.points([0.3, -0.2])[2][0], tip[1] - arm.points([0.3, -0.2])[2][1]) < 2.5


def test_obstacle_masks():
    b = box_obstacle(N, 10, 20, 14, 22)
    assert b.sum() == 5 * 3 and b[20, 10] and b[22, 14] and not b[23, 14]
    g = gap_obstacle(N, 40, 28, 35, 3)
    assert g[40:43].sum() == 3 * (N - 8) and not g[40:43, 28:36].any() and not g[:40].any() and not g[43:].any()
    with pytest.raises(ControlError, match="outside"):
        box_obstacle(N, 0, 0, 64, 3)
    with pytest.raises(ControlError, match="gap_x0 <= gap_x1"):
        gap_obstacle(N, 10, 30, 20, 2)


def test_mask_size_mismatch_is_refused_with_both_sizes(arm, tmp_path):
    with pytest.raises(ControlError, match=r"32x32 pixels but the model's images are 64x64"):
        ShapeTarget(np.zeros((32, 32), bool), N)
    small = ShapeTarget(np.ones((32, 32), bool), 32)
    inp = PiecewiseLinearInputs(1, 10, 6, U_MAX, settle_steps=0)
    with pytest.raises(ControlError, match="32x32 images but the model's are 64x64"):
        optimise_inputs(arm, small, inp, maxiter=1)
    tgt = ShapeTarget(np.zeros((N, N), bool), N)
    with pytest.raises(ControlError, match="obstacle mask is 48x48"):
        VisuoObjective(arm, tgt, inp, obstacles=[np.zeros((48, 48), bool)])
    p = tmp_path / "small.png"
    cv2.imwrite(str(p), np.full((48, 40), 255, np.uint8))
    with pytest.raises(ControlError, match=r"40x48 pixels but the model's images are 64x64.*resize=True"):
        ShapeTarget.from_png(p, N)
    assert ShapeTarget.from_png(p, N, resize=True).mask.shape == (N, N)
    with pytest.raises(ControlError, match="outside the model's"):
        TipTarget(N, point=(70, 3))
    with pytest.raises(ControlError, match="outside the horizon"):
        ShapeTarget(np.zeros((N, N), bool), N, at_s=2.0).schedule(30, DT)


def test_png_mask_target_is_read_as_drawn(arm, tmp_path):
    want = otsu_mask(arm.render(np.array([0.5, 0.4])))
    grey = tmp_path / "drawn_grey.png"
    write_png_mask(grey, want)                       # 8-bit, black on white
    assert np.array_equal(read_png_mask(grey, N), want)
    rgba = np.zeros((N, N, 4), np.uint8)             # black strokes on a transparent background
    rgba[want, 3] = 255
    cv2.imwrite(str(tmp_path / "drawn_rgba.png"), rgba)
    assert np.array_equal(ShapeTarget.from_png(tmp_path / "drawn_rgba.png", N).mask, want)
    g16 = np.where(want, 1000, 60000).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "drawn16.png"), g16)
    assert np.array_equal(read_png_mask(tmp_path / "drawn16.png", N), want)
    assert not list(tmp_path.glob("*.tmp.png"))


# ------------------------------------------------------------------------------------ optimiser

def test_vectorised_cost_matches_single_evaluation(arm):
    tgt = ShapeTarget.from_image(arm.final_frame(u_for(0.4, -0.5)), N)
    inp = PiecewiseLinearInputs(2, 30, 6, U_MAX)
    obj = VisuoObjective(arm, tgt, inp, obstacles=[box_obstacle(N, 40, 30, 50, 40)])
    Z = np.random.default_rng(3).uniform(0, 1, (5, 12))
    np.testing.assert_allclose(obj.batch(Z), [obj(z) for z in Z])
    plain = VisuoObjective(arm, tgt, inp)
    assert plain.batch_full(np.tile(u_for(0.4, -0.5), 2)[None])[0] == 0.0


def test_a_model_that_decodes_only_the_scored_frames_gives_the_same_result(arm):
    fast = FakeArmTimes()
    assert isinstance(fast, VisuoModel) and not hasattr(fast, "input_range")
    tgt = SequenceTarget([(0.3, otsu_mask(arm.final_frame(u_for(0.2, 0.3)))),
                          (0.6, otsu_mask(arm.final_frame(u_for(0.4, -0.3))))], N)
    inp = PiecewiseLinearInputs(2, 20, 6, U_MAX, settle_steps=30)
    Z = np.random.default_rng(5).uniform(0, 1, (4, 12))
    a, b = VisuoObjective(arm, tgt, inp), VisuoObjective(fast, tgt, inp)
    assert b.accepts_times and not a.accepts_times
    np.testing.assert_array_equal(a.batch(Z), b.batch(Z))
    assert fast.rendered == 4 * 2  # two goal frames a sequence, not 50
    ra = optimise_inputs(arm, tgt, inp, maxiter=3, seed=4, local_maxfev=60)
    rb = optimise_inputs(fast, tgt, inp, maxiter=3, seed=4, local_maxfev=60)
    np.testing.assert_array_equal(ra.knots, rb.knots)
    assert ra.cost == rb.cost and rb.frames.shape == (20, N, N)
    # obstacles need every frame: asked for all of them
    c = VisuoObjective(fast, tgt, inp, obstacles=[box_obstacle(N, 0, 0, 3, 3)])
    d = VisuoObjective(arm, tgt, inp, obstacles=[box_obstacle(N, 0, 0, 3, 3)])
    np.testing.assert_array_equal(c.batch(Z), d.batch(Z))


def test_reaches_a_target_the_model_can_produce(arm):
    tgt = ShapeTarget.from_image(arm.final_frame(u_for(0.6, -0.9)), N, name="producible shape")
    inp = PiecewiseLinearInputs(2, 30, 6, U_MAX)
    r = optimise_inputs(arm, tgt, inp, maxiter=40, seed=0)
    assert r.usable and not r.no_better_than_zero
    assert r.cost < 0.005 and r.cost < 0.05 * r.zero_cost, (r.cost, r.zero_cost)
    assert r.frames.shape == (30, N, N) and r.U.shape == (130, 6) and r.cost_curve.shape == (30,)
    assert r.cost_curve[-1] == pytest.approx(r.target_cost) and r.key_frames == [29]
    assert np.all(r.U[:100] == 0) and np.all((r.U >= 0) & (r.U <= U_MAX))
    assert r.n_evaluations > 100 and r.optimise_s > 0 and r.final_cost == r.cost
    d = json.loads(json.dumps(r.describe()))
    assert d["usable"] and np.asarray(d["knots_pa"]).shape == (2, 6)
    print(f"\nproducible shape: cost {r.cost:.5f} (zero input {r.zero_cost:.5f}), {r.n_evaluations} evaluations, "
          f"{r.optimise_s:.2f} s")


def test_a_target_no_better_than_zero_input_is_reported(arm):
    rest = ShapeTarget.from_image(arm.final_frame(np.zeros(6)), N, name="rest")
    inp = PiecewiseLinearInputs(1, 20, 6, U_MAX)
    r = optimise_inputs(arm, rest, inp, maxiter=5, seed=0)
    assert r.zero_cost == 0.0
    assert r.no_better_than_zero and not r.usable
    assert "no better than the zero input" in r.message and "do not send" in r.message
    assert r.row()["note"] == r.message
    with pytest.raises(ControlError, match="refusing to send"):
        program_for(r, range(6))
    prog, t0 = program_for(r, range(6), force=True)
    assert t0 == pytest.approx(100 * DT) and len(prog(t0)) == 6


def test_disabled_actuator_stays_zero_and_fraction_bounds_hold(arm):
    tgt = ShapeTarget.from_image(arm.final_frame(u_for(0.9, 0.8)), N)
    inp = PiecewiseLinearInputs(3, 30, 6, U_MAX)
    x0 = np.full(18, U_MAX)  # an initial guess outside the bounds is clipped into them
    r = optimise_inputs(arm, tgt, inp, fraction=0.5, disabled=[5], maxiter=10, seed=1, x0=x0, local_search=None)
    assert np.all(r.knots[:, 5] == 0.0) and np.all(r.U[:, 5] == 0.0)
    assert np.all(r.knots <= 0.5 * U_MAX + 1e-6) and np.all(r.knots >= 0.0)
    assert r.options["search_dim"] == 15
    r2 = optimise_inputs(arm, tgt, inp, fraction=[1, 1, 1, 1, 0.2, 0.0], maxiter=3, seed=1, local_maxfev=50)
    assert np.all(r2.knots[:, 5] == 0) and np.all(r2.knots[:, 4] <= 0.2 * U_MAX + 1e-6)
    with pytest.raises(ControlError, match="nothing to optimise"):
        optimise_inputs(arm, tgt, inp, disabled=range(6))
    with pytest.raises(ControlError, match=r"fractions must be in \[0, 1\]"):
        optimise_inputs(arm, tgt, inp, fraction=1.5)


def test_tip_target_moves_the_tip_to_the_point(arm, tip_run):
    tgt, inp, r = tip_run
    tip = tip_pixel(otsu_mask(r.frames[-1]), tgt.base)
    d = math.hypot(tip[0] - TIP_POINT[0], tip[1] - TIP_POINT[1])
    assert d <= 3.0, (tip, r.cost)
    assert r.usable and r.cost == pytest.approx(d * d / N ** 2)
    print(f"\ntip target: {d:.2f} px off, {r.n_evaluations} evaluations, {r.optimise_s:.2f} s")


def test_obstacle_penalty_avoids_a_box_the_unconstrained_solution_crosses(arm, tip_run):
    tgt, inp, free = tip_run
    crossed = {k: sum(int((otsu_mask(f) & box_obstacle(N, *b)).sum()) for f in free.frames)
               for k, b in ELBOW_BOXES.items()}
    # the free solution reaches the tip by one of the two elbow configurations: its elbow box is hit
    side = max(crossed, key=crossed.get)
    assert crossed[side] > 0
    box = box_obstacle(N, *ELBOW_BOXES[side])
    r = optimise_inputs(arm, tgt, inp, obstacles=[box], disabled=[2, 3], maxiter=40, seed=0)
    overlap = [int((otsu_mask(f) & box).sum()) for f in r.frames]
    assert sum(overlap) == 0 and r.collision_frames == 0 and r.usable
    tip = tip_pixel(otsu_mask(r.frames[-1]), tgt.base)
    assert math.hypot(tip[0] - TIP_POINT[0], tip[1] - TIP_POINT[1]) <= 4.0
    assert r.penalty_curve.sum() == 0.0
    # the penalty counts on every frame: the free solution scores >= 1 per crossing frame with the box
    obj = VisuoObjective(arm, tgt, inp, obstacles=[box])
    n_cross = sum(1 for f in free.frames if (otsu_mask(f) & box).any())
    assert obj.batch_full(free.knots.ravel()[None])[0] >= n_cross
    print(f"\nbox on the {side} elbow ({crossed[side]} px crossed unconstrained): avoided, "
          f"{r.n_evaluations} evaluations, {r.optimise_s:.2f} s")


def test_sequence_target_hits_both_shapes_at_their_times(arm):
    inp = PiecewiseLinearInputs(3, 30, 6, U_MAX)
    k = np.stack([u_for(0.6, 0.0), u_for(0.6, 0.0), u_for(-0.4, 0.8)]).ravel()
    frames = arm.predict_batch(inp.to_sequences(k[None]))[0, 100:]
    a, b = otsu_mask(frames[15]), otsu_mask(frames[29])
    seq = SequenceTarget([(0.5, a), (1.0, b)], N)
    assert [f for f, _ in seq.schedule(30, DT)] == [15, 29]
    r = optimise_inputs(arm, seq, inp, disabled=[2, 3], maxiter=40, seed=0)
    assert r.key_frames == [15, 29]
    assert max(r.goal_costs) < 0.01, r.goal_costs
    rest = otsu_mask(arm.final_frame(np.zeros(6)))
    zero_goals = [(a ^ rest).mean(), (b ^ rest).mean()]
    assert all(g < 0.2 * z for g, z in zip(r.goal_costs, zero_goals))
    assert r.usable
    print(f"\nsequence: goal costs {np.round(r.goal_costs, 4).tolist()} "
          f"(zero input {np.round(zero_goals, 4).tolist()}), "
          f"{r.n_evaluations} evaluations, {r.optimise_s:.2f} s")


def test_inputs_for_a_model_and_time_limit(arm):
    inp = PiecewiseLinearInputs.for_model(arm, n_knots=4, horizon_s=2.0)
    assert (inp.horizon_steps, inp.m, inp.settle_steps) == (60, 6, 100) and np.all(inp.u_max == U_MAX)
    tgt = ShapeTarget.from_image(arm.final_frame(u_for(0.3, 0.3)), N)
    r = optimise_inputs(arm, tgt, PiecewiseLinearInputs(1, 10, 6, U_MAX, settle_steps=0), maxiter=1000,
                        time_limit_s=0.0, local_search=None)
    assert r.n_evaluations < 100  # stopped after the first annealing iteration
    calls = arm.calls
    r = optimise_inputs(arm, tgt, PiecewiseLinearInputs(1, 10, 6, U_MAX, settle_steps=0), maxiter=1,
                        local_search=None, n_initial_samples=16, batch_size=8, seed=0)
    assert r.options["n_initial_samples"] == 16 and r.n_evaluations >= 18  # zero, 16 samples, ..., final
    assert arm.calls - calls < r.n_evaluations  # the samples went in batches


def test_deterministic_under_a_seed(arm):
    tgt = ShapeTarget.from_image(arm.final_frame(u_for(-0.3, 0.7)), N)
    inp = PiecewiseLinearInputs(2, 20, 6, U_MAX, settle_steps=20)
    r1 = optimise_inputs(arm, tgt, inp, maxiter=6, seed=7)
    r2 = optimise_inputs(arm, tgt, inp, maxiter=6, seed=7)
    np.testing.assert_array_equal(r1.knots, r2.knots)
    assert r1.cost == r2.cost and r1.n_evaluations == r2.n_evaluations
    r3 = optimise_inputs(arm, tgt, inp, maxiter=6, seed=8)
    assert not np.array_equal(r1.knots, r3.knots)


# ------------------------------------------------------------------------------------ closing the loop

def test_setpoint_program_is_a_zero_order_hold_on_the_chambers():
    U = np.array([[0.0, 0.0], [0.0, 0.0], [1e3, 2e3], [3e3, 4e3]])
    prog, t0 = setpoint_program(U, 0.1, chamber_index_map=[(0, 1), 3], settle_steps=2)
    assert t0 == pytest.approx(0.2) and prog.n_chambers == 4
    assert prog(0.0) == [0.0] * 4 and prog(-1.0) == [0.0] * 4
    assert prog(0.2) == [1e3, 1e3, 0.0, 2e3] and prog(0.29) == [1e3, 1e3, 0.0, 2e3]
    assert prog(0.3) == [3e3, 3e3, 0.0, 4e3] and prog(5.0) == [3e3, 3e3, 0.0, 4e3]
    zprog, _ = setpoint_program(U, 0.1, [0, 1], settle_steps=2, after="zero")
    assert zprog(0.35) == [3e3, 4e3] and zprog(0.4) == [0.0, 0.0]
    with pytest.raises(ControlError, match="driven by two inputs"):
        setpoint_program(U, 0.1, [0, 0])
    with pytest.raises(ControlError, match="negative"):
        setpoint_program(-U, 0.1, [0, 1])


def test_compare_run_and_plot(arm, tmp_path):
    tgt = ShapeTarget.from_image(arm.final_frame(u_for(0.5, 0.0)), N)
    inp = PiecewiseLinearInputs(1, 30, 6, U_MAX)
    pred = arm.predict_batch(inp.to_sequences(u_for(0.5, 0.0)[None]))[0, 100:]
    real = FakeArm(tau=0.25).predict_batch(inp.to_sequences(u_for(0.45, 0.0)[None]))[0, 100:]
    real = np.concatenate([real, real[-1:]])  # a longer real recording is cut to the horizon
    c = compare_run(tgt, pred, real, DT, obstacles=[box_obstacle(N, 0, 50, 10, 60)])
    assert c["n_frames"] == 30 and len(c["predicted_mse"]) == 30 and len(c["real_mse"]) == 30
    assert c["predicted_final_mse"] == 0.0 and c["real_final_mse"] > 0.0
    assert c["real_collision_frames"] == 0 and c["predicted_vs_real_mse"][-1] > 0
    json.dumps(c)
    same = compare_run(tgt, pred, pred, DT)
    assert same["predicted_mse"] == same["real_mse"]
    with pytest.raises(ControlError, match="fewer than the 30 predicted"):
        compare_run(tgt, pred, real[:10], DT)
    with pytest.raises(ControlError, match=r"\(T, 64, 64\)"):
        compare_run(tgt, pred, real[:, :32, :32], DT)
    out = plot_target_prediction_result(OUT_PNG or tmp_path / "fig" / "shape.png", tgt.mask, pred[-1], real[29],
                                        {"predicted": c["predicted_mse"], "real": c["real_mse"]}, dt=DT,
                                        obstacles=[box_obstacle(N, 0, 50, 10, 60)], title="fake")
    assert out.is_file() and cv2.imread(str(out)) is not None
    assert not list(out.parent.glob("*.tmp.png"))


def test_experiments_table_markdown_and_json(tmp_path):
    rows = [{"target": "shape 2", "predicted_mse": 0.0123, "achieved_mse": None, "optimise_s": 12.5,
             "n_evaluations": 2400, "note": "loop not closed | yet"},
            {"target": "tip", "predicted_mse": np.float64(0.001), "achieved_mse": 0.004, "optimise_s": 3.0,
             "n_evaluations": np.int64(900), "note": ""}]
    md = markdown_table(rows)
    lines = md.strip().splitlines()
    assert lines[0].startswith("| target | predicted MSE | achieved MSE |") and len(lines) == 4
    assert "| shape 2 | 0.0123 | – | 12.50 | 2400 | loop not closed / yet |" in md
    back = json.loads(rows_json(rows))
    assert back[0]["achieved_mse"] is None and back[1]["n_evaluations"] == 900
    p = write_rows_json(tmp_path / "exp.json", rows)
    assert json.loads(p.read_text()) == back
    with pytest.raises(ControlError, match="lacks"):
        markdown_table([{"target": "x"}])
