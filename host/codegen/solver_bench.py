"""Problem sets and OSQP embedded / TinyMPC exports for ``softloop bench solver``.

    python -m host.codegen.solver_bench --out build/solver-bench/gen [--case C] [--problems 100] [--seed 0]

Cases (--case): deepc-box (below), deepc-rate (the same DeePC with |u(t+i) - u(t+i-1)| <= 31 kPa,
A_con = D: row 0 u(t) - u_prev and 44 bidiagonal rows; exact optimum by :func:`qp_exact`),
rom-mpc-swimmer (:data:`ROM_CASE`: rom_swimmer.h instead of paper_deepc.h, and tinympc/problem.h,
:func:`export_tinympc`). Every case also writes osqp-grid/NAME (:func:`export_osqp_grid`: one OSQP
code generation per grid point of :func:`osqp_grid_points`). For deepc-box:

Writes, into ``--out`` (a build directory: nothing here is committed):

    paper_deepc.h   the model header (host.codegen.header) of a DeePC at the paper's size
                    (section IV-C: T_ini 30, N 45, one input, two outputs, SVD r = 200, box
                    u in [0, 620.5 kPa] = [0, 90 psi], no rate limit), trained on a synthetic
                    babbling dataset of host.codegen.default's planar-arm LTI sampled at 8 Hz
    problems.h      a closed-loop sequence of DeePC steps: per step z_ini, y_ref, u_prev (float32,
                    what the firmware gets) and the host's optimal U (double, condensed QP solved
                    exactly: OSQP with polishing, then an exact active-set solve checked against
                    the KKT conditions; cross-checked with OSQP on the uncondensed eq. 13 problem
                    every --uncondensed-every steps)
    problems.json   what problems.h holds, plus the run's summary (active-bound steps, checks)
    osqp/           OSQP embedded (pinned osqp package, ``OSQP.codegen(parameters='vectors')``,
                    float32) for the same condensed QP: P = H, A = I (the box rows), l = u_min,
                    u = u_max; the embedded C sources are copied in from the installed package

Weights: the paper's (Q 0.1 per mm^2, R 1e-5 per psi^2, lambda_y 1000 per mm^2, lambda_g 300)
in SI units (m, Pa), all times COST_SCALE (a power of ten chosen so that the mean diagonal of H
is O(1)): the minimiser is unchanged and H suits the firmware's float32 solver.

Reference: the paper's sinusoid shape (eq. 14: offset + sinusoid on one coordinate, the other
through the plant's coupling), here y_x = 0.42 m + 0.42 m sin(2 pi t / 10 s) and y_z = -y_x / 3
(the LTI's outputs are proportional), fast enough that the box is active at the peaks.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from host.codegen.deepc_artifact import train_deepc
from host.learn.synthetic import babble, simulate
from host.learn.synthetic import plant as default_plant
from host.codegen.header import write_header
from host.learn.datasets import Dataset, Trial

PSI = 6894.757293168
DT = 1.0 / 8.0                           # the paper's 8 Hz loop
T_INI, HORIZON, R_SVD = 30, 45, 200
U_MIN, U_MAX = 0.0, 90.0 * PSI           # 620.5 kPa
#: the paper's weights, SI units (outputs m, input Pa)
PAPER_SI = dict(Q=0.1 * 1e6, R=1e-5 / PSI ** 2, lambda_y=1000.0 * 1e6, lambda_g=300.0)
TRAIN_SAMPLES = 1500
REF_OFFSET, REF_AMP, REF_PERIOD = 0.42, 0.42, 10.0
NOISE = 1e-5
SOURCE = "host.codegen.solver_bench (synthetic planar-arm LTI at 8 Hz, paper-size DeePC)"
#: the rate-limited case's bound on |u(t+i) - u(t+i-1)|, Pa (31 kPa per 125 ms step)
DU_MAX_RATE = 31.0e3
#: the DeePC cases: name -> du_max (None: box only)
DEEPC_CASES = {"deepc-box": None, "deepc-rate": DU_MAX_RATE}
#: the ROM-MPC case at the swimmer's size (host/hil_sim/robots/swimmer.toml, issue 19): p = 40
#: body-frame outputs (20 centerline points, x and z), 6 pressure inputs in 3 antagonistic pairs
#: (u[2j] = -u[2j+1]: 3 independent), ROM order r = 18 (the ROM paper's Fig. 4b dimension),
#: horizon N = 10 (the seed text states no T; softloop's ROM-MPC default), 20 Hz, |u| <= 75 kPa
#: (the swimmer's swing about its fill pressure), |du| <= 15 kPa per step; a synthetic stable LTI
#: of that size (9 lightly damped modes, 0.3-3 Hz, damping ratio 0.05-0.2, random output and
#: input maps scaled so that 75 kPa moves a point by centimetres); the reference is the model's
#: own outputs under an open-loop gait 1.3x beyond the bounds (so that box and rate rows are
#: active), the paper's recorded-gait reference in form.
ROM_CASE = dict(r=18, p=40, m=6, pairs=[(0, 1), (2, 3), (4, 5)], horizon=10, dt=0.05, u_max=75.0e3,
                du_max=15.0e3, Wy=1.0e4, Wu=1.0e-12, Wdu=1.0e-11, gait_hz=0.8, gait_gain=1.3, noise_m=2.0e-4)
CASES = (*DEEPC_CASES, "rom-mpc-swimmer")
#: OSQP embedded settings (fixed rho: vectors mode cannot refactor). This QP is ill-conditioned
#: (the paper's tiny R: cond(H) ~ 4e4) and ADMM needs tight tolerances to reach 1e-3 of the
#: input range; tuned on the double-precision Python OSQP over the problem sequence: Ruiz
#: scaling off and rho 0.1 converge fastest to parity (scaling on, any fixed rho, or the
#: adaptive estimate (which hits OSQP's rho floor 1e-6) stall or end at max_iter). eps 1e-6 meets
#: parity on u(t) only (2e-2 of the range further along the horizon), 3e-7 gives 7e-3: 1e-7 is the
#: loosest that meets it over the whole horizon, which float32 OSQP then runs to max_iter for.
OSQP_EMB = dict(rho=0.1, scaling=0, eps_abs=1e-7, eps_rel=1e-7, warm_starting=True, polishing=False,
                verbose=False, max_iter=4000, adaptive_rho=False, check_termination=25)


def plant(dt: float = DT):
    """host.codegen.default's planar-arm LTI, discretised (zero-order hold) at ``dt``."""
    return default_plant(dt)


