"""Model artifact -> the firmware's model header (the contract of firmware/src/predict/).

The header is plain C99: dimension macros, a content hash, the generator version, the units and
the float32 arrays of the condensed DeePC QP (``const``; ``PROGMEM`` on AVR)::

    minimise 1/2 U^T H U + q^T U,  q = F_ini z_ini + F_ref y_ref
    z_ini = [u_ini; y_ini] (time-major, T_ini (NU + NY)),  y_ref (time-major, N NY),
    U = u(t) .. u(t+N-1) (time-major, N NU)
    box   u_min <= u(t+i) <= u_max,
    rate  A_con U in [-du_max, du_max] per row, the first NU rows shifted by +u_prev

Arrays, in header (and hash) order, with their shapes:

    H      (QP_N, QP_N)           symmetric positive definite
    F_ini  (QP_N, T_ini (NU+NY))
    F_ref  (QP_N, N NY)
    A_con  (QP_M, QP_N)           omitted when QP_M == 0 (no rate limit)
    u_min, u_max, du_max (NU,)    du_max 1e30 when unbounded

``SL_MODEL_HASH`` is FNV-1a 32-bit over the little-endian bytes of the dimensions NU, NY, NX,
T_INI, HORIZON, QP_N, QP_M as uint32, then every array as float32 in the order above.

Offset-free DeePC (``incremental`` 1 in the artifact's meta; host.control.deepc.IncrementalDeePC)
defines ``SL_MODEL_DEEPC_INCREMENTAL 1u`` and one more array, and its linear term is::

    q = F_ini z_d + F_ref (y_ref - 1 (x) y(t-1)) + F_prev u_prev
    z_d = [du_ini; dy_ini], du(k) = u(k) - u(k-1) for k = t-T_ini .. t-1 (T_ini + 1 past samples)
    F_prev (QP_N, NU)             after F_ref in header and hash order

Its hash covers the dimensions as above plus INCREMENTAL (1) as uint32 after QP_M, then the
arrays H, F_ini, F_ref, F_prev, A_con, u_min, u_max, du_max. U, the box and the rate rows are
the same as for the paper's DeePC.

Floats are printed with 9 significant digits (``%.9g``), so float32 values round-trip exactly;
a value that ``%.9g`` prints without a '.' or an exponent gets ``.0`` (``1`` -> ``1.0f``), since
``1f`` is not a C floating constant.

Refusals (:class:`CodegenError`, naming the array or the dimension): non-finite values, arrays
missing or mis-sized for the dimensions in the artifact's meta, a Hessian that is not symmetric
positive definite (in double, and in float32 as the firmware factors it), an unknown kind, and a
hash in the meta that does not match the arrays.

Kind ``rom_mpc`` (ROM-MPC, host/control/rom_mpc.py; artifacts from host/codegen/rom_artifact.py).
The QP is in the independent inputs V = v(t) .. v(t+N-1) (time-major, N NU), the physical inputs
are u = u_op + T v (T (NU_PHYS, NU), every row a single +-1 entry: antagonistic pairs share one
v), and the model works on deviations from the operating point (u_op, y_op)::

    minimise 1/2 V^T H V + q^T V,  q = F_x x_hat + F_ref (y_ref - y_op tiled) + F_p v_prev
    x_hat (NX): the observer's estimate of x(t);  y_ref = y_ref(t+1) .. y_ref(t+N) (time-major, N NY)
    v_prev (NU) = T^+ (u_prev - u_op): the V value of the input applied at t-1 (T^+ = (T^T T)^-1 T^T,
                  the mean of +-(u_prev - u_op) over the inputs that share a v)
    box   v_min <= v(t+i) <= v_max           (|u - u_op| <= u_max is |v| <= the pair's min u_max)
    rate  A_con V in [-dv_max, dv_max] per row, the first NU rows shifted by +v_prev
          (A_con row i*NU+j is v_j(t+i) - v_j(t+i-1); dv_max is the pair's min du_max, 1e30: none)
    observer (predictor form, host/control/observer.py), every sample after the step:
          x_hat(t+1) = A x_hat + B du + L (dy - C x_hat - D du),  du = u - u_op, dy = y - y_op

Its arrays, in header (and hash) order, with their shapes (n = NX, m = NU_PHYS, p = NY):

    A (n, n), B (n, m), C (p, n), D (p, m), L (n, p), T (m, NU), u_op (m,), y_op (p,),
    H (QP_N, QP_N), F_x (QP_N, n), F_ref (QP_N, N p), F_p (QP_N, NU),
    A_con (QP_M, QP_N) (omitted when QP_M == 0), v_min, v_max, dv_max (NU,)

``SL_MODEL_HASH`` of a ROM-MPC header is FNV-1a 32-bit over the dimensions NU, NY, NX, T_INI (0),
HORIZON, QP_N, QP_M, NU_PHYS as uint32 (NU_PHYS appended for this kind only), then every array
above as float32, little-endian, in that order. ROM-MPC headers also define SL_MODEL_RD(arr, i),
which reads element i of a model array (pgm_read_float on the AVR, where the arrays are in
PROGMEM; arr[i] elsewhere). Refusals as for DeePC, and: an unstable observer (rho(A - L C) >= 1,
checked first), a T whose rows are not single +-1 entries (the box would not be a box on V),
T_INI != 0, v_min > v_max, dv_max < 0.

The QP's setup products (both kinds, after the contract's arrays): H, A_con, rho and sigma are fixed
per model, so codegen computes what ``sl_qp_setup`` would compute at boot, in float64 from the
header's own float32 H and A_con, rounded to float32 (:func:`qp_setup_products`, with
host.codegen.qp_factors' ``choose_rho`` and ``factors``), in qp.c's layouts::

    qp_L    (QP_N (QP_N + 1) / 2)  packed lower Cholesky factor of K = H + (sigma + rho) I + rho A_con^T A_con,
                                   row i at i(i+1)/2, the diagonal slots holding 1/L_ii
    qp_G    (QP_N, QP_N)           H^-1 (the exact active-set path)        } with SL_MODEL_QP_HAS_G 1
    qp_LH   (QP_N (QP_N + 1) / 2)  packed Cholesky factor of H, same layout } (QP_N <= 127, as qp.h's
    qp_habs (QP_N,)                row sums of |H|                          }  active-set default)

with ``SL_MODEL_QP_FACTORS 1u``, ``SL_MODEL_QP_RHO``, ``SL_MODEL_QP_SIGMA`` (the values they were made
with; deepc.c / rom_mpc.c set the QP up with them, ``sl_qp_setup_factored``) and, outside the AVR,
``SL_QP_RAM_FACTORS 0`` (the workspace then holds pointers instead of the arrays: RAM saved, the
arrays are in flash). On the AVR (PROGMEM, which qp.c's plain pointers cannot read) they stay
unused. They are derived data, not the model: ``SL_MODEL_HASH`` does not cover them (MODEL_INFO and
the artifact's hash are unchanged by them, and by a new rho rule); ``SL_MODEL_QP_FACTORS_HASH`` is
FNV-1a 32-bit over rho, sigma, then qp_L, qp_G, qp_LH, qp_habs (those present) as float32,
little-endian, checked by the build (``python -m host.target.flash check``, which also recomputes
the factors from H and A_con) and by the firmware at init. :func:`parse_header_arrays` returns the
model's arrays, :func:`parse_header_factors` these.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from host.fileio import atomic_write_text
from host.learn.errors import ModelError

__all__ = ["GENERATOR_VERSION", "CONTRACT_ARRAYS", "DIM_KEYS", "ROM_CONTRACT_ARRAYS", "ROM_DIM_KEYS",
           "contract_arrays", "dim_keys", "check_input_map", "CodegenError", "fnv1a32", "model_hash",
           "format_float", "check_observer", "validate_artifact", "render_header", "write_header", "hash_kind",
           "INC_CONTRACT_ARRAYS", "INC_DIM_KEYS",
           "parse_header_arrays", "parse_header_macros", "parse_header_factors", "qp_setup_products",
           "factors_hash", "qp_factor_functions", "FACTOR_ARRAYS", "QP_SIGMA"]

#: SL_MODEL_GENERATOR_VERSION (the softloop version that writes the header)
GENERATOR_VERSION = "0.1.0"
#: the contract's arrays, in header and hash order
CONTRACT_ARRAYS = ("H", "F_ini", "F_ref", "A_con", "u_min", "u_max", "du_max")
#: the dimension macros hashed, in order (meta keys are the lower-case names)
DIM_KEYS = ("nu", "ny", "nx", "t_ini", "horizon", "qp_n", "qp_m")
#: kind rom_mpc: its arrays, in header and hash order, and its hashed dimensions
ROM_CONTRACT_ARRAYS = ("A", "B", "C", "D", "L", "T", "u_op", "y_op", "H", "F_x", "F_ref", "F_p", "A_con",
                       "v_min", "v_max", "dv_max")
ROM_DIM_KEYS = DIM_KEYS + ("nu_phys",)
#: offset-free DeePC (hash kind "deepc_inc"; meta kind "deepc" with incremental 1): its arrays and dimensions
INC_CONTRACT_ARRAYS = ("H", "F_ini", "F_ref", "F_prev", "A_con", "u_min", "u_max", "du_max")
INC_DIM_KEYS = DIM_KEYS + ("incremental",)
#: the DBC's MODEL_INFO.KIND value table
KIND_CODES = {"deepc": 1, "rom_mpc": 2}
#: a bound at or beyond this magnitude is infinite for the firmware (SL_QP_INFTY)
INFTY = 1.0e30

_FNV_OFFSET, _FNV_PRIME = 0x811C9DC5, 0x01000193


class CodegenError(ModelError):
    """The artifact cannot become a header: the message names the array or dimension to fix."""


# ----------------------------------------------------------------------------------------- hash

def fnv1a32(data: bytes) -> int:
    """FNV-1a, 32 bit (offset basis 0x811C9DC5, prime 0x01000193)."""
    h = _FNV_OFFSET
    for b in data:
        h = ((h ^ b) * _FNV_PRIME) & 0xFFFFFFFF
    return h


def contract_arrays(kind: str = "deepc") -> tuple:
    """The contract's arrays of a kind ("deepc", "deepc_inc": offset-free, "rom_mpc"), in header
    and hash order."""
    return {"rom_mpc": ROM_CONTRACT_ARRAYS, "deepc_inc": INC_CONTRACT_ARRAYS}.get(kind, CONTRACT_ARRAYS)


def dim_keys(kind: str = "deepc") -> tuple:
    """The hashed dimensions of a kind, in hash order (meta keys)."""
    return {"rom_mpc": ROM_DIM_KEYS, "deepc_inc": INC_DIM_KEYS}.get(kind, DIM_KEYS)


def hash_kind(meta: dict) -> str:
    """The hash kind of an artifact's meta: "deepc_inc" for an offset-free DeePC, else its kind."""
    return "deepc_inc" if meta.get("kind") == "deepc" and meta.get("incremental") else str(meta.get("kind"))


