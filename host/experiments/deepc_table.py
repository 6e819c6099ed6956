r"""``softloop experiment deepc-table``: the DeePC paper's comparison (seeds/004, Table I and
Fig. 7) on the simulated planar arm and its sinusoid.

Everything runs in lockstep against fw_emu over the same link, on the same reference, from the
same time origin, scored the same way (true tip against y_ref every 10 ms over one period):

1. **data**: babbling through the firmware at 8 Hz (the demo's: 5 trials x 60 s, the last for
   validation; 4 x 406 = 1624 Hankel columns at T_ini 30 + N 45 = L 75, 225 rows as the
   paper's), a 100 Hz record for the model-based controller's identification, and a static
   sweep for the reference (:func:`host.loop.sweep.static_sweep`: the input stepped
   over the babbling's range, 24 levels up and back down, each held 4 s and its mocap averaged
   over 1 s). The reference (:class:`host.control.reference.SineReference`) is the paper's
   sinusoid in the training data's z range with X = f(Z) through the sweep's settled points
   (pchip, the paper's interp1): a path the arm can hold. The cubic through the babbling that
   ``softloop run`` uses lies ~2.7 mm (mean, up to 4.2) beside it -- an error no controller can
   remove, in every row alike;
2. **embedded DeePC** -- each variant trained (``train_deepc``, the demo's weights), written as
   a header, built into fw_emu (``flash --target emu``) and run with the firmware's own solver
   (``run_tracking``):

   - *full-size* Hankel matrices of several sizes c: all the data (1624 columns) and 800, 600,
     400, 300 columns, each the mosaic Hankel matrix of every training trial cut to the same
     shorter length (c / 4 windows each: the same babbling design, recorded for less time);
   - *truncated*: the first tr = 400, 200 columns of the full matrix (the paper's
     H_L[:, 1:tr]; with the mosaic these are the first trial's windows only);
   - *SVD-reduced* (eq. 12): H_bar = W_1 Sigma_1 of the full matrix, r = 225, 200, 150. The
     paper lists r = 400 too, but H_bar = W_1 Sigma_1 has at most as many columns as H has rows
     ((m + p) L = 225): r = 400 is not possible, and r = 225 keeps every singular value (the
     full matrix's range, the "r >= rank" case of the paper's remark);

3. **KMPC** (EDMD + MPC, horizon 45) and the **PCC model-based controller with feedback
   linearisation** (:mod:`host.control.koopman_mpc`, :mod:`host.control.pcc_model_based`, run by
   :mod:`host.experiments.planar_baselines`), on the host, pressure set-points to
   the firmware. The model-based controller runs twice: eq. 16 as printed (its integral from 0,
   the goal's denominator) and with a bumpless start (the integral preset so that its first
   command is the pressure the arm is held at), which shows how much of its error is the first
   seconds, while the integral works off the PCC model's static error.

Compute time (the paper's Fig. 7): the paper solves eq. 9 / 13 online, so its time grows with
the number of columns. This firmware solves the *condensed* problem (the columns are eliminated
offline, ``host.learn.deepc``): its QP has N m = 45 variables for every c and r, so its time per
step does not depend on r -- the table gives its ADMM iterations per step. For the paper's
figure the host solves the uncondensed QP (g, u, y, sigma_y; OSQP) on 20 windows of the
validation trial for each variant and reports the median wall time, beside the offline
training time (Hankel matrix, SVD, condensation: ``train_s``). That problem is solved in the paper's units (psi, mm) with the paper's
printed weights: the same minimiser as the firmware's (the difference of the first input is
reported), and OSQP converges on it in ~100 iterations where the SI-scaled one does not.
Wall times are this machine's, measured in this run (noisy; compare within one run).

Goal (issue 7): full-size DeePC's mean Euclidean error at most 0.5 of the model-based
controller's (the paper: 4.29 against 10.75 mm), reported as met or not.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import statistics
import time
from pathlib import Path

import numpy as np

from host.errors import SoftLoopError
from host.learn.errors import ModelError
from host.fileio import atomic_write_text, save_figure
from host.jsonout import dumps

__all__ = ["run_deepc_table", "run_deepc_table_seeds", "check_seeds", "seeds_summary", "write_seeds_summary", "FULL",
           "QUICK", "GOAL_RATIO"]

_log = logging.getLogger(__name__)  # progress lines (softloop: info: ...; -q hides them)

GOAL_RATIO = 0.5
#: the "after the start" column: mean error from this many seconds into the reference
SETTLED_FROM_S = 5.0
#: the full run (the paper's sizes) and the quick one (tests: small matrices, a short period)
FULL = dict(T_ini=30, N=45, period_s=100.0, trials=5, duration_s=60.0, sample_hz=8.0,
            full_columns=(800, 600, 400, 300), truncate=(400, 200), svd=(225, 200, 150),
            id_trials=3, id_duration_s=30.0, timing_windows=20, sweep_levels=24, sweep_settle_s=4.0,
            sweep_average_s=1.0, offset_free_svd=200)
QUICK = dict(T_ini=10, N=15, period_s=30.0, trials=3, duration_s=30.0, sample_hz=8.0,
             full_columns=(), truncate=(60,), svd=(60,), id_trials=3, id_duration_s=30.0, timing_windows=5,
             sweep_levels=12, sweep_settle_s=3.0, sweep_average_s=0.5, offset_free_svd=60)
#: KMPC: EDMD observables and the input-rate weight (per Pa^2 per step), tuned on the simulator
#: over one 100 s period: without it the lifted model's MPC oscillates (27 mm mean error over
#: 40 s); at 1e-9 it goes unstable at the sinusoid's high-pressure end (7.7 mm mean, 69 mm
#: peak); 3e-9 and 1e-8 track at 2.1 mm
KMPC = dict(observables="poly", degree=2, n_delays=2, R_du=1e-8)
#: model-based: PID gains on theta after feedback linearisation (1/s^2, 1/s, 1/s^3), tuned on
#: the simulator (kp = w^2, kd = 2 zeta w with w ~ 5 rad/s)
PCC_GAINS = dict(kp=25.0, kd=10.0, ki=5.0)


def _weights():
    from host.codegen.deepc_artifact import DEMO_DEEPC

    d = DEMO_DEEPC
    return dict(lambda_y=float(d["lambda_y"]), lambda_g=float(d["lambda_g"]), Q=float(d["q"]),
                R=float(d["r_weight"]), u_min=float(d["u_min"]), u_max=float(d["u_max"]))


def _cut(ds, columns: int, L: int):
    """The training trials cut to the same length so that their mosaic Hankel matrix has
    ``columns`` columns (the first trials one window longer where it does not divide)."""
    tr = ds.train
    k = len(tr)
    base, extra = divmod(int(columns), k)
    out = []
    for i, t in enumerate(tr):
        w = base + (1 if i < extra else 0)
        n = w + L - 1
        if n > len(t.u):
            raise SoftLoopError(f"trial {t.name} has {len(t.u)} samples: too short for {w} windows of {L}")
        out.append(dataclasses.replace(t, t=t.t[:n], u=t.u[:n], y=t.y[:n], x=None if t.x is None else t.x[:n],
                                       images=None))
    return ds.subset(out + ds.val)


PSI_PA = 6894.757  # Pa per psi


def paper_units(ds):
    """The dataset in the paper's units (u in psi, y in mm): the same DeePC problem with its
    weights as printed (Q 0.1, R 1e-5, lambda_y 1000, lambda_g 300), far better conditioned for
    OSQP than metres and pascals with the weights scaled to match."""
    return ds.subset([dataclasses.replace(t, u=t.u / PSI_PA, y=t.y * 1e3, x=None, images=None) for t in ds.trials])


def _timing(d, ds, p: dict, n_windows: int, kw: dict, ctl_si) -> dict:
    """The paper's online problem (eq. 9 / 13, uncondensed, OSQP) for this variant's data in
    the paper's units: median wall time over validation windows, and the largest difference of
    its first input from the condensed solution the firmware's header was made from (psi)."""
    from host.codegen.deepc_artifact import train_deepc

    _, ctl = train_deepc(paper_units(d), T_ini=p["T_ini"], N=p["N"], lambda_y=1000.0, lambda_g=300.0, Q=0.1,
                         R=1e-5, u_min=0.0, u_max=90.0, **kw)
    val = ds.val[0]
    Ti, N = p["T_ini"], p["N"]
    starts = np.linspace(0, len(val.u) - Ti - N - 1, n_windows).astype(int)
    times, iters, diff, failed = [], [], 0.0, 0
    for s in starts:
        ui, yi, yr = val.u[s:s + Ti], val.y[s:s + Ti], val.y[s + Ti:s + Ti + N]
        t0 = time.perf_counter()
        try:
            u, info = ctl.solve_uncondensed(ui / PSI_PA, yi * 1e3, yr * 1e3)
        except ModelError:  # OSQP did not converge in its iterations: counted, not timed
            failed += 1
            continue
        times.append(time.perf_counter() - t0)
        iters.append(info.get("iter", 0))
        u_si, _ = ctl_si.solve_condensed(ui, yi, yr)
        diff = max(diff, abs(float(u[0, 0]) - float(u_si[0, 0]) / PSI_PA))
    return {"uncondensed_ms": 1e3 * statistics.median(times) if times else None,
            "uncondensed_iters": statistics.median(iters) if iters else None,
            "uncondensed_vs_condensed_psi": diff if times else None, "uncondensed_not_converged": failed,
            "uncondensed_windows": len(starts)}


