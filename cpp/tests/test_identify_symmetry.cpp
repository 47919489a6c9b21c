// Symmetric layouts: the identification derives a hypothesis's twins from the layout's symmetries
// (identify.cpp, find_symmetries / add_symmetric_images) instead of finding and refining each again.
// The derived twins must be what a refinement finds: checked against the same layout moved by 1e-7 m
// (no exact symmetry left, so every hypothesis is refined), for the rectangle, the square and a
// rectangle with a laser mounting offset, with clutter, and with a field that is not symmetric.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <vector>

#include "beaconloc/identify.hpp"
#include "sim_helpers.hpp"

namespace {
using namespace beaconloc;
using namespace beaconloc_test;

std::vector<Beacon> to_beacons(const std::vector<Vec2>& v, double nudge = 0.0) {
  std::vector<Beacon> b;
  for (size_t i = 0; i < v.size(); ++i)
    b.push_back({static_cast<int>(i) + 1, v[i].x + (i == 1 ? nudge : 0.0), v[i].y, 0.05});
  return b;
}

std::vector<Hypothesis> run(const std::vector<Observation>& o, const std::vector<Beacon>& b, const Pose2& T_bl,
                            const IdentifyConfig& cfg) {
  return identify_global(o.data(), static_cast<int>(o.size()), b.data(), static_cast<int>(b.size()), T_bl, cfg);
}

/// The hypotheses of the exact layout against those of the nudged one (refined each): same count,
/// and each exact one has a nudged one with the same assignment, pose within 1e-5 (the nudge's
/// effect), cost and covariance close.
void expect_same_sets(const std::vector<Hypothesis>& exact, const std::vector<Hypothesis>& nudged) {
  ASSERT_EQ(exact.size(), nudged.size());
  for (const Hypothesis& h : exact) {
    const auto it = std::find_if(nudged.begin(), nudged.end(),
                                 [&](const Hypothesis& g) { return g.beacon_of_obs == h.beacon_of_obs; });
    ASSERT_NE(it, nudged.end()) << "a twin with no refined counterpart";
    EXPECT_NEAR(h.estimate.pose.x, it->estimate.pose.x, 1e-5);
    EXPECT_NEAR(h.estimate.pose.y, it->estimate.pose.y, 1e-5);
    EXPECT_NEAR(std::fabs(wrap_angle(h.estimate.pose.theta - it->estimate.pose.theta)), 0.0, 1e-5);
    EXPECT_NEAR(h.estimate.cost, it->estimate.cost, 1e-2 * (1.0 + it->estimate.cost));
    for (int i = 0; i < 9; ++i)
      EXPECT_NEAR(h.estimate.cov.m[i], it->estimate.cov.m[i],
                  1e-3 * std::sqrt(std::fabs(it->estimate.cov.m[4 * (i / 3)] * it->estimate.cov.m[4 * (i % 3)])));
    EXPECT_EQ(h.n_matched, it->n_matched);
    EXPECT_EQ(h.n_missed, it->n_missed);
  }
}

void check_layout(const std::vector<Vec2>& layout, const Pose2& T_bl, const std::vector<Vec2>& field,
                  size_t expected_hypotheses, unsigned seed, bool clutter) {
  IdentifyConfig cfg;
  cfg.field = field;
  cfg.report_all = true;
  const auto b = to_beacons(layout), bn = to_beacons(layout, 1e-7);
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> ux(-0.5, 0.5), uy(-0.35, 0.35), ut(-kPi, kPi);
  int with_expected = 0;
  for (int k = 0; k < 40; ++k) {
    const Pose2 truth{ux(rng), uy(rng), ut(rng)};
    std::vector<Vec2> seen = layout;
    if (clutter) seen.push_back({ux(rng), uy(rng)});  // a clutter object the detector took for a beacon
    const auto o = simulate(truth, T_bl, seen, 0.004, 0.003, &rng);
    const auto h = run(o, b, T_bl, cfg), hn = run(o, bn, T_bl, cfg);
    expect_same_sets(h, hn);  // every distinct hypothesis (report_all)
    IdentifyConfig best = cfg;  // and the reported set: the best and those as good
    best.report_all = false;
    const auto hb = run(o, b, T_bl, best), hbn = run(o, bn, T_bl, best);
    expect_same_sets(hb, hbn);
    with_expected += hb.size() == expected_hypotheses;
  }
  EXPECT_GE(with_expected, 30);
}

}  // namespace

TEST(IdentifySymmetry, RectangleTwinsAreTheRefinedOnes) {
  check_layout(rectangle(), Pose2{}, {{-0.85, -0.6}, {0.85, -0.6}, {0.85, 0.6}, {-0.85, 0.6}}, 2, 1, false);
}

TEST(IdentifySymmetry, RectangleWithLaserOffsetAndClutter) {
  check_layout(rectangle(), Pose2{0.12, -0.03, 0.4}, {}, 2, 2, true);
}

TEST(IdentifySymmetry, SquareHasFourEquivalentHypotheses) {
  check_layout({{1, 1}, {-1, 1}, {-1, -1}, {1, -1}}, Pose2{}, {}, 4, 3, false);
}

TEST(IdentifySymmetry, AFieldThatIsNotSymmetricKeepsOnlyTheTwinsInside) {
  // the field is the right half of the rectangle: a pose on the left has its twin on the right only
  check_layout(rectangle(), Pose2{}, {{-0.05, -0.6}, {0.85, -0.6}, {0.85, 0.6}, {-0.05, 0.6}}, 1, 4, false);
}

TEST(IdentifySymmetry, AsymmetricLayoutIsUnique) {
  check_layout(asym5(), Pose2{}, {{-0.85, -0.6}, {0.85, -0.6}, {0.85, 0.6}, {-0.85, 0.6}}, 1, 5, false);
}
