"""The QP's setup products in the model header (host/codegen/header.py, contract C2): codegen writes
the packed Cholesky factor L of the ADMM KKT matrix, G = H^-1, LH (the factor of H) and habs (the
row sums of |H|) as float32 const data, equal to host.codegen.qp_factors' output, with the rho
and sigma they were made with; they stay out of SL_MODEL_HASH (the model's content) and have their
own SL_MODEL_QP_FACTORS_HASH, which the build's check (host.target.flash) and the firmware's init
recompute; a firmware built with the factors solves as one that computes them at init; and the
workspace (RAM) loses the factor arrays."""
from __future__ import annotations

import copy
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from host.codegen import default as default_model
from host.codegen.header import (FACTOR_ARRAYS, QP_SIGMA, factors_hash, model_hash, parse_header_arrays,
                                 parse_header_factors, parse_header_macros, qp_factor_functions, render_header)
from host.codegen.rom_artifact import rom_artifact
from host.learn.lti import DiscreteLTI
from host.target.flash import FlashError, read_header

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "firmware" / "src"
DEFAULT_H = SRC / "models" / "default_deepc.h"
WARN = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wdouble-promotion", "-Wconversion",
        "-Wno-sign-conversion", "-Werror"]
FACTOR_BLOCK = re.compile(r"^/\* The QP's setup products.*?(?=^#endif\s*\Z)", re.M | re.S)

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="a host C compiler is needed")


@pytest.fixture(scope="module")
def deepc():
    art = default_model.default_artifact()
    text, s = render_header(art, "model.npz", name="m")
    return art, text, s


@pytest.fixture(scope="module")
def rom():
    rng = np.random.default_rng(3)
    A = rng.standard_normal((3, 3))
    A *= 0.8 / max(abs(np.linalg.eigvals(A)))
    sys = DiscreteLTI(A, rng.standard_normal((3, 2)), rng.standard_normal((2, 3)), np.zeros((2, 2)), 0.05)
    art, _ = rom_artifact(sys, horizon=5, Wy=10.0, Wu=0.01, Wdu=0.1, u_max=1.0, du_max=0.3,
                          observer_poles=[0.2, 0.3, 0.4])
    text, s = render_header(art, "rom.npz", name="r")
    return art, text, s


def _expected(text: str):
    """qp_factors' rho and factors of the header's own float32 H and A_con (host.codegen.qp_factors)."""
    choose_rho, factors = qp_factor_functions()
    mac = parse_header_macros(text)
    a = parse_header_arrays(text)
    n, m = int(mac["SL_QP_N"].rstrip("u")), int(mac["SL_QP_M"].rstrip("u"))
    H = a["H"].astype(np.float64).reshape(n, n)
    A = a["A_con"].astype(np.float64).reshape(m, n) if m else np.zeros((0, n))
    rho = np.float32(choose_rho(H, A))
    return rho, factors(H, A, float(rho), float(np.float32(QP_SIGMA))), n


@pytest.mark.parametrize("which", ["deepc", "rom"])
def test_header_factors_are_qp_factors_output(which, deepc, rom):
    art, text, s = {"deepc": deepc, "rom": rom}[which]
    rho, want, n = _expected(text)
    got = parse_header_factors(text)
    assert list(got) == list(FACTOR_ARRAYS)                       # L, G, LH, habs, in that order
    for k in FACTOR_ARRAYS:
        w = np.asarray(want[k], dtype=np.float32).ravel()
        assert got[k].tobytes() == w.tobytes(), k                   # bit for bit, as qp_factors gives them
    assert got["L"].size == got["LH"].size == n * (n + 1) // 2 and got["G"].size == n * n and got["habs"].size == n
    mac = parse_header_macros(text)
    assert np.float32(mac["SL_MODEL_QP_RHO"].rstrip("f")) == rho
    assert np.float32(mac["SL_MODEL_QP_SIGMA"].rstrip("f")) == np.float32(QP_SIGMA)
    assert mac["SL_MODEL_QP_FACTORS"] == "1u" and mac["SL_MODEL_QP_HAS_G"] == "1u"
    assert mac["SL_QP_RAM_FACTORS"] == "0"
    prod = {"rho": rho, "sigma": np.float32(QP_SIGMA), **got}
    assert mac["SL_MODEL_QP_FACTORS_HASH"] == f"0x{factors_hash(prod):08X}u" == s["factors"]["hash"] + "u"
    assert s["factors"]["bytes"] == {k: 4 * got[k].size for k in FACTOR_ARRAYS}
    # the model's content hash is the arrays' alone: the factors are derived data
    kind = "rom_mpc" if which == "rom" else "deepc"
    assert s["hash"] == art["meta"]["hash"] == f"0x{model_hash(s['dims'], art['arrays'], kind):08X}"
    # the packed layout: L L^T = K, the diagonal slots holding 1/L_ii (float32 rounding of the entries)
    H = parse_header_arrays(text)["H"].astype(float).reshape(n, n)
    Lf = np.zeros((n, n))
    for i in range(n):
        r = i * (i + 1) // 2
        Lf[i, :i] = got["L"][r:r + i]
        Lf[i, i] = 1.0 / got["L"][r + i]
    m = int(mac["SL_QP_M"].rstrip("u"))
    A = parse_header_arrays(text)["A_con"].astype(float).reshape(m, n) if m else np.zeros((0, n))
    K = H + (float(rho) + float(np.float32(QP_SIGMA))) * np.eye(n) + float(rho) * A.T @ A
    assert np.max(np.abs(Lf @ Lf.T - K)) <= 1e-5 * np.max(np.abs(K))   # n FLT_EPSILON-sized, n = 10, 5


