// Linearization of the pose solvers' residuals: the hot loop of Gauss-Newton (private header of the
// core, used by solve.cpp and its tests). Model and symbols as in beaconloc/solve.hpp:
//   X = T_map_base = (x, y, th), mounting (lx, ly, lth) with (clt, slt) = (cos, sin) lth,
//   t = (x, y) + R(th) (lx, ly)        sensor origin (map frame), e = dt/dth = R'(th) (lx, ly)
//   (cL, sL) = (cos, sin)(th + lth)    the sensor heading theta_L
//   d_i = b_i - t, r_i = |d_i|, residuals e_r = range_i - r_i, e_b = wrap(bearing_i - phi_i)
//   a = dr_i/dX, b = dphi_i/dX         Jacobian rows (solve.hpp; a0 a1 a2 and b0 b1 b2 in the code)
//   W_i = [[wrr, wrb], [wrb, wbb]]      information of observation i (inverse of its 2x2 covariance;
//                                       a component that is not measured has zero weight)
//   H = sum J_i^T W_i J_i, g = sum J_i^T W_i e_i, cost = sum e_i^T W_i e_i
// The bearing residual is the angle of d_i seen in the laser frame and turned back by the measured
// bearing (its unit vector (mc, ms) is precomputed), so that no wrap is needed.
// Three implementations of the same sums (they differ by rounding only), chosen by linearize():
//   linearize_scalar  any architecture;
//   linearize_sse2    x86-64 (SSE2 is its baseline): pairs of observations, the odd last one scalar;
//                     the same per-observation arithmetic as the scalar loop (no FMA), the sums only
//                     added in another order;
//   linearize_avx2    AVX2 + FMA, four observations per pass, compiled for that target by a GCC/Clang
//                     function attribute and chosen at run time when the CPU has both (simd.hpp:
//                     detail::avx2_enabled()): the shipped build needs no machine-specific flag and runs
//                     the SSE2 loop elsewhere. -DBEACONLOC_NO_AVX2 leaves it out.
#pragma once
#include <cmath>

#include "simd.hpp"

#if defined(__SSE2__) || defined(_M_X64)
#include <emmintrin.h>
#define BEACONLOC_SOLVE_SSE2 1
#if defined(__GNUC__)
#include <immintrin.h>
#endif
#endif

#include "fastmath.hpp"

