"""``softloop train deepc``: DeePC data from a dataset's training trials -> condensed QP -> artifact.

The artifact (:func:`host.learn.model.save_artifact`) holds exactly the header contract's arrays
(see :mod:`host.codegen.header`), in double:

    H (N m, N m), F_ini (N m, T_ini (m + p)), F_ref (N m, N p), A_con (N m or 0, N m),
    u_min, u_max, du_max (m,)   (du_max 1e30 when there is no rate limit; A_con then (0, N m))

plus, for the host controller, F_uref (N m, N m; the input-reference term, which the firmware
does not use: it takes u_ref = 0) and the prediction maps M (N p, N m), M_ini (N p, T_ini (m+p)),
M_ref (N p, N p) (y = M U + M_ini z_ini + M_ref y_ref), and the data matrix's singular values.
The meta has the dimensions under the header's names (nu, ny, nx, t_ini, horizon, qp_n, qp_m),
dt, units, channel names, the DeePC settings and the contract's hash (over the float32 arrays).

The offset-free DeePC (``incremental=True``, :class:`host.control.deepc.IncrementalDeePC`) adds
F_prev (N m, m) to the contract's arrays and M_prev (N p, m) to the host's (its q and prediction
take u_prev; z_ini holds increments and y_ref enters less y(t-1)); its meta has ``incremental``
1, which the header's hash covers.

The condensed QP of :meth:`host.control.deepc.DeePC.condense` is already in the contract's
convention (1/2 U^T H U + q^T U; z_ini = [u_ini; y_ini], time-major; U and y_ref time-major);
its ``A_con`` stacks [I (box); D (rate)], and the box rows are the contract's u_min / u_max
bounds on U, so the contract's A_con is D alone, and its bounds are per input (m,), not per step.
"""

from __future__ import annotations

import numpy as np

from host.codegen.header import INFTY, model_hash
from host.learn.datasets import Dataset
from host.control.deepc import DeePC, IncrementalDeePC
from host.learn.deepc import deepc_data, incremental_data, truncate_columns
from host.learn.errors import DataError, ModelError
from host.learn.model import ARTIFACT_VERSION

__all__ = ["PAPER_DEFAULTS", "DEMO_DEEPC", "select_outputs", "train_deepc", "deepc_artifact"]

#: DeePC paper, section IV-C (weights in the units of its data)
PAPER_DEFAULTS = dict(T_ini=30, N=45, r=200, lambda_y=1000.0, lambda_g=300.0, Q=0.1, R=1e-5)

#: the demo's DeePC: the paper's sizes (T_ini 30, N 45, r 200, 8 Hz, u in [0, 90 psi]) and its
#: weights in SI units (Q 0.1 per mm^2 = 1e5 per m^2, R 1e-5 per psi^2 = 2.1e-13 per Pa^2,
#: lambda_y 1000 per mm^2), all times 1e6 so that H is O(1) for the firmware's float32 solver
#: (the minimiser does not change); lambda_g tuned on the simulator (see README); strings where
#: they are passed on as command-line arguments (softloop demo)
DEMO_DEEPC = dict(sample_hz=8.0, trials=5, duration_s=60.0, t_ini=30, horizon=45, r=200, q="1e11",
                  r_weight="2.1e-7", lambda_y=1e15, lambda_g=3e8, u_min="0", u_max="620528")


def select_outputs(ds: Dataset, outputs) -> list[int]:
    """Output channel indices from names or indices (None: all)."""
    if outputs is None:
        return list(range(ds.p))
    idx = []
    for o in outputs:
        o = str(o).strip()
        if o in ds.output_names:
            idx.append(ds.output_names.index(o))
        elif o.lstrip("-").isdigit() and 0 <= int(o) < ds.p:
            idx.append(int(o))
        else:
            raise DataError(f"unknown output {o!r}: the dataset's outputs are {ds.output_names or list(range(ds.p))} "
                            f"(names or indices 0..{ds.p - 1})")
    if len(set(idx)) != len(idx):
        raise DataError(f"output(s) given twice: {outputs}")
    return idx


