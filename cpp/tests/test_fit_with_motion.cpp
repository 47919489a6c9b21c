// fit_with_motion (visibility.hpp): the joint fit of a pose and the body velocity during the sweep.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "beaconloc/beaconloc.hpp"

using namespace beaconloc;

namespace {

const std::vector<Beacon> kBeacons = {{1, 4.0, 2.0, 0.05}, {2, 1.0, 5.0, 0.05}, {3, -2.0, 1.0, 0.05},
                                      {4, 0.5, -2.5, 0.05}, {5, 3.5, -1.0, 0.05}};
const Pose2 kMount{0.1, 0.05, 0.02};  // the laser on the base

/// Noise-free observations of every beacon, beacon i at times[i] from the laser of
/// X o constant_velocity_pose(v, w, times[i]) o kMount.
std::vector<Observation> observe(const Pose2& X, double v, double w, const std::vector<double>& times) {
  std::vector<Observation> obs;
  for (size_t i = 0; i < kBeacons.size(); ++i) {
    const Pose2 L = X * constant_velocity_pose(v, w, times[i]) * kMount;
    const double dx = kBeacons[i].x - L.x, dy = kBeacons[i].y - L.y;
    Observation o;
    o.range = std::hypot(dx, dy);
    o.bearing = std::remainder(std::atan2(dy, dx) - L.theta, 2.0 * M_PI);
    o.var_range = 1e-4;        // 1 cm
    o.var_bearing = 1e-6;      // 1 mrad
    obs.push_back(o);
  }
  return obs;
}

}  // namespace

TEST(FitWithMotion, RecoversPoseAndVelocityOfASkewedScan) {
  const Pose2 X{1.0, 2.0, 0.3};
  const double v = 0.4, w = 0.6;
  const std::vector<double> times = {0.02, 0.05, 0.08, 0.11, 0.14};
  const auto obs = observe(X, v, w, times);
  ScanMotion m;
  m.obs = obs.data();
  m.times = times.data();
  m.n_obs = static_cast<int>(obs.size());
  m.time_increment = 1e-3;
  m.S_u[0] = 100.0;  // a loose prior N(0, 100 I): the scan determines u
  m.S_u[3] = 100.0;
  const std::vector<int> assign = {0, 1, 2, 3, 4};
  // started from the still pose's neighbourhood (2 cm, 10 mrad off)
  Pose2 pose;
  double u[2], cost;
  ASSERT_TRUE(fit_with_motion(Pose2{1.02, 1.98, 0.31}, assign, kBeacons.data(), 5, kMount, m, &pose, u, &cost));
  EXPECT_NEAR(pose.x, 1.0, 2e-4);
  EXPECT_NEAR(pose.y, 2.0, 2e-4);
  EXPECT_NEAR(pose.theta, 0.3, 1e-4);
  EXPECT_NEAR(u[0], 0.4, 5e-3);
  EXPECT_NEAR(u[1], 0.6, 2e-3);
  // exact observations: the cost is the prior's pull only, at most u^T S_u^-1 u = (0.16 + 0.36) / 100
  EXPECT_LT(cost, 0.0052);
  EXPECT_GE(cost, 0.0);
  // held at u0 = 0 (S_u = 0) the same scan fits much worse: the still model cannot explain the skew
  ScanMotion still = m;
  still.S_u[0] = still.S_u[3] = 0.0;
  Pose2 p0;
  double u0[2], c0;
  ASSERT_TRUE(fit_with_motion(Pose2{1.0, 2.0, 0.3}, assign, kBeacons.data(), 5, kMount, still, &p0, u0, &c0));
  EXPECT_EQ(u0[0], 0.0);
  EXPECT_EQ(u0[1], 0.0);
  EXPECT_GT(c0, 100.0 * cost);
}

