"""The hybrid controller of seeds/003 (PCC feedforward + Gaussian-process correction) on the
simulated eight-chamber arm: ``softloop experiment hybrid``. The controller is
:class:`host.control.hybrid.HybridController`, the correction :class:`host.learn.gp.GPCorrection`.

Controller
    Desired configurations ``q* = [phi*, theta*/2, phi*, theta*/2]`` (the paper's Section 4:
    ``theta* = theta1* + theta2*``, ``phi* = phi1* = phi2*``). Feedforward ``tau_F = K_theta q*``
    (eq. 9, the identified per-segment stiffness of :func:`host.learn.pcc.stiffness_load_test`),
    pressures ``P = A^+(q*) tau`` with ``P >= 0`` (:meth:`host.learn.pcc.ActuationMap.pressures`:
    non-negative least squares, then clipped to ``[0, setpoint_max]``). The hybrid adds a
    correction ``tau_L`` on segment 2's bending torque only (the paper: correcting both
    segments corrects the total twice).

Learning (the paper's Section 5.3, Algorithm 1)
    For each training set-point ``theta*`` (a grid over the paths' range) the feedforward plus
    a test torque ``tau_T`` (a grid over ``[-tau_max, tau_max]``) on segment 2, the static total
    bend ``theta`` sensed by the IMUs (complementary filter); the bending plane ``phi*`` of the
    samples cycles over the circle (the paper assumes ``tau_L`` independent of ``phi``).
    :class:`host.learn.gp.GPCorrection`: scikit-learn ``GaussianProcessRegressor`` with ``C * RBF (one length
    scale per input) + WhiteKernel``, ``normalize_y=True``, over the inputs scaled to
    ``[0, 1]`` by the training ranges, ``(theta*, tau_T) -> theta``. At run time, 100 candidates
    ``tau_T`` linearly spaced in ``[-tau_max, tau_max]``, ``tau_L = argmin |theta_p - theta*|``
    (eq. 13). ``tau_max = 0.03 N m``: the paper's range, which on this arm (per-segment stiffness
    ~1.9 N m/rad) is +-0.9 degrees of segment-2 bend, several times the feedforward's error
    here. A query whose ``theta*`` lies outside the training set-points (or ``tau`` outside the
    range) is flagged ``extrapolated`` and counted (issue 7's bad-input rule).

Experiment (:func:`run_hybrid_experiment`)
    Identify (stiffness load test, actuation map), train the GP, then circular tip paths at
    10, 12 and 15 degrees of total bend: ``phi*`` stepping around the circle through ``N``
    discretised configurations per rotation (24 x 2 rotations; quick: 8 x 1), each reached by
    a half-cosine blend of the pressure set-points of 0.4 s and held 0.4 s (the firmware's
    pressure PID makes the pressures, the IMU samples reach the host through the firmware:
    :class:`host.experiments.hybrid_rig.SessionRig`), measured over the last 0.22 s (one
    period of the arm's 4.5 Hz, lightly damped first mode, whose ringing otherwise aliases into
    the IMU tilt): sequential stabilisation (the paper's Section 2), 0.8 s per point (the
    paper: one rotation in 10 s), first with the feedforward alone, then with the hybrid. Per point the true tip (the simulator's, as a motion-capture reference)
    against the PCC tip of ``q*`` and the true total bending angle against ``theta*``; RMS per
    path and controller, the ratio hybrid / feedforward; a markdown table, JSON rows and a box
    plot of the bending angles (the paper's Fig. 12).

Identification modes (``identification=``): ``"model"`` (first, the goal's): the paper's model
taken literally with gravity-free parameters (load and bend tests with the simulator's gravity
off: ``K_theta = E I / L`` within 1 %, ``A`` = the chambers' blocked moment), so the
feedforward's only error is the neglected gravity (A2); ``"bench"``: the paper's bench procedure
with gravity on and IMU sensing, whose fitted gains absorb most of the (nearly linear) pendulum
moment, leaving the feedforward a smaller error (~0.16 deg at 10 deg) for the GP.

What the simulator's mismatch is: the arm is close to PCC (uniform chamber moments, Euler-
Bernoulli segments), so the feedforward's error is mostly gravity (assumption A2): the hanging
arm is a pendulum, whose restoring moment grows with the bend, and the identification (one
chamber, one segment bent at a time) does not see the moment of segment 2's displaced weight on
segment 1 when both bend together; the feedforward therefore undershoots the total bend, more
at larger bends. The GP, trained on the total bend, learns that deficit as a function of
``theta*`` and segment 2 makes it up. Because the correction is on segment 2 only, segment 1's
deficit stays and the tip position is corrected less than the bending angle. At 15 degrees the
hybrid asks some chambers for more than ``setpoint_max`` (1 bar) where a segment's bending
plane lies on one chamber; those points are clipped (counted per row) and keep an error.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path
from typing import Sequence

import numpy as np

from host.fileio import atomic_write_bytes
from host.jsonout import dumps
from host.control.hybrid import HybridController, desired_q
from host.experiments.hybrid_rig import SessionRig
from host.learn.gp import N_CANDIDATES, TAU_MAX_NM, GPCorrection
from host.learn.pcc import forward_kinematics, identify_actuation, stiffness_load_test

__all__ = ["collect_training_data", "run_path", "run_hybrid_experiment", "PATHS_DEG"]

_log = logging.getLogger(__name__)  # progress lines (softloop: info: ...; -q hides them)

PATHS_DEG = (10.0, 12.0, 15.0)


# ----------------------------------------------------------------------------- Algorithm 1


def collect_training_data(rig: SessionRig, ctrl: HybridController, theta_grid_deg: Sequence[float],
                          tau_grid: Sequence[float], phis_deg: Sequence[float] | None = None,
                          move_s: float = 0.4, hold_s: float = 0.4, avg_s: float = 0.22,
                          progress=None) -> dict:
    """Algorithm 1: per ``theta*`` the feedforward plus each ``tau_T`` on segment 2 (swept from
    -tau_max to +tau_max), the sensed total bend. ``phi*`` cycles over ``phis_deg``."""
    phis = list(phis_deg) if phis_deg is not None else [0.0]
    rows = {"theta_star_deg": [], "tau_T": [], "theta_deg": [], "theta_true_deg": [], "phi_deg": []}
    for ti, th in enumerate(theta_grid_deg):
        phi = math.radians(phis[ti % len(phis)])
        q = desired_q(math.radians(th), phi)
        rig.move(ctrl.pressures(q, tau_grid[0]), move_s=0.8, hold_s=0.4)
        for tau in tau_grid:
            m = rig.move(ctrl.pressures(q, tau), move_s=move_s, hold_s=hold_s, avg_s=avg_s)
            rows["theta_star_deg"].append(float(th))
            rows["tau_T"].append(float(tau))
            rows["theta_deg"].append(math.degrees(m["theta_imu"]))
            rows["theta_true_deg"].append(math.degrees(m["theta_true"]))
            rows["phi_deg"].append(math.degrees(phi))
        if progress:
            progress(f"  training theta* = {th:g} deg: {len(tau_grid)} samples")
    return rows


# ----------------------------------------------------------------------------- paths


def run_path(rig: SessionRig, ctrl: HybridController, theta_deg: float, n_points: int, rotations: float,
             use_gp: bool, move_s: float = 0.4, hold_s: float = 0.4, avg_s: float = 0.22) -> dict:
    """A circular tip path at ``theta_deg`` total bend: ``phi*`` steps through ``n_points``
    configurations per rotation; each blended to and held. Per point the errors."""
    th = math.radians(theta_deg)
    n = int(round(n_points * rotations))
    phis = [2 * math.pi * k / n_points for k in range(n)]
    gp = ctrl.gp if use_gp else None
    saved = ctrl.gp
    ctrl.gp = gp
    try:
        P0, _ = ctrl.hybrid(th, phis[0])
        rig.move(P0, move_s=1.0, hold_s=1.0)
        tip_err, th_err, th_true, th_imu, tauL, ext, sat = [], [], [], [], [], 0, 0
        for phi in phis:
            P, info = ctrl.hybrid(th, phi)
            m = rig.move(P, move_s=move_s, hold_s=hold_s, avg_s=avg_s)
            want = forward_kinematics(desired_q(th, phi), rig.lengths)
            tip_err.append(float(np.linalg.norm(m["tip"] - want)))
            th_true.append(math.degrees(m["theta_true"]))
            th_imu.append(math.degrees(m["theta_imu"]))
            th_err.append(th_true[-1] - theta_deg)
            tauL.append(info["tau_L"])
            ext += int(bool(info.get("extrapolated")))
            sat += int(bool(np.any(P >= np.asarray(ctrl.amap.p_max) - 1e-6)))
    finally:
        ctrl.gp = saved
    tip_err = np.array(tip_err)
    th_err = np.array(th_err)
    return {"theta_deg": theta_deg, "controller": "hybrid" if use_gp else "feedforward",
            "n_points": n, "rms_tip_mm": float(np.sqrt(np.mean(tip_err ** 2)) * 1e3),
            "rms_theta_deg": float(np.sqrt(np.mean(th_err ** 2))),
            "mean_theta_err_deg": float(np.mean(th_err)),
            "theta_true_deg": th_true, "theta_imu_deg": th_imu, "tip_err_mm": (tip_err * 1e3).tolist(),
            "tau_L": tauL, "n_extrapolated": ext, "n_saturated": sat}


# ----------------------------------------------------------------------------- experiment


def _box_plot(path: Path, paths: dict, theta_list: Sequence[float], title: str = "", *,
              robot: str = "eight_chamber_arm", controller: str = "hybrid (PCC + GPR) vs feedforward",
              when=None) -> None:
    """PNG: the bending angle reached on each circular path, feedforward against hybrid (box
    plots, the target dashed), and below each path's tip error at each point along the circle
    (mean and max in the legend); stamped (:func:`host.plots.stamp`, no model hash:
    the GP is fitted in the run)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.fileio import save_figure
    from host.plots import error_panel, stamp

    fig, (ax, ae) = plt.subplots(2, 1, figsize=(7, 7.6), height_ratios=[1.1, 1])
    data, pos, labels, colours = [], [], [], []
    for i, th in enumerate(theta_list):
        for j, c in enumerate(("feedforward", "hybrid")):
            data.append(paths[(th, c)]["theta_true_deg"])
            pos.append(3 * i + j + 1)
            labels.append(f"{th:g} deg\n{'FF' if c == 'feedforward' else 'hybrid'}")
            colours.append("#d08050" if c == "feedforward" else "#5080d0")
        ax.hlines(th, 3 * i + 0.5, 3 * i + 2.5, colors="green", linestyles="dashed", linewidth=1)
    bp = ax.boxplot(data, positions=pos, widths=0.7, patch_artist=True)
    for b, c in zip(bp["boxes"], colours):
        b.set_facecolor(c)
    ax.set_xticks(pos)
    ax.set_xticklabels(labels, fontsize=8)
    ax.set_ylabel("tip bending angle theta [deg]")
    ax.set_title("Eight-chamber arm (simulated): feedforward vs hybrid (PCC + GPR)"
                 + (f"\n{title}" if title else ""), fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    for i, th in enumerate(theta_list):
        for c in ("feedforward", "hybrid"):
            e = paths[(th, c)]["tip_err_mm"]
            error_panel(ae, list(range(1, len(e) + 1)), e, f"{th:g} deg {'FF' if c == 'feedforward' else 'hybrid'}",
                        color="#d08050" if c == "feedforward" else "#5080d0", marker=".",
                        alpha=1.0 if i == 0 else 0.6)
    ae.set_ylabel("tip error (mm)")
    ae.set_xlabel("point along the circular path (held, then averaged)")
    ae.set_title("Euclidean tip error at each point of the path", fontsize=9)
    fig.tight_layout()
    stamp(fig, robot=robot, controller=controller, model_hash=None, when=when)
    save_figure(fig, path, dpi=110)


def _identify(rig: SessionRig, mode: str, forces, levels, load_hold: float, id_hold: float, say) -> tuple:
    """``"model"``: the paper's model taken literally, gravity-free parameters (the load and
    bend tests with the simulator's gravity off, bends from the true orientations): ``K_theta``
    = the elastic ``E I / L`` and ``A`` = the chambers' blocked moment, so the feedforward
    neglects gravity exactly as assumption A2. ``"bench"``: the paper's bench procedure with
    gravity on (IMU-sensed bends): the identified gains absorb the pendulum's (linear)
    restoring moment."""
    gravity = mode == "bench"
    # start at rest, straight (pressures 0): re-zero the IMU filters (their yaw, which gravity
    # does not observe, drifts over many moves and would tilt segment 2's relative bend)
    rig.move(np.zeros(rig.n), move_s=0.5, hold_s=1.5)
    rig.sensor.reset_straight()
    say(f"hybrid [{mode}]: stiffness load test (pressures 0, gravity {'on' if gravity else 'off'}, tip forces)")
    stiff = stiffness_load_test(rig, forces, gravity=gravity, hold_s=load_hold)
    K = stiff["K_theta_nm_per_rad"]
    say(f"  K_theta = {K[0]:.4f}, {K[1]:.4f} N m/rad (simulator E I / L = "
        f"{stiff['K_true_nm_per_rad'][0]:.4f}; {100 * stiff['rel_error'][0]:+.1f} %, "
        f"{100 * stiff['rel_error'][1]:+.1f} %)")
    say(f"hybrid [{mode}]: actuation map A(q) (one chamber at a time)")
    amap, act = identify_actuation(rig, K, levels, gravity=gravity, hold_s=id_hold)
    return stiff, amap, act


def run_hybrid_experiment(out_dir, seed: int = 0, quick: bool = False, progress: bool = True,
                          identification: Sequence[str] | None = None) -> dict:
    """Identify, train, run the circular paths with both controllers; write ``hybrid.json``,
    ``hybrid.md`` and ``hybrid_boxplot.png`` under ``out_dir``. Returns ``{"rows", "table",
    "files", "goal", ...}``; each row: identification mode, path deg, RMS tip error (mm) and
    bending-angle error (deg) of the feedforward and the hybrid, their ratios (hybrid / FF),
    GP extrapolations. ``identification``: modes of :func:`_identify` (default ``("model",
    "bench")``, quick ``("model",)``); the goal is judged on the first."""
    t0 = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    say = _log.info if progress else (lambda s: None)

    if quick:
        forces = (0.3, 0.6, 0.9, 1.2)
        levels = (50e3, 100e3)
        theta_grid = [8.0, 11.0, 14.0, 17.0]
        tau_grid = np.linspace(-TAU_MAX_NM, TAU_MAX_NM, 5)
        paths_deg = (10.0,)
        n_points, rotations = 8, 1
        id_hold, load_hold = 0.6, 1.0
        modes = tuple(identification or ("model",))
    else:
        forces = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
        levels = (25e3, 50e3, 75e3, 100e3)
        theta_grid = [8.0, 9.5, 11.0, 12.5, 14.0, 15.5, 17.0]
        tau_grid = np.linspace(-TAU_MAX_NM, TAU_MAX_NM, 11)
        paths_deg = PATHS_DEG
        n_points, rotations = 24, 2
        id_hold, load_hold = 1.0, 1.5
        modes = tuple(identification or ("model", "bench"))
    for m in modes:
        if m not in ("model", "bench"):
            raise ValueError(f"identification mode {m!r}: choose 'model' or 'bench'")

    rows, per_mode, results = [], {}, {}
    with SessionRig(seed=seed) as rig:
        filt = {"alpha": rig.sensor.alpha, "tau_s": rig.sensor.filters[0].tau_s,
                "rate_hz": 1.0 / rig.sensor.filters[0].dt}
        for mode in modes:
            stiff, amap, act = _identify(rig, mode, forces, levels, load_hold, id_hold, say)
            K = stiff["K_theta_nm_per_rad"]
            ctrl = HybridController(K, amap)
            say(f"hybrid [{mode}]: GP training data (Algorithm 1)")
            t_train = time.time()
            train = collect_training_data(rig, ctrl, theta_grid, list(tau_grid),
                                          phis_deg=[0.0, 67.5, 135.0, 202.5, 270.0, 337.5, 45.0],
                                          progress=say)
            gp = GPCorrection(TAU_MAX_NM, N_CANDIDATES, seed=seed)
            t_fit = time.time()
            gp.fit(train["theta_star_deg"], train["tau_T"], train["theta_deg"])
            fit_s = time.time() - t_fit
            ctrl.gp = gp
            train_s = time.time() - t_train
            say(f"  GP kernel: {gp.kernel_text()} (fit {fit_s:.2f} s)")
            for th in paths_deg:
                for use_gp in (False, True):
                    r = run_path(rig, ctrl, th, n_points, rotations, use_gp)
                    r["identification"] = mode
                    results[(mode, th, r["controller"])] = r
                    say(f"hybrid [{mode}]: path {th:g} deg {r['controller']:>11}: RMS tip "
                        f"{r['rms_tip_mm']:.3f} mm, RMS theta {r['rms_theta_deg']:.3f} deg "
                        f"(mean error {r['mean_theta_err_deg']:+.3f})")
            t_pred = time.time()
            for _ in range(20):
                gp.choose(12.0)
            pred_ms = (time.time() - t_pred) / 20 * 1e3
            gp.n_queries -= 20
            per_mode[mode] = {
                "stiffness": stiff, "actuation": act,
                "gp": {"kernel": gp.kernel_text(), "n_train": len(train["tau_T"]),
                       "theta_range_deg": list(gp.theta_range), "tau_max_nm": gp.tau_max,
                       "n_candidates": gp.n_candidates, "fit_s": fit_s, "predict_ms": pred_ms,
                       "n_queries": gp.n_queries, "n_extrapolated": gp.n_extrapolated,
                       "train_collect_s": train_s, "fit_warnings": gp.fit_warnings},
                "training": train,
            }
            for th in paths_deg:
                ff, hy = results[(mode, th, "feedforward")], results[(mode, th, "hybrid")]
                rows.append({
                    "identification": mode, "path_deg": th,
                    "rms_tip_ff_mm": ff["rms_tip_mm"], "rms_tip_hybrid_mm": hy["rms_tip_mm"],
                    "ratio_tip": hy["rms_tip_mm"] / ff["rms_tip_mm"],
                    "rms_theta_ff_deg": ff["rms_theta_deg"], "rms_theta_hybrid_deg": hy["rms_theta_deg"],
                    "ratio_theta": hy["rms_theta_deg"] / ff["rms_theta_deg"],
                    "mean_theta_err_ff_deg": ff["mean_theta_err_deg"],
                    "mean_theta_err_hybrid_deg": hy["mean_theta_err_deg"],
                    "tau_L_mean_nm": float(np.mean(hy["tau_L"])),
                    "n_points": hy["n_points"], "gp_extrapolated": hy["n_extrapolated"],
                    "saturated_points_ff": ff["n_saturated"], "saturated_points_hybrid": hy["n_saturated"],
                })

    head = ("| identification | path [deg] | RMS tip FF [mm] | RMS tip hybrid [mm] | ratio tip | "
            "RMS theta FF [deg] | RMS theta hybrid [deg] | ratio theta | GP extrapolated |")
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        lines.append(f"| {r['identification']} | {r['path_deg']:g} | {r['rms_tip_ff_mm']:.3f} | "
                     f"{r['rms_tip_hybrid_mm']:.3f} | {r['ratio_tip']:.2f} | {r['rms_theta_ff_deg']:.3f} | "
                     f"{r['rms_theta_hybrid_deg']:.3f} | {r['ratio_theta']:.2f} | {r['gp_extrapolated']} |")
    table = "\n".join(lines)
    goal_row = next((r for r in rows if r["path_deg"] == 10.0 and r["identification"] == modes[0]), None)
    goal = None
    if goal_row is not None:
        goal = {"rule": "hybrid RMS <= 0.6 x feedforward RMS at 10 deg", "metric": "bending angle (the paper's Fig. 11)",
                "identification": modes[0],
                "ratio_theta": goal_row["ratio_theta"], "ratio_tip": goal_row["ratio_tip"],
                "met_theta": goal_row["ratio_theta"] <= 0.6, "met_tip": goal_row["ratio_tip"] <= 0.6}
    files = {"json": str(out / "hybrid.json"), "table": str(out / "hybrid.md"),
             "boxplot": str(out / "hybrid_boxplot.png")}
    _box_plot(Path(files["boxplot"]), {(th, c): results[(modes[0], th, c)] for th in paths_deg
                                       for c in ("feedforward", "hybrid")}, paths_deg,
              title=f"identification: {modes[0]}",
              controller=f"hybrid (PCC + GPR) vs feedforward, identification {modes[0]}, "
                         f"experiment hybrid{' --quick' if quick else ''} seed {seed}")
    res = {
        "experiment": "hybrid", "seed": seed, "quick": quick, "rows": rows, "table": table,
        "goal": goal, "files": files, "filter": filt, "identification": per_mode,
        "paths": [results[(m, th, c)] for m in modes for th in paths_deg for c in ("feedforward", "hybrid")],
        "run_s": time.time() - t0,
    }
    md = ["# Hybrid (PCC feedforward + GPR) on the simulated eight-chamber arm", "",
          f"seed {seed}, quick {quick}, {n_points} points per rotation x {rotations} rotations, "
          f"run {res['run_s']:.1f} s", ""]
    for m in modes:
        st = per_mode[m]["stiffness"]
        md.append(f"- {m}: K_theta {st['K_theta_nm_per_rad'][0]:.4f}, {st['K_theta_nm_per_rad'][1]:.4f} "
                  f"N m/rad (true E I / L {st['K_true_nm_per_rad'][0]:.4f}); GP "
                  f"{per_mode[m]['gp']['n_train']} samples, kernel `{per_mode[m]['gp']['kernel']}`")
    md += ["", table, ""]
    if goal:
        md.append(f"Goal (hybrid <= 0.6 x FF at 10 deg, {goal['identification']}): bending angle ratio "
                  f"{goal['ratio_theta']:.2f} ({'met' if goal['met_theta'] else 'not met'}; the paper's metric, "
                  f"its Fig. 11: RMS error of the bending angle), tip ratio "
                  f"{goal['ratio_tip']:.2f} ({'met' if goal['met_tip'] else 'not met'}).")
    atomic_write_bytes(Path(files["table"]), ("\n".join(md) + "\n").encode())
    atomic_write_bytes(Path(files["json"]), dumps(res, indent=1).encode())
    say(table)
    return res
