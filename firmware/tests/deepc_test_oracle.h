// The double-precision QP oracle of the predictive controllers' unit tests (test_deepc_fw.cpp,
// test_deepc_inc_fw.cpp, test_rom_mpc_fw.cpp): the header's float32 arrays in Eigen doubles, the
// one-step QP with box rows and rate rows in double, and its exact solution by active-set
// enumeration. Nothing here depends on a model header or on the firmware's (renamed) sl_* types:
// each test compiles its own copies of qp.c and its controller with its own SL_MODEL_HEADER, and
// keeps whatever reads the model's macros or arrays, or the workspaces, to itself.
#ifndef SL_TESTS_DEEPC_TEST_ORACLE_H
#define SL_TESTS_DEEPC_TEST_ORACLE_H

#include <Eigen/Dense>

#include <cmath>
#include <cstddef>
#include <limits>
#include <vector>

namespace sl_oracle {

// (a test's `using namespace sl_oracle;` brings these two as well)
using Eigen::MatrixXd;
using Eigen::VectorXd;

// A row-major float array (a model header's matrix), in double.
inline MatrixXd mat(const float *a, int rows, int cols)
{
    MatrixXd M(rows, cols);
    for (int i = 0; i < rows; ++i)
        for (int j = 0; j < cols; ++j) M(i, j) = static_cast<double>(a[i * cols + j]);
    return M;
}

inline VectorXd vec(const float *a, int n)
{
    VectorXd v(n);
    for (int i = 0; i < n; ++i) v(i) = static_cast<double>(a[i]);
    return v;
}

inline VectorXd vec(const std::vector<float> &v) { return vec(v.data(), static_cast<int>(v.size())); }

// Double QP of one step: min 1/2 U'HU + q'U, G U <= h (box rows, then rate rows).
struct DoubleQp {
    MatrixXd H;
    VectorXd q;
    MatrixXd G;
    VectorXd h;
    int n_box = 0; // rows 0 .. n_box-1 are box rows
};

// The QP as the firmware poses it, over n = H.rows() decision variables that are nu =
// lo.size() inputs per horizon step: box rows lo <= U_j <= hi (bounds of input j % nu), then for
// each row i of the rate matrix Ac the pair |Ac_i U - shift_i| <= dmax(i % nu), shift_i = prev(i)
// for the first nu rows (the move from the previous input) and 0 after.
inline DoubleQp box_rate_qp(const MatrixXd &H, const VectorXd &q, const MatrixXd &Ac, const VectorXd &lo,
                            const VectorXd &hi, const VectorXd &dmax, const VectorXd &prev)
{
    const int n = static_cast<int>(H.rows());
    const int m = static_cast<int>(Ac.rows());
    const int nu = static_cast<int>(lo.size());
    DoubleQp p;
    p.H = H;
    p.q = q;
    const int r = 2 * n + 2 * m;
    p.G = MatrixXd::Zero(r, n);
    p.h = VectorXd::Zero(r);
    int k = 0;
    for (int j = 0; j < n; ++j) {
        p.G(k, j) = 1.0;
        p.h(k++) = hi(j % nu);
        p.G(k, j) = -1.0;
        p.h(k++) = -lo(j % nu);
    }
    p.n_box = k;
    for (int i = 0; i < m; ++i) {
        const double shift = (i < nu) ? prev(i) : 0.0;
        p.G.row(k) = Ac.row(i);
        p.h(k++) = dmax(i % nu) + shift;
        p.G.row(k) = -Ac.row(i);
        p.h(k++) = dmax(i % nu) - shift;
    }
    return p;
}

// Exact solution by active-set enumeration: for every set S of at most n rows, the minimiser
// of the cost on {G_S U = h_S}; the feasible candidate of least cost is the optimum (the
// optimum is such a candidate, on its active set with independent rows). H is positive
// definite, so the optimum is unique. Returns false if no feasible candidate exists; otherwise
// the counts of active box and rate rows (slack below 1e-9) where the pointers are not null.
inline bool enumerate_qp(const DoubleQp &p, VectorXd &best, int *active_box, int *active_rate)
{
    const int n = static_cast<int>(p.H.rows());
    const int r = static_cast<int>(p.G.rows());
    double best_cost = std::numeric_limits<double>::infinity();
    // subsets of size 0..n, lexicographic
    for (int size = 0; size <= n; ++size) {
        std::vector<int> c(static_cast<size_t>(size));
        for (int i = 0; i < size; ++i) c[static_cast<size_t>(i)] = i;
        for (;;) {
            MatrixXd K = MatrixXd::Zero(n + size, n + size);
            VectorXd rhs(n + size);
            K.topLeftCorner(n, n) = p.H;
            rhs.head(n) = -p.q;
            for (int i = 0; i < size; ++i) {
                K.block(0, n + i, n, 1) = p.G.row(c[static_cast<size_t>(i)]).transpose();
                K.block(n + i, 0, 1, n) = p.G.row(c[static_cast<size_t>(i)]);
                rhs(n + i) = p.h(c[static_cast<size_t>(i)]);
            }
            Eigen::FullPivLU<MatrixXd> lu(K);
            if (lu.isInvertible()) {
                const VectorXd x = lu.solve(rhs).head(n);
                if (((p.G * x - p.h).array() <= 1e-10).all()) {
                    const double cost = 0.5 * x.dot(p.H * x) + p.q.dot(x);
                    if (cost < best_cost) {
                        best_cost = cost;
                        best = x;
                    }
                }
            }
            // next combination
            int i = size - 1;
            while (i >= 0 && c[static_cast<size_t>(i)] == r - size + i) --i;
            if (i < 0) break;
            ++c[static_cast<size_t>(i)];
            for (int j = i + 1; j < size; ++j) c[static_cast<size_t>(j)] = c[static_cast<size_t>(j - 1)] + 1;
        }
    }
    if (!std::isfinite(best_cost)) return false;
    const VectorXd slack = p.h - p.G * best;
    int nb = 0;
    int nr = 0;
    for (int k = 0; k < r; ++k) {
        if (slack(k) < 1e-9) (k < p.n_box ? nb : nr)++;
    }
    if (active_box) *active_box = nb;
    if (active_rate) *active_rate = nr;
    return true;
}

} // namespace sl_oracle

#endif // SL_TESTS_DEEPC_TEST_ORACLE_H
