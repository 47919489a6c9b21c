// The tracker's per-scan maths of its common path (see tracker_step.hpp).
#include "beaconloc/tracker_step.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <stdexcept>

#include "beaconloc/associate.hpp"
#include "beaconloc/deskew.hpp"

namespace beaconloc {

namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
}  // namespace

void deskew_detections(const double* ranges, const double* intensities, int n, double angle_min,
                       double angle_increment, const Pose2* rel_rays, const Pose2& T_base_laser,
                       const DetectorConfig& config, const int* first_ray, const int* last_ray, const Pose2* rel_obs,
                       Observation* obs, int k, const DeskewErrorModel& model, double shared[2]) {
  if (k < 0) throw std::invalid_argument("deskew_detections: k must be >= 0");
  if (k > 0 && (!first_ray || !last_ray || !rel_obs || !obs)) throw std::invalid_argument("deskew_detections: null buffer");
  if (!(model.wheel_base > 0)) throw std::invalid_argument("deskew_detections: the wheel base must be > 0");
  const double b = model.wheel_base, hb = 0.5 * b, b2 = b * b, s = model.systematic;
  double sum_t = 0.0, sum_th = 0.0;
  for (int j = 0; j < k; ++j) {
    Observation& o = obs[j];
    deskew_observation(&o, rel_obs[j], T_base_laser);  // false: o untouched (the row as detected)
    if (rel_rays) {
      Observation r;
      if (refit_deskewed(ranges, intensities, n, angle_min, angle_increment, rel_rays, T_base_laser, config,
                         first_ray[j], last_ray[j], &r)) {
        o.range = r.range;
        o.bearing = r.bearing;
        o.var_range = r.var_range;
        o.cov_range_bearing = r.cov_range_bearing;
        o.var_bearing = r.var_bearing;
      }
    }
    const Pose2& p = rel_obs[j];
    const double dist = std::hypot(p.x, p.y);
    const double dl = std::fabs(dist - hb * p.theta), dr = std::fabs(dist + hb * p.theta);
    const double slip = model.k_left * dl + model.k_right * dr;
    const double st = s * p.theta, sd = s * dist;
    const double var_th = slip / b2 + st * st;
    const double var_t = 0.25 * slip + sd * sd;
    const double r = std::max(o.range, 0.05);  // NaN stays NaN, as numpy.maximum
    o.var_bearing += var_th + var_t / (r * r);
    o.var_range += var_t;
    sum_t += var_t;
    sum_th += var_th;
  }
  shared[0] = k > 0 ? sum_t / k : 0.0;
  shared[1] = k > 0 ? sum_th / k : 0.0;
}

bool gain_against(const Cov3& P, const Cov3& Q, double A[9]) {
  // X = (P + Q)^-1 P by LU with partial pivoting; A = X^T = P (P + Q)^-1 (both symmetric)
  double M[3][3], X[3][3];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      M[i][j] = P(i, j) + Q(i, j);
      X[i][j] = P(i, j);
    }
  for (int c = 0; c < 3; ++c) {
    int piv = c;
    for (int r = c + 1; r < 3; ++r)
      if (std::fabs(M[r][c]) > std::fabs(M[piv][c])) piv = r;
    if (M[piv][c] == 0.0) return false;
    if (piv != c)
      for (int j = 0; j < 3; ++j) {
        std::swap(M[c][j], M[piv][j]);
        std::swap(X[c][j], X[piv][j]);
      }
    for (int r = c + 1; r < 3; ++r) {
      const double f = M[r][c] / M[c][c];
      for (int j = c; j < 3; ++j) M[r][j] -= f * M[c][j];
      for (int j = 0; j < 3; ++j) X[r][j] -= f * X[c][j];
    }
  }
  for (int c = 2; c >= 0; --c)
    for (int j = 0; j < 3; ++j) {
      double v = X[c][j];
      for (int r = c + 1; r < 3; ++r) v -= M[c][r] * X[r][j];
      X[c][j] = v / M[c][c];
    }
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) A[3 * i + j] = X[j][i];
  return true;
}

