// Fixed-size QP solver (firmware/src/predict/qp.c): ADMM with a cached Cholesky factor, float32,
// against double-precision Eigen references: the closed form, a brute-force active-set
// enumeration (small problems), and a primal-dual interior-point method written here, whose own
// KKT conditions are checked before it is used as the oracle.
#include <gtest/gtest.h>

#include <Eigen/Dense>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <limits>
#include <memory>
#include <random>
#include <vector>

#include "predict/qp.h"

namespace {

using Eigen::MatrixXd;
using Eigen::VectorXd;

const double kInf = std::numeric_limits<double>::infinity();
const float kNaNf = std::numeric_limits<float>::quiet_NaN();
const float kInff = std::numeric_limits<float>::infinity();

// One QP in double; float copies are made when handed to the solver.
struct Qp {
    int n = 0;
    int m = 0;
    MatrixXd H;   // n x n
    VectorXd q;   // n
    MatrixXd A;   // m x n
    VectorXd l;   // m
    VectorXd u;   // m
    VectorXd lb;  // n
    VectorXd ub;  // n
};

std::vector<float> row_major(const MatrixXd &M)
{
    std::vector<float> out(static_cast<size_t>(M.rows() * M.cols()) + 1u, 0.0f);
    for (int i = 0; i < M.rows(); ++i) {
        for (int j = 0; j < M.cols(); ++j) {
            out[static_cast<size_t>(i * M.cols() + j)] = static_cast<float>(M(i, j));
        }
    }
    return out;
}

std::vector<float> to_f(const VectorXd &v)
{
    std::vector<float> out(static_cast<size_t>(v.size()) + 1u, 0.0f);
    for (int i = 0; i < v.size(); ++i) {
        out[static_cast<size_t>(i)] = static_cast<float>(v(i));  // +-inf stays +-inf
    }
    return out;
}

// The float data handed to the solver; H and A must outlive the workspace (it keeps pointers).
struct FloatQp {
    std::vector<float> H, A, q, l, u, lb, ub;
    explicit FloatQp(const Qp &p)
        : H(row_major(p.H)), A(row_major(p.A)), q(to_f(p.q)), l(to_f(p.l)), u(to_f(p.u)),
          lb(to_f(p.lb)), ub(to_f(p.ub))
    {
    }
};

struct Solver {
    std::unique_ptr<sl_qp_workspace_t> ws{new sl_qp_workspace_t()};
    sl_qp_solution_t sol{};
    sl_qp_info_t info{};
    FloatQp f;
    Solver(const Qp &p, const sl_qp_settings_t &s) : f(p)
    {
        std::memset(ws.get(), 0, sizeof(*ws));
        EXPECT_EQ(sl_qp_setup(ws.get(), f.H.data(), p.m > 0 ? f.A.data() : nullptr,
                              static_cast<uint32_t>(p.n), static_cast<uint32_t>(p.m), &s),
                  SL_OK);
    }
    sl_err_t solve()
    {
        return sl_qp_solve(ws.get(), f.q.data(), f.l.data(), f.u.data(), f.lb.data(),
                           f.ub.data(), &sol, &info);
    }
    VectorXd z(int n) const
    {
        VectorXd out(n);
        for (int i = 0; i < n; ++i) {
            out(i) = static_cast<double>(sol.z[i]);
        }
        return out;
    }
};

sl_qp_settings_t tight_settings()
{
    sl_qp_settings_t s;
    sl_qp_settings_default(&s);
    s.eps_abs = 1e-6f;
    s.eps_rel = 1e-6f;
    s.max_iter = 20000u;
    return s;
}

// ---------------------------------------------------------------- double references --

// Inequality form G z <= h of the QP (infinite bounds dropped).
void inequality_form(const Qp &p, MatrixXd &G, VectorXd &h)
{
    std::vector<VectorXd> rows;
    std::vector<double> rhs;
    auto add = [&](const VectorXd &g, double b) {
        rows.push_back(g);
        rhs.push_back(b);
    };
    for (int k = 0; k < p.m; ++k) {
        if (std::isfinite(p.u(k))) add(p.A.row(k).transpose(), p.u(k));
        if (std::isfinite(p.l(k))) add(-p.A.row(k).transpose(), -p.l(k));
    }
    for (int j = 0; j < p.n; ++j) {
        VectorXd e = VectorXd::Unit(p.n, j);
        if (std::isfinite(p.ub(j))) add(e, p.ub(j));
        if (std::isfinite(p.lb(j))) add(-e, -p.lb(j));
    }
    G.resize(static_cast<int>(rows.size()), p.n);
    h.resize(static_cast<int>(rows.size()));
    for (size_t i = 0; i < rows.size(); ++i) {
        G.row(static_cast<int>(i)) = rows[i].transpose();
        h(static_cast<int>(i)) = rhs[i];
    }
}

int ipm_iterations_last = 0;

// Primal-dual interior point (Mehrotra predictor-corrector) in double for
// min 1/2 z'Hz + q'z s.t. Gz <= h. Returns z; lam holds the multipliers. The test checks the
// KKT conditions of what it returns before using it.
VectorXd ipm_solve(const Qp &p, VectorXd *lam_out = nullptr, MatrixXd *G_out = nullptr,
                   VectorXd *h_out = nullptr)
{
    MatrixXd G;
    VectorXd h;
    inequality_form(p, G, h);
    const int n = p.n;
    const int r = static_cast<int>(G.rows());
    VectorXd z = VectorXd::Zero(n);
    VectorXd s = (h - G * z).cwiseMax(1.0);
    VectorXd lam = VectorXd::Ones(r);
    ipm_iterations_last = 0;
    for (int it = 0; it < 200 && r > 0; ++it) {
        const VectorXd rd = p.H * z + p.q + G.transpose() * lam;
        const VectorXd rp = G * z + s - h;
        const double mu = s.dot(lam) / r;
        // Stop well before the normal matrix's conditioning (lam/s up to 1e12) spoils rd.
        if (rd.lpNorm<Eigen::Infinity>() < 1e-10 && rp.lpNorm<Eigen::Infinity>() < 1e-10 &&
            mu < 1e-12) {
            break;
        }
        ipm_iterations_last = it + 1;
        // Augmented (not normal-equation) Newton system, which stays accurate as lam/s spreads:
        // [H  G'          ] [dz]   [-rd                 ]
        // [G  -diag(s/lam)] [dl] = [-rp + rc ./ lam      ],  ds = -rp - G dz.
        MatrixXd K = MatrixXd::Zero(n + r, n + r);
        K.topLeftCorner(n, n) = p.H;
        K.topRightCorner(n, r) = G.transpose();
        K.bottomLeftCorner(r, n) = G;
        K.bottomRightCorner(r, r) = (-s.cwiseQuotient(lam)).asDiagonal();
        Eigen::PartialPivLU<MatrixXd> lu(K);
        auto step = [&](const VectorXd &rc, VectorXd &dz, VectorXd &dl, VectorXd &ds) {
            VectorXd b(n + r);
            b.head(n) = -rd;
            b.tail(r) = -rp + rc.cwiseQuotient(lam);
            const VectorXd x = lu.solve(b);
            dz = x.head(n);
            dl = x.tail(r);
            ds = -rp - G * dz;
        };
        auto max_step = [](const VectorXd &v, const VectorXd &dv) {
            double a = 1.0;
            for (int i = 0; i < v.size(); ++i) {
                if (dv(i) < 0.0) a = std::min(a, -v(i) / dv(i));
            }
            return a;
        };
        VectorXd dz, dl, ds;
        step(s.cwiseProduct(lam), dz, dl, ds);  // affine predictor
        const double a_aff = std::min(max_step(s, ds), max_step(lam, dl));
        const double mu_aff = (s + a_aff * ds).dot(lam + a_aff * dl) / r;
        const double sigma = std::pow(mu_aff / mu, 3.0);
        const VectorXd rc = s.cwiseProduct(lam) + ds.cwiseProduct(dl) -
                            VectorXd::Constant(r, sigma * mu);
        step(rc, dz, dl, ds);  // corrector
        const double a = std::min(1.0, 0.99 * std::min(max_step(s, ds), max_step(lam, dl)));
        z += a * dz;
        s += a * ds;
        lam += a * dl;
    }
    if (r == 0) z = p.H.ldlt().solve(-p.q);
    if (lam_out) *lam_out = lam;
    if (G_out) *G_out = G;
    if (h_out) *h_out = h;
    return z;
}

// KKT check of a reference: stationarity, feasibility, complementarity (scaled by the data).
void expect_kkt(const Qp &p, const VectorXd &z, const VectorXd &lam, const MatrixXd &G,
                const VectorXd &h, double tol)
{
    const VectorXd rd = p.H * z + p.q + G.transpose() * lam;
    EXPECT_LT(rd.lpNorm<Eigen::Infinity>(), tol);
    if (G.rows() > 0) {
        EXPECT_LT((G * z - h).maxCoeff(), tol);
        EXPECT_GT(lam.minCoeff(), -tol);
        EXPECT_LT((lam.cwiseProduct((h - G * z).cwiseAbs())).lpNorm<Eigen::Infinity>(), tol);
    }
}

// Brute force: every assignment of {free, at lower, at upper} to every constraint row
// (A rows and box rows); solve the equality-constrained QP by its KKT system, keep the one that
// is primal feasible with multipliers of the right sign. Small problems only (3^(m+n)).
VectorXd brute_force(const Qp &p)
{
    const int rows = p.m + p.n;
    MatrixXd C(rows, p.n);
    VectorXd lo(rows), hi(rows);
    C.topRows(p.m) = p.A;
    C.bottomRows(p.n) = MatrixXd::Identity(p.n, p.n);
    lo << p.l, p.lb;
    hi << p.u, p.ub;
    int combos = 1;
    for (int i = 0; i < rows; ++i) combos *= 3;
    for (int c = 0; c < combos; ++c) {
        std::vector<int> act;  // index of active row
        std::vector<double> val;
        std::vector<int> side;  // +1 upper, -1 lower
        int code = c;
        bool ok = true;
        for (int i = 0; i < rows; ++i, code /= 3) {
            const int a = code % 3;
            if (a == 1) {
                if (!std::isfinite(lo(i))) ok = false;
                act.push_back(i), val.push_back(lo(i)), side.push_back(-1);
            } else if (a == 2) {
                if (!std::isfinite(hi(i))) ok = false;
                act.push_back(i), val.push_back(hi(i)), side.push_back(+1);
            }
        }
        if (!ok || static_cast<int>(act.size()) > p.n) continue;
        const int na = static_cast<int>(act.size());
        MatrixXd K = MatrixXd::Zero(p.n + na, p.n + na);
        VectorXd b(p.n + na);
        K.topLeftCorner(p.n, p.n) = p.H;
        b.head(p.n) = -p.q;
        for (int k = 0; k < na; ++k) {
            K.block(0, p.n + k, p.n, 1) = C.row(act[k]).transpose();
            K.block(p.n + k, 0, 1, p.n) = C.row(act[k]);
            b(p.n + k) = val[k];
        }
        Eigen::FullPivLU<MatrixXd> lu(K);
        if (lu.rank() < p.n + na) continue;
        const VectorXd x = lu.solve(b);
        const VectorXd z = x.head(p.n);
        const VectorXd Cz = C * z;
        bool feasible = true;
        for (int i = 0; i < rows; ++i) {
            if (Cz(i) < lo(i) - 1e-9 || Cz(i) > hi(i) + 1e-9) feasible = false;
        }
        for (int k = 0; k < na; ++k) {
            if (side[k] * x(p.n + k) < -1e-9) feasible = false;  // y > 0 at upper, < 0 at lower
        }
        if (feasible) return z;
    }
    ADD_FAILURE() << "brute force found no KKT point";
    return VectorXd::Zero(p.n);
}

// ------------------------------------------------------------------------ problems --

MatrixXd random_spd(std::mt19937 &rng, int n, double eig_lo, double eig_hi)
{
    std::normal_distribution<double> g(0.0, 1.0);
    MatrixXd X(n, n);
    for (int i = 0; i < n; ++i)
        for (int j = 0; j < n; ++j) X(i, j) = g(rng);
    Eigen::HouseholderQR<MatrixXd> qr(X);
    const MatrixXd Q = qr.householderQ();
    std::uniform_real_distribution<double> ue(std::log(eig_lo), std::log(eig_hi));
    VectorXd d(n);
    for (int i = 0; i < n; ++i) d(i) = std::exp(ue(rng));
    MatrixXd H = Q * d.asDiagonal() * Q.transpose();
    return 0.5 * (H + H.transpose());
}

// Rate-limit rows: z_{i+1} - z_i in [-r, r], i = 0..n-2.
MatrixXd rate_rows(int n)
{
    MatrixXd A = MatrixXd::Zero(n - 1, n);
    for (int i = 0; i + 1 < n; ++i) {
        A(i, i) = -1.0;
        A(i, i + 1) = 1.0;
    }
    return A;
}

// Random strictly convex QP: random spectrum H, rate limits, boxes [-1, 1], q large enough that
// boxes and rate limits are active.
Qp random_rate_qp(std::mt19937 &rng, int n, double rate)
{
    std::normal_distribution<double> g(0.0, 1.0);
    Qp p;
    p.n = n;
    p.m = n - 1;
    p.H = random_spd(rng, n, 0.1, 10.0);
    p.q.resize(n);
    for (int i = 0; i < n; ++i) p.q(i) = 3.0 * g(rng);
    p.A = rate_rows(n);
    p.l = VectorXd::Constant(n - 1, -rate);
    p.u = VectorXd::Constant(n - 1, rate);
    p.lb = VectorXd::Constant(n, -1.0);
    p.ub = VectorXd::Constant(n, 1.0);
    return p;
}

// A condensed tracking MPC as DeePC/ROM-MPC produce it: y = Phi u with Phi the lower-triangular
// Toeplitz matrix of a stable second-order impulse response, H = Phi'Phi + lambda I,
// q = -Phi'(r - free response); input boxes, rate limits.
Qp condensed_mpc_qp(std::mt19937 &rng, int n, double lambda, double rate)
{
    std::uniform_real_distribution<double> ur(-1.0, 1.0);
    VectorXd g(n);
    const double a = 0.92, w = 0.35;  // pole radius and angle
    for (int k = 0; k < n; ++k) g(k) = 0.25 * std::pow(a, k) * std::sin(w * (k + 1)) / std::sin(w);
    MatrixXd Phi = MatrixXd::Zero(n, n);
    for (int i = 0; i < n; ++i)
        for (int j = 0; j <= i; ++j) Phi(i, j) = g(i - j);
    VectorXd ref(n);
    const double amp = 2.0 * ur(rng), ph = 3.0 * ur(rng);
    for (int i = 0; i < n; ++i) ref(i) = amp * std::sin(0.2 * i + ph) + 0.5 * ur(rng);
    Qp p;
    p.n = n;
    p.m = n - 1;
    p.H = Phi.transpose() * Phi + lambda * MatrixXd::Identity(n, n);
    p.H = 0.5 * (p.H + p.H.transpose());
    p.q = -Phi.transpose() * ref;
    p.A = rate_rows(n);
    p.l = VectorXd::Constant(n - 1, -rate);
    p.u = VectorXd::Constant(n - 1, rate);
    p.lb = VectorXd::Constant(n, -1.0);
    p.ub = VectorXd::Constant(n, 1.0);
    return p;
}

uint32_t g_fake_cycles = 0u;
uint32_t g_fake_step = 1000u;
uint32_t fake_counter()
{
    const uint32_t now = g_fake_cycles;
    g_fake_cycles += g_fake_step;
    return now;
}

}  // namespace

