// Tests of the EKF (ekf.hpp): measurement model, motion Jacobians, update, gating, input checks,
// and Monte-Carlo consistency (NEES) on the simulator's wheel-arc noise model.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "beaconloc/ekf.hpp"

using namespace beaconloc;

namespace {
const double kNaN = std::numeric_limits<double>::quiet_NaN();

Cov3 diag3(double a, double b, double c) {
  Cov3 P;
  P(0, 0) = a;
  P(1, 1) = b;
  P(2, 2) = c;
  return P;
}

Observation make_obs(double r, double phi, double sr, double sb) {
  Observation o;
  o.range = r;
  o.bearing = phi;
  o.var_range = sr * sr;
  o.var_bearing = sb * sb;
  return o;
}

double det3(const Cov3& P) {
  return P(0, 0) * (P(1, 1) * P(2, 2) - P(1, 2) * P(2, 1)) - P(0, 1) * (P(1, 0) * P(2, 2) - P(1, 2) * P(2, 0)) +
         P(0, 2) * (P(1, 0) * P(2, 1) - P(1, 1) * P(2, 0));
}

// Solve A x = b (n x n, row-major) by Gauss-Jordan with partial pivoting (test reference only).
std::vector<double> solve(std::vector<double> A, std::vector<double> b, int n, int nrhs) {
  for (int c = 0; c < n; ++c) {
    int p = c;
    for (int r = c + 1; r < n; ++r)
      if (std::fabs(A[r * n + c]) > std::fabs(A[p * n + c])) p = r;
    for (int k = 0; k < n; ++k) std::swap(A[c * n + k], A[p * n + k]);
    for (int k = 0; k < nrhs; ++k) std::swap(b[c * nrhs + k], b[p * nrhs + k]);
    const double d = A[c * n + c];
    for (int r = 0; r < n; ++r) {
      if (r == c) continue;
      const double f = A[r * n + c] / d;
      for (int k = 0; k < n; ++k) A[r * n + k] -= f * A[c * n + k];
      for (int k = 0; k < nrhs; ++k) b[r * nrhs + k] -= f * b[c * nrhs + k];
    }
  }
  for (int r = 0; r < n; ++r)
    for (int k = 0; k < nrhs; ++k) b[r * nrhs + k] /= A[r * n + r];
  return b;
}
}  // namespace

TEST(Measurement, HandComputedWithMounting) {
  // Base at (1, 2) facing +y; laser 0.1 m ahead of the base -> laser at (1, 2.1) facing +y.
  const Pose2 T_map_base{1.0, 2.0, kPi / 2}, T_base_laser{0.1, 0.0, 0.0};
  PredictedObservation p = predict_observation(T_map_base, T_base_laser, {1.0, 4.1});
  EXPECT_NEAR(p.range, 2.0, 1e-12);
  EXPECT_NEAR(p.bearing, 0.0, 1e-12);
  p = predict_observation(T_map_base, T_base_laser, {0.0, 2.1});  // to the laser's left
  EXPECT_NEAR(p.range, 1.0, 1e-12);
  EXPECT_NEAR(p.bearing, kPi / 2, 1e-12);
  // A laser turned by -pi/2 sees the same beacon straight ahead... plus pi/2: at pi.
  p = predict_observation(T_map_base, {0.1, 0.0, -kPi / 2}, {0.0, 2.1});
  EXPECT_NEAR(std::fabs(p.bearing), kPi, 1e-12);
}

