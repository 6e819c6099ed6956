r"""``softloop experiment robustness``: the deepc-table's controllers on plants their data never saw.

The models are trained once on data from the NOMINAL planar arm (:func:`prepare`: the
deepc-table's data, reference and training, :mod:`host.experiments.deepc_table`), then each
cell of a grid of plant changes runs one controller through the firmware on the changed arm
(:func:`robustness_point`, the sweep point function ``"robustness"``), tracking the nominal
reference, scored as the deepc-table scores (true tip against y_ref every 10 ms over one period).

Plant changes (a copy of ``planar_arm.toml`` per cell, :func:`host.hil_sim.overrides.robot_with_overrides`):

- **stiffness**: ``arm.youngs_modulus_pa`` times a factor (0.7 .. 1.4, i.e. -30 % .. +40 %): the
  bending stiffness E I scales with it;
- **payload**: a mass added at the tip, on top of the file's 15 g end cap
  (``arm.tip_mass_kg`` = 0.015 + payload; 0 .. 30 g);
- **noise**: both sensor noises times a factor (``sensor.noise_pa`` for the chamber pressures,
  ``mocap.noise_m`` for the tip; x1 .. x5).

The grid is two 2-D maps that share their nominal row: stiffness x payload at noise x1, and
stiffness x noise at payload 0 (:func:`grid_cells`). Controllers (:data:`CONTROLLERS`):

- ``deepc``: the paper's DeePC, full-size Hankel matrix, in the firmware (deepc-table's
  "full-size" row);
- ``offset-free``: the offset-free DeePC on increments, full-size, in the firmware;
- ``kmpc``: EDMD + MPC on the host (deepc-table's KMPC settings);
- ``model-based``: the PCC model with feedback linearisation and a PID on theta (eq. 16 as
  printed), its A, D, K identified on the nominal arm's 100 Hz record, its masses the nominal
  file's (what its designer knows).

Each run starts as the deepc-table's do: the arm held at the nominal feed-forward of the
reference's start (the pressure PID's pre-roll), then the controller. Scores: the mean, max and
RMS error over the period, and the mean and max from 20 % of the period on
(``mean_error_settled_mm``: after the pull-in from where that pressure holds the changed arm).
Every cell also measures how far the change alone moves the arm: the tip held at the reference's
start pressure for 4 s against the reference's start (``static_offset_mm``; ~0 on the nominal arm,
whose settled curve the reference lies on). The arm has one actuated chamber, so its reachable
tips form one curve; where a change moves that curve, the nominal reference lies partly off it,
an error no controller can remove.

Files: the prepared models in ``OUT/prepared`` (``manifest.json`` last: paths relative to the
folder), a folder per run in ``OUT/sweep`` (the changed ``planar_arm.toml``, ``log.csv`` of the
score instants, ``metrics.json``; the firmware runs' ``run/tracking.png``), ``robustness.md``,
``robustness.json``, ``heatmap_<controller>.png``. The sweep engine is passed in
(:func:`run_robustness`'s ``run_points``): the experiments layer does not import the sweep layer.
On a Ray cluster the out folder must be on storage every node sees at the same path (the points
read the prepared models from it).
"""

from __future__ import annotations

import hashlib
import logging
import math
import statistics
import time
from pathlib import Path

import numpy as np

from host.errors import SoftLoopError
from host.fileio import atomic_write_text, save_figure

_log = logging.getLogger(__name__)  # progress lines (softloop: info: ...; -q hides them)

__all__ = ["CONTROLLERS", "STIFFNESS", "PAYLOAD_KG", "NOISE", "grid_cells", "grid_points", "cell_overrides",
           "prepare", "robustness_point", "summarize", "markdown", "plot_heatmaps", "run_robustness"]

ROBOT = "planar_arm"
#: controller key -> its label in the table and on the plots
CONTROLLERS = {"deepc": "DeePC (paper's form, firmware)", "offset-free": "offset-free DeePC (firmware)",
               "kmpc": "KMPC (EDMD + MPC, host)", "model-based": "model-based (PCC + FL, host)"}
#: the point kind beside the controllers: the reachable-curve floor of a cell (no controller)
FLOOR = "reachable"
LABELS = {**CONTROLLERS, FLOOR: "reachable-curve floor"}
#: the floor's static sweep of the changed arm over the controllers' input range
FLOOR_LEVELS, FLOOR_SETTLE_S, FLOOR_AVERAGE_S = 12, 3.0, 0.5
#: outcomes that give a score
SCORED = ("tracked", "measured")
#: the default grid: E scale, added tip mass (kg), sensor-noise scale
STIFFNESS = (0.7, 0.85, 1.0, 1.2, 1.4)
PAYLOAD_KG = (0.0, 0.015, 0.03)
NOISE = (1.0, 3.0, 5.0)
#: the hold that measures what the change alone does: settle, then average the true tip
HOLD_SETTLE_S, HOLD_AVERAGE_S = 3.0, 1.0
MANIFEST = "manifest.json"
#: the "settled" columns: errors from this fraction of the period on (after the start's pull-in
#: from where the nominal feed-forward holds the changed arm)
SETTLED_FRACTION = 0.2


# ============================================================================ the grid

