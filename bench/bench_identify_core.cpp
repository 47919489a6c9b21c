// Direct C++ timing of the global identification as the pipeline runs it (no Python), single core:
// the IdentifyEngine (map part built once) called on each scan's detections, with the pipeline's config
// (report_all, no visibility: localize_detected) and with the public default (best set, visibility on).
//   g++ -std=c++17 -O3 -DBEACONLOC_VERSION=\"0\" -Icpp/include bench/bench_identify_core.cpp cpp/src/*.cpp -o /tmp/bench_identify_core
//   /tmp/bench_identify_core [--scans N] [--repeats K] [--save FILE] [--compare FILE] [--only VARIANT]
// (--only: one variant; e.g. valgrind --tool=callgrind --toggle-collect='*IdentifyEngine::identify*'
//  /tmp/bench_identify_core --scans 300 --repeats 1 --only pipeline counts its instructions)
// Scans: those of bench_pipeline_core.cpp (SimTwo preset, Robot@Factory Lite scene: 4 beacons of a
// symmetric rectangle + 10 clutter objects, the same poses and noise), detected with detect_beacons.
// Variants of the identification config, each timed (median over repeats of ns per call):
//   pipeline   the rectangular field, report_all, no visibility (what localize_batch calls)
//   public     the same field, best set, visibility on (identify_global's use in bench_pipeline_core)
//   lshape     a non-convex (L-shaped) field, report_all
//   nofield    no field, report_all
// Then synthetic maps (dumped, and timed as "synthetic"), for the paths the scans above do not take:
// square (4 twins), 3 and 5 beacons (asymmetric), 9, 16 and 30 random beacons (generic pair windows,
// "known" loop, x-strip search), a laser mounted with an offset, convex / L-shaped / no fields,
// clutter, range-only and bearing-only observations, and both configs (report_all / visibility).
// --save writes every hypothesis of every scan and variant (order, pose, covariance, cost, counts,
// assignment) as text with 17 digits; --compare reads such a file and counts the lines that differ
// (the "hypotheses unchanged" check of an optimisation: 0 means bit-identical output).
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <limits>
#include <functional>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "../cpp/src/identify_engine.hpp"
#include "beaconloc/pipeline.hpp"
#include "beaconloc/raycast.hpp"
#include "bench_scene.hpp"

using namespace beaconloc;
using bench::median_ns;

namespace {

void dump(std::ostream& os, const char* variant, int scan, const std::vector<Hypothesis>& h, int n) {
  char buf[256];
  std::snprintf(buf, sizeof buf, "%s %d n=%d\n", variant, scan, n);
  os << buf;
  for (int i = 0; i < n; ++i) {
    const PoseEstimate& e = h[i].estimate;
    std::snprintf(buf, sizeof buf, "  %.17g %.17g %.17g cost %.17g m %d miss %d s %.17g w %d it %d u %d |", e.pose.x,
                  e.pose.y, e.pose.theta, e.cost, h[i].n_matched, h[i].n_missed, h[i].score, int(h[i].weak),
                  e.iterations, e.n_used);
    os << buf;
    for (double v : e.cov.m) {
      std::snprintf(buf, sizeof buf, " %.17g", v);
      os << buf;
    }
    os << " |";
    for (int b : h[i].beacon_of_obs) os << ' ' << b;
    os << '\n';
  }
}

}  // namespace

