"""Tests of beaconloc.pipeline.deskew: a static scene scanned by a moving robot, deskewed, equals the scan from
the stamp pose (the per-ray poses are simulated analytically here, the ray casting in numpy)."""
import math

import numpy as np
import pytest

from beaconloc.model.scan import Scan
from beaconloc.pipeline.deskew import (
    constant_velocity_pose,
    deskew,
    deskew_observations,
    deskew_scan,
    deskew_scan_poses,
    relative_poses,
)

CIRCLES = np.array([[1.0, 0.5, 0.25], [-0.8, -0.4, 0.15], [0.2, 1.1, 0.1]])  # x, y, radius


def compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def raycast(T_map_laser, angles):
    """Ranges from the laser pose along the angles to the nearest circle (inf = nothing)."""
    a = T_map_laser[2] + np.asarray(angles)
    u = np.stack([np.cos(a), np.sin(a)], axis=-1)
    best = np.full(a.shape, np.inf)
    for cx, cy, R in CIRCLES:
        c = np.array([cx, cy]) - T_map_laser[:2]
        b = u @ c
        disc = b * b - (c @ c - R * R)
        t = b - np.sqrt(np.where(disc >= 0, disc, np.nan))
        with np.errstate(invalid="ignore"):
            hit = (disc >= 0) & (t > 0)
        best = np.where(hit, np.minimum(best, np.where(hit, t, np.inf)), best)
    return best


def on_scene(T_map_laser, r, a):
    p = T_map_laser[:2] + np.stack([r * np.cos(T_map_laser[2] + a), r * np.sin(T_map_laser[2] + a)], axis=-1)
    d = np.min([np.abs(np.hypot(p[:, 0] - cx, p[:, 1] - cy) - R) for cx, cy, R in CIRCLES], axis=0)
    return d


def test_moving_robot_deskewed_equals_stamp_scan():
    T_map_stamp, mount = np.array([0.0, -0.1, 0.3]), np.array([0.08, 0.02, -0.2])
    v, w, n, period = 0.6, 1.5, 720, 1 / 7
    angles = -math.pi + 2 * math.pi * np.arange(n) / n
    times = period * np.arange(n) / n
    ranges = np.array([raycast(compose(compose(T_map_stamp, constant_velocity_pose(v, w, t)), mount), [a])[0]
                       for a, t in zip(angles, times)])
    ranges[~np.isfinite(ranges)] = np.nan
    valid = np.isfinite(ranges)
    assert valid.sum() > 50
    r2, a2 = deskew_scan(ranges, angles, times, v, w, mount)
    assert np.array_equal(np.isnan(r2), ~valid)
    T0 = compose(T_map_stamp, mount)
    assert np.max(on_scene(T0, r2[valid], a2[valid])) < 1e-9
    ref = raycast(T0, a2[valid])
    assert np.max(np.abs(ref - r2[valid])) < 1e-9
    raw = raycast(T0, angles[valid])
    assert np.nanmax(np.abs(np.where(np.isfinite(raw), raw, np.nan) - ranges[valid])) > 0.01  # not vacuous


def test_per_ray_poses_from_interpolated_odometry_match_constant_velocity():
    v, w = 0.4, -0.8
    odom_t = np.linspace(-0.05, 0.3, 15)
    start = np.array([2.0, 1.0, 3.0])
    odom = np.array([compose(start, constant_velocity_pose(v, w, t + 0.05)) for t in odom_t])
    ray_t = np.linspace(0.0, 0.2, 50)
    rel = relative_poses(odom_t, odom, ray_t, stamp=0.0)
    exact = np.array([constant_velocity_pose(v, w, t) for t in ray_t])
    assert np.max(np.abs(rel - exact)) < 2e-4  # linear interpolation of a gentle arc
    r = np.full(50, 1.5)
    a = np.linspace(-1, 1, 50)
    r1, a1 = deskew_scan_poses(r, a, rel, (0.1, 0, 0))
    r2, a2 = deskew_scan(r, a, ray_t, v, w, (0.1, 0, 0))
    assert np.max(np.abs(r1 - r2)) < 1e-3 and np.max(np.abs(a1 - a2)) < 1e-3
    assert np.isnan(relative_poses(odom_t, odom, [0.5], 0.0)).all()  # outside the odometry span


def test_zero_motion_identity_and_scan_helper():
    scan = Scan(stamp=1.0, ranges=[1.0, 0.0, 2.0, -1.0, 3.0], angle_min=-1.0, angle_increment=0.5,
                range_min=0.05, range_max=10.0, time_increment=0.01)
    r, a = deskew(scan, 0.0, 0.0, (0.1, 0.2, 0.3))
    np.testing.assert_allclose(r[[0, 2, 4]], [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(a[[0, 2, 4]], scan.angles()[[0, 2, 4]], atol=1e-12)
    assert np.isnan(r[[1, 3]]).all()  # no-return encodings stay "no return"


def test_boundary_errors():
    with pytest.raises(ValueError, match="expected 3"):
        deskew_scan([1, 2, 3], [0, 1], [0, 0, 0], 0, 0)
    with pytest.raises(ValueError, match="finite"):
        deskew_scan([1], [0], [0], float("nan"), 0)
    with pytest.raises(ValueError, match=r"\(2, 3\)"):
        deskew_scan_poses([1, 2], [0, 1], np.zeros((2, 2)))
    with pytest.raises(ValueError, match="increasing"):
        relative_poses([0, 0], np.zeros((2, 3)), [0], 0)


def test_observations_deskewed_point_at_the_same_map_point():
    mount = np.array([0.1, 0.0, 0.2])
    obs = np.array([[1.0, 0.3, 1e-4, 0.0, 1e-4], [2.0, -1.0, 4e-4, 1e-6, 1e-4], [np.nan, 0.5, 1e-4, 0, 1e-4]])
    times = np.array([0.02, 0.05, 0.01])
    out, moved = deskew_observations(obs, mount, times=times, v=0.5, omega=0.7)
    assert moved.tolist() == [True, True, False]
    np.testing.assert_array_equal(out[2], obs[2])
    for i in range(2):
        T_s_o = constant_velocity_pose(0.5, 0.7, times[i])
        p_obs = compose(compose(T_s_o, mount), [obs[i, 0] * math.cos(obs[i, 1]), obs[i, 0] * math.sin(obs[i, 1]), 0])
        p_new = compose(mount, [out[i, 0] * math.cos(out[i, 1]), out[i, 0] * math.sin(out[i, 1]), 0])
        np.testing.assert_allclose(p_new[:2], p_obs[:2], atol=1e-12)
    with pytest.raises(ValueError, match="poses"):
        deskew_observations(obs, mount)
