"""The ``simulate`` job: a world, a robot and a LiDAR run through a scenario into a ROS 2 recording.

The recording holds ``/scan`` (sensor_msgs/LaserScan, +inf = no return, header stamp = time of ray 0,
time_increment and scan_time of the LiDAR model), ``/odom`` (nav_msgs/Odometry integrated from the
wheel encoders with their errors, frame ``odom`` = the map frame at the true start pose) and
``/ground_truth`` (nav_msgs/Odometry in frame ``map``: the true T_map_base at each scan stamp).
The ground truth is also written as TRUTH.csv (``stamp,x,y,theta``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from beaconloc.io.recording import (
    DEFAULT_GROUND_TRUTH_TOPIC,
    DEFAULT_ODOM_TOPIC,
    DEFAULT_SCAN_TOPIC,
    RecordingWriter,
)
from beaconloc.model.maps import Box, Cylinder, Field, Map, load_map
from beaconloc.model.sensors import LidarModel, RangeNoise, lidar_preset
from beaconloc.sim.robot import DiffDriveRobot, OdometryErrors
from beaconloc.sim.scenarios import (
    SimRun,
    figure_eight,
    path_from_csv,
    random_waypoints,
    run,
    static_poses,
)
from beaconloc.sim.simulator import World

SCENARIOS = ("figure-eight", "random-waypoints", "path", "static")

#: Odometry errors of a small hobby robot: 5 mm of slip per metre per wheel (1 sigma), a wheel base
#: 1 % longer than the nominal one and a left wheel 0.3 % larger.
REALISTIC_ODOMETRY = OdometryErrors(k_left=2.5e-5, k_right=2.5e-5, radius_scale_left=1.003,
                                    wheel_base_scale=1.01)


def drive_field(m: Map) -> Field:
    """Where the simulated robot may drive: the map's field; for a map without one, the bounding box
    of its beacon centres shrunk by the largest beacon radius (beacons stand around the field, and
    ``beaconloc layout`` studies the same box). A map without a field whose beacons span no area (one
    beacon, or all on a line) is an error naming the map."""
    if m.field is not None:
        return m.field
    xy, r = m.beacon_xy, float(m.beacon_radii.max())
    x0, y0 = xy.min(axis=0) + r
    x1, y1 = xy.max(axis=0) - r
    if not (x1 > x0 and y1 > y0):
        raise ValueError(f"{m.source}: the map has no field and its {len(xy)} beacon(s) span no area to drive "
                         "in; add a field: {x_min, x_max, y_min, y_max} to the map")
    return Field.rectangle(float(x0), float(x1), float(y0), float(y1))


def random_clutter(m: Map, n: int, seed: int, keep_clear=(), field: Field | None = None) -> list:
    """``n`` clutter objects inside ``field`` (default: :func:`drive_field` of the map): cylinders whose
    radius differs from every beacon radius by at least 2 cm, and boxes; none closer than 0.25 m to a
    point of ``keep_clear`` or 0.15 m to a beacon."""
    if n < 0:
        raise ValueError(f"clutter: expected a count >= 0, got {n}")
    if n == 0:
        return []
    fld = field if field is not None else drive_field(m)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    x0, x1, y0, y1 = fld.bounds
    radii = m.beacon_radii
    clear = np.asarray(list(keep_clear), float).reshape(-1, 2)
    out, tries = [], 0
    while len(out) < n and tries < 1000 * n:
        tries += 1
        x, y = rng.uniform(x0 + 0.1, x1 - 0.1), rng.uniform(y0 + 0.1, y1 - 0.1)
        if not fld.contains(x, y):
            continue
        if len(clear) and np.hypot(clear[:, 0] - x, clear[:, 1] - y).min() < 0.25:
            continue
        if np.hypot(m.beacon_xy[:, 0] - x, m.beacon_xy[:, 1] - y).min() < 0.15:
            continue
        if rng.random() < 0.5:
            r = rng.uniform(0.02, 0.12)
            if np.abs(radii - r).min() < 0.02:
                continue
            out.append(Cylinder(x, y, r))
        else:
            out.append(Box(x, y, rng.uniform(0.04, 0.2), rng.uniform(0.04, 0.2), rng.uniform(0, math.pi)))
    return out


@dataclass
class SimulationSpec:
    """What to simulate. ``lidar`` already carries the mounting and the noise model."""

    map: Map
    lidar: LidarModel
    seconds: float = 60.0
    seed: int = 0
    scenario: str = "figure-eight"
    path_csv: Path | None = None
    poses: np.ndarray | None = None       # (P, 3) for the static scenario
    speed: float = 0.25
    walls: bool = False
    clutter: int = 0
    odometry_errors: OdometryErrors = REALISTIC_ODOMETRY
    odom_rate: float = 50.0


#: the most samples a simulation may hold in memory: scans x rays (ranges, intensities, tags) and
#: control / odometry steps; past them --seconds is refused before anything is allocated
MAX_RAY_SAMPLES = 200_000_000     # ~4 GB of scan arrays
MAX_CONTROL_STEPS = 50_000_000    # ~ 5.8 days at the 100 Hz control rate


def check_size(spec: SimulationSpec, control_rate: float = 100.0) -> None:
    """A drive too long to hold in memory is a ValueError naming --seconds and the longest that fits
    (instead of a MemoryError after minutes of work)."""
    n_scans = spec.seconds / spec.lidar.scan_period if spec.scenario != "static" else \
        max(1, round(spec.seconds / spec.lidar.scan_period)) * (len(spec.poses) if spec.poses is not None else 1)
    rays = n_scans * spec.lidar.n_rays
    steps = spec.seconds * max(control_rate, spec.odom_rate)
    if rays > MAX_RAY_SAMPLES or steps > MAX_CONTROL_STEPS:
        longest = min(MAX_RAY_SAMPLES / spec.lidar.n_rays * spec.lidar.scan_period,
                      MAX_CONTROL_STEPS / max(control_rate, spec.odom_rate))
        raise ValueError(f"--seconds {spec.seconds:g}: {n_scans:.3g} scans of {spec.lidar.n_rays} rays are more "
                         f"than one simulation holds in memory; at most {longest:.0f} s with this LiDAR "
                         "(simulate longer drives in parts)")


def check_path_in_field(path_csv, m: Map, margin: float = 0.0) -> None:
    """Every vertex of a --path CSV lies inside the map's field (the robot would drive through a
    wall); a ValueError naming the first vertex outside and the field's bounds."""
    if m.field is None:
        return
    p = path_from_csv(path_csv)
    for k, (x, y) in enumerate(p.path):
        if not m.field.contains(float(x), float(y), margin=margin):
            x0, x1, y0, y1 = m.field.bounds
            raise ValueError(f"{path_csv}: point {k + 1} ({x:g}, {y:g}) is outside the field of map {m.name!r} "
                             f"(x {x0:g}..{x1:g}, y {y0:g}..{y1:g} m)")


