// Exact 2D ray casting (see raycast.hpp for the symbols and the semantics).
#include "beaconloc/raycast.hpp"

#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>

namespace beaconloc {
namespace {

constexpr double kTwoPi = 2.0 * kPi;
/// Distance (m) under which the origin counts as lying on a segment.
constexpr double kOnSegmentTol = 1e-10;
/// Relative tolerance of the parallel test and of the end-point parameter of a segment hit.
constexpr double kParamTol = 1e-12;
/// Extra half-width (rad) of every object's sector in the fast path, above the error of
/// detail::approx_atan2 (< 2e-5 rad); the exact per-ray test decides.
constexpr double kSectorMargin = 1e-4;

/// Ray from the origin of frame f (the circle centre c at f = o - c) along unit u: the circle formula.
///   |f + t u|^2 = r^2  ->  t^2 + 2 b t + cc = 0,  b = f.u,  cc = |f|^2 - r^2
inline double circle_t(double fx, double fy, double ux, double uy, double r) {
  const double cc = fx * fx + fy * fy - r * r;
  if (cc <= 0.0) return 0.0;  // origin inside or on the circle: blocked
  const double b = fx * ux + fy * uy;
  if (b >= 0.0) return kNoHitRange;  // centre behind the origin (roots have the sign of -b)
  double disc = b * b - cc;
  if (disc < 0.0) {
    // Grazing: a ray tangent in exact arithmetic may round to a tiny negative discriminant.
    if (disc < -1e-12 * std::max(b * b, r * r)) return kNoHitRange;
    disc = 0.0;
  }
  // Nearer root -b - sqrt(disc), written as cc / (-b + sqrt(disc)) to avoid cancellation.
  return cc / (-b + std::sqrt(disc));
}

/// Squared distance from the origin o to the segment a + s e, s in [0, 1]; w = a - o.
inline double origin_segment_dist2(double wx, double wy, double ex, double ey) {
  const double ee = ex * ex + ey * ey;
  double s = ee > 0.0 ? -(wx * ex + wy * ey) / ee : 0.0;
  s = std::min(1.0, std::max(0.0, s));
  const double px = wx + s * ex, py = wy + s * ey;
  return px * px + py * py;
}

/// Ray o + t u against the segment a + s e (w = a - o), origin known not to lie on the segment.
///   o + t u = a + s e  ->  t = (w x e) / (u x e),  s = (w x u) / (u x e)
inline double segment_t(double wx, double wy, double ex, double ey, double ux, double uy) {
  const double denom = ux * ey - uy * ex;
  const double elen = std::sqrt(ex * ex + ey * ey);
  if (std::fabs(denom) <= kParamTol * elen || elen == 0.0) {
    // Parallel (or a zero-length segment): a hit only when collinear, at the nearer end point ahead.
    const double off = wx * uy - wy * ux;  // signed distance of a from the ray's line
    if (std::fabs(off) > kOnSegmentTol) return kNoHitRange;
    const double t0 = wx * ux + wy * uy;
    const double t1 = (wx + ex) * ux + (wy + ey) * uy;
    const double t = std::min(t0, t1);
    return t >= 0.0 ? t : kNoHitRange;  // both ends have the same sign: the origin is off the segment
  }
  const double t = (wx * ey - wy * ex) / denom;
  if (t < 0.0) return kNoHitRange;
  const double s = (wx * uy - wy * ux) / denom;
  if (s < -kParamTol || s > 1.0 + kParamTol) return kNoHitRange;
  return t;
}

inline void require_finite(double v, const char* what) {
  if (!std::isfinite(v)) throw std::invalid_argument(std::string(what) + " must be finite");
}

void check_range_max(double range_max) {
  if (!(range_max > 0.0)) throw std::invalid_argument("range_max must be > 0 (it may be +inf)");
}

void check_pose(const Pose2& p, const char* what) {
  if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.theta))
    throw std::invalid_argument(std::string(what) + " must be finite");
}