def _hash_bytes(dims: dict, arrays32: dict, kind: str = "deepc") -> bytes:
    parts = [np.array([dims[k] for k in dim_keys(kind)], dtype="<u4").tobytes()]
    for k in contract_arrays(kind):
        if k == "A_con" and dims["qp_m"] == 0:
            continue
        parts.append(np.ascontiguousarray(arrays32[k], dtype="<f4").tobytes())
    return b"".join(parts)


def model_hash(dims: dict, arrays: dict, kind: str = "deepc") -> int:
    """SL_MODEL_HASH of the dimensions (meta keys ``dim_keys(kind)``) and the contract's arrays,
    taken as float32 (row-major). ``kind`` "deepc" (default) or "rom_mpc"."""
    a32 = {k: np.asarray(arrays[k], dtype=np.float32) for k in contract_arrays(kind)
           if not (k == "A_con" and dims["qp_m"] == 0)}
    return fnv1a32(_hash_bytes(dims, a32, kind))


# ------------------------------------------------------------------------------------ checking

def check_observer(A, C, L, name: str = "observer") -> float:
    """Spectral radius of A - L C; refuses (CodegenError) an unstable observer (>= 1).

    A (n, n), C (p, n), L (n, p).
    """
    A, C, L = (np.asarray(v, dtype=float) for v in (A, C, L))
    n = A.shape[0] if A.ndim == 2 else -1
    if A.shape != (n, n) or C.ndim != 2 or C.shape[1] != n or L.shape != (n, C.shape[0]):
        raise CodegenError(f"{name}: A {A.shape}, C {C.shape}, L {L.shape} do not fit (need A (n, n), "
                           "C (p, n), L (n, p))")
    for k, v in (("A", A), ("C", C), ("L", L)):
        if not np.all(np.isfinite(v)):
            raise CodegenError(f"{name}: array {k} has non-finite entries")
    rho = float(np.max(np.abs(np.linalg.eigvals(A - L @ C)))) if n > 0 else 0.0
    if rho >= 1.0:
        raise CodegenError(f"unstable observer: the spectral radius of A - L C is {rho:.6g} >= 1 (the estimate "
                           "would diverge); place the observer poles inside the unit circle")
    return rho


