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
/* avr-libc maps sqrtf to sqrt (double is 32 bits there): cast explicitly, no promotion. */
static float sqrt_f(float a)
{
#if defined(__AVR__)
    return (float)sqrt((double)a);
#else
    return sqrtf(a);
#endif
}
static float maxf(float a, float b) { return (a > b) ? a : b; }
static float minf(float a, float b) { return (a < b) ? a : b; }
static float clampf(float v, float lo, float hi) { return (v < lo) ? lo : ((v > hi) ? hi : v); }
static bool inf_hi(float v) { return v >= SL_QP_INFTY; }
static bool inf_lo(float v) { return v <= -SL_QP_INFTY; }
static size_t tri_row(size_t i) { return (i * (i + 1u)) / 2u; }

/* ---------------------------------------------------------------- offline work (setup) -- */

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

/* Solves L L^T v = b in place. L (n(n+1)/2) packed as qp_factor leaves it; b (n) -> v (n). */
static void qp_chol_solve(const float *L, float *b, size_t n)
{
    size_t i;
    size_t k;
    for (i = 0; i < n; ++i) { /* forward: L w = b */
        const size_t ri = tri_row(i);
        float s = b[i];
        for (k = 0; k < i; ++k) {
            s -= L[ri + k] * b[k];
        }
        b[i] = s * L[ri + i];
    }
    for (i = n; i-- > 0;) { /* backward, column by column: L^T v = w */
        const size_t ri = tri_row(i);
        const float vi = b[i] * L[ri + i];
        b[i] = vi;
        for (k = 0; k < i; ++k) {
            b[k] -= L[ri + k] * vi;
        }
    }
}

#if SL_QP_ACTIVE_SET
/* G (n x n, full) = H^-1 for the box-only active-set path, from the Cholesky factor of H (kept
 * in LH), one column at a time (xt as scratch). false (no G) if H is not clearly positive
 * definite: a pivot below 1e-6 max|H_ii| (e.g. a semidefinite H). Cost n^3 / 6 + n^3, once. */
static bool qp_invert_h(sl_qp_workspace_t *ws, const float *H, size_t n, float hmax)
{
    size_t i;
    size_t j;
    if (!qp_factor(ws->LH, H, NULL, n, 0u, 0.0f, 0.0f, 1.0e-6f * maxf(hmax, 1.0e-30f), 0.0f)) {
        return false;
    }
    for (i = 0; i < n; ++i) {
        float a = 0.0f;
        for (j = 0; j < n; ++j) {
            a += absf(H[i * n + j]);
        }
        ws->habs[i] = a;
    }
    for (j = 0; j < n; ++j) {
        for (i = 0; i < n; ++i) {
            ws->xt[i] = (i == j) ? 1.0f : 0.0f;
        }
        qp_chol_solve(ws->LH, ws->xt, n);
        for (i = 0; i < n; ++i) {
            if (!isfinite(ws->xt[i])) {
                return false;
            }
            ws->G[i * n + j] = ws->xt[i];
        }
    }
    for (i = 0; i < n; ++i) { /* exactly symmetric */
        for (j = 0; j < i; ++j) {
            const float a = 0.5f * (ws->G[i * n + j] + ws->G[j * n + i]);
            ws->G[i * n + j] = a;
            ws->G[j * n + i] = a;
        }
    }
    return true;
}
#endif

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
                         uint32_t n_in, uint32_t m_in, const sl_qp_settings_t *settings)
{
    /* Every check that needs no factorisation comes first, with *ws untouched. L is then
     * factored in place (no second n(n+1)/2 array on the stack): if that fails, ws is marked
     * not set up. */
    size_t n;
    size_t m;
    size_t i;
    size_t j;
    float hmax = 0.0f;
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

    /* From here on L is overwritten: a failure leaves ws "not set up" (SL_ERR_STATE). */
    /* Convexity: H + sigma I must factor, with round-off slack relative to H's scale. */
    if (!qp_factor(ws->L, H, A, n, 0u, settings->sigma, 0.0f, -1.0e-5f * maxf(hmax, 1.0f),
                   settings->sigma)) {
        ws->magic = 0u;
        return SL_ERR_RANGE;
    }
    /* K = H + (sigma + rho) I + rho A^T A: the box rows add rho I. */
    if (!qp_factor(ws->L, H, A, n, m, settings->sigma + settings->rho, settings->rho, 0.0f,
                   0.0f)) {
        ws->magic = 0u;
        return SL_ERR_RANGE;
    }
#if SL_QP_ACTIVE_SET
    ws->have_g = (m == 0u) && qp_invert_h(ws, H, n, hmax);
#endif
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
    for (k = 0; k < m; ++k) {
        const float *row = ws->A + k * n;
        float s = 0.0f;
        for (j = 0; j < n; ++j) {
            s += row[j] * x[j];
        }
        out[k] = s;
    }
    for (j = 0; j < n; ++j) {
        out[m + j] = x[j];
    }
}