TEST(Measurement, JacobiansMatchFiniteDifferences) {
  const Pose2 x{0.3, -0.2, 0.7}, l{0.12, -0.05, 0.4};
  const Vec2 c{1.7, 0.9};
  const PredictedObservation p = predict_observation(x, l, c);
  const double h = 1e-6;
  for (int k = 0; k < 3; ++k) {
    Pose2 xp = x, xm = x;
    (k == 0 ? xp.x : k == 1 ? xp.y : xp.theta) += h;
    (k == 0 ? xm.x : k == 1 ? xm.y : xm.theta) -= h;
    const PredictedObservation a = predict_observation(xp, l, c), b = predict_observation(xm, l, c);
    EXPECT_NEAR(p.H_range[k], (a.range - b.range) / (2 * h), 1e-7);
    EXPECT_NEAR(p.H_bearing[k], wrap_angle(a.bearing - b.bearing) / (2 * h), 1e-7);
  }
  // Without a mounting the rows are those of algorithms.md section 2.
  const PredictedObservation q = predict_observation(x, {}, c);
  const double psi = std::atan2(c.y - x.y, c.x - x.x), r = std::hypot(c.x - x.x, c.y - x.y);
  EXPECT_NEAR(q.H_range[0], -std::cos(psi), 1e-12);
  EXPECT_NEAR(q.H_range[2], 0.0, 1e-12);
  EXPECT_NEAR(q.H_bearing[0], std::sin(psi) / r, 1e-12);
  EXPECT_NEAR(q.H_bearing[2], -1.0, 1e-12);
}

TEST(Motion, ArcJacobiansMatchFiniteDifferences) {
  const Pose2 x{0.1, 0.2, 2.9};
  const double dl = 0.031, dr = 0.047, b = 0.186, h = 1e-7;
  double F[9], G[6];
  integrate_arcs_jacobians(x, dl, dr, b, F, G);
  for (int k = 0; k < 3; ++k) {
    Pose2 xp = x, xm = x;
    (k == 0 ? xp.x : k == 1 ? xp.y : xp.theta) += h;
    (k == 0 ? xm.x : k == 1 ? xm.y : xm.theta) -= h;
    const Pose2 a = integrate_arcs(xp, dl, dr, b), c = integrate_arcs(xm, dl, dr, b);
    EXPECT_NEAR(F[0 + k], (a.x - c.x) / (2 * h), 1e-7);
    EXPECT_NEAR(F[3 + k], (a.y - c.y) / (2 * h), 1e-7);
    EXPECT_NEAR(F[6 + k], wrap_angle(a.theta - c.theta) / (2 * h), 1e-7);
  }
  for (int k = 0; k < 2; ++k) {
    const Pose2 a = integrate_arcs(x, dl + (k == 0 ? h : 0), dr + (k == 1 ? h : 0), b);
    const Pose2 c = integrate_arcs(x, dl - (k == 0 ? h : 0), dr - (k == 1 ? h : 0), b);
    EXPECT_NEAR(G[0 + k], (a.x - c.x) / (2 * h), 1e-7);
    EXPECT_NEAR(G[2 + k], (a.y - c.y) / (2 * h), 1e-7);
    EXPECT_NEAR(G[4 + k], wrap_angle(a.theta - c.theta) / (2 * h), 1e-6);
  }
}

TEST(Motion, VelocityJacobiansMatchFiniteDifferences) {
  const Pose2 x{0.1, 0.2, -1.3};
  const double v = 0.4, w = 0.9, dt = 0.05, h = 1e-7;
  double F[9], G[6];
  integrate_velocity_jacobians(x, v, w, dt, F, G);
  Pose2 xp = x, xm = x;
  xp.theta += h;
  xm.theta -= h;
  const Pose2 a = integrate_velocity(xp, v, w, dt), c = integrate_velocity(xm, v, w, dt);
  EXPECT_NEAR(F[2], (a.x - c.x) / (2 * h), 1e-7);
  EXPECT_NEAR(F[5], (a.y - c.y) / (2 * h), 1e-7);
  // d/d(d) and d/d(dth): perturb v and omega (d = v dt, dth = omega dt).
  const Pose2 av = integrate_velocity(x, v + h / dt, w, dt), cv = integrate_velocity(x, v - h / dt, w, dt);
  EXPECT_NEAR(G[0], (av.x - cv.x) / (2 * h), 1e-6);
  EXPECT_NEAR(G[2], (av.y - cv.y) / (2 * h), 1e-6);
  const Pose2 aw = integrate_velocity(x, v, w + h / dt, dt), cw = integrate_velocity(x, v, w - h / dt, dt);
  EXPECT_NEAR(G[1], (aw.x - cw.x) / (2 * h), 1e-6);
  EXPECT_NEAR(G[3], (aw.y - cw.y) / (2 * h), 1e-6);
  EXPECT_NEAR(G[5], 1.0, 1e-12);
}

