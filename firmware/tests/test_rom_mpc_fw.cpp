// ROM-MPC in the firmware (firmware/src/predict/rom_mpc.c) on a small generated model header
// (tests/models/test_rom_small.h, written by tests/models/gen_test_rom_small.py with
// host/codegen/rom_artifact.py: NX 3, NU_PHYS 3 with inputs 0 and 1 an antagonistic pair, so
// NU 2 independent inputs, NY 2 with a feedthrough D, HORIZON 2, an operating point u_op, y_op),
// against double-precision Eigen references: the linear term, the QP's solution (exact
// active-set enumeration), the observer, error paths, the held safe input, and a closed loop.
//
// How the model gets in: as test_deepc_fw.cpp does. sl_core compiles rom_mpc.c without a model
// header (then only sl_rom_mpc_available() == false exists) and qp.c with the default sizes;
// this translation unit compiles its own copies of qp.c and rom_mpc.c with SL_MODEL_HEADER
// naming the test header (SL_QP_N = SL_QP_M = 4), every external name renamed with a trm_
// prefix (functions and struct types; see test_deepc_fw.cpp's comment for why the types too).
// The model-independent double oracle (DoubleQp with its box and rate rows, the exact
// active-set enumeration, float-to-double helpers) is the DeePC tests' deepc_test_oracle.h.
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

// --- the test's copies of qp.c and rom_mpc.c, renamed (see the top comment) ---
#define sl_qp_settings_default trm_sl_qp_settings_default
#define sl_qp_setup_abi trm_sl_qp_setup_abi
#define sl_qp_update_settings trm_sl_qp_update_settings
#define sl_qp_warm_start trm_sl_qp_warm_start
#define sl_qp_warm_start_shifted trm_sl_qp_warm_start_shifted
#define sl_qp_rate_bounds trm_sl_qp_rate_bounds
#define sl_qp_reset_iterate trm_sl_qp_reset_iterate
#define sl_qp_solve trm_sl_qp_solve
#define sl_qp_status_str trm_sl_qp_status_str
#define sl_qp_settings_t trm_sl_qp_settings_t
#define sl_qp_workspace_t trm_sl_qp_workspace_t
#define sl_qp_solution_t trm_sl_qp_solution_t
#define sl_qp_info_t trm_sl_qp_info_t
#define sl_rom_mpc_available trm_sl_rom_mpc_available
#define sl_rom_mpc_settings_default trm_sl_rom_mpc_settings_default
#define sl_rom_mpc_init trm_sl_rom_mpc_init
#define sl_rom_mpc_update_settings trm_sl_rom_mpc_update_settings
#define sl_rom_mpc_reset trm_sl_rom_mpc_reset
#define sl_rom_mpc_step trm_sl_rom_mpc_step
#define sl_rom_mpc_observe trm_sl_rom_mpc_observe
#define sl_rom_mpc_set_state trm_sl_rom_mpc_set_state
#define sl_rom_mpc_state trm_sl_rom_mpc_state
#define sl_rom_mpc_model_hash trm_sl_rom_mpc_model_hash
#define sl_rom_mpc_settings_t trm_sl_rom_mpc_settings_t
#define sl_rom_mpc_workspace_t trm_sl_rom_mpc_workspace_t
#define sl_rom_mpc_info_t trm_sl_rom_mpc_info_t
// Relative to the including file (qp.h, in src/predict/): firmware/tests/models/.
#define SL_MODEL_HEADER "../../tests/models/test_rom_small.h"
#include "../src/predict/qp.c"
#include "../src/predict/rom_mpc.c"

#undef sl_rom_mpc_available
extern "C" bool sl_rom_mpc_available(void); // sl_core's copy, built without a model

