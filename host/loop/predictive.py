"""Closed-loop predictive runs in HIL: the firmware's own DeePC / ROM-MPC tracks a reference.

``softloop run --controller deepc --reference sine`` does two lockstep runs on the same robot,
reference and seed:

1. **predictive**: fw_emu built with the model header (``softloop flash --target emu``); the
   host checks the firmware's MODEL_INFO hash against the model, holds the arm at the
   reference's start with the pressure PID for ``t_switch_s``, uploads the reference one horizon
   ahead (REFERENCE frames into the firmware's ring), commands PREDICTIVE and from then on only
   streams measurements and heartbeats: the firmware computes its set-points itself, every model
   sample, and reports each step (SOLVER_STATUS, PREDICT_INPUT);
2. **baseline**: the pressure PID alone on the open-loop feed-forward u_ff(t) = g(z_ref(t)) of
   the static map measured in the training data (no feedback on the tip).

The reference starts (its time 0) at the first step the predictor can solve: before it, for
the pre-roll and DeePC's T_ini warm-up steps, the arm is held at the reference's start.
Tracking error = Euclidean distance between the (true) tip and y_ref(t), in mm, every 10 ms
from that step to the end; the baseline is scored over the same window.
"""

from __future__ import annotations

import math
from pathlib import Path

from host.errors import SoftLoopError
from host.fileio import save_figure

T_SWITCH_S = 2.0  # pressure-PID pre-roll at the reference's start before PREDICTIVE


def require_hash(model_meta: dict, source="the model artifact") -> int:
    """The artifact's content hash (``meta["hash"]``, hexadecimal) as an int. An artifact without
    one, or with one that is not hexadecimal, cannot be checked against a header and an image,
    so it is refused (:class:`SoftLoopError` naming ``source``)."""
    h = model_meta.get("hash") if isinstance(model_meta, dict) else None
    if h is None:
        raise SoftLoopError(f"{source} has no hash, so it cannot be checked against the header and the firmware "
                            "image: write it again with softloop train (which records the hash)")
    try:
        return int(str(h), 16)
    except ValueError:
        raise SoftLoopError(f"{source}: its hash {h!r} is not hexadecimal: write it again with softloop train") from None


class PredictiveDriver:
    """The PREDICTIVE schedule of one run (:func:`host.loop.runner.run_hil` calls it before each
    tick of its :class:`~host.loop.session.Session`, and on the mocap ticks of the LINK_STATUS wait)."""

    def __init__(self, header: dict, reference, tick_dt: float, t_switch_s: float = T_SWITCH_S):
        self.header = header
        self.ref = reference
        self.dt_model = float(header["dt_s"])
        self.P = int(round(self.dt_model / tick_dt))
        if self.P < 1 or abs(self.P * tick_dt - self.dt_model) > 1e-6 * self.dt_model:  # float32 in the header
            raise SoftLoopError(f"the model's sample time {self.dt_model} s is not a whole number of "
                                f"{tick_dt * 1e3:.0f} ms ticks")
        self.tick_dt = tick_dt
        self.N = int(header["horizon"])
        self.t_ini = int(header.get("t_ini", 0))
        self.k_switch = int(round(t_switch_s / tick_dt))
        self.t_switch_s = self.k_switch * tick_dt
        self.active = False
        self.next_upload = 0
        self.pre_roll: list = []
        self.left_predictive_at_s = None

    @property
    def t_ref0(self) -> float:
        """Simulated time at which the reference starts (its tau = 0): the first solvable step."""
        return self.t_switch_s + self.t_ini * self.dt_model

    def _upload(self, fw, j: int) -> None:
        # the reference starts moving at the first step the predictor can solve (after DeePC's
        # T_ini warm-up steps, during which the arm is held at the reference's start)
        fw.send_reference(j, self.ref(max(0, j - self.t_ini) * self.dt_model))

    def check_firmware(self, fw) -> None:
        fw.heartbeat()  # the first heartbeat makes the firmware send MODEL_INFO
        fw.require_model(self.header)

    def before_tick(self, k: int, fw) -> None:
        if k == self.k_switch:
            for j in range(self.N + 2):
                self._upload(fw, j)
            self.next_upload = self.N + 2
            fw.set_mode("predictive")
            self.active = True
            return
        if self.active and k > self.k_switch and (k - self.k_switch) % self.P == 0:
            j = (k - self.k_switch) // self.P  # the step this tick runs
            while self.next_upload <= j + self.N + 1:
                self._upload(fw, self.next_upload)
                self.next_upload += 1
            if self.left_predictive_at_s is None and fw.tm.state not in ("PREDICTIVE", "UNKNOWN"):
                self.left_predictive_at_s = k * self.tick_dt

    def setpoints(self, fw, n: int) -> list:
        """The input chambers' set-points the firmware's last step gave (PREDICT_INPUT); the
        pre-roll's before its first step."""
        pu = fw.tm.predict_u
        if not pu:
            return list(self.pre_roll)
        u = pu[max(pu)]
        return [float(u.get(c, 0.0)) for c in range(n)]


