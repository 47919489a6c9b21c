#include "beaconloc/pipeline.hpp"

#include "beaconloc/ekf.hpp"
#include "beaconloc/fix_terms.hpp"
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
  const ScanMotion* motion = nullptr;          ///< the sweep's motion allowance (time_increment, u0, S_u), or null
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

// ---------------------------------------------------------------------------------------------------
// The decision of one scan: docs/decisions.md. Candidates (the prior's fix h_P, the global hypotheses
// G), each scored alike (scan_score: matched detections less the beacons the scan sees through), then
// the prior's fix against the best challenger, then the margin set B, the prior's gate and the status.
// ---------------------------------------------------------------------------------------------------

/// The prior as the decision uses it (docs/decisions.md: h_P and Gamma): present when given with a
/// finite pose; it proposes its own candidate h_P when its heading is known well enough to associate
/// (R1), and gates the global candidates by its 99.9 % region Gamma.
struct Prior {
  const Pose2* pose = nullptr;
  const Cov3* P = nullptr;
  Prior(const Pose2* prior, const Cov3* cov) {
    if (prior != nullptr && cov != nullptr && finite_pose(*prior)) {
      pose = prior;
      P = cov;
    }
  }
  bool present() const { return pose != nullptr; }
  /// R1: a prior too uncertain in heading to keep a symmetric layout's twins apart only gates.
  bool associates(const LocalizerConfig& c) const { return present() && (*P)(2, 2) <= c.prior_assoc_max_var_theta; }
  /// Gamma: the estimate lies inside the prior's 99.9 % region (3 dof, covariances summed).
  bool admits(const PoseEstimate& e) const {
    return pose_mahalanobis2(e.pose, e.cov, *pose, *P) <= kChi2_3dof_999;
  }
};

/// h_P: the pose solved from the detections associated at the prior, refined on rays, and scored.
struct PriorCandidate {
  bool admissible = false;
  PoseEstimate estimate;
  int matched = 0;        ///< m_P
  double score = 0.0;     ///< S_P
};

/// Step 1 (docs/decisions.md): the prior's candidate h_P, admissible or not. Leaves its association in
/// ws.beacon_of_detection (all -1 when it is not admissible).
PriorCandidate prior_candidate(const double* ranges, const double* intensities, const LocalizerConfig& c,
                               const Prior& prior, PipelineWorkspace& ws, const Engines& eng) {
  PriorCandidate h;
  if (!prior.associates(c)) return h;
  associate_gated_into(ws.observations.data(), static_cast<int>(ws.observations.size()), c.beacons.data(),
                       static_cast<int>(c.beacons.size()), *prior.pose, *prior.P, c.lidar.T_base_laser,
                       c.prior_gate_chi2, ws.beacon_of_detection);
  PoseEstimate est = solve_associated(c, ws, prior.pose);
  if (est.ok && !is_valid_covariance(est.cov)) est.ok = false;  // degenerate geometry
  if (est.ok && c.refine_on_rays) est = refine(c, ws, ranges, est, eng);
  if (est.ok && !informative_cov(est.cov)) est.ok = false;
  if (est.ok) {
    // scored as every candidate is, at its own (refined) pose
    const int seen_through = count_seen_through(est.pose, c.lidar, ranges, c.beacons.data(),
                                                static_cast<int>(c.beacons.size()), ws.beacon_of_detection,
                                                c.detector.noise, nullptr, intensities, intensity_gate(c));
    // admissible: not contradicted by the scan (on two matches; R6 for more)
    if (est.n_used <= 2 && contradicted_by_scan(est.n_used, seen_through)) est.ok = false;
    h.score = scan_score(est.n_used, seen_through, c.identify.miss_penalty);
  }
  if (!est.ok) {
    ws.beacon_of_detection.assign(ws.detections.size(), -1);
    return h;
  }
  h.admissible = true;
  h.estimate = est;
  h.matched = est.n_used;
  return h;
}

