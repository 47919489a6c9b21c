// Bindings of the single-scan pipeline: a stateful ScanLocalizer (one scan per call, optional prior)
// and localize_batch (many scans, no prior).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/string.h>
#include <nanobind/stl/vector.h>

#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "beaconloc/fix_terms.hpp"
#include "beaconloc/pipeline.hpp"
#include "beaconloc/visibility.hpp"
#include "solve_common.hpp"

namespace nb = nanobind;
using namespace beaconloc;
using namespace beaconloc_bind;

IdentifyConfig identify_config_from(const nb::dict& d);
nb::tuple detection_columns(const std::vector<Detection>& dets, std::vector<int>* scan_index);

namespace {

LocalizerConfig make_config(const nb::dict& lidar, const DetectorConfig& detector, const nb::dict& identify,
                            const InArray& beacons, double prior_gate_chi2, int min_beacons) {
  LocalizerConfig c;
  auto get = [&](const char* key) -> double {
    if (!lidar.contains(key)) throw nb::value_error((std::string("lidar: missing key '") + key + "'").c_str());
    return nb::cast<double>(lidar[key]);
  };
  c.lidar.n_rays = static_cast<int>(get("n_rays"));
  c.lidar.angle_min = get("angle_min");
  c.lidar.angle_increment = get("angle_increment");
  c.lidar.range_min = get("range_min");
  c.lidar.range_max = get("range_max");
  c.lidar.T_base_laser = {get("mount_x"), get("mount_y"), get("mount_yaw")};
  if (c.lidar.n_rays <= 0) throw nb::value_error("lidar: n_rays must be positive");
  c.detector = detector;
  c.identify = identify_config_from(identify);
  check_shape(beacons, "beacons", {-1, 4});
  if (beacons.shape(0) < 2) throw nb::value_error("beacons: the map needs at least 2 beacons");
  const double* b = beacons.data();
  for (size_t i = 0; i < beacons.shape(0); ++i)
    c.beacons.push_back({static_cast<int>(b[4 * i]), b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]});
  c.prior_gate_chi2 = prior_gate_chi2;
  c.min_beacons = min_beacons;
  return c;
}

// The pipeline with its configuration and engines, kept across calls (beaconloc::ScanPipeline).
// The pipeline and its working memory, used by one call at a time: the calls run without the GIL, so
// `mu` keeps two Python threads from sharing the workspace (taken only while the GIL is released, so
// that a thread waiting for it holds no GIL).
struct ScanLocalizer {
  ScanPipeline pipeline;
  std::mutex mu;
  const LocalizerConfig& config() const { return pipeline.config(); }
};

// An optional intensities array of the given shape: its data, or null for None (ValueError on a bad shape).
// `holder` keeps the array alive while the pointer is used.
const double* optional_intensities(const nb::object& intensities, std::initializer_list<long> shape, InArray& holder) {
  if (intensities.is_none()) return nullptr;
  holder = nb::cast<InArray>(intensities);
  check_shape(holder, "intensities", shape);
  return holder.data();
}

/// One scan's inputs from Python, checked (ValueError on a bad shape): the ranges (n,), optional
/// intensities (n,) and an optional prior pose (3,) with its covariance (3, 3). The pointers are null
/// where None was given; the object keeps the arrays they point into alive.
struct ScanInput {
  InArray intensity_holder;
  const double* intensities = nullptr;
  Pose2 p{};
  Cov3 P{};
  const Pose2* prior = nullptr;
  const Cov3* prior_cov = nullptr;

  ScanInput(const InArray& ranges, int n, const nb::object& inten, const nb::object& prior_obj,
            const nb::object& prior_cov_obj) {
    check_shape(ranges, "ranges", {n});
    intensities = optional_intensities(inten, {n}, intensity_holder);
    if (prior_obj.is_none()) return;
    const InArray pa = nb::cast<InArray>(prior_obj);
    check_shape(pa, "prior", {3});
    const InArray ca = nb::cast<InArray>(prior_cov_obj);
    check_shape(ca, "prior_cov", {3, 3});
    p = {pa.data()[0], pa.data()[1], pa.data()[2]};
    for (int i = 0; i < 9; ++i) P.m[i] = ca.data()[i];
    prior = &p;
    prior_cov = &P;
  }
  ScanInput(const ScanInput&) = delete;  // prior / prior_cov point into this object
  ScanInput& operator=(const ScanInput&) = delete;
};

