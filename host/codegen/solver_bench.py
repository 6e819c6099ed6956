"""Paper-size DeePC problem set and OSQP embedded export for ``softloop bench solver``.

    python -m host.codegen.solver_bench --out build/solver-bench/gen [--problems 100] [--seed 0]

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


def _settings(scale: float) -> dict:
    return dict(T_ini=T_INI, N=HORIZON, r=R_SVD, u_min=U_MIN, u_max=U_MAX, du_max=None,
                **{k: v * scale for k, v in PAPER_SI.items()})


def train(ds: Dataset):
    """(artifact, controller, cost_scale): COST_SCALE = the power of ten that makes H's mean diagonal O(1)."""
    art, _ = train_deepc(ds, **_settings(1.0))
    d = float(np.mean(np.diag(art["arrays"]["H"])))
    scale = 10.0 ** (-round(math.log10(d)))
    art, ctl = train_deepc(ds, **_settings(scale))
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


def uncondensed_exact_diff(ctl, ui, yi, yr, U, lb, ub) -> float:
    """The uncondensed problem (eq. 13, in g_bar; y = Y_f g and sigma_y = Y_p g - y_ini substituted)
    with the box active set of U fixed, solved exactly (KKT system) and checked (u = U_f g in the
    box, active duals of the right sign); returns max |u - U|."""
    d = ctl.data
    Q, R = ctl.Q, ctl.R
    K = d.Yf.T @ Q @ d.Yf + d.Uf.T @ R @ d.Uf + ctl.lambda_y * d.Yp.T @ d.Yp + ctl.lambda_g * np.eye(ctl.c)
    h = d.Yf.T @ Q @ yr + ctl.lambda_y * d.Yp.T @ yi
    span = ub - lb
    act = (U <= lb + 1e-9 * span) | (U >= ub - 1e-9 * span)
    E = np.vstack([d.Up, d.Uf[act]])
    b = np.concatenate([ui, U[act]])
    c, e = ctl.c, E.shape[0]
    KKT = np.block([[2 * K, E.T], [E, np.zeros((e, e))]])
    sol = np.linalg.solve(KKT, np.concatenate([2 * h, b]))
    g, nu = sol[:c], sol[c:]
    u = d.Uf @ g
    assert np.all(u >= lb - 1e-7 * span) and np.all(u <= ub + 1e-7 * span), "uncondensed: box violated"
    # multipliers of the active box rows (L = cost + nu^T (E g - b)): upper active >= 0, lower <= 0
    mu = nu[len(ui):]
    at_up = U[act] >= ub[act] - 1e-9 * span[act]
    tol = 1e-7 * max(1.0, float(np.max(np.abs(nu)))) if nu.size else 0.0
    assert np.all(mu[at_up] >= -tol) and np.all(mu[~at_up] <= tol), "uncondensed: dual sign"
    return float(np.max(np.abs(u - U)))


def reference(t: np.ndarray) -> np.ndarray:
    yx = REF_OFFSET + REF_AMP * np.sin(2 * np.pi * t / REF_PERIOD)
    return np.stack([yx, -yx / 3.0], axis=1)


def closed_loop(ctl, art, problems: int, seed: int, uncond_every: int):
    """Host DeePC (double, exact condensed solve) on the plant; the per-step problem data."""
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
        U, y = box_qp_exact(H, q, lb, ub, x0)
        active = int(np.sum((U <= lb + 1e-9 * (ub - lb)) | (U >= ub - 1e-9 * (ub - lb))))
        worst_exact = max(worst_exact, uncondensed_exact_diff(ctl, ui, yi, yr, U, lb, ub) / (U_MAX - U_MIN))
        if uncond_every and k % uncond_every == 0:
            try:
                Uu, inf = ctl.solve_uncondensed(ui, yi, yr)
                worst_uncond = max(worst_uncond, float(np.max(np.abs(Uu.reshape(-1) - U))) / (U_MAX - U_MIN))
                n_uncond += 1
            except Exception as e:  # noqa: BLE001 - OSQP on eq. 13 in SI units stalls: reported
                n_uncond_fail += 1
                uncond_err = str(e)[:160]
        rows.append({"z_ini": zi, "y_ref": yr, "u_prev": up, "U": U.copy(), "active": active})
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


