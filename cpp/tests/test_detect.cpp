#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>
#include <stdexcept>
#include <vector>

#include "beaconloc/detect.hpp"
using namespace beaconloc;

namespace {
const double kNan = std::numeric_limits<double>::quiet_NaN();

struct Circle { double x, y, R; };
struct Segment { double x1, y1, x2, y2; };

/// Near intersection of the ray at angle a from the origin with the circle, NaN if none.
double ray_circle(double a, const Circle& c) {
  const double ux = std::cos(a), uy = std::sin(a);
  const double p = ux * c.x + uy * c.y, d = p * p - (c.x * c.x + c.y * c.y) + c.R * c.R;
  if (d < 0) return kNan;
  const double t = p - std::sqrt(d);
  return t > 0 ? t : kNan;
}

double ray_segment(double a, const Segment& s) {
  const double ux = std::cos(a), uy = std::sin(a);
  const double ex = s.x2 - s.x1, ey = s.y2 - s.y1;
  const double den = ux * (-ey) - uy * (-ex);
  if (std::fabs(den) < 1e-15) return kNan;
  const double t = (s.x1 * (-ey) - s.y1 * (-ex)) / den;
  const double v = (ux * s.y1 - uy * s.x1) / den;  // parameter along the segment
  return (t > 0 && v >= 0 && v <= 1) ? t : kNan;
}

struct Scene {
  std::vector<Circle> circles;
  std::vector<Segment> segments;
  std::vector<double> angles, ranges;
  void cast() {
    ranges.assign(angles.size(), kNan);
    for (size_t i = 0; i < angles.size(); ++i) {
      double best = kNan;
      for (auto& c : circles) { double t = ray_circle(angles[i], c); if (t < best || std::isnan(best)) best = t; }
      for (auto& s : segments) { double t = ray_segment(angles[i], s); if (t < best || std::isnan(best)) best = t; }
      ranges[i] = best;
    }
  }
};

std::vector<double> simtwo_angles() {
  std::vector<double> a(360);
  for (int i = 0; i < 360; ++i) a[i] = -kPi + i * 2 * kPi / 359.0;
  return a;
}
}  // namespace

TEST(Detect, NormalizeRanges) {
  const double inf = std::numeric_limits<double>::infinity();
  std::vector<double> in{1.0, kNan, inf, -inf, 0.0, -1.0, 0.01, 7.0, 65.533, 6.0, 0.1};
  std::vector<double> out(in.size());
  normalize_ranges(in.data(), static_cast<int>(in.size()), 0.1, 6.0, out.data());
  EXPECT_EQ(out[0], 1.0);
  for (int i : {1, 2, 3, 4, 5, 6, 7, 8}) EXPECT_TRUE(std::isnan(out[i])) << i;
  EXPECT_EQ(out[9], 6.0);   // range_max itself is a return
  EXPECT_EQ(out[10], 0.1);  // range_min itself is a return
  // No upper limit: only the Hokuyo codes and non-finite values are cut.
  normalize_ranges(in.data(), static_cast<int>(in.size()), 0.0, inf, out.data());
  EXPECT_EQ(out[7], 7.0);
  EXPECT_TRUE(std::isnan(out[8]));
  EXPECT_TRUE(std::isnan(out[2]));
}

TEST(Detect, NoiseFreeCentreAtSeveralRanges) {
  DetectorConfig cfg;
  cfg.bias_correction = false;  // the plain fit: exact on noise-free rays
  for (double r : {0.2, 0.5, 1.0, 2.0}) {
    for (double b : {-2.5, -0.3, 0.0, 0.77, 2.0}) {
      Scene s;
      s.angles = simtwo_angles();
      s.circles = {{r * std::cos(b), r * std::sin(b), 0.05}};
      s.cast();
      auto dets = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, 360, true, cfg);
      ASSERT_EQ(dets.size(), 1u) << r << " " << b;
      EXPECT_NEAR(dets[0].x, s.circles[0].x, 1e-4);
      EXPECT_NEAR(dets[0].y, s.circles[0].y, 1e-4);
      EXPECT_NEAR(dets[0].obs.range, r, 1e-4);
      EXPECT_NEAR(wrap_angle(dets[0].obs.bearing - b), 0.0, 1e-4);
      EXPECT_LT(dets[0].rms_residual, 1e-3);
      EXPECT_GT(dets[0].obs.var_range, 0.0);
      EXPECT_GT(dets[0].obs.var_bearing, 0.0);
    }
  }
}

