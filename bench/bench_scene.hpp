// What the C++ benchmarks (bench_pipeline_core, bench_detect_core, bench_identify_core) share: a timer
// (median_ns) and their scans: the
// SimTwo preset (360 rays of 360/359 deg, range 0..6 m, sigma(d) = 0.001524 exp(1.3103 d), -1 = no
// return) cast by the core's ray caster in the Robot@Factory Lite scene: 4 beacons (+-0.90, +-0.65),
// R = 0.05, and 10 clutter objects (5 cylinders of other radii, 5 boxes; the list of
// bench/bench_pipeline.py), robot poses uniform over the field (away from the clutter) with uniform
// headings. Seeded: the same n_scans give the same scans in every benchmark (and in older builds of
// them: public API only).
#pragma once
#include <algorithm>
#include <chrono>
#include <cmath>
#include <functional>
#include <random>
#include <vector>

#include "beaconloc/pipeline.hpp"
#include "beaconloc/raycast.hpp"

namespace bench {

/// The benchmark's configuration (LiDAR, detector, map, identification as the pipeline benchmark
/// runs it), truth poses T_map_base, raw ranges (n_scans x n_rays, row-major), the object each ray hit
/// (raycast.hpp tags: beacon index, -2 clutter, -1 nothing) and the rays' angles.
struct Scans {
  beaconloc::LocalizerConfig cfg;
  std::vector<beaconloc::Pose2> poses;
  std::vector<double> ranges;
  std::vector<int> tags;
  std::vector<double> angles;
};

/// The four segments of a w x h box centred at (x, y), turned by yaw, as clutter (tag -2).
inline void add_box(beaconloc::Scene& s, double x, double y, double w, double h, double yaw) {
  const double c = std::cos(yaw), sn = std::sin(yaw), hw = w / 2, hh = h / 2;
  const double lx[4] = {hw, -hw, -hw, hw}, ly[4] = {hh, hh, -hh, -hh};
  double px[4], py[4];
  for (int i = 0; i < 4; ++i) {
    px[i] = x + c * lx[i] - sn * ly[i];
    py[i] = y + sn * lx[i] + c * ly[i];
  }
  for (int i = 0; i < 4; ++i) s.segments.push_back({px[i], py[i], px[(i + 1) % 4], py[(i + 1) % 4], -2});
}

/// Median over `repeats` runs of f of its time per item (ns), f handling n_items items per run.
inline double median_ns(int n_items, int repeats, const std::function<void()>& f) {
  std::vector<double> t;
  for (int r = 0; r < repeats; ++r) {
    const auto t0 = std::chrono::steady_clock::now();
    f();
    const auto t1 = std::chrono::steady_clock::now();
    t.push_back(std::chrono::duration<double>(t1 - t0).count() / n_items * 1e9);
  }
  std::sort(t.begin(), t.end());
  return t[t.size() / 2];
}

/// The benchmark's n_scans scans (seeded), with the first n_clutter (0..10) of the clutter objects:
/// the 5 cylinders, then the 5 boxes (10: the benchmark's scene; fewer: a lighter scene, other poses).
inline Scans make_scans(int n_scans, int n_clutter = 10) {
  using namespace beaconloc;
  Scans out;
  const double B[4][2] = {{0.90, 0.65}, {-0.90, 0.65}, {-0.90, -0.65}, {0.90, -0.65}};
  Scene scene;
  for (int i = 0; i < 4; ++i) scene.circles.push_back({B[i][0], B[i][1], 0.05, i});
  const double cyl[5][3] = {{0.30, -0.30, 0.02}, {-0.45, 0.25, 0.10}, {0.55, 0.35, 0.03}, {-0.60, -0.40, 0.15},
                            {0.05, 0.45, 0.08}};
  n_clutter = std::max(0, std::min(n_clutter, 10));
  const int n_cyl = std::min(n_clutter, 5), n_box = n_clutter - n_cyl;
  for (int q = 0; q < n_cyl; ++q) scene.circles.push_back({cyl[q][0], cyl[q][1], cyl[q][2], -2});
  const double box[5][5] = {{-0.20, -0.35, 0.20, 0.10, 0.0}, {0.40, -0.05, 0.10, 0.30, 0.5},
                            {-0.70, 0.45, 0.10, 0.10, 0.0}, {0.70, -0.45, 0.15, 0.05, 0.3},
                            {0.10, 0.10, 0.05, 0.05, 0.8}};
  for (int q = 0; q < n_box; ++q) add_box(scene, box[q][0], box[q][1], box[q][2], box[q][3], box[q][4]);

  LocalizerConfig& cfg = out.cfg;
  cfg.lidar.n_rays = 360;
  cfg.lidar.angle_min = -kPi;
  cfg.lidar.angle_increment = 2 * kPi / 359;
  cfg.lidar.range_min = 0.0;
  cfg.lidar.range_max = 6.0;
  const RangeNoise noise{0.0, 0.0, 0.001524, 1.3103};
  cfg.detector.radius = 0.05;
  cfg.detector.noise = noise;
  cfg.detector.min_points = 2;
  cfg.detector.max_gap = 1;
  for (int i = 0; i < 4; ++i) cfg.beacons.push_back({i + 1, B[i][0], B[i][1], 0.05});
  cfg.identify.field = {{-0.85, -0.60}, {0.85, -0.60}, {0.85, 0.60}, {-0.85, 0.60}};
  cfg.identify.use_visibility = true;
  cfg.identify.fan_min = -kPi;
  cfg.identify.fan_max = kPi + 1e-9;
  cfg.identify.range_min = 0.0;
  cfg.identify.range_max = 6.0;

  std::mt19937 rng(7);
  std::uniform_real_distribution<double> ux(-0.80, 0.80), uy(-0.55, 0.55), ut(-kPi, kPi);
  std::normal_distribution<double> n01;
  while (static_cast<int>(out.poses.size()) < n_scans) {
    const Pose2 p{ux(rng), uy(rng), ut(rng)};
    bool clear = true;
    for (int q = 0; q < n_cyl; ++q) clear = clear && std::hypot(p.x - cyl[q][0], p.y - cyl[q][1]) > cyl[q][2] + 0.12;
    for (int q = 0; q < n_box; ++q)
      clear = clear && std::hypot(p.x - box[q][0], p.y - box[q][1]) > 0.5 * std::hypot(box[q][2], box[q][3]) + 0.12;
    if (clear) out.poses.push_back(p);
  }
  const int n = cfg.lidar.n_rays;
  out.ranges.resize(static_cast<size_t>(n_scans) * n);
  out.tags.resize(out.ranges.size());
  const RayFan fan{cfg.lidar.angle_min, cfg.lidar.angle_increment, n};
  cast_scans(scene, out.poses.data(), out.poses.size(), cfg.lidar.T_base_laser, fan, cfg.lidar.range_max,
             out.ranges.data(), out.tags.data());
  for (double& r : out.ranges) {
    if (!(std::isfinite(r) && r > 0)) {
      r = -1.0;
      continue;
    }
    const double z = std::max(0.0, r + noise.sigma(r) * n01(rng));
    r = (z > 0 && z <= cfg.lidar.range_max) ? z : -1.0;
  }
  out.angles.resize(n);
  for (int i = 0; i < n; ++i) out.angles[i] = cfg.lidar.ray_angle(i);
  return out;
}

}  // namespace bench
