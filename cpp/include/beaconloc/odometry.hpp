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

namespace beaconloc {

/// Jacobians of integrate_arcs at (T_odom_base, d_l, d_r), row-major:
///   F (3x3) = d(x', y', theta') / d(x, y, theta)
///   G (3x2) = d(x', y', theta') / d(d_l, d_r)
/// with a = theta + dtheta/2:  F = [[1, 0, -d sin a], [0, 1, d cos a], [0, 0, 1]],
///   G = [[cos a / 2 + d sin a / (2b), cos a / 2 - d sin a / (2b)],
///        [sin a / 2 - d cos a / (2b), sin a / 2 + d cos a / (2b)],
///        [-1 / b, 1 / b]].
inline void integrate_arcs_jacobians(const Pose2& T_odom_base, double d_l, double d_r, double wheel_base,
                                     double F[9], double G[6]) {
  const double d = 0.5 * (d_l + d_r);
  const double dth = (d_r - d_l) / wheel_base;
  const double a = T_odom_base.theta + 0.5 * dth;
  const double c = std::cos(a), s = std::sin(a);
  const double k = 0.5 * d / wheel_base;
  F[0] = 1; F[1] = 0; F[2] = -d * s;
  F[3] = 0; F[4] = 1; F[5] = d * c;
  F[6] = 0; F[7] = 0; F[8] = 1;
  G[0] = 0.5 * c + k * s; G[1] = 0.5 * c - k * s;
  G[2] = 0.5 * s - k * c; G[3] = 0.5 * s + k * c;
  G[4] = -1.0 / wheel_base; G[5] = 1.0 / wheel_base;
}

/// Jacobians of integrate_velocity written with the step's distance d = v dt and turn dth = omega dt:
///   F (3x3) = d(x', y', theta') / d(x, y, theta),  G (3x2) = d(x', y', theta') / d(d, dth)
/// with a = theta + dth/2:  F = [[1, 0, -d sin a], [0, 1, d cos a], [0, 0, 1]],
///   G = [[cos a, -d sin a / 2], [sin a, d cos a / 2], [0, 1]].
inline void integrate_velocity_jacobians(const Pose2& T_odom_base, double v, double omega, double dt,
                                         double F[9], double G[6]) {
  const double d = v * dt, dth = omega * dt;
  const double a = T_odom_base.theta + 0.5 * dth;
  const double c = std::cos(a), s = std::sin(a);
  F[0] = 1; F[1] = 0; F[2] = -d * s;
  F[3] = 0; F[4] = 1; F[5] = d * c;
  F[6] = 0; F[7] = 0; F[8] = 1;
  G[0] = c; G[1] = -0.5 * d * s;
  G[2] = s; G[3] = 0.5 * d * c;
  G[4] = 0; G[5] = 1;
}

}  // namespace beaconloc
