// Global beacon identification; see identify.hpp for the algorithm and symbols.
#include "beaconloc/identify.hpp"

#include "exact_pose.hpp"
#include "fastmath.hpp"
#include "field_test.hpp"
#include "identify_engine.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>
#include <unordered_map>
#include <unordered_set>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace beaconloc {
namespace {

using fastmath::wrap_fast;

/// Maps with at most this many beacons are searched linearly (cheaper than the grid, build_grid()).
constexpr int kLinearSearchMax = 12;  // (even: the box test runs on pairs of beacons)
/// Maps with at most this many beacons keep the pair loop's "known" test as a bitmask per
/// observation pair (bit m n_b + n: a hypothesis found pairs d with m and e with n), for scans of at
/// most kKnownMaxObs observations; otherwise a loop over the hypotheses found.
constexpr int kKnownMaxBeacons = 8;
constexpr int kKnownMaxObs = 16;
/// Pair tables of at most this many map pairs find each window by a mask over the whole table (no
/// branch per pair) instead of lower_bound.
constexpr size_t kWindowMaskMax = 28;  // (even: two at a time)
/// Layouts with at most this many beacons are searched for symmetries (n^2 candidate motions, n^2
/// checks each, once per engine).
constexpr int kMaxSymmetryBeacons = 64;
/// Maps of more than this many beacons (with the index) search for three or more matches first and
/// take the observation pairs in the index's order (run_into); smaller ones keep the full search's
/// passes and order (few map pairs per window: little to gain, and its hypotheses bit for bit).
constexpr int kIndexOrderMinBeacons = 64;

bool finite(double v) { return std::isfinite(v); }


/// An observation prepared for identification.
struct ObsInfo {
  bool has_r = false, has_b = false, valid = false;  // valid: at least one usable component
  double qx = 0, qy = 0;                             // laser-frame centre (has_r && has_b)
  double sxx = 0, sxy = 0, syy = 0;                  // its 2x2 covariance
  double strict_R = 0;                               // strict_gate's search radius (pose independent)
};

struct MapPair {
  double dist;
  int m, n;
  double ux, uy;  // unit vector from beacon m to beacon n
  double mx, my;  // their midpoint 0.5 (b_m + b_n)
};

/// A large map's pair table entry (build_pair_table): |b_n - b_m| and the beacons (m < n); the rest of
/// its MapPair is computed when the pair is used (map_pair(): the same arithmetic, so the same bits).
struct PairRef {
  double dist;
  int m, n;
};

struct Candidate {
  double d2;
  int o, m;
};

/// Candidate order of the greedy assignment: distance, then observation, then beacon. A strict
/// total order (an (observation, beacon) pair occurs once and distances are never NaN), so every
/// correct sort gives the same sequence.
inline bool cand_less(const Candidate& a, const Candidate& b) {
  if (a.d2 != b.d2) return a.d2 < b.d2;
  if (a.o != b.o) return a.o < b.o;
  return a.m < b.m;
}

/// Greedy unique assignment from gated candidates (smallest distance first) into of_obs (n_obs);
/// used: scratch of n_b flags (maps of more than 64 beacons).
void assign(Candidate* a, size_t nc, int n_obs, int n_b, int* n_matched, std::vector<int>& of_obs,
            std::vector<char>& used) {
  if (nc <= 24) {  // a few (the usual case): insertion sort, no call
    for (size_t i = 1; i < nc; ++i) {
      const Candidate x = a[i];
      size_t j = i;
      for (; j > 0 && cand_less(x, a[j - 1]); --j) a[j] = a[j - 1];
      a[j] = x;
    }
  } else {
    std::sort(a, a + nc, cand_less);
  }
  of_obs.resize(static_cast<size_t>(n_obs));
  int* of = of_obs.data();
  for (int d = 0; d < n_obs; ++d) of[d] = -1;
  int k = 0;
  if (n_b <= 64) {
    unsigned long long used_mask = 0;
    for (size_t i = 0; i < nc; ++i) {
      const Candidate& c = a[i];
      const unsigned long long bit = 1ULL << c.m;
      if (of[c.o] >= 0 || (used_mask & bit)) continue;
      of[c.o] = c.m;
      used_mask |= bit;
      ++k;
    }
  } else {
    used.assign(static_cast<size_t>(n_b), 0);
    for (size_t i = 0; i < nc; ++i) {
      const Candidate& c = a[i];
      if (of[c.o] >= 0 || used[c.m]) continue;
      of[c.o] = c.m;
      used[c.m] = 1;
      ++k;
    }
  }
  *n_matched = k;
}

/// Scratch room for n elements of a trivial type: N inline (a small scan allocates nothing, also in
/// identify_global's one-shot Identifier), a vector beyond. get(n) returns uninitialised room; what
/// an earlier get() returned is not kept.
template <class T, size_t N>
class Scratch {
 public:
  T* get(size_t n) {
    if (n <= N) return inline_;
    if (heap_.size() < n) heap_.resize(n);
    return heap_.data();
  }

 private:
  T inline_[N];
  std::vector<T> heap_;
};

/// a == b for the assignments of one scan (equal sizes, few entries: no memcmp call).
inline bool same_assignment(const std::vector<int>& a, const std::vector<int>& b) {
  const size_t n = a.size();
  if (n != b.size()) return false;
  const int *x = a.data(), *y = b.data();
  for (size_t i = 0; i < n; ++i)
    if (x[i] != y[i]) return false;
  return true;
}

class Identifier {
 public:
  /// The map's part (validation, pair table, grid) once; run() then identifies many scans.
  Identifier(const Beacon* beacons, int n_b, const Pose2& T_base_laser, const IdentifyConfig& cfg)
      : b_(beacons), n_b_(n_b), T_bl_(T_base_laser), cfg_(cfg) {
    map_ok_ = b_ && n_b_ >= 2 && finite(T_bl_.x) && finite(T_bl_.y) && finite(T_bl_.theta);
    for (int m = 0; map_ok_ && m < n_b_; ++m)
      if (!finite(b_[m].x) || !finite(b_[m].y) || !finite(b_[m].radius) || b_[m].radius < 0) map_ok_ = false;
    if (!map_ok_) return;
    build_grid();
    build_pair_table();
    for (size_t k = 0; k < kWindowMaskMax; ++k)
      pair_dist_[k] = k < pairs_.size() ? pairs_[k].dist : std::numeric_limits<double>::quiet_NaN();
    if (n_b_ <= kLinearSearchMax)
      for (int m = 0; m < n_b_; ++m)
        for (int k = 0; k < n_b_; ++k) {
          const double dx = b_[m].x - b_[k].x, dy = b_[m].y - b_[k].y;
          map_dist_[m * kLinearSearchMax + k] = std::sqrt(dx * dx + dy * dy);
        }
    // beacon centres of a small map side by side (the box test of near() on two at a time); NaN
    // beyond n_b fails every comparison
    for (int m = 0; m < kLinearSearchMax; ++m) {
      sbx_[m] = m < n_b_ ? b_[m].x : std::numeric_limits<double>::quiet_NaN();
      sby_[m] = m < n_b_ ? b_[m].y : std::numeric_limits<double>::quiet_NaN();
    }
    T_lb_ = T_bl_.inverse();
    find_symmetries();
    field_ = detail::FieldTest(cfg_.field, cfg_.field_margin);
  }

  std::vector<Hypothesis> run(const Observation* obs, int n_obs) {
    std::vector<Hypothesis> out;
    const int k = run_into(obs, n_obs, out);
    out.resize(static_cast<size_t>(k));
    return out;
  }

  /// False only when no hypothesis run() can return matches `n` or more observations. Every match
  /// (d, m) of a hypothesis passed strict_gate at some pose, which only tries beacons in the box of
  /// half-width strict_R_d around the observed centre p_d (range+bearing observations); the pose is a
  /// rigid motion, so two matches (d, m), (e, k) of one hypothesis have
  ///   | |q_d - q_e| - |b_m - b_k| | <= sqrt(2) (strict_R_d + strict_R_e)   (+ 1 um for rounding).
  /// A hypothesis with n matches needs n observations and n distinct beacons pairwise consistent in
  /// this sense: a small search for such a set. true (the caller runs the identification) whenever the
  /// bound does not apply (an observation without range or bearing, a large map, a search too long).
  bool can_match(const Observation* obs, int n_obs, int n) {
    obs_ = obs;
    n_obs_ = n_obs;
    n_found_ = 0;
    if (!obs_ || n_obs_ < 2 || !map_ok_) return false;  // run() returns nothing
    if (!prepare_observations()) return false;          // run() returns nothing
    if (n <= cfg_.min_matched) return true;
    if (n_b_ > kLinearSearchMax || n_obs_ > 16) return true;
    rb_.clear();
    for (int d = 0; d < n_obs_; ++d) {
      const ObsInfo& I = info_[d];
      if (!I.valid) continue;
      if (!(I.has_r && I.has_b) || !(I.strict_R < 1e300)) return true;  // gated against every beacon
      rb_.push_back(d);
    }
    const int nr = static_cast<int>(rb_.size());
    if (nr < n || n_b_ < n) return false;  // fewer observations / beacons than matches
    // compat_[i][m][j]: the beacons k that observation j may take when observation i takes beacon m
    // (k != m and the pair distances agree within the tolerance; symmetric in (i, m) <-> (j, k))
    for (int i = 0; i < nr; ++i)
      for (int j = i + 1; j < nr; ++j) {
        const ObsInfo &A = info_[rb_[i]], &B = info_[rb_[j]];
        const double dx = A.qx - B.qx, dy = A.qy - B.qy, dq = std::sqrt(dx * dx + dy * dy);
        const double tol = std::sqrt(2.0) * (A.strict_R + B.strict_R) + 1e-6;
        for (int m = 0; m < n_b_; ++m) compat_[i][m][j] = 0;
        for (int m = 0; m < n_b_; ++m)
          for (int k = 0; k < n_b_; ++k) {
            const bool ok = k != m && std::fabs(dq - map_dist_[m * kLinearSearchMax + k]) <= tol;
            compat_[i][m][j] |= static_cast<std::uint16_t>(ok) << k;
          }
      }
    std::uint16_t allowed[16];
    const std::uint16_t all = static_cast<std::uint16_t>((1u << n_b_) - 1);
    for (int i = 0; i < nr; ++i) allowed[i] = all;
    clique_nodes_ = 0;
    clique_give_up_ = false;
    const bool found = clique(0, 0, n, nr, allowed);
    return found || clique_give_up_;
  }

