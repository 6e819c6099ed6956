/* Fixed-size dense QP solver: ADMM as in OSQP with a cached Cholesky factor. See qp.h for the
 * contract.
 *
 * Notation (OSQP paper, Stellato et al. 2020, Algorithm 1), with C = [A; I] ((m+n) x n) and
 * the box rows stacked under A, bounds lo = [l; lb], hi = [u; ub]:
 *   xt  = K^-1 (sigma x - q + C^T (rho z - y)),  K = H + sigma I + rho C^T C   (kkt solve)
 *   zt  = C xt
 *   x   = alpha xt + (1 - alpha) x                                           (relaxation)
 *   zr  = alpha zt + (1 - alpha) z
 *   z   = clamp(zr + y / rho, lo, hi)                                         (projection)
 *   y   = y + rho (zr - z)                                                    (dual update)
 * K is constant because rho and sigma are fixed and H, A are the model's: factored once.
 * One function per step below; each comment gives the shapes it reads and writes.
 */
#include "qp.h"

#include <float.h>
#include <math.h>
#include <string.h>

#include "../core/sl_assert.h"

#define QP_MAGIC 0x51504131u /* "QPA1" */

SL_STATIC_ASSERT(SL_QP_N >= 1, qp_n_positive);
SL_STATIC_ASSERT(SL_QP_M >= 0, qp_m_nonnegative);
/* Indices are size_t, 16 bits on the AVR: keep every array index and the tag fields small. */
SL_STATIC_ASSERT(SL_QP_N <= 180 && SL_QP_M <= 720, qp_dims_fit_16bit_index);
SL_STATIC_ASSERT((long)SL_QP_M * (long)SL_QP_N <= 32767L, qp_a_fits_16bit_index);
SL_STATIC_ASSERT(SL_QP_M < 16384, qp_m_fits_abi_tag);
#if SL_QP_ACTIVE_SET
SL_STATIC_ASSERT(SL_QP_N <= 255 && (long)SL_QP_N * (long)SL_QP_N <= 16383L, qp_g_fits_16bit_index);
#endif

static const char *const k_qp_status_names[] = {
    "unsolved",
    "solved",
    "maximum iterations reached",
    "deadline reached",
    "primal infeasible",
    "dual infeasible",
};
SL_STATIC_ASSERT(sizeof(k_qp_status_names) / sizeof(k_qp_status_names[0]) == SL_QP_STATUS_COUNT,
                 qp_status_table_in_sync);

const char *sl_qp_status_str(sl_qp_status_t status)
{
    if ((unsigned)status >= (unsigned)SL_QP_STATUS_COUNT) {
        return "invalid status";
    }
    return k_qp_status_names[status];
}

/* This solve's vectors (the caller's; valid for the duration of sl_qp_solve). */
typedef struct {
    const float *q;  /* (n) */
    const float *l;  /* (m) */
    const float *u;  /* (m) */
    const float *lb; /* (n) */
    const float *ub; /* (n) */
} qp_vecs_t;

/* Residuals of one termination check. */
typedef struct {
    float prim;     /* ||C x - z||_inf */
    float dual;     /* ||H x + q + C^T y||_inf */
    float eps_prim; /* eps_abs + eps_rel max(||C x||, ||z||) */
    float eps_dual; /* eps_abs + eps_rel max(||H x||, ||C^T y||, ||q||) */
    float obj;      /* 1/2 x^T H x + q^T x */
} qp_res_t;

static float absf(float a) { return (a < 0.0f) ? -a : a; }
#if SL_QP_RAM_FACTORS || SL_QP_ACTIVE_SET
/* avr-libc maps sqrtf to sqrt (double is 32 bits there): cast explicitly, no promotion. */
static float sqrt_f(float a)
{
#if defined(__AVR__)
    return (float)sqrt((double)a);
#else
    return sqrtf(a);
#endif
}
#endif
static float maxf(float a, float b) { return (a > b) ? a : b; }
static float minf(float a, float b) { return (a < b) ? a : b; }
static float clampf(float v, float lo, float hi) { return (v < lo) ? lo : ((v > hi) ? hi : v); }
static bool inf_hi(float v) { return v >= SL_QP_INFTY; }
static bool inf_lo(float v) { return v <= -SL_QP_INFTY; }
static size_t tri_row(size_t i) { return (i * (i + 1u)) / 2u; }

/* ---------------------------------------------------------------- offline work (setup) -- */

#if SL_QP_RAM_FACTORS
/* Packed lower Cholesky factor of S = H + shift I + rho A^T A.
 * H (n x n), A (m x n) row-major; L (n(n+1)/2) packed lower, diagonal slots hold 1/L_ii.
 * A pivot < fail_below fails (returns false); a pivot below floor is raised to floor (the
 * round-off slack of the semidefiniteness test; floor = 0 keeps every pivot as it is). */
static bool qp_factor(float *L, const float *H, const float *A, size_t n, size_t m, float shift,
                      float rho, float fail_below, float floor_)
{
    size_t i;
    size_t j;
    size_t k;
    for (i = 0; i < n; ++i) {
        const size_t ri = tri_row(i);
        for (j = 0; j <= i; ++j) {
            const size_t rj = tri_row(j);
            float s = H[i * n + j];
            for (k = 0; k < m; ++k) {
                s += rho * A[k * n + i] * A[k * n + j];
            }
            for (k = 0; k < j; ++k) {
                s -= L[ri + k] * L[rj + k];
            }
            if (i == j) {
                s += shift;
                if (!(s >= fail_below) || !isfinite(s)) {
                    return false;
                }
                s = maxf(s, floor_);
                if (!(s > 0.0f)) {
                    return false;
                }
                L[ri + i] = 1.0f / sqrt_f(s);
            } else {
                L[ri + j] = s * L[rj + j];
            }
        }
    }
    return true;
}

#endif

/* Solves L L^T v = b in place. L (n(n+1)/2) packed as qp_factor leaves it; b (n) -> v (n). */
static void qp_chol_solve(const float *L, float *b, size_t n)
{
    size_t i;
    size_t k;
    size_t ri = 0;
    for (i = 0; i < n; ++i) { /* forward: L w = b, row i of L against w(0..i-1) */
        b[i] = (b[i] - sl_qp_dot(L + ri, b, i)) * L[ri + i];
        ri += i + 1u;
    }
    for (i = n; i-- > 0;) { /* backward, column by column: L^T v = w (four at a time) */
        const float *li;
        float vi;
        size_t i4;
        ri -= i + 1u;
        li = L + ri;
        vi = b[i] * li[i];
        b[i] = vi;
        i4 = i - i % 4u;
        for (k = 0; k < i4; k += 4u) {
            b[k] -= li[k] * vi;
            b[k + 1u] -= li[k + 1u] * vi;
            b[k + 2u] -= li[k + 2u] * vi;
            b[k + 3u] -= li[k + 3u] * vi;
        }
        for (; k < i; ++k) {
            b[k] -= li[k] * vi;
        }
    }
}

#if SL_QP_ACTIVE_SET
/* G (n x n, full) = H^-1 for the box-only active-set path, from the Cholesky factor of H (kept
 * in LH), one column at a time (xt as scratch). false (no G) if H is not clearly positive
 * definite: a pivot below 1e-6 max|H_ii| (e.g. a semidefinite H). Cost n^3 / 6 + n^3, once. */
