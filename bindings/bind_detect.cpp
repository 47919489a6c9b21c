// Bindings of the detect stage: normalize_ranges, DetectorConfig, detect_beacons, detect_batch.
// Arrays in: float64, C-contiguous (beaconloc.detect converts and checks shapes first).
// Detections out: two packed numpy buffers (detection_columns; beaconloc.detect.Detections._from_core unpacks them).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>

#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "beaconloc/detect.hpp"

namespace nb = nanobind;
using namespace beaconloc;

namespace {

using CArray = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using OutArray = nb::ndarray<nb::numpy, double>;

template <typename T>
nb::object to_numpy(std::vector<T>&& v, std::vector<size_t> shape) {
  auto* heap = new std::vector<T>(std::move(v));
  nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::cast(nb::ndarray<nb::numpy, T>(heap->data(), shape.size(), shape.data(), owner));
}


void need_1d(const CArray& a, size_t n, const char* what) {
  if (a.ndim() != 1 || a.shape(0) != n)
    throw std::invalid_argument(std::string(what) + ": expected shape (" + std::to_string(n) + ",)");
}

}  // namespace

/// Detections packed in two numpy buffers (shared with the pipeline bindings; two array objects per
/// call instead of one per column: the per-scan calls from Python pay per object). With k detections:
///   floats (17 k,) float64: range, bearing (k each), cov (4 k: var_range, cov_rb, cov_rb, var_bearing
///     per detection), x, y (k each), cov_xy (4 k: var_x, cov_xy, cov_xy, var_y), rms_residual, width,
///     mean_intensity, time_offset, quality (k each), in this order;
///   ints (5 k,) int32: n_points, first_ray, last_ray, occluded (0 / 1), scan_index (k each).
/// beaconloc.detect.Detections._from_core turns them into its columns (views).
nb::tuple detection_columns(const std::vector<Detection>& dets, std::vector<int>* scan_index) {
  const size_t k = dets.size();
  std::vector<double> f(17 * k);
  std::vector<int> iv(5 * k);
  double *range = f.data(), *bearing = range + k, *cov = bearing + k, *x = cov + 4 * k, *y = x + k,
         *cov_xy = y + k, *rms = cov_xy + 4 * k, *width = rms + k, *inten = width + k, *t = inten + k,
         *quality = t + k;
  int *n_points = iv.data(), *first = n_points + k, *last = first + k, *occluded = last + k, *scan = occluded + k;
  for (size_t i = 0; i < k; ++i) {
    const Detection& d = dets[i];
    range[i] = d.obs.range;
    bearing[i] = d.obs.bearing;
    cov[4 * i] = d.obs.var_range;
    cov[4 * i + 1] = cov[4 * i + 2] = d.obs.cov_range_bearing;
    cov[4 * i + 3] = d.obs.var_bearing;
    x[i] = d.x;
    y[i] = d.y;
    cov_xy[4 * i] = d.var_x;
    cov_xy[4 * i + 1] = cov_xy[4 * i + 2] = d.cov_xy;
    cov_xy[4 * i + 3] = d.var_y;
    rms[i] = d.rms_residual;
    width[i] = d.width;
    inten[i] = d.mean_intensity;
    t[i] = d.obs.time_offset;
    quality[i] = d.quality;
    n_points[i] = d.n_points;
    first[i] = d.first_ray;
    last[i] = d.last_ray;
    occluded[i] = d.occluded ? 1 : 0;
    scan[i] = scan_index ? (*scan_index)[i] : 0;
  }
  return nb::make_tuple(to_numpy(std::move(f), {17 * k}), to_numpy(std::move(iv), {5 * k}));
}