  /// Depth-first search for n consistent (observation, beacon) pairs: observation i takes one of the
  /// beacons allowed[i] (consistent with every pair chosen so far, depth of them) or none.
  bool clique(int i, int depth, int n, int nr, const std::uint16_t* allowed) {
    if (depth == n) return true;
    if (depth + (nr - i) < n) return false;
    if (++clique_nodes_ > 4000) {
      clique_give_up_ = true;
      return true;
    }
    for (unsigned a = allowed[i]; a; a &= a - 1) {
      const int m = __builtin_ctz(a);
      std::uint16_t next[16];
      int open = 0;  // later observations that can still take a beacon
      for (int j = i + 1; j < nr; ++j) {
        next[j] = allowed[j] & compat_[i][m][j];
        open += next[j] != 0;
      }
      if (depth + 1 + open < n) continue;
      if (clique(i + 1, depth + 1, n, nr, next)) return true;
    }
    return clique(i + 1, depth, n, nr, allowed);  // observation i unmatched
  }

  /// The hypotheses run() returns, swapped into out[0 .. return value) (out grows when needed and
  /// never shrinks: its elements' buffers are reused by the next call).
  /// min_matched > config's: only hypotheses matching at least that many observations are searched for
  /// (the pipeline's stale-prior check, which wants more than the prior's fix explains).
  int run_into(const Observation* obs, int n_obs, std::vector<Hypothesis>& out, int min_matched = 0) {
    min_matched_ = std::max(cfg_.min_matched, min_matched);
    // A large map's index (constellation_index): first the search for hypotheses of three or more
    // matched observations (the third-point rule: a two-point fix whose loose gate matches no third
    // observation is not refined; the full search refines every one of them while nothing better is
    // known, tens of thousands of chance fits per window in a hall of 10,000 reflectors). Only when
    // its result leaves room for a two-match hypothesis to be returned (none found, or the best
    // matching at most 3 in report_all, scoring at most 2 otherwise) is the search run again without
    // the rule, so what is returned is the full search's.
    const bool third_point = n_b_ > kIndexOrderMinBeacons && cfg_.constellation_index && min_matched_ < 3;
    if (!third_point) return search_into(obs, n_obs, out, 0);
    // the floors tried in turn: half the detections (most scans of a large map match far more), 3, none
    int n_pos = 0;  // observations with range and bearing (the ones a loose gate can match)
    for (int d = 0; obs && d < n_obs; ++d) n_pos += !std::isnan(obs[d].range) && !std::isnan(obs[d].bearing);
    const int floors[3] = {n_pos / 2, 3, 0};
    int k = 0;
    for (int i = 0; i < 3; ++i) {
      if (i == 0 && floors[0] <= 3) continue;  // (no floor above the next one's)
      k = search_into(obs, n_obs, out, floors[i]);
      if (floors[i] == 0 || settled(out, k, floors[i])) break;
    }
    return k;
  }

  /// True when the hypotheses out[0 .. k) of a search with need_floor `floor` are those of the full
  /// search. That search refines only fixes whose loose gate matches `floor` or more, so it can miss
  /// a hypothesis matching `floor` or fewer (one whose refinement added an inlier), never one of more
  /// (that would take two added inliers: the pruning's own limit, header); the result stands when no
  /// such hypothesis could be returned (select(): report_all keeps n_matched >= most - 1; otherwise
  /// the best score, and a hypothesis of n matches scores at most n).
  bool settled(const std::vector<Hypothesis>& out, int k, int floor) const {
    if (k <= 0) return false;
    if (cfg_.report_all) {
      int most = 0;
      for (int i = 0; i < k; ++i) most = std::max(most, out[static_cast<size_t>(i)].n_matched);
      return most - 1 > floor;
    }
    return out[0].score > floor + 1e-9;
  }

