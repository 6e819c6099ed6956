/* Fixed-size dense QP solver shared by every linear predictor (DeePC condensed, ROM-MPC,
 * Koopman MPC).
 *
 *   minimise    1/2 z^T H z + q^T z
 *   subject to  l  <= A z <= u        (m rows: rate limits, affine output bounds)
 *               lb <=   z <= ub       (n box bounds)
 *
 * Algorithm: ADMM as in OSQP (Stellato et al. 2020), with the box rows stacked under A,
 * C = [A; I] ((m+n) x n), a fixed rho and sigma, over-relaxation alpha. H and A are constant
 * (the model's), so the KKT matrix K = H + sigma I + rho C^T C = H + (sigma+rho) I + rho A^T A
 * (n x n, positive definite) is Cholesky-factored once by sl_qp_setup, in place in the
 * workspace. Every iteration is then one right-hand side (O(mn)), two triangular solves
 * (O(n^2)), one product C x (O(mn)), a projection and a dual update (O(m+n)).
 * Termination (every check_termination iterations, O(n^2 + mn)): OSQP's residual test,
 * r_prim = ||C x - zc||_inf <= eps_abs + eps_rel max(||C x||, ||zc||) and
 * r_dual = ||H x + q + C^T y||_inf <= eps_abs + eps_rel max(||H x||, ||C^T y||, ||q||),
 * and OSQP's certificates of primal infeasibility (on delta y) and dual infeasibility
 * (on delta x). No data scaling (equilibration) and no rho adaptation: the factor is fixed.
 *
 * Sizes: SL_QP_N (variables) and SL_QP_M (rows of A) are the capacities every array is sized
 * by. Defaults below; override with -DSL_QP_N=... -DSL_QP_M=..., or with a model header that
 * defines them, given as -DSL_MODEL_HEADER="models/xxx.h" (included here, so that qp.c and
 * its callers see the same sizes) or included before this file in every translation unit.
 * The problem solved has n <= SL_QP_N, m <= SL_QP_M, given at setup (a model header normally
 * gives n = SL_QP_N, m = SL_QP_M exactly). sl_qp_setup is a macro that passes the caller's
 * view of the capacities, so that a caller compiled with other sizes than qp.c gets
 * SL_ERR_SIZE instead of a silently mis-laid-out workspace.
 *
 * Matrices are dense, row-major, float32, with leading dimension n (not the capacity):
 * H[i*n + j] (n x n, symmetric; asymmetry beyond 1e-5 relative is rejected), A[i*n + j]
 * (m x n). The workspace keeps pointers to H and A (they are const model data, in flash on a
 * board): they must outlive the workspace and never change; a different H or A needs a new
 * sl_qp_setup. Bounds may be infinite (+-INFINITY, or any |value| >= SL_QP_INFTY).
 *
 * Exact active-set path (H positive definite, and A empty or made of the rate rows' structure:
 * every row +1 at one column and optionally -1 at another, detected at setup; a general dense A
 * goes to ADMM only). Setup keeps G = H^-1. Rows of A with a single +1 are bounds on one variable
 * and are merged into the box (a box and a singleton row that contradict each other: status
 * PRIMAL_INFEASIBLE at once). Each solve first runs a primal-dual active-set method
 * (Hintermueller, Ito, Kunisch 2002) on the box and the two-entry rows: the working set W starts
 * from the warm iterate's (rows with x + y/rho beyond a bound; empty when cold); the
 * equality-constrained optimum is x = x_u - G C_W^T lam with (C_W G C_W^T) lam = C_W x_u - b_W,
 * x_u = -H^-1 q from the Cholesky factor of H (backward stable); M_W = C_W G C_W^T has at most
 * four entries of G per element, its Cholesky factor is kept for the leading part of W that did
 * not change; a row whose pivot is below n FLT_EPSILON of its diagonal (linearly dependent on the
 * rows before it: LICQ fails, e.g. two box rows and a rate row pinning the same variables) leaves
 * W, the box rows coming first. The update puts every violated row in and every row with a
 * multiplier of the wrong sign out; after 8 working sets it changes one row at a time (the full
 * update can cycle with general rows). A working set that settles is accepted only if it meets the
 * KKT conditions to the same tolerances as ADMM's termination test (every row within eps_abs +
 * eps_rel ||x||_inf of its bounds, multipliers of the right sign, and ||H x + q + C^T y||_inf,
 * computed, within eps_dual or, row by row, within the round-off bound of its float32 evaluation,
 * 2 n FLT_EPSILON (sum_j |H_ij| ||x||_inf + |q_i| + (|C|^T |y|)_i): a backward error of that
 * size), one step of iterative refinement on W where stationarity asks for it; it is returned
 * with status SOLVED, iter 0 and info.as_iter set. A warm working set that fails is retried from
 * the empty one; if neither is accepted within SL_QP_AS_MAX_ITER working sets, ADMM runs from the
 * warm iterate as before (the active-set work leaves x, z, y untouched). Known limitation: on
 * problems with many rate rows active at once the update can still cycle (random condensed MPCs
 * in test_qp.cpp: 15 of 80 cold draws exact); the paper-size DeePC's 100 closed-loop steps all
 * solve there. Disable with -DSL_QP_ACTIVE_SET=0 (the same value in every translation unit: it
 * changes the workspace layout).
 *
 * No allocation, no recursion, float arithmetic only (float32 on every target).
 */
