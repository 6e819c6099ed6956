// Offset-free (incremental) DeePC in the firmware (firmware/src/predict/deepc.c with a header that
// defines SL_MODEL_DEEPC_INCREMENTAL 1) on a small generated model header
// (tests/models/test_deepc_inc_small.h: NU 1, NY 2, T_INI 3, HORIZON 4, |du| <= 0.3 so SL_QP_M 4;
// written by tests/models/gen_test_deepc_inc_small.py with host.codegen.deepc_artifact.train_deepc(
// ..., incremental=True) from noise-free data of the LTI below with an output offset y0), against
// double-precision Eigen references: the header's consistency, readiness after T_INI + 1 samples,
// the ring's increments and the reference deviation, the linear term
// q = F_ini z_d + F_ref (y_ref - y(t-1) tiled) + F_prev u_prev, the QP's solution (unconstrained
// -H^-1 q, and exact active-set enumeration with box and rate rows), a closed loop on the LTI with
// an output offset and with an input offset (offset-free tracking), and the non-finite window.
//
// How the model gets in: as in test_deepc_fw.cpp (read its top comment). This translation unit
// compiles its own copies of qp.c and deepc.c with SL_MODEL_HEADER naming the incremental test
// header, and renames every external name of qp.c and deepc.c, functions and struct types, with a
// tdi_ prefix (test_deepc_fw.cpp uses tdc_ for its copies of the same sources on the absolute
// header, sl_core has the unprefixed ones built without a model), so the three never meet: no
// duplicate C symbols, and no ODR clash of two different sl_deepc_workspace_t (this header's
// windows are T_INI + 1 deep and the workspace has y_dev). deepc.c's static helpers
// (deepc_gather_ini, deepc_ref_dev, deepc_linear_cost, deepc_prev_cost) are visible here because
// the .c file is included. The model-independent double oracle (DoubleQp with its box and rate
// rows, the exact active-set enumeration, float-to-double helpers) is shared with
// test_deepc_fw.cpp in deepc_test_oracle.h.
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
#define sl_qp_settings_default tdi_sl_qp_settings_default
#define sl_qp_setup_abi tdi_sl_qp_setup_abi
#define sl_qp_update_settings tdi_sl_qp_update_settings
#define sl_qp_warm_start tdi_sl_qp_warm_start
#define sl_qp_warm_start_shifted tdi_sl_qp_warm_start_shifted
#define sl_qp_rate_bounds tdi_sl_qp_rate_bounds
#define sl_qp_reset_iterate tdi_sl_qp_reset_iterate
#define sl_qp_solve tdi_sl_qp_solve
#define sl_qp_status_str tdi_sl_qp_status_str
#define sl_qp_settings_t tdi_sl_qp_settings_t
#define sl_qp_workspace_t tdi_sl_qp_workspace_t
#define sl_qp_solution_t tdi_sl_qp_solution_t
#define sl_qp_info_t tdi_sl_qp_info_t
#define sl_deepc_available tdi_sl_deepc_available
#define sl_deepc_settings_default tdi_sl_deepc_settings_default
#define sl_deepc_init tdi_sl_deepc_init
#define sl_deepc_update_settings tdi_sl_deepc_update_settings
#define sl_deepc_reset tdi_sl_deepc_reset
#define sl_deepc_push tdi_sl_deepc_push
#define sl_deepc_ready tdi_sl_deepc_ready
#define sl_deepc_step tdi_sl_deepc_step
#define sl_deepc_model_hash tdi_sl_deepc_model_hash
#define sl_deepc_settings_t tdi_sl_deepc_settings_t
#define sl_deepc_workspace_t tdi_sl_deepc_workspace_t
#define sl_deepc_info_t tdi_sl_deepc_info_t
// Relative to the including file (qp.h, in src/predict/): firmware/tests/models/.
#define SL_MODEL_HEADER "../../tests/models/test_deepc_inc_small.h"
#include "../src/predict/qp.c"
#include "../src/predict/deepc.c"

#undef sl_deepc_available
extern "C" bool sl_deepc_available(void); // sl_core's copy, built without a model

#if !SL_DEEPC_INCREMENTAL
#error "test_deepc_inc_small.h must be an offset-free DeePC header (SL_MODEL_DEEPC_INCREMENTAL 1)"
#endif