TEST(FitWithMotion, AStillScanGivesTheStillFit) {
  const Pose2 X{-0.5, 0.7, -1.2};
  const std::vector<double> times = {0.01, 0.03, 0.06, 0.09, 0.12};
  const auto obs = observe(X, 0.0, 0.0, times);
  ScanMotion m;
  m.obs = obs.data();
  m.times = times.data();
  m.n_obs = static_cast<int>(obs.size());
  m.time_increment = 1e-3;
  m.S_u[0] = 0.25 / 3;  // --max-speed 0.5, --max-omega 1 (LocalizerSettings.unknown_velocity_cov)
  m.S_u[3] = 1.0 / 3;
  const std::vector<int> assign = {0, 1, -1, 3, 4};  // one detection unexplained
  Pose2 pose;
  double u[2], cost;
  ASSERT_TRUE(fit_with_motion(Pose2{-0.49, 0.71, -1.19}, assign, kBeacons.data(), 5, kMount, m, &pose, u, &cost));
  EXPECT_NEAR(pose.x, -0.5, 1e-6);
  EXPECT_NEAR(pose.y, 0.7, 1e-6);
  EXPECT_NEAR(pose.theta, -1.2, 1e-7);
  EXPECT_NEAR(u[0], 0.0, 1e-5);
  EXPECT_NEAR(u[1], 0.0, 1e-5);
  EXPECT_LT(cost, 1e-8);
  // fewer than two matches, or a beacon index beyond the map: no fit
  EXPECT_FALSE(fit_with_motion(X, {0, -1, -1, -1, -1}, kBeacons.data(), 5, kMount, m, &pose, u, &cost));
  EXPECT_FALSE(fit_with_motion(X, {0, 1, 7, -1, -1}, kBeacons.data(), 5, kMount, m, &pose, u, &cost));
}

TEST(SkewWidenedObservations, AddTwiceTheSkewShareAboutTheSweepsMiddle) {
  // one observation 2 m straight ahead of a laser at the base's centre, seen 0.05 s after the middle
  // of the sweep (times 0 and 0.1: tau = 0.05), the other at the middle; u ~ N(0, diag(sv^2, sw^2))
  std::vector<Observation> obs(2);
  obs[0].range = 2.0;
  obs[0].bearing = 0.0;
  obs[1].range = 1.0;
  obs[1].bearing = 1.0;
  const std::vector<double> times = {0.1, 0.0};
  ScanMotion m;
  m.obs = obs.data();
  m.times = times.data();
  m.n_obs = 2;
  m.time_increment = 1e-3;
  m.S_u[0] = 0.09;  // sv = 0.3 m/s
  m.S_u[3] = 0.25;  // sw = 0.5 rad/s
  std::vector<Observation> out;
  skew_widened_observations(m, Pose2{0, 0, 0}, out);
  ASSERT_EQ(out.size(), 2u);
  // t = 0.05: the range shrinks by v t (dr/dv = -t), the bearing turns by -omega t (db/dw = -t):
  // var_range += 2 t^2 sv^2 = 2 * 0.0025 * 0.09, var_bearing += 2 t^2 sw^2 = 2 * 0.0025 * 0.25
  EXPECT_NEAR(out[0].var_range, 1e-4 + 2 * 0.0025 * 0.09, 1e-12);
  EXPECT_NEAR(out[0].var_bearing, 1e-4 + 2 * 0.0025 * 0.25, 1e-12);
  EXPECT_NEAR(out[0].cov_range_bearing, 0.0, 1e-12);
  // t = -0.05 for the other (times below the middle skew the other way, by the same share)
  // its range changes by -cos(1) v t, its bearing by (sin(1) v t) / 1 - omega t
  const double t = -0.05, c = std::cos(1.0), s = std::sin(1.0);
  EXPECT_NEAR(out[1].var_range, 1e-4 + 2 * c * c * t * t * 0.09, 1e-12);
  EXPECT_NEAR(out[1].var_bearing, 1e-4 + 2 * (s * s * t * t * 0.09 + t * t * 0.25), 1e-12);
  EXPECT_NEAR(out[1].cov_range_bearing, 2 * (-c * t) * (s * t) * 0.09, 1e-12);
  EXPECT_EQ(out[1].range, 1.0);  // the observations themselves are not moved
}
