// Private header of the core: cheaper forms of the Pose2 products (types.hpp) for the identification /
// visibility / refinement hot paths.
//   compose_exact(a, b) == a * b (same expression); with b.x = b.y = 0 (a mounting without
//                          offset, the usual case) the terms c b.x - s b.y are +-0 and cos / sin are not
//                          needed: the result equals a * b in value (a -0.0 coordinate may come out +0.0).
//   inverse_exact(p)    == p.inverse() likewise (p.x = p.y = 0: no cos / sin).
//   wrap_angle_near(a)  == wrap_angle(a) bit for bit, without fmod also for t = a + pi in [2 pi, 4 pi)
//                          and in (-2 pi, 0) (e.g. an angle plus a half turn, a difference of two
//                          angles): fmod(t, 2 pi) is t - 2 pi there, exact (Sterbenz), and t here.
#pragma once
#include <cmath>

#include "beaconloc/types.hpp"

namespace beaconloc {
namespace exact {

inline double wrap_angle_near(double a) {
  constexpr double k2Pi = 2.0 * kPi;
  double t = a + kPi;
  if (t >= k2Pi && t < 2.0 * k2Pi) t -= k2Pi;
  else if (!(t > -k2Pi && t < k2Pi)) t = std::fmod(t, k2Pi);
  if (t <= 0.0) t += k2Pi;
  return t - kPi;
}

inline Pose2 compose_exact(const Pose2& a, const Pose2& b) {
  if (b.x == 0.0 && b.y == 0.0) return {a.x + 0.0, a.y + 0.0, wrap_angle(a.theta + b.theta)};
  const double c = std::cos(a.theta), s = std::sin(a.theta);
  return {a.x + c * b.x - s * b.y, a.y + s * b.x + c * b.y, wrap_angle(a.theta + b.theta)};
}

inline Pose2 inverse_exact(const Pose2& p) {
  if (p.x == 0.0 && p.y == 0.0) return {0.0, 0.0, wrap_angle(-p.theta)};
  const double c = std::cos(p.theta), s = std::sin(p.theta);
  return {-c * p.x - s * p.y, s * p.x - c * p.y, wrap_angle(-p.theta)};
}

}  // namespace exact
}  // namespace beaconloc
