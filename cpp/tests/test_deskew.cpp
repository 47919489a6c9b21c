// Tests of scan deskew (deskew.hpp): a static scene scanned by a moving robot, deskewed, must equal the
// scene scanned from the stamp pose.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

#include "beaconloc/deskew.hpp"
#include "beaconloc/odometry.hpp"

using namespace beaconloc;

namespace {
const double kNaN = std::numeric_limits<double>::quiet_NaN();

// The scene: a room [-2, 2] x [-1.5, 1.5] and a cylinder of radius 0.2 at (1, 0.5).
double raycast(const Pose2& T_map_laser, double angle) {
  const double a = T_map_laser.theta + angle;
  const double ux = std::cos(a), uy = std::sin(a), ox = T_map_laser.x, oy = T_map_laser.y;
  double best = std::numeric_limits<double>::infinity();
  const double cx = 1.0 - ox, cy = 0.5 - oy, R = 0.2;
  const double b = ux * cx + uy * cy, disc = b * b - (cx * cx + cy * cy - R * R);
  if (disc >= 0 && b - std::sqrt(disc) > 0) best = b - std::sqrt(disc);
  for (double X : {-2.0, 2.0})
    if (std::fabs(ux) > 1e-12) {
      const double t = (X - ox) / ux;
      if (t > 0 && std::fabs(oy + t * uy) <= 1.5) best = std::min(best, t);
    }
  for (double Y : {-1.5, 1.5})
    if (std::fabs(uy) > 1e-12) {
      const double t = (Y - oy) / uy;
      if (t > 0 && std::fabs(ox + t * ux) <= 2.0) best = std::min(best, t);
    }
  return best;
}

// Distance of a map point to the scene's surfaces.
double scene_distance(const Vec2& p) {
  const double dc = std::fabs(std::hypot(p.x - 1.0, p.y - 0.5) - 0.2);
  const double dw = std::min(std::fabs(std::fabs(p.x) - 2.0), std::fabs(std::fabs(p.y) - 1.5));
  return std::min(dc, dw);
}
}  // namespace

TEST(Deskew, ConstantVelocityPoseHandComputed) {
  Pose2 p = constant_velocity_pose(1.0, 0.0, 0.5);
  EXPECT_NEAR(p.x, 0.5, 1e-15);
  EXPECT_NEAR(p.y, 0.0, 1e-15);
  p = constant_velocity_pose(0.0, 1.0, 0.3);  // turn on the spot
  EXPECT_NEAR(std::hypot(p.x, p.y), 0.0, 1e-15);
  EXPECT_NEAR(p.theta, 0.3, 1e-15);
  p = constant_velocity_pose(1.0, 1.0, kPi / 2);  // quarter of the unit circle centred at (0, 1)
  EXPECT_NEAR(p.x, 1.0, 1e-12);
  EXPECT_NEAR(p.y, 1.0, 1e-12);
  EXPECT_NEAR(p.theta, kPi / 2, 1e-12);
  p = constant_velocity_pose(1.0, 1e-9, -2.0);  // backwards in time, almost straight
  EXPECT_NEAR(p.x, -2.0, 1e-9);
  EXPECT_NEAR(p.y, 2e-9, 1e-12);
}

TEST(Deskew, MovingRobotScanEqualsScanFromStampPose) {
  const Pose2 T_map_stamp{0.3, -0.2, 0.4}, mount{0.1, 0.05, 0.3};
  const double v = 0.5, w = 1.2, period = 0.1;
  const int n = 360;
  std::vector<double> r(n), a(n), t(n), r2(n), a2(n);
  for (int i = 0; i < n; ++i) {
    a[i] = -kPi + i * 2 * kPi / n;
    t[i] = i * period / n;
    const Pose2 T_map_laser = T_map_stamp * constant_velocity_pose(v, w, t[i]) * mount;
    r[i] = raycast(T_map_laser, a[i]);
  }
  r[17] = kNaN;  // a missing return
  deskew_scan(r.data(), a.data(), t.data(), n, v, w, mount, r2.data(), a2.data());
  const Pose2 T_map_laser0 = T_map_stamp * mount;
  double max_raw = 0.0;
  for (int i = 0; i < n; ++i) {
    if (i == 17) {
      EXPECT_TRUE(std::isnan(r2[i]));
      continue;
    }
    EXPECT_NEAR(r2[i], raycast(T_map_laser0, a2[i]), 1e-9) << "ray " << i;
    EXPECT_LE(std::fabs(a2[i]), kPi);
    max_raw = std::max(max_raw, std::fabs(r[i] - raycast(T_map_laser0, a[i])));
  }
  EXPECT_GT(max_raw, 0.02) << "the raw scan is visibly skewed (the test is not vacuous)";
}

