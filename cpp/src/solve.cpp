// Pose solvers and Cramer-Rao bound; see solve.hpp for the model and symbols.
// The Gauss-Newton linearization is in solve_linearize.hpp (scalar, SSE2 and, chosen at run time on
// CPUs that have it, AVX2 + FMA).
#include "beaconloc/solve.hpp"

#include "fastmath.hpp"
#include "solve_linearize.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace beaconloc {
namespace {

using fastmath::wrap_fast;

using fastmath::atan2_fast;
using fastmath::sincos_fast;
using solve_detail::LinPoint;
using solve_detail::Normal;
using solve_detail::Prep;

#if defined(__GNUC__)
#define BEACONLOC_SOLVE_INLINE inline __attribute__((always_inline))
#else
#define BEACONLOC_SOLVE_INLINE inline
#endif

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr int kMaxStack = 16;  // observations solved without heap allocation

bool finite(double v) { return std::isfinite(v); }


/// The sensor mounting T_base_laser with its trigonometry evaluated once.
struct Mount {
  double lx, ly, lt, clt, slt;
  explicit Mount(const Pose2& T) : lx(T.x), ly(T.y), lt(T.theta) { sincos_fast(T.theta, &slt, &clt); }
  /// T_map_base = T_map_laser * T_base_laser^-1, given T_map_laser's heading cosine/sine.
  /// cs (optional) receives (cos, sin) of its heading.
  Pose2 base(double tx, double ty, double thL, double cL, double sL, double* cs = nullptr) const {
    const double cb = cL * clt + sL * slt, sb = sL * clt - cL * slt;  // R(thL - lt)
    if (cs) {
      cs[0] = cb;
      cs[1] = sb;
    }
    return {tx - (cb * lx - sb * ly), ty - (sb * lx + cb * ly), wrap_fast(thL - lt)};
  }
};

/// Validate and prepare observation i; mode 0 = all components, 1 = bearings only, 2 = ranges only.
/// Returns -1 on invalid input, 0 when nothing is used from it, 1 when prepared.
int prepare(const Observation& o, const Vec2& b, int mode, Prep& p) {
  const bool rn = std::isnan(o.range), bn = std::isnan(o.bearing);
  bool use_r = !rn && mode != 1, use_b = !bn && mode != 2;
  if (!use_r && !use_b) return 0;
  if (!finite(b.x) || !finite(b.y)) return -1;
  if (use_r && (!finite(o.range) || o.range < 0.0 || !finite(o.var_range) || o.var_range <= 0.0)) return -1;
  if (use_b && (!finite(o.bearing) || !finite(o.var_bearing) || o.var_bearing <= 0.0)) return -1;
  p.bx = b.x;
  p.by = b.y;
  p.has_r = use_r;
  p.has_b = use_b;
  p.r = use_r ? o.range : 0.0;
  p.mc = 1.0;
  p.ms = 0.0;
  if (use_b) sincos_fast(o.bearing, &p.ms, &p.mc);
  if (use_r && use_b) {
    if (!finite(o.cov_range_bearing)) return -1;
    const double det = o.var_range * o.var_bearing - o.cov_range_bearing * o.cov_range_bearing;
    if (!(det > 1e-12 * o.var_range * o.var_bearing)) return -1;  // not positive definite
    const double idet = 1.0 / det;
    p.wrr = o.var_bearing * idet;
    p.wbb = o.var_range * idet;
    p.wrb = -o.cov_range_bearing * idet;
  } else {
    p.wrr = use_r ? 1.0 / o.var_range : 0.0;
    p.wbb = use_b ? 1.0 / o.var_bearing : 0.0;
    p.wrb = 0.0;
  }
  return 1;
}

/// Solve (H + lambda diag H) d = g with the adjugate (one division); false when (numerically)
/// singular: det / (h00 h11 h22) (1 for a diagonal matrix, 0 for a singular one) below 1e-11.
/// adj (upper triangle of the adjugate, as h) and id = 1 / det are left for the covariance: with
/// lambda = 0, adj * id is the inverse of H.
/// Inlined (forced with GCC and Clang) so that d stays in registers: an out-of-line call stores it one
/// double at a time and the caller's wider reloads cannot be forwarded from those stores.
BEACONLOC_SOLVE_INLINE bool solve3(const double* h, const double* g, double lambda, double* d, double* adj, double& id) {
  const double a = h[0] * (1 + lambda), b = h[1], c = h[2], e = h[3] * (1 + lambda), f = h[4], k = h[5] * (1 + lambda);
  if (!(a > 0 && e > 0 && k > 0)) return false;
  const double c00 = e * k - f * f, c01 = c * f - b * k, c02 = b * f - c * e;
  const double c11 = a * k - c * c, c12 = b * c - a * f, c22 = a * e - b * b;
  const double det = a * c00 + b * c01 + c * c02;
  if (!(det > 1e-11 * a * e * k)) return false;
  id = 1.0 / det;
  d[0] = (c00 * g[0] + c01 * g[1] + c02 * g[2]) * id;
  d[1] = (c01 * g[0] + c11 * g[1] + c12 * g[2]) * id;
  d[2] = (c02 * g[0] + c12 * g[1] + c22 * g[2]) * id;
  adj[0] = c00; adj[1] = c01; adj[2] = c02; adj[3] = c11; adj[4] = c12; adj[5] = c22;
  return finite(d[0]) && finite(d[1]) && finite(d[2]);
}

/// Adjugate (upper triangle, as h) and id = 1 / det of the symmetric 3x3 h; false when det is not
/// positive and finite (the test of inverse3).
BEACONLOC_SOLVE_INLINE bool adjugate3(const double* h, double* adj, double& id) {
  const double a = h[0], b = h[1], c = h[2], d = h[3], e = h[4], f = h[5];
  adj[0] = d * f - e * e; adj[1] = c * e - b * f; adj[2] = b * e - c * d;
  adj[3] = a * f - c * c; adj[4] = b * c - a * e; adj[5] = a * d - b * b;
  const double det = a * adj[0] + b * adj[1] + c * adj[2];
  if (!(det > 0) || !finite(det)) return false;
  id = 1.0 / det;
  return true;
}

/// Inverse of the symmetric 3x3 h (upper triangle) into cov; false when singular.
bool inverse3(const double* h, Cov3& cov) {
  const double a = h[0], b = h[1], c = h[2], d = h[3], e = h[4], f = h[5];
  const double c00 = d * f - e * e, c01 = c * e - b * f, c02 = b * e - c * d;
  const double c11 = a * f - c * c, c12 = b * c - a * e, c22 = a * d - b * b;
  const double det = a * c00 + b * c01 + c * c02;
  if (!(det > 0) || !finite(det)) return false;
  const double id = 1.0 / det;
  cov.m[0] = c00 * id; cov.m[1] = c01 * id; cov.m[2] = c02 * id;
  cov.m[3] = c01 * id; cov.m[4] = c11 * id; cov.m[5] = c12 * id;
  cov.m[6] = c02 * id; cov.m[7] = c12 * id; cov.m[8] = c22 * id;
  for (double v : cov.m)
    if (!finite(v)) return false;
  return true;
}

/// A failed solve (ok = false) with its bookkeeping.
PoseEstimate failed(int n_used, int iterations) {
  PoseEstimate out;
  out.n_used = n_used;
  out.iterations = iterations;
  return out;
}

/// Gauss-Newton with lazy Levenberg-Marquardt damping from X0 on prepared observations.
/// Two normal-equation buffers: the current linearization and the last accepted one (swapped, not copied).
/// cs0 (optional): (cos, sin) of X0.theta, already known from the start's solver.
PoseEstimate gauss_newton(const Prep* p, int n, const Mount& M, Pose2 X, const SolveOptions& opts,
                          const double* cs0 = nullptr) {
  if (!finite(X.x) || !finite(X.y) || !finite(X.theta)) return failed(n, 0);
  Normal buf[2];
  int cur = 0;                   // buf[cur] receives the next linearization, buf[cur ^ 1] is the last accepted
  const Normal* N = &buf[0];     // the normal equations of the step just taken
  double adj[6], id = 0.0;       // their adjugate and 1 / det (solve3)
  double lambda_used = 0.0;      // the damping of that step
  Pose2 Xprev = X;
  double lambda = opts.lambda_initial;
  const int max_it = std::max(1, opts.max_iterations);
  bool converged = false;
  int it = 0;
  double c, s;  // (cos, sin) X.theta: updated by rotation with each step (below)
  if (cs0) {
    c = cs0[0];
    s = cs0[1];
  } else {
    sincos_fast(X.theta, &s, &c);
  }
  double cprev = c, sprev = s;
  for (; it < max_it; ++it) {
    Normal& Nc = buf[cur];
    const LinPoint L = solve_detail::lin_point(X.x, X.y, c, s, M.lx, M.ly, M.clt, M.slt);
    if (!solve_detail::linearize(p, n, L, Nc) || !finite(Nc.cost)) {
      if (it == 0) return failed(n, 0);
      Nc.cost = std::numeric_limits<double>::infinity();
    }
    const Normal& Np = buf[cur ^ 1];
    if (it > 0 && !(Nc.cost <= Np.cost * (1.0 + 1e-12) + 1e-300)) {
      // the last step increased the cost: go back and damp
      X = Xprev;
      c = cprev;
      s = sprev;
      N = &Np;
      lambda = std::max(lambda * 10.0, 1e-4);
      if (lambda > 1e8) break;
    } else {
      lambda *= 0.1;
      if (lambda < 1e-12) lambda = 0.0;
      N = &Nc;
      Xprev = X;
      cprev = c;
      sprev = s;
      cur ^= 1;
    }
    double d[3];
    if (!solve3(N->h, N->g, lambda, d, adj, id)) return failed(n, 0);
    lambda_used = lambda;
    X.x += d[0];
    X.y += d[1];
    X.theta = wrap_fast(X.theta + d[2]);
    // converged: every component below the absolute tolerance, or the step is a negligible
    // fraction of the estimate's own uncertainty (d^T H d, a squared Mahalanobis length)
    const double* h = N->h;
    const double q = d[0] * (h[0] * d[0] + 2 * h[1] * d[1] + 2 * h[2] * d[2]) + d[1] * (h[3] * d[1] + 2 * h[4] * d[2]) +
                     h[5] * d[2] * d[2];
    if ((std::fabs(d[0]) < opts.tolerance && std::fabs(d[1]) < opts.tolerance && std::fabs(d[2]) < opts.tolerance) ||
        q < opts.step_chi2) {
      converged = true;
      ++it;
      break;
    }
    // (cos, sin) of the new heading: the old ones turned by d[2] (series of sin and cos to d^7 and
    // d^8: truncation below 1e-19 for |d[2]| < 1/32; no range reduction), else from X.theta
    const double t = d[2];
    if (std::fabs(t) < 0.03125) {
      const double t2 = t * t;
      const double sd = t - t * t2 * ((1.0 / 6) - t2 * ((1.0 / 120) - t2 * (1.0 / 5040)));
      const double cd = 1.0 - t2 * (0.5 - t2 * ((1.0 / 24) - t2 * ((1.0 / 720) - t2 * (1.0 / 40320))));
      const double cn = c * cd - s * sd, sn = s * cd + c * sd;
      c = cn;
      s = sn;
    } else {
      sincos_fast(X.theta, &s, &c);
    }
  }
  if (!converged) return failed(n, it);
  // cov = H^-1 at the last linearization: the undamped solve's adjugate when the last step had no
  // damping, else that of H itself (as inverse3)
  if (lambda_used != 0.0 && !adjugate3(N->h, adj, id)) return failed(n, it);
  if (!(id > 0.0)) return failed(n, it);  // det overflowed
  const double v0 = adj[0] * id, v1 = adj[1] * id, v2 = adj[2] * id, v3 = adj[3] * id, v4 = adj[4] * id,
               v5 = adj[5] * id;
  if (!(finite(v0) && finite(v1) && finite(v2) && finite(v3) && finite(v4) && finite(v5))) return failed(n, it);
  // built in place from values in registers: no zero-filled struct, no copy of one through memory
  return PoseEstimate{X,
                      Cov3{{v0, v1, v2, v1, v3, v4, v2, v4, v5}},
                      finite(X.x) && finite(X.y) && finite(X.theta) && finite(N->cost),
                      n,
                      it,
                      N->cost};
}

/// Closed form (weighted 2-D Kabsch) on prepared observations that have both range and bearing.
/// Weight of observation i: w_i = 1 / (var_r + r^2 var_b), the inverse of the mean variance of its
/// laser-frame centre over two axes (var_r = 1 / wrr, var_b = 1 / wbb: the correlation is left out),
/// so that a far beacon's loose centre pulls the start less than a near one's.
/// One pass: the weighted moments are taken about the first such observation's q and b (for
/// conditioning) and centred at the end. cs (optional) receives (cos, sin) of X.theta.
bool closed_form_prepared(const Prep* p, int n, const Mount& M, Pose2& X, double* cs = nullptr) {
  int i0 = 0;
  while (i0 < n && !(p[i0].has_r && p[i0].has_b)) ++i0;
  if (i0 == n) return false;
  const double ox = p[i0].r * p[i0].mc, oy = p[i0].r * p[i0].ms, obx = p[i0].bx, oby = p[i0].by;
  double W = 0, sqx = 0, sqy = 0, sbx = 0, sby = 0, sdot = 0, scross = 0, sqq = 0, sbb = 0;
  int m = 0;
  for (int i = i0; i < n; ++i) {
    const Prep& o = p[i];
    if (!(o.has_r && o.has_b)) continue;
    const double wi = o.wrr * o.wbb / (o.wbb + o.r * o.r * o.wrr);  // 1 / (1/wrr + r^2/wbb)
    if (!(wi > 0.0 && wi < 1e300)) return false;
    const double qx = o.r * o.mc - ox, qy = o.r * o.ms - oy, bx = o.bx - obx, by = o.by - oby;
    const double wqx = wi * qx, wqy = wi * qy;
    W += wi;
    sqx += wqx;
    sqy += wqy;
    sbx += wi * bx;
    sby += wi * by;
    sdot += wqx * bx + wqy * by;
    scross += wqx * by - wqy * bx;
    sqq += wqx * qx + wqy * qy;
    sbb += wi * (bx * bx + by * by);
    ++m;
  }
  if (m < 2) return false;
  const double iW = 1.0 / W, mqx = sqx * iW, mqy = sqy * iW, mbx = sbx * iW, mby = sby * iW;
  // centred moments: sum w (q - mq) . (b - mb) = sum w q . b - W mq . mb, etc.
  sdot -= sqx * mbx + sqy * mby;
  scross -= sqx * mby - sqy * mbx;
  const double nq = sqq - (sqx * mqx + sqy * mqy), nb = sbb - (sbx * mbx + sby * mby);
  const double h = std::sqrt(sdot * sdot + scross * scross);
  if (!(nq > 1e-12 * W) || !(nb > 1e-12 * W) || !(h > 1e-9 * std::sqrt(nq * nb))) return false;
  const double c = sdot / h, s = scross / h;
  const double qx = ox + mqx, qy = oy + mqy;
  X = M.base(obx + mbx - (c * qx - s * qy), oby + mby - (s * qx + c * qy), atan2_fast(scross, sdot), c, s, cs);
  return finite(X.x) && finite(X.y) && finite(X.theta);
}

/// Small buffer: stack storage for up to kMaxStack observations, heap beyond.
struct PrepBuf {
  Prep stack[kMaxStack];
  std::vector<Prep> heap;
  Prep* data;
  explicit PrepBuf(int n) {
    if (n > kMaxStack) {
      heap.resize(static_cast<size_t>(n));
      data = heap.data();
    } else {
      data = stack;
    }
  }
};

/// Prepare all n observations; returns the number prepared or -1 on invalid input.
int prepare_all(const Observation* obs, const Vec2* b, int n, int mode, Prep* out) {
  int m = 0;
  for (int i = 0; i < n; ++i) {
    const int r = prepare(obs[i], b[i], mode, out[m]);
    if (r < 0) return -1;
    m += r;
  }
  return m;
}

Pose2 base_from_laser(const Pose2& T_map_laser, const Pose2& T_base_laser) {
  return T_map_laser * T_base_laser.inverse();
}

/// Best ToTal start from the bearings in obs: tries triples (up to 12 bearings), keeps smallest 1/|D|.
bool total_start(const Observation* obs, const Vec2* b, int n, const Pose2& T_base_laser, Pose2& X) {
  int idx[12];
  int m = 0;
  for (int i = 0; i < n && m < 12; ++i)
    if (finite(obs[i].bearing)) idx[m++] = i;
  bool found = false;
  double best = std::numeric_limits<double>::infinity();
  for (int i = 0; i < m; ++i)
    for (int j = i + 1; j < m; ++j)
      for (int k = j + 1; k < m; ++k) {
        const double a[3] = {obs[idx[i]].bearing, obs[idx[j]].bearing, obs[idx[k]].bearing};
        const Vec2 bb[3] = {b[idx[i]], b[idx[j]], b[idx[k]]};
        const TotalResult t = total_triangulate(a, bb, T_base_laser);
        if (t.ok && t.inv_abs_d < best) {
          best = t.inv_abs_d;
          X = t.T_map_base;
          found = true;
        }
      }
  return found;
}

}  // namespace

