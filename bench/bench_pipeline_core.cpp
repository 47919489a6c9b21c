// Direct C++ timing of the single-scan pipeline and its stages (no Python), single core.
//   g++ -std=c++17 -O3 -DBEACONLOC_VERSION=\"0\" -Icpp/include bench/bench_pipeline_core.cpp cpp/src/*.cpp -o /tmp/bench_pipeline_core
//   /tmp/bench_pipeline_core [--scans N] [--repeats K] [--clutter K] [--save FILE] [--compare FILE]
// Scans: bench_scene.hpp's (the SimTwo preset in the Robot@Factory Lite scene: 4 beacons and 10 clutter
// objects, the list of bench/bench_pipeline.py; robot poses uniform over the field). Times are medians over repeats of ns per scan of each stage run on its own:
// normalise, normalise + detect_batch, identify_global (public call, on each scan's detections),
// solve_pose (4 beacons + covariance, the scans whose 4 beacons were identified), ToTal,
// localize_batch (the whole pipeline, no prior); ScanPipeline::localize per call, also each scan
// timed on its own (median and quantiles over the scans of each scan's fastest repeat). Only the public API is used, so the same file
// builds against older sources too.
// --save writes every scan's fix (status, pose, covariance) as text; --compare reads such a file and
// prints the largest pose / covariance differences (the "results unchanged" check of an optimisation):
//   (build against the old sources) /tmp/bench_old --save /tmp/fixes_old.txt
//   (build against the new sources) /tmp/bench_pipeline_core --compare /tmp/fixes_old.txt
// Same --scans for both (the scans depend on it). An ambiguous fix of this rectangle has a half-turned
// twin of equal cost, and with > 2 equally good hypotheses which one is reported first is decided by
// rounding: those are counted separately.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <random>
#include <vector>

#include "beaconloc/pipeline.hpp"
#include "beaconloc/raycast.hpp"
#include "bench_scene.hpp"

using namespace beaconloc;
using bench::median_ns;