def grid_cells(stiffness=STIFFNESS, payload_kg=PAYLOAD_KG, noise=NOISE) -> list[dict]:
    """The two maps' cells, each once: stiffness x payload at the smallest noise factor, and
    stiffness x noise at the smallest payload (their shared row once)."""
    for name, vals in (("stiffness", stiffness), ("payload", payload_kg), ("noise", noise)):
        if not vals:
            raise SoftLoopError(f"robustness grid: no {name} values")
        for v in vals:
            if not (isinstance(v, (int, float)) and math.isfinite(v)) or v < 0 or (name != "payload" and v <= 0):
                raise SoftLoopError(f"robustness grid: {name} value {v!r} must be a finite number "
                                    f"{'>= 0' if name == 'payload' else '> 0'}")
    n0, m0 = min(noise), min(payload_kg)
    cells, seen = [], set()
    for s in stiffness:
        for m in payload_kg:
            key = (float(s), float(m), float(n0))
            if key not in seen:
                seen.add(key)
                cells.append({"stiffness": key[0], "payload_kg": key[1], "noise": key[2]})
    for s in stiffness:
        for n in noise:
            key = (float(s), float(m0), float(n))
            if key not in seen:
                seen.add(key)
                cells.append({"stiffness": key[0], "payload_kg": key[1], "noise": key[2]})
    return cells


def grid_points(cells: list[dict], controllers, prepared, seed: int = 0, link: str = "serial-socket") -> list[dict]:
    """Sweep points: every cell with every controller (controller-major); ``controllers`` may
    hold :data:`FLOOR` (the cell's reachable-curve floor)."""
    _check_controllers([c for c in controllers if c != FLOOR])
    return [{"controller": c, **cell, "prepared": str(Path(prepared).resolve()), "seed": int(seed), "link": link}
            for c in controllers for cell in cells]


def _check_controllers(controllers) -> None:
    bad = [c for c in controllers if c not in CONTROLLERS]
    if bad or not controllers:
        raise SoftLoopError(f"unknown robustness controller(s) {', '.join(map(str, bad)) or '(none given)'}: "
                            f"choose from {', '.join(CONTROLLERS)}")


def cell_overrides(cell: dict, nominal_tip_mass_kg: float) -> tuple[dict, dict]:
    """(set, scale) of :func:`~host.hil_sim.overrides.robot_with_overrides` for one cell."""
    return ({"arm.tip_mass_kg": float(nominal_tip_mass_kg) + float(cell["payload_kg"])},
            {"arm.youngs_modulus_pa": float(cell["stiffness"]), "sensor.noise_pa": float(cell["noise"]),
             "mocap.noise_m": float(cell["noise"])})


# ============================================================================ the models, once

SETTING_KEYS = ("T_ini", "N", "period_s", "trials", "duration_s", "sample_hz", "id_trials", "id_duration_s",
                "sweep_levels", "sweep_settle_s", "sweep_average_s")


def _settings(quick: bool, settings: dict | None = None) -> dict:
    from host.experiments.deepc_table import FULL, QUICK

    p = QUICK if quick else FULL
    out = {k: p[k] for k in SETTING_KEYS}
    bad = sorted(set(settings or {}) - set(SETTING_KEYS))
    if bad:
        raise SoftLoopError(f"robustness settings: unknown {', '.join(bad)} (known: {', '.join(SETTING_KEYS)})")
    out.update(settings or {})
    return out


def _same(man: dict, quick: bool, seed: int, link: str, p: dict) -> bool:
    """A manifest made with these settings."""
    return (man.get("quick") == bool(quick) and man.get("seed") == int(seed) and man.get("link") == link
            and man.get("settings") == p)