#if SL_QP_RAM_FACTORS
static bool qp_invert_h(sl_qp_workspace_t *ws, const float *H, size_t n, float hmax)
{
    float *G = ws->G_ram;
    size_t i;
    size_t j;
    if (!qp_factor(ws->LH_ram, H, NULL, n, 0u, 0.0f, 0.0f, 1.0e-6f * maxf(hmax, 1.0e-30f), 0.0f)) {
        return false;
    }
    for (i = 0; i < n; ++i) {
        float a = 0.0f;
        for (j = 0; j < n; ++j) {
            a += absf(H[i * n + j]);
        }
        ws->habs_ram[i] = a;
    }
    for (j = 0; j < n; ++j) {
        for (i = 0; i < n; ++i) {
            ws->xt[i] = (i == j) ? 1.0f : 0.0f;
        }
        qp_chol_solve(ws->LH_ram, ws->xt, n);
        for (i = 0; i < n; ++i) {
            if (!isfinite(ws->xt[i])) {
                return false;
            }
            G[i * n + j] = ws->xt[i];
        }
    }
    for (i = 0; i < n; ++i) { /* exactly symmetric */
        for (j = 0; j < i; ++j) {
            const float a = 0.5f * (G[i * n + j] + G[j * n + i]);
            G[i * n + j] = a;
            G[j * n + i] = a;
        }
    }
    return true;
}
#endif
#endif

/* Spot check of a given packed factor F (layout of qp_factor) against
 * S = H + shift I + rho A^T A: row i of F F^T against row i of S, each entry within
 * 8 n FLT_EPSILON (sum_k |F_ik| |F_jk| + |S_ij|) + tiny (float32 rounding of an accurate factor;
 * a factor of another matrix, e.g. made with another rho, misses by far more). */
static bool qp_check_factor_row(const float *F, const float *H, const float *A, size_t n, size_t m,
                                float shift, float rho, size_t i)
{
    const size_t ri = tri_row(i);
    size_t j;
    size_t k;
    for (j = 0; j <= i; ++j) {
        const size_t rj = tri_row(j);
        float s = H[i * n + j] + ((i == j) ? shift : 0.0f);
        float p = 0.0f;
        float pa = 0.0f;
        for (k = 0; k < m; ++k) {
            s += rho * A[k * n + i] * A[k * n + j];
        }
        for (k = 0; k <= j; ++k) {
            /* diagonal slots hold 1/F_kk */
            const float fi = (k == i) ? 1.0f / F[ri + k] : F[ri + k];
            const float fj = (k == j) ? 1.0f / F[rj + k] : F[rj + k];
            p += fi * fj;
            pa += absf(fi * fj);
        }
        if (!(absf(p - s) <= 8.0f * (float)n * FLT_EPSILON * (pa + absf(s)) + 1.0e-30f)) {
            return false;
        }
    }
    return true;
}

static bool qp_all_finite(const float *v, size_t len)
{
    size_t i;
    for (i = 0; i < len; ++i) {
        if (!isfinite(v[i])) {
            return false;
        }
    }
    return true;
}

/* Checks a sl_qp_factors_t (see qp.h) against H, A and the settings. */
static sl_err_t qp_check_factors(const sl_qp_factors_t *f, const float *H, const float *A,
                                 size_t n, size_t m, const sl_qp_settings_t *settings)
{
    const size_t nt = (n * (n + 1u)) / 2u;
    const bool any = f->G != NULL || f->LH != NULL || f->habs != NULL;
    const bool all = f->G != NULL && f->LH != NULL && f->habs != NULL;
    size_t i;
    size_t j;
    if (f->L == NULL || (any && !all)) {
        return SL_ERR_NULL;
    }
    if (!isfinite(f->rho) || !isfinite(f->sigma) || !qp_all_finite(f->L, nt) ||
        (all && (!qp_all_finite(f->G, n * n) || !qp_all_finite(f->LH, nt) ||
                 !qp_all_finite(f->habs, n)))) {
        return SL_ERR_NONFINITE;
    }
    if (f->rho != settings->rho || f->sigma != settings->sigma) {
        return SL_ERR_RANGE;
    }
    for (i = 0; i < n; ++i) { /* the diagonal slots hold 1/L_ii > 0 */
        if (!(f->L[tri_row(i) + i] > 0.0f) || (all && !(f->LH[tri_row(i) + i] > 0.0f))) {
            return SL_ERR_RANGE;
        }
    }
    if (!qp_check_factor_row(f->L, H, A, n, m, settings->sigma + settings->rho, settings->rho,
                             n - 1u)) {
        return SL_ERR_RANGE;
    }
    if (all) {
        if (!qp_check_factor_row(f->LH, H, A, n, 0u, 0.0f, 0.0f, n - 1u)) {
            return SL_ERR_RANGE;
        }
        for (i = 0; i < n; ++i) {
            float a = 0.0f;
            for (j = 0; j < n; ++j) {
                a += absf(H[i * n + j]);
            }
            if (!(absf(a - f->habs[i]) <= 4.0f * (float)n * FLT_EPSILON * a + 1.0e-30f)) {
                return SL_ERR_RANGE;
            }
        }
        /* the last row of G H against e_{n-1} (float32 rounding of an accurate inverse) */
        for (j = 0; j < n; ++j) {
            const float *g = f->G + (n - 1u) * n;
            float p = 0.0f;
            float pa = 0.0f;
            size_t k;
            for (k = 0; k < n; ++k) {
                p += g[k] * H[k * n + j];
                pa += absf(g[k] * H[k * n + j]);
            }
            p -= (j == n - 1u) ? 1.0f : 0.0f;
            if (!(absf(p) <= 8.0f * (float)n * FLT_EPSILON * pa + 1.0e-30f)) {
                return SL_ERR_RANGE;
            }
        }
    }
    return SL_OK;
}

static sl_err_t qp_check_settings(const sl_qp_settings_t *s)
{
    if (!isfinite(s->eps_abs) || !isfinite(s->eps_rel) || !isfinite(s->eps_prim_inf) ||
        !isfinite(s->eps_dual_inf) || !isfinite(s->rho) || !isfinite(s->sigma) ||
        !isfinite(s->alpha)) {
        return SL_ERR_NONFINITE;
    }
    if (s->max_iter < 1u || s->eps_abs < 0.0f || s->eps_rel < 0.0f ||
        !(s->eps_abs + s->eps_rel > 0.0f) || !(s->eps_prim_inf > 0.0f) ||
        !(s->eps_dual_inf > 0.0f) || !(s->rho > 0.0f) || !(s->sigma > 0.0f) ||
        !(s->alpha > 0.0f) || !(s->alpha < 2.0f)) {
        return SL_ERR_RANGE;
    }
    return SL_OK;
}

void sl_qp_settings_default(sl_qp_settings_t *settings)
{
    if (settings == NULL) {
        return;
    }
    settings->max_iter = 1000u;
    settings->eps_abs = 1.0e-4f;
    settings->eps_rel = 1.0e-4f;
    settings->eps_prim_inf = 1.0e-4f;
    settings->eps_dual_inf = 1.0e-4f;
    settings->rho = 0.1f;
    settings->sigma = 1.0e-6f;
    settings->alpha = 1.6f;
    settings->warm_start = true;
    settings->check_termination = 10u;
    settings->cycle_fn = NULL;
    settings->max_cycles = 0u;
}

