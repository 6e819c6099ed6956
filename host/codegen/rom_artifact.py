"""``softloop train rom-mpc``: a discrete LTI (given, or fitted on a dataset with ERA / DMDc) ->
condensed ROM-MPC QP + observer gain -> a ``rom_mpc`` artifact for ``softloop codegen``.

The artifact (:func:`host.learn.model.save_artifact`, same container as
:mod:`host.codegen.deepc_artifact`) holds exactly the header contract's arrays of kind
``rom_mpc`` (see :mod:`host.codegen.header`), in double:

    A (n, n), B (n, m), C (p, n), D (p, m)      the model (deviations from u_op, y_op)
    L (n, p)                                    observer gain (pole placement or Kalman)
    T (m, nv)                                   input map u = u_op + T v (antagonistic pairs)
    u_op (m,), y_op (p,)                        operating point (zeros for a given LTI)
    H (N nv, N nv), F_x (N nv, n), F_ref (N nv, N p), F_p (N nv, nv)
    A_con (N nv or 0, N nv)                     rate rows in V (I minus the identity shifted by nv)
    v_min, v_max, dv_max (nv,)                  box and rate limit on v (dv_max 1e30: none)

H, F_x, F_ref are :class:`host.control.rom_mpc.ROMMPC`'s, times ``cost_scale``; F_p is ROMMPC's
F_p (which acts on the physical u_prev) times T, so that it acts on v_prev = T^+ u_prev (the same
for every u_prev = T v_prev). The cost scale (default: the power of ten that brings the mean of
H's diagonal nearest to 1) does not change the minimiser; it keeps H O(1) for the firmware's
float32 ADMM solver, whose rho follows H's scale. For the host controller the artifact also holds
the unscaled ROMMPC maps (Phi, Gamma) and the physical bounds u_max, du_max (m,).

Bounds: |u - u_op| <= u_max and |u_k - u_{k-1}| <= du_max per physical input; an independent
input v shared by an antagonistic pair gets the smaller bound of the two (each row of T is a
single +-1, so |u_j| = |v_k|).
"""

from __future__ import annotations

import numpy as np

from host.codegen.header import INFTY, check_input_map, check_observer, model_hash, validate_artifact
from host.control.observer import kalman_gain, place_gain
from host.control.rom_mpc import ROMMPC, antagonistic_map, auto_cost_scale
from host.learn.datasets import select_outputs
from host.learn.errors import DataError, ModelError
from host.learn.lti import DiscreteLTI
from host.learn.model import ARTIFACT_VERSION

__all__ = ["ROM_DEFAULTS", "rom_artifact", "train_rom", "parse_pairs"]

#: defaults of ``softloop train rom-mpc``
ROM_DEFAULTS = dict(method="era", r=6, horizon=10, Wy=1.0, Wu=0.0, Wdu=0.0)


