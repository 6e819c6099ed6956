// DeePC in the firmware (firmware/src/predict/deepc.c) on a small hand-made model header
// (tests/models/test_deepc_small.h: NU 1, NY 2, T_INI 3, HORIZON 4, made with host/control/deepc.py
// from an LTI given below), against double-precision Eigen references: the linear term, the QP's
// solution (exact active-set enumeration), ring order, error paths, the held safe input, and a
// closed loop on that LTI. The model-independent double oracle (DoubleQp with its box and rate
// rows, the exact enumeration, float-to-double helpers) is in deepc_test_oracle.h, shared with
// test_deepc_inc_fw.cpp and test_rom_mpc_fw.cpp.
//
// How the model gets in. The normal build compiles deepc.c into sl_core without a model header
// (it then provides only sl_deepc_available() == false), and qp.c with the default sizes. This
// translation unit compiles its own copies of qp.c and deepc.c with SL_MODEL_HEADER naming the
// test header, so both see SL_QP_N = SL_QP_M = 4 (qp.h's ABI tag check passes). So that these
// copies never meet sl_core's (duplicate C symbols, or worse: test_qp.cpp's calls silently
// resolving here) every external name of qp.c and deepc.c, functions and struct types, is
// renamed with a tdc_ prefix by the macros below before the sources are included. The struct
// types are renamed too: C++ would otherwise see two different sl_qp_workspace_t in one program
// (an ODR violation, e.g. through std::unique_ptr<sl_qp_workspace_t> in test_qp.cpp).
// The test DeepcFw.CoreBuildHasNoModel calls sl_core's own sl_deepc_available() to show both
// live side by side.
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

#include <math.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "deepc_test_oracle.h"

// --- the test's copies of qp.c and deepc.c, renamed (see the top comment) ---
#define sl_qp_settings_default tdc_sl_qp_settings_default
#define sl_qp_setup_abi tdc_sl_qp_setup_abi
#define sl_qp_update_settings tdc_sl_qp_update_settings
#define sl_qp_warm_start tdc_sl_qp_warm_start
#define sl_qp_warm_start_shifted tdc_sl_qp_warm_start_shifted
#define sl_qp_rate_bounds tdc_sl_qp_rate_bounds
#define sl_qp_reset_iterate tdc_sl_qp_reset_iterate
#define sl_qp_solve tdc_sl_qp_solve
#define sl_qp_status_str tdc_sl_qp_status_str
#define sl_qp_settings_t tdc_sl_qp_settings_t
#define sl_qp_workspace_t tdc_sl_qp_workspace_t
#define sl_qp_solution_t tdc_sl_qp_solution_t
#define sl_qp_info_t tdc_sl_qp_info_t
#define sl_deepc_available tdc_sl_deepc_available
#define sl_deepc_settings_default tdc_sl_deepc_settings_default
#define sl_deepc_init tdc_sl_deepc_init
#define sl_deepc_update_settings tdc_sl_deepc_update_settings
#define sl_deepc_reset tdc_sl_deepc_reset
#define sl_deepc_push tdc_sl_deepc_push
#define sl_deepc_ready tdc_sl_deepc_ready
#define sl_deepc_step tdc_sl_deepc_step
#define sl_deepc_model_hash tdc_sl_deepc_model_hash
#define sl_deepc_settings_t tdc_sl_deepc_settings_t
#define sl_deepc_workspace_t tdc_sl_deepc_workspace_t
#define sl_deepc_info_t tdc_sl_deepc_info_t
// Relative to the including file (qp.h, in src/predict/): firmware/tests/models/.
#define SL_MODEL_HEADER "../../tests/models/test_deepc_small.h"
#include "../src/predict/qp.c"
#include "../src/predict/deepc.c"

#undef sl_deepc_available
extern "C" bool sl_deepc_available(void); // sl_core's copy, built without a model

