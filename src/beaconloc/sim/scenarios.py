"""Simulation scenarios: static poses and driven paths, run into scans, ground truth and odometry.

A scenario says where the robot is (``StaticPoses``) or where it drives (``PathFollow``: a polyline
followed by a pure-pursuit controller at ``control_rate`` Hz). ``run`` produces a ``SimRun``:

  scans      list[Scan], scan k stamped t_k = k * lidar.scan_period (time of ray 0); ray i is cast from
             the TRUE robot pose at t_k + i * lidar.time_increment, so scans are skewed while moving
  tags       (K, n_rays) int32: what each ray hit (simulator module: beacon index, -1 wall, -2 clutter,
             NO_HIT_TAG)
  truth      (K, 4) [stamp, x, y, theta]: true T_map_base at each scan stamp
  odometry   (M, 8) ODOM_COLUMNS = [stamp, ticks_left, ticks_right, x, y, theta, v, omega] sampled at
             ``odom_rate`` Hz from t = 0: cumulative encoder counts; the odometry pose (odom frame = the map
             frame at the true start pose, i.e. row 0 is the true start pose) integrated from the ticks with
             the NOMINAL parameters (midpoint rule); v, omega = the odometry's displacement and heading
             change over the interval ending at the stamp divided by its length (row 0: 0). Empty (0, 8) for
             StaticPoses (the robot is placed, not driven).
Path following: the controller sees the TRUE pose (the simulated robot follows its path whatever its
odometry errors); it aims at the path point ``lookahead`` ahead, turns on the spot when that point is
more than 90 deg off its heading, else drives at ``speed`` with the pure-pursuit curvature
2 sin(alpha) / distance; wheel speeds come from the nominal parameters, limited to max_wheel_speed
(both scaled together). The true motion applies the TRUE wheel parameters and the slip noise of
``robot.OdometryErrors`` per control step and is an exact arc within each step (robot.Trajectory).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Union

import numpy as np

from beaconloc.model.maps import Field, Map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel
from beaconloc.sim.robot import DiffDriveRobot, Trajectory
from beaconloc.sim.simulator import World, as_rows, compose, measure

ODOM_COLUMNS = ("stamp", "ticks_left", "ticks_right", "x", "y", "theta", "v", "omega")


@dataclass(frozen=True)
class StaticPoses:
    """The robot placed at each pose T_map_base (P, 3) in turn, ``scans_per_pose`` scans at each."""

    poses: np.ndarray
    scans_per_pose: int = 1


@dataclass(frozen=True)
class PathFollow:
    """Follow the polyline ``path`` (P, 2) (``closed``: lap it forever) at ``speed`` m/s, aiming
    ``lookahead`` m ahead; start at ``start`` (x, y, theta), default path[0] facing path[1]; ``pause``:
    seconds standing still at the start pose first (wheels at rest: no slip, the odometry constant)."""

    path: np.ndarray
    closed: bool = False
    speed: float = 0.25
    lookahead: float = 0.12
    start: tuple | None = None
    goal_tolerance: float = 0.01
    pause: float = 0.0

    def __post_init__(self):
        p = np.asarray(self.path, float)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
            raise ValueError(f"path: expected (P >= 2, 2) points, got shape {p.shape}")
        if not np.isfinite(p).all():
            raise ValueError("path: points must be finite")
        for name in ("speed", "lookahead", "goal_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite positive number, got {v!r}")
        if not (math.isfinite(self.pause) and self.pause >= 0):
            raise ValueError(f"pause must be a finite number >= 0, got {self.pause!r}")
        object.__setattr__(self, "path", p)

    def start_pose(self) -> np.ndarray:
        if self.start is not None:
            s = np.asarray(self.start, float)
            if s.shape != (3,) or not np.isfinite(s).all():
                raise ValueError(f"start: expected a finite (x, y, theta), got {self.start!r}")
            return s
        p = self.path
        k = int(np.argmax(np.hypot(*(p[1:] - p[0]).T) > 1e-9)) + 1
        return np.array([p[0, 0], p[0, 1], math.atan2(p[k, 1] - p[0, 1], p[k, 0] - p[0, 0])])


Scenario = Union[StaticPoses, PathFollow]


@dataclass
class SimRun:
    """Result of ``run`` (module docstring)."""

    scans: list
    tags: np.ndarray
    truth: np.ndarray
    odometry: np.ndarray
    robot: DiffDriveRobot
    lidar: LidarModel
    world: World
    seed: int
    scenario: Scenario = None
    trajectory: Trajectory | None = field(default=None, repr=False)

    def write_truth_csv(self, path: Union[str, Path]) -> Path:
        """Ground truth as DESIGN.md's TRUTH.csv: ``stamp,x,y,theta``, one row per scan."""
        p = Path(path)
        np.savetxt(p, self.truth, delimiter=",", header="stamp,x,y,theta", comments="", fmt="%.9g")
        return p

    def write_odometry_csv(self, path: Union[str, Path]) -> Path:
        """Wheel odometry as DESIGN.md's odometry CSV ``stamp,v,omega`` followed by the other
        ODOM_COLUMNS (ticks_left, ticks_right, x, y, theta)."""
        p = Path(path)
        cols = [0, 6, 7, 1, 2, 3, 4, 5]
        header = ",".join(ODOM_COLUMNS[c] for c in cols)
        np.savetxt(p, self.odometry[:, cols].reshape(-1, 8), delimiter=",", header=header, comments="",
                   fmt=["%.9g", "%.9g", "%.9g", "%d", "%d", "%.9g", "%.9g", "%.9g"])
        return p