namespace {

// the model-independent oracle (deepc_test_oracle.h): mat, vec, DoubleQp, box_rate_qp,
// enumerate_qp, and Eigen's MatrixXd, VectorXd
using namespace sl_oracle;

const int kNu = static_cast<int>(SL_MODEL_NU);
const int kNup = static_cast<int>(SL_MODEL_NU_PHYS);
const int kNy = static_cast<int>(SL_MODEL_NY);
const int kNx = static_cast<int>(SL_MODEL_NX);
const int kN = static_cast<int>(SL_MODEL_HORIZON);
const int kQn = static_cast<int>(SL_QP_N);
const int kQm = static_cast<int>(SL_QP_M);
const float kNaNf = std::numeric_limits<float>::quiet_NaN();

// The model, in double, from the header's float32 arrays.
struct Model {
    MatrixXd A = mat(sl_model_A, kNx, kNx);
    MatrixXd B = mat(sl_model_B, kNx, kNup);
    MatrixXd C = mat(sl_model_C, kNy, kNx);
    MatrixXd D = mat(sl_model_D, kNy, kNup);
    MatrixXd L = mat(sl_model_L, kNx, kNy);
    MatrixXd T = mat(sl_model_T, kNup, kNu);
    VectorXd u_op = vec(sl_model_u_op, kNup);
    VectorXd y_op = vec(sl_model_y_op, kNy);
    MatrixXd H = mat(sl_model_H, kQn, kQn);
    MatrixXd Fx = mat(sl_model_F_x, kQn, kNx);
    MatrixXd Fr = mat(sl_model_F_ref, kQn, kN * kNy);
    MatrixXd Fp = mat(sl_model_F_p, kQn, kNu);
    MatrixXd Ac = mat(sl_model_A_con, kQm, kQn);
    VectorXd vmin = vec(sl_model_v_min, kNu);
    VectorXd vmax = vec(sl_model_v_max, kNu);
    VectorXd dv = vec(sl_model_dv_max, kNu);
    // v = T^+ (u - u_op)
    VectorXd v_of_u(const VectorXd &u) const
    {
        return (T.transpose() * T).ldlt().solve(T.transpose() * (u - u_op));
    }
    VectorXd u_of_v(const VectorXd &v) const { return u_op + T * v; }
};

// One draw, in float (what the firmware gets).
struct Draw {
    std::vector<float> x0;     // NX
    std::vector<float> y_ref;  // N*NY
    std::vector<float> u_prev; // NU_PHYS
};

VectorXd y_dev_of(const Model &md, const Draw &d)
{
    VectorXd r = vec(d.y_ref);
    for (int i = 0; i < kN * kNy; ++i) r(i) -= md.y_op(i % kNy);
    return r;
}

// Double QP of one step in V (deepc_test_oracle.h): the box [v_min, v_max] and the rate rows
// |A_con V - (v_prev, 0, ...)| <= dv_max, v_prev = T^+ (u_prev - u_op).
DoubleQp double_qp(const Model &md, const Draw &d)
{
    const VectorXd vp = md.v_of_u(vec(d.u_prev));
    return box_rate_qp(md.H, md.Fx * vec(d.x0) + md.Fr * y_dev_of(md, d) + md.Fp * vp, md.Ac, md.vmin, md.vmax,
                       md.dv, vp);
}

struct Fw {
    std::unique_ptr<sl_rom_mpc_workspace_t> ws{new sl_rom_mpc_workspace_t()};
    sl_rom_mpc_settings_t s{};
    explicit Fw(bool init = true)
    {
        std::memset(ws.get(), 0, sizeof(*ws));
        sl_rom_mpc_settings_default(&s);
        if (init) {
            EXPECT_EQ(sl_rom_mpc_init(ws.get(), &s), SL_OK);
        }
    }
};

Draw random_draw(const Model &md, std::mt19937 &rng, int k)
{
    std::uniform_real_distribution<float> U(-1.0f, 1.0f);
    // every third draw asks for large outputs (box active); u_prev anywhere in the box (rate rows
    // active when the optimum is far from it), or next to a bound
    const float yscale = (k % 3 == 0) ? 4.0f : 1.0f;
    Draw d;
    for (int i = 0; i < kNx; ++i) d.x0.push_back(1.5f * U(rng));
    for (int i = 0; i < kN * kNy; ++i) {
        d.y_ref.push_back(static_cast<float>(md.y_op(i % kNy)) + yscale * U(rng));
    }
    VectorXd v(kNu);
    for (int i = 0; i < kNu; ++i) {
        const float a = U(rng);
        v(i) = (k % 3 == 0) ? (a < 0.0f ? -0.95 : 0.95) : static_cast<double>(a);
    }
    const VectorXd u = md.u_of_v(v);
    for (int j = 0; j < kNup; ++j) d.u_prev.push_back(static_cast<float>(u(j)));
    return d;
}

uint32_t fake_cycles = 0;
uint32_t fake_cycle_fn() { return fake_cycles += 100u; }

} // namespace

