"""Plots read at a glance (host/plots.py): every PNG carries a stamp of what was run, tracking
plots an error-against-time panel whose data is the error the metrics score."""

from __future__ import annotations

import csv
import datetime as dt
import math
import types

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from host import fileio  # noqa: E402
from host.errors import SoftLoopError  # noqa: E402
from host.plots import STAMP_GID, STAMP_IN, error_panel, stamp, stamp_text  # noqa: E402


def _today():
    return dt.datetime.now(dt.timezone.utc).date().isoformat()


@pytest.fixture
def saved(monkeypatch):
    """Every figure a plotting function hands to save_figure (then saved for real)."""
    figs = []
    real = fileio.save_figure

    def capture(fig, path, dpi=100):
        figs.append(fig)
        return real(fig, path, dpi=dpi)

    import host.control.visuo_control as vc
    import host.experiments.deepc_table as dtab
    import host.learn.sweep as sw
    import host.loop.predictive as pr
    import host.loop.runner as ru

    monkeypatch.setattr(fileio, "save_figure", capture)  # the ones that import it where they plot
    for mod in (vc, dtab, sw, pr, ru):
        monkeypatch.setattr(mod, "save_figure", capture)
    return figs


def _error_axis(fig, ylabel):
    axes = [a for a in fig.axes if a.get_ylabel() == ylabel]
    assert len(axes) == 1, [a.get_ylabel() for a in fig.axes]
    return axes[0]


def _stamped(fig, robot, controller, model_hash_text):
    """The figure's stamp says robot, controller, model hash and today's date (or yesterday's,
    were the test run across midnight UTC)."""
    text = stamp_text(fig)
    assert text is not None
    assert text.startswith(f"{robot} · {controller} · {model_hash_text} · ")
    assert text.rsplit(" · ", 1)[1] in (_today(), (dt.date.fromisoformat(_today()) - dt.timedelta(days=1)).isoformat())


# ------------------------------------------------------------------------------ stamp, error_panel


def test_stamp_puts_robot_controller_hash_and_date_on_the_figure():
    fig, ax = plt.subplots()
    before = _today()
    t = stamp(fig, robot="planar_arm", controller="deepc (firmware)", model_hash=0x1234ABCD)
    assert t in fig.texts and t.get_gid() == STAMP_GID
    assert t.get_text() in (f"planar_arm · deepc (firmware) · model 0x1234abcd · {d}" for d in (before, _today()))
    # a header's hash string, any case, with or without 0x; no model; a given date
    stamp(fig, robot="planar_arm", controller="kmpc", model_hash="00AB12CD", when="2026-12-20")
    assert [x.get_text() for x in fig.texts if x.get_gid() == STAMP_GID] == [
        "planar_arm · kmpc · model 0x00ab12cd · 2026-12-20"]  # a second stamp replaces the first
    stamp(fig, robot="tendon_arm", controller="position loop", model_hash=None, when=dt.date(2026, 1, 2))
    assert stamp_text(fig) == "tendon_arm · position loop · no model · 2026-01-02"
    plt.close(fig)


def test_stamp_refuses_a_hash_that_is_not_one():
    fig = plt.figure()
    for bad in ("xyz", -3, True, 1.5):
        with pytest.raises(SoftLoopError, match="model hash"):
            stamp(fig, robot="r", controller="c", model_hash=bad)
    plt.close(fig)


@pytest.mark.parametrize("layout", ["constrained", "tight", "none"])
def test_the_stamp_gets_its_own_strip_below_the_axes(layout):
    """The figure grows by STAMP_IN inches and no axis (ticks, labels) reaches down into the stamp."""
    fig, axes = plt.subplots(2, 1, figsize=(6, 4), constrained_layout=layout == "constrained")
    for ax in axes:
        ax.plot([0, 1], [0, 1])
        ax.set_xlabel("simulated time (s)")
    fig.suptitle("title")
    if layout == "tight":
        fig.tight_layout()
    t = stamp(fig, robot="planar_arm", controller="deepc", model_hash=1)
    assert fig.get_figheight() == pytest.approx(4 + STAMP_IN)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    top = t.get_window_extent(r).y1
    assert all(ax.get_tightbbox(r).y0 >= top - 0.5 for ax in axes)  # half a pixel of rounding
    plt.close(fig)