// ============================================================================ (a) small --

TEST(Qp, UnconstrainedMatchesClosedForm)
{
    std::mt19937 rng(1);
    std::normal_distribution<double> g(0.0, 1.0);
    for (int draw = 0; draw < 20; ++draw) {
        Qp p;
        p.n = 6;
        p.m = 0;
        p.H = random_spd(rng, p.n, 0.5, 5.0);
        p.q.resize(p.n);
        for (int i = 0; i < p.n; ++i) p.q(i) = g(rng);
        p.A.resize(0, p.n);
        p.l.resize(0);
        p.u.resize(0);
        p.lb = VectorXd::Constant(p.n, -kInf);
        p.ub = VectorXd::Constant(p.n, kInf);
        Solver s(p, tight_settings());
        ASSERT_EQ(s.solve(), SL_OK);
        EXPECT_EQ(s.info.status, SL_QP_SOLVED);
        const VectorXd zref = -p.H.ldlt().solve(p.q);
        EXPECT_LT((s.z(p.n) - zref).lpNorm<Eigen::Infinity>(), 1e-4 * (1.0 + zref.norm()));
        for (int i = 0; i < p.n; ++i) EXPECT_EQ(s.sol.y_box[i], 0.0f);
    }
}

TEST(Qp, DiagonalBoxActiveIsClippedMinimiser)
{
    // H diagonal: the solution is the unconstrained minimiser clipped to the box, exactly.
    Qp p;
    p.n = 3;
    p.m = 0;
    p.H = VectorXd((VectorXd(3) << 2.0, 1.0, 4.0).finished()).asDiagonal();
    p.q = (VectorXd(3) << -6.0, 0.5, 2.0).finished();  // unconstrained: 3, -0.5, -0.5
    p.A.resize(0, 3);
    p.l.resize(0);
    p.u.resize(0);
    p.lb = (VectorXd(3) << -1.0, -1.0, 0.0).finished();
    p.ub = (VectorXd(3) << 1.0, 1.0, 1.0).finished();
    Solver s(p, tight_settings());
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_SOLVED);
    EXPECT_NEAR(s.sol.z[0], 1.0f, 1e-5f);
    EXPECT_NEAR(s.sol.z[1], -0.5f, 1e-5f);
    EXPECT_NEAR(s.sol.z[2], 0.0f, 1e-5f);
    // Duals: y_box = -(H z + q): 4 at the upper bound of z0, -2 at the lower bound of z2.
    EXPECT_NEAR(s.sol.y_box[0], 4.0f, 1e-3f);
    EXPECT_NEAR(s.sol.y_box[1], 0.0f, 1e-3f);
    EXPECT_NEAR(s.sol.y_box[2], -2.0f, 1e-3f);
}