#ifndef SL_QP_H
#define SL_QP_H

#if defined(SL_MODEL_HEADER)
#include SL_MODEL_HEADER
#endif

#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "../core/sl_error.h"

#ifdef __cplusplus
extern "C" {
#endif

#ifndef SL_QP_N
#define SL_QP_N 45 /* variables (default: the DeePC horizon with one input) */
#endif
#ifndef SL_QP_M
#define SL_QP_M 44 /* rows of A (default: the rate limits of that horizon) */
#endif

#define SL_QP_K (SL_QP_M + SL_QP_N)                  /* stacked constraint rows of C = [A; I] */
#define SL_QP_NTRI ((SL_QP_N * (SL_QP_N + 1)) / 2)   /* packed lower triangle of an n x n matrix */
#define SL_QP_M_ALLOC ((SL_QP_M) > 0 ? (SL_QP_M) : 1) /* C99 has no zero-length arrays */
#define SL_QP_INFTY 1.0e30f                          /* |bound| >= this counts as infinite */

/* The exact active-set path for box-only problems (see the top comment): on unless the n x n
 * inverse would be too large for a 16-bit index. */
#ifndef SL_QP_ACTIVE_SET
#if (SL_QP_N) * (SL_QP_N) <= 16383
#define SL_QP_ACTIVE_SET 1
#else
#define SL_QP_ACTIVE_SET 0
#endif
#endif
#ifndef SL_QP_AS_MAX_ITER
#define SL_QP_AS_MAX_ITER 24u /* working sets before falling back to ADMM (warm steps of the
                                 paper-size DeePC take 1-6, a cold start with rate rows 13; one
                                 costs about 10-20k M4 instructions, ADMM millions) */
#endif

/* Where the setup products live (L, and with the active set G, LH, habs). 1 (default): in the
 * workspace, computed by sl_qp_setup (or given to sl_qp_setup_factored). 0 (a model header with
 * precomputed factors defines it before this default): the workspace holds only pointers to the
 * caller's (model's, const, flash) arrays, and only sl_qp_setup_factored works (sl_qp_setup returns
 * SL_ERR_STATE). The same value in every translation unit: it changes the workspace layout. */
#ifndef SL_QP_RAM_FACTORS
#define SL_QP_RAM_FACTORS 1
#endif

/* Solve status: what the solver achieved. Separate from the sl_err_t a call returns
 * (an error means the call was refused and nothing was solved). */
typedef enum {
    SL_QP_UNSOLVED = 0,        /* not run, refused, or iterates became non-finite */
    SL_QP_SOLVED,              /* residuals within eps_abs / eps_rel */
    SL_QP_MAX_ITER_REACHED,    /* max_iter iterations without meeting the tolerances */
    SL_QP_DEADLINE_REACHED,    /* cycle budget used up first */
    SL_QP_PRIMAL_INFEASIBLE,   /* certificate: l <= A z <= u, lb <= z <= ub has no solution */
    SL_QP_DUAL_INFEASIBLE,     /* certificate: the cost is unbounded below on the feasible set */
    SL_QP_STATUS_COUNT
} sl_qp_status_t;