nb::dict fix_dict(const ScanFix& f) {
  nb::dict d;
  d["x"] = f.estimate.pose.x;
  d["y"] = f.estimate.pose.y;
  d["theta"] = f.estimate.pose.theta;
  std::vector<double> cov(f.estimate.cov.m, f.estimate.cov.m + 9);
  d["cov"] = to_numpy(std::move(cov), {3, 3});
  d["status"] = static_cast<int>(f.status);
  d["source"] = static_cast<int>(f.source);
  d["n_detections"] = f.n_detections;
  d["n_beacons"] = f.n_beacons;
  d["n_hypotheses"] = f.n_hypotheses;
  d["cost"] = f.estimate.cost;
  return d;
}

/// The fix's terms (fix_terms.hpp) into d: variance_factor, residuals (chi2_rays, dof_rays, chi2_beacons,
/// dof_beacons) or None, skew (G (3, 2), dpose (3,), skew_cov (3, 3)) or None, pose_out (3,) and cov_out
/// (3, 3) the reported pose and covariance.
void put_fix_terms(nb::dict& d, const FixTerms& t) {
  d["variance_factor"] = t.variance_factor;
  if (t.has_residuals)
    d["residuals"] = nb::make_tuple(t.residuals.chi2_rays, t.residuals.dof_rays, t.residuals.chi2_beacons,
                                    t.residuals.dof_beacons);
  else
    d["residuals"] = nb::none();
  if (t.has_skew)
    d["skew"] = nb::make_tuple(to_numpy(std::vector<double>(t.skew.G, t.skew.G + 6), {3, 2}),
                               to_numpy(std::vector<double>(t.skew.dpose, t.skew.dpose + 3), {3}),
                               to_numpy(std::vector<double>(t.skew_cov, t.skew_cov + 9), {3, 3}));
  else
    d["skew"] = nb::none();
  d["motion_velocity"] = t.motion_fit ? nb::object(nb::make_tuple(t.motion_velocity[0], t.motion_velocity[1]))
                                      : nb::object(nb::none());
  d["pose_out"] = to_numpy(std::vector<double>{t.pose.x, t.pose.y, t.pose.theta}, {3});
  d["cov_out"] = to_numpy(std::vector<double>(t.cov.m, t.cov.m + 9), {3, 3});
}

}  // namespace

