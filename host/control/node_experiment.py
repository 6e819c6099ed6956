"""The Neural-ODE paper's experiments (seeds/002, Tables II-IV) on the simulated tendon arm.

``run_node_experiment(out_dir, seed=0, quick=False, progress=True) -> dict``:

1. demonstrations from the simulated arm (``collect_demonstrations``: slow random inputs
   within +-3 mm, 15 Hz; full 3000 samples, quick 240);
2. models: the NODE from exactly 25 points (full: camera / ArUco tips, as the paper; quick:
   mocap tips and fewer iterations), the FNN and the NARX baselines by MSE on the whole record
   (mocap tips);
3. each model in the same Jacobian controller and kinematic loop (``KinematicLoop``, 15 Hz,
   mocap feedback: the camera at every control step would cost ~0.17 s a frame):

   - Table II: the nine static targets (``STATIC_TARGETS``): SSE, its deviation over the
     targets, settling time, per axis;
   - Table III: circle, square, eight, triangle, helix (``TASK_DEFAULTS`` sizes, scaled to
     this arm): RMSE and deviation per axis; Table III-b: the eight with 0, 5, 15, 25 g at the
     tip (``loop.sim.apply_tip_force(0, 0, -m g)``);
   - Table IV: seen (a 2.5 mm square inside the demonstration region, the paper's size) vs
     unseen (a helix across the workspace, radius 14 mm, well outside the demonstration
     box; the paper's is a square helix, which ``run_task`` does not offer). The unseen task
     is run even where a model's reachability check calls it unreachable
     (``chase_unreachable``), so that losing control is measured, not assumed.

Every row has ``status`` (``run_task``'s: ok / unreachable / saturated) and ``lost_control``
(measured: saturated, non-finite, or the error's RMS norm above ``LOST_RMSE_M`` or its maximum
above ``LOST_MAX_M``). ``node.md`` (one markdown table per paper table and the goal check)
and ``node.json`` (the rows) are written atomically into ``out_dir``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from host.fileio import atomic_write_text

__all__ = ["run_node_experiment", "LOST_RMSE_M", "LOST_MAX_M", "LOADS_G", "SEEN", "UNSEEN"]

LOST_RMSE_M = 2e-3          # RMS tracking error above this: control lost
LOST_MAX_M = 6e-3           # or a peak error above this
LOADS_G = (0, 5, 15, 25)    # the paper: 5, 15, 25 g on the eight (0 g: the reference)
G = 9.81
SEEN = ("square", {"side": 2.5e-3})                        # paper: 0.0025 m square in the demo region
UNSEEN = ("helix", {"radius": 14e-3, "pitch": 6e-3})       # across the workspace (paper: square helix)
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
    row.update(extra)
    return row


def _static_row(model: str, agg: dict) -> dict:
    runs = agg["runs"]
    n_ok = sum(r["status"] == "ok" for r in runs)
    status = "ok" if n_ok == len(runs) else ("saturated" if agg["n_saturated"] else "unreachable")
    row = {"table": "II", "task": f"static ({len(runs)} targets)", "model": model, "status": status,
           "ran": agg["n_run"] > 0, "n_targets": len(runs), "n_ok": n_ok, "n_unreachable": agg["n_unreachable"],
           "n_saturated": agg["n_saturated"],
           "lost_control": any(_lost(r) for r in runs if "sse" in r) if agg["n_run"] else None}
    for i, a in enumerate(AXES):
        row[f"sse_{a}_mm"] = _mm(agg["sse"][i]) if "sse" in agg else None
        row[f"sigma_{a}_mm"] = _mm(agg["sigma"][i]) if "sigma" in agg else None
        row[f"settling_{a}_s"] = _fin(agg["settling_s"][i]) if "settling_s" in agg else None
    return row


def _static_target_rows(model: str, agg: dict) -> list[dict]:
    out = []
    for k, r in enumerate(agg["runs"]):
        row = {"table": "II-targets", "task": f"static #{k + 1}", "model": model, "status": r["status"],
               "ran": "sse" in r, "lost_control": _lost(r) if "sse" in r else None,
               "reach_residual_mm": _mm(r["reach_residual_m"]), "outside_demo": bool(r["outside_demo"])}
        for i, a in enumerate(AXES):
            row[f"sse_{a}_mm"] = _mm(r["sse"][i]) if "sse" in r else None
            row[f"settling_{a}_s"] = _fin(r["settling_s"][i]) if "sse" in r else None
        out.append(row)
    return out


def _f(v, nd=3):
    return "-" if v is None else f"{v:.{nd}f}"


def _g(v):
    return "-" if v is None else f"{v:.3g}"


def _status_cell(row):
    s = row["status"]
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
    md = ["# Neural-ODE control experiments (seeds/002, Tables II-IV) on the simulated tendon arm", "",
          f"Mode: {'quick' if cfg['quick'] else 'full'}, seed {cfg['seed']}; {cfg['n_demo']} demonstration "
          f"samples; NODE from {cfg['node_points']} {cfg['node_tip']} points ({cfg['node_iterations']} "
          f"iterations), FNN / NARX on the whole record (mocap tips, {cfg['mlp_iterations']} iterations). "
          f"Kinematic loop at {cfg['rate_hz']:g} Hz, mocap feedback. Errors in mm, times in s. "
          f"status: ok / unreachable (the model's reachability check refused the target: not run, "
          f"except the unseen task of Table IV) / "
          f"saturated (an input held at its limit while the error stopped shrinking); LOST CONTROL: "
          f"measured RMS error > {LOST_RMSE_M * 1e3:g} mm or peak > {LOST_MAX_M * 1e3:g} mm or saturated.", ""]
    md += ["## Table II: static targets", ""]
    lines = []
    for r in (r for r in rows if r["table"] == "II"):
        lines.append([r["model"].upper(), _status_cell(r), f"{r['n_ok']}/{r['n_targets']}", str(r["n_unreachable"]),
                      str(r["n_saturated"])] + [_g(r[f"sse_{a}_mm"]) for a in AXES]
                     + [_g(r[f"sigma_{a}_mm"]) for a in AXES] + [_f(r[f"settling_{a}_s"], 2) for a in AXES])
    md += [_md_table(["model", "status", "ok", "unreachable", "saturated", "SSE x", "SSE y", "SSE z",
                      "σ x", "σ y", "σ z", "ST x", "ST y", "ST z"], lines), ""]

    def traj_table(pred, first):
        lines = []
        for r in (r for r in rows if pred(r)):
            lines.append([first(r), r["model"].upper(), _status_cell(r)]
                         + [_f(r[f"rmse_{a}_mm"]) for a in AXES] + [_f(r[f"sigma_{a}_mm"]) for a in AXES]
                         + [_f(r["max_error_mm"]), "yes" if r["outside_demo"] else "no"])
        return _md_table(["task", "model", "status", "RMSE x", "RMSE y", "RMSE z", "σ x", "σ y", "σ z",
                          "max err", "outside demo"], lines)

    md += ["## Table III: trajectory tracking", "",
           traj_table(lambda r: r["table"] == "III", lambda r: r["task"]), ""]
    md += ["## Table III-b: figure eight with tip loads", "",
           traj_table(lambda r: r["table"] == "III-load", lambda r: f"eight, {r['load_g']:g} g"), ""]
    md += ["## Table IV: seen vs unseen", "",
           f"seen: {SEEN[0]} {SEEN[1]} (inside the demonstration region); unseen: {UNSEEN[0]} {UNSEEN[1]} "
           f"(across the workspace), run even where the model's reachability check refuses it.", "",
           traj_table(lambda r: r["table"] == "IV", lambda r: r["task"]), ""]
    md += ["## Goal check", "", res["goal"], ""]
    md += [f"Timings: {res['timings_s']}", ""]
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
    line = (f"Unseen task ({UNSEEN[0]} {UNSEEN[1]}): models that lost control (measured): "
            f"{', '.join(m.upper() for m in lost) or 'none'}; stayed controllable: "
            f"{', '.join(m.upper() for m in kept) or 'none'}. {verdict} Details: "
            + "; ".join(desc(m) for m in MODELS if m in un) + ".")
    return line, {"lost": lost, "kept": kept, "met": bool(node_ok and len(base_lost) == 2)}


def run_node_experiment(out_dir, seed: int = 0, quick: bool = False, progress: bool = True) -> dict:
    """Run the experiments (see the module docstring); write ``node.md`` and ``node.json`` into
    ``out_dir``; return ``{"rows", "static_targets", "goal", "goal_check", "timings_s",
    "config", "models_info", "paths"}``."""
    import torch

    from host.control.node_control import (KinematicLoop, STATIC_TARGETS, TASK_DEFAULTS, run_static_targets,
                                           run_task)
    from host.hil_sim.chain import ChainSim
    from host.learn.node import (MLPConfig, NodeConfig, collect_demonstrations, pick_indices, train_fnn,
                                 train_narx, train_node, training_points)

    torch.set_num_threads(1)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_all = time.perf_counter()
    timings: dict[str, float] = {}

    def say(msg):
        if progress:
            print(f"[node-exp {time.perf_counter() - t_all:6.1f}s] {msg}", file=sys.stderr, flush=True)

    if quick:
        n_demo, tip, settle = 240, "mocap", 600
        ncfg = NodeConfig(iterations=250, step_size=0.5, lr=3e-3, seed=seed)
        mcfg = dict(iterations=600, seed=seed)
        static_offsets = [STATIC_TARGETS[5]]
        static_s = 4.0
        tasks = ["circle"]
        loads = (25,)
        period, lead = 6.0, 1.5
    else:
        n_demo, tip, settle = 3000, "camera", 1500
        ncfg = NodeConfig(seed=seed)
        mcfg = dict(iterations=4000, seed=seed)
        static_offsets = list(STATIC_TARGETS)
        static_s = 10.0
        tasks = ["circle", "square", "eight", "triangle", "helix"]
        loads = LOADS_G
        period, lead = None, 5.0    # TASK_DEFAULTS periods (30 s)

    t0 = time.perf_counter()
    sim = ChainSim("tendon_arm", seed=seed, camera=True)
    cam_idx = pick_indices(n_demo, 25, seed=seed + 1) if tip == "camera" else None
    say(f"collecting {n_demo} demonstration samples")
    demo = collect_demonstrations(n_demo, seed=seed, camera_idx=cam_idx, sim=sim, settle_ticks=settle)
    timings["demonstrations"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    pts = training_points(demo, 25, tip=tip, seed=seed + 1)
    node, ninfo = train_node(pts, ncfg)
    say(f"NODE trained ({ninfo['train_rmse_m'] * 1e3:.3f} mm train RMSE)")
    fnn, finfo = train_fnn(demo, MLPConfig(**mcfg))
    narx, rinfo = train_narx(demo, MLPConfig(x_noise_m=3e-4, **mcfg))
    timings["training"] = time.perf_counter() - t0
    models = {"node": node, "fnn": fnn, "narx": narx}
    loop = KinematicLoop(sim=sim, rate_hz=15.0, feedback="mocap", settle_ticks=settle)

    def tkw(task, **extra):
        kw = dict(lead_s=lead, **extra)
        if period is not None:
            kw["period_s"] = period
        return kw

    rows: list[dict] = []
    static_rows: list[dict] = []
    t0 = time.perf_counter()
    for m in MODELS:
        agg = run_static_targets(models[m], loop, offsets=static_offsets, duration_s=static_s)
        rows.append(_static_row(m, agg))
        static_rows += _static_target_rows(m, agg)
        say(f"Table II {m}: {rows[-1]['status']}")
    timings["table_II"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    for task in tasks:
        for m in MODELS:
            r = run_task(models[m], task, loop, **tkw(task))
            rows.append(_traj_row("III", task, m, r))
            say(f"Table III {task} {m}: {r['status']}")
    timings["table_III"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    try:
        # the eight stays where it is without the load (about the unloaded rest tip), as on the
        # real robot: the load's sag is for the controller to take out
        loop.sim.apply_tip_force(0.0, 0.0, 0.0)
        x_free = loop.reset()
        for g in loads:
            loop.sim.apply_tip_force(0.0, 0.0, -g * 1e-3 * G)
            sag = x_free - loop.reset()
            for m in MODELS:
                r = run_task(models[m], "eight", loop, offset=tuple(sag), **tkw("eight"))
                rows.append(_traj_row("III-load", f"eight {g:g} g", m, r, load_g=float(g),
                                      rest_sag_mm=[float(v) * 1e3 for v in -sag]))
                say(f"Table III-b eight {g} g {m}: {r['status']}")
    finally:
        loop.sim.apply_tip_force(0.0, 0.0, 0.0)
    timings["table_III_load"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    for label, (task, kw) in (("seen", SEEN), ("unseen", UNSEEN)):
        for m in MODELS:
            r = run_task(models[m], task, loop, chase_unreachable=(label == "unseen"), **tkw(task, **kw))
            rows.append(_traj_row("IV", f"{label} ({task})", m, r))
            say(f"Table IV {label} {m}: {r['status']}, lost={rows[-1]['lost_control']}")
    timings["table_IV"] = time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_all
    timings = {k: round(v, 1) for k, v in timings.items()}

    goal, gcheck = _goal(rows)
    config = {"quick": quick, "seed": seed, "n_demo": n_demo, "node_points": 25, "node_tip": tip,
              "node_iterations": ncfg.iterations, "mlp_iterations": mcfg["iterations"], "rate_hz": 15.0,
              "feedback": "mocap", "static_duration_s": static_s, "static_offsets_m": [list(o) for o in static_offsets],
              "trajectory_period_s": period if period is not None else
              {k: v["period_s"] for k, v in TASK_DEFAULTS.items()}, "lead_s": lead, "loads_g": list(loads),
              "seen": [SEEN[0], SEEN[1]], "unseen": [UNSEEN[0], UNSEEN[1]], "lost_rmse_m": LOST_RMSE_M,
              "lost_max_m": LOST_MAX_M}
    info = {"node": {k: _fin(v) if isinstance(v, float) else v for k, v in ninfo.items()},
            "fnn": {k: _fin(v) if isinstance(v, float) else v for k, v in finfo.items()},
            "narx": {k: _fin(v) if isinstance(v, float) else v for k, v in rinfo.items()}}
    res = {"rows": rows, "static_targets": static_rows, "goal": goal, "goal_check": gcheck, "timings_s": timings,
           "config": config, "models_info": info}
    md_path, json_path = out_dir / "node.md", out_dir / "node.json"
    atomic_write_text(md_path, _markdown(res))
    atomic_write_text(json_path, json.dumps(res, indent=1, allow_nan=False) + "\n")
    res["paths"] = {"md": str(md_path), "json": str(json_path)}
    say(f"wrote {md_path} and {json_path}")
    return res


if __name__ == "__main__":   # python -m host.control.node_experiment OUT_DIR [--quick]
    a = sys.argv[1:]
    r = run_node_experiment(a[0] if a and not a[0].startswith("-") else "node_out", quick="--quick" in a)
    print(r["goal"])
