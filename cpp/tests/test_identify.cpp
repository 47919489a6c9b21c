#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <random>

#include "beaconloc/identify.hpp"
#include "sim_helpers.hpp"

using namespace beaconloc;
using beaconloc_test::asym5;
using beaconloc_test::rectangle;
using beaconloc_test::simulate;

namespace {
const double kNaN = std::numeric_limits<double>::quiet_NaN();

std::vector<Beacon> to_beacons(const std::vector<Vec2>& v) {
  std::vector<Beacon> b;
  for (size_t i = 0; i < v.size(); ++i) b.push_back({static_cast<int>(i) + 1, v[i].x, v[i].y, 0.05});
  return b;
}

std::vector<Vec2> field() { return {{-0.85, -0.6}, {0.85, -0.6}, {0.85, 0.6}, {-0.85, 0.6}}; }

double pos_err(const Pose2& a, const Pose2& b) { return std::hypot(a.x - b.x, a.y - b.y); }
double ang_err(const Pose2& a, const Pose2& b) { return std::fabs(wrap_angle(a.theta - b.theta)); }

std::vector<Hypothesis> run(const std::vector<Observation>& o, const std::vector<Beacon>& b, const Pose2& T_bl,
                            const IdentifyConfig& cfg) {
  return identify_global(o.data(), static_cast<int>(o.size()), b.data(), static_cast<int>(b.size()), T_bl, cfg);
}
}  // namespace

TEST(Identify, ThesisRectangleGivesTwoHypothesesHalfATurnApart) {
  const auto bv = rectangle();
  const auto b = to_beacons(bv);
  IdentifyConfig cfg;
  cfg.field = field();
  std::mt19937 rng(1);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ut(-kPi, kPi);
  for (int k = 0; k < 100; ++k) {
    const Pose2 truth{ux(rng), uy(rng), ut(rng)};
    const auto o = simulate(truth, Pose2{}, bv, 0.005, 0.003, &rng);
    const auto h = run(o, b, Pose2{}, cfg);
    ASSERT_EQ(h.size(), 2u) << "pose " << truth.x << " " << truth.y << " " << truth.theta;
    EXPECT_EQ(h[0].n_matched, 4);
    EXPECT_EQ(h[1].n_matched, 4);
    // the two are the layout's 180-degree symmetry: (x, y, th) and (-x, -y, th + pi)
    EXPECT_NEAR(h[0].estimate.pose.x, -h[1].estimate.pose.x, 1e-6);
    EXPECT_NEAR(h[0].estimate.pose.y, -h[1].estimate.pose.y, 1e-6);
    EXPECT_NEAR(std::fabs(wrap_angle(h[0].estimate.pose.theta - h[1].estimate.pose.theta)), kPi, 1e-6);
    const double e0 = pos_err(h[0].estimate.pose, truth), e1 = pos_err(h[1].estimate.pose, truth);
    EXPECT_LT(std::min(e0, e1), 0.02);
  }
}

TEST(Identify, SquareGivesFour) {
  const std::vector<Vec2> sq = {{1, 1}, {-1, 1}, {-1, -1}, {1, -1}};
  const auto b = to_beacons(sq);
  const Pose2 truth{0.3, 0.2, 0.4};
  std::mt19937 rng(5);
  const auto o = simulate(truth, Pose2{}, sq, 0.005, 0.003, &rng);
  const auto h = run(o, b, Pose2{}, IdentifyConfig{});
  ASSERT_EQ(h.size(), 4u);
  for (const auto& hi : h) EXPECT_EQ(hi.n_matched, 4);
}