/// One search of step 2 on the observations obs (the scan's, or skew-widened): hypotheses into hyps,
/// scored and cut to the margin set (select_with_scan_pool, judged with motion when non-null).
int search_candidates(const double* ranges, const double* intensities, const LocalizerConfig& c,
                      const Engines& eng, const Observation* obs, int n_obs, int min_matched,
                      const ScanMotion* motion, std::vector<Hypothesis>& hyps) {
  int n_hyps = 0;
  if (eng.ident) {
    n_hyps = eng.ident->identify(obs, n_obs, hyps, min_matched);
  } else {
    IdentifyConfig all = identify_all(c);
    all.min_matched = std::max(all.min_matched, min_matched);
    hyps = identify_global(obs, n_obs, c.beacons.data(), static_cast<int>(c.beacons.size()), c.lidar.T_base_laser,
                           all);
    n_hyps = static_cast<int>(hyps.size());
  }
  if (min_matched > 0) {
    // the re-scoring only drops and reorders (n_matched unchanged): with no challenger, B is empty
    int most = 0;
    for (int h = 0; h < n_hyps; ++h) most = std::max(most, hyps[h].n_matched);
    if (most < min_matched) return 0;
  }
  return select_with_scan_pool(hyps, n_hyps, c.lidar, ranges, c.beacons.data(), static_cast<int>(c.beacons.size()),
                               c.detector.noise, c.identify.miss_penalty, c.identify.cost_margin, intensities,
                               intensity_gate(c), motion);
}

/// Step 2 (docs/decisions.md): the global hypotheses G (identify_global: every distinct one), scored
/// with the scan and cut to the margin set B (select_with_scan, visibility.hpp): B = hyps[0 .. return
/// value), best first. min_matched > 0 generates only challengers of the prior's fix (m > m_P); the
/// others could not replace it (step 3), so they are not searched for, and when no hypothesis can
/// have that many matches (more than the detections or the beacons, IdentifyEngine::can_match, none
/// found) B is empty without the rest of the work.
/// The first search takes the scan as still (the same as with no motion). Only when the sweep can move
/// (eng.motion, ScanMotion::active) and that search gives up on its costs (B empty, or its best's
/// cost beyond the 99.9 % bound, hypothesis_fits: select_with_scan then calls every hypothesis of the
/// best score equally good, what a skewed scan does to the right answer), and the prior's candidate
/// is absent or beyond the same bound (prior_fits false: fit_passes), is the scan searched
/// again allowing for the motion (docs/decisions.md, "Skew"): the identification gets each detection
/// with its skew share in its covariance (skew_widened_observations) and each hypothesis is judged by
/// its joint fit with the velocity; *moved (optional) then receives true.
int global_candidates(const double* ranges, const double* intensities, const LocalizerConfig& c,
                      PipelineWorkspace& ws, const Engines& eng, int min_matched, std::vector<Hypothesis>& hyps,
                      bool prior_fits = false, bool* moved = nullptr) {
  if (moved) *moved = false;
  const int n_obs = static_cast<int>(ws.observations.size());
  const bool challengers = min_matched > 0;
  if (challengers && (min_matched > n_obs || min_matched > static_cast<int>(c.beacons.size()))) return 0;
  if (challengers && eng.ident && !eng.ident->can_match(ws.observations.data(), n_obs, min_matched)) return 0;
  const int n_still = search_candidates(ranges, intensities, c, eng, ws.observations.data(), n_obs, min_matched,
                                        nullptr, hyps);
  if (prior_fits || (n_still > 0 && hypothesis_fits(hyps[0]))) return n_still;
  // the sweep's motion: each detection's time from its rays (fix_terms.hpp, detection_time)
  if (eng.motion == nullptr || !(eng.motion->time_increment > 0.0)) return n_still;
  ScanMotion motion = *eng.motion;
  thread_local std::vector<double> times;
  times.resize(ws.detections.size());
  for (size_t d = 0; d < ws.detections.size(); ++d)
    times[d] = detection_time(ws.detections[d], motion.time_increment, c.lidar.n_rays);
  motion.obs = ws.observations.data();
  motion.times = times.data();
  motion.n_obs = n_obs;
  if (!motion.active()) return n_still;
  thread_local std::vector<Observation> widened;
  skew_widened_observations(motion, c.lidar.T_base_laser, widened);
  if (moved) *moved = true;
  return search_candidates(ranges, intensities, c, eng, widened.data(), n_obs, min_matched, &motion, hyps);
}

/// Step 3 (docs/decisions.md): the prior's fix stands unless the best challenger explains more
/// detections and scores better (R2).
bool replaces(const Hypothesis& best_challenger, const PriorCandidate& hp) {
  return best_challenger.n_matched > hp.matched && best_challenger.score > hp.score;
}

ScanFix fix_from_prior(const PriorCandidate& hp, int n_detections) {
  ScanFix fix;
  fix.n_detections = n_detections;
  fix.estimate = hp.estimate;
  fix.status = FixStatus::ok;
  fix.source = FixSource::prior;
  fix.n_beacons = hp.matched;
  return fix;
}