def babbling_dataset(T: int = TRAIN_SAMPLES, seed: int = 0) -> Dataset:
    rng = np.random.default_rng(seed)
    u = babble(rng, T, (1, 5), U_MIN, U_MAX)
    y = simulate(u, DT) + NOISE * rng.standard_normal((T, 2))
    return Dataset(trials=[Trial(t=DT * np.arange(T), u=u, y=y, name="babble", split="train")], dt=DT,
                   robot="synthetic_planar_arm_8hz", input_names=["plus_x"], output_names=["tip_x", "tip_z"],
                   units={"t": "s", "u": "Pa", "y": "m"}, source=SOURCE).validate()


def _settings(scale: float, du_max=None) -> dict:
    return dict(T_ini=T_INI, N=HORIZON, r=R_SVD, u_min=U_MIN, u_max=U_MAX, du_max=du_max,
                **{k: v * scale for k, v in PAPER_SI.items()})


def train(ds: Dataset, du_max=None):
    """(artifact, controller, cost_scale): COST_SCALE = the power of ten that makes H's mean diagonal O(1)."""
    art, _ = train_deepc(ds, **_settings(1.0, du_max))
    d = float(np.mean(np.diag(art["arrays"]["H"])))
    scale = 10.0 ** (-round(math.log10(d)))
    art, ctl = train_deepc(ds, **_settings(scale, du_max))
    return art, ctl, scale


def box_qp_exact(H, q, lb, ub, x0=None, max_iter=100):
    """min 1/2 x'Hx + q'x, lb <= x <= ub (H positive definite), exactly: primal-dual active set
    from x0; returns (x, y) with y the box duals (> 0 upper active), KKT checked to 1e-9."""
    n = len(q)
    x = np.clip(np.zeros(n) if x0 is None else np.asarray(x0, float), lb, ub)
    scale = max(1.0, float(np.max(np.abs(q))))
    span = ub - lb
    up = (x >= ub - 1e-9 * span) & (H @ x + q < 0)
    lo = (x <= lb + 1e-9 * span) & (H @ x + q > 0)
    for _ in range(max_iter):
        act = up | lo
        fr = ~act
        x = np.where(up, ub, np.where(lo, lb, 0.0))
        if fr.any():
            x[fr] = np.linalg.solve(H[np.ix_(fr, fr)], -(q[fr] + H[np.ix_(fr, act)] @ x[act]))
        y = np.zeros(n)
        y[act] = -(H[act] @ x + q[act])
        new_up = (fr & (x > ub)) | (up & (y >= 0))
        new_lo = (fr & (x < lb)) | (lo & (y <= 0))
        if np.array_equal(new_up, up) and np.array_equal(new_lo, lo):
            break
        up, lo = new_up & ~new_lo, new_lo
    else:
        raise RuntimeError("box QP: the active set did not settle")
    tol = 1e-9 * scale
    r = H @ x + q + y
    assert np.all(x >= lb - 1e-9 * span) and np.all(x <= ub + 1e-9 * span), "box QP: infeasible"
    assert np.max(np.abs(r)) <= tol, f"box QP: stationarity {np.max(np.abs(r)):.3e}"
    assert np.all(y[up] >= -tol) and np.all(y[lo] <= tol), "box QP: dual sign"
    return np.clip(x, lb, ub), y


def qp_exact(H, q, lb, ub, D=None, dlo=None, dhi=None, x0=None, max_iter=2000):
    """min 1/2 x'Hx + q'x, lb <= x <= ub, dlo <= D x <= dhi (H positive definite), exactly, in
    double: a primal active-set method (Nocedal & Wright, algorithm 16.3) on the stacked rows
    C = [D; I] from the feasible point x0 (None: clip(0)), every step an exact KKT solve of the
    working set (kept linearly independent: a blocking row has c'p != 0 while C_W p = 0).
    Returns (x, y) with y the stacked duals (H x + q + C'y = 0; > 0 upper active, < 0 lower
    active), checked: feasibility to 1e-9 of each row's span, stationarity to 1e-9 of the
    cost's scale, dual signs and complementarity."""
    n = len(q)
    D = np.zeros((0, n)) if D is None else np.asarray(D, float)
    C = np.vstack([D, np.eye(n)])
    lo = np.concatenate([np.full(len(D), -np.inf) if dlo is None else dlo, lb])
    hi = np.concatenate([np.full(len(D), np.inf) if dhi is None else dhi, ub])
    fin_span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    ftol = 1e-9 * np.maximum(fin_span, 1.0)
    x = np.clip(np.zeros(n) if x0 is None else np.asarray(x0, float), lb, ub)
    cx = C @ x
    if np.any(cx < lo - ftol) or np.any(cx > hi + ftol):
        raise ValueError("qp_exact: the start point is not feasible")
    scale = max(1.0, float(np.max(np.abs(q))), float(np.max(np.abs(H @ x))))
    W: dict[int, int] = {}            # row -> +1 (upper) / -1 (lower)
    y = np.zeros(len(C))
    for _ in range(max_iter):
        rows = list(W)
        g = H @ x + q
        k = len(rows)
        Cw = C[rows]
        KKT = np.block([[H, Cw.T], [Cw, np.zeros((k, k))]])
        sol = np.linalg.solve(KKT, np.concatenate([-g, np.zeros(k)]))
        p, lam = sol[:n], sol[n:]
        if np.max(np.abs(p)) <= 1e-12 * max(1.0, float(np.max(np.abs(x)))):
            y = np.zeros(len(C))
            y[rows] = lam
            signed = np.array([lam[i] * W[r] for i, r in enumerate(rows)])
            if k == 0 or np.min(signed) >= -1e-12 * scale:
                break
            del W[rows[int(np.argmin(signed))]]
            continue
        cp = C @ p
        cx = C @ x
        alpha, block = 1.0, None
        for r in range(len(C)):
            if r in W:
                continue
            if cp[r] > 1e-14 * scale and np.isfinite(hi[r]):
                a = max(0.0, (hi[r] - cx[r]) / cp[r])
                if a < alpha:
                    alpha, block = a, (r, 1)
            elif cp[r] < -1e-14 * scale and np.isfinite(lo[r]):
                a = max(0.0, (lo[r] - cx[r]) / cp[r])
                if a < alpha:
                    alpha, block = a, (r, -1)
        x = x + alpha * p
        if block is not None:
            W[block[0]] = block[1]
    else:
        raise RuntimeError("qp_exact: the active set did not settle")
    cx = C @ x
    r = H @ x + q + C.T @ y
    assert np.all(cx >= lo - ftol) and np.all(cx <= hi + ftol), "qp_exact: infeasible"
    assert np.max(np.abs(r)) <= 1e-9 * scale, f"qp_exact: stationarity {np.max(np.abs(r)):.3e}"
    assert all(y[i] * s >= -1e-9 * scale for i, s in W.items()), "qp_exact: dual sign"
    free = np.ones(len(C), bool)
    free[list(W)] = False
    assert np.all(y[free] == 0.0), "qp_exact: complementarity"
    return x, y


