// Pose solvers, Cramer-Rao bound and range-only geometry (algorithms.md sections 2 and 3).
//
// Symbols
//   T_map_base = (x, y, theta)      robot base pose in the map: the unknown X of every solver
//   T_base_laser = (lx, ly, ltheta)  the sensor's mounting on the base (known)
//   T_map_laser = T_map_base * T_base_laser = (t, theta_L), t the sensor origin in the map
//   b_i                             centre of the beacon of observation i (map frame)
//   d_i = b_i - t, r_i = |d_i|, psi_i = atan2(d_i)
//   measurement model              h_i(X) = (r_i, phi_i),  phi_i = wrap(psi_i - theta_L)
//   z_i = (range_i, bearing_i)      Observation i (laser frame); either component may be NaN (not measured)
//   Sigma_i                         its 2x2 covariance [[var_range, cov_range_bearing], [., var_bearing]]
//                                   (the 1x1 block of the measured component when only one is measured)
//   e_i = z_i - h_i(X)              residual, the bearing part wrapped to (-pi, pi]
//   cost(X) = sum_i e_i^T Sigma_i^-1 e_i   chi-square with m - 3 dof (m = measured scalars)
//   J_i = dh_i/dX (chain rule through the mounting; e = dt/dtheta = R'(theta) (lx, ly)):
//     dr_i   = [-d_x/r, -d_y/r, -(d . e)/r]
//     dphi_i = [ d_y/r^2, -d_x/r^2, (d x e)/r^2 - 1]      (d x e = d_y e_x - d_x e_y)
//   covariance of the estimate: (sum_i J_i^T Sigma_i^-1 J_i)^-1 at the solution.
// Every function validates its input: non-finite numbers, non-positive variances, a non positive-
// definite 2x2 covariance, too few or degenerate observations, or no convergence give ok = false and
// never a garbage pose.
#pragma once
#include "beaconloc/types.hpp"

