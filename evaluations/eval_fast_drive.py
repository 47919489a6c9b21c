"""Fast AGVs in a large hall (``localize --tracker ekf``): does tracking stay right at 17 cm per scan?

A square hall of side 3 sqrt(N) m with N = ``--beacons`` reflectors (R = 4 cm, ids ``R001`` ...) at random
positions and ``--clutter`` other cylinders (half rack legs, R 2-3 cm; half pillars, R 8-25 cm), the
Hokuyo-like LiDAR (1081 rays, 270 deg, 30 m, sigma 1 cm; ``--rates`` sets its scan rate), and an AGV
(in an aisle: nothing within 0.7 m of its path; wheel radius 12.5 cm, wheel base 0.9 m, wheel-speed limit 44 rad/s: on-the-spot turns at 6.1 rad/s,
0.3 rad per 20 Hz scan) driving a closed tour of random waypoints at ``speed`` (pure pursuit, 0.8 m
lookahead). Its odometry has the systematic scale errors of worn wheels (left radius 2 % large, right 3
%, wheel base 2 %) plus slip; the tracker is told the nominal geometry and ``systematic = 0.03``. The
EKF tracker starts from the true first pose and runs over every scan.

Per case (speed, scan rate) and seed set:
  ok        rows with status ok;  wrong = ok rows more than 5 cm or 3 deg off the truth
  rmse      RMSE of the ok rows' position (mm)
  out99.9   share of ok rows whose truth falls outside the reported 99.9 % ellipse (3-dof chi-square
            16.27 on the full pose error, heading wrapped)
  med, p99  wall-clock time per ``Tracker.step`` (ms, one core, the Python call included; a shared
            machine: compare within one run)
The seeds ``--seeds`` are those the tracker was tuned on; ``--held-out`` seeds were never looked at
while tuning and are reported on their own lines.

    python -m evaluations.eval_fast_drive [--seeds 1,2] [--held-out 11,12] [--seconds 20] [--beacons 200]
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from beaconloc.model.maps import Cylinder, Field, Map, map_from_dict
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.ekf import DiffDrive
from beaconloc.pipeline.tracker import Tracker, TrackerSettings
from beaconloc.sim.robot import DiffDriveParams, DiffDriveRobot, OdometryErrors
from beaconloc.sim.scenarios import random_waypoints, run
from beaconloc.sim.simulator import World

RADIUS = 0.04
#: (speed m/s, scan rate Hz) of the issue's cases
CASES = ((1.5, 20.0), (3.5, 20.0), (5.0, 20.0), (1.0, 5.0))
AGV = DiffDriveParams(wheel_radius_left=0.125, wheel_radius_right=0.125, wheel_base=0.9, ticks_per_rev=4096)
WORN = OdometryErrors(k_left=2.5e-5, k_right=2.5e-5, radius_scale_left=1.02, radius_scale_right=1.03,
                      wheel_base_scale=1.02)
CHI2_3_999 = 16.27


def tour(side: float, seed: int, speed: float):
    """A closed tour of 12 random waypoints in the square hall of side ``side`` (2 m from its walls,
    legs of at least 6 m), followed at ``speed`` with a 0.8 m lookahead."""
    fld = Field.rectangle(0.0, side, 0.0, side)
    return random_waypoints(fld, n=12, margin=2.0, seed=seed, speed=speed, min_spacing=6.0, lookahead=0.8)


def hall(n_beacons: int, n_clutter: int, seed: int, path: np.ndarray) -> tuple[Map, list]:
    """N reflectors named R001... uniform in a square of side 3 sqrt(N) m, at least 2 R + 5 cm apart, and
    n_clutter cylinders (even: rack legs R 2-3 cm, odd: pillars R 8-25 cm), all at least 0.3 m from each
    other and 0.7 m from the closed polyline ``path`` (the robot's aisle)."""
    side = 3.0 * math.sqrt(n_beacons)
    rng = np.random.default_rng(np.random.SeedSequence([seed, n_beacons, 14]))
    p = np.r_[path, path[:1]]
    aisle = np.concatenate([np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / 0.1)))
                            for a, b in zip(p[:-1], p[1:])])

    def clear(q, placed, gap):
        if np.hypot(aisle[:, 0] - q[0], aisle[:, 1] - q[1]).min() < 0.7:
            return False
        return all(math.hypot(q[0] - u[0], q[1] - u[1]) > gap for u in placed)

    xy: list = []
    while len(xy) < n_beacons:
        q = rng.uniform(0.0, side, 2)
        if clear(q, xy, 2 * RADIUS + 0.05):
            xy.append(q)
    clutter: list = []
    while len(clutter) < n_clutter:
        q = rng.uniform(0.5, side - 0.5, 2)
        if clear(q, xy + [(c.x, c.y) for c in clutter], 0.3):
            r = rng.uniform(0.02, 0.03) if len(clutter) % 2 == 0 else rng.uniform(0.08, 0.25)
            clutter.append(Cylinder(float(q[0]), float(q[1]), float(r)))
    width = max(3, len(str(n_beacons)))
    m = map_from_dict({"name": f"hall-{n_beacons}",
                       "beacons": [{"id": f"R{i + 1:0{width}d}", "x": float(x), "y": float(y), "radius": RADIUS}
                                   for i, (x, y) in enumerate(xy)],
                       "field": [[0, 0], [side, 0], [side, side], [0, side]]})
    return m, clutter