namespace {

// the model-independent oracle (deepc_test_oracle.h): mat, vec, DoubleQp, box_rate_qp,
// enumerate_qp, and Eigen's MatrixXd, VectorXd
using namespace sl_oracle;

const int kNu = static_cast<int>(SL_MODEL_NU);
const int kNy = static_cast<int>(SL_MODEL_NY);
const int kTini = static_cast<int>(SL_MODEL_T_INI);
const int kWin = static_cast<int>(SL_DEEPC_WINDOW);
const int kN = static_cast<int>(SL_MODEL_HORIZON);
const int kNz = static_cast<int>(SL_MODEL_NZ_INI);
const int kQn = static_cast<int>(SL_QP_N);
const int kQm = static_cast<int>(SL_QP_M);
const float kNaNf = std::numeric_limits<float>::quiet_NaN();

// The plant the header's data came from (gen_test_deepc_inc_small.py):
// x+ = A x + B u, y = C x + y0.
const double kA[2][2] = {{0.9, 0.2}, {-0.2, 0.8}};
const double kB[2] = {0.0, 0.5};
const double kC[2][2] = {{1.0, 0.0}, {0.5, 1.0}};
const double kY0[2] = {0.3, -0.2};

struct Model {
    MatrixXd H = mat(sl_model_H, kQn, kQn);
    MatrixXd Fi = mat(sl_model_F_ini, kQn, kNz);
    MatrixXd Fr = mat(sl_model_F_ref, kQn, kN * kNy);
    MatrixXd Fp = mat(sl_model_F_prev, kQn, kNu);
    MatrixXd Ac = mat(sl_model_A_con, kQm, kQn);
    double umin = static_cast<double>(sl_model_u_min[0]);
    double umax = static_cast<double>(sl_model_u_max[0]);
    double du = static_cast<double>(sl_model_du_max[0]);
};

// One draw: the past windows (WINDOW samples), the reference and u_prev, in float (what the
// firmware gets).
struct Draw {
    std::vector<float> u_win;  // WINDOW*NU, oldest first
    std::vector<float> y_win;  // WINDOW*NY
    std::vector<float> y_ref;  // N*NY
    std::vector<float> u_prev; // NU
};

// z_d = [du_ini; dy_ini] in double from the float samples (du(k) = u(k) - u(k-1), oldest first)
VectorXd z_d_of(const Draw &d)
{
    VectorXd z(kNz);
    for (int k = 0; k < kTini; ++k) {
        for (int j = 0; j < kNu; ++j)
            z(k * kNu + j) = static_cast<double>(d.u_win[static_cast<size_t>((k + 1) * kNu + j)]) -
                             static_cast<double>(d.u_win[static_cast<size_t>(k * kNu + j)]);
        for (int j = 0; j < kNy; ++j)
            z(kTini * kNu + k * kNy + j) = static_cast<double>(d.y_win[static_cast<size_t>((k + 1) * kNy + j)]) -
                                           static_cast<double>(d.y_win[static_cast<size_t>(k * kNy + j)]);
    }
    return z;
}

// y_ref - y(t-1) tiled, in double
VectorXd dev_of(const Draw &d)
{
    VectorXd r(kN * kNy);
    for (int i = 0; i < kN * kNy; ++i)
        r(i) = static_cast<double>(d.y_ref[static_cast<size_t>(i)]) -
               static_cast<double>(d.y_win[static_cast<size_t>((kWin - 1) * kNy + i % kNy)]);
    return r;
}

VectorXd q_of(const Model &md, const Draw &d)
{
    return md.Fi * z_d_of(d) + md.Fr * dev_of(d) + md.Fp * vec(d.u_prev);
}

// Double QP of one step (deepc_test_oracle.h): q = q_of(md, d), the box [u_min, u_max] and the
// rate rows |A_con U - (u_prev, 0, ...)| <= du_max.
DoubleQp double_qp(const Model &md, const Draw &d)
{
    return box_rate_qp(md.H, q_of(md, d), md.Ac, VectorXd::Constant(kNu, md.umin), VectorXd::Constant(kNu, md.umax),
                       VectorXd::Constant(kNu, md.du), vec(d.u_prev));
}

struct Fw {
    std::unique_ptr<sl_deepc_workspace_t> ws{new sl_deepc_workspace_t()};
    sl_deepc_settings_t s{};
    Fw()
    {
        std::memset(ws.get(), 0, sizeof(*ws));
        sl_deepc_settings_default(&s);
        EXPECT_EQ(sl_deepc_init(ws.get(), &s), SL_OK);
    }
    void load(const Draw &d)
    {
        sl_deepc_reset(ws.get());
        for (int k = 0; k < kWin; ++k) {
            ASSERT_EQ(sl_deepc_push(ws.get(), &d.u_win[static_cast<size_t>(k * kNu)],
                                    &d.y_win[static_cast<size_t>(k * kNy)]),
                      SL_OK);
        }
    }
};

// Draw kinds (k % 4): 0 large reference deviation with u_prev next to a box bound (box rows
// active), 1 and 2 moderate (rate rows active), 3 a window near rest and a small deviation (no
// bound active: the unconstrained optimum -H^-1 q). With `same_prev` u_prev is the window's newest
// input (as in the loop: u_prev = u(t-1)); otherwise drawn on its own (F_prev's term alone).
Draw random_draw(std::mt19937 &rng, int k, bool same_prev)
{
    std::uniform_real_distribution<float> U(-1.0f, 1.0f);
    Draw d;
    const int kind = k % 4;
    if (kind == 3) {
        const float uc = 0.5f * U(rng);
        const float yc0 = U(rng);
        const float yc1 = U(rng);
        for (int i = 0; i < kWin * kNu; ++i) d.u_win.push_back(uc + 0.01f * U(rng));
        for (int i = 0; i < kWin; ++i) {
            d.y_win.push_back(yc0 + 0.01f * U(rng));
            d.y_win.push_back(yc1 + 0.01f * U(rng));
        }
        const float r0 = d.y_win[static_cast<size_t>((kWin - 1) * kNy)] + 0.02f * U(rng);
        const float r1 = d.y_win[static_cast<size_t>((kWin - 1) * kNy + 1)] + 0.02f * U(rng);
        for (int i = 0; i < kN; ++i) {
            d.y_ref.push_back(r0);
            d.y_ref.push_back(r1);
        }
        d.u_prev.push_back(same_prev ? d.u_win.back() : uc + 0.01f * U(rng));
        return d;
    }
    const float yscale = (kind == 0) ? 4.0f : 1.2f;
    for (int i = 0; i < kWin * kNu; ++i) d.u_win.push_back(U(rng));
    for (int i = 0; i < kWin * kNy; ++i) d.y_win.push_back(1.5f * U(rng));
    for (int i = 0; i < kN * kNy; ++i) d.y_ref.push_back(yscale * U(rng));
    const float v = U(rng);
    d.u_prev.push_back((kind == 0) ? (v < 0.0f ? -0.95f : 0.95f) : v);
    if (same_prev) d.u_win.back() = d.u_prev[0];
    return d;
}

// The plant in double: x+ = A x + B (u + d_in), y = C x + y0.
struct Plant {
    Eigen::Matrix2d A;
    Eigen::Vector2d B;
    Eigen::Matrix2d C;
    Eigen::Vector2d y0;
    Eigen::Vector2d x = Eigen::Vector2d::Zero();
    double d_in = 0.0;
    Plant()
    {
        A << kA[0][0], kA[0][1], kA[1][0], kA[1][1];
        B << kB[0], kB[1];
        C << kC[0][0], kC[0][1], kC[1][0], kC[1][1];
        y0 << kY0[0], kY0[1];
    }
    Eigen::Vector2d y() const { return C * x + y0; }
    void step(double u) { x = A * x + B * (u + d_in); }
    // the output at rest under a constant u (with the plant's offsets)
    Eigen::Vector2d y_ss(double u) const
    {
        return C * (Eigen::Matrix2d::Identity() - A).lu().solve(B * (u + d_in)) + y0;
    }
};

struct LoopResult {
    Eigen::Vector2d y;
    Eigen::Vector2d r;
    double u = 0.0;
    double max_err_last10 = 0.0;
    uint32_t max_iter = 0;
};

// Closed loop: WINDOW samples at rest (u = 0), then `steps` steps towards the constant reference r
// = the offset plant's output at rest under u_ss = 0.4 with no input offset (feasible: on the
// plant's static line).
LoopResult closed_loop(double d_in, int steps)
{
    Plant pl;
    pl.d_in = d_in;
    Plant nominal; // same plant without the input offset: where the reference comes from
    LoopResult res;
    res.r = nominal.y_ss(0.4);
    std::vector<float> y_ref;
    for (int i = 0; i < kN; ++i) {
        y_ref.push_back(static_cast<float>(res.r(0)));
        y_ref.push_back(static_cast<float>(res.r(1)));
    }
    Fw fw;
    for (int k = 0; k < kWin; ++k) {
        const Eigen::Vector2d y = pl.y();
        const float u0 = 0.0f;
        const float yf[2] = {static_cast<float>(y(0)), static_cast<float>(y(1))};
        EXPECT_EQ(sl_deepc_push(fw.ws.get(), &u0, yf), SL_OK);
        pl.step(0.0);
    }
    float u_prev = 0.0f;
    float u = 0.0f;
    for (int k = 0; k < steps; ++k) {
        sl_deepc_info_t info;
        EXPECT_EQ(sl_deepc_step(fw.ws.get(), y_ref.data(), &u_prev, &u, &info), SL_OK) << k;
        EXPECT_EQ(info.qp.status, SL_QP_SOLVED) << k;
        res.max_iter = std::max(res.max_iter, info.qp.iter);
        EXPECT_LE(u, sl_model_u_max[0]);
        EXPECT_GE(u, sl_model_u_min[0]);
        EXPECT_LE(std::fabs(u - u_prev), sl_model_du_max[0] + 1e-4f) << k;
        if (k == 0) {
            EXPECT_NEAR(u, 0.3f, 1e-4f) << "rate-limited first move";
        }
        res.y = pl.y();
        if (k >= steps - 10) res.max_err_last10 = std::max(res.max_err_last10, (res.y - res.r).cwiseAbs().maxCoeff());
        const float yf[2] = {static_cast<float>(res.y(0)), static_cast<float>(res.y(1))};
        EXPECT_EQ(sl_deepc_push(fw.ws.get(), &u, yf), SL_OK);
        pl.step(static_cast<double>(u));
        u_prev = u;
    }
    res.u = static_cast<double>(u);
    return res;
}

} // namespace