TEST(Detect, WrapAroundJoinsIntoOneDetection) {
  Scene s;
  s.angles = simtwo_angles();
  s.circles = {{-1.0, 0.004, 0.05}};  // straddles rays 359 / 0, both pointing backwards
  s.cast();
  ASSERT_FALSE(std::isnan(s.ranges[0]));
  ASSERT_FALSE(std::isnan(s.ranges[359]));
  DetectorConfig cfg;
  cfg.bias_correction = false;  // the plain fit: exact on noise-free rays
  auto dets = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, 360, true, cfg);
  ASSERT_EQ(dets.size(), 1u);
  EXPECT_GT(dets[0].first_ray, dets[0].last_ray);
  EXPECT_NEAR(std::fabs(dets[0].obs.bearing), kPi - 0.004, 1e-4);
  EXPECT_NEAR(dets[0].obs.range, std::hypot(1.0, 0.004), 1e-4);
  // Without the seam: two partial runs, each bordered by the fan's edge.
  auto split = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, 360, false, cfg);
  EXPECT_GE(split.size(), 1u);
  for (auto& d : split) EXPECT_TRUE(d.occluded);
}

TEST(Detect, RejectsWallsBoxesBigCylindersAndStrayPoints) {
  Scene s;
  s.angles = simtwo_angles();
  s.circles = {{1.0, 0.0, 0.05}, {0.0, 1.0, 0.15}};
  s.segments = {{-1.2, -1.0, 1.2, -1.0},                  // wall
                {-1.0, 0.25, -1.0, 0.5}};                // box face 0.25 m
  s.cast();
  s.ranges[300] = 0.7;  // stray point
  DetectorConfig cfg;
  cfg.bias_correction = false;  // the plain fit: exact on noise-free rays
  auto dets = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, 360, true, cfg);
  ASSERT_EQ(dets.size(), 1u);
  EXPECT_NEAR(dets[0].x, 1.0, 1e-4);
  EXPECT_NEAR(dets[0].y, 0.0, 1e-4);
}

TEST(Detect, IntensityGate) {
  Scene s;
  s.angles = simtwo_angles();
  s.circles = {{1.0, 0.0, 0.05}, {0.0, 1.0, 0.05}};
  s.cast();
  std::vector<double> inten(360, 800.0);
  for (int i = 0; i < 360; ++i)
    if (!std::isnan(s.ranges[i]) && std::fabs(s.angles[i]) < 0.3) inten[i] = 9000.0;
  DetectorConfig cfg;
  cfg.bias_correction = false;  // the plain fit: exact on noise-free rays
  cfg.min_intensity = 3000.0;
  auto dets = detect_beacons(s.ranges.data(), s.angles.data(), inten.data(), nullptr, 360, true, cfg);
  ASSERT_EQ(dets.size(), 1u);
  EXPECT_NEAR(dets[0].x, 1.0, 1e-4);
  EXPECT_NEAR(dets[0].mean_intensity, 9000.0, 1e-9);
  EXPECT_THROW(detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, 360, true, cfg),
               std::invalid_argument);
}