def prepare(shared_dir, *, quick: bool = False, seed: int = 0, link: str = "serial-socket",
            controllers=tuple(CONTROLLERS), progress: bool = True, settings: dict | None = None) -> dict:
    """Train every controller's model once on the nominal arm; write them and ``manifest.json``
    into ``shared_dir``; return the manifest. A manifest already there for the same settings
    (quick, seed, link) and holding these controllers is reused as it is (the manifest is
    written last, whole: a prepare that stopped half-way is redone).

    The deepc-table's steps, seeds and settings (``FULL``, or ``QUICK`` with ``quick``): 8 Hz
    babbling (seed), the 100 Hz identification record (seed + 7, only for the model-based
    controller), the static sweep (seed + 11) and the reference on its settled curve; the DeePC
    models full-size (the paper's and the offset-free form, each a header built into its own
    fw_emu), the EDMD model and the PCC identification. ``settings``: some of those settings
    changed (:data:`SETTING_KEYS`; the tests' short runs).
    """
    from host.codegen.deepc_artifact import train_deepc
    from host.codegen.header import write_header
    from host.control.pcc_model_based import PCCModel, identify_pcc
    from host.control.reference import with_static_curve, workspace_from_data
    from host.experiments.deepc_table import KMPC, _weights
    from host.hil_sim.robot_config import load_robot
    from host.jsonout import dumps
    from host.learn.edmd import fit_edmd
    from host.learn.model import save_artifact
    from host.loop.collect import collect
    from host.loop.sweep import static_sweep
    from host.target.flash import flash

    _check_controllers(controllers)
    shared = Path(shared_dir).resolve()
    p = _settings(quick, settings)
    old = _read_manifest(shared, missing_ok=True)
    if old is not None and _same(old, quick, seed, link, p) and set(controllers) <= set(old["models"]):
        return old
    shared.mkdir(parents=True, exist_ok=True)
    w = _weights()
    wall0 = time.perf_counter()

    def say(msg):
        if progress:
            _log.info(f"[robustness prepare {time.perf_counter() - wall0:5.0f} s] {msg}")

    say(f"nominal arm: {p['trials']} x {p['duration_s']:.0f} s of babbling at {p['sample_hz']:g} Hz")
    ds = collect(robot=ROBOT, duration_s=p["duration_s"], trials=p["trials"], val_trials=1,
                 sample_hz=p["sample_hz"], link=link, seed=seed, progress=False, full_state=False)
    ws = workspace_from_data([t.u for t in ds.train], [t.y for t in ds.train], ds.output_names)
    say(f"static sweep: {p['sweep_levels']} levels up and down, {p['sweep_settle_s']:g} s each")
    sweep = static_sweep(ROBOT, u_range=(ws["u_min"][0], ws["u_max"][0]), levels=p["sweep_levels"],
                         settle_s=p["sweep_settle_s"], average_s=p["sweep_average_s"], link=link, seed=seed + 11)
    ws = with_static_curve(ws, sweep)
    models: dict = {}
    for c, inc in (("deepc", False), ("offset-free", True)):
        if c not in controllers:
            continue
        say(f"{CONTROLLERS[c]}: train (full size), codegen, build fw_emu")
        art, ctl = train_deepc(ds, T_ini=p["T_ini"], N=p["N"], lambda_y=w["lambda_y"], lambda_g=w["lambda_g"],
                               Q=w["Q"], R=w["R"], u_min=w["u_min"], u_max=w["u_max"], incremental=inc)
        art["meta"]["workspace"] = ws
        d = shared / c
        model = save_artifact(art, d / "deepc.npz")
        header = d / "deepc.h"
        write_header(art, header, source=model.name, name="deepc")
        img = flash("emu", header)
        models[c] = {"artifact": _rel(model, shared), "header": _rel(header, shared), "image": str(img["image"]),
                     "model_hash": art["meta"]["hash"], "columns": int(ctl.c)}
    if "kmpc" in controllers:
        say("KMPC: EDMD fit")
        md = fit_edmd(ds, observables=KMPC["observables"], degree=KMPC["degree"], n_delays=KMPC["n_delays"],
                      source="delay")
        art = md.to_artifact()
        path = save_artifact(art, shared / "kmpc" / "edmd.npz")
        models["kmpc"] = {"artifact": _rel(path, shared), "model_hash": _file_hash(path), "lifted_states": int(md.lti.n)}
    if "model-based" in controllers:
        say(f"model-based: {p['id_trials']} x {p['id_duration_s']:.0f} s at 100 Hz, PCC identification")
        ds_id = collect(robot=ROBOT, duration_s=p["id_duration_s"], trials=p["id_trials"], val_trials=1,
                        sample_hz=100.0, link=link, seed=seed + 7, progress=False, full_state=False)
        cfg = load_robot(ROBOT)
        pcc = PCCModel(cfg.arm.length_m, cfg.arm.mass_kg, cfg.arm.tip_mass_kg, g=cfg.sim.gravity_m_s2)
        ident = identify_pcc(ds_id, pcc)
        params = {"length_m": pcc.L, "mass_kg": pcc.m, "tip_mass_kg": pcc.mt, "g": pcc.g, "A": pcc.A,
                  "D": pcc.D, "K": pcc.K, "c": pcc.c, "tau_s": pcc.tau_s}
        text = dumps(params, indent=1)
        path = shared / "model-based" / "pcc.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, text + "\n")
        models["model-based"] = {"params": _rel(path, shared), "model_hash": _text_hash(text),
                                 "identification": {k: float(v) for k, v in ident.items()}}
    nominal = load_robot(ROBOT)
    man = {"quick": bool(quick), "seed": int(seed), "link": link, "settings": p, "weights": w,
           "workspace": ws, "models": models, "nominal": {"tip_mass_kg": nominal.arm.tip_mass_kg,
                                                         "youngs_modulus_pa": nominal.arm.youngs_modulus_pa,
                                                         "noise_pa": nominal.sensor.noise_pa,
                                                         "noise_m": nominal.mocap.noise_m},
           "wall_s": time.perf_counter() - wall0}
    atomic_write_text(shared / MANIFEST, dumps(man, indent=1) + "\n")
    say(f"models ready in {shared}")
    return _read_manifest(shared)  # as every point reads it (JSON: lists, not arrays)


def _rel(path, shared: Path) -> str:
    """A model file's path inside the prepared folder (the manifest's paths are relative to it,
    so the folder can be moved or copied to a cluster's shared storage)."""
    return Path(path).resolve().relative_to(shared).as_posix()


def _file_hash(path) -> str:
    return "0x" + hashlib.sha256(Path(path).read_bytes()).hexdigest()[:8].upper()


def _text_hash(text: str) -> str:
    return "0x" + hashlib.sha256(text.encode()).hexdigest()[:8].upper()


def _read_manifest(shared, missing_ok: bool = False) -> dict | None:
    import json

    path = Path(shared) / MANIFEST
    if not path.is_file():
        if missing_ok:
            return None
        raise SoftLoopError(f"{path}: no prepared models (run host.experiments.robustness.prepare first)")
    man = json.loads(path.read_text())
    base = path.parent.resolve()
    for mod in man["models"].values():  # the model files, relative to the prepared folder
        for k in ("artifact", "header", "params"):
            if k in mod:
                mod[k] = str(base / mod[k])
    return man


# ============================================================================ one cell

def _hold_offset(robot, ref, u0: float, link: str, seed: int) -> dict:
    """The changed arm held at the reference's start pressure: its settled true tip against the
    reference's start (mm), and its tip (x, z)."""
    from host.loop.session import Session

    xi, zi = ref.ws["x_index"], ref.ws["z_index"]
    with Session(robot, link=link, seed=seed) as s:
        sp = [0.0] * s.n
        sp[s.space.index[0]] = float(u0)
        s.set_setpoints(sp)
        s.advance(HOLD_SETTLE_S)
        tips = []
        for _ in range(int(round(HOLD_AVERAGE_S / 0.01))):
            s.advance(0.01)
            tips.append(s.tip_position())
    tip = np.mean(np.array(tips), axis=0)
    y0 = ref(0.0)
    return {"static_offset_mm": 1e3 * math.hypot(tip[0] - y0[xi], tip[1] - y0[zi]),
            "hold_tip_mm": [1e3 * float(tip[0]), 1e3 * float(tip[1])]}


