// The fast paths of identification / association / re-scoring give what the plain forms give:
// wrap_angle against its fmod form, the pose products of exact_pose.hpp against types.hpp, the association's cached
// chi-square gates across gate values, and the identification engine's hypothesis pool against
// identify_global on a sequence whose hypothesis counts go up and down.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <random>
#include <vector>

#include "../src/associate_into.hpp"
#include "../src/exact_pose.hpp"
#include "../src/identify_engine.hpp"
#include "beaconloc/associate.hpp"
#include "beaconloc/identify.hpp"
#include "sim_helpers.hpp"

using namespace beaconloc;

namespace {

bool same_bits(double a, double b) {
  if (std::isnan(a) && std::isnan(b)) return true;
  return std::memcmp(&a, &b, sizeof a) == 0;
}

}  // namespace

/// wrap_angle as it was: fmod on every call.
double wrap_by_fmod(double a) {
  a = std::fmod(a + kPi, 2.0 * kPi);
  if (a <= 0.0) a += 2.0 * kPi;
  return a - kPi;
}

TEST(IdentFast, WrapAngleIsTheFmodFormBitForBit) {
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(-40.0, 40.0);
  std::vector<double> xs = {0.0,   -0.0,     kPi,      -kPi,     2 * kPi, -2 * kPi, 3 * kPi, -3 * kPi,
                            1e-300, -1e-300, 1e10,     -1e10,    1e300,   std::nextafter(kPi, 10.0),
                            std::nextafter(-kPi, -10.0), std::numeric_limits<double>::infinity(),
                            -std::numeric_limits<double>::infinity(), std::numeric_limits<double>::quiet_NaN()};
  for (int i = 0; i < 20000; ++i) xs.push_back(u(rng));
  for (double x : xs) EXPECT_TRUE(same_bits(wrap_angle(x), wrap_by_fmod(x))) << x;
}

TEST(IdentFast, ExactPoseProductsEqualTheOperators) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(-3.0, 3.0), th(-7.0, 7.0);
  for (int i = 0; i < 5000; ++i) {
    const Pose2 a{u(rng), u(rng), th(rng)};
    // a mounting with an offset (general path) and without one (no cos / sin)
    for (const Pose2& b : {Pose2{u(rng), u(rng), th(rng)}, Pose2{0.0, 0.0, th(rng)}, Pose2{0.0, 0.0, 0.0}}) {
      const Pose2 p = a * b, q = exact::compose_exact(a, b);
      EXPECT_EQ(p.x, q.x);
      EXPECT_EQ(p.y, q.y);
      EXPECT_TRUE(same_bits(p.theta, q.theta));
      const Pose2 pi = b.inverse(), qi = exact::inverse_exact(b);
      EXPECT_EQ(pi.x, qi.x);
      EXPECT_EQ(pi.y, qi.y);
      EXPECT_TRUE(same_bits(pi.theta, qi.theta));
    }
  }
}