PoseEstimate closed_form_pose(const Observation* obs, const Vec2* b, int n, const Pose2& T_base_laser) {
  PoseEstimate out;
  if (!obs || !b || n < 2) return out;
  if (!finite(T_base_laser.x) || !finite(T_base_laser.y) || !finite(T_base_laser.theta)) return out;
  PrepBuf buf(n);
  const int m = prepare_all(obs, b, n, 0, buf.data);
  if (m < 2) return out;
  const Mount M(T_base_laser);
  Pose2 X;
  if (!closed_form_prepared(buf.data, m, M, X)) return out;
  // T_map_laser = X * T_base_laser
  double c, s;
  sincos_fast(X.theta, &s, &c);
  const double tx = X.x + c * M.lx - s * M.ly, ty = X.y + s * M.lx + c * M.ly;
  const double cL = c * M.clt - s * M.slt, sL = s * M.clt + c * M.slt;
  double cost = 0;
  int used = 0;
  for (int i = 0; i < m; ++i) {
    const Prep& p = buf.data[i];
    if (!(p.has_r && p.has_b)) continue;
    const double qx = p.r * p.mc, qy = p.r * p.ms;
    const Vec2 pm{tx + cL * qx - sL * qy, ty + sL * qx + cL * qy};
    cost += (pm.x - p.bx) * (pm.x - p.bx) + (pm.y - p.by) * (pm.y - p.by);
    ++used;
  }
  out.pose = X;
  out.n_used = used;
  out.cost = cost;
  out.ok = true;
  return out;
}

