// Bindings of the tracker's per-scan maths (tracker_step.hpp): Tracker.detect's deskew of one scan on the
// odometry track, and one hypothesis's inflate -> associate -> update -> condition -> miss count. numpy in and
// out (float64, C-contiguous; beaconloc.pipeline.tracker shapes its arrays first, and these check them again).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "beaconloc/deskew.hpp"
#include "beaconloc/detect.hpp"
#include "beaconloc/ekf.hpp"
#include "beaconloc/tracker_step.hpp"
#include "array_common.hpp"

namespace nb = nanobind;
using namespace beaconloc;
using namespace beaconloc_bind;

namespace {
Pose2 pose3(const In1& a, const char* name) {
  need(a.shape(0) == 3, std::string(name) + " must have shape (3,) = (x, y, theta)");
  return {a(0), a(1), a(2)};
}

std::vector<Observation> rows_of(const In2& a) {
  need(a.shape(1) == 5, "observations must have shape (n, 5): range, bearing, var_range, cov_range_bearing, var_bearing");
  std::vector<Observation> v(a.shape(0));
  for (size_t i = 0; i < v.size(); ++i) {
    const double* r = a.data() + 5 * i;
    v[i].range = r[0];
    v[i].bearing = r[1];
    v[i].var_range = r[2];
    v[i].cov_range_bearing = r[3];
    v[i].var_bearing = r[4];
  }
  return v;
}

nb::ndarray<nb::numpy, double> rows_array(const std::vector<Observation>& o) {
  std::vector<double> out(5 * o.size());
  for (size_t i = 0; i < o.size(); ++i) {
    double* r = out.data() + 5 * i;
    r[0] = o[i].range;
    r[1] = o[i].bearing;
    r[2] = o[i].var_range;
    r[3] = o[i].cov_range_bearing;
    r[4] = o[i].var_bearing;
  }
  return owned(std::move(out), {o.size(), 5});
}

/// T_odom_base(stamp)^-1 T_odom_base(stamp + dt[i]) scaled by (k_d, k_d k_th, k_th) when a scale is not 1.
std::vector<Pose2> relative_scaled(const In1& t, const In1& x, const In1& y, const In1& th, double stamp,
                                   const double* dt, size_t n, double kd, double kt) {
  std::vector<double> q(n);
  for (size_t i = 0; i < n; ++i) q[i] = stamp + dt[i];
  std::vector<Pose2> P(n);
  relative_pose_track(t.data(), x.data(), y.data(), th.data(), static_cast<int>(t.shape(0)), stamp, q.data(),
                      static_cast<int>(n), P.data());
  if (kd != 1.0 || kt != 1.0) {
    const double ky = kd * kt;
    for (Pose2& p : P) p = {p.x * kd, p.y * ky, p.theta * kt};
  }
  return P;
}
}  // namespace

