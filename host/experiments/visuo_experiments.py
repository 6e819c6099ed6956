"""The visuo-dynamic paper's experiments (seeds/001, Figs. 5-9) on the simulated six-input arm:
``softloop experiment visuo-static | visuo-dynamic | visuo-obstacle | visuo-analysis``.

Each shape experiment: build targets (a held-out frame, a drawn PNG shape, a tip point, a
sequence of shapes at given times, obstacles), optimise piecewise-linear inputs on the learned
model by dual annealing (:mod:`host.control.visuo_control`), then close the loop: the inputs go
to the firmware as a pressure set-point sequence in lockstep with the simulator
(:func:`host.loop.visuo_loop.run_inputs`) and the camera's frames are scored against the same
target. The table: target, predicted MSE (the model's, thresholded), achieved MSE (the
simulator's), time to optimise; PNGs of target, prediction and result.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from host.errors import SoftLoopError
from host.jsonout import dumps

__all__ = ["ExperimentOptions", "run_visuo_experiment", "EXPERIMENTS"]

_log = logging.getLogger(__name__)  # progress lines (softloop: info: ...; -q hides them)

EXPERIMENTS = ("visuo-static", "visuo-dynamic", "visuo-obstacle", "visuo-analysis")


@dataclass
class ExperimentOptions:
    model: Path
    dataset: Path
    out: Path
    knots: int = 4
    horizon_s: float = 3.0
    maxiter: int = 20
    maxfun: int | None = 600
    seed: int = 0
    link: str = "serial-socket"
    loop: bool = True            # close the loop on the simulator
    progress: bool = True
    robot: str = "six_input_arm"


def _say(opts, msg):
    if opts.progress:
        _log.info(msg)


def _held_out(model, dataset_path):
    """The validation trial's frames (model size, [0, 1]) and inputs."""
    from host.learn.datasets import load_dataset
    from host.learn.visuo import prepare_images

    ds = load_dataset(dataset_path)
    if not ds.has_images:
        raise SoftLoopError(f"{dataset_path}: the dataset has no images (softloop collect --images)")
    val = ds.val[0] if ds.val else ds.trials[-1]
    frames = prepare_images(val.images, model.image_size, "held-out frames").astype(np.float32) / 255.0
    return frames, val.u


def _rest_mask(model):
    from host.control.visuo_targets import otsu_mask

    U = np.zeros((1, 150, model.n_inputs))
    return otsu_mask(model.predict_batch(U)[0, -1])


def _pick_frames(frames, rest, k: int, min_gap: int):
    """k held-out frames far from the rest pose (most robot pixels off the rest mask), at least
    min_gap samples apart."""
    from host.control.visuo_targets import otsu_masks

    masks = otsu_masks(frames)
    score = np.count_nonzero(masks & ~rest[None], axis=(1, 2))
    order = np.argsort(-score)
    chosen: list[int] = []
    for i in order:
        if all(abs(int(i) - j) >= min_gap for j in chosen):
            chosen.append(int(i))
        if len(chosen) == k:
            break
    return chosen