def active_rows(D, x, dlo, dhi, lb, ub, tol=1e-9):
    """The rows of [D; I] at a bound (relative ``tol`` of the span): (rows (k x n), values (k,), +1 upper / -1 lower)."""
    n = len(x)
    C = np.vstack([np.zeros((0, n)) if D is None else D, np.eye(n)])
    lo = np.concatenate([[] if D is None else dlo, lb])
    hi = np.concatenate([[] if D is None else dhi, ub])
    span = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    cx = C @ x
    up = cx >= hi - tol * span
    dn = (cx <= lo + tol * span) & ~up
    act = up | dn
    return C[act], np.where(up, hi, lo)[act], np.where(up, 1, -1)[act]


def uncondensed_exact_diff(ctl, ui, yi, yr, U, lb, ub, D=None, dlo=None, dhi=None) -> float:
    """The uncondensed problem (eq. 13, in g_bar; y = Y_f g and sigma_y = Y_p g - y_ini substituted)
    with the box active set of U fixed, solved exactly (KKT system) and checked (u = U_f g in the
    box, active duals of the right sign); returns max |u - U|."""
    d = ctl.data
    Q, R = ctl.Q, ctl.R
    K = d.Yf.T @ Q @ d.Yf + d.Uf.T @ R @ d.Uf + ctl.lambda_y * d.Yp.T @ d.Yp + ctl.lambda_g * np.eye(ctl.c)
    h = d.Yf.T @ Q @ yr + ctl.lambda_y * d.Yp.T @ yi
    span = ub - lb
    Ca, ba, sa = active_rows(D, U, dlo, dhi, lb, ub)
    E = np.vstack([d.Up, Ca @ d.Uf])
    b = np.concatenate([ui, ba])
    c, e = ctl.c, E.shape[0]
    KKT = np.block([[2 * K, E.T], [E, np.zeros((e, e))]])
    sol = np.linalg.solve(KKT, np.concatenate([2 * h, b]))
    g, nu = sol[:c], sol[c:]
    u = d.Uf @ g
    assert np.all(u >= lb - 1e-7 * span) and np.all(u <= ub + 1e-7 * span), "uncondensed: box violated"
    if D is not None:
        du = D @ u
        dspan = dhi - dlo
        assert np.all(du >= dlo - 1e-7 * dspan) and np.all(du <= dhi + 1e-7 * dspan), "uncondensed: rate violated"
    # multipliers of the active rows (L = cost + nu^T (E g - b)): upper active >= 0, lower <= 0
    mu = nu[len(ui):]
    tol = 1e-7 * max(1.0, float(np.max(np.abs(nu)))) if nu.size else 0.0
    assert np.all(mu * sa >= -tol), "uncondensed: dual sign"
    return float(np.max(np.abs(u - U)))


def reference(t: np.ndarray) -> np.ndarray:
    yx = REF_OFFSET + REF_AMP * np.sin(2 * np.pi * t / REF_PERIOD)
    return np.stack([yx, -yx / 3.0], axis=1)


def rate_bounds(du_max, n: int, u_prev: float):
    """The rate rows' bounds (A_con = D, row 0 u(t) - u_prev, row i u(t+i) - u(t+i-1)): (lo, hi)."""
    lo, hi = np.full(n, -du_max), np.full(n, du_max)
    lo[0] += u_prev
    hi[0] += u_prev
    return lo, hi


