// Tests of gated joint association (associate.hpp).
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

#include "beaconloc/associate.hpp"
#include "beaconloc/ekf.hpp"

using namespace beaconloc;

namespace {
const double kNaN = std::numeric_limits<double>::quiet_NaN();

Cov3 diag3(double a, double b, double c) {
  Cov3 P;
  P(0, 0) = a;
  P(1, 1) = b;
  P(2, 2) = c;
  return P;
}

Observation see(const Pose2& truth, const Pose2& mount, double bx, double by, double sr = 0.01, double sb = 0.01) {
  const PredictedObservation p = predict_observation(truth, mount, {bx, by});
  Observation o;
  o.range = p.range;
  o.bearing = p.bearing;
  o.var_range = sr * sr;
  o.var_bearing = sb * sb;
  return o;
}

const std::vector<Beacon> kRect{{1, -0.9, -0.65, 0.05}, {2, 0.9, -0.65, 0.05}, {3, 0.9, 0.65, 0.05}, {4, -0.9, 0.65, 0.05}};
}  // namespace

TEST(Associate, PerfectPriorShuffledObservations) {
  const Pose2 truth{0.2, 0.1, 0.7}, mount{0.1, 0.0, kPi};
  std::vector<Observation> obs{see(truth, mount, 0.9, 0.65), see(truth, mount, -0.9, -0.65),
                               see(truth, mount, -0.9, 0.65), see(truth, mount, 0.9, -0.65)};
  const auto a = associate_gated(obs.data(), 4, kRect.data(), 4, truth, diag3(1e-4, 1e-4, 1e-4), mount, 9.21);
  EXPECT_EQ(a, (std::vector<int>{2, 0, 3, 1}));
}

TEST(Associate, NearbyBeaconsNotSwappedUnderHeadingError) {
  // Beacons A (2, 0) and B (2, 0.1) 10 cm apart, plus two far beacons C, D. The prior heading is 0.04 rad
  // too large, so from the prior every observation appears turned 0.04 rad counter-clockwise: A's at
  // about (2, 0.08), nearer to B (2 cm) than to A (8 cm); B's at about (2, 0.18). Alone, A's observation
  // goes to B (nearest neighbour). Jointly, C and D reveal the heading error and A, B are not swapped.
  const std::vector<Beacon> map{{10, 2.0, 0.0, 0.0}, {11, 2.0, 0.1, 0.0}, {12, -1.0, 1.5, 0.0}, {13, -1.0, -1.5, 0.0}};
  const Pose2 truth{0.0, 0.0, 0.0}, prior{0.0, 0.0, 0.04};
  const Cov3 P = diag3(0.03 * 0.03, 0.03 * 0.03, 0.05 * 0.05);
  std::vector<Observation> obs{see(truth, {}, 2.0, 0.0), see(truth, {}, 2.0, 0.1), see(truth, {}, -1.0, 1.5),
                               see(truth, {}, -1.0, -1.5)};
  // Per-observation nearest neighbour (A's observation alone): the wrong beacon.
  const AssociationResult alone = associate_jcbb(obs.data(), 1, map.data(), 2, prior, P, {}, {9.21, 100000, 1});
  ASSERT_EQ(alone.beacon[0], 1) << "the test's premise: nearest neighbour picks B for A's observation";
  // Joint: right.
  const AssociationResult joint = associate_jcbb(obs.data(), 4, map.data(), 4, prior, P, {}, {9.21, 100000});
  EXPECT_EQ(joint.beacon, (std::vector<int>{0, 1, 2, 3}));
  EXPECT_EQ(joint.n_paired, 4);
  EXPECT_EQ(joint.dof, 8);
  EXPECT_FALSE(joint.budget_exhausted);
  // Same with only the two close beacons observed, in swapped order.
  std::vector<Observation> two{obs[1], obs[0]};
  const auto t = associate_gated(two.data(), 2, map.data(), 4, prior, P, {}, 9.21);
  EXPECT_EQ(t, (std::vector<int>{1, 0}));
}

TEST(Associate, ClutterGetsMinusOneAndMissingBeaconIsFine) {
  const Pose2 truth{-0.2, 0.15, -0.4}, mount{0.05, 0.0, 0.0};
  std::vector<Observation> obs{see(truth, mount, 0.9, -0.65), see(truth, mount, 0.0, 0.0),  // clutter at the centre
                               see(truth, mount, -0.9, 0.65), see(truth, mount, 0.9, 0.65)};  // beacon 1 missing
  const Pose2 prior{truth.x + 0.02, truth.y - 0.015, truth.theta + 0.02};
  const AssociationResult r =
      associate_jcbb(obs.data(), 4, kRect.data(), 4, prior, diag3(0.03 * 0.03, 0.03 * 0.03, 0.03 * 0.03), mount);
  EXPECT_EQ(r.beacon, (std::vector<int>{1, -1, 3, 2}));
  EXPECT_TRUE(std::isnan(r.nis[1]));
  EXPECT_EQ(r.n_paired, 3);
}

