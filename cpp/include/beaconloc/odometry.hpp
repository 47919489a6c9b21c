// Differential-drive kinematics (algorithms.md section 5).
//   d_l, d_r : arc lengths travelled by the left and right wheels (m)
//   b        : wheel base, distance between the wheels' contact points (m)
//   d = (d_l + d_r) / 2,  dtheta = (d_r - d_l) / b
//   midpoint integration: x += d cos(theta + dtheta/2), y += d sin(theta + dtheta/2), theta += dtheta
#pragma once
#include "beaconloc/types.hpp"

namespace beaconloc {

struct DiffDriveParams {
  double wheel_radius_left = 0.06884 / 2.0;   ///< m
  double wheel_radius_right = 0.06884 / 2.0;  ///< m
  double wheel_base = 0.186;                  ///< m
  int ticks_per_rev = 3840;
  /// Arc length of one encoder tick of the left / right wheel (m).
  double tick_left() const { return 2.0 * kPi * wheel_radius_left / ticks_per_rev; }
  double tick_right() const { return 2.0 * kPi * wheel_radius_right / ticks_per_rev; }
};

/// Pose after the wheels travel arcs d_l, d_r from pose T_odom_base (midpoint rule).
inline Pose2 integrate_arcs(const Pose2& T_odom_base, double d_l, double d_r, double wheel_base) {
  const double d = 0.5 * (d_l + d_r);
  const double dth = (d_r - d_l) / wheel_base;
  const double a = T_odom_base.theta + 0.5 * dth;
  return {T_odom_base.x + d * std::cos(a), T_odom_base.y + d * std::sin(a),
          wrap_angle(T_odom_base.theta + dth)};
}

/// Pose after moving with body velocities (v, omega) for dt seconds (midpoint rule).
inline Pose2 integrate_velocity(const Pose2& T_odom_base, double v, double omega, double dt) {
  const double a = T_odom_base.theta + 0.5 * omega * dt;
  return {T_odom_base.x + v * dt * std::cos(a), T_odom_base.y + v * dt * std::sin(a),
          wrap_angle(T_odom_base.theta + omega * dt)};
}

}  // namespace beaconloc