int main(int argc, char** argv) {
  int n_scans = 2000;
  const char* save = nullptr;
  const char* compare = nullptr;
  const char* only = nullptr;
  int repeats = 9;
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--scans") && i + 1 < argc) n_scans = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--save") && i + 1 < argc) save = argv[++i];
    else if (!std::strcmp(argv[i], "--compare") && i + 1 < argc) compare = argv[++i];
    else if (!std::strcmp(argv[i], "--repeats") && i + 1 < argc) repeats = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--only") && i + 1 < argc) only = argv[++i];
  }
  // Scene and scans: as bench_pipeline_core.cpp (bench_scene.hpp)
  const bench::Scans S = bench::make_scans(n_scans);
  const LocalizerConfig& cfg = S.cfg;
  const std::vector<double>& ranges = S.ranges;
  const std::vector<double>& angles = S.angles;
  const int n = cfg.lidar.n_rays;
  std::vector<double> z(ranges.size());
  std::vector<std::vector<Observation>> dets(n_scans);
  size_t n_det = 0;
  for (int k = 0; k < n_scans; ++k) {
    normalize_ranges(&ranges[static_cast<size_t>(k) * n], n, 0.0, 6.0, &z[static_cast<size_t>(k) * n]);
    for (const Detection& d : detect_beacons(&z[static_cast<size_t>(k) * n], angles.data(), nullptr, nullptr, n,
                                             true, cfg.detector))
      dets[k].push_back(d.obs);
    n_det += dets[k].size();
  }

  struct Variant {
    const char* name;
    IdentifyConfig cfg;
  };
  std::vector<Variant> variants(4);
  variants[0] = {"pipeline", cfg.identify};
  variants[0].cfg.report_all = true;
  variants[0].cfg.use_visibility = false;
  variants[1] = {"public", cfg.identify};
  variants[2] = {"lshape", variants[0].cfg};
  variants[2].cfg.field = {{-0.85, -0.60}, {0.85, -0.60}, {0.85, 0.0}, {0.0, 0.0}, {0.0, 0.60}, {-0.85, 0.60}};
  variants[3] = {"nofield", variants[0].cfg};
  variants[3].cfg.field.clear();

  std::printf("%d scans, %.2f detections/scan\n", n_scans, double(n_det) / n_scans);
  std::ostringstream out_text;
  volatile double sink = 0;
  const int R = std::max(1, repeats);
  for (const Variant& v : variants) {
    if (only && std::strcmp(only, v.name)) continue;
    detail::IdentifyEngine eng(cfg.beacons.data(), 4, cfg.lidar.T_base_laser, v.cfg);
    std::vector<Hypothesis> hyps;
    long n_h = 0;
    for (int k = 0; k < n_scans; ++k) {
      const int nh = eng.identify(dets[k].data(), static_cast<int>(dets[k].size()), hyps);
      n_h += nh;
      dump(out_text, v.name, k, hyps, nh);
    }
    const double t = median_ns(n_scans, R, [&] {
      for (int k = 0; k < n_scans; ++k) sink = sink + eng.identify(dets[k].data(), static_cast<int>(dets[k].size()), hyps);
    });
    std::printf("IdentifyEngine::identify %-10s %8.1f ns/call  (%.2f hypotheses/call)\n", v.name, t,
                double(n_h) / n_scans);
  }
  // Synthetic maps and observations (range sigma 1 cm, bearing 5 mrad; dropouts, clutter, some
  // observations with one component only).
  if (!only || !std::strcmp(only, "synthetic")) {
    std::mt19937 g(11);
    std::uniform_real_distribution<double> u01(0.0, 1.0);
    std::normal_distribution<double> nn;
    const Pose2 T_bl{0.05, -0.02, 0.1};
    struct Map {
      const char* name;
      std::vector<Beacon> b;
    };
    std::vector<Map> maps;
    maps.push_back({"square", {{1, 1.0, 1.0, 0.05}, {2, -1.0, 1.0, 0.05}, {3, -1.0, -1.0, 0.05}, {4, 1.0, -1.0, 0.05}}});
    maps.push_back({"three", {{1, 1.5, 1.0, 0.05}, {2, -1.5, 0.8, 0.05}, {3, 0.2, -1.0, 0.05}}});
    maps.push_back({"asym5", {{1, 0.9, 0.65, 0.05}, {2, -0.9, 0.65, 0.05}, {3, -0.9, -0.65, 0.05},
                              {4, 0.9, -0.65, 0.05}, {5, 0.35, 0.65, 0.05}}});
    for (int nb : {9, 16, 30}) {
      Map m{nb == 9 ? "rand9" : nb == 16 ? "rand16" : "rand30", {}};
      for (int i = 0; i < nb; ++i) m.b.push_back({i + 1, -3.0 + 6.0 * u01(g), -2.0 + 4.0 * u01(g), 0.05});
      maps.push_back(m);
    }
    const std::vector<std::vector<Vec2>> fields = {
        {{-1.2, -1.0}, {1.2, -1.0}, {1.2, 1.0}, {-1.2, 1.0}},                            // rectangle
        {{-1.2, -1.0}, {1.2, -1.0}, {1.2, 0.0}, {0.0, 0.0}, {0.0, 1.0}, {-1.2, 1.0}},    // L
        {{0.0, -1.3}, {1.3, -0.5}, {1.1, 0.9}, {-0.4, 1.2}, {-1.3, 0.2}},               // convex pentagon
        {}};
    long n_calls = 0;
    double t_syn = 0;
    for (const Map& mp : maps)
      for (size_t fi = 0; fi < fields.size(); ++fi)
        for (int vis = 0; vis < 2; ++vis) {
          IdentifyConfig ic;
          ic.field = fields[fi];
          ic.report_all = !vis;
          ic.use_visibility = vis;
          ic.range_max = 6.0;
          const int nb = static_cast<int>(mp.b.size());
          detail::IdentifyEngine eng(mp.b.data(), nb, T_bl, ic);
          std::vector<Hypothesis> hyps;
          for (int k = 0; k < 150; ++k) {
            const Pose2 X{-1.1 + 2.2 * u01(g), -0.9 + 1.8 * u01(g), -kPi + 2 * kPi * u01(g)};
            const Pose2 L = X * T_bl;
            std::vector<Observation> o;
            auto add = [&](double x, double y, int kind) {
              const double dx = x - L.x, dy = y - L.y, r = std::hypot(dx, dy);
              if (r > 6.0 || r < 0.1) return;
              Observation ob;
              ob.range = r + 0.01 * nn(g);
              ob.bearing = wrap_angle(std::atan2(dy, dx) - L.theta + 0.005 * nn(g));
              ob.var_range = 1e-4;
              ob.var_bearing = 2.5e-5;
              if (kind == 1) ob.range = std::numeric_limits<double>::quiet_NaN();
              if (kind == 2) ob.bearing = std::numeric_limits<double>::quiet_NaN();
              o.push_back(ob);
            };
            for (const Beacon& b : mp.b)
              if (u01(g) < 0.85) add(b.x, b.y, u01(g) < 0.05 ? 1 + (u01(g) < 0.5) : 0);
            const int n_clutter = static_cast<int>(4 * u01(g));
            for (int c = 0; c < n_clutter; ++c) add(-3.0 + 6.0 * u01(g), -2.0 + 4.0 * u01(g), 0);
            std::shuffle(o.begin(), o.end(), g);
            const auto t0 = std::chrono::steady_clock::now();
            const int nh = eng.identify(o.data(), static_cast<int>(o.size()), hyps);
            t_syn += std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
            ++n_calls;
            char name[64];
            std::snprintf(name, sizeof name, "%s/f%d/v%d", mp.name, int(fi), vis);
            dump(out_text, name, k, hyps, nh);
          }
        }
    std::printf("IdentifyEngine::identify %-10s %8.1f ns/call  (%ld calls, once each)\n", "synthetic", t_syn / n_calls * 1e9,
                n_calls);
  }
  const std::string text = out_text.str();
  if (save) {
    std::ofstream f(save);
    f << text;
  }
  if (compare) {
    std::ifstream f(compare);
    if (!f) {
      std::printf("cannot read %s\n", compare);
      return 1;
    }
    std::istringstream mine(text);
    std::string a, b;
    long lines = 0, differ = 0;
    while (true) {
      const bool ga = static_cast<bool>(std::getline(f, a)), gb = static_cast<bool>(std::getline(mine, b));
      if (!ga && !gb) break;
      ++lines;
      if (ga != gb || a != b) {
        if (differ < 5) std::printf("  differs: old [%s]\n           new [%s]\n", a.c_str(), b.c_str());
        ++differ;
      }
    }
    std::printf("compare with %s: %ld of %ld lines differ\n", compare, differ, lines);
  }
  return 0;
}