def robustness_point(params: dict, out_dir) -> dict:
    """One cell with one controller: the changed robot file in ``out_dir``, the run, the metrics.

    ``params``: ``controller`` (a key of :data:`CONTROLLERS`), ``stiffness`` (E scale),
    ``payload_kg`` (added tip mass), ``noise`` (sensor-noise scale), ``prepared`` (the folder
    :func:`prepare` wrote), optional ``seed`` (the run's noise, default 0) and ``link``.
    Returns JSON-able metrics: ``mean_error_mm``, ``max_error_mm``, ``rms_error_mm``,
    ``solver_status_counts``, ``outcome`` ("tracked"; "measured": the :data:`FLOOR` kind, no
    controller, whose errors are the reference's distance to the changed arm's settled curve;
    "unstable": the simulator's state left its
    limits, "fault": the firmware left its loop), the plant as loaded (``tip_mass_kg``,
    ``bending_stiffness_nm2``, noises), ``static_offset_mm``; also written as ``metrics.json``.
    """
    from host.control.reference import SineReference
    from host.hil_sim.errors import SimulationUnstableError
    from host.hil_sim.overrides import robot_with_overrides
    from host.hil_sim.robot_config import load_robot
    from host.jsonout import dumps

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    missing = [k for k in ("controller", "stiffness", "payload_kg", "noise", "prepared") if k not in params]
    if missing:
        raise SoftLoopError(f"robustness point: missing parameter(s) {', '.join(missing)}")
    ctl = params["controller"]
    if ctl != FLOOR:
        _check_controllers([ctl])
    man = _read_manifest(params["prepared"])
    if ctl != FLOOR and ctl not in man["models"]:
        raise SoftLoopError(f"{params['prepared']}: no prepared model for {ctl} (prepared: "
                            f"{', '.join(man['models'])})")
    seed, link = int(params.get("seed", 0)), params.get("link", man["link"])
    cell = {k: float(params[k]) for k in ("stiffness", "payload_kg", "noise")}
    st, sc = cell_overrides(cell, man["nominal"]["tip_mass_kg"])
    robot = robot_with_overrides(ROBOT, out, set=st, scale=sc)
    cfg = load_robot(robot)
    p = man["settings"]
    ws = man["workspace"]
    ref = SineReference(ws, period_s=p["period_s"])
    u0 = float(ref.feedforward(0.0)[0])
    wall0 = time.perf_counter()
    m = {"controller": ctl, "label": LABELS[ctl], **cell, "seed": seed, "robot_file": str(robot),
         "tip_mass_kg": cfg.arm.tip_mass_kg, "youngs_modulus_pa": cfg.arm.youngs_modulus_pa,
         "bending_stiffness_nm2": cfg.arm.bending_stiffness_nm2, "noise_pa": cfg.sensor.noise_pa,
         "noise_m": cfg.mocap.noise_m, "model_hash": man["models"][ctl]["model_hash"] if ctl != FLOOR else None,
         "quick": man["quick"]}
    try:
        m.update(_hold_offset(robot, ref, u0, link, seed))
    except SimulationUnstableError as e:
        m.update(static_offset_mm=None, hold_tip_mm=None, hold_error=str(e))
    try:
        m.update(_floor(man, robot, ref, link, seed, out, params) if ctl == FLOOR
                 else _run(ctl, man, robot, ref, link, seed, out))
    except SimulationUnstableError as e:
        m.update(outcome="unstable", error=str(e), mean_error_mm=None, max_error_mm=None, rms_error_mm=None,
                 solver_status_counts={})
    m["wall_s"] = time.perf_counter() - wall0
    atomic_write_text(out / "metrics.json", dumps(m, indent=1) + "\n")
    return m


def _floor(man: dict, robot, ref, link: str, seed: int, out: Path, params: dict) -> dict:
    """The cell's reachable-curve floor: the changed arm's settled tips over the controllers'
    input range (a static sweep through the firmware: FLOOR_LEVELS levels up and down, up and
    down averaged), and the distance of the reference to that curve (piecewise linear through
    them) at the score instants. A one-input arm tracks a slow path quasi-statically, on that
    curve: no controller does better at steady state than this distance. The point's
    ``floor_levels``, ``floor_settle_s``, ``floor_average_s`` change the sweep (default
    FLOOR_LEVELS, FLOOR_SETTLE_S, FLOOR_AVERAGE_S)."""
    from host.jsonout import dumps
    from host.loop.sweep import static_sweep

    w, p = man["weights"], man["settings"]
    sw = static_sweep(str(robot), u_range=(w["u_min"], w["u_max"]), levels=int(params.get("floor_levels", FLOOR_LEVELS)),
                      settle_s=float(params.get("floor_settle_s", FLOOR_SETTLE_S)),
                      average_s=float(params.get("floor_average_s", FLOOR_AVERAGE_S)), link=link, seed=seed)
    atomic_write_text(out / "static_sweep.json", dumps(sw, indent=1) + "\n")
    xi, zi = ref.ws["x_index"], ref.ws["z_index"]
    u = np.array(sw["u"])[:, 0]
    y = np.array(sw["y"])
    levels = np.unique(u)
    curve = np.array([y[u == lv].mean(axis=0)[[xi, zi]] for lv in levels])
    taus = np.arange(1, int(round(p["period_s"] * 100.0)) + 1) / 100.0
    pts = np.array([[ref(t)[xi], ref(t)[zi]] for t in taus])
    d = 1e3 * _to_polyline(pts, curve)
    late = taus >= SETTLED_FRACTION * p["period_s"] - 1e-9
    return {"mean_error_mm": float(d.mean()), "max_error_mm": float(d.max()),
            "rms_error_mm": float(np.sqrt(np.mean(d ** 2))), "mean_error_settled_mm": float(d[late].mean()),
            "max_error_settled_mm": float(d[late].max()), "settled_from_s": SETTLED_FRACTION * p["period_s"],
            "solver_status_counts": {}, "outcome": "measured", "reachable_curve_mm": (1e3 * curve).tolist(),
            "reachable_u_pa": levels.tolist()}


