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

  /// cos / sin of every ray angle (n each; sincos_fast), for other stages on the same fan.
  const double* cos_table() const;
  const double* sin_table() const;

  /// Detections of `count` normalised scans (count x n row-major; intensities likewise, or null) into
  /// `out`, scan by scan, each one's scan (0 .. count - 1) in `scan_index` (both cleared first): the same
  /// detections as detect() on each scan, but with AVX2 the circle fits of all the scans' runs share
  /// vector lanes (detect_batch's path; about 20 % faster for 32 scans).
  void detect_many(const double* ranges, int count, const double* intensities, std::vector<Detection>& out,
                   std::vector<int>& scan_index);

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace detail
}  // namespace beaconloc
