// Joint compatibility branch and bound association with a prior pose (see associate.hpp).
#include "beaconloc/associate.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "associate_into.hpp"
#include "pose_prediction.hpp"
#include "small_mat.hpp"

namespace beaconloc {

namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

/// Information contribution of one (observation, beacon) pair.
struct Candidate {
  int beacon = -1;
  int dof = 0;
  double nis = 0.0;   // individual NIS
  double a = 0.0;     // nu^T R^-1 nu
  double g[3] = {0, 0, 0};   // H^T R^-1 nu
  double L[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0};  // H^T R^-1 H
};

struct Node {
  double a = 0.0;
  double g[3] = {0, 0, 0};
  double Lam[9];
  int dof = 0;
};

/// Joint NIS a - g^T Lam^-1 g (Lam SPD); +inf if Lam is not PD.
double joint_nis(const Node& n) {
  double y[3];
  if (!smallmat::solve3_spd(n.Lam, n.g, y)) return kInf;
  return std::max(0.0, n.a - (n.g[0] * y[0] + n.g[1] * y[1] + n.g[2] * y[2]));
}

/// Thresholds of a ChiSquareGate by dof, kept across calls (per thread) for the last gate value: a
/// chi-square quantile costs a root search, and the tracker asks for the same few dof every scan.
/// Same values as a fresh ChiSquareGate (deterministic); an invalid gate still throws.
ChiSquareGate& cached_gate(double gate_chi2) {
  thread_local double value = 0.0;  // not a valid gate: the first call constructs
  thread_local ChiSquareGate gate;
  if (!(value == gate_chi2)) {
    gate = ChiSquareGate(gate_chi2);  // throws on NaN / <= 0 and leaves the cache as it was
    value = gate_chi2;
  }
  return gate;
}


/// h^T A h for a symmetric 3x3 A (row-major).
double quad3(const double A[9], const double h[3]) {
  return h[0] * (A[0] * h[0] + A[1] * h[1] + A[2] * h[2]) + h[1] * (A[3] * h[0] + A[4] * h[1] + A[5] * h[2]) +
         h[2] * (A[6] * h[0] + A[7] * h[1] + A[8] * h[2]);
}

/// Per beacon and pass: H_k e and H_k P H_k^T of its range (r) and bearing (b) rows.
struct Bound {
  double He_r = 0, He_b = 0, HPH_r = 0, HPH_b = 0;
};

/// Scratch of one search, reused across passes and calls (no allocation per scan once warm).
struct Scratch {
  std::vector<Candidate> cands;     // every observation's candidates, observation by observation
  std::vector<int> begin, count;    // per observation: its candidates in cands
  std::vector<int> flags;           // per observation: 0 = unusable, else 1 | 2 (range) | 4 (bearing)
  std::vector<int> order;           // observation index per depth
  std::vector<char> used;           // per beacon
  std::vector<int> current, best;   // candidate index (within the observation's) per observation, -1 = none
  std::vector<PredictedObservation> pred;  // per beacon at the pass's linearisation pose
  std::vector<char> pred_ok;
  std::vector<Bound> bound;
  std::vector<double> thr;          // joint gate by dof
  std::vector<int> cur_beacon, best_beacon;
  std::vector<double> cur_nis, best_nis;
};

struct Search {
  Scratch* w = nullptr;
  int best_pairs = 0;
  double best_nis = kInf;
  int best_dof = 0;
  Node best_node;
  long nodes = 0, max_nodes = 0;
  bool exhausted = false;

