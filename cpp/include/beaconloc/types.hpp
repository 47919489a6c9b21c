// beaconloc core types: poses, beacons, LiDAR geometry, range-noise model.
// Conventions (REP-103): metres, radians, x forward, y left, angles counter-clockwise.
// A pose T_a_b = (x, y, theta) maps points of frame b into frame a: p_a = R(theta) p_b + (x, y).
#pragma once
#include <cmath>
#include <cstdint>
#include <vector>

namespace beaconloc {

constexpr double kPi = 3.14159265358979323846;

/// Wrap an angle to (-pi, pi]: fmod(a + pi, 2 pi) shifted back, with the (exact) fmod called only when
/// a + pi is outside [0, 2 pi), where it would return its argument unchanged.
inline double wrap_angle(double a) {
  double t = a + kPi;
  if (!(t >= 0.0 && t < 2.0 * kPi)) t = std::fmod(t, 2.0 * kPi);
  if (t <= 0.0) t += 2.0 * kPi;
  return t - kPi;
}

struct Vec2 {
  double x = 0.0, y = 0.0;
};

/// SE(2) pose T_a_b: position (x, y) of frame b's origin in frame a, heading theta of b's x axis.
struct Pose2 {
  double x = 0.0, y = 0.0, theta = 0.0;

  /// T_a_c = T_a_b * T_b_c
  Pose2 operator*(const Pose2& b) const {
    const double c = std::cos(theta), s = std::sin(theta);
    return {x + c * b.x - s * b.y, y + s * b.x + c * b.y, wrap_angle(theta + b.theta)};
  }
  /// p_a = T_a_b * p_b
  Vec2 apply(const Vec2& p) const {
    const double c = std::cos(theta), s = std::sin(theta);
    return {x + c * p.x - s * p.y, y + s * p.x + c * p.y};
  }
  /// T_b_a
  Pose2 inverse() const {
    const double c = std::cos(theta), s = std::sin(theta);
    return {-c * x - s * y, s * x - c * y, wrap_angle(-theta)};
  }
};

/// A beacon of the map: a cylinder of radius `radius` centred at (x, y); radius 0 = point/flat reflector.
struct Beacon {
  int id = 0;
  double x = 0.0, y = 0.0, radius = 0.0;
};

/// Range noise standard deviation as a function of the true range r (metres):
///   sigma(r) = constant + proportional * r + exp_scale * exp(exp_rate * r)
/// The "simtwo" model is constant = proportional = 0, exp_scale = 0.001524, exp_rate = 1.3103.
struct RangeNoise {
  double constant = 0.0;
  double proportional = 0.0;
  double exp_scale = 0.0;
  double exp_rate = 0.0;
  double sigma(double r) const {
    double s = constant + proportional * r;
    if (exp_scale != 0.0) s += exp_scale * std::exp(exp_rate * r);
    return s;
  }
};

/// Geometry of a 2D scanning LiDAR. Ray i points at angle_min + i * angle_increment in the laser frame
/// and is measured at time i * time_increment after the scan stamp.
struct LidarGeometry {
  int n_rays = 360;
  double angle_min = -kPi;
  double angle_increment = 2.0 * kPi / 359.0;
  double range_min = 0.0;
  double range_max = 6.0;
  double time_increment = 0.0;
  Pose2 T_base_laser{};  ///< the laser's mounting on the robot base
  double ray_angle(int i) const { return angle_min + i * angle_increment; }
  /// True when the fan covers the full circle, so the last ray neighbours the first.
  bool full_circle() const {
    return std::fabs(angle_increment) * n_rays >= 2.0 * kPi - 1.5 * std::fabs(angle_increment);
  }
};

/// 3x3 symmetric covariance of (x, y, theta), row-major.
struct Cov3 {
  double m[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
  double& operator()(int r, int c) { return m[3 * r + c]; }
  double operator()(int r, int c) const { return m[3 * r + c]; }
};

/// One beacon observation in the laser frame: range r (m) from the laser origin to the beacon's
/// centre and bearing phi (rad, counter-clockwise from the laser's +x), with their covariance
/// [[var_range, cov_range_bearing], [cov_range_bearing, var_bearing]]. A NaN range means bearing
/// only (infrared, camera); a NaN bearing means range only (UWB). time_offset (s) is the time of
/// the observation after the scan stamp (for deskew and tracking).
struct Observation {
  double range = 0.0;
  double bearing = 0.0;
  double var_range = 1e-4;
  double cov_range_bearing = 0.0;
  double var_bearing = 1e-4;
  double time_offset = 0.0;
  bool has_range() const { return std::isfinite(range); }
  bool has_bearing() const { return std::isfinite(bearing); }
};

/// A pose estimate T_map_base with its covariance and the solver's bookkeeping.
struct PoseEstimate {
  Pose2 pose{};
  Cov3 cov{};
  bool ok = false;        ///< false: the solver could not produce a pose (too few or degenerate observations)
  int n_used = 0;         ///< observations that entered the solution
  int iterations = 0;
  double cost = 0.0;      ///< final sum of squared whitened residuals (chi-square with dof = m - 3)
};

enum class FixStatus : int { ok = 0, ambiguous = 1, no_fix = 2 };

}  // namespace beaconloc
