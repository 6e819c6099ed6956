"""softloop flash: build a firmware image with a model header, and program a board with it.

Targets:

``emu``
    fw_emu (the firmware built for the host) with the header, in ``build/emu-<hash>/`` (the
    hash is the header's SL_MODEL_HASH, 8 lower-case hex digits). ``build/host`` (the image
    without a model, ``make firmware``) is never touched; point ``SOFTLOOP_FW_EMU`` at the new
    binary to use it.
``atmega2560`` / ``stm32f405``
    The board image in ``build/<target>-<hash>/`` (cross toolchains in firmware/cmake/), its size
    report, then: with a board attached, avrdude (AVR, wiring bootloader on /dev/ttyACM* or
    /dev/ttyUSB*) or openocd (ST-Link, USB 0483:3748 / 0483:374b in ``lsusb``); without one the
    command it would run, and "no board attached". The ATmega2560 image refuses every predictive
    model, for the measured reason in firmware/src/models/avr_refusal.h (its pressure tick leaves
    too few cycles per model period for any predictive step; a DeePC model does not fit its RAM
    either): that build fails by design (firmware/cmake/targets.cmake, models/model_check.h,
    predict/rom_mpc.c and predict/deepc.c stop it), and the error says why, with the numbers.

Before anything is configured the header is checked (:func:`read_header`): every macro the
firmware needs must parse, the arrays' declared sizes and element counts must match the
dimension macros, and SL_MODEL_HASH must be the FNV-1a hash of its dims and arrays (the header
contract, host/codegen/header.py; a ROM-MPC header also needs SL_MODEL_NU_PHYS and SL_MODEL_RD).
The firmware build runs the same check
(``python -m host.target.flash check HEADER``, from firmware/CMakeLists.txt), and
firmware/src/models/model_check.h checks the macros and sizes again at compile time.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import os
import re
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from host.codegen.header import (KIND_CODES, ROM_CONTRACT_ARRAYS, ROM_DIM_KEYS, contract_arrays, dim_keys,
                                 model_hash)
from host.errors import SoftLoopError

__all__ = ["TARGETS", "AVR_DEEPC_MSG", "AVR_REFUSAL", "avr_refusal_message", "FlashError", "ModelHeader", "read_header", "default_build_dir",
           "build_lock", "find_avr_port", "find_stlink", "program_command", "flash", "main"]

REPO_ROOT = Path(__file__).resolve().parents[2]
FIRMWARE_DIR = REPO_ROOT / "firmware"
TARGETS = ("emu", "atmega2560", "stm32f405")
#: the image-less default build dirs, never reused for a model image
DEFAULT_BUILD_DIRS = ("host", "atmega2560", "stm32f405")
KIND_NAMES = {v: k for k, v in KIND_CODES.items()}
AVR_DEEPC_MSG = "DeePC models do not fit the ATmega2560 (model arrays in PROGMEM, N x N Hessian in RAM)"
#: the measured reason the ATmega2560 image refuses every predictive model (SL_AVR_REFUSAL of
#: firmware/src/models/avr_refusal.h, the text the build's own refusal prints)
AVR_REFUSAL_HEADER = FIRMWARE_DIR / "src" / "models" / "avr_refusal.h"


def _avr_refusal() -> str:
    m = re.search(r'^#define SL_AVR_REFUSAL "(.*)"$', AVR_REFUSAL_HEADER.read_text(encoding="ascii"), re.M)
    if not m:
        raise RuntimeError(f"{AVR_REFUSAL_HEADER} defines no SL_AVR_REFUSAL")
    return m.group(1)


AVR_REFUSAL = _avr_refusal()


def avr_refusal_message(hdr: "ModelHeader") -> str:
    """Why the ATmega2560 image refuses this model: every predictive model (AVR_REFUSAL, measured),
    a DeePC one also because its arrays do not fit (AVR_DEEPC_MSG)."""
    where = f"header {hdr.path}, hash {hdr.hash_hex}, SL_QP_N {hdr.dims['qp_n']}"
    if hdr.kind == KIND_CODES["deepc"]:
        return f"{AVR_DEEPC_MSG}, and {AVR_REFUSAL} ({where})"
    return f"{AVR_REFUSAL[0].upper()}{AVR_REFUSAL[1:]} ({where})"
#: ST-Link V2 and V2-1 USB ids
STLINK_USB_IDS = ("0483:3748", "0483:374b")
_TOOLCHAINS = {"atmega2560": "toolchain-avr.cmake", "stm32f405": "toolchain-stm32f405.cmake"}


class FlashError(SoftLoopError):
    """A model header that does not parse or does not match itself, a failed build, or a failed
    programming run."""


# ------------------------------------------------------------------------------ the header

_DEFINE_RE = re.compile(r"^[ \t]*#[ \t]*define[ \t]+(\w+)(?:[ \t]+(.*?))?[ \t]*$", re.M)
_ARRAY_RE = re.compile(r"static\s+SL_MODEL_CONST\s+float\s+sl_model_(\w+)\s*\[([^\]]*)\]\s*=\s*\{(.*?)\}\s*;", re.S)
_INT_EXPR_RE = re.compile(r"[0-9xXa-fA-F\s+*/()-]+")
#: the macros every model header defines (the contract), as (name, dims key)
_DIM_MACROS = (("SL_MODEL_NU", "nu"), ("SL_MODEL_NY", "ny"), ("SL_MODEL_NX", "nx"),
               ("SL_MODEL_T_INI", "t_ini"), ("SL_MODEL_HORIZON", "horizon"),
               ("SL_QP_N", "qp_n"), ("SL_QP_M", "qp_m"))


@dataclass
class ModelHeader:
    """What a model header says about itself (its macros and arrays)."""

    path: Path
    kind: int
    hash: int
    dims: dict  # DIM_KEYS and nz_ini -> int
    arrays: dict = field(default_factory=dict)  # name (H, F_ini, ...) -> float32 array (the model's, not qp_*)
    dt_s: float | None = None  # SL_MODEL_DT_S, the model's sample time (None when absent)
    factors: dict | None = None  # the QP's setup products (L, G, LH, habs, rho, sigma); None: none in it

    @property
    def kind_name(self) -> str:
        return KIND_NAMES.get(self.kind, f"kind {self.kind}")

    @property
    def hash_hex(self) -> str:
        return f"0x{self.hash:08X}"

    def summary(self) -> dict:
        return {"header": str(self.path), "kind": self.kind_name, "hash": self.hash_hex, "dims": dict(self.dims)}


def _strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def _macros(text: str) -> dict:
    out = {}
    for name, value in _DEFINE_RE.findall(_strip_comments(text)):
        out.setdefault(name, (value or "").strip())
    return out


def _int_value(macros: dict, name: str, depth: int = 0):
    """The integer a macro expands to (literals with u/l suffixes, other macros, + - * / and
    parentheses), or None when it is not defined or not such an expression."""
    if name not in macros or depth > 8:
        return None
    expr = macros[name]
    for ident in set(re.findall(r"\b[A-Za-z_]\w*\b", expr)):
        if re.fullmatch(r"[uUlL]+", ident):
            continue
        v = _int_value(macros, ident, depth + 1)
        if v is None:
            return None
        expr = re.sub(rf"\b{ident}\b", str(v), expr)
    expr = re.sub(r"\b(0[xX][0-9a-fA-F]+|\d+)[uUlL]*\b", r"\1", expr)
    if not expr.strip() or not _INT_EXPR_RE.fullmatch(expr):
        return None
    try:
        v = eval(expr.replace("/", "//"), {"__builtins__": {}}, {})  # noqa: S307 - digits and + - * / ( ) only
    except Exception:  # noqa: BLE001 - not an integer expression
        return None
    return int(v) if isinstance(v, int) else None


def _float_value(macros: dict, name: str):
    """A macro that is one floating constant (``0.125f``), as float; None otherwise."""
    try:
        return float(macros[name].rstrip("fF"))
    except (KeyError, ValueError):
        return None


def _array_floats(body: str) -> np.ndarray:
    vals = [v.strip() for v in _strip_comments(body).split(",") if v.strip()]
    return np.array([float(v.rstrip("fF")) for v in vals], dtype=np.float32)


def read_header(path: str | os.PathLike) -> ModelHeader:
    """Parse and check a model header.

    Raises
    ------
    FlashError
        A macro the firmware needs is missing or not an integer (naming it); an array's declared
        size or element count differs from what its dimension macros give, or the dimension
        macros disagree with each other (naming the array, both numbers and the macros); or a
        DeePC header's SL_MODEL_HASH differs from the hash of its dims and arrays (both hashes).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise FlashError(f"cannot read model header {path}: {e.strerror}") from None
    except UnicodeDecodeError as e:
        raise FlashError(f"model header {path} is not a text file ({e.reason} at byte {e.start}): write it with "
                         "`softloop codegen MODEL --out HEADER`") from None
    macros = _macros(text)
    need = ["SL_MODEL_HASH", "SL_MODEL_KIND", *(m for m, _ in _DIM_MACROS), "SL_MODEL_NZ_INI"]
    if _int_value(macros, "SL_MODEL_KIND") == KIND_CODES["rom_mpc"]:
        need.append("SL_MODEL_NU_PHYS")
    missing = [n for n in need if n not in macros]
    bad = [n for n in need if n in macros and _int_value(macros, n) is None]
    if missing or bad:
        parts = []
        if missing:
            parts.append("no " + ", ".join(missing))
        if bad:
            parts.append("not an integer: " + ", ".join(f"{n} ({macros[n]!r})" for n in bad))
        raise FlashError(f"model header {path} does not parse ({'; '.join(parts)}): "
                         "write it with `softloop codegen`")
    dims = {key: _int_value(macros, m) for m, key in _DIM_MACROS}
    dims["nz_ini"] = _int_value(macros, "SL_MODEL_NZ_INI")
    if "SL_MODEL_NU_PHYS" in need:
        dims["nu_phys"] = _int_value(macros, "SL_MODEL_NU_PHYS")
    if "SL_MODEL_DEEPC_INCREMENTAL" in macros:  # offset-free DeePC: T_ini + 1 past samples
        dims["incremental"] = _int_value(macros, "SL_MODEL_DEEPC_INCREMENTAL")
    kind = _int_value(macros, "SL_MODEL_KIND")
    h = _int_value(macros, "SL_MODEL_HASH")
    hdr = ModelHeader(path=path, kind=kind, hash=h, dims=dims, dt_s=_float_value(macros, "SL_MODEL_DT_S"))

    problems = []
    if kind not in KIND_NAMES:
        problems.append(f"SL_MODEL_KIND = {kind} is neither DEEPC (1) nor ROM_MPC (2)")
    if not 0 <= h <= 0xFFFFFFFF:
        problems.append(f"SL_MODEL_HASH = {macros['SL_MODEL_HASH']} is not a 32-bit value")
    for key, lo in (("nu", 1), ("ny", 1), ("nx", 0)):
        if not lo <= dims[key] <= 255:
            problems.append(f"SL_MODEL_{key.upper()} = {dims[key]} is outside {lo}..255 (MODEL_INFO's 8-bit field)")
    arrays = {}
    for name, size_expr, body in _ARRAY_RE.findall(text):
        arrays[name] = (size_expr.strip(), _array_floats(body))
    if kind == KIND_CODES["deepc"]:
        d = dims
        if d["nx"] != 0:
            problems.append(f"SL_MODEL_NX = {d['nx']}, but a DeePC model has no state (0)")
        if d["qp_n"] != d["horizon"] * d["nu"]:
            problems.append(f"SL_QP_N = {d['qp_n']} but SL_MODEL_HORIZON * SL_MODEL_NU = "
                            f"{d['horizon']} * {d['nu']} = {d['horizon'] * d['nu']}")
        if d["qp_m"] not in (0, d["horizon"] * d["nu"]):
            problems.append(f"SL_QP_M = {d['qp_m']} is neither 0 nor SL_MODEL_HORIZON * SL_MODEL_NU = "
                            f"{d['horizon'] * d['nu']}")
        if d["nz_ini"] != d["t_ini"] * (d["nu"] + d["ny"]):
            problems.append(f"SL_MODEL_NZ_INI = {d['nz_ini']} but SL_MODEL_T_INI * (SL_MODEL_NU + SL_MODEL_NY) = "
                            f"{d['t_ini'] * (d['nu'] + d['ny'])}")
        want = {"H": (d["qp_n"] * d["qp_n"], "SL_QP_N * SL_QP_N"),
                "F_ini": (d["qp_n"] * d["nz_ini"], "SL_QP_N * SL_MODEL_NZ_INI"),
                "F_ref": (d["qp_n"] * d["horizon"] * d["ny"], "SL_QP_N * SL_MODEL_HORIZON * SL_MODEL_NY"),
                "F_prev": (d["qp_n"] * d["nu"], "SL_QP_N * SL_MODEL_NU"),
                "A_con": (d["qp_m"] * d["qp_n"], "SL_QP_M * SL_QP_N"),
                "u_min": (d["nu"], "SL_MODEL_NU"), "u_max": (d["nu"], "SL_MODEL_NU"),
                "du_max": (d["nu"], "SL_MODEL_NU")}
        inc = "incremental" in d
        if inc and d["incremental"] != 1:
            problems.append(f"SL_MODEL_DEEPC_INCREMENTAL = {d['incremental']}: it is 1 when defined")
        if not inc and "F_prev" in arrays:
            problems.append("sl_model_F_prev is present but SL_MODEL_DEEPC_INCREMENTAL is not defined")
        hk = "deepc_inc" if inc else "deepc"
        problems += _check_arrays(macros, arrays, contract_arrays(hk), want, d["qp_m"])
        hdr.arrays = {k: v for k, (_, v) in arrays.items() if not k.startswith("qp_")}
        if not problems:
            problems += _check_hash(h, model_hash({k: d[k] for k in dim_keys(hk)}, hdr.arrays, hk))
    if kind == KIND_CODES["rom_mpc"]:
        problems += _check_rom(text, macros, dims, arrays, h, hdr)
    if kind in KIND_NAMES and not problems:
        problems += _check_factors(macros, arrays, dims, hdr)
    if problems:
        raise FlashError(f"model header {path} does not match its dimension macros and hash "
                         f"(NU {dims['nu']}, NY {dims['ny']}, NX {dims['nx']}, T_ini {dims['t_ini']}, "
                         f"N {dims['horizon']}, SL_QP_N {dims['qp_n']}, SL_QP_M {dims['qp_m']}): "
                         + "; ".join(problems))
    return hdr


