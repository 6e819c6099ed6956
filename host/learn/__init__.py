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

#: method name -> (module, fit function or estimator class with .fit(ds))
METHODS = {
    "era": ("host.learn.era", "ERA"),
    "dmdc": ("host.learn.dmdc", "DMDc"),
    "opinf": ("host.learn.opinf", "fit_opinf"),
    "lopinf": ("host.learn.lopinf", "fit_lopinf"),
    "edmd": ("host.learn.edmd", "fit_edmd"),
}


def fit_function(method: str):
    """A function ``f(ds, **options) -> model`` for ``method``."""
    from host.learn.errors import DataError

    if method not in METHODS:
        raise DataError(f"unknown method {method!r}: choose one of {', '.join(METHODS)}")
    mod, name = METHODS[method]
    obj = getattr(import_module(mod), name)
    if isinstance(obj, type):
        return lambda ds, **options: obj(**options).fit(ds)
    return obj


def fit(method: str, ds, **options):
    """Fit ``method`` on the training trials of ``ds`` with the given options.

    An option the estimator does not take is refused with the options it does take.
    """
    import inspect

    from host.learn.errors import DataError

    mod, name = METHODS.get(method, (None, None))
    f = fit_function(method)
    target = getattr(import_module(mod), name)
    params = inspect.signature(target).parameters
    unknown = [k for k in options if k not in params]
    if unknown:
        takes = [p for p in params if p not in ("self", "ds")]
        raise DataError(f"{method} has no option {', '.join(unknown)}; it takes: {', '.join(takes)}")
    return f(ds, **options)
