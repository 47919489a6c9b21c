// Scan deskew (motion compensation): a rotating LiDAR measures ray i at time t_i after the scan stamp
// while the robot moves; each return is moved from the laser frame at its own time into the laser
// frame at the stamp (algorithms.md section 5).
//
// Symbols
//   (r_i, a_i)         range and angle of ray i in the laser frame at time t_i
//   p_i = r_i (cos a_i, sin a_i)            the return in laser(t_i)
//   T_s_i = T_basestamp_baseray[i]          base pose at t_i relative to the base at the stamp
//   T_base_laser                            laser mounting
//   p_stamp = T_base_laser^-1 * T_s_i * T_base_laser * p_i    the return in laser(stamp)
//   output (r'_i, a'_i) = (|p_stamp|, atan2(p_stamp))         (a non-uniform fan; a'_i is wrapped to (-pi, pi])
// A NaN (or non-finite, or negative) range gives NaN out; a non-finite per-ray pose gives NaN out.
#pragma once
#include "beaconloc/detect.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

/// Base pose relative to the stamp pose after moving for t seconds (t may be negative) with constant body
/// velocities (v, omega): the exact circular arc, theta = omega t, chord of length
/// 2 v sin(omega t / 2) / omega (-> v t as omega -> 0) in direction omega t / 2.
Pose2 constant_velocity_pose(double v, double omega, double t);

/// Deskew with per-ray base poses T_basestamp_baseray[i] (e.g. interpolated odometry).
/// out_ranges / out_angles may alias ranges / angles.
void deskew_scan_poses(const double* ranges, const double* angles, int n, const Pose2* T_basestamp_baseray,
                       const Pose2& T_base_laser, double* out_ranges, double* out_angles);

/// Deskew with constant body velocities (v, omega) over the scan; times[i] = t_i (s after the stamp).
/// Throws std::invalid_argument when v, omega or T_base_laser is not finite.
void deskew_scan(const double* ranges, const double* angles, const double* times, int n, double v, double omega,
                 const Pose2& T_base_laser, double* out_ranges, double* out_angles);

/// Move one range+bearing observation made at T_basestamp_baseobs (its base pose relative to the stamp
/// pose, e.g. constant_velocity_pose(v, omega, obs.time_offset)) into the stamp laser frame, with its
/// covariance carried through the polar -> Cartesian -> rigid motion -> polar Jacobians; time_offset
/// becomes 0. Returns false (obs untouched) for range-only or bearing-only observations (their point is
/// not known) and for non-finite input.
bool deskew_observation(Observation* obs, const Pose2& T_basestamp_baseobs, const Pose2& T_base_laser);

}  // namespace beaconloc

// ---------------------------------------------------------------------------------------------------
// The tracker's per-scan deskew (beaconloc.tracker.Tracker.detect): odometry pose track and per-beacon refit.
//
// Symbols
//   t_j, T_odom_base(t_j) = (x_j, y_j, th_j)   odometry samples, t_j strictly increasing, th_j unwrapped
//   T_odom_base(t)     linear interpolation of each component (numpy.interp semantics: held at the ends,
//                      an exact sample returned as is)
//   T_s(t)             = T_odom_base(stamp)^-1 T_odom_base(t): the base at t relative to the base at the stamp
//   wrap_half_open(a)  = (a + pi) mod 2 pi - pi with a floored modulo: in [-pi, pi) (numpy's/Python's wrap)
// ---------------------------------------------------------------------------------------------------

namespace beaconloc {

/// (a + pi) mod 2 pi - pi with the modulo taking the divisor's sign (Python / numpy float %): [-pi, pi).
double wrap_half_open(double a);

/// T_odom_base(q) for each of the n query times q[i] (numpy.interp per component over the m samples,
/// held at the ends; a NaN query gives a NaN pose). m >= 1; throws std::invalid_argument when m < 1.
void interpolate_pose_track(const double* t, const double* x, const double* y, const double* th, int m,
                            const double* q, int n, Pose2* out);

/// T_s(stamp + ...) for n absolute times[i]: T_odom_base(stamp)^-1 T_odom_base(times[i]) with the heading
/// difference wrapped by wrap_half_open (held at the ends of the track, as interpolate_pose_track).
void relative_pose_track(const double* t, const double* x, const double* y, const double* th, int m, double stamp,
                         const double* times, int n, Pose2* out);

/// Refit one detected beacon on its own rays deskewed into the laser frame at the stamp.
/// The run is rays first_ray .. last_ray (first_ray > last_ray: it wraps the seam of a full circle),
/// unwrapped index k = first_ray + 0 .. (last_ray - first_ray) mod n, ray index k mod n, angle
/// angle_min + angle_increment k. Its rays are moved by deskew_scan_poses with T_basestamp_baseray[k mod n]
/// (every pose must be finite); a ray without a return keeps its own, unmoved angle (as deskew_scan_poses
/// leaves it); the angles are
/// unwrapped about the first (numpy.unwrap) and must stay strictly monotonic in the fan's direction; the run,
/// padded with one no-return ray on each side (angles one increment beyond its ends, intensity 0), is
/// detected again with detect_beacons (full_circle false, intensities when given); exactly one detection
/// must come out. ranges: the scan's n normalised ranges; intensities: n or nullptr.
/// Returns true and fills *out (range, bearing wrapped by wrap_half_open, the 2x2 covariance; time_offset 0)
/// or false when the run is not a clean single detection (non-finite pose, non-monotonic, 0 or >= 2
/// detections). Throws std::invalid_argument on bad arguments (as detect_beacons, and for rays out of range).
bool refit_deskewed(const double* ranges, const double* intensities, int n, double angle_min,
                    double angle_increment, const Pose2* T_basestamp_baseray, const Pose2& T_base_laser,
                    const DetectorConfig& config, int first_ray, int last_ray, Observation* out);

}  // namespace beaconloc
