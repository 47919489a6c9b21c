// Private header of the core: the identification's "is this base position in the field" test,
// precomputed once per field. FieldTest(poly, margin).inside(x, y) == inside_polygon(poly, {x, y},
// margin) (identify.hpp) for every input, decided without inside_polygon's loops where that is safe:
//   box      the polygon's bounding box grown by margin + 1 um: outside it, inside_polygon is false
//            (its distance to the border exceeds the margin by far more than any rounding).
//   convex   (a simple convex polygon, finite margin >= 0) edge k from a_k to a_k+1 with the outward
//            unit normal n_k: s_k(p) = n_k . p - n_k . a_k is the signed distance of p to the edge's
//            line (> 0 outside). The polygon is the intersection of the half-planes s_k <= 0, so
//              max_k s_k < -tol           -> p inside (by more than tol from every edge): true;
//              max_k s_k > margin + tol   -> the distance from p to the polygon is >= max_k s_k: false;
//            and inside_polygon decides the band in between. tol = 1e-9 (1 + size), size = the
//            largest |coordinate| of the grown box: far above the rounding of s_k and of
//            inside_polygon's own tests (a few ulp of size) for the points the box lets through.
//   rect     (a convex polygon whose edges are all parallel to the axes: an axis-aligned rectangle
//            [x0, x1] x [y0, y1]) the same two tests, with s_k = x0 - x, x - x1, y0 - y, y - y1, as
//            comparisons against precomputed thresholds.
//   generic  (non-convex or degenerate polygons, a NaN / negative / infinite margin) inside_polygon.
// An empty field (fewer than 3 vertices) is "anywhere": inside() is true, as the identification's
// "no field" (inside_polygon itself returns false for it; see active()).
#pragma once
#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

#include "beaconloc/identify.hpp"

namespace beaconloc {
namespace detail {

class FieldTest {
 public:
  FieldTest() = default;
  /// poly must outlive the FieldTest (it is not copied).
  FieldTest(const std::vector<Vec2>& poly, double margin) : poly_(&poly), margin_(margin) {
    const size_t n = poly.size();
    active_ = n >= 3;
    if (!active_) return;
    bool finite = std::isfinite(margin);
    double x0 = poly[0].x, x1 = x0, y0 = poly[0].y, y1 = y0;
    for (const Vec2& v : poly) {
      finite = finite && std::isfinite(v.x) && std::isfinite(v.y);
      x0 = std::min(x0, v.x); x1 = std::max(x1, v.x); y0 = std::min(y0, v.y); y1 = std::max(y1, v.y);
    }
    // the box prefilter (not with a NaN / negative margin, nor with non-finite vertices)
    if (margin >= 0.0 && finite) {
      const double g = margin + 1e-6;
      bx0_ = x0 - g; bx1_ = x1 + g; by0_ = y0 - g; by1_ = y1 + g;
    }
    if (!finite || !(margin >= 0.0)) return;
    // convex and simple: every turn has the same sign, and the edge direction turns once round (its
    // x and y components change sign twice each; a star, winding k times, changes them 2k times)
    double area2 = 0.0;
    int sign = 0, flips_x = 0, flips_y = 0, last_x = 0, last_y = 0, first_x = 0, first_y = 0;
    for (size_t i = 0; i < n; ++i) {
      const Vec2 &a = poly[i], &b = poly[(i + 1) % n], &c = poly[(i + 2) % n];
      area2 += a.x * b.y - b.x * a.y;
      const double e1x = b.x - a.x, e1y = b.y - a.y, e2x = c.x - b.x, e2y = c.y - b.y;
      const double cr = e1x * e2y - e1y * e2x;
      const int sg = cr > 0 ? 1 : (cr < 0 ? -1 : 0);
      if (sg == 0 || (sign != 0 && sg != sign)) return;  // collinear / repeated vertex, or a reflex turn
      sign = sg;
      const int sx = e1x > 0 ? 1 : (e1x < 0 ? -1 : 0), sy = e1y > 0 ? 1 : (e1y < 0 ? -1 : 0);
      if (sx != 0) {
        flips_x += last_x != 0 && sx != last_x;
        last_x = sx;
        if (first_x == 0) first_x = sx;
      }
      if (sy != 0) {
        flips_y += last_y != 0 && sy != last_y;
        last_y = sy;
        if (first_y == 0) first_y = sy;
      }
    }
    flips_x += last_x != first_x;  // (cyclic: the last edge against the first)
    flips_y += last_y != first_y;
    if (flips_x > 2 || flips_y > 2) return;
    const double size = std::max(std::max(std::fabs(bx0_), std::fabs(bx1_)), std::max(std::fabs(by0_), std::fabs(by1_)));
    tol_ = 1e-9 * (1.0 + size);
    convex_ = true;
    bool axes = n == 4;
    for (size_t i = 0; i < n && axes; ++i) {
      const Vec2 &a = poly[i], &b = poly[(i + 1) % n];
      axes = a.x == b.x || a.y == b.y;
    }
    if (axes) {  // inside by more than tol / farther than margin + tol along an axis
      rect_ = true;
      in_x0_ = x0 + tol_; in_x1_ = x1 - tol_; in_y0_ = y0 + tol_; in_y1_ = y1 - tol_;
      out_x0_ = x0 - (margin + tol_); out_x1_ = x1 + (margin + tol_);
      out_y0_ = y0 - (margin + tol_); out_y1_ = y1 + (margin + tol_);
      return;
    }
    const double orient = area2 > 0 ? 1.0 : -1.0;  // +1: counter-clockwise
    edges_.resize(n);
    for (size_t i = 0; i < n; ++i) {
      const Vec2 &a = poly[i], &b = poly[(i + 1) % n];
      const double ex = b.x - a.x, ey = b.y - a.y, len = std::hypot(ex, ey);
      Edge& E = edges_[i];
      E.nx = orient * ey / len;  // outward: right of the edge when counter-clockwise
      E.ny = -orient * ex / len;
      E.c = E.nx * a.x + E.ny * a.y;
    }
  }

