"""The Neural-ODE paper's experiments (seeds/002, Tables II-IV) on the simulated tendon arm.

``run_node_experiment(out_dir, seed=0, quick=False, progress=True, loop=None, feedback=None,
period_s=None) -> dict``:

1. demonstrations from the simulated arm through the firmware
   (:func:`host.loop.node_rig.collect_demonstrations` on a :class:`~host.loop.node_rig.NodeRig`:
   fw_emu in lockstep, the rods' set-points on slow random input trajectories within +-3 mm, the
   firmware's motor position PID moving the rods, 15 Hz samples of the inputs the rods reached,
   the mocap and, for the 25 training points, the camera; full 3000 samples, quick 240);
2. models: the NODE from exactly 25 points (full: camera / ArUco tips, as the paper; quick:
   mocap tips and fewer iterations), the FNN and the NARX baselines by MSE on the whole record
   (mocap tips);
3. each model in the same Jacobian controller and loop, at 15 Hz: by default (``loop =
   "firmware"``) :class:`~host.loop.node_rig.FirmwareLoop`, HIL through the firmware
   (fw_emu in lockstep with the simulator; the firmware's motor position PID drives the rods);
   ``loop="kinematic"`` (quick's default) the :class:`~host.loop.node_rig.KinematicLoop`, the
   quasi-static reference, through the firmware too: each control step's rod set-points are
   sent, the motor PID moves the rods and the rig waits until the reported rod positions have
   settled before the tip is measured (the lockstep clock runs as long as that takes; the mean
   and longest settle per step are in the config, ``kinematic_settle_s``).
   Feedback (``feedback``): ``"split"`` by default (``FEEDBACK_SPLIT``): the camera's ArUco tip
   for Table II (static targets) and Table IV (seen / unseen), the mocap for Table III and
   III-b: a frame costs ~0.13-0.2 s to render, ~2-3 s per simulated second at 15 Hz (one
   full run on a loaded 2-core machine: 3.2 s of wall per simulated second with the camera,
   0.7 s with the mocap; 37 min in all with the split, ~1.2 h estimated with the camera on
   every task; the demonstrations through the firmware add ~1 s of wall per simulated second,
   ~200 s simulated for the full 3000 samples); ``"camera"`` /
   ``"mocap"`` for every table. Errors are scored on the TRUE tip (the simulator's), the
   feedback's own error vs the true tip is in each row (``meas_*``, "cam err").

   - Table II: the nine static targets (``STATIC_TARGETS``, across the workspace: four at
     15 mm, beyond the demonstration region), 10 s each: SSE, its deviation over the targets,
     settling time, per axis;
   - Table III: circle, square, eight, triangle, helix (``TASK_DEFAULTS``: the paper's sizes
     scaled to this arm, x-y 0.5 and z 0.4, see host/control/node_control.py), period
     ``PERIOD_S`` = 30 s after a 5 s lead-in: RMSE and deviation per axis; Table III-b: the eight
     with 0, 5, 15, 25 g at the tip (``loop.sim.apply_tip_force(0, 0, -m g)``; 0 g is Table
     III's eight when the feedback is the same);
   - Table IV: seen (a 1.25 mm square inside the demonstration region: the paper's 2.5 mm
     scaled) vs unseen (the paper's square helix: side 30 mm, pitch 4 mm). The paper's unseen
     square helix (side 40 mm, pitch 10 mm) spans "the entire feasible kinematic space"; scaled
     like the rest (side 20 mm, corners at +-10 mm) it would lie inside this arm's demonstration
     region (+-11.5 mm: the paper's +-3 mm rod range covers 60 % of this arm's bending reach,
     "very small" a part of the paper's), i.e. be a seen task for the FNN and NARX. So its side
     spans this workspace to 80 % of the reach (+-15 mm, as Table III's largest tasks) and its
     pitch is scaled (10 mm x 0.4). It is run even where a model's reachability check calls it
     unreachable (``chase_unreachable``), so that losing control is measured, not assumed.

   Trajectory speeds: the firmware's motors move a rod at ~2.5 mm/s at most (~9.5 mm/s of
   tip); at 30 s the tasks' peak tip speeds are 3-5 mm/s and the measured speed-dependent
   error stays ~0.05 mm (see node_control's docstring); the paper's own period (its eight:
   100 s) would make a full run ~1.5 h: pass ``period_s=100`` for it.

   Tip loads barely load this arm (its rods are stiff, 2e4 N/m each; 25 g sags the tip
   3 um through the firmware), so Table III-b's rows stay within a few um of the unloaded eight.

Every row has ``status`` (``run_task``'s: ok / unreachable / saturated) and ``lost_control``
(measured on the true tip: saturated, non-finite, or the error's RMS norm above ``LOST_RMSE_M``
or its maximum above ``LOST_MAX_M``); the goal check (``_goal``) is computed from the unseen
rows. ``node.md`` (one markdown table per paper table and the goal check) and ``node.json``
(the rows) are written atomically into ``out_dir``. The HIL session is closed (fw_emu stopped)
when the run ends, also when a task fails (a firmware fault raises ``SoftLoopError``).
"""