void bind_tracker(nb::module_& m) {
  m.def(
      "tracker_deskew",
      [](In1 ranges, std::optional<In1> intensities, double angle_min, double angle_increment, In1 ray_times,
         In1 t, In1 x, In1 y, In1 th, double stamp, double kd, double kt, In2 obs, In1 time_offset,
         InI first_ray, InI last_ray, In1 mount, const DetectorConfig& config, bool refit, double wheel_base,
         double k_left, double k_right, double systematic) {
        const size_t n = ranges.shape(0);
        need(n >= 1 && ray_times.shape(0) == n, "ranges and ray_times must have the same length >= 1");
        if (intensities) need(intensities->shape(0) == n, "intensities must have one value per ray");
        track_size(t, x, y, th);
        std::vector<Observation> o = rows_of(obs);
        const size_t k = o.size();
        need(time_offset.shape(0) == k && first_ray.shape(0) == k && last_ray.shape(0) == k,
             "time_offset, first_ray and last_ray must have one value per observation");
        need(std::isfinite(angle_min) && std::isfinite(angle_increment) && angle_increment != 0,
             "angle_min and angle_increment must be finite, the increment non-zero");
        const Pose2 l = pose3(mount, "T_base_laser");
        const std::vector<Pose2> rel_obs = relative_scaled(t, x, y, th, stamp, time_offset.data(), k, kd, kt);
        const std::vector<Pose2> rel_rays = relative_scaled(t, x, y, th, stamp, ray_times.data(), n, kd, kt);
        std::vector<int> first(k), last(k);
        for (size_t j = 0; j < k; ++j) {
          first[j] = first_ray(j);
          last[j] = last_ray(j);
        }
        double shared[2] = {0.0, 0.0};
        deskew_detections(ranges.data(), intensities ? intensities->data() : nullptr, static_cast<int>(n), angle_min,
                          angle_increment, refit ? rel_rays.data() : nullptr, l, config, first.data(), last.data(),
                          rel_obs.data(), o.data(), static_cast<int>(k), {wheel_base, k_left, k_right, systematic},
                          shared);
        return nb::make_tuple(rows_array(o), poses_array(rel_rays), shared[0], shared[1]);
      },
      nb::arg("ranges"), nb::arg("intensities").none(), nb::arg("angle_min"), nb::arg("angle_increment"),
      nb::arg("ray_times"), nb::arg("t"), nb::arg("x"), nb::arg("y"), nb::arg("theta"), nb::arg("stamp"),
      nb::arg("k_d"), nb::arg("k_th"), nb::arg("observations"), nb::arg("time_offset"), nb::arg("first_ray"),
      nb::arg("last_ray"), nb::arg("T_base_laser"), nb::arg("config"), nb::arg("refit"), nb::arg("wheel_base"),
      nb::arg("k_left"), nb::arg("k_right"), nb::arg("systematic"),
      "Tracker.detect's deskew on the odometry track (tracker_step.hpp deskew_detections): the rays' and the "
      "detections' relative poses (relative_pose_track at stamp + ray_times / time_offset, scaled by k_d, k_th), "
      "each row moved, refitted (refit: with intensities as given) and given the deskew error. Returns "
      "(observations (k, 5), rel_rays (n, 3), qt, qth).");

  m.def(
      "tracker_predict",
      [](nb::list ekfs, In1 t, In1 x, In1 y, In1 th, double t0, double t1, double wheel_base, double k_left,
         double k_right, double var_floor, double q_p, double q_th, double max_gap, double max_speed,
         double max_omega, double systematic, double k_d, double k_th, double var_k_d, double var_k_th) {
        const int mm = track_size(t, x, y, th, 2);
        std::vector<Ekf*> filters;
        for (nb::handle h : ekfs) filters.push_back(&nb::cast<Ekf&>(h));
        IntervalModel md;
        md.segments.wheel_base = wheel_base;
        md.segments.wheel = {k_left, k_right, var_floor};
        md.segments.random_walk_position = q_p;
        md.segments.random_walk_heading = q_th;
        md.segments.max_gap = max_gap;
        md.segments.max_speed = max_speed;
        md.segments.max_omega = max_omega;
        md.systematic = systematic;
        md.k_d = k_d;
        md.k_th = k_th;
        md.var_k_d = var_k_d;
        md.var_k_th = var_k_th;
        Pose2 odom{};
        bool have = false;
        // with the GIL held: the filters are Python objects that other threads may use
        const int jumps = predict_interval(filters.data(), static_cast<int>(filters.size()), t.data(), x.data(),
                                           y.data(), th.data(), mm, t0, t1, md, &odom, &have);
        if (!have) return nb::make_tuple(jumps, nb::none());
        return nb::make_tuple(jumps, nb::make_tuple(odom.x, odom.y, odom.theta));
      },
      nb::arg("ekfs"), nb::arg("t"), nb::arg("x"), nb::arg("y"), nb::arg("theta"), nb::arg("t0"), nb::arg("t1"),
      nb::arg("wheel_base"), nb::arg("k_left"), nb::arg("k_right"), nb::arg("var_floor"),
      nb::arg("random_walk_position"), nb::arg("random_walk_heading"), nb::arg("max_gap"), nb::arg("max_speed"),
      nb::arg("max_omega"), nb::arg("systematic"), nb::arg("k_d"), nb::arg("k_th"), nb::arg("var_k_d"),
      nb::arg("var_k_th"),
      "The tracker's prediction of every Ekf over one scan interval (tracker_step.hpp predict_interval). "
      "Returns (jumps, the track's pose (x, y, theta) at t1 when Q_sys applied, else None).");

  m.def(
      "tracker_step_hypothesis",
      [](Ekf& e, In2 obs, In2 beacons, In1 mount, double gate, bool has_q, double qt, double qth,
         bool check_contradiction, double range_lo, double range_hi, bool full_circle, double bearing_lo,
         double bearing_hi) {
        const std::vector<Observation> o = rows_of(obs);
        need(beacons.shape(1) == 2, "beacons must have shape (m, 2) = (x, y) per beacon");
        need(gate > 0, "gate must be a chi-square threshold > 0");
        const size_t nb_ = beacons.shape(0), n = o.size();
        std::vector<Vec2> b(nb_);
        for (size_t j = 0; j < nb_; ++j) b[j] = {beacons(j, 0), beacons(j, 1)};
        const ViewModel view{range_lo, range_hi, full_circle, bearing_lo, bearing_hi};
        const HypothesisScan r = step_hypothesis(e, o.data(), static_cast<int>(n), b.data(), static_cast<int>(nb_),
                                                 pose3(mount, "T_base_laser"), gate, has_q, qt, qth,
                                                 check_contradiction, view);
        if (r.contradicted) {
          std::vector<double> px{r.prior_x.x, r.prior_x.y, r.prior_x.theta};
          std::vector<double> pP(r.prior_P.m, r.prior_P.m + 9);
          return nb::make_tuple(true, r.n_paired, owned(std::move(px), {3}), owned(std::move(pP), {3, 3}));
        }
        std::vector<double> lm(2 * n);
        std::vector<std::uint8_t> used(n);
        nb::list nis_used, seen;
        for (size_t i = 0; i < n; ++i) {
          lm[2 * i] = r.landmarks[i].x;
          lm[2 * i + 1] = r.landmarks[i].y;
          used[i] = r.status[i] == ObsStatus::used;
          if (used[i]) {
            nis_used.append(r.nis[i]);
            if (r.beacon[i] >= 0) seen.append(r.beacon[i]);
          }
        }
        auto* heap = new std::vector<std::uint8_t>(std::move(used));
        if (heap->empty()) heap->resize(1);
        nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<std::uint8_t>*>(p); });
        nb::ndarray<nb::numpy, bool> used_arr(reinterpret_cast<bool*>(heap->data()), {n}, owner);
        return nb::make_tuple(false, r.n_paired, r.n_used, r.used_nis_sum, r.n_missed, owned(std::move(lm), {n, 2}),
                              used_arr, nis_used, seen);
      },
      nb::arg("ekf"), nb::arg("observations"), nb::arg("beacons"), nb::arg("T_base_laser"), nb::arg("gate_chi2"),
      nb::arg("has_q"), nb::arg("qt"), nb::arg("qth"), nb::arg("check_contradiction"), nb::arg("range_lo"),
      nb::arg("range_hi"), nb::arg("full_circle"), nb::arg("bearing_lo"), nb::arg("bearing_hi"),
      "One hypothesis's scan (tracker_step.hpp step_hypothesis). Returns (True, n_paired, prior pose (3,), prior "
      "cov (3, 3)) when contradicted (the filter left inflated), else (False, n_paired, n_used, used_nis_sum, "
      "n_missed, landmarks (n, 2), used (n,) bool, the used NIS [floats], the used beacons [ints]).");
}
