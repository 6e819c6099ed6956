"""EDMD with inputs: a lifted linear predictor (Korda & Mezic 2018; the KMPC baseline of the
DeePC paper, section IV-B).

The base state z[k] is the dataset's full state where it has one, else the outputs and their
delays (:mod:`host.learn.snapshots`)::

    z[k] = [y[k], ..., y[k-d], u[k-1], ..., u[k-d]]          (d = n_delays)

Inside the lift z is normalised with the training means and standard deviations,
``zs = (z - z_mean) / z_std`` (a channel with zero spread keeps std 1), and lifted to::

    psi(z) = [zs, 1, extra features]                          (n_psi observables)

    "poly"   extra = the monomials of zs of degree 2..degree, in
             itertools.combinations_with_replacement order (scikit-learn's / PyKoopman's);
             the whole lift is psi_j = prod_i zs_i ** exponents[j, i]
    "rbf"    extra = phi(||zs - c_j|| / w), j < n_rbf, centres c_j (in normalised
             coordinates) from k-means or a seeded random subset of the training snapshots;
             thin-plate phi(r) = r^2 log r (w = 1 unless rbf_width is given) or Gaussian
             phi(r) = exp(-r^2) (w = rbf_width, default the median distance between centres)
    "delay"  no extra: z itself plus the constant (on output-only data, an ARX model)

Least squares (ridge) gives, over all training pairs (k, k+1) of the same trial::

    psi_nc[k+1] = A psi_nc[k] + B (u[k] - u_ref) + c          (psi_nc: psi without the 1)

which is EDMDc with psi's constant observable, whose own row is exactly 1 = 1 (not fitted).
The constant is then absorbed into an operating point instead of being kept as a state (a
state stuck at 1 puts an eigenvalue at exactly 1 in A, which codegen and MPC terminal costs
would read as marginally stable): with psi_offset = (I - A)^-1 c the model's state is::

    x[k] = psi_nc(z[k]) - psi_offset         x[k+1] = A x[k] + B (u[k] - u_ref)
    y[k] - y_ref = C x[k]                    (D = 0: y[k] is a function of z[k] alone)

u_ref is the training input mean. On delay data y[k] is the first p entries of z, so C
selects it exactly (y = z_mean + z_std * zs); on full-state data C is fitted by least squares
(exact whenever y is linear in psi). :meth:`EDMDModel.lifted_matrices` gives back the
with-constant form (A_f, B_f, C_f) in psi coordinates acting on the raw input, as PyKoopman's
EDMDc computes it.

Ridge: the regressors [psi_nc, u] are centred and scaled to unit standard deviation, and the
problem solved is  min (1/K) ||T - X theta||^2 + ridge ||theta||^2  on those scaled regressors
(the intercept c is not penalised); ridge = 0 is plain least squares (solved by SVD).
"""

from __future__ import annotations

from itertools import combinations_with_replacement

import numpy as np
import scipy.linalg as sla

from host.learn.datasets import Dataset
from host.learn.errors import DataError, ModelError, NotPersistentlyExcitingError
from host.learn.lti import DiscreteLTI
from host.learn.model import LinearModel
from host.learn.snapshots import delay_vector, pick_source, snapshot_pairs

__all__ = ["EDMDModel", "fit_edmd", "poly_exponents", "OBSERVABLES"]

OBSERVABLES = ("poly", "rbf", "delay")
RBF_KINDS = ("thinplate", "gauss")
CENTRE_METHODS = ("kmeans", "random")
# the part of an input not explained by the lifted state, as a fraction of its spread, below
# which the input counts as not persistently exciting
_EXCITATION_TOL = 1e-8
# |1 - lambda(A)| below which the constant cannot be moved into the operating point
_UNIT_EIG_TOL = 1e-9


# -- the lift ---------------------------------------------------------------------------------------

def poly_exponents(nz: int, degree: int) -> np.ndarray:
    """Exponents of the poly lift [zs, 1, monomials of degree 2..degree], shape (n_psi, nz)."""
    rows = [np.eye(nz, dtype=np.int64), np.zeros((1, nz), dtype=np.int64)]
    for d in range(2, degree + 1):
        for comb in combinations_with_replacement(range(nz), d):
            e = np.zeros(nz, dtype=np.int64)
            for i in comb:
                e[i] += 1
            rows.append(e[None, :])
    return np.vstack(rows)


