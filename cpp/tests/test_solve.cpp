#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <string>

#include "beaconloc/solve.hpp"
#include "sim_helpers.hpp"

using namespace beaconloc;
using beaconloc_test::asym5;
using beaconloc_test::predict;
using beaconloc_test::rectangle;
using beaconloc_test::simulate;

namespace {
const double kNaN = std::numeric_limits<double>::quiet_NaN();
const double kInf = std::numeric_limits<double>::infinity();

void expect_pose(const Pose2& a, const Pose2& b, double tol) {
  EXPECT_NEAR(a.x, b.x, tol);
  EXPECT_NEAR(a.y, b.y, tol);
  EXPECT_NEAR(wrap_angle(a.theta - b.theta), 0.0, tol);
}
}  // namespace

TEST(ClosedForm, HandComputedTwoBeacons) {
  // Robot at (1, 2) facing +y: beacon (1, 3) straight ahead at 1 m, beacon (0, 2) on the left at 1 m.
  Observation o[2];
  o[0].range = 1.0;
  o[0].bearing = 0.0;
  o[1].range = 1.0;
  o[1].bearing = kPi / 2;
  const Vec2 b[2] = {{1, 3}, {0, 2}};
  const PoseEstimate cf = closed_form_pose(o, b, 2, Pose2{});
  ASSERT_TRUE(cf.ok);
  expect_pose(cf.pose, {1, 2, kPi / 2}, 1e-12);
  EXPECT_NEAR(cf.cost, 0.0, 1e-20);
  const PoseEstimate gn = solve_pose(o, b, 2, Pose2{}, nullptr);
  ASSERT_TRUE(gn.ok);
  expect_pose(gn.pose, {1, 2, kPi / 2}, 1e-12);
  EXPECT_EQ(gn.n_used, 2);
}

TEST(ClosedForm, RejectsDegenerate) {
  Observation o[2];
  o[0].range = o[1].range = 1.0;
  o[0].bearing = o[1].bearing = 0.3;  // the same point observed twice
  const Vec2 b[2] = {{1, 3}, {0, 2}};
  EXPECT_FALSE(closed_form_pose(o, b, 2, Pose2{}).ok);
  EXPECT_FALSE(solve_pose(o, b, 2, Pose2{}, nullptr).ok);
  EXPECT_FALSE(closed_form_pose(o, b, 1, Pose2{}).ok);
}

class Mounting : public ::testing::TestWithParam<Pose2> {};

TEST_P(Mounting, NoiseFreeRecoveryFromNoInitialPose) {
  const Pose2 T_bl = GetParam();
  const auto b = asym5();
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ut(-kPi, kPi);
  for (int k = 0; k < 50; ++k) {
    const Pose2 truth{ux(rng), uy(rng), ut(rng)};
    const auto o = simulate(truth, T_bl, b, 0.005, 0.003, nullptr);
    const PoseEstimate est = solve_pose(o.data(), b.data(), 5, T_bl, nullptr);
    ASSERT_TRUE(est.ok);
    expect_pose(est.pose, truth, 1e-9);
    EXPECT_LT(est.cost, 1e-12);
    // closed form alone is exact without noise, too
    expect_pose(closed_form_pose(o.data(), b.data(), 5, T_bl).pose, truth, 1e-9);
    // ToTal on three bearings
    const double a[3] = {o[0].bearing, o[1].bearing, o[4].bearing};
    const Vec2 bb[3] = {b[0], b[1], b[4]};
    const TotalResult t = total_triangulate(a, bb, T_bl);
    ASSERT_TRUE(t.ok);
    expect_pose(t.T_map_base, truth, 1e-8);
    // bearing-only least squares and range-only position
    const PoseEstimate tl = triangulate_ls(o.data(), b.data(), 5, T_bl, nullptr);
    ASSERT_TRUE(tl.ok);
    expect_pose(tl.pose, truth, 1e-8);
    const Pose2 T_map_laser = truth * T_bl;
    const PositionEstimate tri = trilaterate(o.data(), b.data(), 5);
    ASSERT_TRUE(tri.ok);
    EXPECT_NEAR(tri.p.x, T_map_laser.x, 1e-9);
    EXPECT_NEAR(tri.p.y, T_map_laser.y, 1e-9);
  }
}