sl_err_t sl_qp_setup_abi(sl_qp_workspace_t *ws, uint32_t abi_tag, const float *H, const float *A,
                         uint32_t n_in, uint32_t m_in, const sl_qp_settings_t *settings,
                         const sl_qp_factors_t *factors)
{
    /* Every check that needs no factorisation comes first, with *ws untouched. L is then
     * factored in place (no second n(n+1)/2 array on the stack): if that fails, ws is marked
     * not set up. */
    size_t n;
    size_t m;
    size_t i;
    size_t j;
    float hmax = 0.0f;
    bool rows_sparse;
    sl_err_t err;

    if (ws == NULL || H == NULL || settings == NULL || (m_in > 0u && A == NULL)) {
        return SL_ERR_NULL;
    }
    if (abi_tag != SL_QP_ABI_TAG || n_in == 0u || n_in > (uint32_t)SL_QP_N ||
        m_in > (uint32_t)SL_QP_M) {
        return SL_ERR_SIZE;
    }
    n = (size_t)n_in;
    m = (size_t)m_in;
    for (i = 0; i < n * n; ++i) {
        if (!isfinite(H[i])) {
            return SL_ERR_NONFINITE;
        }
    }
    for (i = 0; i < m * n; ++i) {
        if (!isfinite(A[i])) {
            return SL_ERR_NONFINITE;
        }
    }
    err = qp_check_settings(settings);
    if (err != SL_OK) {
        return err;
    }
    for (i = 0; i < n; ++i) {
        hmax = maxf(hmax, absf(H[i * n + i]));
        for (j = 0; j < i; ++j) {
            const float a = H[i * n + j];
            const float b = H[j * n + i];
            if (absf(a - b) > 1.0e-5f * (absf(a) + absf(b))) {
                return SL_ERR_RANGE;
            }
        }
    }

    if (factors != NULL) {
        err = qp_check_factors(factors, H, A, n, m, settings);
        if (err != SL_OK) {
            return err;
        }
    }
    /* The rows' structure: each +1 at one column and -1 at another (or nothing else). */
    rows_sparse = m > 0u;
    for (i = 0; i < m && rows_sparse; ++i) {
        int pos = -1;
        int neg = -1;
        for (j = 0; j < n; ++j) {
            const float a = A[i * n + j];
            if (a == 1.0f && pos < 0) {
                pos = (int)j;
            } else if (a == -1.0f && neg < 0) {
                neg = (int)j;
            } else if (a != 0.0f) {
                rows_sparse = false;
            }
        }
        if (pos < 0) {
            rows_sparse = false;
        }
    }
    if (factors != NULL) {
        ws->L = factors->L;
#if SL_QP_ACTIVE_SET
        ws->have_g = factors->G != NULL && (m == 0u || rows_sparse);
        ws->G = factors->G;
        ws->LH = factors->LH;
        ws->habs = factors->habs;
#endif
    } else {
#if SL_QP_RAM_FACTORS
        /* From here on L is overwritten: a failure leaves ws "not set up" (SL_ERR_STATE). */
        /* Convexity: H + sigma I must factor, with round-off slack relative to H's scale. */
        if (!qp_factor(ws->L_ram, H, A, n, 0u, settings->sigma, 0.0f, -1.0e-5f * maxf(hmax, 1.0f),
                       settings->sigma)) {
            ws->magic = 0u;
            return SL_ERR_RANGE;
        }
        /* K = H + (sigma + rho) I + rho A^T A: the box rows add rho I. */
        if (!qp_factor(ws->L_ram, H, A, n, m, settings->sigma + settings->rho, settings->rho, 0.0f,
                       0.0f)) {
            ws->magic = 0u;
            return SL_ERR_RANGE;
        }
        ws->L = ws->L_ram;
#if SL_QP_ACTIVE_SET
        ws->G = ws->G_ram;
        ws->LH = ws->LH_ram;
        ws->habs = ws->habs_ram;
        ws->have_g = (m == 0u || rows_sparse) && qp_invert_h(ws, H, n, hmax);
#endif
#else
        (void)hmax;
        return SL_ERR_STATE; /* no RAM for the factors: sl_qp_setup_factored only */
#endif
    }
    ws->rows_sparse = rows_sparse;
    for (i = 0; i < m; ++i) {
        ws->rpos[i] = 0u;
        ws->rneg[i] = 0xFFu;
        for (j = 0; j < n && rows_sparse; ++j) {
            if (A[i * n + j] == 1.0f) {
                ws->rpos[i] = (uint8_t)j;
            } else if (A[i * n + j] == -1.0f) {
                ws->rneg[i] = (uint8_t)j;
            }
        }
    }
    ws->n = n_in;
    ws->m = m_in;
    ws->settings = *settings;
    ws->H = H;
    ws->A = (m > 0u) ? A : NULL;
    ws->magic = QP_MAGIC;
    sl_qp_reset_iterate(ws);
    return SL_OK;
}

sl_err_t sl_qp_update_settings(sl_qp_workspace_t *ws, const sl_qp_settings_t *settings)
{
    sl_err_t err;
    if (ws == NULL || settings == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != QP_MAGIC) {
        return SL_ERR_STATE;
    }
    err = qp_check_settings(settings);
    if (err != SL_OK) {
        return err;
    }
    if (settings->rho != ws->settings.rho || settings->sigma != ws->settings.sigma) {
        return SL_ERR_RANGE;
    }
    ws->settings = *settings;
    return SL_OK;
}

void sl_qp_reset_iterate(sl_qp_workspace_t *ws)
{
    if (ws == NULL) {
        return;
    }
    memset(ws->x, 0, sizeof ws->x);
    memset(ws->x_prev, 0, sizeof ws->x_prev);
    memset(ws->z, 0, sizeof ws->z);
    memset(ws->y, 0, sizeof ws->y);
    memset(ws->y_prev, 0, sizeof ws->y_prev);
    ws->have_iterate = false;
}

/* z (m+n) = C x for x (n): A rows then the box rows. */
static void qp_mul_c(const sl_qp_workspace_t *ws, const float *x, float *out)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    size_t k;
    size_t j;
    if (ws->rows_sparse) { /* +1 at rpos, -1 at rneg (0xFF: none) */
        for (k = 0; k < m; ++k) {
            const size_t qn = ws->rneg[k];
            out[k] = (qn == 0xFFu) ? x[ws->rpos[k]] : x[ws->rpos[k]] - x[qn];
        }
    } else {
        for (k = 0; k < m; ++k) {
            const float *row = ws->A + k * n;
            float s = 0.0f;
            for (j = 0; j < n; ++j) {
                s += row[j] * x[j];
            }
            out[k] = s;
        }
    }
    for (j = 0; j < n; ++j) {
        out[m + j] = x[j];
    }
}

/* out (n) += A^T w for w (m). */
static void qp_add_at(const sl_qp_workspace_t *ws, const float *w, float *out)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    size_t k;
    size_t j;
    if (ws->rows_sparse) {
        for (k = 0; k < m; ++k) {
            const size_t qn = ws->rneg[k];
            out[ws->rpos[k]] += w[k];
            if (qn != 0xFFu) {
                out[qn] -= w[k];
            }
        }
        return;
    }
    for (k = 0; k < m; ++k) {
        const float *row = ws->A + k * n;
        const float wk = w[k];
        for (j = 0; j < n; ++j) {
            out[j] += row[j] * wk;
        }
    }
}

/* out (n) = C^T v for v (m+n). */
static void qp_mul_ct(const sl_qp_workspace_t *ws, const float *v, float *out)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    size_t j;
    for (j = 0; j < n; ++j) {
        out[j] = v[m + j];
    }
    qp_add_at(ws, v, out);
}

/* out (n) = H x for x (n). */
static void qp_mul_h(const sl_qp_workspace_t *ws, const float *x, float *out)
{
    const size_t n = (size_t)ws->n;
    size_t i;
    size_t j;
    for (i = 0; i < n; ++i) {
        const float *row = ws->H + i * n;
        float s = 0.0f;
        for (j = 0; j < n; ++j) {
            s += row[j] * x[j];
        }
        out[i] = s;
    }
}

static float norm_inf(const float *v, size_t len)
{
    float r = 0.0f;
    size_t i;
    for (i = 0; i < len; ++i) {
        r = maxf(r, absf(v[i]));
    }
    return r;
}

void sl_qp_rate_bounds(float *l, float *u, size_t m, size_t nu, const float *d_max, const float *prev)
{
    size_t i;
    for (i = 0; i < m; ++i) {
        const size_t j = i % nu;
        const float d = d_max[j];
        if (d >= SL_QP_INFTY) {
            l[i] = -INFINITY;
            u[i] = INFINITY;
        } else {
            const float shift = (i < nu) ? prev[j] : 0.0f;
            l[i] = shift - d;
            u[i] = shift + d;
        }
    }
}

