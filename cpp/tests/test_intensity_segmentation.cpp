// Segmentation by intensity (DetectorConfig::min_ray_intensity): a retro-reflective cylinder standing
// just in front of a wall, at the wall's range, as in the Skoltech Eurobot 2018 Hokuyo recording.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

#include "beaconloc/detect.hpp"
using namespace beaconloc;

namespace {
constexpr double kPiT = 3.14159265358979323846;

struct Fan {
  std::vector<double> angles, ranges, intensity;
};

// 1081 rays of 0.25 deg from -135 deg; a wall x = wall_x (perpendicular to the laser's +x) and a
// cylinder of radius R centred at (cx, 0) with cx - R just before the wall: the beacon's front is
// closer than the wall by under 2 cm, so range continuity alone joins it to the wall.
Fan wall_and_beacon(double wall_x, double cx, double R) {
  Fan f;
  for (int i = 0; i < 1081; ++i) {
    const double a = (-135.0 + 0.25 * i) * kPiT / 180.0;
    const double ux = std::cos(a), uy = std::sin(a);
    double z = std::numeric_limits<double>::quiet_NaN(), inten = 0.0;
    if (ux > 0.05) {
      z = wall_x / ux;
      inten = 800.0;
    }
    const double p = ux * cx, d = p * p - cx * cx + R * R;
    if (d > 0 && p - std::sqrt(d) > 0 && p - std::sqrt(d) < (std::isnan(z) ? 1e9 : z)) {
      z = p - std::sqrt(d);
      inten = 9000.0;
    }
    f.angles.push_back(a);
    f.ranges.push_back(z);
    f.intensity.push_back(inten);
  }
  return f;
}

DetectorConfig hokuyo_config() {
  DetectorConfig c;
  c.radius = 0.048;
  c.noise = RangeNoise{0.005, 0.0, 0.0, 0.0};
  c.min_points = 3;
  c.max_gap = 2;
  return c;
}
}  // namespace

TEST(IntensitySegmentation, BeaconAgainstWallNeedsRayGate) {
  const double R = 0.048, cx = 1.15;
  const Fan f = wall_and_beacon(cx + 0.02, cx, R);  // wall 2 cm behind the beacon's centre
  DetectorConfig c = hokuyo_config();
  c.bias_correction = false;  // the plain fit: exact on noise-free rays
  const int n = static_cast<int>(f.angles.size());
  // Geometry only, or a mean-intensity gate over the joined run: the beacon is lost in the wall.
  auto geo = detect_beacons(f.ranges.data(), f.angles.data(), nullptr, nullptr, n, false, c);
  for (const auto& d : geo) EXPECT_GT(std::fabs(d.obs.range - cx), 0.01);
  c.min_intensity = 3500.0;
  EXPECT_TRUE(detect_beacons(f.ranges.data(), f.angles.data(), f.intensity.data(), nullptr, n, false, c).empty());
  // Dim rays dropped before segmentation: the bright run alone is the beacon, centre recovered.
  c.min_ray_intensity = 3500.0;
  auto det = detect_beacons(f.ranges.data(), f.angles.data(), f.intensity.data(), nullptr, n, false, c);
  ASSERT_EQ(det.size(), 1u);
  EXPECT_NEAR(det[0].x, cx, 1e-6);
  EXPECT_NEAR(det[0].y, 0.0, 1e-6);
  EXPECT_GE(det[0].mean_intensity, 9000.0);
}

TEST(IntensitySegmentation, RayGateNeedsIntensitiesAndNoNaN) {
  const Fan f = wall_and_beacon(2.0, 1.5, 0.048);
  DetectorConfig c = hokuyo_config();
  c.min_ray_intensity = 3000.0;
  const int n = static_cast<int>(f.angles.size());
  EXPECT_THROW(detect_beacons(f.ranges.data(), f.angles.data(), nullptr, nullptr, n, false, c), std::invalid_argument);
  c.min_ray_intensity = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(detect_beacons(f.ranges.data(), f.angles.data(), f.intensity.data(), nullptr, n, false, c),
               std::invalid_argument);
}