from __future__ import annotations

import logging
import math
import sys
import time
from pathlib import Path

from host.fileio import atomic_write_text
from host.jsonout import dumps

from host.control.node_control import SCALE_XY, SCALE_Z

__all__ = ["run_node_experiment", "LOST_RMSE_M", "LOST_MAX_M", "LOADS_G", "SEEN", "UNSEEN", "PERIOD_S",
           "FEEDBACK_SPLIT", "Z_OFFSET_M", "LOOPS", "FEEDBACKS"]

_log = logging.getLogger(__name__)  # progress lines (softloop: info: ...; -q hides them)

LOST_RMSE_M = 2e-3          # RMS tracking error above this: control lost
LOST_MAX_M = 6e-3           # or a peak error above this
LOADS_G = (0, 5, 15, 25)    # the paper: 5, 15, 25 g on the eight (0 g: the reference)
G = 9.81
RATE_HZ = 15.0              # the control (and camera) rate: the paper's 15 Hz
PERIOD_S = 30.0             # every trajectory's period (see the module docstring)
LEAD_S = 5.0                # to reach a trajectory's start point before its period is scored
STATIC_S = 10.0             # each static target's run (the paper's settling times: 3.7-6.5 s)
#: paper: a 2.5 mm square inside the demonstration region, scaled like the other tasks
SEEN = ("square", {"side": 2.5e-3 * SCALE_XY})
#: paper: a square helix, side 40 mm, pitch 10 mm, across the whole feasible space; here its side
#: spans the workspace to 80 % of the reach (+-15 mm, beyond the demonstration region's +-11.5 mm),
#: the pitch scaled by SCALE_Z (see the module docstring: strictly scaled, side 20 mm, it would lie
#: inside the demonstration region)
UNSEEN = ("square_helix", {"side": 30e-3, "pitch": 10e-3 * SCALE_Z})
#: z offset of a task's centre (m, up): the tip rises ~1.6 mm when bent 15 mm, so the helices are
#: centred in the z band the extension reaches at their radius
Z_OFFSET_M = {"helix": 1.6e-3, "square_helix": 1.5e-3}
#: feedback per table by default: the camera (ArUco, ~0.13-0.17 s a frame to render) where the
#: paper's claims are (Table II static targets, Table IV seen / unseen), mocap for Table III and
#: III-b, which keeps a full run near 30 min (the camera everywhere: ~1 h)
FEEDBACK_SPLIT = {"II": "camera", "III": "mocap", "III-load": "mocap", "IV": "camera"}
MODELS = ("node", "fnn", "narx")
AXES = "xyz"


def _fin(v):
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _mm(v):
    f = _fin(v)
    return None if f is None else f * 1e3


def _lost(r: dict) -> bool:
    if r.get("status") == "saturated" or r.get("saturated"):
        return True
    if "rmse" in r:
        vals = list(r["rmse"]) + [r.get("rmse_norm"), r.get("max_error")]
        if not all(_fin(v) is not None for v in vals):
            return True
        return r["rmse_norm"] > LOST_RMSE_M or r["max_error"] > LOST_MAX_M
    if "sse" in r:
        if not all(_fin(v) is not None for v in r["sse"]):
            return True
        return r.get("sse_norm", 0.0) > LOST_RMSE_M
    return False       # not run (unreachable): not a loss of control, reported as unreachable


def _meas_cols(r: dict) -> dict:
    """The measurement's error (camera or mocap vs the true tip, less its offset at rest)."""
    out = {"feedback": r.get("feedback"), "scored_on": r.get("scored_on")}
    rms = r.get("meas_error_rms")
    mean = r.get("meas_error_mean")
    for i, a in enumerate(AXES):
        out[f"meas_rms_{a}_mm"] = _mm(rms[i]) if rms else None
        out[f"meas_bias_{a}_mm"] = _mm(mean[i]) if mean else None
    out["meas_rms_mm"] = _mm(sum(v * v for v in rms) ** 0.5) if rms else None
    out["meas_max_mm"] = _mm(r.get("meas_error_max"))
    off = r.get("home_meas_error")
    out["home_meas_offset_mm"] = [_mm(v) for v in off] if off else None
    out["missed_frames"] = r.get("missed_frames")
    return out


def _traj_row(table: str, task: str, model: str, r: dict, **extra) -> dict:
    ran = "rmse" in r
    row = {"table": table, "task": task, "model": model, "status": r["status"], "ran": ran,
           "lost_control": _lost(r) if ran else None, "model_reachable": bool(r["reachable"]),
           "reach_residual_mm": _mm(r["reach_residual_m"]), "outside_demo": bool(r["outside_demo"]),
           "damped_events": int(r["damped_events"]), "saturated_steps": int(r["saturated_steps"])}
    for i, a in enumerate(AXES):
        row[f"rmse_{a}_mm"] = _mm(r["rmse"][i]) if ran else None
        row[f"sigma_{a}_mm"] = _mm(r["sigma"][i]) if ran else None
    row["rmse_norm_mm"] = _mm(r.get("rmse_norm")) if ran else None
    row["max_error_mm"] = _mm(r.get("max_error")) if ran else None
    row["rmse_norm_meas_mm"] = _mm(r.get("rmse_norm_meas")) if ran else None
    row.update(_meas_cols(r) if ran else {"feedback": r.get("feedback")})
    row.update(extra)
    return row