def test_error_panel_draws_the_error_given_with_mean_and_max():
    fig, ax = plt.subplots()
    t, e = [0.0, 0.1, 0.2, 0.3], [1.0, 3.0, 2.0, 6.0]
    line = error_panel(ax, t, e, "predictive")
    np.testing.assert_array_equal(line.get_xdata(), t)
    np.testing.assert_array_equal(line.get_ydata(), e)
    assert line.get_label() == "predictive: mean 3 mm, max 6 mm"
    assert ax.get_ylabel() == "tracking error (mm)" and ax.get_ylim()[0] == 0.0
    error_panel(ax, t, [2 * v for v in e], "baseline", unit="kPa")
    assert ax.get_ylim()[1] >= 12.0  # the second, larger line is not cut off by the first's limits
    assert [x.get_text() for x in ax.get_legend().get_texts()] == ["predictive: mean 3 mm, max 6 mm",
                                                                  "baseline: mean 6 kPa, max 12 kPa"]
    with pytest.raises(SoftLoopError, match="3 times for 4 errors"):
        error_panel(ax, t[:3], e, "x")
    plt.close(fig)


# ------------------------------------------------------------------------------ the plots of host/


def _sine_ref(tau):
    return (0.05 * math.sin(2 * math.pi * tau / 4.0), 0.2 + 0.03 * math.cos(2 * math.pi * tau / 4.0))


def _tracking_log(off, n=600, dt_s=0.01, t_start=1.0):
    t = [k * dt_s for k in range(n)]
    y = [_sine_ref(max(0.0, v - t_start)) for v in t]
    return {"t": t, "tip_x": [a + off for a, _ in y], "tip_z": [b - off * math.sin(7 * v) for (_, b), v in zip(y, t)]}


def test_plot_tracking_has_an_error_axis_of_the_scored_error_and_a_stamp(saved, tmp_path):
    from host.loop.predictive import _errors_mm, plot_tracking

    logs = {"predictive": _tracking_log(0.001), "baseline": _tracking_log(0.003)}
    t0, t_from, idx = 1.0, 0.5, (0, 1)
    plot_tracking(logs, _sine_ref, t0, t_from, idx, tmp_path / "tracking.png", "synthetic", robot="planar_arm",
                  controller="deepc (firmware) vs open-loop baseline", model_hash="0x1234ABCD")
    assert (tmp_path / "tracking.png").read_bytes()[:4] == b"\x89PNG"
    (fig,) = saved
    _stamped(fig, "planar_arm", "deepc (firmware) vs open-loop baseline", "model 0x1234abcd")
    ax = _error_axis(fig, "tracking error (mm)")
    lines = {ln.get_label().split(":")[0]: ln for ln in ax.get_lines() if not ln.get_label().startswith("_")}
    assert set(lines) == {"predictive", "baseline"}
    for name, lg in logs.items():
        err = _errors_mm(lg, _sine_ref, t0, t_from, idx)  # the error the run's metrics average
        assert len(err) == 450
        np.testing.assert_array_equal(lines[name].get_ydata(), err)
        np.testing.assert_array_equal(lines[name].get_xdata(), [v for v in lg["t"] if v - t0 >= t_from])
        assert f"mean {np.mean(err):.3g} mm, max {np.max(err):.3g} mm" in lines[name].get_label()


def test_plot_run_has_a_set_point_error_axis_and_a_stamp(saved, tmp_path):
    from host.loop.runner import plot_run

    t = [0.01 * k for k in range(200)]
    log = {"t": t, "tip_x": [0.0] * 200, "tip_z": [0.1] * 200}
    for c in range(2):
        log[f"sp_{c}"] = [50e3 * (v > 0.5) for v in t]
        log[f"p_{c}"] = [50e3 * (1 - math.exp(-max(0.0, v - 0.5) / 0.1)) * (v > 0.5) + 100 * c for v in t]
        log[f"duty_{c}"] = [10.0] * 200
    plot_run(log, 2, tmp_path / "pressure.png", "synthetic", robot="planar_arm",
             controller="firmware pressure loop, program steps+sine")
    (fig,) = saved
    _stamped(fig, "planar_arm", "firmware pressure loop, program steps+sine", "no model")
    ax = _error_axis(fig, "|set-point - pressure| (kPa)")
    for c, ln in enumerate(ax.get_lines()):
        np.testing.assert_array_equal(ln.get_ydata(), [abs(s - p) / 1e3 for s, p in zip(log[f"sp_{c}"], log[f"p_{c}"])])


def _write_log(path, t, x, z, host=False):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s", "tip_x_m", "tip_z_m"] if host else ["t", "tip_x", "tip_z"])
        w.writerows(zip(t, x, z))