// (a) the header: incremental, hash, window, and F_prev consistent with H (a rest at any
// operating point is a rest: with z_d = 0 and y_ref = y(t-1), U = u_prev tiled is the optimum,
// i.e. H 1 + F_prev = 0 for NU 1).
TEST(DeepcIncFw, HeaderIsConsistent)
{
    EXPECT_TRUE(tdi_sl_deepc_available());
    EXPECT_FALSE(sl_deepc_available()); // sl_core's, built without a model
    EXPECT_EQ(SL_DEEPC_INCREMENTAL, 1);
    EXPECT_EQ(SL_MODEL_DEEPC_INCREMENTAL, 1u);
    EXPECT_EQ(sl_deepc_model_hash(), static_cast<uint32_t>(SL_MODEL_HASH));
    EXPECT_EQ(kWin, kTini + 1);
    EXPECT_EQ(SL_DEEPC_WINDOW, SL_MODEL_T_INI + 1u);
    EXPECT_EQ(SL_QP_ABI_TAG, (4u << 16) | 4u);
    EXPECT_EQ(kNu, 1);
    EXPECT_EQ(kQm, kQn);
    const Model md;
    EXPECT_LT((md.H - md.H.transpose()).cwiseAbs().maxCoeff(), 1e-6);
    EXPECT_GT(Eigen::SelfAdjointEigenSolver<MatrixXd>(md.H).eigenvalues().minCoeff(), 0.1);
    MatrixXd D = MatrixXd::Identity(kQn, kQn);
    for (int i = 1; i < kQn; ++i) D(i, i - 1) = -1.0;
    EXPECT_EQ(md.Ac, D);
    const VectorXd rest = md.H * VectorXd::Ones(kQn) + md.Fp.col(0);
    EXPECT_LT(rest.cwiseAbs().maxCoeff(), 1e-5 * md.H.cwiseAbs().maxCoeff() * kQn) << rest.transpose();
    // the workspace has one more sample per window than the absolute DeePC's
    EXPECT_EQ(sizeof(tdi_sl_deepc_workspace_t::u_hist) / sizeof(float), static_cast<size_t>(kWin * kNu));
    EXPECT_EQ(sizeof(tdi_sl_deepc_workspace_t::y_hist) / sizeof(float), static_cast<size_t>(kWin * kNy));
    EXPECT_EQ(sizeof(tdi_sl_deepc_workspace_t::y_dev) / sizeof(float), static_cast<size_t>(kN * kNy));
}

