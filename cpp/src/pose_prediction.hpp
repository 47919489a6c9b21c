// A beacon's predicted range and bearing with their Jacobians from one pose (private header of the
// core): predict_observation (ekf.hpp) is one call of it; the association predicts every beacon of
// the map from the same pose, the heading's cos / sin evaluated once. Symbols as in ekf.hpp.
#pragma once
#include <cmath>

#include "beaconloc/ekf.hpp"
#include "fastmath.hpp"

namespace beaconloc {
namespace detail {

/// The laser's position t = T_map_base.xy + R(theta) (lx, ly) and dt/dtheta = (jx, jy) for one pose;
/// predict() then gives the range |c - t|, the bearing wrap(atan2(c - t) - theta - mount_theta) and
/// their rows of d(range, bearing) / d(x, y, theta) for a beacon centre c (map frame).
struct PosePrediction {
  double theta, mount_theta, tx, ty, jx, jy;
  PosePrediction(const Pose2& T_map_base, const Pose2& T_base_laser)
      : theta(T_map_base.theta), mount_theta(T_base_laser.theta) {
    const double c = std::cos(T_map_base.theta), s = std::sin(T_map_base.theta);
    const double Rlx = c * T_base_laser.x - s * T_base_laser.y;
    const double Rly = s * T_base_laser.x + c * T_base_laser.y;
    jx = -Rly;  // d t_laser / d theta
    jy = Rlx;
    tx = T_map_base.x + Rlx;
    ty = T_map_base.y + Rly;
  }
  void predict(const Vec2& c_map, PredictedObservation& p) const {
    const double dx = c_map.x - tx, dy = c_map.y - ty;
    // sqrt of the squares and atan2_fast, no libm calls (within a few ulp of hypot / atan2); a distance
    // beyond ~1e154 m comes out inf, which every caller treats as an invalid prediction
    p.range = std::sqrt(dx * dx + dy * dy);
    const double psi = fastmath::atan2_fast(dy, dx);
    p.bearing = wrap_angle(psi - theta - mount_theta);
    const double r = p.range > 0 ? p.range : 1.0;
    const double cp = dx / r, sp = dy / r;
    p.H_range[0] = -cp;
    p.H_range[1] = -sp;
    p.H_range[2] = -(cp * jx + sp * jy);
    p.H_bearing[0] = sp / r;
    p.H_bearing[1] = -cp / r;
    p.H_bearing[2] = (sp * jx - cp * jy) / r - 1.0;
  }
};

}  // namespace detail
}  // namespace beaconloc