def run_case(m: Map, clutter: list, scenario, rate: float, seed: int, seconds: float) -> dict:
    lidar = lidar_preset("hokuyo-270").with_(scan_period=1.0 / rate)
    robot = DiffDriveRobot(params=AGV, errors=WORN, max_wheel_speed=44.0)
    world = World.from_map(m, clutter=clutter)
    sim = run(world, lidar, robot, scenario, seconds=seconds, seed=seed, odom_rate=100.0)
    od = sim.odometry
    settings = TrackerSettings(robot=DiffDrive(AGV.wheel_radius_left, AGV.wheel_radius_right, AGV.wheel_base,
                                               AGV.ticks_per_rev),
                               systematic=0.03)
    tr = Tracker(m, lidar, settings, odometry=np.c_[od[:, 0], od[:, 3:8]], initial_pose=sim.truth[0, 1:])
    ok = wrong = outside = 0
    err2, times = [], []
    for scan, truth in zip(sim.scans, sim.truth):
        t0 = time.perf_counter()
        row = tr.step(scan)
        times.append(time.perf_counter() - t0)
        if row.status != "ok":
            continue
        ok += 1
        e = row.pose - truth[1:]
        e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
        if math.hypot(e[0], e[1]) > 0.05 or abs(e[2]) > math.radians(3):
            wrong += 1
        err2.append(e[0] ** 2 + e[1] ** 2)
        try:
            outside += float(e @ np.linalg.solve(row.cov, e)) > CHI2_3_999
        except np.linalg.LinAlgError:
            outside += 1
    t = np.asarray(times) * 1e3
    return dict(rows=len(sim.scans), ok=ok, wrong=wrong, outside=outside, err2=err2, times=t)


def _ints(text: str) -> list:
    return [int(v) for v in text.split(",") if v.strip()]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1,2", help="seeds used while tuning")
    ap.add_argument("--held-out", default="11,12", help="seeds kept out of tuning (reported separately)")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--beacons", type=int, default=200)
    ap.add_argument("--clutter", type=int, default=60)
    ap.add_argument("--cases", default=",".join(f"{v:g}@{r:g}" for v, r in CASES),
                    help="speed@rate pairs, e.g. 3.5@20,1@5")
    a = ap.parse_args(argv)
    cases = [tuple(float(x) for x in c.split("@")) for c in a.cases.split(",")]
    print(f"{'case':>12} {'seeds':>8} {'rows':>5} {'ok':>5} {'wrong':>5} {'rmse':>7} {'out99.9':>7} "
          f"{'med':>7} {'p99':>7}")
    bad = 0
    for speed, rate in cases:
        for label, seeds in (("tuned", _ints(a.seeds)), ("held-out", _ints(a.held_out))):
            if not seeds:
                continue
            rows = ok = wrong = outside = 0
            err2, times = [], []
            for seed in seeds:
                sc = tour(3.0 * math.sqrt(a.beacons), seed, speed)
                m, clutter = hall(a.beacons, a.clutter, seed, sc.path)
                r = run_case(m, clutter, sc, rate, seed, a.seconds)
                rows += r["rows"]
                ok += r["ok"]
                wrong += r["wrong"]
                outside += r["outside"]
                err2 += r["err2"]
                times.append(r["times"])
            t = np.concatenate(times)
            rmse = 1e3 * math.sqrt(float(np.mean(err2))) if err2 else math.nan
            bad += wrong
            print(f"{speed:>5g} m/s {rate:>2g}Hz {label:>8} {rows:>5} {ok:>5} {wrong:>5} {rmse:>5.2f}mm "
                  f"{100.0 * outside / max(ok, 1):>6.2f}% {np.median(t):>5.2f}ms {np.quantile(t, 0.99):>5.1f}ms",
                  flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