PositionEstimate trilaterate(const Observation* obs, const Vec2* b, int n) {
  PositionEstimate out;
  if (!obs || !b || n < 3) return out;
  int first = -1, m = 0;
  // normal equations of A t = c, rows a_i = 2 (b_i - b_1), c_i = |b_i|^2 - |b_1|^2 - (r_i^2 - r_1^2);
  // shifted to b_1 as origin for conditioning: t = b_1 + u, rows 2 (b_i - b_1)^T u = |b_i - b_1|^2 - (r_i^2 - r_1^2)
  double m00 = 0, m01 = 0, m11 = 0, v0 = 0, v1 = 0;
  double ox = 0, oy = 0, r1 = 0;
  for (int i = 0; i < n; ++i) {
    const Observation& o = obs[i];
    if (std::isnan(o.range)) continue;
    if (!finite(o.range) || o.range < 0 || !finite(b[i].x) || !finite(b[i].y)) return out;
    ++m;
    if (first < 0) {
      first = i;
      ox = b[i].x;
      oy = b[i].y;
      r1 = o.range;
      continue;
    }
    const double ax = 2 * (b[i].x - ox), ay = 2 * (b[i].y - oy);
    const double c = 0.25 * (ax * ax + ay * ay) - (o.range * o.range - r1 * r1);
    m00 += ax * ax;
    m01 += ax * ay;
    m11 += ay * ay;
    v0 += ax * c;
    v1 += ay * c;
  }
  if (m < 3) return out;
  const double det = m00 * m11 - m01 * m01, tr = m00 + m11;
  if (!(det > 1e-10 * tr * tr)) return out;  // collinear beacons: rank deficient
  out.p = {ox + (m11 * v0 - m01 * v1) / det, oy + (m00 * v1 - m01 * v0) / det};
  out.n_used = m;
  out.ok = finite(out.p.x) && finite(out.p.y);
  return out;
}

