"""Dynamic mode decomposition with control (DMDc, Proctor, Brunton & Kutz 2016) on snapshots.

Snapshots z are the dataset's full state where it has one, else the outputs and their delays
(:mod:`host.learn.snapshots`; the artifact says which). Over all training pairs (never across a
trial boundary), with rows z[k], u[k] -> z[k+1] and, when ``center``, deviations from the means
z_bar, u_bar plus an intercept::

    Omega = [Z - z_bar, U - u_bar, 1]          (K, nz + m + 1)   (no centring: [Z, U])
    G     = pinv_q(Omega) (Z_next - z_bar)     (nz + m + 1, nz)  q = rank_omega singular values
    A_full = G[:nz].T,  B_full = G[nz:nz+m].T, c = G[-1]

then the POD basis V (nz, r) of the shifted snapshots Z_next - z_bar (Proctor's U-hat) and the
reduced operators ``A = V^T A_full V`` (r, r), ``B = V^T B_full`` (r, m) -- PyDMD's ``DMDc``
with an unknown B computes exactly this for ``center=False``. The output map (C, D) is a least-
squares fit of y on the reduced state x = V^T (z - z_bar) (and on u if ``fit_D``). The intercept
sets the operating point: u_ref = u_bar, and z_ref, y_ref the reduced model's equilibrium there,
so the returned LTI maps u - u_ref to y - y_ref with no offset.

Everything is computed from thin SVDs of (K, nz + m + 1) and (K, nz) matrices: 10,000 snapshots
of a 300-dimensional state take a fraction of a second.
"""

from __future__ import annotations


import numpy as np

from host.learn.datasets import Dataset
from host.learn.errors import DataError, NotPersistentlyExcitingError
from host.learn.lti import DiscreteLTI
from host.learn.snapshots import SnapshotModel, pick_source, snapshot_pairs

__all__ = ["DMDc", "dmdc_operators", "pod_rank"]

#: relative singular-value threshold of pinv(Omega) when rank_omega is None
OMEGA_RCOND = 1e-10
#: relative size below which the part of an input not explained by the state counts as missing
PE_RTOL = 1e-8


def pod_rank(s: np.ndarray, energy: float) -> int:
    """Smallest r whose leading singular values s (descending) hold ``energy`` of sum(s**2)."""
    e = np.cumsum(s ** 2)
    if e[-1] <= 0:
        return 0
    return int(min(len(s), np.searchsorted(e / e[-1], energy - 1e-15) + 1))


def _check_constant_inputs(U: np.ndarray, input_names: list[str]) -> None:
    su = U.std(axis=0)
    scale = max(float(np.abs(U).max()), 1e-300)
    for j in range(U.shape[1]):
        if su[j] == 0.0 or su[j] <= PE_RTOL * scale:
            name = input_names[j] if j < len(input_names) else f"u[{j}]"
            raise NotPersistentlyExcitingError(
                f"input {j} ({name}) is constant over the training snapshots: DMDc cannot identify its "
                "column of B; excite it (steps, chirps or random levels) or remove the channel")


def _check_identifiable(so: np.ndarray, Wot: np.ndarray, colscale: np.ndarray, nz: int, m: int) -> None:
    """Refuse inputs that are (nearly) a linear function of the snapshots (closed loop, no excitation).

    From Omega = Uo diag(so) Wot: the column-standardised Omega has the singular values of the small
    matrix diag(so) Wot / colscale; a (near) null vector of it with weight on the inputs means some
    combination of inputs is a linear function of the snapshot, so B is not identifiable.
    """
    M = (so[:, None] * Wot) / colscale[None, :]
    _, s, Wt = np.linalg.svd(M, full_matrices=False)
    null = s < PE_RTOL * s[0]
    if null.any():
        weight = float(np.max(np.linalg.norm(Wt[null][:, nz:nz + m], axis=1)))
        if weight > 1e-3:
            raise NotPersistentlyExcitingError(
                f"the inputs are (nearly) a linear function of the snapshots ({int(null.sum())} singular values of "
                f"[Z, U] below {PE_RTOL:.0e} of the largest involve the inputs): B is not identifiable, as with "
                "closed-loop data; add an independent excitation signal to the inputs")