TEST(Detect, MonteCarloUnbiasedAndCovarianceMatches) {
  // Worst case seen over ray phases: the across-beam std ~20 % above Sigma_c (1 m, bearing 0.6435).
  for (double r : {0.6, 1.0})
  for (double b : {0.0, 0.3, 0.6435}) {
    Scene s;
    s.angles = simtwo_angles();
    s.circles = {{r * std::cos(b), r * std::sin(b), 0.05}};
    s.cast();
    DetectorConfig cfg;
    cfg.noise = RangeNoise{0.005, 0, 0, 0};
    std::mt19937 rng(7);
    std::normal_distribution<double> n01(0.0, 1.0);
    const int trials = 2000;
    std::vector<double> noisy(360);
    double sa = 0, sc = 0, saa = 0, scc = 0, pa = 0, pc = 0, bias_mean_range = 0;
    int got = 0;
    for (int t = 0; t < trials; ++t) {
      double zsum = 0; int zn = 0;
      for (int i = 0; i < 360; ++i) {
        noisy[i] = s.ranges[i] + 0.005 * n01(rng);
        if (!std::isnan(noisy[i])) { zsum += noisy[i]; ++zn; }
      }
      bias_mean_range += zsum / zn + 0.05 - r;
      auto dets = detect_beacons(noisy.data(), s.angles.data(), nullptr, nullptr, 360, true, cfg);
      if (dets.size() != 1) continue;
      ++got;
      const double ex = dets[0].x - s.circles[0].x, ey = dets[0].y - s.circles[0].y;
      const double along = ex * std::cos(b) + ey * std::sin(b), across = -ex * std::sin(b) + ey * std::cos(b);
      sa += along; sc += across; saa += along * along; scc += across * across;
      pa += dets[0].obs.var_range; pc += dets[0].obs.var_bearing * r * r;
    }
    ASSERT_GT(got, trials * 99 / 100);
    const double ma = sa / got, mc = sc / got;
    bias_mean_range /= trials;
    EXPECT_GT(std::fabs(bias_mean_range), 0.004) << "the seed's estimator is biased by several mm";
    EXPECT_LT(std::hypot(ma, mc), 0.05 * std::fabs(bias_mean_range)) << r;
    const double std_a = std::sqrt(saa / got - ma * ma), std_c = std::sqrt(scc / got - mc * mc);
    EXPECT_NEAR(std_a / std::sqrt(pa / got), 1.0, 0.1) << r << " " << b;
    EXPECT_NEAR(std_c / std::sqrt(pc / got), 1.0, 0.25) << r << " " << b;
  }
}

TEST(Detect, RadiusZeroReflector) {
  Scene s;
  s.angles = simtwo_angles();
  s.segments = {{1.5, -0.04, 1.5, 0.04}};  // 8 cm flat reflector facing the sensor
  s.cast();
  DetectorConfig cfg;
  cfg.radius = 0.0;
  auto dets = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, 360, true, cfg);
  ASSERT_EQ(dets.size(), 1u);
  EXPECT_NEAR(dets[0].x, 1.5, 1e-3);
  EXPECT_NEAR(dets[0].y, 0.0, 0.03);
  EXPECT_GT(dets[0].var_y, dets[0].var_x);
}

TEST(Detect, BadInput) {
  std::vector<double> a{0.0, 0.1, 0.1, 0.3}, r{1, 1, 1, 1};
  DetectorConfig cfg;
  EXPECT_THROW(detect_beacons(r.data(), a.data(), nullptr, nullptr, 4, false, cfg), std::invalid_argument);
  a[2] = kNan;
  EXPECT_THROW(detect_beacons(r.data(), a.data(), nullptr, nullptr, 4, false, cfg), std::invalid_argument);
  a = {0.0, 0.1, 0.2, 0.3};
  cfg.radius = -1;
  EXPECT_THROW(detect_beacons(r.data(), a.data(), nullptr, nullptr, 4, false, cfg), std::invalid_argument);
  cfg = DetectorConfig{};
  std::vector<double> allnan(4, kNan);
  EXPECT_TRUE(detect_beacons(allnan.data(), a.data(), nullptr, nullptr, 4, false, cfg).empty());
  EXPECT_TRUE(detect_beacons(nullptr, nullptr, nullptr, nullptr, 0, false, cfg).empty());
}