TEST(Identify, AsymmetricFiveBeaconsUniqueAndCorrect) {
  const auto bv = asym5();
  const auto b = to_beacons(bv);
  IdentifyConfig cfg;
  cfg.field = field();
  std::mt19937 rng(2);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ut(-kPi, kPi);
  for (int k = 0; k < 200; ++k) {
    const Pose2 truth{ux(rng), uy(rng), ut(rng)};
    const Pose2 T_bl = (k % 2) ? Pose2{0.15, 0.0, 0.0} : Pose2{0.0, 0.06, kPi / 2};
    auto o = simulate(truth, T_bl, bv, 0.005, 0.003, &rng);
    std::vector<int> perm(5);
    std::iota(perm.begin(), perm.end(), 0);
    std::shuffle(perm.begin(), perm.end(), rng);
    std::vector<Observation> shuffled;
    for (int i : perm) shuffled.push_back(o[i]);
    const auto h = run(shuffled, b, T_bl, cfg);
    ASSERT_EQ(h.size(), 1u);
    EXPECT_LT(pos_err(h[0].estimate.pose, truth), 0.02);
    EXPECT_LT(ang_err(h[0].estimate.pose, truth), 0.03);
    EXPECT_EQ(h[0].n_matched, 5);
    for (int i = 0; i < 5; ++i) EXPECT_EQ(h[0].beacon_of_obs[i], perm[i]);
  }
}

TEST(Identify, BeaconOrderDoesNotMatter) {
  const auto bv = asym5();
  auto b = to_beacons(bv);
  const Pose2 truth{-0.2, 0.3, 2.0};
  std::mt19937 rng(9);
  const auto o = simulate(truth, Pose2{}, bv, 0.005, 0.003, &rng);
  const auto h1 = run(o, b, Pose2{}, IdentifyConfig{});
  std::reverse(b.begin(), b.end());
  const auto h2 = run(o, b, Pose2{}, IdentifyConfig{});
  ASSERT_EQ(h1.size(), 1u);
  ASSERT_EQ(h2.size(), 1u);
  EXPECT_NEAR(pos_err(h1[0].estimate.pose, h2[0].estimate.pose), 0.0, 1e-9);
  for (int i = 0; i < 5; ++i) EXPECT_EQ(h2[0].beacon_of_obs[i], 4 - h1[0].beacon_of_obs[i]);
}

TEST(Identify, ClutterDoesNotProduceAConfidentWrongPose) {
  const auto bv = asym5();
  const auto b = to_beacons(bv);
  IdentifyConfig cfg;
  cfg.field = field();
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ut(-kPi, kPi), ur(0.2, 2.0);
  int clutter_only_confident = 0;
  for (int k = 0; k < 100; ++k) {
    const Pose2 truth{ux(rng), uy(rng), ut(rng)};
    auto o = simulate(truth, Pose2{}, bv, 0.005, 0.003, &rng);
    std::vector<Observation> clutter;
    for (int c = 0; c < 4; ++c) {
      Observation x = o[0];
      x.range = ur(rng);
      x.bearing = ut(rng);
      clutter.push_back(x);
    }
    auto with = o;
    with.insert(with.begin() + 2, clutter.begin(), clutter.end());
    const auto h = run(with, b, Pose2{}, cfg);
    ASSERT_GE(h.size(), 1u);
    EXPECT_LT(pos_err(h[0].estimate.pose, truth), 0.02);
    EXPECT_GE(h[0].n_matched, 5);
    for (const auto& hi : h) EXPECT_LT(pos_err(hi.estimate.pose, truth), 0.02);  // no wrong alternative
    // clutter alone: never three or more beacons matched
    const auto hc = run(clutter, b, Pose2{}, cfg);
    for (const auto& hi : hc) clutter_only_confident += hi.n_matched >= 3;
  }
  EXPECT_EQ(clutter_only_confident, 0);
}

TEST(Identify, NeverReturnsTheMirrorImage) {
  const auto bv = asym5();
  const auto b = to_beacons(bv);
  std::mt19937 rng(4);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ut(-kPi, kPi);
  for (int k = 0; k < 50; ++k) {
    const Pose2 truth{ux(rng), uy(rng), ut(rng)};
    auto o = simulate(truth, Pose2{}, bv, 0.002, 0.001, &rng);
    for (auto& oi : o) oi.bearing = -oi.bearing;  // the scene seen in a mirror
    const auto h = run(o, b, Pose2{}, IdentifyConfig{});
    for (const auto& hi : h) EXPECT_LT(hi.n_matched, 5);  // only a proper rotation of 4 symmetric corners fits
  }
}

