// EKF on T_map_base (see ekf.hpp for the model and its symbols).
#include "beaconloc/ekf.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "beaconloc/deskew.hpp"
#include "pose_prediction.hpp"
#include "small_mat.hpp"

namespace beaconloc {

namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

bool finite_pose(const Pose2& p) { return std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.theta); }
bool finite_vec(const Vec2& p) { return std::isfinite(p.x) && std::isfinite(p.y); }

void symmetrize(double* P) {
  for (int r = 0; r < 3; ++r)
    for (int c = r + 1; c < 3; ++c) {
      const double v = 0.5 * (P[3 * r + c] + P[3 * c + r]);
      P[3 * r + c] = P[3 * c + r] = v;
    }
}

/// The innovation covariance S = H P H^T + R and NIS = nu^T S^-1 nu; false if S is not PD.
bool nis_of(const LinearizedObservation& L, const double* P, double* nis_out) {
  double S[2][2] = {{0, 0}, {0, 0}};
  for (int a = 0; a < L.m; ++a)
    for (int b = 0; b < L.m; ++b) {
      double s = L.R[a][b];
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 3; ++j) s += L.H[a][i] * P[3 * i + j] * L.H[b][j];
      S[a][b] = s;
    }
  if (L.m == 1) {
    if (!(S[0][0] > 0)) return false;
    *nis_out = L.nu[0] * L.nu[0] / S[0][0];
    return std::isfinite(*nis_out);
  }
  const double det = S[0][0] * S[1][1] - S[0][1] * S[1][0];
  if (!(S[0][0] > 0) || !(det > 0)) return false;
  *nis_out = (S[1][1] * L.nu[0] * L.nu[0] - (S[0][1] + S[1][0]) * L.nu[0] * L.nu[1] + S[0][0] * L.nu[1] * L.nu[1]) / det;
  return std::isfinite(*nis_out);
}

/// One Kalman step with the linearisation fixed at the prior: state offset dx (from the prior), P in place.
/// nu_eff = nu0 - H dx;  K = P H^T S^-1;  dx += K nu_eff;  P = (I - K H) P (I - K H)^T + K R K^T.
bool kalman_step(const LinearizedObservation& L, double dx[3], double P[9]) {
  const int m = L.m;
  double PHt[3][2] = {{0, 0}, {0, 0}, {0, 0}};
  for (int i = 0; i < 3; ++i)
    for (int a = 0; a < m; ++a)
      PHt[i][a] = P[3 * i + 0] * L.H[a][0] + P[3 * i + 1] * L.H[a][1] + P[3 * i + 2] * L.H[a][2];
  double S[2][2] = {{0, 0}, {0, 0}};
  for (int a = 0; a < m; ++a)
    for (int b = 0; b < m; ++b)
      S[a][b] = L.R[a][b] + L.H[a][0] * PHt[0][b] + L.H[a][1] * PHt[1][b] + L.H[a][2] * PHt[2][b];
  double Si[2][2] = {{0, 0}, {0, 0}};
  if (m == 1) {
    if (!(S[0][0] > 0)) return false;
    Si[0][0] = 1.0 / S[0][0];
  } else {
    const double s01 = 0.5 * (S[0][1] + S[1][0]);
    const double det = S[0][0] * S[1][1] - s01 * s01;
    if (!(S[0][0] > 0) || !(det > 0)) return false;
    Si[0][0] = S[1][1] / det;
    Si[1][1] = S[0][0] / det;
    Si[0][1] = Si[1][0] = -s01 / det;
  }
  double K[3][2] = {{0, 0}, {0, 0}, {0, 0}};
  for (int i = 0; i < 3; ++i)
    for (int a = 0; a < 2; ++a) K[i][a] = PHt[i][0] * Si[0][a] + PHt[i][1] * Si[1][a];  // zero-padded for m = 1
  double nu[2];
  for (int a = 0; a < m; ++a) nu[a] = L.nu[a] - (L.H[a][0] * dx[0] + L.H[a][1] * dx[1] + L.H[a][2] * dx[2]);
  for (int i = 0; i < 3; ++i)
    for (int a = 0; a < m; ++a) dx[i] += K[i][a] * nu[a];
  // Joseph form.
  double A[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double v = (i == j) ? 1.0 : 0.0;
      for (int a = 0; a < m; ++a) v -= K[i][a] * L.H[a][j];
      A[3 * i + j] = v;
    }
  double AP[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      AP[3 * i + j] = A[3 * i] * P[j] + A[3 * i + 1] * P[3 + j] + A[3 * i + 2] * P[6 + j];
  double Pn[9];
  for (int i = 0; i < 3; ++i)
    for (int j = i; j < 3; ++j) {
      double v = AP[3 * i] * A[3 * j] + AP[3 * i + 1] * A[3 * j + 1] + AP[3 * i + 2] * A[3 * j + 2];
      for (int a = 0; a < m; ++a)
        for (int b = 0; b < m; ++b) v += K[i][a] * L.R[a][b] * K[j][b];
      Pn[3 * i + j] = Pn[3 * j + i] = v;
    }
  std::copy(Pn, Pn + 9, P);
  return true;
}
}  // namespace