def _monomials(zs: np.ndarray, degree: int) -> list[np.ndarray]:
    """Columns of the degree 2..degree monomials of zs (K, nz), in combinations_with_replacement order."""
    nz = zs.shape[1]
    cols = []
    # prev[i] = list of (last index, column) of degree d-1 monomials; extend with indices >= last
    prev = [(i, zs[:, i]) for i in range(nz)]
    for _ in range(2, degree + 1):
        nxt = []
        for last, col in prev:
            for j in range(last, nz):
                nxt.append((j, col * zs[:, j]))
        cols.extend(c for _, c in nxt)
        prev = nxt
    return cols


def _rbf(zs: np.ndarray, centres: np.ndarray, kind: str, width: float) -> np.ndarray:
    """phi(||zs - c_j|| / width) for every centre, shape (K, n_rbf)."""
    r2 = (np.sum(zs ** 2, axis=1)[:, None] - 2.0 * zs @ centres.T + np.sum(centres ** 2, axis=1)[None, :])
    r2 = np.maximum(r2, 0.0) / width ** 2
    if kind == "gauss":
        return np.exp(-r2)
    # thin plate: r^2 log r = 0.5 r^2 log r^2, and 0 at r = 0
    out = np.zeros_like(r2)
    pos = r2 > 0
    out[pos] = 0.5 * r2[pos] * np.log(r2[pos])
    return out


class _Lift:
    """psi(z) = [zs, 1, extra] with zs = (z - z_mean) / z_std; see the module docstring."""

    def __init__(self, kind, z_mean, z_std, degree=1, centres=None, rbf_kind="thinplate", rbf_width=1.0):
        self.kind = kind
        self.z_mean = np.asarray(z_mean, dtype=float)
        self.z_std = np.asarray(z_std, dtype=float)
        self.nz = len(self.z_mean)
        self.degree = int(degree)
        self.centres = None if centres is None else np.asarray(centres, dtype=float)
        self.rbf_kind = rbf_kind
        self.rbf_width = float(rbf_width)

    @property
    def n_extra(self) -> int:
        if self.kind == "poly":
            return _n_monomials(self.nz, self.degree)
        if self.kind == "rbf":
            return len(self.centres)
        return 0

    @property
    def n_psi(self) -> int:
        return self.nz + 1 + self.n_extra

    def __call__(self, Z: np.ndarray) -> np.ndarray:
        """psi for each row of Z (K, nz) -> (K, n_psi); a single z (nz,) -> (n_psi,)."""
        Z = np.asarray(Z, dtype=float)
        single = Z.ndim == 1
        zs = (Z.reshape(-1, self.nz) - self.z_mean) / self.z_std
        cols = [zs, np.ones((len(zs), 1))]
        if self.kind == "poly" and self.degree >= 2:
            cols.append(np.column_stack(_monomials(zs, self.degree)))
        elif self.kind == "rbf":
            cols.append(_rbf(zs, self.centres, self.rbf_kind, self.rbf_width))
        psi = np.hstack(cols)
        return psi[0] if single else psi


# -- the model --------------------------------------------------------------------------------------