def closed_loop(ctl, art, problems: int, seed: int, uncond_every: int, du_max=None):
    """Host DeePC (double, exact condensed solve) on the plant; the per-step problem data.

    Box only (``du_max`` None): the exact box active set (:func:`box_qp_exact`); with a rate
    limit: :func:`qp_exact` on [D; I] (D = the artifact's A_con), warm from the previous optimum
    shifted one step when that is feasible, else from u_prev held (always feasible)."""
    rng = np.random.default_rng(seed + 1)
    A, B, C = plant()
    H = art["arrays"]["H"]
    F_ini, F_ref = art["arrays"]["F_ini"], art["arrays"]["F_ref"]
    n = H.shape[0]
    lb, ub = np.full(n, U_MIN), np.full(n, U_MAX)
    f32 = lambda v: np.asarray(v, dtype=np.float32).astype(float)  # noqa: E731
    x = np.zeros(3)
    us, ys = [], []
    warm = T_INI + 10                      # random inputs fill the past window first
    for k in range(warm):
        u = rng.uniform(0.3 * U_MAX, 0.6 * U_MAX)
        ys.append(C @ x + NOISE * rng.standard_normal(2))
        us.append(u)
        x = A @ x + B[:, 0] * u
    rows = []
    U = None
    worst_uncond = worst_exact = 0.0
    n_uncond = n_uncond_fail = 0
    uncond_err = None
    for k in range(problems):
        t = (warm + k) * DT
        ui = f32(np.array(us[-T_INI:]))
        yi = f32(np.array(ys[-T_INI:]).reshape(-1))
        zi = np.concatenate([ui, yi])
        yr = f32(reference(t + DT * np.arange(HORIZON)).reshape(-1))
        up = f32([us[-1]])
        q = F_ini @ zi + F_ref @ yr
        x0 = None if U is None else np.concatenate([U[1:], U[-1:]])
        if du_max is None:
            D = dlo = dhi = None
            U, y = box_qp_exact(H, q, lb, ub, x0)
        else:
            D = art["arrays"]["A_con"]
            dlo, dhi = rate_bounds(du_max, n, float(up[0]))
            if x0 is None or np.any(D @ x0 < dlo) or np.any(D @ x0 > dhi):
                x0 = np.full(n, float(np.clip(up[0], U_MIN, U_MAX)))
            U, y = qp_exact(H, q, lb, ub, D, dlo, dhi, x0)
        active = int(np.sum((U <= lb + 1e-9 * (ub - lb)) | (U >= ub - 1e-9 * (ub - lb))))
        rate_active = 0 if D is None else len(active_rows(D, U, dlo, dhi, lb, ub)[0]) - active
        worst_exact = max(worst_exact, uncondensed_exact_diff(ctl, ui, yi, yr, U, lb, ub, D, dlo, dhi)
                          / (U_MAX - U_MIN))
        if uncond_every and k % uncond_every == 0:
            try:
                Uu, inf = ctl.solve_uncondensed(ui, yi, yr)
                worst_uncond = max(worst_uncond, float(np.max(np.abs(Uu.reshape(-1) - U))) / (U_MAX - U_MIN))
                n_uncond += 1
            except Exception as e:  # noqa: BLE001 - OSQP on eq. 13 in SI units stalls: reported
                n_uncond_fail += 1
                uncond_err = str(e)[:160]
        rows.append({"z_ini": zi, "y_ref": yr, "u_prev": up, "U": U.copy(), "active": active,
                     "rate_active": rate_active})
        u_now = float(U[0])
        ys.append(C @ x + NOISE * rng.standard_normal(2))
        us.append(u_now)
        x = A @ x + B[:, 0] * u_now
    y_arr = np.array(ys[warm:])
    r_arr = reference((warm + np.arange(problems)) * DT)
    track = float(np.sqrt(np.mean((y_arr - r_arr) ** 2)))
    return rows, {"uncondensed_exact_checks": problems, "uncondensed_exact_max_diff_rel": worst_exact,
                  "uncondensed_osqp_checks": n_uncond, "uncondensed_osqp_failed": n_uncond_fail,
                  "uncondensed_osqp_error": uncond_err,
                  "uncondensed_osqp_max_diff_rel": worst_uncond if n_uncond else None,
                  "tracking_rms_m": track}


def _c_floats(a, fmt="%.9g", suffix="f") -> str:
    out = []
    for v in np.asarray(a).reshape(-1):
        s = fmt % v
        if suffix and not any(c in s for c in ".eEn"):
            s += ".0"
        out.append(s + suffix)
    lines = [", ".join(out[i:i + 8]) for i in range(0, len(out), 8)]
    return "{\n    " + ",\n    ".join(lines) + "\n}"


def write_problems(rows, path: Path, meta: dict, u_range: float = U_MAX - U_MIN) -> None:
    """problems.h: per step the firmware's data (DeePC: z_ini; ROM-MPC: x_hat), y_ref, u_prev
    (physical), and the exact optimum in double: U (the QP's variables) and u0 (the applied
    physical input u(t))."""
    P = len(rows)
    nref, n, nup = len(rows[0]["y_ref"]), len(rows[0]["U"]), len(rows[0]["u_prev"])
    u0 = [r.get("u0", r["U"][:nup]) for r in rows]
    kind = "x_hat" if "x_hat" in rows[0] else "z_ini"
    nd = len(rows[0][kind])
    txt = ["/* Generated by host.codegen.solver_bench: a closed-loop problem sequence. Not committed. */",
           "#ifndef SB_PROBLEMS_H", "#define SB_PROBLEMS_H", "",
           f"#define SB_NPROB {P}u", f"#define SB_N{'X' if kind == 'x_hat' else 'Z'} {nd}u", f"#define SB_NREF {nref}u",
           f"#define SB_NU_H {n}u", f"#define SB_U_RANGE {float(u_range)!r}", "",
           f"static const float sb_{kind}[{P}][{nd}] = " + _c_floats([r[kind] for r in rows]) + ";",
           f"static const float sb_y_ref[{P}][{nref}] = " + _c_floats([r["y_ref"] for r in rows]) + ";",
           f"static const float sb_u_prev[{P}][{nup}] = " + _c_floats([r["u_prev"] for r in rows]) + ";",
           f"static const double sb_u_opt[{P}][{n}] = " + _c_floats([r["U"] for r in rows], "%.17g", "") + ";",
           f"static const double sb_u0_opt[{P}][{nup}] = " + _c_floats(u0, "%.17g", "") + ";",
           "", "#endif", ""]
    path.write_text("\n".join(txt))


