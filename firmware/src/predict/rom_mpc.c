/* ROM-MPC, condensed: the observer's estimate, the QP's vectors from the model header's maps,
 * one solve per step with a shifted warm start, and a held safe input on failure. See rom_mpc.h.
 *
 * Shapes (model header): NU independent inputs v, NUP = NU_PHYS physical inputs u, NY outputs,
 * NX states, N = HORIZON, n = SL_QP_N = N NU variables V = v(t) .. v(t+N-1), m = SL_QP_M rate
 * rows (N NU, or 0). Every model array is read through SL_MODEL_RD (PROGMEM on the AVR).
 *   A (NX x NX), B (NX x NUP), C (NY x NX), D (NY x NUP), L (NX x NY)   observer
 *   T (NUP x NU), u_op (NUP), y_op (NY)                                 input map, operating point
 *   H (n x n), F_x (n x NX), F_ref (n x N NY), F_p (n x NU)             cost
 *   A_con (m x n) (row i NU + j: v_j(t+i) - v_j(t+i-1)), v_min, v_max, dv_max (NU)
 */
#include "rom_mpc.h"

#if !defined(SL_ROM_MPC_ENABLED)

bool sl_rom_mpc_available(void) { return false; }

#else /* a ROM-MPC model header */

#include <math.h>
#include <string.h>

#include "../core/sl_assert.h"
#include "../models/avr_refusal.h" /* the ATmega2560 refuses predictive models (measured there) */

#if !defined(SL_MODEL_RD)
#define SL_MODEL_RD(arr, i) ((arr)[(i)]) /* a header without the accessor: plain memory */
#endif

#define ROM_MAGIC 0x524F4D31u /* "ROM1" */

#define RM_NU ((size_t)SL_MODEL_NU)
#define RM_NUP ((size_t)SL_MODEL_NU_PHYS)
#define RM_NY ((size_t)SL_MODEL_NY)
#define RM_NX ((size_t)SL_MODEL_NX)
#define RM_N ((size_t)SL_MODEL_HORIZON)
#define RM_NREF ((size_t)(SL_MODEL_HORIZON * SL_MODEL_NY))
#define RM_QN ((size_t)SL_QP_N)
#define RM_QM ((size_t)SL_QP_M)
#define RM_NTRI ((size_t)SL_QP_NTRI)

/* The QP's setup products from the header (SL_MODEL_QP_FACTORS: host/codegen/header.py writes L,
 * and with SL_MODEL_QP_HAS_G also G, LH, habs, computed offline in float64): the QP is set up on
 * them (sl_qp_setup_factored; nothing O(n^3) at init, no factor arrays in the workspace when the
 * header sets SL_QP_RAM_FACTORS 0), with the header's rho and sigma. Not on the AVR: there the
 * header's arrays are in PROGMEM, which qp.c's plain pointers cannot read, so init copies H and
 * A_con to RAM and sl_qp_setup computes the factor there, as for a header without factors. */
#include "model_factors.h"
#define RM_FACTORS SL_MODEL_FACTORS_USED
#define RM_FACTORS_G SL_MODEL_FACTORS_G

SL_STATIC_ASSERT(SL_MODEL_NU >= 1 && SL_MODEL_NU_PHYS >= SL_MODEL_NU && SL_MODEL_NY >= 1 &&
                     SL_MODEL_NX >= 1 && SL_MODEL_HORIZON >= 1 && SL_MODEL_T_INI == 0,
                 rom_mpc_dims);
SL_STATIC_ASSERT(SL_QP_N == SL_MODEL_HORIZON * SL_MODEL_NU, rom_mpc_qp_n_is_horizon_times_nu);
SL_STATIC_ASSERT(SL_QP_M == 0 || SL_QP_M == SL_QP_N, rom_mpc_qp_m_is_rate_rows_or_zero);
/* size_t is 16 bits on small targets: keep the largest map's index small. */
SL_STATIC_ASSERT((long)SL_QP_N * (long)(SL_MODEL_HORIZON * SL_MODEL_NY) <= 32767L &&
                     (long)SL_QP_N * (long)SL_QP_N <= 32767L &&
                     (long)SL_MODEL_NX * (long)SL_MODEL_NX <= 32767L,
                 rom_mpc_maps_fit_16bit_index);