def static_poses(poses, scans_per_pose: int = 1) -> StaticPoses:
    P = as_rows(poses, 3, "static_poses: poses", allow_single=True)
    if not np.isfinite(P).all():
        raise ValueError("static_poses: poses must be finite")
    if int(scans_per_pose) != scans_per_pose or scans_per_pose < 1:
        raise ValueError(f"scans_per_pose must be a positive integer, got {scans_per_pose!r}")
    return StaticPoses(P, int(scans_per_pose))


def _field_of(f) -> Field:
    if isinstance(f, Map):
        if f.field is None:
            raise ValueError(f"map {f.name!r} has no field")
        return f.field
    if isinstance(f, Field):
        return f
    if f is None:
        raise ValueError("field: none given (the map has no field; see beaconloc.sim.simulate.drive_field)")
    if np.ndim(f) == 1 and len(f) == 4:
        return Field.rectangle(*map(float, f))
    raise TypeError("field: expected a maps.Field, a maps.Map or (x_min, x_max, y_min, y_max)")


def figure_eight(field, margin: float = 0.15, speed: float = 0.25, n_points: int = 400,
                 lookahead: float = 0.12) -> PathFollow:
    """A closed figure eight (lemniscate of Gerono x = cx + a sin u, y = cy + c sin u cos u) filling the
    field's bounding box less ``margin``, shrunk until every point is inside the field by ``margin``.
    Starts at the crossing in the centre."""
    fld = _field_of(field)
    x0, x1, y0, y1 = fld.bounds
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    a, c = 0.5 * (x1 - x0) - margin, (y1 - y0) - 2 * margin
    if a <= 0 or c <= 0:
        raise ValueError(f"figure_eight: margin {margin} leaves no room in the field {fld.bounds}")
    u = np.linspace(0.0, 2 * np.pi, n_points, endpoint=False)
    for _ in range(40):
        pts = np.c_[cx + a * np.sin(u), cy + c * np.sin(u) * np.cos(u)]
        inside = fld.contains(pts[:, 0], pts[:, 1]) & (fld.distance_to_border(pts[:, 0], pts[:, 1]) >= margin)
        if inside.all():
            return PathFollow(pts, closed=True, speed=speed, lookahead=lookahead)
        a, c = 0.9 * a, 0.9 * c
    raise ValueError("figure_eight: could not fit a figure eight inside the field")