TEST(Qp, SmallConstrainedMatchesBruteForceActiveSet)
{
    std::mt19937 rng(2);
    std::normal_distribution<double> g(0.0, 1.0);
    std::uniform_real_distribution<double> ub(0.2, 1.5);
    double worst = 0.0;
    for (int draw = 0; draw < 60; ++draw) {
        Qp p;
        p.n = 3;
        p.m = 2;
        p.H = random_spd(rng, p.n, 0.3, 5.0);
        p.q.resize(p.n);
        for (int i = 0; i < p.n; ++i) p.q(i) = 2.0 * g(rng);
        p.A.resize(p.m, p.n);
        for (int i = 0; i < p.m; ++i)
            for (int j = 0; j < p.n; ++j) p.A(i, j) = g(rng);
        p.l = (VectorXd(2) << -ub(rng), -kInf).finished();
        p.u = (VectorXd(2) << ub(rng), ub(rng)).finished();
        p.lb = VectorXd::Constant(p.n, -1.0);
        p.ub = VectorXd::Constant(p.n, 1.0);
        const VectorXd zref = brute_force(p);
        Solver s(p, tight_settings());
        ASSERT_EQ(s.solve(), SL_OK);
        EXPECT_EQ(s.info.status, SL_QP_SOLVED) << "draw " << draw;
        const double err = (s.z(p.n) - zref).lpNorm<Eigen::Infinity>();
        worst = std::max(worst, err);
        EXPECT_LT(err, 1e-4) << "draw " << draw;
    }
    std::printf("[qp] small constrained vs brute force: max |z - z_ref| = %.2e\n", worst);
}

// ==================================================================== (b) random N = 20 --

TEST(Qp, ReferenceIpmSatisfiesKkt)
{
    std::mt19937 rng(3);
    for (int draw = 0; draw < 10; ++draw) {
        const Qp p = random_rate_qp(rng, 20, 0.3);
        VectorXd lam, h;
        MatrixXd G;
        const VectorXd z = ipm_solve(p, &lam, &G, &h);
        expect_kkt(p, z, lam, G, h, 1e-9);
        EXPECT_LT(ipm_iterations_last, 100);
    }
}

TEST(Qp, RandomRateLimitedQpsMatchDoubleReference)
{
    std::mt19937 rng(4);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    st.eps_abs = 1e-5f;
    st.eps_rel = 1e-5f;
    st.max_iter = 20000u;
    st.warm_start = false;
    const int draws = 200;
    std::vector<double> errs;
    std::vector<uint32_t> iters;
    for (int draw = 0; draw < draws; ++draw) {
        const Qp p = random_rate_qp(rng, 20, 0.3);
        const VectorXd zref = ipm_solve(p);
        Solver s(p, st);
        ASSERT_EQ(s.solve(), SL_OK);
        ASSERT_EQ(s.info.status, SL_QP_SOLVED) << "draw " << draw;
        const double err = (s.z(p.n) - zref).lpNorm<Eigen::Infinity>();
        errs.push_back(err);
        iters.push_back(s.info.iter);
        EXPECT_LT(err, 1e-3 * 2.0) << "draw " << draw;  // 1e-3 of the range [-1, 1]
        // the returned z is within its box exactly and within the rate limits to tolerance
        for (int i = 0; i < p.n; ++i) {
            EXPECT_GE(s.sol.z[i], -1.0f);
            EXPECT_LE(s.sol.z[i], 1.0f);
        }
        for (int i = 0; i + 1 < p.n; ++i) {
            EXPECT_LE(std::fabs(s.sol.z[i + 1] - s.sol.z[i]), 0.3f + 1e-3f);
        }
    }
    std::sort(errs.begin(), errs.end());
    std::sort(iters.begin(), iters.end());
    std::printf("[qp] N=20 M=19, %d draws, eps 1e-5: |z - z_ref|_inf median %.2e, p95 %.2e, "
                "max %.2e; iterations median %u, p95 %u, max %u\n",
                draws, errs[draws / 2], errs[draws * 95 / 100], errs.back(), iters[draws / 2],
                iters[draws * 95 / 100], iters.back());
    ::testing::Test::RecordProperty("median_err", std::to_string(errs[draws / 2]));
    ::testing::Test::RecordProperty("max_err", std::to_string(errs.back()));
}