PredictedObservation predict_observation(const Pose2& T_map_base, const Pose2& T_base_laser, const Vec2& c_map) {
  PredictedObservation p;
  detail::PosePrediction(T_map_base, T_base_laser).predict(c_map, p);
  return p;
}

ObsStatus linearize_observation(const Observation& o, const Vec2& c_map, const Pose2& x0, const Pose2& T_base_laser,
                                LinearizedObservation* L) {
  if (!finite_vec(c_map)) return ObsStatus::unassociated;
  const bool has_r = !std::isnan(o.range), has_b = !std::isnan(o.bearing);
  if (!has_r && !has_b) return ObsStatus::invalid;
  if (has_r && !(std::isfinite(o.range) && o.range > 0 && std::isfinite(o.var_range) && o.var_range > 0))
    return ObsStatus::invalid;
  if (has_b && !(std::isfinite(o.bearing) && std::isfinite(o.var_bearing) && o.var_bearing > 0))
    return ObsStatus::invalid;
  if (has_r && has_b &&
      !(std::isfinite(o.cov_range_bearing) && o.var_range * o.var_bearing - o.cov_range_bearing * o.cov_range_bearing > 0))
    return ObsStatus::invalid;
  const PredictedObservation p = predict_observation(x0, T_base_laser, c_map);
  if (!(p.range > 1e-9) || !std::isfinite(p.range)) return ObsStatus::invalid;
  int m = 0;
  if (has_r) {
    L->nu[m] = o.range - p.range;
    std::copy(p.H_range, p.H_range + 3, L->H[m]);
    ++m;
  }
  if (has_b) {
    L->nu[m] = wrap_angle(o.bearing - p.bearing);
    std::copy(p.H_bearing, p.H_bearing + 3, L->H[m]);
    ++m;
  }
  L->m = m;
  if (m == 2) {
    L->R[0][0] = o.var_range;
    L->R[0][1] = L->R[1][0] = o.cov_range_bearing;
    L->R[1][1] = o.var_bearing;
  } else {
    L->R[0][0] = has_r ? o.var_range : o.var_bearing;
  }
  return ObsStatus::used;
}

double chi2_survival(int dof, double x) {
  if (dof < 1) throw std::invalid_argument("chi2_survival: dof must be >= 1");
  if (std::isnan(x)) return kNaN;
  if (x <= 0) return 1.0;
  if (std::isinf(x)) return 0.0;
  const double h = 0.5 * x;
  double Q, t;
  int k;
  if (dof % 2 == 1) {
    Q = std::erfc(std::sqrt(h));
    t = std::sqrt(h) * std::exp(-h) * 2.0 / std::sqrt(kPi);
    k = 1;
  } else {
    Q = std::exp(-h);
    t = h * std::exp(-h);
    k = 2;
  }
  // Q(k + 2) = Q(k) + h^(k/2) e^-h / Gamma(k/2 + 1);  t_(k+2) = t_k h / (k/2 + 1).
  while (k < dof) {
    Q += t;
    t *= h / (0.5 * k + 1.0);
    k += 2;
  }
  return std::min(Q, 1.0);
}