def dmdc_operators(Z, Z_next, U, r: int | float | None = None, center: bool = True,
                   rank_omega: int | None = None, energy: float = 1 - 1e-8, input_names: list[str] | None = None):
    """DMDc's reduced operators from stacked snapshot pairs.

    Parameters
    ----------
    Z, Z_next : ndarray, shape (K, nz)   snapshots z[k] and z[k+1] (rows)
    U : ndarray, shape (K, m)            inputs u[k]
    r : int, float or None               POD rank: an int; a float in (0, 1) for an energy
                                         fraction; None for ``energy``
    center : bool                        work on deviations from the means, with an intercept
    rank_omega : int or None             singular values kept in pinv(Omega) (None: all above
                                         ``OMEGA_RCOND`` x the largest)
    energy : float                       energy fraction when r is None
    input_names : list of str            names used in error messages

    Returns
    -------
    dict with
        A (r, r), B (r, m), c (r,)   reduced operators and intercept (c = 0 without centring)
        V (nz, r)                    POD basis
        z_bar (nz,), u_bar (m,)      means (zeros without centring)
        sv (min(K, nz),)             singular values of Z_next - z_bar
        sv_omega (q,)                singular values of Omega
    """
    Z, Z_next, U = (np.asarray(a, dtype=float) for a in (Z, Z_next, U))
    K, nz = Z.shape
    m = U.shape[1]
    if center:
        z_bar, u_bar = Z.mean(axis=0), U.mean(axis=0)
        Omega = np.hstack([Z - z_bar, U - u_bar, np.ones((K, 1))])
    else:
        z_bar, u_bar = np.zeros(nz), np.zeros(m)
        Omega = np.hstack([Z, U])
    _check_constant_inputs(U, input_names or [])
    Yc = Z_next - z_bar
    Uo, so, Wot = np.linalg.svd(Omega, full_matrices=False)
    rms = np.sqrt(np.mean(Omega ** 2, axis=0))
    _check_identifiable(so, Wot, np.where(rms > 0, rms, 1.0), nz, m)
    q = int(np.sum(so > OMEGA_RCOND * so[0])) if rank_omega is None else int(rank_omega)
    if q < 1 or q > len(so):
        raise DataError(f"rank_omega={rank_omega} is out of range 1..{len(so)}")
    G = Wot[:q].T @ ((Uo[:, :q].T @ Yc) / so[:q, None])                        # (nz + m (+1), nz)
    _, sv, Vt = np.linalg.svd(Yc, full_matrices=False)
    if r is None:
        rr = pod_rank(sv, energy)
    elif isinstance(r, float) and 0 < r < 1:
        rr = pod_rank(sv, r)
    else:
        rr = int(r)
    rmax = int(np.sum(sv > 1e-12 * sv[0])) if sv[0] > 0 else 0
    if rr < 1 or rr > rmax:
        raise DataError(f"DMDc rank r={r} is out of range: the {K} snapshot pairs of dimension {nz} have "
                        f"numerical rank {rmax}; use 1 <= r <= {rmax}")
    V = Vt[:rr].T                                                                # (nz, r)
    A = V.T @ G[:nz].T @ V
    B = V.T @ G[nz:nz + m].T
    c = V.T @ G[nz + m] if center else np.zeros(rr)
    return {"A": A, "B": B, "c": c, "V": V, "z_bar": z_bar, "u_bar": u_bar, "sv": sv, "sv_omega": so, "q": q}


