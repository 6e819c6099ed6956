"""ROM-MPC code generation: the rom_mpc header contract (rendering, hash, refusals), its C (strict C99,
avr-gcc), the build's header check, the artifact (from an LTI and from a dataset, the train CLI
functions), and the parity of the firmware's float32 step (rom_mpc.c + qp.c, compiled here with a
generated header) with the host's double ROM-MPC (host/control/rom_mpc.py, OSQP)."""

from __future__ import annotations

import argparse
import copy
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.codegen import default as default_model
from host.target.flash import FlashError, read_header
from host.codegen.header import (ROM_CONTRACT_ARRAYS, ROM_DIM_KEYS, CodegenError, fnv1a32, model_hash,
                                 parse_header_arrays, parse_header_macros, render_header, validate_artifact,
                                 write_header)
from host.commands.train_rom import add_train_rom_args, cmd_train_rom
from host.codegen.rom_artifact import parse_pairs, rom_artifact, train_rom
from host.control.rom_mpc import antagonistic_map, auto_cost_scale
from host.learn.datasets import save_dataset
from host.learn.errors import ModelError
from host.learn.lti import DiscreteLTI
from host.learn.model import load_artifact

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "firmware" / "src"
WARN = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wdouble-promotion", "-Wconversion",
        "-Wno-sign-conversion", "-Werror"]


def plant(seed=0, n=4, m=3, p=2):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A *= 0.9 / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((p, n))
    D = 0.05 * rng.standard_normal((p, m))
    return DiscreteLTI(A, B, C, D, 0.05)


#: the parity model: 3 inputs, 0 and 1 antagonistic (2 independent), N 6, rate limit
SETTINGS = dict(horizon=6, Wy=[10.0, 5.0], Wu=0.01, Wdu=0.1, u_max=[1.0, 1.0, 0.8], du_max=0.25, pairs=[(0, 1)],
                observer_poles=[0.2, 0.3, 0.4, 0.5], u_op=[0.2, -0.2, 0.1], y_op=[1.0, -0.5])


@pytest.fixture(scope="module")
def rom():
    return rom_artifact(plant(), **SETTINGS)


@pytest.fixture(scope="module")
def rom_header(rom, tmp_path_factory):
    h = tmp_path_factory.mktemp("rom") / "rom_model.h"
    s = write_header(rom[0], h, "rom.npz", name="parity")
    return h, s


def _edit(art, drop_hash=True, **arrays):
    a = copy.deepcopy(art)
    a["arrays"].update(arrays)
    if drop_hash:
        a["meta"].pop("hash", None)
    return a


def _refused(art, match, tmp_path):
    out = tmp_path / "refused.h"
    with pytest.raises(CodegenError, match=match):
        write_header(art, out, "m.npz")
    assert not out.exists() and not list(tmp_path.glob("refused.h*"))


# ----------------------------------------------------------------------------- the artifact

