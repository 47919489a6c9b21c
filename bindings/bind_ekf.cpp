// Bindings of the ekf stage: EKF, chi-square gates, gated joint association, scan deskew.
// numpy in and out; arrays are float64 C-contiguous. Observation rows are
//   [range, bearing, var_range, cov_range_bearing, var_bearing]  (NaN range / bearing = not measured).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/tuple.h>

#include <cstring>
#include <stdexcept>
#include <string>
#include <vector>

#include "beaconloc/associate.hpp"
#include "beaconloc/deskew.hpp"
#include "beaconloc/ekf.hpp"

namespace nb = nanobind;
using namespace beaconloc;

namespace {
using In1 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using In2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using In3 = nb::ndarray<const double, nb::ndim<3>, nb::c_contig, nb::device::cpu>;

template <class T>
struct Out {
  T* data;
  nb::ndarray<nb::numpy, T> array;
};

template <class T>
Out<T> make_out(std::initializer_list<size_t> shape, T fill) {
  size_t total = 1;
  for (size_t s : shape) total *= s;
  T* data = new T[total > 0 ? total : 1];
  for (size_t i = 0; i < total; ++i) data[i] = fill;
  nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
  return {data, nb::ndarray<nb::numpy, T>(data, shape, owner)};
}

void need(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

Pose2 pose_of(const In1& a, const char* name) {
  need(a.shape(0) == 3, std::string(name) + " must have shape (3,) = (x, y, theta)");
  return {a(0), a(1), a(2)};
}

Cov3 cov_of(const In2& a, const char* name) {
  need(a.shape(0) == 3 && a.shape(1) == 3, std::string(name) + " must have shape (3, 3)");
  Cov3 P;
  std::memcpy(P.m, a.data(), 9 * sizeof(double));
  return P;
}

Observation obs_of(const double* row) {
  Observation o;
  o.range = row[0];
  o.bearing = row[1];
  o.var_range = row[2];
  o.cov_range_bearing = row[3];
  o.var_bearing = row[4];
  return o;
}

std::vector<Observation> obs_rows(const In2& a) {
  need(a.shape(1) == 5, "observations must have shape (n, 5): range, bearing, var_range, cov_range_bearing, var_bearing");
  std::vector<Observation> v(a.shape(0));
  for (size_t i = 0; i < v.size(); ++i) v[i] = obs_of(a.data() + 5 * i);
  return v;
}

nb::ndarray<nb::numpy, double> pose_array(const Pose2& p) {
  Out<double> o = make_out<double>({3}, 0.0);
  o.data[0] = p.x;
  o.data[1] = p.y;
  o.data[2] = p.theta;
  return o.array;
}

nb::ndarray<nb::numpy, double> cov_array(const Cov3& P) {
  Out<double> o = make_out<double>({3, 3}, 0.0);
  std::memcpy(o.data, P.m, 9 * sizeof(double));
  return o.array;
}
}  // namespace

void bind_ekf(nb::module_& m) {
  m.def("chi2_survival", &chi2_survival, nb::arg("dof"), nb::arg("x"), "P[X > x] for X ~ chi2(dof).");
  m.def("chi2_quantile_upper", &chi2_quantile_upper, nb::arg("dof"), nb::arg("tail"),
        "The x with P[X > x] = tail for X ~ chi2(dof).");
  m.def(
      "gate_threshold",
      [](double gate_chi2, int dof) { return ChiSquareGate(gate_chi2).threshold(dof); }, nb::arg("gate_chi2"),
      nb::arg("dof"), "Gate for dof degrees of freedom at the tail of the 2-dof threshold gate_chi2.");

  m.def(
      "predict_observations",
      [](In1 pose, In1 mount, In2 landmarks) {
        const Pose2 x = pose_of(pose, "T_map_base"), l = pose_of(mount, "T_base_laser");
        need(landmarks.shape(1) == 2, "landmarks must have shape (n, 2)");
        const size_t n = landmarks.shape(0);
        Out<double> z = make_out<double>({n, 2}, 0.0), H = make_out<double>({n, 2, 3}, 0.0);
        for (size_t i = 0; i < n; ++i) {
          const PredictedObservation p = predict_observation(x, l, {landmarks(i, 0), landmarks(i, 1)});
          z.data[2 * i] = p.range;
          z.data[2 * i + 1] = p.bearing;
          std::memcpy(H.data + 6 * i, p.H_range, 3 * sizeof(double));
          std::memcpy(H.data + 6 * i + 3, p.H_bearing, 3 * sizeof(double));
        }
        return nb::make_tuple(z.array, H.array);
      },
      nb::arg("T_map_base"), nb::arg("T_base_laser"), nb::arg("landmarks"),
      "Predicted (range, bearing) (n, 2) of beacon centres and the Jacobians (n, 2, 3).");

  nb::class_<Ekf>(m, "Ekf", "EKF on T_map_base = (x, y, theta); see beaconloc/ekf.hpp.")
      .def("__init__",
           [](Ekf* self, In1 pose, In2 cov) { new (self) Ekf(pose_of(pose, "pose"), cov_of(cov, "cov")); },
           nb::arg("pose"), nb::arg("cov"))
      .def(
          "reset", [](Ekf& e, In1 pose, In2 cov) { e.reset(pose_of(pose, "pose"), cov_of(cov, "cov")); },
          nb::arg("pose"), nb::arg("cov"))
      .def_prop_ro("pose", [](const Ekf& e) { return pose_array(e.pose()); }, nb::rv_policy::move)
      .def_prop_ro("cov", [](const Ekf& e) { return cov_array(e.cov()); }, nb::rv_policy::move)
      .def(
          "predict_arcs",
          [](Ekf& e, double dl, double dr, double b, double kl, double kr, double floor) {
            return e.predict_arcs(dl, dr, b, {kl, kr, floor});
          },
          nb::arg("d_left"), nb::arg("d_right"), nb::arg("wheel_base"), nb::arg("k_left"), nb::arg("k_right"),
          nb::arg("var_floor") = 0.0, "Odometry step; False (state unchanged) for non-finite arcs.")
      .def(
          "predict_velocity",
          [](Ekf& e, double v, double w, double dt, double sv, double sw) {
            return e.predict_velocity(v, w, dt, {sv, sw});
          },
          nb::arg("v"), nb::arg("omega"), nb::arg("dt"), nb::arg("sigma_v"), nb::arg("sigma_omega"),
          "Velocity step; False (state unchanged) for non-finite input or dt < 0.")
      .def(
          "update",
          [](Ekf& e, In2 obs, In2 landmarks, In1 mount, double gate) {
            const std::vector<Observation> o = obs_rows(obs);
            need(landmarks.shape(1) == 2 && landmarks.shape(0) == o.size(),
                 "landmarks must have shape (n, 2), one per observation");
            const Pose2 l = pose_of(mount, "T_base_laser");
            const size_t n = o.size();
            std::vector<Vec2> lm(n);
            for (size_t i = 0; i < n; ++i) lm[i] = {landmarks(i, 0), landmarks(i, 1)};
            Out<double> nis = make_out<double>({n}, 0.0);
            Out<std::int8_t> st = make_out<std::int8_t>({n}, 0);
            const int used = e.update(o.data(), lm.data(), static_cast<int>(n), l, gate, nis.data,
                                      reinterpret_cast<ObsStatus*>(st.data));
            return nb::make_tuple(used, nis.array, st.array);
          },
          nb::arg("observations"), nb::arg("landmarks"), nb::arg("T_base_laser"), nb::arg("gate_chi2"),
          "Gated joint update. Returns (n_used, nis (n,), status (n,) int8: 0 used, 1 gated, 2 invalid, 3 unassociated).")
      .def(
          "run_arcs",
          [](Ekf& e, In2 arcs, In3 obs, In3 landmarks, double b, double kl, double kr, double floor, In1 mount,
             double gate) {
            need(arcs.shape(1) == 2, "arcs must have shape (K, 2) = (d_left, d_right) per step");
            const size_t K = arcs.shape(0);
            need(obs.shape(0) == K && obs.shape(2) == 5, "observations must have shape (K, M, 5)");
            const size_t M = obs.shape(1);
            need(landmarks.shape(0) == K && landmarks.shape(1) == M && landmarks.shape(2) == 2,
                 "landmarks must have shape (K, M, 2)");
            const Pose2 l = pose_of(mount, "T_base_laser");
            const OdometryNoise noise{kl, kr, floor};
            Out<double> poses = make_out<double>({K, 3}, 0.0), covs = make_out<double>({K, 3, 3}, 0.0);
            Out<double> nis = make_out<double>({K, M}, 0.0);
            Out<std::int8_t> st = make_out<std::int8_t>({K, M}, 0);
            Out<bool> pred_ok = make_out<bool>({K}, false);
            std::vector<Observation> o(M);
            std::vector<Vec2> lm(M);
            {
              // with the GIL held: the filter's state is shared with every other Python thread, and
              // its other methods run under the GIL
              for (size_t k = 0; k < K; ++k) {
                pred_ok.data[k] = e.predict_arcs(arcs(k, 0), arcs(k, 1), b, noise);
                for (size_t j = 0; j < M; ++j) {
                  o[j] = obs_of(obs.data() + (k * M + j) * 5);
                  lm[j] = {landmarks(k, j, 0), landmarks(k, j, 1)};
                }
                e.update(o.data(), lm.data(), static_cast<int>(M), l, gate, nis.data + k * M,
                         reinterpret_cast<ObsStatus*>(st.data + k * M));
                poses.data[3 * k] = e.pose().x;
                poses.data[3 * k + 1] = e.pose().y;
                poses.data[3 * k + 2] = e.pose().theta;
                std::memcpy(covs.data + 9 * k, e.cov().m, 9 * sizeof(double));
              }
            }
            return nb::make_tuple(poses.array, covs.array, nis.array, st.array, pred_ok.array);
          },
          nb::arg("arcs"), nb::arg("observations"), nb::arg("landmarks"), nb::arg("wheel_base"), nb::arg("k_left"),
          nb::arg("k_right"), nb::arg("var_floor"), nb::arg("T_base_laser"), nb::arg("gate_chi2"),
          "Batch: per step k, predict_arcs(arcs[k]) then update(observations[k], landmarks[k]) (rows with a NaN "
          "landmark are padding). Returns (poses (K,3), covs (K,3,3), nis (K,M), status (K,M), predict_ok (K,)).");

  m.def(
      "predict_track",
      [](nb::list ekfs, In1 t, In1 x, In1 y, In1 th, double t0, double t1, double wheel_base, double k_left,
         double k_right, double var_floor, double systematic, double q_p, double q_th, double max_gap,
         double max_speed, double max_omega) {
        const size_t mm = t.shape(0);
        need(x.shape(0) == mm && y.shape(0) == mm && th.shape(0) == mm, "t, x, y and theta must have the same length");
        need(mm >= 2, "the odometry track needs at least two samples");
        std::vector<Ekf*> filters;
        for (nb::handle h : ekfs) filters.push_back(&nb::cast<Ekf&>(h));
        SegmentModel md;
        md.wheel_base = wheel_base;
        md.wheel = {k_left, k_right, var_floor};
        md.systematic = systematic;
        md.random_walk_position = q_p;
        md.random_walk_heading = q_th;
        md.max_gap = max_gap;
        md.max_speed = max_speed;
        md.max_omega = max_omega;
        std::vector<OdometrySegment> seg;
        int jumps = 0;
        {
          // with the GIL held: the filters are Python objects that other threads may use
          odometry_segments(t.data(), x.data(), y.data(), th.data(), static_cast<int>(mm), t0, t1, seg);
          for (size_t i = 0; i < filters.size(); ++i) {
            const int j = predict_segments(*filters[i], seg.data(), static_cast<int>(seg.size()), md);
            if (i == 0) jumps = j;
          }
        }
        return nb::make_tuple(jumps, static_cast<int>(seg.size()));
      },
      nb::arg("ekfs"), nb::arg("t"), nb::arg("x"), nb::arg("y"), nb::arg("theta"), nb::arg("t0"), nb::arg("t1"),
      nb::arg("wheel_base"), nb::arg("k_left"), nb::arg("k_right"), nb::arg("var_floor"), nb::arg("systematic"),
      nb::arg("random_walk_position"), nb::arg("random_walk_heading"), nb::arg("max_gap"), nb::arg("max_speed"),
      nb::arg("max_omega"),
      "The tracker's odometry prediction of every Ekf in `ekfs` from t0 to t1 along the pose track (ekf.hpp "
      "odometry_segments + predict_segments). Returns (jumps, segments): the segments not applied as jumps "
      "(counted once, not per filter) and the number of segments.");
  m.def(
      "odometry_segments",
      [](In1 t, In1 x, In1 y, In1 th, double t0, double t1) {
        const size_t mm = t.shape(0);
        need(x.shape(0) == mm && y.shape(0) == mm && th.shape(0) == mm, "t, x, y and theta must have the same length");
        need(mm >= 2, "the odometry track needs at least two samples");
        std::vector<OdometrySegment> seg;
        odometry_segments(t.data(), x.data(), y.data(), th.data(), static_cast<int>(mm), t0, t1, seg);
        Out<double> o = make_out<double>({seg.size(), 5}, 0.0);
        for (size_t i = 0; i < seg.size(); ++i) {
          double* r = o.data + 5 * i;
          r[0] = seg[i].dt;
          r[1] = seg[i].dx;
          r[2] = seg[i].dy;
          r[3] = seg[i].dtheta;
          r[4] = seg[i].spacing;
        }
        return o.array;
      },
      nb::arg("t"), nb::arg("x"), nb::arg("y"), nb::arg("theta"), nb::arg("t0"), nb::arg("t1"),
      "The odometry segments between t0 and t1: (K, 5) rows (dt, dx, dy, dtheta, spacing).");
  m.def(
      "add_random_walk",
      [](Ekf& e, double q_p, double q_th, double dt) { add_random_walk(e, q_p, q_th, dt); }, nb::arg("ekf"),
      nb::arg("random_walk_position"), nb::arg("random_walk_heading"), nb::arg("dt"),
      "P <- P + diag(q_p^2 dt, q_p^2 dt, q_th^2 dt).");

  m.def(
      "associate_gated",
      [](In2 obs, In2 beacons, In1 pose, In2 cov, In1 mount, double gate, long max_nodes, int max_passes) {
        const std::vector<Observation> o = obs_rows(obs);
        need(beacons.shape(1) == 2, "beacons must have shape (m, 2) = (x, y) per beacon");
        std::vector<Beacon> b(beacons.shape(0));
        for (size_t j = 0; j < b.size(); ++j) b[j] = {static_cast<int>(j), beacons(j, 0), beacons(j, 1), 0.0};
        AssociateOptions opt;
        opt.gate_chi2 = gate;
        opt.max_nodes = max_nodes;
        opt.max_passes = max_passes;
        const AssociationResult r =
            associate_jcbb(o.data(), static_cast<int>(o.size()), b.data(), static_cast<int>(b.size()),
                           pose_of(pose, "T_map_base"), cov_of(cov, "cov"), pose_of(mount, "T_base_laser"), opt);
        const size_t n = o.size();
        Out<std::int64_t> idx = make_out<std::int64_t>({n}, -1);
        Out<double> nis = make_out<double>({n}, 0.0);
        for (size_t i = 0; i < n; ++i) {
          idx.data[i] = r.beacon[i];
          nis.data[i] = r.nis[i];
        }
        return nb::make_tuple(idx.array, nis.array, r.joint_nis, r.dof, r.nodes, r.budget_exhausted);
      },
      nb::arg("observations"), nb::arg("beacons"), nb::arg("T_map_base"), nb::arg("cov"), nb::arg("T_base_laser"),
      nb::arg("gate_chi2"), nb::arg("max_nodes") = 200000, nb::arg("max_passes") = 4,
      "JCBB association. Returns (beacon index (n,) int64 or -1, nis (n,), joint_nis, dof, nodes, budget_exhausted).");

  m.def(
      "deskew_scan",
      [](In1 ranges, In1 angles, In1 times, double v, double w, In1 mount) {
        const size_t n = ranges.shape(0);
        need(angles.shape(0) == n && times.shape(0) == n, "ranges, angles and times must have the same length");
        Out<double> r = make_out<double>({n}, 0.0), a = make_out<double>({n}, 0.0);
        deskew_scan(ranges.data(), angles.data(), times.data(), static_cast<int>(n), v, w,
                    pose_of(mount, "T_base_laser"), r.data, a.data);
        return nb::make_tuple(r.array, a.array);
      },
      nb::arg("ranges"), nb::arg("angles"), nb::arg("times"), nb::arg("v"), nb::arg("omega"), nb::arg("T_base_laser"),
      "Deskew a scan with constant body velocities; returns (ranges, angles) in the stamp laser frame.");
  m.def(
      "deskew_scan_poses",
      [](In1 ranges, In1 angles, In2 poses, In1 mount) {
        const size_t n = ranges.shape(0);
        need(angles.shape(0) == n, "ranges and angles must have the same length");
        need(poses.shape(0) == n && poses.shape(1) == 3, "poses must have shape (n, 3): T_basestamp_baseray per ray");
        std::vector<Pose2> T(n);
        for (size_t i = 0; i < n; ++i) T[i] = {poses(i, 0), poses(i, 1), poses(i, 2)};
        Out<double> r = make_out<double>({n}, 0.0), a = make_out<double>({n}, 0.0);
        deskew_scan_poses(ranges.data(), angles.data(), static_cast<int>(n), T.data(), pose_of(mount, "T_base_laser"),
                          r.data, a.data);
        return nb::make_tuple(r.array, a.array);
      },
      nb::arg("ranges"), nb::arg("angles"), nb::arg("poses"), nb::arg("T_base_laser"),
      "Deskew a scan with per-ray base poses relative to the stamp pose.");
  m.def(
      "constant_velocity_poses",
      [](double v, double w, In1 times) {
        const size_t n = times.shape(0);
        Out<double> P = make_out<double>({n, 3}, 0.0);
        for (size_t i = 0; i < n; ++i) {
          const Pose2 T = constant_velocity_pose(v, w, times(i));
          P.data[3 * i] = T.x;
          P.data[3 * i + 1] = T.y;
          P.data[3 * i + 2] = T.theta;
        }
        return P.array;
      },
      nb::arg("v"), nb::arg("omega"), nb::arg("times"), "constant_velocity_pose for many times: (n, 3).");
  m.def(
      "deskew_observations",
      [](In2 obs, In2 poses, In1 mount) {
        std::vector<Observation> o = obs_rows(obs);
        const size_t n = o.size();
        need(poses.shape(0) == n && poses.shape(1) == 3, "poses must have shape (n, 3): T_basestamp_baseobs");
        const Pose2 l = pose_of(mount, "T_base_laser");
        Out<double> out = make_out<double>({n, 5}, 0.0);
        Out<bool> moved = make_out<bool>({n}, false);
        for (size_t i = 0; i < n; ++i) {
          moved.data[i] = deskew_observation(&o[i], {poses(i, 0), poses(i, 1), poses(i, 2)}, l);
          double* row = out.data + 5 * i;
          row[0] = o[i].range;
          row[1] = o[i].bearing;
          row[2] = o[i].var_range;
          row[3] = o[i].cov_range_bearing;
          row[4] = o[i].var_bearing;
        }
        return nb::make_tuple(out.array, moved.array);
      },
      nb::arg("observations"), nb::arg("poses"), nb::arg("T_base_laser"),
      "Move range+bearing observations into the stamp laser frame; returns (observations (n, 5), moved (n,)).");
  m.def(
      "constant_velocity_pose",
      [](double v, double w, double t) { return pose_array(constant_velocity_pose(v, w, t)); }, nb::arg("v"),
      nb::arg("omega"), nb::arg("t"), "Base pose after t s at constant (v, omega), relative to the start.");
}