def test_box_only_header_has_factors_too(deepc):
    art = copy.deepcopy(deepc[0])
    n = art["meta"]["qp_n"]
    art["arrays"]["A_con"] = np.zeros((0, n))
    art["arrays"]["du_max"] = np.full(art["meta"]["nu"], 1e30)
    art["meta"]["qp_m"] = 0
    art["meta"].pop("hash")
    text, s = render_header(art, "m.npz")
    rho, want, _ = _expected(text)
    got = parse_header_factors(text)
    assert got["L"].tobytes() == np.asarray(want["L"], np.float32).tobytes()
    assert "sl_model_A_con" not in text and s["factors"]["total_bytes"] == 4 * (2 * 55 + 100 + 10)


def test_the_committed_default_header_carries_the_factors():
    text = DEFAULT_H.read_text()
    rho, want, n = _expected(text)
    got = parse_header_factors(text)
    for k in FACTOR_ARRAYS:
        assert got[k].tobytes() == np.asarray(want[k], np.float32).tobytes(), k
    hdr = read_header(DEFAULT_H)
    assert hdr.hash_hex == "0x3E986345" and hdr.factors is not None and hdr.factors["rho"] == float(rho)


# ---------------------------------------------------------------- the build's check refuses edits

def test_flash_check_refuses_edited_or_stale_factors(deepc, tmp_path):
    _, text, _ = deepc
    got = parse_header_factors(text)
    from host.codegen.header import format_float

    old = format_float(got["L"][7])
    new = format_float(got["L"][7] * np.float32(1.001))     # a factor of another H (the check allows 1e-6)
    assert old in text
    edited = text.replace(old, new, 1)
    p = tmp_path / "edited.h"
    p.write_text(edited)
    with pytest.raises(FlashError, match=r"SL_MODEL_QP_FACTORS_HASH = 0x[0-9A-F]{8}, but rho, sigma and the qp_ "
                                         r"arrays hash to 0x[0-9A-F]{8}"):
        read_header(p)
    # the same edit with the factors' hash made to match: the values are not this H's factor
    prod = {"rho": np.float32(parse_header_macros(text)["SL_MODEL_QP_RHO"].rstrip("f")),
            "sigma": np.float32(QP_SIGMA), **parse_header_factors(edited)}
    stale = re.sub(r"#define SL_MODEL_QP_FACTORS_HASH 0x[0-9A-F]{8}u",
                   f"#define SL_MODEL_QP_FACTORS_HASH 0x{factors_hash(prod):08X}u", edited)
    p.write_text(stale)
    with pytest.raises(FlashError, match=r"sl_model_qp_L\[7\] = .*, but the setup product of this header's H, "
                                         r"A_con, rho .* is .* stale factors"):
        read_header(p)
    # factor arrays without the macro that announces them
    p.write_text(text.replace("#define SL_MODEL_QP_FACTORS 1u\n", ""))
    with pytest.raises(FlashError, match="sl_model_qp_L is present but SL_MODEL_QP_FACTORS is not defined"):
        read_header(p)
    # a header without factors (the older contract) still passes
    p.write_text(FACTOR_BLOCK.sub("", text))
    assert "sl_model_qp_" not in p.read_text() and read_header(p).factors is None


@needs_cc
def test_model_check_h_stops_a_mis_sized_factor(deepc, tmp_path):
    _, text, _ = deepc
    bad = tmp_path / "bad.h"
    bad.write_text(text.replace("sl_model_qp_habs[SL_QP_N]", "sl_model_qp_habs[SL_QP_N + 1]"))
    check = tmp_path / "check.c"
    check.write_text('#include "models/model_check.h"\nint sl_check_ok;\n')
    p = subprocess.run(["cc", *WARN, f"-I{SRC}", f'-DSL_MODEL_HEADER="{bad}"', "-fsyntax-only", str(check)],
                       capture_output=True, text=True)
    assert p.returncode != 0 and "model_header_sl_model_qp_habs_is_not_SL_QP_N" in p.stderr


# ------------------------------------------- the firmware solves the same with and without them