TEST(Qp, CondensedMpcHorizon45)
{
    // The DeePC horizon with one input: N = 45, M = 44 (the default capacities).
    ASSERT_GE(SL_QP_N, 45);
    ASSERT_GE(SL_QP_M, 44);
    std::mt19937 rng(5);
    const int draws = 30;
    std::vector<uint32_t> it_default, it_tight;
    std::vector<double> e_default, e_tight;
    for (int draw = 0; draw < draws; ++draw) {
        const Qp p = condensed_mpc_qp(rng, 45, 0.05, 0.15);
        const VectorXd zref = ipm_solve(p);
        sl_qp_settings_t st;
        sl_qp_settings_default(&st);
        st.max_iter = 20000u;
        Solver s(p, st);
        ASSERT_EQ(s.solve(), SL_OK);
        ASSERT_EQ(s.info.status, SL_QP_SOLVED);
        it_default.push_back(s.info.iter);
        e_default.push_back((s.z(p.n) - zref).lpNorm<Eigen::Infinity>());
        st.eps_abs = st.eps_rel = 1e-5f;
        Solver t(p, st);
        ASSERT_EQ(t.solve(), SL_OK);
        ASSERT_EQ(t.info.status, SL_QP_SOLVED);
        it_tight.push_back(t.info.iter);
        e_tight.push_back((t.z(p.n) - zref).lpNorm<Eigen::Infinity>());
        EXPECT_LT(e_tight.back(), 2e-3);
    }
    std::sort(it_default.begin(), it_default.end());
    std::sort(it_tight.begin(), it_tight.end());
    std::sort(e_default.begin(), e_default.end());
    std::sort(e_tight.begin(), e_tight.end());
    std::printf("[qp] N=45 M=44 condensed MPC, %d draws: eps 1e-4 iters median %u max %u, "
                "err median %.2e max %.2e; eps 1e-5 iters median %u max %u, err median %.2e "
                "max %.2e\n",
                draws, it_default[draws / 2], it_default.back(), e_default[draws / 2],
                e_default.back(), it_tight[draws / 2], it_tight.back(), e_tight[draws / 2],
                e_tight.back());
    std::printf("[qp] sizeof: workspace %zu B, solution %zu B, info %zu B, settings %zu B "
                "(SL_QP_N=%d, SL_QP_M=%d, host ABI)\n",
                sizeof(sl_qp_workspace_t), sizeof(sl_qp_solution_t), sizeof(sl_qp_info_t),
                sizeof(sl_qp_settings_t), SL_QP_N, SL_QP_M);
}

// ============================================================== (c) iteration cap, deadline --

TEST(Qp, IterationCapGivesMaxIterWithFiniteIterateInBox)
{
    std::mt19937 rng(6);
    Qp p = random_rate_qp(rng, 20, 0.3);
    // ADMM's iteration cap: rows of +-1 go to the exact active-set path first, so the same
    // constraints are given as 0.5 (z_{i+1} - z_i) in [-0.15, 0.15] (a dense row for qp.c).
    p.A *= 0.5;
    p.l *= 0.5;
    p.u *= 0.5;
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    st.max_iter = 7u;
    st.check_termination = 5u;
    Solver s(p, st);
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_MAX_ITER_REACHED);
    EXPECT_EQ(s.info.iter, 7u);
    EXPECT_TRUE(std::isfinite(s.info.prim_res));
    EXPECT_TRUE(std::isfinite(s.info.dual_res));
    EXPECT_GT(s.info.prim_res + s.info.dual_res, 0.0f);
    for (int i = 0; i < p.n; ++i) {
        EXPECT_TRUE(std::isfinite(s.sol.z[i]));
        EXPECT_GE(s.sol.z[i], -1.0f);
        EXPECT_LE(s.sol.z[i], 1.0f);
    }
}

TEST(Qp, ZeroOrTinyCycleBudgetGivesDeadline)
{
    std::mt19937 rng(7);
    Qp p = random_rate_qp(rng, 20, 0.3);
    // the rate rows as 0.5 (z_{i+1} - z_i) in [-0.15, 0.15]: the same feasible set, but rows the
    // exact path does not take, so that the budget below counts ADMM iterations (the exact
    // path's own deadline: ExactPathHonoursTheCycleBudget)
    p.A *= 0.5;
    p.l *= 0.5;
    p.u *= 0.5;
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    st.cycle_fn = fake_counter;
    st.warm_start = false;

    // budget 0: no iteration at all, the starting point (0, inside the box) comes back
    st.max_cycles = 0u;
    Solver s(p, st);
    g_fake_cycles = 0u;
    g_fake_step = 1000u;
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_DEADLINE_REACHED);
    EXPECT_EQ(s.info.iter, 0u);
    for (int i = 0; i < p.n; ++i) EXPECT_EQ(s.sol.z[i], 0.0f);

    // 1000 cycles per counter read, budget 12 500: reads at 0 (start), 1000, 2000, ... so
    // 12 iterations start (elapsed 1000 .. 12000 < 12500), the 13th check stops it.
    st.max_cycles = 12500u;
    ASSERT_EQ(sl_qp_update_settings(s.ws.get(), &st), SL_OK);
    g_fake_cycles = 0xFFFFF000u;  // the counter wraps during the solve
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_DEADLINE_REACHED);
    EXPECT_EQ(s.info.iter, 12u);
    EXPECT_EQ(s.info.cycles, 14000u);  // 13 loop reads + the final read
    for (int i = 0; i < p.n; ++i) EXPECT_TRUE(std::isfinite(s.sol.z[i]));

    // no counter: the budget is ignored and the solve completes (ADMM on the halved rows: an
    // iteration cap that lets it)
    st.cycle_fn = nullptr;
    st.max_iter = 20000u;
    ASSERT_EQ(sl_qp_update_settings(s.ws.get(), &st), SL_OK);
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_SOLVED);
    EXPECT_EQ(s.info.cycles, 0u);
}

// =========================================================================== (d) warm start --

// The exact path checks the budget before each working set and once after it: a solution found
// after the budget is DEADLINE_REACHED, never returned as SOLVED.
TEST(Qp, ExactPathHonoursTheCycleBudget)
{
    // a draw the exact path solves from cold (without budget pressure: SOLVED, iter 0)
    std::mt19937 rng(7);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    st.cycle_fn = fake_counter;
    st.warm_start = false;
    st.max_cycles = 0xFFFFFFFFu;
    Qp p;
    bool found = false;
    for (int draw = 0; draw < 64 && !found; ++draw) {
        p = random_rate_qp(rng, 20, 0.3);
        Solver probe(p, st);
        g_fake_cycles = 0u;
        g_fake_step = 1u;
        ASSERT_EQ(probe.solve(), SL_OK);
        found = probe.info.status == SL_QP_SOLVED && probe.info.iter == 0u;
    }
    ASSERT_TRUE(found);
    Solver s(p, st);
    // 1000 cycles per read, budget 1500: the first working set starts (elapsed 1000), the next
    // check (2000) stops the path, or the check after it finds the solution late
    st.max_cycles = 1500u;
    ASSERT_EQ(sl_qp_update_settings(s.ws.get(), &st), SL_OK);
    g_fake_cycles = 0u;
    g_fake_step = 1000u;
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_DEADLINE_REACHED);
    EXPECT_EQ(s.info.iter, 0u);
    EXPECT_LE(s.info.as_iter, 1u);
    for (int i = 0; i < p.n; ++i) EXPECT_TRUE(std::isfinite(s.sol.z[i]));
}

