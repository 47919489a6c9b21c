// The single-scan pipeline on ray-cast scans: exact poses, ambiguity on a symmetric layout,
// prior resolution, ray refinement, and no_fix on bad scans.
#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

#include "beaconloc/beaconloc.hpp"

using namespace beaconloc;

namespace {

LocalizerConfig config_for(const std::vector<Beacon>& beacons) {
  LocalizerConfig c;
  c.lidar = LidarGeometry{};  // SimTwo ranger2d: 360 rays, -pi .. pi in steps of 2 pi / 359, 6 m
  c.beacons = beacons;
  c.detector.radius = 0.05;
  c.detector.noise = RangeNoise{0.001, 0, 0, 0};
  c.identify.field = {{-0.85, -0.6}, {0.85, -0.6}, {0.85, 0.6}, {-0.85, 0.6}};
  return c;
}

std::vector<double> scan_from(const std::vector<Beacon>& beacons, const Pose2& T_map_base, const LocalizerConfig& c,
                              double sigma = 0.0, unsigned seed = 1) {
  Scene scene;
  for (size_t i = 0; i < beacons.size(); ++i)
    scene.circles.push_back({beacons[i].x, beacons[i].y, beacons[i].radius, static_cast<int>(i)});
  std::vector<double> ranges(c.lidar.n_rays);
  std::vector<int> tags(c.lidar.n_rays);
  cast_scan(scene, T_map_base * c.lidar.T_base_laser, RayFan{c.lidar.angle_min, c.lidar.angle_increment, c.lidar.n_rays},
            c.lidar.range_max, ranges.data(), tags.data());
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0.0, 1.0);
  for (double& r : ranges) r = std::isfinite(r) ? r + sigma * n(rng) : -1.0;  // SimTwo: -1 = no return
  return ranges;
}

const std::vector<Beacon> kRectangle = {{1, 0.9, 0.65, 0.05}, {2, -0.9, 0.65, 0.05}, {3, -0.9, -0.65, 0.05},
                                        {4, 0.9, -0.65, 0.05}};
const std::vector<Beacon> kAsym5 = {{1, 0.9, 0.65, 0.05}, {2, -0.9, 0.65, 0.05}, {3, -0.9, -0.65, 0.05},
                                    {4, 0.9, -0.65, 0.05}, {5, 0.35, 0.65, 0.05}};

}  // namespace

TEST(Pipeline, AsymmetricLayoutExactFromNoiseFreeScan) {
  LocalizerConfig c = config_for(kAsym5);
  c.lidar.T_base_laser = {0.1, -0.02, 0.4};
  PipelineWorkspace ws;
  const Pose2 truth{0.31, -0.22, 2.1};
  const auto ranges = scan_from(kAsym5, truth, c);
  const ScanFix f = localize_scan(ranges.data(), nullptr, c, nullptr, nullptr, ws);
  ASSERT_EQ(f.status, FixStatus::ok);
  EXPECT_EQ(f.n_beacons, 5);
  EXPECT_EQ(f.n_hypotheses, 1);
  EXPECT_NEAR(f.estimate.pose.x, truth.x, 1e-7);
  EXPECT_NEAR(f.estimate.pose.y, truth.y, 1e-7);
  EXPECT_NEAR(wrap_angle(f.estimate.pose.theta - truth.theta), 0.0, 1e-7);
}