TEST(RomMpcFw, HeaderIsConsistent)
{
    EXPECT_TRUE(trm_sl_rom_mpc_available());
    EXPECT_EQ(sl_rom_mpc_model_hash(), static_cast<uint32_t>(SL_MODEL_HASH));
    EXPECT_EQ(SL_QP_ABI_TAG, (4u << 16) | 4u);
    EXPECT_EQ(kNu, 2);
    EXPECT_EQ(kNup, 3);
    const Model md;
    // the plant of gen_test_rom_small.py (A[0][0] 0.9, B[1][1] -0.5, D[0][0] 0.05, u_op, y_op)
    EXPECT_EQ(sl_model_A[0], 0.9f);
    EXPECT_EQ(sl_model_B[4], -0.5f);
    EXPECT_EQ(sl_model_D[0], 0.05f);
    EXPECT_EQ(sl_model_u_op[2], 0.2f);
    EXPECT_EQ(sl_model_y_op[1], -0.25f);
    // antagonistic pair: u0 = +v0, u1 = -v0, u2 = v1
    MatrixXd T(3, 2);
    T << 1, 0, -1, 0, 0, 1;
    EXPECT_EQ(md.T, T);
    EXPECT_LT((md.H - md.H.transpose()).cwiseAbs().maxCoeff(), 1e-6);
    EXPECT_GT(Eigen::SelfAdjointEigenSolver<MatrixXd>(md.H).eigenvalues().minCoeff(), 0.01);
    MatrixXd Dm = MatrixXd::Identity(kQn, kQn);
    for (int i = kNu; i < kQn; ++i) Dm(i, i - kNu) = -1.0;
    EXPECT_EQ(md.Ac, Dm);
    // the observer is stable: spectral radius of A - L C is 0.5 (poles 0.3, 0.4, 0.5)
    const Eigen::VectorXcd ev = (md.A - md.L * md.C).eigenvalues();
    EXPECT_NEAR(ev.cwiseAbs().maxCoeff(), 0.5, 1e-5);
}

TEST(RomMpcFw, CoreBuildHasNoModel)
{
    EXPECT_FALSE(sl_rom_mpc_available()); // sl_core's copy, compiled without SL_MODEL_HEADER
}

TEST(RomMpcFw, InitAndStateChecks)
{
    Fw fw(false);
    const float y_ref[SL_MODEL_HORIZON * SL_MODEL_NY] = {0};
    const float u_prev[SL_MODEL_NU_PHYS] = {0};
    const float y[SL_MODEL_NY] = {0};
    float u_out[SL_MODEL_NU_PHYS] = {5.0f, 5.0f, 5.0f};
    sl_rom_mpc_info_t info;
    EXPECT_EQ(sl_rom_mpc_init(nullptr, &fw.s), SL_ERR_NULL);
    EXPECT_EQ(sl_rom_mpc_init(fw.ws.get(), nullptr), SL_ERR_NULL);
    sl_rom_mpc_settings_t bad = fw.s;
    bad.qp.alpha = 2.5f;
    EXPECT_EQ(sl_rom_mpc_init(fw.ws.get(), &bad), SL_ERR_RANGE);
    bad = fw.s;
    bad.qp.eps_abs = kNaNf;
    EXPECT_EQ(sl_rom_mpc_init(fw.ws.get(), &bad), SL_ERR_NONFINITE);
    // not initialised: every call refused, nothing written
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), y_ref, u_prev, u_out, &info), SL_ERR_STATE);
    EXPECT_EQ(u_out[0], 5.0f);
    EXPECT_TRUE(info.held);
    EXPECT_EQ(info.qp.status, SL_QP_UNSOLVED);
    EXPECT_EQ(sl_rom_mpc_observe(fw.ws.get(), u_prev, y), SL_ERR_STATE);
    EXPECT_EQ(sl_rom_mpc_set_state(fw.ws.get(), y), SL_ERR_STATE);
    EXPECT_EQ(sl_rom_mpc_state(fw.ws.get()), nullptr);
    EXPECT_EQ(sl_rom_mpc_state(nullptr), nullptr);
    EXPECT_EQ(sl_rom_mpc_update_settings(fw.ws.get(), &fw.s), SL_ERR_STATE);
    // defaults: rho from the header's factors (host.codegen.qp_factors.choose_rho), else qp.c's
    // rule sqrt(sqrt(lambda_min lambda_max) mean diag H) (Lanczos in float32: within 1 %)
#if defined(SL_MODEL_QP_FACTORS) && SL_MODEL_QP_FACTORS
    EXPECT_EQ(fw.s.qp.rho, SL_MODEL_QP_RHO);
#else
    {
        Eigen::MatrixXd Hd(kQn, kQn);
        for (int i = 0; i < kQn; ++i)
            for (int j = 0; j < kQn; ++j) Hd(i, j) = static_cast<double>(sl_model_H[i * kQn + j]);
        const Eigen::VectorXd ev = Eigen::SelfAdjointEigenSolver<Eigen::MatrixXd>(Hd).eigenvalues();
        const double rr = std::sqrt(std::sqrt(ev.minCoeff() * ev.maxCoeff()) * Hd.diagonal().mean());
        EXPECT_NEAR(static_cast<double>(fw.s.qp.rho), rr, 0.01 * rr);
    }
