// detect_batch's AVX2 path fits the candidate runs of up to 32 scans four at a time, one run per
// vector lane (fit_lanes in detect.cpp); single scans (detect_beacons, the engine) and the portable
// path fit one run at a time (fit_circle). Both must make the same decisions: the same detections,
// values equal up to rounding. Scans here are chosen to reach the lane path's corners: many
// candidate runs a scan, runs of 1 to > 64 returns side by side (the longest are fit on their own),
// fits that stop at max_iterations or are rejected early, dim rays gated per scan, batches that
// are not a multiple of the group size, times and intensities per scan.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <random>
#include <vector>

#include "../src/simd.hpp"
#include "beaconloc/detect.hpp"
#include "beaconloc/raycast.hpp"

namespace {
using namespace beaconloc;

struct SimdGuard {
  bool before = detail::avx2_enabled();
  ~SimdGuard() { detail::set_avx2_enabled(before); }
};

/// Scans of a cluttered field cast from random poses: rows of n ranges (no return = -1), with
/// range noise sigma(d), per-ray intensities (beacons bright) and per-scan ray times.
struct Field {
  RayFan fan;
  std::vector<double> ranges, intensities, times, angles;
  int n_scans = 0;
  Field(int count, unsigned seed, const Scene& scene, const RayFan& f, double noise) : fan(f), n_scans(count) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> ux(-0.7, 0.7), uy(-0.45, 0.45), ut(-kPi, kPi);
    std::normal_distribution<double> n01;
    std::vector<Pose2> poses;
    while (static_cast<int>(poses.size()) < count) {
      const Pose2 p{ux(rng), uy(rng), ut(rng)};
      bool clear = true;
      for (const Circle& c : scene.circles) clear = clear && std::hypot(p.x - c.cx, p.y - c.cy) > c.r + 0.1;
      if (clear) poses.push_back(p);
    }
    const size_t n = static_cast<size_t>(fan.n_rays);
    ranges.resize(count * n);
    std::vector<int> tags(ranges.size());
    cast_scans(scene, poses.data(), poses.size(), Pose2{}, fan, 6.0, ranges.data(), tags.data());
    intensities.resize(ranges.size());
    times.resize(ranges.size());
    for (size_t i = 0; i < ranges.size(); ++i) {
      double& r = ranges[i];
      r = (std::isfinite(r) && r > 0) ? std::max(1e-3, r + noise * std::exp(1.31 * r) * n01(rng)) : -1.0;
      intensities[i] = tags[i] >= 0 ? 900.0 + 50.0 * n01(rng) : 200.0 + 50.0 * n01(rng);
      times[i] = 1e-4 * static_cast<double>(i % n) + 0.1 * static_cast<double>(i / n);
    }
    angles.resize(n);
    for (size_t i = 0; i < n; ++i) angles[i] = fan.angle(static_cast<int>(i));
  }
};

/// The Robot@Factory field: 4 beacons of radius R, cylinders of other radii, boxes.
Scene factory(double R, int extra_cylinders, unsigned seed) {
  Scene s;
  const double B[4][2] = {{0.90, 0.65}, {-0.90, 0.65}, {-0.90, -0.65}, {0.90, -0.65}};
  for (int i = 0; i < 4; ++i) s.circles.push_back({B[i][0], B[i][1], R, i});
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ur(0.01, 0.2);
  for (int i = 0; i < extra_cylinders; ++i) s.circles.push_back({ux(rng), uy(rng), ur(rng), -2});
  for (int i = 0; i < extra_cylinders / 2; ++i) {  // short wall pieces and box faces
    const double x = ux(rng), y = uy(rng), a = ur(rng) * 15.0, l = ur(rng);
    s.segments.push_back({x, y, x + l * std::cos(a), y + l * std::sin(a), -2});
  }
  return s;
}

