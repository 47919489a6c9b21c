// Extended Kalman filter on the base pose T_map_base = (x, y, theta), with differential-drive
// odometry prediction and range/bearing beacon updates through the laser mounting
// (algorithms.md sections 2 and 5).
//
// Symbols
//   x = (x, y, theta)         state: the robot base in the map frame (T_map_base)
//   P                         3x3 state covariance
//   d_l, d_r                  arc lengths of the left / right wheel over one odometry step (m)
//   b                         wheel base (m)
//   F = df/dx, G = df/du      Jacobians of the motion model f (odometry.hpp) w.r.t. the state and the input u
//   Q                         covariance of the input u
//   prediction                x <- f(x, u),  P <- F P F^T + G Q G^T
//   T_base_laser = (lx, ly, ltheta)  the laser's mounting; T_map_laser = T_map_base * T_base_laser
//   beacon centre c (map), t_laser = position of T_map_laser, Delta = c - t_laser
//   h(x) = (r, phi):  r = |Delta|,  phi = wrap(atan2(Delta_y, Delta_x) - theta - ltheta)
//   H = dh/dx (1 or 2 rows), R = observation covariance (Observation: var_range, cov_range_bearing, var_bearing)
//   innovation nu = z - h(x) with the bearing component wrapped to (-pi, pi]
//   S = H P H^T + R,  NIS = nu^T S^-1 nu  (chi-square with dof = number of measured components)
#pragma once
#include <cstdint>
#include <vector>

#include "beaconloc/odometry.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

/// Wheel-arc noise of differential-drive odometry, the simulator's error model: over a step in which
/// a wheel travels an arc d, the random error of that arc has variance k * |d|; the two wheels are
/// independent. Q = diag(k_left |d_l| + var_floor, k_right |d_r| + var_floor).
struct OdometryNoise {
  double k_left = 1e-4;    ///< variance of the left wheel's arc error per metre it travels (m^2/m)
  double k_right = 1e-4;   ///< same for the right wheel (m^2/m)
  double var_floor = 0.0;  ///< variance added to each wheel's arc every step (m^2), e.g. for slip at rest
};

/// Noise of a velocity input (v, omega) held for dt: the travelled distance d = v dt and turned angle
/// dth = omega dt get independent errors with variances sigma_v^2 dt and sigma_omega^2 dt
/// (a random walk: sigma_v in m/sqrt(s), sigma_omega in rad/sqrt(s); splitting a step in two gives
/// the same covariance to first order).
struct VelocityNoise {
  double sigma_v = 0.02;      ///< m / sqrt(s)
  double sigma_omega = 0.02;  ///< rad / sqrt(s)
};

/// Predicted observation of a beacon centre from a pose, with the Jacobian rows w.r.t. (x, y, theta).
struct PredictedObservation {
  double range = 0.0;
  double bearing = 0.0;    ///< wrapped to (-pi, pi]
  double H_range[3] = {0, 0, 0};
  double H_bearing[3] = {0, 0, 0};
};

/// h(x) and H for beacon centre c_map seen by the laser at T_base_laser on the base at T_map_base.
/// With psi = atan2(Delta) and j = d t_laser / d theta = (-(R l)_y, (R l)_x), l = (lx, ly):
///   H_range   = [-cos psi, -sin psi, -(cos psi j_x + sin psi j_y)]
///   H_bearing = [sin psi / r, -cos psi / r, (sin psi j_x - cos psi j_y) / r - 1]
PredictedObservation predict_observation(const Pose2& T_map_base, const Pose2& T_base_laser, const Vec2& c_map);

/// Chi-square survival function Q(dof, x) = P[X > x] for X ~ chi2(dof), dof >= 1.
double chi2_survival(int dof, double x);
/// The x with chi2_survival(dof, x) = tail (0 < tail < 1).
double chi2_quantile_upper(int dof, double tail);