bool condition_on_shared(Ekf& ekf, const Pose2& x, const Cov3& P, const Cov3& Q) {
  double A[9];
  if (!gain_against(P, Q, A)) return false;
  const Pose2 y = ekf.pose();
  const Cov3 Py = ekf.cov();
  const double e[3] = {y.x - x.x, y.y - x.y, wrap_half_open(y.theta - x.theta)};
  double xp[3] = {x.x, x.y, x.theta};
  for (int i = 0; i < 3; ++i) xp[i] += A[3 * i] * e[0] + A[3 * i + 1] * e[1] + A[3 * i + 2] * e[2];
  xp[2] = wrap_half_open(xp[2]);
  double AP[9], APy[9], Pp[9];
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      AP[3 * i + j] = A[3 * i] * P(0, j) + A[3 * i + 1] * P(1, j) + A[3 * i + 2] * P(2, j);
      APy[3 * i + j] = A[3 * i] * Py(0, j) + A[3 * i + 1] * Py(1, j) + A[3 * i + 2] * Py(2, j);
    }
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      const double APyAt = APy[3 * i] * A[3 * j] + APy[3 * i + 1] * A[3 * j + 1] + APy[3 * i + 2] * A[3 * j + 2];
      Pp[3 * i + j] = P(i, j) - AP[3 * i + j] + APyAt;
    }
  Cov3 out;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) out(i, j) = 0.5 * (Pp[3 * i + j] + Pp[3 * j + i]);
  ekf.reset({xp[0], xp[1], xp[2]}, out);
  return true;
}

int count_missed(const Pose2& T_map_base, const Pose2& T_base_laser, const Vec2* beacons, int n_beacons,
                 const ViewModel& view, const int* seen, int n_seen) {
  int count = 0;
  for (int j = 0; j < n_beacons; ++j) {
    const PredictedObservation p = predict_observation(T_map_base, T_base_laser, beacons[j]);
    bool vis = p.range >= view.range_lo && p.range <= view.range_hi;
    if (!view.full_circle) vis = vis && p.bearing >= view.bearing_lo && p.bearing <= view.bearing_hi;
    if (vis && std::find(seen, seen + n_seen, j) == seen + n_seen) ++count;
  }
  return count;
}

HypothesisScan step_hypothesis(Ekf& ekf, const Observation* obs, int n, const Vec2* beacons, int n_beacons,
                               const Pose2& T_base_laser, double gate_chi2, bool has_q, double qt, double qth,
                               bool check_contradiction, const ViewModel& view) {
  if (n < 1 || !obs) throw std::invalid_argument("step_hypothesis: needs at least one observation");
  HypothesisScan out;
  out.prior_x = ekf.pose();
  out.prior_P = ekf.cov();
  Cov3 Q;
  if (has_q) {
    Q(0, 0) = qt;
    Q(1, 1) = qt;
    Q(2, 2) = qth;
    Cov3 Pq = out.prior_P;
    for (int i = 0; i < 9; ++i) Pq.m[i] += Q.m[i];
    ekf.reset(out.prior_x, Pq);
  }
  std::vector<Beacon> b(n_beacons);
  for (int j = 0; j < n_beacons; ++j) b[j] = {j, beacons[j].x, beacons[j].y, 0.0};
  AssociateOptions opt;
  opt.gate_chi2 = gate_chi2;
  opt.max_nodes = 200000;
  opt.max_passes = 4;
  const AssociationResult a =
      associate_jcbb(obs, n, b.data(), n_beacons, ekf.pose(), ekf.cov(), T_base_laser, opt);
  out.beacon = a.beacon;
  for (int i = 0; i < n; ++i) out.n_paired += a.beacon[i] >= 0;
  if (check_contradiction && n - out.n_paired >= 3 && n - out.n_paired > out.n_paired) {
    out.contradicted = true;
    return out;
  }
  out.landmarks.assign(n, Vec2{kNaN, kNaN});
  for (int i = 0; i < n; ++i)
    if (a.beacon[i] >= 0) out.landmarks[i] = beacons[a.beacon[i]];
  out.nis.assign(n, 0.0);
  out.status.assign(n, ObsStatus::invalid);
  out.n_used = ekf.update(obs, out.landmarks.data(), n, T_base_laser, gate_chi2, out.nis.data(), out.status.data());
  if (has_q) condition_on_shared(ekf, out.prior_x, out.prior_P, Q);
  std::vector<int> seen;
  for (int i = 0; i < n; ++i)
    if (out.status[i] == ObsStatus::used) {
      if (!std::isnan(out.nis[i])) out.used_nis_sum += out.nis[i];
      if (a.beacon[i] >= 0) seen.push_back(a.beacon[i]);
    }
  out.n_missed = count_missed(ekf.pose(), T_base_laser, beacons, n_beacons, view, seen.data(),
                              static_cast<int>(seen.size()));
  return out;
}

