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