  void dfs(int k, int pairs, const Node& node, double D) {
    if (exhausted) return;
    const int N = static_cast<int>(w->order.size());
    const int remaining = N - k;
    if (pairs + remaining < best_pairs) return;
    if (pairs + remaining == best_pairs && D >= best_nis) return;
    if (k == N) {
      if (pairs > best_pairs || (pairs == best_pairs && D < best_nis)) {
        best_pairs = pairs;
        best_nis = D;
        best_dof = node.dof;
        best_node = node;
        w->best = w->current;
      }
      return;
    }
    if (++nodes > max_nodes) {
      exhausted = true;
      return;
    }
    const int i = w->order[k];
    const Candidate* cs = w->cands.data() + w->begin[i];
    const int nc = w->count[i];
    for (int c = 0; c < nc; ++c) {
      const Candidate& cd = cs[c];
      if (w->used[cd.beacon]) continue;
      Node nn = node;
      nn.a += cd.a;
      for (int r = 0; r < 3; ++r) nn.g[r] += cd.g[r];
      for (int r = 0; r < 9; ++r) nn.Lam[r] += cd.L[r];
      nn.dof += cd.dof;
      const double Dn = joint_nis(nn);
      if (!(Dn <= w->thr[nn.dof])) continue;
      w->used[cd.beacon] = 1;
      w->current[i] = c;
      dfs(k + 1, pairs + 1, nn, Dn);
      w->current[i] = -1;
      w->used[cd.beacon] = 0;
      if (exhausted) return;
    }
    dfs(k + 1, pairs, node, D);  // observation i unpaired
  }
};

/// What associate_jcbb computes, into the scratch (best_beacon / best_nis per observation); returns
/// the summary fields of the result (beacon and nis left empty).
AssociationResult associate_into(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                 const Pose2& T_map_base, const Cov3& P, const Pose2& T_base_laser,
                                 const AssociateOptions& options, Scratch& w) {
  if (n_obs < 0 || n_b < 0) throw std::invalid_argument("associate: counts must be >= 0");
  if ((n_obs > 0 && !obs) || (n_b > 0 && !beacons)) throw std::invalid_argument("associate: null buffer");
  if (!std::isfinite(T_map_base.x) || !std::isfinite(T_map_base.y) || !std::isfinite(T_map_base.theta))
    throw std::invalid_argument("associate: prior pose T_map_base must be finite");
  if (!std::isfinite(T_base_laser.x) || !std::isfinite(T_base_laser.y) || !std::isfinite(T_base_laser.theta))
    throw std::invalid_argument("associate: T_base_laser must be finite");
  if (!is_valid_covariance(P)) throw std::invalid_argument("associate: prior covariance must be finite, symmetric, PSD");
  if (options.max_nodes < 1) throw std::invalid_argument("associate: max_nodes must be >= 1");
  if (options.max_passes < 1) throw std::invalid_argument("associate: max_passes must be >= 1");
  ChiSquareGate& gate = cached_gate(options.gate_chi2);

  AssociationResult res;
  w.best_beacon.assign(static_cast<size_t>(n_obs), -1);
  w.best_nis.assign(static_cast<size_t>(n_obs), kNaN);
  if (n_obs == 0 || n_b == 0) return res;
  // joint gates of every dof a hypothesis can reach (at most 2 per observation)
  w.thr.resize(static_cast<size_t>(2 * n_obs + 1));
  w.thr[0] = kInf;
  for (int k = 1; k <= 2 * n_obs; ++k) w.thr[k] = gate.threshold(k);

  // Prior information P^-1 (P regularised so that a zero covariance, a perfectly known pose, works).
  double Preg[9], Pinv[9];
  std::copy(P.m, P.m + 9, Preg);
  const double eps = 1e-12 * (P(0, 0) + P(1, 1) + P(2, 2)) + 1e-14;
  Preg[0] += eps; Preg[4] += eps; Preg[8] += eps;
  if (!smallmat::inv3_sym(Preg, Pinv)) throw std::invalid_argument("associate: prior covariance is singular");

  // Which observations can be linearised at all (the checks of linearize_observation, ekf.hpp):
  // they do not depend on the pose, so once.
  w.order.clear();
  w.begin.assign(static_cast<size_t>(n_obs), 0);
  w.count.assign(static_cast<size_t>(n_obs), 0);
  std::vector<int>& valid = w.flags;
  valid.assign(static_cast<size_t>(n_obs), 0);
  for (int i = 0; i < n_obs; ++i) {
    const Observation& o = obs[i];
    const bool has_r = !std::isnan(o.range), has_b = !std::isnan(o.bearing);
    bool ok = has_r || has_b;
    if (has_r && !(std::isfinite(o.range) && o.range > 0 && std::isfinite(o.var_range) && o.var_range > 0)) ok = false;
    if (has_b && !(std::isfinite(o.bearing) && std::isfinite(o.var_bearing) && o.var_bearing > 0)) ok = false;
    if (has_r && has_b &&
        !(std::isfinite(o.cov_range_bearing) && o.var_range * o.var_bearing - o.cov_range_bearing * o.cov_range_bearing > 0))
      ok = false;
    valid[i] = ok ? 1 + (has_r ? 2 : 0) + (has_b ? 4 : 0) : 0;
  }
  w.pred.resize(static_cast<size_t>(n_b));
  w.pred_ok.resize(static_cast<size_t>(n_b));
  w.bound.resize(static_cast<size_t>(n_b));

  // Passes: linearise at x_ref (first the prior), search, move x_ref to the MAP pose of the best
  // hypothesis, repeat until the hypothesis no longer changes. The prior enters as the residual
  // e = x_prior - x_ref, so every pass measures the same (nonlinear) joint NIS.
  Pose2 x_ref = T_map_base;
  AssociationResult best_res = res;
  bool have_best = false;
  long total_nodes = 0;
  for (int pass = 0; pass < options.max_passes; ++pass) {
    const double e[3] = {T_map_base.x - x_ref.x, T_map_base.y - x_ref.y, wrap_angle(T_map_base.theta - x_ref.theta)};
    Node root;
    std::copy(Pinv, Pinv + 9, root.Lam);
    for (int r = 0; r < 3; ++r) root.g[r] = Pinv[3 * r] * e[0] + Pinv[3 * r + 1] * e[1] + Pinv[3 * r + 2] * e[2];
    root.a = e[0] * root.g[0] + e[1] * root.g[1] + e[2] * root.g[2];

    // the prediction of a beacon does not depend on the observation: once per beacon and pass, with
    // what the cheap rejection below needs: H_k e and H_k P H_k^T of each component k
    const detail::PosePrediction pp(x_ref, T_base_laser);
    for (int j = 0; j < n_b; ++j) {
      const Vec2 c{beacons[j].x, beacons[j].y};
      w.pred_ok[j] = 0;
      if (!(std::isfinite(c.x) && std::isfinite(c.y))) continue;
      PredictedObservation& p = w.pred[j];
      pp.predict(c, p);
      w.pred_ok[j] = (p.range > 1e-9) && std::isfinite(p.range);
      Bound& bd = w.bound[j];
      bd.He_r = p.H_range[0] * e[0] + p.H_range[1] * e[1] + p.H_range[2] * e[2];
      bd.He_b = p.H_bearing[0] * e[0] + p.H_bearing[1] * e[1] + p.H_bearing[2] * e[2];
      bd.HPH_r = quad3(Preg, p.H_range);
      bd.HPH_b = quad3(Preg, p.H_bearing);
    }
    w.cands.clear();
    for (int i = 0; i < n_obs; ++i) {
      w.begin[i] = static_cast<int>(w.cands.size());
      const int f = valid[i];
      if (f) {
        const Observation& o = obs[i];
        const bool has_r = (f & 2) != 0, has_b = (f & 4) != 0;
        for (int j = 0; j < n_b; ++j) {
          if (!w.pred_ok[j]) continue;
          const PredictedObservation& p = w.pred[j];
          // Cheap rejection. The individual NIS below equals r^T S^-1 r with r = nu - H e and
          // S = H P H^T + R (the information form of the same Gaussian), and r^T S^-1 r >= r_k^2 / S_kk
          // for each component k. A pair whose bound exceeds twice its gate (plus 1: far beyond any
          // rounding of either form) would fail the gate below: skip its linearisation and Cholesky.
          {
            const Bound& bd = w.bound[j];
            const double lim = 2.0 * w.thr[has_r && has_b ? 2 : 1] + 1.0;
            if (has_r) {
              const double r = (o.range - p.range) - bd.He_r;
              if (r * r > lim * (bd.HPH_r + o.var_range)) continue;
            }
            if (has_b) {
              const double r = wrap_angle(o.bearing - p.bearing) - bd.He_b;
              if (r * r > lim * (bd.HPH_b + o.var_bearing)) continue;
            }
          }
          // linearize_observation (ekf.hpp) with the prediction above
          LinearizedObservation L;
          int m = 0;
          if (has_r) {
            L.nu[m] = o.range - p.range;
            std::copy(p.H_range, p.H_range + 3, L.H[m]);
            ++m;
          }
          if (has_b) {
            L.nu[m] = wrap_angle(o.bearing - p.bearing);
            std::copy(p.H_bearing, p.H_bearing + 3, L.H[m]);
            ++m;
          }
          L.m = m;
          if (m == 2) {
            L.R[0][0] = o.var_range;
            L.R[0][1] = L.R[1][0] = o.cov_range_bearing;
            L.R[1][1] = o.var_bearing;
          } else {
            L.R[0][0] = has_r ? o.var_range : o.var_bearing;
          }
          double Ri[2][2] = {{0, 0}, {0, 0}};
          if (L.m == 1) {
            Ri[0][0] = 1.0 / L.R[0][0];
          } else {
            const double det = L.R[0][0] * L.R[1][1] - L.R[0][1] * L.R[1][0];
            Ri[0][0] = L.R[1][1] / det;
            Ri[1][1] = L.R[0][0] / det;
            Ri[0][1] = Ri[1][0] = -L.R[0][1] / det;
          }
          Candidate cd;
          cd.beacon = j;
          cd.dof = L.m;
          double Rinu[2] = {0, 0};
          for (int a = 0; a < L.m; ++a)
            for (int b = 0; b < L.m; ++b) Rinu[a] += Ri[a][b] * L.nu[b];
          for (int a = 0; a < L.m; ++a) cd.a += L.nu[a] * Rinu[a];
          for (int r = 0; r < 3; ++r)
            for (int a = 0; a < L.m; ++a) cd.g[r] += L.H[a][r] * Rinu[a];
          for (int r = 0; r < 3; ++r)
            for (int s2 = 0; s2 < 3; ++s2) {
              double v = 0;
              for (int a = 0; a < L.m; ++a)
                for (int b = 0; b < L.m; ++b) v += L.H[a][r] * Ri[a][b] * L.H[b][s2];
              cd.L[3 * r + s2] = v;
            }
          // Individual NIS in the same information form (at the first pass equal to nu^T S^-1 nu).
          Node one = root;
          one.a += cd.a;
          for (int r = 0; r < 3; ++r) one.g[r] += cd.g[r];
          for (int r = 0; r < 9; ++r) one.Lam[r] += cd.L[r];
          cd.nis = joint_nis(one);
          if (!(cd.nis <= w.thr[cd.dof])) continue;
          w.cands.push_back(cd);
        }
      }
      w.count[i] = static_cast<int>(w.cands.size()) - w.begin[i];
      std::sort(w.cands.begin() + w.begin[i], w.cands.end(),
                [](const Candidate& x, const Candidate& y) { return x.nis < y.nis; });
    }

    Search s;
    s.w = &w;
    w.order.clear();
    for (int i = 0; i < n_obs; ++i)
      if (w.count[i] > 0) w.order.push_back(i);
    std::stable_sort(w.order.begin(), w.order.end(), [&](int x, int y) { return w.count[x] < w.count[y]; });
    w.used.assign(static_cast<size_t>(n_b), 0);
    w.current.assign(static_cast<size_t>(n_obs), -1);
    w.best = w.current;
    s.max_nodes = std::max(1L, options.max_nodes - total_nodes);
    s.dfs(0, 0, root, 0.0);
    total_nodes += s.nodes;

    AssociationResult cur;
    w.cur_beacon.assign(static_cast<size_t>(n_obs), -1);
    w.cur_nis.assign(static_cast<size_t>(n_obs), kNaN);
    cur.budget_exhausted = s.exhausted;
    if (s.best_pairs > 0) {
      cur.n_paired = s.best_pairs;
      cur.joint_nis = s.best_nis;
      cur.dof = s.best_dof;
      for (int i = 0; i < n_obs; ++i)
        if (w.best[i] >= 0) {
          const Candidate& cd = w.cands[w.begin[i] + w.best[i]];
          w.cur_beacon[i] = cd.beacon;
          w.cur_nis[i] = cd.nis;
        }
    }
    const bool same = have_best && w.cur_beacon == w.best_beacon;
    if (!have_best || cur.n_paired > best_res.n_paired ||
        (cur.n_paired == best_res.n_paired && cur.joint_nis < best_res.joint_nis) || same) {
      best_res = cur;
      w.best_beacon.swap(w.cur_beacon);
      w.best_nis.swap(w.cur_nis);
      have_best = true;
    }
    if (s.exhausted || same || s.best_pairs == 0) break;
    // MAP step of the best hypothesis: delta = Lam^-1 g.
    double delta[3];
    if (!smallmat::solve3_spd(s.best_node.Lam, s.best_node.g, delta)) break;
    x_ref = {x_ref.x + delta[0], x_ref.y + delta[1], wrap_angle(x_ref.theta + delta[2])};
  }
  best_res.nodes = total_nodes;
  best_res.budget_exhausted = total_nodes >= options.max_nodes || best_res.budget_exhausted;
  return best_res;
}

Scratch& scratch() {
  thread_local Scratch w;
  return w;
}

}  // namespace

