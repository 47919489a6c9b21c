// Example: a robot's C++ program linking beaconloc::core. It ray-casts one scan of the
// Robot@Factory Lite field with a fifth, asymmetric beacon, then localizes it with no prior.
//   cmake -S . -B build && cmake --build build && ./build/beaconloc_example
#include <cmath>
#include <cstdio>
#include <vector>

#include "beaconloc/beaconloc.hpp"

int main() {
  using namespace beaconloc;
  std::printf("beaconloc core %s\n", version());
  const std::vector<Beacon> beacons = {{1, 0.9, 0.65, 0.05}, {2, -0.9, 0.65, 0.05}, {3, -0.9, -0.65, 0.05},
                                       {4, 0.9, -0.65, 0.05}, {5, 0.35, 0.65, 0.05}};
  LocalizerConfig config;  // LiDAR defaults: SimTwo's 360-ray ranger, 6 m
  config.beacons = beacons;
  config.detector.radius = 0.05;
  config.detector.noise = RangeNoise{0.002, 0.0, 0.0, 0.0};

  // A scan from the true pose (what the sensor driver would hand over), with -1 = no return.
  const Pose2 T_map_base_true{0.25, -0.15, 0.8};
  Scene scene;
  for (size_t i = 0; i < beacons.size(); ++i)
    scene.circles.push_back({beacons[i].x, beacons[i].y, beacons[i].radius, static_cast<int>(i)});
  std::vector<double> ranges(config.lidar.n_rays);
  std::vector<int> tags(config.lidar.n_rays);
  cast_scan(scene, T_map_base_true * config.lidar.T_base_laser,
            RayFan{config.lidar.angle_min, config.lidar.angle_increment, config.lidar.n_rays}, config.lidar.range_max,
            ranges.data(), tags.data());
  for (double& r : ranges)
    if (!std::isfinite(r)) r = -1.0;

  PipelineWorkspace ws;
  const ScanFix fix = localize_scan(ranges.data(), nullptr, config, nullptr, nullptr, ws);
  static const char* kStatus[] = {"ok", "ambiguous", "no_fix"};
  std::printf("status %s, %d beacons, T_map_base = (%.4f, %.4f, %.4f), sigma_x = %.2e m\n",
              kStatus[static_cast<int>(fix.status)], fix.n_beacons, fix.estimate.pose.x, fix.estimate.pose.y,
              fix.estimate.pose.theta, std::sqrt(fix.estimate.cov(0, 0)));
  const double err = std::hypot(fix.estimate.pose.x - T_map_base_true.x, fix.estimate.pose.y - T_map_base_true.y);
  return (fix.status == FixStatus::ok && err < 1e-6) ? 0 : 1;
}