def osqp_problem(H32: np.ndarray, q0: np.ndarray, D32=None, dlo=None, dhi=None, box=None):
    """The condensed QP in OSQP's form: P = triu(H), A = [D; I] (the rate rows first, as qp.c
    stacks them), l, u; the float32 model data as the firmware holds it. ``box``: (lb, ub), default
    the DeePC cases' [U_MIN, U_MAX]."""
    n = H32.shape[0]
    P = sp.triu(sp.csc_matrix(H32.astype(float)), format="csc")
    lb, ub = (np.full(n, U_MIN), np.full(n, U_MAX)) if box is None else (np.asarray(box[0], float),
                                                                          np.asarray(box[1], float))
    if D32 is None:
        return P, sp.eye(n, format="csc"), lb, ub
    A = sp.vstack([sp.csc_matrix(np.asarray(D32, float)), sp.eye(n)], format="csc")
    return P, A, np.concatenate([dlo, lb]), np.concatenate([dhi, ub])


def export_osqp(H32: np.ndarray, q0: np.ndarray, out: Path, D32=None, dlo=None, dhi=None, box=None) -> dict:
    """OSQP embedded code of the condensed QP (float32, vectors mode, :data:`OSQP_EMB`) into ``out``."""
    import shutil

    import osqp

    P, A, lb, ub = osqp_problem(H32, q0, D32, dlo, dhi, box)
    s = osqp.OSQP()
    s.setup(P=P, q=q0, A=A, l=lb, u=ub, **OSQP_EMB)
    if out.exists():
        shutil.rmtree(out)
    s.codegen(str(out), parameters="vectors", extension_name=None, force_rewrite=True, use_float=True,
              printing_enable=False, prefix="sb_")
    return {"osqp_version": osqp.__version__, **{k: v for k, v in OSQP_EMB.items() if k != "verbose"},
            "float": "float32 (use_float)", "parameters": "vectors"}


#: OSQP embedded "as a user would": the package's defaults (scaling on, rho 0.1, sigma 1e-6,
#: alpha 1.6, max_iter 4000, no polishing (the embedded code has none), duality-gap check on)
#: with warm start, over this grid of eps_abs = eps_rel and check_termination; two code
#: generation modes: "vectors" (q, l, u updatable; OSQP_EMBEDDED_MODE 1 compiles adaptive rho
#: out, it cannot refactor the KKT matrix) and "matrices" (OSQP_EMBEDDED_MODE 2: adaptive rho on,
#: the package's default rule (every adaptive_rho_interval iterations, 5 check intervals as setup
#: resolves it), refactoring in place).
OSQP_GRID_EPS = (1e-3, 1e-4, 1e-5)
OSQP_GRID_CHECK = (10, 25)
OSQP_GRID_MODES = ("vectors", "matrices")
OSQP_USER = dict(warm_starting=True, verbose=False)


def osqp_grid_points():
    """(name, mode, eps, check_termination) of every grid point."""
    return [(f"{mode[0]}-e{-int(round(math.log10(e)))}-c{c}", mode, e, c)
            for mode in OSQP_GRID_MODES for e in OSQP_GRID_EPS for c in OSQP_GRID_CHECK]


def _content(f: Path) -> bytes:
    """A generated file's bytes without OSQP's "autogenerated ... on DATE" line."""
    return b"\n".join(ln for ln in f.read_bytes().split(b"\n") if b"autogenerated by OSQP on" not in ln)


