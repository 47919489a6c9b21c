// Scan deskew (see deskew.hpp).
#include "beaconloc/deskew.hpp"

#include <cmath>
#include <limits>
#include <stdexcept>
#include <vector>

namespace beaconloc {

namespace {
constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

bool finite_pose(const Pose2& p) { return std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.theta); }

/// One ray: p_i in laser(t_i) -> p in laser(stamp), with T_laserstamp_laserray precomputed.
inline void move_ray(double r, double a, const Pose2& T_ls_li, double* r_out, double* a_out) {
  if (!(std::isfinite(r) && r >= 0) || !std::isfinite(a) || !finite_pose(T_ls_li)) {
    *r_out = kNaN;
    *a_out = std::isfinite(a) ? a : kNaN;
    return;
  }
  const Vec2 p = T_ls_li.apply(Vec2{r * std::cos(a), r * std::sin(a)});
  *r_out = std::hypot(p.x, p.y);
  *a_out = std::atan2(p.y, p.x);
}
}  // namespace

Pose2 constant_velocity_pose(double v, double omega, double t) {
  const double th = omega * t;
  const double half = 0.5 * th;
  // chord = v t * sin(half) / half
  const double sinc = std::fabs(half) < 1e-6 ? 1.0 - half * half / 6.0 : std::sin(half) / half;
  const double chord = v * t * sinc;
  return {chord * std::cos(half), chord * std::sin(half), wrap_angle(th)};
}

void deskew_scan_poses(const double* ranges, const double* angles, int n, const Pose2* T_basestamp_baseray,
                       const Pose2& T_base_laser, double* out_ranges, double* out_angles) {
  if (n < 0) throw std::invalid_argument("deskew: n must be >= 0");
  if (n > 0 && (!ranges || !angles || !T_basestamp_baseray || !out_ranges || !out_angles))
    throw std::invalid_argument("deskew: null buffer");
  if (!finite_pose(T_base_laser)) throw std::invalid_argument("deskew: T_base_laser must be finite");
  const Pose2 T_laser_base = T_base_laser.inverse();
  for (int i = 0; i < n; ++i) {
    const Pose2& T = T_basestamp_baseray[i];
    const Pose2 T_ls_li = finite_pose(T) ? T_laser_base * T * T_base_laser : Pose2{kNaN, kNaN, kNaN};
    move_ray(ranges[i], angles[i], T_ls_li, &out_ranges[i], &out_angles[i]);
  }
}

void deskew_scan(const double* ranges, const double* angles, const double* times, int n, double v, double omega,
                 const Pose2& T_base_laser, double* out_ranges, double* out_angles) {
  if (n < 0) throw std::invalid_argument("deskew: n must be >= 0");
  if (n > 0 && (!ranges || !angles || !times || !out_ranges || !out_angles))
    throw std::invalid_argument("deskew: null buffer");
  if (!std::isfinite(v) || !std::isfinite(omega)) throw std::invalid_argument("deskew: v and omega must be finite");
  if (!finite_pose(T_base_laser)) throw std::invalid_argument("deskew: T_base_laser must be finite");
  const Pose2 T_laser_base = T_base_laser.inverse();
  for (int i = 0; i < n; ++i) {
    const Pose2 T = std::isfinite(times[i]) ? constant_velocity_pose(v, omega, times[i]) : Pose2{kNaN, kNaN, kNaN};
    const Pose2 T_ls_li = finite_pose(T) ? T_laser_base * T * T_base_laser : Pose2{kNaN, kNaN, kNaN};
    move_ray(ranges[i], angles[i], T_ls_li, &out_ranges[i], &out_angles[i]);
  }
}

