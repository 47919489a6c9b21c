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

// ------------------------------------------------------------------ the tracker's deskew (pose track, refit)

TEST(PoseTrack, WrapHalfOpenMatchesPythonModulo) {
  EXPECT_DOUBLE_EQ(wrap_half_open(0.5), 0.5);
  EXPECT_DOUBLE_EQ(wrap_half_open(kPi), -kPi);   // [-pi, pi): +pi maps to -pi
  EXPECT_DOUBLE_EQ(wrap_half_open(-kPi), -kPi);
  EXPECT_NEAR(wrap_half_open(1.5 * kPi), -0.5 * kPi, 1e-15);
  EXPECT_NEAR(wrap_half_open(-7.0), -7.0 + 2 * kPi, 1e-15);
  EXPECT_TRUE(std::isnan(wrap_half_open(kNaN)));
}

TEST(PoseTrack, InterpolationHandComputedHeldAtEnds) {
  const double t[] = {0.0, 1.0, 2.0}, x[] = {0.0, 1.0, 3.0}, y[] = {0.0, -1.0, -1.0}, th[] = {0.0, 0.5, 4.0};
  const double q[] = {0.5, 1.5, 1.0, -1.0, 5.0, 2.0, kNaN};
  Pose2 P[7];
  interpolate_pose_track(t, x, y, th, 3, q, 7, P);
  EXPECT_DOUBLE_EQ(P[0].x, 0.5);
  EXPECT_DOUBLE_EQ(P[0].y, -0.5);
  EXPECT_DOUBLE_EQ(P[0].theta, 0.25);
  EXPECT_DOUBLE_EQ(P[1].x, 2.0);
  EXPECT_DOUBLE_EQ(P[1].theta, 2.25);  // not wrapped: the track's heading is unwrapped
  EXPECT_DOUBLE_EQ(P[2].x, 1.0);       // on a sample
  EXPECT_DOUBLE_EQ(P[3].x, 0.0);       // before the first: held
  EXPECT_DOUBLE_EQ(P[4].x, 3.0);       // after the last: held
  EXPECT_DOUBLE_EQ(P[4].theta, 4.0);
  EXPECT_DOUBLE_EQ(P[5].y, -1.0);
  EXPECT_TRUE(std::isnan(P[6].x) && std::isnan(P[6].theta));
  EXPECT_THROW(interpolate_pose_track(t, x, y, th, 0, q, 1, P), std::invalid_argument);
}

TEST(PoseTrack, RelativeToStampHandComputed) {
  // the base drives +y while facing +y: at the stamp (t = 0) pose (1, 1, pi/2), at t = 1 (1, 2, pi/2 + 0.2)
  const double t[] = {0.0, 1.0}, x[] = {1.0, 1.0}, y[] = {1.0, 2.0}, th[] = {0.5 * kPi, 0.5 * kPi + 0.2};
  const double times[] = {1.0, 0.5, 0.0};
  Pose2 P[3];
  relative_pose_track(t, x, y, th, 2, 0.0, times, 3, P);
  EXPECT_NEAR(P[0].x, 1.0, 1e-15);   // one metre ahead in the stamp base frame
  EXPECT_NEAR(P[0].y, 0.0, 1e-15);
  EXPECT_NEAR(P[0].theta, 0.2, 1e-15);
  EXPECT_NEAR(P[1].x, 0.5, 1e-15);
  EXPECT_NEAR(P[1].theta, 0.1, 1e-15);
  EXPECT_NEAR(P[2].x, 0.0, 1e-15);
  EXPECT_NEAR(P[2].theta, 0.0, 1e-15);
}

namespace {
// A 360-ray full-circle sweep of one cylinder (radius 0.05 m) by a laser mounted at T_base_laser on a base
// moving at constant (v, omega) from T_map_base0; ray i at t_i = i dt.
struct MovingSweep {
  int n = 360;
  double angle_min = -kPi, inc = 2 * kPi / 360, dt = 0.1 / 360;
  double v = 0.5, omega = 1.0;
  Pose2 T_map_base0{0.2, -0.1, 0.3}, T_base_laser{0.05, 0.0, kPi};
  Vec2 c_map{1.0, 0.4};
  double R = 0.05;
  std::vector<double> ranges, angles;
  std::vector<Pose2> rel;  // T_basestamp_baseray