/* Cycle counter of the target (e.g. DWT->CYCCNT on a Cortex-M4, a timer on the AVR, a fake
 * in tests). Wrap-around is fine: elapsed cycles are taken as an unsigned difference. */
typedef uint32_t (*sl_qp_cycle_fn_t)(void);

typedef struct {
    uint32_t max_iter;          /* >= 1; iteration cap */
    float eps_abs;              /* >= 0, finite; absolute tolerance on both residuals */
    float eps_rel;              /* >= 0, finite; relative tolerance; eps_abs + eps_rel > 0 */
    float eps_prim_inf;         /* > 0, finite; primal infeasibility certificate tolerance */
    float eps_dual_inf;         /* > 0, finite; dual infeasibility certificate tolerance */
    float rho;                  /* > 0, finite; ADMM penalty (fixed: it is in the factor) */
    float sigma;                /* > 0, finite; primal regularisation (fixed: in the factor) */
    float alpha;                /* in (0, 2); over-relaxation */
    bool warm_start;            /* start from the previous solve's x, z, y */
    uint32_t check_termination; /* check residuals every this many iterations; 0 = only at
                                   max_iter / the deadline (no infeasibility detection) */
    sl_qp_cycle_fn_t cycle_fn;  /* NULL = no deadline */
    uint32_t max_cycles;        /* budget in cycle_fn's cycles per solve; checked before every
                                   iteration (0: no iteration at all). The final residual
                                   evaluation (about one iteration's cost) comes after. */
} sl_qp_settings_t;

/* Workspace: everything the solver owns, fixed-size. Treat as opaque; the shapes are given
 * for the RAM budget. Index k < m is row k of A, k = m + j is the box row of z_j. */
typedef struct {
    uint32_t magic;              /* set by a successful setup */
    uint32_t n;                  /* variables, 1..SL_QP_N */
    uint32_t m;                  /* rows of A, 0..SL_QP_M */
    sl_qp_settings_t settings;   /* validated copy */
    const float *H;              /* (n x n) row-major, the caller's (model) data */
    const float *A;              /* (m x n) row-major, the caller's (model) data; NULL if m = 0 */
    const float *L;              /* (n x n) packed lower Cholesky factor of
                                    K = H + sigma I + rho A^T A + rho I, row i at i(i+1)/2;
                                    the diagonal slots hold 1/L_ii: L_ram or the caller's */
#if SL_QP_RAM_FACTORS
    float L_ram[SL_QP_NTRI];     /* L computed by sl_qp_setup */
#endif
    float x[SL_QP_N];            /* (n) primal iterate */
    float x_prev[SL_QP_N];       /* (n) previous x, for delta x */
    float xt[SL_QP_N];           /* (n) KKT right-hand side, then x tilde; scratch */
    float work[SL_QP_N];         /* (n) scratch: H x, C^T y */
    float z[SL_QP_K];            /* (m+n) projected constraint iterate, in [l,u] x [lb,ub] */
    float zt[SL_QP_K];           /* (m+n) z tilde = C x tilde; C x at checks */
    float y[SL_QP_K];            /* (m+n) dual iterate */
    float y_prev[SL_QP_K];       /* (m+n) previous y, for delta y */
    bool have_iterate;           /* x, z, y hold a usable previous iterate (for warm start) */
#if SL_QP_ACTIVE_SET
    bool have_g;                 /* G holds H^-1 (m = 0 and H positive definite at setup) */
    const float *G;              /* (n x n) H^-1, row-major with leading dimension n (for G_AA
                                    and G_:A; x = -H^-1 q itself uses LH, backward stable) */
    const float *LH;             /* packed Cholesky factor of H (diagonal slots 1/L_ii) */
    const float *habs;           /* (n) row sums of |H| (round-off bound of H x) */
#if SL_QP_RAM_FACTORS
    float G_ram[SL_QP_N * SL_QP_N]; /* what sl_qp_setup computes for G, LH, habs */
    float LH_ram[SL_QP_NTRI];
    float habs_ram[SL_QP_N];
#endif
    float S[SL_QP_NTRI];         /* packed Cholesky factor of M_W = C_W G C_W^T (active set) */
    int8_t act[SL_QP_N];         /* (n) box rows' active set: +1 upper, -1 lower, 0 free */
    int8_t ract[SL_QP_M_ALLOC];  /* (m) A rows' active set, same coding */
    uint16_t widx[SL_QP_K];      /* the working set W in factor order (<= n rows once the factor
                                    has dropped the dependent ones): id k < m is row k of A,
                                    m + j the box row of z_j */
    uint16_t wprev[SL_QP_N];     /* the previous iteration's W (the factor's rows kept) */
    float as_lo[SL_QP_N];        /* (n) box merged with A's singleton rows: lower, upper */
    float as_hi[SL_QP_N];
    float xu[SL_QP_N];           /* (n) -H^-1 q */
    float lam[SL_QP_N];          /* (<= n) multipliers of W */
#endif
    bool rows_sparse;            /* every row of A is +1 at rpos (and -1 at rneg): no dense A
                                    products (the rate rows' structure, detected at setup) */
    uint8_t rpos[SL_QP_M_ALLOC]; /* (m) column of the +1 of each row of A */
    uint8_t rneg[SL_QP_M_ALLOC]; /* (m) column of the -1, or 0xFF (a singleton row) */
} sl_qp_workspace_t;

