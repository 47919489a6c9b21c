// Bindings of the solve stage: batch forms (many problems per call, loop in C++, GIL released).
// Observation arrays are (P, N, 5) rows [range, bearing, var_range, cov_range_bearing, var_bearing]
// (NaN range = bearing only, NaN bearing = range only, both NaN = padding, skipped).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>

#include <optional>

#include "beaconloc/solve.hpp"
#include "solve_common.hpp"

namespace nb = nanobind;
using namespace beaconloc;
using namespace beaconloc_bind;

namespace {

SolveOptions options(int max_iterations, double tolerance) {
  if (max_iterations < 1) throw nb::value_error("max_iterations: must be >= 1");
  if (!(tolerance > 0)) throw nb::value_error("tolerance: must be > 0");
  SolveOptions o;
  o.max_iterations = max_iterations;
  o.tolerance = tolerance;
  return o;
}

enum class PoseSolver { gauss_newton, triangulate, closed_form };

nb::tuple pose_batch(PoseSolver which, const InArray& obs, const InArray& beacons, const InArray& T_bl,
                     std::optional<InArray> initial, int max_iterations, double tolerance) {
  check_shape(obs, "observations", {-1, -1, 5});
  const size_t P = obs.shape(0), N = obs.shape(1);
  const BeaconView bv = beacon_view(beacons, P, N, "beacons");
  const Pose2 T_base_laser = pose_from(T_bl, "T_base_laser");
  const Pose2* init = nullptr;
  if (initial) {
    check_shape(*initial, "initial", {static_cast<long>(P), 3});
    init = reinterpret_cast<const Pose2*>(initial->data());
  }
  static_assert(sizeof(Pose2) == 3 * sizeof(double), "Pose2 must be three packed doubles");
  const SolveOptions opts = options(max_iterations, tolerance);
  std::vector<double> pose(P * 3), cov(P * 9), cost(P);
  std::vector<bool> okv(P);
  std::vector<int> iters(P), used(P);
  {
    nb::gil_scoped_release release;
    std::vector<Observation> o(N);
    const double* od = obs.data();
    for (size_t k = 0; k < P; ++k) {
      for (size_t i = 0; i < N; ++i) o[i] = obs_from_row(od + (k * N + i) * 5);
      PoseEstimate e;
      const int n = static_cast<int>(N);
      if (which == PoseSolver::gauss_newton)
        e = solve_pose(o.data(), bv.at(k), n, T_base_laser, init ? init + k : nullptr, opts);
      else if (which == PoseSolver::triangulate)
        e = triangulate_ls(o.data(), bv.at(k), n, T_base_laser, init ? init + k : nullptr, opts);
      else
        e = closed_form_pose(o.data(), bv.at(k), n, T_base_laser);
      pose[3 * k] = e.pose.x;
      pose[3 * k + 1] = e.pose.y;
      pose[3 * k + 2] = e.pose.theta;
      std::copy(e.cov.m, e.cov.m + 9, cov.begin() + 9 * k);
      cost[k] = e.cost;
      okv[k] = e.ok;
      iters[k] = e.iterations;
      used[k] = e.n_used;
    }
  }
  std::vector<uint8_t> ok(okv.begin(), okv.end());
  return nb::make_tuple(to_numpy(std::move(pose), {P, 3}), to_numpy(std::move(cov), {P, 3, 3}),
                        to_numpy(std::move(ok), {P}), to_numpy(std::move(cost), {P}),
                        to_numpy(std::move(iters), {P}), to_numpy(std::move(used), {P}));
}

}  // namespace