void expect_same(const std::vector<Detection>& a, const std::vector<int>& sa, const std::vector<Detection>& b,
                 const std::vector<int>& sb, const char* what) {
  ASSERT_EQ(a.size(), b.size()) << what;
  ASSERT_EQ(sa, sb) << what;
  for (size_t i = 0; i < a.size(); ++i) {
    SCOPED_TRACE(testing::Message() << what << ", detection " << i << " (scan " << sa[i] << ")");
    ASSERT_EQ(a[i].first_ray, b[i].first_ray);
    ASSERT_EQ(a[i].last_ray, b[i].last_ray);
    ASSERT_EQ(a[i].n_points, b[i].n_points);
    EXPECT_NEAR(a[i].obs.range, b[i].obs.range, 1e-9 * a[i].obs.range);
    EXPECT_NEAR(a[i].obs.bearing, b[i].obs.bearing, 1e-9);
    EXPECT_NEAR(a[i].obs.var_range, b[i].obs.var_range, 1e-6 * a[i].obs.var_range);
    EXPECT_NEAR(a[i].obs.var_bearing, b[i].obs.var_bearing, 1e-6 * a[i].obs.var_bearing);
    EXPECT_NEAR(a[i].obs.cov_range_bearing, b[i].obs.cov_range_bearing,
                1e-6 * std::sqrt(a[i].obs.var_range * a[i].obs.var_bearing));
    EXPECT_NEAR(a[i].rms_residual, b[i].rms_residual, 1e-6 * (1.0 + a[i].rms_residual));
    EXPECT_EQ(a[i].obs.time_offset, b[i].obs.time_offset);
    EXPECT_EQ(a[i].mean_intensity, b[i].mean_intensity);
    EXPECT_EQ(a[i].occluded, b[i].occluded);
  }
}

/// detect_batch (AVX2: the lanes) against detect_beacons scan by scan (one fit at a time) and
/// against the portable batch; returns the batch's detections.
/// (compare_portable false: only the first, for configs where FMA rounding alone flips a borderline
/// decision between the AVX2 and portable paths, e.g. the rank-1 fit of a single return.)
std::vector<Detection> check_paths(const Field& F, const DetectorConfig& cfg, bool with_inten, bool with_times,
                                   int n_scans = -1, bool compare_portable = true) {
  SimdGuard guard;
  const int n = F.fan.n_rays, S = n_scans < 0 ? F.n_scans : n_scans;
  const double* inten = with_inten ? F.intensities.data() : nullptr;
  const double* times = with_times ? F.times.data() : nullptr;
  std::vector<Detection> lanes, single, portable;
  std::vector<int> lanes_scan, single_scan, portable_scan;
  detail::set_avx2_enabled(true);
  detect_batch(F.ranges.data(), S, n, F.angles.data(), inten, times, true, true, 0.0, 6.0, cfg, lanes, lanes_scan);
  std::vector<double> z(n);
  for (int s = 0; s < S; ++s) {
    const size_t off = static_cast<size_t>(s) * n;
    normalize_ranges(F.ranges.data() + off, n, 0.0, 6.0, z.data());
    for (const Detection& d : detect_beacons(z.data(), F.angles.data(), inten ? inten + off : nullptr,
                                             times ? times + off : nullptr, n, true, cfg)) {
      single.push_back(d);
      single_scan.push_back(s);
    }
  }
  expect_same(lanes, lanes_scan, single, single_scan, "batch (lanes) vs single scans");
  if (!compare_portable) return lanes;
  detail::set_avx2_enabled(false);
  detect_batch(F.ranges.data(), S, n, F.angles.data(), inten, times, true, true, 0.0, 6.0, cfg, portable, portable_scan);
  expect_same(lanes, lanes_scan, portable, portable_scan, "batch (lanes) vs portable batch");
  return lanes;
}

DetectorConfig simtwo(double R) {
  DetectorConfig c;
  c.radius = R;
  c.noise = {0.0, 0.0, 0.001524, 1.3103};
  c.min_points = 2;
  return c;
}