TEST(Pipeline, RectangleIsAmbiguousAndAPriorResolvesIt) {
  LocalizerConfig c = config_for(kRectangle);
  PipelineWorkspace ws;
  const Pose2 truth{0.4, 0.2, 0.3};
  const auto ranges = scan_from(kRectangle, truth, c);
  const ScanFix g = localize_scan(ranges.data(), nullptr, c, nullptr, nullptr, ws);
  EXPECT_EQ(g.status, FixStatus::ambiguous);
  EXPECT_EQ(g.n_hypotheses, 2);
  Pose2 prior{0.5, 0.1, 0.5};
  Cov3 P;
  P(0, 0) = P(1, 1) = 0.04;
  P(2, 2) = 0.25;
  const ScanFix f = localize_scan(ranges.data(), nullptr, c, &prior, &P, ws);
  ASSERT_EQ(f.status, FixStatus::ok);
  EXPECT_EQ(f.source, FixSource::prior);
  EXPECT_NEAR(f.estimate.pose.x, truth.x, 1e-7);
  EXPECT_NEAR(f.estimate.pose.y, truth.y, 1e-7);
}

TEST(Pipeline, RayRefinementDoesNotHurtAndCovarianceIsSane) {
  // Monte-Carlo: the refined pose error is consistent with its covariance (mean NEES near 3).
  LocalizerConfig c = config_for(kAsym5);
  c.detector.noise = RangeNoise{0.005, 0, 0, 0};
  PipelineWorkspace ws;
  const Pose2 truth{-0.2, 0.1, -1.0};
  double nees = 0.0;
  int n = 0;
  for (unsigned s = 0; s < 300; ++s) {
    const auto ranges = scan_from(kAsym5, truth, c, 0.005, s + 10);
    const ScanFix f = localize_scan(ranges.data(), nullptr, c, nullptr, nullptr, ws);
    if (f.status != FixStatus::ok) continue;
    const double e[3] = {f.estimate.pose.x - truth.x, f.estimate.pose.y - truth.y,
                         wrap_angle(f.estimate.pose.theta - truth.theta)};
    // NEES with the 3x3 inverse by Cholesky-free cofactors
    const double* S = f.estimate.cov.m;
    const double c00 = S[4] * S[8] - S[5] * S[7], c01 = S[5] * S[6] - S[3] * S[8], c02 = S[3] * S[7] - S[4] * S[6];
    const double det = S[0] * c00 + S[1] * c01 + S[2] * c02;
    const double inv[9] = {c00 / det, (S[2] * S[7] - S[1] * S[8]) / det, (S[1] * S[5] - S[2] * S[4]) / det,
                           c01 / det, (S[0] * S[8] - S[2] * S[6]) / det, (S[2] * S[3] - S[0] * S[5]) / det,
                           c02 / det, (S[1] * S[6] - S[0] * S[7]) / det, (S[0] * S[4] - S[1] * S[3]) / det};
    double q = 0.0;
    for (int i = 0; i < 3; ++i)
      for (int j = 0; j < 3; ++j) q += e[i] * inv[3 * i + j] * e[j];
    nees += q;
    ++n;
  }
  ASSERT_GT(n, 280);
  EXPECT_GT(nees / n, 2.0);
  EXPECT_LT(nees / n, 4.5);
}

TEST(Pipeline, BadScansGiveNoFix) {
  LocalizerConfig c = config_for(kAsym5);
  PipelineWorkspace ws;
  std::vector<double> ranges(c.lidar.n_rays, std::nan(""));
  EXPECT_EQ(localize_scan(ranges.data(), nullptr, c, nullptr, nullptr, ws).status, FixStatus::no_fix);
  for (size_t i = 0; i < ranges.size(); ++i) ranges[i] = (i % 3 == 0) ? -1.0 : (i % 3 == 1 ? INFINITY : 0.0);
  EXPECT_EQ(localize_scan(ranges.data(), nullptr, c, nullptr, nullptr, ws).status, FixStatus::no_fix);
  // a NaN prior is ignored (global identification runs), never propagated
  Pose2 prior{std::nan(""), 0, 0};
  Cov3 P;
  P(0, 0) = P(1, 1) = P(2, 2) = 1.0;
  const auto good = scan_from(kAsym5, {0.1, 0.1, 0.1}, c);
  const ScanFix f = localize_scan(good.data(), nullptr, c, &prior, &P, ws);
  EXPECT_EQ(f.status, FixStatus::ok);
  EXPECT_TRUE(std::isfinite(f.estimate.pose.x));
  LocalizerConfig one = c;
  one.beacons.resize(1);
  EXPECT_THROW(localize_scan(good.data(), nullptr, one, nullptr, nullptr, ws), std::invalid_argument);
}

