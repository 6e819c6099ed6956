/* softloop bench solver: our DeePC step (predict/deepc.c + predict/qp.c on the paper-size model
 * header) and OSQP embedded (generated at build time by host.codegen.solver_bench) on every
 * problem of the generated closed-loop sequence (problems.h), each compared with the host's
 * double-precision optimum. One JSON line out (stdout on the host, semihosting on the M4).
 *
 * Counting: on the host, callgrind counts the instructions inside sb_ours_step and
 * sb_osqp_step (noinline); on the Cortex-M4 (QEMU, -icount shift=0) the harness reads SysTick
 * around each call (platform hooks sb_count_*), calibrated against a loop of known length, minus
 * the cost of an empty measurement.
 *
 * The OSQP step gets the same work as ours: q = F_ini z_ini + F_ref y_ref (the same loop as
 * deepc.c's), osqp_update_data_vec(q), the previous solution shifted one step as the warm start
 * (osqp_warm_start), osqp_solve. Ours: sl_deepc_step (gathers z_ini from its windows, q, shifted
 * warm start, sl_qp_solve); the sample of the step is pushed before the counted call.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "predict/deepc.h"
#include "problems.h"

#include "osqp.h"
#include "sb_workspace.h"

#if !defined(SL_DEEPC_ENABLED)
#error "build with -DSL_MODEL_HEADER naming the generated paper_deepc.h"
#endif

#define NQ ((size_t)SL_QP_N)
#define NZ ((size_t)SL_MODEL_NZ_INI)
#define NREF ((size_t)(SL_MODEL_HORIZON * SL_MODEL_NY))
#define NU ((size_t)SL_MODEL_NU)

/* ---- platform hooks (sb_host.c / m4/sb_m4.c) ---- */
void sb_puts(const char *s);
void sb_count_begin(void);
uint64_t sb_count_end(void); /* instructions since sb_count_begin (0 on the host) */
void sb_exit(int ok);

static sl_deepc_workspace_t g_dc;
static float g_u_out[SL_MODEL_NU];
static sl_deepc_info_t g_info;
static OSQPFloat g_q[SL_QP_N];
static OSQPFloat g_xw[SL_QP_N];
static OSQPFloat g_yw[SL_QP_N];
static const float *g_z;
static const float *g_yr;
static const float *g_up;

/* q (n) = F_ini z (n x NZ) + F_ref y_ref (n x NREF): as deepc.c computes it (same loops). */
static void sb_linear_cost(const float *z, const float *yr, OSQPFloat *q)
{
    size_t i;
    for (i = 0; i < NQ; ++i) {
        q[i] = sl_qp_dot(sl_model_F_ini + i * NZ, z, NZ) + sl_qp_dot(sl_model_F_ref + i * NREF, yr, NREF);
    }
}

__attribute__((noinline)) void sb_ours_step(void)
{
    (void)sl_deepc_step(&g_dc, g_yr, g_up, g_u_out, &g_info);
}

__attribute__((noinline)) void sb_osqp_step(int shift)
{
    size_t i;
    sb_linear_cost(g_z, g_yr, g_q);
    osqp_update_data_vec(&sb_solver, g_q, NULL, NULL);
    if (shift) {
        const OSQPFloat *x = sb_solver.solution->x;
        const OSQPFloat *y = sb_solver.solution->y;
        for (i = 0; i < NQ; ++i) {
            const size_t src = (i + NU < NQ) ? i + NU : i;
            g_xw[i] = x[src];
            g_yw[i] = y[src];
        }
        osqp_warm_start(&sb_solver, g_xw, g_yw);
    }
    osqp_solve(&sb_solver);
}

__attribute__((noinline)) void sb_empty(void) { __asm__ volatile("" ::: "memory"); }

/* ---- tiny JSON writer (no printf: newlib-nano has no float printing) ---- */
static char g_line[2048];
static char *g_o;
static void put_s(const char *s) { while (*s) *g_o++ = *s++; }
static void put_u(uint64_t v)
{
    char t[24];
    int n = 0;
    do { t[n++] = (char)('0' + (int)(v % 10u)); v /= 10u; } while (v);
    while (n) *g_o++ = t[--n];
}
static void put_kv_u(const char *k, uint64_t v) { put_s(", \""); put_s(k); put_s("\": "); put_u(v); }
/* a non-negative double as "mantissa e exponent" with 6 digits */
static void put_kv_d(const char *k, double v)
{
    int e = 0;
    put_s(", \""); put_s(k); put_s("\": ");
    if (!(v == v) || v > 1e300) { put_s("null"); return; }
    if (v < 0) { *g_o++ = '-'; v = -v; }
    if (v == 0.0) { put_s("0"); return; }
    while (v >= 10.0) { v /= 10.0; ++e; }
    while (v < 1.0) { v *= 10.0; --e; }
    put_u((uint64_t)v);
    *g_o++ = '.';
    { uint64_t f = (uint64_t)((v - (double)(uint64_t)v) * 1e6 + 0.5); char t[7]; int i;
      for (i = 5; i >= 0; --i) { t[i] = (char)('0' + (int)(f % 10u)); f /= 10u; } t[6] = 0; put_s(t); }
    *g_o++ = 'e';
    if (e < 0) { *g_o++ = '-'; e = -e; }
    put_u((uint64_t)e);
}

typedef struct {
    uint64_t insn_sum, insn_max, insn_min;
    uint64_t iter_sum, as_iter_sum, unsolved;
    double diff_u0, diff_horizon;
} sb_stats_t;