TEST(DetectLanes, ManyCandidateRunsPerScan) {
  if (!detail::cpu_has_avx2_fma()) GTEST_SKIP() << "no AVX2 + FMA: no lanes";
  const Field F(70, 3, factory(0.05, 24, 5), RayFan{-kPi, 2 * kPi / 359, 360}, 0.0015);  // 2 groups + 6
  const std::vector<Detection> d = check_paths(F, simtwo(0.05), true, true);
  EXPECT_GT(d.size(), 70u);  // the beacons not hidden by the clutter, and clutter of about their radius
}

TEST(DetectLanes, RunsOfVeryDifferentLengths) {
  if (!detail::cpu_has_avx2_fma()) GTEST_SKIP() << "no AVX2 + FMA: no lanes";
  // 0.25-degree rays, beacons of radius 0.3 (up to ~140 returns near, a few far) and small cylinders
  Scene s;
  s.circles = {{1.6, 1.2, 0.3, 0}, {-1.6, 1.2, 0.3, 1}, {-1.6, -1.2, 0.3, 2}, {1.6, -1.2, 0.3, 3},
               {0.6, 0.0, 0.28, -2}, {-0.5, 0.5, 0.02, -2}, {0.2, -0.7, 0.33, -2}};
  const Field F(40, 4, s, RayFan{-kPi, 2 * kPi / 1439, 1440}, 0.0015);
  DetectorConfig cfg = simtwo(0.3);
  cfg.min_points = 1;  // also single-return runs: a degenerate fit (rank-1 information)
  const std::vector<Detection> d = check_paths(F, cfg, false, true);
  int longest = 0, shortest = 1 << 30;
  for (const Detection& x : d) {
    longest = std::max(longest, x.n_points);
    shortest = std::min(shortest, x.n_points);
  }
  EXPECT_GT(longest, 64);  // fit on its own, beside the lanes
  EXPECT_LT(shortest, 16);
}

TEST(DetectLanes, FitsThatStopEarlyOrAreRejected) {
  if (!detail::cpu_has_avx2_fma()) GTEST_SKIP() << "no AVX2 + FMA: no lanes";
  const Field F(33, 6, factory(0.05, 16, 7), RayFan{-kPi, 2 * kPi / 719, 720}, 0.0015);
  for (int it : {1, 2, 3}) {  // the fit ends at max_iterations
    SCOPED_TRACE(testing::Message() << "max_iterations " << it);
    DetectorConfig cfg = simtwo(0.05);
    cfg.max_iterations = it;
    check_paths(F, cfg, false, false);
  }
  DetectorConfig tight = simtwo(0.05);  // most runs rejected by the residual gate, many early
  tight.max_residual = 0.3;
  tight.width_tolerance = 3.0;  // more (and wider) candidates reach the fit
  {
    SCOPED_TRACE("tight residual gate");
    check_paths(F, tight, false, false);
  }
  DetectorConfig loose = simtwo(0.05);
  loose.max_residual = std::numeric_limits<double>::infinity();  // no residual test, no early rejection
  loose.min_points = 1;
  SCOPED_TRACE("no residual gate");
  check_paths(F, loose, true, false, -1, false);
}

TEST(DetectLanes, DimRaysGatedPerScanAndOddBatchSizes) {
  if (!detail::cpu_has_avx2_fma()) GTEST_SKIP() << "no AVX2 + FMA: no lanes";
  const Field F(65, 8, factory(0.05, 12, 9), RayFan{-kPi, 2 * kPi / 359, 360}, 0.0015);
  DetectorConfig cfg = simtwo(0.05);
  cfg.min_ray_intensity = 500.0;  // only the (bright) beacons' rays are returns
  cfg.min_intensity = 600.0;
  const std::vector<Detection> d = check_paths(F, cfg, true, true);
  for (const Detection& x : d) EXPECT_GE(x.mean_intensity, 600.0);
  for (int count : {1, 2, 31, 32, 33, 65}) {
    SCOPED_TRACE(testing::Message() << count << " scans");
    check_paths(F, simtwo(0.05), true, true, count);
  }
}

}  // namespace