typedef struct {
    float z[SL_QP_N];            /* (n) primal solution, always within [lb, ub] */
    float y[SL_QP_M_ALLOC];      /* (m) duals of l <= A z <= u (> 0: upper active, < 0: lower) */
    float y_box[SL_QP_N];        /* (n) duals of lb <= z <= ub, same sign convention */
} sl_qp_solution_t;

typedef struct {
    sl_qp_status_t status;
    uint32_t iter;               /* ADMM iterations done */
    float prim_res;              /* OSQP's ||C x - z||_inf of the returned iterate */
    float dual_res;              /* ||H x + q + C^T y||_inf of the returned iterate */
    float obj_val;               /* 1/2 x^T H x + q^T x (x before clipping to the box) */
    uint32_t cycles;             /* cycles from entry to return (0 without cycle_fn) */
    uint32_t as_iter;            /* exact active-set iterations (box-only path; 0 if not tried).
                                    Solved there: status SOLVED with iter 0 */
} sl_qp_info_t;

/* OSQP-like defaults: max_iter 1000, eps_abs = eps_rel = 1e-4, eps_prim_inf = eps_dual_inf =
 * 1e-4, rho 0.1, sigma 1e-6, alpha 1.6, warm_start true, check_termination 10, no deadline.
 * NULL: nothing. */
void sl_qp_settings_default(sl_qp_settings_t *settings);

/* Validates and stores H (n x n), A (m x n, may be NULL if m = 0) and the settings, checks
 * that H is positive semidefinite (Cholesky of H + sigma I, with round-off slack), and factors
 * K in place. Cost O(n^2 m + n^3), once.
 * Errors: SL_ERR_NULL; SL_ERR_SIZE (n = 0, n > SL_QP_N, m > SL_QP_M, or the caller's
 * capacities differ from qp.c's); SL_ERR_NONFINITE (in H, A or the settings' floats);
 * SL_ERR_RANGE (settings out of range, H asymmetric, H not positive semidefinite
 * (non-convex), K not positive definite). On an error found before the factorisation *ws is
 * left as it was; a failed factorisation (the two RANGE cases above) leaves it not set up
 * (solve then returns SL_ERR_STATE). */
#define sl_qp_setup(ws, H, A, n, m, settings) \
    sl_qp_setup_abi((ws), SL_QP_ABI_TAG, (H), (A), (n), (m), (settings), NULL)
/* The caller's capacities (SL_QP_RAM_FACTORS and SL_QP_ACTIVE_SET, which change the layout too,
 * must be the same in every translation unit: not in the tag). */
#define SL_QP_ABI_TAG ((((uint32_t)(SL_QP_N)) << 16) | (uint32_t)(SL_QP_M))