TEST(Qp, WarmStartTakesFewerIterationsOnPerturbedProblem)
{
    std::mt19937 rng(8);
    std::normal_distribution<double> g(0.0, 1.0);
    int fewer = 0;
    uint32_t sum_warm = 0u, sum_cold = 0u;
    const int draws = 20;
    for (int draw = 0; draw < draws; ++draw) {
        Qp p = condensed_mpc_qp(rng, 45, 0.05, 0.15);
        sl_qp_settings_t st;
        sl_qp_settings_default(&st);
        st.check_termination = 1u;  // exact iteration counts
        Solver warm(p, st);
        ASSERT_EQ(warm.solve(), SL_OK);
        ASSERT_EQ(warm.info.status, SL_QP_SOLVED);
        // next control step: q perturbed by 1 %
        for (int i = 0; i < p.n; ++i) {
            warm.f.q[static_cast<size_t>(i)] *= static_cast<float>(1.0 + 0.01 * g(rng));
        }
        ASSERT_EQ(warm.solve(), SL_OK);
        ASSERT_EQ(warm.info.status, SL_QP_SOLVED);
        const uint32_t it_warm = warm.info.iter;

        st.warm_start = false;
        ASSERT_EQ(sl_qp_update_settings(warm.ws.get(), &st), SL_OK);
        ASSERT_EQ(warm.solve(), SL_OK);
        ASSERT_EQ(warm.info.status, SL_QP_SOLVED);
        const uint32_t it_cold = warm.info.iter;
        if (draw == 0) {
            EXPECT_LT(it_warm, it_cold);
        }
        fewer += (it_warm < it_cold) ? 1 : 0;
        sum_warm += it_warm;
        sum_cold += it_cold;
    }
    // ADMM's warm start is not better on every draw (fixed rho; the previous duals can point
    // the wrong way on a changed active set), but it is on most and on the total.
    std::printf("[qp] warm start (N=45, 1%% perturbation of q, %d draws): fewer iterations on "
                "%d, total %u warm vs %u cold\n",
                draws, fewer, sum_warm, sum_cold);
    EXPECT_GE(fewer, draws * 8 / 10);
    EXPECT_LT(4u * sum_warm, 3u * sum_cold);  // at least 25 % fewer in total
}

TEST(Qp, ExplicitWarmStartAtSolutionConvergesAtOnce)
{
    std::mt19937 rng(9);
    const Qp p = random_rate_qp(rng, 20, 0.3);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    st.check_termination = 1u;
    Solver s(p, st);
    ASSERT_EQ(s.solve(), SL_OK);
    ASSERT_EQ(s.info.status, SL_QP_SOLVED);
    const uint32_t cold = s.info.iter;
    const sl_qp_solution_t sol = s.sol;
    sl_qp_reset_iterate(s.ws.get());
    ASSERT_EQ(sl_qp_warm_start(s.ws.get(), sol.z, sol.y, sol.y_box), SL_OK);
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_SOLVED);
    EXPECT_LT(s.info.iter, cold);
    EXPECT_EQ(sl_qp_warm_start(s.ws.get(), nullptr, nullptr, nullptr), SL_ERR_NULL);
    float bad[SL_QP_N] = {0};
    bad[3] = kNaNf;
    EXPECT_EQ(sl_qp_warm_start(s.ws.get(), bad, nullptr, nullptr), SL_ERR_NONFINITE);
}

// ======================================================================== (e) infeasibility --

TEST(Qp, ContradictoryRowsArePrimalInfeasible)
{
    // z0 + z1 >= 1 and z0 + z1 <= 0 (two rows of A), box unbounded.
    Qp p;
    p.n = 2;
    p.m = 2;
    p.H = MatrixXd::Identity(2, 2);
    p.q = VectorXd::Zero(2);
    p.A = (MatrixXd(2, 2) << 1, 1, 1, 1).finished();
    p.l = (VectorXd(2) << 1.0, -kInf).finished();
    p.u = (VectorXd(2) << kInf, 0.0).finished();
    p.lb = VectorXd::Constant(2, -kInf);
    p.ub = VectorXd::Constant(2, kInf);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    Solver s(p, st);
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_PRIMAL_INFEASIBLE);
    EXPECT_LT(s.info.iter, st.max_iter);
    // the workspace stays usable: a feasible variant solves cold
    s.f.l[0] = -1.0f;
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_SOLVED);
}

TEST(Qp, BoxAgainstRowIsPrimalInfeasible)
{
    // z in [0, 1]^3 but z0 + z1 + z2 >= 4; rate limits too.
    Qp p;
    p.n = 3;
    p.m = 1;
    p.H = VectorXd((VectorXd(3) << 1.0, 2.0, 3.0).finished()).asDiagonal();
    p.q = (VectorXd(3) << 0.1, -0.2, 0.3).finished();
    p.A = MatrixXd::Ones(1, 3);
    p.l = VectorXd::Constant(1, 4.0);
    p.u = VectorXd::Constant(1, kInf);
    p.lb = VectorXd::Zero(3);
    p.ub = VectorXd::Ones(3);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    Solver s(p, st);
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_PRIMAL_INFEASIBLE);
}

TEST(Qp, UnboundedDirectionIsDualInfeasible)
{
    // H = diag(1, 0) (positive semidefinite), q = (0, -1), z1 unbounded above.
    Qp p;
    p.n = 2;
    p.m = 0;
    p.H = VectorXd((VectorXd(2) << 1.0, 0.0).finished()).asDiagonal();
    p.q = (VectorXd(2) << 0.0, -1.0).finished();
    p.A.resize(0, 2);
    p.l.resize(0);
    p.u.resize(0);
    p.lb = (VectorXd(2) << -1.0, 0.0).finished();
    p.ub = (VectorXd(2) << 1.0, kInf).finished();
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    Solver s(p, st);
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_DUAL_INFEASIBLE);
    // bounded above: it solves (z1 = 5)
    s.f.ub[1] = 5.0f;
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_SOLVED);
    EXPECT_NEAR(s.sol.z[1], 5.0f, 1e-3f);
}

// ========================================================================= (f) error codes --

TEST(Qp, BadVectorsGiveErrorsAndLeaveWorkspaceUnchanged)
{
    std::mt19937 rng(10);
    const Qp p = random_rate_qp(rng, 20, 0.3);
    // The point is bytewise identity (a refused solve writes nothing into the workspace), so every
    // byte of it must be defined: the workspace is zeroed by Solver, and the settings it copies in
    // whole (padding after warm_start included) are zeroed here before their defaults.
    sl_qp_settings_t st;
    std::memset(&st, 0, sizeof st);
    sl_qp_settings_default(&st);
    Solver s(p, st);
    ASSERT_EQ(s.solve(), SL_OK);
    ASSERT_EQ(s.info.status, SL_QP_SOLVED);
    const sl_qp_solution_t good = s.sol;  // float arrays only: no padding
    std::vector<unsigned char> before(sizeof(sl_qp_workspace_t));
    std::memcpy(before.data(), s.ws.get(), before.size());
    auto unchanged = [&]() {
        return std::memcmp(before.data(), s.ws.get(), before.size()) == 0 &&
               std::memcmp(&good, &s.sol, sizeof good) == 0;
    };

    FloatQp f = s.f;
    auto solve_with = [&](const FloatQp &g) {
        return sl_qp_solve(s.ws.get(), g.q.data(), g.l.data(), g.u.data(), g.lb.data(),
                           g.ub.data(), &s.sol, &s.info);
    };
    f.q[4] = kNaNf;
    EXPECT_EQ(solve_with(f), SL_ERR_NONFINITE);
    EXPECT_EQ(s.info.status, SL_QP_UNSOLVED);
    EXPECT_TRUE(unchanged());
    f.q[4] = kInff;
    EXPECT_EQ(solve_with(f), SL_ERR_NONFINITE);
    f = s.f;
    f.l[2] = kNaNf;
    EXPECT_EQ(solve_with(f), SL_ERR_NONFINITE);
    f = s.f;
    f.ub[0] = kNaNf;
    EXPECT_EQ(solve_with(f), SL_ERR_NONFINITE);
    f = s.f;
    f.l[3] = 0.5f;
    f.u[3] = 0.4f;  // l > u
    EXPECT_EQ(solve_with(f), SL_ERR_RANGE);
    EXPECT_EQ(s.info.status, SL_QP_UNSOLVED);
    EXPECT_TRUE(unchanged());
    f = s.f;
    f.lb[5] = 2.0f;  // lb > ub
    EXPECT_EQ(solve_with(f), SL_ERR_RANGE);
    f = s.f;
    f.lb[5] = kInff;  // a lower bound of +inf
    f.ub[5] = kInff;
    EXPECT_EQ(solve_with(f), SL_ERR_RANGE);
    EXPECT_TRUE(unchanged());
    EXPECT_EQ(sl_qp_solve(s.ws.get(), nullptr, s.f.l.data(), s.f.u.data(), s.f.lb.data(),
                          s.f.ub.data(), &s.sol, &s.info),
              SL_ERR_NULL);
    EXPECT_EQ(sl_qp_solve(s.ws.get(), s.f.q.data(), nullptr, s.f.u.data(), s.f.lb.data(),
                          s.f.ub.data(), &s.sol, &s.info),
              SL_ERR_NULL);
    EXPECT_EQ(sl_qp_solve(s.ws.get(), s.f.q.data(), s.f.l.data(), s.f.u.data(), s.f.lb.data(),
                          s.f.ub.data(), nullptr, &s.info),
              SL_ERR_NULL);
    EXPECT_TRUE(unchanged());
    // infinite bounds are allowed and mean "no bound"
    f = s.f;
    f.lb[1] = -kInff;
    f.u[1] = kInff;
    EXPECT_EQ(solve_with(f), SL_OK);
    // still usable: the same problem solves again, warm, at once and to the same point
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_SOLVED);
    for (int i = 0; i < p.n; ++i) EXPECT_NEAR(s.sol.z[i], good.z[i], 2e-3f);
}

