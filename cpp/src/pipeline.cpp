#include "beaconloc/pipeline.hpp"

#include "beaconloc/ekf.hpp"
#include "beaconloc/refine.hpp"
#include "beaconloc/visibility.hpp"
#include "associate_into.hpp"
#include "refine_fan.hpp"
#include "small_mat.hpp"
#include "visibility_pool.hpp"
#include "detect_engine.hpp"
#include "identify_engine.hpp"

#include <algorithm>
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

// Squared Mahalanobis distance of pose a from the prior b under the summed covariance Pa + Pb.
double pose_mahalanobis2(const Pose2& a, const Cov3& Pa, const Pose2& b, const Cov3& Pb) {
  const double e[3] = {a.x - b.x, a.y - b.y, wrap_angle(a.theta - b.theta)};
  double S[9], x[3];
  for (int i = 0; i < 9; ++i) S[i] = Pa.m[i] + Pb.m[i];
  if (!smallmat::solve3_spd(S, e, x)) return INFINITY;
  return e[0] * x[0] + e[1] * x[1] + e[2] * x[2];
}

constexpr double kChi2_3dof_999 = 16.27;  // 99.9 % quantile of chi-square with 3 dof

// A covariance that carries information: finite, symmetric positive definite (Cholesky succeeds) and
// the heading's standard deviation below pi (beyond it the heading is undetermined). A fix without
// such a covariance is no fix (it must never become the prior of the next scan).
bool informative_cov(const Cov3& P) {
  const double* S = P.m;
  for (int i = 0; i < 9; ++i)
    if (!std::isfinite(S[i])) return false;
  const double l00 = S[0];
  if (!(l00 > 0.0)) return false;
  const double a = std::sqrt(l00), l10 = S[3] / a, l20 = S[6] / a;
  const double d1 = S[4] - l10 * l10;
  if (!(d1 > 0.0)) return false;
  const double b = std::sqrt(d1), l21 = (S[7] - l20 * l10) / b;
  const double d2 = S[8] - l20 * l20 - l21 * l21;
  return d2 > 0.0 && S[8] < kPi * kPi;
}

/// What ScanPipeline keeps across scans for localize_one (every pointer null: per-call work).
struct Engines {
  detail::DetectorEngine* detector = nullptr;  ///< on ws.angles
  detail::IdentifyEngine* ident = nullptr;     ///< on identify_all(c)
  std::vector<Hypothesis>* pool = nullptr;     ///< the hypotheses' buffers (required with ident)
  const double* cos_a = nullptr;               ///< cos / sin of ws.angles (sincos_fast), for the refinement
  const double* sin_a = nullptr;
};

PoseEstimate refine(const LocalizerConfig& c, PipelineWorkspace& ws, const double* ranges, const PoseEstimate& est,
                    const Engines& e) {
  bool refined = false;
  const int n_det = static_cast<int>(ws.detections.size()), n_b = static_cast<int>(c.beacons.size());
  PoseEstimate out =
      e.cos_a ? refine_pose_on_rays_fan(ranges, e.cos_a, e.sin_a, c.lidar.n_rays, ws.detections.data(),
                                        ws.beacon_of_detection.data(), n_det, c.beacons.data(), n_b,
                                        c.lidar.T_base_laser, c.detector.noise, c.detector.min_sigma, est,
                                        c.ray_refine, &refined)
              : refine_pose_on_rays(ranges, ws.angles.data(), c.lidar.n_rays, ws.detections.data(),
                                    ws.beacon_of_detection.data(), n_det, c.beacons.data(), n_b, c.lidar.T_base_laser,
                                    c.detector.noise, c.detector.min_sigma, est, c.ray_refine, &refined);
  out.n_used = est.n_used;
  return out;
}

void check_config(const LocalizerConfig& c) {
  if (c.lidar.n_rays <= 0) throw std::invalid_argument("localize_scan: lidar.n_rays must be positive");
  if (c.beacons.size() < 2) throw std::invalid_argument("localize_scan: the map needs at least 2 beacons");
}