def _deepc_variants(p: dict, full_cols: int, full_cols_inc: int) -> list[dict]:
    v = [dict(label=f"full-size {full_cols}", family="full", columns=full_cols)]
    v += [dict(label=f"full-size {c}", family="full", columns=c) for c in p["full_columns"] if c < full_cols]
    v += [dict(label=f"truncated {t}", family="truncated", columns=t, truncate=t) for t in p["truncate"]]
    v += [dict(label=f"SVD r={r}", family="svd", columns=r, r=r) for r in p["svd"]]
    # the offset-free DeePC (the same problem on increments; one column fewer per trial)
    v += [dict(label=f"offset-free full-size {full_cols_inc}", family="offset_free", columns=full_cols_inc,
               incremental=True),
          dict(label=f"offset-free SVD r={p['offset_free_svd']}", family="offset_free_svd",
               columns=p["offset_free_svd"], r=p["offset_free_svd"], incremental=True)]
    return v


def run_deepc_table(out_dir, quick: bool = False, seed: int = 0, link: str = "serial-socket",
                    dataset=None, progress: bool = True) -> dict:
    """Run the comparison; write ``deepc_table.md``, ``deepc_table.json``, ``compute_time.png``,
    ``tracking.png`` into ``out_dir``; return {"rows", "goal", "paths", ...}."""
    from host.codegen.deepc_artifact import train_deepc
    from host.target.flash import flash
    from host.codegen.header import write_header
    from host.control.koopman_mpc import KoopmanMPC
    from host.control.pcc_model_based import PCCModel, PCCModelBased, identify_pcc
    from host.experiments.planar_baselines import run_host_tracking
    from host.control.reference import SineReference, with_static_curve, workspace_from_data
    from host.loop.sweep import static_sweep
    from host.loop.predictive import T_SWITCH_S, run_tracking
    from host.hil_sim.robot_config import load_robot
    from host.loop.collect import collect
    from host.learn.datasets import load_dataset, save_dataset
    from host.learn.edmd import fit_edmd
    from host.learn.model import save_artifact

    p = QUICK if quick else FULL
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    w = _weights()
    wall0 = time.perf_counter()

    def say(msg):
        if progress:
            _log.info(f"[deepc-table {time.perf_counter() - wall0:6.0f} s] {msg}")

    # ---------------------------------------------------------------- data
    if dataset is not None:
        ds = load_dataset(dataset)
        if abs(ds.dt - 1.0 / p["sample_hz"]) > 1e-9 or ds.robot != "planar_arm":
            raise SoftLoopError(f"{dataset}: deepc-table needs a planar_arm dataset at {p['sample_hz']:g} Hz "
                                f"(got {ds.robot} at {1 / ds.dt:g} Hz)")
        data_path = Path(dataset)
    else:
        say(f"collecting {p['trials']} x {p['duration_s']:.0f} s of babbling at {p['sample_hz']:g} Hz")
        ds = collect(robot="planar_arm", duration_s=p["duration_s"], trials=p["trials"], val_trials=1,
                     sample_hz=p["sample_hz"], link=link, seed=seed, progress=False, full_state=False)
        data_path = out / "babble_8hz.npz"
        save_dataset(ds, data_path)
    say(f"collecting {p['id_trials']} x {p['id_duration_s']:.0f} s at 100 Hz for the PCC identification")
    ds_id = collect(robot="planar_arm", duration_s=p["id_duration_s"], trials=p["id_trials"], val_trials=1,
                    sample_hz=100.0, link=link, seed=seed + 7, progress=False, full_state=False)
    save_dataset(ds_id, out / "pcc_identification_100hz.npz")
    L = p["T_ini"] + p["N"]
    full_cols = sum(max(len(t.u) - L + 1, 0) for t in ds.train)

    def train(d, **kw):
        return train_deepc(d, T_ini=p["T_ini"], N=p["N"], lambda_y=w["lambda_y"], lambda_g=w["lambda_g"],
                           Q=w["Q"], R=w["R"], u_min=w["u_min"], u_max=w["u_max"], **kw)

    # the sinusoid in the training data's z range, on the arm's settled curve
    ws = workspace_from_data([t.u for t in ds.train], [t.y for t in ds.train], ds.output_names)
    say(f"static sweep for the reference: {p['sweep_levels']} levels up and down, {p['sweep_settle_s']:g} s each")
    # its own noise stream (seed + 11), apart from the babbling's (seed) and the identification's (seed + 7)
    sweep = static_sweep("planar_arm", u_range=(ws["u_min"][0], ws["u_max"][0]), levels=p["sweep_levels"],
                         settle_s=p["sweep_settle_s"], average_s=p["sweep_average_s"], link=link, seed=seed + 11)
    atomic_write_text(out / "static_sweep.json", dumps(sweep, indent=1))
    ws = with_static_curve(ws, sweep)
    ref = SineReference(ws, period_s=p["period_s"])
    rows = []

    # ---------------------------------------------------------------- embedded DeePC
    variants = _deepc_variants(p, full_cols, sum(max(len(t.u) - L, 0) for t in ds.train))
    first = True
    for i, v in enumerate(variants):
        say(f"DeePC {v['label']} ({i + 1}/{len(variants)}): train, codegen, flash, run")
        d = ds if v["family"] != "full" or v["columns"] == full_cols else _cut(ds, v["columns"], L)
        t0 = time.perf_counter()
        art, ctl = train(d, r=v.get("r"), truncate=v.get("truncate"), incremental=v.get("incremental", False))
        train_s = time.perf_counter() - t0
        art["meta"]["workspace"] = ws  # the same reference for every row (not part of the hash)
        tag = v["label"].replace(" ", "_").replace("=", "")
        vdir = out / tag
        model = save_artifact(art, vdir / "deepc.npz")
        header = vdir / "deepc.h"
        write_header(art, header, source=model.name, name="deepc")
        t1 = time.perf_counter()
        img = flash("emu", header)
        t2 = time.perf_counter()
        m = run_tracking("planar_arm", link, header, art["meta"], period_s=p["period_s"], seed=seed,
                         baseline=first, progress=False, out=vdir, fw_binary=img["image"])
        t3 = time.perf_counter()
        # the paper's online problem is timed for the paper's rows (an offset-free row has the same
        # sizes, so the same cost)
        tm = {} if v.get("incremental") else _timing(d, ds, p, p["timing_windows"],
                                                     {"r": v.get("r"), "truncate": v.get("truncate")}, ctl)
        say(f"  {v['label']}: trained {train_s:.1f} s, built {t2 - t1:.1f} s, ran {t3 - t2:.1f} s"
            f"{' (with the open-loop baseline)' if first else ''}, timed {time.perf_counter() - t3:.1f} s: "
            f"mean error {m['mean_tracking_error_mm']:.2f} mm")
        row = {"controller": "DeePC (firmware)", "variant": v["label"], "family": v["family"],
               "matrix": f"{art['meta']['hankel_rows']}x{ctl.c}", "g_dim": int(ctl.c),
               "mean_error_mm": m["mean_tracking_error_mm"], "max_error_mm": m["max_tracking_error_mm"],
               "rms_error_mm": m["rms_tracking_error_mm"], "solver_status": m["solver_status_counts"],
               "fw_qp_variables": int(art["meta"]["qp_n"]), "fw_iterations_mean": m["solve_iterations_mean"],
               "train_s": train_s, **tm, "final_state": m["final_state"], "faults": m["faults"],
               "log": str(vdir / "log_predictive.csv"), "model_hash": m["model_hash"],
               "t_ref0": m["tracking_from_s"]}
        if v.get("incremental"):
            row["controller"] = "offset-free DeePC (firmware)"
        rows.append(row)
        if first and "baseline" in m:
            b = m["baseline"]
            rows.append({"controller": "open-loop feed-forward (pressure PID)", "variant": "u_ff = g(z_ref)",
                         "family": "baseline", "matrix": None, "g_dim": None,
                         "mean_error_mm": b["mean_tracking_error_mm"], "max_error_mm": b["max_tracking_error_mm"],
                         "rms_error_mm": b["rms_tracking_error_mm"], "final_state": b["final_state"],
                         "log": str(vdir / "log_baseline.csv")})
        first = False
    # the host controllers start tracking at the same instant as the firmware's DeePC
    t_ref0 = T_SWITCH_S + p["T_ini"] / p["sample_hz"]
    duration = t_ref0 + p["period_s"]

    # ---------------------------------------------------------------- KMPC
    say("KMPC: EDMD fit and the host MPC run")
    t0 = time.perf_counter()
    md = fit_edmd(ds, observables=KMPC["observables"], degree=KMPC["degree"], n_delays=KMPC["n_delays"],
                  source="delay")
    kmpc = KoopmanMPC(md, p["N"], Q=w["Q"] * 1e-6, R=w["R"] * 1e-6, u_min=w["u_min"], u_max=w["u_max"],
                      R_du=KMPC["R_du"])
    fit_s = time.perf_counter() - t0
    r = run_host_tracking(kmpc, "kmpc", ref, t_ref0, duration, link=link, seed=seed)
    rows.append({"controller": "KMPC (host)", "variant": f"EDMD poly deg {KMPC['degree']}, {KMPC['n_delays']} delays, "
                 f"{md.lti.n} lifted states, N {p['N']}", "family": "kmpc", "matrix": None, "g_dim": None,
                 "mean_error_mm": r["mean_tracking_error_mm"], "max_error_mm": r["max_tracking_error_mm"],
                 "rms_error_mm": r["rms_tracking_error_mm"], "host_solve_ms": 1e3 * statistics.median(kmpc.solve_s),
                 "not_solved": kmpc.not_solved, "saturated_steps": r["saturated_steps"], "train_s": fit_s,
                 "final_state": r["final_state"], "log": str(out / "kmpc" / "log.csv")})
    _write_log(r["log"], out / "kmpc" / "log.csv")

    # ---------------------------------------------------------------- model-based
    say("model-based: PCC identification and the feedback-linearising run")
    cfg = load_robot("planar_arm")
    pcc = PCCModel(cfg.arm.length_m, cfg.arm.mass_kg, cfg.arm.tip_mass_kg, g=cfg.sim.gravity_m_s2)
    ident = identify_pcc(ds_id, pcc)
    # eq. 16 as printed (the goal's denominator), then the same law with a bumpless start: how
    # much of its error is the first seconds
    for family, variant, start_pa, sub in (
            ("model", "PCC + feedback linearisation, PID on theta", None, "model_based"),
            ("model_bumpless", "the same, bumpless start (integral preset)", float(ref.feedforward(0.0)[0]),
             "model_based_bumpless")):
        fl = PCCModelBased(pcc, 0.01, u_min=w["u_min"], u_max=w["u_max"], start_pa=start_pa, **PCC_GAINS)
        r = run_host_tracking(fl, "pcc", ref, t_ref0, duration, link=link, seed=seed)
        row = {"controller": "model-based (host)", "variant": variant, "family": family, "matrix": None,
               "g_dim": None, "mean_error_mm": r["mean_tracking_error_mm"], "max_error_mm": r["max_tracking_error_mm"],
               "rms_error_mm": r["rms_tracking_error_mm"], "saturated_steps": r["saturated_steps"],
               "final_state": r["final_state"], "log": str(out / sub / "log.csv")}
        if start_pa is None:
            row["identification"] = {k: float(v) for k, v in ident.items()}
        rows.append(row)
        _write_log(r["log"], out / sub / "log.csv")

    for row in rows:  # (the offset-free rows' reference starts one step later: one more past sample)
        row["mean_error_after_start_mm"] = _mean_error_after(row["log"], ref, row.get("t_ref0", t_ref0),
                                                             SETTLED_FROM_S)
    goal = _goal(rows, full_cols)
    res = {"rows": rows, "goal": goal, "quick": quick, "settings": {**p, **w, "kmpc": KMPC, "pcc_gains": PCC_GAINS},
           "dataset": str(data_path), "reference": ref.describe(),
           "static_curve": {k: v for k, v in ws["curve"].items() if k not in ("z", "x", "u")},
           "tracking_from_s": t_ref0,
           "wall_s": time.perf_counter() - wall0}
    paths = {"md": str(out / "deepc_table.md"), "json": str(out / "deepc_table.json"),
             "compute_time": str(out / "compute_time.png"), "tracking": str(out / "tracking.png")}
    res["paths"] = paths
    _plot_time(rows, Path(paths["compute_time"]), **_stamp_args(rows, quick, seed))
    _plot_tracking(rows, out, ref, t_ref0, Path(paths["tracking"]), **_stamp_args(rows, quick, seed))
    atomic_write_text(paths["md"], markdown(res))
    atomic_write_text(paths["json"], dumps(res, indent=1))
    say(f"done: {paths['md']}")
    return res