void bind_pipeline(nb::module_& m) {
  m.def(
      "fit_with_motion",
      [](const InArray& start, const InArray& obs, const InArray& times, const std::vector<int>& assignment,
         const InArray& beacon_xy, const InArray& mount, double time_increment, double s00, double s01, double s10,
         double s11, double var_av, double var_aw) -> nb::object {
        check_shape(start, "start", {3});
        check_shape(obs, "observations", {-1, 5});
        const size_t n = obs.shape(0);
        check_shape(times, "times", {static_cast<long>(n)});
        check_shape(beacon_xy, "beacon_xy", {-1, 2});
        check_shape(mount, "T_base_laser", {3});
        if (assignment.size() != n) throw nb::value_error("assignment: expected one beacon index per observation");
        std::vector<Observation> o(n);
        for (size_t i = 0; i < n; ++i) {
          const double* r = obs.data() + 5 * i;
          o[i].range = r[0];
          o[i].bearing = r[1];
          o[i].var_range = r[2];
          o[i].cov_range_bearing = r[3];
          o[i].var_bearing = r[4];
        }
        std::vector<Beacon> b(beacon_xy.shape(0));
        for (size_t j = 0; j < b.size(); ++j) {
          b[j].x = beacon_xy.data()[2 * j];
          b[j].y = beacon_xy.data()[2 * j + 1];
        }
        ScanMotion mo;
        mo.obs = o.data();
        mo.times = times.data();
        mo.n_obs = static_cast<int>(n);
        mo.time_increment = time_increment;
        mo.S_u[0] = s00;
        mo.S_u[1] = s01;
        mo.S_u[2] = s10;
        mo.S_u[3] = s11;
        mo.var_a[0] = var_av;
        mo.var_a[1] = var_aw;
        Pose2 X;
        double u[2], cost, C[9];
        if (!fit_with_motion(pose_from(start, "start"), assignment, b.data(), static_cast<int>(b.size()),
                             pose_from(mount, "T_base_laser"), mo, &X, u, &cost, C))
          return nb::none();
        return nb::make_tuple(to_numpy(std::vector<double>{X.x, X.y, X.theta}, {3}), nb::make_tuple(u[0], u[1]), cost,
                              to_numpy(std::vector<double>(C, C + 9), {3, 3}));
      },
      nb::arg("start"), nb::arg("observations"), nb::arg("times"), nb::arg("assignment"), nb::arg("beacon_xy"),
      nb::arg("T_base_laser"), nb::arg("time_increment"), nb::arg("s00"), nb::arg("s01"), nb::arg("s10"),
      nb::arg("s11"), nb::arg("var_av") = 0.0, nb::arg("var_aw") = 0.0,
      "The joint fit of a pose and the body velocity during the sweep (visibility.hpp fit_with_motion; u0 = 0):\n"
      "observations (n, 5) seen at times (n,) s after the stamp, assignment (n,) their beacon rows of beacon_xy\n"
      "(M, 2) (-1: unused), S_u = [[s00, s01], [s10, s11]] (0: u held at 0), var_av / var_aw the acceleration's\n"
      "prior variances (ScanMotion::var_a). (pose (3,), (v, omega), cost, marginal covariance of the pose (3, 3))\n"
      "or None when the fit cannot be done.");
  nb::class_<ScanLocalizer>(m, "ScanLocalizer",
                            "The single-scan pipeline with its working memory (beaconloc::localize_scan).")
      .def("__init__",
           [](ScanLocalizer* self, const nb::dict& lidar, const DetectorConfig& detector, const nb::dict& identify,
              const InArray& beacons, double prior_gate_chi2, int min_beacons) {
             new (self) ScanLocalizer{ScanPipeline(make_config(lidar, detector, identify, beacons, prior_gate_chi2, min_beacons))};
           },
           nb::arg("lidar"), nb::arg("detector"), nb::arg("identify"), nb::arg("beacons"),
           nb::arg("prior_gate_chi2") = 13.82, nb::arg("min_beacons") = 2,
           "lidar: dict n_rays, angle_min, angle_increment, range_min, range_max, mount_x, mount_y, mount_yaw;\n"
           "identify: dict of IdentifyConfig fields; beacons: (M, 4) [id, x, y, radius].")
      .def(
          "localize",
          [](ScanLocalizer& self, const InArray& ranges, nb::object intensities, nb::object prior,
             nb::object prior_cov, double time_increment, nb::object velocity, double s00, double s01, double s10,
             double s11) {
            const int n = self.config().lidar.n_rays;
            const ScanInput in(ranges, n, intensities, prior, prior_cov);
            const double* inten = in.intensities;
            const Pose2* pp = in.prior;
            const Cov3* PP = in.prior_cov;
            ScanMotion motion;
            motion.time_increment = time_increment;
            if (!velocity.is_none()) {
              const nb::tuple u = nb::cast<nb::tuple>(velocity);
              if (u.size() != 2) throw nb::value_error("velocity: expected (v, omega)");
              motion.u0[0] = nb::cast<double>(u[0]);
              motion.u0[1] = nb::cast<double>(u[1]);
            }
            motion.S_u[0] = s00;
            motion.S_u[1] = s01;
            motion.S_u[2] = s10;
            motion.S_u[3] = s11;
            ScanFix f;
            std::vector<Detection> dets;  // this call's, copied out of the workspace under the lock
            std::vector<int> assoc;
            {
              nb::gil_scoped_release release;
              std::lock_guard<std::mutex> lock(self.mu);
              f = self.pipeline.localize(ranges.data(), inten, pp, PP, &motion);
              const PipelineWorkspace& ws = self.pipeline.workspace();
              dets = ws.detections;
              assoc = ws.beacon_of_detection;
            }
            nb::dict d = fix_dict(f);
            d["detections"] = detection_columns(dets, nullptr);
            const size_t n_assoc = assoc.size();
            d["beacon_of_detection"] = to_numpy(std::move(assoc), {n_assoc});
            return d;
          },
          nb::arg("ranges"), nb::arg("intensities") = nb::none(), nb::arg("prior") = nb::none(),
          nb::arg("prior_cov") = nb::none(), nb::arg("time_increment") = 0.0, nb::arg("velocity") = nb::none(),
          nb::arg("s00") = 0.0, nb::arg("s01") = 0.0, nb::arg("s10") = 0.0, nb::arg("s11") = 0.0,
          "Localize one scan (raw ranges, any no-return encoding); the decision allows for the sweep's motion\n"
          "(time_increment s per ray, velocity None = (0, 0) or (v, omega), S_u = [[s00, s01], [s10, s11]]).\n"
          "Returns a dict: x, y, theta, cov (3,3),\n"
          "status (0 ok, 1 ambiguous, 2 no_fix), source (0 none, 1 prior, 2 global), n_detections, n_beacons,\n"
          "n_hypotheses, cost, detections (packed columns: detection_columns), beacon_of_detection (beacon index or -1).")
      .def(
          "localize_fix",
          [](ScanLocalizer& self, const InArray& ranges, nb::object intensities, nb::object prior,
             nb::object prior_cov, double time_increment, nb::object velocity, double s00, double s01, double s10,
             double s11, bool scale_covariance, double z_alpha, double prior_dof, double motion_fit_lr, double var_av,
             double var_aw) {
            const int n = self.config().lidar.n_rays;
            const ScanInput in(ranges, n, intensities, prior, prior_cov);
            const double* inten = in.intensities;
            const Pose2* pp = in.prior;
            const Cov3* PP = in.prior_cov;
            FixTermsOptions opt;
            opt.scale_covariance = scale_covariance;
            opt.z_alpha = z_alpha;
            opt.prior_dof = prior_dof;
            opt.motion_fit_lr = motion_fit_lr;
            opt.var_a[0] = var_av;
            opt.var_a[1] = var_aw;
            opt.time_increment = time_increment;
            opt.n_rays = n;
            if (!velocity.is_none()) {
              const nb::tuple u = nb::cast<nb::tuple>(velocity);
              if (u.size() != 2) throw nb::value_error("velocity: expected (v, omega)");
              opt.has_velocity = true;
              opt.velocity[0] = nb::cast<double>(u[0]);
              opt.velocity[1] = nb::cast<double>(u[1]);
            }
            opt.S_u[0] = s00;
            opt.S_u[1] = s01;
            opt.S_u[2] = s10;
            opt.S_u[3] = s11;
            ScanFix f;
            FixTerms terms;
            std::vector<Detection> dets;  // this call's, copied out of the workspace under the lock
            std::vector<int> assoc;
            {
              nb::gil_scoped_release release;
              std::lock_guard<std::mutex> lock(self.mu);
              ScanMotion motion;  // the decision allows for the sweep's motion as the fix's terms do
              motion.time_increment = time_increment;
              if (opt.has_velocity) {
                motion.u0[0] = opt.velocity[0];
                motion.u0[1] = opt.velocity[1];
              }
              for (int i = 0; i < 4; ++i) motion.S_u[i] = opt.S_u[i];
              f = self.pipeline.localize(ranges.data(), inten, pp, PP, &motion);
              const PipelineWorkspace& ws = self.pipeline.workspace();
              dets = ws.detections;
              assoc = ws.beacon_of_detection;
              if (f.status != FixStatus::no_fix)
                terms = fix_terms(f.estimate.pose, f.estimate.cov, dets.data(), assoc.data(),
                                  static_cast<int>(dets.size()), self.config().beacons, self.config().lidar.T_base_laser,
                                  opt);
            }
            nb::dict d = fix_dict(f);
            d["detections"] = detection_columns(dets, nullptr);
            const size_t n_assoc = assoc.size();
            d["beacon_of_detection"] = to_numpy(std::move(assoc), {n_assoc});
            if (f.status != FixStatus::no_fix) put_fix_terms(d, terms);
            return d;
          },
          nb::arg("ranges"), nb::arg("intensities").none(), nb::arg("prior").none(), nb::arg("prior_cov").none(),
          nb::arg("time_increment"), nb::arg("velocity").none(), nb::arg("s00"), nb::arg("s01"), nb::arg("s10"),
          nb::arg("s11"), nb::arg("scale_covariance"), nb::arg("z_alpha"), nb::arg("prior_dof"),
          nb::arg("motion_fit_lr") = FixTermsOptions{}.motion_fit_lr, nb::arg("var_av") = 0.0, nb::arg("var_aw") = 0.0,
          "localize and the fix's a posteriori terms (fix_terms.hpp) in one call: velocity None or a (v, omega)\n"
          "tuple, S_u = [[s00, s01], [s10, s11]]; z_alpha the normal quantile of the variance tests; motion_fit_lr\n"
          "the likelihood-ratio bound of the joint pose-velocity fit with no velocity (negative: never), var_av /\n"
          "var_aw its prior variances of the body acceleration (ScanMotion::var_a). The dict of\n"
          "localize plus, unless no_fix: variance_factor, residuals (4-tuple or None), skew ((G (3, 2), dpose (3,),\n"
          "skew_cov (3, 3)) or None), motion_velocity ((v, omega) of the joint fit when it replaced the still one,\n"
          "else None), pose_out (3,) and cov_out (3, 3): the pose and covariance to report.")
      .def(
          "global_hypotheses",
          [](ScanLocalizer& self, const InArray& ranges, const InArray& obs, nb::object intensities) {
            const int n = self.config().lidar.n_rays;
            check_shape(ranges, "ranges", {n});
            InArray inten_arr;
            const double* inten = optional_intensities(intensities, {n}, inten_arr);
            check_shape(obs, "observations", {-1, 5});
            std::vector<Observation> o(obs.shape(0));
            for (size_t i = 0; i < o.size(); ++i) {
              const double* r = obs.data() + 5 * i;
              o[i].range = r[0];
              o[i].bearing = r[1];
              o[i].var_range = r[2];
              o[i].cov_range_bearing = r[3];
              o[i].var_bearing = r[4];
            }
            std::vector<Hypothesis> hyps;
            {
              nb::gil_scoped_release release;
              std::lock_guard<std::mutex> lock(self.mu);
              hyps = self.pipeline.global_hypotheses(ranges.data(), inten, o.data(), static_cast<int>(o.size()));
            }
            nb::list out;
            for (const Hypothesis& h : hyps) {
              nb::dict d;
              std::vector<double> pose = {h.estimate.pose.x, h.estimate.pose.y, h.estimate.pose.theta};
              std::vector<double> cov(h.estimate.cov.m, h.estimate.cov.m + 9);
              std::vector<int> assign(h.beacon_of_obs);
              const size_t k = assign.size();
              d["pose"] = to_numpy(std::move(pose), {3});
              d["cov"] = to_numpy(std::move(cov), {3, 3});
              d["beacon_of_obs"] = to_numpy(std::move(assign), {k});
              d["n_matched"] = h.n_matched;
              d["n_missed"] = h.n_missed;
              d["cost"] = h.estimate.cost;
              d["weak"] = h.weak;
              out.append(d);
            }
            return out;
          },
          nb::arg("ranges"), nb::arg("observations"), nb::arg("intensities") = nb::none(),
          "Global hypotheses of given observations (N, 5) [range, bearing, var_range, cov_rb, var_bearing]\n"
          "of a scan, re-scored with the scan's own ranges; a list of dicts, best first.")
      .def(
          "localize_batch",
          [](ScanLocalizer& self, const InArray& ranges, nb::object intensities) {
            const int n = self.config().lidar.n_rays;
            check_shape(ranges, "ranges", {-1, n});
            const size_t N = ranges.shape(0);
            InArray inten_arr;
            const double* inten = optional_intensities(intensities, {static_cast<long>(N), n}, inten_arr);
            std::vector<ScanFix> fixes(N);
            {
              nb::gil_scoped_release release;
              localize_batch(ranges.data(), inten, static_cast<int>(N), self.config(), fixes.data());
            }
            std::vector<double> pose(3 * N), cov(9 * N);
            std::vector<int> status(N), nb_(N), nh(N), nd(N);
            for (size_t k = 0; k < N; ++k) {
              pose[3 * k] = fixes[k].estimate.pose.x;
              pose[3 * k + 1] = fixes[k].estimate.pose.y;
              pose[3 * k + 2] = fixes[k].estimate.pose.theta;
              for (int i = 0; i < 9; ++i) cov[9 * k + i] = fixes[k].estimate.cov.m[i];
              status[k] = static_cast<int>(fixes[k].status);
              nb_[k] = fixes[k].n_beacons;
              nh[k] = fixes[k].n_hypotheses;
              nd[k] = fixes[k].n_detections;
            }
            nb::dict d;
            d["pose"] = to_numpy(std::move(pose), {N, 3});
            d["cov"] = to_numpy(std::move(cov), {N, 3, 3});
            d["status"] = to_numpy(std::move(status), {N});
            d["n_beacons"] = to_numpy(std::move(nb_), {N});
            d["n_hypotheses"] = to_numpy(std::move(nh), {N});
            d["n_detections"] = to_numpy(std::move(nd), {N});
            return d;
          },
          nb::arg("ranges"), nb::arg("intensities") = nb::none(),
          "Localize many scans (N, n_rays) independently, with no prior (global identification each).");
}