def _to_polyline(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """The distance of each point (n, 2) to the polyline through ``poly`` (k, 2)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    L2 = np.maximum((ab ** 2).sum(axis=1), 1e-30)
    t = np.clip(((pts[:, None, :] - a[None]) * ab[None]).sum(axis=2) / L2[None], 0.0, 1.0)
    near = a[None] + t[..., None] * ab[None]
    return np.sqrt(((pts[:, None, :] - near) ** 2).sum(axis=2)).min(axis=1)


def _run(ctl: str, man: dict, robot, ref, link: str, seed: int, out: Path) -> dict:
    from host.control.koopman_mpc import KoopmanMPC
    from host.control.pcc_model_based import PCCModel, PCCModelBased
    from host.experiments.deepc_table import PCC_GAINS, _write_log
    from host.experiments.planar_baselines import run_host_tracking
    from host.learn.edmd import EDMDModel
    from host.learn.model import load_artifact
    from host.loop.predictive import T_SWITCH_S, run_tracking
    from host.target.flash import flash

    p, w, mod = man["settings"], man["weights"], man["models"][ctl]
    if ctl in ("deepc", "offset-free"):
        image = Path(mod["image"])
        if not image.is_file():  # another machine (a cluster worker): the same header builds the same image
            image = Path(flash("emu", mod["header"])["image"])
        art = load_artifact(mod["artifact"])
        r = run_tracking(str(robot), link, mod["header"], art["meta"], period_s=p["period_s"], seed=seed,
                         baseline=False, progress=False, out=out / "run", fw_binary=str(image))
        # the run's tick log (1 kHz, megabytes) -> the score instants (every 10 ms) in log.csv
        full = out / "run" / "log_predictive.csv"
        _compact_log(full, out / "log.csv")
        full.unlink()
        state = r["final_state"]
        return {"mean_error_mm": r["mean_tracking_error_mm"], "max_error_mm": r["max_tracking_error_mm"],
                "rms_error_mm": r["rms_tracking_error_mm"], "solver_status_counts": r["solver_status_counts"],
                "final_state": state, "faults": r["faults"], "outcome": _outcome(state, r["mean_tracking_error_mm"]),
                "tracking_from_s": r["tracking_from_s"], "real_time_factor": r["real_time_factor"],
                "log": str(out / "log.csv"), "plot": str(out / "run" / "tracking.png"),
                **_settled(out / "log.csv", ref, r["tracking_from_s"], p["period_s"])}
    t_ref0 = T_SWITCH_S + p["T_ini"] / p["sample_hz"]
    duration = t_ref0 + p["period_s"]
    if ctl == "kmpc":
        from host.experiments.deepc_table import KMPC

        md = EDMDModel.from_artifact(load_artifact(mod["artifact"]))
        c = KoopmanMPC(md, p["N"], Q=w["Q"] * 1e-6, R=w["R"] * 1e-6, u_min=w["u_min"], u_max=w["u_max"],
                       R_du=KMPC["R_du"])
        r = run_host_tracking(c, "kmpc", ref, t_ref0, duration, link=link, seed=seed, robot=str(robot))
        steps = len(c.solve_s)
        status = {"SOLVED": steps - c.not_solved, "NOT_SOLVED": c.not_solved}
        extra = {"host_solve_ms": 1e3 * statistics.median(c.solve_s) if c.solve_s else None}
    else:
        import json

        q = json.loads(Path(mod["params"]).read_text())
        pcc = PCCModel(q["length_m"], q["mass_kg"], q["tip_mass_kg"], g=q["g"])
        pcc.A, pcc.D, pcc.K, pcc.c, pcc.tau_s = q["A"], q["D"], q["K"], q["c"], q["tau_s"]
        c = PCCModelBased(pcc, 0.01, u_min=w["u_min"], u_max=w["u_max"], start_pa=None, **PCC_GAINS)
        r = run_host_tracking(c, "pcc", ref, t_ref0, duration, link=link, seed=seed, robot=str(robot))
        status = {}  # a control law, no solver
        extra = {}
    _write_log(r["log"], out / "log.csv")
    state = r["final_state"]
    return {"mean_error_mm": r["mean_tracking_error_mm"], "max_error_mm": r["max_tracking_error_mm"],
            "rms_error_mm": r["rms_tracking_error_mm"], "solver_status_counts": status,
            "saturated_steps": r["saturated_steps"], "final_state": state,
            "outcome": _outcome(state, r["mean_tracking_error_mm"]), "tracking_from_s": t_ref0,
            "real_time_factor": r["real_time_factor"], "log": str(out / "log.csv"), **extra,
            **_settled(out / "log.csv", ref, t_ref0, p["period_s"])}


def _compact_log(src: Path, dst: Path) -> None:
    """A firmware run's tick log -> its score instants (every 10 ms): t_s, tip_x_m, tip_z_m."""
    from host.loop.runner import read_log_csv

    log = read_log_csv(src)
    lines = ["t_s,tip_x_m,tip_z_m"]
    for t, x, z in zip(log["t"], log["tip_x"], log["tip_z"]):
        if abs(t * 100.0 - round(t * 100.0)) < 1e-6:
            lines.append(f"{t:.3f},{x:.6f},{z:.6f}")
    atomic_write_text(dst, "\n".join(lines) + "\n")


def _settled(log_path: Path, ref, t0: float, period_s: float) -> dict:
    """Mean and max error (mm) from SETTLED_FRACTION of the period on, from a run's log.csv."""
    from host.experiments.deepc_table import _read_log

    t, x, z = _read_log(log_path)
    tau = t - t0
    skip = SETTLED_FRACTION * period_s
    keep = tau >= skip - 1e-9
    xi, zi = ref.ws["x_index"], ref.ws["z_index"]
    e = [1e3 * math.hypot(a - ref(tt)[xi], b - ref(tt)[zi]) for a, b, tt in zip(x[keep], z[keep], tau[keep])]
    return {"settled_from_s": skip, "mean_error_settled_mm": float(np.mean(e)) if e else None,
            "max_error_settled_mm": float(np.max(e)) if e else None}


def _outcome(state, mean) -> str:
    if state not in (None, "PRESSURE", "PREDICTIVE"):
        return "fault"
    return "tracked" if mean is not None and math.isfinite(mean) else "no score"


# ============================================================================ the table and maps

def summarize(sweep: dict, cells: list[dict], controllers) -> dict:
    """The sweep's rows (:func:`host.sweep.engine.run_points`' result) as one entry per
    (controller, cell), in grid order; per controller its nominal, worst and median error."""
    by = {}
    for row in sweep["rows"]:
        pr = row["params"]
        k = (pr["controller"], float(pr["stiffness"]), float(pr["payload_kg"]), float(pr["noise"]))
        by[k] = row
    entries = []
    for c in controllers:
        for cell in cells:
            row = by.get((c, cell["stiffness"], cell["payload_kg"], cell["noise"]))
            met = (row or {}).get("metrics") or {}
            entries.append({"controller": c, **cell, "status": row["status"] if row else "missing",
                            "error": row.get("error") if row else "not in the sweep's results",
                            "mean_error_mm": met.get("mean_error_mm"), "max_error_mm": met.get("max_error_mm"),
                            "rms_error_mm": met.get("rms_error_mm"),
                            "mean_error_settled_mm": met.get("mean_error_settled_mm"),
                            "max_error_settled_mm": met.get("max_error_settled_mm"),
                            "solver_status_counts": met.get("solver_status_counts"),
                            "outcome": met.get("outcome"), "static_offset_mm": met.get("static_offset_mm"),
                            "model_hash": met.get("model_hash"), "saturated_steps": met.get("saturated_steps")})
    floor = {tuple(e[k] for k in ("stiffness", "payload_kg", "noise")): e for e in entries
             if e["controller"] == FLOOR and e["outcome"] in SCORED}
    for e in entries:  # the settled error above the cell's reachable-curve floor
        f = floor.get(tuple(e[k] for k in ("stiffness", "payload_kg", "noise")))
        e["above_floor_settled_mm"] = (e["mean_error_settled_mm"] - f["mean_error_settled_mm"]
                                       if f and e["controller"] != FLOOR and e["outcome"] in SCORED
                                       and e["mean_error_settled_mm"] is not None else None)
    per = {}
    n0 = min(c["noise"] for c in cells)
    for c in controllers:
        es = [e for e in entries if e["controller"] == c]
        good = [e for e in es if e["mean_error_mm"] is not None and e["outcome"] in SCORED]
        nom = next((e for e in es if e["stiffness"] == 1.0 and e["payload_kg"] == 0.0 and e["noise"] == 1.0), None)
        per[c] = {"not_tracked": sum(1 for e in es if e not in good), "cells": len(es), "noise_min": n0}
        above = [e for e in good if e["above_floor_settled_mm"] is not None]
        worst_above = max(above, key=lambda e: e["above_floor_settled_mm"], default=None)
        per[c].update({"median_above_floor_mm": statistics.median(e["above_floor_settled_mm"] for e in above)
                       if above else None,
                       "worst_above_floor_mm": worst_above["above_floor_settled_mm"] if worst_above else None,
                       "worst_above_floor_cell": {k: worst_above[k] for k in ("stiffness", "payload_kg", "noise")}
                       if worst_above else None})
        for suffix, col in (("", "mean_error_mm"), ("_settled", "mean_error_settled_mm")):
            vals = [e for e in good if e[col] is not None]
            worst = max(vals, key=lambda e: e[col], default=None)
            per[c].update({f"nominal{suffix}_mm": nom[col] if nom else None,
                           f"median{suffix}_mm": statistics.median(e[col] for e in vals) if vals else None,
                           f"worst{suffix}_mm": worst[col] if worst else None,
                           f"worst{suffix}_cell": {k: worst[k] for k in ("stiffness", "payload_kg", "noise")}
                           if worst else None})
    return {"entries": entries, "per_controller": per}


def _fmt(v, nd=2) -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _cell_text(c) -> str:
    return f"E x{c['stiffness']:g}, +{1e3 * c['payload_kg']:g} g, noise x{c['noise']:g}" if c else "-"


def _above_text(s: dict) -> str:
    if s.get("median_above_floor_mm") is None:
        return "-"
    return (f"{_fmt(s['median_above_floor_mm'])}, {_fmt(s['worst_above_floor_mm'])} "
            f"({_cell_text(s['worst_above_floor_cell'])})")


def _status_text(counts) -> str:
    if not counts:
        return ""
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))