void bind_solve(nb::module_& m) {
  m.def(
      "solve_pose_batch",
      [](const InArray& obs, const InArray& beacons, const InArray& T_bl, std::optional<InArray> initial,
         int max_iterations, double tolerance) {
        return pose_batch(PoseSolver::gauss_newton, obs, beacons, T_bl, initial, max_iterations, tolerance);
      },
      nb::arg("observations"), nb::arg("beacons"), nb::arg("T_base_laser"), nb::arg("initial") = nb::none(),
      nb::arg("max_iterations") = 30, nb::arg("tolerance") = 1e-9,
      "Weighted Gauss-Newton/LM for P problems: observations (P, N, 5), beacons (N, 2) or (P, N, 2),\n"
      "T_base_laser (3,), initial (P, 3) or None. Returns (pose (P,3), cov (P,3,3), ok (P,) uint8,\n"
      "cost (P,), iterations (P,), n_used (P,)).");
  m.def(
      "triangulate_ls_batch",
      [](const InArray& obs, const InArray& beacons, const InArray& T_bl, std::optional<InArray> initial,
         int max_iterations, double tolerance) {
        return pose_batch(PoseSolver::triangulate, obs, beacons, T_bl, initial, max_iterations, tolerance);
      },
      nb::arg("observations"), nb::arg("beacons"), nb::arg("T_base_laser"), nb::arg("initial") = nb::none(),
      nb::arg("max_iterations") = 30, nb::arg("tolerance") = 1e-9,
      "Bearing-only least squares for P problems (ranges ignored); same arrays as solve_pose_batch.");
  m.def(
      "closed_form_batch",
      [](const InArray& obs, const InArray& beacons, const InArray& T_bl) {
        return pose_batch(PoseSolver::closed_form, obs, beacons, T_bl, std::nullopt, 1, 1.0);
      },
      nb::arg("observations"), nb::arg("beacons"), nb::arg("T_base_laser"),
      "Closed-form (2-D Kabsch) pose for P problems; same arrays as solve_pose_batch (cov is zero).");

  m.def(
      "trilaterate_batch",
      [](const InArray& obs, const InArray& beacons, bool refine, int max_iterations, double tolerance) {
        check_shape(obs, "observations", {-1, -1, 5});
        const size_t P = obs.shape(0), N = obs.shape(1);
        const BeaconView bv = beacon_view(beacons, P, N, "beacons");
        const SolveOptions opts = options(max_iterations, tolerance);
        std::vector<double> p(P * 2), cov(P * 4), cost(P);
        std::vector<uint8_t> ok(P);
        {
          nb::gil_scoped_release release;
          std::vector<Observation> o(N);
          for (size_t k = 0; k < P; ++k) {
            for (size_t i = 0; i < N; ++i) o[i] = obs_from_row(obs.data() + (k * N + i) * 5);
            const PositionEstimate e = refine ? solve_position(o.data(), bv.at(k), static_cast<int>(N), nullptr, opts)
                                              : trilaterate(o.data(), bv.at(k), static_cast<int>(N));
            p[2 * k] = e.p.x;
            p[2 * k + 1] = e.p.y;
            std::copy(e.cov, e.cov + 4, cov.begin() + 4 * k);
            cost[k] = e.cost;
            ok[k] = e.ok;
          }
        }
        return nb::make_tuple(to_numpy(std::move(p), {P, 2}), to_numpy(std::move(cov), {P, 2, 2}),
                              to_numpy(std::move(ok), {P}), to_numpy(std::move(cost), {P}));
      },
      nb::arg("observations"), nb::arg("beacons"), nb::arg("refine") = false, nb::arg("max_iterations") = 30,
      nb::arg("tolerance") = 1e-9,
      "Range-only position of the sensor origin for P problems: linear trilateration, or with refine=True\n"
      "weighted Gauss-Newton with covariance. Returns (p (P,2), cov (P,2,2), ok (P,), cost (P,)).");

  m.def(
      "total_triangulate_batch",
      [](const InArray& alpha, const InArray& beacons, const InArray& T_bl) {
        check_shape(alpha, "bearings", {-1, 3});
        const size_t P = alpha.shape(0);
        const BeaconView bv = beacon_view(beacons, P, 3, "beacons");
        const Pose2 T_base_laser = pose_from(T_bl, "T_base_laser");
        std::vector<double> pose(P * 3), inv_d(P);
        std::vector<uint8_t> ok(P);
        {
          nb::gil_scoped_release release;
          for (size_t k = 0; k < P; ++k) {
            const TotalResult t = total_triangulate(alpha.data() + 3 * k, bv.at(k), T_base_laser);
            pose[3 * k] = t.T_map_base.x;
            pose[3 * k + 1] = t.T_map_base.y;
            pose[3 * k + 2] = t.T_map_base.theta;
            inv_d[k] = t.inv_abs_d;
            ok[k] = t.ok;
          }
        }
        return nb::make_tuple(to_numpy(std::move(pose), {P, 3}), to_numpy(std::move(inv_d), {P}),
                              to_numpy(std::move(ok), {P}));
      },
      nb::arg("bearings"), nb::arg("beacons"), nb::arg("T_base_laser"),
      "ToTal for P problems: bearings (P, 3) in the laser frame, beacons (3, 2) or (P, 3, 2).\n"
      "Returns (pose (P,3), inv_abs_d (P,), ok (P,)).");

  m.def(
      "crlb_batch",
      [](const InArray& poses, const InArray& beacons, const InArray& T_bl, const InArray& sigma_r,
         const InArray& sigma_phi) {
        check_shape(poses, "poses", {-1, 3});
        const size_t P = poses.shape(0);
        check_shape(beacons, "beacons", {-1, 2});
        const size_t N = beacons.shape(0);
        check_shape(sigma_r, "sigma_range", {static_cast<long>(P), static_cast<long>(N)});
        check_shape(sigma_phi, "sigma_bearing", {static_cast<long>(P), static_cast<long>(N)});
        const Pose2 T_base_laser = pose_from(T_bl, "T_base_laser");
        const Vec2* b = reinterpret_cast<const Vec2*>(beacons.data());
        std::vector<double> cov(P * 9);
        std::vector<uint8_t> ok(P);
        {
          nb::gil_scoped_release release;
          for (size_t k = 0; k < P; ++k) {
            const double* X = poses.data() + 3 * k;
            const Bound bd = crlb({X[0], X[1], X[2]}, b, static_cast<int>(N), T_base_laser, sigma_r.data() + k * N,
                                  sigma_phi.data() + k * N);
            std::copy(bd.cov.m, bd.cov.m + 9, cov.begin() + 9 * k);
            ok[k] = bd.ok;
          }
        }
        return nb::make_tuple(to_numpy(std::move(cov), {P, 3, 3}), to_numpy(std::move(ok), {P}));
      },
      nb::arg("poses"), nb::arg("beacons"), nb::arg("T_base_laser"), nb::arg("sigma_range"), nb::arg("sigma_bearing"),
      "Cramer-Rao bound of T_map_base at P poses: sigma_range, sigma_bearing (P, N), +inf = not measured.\n"
      "Returns (cov (P,3,3), ok (P,)).");

  m.def(
      "gdop_batch",
      [](const InArray& points, const InArray& beacons) {
        check_shape(points, "points", {-1, 2});
        check_shape(beacons, "beacons", {-1, 2});
        const size_t P = points.shape(0), N = beacons.shape(0);
        std::vector<double> g(P);
        const Vec2* b = reinterpret_cast<const Vec2*>(beacons.data());
        for (size_t k = 0; k < P; ++k)
          g[k] = gdop({points.data()[2 * k], points.data()[2 * k + 1]}, b, static_cast<int>(N));
        return to_numpy(std::move(g), {P});
      },
      nb::arg("points"), nb::arg("beacons"), "Range-only GDOP at P points (NaN where singular).");
}