TEST_P(Mounting, IgnoringTheMountingIsWrong) {
  // The solver must use the mounting: solving with the laser assumed at the centre is off by it.
  const Pose2 T_bl = GetParam();
  const auto b = rectangle();
  const Pose2 truth{0.2, -0.1, 0.7};
  const auto o = simulate(truth, T_bl, b, 0.005, 0.003, nullptr);
  const PoseEstimate wrong = solve_pose(o.data(), b.data(), 4, Pose2{}, nullptr);
  ASSERT_TRUE(wrong.ok);
  const Pose2 T_map_laser = truth * T_bl;
  expect_pose(wrong.pose, T_map_laser, 1e-9);  // it finds the laser, not the base
}

INSTANTIATE_TEST_SUITE_P(Offsets, Mounting,
                         ::testing::Values(Pose2{0.15, 0.0, 0.0}, Pose2{0.0, 0.06, kPi / 2}, Pose2{-0.05, 0.03, -2.5}),
                         [](const ::testing::TestParamInfo<Pose2>& i) { return "mount" + std::to_string(i.index); });

TEST(GaussNewton, MonteCarloReachesCramerRao) {
  const Pose2 T_bl{0.15, 0.0, 0.0};
  const auto b = rectangle();
  const Pose2 truth{0.25, -0.15, 0.6};
  const double sr = 0.005, sp = 0.004;
  const double srs[4] = {sr, sr, sr, sr}, sps[4] = {sp, sp, sp, sp};
  const Bound bound = crlb(truth, b.data(), 4, T_bl, srs, sps);
  ASSERT_TRUE(bound.ok);
  std::mt19937 rng(42);
  const int n = 3000;
  double se_pos = 0, se_th = 0, sum_cost = 0;
  for (int k = 0; k < n; ++k) {
    const auto o = simulate(truth, T_bl, b, sr, sp, &rng);
    const PoseEstimate est = solve_pose(o.data(), b.data(), 4, T_bl, nullptr);
    ASSERT_TRUE(est.ok);
    se_pos += (est.pose.x - truth.x) * (est.pose.x - truth.x) + (est.pose.y - truth.y) * (est.pose.y - truth.y);
    const double dth = wrap_angle(est.pose.theta - truth.theta);
    se_th += dth * dth;
    sum_cost += est.cost;
    if (k == 0) {  // the reported covariance is the bound evaluated at the estimate
      for (int i = 0; i < 9; ++i) EXPECT_NEAR(est.cov.m[i], bound.cov.m[i], 0.05 * std::fabs(bound.cov.m[i]) + 1e-10);
    }
  }
  const double rmse_pos = std::sqrt(se_pos / n), rmse_th = std::sqrt(se_th / n);
  EXPECT_NEAR(rmse_pos / position_rmse_bound(bound.cov), 1.0, 0.10);
  EXPECT_NEAR(rmse_th / heading_rmse_bound(bound.cov), 1.0, 0.10);
  // chi-square with 8 - 3 = 5 dof: mean 5
  EXPECT_NEAR(sum_cost / n, 5.0, 0.4);
}

TEST(GaussNewton, UsesFullCovarianceBlock) {
  // With a range-bearing correlation the weights change: the estimate still is exact without noise,
  // and the covariance differs from the uncorrelated one.
  const auto b = rectangle();
  const Pose2 truth{0.1, 0.2, -0.4};
  auto o = simulate(truth, Pose2{}, b, 0.005, 0.003, nullptr);
  const PoseEstimate a = solve_pose(o.data(), b.data(), 4, Pose2{}, nullptr);
  for (auto& oi : o) oi.cov_range_bearing = 0.8 * 0.005 * 0.003;
  const PoseEstimate c = solve_pose(o.data(), b.data(), 4, Pose2{}, nullptr);
  ASSERT_TRUE(a.ok && c.ok);
  expect_pose(c.pose, truth, 1e-9);
  EXPECT_GT(std::fabs(c.cov(0, 0) - a.cov(0, 0)), 1e-3 * a.cov(0, 0));
  // a non positive-definite block is rejected
  for (auto& oi : o) oi.cov_range_bearing = 1.1 * 0.005 * 0.003;
  EXPECT_FALSE(solve_pose(o.data(), b.data(), 4, Pose2{}, nullptr).ok);
}