def _static_row(model: str, agg: dict, feedback: str | None = None) -> dict:
    runs = agg["runs"]
    n_ok = sum(r["status"] == "ok" for r in runs)
    status = "ok" if n_ok == len(runs) else ("saturated" if agg["n_saturated"] else "unreachable")
    row = {"table": "II", "task": f"static ({len(runs)} targets)", "model": model, "status": status,
           "ran": agg["n_run"] > 0, "n_targets": len(runs), "n_ok": n_ok, "n_unreachable": agg["n_unreachable"],
           "n_saturated": agg["n_saturated"],
           "lost_control": any(_lost(r) for r in runs if "sse" in r) if agg["n_run"] else None,
           "feedback": feedback}
    for i, a in enumerate(AXES):
        row[f"sse_{a}_mm"] = _mm(agg["sse"][i]) if "sse" in agg else None
        row[f"sigma_{a}_mm"] = _mm(agg["sigma"][i]) if "sigma" in agg else None
        row[f"settling_{a}_s"] = _fin(agg["settling_s"][i]) if "settling_s" in agg else None
    done = [r for r in runs if "sse" in r]
    row["sse_norm_mm"] = _mm(sum(r["sse_norm"] for r in done) / len(done)) if done else None
    meas = [r["meas_error_rms"] for r in done if r.get("meas_error_rms")]
    # the measurement's error over the targets' windows: RMS over the targets, per axis
    for i, a in enumerate(AXES):
        row[f"meas_rms_{a}_mm"] = _mm((sum(m[i] ** 2 for m in meas) / len(meas)) ** 0.5) if meas else None
    row["meas_rms_mm"] = _mm((sum(sum(v * v for v in m) for m in meas) / len(meas)) ** 0.5) if meas else None
    row["meas_max_mm"] = _mm(max(r["meas_error_max"] for r in done if "meas_error_max" in r)) \
        if any("meas_error_max" in r for r in done) else None
    row["scored_on"] = done[0].get("scored_on") if done else None
    return row


def _static_target_rows(model: str, agg: dict) -> list[dict]:
    out = []
    for k, r in enumerate(agg["runs"]):
        row = {"table": "II-targets", "task": f"static #{k + 1}", "model": model, "status": r["status"],
               "ran": "sse" in r, "lost_control": _lost(r) if "sse" in r else None,
               "reach_residual_mm": _mm(r["reach_residual_m"]), "outside_demo": bool(r["outside_demo"]),
               "target_mm": [_mm(v) for v in r["target"]] if "target" in r else None}
        for i, a in enumerate(AXES):
            row[f"sse_{a}_mm"] = _mm(r["sse"][i]) if "sse" in r else None
            row[f"settling_{a}_s"] = _fin(r["settling_s"][i]) if "sse" in r else None
        if "sse" in r:
            row.update(_meas_cols(r))
        out.append(row)
    return out


def _fmt3(row: dict, key: str) -> str:
    vals = [row.get(f"{key}_{a}_mm") for a in AXES]
    return "-" if any(v is None for v in vals) else "/".join(f"{v:.3f}" for v in vals)