namespace {

// the model-independent oracle (deepc_test_oracle.h): mat, vec, DoubleQp, box_rate_qp,
// enumerate_qp, and Eigen's MatrixXd, VectorXd
using namespace sl_oracle;

const int kNu = static_cast<int>(SL_MODEL_NU);
const int kNy = static_cast<int>(SL_MODEL_NY);
const int kTini = static_cast<int>(SL_MODEL_T_INI);
const int kN = static_cast<int>(SL_MODEL_HORIZON);
const int kNz = static_cast<int>(SL_MODEL_NZ_INI);
const int kQn = static_cast<int>(SL_QP_N);
const int kQm = static_cast<int>(SL_QP_M);
const float kNaNf = std::numeric_limits<float>::quiet_NaN();

// The LTI the header was made from (its comment): x+ = A x + B u, y = C x.
const double kA[2][2] = {{0.9, 0.2}, {-0.2, 0.8}};
const double kB[2] = {0.0, 0.5};
const double kC[2][2] = {{1.0, 0.0}, {0.5, 1.0}};

struct Model {
    MatrixXd H = mat(sl_model_H, kQn, kQn);
    MatrixXd Fi = mat(sl_model_F_ini, kQn, kNz);
    MatrixXd Fr = mat(sl_model_F_ref, kQn, kN * kNy);
    MatrixXd Ac = mat(sl_model_A_con, kQm, kQn);
    double umin = static_cast<double>(sl_model_u_min[0]);
    double umax = static_cast<double>(sl_model_u_max[0]);
    double du = static_cast<double>(sl_model_du_max[0]);
};

// One draw: the past windows, the reference and u_prev, in float (what the firmware gets).
struct Draw {
    std::vector<float> u_ini;  // T_INI*NU, oldest first
    std::vector<float> y_ini;  // T_INI*NY
    std::vector<float> y_ref;  // N*NY
    std::vector<float> u_prev; // NU
};

VectorXd z_ini_of(const Draw &d)
{
    VectorXd z(kNz);
    for (int i = 0; i < kTini * kNu; ++i) z(i) = static_cast<double>(d.u_ini[i]);
    for (int i = 0; i < kTini * kNy; ++i) z(kTini * kNu + i) = static_cast<double>(d.y_ini[i]);
    return z;
}

// Double QP of one step (deepc_test_oracle.h): q = F_ini z_ini + F_ref y_ref, the box [u_min,
// u_max] and the rate rows |A_con U - (u_prev, 0, ...)| <= du_max.
DoubleQp double_qp(const Model &md, const Draw &d)
{
    return box_rate_qp(md.H, md.Fi * z_ini_of(d) + md.Fr * vec(d.y_ref), md.Ac, VectorXd::Constant(kNu, md.umin),
                       VectorXd::Constant(kNu, md.umax), VectorXd::Constant(kNu, md.du), vec(d.u_prev));
}

struct Fw {
    std::unique_ptr<sl_deepc_workspace_t> ws{new sl_deepc_workspace_t()};
    sl_deepc_settings_t s{};
    explicit Fw(bool init = true)
    {
        std::memset(ws.get(), 0, sizeof(*ws));
        sl_deepc_settings_default(&s);
        if (init) {
            EXPECT_EQ(sl_deepc_init(ws.get(), &s), SL_OK);
        }
    }
    void load(const Draw &d)
    {
        sl_deepc_reset(ws.get());
        for (int k = 0; k < kTini; ++k) {
            ASSERT_EQ(sl_deepc_push(ws.get(), &d.u_ini[static_cast<size_t>(k * kNu)],
                                    &d.y_ini[static_cast<size_t>(k * kNy)]),
                      SL_OK);
        }
    }
};

Draw random_draw(std::mt19937 &rng, int k)
{
    std::uniform_real_distribution<float> U(-1.0f, 1.0f);
    // every third draw asks for large outputs (box active), others for moderate ones; u_prev
    // anywhere in the box (rate rows active when the optimum is far from it), or next to a bound
    const float yscale = (k % 3 == 0) ? 4.0f : 1.2f;
    Draw d;
    for (int i = 0; i < kTini * kNu; ++i) d.u_ini.push_back(U(rng));
    for (int i = 0; i < kTini * kNy; ++i) d.y_ini.push_back(1.5f * U(rng));
    for (int i = 0; i < kN * kNy; ++i) d.y_ref.push_back(yscale * U(rng));
    for (int i = 0; i < kNu; ++i) {
        // with a large reference, start next to a box bound half the time (box rows active)
        const float v = U(rng);
        d.u_prev.push_back((k % 3 == 0) ? (v < 0.0f ? -0.95f : 0.95f) : v);
    }
    return d;
}

uint32_t fake_cycles = 0;
uint32_t fake_cycle_fn() { return fake_cycles += 100u; }

} // namespace

