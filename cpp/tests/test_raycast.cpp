#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>
#include <vector>

#include "beaconloc/raycast.hpp"

using namespace beaconloc;

namespace {
const double kInf = std::numeric_limits<double>::infinity();
const double kS2 = std::sqrt(2.0);

double rc(double ux, double uy, Circle c) { return ray_circle(0.0, 0.0, ux, uy, c); }
double rs(double ux, double uy, Segment s) { return ray_segment(0.0, 0.0, ux, uy, s); }
}  // namespace

TEST(RayCircle, HandComputed) {
  EXPECT_DOUBLE_EQ(rc(1, 0, {5, 0, 1, 0}), 4.0);
  // Diagonal ray to a circle of radius sqrt 2 centred at (3, 3): 3 sqrt2 - sqrt2.
  EXPECT_NEAR(rc(1 / kS2, 1 / kS2, {3, 3, kS2, 0}), 2 * kS2, 1e-12);
  // Off-centre chord: circle (4, 0.6) r 1 -> t = 4 - sqrt(1 - 0.36) = 3.2.
  EXPECT_NEAR(rc(1, 0, {4, 0.6, 1, 0}), 3.2, 1e-12);
  EXPECT_EQ(rc(1, 0, {-5, 0, 1, 0}), kInf);  // behind
  EXPECT_EQ(rc(0, 1, {5, 0, 1, 0}), kInf);   // beside
}

TEST(RayCircle, GrazingIsAHitAtTheTangentPoint) {
  EXPECT_DOUBLE_EQ(rc(1, 0, {2, 1, 1, 0}), 2.0);
  EXPECT_DOUBLE_EQ(rc(1, 0, {2, -1, 1, 0}), 2.0);
  EXPECT_EQ(rc(1, 0, {2, 1.000001, 1, 0}), kInf);
  // Tangent from (0, 0) to a circle at (2, 0) of radius 1 at 30 deg: tangent length sqrt(3).
  const double a = kPi / 6;
  EXPECT_NEAR(rc(std::cos(a), std::sin(a), {2, 0, 1, 0}), std::sqrt(3.0), 1e-6);
}

TEST(RayCircle, OriginInsideOrOnIsBlocked) {
  EXPECT_EQ(rc(1, 0, {0.5, 0, 1, 0}), 0.0);
  EXPECT_EQ(rc(-1, 0, {0.5, 0, 1, 0}), 0.0);
  EXPECT_EQ(rc(1, 0, {1, 0, 1, 0}), 0.0);  // on the boundary
}

TEST(RaySegment, HandComputed) {
  EXPECT_DOUBLE_EQ(rs(1, 0, {2, -1, 2, 1, 0}), 2.0);
  EXPECT_NEAR(rs(1 / kS2, 1 / kS2, {0, 4, 4, 0, 0}), 2 * kS2, 1e-12);  // line x + y = 4
  EXPECT_EQ(rs(1, 0, {-2, -1, -2, 1, 0}), kInf);                        // behind
  EXPECT_EQ(rs(1, 0, {2, 0.5, 3, 1, 0}), kInf);                         // passes beside
}

TEST(RaySegment, EndPointsAreHits) {
  EXPECT_DOUBLE_EQ(rs(1, 0, {2, 0, 3, 1, 0}), 2.0);   // through the first end point
  EXPECT_DOUBLE_EQ(rs(1, 0, {3, -1, 3, 0, 0}), 3.0);  // through the second end point
  EXPECT_EQ(rs(1, 0, {3, 1e-6, 3, 1, 0}), kInf);      // just past an end point
}

TEST(RaySegment, ParallelAndCollinear) {
  EXPECT_EQ(rs(1, 0, {1, 1, 3, 1, 0}), kInf);           // parallel, off the line
  EXPECT_DOUBLE_EQ(rs(1, 0, {2, 0, 4, 0, 0}), 2.0);     // collinear ahead: nearer end
  EXPECT_DOUBLE_EQ(rs(1, 0, {4, 0, 2, 0, 0}), 2.0);     // same, reversed
  EXPECT_EQ(rs(1, 0, {-4, 0, -2, 0, 0}), kInf);         // collinear behind
  EXPECT_DOUBLE_EQ(rs(1, 0, {3, 0, 3, 0, 0}), 3.0);     // zero-length segment on the ray
  EXPECT_EQ(rs(1, 0, {3, 0.1, 3, 0.1, 0}), kInf);       // zero-length segment off the ray
}

TEST(RaySegment, OriginOnSegmentIsBlocked) {
  EXPECT_EQ(rs(1, 0, {-1, 0, 1, 0, 0}), 0.0);  // collinear through the origin
  EXPECT_EQ(rs(1, 0, {0, -1, 0, 1, 0}), 0.0);  // crossing the origin
  EXPECT_EQ(rs(0, 1, {0, 0, 1, 1, 0}), 0.0);   // origin at an end point
}

