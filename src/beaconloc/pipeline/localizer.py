"""Single-scan localization: the facade over the compiled pipeline (``beaconloc/pipeline.hpp``).

One scan in, one :class:`Fix` out: the ranges are normalised, beacons detected (known-radius circle
fit, clutter rejected), associated to the map's beacons and the pose T_map_base = (x, y, theta)
solved by weighted Gauss-Newton with its covariance:

- with a prior (``--initial-pose``, or the previous scan's fix in a sequence) the detections are
  associated jointly inside a chi-square gate around the prior;
- otherwise (or when the prior explains fewer than two detections) beacons are identified with no
  prior: ``status`` is ``ok`` when one pose explains the scan best, ``ambiguous`` when several poses
  explain it equally well (a symmetric layout: the row holds the best, ``n_hypotheses`` counts them),
  ``no_fix`` when no pose can be fixed (fewer than two beacons, nothing consistent).

Covariance and its a posteriori variance factor. The compiled side returns the covariance C0 =
(J^T W J)^-1 of the fit on every beacon ray, with the weights W = 1 / sigma_k^2 of the given range noise.
A real sensor is noisier than its datasheet and a real map is mis-measured by millimetres, so C0 alone
is too small; the fix reports ``cov = k * C0`` with the variance factor k >= 1 estimated from the
scan's own residuals at two levels (:func:`variance_factor`):

- rays: chi2_r = sum over the used beacons' circle fits of rms_residual^2 (n_points - 2), with
  dof_r = sum (n_points - 2) (each fit has 2 unknowns); it measures the range noise on the rays;
- beacons: chi2_b = sum_j e_j^T C_j^-1 e_j over the used detections, e_j = (range, bearing) of the
  detected centre minus its prediction from the fixed pose and the map, C_j the centre's covariance
  from its circle fit; dof_b = 2 n - 3 (n beacons, 3 pose unknowns); it measures what the rays cannot:
  map errors and errors shared by a beacon's rays.

Each level is tested first (the global model test): its factor is 1 unless its chi-square exceeds the
chi-square quantile ``1 - alpha`` of its dof, so that on residuals consistent with the model the
covariance is left exactly as the fit gives it. A failed ray test gives k_r = chi2_r / dof_r; a failed
beacon test (of chi2_b / k_r) gives k = k_r (nu0 + chi2_b / k_r) / (nu0 + dof_b): the scan's factor
shrunk towards k_r by a prior worth nu0 = ``prior_dof`` degrees of freedom, since two or three beacons
(dof_b = 1 or 3) estimate a variance poorly. Never below 1: a lucky scan does not shrink the
covariance below what the given noise promises.

Scan skew (:func:`skew_sensitivity`). A rotating LiDAR sees detection j at tau_j s after the stamp,
from the base moved by T_s(tau_j) = the constant-velocity arc of the body velocities u = (v, omega)
(m/s, rad/s); the fix treats every detection as seen at the stamp, so a moving robot's fix is off by
about G u, G (3, 2) the fix's sensitivity to u: G = A dz/du, A = (H^T W H)^-1 H^T W the weighted
least-squares map from observation shifts to a pose shift (H the (range, bearing) Jacobians at the
fix, W the detections' inverse 2x2 covariances), dz/du the shift of the detections (range, bearing)
when they are deskewed to the stamp (``deskew_observations``, by finite differences). Given a
velocity estimate u with covariance S_u (``localize(velocity=, velocity_cov=)``, e.g. from the
previous fixes in :meth:`Localizer.localize_sequence`), the fix is deskewed: pose + A (z(u) - z), z(u)
the detections deskewed by u, and cov + G S_u G^T. With no velocity (a single scan, ``--tracker
none``) the velocity is unknown within the settings' ``max_speed`` / ``max_omega``: u = 0 and S_u =
diag(max_speed^2, max_omega^2) / 3 (the variance of a speed uniform in [-max, max]); 0 for a robot
known to stand still. Scans with no time_increment have no skew.
Joint pose-velocity fit (no velocity known; :func:`motion_fit`, ``fix_terms.hpp``). Where the fix's
detections misfit (their beacon-level chi-square beyond its 99.9 % quantile and beyond the bound below),
two fits on the same detections are compared (``fit_with_motion``, ``visibility.hpp``): the still one
(u = 0: X_s, cost c_s, covariance C_s) and the joint one of X and u with the prior u ~ N(0, S_u) (X_j,
c_j). When (c_s - c_j) / k' > ``motion_fit_lr`` (k' the variance factor with c_j at the beacon level;
41.4 = -2 ln 1e-9, loose because detection covariances are optimistic), the scan is taken as moving: the
joint fit is done again with a constant body acceleration during the sweep unknown too (variances
``max_acceleration^2 / 3``, ``max_angular_acceleration^2 / 3``), and the fix reports pose + (X_j - X_s)
and k C0 + k' (C_j - C_s) (C_j its marginal covariance of X) instead of G S_u G^T: the ray-refined fix
moved by the motion's shift, with the motion's share of the uncertainty. ``skew_shift`` is X_j - X_s,
``skew_cov`` k' (C_j - C_s), ``motion_velocity`` the fitted u. A still scan's detections fit, or the
ratio stays below the bound: its fix is unchanged.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Iterable, Iterator, Optional

import numpy as np

from beaconloc import _core
from beaconloc.model.maps import Map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel, RangeNoise
from beaconloc.pipeline.detect import Detections, DetectorConfig
from beaconloc.pipeline.identify import IdentifyConfig

STATUS_NAMES = ("ok", "ambiguous", "no_fix")

#: Significance of the variance factor's global tests (module docstring).
VARIANCE_TEST_ALPHA = 0.05
#: Degrees of freedom of the prior on the beacon-level factor (module docstring: nu0).
VARIANCE_PRIOR_DOF = 3.0

_Z_OF_ALPHA = {0.05: 1.6448536269514722, 0.01: 2.3263478740408408, 0.001: 3.090232306167813}


def _normal_quantile(p: float) -> float:
    """Standard normal quantile of p (0 < p < 1), tabulated for the usual test levels."""
    z = _Z_OF_ALPHA.get(round(1.0 - p, 12))
    if z is None:
        from statistics import NormalDist
        z = NormalDist().inv_cdf(p)
    return z


def chi2_quantile(p: float, dof: float) -> float:
    """Chi-square quantile of ``dof`` degrees of freedom at probability p (Wilson-Hilferty: dof (1 -
    h + z sqrt(h))^3, h = 2 / (9 dof), z the normal quantile of p; within 3 % for dof >= 1)."""
    if not (0.0 < p < 1.0) or not dof > 0:
        raise ValueError(f"chi2_quantile: need 0 < p < 1 and dof > 0, got p={p!r}, dof={dof!r}")
    z = _normal_quantile(p)
    h = 2.0 / (9.0 * dof)
    t = 1.0 - h + z * math.sqrt(h)
    return dof * t ** 3 if t > 0 else 0.0


def variance_factor(chi2_rays: float, dof_rays: float, chi2_beacons: float, dof_beacons: float,
                    alpha: float = VARIANCE_TEST_ALPHA, prior_dof: float = VARIANCE_PRIOR_DOF) -> float:
    """The a posteriori variance factor k >= 1 of a fix (module docstring): ray level chi2_rays with
    dof_rays, beacon level chi2_beacons with dof_beacons (dof <= 0: that level has no redundancy)."""
    k_r = 1.0
    if dof_rays > 0 and math.isfinite(chi2_rays) and chi2_rays > chi2_quantile(1.0 - alpha, dof_rays):
        k_r = chi2_rays / dof_rays
    k = k_r
    if dof_beacons > 0 and math.isfinite(chi2_beacons):
        t = chi2_beacons / k_r
        if t > chi2_quantile(1.0 - alpha, dof_beacons):
            k = k_r * (prior_dof + t) / (prior_dof + dof_beacons)
    return max(k, 1.0)


def fix_residuals(pose, detections, beacon_of_detection, beacon_xy, beacon_radii, T_base_laser) -> tuple:
    """(chi2_rays, dof_rays, chi2_beacons, dof_beacons) of a fix (module docstring) from its detections
    (:class:`Detections`), their beacon indices (-1: unused) and the map's beacons (M, 2) / radii (M,)."""
    x, y, th = (float(v) for v in pose)
    mx, my, myaw = (float(v) for v in T_base_laser)
    c, s = math.cos(th), math.sin(th)
    ox, oy, phi = x + c * mx - s * my, y + s * mx + c * my, th + myaw
    chi2_r = dof_r = chi2_b = 0.0
    n = 0
    # plain Python floats: a scan has a handful of detections, and numpy's per-element indexing would
    # cost more than the arithmetic
    used = [(d, int(j)) for d, j in enumerate(np.asarray(beacon_of_detection).tolist()) if j >= 0]
    if not used:
        return chi2_r, dof_r, chi2_b, -3
    rng, brg = detections.range.tolist(), detections.bearing.tolist()
    cov = np.asarray(detections.cov).reshape(-1, 4).tolist()
    rms, npts = detections.rms_residual.tolist(), detections.n_points.tolist()
    bxy, brad = beacon_xy.tolist(), np.asarray(beacon_radii).tolist()
    for d, j in used:
        n += 1
        if brad[j] > 0:
            k = max(int(npts[d]) - 2, 0)
            chi2_r += rms[d] ** 2 * k
            dof_r += k
        dx, dy = bxy[j][0] - ox, bxy[j][1] - oy
        er = rng[d] - math.hypot(dx, dy)
        eb = math.remainder(brg[d] - (math.atan2(dy, dx) - phi), 2 * math.pi)
        a, b, _, cc = cov[d]
        det = a * cc - b * b
        if not det > 0:
            return chi2_r, dof_r, math.nan, 0
        chi2_b += (cc * er * er - 2 * b * er * eb + a * eb * eb) / det
    return chi2_r, dof_r, chi2_b, 2 * n - 3
