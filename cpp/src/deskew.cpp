// Scan deskew (see deskew.hpp).
#include "beaconloc/deskew.hpp"

#include <cmath>
#include <limits>
#include <stdexcept>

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

}  // namespace beaconloc
