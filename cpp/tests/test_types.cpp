#include <gtest/gtest.h>
#include "beaconloc/beaconloc.hpp"
using namespace beaconloc;

TEST(Types, WrapAngle) {
  EXPECT_NEAR(wrap_angle(3 * kPi), kPi, 1e-12);
  EXPECT_NEAR(wrap_angle(-kPi), kPi, 1e-12);
  EXPECT_NEAR(wrap_angle(0.5), 0.5, 1e-15);
  EXPECT_NEAR(wrap_angle(-7.0), -7.0 + 2 * kPi, 1e-12);
}

TEST(Types, PoseComposeInverse) {
  Pose2 a{1.0, 2.0, 0.5}, b{-0.3, 0.2, -1.2};
  Pose2 ab = a * b;
  Pose2 back = ab * b.inverse();
  EXPECT_NEAR(back.x, a.x, 1e-12);
  EXPECT_NEAR(back.y, a.y, 1e-12);
  EXPECT_NEAR(back.theta, a.theta, 1e-12);
  // Hand-computed: the point (1, 0) of frame b, with T_a_b = (1, 2, pi/2), is (1, 3) in a.
  Vec2 p = Pose2{1.0, 2.0, kPi / 2}.apply({1.0, 0.0});
  EXPECT_NEAR(p.x, 1.0, 1e-12);
  EXPECT_NEAR(p.y, 3.0, 1e-12);
}

TEST(Types, SimTwoFanIsFullCircle) {
  LidarGeometry g;  // defaults: SimTwo ranger2d, 360 rays over 360 deg in steps of 360/359
  EXPECT_TRUE(g.full_circle());
  EXPECT_NEAR(g.ray_angle(0), -kPi, 1e-12);
  EXPECT_NEAR(g.ray_angle(359), kPi, 1e-12);  // rays 0 and 359 both point backwards
  LidarGeometry hokuyo{1081, -0.75 * kPi, kPi / 720.0, 0.02, 30.0, 0.0, {}};
  EXPECT_FALSE(hokuyo.full_circle());
}

TEST(Odometry, StraightAndTurnOnSpot) {
  Pose2 p = integrate_arcs({0, 0, 0}, 0.5, 0.5, 0.186);
  EXPECT_NEAR(p.x, 0.5, 1e-12);
  EXPECT_NEAR(p.y, 0.0, 1e-12);
  Pose2 q = integrate_arcs({0, 0, 0}, -0.093 * kPi / 2, 0.093 * kPi / 2, 0.186);
  EXPECT_NEAR(q.theta, kPi / 2, 1e-12);
  EXPECT_NEAR(q.x, 0.0, 1e-12);
}