// (b) readiness: T_INI samples are not enough (T_INI increments need T_INI + 1 samples).
TEST(DeepcIncFw, ReadyAfterWindowSamples)
{
    Fw fw;
    std::vector<float> y_ref(static_cast<size_t>(kN * kNy), 0.5f);
    const float u_prev = 1.7f; // out of the box: held as its clamp
    float u_out = -5.0f;
    sl_deepc_info_t info;
    EXPECT_FALSE(sl_deepc_ready(fw.ws.get()));
    EXPECT_FALSE(sl_deepc_ready(nullptr));
    for (int k = 0; k < kTini; ++k) {
        EXPECT_EQ(sl_deepc_step(fw.ws.get(), y_ref.data(), &u_prev, &u_out, &info), SL_ERR_STATE) << k;
        EXPECT_EQ(u_out, sl_model_u_max[0]);
        EXPECT_TRUE(info.held);
        EXPECT_EQ(info.qp.status, SL_QP_UNSOLVED);
        const float u = 0.1f * static_cast<float>(k);
        const float y[2] = {0.2f * static_cast<float>(k), -0.1f * static_cast<float>(k)};
        ASSERT_EQ(sl_deepc_push(fw.ws.get(), &u, y), SL_OK);
    }
    // T_INI samples in: still not ready, still refused
    EXPECT_EQ(fw.ws->count, static_cast<uint32_t>(kTini));
    EXPECT_FALSE(sl_deepc_ready(fw.ws.get()));
    u_out = -5.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), y_ref.data(), &u_prev, &u_out, &info), SL_ERR_STATE);
    EXPECT_EQ(u_out, sl_model_u_max[0]);
    EXPECT_TRUE(info.held);
    // the (T_INI + 1)-th sample: ready, solved
    const float u = 0.3f;
    const float y[2] = {0.6f, -0.3f};
    ASSERT_EQ(sl_deepc_push(fw.ws.get(), &u, y), SL_OK);
    EXPECT_TRUE(sl_deepc_ready(fw.ws.get()));
    const float up = 0.3f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), y_ref.data(), &up, &u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_SOLVED);
    EXPECT_FALSE(info.held);
    // more pushes: the count saturates at WINDOW
    for (int k = 0; k < 5; ++k) ASSERT_EQ(sl_deepc_push(fw.ws.get(), &u, y), SL_OK);
    EXPECT_EQ(fw.ws->count, static_cast<uint32_t>(kWin));
    // reset empties the windows again
    sl_deepc_reset(fw.ws.get());
    EXPECT_FALSE(sl_deepc_ready(fw.ws.get()));
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), y_ref.data(), &up, &u_out, &info), SL_ERR_STATE);
}