TEST(Qp, SetupValidatesItsInputs)
{
    std::unique_ptr<sl_qp_workspace_t> ws(new sl_qp_workspace_t());
    std::memset(ws.get(), 0, sizeof(*ws));
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    float H[4] = {2.0f, 0.5f, 0.5f, 1.0f};
    float A[2] = {1.0f, -1.0f};
    float q[2] = {0.0f, 0.0f}, l[1] = {0.0f}, u[1] = {0.0f}, lb[2] = {0, 0}, ub[2] = {0, 0};
    sl_qp_solution_t sol;
    sl_qp_info_t info;

    // never set up
    EXPECT_EQ(sl_qp_solve(ws.get(), q, l, u, lb, ub, &sol, &info), SL_ERR_STATE);
    EXPECT_EQ(sl_qp_update_settings(ws.get(), &st), SL_ERR_STATE);

    EXPECT_EQ(sl_qp_setup(nullptr, H, A, 2u, 1u, &st), SL_ERR_NULL);
    EXPECT_EQ(sl_qp_setup(ws.get(), nullptr, A, 2u, 1u, &st), SL_ERR_NULL);
    EXPECT_EQ(sl_qp_setup(ws.get(), H, nullptr, 2u, 1u, &st), SL_ERR_NULL);
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, nullptr), SL_ERR_NULL);
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 0u, 1u, &st), SL_ERR_SIZE);
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, SL_QP_N + 1u, 1u, &st), SL_ERR_SIZE);
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, SL_QP_M + 1u, &st), SL_ERR_SIZE);
    // a caller compiled with other capacities than qp.c
    EXPECT_EQ(sl_qp_setup_abi(ws.get(), SL_QP_ABI_TAG + 1u, H, A, 2u, 1u, &st, nullptr), SL_ERR_SIZE);

    H[1] = kNaNf;
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &st), SL_ERR_NONFINITE);
    H[1] = 0.4f;  // asymmetric
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &st), SL_ERR_RANGE);
    H[1] = 0.5f;
    A[1] = kInff;
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &st), SL_ERR_NONFINITE);
    A[1] = -1.0f;

    sl_qp_settings_t bad = st;
    bad.rho = 0.0f;
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &bad), SL_ERR_RANGE);
    bad = st;
    bad.alpha = 2.0f;
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &bad), SL_ERR_RANGE);
    bad = st;
    bad.max_iter = 0u;
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &bad), SL_ERR_RANGE);
    bad = st;
    bad.eps_abs = 0.0f;
    bad.eps_rel = 0.0f;
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &bad), SL_ERR_RANGE);
    bad = st;
    bad.sigma = kNaNf;
    EXPECT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &bad), SL_ERR_NONFINITE);

    // non-convex H (eigenvalues 3, -1): refused, whatever rho would add
    float Hn[4] = {1.0f, 2.0f, 2.0f, 1.0f};
    EXPECT_EQ(sl_qp_setup(ws.get(), Hn, A, 2u, 1u, &st), SL_ERR_RANGE);
    // positive semidefinite (singular) H is accepted
    float Hs[4] = {1.0f, 1.0f, 1.0f, 1.0f};
    EXPECT_EQ(sl_qp_setup(ws.get(), Hs, A, 2u, 1u, &st), SL_OK);

    ASSERT_EQ(sl_qp_setup(ws.get(), H, A, 2u, 1u, &st), SL_OK);
    // rho / sigma live in the factor: changing them needs a new setup
    bad = st;
    bad.rho = 1.0f;
    EXPECT_EQ(sl_qp_update_settings(ws.get(), &bad), SL_ERR_RANGE);
    bad = st;
    bad.max_iter = 3u;
    EXPECT_EQ(sl_qp_update_settings(ws.get(), &bad), SL_OK);
    EXPECT_EQ(sl_qp_update_settings(ws.get(), nullptr), SL_ERR_NULL);

    // m = 0 takes NULL A, l, u
    ASSERT_EQ(sl_qp_setup(ws.get(), H, nullptr, 2u, 0u, &st), SL_OK);
    lb[0] = lb[1] = -1.0f;
    ub[0] = ub[1] = 1.0f;
    q[0] = -1.0f;
    EXPECT_EQ(sl_qp_solve(ws.get(), q, nullptr, nullptr, lb, ub, &sol, nullptr), SL_OK);
}

// ========================================================================== (g) name tables --

TEST(Qp, StatusNamesAreDistinctAndBounded)
{
    std::vector<std::string> names;
    for (int i = 0; i < SL_QP_STATUS_COUNT; ++i) {
        const char *s = sl_qp_status_str(static_cast<sl_qp_status_t>(i));
        ASSERT_NE(s, nullptr);
        EXPECT_GT(std::strlen(s), 0u);
        EXPECT_STRNE(s, "invalid status");
        for (const auto &o : names) EXPECT_NE(o, s);
        names.emplace_back(s);
    }
    EXPECT_STREQ(sl_qp_status_str(SL_QP_SOLVED), "solved");
    EXPECT_STREQ(sl_qp_status_str(SL_QP_PRIMAL_INFEASIBLE), "primal infeasible");
    EXPECT_STREQ(sl_qp_status_str(SL_QP_STATUS_COUNT), "invalid status");
    EXPECT_STREQ(sl_qp_status_str(static_cast<sl_qp_status_t>(-1)), "invalid status");
    EXPECT_STREQ(sl_err_str(SL_ERR_RANGE), "value out of range");
}

// ================================================================ (h) factors given (C1) --

namespace {

// The setup products of a RAM setup, copied out in the layouts of sl_qp_factors_t.
struct CopiedFactors {
    std::vector<float> L, G, LH, habs;
    sl_qp_factors_t f{};
    CopiedFactors(const sl_qp_workspace_t &ws, int n, bool with_g)
    {
        const size_t nt = static_cast<size_t>(n * (n + 1) / 2);
        L.assign(ws.L, ws.L + nt);
        f.L = L.data();
        f.rho = ws.settings.rho;
        f.sigma = ws.settings.sigma;
#if SL_QP_ACTIVE_SET
        if (with_g) {
            G.assign(ws.G, ws.G + static_cast<size_t>(n * n));
            LH.assign(ws.LH, ws.LH + nt);
            habs.assign(ws.habs, ws.habs + static_cast<size_t>(n));
            f.G = G.data();
            f.LH = LH.data();
            f.habs = habs.data();
        }
#else
        (void)with_g;
#endif
    }
};

}  // namespace