sl_err_t sl_qp_warm_start_shifted(sl_qp_workspace_t *ws, const sl_qp_solution_t *sol, size_t shift)
{
    size_t n;
    size_t m;
    size_t i;
    if (ws == NULL || sol == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != QP_MAGIC) {
        return SL_ERR_STATE;
    }
    n = (size_t)ws->n;
    m = (size_t)ws->m;
    for (i = 0; i < n; ++i) {
        const size_t src = (i + shift < n) ? i + shift : i;
        if (!isfinite(sol->z[src]) || !isfinite(sol->y_box[src])) {
            return SL_ERR_NONFINITE;
        }
    }
    for (i = 0; i < m; ++i) {
        const size_t src = (i + shift < m) ? i + shift : i;
        if (!isfinite(sol->y[src])) {
            return SL_ERR_NONFINITE;
        }
    }
    for (i = 0; i < n; ++i) {
        const size_t src = (i + shift < n) ? i + shift : i;
        ws->x[i] = sol->z[src];
        ws->y[m + i] = sol->y_box[src];
    }
    for (i = 0; i < m; ++i) {
        const size_t src = (i + shift < m) ? i + shift : i;
        ws->y[i] = sol->y[src];
    }
    qp_mul_c(ws, ws->x, ws->z);
    ws->have_iterate = true;
    return SL_OK;
}

sl_err_t sl_qp_warm_start(sl_qp_workspace_t *ws, const float *z0, const float *y0,
                          const float *y_box0)
{
    size_t n;
    size_t m;
    size_t i;
    if (ws == NULL || z0 == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != QP_MAGIC) {
        return SL_ERR_STATE;
    }
    n = (size_t)ws->n;
    m = (size_t)ws->m;
    for (i = 0; i < n; ++i) {
        if (!isfinite(z0[i]) || (y_box0 != NULL && !isfinite(y_box0[i]))) {
            return SL_ERR_NONFINITE;
        }
    }
    for (i = 0; y0 != NULL && i < m; ++i) {
        if (!isfinite(y0[i])) {
            return SL_ERR_NONFINITE;
        }
    }
    for (i = 0; i < n; ++i) {
        ws->x[i] = z0[i];
        ws->y[m + i] = (y_box0 != NULL) ? y_box0[i] : 0.0f;
    }
    for (i = 0; i < m; ++i) {
        ws->y[i] = (y0 != NULL) ? y0[i] : 0.0f;
    }
    qp_mul_c(ws, ws->x, ws->z);
    ws->have_iterate = true;
    return SL_OK;
}

/* ------------------------------------------------------------- one ADMM iteration, steps -- */

/* Linear cost update: the KKT right-hand side for this iteration.
 * xt (n) = sigma x - q + C^T (rho z - y); reads x (n), q (n), z (m+n), y (m+n). */
static void qp_linear_cost(sl_qp_workspace_t *ws, const qp_vecs_t *v)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    const float rho = ws->settings.rho;
    const float sigma = ws->settings.sigma;
    size_t k;
    size_t j;
    for (j = 0; j < n; ++j) {
        ws->xt[j] = sigma * ws->x[j] - v->q[j] + rho * ws->z[m + j] - ws->y[m + j];
    }
    if (ws->rows_sparse) {
        for (k = 0; k < m; ++k) {
            const float w = rho * ws->z[k] - ws->y[k];
            const size_t qn = ws->rneg[k];
            ws->xt[ws->rpos[k]] += w;
            if (qn != 0xFFu) {
                ws->xt[qn] -= w;
            }
        }
        return;
    }
    for (k = 0; k < m; ++k) {
        const float *row = ws->A + k * n;
        const float w = rho * ws->z[k] - ws->y[k];
        for (j = 0; j < n; ++j) {
            ws->xt[j] += row[j] * w;
        }
    }
}

/* Primal update: KKT solve with the cached factor, then relaxation.
 * xt (n) <- K^-1 xt; zt (m+n) = C xt; x_prev (n) = x; x (n) = alpha xt + (1 - alpha) x. */
static void qp_primal_update(sl_qp_workspace_t *ws)
{
    const size_t n = (size_t)ws->n;
    const float alpha = ws->settings.alpha;
    size_t j;
    qp_chol_solve(ws->L, ws->xt, n);
    qp_mul_c(ws, ws->xt, ws->zt);
    for (j = 0; j < n; ++j) {
        ws->x_prev[j] = ws->x[j];
        ws->x[j] = alpha * ws->xt[j] + (1.0f - alpha) * ws->x[j];
    }
}

/* Projection: zt (m+n) <- zr = alpha zt + (1 - alpha) z (kept for the dual update);
 * z (m+n) = clamp(zr + y / rho, [l; lb], [u; ub]). */
static void qp_project(sl_qp_workspace_t *ws, const qp_vecs_t *v)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    const float alpha = ws->settings.alpha;
    const float rho_inv = 1.0f / ws->settings.rho;
    size_t k;
    for (k = 0; k < m + n; ++k) {
        const float zr = alpha * ws->zt[k] + (1.0f - alpha) * ws->z[k];
        const float w = zr + rho_inv * ws->y[k];
        ws->zt[k] = zr;
        ws->z[k] = (k < m) ? clampf(w, v->l[k], v->u[k]) : clampf(w, v->lb[k - m], v->ub[k - m]);
    }
}

/* Dual update: y_prev (m+n) = y; y (m+n) += rho (zr - z), zr held in zt. */
static void qp_dual_update(sl_qp_workspace_t *ws)
{
    const size_t len = (size_t)ws->m + (size_t)ws->n;
    const float rho = ws->settings.rho;
    size_t k;
    for (k = 0; k < len; ++k) {
        ws->y_prev[k] = ws->y[k];
        ws->y[k] += rho * (ws->zt[k] - ws->z[k]);
    }
}

/* Residuals and tolerances of the iterate (x, z, y). Scratch: zt (m+n) = C x,
 * work (n) = H x, xt (n) = C^T y. Returns false if any is non-finite. */
static bool qp_residuals(sl_qp_workspace_t *ws, const qp_vecs_t *v, qp_res_t *r)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    const float eps_abs = ws->settings.eps_abs;
    const float eps_rel = ws->settings.eps_rel;
    float ncx;
    float nhx;
    float ncty;
    float xhx = 0.0f;
    float qx = 0.0f;
    size_t k;
    size_t j;

    qp_mul_c(ws, ws->x, ws->zt);
    ncx = norm_inf(ws->zt, m + n);
    r->prim = 0.0f;
    for (k = 0; k < m + n; ++k) {
        r->prim = maxf(r->prim, absf(ws->zt[k] - ws->z[k]));
    }
    r->eps_prim = eps_abs + eps_rel * maxf(ncx, norm_inf(ws->z, m + n));

    qp_mul_h(ws, ws->x, ws->work);
    qp_mul_ct(ws, ws->y, ws->xt);
    nhx = norm_inf(ws->work, n);
    ncty = norm_inf(ws->xt, n);
    r->dual = 0.0f;
    for (j = 0; j < n; ++j) {
        r->dual = maxf(r->dual, absf(ws->work[j] + v->q[j] + ws->xt[j]));
        xhx += ws->x[j] * ws->work[j];
        qx += v->q[j] * ws->x[j];
    }
    r->eps_dual = eps_abs + eps_rel * maxf(maxf(nhx, ncty), norm_inf(v->q, n));
    r->obj = 0.5f * xhx + qx;
    return isfinite(r->prim) && isfinite(r->dual) && isfinite(r->obj);
}

/* Termination test on residuals computed by qp_residuals. */
static bool qp_converged(const qp_res_t *r)
{
    return r->prim <= r->eps_prim && r->dual <= r->eps_dual;
}