static void stats_put(const char *p, const sb_stats_t *s, uint32_t np)
{
    char k[64];
    size_t lp = strlen(p);
    memcpy(k, p, lp);
#define KEY(x) (strcpy(k + lp, x), k)
    put_kv_u(KEY("insn_sum"), s->insn_sum);
    put_kv_u(KEY("insn_max"), s->insn_max);
    put_kv_u(KEY("insn_min"), s->insn_min);
    put_kv_u(KEY("iter_sum"), s->iter_sum);
    put_kv_u(KEY("as_iter_sum"), s->as_iter_sum);
    put_kv_u(KEY("not_solved"), s->unsolved);
    put_kv_d(KEY("max_diff_rel_u0"), s->diff_u0);
    put_kv_d(KEY("max_diff_rel"), s->diff_horizon);
    (void)np;
#undef KEY
}

static double max_rel(const double *ref, const float *x, size_t n)
{
    double m = 0.0;
    size_t i;
    for (i = 0; i < n; ++i) {
        const double d = fabs((double)x[i] - ref[i]) / SB_U_RANGE;
        m = (d > m || !(d == d)) ? d : m;
    }
    return m;
}

int sb_main(void)
{
    sl_deepc_settings_t st;
    sb_stats_t ours, os;
    uint64_t overhead = 0;
    uint32_t k;
    size_t j;
    int ok = 1, consistent = 1, shift = 1;

    memset(&ours, 0, sizeof ours);
    memset(&os, 0, sizeof os);
    ours.insn_min = os.insn_min = UINT64_MAX;
    sl_deepc_settings_default(&st);
    if (sl_deepc_init(&g_dc, &st) != SL_OK) {
        sb_puts("{\"error\": \"sl_deepc_init failed\"}\n");
        sb_exit(0);
        return 1;
    }
    for (k = 0; k < 8u; ++k) { /* the cost of an empty measurement */
        uint64_t c;
        sb_count_begin();
        sb_empty();
        c = sb_count_end();
        overhead = (k == 0u || c < overhead) ? c : overhead;
    }
    for (k = 0; k < SB_NPROB; ++k) {
        const float *z = sb_z_ini[k];
        uint64_t c;
        float uo[SL_QP_N];
        /* the new sample(s): all T_INI at the first step, then the newest */
        for (j = (k == 0u) ? 0u : (size_t)SL_MODEL_T_INI - 1u; j < (size_t)SL_MODEL_T_INI; ++j) {
            float u[SL_MODEL_NU], y[SL_MODEL_NY];
            size_t i;
            for (i = 0; i < NU; ++i) u[i] = z[j * NU + i];
            for (i = 0; i < (size_t)SL_MODEL_NY; ++i) y[i] = z[(size_t)SL_MODEL_T_INI * NU + j * SL_MODEL_NY + i];
            (void)sl_deepc_push(&g_dc, u, y);
        }
        g_z = z;
        g_yr = sb_y_ref[k];
        g_up = sb_u_prev[k];

        sb_count_begin();
        sb_ours_step();
        c = sb_count_end();
        c = (c > overhead) ? c - overhead : 0u;
        if (memcmp(g_dc.z_ini, z, sizeof g_dc.z_ini) != 0) consistent = 0;
        ours.insn_sum += c;
        ours.insn_max = c > ours.insn_max ? c : ours.insn_max;
        ours.insn_min = c < ours.insn_min ? c : ours.insn_min;
        ours.iter_sum += g_info.qp.iter;
        ours.as_iter_sum += g_info.qp.as_iter;
        if (g_info.qp.status != SL_QP_SOLVED || g_info.held) {
            ++ours.unsolved;
        } else {
            double d0 = max_rel(sb_u_opt[k], g_u_out, NU);
            double dh = max_rel(sb_u_opt[k], g_dc.sol.z, NQ);
            ours.diff_u0 = d0 > ours.diff_u0 ? d0 : ours.diff_u0;
            ours.diff_horizon = dh > ours.diff_horizon ? dh : ours.diff_horizon;
        }

        sb_count_begin();
        sb_osqp_step(shift && k > 0u);
        c = sb_count_end();
        c = (c > overhead) ? c - overhead : 0u;
        os.insn_sum += c;
        os.insn_max = c > os.insn_max ? c : os.insn_max;
        os.insn_min = c < os.insn_min ? c : os.insn_min;
        os.iter_sum += (uint64_t)sb_solver.info->iter;
        if (sb_solver.info->status_val != OSQP_SOLVED) ++os.unsolved;
        for (j = 0; j < NQ; ++j) uo[j] = (float)sb_solver.solution->x[j];
        {
            double d0 = max_rel(sb_u_opt[k], uo, NU);
            double dh = max_rel(sb_u_opt[k], uo, NQ);
            os.diff_u0 = d0 > os.diff_u0 ? d0 : os.diff_u0;
            os.diff_horizon = dh > os.diff_horizon ? dh : os.diff_horizon;
        }
    }
    g_o = g_line;
    put_s("{\"problems\": ");
    put_u(SB_NPROB);
    put_kv_u("n", NQ);
    put_kv_u("t_ini", SL_MODEL_T_INI);
    put_kv_u("horizon", SL_MODEL_HORIZON);
    put_kv_u("z_ini_consistent", (uint64_t)consistent);
    put_kv_u("count_overhead", overhead);
    stats_put("ours_", &ours, SB_NPROB);
    stats_put("osqp_", &os, SB_NPROB);
    put_s("}\n");
    *g_o = '\0';
    sb_puts(g_line);
    ok = consistent && ours.unsolved == 0u;
    sb_exit(ok);
    return ok ? 0 : 1;
}
