/* DeePC, condensed: past windows, the QP's vectors from the model header's maps, one solve per
 * step with a shifted warm start, and a held safe input on failure. See deepc.h.
 *
 * Shapes (model header): NU inputs, NY outputs, T_INI past samples, N = HORIZON,
 * n = SL_QP_N = N NU variables U = u(t) .. u(t+N-1), m = SL_QP_M rate rows (N NU, or 0).
 *   H      (n x n)              sl_model_H, row-major
 *   F_ini  (n x T_INI (NU+NY))  sl_model_F_ini
 *   F_ref  (n x N NY)           sl_model_F_ref
 *   A_con  (m x n)              sl_model_A_con (row i NU + j: u_j(t+i) - u_j(t+i-1))
 *   F_prev (n x NU)             sl_model_F_prev (offset-free DeePC only)
 */
#include "deepc.h"

#if !defined(SL_DEEPC_ENABLED)

bool sl_deepc_available(void) { return false; }

#else /* a DeePC model header */

#if defined(__AVR__)
#error "DeePC on the AVR is not supported: the model header puts H, F_ini, F_ref and A_con in PROGMEM, but qp.c and deepc.c read them through plain pointers, and RAM copies do not fit (about 48 kB for the paper's T_ini 30, N 45, against 8 kB of SRAM). Build the model for the STM32F405 or the host."
#endif

#include <math.h>
#include <string.h>

#include "../core/sl_assert.h"

#define DEEPC_MAGIC 0x44504331u /* "DPC1" */

#define DC_NU ((size_t)SL_MODEL_NU)
#define DC_NY ((size_t)SL_MODEL_NY)
#define DC_TINI ((size_t)SL_MODEL_T_INI)
#define DC_N ((size_t)SL_MODEL_HORIZON)
#define DC_NZ ((size_t)SL_MODEL_NZ_INI)
#define DC_NREF ((size_t)(SL_MODEL_HORIZON * SL_MODEL_NY))
#define DC_QN ((size_t)SL_QP_N)
#define DC_QM ((size_t)SL_QP_M)
#define DC_WIN ((size_t)SL_DEEPC_WINDOW)
#define DC_NTRI ((size_t)SL_QP_NTRI)

/* The QP's setup products from the header (SL_MODEL_QP_FACTORS: host/codegen/header.py writes L,
 * and with SL_MODEL_QP_HAS_G also G, LH, habs, computed offline in float64): the QP is set up on
 * them (sl_qp_setup_factored; nothing O(n^3) at init, no factor arrays in the workspace when the
 * header sets SL_QP_RAM_FACTORS 0), with the header's rho and sigma. A header without them: the
 * factor is computed at init (sl_qp_setup), as before. */
#include "model_factors.h"
#define DC_FACTORS SL_MODEL_FACTORS_USED
#define DC_FACTORS_G SL_MODEL_FACTORS_G

SL_STATIC_ASSERT(SL_MODEL_NU >= 1 && SL_MODEL_NY >= 1 && SL_MODEL_T_INI >= 1 &&
                     SL_MODEL_HORIZON >= 1,
                 deepc_dims_positive);
SL_STATIC_ASSERT(SL_QP_N == SL_MODEL_HORIZON * SL_MODEL_NU, deepc_qp_n_is_horizon_times_nu);
SL_STATIC_ASSERT(SL_QP_M == 0 || SL_QP_M == SL_QP_N, deepc_qp_m_is_rate_rows_or_zero);
SL_STATIC_ASSERT(SL_MODEL_NZ_INI == SL_MODEL_T_INI * (SL_MODEL_NU + SL_MODEL_NY), deepc_nz_ini);
/* size_t is 16 bits on small targets: keep the largest map's index small. */
SL_STATIC_ASSERT((long)SL_QP_N * (long)(SL_MODEL_NZ_INI) <= 32767L &&
                     (long)SL_QP_N * (long)(SL_MODEL_HORIZON * SL_MODEL_NY) <= 32767L,
                 deepc_maps_fit_16bit_index);

bool sl_deepc_available(void) { return true; }

static float dc_clampf(float v, float lo, float hi) { return (v < lo) ? lo : ((v > hi) ? hi : v); }
static bool dc_finite_all(const float *v, size_t len)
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