/// Chi-square gates of several degrees of freedom at one tail probability. It is built from the
/// threshold of a 2-dof (range + bearing) observation, gate_chi2_2dof (e.g. 9.21 = 1 % tail, 5.99 = 5 %):
/// tail = exp(-gate_chi2_2dof / 2); a k-dof quantity is gated at chi2_quantile_upper(k, tail).
/// gate_chi2_2dof = +inf disables gating; NaN or <= 0 throws std::invalid_argument.
class ChiSquareGate {
 public:
  explicit ChiSquareGate(double gate_chi2_2dof = 9.21);
  double gate_2dof() const { return gate2_; }
  double tail() const { return tail_; }
  /// Threshold for dof degrees of freedom (dof >= 1); cached.
  double threshold(int dof);

 private:
  double gate2_, tail_;
  std::vector<double> cache_;  // cache_[dof], NaN = not computed yet
};

/// Per-observation outcome of Ekf::update.
enum class ObsStatus : std::int8_t {
  used = 0,          ///< passed its gate and entered the update
  gated = 1,         ///< rejected: its NIS exceeded the chi-square gate
  invalid = 2,       ///< rejected: non-finite/negative values, no component measured, covariance not PD,
                     ///<           or the laser is on the beacon centre
  unassociated = 3,  ///< its landmark is non-finite (no beacon assigned): skipped
};

/// An observation linearised at a pose: m = 1 or 2 measured components (range first, then bearing),
/// innovation nu = z - h (bearing wrapped), Jacobian rows H (m x 3) and covariance R (m x m).
struct LinearizedObservation {
  int m = 0;
  double nu[2] = {0, 0};
  double H[2][3] = {{0, 0, 0}, {0, 0, 0}};
  double R[2][2] = {{0, 0}, {0, 0}};
};

/// Validates observation o (NaN range = bearing only, NaN bearing = range only; a range must be finite
/// and > 0, variances finite and > 0, the 2x2 covariance PD) and linearises it at x0 for beacon centre
/// c_map. Returns used (valid, *L filled), invalid, or unassociated (c_map not finite).
ObsStatus linearize_observation(const Observation& o, const Vec2& c_map, const Pose2& x0, const Pose2& T_base_laser,
                                LinearizedObservation* L);

struct UpdateResult {
  int n_used = 0;
  int n_rejected = 0;      ///< gated
  int n_invalid = 0;
  int n_unassociated = 0;
  std::vector<double> nis;         ///< NIS of each observation against the prior; NaN if invalid/unassociated
  std::vector<ObsStatus> status;   ///< one per observation
};

/// EKF on T_map_base. Every method keeps the state finite: bad inputs are rejected and reported,
/// never folded into the state.
class Ekf {
 public:
  Ekf() = default;
  /// Throws std::invalid_argument when x0 is not finite or P0 is not symmetric positive semi-definite.
  Ekf(const Pose2& x0, const Cov3& P0);

  /// Odometry step: the wheels travelled arcs d_l, d_r (m). Midpoint model (odometry.hpp),
  /// P <- F P F^T + G Q G^T with Q from OdometryNoise. Returns false (state untouched) when d_l or d_r
  /// is not finite; throws std::invalid_argument when wheel_base <= 0 or the noise is negative/non-finite.
  bool predict_arcs(double d_l, double d_r, double wheel_base, const OdometryNoise& noise);

  /// Velocity step: (v, omega) held for dt >= 0 s. Q = diag(sigma_v^2 dt, sigma_omega^2 dt) on (d, dth).
  /// Returns false (state untouched) when v, omega or dt is not finite or dt < 0.
  bool predict_velocity(double v, double omega, double dt, const VelocityNoise& noise);

  /// Update with n observations (laser frame) of the beacon centres landmarks[i] (map frame; non-finite =
  /// not associated). Each observation is gated alone against the prior (before this update) by its NIS
  /// with ChiSquareGate(gate_chi2) at its dof (1 or 2). All accepted observations then enter ONE joint
  /// update linearised at the prior; it is computed as a sequence of small (1x1/2x2) Kalman steps with the
  /// linearisation fixed at the prior (which equals the stacked joint update exactly) in Joseph form.
  UpdateResult update(const Observation* obs, const Vec2* landmarks, int n, const Pose2& T_base_laser,
                      double gate_chi2);
  /// Same, writing nis[n] and status[n] (caller's buffers, no allocation). Returns the number used.
  int update(const Observation* obs, const Vec2* landmarks, int n, const Pose2& T_base_laser, double gate_chi2,
             double* nis, ObsStatus* status);