TEST(GaussNewton, FromPoorInitialAndWrappedBearings) {
  const auto b = asym5();
  const Pose2 truth{-0.3, 0.4, 3.1};  // bearings near +-pi exercise the wrap
  auto o = simulate(truth, Pose2{0.1, 0, 0}, b, 0.005, 0.003, nullptr);
  for (auto& oi : o) oi.bearing += 2 * kPi;  // unwrapped input is accepted
  const Pose2 init{0.1, 0.0, 2.5};
  const PoseEstimate est = solve_pose(o.data(), b.data(), 5, Pose2{0.1, 0, 0}, &init);
  ASSERT_TRUE(est.ok);
  expect_pose(est.pose, truth, 1e-9);
}

TEST(GaussNewton, MixedRangeOnlyAndBearingOnly) {
  const auto b = asym5();
  const Pose2 truth{0.3, -0.2, 1.0};
  auto o = simulate(truth, Pose2{}, b, 0.005, 0.003, nullptr);
  o[0].bearing = kNaN;  // range only (three non-collinear beacons)
  o[1].bearing = kNaN;
  o[2].bearing = kNaN;
  o[3].range = kNaN;  // bearing only
  o[4].range = kNaN;
  const PoseEstimate est = solve_pose(o.data(), b.data(), 5, Pose2{}, nullptr);
  ASSERT_TRUE(est.ok);
  expect_pose(est.pose, truth, 1e-9);
}

TEST(GaussNewton, DegenerateInputsFail) {
  const auto b = rectangle();
  const Pose2 truth{0.1, 0.1, 0.2};
  const auto good = simulate(truth, Pose2{}, b, 0.005, 0.003, nullptr);
  ASSERT_TRUE(solve_pose(good.data(), b.data(), 4, Pose2{}, nullptr).ok);
  EXPECT_FALSE(solve_pose(good.data(), b.data(), 0, Pose2{}, nullptr).ok);
  EXPECT_FALSE(solve_pose(nullptr, b.data(), 4, Pose2{}, nullptr).ok);
  EXPECT_FALSE(solve_pose(good.data(), b.data(), 1, Pose2{}, nullptr).ok);  // 2 scalars < 3 unknowns
  auto bad = good;
  bad[1].var_range = kNaN;
  EXPECT_FALSE(solve_pose(bad.data(), b.data(), 4, Pose2{}, nullptr).ok);
  bad = good;
  bad[1].var_bearing = -1e-4;
  EXPECT_FALSE(solve_pose(bad.data(), b.data(), 4, Pose2{}, nullptr).ok);
  bad = good;
  bad[2].range = kInf;
  EXPECT_FALSE(solve_pose(bad.data(), b.data(), 4, Pose2{}, nullptr).ok);
  bad = good;
  bad[2].range = -0.5;
  EXPECT_FALSE(solve_pose(bad.data(), b.data(), 4, Pose2{}, nullptr).ok);
  auto bb = b;
  bb[3].x = kNaN;
  EXPECT_FALSE(solve_pose(good.data(), bb.data(), 4, Pose2{}, nullptr).ok);
  const Pose2 nan_init{kNaN, 0, 0};
  EXPECT_FALSE(solve_pose(good.data(), b.data(), 4, Pose2{}, &nan_init).ok);
  EXPECT_FALSE(solve_pose(good.data(), b.data(), 4, Pose2{kNaN, 0, 0}, nullptr).ok);
  // range only: the heading is not observable
  auto ro = good;
  for (auto& o : ro) o.bearing = kNaN;
  EXPECT_FALSE(solve_pose(ro.data(), b.data(), 4, Pose2{}, nullptr).ok);
  // two bearing-only observations: position not observable
  auto bo = good;
  for (auto& o : bo) o.range = kNaN;
  EXPECT_FALSE(solve_pose(bo.data(), b.data(), 2, Pose2{}, nullptr).ok);
  // observations with nothing measured are skipped, not an error
  auto sk = good;
  sk[0].range = sk[0].bearing = kNaN;
  const PoseEstimate e = solve_pose(sk.data(), b.data(), 4, Pose2{}, nullptr);
  ASSERT_TRUE(e.ok);
  EXPECT_EQ(e.n_used, 3);
  // no convergence within 1 iteration from a far start
  SolveOptions one;
  one.max_iterations = 1;
  const Pose2 far{0.5, -0.4, 2.0};
  EXPECT_FALSE(solve_pose(good.data(), b.data(), 4, Pose2{}, &far, one).ok);
}