// (c) ring order: z_ini holds the increments of the last WINDOW samples, oldest first, and y_dev
// is y_ref minus the newest output, after every push past wrap-around.
TEST(DeepcIncFw, RingIncrementsAndReferenceDeviation)
{
    Fw fw;
    std::vector<float> us;
    std::vector<float> ys; // NY per sample
    std::vector<float> y_ref;
    for (int i = 0; i < kN * kNy; ++i) y_ref.push_back(0.25f * static_cast<float>(i) - 1.0f);
    const int pushes = 3 * kWin + 2; // the ring wraps around several times
    for (int k = 0; k < pushes; ++k) {
        // increments that change from sample to sample (quadratic in k), so that order matters
        const float u = 0.01f * static_cast<float>(k * k) - 0.3f;
        const float y[2] = {10.0f + 0.5f * static_cast<float>(k * k), 20.0f - 1.5f * static_cast<float>(k * k * k) / 10.0f};
        us.push_back(u);
        ys.push_back(y[0]);
        ys.push_back(y[1]);
        ASSERT_EQ(sl_deepc_push(fw.ws.get(), &u, y), SL_OK);
        const int n_in = k + 1;
        EXPECT_EQ(sl_deepc_ready(fw.ws.get()), n_in >= kWin) << k;
        if (n_in < kWin) continue;
        deepc_gather_ini(fw.ws.get());
        const int first = n_in - kWin; // the oldest sample in the window
        for (int i = 0; i < kTini; ++i) {
            const size_t a = static_cast<size_t>(first + i);
            const size_t b = a + 1u;
            EXPECT_EQ(fw.ws->z_ini[i], us[b] - us[a]) << "push " << k << " du " << i;
            for (int j = 0; j < kNy; ++j) {
                EXPECT_EQ(fw.ws->z_ini[kTini * kNu + i * kNy + j],
                          ys[b * static_cast<size_t>(kNy) + static_cast<size_t>(j)] -
                              ys[a * static_cast<size_t>(kNy) + static_cast<size_t>(j)])
                    << "push " << k << " dy " << i << "," << j;
            }
        }
        deepc_ref_dev(fw.ws.get(), y_ref.data());
        for (int i = 0; i < kN * kNy; ++i) {
            EXPECT_EQ(fw.ws->y_dev[i], y_ref[static_cast<size_t>(i)] -
                                           ys[static_cast<size_t>(k * kNy + i % kNy)])
                << "push " << k << " y_dev " << i;
        }
    }
    // the step itself fills z_ini and y_dev the same way (samples 0.. here are far from the box,
    // but the vectors are what is checked)
    const float up = us.back() > 1.0f ? 1.0f : us.back();
    float u_out = 0.0f;
    sl_deepc_info_t info;
    ASSERT_EQ(sl_deepc_step(fw.ws.get(), y_ref.data(), &up, &u_out, &info), SL_OK);
    const size_t last = static_cast<size_t>(pushes - 1);
    EXPECT_EQ(fw.ws->z_ini[kTini - 1], us[last] - us[last - 1]);
    EXPECT_EQ(fw.ws->y_dev[0], y_ref[0] - ys[last * static_cast<size_t>(kNy)]);
    EXPECT_EQ(fw.ws->y_dev[kN * kNy - 1], y_ref.back() - ys[last * static_cast<size_t>(kNy) + 1u]);
}