  /// run_into's search: need_floor > 0 refines only fixes whose loose gate matches that many.
  int search_into(const Observation* obs, int n_obs, std::vector<Hypothesis>& out, int need_floor) {
    const int floor_need = std::max(min_matched_, need_floor);
    gate_A_ = gate_B_ = nullptr;
    obs_ = obs;
    n_obs_ = n_obs;
    n_found_ = 0;
    if (!obs_ || n_obs_ < 2 || !map_ok_) return 0;
    if (!prepare_observations()) return 0;
    std::vector<int>& rb = rb_;  // observations with range and bearing
    rb.clear();
    for (int d = 0; d < n_obs_; ++d)
      if (info_[d].has_r && info_[d].has_b) rb.push_back(d);
    if (rb.size() < 2) return 0;
    n_rb_ = static_cast<int>(rb.size());
    {  // the loose gate's per-observation terms, packed in the order of rb
      const double fl2 = cfg_.sigma_floor * cfg_.sigma_floor;
      RbObs* Q = rbq_.get(rb.size());
      rbq_ptr_ = Q;
      for (size_t i = 0; i < rb.size(); ++i) {
        const ObsInfo& I = info_[rb[i]];
        Q[i] = {I.qx, I.qy, (I.sxx + I.syy) + fl2, rb[i]};
      }
    }

    // loose assignments already refined (add_tried)
    std::vector<int>& tried = tried_;
    tried.clear();
    hashed_ = n_b_ > kLinearSearchMax;
    if (hashed_) {
      tried_index_.clear();
      known_set_.clear();
    }
    int best_matched = 0;
    // Pass 1 (no state): every two-point fix of a consistent pair of pairs, in the order of the
    // search (observation pairs, map pairs by distance, flip), with its position and whether the base
    // lies in the field's box. Without branches on the fixes' values, the square roots and divisions
    // of successive observation pairs overlap.
    const bool use_field = field_.active();
    // Room for the fixes: every map pair in every observation pair's window (both flips) when that
    // worst case fits the inline buffer; else grown as the windows fill (room), since the worst case of
    // a large map and many detections is gigabytes (200 beacons, 35 detections: 24 million fixes)
    // where the windows hold a few thousand.
    const size_t worst = rb.size() * (rb.size() - 1) / 2 * (pairs_.size() + cpairs_.size()) * 2;
    const bool inline_fixes = worst <= kFixInline;
    Fix* fixes = inline_fixes ? fixes_.get(worst) : fix_heap_.data();
    size_t fix_cap = inline_fixes ? worst : fix_heap_.size();
    auto room = [&](size_t need) {  // (the inline case never needs more than `worst`)
      if (need <= fix_cap) return;
      fix_heap_.resize(std::max(need, 2 * fix_cap));
      fixes = fix_heap_.data();
      fix_cap = fix_heap_.size();
    };
    size_t nf = 0;
    // 1a: the observation pairs' unit vectors and distance windows, without a branch on their values
    // (a pair closer than 1 nm is dropped by not advancing np)
    ObsPair* P = opairs_.get(rb.size() * (rb.size() - 1) / 2);
    size_t np = 0;
    for (size_t i = 0; i < rb.size(); ++i)
      for (size_t j = i + 1; j < rb.size(); ++j) {
        const int d = rb[i], e = rb[j];
        const ObsInfo &A = info_[d], &B = info_[e];
        const double ux0 = B.qx - A.qx, uy0 = B.qy - A.qy, delta = std::sqrt(ux0 * ux0 + uy0 * uy0);
        const double ux = ux0 / delta, uy = uy0 / delta;
        const double var = ux * ux * (A.sxx + B.sxx) + 2 * ux * uy * (A.sxy + B.sxy) + uy * uy * (A.syy + B.syy);
        const double sigma = std::sqrt(var + cfg_.sigma_floor * cfg_.sigma_floor);
        const double lo = delta - cfg_.k_sigma * sigma, hi = delta + cfg_.k_sigma * sigma;
        P[np] = {ux, uy, lo, hi, 0.5 * (A.qx + B.qx), 0.5 * (A.qy + B.qy), delta, d, e};
        np += delta > 1e-9;
      }
    // A large map: the observation pairs with the longest baselines first. Their two-point fixes are the
    // most precise (tight loose gates, few chance matches), so the right hypothesis tends to come first,
    // and pass 2 can end early (early_end below): 200 beacons and 24 detections took 10,000 refinements
    // of chance matches before, 0.6 s, for the same hypotheses.
    if (n_b_ > kLinearSearchMax && np > 1)
      std::stable_sort(P, P + np, [](const ObsPair& a, const ObsPair& b) { return a.len > b.len; });
    // With the index (constellation_index), two changes of that order, neither of which changes the
    // set of hypotheses found (the early end's bounds hold for any order; see ends_before):
    //  - by the window's relative width (hi - lo) / len, the rotation's precision, then by length: a
    //    detection with a poor range (a window of metres: 20,000 map pairs and thousands of chance
    //    three-point fits at 1,000 reflectors) no longer leads the search because it is far;
    //  - greedily, every pair that extends the matching of the pairs taken so far (both observations
    //    not in it) first, in that order, then the rest in that order: the constellation bound counts
    //    that matching, so the search ends after (unmatched + 2) pairs instead of after every long pair
    //    through the same far observation.
    if (n_b_ > kIndexOrderMinBeacons && cfg_.constellation_index && np > 1) {
      auto rel = [](const ObsPair& a) {
        const double w = (a.hi - a.lo) / a.len;
        return w == w ? w : std::numeric_limits<double>::infinity();
      };
      std::stable_sort(P, P + np, [&](const ObsPair& a, const ObsPair& b) { return rel(a) < rel(b); });
      ObsPair* Q = opairs2_.get(np);
      char* in = cover_.get(static_cast<size_t>(n_obs_));
      std::fill(in, in + n_obs_, 0);
      size_t nq = 0;
      for (size_t q = 0; q < np; ++q)
        if (!in[P[q].d] && !in[P[q].e]) {
          in[P[q].d] = in[P[q].e] = 1;
          Q[nq++] = P[q];
          P[q].len = -1.0;  // taken (len > 1e-9 otherwise)
        }
      for (size_t q = 0; q < np; ++q)
        if (P[q].len > 0) Q[nq++] = P[q];
      std::copy(Q, Q + np, P);
    }
    // 1b: the map pairs in each window (distance in [lo, hi], in the table's order: lower_bound's
    // scan; a NaN lo, for which lower_bound stops at the first pair, is no bound), both flips
    const bool mask_windows = n_b_ <= kLinearSearchMax && pairs_.size() <= kWindowMaskMax;
    const double lbx = T_lb_.x, lby = T_lb_.y;
    const bool offset = !(lbx == 0.0 && lby == 0.0);
    const double* dist = pair_dist_;
    auto gen_pair = [&](size_t q) {
      const ObsPair& op = P[q];
      // The two-point fixes T_map_laser of map pair (m, n) mapping q_d -> b_m, q_e -> b_n and
      // (flipped) q_d -> b_n, q_e -> b_m: the rotation turns the unit vector u_q from q_d to q_e into
      // u_b from b_m to b_n (c = u_q . u_b, s = u_q x u_b: no trigonometry), the translation maps the
      // midpoints, t = mb - R mq (heading atan2(s, c), left for pass 2). The flip negates u_b, so c, s
      // and K = R mq change sign exactly, and t = mb + K.
      auto add = [&](const MapPair& mp) {
        const double c = op.ux * mp.ux + op.uy * mp.uy, s = op.ux * mp.uy - op.uy * mp.ux;
        const double kx = c * op.mqx - s * op.mqy, ky = s * op.mqx + c * op.mqy;
        for (int flip = 0; flip < 2; ++flip) {
          Fix& f = fixes[nf];
          f.d = op.d;
          f.e = op.e;
          f.m = flip ? mp.n : mp.m;
          f.n = flip ? mp.m : mp.n;
          f.c = flip ? -c : c;
          f.s = flip ? -s : s;
          f.tx = flip ? mp.mx + kx : mp.mx - kx;
          f.ty = flip ? mp.my + ky : mp.my - ky;
          // the base's position T_map_laser * T_laser_base, with the fix's own cos / sin (a mounting
          // without offset: the sensor's position, equal up to the sign of a zero, which no field
          // test sees)
          if (offset) {
            f.bx = f.tx + f.c * lbx - f.s * lby;
            f.by = f.ty + f.s * lbx + f.c * lby;
          } else {
            f.bx = f.tx;
            f.by = f.ty;
          }
          // kept only when the base is in the field's box (no branch on it: overwritten otherwise)
          nf += !use_field || field_.in_box(f.bx, f.by);
        }
      };
      if (mask_windows) {
        const double lo = std::isnan(op.lo) ? -std::numeric_limits<double>::infinity() : op.lo, hi = op.hi;
        unsigned mask = 0;
#if defined(__SSE2__)
        const __m128d vlo = _mm_set1_pd(lo), vhi = _mm_set1_pd(hi);
        for (size_t k = 0; k < pairs_.size(); k += 2) {  // (NaN padded: never in a window)
          const __m128d dk = _mm_load_pd(dist + k);
          mask |= static_cast<unsigned>(_mm_movemask_pd(_mm_and_pd(_mm_cmpge_pd(dk, vlo), _mm_cmple_pd(dk, vhi)))) << k;
        }
#else
        for (size_t k = 0; k < pairs_.size(); ++k)
          mask |= static_cast<unsigned>((dist[k] >= lo) & (dist[k] <= hi)) << k;
#endif
        room(nf + 2 * static_cast<size_t>(__builtin_popcount(mask)));
        for (; mask; mask &= mask - 1) add(pairs_[static_cast<size_t>(__builtin_ctz(mask))]);
      } else if (n_b_ > kLinearSearchMax) {
        // a large map's table (pairs up to pair_limit_ apart, by distance, then beacons): the window's
        // pairs; a window beyond the limit (an observation pair farther apart than 2 (range_max + 1 m))
        // gets the pairs beyond it from every beacon pair, in the table's order
        auto it = std::lower_bound(cpairs_.begin(), cpairs_.end(), op.lo,
                                   [](const PairRef& p, double v) { return p.dist < v; });
        auto end = it;
        while (end != cpairs_.end() && end->dist <= op.hi) ++end;
        room(nf + 2 * static_cast<size_t>(end - it));
        for (; it != end; ++it) add(map_pair(it->dist, it->m, it->n));
        if (op.hi > pair_limit_) {
          std::vector<PairRef>& extra = extra_pairs_;
          extra.clear();
          for (int m = 0; m < n_b_; ++m)
            for (int n = m + 1; n < n_b_; ++n) {
              const double d = std::hypot(b_[n].x - b_[m].x, b_[n].y - b_[m].y);
              if (d > pair_limit_ && d >= op.lo && d <= op.hi) extra.push_back({d, m, n});
            }
          std::sort(extra.begin(), extra.end(), pair_ref_less);
          room(nf + 2 * extra.size());
          for (const PairRef& r : extra) add(map_pair(r.dist, r.m, r.n));
        }
      } else {
        auto it = std::lower_bound(pairs_.begin(), pairs_.end(), op.lo,
                                   [](const MapPair& p, double v) { return p.dist < v; });
        auto end = it;
        while (end != pairs_.end() && end->dist <= op.hi) ++end;
        room(nf + 2 * static_cast<size_t>(end - it));
        for (; it != end; ++it) add(*it);
      }
    };
    // A large map (interleave): each observation pair's fixes are made and tried before the next
    // pair's, so that the early end below also saves their making (and the buffer holds one window)
    const bool interleave = n_b_ > kLinearSearchMax && cfg_.constellation_index;
    if (interleave) {
      fixes = fix_heap_.data();
      fix_cap = fix_heap_.size();
    } else {
      for (size_t q = 0; q < np; ++q) gen_pair(q);
    }
    // known_[d n_obs + e] bit (m n_b + n): a hypothesis found already pairs d with m and e with n
    known_mask_ = n_b_ <= kKnownMaxBeacons && n_obs_ <= kKnownMaxObs;
    if (known_mask_) std::fill(known_, known_ + n_obs_ * n_obs_, 0ULL);
    // A large map's early end (its pairs in the order of their baselines, longest first): a hypothesis
    // is found from the seed of its longest baseline. So once the search reaches observation pair P[qp],
    // a hypothesis still to come matches a set of observations all within len(P[qp]) of each other: at
    // most 1 + max_d left[d] of them (left[d]: the pairs of observation d not passed yet), plus the
    // observations without a position. Below `need` nothing still to come could be kept.
    const bool early_end = n_b_ > kLinearSearchMax;
    size_t qp = 0;
    int* left = left_.get(static_cast<size_t>(n_obs_));
    if (early_end)
      for (int d = 0; d < n_obs_; ++d) left[d] = n_rb_ - 1;
    // Pass 2, in the search's order: the fixes in the field, not known, refined.
    // The constellation bound (interleave): a hypothesis still to come has no passed observation pair
    // inside its matched set, so the observations it leaves out cover every passed pair: at least as
    // many as a matching of the passed pairs has pairs (cover[d]: d is in the greedy matching). More
    // than n_rb - (need - positionless) of them: nothing still to come reaches `need`.
    char* cover = cover_.get(static_cast<size_t>(n_obs_));
    std::fill(cover, cover + n_obs_, 0);
    int n_matching = 0;
    // passes P[qp .. q) and tells whether the search can end before P[q]
    auto ends_before = [&](size_t q) {
      while (qp < q) {
        const int a = P[qp].d, b = P[qp].e;
        --left[a];
        --left[b];
        if (interleave && !cover[a] && !cover[b]) {
          cover[a] = cover[b] = 1;
          ++n_matching;
        }
        ++qp;
      }
      const int need = std::max(floor_need, best_matched - 1);
      int most = 0;
      for (int i = 0; i < n_rb_; ++i) most = std::max(most, left[rb[static_cast<size_t>(i)]]);
      if (1 + most + (n_obs_ - n_rb_) < need) return true;
      return interleave && n_matching > n_rb_ - (need - (n_obs_ - n_rb_));
    };
    auto process = [&](const Fix& f) {
      const int d = f.d, e = f.e, m = f.m, n = f.n;
      const ObsInfo &A = info_[d], &B = info_[e];
      // a hypothesis found already pairs d with m and e with n: two correspondences fix the pose,
      // so this fix would only find that hypothesis again
      auto known = [&]() {
        if (known_mask_) return ((known_[d * n_obs_ + e] >> (m * n_b_ + n)) & 1ULL) != 0;
        if (hashed_) return known_set_.count(known_key(d, e, m, n)) != 0;
        for (int g = 0; g < n_found_; ++g) {
          const std::vector<int>& bo = found_[g].beacon_of_obs;
          if (bo[d] == m && bo[e] == n) return true;
        }
        return false;
      };
      // Each test below is a final rejection, so their order changes nothing found. Up to
      // kIndexOrderMinBeacons beacons: "known" first (most fixes of a map in full view are). Beyond
      // (gate_first): the fix's position, the field and the loose gate before the hash lookup and the
      // heading; the loose gate is the third-point test, where a chance fix dies after
      // (n_rb - need + 1) lookups that find no beacon.
      const bool gate_first = n_b_ > kIndexOrderMinBeacons;
      if (!gate_first && known()) return;
      Pose2 T_map_laser{f.tx, f.ty, 0.0};
      const double c = f.c, s = f.s;
      if (!(finite(T_map_laser.x) && finite(T_map_laser.y))) return;
      if (use_field && !field_.inside(f.bx, f.by)) return;
      if (!gate_first) {
        T_map_laser.theta = fastmath::atan2_fast(s, c);
        if (!finite(T_map_laser.theta)) return;
      }
      int k = 0;
      const int need = std::max(floor_need, best_matched - 1);
      std::vector<int>& a0 = a0_;
      loose_gate(T_map_laser, c, s, A, B, need, &k, a0);
      if (k < need) return;
      if (gate_first) {
        if (known()) return;
        T_map_laser.theta = fastmath::atan2_fast(s, c);
        if (!finite(T_map_laser.theta)) return;
      }
      if (!add_tried(a0, tried)) return;
      if (static_cast<int>(found_.size()) <= n_found_) found_.resize(static_cast<size_t>(n_found_) + 1);
      Hypothesis& h = found_[n_found_];
      bool field_failed = false;
      if (!refine(exact::compose_exact(T_map_laser, T_lb_), a0, h, &field_failed)) {
        // The layout's symmetric images of this loose assignment (S * the fix, beacons permuted) pose
        // the same problem turned by S: their refinement fails the same way (the solve, the strict
        // gate), except at the field, which need not be symmetric. They count as tried.
        if (!field_failed) mark_images_tried(a0, tried);
        return;
      }
      best_matched = std::max(best_matched, h.n_matched);
      mark_known(n_found_);
      ++n_found_;
      add_symmetric_images(n_found_ - 1);
    };
    if (interleave) {
      for (size_t q = 0; q < np; ++q) {
        if (ends_before(q)) break;
        nf = 0;
        gen_pair(q);
        for (size_t i = 0; i < nf; ++i) process(fixes[i]);
      }
    } else {
      for (size_t q = 0; q < nf; ++q) {
        const Fix& f = fixes[q];
        if (early_end && qp < np && !(P[qp].d == f.d && P[qp].e == f.e)) {
          size_t to = qp;
          while (to < np && !(P[to].d == f.d && P[to].e == f.e)) ++to;
          if (ends_before(to)) break;
        }
        process(f);
      }
    }
    return select(out);
  }