/* Setup products computed offline (codegen, in float64, rounded to float32), in the layouts the
 * workspace uses. */
typedef struct {
    const float *L;     /* (n(n+1)/2) packed lower Cholesky factor of K = H + (sigma + rho) I +
                           rho A^T A, row i at i(i+1)/2, diagonal slots hold 1/L_ii */
    const float *G;     /* (n x n) H^-1 row-major, leading dimension n; NULL: no active-set path */
    const float *LH;    /* (n(n+1)/2) packed Cholesky factor of H, same layout; NULL with G */
    const float *habs;  /* (n) row sums of |H|; NULL with G */
    float rho, sigma;   /* the values L was made with (must equal settings->rho, ->sigma) */
} sl_qp_factors_t;

/* sl_qp_setup with the factors given instead of computed: the workspace keeps the pointers
 * (they must outlive it and never change, as H and A). Checks the pointers (G, LH, habs all or
 * none), the sizes, the finiteness of every factor entry, that factors->rho / ->sigma equal
 * settings->rho / ->sigma exactly, and spot checks in O(n^2) (nothing O(n^3) is recomputed):
 * the last row of L L^T against K, of LH LH^T against H, of G H against I (each within a
 * float32 rounding bound), and habs against H's row sums. H's symmetry and the other
 * validation of sl_qp_setup. Errors: those of sl_qp_setup, SL_ERR_NULL (factors, factors->L,
 * or an incomplete G / LH / habs triple), SL_ERR_RANGE (rho / sigma differ, a spot check fails).
 * G given with m > 0: used by the active-set path for rate rows (see the top comment).
 * Works whatever SL_QP_RAM_FACTORS is. */
#define sl_qp_setup_factored(ws, H, A, n, m, settings, factors) \
    sl_qp_setup_abi((ws), SL_QP_ABI_TAG, (H), (A), (n), (m), (settings), (factors))
/* factors NULL: sl_qp_setup (SL_ERR_STATE when SL_QP_RAM_FACTORS is 0). */
sl_err_t sl_qp_setup_abi(sl_qp_workspace_t *ws, uint32_t abi_tag, const float *H, const float *A,
                         uint32_t n, uint32_t m, const sl_qp_settings_t *settings,
                         const sl_qp_factors_t *factors);

/* Replaces the settings of a set-up workspace. rho and sigma are in the factor and must stay
 * as they were (SL_ERR_RANGE otherwise: call sl_qp_setup again). Same validation as setup;
 * SL_ERR_STATE if ws was never set up. On error nothing changes. */
sl_err_t sl_qp_update_settings(sl_qp_workspace_t *ws, const sl_qp_settings_t *settings);

/* Sets the next solve's starting point (used when settings.warm_start is true): x = z0 (n),
 * y = y0 (m) and y_box0 (n) (either dual pointer may be NULL: zeros), z = C x. Lets a
 * receding-horizon caller shift the previous solution. Errors: SL_ERR_NULL (ws or z0),
 * SL_ERR_STATE, SL_ERR_NONFINITE; on error nothing changes. */
sl_err_t sl_qp_warm_start(sl_qp_workspace_t *ws, const float *z0, const float *y0,
                          const float *y_box0);

/* Forgets the previous iterate: the next solve starts cold (x = z = y = 0). */
void sl_qp_reset_iterate(sl_qp_workspace_t *ws);

/* Solves for this step's vectors: q (n), l and u (m; may be NULL if m = 0), lb and ub (n).
 * Validation first: SL_ERR_NULL; SL_ERR_STATE (ws not set up); SL_ERR_NONFINITE (q not finite,
 * or a NaN bound); SL_ERR_RANGE (l_i > u_i, lb_j > ub_j, a lower bound of +inf or an upper of
 * -inf). On error the workspace and *sol are untouched and info->status = SL_QP_UNSOLVED.
 * On SL_OK, info->status says what was achieved; *sol holds the returned iterate (finite,
 * z clipped to [lb, ub]) for every status but PRIMAL/DUAL_INFEASIBLE, where it holds the last
 * iterate, not a solution (and the next solve starts cold). The returned iterate is the latest
 * one (ADMM's residuals are not monotone; the latest is the one a warm start continues).
 * info may be NULL. */