TEST(Ekf, PredictArcsStraightCovarianceHandComputed) {
  // From a known pose facing +x, both wheels travel d: Q = diag(k d, k d), G at a = 0 is
  // [[1/2, 1/2], [-d/2b, d/2b], [-1/b, 1/b]] -> var_x = k d / 2, var_y = k d^3 / (2 b^2),
  // var_theta = 2 k d / b^2, cov(y, theta) = k d^2 / b^2, cov(x, .) = 0.
  const double d = 0.2, b = 0.186, k = 1e-4;
  Ekf ekf({0, 0, 0}, Cov3{});
  ASSERT_TRUE(ekf.predict_arcs(d, d, b, {k, k, 0.0}));
  EXPECT_NEAR(ekf.pose().x, d, 1e-15);
  const Cov3& P = ekf.cov();
  EXPECT_NEAR(P(0, 0), k * d / 2, 1e-15);
  EXPECT_NEAR(P(1, 1), k * d * d * d / (2 * b * b), 1e-15);
  EXPECT_NEAR(P(2, 2), 2 * k * d / (b * b), 1e-15);
  EXPECT_NEAR(P(1, 2), k * d * d / (b * b), 1e-15);
  EXPECT_NEAR(P(2, 1), P(1, 2), 0.0);
  EXPECT_NEAR(P(0, 1), 0.0, 1e-18);
  EXPECT_NEAR(P(0, 2), 0.0, 1e-18);
}

TEST(Ekf, NonFiniteInputsAreRejectedAndStateStaysFinite) {
  Ekf ekf({0.5, 0.5, 0.1}, diag3(1e-4, 1e-4, 1e-4));
  const Pose2 x0 = ekf.pose();
  EXPECT_FALSE(ekf.predict_arcs(kNaN, 0.1, 0.186, {}));
  EXPECT_FALSE(ekf.predict_arcs(0.1, std::numeric_limits<double>::infinity(), 0.186, {}));
  EXPECT_FALSE(ekf.predict_velocity(0.1, kNaN, 0.1, {}));
  EXPECT_FALSE(ekf.predict_velocity(0.1, 0.0, -0.1, {}));
  EXPECT_EQ(ekf.pose().x, x0.x);
  EXPECT_EQ(ekf.cov()(0, 0), 1e-4);
  EXPECT_THROW(ekf.predict_arcs(0.1, 0.1, 0.0, {}), std::invalid_argument);
  EXPECT_THROW(ekf.predict_arcs(0.1, 0.1, 0.186, {-1.0, 1e-4, 0.0}), std::invalid_argument);
  EXPECT_THROW(Ekf({kNaN, 0, 0}, Cov3{}), std::invalid_argument);
  Cov3 bad = diag3(1, 1, 1);
  bad(0, 1) = 2.0;
  bad(1, 0) = 2.0;  // symmetric but indefinite
  EXPECT_THROW(Ekf({0, 0, 0}, bad), std::invalid_argument);
  bad(1, 0) = 0.0;  // not symmetric
  EXPECT_THROW(ekf.reset({0, 0, 0}, bad), std::invalid_argument);

  // Observations: bad ones are reported, never used.
  std::vector<Observation> obs(6, make_obs(1.0, 0.0, 0.01, 0.01));
  obs[0].range = -1.0;
  obs[1].range = kNaN;
  obs[1].bearing = kNaN;
  obs[2].var_range = 0.0;
  obs[3].bearing = std::numeric_limits<double>::infinity();
  obs[4].cov_range_bearing = 1.0;  // covariance not PD
  std::vector<Vec2> lm(6, Vec2{1.6, 0.5});
  lm[5] = {kNaN, 0.0};
  UpdateResult r = ekf.update(obs.data(), lm.data(), 6, {}, 9.21);
  EXPECT_EQ(r.n_used, 0);
  EXPECT_EQ(r.n_invalid, 5);
  EXPECT_EQ(r.n_unassociated, 1);
  EXPECT_EQ(r.status[5], ObsStatus::unassociated);
  for (double v : r.nis) EXPECT_TRUE(std::isnan(v));
  EXPECT_EQ(ekf.pose().x, x0.x);
  EXPECT_THROW(ekf.update(obs.data(), lm.data(), 6, {}, kNaN), std::invalid_argument);
  EXPECT_THROW(ekf.update(obs.data(), lm.data(), 6, {}, -1.0), std::invalid_argument);
}