TEST(Trilateration, HandComputedAndCollinear) {
  // sensor at (1, 1): ranges to (0,0), (3,1), (1,4) are sqrt2, 2, 3
  Observation o[3];
  o[0].range = std::sqrt(2.0);
  o[1].range = 2.0;
  o[2].range = 3.0;
  for (auto& oi : o) oi.bearing = kNaN;
  const Vec2 b[3] = {{0, 0}, {3, 1}, {1, 4}};
  const PositionEstimate t = trilaterate(o, b, 3);
  ASSERT_TRUE(t.ok);
  EXPECT_NEAR(t.p.x, 1.0, 1e-12);
  EXPECT_NEAR(t.p.y, 1.0, 1e-12);
  const PositionEstimate g = solve_position(o, b, 3, nullptr);
  ASSERT_TRUE(g.ok);
  EXPECT_NEAR(g.p.x, 1.0, 1e-12);
  EXPECT_GT(g.cov[0], 0.0);
  const Vec2 line[3] = {{0, 0}, {1, 1}, {2, 2}};
  EXPECT_FALSE(trilaterate(o, line, 3).ok);
  EXPECT_FALSE(solve_position(o, line, 3, nullptr).ok);
  EXPECT_FALSE(trilaterate(o, b, 2).ok);
  o[1].range = kInf;
  EXPECT_FALSE(trilaterate(o, b, 3).ok);
}

TEST(Trilateration, GaussNewtonAtMostTheLinearError) {
  // Range-only GN is the efficient estimator; the linear LS is unbiased but worse.
  const auto b = rectangle();
  const Pose2 truth{0.5, 0.3, 0.0};
  std::mt19937 rng(3);
  double se_lin = 0, se_gn = 0;
  double cov_trace = 0;
  for (int k = 0; k < 1000; ++k) {
    auto o = simulate(truth, Pose2{}, b, 0.01, 0.003, &rng);
    const PositionEstimate lin = trilaterate(o.data(), b.data(), 4);
    const PositionEstimate gn = solve_position(o.data(), b.data(), 4, nullptr);
    ASSERT_TRUE(lin.ok && gn.ok);
    se_lin += std::pow(lin.p.x - truth.x, 2) + std::pow(lin.p.y - truth.y, 2);
    se_gn += std::pow(gn.p.x - truth.x, 2) + std::pow(gn.p.y - truth.y, 2);
    cov_trace = gn.cov[0] + gn.cov[3];
  }
  EXPECT_LT(se_gn, se_lin);
  EXPECT_NEAR(std::sqrt(se_gn / 1000) / std::sqrt(cov_trace), 1.0, 0.12);
  // the range-only CRLB equals sigma * GDOP
  EXPECT_NEAR(std::sqrt(cov_trace), 0.01 * gdop({truth.x, truth.y}, b.data(), 4), 0.01 * 0.01);  // cov at the estimate
}

TEST(Total, SingularOnTheCircleAndBadInput) {
  const Vec2 b[3] = {{1, 0}, {0, 1}, {-1, 0}};
  // a point on the unit circle through the three beacons
  const Pose2 on{0.0, -1.0, 0.3};
  const auto o = simulate(on, Pose2{}, {b[0], b[1], b[2]}, 0.01, 0.01, nullptr);
  const double a[3] = {o[0].bearing, o[1].bearing, o[2].bearing};
  const TotalResult t = total_triangulate(a, b, Pose2{});
  EXPECT_TRUE(!t.ok || t.inv_abs_d > 1e6);
  const Pose2 in{0.1, -0.2, 0.3};
  const auto o2 = simulate(in, Pose2{}, {b[0], b[1], b[2]}, 0.01, 0.01, nullptr);
  const double a2[3] = {o2[0].bearing, o2[1].bearing, o2[2].bearing};
  const TotalResult t2 = total_triangulate(a2, b, Pose2{});
  ASSERT_TRUE(t2.ok);
  EXPECT_LT(t2.inv_abs_d, 10.0);
  expect_pose(t2.T_map_base, in, 1e-12);
  const double same[3] = {0.2, 0.2, 1.0};
  EXPECT_FALSE(total_triangulate(same, b, Pose2{}).ok);
  const double nan3[3] = {kNaN, 0.2, 1.0};
  EXPECT_FALSE(total_triangulate(nan3, b, Pose2{}).ok);
}