TEST(DeepcFw, HeaderIsConsistent)
{
    EXPECT_TRUE(tdc_sl_deepc_available());
    EXPECT_EQ(sl_deepc_model_hash(), static_cast<uint32_t>(SL_MODEL_HASH));
    EXPECT_EQ(SL_QP_ABI_TAG, (4u << 16) | 4u);
    const Model md;
    // H symmetric positive definite; A_con = the rate rows
    EXPECT_LT((md.H - md.H.transpose()).cwiseAbs().maxCoeff(), 1e-6);
    EXPECT_GT(Eigen::SelfAdjointEigenSolver<MatrixXd>(md.H).eigenvalues().minCoeff(), 0.1);
    MatrixXd D = MatrixXd::Identity(kQn, kQn);
    for (int i = 1; i < kQn; ++i) D(i, i - 1) = -1.0;
    EXPECT_EQ(md.Ac, D);
}

TEST(DeepcFw, CoreBuildHasNoModel)
{
    // sl_core's deepc.c was compiled without SL_MODEL_HEADER; the test's copy with it.
    EXPECT_FALSE(sl_deepc_available());
}

TEST(DeepcFw, InitChecks)
{
    Fw fw(false);
    EXPECT_EQ(sl_deepc_init(nullptr, &fw.s), SL_ERR_NULL);
    EXPECT_EQ(sl_deepc_init(fw.ws.get(), nullptr), SL_ERR_NULL);
    sl_deepc_settings_t bad = fw.s;
    bad.qp.alpha = 2.5f;
    EXPECT_EQ(sl_deepc_init(fw.ws.get(), &bad), SL_ERR_RANGE);
    const float u = 0.0f;
    const float y[2] = {0.0f, 0.0f};
    EXPECT_EQ(sl_deepc_push(fw.ws.get(), &u, y), SL_ERR_STATE);
    EXPECT_FALSE(sl_deepc_ready(fw.ws.get()));
    EXPECT_EQ(sl_deepc_init(fw.ws.get(), &fw.s), SL_OK);
    // rho is in the factor: update_settings refuses to change it
    bad = fw.s;
    bad.qp.rho = 1.0f;
    EXPECT_EQ(sl_deepc_update_settings(fw.ws.get(), &bad), SL_ERR_RANGE);
}

