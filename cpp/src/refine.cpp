#include "beaconloc/refine.hpp"

#include <cmath>

#include "beaconloc/ekf.hpp"
#include "small_mat.hpp"

namespace beaconloc {


PoseEstimate refine_pose_on_rays(const double* ranges, const double* angles, int n, const Detection* dets,
                                 const int* beacon_of_det, int n_dets, const Beacon* beacons, int n_beacons,
                                 const Pose2& T_base_laser, const RangeNoise& noise, double min_sigma,
                                 const PoseEstimate& start, const RayRefineOptions& opt, bool* refined) {
  if (refined) *refined = false;
  if (!start.ok || n <= 0) return start;
  double x = start.pose.x, y = start.pose.y, th = start.pose.theta;
  const double mx = T_base_laser.x, my = T_base_laser.y, myaw = T_base_laser.theta;
  double H[9], g[3], cost = 0.0;
  int used = 0;
  bool converged = false;
  for (int it = 0; it < opt.max_iterations; ++it) {
    for (int i = 0; i < 9; ++i) H[i] = 0.0;
    g[0] = g[1] = g[2] = 0.0;
    cost = 0.0;
    used = 0;
    const double c = std::cos(th), s = std::sin(th);
    const double ox = x + c * mx - s * my, oy = y + s * mx + c * my;
    const double dox = -s * mx - c * my, doy = c * mx - s * my;  // d o / d theta
    for (int d = 0; d < n_dets; ++d) {
      const int j = beacon_of_det[d];
      if (j < 0 || j >= n_beacons) continue;
      const Beacon& b = beacons[j];
      const double R2 = b.radius * b.radius;
      const int first = dets[d].first_ray, last = dets[d].last_ray;
      const int count = first <= last ? last - first + 1 : (n - first) + last + 1;
      for (int q = 0; q < count; ++q) {
        const int k = (first + q) % n;
        const double z = ranges[k];
        if (!std::isfinite(z) || z <= 0.0) continue;
        const double phi = th + myaw + angles[k];
        const double ux = std::cos(phi), uy = std::sin(phi);
        const double dx = b.x - ox, dy = b.y - oy;
        const double sd = ux * dx + uy * dy;
        const double disc = sd * sd - (dx * dx + dy * dy) + R2;
        if (!(disc > 0.0) || sd <= 0.0) continue;
        const double w = std::sqrt(disc);
        const double rho = sd - w;
        // d rho / d o = -u - (d - s u) / w ; d rho / d phi = (u_perp . d)(1 - s / w)
        const double jx = -ux - (dx - sd * ux) / w;
        const double jy = -uy - (dy - sd * uy) / w;
        const double jphi = (-uy * dx + ux * dy) * (1.0 - sd / w);
        const double J[3] = {jx, jy, jx * dox + jy * doy + jphi};
        const double sig = std::fmax(noise.sigma(z), min_sigma);
        const double wgt = 1.0 / (sig * sig);
        const double r = z - rho;
        for (int a = 0; a < 3; ++a) {
          g[a] += wgt * J[a] * r;
          for (int bb = 0; bb < 3; ++bb) H[3 * a + bb] += wgt * J[a] * J[bb];
        }
        cost += wgt * r * r;
        ++used;
      }
    }
    if (used < 3) return start;
    double Hinv[9];
    if (!smallmat::inv3_sym(H, Hinv)) return start;
    const double step[3] = {Hinv[0] * g[0] + Hinv[1] * g[1] + Hinv[2] * g[2],
                            Hinv[3] * g[0] + Hinv[4] * g[1] + Hinv[5] * g[2],
                            Hinv[6] * g[0] + Hinv[7] * g[1] + Hinv[8] * g[2]};
    if (!std::isfinite(step[0]) || !std::isfinite(step[1]) || !std::isfinite(step[2])) return start;
    x += step[0];
    y += step[1];
    th = wrap_angle(th + step[2]);
    if (std::fabs(step[0]) < opt.tolerance && std::fabs(step[1]) < opt.tolerance && std::fabs(step[2]) < opt.tolerance) {
      converged = true;
      break;
    }
  }
  (void)converged;
  // Plausibility: the refined pose must stay within max_shift_sigmas of the start (its covariance).
  double Pinv[9];
  const double e[3] = {x - start.pose.x, y - start.pose.y, wrap_angle(th - start.pose.theta)};
  if (smallmat::inv3_sym(start.cov.m, Pinv)) {
    double d2 = 0.0;
    for (int a = 0; a < 3; ++a)
      for (int bb = 0; bb < 3; ++bb) d2 += e[a] * Pinv[3 * a + bb] * e[bb];
    if (!(d2 <= opt.max_shift_sigmas * opt.max_shift_sigmas)) return start;
  }
  PoseEstimate out = start;
  out.pose = {x, y, th};
  // covariance at the final pose: H from the last linearisation (one step before the end) is within
  // the tolerance of the solution, so it is used as is
  double Hinv[9];
  if (!smallmat::inv3_sym(H, Hinv)) return start;
  for (int i = 0; i < 9; ++i) out.cov.m[i] = Hinv[i];
  // symmetrise; a normal matrix that is not positive definite (grazing rays of two beacons) keeps the start
  for (int a = 0; a < 3; ++a)
    for (int bb = a + 1; bb < 3; ++bb) out.cov.m[3 * a + bb] = out.cov.m[3 * bb + a] = 0.5 * (Hinv[3 * a + bb] + Hinv[3 * bb + a]);
  if (!(out.cov.m[0] > 0 && out.cov.m[4] > 0 && out.cov.m[8] > 0) || !is_valid_covariance(out.cov)) return start;
  out.cost = cost;
  if (refined) *refined = true;
  return out;
}

}  // namespace beaconloc