TEST(CastRay, OcclusionNearestWinsAndTags) {
  Scene s;
  s.circles = {{3, 0, 0.5, 7}};
  s.segments = {{5, -1, 5, 1, -1}};
  RayHit h = cast_ray(s, {0, 0, 0}, 0.0, 10.0);
  EXPECT_DOUBLE_EQ(h.range, 2.5);
  EXPECT_EQ(h.tag, 7);
  s.segments.push_back({2, -1, 2, 1, -2});
  h = cast_ray(s, {0, 0, 0}, 0.0, 10.0);
  EXPECT_DOUBLE_EQ(h.range, 2.0);
  EXPECT_EQ(h.tag, -2);
  // Tie: circles first, then segments, in input order.
  Scene tie;
  tie.segments = {{2, -1, 2, 1, 1}, {2, -2, 2, 2, 2}};
  EXPECT_EQ(cast_ray(tie, {0, 0, 0}, 0.0, 10.0).tag, 1);
  // Laser pose and ray angle compose: laser at (1, 1) facing +y, ray at -90 deg looks along +x.
  h = cast_ray(s, {1, 0, kPi / 2}, -kPi / 2, 10.0);
  EXPECT_NEAR(h.range, 1.0, 1e-12);
  EXPECT_EQ(h.tag, -2);
}

TEST(CastRay, RangeMax) {
  Scene s;
  s.circles = {{5, 0, 1, 3}};
  EXPECT_EQ(cast_ray(s, {0, 0, 0}, 0.0, 3.9).range, kInf);
  EXPECT_EQ(cast_ray(s, {0, 0, 0}, 0.0, 3.9).tag, kNoHitTag);
  EXPECT_DOUBLE_EQ(cast_ray(s, {0, 0, 0}, 0.0, 4.0).range, 4.0);  // at range_max: still a hit
  EXPECT_DOUBLE_EQ(cast_ray(s, {0, 0, 0}, 0.0, kInf).range, 4.0);
}

TEST(CastRay, InvalidInputThrows) {
  Scene s;
  s.circles = {{5, 0, 1, 3}};
  EXPECT_THROW(cast_ray(s, {NAN, 0, 0}, 0.0, 6.0), std::invalid_argument);
  EXPECT_THROW(cast_ray(s, {0, 0, 0}, INFINITY, 6.0), std::invalid_argument);
  EXPECT_THROW(cast_ray(s, {0, 0, 0}, 0.0, 0.0), std::invalid_argument);
  EXPECT_THROW(cast_ray(s, {0, 0, 0}, 0.0, NAN), std::invalid_argument);
  s.circles[0].r = -1;
  EXPECT_THROW(cast_ray(s, {0, 0, 0}, 0.0, 6.0), std::invalid_argument);
  s.circles.clear();
  s.segments = {{0, 0, NAN, 1, 0}};
  EXPECT_THROW(cast_ray(s, {0, 0, 0}, 0.0, 6.0), std::invalid_argument);
  Scene ok;
  std::vector<double> r(3);
  std::vector<int> t(3);
  EXPECT_THROW(cast_scan(ok, {0, 0, 0}, {0.0, 0.0, 3}, 6.0, r.data(), t.data()), std::invalid_argument);
  EXPECT_THROW(cast_scan(ok, {0, 0, 0}, {0.0, 0.1, -1}, 6.0, r.data(), t.data()), std::invalid_argument);
}

TEST(CastScan, SimTwoFanSeesABeaconBehindOnBothEndRays) {
  // SimTwo fan: ray i at -pi + i * 2 pi / 359; rays 0 and 359 both point backwards.
  Scene s;
  s.circles = {{-3, 0, 0.2, 0}, {3, 0, 0.2, 1}};
  const RayFan fan{-kPi, 2 * kPi / 359, 360};
  std::vector<double> r(360);
  std::vector<int> t(360);
  cast_scan(s, {0, 0, 0}, fan, 6.0, r.data(), t.data());
  EXPECT_NEAR(r[0], 2.8, 1e-12);
  EXPECT_NEAR(r[359], 2.8, 1e-12);
  EXPECT_EQ(t[0], 0);
  EXPECT_EQ(t[359], 0);
  // Straight ahead lies between rays 179 and 180 (angles -0.5 and +0.5 of a step).
  EXPECT_EQ(t[179], 1);
  EXPECT_EQ(t[180], 1);
  EXPECT_EQ(t[90], kNoHitTag);
  EXPECT_EQ(r[90], kInf);
}

TEST(CastScan, SensorInsideAnObjectIsBlockedEverywhere) {
  Scene s;
  s.circles = {{0.1, 0, 0.5, 4}, {3, 0, 0.2, 1}};
  const RayFan fan{-kPi, 2 * kPi / 90, 90};
  std::vector<double> r(90);
  std::vector<int> t(90);
  cast_scan(s, {0, 0, 0}, fan, 6.0, r.data(), t.data());
  for (int i = 0; i < 90; ++i) {
    EXPECT_EQ(r[i], 0.0);
    EXPECT_EQ(t[i], 4);
  }
  Scene w;
  w.segments = {{-1, 0, 1, 0, -1}};
  cast_scan(w, {0.5, 0, 1.0}, fan, 6.0, r.data(), t.data());
  for (int i = 0; i < 90; ++i) EXPECT_EQ(r[i], 0.0);
}