// (a) q = F_ini z_ini + F_ref y_ref, from the pushed samples, against double.
TEST(DeepcFw, LinearTermMatchesDouble)
{
    const Model md;
    std::mt19937 rng(11);
    Fw fw;
    for (int k = 0; k < 20; ++k) {
        const Draw d = random_draw(rng, k);
        fw.load(d);
        float u_out = 0.0f;
        sl_deepc_info_t info;
        ASSERT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_out, &info), SL_OK);
        const VectorXd q = md.Fi * z_ini_of(d) + md.Fr * vec(d.y_ref);
        const double scale = md.Fi.cwiseAbs().maxCoeff() * kNz + md.Fr.cwiseAbs().maxCoeff() * kN * kNy * 4.0;
        for (int i = 0; i < kQn; ++i) {
            EXPECT_NEAR(static_cast<double>(fw.ws->q[i]), q(i), 1e-6 * scale) << "draw " << k << " row " << i;
        }
        // the one function, called directly on the same data
        float qf[SL_QP_N];
        const VectorXd z = z_ini_of(d);
        float zf[SL_MODEL_NZ_INI];
        for (int i = 0; i < kNz; ++i) zf[i] = static_cast<float>(z(i));
        deepc_linear_cost(zf, d.y_ref.data(), qf);
        for (int i = 0; i < kQn; ++i) EXPECT_EQ(qf[i], fw.ws->q[i]);
        // bounds: box tiled, first rate row shifted by u_prev
        for (int i = 0; i < kQn; ++i) {
            EXPECT_EQ(fw.ws->lb[i], sl_model_u_min[0]);
            EXPECT_EQ(fw.ws->ub[i], sl_model_u_max[0]);
        }
        EXPECT_FLOAT_EQ(fw.ws->l[0], d.u_prev[0] - sl_model_du_max[0]);
        EXPECT_FLOAT_EQ(fw.ws->u[0], d.u_prev[0] + sl_model_du_max[0]);
        for (int i = 1; i < kQm; ++i) {
            EXPECT_EQ(fw.ws->l[i], -sl_model_du_max[0]);
            EXPECT_EQ(fw.ws->u[i], sl_model_du_max[0]);
        }
    }
}

// (b) the firmware's u(t) against the exact double solution of the same QP.
TEST(DeepcFw, ParityWithDoubleQp)
{
    const Model md;
    std::mt19937 rng(2024);
    Fw fw;
    const int draws = 120;
    const double range = md.umax - md.umin;
    double max_err = 0.0;
    double sum_err = 0.0;
    std::vector<double> errs;
    int with_box = 0;
    int with_rate = 0;
    int with_box_u0 = 0;
    int with_rate_u0 = 0;
    uint32_t max_iter = 0;
    uint64_t sum_iter = 0;
    int unsolved = 0;
    for (int k = 0; k < draws; ++k) {
        const Draw d = random_draw(rng, k);
        const DoubleQp p = double_qp(md, d);
        VectorXd x;
        int nb = 0;
        int nr = 0;
        ASSERT_TRUE(enumerate_qp(p, x, &nb, &nr)) << "draw " << k;
        with_box += nb > 0;
        with_rate += nr > 0;
        with_box_u0 += (std::fabs(x(0) - md.umax) < 1e-9 || std::fabs(x(0) - md.umin) < 1e-9);
        with_rate_u0 += std::fabs(std::fabs(x(0) - static_cast<double>(d.u_prev[0])) - md.du) < 1e-9;

        fw.load(d);
        float u_out = 0.0f;
        sl_deepc_info_t info;
        ASSERT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_out, &info), SL_OK);
        max_iter = std::max(max_iter, info.qp.iter);
        sum_iter += info.qp.iter;
        if (info.qp.status != SL_QP_SOLVED) {
            // ADMM in float32 can stall on a degenerate active set (seen: prim_res ~3.6e-4
            // against eps_prim ~2e-4): then the step holds the previous input, as specified;
            // the iterate itself is still compared below.
            EXPECT_EQ(info.qp.status, SL_QP_MAX_ITER_REACHED) << "draw " << k;
            EXPECT_TRUE(info.held);
            EXPECT_EQ(info.qp.iter, fw.s.qp.max_iter);
            ++unsolved;
            u_out = fw.ws->sol.z[0];
        } else {
            EXPECT_FALSE(info.held);
        }
        const double err = std::fabs(static_cast<double>(u_out) - x(0)) / range;
        EXPECT_LE(err, 1e-3) << "draw " << k << ": fw " << u_out << " vs " << x(0);
        max_err = std::max(max_err, err);
        sum_err += err;
        errs.push_back(err);
        // the whole horizon too (the warm start shifts it)
        for (int i = 0; i < kQn; ++i) {
            EXPECT_LE(std::fabs(static_cast<double>(fw.ws->sol.z[i]) - x(i)) / range, 1e-2) << "draw " << k; // u(t+N-1) has curvature R only
        }
    }
    std::sort(errs.begin(), errs.end());
    std::printf("[ deepc parity ] %d draws: |u_fw - u_double| / (u_max - u_min): max %.3g, mean %.3g, "
                "median %.3g; draws with active box %d (at u(t) %d), active rate %d (at u(t) %d); "
                "ADMM iterations max %u, mean %.1f; not solved (held) %d\n",
                draws, max_err, sum_err / draws, errs[errs.size() / 2], with_box, with_box_u0, with_rate,
                with_rate_u0, max_iter, static_cast<double>(sum_iter) / draws, unsolved);
    EXPECT_LE(unsolved, draws / 20);
    EXPECT_GE(with_box, 10);
    EXPECT_GE(with_rate, 10);
    EXPECT_GE(with_box_u0, 3);
    EXPECT_GE(with_rate_u0, 3);
}