def write_problems(rows, path: Path, meta: dict) -> None:
    P = len(rows)
    nz, nref, n = len(rows[0]["z_ini"]), len(rows[0]["y_ref"]), len(rows[0]["U"])
    txt = ["/* Generated by host.codegen.solver_bench: a closed-loop DeePC problem sequence. Not committed. */",
           "#ifndef SB_PROBLEMS_H", "#define SB_PROBLEMS_H", "",
           f"#define SB_NPROB {P}u", f"#define SB_NZ {nz}u", f"#define SB_NREF {nref}u", f"#define SB_NU_H {n}u",
           f"#define SB_U_RANGE {U_MAX - U_MIN!r}", "",
           f"static const float sb_z_ini[{P}][{nz}] = " + _c_floats([r["z_ini"] for r in rows]) + ";",
           f"static const float sb_y_ref[{P}][{nref}] = " + _c_floats([r["y_ref"] for r in rows]) + ";",
           f"static const float sb_u_prev[{P}][1] = " + _c_floats([r["u_prev"] for r in rows]) + ";",
           f"static const double sb_u_opt[{P}][{n}] = " + _c_floats([r["U"] for r in rows], "%.17g", "") + ";",
           "", "#endif", ""]
    path.write_text("\n".join(txt))


def export_osqp(H32: np.ndarray, q0: np.ndarray, out: Path) -> dict:
    """OSQP embedded code of the condensed box QP (float32, vectors mode) into ``out``."""
    import shutil

    import osqp

    n = H32.shape[0]
    P = sp.triu(sp.csc_matrix(H32.astype(float)), format="csc")
    A = sp.eye(n, format="csc")
    lb, ub = np.full(n, U_MIN), np.full(n, U_MAX)
    s = osqp.OSQP()
    s.setup(P=P, q=q0, A=A, l=lb, u=ub, **OSQP_EMB)
    if out.exists():
        shutil.rmtree(out)
    s.codegen(str(out), parameters="vectors", extension_name=None, force_rewrite=True, use_float=True,
              printing_enable=False, prefix="sb_")
    return {"osqp_version": osqp.__version__, **{k: v for k, v in OSQP_EMB.items() if k != "verbose"},
            "float": "float32 (use_float)", "parameters": "vectors"}


def generate(out: Path, problems: int = 100, seed: int = 0, uncond_every: int = 0) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ds = babbling_dataset(seed=seed)
    art, ctl, scale = train(ds)
    summary = write_header(art, out / "paper_deepc.h", SOURCE, name="paper_deepc")
    rows, loop = closed_loop(ctl, art, problems, seed, uncond_every)
    write_problems(rows, out / "problems.h", {})
    H32 = np.asarray(art["arrays"]["H"], dtype=np.float32)
    q0 = art["arrays"]["F_ini"] @ rows[0]["z_ini"] + art["arrays"]["F_ref"] @ rows[0]["y_ref"]
    osqp_info = export_osqp(H32, q0, out / "osqp")
    meta = art["meta"]
    info = {"problems": problems, "seed": seed, "n": int(meta["qp_n"]), "m": int(meta["qp_m"]),
            "T_ini": T_INI, "N": HORIZON, "r": R_SVD, "nu": 1, "ny": 2, "dt": DT,
            "u_min": U_MIN, "u_max": U_MAX, "cost_scale": scale, "weights_si": PAPER_SI,
            "hash": summary["hash"], "cond_H": meta["cond_H"], "eig_H": meta["eig_H"],
            "active_bound_steps": int(sum(r["active"] > 0 for r in rows)),
            "active_bounds_total": int(sum(r["active"] for r in rows)),
            "active_first_input_steps": int(sum((r["U"][0] <= U_MIN) or (r["U"][0] >= U_MAX) for r in rows)),
            "reference": {"y_x": f"{REF_OFFSET} + {REF_AMP} sin(2 pi t / {REF_PERIOD})", "y_z": "-y_x / 3"},
            "train_samples": TRAIN_SAMPLES, **loop, "osqp": osqp_info}
    (out / "problems.json").write_text(json.dumps(info, indent=2, default=float) + "\n")
    return info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m host.codegen.solver_bench", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--problems", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--uncondensed-every", type=int, default=0,
                    help="also solve eq. 13 with OSQP every K steps (slow; 0: never)")
    a = ap.parse_args(argv)
    info = generate(a.out, a.problems, a.seed, a.uncondensed_every)
    print(json.dumps({k: info[k] for k in ("problems", "n", "active_bound_steps", "uncondensed_exact_max_diff_rel",
                                           "cost_scale", "cond_H")}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
