// Inline sine/cosine and arctangent for the solvers' hot loops (private header of the core).
// Both are accurate to a few units in the last place over their fast range and fall back to libm
// outside it; being inline, the compiler overlaps them with the surrounding arithmetic, which the
// libm calls prevent.
//   sincos_fast(x): Cody-Waite reduction x = k pi/2 + r, |r| <= pi/4 (pi/2 split into a 33-bit head
//     and its tail, so k * head is exact for |k| < 2^20), Taylor series of sin to r^15 and cos to
//     r^16 (truncation < 5e-17 at |r| = pi/4), quadrant from k mod 4. Fast range |x| < 1e5.
//   atan2_fast(y, x): octant reduction to t = min/max in [0, 1], then atan(t) = atan(c) +
//     atan((t - c) / (1 + t c)) with c = j/8 the nearest table point (|u| <= 1/16), Taylor series
//     of atan(u) to u^13 (truncation < 1e-19). Polynomials are evaluated by Estrin's scheme.
#pragma once
#include <cmath>
#include <cstdint>
#include <cstring>

#include "beaconloc/types.hpp"

namespace beaconloc {
namespace fastmath {

inline void sincos_fast(double x, double* s, double* c) {
  if (!(std::fabs(x) < 1e5)) {
    *s = std::sin(x);
    *c = std::cos(x);
    return;
  }
  constexpr double kTwoOverPi = 0.63661977236758134308;
  constexpr double kPio2Hi = 1.57079632673412561417e+00;  // first 33 bits of pi/2
  constexpr double kPio2Lo = 6.07710050650619224932e-11;  // pi/2 - kPio2Hi
  // k = x * 2/pi rounded to the nearest integer by the 1.5 * 2^52 shifter (exact for |k| < 2^51; no
  // libm call, which std::floor is without SSE4.1): at a tie either neighbour gives |r| <= pi/4.
  constexpr double kShifter = 6755399441055744.0;  // 1.5 * 2^52
  const double k = (x * kTwoOverPi + kShifter) - kShifter;
  const double r = (x - k * kPio2Hi) - k * kPio2Lo;
  // polynomials in r2 by Estrin's scheme (short dependency chains)
  const double r2 = r * r, r4 = r2 * r2, r8 = r4 * r4;
  const double ps = ((-1.0 / 6 + r2 * (1.0 / 120)) + r4 * (-1.0 / 5040 + r2 * (1.0 / 362880))) +
                    r8 * ((-1.0 / 39916800 + r2 * (1.0 / 6227020800.0)) + r4 * (-1.0 / 1307674368000.0));
  const double pc = ((-0.5 + r2 * (1.0 / 24)) + r4 * (-1.0 / 720 + r2 * (1.0 / 40320))) +
                    r8 * ((-1.0 / 3628800 + r2 * (1.0 / 479001600.0)) +
                          r4 * (-1.0 / 87178291200.0 + r2 * (1.0 / 20922789888000.0)));
  const double sp = r + r * r2 * ps;
  const double cp = 1.0 + r2 * pc;
  // quadrant q = k mod 4 selects (s, c) = (sp, cp), (cp, -sp), (-sp, -cp), (-cp, sp), without branches
  static constexpr double kSignS[4] = {1.0, 1.0, -1.0, -1.0}, kSignC[4] = {1.0, -1.0, -1.0, 1.0};
  const int q = static_cast<int>(static_cast<long>(k) & 3), odd = q & 1;
  const double v[2] = {sp, cp};
  *s = kSignS[q] * v[odd];
  *c = kSignC[q] * v[odd ^ 1];
}

inline double atan_unit(double t) {  // t in [0, 1]
  static constexpr double kAtanTable[9] = {0.0,
                                           0.12435499454676144,
                                           0.24497866312686414,
                                           0.35877067027057225,
                                           0.4636476090008061,
                                           0.5585993153435624,
                                           0.6435011087932844,
                                           0.7188299996216245,
                                           0.7853981633974483};
  const int j = static_cast<int>(t * 8.0 + 0.5);
  const double cj = j * 0.125;
  const double u = (t - cj) / (1.0 + t * cj), u2 = u * u, u4 = u2 * u2;
  // |u| <= 1/16: the series to u^13 leaves < 1e-19 (Estrin's scheme)
  const double p = ((-1.0 / 3 + u2 * (1.0 / 5)) + u4 * (-1.0 / 7 + u2 * (1.0 / 9))) + u4 * u4 * (-1.0 / 11 + u2 * (1.0 / 13));
  return kAtanTable[j] + (u + u * u2 * p);
}

inline double atan2_fast(double y, double x) {
  constexpr double kPi = 3.14159265358979323846, kPio2 = 1.57079632679489661923;
  const double ax = std::fabs(x), ay = std::fabs(y);
  if (!(ax < 1e300 && ay < 1e300) || (ax == 0.0 && ay == 0.0)) return std::atan2(y, x);
  double a = ay <= ax ? atan_unit(ay / ax) : kPio2 - atan_unit(ax / ay);
  if (x < 0) a = kPi - a;
  return y < 0 || (y == 0.0 && std::signbit(y)) ? -a : a;
}


/// exp(x): x = k ln 2 + d (Cody-Waite: ln 2 in a 32-bit head and its tail), |d| <= ln(2) / 2, exp(d) by
/// its Taylor series to d^13 (Estrin's scheme; truncation below 4e-18 relative there) times 2^k from its
/// exponent bits; within 5e-16 relative of libm's exp. libm outside |x| < 700 and for NaN.
inline double exp_fast(double x) {
  if (!(std::fabs(x) < 700.0)) return std::exp(x);
  constexpr double kInvLn2 = 1.4426950408889634074, kLn2Hi = 6.93147180369123816490e-01,
                   kLn2Lo = 1.90821492927058770002e-10, kShifter = 6755399441055744.0;  // 1.5 * 2^52
  const double k = (x * kInvLn2 + kShifter) - kShifter;  // nearest integer
  const double d = (x - k * kLn2Hi) - k * kLn2Lo;
  const double d2 = d * d, d4 = d2 * d2, d8 = d4 * d4;
  const double p01 = 1.0 + d, p23 = 0.5 + d * (1.0 / 6), p45 = 1.0 / 24 + d * (1.0 / 120),
               p67 = 1.0 / 720 + d * (1.0 / 5040), p89 = 1.0 / 40320 + d * (1.0 / 362880),
               pab = 1.0 / 3628800 + d * (1.0 / 39916800), pcd = 1.0 / 479001600 + d * (1.0 / 6227020800.0);
  const double e = (p01 + d2 * p23) + d4 * (p45 + d2 * p67) + d8 * ((p89 + d2 * pab) + d4 * pcd);
  const std::uint64_t bits = static_cast<std::uint64_t>(static_cast<std::int64_t>(k) + 1023) << 52;
  double scale;
  std::memcpy(&scale, &bits, sizeof scale);
  return e * scale;
}

/// sigma(r) of a range noise model (RangeNoise::sigma) with exp_fast in place of libm's exp.
inline double range_sigma_fast(const RangeNoise& n, double r) {
  double s = n.constant + n.proportional * r;
  if (n.exp_scale != 0.0) s += n.exp_scale * exp_fast(n.exp_rate * r);
  return s;
}

/// wrap_angle without fmod for the common case |a| < 3 pi.
inline double wrap_fast(double a) {
  if (a > kPi) a -= 2.0 * kPi;
  else if (a <= -kPi) a += 2.0 * kPi;
  if (a > kPi || a <= -kPi) a = wrap_angle(a);
  return a;
}

}  // namespace fastmath
}  // namespace beaconloc