 private:
  /// The images of loose assignment a0 under the layout's symmetries (beacons permuted), appended to
  /// tried (n_obs_ entries each) unless there already.
  void mark_images_tried(const std::vector<int>& a0, std::vector<int>& tried) {
    std::vector<int>& img = img_;
    for (const Symmetry& S : sym_) {
      img.resize(a0.size());
      for (size_t d = 0; d < a0.size(); ++d) img[d] = a0[d] >= 0 ? S.perm[static_cast<size_t>(a0[d])] : -1;
      add_tried(img, tried);
    }
  }

  /// Appends loose assignment a (n_obs_ entries) to tried (the assignments refined so far, n_obs_
  /// entries each; few: a linear search) unless it is there already; false when it was.
  bool add_tried(const std::vector<int>& a, std::vector<int>& tried) const {
    const size_t stride = static_cast<size_t>(n_obs_);
    if (hashed_) {  // a large map: many assignments, looked up by a hash of their entries
      std::uint64_t h = 1469598103934665603ULL;
      for (int v : a) h = (h ^ static_cast<std::uint64_t>(static_cast<std::uint32_t>(v))) * 1099511628211ULL;
      auto range = tried_index_.equal_range(h);
      for (auto it = range.first; it != range.second; ++it)
        if (std::equal(a.begin(), a.end(), tried.begin() + static_cast<std::ptrdiff_t>(it->second))) return false;
      tried_index_.emplace(h, tried.size());
      tried.insert(tried.end(), a.begin(), a.end());
      return true;
    }
    for (size_t t = 0; t < tried.size(); t += stride)
      if (std::equal(a.begin(), a.end(), tried.begin() + static_cast<std::ptrdiff_t>(t))) return false;
    tried.insert(tried.end(), a.begin(), a.end());
    return true;
  }

  /// known_set_'s key of "a hypothesis found pairs observation d with beacon m and e with n" (d < e).
  std::uint64_t known_key(int d, int e, int m, int n) const {
    const std::uint64_t nb = static_cast<std::uint64_t>(n_b_);
    return ((static_cast<std::uint64_t>(d) * static_cast<std::uint64_t>(n_obs_) + static_cast<std::uint64_t>(e)) * nb +
            static_cast<std::uint64_t>(m)) * nb + static_cast<std::uint64_t>(n);
  }

  /// The pair loop's "known" bits of hypothesis found_[i] (its matched observation pairs).
  void mark_known(int i) {
    if (!known_mask_ && !hashed_) return;
    const int* bo = found_[static_cast<size_t>(i)].beacon_of_obs.data();
    if (!known_mask_) {  // a large map: every matched observation pair (d < e) with its beacons
      for (int a = 0; a < n_obs_; ++a)
        if (bo[a] >= 0)
          for (int b = a + 1; b < n_obs_; ++b)
            if (bo[b] >= 0) known_set_.insert(known_key(a, b, bo[a], bo[b]));
      return;
    }
    int ds[kKnownMaxObs], k = 0;  // the matched observations, in order (appended without a branch)
    for (int d = 0; d < n_obs_; ++d) {
      ds[k] = d;
      k += bo[d] >= 0;
    }
    for (int a = 0; a < k; ++a)
      for (int b = a + 1; b < k; ++b) known_[ds[a] * n_obs_ + ds[b]] |= 1ULL << (bo[ds[a]] * n_b_ + bo[ds[b]]);
  }

  bool prepare_observations() {
    if (info_.size() < static_cast<size_t>(n_obs_)) info_.resize(static_cast<size_t>(n_obs_));
    const double fl2 = cfg_.sigma_floor * cfg_.sigma_floor;
    for (int d = 0; d < n_obs_; ++d) {
      const Observation& o = obs_[d];
      ObsInfo& I = info_[d];
      const bool rn = std::isnan(o.range), bn = std::isnan(o.bearing);
      // (every test evaluated: no branch per condition)
      const bool range_ok = finite(o.range) & (o.range >= 0) & finite(o.var_range) & (o.var_range > 0);
      const bool bearing_ok = finite(o.bearing) & finite(o.var_bearing) & (o.var_bearing > 0);
      if ((!rn && !range_ok) || (!bn && !bearing_ok)) return false;
      I.has_r = !rn;
      I.has_b = !bn;
      I.valid = I.has_r || I.has_b;
      if (I.has_r && I.has_b) {
        if (!finite(o.cov_range_bearing) ||
            !(o.var_range * o.var_bearing - o.cov_range_bearing * o.cov_range_bearing > 0))
          return false;
        double c, s;
        fastmath::sincos_fast(o.bearing, &s, &c);
        const double r = o.range;
        I.qx = r * c;
        I.qy = r * s;
        // G Sigma G^T, G = [[c, -r s], [s, r c]]
        const double g00 = c, g01 = -r * s, g10 = s, g11 = r * c;
        const double vr = o.var_range, vb = o.var_bearing, crb = o.cov_range_bearing;
        const double t00 = g00 * vr + g01 * crb, t01 = g00 * crb + g01 * vb;
        const double t10 = g10 * vr + g11 * crb, t11 = g10 * crb + g11 * vb;
        I.sxx = t00 * g00 + t01 * g01;
        I.sxy = t00 * g10 + t01 * g11;
        I.syy = t10 * g10 + t11 * g11;
        const double tr = o.var_range + 2 * fl2 + o.range * o.range * o.var_bearing;
        I.strict_R = 2.0 * std::sqrt(cfg_.gate_chi2_2dof * tr) + 1e-9;
      } else {
        I.qx = I.qy = I.sxx = I.sxy = I.syy = I.strict_R = 0.0;
      }
    }
    return true;
  }


  /// Pair table order of a large map: distance, then beacons (a strict total order: the table's
  /// order does not depend on which pairs it holds).
  static bool pair_ref_less(const PairRef& a, const PairRef& b) {
    if (a.dist != b.dist) return a.dist < b.dist;
    if (a.m != b.m) return a.m < b.m;
    return a.n < b.n;
  }