// (d) q = F_ini z_d + F_ref (y_ref - y(t-1) tiled) + F_prev u_prev, against double.
TEST(DeepcIncFw, LinearTermMatchesDouble)
{
    const Model md;
    std::mt19937 rng(11);
    Fw fw;
    double max_rel = 0.0;
    for (int k = 0; k < 40; ++k) {
        const Draw d = random_draw(rng, k, (k % 2) == 0);
        fw.load(d);
        float u_out = 0.0f;
        sl_deepc_info_t info;
        ASSERT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_out, &info), SL_OK);
        const VectorXd z = z_d_of(d);
        const VectorXd r = dev_of(d);
        const VectorXd up = vec(d.u_prev);
        const VectorXd q = md.Fi * z + md.Fr * r + md.Fp * up;
        // float round-off bound: the sum of the terms' magnitudes
        const VectorXd mag = md.Fi.cwiseAbs() * z.cwiseAbs() + md.Fr.cwiseAbs() * r.cwiseAbs() +
                             md.Fp.cwiseAbs() * up.cwiseAbs();
        for (int i = 0; i < kQn; ++i) {
            const double err = std::fabs(static_cast<double>(fw.ws->q[i]) - q(i));
            EXPECT_LE(err, 2e-6 * mag(i) + 1e-6) << "draw " << k << " row " << i;
            max_rel = std::max(max_rel, err / (mag(i) + 1e-12));
        }
        // the step's q is exactly deepc_linear_cost on (z_ini, y_dev) plus deepc_prev_cost
        float qf[SL_QP_N];
        deepc_linear_cost(fw.ws->z_ini, fw.ws->y_dev, qf);
        deepc_prev_cost(d.u_prev.data(), qf);
        for (int i = 0; i < kQn; ++i) EXPECT_EQ(qf[i], fw.ws->q[i]) << "draw " << k << " row " << i;
        // and the pieces: z_ini, y_dev against the double ones
        for (int i = 0; i < kNz; ++i) EXPECT_NEAR(static_cast<double>(fw.ws->z_ini[i]), z(i), 1e-6 * (1.0 + std::fabs(z(i))));
        for (int i = 0; i < kN * kNy; ++i) EXPECT_NEAR(static_cast<double>(fw.ws->y_dev[i]), r(i), 1e-6 * (1.0 + std::fabs(r(i))));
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
    std::printf("[ deepc-inc q ] 40 draws: max |q_fw - q_double| / sum|terms| = %.3g\n", max_rel);
}

