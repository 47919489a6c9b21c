// Minimal binding of the single-scan pipeline's batch form (beaconloc::localize_batch), written for
// bench/bench_pipeline.py; the lead's fuller pipeline binding may replace it.
//   localize_batch(ranges (S, n), intensities (S, n) | None, beacons (M, 3) [x, y, radius],
//                  lidar (5,) [angle_min, angle_increment, range_min, range_max, time_increment],
//                  T_base_laser (3,), detector DetectorConfig, field (K, 2) | None, use_visibility)
//   -> dict: pose (S, 3), cov (S, 3, 3), status (S,) int32 (0 ok, 1 ambiguous, 2 no fix),
//            source (S,) int32 (0 none, 1 prior, 2 global), n_detections, n_beacons, n_hypotheses (S,) int32
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>

#include <cmath>
#include <optional>
#include <vector>

#include "beaconloc/pipeline.hpp"
#include "solve_common.hpp"

namespace nb = nanobind;
using namespace beaconloc;
using namespace beaconloc_bind;

void bind_pipeline(nb::module_& m) {
  m.def(
      "localize_batch",
      [](const InArray& ranges, std::optional<InArray> intensities, const InArray& beacons, const InArray& lidar,
         const InArray& T_bl, const DetectorConfig& detector, std::optional<InArray> field, bool use_visibility) {
        check_shape(ranges, "ranges", {-1, -1});
        const size_t S = ranges.shape(0), n = ranges.shape(1);
        if (n == 0) throw nb::value_error("ranges: need at least one ray per scan");
        if (intensities) check_shape(*intensities, "intensities", {static_cast<long>(S), static_cast<long>(n)});
        check_shape(beacons, "beacons", {-1, 3});
        check_shape(lidar, "lidar", {5});
        LocalizerConfig c;
        const double* L = lidar.data();
        for (int i = 0; i < 5; ++i)
          if (!std::isfinite(L[i]) && i != 3) throw nb::value_error("lidar: values must be finite (range_max may be inf)");
        if (!(L[1] != 0.0)) throw nb::value_error("lidar: angle_increment must be non-zero");
        c.lidar.n_rays = static_cast<int>(n);
        c.lidar.angle_min = L[0];
        c.lidar.angle_increment = L[1];
        c.lidar.range_min = L[2];
        c.lidar.range_max = L[3];
        c.lidar.time_increment = L[4];
        c.lidar.T_base_laser = pose_from(T_bl, "T_base_laser");
        c.detector = detector;
        for (size_t i = 0; i < beacons.shape(0); ++i) {
          const double* b = beacons.data() + 3 * i;
          c.beacons.push_back({static_cast<int>(i), b[0], b[1], b[2]});
        }
        if (c.beacons.size() < 2) throw nb::value_error("beacons: need at least 2");
        if (field) {
          check_shape(*field, "field", {-1, 2});
          for (size_t i = 0; i < field->shape(0); ++i) c.identify.field.push_back({field->data()[2 * i], field->data()[2 * i + 1]});
        }
        if (use_visibility) {
          c.identify.use_visibility = true;
          const double a0 = c.lidar.angle_min, a1 = c.lidar.ray_angle(c.lidar.n_rays - 1);
          c.identify.fan_min = std::min(a0, a1);
          c.identify.fan_max = std::max(a0, a1);
          if (c.lidar.full_circle()) {
            c.identify.fan_min = -kPi;
            c.identify.fan_max = kPi + 1e-9;
          }
          c.identify.range_min = c.lidar.range_min;
          c.identify.range_max = c.lidar.range_max;
        }
        std::vector<ScanFix> fixes(S);
        {
          nb::gil_scoped_release release;
          localize_batch(ranges.data(), intensities ? intensities->data() : nullptr, static_cast<int>(S), c,
                         fixes.data());
        }
        std::vector<double> pose(3 * S), cov(9 * S);
        std::vector<int> status(S), source(S), n_det(S), n_b(S), n_h(S);
        for (size_t k = 0; k < S; ++k) {
          const ScanFix& f = fixes[k];
          pose[3 * k] = f.estimate.pose.x;
          pose[3 * k + 1] = f.estimate.pose.y;
          pose[3 * k + 2] = f.estimate.pose.theta;
          for (int i = 0; i < 9; ++i) cov[9 * k + i] = f.estimate.cov.m[i];
          status[k] = static_cast<int>(f.status);
          source[k] = static_cast<int>(f.source);
          n_det[k] = f.n_detections;
          n_b[k] = f.n_beacons;
          n_h[k] = f.n_hypotheses;
        }
        nb::dict out;
        out["pose"] = to_numpy(std::move(pose), {S, 3});
        out["cov"] = to_numpy(std::move(cov), {S, 3, 3});
        out["status"] = to_numpy(std::move(status), {S});
        out["source"] = to_numpy(std::move(source), {S});
        out["n_detections"] = to_numpy(std::move(n_det), {S});
        out["n_beacons"] = to_numpy(std::move(n_b), {S});
        out["n_hypotheses"] = to_numpy(std::move(n_h), {S});
        return out;
      },
      nb::arg("ranges"), nb::arg("intensities").none(), nb::arg("beacons"), nb::arg("lidar"), nb::arg("T_base_laser"),
      nb::arg("detector"), nb::arg("field").none(), nb::arg("use_visibility"),
      "Full single-scan pipeline on each scan (no prior) -> dict of numpy columns (bind_pipeline.cpp).");
}