/// The identification's config in the pipeline: every distinct hypothesis, re-scored afterwards with
/// the negative information of the scan (visibility.hpp).
// The intensity a beacon's rays must reach, when the detector gates on intensity (0: no gate).
double intensity_gate(const LocalizerConfig& c) {
  return std::max(c.detector.min_intensity, c.detector.min_ray_intensity);
}

IdentifyConfig identify_all(const LocalizerConfig& c) {
  IdentifyConfig all = c.identify;
  all.report_all = true;
  all.use_visibility = false;
  return all;
}

ScanFix localize_detected(const double* ranges, const double* intensities, const LocalizerConfig& c,
                          const Pose2* prior, const Cov3* P, PipelineWorkspace& ws, const Engines& eng);

/// One scan, with the engines kept across scans (see Engines) or, where null, detect_beacons /
/// identify_global / refine_pose_on_rays per call.
ScanFix localize_one(const double* ranges_raw, const double* intensities, const LocalizerConfig& c,
                     const Pose2* prior, const Cov3* P, PipelineWorkspace& ws, const Engines& eng) {
  detail::DetectorEngine* engine = eng.detector;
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
  return localize_detected(ws.ranges.data(), intensities, c, prior, P, ws, eng);
}

/// The pipeline after detection: ranges (n_rays, normalised) and ws.detections of the scan are set.
ScanFix localize_detected(const double* ranges, const double* intensities, const LocalizerConfig& c,
                          const Pose2* prior, const Cov3* P, PipelineWorkspace& ws, const Engines& eng) {
  detail::IdentifyEngine* ident = eng.ident;
  std::vector<Hypothesis>* pool = eng.pool;
  ScanFix fix;
  fix.n_detections = static_cast<int>(ws.detections.size());
  ws.observations.resize(ws.detections.size());
  for (size_t d = 0; d < ws.detections.size(); ++d) ws.observations[d] = ws.detections[d].obs;
  ws.beacon_of_detection.assign(ws.detections.size(), -1);
  if (ws.detections.size() < static_cast<size_t>(c.min_beacons)) return fix;

  bool have_prior_fix = false;
  double prior_score = 0.0;  // the prior's fix scored as a hypothesis: n_used - miss_penalty * seen through
  thread_local std::vector<int> prior_assoc;  // (a buffer kept across calls)
  const bool have_prior = prior != nullptr && P != nullptr && finite_pose(*prior);
  // A prior too uncertain in heading to keep a symmetric layout's twins apart only resolves hypotheses.
  if (have_prior && (*P)(2, 2) <= c.prior_assoc_max_var_theta) {
    associate_gated_into(ws.observations.data(), static_cast<int>(ws.observations.size()), c.beacons.data(),
                         static_cast<int>(c.beacons.size()), *prior, *P, c.lidar.T_base_laser, c.prior_gate_chi2,
                         ws.beacon_of_detection);
    PoseEstimate est = solve_associated(c, ws, prior);
    if (est.ok && !is_valid_covariance(est.cov)) est.ok = false;  // degenerate geometry: try globally
    if (est.ok && c.refine_on_rays) est = refine(c, ws, ranges, est, eng);
    if (est.ok && !informative_cov(est.cov)) est.ok = false;
    if (est.ok) {
      // the same negative information as for global hypotheses: a pose that predicts beacons where the
      // scan sees through (a skewed scan, a wrong association) is not a fix
      const int missed = count_seen_through(est.pose, c.lidar, ranges, c.beacons.data(),
                                            static_cast<int>(c.beacons.size()), ws.beacon_of_detection,
                                            c.detector.noise, nullptr, intensities, intensity_gate(c));
      if (est.n_used <= 2 && missed > 0) est.ok = false;
      prior_score = est.n_used - c.identify.miss_penalty * missed;
    }
    if (est.ok) {
      fix.estimate = est;
      fix.status = FixStatus::ok;
      fix.source = FixSource::prior;
      fix.n_beacons = est.n_used;
      // Every detection explained: done. Otherwise the prior may be stale (the robot turned fast, or
      // was moved): the global identification below is asked whether it explains more.
      if (est.n_used >= static_cast<int>(ws.detections.size())) return fix;
      // Nor can it when the prior's fix uses every beacon of the map: a global hypothesis matches each
      // beacon at most once, and only one that explains more beacons would replace this fix.
      if (est.n_used >= static_cast<int>(c.beacons.size())) return fix;
      prior_assoc.assign(ws.beacon_of_detection.begin(), ws.beacon_of_detection.end());
      have_prior_fix = true;
    }
    ws.beacon_of_detection.assign(ws.detections.size(), -1);
  }

  // Every distinct hypothesis, re-scored with the negative information of this scan (visibility.hpp):
  // hyps[0 .. n_hyps), in the engine's pool when there is one (its elements' buffers are reused).
  // The stale-prior check replaces the prior's fix only by a hypothesis that explains more detections:
  // when no hypothesis can (IdentifyEngine::can_match), the identification is not run.
  if (have_prior_fix && ident &&
      !ident->can_match(ws.observations.data(), static_cast<int>(ws.observations.size()), fix.n_beacons + 1)) {
    ws.beacon_of_detection.assign(prior_assoc.begin(), prior_assoc.end());
    return fix;
  }
  // With the prior's fix, only hypotheses that explain more detections are searched for (min_matched):
  // fewer could not replace it.
  std::vector<Hypothesis> local;
  std::vector<Hypothesis>& hyps = ident ? *pool : local;
  int n_hyps = 0;
  const int min_matched = have_prior_fix ? fix.n_beacons + 1 : 0;
  if (ident) {
    n_hyps = ident->identify(ws.observations.data(), static_cast<int>(ws.observations.size()), hyps, min_matched);
  } else {
    IdentifyConfig all = identify_all(c);
    all.min_matched = std::max(all.min_matched, min_matched);
    hyps = identify_global(ws.observations.data(), static_cast<int>(ws.observations.size()), c.beacons.data(),
                           static_cast<int>(c.beacons.size()), c.lidar.T_base_laser, all);
    n_hyps = static_cast<int>(hyps.size());
  }
  if (have_prior_fix) {
    // The stale-prior check replaces the prior's fix only by a hypothesis that explains more
    // detections; the re-scoring below only drops and reorders hypotheses (n_matched unchanged), so
    // when none explains more, the prior's fix stands whatever the re-scoring would say.
    int most = 0;
    for (int h = 0; h < n_hyps; ++h) most = std::max(most, hyps[h].n_matched);
    if (most <= fix.n_beacons) {
      ws.beacon_of_detection.assign(prior_assoc.begin(), prior_assoc.end());
      return fix;
    }
  }
  n_hyps = select_with_scan_pool(hyps, n_hyps, c.lidar, ranges, c.beacons.data(),
                                 static_cast<int>(c.beacons.size()), c.detector.noise, c.identify.miss_penalty,
                                 c.identify.cost_margin, intensities, intensity_gate(c));
  const size_t n_h = static_cast<size_t>(n_hyps);
  // The prior's fix stands unless the best global hypothesis explains more detections and also scores
  // better (misses counted). At an equal score it stands: a pose that explains one clutter object more
  // but predicts a beacon where the scan sees through is no better (tests/test_cli_jobs.py: such a
  // replacement put an ok row 1.4 m off).
  if (have_prior_fix && (n_hyps == 0 || hyps[0].n_matched <= fix.n_beacons || !(hyps[0].score > prior_score))) {
    ws.beacon_of_detection.assign(prior_assoc.begin(), prior_assoc.end());  // explains as much as any other
    return fix;
  }
  fix = ScanFix{};
  fix.n_detections = static_cast<int>(ws.detections.size());
  if (n_hyps == 0 || !hyps[0].estimate.ok) return fix;
  size_t pick = 0;
  bool resolved_by_prior = false;
  if ((n_h > 1 || hyps[0].weak) && have_prior) {
    // A prior that the association could not use still tells equally good hypotheses apart.
    int inside = 0;
    for (size_t h = 0; h < n_h; ++h) {
      if (pose_mahalanobis2(hyps[h].estimate.pose, hyps[h].estimate.cov, *prior, *P) <= kChi2_3dof_999) {
        if (inside++ == 0) pick = h;
      }
    }
    resolved_by_prior = inside == 1;
    if (!resolved_by_prior) pick = 0;
  }
  const Hypothesis& best = hyps[pick];
  for (size_t d = 0; d < ws.detections.size() && d < best.beacon_of_obs.size(); ++d)
    ws.beacon_of_detection[d] = best.beacon_of_obs[d];
  fix.estimate = c.refine_on_rays ? refine(c, ws, ranges, best.estimate, eng) : best.estimate;
  if (!fix.estimate.ok || !informative_cov(fix.estimate.cov)) {
    fix.estimate = PoseEstimate{};
    ws.beacon_of_detection.assign(ws.detections.size(), -1);
    return fix;
  }
  fix.n_hypotheses = n_hyps;
  fix.status = (n_h > 1 && !resolved_by_prior) ? FixStatus::ambiguous : FixStatus::ok;
  if (best.weak && !resolved_by_prior) {
    // two beacons with no way to cross-check them: other poses are possible, even if none is listed
    fix.status = FixStatus::ambiguous;
    fix.n_hypotheses = std::max(fix.n_hypotheses, 2);
  }
  if (have_prior_fix && fix.status == FixStatus::ok && best.n_matched < static_cast<int>(ws.detections.size()) &&
      !(pose_mahalanobis2(fix.estimate.pose, fix.estimate.cov, *prior, *P) <= kChi2_3dof_999)) {
    // The prior's fix explained part of the scan, and a global pose far outside the prior explains more
    // but still not all of it: the robot was moved, or the scan is distorted (a moving robot's skew can
    // hide the true pose from the identification while a symmetric twin fits three beacons). One scan
    // cannot tell: ambiguous, so that it is not the next scan's prior. (A pose that explains every
    // detection replaces the prior's fix as ok: a robot moved to where the scan fits entirely.)
    fix.status = FixStatus::ambiguous;
    fix.n_hypotheses = std::max(fix.n_hypotheses, 2);
  }
  fix.source = FixSource::global;
  fix.n_beacons = best.n_matched;
  return fix;
}

}  // namespace