PositionEstimate solve_position(const Observation* obs, const Vec2* b, int n, const Vec2* initial,
                                const SolveOptions& opts) {
  PositionEstimate out;
  if (!obs || !b || n < 3) return out;
  PrepBuf buf(n);
  const int m = prepare_all(obs, b, n, 2, buf.data);
  if (m < 3) return out;
  Vec2 t;
  if (initial) {
    t = *initial;
  } else {
    const PositionEstimate tri = trilaterate(obs, b, n);
    if (!tri.ok) return out;
    t = tri.p;
  }
  if (!finite(t.x) || !finite(t.y)) return out;
  const Prep* p = buf.data;
  double lambda = opts.lambda_initial, prev_cost = std::numeric_limits<double>::infinity();
  Vec2 tprev = t;
  double H[3] = {0, 0, 0}, Hp[3] = {0, 0, 0}, g[2], gp[2] = {0, 0}, cost = 0;
  bool converged = false;
  int it = 0;
  for (; it < std::max(1, opts.max_iterations); ++it) {
    H[0] = H[1] = H[2] = g[0] = g[1] = cost = 0;
    bool good = true;
    for (int i = 0; i < m; ++i) {
      const double dx = p[i].bx - t.x, dy = p[i].by - t.y, r = std::hypot(dx, dy);
      if (!(r > 1e-9)) {
        good = false;
        break;
      }
      const double a0 = -dx / r, a1 = -dy / r, e = p[i].r - r, w = p[i].wrr;
      H[0] += w * a0 * a0;
      H[1] += w * a0 * a1;
      H[2] += w * a1 * a1;
      g[0] += w * a0 * e;
      g[1] += w * a1 * e;
      cost += w * e * e;
    }
    if (!good) {
      if (it == 0) return out;
      cost = std::numeric_limits<double>::infinity();
    }
    if (it > 0 && !(cost <= prev_cost * (1 + 1e-12) + 1e-300)) {
      t = tprev;
      std::copy(Hp, Hp + 3, H);
      g[0] = gp[0];
      g[1] = gp[1];
      cost = prev_cost;
      lambda = std::max(lambda * 10, 1e-4);
      if (lambda > 1e8) break;
    } else {
      lambda *= 0.1;
      if (lambda < 1e-12) lambda = 0;
      std::copy(H, H + 3, Hp);
      gp[0] = g[0];
      gp[1] = g[1];
      prev_cost = cost;
      tprev = t;
    }
    const double a = H[0] * (1 + lambda), c = H[2] * (1 + lambda), bb = H[1];
    const double det = a * c - bb * bb;
    if (!(det > 1e-12 * a * c)) return out;
    const double d0 = (c * g[0] - bb * g[1]) / det, d1 = (a * g[1] - bb * g[0]) / det;
    t.x += d0;
    t.y += d1;
    if (std::fabs(d0) < opts.tolerance && std::fabs(d1) < opts.tolerance) {
      converged = true;
      ++it;
      break;
    }
  }
  out.iterations = it;
  if (!converged) return out;
  const double det = H[0] * H[2] - H[1] * H[1];
  if (!(det > 0)) return out;
  out.cov[0] = H[2] / det;
  out.cov[1] = out.cov[2] = -H[1] / det;
  out.cov[3] = H[0] / det;
  out.p = t;
  out.cost = cost;
  out.n_used = m;
  out.ok = finite(t.x) && finite(t.y) && finite(cost);
  return out;
}