TEST(Pipeline, ScanPipelineEqualsLocalizeScanOverASequence) {
  // A noisy drive (the asymmetric map and the rectangle), each scan's previous ok fix as the prior, as a
  // tracking user calls it, and every scan once more without a prior: the kept engines give the same fixes, detections,
  // associations and global hypotheses as the per-call functions, bit for bit.
  for (const auto* beacons : {&kAsym5, &kRectangle}) {
    LocalizerConfig c = config_for(*beacons);
    c.lidar.T_base_laser = {0.05, 0.0, 0.3};
    ScanPipeline pipe(c);
    PipelineWorkspace ws;
    Pose2 prior{0.5, 0.0, 0.0};  // the known start, as the thesis's runs have it
    Cov3 P{};
    P.m[0] = P.m[4] = 0.05 * 0.05;
    P.m[8] = 0.2 * 0.2;
    int n_ok = 0;
    for (int k = 0; k < 30; ++k) {
      const Pose2 truth{0.5 * std::cos(0.1 * k), 0.3 * std::sin(0.2 * k), 0.15 * k};
      const auto ranges = scan_from(*beacons, truth, c, 0.002, 100 + k);
      const ScanFix a = localize_scan(ranges.data(), nullptr, c, &prior, &P, ws);
      const ScanFix b = pipe.localize(ranges.data(), nullptr, &prior, &P);
      ASSERT_EQ(a.status, b.status) << k;
      EXPECT_EQ(a.n_beacons, b.n_beacons);
      EXPECT_EQ(a.n_hypotheses, b.n_hypotheses);
      EXPECT_EQ(a.estimate.pose.x, b.estimate.pose.x);
      EXPECT_EQ(a.estimate.pose.y, b.estimate.pose.y);
      EXPECT_EQ(a.estimate.pose.theta, b.estimate.pose.theta);
      for (int i = 0; i < 9; ++i) EXPECT_EQ(a.estimate.cov.m[i], b.estimate.cov.m[i]);
      ASSERT_EQ(ws.detections.size(), pipe.workspace().detections.size());
      EXPECT_EQ(ws.beacon_of_detection, pipe.workspace().beacon_of_detection);
      const auto ha = global_hypotheses(ranges.data(), nullptr, ws.observations.data(),
                                        static_cast<int>(ws.observations.size()), c, ws);
      const auto hb = pipe.global_hypotheses(ranges.data(), nullptr, ws.observations.data(),
                                             static_cast<int>(ws.observations.size()));
      ASSERT_EQ(ha.size(), hb.size());
      for (size_t h = 0; h < ha.size(); ++h) {
        EXPECT_EQ(ha[h].estimate.pose.x, hb[h].estimate.pose.x);
        EXPECT_EQ(ha[h].beacon_of_obs, hb[h].beacon_of_obs);
      }
      if (a.status == FixStatus::ok) {
        ++n_ok;
        prior = a.estimate.pose;
        P = a.estimate.cov;
        P.m[0] += 0.05 * 0.05;
        P.m[4] += 0.05 * 0.05;
        P.m[8] += 0.2 * 0.2;
      }
      // without a prior the rectangle is ambiguous: the pipeline's global answer, the same from both
      const ScanFix ga = localize_scan(ranges.data(), nullptr, c, nullptr, nullptr, ws);
      const ScanFix gb = pipe.localize(ranges.data(), nullptr, nullptr, nullptr);
      EXPECT_EQ(ga.status, gb.status);
      EXPECT_EQ(ga.estimate.pose.x, gb.estimate.pose.x);
      if (beacons == &kRectangle && ga.n_beacons >= 3) EXPECT_EQ(ga.status, FixStatus::ambiguous);
    }
    EXPECT_GE(n_ok, 25);  // the prior carried along the drive
  }
}

