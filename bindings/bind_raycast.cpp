// Bindings of the raycast stage: numpy in, numpy out; shapes and values checked here (ValueError).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/tuple.h>

#include <cmath>
#include <cstdint>
#include <stdexcept>
#include <string>
#include <tuple>
#include <vector>

#include "beaconloc/raycast.hpp"

namespace nb = nanobind;
using namespace beaconloc;

namespace {

using InArray = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;
using OutF64 = nb::ndarray<nb::numpy, double>;
using OutI32 = nb::ndarray<nb::numpy, int32_t>;

/// Rows of a (rows, cols) array; an empty array of any shape counts as zero rows.
std::size_t rows_of(const InArray& a, std::size_t cols, const char* name) {
  if (a.size() == 0) return 0;
  if (a.ndim() != 2 || a.shape(1) != cols)
    throw nb::value_error((std::string(name) + ": expected shape (n, " + std::to_string(cols) + ")").c_str());
  return a.shape(0);
}

int tag_of(double v, const char* name, std::size_t row) {
  if (!std::isfinite(v) || v != std::floor(v) || v < -2147483647.0 || v > 2147483647.0)
    throw nb::value_error((std::string(name) + "[" + std::to_string(row) +
                           "]: tag must be an integer-valued number").c_str());
  return static_cast<int>(v);
}

Scene scene_from(const InArray& circles, const InArray& segments) {
  Scene s;
  const std::size_t nc = rows_of(circles, 4, "circles");
  const std::size_t ns = rows_of(segments, 5, "segments");
  const double* c = circles.data();
  const double* g = segments.data();
  s.circles.resize(nc);
  for (std::size_t k = 0; k < nc; ++k)
    s.circles[k] = {c[4 * k], c[4 * k + 1], c[4 * k + 2], tag_of(c[4 * k + 3], "circles", k)};
  s.segments.resize(ns);
  for (std::size_t k = 0; k < ns; ++k)
    s.segments[k] = {g[5 * k], g[5 * k + 1], g[5 * k + 2], g[5 * k + 3], tag_of(g[5 * k + 4], "segments", k)};
  try {
    s.validate();
  } catch (const std::invalid_argument& e) {
    throw nb::value_error(e.what());
  }
  return s;
}

std::vector<Pose2> poses_from(const InArray& a, const char* name) {
  std::size_t n = 0;
  if (a.size() != 0) {
    if (a.ndim() == 1 && a.shape(0) == 3) {
      n = 1;
    } else if (a.ndim() == 2 && a.shape(1) == 3) {
      n = a.shape(0);
    } else {
      throw nb::value_error((std::string(name) + ": expected shape (n, 3) of [x, y, theta]").c_str());
    }
  }
  std::vector<Pose2> p(n);
  const double* d = a.data();
  for (std::size_t k = 0; k < n; ++k) {
    p[k] = {d[3 * k], d[3 * k + 1], d[3 * k + 2]};
    if (!std::isfinite(p[k].x) || !std::isfinite(p[k].y) || !std::isfinite(p[k].theta))
      throw nb::value_error((std::string(name) + "[" + std::to_string(k) + "]: pose must be finite").c_str());
  }
  return p;
}

/// An uninitialised heap buffer handed to numpy, freed with the array.
template <class T>
struct Buffer {
  T* data;
  std::size_t size;
  explicit Buffer(std::size_t n) : data(new T[n > 0 ? n : 1]), size(n) {}
  nb::ndarray<nb::numpy, T> release(std::initializer_list<std::size_t> shape) {
    nb::capsule owner(data, [](void* p) noexcept { delete[] static_cast<T*>(p); });
    T* d = data;
    data = nullptr;
    return nb::ndarray<nb::numpy, T>(d, shape, owner);
  }
  ~Buffer() { delete[] data; }
  Buffer(const Buffer&) = delete;
  Buffer& operator=(const Buffer&) = delete;
};

void check_range_max(double range_max) {
  if (!(range_max > 0.0)) throw nb::value_error("range_max must be > 0 (it may be inf)");
}

std::tuple<OutF64, OutI32> py_cast_scans(const InArray& circles, const InArray& segments, const InArray& poses,
                                         double angle_min, double angle_increment, int n_rays,
                                         double range_max, std::tuple<double, double, double> T_base_laser) {
  const Scene scene = scene_from(circles, segments);
  const std::vector<Pose2> P = poses_from(poses, "poses");
  if (n_rays < 0) throw nb::value_error("n_rays must be >= 0");
  if (!std::isfinite(angle_min)) throw nb::value_error("angle_min must be finite");
  if (!std::isfinite(angle_increment) || angle_increment == 0.0)
    throw nb::value_error("angle_increment must be finite and non-zero");
  check_range_max(range_max);
  const Pose2 Tbl{std::get<0>(T_base_laser), std::get<1>(T_base_laser), std::get<2>(T_base_laser)};
  if (!std::isfinite(Tbl.x) || !std::isfinite(Tbl.y) || !std::isfinite(Tbl.theta))
    throw nb::value_error("T_base_laser must be finite");
  const std::size_t n = static_cast<std::size_t>(n_rays);
  Buffer<double> ranges(P.size() * n);
  Buffer<int32_t> tags(P.size() * n);
  {
    nb::gil_scoped_release release;
    cast_scans(scene, P.data(), P.size(), Tbl, RayFan{angle_min, angle_increment, n_rays}, range_max,
               ranges.data, reinterpret_cast<int*>(tags.data));
  }
  return {ranges.release({P.size(), n}), tags.release({P.size(), n})};
}

std::tuple<OutF64, OutI32> py_cast_rays(const InArray& circles, const InArray& segments,
                                        const InArray& laser_poses, const InArray& angles, double range_max) {
  const Scene scene = scene_from(circles, segments);
  const std::vector<Pose2> P = poses_from(laser_poses, "laser_poses");
  if (angles.ndim() != 1 || angles.shape(0) != P.size())
    throw nb::value_error(("angles: expected shape (" + std::to_string(P.size()) +
                           ",), one angle per laser pose").c_str());
  const double* a = angles.data();
  for (std::size_t k = 0; k < P.size(); ++k)
    if (!std::isfinite(a[k])) throw nb::value_error(("angles[" + std::to_string(k) + "] must be finite").c_str());
  check_range_max(range_max);
  Buffer<double> ranges(P.size());
  Buffer<int32_t> tags(P.size());
  {
    nb::gil_scoped_release release;
    cast_rays(scene, P.data(), a, P.size(), range_max, ranges.data, reinterpret_cast<int*>(tags.data));
  }
  return {ranges.release({P.size()}), tags.release({P.size()})};
}

}  // namespace