def _dim(meta: dict, key: str) -> int:
    v = meta.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or int(v) < 0:
        raise CodegenError(f"dimension '{key}' in the artifact's meta must be a non-negative integer, got {v!r}")
    return int(v)


def _check_finite(arrays: dict) -> None:
    for k, v in arrays.items():
        a = np.asarray(v)
        if a.dtype.kind in "fc":
            bad = ~np.isfinite(a)
            if bad.any():
                idx = tuple(int(i) for i in np.argwhere(bad)[0])
                raise CodegenError(f"array {k} has {int(bad.sum())} non-finite value(s) (NaN or Inf; first at "
                                   f"index {idx}): not generated")


def check_input_map(T, name: str = "T") -> np.ndarray:
    """Refuses (CodegenError) an input map T (m, nv) that is not a selection with signs: every row
    one entry +-1 and zeros elsewhere (then the box |u| <= u_max is a box on v), every column used."""
    T = np.asarray(T, dtype=float)
    if T.ndim != 2 or T.shape[0] < 1 or T.shape[1] < 1:
        raise CodegenError(f"array {name} must be a (NU_PHYS, NU) matrix, got shape {T.shape}")
    for j, row in enumerate(T):
        nz = np.flatnonzero(row)
        if len(nz) != 1 or abs(row[nz[0]]) != 1.0:
            raise CodegenError(f"array {name} row {j} is {row.tolist()}: every row of the input map must be a single "
                               "+1 or -1 entry (u_j = +-v_k), else the bound |u| <= u_max is not a box on V")
    for k in range(T.shape[1]):
        if not np.any(T[:, k]):
            raise CodegenError(f"array {name} column {k} is zero: independent input v_{k} drives no physical input")
    return T


def _check_bounds(out: dict, v: str, what: str) -> None:
    """{v}_min <= {v}_max and d{v}_max >= 0 per input, else CodegenError naming the input."""
    lo, hi, d = out[f"{v}_min"], out[f"{v}_max"], out[f"d{v}_max"]
    if np.any(lo > hi):
        j = int(np.argmax(lo > hi))
        raise CodegenError(f"{v}_min > {v}_max for {what} {j} ({lo[j]} > {hi[j]})")
    if np.any(d < 0):
        j = int(np.argmax(d < 0))
        raise CodegenError(f"d{v}_max is negative for {what} {j} ({d[j]})")


def _check_hessian(H32: np.ndarray, hint: str) -> None:
    H = H32.astype(float)
    asym = float(np.max(np.abs(H - H.T)))
    scale = float(np.max(np.abs(H))) or 1.0
    if asym > 1e-6 * scale:
        i, j = np.unravel_index(int(np.argmax(np.abs(H - H.T))), H.shape)
        raise CodegenError(f"Hessian H is not symmetric: |H[{i},{j}] - H[{j},{i}]| = {asym:.3e} "
                           f"(max |H| {scale:.3e})")
    ev = np.linalg.eigvalsh(0.5 * (H + H.T))
    if not ev[0] > 0:
        raise CodegenError(f"Hessian H is not positive definite: smallest eigenvalue {ev[0]:.6g} (largest "
                           f"{ev[-1]:.6g}); {hint}")
    try:
        np.linalg.cholesky(H32)          # float32, as the firmware factors it
    except np.linalg.LinAlgError:
        raise CodegenError(f"Hessian H is not positive definite in float32 (eigenvalues {ev[0]:.3e} .. "
                           f"{ev[-1]:.3e}, condition {ev[-1] / ev[0]:.3e}): too ill-conditioned for the "
                           f"firmware; {hint}") from None


def _check_meta_hash(meta: dict, h: int) -> None:
    if meta.get("hash") is not None:
        try:
            mh = int(str(meta["hash"]), 16)
        except ValueError:
            raise CodegenError(f"'hash' in the artifact's meta is not hexadecimal: {meta['hash']!r}") from None
        if mh != h:
            raise CodegenError(f"the artifact's meta hash 0x{mh:08X} does not match its arrays (0x{h:08X}): the "
                               "arrays or dimensions were changed after training; retrain or drop 'hash'")


def _check_dt(meta: dict) -> None:
    dt = meta.get("dt")
    if not isinstance(dt, (int, float)) or isinstance(dt, bool) or not np.isfinite(dt) or dt <= 0:
        raise CodegenError(f"'dt' in the artifact's meta must be a positive number of seconds, got {dt!r}")


def _shaped(arrays: dict, names, shapes: dict, qm: int, dims_note: str) -> dict:
    out = {}
    for k in names:
        if k == "A_con" and qm == 0:
            if k in arrays and np.asarray(arrays[k]).size != 0:
                raise CodegenError(f"array A_con has shape {np.shape(arrays[k])} but qp_m = 0 (no rate limit); "
                                   "it must be absent or empty")
            continue
        if k not in arrays:
            raise CodegenError(f"array {k} is missing (expected shape {shapes[k]})")
        a = np.asarray(arrays[k])
        if a.dtype.kind not in "fiu":
            raise CodegenError(f"array {k} must be real numbers, got dtype {a.dtype}")
        if a.shape != shapes[k]:
            want = " x ".join(str(s) for s in shapes[k])
            raise CodegenError(f"array {k} has shape {a.shape} but the dimensions in meta need ({want}) "
                               f"({dims_note})")
        a32 = np.ascontiguousarray(a, dtype=np.float32)
        if not np.all(np.isfinite(a32)):
            raise CodegenError(f"array {k} overflows float32 (|value| > 3.4e38)")
        out[k] = a32
    return out


