// Beacon detection: see detect.hpp for the model and its symbols.
//
// Two ways through the circle fits, with the same decisions and arithmetic (results differ by
// rounding only):
//   one run at a time (fit_circle; the portable path, and single scans): each pass over the run's
//     rays (pass) and each control step waits for the previous one, so a fit is a chain of
//     latencies (a pass over a beacon's few rays: ~30 ns, of which ~12 ns is arithmetic);
//   four runs at a time (fit_lanes; AVX2, kLaneScans scans at once: detect_batch, and
//     DetectorEngine::detect_many for localize_batch): one run per vector
//     lane, the passes of four runs in one loop (pass_lanes), the control of four fits in one
//     vector step (lanes_round), two groups of four lanes interleaved.
// Segmentation (ScanSegmenter, detect_engine.hpp) works on bit masks of the returns and of the returns
// within max_jump of the ray before (AVX2: four rays per compare) and walks only the returns; prepare
// gathers a run's returns from the same mask.
#include "beaconloc/detect.hpp"

#include "detect_engine.hpp"
#include "fastmath.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <stdexcept>
#include <string>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif
// AVX2 + FMA passes with run-time dispatch (simd.hpp).
#include "simd.hpp"
#if BEACONLOC_AVX2_PATHS
#include <immintrin.h>
#endif

// prepare and conclude inlined into both of their callers (the per-run loop is ~2 % slower otherwise)
#if defined(__GNUC__) || defined(__clang__)
#define DETECT_INLINE inline __attribute__((always_inline))
#else
#define DETECT_INLINE inline
#endif

namespace beaconloc {

namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();
/// sqrt(discriminant) of a grazing ray is floored at kGrazingFloor * R in the Jacobian (no division
/// by ~0 at the tangent).
constexpr double kGrazingFloor = 0.05;
/// The fit stops when the step is shorter than kStepTol (m) or its predicted chi2 decrease is below
/// kDecrementTol (the step is then under 1e-2 of the centre's sigma).
constexpr double kStepTol = 1e-9;
constexpr double kDecrementTol = 1e-4;
/// Newton steps once the Gauss-Newton step predicts a chi2 decrease below this (fit_circle).
constexpr double kNewtonZone = 1.0;
/// A circle fit whose centre's standard deviation (sqrt of the trace of Sigma_c) exceeds this many range
/// sigmas sigma(zmin) is degenerate (conclude). A proper fit of two rays near the beacon's axis has about
/// sqrt(2) R / (their spacing across the beam) sigmas; in the pipeline benchmark's 8,900 detections the
/// most is 25 (clutter; 12 for a beacon), while coincident or grazing rays give 1e3 .. 1e40.
constexpr double kDegenerateSigmas = 100.0;
/// A run's returns are padded with zero-weight copies to a multiple of kPad (the widest vector pass).
constexpr int kPad = 4;
/// AVX2: runs of up to kLaneMaxPoints returns are fit four at a time, one per lane (fit_lanes);
/// longer ones on their own, four rays per vector.
constexpr int kLaneMaxPoints = 64;
/// AVX2: detect_batch's scans go to fit_lanes kLaneScans at a time (detect_many: the caller's group,
/// localize_batch's 32); a single scan only when
/// kLaneMinScans is 1 (a scan has ~8 candidate runs: too few to keep four lanes busy).
constexpr int kLaneScans = 32;
constexpr int kLaneMinScans = 2;
/// fit_lanes' groups of four lanes.
constexpr int kLaneGroups = 2;

inline bool is_return(double z) { return z > 0.0 && z < kInf; }  // false for NaN

using Run = detail::ScanRun;

void check_config(const DetectorConfig& c) {
  auto bad = [](const char* what) {
    throw std::invalid_argument(std::string("DetectorConfig: ") + what);
  };
  if (!(std::isfinite(c.radius) && c.radius >= 0.0)) bad("radius must be finite and >= 0");
  if (!(std::isfinite(c.min_sigma) && c.min_sigma > 0.0)) bad("min_sigma must be finite and > 0");
  if (!(std::isfinite(c.noise.constant) && std::isfinite(c.noise.proportional) &&
        std::isfinite(c.noise.exp_scale) && std::isfinite(c.noise.exp_rate)))
    bad("noise terms must be finite");
  if (!(std::isfinite(c.max_jump) && c.max_jump >= 0.0)) bad("max_jump must be finite and >= 0");
  if (!(std::isfinite(c.jump_sigmas) && c.jump_sigmas >= 0.0)) bad("jump_sigmas must be finite and >= 0");
  if (c.max_gap < 0) bad("max_gap must be >= 0");
  if (c.min_points < 1) bad("min_points must be >= 1");
  if (!(c.max_residual > 0.0)) bad("max_residual must be > 0");  // +inf allowed: no residual test
  if (!(std::isfinite(c.width_tolerance) && c.width_tolerance >= 0.0))
    bad("width_tolerance must be finite and >= 0");
  if (!(std::isfinite(c.reflector_width) && c.reflector_width >= 0.0))
    bad("reflector_width must be finite and >= 0");
  if (std::isnan(c.min_intensity)) bad("min_intensity must not be NaN");
  if (std::isnan(c.min_ray_intensity)) bad("min_ray_intensity must not be NaN");
  if (c.max_iterations < 1) bad("max_iterations must be >= 1");
}

/// +1 for increasing angles, -1 for decreasing; throws unless finite and strictly monotonic.
int check_angles(const double* a, int n) {
  for (int i = 0; i < n; ++i)
    if (!std::isfinite(a[i]))
      throw std::invalid_argument("detect_beacons: angle " + std::to_string(i) + " is not finite");
  if (n < 2) return 1;
  const int dir = a[1] > a[0] ? 1 : -1;
  for (int i = 1; i < n; ++i)
    if (!((a[i] - a[i - 1]) * dir > 0.0))
      throw std::invalid_argument("detect_beacons: angles must be strictly monotonic (ray " +
                                  std::to_string(i) + ")");
  return dir;
}

/// sigma_k = max(noise.sigma(z), min_sigma) of a ray at range z (detect.hpp; exponential by exp_fast).
inline double ray_sigma(const DetectorConfig& c, double z) {
  return std::max(fastmath::range_sigma_fast(c.noise, z), c.min_sigma);
}

/// Degrees of freedom of a circle fit to m points (at least 1).
inline int dof(int m) { return std::max(m - 2, 1); }

/// Chi-square quantile of k degrees of freedom at the one-sided normal quantile z (Wilson-Hilferty):
/// k (1 - 2/(9k) + z sqrt(2/(9k)))^3; within 3 % of the exact value for z = 3, k >= 1.
inline double chi2_gate(int k, double z) {
  const double h = 2.0 / (9.0 * k), t = 1.0 - h + z * std::sqrt(h);
  return t > 0.0 ? k * t * t * t : 0.0;
}

/// exp(d) for |d| <= 1/4 by its series to d^13 (truncation < 3e-18 relative).
inline double exp_near0(double d) {
  const double d2 = d * d, d4 = d2 * d2, d8 = d4 * d4;
  // Estrin's scheme on 1 + d + d^2/2! + ... + d^13/13!
  const double p01 = 1.0 + d, p23 = 0.5 + d * (1.0 / 6), p45 = 1.0 / 24 + d * (1.0 / 120),
               p67 = 1.0 / 720 + d * (1.0 / 5040), p89 = 1.0 / 40320 + d * (1.0 / 362880),
               pab = 1.0 / 3628800 + d * (1.0 / 39916800), pcd = 1.0 / 479001600 + d * (1.0 / 6227020800.0);
  return (p01 + d2 * p23) + d4 * (p45 + d2 * p67) + d8 * ((p89 + d2 * pab) + d4 * pcd);
}


using fastmath::wrap_fast;

/// Angular width W(r) = 2 asin(R / r) of a cylinder at range r.
inline double subtended(double R, double r) { return r > R ? 2.0 * std::asin(R / r) : kPi; }

/// The normal equations of one pass over the run's rays at a centre c: chi2, the Gauss-Newton
/// matrix H = J^T W J, the gradient b = J^T W e (e_k = z_k - rho_k), and the curvature part of the
/// exact Hessian: d^2 rho_k / dc^2 = R^2 / s_k^3 v_k v_k^T (v_k = (-u_ky, u_kx) across ray k,
/// s_k = sqrt(disc_k)), so that Newton's matrix is H - C with C = sum_k w_k e_k R^2 / s_k^3 v_k v_k^T
/// (rays that miss the circle are linear in c; grazing rays with s_k below the floor are left out).
struct Normal {
  double chi, H00, H01, H11, b0, b1, C00, C01, C11;
};

#if BEACONLOC_AVX2_PATHS
/// The four lane sums of a, b, c, d as one vector (a's sum in lane 0).
__attribute__((target("avx2,fma"))) inline __m256d hsum4(const __m256d& a, const __m256d& b, const __m256d& c,
                                                        const __m256d& d) {
  const __m256d ab = _mm256_hadd_pd(a, b), cd = _mm256_hadd_pd(c, d);  // a01 b01 a23 b23, c01 d01 c23 d23
  return _mm256_add_pd(_mm256_permute2f128_pd(ab, cd, 0x20), _mm256_permute2f128_pd(ab, cd, 0x31));
}

/// The sums of one pass (Normal's, in its order) in four lanes.
struct PassSums {
  __m256d chi, H00, H01, H11, b0, b1, C00, C01, C11;
};

/// Four rays' terms of a pass added to S: directions (ux, uy), ranges z, weights w, centre (cx, cy)
/// per lane with c2 = |c|^2; R2 = R^2, floor = kGrazingFloor R (the scalar pass's terms, with FMA).
__attribute__((target("avx2,fma"), always_inline)) inline void add_pass_terms(
    PassSums& S, const __m256d& ux, const __m256d& uy, const __m256d& z, const __m256d& w, const __m256d& cx,
    const __m256d& cy, const __m256d& c2, const __m256d& R2, const __m256d& floor) {
  const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0);
  const __m256d a = _mm256_fmadd_pd(uy, cy, _mm256_mul_pd(ux, cx));
  const __m256d disc = _mm256_add_pd(_mm256_fmsub_pd(a, a, c2), R2);
  const __m256d hit = _mm256_cmp_pd(disc, zero, _CMP_GT_OQ);
  const __m256d sq = _mm256_sqrt_pd(_mm256_and_pd(hit, disc));
  const __m256d inv = _mm256_and_pd(hit, _mm256_div_pd(one, _mm256_max_pd(sq, floor)));
  // sq > floor > 0 only for a hit (a miss has sq = sqrt(+0) = 0)
  const __m256d curved = _mm256_cmp_pd(sq, floor, _CMP_GT_OQ);
  const __m256d rho = _mm256_sub_pd(a, sq);
  const __m256d gx = _mm256_fnmadd_pd(_mm256_fmsub_pd(a, ux, cx), inv, ux);
  const __m256d gy = _mm256_fnmadd_pd(_mm256_fmsub_pd(a, uy, cy), inv, uy);
  const __m256d e = _mm256_sub_pd(z, rho);
  const __m256d we = _mm256_mul_pd(w, e);
  S.chi = _mm256_fmadd_pd(we, e, S.chi);
  const __m256d wgx = _mm256_mul_pd(w, gx), wgy = _mm256_mul_pd(w, gy);
  S.H00 = _mm256_fmadd_pd(wgx, gx, S.H00);
  S.H01 = _mm256_fmadd_pd(wgx, gy, S.H01);
  S.H11 = _mm256_fmadd_pd(wgy, gy, S.H11);
  S.b0 = _mm256_fmadd_pd(wgx, e, S.b0);
  S.b1 = _mm256_fmadd_pd(wgy, e, S.b1);
  const __m256d t = _mm256_and_pd(curved, _mm256_mul_pd(_mm256_mul_pd(we, R2), _mm256_mul_pd(inv, _mm256_mul_pd(inv, inv))));
  S.C00 = _mm256_fmadd_pd(t, _mm256_mul_pd(uy, uy), S.C00);
  S.C01 = _mm256_fnmadd_pd(t, _mm256_mul_pd(ux, uy), S.C01);
  S.C11 = _mm256_fmadd_pd(t, _mm256_mul_pd(ux, ux), S.C11);
}

