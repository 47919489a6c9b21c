#pragma once
// The tracker's per-scan maths of its common path (beaconloc.pipeline.tracker.Tracker.step with one
// hypothesis and odometry), in a few calls instead of ~30 small numpy ones.
//
// Symbols (metres, radians; the tracker module's docstring defines them in full)
//   rel_i = (x_i, y_i, theta_i)    a detection's base pose at its own time relative to the base at the stamp
//   d_i = |(x_i, y_i)|             its distance; d_l, d_r = |d_i -/+ b theta_i / 2| (b: the wheel base)
//   slip_i = k_l d_l + k_r d_r     the wheel-slip variance over that motion (k_*: m^2/m)
//   var_th_i = slip_i / b^2 + (s theta_i)^2,  var_t_i = slip_i / 4 + (s d_i)^2  (s: the systematic share)
//   Q_delta = diag(qt, qt, qth)    the deskew error all detections of a scan share: qt = mean var_t_i,
//                                  qth = mean var_th_i
//   condition                      x, P the prior, y, P_y the posterior of y = x + delta (prior P + Q):
//                                  A = P (P + Q)^-1, x+ = x + A (y - x), P+ = P - A P + A P_y A^T
//                                  (symmetrised; headings wrapped to [-pi, pi))
#include <vector>

#include "beaconloc/detect.hpp"
#include "beaconloc/ekf.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

/// The odometry error model of the deskew (wheel slip + systematic share).
struct DeskewErrorModel {
  double wheel_base = 0.186;  ///< b (m)
  double k_left = 2.5e-5;     ///< m^2/m
  double k_right = 2.5e-5;    ///< m^2/m
  double systematic = 0.01;   ///< s
};

/// One scan's detections deskewed (Tracker.detect on odometry): each observation obs[j] moved to the
/// stamp laser frame by rel_obs[j] (deskew_observation), then replaced by its refit on the deskewed rays
/// first_ray[j] .. last_ray[j] where that gives one clean detection (refit_deskewed, rays posed by
/// rel_rays[0..n)), then given the deskew's own error: var_bearing += var_th + var_t / max(range, 0.05)^2,
/// var_range += var_t. Writes Q_delta's (qt, qth) to shared[0..1] (0, 0 when k = 0). Throws
/// std::invalid_argument on bad arguments (as refit_deskewed).
void deskew_detections(const double* ranges, const double* intensities, int n, double angle_min,
                       double angle_increment, const Pose2* rel_rays, const Pose2& T_base_laser,
                       const DetectorConfig& config, const int* first_ray, const int* last_ray, const Pose2* rel_obs,
                       Observation* obs, int k, const DeskewErrorModel& model, double shared[2]);

/// P (P + Q)^-1 for symmetric 3x3 P and Q (Gaussian elimination with partial pivoting, as LAPACK's gesv);
/// false (A untouched) when P + Q is exactly singular.
bool gain_against(const Cov3& P, const Cov3& Q, double A[9]);

/// The posterior of x from the updated y = x + delta (see "condition" above) written into the filter;
/// false (filter untouched) when P + Q is singular. Throws as Ekf::reset for a non-finite result.
bool condition_on_shared(Ekf& ekf, const Pose2& x, const Cov3& P, const Cov3& Q);

/// Which beacons count as "in clear view" for the miss penalty (Tracker._n_missed).
struct ViewModel {
  double range_lo = 0.0;     ///< range_min + 0.05
  double range_hi = 3.0;     ///< min(range_max, visible_range)
  bool full_circle = true;   ///< false: the bearing must also be in [bearing_lo, bearing_hi]
  double bearing_lo = 0.0;   ///< fan's lower angle + 0.05
  double bearing_hi = 0.0;   ///< fan's upper angle - 0.05
};

/// Beacons predicted in clear view from the filter's pose that are not in seen[0..n_seen) (indices).
int count_missed(const Pose2& T_map_base, const Pose2& T_base_laser, const Vec2* beacons, int n_beacons,
                 const ViewModel& view, const int* seen, int n_seen);

/// One hypothesis's scan (Tracker.step with n >= 1 observations): inflate to P + Q (has_q), associate
/// (JCBB at gate, 200000 nodes, 4 passes), and unless `check_contradiction` finds most detections
/// unexplained (n - paired >= 3 and > paired: the filter is left inflated, contradicted = true, for the
/// caller's global check), update with the paired beacons, condition on Q and count the missed beacons.
struct HypothesisScan {
  bool contradicted = false;
  Pose2 prior_x{};                ///< the pose before inflation
  Cov3 prior_P{};                 ///< the covariance before inflation
  int n_paired = 0;
  std::vector<int> beacon;        ///< per observation: beacon index or -1
  std::vector<Vec2> landmarks;    ///< per observation: its beacon's centre or NaN
  int n_used = 0;
  std::vector<double> nis;        ///< update NIS per observation
  std::vector<ObsStatus> status;  ///< update status per observation
  double used_nis_sum = 0.0;      ///< sum of the finite NIS of the used observations
  int n_missed = 0;               ///< count_missed after the update
};

HypothesisScan step_hypothesis(Ekf& ekf, const Observation* obs, int n, const Vec2* beacons, int n_beacons,
                               const Pose2& T_base_laser, double gate_chi2, bool has_q, double qt, double qth,
                               bool check_contradiction, const ViewModel& view);

/// The tracker's odometry prediction of one scan interval (Tracker._predict_odometry): the segment model
/// (wheel arcs, gaps, jumps; its own systematic share 0), then Q_sys = diag((s^2 + var_k_d) d^2, (s^2 +
/// var_k_th) dth^2) on the interval's whole arc (d, dth) and, with a learned scale, the move arc(d, dth)^-1
/// arc(k_d d, k_th dth) (the arc's (d, dth) then scaled).
struct IntervalModel {
  SegmentModel segments{};  ///< its systematic is ignored (0): the share is applied per interval
  double systematic = 0.01; ///< s
  double k_d = 1.0, k_th = 1.0;          ///< the learned odometry scale
  double var_k_d = 0.0, var_k_th = 0.0;  ///< its variances
};

/// Predicts every filter from t0 to t1 on the pose track (t, x, y, th)[0..m), m >= 2; returns the number of
/// segments applied as jumps (counted once). When the interval's Q_sys applies (s > 0, a scale != 1 or a
/// scale variance > 0) writes the track's pose at t1 to *odom_t1 and sets *have_odom (else false).
int predict_interval(Ekf* const* ekfs, int n_ekfs, const double* t, const double* x, const double* y,
                     const double* th, int m, double t0, double t1, const IntervalModel& model, Pose2* odom_t1,
                     bool* have_odom);

}  // namespace beaconloc
