#include "beaconloc/pipeline.hpp"

#include "detect_engine.hpp"
#include "identify_engine.hpp"

#include <cmath>
#include <stdexcept>

namespace beaconloc {

namespace {

void prepare_angles(const LidarGeometry& g, std::vector<double>& angles) {
  if (static_cast<int>(angles.size()) == g.n_rays && (g.n_rays == 0 || angles[0] == g.angle_min)) return;
  angles.resize(g.n_rays);
  for (int i = 0; i < g.n_rays; ++i) angles[i] = g.ray_angle(i);
}

// Solve from the detections whose beacon index is set; fills ws.used / ws.landmarks.
PoseEstimate solve_associated(const LocalizerConfig& c, PipelineWorkspace& ws, const Pose2* initial) {
  ws.used.clear();
  ws.landmarks.clear();
  for (size_t d = 0; d < ws.detections.size(); ++d) {
    const int m = ws.beacon_of_detection[d];
    if (m < 0) continue;
    ws.used.push_back(ws.detections[d].obs);
    ws.landmarks.push_back({c.beacons[m].x, c.beacons[m].y});
  }
  if (static_cast<int>(ws.used.size()) < c.min_beacons) return PoseEstimate{};
  return solve_pose(ws.used.data(), ws.landmarks.data(), static_cast<int>(ws.used.size()), c.lidar.T_base_laser,
                    initial, c.solve);
}

bool finite_pose(const Pose2& p) { return std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.theta); }

void check_config(const LocalizerConfig& c) {
  if (c.lidar.n_rays <= 0) throw std::invalid_argument("localize_scan: lidar.n_rays must be positive");
  if (c.beacons.size() < 2) throw std::invalid_argument("localize_scan: the map needs at least 2 beacons");
}

/// One scan; `engine` / `ident` (kept across a batch; the detector on ws.angles) or null:
/// detect_beacons / identify_global.
ScanFix localize_one(const double* ranges_raw, const double* intensities, const LocalizerConfig& c,
                     const Pose2* prior, const Cov3* P, PipelineWorkspace& ws, detail::DetectorEngine* engine,
                     detail::IdentifyEngine* ident) {
  const int n = c.lidar.n_rays;
  ws.ranges.resize(n);
  normalize_ranges(ranges_raw, n, c.lidar.range_min, c.lidar.range_max, ws.ranges.data());
  if (engine) {
    engine->detect(ws.ranges.data(), intensities, nullptr, ws.detections);
  } else {
    prepare_angles(c.lidar, ws.angles);
    ws.detections = detect_beacons(ws.ranges.data(), ws.angles.data(), intensities, nullptr, n,
                                   c.lidar.full_circle(), c.detector);
  }
  ScanFix fix;
  fix.n_detections = static_cast<int>(ws.detections.size());
  ws.observations.resize(ws.detections.size());
  for (size_t d = 0; d < ws.detections.size(); ++d) ws.observations[d] = ws.detections[d].obs;
  ws.beacon_of_detection.assign(ws.detections.size(), -1);
  if (ws.detections.size() < static_cast<size_t>(c.min_beacons)) return fix;

  if (prior != nullptr && P != nullptr && finite_pose(*prior)) {
    ws.beacon_of_detection = associate_gated(ws.observations.data(), static_cast<int>(ws.observations.size()),
                                             c.beacons.data(), static_cast<int>(c.beacons.size()), *prior, *P,
                                             c.lidar.T_base_laser, c.prior_gate_chi2);
    PoseEstimate est = solve_associated(c, ws, prior);
    if (est.ok) {
      fix.estimate = est;
      fix.status = FixStatus::ok;
      fix.source = FixSource::prior;
      fix.n_beacons = est.n_used;
      return fix;
    }
    ws.beacon_of_detection.assign(ws.detections.size(), -1);
  }

  std::vector<Hypothesis> hyps =
      ident ? ident->identify(ws.observations.data(), static_cast<int>(ws.observations.size()))
            : identify_global(ws.observations.data(), static_cast<int>(ws.observations.size()), c.beacons.data(),
                              static_cast<int>(c.beacons.size()), c.lidar.T_base_laser, c.identify);
  if (hyps.empty() || !hyps[0].estimate.ok) return fix;
  const Hypothesis& best = hyps[0];
  fix.estimate = best.estimate;
  fix.n_hypotheses = static_cast<int>(hyps.size());
  fix.status = hyps.size() > 1 ? FixStatus::ambiguous : FixStatus::ok;
  fix.source = FixSource::global;
  fix.n_beacons = best.n_matched;
  for (size_t d = 0; d < ws.detections.size() && d < best.beacon_of_obs.size(); ++d)
    ws.beacon_of_detection[d] = best.beacon_of_obs[d];
  return fix;
}

}  // namespace

ScanFix localize_scan(const double* ranges_raw, const double* intensities, const LocalizerConfig& c,
                      const Pose2* prior, const Cov3* P, PipelineWorkspace& ws) {
  check_config(c);
  return localize_one(ranges_raw, intensities, c, prior, P, ws, nullptr, nullptr);
}

void localize_batch(const double* ranges_raw, const double* intensities, int n_scans, const LocalizerConfig& c,
                    ScanFix* out) {
  if (n_scans <= 0) return;
  check_config(c);
  PipelineWorkspace ws;
  prepare_angles(c.lidar, ws.angles);
  // The per-fan work of detection (checks, cos / sin of every ray) once for the whole batch.
  detail::DetectorEngine engine(c.detector, ws.angles.data(), c.lidar.n_rays, c.lidar.full_circle());
  detail::IdentifyEngine ident(c.beacons.data(), static_cast<int>(c.beacons.size()), c.lidar.T_base_laser,
                               c.identify);
  const int n = c.lidar.n_rays;
  for (int k = 0; k < n_scans; ++k) {
    out[k] = localize_one(ranges_raw + static_cast<size_t>(k) * n,
                          intensities ? intensities + static_cast<size_t>(k) * n : nullptr, c, nullptr, nullptr, ws,
                          &engine, &ident);
  }
}

}  // namespace beaconloc