/// Detector::pass on four rays at a time (AVX2 + FMA; m a multiple of 4): the same terms as the scalar
/// pass, with fused multiply-adds (results differ from the SSE2 / scalar pass by rounding only).
__attribute__((target("avx2,fma"))) Normal pass_avx2(const double* pux, const double* puy, const double* pz,
                                                    const double* pw, int m, double R, double cx, double cy) {
  const __m256d vcx = _mm256_set1_pd(cx), vcy = _mm256_set1_pd(cy), vc2 = _mm256_set1_pd(cx * cx + cy * cy),
                vR2 = _mm256_set1_pd(R * R), vfloor = _mm256_set1_pd(kGrazingFloor * R), zero = _mm256_setzero_pd();
  PassSums S{zero, zero, zero, zero, zero, zero, zero, zero, zero};
  for (int k = 0; k < m; k += 4)
    add_pass_terms(S, _mm256_loadu_pd(pux + k), _mm256_loadu_pd(puy + k), _mm256_loadu_pd(pz + k),
                   _mm256_loadu_pd(pw + k), vcx, vcy, vc2, vR2, vfloor);
  alignas(32) double out[12];
  _mm256_store_pd(out, hsum4(S.chi, S.H00, S.H01, S.H11));
  _mm256_store_pd(out + 4, hsum4(S.b0, S.b1, S.C00, S.C01));
  _mm256_store_pd(out + 8, hsum4(S.C11, zero, zero, zero));
  return {out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8]};
}

/// The normal equations (Normal) of four runs at four centres, one run per AVX2 lane:
///   j = 0..3      the lane (run j of the four)
///   k < K         the ray index within a run; K = the longest of the four runs' m
///   ux, uy, z, w  interleaved columns: entry 4 k + j is ray k of run j: u_k (direction), z_k (range),
///                 w_k = 1 / sigma_k^2; a run shorter than K has rows of weight 0 (finite values)
///                 after its last ray, which add exact zeros to its sums
///   cx[j], cy[j]  lane j's centre c
///   out[i][j]     lane j's sum i in Normal's order (chi, H00, H01, H11, b0, b1, C00, C01, C11)
/// Per ray the same terms as pass_avx2 (and the scalar pass); a lane sums its rays one after the
/// other where pass_avx2 adds four partial sums, so the two differ by rounding only. No horizontal
/// sums: lane j's sums are lane j of the accumulators.
__attribute__((target("avx2,fma"))) void pass_lanes(const double* ux, const double* uy, const double* z,
                                                   const double* w, int K, double R, const double* cx,
                                                   const double* cy, double out[9][4]) {
  const __m256d vcx = _mm256_loadu_pd(cx), vcy = _mm256_loadu_pd(cy);
  const __m256d vc2 = _mm256_fmadd_pd(vcx, vcx, _mm256_mul_pd(vcy, vcy));
  const __m256d vR2 = _mm256_set1_pd(R * R), vfloor = _mm256_set1_pd(kGrazingFloor * R), zero = _mm256_setzero_pd();
  PassSums S{zero, zero, zero, zero, zero, zero, zero, zero, zero};
  for (int k = 0; k < K; ++k) {
    const int i = 4 * k;
    add_pass_terms(S, _mm256_loadu_pd(ux + i), _mm256_loadu_pd(uy + i), _mm256_loadu_pd(z + i), _mm256_loadu_pd(w + i),
                   vcx, vcy, vc2, vR2, vfloor);
  }
  _mm256_storeu_pd(out[0], S.chi);
  _mm256_storeu_pd(out[1], S.H00);
  _mm256_storeu_pd(out[2], S.H01);
  _mm256_storeu_pd(out[3], S.H11);
  _mm256_storeu_pd(out[4], S.b0);
  _mm256_storeu_pd(out[5], S.b1);
  _mm256_storeu_pd(out[6], S.C00);
  _mm256_storeu_pd(out[7], S.C01);
  _mm256_storeu_pd(out[8], S.C11);
}

/// fit_circle as a state machine over four lanes, so that four fits share each pass (pass_lanes) and
/// each control step (lanes_round): lane j fits one candidate run. Every quantity below is a
/// lane-major array (element j: lane j); masks are all-ones / zero doubles. The phases, by the pass a
/// lane waits for:
///   start  the pass at the start point c0 (start_point)
///   trial  the pass at the trial centre c + s: s Newton's step (kind 0) or Gauss-Newton's
///          (kind 1), halved `halve` times so far
struct LaneState {
  alignas(32) double trial[4];          ///< mask: phase trial (else start)
  alignas(32) double cx[4], cy[4];      ///< c: the current centre (c0 in phase start)
  alignas(32) double sx[4], sy[4];      ///< s: the trial step
  alignas(32) double N[9][4];           ///< the normal equations at c, Normal's order (chi, H00, ..., C11)
  alignas(32) double it[4], kind[4], halve[4];  ///< iteration, step kind, halvings of s (small integers)
  alignas(32) double gate[4];           ///< the candidate's residual gate (chi2_gate)
  alignas(32) double qx[4], qy[4];      ///< the centre of the lane's next pass
};


// lanes_round's shorthands
#define BL_AVX2 __attribute__((target("avx2"))) inline
BL_AVX2 __m256d ld(const double* p) { return _mm256_load_pd(p); }
BL_AVX2 __m256d gt(__m256d a, __m256d b) { return _mm256_cmp_pd(a, b, _CMP_GT_OQ); }
BL_AVX2 __m256d lt(__m256d a, __m256d b) { return _mm256_cmp_pd(a, b, _CMP_LT_OQ); }
BL_AVX2 __m256d sel(__m256d mask, __m256d yes, __m256d no) { return _mm256_blendv_pd(no, yes, mask); }
BL_AVX2 __m256d andn(__m256d a, __m256d b) { return _mm256_andnot_pd(b, a); }  // a and not b
#undef BL_AVX2

/// One control step of the four lanes after their pass (T: pass_lanes' sums at q; busy: bit j set when
/// lane j fits a candidate), with fit_circle's decisions and arithmetic in vector form (AVX2
/// without FMA: every operation rounds as fit_circle's scalar one). The step's stages:
///   accept   the start pass, or a trial that did not raise chi2 (chi_T <= chi (1 + 1e-12) + 1e-300):
///            c += s, N = T, it += 1 (trial) / 0 (start); the fit ends when the step was small or at
///            max_iterations, else an iteration starts at c. A trial that raised chi2: s /= 2, and
///            after 8 halvings the next kind of step (Newton -> Gauss-Newton; after Gauss-Newton: end)
///   steps    at c: Gauss-Newton's g = H^-1 b (det H, predicted decrease g.b) and Newton's
///            n = (H - C)^-1 b (usable when H - C is positive definite)
///   decide   an iteration: near = det H > 0 and g.b < kNewtonZone; the early rejection; Newton's
///            step when near and usable, else Gauss-Newton's (which needs det H > 0); a step whose
///            predicted decrease s.b is below kDecrementTol is taken and ends the fit (chi -= s.b),
///            else it is the next trial
/// Returns the lanes whose fit ended: bit j, lane j ended at a centre (then c and N's chi, H hold the
/// result); bit 4 + j, lane j failed (the others go on with another pass); q the centres of the next
/// passes (c + s).
__attribute__((target("avx2"))) int lanes_round(LaneState& S, const double (*T)[4], int busy,
                                                double max_iterations) {
  const __m256d zero = _mm256_setzero_pd(), one = _mm256_set1_pd(1.0), half = _mm256_set1_pd(0.5);
  const __m256i bit = _mm256_setr_epi64x(1, 2, 4, 8);
  const __m256d live = _mm256_castsi256_pd(_mm256_cmpeq_epi64(_mm256_and_si256(_mm256_set1_epi64x(busy), bit), bit));
  // accept
  const __m256d trial = _mm256_and_pd(ld(S.trial), live), start = andn(live, trial);
  const __m256d tchi = ld(T[0]);
  const __m256d downhill = _mm256_cmp_pd(
      tchi, _mm256_add_pd(_mm256_mul_pd(ld(S.N[0]), _mm256_set1_pd(1.0 + 1e-12)), _mm256_set1_pd(1e-300)), _CMP_LE_OQ);
  const __m256d took = _mm256_and_pd(trial, downhill);  // a trial step accepted
  const __m256d acc = _mm256_or_pd(start, took);
  __m256d N[9];
  for (int i = 0; i < 9; ++i) N[i] = sel(acc, ld(T[i]), ld(S.N[i]));
  __m256d sx = ld(S.sx), sy = ld(S.sy);
  __m256d cx = sel(took, _mm256_add_pd(ld(S.cx), sx), ld(S.cx));
  __m256d cy = sel(took, _mm256_add_pd(ld(S.cy), sy), ld(S.cy));
  const __m256d small = lt(_mm256_add_pd(_mm256_mul_pd(sx, sx), _mm256_mul_pd(sy, sy)), _mm256_set1_pd(kStepTol * kStepTol));
  __m256d it = sel(took, _mm256_add_pd(ld(S.it), one), sel(start, zero, ld(S.it)));
  const __m256d at_max = _mm256_cmp_pd(it, _mm256_set1_pd(max_iterations), _CMP_GE_OQ);
  __m256d done = _mm256_and_pd(took, _mm256_or_pd(small, at_max));
  const __m256d iterate = andn(acc, done);
  // a trial that raised chi2
  const __m256d raised = andn(trial, downhill);
  sx = sel(raised, _mm256_mul_pd(sx, half), sx);
  sy = sel(raised, _mm256_mul_pd(sy, half), sy);
  __m256d halve = sel(raised, _mm256_add_pd(ld(S.halve), one), ld(S.halve));
  const __m256d exhausted = _mm256_and_pd(raised, _mm256_cmp_pd(halve, _mm256_set1_pd(8.0), _CMP_GE_OQ));
  const __m256d kind = ld(S.kind);
  const __m256d was_newton = _mm256_cmp_pd(kind, zero, _CMP_EQ_OQ);
  const __m256d to_gn = _mm256_and_pd(exhausted, was_newton);  // Newton's step failed: Gauss-Newton's
  done = _mm256_or_pd(done, andn(exhausted, was_newton));      // Gauss-Newton's failed too: the end
  // steps
  const __m256d H00 = N[1], H01 = N[2], H11 = N[3], b0 = N[4], b1 = N[5];
  const __m256d gdet = _mm256_sub_pd(_mm256_mul_pd(H00, H11), _mm256_mul_pd(H01, H01));
  const __m256d igdet = _mm256_div_pd(one, gdet);
  const __m256d gx = _mm256_mul_pd(_mm256_sub_pd(_mm256_mul_pd(H11, b0), _mm256_mul_pd(H01, b1)), igdet);
  const __m256d gy = _mm256_mul_pd(_mm256_sub_pd(_mm256_mul_pd(H00, b1), _mm256_mul_pd(H01, b0)), igdet);
  const __m256d gdec = _mm256_add_pd(_mm256_mul_pd(gx, b0), _mm256_mul_pd(gy, b1));
  const __m256d A00 = _mm256_sub_pd(H00, N[6]), A01 = _mm256_sub_pd(H01, N[7]), A11 = _mm256_sub_pd(H11, N[8]);
  const __m256d det = _mm256_sub_pd(_mm256_mul_pd(A00, A11), _mm256_mul_pd(A01, A01));
  const __m256d nok = _mm256_and_pd(gt(A00, zero), gt(det, _mm256_mul_pd(_mm256_mul_pd(_mm256_set1_pd(1e-12), A00), A11)));
  const __m256d idet = _mm256_div_pd(one, det);
  const __m256d nx = _mm256_mul_pd(_mm256_sub_pd(_mm256_mul_pd(A11, b0), _mm256_mul_pd(A01, b1)), idet);
  const __m256d ny = _mm256_mul_pd(_mm256_sub_pd(_mm256_mul_pd(A00, b1), _mm256_mul_pd(A01, b0)), idet);
  // decide
  const __m256d gpos = gt(gdet, zero);
  const __m256d near = _mm256_and_pd(gpos, lt(gdec, _mm256_set1_pd(kNewtonZone)));
  const __m256d chi = N[0], gate = ld(S.gate);
  const __m256d rej_near = gt(_mm256_sub_pd(chi, _mm256_mul_pd(_mm256_set1_pd(4.0), gdec)), _mm256_mul_pd(_mm256_set1_pd(1.5), gate));
  const __m256d rej_far = _mm256_and_pd(_mm256_cmp_pd(it, _mm256_set1_pd(2.0), _CMP_GE_OQ),
                                        gt(_mm256_sub_pd(chi, _mm256_mul_pd(_mm256_set1_pd(8.0), gdec)),
                                           _mm256_mul_pd(_mm256_set1_pd(2.0), gate)));
  const __m256d rejected = _mm256_and_pd(iterate, sel(near, rej_near, rej_far));
  const __m256d fresh = andn(iterate, rejected);                  // an iteration that takes a step
  const __m256d newton = _mm256_and_pd(fresh, _mm256_and_pd(near, nok));
  const __m256d wants = _mm256_or_pd(fresh, to_gn);                // lanes choosing a step now
  const __m256d gn = andn(wants, newton);
  const __m256d failed = _mm256_or_pd(rejected, andn(gn, gpos));  // Gauss-Newton's step needs det H > 0
  const __m256d stepping = andn(wants, failed);
  const __m256d tx = sel(newton, nx, gx), ty = sel(newton, ny, gy);
  const __m256d dec = _mm256_add_pd(_mm256_mul_pd(tx, b0), _mm256_mul_pd(ty, b1));
  const __m256d stop = _mm256_and_pd(stepping, lt(dec, _mm256_set1_pd(kDecrementTol)));
  cx = sel(stop, _mm256_add_pd(cx, tx), cx);
  cy = sel(stop, _mm256_add_pd(cy, ty), cy);
  N[0] = sel(stop, _mm256_max_pd(zero, _mm256_sub_pd(chi, dec)), chi);  // max(chi - dec, 0) as std::max
  done = _mm256_or_pd(done, stop);
  const __m256d next = andn(stepping, stop);  // a new trial step
  sx = sel(next, tx, sx);
  sy = sel(next, ty, sy);
  halve = sel(next, zero, halve);
  _mm256_store_pd(S.kind, sel(next, sel(newton, zero, one), kind));
  _mm256_store_pd(S.trial, _mm256_or_pd(trial, next));
  for (int i = 0; i < 9; ++i) _mm256_store_pd(S.N[i], N[i]);
  _mm256_store_pd(S.cx, cx);
  _mm256_store_pd(S.cy, cy);
  _mm256_store_pd(S.sx, sx);
  _mm256_store_pd(S.sy, sy);
  _mm256_store_pd(S.it, it);
  _mm256_store_pd(S.halve, halve);
  _mm256_store_pd(S.qx, _mm256_add_pd(cx, sx));
  _mm256_store_pd(S.qy, _mm256_add_pd(cy, sy));
  const int mf = _mm256_movemask_pd(_mm256_and_pd(failed, live));
  const int md = _mm256_movemask_pd(_mm256_and_pd(done, live)) & ~mf;
  return md | mf << 4;
}