def _validate_rom(meta: dict, arrays: dict) -> tuple[dict, dict]:
    dims = {k: _dim(meta, k) for k in ROM_DIM_KEYS}
    nu, ny, nx, ti, nh, qn, qm, m = (dims[k] for k in ROM_DIM_KEYS)
    for k in ("nu", "ny", "nx", "horizon", "qp_n", "nu_phys"):
        if dims[k] < 1:
            raise CodegenError(f"dimension '{k}' must be >= 1 for a ROM-MPC model, got {dims[k]}")
    if ti != 0:
        raise CodegenError(f"dimension 't_ini' must be 0 for a ROM-MPC model (it has a state, not a past window), "
                           f"got {ti}")
    if qn != nh * nu:
        raise CodegenError(f"dimension 'qp_n' = {qn} must equal horizon * nu = {nh} * {nu} = {nh * nu} "
                           "(nu: the independent inputs v)")
    if qm not in (0, nh * nu):
        raise CodegenError(f"dimension 'qp_m' = {qm} must be 0 (no rate limit) or horizon * nu = {nh * nu} "
                           "(one rate row per independent input and step)")
    if nu > m:
        raise CodegenError(f"dimension 'nu' = {nu} (independent inputs) exceeds 'nu_phys' = {m} (physical inputs)")
    _check_dt(meta)
    n, p = nx, ny
    shapes = {"A": (n, n), "B": (n, m), "C": (p, n), "D": (p, m), "L": (n, p), "T": (m, nu), "u_op": (m,),
              "y_op": (p,), "H": (qn, qn), "F_x": (qn, n), "F_ref": (qn, nh * p), "F_p": (qn, nu),
              "A_con": (qm, qn), "v_min": (nu,), "v_max": (nu,), "dv_max": (nu,)}
    note = f"nu={nu}, nu_phys={m}, ny={ny}, nx={nx}, horizon={nh}, qp_n={qn}, qp_m={qm}"
    out = _shaped(arrays, ROM_CONTRACT_ARRAYS, shapes, qm, note)
    check_input_map(out["T"])
    _check_hessian(out["H"], "give the inputs a weight (Wu or Wdu > 0) or weight outputs the inputs reach")
    _check_bounds(out, "v", "independent input")
    if qm > 0:
        want = np.eye(qn, dtype=np.float32) - np.eye(qn, k=-nu, dtype=np.float32)
        if not np.array_equal(out["A_con"], want):
            i = int(np.argmax(np.any(out["A_con"] != want, axis=1)))
            raise CodegenError(f"array A_con row {i} is not the rate row v_j(t+i) - v_j(t+i-1) of the contract "
                               "(A_con = I - (the identity shifted down by nu rows))")
    check_observer(out["A"].astype(float), out["C"].astype(float), out["L"].astype(float))
    h = model_hash(dims, out, "rom_mpc")
    _check_meta_hash(meta, h)
    return dims, out


def validate_artifact(artifact: dict) -> tuple[dict, dict]:
    """Check an artifact ({"arrays", "meta"}) against the contract.

    Returns
    -------
    dims : dict   ``dim_keys(kind)`` -> int
    arrays32 : dict   the contract's arrays as float32, shaped as in the header (A_con absent when
                      qp_m == 0)

    Raises
    ------
    CodegenError   naming the array or dimension
    """
    meta, arrays = artifact.get("meta", {}), artifact.get("arrays", {})
    kind = meta.get("kind")
    if kind not in KIND_CODES:
        raise CodegenError(f"unknown model kind {kind!r}: codegen writes headers for kinds 'deepc' "
                           "(softloop train deepc) and 'rom_mpc' (softloop train rom-mpc)")
    _check_finite(arrays)
    if kind == "rom_mpc":
        if "L" in arrays:
            for k in ("A", "C"):
                if k not in arrays:
                    raise CodegenError(f"rom_mpc artifact with an observer gain L has no array {k}")
            sA, sC, sL = (np.shape(arrays[k]) for k in ("A", "C", "L"))
            if len(sA) == 2 and len(sC) == 2 and sA[0] == sA[1] == sC[1] and sL == (sA[0], sC[0]):
                check_observer(arrays["A"], arrays["C"], arrays["L"])   # first, whatever else is wrong
        if not any(k in arrays for k in ("H", "F_x", "F_ref", "F_p")):
            raise CodegenError("rom_mpc artifact has no condensed QP (arrays H, F_x, F_ref, F_p are missing): make "
                               "it with host.codegen.rom_artifact (softloop train rom-mpc)")
        return _validate_rom(meta, arrays)
    hk = hash_kind(meta)
    if meta.get("incremental") not in (None, 0, 1, False, True):
        raise CodegenError(f"'incremental' in the artifact's meta must be 0 or 1, got {meta.get('incremental')!r}")
    dims = {k: _dim(meta, k) for k in dim_keys(hk)}
    nu, ny, nx, ti, nh, qn, qm = (dims[k] for k in DIM_KEYS)
    for k in ("nu", "ny", "t_ini", "horizon", "qp_n"):
        if dims[k] < 1:
            raise CodegenError(f"dimension '{k}' must be >= 1, got {dims[k]}")
    if nx != 0:
        raise CodegenError(f"dimension 'nx' must be 0 for a DeePC model (it has no state), got {nx}")
    if qn != nh * nu:
        raise CodegenError(f"dimension 'qp_n' = {qn} must equal horizon * nu = {nh} * {nu} = {nh * nu}")
    if qm not in (0, nh * nu):
        raise CodegenError(f"dimension 'qp_m' = {qm} must be 0 (no rate limit) or horizon * nu = {nh * nu} "
                           "(one rate row per input and step)")
    _check_dt(meta)
    shapes = {"H": (qn, qn), "F_ini": (qn, ti * (nu + ny)), "F_ref": (qn, nh * ny), "F_prev": (qn, nu),
              "A_con": (qm, qn), "u_min": (nu,), "u_max": (nu,), "du_max": (nu,)}
    if hk != "deepc_inc" and "F_prev" in arrays:
        raise CodegenError("array F_prev belongs to an offset-free DeePC, but the meta does not say 'incremental': 1")
    out = _shaped(arrays, contract_arrays(hk), shapes, qm,
                  f"nu={nu}, ny={ny}, t_ini={ti}, horizon={nh}, qp_n={qn}, qp_m={qm}")
    _check_hessian(out["H"], "increase R or lambda_g")
    _check_bounds(out, "u", "input")
    h = model_hash(dims, out, hk)
    _check_meta_hash(meta, h)
    return dims, out


