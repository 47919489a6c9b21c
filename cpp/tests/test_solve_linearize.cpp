// The pose solver's linearization kernels (cpp/src/solve_linearize.hpp): the SSE2 and AVX2 + FMA
// paths against the scalar loop, and the scalar loop against an independent evaluation of the model.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "../src/solve_linearize.hpp"
#include "beaconloc/solve.hpp"
#include "sim_helpers.hpp"

using namespace beaconloc;
using solve_detail::LinPoint;
using solve_detail::Normal;
using solve_detail::Prep;

namespace {

/// A random problem of n observations around a random linearization point: beacons 0.3..8 m away,
/// measurements near the prediction (series path) unless `far_bearing` marks an observation whose
/// measured bearing is off by `bearing_offset` rad (atan2 path when > 1/8); random mountings,
/// correlated covariances and, with `missing`, observations with only a range or only a bearing.
struct Problem {
  std::vector<Prep> p;
  LinPoint L;
  Pose2 X, T_bl;
};

Prep make_prep(double bx, double by, double r, double bearing, double vr, double vb, double crb, bool has_r, bool has_b) {
  Prep o{};
  o.bx = bx;
  o.by = by;
  o.has_r = has_r;
  o.has_b = has_b;
  o.r = has_r ? r : 0.0;
  o.mc = has_b ? std::cos(bearing) : 1.0;
  o.ms = has_b ? std::sin(bearing) : 0.0;
  if (has_r && has_b) {
    const double det = vr * vb - crb * crb;
    o.wrr = vb / det;
    o.wbb = vr / det;
    o.wrb = -crb / det;
  } else {
    o.wrr = has_r ? 1.0 / vr : 0.0;
    o.wbb = has_b ? 1.0 / vb : 0.0;
    o.wrb = 0.0;
  }
  return o;
}

Problem random_problem(std::mt19937& rng, int n, bool missing, int far_index = -1, double bearing_offset = 0.0) {
  std::uniform_real_distribution<double> u(-1.0, 1.0), dist(0.3, 8.0), ang(-kPi, kPi);
  std::normal_distribution<double> n01;
  Problem P;
  P.X = {3 * u(rng), 3 * u(rng), ang(rng)};
  P.T_bl = {0.2 * u(rng), 0.2 * u(rng), 0.5 * u(rng)};
  const Pose2 T_map_laser = P.X * P.T_bl;
  for (int i = 0; i < n; ++i) {
    const double d = dist(rng), a = ang(rng);
    const Vec2 b{T_map_laser.x + d * std::cos(a), T_map_laser.y + d * std::sin(a)};
    const Vec2 p_laser = T_map_laser.inverse().apply(b);
    const double sr = 0.002 + 0.02 * (u(rng) + 1), sb = 0.001 + 0.01 * (u(rng) + 1);
    const double rho = 0.6 * u(rng);  // range-bearing correlation
    double bearing = std::atan2(p_laser.y, p_laser.x) + sb * n01(rng);
    if (i == far_index) bearing = wrap_angle(bearing + bearing_offset);
    const double range = std::hypot(p_laser.x, p_laser.y) + sr * n01(rng);
    const int kind = missing ? static_cast<int>(rng() % 3) : 0;  // 0 both, 1 range only, 2 bearing only
    P.p.push_back(make_prep(b.x, b.y, range, bearing, sr * sr, sb * sb, rho * sr * sb, kind != 2, kind != 1));
  }
  const double c = std::cos(P.X.theta), s = std::sin(P.X.theta);
  P.L = solve_detail::lin_point(P.X.x, P.X.y, c, s, P.T_bl.x, P.T_bl.y, std::cos(P.T_bl.theta), std::sin(P.T_bl.theta));
  return P;
}

/// |a - b| within rel * (|a| + |b|) + abs, for every entry of two normal equations.
void expect_close(const Normal& a, const Normal& b, double rel, const char* what) {
  // the entries' natural scale: the diagonal of H (h_ij is bounded by sqrt(h_ii h_jj))
  const double d[3] = {a.h[0], a.h[3], a.h[5]};
  const int ij[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
  for (int k = 0; k < 6; ++k) {
    const double scale = std::sqrt(d[ij[k][0]] * d[ij[k][1]]);
    EXPECT_LE(std::fabs(a.h[k] - b.h[k]), rel * scale) << what << " h[" << k << "]";
  }
  // g_j = J_j^T W e is bounded by sqrt(h_jj * cost) (Cauchy-Schwarz)
  for (int k = 0; k < 3; ++k)
    EXPECT_LE(std::fabs(a.g[k] - b.g[k]), rel * std::sqrt(d[k] * a.cost) + 1e-300) << what << " g[" << k << "]";
  EXPECT_LE(std::fabs(a.cost - b.cost), rel * a.cost + 1e-300) << what << " cost";
}

/// Every kernel available on this machine against the scalar loop.
void expect_kernels_agree(const Problem& P, double rel) {
  const int n = static_cast<int>(P.p.size());
  Normal ref;
  ASSERT_TRUE(solve_detail::linearize_scalar(P.p.data(), n, P.L, ref));
  Normal got;
  ASSERT_TRUE(solve_detail::linearize(P.p.data(), n, P.L, got));
  expect_close(ref, got, rel, "dispatch");
#ifdef BEACONLOC_SOLVE_SSE2
  ASSERT_TRUE(solve_detail::linearize_sse2(P.p.data(), n, P.L, got));
  expect_close(ref, got, rel, "sse2");
#endif
#ifdef BEACONLOC_SOLVE_AVX2
  if (detail::cpu_has_avx2_fma()) {
    ASSERT_TRUE(solve_detail::linearize_avx2(P.p.data(), n, P.L, got));
    expect_close(ref, got, rel, "avx2");
  }
#endif
}

}  // namespace

TEST(SolveLinearize, SimdPathsMatchScalarOnRandomProblems) {
  std::mt19937 rng(11);
  for (int n = 1; n <= 11; ++n) {  // odd and even counts, one and several passes of 2 and 4
    for (int trial = 0; trial < 60; ++trial) {
      SCOPED_TRACE(::testing::Message() << "n = " << n << ", trial " << trial);
      expect_kernels_agree(random_problem(rng, n, trial % 2 == 1), 1e-12);
    }
  }
}

TEST(SolveLinearize, LaneFallingBackToAtan2) {
  // One observation (every position: a lane of a pair, of a block of four, or the odd last one) with a
  // bearing residual beyond the series' range (> 1/8 rad), or behind the sensor (x < 0 in its frame).
  std::mt19937 rng(12);
  for (double offset : {0.2, -0.4, 2.0, 3.1}) {
    for (int n : {2, 3, 4, 5, 8}) {
      for (int far = 0; far < n; ++far) {
        SCOPED_TRACE(::testing::Message() << "offset " << offset << ", n = " << n << ", far " << far);
        const Problem P = random_problem(rng, n, false, far, offset);
        expect_kernels_agree(P, 1e-12);
        // the cost against an independent evaluation with libm's atan2 and an explicit wrap
        Normal N;
        ASSERT_TRUE(solve_detail::linearize(P.p.data(), n, P.L, N));
        const Pose2 T_map_laser = P.X * P.T_bl;
        double cost = 0;
        for (const Prep& o : P.p) {
          const Vec2 q = T_map_laser.inverse().apply({o.bx, o.by});
          const double er = o.r - std::hypot(q.x, q.y);
          const double eb = wrap_angle(std::atan2(o.ms, o.mc) - std::atan2(q.y, q.x));
          cost += o.wrr * er * er + 2 * o.wrb * er * eb + o.wbb * eb * eb;
        }
        EXPECT_NEAR(N.cost, cost, 1e-9 * cost);
      }
    }
  }
}

TEST(SolveLinearize, ScalarMatchesFiniteDifferencesOfTheModel) {
  // g = J^T W e and H = J^T W J with J = dh/dX from central differences of the predicted (r, phi).
  std::mt19937 rng(13);
  for (int trial = 0; trial < 20; ++trial) {
    const Problem P = random_problem(rng, 5, trial % 2 == 1);
    Normal N;
    ASSERT_TRUE(solve_detail::linearize_scalar(P.p.data(), 5, P.L, N));
    double H[3][3] = {}, g[3] = {};
    for (const Prep& o : P.p) {
      auto h = [&](const Pose2& X, double* rphi) {
        const Vec2 q = (X * P.T_bl).inverse().apply({o.bx, o.by});
        rphi[0] = std::hypot(q.x, q.y);
        rphi[1] = std::atan2(q.y, q.x);
      };
      double z[2], J[2][3];
      h(P.X, z);
      for (int k = 0; k < 3; ++k) {
        const double eps = 1e-6;
        Pose2 Xp = P.X, Xm = P.X;
        (k == 0 ? Xp.x : k == 1 ? Xp.y : Xp.theta) += eps;
        (k == 0 ? Xm.x : k == 1 ? Xm.y : Xm.theta) -= eps;
        double zp[2], zm[2];
        h(Xp, zp);
        h(Xm, zm);
        J[0][k] = (zp[0] - zm[0]) / (2 * eps);
        J[1][k] = wrap_angle(zp[1] - zm[1]) / (2 * eps);
      }
      const double e[2] = {o.r - z[0], wrap_angle(std::atan2(o.ms, o.mc) - z[1])};
      const double W[2][2] = {{o.wrr, o.wrb}, {o.wrb, o.wbb}};
      for (int a = 0; a < 3; ++a) {
        for (int i = 0; i < 2; ++i)
          for (int j = 0; j < 2; ++j) g[a] += J[i][a] * W[i][j] * e[j];
        for (int b = 0; b < 3; ++b)
          for (int i = 0; i < 2; ++i)
            for (int j = 0; j < 2; ++j) H[a][b] += J[i][a] * W[i][j] * J[j][b];
      }
    }
    const double Hu[6] = {H[0][0], H[0][1], H[0][2], H[1][1], H[1][2], H[2][2]};
    const double diag[3] = {H[0][0], H[1][1], H[2][2]};
    const int ij[6][2] = {{0, 0}, {0, 1}, {0, 2}, {1, 1}, {1, 2}, {2, 2}};
    for (int k = 0; k < 6; ++k)
      EXPECT_NEAR(N.h[k], Hu[k], 1e-6 * std::sqrt(diag[ij[k][0]] * diag[ij[k][1]])) << "h[" << k << "]";
    for (int k = 0; k < 3; ++k) EXPECT_NEAR(N.g[k], g[k], 1e-6 * std::sqrt(diag[k] * N.cost) + 1e-12) << "g[" << k << "]";
  }
}

TEST(SolveLinearize, BeaconOnTheSensorFailsInEveryPath) {
  std::mt19937 rng(14);
  for (int n : {1, 2, 3, 4, 5, 6, 7}) {
    for (int at = 0; at < n; ++at) {
      Problem P = random_problem(rng, n, false);
      P.p[at].bx = P.L.tx;
      P.p[at].by = P.L.ty;
      Normal N;
      EXPECT_FALSE(solve_detail::linearize_scalar(P.p.data(), n, P.L, N)) << n << " " << at;
      EXPECT_FALSE(solve_detail::linearize(P.p.data(), n, P.L, N)) << n << " " << at;
#ifdef BEACONLOC_SOLVE_SSE2
      EXPECT_FALSE(solve_detail::linearize_sse2(P.p.data(), n, P.L, N)) << n << " " << at;
#endif
#ifdef BEACONLOC_SOLVE_AVX2
      if (detail::cpu_has_avx2_fma()) {
        EXPECT_FALSE(solve_detail::linearize_avx2(P.p.data(), n, P.L, N)) << n << " " << at;
      }
#endif
      P.p[at].bx = std::numeric_limits<double>::quiet_NaN();  // a NaN distance is rejected the same way
      EXPECT_FALSE(solve_detail::linearize(P.p.data(), n, P.L, N)) << n << " " << at;
    }
  }
}

TEST(SolveLinearize, PoseCovarianceIsTheInverseInformationAtTheSolution) {
  // solve_pose's cov comes from the last solve's adjugate: it must invert J^T W J at the solution
  // (the last step, below 1e-2 of a standard deviation, changes J^T W J by far less than 1e-4).
  using beaconloc_test::simulate;
  std::mt19937 rng(15);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), ut(-kPi, kPi);
  const std::vector<Vec2> b = beaconloc_test::asym5();
  for (int n : {2, 3, 4, 5}) {
    for (int trial = 0; trial < 10; ++trial) {
      const Pose2 truth{ux(rng), 0.6 * ux(rng), ut(rng)}, T_bl{0.1, 0.02, 0.3};
      const auto o = simulate(truth, T_bl, b, 0.005, 0.003, &rng);
      const PoseEstimate e = solve_pose(o.data(), b.data(), n, T_bl, nullptr);
      ASSERT_TRUE(e.ok) << n << " " << trial;
      std::vector<Prep> p;
      for (int i = 0; i < n; ++i)
        p.push_back(make_prep(b[i].x, b[i].y, o[i].range, o[i].bearing, o[i].var_range, o[i].var_bearing, 0.0, true, true));
      const LinPoint L = solve_detail::lin_point(e.pose.x, e.pose.y, std::cos(e.pose.theta), std::sin(e.pose.theta), T_bl.x,
                                                 T_bl.y, std::cos(T_bl.theta), std::sin(T_bl.theta));
      Normal N;
      ASSERT_TRUE(solve_detail::linearize_scalar(p.data(), n, L, N));
      EXPECT_NEAR(e.cost, N.cost, 1e-3 * N.cost + 1e-9);
      const double H[3][3] = {{N.h[0], N.h[1], N.h[2]}, {N.h[1], N.h[3], N.h[4]}, {N.h[2], N.h[4], N.h[5]}};
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) {
          double v = 0;
          for (int k = 0; k < 3; ++k) v += e.cov(i, k) * H[k][j];
          // (cov H)_ij against I, scaled by sqrt(cov_ii H_jj) (the size of its terms)
          EXPECT_NEAR(v, i == j ? 1.0 : 0.0, 1e-4 * std::sqrt(e.cov(i, i) * H[j][j])) << i << j;
        }
    }
  }
}
