// Tests of the tracker's per-scan maths (tracker_step.hpp) on hand-computed cases: the gain P (P + Q)^-1,
// the conditioning on the shared deskew error, the deskew error terms, the miss count and the interval
// prediction's systematic share and scale.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "beaconloc/deskew.hpp"
#include "beaconloc/tracker_step.hpp"

using namespace beaconloc;

namespace {
Cov3 diag3(double a, double b, double c) {
  Cov3 P;
  P(0, 0) = a;
  P(1, 1) = b;
  P(2, 2) = c;
  return P;
}
}  // namespace

TEST(TrackerStep, GainOfDiagonalAndFullMatrices) {
  double A[9];
  ASSERT_TRUE(gain_against(diag3(1, 2, 3), diag3(1, 2, 1), A));
  const double want[9] = {0.5, 0, 0, 0, 0.5, 0, 0, 0, 0.75};
  for (int i = 0; i < 9; ++i) EXPECT_NEAR(A[i], want[i], 1e-15);
  // a full symmetric pair with a pivot swap (P + Q has a small leading entry): A (P + Q) = P
  Cov3 P, Q;
  const double p[9] = {1e-3, 0.2, 0.1, 0.2, 2.0, 0.3, 0.1, 0.3, 1.5};
  const double q[9] = {1e-4, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.2};
  for (int i = 0; i < 9; ++i) {
    P.m[i] = p[i];
    Q.m[i] = q[i];
  }
  ASSERT_TRUE(gain_against(P, Q, A));
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double v = 0;
      for (int k = 0; k < 3; ++k) v += A[3 * i + k] * (P(k, j) + Q(k, j));
      EXPECT_NEAR(v, P(i, j), 1e-12) << i << "," << j;
    }
  EXPECT_FALSE(gain_against(Cov3{}, Cov3{}, A));  // P + Q = 0: singular
}

TEST(TrackerStep, ConditionHalvesTheInnovationForEqualPriorAndSharedError) {
  // A = P (P + Q)^-1 = I / 2: x+ = x + (y - x) / 2, P+ = P - P / 2 + P_y / 4
  Ekf e({0.2, -0.1, 0.3}, diag3(0.01, 0.01, 0.01));
  ASSERT_TRUE(condition_on_shared(e, {0, 0, 0}, diag3(0.04, 0.04, 0.04), diag3(0.04, 0.04, 0.04)));
  EXPECT_NEAR(e.pose().x, 0.1, 1e-15);
  EXPECT_NEAR(e.pose().y, -0.05, 1e-15);
  EXPECT_NEAR(e.pose().theta, 0.15, 1e-15);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) EXPECT_NEAR(e.cov()(i, j), i == j ? 0.0225 : 0.0, 1e-15);
  // across the seam: y at -2.9 rad is 2 pi - 5.9 ahead of x at 3.0; half of that from 3.0 is past pi
  Ekf w({0, 0, -2.9}, diag3(0.01, 0.01, 0.01));
  ASSERT_TRUE(condition_on_shared(w, {0, 0, 3.0}, diag3(0.04, 0.04, 0.04), diag3(0.04, 0.04, 0.04)));
  EXPECT_NEAR(w.pose().theta, 3.0 + 0.5 * (2 * M_PI - 5.9) - 2 * M_PI, 1e-12);
  // singular P + Q: the filter is left alone
  Ekf s({1, 2, 0.5}, diag3(0.01, 0.01, 0.01));
  EXPECT_FALSE(condition_on_shared(s, {0, 0, 0}, Cov3{}, Cov3{}));
  EXPECT_EQ(s.pose().x, 1.0);
}