TEST(Ekf, UpdatePullsTowardsTruthGatesOutliers) {
  const std::vector<Vec2> beacons{{-0.9, -0.65}, {0.9, -0.65}, {0.9, 0.65}, {-0.9, 0.65}};
  const Pose2 truth{0.1, -0.05, 0.3}, mount{0.08, 0.0, 0.0};
  std::vector<Observation> obs;
  for (const Vec2& b : beacons) {
    const PredictedObservation p = predict_observation(truth, mount, b);
    obs.push_back(make_obs(p.range, p.bearing, 0.005, 0.005));
  }
  obs[2].range += 0.5;  // an outlier
  Ekf ekf({0.13, -0.02, 0.28}, diag3(0.03 * 0.03, 0.03 * 0.03, 0.03 * 0.03));
  const double det0 = det3(ekf.cov());
  UpdateResult r = ekf.update(obs.data(), beacons.data(), 4, mount, 9.21);
  EXPECT_EQ(r.n_used, 3);
  EXPECT_EQ(r.n_rejected, 1);
  EXPECT_EQ(r.status[2], ObsStatus::gated);
  EXPECT_GT(r.nis[2], 9.21);
  EXPECT_LT(std::hypot(ekf.pose().x - truth.x, ekf.pose().y - truth.y), 0.005);
  EXPECT_LT(std::fabs(ekf.pose().theta - truth.theta), 0.01);
  EXPECT_LT(det3(ekf.cov()), 1e-3 * det0);
  EXPECT_TRUE(is_valid_covariance(ekf.cov()));
  // Infinite gate: the outlier is used.
  Ekf ekf2({0.13, -0.02, 0.28}, diag3(0.03 * 0.03, 0.03 * 0.03, 0.03 * 0.03));
  r = ekf2.update(obs.data(), beacons.data(), 4, mount, std::numeric_limits<double>::infinity());
  EXPECT_EQ(r.n_used, 4);
}

TEST(Ekf, JointUpdateEqualsStackedBatchUpdate) {
  // The update of ekf.cpp (sequential with the linearisation fixed at the prior) must equal the
  // textbook stacked update K = P H^T (H P H^T + R)^-1 with mixed range-only / bearing-only / both.
  const std::vector<Vec2> lm{{2.0, 0.5}, {-1.0, 1.5}, {0.5, -2.0}};
  const Pose2 x0{0.1, 0.2, 0.4}, mount{0.1, 0.02, 0.1};
  Cov3 P0 = diag3(0.01, 0.02, 0.005);
  P0(0, 1) = P0(1, 0) = 0.004;
  P0(1, 2) = P0(2, 1) = -0.002;
  std::vector<Observation> obs{make_obs(2.0, 0.3, 0.02, 0.03), make_obs(1.9, kNaN, 0.05, 0.0),
                               make_obs(kNaN, -2.0, 0.0, 0.04)};
  obs[0].cov_range_bearing = 0.0001;
  obs[1].var_bearing = 1.0;
  obs[2].var_range = 1.0;
  Ekf ekf(x0, P0);
  UpdateResult r = ekf.update(obs.data(), lm.data(), 3, mount, std::numeric_limits<double>::infinity());
  ASSERT_EQ(r.n_used, 3);
  // Stacked reference: rows r0, b0, r1, b2.
  std::vector<double> H, nu;
  std::vector<double> R(16, 0.0);
  auto add = [&](const double* h, double v) { H.insert(H.end(), h, h + 3); nu.push_back(v); };
  PredictedObservation p0 = predict_observation(x0, mount, lm[0]), p1 = predict_observation(x0, mount, lm[1]),
                       p2 = predict_observation(x0, mount, lm[2]);
  add(p0.H_range, obs[0].range - p0.range);
  add(p0.H_bearing, wrap_angle(obs[0].bearing - p0.bearing));
  add(p1.H_range, obs[1].range - p1.range);
  add(p2.H_bearing, wrap_angle(obs[2].bearing - p2.bearing));
  R[0] = obs[0].var_range; R[1] = R[4] = obs[0].cov_range_bearing; R[5] = obs[0].var_bearing;
  R[10] = obs[1].var_range; R[15] = obs[2].var_bearing;
  const int m = 4;
  std::vector<double> S(m * m), PHt(3 * m);  // S = H P H^T + R, PHt = P H^T
  for (int i = 0; i < 3; ++i)
    for (int a = 0; a < m; ++a) {
      double v = 0;
      for (int j = 0; j < 3; ++j) v += P0(i, j) * H[a * 3 + j];
      PHt[i * m + a] = v;
    }
  for (int a = 0; a < m; ++a)
    for (int b = 0; b < m; ++b) {
      double v = R[a * m + b];
      for (int i = 0; i < 3; ++i) v += H[a * 3 + i] * PHt[i * m + b];
      S[a * m + b] = v;
    }
  // K^T = S^-1 (P H^T)^T  (S symmetric)
  std::vector<double> PHtT(m * 3);
  for (int i = 0; i < 3; ++i)
    for (int a = 0; a < m; ++a) PHtT[a * 3 + i] = PHt[i * m + a];
  const std::vector<double> KT = solve(S, PHtT, m, 3);
  double dx[3] = {0, 0, 0};
  for (int i = 0; i < 3; ++i)
    for (int a = 0; a < m; ++a) dx[i] += KT[a * 3 + i] * nu[a];
  EXPECT_NEAR(ekf.pose().x, x0.x + dx[0], 1e-12);
  EXPECT_NEAR(ekf.pose().y, x0.y + dx[1], 1e-12);
  EXPECT_NEAR(ekf.pose().theta, x0.theta + dx[2], 1e-12);
  // P+ = P - K H P
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double v = P0(i, j);
      for (int a = 0; a < m; ++a) v -= KT[a * 3 + i] * PHt[j * m + a];
      EXPECT_NEAR(ekf.cov()(i, j), v, 1e-12);
    }
}

