// Direct C++ timing of global identification in a large hall (the AGV case of issue 14), no Python:
// N reflectors (R = 4 cm) uniform in a square of side 3 sqrt(N) m (at least 2 R + 5 cm apart), its field
// the square; a Hokuyo-like LiDAR (1081 rays over 270 deg, 30 m, sigma 1 cm) cast by the core's ray
// caster at poses uniform over the hall (at least 0.3 m from every reflector), detected with
// detect_beacons, identified by the IdentifyEngine (map part built once) with the pipeline's config
// (report_all, no visibility). Prints per call median / p99 / max (ms; best of --repeats runs of each
// scan), correct scans (a returned hypothesis within 5 cm / 3 deg of the truth) and the engine's build
// time; --save / --compare dump every hypothesis (as bench_identify_core) for "unchanged" checks.
//   g++ -std=c++17 -O3 -march=x86-64-v2 -DBEACONLOC_VERSION=\"0\" -Icpp/include bench/bench_identify_large.cpp cpp/src/*.cpp -o /tmp/bench_identify_large
//   /tmp/bench_identify_large [--beacons 1000] [--scans 30] [--repeats 3] [--index 0|1] [--seed 0] [--per-scan 1]
//                             [--save F] [--compare F]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "../cpp/src/identify_engine.hpp"
#include "beaconloc/detect.hpp"
#include "beaconloc/raycast.hpp"

using namespace beaconloc;