#: the rows the seed summary compares (family, label)
_SEED_ROWS = (("full", "DeePC full-size (all columns)"), ("svd", "DeePC SVD-reduced, smallest r that tracks"),
              ("offset_free", "offset-free DeePC full-size"),
              ("kmpc", "KMPC"), ("model", "model-based, eq. 16 as printed"),
              ("model_bumpless", "model-based, bumpless start"), ("baseline", "open-loop feed-forward"))


def run_deepc_table_seeds(out_dir, seeds, quick: bool = False, link: str = "serial-socket",
                          progress: bool = True) -> dict:
    """The comparison once per seed (``out_dir/seed_N``: new babbling, identification record,
    sweep and run noise each time), then ``deepc_table_seeds.md`` / ``.json``: each seed's main
    rows and goal, and how often the goal is met."""
    seeds = check_seeds(seeds)
    out = Path(out_dir)
    runs = []
    for i, sd in enumerate(seeds):
        if progress:
            _log.info(f"[deepc-table] seed {sd} ({i + 1}/{len(seeds)})")
        res = run_deepc_table(out / f"seed_{sd}", quick=quick, seed=sd, link=link, progress=progress)
        runs.append((sd, res))
    return write_seeds_summary(out, runs)


def check_seeds(seeds) -> list[int]:
    """``--seeds`` as integers: at least two, all different (else a SoftLoopError)."""
    seeds = [int(v) for v in seeds]
    if len(seeds) < 2 or len(set(seeds)) != len(seeds):
        raise SoftLoopError(f"--seeds needs at least two different seeds, got {seeds}")
    return seeds