  /// The MapPair of beacons m < n at distance d = |b_n - b_m| (as build_pair_table computes it).
  MapPair map_pair(double d, int m, int n) const {
    const double dx = b_[n].x - b_[m].x, dy = b_[n].y - b_[m].y;
    return {d, m, n, d > 0 ? dx / d : 0.0, d > 0 ? dy / d : 0.0, 0.5 * (b_[m].x + b_[n].x), 0.5 * (b_[m].y + b_[n].y)};
  }

  /// Small maps: every pair, by distance (pairs_). Large maps (more than kLinearSearchMax beacons):
  /// only the pairs at most pair_limit_ = 2 (range_max + 1 m) apart (two observations farther apart
  /// are out of range; see gen_pair for those), 16 bytes each (cpairs_): 10,000 reflectors would take
  /// 2.8 GB for the full table. The pairs within the limit come from the grid's cells.
  void build_pair_table() {
    pairs_.clear();
    cpairs_.clear();
    if (n_b_ > kLinearSearchMax) {
      const double lim = 2.0 * (cfg_.range_max + 1.0);
      pair_limit_ = lim < 1e7 ? lim : std::numeric_limits<double>::infinity();
      const double reach = pair_limit_ < 1e7 ? pair_limit_ : std::numeric_limits<double>::infinity();
      for (int m = 0; m < n_b_; ++m) {
        auto take = [&](int n) {
          if (n <= m) return;
          const double d = std::hypot(b_[n].x - b_[m].x, b_[n].y - b_[m].y);
          if (d <= pair_limit_) cpairs_.push_back({d, m, n});
        };
        if (reach < 1e7) near(b_[m].x, b_[m].y, reach, take);
        else for (int n = m + 1; n < n_b_; ++n) take(n);
      }
      std::sort(cpairs_.begin(), cpairs_.end(), pair_ref_less);
      cpairs_.shrink_to_fit();
      return;
    }
    pairs_.reserve(static_cast<size_t>(n_b_) * (n_b_ - 1) / 2);
    for (int m = 0; m < n_b_; ++m)
      for (int n = m + 1; n < n_b_; ++n)
      {
        const double dx = b_[n].x - b_[m].x, dy = b_[n].y - b_[m].y, d = std::hypot(dx, dy);
        pairs_.push_back({d, m, n, d > 0 ? dx / d : 0.0, d > 0 ? dy / d : 0.0, 0.5 * (b_[m].x + b_[n].x),
                          0.5 * (b_[m].y + b_[n].y)});
      }
    std::sort(pairs_.begin(), pairs_.end(), [](const MapPair& a, const MapPair& b) { return a.dist < b.dist; });
  }

  /// Beacons in a uniform grid of square cells (about one beacon per cell; at most about 3 n_b
  /// cells, also for beacons along a line), for the lookups "every beacon within R of p". Each cell's
  /// beacons are stored with their centres, side by side (cell_start_: offsets into cell_b_).
  void build_grid() {
    if (n_b_ <= kLinearSearchMax) return;  // small maps: a linear scan (near())
    double x0 = b_[0].x, x1 = x0, y0 = b_[0].y, y1 = y0;
    for (int m = 1; m < n_b_; ++m) {
      x0 = std::min(x0, b_[m].x); x1 = std::max(x1, b_[m].x);
      y0 = std::min(y0, b_[m].y); y1 = std::max(y1, b_[m].y);
    }
    const double w = x1 - x0, h = y1 - y0;
    double cell = std::max(std::sqrt(w * h / n_b_), std::max(w, h) / n_b_);
    if (!(cell > 0)) cell = 1.0;  // every beacon at one point
    gx0_ = x0;
    gy0_ = y0;
    ginv_ = 1.0 / cell;
    gnx_ = static_cast<int>(w * ginv_) + 1;
    gny_ = static_cast<int>(h * ginv_) + 1;
    const size_t n_cells = static_cast<size_t>(gnx_) * static_cast<size_t>(gny_);
    cell_start_.assign(n_cells + 1, 0);
    std::vector<int> cell_of(static_cast<size_t>(n_b_));
    for (int m = 0; m < n_b_; ++m) {
      const int cx = std::min(gnx_ - 1, static_cast<int>((b_[m].x - x0) * ginv_));
      const int cy = std::min(gny_ - 1, static_cast<int>((b_[m].y - y0) * ginv_));
      cell_of[m] = cx * gny_ + cy;
      ++cell_start_[static_cast<size_t>(cell_of[m]) + 1];
    }
    for (size_t c = 0; c < n_cells; ++c) cell_start_[c + 1] += cell_start_[c];
    cell_b_.resize(static_cast<size_t>(n_b_));
    std::vector<int> fill(cell_start_.begin(), cell_start_.end() - 1);
    for (int m = 0; m < n_b_; ++m) cell_b_[static_cast<size_t>(fill[cell_of[m]]++)] = {b_[m].x, b_[m].y, m};
  }

  /// Calls f(m) for every beacon m with |b_m - p| <= R (and some just outside: the caller gates).
  template <class F>
  void near(double px, double py, double R, F&& f) const {
    if (!(R < 1e300) || !finite(px) || !finite(py)) {
      for (int m = 0; m < n_b_; ++m) f(m);
      return;
    }
    if (n_b_ <= kLinearSearchMax) {  // few: a linear scan of the box around p (a mask: no branch per beacon)
      unsigned mask = 0;
#if defined(__SSE2__)
      const __m128d vx = _mm_set1_pd(px), vy = _mm_set1_pd(py), vR = _mm_set1_pd(R);
      const __m128d abs_mask = _mm_castsi128_pd(_mm_set1_epi64x(0x7fffffffffffffffLL));
      for (int m = 0; m < n_b_; m += 2) {
        const __m128d ax = _mm_and_pd(_mm_sub_pd(_mm_load_pd(sbx_ + m), vx), abs_mask);
        const __m128d ay = _mm_and_pd(_mm_sub_pd(_mm_load_pd(sby_ + m), vy), abs_mask);
        const __m128d in = _mm_and_pd(_mm_cmple_pd(ax, vR), _mm_cmple_pd(ay, vR));
        mask |= static_cast<unsigned>(_mm_movemask_pd(in)) << m;
      }
#else
      for (int m = 0; m < n_b_; ++m)
        mask |= static_cast<unsigned>((std::fabs(sbx_[m] - px) <= R) & (std::fabs(sby_[m] - py) <= R)) << m;
#endif
      while (mask) {
        f(__builtin_ctz(mask));
        mask &= mask - 1;
      }
      return;
    }
    // the grid's cells that meet the box [px - R, px + R] x [py - R, py + R] (clamped in double
    // before the conversion: a box beyond the grid is no cell), the box tested per beacon
    const double ax = (px - R - gx0_) * ginv_, bx = (px + R - gx0_) * ginv_;
    const double ay = (py - R - gy0_) * ginv_, by = (py + R - gy0_) * ginv_;
    if (bx < 0 || by < 0 || ax >= gnx_ || ay >= gny_) return;
    const int cx0 = ax > 0 ? static_cast<int>(ax) : 0, cx1 = bx < gnx_ - 1 ? static_cast<int>(bx) : gnx_ - 1;
    const int cy0 = ay > 0 ? static_cast<int>(ay) : 0, cy1 = by < gny_ - 1 ? static_cast<int>(by) : gny_ - 1;
    const double lo = px - R, hi = px + R;
    for (int cx = cx0; cx <= cx1; ++cx) {
      const int* start = cell_start_.data() + static_cast<size_t>(cx) * static_cast<size_t>(gny_);
      const GridBeacon* g = cell_b_.data() + start[cy0];
      const GridBeacon* end = cell_b_.data() + start[cy1 + 1];
      for (; g != end; ++g)
        if (g->x >= lo && g->x <= hi && std::fabs(g->y - py) <= R) f(g->m);
    }
  }

  /// inside_polygon(field, base position, field_margin), or true without a field.
  bool in_field(const Pose2& T_map_base) const { return field_.inside(T_map_base.x, T_map_base.y); }