  /// The beacon at (range r, angle phi) in the laser frame at the stamp.
  MovingSweep(double r, double phi, double v_, double omega_) : v(v_), omega(omega_) {
    c_map = (T_map_base0 * T_base_laser).apply({r * std::cos(phi), r * std::sin(phi)});
    build();
  }
  void build() {
    for (int i = 0; i < n; ++i) {
      const Pose2 T = constant_velocity_pose(v, omega, i * dt);
      rel.push_back(T);
      const Pose2 L = T_map_base0 * T * T_base_laser;
      const double a = angle_min + inc * i;
      angles.push_back(a);
      const double ux = std::cos(L.theta + a), uy = std::sin(L.theta + a);
      const double cx = c_map.x - L.x, cy = c_map.y - L.y;
      const double b = ux * cx + uy * cy, disc = b * b - (cx * cx + cy * cy - R * R);
      ranges.push_back(disc >= 0 && b - std::sqrt(disc) > 0 ? b - std::sqrt(disc) : kNaN);
    }
  }
  /// The beacon centre in the laser frame at the stamp.
  Vec2 truth() const { return (T_map_base0 * T_base_laser).inverse().apply(c_map); }
};

void expect_refit_on_truth(const MovingSweep& s, bool expect_seam, double min_raw_error) {
  DetectorConfig cfg;
  const std::vector<Detection> raw =
      detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, s.n, true, cfg);
  ASSERT_EQ(raw.size(), 1u);
  EXPECT_EQ(raw[0].first_ray > raw[0].last_ray, expect_seam);
  Observation o;
  ASSERT_TRUE(refit_deskewed(s.ranges.data(), nullptr, s.n, s.angle_min, s.inc, s.rel.data(), s.T_base_laser, cfg,
                             raw[0].first_ray, raw[0].last_ray, &o));
  const Vec2 c = s.truth();
  const double r = std::hypot(c.x, c.y), phi = std::atan2(c.y, c.x);
  EXPECT_NEAR(o.range, r, 1e-3);                       // noise-free rays: the fit is exact to ~0.1 mm
  EXPECT_NEAR(wrap_angle(o.bearing - phi), 0.0, 1e-3);
  EXPECT_GE(o.bearing, -kPi);
  EXPECT_LT(o.bearing, kPi);
  EXPECT_GT(o.var_range, 0.0);
  EXPECT_GT(o.var_bearing, 0.0);
  EXPECT_EQ(o.time_offset, 0.0);
  // the raw (skewed) detection, seen from the base at the time of its rays, is centimetres off
  const double raw_err = std::hypot(raw[0].obs.range * std::cos(raw[0].obs.bearing) - c.x,
                                    raw[0].obs.range * std::sin(raw[0].obs.bearing) - c.y);
  EXPECT_GT(raw_err, min_raw_error);
}
}  // namespace

TEST(Refit, MovingRobotBeaconRefittedAtTheStamp) {
  // seen at laser angle 2 rad: ray ~295, 0.08 s after the stamp, the base 4 cm further
  expect_refit_on_truth(MovingSweep(0.8, 2.0, 0.5, 1.0), false, 0.01);
}

TEST(Refit, RunAcrossTheSeam) {
  // at laser angle pi = -pi: its rays are the last and the first of the sweep (first_ray > last_ray), measured
  // 0.1 s apart; slow enough (1 cm over the sweep) for the raw scan to join them into one run. Turning
  // clockwise, against the scan: the deskewed end of the sweep stays before its start
  expect_refit_on_truth(MovingSweep(0.8, kPi, 0.1, -0.2), true, 0.002);
}

TEST(Refit, SeamOverlapIsNotMonotonic) {
  // turning counter-clockwise, with the scan: the last rays, deskewed by the turn over the sweep, land past
  // the first ones - the run is not monotonic and is left to the fallback
  MovingSweep s(0.8, kPi, 0.1, 0.2);
  DetectorConfig cfg;
  const std::vector<Detection> raw = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, s.n, true, cfg);
  ASSERT_EQ(raw.size(), 1u);
  ASSERT_GT(raw[0].first_ray, raw[0].last_ray);
  Observation o;
  EXPECT_FALSE(refit_deskewed(s.ranges.data(), nullptr, s.n, s.angle_min, s.inc, s.rel.data(), s.T_base_laser, cfg,
                              raw[0].first_ray, raw[0].last_ray, &o));
}

TEST(Refit, NonFinitePoseNonMonotonicAndBadRays) {
  MovingSweep s(0.8, 2.0, 0.5, 1.0);
  DetectorConfig cfg;
  const std::vector<Detection> raw = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, s.n, true, cfg);
  ASSERT_EQ(raw.size(), 1u);
  const int f = raw[0].first_ray, l = raw[0].last_ray;
  Observation o;
  o.range = 123.0;
  std::vector<Pose2> rel = s.rel;
  rel[(f + l) / 2] = {kNaN, 0.0, 0.0};
  EXPECT_FALSE(refit_deskewed(s.ranges.data(), nullptr, s.n, s.angle_min, s.inc, rel.data(), s.T_base_laser, cfg, f,
                              l, &o));
  EXPECT_EQ(o.range, 123.0);  // untouched
  rel = s.rel;
  for (int k = f; k <= l; ++k) rel[k].theta += (k % 2 ? 0.05 : -0.05);  // rays turned back and forth: not monotonic
  EXPECT_FALSE(refit_deskewed(s.ranges.data(), nullptr, s.n, s.angle_min, s.inc, rel.data(), s.T_base_laser, cfg, f,
                              l, &o));
  EXPECT_THROW(refit_deskewed(s.ranges.data(), nullptr, s.n, s.angle_min, s.inc, s.rel.data(), s.T_base_laser, cfg,
                              -1, l, &o),
               std::invalid_argument);
  EXPECT_THROW(refit_deskewed(s.ranges.data(), nullptr, s.n, s.angle_min, s.inc, s.rel.data(), s.T_base_laser, cfg,
                              f, s.n, &o),
               std::invalid_argument);
  // a run of no returns holds no beacon
  std::vector<double> none(s.n, kNaN);
  EXPECT_FALSE(refit_deskewed(none.data(), nullptr, s.n, s.angle_min, s.inc, s.rel.data(), s.T_base_laser, cfg, f, l,
                              &o));
  // an intensity-gated detector without intensities: the detector's own error
  cfg.min_intensity = 10.0;
  EXPECT_THROW(refit_deskewed(s.ranges.data(), nullptr, s.n, s.angle_min, s.inc, s.rel.data(), s.T_base_laser, cfg,
                              f, l, &o),
               std::invalid_argument);
}
