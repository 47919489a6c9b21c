// Tests of a fix's a posteriori terms (fix_terms.hpp) on hand-computed cases; their equality with the Python
// reference over simulated scans is tests/test_fix_terms.py.
#include <gtest/gtest.h>

#include <cmath>
#include <vector>

#include "beaconloc/fix_terms.hpp"

using namespace beaconloc;

namespace {
Detection det(double range, double bearing, double var_range, double var_bearing, int n_points = 0,
              double rms = 0.0) {
  Detection d;
  d.obs.range = range;
  d.obs.bearing = bearing;
  d.obs.var_range = var_range;
  d.obs.cov_range_bearing = 0.0;
  d.obs.var_bearing = var_bearing;
  d.n_points = n_points;
  d.rms_residual = rms;
  return d;
}
}  // namespace

TEST(FixTerms, ResidualsAtBothLevelsByHand) {
  const std::vector<Beacon> beacons = {{0, 2.0, 0.0, 0.05}, {1, 0.0, 3.0, 0.05}, {2, -2.0, 0.0, 0.05}};
  // range 1 cm long with sigma 1 cm: chi2 1; bearing 2 mrad off with sigma 2 mrad: chi2 1; the third unused
  const std::vector<Detection> d = {det(2.01, 0.0, 1e-4, 1e-4, 12, 0.5), det(3.0, M_PI / 2 + 0.002, 1e-4, 4e-6, 7, 1.0),
                                    det(1.0, 1.0, 1e-4, 1e-4, 30, 3.0)};
  const std::vector<int> assoc = {0, 1, -1};
  const FixResiduals r = fix_residuals({0, 0, 0}, d.data(), assoc.data(), 3, beacons, {0, 0, 0});
  EXPECT_NEAR(r.chi2_rays, 0.25 * 10 + 1.0 * 5, 1e-12);  // rms^2 (n_points - 2)
  EXPECT_EQ(r.dof_rays, 15.0);
  EXPECT_NEAR(r.chi2_beacons, 2.0, 1e-9);
  EXPECT_EQ(r.dof_beacons, 1);  // 2 n - 3
  // a covariance that is not positive definite: no beacon level
  std::vector<Detection> bad = d;
  bad[1].obs.var_bearing = 0.0;
  const FixResiduals rb = fix_residuals({0, 0, 0}, bad.data(), assoc.data(), 3, beacons, {0, 0, 0});
  EXPECT_TRUE(std::isnan(rb.chi2_beacons));
  EXPECT_EQ(rb.dof_beacons, 0);
}

TEST(FixTerms, VarianceFactorTestsEachLevel) {
  const double z = 1.6448536269514722;  // alpha = 0.05
  EXPECT_EQ(variance_factor({40.0, 40.0, 3.0, 3}, z, 3.0), 1.0);       // both levels pass
  EXPECT_NEAR(variance_factor({360.0, 40.0, 27.0, 3}, z, 3.0), 9.0, 1e-12);  // rays 9x, beacons then pass
  EXPECT_NEAR(variance_factor({40.0, 40.0, 20.0, 1}, z, 3.0), 23.0 / 4.0, 1e-12);  // (nu0 + t) / (nu0 + 1)
  EXPECT_EQ(variance_factor({0.0, 0.0, 0.0, 0}, z, 3.0), 1.0);         // no redundancy
  EXPECT_NEAR(chi2_quantile_wh(z, 10.0), 18.307, 0.03 * 18.307);        // table: 18.307
}

TEST(FixTerms, DetectionTimeIsTheMiddleRayAcrossTheSeam) {
  Detection d;
  d.first_ray = 10;
  d.last_ray = 20;
  EXPECT_DOUBLE_EQ(detection_time(d, 1e-3, 360), 0.015);
  d.first_ray = 350;
  d.last_ray = 5;  // wraps: rays 350..364, middle 357.5
  EXPECT_DOUBLE_EQ(detection_time(d, 1e-3, 360), 0.3575);
  d.first_ray = 358;
  d.last_ray = 6;  // middle 362 = ray 2
  EXPECT_DOUBLE_EQ(detection_time(d, 1e-3, 360), 0.002);
}

