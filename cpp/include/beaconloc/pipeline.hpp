// The single-scan localization pipeline: raw ranges -> normalised -> detections -> associations ->
// pose with covariance and status. One call per scan, or a batch of scans in one call.
//
//   ranges_raw  n readings as the sensor wrote them (any no-return encoding)
//   detections  beacons found in the scan (laser frame), see detect.hpp
//   prior       optional T_map_base with covariance P (an --initial-pose, or the previous fix):
//               detections are associated to beacons jointly inside a chi-square gate (associate.hpp);
//               with >= 2 associated, the pose is solved from them and the status is ok - unless some
//               detections stay unexplained and the global identification explains more of them and
//               scores better (score = matched - miss_penalty * seen through, both scored alike; a
//               stale prior), when the global result below is used (only hypotheses explaining more
//               than the prior's fix are searched for); a prior fix that the scan sees
//               through (a two-beacon fix predicting a beacon where the scan sees through, visibility.hpp)
//               is no fix either; a prior with heading std > pi/4 only picks among hypotheses
//   global      otherwise (no prior, or the prior did not explain >= 2 detections): identification
//               with no prior (identify.hpp); one best hypothesis -> ok, several equally good
//               (a symmetric layout) -> ambiguous (the best is returned, n_hypotheses counts them),
//               none -> no_fix; a prior that the association could not use still picks among
//               equally good hypotheses when exactly one lies inside its 99.9 % gate (then ok)
//   weak        a global fix on two beacons that the scan cannot cross-check (a beacon that should be in
//               view is hidden, or a detection is unexplained) is ambiguous, n_hypotheses >= 2
//   refine      the pose is finally refined on every ray of the associated beacons (refine.hpp)
#pragma once
#include <memory>
#include <vector>

#include "beaconloc/associate.hpp"
#include "beaconloc/detect.hpp"
#include "beaconloc/identify.hpp"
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
