"""The firmware QP solver's setup products, computed offline (contract C1 of firmware/src/predict/qp.h).

``factors(H, A, rho, sigma)`` returns, in float64 arithmetic rounded once to float32, exactly the
arrays ``sl_qp_setup`` computes into the workspace (and ``sl_qp_setup_factored`` takes as
``sl_qp_factors_t``), in qp.c's layouts:

    L     (n(n+1)/2) packed lower Cholesky factor of K = H + (sigma + rho) I + rho A^T A, row i at
          i(i+1)/2, the diagonal slots holding 1/L_ii
    G     (n x n)    H^-1, row-major, exactly symmetric
    LH    (n(n+1)/2) packed Cholesky factor of H, same layout
    habs  (n)        row sums of |H|

H and A are taken as the float32 arrays the firmware reads (rounded here first), rho and sigma as
float32 values, so that the factor is the one of the matrix the firmware checks it against.

``choose_rho(H, A)``: the ADMM penalty rule, the same as the firmware's default for headers without
factors (``sl_deepc_settings_default`` / ``sl_rom_mpc_settings_default``, qp.h's sl_qp_rho_rule):
rho = sqrt(sqrt(lambda_min(H) lambda_max(H)) mean(diag H)), clipped to [1e-6, 1e6] and rounded to
float32: the geometric mean of the optimal fixed penalty of ADMM for a strongly convex quadratic with
identity constraint rows (Ghadimi, Teixeira, Shames, Johansson, IEEE TAC 2015) and the former
mean-diagonal rule. qp.c scales no data, so the penalty must follow H's spectrum rather than OSQP's
0.1 for equilibrated data. Measured (ADMM in double, qp.c's iteration, eps 1e-5, shifted warm start,
100 closed-loop steps of the paper-size DeePC with a rate limit: cond(H) 4e4, eigenvalues 2.2e-4 ..
8.84): rho 0.044 (sqrt(lambda_min lambda_max) alone) 72 iterations mean, 1,180 max; 0.1 50 / 520;
0.3 71 / 530; 2.78 (the mean diagonal) 584 / 4,800; this rule gives 0.35. sqrt(lambda_min
lambda_max) alone left 2 of 60 draws of the ROM-MPC parity test (tests/test_codegen_rom.py)
unsolved within 1,000 iterations, the mean diagonal and this rule none. ``A`` is accepted for the
signature and checked for shape; it does not enter the rule today.
"""

from __future__ import annotations

import numpy as np

__all__ = ["RHO_MIN", "RHO_MAX", "choose_rho", "factors", "packed_cholesky"]

RHO_MIN, RHO_MAX = 1e-6, 1e6


def _check(H, A):
    H = np.asarray(H, dtype=np.float32).astype(np.float64)
    if H.ndim != 2 or H.shape[0] != H.shape[1] or H.shape[0] == 0:
        raise ValueError(f"H must be a non-empty square matrix, got shape {H.shape}")
    n = H.shape[0]
    if A is None:
        A = np.zeros((0, n))
    A = np.asarray(A, dtype=np.float32).astype(np.float64)
    if A.ndim != 2 or A.shape[1] != n:
        raise ValueError(f"A must be (m, {n}), got shape {A.shape}")
    if not (np.all(np.isfinite(H)) and np.all(np.isfinite(A))):
        raise ValueError("H and A must be finite")
    if np.max(np.abs(H - H.T)) > 1e-5 * max(1.0, float(np.max(np.abs(H)))):
        raise ValueError("H must be symmetric")
    return 0.5 * (H + H.T), A


def choose_rho(H, A=None) -> float:
    """rho = sqrt(sqrt(lambda_min(H) lambda_max(H)) mean(diag H)) in [RHO_MIN, RHO_MAX], as a float32 value (module doc)."""
    H, _ = _check(H, A)
    ev = np.linalg.eigvalsh(H)
    lo, hi = float(ev[0]), float(ev[-1])
    if not hi > 0.0:
        raise ValueError("H must be positive semidefinite and nonzero")
    lo = max(lo, hi * 1e-12)                    # semidefinite H: the floor keeps the rule finite
    rho = np.sqrt(np.sqrt(lo * hi) * float(np.mean(np.diag(H))))
    return float(np.float32(min(max(rho, RHO_MIN), RHO_MAX)))


def packed_cholesky(S: np.ndarray) -> np.ndarray:
    """Packed lower Cholesky factor of S (float64), qp.c's layout: row i at i(i+1)/2, diagonal slots 1/L_ii."""
    Lf = np.linalg.cholesky(S)                  # raises LinAlgError if S is not positive definite
    n = S.shape[0]
    out = np.empty(n * (n + 1) // 2)
    for i in range(n):
        r = i * (i + 1) // 2
        out[r:r + i] = Lf[i, :i]
        out[r + i] = 1.0 / Lf[i, i]
    return out


def factors(H, A, rho: float, sigma: float) -> dict:
    """{"L", "G", "LH", "habs"} as float32 arrays (qp.c's layouts), plus "rho" and "sigma" (float32 values)."""
    H, A = _check(H, A)
    rho32, sigma32 = float(np.float32(rho)), float(np.float32(sigma))
    if not (np.isfinite(rho32) and rho32 > 0.0 and np.isfinite(sigma32) and sigma32 > 0.0):
        raise ValueError(f"rho and sigma must be positive and finite, got {rho}, {sigma}")
    n = H.shape[0]
    K = H + (sigma32 + rho32) * np.eye(n) + rho32 * (A.T @ A)
    try:
        LH = packed_cholesky(H)
    except np.linalg.LinAlgError as e:
        raise ValueError("H must be positive definite for the active-set factors (G, LH)") from e
    G = np.linalg.inv(H)
    G = 0.5 * (G + G.T)
    return {"L": packed_cholesky(K).astype(np.float32), "G": G.astype(np.float32),
            "LH": LH.astype(np.float32), "habs": np.sum(np.abs(H), axis=1).astype(np.float32),
            "rho": rho32, "sigma": sigma32}