// (c) ring order (oldest first after wrap-around) and readiness.
TEST(DeepcFw, RingOrderAndReadiness)
{
    Fw fw;
    const float y_ref[SL_MODEL_HORIZON * SL_MODEL_NY] = {0};
    const float u_prev = 0.7f;
    float u_out = -5.0f;
    sl_deepc_info_t info;
    EXPECT_FALSE(sl_deepc_ready(fw.ws.get()));
    EXPECT_FALSE(sl_deepc_ready(nullptr));
    for (int k = 0; k < 7; ++k) {
        if (k < kTini) {
            EXPECT_FALSE(sl_deepc_ready(fw.ws.get())) << k;
            // not ready: refused, u_out = u_prev clamped (no safe input yet)
            EXPECT_EQ(sl_deepc_step(fw.ws.get(), y_ref, &u_prev, &u_out, &info), SL_ERR_STATE);
            EXPECT_EQ(u_out, u_prev);
            EXPECT_TRUE(info.held);
            EXPECT_EQ(info.qp.status, SL_QP_UNSOLVED);
        }
        const float u = 0.1f * static_cast<float>(k + 1);
        const float y[2] = {10.0f + static_cast<float>(k), 20.0f + static_cast<float>(k)};
        EXPECT_EQ(sl_deepc_push(fw.ws.get(), &u, y), SL_OK);
        const int n_in = k + 1;
        EXPECT_EQ(sl_deepc_ready(fw.ws.get()), n_in >= kTini) << k;
        if (n_in >= kTini) {
            deepc_gather_ini(fw.ws.get());
            for (int i = 0; i < kTini; ++i) {
                const int s = n_in - kTini + i; // sample index, oldest first
                EXPECT_EQ(fw.ws->z_ini[i], 0.1f * static_cast<float>(s + 1)) << k << " " << i;
                EXPECT_EQ(fw.ws->z_ini[kTini + 2 * i], 10.0f + static_cast<float>(s));
                EXPECT_EQ(fw.ws->z_ini[kTini + 2 * i + 1], 20.0f + static_cast<float>(s));
            }
        }
    }
    sl_deepc_reset(fw.ws.get());
    EXPECT_FALSE(sl_deepc_ready(fw.ws.get()));
    EXPECT_EQ(sl_deepc_push(nullptr, &u_prev, y_ref), SL_ERR_NULL);
    EXPECT_EQ(sl_deepc_push(fw.ws.get(), nullptr, y_ref), SL_ERR_NULL);
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), nullptr, &u_prev, &u_out, &info), SL_ERR_NULL);
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), y_ref, &u_prev, nullptr, &info), SL_ERR_NULL);
}