_DRIVER = r"""
#include <math.h>
#include <stdio.h>
#include "predict/deepc.h"
static sl_deepc_workspace_t ws;
char ws_bytes[sizeof(sl_deepc_workspace_t)];
int main(void)
{
    sl_deepc_settings_t s;
    sl_deepc_info_t info;
    float u[SL_MODEL_NU], up[SL_MODEL_NU], y[SL_MODEL_NY], yref[SL_DEEPC_NYREF];
    unsigned k, j, i;
    sl_err_t e;
    sl_deepc_settings_default(&s);
    e = sl_deepc_init(&ws, &s);
    printf("init %d %u\n", (int)e, (unsigned)sizeof ws_bytes);
    if (e != SL_OK) return 0;
    for (j = 0; j < SL_MODEL_NU; ++j) up[j] = 0.5f * (sl_model_u_min[j] + sl_model_u_max[j]);
    for (i = 0; i < SL_MODEL_NY; ++i) y[i] = 0.0f;
    for (k = 0; k < 80; ++k) {
        for (i = 0; i < SL_DEEPC_NYREF; ++i)
            yref[i] = 0.02f * sinf(0.1f * (float)(k + i / SL_MODEL_NY)) * (float)(1 + i % SL_MODEL_NY);
        (void)sl_deepc_push(&ws, up, y);
        e = sl_deepc_step(&ws, yref, up, u, &info);
        printf("%d %d %d", (int)e, (int)info.qp.status, (int)info.held);
        for (j = 0; j < SL_MODEL_NU; ++j) { printf(" %.9g", (double)u[j]); up[j] = u[j]; }
        printf("\n");
        for (i = 0; i < SL_MODEL_NY; ++i) y[i] = 0.8f * y[i] + 2e-7f * (float)(i + 1) * up[0];
    }
    return 0;
}
"""


def _run_driver(h: Path, tmp: Path, name: str):
    drv = tmp / "driver.c"
    drv.write_text(_DRIVER)
    exe = tmp / name
    p = subprocess.run(["cc", "-O2", *WARN, f"-I{SRC}", f'-DSL_MODEL_HEADER="{h}"', "-o", str(exe), str(drv),
                        str(SRC / "predict" / "deepc.c"), str(SRC / "predict" / "qp.c"), "-lm"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    out = subprocess.run([str(exe)], capture_output=True, text=True, timeout=60).stdout.split("\n")
    head = out[0].split()
    rows = [ln.split() for ln in out[1:] if ln.strip()]
    return int(head[1]), int(head[2]), rows


@needs_cc
def test_firmware_solves_the_same_with_and_without_factors(tmp_path):
    """deepc.c + qp.c on the committed default header, once set up on the header's factors
    (sl_qp_setup_factored) and once on the same header with the factor block removed (sl_qp_setup
    computes them in float32 at init), in the same closed loop of 80 steps: the same statuses
    step by step, the inputs within the solver's tolerance, and the workspace smaller by the
    factor arrays."""
    text = DEFAULT_H.read_text()
    plain = tmp_path / "plain.h"
    plain.write_text(FACTOR_BLOCK.sub("", text))
    mac = parse_header_macros(text)
    assert "SL_MODEL_QP_FACTORS" not in parse_header_macros(plain.read_text())
    e_f, ws_f, rows_f = _run_driver(DEFAULT_H, tmp_path, "with_factors")
    e_p, ws_p, rows_p = _run_driver(plain, tmp_path, "computed_at_init")
    assert e_f == e_p == 0 and len(rows_f) == len(rows_p) == 80
    a = parse_header_arrays(text)
    n = int(mac["SL_QP_N"].rstrip("u"))
    lo, hi = float(a["u_min"][0]), float(a["u_max"][0])
    H = a["H"].astype(float).reshape(n, n)
    ev = np.linalg.eigvalsh(H)
    # both stop at eps_abs = eps_rel = 1e-5 (deepc's defaults); a residual of that size moves the
    # solution by at most cond(H) times it, relative to the input's scale (the range)
    tol = ev[-1] / ev[0] * 1e-5 * (hi - lo)
    solved = 0
    for rf, rp in zip(rows_f, rows_p):
        assert rf[:3] == rp[:3]                                  # error, status, held: step by step
        assert abs(float(rf[3]) - float(rp[3])) <= tol, (rf, rp, tol)
        solved += rf[1] == "1"
    assert solved >= 70                                         # after the T_ini warm-up, every step
    ntri = n * (n + 1) // 2
    assert ws_p - ws_f >= 4 * (2 * ntri + n * n + n) - 64       # L, G, LH, habs left the RAM (less pointers)


@needs_cc
def test_firmware_init_refuses_edited_factors(tmp_path):
    """A header whose factor values were changed after codegen (its SL_MODEL_QP_FACTORS_HASH no longer
    matches): sl_deepc_init refuses it (SL_ERR_RANGE), as it refuses a wrong SL_MODEL_HASH."""
    text = DEFAULT_H.read_text()
    got = parse_header_factors(text)
    from host.codegen.header import format_float

    old = format_float(got["G"][3])
    bad = tmp_path / "bad.h"
    bad.write_text(text.replace(old, format_float(np.nextafter(got["G"][3], np.float32(9))), 1))
    e, _, rows = _run_driver(bad, tmp_path, "edited")
    assert e != 0 and rows == []