sl_err_t sl_qp_solve(sl_qp_workspace_t *ws, const float *q, const float *l, const float *u,
                     const float *lb, const float *ub, sl_qp_solution_t *sol, sl_qp_info_t *info);

/* Receding-horizon helpers shared by the predictors (deepc.c, rom_mpc.c). */

static inline float absf_qp_(float a) { return (a < 0.0f) ? -a : a; }
static inline float sqrtf_qp_(float a)
{
#if defined(__AVR__)
    return (float)sqrt((double)a); /* double is 32 bits there */
#else
    return sqrtf(a);
#endif
}

/* a . b over len floats, four partial sums (the summation order differs from a plain loop by
 * round-off only). Inline: it is the inner loop of every linear term. */
static inline float sl_qp_dot(const float *a, const float *b, size_t len)
{
    float s0 = 0.0f;
    float s1 = 0.0f;
    float s2 = 0.0f;
    float s3 = 0.0f;
    const size_t len4 = len - len % 4u;
    size_t k = 0;
    for (; k < len4; k += 4u) {
        s0 += a[k] * b[k];
        s1 += a[k + 1u] * b[k + 1u];
        s2 += a[k + 2u] * b[k + 2u];
        s3 += a[k + 3u] * b[k + 3u];
    }
    for (; k < len; ++k) {
        s0 += a[k] * b[k];
    }
    return (s0 + s1) + (s2 + s3);
}

/* The ADMM penalty rule of host.codegen.qp_factors.choose_rho, for models without precomputed
 * factors: rho = sqrt(sqrt(lambda_min(H) lambda_max(H)) mean(diag H)), the geometric mean of the
 * optimal fixed penalty of ADMM for a strongly convex quadratic with identity constraint rows
 * (Ghadimi et al., IEEE TAC 2015) and the former mean-diagonal rule (qp.c scales no data, so rho
 * follows H's spectrum; the first alone stalls ADMM on a ROM-MPC with rate rows, the second needs
 * 8x the iterations on the paper-size DeePC), clipped to [1e-6, 1e6]. The extreme eigenvalues
 * are estimated here by n steps of Lanczos from the all-ones vector in float32 (no
 * reorthogonalisation: the extreme Ritz values converge regardless; a lambda_min below
 * 1e-12 lambda_max is taken as that), then bisection on the tridiagonal (Sturm counts): within a
 * few per cent of the host's eigvalsh on the DeePC models (the rule is a heuristic, so that is
 * the same rule). Cost n matrix-vector products (n^3 MACs) and 5 SL_QP_N floats of stack, once at
 * settings time. H (n x n) row-major; h_in_progmem: read with pgm_read_float (the AVR's flash).
 * n outside 1..SL_QP_N, or a non-finite or non-positive estimate: 0.1 (OSQP's default). */
