// One-stage refinement of a pose on every beacon ray (the maximum-likelihood estimate from the raw
// ranges once the association is known; algorithms.md section 3's reference estimator).
//
// Robot pose T_map_base = (x, y, theta), laser mounting T_base_laser = (m_x, m_y, m_yaw). Ray k of a
// detection associated with beacon j (centre c_j, radius R_j) has angle a_k in the laser frame and
// measured range z_k with std sigma_k = max(noise.sigma(z_k), min_sigma):
//   o = (x, y) + R(theta) (m_x, m_y)            laser origin
//   phi_k = theta + m_yaw + a_k,  u_k = (cos phi_k, sin phi_k)
//   d = c_j - o,  s = u_k . d,  w = sqrt(s^2 - |d|^2 + R_j^2)
//   rho_k = s - w                               predicted range (near intersection)
// Gauss-Newton with backtracking (a step that raises the cost is halved) on
// sum_k (z_k - rho_k)^2 / sigma_k^2; rays that miss the circle at the current pose
// (s^2 - |d|^2 + R^2 <= 0) are left out of that iteration (scoring them against their closest
// approach instead, as the detector does, came out 4 % worse in position RMSE on the pipeline
// benchmark's scans), as are radius-0 beacons.
// Covariance: H^-1 = (J^T W J)^-1 at the solution, plus the variance of each ray's second-order term
// (the linearisation fails on rays that graze their beacon). rho_k depends on the ray's impact
// parameter b_k = u_k x d (its distance from the centre) with curvature rho'' = R_j^2 / w^3, which
// grows without bound towards the tangent (w -> 0); with b_k uncertain by sigma_b^2 = g_k^T H^-1 g_k
// (g_k = d b_k / d pose), the term rho'' delta^2 / 2 of a Gaussian delta has variance
//   e_k = (R_j^2 / w^3)^2 sigma_b^4 / 2, taken twice for the higher orders (kGrazingFactor in refine.cpp),
// so that ray k's range is modelled with variance sigma_k^2 + e_k. The pose is the estimate on the
// weights W = 1 / sigma_k^2 (unchanged); its covariance is the sandwich
//   cov = H^-1 (J^T W (W^-1 + E) W J) H^-1 = H^-1 + H^-1 (sum_k e_k / sigma_k^4 J_k^T J_k) H^-1.
// (Without it, 1.9 % of single-scan fixes on simulated SimTwo scans with their exact noise fell
// outside their 99.9 % ellipse, 0.75 % with it; 4.5 % and 0.75 % at 10 mm noise; the estimate unchanged.)
#pragma once
#include "beaconloc/detect.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

struct RayRefineOptions {
  int max_iterations = 6;
  double tolerance = 1e-9;   ///< m / rad: stop when every step component is below this,
  double step_chi2 = 1e-4;   ///< ... or when the step's squared Mahalanobis length step^T H step is below
                             ///< this (the step is 1e-2 of a standard deviation)
  double max_shift_sigmas = 4.0;  ///< reject the refinement if it moves the pose further than this
                                  ///< (Mahalanobis, under the start's covariance)
};

/// Refine `start` (from the detections' centres) on the rays of the associated detections.
/// ranges: n normalised ranges (NaN = none), angles: n ray angles. Returns start unchanged (and
/// refined = false) when fewer than 3 rays remain, the normal matrix is singular, or the step is
/// implausibly large.
PoseEstimate refine_pose_on_rays(const double* ranges, const double* angles, int n, const Detection* dets,
                                 const int* beacon_of_det, int n_dets, const Beacon* beacons, int n_beacons,
                                 const Pose2& T_base_laser, const RangeNoise& noise, double min_sigma,
                                 const PoseEstimate& start, const RayRefineOptions& options, bool* refined);

}  // namespace beaconloc