void check_fan(const RayFan& fan) {
  if (fan.n_rays < 0) throw std::invalid_argument("n_rays must be >= 0");
  require_finite(fan.angle_min, "angle_min");
  if (!std::isfinite(fan.angle_increment) || fan.angle_increment == 0.0)
    throw std::invalid_argument("angle_increment must be finite and non-zero");
}

/// floor / ceil of a value known to lie well inside the int range (cheaper than libm without SSE4.1).
inline int ifloor(double x) {
  const int i = static_cast<int>(x);
  return i - (x < i);
}
inline int iceil(double x) {
  const int i = static_cast<int>(x);
  return i + (x > i);
}

/// Precomputed directions of a fan in the laser frame and the index arithmetic of sectors.
struct FanTable {
  const RayFan& fan;
  std::vector<double> c, s;
  double sign, ainc, span, amin;  ///< amin: angle_min reduced to [-pi, pi)

  explicit FanTable(const RayFan& f) : fan(f), c(f.n_rays), s(f.n_rays) {
    for (int i = 0; i < f.n_rays; ++i) {
      const double a = f.angle(i);
      c[i] = std::cos(a);
      s[i] = std::sin(a);
    }
    sign = f.angle_increment > 0.0 ? 1.0 : -1.0;
    ainc = std::fabs(f.angle_increment);
    span = (f.n_rays - 1) * ainc;
    amin = f.angle_min - kTwoPi * std::floor((f.angle_min + kPi) / kTwoPi);
  }

  /// Calls fn(i) for every ray i whose angle lies in the laser-frame sector [lo, lo + w] modulo 2 pi,
  /// for lo in [-2 pi, 2 pi] and w in [0, 2 pi]. Fan coordinate q(a) = sign * (a - angle_min) puts ray i
  /// at q = i * ainc, q in [0, span].
  template <class Fn>
  void for_sector(double lo, double w, Fn&& fn) const {
    if (fan.n_rays == 0) return;
    if (w >= kTwoPi) {
      for (int i = 0; i < fan.n_rays; ++i) fn(i);
      return;
    }
    double q = sign > 0.0 ? lo - amin : amin - (lo + w);  // in [-5 pi, 5 pi]
    while (q < 0.0) q += kTwoPi;
    while (q >= kTwoPi) q -= kTwoPi;
    const double span_i = span / ainc;
    for (double qa = q - kTwoPi; qa <= span; qa += kTwoPi) {
      const double qb = qa + w;
      if (qb < 0.0) continue;
      // Clamp before converting to int so that tiny increments cannot overflow.
      const int i0 = std::max(0, iceil(std::max(qa / ainc, -1.0)));
      const int i1 = std::min(fan.n_rays - 1, ifloor(std::min(qb / ainc, span_i + 1.0)));
      for (int i = i0; i <= i1; ++i) fn(i);
    }
  }
};