def _check_rom(text: str, macros: dict, d: dict, arrays: dict, h: int, hdr: ModelHeader) -> list[str]:
    """The ROM-MPC part of :func:`read_header`: problems (empty: the header is consistent)."""
    problems = []
    m = d["nu_phys"]
    if d["nx"] < 1:
        problems.append(f"SL_MODEL_NX = {d['nx']}, but a ROM-MPC model has a state (>= 1)")
    if d["t_ini"] != 0 or d["nz_ini"] != 0:
        problems.append(f"SL_MODEL_T_INI = {d['t_ini']} and SL_MODEL_NZ_INI = {d['nz_ini']}, but a ROM-MPC model has "
                        "no past window (0)")
    if not d["nu"] <= m <= 255:
        problems.append(f"SL_MODEL_NU_PHYS = {m} is outside SL_MODEL_NU..255 = {d['nu']}..255")
    if d["qp_n"] != d["horizon"] * d["nu"]:
        problems.append(f"SL_QP_N = {d['qp_n']} but SL_MODEL_HORIZON * SL_MODEL_NU = "
                        f"{d['horizon']} * {d['nu']} = {d['horizon'] * d['nu']}")
    if d["qp_m"] not in (0, d["horizon"] * d["nu"]):
        problems.append(f"SL_QP_M = {d['qp_m']} is neither 0 nor SL_MODEL_HORIZON * SL_MODEL_NU = "
                        f"{d['horizon'] * d['nu']}")
    if not re.search(r"^[ \t]*#[ \t]*define[ \t]+SL_MODEL_RD\(", _strip_comments(text), re.M):
        problems.append("no SL_MODEL_RD (the model-array accessor rom_mpc.c reads through)")
    n, p, nu, qn, qm, nh = d["nx"], d["ny"], d["nu"], d["qp_n"], d["qp_m"], d["horizon"]
    want = {"A": (n * n, "SL_MODEL_NX * SL_MODEL_NX"), "B": (n * m, "SL_MODEL_NX * SL_MODEL_NU_PHYS"),
            "C": (p * n, "SL_MODEL_NY * SL_MODEL_NX"), "D": (p * m, "SL_MODEL_NY * SL_MODEL_NU_PHYS"),
            "L": (n * p, "SL_MODEL_NX * SL_MODEL_NY"), "T": (m * nu, "SL_MODEL_NU_PHYS * SL_MODEL_NU"),
            "u_op": (m, "SL_MODEL_NU_PHYS"), "y_op": (p, "SL_MODEL_NY"), "H": (qn * qn, "SL_QP_N * SL_QP_N"),
            "F_x": (qn * n, "SL_QP_N * SL_MODEL_NX"),
            "F_ref": (qn * nh * p, "SL_QP_N * SL_MODEL_HORIZON * SL_MODEL_NY"),
            "F_p": (qn * nu, "SL_QP_N * SL_MODEL_NU"), "A_con": (qm * qn, "SL_QP_M * SL_QP_N"),
            "v_min": (nu, "SL_MODEL_NU"), "v_max": (nu, "SL_MODEL_NU"), "dv_max": (nu, "SL_MODEL_NU")}
    problems += _check_arrays(macros, arrays, ROM_CONTRACT_ARRAYS, want, qm)
    hdr.arrays = {k: v for k, (_, v) in arrays.items() if not k.startswith("qp_")}
    if not problems:
        problems += _check_hash(h, model_hash({k: d[k] for k in ROM_DIM_KEYS}, hdr.arrays, "rom_mpc"))
    return problems