AssociationResult associate_jcbb(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                 const Pose2& T_map_base, const Cov3& P, const Pose2& T_base_laser,
                                 const AssociateOptions& options) {
  Scratch& w = scratch();
  AssociationResult res = associate_into(obs, n_obs, beacons, n_b, T_map_base, P, T_base_laser, options, w);
  res.beacon = w.best_beacon;
  res.nis = w.best_nis;
  return res;
}

std::vector<int> associate_gated(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                 const Pose2& T_map_base, const Cov3& P, const Pose2& T_base_laser,
                                 double gate_chi2) {
  std::vector<int> out;
  associate_gated_into(obs, n_obs, beacons, n_b, T_map_base, P, T_base_laser, gate_chi2, out);
  return out;
}

void associate_gated_into(const Observation* obs, int n_obs, const Beacon* beacons, int n_b, const Pose2& T_map_base,
                          const Cov3& P, const Pose2& T_base_laser, double gate_chi2, std::vector<int>& beacon_of_obs) {
  AssociateOptions opt;
  opt.gate_chi2 = gate_chi2;
  Scratch& w = scratch();
  associate_into(obs, n_obs, beacons, n_b, T_map_base, P, T_base_laser, opt, w);
  beacon_of_obs.assign(w.best_beacon.begin(), w.best_beacon.end());
}

}  // namespace beaconloc