  /// Assignment of the range+bearing observations at a two-point fix, with a position gate that
  /// includes the fix's own uncertainty (rotation error grows with the lever arm from the pair).
  /// Stops early (k = 0) once fewer than `need` observations can still be matched.
  void loose_gate(const Pose2& T_map_laser, double c, double s, const ObsInfo& A, const ObsInfo& B, int need,
                  int* k, std::vector<int>& of_obs) const {
    const double trA = A.sxx + A.syy, trB = B.sxx + B.syy;
    const double fl2 = cfg_.sigma_floor * cfg_.sigma_floor;
    const double pdx = B.qx - A.qx, pdy = B.qy - A.qy, len2 = pdx * pdx + pdy * pdy;
    const double var_th = (trA + trB + 2 * fl2) / (2 * len2);
    const double var_t = 0.25 * (trA + trB) + fl2;
    const double mqx = 0.5 * (A.qx + B.qx), mqy = 0.5 * (A.qy + B.qy);
    const double k2 = cfg_.k_sigma * cfg_.k_sigma;
    std::vector<Candidate>& cands = scratch_;
    int possible = n_rb_;  // observations that may still be matched
#if defined(__SSE2__)
    if (n_b_ <= kLinearSearchMax) {
      // small map: the range+bearing observations packed (rbq_), every beacon's box test (near())
      // and squared distance two at a time; the same values as the generic path below
      const size_t cap = static_cast<size_t>(n_rb_) * static_cast<size_t>(n_b_);
      if (cands.size() < cap) cands.resize(cap);
      Candidate* out = cands.data();
      size_t nc = 0;
      const __m128d abs_mask = _mm_castsi128_pd(_mm_set1_epi64x(0x7fffffffffffffffLL));
      const RbObs* Q = rbq_ptr_;
      for (int i = 0; i < n_rb_; ++i) {
        if (possible < need) {
          *k = 0;
          return;
        }
        const RbObs& I = Q[i];
        const Vec2 p{T_map_laser.x + c * I.qx - s * I.qy, T_map_laser.y + s * I.qx + c * I.qy};
        const double L2 = (I.qx - mqx) * (I.qx - mqx) + (I.qy - mqy) * (I.qy - mqy);
        const double gate2 = k2 * (I.trf + var_t + L2 * var_th);
        const double R = std::sqrt(gate2);
        unsigned hit = 0;
        if (!(R < 1e300) || !finite(p.x) || !finite(p.y)) {  // near(): every beacon
          for (int m = 0; m < n_b_; ++m) {
            const double dx = p.x - b_[m].x, dy = p.y - b_[m].y;
            d2_[m] = dx * dx + dy * dy;
            hit |= static_cast<unsigned>(d2_[m] <= gate2) << m;
          }
        } else {
          const __m128d vx = _mm_set1_pd(p.x), vy = _mm_set1_pd(p.y), vR = _mm_set1_pd(R), vg = _mm_set1_pd(gate2);
          for (int m = 0; m < n_b_; m += 2) {
            const __m128d bx = _mm_load_pd(sbx_ + m), by = _mm_load_pd(sby_ + m);
            const __m128d box = _mm_and_pd(_mm_cmple_pd(_mm_and_pd(_mm_sub_pd(bx, vx), abs_mask), vR),
                                           _mm_cmple_pd(_mm_and_pd(_mm_sub_pd(by, vy), abs_mask), vR));
            const __m128d dx = _mm_sub_pd(vx, bx), dy = _mm_sub_pd(vy, by);
            const __m128d d2 = _mm_add_pd(_mm_mul_pd(dx, dx), _mm_mul_pd(dy, dy));
            _mm_store_pd(d2_ + m, d2);
            hit |= static_cast<unsigned>(_mm_movemask_pd(_mm_and_pd(box, _mm_cmple_pd(d2, vg)))) << m;
          }
        }
        possible -= hit == 0;
        for (; hit; hit &= hit - 1) {
          const int m = __builtin_ctz(hit);
          out[nc++] = {d2_[m] / gate2, I.d, m};
        }
      }
      if (possible < need) {
        *k = 0;
        return;
      }
      assign(out, nc, n_obs_, n_b_, k, of_obs, used_);
      return;
    }
#endif
    cands.clear();
    // the gates' squared radii and radii depend on the observation pair only: once per pair (the
    // fixes of one pair come in a row), gate_r2_[i] / gate_r_[i] for rb observation i
    if (gate_A_ != &A || gate_B_ != &B) {
      gate_A_ = &A;
      gate_B_ = &B;
      double* g2 = gate_r2_.get(static_cast<size_t>(n_rb_));
      double* gr = gate_r_.get(static_cast<size_t>(n_rb_));
      for (int i = 0; i < n_rb_; ++i) {
        const ObsInfo& I = info_[rbq_ptr_[i].d];
        const double L2 = (I.qx - mqx) * (I.qx - mqx) + (I.qy - mqy) * (I.qy - mqy);
        g2[i] = k2 * (I.sxx + I.syy + fl2 + var_t + L2 * var_th);
        gr[i] = std::sqrt(g2[i]);
      }
    }
    const double* g2 = gate_r2_.get(static_cast<size_t>(n_rb_));
    const double* gr = gate_r_.get(static_cast<size_t>(n_rb_));
    for (int i = 0; i < n_rb_; ++i) {
      const int d = rbq_ptr_[i].d;
      const ObsInfo& I = info_[d];
      if (possible < need) {
        *k = 0;
        return;
      }
      const size_t before = cands.size();
      const Vec2 p{T_map_laser.x + c * I.qx - s * I.qy, T_map_laser.y + s * I.qx + c * I.qy};
      const double gate2 = g2[i], R = gr[i];
      near(p.x, p.y, R, [&](int m) {
        const double dx = p.x - b_[m].x, dy = p.y - b_[m].y, d2 = dx * dx + dy * dy;
        if (d2 <= gate2) cands.push_back({d2 / gate2, d, m});
      });
      if (cands.size() == before) --possible;
    }
    if (possible < need) {
      *k = 0;
      return;
    }
    assign(cands.data(), cands.size(), n_obs_, n_b_, k, of_obs, used_);
  }

  /// Mahalanobis assignment of every observation at T_map_base.
  void strict_gate(const Pose2& T_map_base, int* k, std::vector<int>& of_obs) const {
    const Pose2 T_map_laser = exact::compose_exact(T_map_base, T_bl_);
    double cL, sL;
    fastmath::sincos_fast(T_map_laser.theta, &sL, &cL);
    const double fl2 = cfg_.sigma_floor * cfg_.sigma_floor;
    std::vector<Candidate>& cands = scratch_;
    cands.clear();
    for (int d = 0; d < n_obs_; ++d) {
      const ObsInfo& I = info_[d];
      if (!I.valid) continue;
      const Observation& o = obs_[d];
      auto gate_one = [&](int m) {
        const double dx = b_[m].x - T_map_laser.x, dy = b_[m].y - T_map_laser.y, r = std::sqrt(dx * dx + dy * dy);
        if (!(r > 1e-9)) return;
        const double er = I.has_r ? o.range - r : 0.0;
        const double eb =
            I.has_b ? wrap_fast(o.bearing - (fastmath::atan2_fast(dy, dx) - T_map_laser.theta)) : 0.0;
        const double vr = o.var_range + fl2, vb = o.var_bearing + fl2 / (r * r);
        double d2, gate;
        if (I.has_r && I.has_b) {
          const double c = o.cov_range_bearing, det = vr * vb - c * c;
          d2 = (vb * er * er - 2 * c * er * eb + vr * eb * eb) / det;
          gate = cfg_.gate_chi2_2dof;
        } else if (I.has_r) {
          d2 = er * er / vr;
          gate = cfg_.gate_chi2_1dof;
        } else {
          d2 = eb * eb / vb;
          gate = cfg_.gate_chi2_1dof;
        }
        if (d2 <= gate) cands.push_back({d2, d, m});
      };
      if (I.has_r && I.has_b) {
        // a beacon inside the gate lies within sqrt(gate * trace of the inflated centre covariance)
        // of the observed centre (2x for the linearisation), so only nearby beacons are tried
        const Vec2 p{T_map_laser.x + cL * I.qx - sL * I.qy, T_map_laser.y + sL * I.qx + cL * I.qy};
        near(p.x, p.y, I.strict_R, gate_one);
      } else {
        for (int m = 0; m < n_b_; ++m) gate_one(m);
      }
    }
    assign(cands.data(), cands.size(), n_obs_, n_b_, k, of_obs, used_);
  }

  PoseEstimate solve_assigned(const std::vector<int>& of_obs, const Pose2& X0) const {
    std::vector<Observation>& o = solve_obs_;
    std::vector<Vec2>& b = solve_b_;
    if (o.size() < static_cast<size_t>(n_obs_)) {
      o.resize(static_cast<size_t>(n_obs_));
      b.resize(static_cast<size_t>(n_obs_));
    }
    int n = 0;  // the matched observations and their beacons, in order (appended without a branch)
    for (int d = 0; d < n_obs_; ++d) {
      const int m = of_obs[d];
      const Beacon& bm = b_[m >= 0 ? m : 0];
      o[n] = obs_[d];
      b[n] = {bm.x, bm.y};
      n += m >= 0;
    }
    return solve_pose(o.data(), b.data(), n, T_bl_, &X0, cfg_.solve);
  }

  /// The loose assignment `start` refined from X0 into h: solve, strict gate, until the assignment
  /// stands (4 rounds at most); false when the solve or the gate fails, or the pose is outside the field
  /// (then *field_failed, when given, is set).
  bool refine(const Pose2& X0, const std::vector<int>& start, Hypothesis& h, bool* field_failed = nullptr) const {
    std::vector<int>& of_obs = cur_;
    of_obs = start;
    PoseEstimate est;
    Pose2 X = X0;
    int k = 0;
    for (int round = 0; round < 4; ++round) {
      est = solve_assigned(of_obs, X);
      if (!est.ok) return false;
      X = est.pose;
      std::vector<int>& next = next_;
      strict_gate(X, &k, next);
      if (k < min_matched_) return false;
      if (same_assignment(next, of_obs)) break;
      of_obs.swap(next);
      if (round == 3) {
        est = solve_assigned(of_obs, X);
        if (!est.ok) return false;
      }
    }
    if (!in_field(est.pose)) {
      if (field_failed) *field_failed = true;
      return false;
    }
    h.estimate = est;
    h.beacon_of_obs.assign(of_obs.begin(), of_obs.end());
    h.weak = false;
    h.n_matched = k;  // the observations the last strict_gate assigned (of_obs is its assignment)
    if (h.n_matched < min_matched_) return false;
    h.n_missed = cfg_.use_visibility ? count_missed(est.pose, h.beacon_of_obs) : 0;
    h.score = h.n_matched - cfg_.miss_penalty * h.n_missed;
    return true;
  }