def test_artifact_arrays_are_the_host_controllers(rom):
    art, ctl = rom
    a, meta = art["arrays"], art["meta"]
    s = meta["settings"]["cost_scale"]
    assert s == auto_cost_scale(ctl.H) and 0.3 < s * np.mean(np.diag(ctl.H)) < 3.2      # H O(1) for float32
    np.testing.assert_array_equal(a["H"], s * ctl.H)
    np.testing.assert_array_equal(a["F_x"], s * ctl.F_x)
    np.testing.assert_array_equal(a["F_ref"], s * ctl.F_r)
    np.testing.assert_allclose(a["F_p"], s * ctl.F_p @ a["T"], rtol=0, atol=0)
    np.testing.assert_array_equal(a["T"], antagonistic_map(3, [(0, 1)]))
    assert a["T"].tolist() == [[1, 0], [-1, 0], [0, 1]]
    assert a["v_max"].tolist() == [1.0, 0.8] and a["v_min"].tolist() == [-1.0, -0.8]
    assert a["dv_max"].tolist() == [0.25, 0.25]
    np.testing.assert_array_equal(a["A_con"], np.eye(12) - np.eye(12, k=-2))
    assert (meta["nu"], meta["nu_phys"], meta["ny"], meta["nx"], meta["t_ini"], meta["horizon"], meta["qp_n"],
            meta["qp_m"]) == (2, 3, 2, 4, 0, 6, 12, 12)
    assert sorted(np.abs(np.linalg.eigvals(a["A"] - a["L"] @ a["C"]))) == pytest.approx([0.2, 0.3, 0.4, 0.5])
    assert meta["observer_spectral_radius"] == pytest.approx(0.5)
    dims = {k: meta[k] for k in ROM_DIM_KEYS}
    assert meta["hash"] == f"0x{model_hash(dims, a, 'rom_mpc'):08X}"
    # the scaled QP has the host's minimiser: (s H, s q) -> the same V
    rng = np.random.default_rng(1)
    x0, yr, up = rng.standard_normal(4), rng.standard_normal((6, 2)), a["T"] @ rng.uniform(-0.5, 0.5, 2)
    q = ctl.linear_term(x0, yr, up)
    v_unscaled = np.linalg.solve(ctl.H, -q)
    v_scaled = np.linalg.solve(a["H"], -(a["F_x"] @ x0 + a["F_ref"] @ yr.ravel() + a["F_p"] @ np.linalg.pinv(a["T"]) @ up))
    np.testing.assert_allclose(v_scaled, v_unscaled, rtol=1e-9, atol=1e-9)


def test_kalman_observer_and_no_rate_limit():
    art, _ = rom_artifact(plant(2), horizon=4, Wy=1.0, Wu=0.1, u_max=2.0, kalman_Q=0.5, kalman_R=2.0)
    m = art["meta"]
    assert m["observer"] == "kalman" and m["qp_m"] == 0 and m["nu"] == m["nu_phys"] == 3
    assert art["arrays"]["A_con"].shape == (0, 12) and np.all(art["arrays"]["dv_max"] == 1e30)
    assert 0 < m["observer_spectral_radius"] < 1
    text, s = render_header(art, "k.npz")
    assert "sl_model_A_con" not in text and "#define SL_QP_M 0u" in text and "A_con" not in s["bytes"]


def test_artifact_refuses_bad_settings():
    with pytest.raises(ModelError, match="u_max must be > 0"):
        rom_artifact(plant(), horizon=3, Wu=0.1, u_max=0.0)
    with pytest.raises(ModelError, match="antagonistic pairs must be distinct"):
        rom_artifact(plant(), horizon=3, Wu=0.1, u_max=1.0, pairs=[(0, 0)])
    with pytest.raises(ModelError, match="inside the unit circle"):
        rom_artifact(plant(), horizon=3, Wu=0.1, u_max=1.0, observer_poles=[0.2, 0.3, 0.4, 1.1])
    with pytest.raises(ModelError, match="condensed Hessian is not positive definite"):
        rom_artifact(plant(), horizon=3, Wu=0.0, u_max=1.0)        # 3 inputs, 2 outputs: weight the inputs
    with pytest.raises(ModelError, match="horizon must be >= 1"):
        rom_artifact(plant(), horizon=0)
    with pytest.raises(ModelError, match="--pairs takes"):
        parse_pairs("0-1")
    assert parse_pairs("0:1, 2:3") == [(0, 1), (2, 3)] and parse_pairs(None) == []


# ------------------------------------------------------------------------------ the header