bool deskew_observation(Observation* obs, const Pose2& T_basestamp_baseobs, const Pose2& T_base_laser) {
  if (!obs || !finite_pose(T_basestamp_baseobs) || !finite_pose(T_base_laser)) return false;
  Observation& o = *obs;
  if (!(std::isfinite(o.range) && o.range > 0 && std::isfinite(o.bearing))) return false;
  if (!std::isfinite(o.var_range) || !std::isfinite(o.var_bearing) || !std::isfinite(o.cov_range_bearing)) return false;
  const Pose2 T = T_base_laser.inverse() * T_basestamp_baseobs * T_base_laser;  // T_laserstamp_laserobs
  const double c = std::cos(o.bearing), s = std::sin(o.bearing), r = o.range;
  const Vec2 q = T.apply({r * c, r * s});
  const double r2 = std::hypot(q.x, q.y);
  if (!(r2 > 0)) return false;
  // d(q) / d(r, phi) = R(T.theta) [[c, -r s], [s, r c]];  d(r', phi') / dq = [[qx, qy] / r', [-qy, qx] / r'^2].
  const double ct = std::cos(T.theta), st = std::sin(T.theta);
  const double Jp[2][2] = {{ct * c - st * s, -r * (ct * s + st * c)}, {st * c + ct * s, r * (ct * c - st * s)}};
  const double Jq[2][2] = {{q.x / r2, q.y / r2}, {-q.y / (r2 * r2), q.x / (r2 * r2)}};
  double J[2][2];
  for (int a = 0; a < 2; ++a)
    for (int b = 0; b < 2; ++b) J[a][b] = Jq[a][0] * Jp[0][b] + Jq[a][1] * Jp[1][b];
  const double S[2][2] = {{o.var_range, o.cov_range_bearing}, {o.cov_range_bearing, o.var_bearing}};
  double Sn[2][2];
  for (int a = 0; a < 2; ++a)
    for (int b = 0; b < 2; ++b) {
      double v = 0;
      for (int i = 0; i < 2; ++i)
        for (int j = 0; j < 2; ++j) v += J[a][i] * S[i][j] * J[b][j];
      Sn[a][b] = v;
    }
  o.range = r2;
  o.bearing = std::atan2(q.y, q.x);
  o.var_range = Sn[0][0];
  o.cov_range_bearing = 0.5 * (Sn[0][1] + Sn[1][0]);
  o.var_bearing = Sn[1][1];
  o.time_offset = 0.0;
  return true;
}

double wrap_half_open(double a) {
  const double period = 2.0 * kPi;
  double m = std::fmod(a + kPi, period);
  if (m != 0.0) {
    if (m < 0.0) m += period;  // the divisor's sign, as Python / numpy
  } else {
    m = 0.0;  // +0.0 (copysign(0, period))
  }
  return m - kPi;
}

namespace {
/// numpy.interp of one component at q, j: the sample index with t[j] <= q < t[j + 1] (0 <= j < m - 1).
inline double interp_at(const double* t, const double* f, int j, double q) {
  const double slope = (f[j + 1] - f[j]) / (t[j + 1] - t[j]);
  double v = slope * (q - t[j]) + f[j];
  if (std::isnan(v)) {  // as numpy: try from the other end, then a flat segment
    v = slope * (q - t[j + 1]) + f[j + 1];
    if (std::isnan(v) && f[j] == f[j + 1]) v = f[j];
  }
  return v;
}
}  // namespace

void interpolate_pose_track(const double* t, const double* x, const double* y, const double* th, int m,
                            const double* q, int n, Pose2* out) {
  if (m < 1 || !t || !x || !y || !th) throw std::invalid_argument("pose track: need at least one sample");
  if (n < 0 || (n > 0 && (!q || !out))) throw std::invalid_argument("pose track: bad query buffers");
  for (int i = 0; i < n; ++i) {
    const double v = q[i];
    if (std::isnan(v)) {
      out[i] = {v, v, v};
    } else if (v < t[0]) {
      out[i] = {x[0], y[0], th[0]};
    } else if (v >= t[m - 1]) {  // beyond the last sample or on it: the last sample
      out[i] = {x[m - 1], y[m - 1], th[m - 1]};
    } else {
      // t[j] <= v < t[j + 1]
      int lo = 0, hi = m - 1;
      while (hi - lo > 1) {
        const int mid = lo + (hi - lo) / 2;
        if (t[mid] <= v) lo = mid;
        else hi = mid;
      }
      if (t[lo] == v) out[i] = {x[lo], y[lo], th[lo]};
      else out[i] = {interp_at(t, x, lo, v), interp_at(t, y, lo, v), interp_at(t, th, lo, v)};
    }
  }
}