class DMDc:
    """DMDc estimator with a POD basis of dimension r, a learned B and a least-squares output map.

    Parameters
    ----------
    r : int, float or None   POD rank (int), or energy fraction in (0, 1); None: ``energy``
    source : {"full", "delay"} or None   snapshots: the full state, or outputs and their delays;
                             None picks "full" where the dataset has a state, else "delay"
    n_delays : int           delays d of the delay snapshots (ignored for "full")
    center : bool            fit deviations from the means with an intercept (operating point)
    rank_omega : int or None truncation of pinv([Z, U]) (None: numerical rank)
    fit_D : bool             fit a direct feedthrough D in the output map (default D = 0)
    energy : float           POD energy kept when r is None

    ``DMDc(...).fit(ds)`` returns a :class:`SnapshotModel` (method "dmdc") whose state is
    x = V^T (z - z_ref).
    """

    method = "dmdc"

    def __init__(self, r: int | float | None = None, source: str | None = None, n_delays: int = 6,
                 center: bool = True, rank_omega: int | None = None, fit_D: bool = False,
                 energy: float = 1 - 1e-8):
        if r is not None and not (isinstance(r, float) and 0 < r < 1) and int(r) < 1:
            raise DataError(f"DMDc rank r must be an int >= 1 or an energy fraction in (0, 1) (got {r})")
        if n_delays < 0:
            raise DataError(f"n_delays must be >= 0 (got {n_delays})")
        if not (0 < energy <= 1):
            raise DataError(f"energy must be in (0, 1] (got {energy})")
        self.r, self.source, self.n_delays, self.center = r, source, int(n_delays), center
        self.rank_omega, self.fit_D, self.energy = rank_omega, fit_D, energy

    def fit(self, ds: Dataset) -> SnapshotModel:
        """Fit on ``ds.train``: snapshots (full state x, or y and its delays), inputs u, outputs y."""
        ds.validate()
        source = pick_source(ds, self.source)
        d = self.n_delays if source == "delay" else 0
        trials = ds.train
        for i, tr in enumerate(trials):
            if source == "delay" and len(tr.y) <= d + 2:
                raise DataError(f"training trial {i} ({tr.name or 'unnamed'}): {len(tr.y)} samples is too few for "
                                f"{d} delays (needs at least {d + 3}); lower n_delays or drop the trial")
            if source == "full" and len(tr.y) < 2:
                raise DataError(f"training trial {i} ({tr.name or 'unnamed'}) has {len(tr.y)} samples: no pair")
        Z, Zn, U, Y, _ = snapshot_pairs(trials, source, d)
        K, nz = Z.shape
        m, p = U.shape[1], Y.shape[1]
        r_req = self.r if isinstance(self.r, int) else 1
        need = nz + m + (1 if self.center else 0)
        if K < max(need, r_req + m + 1):
            raise DataError(f"{K} snapshot pairs are too few for DMDc on {nz}-dimensional snapshots with {m} inputs "
                            f"(needs at least {max(need, r_req + m + 1)}); record more samples"
                            + (" or lower n_delays" if source == "delay" else ""))
        ops = dmdc_operators(Z, Zn, U, r=self.r, center=self.center, rank_omega=self.rank_omega,
                             energy=self.energy, input_names=ds.input_names)
        A, B, c, V = ops["A"], ops["B"], ops["c"], ops["V"]
        rr = A.shape[0]
        # output map on the reduced state
        Xr = (Z - ops["z_bar"]) @ V                                                # (K, r)
        y_bar = Y.mean(axis=0) if self.center else np.zeros(p)
        reg = [Xr] + ([U - ops["u_bar"]] if self.fit_D else [])
        if self.center:
            reg.append(np.ones((K, 1)))
        Phi = np.hstack(reg)
        theta, *_ = np.linalg.lstsq(Phi, Y - y_bar, rcond=None)
        C = theta[:rr].T
        D = theta[rr:rr + m].T if self.fit_D else np.zeros((p, m))
        y_off = theta[-1] if self.center else np.zeros(p)
        # operating point: the reduced model's equilibrium at u_bar absorbs the intercept
        x_star, *_ = np.linalg.lstsq(np.eye(rr) - A, c, rcond=1e-8)
        off_res = float(np.linalg.norm((np.eye(rr) - A) @ x_star - c))
        z_ref = ops["z_bar"] + V @ x_star
        y_ref = y_bar + y_off + C @ x_star
        lti = DiscreteLTI(A, B, C, D, ds.dt)
        one_step = np.sqrt(np.mean((((Zn - ops["z_bar"]) @ V) - (Xr @ A.T + (U - ops["u_bar"]) @ B.T + c)) ** 2))
        meta = {"options": {"r": self.r, "source": self.source, "n_delays": self.n_delays, "center": self.center,
                            "rank_omega": self.rank_omega, "fit_D": self.fit_D, "energy": self.energy},
                "r": rr, "snapshot_dim": nz, "n_pairs": K, "rank_omega_used": ops["q"],
                "pod_energy": float(np.sum(ops["sv"][:rr] ** 2) / np.sum(ops["sv"] ** 2)),
                "one_step_rms_reduced": float(one_step), "offset_residual": off_res,
                "n_train_trials": len(trials), "robot": ds.robot, "input_names": ds.input_names,
                "output_names": ds.output_names, "state_names": ds.state_names if source == "full" else [],
                "units": ds.units}
        return SnapshotModel(self.method, lti, V, z_ref, source, n_delays=d, u_ref=ops["u_bar"], y_ref=y_ref,
                             meta=meta)