  /// A field is set (>= 3 vertices).
  bool active() const { return active_; }
  /// The polygon was found convex (the half-plane test is used).
  bool convex() const { return convex_; }
  /// ... and an axis-aligned rectangle (the threshold form of the test).
  bool rect() const { return rect_; }

  /// False when (x, y) is outside the box (so inside() is false); true otherwise, NaN included.
  bool in_box(double x, double y) const {
    return !((x < bx0_) | (x > bx1_) | (y < by0_) | (y > by1_));
  }

  /// inside_polygon(poly, {x, y}, margin); true when no field is set.
  bool inside(double x, double y) const {
    if (!active_) return true;
    if (x < bx0_ || x > bx1_ || y < by0_ || y > by1_) return false;  // (a NaN passes: tested below)
    if (!convex_) return inside_polygon(*poly_, {x, y}, margin_);
    if (!(std::isfinite(x) && std::isfinite(y))) return false;
    if (rect_) {
      if ((x > in_x0_) & (x < in_x1_) & (y > in_y0_) & (y < in_y1_)) return true;
      if ((x < out_x0_) | (x > out_x1_) | (y < out_y0_) | (y > out_y1_)) return false;
      return inside_polygon(*poly_, {x, y}, margin_);
    }
    double s = -std::numeric_limits<double>::infinity();
    for (const Edge& E : edges_) s = std::max(s, E.nx * x + E.ny * y - E.c);
    if (s < -tol_) return true;
    if (s > margin_ + tol_) return false;
    return inside_polygon(*poly_, {x, y}, margin_);
  }

 private:
  const std::vector<Vec2>* poly_ = nullptr;
  double margin_ = 0.0;
  bool active_ = false, convex_ = false, rect_ = false;
  double in_x0_ = 0, in_x1_ = 0, in_y0_ = 0, in_y1_ = 0, out_x0_ = 0, out_x1_ = 0, out_y0_ = 0, out_y1_ = 0;
  double bx0_ = -std::numeric_limits<double>::infinity(), bx1_ = std::numeric_limits<double>::infinity();
  double by0_ = -std::numeric_limits<double>::infinity(), by1_ = std::numeric_limits<double>::infinity();
  double tol_ = 0.0;
  struct Edge {
    double nx, ny, c;  // outward unit normal, n . a (a: the edge's first vertex)
  };
  std::vector<Edge> edges_;  // (convex, not a rectangle)
};

}  // namespace detail
}  // namespace beaconloc