#endif
    EXPECT_EQ(fw.s.qp.max_iter, 1000u);
    EXPECT_TRUE(fw.s.shift_warm_start);

    ASSERT_EQ(sl_rom_mpc_init(fw.ws.get(), &fw.s), SL_OK);
    const float *x = sl_rom_mpc_state(fw.ws.get());
    ASSERT_NE(x, nullptr);
    for (int i = 0; i < kNx; ++i) EXPECT_EQ(x[i], 0.0f);
    bad = fw.s;
    bad.qp.rho = 2.0f * fw.s.qp.rho; // rho is in the factor
    EXPECT_EQ(sl_rom_mpc_update_settings(fw.ws.get(), &bad), SL_ERR_RANGE);
    EXPECT_EQ(sl_rom_mpc_update_settings(nullptr, &fw.s), SL_ERR_NULL);
    // NULL pointers
    EXPECT_EQ(sl_rom_mpc_step(nullptr, y_ref, u_prev, u_out, &info), SL_ERR_NULL);
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), nullptr, u_prev, u_out, &info), SL_ERR_NULL);
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), y_ref, nullptr, u_out, &info), SL_ERR_NULL);
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), y_ref, u_prev, nullptr, &info), SL_ERR_NULL);
    EXPECT_EQ(u_out[0], 5.0f);
    EXPECT_EQ(sl_rom_mpc_observe(nullptr, u_prev, y), SL_ERR_NULL);
    EXPECT_EQ(sl_rom_mpc_observe(fw.ws.get(), nullptr, y), SL_ERR_NULL);
    EXPECT_EQ(sl_rom_mpc_observe(fw.ws.get(), u_prev, nullptr), SL_ERR_NULL);
    EXPECT_EQ(sl_rom_mpc_set_state(fw.ws.get(), nullptr), SL_ERR_NULL);
    // info may be NULL
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), y_ref, u_prev, u_out, nullptr), SL_OK);
    sl_rom_mpc_reset(nullptr); // no crash
}

// (a) q = F_x x_hat + F_ref (y_ref - y_op) + F_p T^+ (u_prev - u_op), and the bounds, against double.
TEST(RomMpcFw, LinearTermAndBoundsMatchDouble)
{
    const Model md;
    std::mt19937 rng(11);
    Fw fw;
    for (int k = 0; k < 20; ++k) {
        const Draw d = random_draw(md, rng, k);
        ASSERT_EQ(sl_rom_mpc_set_state(fw.ws.get(), d.x0.data()), SL_OK);
        float u_out[SL_MODEL_NU_PHYS];
        sl_rom_mpc_info_t info;
        ASSERT_EQ(sl_rom_mpc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), u_out, &info), SL_OK);
        const VectorXd vp = md.v_of_u(vec(d.u_prev));
        const VectorXd q = md.Fx * vec(d.x0) + md.Fr * y_dev_of(md, d) + md.Fp * vp;
        const double scale = (md.Fx.cwiseAbs().maxCoeff() + md.Fr.cwiseAbs().maxCoeff() + md.Fp.cwiseAbs().maxCoeff()) * 10.0;
        for (int i = 0; i < kQn; ++i) {
            EXPECT_NEAR(static_cast<double>(fw.ws->q[i]), q(i), 1e-6 * scale) << "draw " << k << " row " << i;
        }
        for (int j = 0; j < kNu; ++j) EXPECT_NEAR(static_cast<double>(fw.ws->v_prev[j]), vp(j), 1e-6);
        for (int i = 0; i < kQn; ++i) {
            EXPECT_EQ(fw.ws->lb[i], sl_model_v_min[i % kNu]);
            EXPECT_EQ(fw.ws->ub[i], sl_model_v_max[i % kNu]);
        }
        for (int i = 0; i < kQm; ++i) {
            const float shift = (i < kNu) ? fw.ws->v_prev[i] : 0.0f;
            EXPECT_FLOAT_EQ(fw.ws->l[i], shift - sl_model_dv_max[i % kNu]);
            EXPECT_FLOAT_EQ(fw.ws->u[i], shift + sl_model_dv_max[i % kNu]);
        }
    }
}