namespace {
/// The constant-curvature increment (dx, dy, dtheta) of arc length d turning by dth.
Pose2 arc(double d, double dth) {
  const double h = 0.5 * dth;
  const double chord = d * (std::fabs(h) > 1e-9 ? std::sin(h) / h : 1.0);
  return {chord * std::cos(h), chord * std::sin(h), dth};
}

/// x <- x c (c in the robot frame; none: no move) and P <- F P F^T + qd g1 g1^T + qt g2 g2^T with
/// F = I + u e_3^T, u = (-dy, dx, 0), (dx, dy) = R(theta) (cx, cy) (the heading is not wrapped here).
void move_and_inflate(Ekf& e, const Pose2* c, const double g1[3], double qd, const double g2[3], double qt) {
  Pose2 x = e.pose();
  const Cov3& P = e.cov();
  double ux = 0.0, uy = 0.0;
  if (c) {
    const double ct = std::cos(x.theta), st = std::sin(x.theta);
    const double dx = ct * c->x - st * c->y, dy = st * c->x + ct * c->y;
    x = {x.x + dx, x.y + dy, x.theta + c->theta};
    ux = -dy;
    uy = dx;
  }
  const double p3[3] = {P(0, 2), P(1, 2), P(2, 2)};
  const double u[3] = {ux, uy, 0.0};
  Cov3 out;
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j)
      out(i, j) = P(i, j) + u[i] * p3[j] + p3[i] * u[j] + p3[2] * u[i] * u[j] + qd * g1[i] * g1[j] +
                  qt * g2[i] * g2[j];
  e.reset(x, out);
}
}  // namespace

int predict_interval(Ekf* const* ekfs, int n_ekfs, const double* t, const double* x, const double* y,
                     const double* th, int m, double t0, double t1, const IntervalModel& model, Pose2* odom_t1,
                     bool* have_odom) {
  if (m < 2) throw std::invalid_argument("predict_interval: the odometry track needs at least two samples");
  if (n_ekfs < 0 || (n_ekfs > 0 && !ekfs) || !odom_t1 || !have_odom)
    throw std::invalid_argument("predict_interval: null buffer");
  *have_odom = false;
  std::vector<double> th0(n_ekfs);
  for (int i = 0; i < n_ekfs; ++i) th0[i] = ekfs[i]->pose().theta;
  SegmentModel sm = model.segments;
  sm.systematic = 0.0;
  std::vector<OdometrySegment> seg;
  odometry_segments(t, x, y, th, m, t0, t1, seg);
  int jumps = 0;
  for (int i = 0; i < n_ekfs; ++i) {
    const int j = predict_segments(*ekfs[i], seg.data(), static_cast<int>(seg.size()), sm);
    if (i == 0) jumps = j;
  }
  const double s = model.systematic, kd = model.k_d, kt = model.k_th;
  const bool scaled = kd != 1.0 || kt != 1.0;
  if (!(s > 0 || scaled || model.var_k_d > 0 || model.var_k_th > 0)) return jumps;
  // Q_sys on the whole interval's arc: a scale error is the same on every segment
  const double q[2] = {t0, t1};
  Pose2 p[2];
  interpolate_pose_track(t, x, y, th, m, q, 2, p);
  *odom_t1 = p[1];
  *have_odom = true;
  const double c0 = std::cos(p[0].theta), s0 = std::sin(p[0].theta);
  const double ex = p[1].x - p[0].x, ey = p[1].y - p[0].y;
  const double rx = c0 * ex + s0 * ey, ry = -s0 * ex + c0 * ey;
  double dth = p[1].theta - p[0].theta;
  double half = 0.5 * dth;
  const double chord = std::hypot(rx, ry);
  double d = std::copysign(chord * (std::fabs(half) > 1e-9 ? half / std::sin(half) : 1.0), rx);
  if (!(std::isfinite(d) && chord / (t1 - t0) <= sm.max_speed && std::fabs(dth) / (t1 - t0) <= sm.max_omega))
    return jumps;
  Pose2 c;
  if (scaled) {  // the learned scale: move each filter by arc(d, dth)^-1 arc(k_d d, k_th dth)
    const Pose2 a = arc(d, dth), b = arc(kd * d, kt * dth);
    const double ca = std::cos(a.theta), sa = std::sin(a.theta);
    const double bx = b.x - a.x, by = b.y - a.y;
    c = {ca * bx + sa * by, -sa * bx + ca * by, b.theta - a.theta};
    half = 0.5 * kt * dth;
    d = kd * d;
    dth = kt * dth;
  }
  const double s2 = s * s;
  const double qd = (s2 + model.var_k_d) * d * d, qt = (s2 + model.var_k_th) * dth * dth;
  for (int i = 0; i < n_ekfs; ++i) {
    // G = d(pose)/d(d, dth) at the arc's mid heading (th0: the heading before the move)
    const double ca = std::cos(th0[i] + half), sa = std::sin(th0[i] + half);
    const double g1[3] = {ca, sa, 0.0}, g2[3] = {-0.5 * d * sa, 0.5 * d * ca, 1.0};
    move_and_inflate(*ekfs[i], scaled ? &c : nullptr, g1, qd, g2, qt);
  }
  return jumps;
}

}  // namespace beaconloc
