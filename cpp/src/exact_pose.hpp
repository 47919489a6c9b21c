// Private header of the core: bit-identical, cheaper forms of wrap_angle and of the Pose2 products
// (types.hpp) for the identification / visibility / refinement hot paths.
//   wrap_exact(a)       == wrap_angle(a) bit for bit: fmod(t, 2 pi) is exact and returns t itself for
//                          t = a + pi in [0, 2 pi), so the libm call is made only outside that range.
//   compose_exact(a, b) == a * b (same expression, wrap_exact); with b.x = b.y = 0 (a mounting without
//                          offset, the usual case) the terms c b.x - s b.y are +-0 and cos / sin are not
//                          needed: the result equals a * b in value (a -0.0 coordinate may come out +0.0).
//   inverse_exact(p)    == p.inverse() likewise (p.x = p.y = 0: no cos / sin).
#pragma once
#include <cmath>

#include "beaconloc/types.hpp"

namespace beaconloc {
namespace exact {

inline double wrap_exact(double a) {
  double t = a + kPi;
  if (!(t >= 0.0 && t < 2.0 * kPi)) t = std::fmod(t, 2.0 * kPi);
  if (t <= 0.0) t += 2.0 * kPi;
  return t - kPi;
}

inline Pose2 compose_exact(const Pose2& a, const Pose2& b) {
  if (b.x == 0.0 && b.y == 0.0) return {a.x + 0.0, a.y + 0.0, wrap_exact(a.theta + b.theta)};
  const double c = std::cos(a.theta), s = std::sin(a.theta);
  return {a.x + c * b.x - s * b.y, a.y + s * b.x + c * b.y, wrap_exact(a.theta + b.theta)};
}

inline Pose2 inverse_exact(const Pose2& p) {
  if (p.x == 0.0 && p.y == 0.0) return {0.0, 0.0, wrap_exact(-p.theta)};
  const double c = std::cos(p.theta), s = std::sin(p.theta);
  return {-c * p.x - s * p.y, s * p.x - c * p.y, wrap_exact(-p.theta)};
}

}  // namespace exact
}  // namespace beaconloc
