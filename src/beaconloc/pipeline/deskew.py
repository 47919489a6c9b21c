"""Scan deskew: move every return of a rotating LiDAR from the laser frame at its own time into the
laser frame at the scan stamp (C++: beaconloc/deskew.hpp).

Symbols
    ranges[i], angles[i]   return i in the laser frame at time times[i] (s after the stamp)
    T_s_i                  base pose at times[i] relative to the base at the stamp (n, 3)
    T_base_laser           the laser's mounting
    p_stamp = T_base_laser^-1 T_s_i T_base_laser p_i;  output (|p_stamp|, atan2 p_stamp)
The output is a non-uniform fan (per-ray angles) for a detector that takes angles per ray. NaN in,
NaN out. With constant body velocities (v, omega) over the scan, T_s_i is the exact arc.
"""
from __future__ import annotations

import numpy as np

from beaconloc import _core
from beaconloc.pipeline.ekf import as_observations, as_pose

__all__ = ["deskew_scan", "deskew_scan_poses", "deskew", "relative_poses", "constant_velocity_pose",
           "deskew_observations"]


def _vec(a, name, n=None):
    v = np.ascontiguousarray(np.asarray(a, dtype=np.float64).reshape(-1)) if np.ndim(a) <= 1 else None
    if v is None:
        raise ValueError(f"{name} must be 1-D, got shape {np.shape(a)}")
    if n is not None and v.size != n:
        raise ValueError(f"{name} has {v.size} values, expected {n}")
    return v


def _finite(x, name):
    x = float(x)
    if not np.isfinite(x):
        raise ValueError(f"{name} must be finite, got {x!r}")
    return x


def deskew_scan(ranges, angles, times, v: float, omega: float, T_base_laser=(0.0, 0.0, 0.0)):
    """Deskew with constant body velocities (v m/s, omega rad/s). Returns (ranges, angles)."""
    r = _vec(ranges, "ranges")
    return _core.deskew_scan(r, _vec(angles, "angles", r.size), _vec(times, "times", r.size),
                             _finite(v, "v"), _finite(omega, "omega"), as_pose(T_base_laser, "T_base_laser"))


def deskew_scan_poses(ranges, angles, poses, T_base_laser=(0.0, 0.0, 0.0)):
    """Deskew with per-ray base poses (n, 3) relative to the stamp pose. Returns (ranges, angles)."""
    r = _vec(ranges, "ranges")
    p = np.ascontiguousarray(np.asarray(poses, dtype=np.float64))
    if p.shape != (r.size, 3):
        raise ValueError(f"poses must have shape ({r.size}, 3), got {p.shape}")
    return _core.deskew_scan_poses(r, _vec(angles, "angles", r.size), p, as_pose(T_base_laser, "T_base_laser"))


def deskew(scan, v: float, omega: float, T_base_laser=(0.0, 0.0, 0.0)):
    """Deskew a :class:`beaconloc.model.scan.Scan` (no-return encodings become NaN) with constant velocities."""
    times = scan.time_increment * np.arange(scan.n_rays)
    return deskew_scan(scan.normalized_ranges(), scan.angles(), times, v, omega, T_base_laser)


def constant_velocity_pose(v: float, omega: float, t: float) -> np.ndarray:
    """Base pose (3,) after t s at constant (v, omega), relative to the start (exact arc)."""
    return _core.constant_velocity_pose(_finite(v, "v"), _finite(omega, "omega"), _finite(t, "t"))


def relative_poses(odom_times, odom_poses, ray_times, stamp: float) -> np.ndarray:
    """Per-ray base poses relative to the stamp, T_s_i = T_odom_base(stamp)^-1 T_odom_base(t_i), from
    odometry poses (m, 3) at increasing odom_times (m,), linearly interpolated (heading unwrapped).
    Rays outside the odometry's time span get NaN poses (their returns become NaN)."""
    t = _vec(odom_times, "odom_times")
    P = np.asarray(odom_poses, dtype=np.float64)
    if P.shape != (t.size, 3):
        raise ValueError(f"odom_poses must have shape ({t.size}, 3), got {P.shape}")
    if t.size < 2 or not np.all(np.diff(t) > 0) or not np.all(np.isfinite(P)):
        raise ValueError("need >= 2 finite odometry poses at strictly increasing times")
    th = np.unwrap(P[:, 2])

    def interp(q):
        q = np.asarray(q, dtype=np.float64)
        out = np.stack([np.interp(q, t, P[:, 0]), np.interp(q, t, P[:, 1]), np.interp(q, t, th)], axis=-1)
        out[(q < t[0]) | (q > t[-1]) | ~np.isfinite(q)] = np.nan
        return out

    rt = _vec(ray_times, "ray_times")
    s = interp(np.array([float(stamp)]))[0]
    if not np.all(np.isfinite(s)):
        raise ValueError(f"stamp {stamp} is outside the odometry's time span [{t[0]}, {t[-1]}]")
    q = interp(rt)
    c, si = np.cos(s[2]), np.sin(s[2])
    dx, dy = q[:, 0] - s[0], q[:, 1] - s[1]
    rel = np.stack([c * dx + si * dy, -si * dx + c * dy, np.angle(np.exp(1j * (q[:, 2] - s[2])))], axis=-1)
    return np.ascontiguousarray(rel)


def deskew_observations(observations, T_base_laser=(0.0, 0.0, 0.0), *, times=None, v=None, omega=None,
                        poses=None):
    """Move range+bearing observations (n, 5) made at their own times into the stamp laser frame, the
    covariance carried along. Give either ``poses`` (n, 3) = T_basestamp_baseobs, or ``times`` (n,) with
    constant velocities ``v``, ``omega``. Returns (observations (n, 5), moved (n,) bool); range-only and
    bearing-only rows are returned unchanged with moved False."""
    o = as_observations(observations)
    if poses is None:
        if times is None or v is None or omega is None:
            raise ValueError("give poses=(n, 3), or times=, v= and omega=")
        p = _core.constant_velocity_poses(_finite(v, "v"), _finite(omega, "omega"), _vec(times, "times", len(o)))
    else:
        p = np.ascontiguousarray(np.asarray(poses, dtype=np.float64))
        if p.shape != (len(o), 3):
            raise ValueError(f"poses must have shape ({len(o)}, 3), got {p.shape}")
    return _core.deskew_observations(o, p, as_pose(T_base_laser, "T_base_laser"))