bool sl_rom_mpc_available(void) { return true; }

static float rm_clampf(float v, float lo, float hi) { return (v < lo) ? lo : ((v > hi) ? hi : v); }
static bool rm_finite_all(const float *v, size_t len)
{
    size_t i;
    for (i = 0; i < len; ++i) {
        if (!isfinite(v[i])) {
            return false;
        }
    }
    return true;
}

/* ------------------------------------------------------------------------ model hash -- */

static uint32_t rm_fnv_byte(uint32_t h, uint8_t b) { return (h ^ (uint32_t)b) * 16777619u; }
static uint32_t rm_fnv_u32(uint32_t h, uint32_t v)
{
    h = rm_fnv_byte(h, (uint8_t)(v & 0xFFu));
    h = rm_fnv_byte(h, (uint8_t)((v >> 8) & 0xFFu));
    h = rm_fnv_byte(h, (uint8_t)((v >> 16) & 0xFFu));
    return rm_fnv_byte(h, (uint8_t)((v >> 24) & 0xFFu));
}
/* A model array of len floats (through the accessor: PROGMEM on the AVR). */
#define RM_FNV_ARRAY(h, arr, len)                                                                  \
    do {                                                                                           \
        size_t k_;                                                                                 \
        for (k_ = 0; k_ < (size_t)(len); ++k_) {                                                   \
            const float f_ = SL_MODEL_RD(arr, k_);                                                 \
            uint32_t bits_;                                                                        \
            memcpy(&bits_, &f_, sizeof bits_); /* IEEE binary32 on every target */                 \
            (h) = rm_fnv_u32((h), bits_);                                                          \
        }                                                                                          \
    } while (0)

uint32_t sl_rom_mpc_model_hash(void)
{
    uint32_t h = 2166136261u;
    h = rm_fnv_u32(h, (uint32_t)SL_MODEL_NU);
    h = rm_fnv_u32(h, (uint32_t)SL_MODEL_NY);
    h = rm_fnv_u32(h, (uint32_t)SL_MODEL_NX);
    h = rm_fnv_u32(h, (uint32_t)SL_MODEL_T_INI);
    h = rm_fnv_u32(h, (uint32_t)SL_MODEL_HORIZON);
    h = rm_fnv_u32(h, (uint32_t)SL_QP_N);
    h = rm_fnv_u32(h, (uint32_t)SL_QP_M);
    h = rm_fnv_u32(h, (uint32_t)SL_MODEL_NU_PHYS);
    RM_FNV_ARRAY(h, sl_model_A, RM_NX * RM_NX);
    RM_FNV_ARRAY(h, sl_model_B, RM_NX * RM_NUP);
    RM_FNV_ARRAY(h, sl_model_C, RM_NY * RM_NX);
    RM_FNV_ARRAY(h, sl_model_D, RM_NY * RM_NUP);
    RM_FNV_ARRAY(h, sl_model_L, RM_NX * RM_NY);
    RM_FNV_ARRAY(h, sl_model_T, RM_NUP * RM_NU);
    RM_FNV_ARRAY(h, sl_model_u_op, RM_NUP);
    RM_FNV_ARRAY(h, sl_model_y_op, RM_NY);
    RM_FNV_ARRAY(h, sl_model_H, RM_QN * RM_QN);
    RM_FNV_ARRAY(h, sl_model_F_x, RM_QN * RM_NX);
    RM_FNV_ARRAY(h, sl_model_F_ref, RM_QN * RM_NREF);
    RM_FNV_ARRAY(h, sl_model_F_p, RM_QN * RM_NU);
#if SL_QP_M > 0
    RM_FNV_ARRAY(h, sl_model_A_con, RM_QM * RM_QN);
#endif
    RM_FNV_ARRAY(h, sl_model_v_min, RM_NU);
    RM_FNV_ARRAY(h, sl_model_v_max, RM_NU);
    RM_FNV_ARRAY(h, sl_model_dv_max, RM_NU);
    return h;
}