static uint32_t dc_fnv_byte(uint32_t h, uint8_t b) { return (h ^ (uint32_t)b) * 16777619u; }
static uint32_t dc_fnv_u32(uint32_t h, uint32_t v)
{
    h = dc_fnv_byte(h, (uint8_t)(v & 0xFFu));
    h = dc_fnv_byte(h, (uint8_t)((v >> 8) & 0xFFu));
    h = dc_fnv_byte(h, (uint8_t)((v >> 16) & 0xFFu));
    return dc_fnv_byte(h, (uint8_t)((v >> 24) & 0xFFu));
}
static uint32_t dc_fnv_floats(uint32_t h, const float *v, size_t len)
{
    size_t i;
    for (i = 0; i < len; ++i) {
        uint32_t bits;
        memcpy(&bits, &v[i], sizeof bits); /* IEEE binary32 on every target */
        h = dc_fnv_u32(h, bits);
    }
    return h;
}

uint32_t sl_deepc_model_hash(void)
{
    uint32_t h = 2166136261u;
    h = dc_fnv_u32(h, (uint32_t)SL_MODEL_NU);
    h = dc_fnv_u32(h, (uint32_t)SL_MODEL_NY);
    h = dc_fnv_u32(h, (uint32_t)SL_MODEL_NX);
    h = dc_fnv_u32(h, (uint32_t)SL_MODEL_T_INI);
    h = dc_fnv_u32(h, (uint32_t)SL_MODEL_HORIZON);
    h = dc_fnv_u32(h, (uint32_t)SL_QP_N);
    h = dc_fnv_u32(h, (uint32_t)SL_QP_M);
#if SL_DEEPC_INCREMENTAL
    h = dc_fnv_u32(h, 1u);
#endif
    h = dc_fnv_floats(h, sl_model_H, DC_QN * DC_QN);
    h = dc_fnv_floats(h, sl_model_F_ini, DC_QN * DC_NZ);
    h = dc_fnv_floats(h, sl_model_F_ref, DC_QN * DC_NREF);
#if SL_DEEPC_INCREMENTAL
    h = dc_fnv_floats(h, sl_model_F_prev, DC_QN * DC_NU);
#endif
#if SL_QP_M > 0
    h = dc_fnv_floats(h, sl_model_A_con, DC_QM * DC_QN);
#endif
    h = dc_fnv_floats(h, sl_model_u_min, DC_NU);
    h = dc_fnv_floats(h, sl_model_u_max, DC_NU);
    h = dc_fnv_floats(h, sl_model_du_max, DC_NU);
    return h;
}

#if DC_FACTORS
/* SL_MODEL_QP_FACTORS_HASH as host/codegen/header.py defines it: FNV-1a 32-bit over rho, sigma,
 * then qp_L, qp_G, qp_LH, qp_habs (those present) as float32, little-endian. O(n^2), once. */
static uint32_t dc_factors_hash(void)
{
    const float rs[2] = {SL_MODEL_QP_RHO, SL_MODEL_QP_SIGMA};
    uint32_t h = dc_fnv_floats(2166136261u, rs, 2u);
    h = dc_fnv_floats(h, sl_model_qp_L, DC_NTRI);
#if defined(SL_MODEL_QP_HAS_G) && SL_MODEL_QP_HAS_G
    h = dc_fnv_floats(h, sl_model_qp_G, DC_QN * DC_QN);
    h = dc_fnv_floats(h, sl_model_qp_LH, DC_NTRI);
    h = dc_fnv_floats(h, sl_model_qp_habs, DC_QN);
#endif
    return h;
}
#endif

/* ------------------------------------------------------------------------------ setup -- */

void sl_deepc_settings_default(sl_deepc_settings_t *settings)
{
    if (settings == NULL) {
        return;
    }
    sl_qp_settings_default(&settings->qp);
    /* No data scaling in qp.c: rho from H's spectrum, sqrt(sqrt(lambda_min lambda_max) mean
     * diag H) (qp.h's sl_qp_rho_rule, the rule of host.codegen.qp_factors.choose_rho). On the
     * paper-size DeePC with a rate limit: 0.35, about 71 ADMM iterations per step mean against
     * 584 with the former mean-diagonal rule (2.78). */
#if defined(SL_MODEL_QP_FACTORS) && SL_MODEL_QP_FACTORS
    settings->qp.rho = SL_MODEL_QP_RHO; /* the same rule, applied by codegen: in the factor */
    settings->qp.sigma = SL_MODEL_QP_SIGMA;
#else
    settings->qp.rho = sl_qp_rho_rule(sl_model_H, (size_t)DC_QN, false);
#endif
    settings->qp.eps_abs = 1.0e-5f;
    settings->qp.eps_rel = 1.0e-5f;
    settings->qp.max_iter = 1000u;
    settings->shift_warm_start = true;
}

