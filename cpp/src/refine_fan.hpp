// Private header of the core: refine_pose_on_rays (refine.hpp) with the rays' directions from a table
// (the pipeline keeps cos / sin of every ray of its fan), for the pipeline's hot path.
#pragma once
#include "beaconloc/refine.hpp"

namespace beaconloc {

/// refine_pose_on_rays(ranges, angles, ...) with cos_a[k] = cos and sin_a[k] = sin of angles[k] as
/// fastmath::sincos_fast gives them (then the result is the same, bit for bit).
PoseEstimate refine_pose_on_rays_fan(const double* ranges, const double* cos_a, const double* sin_a, int n,
                                     const Detection* dets, const int* beacon_of_det, int n_dets,
                                     const Beacon* beacons, int n_beacons, const Pose2& T_base_laser,
                                     const RangeNoise& noise, double min_sigma, const PoseEstimate& start,
                                     const RayRefineOptions& opt, bool* refined);

}  // namespace beaconloc