def _per_channel(v, k: int, name: str, positive: bool = False) -> np.ndarray:
    a = np.asarray(v, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(k, float(a[0]))
    if a.shape != (k,):
        raise ModelError(f"{name} must be one value or {k} values (one per channel), got {a.size}")
    if np.any(np.isnan(a)):
        raise ModelError(f"{name} must not be NaN, got {a.tolist()}")
    if positive and np.any(a <= 0):
        raise ModelError(f"{name} must be > 0, got {a.tolist()}")
    return a


def parse_pairs(text) -> list[tuple[int, int]]:
    """'0:1,2:3' -> [(0, 1), (2, 3)] (None or '' -> [])."""
    if text is None or (isinstance(text, str) and not text.strip()):
        return []
    if not isinstance(text, str):
        return [(int(a), int(b)) for a, b in text]
    out = []
    for part in text.split(","):
        bits = part.strip().split(":")
        if len(bits) != 2 or not all(b.strip().lstrip("-").isdigit() for b in bits):
            raise ModelError(f"--pairs takes comma-separated input index pairs a:b (u_b = -u_a), e.g. 0:1,2:3; "
                             f"got {text!r}")
        out.append((int(bits[0]), int(bits[1])))
    return out


def rom_artifact(sys: DiscreteLTI, horizon: int = 10, Wy=1.0, Wu=0.0, Wdu=0.0, u_max=INFTY, du_max=None,
                 pairs=None, observer_poles=None, kalman_Q=None, kalman_R=None, u_op=None, y_op=None,
                 cost_scale="auto", method: str = "lti", units=None, input_names=None, output_names=None,
                 extra_meta=None) -> tuple[dict, ROMMPC]:
    """The rom_mpc artifact of ROM-MPC on ``sys``; returns (artifact, host controller).

    Parameters
    ----------
    sys : DiscreteLTI             the model (on deviations from u_op, y_op)
    horizon : int                 N (outputs y(t+1) .. y(t+N))
    Wy, Wu, Wdu : scalar or (p,), (m,), (m,) diagonal weights (ROMMPC's)
    u_max : scalar or (m,)        bound on |u - u_op| (INFTY or inf: none)
    du_max : scalar, (m,) or None bound on |u_k - u_{k-1}| (None: no rate limit)
    pairs : list of (a, b)        antagonistic pairs, u_b = -u_a (None: every input independent)
    observer_poles : (n,) or None pole placement of A - L C; else the steady-state Kalman gain
    kalman_Q, kalman_R : (n, n) / (p, p), scalars (times I) or None (I)
    u_op, y_op : (m,), (p,) or None (zeros)
    cost_scale : "auto" or float > 0

    Raises ModelError (sizes, weights, bounds, observer), CodegenError (what the header refuses).
    """
    n, m, p = sys.n, sys.m, sys.p
    if int(horizon) < 1:
        raise ModelError(f"horizon must be >= 1, got {horizon}")
    N = int(horizon)
    pairs = parse_pairs(pairs)
    T = antagonistic_map(m, pairs) if pairs else np.eye(m)
    check_input_map(T)
    nv = T.shape[1]
    umax = np.minimum(_per_channel(u_max, m, "u_max", positive=True), INFTY)
    dumax = None if du_max is None else np.minimum(_per_channel(du_max, m, "du_max", positive=True), INFTY)
    ctl = ROMMPC(sys, N, Wy=Wy, Wu=Wu, Wdu=Wdu, u_max=umax, du_max=dumax, T=T)
    s = auto_cost_scale(ctl.H) if cost_scale == "auto" else float(cost_scale)
    if not (np.isfinite(s) and s > 0):
        raise ModelError(f"cost_scale must be a positive number, got {cost_scale!r}")
    # observer
    if observer_poles is not None:
        L = place_gain(sys, observer_poles)
        obs = {"observer": "poles", "observer_poles": np.asarray(observer_poles, dtype=complex).real.tolist()}
    else:
        Q = None if kalman_Q is None else (np.eye(n) * float(kalman_Q) if np.ndim(kalman_Q) == 0 else kalman_Q)
        R = None if kalman_R is None else (np.eye(p) * float(kalman_R) if np.ndim(kalman_R) == 0 else kalman_R)
        L = kalman_gain(sys, Q, R)
        obs = {"observer": "kalman", "kalman_Q": None if kalman_Q is None else np.asarray(kalman_Q).tolist(),
               "kalman_R": None if kalman_R is None else np.asarray(kalman_R).tolist()}
    L = np.real_if_close(np.asarray(L))
    if np.iscomplexobj(L):
        raise ModelError("the observer gain is complex: give the observer poles in conjugate pairs")
    rho = check_observer(sys.A, sys.C, L)
    # independent-input bounds: the smaller of the inputs sharing a v
    vmax = np.array([umax[T[:, k] != 0].min() for k in range(nv)])
    dvmax = np.full(nv, INFTY) if dumax is None else np.array([dumax[T[:, k] != 0].min() for k in range(nv)])
    rate = dumax is not None
    Nv = N * nv
    u_op = np.zeros(m) if u_op is None else _per_channel(u_op, m, "u_op")
    y_op = np.zeros(p) if y_op is None else _per_channel(y_op, p, "y_op")
    arrays = {"A": sys.A, "B": sys.B, "C": sys.C, "D": sys.D, "L": L, "T": T, "u_op": u_op, "y_op": y_op,
              "H": s * ctl.H, "F_x": s * ctl.F_x, "F_ref": s * ctl.F_r, "F_p": s * (ctl.F_p @ T),
              "A_con": (np.eye(Nv) - np.eye(Nv, k=-nv)) if rate else np.zeros((0, Nv)),
              "v_min": -vmax, "v_max": vmax, "dv_max": dvmax,
              "Phi": ctl.Phi, "Gamma": ctl.Gamma, "u_max": umax, "du_max": np.full(m, INFTY) if dumax is None else dumax}
    dims = {"nu": nv, "ny": p, "nx": n, "t_ini": 0, "horizon": N, "qp_n": Nv, "qp_m": Nv if rate else 0,
            "nu_phys": m}
    ev = np.linalg.eigvalsh(arrays["H"])
    settings = {"N": N, "Wy": np.asarray(Wy, dtype=float).tolist(), "Wu": np.asarray(Wu, dtype=float).tolist(),
                "Wdu": np.asarray(Wdu, dtype=float).tolist(), "u_max": umax.tolist(),
                "du_max": None if dumax is None else dumax.tolist(), "pairs": [list(pr) for pr in pairs],
                "cost_scale": s, "observer": obs["observer"]}
    units = units or {}
    meta = {"format": "softloop-model", "version": ARTIFACT_VERSION, "kind": "rom_mpc", "method": f"rom_mpc({method})",
            **dims, "m": m, "p": p, "n": n, "dt": float(sys.dt),
            "units": {"u": units.get("u", ""), "y": units.get("y", ""), "t": units.get("t", "s")},
            "input_names": list(input_names or []), "output_names": list(output_names or []),
            "settings": settings, **obs, "observer_spectral_radius": rho,
            "model_spectral_radius": sys.spectral_radius(), "eig_H": [float(ev[0]), float(ev[-1])],
            "cond_H": float(ev[-1] / ev[0]), **(extra_meta or {}),
            "hash": f"0x{model_hash(dims, arrays, 'rom_mpc'):08X}"}
    art = {"arrays": arrays, "meta": meta}
    validate_artifact(art)          # what the header would refuse, refused now
    return art, ctl


def train_rom(ds, method: str = "era", r: int | None = 6, horizon: int = 10, outputs=None, fit_options=None,
              **mpc) -> tuple[dict, ROMMPC]:
    """ROM-MPC from a dataset: fit ``method`` (host.learn METHODS: era or dmdc) with order ``r`` on the
    training trials, keep ``outputs`` (names or indices; None: all), then :func:`rom_artifact` with the
    model's operating point as (u_op, y_op). ``mpc``: rom_artifact's keyword arguments."""
    from host.learn import fit

    if method not in ("era", "dmdc"):
        raise DataError(f"ROM-MPC trains on an ERA or DMDc model (--method era|dmdc), got {method!r}")
    if not ds.train:
        raise DataError("the dataset has no training trials")
    opts = dict(fit_options or {})
    if r is not None:
        opts["r"] = int(r)
    model = fit(method, ds, **opts)
    lti = model.lti
    oi = select_outputs(ds, outputs)
    sys = DiscreteLTI(lti.A, lti.B, lti.C[oi], lti.D[oi], lti.dt)
    names = ds.output_names
    extra = {"robot": ds.robot, "dataset": ds.source, "model_method": method, "r": int(lti.n),
             "output_index": oi, "train_trials": len(ds.train)}
    return rom_artifact(sys, horizon=horizon, u_op=model.u_ref, y_op=np.asarray(model.y_ref)[oi], method=method,
                        units=ds.units, input_names=ds.input_names,
                        output_names=[names[i] for i in oi] if len(names) == ds.p else [str(i) for i in oi],
                        extra_meta=extra, **mpc)