TEST(IdentFast, AssociationGatesCachedAcrossGateValues) {
  // Two close beacons and clutter: the assignment depends on the gate; alternating gate values (the
  // cache is rebuilt) gives every time what the first call with that value gave, and a bad gate
  // still throws without spoiling the next call.
  const std::vector<Beacon> beacons = {{1, 0.0, 0.0, 0.05}, {2, 2.0, 0.0, 0.05}, {3, 2.0, 0.25, 0.05},
                                       {4, 0.0, 1.5, 0.05}};
  const Pose2 truth{1.0, 0.6, 0.2}, T_bl{0.05, 0.0, 0.1};
  std::vector<Vec2> b;
  for (const Beacon& x : beacons) b.push_back({x.x, x.y});
  std::mt19937 rng(11);
  std::vector<Observation> obs = beaconloc_test::simulate(truth, T_bl, b, 0.01, 0.01, &rng);
  obs.push_back(beaconloc_test::predict(truth, T_bl, {1.9, 0.12}, 0.01, 0.01));  // clutter between 2 and 3
  Cov3 P{};
  P.m[0] = P.m[4] = 0.1 * 0.1;
  P.m[8] = 0.15 * 0.15;
  const Pose2 prior{1.05, 0.55, 0.25};
  const int n = static_cast<int>(obs.size()), nb = static_cast<int>(beacons.size());
  const double gates[] = {9.21, 2.0, 30.0};
  std::vector<AssociationResult> first;
  for (double g : gates) {
    AssociateOptions o;
    o.gate_chi2 = g;
    first.push_back(associate_jcbb(obs.data(), n, beacons.data(), nb, prior, P, T_bl, o));
  }
  EXPECT_GE(first[0].n_paired, 3);
  EXPECT_GE(first[2].n_paired, first[1].n_paired);
  for (int round = 0; round < 3; ++round)
    for (int i = 2; i >= 0; --i) {
      AssociateOptions o;
      o.gate_chi2 = gates[i];
      const AssociationResult r = associate_jcbb(obs.data(), n, beacons.data(), nb, prior, P, T_bl, o);
      EXPECT_EQ(r.beacon, first[i].beacon);
      EXPECT_EQ(r.n_paired, first[i].n_paired);
      EXPECT_EQ(r.dof, first[i].dof);
      EXPECT_TRUE(same_bits(r.joint_nis, first[i].joint_nis));
      for (int k = 0; k < n; ++k) EXPECT_TRUE(same_bits(r.nis[k], first[i].nis[k]));
      std::vector<int> into = {7, 7};  // overwritten (resized)
      associate_gated_into(obs.data(), n, beacons.data(), nb, prior, P, T_bl, gates[i], into);
      EXPECT_EQ(into, first[i].beacon);
      EXPECT_EQ(associate_gated(obs.data(), n, beacons.data(), nb, prior, P, T_bl, gates[i]), first[i].beacon);
    }
  AssociateOptions bad;
  bad.gate_chi2 = std::numeric_limits<double>::quiet_NaN();
  EXPECT_THROW(associate_jcbb(obs.data(), n, beacons.data(), nb, prior, P, T_bl, bad), std::invalid_argument);
  bad.gate_chi2 = -1.0;
  EXPECT_THROW(associate_jcbb(obs.data(), n, beacons.data(), nb, prior, P, T_bl, bad), std::invalid_argument);
  AssociateOptions o;
  o.gate_chi2 = gates[0];
  EXPECT_EQ(associate_jcbb(obs.data(), n, beacons.data(), nb, prior, P, T_bl, o).beacon, first[0].beacon);
}

TEST(IdentFast, EnginePoolEqualsIdentifyGlobalOverASequence) {
  // A square (4 equally good hypotheses), then fewer beacons, clutter, too few observations and
  // invalid input, in a changing order: the engine's pooled results (its buffers reused) equal a
  // fresh identify_global every time.
  const std::vector<Beacon> square = {{1, 1.0, 1.0, 0.05}, {2, -1.0, 1.0, 0.05}, {3, -1.0, -1.0, 0.05},
                                      {4, 1.0, -1.0, 0.05}, {5, 0.3, 1.0, 0.05}};
  IdentifyConfig cfg;
  cfg.report_all = true;
  const Pose2 T_bl{0.03, -0.01, 0.05};
  detail::IdentifyEngine engine(square.data(), static_cast<int>(square.size()), T_bl, cfg);
  std::vector<Hypothesis> pool;
  std::mt19937 rng(21);
  std::uniform_real_distribution<double> ux(-0.6, 0.6), ut(-kPi, kPi);
  int max_h = 0, min_h = 1 << 30;
  for (int k = 0; k < 60; ++k) {
    const Pose2 truth{ux(rng), ux(rng), ut(rng)};
    std::vector<Vec2> b;
    const int nb = 2 + k % 4;  // 2..5 of the beacons seen
    for (int i = 0; i < nb; ++i) b.push_back({square[(i + k) % 5].x, square[(i + k) % 5].y});
    std::vector<Observation> obs = beaconloc_test::simulate(truth, T_bl, b, 0.005, 0.003, &rng);
    if (k % 3 == 0) obs.push_back(beaconloc_test::predict(truth, T_bl, {ux(rng), ux(rng)}));  // clutter
    if (k % 7 == 0) obs.resize(1);                                                           // too few
    if (k % 11 == 0) obs[0].var_range = -1.0;                                                // invalid
    const int n = static_cast<int>(obs.size());
    const std::vector<Hypothesis> ref = identify_global(obs.data(), n, square.data(), 5, T_bl, cfg);
    const int got = engine.identify(obs.data(), n, pool);
    ASSERT_EQ(got, static_cast<int>(ref.size())) << k;
    ASSERT_GE(static_cast<int>(pool.size()), got);
    for (int h = 0; h < got; ++h) {
      EXPECT_EQ(pool[h].beacon_of_obs, ref[h].beacon_of_obs) << k;
      EXPECT_EQ(pool[h].n_matched, ref[h].n_matched);
      EXPECT_EQ(pool[h].score, ref[h].score);
      EXPECT_EQ(pool[h].estimate.pose.x, ref[h].estimate.pose.x);
      EXPECT_EQ(pool[h].estimate.pose.theta, ref[h].estimate.pose.theta);
      EXPECT_EQ(pool[h].estimate.cost, ref[h].estimate.cost);
    }
    const std::vector<Hypothesis> via_vector = engine.identify(obs.data(), n);
    ASSERT_EQ(via_vector.size(), ref.size());
    max_h = std::max(max_h, got);
    min_h = std::min(min_h, got);
  }
  EXPECT_GE(max_h, 2);  // the sequence does exercise the pool growing and shrinking
  EXPECT_EQ(min_h, 0);
}