def random_waypoints(field, n: int = 20, margin: float = 0.15, seed: int = 0, speed: float = 0.25,
                     min_spacing: float = 0.2, lookahead: float = 0.12) -> PathFollow:
    """A closed tour of ``n`` random waypoints inside the field, each at least ``margin`` from its border
    and ``min_spacing`` from the previous one (reproducible for a seed)."""
    fld = _field_of(field)
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = fld.bounds
    pts = []
    for _ in range(1000 * n):
        if len(pts) == n:
            break
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if not (fld.contains(x, y) and fld.distance_to_border(x, y) >= margin):
            continue
        if pts and math.hypot(x - pts[-1][0], y - pts[-1][1]) < min_spacing:
            continue
        pts.append((x, y))
    if len(pts) < max(n, 2):
        raise ValueError(f"random_waypoints: could not place {n} waypoints with margin {margin}")
    return PathFollow(np.array(pts), closed=True, speed=speed, lookahead=lookahead)


def path_from_csv(path: Union[str, Path], speed: float = 0.25, closed: bool = False,
                  lookahead: float = 0.12) -> PathFollow:
    """A path from a CSV file with a header holding columns ``x`` and ``y`` (metres; others ignored)."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"{p}: no such path file")
    try:
        with p.open(newline="") as fh:
            reader = csv.DictReader(fh)
            cols = [c.strip() for c in (reader.fieldnames or [])]
            if "x" not in cols or "y" not in cols:
                raise ValueError(f"{p}: expected a header with columns x and y, got {cols}")
            reader.fieldnames = cols
            pts = []
            for line, row in enumerate(reader, start=2):
                try:
                    x, y = float(row["x"]), float(row["y"])
                except (TypeError, ValueError):
                    raise ValueError(f"{p}:{line}: x and y must be numbers, got {row.get('x')!r}, {row.get('y')!r}") \
                        from None
                if not (math.isfinite(x) and math.isfinite(y)):
                    raise ValueError(f"{p}:{line}: x and y must be finite")
                pts.append((x, y))
    except UnicodeDecodeError as e:
        raise ValueError(f"{p}: not UTF-8 text (byte {e.object[e.start]:#04x} at offset {e.start})") from None
    if len(pts) < 2:
        raise ValueError(f"{p}: a path needs at least 2 points, got {len(pts)}")
    if not np.hypot(*np.diff(np.array(pts), axis=0).T).sum() > 0:
        raise ValueError(f"{p}: the path has zero length (all its points are the same)")
    return PathFollow(np.array(pts), closed=closed, speed=speed, lookahead=lookahead)


def _resample(path: np.ndarray, closed: bool, ds: float) -> np.ndarray:
    """Points every ~ds metres along the polyline (dropping repeated points)."""
    p = path if not closed else np.vstack([path, path[:1]])
    seg = np.hypot(*np.diff(p, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-12])
    p = p[keep]
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    n = max(int(math.ceil(s[-1] / ds)), 1)
    q = np.linspace(0.0, s[-1], n + 1)
    out = np.c_[np.interp(q, s, p[:, 0]), np.interp(q, s, p[:, 1])]
    return out[:-1] if closed else out


def drive(robot: DiffDriveRobot, scenario: PathFollow, seconds: float, rng: np.random.Generator,
          control_rate: float = 100.0) -> Trajectory:
    """Integrate the TRUE motion of ``robot`` following ``scenario`` for ``seconds`` (module docstring)."""
    dt = 1.0 / control_rate
    n_steps = int(math.ceil(seconds * control_rate - 1e-9))
    nom, tru, err = robot.params, robot.true_params, robot.errors
    pts = _resample(scenario.path, scenario.closed, 0.01)
    px, py = pts[:, 0].tolist(), pts[:, 1].tolist()
    npts, closed = len(px), scenario.closed
    L2 = scenario.lookahead ** 2
    speed, wmax = scenario.speed, robot.max_wheel_speed
    rl_n, rr_n, hb_n = nom.wheel_radius_left, nom.wheel_radius_right, 0.5 * nom.wheel_base
    rl_t, rr_t, b_t = tru.wheel_radius_left, tru.wheel_radius_right, tru.wheel_base
    kl, kr = err.k_left, err.k_right
    z = rng.standard_normal((n_steps, 2)).tolist() if (kl > 0 or kr > 0) else None
    omega_turn = 0.5 * wmax * min(rl_n, rr_n) / hb_n  # on-the-spot turn at half the wheel-speed limit
    poses = np.empty((n_steps + 1, 3))
    phi = np.empty((n_steps + 1, 2))
    dls, drs = np.empty(n_steps), np.empty(n_steps)
    x, y, th = (float(v) for v in scenario.start_pose())
    pl = pr = 0.0
    j = 0
    goal_tol2 = scenario.goal_tolerance ** 2
    pause_steps = int(round(scenario.pause * control_rate))
    sqrt, atan2, sin, cos, pi = math.sqrt, math.atan2, math.sin, math.cos, math.pi
    poses[0] = (x, y, th)
    phi[0] = (0.0, 0.0)
    for k in range(n_steps):
        if k < pause_steps:         # standing still at the start: the wheels do not turn
            poses[k + 1] = (x, y, th)
            phi[k + 1] = (pl, pr)
            dls[k] = drs[k] = 0.0
            continue
        # Advance the carrot: the first path point at least `lookahead` away, moving forward only.
        dx, dy = px[j] - x, py[j] - y
        guard = 0
        while dx * dx + dy * dy < L2 and guard < npts:
            if j + 1 < npts:
                j += 1
            elif closed:
                j = 0
            else:
                break
            dx, dy = px[j] - x, py[j] - y
            guard += 1
        d2 = dx * dx + dy * dy
        if not closed and j == npts - 1 and d2 < goal_tol2:
            v = w = 0.0
        else:
            alpha = atan2(dy, dx) - th
            alpha = (alpha + pi) % (2 * pi) - pi
            if abs(alpha) > 0.5 * pi:
                v, w = 0.0, omega_turn if alpha > 0 else -omega_turn
            else:
                dist = sqrt(d2)
                v = speed if (closed or j < npts - 1) else min(speed, 2.0 * dist)
                w = v * 2.0 * sin(alpha) / max(dist, 1e-9)
        wl, wr = (v - w * hb_n) / rl_n, (v + w * hb_n) / rr_n
        m = max(abs(wl), abs(wr))
        if m > wmax:
            wl, wr = wl * wmax / m, wr * wmax / m
        # True motion over the step: true radii, slip noise, exact arc with the true wheel base.
        dpl, dpr = wl * dt, wr * dt
        dl, dr = rl_t * dpl, rr_t * dpr
        if z is not None:
            dl += sqrt(kl * abs(dl)) * z[k][0]
            dr += sqrt(kr * abs(dr)) * z[k][1]
        d, dth = 0.5 * (dl + dr), (dr - dl) / b_t
        h = 0.5 * dth
        chord = d * (sin(h) / h if abs(h) > 1e-12 else 1.0)
        a = th + h
        x += chord * cos(a)
        y += chord * sin(a)
        th = (th + dth + pi) % (2 * pi) - pi
        pl += dpl
        pr += dpr
        poses[k + 1] = (x, y, th)
        phi[k + 1] = (pl, pr)
        dls[k], drs[k] = dl, dr
    return Trajectory(0.0, dt, poses, dls, drs, b_t, phi)


def odometry_table(robot: DiffDriveRobot, traj: Trajectory, seconds: float, odom_rate: float) -> np.ndarray:
    """(M, 8) ODOM_COLUMNS sampled every 1 / odom_rate s from 0 to ``seconds`` (module docstring)."""
    m = int(math.floor(seconds * odom_rate + 1e-9)) + 1
    stamps = np.arange(m) / odom_rate
    phi = traj.wheel_angles_at(stamps)
    tl, tr = robot.ticks(phi[:, 0]), robot.ticks(phi[:, 1])
    odo = robot.odometry(tl, tr, start=traj.poses[0])
    out = np.zeros((m, 8))
    out[:, 0], out[:, 1], out[:, 2], out[:, 3:6] = stamps, tl, tr, odo
    if m > 1:
        dl = np.diff(tl) * robot.params.tick_left
        dr = np.diff(tr) * robot.params.tick_right
        out[1:, 6] = 0.5 * (dl + dr) * odom_rate
        out[1:, 7] = (dr - dl) / robot.params.wheel_base * odom_rate
    return out


def run(world: World, lidar: LidarModel, robot: DiffDriveRobot | None = None, scenario: Scenario | None = None,
        seconds: float = 10.0, seed: int = 0, odom_rate: float = 50.0, control_rate: float = 100.0,
        chunk: int = 256) -> SimRun:
    """Simulate ``scenario`` (default: a figure eight in the world's map field) for ``seconds``
    (ignored by StaticPoses, which takes scans_per_pose scans at each pose, one scan period apart).
    Deterministic for a seed."""
    robot = robot or DiffDriveRobot()
    for name, v in (("seconds", seconds), ("odom_rate", odom_rate), ("control_rate", control_rate)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite positive number, got {v!r}")
    if scenario is None:
        if world.map is None or world.map.field is None:
            raise ValueError("run: no scenario given and the world has no map field for a figure eight")
        scenario = figure_eight(world.map.field)
    ss = np.random.SeedSequence(seed)
    rng_motion, rng_sensor = (np.random.default_rng(s) for s in ss.spawn(2))
    period = lidar.scan_period
    if not (math.isfinite(period) and period > 0):
        raise ValueError(f"lidar.scan_period must be a finite positive number, got {period!r}")
    if isinstance(scenario, StaticPoses):
        base = np.repeat(scenario.poses, scenario.scans_per_pose, axis=0)
        stamps = np.arange(len(base)) * period
        true_r, tags = world.cast_scans(base, lidar)
        ranges, intens, tags = measure(lidar, true_r, tags, rng_sensor)
        scans = [Scan.from_model(lidar, float(t), ranges[k], None if intens is None else intens[k])
                 for k, t in enumerate(stamps)]
        truth = np.c_[stamps, base]
        return SimRun(scans, tags, truth, np.zeros((0, 8)), robot, lidar, world, seed, scenario, None)
    if not isinstance(scenario, PathFollow):
        raise TypeError(f"scenario: expected StaticPoses or PathFollow, got {type(scenario).__name__}")
    traj = drive(robot, scenario, seconds, rng_motion, control_rate)
    n_scans = int(math.floor(seconds / period + 1e-9))
    stamps = np.arange(n_scans) * period
    ray_t = lidar.ray_times()
    angles = lidar.angles()
    T_bl = np.asarray(lidar.T_base_laser, float)
    scans, tag_rows = [], []
    for k0 in range(0, n_scans, chunk):
        st = stamps[k0:k0 + chunk]
        times = st[:, None] + ray_t[None, :]
        laser = compose(traj.pose_at(times.reshape(-1)), T_bl)
        true_r, tg = world.cast_rays(laser, np.tile(angles, len(st)), lidar.range_max)
        ranges, intens, tg = measure(lidar, true_r.reshape(len(st), -1), tg.reshape(len(st), -1), rng_sensor)
        for i, t in enumerate(st):
            scans.append(Scan.from_model(lidar, float(t), ranges[i], None if intens is None else intens[i]))
        tag_rows.append(tg)
    tags = np.vstack(tag_rows) if tag_rows else np.zeros((0, lidar.n_rays), np.int32)
    truth = np.c_[stamps, traj.pose_at(stamps)] if n_scans else np.zeros((0, 4))
    odom = odometry_table(robot, traj, seconds, odom_rate)
    return SimRun(scans, tags, truth, odom, robot, lidar, world, seed, scenario, traj)