double chi2_quantile_upper(int dof, double tail) {
  if (dof < 1) throw std::invalid_argument("chi2_quantile_upper: dof must be >= 1");
  if (!(tail > 0 && tail < 1)) throw std::invalid_argument("chi2_quantile_upper: tail must be in (0, 1)");
  double lo = 0.0, hi = std::max(2.0 * dof, 4.0);
  while (chi2_survival(dof, hi) > tail) {
    lo = hi;
    hi *= 2.0;
    if (hi > 1e7) return hi;
  }
  const double log_tail = std::log(tail);
  const double half = 0.5 * dof;
  double x = 0.5 * (lo + hi);
  for (int it = 0; it < 200; ++it) {
    const double q = chi2_survival(dof, x);
    if (q > tail) lo = x; else hi = x;
    if (q <= 0) { x = 0.5 * (lo + hi); continue; }
    const double g = std::log(q) - log_tail;
    if (std::fabs(g) < 1e-13 || hi - lo < 1e-13 * hi) break;
    // Newton on log Q: d log Q / dx = -pdf / Q.
    const double log_pdf = (half - 1.0) * std::log(0.5 * x) - 0.5 * x - std::log(2.0) - std::lgamma(half);
    double xn = x + g * q / std::exp(log_pdf);
    if (!(xn > lo && xn < hi)) xn = 0.5 * (lo + hi);
    x = xn;
  }
  return x;
}

ChiSquareGate::ChiSquareGate(double gate_chi2_2dof) : gate2_(gate_chi2_2dof) {
  if (std::isnan(gate_chi2_2dof) || !(gate_chi2_2dof > 0))
    throw std::invalid_argument("gate_chi2 must be > 0 (a chi-square threshold for 2 dof, e.g. 9.21), or +inf");
  tail_ = std::exp(-0.5 * gate_chi2_2dof);
}

double ChiSquareGate::threshold(int dof) {
  if (dof < 1) throw std::invalid_argument("ChiSquareGate::threshold: dof must be >= 1");
  if (dof == 2 || std::isinf(gate2_)) return gate2_;
  // Beyond ~1e-130 tail the gate is no gate at all: use the 2-dof value for every dof.
  if (gate2_ > 600.0) return gate2_;
  if (static_cast<int>(cache_.size()) <= dof) cache_.resize(dof + 1, kNaN);
  if (std::isnan(cache_[dof])) cache_[dof] = chi2_quantile_upper(dof, tail_);
  return cache_[dof];
}

bool is_valid_covariance(const Cov3& P) {
  for (double v : P.m)
    if (!std::isfinite(v)) return false;
  for (int r = 0; r < 3; ++r) {
    if (P(r, r) < 0) return false;
    for (int c = r + 1; c < 3; ++c)
      if (std::fabs(P(r, c) - P(c, r)) > 1e-9 * (std::fabs(P(r, r)) + std::fabs(P(c, c))) + 1e-300) return false;
  }
  const double tr = P(0, 0) + P(1, 1) + P(2, 2);
  double A[9];
  std::copy(P.m, P.m + 9, A);
  const double eps = 1e-9 * tr + 1e-300;
  A[0] += eps; A[4] += eps; A[8] += eps;
  const double b[3] = {0, 0, 0};
  double x[3];
  return smallmat::solve3_spd(A, b, x);
}

Ekf::Ekf(const Pose2& x0, const Cov3& P0) { reset(x0, P0); }