def _errors_mm(log: dict, ref, t0: float, t_from: float, idx=(0, 1)) -> list:
    out = []
    xi, zi = idx
    for i, t in enumerate(log["t"]):
        tau = t - t0
        if tau < t_from:
            continue
        y = ref(tau)
        out.append(1e3 * math.hypot(log["tip_x"][i] - y[xi], log["tip_z"][i] - y[zi]))
    return out


def _summary(err: list) -> dict:
    if not err:
        return {"mean_tracking_error_mm": None, "max_tracking_error_mm": None, "rms_tracking_error_mm": None}
    return {"mean_tracking_error_mm": sum(err) / len(err), "max_tracking_error_mm": max(err),
            "rms_tracking_error_mm": math.sqrt(sum(e * e for e in err) / len(err))}


def run_tracking(robot: str, link: str, header_path, model_meta: dict, duration_s: float | None = None,
                 period_s: float = 100.0, seed: int = 0, baseline: bool = True, progress: bool = False,
                 out: Path | None = None, fw_binary=None, can_log=None, sensor=None, baud=None,
                 target=None) -> dict:
    """Predictive run (+ the open-loop baseline) on ``robot``; returns the metrics dict.

    header_path: the model header the image was flashed with; model_meta: the artifact's meta
    (its ``workspace`` gives the reference and the feed-forward; its ``hash`` must equal the
    header's and the firmware's; an artifact without a hash is refused). ``can_log``: the
    predictive run's CAN trace (path; the baseline's beside it, ``<stem>-baseline<suffix>``).
    ``sensor``, ``baud``: a real robot (:class:`~host.loop.runner.RunConfig`'s: a board on
    ``link``, the tip measured by the sensor, scored on that measurement). ``target``: a board
    image in the loop (``qemu-stm32f405``: the HIL image of ``build/stm32f405-<hash>/``; None or
    ``fw_emu``: fw_emu).
    """
    from host.target.flash import default_build_dir, read_header
    from host.control.reference import SineReference
    from host.hil_sim.robot_config import load_robot
    from host.loop.runner import RunConfig, run_hil

    hdr = read_header(header_path)
    summ = hdr.summary()
    if require_hash(model_meta) != int(summ["hash"], 16):
        raise SoftLoopError(f"the model artifact (hash {model_meta['hash']}) is not the one header {header_path} "
                            f"was generated from (hash {summ['hash']}): run softloop codegen again")
    ws = model_meta.get("workspace")
    if not ws:
        raise SoftLoopError("the model artifact has no workspace description (a one-input arm with x and z "
                            "outputs, trained with this version of softloop train): no sine reference for it")
    board = target not in (None, "fw_emu")
    if board:
        from host.target.pil import default_image

        exe = Path(fw_binary) if fw_binary else default_image(target, header_path)  # refuses a DeePC header for the AVR
        if not exe.is_file():
            raise SoftLoopError(f"no {target} image for model {summ['hash']} at {exe}: run "
                                f"`softloop flash --target {target.split('-', 1)[1]} --header {header_path}` first")
    else:
        exe = Path(fw_binary) if fw_binary else default_build_dir("emu", hdr) / "fw_emu"
        if sensor is None and not exe.is_file():  # a real robot's board holds its own image
            raise SoftLoopError(f"no firmware image for model {summ['hash']} at {exe}: run "
                                f"`softloop flash --target emu --header {header_path}` first")
    cfg = load_robot(robot)
    ref = SineReference(ws, period_s=period_s)
    dims = summ.get("dims", {})
    header = {"hash": summ["hash"], "dt_s": hdr.dt_s,
              "horizon": dims.get("horizon"),
              # warm-up steps: the past window (T_ini samples; T_ini + 1 for the offset-free DeePC)
              "t_ini": dims.get("t_ini", 0) + dims.get("incremental", 0),
              "nu": dims.get("nu"), "ny": dims.get("ny"), "nx": dims.get("nx")}
    if header["dt_s"] is None:
        header["dt_s"] = float(model_meta["dt"])
    elif model_meta.get("dt") is not None and abs(header["dt_s"] - float(model_meta["dt"])) > 1e-6:
        raise SoftLoopError(f"header {header_path} says dt {header['dt_s']} s, the model artifact {model_meta['dt']} s")
    tick_dt = cfg.sim.dt_s
    drv = PredictiveDriver(header, ref, tick_dt)
    t0 = drv.t_ref0  # the reference's time origin: the first step the predictor can solve
    t_from = 0.0
    if duration_s is None:
        duration_s = t0 + period_s
    if duration_s <= t0:
        raise SoftLoopError(f"--duration {duration_s} s ends before the predictor's first solved step "
                            f"({t0:.2f} s: {drv.t_switch_s} s pre-roll + {drv.t_ini} warm-up "
                            f"steps of {drv.dt_model} s)")
    n = len(cfg.chambers)
    names = [c.name for c in cfg.chambers]
    ins = [names.index(i) for i in cfg.robot.inputs]

    def pressures(u):
        sp = [0.0] * n
        for j, c in enumerate(ins):
            sp[c] = u[j] if j < len(u) else 0.0
        return sp

    pre = pressures(ref.feedforward(0.0))
    drv.pre_roll = pre

    def hold(t):
        return pre

    def feedforward(t):
        return pressures(ref.feedforward(max(0.0, t - t0)))

    rc = RunConfig(robot=robot, link=link, duration_s=duration_s, program=hold, program_label="deepc-sine",
                   seed=seed, progress=progress, fw_binary=str(exe), driver=drv, can_log=can_log,
                   sensor=sensor, baud=baud, target=target)
    base_log = None
    if can_log is not None:
        can_log = Path(can_log)
        base_log = can_log.with_name(f"{can_log.stem}-baseline{can_log.suffix}")
    res = run_hil(rc)
    tm = res.telemetry
    # steps within the run (not those of the ticks after it, which only collect LINK_STATUS)
    last_step = (int(round(duration_s / tick_dt)) - drv.k_switch) // drv.P
    tm.solver = [r for r in tm.solver if r["step"] <= last_step]
    xi, zi = ws["x_index"], ws["z_index"]
    err = _errors_mm(res.log, ref, t0, t_from, (xi, zi))
    solved = [r for r in tm.solver if r["status"] == "SOLVED"]
    m = {"robot": robot, "link": link, "controller": hdr.kind_name,
         "model_hash": summ["hash"], "reference": ref.describe(), "duration_s": duration_s,
         "t_switch_s": drv.t_switch_s, "tracking_from_s": t0 + t_from, "model_dt_s": drv.dt_model,
         **_summary(err),
         "predictive_steps": len(tm.solver), "solver_status_counts": tm.solver_status_counts(),
         "solve_iterations_mean": (sum(r["iterations"] for r in solved) / len(solved)) if solved else None,
         "held_steps": sum(1 for r in tm.solver if r["held"]),
         "final_state": tm.state, "faults": tm.faults, "cap_exceeded_samples": res.metrics["cap_exceeded_samples"],
         "frames_dropped": res.metrics["frames_dropped"], "real_time_factor": res.metrics["real_time_factor"],
         "wall_s": res.metrics["wall_s"], "seed": seed}
    for k in ("live", "scored_on", "late_ticks", "max_late_s", "telemetry", "measurement_stream"):
        if k in res.metrics:  # a real robot's run (sensor): the live runtime's counts
            m[k] = res.metrics[k]
    logs = {"predictive": res.log}
    if baseline:
        rb = run_hil(RunConfig(robot=robot, link=link, duration_s=duration_s, program=feedforward,
                               program_label="open-loop feed-forward", seed=seed, progress=progress,
                               can_log=base_log, sensor=sensor, baud=baud, target=target,
                               fw_binary=str(exe) if board else None))
        eb = _errors_mm(rb.log, ref, t0, t_from, (xi, zi))
        m["baseline"] = {"controller": "pressure PID on the open-loop feed-forward u_ff(t) = g(z_ref(t))",
                         **_summary(eb), "final_state": rb.telemetry.state,
                         "real_time_factor": rb.metrics["real_time_factor"]}
        if m["mean_tracking_error_mm"] and eb:
            m["error_ratio_vs_baseline"] = m["mean_tracking_error_mm"] / m["baseline"]["mean_tracking_error_mm"]
        logs["baseline"] = rb.log
    if out is not None:
        from host.fileio import write_results
        from host.loop.mcap_log import tracking_reference, write_run_mcap
        from host.loop.runner import write_json, write_log_csv

        def metrics(path):
            d = path.parent
            m["files"] = {**{f"log_{k}": str(d / f"log_{k}.csv") for k in logs},
                          **{f"mcap_{k}": str(d / f"log_{k}.mcap") for k in logs},
                          "plot": str(d / "tracking.png"), "metrics": str(path)}
            if can_log is not None:
                m["files"]["can_log"] = str(can_log)
                if baseline:
                    m["files"]["can_log_baseline"] = str(base_log)
            write_json(m, path)

        writers = {f"log_{k}.csv": (lambda p, lg=lg: write_log_csv(lg, p)) for k, lg in logs.items()}
        writers.update({f"log_{k}.mcap": (lambda p, k=k, lg=lg: write_run_mcap(
            p, lg, channel_names=names, live=sensor is not None, solver=tm.solver if k == "predictive" else None,
            reference=tracking_reference(ref, t0, (xi, zi)),
            info={"robot": robot, "link": link, "run": k, "model_hash": summ["hash"], "seed": seed,
                  "duration_s": duration_s, "reference": ref.describe(),
                  "controller": f"{m['controller']} (firmware)" if k == "predictive" else m["baseline"]["controller"]}))
            for k, lg in logs.items()})
        writers["tracking.png"] = lambda p: plot_tracking(
            logs, ref, t0, t_from, (xi, zi), p, f"{robot}: {m['controller']} (firmware) vs open-loop baseline, "
            "sine reference", robot=robot, controller=f"{m['controller']} (firmware)"
            + (" vs open-loop baseline" if baseline else ""), model_hash=summ["hash"])
        writers["metrics.json"] = metrics
        write_results(Path(out), writers, "runs' logs, plot and metrics")
    return m