TEST(Associate, LargePriorCovarianceStillAssociatesUnambiguousLayout) {
  // 0.39 m and 0.2 rad prior error with 1 cm / 0.01 rad observations: linearised once at the prior the
  // joint NIS of the right hypothesis exceeds its gate; the relinearisation passes recover it.
  const std::vector<Beacon> map{{1, 0.0, 0.0, 0.0}, {2, 4.0, 0.0, 0.0}, {3, 4.0, 3.0, 0.0}, {4, 0.0, 2.0, 0.0},
                                {5, 2.0, 3.5, 0.0}};
  const Pose2 truth{1.5, 1.2, 2.0};
  std::vector<Observation> obs;
  for (int j : {3, 0, 4, 2, 1}) obs.push_back(see(truth, {}, map[j].x, map[j].y));
  const Pose2 prior{truth.x + 0.25, truth.y - 0.3, truth.theta + 0.2};
  const AssociationResult r =
      associate_jcbb(obs.data(), 5, map.data(), 5, prior, diag3(0.5 * 0.5, 0.5 * 0.5, 0.3 * 0.3), {});
  EXPECT_EQ(r.beacon, (std::vector<int>{3, 0, 4, 2, 1}));
}

TEST(Associate, IndividualNisMatchesEkfNis) {
  const Pose2 prior{0.1, 0.0, 0.2}, mount{0.1, 0.03, 0.2};
  Cov3 P = diag3(0.01, 0.02, 0.01);
  P(0, 2) = P(2, 0) = 0.003;
  Observation o = see({0.13, 0.02, 0.18}, mount, 0.9, 0.65, 0.02, 0.02);
  o.cov_range_bearing = 1e-5;
  const AssociationResult r = associate_jcbb(&o, 1, kRect.data() + 2, 1, prior, P, mount, {9.21, 1000, 1});
  ASSERT_EQ(r.beacon[0], 0);
  Ekf ekf(prior, P);
  const Vec2 c{0.9, 0.65};
  const UpdateResult u = ekf.update(&o, &c, 1, mount, 9.21);
  EXPECT_NEAR(r.nis[0], u.nis[0], 1e-9 * (1 + u.nis[0]));
  EXPECT_NEAR(r.joint_nis, u.nis[0], 1e-9 * (1 + u.nis[0]));
}

TEST(Associate, RangeOnlyAndInvalidInputs) {
  const Pose2 truth{0.1, 0.2, 0.0};
  std::vector<Observation> obs{see(truth, {}, 0.9, 0.65), see(truth, {}, -0.9, -0.65), see(truth, {}, 0.9, -0.65)};
  for (auto& o : obs) o.bearing = kNaN;  // UWB-like ranges
  obs.push_back(see(truth, {}, -0.9, 0.65));
  obs.back().var_range = -1.0;  // invalid
  const auto a = associate_gated(obs.data(), 4, kRect.data(), 4, truth, diag3(1e-4, 1e-4, 1e-2), {}, 9.21);
  EXPECT_EQ(a, (std::vector<int>{2, 0, 1, -1}));
  Cov3 bad = diag3(1, 1, -1);
  EXPECT_THROW(associate_gated(obs.data(), 4, kRect.data(), 4, truth, bad, {}, 9.21), std::invalid_argument);
  EXPECT_THROW(associate_gated(obs.data(), 4, kRect.data(), 4, {kNaN, 0, 0}, diag3(1, 1, 1), {}, 9.21),
               std::invalid_argument);
  EXPECT_THROW(associate_gated(obs.data(), -1, kRect.data(), 4, truth, diag3(1, 1, 1), {}, 9.21), std::invalid_argument);
  EXPECT_TRUE(associate_gated(obs.data(), 0, kRect.data(), 4, truth, diag3(1, 1, 1), {}, 9.21).empty());
  // Zero prior covariance (known pose) works.
  const auto z = associate_gated(obs.data(), 3, kRect.data(), 4, truth, Cov3{}, {}, 9.21);
  EXPECT_EQ(z, (std::vector<int>{2, 0, 1}));
}

TEST(Associate, BudgetIsReportedAndBestSoFarReturned) {
  // Many identical-looking beacons in a tight cluster with a huge prior: all pairs compatible.
  std::vector<Beacon> map;
  for (int i = 0; i < 9; ++i) map.push_back({i, 2.0 + 0.01 * (i % 3), 0.01 * (i / 3), 0.0});
  std::vector<Observation> obs;
  for (int i = 0; i < 9; ++i) {
    obs.push_back(see({0, 0, 0}, {}, map[i].x, map[i].y, 0.05, 0.05));
    obs.back().range += 0.02 * std::sin(7.0 * i);  // deterministic "noise": no hypothesis has NIS 0
    obs.back().bearing += 0.01 * std::cos(5.0 * i);
  }
  const AssociationResult r = associate_jcbb(obs.data(), 9, map.data(), 9, {0, 0, 0}, diag3(1, 1, 1), {}, {9.21, 50, 4});
  EXPECT_TRUE(r.budget_exhausted);
  EXPECT_LE(r.nodes, 51);
  // Whatever it returns uses no beacon twice.
  std::vector<int> count(9, 0);
  for (int b : r.beacon) {
    if (b >= 0) {
      EXPECT_EQ(++count[b], 1);
    }
  }
}