TEST(Total, NoisyBearingsAgainstTruth) {
  const auto b = asym5();
  const Vec2 bb[3] = {b[0], b[2], b[4]};
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ut(-kPi, kPi);
  for (int k = 0; k < 100; ++k) {
    const Pose2 truth{ux(rng), uy(rng), ut(rng)};
    const auto o = simulate(truth, Pose2{}, {bb[0], bb[1], bb[2]}, 0.005, 0.001, &rng);
    const double a[3] = {o[0].bearing, o[1].bearing, o[2].bearing};
    const TotalResult t = total_triangulate(a, bb, Pose2{});
    ASSERT_TRUE(t.ok);
    // within 5 times the bearing-only Cramer-Rao bound of the three beacons at this pose
    const double sr[3] = {kInf, kInf, kInf}, sp[3] = {0.001, 0.001, 0.001};
    const Bound bd = crlb(truth, bb, 3, Pose2{}, sr, sp);
    ASSERT_TRUE(bd.ok);
    EXPECT_LT(std::hypot(t.T_map_base.x - truth.x, t.T_map_base.y - truth.y), 5 * position_rmse_bound(bd.cov) + 1e-4);
    EXPECT_LT(std::fabs(wrap_angle(t.T_map_base.theta - truth.theta)), 5 * heading_rmse_bound(bd.cov) + 1e-4);
  }
}

TEST(Crlb, MatchesFiniteDifferenceFisher) {
  const auto b = asym5();
  const Pose2 X{0.2, -0.3, 0.9}, T_bl{0.0, 0.06, kPi / 2};
  const double sr[5] = {0.004, 0.005, 0.006, 0.007, 0.008};
  const double sp[5] = {0.002, 0.003, 0.002, 0.003, kInf};  // the last beacon range only
  const Bound bd = crlb(X, b.data(), 5, T_bl, sr, sp);
  ASSERT_TRUE(bd.ok);
  // Fisher information by central differences of the exact measurement function
  double F[3][3] = {{0}};
  const double h = 1e-6;
  for (int i = 0; i < 5; ++i) {
    double J[2][3];
    for (int k = 0; k < 3; ++k) {
      Pose2 p = X, m = X;
      (&p.x)[k] += h;
      (&m.x)[k] -= h;
      const Observation op = predict(p, T_bl, b[i]), om = predict(m, T_bl, b[i]);
      J[0][k] = (op.range - om.range) / (2 * h);
      J[1][k] = wrap_angle(op.bearing - om.bearing) / (2 * h);
    }
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c)
        F[r][c] += J[0][r] * J[0][c] / (sr[i] * sr[i]) + (std::isfinite(sp[i]) ? J[1][r] * J[1][c] / (sp[i] * sp[i]) : 0);
  }
  // cov * F = I
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) {
      double s = 0;
      for (int k = 0; k < 3; ++k) s += bd.cov(r, k) * F[k][c];
      EXPECT_NEAR(s, r == c ? 1.0 : 0.0, 1e-5);
    }
  // RangeNoise overload at constant sigma equals the array form
  RangeNoise rn;
  rn.constant = 0.005;
  const double s5[5] = {0.005, 0.005, 0.005, 0.005, 0.005}, p5[5] = {0.003, 0.003, 0.003, 0.003, 0.003};
  const Bound a1 = crlb(X, b.data(), 5, T_bl, rn, 0.003), a2 = crlb(X, b.data(), 5, T_bl, s5, p5);
  ASSERT_TRUE(a1.ok && a2.ok);
  for (int i = 0; i < 9; ++i) EXPECT_DOUBLE_EQ(a1.cov.m[i], a2.cov.m[i]);
  // invalid: zero sigma, NaN; not observable: ranges only (heading)
  double z[5] = {0.0, 0.005, 0.005, 0.005, 0.005};
  EXPECT_FALSE(crlb(X, b.data(), 5, T_bl, z, p5).ok);
  const double inf5[5] = {kInf, kInf, kInf, kInf, kInf};
  EXPECT_FALSE(crlb(X, b.data(), 5, T_bl, s5, inf5).ok);
  EXPECT_TRUE(crlb(X, b.data(), 5, T_bl, inf5, p5).ok);  // bearings only: observable off the circle
}

TEST(Gdop, HandComputed) {
  const Vec2 two[2] = {{1, 0}, {0, 1}};
  EXPECT_NEAR(gdop({0, 0}, two, 2), std::sqrt(2.0), 1e-12);
  const Vec2 tri[3] = {{1, 0}, {std::cos(2 * kPi / 3), std::sin(2 * kPi / 3)}, {std::cos(4 * kPi / 3), std::sin(4 * kPi / 3)}};
  EXPECT_NEAR(gdop({0, 0}, tri, 3), std::sqrt(4.0 / 3.0), 1e-12);
  const Vec2 line[2] = {{1, 0}, {2, 0}};
  EXPECT_TRUE(std::isnan(gdop({0, 0}, line, 2)));
  EXPECT_TRUE(std::isnan(gdop({1, 0}, two, 2)));
}