#if RM_FACTORS
/* SL_MODEL_QP_FACTORS_HASH as host/codegen/header.py defines it: FNV-1a 32-bit over rho, sigma,
 * then qp_L, qp_G, qp_LH, qp_habs (those present) as float32, little-endian. O(n^2), once. */
static uint32_t rm_factors_hash(void)
{
    static const float rs[2] = {SL_MODEL_QP_RHO, SL_MODEL_QP_SIGMA};
    uint32_t h = 2166136261u;
    size_t k;
    for (k = 0; k < 2u; ++k) {
        uint32_t bits;
        memcpy(&bits, &rs[k], sizeof bits);
        h = rm_fnv_u32(h, bits);
    }
    RM_FNV_ARRAY(h, sl_model_qp_L, RM_NTRI);
#if defined(SL_MODEL_QP_HAS_G) && SL_MODEL_QP_HAS_G
    RM_FNV_ARRAY(h, sl_model_qp_G, RM_QN * RM_QN);
    RM_FNV_ARRAY(h, sl_model_qp_LH, RM_NTRI);
    RM_FNV_ARRAY(h, sl_model_qp_habs, RM_QN);
#endif
    return h;
}
#endif

/* ------------------------------------------------------------------------------ setup -- */

void sl_rom_mpc_settings_default(sl_rom_mpc_settings_t *settings)
{
    if (settings == NULL) {
        return;
    }
    sl_qp_settings_default(&settings->qp);
    /* No data scaling in qp.c: rho from H's spectrum, as for DeePC (qp.h's sl_qp_rho_rule;
     * sl_model_H is in PROGMEM on the AVR). */
#if defined(SL_MODEL_QP_FACTORS) && SL_MODEL_QP_FACTORS
    settings->qp.rho = SL_MODEL_QP_RHO; /* the same rule, applied by codegen: in the factor */
    settings->qp.sigma = SL_MODEL_QP_SIGMA;
#elif defined(__AVR__)
    settings->qp.rho = sl_qp_rho_rule(sl_model_H, (size_t)RM_QN, true);
#else
    settings->qp.rho = sl_qp_rho_rule(sl_model_H, (size_t)RM_QN, false);
#endif
    settings->qp.eps_abs = 1.0e-5f;
    settings->qp.eps_rel = 1.0e-5f;
    settings->qp.max_iter = 1000u;
    settings->shift_warm_start = true;
}

#define RM_CHECK_FINITE(arr, len)                                                                  \
    do {                                                                                           \
        size_t k_;                                                                                 \
        for (k_ = 0; k_ < (size_t)(len); ++k_) {                                                   \
            if (!isfinite(SL_MODEL_RD(arr, k_))) {                                                 \
                return SL_ERR_NONFINITE;                                                           \
            }                                                                                      \
        }                                                                                          \
    } while (0)