  /// The rigid motions S (proper: rotation + translation, never a mirror) other than the identity
  /// that map the beacon layout onto itself, S(b_k) = b_perm[k] with equal radii (within 1e-9 of the
  /// layout's size): a rectangle has one (the half turn), a square three. With one, every hypothesis X
  /// has the twin S * X, the same observations matched to the permuted beacons, at the same cost.
  void find_symmetries() {
    sym_.clear();
    if (n_b_ < 2 || n_b_ > kMaxSymmetryBeacons) return;
    int far = 1;  // the beacon farthest from beacon 0: the best-conditioned pair to map
    double ext = 0.0;
    for (int k = 1; k < n_b_; ++k) {
      const double d = std::hypot(b_[k].x - b_[0].x, b_[k].y - b_[0].y);
      if (d > ext) { ext = d; far = k; }
    }
    if (!(ext > 0.0)) return;
    const double tol = 1e-9 * ext;
    const double ux = (b_[far].x - b_[0].x) / ext, uy = (b_[far].y - b_[0].y) / ext;
    for (int m = 0; m < n_b_; ++m)
      for (int n = 0; n < n_b_; ++n) {
        if (m == n || (m == 0 && n == far)) continue;
        const double vx0 = b_[n].x - b_[m].x, vy0 = b_[n].y - b_[m].y, dn = std::hypot(vx0, vy0);
        if (!(std::fabs(dn - ext) <= tol)) continue;
        Symmetry S;
        S.c = ux * vx0 / dn + uy * vy0 / dn;  // rotation taking (b_far - b_0) onto (b_n - b_m)
        S.s = ux * vy0 / dn - uy * vx0 / dn;
        S.tx = b_[m].x - (S.c * b_[0].x - S.s * b_[0].y);
        S.ty = b_[m].y - (S.s * b_[0].x + S.c * b_[0].y);
        S.theta = std::atan2(S.s, S.c);
        S.perm.assign(static_cast<size_t>(n_b_), -1);
        std::vector<char> taken(static_cast<size_t>(n_b_), 0);
        bool ok = true;
        for (int k = 0; k < n_b_ && ok; ++k) {
          const double qx = S.c * b_[k].x - S.s * b_[k].y + S.tx, qy = S.s * b_[k].x + S.c * b_[k].y + S.ty;
          int hit = -1;
          for (int p = 0; p < n_b_ && hit < 0; ++p)
            if (!taken[p] && std::hypot(qx - b_[p].x, qy - b_[p].y) <= tol &&
                std::fabs(b_[p].radius - b_[k].radius) <= tol)
              hit = p;
          ok = hit >= 0;
          if (ok) {
            S.perm[k] = hit;
            taken[hit] = 1;
          }
        }
        if (ok) {
          S.perm1.assign(1, -1);
          S.perm1.insert(S.perm1.end(), S.perm.begin(), S.perm.end());
          sym_.push_back(std::move(S));
        }
      }
  }

  /// The images of hypothesis found_[i] under the map's symmetries, appended to found_ (those inside
  /// the field and not found already): the pose S * X, its covariance turned by S's rotation, the
  /// observations matched to the permuted beacons; cost, counts and iterations are X's (the problem
  /// is the same, up to the beacons' names). They would otherwise each be found and refined again.
  void add_symmetric_images(int i) {
    for (const Symmetry& S : sym_) {
      if (static_cast<int>(found_.size()) <= n_found_) found_.resize(static_cast<size_t>(n_found_) + 1);
      const Hypothesis& h = found_[static_cast<size_t>(i)];
      Hypothesis& t = found_[static_cast<size_t>(n_found_)];
      const Pose2& X = h.estimate.pose;
      t.estimate = h.estimate;
      t.estimate.pose = {S.c * X.x - S.s * X.y + S.tx, S.s * X.x + S.c * X.y + S.ty,
                         exact::wrap_angle_near(X.theta + S.theta)};
      if (!in_field(t.estimate.pose)) continue;
      // cov' = J cov J^T, J = [[c, -s, 0], [s, c, 0], [0, 0, 1]]: the xy block turned, the heading's
      // covariances with x, y turned as a vector, its variance unchanged
      const double* C = h.estimate.cov.m;
      const double c = S.c, sn = S.s;
      const double axx = c * c * C[0] - 2 * c * sn * C[1] + sn * sn * C[4];
      const double ayy = sn * sn * C[0] + 2 * c * sn * C[1] + c * c * C[4];
      const double axy = c * sn * (C[0] - C[4]) + (c * c - sn * sn) * C[1];
      const double axt = c * C[2] - sn * C[5], ayt = sn * C[2] + c * C[5];
      t.estimate.cov = Cov3{{axx, axy, axt, axy, ayy, ayt, axt, ayt, C[8]}};
      t.beacon_of_obs.resize(h.beacon_of_obs.size());
      for (size_t d = 0; d < h.beacon_of_obs.size(); ++d)
        t.beacon_of_obs[d] = S.perm1[static_cast<size_t>(h.beacon_of_obs[d] + 1)];  // -1 stays -1
      bool known = false;
      for (int f = 0; f < n_found_ && !known; ++f)
        known = same_assignment(found_[static_cast<size_t>(f)].beacon_of_obs, t.beacon_of_obs);
      if (known) continue;
      t.weak = false;
      t.n_matched = h.n_matched;
      t.n_missed = cfg_.use_visibility ? count_missed(t.estimate.pose, t.beacon_of_obs) : 0;
      t.score = t.n_matched - cfg_.miss_penalty * t.n_missed;
      mark_known(n_found_);
      ++n_found_;
    }
  }

  /// Beacons predicted in clear view (inside fan and range limits by the margins, not behind a
  /// nearer beacon) that no observation was matched to.
  int count_missed(const Pose2& T_map_base, const std::vector<int>& of_obs) const {
    const Pose2 T_map_laser = exact::compose_exact(T_map_base, T_bl_);
    std::vector<char>& matched = used_;
    matched.assign(static_cast<size_t>(n_b_), 0);
    for (int m : of_obs)
      if (m >= 0) matched[m] = 1;
    std::vector<double>& r = vis_r_;
    std::vector<double>& phi = vis_phi_;
    r.resize(static_cast<size_t>(n_b_));
    phi.resize(static_cast<size_t>(n_b_));
    for (int m = 0; m < n_b_; ++m) {
      const double dx = b_[m].x - T_map_laser.x, dy = b_[m].y - T_map_laser.y;
      r[m] = std::sqrt(dx * dx + dy * dy);
      phi[m] = wrap_fast(fastmath::atan2_fast(dy, dx) - T_map_laser.theta);
    }
    const double width = cfg_.fan_max - cfg_.fan_min;
    const bool full = width >= 2 * kPi;
    int missed = 0;
    for (int m = 0; m < n_b_; ++m) {
      if (matched[m]) continue;
      if (r[m] < cfg_.range_min + cfg_.visibility_margin_range || r[m] > cfg_.range_max - cfg_.visibility_margin_range)
        continue;
      if (r[m] <= b_[m].radius) continue;  // sensor inside the beacon: nonsense, do not count
      if (!full) {
        double rel = std::fmod(phi[m] - cfg_.fan_min, 2 * kPi);
        if (rel < 0) rel += 2 * kPi;
        if (rel < cfg_.visibility_margin_angle || rel > width - cfg_.visibility_margin_angle) continue;
      }
      bool hidden = false;
      for (int k = 0; k < n_b_ && !hidden; ++k) {
        if (k == m || r[k] >= r[m] || r[k] <= b_[k].radius) continue;
        const double half = std::asin(std::min(1.0, (b_[k].radius + b_[m].radius) / r[k]));
        hidden = std::fabs(exact::wrap_angle_near(phi[k] - phi[m])) < half + cfg_.visibility_margin_angle;
      }
      if (!hidden) ++missed;
    }
    return missed;
  }

  /// Sorts found_[0 .. n_found_), merges duplicates and swaps the returned ones into out[0 .. k).
  int select(std::vector<Hypothesis>& out) {
    // the order sorted on indices (the same comparisons as sorting the hypotheses, so the same
    // permutation, without moving them)
    int* idx = order_.get(static_cast<size_t>(n_found_));
    for (int i = 0; i < n_found_; ++i) idx[i] = i;
    const Hypothesis* F = found_.data();
    std::sort(idx, idx + n_found_, [F](int ia, int ib) {
      const Hypothesis &a = F[ia], &b = F[ib];
      if (a.score != b.score) return a.score > b.score;
      if (a.estimate.cost != b.estimate.cost) return a.estimate.cost < b.estimate.cost;
      return a.beacon_of_obs < b.beacon_of_obs;
    });
    // A large map's report_all: hypotheses matching fewer than (the most matched - 1) observations are
    // not reported. The search drops every such one found after the best (its pruning), so which of them
    // it had found before was an accident of the search's order; hundreds of chance two-point fits, each
    // re-scored by the pipeline (1,000 reflectors: 700 per scan).
    int floor_matched = std::numeric_limits<int>::min();
    if (cfg_.report_all && n_b_ > kLinearSearchMax) {
      int most = 0;
      for (int i = 0; i < n_found_; ++i) most = std::max(most, F[i].n_matched);
      floor_matched = most - 1;
    }
    // kept ones compacted to the front of idx, in order
    int n_kept = 0;
    for (int i = 0; i < n_found_; ++i) {
      const Hypothesis& h = F[idx[i]];
      if (h.n_matched < floor_matched) continue;
      bool dup = false;
      for (int j = 0; j < n_kept; ++j) {
        const Hypothesis& k = F[idx[j]];
        const double ex = h.estimate.pose.x - k.estimate.pose.x, ey = h.estimate.pose.y - k.estimate.pose.y;
        const double dd = std::sqrt(ex * ex + ey * ey);
        const double da = std::fabs(exact::wrap_angle_near(h.estimate.pose.theta - k.estimate.pose.theta));
        if ((dd < cfg_.merge_distance && da < cfg_.merge_angle) || same_assignment(h.beacon_of_obs, k.beacon_of_obs)) {
          dup = true;
          break;
        }
      }
      if (!dup) idx[n_kept++] = idx[i];
    }
    int n_out = n_kept;
    if (!cfg_.report_all && n_kept > 0) {
      const double best_score = F[idx[0]].score, best_cost = F[idx[0]].estimate.cost;
      n_out = 0;
      for (int i = 0; i < n_kept; ++i) {
        const Hypothesis& h = F[idx[i]];
        if (h.score >= best_score - 1e-9 && h.estimate.cost <= best_cost + cfg_.cost_margin) idx[n_out++] = idx[i];
      }
    }
    // swapped out (every element keeps its buffers; idx holds distinct indices)
    if (static_cast<int>(out.size()) < n_out) out.resize(static_cast<size_t>(n_out));
    for (int i = 0; i < n_out; ++i) std::swap(out[i], found_[static_cast<size_t>(idx[i])]);
    return n_out;
  }


