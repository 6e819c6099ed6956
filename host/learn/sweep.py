"""ROM sweeps (the ROM paper's Fig. 4a/4b): prediction error against the ROM dimension r and
against the amount of training data, for ERA, DMDc, OpInf and LOpInf."""

from __future__ import annotations

import math
from pathlib import Path

from host.fileio import save_figure
from host.learn import fit
from host.learn.datasets import Dataset, Trial
from host.learn.errors import SoftLoopError
from host.learn.evaluate import evaluate

SWEEP_METHODS = ("era", "dmdc", "opinf", "lopinf")
#: the option that sets each method's reduced dimension
RANK_OPTION = {"era": "r", "dmdc": "r", "opinf": "r", "lopinf": "r"}


def truncate(ds: Dataset, fraction: float) -> Dataset:
    """The first ``fraction`` of every training trial (validation trials unchanged): less data,
    still split by trial."""
    out = []
    for tr in ds.trials:
        if tr.split == "train":
            n = max(2, int(round(len(tr) * fraction)))
            out.append(Trial(t=tr.t[:n], u=tr.u[:n], y=tr.y[:n], x=None if tr.x is None else tr.x[:n],
                             name=tr.name, split=tr.split))
        else:
            out.append(tr)
    return ds.subset(out)


def _score(method: str, ds: Dataset, horizon: int, stride: int, **opts):
    try:
        model = fit(method, ds, **opts)
        res = evaluate(model, ds, horizons=[horizon], stride=stride)
        return res["horizons"][0]["rmse"], None
    except SoftLoopError as e:
        return None, str(e)


def horizon_steps(ds: Dataset, horizon: int | None = None) -> int:
    """The sweep's prediction horizon in steps: ``horizon``, default 1 s of ``ds``."""
    return horizon or max(1, int(round(1.0 / ds.dt)))


def rom_point(ds: Dataset, method: str, *, r: int | None = None, fraction: float | None = None,
              fraction_rank: int = 6, horizon: int | None = None, stride: int = 5) -> dict:
    """One fit of :func:`rom_sweep`: ``method`` at rank ``r`` on all of ``ds``, or at
    ``fraction_rank`` on the first ``fraction`` of each training trial (exactly one of ``r`` and
    ``fraction``). Returns {"rmse" (None: the estimator refused), "reason" (why, else None),
    "train_samples", "horizon_steps", "horizon_s", "units"}."""
    if (r is None) == (fraction is None):
        raise SoftLoopError("a ROM-sweep point takes a rank r or a data fraction, one of the two")
    h = horizon_steps(ds, horizon)
    sub = ds if fraction is None else truncate(ds, fraction)
    rmse, why = _score(method, sub, h, stride, **{RANK_OPTION[method]: r if fraction is None else fraction_rank})
    return {"rmse": rmse, "reason": why, "train_samples": sum(len(tr) for tr in sub.train), "horizon_steps": h,
            "horizon_s": h * ds.dt, "units": ds.units.get("y", "")}


def sweep_points(ranks, fractions, methods=SWEEP_METHODS) -> list[tuple[str, float, str]]:
    """The sweep's fits in :func:`rom_sweep`'s order: ("r", r, method) for every rank, then
    ("fraction", f, method) for every fraction."""
    return [("r", r, m) for r in ranks for m in methods] + [("fraction", f, m) for f in fractions for m in methods]


def assemble_sweep(ranks, fractions, fraction_rank: int, methods, results: list[dict], horizon: int,
                   horizon_s: float, units: str) -> dict:
    """:func:`rom_sweep`'s result from the :func:`rom_point` results of :func:`sweep_points`
    (same order)."""
    pts = sweep_points(ranks, fractions, methods)
    if len(results) != len(pts):
        raise SoftLoopError(f"{len(results)} ROM-sweep results for {len(pts)} fits")
    failures = []
    rows: dict = {}
    for (kind, v, m), res in zip(pts, results):
        row = rows.setdefault((kind, v), {"r": v} if kind == "r" else {"fraction": v,
                                                                       "train_samples": res["train_samples"]})
        row[m] = res["rmse"]
        if res["reason"]:
            failures.append({"method": m, kind: v, "reason": res["reason"]})
    by_rank = [rows[("r", r)] for r in ranks]
    by_data = [rows[("fraction", f)] for f in fractions]
    return {"horizon_steps": horizon, "horizon_s": horizon_s, "units": units,
            "fraction_rank": fraction_rank, "methods": list(methods), "by_rank": by_rank, "by_data": by_data,
            "failures": failures}