/// Detector::covariance_info's sums four rays at a time (m a multiple of 4; padded rays, pw = 0, add 0),
/// and the bias sums B = sum_k w_k J_k d_k (detect.hpp, "Bias"; sd_h = sqrt(var_h)).
__attribute__((target("avx2,fma"))) void covariance_avx2(const double* pux, const double* puy, const double* pv,
                                                         const double* pw, int m, double R, double cx, double cy,
                                                         double var_h, double& H00, double& H01, double& H11,
                                                         double& B0, double& B1) {
  const double R2 = R * R, c2 = cx * cx + cy * cy;
  const __m256d vcx = _mm256_set1_pd(cx), vcy = _mm256_set1_pd(cy), vc2 = _mm256_set1_pd(c2),
                vR2 = _mm256_set1_pd(R2), vfloor = _mm256_set1_pd(kGrazingFloor * R), zero = _mm256_setzero_pd(),
                one = _mm256_set1_pd(1.0), half = _mm256_set1_pd(0.5), kcurv = _mm256_set1_pd(R2 * var_h);
  __m256d s00 = zero, s01 = zero, s11 = zero, b0 = zero, b1 = zero;
  for (int k = 0; k < m; k += 4) {
    const __m256d ux = _mm256_loadu_pd(pux + k), uy = _mm256_loadu_pd(puy + k), w0 = _mm256_loadu_pd(pw + k);
    const __m256d a = _mm256_fmadd_pd(uy, vcy, _mm256_mul_pd(ux, vcx));
    const __m256d disc = _mm256_add_pd(_mm256_fmsub_pd(a, a, vc2), vR2);
    const __m256d hit = _mm256_cmp_pd(disc, zero, _CMP_GT_OQ);
    const __m256d iq = _mm256_div_pd(one, _mm256_max_pd(_mm256_sqrt_pd(_mm256_and_pd(hit, disc)), vfloor));
    const __m256d gx = _mm256_blendv_pd(ux, _mm256_fnmadd_pd(_mm256_fmsub_pd(a, ux, vcx), iq, ux), hit);
    const __m256d gy = _mm256_blendv_pd(uy, _mm256_fnmadd_pd(_mm256_fmsub_pd(a, uy, vcy), iq, uy), hit);
    const __m256d curv = _mm256_mul_pd(kcurv, _mm256_mul_pd(iq, _mm256_mul_pd(iq, iq)));
    const __m256d dk = _mm256_and_pd(hit, _mm256_mul_pd(w0, curv));  // w_k d_k: misses are linear (d_k = 0)
    const __m256d wc = _mm256_div_pd(one, _mm256_fmadd_pd(_mm256_mul_pd(half, curv), curv, _mm256_loadu_pd(pv + k)));
    // a real ray that hits: the curvature-inflated weight; one that misses: its weight; padding: 0
    const __m256d w = _mm256_and_pd(_mm256_blendv_pd(w0, wc, hit), _mm256_cmp_pd(w0, zero, _CMP_GT_OQ));
    const __m256d wgx = _mm256_mul_pd(w, gx);
    s00 = _mm256_fmadd_pd(wgx, gx, s00);
    s01 = _mm256_fmadd_pd(wgx, gy, s01);
    s11 = _mm256_fmadd_pd(_mm256_mul_pd(w, gy), gy, s11);
    b0 = _mm256_fmadd_pd(dk, gx, b0);
    b1 = _mm256_fmadd_pd(dk, gy, b1);
  }
  alignas(32) double out[4];
  _mm256_store_pd(out, hsum4(s00, s01, s11, b0));
  H00 = out[0];
  H01 = out[1];
  H11 = out[2];
  B0 = out[3];
  _mm256_store_pd(out, hsum4(b1, zero, zero, zero));
  B1 = out[0];
}

/// normalize_ranges four at a time; returns how many it did (n rounded down to 4).
__attribute__((target("avx2,fma"))) int normalize_avx2(const double* in, int n, double lo, double hi, double* out) {
  const __m256d vlo = _mm256_set1_pd(lo), vhi = _mm256_set1_pd(hi), nan = _mm256_set1_pd(kNaN);
  int i = 0;
  for (; i + 4 <= n; i += 4) {
    const __m256d r = _mm256_loadu_pd(in + i);
    const __m256d ok = _mm256_and_pd(_mm256_cmp_pd(r, vlo, _CMP_GE_OQ), _mm256_cmp_pd(r, vhi, _CMP_LE_OQ));
    _mm256_storeu_pd(out + i, _mm256_blendv_pd(nan, r, ok));
  }
  return i;
}

/// run_weights' loop four ranges at a time while every |k (z - z0)| <= 1/4 (the series' range; e0 =
/// exp_scale exp(k z0) finite, non-zero); returns how many of the m ranges it did (a multiple of 4).
__attribute__((target("avx2,fma"))) int run_weights_avx2(const double* pz, int m, const RangeNoise& nz, double z0,
                                                         double e0, double min_sigma, double* pv, double* pw) {
  const __m256d c0 = _mm256_set1_pd(nz.constant), c1 = _mm256_set1_pd(nz.proportional),
                rate = _mm256_set1_pd(nz.exp_rate), vz0 = _mm256_set1_pd(z0), ve0 = _mm256_set1_pd(e0),
                lo = _mm256_set1_pd(min_sigma), one = _mm256_set1_pd(1.0), quarter = _mm256_set1_pd(0.25),
                absmask = _mm256_castsi256_pd(_mm256_set1_epi64x(0x7fffffffffffffffLL));
  int k = 0;
  for (; k + 4 <= m; k += 4) {
    const __m256d z = _mm256_loadu_pd(pz + k);
    const __m256d d = _mm256_mul_pd(rate, _mm256_sub_pd(z, vz0));
    if (_mm256_movemask_pd(_mm256_cmp_pd(_mm256_and_pd(d, absmask), quarter, _CMP_LE_OQ)) != 0xF) break;
    // exp_near0 (Estrin's scheme, the same grouping)
    const __m256d d2 = _mm256_mul_pd(d, d), d4 = _mm256_mul_pd(d2, d2), d8 = _mm256_mul_pd(d4, d4);
    const __m256d p01 = _mm256_add_pd(one, d), p23 = _mm256_fmadd_pd(d, _mm256_set1_pd(1.0 / 6), _mm256_set1_pd(0.5)),
                  p45 = _mm256_fmadd_pd(d, _mm256_set1_pd(1.0 / 120), _mm256_set1_pd(1.0 / 24)), p67 = _mm256_fmadd_pd(d, _mm256_set1_pd(1.0 / 5040), _mm256_set1_pd(1.0 / 720)),
                  p89 = _mm256_fmadd_pd(d, _mm256_set1_pd(1.0 / 362880), _mm256_set1_pd(1.0 / 40320)),
                  pab = _mm256_fmadd_pd(d, _mm256_set1_pd(1.0 / 39916800), _mm256_set1_pd(1.0 / 3628800)),
                  pcd = _mm256_fmadd_pd(d, _mm256_set1_pd(1.0 / 6227020800.0), _mm256_set1_pd(1.0 / 479001600));
    const __m256d ex = _mm256_add_pd(_mm256_add_pd(_mm256_fmadd_pd(d2, p23, p01), _mm256_mul_pd(d4, _mm256_fmadd_pd(d2, p67, p45))),
                                     _mm256_mul_pd(d8, _mm256_fmadd_pd(d4, pcd, _mm256_fmadd_pd(d2, pab, p89))));
    const __m256d sg = _mm256_max_pd(_mm256_fmadd_pd(ve0, ex, _mm256_fmadd_pd(c1, z, c0)), lo);
    const __m256d v = _mm256_mul_pd(sg, sg);
    _mm256_storeu_pd(pv + k, v);
    _mm256_storeu_pd(pw + k, _mm256_div_pd(one, v));
  }
  return k;
}
#endif