// (b) the firmware's u(t) against the exact double solution of the same QP.
TEST(RomMpcFw, ParityWithDoubleQp)
{
    const Model md;
    std::mt19937 rng(2024);
    Fw fw;
    const int draws = 120;
    const double range = 2.0; // |u - u_op| <= 1
    double max_err = 0.0;
    int with_box = 0;
    int with_rate = 0;
    int unsolved = 0;
    uint32_t max_iter = 0;
    for (int k = 0; k < draws; ++k) {
        const Draw d = random_draw(md, rng, k);
        const DoubleQp p = double_qp(md, d);
        VectorXd v;
        int nb = 0;
        int nr = 0;
        ASSERT_TRUE(enumerate_qp(p, v, &nb, &nr)) << "draw " << k;
        with_box += nb > 0;
        with_rate += nr > 0;
        const VectorXd u_ref = md.u_of_v(v.head(kNu));

        ASSERT_EQ(sl_rom_mpc_set_state(fw.ws.get(), d.x0.data()), SL_OK);
        float u_out[SL_MODEL_NU_PHYS];
        sl_rom_mpc_info_t info;
        ASSERT_EQ(sl_rom_mpc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), u_out, &info), SL_OK);
        max_iter = std::max(max_iter, info.qp.iter);
        if (info.qp.status != SL_QP_SOLVED) {
            EXPECT_EQ(info.qp.status, SL_QP_MAX_ITER_REACHED) << "draw " << k;
            EXPECT_TRUE(info.held);
            ++unsolved;
            rom_u_of_v(fw.ws->sol.z, u_out); // compare the iterate itself
        } else {
            EXPECT_FALSE(info.held);
        }
        for (int j = 0; j < kNup; ++j) {
            const double err = std::fabs(static_cast<double>(u_out[j]) - u_ref(j)) / range;
            EXPECT_LE(err, 1e-3) << "draw " << k << " input " << j << ": fw " << u_out[j] << " vs " << u_ref(j);
            max_err = std::max(max_err, err);
            // the box on u: |u - u_op| <= 1, and the pair stays antagonistic about u_op
            EXPECT_LE(std::fabs(static_cast<double>(u_out[j]) - md.u_op(j)), 1.0 + 1e-6);
        }
        EXPECT_NEAR(static_cast<double>(u_out[0]) - md.u_op(0), -(static_cast<double>(u_out[1]) - md.u_op(1)), 1e-6);
        for (int i = 0; i < kQn; ++i) {
            EXPECT_LE(std::fabs(static_cast<double>(fw.ws->sol.z[i]) - v(i)) / range, 1e-2) << "draw " << k;
        }
    }
    std::printf("[ rom-mpc parity ] %d draws: max |u_fw - u_double| / range %.3g; draws with active box %d, "
                "active rate %d; ADMM iterations max %u; not solved (held) %d\n",
                draws, max_err, with_box, with_rate, max_iter, unsolved);
    EXPECT_LE(unsolved, draws / 20);
    EXPECT_GE(with_box, 10);
    EXPECT_GE(with_rate, 10);
}

// (c) the observer: one update against the double formula, and the error converging on the LTI.
TEST(RomMpcFw, ObserverMatchesDoubleAndConverges)
{
    const Model md;
    Fw fw;
    std::mt19937 rng(3);
    std::uniform_real_distribution<double> U(-1.0, 1.0);
    VectorXd x(kNx);
    x << 2.0, -1.5, 1.0; // the plant's true deviation state; the estimate starts at 0
    VectorXd xh = VectorXd::Zero(kNx);
    std::vector<double> errs;
    for (int k = 0; k < 60; ++k) {
        VectorXd u(kNup);
        for (int j = 0; j < kNup; ++j) u(j) = md.u_op(j) + 0.5 * U(rng);
        const VectorXd du = u - md.u_op;
        const VectorXd y = md.y_op + md.C * x + md.D * du;
        float uf[SL_MODEL_NU_PHYS];
        float yf[SL_MODEL_NY];
        for (int j = 0; j < kNup; ++j) uf[j] = static_cast<float>(u(j));
        for (int j = 0; j < kNy; ++j) yf[j] = static_cast<float>(y(j));
        // the double observer on the same float inputs
        const VectorXd duf = vec(uf, kNup) - md.u_op;
        xh = md.A * xh + md.B * duf + md.L * (vec(yf, kNy) - md.y_op - md.C * xh - md.D * duf);
        ASSERT_EQ(sl_rom_mpc_observe(fw.ws.get(), uf, yf), SL_OK);
        const float *xf = sl_rom_mpc_state(fw.ws.get());
        for (int i = 0; i < kNx; ++i) {
            EXPECT_NEAR(static_cast<double>(xf[i]), xh(i), 1e-5) << "k " << k;
        }
        x = md.A * x + md.B * du;
        errs.push_back((vec(xf, kNx) - x).norm());
    }
    std::printf("[ rom-mpc observer ] |x - x_hat|: %.3g at k=0, %.3g at k=10, %.3g at k=30, %.3g at k=59\n", errs[0],
                errs[10], errs[30], errs[59]);
    // e(k+1) = (A - L C) e(k), spectral radius 0.5: 0.5^30 ~ 1e-9, down to float round-off
    EXPECT_LT(errs[10], 0.05 * errs[0]);
    EXPECT_LT(errs[30], 1e-4 * errs[0]);
    EXPECT_LT(errs[59], 1e-4);
}

