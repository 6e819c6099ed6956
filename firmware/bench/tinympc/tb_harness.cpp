/* softloop bench solver: TinyMPC (the pinned tinympc package's C++ sources with Eigen) on the
 * ROM-MPC problem set in TinyMPC's form (host.codegen.solver_bench.export_tinympc: problem.h).
 *
 * Per step (tb_step, noinline, what callgrind counts): the step's data into TinyMPC's form,
 * xi_0 = [Mz x_hat; Tp (u_prev - u_op)], the reference knots [Mref y*(t+i); 0] (the same
 * work as ours and OSQP's linear cost), tiny_set_x0, tiny_set_x_ref, tiny_solve (warm: TinyMPC
 * keeps its previous iterates), and the applied input u(t) = u_op + Tout (nu_prev + delta_0).
 * Setup (tiny_setup: the cached Riccati solution) is outside the count.
 * Knobs: argv[1] rho, argv[2] abs primal = abs dual tolerance, argv[3] max_iter (defaults
 * -DTB_RHO, -DTB_TOL, -DTB_MAX_ITER), -DTB_CHECK (check_termination).
 * Output: one JSON line with the counts and every step's u(t).
 */
#include <cstdlib>
#include <cmath>
#include <cstdio>

#include "tinympc/tiny_api.hpp"
#include "problem.h"

#ifndef TB_RHO
#define TB_RHO 1.0
#endif
#ifndef TB_TOL
#define TB_TOL 1e-3
#endif
#ifndef TB_MAX_ITER
#define TB_MAX_ITER 1000
#endif
#ifndef TB_CHECK
#define TB_CHECK 1
#endif

static TinySolver *g_solver;
static tinyVector g_x0;
static tinyMatrix g_xref;
static double g_u0[TB_NPROB][TB_NUP];
static int g_iter[TB_NPROB];
static int g_solved[TB_NPROB];

extern "C" __attribute__((noinline)) void tb_step(int k)
{
    const float *x_hat = &tb_x_hat[k * TB_NZ];
    const float *y_ref = &tb_y_ref[k * (TB_KNOTS - 1) * TB_NY];
    const float *u_prev = &tb_u_prev[k * TB_NUP];
    tinytype nu_prev[TB_NV];
    for (int i = 0; i < TB_NZ; ++i) {
        tinytype s = 0;
        for (int j = 0; j < TB_NZ; ++j) s += (tinytype)tb_Mz[i * TB_NZ + j] * (tinytype)x_hat[j];
        g_x0(i) = s;
    }
    for (int i = 0; i < TB_NV; ++i) {
        tinytype s = 0;
        for (int j = 0; j < TB_NUP; ++j) s += (tinytype)tb_Tp[i * TB_NUP + j] * ((tinytype)u_prev[j] - (tinytype)tb_u_op[j]);
        nu_prev[i] = s;
        g_x0(TB_NZ + i) = s;
    }
    for (int kk = 1; kk < TB_KNOTS; ++kk) {
        const float *yr = y_ref + (kk - 1) * TB_NY;
        for (int i = 0; i < TB_NZ; ++i) {
            tinytype s = 0;
            for (int j = 0; j < TB_NY; ++j) s += (tinytype)tb_Mref[i * TB_NY + j] * (tinytype)yr[j];
            g_xref(i, kk) = s;
        }
    }
    tiny_set_x0(g_solver, g_x0);
    tiny_set_x_ref(g_solver, g_xref);
    tiny_solve(g_solver);
    for (int i = 0; i < TB_NUP; ++i) {
        tinytype s = (tinytype)tb_u_op[i];
        for (int j = 0; j < TB_NV; ++j) s += (tinytype)tb_Tout[i * TB_NV + j] * (nu_prev[j] + g_solver->solution->u(j, 0));
        g_u0[k][i] = (double)s;
    }
    g_iter[k] = g_solver->solution->iter;
    g_solved[k] = g_solver->solution->solved;
}