static sl_err_t rom_check_model(void)
{
    size_t j;
    size_t k;
    RM_CHECK_FINITE(sl_model_A, RM_NX * RM_NX);
    RM_CHECK_FINITE(sl_model_B, RM_NX * RM_NUP);
    RM_CHECK_FINITE(sl_model_C, RM_NY * RM_NX);
    RM_CHECK_FINITE(sl_model_D, RM_NY * RM_NUP);
    RM_CHECK_FINITE(sl_model_L, RM_NX * RM_NY);
    RM_CHECK_FINITE(sl_model_T, RM_NUP * RM_NU);
    RM_CHECK_FINITE(sl_model_u_op, RM_NUP);
    RM_CHECK_FINITE(sl_model_y_op, RM_NY);
    RM_CHECK_FINITE(sl_model_F_x, RM_QN * RM_NX);
    RM_CHECK_FINITE(sl_model_F_ref, RM_QN * RM_NREF);
    RM_CHECK_FINITE(sl_model_F_p, RM_QN * RM_NU);
    RM_CHECK_FINITE(sl_model_v_min, RM_NU);
    RM_CHECK_FINITE(sl_model_v_max, RM_NU);
    for (j = 0; j < RM_NU; ++j) {
        const float d = SL_MODEL_RD(sl_model_dv_max, j);
        if (isnan(d)) {
            return SL_ERR_NONFINITE;
        }
        if (SL_MODEL_RD(sl_model_v_min, j) > SL_MODEL_RD(sl_model_v_max, j) || !(d >= 0.0f)) {
            return SL_ERR_RANGE;
        }
    }
    /* T: every row a single +-1 entry (the box on v is then the box on u). */
    for (j = 0; j < RM_NUP; ++j) {
        size_t nz = 0u;
        for (k = 0; k < RM_NU; ++k) {
            const float t = SL_MODEL_RD(sl_model_T, j * RM_NU + k);
            if (t != 0.0f) {
                if (t != 1.0f && t != -1.0f) {
                    return SL_ERR_RANGE;
                }
                ++nz;
            }
        }
        if (nz != 1u) {
            return SL_ERR_RANGE;
        }
    }
    if (sl_rom_mpc_model_hash() != (uint32_t)SL_MODEL_HASH) {
        return SL_ERR_RANGE;
    }
#if RM_FACTORS
    if (rm_factors_hash() != (uint32_t)SL_MODEL_QP_FACTORS_HASH) {
        return SL_ERR_RANGE; /* the setup products were edited after codegen */
    }
#endif
    return SL_OK;
}

void sl_rom_mpc_reset(sl_rom_mpc_workspace_t *ws)
{
    if (ws == NULL) {
        return;
    }
    memset(ws->x_hat, 0, sizeof ws->x_hat);
    memset(ws->u_safe, 0, sizeof ws->u_safe);
    ws->have_safe = false;
    ws->have_shift = false;
    if (ws->magic == ROM_MAGIC) {
        sl_qp_reset_iterate(&ws->qp);
    }
}

sl_err_t sl_rom_mpc_init(sl_rom_mpc_workspace_t *ws, const sl_rom_mpc_settings_t *settings)
{
    sl_err_t err;
    size_t i;
    const float *H;
    const float *A = NULL;
    sl_rom_mpc_settings_t st;
#if RM_FACTORS
    sl_qp_factors_t f;
#endif
    if (ws == NULL || settings == NULL) {
        return SL_ERR_NULL;
    }
    ws->magic = 0u;
    err = rom_check_model();
    if (err != SL_OK) {
        return err;
    }
#if defined(__AVR__)
    /* qp.c reads H and A through plain pointers: give it RAM copies of the PROGMEM arrays (the
     * measurement build only, SL_AVR_MEASURE_ONLY: the AVR image refuses predictive models). */
    for (i = 0; i < RM_QN * RM_QN; ++i) {
        ws->H_ram[i] = SL_MODEL_RD(sl_model_H, i);
    }
    H = ws->H_ram;
#if SL_QP_M > 0
    for (i = 0; i < RM_QM * RM_QN; ++i) {
        ws->A_ram[i] = SL_MODEL_RD(sl_model_A_con, i);
    }
    A = ws->A_ram;
#endif
#else
    H = sl_model_H;
#if SL_QP_M > 0
    A = sl_model_A_con;
#endif
#endif
    st = *settings;
#if RM_FACTORS
    sl_model_qp_factors(&f, &st.qp); /* rho and sigma: the header's (they are in the factor) */
    err = sl_qp_setup_factored(&ws->qp, H, A, (uint32_t)SL_QP_N, (uint32_t)SL_QP_M, &st.qp, &f);
#else
    err = sl_qp_setup(&ws->qp, H, A, (uint32_t)SL_QP_N, (uint32_t)SL_QP_M, &st.qp);
#endif
    if (err != SL_OK) {
        return err;
    }
    ws->settings = st;
    /* The box is the model's, the same every step. */
    for (i = 0; i < RM_QN; ++i) {
        ws->lb[i] = SL_MODEL_RD(sl_model_v_min, i % RM_NU);
        ws->ub[i] = SL_MODEL_RD(sl_model_v_max, i % RM_NU);
    }
    memset(&ws->sol, 0, sizeof ws->sol);
    memset(ws->v_prev, 0, sizeof ws->v_prev);
    memset(ws->x_next, 0, sizeof ws->x_next);
    ws->magic = ROM_MAGIC;
    sl_rom_mpc_reset(ws);
    return SL_OK;
}