#include "../src/fastmath.hpp"

TEST(FastMath, SinCosAndAtan2MatchLibm) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> wide(-50.0, 50.0), unit(-1.0, 1.0);
  double worst_sc = 0, worst_at = 0;
  for (int k = 0; k < 200000; ++k) {
    const double x = (k % 2) ? wide(rng) : unit(rng) * kPi;
    double s, c;
    fastmath::sincos_fast(x, &s, &c);
    worst_sc = std::max({worst_sc, std::fabs(s - std::sin(x)), std::fabs(c - std::cos(x))});
    const double y = unit(rng) * std::pow(10.0, 4 * unit(rng)), z = unit(rng) * std::pow(10.0, 4 * unit(rng));
    worst_at = std::max(worst_at, std::fabs(fastmath::atan2_fast(y, z) - std::atan2(y, z)));
  }
  EXPECT_LT(worst_sc, 1e-15);
  EXPECT_LT(worst_at, 1e-15);
  // special values: signed zeros, axes, huge and non-finite arguments fall back to libm semantics
  for (double y : {0.0, -0.0, 1.0, -1.0}) {
    for (double x : {0.0, -0.0, 1.0, -1.0}) EXPECT_DOUBLE_EQ(fastmath::atan2_fast(y, x), std::atan2(y, x)) << y << " " << x;
  }
  double s, c;
  fastmath::sincos_fast(1e7, &s, &c);
  EXPECT_DOUBLE_EQ(s, std::sin(1e7));
  fastmath::sincos_fast(kNaN, &s, &c);
  EXPECT_TRUE(std::isnan(s) && std::isnan(c));
  EXPECT_TRUE(std::isnan(fastmath::atan2_fast(kNaN, 1.0)));
}

TEST(FastMath, ExpMatchesLibm) {
  std::mt19937 rng(9);
  std::uniform_real_distribution<double> wide(-699.0, 699.0), near(-4.0, 12.0);
  double worst = 0;
  for (int k = 0; k < 200000; ++k) {
    const double x = (k % 2) ? wide(rng) : near(rng);
    worst = std::max(worst, std::fabs(fastmath::exp_fast(x) - std::exp(x)) / std::exp(x));
  }
  EXPECT_LT(worst, 1e-15);
  EXPECT_EQ(fastmath::exp_fast(0.0), 1.0);
  EXPECT_DOUBLE_EQ(fastmath::exp_fast(800.0), std::exp(800.0));  // libm beyond the fast range: inf
  EXPECT_EQ(fastmath::exp_fast(-800.0), 0.0);
  EXPECT_TRUE(std::isnan(fastmath::exp_fast(kNaN)));
  const RangeNoise simtwo{0.0, 0.0, 0.001524, 1.3103};
  for (double r : {0.0, 0.3, 1.7, 6.0}) EXPECT_NEAR(fastmath::range_sigma_fast(simtwo, r), simtwo.sigma(r), 1e-18);
}

TEST(GaussNewton, ManyBeaconsBeyondTheStackBuffer) {
  std::mt19937 rng(21);
  std::uniform_real_distribution<double> ux(-20, 20);
  std::vector<Vec2> b;
  for (int i = 0; i < 150; ++i) b.push_back({ux(rng), ux(rng)});
  const Pose2 truth{1.0, -2.0, 0.5}, T_bl{0.1, 0.0, 0.0};
  const auto o = simulate(truth, T_bl, b, 0.01, 0.002, &rng);
  const PoseEstimate e = solve_pose(o.data(), b.data(), 150, T_bl, nullptr);
  ASSERT_TRUE(e.ok);
  EXPECT_EQ(e.n_used, 150);
  EXPECT_LT(std::hypot(e.pose.x - truth.x, e.pose.y - truth.y), 5 * position_rmse_bound(e.cov));
  // chi-square with 300 - 3 dof: within +-5 sigma (sigma = sqrt(2 * 297))
  EXPECT_NEAR(e.cost, 297.0, 5 * std::sqrt(594.0));
}