namespace beaconloc {
namespace solve_detail {

/// One observation prepared for the solver: beacon, measured values and information (inverse cov).
/// Field order matters to the SSE2 loop, which loads the pairs (bx, by), (r, mc), (ms, wrr), (wrb, wbb).
struct Prep {
  double bx, by;
  double r;       // measured range (when has_r, else 0)
  double mc, ms;  // unit vector of the measured bearing (when has_b, else (1, 0))
  double wrr, wrb, wbb;
  bool has_r, has_b;
};

/// Symmetric 3x3 H (upper triangle h00 h01 h02 h11 h12 h22), gradient g and cost (see above).
struct Normal {
  double h[6];
  double g[3];
  double cost;
};

/// Angle of the vector (x, y) of length r, given ir = 1/r: for the small angles of converging
/// residuals (x > 0, |y| / r < 1/8) the series of asin(y / r) to the 15th power (truncation below
/// 1e-17; no division), atan2 otherwise.
inline double angle_residual(double y, double x, double ir) {
  const double z = y * ir;
  if (x > 0.0 && std::fabs(z) < 0.125) {
    const double z2 = z * z, z4 = z2 * z2, z8 = z4 * z4;
    const double p = ((1.0 / 6 + z2 * (3.0 / 40)) + z4 * (5.0 / 112 + z2 * (35.0 / 1152))) +
                     z8 * ((63.0 / 2816 + z2 * (231.0 / 13312)) + z4 * (143.0 / 10240));  // Estrin's scheme
    return z + z * z2 * p;
  }
  return fastmath::atan2_fast(y, x);
}

/// The linearization point's sensor pose: t = (tx, ty), e = (ex, ey), (cL, sL) (see above).
struct LinPoint {
  double tx, ty, ex, ey, cL, sL;
};
/// From X = (x, y) and the heading's (c, s) = (cos, sin) th.
inline LinPoint lin_point(double x, double y, double c, double s, double lx, double ly, double clt, double slt) {
  return {x + c * lx - s * ly, y + s * lx + c * ly, -s * lx - c * ly, c * lx - s * ly, c * clt - s * slt,
          s * clt + c * slt};
}

/// Running sums of H, g and cost.
struct Sums {
  double h00 = 0, h01 = 0, h02 = 0, h11 = 0, h12 = 0, h22 = 0, g0 = 0, g1 = 0, g2 = 0, cost = 0;
  void store(Normal& N) const {
    N.h[0] = h00; N.h[1] = h01; N.h[2] = h02; N.h[3] = h11; N.h[4] = h12; N.h[5] = h22;
    N.g[0] = g0; N.g[1] = g1; N.g[2] = g2;
    N.cost = cost;
  }
};

/// Adds observation o's terms to S; false when its beacon coincides with the sensor (or is non-finite
/// there). Branch-free: both rows are always formed; a missing component has zero weight.
inline bool accumulate(const Prep& o, const LinPoint& L, Sums& S) {
  const double dx = o.bx - L.tx, dy = o.by - L.ty;
  const double r2 = dx * dx + dy * dy;
  if (!(r2 > 1e-18)) return false;
  const double ir = 1.0 / std::sqrt(r2), ir2 = ir * ir, r = r2 * ir;
  const double er = o.r - r;
  const double a0 = -(dx * ir), a1 = -(dy * ir), a2 = -((dx * L.ex + dy * L.ey) * ir);
  const double dlx = L.cL * dx + L.sL * dy, dly = L.cL * dy - L.sL * dx;  // d in the laser frame
  const double eb = angle_residual(dlx * o.ms - dly * o.mc, dlx * o.mc + dly * o.ms, ir);
  const double b0 = dy * ir2, b1 = -(dx * ir2), b2 = (dy * L.ex - dx * L.ey) * ir2 - 1.0;
  // W e and W J: u = wrr er + wrb eb, v = wrb er + wbb eb
  const double u = o.wrr * er + o.wrb * eb, v = o.wrb * er + o.wbb * eb;
  S.cost += er * u + eb * v;
  S.g0 += a0 * u + b0 * v;
  S.g1 += a1 * u + b1 * v;
  S.g2 += a2 * u + b2 * v;
  // H += wrr a a^T + wrb (a b^T + b a^T) + wbb b b^T
  const double p0 = o.wrr * a0 + o.wrb * b0, p1 = o.wrr * a1 + o.wrb * b1, p2 = o.wrr * a2 + o.wrb * b2;
  const double q0 = o.wrb * a0 + o.wbb * b0, q1 = o.wrb * a1 + o.wbb * b1, q2 = o.wrb * a2 + o.wbb * b2;
  S.h00 += a0 * p0 + b0 * q0;
  S.h01 += a0 * p1 + b0 * q1;
  S.h02 += a0 * p2 + b0 * q2;
  S.h11 += a1 * p1 + b1 * q1;
  S.h12 += a1 * p2 + b1 * q2;
  S.h22 += a2 * p2 + b2 * q2;
  return true;
}

/// Scalar linearization of the n observations p at L into N; false when a beacon coincides with the sensor.
inline bool linearize_scalar(const Prep* p, int n, const LinPoint& L, Normal& N) {
  Sums S;
  for (int i = 0; i < n; ++i)
    if (!accumulate(p[i], L, S)) return false;
  S.store(N);
  return true;
}

#ifdef BEACONLOC_SOLVE_SSE2
/// SSE2 linearization: observations (0, 1), (2, 3), ... in the two lanes, the odd last one scalar.
/// A lane whose bearing residual is outside the series' range gets atan2 (scalar).
inline bool linearize_sse2(const Prep* p, int n, const LinPoint& L, Normal& N) {
  const __m128d tx = _mm_set1_pd(L.tx), ty = _mm_set1_pd(L.ty), ex = _mm_set1_pd(L.ex), ey = _mm_set1_pd(L.ey);
  const __m128d cL = _mm_set1_pd(L.cL), sL = _mm_set1_pd(L.sL);
  const __m128d sign = _mm_set1_pd(-0.0), one = _mm_set1_pd(1.0), zero = _mm_setzero_pd();
  const __m128d rmin = _mm_set1_pd(1e-18), zmax = _mm_set1_pd(0.125);
  __m128d h00 = zero, h01 = zero, h02 = zero, h11 = zero, h12 = zero, h22 = zero, g0 = zero, g1 = zero, g2 = zero,
          cost = zero;
  int i = 0;
  for (; i + 1 < n; i += 2) {
    const Prep& P = p[i];
    const Prep& Q = p[i + 1];
    const __m128d P0 = _mm_loadu_pd(&P.bx), Q0 = _mm_loadu_pd(&Q.bx);
    const __m128d P1 = _mm_loadu_pd(&P.r), Q1 = _mm_loadu_pd(&Q.r);
    const __m128d P2 = _mm_loadu_pd(&P.ms), Q2 = _mm_loadu_pd(&Q.ms);
    const __m128d P3 = _mm_loadu_pd(&P.wrb), Q3 = _mm_loadu_pd(&Q.wrb);
    const __m128d bx = _mm_unpacklo_pd(P0, Q0), by = _mm_unpackhi_pd(P0, Q0);
    const __m128d mr = _mm_unpacklo_pd(P1, Q1), mc = _mm_unpackhi_pd(P1, Q1);
    const __m128d ms = _mm_unpacklo_pd(P2, Q2), wrr = _mm_unpackhi_pd(P2, Q2);
    const __m128d wrb = _mm_unpacklo_pd(P3, Q3), wbb = _mm_unpackhi_pd(P3, Q3);
    const __m128d dx = _mm_sub_pd(bx, tx), dy = _mm_sub_pd(by, ty);
    const __m128d r2 = _mm_add_pd(_mm_mul_pd(dx, dx), _mm_mul_pd(dy, dy));
    if (_mm_movemask_pd(_mm_cmpgt_pd(r2, rmin)) != 3) return false;
    const __m128d ir = _mm_div_pd(one, _mm_sqrt_pd(r2)), ir2 = _mm_mul_pd(ir, ir), r = _mm_mul_pd(r2, ir);
    const __m128d er = _mm_sub_pd(mr, r);
    const __m128d a0 = _mm_xor_pd(_mm_mul_pd(dx, ir), sign), a1 = _mm_xor_pd(_mm_mul_pd(dy, ir), sign);
    const __m128d a2 = _mm_xor_pd(_mm_mul_pd(_mm_add_pd(_mm_mul_pd(dx, ex), _mm_mul_pd(dy, ey)), ir), sign);
    const __m128d dlx = _mm_add_pd(_mm_mul_pd(cL, dx), _mm_mul_pd(sL, dy));
    const __m128d dly = _mm_sub_pd(_mm_mul_pd(cL, dy), _mm_mul_pd(sL, dx));
    const __m128d ay = _mm_sub_pd(_mm_mul_pd(dlx, ms), _mm_mul_pd(dly, mc));
    const __m128d ax = _mm_add_pd(_mm_mul_pd(dlx, mc), _mm_mul_pd(dly, ms));
    // angle_residual on both lanes
    const __m128d z = _mm_mul_pd(ay, ir), z2 = _mm_mul_pd(z, z), z4 = _mm_mul_pd(z2, z2), z8 = _mm_mul_pd(z4, z4);
    const __m128d pa = _mm_add_pd(_mm_set1_pd(1.0 / 6), _mm_mul_pd(z2, _mm_set1_pd(3.0 / 40)));
    const __m128d pb = _mm_add_pd(_mm_set1_pd(5.0 / 112), _mm_mul_pd(z2, _mm_set1_pd(35.0 / 1152)));
    const __m128d pc = _mm_add_pd(_mm_set1_pd(63.0 / 2816), _mm_mul_pd(z2, _mm_set1_pd(231.0 / 13312)));
    const __m128d pd = _mm_set1_pd(143.0 / 10240);
    const __m128d poly = _mm_add_pd(_mm_add_pd(pa, _mm_mul_pd(z4, pb)), _mm_mul_pd(z8, _mm_add_pd(pc, _mm_mul_pd(z4, pd))));
    __m128d eb = _mm_add_pd(z, _mm_mul_pd(_mm_mul_pd(z, z2), poly));
    const __m128d in_range = _mm_and_pd(_mm_cmpgt_pd(ax, zero), _mm_cmplt_pd(_mm_andnot_pd(sign, z), zmax));
    const int lanes = _mm_movemask_pd(in_range);
    if (lanes != 3) {
      alignas(16) double e2[2], y2[2], x2[2];
      _mm_store_pd(e2, eb);
      _mm_store_pd(y2, ay);
      _mm_store_pd(x2, ax);
      for (int k = 0; k < 2; ++k)
        if (!(lanes & (1 << k))) e2[k] = fastmath::atan2_fast(y2[k], x2[k]);
      eb = _mm_load_pd(e2);
    }
    const __m128d b0 = _mm_mul_pd(dy, ir2), b1 = _mm_xor_pd(_mm_mul_pd(dx, ir2), sign);
    const __m128d b2 = _mm_sub_pd(_mm_mul_pd(_mm_sub_pd(_mm_mul_pd(dy, ex), _mm_mul_pd(dx, ey)), ir2), one);
    const __m128d u = _mm_add_pd(_mm_mul_pd(wrr, er), _mm_mul_pd(wrb, eb));
    const __m128d v = _mm_add_pd(_mm_mul_pd(wrb, er), _mm_mul_pd(wbb, eb));
    cost = _mm_add_pd(cost, _mm_add_pd(_mm_mul_pd(er, u), _mm_mul_pd(eb, v)));
    g0 = _mm_add_pd(g0, _mm_add_pd(_mm_mul_pd(a0, u), _mm_mul_pd(b0, v)));
    g1 = _mm_add_pd(g1, _mm_add_pd(_mm_mul_pd(a1, u), _mm_mul_pd(b1, v)));
    g2 = _mm_add_pd(g2, _mm_add_pd(_mm_mul_pd(a2, u), _mm_mul_pd(b2, v)));
    const __m128d p0 = _mm_add_pd(_mm_mul_pd(wrr, a0), _mm_mul_pd(wrb, b0));
    const __m128d p1 = _mm_add_pd(_mm_mul_pd(wrr, a1), _mm_mul_pd(wrb, b1));
    const __m128d p2 = _mm_add_pd(_mm_mul_pd(wrr, a2), _mm_mul_pd(wrb, b2));
    const __m128d q0 = _mm_add_pd(_mm_mul_pd(wrb, a0), _mm_mul_pd(wbb, b0));
    const __m128d q1 = _mm_add_pd(_mm_mul_pd(wrb, a1), _mm_mul_pd(wbb, b1));
    const __m128d q2 = _mm_add_pd(_mm_mul_pd(wrb, a2), _mm_mul_pd(wbb, b2));
    h00 = _mm_add_pd(h00, _mm_add_pd(_mm_mul_pd(a0, p0), _mm_mul_pd(b0, q0)));
    h01 = _mm_add_pd(h01, _mm_add_pd(_mm_mul_pd(a0, p1), _mm_mul_pd(b0, q1)));
    h02 = _mm_add_pd(h02, _mm_add_pd(_mm_mul_pd(a0, p2), _mm_mul_pd(b0, q2)));
    h11 = _mm_add_pd(h11, _mm_add_pd(_mm_mul_pd(a1, p1), _mm_mul_pd(b1, q1)));
    h12 = _mm_add_pd(h12, _mm_add_pd(_mm_mul_pd(a1, p2), _mm_mul_pd(b1, q2)));
    h22 = _mm_add_pd(h22, _mm_add_pd(_mm_mul_pd(a2, p2), _mm_mul_pd(b2, q2)));
  }
  // horizontal sums of pairs of accumulators, stored 16 bytes at a time (the solve reloads them: stores
  // of the same width as its loads forward to them)
  auto hpair = [](__m128d lo, __m128d hi) { return _mm_add_pd(_mm_unpacklo_pd(lo, hi), _mm_unpackhi_pd(lo, hi)); };
  __m128d s0 = hpair(h00, h01), s1 = hpair(h02, h11), s2 = hpair(h12, h22), s3 = hpair(g0, g1), s4 = hpair(g2, cost);
  if (i < n) {  // the odd last observation
    Sums T;
    if (!accumulate(p[i], L, T)) return false;
    s0 = _mm_add_pd(s0, _mm_set_pd(T.h01, T.h00));
    s1 = _mm_add_pd(s1, _mm_set_pd(T.h11, T.h02));
    s2 = _mm_add_pd(s2, _mm_set_pd(T.h22, T.h12));
    s3 = _mm_add_pd(s3, _mm_set_pd(T.g1, T.g0));
    s4 = _mm_add_pd(s4, _mm_set_pd(T.cost, T.g2));
  }
  _mm_storeu_pd(N.h, s0);
  _mm_storeu_pd(N.h + 2, s1);
  _mm_storeu_pd(N.h + 4, s2);
  _mm_storeu_pd(N.g, s3);
  _mm_store_sd(&N.g[2], s4);
  _mm_storeh_pd(&N.cost, s4);
  return true;
}
#endif

#if defined(BEACONLOC_SOLVE_SSE2) && BEACONLOC_AVX2_PATHS
#define BEACONLOC_SOLVE_AVX2 1
/// Two adjacent fields (a, b) of four observations (pointers q0..q3 to their a) -> (a0 a1 a2 a3), (b0 b1 b2 b3).
__attribute__((target("avx2,fma"))) inline void load_fields4(const double* q0, const double* q1, const double* q2,
                                                             const double* q3, __m256d& a, __m256d& b) {
  const __m256d A = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(q0)), _mm_loadu_pd(q2), 1);
  const __m256d B = _mm256_insertf128_pd(_mm256_castpd128_pd256(_mm_loadu_pd(q1)), _mm_loadu_pd(q3), 1);
  a = _mm256_unpacklo_pd(A, B);
  b = _mm256_unpackhi_pd(A, B);
}
/// (sum of a's lanes, sum of b's lanes).
__attribute__((target("avx2,fma"))) inline __m128d hsum4_pair(__m256d a, __m256d b) {
  const __m256d h = _mm256_hadd_pd(a, b);  // (a0+a1, b0+b1, a2+a3, b2+b3)
  return _mm_add_pd(_mm256_castpd256_pd128(h), _mm256_extractf128_pd(h, 1));
}