void Ekf::reset(const Pose2& x0, const Cov3& P0) {
  if (!finite_pose(x0)) throw std::invalid_argument("Ekf: initial pose must be finite");
  if (!is_valid_covariance(P0)) throw std::invalid_argument("Ekf: initial covariance must be finite, symmetric, PSD");
  x_ = {x0.x, x0.y, wrap_angle(x0.theta)};
  P_ = P0;
  symmetrize(P_.m);
}

void Ekf::propagate(const Pose2& x_new, const double F[9], const double G[6], double q0, double q1) {
  const double* P = P_.m;
  double FP[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      FP[3 * i + j] = F[3 * i] * P[j] + F[3 * i + 1] * P[3 + j] + F[3 * i + 2] * P[6 + j];
  double Pn[9];
  for (int i = 0; i < 3; ++i)
    for (int j = i; j < 3; ++j) {
      const double v = FP[3 * i] * F[3 * j] + FP[3 * i + 1] * F[3 * j + 1] + FP[3 * i + 2] * F[3 * j + 2] +
                       G[2 * i] * q0 * G[2 * j] + G[2 * i + 1] * q1 * G[2 * j + 1];
      Pn[3 * i + j] = Pn[3 * j + i] = v;
    }
  for (double v : Pn)
    if (!std::isfinite(v)) return;  // cannot happen with finite inputs; keep the old state if it did
  if (!finite_pose(x_new)) return;
  std::copy(Pn, Pn + 9, P_.m);
  x_ = x_new;
}

bool Ekf::predict_arcs(double d_l, double d_r, double wheel_base, const OdometryNoise& noise) {
  if (!(wheel_base > 0) || !std::isfinite(wheel_base))
    throw std::invalid_argument("predict_arcs: wheel_base must be finite and > 0");
  if (!(noise.k_left >= 0 && noise.k_right >= 0 && noise.var_floor >= 0) || !std::isfinite(noise.k_left) ||
      !std::isfinite(noise.k_right) || !std::isfinite(noise.var_floor))
    throw std::invalid_argument("predict_arcs: odometry noise must be finite and >= 0");
  if (!std::isfinite(d_l) || !std::isfinite(d_r)) return false;
  double F[9], G[6];
  integrate_arcs_jacobians(x_, d_l, d_r, wheel_base, F, G);
  const Pose2 xn = integrate_arcs(x_, d_l, d_r, wheel_base);
  propagate(xn, F, G, noise.k_left * std::fabs(d_l) + noise.var_floor, noise.k_right * std::fabs(d_r) + noise.var_floor);
  return true;
}

bool Ekf::predict_velocity(double v, double omega, double dt, const VelocityNoise& noise) {
  if (!(noise.sigma_v >= 0 && noise.sigma_omega >= 0) || !std::isfinite(noise.sigma_v) ||
      !std::isfinite(noise.sigma_omega))
    throw std::invalid_argument("predict_velocity: velocity noise must be finite and >= 0");
  if (!std::isfinite(v) || !std::isfinite(omega) || !std::isfinite(dt) || dt < 0) return false;
  double F[9], G[6];
  integrate_velocity_jacobians(x_, v, omega, dt, F, G);
  const Pose2 xn = integrate_velocity(x_, v, omega, dt);
  propagate(xn, F, G, noise.sigma_v * noise.sigma_v * dt, noise.sigma_omega * noise.sigma_omega * dt);
  return true;
}

UpdateResult Ekf::update(const Observation* obs, const Vec2* landmarks, int n, const Pose2& T_base_laser,
                         double gate_chi2) {
  UpdateResult res;
  res.nis.assign(std::max(n, 0), kNaN);
  res.status.assign(std::max(n, 0), ObsStatus::invalid);
  res.n_used = update(obs, landmarks, n, T_base_laser, gate_chi2, res.nis.data(), res.status.data());
  for (ObsStatus s : res.status) {
    if (s == ObsStatus::gated) ++res.n_rejected;
    else if (s == ObsStatus::invalid) ++res.n_invalid;
    else if (s == ObsStatus::unassociated) ++res.n_unassociated;
  }
  return res;
}

int Ekf::update(const Observation* obs, const Vec2* landmarks, int n, const Pose2& T_base_laser, double gate_chi2,
                double* nis, ObsStatus* status) {
  if (n < 0) throw std::invalid_argument("Ekf::update: n must be >= 0");
  if (n > 0 && (!obs || !landmarks || !nis || !status)) throw std::invalid_argument("Ekf::update: null buffer");
  if (!finite_pose(T_base_laser)) throw std::invalid_argument("Ekf::update: T_base_laser must be finite");
  if (!(gate_chi2 == gate_.gate_2dof())) gate_ = ChiSquareGate(gate_chi2);
  const Pose2 x0 = x_;
  std::array<LinearizedObservation, 32> small;
  std::vector<LinearizedObservation> big;
  LinearizedObservation* lin = small.data();
  if (n > static_cast<int>(small.size())) {
    big.resize(n);
    lin = big.data();
  }
  int n_used = 0;
  for (int i = 0; i < n; ++i) {
    nis[i] = kNaN;
    LinearizedObservation& L = lin[n_used];
    status[i] = linearize_observation(obs[i], landmarks[i], x0, T_base_laser, &L);
    if (status[i] != ObsStatus::used) continue;
    double d2;
    if (!nis_of(L, P_.m, &d2)) {
      status[i] = ObsStatus::invalid;
      continue;
    }
    nis[i] = d2;
    if (d2 > gate_.threshold(L.m)) {
      status[i] = ObsStatus::gated;
      continue;
    }
    ++n_used;
  }
  if (n_used == 0) return 0;
  double dx[3] = {0, 0, 0};
  double P[9];
  std::copy(P_.m, P_.m + 9, P);
  bool ok = true;
  for (int k = 0; k < n_used && ok; ++k) ok = kalman_step(lin[k], dx, P);
  const Pose2 xn{x0.x + dx[0], x0.y + dx[1], wrap_angle(x0.theta + dx[2])};
  for (double v : P) ok = ok && std::isfinite(v);
  Cov3 Pc;
  std::copy(P, P + 9, Pc.m);
  ok = ok && finite_pose(xn) && is_valid_covariance(Pc);  // PSD up to rounding (1e-9 of the trace)
  if (!ok) {  // numerically impossible update: keep the prior, report the observations as unusable
    for (int i = 0; i < n; ++i)
      if (status[i] == ObsStatus::used) status[i] = ObsStatus::invalid;
    return 0;
  }
  x_ = xn;
  std::copy(P, P + 9, P_.m);
  return n_used;
}

// ----------------------------------------------------------------------------- the tracker's prediction

void odometry_segments(const double* t, const double* x, const double* y, const double* th, int m, double t0,
                       double t1, std::vector<OdometrySegment>& out) {
  if (m < 2 || !t || !x || !y || !th) throw std::invalid_argument("odometry_segments: need >= 2 odometry samples");
  // knots: t0, the samples with t0 < t_j <= t1, t1; a knot not after its predecessor is dropped
  const int i0 = static_cast<int>(std::upper_bound(t, t + m, t0) - t);
  const int i1 = static_cast<int>(std::upper_bound(t, t + m, t1) - t);
  std::vector<double> raw;
  raw.reserve(static_cast<size_t>(std::max(i1 - i0, 0)) + 2);
  raw.push_back(t0);
  for (int j = i0; j < i1; ++j) raw.push_back(t[j]);
  raw.push_back(t1);
  std::vector<double> knots;
  knots.reserve(raw.size());
  for (size_t i = 0; i < raw.size(); ++i)
    if (i == 0 || raw[i] - raw[i - 1] > 0) knots.push_back(raw[i]);
  if (knots.size() < 2) return;
  std::vector<Pose2> P(knots.size());
  interpolate_pose_track(t, x, y, th, m, knots.data(), static_cast<int>(knots.size()), P.data());
  for (size_t i = 0; i + 1 < knots.size(); ++i) {
    const Pose2& a = P[i];
    const Pose2& b = P[i + 1];
    const double c = std::cos(a.theta), s = std::sin(a.theta);
    const double dx = b.x - a.x, dy = b.y - a.y;
    OdometrySegment seg;
    seg.dt = knots[i + 1] - knots[i];
    seg.dx = c * dx + s * dy;
    seg.dy = -s * dx + c * dy;
    seg.dtheta = b.theta - a.theta;
    const double mid = 0.5 * (knots[i] + knots[i + 1]);
    int j = static_cast<int>(std::upper_bound(t, t + m, mid) - t);
    j = std::min(std::max(j, 1), m - 1);
    seg.spacing = t[j] - t[j - 1];
    out.push_back(seg);
  }
}

void add_random_walk(Ekf& ekf, double random_walk_position, double random_walk_heading, double dt) {
  Cov3 P = ekf.cov();
  const double qp = random_walk_position * random_walk_position * dt;
  P.m[0] += qp;
  P.m[4] += qp;
  P.m[8] += random_walk_heading * random_walk_heading * dt;
  ekf.reset(ekf.pose(), P);
}

int predict_segments(Ekf& ekf, const OdometrySegment* segments, int k, const SegmentModel& md) {
  if (k < 0 || (k > 0 && !segments)) throw std::invalid_argument("predict_segments: bad segment buffer");
  const double vals[] = {md.systematic, md.random_walk_position, md.random_walk_heading};
  for (double v : vals)
    if (!(std::isfinite(v) && v >= 0)) throw std::invalid_argument("predict_segments: noise must be finite and >= 0");
  const double b = md.wheel_base, s = md.systematic;
  int jumps = 0;
  for (int i = 0; i < k; ++i) {
    const OdometrySegment& g = segments[i];
    const bool gap = g.spacing > md.max_gap;
    const double chord = std::hypot(g.dx, g.dy);
    if (chord / g.dt > md.max_speed || std::fabs(g.dtheta) / g.dt > md.max_omega) {
      ++jumps;
      add_random_walk(ekf, md.random_walk_position, md.random_walk_heading, g.dt);
      continue;
    }
    const double sgn = g.dx < 0 ? -1.0 : 1.0;
    const double half = 0.5 * g.dtheta;
    const double d = sgn * chord * (std::fabs(half) > 1e-9 ? half / std::sin(half) : 1.0);
    const double dl = d - 0.5 * g.dtheta * b, dr = d + 0.5 * g.dtheta * b;
    const double th = ekf.pose().theta;
    ekf.predict_arcs(dl, dr, b, md.wheel);  // false (non-finite arcs): the state is not moved
    if (s > 0 || gap) {
      const double a = th + half;
      const double ca = std::cos(a), sa = std::sin(a);
      const double qd = (s * d) * (s * d), qth = (s * g.dtheta) * (s * g.dtheta);
      const double g01 = -0.5 * d * sa, g11 = 0.5 * d * ca;
      double q[9] = {ca * ca * qd + g01 * g01 * qth, ca * sa * qd + g01 * g11 * qth, g01 * qth,
                     ca * sa * qd + g01 * g11 * qth, sa * sa * qd + g11 * g11 * qth, g11 * qth,
                     g01 * qth,                      g11 * qth,                      qth};
      if (gap) {
        const double qp = md.random_walk_position * md.random_walk_position * g.dt;
        q[0] += qp;
        q[4] += qp;
        q[8] += md.random_walk_heading * md.random_walk_heading * g.dt;
      }
      Cov3 P = ekf.cov();
      for (int e = 0; e < 9; ++e) P.m[e] += q[e];
      ekf.reset(ekf.pose(), P);
    }
  }
  return jumps;
}

}  // namespace beaconloc