# ------------------------------------------------------------------ the QP's setup products (factors)

#: sigma of the firmware's QP settings (sl_qp_settings_default, qp.c): the factor's regularisation
QP_SIGMA = 1.0e-6
#: the setup products a header carries (C names sl_model_qp_<name>), in header and factor-hash order
FACTOR_ARRAYS = ("L", "G", "LH", "habs")
#: the largest n for which qp.h's default turns the exact active-set path on (n * n <= 16383)
ACTIVE_SET_MAX_N = 127


def qp_factor_functions():
    """(choose_rho, factors) of host.codegen.qp_factors (the solver's rule and layouts)."""
    from host.codegen.qp_factors import choose_rho, factors

    return choose_rho, factors


def qp_setup_products(dims: dict, arrays32: dict) -> dict:
    """The QP's setup products for a header: rho and sigma (float32) and the float32 arrays of
    qp.c's layouts (host.codegen.qp_factors.factors, computed in float64 from the header's own
    float32 H and A_con, rounded to float32):

        L    (n(n+1)/2)  packed lower Cholesky factor of K = H + (sigma + rho) I + rho A^T A,
                         row i at i(i+1)/2, diagonal slots 1/L_ii
        G    (n * n)     H^-1, row-major           } None when the header has no active-set data
        LH   (n(n+1)/2)  packed Cholesky factor of H } (n > ACTIVE_SET_MAX_N, or factors() gives
        habs (n)         row sums of |H|             }  no G: H not clearly positive definite)

    rho is host.codegen.qp_factors.choose_rho(H, A) rounded to float32, sigma QP_SIGMA in float32;
    the factors are made with exactly those float32 values (the firmware checks them against its
    settings). Raises CodegenError when the factors are not finite or not of the expected size."""
    choose_rho, factors = qp_factor_functions()
    n, m = dims["qp_n"], dims["qp_m"]
    H = np.asarray(arrays32["H"], dtype=np.float32).astype(np.float64)
    A = (np.asarray(arrays32["A_con"], dtype=np.float32).astype(np.float64) if m > 0 else np.zeros((0, n)))
    try:
        rho = np.float32(choose_rho(H, A))
        sigma = np.float32(QP_SIGMA)
        if not (np.isfinite(rho) and rho > 0):
            raise ValueError(f"rho from choose_rho is {rho}: it must be positive and finite")
        f = factors(H, A, float(rho), float(sigma))
    except ValueError as e:
        raise CodegenError(f"the QP's setup products (host.codegen.qp_factors) cannot be made: {e}") from None
    ntri = n * (n + 1) // 2
    out = {"rho": rho, "sigma": sigma}
    want = {"L": ntri, "G": n * n, "LH": ntri, "habs": n}
    for k in FACTOR_ARRAYS:
        v = f.get(k) if isinstance(f, dict) else None
        if v is None or (k != "L" and n > ACTIVE_SET_MAX_N):
            out[k] = None
            continue
        v = np.ascontiguousarray(np.asarray(v, dtype=np.float32).ravel())
        if v.size != want[k]:
            raise CodegenError(f"QP setup product {k} has {v.size} values, but n = {n} needs {want[k]}")
        if not np.all(np.isfinite(v)):
            raise CodegenError(f"QP setup product {k} is not finite in float32 (H or A_con too ill-conditioned "
                               "for the firmware's float32 solver)")
        out[k] = v
    if out["L"] is None:
        raise CodegenError("host.codegen.qp_factors.factors gave no Cholesky factor L of the KKT matrix")
    if any(out[k] is None for k in ("G", "LH", "habs")):
        out["G"] = out["LH"] = out["habs"] = None   # all or none (sl_qp_setup_factored's rule)
    return out


def factors_hash(products: dict) -> int:
    """SL_MODEL_QP_FACTORS_HASH: FNV-1a 32-bit over the little-endian float32 bytes of rho, sigma,
    then L, G, LH, habs (the ones present, in that order)."""
    parts = [np.array([products["rho"], products["sigma"]], dtype="<f4").tobytes()]
    for k in FACTOR_ARRAYS:
        if products.get(k) is not None:
            parts.append(np.ascontiguousarray(products[k], dtype="<f4").tobytes())
    return fnv1a32(b"".join(parts))


def _factor_lines(products: dict) -> list[str]:
    has_g = products["G"] is not None
    h = factors_hash(products)
    L = [
        "/* The QP's setup products, computed by codegen (host/codegen/qp_factors.py: float64 from the",
        " * float32 H and A_con above, rounded to float32), in qp.c's layouts, for sl_qp_setup_factored: the",
        " * workspace then holds no factor arrays (SL_QP_RAM_FACTORS 0) and the boot computes nothing O(n^3).",
        " *   qp_L    (n(n+1)/2) packed lower Cholesky factor of K = H + (sigma + rho) I + rho A_con^T A_con,",
        " *           row i at i(i+1)/2, the diagonal slots hold 1/L_ii",
        " *   qp_G    (n x n) H^-1, row-major (the exact active-set path)",
        " *   qp_LH   (n(n+1)/2) packed Cholesky factor of H, the same layout",
        " *   qp_habs (n) row sums of |H|",
        " * rho and sigma are the values they were made with (the solver's settings take them). They are",
        " * derived data, not the model: SL_MODEL_HASH does not cover them; SL_MODEL_QP_FACTORS_HASH",
        " * (FNV-1a 32-bit over rho, sigma, then these arrays, float32 little-endian, in this order) is",
        " * checked by the build (python -m host.target.flash check: also L L^T = K and the others against",
        " * H) and by the firmware at init. On the AVR (PROGMEM: qp.c's plain pointers cannot read it) the",
        " * factors stay unused and sl_qp_setup computes them in RAM. */",
        "#define SL_MODEL_QP_FACTORS 1u",
        f"#define SL_MODEL_QP_RHO {format_float(products['rho'])}",
        f"#define SL_MODEL_QP_SIGMA {format_float(products['sigma'])}",
        f"#define SL_MODEL_QP_HAS_G {1 if has_g else 0}u   /* qp_G, qp_LH, qp_habs present (the active-set path) */",
        f"#define SL_MODEL_QP_FACTORS_HASH 0x{h:08X}u",
        "#define SL_MODEL_QP_NTRI ((SL_QP_N * (SL_QP_N + 1u)) / 2u)",
        "#if !defined(__AVR__)",
        "#define SL_QP_RAM_FACTORS 0 /* qp.h: the workspace keeps pointers to the factors below */",
        "#endif",
    ]
    L += _array_lines("qp_L", "SL_MODEL_QP_NTRI", products["L"], "packed lower, diagonal slots 1/L_ii")
    if has_g:
        L += _array_lines("qp_G", "SL_QP_N * SL_QP_N", products["G"], "row-major, H^-1")
        L += _array_lines("qp_LH", "SL_MODEL_QP_NTRI", products["LH"], "packed lower, diagonal slots 1/L_ii")
        L += _array_lines("qp_habs", "SL_QP_N", products["habs"], "row sums of |H|")
    return L


