"""Code generation: the model header is valid C for the host and AVR, carries the artifact's float32
values exactly, has a deterministic content hash, and refuses bad models; train + codegen via the CLI."""

from __future__ import annotations

import copy
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from host.codegen import default as default_model
from host.codegen.header import (CONTRACT_ARRAYS, CodegenError, check_observer, fnv1a32, format_float, model_hash,
                                 parse_header_arrays, parse_header_macros, render_header, write_header)
from host.learn.datasets import save_dataset
from host.learn.errors import NotPersistentlyExcitingError
from host.learn.model import load_artifact, save_artifact
from host.protocol.dbc import REPO_ROOT

SOFTLOOP = [sys.executable, "-m", "host.cli"]
DEFAULT_H = REPO_ROOT / "firmware/src/models/default_deepc.h"


@pytest.fixture(scope="module")
def artifact():
    return default_model.default_artifact()


@pytest.fixture(scope="module")
def header(artifact):
    return render_header(artifact, "model.npz", name="unit")


def _use_all_tu(header_path: Path) -> str:
    """A translation unit that includes the header and uses every symbol (so -Werror sees no unused
    static const) and checks the array sizes against the macros at compile time."""
    return f"""#include "{header_path}"
#define CHECK(name, cond) typedef char name[(cond) ? 1 : -1]
CHECK(c_h, sizeof(sl_model_H) == SL_QP_N * SL_QP_N * sizeof(float));
CHECK(c_fi, sizeof(sl_model_F_ini) == SL_QP_N * SL_MODEL_NZ_INI * sizeof(float));
CHECK(c_fr, sizeof(sl_model_F_ref) == SL_QP_N * SL_MODEL_HORIZON * SL_MODEL_NY * sizeof(float));
#if SL_QP_M > 0
CHECK(c_a, sizeof(sl_model_A_con) == SL_QP_M * SL_QP_N * sizeof(float));
#endif
CHECK(c_u, sizeof(sl_model_u_min) == SL_MODEL_NU * sizeof(float));
CHECK(c_kind, SL_MODEL_KIND == SL_MODEL_KIND_DEEPC);
const void *const sl_refs[] = {{ sl_model_H, sl_model_F_ini, sl_model_F_ref,
#if SL_QP_M > 0
    sl_model_A_con,
#endif
    sl_model_u_min, sl_model_u_max, sl_model_du_max }};
const char sl_units[] = SL_MODEL_U_UNITS SL_MODEL_Y_UNITS SL_MODEL_GENERATOR_VERSION;
const unsigned long sl_hash = SL_MODEL_HASH;
const float sl_dt = SL_MODEL_DT_S;
"""


