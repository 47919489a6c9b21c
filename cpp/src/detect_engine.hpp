// Private header of the core: a beacon detector kept across the scans of one fan, so that the
// pipeline's batch does the per-fan work (config and angle checks, cos/sin of every ray, buffers)
// once instead of per scan. Same results as detect_beacons (detect.hpp) scan by scan.
#pragma once
#include <cstdint>
#include <memory>
#include <vector>

#include "beaconloc/detect.hpp"

namespace beaconloc {
namespace detail {

/// A run of neighbouring returns: rays first..last (through the seam when wrapped: first > last),
/// `count` returns, zmin the nearest of their ranges.
struct ScanRun {
  int first = 0, last = 0, count = 0;
  double zmin = 0.0;
  bool wrapped = false;
};

/// The detector's segmentation of one normalised scan into runs (reference/algorithms.md section 1):
/// a return is z > 0 and finite (NaN, +-inf, <= 0: none); a return joins the run of the previous
/// return p when at most max_gap rays lie between them and |z_i - z_p| <= max_jump + jump_sigmas
/// sqrt(sigma_i^2 + sigma_p^2) (sigma = max(noise.sigma(z), min_sigma), noise's exponential by
/// fastmath::exp_fast); full_circle: a run ending at the last ray continues into the run starting at
/// ray 0 under the same rule (the joined run: wrapped, the first run's entry gone).
/// run() tests no ray one by one: bit masks of the returns and of the returns within max_jump of the
/// ray just before (four rays per compare with AVX2, else a branch-free scalar loop), then a walk over
/// the set bits of the return mask (the returns only) in which the gap rule and the sigma test come
/// up only at the returns the second mask leaves unlinked. reference() is the ray-by-ray definition
/// (tests). Both give the same runs, bit for bit. `config` must outlive the segmenter.
class ScanSegmenter {
 public:
  ScanSegmenter(const DetectorConfig& config, int n, bool full_circle);
  void run(const double* z, std::vector<ScanRun>& out);
  void reference(const double* z, std::vector<ScanRun>& out) const;
  /// After run(z): bit i (word i / 64, bit i % 64) set when ray i of z is a return.
  const std::uint64_t* returns() const { return ret_.data(); }

 private:
  bool neighbours(double za, double zb) const;
  void join_seam(const double* z, std::vector<ScanRun>& out) const;
  const DetectorConfig& cfg_;
  int n_;
  bool full_;
  std::vector<std::uint64_t> ret_, near_;  // bit i: ray i is a return / also within max_jump of ray i - 1
};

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