/* out (n) = C^T v for v (m+n). */
static void qp_mul_ct(const sl_qp_workspace_t *ws, const float *v, float *out)
{
    const size_t n = (size_t)ws->n;
    const size_t m = (size_t)ws->m;
    size_t k;
    size_t j;
    for (j = 0; j < n; ++j) {
        out[j] = v[m + j];
    }
    for (k = 0; k < m; ++k) {
        const float *row = ws->A + k * n;
        const float vk = v[k];
        for (j = 0; j < n; ++j) {
            out[j] += row[j] * vk;
        }
    }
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

/* ------------------------------------------------------ exact active set (m = 0 only) -- */

#if SL_QP_ACTIVE_SET

/* Equality-constrained solve on the active set act (na indices in aidx, each fixed at its
 * bound): x = x0 - G_:A lam with G_AA lam = x0_A - b_A (x0 = -G q, given). Writes x (n) and
 * lam (na) = the duals y_A. false if G_AA does not factor (round-off on a large active set). */
static bool qp_as_solve(sl_qp_workspace_t *ws, const qp_vecs_t *v, const float *x0, size_t na,
                        float *x, float *lam)
{
    const size_t n = (size_t)ws->n;
    const float *G = ws->G;
    float *S = ws->S;
    size_t a;
    size_t b;
    size_t k;
    size_t i;
    for (i = 0; i < n; ++i) {
        x[i] = x0[i];
    }
    if (na == 0u) {
        return true;
    }
    /* S = chol(G_AA), packed lower, diagonal slots 1/L_ii (as qp_factor) */
    for (a = 0; a < na; ++a) {
        const size_t ra = tri_row(a);
        const float *ga = G + (size_t)ws->aidx[a] * n;
        for (b = 0; b <= a; ++b) {
            const size_t rb = tri_row(b);
            float sum = ga[ws->aidx[b]];
            for (k = 0; k < b; ++k) {
                sum -= S[ra + k] * S[rb + k];
            }
            if (a == b) {
                if (!(sum > 0.0f) || !isfinite(sum)) {
                    return false;
                }
                S[ra + a] = 1.0f / sqrt_f(sum);
            } else {
                S[ra + b] = sum * S[rb + b];
            }
        }
    }
    for (a = 0; a < na; ++a) {
        const size_t j = ws->aidx[a];
        lam[a] = x0[j] - ((ws->act[j] > 0) ? v->ub[j] : v->lb[j]);
    }
    qp_chol_solve(S, lam, na);
    for (a = 0; a < na; ++a) { /* x -= lam_a G[aidx[a], :] (G symmetric: a contiguous row) */
        const float *ga = G + (size_t)ws->aidx[a] * n;
        const float la = lam[a];
        for (i = 0; i < n; ++i) {
            x[i] -= la * ga[i];
        }
    }
    for (a = 0; a < na; ++a) {
        const size_t j = ws->aidx[a];
        x[j] = (ws->act[j] > 0) ? v->ub[j] : v->lb[j];
    }
    return true;
}

/* Refinement on the current active set (its G_AA factor in S): d = d0 - G_:A mu with
 * G_AA mu = d0_A; x += d on the free variables; mu (na) out in lam. d0 (n) is overwritten. */
static bool qp_as_refine(sl_qp_workspace_t *ws, float *d0, size_t na, float *x, float *lam)
{
    const size_t n = (size_t)ws->n;
    size_t a;
    size_t i;
    for (a = 0; a < na; ++a) {
        lam[a] = d0[ws->aidx[a]];
    }
    if (na > 0u) {
        qp_chol_solve(ws->S, lam, na);
    }
    for (a = 0; a < na; ++a) {
        const float *ga = ws->G + (size_t)ws->aidx[a] * n;
        const float la = lam[a];
        for (i = 0; i < n; ++i) {
            d0[i] -= la * ga[i];
        }
    }
    for (i = 0; i < n; ++i) {
        if (ws->act[i] == 0) {
            x[i] += d0[i];
        }
    }
    return true;
}

/* The box-only exact path (see qp.h): primal-dual active set from the warm iterate's active
 * set (warm) or the empty one, at most SL_QP_AS_MAX_ITER solves, then the KKT test. On
 * acceptance x, z, y hold the solution and r its residuals; otherwise x, z, y are unchanged.
 * Scratch: work (n) = -H^-1 q, xt (n) = candidate x, x_prev (n) = candidate y, zt (n) = lam,
 * y_prev (n) = the stationarity residual. *iters = solves done. */
static bool qp_active_set(sl_qp_workspace_t *ws, const qp_vecs_t *v, bool warm, qp_res_t *r,
                          uint32_t *iters)
{
    const size_t n = (size_t)ws->n;
    const float eps_abs = ws->settings.eps_abs;
    const float eps_rel = ws->settings.eps_rel;
    const float rho_inv = 1.0f / ws->settings.rho;
    float *x0 = ws->work;
    float *xc = ws->xt;
    float *yc = ws->x_prev;
    float *lam = ws->zt;
    float nx = 0.0f;
    float ny = 0.0f;
    float nhx = 0.0f;
    float nq = 0.0f;
    float dual = 0.0f;
    float xhx = 0.0f;
    float qx = 0.0f;
    float tol_p;
    float tol_d;
    size_t na;
    size_t i;
    uint32_t it;
    bool settled = false;

    *iters = 0u;
    for (i = 0; i < n; ++i) { /* x0 = -H^-1 q (Cholesky: backward stable) */
        x0[i] = -v->q[i];
        nq = maxf(nq, absf(v->q[i]));
    }
    qp_chol_solve(ws->LH, x0, n);
    for (i = 0; i < n; ++i) {
        int8_t a = 0;
        if (warm) {
            const float w = ws->x[i] + rho_inv * ws->y[i];
            if (w > v->ub[i] && !inf_hi(v->ub[i])) {
                a = 1;
            } else if (w < v->lb[i] && !inf_lo(v->lb[i])) {
                a = -1;
            }
        }
        ws->act[i] = a;
    }
    for (it = 0u; it < (uint32_t)SL_QP_AS_MAX_ITER; ++it) {
        bool changed = false;
        na = 0u;
        for (i = 0; i < n; ++i) {
            if (ws->act[i] != 0) {
                ws->aidx[na++] = (uint8_t)i;
            }
        }
        ++*iters;
        if (!qp_as_solve(ws, v, x0, na, xc, lam)) {
            return false;
        }
        for (i = 0; i < n; ++i) {
            yc[i] = 0.0f;
        }
        nx = 0.0f;
        ny = 0.0f;
        for (i = 0; i < na; ++i) {
            yc[ws->aidx[i]] = lam[i];
            ny = maxf(ny, absf(lam[i]));
        }
        for (i = 0; i < n; ++i) {
            nx = maxf(nx, absf(xc[i]));
        }
        tol_p = eps_abs + eps_rel * nx;
        tol_d = eps_abs + eps_rel * maxf(ny, nq);
        for (i = 0; i < n; ++i) {
            const int8_t a = ws->act[i];
            int8_t b = a;
            if (a == 0) {
                if (xc[i] > v->ub[i] + tol_p) {
                    b = 1;
                } else if (xc[i] < v->lb[i] - tol_p) {
                    b = -1;
                }
            } else if ((a > 0 && yc[i] < -tol_d) || (a < 0 && yc[i] > tol_d)) {
                b = 0;
            }
            if (b != a) {
                ws->act[i] = b;
                changed = true;
            }
        }
        if (!changed) {
            settled = true;
            break;
        }
    }
    if (!settled) {
        return false;
    }
    /* KKT test on the clipped candidate: stationarity computed, as ADMM's dual residual.
     * Stationarity holds by construction (H x + q + y = 0); computed in float32 it is
     * round-off plus the error of G in the active-set correction: accept row i within the
     * larger of ADMM's tolerance and the round-off bound of its evaluation,
     * 2 n FLT_EPSILON (sum_j |H_ij| ||x||_inf + |q_i| + |y_i|). If a row fails, one step of
     * iterative refinement (the same solve for the residual, active variables fixed), then
     * the test again. */
    for (i = 0; i < n; ++i) {
        xc[i] = clampf(xc[i], v->lb[i], v->ub[i]);
    }
    for (it = 0u; it < 2u; ++it) {
        bool pass = true;
        float *rr = ws->y_prev;
        nhx = 0.0f;
        dual = 0.0f;
        xhx = 0.0f;
        qx = 0.0f;
        r->eps_dual = 0.0f;
        for (i = 0; i < n; ++i) {
            const float hx = sl_qp_dot(ws->H + i * n, xc, n);
            nhx = maxf(nhx, absf(hx));
            rr[i] = hx + v->q[i] + yc[i];
            dual = maxf(dual, absf(rr[i]));
            xhx += xc[i] * hx;
            qx += v->q[i] * xc[i];
        }
        r->eps_dual = eps_abs + eps_rel * maxf(maxf(nhx, ny), nq);
        for (i = 0; i < n; ++i) {
            const float bound = 2.0f * (float)n * FLT_EPSILON *
                                (ws->habs[i] * nx + absf(v->q[i]) + absf(yc[i]));
            if (!(absf(rr[i]) <= maxf(r->eps_dual, bound)) ||
                (ws->act[i] > 0 && yc[i] < -tol_d) || (ws->act[i] < 0 && yc[i] > tol_d)) {
                pass = false;
            }
        }
        r->prim = 0.0f;
        r->eps_prim = eps_abs + eps_rel * nx;
        r->dual = dual;
        r->obj = 0.5f * xhx + qx;
        if (!isfinite(r->dual) || !isfinite(r->obj)) {
            return false;
        }
        if (pass) {
            break;
        }
        if (it == 1u) {
            return false;
        }
        /* refinement: d = -H^-1 r - G_:A mu, G_AA mu = (-H^-1 r)_A; x += d (free), y_A += mu */
        ++*iters;
        for (i = 0; i < n; ++i) {
            x0[i] = -rr[i];
        }
        qp_chol_solve(ws->LH, x0, n);
        if (!qp_as_refine(ws, x0, na, xc, lam)) {
            return false;
        }
        ny = 0.0f;
        for (i = 0; i < na; ++i) {
            yc[ws->aidx[i]] += lam[i];
            ny = maxf(ny, absf(yc[ws->aidx[i]]));
        }
        nx = 0.0f;
        for (i = 0; i < n; ++i) {
            xc[i] = clampf(xc[i], v->lb[i], v->ub[i]);
            nx = maxf(nx, absf(xc[i]));
        }
    }
    for (i = 0; i < n; ++i) {
        ws->x[i] = xc[i];
        ws->z[i] = xc[i];
        ws->y[i] = yc[i];
    }
    return true;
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
    if (m == 0u && ws->have_g && !(cyc != NULL && (uint32_t)(cyc() - t0) >= s->max_cycles) &&
        qp_active_set(ws, &v, warm, &r, &as_iter)) {
        status = SL_QP_SOLVED;
        have_res = true;
    }
#endif
    while (status != SL_QP_SOLVED) {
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