def write_seeds_summary(out_dir, runs) -> dict:
    """:func:`seeds_summary` of ``runs`` ([(seed, result), ...]) written as ``deepc_table_seeds.md``
    / ``.json`` into ``out_dir``; returns it with its ``paths``. (``softloop experiment deepc-table
    --seeds`` runs the seeds as points of a sweep, :mod:`host.sweep`, then writes them here.)"""
    out = Path(out_dir)
    summ = seeds_summary(runs)
    summ["paths"] = {"md": str(out / "deepc_table_seeds.md"), "json": str(out / "deepc_table_seeds.json")}
    atomic_write_text(summ["paths"]["md"], summ["markdown"])
    atomic_write_text(summ["paths"]["json"], dumps(summ, indent=1))
    return summ


def seeds_summary(runs) -> dict:
    """Per-seed main rows and goal of several comparison runs ([(seed, result), ...])."""
    per = []
    for sd, res in runs:
        rows = res["rows"]
        of = res["goal"].get("offset_free") or {}
        ent = {"seed": sd, "goal_met": bool(res["goal"]["met"]), "ratio": res["goal"]["ratio"],
               "ratio_after_start": res["goal"].get("ratio_after_start"),
               "ratio_bumpless": res["goal"].get("ratio_bumpless"), "ratio_offset_free": of.get("ratio"),
               "offset_free_met": bool(of.get("met")), "rows": {}}
        full = max((r for r in rows if r["family"] == "full"), key=lambda r: r["g_dim"], default=None)
        for fam, _ in _SEED_ROWS:
            cand = [r for r in rows if r["family"] == fam]
            if fam == "full":
                cand = [full] if full else []
            elif fam == "svd":
                # the smallest r whose error stays within 1.5 x the full matrix's (the paper's
                # "minimum dimension" read off its Fig. 6)
                ref_e = full["mean_error_mm"] if full else None
                cand = sorted((r for r in cand if ref_e and r["mean_error_mm"] <= 1.5 * ref_e), key=lambda r: r["g_dim"])
            if cand:
                r = cand[0]
                ent["rows"][fam] = {"variant": r["variant"], "mean_error_mm": r["mean_error_mm"],
                                    "mean_error_after_start_mm": r.get("mean_error_after_start_mm")}
        per.append(ent)
    ratios = [e["ratio"] for e in per if e["ratio"] is not None]
    met = sum(e["goal_met"] for e in per)
    of_ratios = [e["ratio_offset_free"] for e in per if e["ratio_offset_free"] is not None]
    of_met = sum(e["offset_free_met"] for e in per)
    lines = ["# DeePC comparison over seeds", "",
             "Each seed: new babbling data, identification record, static sweep and run noise "
             "(`softloop experiment deepc-table --seed N`, folder seed_N). Mean Euclidean error (mm); the SVD "
             "column is the smallest r whose error is within 1.5 x the full matrix's; the ratios are full-size "
             "DeePC over model-based (eq. 16 as printed), the same for the means from 5 s on, DeePC over the bumpless "
             "start, and the offset-free DeePC (full size) over model-based.", "",
             "| seed | " + " | ".join(lbl for _, lbl in _SEED_ROWS) + " | ratio (goal <= 0.5) | ratio from 5 s | "
             "ratio vs bumpless | offset-free ratio |", "|---" * (len(_SEED_ROWS) + 5) + "|"]
    for e in per:
        cells = []
        for fam, _ in _SEED_ROWS:
            r = e["rows"].get(fam)
            cells.append("-" if r is None else (_f(r["mean_error_mm"]) + (f" ({r['variant']})" if fam == "svd" else "")))
        of_cell = ("-" if e["ratio_offset_free"] is None else
                   f"{_f(e['ratio_offset_free'])} {'met' if e['offset_free_met'] else 'NOT met'}")
        lines.append(f"| {e['seed']} | " + " | ".join(cells) + f" | {_f(e['ratio'])} {'met' if e['goal_met'] else 'NOT met'} | "
                     f"{_f(e['ratio_after_start'])} | {_f(e['ratio_bumpless'])} | {of_cell} |")
    text = (f"goal (full-size DeePC <= {GOAL_RATIO} x model-based, eq. 16 as printed) met at {met} of {len(per)} "
            f"seeds; ratio {min(ratios):.2f} to {max(ratios):.2f}, median {statistics.median(ratios):.2f}"
            if ratios else "goal not measured")
    of_text = (f"offset-free DeePC (full size) <= {GOAL_RATIO} x model-based met at {of_met} of {len(per)} seeds; "
               f"ratio {min(of_ratios):.2f} to {max(of_ratios):.2f}, median {statistics.median(of_ratios):.2f}"
               if of_ratios else "offset-free DeePC not measured")
    lines += ["", f"**Goal over seeds**: {text}.", "", f"**Offset-free DeePC over seeds**: {of_text}.", ""]
    return {"seeds": per, "met": met, "of": len(per), "all_met": bool(per) and met == len(per),
            "ratio_median": statistics.median(ratios) if ratios else None, "text": text,
            "offset_free_met": of_met, "offset_free_all_met": bool(of_ratios) and of_met == len(per),
            "offset_free_ratio_median": statistics.median(of_ratios) if of_ratios else None, "offset_free_text": of_text,
            "markdown": "\n".join(lines) + "\n"}