class Detector {
 public:
  Detector(const DetectorConfig& cfg, const double* angles, int n, bool full_circle,
           const double* cosv, const double* sinv)
      : cfg_(cfg), ang_(angles), cos_(cosv), sin_(sinv), n_(n), full_(full_circle), seg_(cfg, n, full_circle) {
    dir_ = check_angles(angles, n);
    spacing_ = n > 1 ? std::fabs(angles[n - 1] - angles[0]) / (n - 1) : 0.0;
  }

  void detect(const double* z, const double* inten, const double* times, int scan,
              std::vector<Detection>& out, std::vector<int>* scan_index) {
#if BEACONLOC_AVX2_PATHS
    if (use_lanes(1)) {
      detect_scans(z, 1, inten, times, false, scan, out, scan_index);
      return;
    }
#endif
    z = gate(z, inten, 0);
    segment(z);
    o_ = 0;
    for (const Run& run : runs_) {
      Detection d;
      if (evaluate(run, z, inten, times, d)) {
        out.push_back(d);
        if (scan_index) scan_index->push_back(scan);
      }
    }
  }

#if BEACONLOC_AVX2_PATHS
  /// fit_lanes pays for `count` scans at a time (AVX2, radius > 0).
  bool use_lanes(int count) const {
    return cfg_.radius > 0.0 && detail::avx2_enabled() && count >= kLaneMinScans;
  }

  /// Several normalised scans (count x n row-major; inten, times likewise, or times shared by all
  /// when !times_per_scan; nullable): the circle fits of all their candidate runs four at a time
  /// (fit_lanes), then the detections scan by scan in the runs' order (as detect, scan by scan).
  void detect_scans(const double* z, int count, const double* inten, const double* times, bool times_per_scan,
                    int first_scan, std::vector<Detection>& out, std::vector<int>* scan_index) {
    const size_t n = static_cast<size_t>(n_);
    if (cfg_.min_ray_intensity > 0.0 && inten && gated_.size() < count * n) gated_.resize(count * n);
    n_cands_ = 0;
    o_ = 0;
    for (int g = 0; g < count; ++g) {
      const double* inten_g = inten ? inten + g * n : nullptr;
      const double* zg = gate(z + g * n, inten_g, g);
      segment(zg);
      for (const Run& run : runs_) {
        if (n_cands_ == cands_.size()) cands_.emplace_back();  // slots are reused, not cleared
        Candidate& c = cands_[n_cands_];
        if (!prepare(run, zg, inten_g, c)) continue;
        c.run = run;
        c.scan = g;
        ++n_cands_;
        o_ += m_pad_;  // the next run's points after this one's
      }
    }
    fit_lanes();
    for (size_t i = 0; i < n_cands_; ++i) {
      const Candidate& c = cands_[i];
      if (!c.ok) continue;
      o_ = c.off;
      m_ = c.m;
      m_pad_ = c.m_pad;
      const double* inten_g = inten ? inten + c.scan * n : nullptr;
      const double* tg = times ? (times_per_scan ? times + c.scan * n : times) : nullptr;
      out.emplace_back();  // filled in place (no copy); taken back when rejected
      if (conclude(c.run, gated(z + c.scan * n, inten_g, c.scan), tg, c.span, c.mean_int, c.gate, c.cx, c.cy, c.H00,
                   c.H01, c.H11, c.rms, out.back())) {
        if (scan_index) scan_index->push_back(first_scan + c.scan);
      } else {
        out.pop_back();
      }
    }
  }
#endif

  /// The scan's ranges with dim rays removed when min_ray_intensity asks for it (into row g of
  /// gated_), else z itself.
  const double* gate(const double* z, const double* inten, int g) {
    if (!(cfg_.min_ray_intensity > 0.0 && inten)) return z;
    const size_t n = static_cast<size_t>(n_);
    if (gated_.size() < (g + 1) * n) gated_.resize((g + 1) * n);
    double* out = gated_.data() + g * n;
    for (int i = 0; i < n_; ++i) out[i] = inten[i] >= cfg_.min_ray_intensity ? z[i] : kNaN;
    return out;
  }
  /// gate's result again (row g of gated_ already filled).
  const double* gated(const double* z, const double* inten, int g) const {
    return (cfg_.min_ray_intensity > 0.0 && inten) ? gated_.data() + static_cast<size_t>(g) * n_ : z;
  }

  const DetectorConfig& config() const { return cfg_; }

 private:
  void segment(const double* z) { seg_.run(z, runs_); }

  /// Angle of ray i, unwrapped to continue the tail of a wrapped run.
  double unwrapped(int i, const Run& run) const {
    return (run.wrapped && i <= run.last) ? ang_[i] + dir_ * 2.0 * kPi : ang_[i];
  }

  /// A closer return or the fan's edge next to ray i on the side `step` (-1 before, +1 after).
  bool bordered_closer(int i, int step, double zmin, const double* z) const {
    int j = i + step;
    if (j < 0 || j >= n_) {
      if (!full_) return true;
      j = (j + n_) % n_;
    }
    return is_return(z[j]) && z[j] < zmin;
  }

  /// A run that passed prepare's checks: its points in the pool (pz_ ... pv_, pidx_), what conclude
  /// needs, and its fit's start and result.
  struct Candidate {
    Run run;
    int scan = 0;  ///< its scan (row of detect_scans' input)
    int off = 0, m = 0, m_pad = 0;  ///< its points: pool entries off .. off + m_pad - 1 (m real ones)
    double span = 0.0, mean_int = 0.0;
    double gate = 0.0;  ///< chi2_gate(dof(m), max_residual)
    bool ok = false;    ///< the fit's outcome, and its results:
    double cx = 0, cy = 0, H00 = 0, H01 = 0, H11 = 0, rms = 0;
    double chi = 0;     ///< fit_lanes: chi2 at the end (before finish)
    bool started = false;  ///< start_point found c0 (then in cx, cy)
  };

  /// A run through its cheap checks (points, span, intensity), its returns gathered and weighted at
  /// o_ in the point pool (m_, m_pad_ set), and the fit's start point c0 (radius > 0); false when
  /// rejected before any fit.
  DETECT_INLINE bool prepare(const Run& run, const double* z, const double* inten, Candidate& c) {
    if (run.count < cfg_.min_points) return false;
    const double R = cfg_.radius;
    const double span = std::fabs(unwrapped(run.last, run) - unwrapped(run.first, run));
    const double tol = cfg_.width_tolerance;
    // Cheap rejection of walls and big objects before any fit.
    if (R > 0.0) {
      // asin(x) >= x: a span within the bound with x in place of asin(x) passes without the asin
      const double r0 = run.zmin + R;
      if (span > (1.0 + tol) * 2.0 * (R / r0) + 2.0 * spacing_ &&
          span > (1.0 + tol) * subtended(R, r0) + 2.0 * spacing_)
        return false;
    } else if (run.zmin * span > (1.0 + tol) * cfg_.reflector_width + 2.0 * run.zmin * spacing_) {
      return false;
    }
    // Gather the run's returns.
    // (into buffers grown to the longest run so far: no allocation, no capacity checks per point)
    const int span_rays = run.wrapped ? (n_ - run.first) + run.last + 1 : run.last - run.first + 1;
    if (static_cast<int>(pz_.size()) < o_ + span_rays + kPad) {
      const size_t k = static_cast<size_t>(std::max({o_ + span_rays + kPad, 32, 2 * static_cast<int>(pz_.size())}));
      pz_.resize(k); pux_.resize(k); puy_.resize(k); pw_.resize(k); pv_.resize(k); pidx_.resize(k);
    }
    // The returns (range, index, direction), then sigma and the weights for all of them: the run's
    // return bits from the segmentation (no test per ray), into local pointers (no reloads of members
    // after each store).
    double *pz = pz_.data() + o_, *pux = pux_.data() + o_, *puy = puy_.data() + o_;
    int* pidx = pidx_.data() + o_;
    int k = 0;
    double isum = 0.0, spx = 0.0, spy = 0.0, smx = 0.0, smy = 0.0, spp = 0.0;
    const double* cosv = cos_;
    const double* sinv = sin_;
    auto take = [&](int i) {
      const double zi = z[i];
      pz[k] = zi;
      pidx[k] = i;
      double ux, uy;
      if (cosv) {
        ux = cosv[i];
        uy = sinv[i];
      } else {
        // the same function as the engine's and the batch's tables: single and batch calls agree bit for bit
        fastmath::sincos_fast(ang_[i], &uy, &ux);
      }
      pux[k] = ux;
      puy[k] = uy;
      ++k;
      if (inten) isum += inten[i];
      // start_point's sums
      spx += zi * ux;
      spy += zi * uy;
      smx += ux;
      smy += uy;
      spp += zi * zi;
    };
    const std::uint64_t* ret = seg_.returns();
    auto take_range = [&](int a, int b) {  // the returns of rays a..b, in order
      const int wa = a >> 6, wb = b >> 6;
      for (int w = wa; w <= wb; ++w) {
        std::uint64_t bits = ret[w];
        if (w == wa) bits &= ~std::uint64_t{0} << (a & 63);
        if (w == wb) bits &= ~std::uint64_t{0} >> (63 - (b & 63));
        for (; bits; bits &= bits - 1) take((w << 6) + __builtin_ctzll(bits));
      }
    };
    if (run.wrapped) {
      take_range(run.first, n_ - 1);
      take_range(0, run.last);
    } else {
      take_range(run.first, run.last);
    }
    m_ = k;
    run_weights(run.zmin);
    const int m = m_;
    pad_points();
    const double mean_int = inten ? isum / m : 0.0;
    if (cfg_.min_intensity > 0.0 && !(mean_int >= cfg_.min_intensity)) return false;
    c.ok = false;
    c.started = false;
    c.off = o_;
    c.m = m;
    c.m_pad = m_pad_;
    c.span = span;
    c.mean_int = mean_int;
    c.gate = R > 0.0 ? chi2_gate(dof(m), cfg_.max_residual) : 0.0;
    if (R > 0.0) c.started = start_point(R, m, spx, spy, smx, smy, spp, c.cx, c.cy);
    return true;
  }

