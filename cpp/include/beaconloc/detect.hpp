// Scan normalisation and beacon detection: runs of neighbouring returns, known-radius circle fit,
// clutter rejection (reference/algorithms.md section 1).
//
// Symbols (laser frame, metres, radians, counter-clockwise):
//   z_k        measured range of ray k (NaN = no return, after normalize_ranges)
//   theta_k    angle of ray k; u_k = (cos theta_k, sin theta_k) its direction
//   p_k        = z_k u_k, the return point
//   R          the beacon radius (DetectorConfig::radius); c = (x, y) the beacon centre
//   rho_k(c)   = u_k.c - sqrt((u_k.c)^2 - |c|^2 + R^2): range at which ray k enters the circle
//   sigma_k    = max(noise.sigma(z_k), min_sigma): range noise std of ray k
//   chi2(c)    = sum_k (z_k - rho_k(c))^2 / sigma_k^2, minimised by Gauss-Newton (maximum likelihood)
//   Sigma_c    = (J^T W J)^-1 at the solution, J_k = d rho_k / d c, W = diag(1 / sigma_k^2)
//   r, phi     = |c|, atan2(c_y, c_x): the detection's range and bearing, covariance
//                G Sigma_c G^T with G = d(r, phi)/dc
//   W(r)       = 2 asin(R / r): the angular width the cylinder subtends at range r
//
// A ray of the run that misses the current circle (the discriminant (u_k.c)^2 - |c|^2 + R^2 < 0) is
// scored against its closest approach to the centre, rho_k = u_k.c, Jacobian u_k: the model is
// continuous at the tangent, so such rays pull the circle back instead of being dropped; a
// discriminant near 0 (grazing ray) has its 1/sqrt term capped at sqrt(disc) >= 0.05 R.
// Sigma_c adds to each ray's variance the second-order error of the linearisation,
// 0.5 (R^2 sigma_h^2 / sqrt(disc)^3)^2 (sigma_h: the centre's std across the beam), since a
// near-grazing ray's range is a strongly curved function of the centre. Monte-Carlo (5 mm noise,
// 1-deg rays): Sigma_c matches the spread along the beam within ~10 %; across it within ~20 % up to
// 1 m, and it underestimates by up to ~30 % at 1.5 m and ~50 % at 2 m (2-3 points), depending on
// where the rays fall on the beacon.
// Bias. The least-squares centre of a curved model is biased at second order in the noise (Box 1971):
// E[c_hat - c] ~ b = -1/2 Sigma J^T W d, d_k = tr(Hess rho_k Sigma) = kappa_k sigma_h^2, with Sigma the
// plain (J^T W J)^-1, sigma_h^2 the centre's variance across the beam and kappa_k = R^2 / s_k^3 the
// curvature of rho_k in the centre's offset across ray k (s_k floored as in the Jacobian; a ray that
// misses is linear, d_k = 0). rho_k is convex there, so the centre comes out short in range: about
// sigma^2 / 2R for a far beacon with two rays near its axis, less with many rays, and by where the rays
// fall (bench/mc_detect_bias.py, R = 4 cm, sigma = 1 cm, 0.25 deg rays: -0.16 mm at 1 m, -1.0 mm at
// 4 m, -2.4 mm at 8 m; at 4 m -1.6 mm with 4 rays, -0.6 mm with 5). With bias_correction the reported
// centre moves by the range part of -b (b at c_hat) times 1 / (1 + q^2), q = (sigma_h^2 + sigma^2) / R^2
// (the expansion fails as sigma_h or the ray's sigma nears R) and by (noise.sigma / sigma_k)^2 (a
// noise-free model's rays, weighed at min_sigma, have no bias), at most the range's sigma: the bearing's bias
// averages to nil over where the rays fall, and its estimate at c_hat would only add lateral noise.
// Off by default: it helps what averages many sightings of a beacon (the survey turns it on) but costs
// single-scan fixes 2-5 % RMSE and the EKF tracker on fast drives consistency (docs/results.md).
// The fit starts from c0 = t v (v the mean ray direction, t the far root of
// mean_k |p_k - t v|^2 = R^2) with Gauss-Newton steps; once the Gauss-Newton step predicts a chi2
// decrease below 1 (within about a sigma of the optimum) it takes Newton steps on the exact Hessian
// H - sum_k w_k e_k R^2 / s_k^3 v_k v_k^T (v_k across ray k) while that is positive definite
// (quadratic convergence), backtracks by halving when chi2 grows, and stops once the step's predicted
// chi2 decrease is below 1e-4 (a step under 1e-2 of the centre's sigma; the step is taken). Near the
// optimum a run whose chi2 minus four times the predicted decrease still exceeds 1.5 times the
// residual gate is rejected without converging (clutter of another shape). A fit whose centre's
// standard deviation sqrt(tr Sigma_c) exceeds 100 sigma(zmin) is degenerate and rejected: its rays do not
// fix the centre (two rays of one direction at the seam of a fan that overlaps itself, such as
// SimTwo's 360 rays over 360/359 deg; two rays that both graze the circle), and such a detection would
// match any beacon.
#pragma once
#include <vector>

#include "beaconloc/types.hpp"