def test_header_macros_values_order_and_hash(rom, rom_header):
    art, _ = rom
    h, summary = rom_header
    text = h.read_text()
    mac = parse_header_macros(text)
    assert mac["SL_MODEL_KIND"] == "SL_MODEL_KIND_ROM_MPC"
    assert (mac["SL_MODEL_NU"], mac["SL_MODEL_NU_PHYS"], mac["SL_MODEL_NY"], mac["SL_MODEL_NX"], mac["SL_MODEL_T_INI"],
            mac["SL_MODEL_HORIZON"], mac["SL_QP_N"], mac["SL_QP_M"], mac["SL_MODEL_NZ_INI"]) == \
        ("2u", "3u", "2u", "4u", "0u", "6u", "12u", "12u", "0u")
    assert mac["SL_MODEL_HASH"] == summary["hash"] + "u" == art["meta"]["hash"] + "u"
    assert "#define SL_MODEL_RD(arr, i) pgm_read_float(&(arr)[(i)])" in text
    assert "#define SL_MODEL_RD(arr, i) ((arr)[(i)])" in text
    vals = parse_header_arrays(text)
    assert list(vals) == list(ROM_CONTRACT_ARRAYS)
    for k in ROM_CONTRACT_ARRAYS:
        want = np.asarray(art["arrays"][k], dtype=np.float32).ravel()
        assert vals[k].tobytes() == want.tobytes(), k
    # hand-computed hash: 8 dims as uint32 LE (NU_PHYS last), then the arrays as float32 LE in order
    d = art["meta"]
    raw = np.array([d[k] for k in ("nu", "ny", "nx", "t_ini", "horizon", "qp_n", "qp_m", "nu_phys")], "<u4").tobytes()
    raw += b"".join(np.asarray(art["arrays"][k], "<f4").tobytes() for k in ROM_CONTRACT_ARRAYS)
    assert f"0x{fnv1a32(raw):08X}" == summary["hash"]
    assert summary["bytes"]["H"] == 12 * 12 * 4 and summary["bytes"]["F_ref"] == 12 * 12 * 4
    assert summary["total_bytes"] == 4 * sum(np.asarray(art["arrays"][k]).size for k in ROM_CONTRACT_ARRAYS)
    # any one float32 ulp changes the hash
    dims = {k: d[k] for k in ROM_DIM_KEYS}
    for k in ROM_CONTRACT_ARRAYS:
        ch = {kk: np.array(v, dtype=float, copy=True, order="C") for kk, v in art["arrays"].items()}
        flat = ch[k].reshape(-1)
        flat[0] = np.nextafter(np.float32(flat[0]), np.float32(np.inf))
        assert model_hash(dims, ch, "rom_mpc") != int(summary["hash"], 16), k
    assert model_hash(dict(dims, nu_phys=4), art["arrays"], "rom_mpc") != int(summary["hash"], 16)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_refuses_non_finite(rom, bad, tmp_path):
    L = np.array(rom[0]["arrays"]["L"])
    L[2, 1] = bad
    _refused(_edit(rom[0], L=L), r"array L has 1 non-finite value\(s\) \(NaN or Inf; first at index \(2, 1\)\)", tmp_path)


@pytest.mark.parametrize("key,shape,match", [
    ("A", (4, 3), r"array A has shape \(4, 3\) but the dimensions in meta need \(4 x 4\)"),
    ("B", (4, 2), r"array B has shape \(4, 2\) but .* need \(4 x 3\)"),
    ("F_x", (12, 5), r"array F_x has shape \(12, 5\) but .* need \(12 x 4\)"),
    ("F_p", (12, 3), r"array F_p has shape \(12, 3\) but .* need \(12 x 2\)"),
    ("T", (3, 3), r"array T has shape \(3, 3\) but .* need \(3 x 2\)"),
    ("y_op", (3,), r"array y_op has shape \(3,\) but .* need \(2\)"),
    ("H", (11, 11), r"array H has shape \(11, 11\)"),
])
def test_refuses_mis_sized(rom, key, shape, match, tmp_path):
    _refused(_edit(rom[0], **{key: np.ones(shape)}), match, tmp_path)