/// One fast-path scan with a prebuilt fan table.
void scan_with_table(const Scene& scene, const Pose2& T, const FanTable& tab, double range_max,
                     double* ranges, int* tags) {
  const int n = tab.fan.n_rays;
  std::fill(ranges, ranges + n, kNoHitRange);
  std::fill(tags, tags + n, kNoHitTag);
  const double ct = std::cos(T.theta), st = std::sin(T.theta);
  auto offer = [&](int i, double t, int tag) {
    if (t < ranges[i]) {
      ranges[i] = t;
      tags[i] = tag;
    }
  };
  // Objects in the laser frame: p_laser = R(-theta) (p_map - o).
  for (const Circle& cir : scene.circles) {
    const double dx = cir.cx - T.x, dy = cir.cy - T.y;
    const double lx = ct * dx + st * dy, ly = -st * dx + ct * dy;
    const double d2 = lx * lx + ly * ly, r2 = cir.r * cir.r;
    if (d2 <= r2) {  // blocked: every ray stops at t = 0
      for (int i = 0; i < n; ++i) offer(i, 0.0, cir.tag);
      continue;
    }
    const double d = std::sqrt(d2);
    if (d - cir.r > range_max) continue;
    const double beta = detail::approx_atan2(ly, lx);
    // Half-width asin(r / d) = atan2(r, sqrt(d^2 - r^2)), in [0, pi/2).
    const double alpha = detail::approx_atan2(cir.r, std::sqrt(d2 - r2)) + kSectorMargin;
    tab.for_sector(beta - alpha, 2.0 * alpha, [&](int i) {
      const double t = circle_t(-lx, -ly, tab.c[i], tab.s[i], cir.r);
      if (t < ranges[i]) offer(i, t, cir.tag);
    });
  }
  for (const Segment& seg : scene.segments) {
    const double ax = seg.x1 - T.x, ay = seg.y1 - T.y, bx = seg.x2 - T.x, by = seg.y2 - T.y;
    const double lax = ct * ax + st * ay, lay = -st * ax + ct * ay;
    const double lbx = ct * bx + st * by, lby = -st * bx + ct * by;
    const double ex = lbx - lax, ey = lby - lay;
    const double dist2 = origin_segment_dist2(lax, lay, ex, ey);
    if (dist2 <= kOnSegmentTol * kOnSegmentTol) {
      for (int i = 0; i < n; ++i) offer(i, 0.0, seg.tag);
      continue;
    }
    if (dist2 > range_max * range_max) continue;
    const double a1 = detail::approx_atan2(lay, lax), a2 = detail::approx_atan2(lby, lbx);
    double delta = a2 - a1;  // in (-2 pi, 2 pi): wrap to (-pi, pi]
    if (delta > kPi) delta -= kTwoPi;
    else if (delta <= -kPi) delta += kTwoPi;
    double lo, w;
    if (std::fabs(delta) > kPi - 1e-3) {  // origin (nearly) on the segment: test every ray
      lo = 0.0;
      w = kTwoPi;
    } else {
      lo = (delta >= 0.0 ? a1 : a2) - kSectorMargin;
      w = std::fabs(delta) + 2.0 * kSectorMargin;
    }
    // Per-segment constants of segment_t with the origin at the laser: w = a, t = (a x e) / (u x e).
    const double num_t = lax * ey - lay * ex;
    const double par_tol = kParamTol * std::sqrt(ex * ex + ey * ey);
    tab.for_sector(lo, w, [&](int i) {
      const double ux = tab.c[i], uy = tab.s[i];
      const double denom = ux * ey - uy * ex;
      double t;
      if (std::fabs(denom) <= par_tol) {
        t = segment_t(lax, lay, ex, ey, ux, uy);  // parallel or degenerate: the careful path
      } else {
        // t = num_t / denom and s = num_s / denom, tested without dividing: multiply through by |denom|.
        const double sg = denom > 0.0 ? 1.0 : -1.0, dn = sg * denom;
        const double nt = sg * num_t;
        if (nt < 0.0 || !(nt < ranges[i] * dn)) return;
        const double ns = sg * (lax * uy - lay * ux);
        if (ns < -kParamTol * dn || ns > (1.0 + kParamTol) * dn) return;
        t = nt / dn;
      }
      if (t < ranges[i]) offer(i, t, seg.tag);
    });
  }
  for (int i = 0; i < n; ++i) {
    if (ranges[i] > range_max) {
      ranges[i] = kNoHitRange;
      tags[i] = kNoHitTag;
    }
  }
}

}  // namespace

