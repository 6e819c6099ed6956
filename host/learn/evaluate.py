"""Open-loop prediction error on the validation trials, beside persistence and ARX.

For each start point k of each validation trial (every ``stride`` samples, once the model's
history is available), the model's state is estimated from data up to k only, and the model
predicts y[k+1..k+H] from the recorded inputs u[k..k+H]. The error at horizon h is the Euclidean
norm of y_hat[k+h] - y[k+h]; the RMSE at h is over all start points. The baselines are scored on
exactly the same start points.
"""

from __future__ import annotations

import math

import numpy as np

from host.learn.baselines import ARX, Persistence
from host.learn.datasets import Dataset
from host.learn.errors import DataError


def default_horizons(dt: float) -> list[int]:
    """1, 5, 10 steps and 1 s."""
    one_s = max(1, int(round(1.0 / dt)))
    return sorted({1, 5, 10, one_s})


def prediction_errors(model, ds: Dataset, horizons: list[int], starts: dict[int, list[int]]) -> dict[int, np.ndarray]:
    """Errors per horizon over the given start points {trial index in ds.val: [k, ...]}."""
    H = max(horizons)
    errs = {h: [] for h in horizons}
    for ti, tr in enumerate(ds.val):
        for k in starts.get(ti, []):
            s = model.n_past
            x_now = tr.x[k] if tr.x is not None else None
            x0 = model.estimate_state(tr.y[k - s: k + 1], tr.u[k - s: k + 1], x_now)
            yhat = model.predict(x0, tr.u[k: k + H + 1])
            for h in horizons:
                errs[h].append(float(np.linalg.norm(yhat[h - 1] - tr.y[k + h])))
    return {h: np.asarray(v) for h, v in errs.items()}


def start_points(ds: Dataset, n_past: int, H: int, stride: int) -> dict[int, list[int]]:
    out = {}
    for ti, tr in enumerate(ds.val):
        ks = list(range(n_past, len(tr.y) - H, stride))
        if ks:
            out[ti] = ks
    if not out:
        raise DataError(f"no validation trial is longer than the history ({n_past}) plus the longest "
                        f"horizon ({H} samples): shorten the horizons or add validation data")
    return out


def evaluate(model, ds: Dataset, horizons: list[int] | None = None, stride: int = 1,
             arx_orders: tuple[int, int] = (2, 2)) -> dict:
    """RMSE of ``model`` at each horizon, with persistence and ARX on the same windows.

    Returns ``{"method", "dt", "n_val_trials", "n_windows", "horizons": [{"steps", "seconds",
    "rmse", "persistence_rmse", "arx_rmse"}, ...]}``.
    """
    if not ds.val:
        raise DataError("the dataset has no validation trials (split 'val')")
    horizons = sorted(set(horizons or default_horizons(ds.dt)))
    if horizons[0] < 1:
        raise DataError(f"horizons must be >= 1 step (got {horizons})")
    arx = ARX(*arx_orders).fit(ds)
    pers = Persistence()
    n_past = max(model.n_past, arx.n_past, pers.n_past)
    H = max(horizons)
    starts = start_points(ds, n_past, H, stride)
    e_model = prediction_errors(model, ds, horizons, starts)
    e_pers = prediction_errors(pers, ds, horizons, starts)
    e_arx = prediction_errors(arx, ds, horizons, starts)

    def rmse(e):
        return float(math.sqrt(np.mean(e ** 2))) if len(e) else None

    return {
        "method": model.method,
        "dt": ds.dt,
        "units": ds.units.get("y", ""),
        "n_val_trials": len(starts),
        "n_windows": int(sum(len(v) for v in starts.values())),
        "horizons": [{"steps": h, "seconds": h * ds.dt, "rmse": rmse(e_model[h]),
                      "persistence_rmse": rmse(e_pers[h]), "arx_rmse": rmse(e_arx[h])} for h in horizons],
    }