def _f(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


def _g(v):
    return "-" if v is None else f"{v:.3g}"


def _status_cell(row):
    s = row["status"]
    if s == "unreachable" and row.get("ran"):
        s = "ran, model check: unreachable"     # the unseen task, chased to measure control
    if row.get("lost_control"):
        s += ", LOST CONTROL"
    return s


def _md_table(header: list[str], lines: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(x) + " |" for x in lines]
    return "\n".join(out)


def _markdown(res: dict) -> str:
    rows = res["rows"]
    cfg = res["config"]
    plan = cfg["feedback_per_table"]
    st = cfg.get("kinematic_settle_s")
    motors = cfg.get("motors", "serial-socket")
    if motors.startswith("epos4"):  # --drives: the rods on CiA 402 drives, no firmware
        loop_txt = (f"CiA 402 drives ({motors}: EPOS4 profile position over CANopen, each drive's own position "
                    f"loop moving its rod, no firmware; "
                    + ("the controller running while the rods move)" if cfg["loop"] == "firmware" else
                       "each step settled before the tip is measured)"))
    else:
        loop_txt = None
    loop_txt = loop_txt or ("firmware loop (HIL: fw_emu in lockstep with the simulator, the firmware's motor position "
                "PID driving the rods)" if cfg["loop"] == "firmware" else
                "kinematic (quasi-static) loop through the firmware (fw_emu in lockstep with the simulator: "
                "each step's rod set-points sent, the motor position PID moving the rods, the tip measured "
                "once the reported rod positions settled"
                + (f"; {st['steps']} steps, settle {st['mean']:.3f} s mean, {st['max']:.2f} s longest, "
                   f"{st['simulated_s']:.0f} s simulated" if st else "") + ")")
    sizes = cfg["task_sizes_m"]

    def mm(v):
        return f"{v * 1e3:g}"

    z_txt = ", ".join(f"{k.replace('_', ' ')} +{mm(v)} mm" for k, v in cfg["z_offset_m"].items())
    size_txt = "; ".join(f"{t} " + ", ".join(f"{k} {mm(v)} mm" for k, v in kw.items()) for t, kw in sizes.items())
    md = ["# Neural-ODE control experiments (seeds/002, Tables II-IV) on the simulated tendon arm", "",
          f"Mode: {'quick' if cfg['quick'] else 'full'}, seed {cfg['seed']}; {cfg['n_demo']} demonstration "
          f"samples through the firmware (set-points within +-3 mm, the paper's; the inputs the rods reached, "
          f"RMS {cfg.get('demo_lag_rms_mm', float('nan')):.3f} mm behind the set-points); NODE from {cfg['node_points']} {cfg['node_tip']} points "
          f"({cfg['node_iterations']} iterations), FNN / NARX on the whole record (mocap tips, "
          f"{cfg['mlp_iterations']} iterations).",
          "",
          f"Loop: {loop_txt}, {cfg['rate_hz']:g} Hz. Feedback per table: "
          + ", ".join(f"{t} {f}" for t, f in plan.items())
          + " (camera = the simulated camera's ArUco tip, as the paper). Errors are scored on the TRUE tip "
          "(the simulator's) against the target (the rest tip + the task), in mm, times in s; 'cam err' is the "
          "feedback's own RMS error vs the true tip (less its constant offset at rest; for the mocap, exact, "
          "only its sample's age: 100 Hz samples, up to 10 ms old in the firmware loop).",
          "",
          f"Task sizes: the paper's times {cfg['scale_xy']:g} in x-y and {cfg['scale_z']:g} in z (its largest "
          f"tasks, +-30 mm in x-y and +-10 mm in z, taken as 80 % of its reach, mapped to 80 % of this arm's "
          f"+-19 mm bending and +-5 mm extension reach): {size_txt}; period {cfg['trajectory_period_s']:g} s each "
          f"after a {cfg['lead_s']:g} s lead-in; helices centred {z_txt} in z (the tip rises as it bends). "
          f"Static targets: {len(cfg['static_offsets_m'])} (offsets from the rest tip, mm: "
          + ", ".join("(" + ", ".join(f"{v * 1e3:g}" for v in o) + ")" for o in cfg["static_offsets_m"])
          + f"), {cfg['static_duration_s']:g} s each.",
          "",
          f"status: ok / unreachable (the model's reachability check refused the target: not run, "
          f"except the unseen task of Table IV) / saturated (an input held at its limit while the error stopped "
          f"shrinking); LOST CONTROL: measured (true-tip) RMS error > {LOST_RMSE_M * 1e3:g} mm or peak "
          f"> {LOST_MAX_M * 1e3:g} mm or saturated.", ""]
    md += ["## Table II: static targets", "",
           f"Feedback: {plan['II']}. SSE: mean |error| over each target's last 2 s, averaged over the targets; "
           f"σ: its deviation over the targets; ST: settling time (5 % band, at least 0.5 mm).", ""]
    lines = []
    for r in (r for r in rows if r["table"] == "II"):
        lines.append([r["model"].upper(), _status_cell(r), f"{r['n_ok']}/{r['n_targets']}", str(r["n_unreachable"]),
                      str(r["n_saturated"])] + [_g(r[f"sse_{a}_mm"]) for a in AXES]
                     + [_g(r[f"sigma_{a}_mm"]) for a in AXES] + [_f(r[f"settling_{a}_s"], 2) for a in AXES]
                     + [_f(r.get("meas_rms_mm"))])
    md += [_md_table(["model", "status", "ok", "unreachable", "saturated", "SSE x", "SSE y", "SSE z",
                      "σ x", "σ y", "σ z", "ST x", "ST y", "ST z", "cam err"], lines), ""]

    def traj_table(pred, first):
        lines = []
        for r in (r for r in rows if pred(r)):
            lines.append([first(r), r["model"].upper(), _status_cell(r)]
                         + [_f(r[f"rmse_{a}_mm"]) for a in AXES] + [_f(r[f"sigma_{a}_mm"]) for a in AXES]
                         + [_f(r["max_error_mm"]), _f(r.get("meas_rms_mm")), "yes" if r["outside_demo"] else "no"])
        return _md_table(["task", "model", "status", "RMSE x", "RMSE y", "RMSE z", "σ x", "σ y", "σ z",
                          "max err", "cam err", "outside demo"], lines)

    md += ["## Table III: trajectory tracking", "", f"Feedback: {plan['III']}.", "",
           traj_table(lambda r: r["table"] == "III", lambda r: r["task"]), ""]
    md += ["## Table III-b: figure eight with tip loads", "",
           f"Feedback: {plan['III-load']}. The eight about the unloaded rest tip (the load's sag is the "
           f"controller's to take out); 0 g is Table III's eight where the feedback is the same.", "",
           traj_table(lambda r: r["table"] == "III-load", lambda r: f"eight, {r['load_g']:g} g"), ""]
    seen_kw = ", ".join(f"{k} {mm(v)} mm" for k, v in cfg["seen"][1].items())
    unseen_kw = ", ".join(f"{k} {mm(v)} mm" for k, v in cfg["unseen"][1].items())
    md += ["## Table IV: seen vs unseen", "",
           f"Feedback: {plan['IV']}. seen: {cfg['seen'][0]} ({seen_kw}; the paper's 2.5 mm x {cfg['scale_xy']:g}), "
           f"inside the demonstration region; unseen: {cfg['unseen'][0].replace('_', ' ')} ({unseen_kw}; the "
           f"paper's: side 40 mm, pitch 10 mm), across the workspace beyond the demonstration region (+-11.5 mm), "
           f"run even where the model's reachability check refuses it.", "",
           traj_table(lambda r: r["table"] == "IV", lambda r: r["task"]), ""]
    md += ["## Goal check", "", res["goal"], ""]
    trained_on = res.get("models_info", {}).get("node", {}).get("device")
    md += [f"Timings (s): {res['timings_s']}; camera frames: {cfg.get('camera_frames', 0)} "
           f"({cfg.get('camera_missed_frames', 0)} missed the marker)"
           + (f"; models trained on {trained_on}" if trained_on else "") + ".", ""]
    return "\n".join(md)


def _goal(rows: list[dict]) -> tuple[str, dict]:
    un = {r["model"]: r for r in rows if r["table"] == "IV" and r["task"].startswith("unseen")}
    lost = [m for m in MODELS if m in un and un[m]["lost_control"]]
    kept = [m for m in MODELS if m in un and not un[m]["lost_control"]]

    def desc(m):
        r = un[m]
        e = "-" if r["rmse_norm_mm"] is None else f"{r['rmse_norm_mm']:.2f} mm RMS, peak {r['max_error_mm']:.2f} mm"
        return f"{m.upper()} ({r['status']}, {e}, model reachability check: " \
               f"{'reachable' if r['model_reachable'] else 'unreachable'})"

    node_ok = "node" in kept
    base_lost = [m for m in ("fnn", "narx") if m in lost]
    if node_ok and len(base_lost) == 2:
        verdict = ("Goal MET: the Neural-ODE controller stays controllable on the unseen task where the FNN "
                   "and NARX lose it.")
    elif not node_ok:
        verdict = "Goal NOT MET: the Neural-ODE controller lost control on the unseen task."
    else:
        keep_b = [m.upper() for m in ("fnn", "narx") if m not in base_lost]
        verdict = (f"Goal NOT MET as stated: the NODE stayed controllable, but {' and '.join(keep_b)} did not lose "
                   f"control on the unseen task (measured).")
    spec = f"{UNSEEN[0].replace('_', ' ')} " + ", ".join(f"{k} {v * 1e3:g} mm" for k, v in UNSEEN[1].items())
    fb = sorted({str(un[m].get("feedback")) for m in un})
    line = (f"Unseen task ({spec}; {'/'.join(fb)} feedback, scored on the true tip): models that lost control "
            f"(measured): "
            f"{', '.join(m.upper() for m in lost) or 'none'}; stayed controllable: "
            f"{', '.join(m.upper() for m in kept) or 'none'}. {verdict} Details: "
            + "; ".join(desc(m) for m in MODELS if m in un) + ".")
    return line, {"lost": lost, "kept": kept, "met": bool(node_ok and len(base_lost) == 2)}


LOOPS = ("firmware", "kinematic")
FEEDBACKS = ("split", "camera", "mocap")


def _feedback_plan(feedback: str) -> dict:
    if feedback == "split":
        return dict(FEEDBACK_SPLIT)
    return {t: feedback for t in FEEDBACK_SPLIT}


def _scored_error(log: dict, home_meas_error):
    """|error| (m) at each step of a run_task log, as run_task scores it: against the true tip
    (the target less the measurement's rest offset) where the log has it, else the measured tip."""
    import numpy as np

    if log.get("x_true") is not None and home_meas_error is not None:
        e = (log["x_d"] - np.asarray(home_meas_error, float)) - log["x_true"]
    else:
        e = log["x_d"] - log["x"]
    return np.linalg.norm(e, axis=1)


def _plot_trajectories(logs: dict, lead_s: float, path: Path, *, robot: str = "tendon_arm",
                       controller: str = "experiment node", model_hash=None, when=None) -> Path:
    """PNG of Table III's trajectories: per task, the tip path in x-y (the target dashed, each
    model's true tip) and each model's tracking error against time over the scored period (after
    ``lead_s``; mean and max in the legend: the table's ``max_error``). ``logs``: (task, model) ->
    (run_task's log, its ``home_meas_error``). Stamped (:func:`host.plots.stamp`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from host.fileio import save_figure
    from host.plots import error_panel, stamp

    tasks = list(dict.fromkeys(t for t, _ in logs))
    fig, axes = plt.subplots(max(1, len(tasks)), 2, figsize=(11, 3.4 * max(1, len(tasks))), squeeze=False,
                             width_ratios=[1, 2.2], constrained_layout=True)
    for i, task in enumerate(tasks):
        ap, ae = axes[i]
        drawn_target = False
        for j, m in enumerate(MODELS):
            if (task, m) not in logs or logs[(task, m)][0] is None:
                continue
            log, off = logs[(task, m)]
            w = log["t"] >= lead_s
            tip = log["x_true"] if log.get("x_true") is not None else log["x"]
            if not drawn_target:
                tgt = log["x_d"] - (np.asarray(off, float) if log.get("x_true") is not None and off is not None else 0.0)
                ap.plot(1e3 * tgt[w, 0], 1e3 * tgt[w, 1], "k--", lw=1.4, label="target", zorder=3)
                drawn_target = True
            ap.plot(1e3 * tip[w, 0], 1e3 * tip[w, 1], lw=1, color=f"C{j}", label=m)
            error_panel(ae, log["t"][w], 1e3 * _scored_error(log, off)[w], m, color=f"C{j}")
        ap.set_aspect("equal", adjustable="datalim")
        ap.set_xlabel("tip x (mm)")
        ap.set_ylabel("tip y (mm)")
        ap.set_title(f"{task}: tip path over the scored period", fontsize=9)
        ap.legend(fontsize=7)
        ae.set_xlabel(f"time (s; the period scored after the {lead_s:g} s lead)")
        ae.set_title(f"{task}: |target - tip| against time", fontsize=9)
    stamp(fig, robot=robot, controller=controller, model_hash=model_hash, when=when)
    return save_figure(fig, path, dpi=100)


def run_node_experiment(out_dir, seed: int = 0, quick: bool = False, progress: bool = True,
                        loop: str | None = None, feedback: str | None = None,
                        period_s: float | None = None, device: str = "auto") -> dict:
    """Run the experiments (see the module docstring); write ``node.md``, ``node.json`` and
    ``trajectories.png`` (Table III's paths and tracking errors, :func:`_plot_trajectories`) into
    ``out_dir``; return ``{"rows", "static_targets", "goal", "goal_check", "timings_s",
    "config", "models_info", "paths"}``.

    ``loop``: ``"firmware"`` (:class:`FirmwareLoop`, HIL through fw_emu; the default) or
    ``"kinematic"`` (:class:`KinematicLoop`; the default of ``quick``). ``feedback``:
    ``"split"`` (the default: ``FEEDBACK_SPLIT``, camera for Tables II and IV, mocap for III
    and III-b; quick: mocap everywhere), ``"camera"`` or ``"mocap"`` for every table.
    ``period_s``: the trajectories' period (default ``PERIOD_S``; quick 6 s). ``device``: where
    torch trains the three models ("auto": a CUDA GPU where torch sees one, else the CPU; "cpu";
    "cuda"); the device used is in ``models_info`` (``device``) and said in the progress."""
    import numpy as np
    import torch

    from host.control.node_control import STATIC_TARGETS, TASK_DEFAULTS, run_static_targets, run_task
    from host.errors import SoftLoopError
    from host.learn.node import MLPConfig, NodeConfig, pick_indices, train_fnn, train_narx, train_node, training_points
    from host.loop.node_rig import MOTOR_LINK, FirmwareLoop, KinematicLoop, NodeRig, collect_demonstrations

    loop_kind = loop if loop is not None else ("kinematic" if quick else "firmware")
    if loop_kind not in LOOPS:
        raise SoftLoopError(f"loop {loop!r}: use one of {', '.join(LOOPS)}")
    fb = feedback if feedback is not None else ("mocap" if quick else "split")
    if fb not in FEEDBACKS:
        raise SoftLoopError(f"feedback {feedback!r}: use one of {', '.join(FEEDBACKS)}")
    plan = _feedback_plan(fb)
    if period_s is not None and not (isinstance(period_s, (int, float)) and math.isfinite(period_s)
                                     and period_s > 0):
        raise SoftLoopError(f"period_s must be a positive number of seconds, got {period_s!r}")
    use_camera = "camera" in plan.values()
    from host.learn.devices import resolve_device

    resolve_device(device)  # a GPU asked for where there is none: refused before the demonstrations

    torch.set_num_threads(1)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    timings: dict[str, float] = {}

    def say(msg):
        if progress:
            _log.info(f"[node-exp {time.perf_counter() - t_all:6.1f}s] {msg}")

    if quick:
        n_demo, tip = 240, "mocap"
        ncfg = NodeConfig(iterations=250, step_size=0.5, lr=3e-3, seed=seed)
        mcfg = dict(iterations=600, seed=seed)
        static_offsets = [STATIC_TARGETS[5]]
        static_s = 4.0
        tasks = ["circle"]
        loads = (25,)
        period, lead = (6.0 if period_s is None else float(period_s)), 1.5
    else:
        n_demo, tip = 3000, "camera"
        ncfg = NodeConfig(seed=seed)
        mcfg = dict(iterations=4000, seed=seed)
        static_offsets = list(STATIC_TARGETS)
        static_s = STATIC_S
        tasks = ["circle", "square", "eight", "triangle", "helix"]
        loads = LOADS_G
        period, lead = (PERIOD_S if period_s is None else float(period_s)), LEAD_S

    t0 = time.perf_counter()
    cam_idx = pick_indices(n_demo, 25, seed=seed + 1) if tip == "camera" else None
    motors = MOTOR_LINK.get()
    drives = motors.startswith("epos4")
    say(f"collecting {n_demo} demonstration samples "
        + ("on the CiA 402 drives (" + motors + ")" if drives else "through the firmware (fw_emu in lockstep)"))
    with NodeRig("tendon_arm", seed=seed, camera=(tip == "camera")) as rig:
        demo = collect_demonstrations(rig, n_demo, seed=seed, camera_idx=cam_idx)
    timings["demonstrations"] = time.perf_counter() - t0
    # how far the rods were behind their set-points at the samples (the motors' speed limit)
    lag_mm = float(np.sqrt(np.mean(np.sum((demo.u - demo.u_setpoint) ** 2, axis=1)))) * 1e3

    t0 = time.perf_counter()
    pts = training_points(demo, 25, tip=tip, seed=seed + 1)
    node, ninfo = train_node(pts, ncfg, device=device)
    say(f"NODE trained on {ninfo['device']} ({ninfo['train_rmse_m'] * 1e3:.3f} mm train RMSE)")
    fnn, finfo = train_fnn(demo, MLPConfig(**mcfg), device=device)
    narx, rinfo = train_narx(demo, MLPConfig(x_noise_m=3e-4, **mcfg), device=device)
    timings["training"] = time.perf_counter() - t0
    models = {"node": node, "fnn": fnn, "narx": narx}
    if loop_kind == "firmware":
        say("starting the firmware (fw_emu) in lockstep with the simulator")
        ctl_loop = FirmwareLoop("tendon_arm", rate_hz=RATE_HZ, feedback="mocap", seed=seed, camera=use_camera)
    else:
        say("starting the firmware (fw_emu) in lockstep with the simulator (quasi-static loop)")
        ctl_loop = KinematicLoop("tendon_arm", rate_hz=RATE_HZ, feedback="mocap", seed=seed, camera=use_camera)

    def tkw(task, **extra):
        kw = dict(lead_s=lead, period_s=period, **extra)
        off = Z_OFFSET_M.get(task)
        if off:
            kw["offset"] = (0.0, 0.0, off)
        return kw

    rows: list[dict] = []
    static_rows: list[dict] = []
    traj_logs: dict = {}  # (task, model) -> (run_task's log, home_meas_error): Table III's plot
    frames0 = 0
    try:
        ctl_loop.set_feedback(plan["II"])
        t0 = time.perf_counter()
        for m in MODELS:
            agg = run_static_targets(models[m], ctl_loop, offsets=static_offsets, duration_s=static_s)
            rows.append(_static_row(m, agg, plan["II"]))
            static_rows += _static_target_rows(m, agg)
            say(f"Table II {m}: {rows[-1]['status']}, SSE {_fmt3(rows[-1], 'sse')} mm")
        timings["table_II"] = time.perf_counter() - t0

        ctl_loop.set_feedback(plan["III"])
        t0 = time.perf_counter()
        eight_rows = {}
        for task in tasks:
            for m in MODELS:
                r = run_task(models[m], task, ctl_loop, keep_log=True, **tkw(task))
                traj_logs[(task, m)] = (r.pop("log", None), r.get("home_meas_error"))
                rows.append(_traj_row("III", task, m, r))
                if task == "eight":
                    eight_rows[m] = r
                say(f"Table III {task} {m}: {r['status']}, RMSE {_fmt3(rows[-1], 'rmse')} mm")
        timings["table_III"] = time.perf_counter() - t0

        ctl_loop.set_feedback(plan["III-load"])
        t0 = time.perf_counter()
        try:
            # the eight stays where it is without the load (about the unloaded rest tip), as on the
            # real robot: the load's sag is for the controller to take out
            ctl_loop.sim.apply_tip_force(0.0, 0.0, 0.0)
            ctl_loop.reset()
            x_free = ctl_loop.truth()
            for g in loads:
                if g == 0 and eight_rows and plan["III-load"] == plan["III"]:
                    # the unloaded eight is Table III's eight (same loop, task and feedback)
                    for m in MODELS:
                        rows.append(_traj_row("III-load", "eight 0 g", m, eight_rows[m], load_g=0.0,
                                              rest_sag_mm=[0.0, 0.0, 0.0], same_run_as="Table III eight"))
                    continue
                ctl_loop.sim.apply_tip_force(0.0, 0.0, -g * 1e-3 * G)
                ctl_loop.reset()
                sag = x_free - ctl_loop.truth()
                for m in MODELS:
                    r = run_task(models[m], "eight", ctl_loop, **tkw("eight", offset=tuple(sag)))
                    rows.append(_traj_row("III-load", f"eight {g:g} g", m, r, load_g=float(g),
                                          rest_sag_mm=[float(v) * 1e3 for v in -sag]))
                    say(f"Table III-b eight {g} g {m}: {r['status']}, RMSE {_fmt3(rows[-1], 'rmse')} mm")
        finally:
            ctl_loop.sim.apply_tip_force(0.0, 0.0, 0.0)
        timings["table_III_load"] = time.perf_counter() - t0

        ctl_loop.set_feedback(plan["IV"])
        t0 = time.perf_counter()
        for label, (task, kw) in (("seen", SEEN), ("unseen", UNSEEN)):
            for m in MODELS:
                r = run_task(models[m], task, ctl_loop, chase_unreachable=(label == "unseen"), **tkw(task, **kw))
                rows.append(_traj_row("IV", f"{label} ({task})", m, r))
                say(f"Table IV {label} {m}: {r['status']}, RMSE {_fmt3(rows[-1], 'rmse')} mm, "
                    f"lost={rows[-1]['lost_control']}")
        timings["table_IV"] = time.perf_counter() - t0
        frames0 = getattr(ctl_loop, "frames", 0)
        missed = getattr(ctl_loop, "missed_frames", 0)
        settle_stats = ({"mean": ctl_loop.settle_s_total / ctl_loop.steps, "max": ctl_loop.settle_s_max,
                         "steps": ctl_loop.steps, "simulated_s": ctl_loop.t}
                        if loop_kind == "kinematic" and ctl_loop.steps else None)
    finally:
        ctl_loop.close()
    timings["total"] = time.perf_counter() - t_all
    timings = {k: round(v, 1) for k, v in timings.items()}

    goal, gcheck = _goal(rows)
    config = {"quick": quick, "seed": seed, "n_demo": n_demo, "node_points": 25, "node_tip": tip,
              "node_iterations": ncfg.iterations, "mlp_iterations": mcfg["iterations"], "rate_hz": RATE_HZ,
              "demo_lag_rms_mm": lag_mm, "loop": loop_kind, "motors": motors, "feedback": fb, "feedback_per_table": plan,
              "static_duration_s": static_s, "static_offsets_m": [list(o) for o in static_offsets],
              "trajectory_period_s": period, "lead_s": lead, "loads_g": list(loads),
              "task_sizes_m": {t: {k: v for k, v in TASK_DEFAULTS[t].items() if k != "period_s"} for t in tasks},
              "z_offset_m": dict(Z_OFFSET_M), "scale_xy": SCALE_XY, "scale_z": SCALE_Z,
              "seen": [SEEN[0], SEEN[1]], "unseen": [UNSEEN[0], UNSEEN[1]], "lost_rmse_m": LOST_RMSE_M,
              "lost_max_m": LOST_MAX_M, "camera_frames": int(frames0), "camera_missed_frames": int(missed),
              "kinematic_settle_s": settle_stats}
    info = {"node": {k: _fin(v) if isinstance(v, float) else v for k, v in ninfo.items()},
            "fnn": {k: _fin(v) if isinstance(v, float) else v for k, v in finfo.items()},
            "narx": {k: _fin(v) if isinstance(v, float) else v for k, v in rinfo.items()}}
    res = {"rows": rows, "static_targets": static_rows, "goal": goal, "goal_check": gcheck, "timings_s": timings,
           "config": config, "models_info": info}
    md_path, json_path = out_dir / "node.md", out_dir / "node.json"
    atomic_write_text(md_path, _markdown(res))
    atomic_write_text(json_path, dumps(res, indent=1) + "\n")
    traj_path = _plot_trajectories(traj_logs, lead, out_dir / "trajectories.png", robot="tendon_arm",
                                   controller=f"experiment node{' --quick' if quick else ''} seed {seed}, "
                                              f"{loop_kind} loop, Table III {plan['III']} feedback")
    res["paths"] = {"md": str(md_path), "json": str(json_path), "trajectories": str(traj_path)}
    say(f"wrote {md_path} and {json_path}")
    return res


if __name__ == "__main__":   # python -m host.experiments.node_experiment OUT_DIR [--quick]
    a = sys.argv[1:]
    r = run_node_experiment(a[0] if a and not a[0].startswith("-") else "node_out", quick="--quick" in a)
    print(r["goal"])
