// Joint compatibility branch and bound association with a prior pose (see associate.hpp).
#include "beaconloc/associate.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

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

struct Search {
  const std::vector<std::vector<Candidate>>* cands = nullptr;
  std::vector<int> order;        // observation index per depth
  std::vector<char> used;        // per beacon
  std::vector<int> current;      // candidate index per observation (-1 = none)
  std::vector<int> best;
  int best_pairs = 0;
  double best_nis = kInf;
  int best_dof = 0;
  Node best_node;
  long nodes = 0, max_nodes = 0;
  bool exhausted = false;
  ChiSquareGate* gate = nullptr;

  void dfs(int k, int pairs, const Node& node, double D) {
    if (exhausted) return;
    const int N = static_cast<int>(order.size());
    const int remaining = N - k;
    if (pairs + remaining < best_pairs) return;
    if (pairs + remaining == best_pairs && D >= best_nis) return;
    if (k == N) {
      if (pairs > best_pairs || (pairs == best_pairs && D < best_nis)) {
        best_pairs = pairs;
        best_nis = D;
        best_dof = node.dof;
        best_node = node;
        best = current;
      }
      return;
    }
    if (++nodes > max_nodes) {
      exhausted = true;
      return;
    }
    const int i = order[k];
    const std::vector<Candidate>& cs = (*cands)[i];
    for (int c = 0; c < static_cast<int>(cs.size()); ++c) {
      const Candidate& cd = cs[c];
      if (used[cd.beacon]) continue;
      Node nn = node;
      nn.a += cd.a;
      for (int r = 0; r < 3; ++r) nn.g[r] += cd.g[r];
      for (int r = 0; r < 9; ++r) nn.Lam[r] += cd.L[r];
      nn.dof += cd.dof;
      const double Dn = joint_nis(nn);
      if (!(Dn <= gate->threshold(nn.dof))) continue;
      used[cd.beacon] = 1;
      current[i] = c;
      dfs(k + 1, pairs + 1, nn, Dn);
      current[i] = -1;
      used[cd.beacon] = 0;
      if (exhausted) return;
    }
    dfs(k + 1, pairs, node, D);  // observation i unpaired
  }
};
}  // namespace

AssociationResult associate_jcbb(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                 const Pose2& T_map_base, const Cov3& P, const Pose2& T_base_laser,
                                 const AssociateOptions& options) {
  if (n_obs < 0 || n_b < 0) throw std::invalid_argument("associate: counts must be >= 0");
  if ((n_obs > 0 && !obs) || (n_b > 0 && !beacons)) throw std::invalid_argument("associate: null buffer");
  if (!std::isfinite(T_map_base.x) || !std::isfinite(T_map_base.y) || !std::isfinite(T_map_base.theta))
    throw std::invalid_argument("associate: prior pose T_map_base must be finite");
  if (!std::isfinite(T_base_laser.x) || !std::isfinite(T_base_laser.y) || !std::isfinite(T_base_laser.theta))
    throw std::invalid_argument("associate: T_base_laser must be finite");
  if (!is_valid_covariance(P)) throw std::invalid_argument("associate: prior covariance must be finite, symmetric, PSD");
  if (options.max_nodes < 1) throw std::invalid_argument("associate: max_nodes must be >= 1");
  if (options.max_passes < 1) throw std::invalid_argument("associate: max_passes must be >= 1");
  ChiSquareGate gate(options.gate_chi2);

  AssociationResult res;
  res.beacon.assign(n_obs, -1);
  res.nis.assign(n_obs, kNaN);
  if (n_obs == 0 || n_b == 0) return res;

  // Prior information P^-1 (P regularised so that a zero covariance, a perfectly known pose, works).
  double Preg[9], Pinv[9];
  std::copy(P.m, P.m + 9, Preg);
  const double eps = 1e-12 * (P(0, 0) + P(1, 1) + P(2, 2)) + 1e-14;
  Preg[0] += eps; Preg[4] += eps; Preg[8] += eps;
  if (!smallmat::inv3_sym(Preg, Pinv)) throw std::invalid_argument("associate: prior covariance is singular");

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

    std::vector<std::vector<Candidate>> cands(n_obs);
    for (int i = 0; i < n_obs; ++i) {
      for (int j = 0; j < n_b; ++j) {
        const Vec2 c{beacons[j].x, beacons[j].y};
        LinearizedObservation L;
        if (linearize_observation(obs[i], c, x_ref, T_base_laser, &L) != ObsStatus::used) continue;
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
        if (!(cd.nis <= gate.threshold(cd.dof))) continue;
        cands[i].push_back(cd);
      }
      std::sort(cands[i].begin(), cands[i].end(),
                [](const Candidate& x, const Candidate& y) { return x.nis < y.nis; });
    }

    Search s;
    s.cands = &cands;
    for (int i = 0; i < n_obs; ++i)
      if (!cands[i].empty()) s.order.push_back(i);
    std::stable_sort(s.order.begin(), s.order.end(),
                     [&](int x, int y) { return cands[x].size() < cands[y].size(); });
    s.used.assign(n_b, 0);
    s.current.assign(n_obs, -1);
    s.best = s.current;
    s.max_nodes = std::max(1L, options.max_nodes - total_nodes);
    s.gate = &gate;
    s.dfs(0, 0, root, 0.0);
    total_nodes += s.nodes;

    AssociationResult cur;
    cur.beacon.assign(n_obs, -1);
    cur.nis.assign(n_obs, kNaN);
    cur.budget_exhausted = s.exhausted;
    if (s.best_pairs > 0) {
      cur.n_paired = s.best_pairs;
      cur.joint_nis = s.best_nis;
      cur.dof = s.best_dof;
      for (int i = 0; i < n_obs; ++i)
        if (s.best[i] >= 0) {
          cur.beacon[i] = cands[i][s.best[i]].beacon;
          cur.nis[i] = cands[i][s.best[i]].nis;
        }
    }
    const bool same = have_best && cur.beacon == best_res.beacon;
    if (!have_best || cur.n_paired > best_res.n_paired ||
        (cur.n_paired == best_res.n_paired && cur.joint_nis < best_res.joint_nis) || same) {
      best_res = cur;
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

std::vector<int> associate_gated(const Observation* obs, int n_obs, const Beacon* beacons, int n_b,
                                 const Pose2& T_map_base, const Cov3& P, const Pose2& T_base_laser,
                                 double gate_chi2) {
  AssociateOptions opt;
  opt.gate_chi2 = gate_chi2;
  return associate_jcbb(obs, n_obs, beacons, n_b, T_map_base, P, T_base_laser, opt).beacon;
}

}  // namespace beaconloc