  /// One run, start to end: prepare, the fit (circle, or the mean point for radius 0), conclude.
  bool evaluate(const Run& run, const double* z, const double* inten, const double* times,
                Detection& d) {
    Candidate c;
    if (!prepare(run, z, inten, c)) return false;
    double cx = 0, cy = 0, H00 = 0, H01 = 0, H11 = 0, rms = 0.0;
    if (cfg_.radius > 0.0) {
      cx = c.cx;  // the start point
      cy = c.cy;
      if (!(c.started && fit_circle(cfg_.radius, c.gate, cx, cy, H00, H01, H11, rms))) return false;
    } else {
      mean_point(cx, cy, H00, H01, H11);
    }
    return conclude(run, z, times, c.span, c.mean_int, c.gate, cx, cy, H00, H01, H11, rms, d);
  }

  /// The checks after the fit (range, residual, width, position along the run) and the detection:
  /// the run's points at o_ (m_ of them), the fit's centre c and information H.
  /// gate: the candidate's chi2_gate(dof(m), max_residual) (prepare's).
  DETECT_INLINE bool conclude(const Run& run, const double* z, const double* times, double span, double mean_int,
                              double gate, double cx, double cy, double H00, double H01, double H11, double rms,
                              Detection& d) const {
    const double R = cfg_.radius;
    const double tol = cfg_.width_tolerance;
    const int m = m_;
    const double r = std::sqrt(cx * cx + cy * cy);
    if (!(std::isfinite(r) && r > R * (1.0 + 1e-6) && r > 0.0)) return false;
    if (R > 0.0 && !(rms * rms * dof(m) <= gate)) return false;
    const double phi = fastmath::atan2_fast(cy, cx);

    // Width against the fitted range, and the centre must lie in front of the run.
    const bool occluded = bordered_closer(run.first, -1, run.zmin, z) ||
                          bordered_closer(run.last, +1, run.zmin, z);
    double expected = 0.0;
    if (R > 0.0) {
      expected = subtended(R, r);
      if (span > (1.0 + tol) * expected + spacing_) return false;
      if (!occluded && span < (1.0 - tol) * expected - 2.0 * spacing_) return false;
    } else if (r * span > (1.0 + tol) * cfg_.reflector_width + r * spacing_) {
      return false;
    }
    const double along = wrap_fast(phi - ang_[run.first]) * dir_;  // from the run's first ray
    if (along < -0.5 * expected - spacing_ || along > span + 0.5 * expected + spacing_) return false;

    // Covariance of the centre: Sigma_c = H^-1, then (r, phi) by G = d(r, phi)/dc.
    const double det = H00 * H11 - H01 * H01;
    if (!(det > 0.0) || !std::isfinite(det)) return false;
    const double S00 = H11 / det, S01 = -H01 / det, S11 = H00 / det;
    // A degenerate fit: the rays do not fix the centre (two rays in one direction at the seam of a fan
    // that overlaps itself, two rays that both graze the circle), so that its covariance is orders of
    // magnitude beyond what the rays' noise allows. Such a detection would match any beacon.
    if (R > 0.0) {
      const double sz = ray_sigma(cfg_, run.zmin);
      if (!(S00 + S11 <= kDegenerateSigmas * kDegenerateSigmas * sz * sz)) return false;
    }
    const double g00 = cx / r, g01 = cy / r, g10 = -cy / (r * r), g11 = cx / (r * r);
    const double vr = g00 * g00 * S00 + 2 * g00 * g01 * S01 + g01 * g01 * S11;
    const double vp = g10 * g10 * S00 + 2 * g10 * g11 * S01 + g11 * g11 * S11;
    const double crp = g00 * g10 * S00 + (g00 * g11 + g01 * g10) * S01 + g01 * g11 * S11;

    // Time: the run's ray nearest the fitted bearing.
    double t = 0.0;
    if (times) {
      double best = kInf;
      for (int k = 0; k < m; ++k) {
        const double e = std::fabs(wrap_fast(ang_[pidx_[o_ + k]] - phi));
        if (e < best) { best = e; t = times[pidx_[o_ + k]]; }
      }
    }

    d.obs.range = r;
    d.obs.bearing = phi;
    d.obs.var_range = vr;
    d.obs.cov_range_bearing = crp;
    d.obs.var_bearing = vp;
    d.obs.time_offset = t;
    d.x = cx;
    d.y = cy;
    d.var_x = S00;
    d.cov_xy = S01;
    d.var_y = S11;
    d.rms_residual = rms;
    d.width = span;
    d.n_points = m;
    d.first_ray = run.first;
    d.last_ray = run.last;
    d.mean_intensity = mean_int;
    const double coverage = expected > 0.0 ? std::min(1.0, std::max(span, spacing_) / expected) : 1.0;
    const double excess = std::max(0.0, rms - 1.0);
    d.quality = coverage / (1.0 + excess * excess);
    d.occluded = occluded;
    return std::isfinite(vr) && std::isfinite(vp) && std::isfinite(crp) && std::isfinite(t);
  }

  /// pv_ = sigma(z)^2 and pw_ = 1 / pv_ of the run's m_ returns. sigma's exponential term relative to
  /// the run's nearest range z0: exp(k z) = exp(k z0) exp(k (z - z0)), the second factor by its series
  /// (the ranges of one run are close; libm's exp once per run, and for a range with |k (z - z0)| > 1/4).
  void run_weights(double z0) {
    const RangeNoise& nz = cfg_.noise;
    const int m = m_;
    const double e0 = nz.exp_scale != 0.0 ? nz.exp_scale * fastmath::exp_fast(nz.exp_rate * z0) : 0.0;
    const bool e0_ok = std::isfinite(e0) && e0 != 0.0;
    int k = 0;
#if BEACONLOC_AVX2_PATHS
    if (detail::avx2_enabled() && e0_ok) k = run_weights_avx2(pz_.data() + o_, m, nz, z0, e0, cfg_.min_sigma, pv_.data() + o_, pw_.data() + o_);
#endif
    for (; k < m; ++k) {
      const double zi = pz_[o_ + k];
      double s = nz.constant + nz.proportional * zi;
      if (nz.exp_scale != 0.0) {
        const double d = nz.exp_rate * (zi - z0);
        s += (e0_ok && std::fabs(d) <= 0.25) ? e0 * exp_near0(d) : nz.exp_scale * fastmath::exp_fast(nz.exp_rate * zi);
      }
      s = std::max(s, cfg_.min_sigma);
      pv_[o_ + k] = s * s;
      pw_[o_ + k] = 1.0 / pv_[o_ + k];
    }
  }

  /// The run's returns padded to a multiple of kPad with copies of the last one at weight 0 (they add
  /// exact zeros to every sum), so that the vector passes need no scalar tail.
  void pad_points() {
    m_pad_ = m_;
    if (m_ == 0) return;
    const int last = m_ - 1;
    while (m_pad_ % kPad != 0) {
      pz_[o_ + m_pad_] = pz_[o_ + last];
      pux_[o_ + m_pad_] = pux_[o_ + last];
      puy_[o_ + m_pad_] = puy_[o_ + last];
      pw_[o_ + m_pad_] = 0.0;
      pv_[o_ + m_pad_] = pv_[o_ + last];
      ++m_pad_;
    }
  }

  Normal pass(double R, double cx, double cy) const {
#if BEACONLOC_AVX2_PATHS
    if (detail::avx2_enabled()) return pass_avx2(pux_.data() + o_, puy_.data() + o_, pz_.data() + o_, pw_.data() + o_, m_pad_, R, cx, cy);
#endif
    const double R2 = R * R, c2 = cx * cx + cy * cy, floor = kGrazingFloor * R;
    Normal N{0, 0, 0, 0, 0, 0, 0, 0, 0};
    const int m = m_pad_;
    const double *pux = pux_.data() + o_, *puy = puy_.data() + o_, *pz = pz_.data() + o_, *pw = pw_.data() + o_;
    int k = 0;
#if defined(__SSE2__)
    // Two rays at a time in SSE2 (the x86-64 baseline): the same operations per ray as the scalar
    // loop below, in the same order; only the sums run as two interleaved partial sums.
    {
      const __m128d vcx = _mm_set1_pd(cx), vcy = _mm_set1_pd(cy), vc2 = _mm_set1_pd(c2), vR2 = _mm_set1_pd(R2);
      const __m128d vfloor = _mm_set1_pd(floor), zero = _mm_setzero_pd(), one = _mm_set1_pd(1.0);
      __m128d schi = zero, s00 = zero, s01 = zero, s11 = zero, sb0 = zero, sb1 = zero;
      __m128d c00 = zero, c01 = zero, c11 = zero;
      for (; k + 1 < m; k += 2) {
        const __m128d ux = _mm_loadu_pd(pux + k), uy = _mm_loadu_pd(puy + k);
        const __m128d a = _mm_add_pd(_mm_mul_pd(ux, vcx), _mm_mul_pd(uy, vcy));
        const __m128d disc = _mm_add_pd(_mm_sub_pd(_mm_mul_pd(a, a), vc2), vR2);
        const __m128d hit = _mm_cmpgt_pd(disc, zero);
        const __m128d sq = _mm_sqrt_pd(_mm_and_pd(hit, disc));
        const __m128d inv = _mm_and_pd(hit, _mm_div_pd(one, _mm_max_pd(sq, vfloor)));
        const __m128d curved = _mm_and_pd(hit, _mm_cmpgt_pd(sq, vfloor));
        const __m128d rho = _mm_sub_pd(a, sq);
        const __m128d gx = _mm_sub_pd(ux, _mm_mul_pd(_mm_sub_pd(_mm_mul_pd(a, ux), vcx), inv));
        const __m128d gy = _mm_sub_pd(uy, _mm_mul_pd(_mm_sub_pd(_mm_mul_pd(a, uy), vcy), inv));
        const __m128d e = _mm_sub_pd(_mm_loadu_pd(pz + k), rho), w = _mm_loadu_pd(pw + k);
        const __m128d we = _mm_mul_pd(w, e);
        schi = _mm_add_pd(schi, _mm_mul_pd(we, e));
        const __m128d wgx = _mm_mul_pd(w, gx), wgy = _mm_mul_pd(w, gy);
        s00 = _mm_add_pd(s00, _mm_mul_pd(wgx, gx));
        s01 = _mm_add_pd(s01, _mm_mul_pd(wgx, gy));
        s11 = _mm_add_pd(s11, _mm_mul_pd(wgy, gy));
        sb0 = _mm_add_pd(sb0, _mm_mul_pd(wgx, e));
        sb1 = _mm_add_pd(sb1, _mm_mul_pd(wgy, e));
        const __m128d t = _mm_and_pd(curved, _mm_mul_pd(_mm_mul_pd(we, vR2), _mm_mul_pd(inv, _mm_mul_pd(inv, inv))));
        c00 = _mm_add_pd(c00, _mm_mul_pd(t, _mm_mul_pd(uy, uy)));
        c01 = _mm_sub_pd(c01, _mm_mul_pd(t, _mm_mul_pd(ux, uy)));
        c11 = _mm_add_pd(c11, _mm_mul_pd(t, _mm_mul_pd(ux, ux)));
      }
      auto hsum = [](__m128d v) { return _mm_cvtsd_f64(v) + _mm_cvtsd_f64(_mm_unpackhi_pd(v, v)); };
      N = {hsum(schi), hsum(s00), hsum(s01), hsum(s11), hsum(sb0), hsum(sb1), hsum(c00), hsum(c01), hsum(c11)};
    }
#endif
    for (; k < m; ++k) {
      const double ux = pux[k], uy = puy[k];
      const double a = ux * cx + uy * cy;
      const double disc = a * a - c2 + R2;
      // Branch-free (hits and misses alternate unpredictably at a run's edges): a ray that misses
      // the circle (disc <= 0) gets s = 0 and inv = 0, i.e. its closest approach rho = a, J = u.
      const bool hit = disc > 0.0;
      const double s = std::sqrt(hit ? disc : 0.0);
      const double inv = hit ? 1.0 / std::max(s, floor) : 0.0;
      const double rho = a - s;
      const double gx = ux - (a * ux - cx) * inv;
      const double gy = uy - (a * uy - cy) * inv;
      const double e = pz[k] - rho, w = pw[k];
      N.chi += w * e * e;
      N.H00 += w * gx * gx;
      N.H01 += w * gx * gy;
      N.H11 += w * gy * gy;
      N.b0 += w * gx * e;
      N.b1 += w * gy * e;
      const double t = (hit && s > floor) ? w * e * R2 * inv * inv * inv : 0.0;
      N.C00 += t * uy * uy;
      N.C01 -= t * ux * uy;
      N.C11 += t * ux * ux;
    }
    return N;
  }