TEST(Pipeline, ScanPipelineRejectsABadConfig) {
  LocalizerConfig c = config_for(kRectangle);
  c.beacons.resize(1);
  EXPECT_THROW(ScanPipeline{c}, std::invalid_argument);
  c = config_for(kRectangle);
  c.detector.radius = -1.0;
  EXPECT_THROW(ScanPipeline{c}, std::invalid_argument);
}

TEST(Pipeline, AStalePriorIsReplacedButClutterDoesNotReplaceAGoodOne) {
  // Asymmetric five beacons; the prior is the rectangle's half-turned twin of the truth: the four
  // corner beacons gate at the twin (it explains 4 of the 5 detections), and the global identification
  // finds the pose that explains all 5, which replaces it.
  LocalizerConfig c = config_for(kAsym5);
  const Pose2 truth{0.25, -0.15, 0.7};
  const Pose2 twin{-truth.x, -truth.y, wrap_angle(truth.theta + kPi)};
  Cov3 P;
  P(0, 0) = P(1, 1) = 0.01;
  P(2, 2) = 0.01;
  const auto ranges = scan_from(kAsym5, truth, c, 0.001, 3);
  {  // the premise: on the rectangle alone that prior is a fix of its own (4 beacons, at the twin)
    ScanPipeline rect(config_for(kRectangle));
    const ScanFix t = rect.localize(scan_from(kRectangle, truth, c, 0.001, 3).data(), nullptr, &twin, &P);
    ASSERT_EQ(t.status, FixStatus::ok);
    EXPECT_EQ(t.source, FixSource::prior);
    EXPECT_LT(std::hypot(t.estimate.pose.x - twin.x, t.estimate.pose.y - twin.y), 0.01);
  }
  for (bool engines : {false, true}) {
    PipelineWorkspace ws;
    ScanPipeline pipe(c);
    const ScanFix f = engines ? pipe.localize(ranges.data(), nullptr, &twin, &P)
                              : localize_scan(ranges.data(), nullptr, c, &twin, &P, ws);
    ASSERT_EQ(f.status, FixStatus::ok) << engines;
    EXPECT_EQ(f.source, FixSource::global) << engines;
    EXPECT_EQ(f.n_beacons, 5) << engines;
    EXPECT_LT(std::hypot(f.estimate.pose.x - truth.x, f.estimate.pose.y - truth.y), 0.01) << engines;
  }
  // The true pose as the prior, and a clutter cylinder of the beacons' radius in the field: the prior's
  // fix (5 beacons, the clutter unexplained) stands; no global pose explains 6.
  Scene scene;
  for (size_t i = 0; i < kAsym5.size(); ++i) scene.circles.push_back({kAsym5[i].x, kAsym5[i].y, 0.05, int(i)});
  scene.circles.push_back({-0.3, 0.35, 0.05, -2});
  std::vector<double> r(c.lidar.n_rays);
  std::vector<int> tags(c.lidar.n_rays);
  cast_scan(scene, truth * c.lidar.T_base_laser, RayFan{c.lidar.angle_min, c.lidar.angle_increment, c.lidar.n_rays},
            c.lidar.range_max, r.data(), tags.data());
  for (double& v : r) v = std::isfinite(v) ? v : -1.0;
  ScanPipeline pipe(c);
  const ScanFix g = pipe.localize(r.data(), nullptr, &truth, &P);
  ASSERT_EQ(g.status, FixStatus::ok);
  EXPECT_EQ(g.n_detections, 6);
  EXPECT_EQ(g.source, FixSource::prior);
  EXPECT_EQ(g.n_beacons, 5);
  EXPECT_LT(std::hypot(g.estimate.pose.x - truth.x, g.estimate.pose.y - truth.y), 1e-6);
}