/// The pipeline after detection: ranges (n_rays, normalised) and ws.detections of the scan are set.
/// The decision of docs/decisions.md, steps 0-4.
ScanFix localize_detected(const double* ranges, const double* intensities, const LocalizerConfig& c,
                          const Pose2* prior_pose, const Cov3* P, PipelineWorkspace& ws, const Engines& eng) {
  const int n_det = static_cast<int>(ws.detections.size());
  ScanFix no_fix;
  no_fix.n_detections = n_det;
  ws.observations.resize(ws.detections.size());
  for (size_t d = 0; d < ws.detections.size(); ++d) ws.observations[d] = ws.detections[d].obs;
  ws.beacon_of_detection.assign(ws.detections.size(), -1);
  // step 0: too few detections for any pose
  if (n_det < c.min_beacons) return no_fix;

  // step 1: the prior's candidate h_P (its association kept aside while the global search runs)
  const Prior prior(prior_pose, P);
  const PriorCandidate hp = prior_candidate(ranges, intensities, c, prior, ws, eng);
  thread_local std::vector<int> prior_assoc;  // (a buffer kept across calls)
  if (hp.admissible) {
    prior_assoc.assign(ws.beacon_of_detection.begin(), ws.beacon_of_detection.end());
    ws.beacon_of_detection.assign(ws.detections.size(), -1);
  }

  // step 2: the global candidates and their margin set B = hyps[0 .. n_B)
  std::vector<Hypothesis> local;
  std::vector<Hypothesis>& hyps = eng.ident ? *eng.pool : local;
  bool moved = false;
  const int n_B =
      global_candidates(ranges, intensities, c, ws, eng, hp.admissible ? hp.matched + 1 : 0, hyps,
                        hp.admissible && fit_passes(hp.estimate.cost, hp.matched), &moved);

  // step 3: the prior's fix against the best challenger
  if (hp.admissible && !(n_B > 0 && replaces(hyps[0], hp))) {
    ws.beacon_of_detection.assign(prior_assoc.begin(), prior_assoc.end());
    return fix_from_prior(hp, n_det);
  }
  if (n_B == 0) return no_fix;

  // step 4: the margin set decides; the prior's gate picks when exactly one of several lies inside it
  size_t pick = 0;
  bool resolved_by_prior = false;
  if (prior.present() && (n_B > 1 || hyps[0].weak)) {
    int inside = 0;
    for (int h = 0; h < n_B; ++h)
      if (prior.admits(hyps[h].estimate) && inside++ == 0) pick = static_cast<size_t>(h);
    resolved_by_prior = inside == 1;
    if (!resolved_by_prior) pick = 0;
  }
  const Hypothesis& w = hyps[pick];
  for (size_t d = 0; d < ws.detections.size() && d < w.beacon_of_obs.size(); ++d)
    ws.beacon_of_detection[d] = w.beacon_of_obs[d];
  ScanFix fix;
  fix.n_detections = n_det;
  // the hypotheses of a moved search were solved on the skew-widened detections (global_candidates),
  // whose weights favour the middle of the sweep: the fix is the still scan's, solved again on the
  // detections themselves, so that the caller's skew model (fix_terms.hpp, skew_sensitivity: the
  // deskew by u0, G S_u G^T) applies to it and a velocity enters the decision, not the pose
  PoseEstimate start = w.estimate;
  if (moved) {
    PoseEstimate still = solve_associated(c, ws, &w.estimate.pose);
    if (still.ok && is_valid_covariance(still.cov)) start = still;
  }
  fix.estimate = c.refine_on_rays ? refine(c, ws, ranges, start, eng) : start;
  if (!fix.estimate.ok || !informative_cov(fix.estimate.cov)) {
    ws.beacon_of_detection.assign(ws.detections.size(), -1);
    return no_fix;
  }
  // N: the alternatives the scan (and the prior) leave open; ok when it is one
  int n_alt = n_B;
  if (w.weak && !resolved_by_prior) n_alt = std::max(n_alt, 2);  // R3: an unlisted alternative
  bool ok = resolved_by_prior || n_alt == 1;
  // R4: the replaced prior's fix stays an alternative when the winner lies outside the prior's region
  // and leaves detections unexplained
  if (ok && hp.admissible && w.n_matched < n_det && !prior.admits(w.estimate)) {
    ok = false;
    n_alt = std::max(n_alt, 2);
  }
  fix.status = ok ? FixStatus::ok : FixStatus::ambiguous;
  fix.source = FixSource::global;
  fix.n_beacons = w.n_matched;
  fix.n_hypotheses = n_alt;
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

ScanFix ScanPipeline::localize(const double* ranges_raw, const double* intensities, const Pose2* prior, const Cov3* P,
                               const ScanMotion* motion) {
  Impl& m = *impl_;
  Engines e = m.engines();
  e.motion = motion;
  return localize_one(ranges_raw, intensities, m.c, prior, P, m.ws, e);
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
