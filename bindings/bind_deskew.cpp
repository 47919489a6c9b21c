// Bindings of the tracker's per-scan deskew (deskew.hpp): the odometry pose track relative to a stamp and the
// per-beacon refit on deskewed rays, looped in C++ over a scan's detections. numpy in and out (float64,
// C-contiguous; beaconloc.tracker / beaconloc.deskew check shapes first, and these check them again).
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <nanobind/stl/optional.h>
#include <nanobind/stl/tuple.h>

#include <cmath>
#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "beaconloc/deskew.hpp"
#include "beaconloc/detect.hpp"
#include "array_common.hpp"

namespace nb = nanobind;
using namespace beaconloc;
using namespace beaconloc_bind;

void bind_deskew(nb::module_& m) {
  m.def("wrap_half_open", &wrap_half_open, nb::arg("a"), "(a + pi) mod 2 pi - pi, floored modulo: [-pi, pi).");

  m.def(
      "relative_pose_track",
      [](In1 t, In1 x, In1 y, In1 th, double stamp, In1 times) {
        const int mm = track_size(t, x, y, th);
        const size_t n = times.shape(0);
        std::vector<Pose2> P(n);
        relative_pose_track(t.data(), x.data(), y.data(), th.data(), mm, stamp, times.data(), static_cast<int>(n),
                            P.data());
        return poses_array(P);
      },
      nb::arg("t"), nb::arg("x"), nb::arg("y"), nb::arg("theta"), nb::arg("stamp"), nb::arg("times"),
      "T_odom_base(stamp)^-1 T_odom_base(times[i]) (n, 3) from a linearly interpolated pose track (held at its ends).");

  m.def(
      "interpolate_pose_track",
      [](In1 t, In1 x, In1 y, In1 th, In1 q) {
        const int mm = track_size(t, x, y, th);
        const size_t n = q.shape(0);
        std::vector<Pose2> P(n);
        interpolate_pose_track(t.data(), x.data(), y.data(), th.data(), mm, q.data(), static_cast<int>(n), P.data());
        return poses_array(P);
      },
      nb::arg("t"), nb::arg("x"), nb::arg("y"), nb::arg("theta"), nb::arg("q"),
      "T_odom_base(q[i]) (n, 3): numpy.interp of each component, held at the ends.");

  m.def(
      "refit_deskewed",
      [](In1 ranges, std::optional<In1> intensities, double angle_min, double angle_increment, In2 rel_rays,
         In1 mount, const DetectorConfig& config, InI first_ray, InI last_ray) {
        const size_t n = ranges.shape(0);
        need(n >= 1, "ranges must not be empty");
        if (intensities) need(intensities->shape(0) == n, "intensities must have one value per ray");
        need(rel_rays.shape(0) == n && rel_rays.shape(1) == 3, "rel_rays must have shape (n_rays, 3)");
        need(mount.shape(0) == 3, "T_base_laser must have shape (3,)");
        const size_t k = first_ray.shape(0);
        need(last_ray.shape(0) == k, "first_ray and last_ray must have the same length");
        need(std::isfinite(angle_min) && std::isfinite(angle_increment) && angle_increment != 0,
             "angle_min and angle_increment must be finite, the increment non-zero");
        const Pose2 l{mount(0), mount(1), mount(2)};
        std::vector<double> rows(5 * k, 0.0);
        std::vector<std::uint8_t> ok(k, 0);
        {
          nb::gil_scoped_release release;
          std::vector<Pose2> T(n);
          for (size_t i = 0; i < n; ++i) T[i] = {rel_rays(i, 0), rel_rays(i, 1), rel_rays(i, 2)};
          for (size_t j = 0; j < k; ++j) {
            Observation o;
            if (refit_deskewed(ranges.data(), intensities ? intensities->data() : nullptr, static_cast<int>(n),
                               angle_min, angle_increment, T.data(), l, config, first_ray(j), last_ray(j), &o)) {
              ok[j] = 1;
              double* r = rows.data() + 5 * j;
              r[0] = o.range;
              r[1] = o.bearing;
              r[2] = o.var_range;
              r[3] = o.cov_range_bearing;
              r[4] = o.var_bearing;
            }
          }
        }
        return nb::make_tuple(owned(std::move(rows), {k, 5}), owned(std::move(ok), {k}));
      },
      nb::arg("ranges"), nb::arg("intensities").none(), nb::arg("angle_min"), nb::arg("angle_increment"),
      nb::arg("rel_rays"), nb::arg("T_base_laser"), nb::arg("config"), nb::arg("first_ray"), nb::arg("last_ray"),
      "Each detection (first_ray[j], last_ray[j]) refitted on its rays deskewed into the stamp laser frame "
      "(deskew.hpp refit_deskewed). Returns (rows (k, 5), ok (k,) uint8: 1 = refitted, 0 = use the fallback).");
}