def _drawn_shape(path: Path, n: int, sideways: float) -> Path:
    """A hand-drawn-like target written as a PNG mask: a stroke hanging from the top centre,
    curving sideways by ``sideways`` x its length at the end (x = n/2 + a s^2, y = L s)."""
    import cv2

    from host.control.visuo_targets import write_png_mask

    img = np.zeros((n, n), np.uint8)
    L = 0.6 * n
    s = np.linspace(0.0, 1.0, 40)
    pts = np.stack([n / 2 + sideways * L * s ** 2, L * np.sqrt(np.maximum(0.0, 1 - (sideways * s) ** 2)) * s], 1)
    cv2.polylines(img, [np.round(pts).astype(np.int32)], False, 255, thickness=max(2, n // 16))
    write_png_mask(path, img > 0)
    return path


def _close_loop(opts, model, res, target, obstacles, name, out: Path):
    from host.control.visuo_control import compare_run, plot_target_prediction_result
    from host.loop.visuo_loop import run_inputs
    from host.learn.visuo import prepare_images

    real = None
    cmp = None
    if opts.loop and res.usable:
        frames, _ = run_inputs(res.U, model.dt, robot=opts.robot, link=opts.link, seed=opts.seed)
        real = prepare_images(frames, model.image_size, "camera frames").astype(np.float32) / 255.0
        real = real[res.settle_steps:]
        cmp = compare_run(target, res.frames, real, model.dt, obstacles=obstacles)
    key = res.key_frames[-1] if res.key_frames else len(res.frames) - 1
    curves = {"predicted": res.cost_curve}
    if cmp is not None:
        curves["achieved (simulator)"] = np.array(cmp["real_mse"])
    mask = target.masks_at([key], len(res.frames), model.dt)[0]
    plot_target_prediction_result(out / f"{name}.png", mask, res.frames[key],
                                  None if real is None else real[key], cost_curves=curves, dt=model.dt,
                                  obstacles=obstacles, title=f"{name}: target, prediction, result",
                                  robot=opts.robot, controller=f"visuo control {name}, model {Path(opts.model).name}, "
                                  f"seed {opts.seed}")
    achieved = None if cmp is None else float(cmp["real_cost"] - sum(cmp["real_penalty"]))
    note = res.message
    if not res.usable:
        note += "; not sent to the robot"
    elif cmp is not None and cmp["real_collision_frames"]:
        note += f"; the simulated arm touched the obstacle in {cmp['real_collision_frames']} frame(s)"
    row = res.row(achieved_mse=achieved, note=note)
    row["target"] = name
    detail = {"result": res.describe(), "comparison": cmp}
    return row, detail


def _optimise(opts, model, target, *, obstacles=(), fraction=1.0, disabled=(), horizon_s=None,
              maxfun_scale: float = 1.0):
    from host.control.visuo_control import PiecewiseLinearInputs, optimise_inputs

    H = int(round((horizon_s or opts.horizon_s) / model.dt))
    inp = PiecewiseLinearInputs(opts.knots, H, model.n_inputs, model.u_range[1])
    maxfun = None if opts.maxfun is None else int(opts.maxfun * maxfun_scale)
    return optimise_inputs(model, target, inp, obstacles=obstacles, fraction=fraction, disabled=disabled,
                           maxiter=int(opts.maxiter * maxfun_scale), maxfun=maxfun, seed=opts.seed)


def _static(opts, model, frames, rest, out):
    from host.control.visuo_targets import ShapeTarget, TipTarget, tip_pixel, otsu_mask

    n = model.image_size
    i0, i1 = _pick_frames(frames, rest, 2, min_gap=90)
    cases = [
        ("held-out frame", ShapeTarget.from_image(frames[i0], n, name="held-out frame"), {}),
        ("drawn shape (PNG)", ShapeTarget.from_png(_drawn_shape(out / "drawn_shape.png", n, 0.35), n,
                                                   name="drawn shape (PNG)"), {}),
    ]
    tip = tip_pixel(otsu_mask(frames[i1]), (n / 2, 0.0))
    cases.append(("tip point", TipTarget(n, point=tip, name="tip point"), {}))
    cases.append(("held-out frame, input a1 disabled", ShapeTarget.from_image(frames[i0], n), {"disabled": (0,)}))
    cases.append(("held-out frame, inputs <= 50 %", ShapeTarget.from_image(frames[i0], n), {"fraction": 0.5}))
    return cases


def _dynamic(opts, model, frames, rest, out):
    from host.control.visuo_targets import SequenceTarget, otsu_mask

    n = model.image_size
    # consecutive held-out shapes 1 s apart: a sequence the arm really went through
    idx = _pick_frames(frames, rest, 1, 1)[0]
    step = int(round(1.0 / model.dt))
    idx = max(2 * step, min(idx, len(frames) - 1))
    seq = [(1.0, otsu_mask(frames[idx - 2 * step])), (2.0, otsu_mask(frames[idx - step])),
           (3.0, otsu_mask(frames[idx]))]
    return [("sequence of 3 held-out shapes at 1, 2, 3 s", SequenceTarget(seq, n, name="shape sequence"),
             {"horizon_s": 3.2})]


def _obstacle(opts, model, frames, rest, out):
    """A box placed on the path the unconstrained solution takes to a held-out shape (off the
    shape itself): the constrained search must find a detour; and a tip target between two walls."""
    from host.control.visuo_targets import (ShapeTarget, TipTarget, box_obstacle, gap_obstacle, otsu_mask,
                                            otsu_masks, tip_pixel)

    n = model.image_size
    i0 = _pick_frames(frames, rest, 1, 1)[0]
    goal = otsu_mask(frames[i0])
    free = _optimise(opts, model, ShapeTarget(goal, n, name="unconstrained"))
    import cv2

    h = max(2, n // 20)
    # off the goal and off the rest pose (the arm must not start inside the box), with a margin
    k = np.ones((2 * h + 3, 2 * h + 3), np.uint8)
    keep_out = cv2.dilate((goal | rest).astype(np.uint8), k).astype(bool)
    path = otsu_masks(free.frames) & ~keep_out[None]
    # the box: a square of n/10 around the centroid of the pixels the free path sweeps off the goal,
    # in its lower half (where the arm moves most)
    ys, xs = np.nonzero(path.any(0))
    keep = ys > np.median(ys) if ys.size else ys
    if ys.size and keep.any():
        cy, cx = int(np.mean(ys[keep])), int(np.mean(xs[keep]))
    else:
        cy, cx = int(0.6 * n), int(0.6 * n)
    box = box_obstacle(n, max(cx - h, 0), max(cy - h, 0), min(cx + h, n - 1), min(cy + h, n - 1)) & ~goal & ~rest
    tip = tip_pixel(goal, (n / 2, 0.0))
    gap_y = int(min(tip[1], n - 4))
    half = max(4, n // 10)
    gap = gap_obstacle(n, max(gap_y - 2, 0), int(max(tip[0] - half, 0)), int(min(tip[0] + half, n - 1)), 3)
    more = {"maxfun_scale": 2.5}
    return [
        ("go around a box to a held-out shape", ShapeTarget(goal, n, name="box"), {"obstacles": (box,), **more}),
        ("tip into the gap between two walls", TipTarget(n, point=tip, name="gap"), {"obstacles": (gap,), **more}),
    ]


def run_visuo_experiment(name: str, opts: ExperimentOptions) -> dict:
    """Run one experiment; returns {"experiment", "rows", "details", "files"} (rows: the table)."""
    from host.control.visuo_control import markdown_table, write_rows_json
    from host.learn.visuo import load_model

    if name not in EXPERIMENTS:
        raise SoftLoopError(f"unknown experiment {name!r} (known: {', '.join(EXPERIMENTS)})")
    if not Path(opts.model).exists():
        raise SoftLoopError(f"model {opts.model} does not exist: train one with softloop train visuo")
    model = load_model(opts.model)
    import torch

    torch.set_num_threads(1)   # faster than 2 for the small batches of the search, on this 2-core VM
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    if name == "visuo-analysis":
        return _analysis(opts, model, out)
    frames, _ = _held_out(model, opts.dataset)
    rest = _rest_mask(model)
    cases = {"visuo-static": _static, "visuo-dynamic": _dynamic, "visuo-obstacle": _obstacle}[name](
        opts, model, frames, rest, out)
    rows, details = [], {}
    for k, (label, target, kw) in enumerate(cases):
        _say(opts, f"{name}: [{k + 1}/{len(cases)}] {label}: optimising ...")
        res = _optimise(opts, model, target, **kw)
        _say(opts, f"  {res.message} ({res.optimise_s:.1f} s, {res.n_evaluations} evaluations)"
                   + ("; closing the loop on the simulator" if opts.loop and res.usable else ""))
        row, det = _close_loop(opts, model, res, target, kw.get("obstacles", ()), f"{k + 1}_{_slug(label)}", out)
        if "maxfun_scale" in kw:
            det["search_scale"] = kw["maxfun_scale"]
        row["target"] = label
        rows.append(row)
        details[label] = det
    table = markdown_table(rows)
    (out / "table.md").write_text(table + "\n")
    write_rows_json(out / "table.json", rows)
    (out / "details.json").write_text(dumps(details, indent=1))
    return {"experiment": name, "rows": rows, "table": table, "details": details,
            "files": {"table": str(out / "table.md"), "json": str(out / "table.json"),
                      "pngs": sorted(str(p) for p in out.glob("[0-9]*_*.png"))}}


def _analysis(opts, model, out: Path) -> dict:
    """The decay and limit-cycle analyses, model against simulator."""
    from host.control.visuo_control import markdown_table, write_rows_json
    from host.loop.visuo_loop import decay_sequences, run_inputs
    from host.learn import visuo_analysis as va
    from host.learn.visuo import prepare_images

    dt = model.dt
    lo, hi = model.u_range

    def row(name, note):
        return {"target": name, "predicted_mse": None, "achieved_mse": None, "optimise_s": None,
                "n_evaluations": None, "note": note}

    _say(opts, "visuo-analysis: decay from random hidden states (model) ...")
    dm = va.decay_analysis(model, n_trials=20, duration_s=8.0, seed=opts.seed)
    rows = [row("decay: model, random hidden state, zero input",
                f"decay rate {dm.rate:.2f} 1/s, 99 % MSE drop at {dm.t99:.2f} s")]
    real = None
    if opts.loop:
        _say(opts, "visuo-analysis: decay on the simulator (a random input held 3 s, then removed) ...")
        seqs = decay_sequences(4, dt, hi, robot=opts.robot, link=opts.link, seed=opts.seed)
        seqs = np.stack([prepare_images(q, model.image_size) for q in seqs]).astype(np.float32) / 255.0
        real = va.decay_from_images(seqs, dt)
        rows.append(row("decay: simulator, input removed",
                        f"decay rate {real.rate:.2f} 1/s, 99 % MSE drop at {real.t99:.2f} s"))
    va.plot_decay(dm, out / "decay.png", real=real, robot=opts.robot,
                  controller=f"visuo-analysis: decay, model {Path(opts.model).name}, seed {opts.seed}")
    _say(opts, "visuo-analysis: limit cycle, noisy oscillatory inputs for 5 s then clean ...")
    period, noise_until, dur = 3.0, 5.0, 12.0
    u_clean = va.oscillatory_inputs(dur, dt, period, lo, hi)
    u_noisy = va.make_noisy_inputs(u_clean, 0.15 * (hi - lo), noise_until, dt, seed=opts.seed, u_range=(lo, hi))
    rn = rc = None
    if opts.loop:
        fn, _ = run_inputs(u_noisy, dt, robot=opts.robot, link=opts.link, seed=opts.seed)
        fc, _ = run_inputs(u_clean, dt, robot=opts.robot, link=opts.link, seed=opts.seed)
        rn = prepare_images(fn, model.image_size).astype(np.float32) / 255.0
        rc = prepare_images(fc, model.image_size).astype(np.float32) / 255.0
    lc = va.limit_cycle_analysis(model, u_clean, 0.15 * (hi - lo), noise_until, seed=opts.seed, u_noisy=u_noisy,
                                 period_s=period, real_noisy_images=rn, real_clean_images=rc)
    note = f"model: max MSE deviation {lc.max_deviation:.4f}, steady after {lc.t_steady:.2f} s"
    if rn is not None:
        note += (f"; simulator: max MSE deviation {lc.real_max_deviation:.4f}, steady after "
                 f"{getattr(lc, 'real_t_steady', float('nan')):.2f} s")
    va.plot_limit_cycle(lc, out / "limit_cycle.png", noise_until_s=noise_until, robot=opts.robot,
                        controller=f"visuo-analysis: limit cycle, model {Path(opts.model).name}, seed {opts.seed}")
    rows.append(row(f"limit cycle: {period:g} s period, noise 15 % of the range for {noise_until:g} s", note))
    table = markdown_table(rows)
    (out / "table.md").write_text(table + "\n")
    write_rows_json(out / "table.json", rows)
    return {"experiment": "visuo-analysis", "rows": rows, "table": table,
            "details": {"decay_model": {"rate": dm.rate, "t99": dm.t99},
                        "decay_simulator": None if real is None else {"rate": real.rate, "t99": real.t99},
                        "limit_cycle": {"max_deviation": lc.max_deviation, "t_steady": lc.t_steady,
                                        "real_max_deviation": lc.real_max_deviation}},
            "files": {"table": str(out / "table.md"), "decay": str(out / "decay.png"),
                      "limit_cycle": str(out / "limit_cycle.png")}}


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in s.lower()).strip("_")[:40]