  /// Information H = J^T W_eff J for Sigma_c. A ray's range is a curved function of the centre's
  /// offset h across it: d^2 rho / dh^2 = R^2 / s^3, s = sqrt(disc). With sigma_h^2 the centre's
  /// variance across the beam, the linearisation error adds 0.5 (R^2 sigma_h^2 / s^3)^2 to the ray's
  /// variance (second-order term of a Gaussian); sigma_h from the plain information, then one pass.
  /// The same pass sums B = sum_k w_k J_k d_k; with bias_correction c moves by -b = Sigma B / 2
  /// (Sigma the plain (J^T W J)^-1; detect.hpp, "Bias").
  void covariance_info(double R, double& cx, double& cy, double& H00, double& H01, double& H11) const {
    // H00, H01, H11 come in as the plain J^T W J (var_h = 0, the fit's last pass): sigma_h from it,
    // then one pass with the curvature term at that sigma_h.
    const double R2 = R * R, c2 = cx * cx + cy * cy, rr = std::sqrt(c2);
    const double vx = -cy / rr, vy = cx / rr;  // across the beam
    const int m = m_;
    double det = H00 * H11 - H01 * H01;
    if (!(det > 0.0)) return;
    const double var_h = (H11 * vx * vx - 2.0 * H01 * vx * vy + H00 * vy * vy) / det;
    const double S00 = H11 / det, S01 = -H01 / det, S11 = H00 / det;  // the plain Sigma
    H00 = H01 = H11 = 0.0;
    double B0 = 0.0, B1 = 0.0;
    int k = 0;
#if BEACONLOC_AVX2_PATHS
    if (detail::avx2_enabled()) {
      covariance_avx2(pux_.data() + o_, puy_.data() + o_, pv_.data() + o_, pw_.data() + o_, m_pad_, R, cx, cy, var_h,
                      H00, H01, H11, B0, B1);
      k = m;
    }
#endif
    for (; k < m; ++k) {
      const double ux = pux_[o_ + k], uy = puy_[o_ + k];
      const double a = ux * cx + uy * cy, disc = a * a - c2 + R2;
      double gx = ux, gy = uy, w = pw_[o_ + k], dk = 0.0;  // dk = w_k d_k (a miss is linear: d_k = 0)
      if (disc > 0.0) {
        const double sq = std::max(std::sqrt(disc), kGrazingFloor * R), iq = 1.0 / sq;
        gx = ux - (a * ux - cx) * iq;
        gy = uy - (a * uy - cy) * iq;
        const double curv = R2 * var_h * iq * iq * iq;
        w = 1.0 / (pv_[o_ + k] + 0.5 * curv * curv);
        dk = pw_[o_ + k] * curv;
      }
      H00 += w * gx * gx;
      H01 += w * gx * gy;
      H11 += w * gy * gy;
      B0 += dk * gx;
      B1 += dk * gy;
    }
    if (cfg_.bias_correction) {
      // -b = Sigma B / 2, its range part only (the bearing's bias is nil by symmetry over where the rays
      // fall, and its estimate at c_hat is noise: +12 % lateral spread at 1-4 m), at most the range's sigma,
      // and tapered by 1 / (1 + q^2), q = (sigma_h^2 + sigma_1^2) / R^2 (sigma_1: the run's first ray),
      // where the second-order expansion fails: the centre's sigma across the beam, or a ray's, near R
      // (SimTwo beyond 2 m, sigma >= 4 cm, R = 5 cm); 0.97 for sigma_h = R / 3 and sigma = R / 4
      // The bias grows with the rays' true noise variance; the fit weighs them by sigma floored at
      // min_sigma: scaled by (sigma / floored sigma)^2 (0 for a noise-free model, whose rays are exact).
      const double ex = cx / rr, ey = cy / rr, q = (var_h + pv_[o_]) / R2;
      const double sn = fastmath::range_sigma_fast(cfg_.noise, pz_[o_]);
      const double noise_share = std::min(1.0, sn * sn / pv_[o_]);
      const double dr = 0.5 * (ex * (S00 * B0 + S01 * B1) + ey * (S01 * B0 + S11 * B1)) * noise_share / (1.0 + q * q);
      const double sr = std::sqrt(ex * ex * S00 + 2.0 * ex * ey * S01 + ey * ey * S11);
      const double step = std::max(-sr, std::min(sr, dr));
      if (std::isfinite(step)) {
        cx += step * ex;
        cy += step * ey;
      }
    }
  }

  /// The fit's start point c0 from sums over the run's m returns (prepare's gather loop): px, py =
  /// sum p_k, mx, my = sum u_k, pp = sum |p_k|^2 = sum z_k^2 (unit directions); false when the mean
  /// ray direction is undefined.
  static bool start_point(double R, int m, double px, double py, double mx, double my, double pp, double& cx,
                          double& cy) {
    const double mn = std::sqrt(mx * mx + my * my);
    if (!(mn > 0.0)) return false;
    // c0 = t v, v = mean direction, t the far root of mean_k |p_k - t v|^2 = R^2 (the centre behind
    // the points at the right depth); fallback mean point + R v.
    const double vx = mx / mn, vy = my / mn;
    const double pv = (px * vx + py * vy) / m;
    pp /= m;
    const double q = pv * pv - pp + R * R;
    if (q >= 0.0) {
      const double t = pv + std::sqrt(q);
      cx = t * vx;
      cy = t * vy;
    } else {
      cx = px / m + R * vx;
      cy = py / m + R * vy;
    }
    return true;
  }

  /// The known-radius fit from c0 (in cx, cy: start_point); false when it fails or its chi2 cannot
  /// get below `gate`. (fit_lanes runs the same steps as a state machine, four fits at once.)
  bool fit_circle(double R, double gate, double& cx, double& cy, double& H00, double& H01, double& H11,
                  double& rms) const {
    // Newton's method (the exact Hessian H - C while it is positive definite: quadratic convergence
    // also for the noisy, curved problem of a few rays on a small circle), Gauss-Newton's H otherwise,
    // backtracking by halving when chi2 grows.
    Normal N = pass(R, cx, cy);
    for (int it = 0; it < cfg_.max_iterations; ++it) {
      bool accepted = false, small = false;
      // Near the optimum (the Gauss-Newton step's predicted decrease below kNewtonZone: within about a
      // standard deviation) first Newton's step, when H - C is positive definite; Gauss-Newton's
      // otherwise, and after a Newton step that no halving makes downhill (the rays' hit / miss
      // switches make chi2 only piecewise smooth). Far from it, Newton's curvature term can jump to
      // another basin of a flat chi2 (few rays, far beacon).
      const double gdet = N.H00 * N.H11 - N.H01 * N.H01;
      const double igdet = 1.0 / gdet;
      const double gx = (N.H11 * N.b0 - N.H01 * N.b1) * igdet, gy = (N.H00 * N.b1 - N.H01 * N.b0) * igdet;
      const double gdec = gx * N.b0 + gy * N.b1;
      const bool near = gdet > 0.0 && gdec < kNewtonZone;
      // Near the optimum chi2 can drop by about the predicted decrease at most: a run whose chi2 stays
      // above the residual gate even so is no beacon of this radius (clutter), rejected now instead of
      // after converging.
      // Farther out (from the third iteration on) the same with a wider margin.
      if (near ? N.chi - 4.0 * gdec > 1.5 * gate : (it >= 2 && N.chi - 8.0 * gdec > 2.0 * gate)) return false;
      for (int kind = near ? 0 : 1; kind < 2 && !accepted; ++kind) {
        double sx = gx, sy = gy;  // Gauss-Newton's step, solved above
        if (kind == 0) {
          const double A00 = N.H00 - N.C00, A01 = N.H01 - N.C01, A11 = N.H11 - N.C11;
          const double det = A00 * A11 - A01 * A01;
          if (!(A00 > 0.0 && det > 1e-12 * A00 * A11)) continue;
          const double idet = 1.0 / det;
          sx = (A11 * N.b0 - A01 * N.b1) * idet;
          sy = (A00 * N.b1 - A01 * N.b0) * idet;
        } else if (!(gdet > 0.0)) {
          return false;
        }
        // stop once the step's predicted chi2 decrease (step^T A step = step . b) is statistically nil
        const double dec = sx * N.b0 + sy * N.b1;
        if (dec < kDecrementTol) {
          // the last step taken without another pass: chi2 at its end by the quadratic model
          cx += sx;
          cy += sy;
          N.chi = std::max(N.chi - dec, 0.0);
          return finish(R, cx, cy, N, H00, H01, H11, rms);
        }
        for (int halve = 0; halve < 8; ++halve) {
          const Normal T = pass(R, cx + sx, cy + sy);
          if (T.chi <= N.chi * (1.0 + 1e-12) + 1e-300) {
            cx += sx; cy += sy;
            N = T;
            accepted = true;
            small = sx * sx + sy * sy < kStepTol * kStepTol;
            break;
          }
          sx *= 0.5; sy *= 0.5;
        }
      }
      if (!accepted || small) break;
    }
    return finish(R, cx, cy, N, H00, H01, H11, rms);
  }

  /// The fit's end at the centre c with its chi2: the information for Sigma_c, the rms residual, and c
  /// with its bias removed (bias_correction).
  bool finish(double R, double& cx, double& cy, const Normal& N, double& H00, double& H01, double& H11,
              double& rms) const {
    H00 = N.H00;
    H01 = N.H01;
    H11 = N.H11;
    covariance_info(R, cx, cy, H00, H01, H11);
    rms = std::sqrt(N.chi / dof(m_));
    return std::isfinite(cx) && std::isfinite(cy) && std::isfinite(rms);
  }

#if BEACONLOC_AVX2_PATHS
  /// Four lanes and their interleaved columns (pass_lanes' ux, uy, z, w: entry 4 k + j is ray k of
  /// lane j's run).
  struct LaneGroup {
    LaneState S{};
    int cand[4] = {-1, -1, -1, -1};  ///< the candidate each lane fits (index into cands_); -1: idle
    int ext[4] = {0, 0, 0, 0};       ///< rows of lane j's column that may hold a non-zero weight
    int m[4] = {0, 0, 0, 0};         ///< the points of lane j's candidate (0: idle)
    std::vector<double> ux, uy, z, w;
  };

