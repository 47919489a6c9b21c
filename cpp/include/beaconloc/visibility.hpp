// Negative information from the scan itself: which beacons a pose hypothesis says the LiDAR should
// have seen, and whether the scan shows free space where they should be.
//
// For hypothesis T_map_base and beacon j (centre c_j, radius R_j) not matched to a detection, the
// beacon's centre in the laser frame has range r and bearing phi; it is "in clear view" when
// range_min + R < r - R and r + R < range_max and phi lies inside the fan. The rays within its
// angular half-width asin(R / r) (the central ones, shrunk by half a ray) then tell:
//   occluded  some ray returns closer than r - R - tol: something (clutter, a person) hides it;
//   present   some ray returns within tol of the beacon's surface: it is there but was not detected
//             (with an intensity gate, only a ray at least as bright as the gate counts: a dull
//             return where a retro-reflective beacon should be is not the beacon);
//   missed    every ray shows no return or a return beyond r + R + tol: the scan sees through the
//             place where the beacon should stand - evidence against the hypothesis.
// tol = max(3 sigma(r), 2 cm).
#pragma once
#include <vector>

#include "beaconloc/identify.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

/// The motion of the sensor during the sweep, as the decision allows for it (docs/decisions.md,
/// "Skew"). A rotating LiDAR sees observation i at times[i] s after the stamp, from the base moved by
/// the constant-velocity arc of the body velocity u = (v, omega) (constant_velocity_pose); u is
/// unknown with the prior u ~ N(u0, S_u) (S_u = 0: u = u0 exactly). A hypothesis is then judged by the
/// joint fit of its pose X and u (fit_with_motion): its cost
///     c' = min over X, u of  sum_i e_i(X, u)^T C_i^-1 e_i(X, u) + (u - u0)^T S_u^-1 (u - u0),
/// e_i the (range, bearing) residual of observation i predicted from X o arc(u, times[i]) o
/// T_base_laser, has 2 m - 3 degrees of freedom like the static cost (two more unknowns, two more
/// pseudo-measurements), and its seen-through beacons are predicted from the moving sensor.
struct ScanMotion {
  const Observation* obs = nullptr;  ///< the observations beacon_of_obs indexes
  const double* times = nullptr;     ///< their times after the stamp (s)
  int n_obs = 0;
  double time_increment = 0.0;       ///< s between rays (ray k is seen at k time_increment)
  double u0[2] = {0.0, 0.0};         ///< prior mean of (v, omega)
  double S_u[4] = {0.0, 0.0, 0.0, 0.0};  ///< its covariance (row-major 2 x 2)
  /// Prior variances of a constant body acceleration a = (dv/dt, domega/dt) during the sweep, mean 0
  /// (m^2/s^4, rad^2/s^4). 0 (the decision's): none, the arc of u. Both positive (and u free):
  /// fit_with_motion fits a too, the base at time t moved by the arc of u + a t / 2 (exact for the
  /// heading: omega t + domega/dt t^2 / 2), and its cost gets a's two prior pseudo-measurements.
  double var_a[2] = {0.0, 0.0};
  /// False when the sweep cannot move (no time_increment, or u0 = 0 and S_u = 0).
  bool moving() const {
    return time_increment > 0.0 &&
           (u0[0] != 0.0 || u0[1] != 0.0 || S_u[0] != 0.0 || S_u[1] != 0.0 || S_u[2] != 0.0 || S_u[3] != 0.0);
  }
  /// False when there is nothing to allow for (not moving, or no observations' times).
  bool active() const { return obs != nullptr && times != nullptr && moving(); }
};

/// The joint fit of ScanMotion for the matched observations of `assignment` (beacon per observation,
/// -1 unmatched), by Gauss-Newton from `start` and u0 (u held at u0 when S_u is not positive definite).
/// False when it cannot be done (fewer than two matches, a covariance not positive definite, a
/// non-finite step); else pose, velocity and cost receive X, u and c'. cov_pose (optional, 3 x 3
/// row-major) receives the marginal covariance of X at the solution, the (x, y, theta) block of
/// (J^T J)^-1 of the whitened residuals (u unknown within its prior; X alone when u is held); when that
/// normal matrix is singular the fit still succeeds and cov_pose gets NaN.
bool fit_with_motion(const Pose2& start, const std::vector<int>& assignment, const Beacon* beacons, int n_beacons,
                     const Pose2& T_base_laser, const ScanMotion& motion, Pose2* pose, double velocity[2],
                     double* cost, double* cov_pose = nullptr);

/// The still-scan observations the identification's pair-distance test can use for a moving scan:
/// observation i (motion.obs[i], seen at motion.times[i]) with C_i + 2 J_i M J_i^T, where J_i (2 x 2) is
/// the first-order change of its (range, bearing) per unit body velocity (v, omega) at the time
/// t_i - tau after the sweep's middle tau (the midpoint of the earliest and the latest times), and
/// M = S_u + u0 u0^T the velocity's second moment. A pair's distance changes with the difference of
/// its members' skews, (J_i - J_j) u, whose covariance is at most 2 (J_i M J_i^T + J_j M J_j^T); a
/// skew common to all (the pose at tau instead of the stamp) moves no distance. out gets n_obs entries.
void skew_widened_observations(const ScanMotion& motion, const Pose2& T_base_laser, std::vector<Observation>& out);

/// Beacons a hypothesis predicts in clear view that the scan shows free space through (see above).
/// With a velocity (v, omega) and time_increment > 0, each beacon is predicted from the sensor where it
/// was when its rays were taken (the base moved by the arc of that velocity since the stamp).
/// ranges: normalised (NaN = no return); beacon_of_obs marks the matched beacons; n_hidden (optional)
/// receives the number of beacons in clear view that are occluded or present but not detected.
int count_seen_through(const Pose2& T_map_base, const LidarGeometry& lidar, const double* ranges,
                       const Beacon* beacons, int n_beacons, const std::vector<int>& beacon_of_obs,
                       const RangeNoise& noise, int* n_hidden = nullptr, const double* intensities = nullptr,
                       double min_intensity = 0.0, const double* velocity = nullptr, double time_increment = 0.0);

/// Re-score hypotheses with count_seen_through (score = n_matched - miss_penalty * missed), drop
/// two-match hypotheses whose cost exceeds max(chi-square quantile of dof = 2 n_matched - 3 at a tail of 1e-9, 16 dof)
/// (loose on purpose: detection covariances of far beacons with few points are optimistic), and return
/// every hypothesis with the best score and a cost within cost_margin of the best, best first - or,
/// when the best one's cost exceeds the chi-square quantile of 2 n_matched - 3 dof at 1e-3 (it does not
/// fit its own measurements: a skewed or distorted scan), every hypothesis with the best score.
/// A beacon narrower than the ray spacing that falls between two rays is not in clear view.
/// A hypothesis resting on two matches is marked weak when a beacon it predicts in view is hidden or
/// a detection is left unexplained (a clutter object at the right distance would fit as well).
std::vector<Hypothesis> select_with_scan(std::vector<Hypothesis> hyps, const LidarGeometry& lidar,
                                         const double* ranges, const Beacon* beacons, int n_beacons,
                                         const RangeNoise& noise, double miss_penalty, double cost_margin,
                                         const double* intensities = nullptr, double min_intensity = 0.0);

}  // namespace beaconloc