def run_spec(spec: SimulationSpec) -> SimRun:
    m = spec.map
    check_size(spec)
    fld = drive_field(m) if spec.scenario in ("figure-eight", "random-waypoints") or spec.clutter else m.field
    if spec.scenario == "figure-eight":
        scenario = figure_eight(fld, speed=spec.speed)
    elif spec.scenario == "random-waypoints":
        scenario = random_waypoints(fld, seed=spec.seed, speed=spec.speed)
    elif spec.scenario == "path":
        if spec.path_csv is None:
            raise ValueError("scenario 'path' needs --path CSV")
        check_path_in_field(spec.path_csv, m)
        scenario = path_from_csv(spec.path_csv, speed=spec.speed)
    elif spec.scenario == "static":
        if spec.poses is None:
            raise ValueError("scenario 'static' needs poses")
        scenario = static_poses(spec.poses, scans_per_pose=max(1, int(round(spec.seconds / spec.lidar.scan_period))))
    else:
        raise ValueError(f"unknown scenario {spec.scenario!r}; choose one of {', '.join(SCENARIOS)}")
    keep = getattr(scenario, "path", None)
    if keep is None:
        keep = spec.poses[:, :2] if spec.poses is not None else np.zeros((0, 2))
    clutter = random_clutter(m, spec.clutter, spec.seed, keep_clear=keep, field=fld)
    world = World.from_map(m, include_walls=spec.walls, clutter=clutter)
    robot = DiffDriveRobot(errors=spec.odometry_errors)
    return run(world, spec.lidar, robot, scenario, seconds=spec.seconds, seed=spec.seed, odom_rate=spec.odom_rate)


def write_recording(sim: SimRun, path: Path, storage: str = "mcap", frame_id: str = "laser") -> None:
    """Write a SimRun as a recording (ROS 2 bag folder with MCAP storage by default)."""
    with RecordingWriter(path, storage=storage) as w:
        for scan in sim.scans:
            w.write_scan(DEFAULT_SCAN_TOPIC, scan, frame_id=frame_id)
        if len(sim.odometry):
            od = sim.odometry
            w.write_odometry_array(DEFAULT_ODOM_TOPIC, np.column_stack([od[:, 0], od[:, 3], od[:, 4], od[:, 5],
                                                                        od[:, 6], od[:, 7]]))
        w.write_ground_truth_array(DEFAULT_GROUND_TRUTH_TOPIC, sim.truth)


def make_lidar(preset: str, laser_mount=None, noise: str | None = None) -> LidarModel:
    lidar = lidar_preset(preset)
    if laser_mount is not None:
        lidar = lidar.with_(T_base_laser=tuple(float(v) for v in laser_mount))
    if noise is not None:
        lidar = lidar.with_(noise=RangeNoise.parse(noise))
    return lidar


__all__ = ["SimulationSpec", "run_spec", "drive_field", "write_recording", "make_lidar", "random_clutter", "REALISTIC_ODOMETRY",
           "SCENARIOS", "load_map"]