sl_err_t sl_rom_mpc_update_settings(sl_rom_mpc_workspace_t *ws, const sl_rom_mpc_settings_t *settings)
{
    sl_err_t err;
    if (ws == NULL || settings == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != ROM_MAGIC) {
        return SL_ERR_STATE;
    }
    err = sl_qp_update_settings(&ws->qp, &settings->qp);
    if (err == SL_OK) {
        ws->settings = *settings;
    }
    return err;
}

/* ------------------------------------------------------------------- input map -- */

/* v (NU) = T^+ du (du = u - u_op, NUP): the mean of T[j][k] du_j over the inputs j sharing v_k
 * (T's rows are single +-1 entries, so T^T T is diagonal with those counts). */
static void rom_v_of_u(const float *u, float *v)
{
    size_t j;
    size_t k;
    for (k = 0; k < RM_NU; ++k) {
        float s = 0.0f;
        float cnt = 0.0f;
        for (j = 0; j < RM_NUP; ++j) {
            const float t = SL_MODEL_RD(sl_model_T, j * RM_NU + k);
            if (t != 0.0f) {
                s += t * (u[j] - SL_MODEL_RD(sl_model_u_op, j));
                cnt += 1.0f;
            }
        }
        v[k] = (cnt > 0.0f) ? s / cnt : 0.0f;
    }
}

/* u (NUP) = u_op + T v, v (NU) clamped to the box first. */
static void rom_u_of_v(const float *v, float *u)
{
    size_t j;
    size_t k;
    for (j = 0; j < RM_NUP; ++j) {
        float s = SL_MODEL_RD(sl_model_u_op, j);
        for (k = 0; k < RM_NU; ++k) {
            const float t = SL_MODEL_RD(sl_model_T, j * RM_NU + k);
            if (t != 0.0f) {
                s += t * rm_clampf(v[k], SL_MODEL_RD(sl_model_v_min, k), SL_MODEL_RD(sl_model_v_max, k));
            }
        }
        u[j] = s;
    }
}

/* ---------------------------------------------------------------------- QP vectors -- */

/* Linear term: q (n) = F_x x_hat (n x NX, NX) + F_ref y_dev (n x N NY, N NY) + F_p v_prev
 * (n x NU, NU). */
static void rom_linear_cost(const float *x_hat, const float *y_dev, const float *v_prev, float *q)
{
    size_t i;
    size_t k;
    for (i = 0; i < RM_QN; ++i) {
        float s = 0.0f;
        for (k = 0; k < RM_NX; ++k) {
            s += SL_MODEL_RD(sl_model_F_x, i * RM_NX + k) * x_hat[k];
        }
        for (k = 0; k < RM_NREF; ++k) {
            s += SL_MODEL_RD(sl_model_F_ref, i * RM_NREF + k) * y_dev[k];
        }
        for (k = 0; k < RM_NU; ++k) {
            s += SL_MODEL_RD(sl_model_F_p, i * RM_NU + k) * v_prev[k];
        }
        q[i] = s;
    }
}

