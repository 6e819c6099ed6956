"""System identification and learned models (issue: learning stack).

Public entry points::

    from host.learn import fit, METHODS
    model = fit("dmdc", dataset, r=8)          # -> a LinearModel
    model.predict(model.estimate_state(y_hist, u_hist, x_now), u_seq)
    save_artifact(model.to_artifact(), "model.npz")

Each method lives in its own module and is imported on first use.
"""

from __future__ import annotations

from importlib import import_module

#: method name -> (module, fit function)
METHODS = {
    "era": ("host.learn.era", "fit_era"),
    "dmdc": ("host.learn.dmdc", "fit_dmdc"),
    "opinf": ("host.learn.opinf", "fit_opinf"),
    "lopinf": ("host.learn.lopinf", "fit_lopinf"),
    "edmd": ("host.learn.edmd", "fit_edmd"),
}


def fit_function(method: str):
    """The fit function of ``method``."""
    from host.learn.errors import DataError

    if method not in METHODS:
        raise DataError(f"unknown method {method!r}: choose one of {', '.join(METHODS)}")
    mod, fn = METHODS[method]
    return getattr(import_module(mod), fn)


def fit(method: str, ds, **options):
    """Fit ``method`` on the training trials of ``ds`` with the given options."""
    return fit_function(method)(ds, **options)