def test_refuses_missing_arrays_and_bad_dimensions(rom, tmp_path):
    art = _edit(rom[0])
    del art["arrays"]["F_ref"]
    _refused(art, r"array F_ref is missing \(expected shape \(12, 12\)\)", tmp_path)
    for key, val, match in (("t_ini", 2, r"dimension 't_ini' must be 0 for a ROM-MPC model"),
                            ("qp_n", 11, r"dimension 'qp_n' = 11 must equal horizon \* nu = 6 \* 2 = 12"),
                            ("qp_m", 5, r"dimension 'qp_m' = 5 must be 0"),
                            ("nx", 0, r"dimension 'nx' must be >= 1"),
                            ("nu_phys", None, r"dimension 'nu_phys' in the artifact's meta must be a non-negative")):
        art = _edit(rom[0])
        art["meta"][key] = val
        _refused(art, match, tmp_path)


def test_refuses_unstable_observer(rom, tmp_path):
    a = rom[0]["arrays"]
    L = np.zeros_like(a["L"])                       # A - L C = A: spectral radius 0.9 is still stable ...
    validate_artifact(_edit(rom[0], L=L))
    _refused(_edit(rom[0], L=-5.0 * np.linalg.pinv(a["C"])), r"unstable observer: the spectral radius of A - L C",
             tmp_path)


@pytest.mark.parametrize("T,match", [
    ([[1, 1], [-1, 0], [0, 1]], r"array T row 0 is \[1\.0, 1\.0\]: every row of the input map must be a single"),
    ([[0.5, 0], [-1, 0], [0, 1]], r"array T row 0 is \[0\.5, 0\.0\]"),
    ([[0, 0], [-1, 0], [0, 1]], r"array T row 0 is \[0\.0, 0\.0\]"),
    ([[1, 0], [-1, 0], [1, 0]], r"array T column 1 is zero"),
])
def test_refuses_an_input_map_that_is_not_a_box(rom, T, match, tmp_path):
    _refused(_edit(rom[0], T=np.array(T, dtype=float)), match, tmp_path)


def test_refuses_bad_hessian_bounds_rate_rows_and_hash(rom, tmp_path):
    a = rom[0]["arrays"]
    H = np.array(a["H"])
    Hn = H.copy()
    Hn[0, 1] += 0.5
    _refused(_edit(rom[0], H=Hn), r"Hessian H is not symmetric", tmp_path)
    _refused(_edit(rom[0], H=-np.eye(12)), r"Hessian H is not positive definite: smallest eigenvalue -1", tmp_path)
    _refused(_edit(rom[0], v_min=np.array([-1.0, 0.9])), r"v_min > v_max for independent input 1", tmp_path)
    _refused(_edit(rom[0], dv_max=np.array([0.25, -0.1])), r"dv_max is negative for independent input 1", tmp_path)
    _refused(_edit(rom[0], A_con=np.eye(12)), r"array A_con row 2 is not the rate row", tmp_path)
    _refused(_edit(rom[0], drop_hash=False, F_x=2.0 * a["F_x"]), r"meta hash 0x[0-9A-F]{8} does not match", tmp_path)


# --------------------------------------------------------------------------------- valid C

def _use_all_tu(h: Path) -> str:
    names = ", ".join(f"sl_model_{k}" for k in ROM_CONTRACT_ARRAYS)
    return f"""#include "{h}"
#define CHECK(name, cond) typedef char name[(cond) ? 1 : -1]
CHECK(c_kind, SL_MODEL_KIND == SL_MODEL_KIND_ROM_MPC);
CHECK(c_h, sizeof(sl_model_H) == SL_QP_N * SL_QP_N * sizeof(float));
CHECK(c_t, sizeof(sl_model_T) == SL_MODEL_NU_PHYS * SL_MODEL_NU * sizeof(float));
const void *const sl_refs[] = {{ {names} }};
float sl_first_h(void) {{ return SL_MODEL_RD(sl_model_H, 0); }}
const char sl_units[] = SL_MODEL_U_UNITS SL_MODEL_Y_UNITS SL_MODEL_GENERATOR_VERSION;
const unsigned long sl_hash = SL_MODEL_HASH;
"""


