// Negative information from the scan: seen-through, hidden and dull beacons; global hypotheses.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "beaconloc/beaconloc.hpp"

using namespace beaconloc;

namespace {

// A SimTwo fan from the origin (heading 0, laser at the centre) with every ray at `background` m.
std::vector<double> flat_scan(const LidarGeometry& g, double background) {
  return std::vector<double>(g.n_rays, background);
}

int ray_towards(const LidarGeometry& g, double angle) {
  return static_cast<int>(std::lround((angle - g.angle_min) / g.angle_increment));
}

}  // namespace

TEST(Visibility, SeenThroughHiddenAndDull) {
  LidarGeometry g;  // SimTwo: 360 rays over 360 deg, 6 m
  const std::vector<Beacon> beacons = {{1, 1.0, 0.0, 0.05}};  // 1 m ahead of the laser
  const std::vector<int> none_matched;                          // nothing was associated with it
  const RangeNoise noise{0.005, 0, 0, 0};
  const Pose2 pose{0, 0, 0};
  int hidden = 0;
  // Free space far behind where the beacon should be: the scan sees through it.
  auto far = flat_scan(g, 4.0);
  EXPECT_EQ(count_seen_through(pose, g, far.data(), beacons.data(), 1, none_matched, noise, &hidden), 1);
  EXPECT_EQ(hidden, 0);
  // Something closer (a person at 0.5 m) hides it: not held against the pose.
  auto near = flat_scan(g, 4.0);
  const int k = ray_towards(g, 0.0);
  for (int q = -3; q <= 3; ++q) near[k + q] = 0.5;
  EXPECT_EQ(count_seen_through(pose, g, near.data(), beacons.data(), 1, none_matched, noise, &hidden), 0);
  EXPECT_EQ(hidden, 1);
  // A return at the beacon's surface: present (not detected, but there).
  auto at = flat_scan(g, 4.0);
  for (int q = -1; q <= 1; ++q) at[k + q] = 0.95;
  EXPECT_EQ(count_seen_through(pose, g, at.data(), beacons.data(), 1, none_matched, noise, &hidden), 0);
  // ... unless the detector gates on intensity and those returns are dull: a board, not the beacon.
  std::vector<double> inten(g.n_rays, 800.0);
  EXPECT_EQ(count_seen_through(pose, g, at.data(), beacons.data(), 1, none_matched, noise, &hidden, inten.data(),
                               3500.0), 1);
  for (int q = -1; q <= 1; ++q) inten[k + q] = 9000.0;
  EXPECT_EQ(count_seen_through(pose, g, at.data(), beacons.data(), 1, none_matched, noise, &hidden, inten.data(),
                               3500.0), 0);
  // A matched beacon is never counted; one beyond the range limit is not in clear view.
  EXPECT_EQ(count_seen_through(pose, g, far.data(), beacons.data(), 1, {0}, noise, &hidden), 0);
  const std::vector<Beacon> distant = {{2, 7.0, 0.0, 0.05}};
  EXPECT_EQ(count_seen_through(pose, g, far.data(), distant.data(), 1, none_matched, noise, &hidden), 0);
}

TEST(Visibility, GlobalHypothesesOfARectangleAndAnAsymmetricLayout) {
  std::vector<Beacon> rect = {{1, 0.9, 0.65, 0.05}, {2, -0.9, 0.65, 0.05}, {3, -0.9, -0.65, 0.05},
                              {4, 0.9, -0.65, 0.05}};
  std::vector<Beacon> asym = rect;
  asym.push_back({5, 0.35, 0.65, 0.05});
  for (int layout = 0; layout < 2; ++layout) {
    const std::vector<Beacon>& b = layout == 0 ? rect : asym;
    LocalizerConfig c;
    c.beacons = b;
    c.detector.noise = RangeNoise{0.002, 0, 0, 0};
    c.detector.bias_correction = false;  // noise-free rays: the plain fit's exact centres
    Scene scene;
    for (size_t i = 0; i < b.size(); ++i) scene.circles.push_back({b[i].x, b[i].y, b[i].radius, static_cast<int>(i)});
    const Pose2 truth{0.2, -0.1, 0.7};
    std::vector<double> ranges(c.lidar.n_rays);
    std::vector<int> tags(c.lidar.n_rays);
    cast_scan(scene, truth * c.lidar.T_base_laser, RayFan{c.lidar.angle_min, c.lidar.angle_increment, c.lidar.n_rays},
              c.lidar.range_max, ranges.data(), tags.data());
    PipelineWorkspace ws;
    localize_scan(ranges.data(), nullptr, c, nullptr, nullptr, ws);  // fills ws.detections
    std::vector<Observation> obs;
    for (const Detection& d : ws.detections) obs.push_back(d.obs);
    const auto hyps = global_hypotheses(ranges.data(), nullptr, obs.data(), static_cast<int>(obs.size()), c, ws);
    ASSERT_EQ(hyps.size(), layout == 0 ? 2u : 1u);
    bool truth_found = false;
    for (const Hypothesis& h : hyps)
      truth_found |= std::hypot(h.estimate.pose.x - truth.x, h.estimate.pose.y - truth.y) < 1e-6;
    EXPECT_TRUE(truth_found);
  }
}

TEST(Visibility, ABeaconBetweenTwoRaysIsNotSeenThrough) {
  // A long-range scanner (0.25 deg) and a reflector of R = 4 cm at 20 m: it subtends 0.23 deg, so it
  // can fall between two rays. Then no ray passes through it, and free space beyond is no evidence
  // against the pose; on a ray's axis, that ray must hit it.
  LidarGeometry g;
  g.n_rays = 1081;
  g.angle_min = -2.356194490192345;
  g.angle_increment = 0.004363323129985824;
  g.range_min = 0.02;
  g.range_max = 30.0;
  const RangeNoise noise{0.01, 0, 0, 0};
  const std::vector<int> none_matched;
  auto far = flat_scan(g, 29.0);
  const double between = g.ray_angle(600) + 0.5 * g.angle_increment, on = g.ray_angle(600);
  for (double phi : {between, on}) {
    const std::vector<Beacon> b = {{1, 20.0 * std::cos(phi), 20.0 * std::sin(phi), 0.04}};
    const int missed = count_seen_through(Pose2{0, 0, 0}, g, far.data(), b.data(), 1, none_matched, noise, nullptr);
    EXPECT_EQ(missed, phi == on ? 1 : 0) << phi;
  }
}
