"""LiDAR simulator: a world of circles and segments, and scans cast into it by the C++ ray caster.

Symbols
  World.circles   (C, 4) [cx, cy, r, tag] in the map frame;  World.segments (S, 5) [x1, y1, x2, y2, tag]
  tag             beacon index i >= 0 (beacon ``World.beacon_ids[i]`` of the map), WALL_TAG = -1,
                  CLUTTER_TAG = -2, NO_HIT_TAG where a ray hit nothing
  T_map_base      robot pose (x, y, theta);  T_map_laser = T_map_base * lidar.T_base_laser
  ray i           at lidar.angle_min + i * lidar.angle_increment (laser frame), measured at
                  t0 + i * lidar.time_increment from the robot pose at that time
  r, r_meas       true range of the nearest hit;  r_meas = max(0, r + N(0, sigma(r)^2)),
                  sigma = lidar.noise.sigma at the true range
A ray is a return when it hit something with 0 < r <= range_max (r = 0: the laser is inside an object,
"blocked") and range_min <= r_meas <= range_max with r_meas > 0; every other ray is written as
``lidar.no_return`` and gets the tag NO_HIT_TAG. Intensities (when ``lidar.has_intensity``): beacons
N(9000, 300^2), anything else N(800, 100^2), clipped at 0; no return -> 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Union

import numpy as np

from beaconloc import _core
from beaconloc.model.maps import Box, Cylinder, Map, load_map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel

WALL_TAG = -1
CLUTTER_TAG = -2
NO_HIT_TAG = int(_core.NO_HIT_TAG)
BEACON_INTENSITY = (9000.0, 300.0)
OTHER_INTENSITY = (800.0, 100.0)


def as_rows(a, cols: int, name: str, allow_single: bool = False) -> np.ndarray:
    """``a`` as a C-contiguous float (n, cols) array; an empty input gives (0, cols); with
    ``allow_single`` a (cols,) vector is one row. Any other shape raises ValueError naming ``name``."""
    arr = np.asarray(a, dtype=float)
    if arr.size == 0:
        return np.zeros((0, cols))
    if allow_single and arr.shape == (cols,):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != cols:
        raise ValueError(f"{name}: expected shape (n, {cols}), got {arr.shape}")
    return np.ascontiguousarray(arr)


def _objects_to_rows(objects: Iterable, tag: int, where: str):
    circles, segments = [], []
    for k, o in enumerate(objects):
        if isinstance(o, Cylinder):
            circles.append([o.x, o.y, o.radius, tag])
        elif isinstance(o, Box):
            segments.extend(np.hstack([o.segments(), np.full((4, 1), tag)]).tolist())
        else:
            raise TypeError(f"{where}[{k}]: expected a maps.Cylinder or maps.Box, got {type(o).__name__}")
    return circles, segments


@dataclass(frozen=True)
class World:
    """What the simulated LiDAR can see: circles (C, 4) and segments (S, 5) with tags (module docstring)."""

    circles: np.ndarray
    segments: np.ndarray
    beacon_ids: np.ndarray
    map: Map | None = None

    def __post_init__(self):
        c = as_rows(self.circles, 4, "World.circles")
        s = as_rows(self.segments, 5, "World.segments")
        if not (np.isfinite(c).all() and np.isfinite(s).all()):
            raise ValueError("World: circles and segments must be finite")
        if (c[:, 2] < 0).any():
            raise ValueError("World: circle radii must be >= 0")
        object.__setattr__(self, "circles", c)
        object.__setattr__(self, "segments", s)
        object.__setattr__(self, "beacon_ids", np.array([str(v) for v in np.asarray(self.beacon_ids).reshape(-1).tolist()],
                                                        dtype=str))

    @classmethod
    def from_map(cls, map: Union[Map, str, Path], include_walls: bool = False, clutter: Iterable = (),
                 point_beacon_radius: float = 0.02) -> "World":
        """Beacons -> circles tagged with the beacon index; with ``include_walls`` the map's walls ->
        segments tagged WALL_TAG; the map's ``objects`` and ``clutter`` (maps.Cylinder / maps.Box) ->
        CLUTTER_TAG. A beacon of radius 0 (a point or flat reflector) is simulated as a cylinder of
        ``point_beacon_radius`` so that rays can hit it."""
        m = map if isinstance(map, Map) else load_map(map)
        if not (point_beacon_radius > 0 and math.isfinite(point_beacon_radius)):
            raise ValueError(f"point_beacon_radius must be positive, got {point_beacon_radius!r}")
        circles = [[b.x, b.y, b.radius if b.radius > 0 else point_beacon_radius, i]
                   for i, b in enumerate(m.beacons)]
        segments = []
        if include_walls and len(m.walls):
            segments.extend(np.hstack([m.walls, np.full((len(m.walls), 1), WALL_TAG)]).tolist())
        for objs, where in ((m.objects, "map.objects"), (tuple(clutter), "clutter")):
            c, s = _objects_to_rows(objs, CLUTTER_TAG, where)
            circles += c
            segments += s
        return cls(np.array(circles, float).reshape(-1, 4), np.array(segments, float).reshape(-1, 5),
                   np.array(m.ids, dtype=str), m)

    def cast_scans(self, poses, lidar: LidarModel):
        """Fast path: true ranges and tags (N, n_rays) from static robot poses T_map_base (N, 3)."""
        P = as_rows(poses, 3, "poses", allow_single=True)
        return _core.cast_scans(self.circles, self.segments, P, float(lidar.angle_min),
                                float(lidar.angle_increment), int(lidar.n_rays), float(lidar.range_max),
                                tuple(float(v) for v in lidar.T_base_laser))

    def cast_rays(self, laser_poses, angles, range_max: float):
        """General path: ray k from laser pose T_map_laser[k] (n, 3) at laser-frame angle angles[k]."""
        P = as_rows(laser_poses, 3, "laser_poses", allow_single=True)
        a = np.ascontiguousarray(np.asarray(angles, dtype=float))
        if a.shape != (len(P),):
            raise ValueError(f"angles: expected shape ({len(P)},), one per laser pose, got {a.shape}")
        return _core.cast_rays(self.circles, self.segments, P, a, float(range_max))


def compose(T_a_b, T_b_c) -> np.ndarray:
    """T_a_c = T_a_b * T_b_c for poses (..., 3) (broadcasting)."""
    A = np.asarray(T_a_b, float)
    B = np.asarray(T_b_c, float)
    c, s = np.cos(A[..., 2]), np.sin(A[..., 2])
    out = np.empty(np.broadcast(A[..., 0], B[..., 0]).shape + (3,))
    out[..., 0] = A[..., 0] + c * B[..., 0] - s * B[..., 1]
    out[..., 1] = A[..., 1] + s * B[..., 0] + c * B[..., 1]
    th = A[..., 2] + B[..., 2]
    out[..., 2] = np.arctan2(np.sin(th), np.cos(th))
    return out


def measure(lidar: LidarModel, true_ranges: np.ndarray, tags: np.ndarray, rng: np.random.Generator):
    """Apply the sensor model (module docstring) to true ranges/tags of any shape.
    Returns (ranges as the sensor writes them, intensities or None, tags with NO_HIT_TAG on no return)."""
    r = np.asarray(true_ranges, float)
    z = rng.standard_normal(r.shape)
    hit = np.isfinite(r) & (r > 0.0)
    r_hit = np.where(hit, r, 0.0)
    noisy = np.maximum(r_hit + lidar.noise.sigma(r_hit) * z, 0.0)
    valid = hit & (noisy > 0.0) & (noisy >= lidar.range_min) & (noisy <= lidar.range_max)
    out = np.where(valid, noisy, lidar.no_return)
    tags_out = np.where(valid, tags, NO_HIT_TAG).astype(np.int32)
    intensities = None
    if lidar.has_intensity:
        zi = rng.standard_normal(r.shape)
        beacon = tags_out >= 0
        mean = np.where(beacon, BEACON_INTENSITY[0], OTHER_INTENSITY[0])
        std = np.where(beacon, BEACON_INTENSITY[1], OTHER_INTENSITY[1])
        intensities = np.where(valid, np.maximum(mean + std * zi, 0.0), 0.0)
    return out, intensities, tags_out


PoseSource = Union[Callable[[np.ndarray], np.ndarray], np.ndarray, tuple, list]


def simulate_scan(world: World, lidar: LidarModel, pose_at: PoseSource, t0: float = 0.0,
                  rng: np.random.Generator | int | None = None):
    """One simulated scan stamped t0. ``pose_at`` is a static pose T_map_base (3,) (fast path) or a
    function of times (n,) -> poses (n, 3) giving the robot pose when each ray is measured (general path).
    ``rng``: a numpy Generator or an int seed (None: a fresh unseeded Generator).
    Returns (Scan, tags (n_rays,) int32)."""
    if rng is None or isinstance(rng, (int, np.integer)):
        rng = np.random.default_rng(rng)
    if callable(pose_at):
        times = t0 + lidar.ray_times()
        base = np.asarray(pose_at(times), float)
        if base.shape != (lidar.n_rays, 3):
            raise ValueError(f"pose_at: expected poses of shape ({lidar.n_rays}, 3) for the ray times, "
                             f"got {base.shape}")
        laser = compose(base, np.asarray(lidar.T_base_laser, float))
        true_r, tags = world.cast_rays(laser, lidar.angles(), lidar.range_max)
    else:
        pose = np.asarray(pose_at, float)
        if pose.shape != (3,):
            raise ValueError(f"pose_at: expected a pose (x, y, theta) or a callable, got shape {pose.shape}")
        true_r, tags = world.cast_scans(pose[None], lidar)
        true_r, tags = true_r[0], tags[0]
    ranges, intensities, tags = measure(lidar, true_r, tags, rng)
    return Scan.from_model(lidar, float(t0), ranges, intensities), tags


def reference_cast_rays(circles, segments, laser_poses, angles, range_max: float):
    """Plain-numpy vectorised ray caster with the same semantics as ``_core.cast_rays`` (the baseline
    of bench/bench_raycast.py and the tests' third opinion). Returns (ranges (n,), tags (n,) int32)."""
    C = np.asarray(circles, float).reshape(-1, 4)
    S = np.asarray(segments, float).reshape(-1, 5)
    P = np.asarray(laser_poses, float).reshape(-1, 3)
    a = P[:, 2] + np.asarray(angles, float).reshape(-1)
    ox, oy = P[:, :1], P[:, 1:2]
    ux, uy = np.cos(a)[:, None], np.sin(a)[:, None]
    inf = np.inf
    with np.errstate(divide="ignore", invalid="ignore"):
        fx, fy, r = ox - C[:, 0], oy - C[:, 1], C[:, 2]
        cc = fx * fx + fy * fy - r * r
        b = fx * ux + fy * uy
        disc = b * b - cc
        graze = (disc < 0) & (disc >= -1e-12 * np.maximum(b * b, r * r))
        disc = np.where(graze, 0.0, disc)
        tc = np.where(disc >= 0, cc / (-b + np.sqrt(np.maximum(disc, 0.0))), inf)
        tc = np.where(b >= 0, inf, tc)
        tc = np.where(cc <= 0, 0.0, tc)

        wx, wy = S[:, 0] - ox, S[:, 1] - oy
        ex, ey = S[:, 2] - S[:, 0], S[:, 3] - S[:, 1]
        ee = ex * ex + ey * ey
        sp = np.clip(np.where(ee > 0, -(wx * ex + wy * ey) / np.where(ee > 0, ee, 1.0), 0.0), 0.0, 1.0)
        on = (wx + sp * ex) ** 2 + (wy + sp * ey) ** 2 <= 1e-20
        denom = ux * ey - uy * ex
        elen = np.sqrt(ee)
        par = (np.abs(denom) <= 1e-12 * elen) | (elen == 0)
        t = (wx * ey - wy * ex) / denom
        s = (wx * uy - wy * ux) / denom
        ts = np.where((t >= 0) & (s >= -1e-12) & (s <= 1 + 1e-12), t, inf)
        off = wx * uy - wy * ux
        t0 = wx * ux + wy * uy
        t1 = (wx + ex) * ux + (wy + ey) * uy
        tp = np.minimum(t0, t1)
        tp = np.where((np.abs(off) <= 1e-10) & (tp >= 0), tp, inf)
        ts = np.where(par, tp, ts)
        ts = np.where(on, 0.0, ts)
    allt = np.concatenate([tc, ts], axis=1)
    alltags = np.concatenate([C[:, 3], S[:, 4]]).astype(np.int32)
    if allt.shape[1] == 0:
        return np.full(len(P), inf), np.full(len(P), NO_HIT_TAG, np.int32)
    k = np.argmin(allt, axis=1)
    best = allt[np.arange(len(P)), k]
    tags = alltags[k]
    miss = ~(best <= range_max)
    return np.where(miss, inf, best), np.where(miss, NO_HIT_TAG, tags).astype(np.int32)