@pytest.mark.parametrize("cc", ["cc", "avr-gcc"])
def test_header_and_firmware_compile(cc, rom_header, tmp_path):
    """The header alone (every symbol used), and rom_mpc.c + qp.c + core/firmware.c's model check with the
    firmware's warning flags: strict C99 for the host, and for the ATmega2560 (PROGMEM, SL_MODEL_RD) the
    measurement build (-DSL_AVR_MEASURE_ONLY, the ROM-MPC cycle bench); without it the AVR refuses the
    model in rom_mpc.c and the model check, with the measured reason (models/avr_refusal.h)."""
    if shutil.which(cc) is None:
        pytest.skip(f"{cc} is not installed")
    h, _ = rom_header
    arch = ["-mmcu=atmega2560", "-Os"] if cc == "avr-gcc" else ["-O2"]
    src = tmp_path / "use.c"
    src.write_text(_use_all_tu(h))
    p = subprocess.run([cc, *arch, *WARN, "-c", "-o", str(tmp_path / "use.o"), str(src)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    check = tmp_path / "check.c"
    check.write_text('#include "models/model_check.h"\nint sl_check_ok;\n')
    measure = ["-DSL_AVR_MEASURE_ONLY=1"] if cc == "avr-gcc" else []
    for unit in (SRC / "predict" / "rom_mpc.c", SRC / "predict" / "qp.c", SRC / "predict" / "deepc.c", check):
        p = subprocess.run([cc, *arch, *WARN, *measure, f"-I{SRC}", f'-DSL_MODEL_HEADER="{h}"', "-c", "-o",
                            str(tmp_path / (unit.stem + ".o")), str(unit)], capture_output=True, text=True)
        assert p.returncode == 0, (unit.name, p.stderr)
    if cc == "avr-gcc":
        from host.target.flash import AVR_REFUSAL

        for unit in (SRC / "predict" / "rom_mpc.c", check):
            p = subprocess.run([cc, *arch, *WARN, f"-I{SRC}", f'-DSL_MODEL_HEADER="{h}"', "-fsyntax-only", str(unit)],
                               capture_output=True, text=True)
            assert p.returncode != 0 and AVR_REFUSAL in p.stderr, (unit.name, p.stderr)


def test_model_check_h_stops_a_mis_sized_header(rom_header, tmp_path):
    h, _ = rom_header
    bad = tmp_path / "bad.h"
    bad.write_text(h.read_text().replace("sl_model_F_p[SL_QP_N * SL_MODEL_NU]", "sl_model_F_p[SL_QP_N * SL_MODEL_NU + 1]"))
    check = tmp_path / "check.c"
    check.write_text('#include "models/model_check.h"\nint sl_check_ok;\n')
    p = subprocess.run(["cc", *WARN, f"-I{SRC}", f'-DSL_MODEL_HEADER="{bad}"', "-fsyntax-only", str(check)],
                       capture_output=True, text=True)
    assert p.returncode != 0 and "model_header_sl_model_F_p_is_not_SL_QP_N_x_NU" in p.stderr


def test_flash_check_accepts_the_header_and_names_mismatches(rom_header, tmp_path):
    h, s = rom_header
    hdr = read_header(h)
    assert hdr.kind_name == "rom_mpc" and hdr.hash_hex == s["hash"] and hdr.dims["nu_phys"] == 3
    p = subprocess.run([sys.executable, "-m", "host.target.flash", "check", str(h)], capture_output=True, text=True,
                       cwd=ROOT)
    assert p.returncode == 0 and "rom_mpc" in p.stdout and "NU_PHYS 3" in p.stdout
    text = h.read_text()
    vals = parse_header_arrays(text)
    from host.codegen.header import format_float

    old = format_float(vals["F_x"][3])
    cases = {
        "hash": (text.replace(old, format_float(np.nextafter(vals["F_x"][3], np.float32(9))), 1),
                 r"SL_MODEL_HASH = 0x[0-9A-F]{8}, but its dims and arrays hash to 0x[0-9A-F]{8}"),
        "size": (text.replace("sl_model_L[SL_MODEL_NX * SL_MODEL_NY]", "sl_model_L[SL_MODEL_NX * SL_MODEL_NU]"),
                 r"sl_model_L is declared \[SL_MODEL_NX \* SL_MODEL_NU\] = 8, but SL_MODEL_NX \* SL_MODEL_NY = 8|"
                 r"sl_model_L"),
        "dims": (text.replace("#define SL_QP_N 12u", "#define SL_QP_N 13u"),
                 r"SL_QP_N = 13 but SL_MODEL_HORIZON \* SL_MODEL_NU = 6 \* 2 = 12"),
        "nu_phys": (text.replace("#define SL_MODEL_NU_PHYS 3u", "#define SL_MODEL_NU_PHYS 4u"),
                    r"sl_model_B is declared \[SL_MODEL_NX \* SL_MODEL_NU_PHYS\] = 16, but SL_MODEL_NX \* "
                    r"SL_MODEL_NU_PHYS = 16|sl_model_B has 12 values, but SL_MODEL_NX \* SL_MODEL_NU_PHYS = 16"),
        "accessor": (text.replace("#define SL_MODEL_RD(", "#define SL_MODEL_READ("), r"no SL_MODEL_RD"),
    }
    for what, (bad_text, match) in cases.items():
        assert bad_text != text, what
        bad = tmp_path / f"{what}.h"
        bad.write_text(bad_text)
        if what == "size":
            # NX * NU = 4 * 2 = NX * NY = 4 * 2: same count; drop L's first value instead
            start = text.index("sl_model_L[")
            first = text.index(format_float(vals["L"][0]) + ", ", start)
            bad_text = text[:first] + text[first + len(format_float(vals["L"][0]) + ", "):]
            bad.write_text(bad_text)
            match = r"sl_model_L has 7 values, but SL_MODEL_NX \* SL_MODEL_NY = 8"
        with pytest.raises(FlashError, match=match):
            read_header(bad)
        p = subprocess.run([sys.executable, "-m", "host.target.flash", "check", str(bad)], capture_output=True,
                           text=True, cwd=ROOT)
        assert p.returncode == 1 and "does not match" in p.stderr, what


def test_committed_test_header_is_reproducible():
    gen = ROOT / "firmware" / "tests" / "models" / "gen_test_rom_small.py"
    p = subprocess.run([sys.executable, str(gen), "--check"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert "up to date" in p.stdout
    spec = importlib.util.spec_from_file_location("gen_test_rom_small", gen)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    text, s = render_header(mod.artifact(), mod.SOURCE, name="test_rom_small")
    assert text == (ROOT / "firmware" / "tests" / "models" / "test_rom_small.h").read_text()
    assert read_header(mod.HEADER).hash_hex == s["hash"]


# ------------------------------------------------------------------------ parity with the host

_DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "predict/rom_mpc.h"
static sl_rom_mpc_workspace_t ws;
int main(int argc, char **argv)
{
    sl_rom_mpc_settings_t s;
    float x[SL_MODEL_NX], yr[SL_ROM_MPC_NYREF], up[SL_MODEL_NU_PHYS], u[SL_MODEL_NU_PHYS];
    unsigned i;
    sl_rom_mpc_settings_default(&s);
    if (argc > 1) s.qp.max_iter = (uint32_t)atoi(argv[1]);
    if (sl_rom_mpc_init(&ws, &s) != SL_OK) { printf("init failed\n"); return 2; }
    for (;;) {
        sl_rom_mpc_info_t info;
        sl_err_t err;
        for (i = 0; i < SL_MODEL_NX; ++i) if (scanf("%f", &x[i]) != 1) return 0;
        for (i = 0; i < SL_ROM_MPC_NYREF; ++i) if (scanf("%f", &yr[i]) != 1) return 3;
        for (i = 0; i < SL_MODEL_NU_PHYS; ++i) if (scanf("%f", &up[i]) != 1) return 3;
        if (sl_rom_mpc_set_state(&ws, x) != SL_OK) return 4;
        err = sl_rom_mpc_step(&ws, yr, up, u, &info);
        printf("%d %d %u %d", (int)err, (int)info.qp.status, (unsigned)info.qp.iter, (int)info.held);
        for (i = 0; i < SL_MODEL_NU_PHYS; ++i) printf(" %.9g", (double)u[i]);
        printf("\n");
    }
}
"""


def _build_driver(h: Path, tmp: Path) -> Path:
    drv = tmp / "driver.c"
    drv.write_text(_DRIVER)
    exe = tmp / "rom_driver"
    p = subprocess.run(["cc", "-O2", *WARN, f"-I{SRC}", f'-DSL_MODEL_HEADER="{h}"', "-o", str(exe), str(drv),
                        str(SRC / "predict" / "rom_mpc.c"), str(SRC / "predict" / "qp.c"), "-lm"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    return exe


def test_parity_firmware_float32_vs_host_double(rom, rom_header, tmp_path):
    """The firmware's u(t) (float32 ADMM, rom_mpc.c + qp.c with the generated header) against
    ROMMPC.solve (OSQP, double, eps 1e-9) on 60 random (x0, y_ref, u_prev) draws, active box and
    rate bounds included: the largest input difference is below 1e-3 of the input range."""
    art, ctl = rom
    a = art["arrays"]
    h, _ = rom_header
    exe = _build_driver(h, tmp_path)
    rng = np.random.default_rng(7)
    T, u_op, y_op = a["T"], a["u_op"], a["y_op"]
    draws, lines, cases = 60, [], []
    for k in range(draws):
        x0 = rng.uniform(-2, 2, 4)
        big = k % 3 == 0
        y_ref = y_op + (4.0 if big else 1.0) * rng.uniform(-1, 1, (6, 2))
        v_prev = rng.uniform(-1, 1, 2) * np.array([1.0, 0.8])
        if big:
            v_prev = np.sign(v_prev) * np.array([0.95, 0.75])
        x32, y32 = x0.astype(np.float32), y_ref.astype(np.float32)
        u_prev = (u_op + T @ v_prev).astype(np.float32)
        cases.append((x32.astype(float), y32.astype(float), u_prev.astype(float)))
        lines.append(" ".join("%.9g" % v for v in np.concatenate([x32, y32.ravel(), u_prev])))
    p = subprocess.run([str(exe)], input="\n".join(lines) + "\n", capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stdout + p.stderr
    out = [ln.split() for ln in p.stdout.strip().splitlines()]
    assert len(out) == draws
    u_range = 2.0 * np.asarray(ctl.u_max)           # |u - u_op| <= u_max
    errs, active_box, active_rate, iters, solved = [], 0, 0, [], 0
    for (x0, y_ref, u_prev), row in zip(cases, out):
        err, status, it, held = (int(v) for v in row[:4])
        u_fw = np.array([float(v) for v in row[4:]])
        assert err == 0
        U, info = ctl.solve(x0, y_ref - y_op, u_prev - u_op, eps=1e-9)
        assert info["status"] == "solved"
        u_host = u_op + U[0]
        errs.append(np.max(np.abs(u_fw - u_host) / u_range))
        solved += status == 1 and held == 0
        iters.append(it)
        dv = U - np.vstack([u_prev - u_op, U[:-1]])
        active_box += bool(np.any(np.abs(np.abs(U) - ctl.u_max) < 1e-6))
        active_rate += bool(np.any(np.abs(np.abs(dv) - ctl.du_max) < 1e-6))
    errs = np.array(errs)
    print(f"\n[rom-mpc parity] {draws} draws: max |u_fw - u_host| / (2 u_max) = {errs.max():.3g}, "
          f"median {np.median(errs):.3g}; active box in {active_box}, active rate in {active_rate}; "
          f"solved {solved}; ADMM iterations max {max(iters)}, mean {np.mean(iters):.1f}")
    assert errs.max() < 1e-3
    assert solved >= draws - 2
    assert active_box >= 10 and active_rate >= 10


# ------------------------------------------------------------------- from a dataset, the CLI

def test_train_rom_from_a_dataset_and_the_cli_functions(tmp_path):
    ds = default_model.synthetic_dataset()
    art, ctl = train_rom(ds, method="era", r=6, horizon=10, Wy=1e5, Wu=1e-9, Wdu=1e-9, u_max=5e4, du_max=2e4)
    m = art["meta"]
    assert (m["nx"], m["nu"], m["nu_phys"], m["ny"], m["qp_n"], m["qp_m"]) == (6, 1, 1, 2, 10, 10)
    assert m["units"] == {"u": "Pa", "y": "m", "t": "s"} and m["output_names"] == ["tip_x", "tip_z"]
    assert 1e4 < art["arrays"]["u_op"][0] < 9e4               # the ERA operating point (the mean input)
    assert 0.05 < np.mean(np.diag(art["arrays"]["H"])) < 5    # cost-scaled for float32
    text, _ = render_header(art, "arm.npz")
    assert "#define SL_MODEL_NX 6u" in text
    art2, _ = train_rom(ds, method="dmdc", r=4, horizon=5, Wy=1e5, Wu=1e-9, u_max=5e4, outputs=["tip_z"])
    assert (art2["meta"]["nx"], art2["meta"]["ny"], art2["meta"]["output_names"]) == (4, 1, ["tip_z"])
    with pytest.raises(Exception, match="ERA or DMDc"):
        train_rom(ds, method="opinf")

    ds_path = save_dataset(ds, tmp_path / "ds.npz")
    # a parser of its own, and the train subcommand that already has deepc's shared options
    for shared in (False, True):
        ap = argparse.ArgumentParser()
        if shared:
            ap.add_argument("method", choices=["deepc", "rom-mpc"])
            ap.add_argument("--dataset", required=True, type=Path)
            ap.add_argument("--horizon", type=int, default=45)
            ap.add_argument("--r", type=int, default=None)
            ap.add_argument("--u-max", default=None)
            ap.add_argument("--du-max", default=None)
            ap.add_argument("--outputs", default=None)
            ap.add_argument("--out", required=True, type=Path)
            ap.add_argument("--json", action="store_true")
        add_train_rom_args(ap)
        out = tmp_path / f"rom{int(shared)}.npz"
        argv = (["rom-mpc"] if shared else []) + [
            "--dataset", str(ds_path), "--out", str(out), "--method", "era", "--r", "6", "--horizon", "8",
            "--wy", "1e5", "--wu", "1e-9", "--wdu", "1e-8", "--u-max", "5e4", "--du-max", "2e4", "--json"]
        args = ap.parse_args(argv)
        assert cmd_train_rom(args) == 0
        art3 = load_artifact(out)
        assert art3["meta"]["kind"] == "rom_mpc" and art3["meta"]["horizon"] == 8 and art3["meta"]["nx"] == 6
        validate_artifact(art3)
        assert art3["meta"]["hash"] == render_header(art3, "x.npz")[1]["hash"]


def test_cmd_train_rom_prints_json(tmp_path, capsys):
    ds_path = save_dataset(default_model.synthetic_dataset(), tmp_path / "ds.npz")
    ap = argparse.ArgumentParser()
    add_train_rom_args(ap)
    args = ap.parse_args(["--dataset", str(ds_path), "--out", str(tmp_path / "m.npz"), "--r", "4", "--horizon", "6",
                          "--wy", "1e5", "--wu", "1e-9", "--u-max", "4e4", "--observer-poles", "0.5,0.5,0.6,0.6",
                          "--json"])
    assert cmd_train_rom(args) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "rom_mpc" and (info["nx"], info["horizon"], info["qp_n"], info["qp_m"]) == (4, 6, 6, 0)
    assert info["observer_spectral_radius"] == pytest.approx(0.6, abs=1e-6)