int main(int argc, char **argv)
{
    const double rho = argc > 1 ? std::atof(argv[1]) : (double)TB_RHO;
    const double tol = argc > 2 ? std::atof(argv[2]) : (double)TB_TOL;
    const int max_iter = argc > 3 ? std::atoi(argv[3]) : TB_MAX_ITER;
    if (!(rho > 0) || !(tol > 0) || max_iter < 1) {
        std::printf("{\"error\": \"bad arguments: rho > 0, tol > 0, max_iter >= 1\"}\n");
        return 2;
    }
    const int nx = TB_NX, nu = TB_NU, N = TB_KNOTS;
    tinyMatrix A(nx, nx), B(nx, nu), Q = tinyMatrix::Zero(nx, nx), R = tinyMatrix::Zero(nu, nu);
    for (int i = 0; i < nx; ++i)
        for (int j = 0; j < nx; ++j) A(i, j) = tb_A[i * nx + j];
    for (int i = 0; i < nx; ++i)
        for (int j = 0; j < nu; ++j) B(i, j) = tb_B[i * nu + j];
    for (int i = 0; i < nx; ++i) Q(i, i) = tb_Q[i];
    for (int i = 0; i < nu; ++i) R(i, i) = tb_R[i];
    tinyMatrix xmin = tinyMatrix::Constant(nx, N, (tinytype)-1e17), xmax = tinyMatrix::Constant(nx, N, (tinytype)1e17);
    for (int kk = 0; kk < N; ++kk)
        for (int i = 0; i < TB_NV; ++i) {
            xmin(TB_NZ + i, kk) = -1;
            xmax(TB_NZ + i, kk) = 1;
        }
    tinyMatrix umin(nu, N - 1), umax(nu, N - 1);
    for (int kk = 0; kk < N - 1; ++kk)
        for (int i = 0; i < nu; ++i) {
            umin(i, kk) = -(tinytype)tb_dv[i];
            umax(i, kk) = (tinytype)tb_dv[i];
        }
    if (tiny_setup(&g_solver, A, B, Q, R, (tinytype)rho, nx, nu, N, xmin, xmax, umin, umax, 0) != 0) {
        std::printf("{\"error\": \"tiny_setup failed\"}\n");
        return 1;
    }
    g_solver->settings->abs_pri_tol = (tinytype)tol;
    g_solver->settings->abs_dua_tol = (tinytype)tol;
    g_solver->settings->max_iter = max_iter;
    g_solver->settings->check_termination = TB_CHECK;
    g_solver->settings->en_state_bound = 1;
    g_solver->settings->en_input_bound = 1;
    g_solver->settings->adaptive_rho = 0;
    g_x0 = tinyVector::Zero(nx);
    g_xref = tinyMatrix::Zero(nx, N);
    for (int k = 0; k < TB_NPROB; ++k) tb_step(k);
    long iter_sum = 0, unsolved = 0;
    int iter_max = 0;
    double err = 0;
    for (int k = 0; k < TB_NPROB; ++k) {
        iter_sum += g_iter[k];
        iter_max = g_iter[k] > iter_max ? g_iter[k] : iter_max;
        unsolved += g_solved[k] ? 0 : 1;
        for (int i = 0; i < TB_NUP; ++i) {
            const double d = std::fabs(g_u0[k][i] - tb_u0_opt[k * TB_NUP + i]) / TB_U_RANGE;
            err = (d > err || d != d) ? d : err;
        }
    }
    std::printf("{\"problems\": %d, \"tinytype_bytes\": %d, \"rho\": %.9g, \"tol\": %.9g, \"max_iter\": %d, "
                "\"check_termination\": %d, \"iter_sum\": %ld, \"iter_max\": %d, \"not_solved\": %ld, "
                "\"u0_err_vs_ours_exact\": %.9g, \"u0\": [",
                TB_NPROB, (int)sizeof(tinytype), rho, tol, max_iter, TB_CHECK, iter_sum,
                iter_max, unsolved, err);
    for (int k = 0; k < TB_NPROB; ++k)
        for (int i = 0; i < TB_NUP; ++i)
            std::printf("%s%.17g", (k == 0 && i == 0) ? "" : ", ", g_u0[k][i]);
    std::printf("]}\n");
    return 0;
}
