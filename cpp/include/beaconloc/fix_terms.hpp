// The single-scan fix's a posteriori terms, computed once per fix after the pipeline (ScanPipeline) has
// solved it: the variance factor k of its covariance and the scan-skew model (sensitivity G of the pose
// to the body velocity, the deskew by a velocity estimate, the skew covariance G S_u G^T). The model and
// every symbol are defined in the docstring of beaconloc.pipeline.localizer ("Covariance and its a
// posteriori variance factor", "Scan skew"); its Python functions (fix_residuals, variance_factor,
// skew_sensitivity, detection_times) are the reference these equal (tests/test_fix_terms.py).
#pragma once
#include <vector>

#include "beaconloc/detect.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

/// Residual chi-squares of a fix at the ray and the beacon level and their degrees of freedom.
/// dof_beacons = 2 n - 3 for n used detections (-3 with none); chi2_beacons NaN and dof_beacons 0 when a
/// used detection's 2x2 covariance is not positive definite.
struct FixResiduals {
  double chi2_rays = 0.0, dof_rays = 0.0, chi2_beacons = 0.0;
  int dof_beacons = 0;
};

/// fix_residuals of the fix `pose` (T_map_base) from its n detections, their beacon indices into
/// `beacons` (-1: unused) and the LiDAR mounting T_base_laser.
FixResiduals fix_residuals(const Pose2& pose, const Detection* detections, const int* beacon_of_detection, int n,
                           const std::vector<Beacon>& beacons, const Pose2& T_base_laser);

/// Wilson-Hilferty chi-square quantile of `dof` degrees of freedom at the probability whose standard
/// normal quantile is z: dof (1 - h + z sqrt(h))^3, h = 2 / (9 dof) (0 when the bracket is <= 0).
double chi2_quantile_wh(double z, double dof);

/// The variance factor k >= 1 of the residuals r: each level's global test at the chi-square quantile
/// of normal quantile z_alpha (e.g. 1.645 for alpha = 0.05), the beacon level shrunk towards the ray
/// level's factor by a prior of prior_dof degrees of freedom.
double variance_factor(const FixResiduals& r, double z_alpha, double prior_dof);

/// Time (s after the stamp) of a detection: its middle ray's, a run across the seam unwrapped.
double detection_time(const Detection& d, double time_increment, int n_rays);

/// The skew model of a fix: G (3 x 2, row-major: d pose / d (v, omega)) and dpose = A (z(u) - z), the pose
/// correction of deskewing the used detections by the velocity u (zeros when `velocity` is null or u = 0).
struct SkewTerms {
  double G[6] = {0, 0, 0, 0, 0, 0};
  double dpose[3] = {0, 0, 0};
};

/// skew_sensitivity: times[i] the time of detection i after the stamp; velocity null or (v, omega).
/// False when the used detections do not determine the pose (fewer than two, a covariance not positive
/// definite, a singular normal matrix, a non-finite G).
bool skew_sensitivity(const Pose2& pose, const Detection* detections, const int* beacon_of_detection, int n,
                      const std::vector<Beacon>& beacons, const Pose2& T_base_laser, const double* times,
                      const double* velocity, SkewTerms* out);

/// What the fix's terms need beyond the fix itself.
struct FixTermsOptions {
  bool scale_covariance = true;  ///< multiply the covariance by the variance factor
  double z_alpha = 1.6448536269514722;  ///< normal quantile of 1 - alpha of the global tests
  double prior_dof = 3.0;        ///< nu0 of the beacon-level factor
  double time_increment = 0.0;   ///< s between rays; <= 0: the scan has no skew
  int n_rays = 0;
  bool has_velocity = false;     ///< a velocity estimate u is given (else u = 0 and S_u the speed bound's)
  double velocity[2] = {0, 0};   ///< u = (v, omega) (m/s, rad/s)
  double S_u[4] = {0, 0, 0, 0};  ///< its covariance, row-major 2 x 2
  /// With no velocity estimate (u unknown, S_u != 0): the joint fit of the pose and u
  /// (visibility.hpp, fit_with_motion, u0 = 0) replaces the still fit when its cost is lower than the
  /// still fit's on the same detections (u held at 0) by more than this times k' (FixTerms::skew_cov's
  /// variance factor of the joint fit): a likelihood-ratio test of u's 2 unknowns, chi-square of 2 dof,
  /// at the variance the joint fit's residuals estimate. 41.4 = -2 ln 1e-9, its quantile at a tail of
  /// 1e-9 (as R5's bound, docs/decisions.md): loose on purpose, the detections' covariances are
  /// optimistic (still scans reach 21.5 in eval_teleport, 38.8 in beaconloc thesis; their 99th
  /// percentile in eval_teleport 16.6 against chi-square's 9.2). Negative: never.
  double motion_fit_lr = 41.44653167389282;
  /// The reported joint fit's prior variances of the body acceleration during the sweep
  /// (ScanMotion::var_a; 0: constant velocity). The test above is of the constant-velocity fit; once it
  /// passes, the fit is done again with the acceleration unknown too, whose share enters C_j.
  double var_a[2] = {0, 0};
};

/// The terms of one fix and the reported pose / covariance: pose + dpose (theta wrapped to [-pi, pi]),
/// k C0 + G S_u G^T; or, with an unknown velocity and a moving scan, the joint fit's (motion_fit).
struct FixTerms {
  bool has_residuals = false;  ///< computed (scale_covariance)
  FixResiduals residuals{};
  double variance_factor = 1.0;
  bool has_skew = false;       ///< the skew model applies (time_increment > 0, u given or S_u != 0, determined)
  SkewTerms skew{};
  double skew_cov[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
  /// The joint fit replaced the still fit (FixTermsOptions::motion_fit_lr). On the same detections, the
  /// still fit (u = 0) gives X_s with covariance C_s, the joint fit X_j with the marginal covariance C_j
  /// of X (u, a unknown): skew.dpose = X_j - X_s (the motion's shift), skew_cov = k' (C_j - C_s) (what the
  /// unknown motion adds: the Schur complement of u, a; k' the variance factor with the joint cost at the
  /// beacon level), pose = the fix + dpose, cov = k C0 + skew_cov (replacing G S_u G^T).
  bool motion_fit = false;
  double motion_velocity[2] = {0, 0};  ///< its u = (v, omega)
  double motion_lr = 0.0;              ///< (still cost - joint cost) / k' on the detections (when tried)
  Pose2 pose{};
  Cov3 cov{};
};

/// All the terms of a fix (pose, covariance C0 from the solver) as beaconloc.pipeline.localizer's
/// Localizer.localize applies them.
FixTerms fix_terms(const Pose2& pose, const Cov3& cov, const Detection* detections, const int* beacon_of_detection,
                   int n, const std::vector<Beacon>& beacons, const Pose2& T_base_laser, const FixTermsOptions& options);

}  // namespace beaconloc