/* Rate rows' bounds: l, u (m) = -+dv_max tiled, rows 0..NU-1 shifted by +v_prev (NU).
 * An unbounded rate (dv_max >= SL_QP_INFTY) gives infinite bounds. */
static void rom_rate_bounds(sl_rom_mpc_workspace_t *ws)
{
#if SL_QP_M == 0
    (void)ws; /* no rate limit: no rate rows */
#else
    float d[RM_NU];
    size_t j;
    for (j = 0; j < RM_NU; ++j) {
        d[j] = SL_MODEL_RD(sl_model_dv_max, j); /* from PROGMEM on the AVR */
    }
    sl_qp_rate_bounds(ws->l, ws->u, RM_QM, RM_NU, d, ws->v_prev);
#endif
}

/* The last safe input into u_out (NUP): the previous u_out, else u_prev projected on the box
 * (u_op + T clamp(T^+ (u_prev - u_op))), else u_op + T clamp(0) when u_prev is not finite. */
static void rom_hold(const sl_rom_mpc_workspace_t *ws, const float *u_prev, float *u_out)
{
    size_t j;
    float v[SL_MODEL_NU];
    if (ws->have_safe) {
        for (j = 0; j < RM_NUP; ++j) {
            u_out[j] = ws->u_safe[j];
        }
        return;
    }
    if (u_prev != NULL && rm_finite_all(u_prev, RM_NUP)) {
        rom_v_of_u(u_prev, v);
    } else {
        memset(v, 0, sizeof v);
    }
    rom_u_of_v(v, u_out);
}

/* ----------------------------------------------------------------------------- step -- */

static void rom_info_refused(sl_rom_mpc_info_t *info)
{
    if (info != NULL) {
        memset(&info->qp, 0, sizeof info->qp);
        info->qp.status = SL_QP_UNSOLVED;
        info->qp.prim_res = INFINITY;
        info->qp.dual_res = INFINITY;
        info->held = true;
    }
}

sl_err_t sl_rom_mpc_step(sl_rom_mpc_workspace_t *ws, const float *y_ref, const float *u_prev,
                         float *u_out, sl_rom_mpc_info_t *info)
{
    sl_qp_info_t qi;
    sl_err_t err;
    size_t i;

    rom_info_refused(info);
    if (ws == NULL || y_ref == NULL || u_prev == NULL || u_out == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != ROM_MAGIC) {
        return SL_ERR_STATE;
    }
    if (!rm_finite_all(y_ref, RM_NREF) || !rm_finite_all(u_prev, RM_NUP) ||
        !rm_finite_all(ws->x_hat, RM_NX)) {
        rom_hold(ws, u_prev, u_out);
        return SL_ERR_NONFINITE;
    }

    for (i = 0; i < RM_NREF; ++i) {
        ws->y_dev[i] = y_ref[i] - SL_MODEL_RD(sl_model_y_op, i % RM_NY);
    }
    rom_v_of_u(u_prev, ws->v_prev);
    rom_linear_cost(ws->x_hat, ws->y_dev, ws->v_prev, ws->q);
    rom_rate_bounds(ws);
    if (ws->settings.shift_warm_start && ws->settings.qp.warm_start && ws->have_shift) {
        /* the previous solution shifted one step (v(t+1..t+N-1), the last block repeated) */
        if (sl_qp_warm_start_shifted(&ws->qp, &ws->sol, RM_NU) != SL_OK) {
            sl_qp_reset_iterate(&ws->qp);
        }
    }
    err = sl_qp_solve(&ws->qp, ws->q, ws->l, ws->u, ws->lb, ws->ub, &ws->sol, &qi);
    if (info != NULL) {
        info->qp = qi;
    }
    if (err != SL_OK) {
        ws->have_shift = false;
        rom_hold(ws, u_prev, u_out);
        return err;
    }
    ws->have_shift = qi.status != SL_QP_UNSOLVED && qi.status != SL_QP_PRIMAL_INFEASIBLE &&
                     qi.status != SL_QP_DUAL_INFEASIBLE;
    if (qi.status != SL_QP_SOLVED) {
        rom_hold(ws, u_prev, u_out);
        return SL_OK;
    }
    rom_u_of_v(ws->sol.z, u_out); /* v(t) = the first NU entries, clamped to the box */
    for (i = 0; i < RM_NUP; ++i) {
        ws->u_safe[i] = u_out[i];
    }
    ws->have_safe = true;
    if (info != NULL) {
        info->held = false;
    }
    return SL_OK;
}