def _factor_summary(products: dict) -> dict:
    sizes = {k: int(products[k].size * 4) for k in FACTOR_ARRAYS if products.get(k) is not None}
    return {"rho": float(products["rho"]), "sigma": float(products["sigma"]),
            "hash": f"0x{factors_hash(products):08X}", "bytes": sizes, "total_bytes": int(sum(sizes.values()))}


# ------------------------------------------------------------------------------------- writing

def format_float(x) -> str:
    """A float32 value as a C float constant with 9 significant digits (round-trips exactly)."""
    x = np.float32(x)
    if not np.isfinite(x):
        raise CodegenError(f"cannot print non-finite value {x}")
    s = "%.9g" % float(x)
    if not any(c in s for c in ".eE"):
        s += ".0"
    return s + "f"


def _c_string(s: str) -> str:
    s = "".join(c if 32 <= ord(c) < 127 else "?" for c in str(s))
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _comment(s) -> str:
    return "".join(c if 32 <= ord(c) < 127 else "?" for c in str(s)).replace("*/", "* /")


def _array_lines(name: str, size_expr: str, a: np.ndarray, note: str) -> list[str]:
    a = np.asarray(a, dtype=np.float32)
    rows = a.reshape(a.shape[0], -1) if a.ndim == 2 else a.reshape(1, -1)
    lines = [f"static SL_MODEL_CONST float sl_model_{name}[{size_expr}] = {{"]
    per_line = 8
    for i, row in enumerate(rows):
        vals = [format_float(v) for v in row]
        for j in range(0, len(vals), per_line):
            prefix = f"    /* [{i}] */ " if (a.ndim == 2 and j == 0) else "    "
            lines.append(prefix + ", ".join(vals[j:j + per_line]) + ",")
    lines.append("};" + (f" /* {note} */" if note else ""))
    return lines


def _fmt_setting(v) -> str:
    if isinstance(v, float):
        return "%.6g" % v
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt_setting(x) for x in v) + "]"
    return str(v)


def _units(meta: dict) -> tuple[str, str, str]:
    units = meta.get("units") or {}
    return units.get("u", ""), units.get("y", ""), units.get("t", "s")


def _top_comment(meta: dict, source: str, name: str | None) -> list[str]:
    u_units, y_units, t_units = _units(meta)
    settings = dict(meta.get("settings") or {})
    L = [f"/* Generated by softloop codegen {GENERATOR_VERSION} from {_comment(Path(str(source)).name)}; "
         "do not edit."]
    if name:
        L.append(f" * model: {_comment(name)}")
    L.append(f" * method: {_comment(meta.get('method', meta['kind']))}")
    for k, v in settings.items():
        if v is None and k != "r":
            continue
        if v is None:
            v = "none"
        L.append(f" * {_comment(k)} {_comment(_fmt_setting(v))}")
    L.append(f" * units: u in {_comment(u_units)}, y in {_comment(y_units)}, dt in {_comment(t_units)} */")
    return L


def _summary(meta: dict, dims: dict, a: dict, h: int, products: dict) -> dict:
    sizes = {k: int(v.size * 4) for k, v in a.items()}
    return {"kind": meta["kind"], "method": meta.get("method", meta["kind"]), "hash": f"0x{h:08X}",
            "dims": dims, "dt": float(meta["dt"]), "bytes": sizes, "total_bytes": int(sum(sizes.values())),
            "factors": _factor_summary(products), "generator_version": GENERATOR_VERSION}


