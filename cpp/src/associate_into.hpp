// Private header of the core: the pipeline's allocation-free form of associate_gated (associate.hpp).
#pragma once
#include <vector>

#include "beaconloc/associate.hpp"

namespace beaconloc {

/// associate_gated(obs, n_obs, beacons, n_b, T_map_base, P, T_base_laser, gate_chi2) written into
/// beacon_of_obs (resized to n_obs; its capacity is reused across calls).
void associate_gated_into(const Observation* obs, int n_obs, const Beacon* beacons, int n_b, const Pose2& T_map_base,
                          const Cov3& P, const Pose2& T_base_laser, double gate_chi2, std::vector<int>& beacon_of_obs);

}  // namespace beaconloc