static sl_err_t deepc_check_model(void)
{
    size_t j;
    if (!dc_finite_all(sl_model_F_ini, DC_QN * DC_NZ) || !dc_finite_all(sl_model_F_ref, DC_QN * DC_NREF) ||
        !dc_finite_all(sl_model_u_min, DC_NU) || !dc_finite_all(sl_model_u_max, DC_NU)) {
        return SL_ERR_NONFINITE;
    }
#if SL_DEEPC_INCREMENTAL
    if (!dc_finite_all(sl_model_F_prev, DC_QN * DC_NU)) {
        return SL_ERR_NONFINITE;
    }
#endif
    for (j = 0; j < DC_NU; ++j) {
        if (isnan(sl_model_du_max[j])) {
            return SL_ERR_NONFINITE;
        }
        if (sl_model_u_min[j] > sl_model_u_max[j] || !(sl_model_du_max[j] >= 0.0f)) {
            return SL_ERR_RANGE;
        }
    }
    if (sl_deepc_model_hash() != (uint32_t)SL_MODEL_HASH) {
        return SL_ERR_RANGE;
    }
#if DC_FACTORS
    if (dc_factors_hash() != (uint32_t)SL_MODEL_QP_FACTORS_HASH) {
        return SL_ERR_RANGE; /* the setup products were edited after codegen */
    }
#endif
    return SL_OK;
}

void sl_deepc_reset(sl_deepc_workspace_t *ws)
{
    if (ws == NULL) {
        return;
    }
    memset(ws->u_hist, 0, sizeof ws->u_hist);
    memset(ws->y_hist, 0, sizeof ws->y_hist);
    ws->head = 0u;
    ws->count = 0u;
    memset(ws->u_safe, 0, sizeof ws->u_safe);
    ws->have_safe = false;
    ws->have_shift = false;
    if (ws->magic == DEEPC_MAGIC) {
        sl_qp_reset_iterate(&ws->qp);
    }
}

sl_err_t sl_deepc_init(sl_deepc_workspace_t *ws, const sl_deepc_settings_t *settings)
{
    sl_err_t err;
    size_t i;
    sl_deepc_settings_t st;
#if SL_QP_M > 0
    const float *A = sl_model_A_con;
#else
    const float *A = NULL;
#endif
#if DC_FACTORS
    sl_qp_factors_t f;
#endif
    if (ws == NULL || settings == NULL) {
        return SL_ERR_NULL;
    }
    ws->magic = 0u;
    err = deepc_check_model();
    if (err != SL_OK) {
        return err;
    }
    st = *settings;
#if DC_FACTORS
    sl_model_qp_factors(&f, &st.qp); /* rho and sigma: the header's (they are in the factor) */
    err = sl_qp_setup_factored(&ws->qp, sl_model_H, A, (uint32_t)SL_QP_N, (uint32_t)SL_QP_M, &st.qp, &f);
#else
    err = sl_qp_setup(&ws->qp, sl_model_H, A, (uint32_t)SL_QP_N, (uint32_t)SL_QP_M, &st.qp);
#endif
    if (err != SL_OK) {
        return err;
    }
    ws->settings = st;
    /* The box is the model's, the same every step. */
    for (i = 0; i < DC_QN; ++i) {
        ws->lb[i] = sl_model_u_min[i % DC_NU];
        ws->ub[i] = sl_model_u_max[i % DC_NU];
    }
    memset(&ws->sol, 0, sizeof ws->sol);
    ws->magic = DEEPC_MAGIC;
    sl_deepc_reset(ws);
    return SL_OK;
}

sl_err_t sl_deepc_update_settings(sl_deepc_workspace_t *ws, const sl_deepc_settings_t *settings)
{
    sl_err_t err;
    if (ws == NULL || settings == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != DEEPC_MAGIC) {
        return SL_ERR_STATE;
    }
    err = sl_qp_update_settings(&ws->qp, &settings->qp);
    if (err == SL_OK) {
        ws->settings = *settings;
    }
    return err;
}

/* ------------------------------------------------------------------- past windows -- */

