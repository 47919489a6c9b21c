// Exact 2D ray casting against circles and segments: the simulator's LiDAR.
//
// Symbols
//   o = (ox, oy)     ray origin (the laser's origin in the map frame), metres
//   u = (ux, uy)     ray direction, a unit vector; the ray is p(t) = o + t u, t >= 0
//   t                range along the ray (m); the reported range of a hit is the smallest t >= 0
//   circle (c, r)    centre c, radius r >= 0;  segment [a, b] with end points a, b
//   tag              an int the caller attaches to each object (e.g. beacon index >= 0, -1 wall,
//                    -2 clutter) and gets back per ray, so it knows what each ray hit
//   T_map_laser      the laser pose (x, y, theta) in the map frame; ray i of a fan points at
//                    theta + angle_min + i * angle_increment in the map frame
//
// Semantics (each one checked by cpp/tests/test_raycast.cpp)
//   - A hit is the nearest intersection with t >= 0. A ray that grazes a circle (tangent) hits it at the
//     tangent point. A ray through a segment's end point hits it. A ray along a segment's line
//     (collinear) hits the segment's nearer end (or t = 0 if the origin is on the segment); a parallel,
//     non-collinear ray misses.
//   - Origin inside or on a circle, or on a segment: t = 0 ("blocked"). The simulator reports range 0
//     as no return.
//   - Occlusion: of all objects the nearest hit wins; on an exact tie the first object wins, circles
//     before segments, each in input order.
//   - No hit, or the nearest hit beyond range_max: range = +inf, tag = kNoHitTag.
// Invalid input (non-finite numbers, negative radius, range_max <= 0 or NaN, n_rays < 0, a zero or
// non-finite angle increment) throws std::invalid_argument.
#pragma once
#include <climits>
#include <cstddef>
#include <limits>
#include <vector>

#include "beaconloc/types.hpp"

namespace beaconloc {

/// Tag of a ray that hit nothing within range_max.
constexpr int kNoHitTag = INT_MIN;
/// Range of a ray that hit nothing within range_max.
constexpr double kNoHitRange = std::numeric_limits<double>::infinity();

struct Circle {
  double cx = 0.0, cy = 0.0, r = 0.0;
  int tag = 0;
};

struct Segment {
  double x1 = 0.0, y1 = 0.0, x2 = 0.0, y2 = 0.0;
  int tag = 0;
};

/// The objects a ray can hit, in the map frame.
struct Scene {
  std::vector<Circle> circles;
  std::vector<Segment> segments;
  /// Throws std::invalid_argument on a non-finite coordinate or a negative radius.
  void validate() const;
};

/// Result of one ray: range (m; +inf = no hit) and the tag of the object hit (kNoHitTag = none).
struct RayHit {
  double range = kNoHitRange;
  int tag = kNoHitTag;
};

/// A uniform ray fan: ray i points at angle_min + i * angle_increment in the laser frame.
struct RayFan {
  double angle_min = -kPi;
  double angle_increment = 2.0 * kPi / 359.0;
  int n_rays = 360;
  double angle(int i) const { return angle_min + i * angle_increment; }
};

namespace detail {
/// atan2(y, x) by a degree-9 odd polynomial on [0, 1] plus octant folding; |error| < 2e-5 rad
/// (checked by the tests). The fast path only uses it to pick candidate rays (with a wider margin).
inline double approx_atan2(double y, double x) {
  const double ax = std::fabs(x), ay = std::fabs(y);
  const double mx = ax > ay ? ax : ay, mn = ax > ay ? ay : ax;
  if (mx == 0.0) return 0.0;
  const double a = mn / mx, s = a * a;
  // Abramowitz & Stegun 4.4.47: |error| <= 1e-5 on [0, 1].
  double r = a * (0.9998660 + s * (-0.3302995 + s * (0.1801410 + s * (-0.0851330 + s * 0.0208351))));
  if (ay > ax) r = 1.57079632679489661923 - r;
  if (x < 0.0) r = kPi - r;
  return y < 0.0 ? -r : r;
}
}  // namespace detail

/// Smallest t >= 0 with |o + t u - c| = r; 0 when the origin is inside or on the circle; +inf on a miss.
/// u must be a unit vector.
double ray_circle(double ox, double oy, double ux, double uy, const Circle& c);

/// Smallest t >= 0 where the ray meets the closed segment [a, b]; +inf on a miss (see file comment for
/// the parallel and collinear cases). u must be a unit vector.
double ray_segment(double ox, double oy, double ux, double uy, const Segment& s);

/// Nearest hit of one ray from T_map_laser at laser-frame angle `angle`, up to range_max.
RayHit cast_ray(const Scene& scene, const Pose2& T_map_laser, double angle, double range_max);

/// General path: ray k from its own laser pose laser_poses[k] at laser-frame angle angles[k] (the robot
/// moves during a sweep). ranges/tags must hold n values.
void cast_rays(const Scene& scene, const Pose2* laser_poses, const double* angles, std::size_t n,
               double range_max, double* ranges, int* tags);

/// Fast path: one full scan from one laser pose. Each object is tested only against the rays inside the
/// angular sector it subtends from the laser origin (circles: centre bearing +- asin(r / d); segments:
/// between their end points' bearings), handling partial fans, fans of more than a turn and the +-pi seam.
/// Same results as cast_ray on every ray. ranges/tags must hold fan.n_rays values.
void cast_scan(const Scene& scene, const Pose2& T_map_laser, const RayFan& fan, double range_max,
               double* ranges, int* tags);

/// Batch of fast-path scans: scan k from T_map_laser = T_map_base[k] * T_base_laser; ranges/tags are
/// row-major n_poses x fan.n_rays.
void cast_scans(const Scene& scene, const Pose2* T_map_base, std::size_t n_poses, const Pose2& T_base_laser,
                const RayFan& fan, double range_max, double* ranges, int* tags);

}  // namespace beaconloc