  /// Candidate c's points into lane j's column of group L, the rest of the column's non-zero weights
  /// cleared.
  void load_lane(LaneGroup& L, int j, const Candidate& c) {
    for (int k = 0; k < c.m; ++k) {
      const size_t i = 4 * static_cast<size_t>(k) + j, p = static_cast<size_t>(c.off + k);
      L.ux[i] = pux_[p];
      L.uy[i] = puy_[p];
      L.z[i] = pz_[p];
      L.w[i] = pw_[p];
    }
    for (int k = c.m; k < L.ext[j]; ++k) L.w[4 * static_cast<size_t>(k) + j] = 0.0;
    L.ext[j] = c.m;
  }

  /// The circle fits of cands_, four at a time in rounds (pass_lanes, then lanes_round) in each of
  /// kLaneGroups groups of lanes (one group's pass runs while another's control waits for its
  /// sums: their latencies overlap); a lane whose fit ended takes the next waiting candidate.
  /// Candidates wait in order of their number of points (runs of similar lengths share passes);
  /// runs longer than kLaneMaxPoints are fit on their own (fit_circle). finish (Sigma_c's
  /// information, rms) comes after all fits.
  void fit_lanes() {
    const int nc = static_cast<int>(n_cands_);
    if (nc == 0) return;
    const double R = cfg_.radius;
    order_.clear();
    int kmax = 0;
    for (int i = 0; i < nc; ++i) {
      Candidate& c = cands_[i];
      if (c.m > kLaneMaxPoints) {
        o_ = c.off;
        m_ = c.m;
        m_pad_ = c.m_pad;
        c.ok = c.started && fit_circle(R, c.gate, c.cx, c.cy, c.H00, c.H01, c.H11, c.rms);
        continue;
      }
      order_.push_back(i);
      kmax = std::max(kmax, c.m);
    }
    const int nq = static_cast<int>(order_.size());
    if (nq == 0) return;
    // the queue by number of points (counting sort)
    counts_.assign(static_cast<size_t>(kmax) + 2, 0);
    for (int i : order_) ++counts_[cands_[i].m + 1];
    for (int m = 1; m <= kmax + 1; ++m) counts_[m] += counts_[m - 1];
    queue_.resize(order_.size());
    for (int i : order_) queue_[counts_[cands_[i].m]++] = i;
    order_.swap(queue_);
    const size_t rows = 4 * static_cast<size_t>(kmax);
    for (LaneGroup& L : groups_)
      if (L.w.size() < rows) {  // grown with zeros: rows never written have weight 0
        L.ux.resize(rows);
        L.uy.resize(rows);
        L.z.resize(rows);
        L.w.resize(rows);
      }
    int next = 0;
    auto take = [&](LaneGroup& L, int j) {  // lane j of L takes the next waiting candidate with a start point
      while (next < nq) {
        const int ci = order_[next++];
        const Candidate& c = cands_[ci];
        if (!c.started) continue;  // c.ok stays false
        L.S.cx[j] = L.S.qx[j] = c.cx;
        L.S.cy[j] = L.S.qy[j] = c.cy;
        L.S.trial[j] = 0.0;  // phase start
        L.S.gate[j] = c.gate;
        load_lane(L, j, c);
        L.cand[j] = ci;
        L.m[j] = c.m;  // >= min_points >= 1
        return;
      }
      L.cand[j] = -1;
      L.m[j] = 0;
    };
    for (LaneGroup& L : groups_)
      for (int j = 0; j < 4; ++j) take(L, j);
    alignas(32) double out[kLaneGroups][9][4];
    int busy[kLaneGroups];
    const double max_it = cfg_.max_iterations;
    for (;;) {
      bool any = false;
      for (int g = 0; g < kLaneGroups; ++g) {  // the passes
        LaneGroup& L = groups_[g];
        const int K = std::max(std::max(L.m[0], L.m[1]), std::max(L.m[2], L.m[3]));
        busy[g] = (L.m[0] > 0) | (L.m[1] > 0) << 1 | (L.m[2] > 0) << 2 | (L.m[3] > 0) << 3;
        if (K == 0) continue;
        any = true;
        pass_lanes(L.ux.data(), L.uy.data(), L.z.data(), L.w.data(), K, R, L.S.qx, L.S.qy, out[g]);
      }
      if (!any) break;  // every lane idle: all fits done
      for (int g = 0; g < kLaneGroups; ++g) {  // the control steps
        if (busy[g] == 0) continue;
        LaneGroup& L = groups_[g];
        const int ended = lanes_round(L.S, out[g], busy[g], max_it);
        for (int e = (ended | ended >> 4) & 15; e; e &= e - 1) {
          const int j = __builtin_ctz(static_cast<unsigned>(e));
          Candidate& c = cands_[L.cand[j]];
          if (ended >> j & 1) {  // done: its centre, chi2 and H; finish follows
            c.cx = L.S.cx[j];
            c.cy = L.S.cy[j];
            c.chi = L.S.N[0][j];
            c.H00 = L.S.N[1][j];
            c.H01 = L.S.N[2][j];
            c.H11 = L.S.N[3][j];
            c.ok = true;
          }
          take(L, j);
        }
      }
    }
    // finish (Sigma_c's information, the rms residual) of the fits that ended well, all last
    for (int i : order_) {
      Candidate& c = cands_[i];
      if (!c.ok) continue;
      o_ = c.off;
      m_ = c.m;
      m_pad_ = c.m_pad;
      const Normal N{c.chi, c.H00, c.H01, c.H11, 0, 0, 0, 0, 0};
      c.ok = finish(R, c.cx, c.cy, N, c.H00, c.H01, c.H11, c.rms);
    }
  }
#endif

  /// Radius 0: the weighted mean point; along-ray variance from the ranges, across-ray variance
  /// (r d)^2 / 12 from where the reflector's edges fall between rays (d = ray spacing).
  void mean_point(double& cx, double& cy, double& H00, double& H01, double& H11) const {
    const int m = m_;
    double W = 0, sx = 0, sy = 0, A00 = 0, A01 = 0, A11 = 0;
    for (int k = 0; k < m; ++k) {
      const double w = pw_[o_ + k];
      W += w;
      sx += w * pz_[o_ + k] * pux_[o_ + k];
      sy += w * pz_[o_ + k] * puy_[o_ + k];
      A00 += w * pux_[o_ + k] * pux_[o_ + k];
      A01 += w * pux_[o_ + k] * puy_[o_ + k];
      A11 += w * puy_[o_ + k] * puy_[o_ + k];
    }
    cx = sx / W;
    cy = sy / W;
    const double r = std::sqrt(cx * cx + cy * cy);
    const double vx = r > 0 ? -cy / r : 0.0, vy = r > 0 ? cx / r : 1.0;
    const double lat = std::max(r * spacing_, cfg_.min_sigma);
    const double vl = lat * lat / 12.0;
    // Sigma_c = sum w u u^T / W^2 + vl v v^T; returned as its inverse H (the fit's convention).
    const double S00 = A00 / (W * W) + vl * vx * vx, S01 = A01 / (W * W) + vl * vx * vy,
                 S11 = A11 / (W * W) + vl * vy * vy;
    const double det = S00 * S11 - S01 * S01;
    H00 = S11 / det;
    H01 = -S01 / det;
    H11 = S00 / det;
  }

  const DetectorConfig& cfg_;
  const double* ang_;
  const double* cos_;
  const double* sin_;
  int n_;
  bool full_;
  int dir_ = 1;
  double spacing_ = 0.0;
  detail::ScanSegmenter seg_;
  std::vector<Run> runs_;
  std::vector<double> gated_;  // ranges with dim rays removed (min_ray_intensity)
  std::vector<double> pz_, pux_, puy_, pw_, pv_;  // the current run's returns (pv_ = sigma^2): m_ of them
  std::vector<int> pidx_;
  int o_ = 0;      // the current run's first entry in those buffers (AVX2: each candidate run of a scan has its own)
  int m_ = 0;
  int m_pad_ = 0;  // m_ rounded up to kPad (pad_points)
  std::vector<Candidate> cands_;  // the scans' candidate runs (AVX2 path): the first n_cands_
  size_t n_cands_ = 0;
#if BEACONLOC_AVX2_PATHS
  LaneGroup groups_[kLaneGroups];  // fit_lanes' lanes
  std::vector<int> order_, queue_, counts_;  // fit_lanes' queue (counting sort by m)
#endif
};

}  // namespace

void normalize_ranges(const double* in, int n, double range_min, double range_max, double* out) {
  // A return is r in [lo, hi]: lo > 0 (the smallest positive double when range_min <= 0), hi below
  // the Hokuyo codes and range_max. NaN and +-inf fail one of the two comparisons; the loop is
  // branch-free, so it vectorises.
  double lo = std::isfinite(range_min) ? range_min : 0.0;
  if (!(lo > 0.0)) lo = std::numeric_limits<double>::denorm_min();
  double hi = std::nextafter(kHokuyoErrorMin, 0.0);
  if (std::isfinite(range_max) && range_max > 0.0) hi = std::min(hi, range_max);
  int i = 0;
#if BEACONLOC_AVX2_PATHS
  if (detail::avx2_enabled()) i = normalize_avx2(in, n, lo, hi, out);
#endif
  for (; i < n; ++i) {
    const double r = in[i];
    out[i] = (r >= lo && r <= hi) ? r : kNaN;
  }
}

