// Global beacon identification with no prior pose (algorithms.md section 4).
//
// Symbols
//   o_d = (r_d, phi_d), Sigma_d     observation d in the laser frame and its 2x2 covariance
//   q_d = r_d (cos phi_d, sin phi_d) the observed beacon centre in the laser frame (range+bearing only)
//   Sigma_q,d = G Sigma_d G^T,  G = [[cos phi, -r sin phi], [sin phi, r cos phi]]
//   b_m                             centre of map beacon m
//   candidate pair (d, m)           "observation d is beacon m"
//   consistency of (d, m), (e, n):  | |q_d - q_e| - |b_m - b_n| | <= k_sigma * sigma_de,
//                                   sigma_de^2 = u^T (Sigma_q,d + Sigma_q,e) u + sigma_floor^2, u = unit(q_d - q_e)
// Algorithm: every consistent pair of pairs fixes T_map_laser in closed form (a proper rotation,
// never a mirror) and so T_map_base = T_map_laser * T_base_laser^-1; poses outside the field polygon
// (+ field_margin) are dropped; observations are assigned to beacons by a loose position gate (the
// 2-point fix's own uncertainty), the pose is refined with solve_pose on the inliers, observations are
// re-gated by Mahalanobis distance at the refined pose (covariance inflated by sigma_floor) and the
// pose refined again until the assignment is stable. With a sensor fan and range limits, a beacon the
// hypothesis predicts in clear view (inside the fan and range by a margin, not hidden behind a nearer
// beacon) but not matched counts as missed. score = n_matched - miss_penalty * n_missed.
// Hypotheses are merged when their poses are within merge_distance / merge_angle (keeping the better),
// sorted by score (descending) then cost (ascending), and every hypothesis with the best score and
// cost <= best cost + cost_margin is returned: several = the layout is ambiguous (a rectangle gives 2,
// a square 4). A symmetric layout (a rigid motion S maps the beacons onto themselves: the rectangle's
// half turn, a square's quarter turns) gives every hypothesis X its twins S * X at the same cost:
// they are derived (pose, covariance turned by S, permuted beacons; kept when inside the field)
// instead of being found and refined again. Map pairs are indexed by distance in a sorted table (binary search) and beacons by x
// (a uniform grid of cells for the gates), so large maps work. A two-point fix whose loose gate cannot reach
// (best n_matched so far - 1) observations is not refined (pruning; exact unless a refinement adds two
// or more inliers). Maps of more than 64 beacons with constellation_index: the search first refines
// only fixes whose loose gate matches a third observation (and more: floors of half the detections,
// then 3), falling back to the next floor whenever a hypothesis at or below the floor could be returned,
// and takes the observation pairs by relative window width, extending a matching first (identify.cpp).
#pragma once
#include <vector>

#include "beaconloc/solve.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

struct IdentifyConfig {
  double k_sigma = 4.0;            ///< pair-distance consistency gate (sigmas)
  double sigma_floor = 0.01;       ///< m: absolute floor added to the centre uncertainty in every gate
  double gate_chi2_2dof = 13.82;   ///< Mahalanobis gate of a range+bearing observation (99.9 %)
  double gate_chi2_1dof = 10.83;   ///< Mahalanobis gate of a range-only or bearing-only observation
  int min_matched = 2;             ///< hypotheses with fewer matched observations are dropped
  double merge_distance = 0.05;    ///< m: hypotheses closer than this (and merge_angle) are one
  double merge_angle = 0.05;       ///< rad
  double cost_margin = 9.0;        ///< chi-square margin over the best cost for an equally good hypothesis
  bool report_all = false;         ///< true: return every distinct hypothesis (sorted), not only the best set
  std::vector<Vec2> field;         ///< polygon the robot base can be in (map frame); empty = anywhere
  double field_margin = 0.05;      ///< m: the field grown by this much still counts as inside
  // negative information (enabled when use_visibility): the sensor's fan and range limits
  bool use_visibility = false;
  double fan_min = -kPi;           ///< rad, laser frame; fan_max - fan_min >= 2 pi = full circle
  double fan_max = kPi;
  double range_min = 0.0;          ///< m
  double range_max = 1e9;          ///< m
  double visibility_margin_angle = 0.05;  ///< rad: only beacons this far inside the fan count as "in view"
  double visibility_margin_range = 0.1;   ///< m: same for the range limits
  double miss_penalty = 1.0;       ///< score lost per beacon in clear view that was not detected
  SolveOptions solve{};            ///< options of the refinements
  /// maps of more than 12 beacons: make each observation pair's fixes only when the search reaches it
  /// and end the search once a matching of the observation pairs passed rules out every hypothesis
  /// still to come (identify.cpp, "constellation bound"); false = the full pair search (reference)
  bool constellation_index = true;
};

struct Hypothesis {
  PoseEstimate estimate;            ///< T_map_base refined on the matched observations
  std::vector<int> beacon_of_obs;   ///< beacon index per observation, -1 = clutter / unmatched
  int n_matched = 0;
  int n_missed = 0;                 ///< beacons predicted in clear view but not detected
  double score = 0.0;               ///< n_matched - miss_penalty * n_missed
  bool weak = false;                ///< two matches that the scan cannot cross-check (visibility.hpp)
  /// The cost the decision compares (visibility.hpp, ScanMotion): estimate.cost, or with a scan motion
  /// the cost of the joint fit of the pose and the body velocity during the sweep.
  double decision_cost = 0.0;
  Pose2 motion_pose{};                ///< that joint fit's pose at the stamp (estimate.pose without a motion)
  double motion_velocity[2] = {0, 0};  ///< and its velocity (v, omega)
};

/// Identify the observed beacons with no prior pose. Returns the hypotheses sorted best first (see
/// the header comment for which are returned); empty when no pose can be fixed (fewer than 2
/// range+bearing observations, fewer than 2 beacons, invalid input: inf, negative or NaN variances).
std::vector<Hypothesis> identify_global(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                        const Pose2& T_base_laser, const IdentifyConfig& config = {});

/// True when p lies inside the polygon (even-odd rule) or within `margin` of its border.
bool inside_polygon(const std::vector<Vec2>& polygon, const Vec2& p, double margin);

}  // namespace beaconloc