TEST(Identify, TwoDetectionFix) {
  const auto bv = asym5();
  const auto b = to_beacons(bv);
  const Pose2 truth{0.3, -0.1, 0.8};
  std::mt19937 rng(6);
  const auto all = simulate(truth, Pose2{0.15, 0, 0}, bv, 0.005, 0.003, &rng);
  const std::vector<Observation> two = {all[4], all[0]};  // B5 and B1: a unique pair distance (0.55 m)
  const auto free = run(two, b, Pose2{0.15, 0, 0}, IdentifyConfig{});
  ASSERT_EQ(free.size(), 2u);  // swapping the two is also an exact fit
  IdentifyConfig cfg;
  cfg.field = field();  // ... but puts the robot outside the field
  const auto h = run(two, b, Pose2{0.15, 0, 0}, cfg);
  ASSERT_EQ(h.size(), 1u);
  EXPECT_LT(pos_err(h[0].estimate.pose, truth), 0.02);
  EXPECT_EQ(h[0].beacon_of_obs, (std::vector<int>{4, 0}));
}

TEST(Identify, FieldDropsHypothesesOutside) {
  const auto bv = rectangle();
  const auto b = to_beacons(bv);
  const Pose2 truth{0.4, 0.1, -1.0};
  std::mt19937 rng(8);
  const auto o = simulate(truth, Pose2{}, bv, 0.005, 0.003, &rng);
  IdentifyConfig cfg;
  cfg.field = {{0.0, -0.6}, {0.85, -0.6}, {0.85, 0.6}, {0.0, 0.6}};  // right half only
  const auto h = run(o, b, Pose2{}, cfg);
  ASSERT_EQ(h.size(), 1u);
  EXPECT_LT(pos_err(h[0].estimate.pose, truth), 0.02);
}

TEST(Identify, NegativeInformationPenalisesUnseenBeacons) {
  // Robot at (0.5, 0, 0) with a forward 180-degree fan sees B1 and B4 only (B5 is behind its left).
  const auto bv = asym5();
  const auto b = to_beacons(bv);
  const Pose2 truth{0.5, 0.0, 0.0};
  std::mt19937 rng(10);
  const auto all = simulate(truth, Pose2{}, bv, 0.005, 0.003, &rng);
  const std::vector<Observation> seen = {all[0], all[3]};
  IdentifyConfig cfg;
  const auto blind = run(seen, b, Pose2{}, cfg);
  EXPECT_EQ(blind.size(), 4u);  // B1-B4 or B2-B3, each both ways round
  cfg.use_visibility = true;
  cfg.fan_min = -kPi / 2;
  cfg.fan_max = kPi / 2;
  cfg.range_max = 6.0;
  const auto h = run(seen, b, Pose2{}, cfg);
  ASSERT_EQ(h.size(), 2u);  // the two that predict the unseen beacons behind the robot remain
  bool has_truth = false;
  for (const auto& hi : h) {
    EXPECT_EQ(hi.n_missed, 0);
    has_truth |= pos_err(hi.estimate.pose, truth) < 0.02;
  }
  EXPECT_TRUE(has_truth);
}

TEST(Identify, BadInputGivesNoHypothesesWithoutCrashing) {
  const auto bv = asym5();
  const auto b = to_beacons(bv);
  const auto o = simulate({0.1, 0.1, 0.1}, Pose2{}, bv, 0.005, 0.003, nullptr);
  IdentifyConfig cfg;
  EXPECT_TRUE(identify_global(nullptr, 0, b.data(), 5, Pose2{}, cfg).empty());
  EXPECT_TRUE(identify_global(o.data(), 0, b.data(), 5, Pose2{}, cfg).empty());
  EXPECT_TRUE(identify_global(o.data(), 1, b.data(), 5, Pose2{}, cfg).empty());
  EXPECT_TRUE(identify_global(o.data(), 5, b.data(), 1, Pose2{}, cfg).empty());
  auto bad = o;
  bad[2].var_range = kNaN;
  EXPECT_TRUE(run(bad, b, Pose2{}, cfg).empty());
  bad = o;
  bad[2].range = std::numeric_limits<double>::infinity();
  EXPECT_TRUE(run(bad, b, Pose2{}, cfg).empty());
  auto bb = b;
  bb[1].y = kNaN;
  EXPECT_TRUE(run(o, bb, Pose2{}, cfg).empty());
  EXPECT_TRUE(run(o, b, Pose2{kNaN, 0, 0}, cfg).empty());
  // all observations bearing-only: no pair geometry, no fix
  auto bo = o;
  for (auto& x : bo) x.range = kNaN;
  EXPECT_TRUE(run(bo, b, Pose2{}, cfg).empty());
  // NaN range on one observation = bearing only: still identified, that one matched by its bearing
  auto mixed = o;
  mixed[3].range = kNaN;
  const auto h = run(mixed, b, Pose2{}, cfg);
  ASSERT_EQ(h.size(), 1u);
  EXPECT_EQ(h[0].beacon_of_obs[3], 3);
}