namespace beaconloc {

/// Hokuyo URG/UTM error codes (65533..65535 mm): never a range.
constexpr double kHokuyoErrorMin = 65.5325;

/// out[i] = in[i] when it is a return, NaN otherwise: NaN, +-inf, <= 0, < range_min, > range_max
/// (ignored when range_max is not finite or <= 0) and >= kHokuyoErrorMin are not returns.
/// in and out may be the same array.
void normalize_ranges(const double* in, int n, double range_min, double range_max, double* out);

/// Tuning of detect_beacons. The defaults suit the SimTwo preset (360 rays of 1.003 deg, R = 0.05 m
/// at 0.2-2 m: 2-30 points per beacon), a YDLIDAR X4 (720 rays) and a Hokuyo (0.25 deg,
/// R = 0.048 m: min_points 3-5, max_gap 2, and min_intensity for retro-reflective tape; Python's
/// DetectorConfig.for_lidar picks these per sensor).
struct DetectorConfig {
  double radius = 0.05;        ///< R (m): beacon radius; 0 = point or flat reflector
  RangeNoise noise{0.005, 0.0, 0.0, 0.0};  ///< sigma(z) of one range (m)
  double min_sigma = 0.001;    ///< floor of sigma_k (m), so a noise-free model still weighs rays
  double max_jump = 0.05;      ///< neighbouring returns stay in one run when |z_j - z_i| <= max_jump
  double jump_sigmas = 3.0;    ///<   + jump_sigmas * sqrt(sigma_i^2 + sigma_j^2)
  int max_gap = 1;             ///< up to max_gap missing rays inside a run; more end it
  int min_points = 2;          ///< fewer returns in a run: rejected (stray points)
  double max_residual = 3.0;   ///< residual gate in sigmas: rejected when chi2 exceeds the chi-square
                               ///< quantile of dof = max(n - 2, 1) at normal quantile max_residual
                               ///< (3 -> 0.13 % of true beacons rejected); +inf: no residual test
  double width_tolerance = 0.5;  ///< run span must lie in [(1-tol) W(r) - 2 d, (1+tol) W(r) + d],
                                 ///< d = mean ray spacing (a too-narrow run is accepted when occluded)
  double reflector_width = 0.10;  ///< radius 0 only: the widest flat reflector accepted (m)
  double min_intensity = 0.0;  ///< > 0: the run's mean intensity must reach it (needs intensities)
  double min_ray_intensity = 0.0;  ///< > 0: rays dimmer than this are not returns (segmentation by
                                   ///< intensity: a taped beacon in front of a wall at its range)
  int max_iterations = 10;     ///< Gauss-Newton iterations per run
  bool bias_correction = false;  ///< radius > 0: remove the fit's second-order range bias from the
                                 ///< centre (see "Bias" above; false: the plain least-squares centre)
};

/// One detected beacon.
struct Detection {
  Observation obs;   ///< laser frame: range/bearing of the CENTRE, their 2x2 covariance, time_offset
                     ///< (the time of the run's ray nearest the fitted bearing)
  double x = 0.0, y = 0.0;    ///< centre in the laser frame (m)
  double var_x = 0.0, cov_xy = 0.0, var_y = 0.0;  ///< Sigma_c (m^2)
  double rms_residual = 0.0;  ///< sqrt(chi2 / max(n_points - 2, 1)); 0 for radius 0
  double width = 0.0;         ///< angular span of the run, first to last ray (rad, >= 0)
  int n_points = 0;           ///< returns in the run
  int first_ray = 0, last_ray = 0;  ///< ray indices; first_ray > last_ray when the run wraps the seam
  double mean_intensity = 0.0;  ///< mean over the run's returns (0 without intensities)
  double quality = 0.0;  ///< in (0, 1]: min(1, width / W(r)) / (1 + max(0, rms_residual - 1)^2)
  bool occluded = false;  ///< a closer return (or the fan's edge) borders the run
};

/// Beacons in one scan. ranges: n normalised ranges (NaN = none; non-finite or <= 0 also count as
/// none); angles: n ray angles, finite and strictly monotonic (not necessarily uniform);
/// intensities, times: n values or nullptr. full_circle: the last ray neighbours the first, so a
/// run crossing the seam is joined with the run at the start.
/// Throws std::invalid_argument on non-monotonic / non-finite angles, on min_intensity > 0 without
/// intensities, and on a config with a negative or non-finite radius, sigma or tolerance.
std::vector<Detection> detect_beacons(const double* ranges, const double* angles,
                                      const double* intensities, const double* times, int n,
                                      bool full_circle, const DetectorConfig& config);

/// Many scans of one fan: ranges, intensities (nullable) n_scans x n row-major, raw (normalised here
/// with range_min / range_max); angles n; times n (shared, times_per_scan = false) or n_scans x n
/// (nullable). Appends every detection to `out` and its scan's index to `scan_index`.
void detect_batch(const double* ranges, int n_scans, int n, const double* angles,
                  const double* intensities, const double* times, bool times_per_scan,
                  bool full_circle, double range_min, double range_max,
                  const DetectorConfig& config, std::vector<Detection>& out,
                  std::vector<int>& scan_index);

}  // namespace beaconloc