/* -------------------------------------------------------------------------- observer -- */

sl_err_t sl_rom_mpc_observe(sl_rom_mpc_workspace_t *ws, const float *u_applied, const float *y_measured)
{
    size_t i;
    size_t k;
    float du[SL_MODEL_NU_PHYS];
    float innov[SL_MODEL_NY];
    if (ws == NULL || u_applied == NULL || y_measured == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != ROM_MAGIC) {
        return SL_ERR_STATE;
    }
    if (!rm_finite_all(u_applied, RM_NUP) || !rm_finite_all(y_measured, RM_NY)) {
        return SL_ERR_NONFINITE;
    }
    for (k = 0; k < RM_NUP; ++k) {
        du[k] = u_applied[k] - SL_MODEL_RD(sl_model_u_op, k);
    }
    /* innovation (NY) = y - y_op - C x_hat - D du */
    for (i = 0; i < RM_NY; ++i) {
        float s = y_measured[i] - SL_MODEL_RD(sl_model_y_op, i);
        for (k = 0; k < RM_NX; ++k) {
            s -= SL_MODEL_RD(sl_model_C, i * RM_NX + k) * ws->x_hat[k];
        }
        for (k = 0; k < RM_NUP; ++k) {
            s -= SL_MODEL_RD(sl_model_D, i * RM_NUP + k) * du[k];
        }
        innov[i] = s;
    }
    /* x_next (NX) = A x_hat + B du + L innov */
    for (i = 0; i < RM_NX; ++i) {
        float s = 0.0f;
        for (k = 0; k < RM_NX; ++k) {
            s += SL_MODEL_RD(sl_model_A, i * RM_NX + k) * ws->x_hat[k];
        }
        for (k = 0; k < RM_NUP; ++k) {
            s += SL_MODEL_RD(sl_model_B, i * RM_NUP + k) * du[k];
        }
        for (k = 0; k < RM_NY; ++k) {
            s += SL_MODEL_RD(sl_model_L, i * RM_NY + k) * innov[k];
        }
        ws->x_next[i] = s;
    }
    if (!rm_finite_all(ws->x_next, RM_NX)) {
        return SL_ERR_NONFINITE; /* overflow: the estimate stays as it was */
    }
    memcpy(ws->x_hat, ws->x_next, sizeof ws->x_hat);
    return SL_OK;
}

sl_err_t sl_rom_mpc_set_state(sl_rom_mpc_workspace_t *ws, const float *x)
{
    if (ws == NULL || x == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != ROM_MAGIC) {
        return SL_ERR_STATE;
    }
    if (!rm_finite_all(x, RM_NX)) {
        return SL_ERR_NONFINITE;
    }
    memcpy(ws->x_hat, x, sizeof ws->x_hat);
    return SL_OK;
}

const float *sl_rom_mpc_state(const sl_rom_mpc_workspace_t *ws)
{
    if (ws == NULL || ws->magic != ROM_MAGIC) {
        return NULL;
    }
    return ws->x_hat;
}

#endif /* SL_ROM_MPC_ENABLED */