TEST(Identify, LargeMapOfReflectors) {
  // 120 reflectors at random positions in a 30 m x 20 m hall; 8 seen + 3 clutter.
  std::mt19937 rng(12);
  std::uniform_real_distribution<double> ux(0, 30), uy(0, 20), ut(-kPi, kPi), ur(1.0, 8.0);
  std::vector<Vec2> bv;
  for (int i = 0; i < 120; ++i) bv.push_back({ux(rng), uy(rng)});
  const auto b = to_beacons(bv);
  const Pose2 truth{15.0, 10.0, 0.3};
  std::vector<Vec2> near;
  std::vector<int> ids;
  for (int i = 0; i < 120 && near.size() < 8; ++i)
    if (std::hypot(bv[i].x - truth.x, bv[i].y - truth.y) < 8) {
      near.push_back(bv[i]);
      ids.push_back(i);
    }
  auto o = simulate(truth, Pose2{}, near, 0.01, 0.002, &rng);
  for (int c = 0; c < 3; ++c) {
    Observation x = o[0];
    x.range = ur(rng);
    x.bearing = ut(rng);
    o.push_back(x);
  }
  const auto h = run(o, b, Pose2{}, IdentifyConfig{});
  ASSERT_GE(h.size(), 1u);
  EXPECT_LT(pos_err(h[0].estimate.pose, truth), 0.03);
  for (size_t i = 0; i < ids.size(); ++i) EXPECT_EQ(h[0].beacon_of_obs[i], ids[i]);
}

TEST(Polygon, InsideAndMargin) {
  const auto f = field();
  EXPECT_TRUE(inside_polygon(f, {0, 0}, 0.0));
  EXPECT_FALSE(inside_polygon(f, {0.9, 0}, 0.0));
  EXPECT_TRUE(inside_polygon(f, {0.9, 0}, 0.06));
  EXPECT_FALSE(inside_polygon(f, {kNaN, 0}, 1.0));
  EXPECT_FALSE(inside_polygon({}, {0, 0}, 1.0));
}

TEST(Identify, ManyObservationsOfALargeMap) {
  // An AGV hall: 300 reflectors in 52 m x 52 m, 45 of them seen at once (a long-range scanner). The
  // pair search's worst case (every map pair in every observation pair's window) would be 990 x 44,850
  // x 2 two-point fixes, ~7 GB; the windows hold a few thousand of them. Identified, correct.
  std::mt19937 rng(31);
  std::uniform_real_distribution<double> u(0, 52);
  std::vector<Vec2> bv;
  for (int i = 0; i < 300; ++i) bv.push_back({u(rng), u(rng)});
  const auto b = to_beacons(bv);
  const Pose2 truth{26.0, 25.0, -1.1};
  std::vector<Vec2> seen;
  std::vector<int> ids;
  for (int i = 0; i < 300 && seen.size() < 45; ++i)
    if (std::hypot(bv[i].x - truth.x, bv[i].y - truth.y) < 20) {
      seen.push_back(bv[i]);
      ids.push_back(i);
    }
  ASSERT_EQ(seen.size(), 45u);
  const auto o = simulate(truth, Pose2{}, seen, 0.005, 0.001, &rng);
  const auto h = run(o, b, Pose2{}, IdentifyConfig{});
  ASSERT_GE(h.size(), 1u);
  EXPECT_EQ(h[0].n_matched, 45);
  EXPECT_LT(pos_err(h[0].estimate.pose, truth), 0.01);
  EXPECT_LT(ang_err(h[0].estimate.pose, truth), 1e-3);
  for (size_t i = 0; i < ids.size(); ++i) EXPECT_EQ(h[0].beacon_of_obs[i], ids[i]);
}