  const Observation* obs_ = nullptr;
  int n_obs_ = 0;
  bool map_ok_ = false;
  const Beacon* b_;
  int n_b_;
  Pose2 T_bl_, T_lb_;
  /// A two-point fix of the pair loop: observations d, e taken for beacons m, n; T_map_laser's
  /// position T (theta not set) with c, s = cos, sin of its heading; the base's position (bx, by).
  struct Fix {
    double tx, ty, c, s, bx, by;
    int d, e, m, n;
  };
  static constexpr size_t kFixInline = 128;
  Scratch<Fix, kFixInline> fixes_;
  std::vector<Fix> fix_heap_;  // run_into's fixes beyond kFixInline (grown, kept across calls)
  /// An observation pair of the pair loop: unit vector q_e - q_d (laser frame), distance window.
  struct ObsPair {
    double ux, uy, lo, hi, mqx, mqy;  // (mq: the midpoint of q_d and q_e)
    double len;                       // |q_e - q_d| (> 1e-9, not NaN)
    int d, e;
  };
  Scratch<ObsPair, 64> opairs_;
  Scratch<ObsPair, 64> opairs2_;  // run_into's reordering of opairs_ (the index)
  alignas(16) double pair_dist_[kWindowMaskMax];  // pairs_[k].dist (small tables), NaN padded
  Scratch<int, 64> order_;  // select(): the hypotheses' order
  bool known_mask_ = false;
  unsigned long long known_[kKnownMaxObs * kKnownMaxObs];  // (cleared per call: not initialised here)
  detail::FieldTest field_;  // inside_polygon(cfg_.field, ., cfg_.field_margin), precomputed
  alignas(16) double sbx_[kLinearSearchMax], sby_[kLinearSearchMax];  // small maps: beacon centres, NaN padded
  alignas(16) mutable double d2_[kLinearSearchMax];                   // loose_gate's squared distances
  /// loose_gate's gate terms of the observation pair (gate_A_, gate_B_) (nullptr: none yet this call)
  mutable const ObsInfo *gate_A_ = nullptr, *gate_B_ = nullptr;
  mutable Scratch<double, 64> gate_r2_, gate_r_;
  const IdentifyConfig& cfg_;
  std::vector<ObsInfo> info_;
  std::vector<MapPair> pairs_;
  std::vector<PairRef> cpairs_;       // a large map's table (build_pair_table)
  std::vector<PairRef> extra_pairs_;  // gen_pair's pairs beyond pair_limit_ (a window past it)
  double pair_limit_ = std::numeric_limits<double>::infinity();
  /// build_grid(): origin, 1 / cell size, cells along x and y, each cell's beacons (cx gny + cy)
  struct GridBeacon {
    double x, y;
    int m;
  };
  double gx0_ = 0, gy0_ = 0, ginv_ = 1;
  int gnx_ = 0, gny_ = 0;
  std::vector<int> cell_start_;
  std::vector<GridBeacon> cell_b_;
  int n_rb_ = 0;
  // scratch reused across the hypotheses of one call (no allocation per two-point fix once warm)
  mutable std::vector<Candidate> scratch_;
  mutable std::vector<char> used_;
  mutable std::vector<int> a0_, next_, cur_;
  std::vector<int> img_;  // mark_images_tried's image of an assignment
  mutable std::vector<Observation> solve_obs_;
  mutable std::vector<Vec2> solve_b_;
  mutable std::vector<double> vis_r_, vis_phi_;
  std::vector<int> rb_;
  /// A range+bearing observation for the loose gate: centre q, (sxx + syy) + sigma_floor^2, index.
  struct RbObs {
    double qx, qy, trf;
    int d;
  };
  Scratch<RbObs, 16> rbq_;
  const RbObs* rbq_ptr_ = nullptr;  // this call's rbq_ (n_rb_ of them)
  std::vector<int> tried_;
  /// Maps of more than kLinearSearchMax beacons (hashed_): tried_'s assignments by hash (-> offset in
  /// tried_), and the (d, e, m, n) of every matched observation pair of the hypotheses found (known_key)
  bool hashed_ = false;
  mutable std::unordered_multimap<std::uint64_t, size_t> tried_index_;
  std::unordered_set<std::uint64_t> known_set_;
  int min_matched_ = 2;     // run_into's: max(config's min_matched, the call's)
  Scratch<int, 64> left_;  // run_into's early end: pairs left per observation
  Scratch<char, 64> cover_;  // run_into's constellation bound: observations in the greedy matching
  std::vector<Hypothesis> found_;  // pool: found_[0 .. n_found_) are this call's hypotheses
  /// A symmetry of the layout: p -> R(theta) p + t (c, s = cos, sin theta) maps beacon k onto perm[k].
  struct Symmetry {
    double c = 1, s = 0, tx = 0, ty = 0, theta = 0;
    std::vector<int> perm;
    std::vector<int> perm1;  // perm1[k + 1] = perm[k], perm1[0] = -1 (an unmatched observation)
  };
  std::vector<Symmetry> sym_;  // find_symmetries()
  // can_match(): beacon-pair distances (small maps), observation-pair distances and tolerances, picks
  double map_dist_[kLinearSearchMax * kLinearSearchMax] = {};
  std::uint16_t compat_[16][kLinearSearchMax][16] = {};
  long clique_nodes_ = 0;
  bool clique_give_up_ = false;
  int n_found_ = 0;
};

}  // namespace

bool inside_polygon(const std::vector<Vec2>& poly, const Vec2& p, double margin) {
  const size_t n = poly.size();
  if (n < 3 || !finite(p.x) || !finite(p.y)) return false;
  bool inside = false;
  double x0 = poly[0].x, x1 = x0, y0 = poly[0].y, y1 = y0;  // bounding box
  for (size_t i = 0, j = n - 1; i < n; j = i++) {
    const Vec2 &a = poly[j], &b = poly[i];
    x0 = std::min(x0, b.x); x1 = std::max(x1, b.x); y0 = std::min(y0, b.y); y1 = std::max(y1, b.y);
    if ((b.y > p.y) != (a.y > p.y)) {
      // p.x < the edge's x at p.y, without the division: the sign of (a.y - b.y) flips the comparison
      const double lhs = (p.x - b.x) * (a.y - b.y), rhs = (p.y - b.y) * (a.x - b.x);
      if (a.y > b.y ? lhs < rhs : lhs > rhs) inside = !inside;
    }
  }
  if (inside) return true;
  if (!(margin >= 0.0)) return false;  // a distance is never below a negative margin
  // farther than the margin from the bounding box: farther from the polygon too
  if (p.x < x0 - margin || p.x > x1 + margin || p.y < y0 - margin || p.y > y1 + margin) return false;
  double d2min = std::numeric_limits<double>::infinity();  // squared distance to the border
  for (size_t i = 0, j = n - 1; i < n; j = i++) {
    const Vec2 &a = poly[j], &b = poly[i];
    const double abx = b.x - a.x, aby = b.y - a.y, l2 = abx * abx + aby * aby;
    double t = l2 > 0 ? ((p.x - a.x) * abx + (p.y - a.y) * aby) / l2 : 0.0;
    t = std::min(1.0, std::max(0.0, t));
    const double ex = p.x - a.x - t * abx, ey = p.y - a.y - t * aby;
    d2min = std::min(d2min, ex * ex + ey * ey);
  }
  return std::sqrt(d2min) <= margin;
}

namespace detail {

class IdentifyEngine::Impl : public Identifier {
 public:
  using Identifier::Identifier;
};

IdentifyEngine::IdentifyEngine(const Beacon* beacons, int n_b, const Pose2& T_base_laser, const IdentifyConfig& config)
    : impl_(std::make_unique<Impl>(beacons, n_b, T_base_laser, config)) {}

IdentifyEngine::~IdentifyEngine() = default;

std::vector<Hypothesis> IdentifyEngine::identify(const Observation* obs, int n_obs) { return impl_->run(obs, n_obs); }

int IdentifyEngine::identify(const Observation* obs, int n_obs, std::vector<Hypothesis>& out, int min_matched) {
  return impl_->run_into(obs, n_obs, out, min_matched);
}

bool IdentifyEngine::can_match(const Observation* obs, int n_obs, int n) { return impl_->can_match(obs, n_obs, n); }

}  // namespace detail

std::vector<Hypothesis> identify_global(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                        const Pose2& T_base_laser, const IdentifyConfig& config) {
  return Identifier(beacons, n_b, T_base_laser, config).run(obs, n_obs);
}

}  // namespace beaconloc