/* Primal infeasibility certificate (OSQP): dy = y - y_prev (m+n), projected on the polar of
 * the bounds' recession cone, with ||dy|| > eps, ||C^T dy||_inf < eps ||dy||_inf and
 * u^T max(dy, 0) + l^T min(dy, 0) < 0 (over both the A rows and the box rows).
 * Scratch: y_prev (m+n) <- dy, work (n) = C^T dy. */
static bool qp_primal_infeasible(sl_qp_workspace_t *ws, const qp_vecs_t *v)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    const float eps = ws->settings.eps_prim_inf;
    float ndy;
    float lhs = 0.0f;
    size_t k;
    for (k = 0; k < m + n; ++k) {
        const float lo = (k < m) ? v->l[k] : v->lb[k - m];
        const float hi = (k < m) ? v->u[k] : v->ub[k - m];
        float d = ws->y[k] - ws->y_prev[k];
        if (inf_hi(hi)) {
            d = minf(d, 0.0f);
        }
        if (inf_lo(lo)) {
            d = maxf(d, 0.0f);
        }
        ws->y_prev[k] = d;
        if (d > 0.0f) {
            lhs += hi * d;
        } else if (d < 0.0f) {
            lhs += lo * d;
        }
    }
    ndy = norm_inf(ws->y_prev, m + n);
    if (!(ndy > eps) || !(lhs < 0.0f)) {
        return false;
    }
    qp_mul_ct(ws, ws->y_prev, ws->work);
    return norm_inf(ws->work, n) < eps * ndy;
}

/* Dual infeasibility certificate (OSQP): dx = x - x_prev (n) with ||dx|| > eps,
 * q^T dx < -eps ||dx||, ||H dx|| < eps ||dx|| and C dx in the recession cone of the bounds
 * (within eps ||dx||). Scratch: x_prev (n) <- dx, work (n) = H dx, zt (m+n) = C dx. */
static bool qp_dual_infeasible(sl_qp_workspace_t *ws, const qp_vecs_t *v)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    const float eps = ws->settings.eps_dual_inf;
    float ndx;
    float qdx = 0.0f;
    float tol;
    size_t k;
    size_t j;
    for (j = 0; j < n; ++j) {
        ws->x_prev[j] = ws->x[j] - ws->x_prev[j];
        qdx += v->q[j] * ws->x_prev[j];
    }
    ndx = norm_inf(ws->x_prev, n);
    tol = eps * ndx;
    if (!(ndx > eps) || !(qdx < -tol)) {
        return false;
    }
    qp_mul_h(ws, ws->x_prev, ws->work);
    if (!(norm_inf(ws->work, n) < tol)) {
        return false;
    }
    qp_mul_c(ws, ws->x_prev, ws->zt);
    for (k = 0; k < m + n; ++k) {
        const float lo = (k < m) ? v->l[k] : v->lb[k - m];
        const float hi = (k < m) ? v->u[k] : v->ub[k - m];
        const float c = ws->zt[k];
        if ((!inf_hi(hi) && c > tol) || (!inf_lo(lo) && c < -tol)) {
            return false;
        }
    }
    return true;
}

/* -------------------------------------------- exact active set (box + sparse rows of A) -- */

#if SL_QP_ACTIVE_SET

#define QP_NONE 0xFFu
#ifndef QP_AS_SINGLE
#define QP_AS_SINGLE 8u /* full updates before one change per working set */
#endif
#ifndef QP_AS_TIGHT
#define QP_AS_TIGHT 1.0e-2f
#endif

/* Constraint id of the working set: k < m is row k of A (+1 at rpos, -1 at rneg), m + j the box
 * row e_j. Its +1 column p and its -1 column qn (QP_NONE: none). */
static void qp_con_cols(const sl_qp_workspace_t *ws, size_t id, size_t *p, size_t *qn)
{
    const size_t m = (size_t)ws->m;
    if (id >= m) {
        *p = id - m;
        *qn = QP_NONE;
    } else {
        *p = ws->rpos[id];
        *qn = ws->rneg[id];
    }
}

/* c_id^T v */
static float qp_con_dot(const sl_qp_workspace_t *ws, size_t id, const float *v)
{
    size_t p;
    size_t qn;
    qp_con_cols(ws, id, &p, &qn);
    return (qn == QP_NONE) ? v[p] : v[p] - v[qn];
}

/* The bound of constraint id on side (+1 upper, -1 lower); box rows: the merged bounds. */
static float qp_con_bound(const sl_qp_workspace_t *ws, const qp_vecs_t *v, size_t id, int8_t side)
{
    const size_t m = (size_t)ws->m;
    if (id >= m) {
        return (side > 0) ? ws->as_hi[id - m] : ws->as_lo[id - m];
    }
    return (side > 0) ? v->u[id] : v->l[id];
}

static int8_t *qp_con_side(sl_qp_workspace_t *ws, size_t id)
{
    const size_t m = (size_t)ws->m;
    return (id >= m) ? &ws->act[id - m] : &ws->ract[id];
}

/* c_a^T G c_b (at most four entries of G). */
static float qp_con_gg(const sl_qp_workspace_t *ws, size_t a, size_t b)
{
    const size_t n = (size_t)ws->n;
    const float *G = ws->G;
    size_t pa;
    size_t qa;
    size_t pb;
    size_t qb;
    float s;
    qp_con_cols(ws, a, &pa, &qa);
    qp_con_cols(ws, b, &pb, &qb);
    s = G[pa * n + pb];
    if (qb != QP_NONE) {
        s -= G[pa * n + qb];
    }
    if (qa != QP_NONE) {
        s -= G[qa * n + pb];
        if (qb != QP_NONE) {
            s += G[qa * n + qb];
        }
    }
    return s;
}

/* Cholesky factor of M_W = C_W G C_W^T in S (packed, diagonal slots 1/L_ii), rows keep.. of it
 * (rows before keep are the factor of the same leading part of W: kept). A row whose pivot is
 * below n FLT_EPSILON M_aa is linearly dependent on the rows before it within round-off (e.g. a
 * box row and two rate rows pinning the same variables): it leaves W (side 0), its multiplier
 * is carried by the others. Returns the new size of W. */
static size_t qp_as_factor(sl_qp_workspace_t *ws, size_t nw, size_t keep)
{
    const float tol = (float)ws->n * FLT_EPSILON;
    float *S = ws->S;
    size_t a = keep;
    while (a < nw) {
        const size_t ra = tri_row(a);
        const size_t ida = ws->widx[a];
        bool dropped = a >= (size_t)ws->n; /* n independent rows already: dependent */
        size_t b;
        size_t k;
        for (b = 0; b <= a && !dropped; ++b) {
            const size_t rb = tri_row(b);
            const float g = qp_con_gg(ws, ida, ws->widx[b]);
            float sum = g;
            for (k = 0; k < b; ++k) {
                sum -= S[ra + k] * S[rb + k];
            }
            if (b < a) {
                S[ra + b] = sum * S[rb + b];
            } else if (!(sum > tol * g) || !isfinite(sum)) {
                dropped = true;
            } else {
                S[ra + a] = 1.0f / sqrt_f(sum);
            }
        }
        if (dropped) {
            *qp_con_side(ws, ida) = 0;
            for (k = a; k + 1u < nw; ++k) {
                ws->widx[k] = ws->widx[k + 1u];
            }
            --nw;
        } else {
            ++a;
        }
    }
    return nw;
}