/// AVX2 + FMA linearization (runtime dispatch, see linearize): four observations per pass; a last
/// pass with fewer than four repeats the last observation in the spare lanes with zero weight
/// (their terms are exactly zero). A lane whose bearing residual is outside the series' range gets
/// atan2 (scalar). Products are fused (FMA): the terms differ from the scalar ones by rounding only.
__attribute__((target("avx2,fma"))) inline bool linearize_avx2(const Prep* p, int n, const LinPoint& L, Normal& N) {
  const __m256d tx = _mm256_set1_pd(L.tx), ty = _mm256_set1_pd(L.ty), ex = _mm256_set1_pd(L.ex),
                ey = _mm256_set1_pd(L.ey);
  const __m256d cL = _mm256_set1_pd(L.cL), sL = _mm256_set1_pd(L.sL);
  const __m256d sign = _mm256_set1_pd(-0.0), one = _mm256_set1_pd(1.0), zero = _mm256_setzero_pd();
  __m256d h00 = zero, h01 = zero, h02 = zero, h11 = zero, h12 = zero, h22 = zero, g0 = zero, g1 = zero, g2 = zero,
          cost = zero;
  for (int i = 0; i < n; i += 4) {
    const int last = n - 1;
    const Prep& P0 = p[i];
    const Prep& P1 = p[i + 1 < last ? i + 1 : last];
    const Prep& P2 = p[i + 2 < last ? i + 2 : last];
    const Prep& P3 = p[i + 3 < last ? i + 3 : last];
    __m256d bx, by, mr, mc, ms, wrr, wrb, wbb;
    load_fields4(&P0.bx, &P1.bx, &P2.bx, &P3.bx, bx, by);
    load_fields4(&P0.r, &P1.r, &P2.r, &P3.r, mr, mc);
    load_fields4(&P0.ms, &P1.ms, &P2.ms, &P3.ms, ms, wrr);
    load_fields4(&P0.wrb, &P1.wrb, &P2.wrb, &P3.wrb, wrb, wbb);
    if (i + 4 > n) {  // spare lanes: zero weight
      const __m256d lane = _mm256_set_pd(3.0, 2.0, 1.0, 0.0);
      const __m256d real = _mm256_cmp_pd(lane, _mm256_set1_pd(double(n - i)), _CMP_LT_OQ);
      wrr = _mm256_and_pd(wrr, real);
      wrb = _mm256_and_pd(wrb, real);
      wbb = _mm256_and_pd(wbb, real);
    }
    const __m256d dx = _mm256_sub_pd(bx, tx), dy = _mm256_sub_pd(by, ty);
    const __m256d r2 = _mm256_fmadd_pd(dx, dx, _mm256_mul_pd(dy, dy));
    if (_mm256_movemask_pd(_mm256_cmp_pd(r2, _mm256_set1_pd(1e-18), _CMP_GT_OQ)) != 15) return false;
    const __m256d ir = _mm256_div_pd(one, _mm256_sqrt_pd(r2)), ir2 = _mm256_mul_pd(ir, ir), r = _mm256_mul_pd(r2, ir);
    const __m256d er = _mm256_sub_pd(mr, r);
    const __m256d a0 = _mm256_xor_pd(_mm256_mul_pd(dx, ir), sign), a1 = _mm256_xor_pd(_mm256_mul_pd(dy, ir), sign);
    const __m256d a2 = _mm256_xor_pd(_mm256_mul_pd(_mm256_fmadd_pd(dx, ex, _mm256_mul_pd(dy, ey)), ir), sign);
    const __m256d dlx = _mm256_fmadd_pd(cL, dx, _mm256_mul_pd(sL, dy));
    const __m256d dly = _mm256_fmsub_pd(cL, dy, _mm256_mul_pd(sL, dx));
    const __m256d ay = _mm256_fmsub_pd(dlx, ms, _mm256_mul_pd(dly, mc));
    const __m256d ax = _mm256_fmadd_pd(dlx, mc, _mm256_mul_pd(dly, ms));
    // angle_residual on all lanes
    const __m256d z = _mm256_mul_pd(ay, ir), z2 = _mm256_mul_pd(z, z), z4 = _mm256_mul_pd(z2, z2),
                  z8 = _mm256_mul_pd(z4, z4);
    const __m256d pa = _mm256_fmadd_pd(z2, _mm256_set1_pd(3.0 / 40), _mm256_set1_pd(1.0 / 6));
    const __m256d pb = _mm256_fmadd_pd(z2, _mm256_set1_pd(35.0 / 1152), _mm256_set1_pd(5.0 / 112));
    const __m256d pc = _mm256_fmadd_pd(z2, _mm256_set1_pd(231.0 / 13312), _mm256_set1_pd(63.0 / 2816));
    const __m256d pd = _mm256_fmadd_pd(z4, _mm256_set1_pd(143.0 / 10240), pc);
    const __m256d poly = _mm256_fmadd_pd(z8, pd, _mm256_fmadd_pd(z4, pb, pa));
    __m256d eb = _mm256_fmadd_pd(_mm256_mul_pd(z, z2), poly, z);
    const __m256d in_range = _mm256_and_pd(_mm256_cmp_pd(ax, zero, _CMP_GT_OQ),
                                           _mm256_cmp_pd(_mm256_andnot_pd(sign, z), _mm256_set1_pd(0.125), _CMP_LT_OQ));
    const int lanes = _mm256_movemask_pd(in_range);
    if (lanes != 15) {
      alignas(32) double e4[4], y4[4], x4[4];
      _mm256_store_pd(e4, eb);
      _mm256_store_pd(y4, ay);
      _mm256_store_pd(x4, ax);
      for (int k = 0; k < 4; ++k)
        if (!(lanes & (1 << k))) e4[k] = fastmath::atan2_fast(y4[k], x4[k]);
      eb = _mm256_load_pd(e4);
    }
    const __m256d b0 = _mm256_mul_pd(dy, ir2), b1 = _mm256_xor_pd(_mm256_mul_pd(dx, ir2), sign);
    const __m256d b2 = _mm256_fmsub_pd(_mm256_fmsub_pd(dy, ex, _mm256_mul_pd(dx, ey)), ir2, one);
    const __m256d u = _mm256_fmadd_pd(wrr, er, _mm256_mul_pd(wrb, eb));
    const __m256d v = _mm256_fmadd_pd(wrb, er, _mm256_mul_pd(wbb, eb));
    cost = _mm256_fmadd_pd(er, u, _mm256_fmadd_pd(eb, v, cost));
    g0 = _mm256_fmadd_pd(a0, u, _mm256_fmadd_pd(b0, v, g0));
    g1 = _mm256_fmadd_pd(a1, u, _mm256_fmadd_pd(b1, v, g1));
    g2 = _mm256_fmadd_pd(a2, u, _mm256_fmadd_pd(b2, v, g2));
    const __m256d p0 = _mm256_fmadd_pd(wrr, a0, _mm256_mul_pd(wrb, b0));
    const __m256d p1 = _mm256_fmadd_pd(wrr, a1, _mm256_mul_pd(wrb, b1));
    const __m256d p2 = _mm256_fmadd_pd(wrr, a2, _mm256_mul_pd(wrb, b2));
    const __m256d q0 = _mm256_fmadd_pd(wrb, a0, _mm256_mul_pd(wbb, b0));
    const __m256d q1 = _mm256_fmadd_pd(wrb, a1, _mm256_mul_pd(wbb, b1));
    const __m256d q2 = _mm256_fmadd_pd(wrb, a2, _mm256_mul_pd(wbb, b2));
    h00 = _mm256_fmadd_pd(a0, p0, _mm256_fmadd_pd(b0, q0, h00));
    h01 = _mm256_fmadd_pd(a0, p1, _mm256_fmadd_pd(b0, q1, h01));
    h02 = _mm256_fmadd_pd(a0, p2, _mm256_fmadd_pd(b0, q2, h02));
    h11 = _mm256_fmadd_pd(a1, p1, _mm256_fmadd_pd(b1, q1, h11));
    h12 = _mm256_fmadd_pd(a1, p2, _mm256_fmadd_pd(b1, q2, h12));
    h22 = _mm256_fmadd_pd(a2, p2, _mm256_fmadd_pd(b2, q2, h22));
  }
  // horizontal sums stored 16 bytes at a time (as in linearize_sse2)
  _mm_storeu_pd(N.h, hsum4_pair(h00, h01));
  _mm_storeu_pd(N.h + 2, hsum4_pair(h02, h11));
  _mm_storeu_pd(N.h + 4, hsum4_pair(h12, h22));
  _mm_storeu_pd(N.g, hsum4_pair(g0, g1));
  const __m128d s4 = hsum4_pair(g2, cost);
  _mm_store_sd(&N.g[2], s4);
  _mm_storeh_pd(&N.cost, s4);
  return true;
}

#endif

/// The solvers' linearization: AVX2 + FMA when this CPU has them (runtime dispatch), else SSE2 where
/// available (x86-64), else scalar.
inline bool linearize(const Prep* p, int n, const LinPoint& L, Normal& N) {
#ifdef BEACONLOC_SOLVE_AVX2
  if (detail::avx2_enabled()) return linearize_avx2(p, n, L, N);
#endif
#ifdef BEACONLOC_SOLVE_SSE2
  return linearize_sse2(p, n, L, N);
#else
  return linearize_scalar(p, n, L, N);
#endif
}

}  // namespace solve_detail
}  // namespace beaconloc
