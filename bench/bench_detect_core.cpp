// Direct C++ timing of detect_batch (normalise + detect, the batch / AVX2 path) on the scans of
// bench_pipeline_core.cpp, and a detection-by-detection check that an optimisation changed nothing
// but rounding. Public API only, so it builds against older sources too.
//   g++ -std=c++17 -O3 -DBEACONLOC_VERSION=\"0\" -Icpp/include bench/bench_detect_core.cpp cpp/src/*.cpp -o /tmp/bench_detect_core
//   /tmp/bench_detect_core [--scans N] [--repeats K] [--save FILE] [--compare FILE]
// Scans: the SimTwo preset in the Robot@Factory Lite scene with 10 clutter objects, generated exactly
// as bench_pipeline_core does (same seed, same --scans: the same scans). Prints the median over the
// repeats of ns per scan of detect_batch on all the scans (its scans go 32 at a time to the lanes).
// --save writes every detection (scan, rays, points, then every value at 17 digits); --compare reads
// such a file and prints how many scans differ in their detections (count, rays, points, occluded:
// the accept / reject decisions) and the largest relative difference of the values of the others (bearing: the wrapped difference in rad;
// covariances relative to sqrt(var_i var_j)).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <vector>

#include "beaconloc/detect.hpp"
#include "beaconloc/pipeline.hpp"
#include "beaconloc/raycast.hpp"
#include "bench_scene.hpp"

using namespace beaconloc;

namespace {

constexpr int kValues = 14;
void values(const Detection& d, double* v) {
  const double x[kValues] = {d.obs.range, d.obs.bearing, d.obs.var_range, d.obs.cov_range_bearing, d.obs.var_bearing,
                             d.x, d.y, d.var_x, d.cov_xy, d.var_y, d.rms_residual, d.width, d.quality,
                             d.obs.time_offset};
  std::memcpy(v, x, sizeof x);
}

}  // namespace

int main(int argc, char** argv) {
  int n_scans = 2000, repeats = 9;
  const char* save = nullptr;
  const char* compare = nullptr;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--scans") && i + 1 < argc) n_scans = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--save") && i + 1 < argc) save = argv[++i];
    else if (!std::strcmp(argv[i], "--compare") && i + 1 < argc) compare = argv[++i];
    else if (!std::strcmp(argv[i], "--repeats") && i + 1 < argc) repeats = std::atoi(argv[++i]);
  }
  // Scene and scans: bench_pipeline_core.cpp's (bench_scene.hpp)
  const bench::Scans S = bench::make_scans(n_scans);
  const LocalizerConfig& cfg = S.cfg;
  const std::vector<double>& ranges = S.ranges;
  const std::vector<double>& angles = S.angles;
  const int n = cfg.lidar.n_rays;

  std::vector<Detection> det;
  std::vector<int> scan;
  std::vector<double> t;
  volatile double sink = 0;
  for (int r = 0; r < std::max(1, repeats); ++r) {
    det.clear();
    scan.clear();
    const auto t0 = std::chrono::steady_clock::now();
    detect_batch(ranges.data(), n_scans, n, angles.data(), nullptr, nullptr, false, true, 0.0, 6.0, cfg.detector, det,
                 scan);
    const auto t1 = std::chrono::steady_clock::now();
    sink = sink + det.size();
    t.push_back(std::chrono::duration<double>(t1 - t0).count() / n_scans * 1e9);
  }
  std::sort(t.begin(), t.end());
  std::printf("%d scans, %.3f detections/scan\n", n_scans, double(det.size()) / n_scans);
  std::printf("%-44s %9.1f ns/scan (median; min %.1f)\n", "normalise + detect_batch", t[t.size() / 2], t[0]);

  if (save) {
    FILE* f = std::fopen(save, "w");
    for (size_t i = 0; i < det.size(); ++i) {
      const Detection& d = det[i];
      std::fprintf(f, "%d %d %d %d %d", scan[i], d.first_ray, d.last_ray, d.n_points, int(d.occluded));
      double v[kValues];
      values(d, v);
      for (double x : v) std::fprintf(f, " %.17g", x);
      std::fprintf(f, "\n");
    }
    std::fclose(f);
  }
  if (compare) {
    FILE* f = std::fopen(compare, "r");
    if (!f) {
      std::printf("cannot read %s\n", compare);
      return 1;
    }
    // per scan: the old detections, then the new ones
    std::vector<std::vector<std::vector<double>>> old_s(n_scans), new_s(n_scans);
    for (;;) {
      int s, a, b, m, o;
      if (std::fscanf(f, "%d %d %d %d %d", &s, &a, &b, &m, &o) != 5) break;
      std::vector<double> row{double(a), double(b), double(m), double(o)};
      for (int k = 0; k < kValues; ++k) {
        double x = 0;
        if (std::fscanf(f, "%lf", &x) != 1) x = NAN;
        row.push_back(x);
      }
      if (s >= 0 && s < n_scans) old_s[s].push_back(row);
    }
    std::fclose(f);
    for (size_t i = 0; i < det.size(); ++i) {
      const Detection& d = det[i];
      std::vector<double> row{double(d.first_ray), double(d.last_ray), double(d.n_points), double(d.occluded)};
      double v[kValues];
      values(d, v);
      row.insert(row.end(), v, v + kValues);
      new_s[scan[i]].push_back(row);
    }
    int differ = 0, first_differ = -1, worst_scan = -1, worst_value = -1;
    double worst = 0, worst_k[kValues] = {};
    for (int s = 0; s < n_scans; ++s) {
      bool same = old_s[s].size() == new_s[s].size();
      for (size_t i = 0; same && i < old_s[s].size(); ++i)
        for (int k = 0; k < 4; ++k) same = same && old_s[s][i][k] == new_s[s][i][k];
      if (!same) {
        if (first_differ < 0) first_differ = s;
        ++differ;
        continue;
      }
      for (size_t i = 0; i < old_s[s].size(); ++i)
        for (int k = 0; k < kValues; ++k) {
          const double* o = &old_s[s][i][4];
          const double a = o[k], b = new_s[s][i][4 + k];
          // relative to the value; bearing: the wrapped difference (rad); a covariance relative to
          // sqrt(var_i var_j) (a correlation near 0 has no relative precision)
          double scale = std::max(std::fabs(a), std::fabs(b)), diff = std::fabs(a - b);
          if (k == 1) {
            diff = std::fabs(wrap_angle(a - b));
            scale = 1.0;
          } else if (k == 3) {
            scale = std::sqrt(o[2] * o[4]);
          } else if (k == 8) {
            scale = std::sqrt(o[7] * o[9]);
          }
          if (scale > 0) worst_k[k] = std::max(worst_k[k], diff / scale);
          if (scale > 0 && diff / scale > worst) {
            worst = diff / scale;
            worst_scan = s;
            worst_value = k;
          }
        }
    }
    std::printf("compare with %s: %d scans differ in their detections (first: %d); the others: max relative "
                "difference %.2e (scan %d, value %d)\n", compare, differ, first_differ, worst, worst_scan, worst_value);
    std::printf("  per value (range bearing var_r cov_rb var_b x y var_x cov_xy var_y rms width quality t):");
    for (double w : worst_k) std::printf(" %.1e", w);
    std::printf("\n");
  }
  return 0;
}