namespace {
Scene random_scene(std::mt19937& g) {
  std::uniform_real_distribution<double> U(-4.0, 4.0), R(0.02, 0.6);
  Scene s;
  for (int k = 0; k < 8; ++k) s.circles.push_back({U(g), U(g), R(g), k});
  for (int k = 0; k < 8; ++k) s.segments.push_back({U(g), U(g), U(g), U(g), -1 - k});
  return s;
}

void expect_fast_equals_general(const Scene& s, const Pose2& T, const RayFan& fan, double range_max) {
  std::vector<double> r(fan.n_rays);
  std::vector<int> t(fan.n_rays);
  cast_scan(s, T, fan, range_max, r.data(), t.data());
  for (int i = 0; i < fan.n_rays; ++i) {
    const RayHit h = cast_ray(s, T, fan.angle(i), range_max);
    if (std::isinf(h.range)) {
      EXPECT_TRUE(std::isinf(r[i])) << "ray " << i;
    } else {
      EXPECT_NEAR(r[i], h.range, 1e-9) << "ray " << i;
    }
    if (std::fabs(r[i] - h.range) > 1e-9 || t[i] != h.tag) {
      EXPECT_EQ(t[i], h.tag) << "ray " << i << " range " << r[i];
    }
  }
}
}  // namespace

TEST(CastScan, FastPathEqualsGeneralPathOnRandomScenes) {
  std::mt19937 g(12345);
  std::uniform_real_distribution<double> U(-4.0, 4.0), A(-kPi, kPi);
  const RayFan fans[] = {
      {-kPi, 2 * kPi / 359, 360},                  // SimTwo, full circle ending on the seam
      {-kPi, 2 * kPi / 720, 720},                  // YDLIDAR-like
      {-0.75 * kPi, 0.25 * kPi / 180, 1081},       // Hokuyo 270 deg partial fan
      {2.5, 0.01, 300},                            // partial fan starting beyond the seam
      {1.0, -2 * kPi / 400, 400},                  // clockwise full circle
      {0.3, -0.02, 100},                           // clockwise partial fan across the seam
      {-kPi, 2 * kPi / 200, 500},                  // more than one turn
      {100.0, 0.02, 200},                          // angle_min far outside (-pi, pi]
      {-50.0, -0.03, 300},
  };
  for (int trial = 0; trial < 30; ++trial) {
    const Scene s = random_scene(g);
    const Pose2 T{U(g), U(g), A(g)};
    for (const RayFan& fan : fans) expect_fast_equals_general(s, T, fan, trial % 3 == 0 ? 3.0 : 50.0);
  }
}

TEST(CastScans, BatchEqualsComposedSingleScans) {
  std::mt19937 g(7);
  const Scene s = random_scene(g);
  const RayFan fan{-kPi, 2 * kPi / 359, 360};
  const Pose2 T_base_laser{0.15, -0.02, 0.3};
  const std::vector<Pose2> poses = {{0, 0, 0}, {1, -1, 2.0}, {-2, 0.5, -3.0}};
  std::vector<double> R(poses.size() * 360), r(360);
  std::vector<int> Tg(poses.size() * 360), t(360);
  cast_scans(s, poses.data(), poses.size(), T_base_laser, fan, 6.0, R.data(), Tg.data());
  for (std::size_t k = 0; k < poses.size(); ++k) {
    cast_scan(s, poses[k] * T_base_laser, fan, 6.0, r.data(), t.data());
    for (int i = 0; i < 360; ++i) {
      EXPECT_EQ(R[k * 360 + i], r[i]);
      EXPECT_EQ(Tg[k * 360 + i], t[i]);
    }
  }
  // General path with per-ray poses equal to the same pose reproduces the scan.
  std::vector<Pose2> lp(360, poses[1] * T_base_laser);
  std::vector<double> ang(360), rr(360);
  std::vector<int> tt(360);
  for (int i = 0; i < 360; ++i) ang[i] = fan.angle(i);
  cast_rays(s, lp.data(), ang.data(), 360, 6.0, rr.data(), tt.data());
  for (int i = 0; i < 360; ++i) {
    if (std::isinf(rr[i])) {
      EXPECT_TRUE(std::isinf(R[360 + i]));
    } else {
      EXPECT_NEAR(rr[i], R[360 + i], 1e-9);
    }
  }
}

TEST(ApproxAtan2, ErrorBound) {
  double worst = 0.0;
  for (int k = 0; k < 200000; ++k) {
    const double a = -kPi + 2 * kPi * k / 200000.0;
    for (double rad : {1e-3, 1.0, 1e3}) {
      const double x = rad * std::cos(a), y = rad * std::sin(a);
      double e = std::fabs(detail::approx_atan2(y, x) - std::atan2(y, x));
      e = std::min(e, 2 * kPi - e);  // +-pi are the same direction
      worst = std::max(worst, e);
    }
  }
  EXPECT_LT(worst, 2e-5);
  EXPECT_EQ(detail::approx_atan2(0.0, 0.0), 0.0);
}