// (d) NaN in y_ref / u_prev / the history: refused, the previous safe output kept.
TEST(DeepcFw, NonFiniteInputsHoldTheSafeOutput)
{
    std::mt19937 rng(5);
    Fw fw;
    const Draw d = random_draw(rng, 1);
    fw.load(d);
    float u_safe = 0.0f;
    sl_deepc_info_t info;
    ASSERT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_safe, &info), SL_OK);
    ASSERT_EQ(info.qp.status, SL_QP_SOLVED);

    std::vector<float> bad_ref = d.y_ref;
    bad_ref[5] = kNaNf;
    float u_out = 99.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), bad_ref.data(), d.u_prev.data(), &u_out, &info), SL_ERR_NONFINITE);
    EXPECT_EQ(u_out, u_safe);
    EXPECT_TRUE(info.held);
    bad_ref[5] = std::numeric_limits<float>::infinity();
    u_out = 99.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), bad_ref.data(), d.u_prev.data(), &u_out, &info), SL_ERR_NONFINITE);
    EXPECT_EQ(u_out, u_safe);
    u_out = 99.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), &kNaNf, &u_out, &info), SL_ERR_NONFINITE);
    EXPECT_EQ(u_out, u_safe);

    // a NaN measurement: stored (windows stay aligned), refused until it has left the window
    const float u = 0.1f;
    const float ynan[2] = {0.2f, kNaNf};
    const float yok[2] = {0.2f, 0.3f};
    EXPECT_EQ(sl_deepc_push(fw.ws.get(), &u, ynan), SL_ERR_NONFINITE);
    EXPECT_TRUE(sl_deepc_ready(fw.ws.get()));
    for (int k = 0; k < kTini; ++k) {
        u_out = 99.0f;
        EXPECT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_out, &info), SL_ERR_NONFINITE)
            << k;
        EXPECT_EQ(u_out, u_safe);
        EXPECT_TRUE(info.held);
        EXPECT_EQ(sl_deepc_push(fw.ws.get(), &u, yok), SL_OK);
    }
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_SOLVED);
    EXPECT_FALSE(info.held);
}

// (e) an iteration cap of 1 (and a spent deadline): status reported, the previous input held.
TEST(DeepcFw, SolverFailureHoldsThePreviousInput)
{
    std::mt19937 rng(9);
    Fw fw;
    const Draw d1 = random_draw(rng, 1);
    Draw d2 = random_draw(rng, 0); // a different, large reference
    fw.load(d2);
    float u1 = 0.0f;
    sl_deepc_info_t info;
    ASSERT_EQ(sl_deepc_step(fw.ws.get(), d1.y_ref.data(), d1.u_prev.data(), &u1, &info), SL_OK);
    ASSERT_EQ(info.qp.status, SL_QP_SOLVED);

    // max_iter caps ADMM only: this box- and rate-limited step is solved on the exact path
    // (iter 0), so an ADMM cap of 1 is no failure; its input becomes the safe one
    sl_deepc_settings_t s = fw.s;
    s.qp.max_iter = 1u;
    ASSERT_EQ(sl_deepc_update_settings(fw.ws.get(), &s), SL_OK);
    float u_out = 99.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), d2.y_ref.data(), d2.u_prev.data(), &u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_SOLVED);
    EXPECT_EQ(info.qp.iter, 0u);
    EXPECT_GE(info.qp.as_iter, 1u);
    EXPECT_FALSE(info.held);
    u1 = u_out;

    // infeasible (u_prev 5 lies beyond the box [-1, 1] by more than du_max 0.3: the first rate
    // row contradicts the box): PRIMAL_INFEASIBLE, the previous input held
    const float far_prev = 5.0f;
    u_out = 99.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), d2.y_ref.data(), &far_prev, &u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_PRIMAL_INFEASIBLE);
    EXPECT_TRUE(info.held);
    EXPECT_EQ(u_out, u1);

    // a deadline already spent (fake cycle counter): DEADLINE_REACHED, held
    s = fw.s;
    s.qp.cycle_fn = fake_cycle_fn;
    s.qp.max_cycles = 150u;
    ASSERT_EQ(sl_deepc_update_settings(fw.ws.get(), &s), SL_OK);
    u_out = 99.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), d2.y_ref.data(), d2.u_prev.data(), &u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_DEADLINE_REACHED);
    EXPECT_TRUE(info.held);
    EXPECT_EQ(u_out, u1);
    EXPECT_GT(info.qp.cycles, 0u);

    // back to normal: solved again, the input moves on
    ASSERT_EQ(sl_deepc_update_settings(fw.ws.get(), &fw.s), SL_OK);
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), d2.y_ref.data(), d2.u_prev.data(), &u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_SOLVED);
    EXPECT_FALSE(info.held);
}