def _write_log(log: dict, path: Path) -> None:
    lines = ["t_s,tip_x_m,tip_z_m,setpoint_pa"]
    lines += [f"{t:.3f},{x:.6f},{z:.6f},{u:.1f}" for t, x, z, u in zip(log["t"], log["tip_x"], log["tip_z"], log["sp"])]
    atomic_write_text(path, "\n".join(lines) + "\n")


def _goal(rows: list[dict], full_cols: int) -> dict:
    """The goal: the full-size DeePC (the paper's, eq. 13) over the model-based controller (eq. 16
    as printed), and the same ratio for the offset-free DeePC (``offset_free``)."""
    full = next((r for r in rows if r["family"] == "full" and r["g_dim"] == full_cols), None)
    model = next((r for r in rows if r["family"] == "model"), None)
    if not full or not model or not full["mean_error_mm"] or not model["mean_error_mm"]:
        return {"met": False, "ratio": None, "text": "goal not measured: a row is missing"}
    out = _goal_paper(full, model, rows)
    of = next((r for r in rows if r["family"] == "offset_free"), None)
    if of and of["mean_error_mm"]:
        ratio = of["mean_error_mm"] / model["mean_error_mm"]
        out["offset_free"] = {"ratio": ratio, "met": ratio <= GOAL_RATIO, "mean_error_mm": of["mean_error_mm"]}
        if of.get("mean_error_after_start_mm") and model.get("mean_error_after_start_mm"):
            out["offset_free"]["ratio_after_start"] = of["mean_error_after_start_mm"] / model["mean_error_after_start_mm"]
        out["text"] += (f". Offset-free DeePC (full size, increments) {of['mean_error_mm']:.2f} mm: ratio {ratio:.2f}, "
                        f"goal {'MET' if ratio <= GOAL_RATIO else 'NOT MET'}")
    return out


