#include "beaconloc/refine.hpp"

#include <algorithm>
#include <cmath>
#include <vector>

#include "beaconloc/ekf.hpp"
#include "fastmath.hpp"
#include "refine_fan.hpp"
#include "simd.hpp"
#include "small_mat.hpp"
#if BEACONLOC_AVX2_PATHS
#include <immintrin.h>
#endif

namespace beaconloc {

namespace {

/// The variance of a grazing ray's second-order term (refine.hpp) taken twice: the higher orders grow
/// faster still towards the tangent. Monte-Carlo at 60 poses x 40 scans (asym5 map, 10 mm range
/// noise): 4.5 % of fixes outside their 99.9 % ellipse without the term, 1.5 % with it once, 0.75 %
/// with it twice (0.002 m noise: 0.67, 0.46, 0.33 %).
constexpr double kGrazingFactor = 2.0;

/// The rays of the refinement in arrays (structure of arrays), padded to a multiple of 4 with rays of
/// weight 0: ux, uy the laser-frame direction, z the range, w the weight 1 / sigma^2, (bx, by) and
/// R2 the centre and squared radius of its beacon (map frame); the vectors may be longer than n_pad.
struct RaySoA {
  std::vector<double> ux, uy, z, w, bx, by, R2;
  int n = 0, n_pad = 0;
};

#if BEACONLOC_AVX2_PATHS
/// refine_impl's linearisation four rays at a time (AVX2 + FMA): the same sums in another rounding.
/// (ox, oy) the laser's position, (dox, doy) its derivative by theta, (cl, sl) cos / sin of the laser's
/// heading. Returns the rays used (those that hit their beacon in front of the laser).
__attribute__((target("avx2,fma"))) int linearize_rays_avx2(const RaySoA& R, double ox, double oy, double dox,
                                                           double doy, double cl, double sl, double* H, double* g,
                                                           double& cost) {
  const __m256d vox = _mm256_set1_pd(ox), voy = _mm256_set1_pd(oy), vdox = _mm256_set1_pd(dox),
                vdoy = _mm256_set1_pd(doy), vcl = _mm256_set1_pd(cl), vsl = _mm256_set1_pd(sl),
                zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0);
  __m256d h00 = zero, h01 = zero, h02 = zero, h11 = zero, h12 = zero, h22 = zero, g0 = zero, g1 = zero, g2 = zero,
          f = zero;
  int used = 0;
  for (int k = 0; k < R.n_pad; k += 4) {
    const __m256d rx = _mm256_loadu_pd(&R.ux[k]), ry = _mm256_loadu_pd(&R.uy[k]);
    const __m256d ux = _mm256_fmsub_pd(vcl, rx, _mm256_mul_pd(vsl, ry)), uy = _mm256_fmadd_pd(vsl, rx, _mm256_mul_pd(vcl, ry));
    const __m256d dx = _mm256_sub_pd(_mm256_loadu_pd(&R.bx[k]), vox), dy = _mm256_sub_pd(_mm256_loadu_pd(&R.by[k]), voy);
    const __m256d sd = _mm256_fmadd_pd(uy, dy, _mm256_mul_pd(ux, dx));
    const __m256d disc =
        _mm256_add_pd(_mm256_fmsub_pd(sd, sd, _mm256_fmadd_pd(dy, dy, _mm256_mul_pd(dx, dx))), _mm256_loadu_pd(&R.R2[k]));
    const __m256d w0 = _mm256_loadu_pd(&R.w[k]);
    // a ray that misses its circle at this pose, has it behind, or pads the arrays: out
    const __m256d ok = _mm256_and_pd(_mm256_and_pd(_mm256_cmp_pd(disc, zero, _CMP_GT_OQ), _mm256_cmp_pd(sd, zero, _CMP_GT_OQ)),
                                     _mm256_cmp_pd(w0, zero, _CMP_GT_OQ));
    const int mask = _mm256_movemask_pd(ok);
    if (mask == 0) continue;
    used += __builtin_popcount(static_cast<unsigned>(mask));
    const __m256d wd = _mm256_sqrt_pd(_mm256_blendv_pd(one, disc, ok)), iw = _mm256_div_pd(one, wd);
    const __m256d rho = _mm256_sub_pd(sd, wd);
    const __m256d jx = _mm256_fnmadd_pd(_mm256_fnmadd_pd(sd, ux, dx), iw, _mm256_sub_pd(zero, ux));
    const __m256d jy = _mm256_fnmadd_pd(_mm256_fnmadd_pd(sd, uy, dy), iw, _mm256_sub_pd(zero, uy));
    const __m256d jphi = _mm256_mul_pd(_mm256_fmsub_pd(ux, dy, _mm256_mul_pd(uy, dx)), _mm256_fnmadd_pd(sd, iw, one));
    const __m256d j2 = _mm256_fmadd_pd(jx, vdox, _mm256_fmadd_pd(jy, vdoy, jphi));
    const __m256d wgt = _mm256_and_pd(w0, ok), r = _mm256_sub_pd(_mm256_loadu_pd(&R.z[k]), rho);
    const __m256d wx = _mm256_mul_pd(wgt, jx), wy = _mm256_mul_pd(wgt, jy), wt = _mm256_mul_pd(wgt, j2);
    const __m256d rr = _mm256_and_pd(r, ok);  // (a padded or missing ray's r may be anything: out)
    g0 = _mm256_fmadd_pd(wx, rr, g0);
    g1 = _mm256_fmadd_pd(wy, rr, g1);
    g2 = _mm256_fmadd_pd(wt, rr, g2);
    h00 = _mm256_fmadd_pd(wx, jx, h00);
    h01 = _mm256_fmadd_pd(wx, jy, h01);
    h02 = _mm256_fmadd_pd(wx, j2, h02);
    h11 = _mm256_fmadd_pd(wy, jy, h11);
    h12 = _mm256_fmadd_pd(wy, j2, h12);
    h22 = _mm256_fmadd_pd(wt, j2, h22);
    f = _mm256_fmadd_pd(_mm256_mul_pd(wgt, rr), rr, f);
  }
  alignas(32) double v[10][4];
  _mm256_store_pd(v[0], h00); _mm256_store_pd(v[1], h01); _mm256_store_pd(v[2], h02); _mm256_store_pd(v[3], h11);
  _mm256_store_pd(v[4], h12); _mm256_store_pd(v[5], h22); _mm256_store_pd(v[6], g0); _mm256_store_pd(v[7], g1);
  _mm256_store_pd(v[8], g2); _mm256_store_pd(v[9], f);
  double t[10];
  for (int i = 0; i < 10; ++i) t[i] = (v[i][0] + v[i][1]) + (v[i][2] + v[i][3]);
  H[0] = t[0]; H[1] = t[1]; H[2] = t[2];
  H[3] = t[1]; H[4] = t[3]; H[5] = t[4];
  H[6] = t[2]; H[7] = t[4]; H[8] = t[5];
  g[0] = t[6]; g[1] = t[7]; g[2] = t[8];
  cost = t[9];
  return used;
}
#endif

/// refine_pose_on_rays with each ray's direction from cos_a / sin_a (a table, both non-null) or from
/// sincos_fast(angles[k]) (the tables null): the same values either way.
PoseEstimate refine_impl(const double* ranges, const double* angles, const double* cos_a, const double* sin_a, int n,
                         const Detection* dets, const int* beacon_of_det, int n_dets, const Beacon* beacons,
                         int n_beacons, const Pose2& T_base_laser, const RangeNoise& noise, double min_sigma,
                         const PoseEstimate& start, const RayRefineOptions& opt, bool* refined) {
  if (refined) *refined = false;
  if (!start.ok || n <= 0) return start;
  // The rays of the associated detections, gathered once: laser-frame direction, range, weight.
  // (sigma_k depends on z_k only, the direction on a_k only: neither changes between iterations.)
  // AVX2: straight into the arrays of the vector linearisation (RaySoA), else into Ray structs.
  struct Ray {
    double ux, uy, z, w;
    double bx, by, R2;  // its beacon: centre and radius^2
  };
  thread_local std::vector<Ray> rays;
#if BEACONLOC_AVX2_PATHS
  const bool avx2 = detail::avx2_enabled();
  thread_local RaySoA soa;
#endif
  rays.clear();
  int n_rays = 0;
  for (int d = 0; d < n_dets; ++d) {
    const int j = beacon_of_det[d];
    if (j < 0 || j >= n_beacons || !(beacons[j].radius > 0.0)) continue;  // no ray model for radius 0
    const int first = dets[d].first_ray, last = dets[d].last_ray;
    if (first < 0 || first >= n || last < 0 || last >= n) continue;
    const int count = first <= last ? last - first + 1 : (n - first) + last + 1;
    const double bx = beacons[j].x, by = beacons[j].y, R2 = beacons[j].radius * beacons[j].radius;
#if BEACONLOC_AVX2_PATHS
    if (avx2) {
      // room for this detection's rays and the padding (grown only)
      const size_t need = static_cast<size_t>(n_rays + count + 4);
      if (soa.ux.size() < need)
        for (std::vector<double>* v : {&soa.ux, &soa.uy, &soa.z, &soa.w, &soa.bx, &soa.by, &soa.R2})
          v->resize(std::max(need, 2 * v->size()));
    }
#endif
    for (int q = 0, k = first; q < count; ++q, k = (k + 1 == n) ? 0 : k + 1) {
      const double z = ranges[k];
      if (!std::isfinite(z) || z <= 0.0) continue;
      double ux, uy;
      if (cos_a) {
        ux = cos_a[k];
        uy = sin_a[k];
      } else {
        fastmath::sincos_fast(angles[k], &uy, &ux);
      }
      const double sig = std::fmax(fastmath::range_sigma_fast(noise, z), min_sigma);
      const double w = 1.0 / (sig * sig);
#if BEACONLOC_AVX2_PATHS
      if (avx2) {
        const int i = n_rays;
        soa.ux[i] = ux; soa.uy[i] = uy; soa.z[i] = z; soa.w[i] = w;
        soa.bx[i] = bx; soa.by[i] = by; soa.R2[i] = R2;
        ++n_rays;
        continue;
      }
#endif
      rays.push_back(Ray{ux, uy, z, w, bx, by, R2});
      ++n_rays;
    }
  }
  if (n_rays < 3) return start;
#if BEACONLOC_AVX2_PATHS
  if (avx2) {
    soa.n = n_rays;
    soa.n_pad = (n_rays + 3) & ~3;
    for (int k = n_rays; k < soa.n_pad; ++k) {  // padding: copies of the last ray at weight 0
      soa.ux[k] = soa.ux[n_rays - 1]; soa.uy[k] = soa.uy[n_rays - 1]; soa.z[k] = soa.z[n_rays - 1];
      soa.w[k] = 0.0;
      soa.bx[k] = soa.bx[n_rays - 1]; soa.by[k] = soa.by[n_rays - 1]; soa.R2[k] = soa.R2[n_rays - 1];
    }
  }
#endif
  double x = start.pose.x, y = start.pose.y, th = start.pose.theta;
  const double mx = T_base_laser.x, my = T_base_laser.y;
  double cm, sm;
  fastmath::sincos_fast(T_base_laser.theta, &sm, &cm);
  // Normal equations at a pose: H = J^T W J, g = J^T W r, cost = r^T W r over the rays.
  auto linearize = [&](double x0, double y0, double th0, double* H, double* g, double& cost) {
    double h00 = 0, h01 = 0, h02 = 0, h11 = 0, h12 = 0, h22 = 0, g0 = 0, g1 = 0, g2 = 0, f = 0;
    int used = 0;
    double c, s;
    fastmath::sincos_fast(th0, &s, &c);
    const double ox = x0 + c * mx - s * my, oy = y0 + s * mx + c * my;
    const double dox = -s * mx - c * my, doy = c * mx - s * my;  // d o / d theta
    const double cl = c * cm - s * sm, sl = s * cm + c * sm;      // heading of the laser: theta + m_yaw
#if BEACONLOC_AVX2_PATHS
    if (avx2) return linearize_rays_avx2(soa, ox, oy, dox, doy, cl, sl, H, g, cost);
#endif
    for (const Ray& ray : rays) {
      const double ux = cl * ray.ux - sl * ray.uy, uy = sl * ray.ux + cl * ray.uy;
      const double dx = ray.bx - ox, dy = ray.by - oy;
      const double sd = ux * dx + uy * dy;
      const double disc = sd * sd - (dx * dx + dy * dy) + ray.R2;
      if (!(disc > 0.0) || sd <= 0.0) continue;  // misses the circle at this pose, or the beacon is behind
      const double w = std::sqrt(disc), iw = 1.0 / w;
      const double rho = sd - w;
      // d rho / d o = -u - (d - s u) / w ; d rho / d phi = (u_perp . d)(1 - s / w)
      const double jx = -ux - (dx - sd * ux) * iw;
      const double jy = -uy - (dy - sd * uy) * iw;
      const double jphi = (-uy * dx + ux * dy) * (1.0 - sd * iw);
      const double j2 = jx * dox + jy * doy + jphi;
      const double wgt = ray.w, r = ray.z - rho;
      const double wx = wgt * jx, wy = wgt * jy, wt = wgt * j2;
      g0 += wx * r;
      g1 += wy * r;
      g2 += wt * r;
      h00 += wx * jx;
      h01 += wx * jy;
      h02 += wx * j2;
      h11 += wy * jy;
      h12 += wy * j2;
      h22 += wt * j2;
      f += wgt * r * r;
      ++used;
    }
    H[0] = h00; H[1] = h01; H[2] = h02;
    H[3] = h01; H[4] = h11; H[5] = h12;
    H[6] = h02; H[7] = h12; H[8] = h22;
    g[0] = g0; g[1] = g1; g[2] = g2;
    cost = f;
    return used;
  };
  // The covariance's second-order term of the rays that graze their beacon (refine.hpp): C (3x3, the
  // fit's H^-1 at the pose x0, y0, th0) becomes C + C M C with M = sum_k e_k w_k^2 J_k^T J_k,
  // e_k = (R^2 / w^3)^2 (g_k^T C g_k)^2 / 2 the variance of ray k's second-order term.
  auto add_grazing_variance = [&](double x0, double y0, double th0, double* C) {
    double c, s;
    fastmath::sincos_fast(th0, &s, &c);
    const double ox = x0 + c * mx - s * my, oy = y0 + s * mx + c * my;
    const double dox = -s * mx - c * my, doy = c * mx - s * my;
    const double cl = c * cm - s * sm, sl = s * cm + c * sm;
    double m00 = 0, m01 = 0, m02 = 0, m11 = 0, m12 = 0, m22 = 0;
    auto one = [&](double rux, double ruy, double wgt, double bx, double by, double R2) {
      const double ux = cl * rux - sl * ruy, uy = sl * rux + cl * ruy;
      const double dx = bx - ox, dy = by - oy;
      const double sd = ux * dx + uy * dy;
      const double disc = sd * sd - (dx * dx + dy * dy) + R2;
      if (!(disc > 0.0) || sd <= 0.0 || !(wgt > 0.0)) return;
      // g = d b / d (x, y, theta), b = u x d the impact parameter
      const double g0 = uy, g1 = -ux, g2 = -sd - ux * doy + uy * dox;
      const double sb2 = g0 * (C[0] * g0 + C[1] * g1 + C[2] * g2) + g1 * (C[3] * g0 + C[4] * g1 + C[5] * g2) +
                         g2 * (C[6] * g0 + C[7] * g1 + C[8] * g2);
      // e = (rho'')^2 sb2^2 / 2 (times the factor), rho''^2 = R^4 / disc^3, at most R^2: a lateral shift
      // changes a ray's range by at most the beacon's radius (tangent to centre line) before it misses
      // (uncapped, a ray within microns of the tangent made the whole fix uninformative, so no fix: 2 of
      // the 2448 scans of eval_identification's asym5 grid); a ray whose e is below 1e-6 of its range
      // variance 1 / wgt changes nothing and is passed over before the square root
      const double e = std::min(kGrazingFactor * 0.5 * R2 * R2 * sb2 * sb2 / (disc * disc * disc), R2);
      const double f = e * wgt * wgt;
      if (!(f > 1e-6 * wgt) || !std::isfinite(f)) return;
      const double iw = 1.0 / std::sqrt(disc);
      const double jx = -ux - (dx - sd * ux) * iw;
      const double jy = -uy - (dy - sd * uy) * iw;
      const double jphi = (-uy * dx + ux * dy) * (1.0 - sd * iw);
      const double j2 = jx * dox + jy * doy + jphi;
      m00 += f * jx * jx; m01 += f * jx * jy; m02 += f * jx * j2;
      m11 += f * jy * jy; m12 += f * jy * j2; m22 += f * j2 * j2;
    };
#if BEACONLOC_AVX2_PATHS
    if (avx2) {
      for (int k = 0; k < soa.n; ++k) one(soa.ux[k], soa.uy[k], soa.w[k], soa.bx[k], soa.by[k], soa.R2[k]);
    } else
#endif
    {
      for (const Ray& ray : rays) one(ray.ux, ray.uy, ray.w, ray.bx, ray.by, ray.R2);
    }
    const double M[9] = {m00, m01, m02, m01, m11, m12, m02, m12, m22};
    double CM[9], out[9];
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b) CM[3 * a + b] = C[3 * a] * M[b] + C[3 * a + 1] * M[3 + b] + C[3 * a + 2] * M[6 + b];
    for (int a = 0; a < 3; ++a)
      for (int b = 0; b < 3; ++b)
        out[3 * a + b] = C[3 * a + b] + CM[3 * a] * C[b] + CM[3 * a + 1] * C[3 + b] + CM[3 * a + 2] * C[6 + b];
    for (int a = 0; a < 3; ++a)
      for (int b = a; b < 3; ++b) C[3 * a + b] = C[3 * b + a] = 0.5 * (out[3 * a + b] + out[3 * b + a]);
  };
  // Gauss-Newton with backtracking: a step that raises the cost is halved from the last accepted
  // pose (grazing rays make the cost strongly curved, and rays come and go at the edges: a full step
  // can overshoot and oscillate). Out of iterations, the last accepted pose is the answer.
  double H[9], g[3], cost = 0.0;
  double xa = x, ya = y, tha = th, cost_a = 0.0, Ha[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};
  double step[3] = {0, 0, 0};
  bool converged = false, have = false;
  int halvings = 0;
  for (int it = 0; it < opt.max_iterations; ++it) {
    const int used = linearize(x, y, th, H, g, cost);
    if (used < 3 && !have) return start;
    // a trial pose that raises the cost, or leaves fewer than 3 rays on their beacons, is halved back
    if (have && (used < 3 || !(cost <= cost_a * (1.0 + 1e-12) + 1e-300))) {
      if (++halvings > 8) break;
      for (double& v : step) v *= 0.5;
      x = xa + step[0];
      y = ya + step[1];
      th = wrap_angle(tha + step[2]);
      continue;
    }
    have = true;
    xa = x; ya = y; tha = th; cost_a = cost;
    for (int i = 0; i < 9; ++i) Ha[i] = H[i];
    halvings = 0;
    double Hinv[9];
    if (!smallmat::inv3_sym(H, Hinv)) return start;
    for (int a = 0; a < 3; ++a) step[a] = Hinv[3 * a] * g[0] + Hinv[3 * a + 1] * g[1] + Hinv[3 * a + 2] * g[2];
    if (!std::isfinite(step[0]) || !std::isfinite(step[1]) || !std::isfinite(step[2])) return start;
    // the step's squared Mahalanobis length step^T H step = step . g: below step_chi2 the rest of the
    // way to the optimum is a negligible fraction of the estimate's own uncertainty
    const double q = step[0] * g[0] + step[1] * g[1] + step[2] * g[2];
    x = xa + step[0];
    y = ya + step[1];
    th = wrap_angle(tha + step[2]);
    if ((std::fabs(step[0]) < opt.tolerance && std::fabs(step[1]) < opt.tolerance && std::fabs(step[2]) < opt.tolerance) ||
        q < opt.step_chi2) {
      converged = true;
      cost = std::max(cost_a - q, 0.0);  // at the final step's end, by the quadratic model
      break;
    }
  }
  if (!have) return start;
  if (!converged) {
    // out of iterations: the last pose whose cost was evaluated and accepted
    x = xa; y = ya; th = tha; cost = cost_a;
  }
  for (int i = 0; i < 9; ++i) H[i] = Ha[i];
  // Plausibility: the refined pose must stay within max_shift_sigmas of the start (its covariance).
  double Pinv[9];
  const double e[3] = {x - start.pose.x, y - start.pose.y, wrap_angle(th - start.pose.theta)};
  if (smallmat::inv3_sym(start.cov.m, Pinv)) {
    double d2 = 0.0;
    for (int a = 0; a < 3; ++a)
      for (int bb = 0; bb < 3; ++bb) d2 += e[a] * Pinv[3 * a + bb] * e[bb];
    if (!(d2 <= opt.max_shift_sigmas * opt.max_shift_sigmas)) return start;
  }
  PoseEstimate out = start;
  out.pose = {x, y, th};
  // covariance at the final pose: H from the last linearisation (one step before the end) is within
  // the tolerance of the solution, so it is used as is
  double Hinv[9];
  if (!smallmat::inv3_sym(H, Hinv)) return start;
  for (int i = 0; i < 9; ++i) out.cov.m[i] = Hinv[i];
  // symmetrise; a normal matrix that is not positive definite (grazing rays of two beacons) keeps the start
  for (int a = 0; a < 3; ++a)
    for (int bb = a + 1; bb < 3; ++bb) out.cov.m[3 * a + bb] = out.cov.m[3 * bb + a] = 0.5 * (Hinv[3 * a + bb] + Hinv[3 * bb + a]);
  add_grazing_variance(x, y, th, out.cov.m);
  if (!(out.cov.m[0] > 0 && out.cov.m[4] > 0 && out.cov.m[8] > 0) || !is_valid_covariance(out.cov)) return start;
  out.cost = cost;
  if (refined) *refined = true;
  return out;
}

}  // namespace

PoseEstimate refine_pose_on_rays(const double* ranges, const double* angles, int n, const Detection* dets,
                                 const int* beacon_of_det, int n_dets, const Beacon* beacons, int n_beacons,
                                 const Pose2& T_base_laser, const RangeNoise& noise, double min_sigma,
                                 const PoseEstimate& start, const RayRefineOptions& opt, bool* refined) {
  return refine_impl(ranges, angles, nullptr, nullptr, n, dets, beacon_of_det, n_dets, beacons, n_beacons,
                     T_base_laser, noise, min_sigma, start, opt, refined);
}

PoseEstimate refine_pose_on_rays_fan(const double* ranges, const double* cos_a, const double* sin_a, int n,
                                     const Detection* dets, const int* beacon_of_det, int n_dets,
                                     const Beacon* beacons, int n_beacons, const Pose2& T_base_laser,
                                     const RangeNoise& noise, double min_sigma, const PoseEstimate& start,
                                     const RayRefineOptions& opt, bool* refined) {
  return refine_impl(ranges, nullptr, cos_a, sin_a, n, dets, beacon_of_det, n_dets, beacons, n_beacons, T_base_laser,
                     noise, min_sigma, start, opt, refined);
}

}  // namespace beaconloc