/* x (n) = xu - G s for s (n) = C_W^T lam (written to s). */
static void qp_as_primal(sl_qp_workspace_t *ws, size_t nw, const float *lam, float *s, float *x,
                         const float *base)
{
    const size_t n = (size_t)ws->n;
    size_t a;
    size_t i;
    size_t j;
    for (i = 0; i < n; ++i) {
        s[i] = 0.0f;
        x[i] = base[i];
    }
    for (a = 0; a < nw; ++a) {
        size_t p;
        size_t qn;
        qp_con_cols(ws, ws->widx[a], &p, &qn);
        s[p] += lam[a];
        if (qn != QP_NONE) {
            s[qn] -= lam[a];
        }
    }
    for (j = 0; j < n; ++j) { /* G symmetric: row j is column j, contiguous */
        const float sj = s[j];
        if (sj != 0.0f) {
            const float *g = ws->G + j * n;
            const size_t n4 = n - n % 4u;
            for (i = 0; i < n4; i += 4u) {
                x[i] -= sj * g[i];
                x[i + 1u] -= sj * g[i + 1u];
                x[i + 2u] -= sj * g[i + 2u];
                x[i + 3u] -= sj * g[i + 3u];
            }
            for (; i < n; ++i) {
                x[i] -= sj * g[i];
            }
        }
    }
}

/* The exact path (see qp.h): primal-dual active set on the box (merged with the singleton rows
 * of A) and the two-entry rows of A, from the warm iterate's active set or the empty one, at
 * most SL_QP_AS_MAX_ITER working sets, then the KKT test (one refinement step where it asks).
 * Returns 1 (accepted: x, z, y hold the solution, r its residuals), 0 (not accepted: x, z, y
 * unchanged), -1 (a box and a singleton row contradict each other: primal infeasible) or -2
 * (the settings' cycle budget, counted from t0, was used up before a working set: x, z, y
 * unchanged, the caller reports DEADLINE_REACHED).
 * Scratch: xt (n) = candidate x, work (n) = C_W^T lam, x_prev (n) = residual / refinement,
 * zt (n) = |C^T y| row sums. *iters = working sets solved. */