ScanFix localize_scan(const double* ranges_raw, const double* intensities, const LocalizerConfig& c,
                      const Pose2* prior, const Cov3* P, PipelineWorkspace& ws) {
  check_config(c);
  return localize_one(ranges_raw, intensities, c, prior, P, ws, Engines{});
}

namespace {

std::vector<Hypothesis> global_one(const double* ranges_raw, const double* intensities, const Observation* obs,
                                   int n_obs, const LocalizerConfig& c, PipelineWorkspace& ws,
                                   detail::IdentifyEngine* ident) {
  if (n_obs < c.min_beacons) return {};
  const int n = c.lidar.n_rays;
  ws.ranges.resize(n);
  normalize_ranges(ranges_raw, n, c.lidar.range_min, c.lidar.range_max, ws.ranges.data());
  std::vector<Hypothesis> hyps =
      ident ? ident->identify(obs, n_obs)
            : identify_global(obs, n_obs, c.beacons.data(), static_cast<int>(c.beacons.size()), c.lidar.T_base_laser,
                              identify_all(c));
  return select_with_scan(std::move(hyps), c.lidar, ws.ranges.data(), c.beacons.data(),
                          static_cast<int>(c.beacons.size()), c.detector.noise, c.identify.miss_penalty,
                          c.identify.cost_margin, intensities, intensity_gate(c));
}

}  // namespace