def _render_rom(dims: dict, a: dict, meta: dict, source: str, name: str | None) -> tuple[str, dict]:
    h = model_hash(dims, a, "rom_mpc")
    u_units, y_units, _ = _units(meta)
    nu, ny, nx, ti, nh, qn, qm, m = (dims[k] for k in ROM_DIM_KEYS)
    L = _top_comment(meta, source, name)
    L += [
        "#ifndef SL_MODEL_HEADER_GUARD",
        "#define SL_MODEL_HEADER_GUARD",
        f'#define SL_MODEL_GENERATOR_VERSION "{GENERATOR_VERSION}"',
        "#define SL_MODEL_KIND_DEEPC 1u      /* matches the DBC's MODEL_INFO.KIND value table (DEEPC = 1, "
        "ROM_MPC = 2) */",
        "#define SL_MODEL_KIND_ROM_MPC 2u",
        "#define SL_MODEL_KIND SL_MODEL_KIND_ROM_MPC",
        f"#define SL_MODEL_HASH 0x{h:08X}u   /* FNV-1a 32-bit over the little-endian bytes of: the dimension "
        "macros' values as uint32 in the order NU, NY, NX, T_INI, HORIZON, QP_N, QP_M, NU_PHYS, then every array "
        "below as float32 in the order listed */",
        f"#define SL_MODEL_NU {nu}u              /* independent inputs v (the QP's inputs per step) */",
        f"#define SL_MODEL_NU_PHYS {m}u         /* physical inputs u = u_op + T v */",
        f"#define SL_MODEL_NY {ny}u              /* outputs p */",
        f"#define SL_MODEL_NX {nx}u              /* model state n (observer) */",
        f"#define SL_MODEL_T_INI {ti}u           /* no past window (ROM-MPC has a state) */",
        f"#define SL_MODEL_HORIZON {nh}u",
        f"#define SL_MODEL_DT_S {format_float(meta['dt'])}",
        "#define SL_MODEL_NZ_INI 0u",
        f"#define SL_QP_N {qn}u                 /* = HORIZON * NU (independent inputs over the horizon) */",
        f"#define SL_QP_M {qm}u                 /* rate-limit rows (0 when there is no rate limit) */",
        f"#define SL_MODEL_U_UNITS {_c_string(u_units)}",
        f"#define SL_MODEL_Y_UNITS {_c_string(y_units)}",
        "#if defined(__AVR__)",
        "#include <avr/pgmspace.h>",
        "#define SL_MODEL_CONST const PROGMEM",
        "#define SL_MODEL_RD(arr, i) pgm_read_float(&(arr)[(i)]) /* element i of a model array */",
        "#else",
        "#define SL_MODEL_CONST const",
        "#define SL_MODEL_RD(arr, i) ((arr)[(i)])",
        "#endif",
        "/* QP solved every predictive step (ROM-MPC condensed in the independent inputs; see",
        " * host/control/rom_mpc.py and host/codegen/header.py):",
        " *   minimise 1/2 V^T H V + q^T V,  q = F_x x_hat + F_ref (y_ref - y_op tiled) + F_p v_prev",
        " *   V = v(t) .. v(t+N-1), time-major (N*NU); u(t) = u_op + T v(t) is applied",
        " *   x_hat (NX): the observer's estimate of x(t); y_ref = y_ref(t+1) .. y_ref(t+N), time-major (N*NY)",
        " *   v_prev (NU) = T^+ (u_prev - u_op), T^+ = (T^T T)^-1 T^T (u_prev: the input applied at t-1)",
        " *   box:  v_min <= v(t+i) <= v_max for every i",
        " *   rate: A_con V in [-dv_max, dv_max] per row, the first NU rows shifted by +v_prev",
        " *         (A_con row i*NU+j is v_j(t+i) - v_j(t+i-1)); dv_max 1e30f: no limit",
        " * Observer (predictor form), after the step with u(t) applied and y(t) measured:",
        " *   x_hat(t+1) = A x_hat + B (u - u_op) + L (y - y_op - C x_hat - D (u - u_op)) */",
    ]
    notes = {"A": "row-major (NX x NX)", "B": "row-major (NX x NU_PHYS)", "C": "row-major (NY x NX)",
             "D": "row-major (NY x NU_PHYS)", "L": "row-major (NX x NY), observer gain",
             "T": "row-major (NU_PHYS x NU), input map u = u_op + T v", "u_op": "operating point of u",
             "y_op": "operating point of y", "H": "row-major, symmetric positive definite",
             "F_x": "row-major (QP_N x NX)", "F_ref": "row-major (QP_N x HORIZON NY)",
             "F_p": "row-major (QP_N x NU)", "A_con": "row-major (QP_M x QP_N)", "v_min": "", "v_max": "",
             "dv_max": "large (1e30f) when unbounded"}
    sizes = {"A": "SL_MODEL_NX * SL_MODEL_NX", "B": "SL_MODEL_NX * SL_MODEL_NU_PHYS",
             "C": "SL_MODEL_NY * SL_MODEL_NX", "D": "SL_MODEL_NY * SL_MODEL_NU_PHYS",
             "L": "SL_MODEL_NX * SL_MODEL_NY", "T": "SL_MODEL_NU_PHYS * SL_MODEL_NU", "u_op": "SL_MODEL_NU_PHYS",
             "y_op": "SL_MODEL_NY", "H": "SL_QP_N * SL_QP_N", "F_x": "SL_QP_N * SL_MODEL_NX",
             "F_ref": "SL_QP_N * SL_MODEL_HORIZON * SL_MODEL_NY", "F_p": "SL_QP_N * SL_MODEL_NU",
             "A_con": "SL_QP_M * SL_QP_N", "v_min": "SL_MODEL_NU", "v_max": "SL_MODEL_NU", "dv_max": "SL_MODEL_NU"}
    for k in ROM_CONTRACT_ARRAYS:
        if k == "A_con" and qm == 0:
            continue
        L += _array_lines(k, sizes[k], a[k], notes[k])
    products = qp_setup_products(dims, a)
    L += _factor_lines(products)
    L.append("#endif")
    return "\n".join(L) + "\n", _summary(meta, dims, a, h, products)