def _goal_paper(full: dict, model: dict, rows: list[dict]) -> dict:
    ratio = full["mean_error_mm"] / model["mean_error_mm"]
    met = ratio <= GOAL_RATIO
    text = (f"full-size DeePC {full['mean_error_mm']:.2f} mm against model-based {model['mean_error_mm']:.2f} mm "
            f"(eq. 16 as printed): ratio {ratio:.2f}, goal <= {GOAL_RATIO} {'MET' if met else 'NOT MET'} "
            f"(paper: 4.29 / 10.75 = 0.40)")
    out = {"met": met, "ratio": ratio, "text": text}
    bl = next((r for r in rows if r["family"] == "model_bumpless"), None)
    if bl and bl["mean_error_mm"]:
        out["ratio_bumpless"] = full["mean_error_mm"] / bl["mean_error_mm"]
        out["text"] += (f"; against its bumpless start ({bl['mean_error_mm']:.2f} mm) the ratio is "
                        f"{out['ratio_bumpless']:.2f}")
    if full.get("mean_error_after_start_mm") and model.get("mean_error_after_start_mm"):
        out["ratio_after_start"] = full["mean_error_after_start_mm"] / model["mean_error_after_start_mm"]
        out["text"] += (f"; from {SETTLED_FROM_S:g} s on (after eq. 16's start) "
                        f"{full['mean_error_after_start_mm']:.2f} against {model['mean_error_after_start_mm']:.2f} mm, "
                        f"{out['ratio_after_start']:.2f}")
    return out


def _curve_text(c) -> str:
    if not c:
        return ""
    return (f"X = f(Z) and the feed-forward through the settled points of a static sweep ({c['levels']} levels "
            f"up and down, up/down difference <= {1e3 * c['hysteresis_max_m']:.2f} mm): a path the arm can hold "
            f"(the cubic through the babbling lies {1e3 * c['cubic_offset_mean_m']:.1f} mm, up to "
            f"{1e3 * c['cubic_offset_max_m']:.1f} mm, beside it).")