TEST(Ekf, RangeOnlyAndBearingOnly) {
  const std::vector<Vec2> lm{{3, 0}, {0, 3}, {-3, 0}, {0, -3}};
  const Pose2 truth{0.2, 0.1, 0.5};
  std::vector<Observation> ranges, bearings;
  for (const Vec2& b : lm) {
    const PredictedObservation p = predict_observation(truth, {}, b);
    ranges.push_back(make_obs(p.range, kNaN, 0.01, 1.0));
    bearings.push_back(make_obs(kNaN, p.bearing, 1.0, 0.005));
  }
  Ekf a({0.25, 0.05, 0.5}, diag3(0.01, 0.01, 1e-8));
  UpdateResult r = a.update(ranges.data(), lm.data(), 4, {}, 9.21);
  EXPECT_EQ(r.n_used, 4);
  EXPECT_LT(std::hypot(a.pose().x - truth.x, a.pose().y - truth.y), 0.01);
  Ekf b({0.25, 0.05, 0.55}, diag3(0.01, 0.01, 0.01));
  r = b.update(bearings.data(), lm.data(), 4, {}, 9.21);
  EXPECT_EQ(r.n_used, 4);
  EXPECT_LT(std::hypot(b.pose().x - truth.x, b.pose().y - truth.y), 0.02);
  EXPECT_LT(std::fabs(b.pose().theta - truth.theta), 0.01);
}

TEST(ChiSquare, QuantilesMatchTables) {
  EXPECT_NEAR(chi2_quantile_upper(1, 0.05), 3.841459, 1e-5);
  EXPECT_NEAR(chi2_quantile_upper(2, 0.01), 9.210340, 1e-5);
  EXPECT_NEAR(chi2_quantile_upper(3, 0.05), 7.814728, 1e-5);
  EXPECT_NEAR(chi2_quantile_upper(4, 0.01), 13.276704, 1e-5);
  EXPECT_NEAR(chi2_quantile_upper(10, 0.05), 18.307038, 1e-5);
  EXPECT_NEAR(chi2_quantile_upper(150, 0.975), 117.98452, 1e-3);
  EXPECT_NEAR(chi2_survival(2, 9.21034), 0.01, 1e-7);
  ChiSquareGate g(9.21034);
  EXPECT_NEAR(g.threshold(1), 6.634897, 1e-4);
  EXPECT_NEAR(g.threshold(2), 9.21034, 0.0);
  EXPECT_THROW(ChiSquareGate(0.0), std::invalid_argument);
  EXPECT_TRUE(std::isinf(ChiSquareGate(std::numeric_limits<double>::infinity()).threshold(3)));
}