sl_err_t sl_deepc_push(sl_deepc_workspace_t *ws, const float *u_applied, const float *y_measured)
{
    size_t j;
    const size_t slot = (ws != NULL) ? (size_t)ws->head : 0u;
    if (ws == NULL || u_applied == NULL || y_measured == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != DEEPC_MAGIC) {
        return SL_ERR_STATE;
    }
    for (j = 0; j < DC_NU; ++j) {
        ws->u_hist[slot * DC_NU + j] = u_applied[j];
    }
    for (j = 0; j < DC_NY; ++j) {
        ws->y_hist[slot * DC_NY + j] = y_measured[j];
    }
    ws->head = (uint32_t)((slot + 1u) % DC_WIN);
    if (ws->count < (uint32_t)SL_DEEPC_WINDOW) {
        ++ws->count;
    }
    return (dc_finite_all(u_applied, DC_NU) && dc_finite_all(y_measured, DC_NY)) ? SL_OK
                                                                           : SL_ERR_NONFINITE;
}

bool sl_deepc_ready(const sl_deepc_workspace_t *ws)
{
    return ws != NULL && ws->magic == DEEPC_MAGIC && ws->count >= (uint32_t)SL_DEEPC_WINDOW;
}

/* z_ini (T_INI (NU + NY)) = [u_ini; y_ini] from the rings, oldest first (the ring is full, so
 * the oldest sample sits at head). Offset-free: the increments of consecutive samples. */
static void deepc_gather_ini(sl_deepc_workspace_t *ws)
{
    size_t k;
    size_t j;
    for (k = 0; k < DC_TINI; ++k) {
        const size_t s = ((size_t)ws->head + k) % DC_WIN;
#if SL_DEEPC_INCREMENTAL
        const size_t s1 = (s + 1u) % DC_WIN;
        for (j = 0; j < DC_NU; ++j) {
            ws->z_ini[k * DC_NU + j] = ws->u_hist[s1 * DC_NU + j] - ws->u_hist[s * DC_NU + j];
        }
        for (j = 0; j < DC_NY; ++j) {
            ws->z_ini[DC_TINI * DC_NU + k * DC_NY + j] = ws->y_hist[s1 * DC_NY + j] - ws->y_hist[s * DC_NY + j];
        }
#else
        for (j = 0; j < DC_NU; ++j) {
            ws->z_ini[k * DC_NU + j] = ws->u_hist[s * DC_NU + j];
        }
        for (j = 0; j < DC_NY; ++j) {
            ws->z_ini[DC_TINI * DC_NU + k * DC_NY + j] = ws->y_hist[s * DC_NY + j];
        }
#endif
    }
}

/* ---------------------------------------------------------------------- QP vectors -- */

/* Linear term: q (n) = F_ini z_ini (n x NZ, NZ) + F_ref y_ref (n x N NY, N NY) (offset-free:
 * called with y_dev for y_ref, then deepc_prev_cost). */
static void deepc_linear_cost(const float *z_ini, const float *y_ref, float *q)
{
    size_t i;
    for (i = 0; i < DC_QN; ++i) {
        q[i] = sl_qp_dot(sl_model_F_ini + i * DC_NZ, z_ini, DC_NZ) +
               sl_qp_dot(sl_model_F_ref + i * DC_NREF, y_ref, DC_NREF);
    }
}

#if SL_DEEPC_INCREMENTAL
/* Offset-free: y_dev (N NY) = y_ref - y(t-1) tiled, y(t-1) the newest sample in the ring. */
static void deepc_ref_dev(sl_deepc_workspace_t *ws, const float *y_ref)
{
    const size_t last = ((size_t)ws->head + DC_WIN - 1u) % DC_WIN;
    size_t k;
    for (k = 0; k < DC_NREF; ++k) {
        ws->y_dev[k] = y_ref[k] - ws->y_hist[last * DC_NY + k % DC_NY];
    }
}

/* Offset-free: q (n) += F_prev u_prev (n x NU, NU). */
static void deepc_prev_cost(const float *u_prev, float *q)
{
    size_t i;
    for (i = 0; i < DC_QN; ++i) {
        q[i] += sl_qp_dot(sl_model_F_prev + i * DC_NU, u_prev, DC_NU);
    }
}
#endif

/* Rate rows' bounds: l, u (m) = -+du_max tiled, rows 0..NU-1 shifted by +u_prev (NU).
 * An unbounded rate (du_max >= SL_QP_INFTY) gives infinite bounds. */
