// A single-scan fix's variance factor and scan-skew terms (fix_terms.hpp). Each expression follows the
// Python reference of beaconloc.pipeline.localizer operation for operation, so that the two agree to
// rounding (tests/test_fix_terms.py).
#include "beaconloc/fix_terms.hpp"

#include <cmath>

#include "beaconloc/deskew.hpp"
#include "beaconloc/ekf.hpp"
#include "beaconloc/visibility.hpp"

namespace beaconloc {

namespace {
constexpr double kTwoPi = 2.0 * 3.14159265358979323846;

/// Inverse of the symmetric 3x3 matrix [[a, b, c], [b, e, f], [c, f, i]] written out as a general one
/// (row-major into out); false when singular or not finite.
bool inv3(const double m[9], double out[9]) {
  const double a = m[0], b = m[1], c = m[2], d = m[3], e = m[4], f = m[5], g = m[6], h = m[7], i = m[8];
  const double A = e * i - f * h, B = -(d * i - f * g), C = d * h - e * g;
  const double det = a * A + b * B + c * C;
  if (!(det != 0.0 && std::isfinite(det))) return false;
  const double r = 1.0 / det;
  out[0] = A * r;
  out[1] = -(b * i - c * h) * r;
  out[2] = (b * f - c * e) * r;
  out[3] = B * r;
  out[4] = (a * i - c * g) * r;
  out[5] = -(a * f - c * d) * r;
  out[6] = C * r;
  out[7] = -(a * h - b * g) * r;
  out[8] = (a * e - b * d) * r;
  return true;
}
}  // namespace

namespace {
/// FixTerms::motion_fit: the joint fit of the pose and u (u0 = 0, S_u = o.S_u) against the still fit
/// (u = 0) on the same detections; when the likelihood ratio passes o.motion_fit_lr, f's pose and
/// covariance become the joint fit's. f holds the still fix's terms (cov0 = C0 before k).
void apply_motion_fit(const Pose2& pose, const Cov3& cov0, const Detection* detections, const int* beacon_of_detection,
                      int n, const std::vector<Beacon>& beacons, const Pose2& T_base_laser, const FixTermsOptions& o,
                      const double* tau, FixTerms& f) {
  // tried only where the still fix's detections show a misfit (FixTermsOptions::motion_fit_lr): their
  // cost at the fix beyond its 99.9 % chi-square quantile, and beyond the bound (the ratio is at most the
  // still fit's minimum, at most the cost at the fix). Still scans end here without a fit.
  const FixResiduals at_fix = f.has_residuals ? f.residuals
                                              : fix_residuals(pose, detections, beacon_of_detection, n, beacons,
                                                              T_base_laser);
  if (!(at_fix.chi2_beacons > o.motion_fit_lr) || at_fix.dof_beacons < 1 ||
      !(at_fix.chi2_beacons > chi2_quantile_upper(at_fix.dof_beacons, 1e-3)))
    return;
  std::vector<Observation> obs(static_cast<size_t>(n));
  std::vector<int> assign(beacon_of_detection, beacon_of_detection + n);
  for (int d = 0; d < n; ++d) obs[static_cast<size_t>(d)] = detections[d].obs;
  ScanMotion m;
  m.obs = obs.data();
  m.times = tau;
  m.n_obs = n;
  m.time_increment = o.time_increment;
  for (int i = 0; i < 4; ++i) m.S_u[i] = o.S_u[i];
  ScanMotion still = m;
  for (double& v : still.S_u) v = 0.0;  // u held at u0 = 0
  const int nb = static_cast<int>(beacons.size());
  Pose2 Xs, Xj;
  double us[2], uj[2], cs = 0, cj = 0, Cj[9], Cs[9];
  if (!fit_with_motion(pose, assign, beacons.data(), nb, T_base_laser, still, &Xs, us, &cs, Cs)) return;
  // the test: constant velocity (u's 2 unknowns) against still
  if (!fit_with_motion(pose, assign, beacons.data(), nb, T_base_laser, m, &Xj, uj, &cj, Cj)) return;
  // k: the joint fit's variance factor (the rays' level as the still fix's, the beacons' the joint cost);
  // the ratio is judged at the variance the joint fit's residuals leave (a still scan whose detections
  // fit badly for another reason, e.g. a grazed beacon, is not taken for a moving one)
  double k = 1.0;
  if (o.scale_covariance) {
    FixResiduals r = f.residuals;
    r.chi2_beacons = cj;
    k = variance_factor(r, o.z_alpha, o.prior_dof);
  }
  f.motion_lr = (cs - cj) / k;
  if (!(f.motion_lr > o.motion_fit_lr)) return;
  if (o.var_a[0] > 0 && o.var_a[1] > 0) {
    // the reported fit: with the acceleration during the sweep unknown too (its share in C_j)
    m.var_a[0] = o.var_a[0];
    m.var_a[1] = o.var_a[1];
    if (!fit_with_motion(Xj, assign, beacons.data(), nb, T_base_laser, m, &Xj, uj, &cj, Cj)) return;
    if (o.scale_covariance) {
      FixResiduals r = f.residuals;
      r.chi2_beacons = cj;
      k = variance_factor(r, o.z_alpha, o.prior_dof);
    }
  }
  for (int i = 0; i < 9; ++i)
    if (!std::isfinite(Cj[i]) || !std::isfinite(Cs[i])) return;
  const double k_still = f.variance_factor;
  f.motion_fit = true;
  f.motion_velocity[0] = uj[0];
  f.motion_velocity[1] = uj[1];
  // the motion's share: the joint fit's shift from the still fit on the same detections, and its
  // covariance beyond the still fit's (the Schur complement of u, a), on top of the ray-refined fix
  f.skew.dpose[0] = Xj.x - Xs.x;
  f.skew.dpose[1] = Xj.y - Xs.y;
  f.skew.dpose[2] = std::remainder(Xj.theta - Xs.theta, kTwoPi);
  f.pose = Pose2{pose.x + f.skew.dpose[0], pose.y + f.skew.dpose[1], std::remainder(pose.theta + f.skew.dpose[2], kTwoPi)};
  for (int i = 0; i < 9; ++i) {
    f.skew_cov[i] = k * (Cj[i] - Cs[i]);
    f.cov.m[i] = k_still * cov0.m[i] + f.skew_cov[i];
  }
}
}  // namespace

FixResiduals fix_residuals(const Pose2& pose, const Detection* detections, const int* beacon_of_detection, int n,
                           const std::vector<Beacon>& beacons, const Pose2& T_base_laser) {
  FixResiduals r;
  const double x = pose.x, y = pose.y, th = pose.theta;
  const double mx = T_base_laser.x, my = T_base_laser.y, myaw = T_base_laser.theta;
  const double c = std::cos(th), s = std::sin(th);
  const double ox = x + c * mx - s * my, oy = y + s * mx + c * my, phi = th + myaw;
  int used = 0;
  for (int d = 0; d < n; ++d) {
    const int j = beacon_of_detection[d];
    if (j < 0) continue;
    ++used;
    const Detection& det = detections[d];
    const Beacon& bc = beacons[static_cast<size_t>(j)];
    if (bc.radius > 0) {
      const int k = det.n_points - 2 > 0 ? det.n_points - 2 : 0;
      r.chi2_rays += det.rms_residual * det.rms_residual * k;
      r.dof_rays += k;
    }
    const double dx = bc.x - ox, dy = bc.y - oy;
    const double er = det.obs.range - std::hypot(dx, dy);
    const double eb = std::remainder(det.obs.bearing - (std::atan2(dy, dx) - phi), kTwoPi);
    const double a = det.obs.var_range, b = det.obs.cov_range_bearing, cc = det.obs.var_bearing;
    const double dt = a * cc - b * b;
    if (!(dt > 0)) {
      r.chi2_beacons = NAN;
      r.dof_beacons = 0;
      return r;
    }
    r.chi2_beacons += (cc * er * er - 2 * b * er * eb + a * eb * eb) / dt;
  }
  r.dof_beacons = used ? 2 * used - 3 : -3;
  return r;
}

double chi2_quantile_wh(double z, double dof) {
  const double h = 2.0 / (9.0 * dof);
  const double t = 1.0 - h + z * std::sqrt(h);
  return t > 0 ? dof * std::pow(t, 3.0) : 0.0;
}

double variance_factor(const FixResiduals& r, double z_alpha, double prior_dof) {
  double k_r = 1.0;
  if (r.dof_rays > 0 && std::isfinite(r.chi2_rays) && r.chi2_rays > chi2_quantile_wh(z_alpha, r.dof_rays))
    k_r = r.chi2_rays / r.dof_rays;
  double k = k_r;
  if (r.dof_beacons > 0 && std::isfinite(r.chi2_beacons)) {
    const double t = r.chi2_beacons / k_r;
    if (t > chi2_quantile_wh(z_alpha, r.dof_beacons)) k = k_r * (prior_dof + t) / (prior_dof + r.dof_beacons);
  }
  return k > 1.0 ? k : 1.0;
}

double detection_time(const Detection& d, double time_increment, int n_rays) {
  int la = d.last_ray;
  if (la < d.first_ray) la += n_rays;
  return time_increment * std::fmod(0.5 * (d.first_ray + la), static_cast<double>(n_rays));
}

bool skew_sensitivity(const Pose2& pose, const Detection* detections, const int* beacon_of_detection, int n,
                      const std::vector<Beacon>& beacons, const Pose2& T_base_laser, const double* times,
                      const double* velocity, SkewTerms* out) {
  int n_used = 0;
  for (int d = 0; d < n; ++d) n_used += beacon_of_detection[d] >= 0;
  if (n_used < 2) return false;
  const double x = pose.x, y = pose.y, th = pose.theta;
  const double mx = T_base_laser.x, my = T_base_laser.y, myaw = T_base_laser.theta;
  const double c = std::cos(th), s = std::sin(th);
  const double ox = x + c * mx - s * my, oy = y + s * mx + c * my;
  const double dox = -s * mx - c * my, doy = c * mx - s * my;  // d(ox, oy) / dtheta
  const double cy = std::cos(myaw), sy = std::sin(myaw);
  double n00 = 0, n01 = 0, n02 = 0, n11 = 0, n12 = 0, n22 = 0;
  double b0v = 0, b0w = 0, b1v = 0, b1w = 0, b2v = 0, b2w = 0;  // sum H^T W dz/du
  const bool deskew = velocity != nullptr && (velocity[0] != 0.0 || velocity[1] != 0.0);
  double g[3] = {0, 0, 0};  // sum H^T W (z(u) - z)
  for (int d = 0; d < n; ++d) {
    const int j = beacon_of_detection[d];
    if (j < 0) continue;
    const Detection& det = detections[d];
    const Beacon& bc = beacons[static_cast<size_t>(j)];
    const double dx = bc.x - ox, dy = bc.y - oy;
    const double r2 = dx * dx + dy * dy;
    const double rho = std::sqrt(r2);
    const double h0 = -dx / rho, h1 = -dy / rho, h2 = -(dx * dox + dy * doy) / rho;       // d range / d pose
    const double g0 = dy / r2, g1 = -dx / r2, g2 = (dy * dox - dx * doy) / r2 - 1.0;       // d bearing / d pose
    const double a = det.obs.var_range, b = det.obs.cov_range_bearing, cc = det.obs.var_bearing;
    const double dt = a * cc - b * b;
    if (!(dt > 0)) return false;
    const double w11 = cc / dt, w12 = -b / dt, w22 = a / dt;
    const double r0 = w11 * h0 + w12 * g0, r1 = w11 * h1 + w12 * g1, r2_ = w11 * h2 + w12 * g2;  // W H rows
    const double s0 = w12 * h0 + w22 * g0, s1 = w12 * h1 + w22 * g1, s2 = w12 * h2 + w22 * g2;
    n00 += h0 * r0 + g0 * s0;
    n01 += h0 * r1 + g0 * s1;
    n02 += h0 * r2_ + g0 * s2;
    n11 += h1 * r1 + g1 * s1;
    n12 += h1 * r2_ + g1 * s2;
    n22 += h2 * r2_ + g2 * s2;
    const double r = det.obs.range, bb = det.obs.bearing, t = times[d];
    const double qx = r * std::cos(bb), qy = r * std::sin(bb);
    const double px = mx + cy * qx - sy * qy, py = my + sy * qx + cy * qy;  // the point in the base frame
    double dqx = cy * t, dqy = -sy * t;
    const double zr_v = (qx * dqx + qy * dqy) / r, zb_v = (qx * dqy - qy * dqx) / (r * r);
    const double ux = -t * py, uy = t * px;
    dqx = cy * ux + sy * uy;
    dqy = -sy * ux + cy * uy;
    const double zr_w = (qx * dqx + qy * dqy) / r, zb_w = (qx * dqy - qy * dqx) / (r * r);
    b0v += r0 * zr_v + s0 * zb_v;
    b1v += r1 * zr_v + s1 * zb_v;
    b2v += r2_ * zr_v + s2 * zb_v;
    b0w += r0 * zr_w + s0 * zb_w;
    b1w += r1 * zr_w + s1 * zb_w;
    b2w += r2_ * zr_w + s2 * zb_w;
    if (deskew) {
      Observation o;
      o.range = r;
      o.bearing = bb;
      o.var_range = a;
      o.cov_range_bearing = b;
      o.var_bearing = cc;
      deskew_observation(&o, constant_velocity_pose(velocity[0], velocity[1], t), T_base_laser);
      const double er = o.range - r;
      const double eb = std::remainder(o.bearing - bb, kTwoPi);
      g[0] += r0 * er + s0 * eb;
      g[1] += r1 * er + s1 * eb;
      g[2] += r2_ * er + s2 * eb;
    }
  }
  const double N[9] = {n00, n01, n02, n01, n11, n12, n02, n12, n22};
  double Ni[9];
  if (!inv3(N, Ni)) return false;
  SkewTerms st;
  for (int p = 0; p < 3; ++p) {
    const double* q = Ni + 3 * p;
    st.G[2 * p] = q[0] * b0v + q[1] * b1v + q[2] * b2v;
    st.G[2 * p + 1] = q[0] * b0w + q[1] * b1w + q[2] * b2w;
    if (deskew) st.dpose[p] = q[0] * g[0] + q[1] * g[1] + q[2] * g[2];
  }
  for (double v : st.G)
    if (!std::isfinite(v)) return false;
  *out = st;
  return true;
}

FixTerms fix_terms(const Pose2& pose, const Cov3& cov, const Detection* detections, const int* beacon_of_detection,
                   int n, const std::vector<Beacon>& beacons, const Pose2& T_base_laser, const FixTermsOptions& o) {
  FixTerms f;
  f.pose = pose;
  f.cov = cov;
  if (o.scale_covariance) {
    f.has_residuals = true;
    f.residuals = fix_residuals(pose, detections, beacon_of_detection, n, beacons, T_base_laser);
    f.variance_factor = variance_factor(f.residuals, o.z_alpha, o.prior_dof);
    if (f.variance_factor != 1.0)
      for (double& v : f.cov.m) v *= f.variance_factor;
  }
  const bool any_su = o.S_u[0] != 0.0 || o.S_u[1] != 0.0 || o.S_u[2] != 0.0 || o.S_u[3] != 0.0;
  if (o.time_increment > 0 && (o.has_velocity || any_su)) {
    std::vector<double> tau(static_cast<size_t>(n));
    for (int d = 0; d < n; ++d) tau[d] = detection_time(detections[d], o.time_increment, o.n_rays);
    SkewTerms st;
    if (skew_sensitivity(pose, detections, beacon_of_detection, n, beacons, T_base_laser, tau.data(),
                         o.has_velocity ? o.velocity : nullptr, &st)) {
      f.has_skew = true;
      f.skew = st;
      f.pose = {pose.x + st.dpose[0], pose.y + st.dpose[1], std::remainder(pose.theta + st.dpose[2], kTwoPi)};
      const double* G = st.G;
      double M[6];  // G S_u
      for (int i = 0; i < 3; ++i)
        for (int j = 0; j < 2; ++j) M[2 * i + j] = G[2 * i] * o.S_u[j] + G[2 * i + 1] * o.S_u[2 + j];
      for (int i = 0; i < 3; ++i)
        for (int k = 0; k < 3; ++k) {
          f.skew_cov[3 * i + k] = M[2 * i] * G[2 * k] + M[2 * i + 1] * G[2 * k + 1];
          f.cov.m[3 * i + k] += f.skew_cov[3 * i + k];
        }
      if (!o.has_velocity && o.motion_fit_lr >= 0.0) apply_motion_fit(pose, cov, detections, beacon_of_detection, n,
                                                                       beacons, T_base_laser, o, tau.data(), f);
    }
  }
  return f;
}

}  // namespace beaconloc
