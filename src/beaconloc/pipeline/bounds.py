"""Ray-level accuracy limits: the Cramer-Rao bound of a pose from every beacon ray, and the
"oracle" estimator that reaches it (every beacon ray, true association, started at the truth).

Model of one ray k of a scan taken from the robot pose T_map_base = (x, y, theta) with the laser
mounted at T_base_laser = (m_x, m_y, m_yaw):
    laser origin   o   = (x, y) + R(theta) (m_x, m_y)
    ray direction  u_k = (cos phi_k, sin phi_k),  phi_k = theta + m_yaw + a_k   (a_k: ray angle, laser frame)
    to the centre  d   = c_j - o               (c_j: centre of the beacon j that ray k hits, radius R_j)
    s = u_k . d,   w = sqrt(s^2 - |d|^2 + R_j^2)
    predicted range rho_k = s - w              (the near intersection of ray k with the circle)
    measured  z_k = rho_k + e_k,  e_k ~ N(0, sigma(rho_k)^2)
Derivatives: d rho/d o = -u - (d - s u)/w,  d rho/d phi = (u_perp . d)(1 - s/w),  u_perp = (-sin phi, cos phi);
d o/d theta = R'(theta) (m_x, m_y), d phi/d theta = 1.
Fisher information J = sum_k g_k g_k^T / sigma_k^2 with g_k = d rho_k / d (x, y, theta); the bound on
any unbiased estimator's covariance is J^-1: position RMSE >= sqrt(J^-1_xx + J^-1_yy), heading RMSE
>= sqrt(J^-1_thth).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from beaconloc.model.sensors import LidarModel


def _ray_model(pose, angles, centres, radii, T_base_laser):
    """rho (K,), jacobian (K, 3), valid (K,) for rays with angles (K,) hitting circles centres (K, 2)."""
    x, y, th = pose
    mx, my, myaw = T_base_laser
    c, s_ = np.cos(th), np.sin(th)
    o = np.array([x + c * mx - s_ * my, y + s_ * mx + c * my])
    do_dth = np.array([-s_ * mx - c * my, c * mx - s_ * my])
    phi = th + myaw + angles
    u = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    up = np.stack([-np.sin(phi), np.cos(phi)], axis=1)
    d = centres - o
    s = np.einsum("ij,ij->i", u, d)
    disc = s * s - np.einsum("ij,ij->i", d, d) + radii * radii
    valid = (disc > 0) & (s > 0)
    w = np.sqrt(np.where(valid, disc, 1.0))
    rho = s - w
    drho_do = -u - (d - s[:, None] * u) / w[:, None]
    drho_dphi = np.einsum("ij,ij->i", up, d) * (1.0 - s / w)
    jac = np.column_stack([drho_do[:, 0], drho_do[:, 1], drho_do @ do_dth + drho_dphi])
    return rho, jac, valid


def beacon_rays(pose, lidar: LidarModel, beacons_xy, radii):
    """Indices of the rays that hit a beacon from ``pose`` (nearest beacon along each ray, no other
    occluders) and the beacon each hits: (ray_idx (K,), beacon_idx (K,))."""
    angles = lidar.angles()
    n_b = len(beacons_xy)
    best = np.full(angles.size, np.inf)
    which = np.full(angles.size, -1)
    for j in range(n_b):
        rho, _, valid = _ray_model(pose, angles, np.broadcast_to(beacons_xy[j], (angles.size, 2)),
                                   np.full(angles.size, radii[j]), lidar.T_base_laser)
        ok = valid & (rho < best) & (rho >= lidar.range_min) & (rho <= lidar.range_max)
        best[ok] = rho[ok]
        which[ok] = j
    idx = np.nonzero(which >= 0)[0]
    return idx, which[idx]


def ray_fisher_information(pose, lidar: LidarModel, beacons_xy, radii, noise=None) -> np.ndarray:
    """3x3 Fisher information of the pose from every beacon ray of one scan (range noise ``noise`` or
    the LiDAR's own model)."""
    beacons_xy = np.asarray(beacons_xy, float)
    radii = np.asarray(radii, float)
    noise = lidar.noise if noise is None else noise
    idx, bj = beacon_rays(pose, lidar, beacons_xy, radii)
    if idx.size == 0:
        return np.zeros((3, 3))
    rho, jac, valid = _ray_model(pose, lidar.angles()[idx], beacons_xy[bj], radii[bj], lidar.T_base_laser)
    jac = jac[valid]
    sig = np.maximum(noise.sigma(rho[valid]), 1e-9)
    return (jac / sig[:, None] ** 2).T @ jac


@dataclass
class Bound:
    cov: np.ndarray  # 3x3 J^-1 (inf where the pose is not observable)

    @property
    def pos_rmse(self) -> float:
        return float(np.sqrt(self.cov[0, 0] + self.cov[1, 1]))

    @property
    def theta_rmse(self) -> float:
        return float(np.sqrt(self.cov[2, 2]))


def ray_crlb(pose, lidar: LidarModel, beacons_xy, radii, noise=None) -> Bound:
    """Cramer-Rao bound of the pose from one scan's beacon rays."""
    J = ray_fisher_information(pose, lidar, beacons_xy, radii, noise)
    if np.linalg.matrix_rank(J, tol=1e-12 * max(np.abs(J).max(), 1e-300)) < 3:
        return Bound(np.full((3, 3), np.inf))
    return Bound(np.linalg.inv(J))


def oracle_pose_fit(ranges, ray_idx, beacon_idx, pose0, lidar: LidarModel, beacons_xy, radii, noise=None,
                    iterations: int = 10):
    """Weighted Gauss-Newton on the pose from every beacon ray with the TRUE association (ray k hits
    beacon ``beacon_idx[k]``), started at ``pose0``: the reference estimator of algorithms.md section 3.
    ``ranges`` is the full scan (any no-return entries among ray_idx are skipped)."""
    beacons_xy = np.asarray(beacons_xy, float)
    radii = np.asarray(radii, float)
    noise = lidar.noise if noise is None else noise
    z_all = np.asarray(ranges, float)[ray_idx]
    keep = np.isfinite(z_all) & (z_all > 0)
    ray_idx, beacon_idx, z = ray_idx[keep], beacon_idx[keep], z_all[keep]
    angles = lidar.angles()[ray_idx]
    pose = np.array(pose0, float)
    for _ in range(iterations):
        rho, jac, valid = _ray_model(pose, angles, beacons_xy[beacon_idx], radii[beacon_idx], lidar.T_base_laser)
        if valid.sum() < 3:
            break
        r = (z - rho)[valid]
        J = jac[valid]
        w = 1.0 / np.maximum(noise.sigma(rho[valid]), 1e-9) ** 2
        H = (J * w[:, None]).T @ J
        step = np.linalg.solve(H, (J * w[:, None]).T @ r)
        pose = pose + step
        if np.abs(step).max() < 1e-10:
            break
    pose[2] = (pose[2] + np.pi) % (2 * np.pi) - np.pi
    return pose