static void deepc_rate_bounds(sl_deepc_workspace_t *ws, const float *u_prev)
{
#if SL_QP_M == 0
    (void)ws; /* no rate limit: no rate rows */
    (void)u_prev;
#else
    sl_qp_rate_bounds(ws->l, ws->u, DC_QM, DC_NU, sl_model_du_max, u_prev);
#endif
}

/* The last safe input into u_out (NU): the previous u_out, else u_prev clamped to the box, else
 * the box clamp of 0. */
static void deepc_hold(const sl_deepc_workspace_t *ws, const float *u_prev, float *u_out)
{
    size_t j;
    for (j = 0; j < DC_NU; ++j) {
        if (ws->have_safe) {
            u_out[j] = ws->u_safe[j];
        } else {
            const float v = (u_prev != NULL && isfinite(u_prev[j])) ? u_prev[j] : 0.0f;
            u_out[j] = dc_clampf(v, sl_model_u_min[j], sl_model_u_max[j]);
        }
    }
}

/* ----------------------------------------------------------------------------- step -- */

static void deepc_info_refused(sl_deepc_info_t *info)
{
    if (info != NULL) {
        memset(&info->qp, 0, sizeof info->qp);
        info->qp.status = SL_QP_UNSOLVED;
        info->qp.prim_res = INFINITY;
        info->qp.dual_res = INFINITY;
        info->held = true;
    }
}

sl_err_t sl_deepc_step(sl_deepc_workspace_t *ws, const float *y_ref, const float *u_prev,
                       float *u_out, sl_deepc_info_t *info)
{
    sl_qp_info_t qi;
    sl_err_t err;
    size_t j;

    deepc_info_refused(info);
    if (ws == NULL || y_ref == NULL || u_prev == NULL || u_out == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != DEEPC_MAGIC || ws->count < (uint32_t)SL_DEEPC_WINDOW) {
        if (ws->magic == DEEPC_MAGIC) {
            deepc_hold(ws, u_prev, u_out);
        }
        return SL_ERR_STATE;
    }
    if (!dc_finite_all(y_ref, DC_NREF) || !dc_finite_all(u_prev, DC_NU) ||
        !dc_finite_all(ws->u_hist, DC_WIN * DC_NU) || !dc_finite_all(ws->y_hist, DC_WIN * DC_NY)) {
        deepc_hold(ws, u_prev, u_out);
        return SL_ERR_NONFINITE;
    }

    deepc_gather_ini(ws);
#if SL_DEEPC_INCREMENTAL
    deepc_ref_dev(ws, y_ref);
    deepc_linear_cost(ws->z_ini, ws->y_dev, ws->q);
    deepc_prev_cost(u_prev, ws->q);
#else
    deepc_linear_cost(ws->z_ini, y_ref, ws->q);
#endif
    deepc_rate_bounds(ws, u_prev);
    if (ws->settings.shift_warm_start && ws->settings.qp.warm_start && ws->have_shift) {
        /* the previous solution shifted one step (u(t+1..t+N-1), the last block repeated) */
        if (sl_qp_warm_start_shifted(&ws->qp, &ws->sol, DC_NU) != SL_OK) {
            sl_qp_reset_iterate(&ws->qp);
        }
    }
    err = sl_qp_solve(&ws->qp, ws->q, ws->l, ws->u, ws->lb, ws->ub, &ws->sol, &qi);
    if (info != NULL) {
        info->qp = qi;
    }
    if (err != SL_OK) {
        ws->have_shift = false;
        deepc_hold(ws, u_prev, u_out);
        return err;
    }
    ws->have_shift = qi.status != SL_QP_UNSOLVED && qi.status != SL_QP_PRIMAL_INFEASIBLE &&
                     qi.status != SL_QP_DUAL_INFEASIBLE;
    if (qi.status != SL_QP_SOLVED) {
        deepc_hold(ws, u_prev, u_out);
        return SL_OK;
    }
    for (j = 0; j < DC_NU; ++j) {
        u_out[j] = dc_clampf(ws->sol.z[j], sl_model_u_min[j], sl_model_u_max[j]);
        ws->u_safe[j] = u_out[j];
    }
    ws->have_safe = true;
    if (info != NULL) {
        info->held = false;
    }
    return SL_OK;
}

#endif /* SL_DEEPC_ENABLED */