namespace beaconloc {

struct SolveOptions {
  int max_iterations = 30;         ///< Gauss-Newton / Levenberg-Marquardt iterations
  double tolerance = 1e-9;         ///< converged when |dx|, |dy| (m) and |dtheta| (rad) are all below this,
  double step_chi2 = 1e-4;         ///< ... or when the step's squared Mahalanobis length d^T (J^T W J) d is below this
                                   ///< (the step, which is taken, is 1e-2 of a standard deviation; Gauss-Newton's
                                   ///< quadratic convergence on these small-residual problems leaves about its square)
  double lambda_initial = 0.0;     ///< initial LM damping (0 = pure Gauss-Newton until a step increases the cost)
};

/// A 2-D position estimate (range-only problems): p and its 2x2 covariance (row-major).
struct PositionEstimate {
  Vec2 p{};
  double cov[4] = {0, 0, 0, 0};
  bool ok = false;
  int n_used = 0;
  int iterations = 0;
  double cost = 0.0;  ///< sum of squared whitened range residuals (chi-square, dof = n_used - 2)
};

/// Weighted Gauss-Newton / Levenberg-Marquardt on every range and bearing residual, estimating
/// T_map_base. `initial` may be null: the start is then the closed form (>= 2 range+bearing
/// observations), ToTal (>= 3 bearings) or trilateration + one bearing (>= 3 ranges, >= 1 bearing).
/// Observations with neither range nor bearing are skipped. At least one bearing is required: the
/// heading is not observable from ranges alone (ok = false; use solve_position for range-only data).
/// cost = chi-square at the solution, cov = (J^T W J)^-1 there, n_used = observations used.
PoseEstimate solve_pose(const Observation* obs, const Vec2* b, int n, const Pose2& T_base_laser,
                        const Pose2* initial, const SolveOptions& opts = {});

/// Closed form (2-D Kabsch, no scale) from the observations with both range and bearing (n_used >= 2):
/// q_i = r_i (cos phi_i, sin phi_i) in the laser frame, centred q'_i, b'_i:
/// theta_L = atan2(sum q'_i x b'_i, sum q'_i . b'_i), t = mean(b) - R(theta_L) mean(q),
/// T_map_base = T_map_laser * T_base_laser^-1. Unweighted; cov is left zero; cost is the sum of squared
/// position residuals |R q_i + t - b_i|^2 (m^2). Always a proper rotation (never a mirror). Input is
/// validated as in solve_pose (an invalid observation fails the call).
PoseEstimate closed_form_pose(const Observation* obs, const Vec2* b, int n, const Pose2& T_base_laser);

/// Linear trilateration of the sensor origin t (map frame) from n >= 3 ranges (bearings ignored):
/// 2 (b_i - b_1)^T t = |b_i|^2 - |b_1|^2 - (r_i^2 - r_1^2), i = 2..n, by least squares.
/// Collinear beacons (rank-deficient system) -> ok = false. cov is left zero (see solve_position).
PositionEstimate trilaterate(const Observation* obs, const Vec2* b, int n);

/// Range-only weighted Gauss-Newton for the sensor origin t (map frame), started from `initial` or
/// from trilaterate; cov = (J^T W J)^-1. With a known heading theta the base position is
/// t - R(theta) (lx, ly) (same covariance); without one it is t itself only when (lx, ly) = 0.
PositionEstimate solve_position(const Observation* obs, const Vec2* b, int n, const Vec2* initial,
                                const SolveOptions& opts = {});

/// ToTal three-object triangulation (Pierlot & Van Droogenbroeck 2014).
struct TotalResult {
  Pose2 T_map_base{};
  double inv_abs_d = 0.0;  ///< 1/|D|: large near the singular locus (the circle through the beacons)
  bool ok = false;         ///< false when D = 0, two bearings coincide mod pi, or input is non-finite
};
/// alpha_i: bearings (rad) of beacons b_i in the laser frame, i = 0..2.
TotalResult total_triangulate(const double alpha[3], const Vec2 b[3], const Pose2& T_base_laser);

/// Bearing-only least squares (ranges ignored), n >= 3 bearings; Gauss-Newton from `initial` or from
/// ToTal on the best-conditioned triple (smallest 1/|D|).
PoseEstimate triangulate_ls(const Observation* obs, const Vec2* b, int n, const Pose2& T_base_laser,
                            const Pose2* initial, const SolveOptions& opts = {});

/// Cramer-Rao bound of T_map_base: Fisher information F = sum_i a_i a_i^T / sigma_r,i^2 +
/// c_i c_i^T / sigma_phi,i^2 (a_i, c_i the Jacobian rows above, through the mounting); cov = F^-1.
/// sigma = +inf means the component is not measured; zero, negative or NaN sigma -> ok = false.
struct Bound {
  Cov3 cov{};
  bool ok = false;  ///< false: invalid input or F singular (pose not observable)
};
Bound crlb(const Pose2& T_map_base, const Vec2* b, int n, const Pose2& T_base_laser,
           const double* sigma_r, const double* sigma_phi);
/// Same with sigma_r,i = noise.sigma(r_i) at the true range and one sigma_phi for all beacons.
Bound crlb(const Pose2& T_map_base, const Vec2* b, int n, const Pose2& T_base_laser,
           const RangeNoise& noise, double sigma_phi);
/// sqrt(cov_xx + cov_yy): lower bound on the position RMSE.
double position_rmse_bound(const Cov3& cov);
/// sqrt(cov_thth): lower bound on the heading RMSE.
double heading_rmse_bound(const Cov3& cov);
/// Range-only GDOP at sensor position p: sqrt(tr((sum u_i u_i^T)^-1)), u_i the unit vector p -> b_i.
/// NaN when singular (collinear through p, fewer than 2 beacons, p on a beacon).
double gdop(const Vec2& p, const Vec2* b, int n);

}  // namespace beaconloc