class EDMDModel(LinearModel):
    """The lifted linear model: x = psi_nc(z) - psi_offset, x+ = A x + B (u - u_ref), y - y_ref = C x.

    Attributes
    ----------
    lift : callable         z (K, nz) -> psi (K, n_psi) = [zs, 1, extra]
    psi_offset : ndarray (n,)   n = n_psi - 1 (the constant observable is absorbed)
    source : "full" | "delay"
    n_delays : int
    """

    def __init__(self, lti: DiscreteLTI, lift: _Lift, psi_offset, source: str, n_delays: int,
                 u_ref, y_ref, meta: dict):
        super().__init__("edmd", lti, n_past=n_delays if source == "delay" else 0, u_ref=u_ref, y_ref=y_ref,
                         meta=meta)
        self.lift = lift
        self.psi_offset = np.asarray(psi_offset, dtype=float)
        self.source = source
        self.n_delays = int(n_delays)
        self.state_kind = source
        self._nc = np.r_[0:lift.nz, lift.nz + 1:lift.n_psi]  # psi indices without the constant

    def snapshot(self, y_hist, u_hist, x_now=None) -> np.ndarray:
        """The base state z[k] (nz,): the full state, or y[k..k-d] and u[k-1..k-d] from the history."""
        if self.source == "full":
            if x_now is None:
                raise DataError("edmd: this model needs the full state at the start point (x_now)")
            return np.asarray(x_now, dtype=float)
        return delay_vector(np.asarray(y_hist, dtype=float), np.asarray(u_hist, dtype=float), self.n_delays)

    def estimate_state(self, y_hist, u_hist, x_now=None) -> np.ndarray:
        """x[k] = psi_nc(z[k]) - psi_offset, shape (n,); y_hist/u_hist (n_past+1, p/m) end at k."""
        return self.lift(self.snapshot(y_hist, u_hist, x_now))[self._nc] - self.psi_offset

    def lifted_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The with-constant EDMDc form in psi coordinates, on the raw input.

        Returns (A_f (n_psi, n_psi), B_f (n_psi, m), C_f (p, n_psi)) with
        psi[k+1] = A_f psi[k] + B_f u[k] and y[k] = C_f psi[k]; the constant's row of A_f is
        e_c (c = nz, the index of the 1 in psi) and its row of B_f is 0.
        """
        A, B, C = self.lti.A, self.lti.B, self.lti.C
        n_psi, c, nc = self.lift.n_psi, self.lift.nz, self._nc
        Af = np.zeros((n_psi, n_psi))
        Bf = np.zeros((n_psi, B.shape[1]))
        Cf = np.zeros((C.shape[0], n_psi))
        Af[np.ix_(nc, nc)] = A
        Af[nc, c] = self.psi_offset - A @ self.psi_offset - B @ self.u_ref
        Af[c, c] = 1.0
        Bf[nc] = B
        Cf[:, nc] = C
        Cf[:, c] = self.y_ref - C @ self.psi_offset
        return Af, Bf, Cf

    def extra_arrays(self) -> dict:
        out = {"z_mean": self.lift.z_mean, "z_std": self.lift.z_std, "psi_offset": self.psi_offset}
        if self.lift.kind == "poly":
            out["exponents"] = poly_exponents(self.lift.nz, self.lift.degree)
        if self.lift.kind == "rbf":
            out["centres"] = self.lift.centres
            out["rbf_width"] = np.array(self.lift.rbf_width)
        return out

    @classmethod
    def from_artifact(cls, artifact: dict) -> "EDMDModel":
        """Rebuild the model from :meth:`to_artifact` / :func:`host.learn.model.load_artifact` output."""
        a, meta = artifact["arrays"], dict(artifact["meta"])
        if meta.get("method") != "edmd":
            raise ModelError(f"not an EDMD artifact (method {meta.get('method')!r})")
        kind = meta["observables"]
        lift = _Lift(kind, a["z_mean"], a["z_std"], degree=meta.get("degree") or 1,
                     centres=a.get("centres"), rbf_kind=meta.get("rbf_kind") or "thinplate",
                     rbf_width=float(a["rbf_width"]) if "rbf_width" in a else 1.0)
        lti = DiscreteLTI(a["A"], a["B"], a["C"], a["D"], meta["dt"])
        own = {k: meta[k] for k in meta if k not in _BASE_META}
        return cls(lti, lift, a["psi_offset"], meta["state_source"], meta["n_delays"], a["u_ref"], a["y_ref"], own)


_BASE_META = ("format", "version", "kind", "method", "state_kind", "dt", "n", "m", "p", "n_past", "stable",
              "spectral_radius")


# -- the fit ----------------------------------------------------------------------------------------

def _check_options(observables, degree, n_rbf, rbf_width, n_delays, ridge, rbf_kind, centres):
    def is_int(v):
        return isinstance(v, (int, np.integer)) and not isinstance(v, bool)

    if observables not in OBSERVABLES:
        raise DataError(f"unknown observables {observables!r}: use one of {', '.join(OBSERVABLES)}")
    if observables == "poly" and (not is_int(degree) or degree < 1):
        raise DataError(f"poly observables need an integer degree >= 1 (got {degree!r}); "
                        "degree 1 is the affine lift [z, 1], 2 adds the quadratic monomials")
    if observables == "rbf":
        if not is_int(n_rbf) or n_rbf < 1:
            raise DataError(f"rbf observables need n_rbf >= 1 centres (got {n_rbf!r})")
        if rbf_kind not in RBF_KINDS:
            raise DataError(f"unknown rbf_kind {rbf_kind!r}: use one of {', '.join(RBF_KINDS)}")
        if centres not in CENTRE_METHODS:
            raise DataError(f"unknown centres {centres!r}: use one of {', '.join(CENTRE_METHODS)}")
        if rbf_width is not None and not (np.isfinite(rbf_width) and rbf_width > 0):
            raise DataError(f"rbf_width must be a positive number or None (got {rbf_width!r})")
    if not is_int(n_delays) or n_delays < 0:
        raise DataError(f"n_delays must be an integer >= 0 (got {n_delays!r})")
    if not (np.isscalar(ridge) and np.isfinite(ridge) and ridge >= 0):
        raise DataError(f"ridge must be a number >= 0 (got {ridge!r})")


def _rbf_centres(Zs: np.ndarray, n_rbf: int, method: str, seed: int) -> np.ndarray:
    """n_rbf centres (n_rbf, nz) in normalised coordinates, deterministic under ``seed``."""
    rng = np.random.default_rng(seed)
    if method == "random":
        return Zs[np.sort(rng.choice(len(Zs), size=n_rbf, replace=False))].copy()
    return _kmeans(Zs, n_rbf, rng)


def _kmeans(X: np.ndarray, k: int, rng: np.random.Generator, max_iter: int = 30) -> np.ndarray:
    """Lloyd's k-means from a k-means++ start: centres (k, nz) of the rows of X (K, nz).

    Small and seeded on purpose (no scikit-learn import on the fit path); stops when the
    assignment no longer changes or after ``max_iter`` sweeps. An empty cluster keeps its centre.
    """
    K = len(X)
    x2 = np.einsum("ij,ij->i", X, X)
    C = np.empty((k, X.shape[1]))
    C[0] = X[rng.integers(K)]
    d2 = np.maximum(x2 - 2.0 * X @ C[0] + C[0] @ C[0], 0.0)
    for j in range(1, k):
        tot = d2.sum()
        idx = rng.choice(K, p=d2 / tot) if tot > 0 else rng.integers(K)
        C[j] = X[idx]
        d2 = np.minimum(d2, np.maximum(x2 - 2.0 * X @ C[j] + C[j] @ C[j], 0.0))
    labels = None
    for _ in range(max_iter):
        new = np.argmin(-2.0 * X @ C.T + np.einsum("ij,ij->i", C, C)[None, :], axis=1)
        if labels is not None and np.array_equal(new, labels):
            break
        labels = new
        counts = np.bincount(labels, minlength=k)
        full = counts > 0
        onehot = np.zeros((K, k))
        onehot[np.arange(K), labels] = 1.0
        C[full] = (onehot.T @ X)[full] / counts[full, None]
    return C


def _solve_ridge(X: np.ndarray, T: np.ndarray, ridge: float):
    """theta, c minimising (1/K)||T - X theta - c||^2 + ridge ||S theta||^2 (S: column std of X).

    Returns theta (nx, nt), c (nt,), and G = the correlation matrix of X (nx, nx) for diagnostics.
    """
    K = len(X)
    xm, tm = X.mean(axis=0), T.mean(axis=0)
    xs = X.std(axis=0)
    xs[xs == 0] = 1.0
    Xs = (X - xm) / xs
    G = Xs.T @ Xs / K
    if ridge > 0:
        th = sla.solve(G + ridge * np.eye(len(G)), Xs.T @ (T - tm) / K, assume_a="pos")
    else:
        th, *_ = sla.lstsq(Xs, T - tm, lapack_driver="gelsd")
    theta = th / xs[:, None]
    return theta, tm - xm @ theta, G


def fit_edmd(ds: Dataset, observables: str = "poly", degree: int = 2, n_rbf: int = 30,
             rbf_width: float | None = None, n_delays: int = 2, ridge: float = 1e-6,
             source: str | None = None, seed: int = 0, *, rbf_kind: str = "thinplate",
             centres: str = "kmeans") -> EDMDModel:
    """EDMD with inputs on the training trials of ``ds``: a lifted linear model (method "edmd").

    Parameters
    ----------
    ds : Dataset
        Trials of u (N, m), y (N, p) and, where there is one, the full state x (N, nx).
    observables : {"poly", "rbf", "delay"}
        The lift psi(z) = [zs, 1, extra] (module docstring).
    degree : int >= 1
        Highest monomial degree of "poly".
    n_rbf : int >= 1
        Number of radial basis functions of "rbf".
    rbf_width : float > 0 or None
        RBF length scale in normalised units; None: 1 (thin plate), the median distance
        between centres (Gaussian).
    n_delays : int >= 0
        Output/input delays d of the base state on data without a full state (ignored, and
        recorded as 0, where the state is the full one).
    ridge : float >= 0
        Ridge weight on the standardised regressors (0: plain least squares).
    source : {"full", "delay"} or None
        Base state: the dataset's full state, or outputs and their delays; None picks "full"
        where the dataset has a state.
    seed : int
        Seed of the RBF centres (k-means initialisation or the random subset).
    rbf_kind : {"thinplate", "gauss"}
    centres : {"kmeans", "random"}
        RBF centres: k-means of the normalised training snapshots, or a random subset of them.

    Returns
    -------
    EDMDModel
        ``lti`` has n = n_psi - 1 states (the lifted observables less the absorbed constant),
        ``n_past`` = n_delays on delay data; ``to_artifact()`` holds A, B, C, D, u_ref, y_ref,
        z_mean, z_std (nz,), psi_offset (n,), exponents (n_psi, nz) for "poly", centres
        (n_rbf, nz) and rbf_width for "rbf".

    Raises
    ------
    DataError
        Unknown options, non-finite or mis-shaped data (names the trial and field), or fewer
        snapshot pairs than unknowns per lifted row.
    NotPersistentlyExcitingError
        An input that is constant, or a linear function of the lifted state, on the training data.
    ModelError
        The fitted A has an eigenvalue at 1, so the constant cannot be absorbed.
    """
    _check_options(observables, degree, n_rbf, rbf_width, n_delays, ridge, rbf_kind, centres)
    if not isinstance(ds, Dataset):
        raise DataError(f"fit_edmd needs a Dataset (got {type(ds).__name__})")
    ds.validate()
    src = pick_source(ds, source)
    d = n_delays if src == "delay" else 0
    Z, Zn, U, Y, _ = snapshot_pairs(ds.train, src, d)
    K, nz = Z.shape
    m, p = U.shape[1], Y.shape[1]
    input_names = list(ds.input_names) or [f"u{j}" for j in range(m)]

    # sizes first: refuse before any work on an unidentifiable problem
    if observables == "poly":
        n_psi = nz + 1 + _n_monomials(nz, degree)
    elif observables == "rbf":
        n_psi = nz + 1 + n_rbf
    else:
        n_psi = nz + 1
    n_unknown = n_psi + m  # per lifted row: n_psi - 1 states, the intercept, m inputs
    if K <= n_unknown:
        what = {"poly": f"poly degree {degree}", "rbf": f"{n_rbf} RBFs", "delay": "delay observables"}[observables]
        zdesc = f"{nz}-dimensional {'delay vector' if src == 'delay' else 'full state'}"
        raise DataError(
            f"EDMD with {what} on the {zdesc} lifts to {n_psi} observables; with {m} inputs that is "
            f"{n_unknown} unknowns per lifted row, but the training trials give only {K} snapshot pairs: "
            "lower degree / n_rbf / n_delays, or add training data")

    # normalisation inside the lift
    z_mean = Z.mean(axis=0)
    z_std = Z.std(axis=0)
    z_std[z_std <= 1e-12 * np.maximum(1.0, np.abs(z_mean))] = 1.0
    for j in range(m):
        if np.ptp(U[:, j]) == 0:
            raise NotPersistentlyExcitingError(
                f"input {input_names[j]} is constant ({U[0, j]:g}) over every training trial: "
                "its effect cannot be identified; excite it (e.g. motor babbling) or drop it")

    cen, width = None, 1.0
    if observables == "rbf":
        Zs = (Z - z_mean) / z_std
        cen = _rbf_centres(Zs, n_rbf, centres, seed)
        if rbf_width is not None:
            width = float(rbf_width)
        elif rbf_kind == "gauss":
            dc = np.sqrt(np.maximum(0.0, np.sum((cen[:, None, :] - cen[None, :, :]) ** 2, axis=2)))
            width = float(np.median(dc[np.triu_indices(len(cen), 1)])) if len(cen) > 1 else 1.0
            width = width if width > 0 else 1.0
    lift = _Lift(observables, z_mean, z_std, degree=degree if observables == "poly" else 1, centres=cen,
                 rbf_kind=rbf_kind, rbf_width=width)
    nc = np.r_[0:nz, nz + 1:n_psi]
    P = lift(Z)[:, nc]        # (K, n)   psi_nc[k]
    Pn = lift(Zn)[:, nc]      # (K, n)   psi_nc[k+1]
    n = n_psi - 1
    u_ref = U.mean(axis=0)

    theta, c, G = _solve_ridge(np.hstack([P, U - u_ref]), Pn, ridge)
    A = theta[:n].T           # (n, n)
    B = theta[n:].T           # (n, m)
    _check_excitation(G, n, m, input_names)

    ev = np.linalg.eigvals(A)
    gap = float(np.min(np.abs(1.0 - ev))) if n else 1.0
    if gap < _UNIT_EIG_TOL:
        raise ModelError(f"the lifted A has an eigenvalue at 1 (|1 - lambda| = {gap:.2e}): the constant "
                         "observable cannot be absorbed into an operating point; raise ridge or change the "
                         "observables")
    psi_offset = np.linalg.solve(np.eye(n) - A, c)

    # output map: y = C_nc psi_nc + c_y
    sel = list(range(p)) if src == "delay" else _columns_of(Y, Z)
    if sel is not None:
        C_nc = np.zeros((p, n))
        C_nc[np.arange(p), sel] = z_std[sel]
        c_y = z_mean[sel]
        output_map = f"selected: y[k] is entries {sel} of z[k]"
    else:
        theta_y, c_y, _ = _solve_ridge(P, Y, ridge)
        C_nc = theta_y.T
        output_map = "fitted by least squares from psi"
    y_ref = c_y + C_nc @ psi_offset
    lti = DiscreteLTI(A, B, C_nc, np.zeros((p, m)), ds.dt)

    # one-step residuals on the training pairs, for the record
    res = Pn - (P @ A.T + (U - u_ref) @ B.T + c)
    y_fit = P @ C_nc.T + c_y
    meta = {
        "observables": observables,
        "degree": int(degree) if observables == "poly" else None,
        "n_rbf": int(n_rbf) if observables == "rbf" else None,
        "rbf_kind": rbf_kind if observables == "rbf" else None,
        "rbf_centres": centres if observables == "rbf" else None,
        "rbf_width": width if observables == "rbf" else None,
        "seed": int(seed),
        "ridge": float(ridge),
        "state_source": src,
        "n_delays": int(d),
        "nz": int(nz),
        "lifted_dim": int(n_psi),
        "psi_layout": "psi = [zs (nz), 1, extra]; zs = (z - z_mean) / z_std; state x = psi without the 1, "
                      "minus psi_offset",
        "constant": "absorbed: x = psi_nc - psi_offset, psi_offset = (I - A)^-1 c",
        "output_map": output_map,
        "n_train_pairs": int(K),
        "train_lift_rmse": float(np.sqrt(np.mean(res ** 2))) if res.size else 0.0,
        "train_output_map_rmse": float(np.sqrt(np.mean((y_fit - Y) ** 2))),
    }
    if src == "delay":
        meta["note"] = "no full state in the dataset: the base state z is built from outputs and their delays"
    return EDMDModel(lti, lift, psi_offset, src, d, u_ref, y_ref, meta)


def _columns_of(Y: np.ndarray, Z: np.ndarray) -> list[int] | None:
    """Indices j with Y[:, i] == Z[:, j[i]] for every output i (y is part of the state), else None."""
    sel = []
    for i in range(Y.shape[1]):
        hits = [j for j in range(Z.shape[1]) if np.array_equal(Y[:, i], Z[:, j])]
        if not hits:
            return None
        sel.append(hits[0])
    return sel


def _n_monomials(nz: int, degree: int) -> int:
    """Number of monomials of degree 2..degree in nz variables."""
    from math import comb

    return sum(comb(nz + k - 1, k) for k in range(2, degree + 1))


def _check_excitation(G: np.ndarray, n: int, m: int, names: list[str]) -> None:
    """Refuse inputs that are (nearly) linear functions of the lifted state on the training data.

    G is the correlation matrix of [psi_nc, u] (n + m, n + m); the Schur complement of its psi
    block is the covariance of the part of the (standardised) inputs psi cannot explain.
    """
    Gpp, Gpu, Guu = G[:n, :n], G[:n, n:], G[n:, n:]
    S = Guu - Gpu.T @ np.linalg.lstsq(Gpp, Gpu, rcond=1e-12)[0] if n else Guu
    w, V = np.linalg.eigh((S + S.T) / 2)
    if w[0] < _EXCITATION_TOL:
        j = int(np.argmax(np.abs(V[:, 0])))
        raise NotPersistentlyExcitingError(
            f"the inputs are not persistently exciting for this lift: input {names[j]} is (almost) a linear "
            f"function of the lifted state and the other inputs (unexplained variance {max(w[0], 0):.1e} of "
            "its own); excite the inputs independently of the state (motor babbling), or use fewer observables")