def test_deepc_table_plots_carry_the_stamp_and_the_tracking_error(saved, tmp_path):
    from host.experiments import deepc_table as dtab

    class Ref:  # a SineReference's interface: y_ref(tau), its output indices and period
        ws = {"x_index": 0, "z_index": 1}
        period_s = 4.0

        def __call__(self, tau):
            return _sine_ref(tau)

    ref_fn = Ref()
    t = np.round(np.arange(0, 5.0, 0.01), 2)
    lg = _tracking_log(0.002, n=t.size)
    _write_log(tmp_path / "full" / "log_predictive.csv", t, lg["tip_x"], lg["tip_z"])
    _write_log(tmp_path / "kmpc" / "log.csv", t, lg["tip_x"], lg["tip_z"], host=True)
    rows = [{"controller": "DeePC (firmware)", "variant": "full", "family": "full", "g_dim": 100,
             "log": str(tmp_path / "full" / "log_predictive.csv"), "model_hash": "0xDEADBEEF", "t_ref0": 1.0,
             "mean_error_mm": 2.0, "uncondensed_ms": 1.0, "fw_iterations_mean": 30.0},
            {"controller": "KMPC (host)", "variant": "EDMD", "family": "kmpc", "g_dim": None, "mean_error_mm": 2.0}]
    args = dtab._stamp_args(rows, quick=True, seed=3)
    dtab._plot_tracking(rows, tmp_path, ref_fn, 1.0, tmp_path / "tracking.png", **args)
    dtab._plot_time(rows, tmp_path / "compute_time.png", **args)
    assert len(saved) == 2
    for fig in saved:
        _stamped(fig, "planar_arm", "deepc-table --quick seed 3 (model: DeePC (firmware) full)", "model 0xdeadbeef")
    ax = _error_axis(saved[0], "tracking error (mm)")
    keep = t >= 1.0 - 1e-9
    want = [1e3 * math.hypot(a - _sine_ref(v - 1.0)[0], b - _sine_ref(v - 1.0)[1])
            for a, b, v in zip(np.array(lg["tip_x"])[keep], np.array(lg["tip_z"])[keep], t[keep])]
    for ln in ax.get_lines():  # DeePC full and KMPC: the same log
        np.testing.assert_array_equal(ln.get_ydata(), want)


def test_hybrid_box_plot_carries_the_stamp_and_the_tip_errors(saved, tmp_path):
    from host.experiments.hybrid import _box_plot

    rng = np.random.default_rng(0)
    paths = {(10.0, c): {"theta_true_deg": list(10 + rng.standard_normal(8)),
                         "tip_err_mm": list(np.abs(rng.standard_normal(8)))} for c in ("feedforward", "hybrid")}
    _box_plot(tmp_path / "b.png", paths, (10.0,), controller="hybrid vs feedforward, seed 0")
    (fig,) = saved
    _stamped(fig, "eight_chamber_arm", "hybrid vs feedforward, seed 0", "no model")
    ax = _error_axis(fig, "tip error (mm)")
    for ln, c in zip(ax.get_lines(), ("feedforward", "hybrid")):
        np.testing.assert_array_equal(ln.get_ydata(), paths[(10.0, c)]["tip_err_mm"])


def test_rom_sweep_and_visuo_figures_carry_the_stamp(saved, tmp_path):
    from host.control.visuo_control import plot_target_prediction_result
    from host.learn.sweep import plot_sweep
    from host.learn.visuo_analysis import DecayResult, LimitCycleResult, plot_decay, plot_limit_cycle

    res = {"methods": ["era", "dmdc"],
           "by_rank": [{"r": 2, "era": 1.0, "dmdc": 2.0}, {"r": 4, "era": 0.5, "dmdc": 1.0}],
           "by_data": [{"train_samples": 100, "era": 1.0, "dmdc": 2.0}], "fraction_rank": 4, "horizon_s": 1.0,
           "units": "m"}
    plot_sweep(res, tmp_path / "s.png", "sweep", robot="swimmer")
    _stamped(saved[-1], "swimmer", "rom-sweep: era, dmdc", "no model")
    tt = np.linspace(0, 2, 21)
    d = DecayResult(t=tt, mse_mean=np.exp(-tt), mse_min=np.exp(-tt) * 0.5, mse_max=np.exp(-tt) * 2, rate=-1.0,
                    t99=1.5, t99_fit=4.6, fit_until=2.0)
    plot_decay(d, tmp_path / "d.png", robot="six_input_arm", controller="visuo-analysis: decay", model_hash=None)
    _stamped(saved[-1], "six_input_arm", "visuo-analysis: decay", "no model")
    lc = LimitCycleResult(t=tt, mse=np.abs(np.sin(tt)), max_deviation=1.0, t_steady=1.0, phase=tt)
    plot_limit_cycle(lc, tmp_path / "l.png", 1.0, robot="six_input_arm")
    _stamped(saved[-1], "six_input_arm", "visuo-analysis: limit cycle", "no model")
    m = np.zeros((16, 16), bool)
    m[4:12, 6:10] = True
    cost = np.linspace(0.2, 0.01, 10)
    plot_target_prediction_result(tmp_path / "v.png", m, m.astype(np.float32), cost_curves={"predicted": cost}, dt=0.1,
                                  robot="six_input_arm", controller="visuo control 1_shape")
    _stamped(saved[-1], "six_input_arm", "visuo control 1_shape", "no model")
    (ln,) = saved[-1].axes[-1].get_lines()
    np.testing.assert_array_equal(ln.get_ydata(), cost)
    assert ln.get_label() == "predicted: mean 0.105, max 0.2"  # linspace(0.2, 0.01): mean 0.105