def _f(v, nd=2):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def markdown(res: dict) -> str:
    rows = res["rows"]
    p = res["settings"]
    out = ["# DeePC comparison (the DeePC paper's Table I and Fig. 7) on the simulated planar arm", "",
           f"Reference: {res['reference']['paper']}; period {p['period_s']:g} s, tracked from "
           f"t = {res['tracking_from_s']:.2f} s for one period; error = Euclidean distance of the true tip to "
           f"y_ref every 10 ms. {_curve_text(res.get('static_curve'))} DeePC in the firmware (condensed QP), KMPC and the model-based controller on the "
           f"host (pressure set-points to the firmware). T_ini {p['T_ini']}, N {p['N']}, {p['sample_hz']:g} Hz.", "",
           "| controller | variant | H_L / H_bar | mean error (mm) | max (mm) | RMS (mm) | "
           f"mean from {SETTLED_FROM_S:g} s (mm) | fw QP vars | fw QP iters/step | host uncondensed QP (ms) | notes |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        notes = []
        if r.get("solver_status"):
            notes.append(", ".join(f"{k} {v}" for k, v in sorted(r["solver_status"].items())))
        if r.get("uncondensed_not_converged"):
            notes.append(f"host OSQP did not converge on {r['uncondensed_not_converged']} of "
                         f"{r['uncondensed_windows']} windows (not timed)")
        if r.get("host_solve_ms") is not None:
            notes.append(f"host MPC solve {r['host_solve_ms']:.2f} ms")
        if r.get("saturated_steps"):
            notes.append(f"{r['saturated_steps']} saturated steps")
        if r.get("final_state") not in (None, "PRESSURE", "PREDICTIVE"):
            notes.append(f"ended {r['final_state']}")
        out.append(f"| {r['controller']} | {r['variant']} | {r.get('matrix') or '/'} | {_f(r['mean_error_mm'])} | "
                   f"{_f(r['max_error_mm'])} | {_f(r['rms_error_mm'])} | {_f(r.get('mean_error_after_start_mm'))} | "
                   f"{r.get('fw_qp_variables') or '-'} | "
                   f"{_f(r.get('fw_iterations_mean'), 1)} | {_f(r.get('uncondensed_ms'), 1)} | {'; '.join(notes)} |")
    out += ["", f"**Goal**: {res['goal']['text']}", "",
            "Offset-free DeePC: the same problem (weights, regularisers, sizes) on the input and output "
            "increments (host.control.deepc.IncrementalDeePC, header flag SL_MODEL_DEEPC_INCREMENTAL). At rest it "
            "predicts rest at any operating point, so the arm's curved static map leaves no steady offset, "
            "which the paper's linear predictor of the absolute signals keeps where its static line is off the curve.", "",
            "fw QP iters/step: the firmware solver's ADMM iterations (0: its active-set step solved the "
            "QP exactly).", "",
            "Compute time: the firmware's QP has N m variables whatever the number of columns (they are "
            "eliminated offline), so its cost per step does not grow with r; the host column is the paper's "
            "online problem (eq. 9 / 13, OSQP, median over validation windows, this machine, this run).", ""]
    mb = next((r for r in rows if r["family"] == "model"), None)
    if mb and mb.get("identification"):
        i = mb["identification"]
        out.append(f"PCC identification (100 Hz babbling): A = {i['A_nm_per_pa']:.3g} N m/Pa, K = "
                   f"{i['K_nm_per_rad']:.3g} N m/rad, D = {i['D_nms_per_rad']:.3g} N m s/rad, pressure lag "
                   f"{i['pressure_lag_s']:.2f} s, residual {i['residual_rms_pa'] / 1e3:.1f} kPa RMS.")
    out.append(f"\nWall time {res['wall_s']:.0f} s.")
    return "\n".join(out) + "\n"


def _stamp_args(rows: list[dict], quick: bool = False, seed: int = 0) -> dict:
    """What the table's PNGs are stamped with (:func:`host.plots.stamp`): the planar arm, the
    experiment (quick or full, its seed) and the hash of its first DeePC model (the full matrix)."""
    first = next((r for r in rows if r.get("model_hash")), None)
    what = f"deepc-table{' --quick' if quick else ''} seed {seed}"
    if first is not None:
        what += f" (model: {first['controller']} {first['variant']})"
    return {"robot": "planar_arm", "controller": what, "model_hash": first["model_hash"] if first else None}


def _plot_time(rows: list[dict], path: Path, *, robot="planar_arm", controller="deepc-table", model_hash=None,
               when=None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.plots import stamp

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for fam, mk in (("full", "o"), ("truncated", "s"), ("svd", "^")):
        rs = sorted((r for r in rows if r["family"] == fam), key=lambda r: r["g_dim"])
        if not rs:
            continue
        ax[0].plot([r["g_dim"] for r in rs], [r["uncondensed_ms"] if r["uncondensed_ms"] is not None else float("nan")
                                              for r in rs], mk + "-", label=f"{fam}: host, eq. 9/13")
        ax[1].plot([r["g_dim"] for r in rs], [r["mean_error_mm"] or float("nan") for r in rs], mk + "-", label=fam)
    for fam, mk in (("offset_free", "*"), ("offset_free_svd", "P")):
        rs = [r for r in rows if r["family"] == fam and r["mean_error_mm"]]
        if rs:
            ax[1].plot([r["g_dim"] for r in rs], [r["mean_error_mm"] for r in rs], mk, ms=10,
                       label=f"offset-free: {rs[0]['variant']}")
    dee = [r for r in rows if r.get("fw_iterations_mean") is not None]
    if dee:
        ax0b = ax[0].twinx()
        ax0b.plot([r["g_dim"] for r in dee], [r["fw_iterations_mean"] for r in dee], "k.", label="firmware ADMM iters")
        ax0b.set_ylabel("firmware ADMM iters / step (condensed)")
        ax0b.set_ylim(bottom=0)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("columns of H (g dimension) / r")
    ax[0].set_ylabel("host solve time per step (ms, log)")
    ax[0].set_title("compute time vs r (paper Fig. 7)")
    ax[0].legend(loc="upper left", fontsize=8)
    for r in rows:
        colour = {"kmpc": "C3", "model": "C4", "model_bumpless": "C6", "baseline": "C5"}.get(r["family"])
        if colour and r["mean_error_mm"]:
            label = r["controller"] + (", bumpless" if r["family"] == "model_bumpless" else "")
            ax[1].axhline(r["mean_error_mm"], ls="--", lw=1, label=label, color=colour)
    ax[1].set_yscale("log")
    ax[1].set_xlabel("columns of H (g dimension) / r")
    ax[1].set_ylabel("mean Euclidean error (mm, log)")
    ax[1].set_title("tracking error (paper Table I)")
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    stamp(fig, robot=robot, controller=controller, model_hash=model_hash, when=when)
    save_figure(fig, path)
    plt.close(fig)


def _read_log(path):
    """(t, tip_x, tip_z) of a run's log: the firmware runs' log.csv (every tick) or the host runs'
    (:func:`_write_log`, every 10 ms), both read by :func:`host.loop.runner.read_log_csv`."""
    from host.loop.runner import read_log_csv

    log = read_log_csv(path)
    return np.array(log["t"]), np.array(log["tip_x"]), np.array(log["tip_z"])


def _mean_error_after(log_path, ref, t0: float, skip_s: float):
    """Mean Euclidean error (mm) of a run's true tip against y_ref at the score instants (every
    10 ms) from ``skip_s`` into the reference; None without a log."""
    if not log_path or not Path(log_path).is_file():
        return None
    t, x, z = _read_log(log_path)
    tau = t - t0
    k = np.round(tau * 100.0)
    keep = (tau >= skip_s - 1e-9) & (np.abs(tau * 100.0 - k) < 1e-6)
    if not keep.any():
        return None
    xi, zi = ref.ws["x_index"], ref.ws["z_index"]
    e = []
    for a, b, tt in zip(x[keep], z[keep], k[keep] / 100.0):
        yr = ref(tt)
        e.append(math.hypot(a - yr[xi], b - yr[zi]))
    return 1e3 * float(np.mean(e))


def _error_against_time(t, x, z, ref, t0: float):
    """(times, Euclidean error in mm) of a run's tip against y_ref at every logged sample from the
    reference's start ``t0`` (a firmware run's every tick, a host run's every 10 ms): the samples
    its row's mean and max error score (the 10 ms instants alone would miss the ticks' ripple)."""
    keep = t - t0 >= 0
    xi, zi = ref.ws["x_index"], ref.ws["z_index"]
    e = [1e3 * math.hypot(a - ref(v - t0)[xi], b - ref(v - t0)[zi]) for a, b, v in zip(x[keep], z[keep], t[keep])]
    return t[keep], np.array(e)


def _plot_tracking(rows: list[dict], out: Path, ref, t0: float, path: Path, *, robot="planar_arm",
                   controller="deepc-table", model_hash=None, when=None) -> None:
    """PNG: each controller's tip p_z against the sine reference (the paper's Figs. 5-6), and
    below it each one's Euclidean tracking error against time (mean and max in the legend; the
    baseline's too); stamped (:func:`host.plots.stamp`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.plots import error_panel, stamp

    fig, (ax, ae) = plt.subplots(2, 1, figsize=(10, 8.5), sharex=True)
    dee = [r for r in rows if r["family"] in ("full", "truncated", "svd", "offset_free") and r.get("log")]
    biggest = max((r["g_dim"] for r in dee if r["family"] == "full"), default=None)
    runs = []  # (label, log, the reference's start for that run)
    for r in dee:  # the paper's Figs. 5-6: the full matrix, every truncation, every reduction
        if r["family"] != "full" or r["g_dim"] == biggest:
            runs.append((f"DeePC {r['variant']}".replace("DeePC offset-free", "offset-free DeePC"), r["log"],
                         r.get("t_ref0", t0)))
    for name, sub in (("KMPC", "kmpc"), ("model-based", "model_based"), ("model-based, bumpless", "model_based_bumpless")):
        runs.append((name, out / sub / "log.csv", t0))
    runs += [("open-loop baseline", r["log"], t0) for r in rows if r["family"] == "baseline" and r.get("log")]
    i = 0
    for name, f, tr in runs:
        if not Path(f).is_file():
            continue
        t, x, z = _read_log(f)
        colour = "0.45" if name == "open-loop baseline" else f"C{i}"
        i += name != "open-loop baseline"
        ax.plot(t, -1e3 * z, lw=1, label=name, color=colour, ls=":" if colour == "0.45" else "-")
        te, ee = _error_against_time(t, x, z, ref, tr)
        # the baseline thin and pale: its per-tick valve ripple would cover the others
        error_panel(ae, te, ee, name, color=colour, **({"lw": 0.5, "alpha": 0.6} if colour == "0.45" else {}))
    tt = np.linspace(t0, t0 + ref.period_s, 400)
    ax.plot(tt, [-1e3 * ref(t - t0)[ref.ws["z_index"]] for t in tt], "k--", lw=1.5, label="reference")
    ax.set_ylabel("p_z = -z (mm)")
    ax.set_title("tip p_z against the sine reference (paper Figs. 5-6)")
    ax.legend(fontsize=7, ncol=2)
    ae.set_title("Euclidean tracking error against time (every logged sample from the reference's start; "
                 "log scale)", fontsize=9)
    pos = np.concatenate([np.asarray(ln.get_ydata(), dtype=float) for ln in ae.get_lines()] or [np.empty(0)])
    pos = pos[np.isfinite(pos) & (pos > 0)]
    if pos.size:  # the errors span decades (the printed model-based law's start): a log axis keeps all readable
        ae.set_yscale("log")
        ae.set_ylim(max(1e-3, 0.5 * float(np.percentile(pos, 1))), 1.5 * float(pos.max()))
    ae.legend(fontsize=7, ncol=2, loc="upper right")
    ae.set_xlabel("t (s)")
    fig.tight_layout()
    stamp(fig, robot=robot, controller=controller, model_hash=model_hash, when=when)
    save_figure(fig, path)
    plt.close(fig)