def _tree_hash(d: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    for f in sorted(p for p in d.rglob("*") if p.is_file()):
        h.update(str(f.relative_to(d)).encode())
        h.update(_content(f))
    return h.hexdigest()[:16]


def export_osqp_grid(H32: np.ndarray, q0: np.ndarray, out: Path, D32=None, dlo=None, dhi=None,
                     box=None) -> list[dict]:
    """OSQP embedded code for every grid point (:func:`osqp_grid_points`) into ``out/NAME``: the
    pinned package's ``codegen`` of the same QP with that point's settings (float32). Returns the
    points with the settings setup resolved; checks that the points of one mode share their
    solver sources (src/, inc/, osqp_configure.h) byte for byte, so that a build compiles them once."""
    import shutil

    import osqp

    P, A, lb, ub = osqp_problem(H32, q0, D32, dlo, dhi, box)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    points, src_hash = [], {}
    keys = ("eps_abs", "eps_rel", "check_termination", "max_iter", "rho", "sigma", "alpha", "scaling",
            "adaptive_rho", "adaptive_rho_interval", "adaptive_rho_fraction", "adaptive_rho_tolerance",
            "warm_starting", "polishing", "check_dualgap", "scaled_termination", "eps_prim_inf", "eps_dual_inf")
    for name, mode, eps, check in osqp_grid_points():
        s = osqp.OSQP()
        s.setup(P=P, q=q0, A=A, l=lb, u=ub, eps_abs=eps, eps_rel=eps, check_termination=check, **OSQP_USER)
        d = out / name
        s.codegen(str(d), parameters=mode, extension_name=None, force_rewrite=True, use_float=True,
                  printing_enable=False, prefix="sb_")
        st = {k: (v if isinstance(v, (int, float)) else int(v)) for k in keys
              for v in [getattr(s.settings, k)]}
        if mode == "vectors":
            st["adaptive_rho"] = 0  # OSQP_EMBEDDED_MODE 1: compiled out (osqp_api.c)
            st["adaptive_rho_note"] = "compiled out in vectors mode (OSQP_EMBEDDED_MODE 1 cannot refactor)"
        h = _tree_hash(d / "src") + _tree_hash(d / "inc") + _tree_hash_file(d / "osqp_configure.h")
        if src_hash.setdefault(mode, h) != h:
            raise RuntimeError(f"OSQP codegen: the {mode} points do not share their sources ({name})")
        points.append({"name": name, "mode": mode, "dir": name, "settings": st,
                       "osqp_version": osqp.__version__, "float": "float32 (use_float)"})
    return points


def _tree_hash_file(f: Path) -> str:
    import hashlib

    return hashlib.sha256(_content(f)).hexdigest()[:16]


def rom_plant(seed: int = 0):
    """The ROM-MPC case's synthetic LTI (:data:`ROM_CASE`): DiscreteLTI on physical inputs (Pa) and
    outputs (m)."""
    from host.learn.lti import DiscreteLTI

    c = ROM_CASE
    rng = np.random.default_rng(seed + 19)
    n, m, p, dt = c["r"], c["m"], c["p"], c["dt"]
    blocks = np.zeros((n, n))
    for i in range(n // 2):
        f = 0.3 * (10.0 ** (i / max(1, n // 2 - 1)))          # 0.3 .. 3 Hz
        zeta = rng.uniform(0.05, 0.2)
        w = 2 * np.pi * f
        lam = np.exp(dt * complex(-zeta * w, w * np.sqrt(1 - zeta ** 2)))
        blocks[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[lam.real, -lam.imag], [lam.imag, lam.real]]
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = Q @ blocks @ Q.T
    Bv = rng.standard_normal((n, m // 2))
    B = np.zeros((n, m))
    for j, (a, b) in enumerate(c["pairs"]):                    # u_b = -u_a: each pair acts through Bv[:, j]
        B[:, a], B[:, b] = 0.5 * Bv[:, j], -0.5 * Bv[:, j]
    C = rng.standard_normal((p, n))
    sys = DiscreteLTI(A, B, C, np.zeros((p, m)), dt)
    # scale B so that a 75 kPa step on one pair moves the outputs by ~5 cm (rms) at steady state
    G = C @ np.linalg.solve(np.eye(n) - A, Bv)
    gain = float(np.sqrt(np.mean(G ** 2)))
    sys = DiscreteLTI(A, B * (0.05 / (gain * c["u_max"])), C, np.zeros((p, m)), dt)
    return sys


def rom_closed_loop(ctl, art, sys, problems: int, seed: int):
    """The ROM-MPC case's closed loop: the host applies the exact optimum's u(t) to the LTI (plus
    output noise), the Kalman observer of the artifact estimates x; per step the firmware's data
    (x_hat, y_ref, u_prev in float32) and the exact optimum of the condensed QP (:func:`qp_exact`
    on [A_con; I], double)."""
    c = ROM_CASE
    rng = np.random.default_rng(seed + 2)
    a = art["arrays"]
    A, B, C, L, T = (a[k] for k in ("A", "B", "C", "L", "T"))
    H, Fx, Fr, Fp, D = (a[k] for k in ("H", "F_x", "F_ref", "F_p", "A_con"))
    vmin, vmax, dvmax = a["v_min"], a["v_max"], a["dv_max"]
    N, nv, p = c["horizon"], T.shape[1], C.shape[0]
    Tp = np.linalg.pinv(T)
    lb, ub = np.tile(vmin, N), np.tile(vmax, N)
    f32 = lambda v: np.asarray(v, dtype=np.float32).astype(float)  # noqa: E731
    # the reference: the model's outputs under a gait beyond the bounds (travelling phase along the pairs)
    K = problems + N + 1
    tt = np.arange(K) * c["dt"]
    vg = np.stack([c["gait_gain"] * vmax[j] * np.sin(2 * np.pi * c["gait_hz"] * tt - j * 2 * np.pi / 3)
                   for j in range(nv)], axis=1)
    xg = np.zeros(A.shape[0])
    yg = []
    for k in range(K):
        xg = A @ xg + B @ (T @ vg[k])
        yg.append(C @ xg)
    yg = np.array(yg)
    x = np.zeros(A.shape[0])
    xh = np.zeros(A.shape[0])
    u_prev = np.zeros(T.shape[0])
    rows, V = [], None
    for k in range(problems):
        yr = f32(yg[k:k + N].reshape(-1))
        xh32, up32 = f32(xh), f32(u_prev)
        v_prev = Tp @ up32
        q = Fx @ xh32 + Fr @ yr + Fp @ v_prev
        dlo, dhi = np.tile(-dvmax, N), np.tile(dvmax, N)
        dlo[:nv] += v_prev
        dhi[:nv] += v_prev
        x0 = None if V is None else np.concatenate([V[nv:], V[-nv:]])
        if x0 is None or np.any(D @ x0 < dlo) or np.any(D @ x0 > dhi):
            x0 = np.tile(np.clip(v_prev, vmin, vmax), N)
        V, _ = qp_exact(H, q, lb, ub, D, dlo, dhi, x0)
        act_box = int(np.sum((V <= lb + 1e-9 * (ub - lb)) | (V >= ub - 1e-9 * (ub - lb))))
        act_rate = len(active_rows(D, V, dlo, dhi, lb, ub)[0]) - act_box
        u0 = T @ V[:nv]
        rows.append({"x_hat": xh32, "y_ref": yr, "u_prev": up32, "U": V.copy(), "u0": u0,
                     "active": act_box, "rate_active": act_rate})
        # plant and observer (predictor form, as rom_mpc.c: x_hat(t+1) = A x_hat + B u + L (y - C x_hat))
        y = C @ x + c["noise_m"] * rng.standard_normal(p)
        xh = A @ xh + B @ u0 + L @ (y - C @ xh)
        x = A @ x + B @ u0
        u_prev = u0
    return rows, {"reference": "the model's outputs under an open-loop gait of "
                               f"{c['gait_gain']} x the input bound at {c['gait_hz']} Hz, 120 deg between pairs"}


def export_tinympc(out: Path, art: dict, rows: list[dict]) -> dict:
    """The ROM-MPC case in TinyMPC's form (state-space MPC, diagonal costs, box constraints on
    states and inputs) into ``out/tinympc/problem.h``: the same dynamics, weights, box and rate
    limits, rewritten as TinyMPC needs them:

    * states z = V^T x, V the eigenvectors of C^T Wy C (TinyMPC takes a diagonal Q: the output
      cost ||C x - y*||^2_Wy is (z - z*)^T Lambda (z - z*) + const with z* = Lambda^-1 V^T C^T Wy y*);
    * the rate limit by augmentation: xi = [z; nu_prev], the input is the increment
      delta = nu(t+i) - nu(t+i-1), nu = v / v_max the independent inputs scaled to [-1, 1]:
      Wu and the box on the nu part of the state, Wdu and the rate bound on delta;
    * N + 1 knots (xi_0 = [V^T x_hat; nu_prev] fixed, xi_1..xi_N carry y(t+1..t+N) and u(t..t+N-1));
      Q, R divided by the mean of Lambda (the minimiser is unchanged).

    TinyMPC's own terminal cost is its cached infinite-horizon Riccati matrix P_inf instead of Q
    at the last knot, so its optimum differs from ours by that: the bench measures its accuracy
    against its own converged solution and states the distance to ours."""
    c = ROM_CASE
    a = art["arrays"]
    A, B, C, T, u_op = (np.asarray(a[k], float) for k in ("A", "B", "C", "T", "u_op"))
    s = float(c["u_max"])
    nx, nv, N = A.shape[0], T.shape[1], c["horizon"]
    Wy = np.broadcast_to(np.asarray(c["Wy"], float), (C.shape[0],))
    Lam, V = np.linalg.eigh(C.T @ (Wy[:, None] * C))
    if Lam.min() <= 1e-12 * Lam.max():
        raise ValueError("TinyMPC form: C^T Wy C is singular")
    Bv = B @ T
    TT = T.T @ T                                             # diagonal (T's rows single +-1)
    wu = c["Wu"] * np.diag(TT) * s * s
    wdu = c["Wdu"] * np.diag(TT) * s * s
    norm = float(np.mean(Lam))
    Aa = np.block([[V.T @ A @ V, s * V.T @ Bv], [np.zeros((nv, nx)), np.eye(nv)]])
    Ba = np.vstack([s * V.T @ Bv, np.eye(nv)])
    Q = np.concatenate([Lam, wu]) / norm
    R = wdu / norm
    Mz = V.T
    Mref = (V.T @ C.T * Wy[None, :]) / Lam[:, None]          # z*_i = Mref y*_i
    Tp = np.linalg.pinv(T) / s                               # nu = Tp (u - u_op)
    Tout = T * s                                             # u = u_op + Tout nu
    dv = np.asarray(a["dv_max"], float) / s
    f = lambda name, arr, d="float": f"static const {d} {name}[{np.asarray(arr).size}] = " + (  # noqa: E731
        _c_floats(arr) if d == "float" else _c_floats(arr, "%.17g", "")) + ";"
    P = len(rows)
    txt = ["/* Generated by host.codegen.solver_bench (export_tinympc): the ROM-MPC case in TinyMPC's form. */",
           "#ifndef TB_PROBLEM_H", "#define TB_PROBLEM_H", "",
           f"#define TB_NZ {nx}", f"#define TB_NV {nv}", f"#define TB_NX {nx + nv}", f"#define TB_NU {nv}",
           f"#define TB_KNOTS {N + 1}", f"#define TB_NY {C.shape[0]}", f"#define TB_NUP {T.shape[0]}",
           f"#define TB_NPROB {P}", f"#define TB_U_RANGE {2.0 * s!r}", "",
           f("tb_A", Aa), f("tb_B", Ba), f("tb_Q", Q), f("tb_R", R), f("tb_Mz", Mz), f("tb_Mref", Mref),
           f("tb_Tp", Tp), f("tb_Tout", Tout), f("tb_u_op", u_op), f("tb_dv", dv),
           f("tb_x_hat", [r["x_hat"] for r in rows]), f("tb_y_ref", [r["y_ref"] for r in rows]),
           f("tb_u_prev", [r["u_prev"] for r in rows]), f("tb_u0_opt", [r["u0"] for r in rows], "double"),
           "", "#endif", ""]
    d = out / "tinympc"
    d.mkdir(parents=True, exist_ok=True)
    (d / "problem.h").write_text("\n".join(txt))
    return {"nx": nx + nv, "nu": nv, "knots": N + 1, "q_norm": norm,
            "form": "z = V^T x (diagonal Q), xi = [z; nu_prev], input delta nu; nu = v / v_max; TinyMPC's "
                    "terminal cost P_inf"}


def generate_rom(out: Path, problems: int = 100, seed: int = 0) -> dict:
    """The rom-mpc-swimmer case: rom_swimmer.h (host.codegen.rom_artifact + header), problems.h,
    OSQP (whole-horizon settings and the grid) for the condensed QP."""
    from host.codegen.rom_artifact import rom_artifact

    c = ROM_CASE
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for stale in ("paper_deepc.h",):
        (out / stale).unlink(missing_ok=True)
    sys_ = rom_plant(seed)
    art, ctl = rom_artifact(sys_, horizon=c["horizon"], Wy=c["Wy"], Wu=c["Wu"], Wdu=c["Wdu"], u_max=c["u_max"],
                            du_max=c["du_max"], pairs=c["pairs"], units={"u": "Pa", "y": "m", "t": "s"},
                            input_names=[f"s{j // 2 + 1}_{'left' if j % 2 == 0 else 'right'}" for j in range(c["m"])],
                            output_names=[f"p{i // 2}_{'xz'[i % 2]}" for i in range(c["p"])])
    summary = write_header(art, out / "rom_swimmer.h", "host.codegen.solver_bench (synthetic swimmer-size LTI)",
                           name="rom_swimmer")
    rows, loop = rom_closed_loop(ctl, art, sys_, problems, seed)
    u_range = 2.0 * c["u_max"]
    write_problems(rows, out / "problems.h", {}, u_range=u_range)
    a = art["arrays"]
    H32 = np.asarray(a["H"], dtype=np.float32)
    nv, N = a["T"].shape[1], c["horizon"]
    xh, yr = rows[0]["x_hat"], rows[0]["y_ref"]
    q0 = a["F_x"] @ xh + a["F_ref"] @ yr + a["F_p"] @ (np.linalg.pinv(a["T"]) @ rows[0]["u_prev"])
    dv = np.asarray(a["dv_max"], dtype=np.float32).astype(float)
    rate = dict(D32=np.asarray(a["A_con"], dtype=np.float32), dlo=np.tile(-dv, N), dhi=np.tile(dv, N))
    bounds = (np.tile(a["v_min"], N), np.tile(a["v_max"], N))
    osqp_info = export_osqp(H32, q0, out / "osqp", box=bounds, **rate)
    grid = export_osqp_grid(H32, q0, out / "osqp-grid", box=bounds, **rate)
    tiny = export_tinympc(out, art, rows)
    meta = art["meta"]
    info = {"case": "rom-mpc-swimmer", "problems": problems, "seed": seed, "n": int(meta["qp_n"]),
            "m": int(meta["qp_m"]), "nx": int(meta["nx"]), "ny": int(meta["ny"]), "nu": int(meta["nu"]),
            "nu_phys": int(meta["nu_phys"]), "N": c["horizon"], "dt": c["dt"], "u_max": c["u_max"],
            "du_max": c["du_max"], "u_range": u_range, "weights": {k: c[k] for k in ("Wy", "Wu", "Wdu")},
            "cost_scale": meta["settings"]["cost_scale"], "hash": summary["hash"], "cond_H": meta["cond_H"],
            "model_spectral_radius": meta["model_spectral_radius"],
            "observer_spectral_radius": meta["observer_spectral_radius"],
            "active_bound_steps": int(sum(r["active"] > 0 for r in rows)),
            "active_bounds_total": int(sum(r["active"] for r in rows)),
            "active_rate_steps": int(sum(r["rate_active"] > 0 for r in rows)),
            "active_rates_total": int(sum(r["rate_active"] for r in rows)),
            "active_first_input_steps": int(sum(np.any(np.abs(np.abs(r["U"][:nv]) - c["u_max"]) < 1e-6 * c["u_max"])
                                                for r in rows)),
            "rom_case": {k: (list(map(list, v)) if k == "pairs" else v) for k, v in c.items()}, **loop,
            "osqp": osqp_info, "osqp_grid": grid, "tinympc": tiny}
    (out / "problems.json").write_text(json.dumps(info, indent=2, default=float) + "\n")
    return info


def generate(out: Path, problems: int = 100, seed: int = 0, uncond_every: int = 0, case: str = "deepc-box") -> dict:
    if case == "rom-mpc-swimmer":
        return generate_rom(out, problems, seed)
    if case not in DEEPC_CASES:
        raise ValueError(f"unknown case {case!r}: one of {', '.join(CASES)}")
    (Path(out) / "rom_swimmer.h").unlink(missing_ok=True)
    du_max = DEEPC_CASES[case]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = babbling_dataset(seed=seed)
    art, ctl, scale = train(ds, du_max)
    summary = write_header(art, out / "paper_deepc.h", SOURCE, name="paper_deepc")
    rows, loop = closed_loop(ctl, art, problems, seed, uncond_every, du_max)
    write_problems(rows, out / "problems.h", {})
    H32 = np.asarray(art["arrays"]["H"], dtype=np.float32)
    q0 = art["arrays"]["F_ini"] @ rows[0]["z_ini"] + art["arrays"]["F_ref"] @ rows[0]["y_ref"]
    rate = {} if du_max is None else dict(
        D32=np.asarray(art["arrays"]["A_con"], dtype=np.float32),
        **dict(zip(("dlo", "dhi"), rate_bounds(float(np.float32(du_max)), len(q0), float(rows[0]["u_prev"][0])))))
    osqp_info = export_osqp(H32, q0, out / "osqp", **rate)
    grid = export_osqp_grid(H32, q0, out / "osqp-grid", **rate)
    meta = art["meta"]
    info = {"case": case, "problems": problems, "seed": seed, "n": int(meta["qp_n"]), "m": int(meta["qp_m"]),
            "du_max": du_max,
            "rate_bidiagonal_rows": 0 if du_max is None else int(np.sum(np.count_nonzero(art["arrays"]["A_con"], 1) == 2)),
            "active_rate_steps": int(sum(r["rate_active"] > 0 for r in rows)),
            "active_rates_total": int(sum(r["rate_active"] for r in rows)),
            "T_ini": T_INI, "N": HORIZON, "r": R_SVD, "nu": 1, "ny": 2, "dt": DT,
            "u_min": U_MIN, "u_max": U_MAX, "cost_scale": scale, "weights_si": PAPER_SI,
            "hash": summary["hash"], "cond_H": meta["cond_H"], "eig_H": meta["eig_H"],
            "active_bound_steps": int(sum(r["active"] > 0 for r in rows)),
            "active_bounds_total": int(sum(r["active"] for r in rows)),
            "active_first_input_steps": int(sum((r["U"][0] <= U_MIN) or (r["U"][0] >= U_MAX) for r in rows)),
            "reference": {"y_x": f"{REF_OFFSET} + {REF_AMP} sin(2 pi t / {REF_PERIOD})", "y_z": "-y_x / 3"},
            "train_samples": TRAIN_SAMPLES, **loop, "osqp": osqp_info, "osqp_grid": grid}
    (out / "problems.json").write_text(json.dumps(info, indent=2, default=float) + "\n")
    return info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host.codegen.solver_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--problems", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--case", choices=CASES, default="deepc-box",
                    help="deepc-box: the paper's box only (default); deepc-rate: plus |du| <= 31 kPa per step; "
                         "rom-mpc-swimmer: a ROM-MPC of the swimmer's size (ROM_CASE)")
    ap.add_argument("--uncondensed-every", type=int, default=0,
                    help="also solve eq. 13 with OSQP every K steps (slow; 0: never)")
    a = ap.parse_args(argv)
    info = generate(a.out, a.problems, a.seed, a.uncondensed_every, a.case)
    print(json.dumps({k: info.get(k) for k in ("case", "problems", "n", "m", "active_bound_steps", "active_rate_steps",
                                           "uncondensed_exact_max_diff_rel",
                                           "cost_scale", "cond_H")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