// Monte-Carlo consistency: a robot drives a loop with wheel-arc noise of variance k |d| per wheel,
// observes 4 beacons every 5th step with known noise; the NEES averaged over runs must stay inside its
// 95 % band (chi2(3 N) / N) at most steps, and the error must stay bounded.
TEST(Ekf, MonteCarloNeesConsistent) {
  const std::vector<Vec2> beacons{{-0.9, -0.65}, {0.9, -0.65}, {0.9, 0.65}, {-0.9, 0.65}};
  const Pose2 mount{0.05, 0.0, 0.0};
  const double b = 0.186, k = 2e-4, sr = 0.01, sb = 0.01;
  const OdometryNoise noise{k, k, 0.0};
  const int runs = 50, steps = 300;
  std::vector<double> nees(steps, 0.0);
  std::mt19937 rng(12345);
  std::normal_distribution<double> N01(0.0, 1.0);
  double max_err = 0.0;
  for (int run = 0; run < runs; ++run) {
    Pose2 truth{0.0, -0.3, 0.0};
    const Cov3 P0 = diag3(0.02 * 0.02, 0.02 * 0.02, 0.02 * 0.02);
    Ekf ekf({truth.x + 0.02 * N01(rng), truth.y + 0.02 * N01(rng), truth.theta + 0.02 * N01(rng)}, P0);
    for (int s = 0; s < steps; ++s) {
      const double dl = 0.008 + 0.002 * std::sin(0.03 * s), dr = 0.0105;  // true arcs: a wobbly circle
      truth = integrate_arcs(truth, dl, dr, b);
      const double ml = dl + std::sqrt(k * std::fabs(dl)) * N01(rng);
      const double mr = dr + std::sqrt(k * std::fabs(dr)) * N01(rng);
      ASSERT_TRUE(ekf.predict_arcs(ml, mr, b, noise));
      if (s % 5 == 4) {
        std::vector<Observation> obs;
        for (const Vec2& c : beacons) {
          const PredictedObservation p = predict_observation(truth, mount, c);
          obs.push_back(make_obs(p.range + sr * N01(rng), wrap_angle(p.bearing + sb * N01(rng)), sr, sb));
        }
        ekf.update(obs.data(), beacons.data(), 4, mount, 16.0);
      }
      const double e[3] = {ekf.pose().x - truth.x, ekf.pose().y - truth.y, wrap_angle(ekf.pose().theta - truth.theta)};
      max_err = std::max(max_err, std::hypot(e[0], e[1]));
      // NEES = e^T P^-1 e via a 3x3 solve.
      std::vector<double> A(ekf.cov().m, ekf.cov().m + 9), rhs(e, e + 3);
      const std::vector<double> y = solve(A, rhs, 3, 1);
      nees[s] += (e[0] * y[0] + e[1] * y[1] + e[2] * y[2]) / runs;
    }
  }
  const double lo = chi2_quantile_upper(3 * runs, 0.975) / runs, hi = chi2_quantile_upper(3 * runs, 0.025) / runs;
  int inside = 0;
  for (double v : nees) inside += (v >= lo && v <= hi);
  EXPECT_GE(inside, static_cast<int>(0.85 * steps)) << "band [" << lo << ", " << hi << "]";
  EXPECT_LT(max_err, 0.08);
}

// ------------------------------------------------------------------ the tracker's odometry prediction