SOURCE_NAMES = ("none", "prior", "global")

def _deskewed(obs: np.ndarray, tau: np.ndarray, v: float, w: float, T_base_laser) -> np.ndarray:
    """Observations (k, 5) deskewed to the stamp by the constant velocities (v, w) at their times tau."""
    return _core.deskew_observations(obs, _core.constant_velocity_poses(float(v), float(w), tau), T_base_laser)[0]


def _inv3(m: list) -> Optional[list]:
    """Inverse of a 3x3 matrix (nested lists), None when singular."""
    (a, b, c), (d, e, f), (g, h, i) = m
    A, B, C = e * i - f * h, -(d * i - f * g), d * h - e * g
    det = a * A + b * B + c * C
    if not (det != 0 and math.isfinite(det)):
        return None
    r = 1.0 / det
    return [[A * r, -(b * i - c * h) * r, (b * f - c * e) * r],
            [B * r, (a * i - c * g) * r, -(a * f - c * d) * r],
            [C * r, -(a * h - b * g) * r, (a * e - b * d) * r]]


def skew_sensitivity(pose, detections, beacon_of_detection, beacon_xy, T_base_laser, times, velocity=None):
    """The fix's skew model (module docstring, "Scan skew"): (G (3, 2), dpose (3,)) with dpose = A (z(u) -
    z) the pose correction of deskewing by ``velocity`` u = (v, omega) (zeros when None); ``times`` (n,)
    the detections' times after the stamp (:func:`detection_times`). dz/du is the first-order shift of
    a detection deskewed by the base motion (v tau, 0, omega tau): the point q = (r cos b, r sin b) moves
    by dq = Rot(-yaw) ((v tau, 0) + omega tau J p), p = T_base_laser q, J the 90 deg rotation, so dr =
    q . dq / r, db = q x dq / r^2; z(u) - z is the exact deskew (``deskew_observations``). None when the
    used detections do not determine the pose (fewer than two, a singular normal matrix)."""
    used = [(d, int(j)) for d, j in enumerate(np.asarray(beacon_of_detection).tolist()) if j >= 0]
    if len(used) < 2:
        return None
    # plain Python floats over a handful of detections (numpy's per-call cost would dominate)
    x, y, th = (float(v) for v in pose)
    mx, my, myaw = (float(v) for v in T_base_laser)
    c, s = math.cos(th), math.sin(th)
    ox, oy = x + c * mx - s * my, y + s * mx + c * my
    dox, doy = -s * mx - c * my, c * mx - s * my          # d(ox, oy) / dtheta
    cy, sy = math.cos(myaw), math.sin(myaw)
    rng, brg = detections.range.tolist(), detections.bearing.tolist()
    cov = np.asarray(detections.cov).reshape(-1, 4).tolist()
    tau = [float(v) for v in times]
    bxy = np.asarray(beacon_xy).tolist()
    n00 = n01 = n02 = n11 = n12 = n22 = 0.0
    b0v = b0w = b1v = b1w = b2v = b2w = 0.0               # sum H^T W dz/du
    rows = []
    for d, j in used:
        dx, dy = bxy[j][0] - ox, bxy[j][1] - oy
        r2 = dx * dx + dy * dy
        rho = math.sqrt(r2)
        h0, h1, h2 = -dx / rho, -dy / rho, -(dx * dox + dy * doy) / rho          # d range / d pose
        g0, g1, g2 = dy / r2, -dx / r2, (dy * dox - dx * doy) / r2 - 1.0          # d bearing / d pose
        a, b, _, cc = cov[d]
        det = a * cc - b * b
        if not det > 0:
            return None
        w11, w12, w22 = cc / det, -b / det, a / det
        # W H: rows (range, bearing) x pose
        r0, r1, r2_ = w11 * h0 + w12 * g0, w11 * h1 + w12 * g1, w11 * h2 + w12 * g2
        s0, s1, s2 = w12 * h0 + w22 * g0, w12 * h1 + w22 * g1, w12 * h2 + w22 * g2
        n00 += h0 * r0 + g0 * s0
        n01 += h0 * r1 + g0 * s1
        n02 += h0 * r2_ + g0 * s2
        n11 += h1 * r1 + g1 * s1
        n12 += h1 * r2_ + g1 * s2
        n22 += h2 * r2_ + g2 * s2
        r, bb, t = rng[d], brg[d], tau[d]
        qx, qy = r * math.cos(bb), r * math.sin(bb)
        px, py = mx + cy * qx - sy * qy, my + sy * qx + cy * qy      # the point in the base frame
        # d(point motion)/dv = (t, 0), /domega = t J p = (-t py, t px); into the laser frame, then polar
        dqx, dqy = cy * t, -sy * t
        zr_v, zb_v = (qx * dqx + qy * dqy) / r, (qx * dqy - qy * dqx) / (r * r)
        ux, uy = -t * py, t * px
        dqx, dqy = cy * ux + sy * uy, -sy * ux + cy * uy
        zr_w, zb_w = (qx * dqx + qy * dqy) / r, (qx * dqy - qy * dqx) / (r * r)
        b0v += r0 * zr_v + s0 * zb_v
        b1v += r1 * zr_v + s1 * zb_v
        b2v += r2_ * zr_v + s2 * zb_v
        b0w += r0 * zr_w + s0 * zb_w
        b1w += r1 * zr_w + s1 * zb_w
        b2w += r2_ * zr_w + s2 * zb_w
        rows.append((d, (r0, r1, r2_), (s0, s1, s2)))
    Ni = _inv3([[n00, n01, n02], [n01, n11, n12], [n02, n12, n22]])
    if Ni is None:
        return None
    (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = Ni
    G = np.array([[i00 * b0v + i01 * b1v + i02 * b2v, i00 * b0w + i01 * b1w + i02 * b2w],
                  [i10 * b0v + i11 * b1v + i12 * b2v, i10 * b0w + i11 * b1w + i12 * b2w],
                  [i20 * b0v + i21 * b1v + i22 * b2v, i20 * b0w + i21 * b1w + i22 * b2w]])
    dpose = np.zeros(3)
    if velocity is not None and (velocity[0] != 0.0 or velocity[1] != 0.0):
        idx = [d for d, _, _ in rows]
        obs = np.ascontiguousarray(np.column_stack([detections.range[idx], detections.bearing[idx],
                                                    np.asarray(detections.cov)[idx].reshape(-1, 4)[:, [0, 1, 3]]]))
        z = _deskewed(obs, np.array([tau[d] for d in idx]), velocity[0], velocity[1],
                      np.ascontiguousarray(T_base_laser, dtype=float)).tolist()
        g = [0.0, 0.0, 0.0]
        for (d, rr, ss), zz in zip(rows, z):
            er = zz[0] - rng[d]
            eb = math.remainder(zz[1] - brg[d], 2 * math.pi)
            for k in range(3):
                g[k] += rr[k] * er + ss[k] * eb
        dpose = np.array([sum(Ni[p_][q_] * g[q_] for q_ in range(3)) for p_ in range(3)])
    if not all(math.isfinite(v) for v in G.ravel().tolist()):
        return None
    return G, dpose



def motion_fit(pose, detections, beacon_of_detection, beacon_xy, T_base_laser, times, time_increment, S_u,
               accel_var, residuals, lr_min, scale=True):
    """The joint pose-velocity fit of a fix with no velocity (module docstring, "Scan skew"):
    (dpose (3,), skew_cov (3, 3), u (v, omega)) to report instead of the still fit's skew terms, or None
    when the likelihood ratio of the still fit (u = 0) against the joint one on the same detections,
    divided by k', is not above ``lr_min`` (or a fit fails). dpose = X_j - X_s, skew_cov = k' (C_j - C_s) (C_j the joint
    fit's marginal covariance of X with u ~ N(0, S_u) and an acceleration of variances ``accel_var``
    unknown, C_s the still fit's; k' the variance factor of the fix's ``residuals`` (:func:`fix_residuals`)
    with the joint cost at the beacon level, 1 when not ``scale``). Tried only when those residuals show a
    misfit: their beacon-level chi-square beyond ``lr_min`` and its 99.9 % quantile. ``pose`` the still
    fix both fits start from."""
    if not (residuals[2] > lr_min and residuals[3] >= 1
            and residuals[2] > _core.chi2_quantile_upper(int(residuals[3]), 1e-3)):
        return None   # no misfit at the fix (module docstring, "Scan skew")
    obs = np.ascontiguousarray(np.column_stack([detections.range, detections.bearing,
                                                np.asarray(detections.cov).reshape(-1, 4)[:, [0, 1, 3]]]), float)
    assign = [int(a) for a in beacon_of_detection]
    xy = np.ascontiguousarray(beacon_xy, float)
    mount = np.ascontiguousarray(T_base_laser, float)
    t = np.ascontiguousarray(times, float)
    start = np.ascontiguousarray(pose, float)
    still = _core.fit_with_motion(start, obs, t, assign, xy, mount, float(time_increment), 0.0, 0.0, 0.0, 0.0)
    S = np.asarray(S_u, float).ravel()
    joint = _core.fit_with_motion(start, obs, t, assign, xy, mount, float(time_increment), *S.tolist())
    if still is None or joint is None:
        return None
    k = variance_factor(residuals[0], residuals[1], joint[2], residuals[3]) if scale else 1.0
    if not ((still[2] - joint[2]) / k > lr_min):
        return None
    if accel_var[0] > 0 and accel_var[1] > 0:
        joint = _core.fit_with_motion(np.ascontiguousarray(joint[0]), obs, t, assign, xy, mount,
                                      float(time_increment), *S.tolist(), float(accel_var[0]), float(accel_var[1]))
        if joint is None:
            return None
        k = variance_factor(residuals[0], residuals[1], joint[2], residuals[3]) if scale else 1.0
    if not (np.isfinite(joint[3]).all() and np.isfinite(still[3]).all()):
        return None
    d = np.asarray(joint[0]) - np.asarray(still[0])
    d[2] = math.remainder(d[2], 2 * math.pi)
    return d, k * (np.asarray(joint[3]) - np.asarray(still[3])), joint[1]


def detection_times(detections, time_increment: float, n_rays: int) -> list:
    """Each detection's time after the stamp (s): its middle ray's, time_increment x (first_ray +
    last_ray) / 2, a run across the seam of a full circle (last_ray < first_ray) unwrapped."""
    out = []
    for f, la in zip(detections.first_ray.tolist(), detections.last_ray.tolist()):
        if la < f:
            la += n_rays
        out.append(time_increment * ((0.5 * (f + la)) % n_rays))
    return out


@dataclass(frozen=True)
class LocalizerSettings:
    """Tuning of the single-scan localizer (written beside results as the resolved config).

    range_sigma: constant range noise (m) replacing the LiDAR model's (None = the model's).
    min_intensity: > 0 keeps only beacons whose mean return intensity reaches it (retro-reflectors).
    prior_sigma_xy, prior_sigma_theta: 1-sigma uncertainty of an ``--initial-pose`` (m, rad).
    motion_sigma_xy, motion_sigma_theta: uncertainty added to the previous fix per scan when it is
    used as the prior of the next scan with no odometry (m, rad).
    prior_gate_chi2: 2-dof chi-square gate of the association with a prior (13.82 = 99.9 %).
    min_beacons: fewest beacons for a fix (2: range+bearing to two beacons fix the pose).
    max_prior_sigma_theta: in a sequence, a prior whose heading uncertainty grows past this (rad) after
    scans without a fix is dropped: it could no longer tell a symmetric layout's twins apart.
    scale_covariance: report the covariance times its a posteriori variance factor (module docstring);
    False: the fit's covariance from the given range noise alone.
    max_speed, max_omega: the robot's speed (m/s) and turn rate (rad/s) bounds during a scan when no
    velocity is known (a single scan, ``--tracker none``, the first scans of a sequence): their skew
    enters the covariance (module docstring, "Scan skew"); 0 for a robot known to stand still.
    max_acceleration, max_angular_acceleration: the bounds (m/s^2, rad/s^2) of the body acceleration
    during a scan that the joint pose-velocity fit of a scan with no velocity allows for (module
    docstring, "Scan skew": its prior variance max^2 / 3); 0: constant velocity over the sweep.
    motion_fit_lr: with no velocity known, the joint fit replaces the still fit when it lowers the
    detections' cost by more than this times its variance factor (a likelihood-ratio test of u's 2
    unknowns; 41.4 = -2 ln 1e-9, the chi-square tail of 1e-9 at 2 dof, loose because the detections'
    covariances are optimistic); negative: never (the still fit with the skew of S_u in its covariance).
    velocity_tau: in a sequence (``--tracker prior``), the velocity that deskews the next scan is the
    difference of consecutive ``ok`` fixes smoothed exponentially over this time (s), as the EKF's
    no-odometry model (``TrackerSettings.velocity_tau``; shorter here, since the velocity is measured
    on the raw fixes and does not feed back: :class:`VelocityEstimate`).
    """

    range_sigma: Optional[float] = None
    min_intensity: float = 0.0
    prior_sigma_xy: float = 0.25
    prior_sigma_theta: float = 0.5
    motion_sigma_xy: float = 0.15
    motion_sigma_theta: float = 0.5
    prior_gate_chi2: float = 13.82
    min_beacons: int = 2
    max_prior_sigma_theta: float = math.pi / 2
    scale_covariance: bool = True
    max_speed: float = 0.5
    max_omega: float = 1.0
    max_acceleration: float = 0.5
    max_angular_acceleration: float = 2.0
    motion_fit_lr: float = 41.44653167389282
    velocity_tau: float = 0.2

    def __post_init__(self):
        if self.range_sigma is not None and not (math.isfinite(self.range_sigma) and self.range_sigma > 0):
            raise ValueError(f"range_sigma must be a positive number of metres, got {self.range_sigma!r}")
        for name in ("prior_sigma_xy", "prior_sigma_theta", "motion_sigma_xy", "motion_sigma_theta",
                     "prior_gate_chi2", "max_prior_sigma_theta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        if int(self.min_beacons) < 2:
            raise ValueError("min_beacons must be at least 2")
        if not math.isfinite(self.motion_fit_lr):
            raise ValueError(f"motion_fit_lr must be finite, got {self.motion_fit_lr!r}")
        for name in ("max_speed", "max_omega", "max_acceleration", "max_angular_acceleration"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        if not (math.isfinite(self.velocity_tau) and self.velocity_tau > 0):
            raise ValueError(f"velocity_tau must be positive and finite, got {self.velocity_tau!r}")

    def unknown_velocity_cov(self) -> np.ndarray:
        """S_u (2, 2) of an unknown velocity: diag(max_speed^2, max_omega^2) / 3 (module docstring)."""
        return np.diag([self.max_speed ** 2 / 3.0, self.max_omega ** 2 / 3.0])

    def acceleration_var(self) -> tuple:
        """The joint fit's prior variances (dv/dt, domega/dt) of the acceleration: max^2 / 3 each."""
        return (self.max_acceleration ** 2 / 3.0, self.max_angular_acceleration ** 2 / 3.0)


@dataclass
class Fix:
    """One scan's result: T_map_base ``pose`` (3,) (NaN when no_fix), covariance ``cov`` (3, 3) (already
    times ``variance_factor``), ``status`` ok/ambiguous/no_fix, beacons used, hypotheses counted, and
    what the scan showed."""

    stamp: float
    pose: np.ndarray
    cov: np.ndarray
    status: str
    n_beacons: int
    n_hypotheses: int
    n_detections: int
    source: str
    detections: Optional[Detections] = None
    beacon_of_detection: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    variance_factor: float = 1.0    # k: cov = k * the fit's covariance (module docstring)
    residuals: tuple = (0.0, 0, 0.0, 0)   # (chi2_rays, dof_rays, chi2_beacons, dof_beacons) behind k
    velocity: Optional[tuple] = None      # u = (v, omega) the fix was deskewed by (None: unknown, not deskewed)
    skew_cov: Optional[np.ndarray] = None  # G S_u G^T (3, 3) included in cov (module docstring); None: none
    skew_gain: Optional[np.ndarray] = None   # G (3, 2): the pose's sensitivity to u (None: not computed)
    skew_shift: Optional[np.ndarray] = None  # A (z(u) - z) (3,) added to the pose by the deskew (None: none)
    motion_velocity: Optional[tuple] = None  # u = (v, omega) of the joint pose-velocity fit reported (None: still fit)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def has_pose(self) -> bool:
        return self.status != "no_fix"


def _symmetric(c: list, rtol: float = 1e-9, atol: float = 1e-12) -> bool:
    """The 3x3 matrix c (9 finite floats, row-major) equals its transpose within numpy.allclose's
    |c_ij - c_ji| <= atol + rtol |c_ji| (plain floats: numpy's per-call cost is most of a fix's)."""
    return all(abs(c[3 * i + j] - c[3 * j + i]) <= atol + rtol * abs(c[3 * j + i])
               for i in range(3) for j in range(3) if i != j)


def _positive_definite(c: list) -> bool:
    """The symmetrised 3x3 matrix c (9 floats, row-major) has a Cholesky factor (every pivot > 0)."""
    a00, a01, a02 = c[0], 0.5 * (c[1] + c[3]), 0.5 * (c[2] + c[6])
    a11, a12, a22 = c[4], 0.5 * (c[5] + c[7]), c[8]
    if not a00 > 0:
        return False
    l10, l20 = a01 / a00, a02 / a00
    d1 = a11 - l10 * a01
    if not d1 > 0:
        return False
    l21 = (a12 - l20 * a01) / d1
    return a22 - l20 * a02 - l21 * (a12 - l20 * a01) > 0


def _pose_or_nan(d: dict) -> tuple[np.ndarray, np.ndarray]:
    """The fix's pose (3,) and covariance (3, 3), or NaN for both when there is no fix, a value is not
    finite or the covariance is not positive semi-definite (the compiled side already guarantees it;
    checked again here, the eigenvalues only when the cheap Cholesky test fails)."""
    x, y, th = d["x"], d["y"], d["theta"]
    cov = np.asarray(d["cov"], float).reshape(3, 3)
    c = cov.ravel().tolist()
    if d["status"] == 2 or not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)) \
            or not all(math.isfinite(v) for v in c) \
            or not (_positive_definite(c) or np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() >= 0):
        return np.full(3, np.nan), np.full((3, 3), np.nan)
    return np.array([x, y, th], float), cov


def _check_lidar(lidar: LidarModel) -> None:
    """A ValueError naming the field for a LiDAR model no scan can come from (checked before the
    compiled side divides by the increment or casts NaN to a ray count)."""
    if not isinstance(lidar, LidarModel):
        raise TypeError(f"lidar: expected a beaconloc.model.sensors.LidarModel, got {type(lidar).__name__}")
    if int(lidar.n_rays) != lidar.n_rays or lidar.n_rays < 3:
        raise ValueError(f"lidar {lidar.name!r}: n_rays must be an integer >= 3, got {lidar.n_rays!r}")
    if not (math.isfinite(lidar.angle_min) and math.isfinite(lidar.angle_increment) and lidar.angle_increment != 0):
        raise ValueError(f"lidar {lidar.name!r}: angle_min {lidar.angle_min!r}, angle_increment "
                         f"{lidar.angle_increment!r}: expected finite angles and a non-zero increment")
    if not math.isfinite(lidar.range_min) or not lidar.range_max > lidar.range_min:
        raise ValueError(f"lidar {lidar.name!r}: range_min {lidar.range_min!r}, range_max {lidar.range_max!r}: "
                         "expected a finite range_min below range_max (inf allowed)")
    mount = tuple(lidar.T_base_laser)
    if len(mount) != 3 or not all(math.isfinite(float(v)) for v in mount):
        raise ValueError(f"lidar {lidar.name!r}: T_base_laser must be three finite numbers (x, y, yaw), got {mount!r}")


class VelocityEstimate:
    """The body velocity u = (v, omega) of a sequence of fixes and its covariance S_u, for deskewing the
    next scan (``localize --tracker prior``).

    Measurement. Each fix is p = r + G u (r the scan's fix taken at the stamp, G its skew sensitivity,
    module docstring), so the relative motion of two consecutive ``ok`` fixes over dt, in the earlier
    one's frame, is (v dt, ., omega dt) ~ rel(r_prev, r) + B u, B = Rot(-theta_prev) (G - G_prev): its
    forward and heading rows give u_meas = (dt I - B_2)^-1 rel_2 (dt I - B_2 singular: rel_2 / dt). Taken
    from the raw fixes r rather than the deskewed ones, u_meas does not depend on the u that deskewed
    them: no feedback from one scan's deskew into the next scan's velocity.
    Smoothing. u <- u + a (u_meas - u), a = 1 - exp(-dt / velocity_tau) (the first u_meas taken as is).
    Rows that are not ``ok`` keep u (the next ok fix measures over the longer dt); a gap of more than
    ``max_gap`` s since the last ok fix forgets it. Jumps: with no u, a u_meas becomes u only when the
    next one confirms it (within ``confirm_share`` of max_speed / max_omega, and within twice the
    bounds): one difference of two fixes cannot tell a motion from a teleported robot, two consistent
    ones can; with a u, an innovation beyond ``jump_sigmas`` standard deviations of S_u is a jump: u is
    forgotten and measured again.
    Uncertainty. S_u = diag of the mean squared one-step innovations (u_meas - u before the update: what
    deskewing a scan by the previous u got wrong), averaged with the unknown-velocity variance
    (settings max_speed, max_omega) counted as one sample and over the last ~ ``var_window`` s: from
    the bounds while little is known, the observed error once it is."""

    max_gap = 1.0
    var_window = 2.0
    jump_sigmas = 5.0
    confirm_share = 0.25

    def __init__(self, settings: LocalizerSettings):
        self.settings = settings
        self.u = None
        self._last = None       # (stamp, raw pose r, G) of the last ok fix
        self._var = None        # S_u diagonal
        self._n = 0             # innovations averaged into _var
        self._candidate = None  # a first u_meas, waiting to be confirmed

    def current(self) -> tuple:
        """(velocity, velocity_cov) for :meth:`Localizer.localize`: (None, None) while unknown."""
        if self.u is None:
            return None, None
        return self.u, np.diag(self._var)

    def _forget(self) -> None:
        self.u, self._last, self._var, self._n, self._candidate = None, None, None, 0, None

    def update(self, fix: "Fix") -> None:
        if self._last is not None and fix.stamp - self._last[0] > self.max_gap:
            self._forget()
        if fix.status != "ok":
            return
        G = np.zeros((3, 2)) if fix.skew_gain is None else fix.skew_gain
        r = fix.pose - (0.0 if fix.skew_shift is None else fix.skew_shift)
        last, self._last = self._last, (fix.stamp, r, G)
        if last is None or not fix.stamp - last[0] > 1e-6:
            return
        dt = fix.stamp - last[0]
        r0 = last[1]
        c, s = math.cos(r0[2]), math.sin(r0[2])
        dx, dy = r[0] - r0[0], r[1] - r0[1]
        rel = np.array([c * dx + s * dy, math.remainder(r[2] - r0[2], 2 * math.pi)])
        dG = G - last[2]
        B = np.array([c * dG[0] + s * dG[1], dG[2]])          # forward and heading rows of Rot(-theta) dG
        M = dt * np.eye(2) - B
        try:
            m = np.linalg.solve(M, rel)
        except np.linalg.LinAlgError:
            m = rel / dt
        if not np.isfinite(m).all():
            m = rel / dt
        st = self.settings
        if self.u is None:
            c = self._candidate
            self._candidate = (float(m[0]), float(m[1]))
            if c is not None and abs(m[0] - c[0]) <= self.confirm_share * st.max_speed \
                    and abs(m[1] - c[1]) <= self.confirm_share * st.max_omega \
                    and abs(m[0]) <= 2.0 * st.max_speed and abs(m[1]) <= 2.0 * st.max_omega:
                self.u, self._var, self._n = self._candidate, np.diag(st.unknown_velocity_cov()).copy(), 1
                self._candidate = None
            return
        innov = np.array([m[0] - self.u[0], m[1] - self.u[1]])
        if np.any(innov ** 2 > self.jump_sigmas ** 2 * self._var):
            self.u, self._var, self._n = None, None, 0     # a jump (the robot was moved): start again
            self._candidate = (float(m[0]), float(m[1]))
            return
        self._n += 1
        w = 1.0 / min(self._n, max(self.var_window / dt, 2.0))
        self._var = self._var + w * (innov ** 2 - self._var)
        a = 1.0 - math.exp(-dt / self.settings.velocity_tau)
        self.u = (float(self.u[0] + a * innov[0]), float(self.u[1] + a * innov[1]))


class Localizer:
    """Single-scan localizer for one map and one LiDAR (its geometry, mounting and noise)."""

    def __init__(self, beacon_map: Map, lidar: LidarModel, settings: LocalizerSettings | None = None,
                 detector: DetectorConfig | None = None, identify: IdentifyConfig | None = None):
        _check_lidar(lidar)
        self.map = beacon_map
        self.settings = settings or LocalizerSettings()
        noise_free = False
        if self.settings.range_sigma is not None:
            lidar = lidar.with_(noise=RangeNoise(constant=self.settings.range_sigma))
        elif lidar.noise.is_zero:
            lidar = lidar.with_(noise=RangeNoise(constant=0.001))  # noise-free data: weights need a scale
            noise_free = True
        self.lidar = lidar
        if len(beacon_map.beacons) < 2:
            raise ValueError(f"{beacon_map.source}: a map needs at least 2 beacons to localize")
        radii = np.unique(beacon_map.beacon_radii)
        if radii.size != 1:
            raise ValueError(f"{beacon_map.source}: beacons of several radii ({', '.join(f'{r:g}' for r in radii)}) "
                             "are not supported by the single-scan detector yet")
        self.detector_config = detector or DetectorConfig.for_lidar(lidar, float(radii[0]),
                                                                    min_intensity=self.settings.min_intensity)
        if noise_free and detector is None:
            self.detector_config.bias_correction = False  # exact rays: the fit has no noise bias to remove
        self.identify_config = identify or IdentifyConfig.for_lidar(lidar)
        ident = asdict(self.identify_config)
        fld = ident.pop("field")
        if fld is None and beacon_map.field is not None:
            fld = beacon_map.field.polygon
        if fld is not None and np.asarray(fld).size:
            ident["field"] = np.ascontiguousarray(np.asarray(fld, float))
        mx, my, myaw = (float(v) for v in lidar.T_base_laser)
        geometry = dict(n_rays=lidar.n_rays, angle_min=lidar.angle_min, angle_increment=lidar.angle_increment,
                        range_min=lidar.range_min, range_max=lidar.range_max, mount_x=mx, mount_y=my, mount_yaw=myaw)
        # the core names beacons by index; the map's (text) ids stay here
        beacons = np.column_stack([np.arange(len(beacon_map.beacons)), beacon_map.beacon_xy,
                                   beacon_map.beacon_radii]).astype(float)
        self._beacon_xy = np.asarray(beacon_map.beacon_xy, float)
        self._beacon_radii = np.asarray(beacon_map.beacon_radii, float)
        self._unknown_velocity_cov = self.settings.unknown_velocity_cov()
        self._unknown_velocity_cov_list = self._unknown_velocity_cov.ravel().tolist()
        self._z_alpha = _normal_quantile(1.0 - VARIANCE_TEST_ALPHA)
        #: True: the variance factor and the skew terms are computed by the compiled core
        #: (``beaconloc/fix_terms.hpp``, one call with the fix); False: by this module's Python functions
        #: (:func:`fix_residuals`, :func:`variance_factor`, :func:`skew_sensitivity`), the reference the
        #: compiled side is tested against (tests/test_fix_terms.py). Both give the same fix to rounding.
        self.terms_in_core = True
        self._core = _core.ScanLocalizer(geometry, self.detector_config.to_core(), ident,
                                         np.ascontiguousarray(beacons), float(self.settings.prior_gate_chi2),
                                         int(self.settings.min_beacons))

    # -- priors -----------------------------------------------------------------------------------
    def initial_prior_cov(self) -> np.ndarray:
        s = self.settings
        return np.diag([s.prior_sigma_xy ** 2, s.prior_sigma_xy ** 2, s.prior_sigma_theta ** 2])

    def motion_cov(self) -> np.ndarray:
        s = self.settings
        return np.diag([s.motion_sigma_xy ** 2, s.motion_sigma_xy ** 2, s.motion_sigma_theta ** 2])

    # -- one scan ---------------------------------------------------------------------------------
    def _check_scan(self, scan: Scan) -> None:
        if not isinstance(scan, Scan):
            raise TypeError(f"scan: expected a beaconloc.model.scan.Scan, got {type(scan).__name__} "
                            "(for an array of ranges use Scan.from_model(lidar, stamp, ranges) or localize_batch)")
        if scan.n_rays != self.lidar.n_rays:
            raise ValueError(f"scan at {scan.stamp}: {scan.n_rays} rays, the LiDAR model has {self.lidar.n_rays}")
        if abs(scan.angle_min - self.lidar.angle_min) > 1e-6 or \
                abs(scan.angle_increment - self.lidar.angle_increment) > 1e-9:
            raise ValueError(f"scan at {scan.stamp}: angles ({scan.angle_min}, {scan.angle_increment}) differ from "
                             f"the LiDAR model's ({self.lidar.angle_min}, {self.lidar.angle_increment})")

    def localize(self, scan: Scan, prior=None, prior_cov=None, velocity=None, velocity_cov=None) -> Fix:
        """Localize one scan; ``prior`` (3,) T_map_base with ``prior_cov`` (3, 3) (default: the
        initial-pose uncertainty of the settings). ``velocity`` u = (v, omega) (m/s, rad/s) during the
        scan with ``velocity_cov`` S_u (2, 2) (default 0): the fix is deskewed by u and its covariance
        gets the skew of S_u; None: unknown within the settings' max_speed / max_omega (module
        docstring, "Scan skew")."""
        self._check_scan(scan)
        ranges = np.ascontiguousarray(scan.ranges, float)
        inten = None
        if self.detector_config.min_intensity > 0:
            if scan.intensities.size != scan.n_rays:
                raise ValueError(f"scan at {scan.stamp}: intensity gating asked for, but the scan has no intensities")
            inten = np.ascontiguousarray(scan.intensities, float)
        if prior is not None:
            prior = np.asarray(prior, float)
            if prior.size != 3:
                raise ValueError(f"prior: expected 3 values (x, y, theta), got shape {prior.shape}")
            prior = prior.reshape(3)
            if not np.isfinite(prior).all():
                raise ValueError(f"prior pose must be finite, got {prior}")
            prior_cov = self.initial_prior_cov() if prior_cov is None else np.asarray(prior_cov, float)
            if prior_cov.shape != (3, 3):
                raise ValueError(f"prior_cov: expected shape (3, 3), got {prior_cov.shape}")
            if not np.isfinite(prior_cov).all():
                raise ValueError("prior covariance must be finite")
            c = prior_cov.ravel().tolist()
            if not _symmetric(c) or not (
                    _positive_definite(c)
                    or np.linalg.eigvalsh(0.5 * (prior_cov + prior_cov.T)).min() >= 0):
                raise ValueError(f"prior covariance must be symmetric positive semi-definite, got {prior_cov.tolist()}")
            prior_cov = np.ascontiguousarray(prior_cov)
        if self.terms_in_core:
            return self._localize_in_core(scan, ranges, inten, prior, prior_cov, velocity, velocity_cov)
        S_d = self._unknown_velocity_cov if velocity is None else (
            np.zeros((2, 2)) if velocity_cov is None else np.asarray(velocity_cov, float).reshape(2, 2))
        u_d = None if velocity is None else (float(velocity[0]), float(velocity[1]))
        d = self._core.localize(ranges, inten, prior, prior_cov, float(scan.time_increment), u_d,
                                *S_d.ravel().tolist())
        pose, cov = _pose_or_nan(d)
        status = STATUS_NAMES[d["status"]] if np.isfinite(pose).all() else "no_fix"
        det = Detections._from_core(d["detections"])
        assoc = np.asarray(d["beacon_of_detection"], int)
        k, res = 1.0, (0.0, 0, 0.0, 0)
        if status != "no_fix" and self.settings.scale_covariance:
            res = fix_residuals(pose, det, assoc, self._beacon_xy, self._beacon_radii, self.lidar.T_base_laser)
            k = variance_factor(*res)
            if k != 1.0:
                cov = cov * k
        u, skew_cov, gain, shift, u_fit = None, None, None, None, None
        if status != "no_fix" and scan.time_increment > 0:
            if velocity is None:
                S_u = self._unknown_velocity_cov
            else:
                u = (float(velocity[0]), float(velocity[1]))
                S_u = np.zeros((2, 2)) if velocity_cov is None else np.asarray(velocity_cov, float).reshape(2, 2)
            if u is not None or S_u.any():
                tau = detection_times(det, scan.time_increment, scan.n_rays)
                sk = skew_sensitivity(pose, det, assoc, self._beacon_xy, self.lidar.T_base_laser, tau, u)
                if sk is not None:
                    G, dpose = sk
                    gain, shift = G, dpose
                    skew_cov = G @ S_u @ G.T
                    mf = None if u is not None or self.settings.motion_fit_lr < 0 else motion_fit(
                        pose, det, assoc, self._beacon_xy, self.lidar.T_base_laser, tau, scan.time_increment, S_u,
                        self.settings.acceleration_var(),
                        res if self.settings.scale_covariance else fix_residuals(
                            pose, det, assoc, self._beacon_xy, self._beacon_radii, self.lidar.T_base_laser),
                        self.settings.motion_fit_lr, self.settings.scale_covariance)
                    if mf is not None:
                        dpose, skew_cov, u_fit = mf
                        shift = dpose
                    pose = pose + dpose
                    pose[2] = math.remainder(pose[2], 2 * math.pi)
                    cov = cov + skew_cov
        return Fix(stamp=float(scan.stamp), pose=pose, cov=cov, status=status,
                   n_beacons=int(d["n_beacons"]) if status != "no_fix" else 0, n_hypotheses=int(d["n_hypotheses"]),
                   n_detections=int(d["n_detections"]), source=SOURCE_NAMES[d["source"]],
                   detections=det, beacon_of_detection=assoc, variance_factor=k, residuals=res,
                   velocity=u, skew_cov=skew_cov, skew_gain=gain, skew_shift=shift, motion_velocity=u_fit)

    def _localize_in_core(self, scan: Scan, ranges, inten, prior, prior_cov, velocity, velocity_cov) -> Fix:
        """:meth:`localize` (its arguments checked) with the fix's terms computed by the compiled core."""
        u, S_u = None, self._unknown_velocity_cov_list
        if scan.time_increment > 0 and velocity is not None:
            u = (float(velocity[0]), float(velocity[1]))
            S_u = [0.0] * 4 if velocity_cov is None else np.asarray(velocity_cov, float).reshape(2, 2).ravel().tolist()
        d = self._core.localize_fix(ranges, inten, prior, prior_cov, float(scan.time_increment), u, *S_u,
                                    bool(self.settings.scale_covariance), self._z_alpha, VARIANCE_PRIOR_DOF,
                                    float(self.settings.motion_fit_lr), *self.settings.acceleration_var())
        pose, cov = _pose_or_nan(d)
        status = STATUS_NAMES[d["status"]] if np.isfinite(pose).all() else "no_fix"
        k, res = 1.0, (0.0, 0, 0.0, 0)
        skew_cov, gain, shift, u_fit = None, None, None, None
        if status != "no_fix":
            u_fit = d["motion_velocity"]
            pose, cov = d["pose_out"], d["cov_out"]
            if d["residuals"] is not None:
                res, k = d["residuals"], d["variance_factor"]
            if d["skew"] is not None:
                gain, shift, skew_cov = d["skew"]
        else:
            u = None
        return Fix(stamp=float(scan.stamp), pose=pose, cov=cov, status=status,
                   n_beacons=int(d["n_beacons"]) if status != "no_fix" else 0, n_hypotheses=int(d["n_hypotheses"]),
                   n_detections=int(d["n_detections"]), source=SOURCE_NAMES[d["source"]],
                   detections=Detections._from_core(d["detections"]),
                   beacon_of_detection=np.asarray(d["beacon_of_detection"], int), variance_factor=k, residuals=res,
                   velocity=u, skew_cov=skew_cov, skew_gain=gain, skew_shift=shift, motion_velocity=u_fit)

    def global_hypotheses(self, scan: Scan, observations) -> list:
        """Global identification of ``observations`` (N, 5) rows [range, bearing, var_range,
        cov_range_bearing, var_bearing] seen in ``scan`` (e.g. its detections after deskew), re-scored
        with the scan's own negative information; :class:`beaconloc.pipeline.identify.Hypothesis` list, best
        first (empty: none). Every hypothesis returned is equally good."""
        from beaconloc.pipeline.identify import Hypothesis

        self._check_scan(scan)
        obs = np.asarray(observations, float)
        if obs.ndim == 1 and obs.size == 5:
            obs = obs[None]
        if obs.ndim != 2 or obs.shape[1] != 5:
            raise ValueError(f"observations: expected shape (N, 5) [range, bearing, var_range, cov_range_bearing, "
                             f"var_bearing], got {obs.shape}")
        if not np.isfinite(obs).all():
            raise ValueError("observations: every value must be finite")
        r, vr, crb, vb = obs[:, 0], obs[:, 2], obs[:, 3], obs[:, 4]
        bad = ~((r > 0) & (vr > 0) & (vb > 0) & (vr * vb - crb * crb > 0))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"observations[{i}]: need range > 0 and a positive definite (range, bearing) "
                             f"covariance, got {obs[i].tolist()}")
        obs = np.ascontiguousarray(obs)
        ids = self.map.beacon_ids
        out = []
        inten = None
        if scan.intensities.size == scan.n_rays:
            inten = np.ascontiguousarray(scan.intensities, float)
        for h in self._core.global_hypotheses(np.ascontiguousarray(scan.ranges, float), obs, inten):
            b = np.asarray(h["beacon_of_obs"], int)
            out.append(Hypothesis(pose=np.asarray(h["pose"], float), cov=np.asarray(h["cov"], float),
                                  cost=float(h["cost"]), beacon_of_obs=b,
                                  beacon_ids=np.where(b >= 0, ids[np.maximum(b, 0)], ""),
                                  n_matched=int(h["n_matched"]), n_missed=int(h["n_missed"]),
                                  score=float(h["n_matched"] - h["n_missed"])))
        return out

    def localize_batch(self, ranges, intensities=None) -> dict:
        """Many scans (N, n_rays), each with no prior: dict of pose (N,3), cov (N,3,3), status (N,) str,
        n_beacons, n_hypotheses, n_detections."""
        r = np.ascontiguousarray(np.asarray(ranges, float))
        if r.ndim != 2 or r.shape[1] != self.lidar.n_rays:
            raise ValueError(f"ranges: expected shape (N, {self.lidar.n_rays}), got {r.shape}")
        inten = None
        if self.detector_config.min_intensity > 0:
            if intensities is None:
                raise ValueError("intensity gating asked for, but no intensities given")
            inten = np.ascontiguousarray(np.asarray(intensities, float))
        d = self._core.localize_batch(r, inten)
        status = np.asarray(d["status"])
        pose = np.asarray(d["pose"]).copy()
        cov = np.asarray(d["cov"]).copy()
        pose[status == 2] = np.nan
        cov[status == 2] = np.nan
        return dict(pose=pose, cov=cov, status=np.array(STATUS_NAMES)[status], n_beacons=np.asarray(d["n_beacons"]),
                    n_hypotheses=np.asarray(d["n_hypotheses"]), n_detections=np.asarray(d["n_detections"]))

    # -- a sequence -------------------------------------------------------------------------------
    def localize_sequence(self, scans: Iterable[Scan], initial_pose=None, carry_prior: bool = True) -> Iterator[Fix]:
        """Localize scans in order (``localize --tracker prior``); each ``ok`` fix (or the initial pose) is
        the prior of the next scan, its covariance grown by the settings' motion uncertainty for every
        scan since. An ambiguous fix is never used as a prior: the ambiguity stays until a prior resolves
        it. Each scan is deskewed by the velocity of the previous ``ok`` fixes (:class:`VelocityEstimate`)
        once there is one. ``carry_prior=False`` (``--tracker none``): every scan on its own, nothing carried from one
        scan to the next (``initial_pose`` must then be None)."""
        if not carry_prior:
            if initial_pose is not None:
                raise ValueError("an initial pose is a prior carried into the sequence: it needs carry_prior=True "
                                 "(--tracker prior or ekf)")
            for scan in scans:
                yield self.localize(scan)
            return
        prior = None if initial_pose is None else np.asarray(initial_pose, float).reshape(3)
        prior_cov = None if prior is None else self.initial_prior_cov()
        vel = VelocityEstimate(self.settings)
        for scan in scans:
            fix = self.localize(scan, prior, prior_cov, *vel.current())
            vel.update(fix)
            if fix.status == "ok":
                prior, prior_cov = fix.pose, fix.cov + self.motion_cov()
            elif prior is not None:
                prior_cov = prior_cov + self.motion_cov()  # the prior ages with every scan without a fix
                if prior_cov[2, 2] > self.settings.max_prior_sigma_theta ** 2:
                    prior, prior_cov = None, None  # too old to tell a symmetric twin apart: let it go
            yield fix

    def resolved_config(self) -> dict:
        """Everything that shaped the results, for writing beside them."""
        return {"map": self.map.name, "map_source": self.map.source, "beacon_ids": list(self.map.ids),
                "lidar": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.lidar).items()},
                "settings": asdict(self.settings), "detector": self.detector_config.to_dict(),
                "identify": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                             for k, v in asdict(self.identify_config).items()}}


__all__ = ["Localizer", "LocalizerSettings", "Fix", "STATUS_NAMES", "variance_factor", "fix_residuals",
           "chi2_quantile", "skew_sensitivity", "motion_fit", "detection_times", "VelocityEstimate"]