// (e) the firmware's solution against the double QP: -H^-1 q where no bound is active, exact
// active-set enumeration (box and rate rows) otherwise.
TEST(DeepcIncFw, ParityWithDoubleQp)
{
    const Model md;
    std::mt19937 rng(2024);
    Fw fw;
    const int draws = 120;
    const double range = md.umax - md.umin;
    const Eigen::LLT<MatrixXd> llt(md.H);
    double max_err = 0.0;
    double max_err_free = 0.0;
    int free_draws = 0;
    int with_box = 0;
    int with_rate = 0;
    int with_box_u0 = 0;
    int with_rate_u0 = 0;
    int unsolved = 0;
    uint32_t max_iter = 0;
    for (int k = 0; k < draws; ++k) {
        const Draw d = random_draw(rng, k, true);
        const DoubleQp p = double_qp(md, d);
        VectorXd x;
        int nb = 0;
        int nr = 0;
        ASSERT_TRUE(enumerate_qp(p, x, &nb, &nr)) << "draw " << k;
        with_box += nb > 0;
        with_rate += nr > 0;
        with_box_u0 += (std::fabs(x(0) - md.umax) < 1e-9 || std::fabs(x(0) - md.umin) < 1e-9);
        with_rate_u0 += std::fabs(std::fabs(x(0) - static_cast<double>(d.u_prev[0])) - md.du) < 1e-9;
        if (k % 4 == 3) {
            // near rest: no bound active, the optimum is the unconstrained one
            EXPECT_EQ(nb + nr, 0) << "draw " << k;
            const VectorXd xf = -llt.solve(p.q);
            EXPECT_LT((xf - x).cwiseAbs().maxCoeff(), 1e-9) << "draw " << k;
        }

        fw.load(d);
        float u_out = 0.0f;
        sl_deepc_info_t info;
        ASSERT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_out, &info), SL_OK);
        max_iter = std::max(max_iter, info.qp.iter);
        if (info.qp.status != SL_QP_SOLVED) {
            // as in test_deepc_fw.cpp: float ADMM may stall on a degenerate active set; the
            // step then holds, and the iterate is still compared
            EXPECT_EQ(info.qp.status, SL_QP_MAX_ITER_REACHED) << "draw " << k;
            EXPECT_TRUE(info.held);
            ++unsolved;
            u_out = fw.ws->sol.z[0];
        } else {
            EXPECT_FALSE(info.held);
        }
        const double err = std::fabs(static_cast<double>(u_out) - x(0)) / range;
        EXPECT_LE(err, 1e-3) << "draw " << k << ": fw " << u_out << " vs " << x(0);
        max_err = std::max(max_err, err);
        if (nb + nr == 0) {
            free_draws++;
            max_err_free = std::max(max_err_free, err);
        }
        for (int i = 0; i < kQn; ++i) {
            EXPECT_LE(std::fabs(static_cast<double>(fw.ws->sol.z[i]) - x(i)) / range, 1e-2) << "draw " << k;
        }
    }
    std::printf("[ deepc-inc parity ] %d draws: |u_fw - u_double| / (u_max - u_min) max %.3g (unconstrained "
                "draws %d: max %.3g); active box %d (at u(t) %d), active rate %d (at u(t) %d); ADMM iterations "
                "max %u; not solved (held) %d\n",
                draws, max_err, free_draws, max_err_free, with_box, with_box_u0, with_rate, with_rate_u0, max_iter,
                unsolved);
    EXPECT_LE(unsolved, draws / 20);
    EXPECT_GE(free_draws, draws / 4);
    EXPECT_GE(with_box, 10);
    EXPECT_GE(with_rate, 10);
    EXPECT_GE(with_box_u0, 3);
    EXPECT_GE(with_rate_u0, 3);
}

// (f) closed loop on the LTI with its output offset y0 = (0.3, -0.2) (the plant of the header's
// data), a constant reference on the plant's static line (its output at rest under u = 0.4):
// tracked without offset (the host's IncrementalDeePC, OSQP in double, reaches |y - r| ~ 1e-7
// after 60 steps).
//
// For contrast (host DeePC, OSQP in double, same loop, 60 steps; not tested here): the paper's
// absolute DeePC of test_deepc_small.h (the same inputs, data without the offset) on this plant
// settles at y = (1.0857, 0.5857) against r = (0.9667, 0.4667), u = 0.471: an offset of 0.119 in
// both outputs. Trained on these very data (with y0), the absolute DeePC settles at
// y = (0.96575, 0.46575): 9e-4 from r, the R weight's pull towards u = 0 (the incremental DeePC
// weighs du, zero at rest); with the input offset of the next test it is 0.101 off.
TEST(DeepcIncFw, ClosedLoopOutputOffsetIsTrackedWithoutOffset)
{
    const LoopResult res = closed_loop(0.0, 60);
    std::printf("[ deepc-inc closed loop, y0 ] after 60 steps y = (%.6f, %.6f), r = (%.6f, %.6f), u = %.6f, "
                "max |y - r| over the last 10 steps %.3g, max iterations %u\n",
                res.y(0), res.y(1), res.r(0), res.r(1), res.u, res.max_err_last10, res.max_iter);
    // 1e-4, not 1e-3: the absolute DeePC trained on the same data is 9e-4 off (see above)
    EXPECT_LT(res.max_err_last10, 1e-4);
    EXPECT_LT((res.y - res.r).cwiseAbs().maxCoeff(), 1e-4);
    EXPECT_NEAR(res.u, 0.4, 1e-4);
}