void relative_pose_track(const double* t, const double* x, const double* y, const double* th, int m, double stamp,
                         const double* times, int n, Pose2* out) {
  Pose2 s;
  interpolate_pose_track(t, x, y, th, m, &stamp, 1, &s);
  interpolate_pose_track(t, x, y, th, m, times, n, out);
  const double c = std::cos(s.theta), si = std::sin(s.theta);
  for (int i = 0; i < n; ++i) {
    const double dx = out[i].x - s.x, dy = out[i].y - s.y;
    out[i] = {c * dx + si * dy, -si * dx + c * dy, wrap_half_open(out[i].theta - s.theta)};
  }
}

bool refit_deskewed(const double* ranges, const double* intensities, int n, double angle_min,
                    double angle_increment, const Pose2* T_basestamp_baseray, const Pose2& T_base_laser,
                    const DetectorConfig& config, int first_ray, int last_ray, Observation* out) {
  if (n < 1 || !ranges || !T_basestamp_baseray || !out) throw std::invalid_argument("refit: empty scan or null buffer");
  if (first_ray < 0 || first_ray >= n || last_ray < 0 || last_ray >= n)
    throw std::invalid_argument("refit: first_ray / last_ray outside the scan");
  const int count = ((last_ray - first_ray) % n + n) % n + 1;
  // padded run: slot 0 and slot count + 1 are the no-return rays beyond its ends
  std::vector<double> r(count + 2), a(count + 2), ang(count), inten;
  std::vector<Pose2> T(count);
  for (int i = 0; i < count; ++i) {
    const int k = first_ray + i;
    const Pose2& p = T_basestamp_baseray[k % n];
    if (!(std::isfinite(p.x) && std::isfinite(p.y) && std::isfinite(p.theta))) return false;
    T[i] = p;
    ang[i] = angle_min + angle_increment * static_cast<double>(k);
    r[i + 1] = ranges[k % n];
  }
  deskew_scan_poses(r.data() + 1, ang.data(), count, T.data(), T_base_laser, r.data() + 1, a.data() + 1);
  double* ra = a.data() + 1;
  for (int i = 0; i < count; ++i)
    if (!std::isfinite(ra[i])) ra[i] = ang[i] + T[i].theta;  // no return: the rotation alone
  // numpy.unwrap(ra - ang[0]) + ang[0]: the corrections accumulate along the run
  const double a0 = ang[0];
  double prev = ra[0] - a0, correction = 0.0;
  const double period = 2.0 * kPi;
  for (int i = 1; i < count; ++i) {
    const double cur = ra[i] - a0;
    const double dd = cur - prev;
    double ddmod = std::fmod(dd + kPi, period);
    if (ddmod != 0.0) {
      if (ddmod < 0.0) ddmod += period;
    } else {
      ddmod = 0.0;
    }
    ddmod -= kPi;
    if (ddmod == -kPi && dd > 0) ddmod = kPi;
    const double ph = std::fabs(dd) < kPi ? 0.0 : ddmod - dd;
    correction += ph;
    prev = cur;
    ra[i] = a0 + (cur + correction);
  }
  ra[0] = a0 + (ra[0] - a0);
  for (int i = 1; i < count; ++i) {
    const double step = ra[i] - ra[i - 1];
    if (angle_increment > 0 ? !(step > 0) : !(step < 0)) return false;
  }
  r[0] = r[count + 1] = kNaN;
  a[0] = ra[0] - angle_increment;
  a[count + 1] = ra[count - 1] + angle_increment;
  if (intensities) {
    inten.assign(count + 2, 0.0);
    for (int i = 0; i < count; ++i) inten[i + 1] = intensities[(first_ray + i) % n];
  }
  const std::vector<Detection> d = detect_beacons(r.data(), a.data(), intensities ? inten.data() : nullptr, nullptr,
                                                  count + 2, false, config);
  if (d.size() != 1) return false;
  *out = d[0].obs;
  out->bearing = wrap_half_open(out->bearing);
  out->time_offset = 0.0;
  return true;
}

}  // namespace beaconloc