def _error_series(log: dict, ref, t0: float, t_from: float, idx=(0, 1)) -> tuple[list, list]:
    """(times, errors in mm) of the scored samples: :func:`_errors_mm` and the log times it scores."""
    return [v for v in log["t"] if v - t0 >= t_from], _errors_mm(log, ref, t0, t_from, idx)


def plot_tracking(logs: dict, ref, t0: float, t_from: float, idx, path: Path, title: str, *, robot=None,
                  controller=None, model_hash=None, when=None) -> None:
    """PNG: tip z and x against the reference over time (their y range: the tracked part); the
    tracking error against time of each run in ``logs`` (:func:`_errors_mm`, mean and max in the
    legend); tip z zoomed on the stretch where the runs' errors differ most (the largest error of
    a single run); the x-z path. Stamped (:func:`host.plots.stamp`) with ``robot``,
    ``controller`` (default: the runs' names) and ``model_hash``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from host.plots import error_panel, stamp

    path = Path(path)
    xi, zi = idx
    colour = {name: f"C{i}" for i, name in enumerate(logs)}
    zo = {name: 2.9 - 0.1 * i for i, name in enumerate(logs)}  # the first run (predictive) drawn on top
    fig = plt.figure(figsize=(10, 13), constrained_layout=True)
    gs = fig.add_gridspec(4, 2, height_ratios=[1, 1, 1, 1.25])
    az = fig.add_subplot(gs[0, :])
    axx = fig.add_subplot(gs[1, :], sharex=az)
    ae = fig.add_subplot(gs[2, :], sharex=az)
    azoom = fig.add_subplot(gs[3, 0])
    apath = fig.add_subplot(gs[3, 1])
    t = logs[next(iter(logs))]["t"]
    rt = [v for v in t if v - t0 >= 0]
    ry = [ref(v - t0) for v in rt]
    for ax, key, j, lab in ((az, "tip_z", zi, "tip z (mm)"), (axx, "tip_x", xi, "tip x (mm)")):
        ax.plot(rt, [1e3 * y[j] for y in ry], "k--", lw=1.4, label="reference", zorder=3)
        for name, lg in logs.items():
            ax.plot(lg["t"], [1e3 * v for v in lg[key]], lw=1, color=colour[name], label=name, zorder=zo[name])
        ax.axvline(t0 + t_from, color="grey", lw=0.8, ls=":")
        # the y range of the tracked part (the reference and the runs from t0 + t_from): the pre-roll's
        # rise from rest would otherwise squeeze the millimetres that tell the runs apart
        ys = [1e3 * y[j] for v, y in zip(rt, ry) if v - t0 >= t_from]
        ys += [1e3 * w for lg in logs.values() for v, w in zip(lg["t"], lg[key]) if v - t0 >= t_from]
        if ys:
            lo, hi = min(ys), max(ys)
            pad = 0.08 * (hi - lo) or 1.0
            ax.set_ylim(lo - pad, hi + pad)
        ax.set_ylabel(lab)
        ax.legend(loc="upper right", fontsize=8)
    az.set_title(title)
    series = {name: _error_series(lg, ref, t0, t_from, idx) for name, lg in logs.items()}
    for name, (te, ee) in series.items():
        error_panel(ae, te, ee, name, color=colour[name], zorder=zo[name])
    ae.axvline(t0 + t_from, color="grey", lw=0.8, ls=":")
    ae.set_xlabel("simulated time (s); dotted: first solved predictive step (the y ranges above: from there on)")
    ae.set_title("tracking error |tip - reference| against time", fontsize=9)
    errs = [np.asarray(e, dtype=float) for _, e in series.values()]
    te = np.asarray(next(iter(series.values()))[0], dtype=float)
    if te.size >= 2:
        if len(errs) > 1 and all(e.size == te.size for e in errs):
            k = int(np.nanargmax(np.abs(errs[0] - errs[1])))
            why = "where the errors differ most"
        else:
            k = int(np.nanargmax(errs[0]))
            why = "around the largest error"
        w = (te[-1] - te[0]) / 8
        lo = max(te[0], te[k] - w / 2)
        hi = min(te[-1], lo + w)
        lo = max(te[0], hi - w)
        rsel = [(v, y) for v, y in zip(rt, ry) if lo <= v <= hi]
        azoom.plot([v for v, _ in rsel], [1e3 * y[zi] for _, y in rsel], "k--", lw=1.4, label="reference", zorder=3)
        for name, lg in logs.items():
            sel = [(v, z) for v, z in zip(lg["t"], lg["tip_z"]) if lo <= v <= hi]
            azoom.plot([v for v, _ in sel], [1e3 * z for _, z in sel], lw=1.2, color=colour[name], label=name,
                       zorder=zo[name])
        for ax in (az, ae):
            ax.axvspan(lo, hi, color="0.88", zorder=0)
        azoom.set_title(f"tip z, {lo:.1f}-{hi:.1f} s (shaded above: {why})", fontsize=9)
        azoom.legend(fontsize=8)
    else:
        azoom.text(0.5, 0.5, "no scored samples", ha="center", va="center", transform=azoom.transAxes)
    azoom.set_xlabel("simulated time (s)")
    azoom.set_ylabel("tip z (mm)")
    ax = apath
    ax.plot([1e3 * y[xi] for y in ry], [1e3 * y[zi] for y in ry], "k--", lw=1.4, label="reference", zorder=3)
    for name, lg in logs.items():
        ax.plot([1e3 * v for v in lg["tip_x"]], [1e3 * v for v in lg["tip_z"]], lw=1, color=colour[name], label=name,
                zorder=zo[name])
    for lim, key, j in ((ax.set_xlim, "tip_x", xi), (ax.set_ylim, "tip_z", zi)):  # the tracked part, as above
        vs = [1e3 * y[j] for v, y in zip(rt, ry) if v - t0 >= t_from]
        vs += [1e3 * w for lg in logs.values() for v, w in zip(lg["t"], lg[key]) if v - t0 >= t_from]
        if vs:
            pad = 0.08 * (max(vs) - min(vs)) or 1.0
            lim(min(vs) - pad, max(vs) + pad)
    ax.set_xlabel("tip x (mm)")
    ax.set_ylabel("tip z (mm)")
    ax.set_title("x-z path (the tracked part)", fontsize=9)
    ax.legend(fontsize=8)
    stamp(fig, robot=robot, controller=controller or " vs ".join(logs), model_hash=model_hash, when=when)
    save_figure(fig, path, dpi=110)
