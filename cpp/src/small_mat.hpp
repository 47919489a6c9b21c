// Private 3x3 helpers of the ekf/associate stage (row-major double[9]).
#pragma once
#include <cmath>

namespace beaconloc {
namespace smallmat {

/// Inverse of a symmetric 3x3 matrix by its adjugate; returns false when |det| is not > tiny * scale.
inline bool inv3_sym(const double A[9], double Ai[9]) {
  const double c00 = A[4] * A[8] - A[5] * A[7];
  const double c01 = A[5] * A[6] - A[3] * A[8];
  const double c02 = A[3] * A[7] - A[4] * A[6];
  const double det = A[0] * c00 + A[1] * c01 + A[2] * c02;
  const double scale = std::fabs(A[0] * A[4] * A[8]) + 1e-300;
  if (!(std::fabs(det) > 1e-14 * scale) || !std::isfinite(det)) return false;
  const double id = 1.0 / det;
  Ai[0] = c00 * id;
  Ai[1] = (A[2] * A[7] - A[1] * A[8]) * id;
  Ai[2] = (A[1] * A[5] - A[2] * A[4]) * id;
  Ai[3] = c01 * id;
  Ai[4] = (A[0] * A[8] - A[2] * A[6]) * id;
  Ai[5] = (A[2] * A[3] - A[0] * A[5]) * id;
  Ai[6] = c02 * id;
  Ai[7] = (A[1] * A[6] - A[0] * A[7]) * id;
  Ai[8] = (A[0] * A[4] - A[1] * A[3]) * id;
  return true;
}

/// Solve A x = b for symmetric positive definite A (3x3) by Cholesky; false if A is not PD.
inline bool solve3_spd(const double A[9], const double b[3], double x[3]) {
  const double l00sq = A[0];
  if (!(l00sq > 0)) return false;
  const double l00 = std::sqrt(l00sq);
  const double l10 = A[3] / l00, l20 = A[6] / l00;
  const double l11sq = A[4] - l10 * l10;
  if (!(l11sq > 0)) return false;
  const double l11 = std::sqrt(l11sq);
  const double l21 = (A[7] - l20 * l10) / l11;
  const double l22sq = A[8] - l20 * l20 - l21 * l21;
  if (!(l22sq > 0)) return false;
  const double l22 = std::sqrt(l22sq);
  const double y0 = b[0] / l00;
  const double y1 = (b[1] - l10 * y0) / l11;
  const double y2 = (b[2] - l20 * y0 - l21 * y1) / l22;
  x[2] = y2 / l22;
  x[1] = (y1 - l21 * x[2]) / l11;
  x[0] = (y0 - l10 * x[1] - l20 * x[2]) / l00;
  return true;
}

}  // namespace smallmat
}  // namespace beaconloc