TEST(TrackerStep, DeskewErrorTermsOfAStraightAndATurningMotion) {
  const DeskewErrorModel md{0.2, 1e-4, 3e-4, 0.01};
  Observation o[2];
  o[0].range = 2.0;
  o[0].bearing = 0.0;
  o[1].range = 0.01;  // the range floor of 0.05 in var_t / r^2
  o[1].bearing = 1.0;
  const Pose2 rel[2] = {{0.1, 0.0, 0.0}, {0.0, 0.0, 0.5}};  // 0.1 m straight; a turn on the spot of 0.5 rad
  Observation moved[2] = {o[0], o[1]};
  for (int j = 0; j < 2; ++j) deskew_observation(&moved[j], rel[j], Pose2{});
  EXPECT_NEAR(moved[0].range, 2.1, 1e-12);  // the beacon 0.1 m further from the base at the stamp
  double shared[2];
  const int first[2] = {0, 0}, last[2] = {0, 0};
  deskew_detections(nullptr, nullptr, 0, 0.0, 0.01, nullptr, Pose2{}, DetectorConfig{}, first, last, rel, o, 2, md,
                    shared);
  // straight: d_l = d_r = 0.1, slip = (1e-4 + 3e-4) 0.1; var_th = slip / b^2, var_t = slip / 4 + (0.01 * 0.1)^2
  const double slip0 = 4e-4 * 0.1, vth0 = slip0 / 0.04, vt0 = slip0 / 4 + 1e-6;
  // on the spot: d_l = d_r = 0.05 (b theta / 2), slip = 4e-4 * 0.05; var_th += (0.01 * 0.5)^2
  const double slip1 = 4e-4 * 0.05, vth1 = slip1 / 0.04 + 2.5e-5, vt1 = slip1 / 4;
  EXPECT_NEAR(o[0].var_range, moved[0].var_range + vt0, 1e-15);
  EXPECT_NEAR(o[0].var_bearing, moved[0].var_bearing + vth0 + vt0 / (2.1 * 2.1), 1e-15);
  EXPECT_NEAR(o[1].var_range, moved[1].var_range + vt1, 1e-15);
  EXPECT_NEAR(o[1].var_bearing, moved[1].var_bearing + vth1 + vt1 / 0.0025, 1e-13);
  EXPECT_NEAR(shared[0], 0.5 * (vt0 + vt1), 1e-16);
  EXPECT_NEAR(shared[1], 0.5 * (vth0 + vth1), 1e-16);
}

TEST(TrackerStep, MissCountOfBeaconsInClearView) {
  const Vec2 b[4] = {{1, 0}, {2, 0}, {0, 1}, {-1, 0}};  // ahead, beyond range, left, behind
  ViewModel v{0.1, 1.5, false, -2.0, 2.0};
  EXPECT_EQ(count_missed({0, 0, 0}, {}, b, 4, v, nullptr, 0), 2);
  const int seen[1] = {0};
  EXPECT_EQ(count_missed({0, 0, 0}, {}, b, 4, v, seen, 1), 1);
  v.full_circle = true;
  EXPECT_EQ(count_missed({0, 0, 0}, {}, b, 4, v, nullptr, 0), 3);
  EXPECT_EQ(count_missed({0, 0, M_PI}, {}, b, 4, ViewModel{0.1, 1.5, false, -2.0, 2.0}, nullptr, 0), 2);
}

TEST(TrackerStep, IntervalPredictionAddsTheSystematicShareOnTheWholeArc) {
  // a straight track at 1 m/s sampled at 50 Hz, predicted over 0.5 s: the arc d = 0.5, dth = 0
  std::vector<double> t, x, y, th;
  for (int k = 0; k <= 50; ++k) {
    t.push_back(0.02 * k);
    x.push_back(0.02 * k);
    y.push_back(0.0);
    th.push_back(0.0);
  }
  IntervalModel md;
  md.segments.wheel_base = 0.2;
  md.segments.wheel = {1e-4, 1e-4, 0.0};
  md.systematic = 0.0;
  const int m = static_cast<int>(t.size());
  auto run = [&](const IntervalModel& mm, Ekf* e, Pose2* at, bool* have) {
    Ekf* list[1] = {e};
    return predict_interval(list, 1, t.data(), x.data(), y.data(), th.data(), m, 0.0, 0.5, mm, at, have);
  };
  Ekf a({0, 0, 0}, diag3(1e-4, 1e-4, 1e-4)), b({0, 0, 0}, diag3(1e-4, 1e-4, 1e-4));
  Pose2 at;
  bool have = true;
  EXPECT_EQ(run(md, &a, &at, &have), 0);
  EXPECT_FALSE(have);  // no systematic share, no scale: no interval pose needed
  EXPECT_NEAR(a.pose().x, 0.5, 1e-12);
  md.systematic = 0.01;
  run(md, &b, &at, &have);
  ASSERT_TRUE(have);
  EXPECT_NEAR(at.x, 0.5, 1e-15);
  // Q_sys = (s d)^2 along the heading (G's first column (1, 0, 0)); dth = 0 adds nothing else
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      EXPECT_NEAR(b.cov()(i, j) - a.cov()(i, j), (i == 0 && j == 0) ? 2.5e-5 : 0.0, 1e-15) << i << "," << j;
  // a distance scale of 1.1: the filter moves 0.55 m, the share on the scaled arc ((s^2 + var) (1.1 d)^2)
  Ekf c({0, 0, 0}, diag3(1e-4, 1e-4, 1e-4));
  md.k_d = 1.1;
  md.var_k_d = 1e-4;
  run(md, &c, &at, &have);
  EXPECT_NEAR(c.pose().x, 0.55, 1e-12);
  EXPECT_NEAR(c.pose().y, 0.0, 1e-15);
  EXPECT_NEAR(c.cov()(0, 0) - a.cov()(0, 0), 2e-4 * 0.55 * 0.55, 1e-15);
}
