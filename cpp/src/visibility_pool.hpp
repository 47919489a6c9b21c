// Private header of the core: select_with_scan (visibility.hpp) on a pool of hypotheses, for the
// pipeline (no allocation per scan once warm).
#pragma once
#include <vector>

#include "beaconloc/visibility.hpp"

namespace beaconloc {

/// The score S = m - lambda s of a candidate pose matching m detections while the scan sees through
/// s beacons it predicts in clear view (docs/decisions.md): the same for every candidate.
inline double scan_score(int n_matched, int n_seen_through, double miss_penalty) {
  return n_matched - miss_penalty * n_seen_through;
}

/// A candidate the scan contradicts (docs/decisions.md, admissible): it sees through at least half as
/// many places where beacons should stand as it matched detections (2 s >= m).
inline bool contradicted_by_scan(int n_matched, int n_seen_through) { return 2 * n_seen_through >= n_matched; }

/// Whether a fit of n_matched range-bearing matches with this cost fits its measurements: the cost
/// within the 99.9 % chi-square quantile of 2 n_matched - 3 degrees of freedom (at least 1).
bool fit_passes(double cost, int n_matched);
/// fit_passes for hypothesis h's decision_cost: the test of select_with_scan's cost margin.
inline bool hypothesis_fits(const Hypothesis& h) { return fit_passes(h.decision_cost, h.n_matched); }

/// select_with_scan on hyps[0 .. n): the selected hypotheses end up in hyps[0 .. return value), in
/// the order select_with_scan returns them; the others stay behind them (elements are swapped,
/// never destroyed, so their buffers serve the next scan). With an active motion every hypothesis is
/// judged by its joint fit with the velocity (ScanMotion): decision_cost = c' replaces the cost in the
/// two-match bound, the order, the fit test and the margin, and the seen-through beacons are predicted
/// from the moving sensor.
int select_with_scan_pool(std::vector<Hypothesis>& hyps, int n, const LidarGeometry& lidar, const double* ranges,
                          const Beacon* beacons, int n_beacons, const RangeNoise& noise, double miss_penalty,
                          double cost_margin, const double* intensities = nullptr, double min_intensity = 0.0,
                          const ScanMotion* motion = nullptr);

}  // namespace beaconloc
