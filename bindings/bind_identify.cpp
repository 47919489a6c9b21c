// Bindings of the identify stage: identify_global with numpy arrays and a dict of IdentifyConfig fields.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <nanobind/stl/string.h>
#include <string>

#include "beaconloc/identify.hpp"
#include "solve_common.hpp"

namespace nb = nanobind;
using namespace beaconloc;
using namespace beaconloc_bind;

IdentifyConfig identify_config_from(const nb::dict& d) {
  IdentifyConfig c;
  for (auto [k, v] : d) {
    const std::string key = nb::cast<std::string>(k);
    auto num = [&](double& dst) { dst = nb::cast<double>(v); };
    if (key == "k_sigma") num(c.k_sigma);
    else if (key == "sigma_floor") num(c.sigma_floor);
    else if (key == "gate_chi2_2dof") num(c.gate_chi2_2dof);
    else if (key == "gate_chi2_1dof") num(c.gate_chi2_1dof);
    else if (key == "min_matched") c.min_matched = nb::cast<int>(v);
    else if (key == "merge_distance") num(c.merge_distance);
    else if (key == "merge_angle") num(c.merge_angle);
    else if (key == "cost_margin") num(c.cost_margin);
    else if (key == "report_all") c.report_all = nb::cast<bool>(v);
    else if (key == "field_margin") num(c.field_margin);
    else if (key == "use_visibility") c.use_visibility = nb::cast<bool>(v);
    else if (key == "fan_min") num(c.fan_min);
    else if (key == "fan_max") num(c.fan_max);
    else if (key == "range_min") num(c.range_min);
    else if (key == "range_max") num(c.range_max);
    else if (key == "visibility_margin_angle") num(c.visibility_margin_angle);
    else if (key == "visibility_margin_range") num(c.visibility_margin_range);
    else if (key == "miss_penalty") num(c.miss_penalty);
    else if (key == "max_iterations") c.solve.max_iterations = nb::cast<int>(v);
    else if (key == "tolerance") num(c.solve.tolerance);
    else if (key == "field") {
      const InArray f = nb::cast<InArray>(v);
      check_shape(f, "field", {-1, 2});
      for (size_t i = 0; i < f.shape(0); ++i) c.field.push_back({f.data()[2 * i], f.data()[2 * i + 1]});
    } else {
      throw nb::value_error(("identify config: unknown key '" + key + "'").c_str());
    }
  }
  return c;
}

void bind_identify(nb::module_& m) {
  m.def(
      "identify_global",
      [](const InArray& obs, const InArray& beacons, const InArray& T_bl, const nb::dict& config) {
        check_shape(obs, "observations", {-1, 5});
        check_shape(beacons, "beacons", {-1, 3});
        const Pose2 T_base_laser = pose_from(T_bl, "T_base_laser");
        const IdentifyConfig cfg = identify_config_from(config);
        const size_t N = obs.shape(0), M = beacons.shape(0);
        std::vector<Observation> o(N);
        for (size_t i = 0; i < N; ++i) o[i] = obs_from_row(obs.data() + 5 * i);
        std::vector<Beacon> b(M);
        for (size_t j = 0; j < M; ++j)
          b[j] = {static_cast<int>(j), beacons.data()[3 * j], beacons.data()[3 * j + 1], beacons.data()[3 * j + 2]};
        std::vector<Hypothesis> hyps;
        {
          nb::gil_scoped_release release;
          hyps = identify_global(o.data(), static_cast<int>(N), b.data(), static_cast<int>(M), T_base_laser, cfg);
        }
        nb::list out;
        for (Hypothesis& h : hyps) {
          const PoseEstimate& e = h.estimate;
          std::vector<double> pose = {e.pose.x, e.pose.y, e.pose.theta};
          std::vector<double> cov(e.cov.m, e.cov.m + 9);
          std::vector<int> assign(h.beacon_of_obs.begin(), h.beacon_of_obs.end());
          nb::dict d;
          d["pose"] = to_numpy(std::move(pose), {3});
          d["cov"] = to_numpy(std::move(cov), {3, 3});
          d["cost"] = e.cost;
          d["iterations"] = e.iterations;
          d["beacon_of_obs"] = to_numpy(std::move(assign), {N});
          d["n_matched"] = h.n_matched;
          d["n_missed"] = h.n_missed;
          d["score"] = h.score;
          out.append(d);
        }
        return out;
      },
      nb::arg("observations"), nb::arg("beacons"), nb::arg("T_base_laser"), nb::arg("config") = nb::dict(),
      "Global identification: observations (N, 5), beacons (M, 3) [x, y, radius], T_base_laser (3,),\n"
      "config: dict of IdentifyConfig fields (field as (K, 2)). Returns a list of dicts (best first):\n"
      "pose, cov, cost, iterations, beacon_of_obs (N,) (-1 = clutter), n_matched, n_missed, score.");
}