TEST(Qp, SetupFactoredWithCopiedFactorsSolvesIdentically)
{
    std::mt19937 rng(21);
    std::normal_distribution<double> g(0.0, 1.0);
    for (int draw = 0; draw < 6; ++draw) {
        // box-only (active-set path) and rate-limited draws, N = 45
        Qp p = condensed_mpc_qp(rng, 45, 0.05, 0.15);
        if (draw % 2 == 0) {
            p.m = 0;
            p.A.resize(0, p.n);
            p.l.resize(0);
            p.u.resize(0);
        }
        sl_qp_settings_t st;
        sl_qp_settings_default(&st);
        Solver a(p, st);
        ASSERT_EQ(a.ws->magic != 0u, true);
#if SL_QP_ACTIVE_SET
        const bool with_g = a.ws->have_g;
#else
        const bool with_g = false;
#endif
        CopiedFactors cf(*a.ws, p.n, with_g);
        std::unique_ptr<sl_qp_workspace_t> ws2(new sl_qp_workspace_t());
        std::memset(ws2.get(), 0, sizeof(*ws2));
        ASSERT_EQ(sl_qp_setup_factored(ws2.get(), a.f.H.data(), p.m > 0 ? a.f.A.data() : nullptr,
                                       static_cast<uint32_t>(p.n), static_cast<uint32_t>(p.m), &st,
                                       &cf.f),
                  SL_OK);
        for (int step = 0; step < 3; ++step) {  // warm starts included
            ASSERT_EQ(a.solve(), SL_OK);
            sl_qp_solution_t sol2{};
            sl_qp_info_t info2{};
            ASSERT_EQ(sl_qp_solve(ws2.get(), a.f.q.data(), a.f.l.data(), a.f.u.data(),
                                  a.f.lb.data(), a.f.ub.data(), &sol2, &info2),
                      SL_OK);
            EXPECT_EQ(a.info.status, info2.status);
            EXPECT_EQ(a.info.iter, info2.iter);
            EXPECT_EQ(a.info.as_iter, info2.as_iter);
            EXPECT_EQ(std::memcmp(a.sol.z, sol2.z, sizeof(float) * static_cast<size_t>(p.n)), 0)
                << "draw " << draw << " step " << step;
            for (int i = 0; i < p.n; ++i) {
                a.f.q[static_cast<size_t>(i)] *= static_cast<float>(1.0 + 0.05 * g(rng));
            }
        }
    }
}

TEST(Qp, SetupFactoredValidatesTheFactors)
{
    std::mt19937 rng(22);
    Qp p = condensed_mpc_qp(rng, 20, 0.05, 0.15);
    p.m = 0;
    p.A.resize(0, p.n);
    p.l.resize(0);
    p.u.resize(0);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    Solver a(p, st);
#if SL_QP_ACTIVE_SET
    ASSERT_TRUE(a.ws->have_g);
#endif
    CopiedFactors cf(*a.ws, p.n, SL_QP_ACTIVE_SET != 0);
    std::unique_ptr<sl_qp_workspace_t> ws(new sl_qp_workspace_t());
    std::memset(ws.get(), 0, sizeof(*ws));
    const float *H = a.f.H.data();
    const uint32_t n = static_cast<uint32_t>(p.n);
    auto setup = [&](const sl_qp_settings_t &s, const sl_qp_factors_t &f) {
        return sl_qp_setup_factored(ws.get(), H, nullptr, n, 0u, &s, &f);
    };
    EXPECT_EQ(setup(st, cf.f), SL_OK);
    sl_qp_factors_t f = cf.f;
    f.L = nullptr;
    EXPECT_EQ(setup(st, f), SL_ERR_NULL);
#if SL_QP_ACTIVE_SET
    f = cf.f;
    f.LH = nullptr;  // G without LH
    EXPECT_EQ(setup(st, f), SL_ERR_NULL);
    f = cf.f;
    f.G = f.LH = f.habs = nullptr;  // no active-set path: allowed
    EXPECT_EQ(setup(st, f), SL_OK);
#endif
    // rho / sigma must be the ones in the settings
    f = cf.f;
    f.rho *= 2.0f;
    EXPECT_EQ(setup(st, f), SL_ERR_RANGE);
    sl_qp_settings_t st2 = st;
    st2.sigma *= 2.0f;
    EXPECT_EQ(setup(st2, cf.f), SL_ERR_RANGE);
    // a factor made for another rho fails the spot check
    sl_qp_settings_t st3 = st;
    st3.rho = 2.0f * st.rho;
    Solver b(p, st3);
    CopiedFactors other(*b.ws, p.n, false);
    f = cf.f;
    f.L = other.L.data();
    EXPECT_EQ(setup(st, f), SL_ERR_RANGE);
    // a corrupted last row, a NaN, a wrong habs
    std::vector<float> L = cf.L;
    L[L.size() - 2] *= 1.01f;
    f = cf.f;
    f.L = L.data();
    EXPECT_EQ(setup(st, f), SL_ERR_RANGE);
    L = cf.L;
    L[3] = kNaNf;
    f.L = L.data();
    EXPECT_EQ(setup(st, f), SL_ERR_NONFINITE);
#if SL_QP_ACTIVE_SET
    std::vector<float> habs = cf.habs;
    habs[2] *= 1.01f;
    f = cf.f;
    f.habs = habs.data();
    EXPECT_EQ(setup(st, f), SL_ERR_RANGE);
    std::vector<float> G = cf.G;
    G[G.size() - 3] *= 1.01f;
    f = cf.f;
    f.G = G.data();
    EXPECT_EQ(setup(st, f), SL_ERR_RANGE);
#endif
    EXPECT_EQ(sl_qp_setup_factored(ws.get(), H, nullptr, n, 0u, &st,
                                   static_cast<const sl_qp_factors_t *>(nullptr)),
              SL_OK);  // NULL factors: the plain setup (RAM factors)
}

// ============================================ (i) the exact path with rate rows (box + A) --

namespace {

// The predictors' rate rows (qp.h, sl_qp_rate_bounds): row 0 is z_0 alone (bounds prev -+ d),
// row k >= 1 is z_k - z_{k-1}; m = n.
Qp predictor_rate_qp(std::mt19937 &rng, int n, double lambda, double rate, double prev)
{
    Qp p = condensed_mpc_qp(rng, n, lambda, rate);
    p.m = n;
    p.A = MatrixXd::Zero(n, n);
    for (int k = 0; k < n; ++k) {
        p.A(k, k) = 1.0;
        if (k > 0) p.A(k, k - 1) = -1.0;
    }
    p.l = VectorXd::Constant(n, -rate);
    p.u = VectorXd::Constant(n, rate);
    p.l(0) += prev;
    p.u(0) += prev;
    return p;
}

bool solved_exactly(const Solver &s) { return s.info.status == SL_QP_SOLVED && s.info.iter == 0u; }

}  // namespace