std::vector<Hypothesis> global_hypotheses(const double* ranges_raw, const double* intensities,
                                          const Observation* obs, int n_obs, const LocalizerConfig& c,
                                          PipelineWorkspace& ws) {
  check_config(c);
  return global_one(ranges_raw, intensities, obs, n_obs, c, ws, nullptr);
}

struct ScanPipeline::Impl {
  LocalizerConfig c;         // the engines keep references into c, all and ws.angles: Impl never moves
  IdentifyConfig all;
  PipelineWorkspace ws;
  std::unique_ptr<detail::DetectorEngine> engine;
  std::unique_ptr<detail::IdentifyEngine> ident;
  std::vector<Hypothesis> hyps;  // pool of the identification's hypotheses (localize_one)
  std::vector<double> group;         // localize_batch: a group of normalised scans
  std::vector<Detection> group_dets;  // and their detections, with their scans
  std::vector<int> group_scan;
  Engines engines() {
    Engines e;
    e.detector = engine.get();
    e.ident = ident.get();
    e.pool = &hyps;
    e.cos_a = engine->cos_table();  // the detector's table of the fan, for the ray refinement
    e.sin_a = engine->sin_table();
    return e;
  }
  explicit Impl(const LocalizerConfig& config) : c(config) {
    check_config(c);
    all = identify_all(c);
    prepare_angles(c.lidar, ws.angles);
    engine = std::make_unique<detail::DetectorEngine>(c.detector, ws.angles.data(), c.lidar.n_rays,
                                                      c.lidar.full_circle());
    ident = std::make_unique<detail::IdentifyEngine>(c.beacons.data(), static_cast<int>(c.beacons.size()),
                                                     c.lidar.T_base_laser, all);
  }
};

