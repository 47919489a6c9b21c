// Private header of the core: select_with_scan (visibility.hpp) on a pool of hypotheses, for the
// pipeline (no allocation per scan once warm).
#pragma once
#include <vector>

#include "beaconloc/visibility.hpp"

namespace beaconloc {

/// select_with_scan on hyps[0 .. n): the selected hypotheses end up in hyps[0 .. return value), in
/// the order select_with_scan returns them; the others stay behind them (elements are swapped,
/// never destroyed, so their buffers serve the next scan).
int select_with_scan_pool(std::vector<Hypothesis>& hyps, int n, const LidarGeometry& lidar, const double* ranges,
                          const Beacon* beacons, int n_beacons, const RangeNoise& noise, double miss_penalty,
                          double cost_margin, const double* intensities = nullptr, double min_intensity = 0.0);

}  // namespace beaconloc