TEST(FixTerms, SkewOfDetectionsAllSeenAtOneTimeIsTheRigidMotion) {
  // four beacons around a robot at the origin (laser at the base origin), all seen T s after the stamp:
  // the fix is off by the base motion (v T, 0, omega T), so G = [[-T, 0], [0, 0], [0, -T]]
  const std::vector<Beacon> beacons = {{0, 2, 0, 0.05}, {1, 0, 2, 0.05}, {2, -2, 0, 0.05}, {3, 0, -2, 0.05}};
  std::vector<Detection> d;
  for (const Beacon& b : beacons) d.push_back(det(std::hypot(b.x, b.y), std::atan2(b.y, b.x), 1e-4, 1e-5));
  const std::vector<int> assoc = {0, 1, 2, 3};
  const double T = 0.05;
  const std::vector<double> times(4, T);
  SkewTerms s;
  ASSERT_TRUE(skew_sensitivity({0, 0, 0}, d.data(), assoc.data(), 4, beacons, {0, 0, 0}, times.data(), nullptr, &s));
  const double G[6] = {-T, 0, 0, 0, 0, -T};
  for (int i = 0; i < 6; ++i) EXPECT_NEAR(s.G[i], G[i], 1e-12) << i;
  for (double v : s.dpose) EXPECT_EQ(v, 0.0);
  // deskewed by u = (0.2 m/s, 0.4 rad/s): the pose moves back by about (v T, 0, omega T)
  const double u[2] = {0.2, 0.4};
  ASSERT_TRUE(skew_sensitivity({0, 0, 0}, d.data(), assoc.data(), 4, beacons, {0, 0, 0}, times.data(), u, &s));
  EXPECT_NEAR(s.dpose[0], -u[0] * T, 1e-4);
  EXPECT_NEAR(s.dpose[1], 0.0, 1e-4);
  EXPECT_NEAR(s.dpose[2], -u[1] * T, 1e-6);
  // one detection does not fix a pose
  const std::vector<int> one = {0, -1, -1, -1};
  EXPECT_FALSE(skew_sensitivity({0, 0, 0}, d.data(), one.data(), 4, beacons, {0, 0, 0}, times.data(), nullptr, &s));
}

TEST(FixTerms, FixTermsScaleThenAddTheSkewCovariance) {
  const std::vector<Beacon> beacons = {{0, 2, 0, 0.05}, {1, 0, 2, 0.05}, {2, -2, 0, 0.05}, {3, 0, -2, 0.05}};
  std::vector<Detection> d;
  for (const Beacon& b : beacons) {
    d.push_back(det(std::hypot(b.x, b.y), std::atan2(b.y, b.x), 1e-4, 1e-5, 12, 3.0));  // rays 9x noisier
    d.back().first_ray = d.back().last_ray = 100;
  }
  const std::vector<int> assoc = {0, 1, 2, 3};
  Cov3 C0;
  C0.m[0] = C0.m[4] = 1e-6;
  C0.m[8] = 1e-7;
  FixTermsOptions o;
  o.time_increment = 5e-4;  // every detection at ray 100: T = 0.05 s
  o.n_rays = 360;
  o.S_u[0] = 0.01;
  o.S_u[3] = 0.04;
  const FixTerms f = fix_terms({0, 0, 0}, C0, d.data(), assoc.data(), 4, beacons, {0, 0, 0}, o);
  ASSERT_TRUE(f.has_residuals && f.has_skew);
  EXPECT_NEAR(f.variance_factor, 9.0, 1e-12);  // chi2_rays = 9 * 40 over 40 dof, beacons exact
  const double T = 0.05;
  EXPECT_NEAR(f.cov(0, 0), 9e-6 + T * T * 0.01, 1e-15);
  EXPECT_NEAR(f.cov(2, 2), 9e-7 + T * T * 0.04, 1e-15);
  EXPECT_NEAR(f.cov(1, 1), 9e-6, 1e-15);
  EXPECT_EQ(f.pose.x, 0.0);  // no velocity: nothing to deskew by
}
