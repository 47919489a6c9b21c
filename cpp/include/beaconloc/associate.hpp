// Gated joint association of observations to map beacons given a prior pose (tracking, or a user's
// initial pose): algorithms.md section 4, "with a prior pose".
//
// Symbols
//   T_map_base, P         prior pose of the base and its 3x3 covariance
//   T_base_laser          laser mounting; observations are in the laser frame
//   z_i                   observation i (range and/or bearing, Observation), R_i its covariance
//   h_j, H_j              predicted observation of beacon j and its Jacobian at the prior (ekf.hpp)
//   nu_ij = z_i - h_j     innovation (bearing wrapped), S_ij = H_j P H_j^T + R_i
//   d2_ij = nu_ij^T S_ij^-1 nu_ij     individual NIS; pair (i, j) is individually compatible when
//                                     d2_ij <= gate(dof_i)
//   joint NIS of a hypothesis {(i, j_i)}: the stacked innovation nu against the stacked S = H P H^T + R
//   (the pose error is shared, so the pairs are correlated); computed in information form
//     D2 = sum nu^T R^-1 nu - g^T (P^-1 + sum H^T R^-1 H)^-1 g,  g = sum H^T R^-1 nu.
//   gates: ChiSquareGate(gate_chi2) (ekf.hpp): gate_chi2 is the 2-dof threshold, k dof at the same tail.
//
// Assignment: joint compatibility branch and bound (Neira & Tardos 2001). Among the hypotheses in
// which every pair is individually compatible, no beacon is used twice and the joint NIS passes the
// joint gate of its total dof, take the one with the most pairs, ties broken by the smallest joint NIS.
// Nearby beacons whose gates overlap are therefore resolved by the shared pose error, not pair by pair.
// The joint NIS is linearised, so a large prior error with precise observations makes it too big;
// the search is therefore repeated (max_passes) with the linearisation moved to the MAP pose of the
// previous best hypothesis (the prior then enters through its residual x_prior - x_ref), until the
// hypothesis stops changing; the best hypothesis of all passes (most pairs, then smallest NIS) is kept.
// The search is exact for small sets; it stops after max_nodes tree nodes (then the best hypothesis
// found so far is returned and budget_exhausted is set).
#pragma once
#include <vector>

#include "beaconloc/ekf.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

struct AssociateOptions {
  double gate_chi2 = 9.21;  ///< 2-dof chi-square threshold (9.21: 1 % tail)
  long max_nodes = 200000;  ///< search budget (tree nodes, over all passes)
  int max_passes = 4;       ///< relinearisation passes (1 = linearise at the prior only)
};

struct AssociationResult {
  std::vector<int> beacon;       ///< per observation: index into the beacons array, or -1
  std::vector<double> nis;       ///< per observation: individual NIS with its beacon (NaN if -1)
  int n_paired = 0;
  int dof = 0;                   ///< total dof of the chosen hypothesis
  double joint_nis = 0.0;        ///< joint NIS of the chosen hypothesis (0 if nothing paired)
  long nodes = 0;                ///< tree nodes visited
  bool budget_exhausted = false;
};

/// Full form. Observations that are invalid (same rules as Ekf::update) get -1. Throws
/// std::invalid_argument on a negative count, a null buffer, a non-finite prior pose or mounting, or a
/// prior covariance that is not finite, symmetric and positive semi-definite.
AssociationResult associate_jcbb(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                 const Pose2& T_map_base, const Cov3& P, const Pose2& T_base_laser,
                                 const AssociateOptions& options = {});

/// Beacon index per observation, or -1 (associate_jcbb with default budget).
std::vector<int> associate_gated(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                 const Pose2& T_map_base, const Cov3& P, const Pose2& T_base_laser,
                                 double gate_chi2);

}  // namespace beaconloc