TEST(Qp, RateLimitedQpsSolveOnTheExactPathAndMatchTheReference)
{
    // Random difference-row QPs (N 20, 19 rows, boxes [-1, 1]) and condensed MPCs with the
    // predictors' rate rows (N 44 = SL_QP_M, 44 rows), cold, eps 1e-5 (as the ADMM test above).
    // The exact path accepts a point only when the KKT conditions hold to eps, so either path's
    // answer is within the 2e-3 asserted there (1e-3 of the range [-1, 1]). From the empty working
    // set the primal-dual update often cycles on these random draws (many rate rows active at
    // once): then ADMM finishes. Measured: 15 of 80 on the exact path (printed); asserted: every
    // draw solved and accurate, and at least one in eight on the exact path (it is not dead).
    std::mt19937 rng(31);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    st.eps_abs = 1e-5f;
    st.eps_rel = 1e-5f;
    st.max_iter = 20000u;
    st.warm_start = false;
    int exact = 0, total = 0;
    double worst = 0.0;
    for (int draw = 0; draw < 80; ++draw) {
        const Qp p = (draw % 2 == 0) ? random_rate_qp(rng, 20, 0.3)
                                     : predictor_rate_qp(rng, 44, 0.05, 0.15, 0.2);
        const VectorXd zref = ipm_solve(p);
        Solver s(p, st);
        ASSERT_EQ(s.solve(), SL_OK);
        ASSERT_EQ(s.info.status, SL_QP_SOLVED) << "draw " << draw;
        ++total;
        exact += solved_exactly(s) ? 1 : 0;
        const double err = (s.z(p.n) - zref).lpNorm<Eigen::Infinity>();
        worst = std::max(worst, err);
        EXPECT_LT(err, 2e-3) << "draw " << draw << " as_iter " << s.info.as_iter;
        // rows within the primal tolerance either path accepts: eps_abs + eps_rel max(|A z|, |z|)
        // <= 1e-5 + 1e-5 * 2 (|z| <= 1, two entries per row)
        const VectorXd Az = p.A * s.z(p.n);
        for (int k = 0; k < p.m; ++k) {
            EXPECT_LE(Az(k), p.u(k) + 3e-5) << "draw " << draw << " row " << k;
            EXPECT_GE(Az(k), p.l(k) - 3e-5) << "draw " << draw << " row " << k;
        }
    }
    std::printf("[qp] rate-limited, cold: %d of %d on the exact path, max |z - z_ref| %.2e\n",
                exact, total, worst);
    EXPECT_GE(exact, total / 8);
}

TEST(Qp, RateLimitedRecedingHorizonWarmStartsSolveEveryStep)
{
    // A sequence of drifting problems (q perturbed, prev = the input applied at the step before):
    // the warm solve starts from the previous solution's working set (settings.warm_start), the
    // cold one from the empty set; every step solved (either path) and within 2e-3 of the
    // reference, the first input within its rate bound. Working sets are printed: on these
    // condensed MPCs with many active rate rows the primal-dual update often cycles and ADMM
    // finishes (a known limitation, see qp.c).
    std::mt19937 rng(32);
    std::normal_distribution<double> g(0.0, 1.0);
    Qp p = predictor_rate_qp(rng, 44, 0.05, 0.15, 0.0);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    st.eps_abs = 1e-5f;
    st.eps_rel = 1e-5f;
    st.max_iter = 20000u;
    Solver warm(p, st);
    sl_qp_settings_t cst = st;
    cst.warm_start = false;
    Solver cold(p, cst);
    uint32_t as_warm = 0u, as_cold = 0u;
    double prev = 0.0;
    for (int step = 0; step < 30; ++step) {
        p.l(0) = prev - 0.15;
        p.u(0) = prev + 0.15;
        for (int i = 0; i < p.n; ++i) p.q(i) += 0.05 * g(rng);
        // q, l, u replaced in place (the workspaces keep pointers to H and A in f)
        const FloatQp now(p);
        warm.f.q = cold.f.q = now.q;
        warm.f.l = cold.f.l = now.l;
        warm.f.u = cold.f.u = now.u;
        ASSERT_EQ(sl_qp_solve(warm.ws.get(), warm.f.q.data(), warm.f.l.data(), warm.f.u.data(),
                              warm.f.lb.data(), warm.f.ub.data(), &warm.sol, &warm.info),
                  SL_OK);
        ASSERT_EQ(sl_qp_solve(cold.ws.get(), cold.f.q.data(), cold.f.l.data(), cold.f.u.data(),
                              cold.f.lb.data(), cold.f.ub.data(), &cold.sol, &cold.info),
                  SL_OK);
        EXPECT_EQ(warm.info.status, SL_QP_SOLVED) << "step " << step;
        EXPECT_EQ(cold.info.status, SL_QP_SOLVED) << "step " << step;
        const VectorXd zref = ipm_solve(p);
        EXPECT_LT((warm.z(p.n) - zref).lpNorm<Eigen::Infinity>(), 2e-3) << "step " << step;
        EXPECT_LE(std::fabs(warm.sol.z[0] - prev), 0.15 + 1e-5);
        as_warm += warm.info.as_iter;
        as_cold += cold.info.as_iter;
        prev = warm.sol.z[0];
    }
    std::printf("[qp] receding horizon, 30 steps: working sets %u warm, %u cold\n", as_warm, as_cold);
}

TEST(Qp, DependentActiveRowsAreHandled)
{
    // z0 <= 0 and z1 <= 0.5 (box), z1 - z0 <= 0.5 (a rate row) and a singleton row z0 in
    // [-1, 0] whose upper bound coincides with the box's: q pulls every variable up, so at the
    // optimum z = (0, 0.5, 1) four rows are active on the first two variables (LICQ fails).
    Qp p;
    p.n = 3;
    p.m = 3;
    p.H = MatrixXd::Identity(3, 3);
    p.q = (VectorXd(3) << -5.0, -5.0, -1.0).finished();
    p.A = (MatrixXd(3, 3) << 1, 0, 0, -1, 1, 0, 0, -1, 1).finished();
    p.l = (VectorXd(3) << -1.0, -0.5, -0.5).finished();
    p.u = (VectorXd(3) << 0.0, 0.5, 0.5).finished();
    p.lb = VectorXd::Constant(3, -2.0);
    p.ub = (VectorXd(3) << 0.0, 0.5, 2.0).finished();
    sl_qp_settings_t st = tight_settings();
    Solver s(p, st);
    ASSERT_EQ(s.solve(), SL_OK);
    ASSERT_EQ(s.info.status, SL_QP_SOLVED);
    EXPECT_TRUE(solved_exactly(s)) << "as_iter " << s.info.as_iter << " iter " << s.info.iter;
    EXPECT_NEAR(s.sol.z[0], 0.0f, 1e-5f);
    EXPECT_NEAR(s.sol.z[1], 0.5f, 1e-5f);
    EXPECT_NEAR(s.sol.z[2], 1.0f, 1e-5f);  // z2 = 1 (its own minimiser, z2 - z1 = 0.5 allowed)
    // stationarity with the returned duals: H z + q + A^T y + y_box = 0
    VectorXd y(3), yb(3);
    for (int i = 0; i < 3; ++i) {
        y(i) = s.sol.y[i];
        yb(i) = s.sol.y_box[i];
    }
    const VectorXd r = p.H * s.z(3) + p.q + p.A.transpose() * y + yb;
    EXPECT_LT(r.lpNorm<Eigen::Infinity>(), 1e-4);
    for (int i = 0; i < 3; ++i) {  // every dual >= 0: every active side is an upper one
        EXPECT_GE(y(i), -1e-5);
        EXPECT_GE(yb(i), -1e-5);
    }
}

TEST(Qp, InfeasibleRateAndBoxGiveAStatus)
{
    // The first rate row asks z0 in [2, 3] but the box is [0, 1]: primal infeasible, reported,
    // the returned iterate finite; then a reachable prev solves.
    std::mt19937 rng(33);
    Qp p = predictor_rate_qp(rng, 44, 0.05, 0.5, 2.5);
    sl_qp_settings_t st;
    sl_qp_settings_default(&st);
    Solver s(p, st);
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_PRIMAL_INFEASIBLE);
    for (int i = 0; i < p.n; ++i) EXPECT_TRUE(std::isfinite(s.sol.z[i]));
    s.f.l[0] = 0.5f;
    s.f.u[0] = 1.5f;
    ASSERT_EQ(s.solve(), SL_OK);
    EXPECT_EQ(s.info.status, SL_QP_SOLVED);
    EXPECT_GE(s.sol.z[0], 0.5f - 1e-6f);
}