def render_header(artifact: dict, source: str, name: str | None = None) -> tuple[str, dict]:
    """The header text and a summary (hash, dims, bytes per array in float32, total).

    ``source`` is the artifact's file name for the first comment line; ``name`` an optional model
    name for the comment (the C names are fixed by the contract).
    """
    dims, a = validate_artifact(artifact)
    meta = artifact["meta"]
    if meta["kind"] == "rom_mpc":
        return _render_rom(dims, a, meta, source, name)
    hk = hash_kind(meta)
    inc = hk == "deepc_inc"
    h = model_hash(dims, a, hk)
    u_units, y_units, _ = _units(meta)
    L = _top_comment(meta, source, name)
    kind_macro = "SL_MODEL_KIND_DEEPC" if meta["kind"] == "deepc" else "SL_MODEL_KIND_ROM_MPC"
    nu, ny, nx, ti, nh, qn, qm = (dims[k] for k in DIM_KEYS)
    L += [
        "#ifndef SL_MODEL_HEADER_GUARD",
        "#define SL_MODEL_HEADER_GUARD",
        f'#define SL_MODEL_GENERATOR_VERSION "{GENERATOR_VERSION}"',
        "#define SL_MODEL_KIND_DEEPC 1u      /* matches the DBC's MODEL_INFO.KIND value table (DEEPC = 1, "
        "ROM_MPC = 2) */",
        "#define SL_MODEL_KIND_ROM_MPC 2u",
        f"#define SL_MODEL_KIND {kind_macro}",
        f"#define SL_MODEL_HASH 0x{h:08X}u   /* FNV-1a 32-bit over the little-endian bytes of: the dimension "
        "macros' values as uint32 in the order NU, NY, NX, T_INI, HORIZON, QP_N, QP_M, "
        f"{'DEEPC_INCREMENTAL, ' if inc else ''}then every array below as float32 in the order listed */",
        f"#define SL_MODEL_NU {nu}u              /* inputs m */",
        f"#define SL_MODEL_NY {ny}u              /* outputs p */",
        f"#define SL_MODEL_NX {nx}u              /* model state (0 for DeePC) */",
        f"#define SL_MODEL_T_INI {ti}u",
        f"#define SL_MODEL_HORIZON {nh}u",
        f"#define SL_MODEL_DT_S {format_float(meta['dt'])}",
        "#define SL_MODEL_NZ_INI (SL_MODEL_T_INI * (SL_MODEL_NU + SL_MODEL_NY))",
        f"#define SL_QP_N {qn}u                 /* = HORIZON * NU (independent inputs) */",
        f"#define SL_QP_M {qm}u                 /* rate-limit rows (0 when there is no rate limit) */",
        f"#define SL_MODEL_U_UNITS {_c_string(u_units)}",
        f"#define SL_MODEL_Y_UNITS {_c_string(y_units)}",
    ]
    if inc:
        L.append("#define SL_MODEL_DEEPC_INCREMENTAL 1u /* offset-free DeePC: z_ini holds increments, q has "
                 "F_prev u_prev (below) */")
    L += [
        "#if defined(__AVR__)",
        "#include <avr/pgmspace.h>",
        "#define SL_MODEL_CONST const PROGMEM",
        "#else",
        "#define SL_MODEL_CONST const",
        "#endif",
    ]
    if inc:
        L += [
            "/* QP solved every predictive step (offset-free DeePC condensed; see host/control/deepc.py,",
            " * IncrementalDeePC): the paper's DeePC on the increments du(k) = u(k) - u(k-1), dy(k) = y(k) - y(k-1),",
            " * posed in the absolute inputs U:",
            " *   minimise 1/2 U^T H U + q^T U,  q = F_ini z_ini + F_ref (y_ref - y(t-1) tiled) + F_prev u_prev",
            " *   z_ini = [du_ini; dy_ini]: du(t-T_ini) .. du(t-1) stacked time-major (T_ini*NU), then",
            " *           dy(t-T_ini) .. dy(t-1) (T_ini*NY): T_ini + 1 past samples",
            " *   y_ref = y_ref(t) .. y_ref(t+N-1), time-major (N*NY); u_prev = u(t-1)",
            " *   U = u(t) .. u(t+N-1), time-major (N*NU); u(t) is applied",
            " *   box:  u_min <= u(t+i) <= u_max for every i",
            " *   rate: A_con U in [-du_max, du_max] per row, the first NU rows shifted by +u_prev */",
        ]
    else:
        L += [
            "/* QP solved every predictive step (DeePC condensed; see host/control/deepc.py):",
            " *   minimise 1/2 U^T H U + q^T U,  q = F_ini z_ini + F_ref y_ref",
            " *   z_ini = [u_ini; y_ini]: u_ini = u(t-T_ini) .. u(t-1) stacked time-major (T_ini*NU), then",
            " *           y_ini = y(t-T_ini) .. y(t-1) stacked time-major (T_ini*NY)",
            " *   y_ref = y_ref(t) .. y_ref(t+N-1), time-major (N*NY)",
            " *   U = u(t) .. u(t+N-1), time-major (N*NU); u(t) is applied",
            " *   box:  u_min <= u(t+i) <= u_max for every i",
            " *   rate: A_con U in [-du_max, du_max] per row, the first NU rows shifted by +u_prev",
            " *         (A_con row i*NU+j is u_j(t+i) - u_j(t+i-1); u(t-1) = u_prev enters only through the shift) */",
        ]
    L += _array_lines("H", "SL_QP_N * SL_QP_N", a["H"], "row-major, symmetric positive definite")
    L += _array_lines("F_ini", "SL_QP_N * SL_MODEL_NZ_INI", a["F_ini"], "row-major")
    L += _array_lines("F_ref", "SL_QP_N * SL_MODEL_HORIZON * SL_MODEL_NY", a["F_ref"], "row-major")
    if inc:
        L += _array_lines("F_prev", "SL_QP_N * SL_MODEL_NU", a["F_prev"], "row-major")
    if qm > 0:
        L += _array_lines("A_con", "SL_QP_M * SL_QP_N", a["A_con"], "row-major")
    L += _array_lines("u_min", "SL_MODEL_NU", a["u_min"], "")
    L += _array_lines("u_max", "SL_MODEL_NU", a["u_max"], "")
    L += _array_lines("du_max", "SL_MODEL_NU", a["du_max"], "large (1e30f) when unbounded")
    products = qp_setup_products(dims, a)
    L += _factor_lines(products)
    L.append("#endif")
    return "\n".join(L) + "\n", _summary(meta, dims, a, h, products)


def write_header(artifact: dict, out: str | Path, source: str, name: str | None = None) -> dict:
    """Render and write the header atomically (temporary file + os.replace); returns the summary
    with ``header`` (the path) added. Nothing is written when the artifact is refused."""
    text, summary = render_header(artifact, source, name)
    out = atomic_write_text(out, text, encoding="ascii", newline="\n")
    summary["header"] = str(out)
    return summary


# ------------------------------------------------------------------------------ reading back

_ARRAY_RE = re.compile(r"static\s+SL_MODEL_CONST\s+float\s+sl_model_(\w+)\s*\[[^\]]*\]\s*=\s*\{(.*?)\};", re.S)
_MACRO_RE = re.compile(r"^#define[ \t]+(\w+)(?:[ \t]+(.*?))?[ \t]*(?:/\*.*)?$", re.M)


def _parse_all_arrays(text: str) -> dict:
    out = {}
    for name, body in _ARRAY_RE.findall(text):
        body = re.sub(r"/\*.*?\*/", "", body, flags=re.S)
        vals = [v.strip() for v in body.split(",") if v.strip()]
        out[name] = np.array([float(v.rstrip("fF")) for v in vals], dtype=np.float32)
    return out


def parse_header_arrays(text: str) -> dict:
    """The model's float arrays of a generated header (the contract's, not the QP's setup products
    sl_model_qp_*: :func:`parse_header_factors`), as flat float32 arrays (for tests and --check)."""
    return {k: v for k, v in _parse_all_arrays(text).items() if not k.startswith("qp_")}


def parse_header_factors(text: str) -> dict:
    """The QP's setup products of a generated header (sl_model_qp_L, _G, _LH, _habs) as flat
    float32 arrays under the names L, G, LH, habs (empty when the header has none)."""
    return {k[3:]: v for k, v in _parse_all_arrays(text).items() if k.startswith("qp_")}


def parse_header_macros(text: str) -> dict:
    """``#define NAME VALUE`` pairs of a generated header (values as text, comments removed)."""
    return {k: v for k, v in _MACRO_RE.findall(text)}