def _settings_name(res: dict) -> str:
    name = "deepc-table's --quick settings" if res["quick"] else "deepc-table's full settings"
    return name if res["settings"] == _settings(res["quick"]) else f"{name}, some changed"


def markdown(res: dict) -> str:
    entries, per = res["summary"]["entries"], res["summary"]["per_controller"]
    ctl = res["controllers"]
    p = res["settings"]
    lines = ["# Robustness: the deepc-table's controllers on plant changes the data never saw", "",
             f"Planar arm; models trained once on the nominal arm ({_settings_name(res)}: "
             f"T_ini {p['T_ini']}, N {p['N']}, {p['sample_hz']:g} Hz, {p['trials']} x {p['duration_s']:g} s of babbling), "
             f"each cell one run tracking the nominal sine reference (period {p['period_s']:g} s), true tip against "
             "y_ref every 10 ms. Stiffness: E (so E I) times the factor; payload: added to the 15 g tip; noise: "
             "sensor.noise_pa and mocap.noise_m times the factor. Offset: the changed arm held at the reference's "
             "start pressure, its settled tip against the reference's start (what the change alone does). "
             "Reachable-curve floor: the reference's distance to the changed arm's settled tips over the "
             "controllers' input range (a static sweep): on a slow path a one-input arm stays near that curve, "
             "so no controller's settled error goes much below it.", "",
             f"Tracking error per cell (mm): mean over the period / mean from {100 * SETTLED_FRACTION:g} % of the "
             "period on (after the start's pull-in) (max over the period).", "",
             "| stiffness | payload (g) | noise | offset (mm) | " + " | ".join(LABELS[c] for c in ctl) + " |",
             "|---" * (4 + len(ctl)) + "|"]
    cells = res["cells"]
    for cell in cells:
        vals = []
        for c in ctl:
            e = next(x for x in entries if x["controller"] == c and all(x[k] == cell[k] for k in cell))
            if e["status"] != "done":
                vals.append(f"failed ({e['status']})")
            elif e["outcome"] not in SCORED:
                vals.append(f"{e['outcome']}")
            else:
                sat = f", {e['saturated_steps']} steps at the input limit" if e.get("saturated_steps") else ""
                vals.append(f"{_fmt(e['mean_error_mm'])} / {_fmt(e['mean_error_settled_mm'])} "
                            f"(max {_fmt(e['max_error_mm'], 1)}{sat})")
        off = next((x["static_offset_mm"] for x in entries if all(x[k] == cell[k] for k in cell)
                    and x["static_offset_mm"] is not None), None)
        lines.append(f"| {cell['stiffness']:g} | {1e3 * cell['payload_kg']:g} | x{cell['noise']:g} | {_fmt(off)} | "
                     + " | ".join(vals) + " |")
    lines += ["", "Per controller, mean error over the period / from the settled part on (mm; the nominal cell is "
              "stiffness 1, payload 0, noise x1):", "",
              "| controller | nominal | median | worst | worst cell (settled) | settled above the floor: median, "
              "worst (cell) | not tracked | solver status (all cells) |",
              "|---|---|---|---|---|---|---|---|"]
    for c in ctl:
        s = per[c]
        tot: dict = {}
        for e in entries:
            if e["controller"] == c:
                for k, v in (e["solver_status_counts"] or {}).items():
                    tot[k] = tot.get(k, 0) + v
        wc = s["worst_settled_cell"]
        wtxt = _cell_text(wc)
        lines.append(f"| {LABELS[c]} | {_fmt(s['nominal_mm'])} / {_fmt(s['nominal_settled_mm'])} | "
                     f"{_fmt(s['median_mm'])} / {_fmt(s['median_settled_mm'])} | "
                     f"{_fmt(s['worst_mm'])} / {_fmt(s['worst_settled_mm'])} | "
                     f"{wtxt} | {_above_text(s)} | {s['not_tracked']} of {s['cells']} | "
                     f"{_status_text(tot) or '- (no solver)'} |")
    fails = [e for e in entries if e["status"] != "done"]
    if fails:
        lines += ["", "Failed points:", ""]
        lines += [f"- {e['controller']} at E x{e['stiffness']:g}, +{1e3 * e['payload_kg']:g} g, noise x{e['noise']:g}: "
                  f"{e['error']}" for e in fails]
    lines += ["", f"Heat maps: {', '.join(Path(v).name for v in res['paths']['heatmaps'].values())} (left: stiffness x "
              "payload at the smallest noise factor; right: stiffness x noise at the smallest payload; top: mean over "
              "the period, bottom: from the settled part on; one colour scale for all).",
              "", f"Wall time {res['wall_s']:.0f} s (prepare {res['prepare_wall_s']:.0f} s)."]
    return "\n".join(lines) + "\n"