def _compile(cc_args, header_path, tmp_path):
    src = tmp_path / "use_model.c"
    src.write_text(_use_all_tu(header_path))
    p = subprocess.run(cc_args + [str(src)], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr


# ---------------------------------------------------------------------------------- valid C

@pytest.mark.parametrize("which", ["default", "no_rate_limit"])
def test_header_compiles_as_strict_c99(which, artifact, tmp_path):
    art = artifact if which == "default" else _without_rate_limit(artifact)
    h = tmp_path / "m.h"
    write_header(art, h, "model.npz")
    _compile(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fsyntax-only"], h, tmp_path)
    if shutil.which("avr-gcc"):
        _compile(["avr-gcc", "-mmcu=atmega2560", "-std=c99", "-Wall", "-Werror", "-fsyntax-only"], h, tmp_path)


@pytest.mark.parametrize("which", ["default", "no_rate_limit"])
def test_firmware_deepc_compiles_against_the_header(which, artifact, tmp_path):
    """The firmware's DeePC step and QP solver build against every header codegen writes, with the
    firmware's own warning flags (a model without rate rows once tripped -Wtype-limits)."""
    art = artifact if which == "default" else _without_rate_limit(artifact)
    h = tmp_path / "m.h"
    write_header(art, h, "model.npz")
    src = REPO_ROOT / "firmware" / "src"
    flags = ["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wdouble-promotion", "-Wconversion",
             "-Wno-sign-conversion", "-Werror", "-fsyntax-only", f"-I{src}", f'-DSL_MODEL_HEADER="{h}"']
    for unit in ("predict/deepc.c", "predict/qp.c"):
        p = subprocess.run(flags + [str(src / unit)], capture_output=True, text=True)
        assert p.returncode == 0, (unit, p.stderr)


def test_header_is_rejected_by_the_compiler_when_a_size_is_wrong(header, tmp_path):
    """The compile check above has teeth: H with one value fewer and no size no longer matches SL_QP_N^2."""
    import re

    text, n = re.subn(r"sl_model_H\[SL_QP_N \* SL_QP_N\] = \{\n    /\* \[0\] \*/ [^,]+,", "sl_model_H[] = {", header[0])
    assert n == 1
    h = tmp_path / "bad.h"
    h.write_text(text)
    src = tmp_path / "use_model.c"
    src.write_text(_use_all_tu(h))
    assert subprocess.run(["cc", "-std=c99", "-fsyntax-only", str(src)], capture_output=True).returncode != 0


def _without_rate_limit(artifact):
    art = copy.deepcopy(artifact)
    n = art["meta"]["qp_n"]
    art["arrays"]["A_con"] = np.zeros((0, n))
    art["arrays"]["du_max"] = np.full(art["meta"]["nu"], 1e30)
    art["meta"]["qp_m"] = 0
    art["meta"].pop("hash")
    return art


def test_no_rate_limit_omits_A_con(artifact):
    text, s = render_header(_without_rate_limit(artifact), "m.npz")
    assert "sl_model_A_con" not in text and "#define SL_QP_M 0u" in text
    assert "A_con" not in s["bytes"]
    assert parse_header_arrays(text)["du_max"].tolist() == [np.float32(1e30)]


# ------------------------------------------------------------------------- values and macros

def test_values_round_trip_exactly(artifact, header):
    text, summary = header
    vals = parse_header_arrays(text)
    assert list(vals) == list(CONTRACT_ARRAYS)
    for k in CONTRACT_ARRAYS:
        want = np.asarray(artifact["arrays"][k], dtype=np.float32).ravel()
        np.testing.assert_array_equal(vals[k], want)
        assert vals[k].tobytes() == want.tobytes(), k      # bit for bit (signed zeros too)
    mac = parse_header_macros(text)
    meta = artifact["meta"]
    assert mac["SL_MODEL_NU"] == f"{meta['nu']}u" == "1u" and mac["SL_MODEL_NY"] == "2u"
    assert mac["SL_MODEL_NX"] == "0u" and mac["SL_MODEL_T_INI"] == "4u" and mac["SL_MODEL_HORIZON"] == "10u"
    assert mac["SL_QP_N"] == "10u" and mac["SL_QP_M"] == "10u"
    assert mac["SL_MODEL_HASH"] == summary["hash"] + "u" == meta["hash"] + "u"
    assert mac["SL_MODEL_GENERATOR_VERSION"] == '"0.1.0"' and mac["SL_MODEL_KIND"] == "SL_MODEL_KIND_DEEPC"
    assert mac["SL_MODEL_U_UNITS"] == '"Pa"' and mac["SL_MODEL_Y_UNITS"] == '"m"'
    assert float(mac["SL_MODEL_DT_S"].rstrip("f")) == np.float32(0.05)
    assert summary["bytes"] == {"H": 400, "F_ini": 480, "F_ref": 800, "A_con": 400, "u_min": 4, "u_max": 4,
                                "du_max": 4}
    assert summary["total_bytes"] == 2092
    # the contract's order of the sections
    order = ["SL_MODEL_HEADER_GUARD", "SL_MODEL_GENERATOR_VERSION", "SL_MODEL_KIND_DEEPC 1u", "SL_MODEL_KIND_ROM_MPC 2u",
             "SL_MODEL_HASH", "SL_MODEL_NU", "SL_MODEL_NY", "SL_MODEL_NX", "SL_MODEL_T_INI", "SL_MODEL_HORIZON",
             "SL_MODEL_DT_S", "SL_MODEL_NZ_INI", "SL_QP_N", "SL_QP_M", "SL_MODEL_U_UNITS", "SL_MODEL_Y_UNITS",
             "avr/pgmspace.h", "sl_model_H[", "sl_model_F_ini[", "sl_model_F_ref[", "sl_model_A_con[", "sl_model_u_min[",
             "sl_model_u_max[", "sl_model_du_max["]
    pos = [text.index(s) for s in order]
    assert pos == sorted(pos)
    assert text.startswith("/* Generated by softloop codegen 0.1.0 from model.npz; do not edit.")
    assert text.rstrip().endswith("#endif")


def test_the_contract_arrays_are_deepc_condense_in_its_convention(artifact):
    """H, F_ini, F_ref, A_con are DeePC.condense()'s (1/2 U^T H U + q^T U, z_ini = [u_ini; y_ini]); A_con is
    the rate matrix D (the box rows of condense's A_con are the contract's u_min / u_max)."""
    from host.codegen.deepc_artifact import train_deepc

    art, ctl = train_deepc(default_model.synthetic_dataset(), **default_model.SETTINGS)
    C = ctl.condense()
    a = art["arrays"]
    for k in ("H", "F_ini", "F_ref"):
        np.testing.assert_array_equal(a[k], C[k])
    np.testing.assert_array_equal(a["A_con"], C["A_con"][10:20])
    np.testing.assert_array_equal(a["A_con"], np.eye(10) - np.eye(10, k=-1))
    assert a["u_min"].tolist() == [0.0] and a["u_max"].tolist() == [1e5] and a["du_max"].tolist() == [2e4]
    # the firmware's QP (contract form) gives the host's condensed solution
    rng = np.random.default_rng(3)
    ui, yi = rng.uniform(2e4, 4e4, (4, 1)), rng.uniform(0, 0.05, (4, 2))
    yr = np.tile([0.04, -0.013], 10)
    u_host, _ = ctl.solve_condensed(ui, yi, yr, u_prev=ui[-1])
    q = a["F_ini"] @ np.concatenate([ui.ravel(), yi.ravel()]) + a["F_ref"] @ yr
    import osqp
    import scipy.sparse as sp

    shift = np.zeros(10)
    shift[0] = ui[-1, 0]
    A = sp.csc_matrix(np.vstack([a["A_con"], np.eye(10)]))
    lo = np.concatenate([-np.full(10, a["du_max"][0]) + shift, np.full(10, a["u_min"][0])])
    hi = np.concatenate([np.full(10, a["du_max"][0]) + shift, np.full(10, a["u_max"][0])])
    s = osqp.OSQP()
    s.setup(P=sp.triu(sp.csc_matrix(a["H"]), format="csc"), q=q, A=A, l=lo, u=hi, eps_abs=1e-10, eps_rel=1e-10,
            polishing=True, verbose=False, max_iter=100000)
    res = s.solve(raise_error=False)
    assert res.info.status == "solved"
    np.testing.assert_allclose(res.x, u_host.ravel(), rtol=0, atol=1e-3)   # Pa, of ~3e4


def test_float_format_is_a_c_float_constant_with_9_digits():
    assert format_float(1.0) == "1.0f" and format_float(-2) == "-2.0f" and format_float(0.0) == "0.0f"
    assert format_float(1e30) == "1.00000002e+30f" and format_float(0.1) == "0.100000001f"
    for v in np.random.default_rng(0).standard_normal(200) * 10.0 ** np.arange(-20, 20, 0.2):
        v32 = np.float32(v)
        assert np.float32(float(format_float(v32)[:-1])) == v32


# ------------------------------------------------------------------------------------ hash

def test_fnv1a_known_values():
    assert fnv1a32(b"") == 0x811C9DC5
    assert fnv1a32(b"a") == 0xE40C292C
    assert fnv1a32(b"foobar") == 0xBF9CF968


def test_hash_is_deterministic_and_changes_with_any_value(artifact):
    meta, arrays = artifact["meta"], artifact["arrays"]
    dims = {k: meta[k] for k in ("nu", "ny", "nx", "t_ini", "horizon", "qp_n", "qp_m")}
    h = model_hash(dims, arrays)
    assert h == model_hash(dims, copy.deepcopy(arrays)) == int(meta["hash"], 16)
    assert default_model.default_artifact()["meta"]["hash"] == meta["hash"]
    # hand-computed: dims as uint32 LE, then the arrays as float32 LE in contract order
    raw = np.array([dims[k] for k in ("nu", "ny", "nx", "t_ini", "horizon", "qp_n", "qp_m")], "<u4").tobytes()
    raw += b"".join(np.asarray(arrays[k], "<f4").tobytes() for k in CONTRACT_ARRAYS)
    assert fnv1a32(raw) == h
    for k in CONTRACT_ARRAYS:
        changed = {kk: np.array(v, dtype=float, copy=True, order="C") for kk, v in arrays.items()}
        flat = changed[k].reshape(-1)
        flat[-1] = np.nextafter(np.float32(flat[-1]), np.float32(np.inf))   # one float32 ulp
        assert model_hash(dims, changed) != h, k
    assert model_hash(dict(dims, t_ini=5), arrays) != h


# -------------------------------------------------------------------------------- refusals

def _refused(art, match, tmp_path):
    out = tmp_path / "refused.h"
    with pytest.raises(CodegenError, match=match):
        write_header(art, out, "m.npz")
    assert not out.exists() and not list(tmp_path.glob("refused.h*"))


def _edit(artifact, drop_hash=True, **arrays):
    art = copy.deepcopy(artifact)
    art["arrays"].update(arrays)
    if drop_hash:
        art["meta"].pop("hash", None)
    return art


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_refuses_non_finite(artifact, bad, tmp_path):
    F = np.array(artifact["arrays"]["F_ref"])
    F[3, 7] = bad
    _refused(_edit(artifact, F_ref=F), r"array F_ref has 1 non-finite value\(s\) \(NaN or Inf; first at index \(3, 7\)\)",
             tmp_path)


@pytest.mark.parametrize("key,shape,match", [
    ("H", (10, 9), r"array H has shape \(10, 9\) but the dimensions in meta need \(10 x 10\)"),
    ("F_ini", (10, 11), r"array F_ini has shape \(10, 11\) but .* need \(10 x 12\)"),
    ("F_ref", (20, 10), r"array F_ref has shape \(20, 10\) but .* need \(10 x 20\)"),
    ("A_con", (9, 10), r"array A_con has shape \(9, 10\)"),
    ("u_max", (2,), r"array u_max has shape \(2,\) but .* need \(1\)"),
])
def test_refuses_mis_sized_arrays(artifact, key, shape, match, tmp_path):
    _refused(_edit(artifact, **{key: np.ones(shape)}), match, tmp_path)


def test_refuses_missing_arrays_and_bad_dimensions(artifact, tmp_path):
    art = _edit(artifact)
    del art["arrays"]["F_ini"]
    _refused(art, r"array F_ini is missing \(expected shape \(10, 12\)\)", tmp_path)
    art = _edit(artifact)
    art["meta"]["qp_n"] = 11
    _refused(art, r"dimension 'qp_n' = 11 must equal horizon \* nu = 10 \* 1 = 10", tmp_path)
    art = _edit(artifact)
    art["meta"]["qp_m"] = 9
    _refused(art, r"dimension 'qp_m' = 9 must be 0", tmp_path)
    art = _edit(artifact)
    art["meta"]["ny"] = "2"
    _refused(art, r"dimension 'ny' in the artifact's meta must be a non-negative integer", tmp_path)
    art = _edit(artifact)
    art["meta"]["nx"] = 3
    _refused(art, r"dimension 'nx' must be 0 for a DeePC model", tmp_path)


def test_refuses_a_hessian_that_is_not_symmetric_positive_definite(artifact, tmp_path):
    H = np.array(artifact["arrays"]["H"])
    Hn = H.copy()
    Hn[0, 1] += 0.5
    _refused(_edit(artifact, H=Hn), r"Hessian H is not symmetric: \|H\[0,1\] - H\[1,0\]\| = 5\.000e-01", tmp_path)
    w, V = np.linalg.eigh(H)
    w[0] = -1e-3
    Hi = 0.5 * ((V * w) @ V.T + ((V * w) @ V.T).T)
    _refused(_edit(artifact, H=Hi), r"Hessian H is not positive definite: smallest eigenvalue -0\.001", tmp_path)
    _refused(_edit(artifact, H=np.zeros_like(H)), r"Hessian H is not positive definite", tmp_path)


def test_refuses_an_edited_artifact_whose_hash_no_longer_matches(artifact, tmp_path):
    F = np.array(artifact["arrays"]["F_ref"]) * 1.5
    _refused(_edit(artifact, drop_hash=False, F_ref=F), r"meta hash 0x[0-9A-F]{8} does not match its arrays", tmp_path)


def test_refuses_unknown_kind_and_an_incomplete_rom_mpc(artifact, tmp_path):
    art = _edit(artifact)
    art["meta"]["kind"] = "lti"
    _refused(art, r"unknown model kind 'lti'", tmp_path)
    rom = {"meta": {"format": "softloop-model", "kind": "rom_mpc"},
           "arrays": {"A": np.diag([0.9, 0.5]), "C": np.array([[1.0, 0.0]]), "L": np.array([[0.4], [0.0]])}}
    _refused(rom, r"rom_mpc artifact has no condensed QP", tmp_path)


def test_unstable_observer_is_refused(tmp_path):
    A, C = np.diag([0.9, 0.5]), np.array([[1.0, 0.0]])
    assert check_observer(A, C, np.array([[0.4], [0.0]])) == pytest.approx(0.5)
    with pytest.raises(CodegenError, match=r"unstable observer: the spectral radius of A - L C is 1\.1 >= 1"):
        check_observer(A, C, np.array([[-0.2], [0.0]]))
    with pytest.raises(CodegenError, match=r"unstable observer: .* is 1 >= 1"):
        check_observer(np.diag([0.9, 1.0]), C, np.array([[0.4], [0.0]]))
    with pytest.raises(CodegenError, match=r"A \(2, 2\), C \(1, 2\), L \(1, 2\) do not fit"):
        check_observer(A, C, np.array([[0.4, 0.0]]))
    # the same refusal from a hand-made rom_mpc artifact, before the "not generated yet" one
    rom = {"meta": {"format": "softloop-model", "kind": "rom_mpc"},
           "arrays": {"A": A, "C": C, "L": np.array([[-0.2], [0.0]])}}
    path = save_artifact(rom, tmp_path / "rom.npz")
    _refused(load_artifact(path), r"unstable observer", tmp_path)


# ------------------------------------------------------------------------ the default header

def test_default_header_check_passes_on_the_committed_file():
    p = subprocess.run([sys.executable, "-m", "host.codegen.default", "--out", str(DEFAULT_H), "--check"],
                       capture_output=True, text=True, cwd=REPO_ROOT)
    assert p.returncode == 0, p.stderr
    assert "up to date" in p.stdout


def test_default_header_check_fails_on_a_modified_copy(tmp_path):
    text = DEFAULT_H.read_text()
    vals = parse_header_arrays(text)
    old = format_float(vals["F_ref"][5])
    assert text.count(old) >= 1
    bad = tmp_path / "default_deepc.h"
    bad.write_text(text.replace(old, format_float(np.nextafter(vals["F_ref"][5], np.float32(1))), 1))
    p = subprocess.run([sys.executable, "-m", "host.codegen.default", "--out", str(bad), "--check"],
                       capture_output=True, text=True, cwd=REPO_ROOT)
    assert p.returncode == 1
    assert str(bad) in p.stderr and "differs" in p.stderr and "make models" in p.stderr
    p = subprocess.run([sys.executable, "-m", "host.codegen.default", "--out", str(tmp_path / "none.h"), "--check"],
                       capture_output=True, text=True, cwd=REPO_ROOT)
    assert p.returncode == 1 and "none.h is missing" in p.stderr


def test_default_header_dimensions_and_size():
    mac = parse_header_macros(DEFAULT_H.read_text())
    assert (mac["SL_MODEL_NU"], mac["SL_MODEL_NY"], mac["SL_MODEL_T_INI"], mac["SL_MODEL_HORIZON"],
            mac["SL_QP_N"], mac["SL_QP_M"]) == ("1u", "2u", "4u", "10u", "10u", "10u")
    assert sum(v.size * 4 for v in parse_header_arrays(DEFAULT_H.read_text()).values()) == 2092


# --------------------------------------------------------------------------- CLI, end to end

def _cli(args):
    return subprocess.run(SOFTLOOP + args, capture_output=True, text=True, cwd=REPO_ROOT, timeout=300)


def test_train_then_codegen_through_the_cli(tmp_path):
    ds_path = save_dataset(default_model.synthetic_dataset(), tmp_path / "ds.npz")
    model = tmp_path / "model.npz"
    p = _cli(["train", "deepc", "--dataset", str(ds_path), "--t-ini", "4", "--horizon", "10", "--lambda-y", "1e11",
              "--lambda-g", "1e11", "--q", "1e13", "--r-weight", "0.1", "--u-min", "0", "--u-max", "1e5",
              "--du-max", "2e4", "--outputs", "tip_x,tip_z", "--out", str(model), "--json"])
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert (info["nu"], info["ny"], info["t_ini"], info["horizon"], info["qp_n"], info["qp_m"]) == (1, 2, 4, 10, 10, 10)
    assert info["settings"]["r"] is None               # 42 rows < 200: no reduction by default
    assert info["units"] == {"u": "Pa", "y": "m", "t": "s"}
    art = load_artifact(model)
    assert art["meta"]["hash"] == info["hash"] == default_model.default_artifact()["meta"]["hash"]
    assert set(CONTRACT_ARRAYS) <= set(art["arrays"])
    header = tmp_path / "inc" / "my_model.h"
    p = _cli(["codegen", str(model), "--out", str(header), "--json"])
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["hash"] == info["hash"] and s["total_bytes"] == 2092 and s["name"] == "my_model"
    text = header.read_text()
    assert "from model.npz; do not edit." in text and " * model: my_model" in text
    vals = parse_header_arrays(text)
    for k in CONTRACT_ARRAYS:
        np.testing.assert_array_equal(vals[k], np.asarray(art["arrays"][k], np.float32).ravel())
    p = _cli(["codegen", str(model), "--out", str(header)])
    assert p.returncode == 0 and info["hash"] in p.stdout and "total: 2092 bytes" in p.stdout
    # one output only, and only one output name
    p = _cli(["train", "deepc", "--dataset", str(ds_path), "--t-ini", "4", "--horizon", "10", "--outputs", "tip_z",
              "--out", str(tmp_path / "one.npz"), "--json"])
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["ny"] == 1 and json.loads(p.stdout)["outputs"] == ["tip_z"]


def test_train_errors_name_the_numbers(tmp_path):
    ds = default_model.synthetic_dataset(T=100)
    ds_path = save_dataset(ds, tmp_path / "ds.npz")
    # the paper's defaults (T_ini 30, N 45) need more than 100 samples (26 Hankel columns for 75 rows)
    p = _cli(["train", "deepc", "--dataset", str(ds_path), "--out", str(tmp_path / "m.npz")])
    assert p.returncode == 1 and "Traceback" not in p.stderr
    assert "too little data for persistency of excitation of order 75" in p.stderr
    assert "would have 26 columns but needs at least 75" in p.stderr and "trial lengths [100]" in p.stderr
    assert not (tmp_path / "m.npz").exists()
    p = _cli(["train", "deepc", "--dataset", str(ds_path), "--t-ini", "4", "--horizon", "10", "--r", "100",
              "--out", str(tmp_path / "m.npz")])
    assert p.returncode == 1 and "SVD reduction r=100 is out of range: the data matrix is 42 x 87" in p.stderr
    p = _cli(["train", "deepc", "--dataset", str(ds_path), "--t-ini", "4", "--horizon", "10", "--outputs", "tip_y",
              "--out", str(tmp_path / "m.npz")])
    assert p.returncode == 1 and "unknown output 'tip_y'" in p.stderr and "tip_x" in p.stderr
    ds.trials[0].u[:] = 5e4
    save_dataset(ds, tmp_path / "const.npz")
    from host.codegen.deepc_artifact import train_deepc

    with pytest.raises(NotPersistentlyExcitingError, match="input channel"):
        train_deepc(ds, T_ini=4, N=10)


def test_codegen_cli_refusal_is_a_message_not_a_traceback(artifact, tmp_path):
    art = _edit(artifact, H=np.zeros((10, 10)))
    save_artifact(art, tmp_path / "bad.npz")
    out = tmp_path / "bad.h"
    p = _cli(["codegen", str(tmp_path / "bad.npz"), "--out", str(out)])
    assert p.returncode == 1 and "Hessian H is not positive definite" in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()


@pytest.mark.parametrize("args", [["train"], ["codegen"]])
def test_help(args):
    p = _cli(args + ["--help"])
    assert p.returncode == 0 and "usage: softloop" in p.stdout


# ------------------------------------------------------------------------ offset-free DeePC

@pytest.fixture(scope="module")
def inc_artifact():
    from host.codegen.deepc_artifact import train_deepc

    art, _ = train_deepc(default_model.synthetic_dataset(), **default_model.SETTINGS, incremental=True)
    return art


def test_offset_free_header_has_its_flag_f_prev_and_its_own_hash(inc_artifact, artifact, tmp_path):
    from host.target.flash import read_header
    from host.codegen.header import INC_CONTRACT_ARRAYS

    meta, a = inc_artifact["meta"], inc_artifact["arrays"]
    assert meta["incremental"] == 1 and meta["settings"]["incremental"] is True
    assert a["F_prev"].shape == (meta["qp_n"], meta["nu"])
    h = tmp_path / "inc.h"
    summary = write_header(inc_artifact, h, "inc.npz")
    text = h.read_text()
    mac = parse_header_macros(text)
    assert mac["SL_MODEL_DEEPC_INCREMENTAL"] == "1u"
    assert summary["hash"] == meta["hash"] != artifact["meta"]["hash"]
    vals = parse_header_arrays(text)
    for k in INC_CONTRACT_ARRAYS:
        np.testing.assert_array_equal(vals[k], np.asarray(a[k], np.float32).ravel())
    hdr = read_header(h)
    assert hdr.dims["incremental"] == 1 and hdr.hash_hex == meta["hash"]
    # the same arrays hashed as the paper's DeePC give another hash: the flag is in the hash
    dims = {k: meta[k] for k in ("nu", "ny", "nx", "t_ini", "horizon", "qp_n", "qp_m")}
    assert f"0x{model_hash(dims, a):08X}" != meta["hash"]
    _compile(["cc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fsyntax-only"], h, tmp_path)


def test_offset_free_firmware_compiles_against_its_header(inc_artifact, tmp_path):
    h = tmp_path / "inc.h"
    write_header(inc_artifact, h, "inc.npz")
    src = REPO_ROOT / "firmware" / "src"
    flags = ["cc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wshadow", "-Wdouble-promotion", "-Wconversion",
             "-Wno-sign-conversion", "-Werror", "-fsyntax-only", f"-I{src}", f'-DSL_MODEL_HEADER="{h}"']
    for unit in ("predict/deepc.c", "predict/qp.c", "predict/predictor.c"):
        p = subprocess.run(flags + [str(src / unit)], capture_output=True, text=True)
        assert p.returncode == 0, (unit, p.stderr)


def test_offset_free_refusals(inc_artifact, artifact, tmp_path):
    from host.target.flash import FlashError, read_header

    bad = copy.deepcopy(inc_artifact)
    del bad["arrays"]["F_prev"]
    with pytest.raises(CodegenError, match="F_prev is missing"):
        render_header(bad, "m.npz")
    bad = copy.deepcopy(inc_artifact)
    bad["arrays"]["F_prev"] = bad["arrays"]["F_prev"][:, :0]
    with pytest.raises(CodegenError, match="F_prev has shape"):
        render_header(bad, "m.npz")
    stray = copy.deepcopy(artifact)
    stray["arrays"]["F_prev"] = inc_artifact["arrays"]["F_prev"]
    with pytest.raises(CodegenError, match="does not say 'incremental'"):
        render_header(stray, "m.npz")
    bad = copy.deepcopy(inc_artifact)
    bad["meta"]["incremental"] = 2
    with pytest.raises(CodegenError, match="must be 0 or 1"):
        render_header(bad, "m.npz")
    # the header read back: the flag and F_prev belong together
    h = tmp_path / "inc.h"
    write_header(inc_artifact, h, "inc.npz")
    text = h.read_text()
    no_flag = tmp_path / "no_flag.h"
    no_flag.write_text("\n".join(l for l in text.splitlines() if "SL_MODEL_DEEPC_INCREMENTAL" not in l) + "\n")
    with pytest.raises(FlashError, match="F_prev is present but SL_MODEL_DEEPC_INCREMENTAL"):
        read_header(no_flag)
    import re

    no_fprev = tmp_path / "no_fprev.h"
    no_fprev.write_text(re.sub(r"static SL_MODEL_CONST float sl_model_F_prev\[.*?\};[^\n]*\n", "", text, flags=re.S))
    with pytest.raises(FlashError, match="no array sl_model_F_prev"):
        read_header(no_fprev)


def test_train_offset_free_through_the_cli(tmp_path, inc_artifact):
    ds_path = save_dataset(default_model.synthetic_dataset(), tmp_path / "ds.npz")
    s = default_model.SETTINGS
    args = ["train", "deepc", "--dataset", str(ds_path), "--t-ini", str(s["T_ini"]), "--horizon", str(s["N"]),
            "--r", "0", "--lambda-y", repr(s["lambda_y"]), "--lambda-g", repr(s["lambda_g"]), "--q", repr(s["Q"]),
            "--r-weight", repr(s["R"]), "--u-min", repr(s["u_min"]), "--u-max", repr(s["u_max"]),
            "--du-max", repr(s["du_max"]), "--offset-free", "--out", str(tmp_path / "inc.npz")]
    p = _cli(args + ["--json"])
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["hash"] == inc_artifact["meta"]["hash"] and info["settings"]["incremental"] is True
    p = _cli(args)
    assert p.returncode == 0 and "offset-free DeePC" in p.stdout
    p = _cli(["train", "rom-mpc", "--dataset", str(ds_path), "--offset-free", "--out", str(tmp_path / "r.npz")])
    assert p.returncode != 0 and "--offset-free is an option of train deepc" in p.stderr