// (d) non-finite inputs: refused; the observer keeps its estimate, the step its safe input.
TEST(RomMpcFw, NonFiniteInputsAreRefused)
{
    const Model md;
    std::mt19937 rng(5);
    Fw fw;
    const Draw d = random_draw(md, rng, 1);
    ASSERT_EQ(sl_rom_mpc_set_state(fw.ws.get(), d.x0.data()), SL_OK);
    float u_safe[SL_MODEL_NU_PHYS];
    sl_rom_mpc_info_t info;
    ASSERT_EQ(sl_rom_mpc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), u_safe, &info), SL_OK);
    ASSERT_EQ(info.qp.status, SL_QP_SOLVED);

    std::vector<float> bad_ref = d.y_ref;
    bad_ref[3] = kNaNf;
    float u_out[SL_MODEL_NU_PHYS] = {99.0f, 99.0f, 99.0f};
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), bad_ref.data(), d.u_prev.data(), u_out, &info), SL_ERR_NONFINITE);
    for (int j = 0; j < kNup; ++j) EXPECT_EQ(u_out[j], u_safe[j]);
    EXPECT_TRUE(info.held);
    EXPECT_EQ(info.qp.status, SL_QP_UNSOLVED);
    bad_ref[3] = std::numeric_limits<float>::infinity();
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), bad_ref.data(), d.u_prev.data(), u_out, &info), SL_ERR_NONFINITE);
    std::vector<float> bad_u = d.u_prev;
    bad_u[2] = kNaNf;
    std::fill(u_out, u_out + kNup, 99.0f);
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d.y_ref.data(), bad_u.data(), u_out, &info), SL_ERR_NONFINITE);
    for (int j = 0; j < kNup; ++j) EXPECT_EQ(u_out[j], u_safe[j]);

    // observe: a NaN measurement or input leaves x_hat as it was
    float x_before[SL_MODEL_NX];
    std::memcpy(x_before, sl_rom_mpc_state(fw.ws.get()), sizeof x_before);
    const float ynan[SL_MODEL_NY] = {0.2f, kNaNf};
    const float yok[SL_MODEL_NY] = {0.2f, 0.3f};
    EXPECT_EQ(sl_rom_mpc_observe(fw.ws.get(), u_safe, ynan), SL_ERR_NONFINITE);
    EXPECT_EQ(sl_rom_mpc_observe(fw.ws.get(), bad_u.data(), yok), SL_ERR_NONFINITE);
    const float huge[SL_MODEL_NY] = {3.0e38f, -3.0e38f}; // finite, but the update overflows
    EXPECT_EQ(sl_rom_mpc_observe(fw.ws.get(), u_safe, huge), SL_ERR_NONFINITE);
    EXPECT_EQ(std::memcmp(x_before, sl_rom_mpc_state(fw.ws.get()), sizeof x_before), 0);
    const float xnan[SL_MODEL_NX] = {0.0f, kNaNf, 0.0f};
    EXPECT_EQ(sl_rom_mpc_set_state(fw.ws.get(), xnan), SL_ERR_NONFINITE);
    EXPECT_EQ(std::memcmp(x_before, sl_rom_mpc_state(fw.ws.get()), sizeof x_before), 0);
    EXPECT_EQ(sl_rom_mpc_observe(fw.ws.get(), u_safe, yok), SL_OK);
    EXPECT_NE(std::memcmp(x_before, sl_rom_mpc_state(fw.ws.get()), sizeof x_before), 0);
    // back to a good reference: solved again
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d.y_ref.data(), d.u_prev.data(), u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_SOLVED);
    EXPECT_FALSE(info.held);
}