def plot_heatmaps(res: dict, out: Path) -> dict:
    """One PNG per controller, ``heatmap_<controller>.png``: the error per cell as two maps
    (left: stiffness x payload at the smallest noise factor; right, with several noise factors:
    stiffness x noise at the smallest payload), the top row the mean over the period, the bottom
    row the mean from SETTLED_FRACTION of it on. One logarithmic colour scale for every
    controller's PNG, so that they compare; a cell that did not track is hatched and labelled.
    Stamped (:func:`host.plots.stamp`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    from host.plots import stamp

    entries = res["summary"]["entries"]
    cells = res["cells"]
    S = sorted({c["stiffness"] for c in cells})
    M = sorted({c["payload_kg"] for c in cells})
    Nn = sorted({c["noise"] for c in cells})
    metrics = (("mean_error_mm", "mean over the period"),
               ("mean_error_settled_mm", f"mean from {100 * SETTLED_FRACTION:g} % of the period on"))
    vals = [e[k] for e in entries for k, _ in metrics if e["status"] == "done" and e["outcome"] in SCORED
            and e[k] is not None and e[k] > 0]
    lo, hi = (min(vals), max(vals)) if vals else (0.1, 1.0)
    if hi <= lo * 1.0001:
        lo, hi = lo / 1.5, hi * 1.5
    norm = LogNorm(vmin=lo, vmax=hi)
    panels = [("payload at the tip (g)", M, "payload_kg", Nn[0], "noise", lambda v: f"+{1e3 * v:g}",
               f"stiffness x payload, noise x{Nn[0]:g}")]
    if len(Nn) > 1:
        panels.append(("sensor noise factor", Nn, "noise", M[0], "payload_kg", lambda v: f"x{v:g}",
                       f"stiffness x noise, payload +{1e3 * M[0]:g} g"))
    paths = {}
    for ctl in res["controllers"]:
        es = [e for e in entries if e["controller"] == ctl]
        fig, axes = plt.subplots(2, len(panels), figsize=(5.2 * len(panels) + 1.2, 8.2), squeeze=False,
                                 constrained_layout=True)
        im = None
        for row, (key, what) in enumerate(metrics):
            for ax, (ylabel, ys, ykey, fixed, fkey, fmt, title) in zip(axes[row], panels):
                grid = np.full((len(ys), len(S)), np.nan)
                for i, yv in enumerate(ys):
                    for j, sv in enumerate(S):
                        e = next((x for x in es if x["stiffness"] == sv and x[ykey] == yv and x[fkey] == fixed), None)
                        if e is None:
                            continue
                        v = e[key]
                        if e["status"] == "done" and e["outcome"] in SCORED and v is not None and v > 0:
                            grid[i, j] = v
                            ax.text(j, i, _fmt(v), ha="center", va="center", fontsize=8,
                                    color="white" if norm(v) < 0.55 else "black")
                        else:
                            ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch="xx", lw=0))
                            ax.text(j, i, e["outcome"] or e["status"], ha="center", va="center", fontsize=7)
                im = ax.imshow(grid, origin="lower", cmap="viridis", norm=norm, aspect="auto")
                ax.set_xticks(range(len(S)), [f"{v:g}" for v in S])
                ax.set_yticks(range(len(ys)), [fmt(v) for v in ys])
                ax.set_xlabel("bending stiffness factor (E I / nominal)")
                ax.set_ylabel(ylabel)
                ax.set_title(f"{title}: {what}", fontsize=9)
        fig.colorbar(im, ax=list(axes.ravel()), label="tracking error (mm, log; the same scale for every controller)")
        fig.suptitle(f"{LABELS[ctl]}: tracking error on plants the data never saw", fontsize=11)
        stamp(fig, robot=ROBOT, controller=LABELS[ctl], model_hash=next(
            (e["model_hash"] for e in es if e["model_hash"]), None))
        path = out / f"heatmap_{ctl}.png"
        save_figure(fig, path)
        plt.close(fig)
        paths[ctl] = str(path)
    return paths


# ============================================================================ the study

def run_robustness(out_dir, *, run_points, quick: bool = False, controllers=tuple(CONTROLLERS),
                   stiffness=STIFFNESS, payload_kg=PAYLOAD_KG, noise=NOISE, seed: int = 0,
                   link: str = "serial-socket", progress: bool = True, address: str | None = None,
                   num_cpus: int | None = None, resume: bool = True, settings: dict | None = None,
                   floor: bool = True, floor_sweep: dict | None = None) -> dict:
    """Prepare the models once (``out_dir/prepared``), run the grid through ``run_points`` (the
    sweep engine's :func:`host.sweep.engine.run_points`, passed in: the experiments layer does
    not import the sweep) in ``out_dir/sweep`` (a folder per run, named after its controller and
    cell; finished runs kept with ``resume``), then write ``robustness.md``, ``robustness.json``
    and one ``heatmap_<controller>.png`` each; return the result. ``settings``: as
    :func:`prepare`'s. ``floor``: also each cell's reachable-curve floor (:data:`FLOOR`, a static
    sweep of the changed arm; its own row, column and heat map); ``floor_sweep``: its point
    parameters ``floor_levels``, ``floor_settle_s``, ``floor_average_s`` (the tests' short ones)."""
    from host.jsonout import dumps

    controllers = list(controllers)
    _check_controllers(controllers)
    cells = grid_cells(stiffness, payload_kg, noise)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    man = prepare(out / "prepared", quick=quick, seed=seed, link=link, controllers=controllers, progress=progress,
                  settings=settings)
    prep_s = time.perf_counter() - wall0
    kinds = controllers + ([FLOOR] if floor else [])
    points = grid_points(cells, kinds, out / "prepared", seed=seed, link=link)
    for q in points:
        if q["controller"] == FLOOR:
            q.update(floor_sweep or {})
    if progress:
        _log.info(f"[robustness] {len(cells)} cells x {len(controllers)} controllers = {len(cells) * len(controllers)} "
                  f"runs{f', and {len(cells)} static sweeps for the floor' if floor else ''}")
    names = [f"{q['controller']}_E{q['stiffness']:g}_plus{1e3 * q['payload_kg']:g}g_noise{q['noise']:g}" for q in points]
    sweep = run_points("robustness", points, out / "sweep", address=address, resume=resume, progress=progress,
                       num_cpus=num_cpus, names=names)
    res = {"quick": bool(quick), "seed": int(seed), "link": link, "controllers": kinds, "cells": cells,
           "grid": {"stiffness": list(stiffness), "payload_kg": list(payload_kg), "noise": list(noise)},
           "settings": man["settings"], "models": man["models"], "summary": summarize(sweep, cells, kinds),
           "sweep_dir": sweep.get("out_dir", str(out / "sweep")), "prepare_wall_s": prep_s}
    res["paths"] = {"md": str(out / "robustness.md"), "json": str(out / "robustness.json")}
    res["paths"]["heatmaps"] = plot_heatmaps(res, out)
    res["wall_s"] = time.perf_counter() - wall0
    atomic_write_text(res["paths"]["md"], markdown(res))
    atomic_write_text(res["paths"]["json"], dumps(res, indent=1) + "\n")
    return res
