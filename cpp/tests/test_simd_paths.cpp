// The AVX2 + FMA paths (simd.hpp) against the portable ones (SSE2 / scalar) on the same inputs: the
// detector (fit passes, weights, covariance, normalisation) and the whole single-scan pipeline. They
// compute the same sums in another rounding, so every detection and fix must agree to rounding level.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <stdexcept>
#include <vector>

#include "../src/simd.hpp"
#include "beaconloc/detect.hpp"
#include "beaconloc/pipeline.hpp"
#include "beaconloc/raycast.hpp"

namespace {
using namespace beaconloc;

/// Restores the AVX2 switch at the end of a test.
struct SimdGuard {
  bool before = detail::avx2_enabled();
  ~SimdGuard() { detail::set_avx2_enabled(before); }
};

/// 360-ray SimTwo-like scans of the Robot@Factory Lite field with clutter, range noise sigma(d).
struct Scans {
  LocalizerConfig cfg;
  std::vector<double> ranges;
  int n_scans = 0;
  Scans(int count, unsigned seed) : n_scans(count) {
    const double B[4][2] = {{0.90, 0.65}, {-0.90, 0.65}, {-0.90, -0.65}, {0.90, -0.65}};
    Scene scene;
    for (int i = 0; i < 4; ++i) scene.circles.push_back({B[i][0], B[i][1], 0.05, i});
    scene.circles.push_back({0.30, -0.30, 0.03, -2});  // clutter: cylinders of other radii
    scene.circles.push_back({-0.45, 0.25, 0.08, -2});
    scene.segments.push_back({-0.3, -0.4, -0.1, -0.4, -2});  // a box face
    cfg.lidar.n_rays = 360;
    cfg.lidar.angle_min = -kPi;
    cfg.lidar.angle_increment = 2 * kPi / 359;
    cfg.lidar.range_min = 0.0;
    cfg.lidar.range_max = 6.0;
    cfg.detector.noise = {0.0, 0.0, 0.001524, 1.3103};
    cfg.detector.min_points = 2;
    for (int i = 0; i < 4; ++i) cfg.beacons.push_back({i + 1, B[i][0], B[i][1], 0.05});
    cfg.identify.field = {{-0.85, -0.60}, {0.85, -0.60}, {0.85, 0.60}, {-0.85, 0.60}};
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> ux(-0.75, 0.75), uy(-0.5, 0.5), ut(-kPi, kPi);
    std::normal_distribution<double> n01;
    std::vector<Pose2> poses;
    while (static_cast<int>(poses.size()) < count) {
      const Pose2 p{ux(rng), uy(rng), ut(rng)};
      if (std::hypot(p.x - 0.30, p.y + 0.30) > 0.15 && std::hypot(p.x + 0.45, p.y - 0.25) > 0.2 &&
          std::hypot(p.x + 0.2, p.y + 0.4) > 0.15)
        poses.push_back(p);
    }
    ranges.resize(static_cast<size_t>(count) * 360);
    std::vector<int> tags(ranges.size());
    cast_scans(scene, poses.data(), poses.size(), cfg.lidar.T_base_laser, {-kPi, 2 * kPi / 359, 360}, 6.0,
               ranges.data(), tags.data());
    for (double& r : ranges)
      r = (std::isfinite(r) && r > 0) ? std::max(1e-3, r + cfg.detector.noise.sigma(r) * n01(rng)) : -1.0;
  }
};

void expect_near_rel(double a, double b, double rel, const char* what) {
  EXPECT_LE(std::fabs(a - b), rel * std::max(std::fabs(a), std::fabs(b)) + 1e-300) << what << ": " << a << " vs " << b;
}

TEST(SimdPaths, DetectionsAgree) {
  if (!detail::cpu_has_avx2_fma()) GTEST_SKIP() << "this CPU has no AVX2 + FMA: only the portable path exists";
  SimdGuard guard;
  const Scans S(300, 11);
  std::vector<double> angles(360);
  for (int i = 0; i < 360; ++i) angles[i] = S.cfg.lidar.ray_angle(i);
  std::vector<Detection> fast, portable;
  std::vector<int> fast_scan, portable_scan;
  detail::set_avx2_enabled(true);
  detect_batch(S.ranges.data(), S.n_scans, 360, angles.data(), nullptr, nullptr, false, true, 0.0, 6.0, S.cfg.detector,
               fast, fast_scan);
  detail::set_avx2_enabled(false);
  detect_batch(S.ranges.data(), S.n_scans, 360, angles.data(), nullptr, nullptr, false, true, 0.0, 6.0, S.cfg.detector,
               portable, portable_scan);
  ASSERT_GT(fast.size(), 600u);  // about 4 beacons a scan, some clutter
  ASSERT_EQ(fast.size(), portable.size());
  for (size_t i = 0; i < fast.size(); ++i) {
    ASSERT_EQ(fast_scan[i], portable_scan[i]);
    ASSERT_EQ(fast[i].first_ray, portable[i].first_ray);
    ASSERT_EQ(fast[i].n_points, portable[i].n_points);
    expect_near_rel(fast[i].obs.range, portable[i].obs.range, 1e-9, "range");
    EXPECT_NEAR(fast[i].obs.bearing, portable[i].obs.bearing, 1e-9);
    expect_near_rel(fast[i].obs.var_range, portable[i].obs.var_range, 1e-6, "var_range");
    expect_near_rel(fast[i].obs.var_bearing, portable[i].obs.var_bearing, 1e-6, "var_bearing");
    EXPECT_NEAR(fast[i].rms_residual, portable[i].rms_residual, 1e-4);
  }
}

TEST(SimdPaths, PipelineFixesAgree) {
  if (!detail::cpu_has_avx2_fma()) GTEST_SKIP() << "this CPU has no AVX2 + FMA: only the portable path exists";
  SimdGuard guard;
  const Scans S(200, 12);
  std::vector<ScanFix> fast(S.n_scans), portable(S.n_scans);
  detail::set_avx2_enabled(true);
  localize_batch(S.ranges.data(), nullptr, S.n_scans, S.cfg, fast.data());
  detail::set_avx2_enabled(false);
  localize_batch(S.ranges.data(), nullptr, S.n_scans, S.cfg, portable.data());
  int with_pose = 0;
  for (int k = 0; k < S.n_scans; ++k) {
    ASSERT_EQ(fast[k].status, portable[k].status) << "scan " << k;
    ASSERT_EQ(fast[k].n_detections, portable[k].n_detections) << "scan " << k;
    if (fast[k].status == FixStatus::no_fix) continue;
    ++with_pose;
    const Pose2 &a = fast[k].estimate.pose, &b = portable[k].estimate.pose;
    // the rectangle's ambiguous fixes: either twin may come first, mirrored through the origin
    const double d = std::min(std::hypot(a.x - b.x, a.y - b.y), std::hypot(a.x + b.x, a.y + b.y));
    EXPECT_LT(d, 1e-9) << "scan " << k;
  }
  EXPECT_GT(with_pose, S.n_scans / 2);
}

TEST(SimdPaths, BatchOfScansEqualsScanByScan) {
  // localize_batch detects groups of scans together (their fits share AVX2 lanes): the same fixes as
  // one ScanPipeline::localize per scan, but for rounding; 75 scans = two full groups and a partial one
  const Scans S(75, 13);
  std::vector<ScanFix> batch(S.n_scans);
  localize_batch(S.ranges.data(), nullptr, S.n_scans, S.cfg, batch.data());
  ScanPipeline pipe(S.cfg);
  int with_pose = 0;
  for (int k = 0; k < S.n_scans; ++k) {
    const ScanFix one = pipe.localize(&S.ranges[static_cast<size_t>(k) * 360], nullptr, nullptr, nullptr);
    ASSERT_EQ(batch[k].status, one.status) << "scan " << k;
    ASSERT_EQ(batch[k].n_detections, one.n_detections) << "scan " << k;
    ASSERT_EQ(batch[k].n_beacons, one.n_beacons) << "scan " << k;
    ASSERT_EQ(batch[k].n_hypotheses, one.n_hypotheses) << "scan " << k;
    if (one.status == FixStatus::no_fix) continue;
    ++with_pose;
    const Pose2 &a = batch[k].estimate.pose, &b = one.estimate.pose;
    const double d = std::min(std::hypot(a.x - b.x, a.y - b.y), std::hypot(a.x + b.x, a.y + b.y));
    EXPECT_LT(d, 1e-9) << "scan " << k;
  }
  EXPECT_GT(with_pose, S.n_scans / 2);
}

TEST(SimdPaths, BatchOfNoScansOrNullBuffers) {
  const Scans S(2, 14);
  ScanPipeline pipe(S.cfg);
  ScanFix fix;
  pipe.localize_batch(S.ranges.data(), nullptr, 0, &fix);   // nothing to do
  pipe.localize_batch(S.ranges.data(), nullptr, -3, &fix);
  EXPECT_EQ(fix.status, FixStatus::no_fix);                  // untouched
  EXPECT_THROW(pipe.localize_batch(nullptr, nullptr, 2, &fix), std::invalid_argument);
  EXPECT_THROW(pipe.localize_batch(S.ranges.data(), nullptr, 2, nullptr), std::invalid_argument);
}

TEST(SimdPaths, SwitchReportsPreviousStateAndNeedsTheCpu) {
  SimdGuard guard;
  detail::set_avx2_enabled(false);
  EXPECT_FALSE(detail::avx2_enabled());
  EXPECT_FALSE(detail::set_avx2_enabled(true));
  EXPECT_EQ(detail::avx2_enabled(), detail::cpu_has_avx2_fma());
}

}  // namespace
