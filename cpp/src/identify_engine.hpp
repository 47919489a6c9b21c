// Private header of the core: global identification kept across the scans of one map, so that the
// pipeline's batch validates the map and builds the pair-distance table and beacon grid once (and
// reuses every scratch buffer). Same results as identify_global (identify.hpp) scan by scan.
#pragma once
#include <memory>
#include <vector>

#include "beaconloc/identify.hpp"

namespace beaconloc {
namespace detail {

class IdentifyEngine {
 public:
  /// beacons and config must outlive the engine (they are not copied).
  IdentifyEngine(const Beacon* beacons, int n_b, const Pose2& T_base_laser, const IdentifyConfig& config);
  ~IdentifyEngine();
  IdentifyEngine(const IdentifyEngine&) = delete;
  IdentifyEngine& operator=(const IdentifyEngine&) = delete;

  /// identify_global(obs, n_obs, beacons, n_b, T_base_laser, config).
  std::vector<Hypothesis> identify(const Observation* obs, int n_obs);
  /// The same hypotheses in out[0 .. return value), swapped in: out grows when needed and never
  /// shrinks, so that its elements' buffers serve the next call (no allocation per scan once warm).
  /// min_matched above the config's: those of identify_global with config.min_matched raised to it.
  int identify(const Observation* obs, int n_obs, std::vector<Hypothesis>& out, int min_matched = 0);
  /// False only when no hypothesis identify() returns can match n or more observations (a necessary
  /// condition from the strict gate's search box and the pair distances; see identify.cpp). Cheap
  /// next to identify(): the pipeline's stale-prior check asks it first.
  bool can_match(const Observation* obs, int n_obs, int n);

 private:
  class Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace detail
}  // namespace beaconloc