void bind_detect(nb::module_& m) {
  m.attr("HOKUYO_ERROR_MIN") = kHokuyoErrorMin;

  m.def(
      "normalize_ranges",
      [](CArray ranges, double range_min, double range_max) {
        std::vector<double> out(ranges.size());
        normalize_ranges(ranges.data(), static_cast<int>(ranges.size()), range_min, range_max, out.data());
        std::vector<size_t> shape(ranges.ndim());
        for (size_t i = 0; i < ranges.ndim(); ++i) shape[i] = ranges.shape(i);
        return to_numpy(std::move(out), shape);
      },
      nb::arg("ranges"), nb::arg("range_min"), nb::arg("range_max"),
      "NaN wherever a reading is not a return (any shape, float64).");

  nb::class_<DetectorConfig>(m, "DetectorConfig", "C++ beaconloc::DetectorConfig (see detect.hpp).")
      .def(nb::init<>())
      .def_rw("radius", &DetectorConfig::radius)
      .def_prop_rw("noise_constant", [](const DetectorConfig& c) { return c.noise.constant; },
                   [](DetectorConfig& c, double v) { c.noise.constant = v; })
      .def_prop_rw("noise_proportional", [](const DetectorConfig& c) { return c.noise.proportional; },
                   [](DetectorConfig& c, double v) { c.noise.proportional = v; })
      .def_prop_rw("noise_exp_scale", [](const DetectorConfig& c) { return c.noise.exp_scale; },
                   [](DetectorConfig& c, double v) { c.noise.exp_scale = v; })
      .def_prop_rw("noise_exp_rate", [](const DetectorConfig& c) { return c.noise.exp_rate; },
                   [](DetectorConfig& c, double v) { c.noise.exp_rate = v; })
      .def_rw("min_sigma", &DetectorConfig::min_sigma)
      .def_rw("max_jump", &DetectorConfig::max_jump)
      .def_rw("jump_sigmas", &DetectorConfig::jump_sigmas)
      .def_rw("max_gap", &DetectorConfig::max_gap)
      .def_rw("min_points", &DetectorConfig::min_points)
      .def_rw("max_residual", &DetectorConfig::max_residual)
      .def_rw("width_tolerance", &DetectorConfig::width_tolerance)
      .def_rw("reflector_width", &DetectorConfig::reflector_width)
      .def_rw("min_intensity", &DetectorConfig::min_intensity)
      .def_rw("min_ray_intensity", &DetectorConfig::min_ray_intensity)
      .def_rw("max_iterations", &DetectorConfig::max_iterations)
      .def_rw("bias_correction", &DetectorConfig::bias_correction);

  m.def(
      "detect_beacons",
      [](CArray ranges, CArray angles, std::optional<CArray> intensities, std::optional<CArray> times,
         bool full_circle, const DetectorConfig& config) {
        if (ranges.ndim() != 1) throw std::invalid_argument("ranges: expected a 1-D array");
        const size_t n = ranges.shape(0);
        need_1d(angles, n, "angles");
        if (intensities) need_1d(*intensities, n, "intensities");
        if (times) need_1d(*times, n, "times");
        std::vector<Detection> dets;
        {
          nb::gil_scoped_release release;
          dets = detect_beacons(ranges.data(), angles.data(), intensities ? intensities->data() : nullptr,
                                times ? times->data() : nullptr, static_cast<int>(n), full_circle, config);
        }
        return detection_columns(dets, nullptr);
      },
      nb::arg("ranges"), nb::arg("angles"), nb::arg("intensities").none(), nb::arg("times").none(),
      nb::arg("full_circle"), nb::arg("config"),
      "Beacons in one normalised scan -> (floats, ints): the packed columns (detection_columns).");

  m.def(
      "detect_batch",
      [](CArray ranges, CArray angles, std::optional<CArray> intensities, std::optional<CArray> times,
         bool full_circle, double range_min, double range_max, const DetectorConfig& config) {
        if (ranges.ndim() != 2) throw std::invalid_argument("ranges: expected shape (n_scans, n_rays)");
        const size_t N = ranges.shape(0), n = ranges.shape(1);
        need_1d(angles, n, "angles");
        if (intensities && (intensities->ndim() != 2 || intensities->shape(0) != N || intensities->shape(1) != n))
          throw std::invalid_argument("intensities: expected the shape of ranges");
        bool per_scan = false;
        if (times) {
          if (times->ndim() == 2 && times->shape(0) == N && times->shape(1) == n) per_scan = true;
          else need_1d(*times, n, "times");
        }
        std::vector<Detection> dets;
        std::vector<int> idx;
        {
          nb::gil_scoped_release release;
          detect_batch(ranges.data(), static_cast<int>(N), static_cast<int>(n), angles.data(),
                       intensities ? intensities->data() : nullptr, times ? times->data() : nullptr, per_scan,
                       full_circle, range_min, range_max, config, dets, idx);
        }
        return detection_columns(dets, &idx);
      },
      nb::arg("ranges"), nb::arg("angles"), nb::arg("intensities").none(), nb::arg("times").none(),
      nb::arg("full_circle"), nb::arg("range_min"), nb::arg("range_max"), nb::arg("config"),
      "Many raw scans of one fan (normalised here) -> (floats, ints): the packed columns with scan_index.");
}