  const Pose2& pose() const { return x_; }
  const Cov3& cov() const { return P_; }
  /// Same checks as the constructor.
  void reset(const Pose2& x0, const Cov3& P0);

 private:
  void propagate(const Pose2& x_new, const double F[9], const double G[6], double q0, double q1);
  Pose2 x_{};
  Cov3 P_{};
  ChiSquareGate gate_{9.21};
};

/// True when P is finite, symmetric (to 1e-9 relative) and positive semi-definite.
bool is_valid_covariance(const Cov3& P);

// ---------------------------------------------------------------------------------------------------
// The tracker's odometry prediction (beaconloc.tracker.Tracker._predict; its module docstring has the model).
//
// Symbols
//   segment            the stretch between consecutive knots t0, the odometry samples strictly inside
//                      (t0, t1], and t1; dt its duration, delta = T_odom_base(a)^-1 T_odom_base(b) =
//                      (dx, dy, dtheta) its increment (heading not wrapped), spacing the time between the
//                      two odometry samples that bracket its midpoint
//   chord, d, dtheta   chord = |(dx, dy)|, d = sign(dx) chord (dtheta / 2) / sin(dtheta / 2): the arc length
//   d_l, d_r           d -/+ dtheta b / 2, the wheel arcs fed to Ekf::predict_arcs (Q_wheel)
//   Q_sys              G diag((s d)^2, (s dtheta)^2) G^T, G = [[cos a, -d/2 sin a], [sin a, d/2 cos a], [0, 1]],
//                      a = theta (before the step) + dtheta / 2, s = systematic
//   random walk        diag(q_p^2 dt, q_p^2 dt, q_th^2 dt)
//   jump               chord / dt > max_speed or |dtheta| / dt > max_omega: not applied, random walk instead
//   gap                spacing > max_gap: the random walk of dt is added to Q_sys
// ---------------------------------------------------------------------------------------------------

/// One odometry segment (see above).
struct OdometrySegment {
  double dt = 0.0;
  double dx = 0.0, dy = 0.0, dtheta = 0.0;
  double spacing = 0.0;
};

/// The process-noise and sanity model of the tracker's prediction (beaconloc.tracker.TrackerSettings).
struct SegmentModel {
  double wheel_base = 0.186;     ///< b (m)
  OdometryNoise wheel{};         ///< Q_wheel
  double systematic = 0.01;      ///< s
  double random_walk_position = 0.1;  ///< q_p (m / sqrt(s))
  double random_walk_heading = 0.3;   ///< q_th (rad / sqrt(s))
  double max_gap = 0.5;          ///< s
  double max_speed = 3.0;        ///< m/s
  double max_omega = 20.0;       ///< rad/s
};

/// The segments between t0 and t1 (t0 < t1) of the pose track t_j, (x_j, y_j, th_j) (m >= 2 samples, t_j
/// strictly increasing, th_j unwrapped; interpolated as interpolate_pose_track in deskew.hpp). Appends to out.
void odometry_segments(const double* t, const double* x, const double* y, const double* th, int m, double t0,
                       double t1, std::vector<OdometrySegment>& out);

/// Predict through k segments (see above). Returns the number of jumps. The state is moved by
/// Ekf::predict_arcs and grown by Q_sys (+ the gap's random walk) through Ekf::reset (so it stays a
/// valid covariance or std::invalid_argument is thrown); throws std::invalid_argument for a non-positive
/// wheel base or a negative / non-finite noise parameter.
int predict_segments(Ekf& ekf, const OdometrySegment* segments, int k, const SegmentModel& model);

/// P <- P + diag(q_p^2 dt, q_p^2 dt, q_th^2 dt) (through Ekf::reset).
void add_random_walk(Ekf& ekf, double random_walk_position, double random_walk_heading, double dt);

}  // namespace beaconloc