ScanPipeline::ScanPipeline(const LocalizerConfig& config) : impl_(std::make_unique<Impl>(config)) {}
ScanPipeline::~ScanPipeline() = default;
ScanPipeline::ScanPipeline(ScanPipeline&&) noexcept = default;
ScanPipeline& ScanPipeline::operator=(ScanPipeline&&) noexcept = default;

ScanFix ScanPipeline::localize(const double* ranges_raw, const double* intensities, const Pose2* prior, const Cov3* P) {
  Impl& m = *impl_;
  return localize_one(ranges_raw, intensities, m.c, prior, P, m.ws, m.engines());
}

void ScanPipeline::localize_batch(const double* ranges_raw, const double* intensities, int n_scans, ScanFix* out) {
  if (n_scans <= 0) return;
  if (!ranges_raw || !out) throw std::invalid_argument("localize_batch: null ranges or output");
  Impl& m = *impl_;
  const Engines e = m.engines();
  const size_t n = static_cast<size_t>(m.c.lidar.n_rays);
  // groups of kBatchGroup scans: normalised together, detected together (the detector's fits of all
  // their runs share vector lanes), then each scan's identification and solve as localize() does
  constexpr int kBatchGroup = 32;
  m.group.resize(std::min(n_scans, kBatchGroup) * n);
  for (int s0 = 0; s0 < n_scans; s0 += kBatchGroup) {
    const int count = std::min(kBatchGroup, n_scans - s0);
    const double* raw = ranges_raw + static_cast<size_t>(s0) * n;
    const double* inten = intensities ? intensities + static_cast<size_t>(s0) * n : nullptr;
    for (int g = 0; g < count; ++g)
      normalize_ranges(raw + g * n, static_cast<int>(n), m.c.lidar.range_min, m.c.lidar.range_max, m.group.data() + g * n);
    m.engine->detect_many(m.group.data(), count, inten, m.group_dets, m.group_scan);
    size_t d = 0;
    for (int g = 0; g < count; ++g) {
      m.ws.detections.clear();
      for (; d < m.group_dets.size() && m.group_scan[d] == g; ++d) m.ws.detections.push_back(m.group_dets[d]);
      out[s0 + g] = localize_detected(m.group.data() + g * n, inten ? inten + g * n : nullptr, m.c, nullptr, nullptr,
                                      m.ws, e);
    }
    if (s0 + count == n_scans)  // the workspace shows the last scan, as after localize()
      m.ws.ranges.assign(m.group.begin() + (count - 1) * n, m.group.begin() + count * n);
  }
}

std::vector<Hypothesis> ScanPipeline::global_hypotheses(const double* ranges_raw, const double* intensities,
                                                        const Observation* obs, int n_obs) {
  Impl& m = *impl_;
  return global_one(ranges_raw, intensities, obs, n_obs, m.c, m.ws, m.ident.get());
}

const LocalizerConfig& ScanPipeline::config() const { return impl_->c; }
const PipelineWorkspace& ScanPipeline::workspace() const { return impl_->ws; }

void localize_batch(const double* ranges_raw, const double* intensities, int n_scans, const LocalizerConfig& c,
                    ScanFix* out) {
  if (n_scans <= 0) return;
  // the per-fan work of detection and the map's identification tables once for the whole batch
  ScanPipeline pipe(c);
  pipe.localize_batch(ranges_raw, intensities, n_scans, out);
}

}  // namespace beaconloc