def _check_factors(macros: dict, arrays: dict, d: dict, hdr: ModelHeader) -> list[str]:
    """The QP's setup products of a header (SL_MODEL_QP_FACTORS, host/codegen/header.py): rho and
    sigma positive floats, qp_L (and with SL_MODEL_QP_HAS_G 1 qp_G, qp_LH, qp_habs) declared and filled
    with n(n+1)/2, n n, n(n+1)/2, n values, SL_MODEL_QP_FACTORS_HASH their hash, and the values those of
    this header's H and A_con: host.codegen.qp_factors.factors recomputed in float64 from them, equal
    to within 1e-6 relative (per entry, plus 1e-6 of the array's largest entry: the float32 rounding
    of float64 results that may differ in their last bits between machines). Sets hdr.factors
    (name -> float32 array, plus rho and sigma) when the header has them. Problems (empty: consistent)."""
    qp = {k[3:]: v for k, v in arrays.items() if k.startswith("qp_")}
    if "SL_MODEL_QP_FACTORS" not in macros:
        return [f"sl_model_qp_{k} is present but SL_MODEL_QP_FACTORS is not defined" for k in qp]
    from host.codegen.header import qp_factor_functions, factors_hash

    _, factors = qp_factor_functions()
    problems = []
    if _int_value(macros, "SL_MODEL_QP_FACTORS") != 1:
        problems.append(f"SL_MODEL_QP_FACTORS = {macros['SL_MODEL_QP_FACTORS']!r}: it is 1 when defined")
    rho, sigma = _float_value(macros, "SL_MODEL_QP_RHO"), _float_value(macros, "SL_MODEL_QP_SIGMA")
    for name, v in (("SL_MODEL_QP_RHO", rho), ("SL_MODEL_QP_SIGMA", sigma)):
        if v is None or not (np.isfinite(v) and v > 0):
            problems.append(f"{name} is {macros.get(name)!r}: the header's factors need a positive float")
    has_g = _int_value(macros, "SL_MODEL_QP_HAS_G")
    if has_g not in (0, 1):
        problems.append(f"SL_MODEL_QP_HAS_G is {macros.get('SL_MODEL_QP_HAS_G')!r}: 0 or 1")
    fh = _int_value(macros, "SL_MODEL_QP_FACTORS_HASH")
    if fh is None:
        problems.append("no SL_MODEL_QP_FACTORS_HASH (or not an integer)")
    if problems:
        return problems
    n = d["qp_n"]
    ntri = n * (n + 1) // 2
    want = {"L": (ntri, "SL_QP_N (SL_QP_N + 1) / 2"), "G": (n * n, "SL_QP_N * SL_QP_N"),
            "LH": (ntri, "SL_QP_N (SL_QP_N + 1) / 2"), "habs": (n, "SL_QP_N")}
    names = ("L", "G", "LH", "habs") if has_g else ("L",)
    for k in ("G", "LH", "habs"):
        if not has_g and k in qp:
            problems.append(f"sl_model_qp_{k} is present but SL_MODEL_QP_HAS_G = 0")
    problems += _check_arrays(macros, {f"qp_{k}": v for k, v in qp.items()}, [f"qp_{k}" for k in names],
                              {f"qp_{k}": want[k] for k in names}, 1)
    if problems:
        return problems
    got = {k: qp[k][1] for k in names}
    prod = {"rho": np.float32(rho), "sigma": np.float32(sigma), **{k: got.get(k) for k in ("L", "G", "LH", "habs")}}
    if factors_hash(prod) != fh:
        return [f"SL_MODEL_QP_FACTORS_HASH = 0x{fh:08X}, but rho, sigma and the qp_ arrays hash to "
                f"0x{factors_hash(prod):08X} (edited after codegen?)"]
    H = hdr.arrays["H"].astype(np.float64).reshape(n, n)
    m = d["qp_m"]
    A = hdr.arrays["A_con"].astype(np.float64).reshape(m, n) if m > 0 else np.zeros((0, n))
    try:
        ref = factors(H, A, float(np.float32(rho)), float(np.float32(sigma)))
    except ValueError as e:
        return [f"the setup products of this header's H and A_con cannot be recomputed to check sl_model_qp_*: {e}"]
    for k in names:
        r = ref.get(k) if isinstance(ref, dict) else None
        if r is None:
            problems.append(f"sl_model_qp_{k} is present, but host.codegen.qp_factors gives none for this H")
            continue
        r = np.asarray(r, dtype=np.float64).ravel()
        g = got[k].astype(np.float64)
        bad = np.abs(g - r) > 1e-6 * np.abs(r) + 1e-6 * float(np.max(np.abs(r)))
        if bad.any():
            i = int(np.argmax(bad))
            problems.append(f"sl_model_qp_{k}[{i}] = {g[i]:.9g}, but the setup product of this header's H, A_con, "
                            f"rho {rho:.9g} and sigma {sigma:.9g} is {r[i]:.9g} ({int(bad.sum())} entries differ: "
                            "stale factors; regenerate the header with softloop codegen)")
    if not problems:
        hdr.factors = {**got, "rho": float(np.float32(rho)), "sigma": float(np.float32(sigma))}
    return problems


