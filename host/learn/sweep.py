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


def rom_sweep(ds: Dataset, ranks=(2, 4, 6, 8, 10, 12), fractions=(0.1, 0.25, 0.5, 1.0), fraction_rank: int = 6,
              horizon: int | None = None, stride: int = 5, methods=SWEEP_METHODS, progress=None) -> dict:
    """Validation RMSE at ``horizon`` steps (default 1 s) against r and against training data.

    Returns {"horizon_steps", "horizon_s", "units", "by_rank": [{"r", method: rmse|None, ...}],
    "by_data": [{"fraction", "train_samples", method: rmse|None, ...}], "failures": [...]} where
    a None marks a fit the estimator refused (its reason is in "failures").
    """
    horizon = horizon or max(1, int(round(1.0 / ds.dt)))
    failures = []
    by_rank = []
    for r in ranks:
        row = {"r": r}
        for m in methods:
            row[m], why = _score(m, ds, horizon, stride, **{RANK_OPTION[m]: r})
            if why:
                failures.append({"method": m, "r": r, "reason": why})
            if progress:
                progress()
        by_rank.append(row)
    by_data = []
    for f in fractions:
        sub = truncate(ds, f)
        row = {"fraction": f, "train_samples": sum(len(tr) for tr in sub.train)}
        for m in methods:
            row[m], why = _score(m, sub, horizon, stride, **{RANK_OPTION[m]: fraction_rank})
            if why:
                failures.append({"method": m, "fraction": f, "reason": why})
            if progress:
                progress()
        by_data.append(row)
    return {"horizon_steps": horizon, "horizon_s": horizon * ds.dt, "units": ds.units.get("y", ""),
            "fraction_rank": fraction_rank, "methods": list(methods), "by_rank": by_rank, "by_data": by_data,
            "failures": failures}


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


def plot_sweep(res: dict, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    save_figure(fig, path, dpi=110)


def finite_or_none(v):
    return v if v is not None and math.isfinite(v) else None