TEST(Deskew, PerRayPosesAnyMotion) {
  // Accelerating, turning-faster motion integrated numerically: per-ray poses relative to the stamp.
  const Pose2 T_map_stamp{-0.5, 0.4, -2.0}, mount{-0.05, 0.0, kPi};
  const int n = 200;
  std::vector<double> r(n), a(n), r2(n), a2(n);
  std::vector<Pose2> T_s_i(n);
  Pose2 T{0, 0, 0};
  const double dt = 0.15 / n;
  for (int i = 0; i < n; ++i) {
    T_s_i[i] = T;
    a[i] = 0.75 * kPi - i * 1.5 * kPi / n;  // a clockwise partial fan
    r[i] = raycast(T_map_stamp * T * mount, a[i]);
    const double ti = i * dt;
    T = integrate_velocity(T, 0.3 + 4.0 * ti, 0.5 + 10.0 * ti, dt);
  }
  deskew_scan_poses(r.data(), a.data(), n, T_s_i.data(), mount, r2.data(), a2.data());
  // Every deskewed return lies on the scene as seen from the stamp laser pose; where the stamp view is not
  // occluded (the cylinder can hide a wall point the moving laser saw) it is also that view's first hit.
  const Pose2 T_map_laser0 = T_map_stamp * mount;
  int unoccluded = 0;
  for (int i = 0; i < n; ++i) {
    const Vec2 p = T_map_laser0.apply({r2[i] * std::cos(a2[i]), r2[i] * std::sin(a2[i])});
    EXPECT_LT(scene_distance(p), 1e-9) << "ray " << i;
    const double hit = raycast(T_map_laser0, a2[i]);
    EXPECT_LE(hit, r2[i] + 1e-9);
    if (std::fabs(hit - r2[i]) < 1e-9) ++unoccluded;
  }
  EXPECT_GT(unoccluded, n * 9 / 10);
  // In place (aliasing) gives the same.
  deskew_scan_poses(r.data(), a.data(), n, T_s_i.data(), mount, r.data(), a.data());
  for (int i = 0; i < n; ++i) EXPECT_DOUBLE_EQ(r[i], r2[i]);
}

TEST(Deskew, ZeroMotionIsIdentityAndBadInput) {
  std::vector<double> r{1.0, 2.0, kNaN, -1.0, 3.0}, a{0.1, 1.0, 2.0, 2.5, -3.0}, t{0, 0.01, 0.02, 0.03, 0.04};
  std::vector<double> r2(5), a2(5);
  deskew_scan(r.data(), a.data(), t.data(), 5, 0.0, 0.0, {0.1, 0.2, 0.3}, r2.data(), a2.data());
  for (int i : {0, 1, 4}) {
    EXPECT_NEAR(r2[i], r[i], 1e-12);
    EXPECT_NEAR(a2[i], a[i], 1e-12);
  }
  EXPECT_TRUE(std::isnan(r2[2]));
  EXPECT_TRUE(std::isnan(r2[3]));  // negative range = not a return
  t[4] = kNaN;
  deskew_scan(r.data(), a.data(), t.data(), 5, 0.5, 0.0, {}, r2.data(), a2.data());
  EXPECT_TRUE(std::isnan(r2[4]));
  EXPECT_THROW(deskew_scan(r.data(), a.data(), t.data(), 5, kNaN, 0.0, {}, r2.data(), a2.data()),
               std::invalid_argument);
  std::vector<Pose2> poses(5);
  poses[1] = {kNaN, 0, 0};
  deskew_scan_poses(r.data(), a.data(), 5, poses.data(), {}, r2.data(), a2.data());
  EXPECT_NEAR(r2[0], 1.0, 1e-12);
  EXPECT_TRUE(std::isnan(r2[1]));
}

TEST(Deskew, ObservationMovedWithCovariance) {
  // The robot drives 0.2 m straight ahead between the stamp and the observation: a beacon seen at
  // range 1 straight ahead is, from the stamp laser, at range 1.2 straight ahead; its bearing variance
  // shrinks by (1 / 1.2)^2 (same lateral error at a longer range), the range variance is unchanged.
  Observation o;
  o.range = 1.0;
  o.bearing = 0.0;
  o.var_range = 1e-4;
  o.var_bearing = 4e-4;
  o.cov_range_bearing = 0.0;
  o.time_offset = 0.1;
  ASSERT_TRUE(deskew_observation(&o, constant_velocity_pose(2.0, 0.0, 0.1), {}));
  EXPECT_NEAR(o.range, 1.2, 1e-12);
  EXPECT_NEAR(o.bearing, 0.0, 1e-12);
  EXPECT_NEAR(o.var_range, 1e-4, 1e-15);
  EXPECT_NEAR(o.var_bearing, 4e-4 / 1.44, 1e-15);
  EXPECT_EQ(o.time_offset, 0.0);
  // With a mounting and a turn, the moved observation points at the same map point.
  const Pose2 mount{0.1, -0.05, 0.4}, T_s_o = constant_velocity_pose(0.5, 1.0, 0.08);
  Observation p;
  p.range = 1.3;
  p.bearing = -0.7;
  const Vec2 map_pt = (T_s_o * mount).apply({1.3 * std::cos(-0.7), 1.3 * std::sin(-0.7)});
  ASSERT_TRUE(deskew_observation(&p, T_s_o, mount));
  const Vec2 back = mount.apply({p.range * std::cos(p.bearing), p.range * std::sin(p.bearing)});
  EXPECT_NEAR(back.x, map_pt.x, 1e-12);
  EXPECT_NEAR(back.y, map_pt.y, 1e-12);
  EXPECT_GT(p.var_range * p.var_bearing - p.cov_range_bearing * p.cov_range_bearing, 0.0);
  Observation q;
  q.range = kNaN;  // bearing only: cannot be moved
  EXPECT_FALSE(deskew_observation(&q, T_s_o, mount));
}
