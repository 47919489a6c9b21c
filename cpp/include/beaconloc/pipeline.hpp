// The single-scan localization pipeline: raw ranges -> normalised -> detections -> candidate poses ->
// one decision -> pose with covariance and status. One call per scan, or a batch of scans in one call.
//
//   ranges_raw  n readings as the sensor wrote them (any no-return encoding)
//   detections  beacons found in the scan (laser frame), see detect.hpp
//   decision    docs/decisions.md. Each candidate pose - the prior's fix (detections associated inside
//               the prior's chi-square gate, associate.hpp) and the global hypotheses (identify.hpp) -
//               gets the same score, matched detections - miss_penalty * beacons the scan sees through
//               (visibility.hpp). The prior's fix stands (ok, FixSource::prior) unless a global
//               hypothesis explains more detections and scores better. Otherwise the best-scored
//               hypotheses within the cost margin decide: one -> ok, several -> ambiguous (the best is
//               returned, n_hypotheses counts them), none -> no_fix. A prior picks when exactly one of
//               them lies in its 99.9 % region. The rules the model does not imply (R1-R6: weak
//               two-beacon fixes, a replaced prior's fix far outside it, ...) are listed there.
//   refine      the winning pose is refined on every ray of its beacons (refine.hpp)
#pragma once
#include <memory>
#include <vector>

#include "beaconloc/associate.hpp"
#include "beaconloc/detect.hpp"
#include "beaconloc/identify.hpp"
#include "beaconloc/visibility.hpp"
#include "beaconloc/refine.hpp"
#include "beaconloc/solve.hpp"
#include "beaconloc/types.hpp"

namespace beaconloc {

struct LocalizerConfig {
  LidarGeometry lidar{};           ///< fan, range limits and T_base_laser
  DetectorConfig detector{};
  IdentifyConfig identify{};
  SolveOptions solve{};
  std::vector<Beacon> beacons;
  double prior_gate_chi2 = 13.82;  ///< 2-dof gate of the association with a prior (99.9 %)
  double prior_assoc_max_var_theta = 0.6169;  ///< (pi/4)^2: a prior with a larger heading variance is not
                                              ///< used for association, only to pick among hypotheses
                                              ///< (docs/decisions.md, R1)
  int min_beacons = 2;             ///< fewest associated beacons for a fix
  bool refine_on_rays = true;      ///< finish with the one-stage fit on every beacon ray (refine.hpp)
  RayRefineOptions ray_refine{};
};

enum class FixSource : int { none = 0, prior = 1, global = 2 };

struct ScanFix {
  PoseEstimate estimate{};
  FixStatus status = FixStatus::no_fix;
  FixSource source = FixSource::none;
  int n_detections = 0;
  int n_beacons = 0;      ///< beacons (associated detections) the pose was solved from
  int n_hypotheses = 0;   ///< global identification hypotheses reported (0 when the prior was used)
};

/// Working memory reused across scans (no allocation per scan once warm).
struct PipelineWorkspace {
  std::vector<double> ranges, angles;
  std::vector<Detection> detections;
  std::vector<Observation> observations;
  std::vector<int> beacon_of_detection;
  std::vector<Vec2> landmarks;
  std::vector<Observation> used;
};

/// Localize one scan. intensities may be null; prior and P null = no prior. Detections and the
/// beacon index of each (-1 = not used) stay in the workspace for the caller.
ScanFix localize_scan(const double* ranges_raw, const double* intensities, const LocalizerConfig& config,
                      const Pose2* prior, const Cov3* P, PipelineWorkspace& ws);

/// Global identification of given observations of a scan (e.g. its detections after deskew), with the
/// negative information of the scan's own ranges (visibility.hpp): every hypothesis with the best
/// score, best first (empty: none); intensities may be null. The tracker relocalizes with it.
std::vector<Hypothesis> global_hypotheses(const double* ranges_raw, const double* intensities,
                                          const Observation* obs, int n_obs, const LocalizerConfig& config,
                                          PipelineWorkspace& ws);

/// Many scans (n_scans x lidar.n_rays, row-major), each on its own with no prior.
void localize_batch(const double* ranges_raw, const double* intensities, int n_scans,
                    const LocalizerConfig& config, ScanFix* out);

/// The pipeline of one configuration kept across scans, for a stream of single calls (a robot's scans
/// one by one, with the previous fix as prior): the per-fan work of detection (checks, cos / sin of
/// every ray, buffers) and the map's tables of identification are done once, in the constructor, as
/// localize_batch does for a batch. localize() and global_hypotheses() give what localize_scan() and
/// the free global_hypotheses() give on the same configuration. Not copyable; not thread-safe (one
/// pipeline per thread).
class ScanPipeline {
 public:
  /// Copies the configuration; throws std::invalid_argument as localize_scan does on a bad one.
  explicit ScanPipeline(const LocalizerConfig& config);
  ~ScanPipeline();
  ScanPipeline(ScanPipeline&&) noexcept;
  ScanPipeline& operator=(ScanPipeline&&) noexcept;
  ScanPipeline(const ScanPipeline&) = delete;
  ScanPipeline& operator=(const ScanPipeline&) = delete;

  ScanFix localize(const double* ranges_raw, const double* intensities, const Pose2* prior, const Cov3* P);
  /// localize with the sweep's motion allowed for in the decision (docs/decisions.md, "Skew"): motion's
  /// time_increment, u0 and S_u (its obs / times are filled in from the scan's detections); null or
  /// inactive: as localize above.
  ScanFix localize(const double* ranges_raw, const double* intensities, const Pose2* prior, const Cov3* P,
                   const ScanMotion* motion);
  /// Many scans (n_scans x lidar.n_rays, row-major; intensities likewise or null), each with no prior:
  /// out[k] = localize(scan k) but for rounding (the detector's fits of a group of scans share vector
  /// lanes); workspace() then holds the last scan's. n_scans <= 0: nothing; null ranges or out with
  /// scans to do: std::invalid_argument.
  void localize_batch(const double* ranges_raw, const double* intensities, int n_scans, ScanFix* out);
  std::vector<Hypothesis> global_hypotheses(const double* ranges_raw, const double* intensities,
                                            const Observation* obs, int n_obs);
  const LocalizerConfig& config() const;
  /// The last scan's detections and their beacon indices (as localize_scan leaves them).
  const PipelineWorkspace& workspace() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace beaconloc