void bind_raycast(nb::module_& m) {
  static_assert(sizeof(int) == sizeof(int32_t), "tags are returned as int32");
  m.attr("NO_HIT_TAG") = kNoHitTag;
  m.def("cast_scans", &py_cast_scans, nb::arg("circles"), nb::arg("segments"), nb::arg("poses"),
        nb::arg("angle_min"), nb::arg("angle_increment"), nb::arg("n_rays"), nb::arg("range_max"),
        nb::arg("T_base_laser") = std::make_tuple(0.0, 0.0, 0.0),
        "Fast-path scans from N static robot poses.\n\n"
        "circles (C, 4) [cx, cy, r, tag], segments (S, 5) [x1, y1, x2, y2, tag] in the map frame;\n"
        "poses (N, 3) T_map_base [x, y, theta]; ray i at angle_min + i * angle_increment in the laser\n"
        "frame T_map_laser = T_map_base * T_base_laser. Returns (ranges (N, n_rays) float64, tags (N, n_rays)\n"
        "int32): +inf / NO_HIT_TAG where nothing is hit within range_max; 0 where the laser origin is\n"
        "inside an object (blocked).");
  m.def("cast_rays", &py_cast_rays, nb::arg("circles"), nb::arg("segments"), nb::arg("laser_poses"),
        nb::arg("angles"), nb::arg("range_max"),
        "General path: ray k from its own laser pose laser_poses[k] (n, 3) T_map_laser at laser-frame\n"
        "angle angles[k] (n,). Returns (ranges (n,) float64, tags (n,) int32), semantics as cast_scans.");
}