TotalResult total_triangulate(const double alpha[3], const Vec2 b[3], const Pose2& T_base_laser) {
  TotalResult out;
  const double x1 = b[0].x - b[1].x, y1 = b[0].y - b[1].y;
  const double x3 = b[2].x - b[1].x, y3 = b[2].y - b[1].y;
  const bool offset = T_base_laser.x != 0.0 || T_base_laser.y != 0.0;
  double s12, c12, s23, c23, sbeta = 0.0, cbeta = 1.0;
  if (offset) sincos_fast(alpha[0] + T_base_laser.theta, &sbeta, &cbeta);
  sincos_fast(alpha[1] - alpha[0], &s12, &c12);
  sincos_fast(alpha[2] - alpha[1], &s23, &c23);
  if (s12 == 0.0 || s23 == 0.0) return out;
  const double T12 = c12 / s12, T23 = c23 / s23;
  const double den = T12 + T23;
  if (den == 0.0) return out;
  const double T31 = (1.0 - T12 * T23) / den;
  const double x12 = x1 + T12 * y1, y12 = y1 - T12 * x1;
  const double x23 = x3 - T23 * y3, y23 = y3 + T23 * x3;
  const double x31 = (x3 + x1) + T31 * (y3 - y1), y31 = (y3 + y1) - T31 * (x3 - x1);
  const double k31 = x1 * x3 + y1 * y3 + T31 * (x1 * y3 - x3 * y1);
  const double D = (x12 - x23) * (y23 - y31) - (y12 - y23) * (x23 - x31);
  if (D == 0.0 || !finite(D)) return out;
  const double iD = 1.0 / D;
  const double x = b[1].x + k31 * (y12 - y23) * iD, y = b[1].y + k31 * (x23 - x12) * iD;
  // laser heading from beacon 1, then the base pose through the mounting
  const double thL = atan2_fast(b[0].y - y, b[0].x - x) - alpha[0];
  if (!offset) {
    out.T_map_base = {x, y, wrap_fast(thL - T_base_laser.theta)};
  } else {
    // R(theta_base) with theta_base = psi - beta, psi = atan2(b_1 - t), beta = alpha_1 + ltheta:
    // from the unit vector to b_1 and (cos, sin) beta, off the critical path of the atan2
    const double ux = b[0].x - x, uy = b[0].y - y, iu = 1.0 / std::sqrt(ux * ux + uy * uy);
    const double cp = ux * iu, sp = uy * iu;
    const double c = cp * cbeta + sp * sbeta, s = sp * cbeta - cp * sbeta;
    out.T_map_base = {x - (c * T_base_laser.x - s * T_base_laser.y), y - (s * T_base_laser.x + c * T_base_laser.y),
                      wrap_fast(thL - T_base_laser.theta)};
  }
  out.inv_abs_d = std::fabs(iD);
  out.ok = finite(out.T_map_base.x) && finite(out.T_map_base.y) && finite(out.T_map_base.theta);
  return out;
}