def test_visuo_frames_png_carries_the_stamp(saved, tmp_path, monkeypatch):
    import host.learn.visuo as visuo

    monkeypatch.setattr(visuo, "save_figure", fileio.save_figure)  # the capturing one

    model = types.SimpleNamespace(dt=0.1, predict=lambda u: np.full((len(u), 8, 8), 0.5, np.float32))
    visuo.save_frames_png(model, np.zeros((12, 2)), np.zeros((12, 8, 8), np.uint8), tmp_path / "f.png", n_times=3,
                          title="validation", robot="six_input_arm", controller="train visuo, 2 epochs, seed 0")
    _stamped(saved[-1], "six_input_arm", "train visuo, 2 epochs, seed 0", "no model")


def test_node_trajectories_plot_carries_the_stamp_and_the_scored_error(saved, tmp_path, monkeypatch):
    from host.experiments import node_experiment as ne

    t = np.arange(0, 3.0, 1 / 15)
    x_d = np.stack([2e-3 * np.cos(t), 2e-3 * np.sin(t), np.zeros_like(t)], 1)
    x_true = x_d + np.stack([1e-4 * np.sin(3 * t), np.zeros_like(t), 5e-5 * np.ones_like(t)], 1)
    off = [1e-5, -2e-5, 0.0]  # the measurement's rest offset: the target is x_d - off in the world
    logs = {("circle", m): ({"t": t, "x": x_true + off, "x_d": x_d + k * 1e-4, "x_true": x_true}, off)
            for k, m in enumerate(ne.MODELS)}
    ne._plot_trajectories(logs, 1.0, tmp_path / "trajectories.png", controller="experiment node --quick seed 0")
    (fig,) = saved
    _stamped(fig, "tendon_arm", "experiment node --quick seed 0", "no model")
    ax = _error_axis(fig, "tracking error (mm)")
    w = t >= 1.0
    for k, ln in enumerate(ax.get_lines()):
        want = 1e3 * np.linalg.norm((x_d + k * 1e-4 - np.asarray(off)) - x_true, axis=1)[w]
        np.testing.assert_array_equal(ln.get_xdata(), t[w])
        np.testing.assert_allclose(ln.get_ydata(), want, rtol=1e-12, atol=0)  # the same sums, another order


def test_node_trajectories_error_is_the_one_run_task_scores(saved, tmp_path):
    """A circle on the analytic plant (no simulator: scored on the measured tip): the plotted
    error's max and RMS are run_task's max_error and rmse_norm."""
    from host.control.node_control import run_task
    from host.experiments import node_experiment as ne
    from host.learn.node import central_jacobian
    from host.loop.node_rig import AnalyticPlant

    def f(u):
        u = np.atleast_2d(u) / 3e-3
        return np.stack([8e-3 * np.sin(u[:, 1]) + 1e-3 * u[:, 0] * u[:, 1], 8e-3 * np.sin(u[:, 2]),
                         -0.1 - 3e-3 * u[:, 0] + 0.6e-3 * (u[:, 1] ** 2 + u[:, 2] ** 2)], axis=1)

    class Exact:
        kind = "exact"

        def predict(self, u):
            x = f(np.asarray(u, float))
            return x[0] if np.ndim(u) == 1 else x

        def jacobian(self, u, x=None):
            return central_jacobian(self.predict, u, 1e-5)

    plant = AnalyticPlant(f, [-5e-3] * 3, [5e-3] * 3, dt=1 / 15)
    r = run_task(Exact(), "circle", plant, radius=4e-3, period_s=6.0, lead_s=1.0, keep_log=True)
    assert r["status"] == "ok" and r["scored_on"] == "measured"
    ne._plot_trajectories({("circle", "node"): (r.pop("log"), r.get("home_meas_error"))}, 1.0, tmp_path / "t.png")
    (ln,) = _error_axis(saved[-1], "tracking error (mm)").get_lines()
    e = np.asarray(ln.get_ydata())
    assert e.max() == pytest.approx(1e3 * r["max_error"], rel=1e-12)
    assert math.sqrt(np.mean(e ** 2)) == pytest.approx(1e3 * r["rmse_norm"], rel=1e-9)  # sums in another order