#if defined(__AVR__)
#include <avr/pgmspace.h>
#endif
static inline float sl_qp_rho_h_(const float *H, size_t i, bool h_in_progmem)
{
#if defined(__AVR__)
    if (h_in_progmem) {
        return pgm_read_float(&H[i]);
    }
#else
    (void)h_in_progmem;
#endif
    return H[i];
}
static inline size_t sl_qp_rho_sturm_(const float *al, const float *be, size_t k, float x)
{
    size_t c = 0;
    size_t i;
    float d = 1.0f;
    for (i = 0; i < k; ++i) {
        const float b2 = (i > 0u) ? be[i] * be[i] : 0.0f;
        d = al[i] - x - ((i > 0u) ? b2 / d : 0.0f);
        if (d == 0.0f) {
            d = -1.0e-30f;
        }
        c += (d < 0.0f) ? 1u : 0u;
    }
    return c; /* eigenvalues of T below x */
}
static inline float sl_qp_rho_rule(const float *H, size_t n, bool h_in_progmem)
{
    float v0[SL_QP_N];
    float v1[SL_QP_N];
    float w[SL_QP_N];
    float al[SL_QP_N];
    float be[SL_QP_N];
    float lo = 0.0f;
    float hi = 0.0f;
    float a;
    float b;
    float rho;
    size_t k = 0;
    size_t i;
    size_t j;
    int t;
    if (H == NULL || n == 0u || n > (size_t)SL_QP_N) {
        return 0.1f;
    }
    for (i = 0; i < n; ++i) {
        v0[i] = 0.0f;
        v1[i] = 1.0f / sqrtf_qp_((float)n);
    }
    be[0] = 0.0f;
    for (k = 0; k < n;) {
        float nw = 0.0f;
        float aj = 0.0f;
        for (i = 0; i < n; ++i) {
            float sum = 0.0f;
            for (j = 0; j < n; ++j) {
                sum += sl_qp_rho_h_(H, i * n + j, h_in_progmem) * v1[j];
            }
            w[i] = sum - be[k] * v0[i];
            aj += w[i] * v1[i];
        }
        al[k] = aj;
        for (i = 0; i < n; ++i) {
            w[i] -= aj * v1[i];
            nw += w[i] * w[i];
        }
        nw = sqrtf_qp_(nw);
        ++k;
        if (k == n || !(nw > 1.0e-6f * (absf_qp_(aj) + 1.0e-30f))) {
            break;
        }
        be[k] = nw;
        for (i = 0; i < n; ++i) {
            v0[i] = v1[i];
            v1[i] = w[i] / nw;
        }
    }
    for (i = 0; i < k; ++i) { /* Gershgorin interval of T */
        const float r = ((i > 0u) ? absf_qp_(be[i]) : 0.0f) + ((i + 1u < k) ? absf_qp_(be[i + 1u]) : 0.0f);
        lo = (i == 0u || al[i] - r < lo) ? al[i] - r : lo;
        hi = (i == 0u || al[i] + r > hi) ? al[i] + r : hi;
    }
    a = lo;
    b = hi;
    for (t = 0; t < 60; ++t) { /* largest: count below x < k */
        const float x = 0.5f * (a + b);
        if (sl_qp_rho_sturm_(al, be, k, x) < k) {
            a = x;
        } else {
            b = x;
        }
    }
    hi = b;
    a = lo;
    b = hi;
    for (t = 0; t < 60; ++t) { /* smallest: count below x = 0 */
        const float x = 0.5f * (a + b);
        if (sl_qp_rho_sturm_(al, be, k, x) == 0u) {
            a = x;
        } else {
            b = x;
        }
    }
    lo = a;
    if (!(hi > 0.0f) || !isfinite(hi)) {
        return 0.1f;
    }
    lo = (lo > 1.0e-12f * hi) ? lo : 1.0e-12f * hi;
    a = 0.0f; /* mean diagonal */
    for (i = 0; i < n; ++i) {
        a += sl_qp_rho_h_(H, i * n + i, h_in_progmem);
    }
    a /= (float)n;
    rho = sqrtf_qp_(sqrtf_qp_(lo * hi) * ((a > 0.0f) ? a : hi));
    rho = (rho < 1.0e-6f) ? 1.0e-6f : ((rho > 1.0e6f) ? 1.0e6f : rho);
    return isfinite(rho) ? rho : 0.1f;
}

/* Bounds of rate rows in the predictors' convention: row i*nu+j is v_j(t+i) - v_j(t+i-1), so
 * l, u (m) = -+d_max[i mod nu], rows 0..nu-1 shifted by +prev (nu: the input applied now). A
 * d_max at or beyond SL_QP_INFTY gives infinite bounds. */
void sl_qp_rate_bounds(float *l, float *u, size_t m, size_t nu, const float *d_max, const float *prev);

/* sl_qp_warm_start from the previous solution shifted one step of `shift` variables:
 * z0 = [z(shift..n-1), z(n-shift..n-1)] (the last block repeated), the box and row duals
 * likewise. Errors as sl_qp_warm_start (SL_ERR_NULL also for sol). */
sl_err_t sl_qp_warm_start_shifted(sl_qp_workspace_t *ws, const sl_qp_solution_t *sol, size_t shift);

/* Name of a status (never NULL). */
const char *sl_qp_status_str(sl_qp_status_t status);

#ifdef __cplusplus
}
#endif

#endif