TEST(IdentFast, CanMatchIsANecessaryCondition) {
  // Random poses on the rectangle and an asymmetric map, with clutter near beacon-like distances:
  // whenever can_match(n) says no, no hypothesis of the identification matches n observations
  // (exactness of the stale-prior shortcut); and it does say no for some (it is not vacuous).
  const std::vector<Beacon> rect = {{1, 0.9, 0.65, 0.05}, {2, -0.9, 0.65, 0.05}, {3, -0.9, -0.65, 0.05},
                                    {4, 0.9, -0.65, 0.05}};
  const std::vector<Beacon> asym = {{1, 0.9, 0.65, 0.05}, {2, -0.9, 0.65, 0.05}, {3, -0.9, -0.65, 0.05},
                                    {4, 0.9, -0.65, 0.05}, {5, 0.35, 0.65, 0.05}};
  IdentifyConfig cfg;
  cfg.report_all = true;
  const Pose2 T_bl{0.02, 0.0, 0.1};
  std::mt19937 rng(8);
  std::uniform_real_distribution<double> ux(-0.8, 0.8), uy(-0.55, 0.55), ut(-kPi, kPi);
  int said_no = 0, said_no_nontrivial = 0, said_yes_and_found = 0;
  for (const auto* map : {&rect, &asym}) {
    const int nb = static_cast<int>(map->size());
    detail::IdentifyEngine engine(map->data(), nb, T_bl, cfg);
    std::vector<Hypothesis> pool;
    for (int k = 0; k < 300; ++k) {
      const Pose2 truth{ux(rng), uy(rng), ut(rng)};
      std::vector<Vec2> b;
      for (int i = 0; i < nb; ++i)
        if ((k >> (i % 4)) & 1 || i == k % nb) b.push_back({(*map)[i].x, (*map)[i].y});
      std::vector<Observation> obs = beaconloc_test::simulate(truth, T_bl, b, 0.004, 0.004, &rng);
      for (int c = 0; c < 1 + k % 3; ++c) obs.push_back(beaconloc_test::predict(truth, T_bl, {ux(rng), uy(rng)}, 0.004, 0.004));
      const int n = static_cast<int>(obs.size());
      const int got = engine.identify(obs.data(), n, pool);
      int most = 0;
      for (int h = 0; h < got; ++h) most = std::max(most, pool[h].n_matched);
      for (int want = 2; want <= 6; ++want) {
        const bool may = engine.can_match(obs.data(), n, want);
        if (!may) {
          ++said_no;
          said_no_nontrivial += want <= std::min(n, nb);  // not decided by the counts alone
          EXPECT_LT(most, want) << k;
        } else if (most >= want) {
          ++said_yes_and_found;
        }
      }
    }
  }
  EXPECT_GT(said_no, 100);
  EXPECT_GT(said_no_nontrivial, 50);
  EXPECT_GT(said_yes_and_found, 100);
}
