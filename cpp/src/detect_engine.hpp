// Private header of the core: a beacon detector kept across the scans of one fan, so that the
// pipeline's batch does the per-fan work (config and angle checks, cos/sin of every ray, buffers)
// once instead of per scan. Same results as detect_beacons (detect.hpp) scan by scan.
#pragma once
#include <memory>
#include <vector>

#include "beaconloc/detect.hpp"

namespace beaconloc {
namespace detail {

class DetectorEngine {
 public:
  /// Checks config and angles (throws std::invalid_argument as detect_beacons does) and tabulates
  /// cos / sin of the angles. `config` and `angles` must outlive the engine (they are not copied).
  DetectorEngine(const DetectorConfig& config, const double* angles, int n, bool full_circle);
  ~DetectorEngine();
  DetectorEngine(const DetectorEngine&) = delete;
  DetectorEngine& operator=(const DetectorEngine&) = delete;

  /// Detections of one normalised scan (n ranges; intensities / times n values or null) into `out`
  /// (cleared first).
  void detect(const double* ranges, const double* intensities, const double* times, std::vector<Detection>& out);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace detail
}  // namespace beaconloc
