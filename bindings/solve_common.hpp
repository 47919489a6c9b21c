// Helpers of the solve / identify bindings: numpy arrays in and out, shape checks (ValueError).
#pragma once
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <string>
#include <vector>

#include "beaconloc/types.hpp"

namespace beaconloc_bind {
namespace nb = nanobind;

using InArray = nb::ndarray<const double, nb::c_contig, nb::device::cpu>;

template <class T>
nb::ndarray<nb::numpy, T> to_numpy(std::vector<T>&& v, std::initializer_list<size_t> shape) {
  auto* p = new std::vector<T>(std::move(v));
  nb::capsule owner(p, [](void* q) noexcept { delete static_cast<std::vector<T>*>(q); });
  return nb::ndarray<nb::numpy, T>(p->data(), shape.size(), shape.begin(), owner);
}

inline std::string shape_str(const InArray& a) {
  std::string s = "(";
  for (size_t i = 0; i < a.ndim(); ++i) s += (i ? ", " : "") + std::to_string(a.shape(i));
  return s + (a.ndim() == 1 ? ",)" : ")");
}

/// Require a.ndim() == ndim and the given sizes (-1 = any); returns nothing, throws ValueError.
inline void check_shape(const InArray& a, const char* name, std::initializer_list<long> dims) {
  bool good = a.ndim() == dims.size();
  size_t i = 0;
  for (long d : dims) {
    if (good && d >= 0 && a.shape(i) != static_cast<size_t>(d)) good = false;
    ++i;
  }
  if (!good) {
    std::string want = "(";
    i = 0;
    for (long d : dims) want += (i++ ? ", " : "") + (d < 0 ? std::string("n") : std::to_string(d));
    throw nb::value_error((std::string(name) + ": expected shape " + want + ")" + ", got " + shape_str(a)).c_str());
  }
}

/// Observation from a row [range, bearing, var_range, cov_range_bearing, var_bearing].
inline beaconloc::Observation obs_from_row(const double* r) {
  beaconloc::Observation o;
  o.range = r[0];
  o.bearing = r[1];
  o.var_range = r[2];
  o.cov_range_bearing = r[3];
  o.var_bearing = r[4];
  return o;
}

inline beaconloc::Pose2 pose_from(const InArray& a, const char* name) {
  check_shape(a, name, {3});
  return {a.data()[0], a.data()[1], a.data()[2]};
}

/// Beacons shared by all problems (n, 2) or per problem (p, n, 2); returns a pointer to problem k's.
struct BeaconView {
  const beaconloc::Vec2* base = nullptr;
  size_t stride = 0;  // in Vec2
  const beaconloc::Vec2* at(size_t k) const { return base + k * stride; }
};
inline BeaconView beacon_view(const InArray& b, size_t P, size_t N, const char* name) {
  if (b.ndim() == 2) {
    check_shape(b, name, {static_cast<long>(N), 2});
    return {reinterpret_cast<const beaconloc::Vec2*>(b.data()), 0};
  }
  check_shape(b, name, {static_cast<long>(P), static_cast<long>(N), 2});
  return {reinterpret_cast<const beaconloc::Vec2*>(b.data()), N};
}
static_assert(sizeof(beaconloc::Vec2) == 2 * sizeof(double), "Vec2 must be two packed doubles");

}  // namespace beaconloc_bind