// (e) an iteration cap of 1, a spent deadline and infeasible bounds: status reported, the
// previous input held; before any solved step, u_prev projected on the box.
TEST(RomMpcFw, SolverFailureHoldsTheSafeInput)
{
    const Model md;
    std::mt19937 rng(9);
    Fw fw;
    // before the first solved step: infeasible (u_prev far outside the box, so the first rate row
    // cannot reach it): held = u_prev projected on the box, u_op + T clamp(T^+ (u_prev - u_op))
    const Draw d0 = random_draw(md, rng, 2);
    VectorXd vfar(kNu);
    vfar << 5.0, -0.5;
    const VectorXd ufar = md.u_of_v(vfar);
    float u_far[SL_MODEL_NU_PHYS];
    for (int j = 0; j < kNup; ++j) u_far[j] = static_cast<float>(ufar(j));
    float u_out[SL_MODEL_NU_PHYS] = {99.0f, 99.0f, 99.0f};
    sl_rom_mpc_info_t info;
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d0.y_ref.data(), u_far, u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_PRIMAL_INFEASIBLE);
    EXPECT_TRUE(info.held);
    VectorXd vclamp(kNu);
    vclamp << 1.0, -0.5;
    const VectorXd uproj = md.u_of_v(vclamp);
    for (int j = 0; j < kNup; ++j) EXPECT_NEAR(static_cast<double>(u_out[j]), uproj(j), 1e-6) << j;
    // a non-finite u_prev before any solve: u_op (v = 0 is in the box)
    float u_nan[SL_MODEL_NU_PHYS] = {kNaNf, 0.0f, 0.0f};
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d0.y_ref.data(), u_nan, u_out, &info), SL_ERR_NONFINITE);
    for (int j = 0; j < kNup; ++j) EXPECT_FLOAT_EQ(u_out[j], sl_model_u_op[j]);

    // a solved step gives the safe input
    const Draw d1 = random_draw(md, rng, 1);
    Draw d2 = random_draw(md, rng, 0); // a different, large reference
    ASSERT_EQ(sl_rom_mpc_set_state(fw.ws.get(), d1.x0.data()), SL_OK);
    float u1[SL_MODEL_NU_PHYS];
    ASSERT_EQ(sl_rom_mpc_step(fw.ws.get(), d1.y_ref.data(), d1.u_prev.data(), u1, &info), SL_OK);
    ASSERT_EQ(info.qp.status, SL_QP_SOLVED);

    // max_iter caps ADMM only: this box- and rate-limited step is solved on the exact path
    // (iter 0), so an ADMM cap of 1 is no failure; its input becomes the safe one
    sl_rom_mpc_settings_t s = fw.s;
    s.qp.max_iter = 1u;
    ASSERT_EQ(sl_rom_mpc_update_settings(fw.ws.get(), &s), SL_OK);
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d2.y_ref.data(), d2.u_prev.data(), u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_SOLVED);
    EXPECT_EQ(info.qp.iter, 0u);
    EXPECT_GE(info.qp.as_iter, 1u);
    EXPECT_FALSE(info.held);
    for (int j = 0; j < kNup; ++j) u1[j] = u_out[j];

    s = fw.s;
    s.qp.cycle_fn = fake_cycle_fn;
    s.qp.max_cycles = 150u;
    ASSERT_EQ(sl_rom_mpc_update_settings(fw.ws.get(), &s), SL_OK);
    std::fill(u_out, u_out + kNup, 99.0f);
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d2.y_ref.data(), d2.u_prev.data(), u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_DEADLINE_REACHED);
    EXPECT_TRUE(info.held);
    for (int j = 0; j < kNup; ++j) EXPECT_EQ(u_out[j], u1[j]);

    // infeasible after a solved step: the previous u_out is held, not the projection
    ASSERT_EQ(sl_rom_mpc_update_settings(fw.ws.get(), &fw.s), SL_OK);
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d2.y_ref.data(), u_far, u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_PRIMAL_INFEASIBLE);
    EXPECT_TRUE(info.held);
    for (int j = 0; j < kNup; ++j) EXPECT_EQ(u_out[j], u1[j]);

    // back to normal: solved again; reset forgets the safe input and the estimate
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d2.y_ref.data(), d2.u_prev.data(), u_out, &info), SL_OK);
    EXPECT_EQ(info.qp.status, SL_QP_SOLVED);
    EXPECT_FALSE(info.held);
    sl_rom_mpc_reset(fw.ws.get());
    EXPECT_FALSE(fw.ws->have_safe);
    for (int i = 0; i < kNx; ++i) EXPECT_EQ(sl_rom_mpc_state(fw.ws.get())[i], 0.0f);
    EXPECT_EQ(sl_rom_mpc_step(fw.ws.get(), d0.y_ref.data(), u_far, u_out, &info), SL_OK);
    for (int j = 0; j < kNup; ++j) EXPECT_NEAR(static_cast<double>(u_out[j]), uproj(j), 1e-6) << j;
}