def rom_sweep(ds: Dataset, ranks=(2, 4, 6, 8, 10, 12), fractions=(0.1, 0.25, 0.5, 1.0), fraction_rank: int = 6,
              horizon: int | None = None, stride: int = 5, methods=SWEEP_METHODS, progress=None) -> dict:
    """Validation RMSE at ``horizon`` steps (default 1 s) against r and against training data.

    Returns {"horizon_steps", "horizon_s", "units", "by_rank": [{"r", method: rmse|None, ...}],
    "by_data": [{"fraction", "train_samples", method: rmse|None, ...}], "failures": [...]} where
    a None marks a fit the estimator refused (its reason is in "failures"). The fits one after
    another here; ``softloop experiment rom-sweep`` runs each as a point of a sweep
    (:func:`rom_point`, gathered by :func:`assemble_sweep`).
    """
    horizon = horizon_steps(ds, horizon)
    results = []
    for kind, v, m in sweep_points(ranks, fractions, methods):
        results.append(rom_point(ds, m, **({"r": v} if kind == "r" else {"fraction": v}),
                                 fraction_rank=fraction_rank, horizon=horizon, stride=stride))
        if progress:
            progress()
    return assemble_sweep(ranks, fractions, fraction_rank, methods, results, horizon, horizon * ds.dt,
                          ds.units.get("y", ""))


def sweep_table(res: dict) -> str:
    ms = res["methods"]

    def f(v):
        return "refused" if v is None else f"{v:.4g}"

    lines = [f"Validation RMSE at {res['horizon_steps']} steps ({res['horizon_s']:.2f} s), {res['units']}",
             "", "| r | " + " | ".join(ms) + " |", "|---" * (len(ms) + 1) + "|"]
    lines += ["| " + " | ".join([str(row["r"])] + [f(row[m]) for m in ms]) + " |" for row in res["by_rank"]]
    lines += ["", f"| training data (r = {res['fraction_rank']}) | samples | " + " | ".join(ms) + " |",
              "|---" * (len(ms) + 2) + "|"]
    lines += ["| " + " | ".join([f"{row['fraction'] * 100:.0f} %", str(row["train_samples"])] +
                                [f(row[m]) for m in ms]) + " |" for row in res["by_data"]]
    return "\n".join(lines)


def plot_sweep(res: dict, path: Path, title: str, *, robot=None, controller=None, model_hash=None,
               when=None) -> None:
    """PNG: prediction RMSE against the ROM dimension and against the training data, one line a
    method; stamped (:func:`host.plots.stamp`) with ``robot`` (default ``res["robot"]``) and
    ``controller`` (default "rom-sweep" and the methods)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from host.plots import stamp

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2), constrained_layout=True)
    for m in res["methods"]:
        xs = [row["r"] for row in res["by_rank"] if row[m] is not None]
        ys = [row[m] for row in res["by_rank"] if row[m] is not None]
        a.semilogy(xs, ys, "o-", label=m)
        xs = [row["train_samples"] for row in res["by_data"] if row[m] is not None]
        ys = [row[m] for row in res["by_data"] if row[m] is not None]
        b.loglog(xs, ys, "o-", label=m)
    a.set_xlabel("ROM dimension r")
    b.set_xlabel(f"training samples (r = {res['fraction_rank']})")
    for ax in (a, b):
        ax.set_ylabel(f"RMSE at {res['horizon_s']:.2f} s ({res['units']})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    stamp(fig, robot=robot if robot is not None else res.get("robot"),
          controller=controller or f"rom-sweep: {', '.join(res['methods'])}", model_hash=model_hash, when=when)
    save_figure(fig, path, dpi=110)


def finite_or_none(v):
    return v if v is not None and math.isfinite(v) else None