// (f) closed loop on the LTI the header was made from: a constant feasible reference
// y_r = C (I - A)^-1 B u_ss, u_ss = 0.4, is tracked (the R weight leaves a small offset: the host
// DeePC (OSQP, double) settles at y = (0.66578, 0.66580), u = 0.39947 after 40 steps).
TEST(DeepcFw, ClosedLoopTracksConstantReference)
{
    Eigen::Matrix2d A;
    A << kA[0][0], kA[0][1], kA[1][0], kA[1][1];
    Eigen::Vector2d B(kB[0], kB[1]);
    Eigen::Matrix2d C;
    C << kC[0][0], kC[0][1], kC[1][0], kC[1][1];
    const double u_ss = 0.4;
    const Eigen::Vector2d r = C * (Eigen::Matrix2d::Identity() - A).lu().solve(B * u_ss);
    std::vector<float> y_ref;
    for (int i = 0; i < kN; ++i) {
        y_ref.push_back(static_cast<float>(r(0)));
        y_ref.push_back(static_cast<float>(r(1)));
    }
    Fw fw;
    Eigen::Vector2d x = Eigen::Vector2d::Zero();
    for (int k = 0; k < kTini; ++k) { // at rest
        const Eigen::Vector2d y = C * x;
        const float u = 0.0f;
        const float yf[2] = {static_cast<float>(y(0)), static_cast<float>(y(1))};
        ASSERT_EQ(sl_deepc_push(fw.ws.get(), &u, yf), SL_OK);
        x = A * x;
    }
    float u_prev = 0.0f;
    uint32_t max_iter = 0;
    Eigen::Vector2d y;
    float u = 0.0f;
    for (int k = 0; k < 40; ++k) {
        sl_deepc_info_t info;
        ASSERT_EQ(sl_deepc_step(fw.ws.get(), y_ref.data(), &u_prev, &u, &info), SL_OK);
        ASSERT_EQ(info.qp.status, SL_QP_SOLVED) << k;
        max_iter = std::max(max_iter, info.qp.iter);
        EXPECT_LE(u, sl_model_u_max[0]);
        EXPECT_GE(u, sl_model_u_min[0]);
        EXPECT_LE(std::fabs(u - u_prev), sl_model_du_max[0] + 1e-4f) << k;
        if (k == 0) EXPECT_NEAR(u, 0.3f, 1e-4f); // rate-limited first move, as on the host
        y = C * x;
        const float yf[2] = {static_cast<float>(y(0)), static_cast<float>(y(1))};
        ASSERT_EQ(sl_deepc_push(fw.ws.get(), &u, yf), SL_OK);
        x = A * x + B * static_cast<double>(u);
        u_prev = u;
    }
    std::printf("[ deepc closed loop ] after 40 steps y = (%.5f, %.5f), r = (%.5f, %.5f), u = %.5f, "
                "max iterations %u\n",
                y(0), y(1), r(0), r(1), static_cast<double>(u), max_iter);
    EXPECT_LT((y - r).cwiseAbs().maxCoeff(), 5e-3);
    EXPECT_NEAR(y(0), 0.66578, 2e-3);
    EXPECT_NEAR(y(1), 0.66580, 2e-3);
    EXPECT_NEAR(static_cast<double>(u), 0.39947, 2e-3);
}

// RAM of the workspace for this header (the report's number; the paper-size figure is in it).
TEST(DeepcFw, WorkspaceSize)
{
    std::printf("[ deepc ram ] sizeof(sl_deepc_workspace_t) = %zu (qp workspace %zu, qp solution %zu) "
                "for N %d M %d T_ini %d\n",
                sizeof(sl_deepc_workspace_t), sizeof(sl_qp_workspace_t), sizeof(sl_qp_solution_t), kQn, kQm,
                kTini);
    EXPECT_LT(sizeof(sl_deepc_workspace_t), 2048u);
}