def _check_arrays(macros: dict, arrays: dict, names, want: dict, qp_m: int) -> list[str]:
    """Each contract array present (A_con only when SL_QP_M > 0), declared and filled with the
    element count its dimension macros give (want: name -> (count, the macro expression)), finite."""
    problems = []
    for name in names:
        n_want, expr = want[name]
        if name == "A_con" and qp_m == 0:
            if name in arrays:
                problems.append("sl_model_A_con is present but SL_QP_M = 0 (it is omitted then)")
            continue
        if name not in arrays:
            problems.append(f"no array sl_model_{name} ({expr} = {n_want} values)")
            continue
        size_expr, vals = arrays[name]
        declared = _int_value({**macros, "__size": size_expr}, "__size")
        if declared is None:
            problems.append(f"sl_model_{name}[{size_expr}]: the size is not an integer expression")
        elif declared != n_want:
            problems.append(f"sl_model_{name} is declared [{size_expr}] = {declared}, but {expr} = {n_want}")
        if vals.size != n_want:
            problems.append(f"sl_model_{name} has {vals.size} values, but {expr} = {n_want}")
        if not np.all(np.isfinite(vals)):
            problems.append(f"sl_model_{name} has non-finite values")
    return problems


def _check_hash(h: int, got: int) -> list[str]:
    if got != h:
        return [f"SL_MODEL_HASH = 0x{h:08X}, but its dims and arrays hash to 0x{got:08X} (edited after codegen?)"]
    return []