// (f') the same with an input offset d = 0.1 the data did not have (x+ = A x + B (u + d)): still
// offset-free, the input settles at 0.4 - d.
TEST(DeepcIncFw, ClosedLoopInputOffsetIsTrackedWithoutOffset)
{
    const LoopResult res = closed_loop(0.1, 60);
    std::printf("[ deepc-inc closed loop, y0 and d 0.1 ] after 60 steps y = (%.6f, %.6f), r = (%.6f, %.6f), "
                "u = %.6f, max |y - r| over the last 10 steps %.3g, max iterations %u\n",
                res.y(0), res.y(1), res.r(0), res.r(1), res.u, res.max_err_last10, res.max_iter);
    EXPECT_LT(res.max_err_last10, 1e-4);
    EXPECT_NEAR(res.u, 0.3, 1e-4);
}

// (g) a non-finite sample is stored, and steps are refused (SL_ERR_NONFINITE, the safe input held)
// until it has left the window: WINDOW = T_INI + 1 pushes later, one more than the absolute DeePC.
TEST(DeepcIncFw, NonFiniteSampleHoldsUntilItLeavesTheWindow)
{
    std::mt19937 rng(5);
    const Draw d = random_draw(rng, 1, true);
    for (int which = 0; which < 3; ++which) { // NaN in y, +inf in y, NaN in u
        Fw fw;
        fw.load(d);
        float u_safe = 0.0f;
        sl_deepc_info_t info;
        ASSERT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_safe, &info), SL_OK);
        ASSERT_EQ(info.qp.status, SL_QP_SOLVED);
        ASSERT_FALSE(info.held);

        const float u_ok = 0.1f;
        const float y_ok[2] = {0.2f, 0.3f};
        const float u_bad = (which == 2) ? kNaNf : u_ok;
        const float y_bad[2] = {0.2f, which == 0 ? kNaNf : (which == 1 ? std::numeric_limits<float>::infinity() : 0.3f)};
        EXPECT_EQ(sl_deepc_push(fw.ws.get(), &u_bad, y_bad), SL_ERR_NONFINITE) << which;
        EXPECT_TRUE(sl_deepc_ready(fw.ws.get()));
        for (int k = 0; k < kWin; ++k) {
            float u_out = 99.0f;
            EXPECT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_out, &info), SL_ERR_NONFINITE)
                << which << " " << k;
            EXPECT_EQ(u_out, u_safe) << which << " " << k;
            EXPECT_TRUE(info.held);
            EXPECT_EQ(info.qp.status, SL_QP_UNSOLVED);
            EXPECT_EQ(sl_deepc_push(fw.ws.get(), &u_ok, y_ok), SL_OK);
        }
        // WINDOW good samples since: the bad one has left
        float u_out = 99.0f;
        EXPECT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_out, &info), SL_OK) << which;
        EXPECT_EQ(info.qp.status, SL_QP_SOLVED);
        EXPECT_FALSE(info.held);
        EXPECT_TRUE(std::isfinite(u_out));
    }

    // non-finite y_ref or u_prev: refused, the safe input kept
    Fw fw;
    fw.load(d);
    float u_safe = 0.0f;
    sl_deepc_info_t info;
    ASSERT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), &u_safe, &info), SL_OK);
    std::vector<float> bad_ref = d.y_ref;
    bad_ref[3] = kNaNf;
    float u_out = 99.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), bad_ref.data(), d.u_prev.data(), &u_out, &info), SL_ERR_NONFINITE);
    EXPECT_EQ(u_out, u_safe);
    EXPECT_TRUE(info.held);
    u_out = 99.0f;
    EXPECT_EQ(sl_deepc_step(fw.ws.get(), d.y_ref.data(), &kNaNf, &u_out, &info), SL_ERR_NONFINITE);
    EXPECT_EQ(u_out, u_safe);
}

// RAM of the incremental workspace for this header.
TEST(DeepcIncFw, WorkspaceSize)
{
    std::printf("[ deepc-inc ram ] sizeof(sl_deepc_workspace_t) = %zu for N %d M %d T_ini %d (window %d)\n",
                sizeof(sl_deepc_workspace_t), kQn, kQm, kTini, kWin);
    EXPECT_LT(sizeof(sl_deepc_workspace_t), 2048u);
}