def _per_channel(v, k: int, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(k, float(a[0]))
    if a.shape != (k,):
        raise ModelError(f"{name} must be one value or {k} values (one per channel), got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ModelError(f"{name} must be finite, got {a.tolist()}")
    return a


def train_deepc(ds: Dataset, T_ini: int = 30, N: int = 45, r="auto", lambda_y: float = 1000.0,
                lambda_g: float = 300.0, Q=0.1, R=1e-5, u_min=None, u_max=None, du_max=None, outputs=None,
                n: int | None = None, truncate: int | None = None, incremental: bool = False):
    """DeePC from the training trials of ``ds``; returns (artifact, controller).

    Parameters
    ----------
    ds : Dataset
    T_ini, N : int          past and future lengths
    r : "auto", int or None SVD reduction to r columns; "auto": 200 (the paper) when the data
                            matrix has more than 200 rows and columns, else none; None / 0: none
    lambda_y, lambda_g : float > 0
    Q : scalar or (p,)      output weight;  R : scalar or (m,) input weight
    u_min, u_max : scalar, (m,) or None (None: the training inputs' range)
    du_max : scalar, (m,) or None (no rate limit)
    outputs : list of names / indices or None (all)
    n : int or None         state dimension for the persistency check (order T_ini + N + n)
    truncate : int or None  keep only the first ``truncate`` Hankel columns (plain truncation, the
                            paper's comparison for the SVD reduction; not with r)
    incremental : bool      the offset-free DeePC (host.control.deepc.IncrementalDeePC): the same
                            problem on the input and output increments; the header then has
                            SL_MODEL_DEEPC_INCREMENTAL 1 and the array F_prev

    Raises NotPersistentlyExcitingError (too little / too poor data, with the ranks), ModelError.
    """
    train = ds.train
    if not train:
        raise DataError("the dataset has no training trials")
    oi = select_outputs(ds, outputs)
    trials = [(tr.u, tr.y[:, oi]) for tr in train]
    m, p = ds.m, len(oi)
    data = (incremental_data if incremental else deepc_data)(trials, T_ini, N, n=n)
    rows, cols = data.H.shape
    r_given = r
    if truncate is not None:
        if r not in (None, 0, "auto"):
            raise ModelError("truncation and SVD reduction are alternatives: give --truncate or --r, not both")
        data = truncate_columns(data, truncate)
        r = None
    if r == "auto":
        r = PAPER_DEFAULTS["r"] if min(rows, cols) > PAPER_DEFAULTS["r"] else None
    elif r is not None and int(r) == 0:
        r = None
    u_all = np.vstack([tr.u for tr in train])
    lo = u_all.min(axis=0) if u_min is None else _per_channel(u_min, m, "u_min")
    hi = u_all.max(axis=0) if u_max is None else _per_channel(u_max, m, "u_max")
    dmax = None if du_max is None else _per_channel(du_max, m, "du_max")
    ctl = (IncrementalDeePC if incremental else DeePC)(data, T_ini, N, Q=Q, R=R, lambda_y=lambda_y,
                                                       lambda_g=lambda_g, u_min=lo, u_max=hi, du_max=dmax,
                                                       r=None if r is None else int(r))
    settings = {"T_ini": int(T_ini), "N": int(N), "r": None if r is None else int(r),
                "r_requested": r_given if r_given in (None, "auto") else int(r_given),
                "lambda_y": float(lambda_y), "lambda_g": float(lambda_g),
                "Q": np.asarray(Q, dtype=float).tolist(), "R": np.asarray(R, dtype=float).tolist(),
                "u_min": lo.tolist(), "u_max": hi.tolist(), "du_max": None if dmax is None else dmax.tolist(),
                "n_check": n, "truncate": None if truncate is None else int(truncate)}
    if incremental:
        settings["incremental"] = True
    extra = {"hankel_rows": int(rows), "hankel_columns": int(cols), "trial_columns": data.trial_columns,
             "train_trials": len(train), "output_index": oi,
             "pe_rank": None if data.pe is None else int(data.pe["rank"])}
    return deepc_artifact(ctl, ds, settings, oi, extra), ctl


def deepc_artifact(ctl, ds: Dataset, settings: dict, output_index=None, extra=None) -> dict:
    """The artifact of a DeePC or offset-free DeePC controller (arrays of the header contract +
    host extras, meta; ``incremental`` 1 in the meta and F_prev, M_prev in the arrays for the
    offset-free one)."""
    C = ctl.condense()
    m, p, Ti, Nh = ctl.m, ctl.p, ctl.T_ini, ctl.N
    Nm = Nh * m
    if ctl.has_y_bounds:
        raise ModelError("output bounds are not part of the firmware's model header contract; train without "
                         "y_min / y_max")

    def per_input(v, name):
        b = np.asarray(v, dtype=float).reshape(Nh, m)
        if not np.all(b == b[0]):
            raise ModelError(f"{name} varies over the horizon; the header holds one bound per input")
        return np.clip(b[0], -INFTY, INFTY)

    rate = ctl.du_max is not None
    arrays = {"H": C["H"], "F_ini": C["F_ini"], "F_ref": C["F_ref"],
              "A_con": C["D"] if rate else np.zeros((0, Nm)),
              "u_min": per_input(C["u_min"], "u_min"), "u_max": per_input(C["u_max"], "u_max"),
              "du_max": per_input(C["du_max"], "du_max") if rate else np.full(m, INFTY),
              "F_uref": C["F_uref"], "M": C["M"], "M_ini": C["M_ini"], "M_ref": C["M_ref"]}
    inc = isinstance(ctl, IncrementalDeePC)
    if inc:
        arrays["F_prev"], arrays["M_prev"] = C["F_prev"], C["M_prev"]
    if ctl.data.singular_values is not None:
        arrays["singular_values"] = ctl.data.singular_values
    dims = {"nu": m, "ny": p, "nx": 0, "t_ini": Ti, "horizon": Nh, "qp_n": Nm, "qp_m": Nm if rate else 0}
    if inc:
        dims["incremental"] = 1
    oi = list(range(p)) if output_index is None else list(output_index)
    names = ds.output_names
    meta = {"format": "softloop-model", "version": ARTIFACT_VERSION, "kind": "deepc",
            "method": "deepc offset-free (increments)" if inc else "deepc",
            **dims, "m": m, "p": p, "dt": float(ds.dt),
            "units": {"u": ds.units.get("u", ""), "y": ds.units.get("y", ""), "t": ds.units.get("t", "s")},
            "input_names": list(ds.input_names),
            "output_names": [names[i] for i in oi] if len(names) == ds.p else [str(i) for i in oi],
            "robot": ds.robot, "dataset": ds.source, "settings": settings, "columns": int(ctl.c),
            "eig_H": list(C["eig_H"]), "cond_H": C["cond_H"], **(extra or {}),
            "hash": f"0x{model_hash(dims, arrays, 'deepc_inc' if inc else 'deepc'):08X}"}
    ws = _workspace(ds, oi, meta["output_names"])
    if ws is not None:
        meta["workspace"] = ws
    return {"arrays": arrays, "meta": meta}


def _workspace(ds: Dataset, oi, output_names):
    """The training data's Z-X coupling and static input map (host.control.reference), for the
    sine reference and the open-loop baseline of ``softloop run --controller deepc``; None when
    the model is not a one-input arm with x and z outputs."""
    from host.control.reference import workspace_from_data

    if ds.m != 1 or len(oi) < 2 or not ds.train:
        return None
    try:
        return workspace_from_data([tr.u for tr in ds.train], [tr.y[:, oi] for tr in ds.train], output_names)
    except DataError:
        return None