static int qp_active_set(sl_qp_workspace_t *ws, const qp_vecs_t *v, bool warm, qp_res_t *r,
                         uint32_t *iters, uint32_t t0)
{
    const sl_qp_cycle_fn_t cyc = ws->settings.cycle_fn;
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    const float eps_abs = ws->settings.eps_abs;
    const float eps_rel = ws->settings.eps_rel;
    const float rho_inv = 1.0f / ws->settings.rho;
    float *xc = ws->xt;
    float *s = ws->work;
    float *rr = ws->x_prev;
    float *sa = ws->zt;
    float *lam = ws->lam;
    float nx = 0.0f;
    float ny = 0.0f;
    float nq = 0.0f;
    float tol_p = 0.0f;
    float tol_d = 0.0f;
    size_t nw = 0u;
    size_t nwp = 0u;
    size_t i;
    size_t k;
    size_t a;
    uint32_t it;
    bool settled = false;

    *iters = 0u;
    for (i = 0; i < n; ++i) {
        ws->as_lo[i] = v->lb[i];
        ws->as_hi[i] = v->ub[i];
        nq = maxf(nq, absf(v->q[i]));
    }
    for (k = 0; k < m; ++k) { /* singleton rows are bounds on one variable: merged */
        if (ws->rneg[k] == QP_NONE) {
            const size_t c = ws->rpos[k];
            ws->as_lo[c] = maxf(ws->as_lo[c], v->l[k]);
            ws->as_hi[c] = minf(ws->as_hi[c], v->u[k]);
        }
    }
    for (i = 0; i < n; ++i) {
        const float lo = ws->as_lo[i];
        const float hi = ws->as_hi[i];
        if (lo > hi) {
            if (lo - hi > eps_abs + eps_rel * maxf(absf(lo), absf(hi))) {
                return -1;
            }
            ws->as_lo[i] = ws->as_hi[i] = clampf(0.5f * (lo + hi), v->lb[i], v->ub[i]);
        }
    }
    for (i = 0; i < n; ++i) { /* xu = -H^-1 q (Cholesky: backward stable) */
        ws->xu[i] = -v->q[i];
    }
    qp_chol_solve(ws->LH, ws->xu, n);

    /* initial working set: the warm iterate's (x + y / rho beyond a bound), or empty */
    for (i = 0; i < n; ++i) {
        xc[i] = warm ? ws->y[m + i] : 0.0f; /* the merged box rows' duals */
    }
    for (k = 0; k < m; ++k) {
        int8_t side = 0;
        if (ws->rneg[k] == QP_NONE) {
            xc[ws->rpos[k]] += warm ? ws->y[k] : 0.0f;
        } else if (warm) {
            const float w = ws->z[k] + rho_inv * ws->y[k];
            if (w > v->u[k] && !inf_hi(v->u[k])) {
                side = 1;
            } else if (w < v->l[k] && !inf_lo(v->l[k])) {
                side = -1;
            }
        }
        ws->ract[k] = side;
    }
    for (i = 0; i < n; ++i) {
        int8_t side = 0;
        if (warm) {
            const float w = ws->x[i] + rho_inv * xc[i];
            if (w > ws->as_hi[i] && !inf_hi(ws->as_hi[i])) {
                side = 1;
            } else if (w < ws->as_lo[i] && !inf_lo(ws->as_lo[i])) {
                side = -1;
            }
        }
        ws->act[i] = side;
    }

    for (it = 0u; it < (uint32_t)SL_QP_AS_MAX_ITER; ++it) {
        bool changed = false;
        size_t keep = 0u;
        if (cyc != NULL && (uint32_t)(cyc() - t0) >= ws->settings.max_cycles) {
            return -2; /* the deadline, checked before each working set as before each iteration */
        }
        nw = 0u;
        for (k = 0; k < m + n; ++k) { /* W: the box rows first (a dependent row found by the
                                          factor is then a row of A) */
            const size_t id = (k < n) ? m + k : k - n;
            if (*qp_con_side(ws, id) != 0) {
                ws->widx[nw++] = (uint16_t)id;
            }
        }
        while (keep < nw && keep < nwp && ws->widx[keep] == ws->wprev[keep]) {
            ++keep;
        }
        ++*iters;
        nw = qp_as_factor(ws, nw, keep);
        for (a = 0; a < nw; ++a) {
            const size_t id = ws->widx[a];
            ws->wprev[a] = (uint16_t)id;
            lam[a] = qp_con_dot(ws, id, ws->xu) - qp_con_bound(ws, v, id, *qp_con_side(ws, id));
        }
        nwp = nw;
        if (nw > 0u) {
            qp_chol_solve(ws->S, lam, nw);
        }
        qp_as_primal(ws, nw, lam, s, xc, ws->xu);
        nx = 0.0f;
        ny = 0.0f;
        for (a = 0; a < nw; ++a) {
            const size_t id = ws->widx[a];
            if (id >= m) {
                xc[id - m] = qp_con_bound(ws, v, id, ws->act[id - m]);
            }
            ny = maxf(ny, absf(lam[a]));
        }
        for (i = 0; i < n; ++i) {
            nx = maxf(nx, absf(xc[i]));
        }
        /* the working-set update decides at QP_AS_TIGHT of the acceptance tolerances: a
         * multiplier of the wrong sign within tol_d (ill-conditioned H: a large step in x)
         * still leaves */
        tol_p = QP_AS_TIGHT * (eps_abs + eps_rel * nx);
        tol_d = QP_AS_TIGHT * (eps_abs + eps_rel * maxf(ny, nq));
        /* The update: every inactive row beyond a bound in, every active row with a multiplier
         * of the wrong sign out (Hintermueller-Ito-Kunisch). Where that has not settled within
         * QP_AS_SINGLE working sets (the full update can cycle with general rows), one change
         * per working set: the worst wrong-signed multiplier out, else the worst violated row
         * in. */
        {
            const bool single = it >= (uint32_t)QP_AS_SINGLE;
            float worst_v = 0.0f;
            float worst_l = 0.0f;
            size_t best_v = SIZE_MAX;
            size_t best_l = SIZE_MAX;
            int8_t side_v = 0;
            for (k = 0; k < m + n; ++k) { /* inactive rows beyond a bound */
                const size_t id = k;
                float c;
                float lo;
                float hi;
                if (id < m) {
                    if (ws->ract[id] != 0 || ws->rneg[id] == QP_NONE) {
                        continue;
                    }
                    c = xc[ws->rpos[id]] - xc[ws->rneg[id]];
                    lo = v->l[id];
                    hi = v->u[id];
                } else {
                    if (ws->act[id - m] != 0) {
                        continue;
                    }
                    c = xc[id - m];
                    lo = ws->as_lo[id - m];
                    hi = ws->as_hi[id - m];
                }
                if (c > hi + tol_p || c < lo - tol_p) {
                    const int8_t sd = (c > hi + tol_p) ? 1 : -1;
                    const float viol = (sd > 0) ? c - hi : lo - c;
                    if (!single) {
                        *qp_con_side(ws, id) = sd;
                        changed = true;
                    } else if (viol > worst_v) {
                        worst_v = viol;
                        best_v = id;
                        side_v = sd;
                    }
                }
            }
            for (a = 0; a < nw; ++a) { /* active rows with a multiplier of the wrong sign */
                const size_t id = ws->widx[a];
                int8_t *side = qp_con_side(ws, id);
                const bool fixed = id >= m && ws->as_lo[id - m] == ws->as_hi[id - m];
                if (!fixed && ((*side > 0 && lam[a] < -tol_d) || (*side < 0 && lam[a] > tol_d))) {
                    if (!single) {
                        *side = 0;
                        changed = true;
                    } else if (absf(lam[a]) > worst_l) {
                        worst_l = absf(lam[a]);
                        best_l = id;
                    }
                }
            }
            if (single && best_l != SIZE_MAX) {
                *qp_con_side(ws, best_l) = 0;
                changed = true;
            } else if (single && best_v != SIZE_MAX) {
                *qp_con_side(ws, best_v) = side_v;
                changed = true;
                if (nw == n) { /* W pins x already (a vertex): the least binding row leaves */
                    size_t amin = SIZE_MAX;
                    float lmin = INFINITY;
                    for (a = 0; a < nw; ++a) {
                        const size_t id = ws->widx[a];
                        if (!(id >= m && ws->as_lo[id - m] == ws->as_hi[id - m]) &&
                            absf(lam[a]) < lmin) {
                            lmin = absf(lam[a]);
                            amin = a;
                        }
                    }
                    if (amin != SIZE_MAX) {
                        *qp_con_side(ws, ws->widx[amin]) = 0;
                    }
                }
            }
        }
        if (!changed) {
            settled = true;
            break;
        }
    }
    if (!settled) {
        return 0;
    }
    tol_d = eps_abs + eps_rel * maxf(ny, nq);

    /* KKT test of the candidate (box rows clipped to the merged box): every row within its
     * bounds to tol_p; multipliers of the right sign to tol_d (either sign where lo = hi);
     * stationarity H x + q + C^T y computed, row i within the larger of ADMM's eps_dual and the
     * round-off bound of its float32 evaluation 2 n FLT_EPSILON (sum_j |H_ij| ||x||_inf + |q_i| +
     * (|C|^T |y|)_i). Where it fails, one step of iterative refinement on the working set
     * (d = -H^-1 res, projected so that C_W (x + d) = b_W, the multipliers corrected
     * likewise), then the test again. */
    for (it = 0u; it < 2u; ++it) {
        bool pass = true;
        float nhx = 0.0f;
        float dual = 0.0f;
        float xhx = 0.0f;
        float qx = 0.0f;
        float prim = 0.0f;
        nx = 0.0f;
        for (i = 0; i < n; ++i) {
            xc[i] = clampf(xc[i], ws->as_lo[i], ws->as_hi[i]);
            nx = maxf(nx, absf(xc[i]));
            sa[i] = 0.0f;
        }
        ny = 0.0f;
        for (a = 0; a < nw; ++a) {
            const size_t id = ws->widx[a];
            const int8_t side = *qp_con_side(ws, id);
            size_t p;
            size_t qn;
            const bool fixed = id >= m && ws->as_lo[id - m] == ws->as_hi[id - m];
            qp_con_cols(ws, id, &p, &qn);
            sa[p] += absf(lam[a]);
            if (qn != QP_NONE) {
                sa[qn] += absf(lam[a]);
            }
            ny = maxf(ny, absf(lam[a]));
            if (!fixed && ((side > 0 && lam[a] < -tol_d) || (side < 0 && lam[a] > tol_d))) {
                pass = false;
            }
        }
        for (k = 0; k < m; ++k) {
            if (ws->rneg[k] != QP_NONE) {
                const float c = xc[ws->rpos[k]] - xc[ws->rneg[k]];
                const float viol = maxf(c - v->u[k], v->l[k] - c);
                prim = maxf(prim, viol);
            }
        }
        tol_p = eps_abs + eps_rel * nx;
        if (!(prim <= tol_p)) {
            pass = false;
        }
        /* s (n) = C_W^T lam, as in qp_as_primal */
        for (i = 0; i < n; ++i) {
            s[i] = 0.0f;
        }
        for (a = 0; a < nw; ++a) {
            size_t p;
            size_t qn;
            qp_con_cols(ws, ws->widx[a], &p, &qn);
            s[p] += lam[a];
            if (qn != QP_NONE) {
                s[qn] -= lam[a];
            }
        }
        for (i = 0; i < n; ++i) {
            const float hx = sl_qp_dot(ws->H + i * n, xc, n);
            nhx = maxf(nhx, absf(hx));
            rr[i] = hx + v->q[i] + s[i];
            dual = maxf(dual, absf(rr[i]));
            xhx += xc[i] * hx;
            qx += v->q[i] * xc[i];
        }
        r->eps_dual = eps_abs + eps_rel * maxf(maxf(nhx, norm_inf(s, n)), nq);
        for (i = 0; i < n; ++i) {
            const float bound = 2.0f * (float)n * FLT_EPSILON *
                                (ws->habs[i] * nx + absf(v->q[i]) + sa[i]);
            if (!(absf(rr[i]) <= maxf(r->eps_dual, bound))) {
                pass = false;
            }
        }
        r->prim = maxf(prim, 0.0f);
        r->eps_prim = tol_p;
        r->dual = dual;
        r->obj = 0.5f * xhx + qx;
        if (!isfinite(r->dual) || !isfinite(r->obj)) {
            return 0;
        }
        if (pass) {
            break;
        }
        if (it == 1u || !(prim <= tol_p)) {
            return 0;
        }
        /* refinement: d = -H^-1 res; mu = M_W^-1 (C_W d + C_W x - b_W); x += d - G C_W^T mu;
         * lam += mu. rr (n) <- d; sa (n) <- the correction's s. */
        ++*iters;
        for (i = 0; i < n; ++i) {
            rr[i] = -rr[i];
        }
        qp_chol_solve(ws->LH, rr, n);
        for (a = 0; a < nw; ++a) {
            const size_t id = ws->widx[a];
            s[a] = qp_con_dot(ws, id, rr) + qp_con_dot(ws, id, xc) -
                   qp_con_bound(ws, v, id, *qp_con_side(ws, id));
        }
        if (nw > 0u) {
            qp_chol_solve(ws->S, s, nw);
        }
        for (a = 0; a < nw; ++a) {
            lam[a] += s[a];
        }
        qp_as_primal(ws, nw, s, sa, rr, rr); /* rr <- d - G C_W^T mu (s holds mu, sa scratch) */
        for (i = 0; i < n; ++i) {
            xc[i] += rr[i];
        }
        for (a = 0; a < nw; ++a) {
            const size_t id = ws->widx[a];
            if (id >= m) {
                xc[id - m] = qp_con_bound(ws, v, id, ws->act[id - m]);
            }
        }
    }

    /* accepted: x, z = (C x clipped to the row bounds), y (duals of W; a merged box row's dual
     * goes to the singleton row that gave the binding bound, if one did) */
    for (k = 0; k < m + n; ++k) {
        ws->y[k] = 0.0f;
    }
    for (a = 0; a < nw; ++a) {
        const size_t id = ws->widx[a];
        ws->y[id] = lam[a]; /* y's layout: rows, then the box */
    }
    for (k = 0; k < m; ++k) {
        if (ws->rneg[k] == QP_NONE) {
            const size_t c = ws->rpos[k];
            const int8_t side = ws->act[c];
            if ((side > 0 && v->u[k] == ws->as_hi[c] && v->u[k] < v->ub[c]) ||
                (side < 0 && v->l[k] == ws->as_lo[c] && v->l[k] > v->lb[c])) {
                ws->y[k] = ws->y[m + c];
                ws->y[m + c] = 0.0f;
            }
        }
    }
    for (i = 0; i < n; ++i) {
        ws->x[i] = xc[i];
        ws->z[m + i] = clampf(xc[i], v->lb[i], v->ub[i]);
    }
    for (k = 0; k < m; ++k) {
        const size_t qn = ws->rneg[k];
        const float c = (qn == QP_NONE) ? xc[ws->rpos[k]] : xc[ws->rpos[k]] - xc[qn];
        ws->z[k] = clampf(c, v->l[k], v->u[k]);
    }
    return 1;
}
#endif