PoseEstimate solve_pose(const Observation* obs, const Vec2* b, int n, const Pose2& T_base_laser,
                        const Pose2* initial, const SolveOptions& opts) {
  if (!obs || !b || n < 1) return {};
  if (!finite(T_base_laser.x) || !finite(T_base_laser.y) || !finite(T_base_laser.theta)) return {};
  PrepBuf buf(n);
  const int m = prepare_all(obs, b, n, 0, buf.data);
  if (m < 2) return {};
  int n_rb = 0, n_r = 0, n_b = 0;
  for (int i = 0; i < m; ++i) {
    n_r += buf.data[i].has_r;
    n_b += buf.data[i].has_b;
    n_rb += buf.data[i].has_r && buf.data[i].has_b;
  }
  if (n_b == 0 || n_r + n_b < 3) return {};  // heading unobservable / fewer scalars than unknowns
  const Mount M(T_base_laser);
  Pose2 X;
  double cs[2];
  const double* cs0 = nullptr;
  if (initial) {
    X = *initial;
  } else if (n_rb >= 2) {
    if (!closed_form_prepared(buf.data, m, M, X, cs)) return {};
    cs0 = cs;
  } else if (n_b >= 3 && total_start(obs, b, n, T_base_laser, X)) {
  } else if (n_r >= 3) {
    const PositionEstimate tri = trilaterate(obs, b, n);
    if (!tri.ok) return {};
    int k = 0;
    while (!finite(obs[k].bearing)) ++k;
    const double thL = std::atan2(b[k].y - tri.p.y, b[k].x - tri.p.x) - obs[k].bearing;
    X = base_from_laser({tri.p.x, tri.p.y, wrap_angle(thL)}, T_base_laser);
  } else {
    return {};
  }
  return gauss_newton(buf.data, m, M, X, opts, cs0);
}