TEST(PredictSegments, SegmentsHandComputed) {
  // straight along +x at 1 m/s, samples every second; a turn of 0.2 rad between t = 1 and 2
  const double t[] = {0.0, 1.0, 2.0, 3.0}, x[] = {0.0, 1.0, 2.0, 3.0}, y[] = {0, 0, 0, 0}, th[] = {0.0, 0.0, 0.2, 0.2};
  std::vector<OdometrySegment> seg;
  odometry_segments(t, x, y, th, 4, 0.5, 2.0, seg);
  ASSERT_EQ(seg.size(), 2u);  // knots 0.5, 1, 2 (t1 on a sample: no empty segment)
  EXPECT_DOUBLE_EQ(seg[0].dt, 0.5);
  EXPECT_DOUBLE_EQ(seg[0].dx, 0.5);
  EXPECT_DOUBLE_EQ(seg[0].dy, 0.0);
  EXPECT_DOUBLE_EQ(seg[0].dtheta, 0.0);
  EXPECT_DOUBLE_EQ(seg[0].spacing, 1.0);
  EXPECT_DOUBLE_EQ(seg[1].dt, 1.0);
  EXPECT_DOUBLE_EQ(seg[1].dx, 1.0);
  EXPECT_DOUBLE_EQ(seg[1].dtheta, 0.2);
  seg.clear();
  odometry_segments(t, x, y, th, 4, 2.0, 2.0, seg);
  EXPECT_TRUE(seg.empty());
  EXPECT_THROW(odometry_segments(t, x, y, th, 1, 0.0, 1.0, seg), std::invalid_argument);
}

TEST(PredictSegments, SystematicNoiseJumpAndGapHandComputed) {
  SegmentModel md;
  md.wheel = {1e-4, 1e-4, 0.0};
  md.systematic = 0.01;
  const Cov3 P0 = diag3(1e-4, 1e-4, 1e-3);
  // a straight metre facing +y: d = 1, dtheta = 0, a = pi/2 -> Q_sys = diag(0, (s d)^2, 0) (G's first column
  // is (cos a, sin a, 0) = (0, 1, 0), the turn term is 0)
  Ekf e(Pose2{0.0, 0.0, 0.5 * kPi}, P0), ref(Pose2{0.0, 0.0, 0.5 * kPi}, P0);
  const OdometrySegment straight{1.0, 1.0, 0.0, 0.0, 0.1};  // samples 0.1 s apart: no gap
  EXPECT_EQ(predict_segments(e, &straight, 1, md), 0);
  ref.predict_arcs(1.0, 1.0, md.wheel_base, md.wheel);
  EXPECT_NEAR(e.pose().x, ref.pose().x, 1e-15);
  EXPECT_NEAR(e.pose().y, 1.0, 1e-15);
  EXPECT_NEAR(e.cov()(1, 1), ref.cov()(1, 1) + 1e-4, 1e-15);
  EXPECT_NEAR(e.cov()(0, 0), ref.cov()(0, 0), 1e-15);
  EXPECT_NEAR(e.cov()(2, 2), ref.cov()(2, 2), 1e-15);
  // a jump (5 m in 1 s > max_speed): pose unchanged, only the random walk of dt
  Ekf j(Pose2{0.0, 0.0, 0.0}, P0);
  const OdometrySegment jump{1.0, 5.0, 0.0, 0.0, 1.0};
  EXPECT_EQ(predict_segments(j, &jump, 1, md), 1);
  EXPECT_EQ(j.pose().x, 0.0);
  EXPECT_NEAR(j.cov()(0, 0), 1e-4 + 0.01, 1e-15);
  EXPECT_NEAR(j.cov()(2, 2), 1e-3 + 0.09, 1e-15);
  // a gap (samples 2 s apart > max_gap) adds the random walk of the segment's dt on top
  Ekf g(Pose2{0.0, 0.0, 0.5 * kPi}, P0);
  const OdometrySegment gap{0.5, 1.0, 0.0, 0.0, 2.0};
  EXPECT_EQ(predict_segments(g, &gap, 1, md), 0);
  EXPECT_NEAR(g.cov()(0, 0), ref.cov()(0, 0) + 0.01 * 0.5, 1e-15);
  EXPECT_NEAR(g.cov()(1, 1), ref.cov()(1, 1) + 1e-4 + 0.01 * 0.5, 1e-15);
  EXPECT_NEAR(g.cov()(2, 2), ref.cov()(2, 2) + 0.09 * 0.5, 1e-15);
  md.systematic = -1.0;
  EXPECT_THROW(predict_segments(g, &gap, 1, md), std::invalid_argument);
}
