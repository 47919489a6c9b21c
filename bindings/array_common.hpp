// Helpers of the deskew and tracker bindings: typed numpy inputs (float64 / int32, C-contiguous), checks that
// throw ValueError, numpy outputs owning their buffer, and the pose-track / pose-array conversions.
#pragma once
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "beaconloc/types.hpp"

namespace beaconloc_bind {
namespace nb = nanobind;

using In1 = nb::ndarray<const double, nb::ndim<1>, nb::c_contig, nb::device::cpu>;
using In2 = nb::ndarray<const double, nb::ndim<2>, nb::c_contig, nb::device::cpu>;
using InI = nb::ndarray<const std::int32_t, nb::ndim<1>, nb::c_contig, nb::device::cpu>;

/// ValueError ``what`` unless ``ok``.
inline void need(bool ok, const std::string& what) {
  if (!ok) throw std::invalid_argument(what);
}

/// A numpy array of ``shape`` that owns ``v`` (an empty one keeps a 1-element buffer: a valid pointer).
template <class T>
nb::ndarray<nb::numpy, T> owned(std::vector<T>&& v, std::initializer_list<size_t> shape) {
  auto* heap = new std::vector<T>(std::move(v));
  if (heap->empty()) heap->resize(1);
  nb::capsule owner(heap, [](void* p) noexcept { delete static_cast<std::vector<T>*>(p); });
  return nb::ndarray<nb::numpy, T>(heap->data(), shape, owner);
}

/// The four columns of a pose track, checked: (t, x, y, th), all of length m >= min_samples (1, or 2 for a
/// prediction over the track's segments).
inline int track_size(const In1& t, const In1& x, const In1& y, const In1& th, size_t min_samples = 1) {
  const size_t m = t.shape(0);
  need(x.shape(0) == m && y.shape(0) == m && th.shape(0) == m, "t, x, y and theta must have the same length");
  need(m >= min_samples, min_samples <= 1 ? "the pose track needs at least one sample"
                                          : "the odometry track needs at least two samples");
  return static_cast<int>(m);
}

/// Poses as an (n, 3) array of (x, y, theta).
inline nb::ndarray<nb::numpy, double> poses_array(const std::vector<beaconloc::Pose2>& P) {
  std::vector<double> out(3 * P.size());
  for (size_t i = 0; i < P.size(); ++i) {
    out[3 * i] = P[i].x;
    out[3 * i + 1] = P[i].y;
    out[3 * i + 2] = P[i].theta;
  }
  return owned(std::move(out), {P.size(), 3});
}
}  // namespace beaconloc_bind