PoseEstimate triangulate_ls(const Observation* obs, const Vec2* b, int n, const Pose2& T_base_laser,
                            const Pose2* initial, const SolveOptions& opts) {
  PoseEstimate out;
  if (!obs || !b || n < 3) return out;
  if (!finite(T_base_laser.x) || !finite(T_base_laser.y) || !finite(T_base_laser.theta)) return out;
  PrepBuf buf(n);
  const int m = prepare_all(obs, b, n, 1, buf.data);
  if (m < 3) return out;
  Pose2 X;
  if (initial) {
    X = *initial;
  } else if (!total_start(obs, b, n, T_base_laser, X)) {
    return out;
  }
  return gauss_newton(buf.data, m, Mount(T_base_laser), X, opts);
}

Bound crlb(const Pose2& T_map_base, const Vec2* b, int n, const Pose2& T_base_laser,
           const double* sigma_r, const double* sigma_phi) {
  Bound out;
  if (!b || !sigma_r || !sigma_phi || n < 1) return out;
  if (!finite(T_map_base.x) || !finite(T_map_base.y) || !finite(T_map_base.theta)) return out;
  if (!finite(T_base_laser.x) || !finite(T_base_laser.y) || !finite(T_base_laser.theta)) return out;
  // Fisher information = J^T W J of the model at the truth: reuse the solver's linearization with
  // zero residuals (measured = predicted) so that only the information matrix matters.
  PrepBuf buf(n);
  int m = 0;
  for (int i = 0; i < n; ++i) {
    const double sr = sigma_r[i], sp = sigma_phi[i];
    if (std::isnan(sr) || std::isnan(sp) || !(sr > 0) || !(sp > 0)) return out;
    if (!finite(b[i].x) || !finite(b[i].y)) return out;
    const bool hr = finite(sr), hb = finite(sp);
    if (!hr && !hb) continue;
    Prep& p = buf.data[m++];
    p = Prep{b[i].x, b[i].y, 0.0, 1.0, 0.0, hr ? 1.0 / (sr * sr) : 0.0, 0.0, hb ? 1.0 / (sp * sp) : 0.0, hr, hb};
  }
  if (m < 1) return out;
  Normal N;
  double c, s;
  sincos_fast(T_map_base.theta, &s, &c);
  const LinPoint L = solve_detail::lin_point(T_map_base.x, T_map_base.y, c, s, T_base_laser.x, T_base_laser.y,
                                             std::cos(T_base_laser.theta), std::sin(T_base_laser.theta));
  if (!solve_detail::linearize(buf.data, m, L, N)) return out;
  // relative singularity check before inverting
  double d[3], adj[6], id;
  const double zero[3] = {0, 0, 0};
  if (!solve3(N.h, zero, 0.0, d, adj, id)) return out;
  out.ok = inverse3(N.h, out.cov);
  return out;
}