# ------------------------------------------------------------------------------ building

def default_build_dir(target: str, hdr: ModelHeader) -> Path:
    return REPO_ROOT / "build" / f"{target}-{hdr.hash:08x}"


def _check_build_dir(build_dir: Path) -> None:
    for name in DEFAULT_BUILD_DIRS:
        if build_dir.resolve() == (REPO_ROOT / "build" / name).resolve():
            raise FlashError(f"--build-dir {build_dir} is build/{name}, the image without a model: a model image "
                             "gets its own build dir (default build/<target>-<hash>)")


def _run(cmd: list, what: str) -> str:
    """Run a build step; its output (stdout and stderr together) as text. FlashError on failure."""
    try:
        p = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO_ROOT)
    except FileNotFoundError:
        raise FlashError(f"{what}: {cmd[0]} not found") from None
    if p.returncode != 0:
        raise _BuildFailed(what, cmd, p.stdout)
    return p.stdout


class _BuildFailed(FlashError):
    def __init__(self, what: str, cmd: list, output: str):
        self.output = output
        lines = [ln for ln in output.splitlines() if ln.strip()]
        errs = [ln.strip() for ln in lines if re.search(r"error|Error|does not match|does not parse", ln)]
        detail = "\n  ".join((errs or lines)[-12:])
        super().__init__(f"{what} failed ({shlex.join(str(c) for c in cmd)}):\n  {detail}")


