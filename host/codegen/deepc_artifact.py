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
from host.control.deepc import PAPER_DEFAULTS, IncrementalDeePC, fit_deepc
from host.learn.datasets import select_outputs
from host.learn.errors import DataError, ModelError
from host.learn.model import ARTIFACT_VERSION

__all__ = ["PAPER_DEFAULTS", "DEMO_DEEPC", "select_outputs", "train_deepc", "deepc_artifact"]

#: the demo's DeePC: the paper's sizes (T_ini 30, N 45, r 200, 8 Hz, u in [0, 90 psi]) and its
#: weights in SI units (Q 0.1 per mm^2 = 1e5 per m^2, R 1e-5 per psi^2 = 2.1e-13 per Pa^2,
#: lambda_y 1000 per mm^2), all times 1e6 so that H is O(1) for the firmware's float32 solver
#: (the minimiser does not change); lambda_g tuned on the simulator (see README); strings where
#: they are passed on as command-line arguments (softloop demo)
DEMO_DEEPC = dict(sample_hz=8.0, trials=5, duration_s=60.0, t_ini=30, horizon=45, r=200, q="1e11",
                  r_weight="2.1e-7", lambda_y=1e15, lambda_g=3e8, u_min="0", u_max="620528")


def train_deepc(ds: Dataset, T_ini: int = 30, N: int = 45, r="auto", lambda_y: float = 1000.0,
                lambda_g: float = 300.0, Q=0.1, R=1e-5, u_min=None, u_max=None, du_max=None, outputs=None,
                n: int | None = None, truncate: int | None = None, incremental: bool = False):
    """DeePC from the training trials of ``ds`` (:func:`host.control.deepc.fit_deepc`, same
    parameters) and its model artifact; returns (artifact, controller)."""
    ctl, settings, extra = fit_deepc(ds, T_ini=T_ini, N=N, r=r, lambda_y=lambda_y, lambda_g=lambda_g, Q=Q, R=R,
                                     u_min=u_min, u_max=u_max, du_max=du_max, outputs=outputs, n=n,
                                     truncate=truncate, incremental=incremental)
    return deepc_artifact(ctl, ds, settings, extra["output_index"], extra), ctl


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