Bound crlb(const Pose2& T_map_base, const Vec2* b, int n, const Pose2& T_base_laser, const RangeNoise& noise,
           double sigma_phi) {
  if (!b || n < 1 || n > 100000) return {};
  const Pose2 T_map_laser = T_map_base * T_base_laser;
  std::vector<double> sr(static_cast<size_t>(n)), sp(static_cast<size_t>(n), sigma_phi);
  for (int i = 0; i < n; ++i) sr[i] = noise.sigma(std::hypot(b[i].x - T_map_laser.x, b[i].y - T_map_laser.y));
  return crlb(T_map_base, b, n, T_base_laser, sr.data(), sp.data());
}

double position_rmse_bound(const Cov3& cov) { return std::sqrt(cov(0, 0) + cov(1, 1)); }
double heading_rmse_bound(const Cov3& cov) { return std::sqrt(cov(2, 2)); }

double gdop(const Vec2& p, const Vec2* b, int n) {
  if (!b || n < 2 || !finite(p.x) || !finite(p.y)) return kNaN;
  double a = 0, c = 0, d = 0;
  for (int i = 0; i < n; ++i) {
    const double dx = b[i].x - p.x, dy = b[i].y - p.y, r2 = dx * dx + dy * dy;
    if (!(r2 > 1e-18) || !finite(r2)) return kNaN;
    a += dx * dx / r2;
    c += dx * dy / r2;
    d += dy * dy / r2;
  }
  const double det = a * d - c * c;
  if (!(det > 1e-12 * (a + d) * (a + d))) return kNaN;
  return std::sqrt((a + d) / det);
}

}  // namespace beaconloc