void Scene::validate() const {
  for (std::size_t k = 0; k < circles.size(); ++k) {
    const Circle& c = circles[k];
    if (!std::isfinite(c.cx) || !std::isfinite(c.cy) || !std::isfinite(c.r))
      throw std::invalid_argument("circle " + std::to_string(k) + ": coordinates must be finite");
    if (c.r < 0.0) throw std::invalid_argument("circle " + std::to_string(k) + ": radius must be >= 0");
  }
  for (std::size_t k = 0; k < segments.size(); ++k) {
    const Segment& s = segments[k];
    if (!std::isfinite(s.x1) || !std::isfinite(s.y1) || !std::isfinite(s.x2) || !std::isfinite(s.y2))
      throw std::invalid_argument("segment " + std::to_string(k) + ": coordinates must be finite");
  }
}

double ray_circle(double ox, double oy, double ux, double uy, const Circle& c) {
  return circle_t(ox - c.cx, oy - c.cy, ux, uy, c.r);
}

double ray_segment(double ox, double oy, double ux, double uy, const Segment& s) {
  const double wx = s.x1 - ox, wy = s.y1 - oy, ex = s.x2 - s.x1, ey = s.y2 - s.y1;
  if (origin_segment_dist2(wx, wy, ex, ey) <= kOnSegmentTol * kOnSegmentTol) return 0.0;
  return segment_t(wx, wy, ex, ey, ux, uy);
}

namespace {
RayHit cast_one(const Scene& scene, double ox, double oy, double heading, double range_max) {
  const double ux = std::cos(heading), uy = std::sin(heading);
  RayHit hit;
  for (const Circle& c : scene.circles) {
    const double t = ray_circle(ox, oy, ux, uy, c);
    if (t < hit.range) hit = {t, c.tag};
  }
  for (const Segment& s : scene.segments) {
    const double t = ray_segment(ox, oy, ux, uy, s);
    if (t < hit.range) hit = {t, s.tag};
  }
  if (hit.range > range_max) hit = RayHit{};
  return hit;
}
}  // namespace

RayHit cast_ray(const Scene& scene, const Pose2& T_map_laser, double angle, double range_max) {
  scene.validate();
  check_range_max(range_max);
  check_pose(T_map_laser, "T_map_laser");
  require_finite(angle, "angle");
  return cast_one(scene, T_map_laser.x, T_map_laser.y, T_map_laser.theta + angle, range_max);
}

void cast_rays(const Scene& scene, const Pose2* laser_poses, const double* angles, std::size_t n,
               double range_max, double* ranges, int* tags) {
  scene.validate();
  check_range_max(range_max);
  for (std::size_t k = 0; k < n; ++k) {
    check_pose(laser_poses[k], "laser pose");
    require_finite(angles[k], "ray angle");
  }
  for (std::size_t k = 0; k < n; ++k) {
    const Pose2& p = laser_poses[k];
    const RayHit h = cast_one(scene, p.x, p.y, p.theta + angles[k], range_max);
    ranges[k] = h.range;
    tags[k] = h.tag;
  }
}

void cast_scan(const Scene& scene, const Pose2& T_map_laser, const RayFan& fan, double range_max,
               double* ranges, int* tags) {
  scene.validate();
  check_range_max(range_max);
  check_fan(fan);
  check_pose(T_map_laser, "T_map_laser");
  const FanTable tab(fan);
  scan_with_table(scene, T_map_laser, tab, range_max, ranges, tags);
}

void cast_scans(const Scene& scene, const Pose2* T_map_base, std::size_t n_poses, const Pose2& T_base_laser,
                const RayFan& fan, double range_max, double* ranges, int* tags) {
  scene.validate();
  check_range_max(range_max);
  check_fan(fan);
  check_pose(T_base_laser, "T_base_laser");
  for (std::size_t k = 0; k < n_poses; ++k) check_pose(T_map_base[k], "T_map_base");
  const FanTable tab(fan);
  const std::size_t n = static_cast<std::size_t>(fan.n_rays);
  for (std::size_t k = 0; k < n_poses; ++k) {
    const Pose2 T = T_map_base[k] * T_base_laser;
    scan_with_table(scene, T, tab, range_max, ranges + k * n, tags + k * n);
  }
}

}  // namespace beaconloc