// (f) closed loop on the header's LTI, the estimate starting at 0 while the plant starts
// elsewhere: a constant feasible reference y_op + C x_ss + D du_ss (v_ss = (0.4, -0.3)) is
// tracked within the bounds. The host (host/control/rom_mpc.py with OSQP, double, the same
// observer) settles at y - y_op = (0.96485, 1.38806), v = (0.39990, -0.29946) (the Wu weight
// leaves a small offset from y_ss - y_op = (0.96444, 1.38844)).
TEST(RomMpcFw, ClosedLoopTracksFeasibleReference)
{
    const Model md;
    VectorXd v_ss(kNu);
    v_ss << 0.4, -0.3;
    const VectorXd du_ss = md.T * v_ss;
    const VectorXd x_ss = (MatrixXd::Identity(kNx, kNx) - md.A).lu().solve(md.B * du_ss);
    const VectorXd r = md.y_op + md.C * x_ss + md.D * du_ss;
    std::vector<float> y_ref;
    for (int i = 0; i < kN; ++i)
        for (int j = 0; j < kNy; ++j) y_ref.push_back(static_cast<float>(r(j)));
    Fw fw;
    VectorXd x(kNx);
    x << 0.5, -0.3, 0.2;
    std::vector<float> u_prev(static_cast<size_t>(kNup));
    for (int j = 0; j < kNup; ++j) u_prev[static_cast<size_t>(j)] = sl_model_u_op[j];
    VectorXd y;
    float u[SL_MODEL_NU_PHYS];
    uint32_t max_iter = 0;
    for (int k = 0; k < 60; ++k) {
        sl_rom_mpc_info_t info;
        ASSERT_EQ(sl_rom_mpc_step(fw.ws.get(), y_ref.data(), u_prev.data(), u, &info), SL_OK);
        ASSERT_EQ(info.qp.status, SL_QP_SOLVED) << k;
        max_iter = std::max(max_iter, info.qp.iter);
        for (int j = 0; j < kNup; ++j) {
            EXPECT_LE(std::fabs(u[j] - sl_model_u_op[j]), 1.0f + 1e-6f) << k;
            EXPECT_LE(std::fabs(u[j] - u_prev[static_cast<size_t>(j)]), 0.3f + 1e-4f) << k;
        }
        if (k == 0) {
            // the host's first move is (0.3, -0.3, 0.3) about u_op: rate-limited
            EXPECT_NEAR(u[0] - sl_model_u_op[0], 0.3f, 1e-4f);
            EXPECT_NEAR(u[2] - sl_model_u_op[2], 0.3f, 1e-4f);
        }
        const VectorXd du = vec(u, kNup) - md.u_op;
        y = md.y_op + md.C * x + md.D * du;
        float yf[SL_MODEL_NY];
        for (int j = 0; j < kNy; ++j) yf[j] = static_cast<float>(y(j));
        ASSERT_EQ(sl_rom_mpc_observe(fw.ws.get(), u, yf), SL_OK);
        x = md.A * x + md.B * du;
        for (int j = 0; j < kNup; ++j) u_prev[static_cast<size_t>(j)] = u[j];
    }
    const VectorXd v = md.v_of_u(vec(u, kNup));
    const VectorXd est_err = vec(sl_rom_mpc_state(fw.ws.get()), kNx) - x;
    std::printf("[ rom-mpc closed loop ] after 60 steps y - y_op = (%.5f, %.5f), r - y_op = (%.5f, %.5f), "
                "v = (%.5f, %.5f), |x - x_hat| %.2g, max iterations %u\n",
                y(0) - md.y_op(0), y(1) - md.y_op(1), r(0) - md.y_op(0), r(1) - md.y_op(1), v(0), v(1),
                est_err.norm(), max_iter);
    EXPECT_LT((y - r).cwiseAbs().maxCoeff(), 5e-3);
    EXPECT_NEAR(y(0) - md.y_op(0), 0.96485, 2e-3);
    EXPECT_NEAR(y(1) - md.y_op(1), 1.38806, 2e-3);
    EXPECT_NEAR(v(0), 0.39990, 2e-3);
    EXPECT_NEAR(v(1), -0.29946, 2e-3);
    EXPECT_LT(est_err.norm(), 1e-4);
}

TEST(RomMpcFw, WorkspaceSize)
{
    std::printf("[ rom-mpc ram ] sizeof(sl_rom_mpc_workspace_t) = %zu (qp workspace %zu, qp solution %zu) for "
                "QP_N %d QP_M %d NX %d\n",
                sizeof(sl_rom_mpc_workspace_t), sizeof(sl_qp_workspace_t), sizeof(sl_qp_solution_t), kQn, kQm, kNx);
    EXPECT_LT(sizeof(sl_rom_mpc_workspace_t), 1024u);
}