int main(int argc, char** argv) {
  int n_scans = 2000;
  const char* save = nullptr;
  const char* compare = nullptr;
  int n_clutter = 10;  // --clutter K: the scene with the first K clutter objects only (bench_scene.hpp)
  int repeats = 9;  // --repeats 1 (and few --scans) for a run under valgrind --tool=callgrind
  for (int i = 1; i < argc; ++i) {
    if (!std::strcmp(argv[i], "--scans") && i + 1 < argc) n_scans = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--save") && i + 1 < argc) save = argv[++i];
    else if (!std::strcmp(argv[i], "--compare") && i + 1 < argc) compare = argv[++i];
    else if (!std::strcmp(argv[i], "--repeats") && i + 1 < argc) repeats = std::atoi(argv[++i]);
    else if (!std::strcmp(argv[i], "--clutter") && i + 1 < argc) n_clutter = std::atoi(argv[++i]);
  }
  // Scene, configuration, poses and scans (bench_scene.hpp)
  bench::Scans S = bench::make_scans(n_scans, n_clutter);
  const LocalizerConfig& cfg = S.cfg;
  const std::vector<Pose2>& poses = S.poses;
  const std::vector<double>& ranges = S.ranges;
  const int n = cfg.lidar.n_rays;

  // Stage inputs, computed once
  const std::vector<double>& angles = S.angles;
  std::vector<double> z(ranges.size());
  for (int k = 0; k < n_scans; ++k)
    normalize_ranges(&ranges[static_cast<size_t>(k) * n], n, 0.0, 6.0, &z[static_cast<size_t>(k) * n]);
  std::vector<std::vector<Observation>> dets(n_scans);
  size_t n_det = 0;
  for (int k = 0; k < n_scans; ++k) {
    for (const Detection& d : detect_beacons(&z[static_cast<size_t>(k) * n], angles.data(), nullptr, nullptr, n,
                                             true, cfg.detector))
      dets[k].push_back(d.obs);
    n_det += dets[k].size();
  }
  std::vector<ScanFix> fixes(n_scans);
  localize_batch(ranges.data(), nullptr, n_scans, cfg, fixes.data());
  int n_ok = 0, n_amb = 0, n_good = 0;
  for (int k = 0; k < n_scans; ++k) {
    n_ok += fixes[k].status == FixStatus::ok;
    n_amb += fixes[k].status == FixStatus::ambiguous;
    if (fixes[k].status != FixStatus::no_fix) {
      const Pose2& p = fixes[k].estimate.pose;
      const double e = std::hypot(p.x - poses[k].x, p.y - poses[k].y);
      const double e2 = std::hypot(p.x + poses[k].x, p.y + poses[k].y);  // the half-turned twin
      n_good += std::min(e, e2) < 0.05;
    }
  }
  std::printf("%d clutter objects, %d scans, %.2f detections/scan; fixes: %d ok, %d ambiguous, %d no fix; %d within 5 cm (or its twin)\n",
              std::max(0, std::min(n_clutter, 10)), n_scans, double(n_det) / n_scans, n_ok, n_amb, n_scans - n_ok - n_amb, n_good);

  // Solver problems: the true beacons of each scan with a good fix, from the detections associated.
  std::vector<Observation> sobs;
  std::vector<Vec2> sb;
  std::vector<int> sstart;
  {
    PipelineWorkspace ws;
    for (int k = 0; k < n_scans; ++k) {
      const ScanFix f = localize_scan(&ranges[static_cast<size_t>(k) * n], nullptr, cfg, nullptr, nullptr, ws);
      int cnt = 0;
      for (size_t d = 0; d < ws.detections.size(); ++d) cnt += ws.beacon_of_detection[d] >= 0;
      if (f.status == FixStatus::no_fix || cnt != 4) continue;
      sstart.push_back(static_cast<int>(sobs.size()));
      for (size_t d = 0; d < ws.detections.size(); ++d) {
        const int m = ws.beacon_of_detection[d];
        if (m < 0) continue;
        sobs.push_back(ws.detections[d].obs);
        sb.push_back({cfg.beacons[m].x, cfg.beacons[m].y});
      }
    }
  }
  const int n_solve = static_cast<int>(sstart.size());

  volatile double sink = 0;
  const int R = std::max(1, repeats);
  const double t_norm = median_ns(n_scans, R, [&] {
    std::vector<double> out(n);
    for (int k = 0; k < n_scans; ++k) normalize_ranges(&ranges[static_cast<size_t>(k) * n], n, 0.0, 6.0, out.data());
    sink = sink + out[0];
  });
  std::vector<Detection> det_out;
  std::vector<int> det_scan;
  const double t_det = median_ns(n_scans, R, [&] {
    det_out.clear();
    det_scan.clear();
    detect_batch(ranges.data(), n_scans, n, angles.data(), nullptr, nullptr, false, true, 0.0, 6.0, cfg.detector,
                 det_out, det_scan);
    sink = sink + det_out.size();
  });
  const double t_id = median_ns(n_scans, R, [&] {
    for (int k = 0; k < n_scans; ++k)
      sink = sink + identify_global(dets[k].data(), static_cast<int>(dets[k].size()), cfg.beacons.data(), 4,
                                    cfg.lidar.T_base_laser, cfg.identify)
                        .size();
  });
  const double t_solve = median_ns(n_solve, R, [&] {
    for (int k = 0; k < n_solve; ++k)
      sink = sink + solve_pose(&sobs[sstart[k]], &sb[sstart[k]], 4, cfg.lidar.T_base_laser, nullptr).pose.x;
  });
  const double t_total = median_ns(n_solve, R, [&] {
    for (int k = 0; k < n_solve; ++k) {
      const double a[3] = {sobs[sstart[k]].bearing, sobs[sstart[k] + 1].bearing, sobs[sstart[k] + 2].bearing};
      sink = sink + total_triangulate(a, &sb[sstart[k]], cfg.lidar.T_base_laser).T_map_base.x;
    }
  });
  const double t_pipe = median_ns(n_scans, R, [&] {
    localize_batch(ranges.data(), nullptr, n_scans, cfg, fixes.data());
    sink = sink + fixes[0].estimate.pose.x;
  });
  std::printf("%-44s %9.1f ns/scan\n", "normalize_ranges", t_norm);
  std::printf("%-44s %9.1f ns/scan\n", "normalise + detect_batch", t_det);
  std::printf("%-44s %9.1f ns/scan\n", "identify_global (detections)", t_id);
  std::printf("%-44s %9.1f ns/call (%d problems)\n", "solve_pose 4 beacons + cov, no initial", t_solve, n_solve);
  std::printf("%-44s %9.1f ns/call\n", "total_triangulate", t_total);
  std::printf("%-44s %9.1f ns/scan\n", "localize_batch (full pipeline, no prior)", t_pipe);
  // One call per scan, as a robot's scans come: ScanPipeline (engines kept) against localize_scan.
  ScanPipeline pipe(cfg);
  PipelineWorkspace pws;
  const double t_one = median_ns(n_scans, R, [&] {
    for (int k = 0; k < n_scans; ++k)
      sink = sink + localize_scan(&ranges[static_cast<size_t>(k) * n], nullptr, cfg, nullptr, nullptr, pws).estimate.pose.x;
  });
  const double t_pipe_one = median_ns(n_scans, R, [&] {
    for (int k = 0; k < n_scans; ++k)
      sink = sink + pipe.localize(&ranges[static_cast<size_t>(k) * n], nullptr, nullptr, nullptr).estimate.pose.x;
  });
  std::printf("%-44s %9.1f ns/scan\n", "localize_scan, no prior, one call per scan", t_one);
  std::printf("%-44s %9.1f ns/scan\n", "ScanPipeline::localize, no prior, one call", t_pipe_one);
  // Per-scan times (the "median per scan"): each scan timed on its own, its fastest of the
  // repeats (scheduling noise only adds), then the distribution over the scans.
  {
    std::vector<double> best(static_cast<size_t>(n_scans), 1e300);
    for (int r = 0; r < R; ++r)
      for (int k = 0; k < n_scans; ++k) {
        const auto t0 = std::chrono::steady_clock::now();
        sink = sink + pipe.localize(&ranges[static_cast<size_t>(k) * n], nullptr, nullptr, nullptr).estimate.pose.x;
        const auto t1 = std::chrono::steady_clock::now();
        best[k] = std::min(best[k], std::chrono::duration<double>(t1 - t0).count() * 1e9);
      }
    std::sort(best.begin(), best.end());
    auto q = [&](double f) { return best[std::min(best.size() - 1, static_cast<size_t>(f * best.size()))]; };
    std::printf("%-44s %9.1f ns median (p10 %.0f, p90 %.0f, p99 %.0f)\n", "ScanPipeline::localize, per-scan times", q(0.5),
                q(0.1), q(0.9), q(0.99));
  }
  // The tracking case: the true pose as the prior (5 cm, 0.1 rad), one ScanPipeline call per scan.
  Cov3 P{};
  P.m[0] = P.m[4] = 0.05 * 0.05;
  P.m[8] = 0.1 * 0.1;
  std::vector<ScanFix> prior_fixes(n_scans);
  const double t_prior = median_ns(n_scans, R, [&] {
    for (int k = 0; k < n_scans; ++k)
      prior_fixes[k] = pipe.localize(&ranges[static_cast<size_t>(k) * n], nullptr, &poses[k], &P);
    sink = sink + prior_fixes[0].estimate.pose.x;
  });
  int p_ok = 0, p_good = 0;
  for (int k = 0; k < n_scans; ++k) {
    p_ok += prior_fixes[k].status == FixStatus::ok;
    const Pose2& q = prior_fixes[k].estimate.pose;
    p_good += prior_fixes[k].status == FixStatus::ok && std::hypot(q.x - poses[k].x, q.y - poses[k].y) < 0.05;
  }
  std::printf("%-44s %9.1f ns/scan (%d ok, %d within 5 cm)\n", "ScanPipeline::localize with a prior (tracking)", t_prior, p_ok,
              p_good);

  if (save) {
    FILE* f = std::fopen(save, "w");
    for (const ScanFix& x : fixes) {
      std::fprintf(f, "%d %d %d %d %.17g %.17g %.17g", int(x.status), x.n_detections, x.n_beacons, x.n_hypotheses,
                   x.estimate.pose.x, x.estimate.pose.y, x.estimate.pose.theta);
      for (double v : x.estimate.cov.m) std::fprintf(f, " %.17g", v);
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
    double dpos = 0, dth = 0, dcov = 0;
    int mism = 0, reordered = 0;
    for (const ScanFix& x : fixes) {
      int st, nd, nb, nh;
      double p[3], c[9];
      if (std::fscanf(f, "%d %d %d %d %lf %lf %lf", &st, &nd, &nb, &nh, &p[0], &p[1], &p[2]) != 7) break;
      for (double& v : c)
        if (std::fscanf(f, "%lf", &v) != 1) v = 0;
      if (st != int(x.status) || nd != x.n_detections || nb != x.n_beacons || nh != x.n_hypotheses) {
        ++mism;
        continue;
      }
      // An ambiguous fix of this rectangle has a half-turned twin of equal cost (up to rounding):
      // which one comes first is decided by rounding, so the twin counts as the same answer.
      const Pose2& q = x.estimate.pose;
      const bool twin = x.status == FixStatus::ambiguous &&
                        std::hypot(p[0] + q.x, p[1] + q.y) < std::hypot(p[0] - q.x, p[1] - q.y);
      const double sx = twin ? -1.0 : 1.0;
      const double dp = std::hypot(p[0] - sx * q.x, p[1] - sx * q.y);
      if (dp > 1e-6 && x.status == FixStatus::ambiguous && x.n_hypotheses > 2) {
        ++reordered;  // another of several equally good hypotheses came first
        continue;
      }
      dpos = std::max(dpos, dp);
      dth = std::max(dth, std::fabs(wrap_angle(p[2] - q.theta - (twin ? kPi : 0.0))));
      for (int i = 0; i < 9; ++i) {
        const double sign = (twin && (i == 2 || i == 5 || i == 6 || i == 7)) ? -1.0 : 1.0;  // x-theta, y-theta
        const double scale = std::sqrt(std::fabs(c[4 * (i / 3)] * c[4 * (i % 3)]));  // sqrt(c_ii c_jj)
        if (scale > 0) dcov = std::max(dcov, std::fabs(c[i] - sign * x.estimate.cov.m[i]) / scale);
      }
    }
    std::fclose(f);
    std::printf("compare with %s: %d scans differ in status/counts, %d ambiguous ones (> 2 hypotheses) report another\n"
                "  equally good hypothesis first; the others: max |dpos| %.2e m, |dtheta| %.2e rad, |dcov_ij| / sqrt(cov_ii cov_jj) %.2e\n",
                compare, mism, reordered, dpos, dth, dcov);
  }
  return 0;
}