namespace detail {

namespace {

/// Bits of the segmentation masks (ScanSegmenter): ret bit i = ray i is a return; near bit i = rays i
/// and i - 1 are returns and |z_i - z_(i-1)| <= max_jump. Every word of the (n + 63) / 64 is written
/// (bits past n: 0); a word's bits are gathered in registers, then stored.
void segment_masks(const double* z, int n, double max_jump, std::uint64_t* ret, std::uint64_t* near) {
  bool prev = false;
  for (int w = 0; w * 64 < n; ++w) {
    std::uint64_t r = 0, c = 0;
    const int end = std::min(n, w * 64 + 64);
    for (int i = w * 64; i < end; ++i) {
      const bool ri = is_return(z[i]);
      const bool ci = ri && prev && std::fabs(z[i] - z[i - 1]) <= max_jump;
      r |= static_cast<std::uint64_t>(ri) << (i & 63);
      c |= static_cast<std::uint64_t>(ci) << (i & 63);
      prev = ri;
    }
    ret[w] = r;
    near[w] = c;
  }
}

#if BEACONLOC_AVX2_PATHS
/// segment_masks_avx2's four rays v (p: the rays before them) into bits shift.. of r (returns) and j
/// (|v - p| <= max_jump; NaN: not).
__attribute__((target("avx2"), always_inline)) inline void mask_quad(const __m256d& v, const __m256d& p, int shift,
                                                                  const __m256d& jump, std::uint64_t& r,
                                                                  std::uint64_t& j) {
  const __m256d rv = _mm256_and_pd(_mm256_cmp_pd(v, _mm256_setzero_pd(), _CMP_GT_OQ),
                                   _mm256_cmp_pd(v, _mm256_set1_pd(kInf), _CMP_LT_OQ));
  const __m256d d = _mm256_andnot_pd(_mm256_set1_pd(-0.0), _mm256_sub_pd(v, p));
  r |= static_cast<std::uint64_t>(_mm256_movemask_pd(rv)) << shift;
  j |= static_cast<std::uint64_t>(_mm256_movemask_pd(_mm256_cmp_pd(d, jump, _CMP_LE_OQ))) << shift;
}

/// segment_masks four rays per compare (the same comparisons: the same bits); near = returns whose ray
/// before is a return (the return bits shifted by one) and within max_jump of it.
__attribute__((target("avx2"))) void segment_masks_avx2(const double* z, int n, double max_jump, std::uint64_t* ret,
                                                        std::uint64_t* near) {
  const __m256d jump = _mm256_set1_pd(max_jump);
  const int words = (n + 63) / 64;
  std::uint64_t carry = 0;  // the return bit of the ray before the word
  for (int w = 0; w < words; ++w) {
    std::uint64_t r = 0, j = 0;
    const int base = w * 64;
    int k = 0;
    if (base == 0 && n >= 4) {  // ray 0: no ray before it (its near bit is 0 whatever j says)
      mask_quad(_mm256_loadu_pd(z), _mm256_setr_pd(z[0], z[0], z[1], z[2]), 0, jump, r, j);
      k = 4;
    }
    if (k == 0 && base + 64 <= n) {  // a whole word: constant shifts
#pragma GCC unroll 16
      for (int q = 0; q < 64; q += 4)
        mask_quad(_mm256_loadu_pd(z + base + q), _mm256_loadu_pd(z + base + q - 1), q, jump, r, j);
    } else {
      const int len = std::min(n - base, 64);
      for (; k + 4 <= len; k += 4)
        mask_quad(_mm256_loadu_pd(z + base + k), _mm256_loadu_pd(z + base + k - 1), k, jump, r, j);
      for (; k < len; ++k) {  // the last n % 4 rays
        const int i = base + k;
        r |= static_cast<std::uint64_t>(is_return(z[i])) << k;
        j |= static_cast<std::uint64_t>(i > 0 && std::fabs(z[i] - z[i - 1]) <= max_jump) << k;
      }
    }
    ret[w] = r;
    near[w] = r & ((r << 1) | carry) & j;
    carry = r >> 63;
  }
}
#endif

inline int ctz64(std::uint64_t x) { return __builtin_ctzll(x); }  // x != 0
}  // namespace

ScanSegmenter::ScanSegmenter(const DetectorConfig& config, int n, bool full_circle)
    : cfg_(config), n_(std::max(n, 0)), full_(full_circle) {
  const size_t words = static_cast<size_t>((n_ + 63) / 64);
  ret_.assign(words, 0);
  near_.assign(words, 0);
}

bool ScanSegmenter::neighbours(double za, double zb) const {
  const double dz = std::fabs(za - zb);
  if (dz <= cfg_.max_jump) return true;  // fast path: no sigma evaluation
  const double sa = ray_sigma(cfg_, za), sb = ray_sigma(cfg_, zb);
  return dz <= cfg_.max_jump + cfg_.jump_sigmas * std::sqrt(sa * sa + sb * sb);
}

void ScanSegmenter::join_seam(const double* z, std::vector<ScanRun>& out) const {
  // The seam: a run ending at the last ray continues into the run starting at ray 0.
  if (!(full_ && out.size() >= 2)) return;
  ScanRun& head = out.front();
  ScanRun& tail = out.back();
  const int gap = (n_ - 1 - tail.last) + head.first;
  if (gap <= cfg_.max_gap && neighbours(z[tail.last], z[head.first])) {
    tail.last = head.last;
    tail.count += head.count;
    tail.zmin = std::min(tail.zmin, head.zmin);
    tail.wrapped = true;
    out.erase(out.begin());
  }
}

void ScanSegmenter::run(const double* z, std::vector<ScanRun>& out) {
  out.clear();
  if (n_ == 0) return;
  const int words = static_cast<int>(ret_.size());
  std::uint64_t* ret = ret_.data();
  std::uint64_t* near = near_.data();
#if BEACONLOC_AVX2_PATHS
  if (avx2_enabled())
    segment_masks_avx2(z, n_, cfg_.max_jump, ret, near);
  else
#endif
    segment_masks(z, n_, cfg_.max_jump, ret, near);
  // Walk the returns (the set bits of ret: no branch on each ray's return test): a return the near
  // mask leaves unlinked is tested against the previous return by the full rule (gap, sigma).
  const int max_gap = cfg_.max_gap;
  int first = -1, last = -1, count = 0;
  double zmin = kInf, zlast = 0.0;
  for (int w = 0; w < words; ++w) {
    const std::uint64_t nw = near[w];
    for (std::uint64_t b = ret[w]; b; b &= b - 1) {
      const int bit = ctz64(b), i = (w << 6) + bit;
      const double zi = z[i];
      if (!((nw >> bit) & 1) && !(last >= 0 && i - last - 1 <= max_gap && neighbours(zi, zlast))) {
        if (last >= 0) out.push_back(ScanRun{first, last, count, zmin, false});
        first = i;
        count = 0;
        zmin = zi;
      }
      ++count;
      zmin = std::min(zmin, zi);
      last = i;
      zlast = zi;
    }
  }
  if (last >= 0) out.push_back(ScanRun{first, last, count, zmin, false});
  join_seam(z, out);
}

void ScanSegmenter::reference(const double* z, std::vector<ScanRun>& out) const {
  out.clear();
  int first = 0, last = -1, count = 0;
  double zmin = kInf, zprev = 0.0;
  for (int i = 0; i < n_; ++i) {
    const double zi = z[i];
    if (!is_return(zi)) continue;
    if (last >= 0 && i - last - 1 <= cfg_.max_gap && neighbours(zi, zprev)) {
      ++count;
      zmin = std::min(zmin, zi);
    } else {
      if (last >= 0) out.push_back(ScanRun{first, last, count, zmin, false});
      first = i;
      count = 1;
      zmin = zi;
    }
    last = i;
    zprev = zi;
  }
  if (last >= 0) out.push_back(ScanRun{first, last, count, zmin, false});
  join_seam(z, out);
}

/// cos / sin of every ray angle, by the function the single-call path uses per point (so that batch,
/// engine and single calls agree bit for bit).
struct FanTable {
  std::vector<double> cosv, sinv;
  FanTable(const double* angles, int n) : cosv(static_cast<size_t>(std::max(n, 0))), sinv(cosv.size()) {
    for (int i = 0; i < n; ++i) fastmath::sincos_fast(angles[i], &sinv[i], &cosv[i]);
  }
};

struct DetectorEngine::Impl {
  FanTable fan;
  Detector det;
  Impl(const DetectorConfig& config, const double* angles, int n, bool full_circle)
      : fan(angles, n), det(config, angles, n, full_circle, fan.cosv.data(), fan.sinv.data()) {}
};

DetectorEngine::DetectorEngine(const DetectorConfig& config, const double* angles, int n, bool full_circle) {
  check_config(config);
  impl_ = std::make_unique<Impl>(config, angles, n, full_circle);
}

DetectorEngine::~DetectorEngine() = default;

void DetectorEngine::detect(const double* ranges, const double* intensities, const double* times,
                            std::vector<Detection>& out) {
  out.clear();
  if (impl_->fan.cosv.empty()) return;
  if (impl_->det.config().min_intensity > 0.0 && !intensities)
    throw std::invalid_argument("detect_beacons: min_intensity > 0 needs intensities");
  if (impl_->det.config().min_ray_intensity > 0.0 && !intensities)
    throw std::invalid_argument("detect_beacons: min_ray_intensity > 0 needs intensities");
  impl_->det.detect(ranges, intensities, times, 0, out, nullptr);
}

const double* DetectorEngine::cos_table() const { return impl_->fan.cosv.data(); }
const double* DetectorEngine::sin_table() const { return impl_->fan.sinv.data(); }

void DetectorEngine::detect_many(const double* ranges, int count, const double* intensities,
                                 std::vector<Detection>& out, std::vector<int>& scan_index) {
  out.clear();
  scan_index.clear();
  const int n = static_cast<int>(impl_->fan.cosv.size());
  if (n == 0 || count <= 0) return;
  if (impl_->det.config().min_intensity > 0.0 && !intensities)
    throw std::invalid_argument("detect_beacons: min_intensity > 0 needs intensities");
  if (impl_->det.config().min_ray_intensity > 0.0 && !intensities)
    throw std::invalid_argument("detect_beacons: min_ray_intensity > 0 needs intensities");
#if BEACONLOC_AVX2_PATHS
  if (impl_->det.use_lanes(count)) {
    impl_->det.detect_scans(ranges, count, intensities, nullptr, false, 0, out, &scan_index);
    return;
  }
#endif
  for (int g = 0; g < count; ++g) {
    const size_t off = static_cast<size_t>(g) * static_cast<size_t>(n);
    impl_->det.detect(ranges + off, intensities ? intensities + off : nullptr, nullptr, g, out, &scan_index);
  }
}

}  // namespace detail

std::vector<Detection> detect_beacons(const double* ranges, const double* angles,
                                      const double* intensities, const double* times, int n,
                                      bool full_circle, const DetectorConfig& config) {
  check_config(config);
  std::vector<Detection> out;
  if (n <= 0) return out;
  if (config.min_intensity > 0.0 && !intensities)
    throw std::invalid_argument("detect_beacons: min_intensity > 0 needs intensities");
  if (config.min_ray_intensity > 0.0 && !intensities)
    throw std::invalid_argument("detect_beacons: min_ray_intensity > 0 needs intensities");
  Detector det(config, angles, n, full_circle, nullptr, nullptr);
  det.detect(ranges, intensities, times, 0, out, nullptr);
  return out;
}

void detect_batch(const double* ranges, int n_scans, int n, const double* angles,
                  const double* intensities, const double* times, bool times_per_scan,
                  bool full_circle, double range_min, double range_max,
                  const DetectorConfig& config, std::vector<Detection>& out,
                  std::vector<int>& scan_index) {
  check_config(config);
  if (n <= 0 || n_scans <= 0) return;
  if (config.min_intensity > 0.0 && !intensities)
    throw std::invalid_argument("detect_batch: min_intensity > 0 needs intensities");
  if (config.min_ray_intensity > 0.0 && !intensities)
    throw std::invalid_argument("detect_batch: min_ray_intensity > 0 needs intensities");
  const detail::FanTable fan(angles, n);
  Detector det(config, angles, n, full_circle, fan.cosv.data(), fan.sinv.data());
#if BEACONLOC_AVX2_PATHS
  if (det.use_lanes(std::min(n_scans, kLaneScans))) {
    std::vector<double> z(static_cast<size_t>(kLaneScans) * n);
    for (int s0 = 0; s0 < n_scans; s0 += kLaneScans) {
      const int count = std::min(kLaneScans, n_scans - s0);
      const size_t off = static_cast<size_t>(s0) * static_cast<size_t>(n);
      for (int g = 0; g < count; ++g)
        normalize_ranges(ranges + off + static_cast<size_t>(g) * n, n, range_min, range_max, z.data() + static_cast<size_t>(g) * n);
      det.detect_scans(z.data(), count, intensities ? intensities + off : nullptr,
                       times ? (times_per_scan ? times + off : times) : nullptr, times_per_scan, s0, out, &scan_index);
    }
    return;
  }
#endif
  std::vector<double> z(n);
  for (int s = 0; s < n_scans; ++s) {
    const size_t off = static_cast<size_t>(s) * static_cast<size_t>(n);
    normalize_ranges(ranges + off, n, range_min, range_max, z.data());
    det.detect(z.data(), intensities ? intensities + off : nullptr,
               times ? (times_per_scan ? times + off : times) : nullptr, s, out, &scan_index);
  }
}

}  // namespace beaconloc
