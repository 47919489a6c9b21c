#include "beaconloc/visibility.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>

#include "beaconloc/deskew.hpp"
#include "beaconloc/ekf.hpp"
#include "exact_pose.hpp"
#include "fastmath.hpp"
#include "visibility_pool.hpp"

namespace beaconloc {

namespace {

/// std::lround(u) without the libm call: the nearest integer, halves away from zero (|u| < 2^31;
/// t = trunc(u) and u - t are exact).
inline int round_half_away(double u) {
  if (!(std::fabs(u) < 2147483647.0)) return static_cast<int>(std::lround(u));
  const double t = static_cast<double>(static_cast<long long>(u));
  const double f = u - t;
  return static_cast<int>(t) + (f >= 0.5 ? 1 : f <= -0.5 ? -1 : 0);
}

/// chi2_quantile_upper(dof, 1e-3), tabulated up to 128 degrees of freedom (the quantile is iterative).
double fit_bound(int dof) {
  struct Table {
    double q[129];
    Table() {
      for (int k = 1; k <= 128; ++k) q[k] = chi2_quantile_upper(k, 1e-3);
    }
  };
  static const Table t;
  return dof <= 128 ? t.q[dof] : chi2_quantile_upper(dof, 1e-3);
}

/// Whitened residuals of the joint fit (ScanMotion) at X = p[0..2], u = p[3..4], a = p[5..6]: two per
/// matched observation (C_i = L_i L_i^T, r = L_i^-1 e_i), then two of the velocity prior when n_p >= 5,
/// then two of the acceleration prior when n_p = 7. False when an observation's covariance is not
/// positive definite.
bool motion_residuals(const double* p, int n_p, const std::vector<int>& assignment, const Beacon* beacons,
                      const Pose2& T_base_laser, const ScanMotion& m, const double* Lu, double* r) {
  const Pose2 X{p[0], p[1], p[2]};
  const double v = n_p >= 5 ? p[3] : m.u0[0], w = n_p >= 5 ? p[4] : m.u0[1];
  const double av = n_p == 7 ? p[5] : 0.0, aw = n_p == 7 ? p[6] : 0.0;
  int k = 0;
  for (int i = 0; i < m.n_obs && i < static_cast<int>(assignment.size()); ++i) {
    const int j = assignment[static_cast<size_t>(i)];
    if (j < 0) continue;
    const double t = m.times[i];
    const Pose2 L = X * constant_velocity_pose(v + 0.5 * av * t, w + 0.5 * aw * t, t) * T_base_laser;
    const double dx = beacons[j].x - L.x, dy = beacons[j].y - L.y;
    const Observation& o = m.obs[i];
    const double er = o.range - std::sqrt(dx * dx + dy * dy);
    const double eb = std::remainder(o.bearing - (std::atan2(dy, dx) - L.theta), 2.0 * kPi);
    const double l00 = o.var_range > 0 ? std::sqrt(o.var_range) : NAN;
    if (!(l00 > 0)) return false;
    const double l10 = o.cov_range_bearing / l00, d = o.var_bearing - l10 * l10;
    if (!(d > 0)) return false;
    const double l11 = std::sqrt(d);
    r[k] = er / l00;
    r[k + 1] = (eb - l10 * r[k]) / l11;
    k += 2;
  }
  if (n_p >= 5) {  // L_u^-1 (u - u0), S_u = L_u L_u^T (Lu row-major lower)
    r[k] = (v - m.u0[0]) / Lu[0];
    r[k + 1] = (w - m.u0[1] - Lu[2] * r[k]) / Lu[3];
  }
  if (n_p == 7) {  // a / sigma_a
    r[k + 2] = av / std::sqrt(m.var_a[0]);
    r[k + 3] = aw / std::sqrt(m.var_a[1]);
  }
  return true;
}

/// Solve the symmetric positive definite n x n system A x = b (n <= 7) by Cholesky; false when singular.
bool solve_spd(double* A, double* b, int n) {
  for (int j = 0; j < n; ++j) {
    double d = A[j * n + j];
    for (int k = 0; k < j; ++k) d -= A[j * n + k] * A[j * n + k];
    if (!(d > 0) || !std::isfinite(d)) return false;
    d = std::sqrt(d);
    A[j * n + j] = d;
    for (int i = j + 1; i < n; ++i) {
      double t = A[i * n + j];
      for (int k = 0; k < j; ++k) t -= A[i * n + k] * A[j * n + k];
      A[i * n + j] = t / d;
    }
  }
  for (int i = 0; i < n; ++i) {
    double t = b[i];
    for (int k = 0; k < i; ++k) t -= A[i * n + k] * b[k];
    b[i] = t / A[i * n + i];
  }
  for (int i = n - 1; i >= 0; --i) {
    double t = b[i];
    for (int k = i + 1; k < n; ++k) t -= A[k * n + i] * b[k];
    b[i] = t / A[i * n + i];
  }
  return true;
}

}  // namespace

bool fit_with_motion(const Pose2& start, const std::vector<int>& assignment, const Beacon* beacons, int n_beacons,
                     const Pose2& T_base_laser, const ScanMotion& m, Pose2* pose, double velocity[2], double* cost,
                     double* cov_pose) {
  int n_m = 0;
  for (int i = 0; i < m.n_obs && i < static_cast<int>(assignment.size()); ++i) {
    const int j = assignment[static_cast<size_t>(i)];
    if (j >= n_beacons) return false;
    n_m += j >= 0;
  }
  if (n_m < 2) return false;
  // the velocity is free (with its prior) when S_u is positive definite, else held at u0
  double Lu[4] = {0, 0, 0, 0};
  int n_p = 3;
  if (m.S_u[0] > 0) {
    Lu[0] = std::sqrt(m.S_u[0]);
    Lu[2] = m.S_u[2] / Lu[0];
    const double d = m.S_u[3] - Lu[2] * Lu[2];
    if (d > 0) {
      Lu[3] = std::sqrt(d);
      n_p = 5;
      if (m.var_a[0] > 0 && m.var_a[1] > 0) n_p = 7;
    }
  }
  const int n_r = 2 * n_m + (n_p - 3);
  std::vector<double> r(n_r), r2(n_r), J(static_cast<size_t>(n_r) * n_p);
  double p[7] = {start.x, start.y, start.theta, m.u0[0], m.u0[1], 0.0, 0.0};
  auto sq = [](const std::vector<double>& v) {
    double t = 0;
    for (double x : v) t += x * x;
    return t;
  };
  if (!motion_residuals(p, n_p, assignment, beacons, T_base_laser, m, Lu, r.data())) return false;
  double c = sq(r);
  constexpr double kStep[7] = {1e-6, 1e-6, 1e-7, 1e-6, 1e-6, 1e-5, 1e-5};  // forward differences (m, m, rad, m/s, rad/s, m/s^2, rad/s^2)
  // the normal matrix A = J^T J and g = -J^T r at p (J by forward differences); false: a residual failed
  auto normal = [&](double* A, double* g) {
    for (int q = 0; q < n_p; ++q) {
      double pq[7] = {p[0], p[1], p[2], p[3], p[4], p[5], p[6]};
      pq[q] += kStep[q];
      if (!motion_residuals(pq, n_p, assignment, beacons, T_base_laser, m, Lu, r2.data())) return false;
      for (int k = 0; k < n_r; ++k) J[static_cast<size_t>(k) * n_p + q] = (r2[k] - r[k]) / kStep[q];
    }
    std::fill(A, A + 49, 0.0);
    std::fill(g, g + 7, 0.0);
    for (int k = 0; k < n_r; ++k)
      for (int a = 0; a < n_p; ++a) {
        g[a] -= J[static_cast<size_t>(k) * n_p + a] * r[k];
        for (int b = 0; b <= a; ++b) A[a * n_p + b] += J[static_cast<size_t>(k) * n_p + a] * J[static_cast<size_t>(k) * n_p + b];
      }
    for (int a = 0; a < n_p; ++a)
      for (int b = a + 1; b < n_p; ++b) A[a * n_p + b] = A[b * n_p + a];
    return true;
  };
  for (int it = 0; it < 8; ++it) {
    double A[49], g[7];
    if (!normal(A, g)) return false;
    if (!solve_spd(A, g, n_p)) break;
    double pn[7] = {p[0], p[1], p[2], p[3], p[4], p[5], p[6]};
    double big = 0;
    for (int a = 0; a < n_p; ++a) {
      if (!std::isfinite(g[a])) return false;
      pn[a] += g[a];
      big = std::max(big, std::fabs(g[a]));
    }
    if (!motion_residuals(pn, n_p, assignment, beacons, T_base_laser, m, Lu, r2.data())) return false;
    const double cn = sq(r2);
    if (!(cn < c)) break;  // no further decrease: the minimum to the differences' precision
    std::copy(pn, pn + 7, p);
    r.swap(r2);
    c = cn;
    if (big < 1e-9) break;
  }
  if (cov_pose != nullptr) {
    // columns e_0, e_1, e_2 of (J^T J)^-1: the marginal covariance of X
    double A[49], g[7], Af[49];
    bool ok = normal(A, g);
    for (int q = 0; q < 3 && ok; ++q) {
      std::copy(A, A + 49, Af);
      double e[7] = {0, 0, 0, 0, 0, 0, 0};
      e[q] = 1.0;
      ok = solve_spd(Af, e, n_p);
      for (int a = 0; a < 3 && ok; ++a) cov_pose[3 * a + q] = e[a];
    }
    if (!ok) std::fill(cov_pose, cov_pose + 9, NAN);
  }
  *pose = Pose2{p[0], p[1], wrap_angle(p[2])};
  velocity[0] = n_p >= 5 ? p[3] : m.u0[0];
  velocity[1] = n_p >= 5 ? p[4] : m.u0[1];
  *cost = c;
  return true;
}

void skew_widened_observations(const ScanMotion& m, const Pose2& T_base_laser, std::vector<Observation>& out) {
  out.assign(m.obs, m.obs + m.n_obs);
  if (m.n_obs == 0 || m.times == nullptr) return;
  double t_lo = m.times[0], t_hi = m.times[0];
  for (int i = 1; i < m.n_obs; ++i) {
    t_lo = std::min(t_lo, m.times[i]);
    t_hi = std::max(t_hi, m.times[i]);
  }
  const double tau = 0.5 * (t_lo + t_hi);
  // M = S_u + u0 u0^T (symmetric; S_u row-major)
  const double M00 = m.S_u[0] + m.u0[0] * m.u0[0], M01 = 0.5 * (m.S_u[1] + m.S_u[2]) + m.u0[0] * m.u0[1],
               M11 = m.S_u[3] + m.u0[1] * m.u0[1];
  // the laser's displacement in the stamp laser frame per unit v and per unit omega (per second), and
  // its turn per unit omega: the base moves (v t, 0) and turns omega t, the mount at (lx, ly, lth)
  const double cl = std::cos(T_base_laser.theta), sl = std::sin(T_base_laser.theta);
  const double dvx = cl, dvy = -sl;
  const double bwx = -T_base_laser.y, bwy = T_base_laser.x;
  const double dwx = cl * bwx + sl * bwy, dwy = -sl * bwx + cl * bwy;
  for (int i = 0; i < m.n_obs; ++i) {
    Observation& o = out[static_cast<size_t>(i)];
    if (!o.has_range() || !o.has_bearing() || !(o.range > 0)) continue;
    const double t = m.times[i] - tau;
    const double cb = std::cos(o.bearing), sb = std::sin(o.bearing);
    const double px = o.range * cb, py = o.range * sb;
    // the point in the moved laser frame: p' = R(-omega t) (p - displacement)
    const double av_x = -t * dvx, av_y = -t * dvy;                         // d p' / d v
    const double aw_x = -t * dwx + t * py, aw_y = -t * dwy - t * px;       // d p' / d omega
    const double J00 = cb * av_x + sb * av_y, J01 = cb * aw_x + sb * aw_y;  // range
    const double J10 = (-sb * av_x + cb * av_y) / o.range, J11 = (-sb * aw_x + cb * aw_y) / o.range;  // bearing
    const double a00 = J00 * M00 + J01 * M01, a01 = J00 * M01 + J01 * M11;
    const double a10 = J10 * M00 + J11 * M01, a11 = J10 * M01 + J11 * M11;
    o.var_range += 2.0 * (a00 * J00 + a01 * J01);
    o.cov_range_bearing += 2.0 * (a00 * J10 + a01 * J11);
    o.var_bearing += 2.0 * (a10 * J10 + a11 * J11);
  }
}

int count_seen_through(const Pose2& T_map_base, const LidarGeometry& g, const double* ranges, const Beacon* beacons,
                       int n_beacons, const std::vector<int>& beacon_of_obs, const RangeNoise& noise, int* n_hidden,
                       const double* intensities, double min_intensity, const double* velocity,
                       double time_increment) {
  const bool gate = intensities != nullptr && min_intensity > 0.0;
  const bool moving = velocity != nullptr && time_increment > 0.0 && (velocity[0] != 0.0 || velocity[1] != 0.0);
  const Pose2 T_laser_map = exact::inverse_exact(exact::compose_exact(T_map_base, g.T_base_laser));
  const bool full = g.full_circle();
  const double inc = g.angle_increment;
  int missed = 0, hidden = 0;
  double c, s;
  fastmath::sincos_fast(T_laser_map.theta, &s, &c);
  // the matched beacons as a bit mask (maps of up to 64 beacons; larger ones search the list)
  const bool use_mask = n_beacons <= 64;
  std::uint64_t matched = 0;
  std::vector<char> matched_flag;  // larger maps: a flag per beacon
  if (use_mask) {
    for (int b : beacon_of_obs)
      if (b >= 0 && b < 64) matched |= std::uint64_t{1} << b;
  } else {
    matched_flag.assign(static_cast<size_t>(n_beacons), 0);
    for (int b : beacon_of_obs)
      if (b >= 0 && b < n_beacons) matched_flag[static_cast<size_t>(b)] = 1;
  }
  const double ainc = std::fabs(inc);
  for (int j = 0; j < n_beacons; ++j) {
    if (use_mask ? ((matched >> j) & 1u) != 0 : matched_flag[static_cast<size_t>(j)] != 0) continue;
    Vec2 p{T_laser_map.x + c * beacons[j].x - s * beacons[j].y, T_laser_map.y + s * beacons[j].x + c * beacons[j].y};
    if (moving) {
      // from the sensor where it was when the rays at the beacon's bearing were taken
      double k = (std::atan2(p.y, p.x) - g.angle_min) / inc;
      if (full) {
        k = std::fmod(k, static_cast<double>(g.n_rays));
        if (k < 0) k += g.n_rays;
      }
      k = std::min(std::max(k, 0.0), static_cast<double>(g.n_rays - 1));
      const Pose2 L = (T_map_base * constant_velocity_pose(velocity[0], velocity[1], k * time_increment) *
                       g.T_base_laser).inverse();
      const double cl = std::cos(L.theta), sl = std::sin(L.theta);
      p = Vec2{L.x + cl * beacons[j].x - sl * beacons[j].y, L.y + sl * beacons[j].x + cl * beacons[j].y};
    }
    const double R = beacons[j].radius;
    const double r = std::sqrt(p.x * p.x + p.y * p.y);
    if (!(r - R > g.range_min + R) || !(r + R < g.range_max)) continue;
    const double phi = fastmath::atan2_fast(p.y, p.x);
    double tol = -1.0;  // max(3 sigma(r), 2 cm), computed at the first ray with a return (exp)
    // asin(min(1, R / r)) = atan(R / sqrt(r^2 - R^2)) for r > R (the range test above leaves r > 2 R
    // unless range_min < 0), pi / 2 otherwise: no libm call
    const double halfw = r > R ? fastmath::atan2_fast(R, std::sqrt((r - R) * (r + R))) : 0.5 * kPi;
    const double half = halfw - 0.5 * ainc;
    // rays whose angle lies within [phi - half, phi + half]; at least the nearest ray
    double u = (phi - g.angle_min) / inc;
    if (full) {
      const double n = static_cast<double>(g.n_rays);
      const double period = 2.0 * kPi / std::fabs(inc);
      if (!(u >= 0.0 && u < period)) {  // fmod(u, period) is u itself there
        u = std::fmod(u, period);
        if (u < 0) u += period;
      }
      if (u > n - 0.5) u -= period;  // beyond the last ray: the seam, nearest to ray 0
    }
    const int centre = round_half_away(u);
    const int span = half > 0 ? static_cast<int>(half / ainc) : 0;  // (truncation = floor for half > 0)
    // A beacon narrower than the ray spacing may fall between two rays: then no ray passes through it
    // (the nearest one passes beside it, |u - centre| rays off its centre) and the scan cannot see
    // through it. (With span > 0 every ray tested is within halfw of phi by construction.)
    if (span == 0 && std::fabs(u - centre) * ainc > halfw) continue;
    bool any = false, blocked = false, present = false;
    const int nr = g.n_rays;
    for (int q = -span; q <= span; ++q) {
      int k = centre + q;
      if (full) {
        if (k >= nr) k -= nr;        // one turn off at most (|q| <= span < n): no division
        else if (k < 0) k += nr;
        if (k < 0 || k >= nr) {
          k %= nr;
          if (k < 0) k += nr;
        }
      } else if (k < 0 || k >= nr) {
        continue;
      }
      any = true;
      const double z = ranges[k];
      if (!std::isfinite(z)) continue;
      if (tol < 0.0) tol = std::max(3.0 * fastmath::range_sigma_fast(noise, r), 0.02);
      if (z < r - R - tol) blocked = true;
      else if (z <= r + R + tol && (!gate || intensities[k] >= min_intensity)) present = true;
      if (blocked || present) break;  // hidden, not missed: the remaining rays cannot change that
    }
    if (any && !blocked && !present) ++missed;
    if (any && (blocked || present)) ++hidden;
  }
  if (n_hidden) *n_hidden = hidden;
  return missed;
}

bool fit_passes(double cost, int n_matched) { return cost <= fit_bound(std::max(1, 2 * n_matched - 3)); }

int select_with_scan_pool(std::vector<Hypothesis>& hyps, int n, const LidarGeometry& lidar, const double* ranges,
                          const Beacon* beacons, int n_beacons, const RangeNoise& noise, double miss_penalty,
                          double cost_margin, const double* intensities, double min_intensity, const ScanMotion* motion) {
  const bool moving = motion != nullptr && motion->active();
  // Two matches: dof = 2 * 2 - 3 = 1, so the bound is one number (computed once).
  static const double forced_2 = std::max(chi2_quantile_upper(1, 1e-9), 16.0);
  int n_kept = 0;  // the kept ones compacted to the front in order (swaps keep every element's buffers)
  for (int i = 0; i < n; ++i) {
    Hypothesis& h = hyps[i];
    if (!h.estimate.ok || !is_valid_covariance(h.estimate.cov)) continue;
    h.decision_cost = h.estimate.cost;
    h.motion_pose = h.estimate.pose;
    h.motion_velocity[0] = h.motion_velocity[1] = 0.0;
    const double* velocity = nullptr;
    if (moving) {
      Pose2 X;
      double u[2], cm;
      if (fit_with_motion(h.estimate.pose, h.beacon_of_obs, beacons, n_beacons, lidar.T_base_laser, *motion, &X, u,
                          &cm) &&
          cm < h.decision_cost) {
        h.decision_cost = cm;
        h.motion_pose = X;
        h.motion_velocity[0] = u[0];
        h.motion_velocity[1] = u[1];
        velocity = h.motion_velocity;
      }
    }
    // (docs/decisions.md, R5) two matches with a cost far beyond their chi-square: a forced match (a clutter object at nearly the
    // right distance from a beacon). Only for two: with three or more the pair distances cross-check each
    // other, and a moving robot's skewed scan inflates the cost of the right answer far beyond its
    // chi-square. Loose: detection covariances of far beacons with few points are optimistic.
    if (h.n_matched == 2 && h.decision_cost > forced_2) continue;
    int hidden = 0;
    h.n_missed = count_seen_through(h.motion_pose, lidar, ranges, beacons, n_beacons, h.beacon_of_obs, noise, &hidden,
                                    intensities, min_intensity, velocity, moving ? motion->time_increment : 0.0);
    // (docs/decisions.md, R3) two matches cannot be cross-checked: a clutter object at the right distance from one beacon fits as
    // well, so the fix is weak unless nothing else in the scan could be a beacon and no beacon is hidden
    int unexplained = 0;
    for (int b : h.beacon_of_obs) unexplained += b < 0;
    h.weak = h.n_matched <= 2 && (hidden > 0 || unexplained > 0);
    // the scan sees through as many places where beacons should stand as it has matches: not this pose
    if (contradicted_by_scan(h.n_matched, h.n_missed)) continue;
    h.score = scan_score(h.n_matched, h.n_missed, miss_penalty);
    if (i != n_kept) std::swap(hyps[n_kept], hyps[i]);
    ++n_kept;
  }
  // (ties, e.g. a symmetric layout's twins at exactly the same cost: by the assignment, so that the
  // order never depends on how the hypotheses came in)
  std::sort(hyps.begin(), hyps.begin() + n_kept, [](const Hypothesis& a, const Hypothesis& b) {
    if (a.score != b.score) return a.score > b.score;
    if (a.decision_cost != b.decision_cost) return a.decision_cost < b.decision_cost;
    return a.beacon_of_obs < b.beacon_of_obs;
  });
  if (n_kept == 0) return 0;
  const double best_score = hyps[0].score, best_cost = hyps[0].decision_cost;
  // The margin set B of docs/decisions.md.
  // The cost margin tells equally scored hypotheses apart only when the best one fits its measurements
  // (its cost within the 99.9 % chi-square quantile of 2 n_matched - 3 degrees of freedom). Beyond it
  // (a moving robot's skewed scan, a clutter object taken for a beacon) the costs say more about the
  // distortion than about the pose: the right pose can cost 2031 where its half-turned twin costs 135.
  // Then every hypothesis of the best score is equally good (ambiguous), never a confident pick.
  const bool best_fits = hypothesis_fits(hyps[0]);
  int n_out = 0;
  for (int i = 0; i < n_kept; ++i) {
    const Hypothesis& h = hyps[i];
    if (h.score >= best_score - 1e-9 && (!best_fits || h.decision_cost <= best_cost + cost_margin)) {
      if (i != n_out) std::swap(hyps[n_out], hyps[i]);
      ++n_out;
    }
  }
  return n_out;
}

std::vector<Hypothesis> select_with_scan(std::vector<Hypothesis> hyps, const LidarGeometry& lidar, const double* ranges,
                                         const Beacon* beacons, int n_beacons, const RangeNoise& noise,
                                         double miss_penalty, double cost_margin, const double* intensities,
                                         double min_intensity) {
  const int k = select_with_scan_pool(hyps, static_cast<int>(hyps.size()), lidar, ranges, beacons, n_beacons, noise,
                                      miss_penalty, cost_margin, intensities, min_intensity);
  hyps.resize(static_cast<size_t>(k));
  return hyps;
}

}  // namespace beaconloc