int main(int argc, char** argv) {
  int n_b = 1000, n_scans = 30, repeats = 3, index = 1, seed = 0, per_scan = 0;
  const char *save = nullptr, *compare = nullptr;
  for (int i = 1; i + 1 < argc; ++i) {
    if (!std::strcmp(argv[i], "--beacons")) n_b = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--scans")) n_scans = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--repeats")) repeats = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--index")) index = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--seed")) seed = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--per-scan")) per_scan = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--save")) save = argv[++i];
    else if (!std::strcmp(argv[i], "--compare")) compare = argv[++i];
  }
  const double R = 0.04, side = 3.0 * std::sqrt(double(n_b));
  std::mt19937 rng(1000u + static_cast<unsigned>(seed) * 7919u + static_cast<unsigned>(n_b));
  std::uniform_real_distribution<double> u01(0.0, 1.0);
  // reflectors, with a grid of cells of 1 m for the spacing test
  std::vector<Beacon> beacons;
  const int G = static_cast<int>(std::ceil(side)) + 1;
  std::vector<std::vector<int>> cell(static_cast<size_t>(G) * G);
  auto cell_of = [&](double v) { return std::min(G - 1, std::max(0, static_cast<int>(v))); };
  while (static_cast<int>(beacons.size()) < n_b) {
    const double x = side * u01(rng), y = side * u01(rng);
    bool ok = true;
    for (int cx = cell_of(x) - 1; cx <= cell_of(x) + 1 && ok; ++cx)
      for (int cy = cell_of(y) - 1; cy <= cell_of(y) + 1 && ok; ++cy) {
        if (cx < 0 || cy < 0 || cx >= G || cy >= G) continue;
        for (int k : cell[static_cast<size_t>(cx) * G + cy])
          ok = ok && std::hypot(beacons[k].x - x, beacons[k].y - y) > 2 * R + 0.05;
      }
    if (!ok) continue;
    cell[static_cast<size_t>(cell_of(x)) * G + cell_of(y)].push_back(static_cast<int>(beacons.size()));
    beacons.push_back({static_cast<int>(beacons.size()) + 1, x, y, R});
  }
  Scene scene;
  for (int k = 0; k < n_b; ++k) scene.circles.push_back({beacons[k].x, beacons[k].y, R, k});
  const int n_rays = 1081;
  const double a0 = -0.75 * kPi, inc = 1.5 * kPi / (n_rays - 1), range_max = 30.0;
  std::vector<double> angles(n_rays);
  for (int i = 0; i < n_rays; ++i) angles[i] = a0 + i * inc;
  DetectorConfig det;
  det.radius = R;
  det.noise = {0.01, 0.0, 0.0, 0.0};
  det.min_points = 2;  // DetectorConfig.for_lidar(hokuyo-270, 0.04)
  det.max_gap = 2;
  IdentifyConfig cfg;
  cfg.field = {{0, 0}, {side, 0}, {side, side}, {0, side}};
  cfg.fan_min = a0;
  cfg.fan_max = a0 + (n_rays - 1) * inc;
  cfg.range_max = range_max;
  cfg.report_all = true;
  cfg.use_visibility = false;
  cfg.constellation_index = index != 0;
  const Pose2 T_bl{0, 0, 0};
  const auto tb0 = std::chrono::steady_clock::now();
  detail::IdentifyEngine engine(beacons.data(), n_b, T_bl, cfg);
  const double build_ms = std::chrono::duration<double>(std::chrono::steady_clock::now() - tb0).count() * 1e3;
  std::normal_distribution<double> n01;
  std::vector<double> times;
  std::vector<Hypothesis> out;
  std::ostringstream dumped;
  int correct = 0, n_det_sum = 0;
  const RayFan fan{a0, inc, n_rays};
  std::vector<double> ranges(n_rays);
  std::vector<int> tags(n_rays);
  for (int s = 0; s < n_scans;) {
    const Pose2 X{0.5 + (side - 1.0) * u01(rng), 0.5 + (side - 1.0) * u01(rng), kPi * (2 * u01(rng) - 1)};
    bool clear = true;
    for (int cx = cell_of(X.x) - 1; cx <= cell_of(X.x) + 1; ++cx)
      for (int cy = cell_of(X.y) - 1; cy <= cell_of(X.y) + 1; ++cy) {
        if (cx < 0 || cy < 0 || cx >= G || cy >= G) continue;
        for (int k : cell[static_cast<size_t>(cx) * G + cy]) clear = clear && std::hypot(beacons[k].x - X.x, beacons[k].y - X.y) >= 0.3;
      }
    if (!clear) continue;
    cast_scans(scene, &X, 1, T_bl, fan, range_max, ranges.data(), tags.data());
    for (double& r : ranges) {
      if (!(std::isfinite(r) && r > 0)) { r = std::nan(""); continue; }
      const double z = r + 0.01 * n01(rng);
      r = (z > 0 && z <= range_max) ? z : std::nan("");
    }
    const std::vector<Detection> d = detect_beacons(ranges.data(), angles.data(), nullptr, nullptr, n_rays, false, det);
    std::vector<Observation> obs;
    for (const Detection& x : d) obs.push_back(x.obs);
    n_det_sum += static_cast<int>(obs.size());
    double best = 1e300;
    int n = 0;
    for (int r = 0; r < repeats; ++r) {
      const auto t0 = std::chrono::steady_clock::now();
      n = engine.identify(obs.data(), static_cast<int>(obs.size()), out);
      best = std::min(best, std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count() * 1e3);
    }
    times.push_back(best);
    bool ok = false;
    for (int i = 0; i < n; ++i) {
      const Pose2& p = out[i].estimate.pose;
      ok = ok || (std::hypot(p.x - X.x, p.y - X.y) < 0.05 && std::fabs(wrap_angle(p.theta - X.theta)) < 3 * kPi / 180);
    }
    correct += ok;
    if (per_scan) std::printf("scan %d  %.3f ms  detections %zu  hypotheses %d  %s\n", s, best, obs.size(), n, ok ? "correct" : "NOT correct");
    char buf[256];
    dumped << "scan " << s << " n=" << n << '\n';
    for (int i = 0; i < n; ++i) {
      const PoseEstimate& e = out[i].estimate;
      std::snprintf(buf, sizeof buf, "  %.17g %.17g %.17g cost %.17g m %d |", e.pose.x, e.pose.y, e.pose.theta, e.cost,
                    out[i].n_matched);
      dumped << buf;
      for (int b : out[i].beacon_of_obs) dumped << ' ' << b;
      dumped << '\n';
    }
    ++s;
  }
  std::vector<double> t = times;
  std::sort(t.begin(), t.end());
  const double p99 = t[std::min(t.size() - 1, static_cast<size_t>(std::ceil(0.99 * t.size())) - 1)];
  std::printf("beacons %d hall %.1f m scans %d det/scan %.1f correct %d index %d  median %.3f ms  p99 %.3f ms  max %.3f ms  build %.1f ms\n",
              n_b, side, n_scans, double(n_det_sum) / n_scans, correct, index, t[t.size() / 2], p99, t.back(), build_ms);
  if (save) std::ofstream(save) << dumped.str();
  if (compare) {
    std::ifstream f(compare);
    std::stringstream ref;
    ref << f.rdbuf();
    std::istringstream a(ref.str()), b(dumped.str());
    std::string la, lb;
    int diff = 0, lines = 0;
    while (true) {
      const bool ga = static_cast<bool>(std::getline(a, la)), gb = static_cast<bool>(std::getline(b, lb));
      if (!ga && !gb) break;
      ++lines;
      diff += !(ga && gb && la == lb);
    }
    std::printf("compare %s: %d of %d lines differ\n", compare, diff, lines);
  }
  return 0;
}