def _configure(target: str, hdr: ModelHeader, build_dir: Path) -> None:
    cmd = ["cmake", "-S", str(FIRMWARE_DIR), "-B", str(build_dir),
           f"-DSL_PYTHON={sys.executable}", f"-DSL_MODEL_HEADER={hdr.path.resolve()}"]
    if shutil.which("ninja") and not (build_dir / "CMakeCache.txt").exists():
        cmd += ["-G", "Ninja"]
    if target == "emu":
        cmd += ["-DSL_BUILD_TESTS=OFF"]
    else:
        cmd += [f"-DCMAKE_TOOLCHAIN_FILE={FIRMWARE_DIR / 'cmake' / _TOOLCHAINS[target]}", f"-DSL_TARGET={target}"]
    _run(cmd, f"configuring the {target} build in {build_dir}")


def _build(build_dir: Path, target_name: str, what: str) -> str:
    return _run(["cmake", "--build", str(build_dir), "--target", target_name, "-j", str(os.cpu_count() or 2)], what)


def _parse_sizes(text: str) -> dict:
    """The berkeley size line (text, data, bss) as flash = text + data and RAM = data + bss."""
    m = re.search(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+(\d+)\s+[0-9a-fA-F]+\s+\S+", text, re.M)
    if not m:
        return {}
    t, d, b = (int(m.group(i)) for i in (1, 2, 3))
    return {"text": t, "data": d, "bss": b, "flash": t + d, "ram": d + b}


# ------------------------------------------------------------------------------ boards

def find_avr_port() -> str | None:
    """The first /dev/ttyACM* or /dev/ttyUSB* (an Arduino Mega's USB serial, for avrdude)."""
    ports = sorted(glob.glob("/dev/ttyACM*")) + sorted(glob.glob("/dev/ttyUSB*"))
    return ports[0] if ports else None


def find_stlink() -> str | None:
    """The ``lsusb`` line of an attached ST-Link (0483:3748 / 0483:374b), or None (also when there
    is no lsusb)."""
    lsusb = shutil.which("lsusb")
    if not lsusb:
        return None
    try:
        out = subprocess.run([lsusb], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, timeout=10).stdout
    except (OSError, subprocess.TimeoutExpired):
        return None
    for line in out.splitlines():
        if any(i in line.lower() for i in STLINK_USB_IDS):
            return line.strip()
    return None


def program_command(target: str, image: Path, port: str | None = None) -> list[str]:
    if target == "atmega2560":
        return ["avrdude", "-p", "m2560", "-c", "wiring", "-P", port or "/dev/ttyACM0", "-b", "115200", "-D",
                "-U", f"flash:w:{image}:i"]
    return ["openocd", "-f", "interface/stlink.cfg", "-f", "target/stm32f4x.cfg",
            "-c", f"program {image} verify reset exit"]


# ------------------------------------------------------------------------------ flash

def flash(target: str, header: str | os.PathLike, build_dir: str | os.PathLike | None = None,
          log=None) -> dict:
    """Build ``target`` with ``header``; program an attached board. Returns the summary (target,
    image, sizes, hash, kind, dims, build_dir, command, ran, board, size_report)."""
    if target not in TARGETS:
        raise FlashError(f"unknown target {target!r}: one of {', '.join(TARGETS)}")
    hdr = read_header(header)
    bdir = Path(build_dir) if build_dir else default_build_dir(target, hdr)
    if not bdir.is_absolute():
        bdir = Path.cwd() / bdir
    _check_build_dir(bdir)
    with build_lock(bdir):  # two flashes of the same model (two shells, parallel tests) build one after the other
        return _flash_in(target, hdr, bdir, log)


@contextlib.contextmanager
def build_lock(bdir):
    """An exclusive lock on the build folder ``bdir`` while a build configures and builds in it
    (fcntl.flock on a file beside it; released when the process ends, whatever the way): every
    build of SoftLoop's images holds it."""
    bdir = Path(bdir)
    import fcntl

    bdir.parent.mkdir(parents=True, exist_ok=True)
    with open(bdir.parent / f".{bdir.name}.lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _flash_in(target: str, hdr: ModelHeader, bdir: Path, log=None) -> dict:
    if target == "atmega2560":
        # every model fails by design (targets.cmake stops the configure; models/model_check.h,
        # predict/rom_mpc.c and predict/deepc.c #error on the AVR): build anyway, so that the
        # refusal is the build's own, and explain it
        try:
            _configure(target, hdr, bdir)
            _build(bdir, "softloop_atmega2560", f"building the atmega2560 image in {bdir}")
        except _BuildFailed as e:
            if "ATmega2560" in e.output or "AVR" in e.output:
                raise FlashError(f"{avr_refusal_message(hdr)}: the build stopped as it should") from None
            raise
        raise FlashError(f"{avr_refusal_message(hdr)}: but the build of {hdr.path} did not stop; the AVR guards "
                         "in firmware/cmake/targets.cmake and models/avr_refusal.h are missing")
    _configure(target, hdr, bdir)
    out = {"target": target, **hdr.summary(), "build_dir": str(bdir)}
    if target == "emu":
        _build(bdir, "fw_emu", f"building fw_emu in {bdir}")
        image = bdir / "fw_emu"
        sizes, report = {}, ""
        if shutil.which("size"):
            report = subprocess.run(["size", str(image)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True).stdout
            sizes = _parse_sizes(report)
        out.update(image=str(image), sizes=sizes, size_report=report.strip(), ran=False, board=None,
                   command=f"SOFTLOOP_FW_EMU={shlex.quote(str(image))} softloop run", status="built")
        return out
    name = f"softloop_{target}"
    _build(bdir, name, f"building the {target} image in {bdir}")
    # the same image for the loop (softloop run --target qemu-stm32f405 | simavr-atmega2560)
    _build(bdir, f"{name}_hil", f"building the {target} HIL image in {bdir}")
    report = _build(bdir, "size", f"size report of {name}")
    report = "\n".join(ln for ln in report.splitlines() if not ln.startswith("["))
    image = bdir / (f"{name}.hex" if target == "atmega2560" else f"{name}.elf")
    if not image.is_file():
        raise FlashError(f"the build gave no {image}")
    board = find_avr_port() if target == "atmega2560" else find_stlink()
    cmd = program_command(target, image, board if target == "atmega2560" else None)
    out.update(image=str(image), sizes=_parse_sizes(report), size_report=report.strip(),
               command=shlex.join(cmd), board=board, ran=False, status="no board attached")
    if board is None:
        return out
    if not shutil.which(cmd[0]):
        raise FlashError(f"a board is attached ({board}) but {cmd[0]} is not installed; run: {shlex.join(cmd)}")
    if log:
        log(f"programming: {shlex.join(cmd)}")
    rc = subprocess.run(cmd, cwd=REPO_ROOT).returncode
    if rc != 0:
        raise FlashError(f"{cmd[0]} failed (exit {rc}): {shlex.join(cmd)}")
    out["ran"] = True
    out["status"] = "programmed"
    return out


def format_summary(s: dict) -> str:
    d = s["dims"]
    lines = [f"built {s['image']}: {s['kind']} model {s['hash']} (NU {d['nu']}, NY {d['ny']}, NX {d['nx']}, "
             f"T_ini {d['t_ini']}, N {d['horizon']}, QP {d['qp_n']} x {d['qp_n']}) from {s['header']}"]
    if s["target"] == "emu":
        lines.append(f"use it: export SOFTLOOP_FW_EMU={shlex.quote(s['image'])}   (then softloop run / collect / "
                     f"demo start it; build/host/fw_emu stays the image without a model)")
        return "\n".join(lines)
    if s.get("size_report"):
        lines.append(s["size_report"])
    if s["ran"]:
        lines.append(f"programmed {s['board']}: {s['command']}")
    else:
        lines.append(f"no board attached; would run: {s['command']}")
    return "\n".join(lines)


# ------------------------------------------------------------------------------ the build's check

def main(argv=None) -> int:
    """``python -m host.target.flash check HEADER``: the check the firmware build runs."""
    p = argparse.ArgumentParser(prog="python -m host.target.flash")
    p.add_argument("what", choices=["check"])
    p.add_argument("header", type=Path)
    a = p.parse_args(argv)
    try:
        hdr = read_header(a.header)
    except FlashError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    d = hdr.dims
    phys = f", NU_PHYS {d['nu_phys']}" if "nu_phys" in d else ""
    print(f"model header {hdr.path}: {hdr.kind_name} {hdr.hash_hex}, NU {d['nu']}{phys}, NY {d['ny']}, NX {d['nx']}, "
          f"SL_QP_N {d['qp_n']}, SL_QP_M {d['qp_m']}: ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