/* ----------------------------------------------------------------------------- solve -- */

static sl_err_t qp_check_vectors(const sl_qp_workspace_t *ws, const qp_vecs_t *v)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    size_t i;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v->q[i]) || isnan(v->lb[i]) || isnan(v->ub[i])) {
            return SL_ERR_NONFINITE;
        }
    }
    for (i = 0; i < m; ++i) {
        if (isnan(v->l[i]) || isnan(v->u[i])) {
            return SL_ERR_NONFINITE;
        }
    }
    for (i = 0; i < n; ++i) {
        if (v->lb[i] > v->ub[i] || inf_hi(v->lb[i]) || inf_lo(v->ub[i])) {
            return SL_ERR_RANGE;
        }
    }
    for (i = 0; i < m; ++i) {
        if (v->l[i] > v->u[i] || inf_hi(v->l[i]) || inf_lo(v->u[i])) {
            return SL_ERR_RANGE;
        }
    }
    return SL_OK;
}

sl_err_t sl_qp_solve(sl_qp_workspace_t *ws, const float *q, const float *l, const float *u,
                     const float *lb, const float *ub, sl_qp_solution_t *sol, sl_qp_info_t *info)
{
    const sl_qp_settings_t *s;
    sl_qp_cycle_fn_t cyc;
    qp_vecs_t v;
    qp_res_t r;
    sl_qp_status_t status = SL_QP_UNSOLVED;
    bool have_res = false;
    bool finite = true;
    bool warm;
    uint32_t as_iter = 0u;
    uint32_t t0 = 0u;
    uint32_t iter = 0u;
    size_t n;
    size_t m;
    size_t j;
    sl_err_t err;

    if (info != NULL) {
        info->status = SL_QP_UNSOLVED;
        info->iter = 0u;
        info->prim_res = INFINITY;
        info->dual_res = INFINITY;
        info->obj_val = 0.0f;
        info->cycles = 0u;
        info->as_iter = 0u;
    }
    if (ws == NULL || q == NULL || lb == NULL || ub == NULL || sol == NULL) {
        return SL_ERR_NULL;
    }
    if (ws->magic != QP_MAGIC) {
        return SL_ERR_STATE;
    }
    if (ws->m > 0u && (l == NULL || u == NULL)) {
        return SL_ERR_NULL;
    }
    v.q = q;
    v.l = l;
    v.u = u;
    v.lb = lb;
    v.ub = ub;
    err = qp_check_vectors(ws, &v);
    if (err != SL_OK) {
        return err;
    }

    s = &ws->settings;
    cyc = s->cycle_fn;
    n = (size_t)ws->n;
    m = (size_t)ws->m;
    if (cyc != NULL) {
        t0 = cyc();
    }
    warm = s->warm_start && ws->have_iterate;
    if (!warm) {
        sl_qp_reset_iterate(ws);
    }
    r.prim = INFINITY;
    r.dual = INFINITY;
    r.obj = 0.0f;

#if SL_QP_ACTIVE_SET
    /* The deadline is checked before each working set (a zero budget does no work at all) and
     * once more after the path: a solution found late is DEADLINE_REACHED, never a late input. */
    if (ws->have_g && !(cyc != NULL && s->max_cycles == 0u)) {
        int as = qp_active_set(ws, &v, warm, &r, &as_iter, t0);
        if (as == 0 && warm) { /* a misleading warm working set: once more from the empty one */
            uint32_t more = 0u;
            as = qp_active_set(ws, &v, false, &r, &more, t0);
            as_iter += more;
        }
        if (as > 0 && cyc != NULL && (uint32_t)(cyc() - t0) >= s->max_cycles) {
            as = -2; /* solved, but after the budget */
        }
        if (as > 0) {
            status = SL_QP_SOLVED;
            have_res = true;
        } else if (as == -1) {
            status = SL_QP_PRIMAL_INFEASIBLE;
            have_res = true;
        } else if (as == -2) {
            status = SL_QP_DEADLINE_REACHED;
            have_res = true; /* no residual evaluation after the budget: the status stays */
        }
    }
#endif
    while (status != SL_QP_SOLVED && status != SL_QP_PRIMAL_INFEASIBLE &&
           status != SL_QP_DEADLINE_REACHED) {
        if (cyc != NULL && (uint32_t)(cyc() - t0) >= s->max_cycles) {
            status = SL_QP_DEADLINE_REACHED;
            break;
        }
        if (iter >= s->max_iter) {
            status = SL_QP_MAX_ITER_REACHED;
            break;
        }
        qp_linear_cost(ws, &v);
        qp_primal_update(ws);
        qp_project(ws, &v);
        qp_dual_update(ws);
        ++iter;
        have_res = false;
        if (s->check_termination > 0u && iter % s->check_termination == 0u) {
            finite = qp_residuals(ws, &v, &r);
            have_res = true;
            if (!finite) {
                break;
            }
            if (qp_converged(&r)) {
                status = SL_QP_SOLVED;
                break;
            }
            if (qp_primal_infeasible(ws, &v)) {
                status = SL_QP_PRIMAL_INFEASIBLE;
                break;
            }
            if (qp_dual_infeasible(ws, &v)) {
                status = SL_QP_DUAL_INFEASIBLE;
                break;
            }
        }
    }
    if (!have_res) { /* stopped between checks: evaluate the returned iterate */
        finite = qp_residuals(ws, &v, &r);
        if (finite && qp_converged(&r)) {
            status = SL_QP_SOLVED;
        }
    }
    if (!finite) { /* diverged (e.g. extreme data): return a safe, finite point, start cold */
        status = SL_QP_UNSOLVED;
        sl_qp_reset_iterate(ws);
    }

    for (j = 0; j < n; ++j) {
        sol->z[j] = clampf(ws->x[j], lb[j], ub[j]);
        sol->y_box[j] = ws->y[m + j];
    }
    for (j = 0; j < m; ++j) {
        sol->y[j] = ws->y[j];
    }
    ws->have_iterate = finite && status != SL_QP_PRIMAL_INFEASIBLE &&
                       status != SL_QP_DUAL_INFEASIBLE;
    if (info != NULL) {
        info->status = status;
        info->iter = iter;
        info->prim_res = r.prim;
        info->dual_res = r.dual;
        info->obj_val = r.obj;
        info->cycles = (cyc != NULL) ? (uint32_t)(cyc() - t0) : 0u;
        info->as_iter = as_iter;
    }
    return SL_OK;
}