TEST(Detect, BatchMatchesSingle) {
  Scene s;
  s.angles = simtwo_angles();
  s.circles = {{1.0, 0.0, 0.05}, {-0.5, 0.7, 0.05}};
  s.cast();
  std::vector<double> raw(3 * 360);
  for (int k = 0; k < 3; ++k)
    for (int i = 0; i < 360; ++i) raw[k * 360 + i] = std::isnan(s.ranges[i]) ? -1.0 : s.ranges[i];
  for (int i = 0; i < 360; ++i) raw[360 + i] = -1.0;  // scan 1 empty
  std::vector<double> times(360);
  for (int i = 0; i < 360; ++i) times[i] = i * 0.2 / 360;
  DetectorConfig cfg;
  std::vector<Detection> out;
  std::vector<int> idx;
  detect_batch(raw.data(), 3, 360, s.angles.data(), nullptr, times.data(), false, true, 0.0, 6.0, cfg, out, idx);
  auto single = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, times.data(), 360, true, cfg);
  ASSERT_EQ(single.size(), 2u);
  ASSERT_EQ(out.size(), 4u);
  EXPECT_EQ(idx, (std::vector<int>{0, 0, 2, 2}));
  for (int k = 0; k < 2; ++k) {
    EXPECT_NEAR(out[k].x, single[k].x, 1e-12);
    EXPECT_NEAR(out[2 + k].obs.time_offset, single[k].obs.time_offset, 1e-15);
  }
  // Beacon at bearing 0 = ray 179.5: its time is that of ray 179 or 180.
  EXPECT_NEAR(single[0].obs.time_offset, 179.5 * 0.2 / 360, 0.6 * 0.2 / 360);
}

TEST(Detect, DegenerateFitsAreNotDetections) {
  // SimTwo's fan: 360 rays over 360/359 deg, so ray 359 points where ray 0 does (both at +-pi). Two
  // returns of that one direction, joined across the seam: the centre is not fixed across the beam (a
  // covariance of ~1e80 m^2 if it were kept), so it is no detection.
  DetectorConfig cfg;
  cfg.bias_correction = false;  // the plain fit: exact on noise-free rays
  cfg.noise = {0.0, 0.0, 0.001524, 1.3103};
  const std::vector<double> angles = simtwo_angles();
  std::vector<double> z(360, kNan);
  z[359] = 1.426;
  z[0] = 1.448;
  EXPECT_TRUE(detect_beacons(z.data(), angles.data(), nullptr, nullptr, 360, true, cfg).empty());
  // Two neighbouring returns 5 cm apart in range at 2.8 m (a grazing surface): the only circles of
  // R = 4 cm through both graze both rays, and their centre is undetermined (~1e11 m^2).
  cfg.radius = 0.04;
  std::fill(z.begin(), z.end(), kNan);
  z[139] = 2.8278;
  z[140] = 2.7761;
  EXPECT_TRUE(detect_beacons(z.data(), angles.data(), nullptr, nullptr, 360, true, cfg).empty());
  // A beacon hit by two rays near its axis is a proper detection (centre sigma a few range sigmas).
  Scene s;
  s.angles = angles;
  const double a = 0.5 * (angles[100] + angles[101]);
  s.circles = {{2.4 * std::cos(a), 2.4 * std::sin(a), 0.04}};
  s.cast();
  int hits = 0;
  for (double r : s.ranges) hits += !std::isnan(r);
  ASSERT_EQ(hits, 2);
  auto dets = detect_beacons(s.ranges.data(), s.angles.data(), nullptr, nullptr, 360, true, cfg);
  ASSERT_EQ(dets.size(), 1u);
  EXPECT_NEAR(dets[0].obs.range, 2.4, 1e-3);
  const double sz = cfg.noise.sigma(2.36);
  EXPECT_LT(std::sqrt(dets[0].var_x + dets[0].var_y), 20 * sz);
}
