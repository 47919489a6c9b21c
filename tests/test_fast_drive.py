"""Fast AGVs (issue 14): the tracker stays right at 3.5 m/s, and an association that leaves most
detections unexplained is never an ok row (evaluations/eval_fast_drive.py, short runs)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.ekf import DiffDrive
from beaconloc.pipeline.tracker import Tracker, TrackerSettings
from beaconloc.sim.robot import DiffDriveRobot
from beaconloc.sim.scenarios import run
from beaconloc.sim.simulator import World
from evaluations import eval_fast_drive as E


def _drive(speed: float, seed: int = 3, seconds: float = 1.5, beacons: int = 60, clutter: int = 20):
    sc = E.tour(3.0 * math.sqrt(beacons), seed, speed)
    m, cl = E.hall(beacons, clutter, seed, sc.path)
    lidar = lidar_preset("hokuyo-270")
    sim = run(World.from_map(m, clutter=cl), lidar, DiffDriveRobot(params=E.AGV, errors=E.WORN, max_wheel_speed=44.0),
              sc, seconds=seconds, seed=seed, odom_rate=100.0)
    od = np.c_[sim.odometry[:, 0], sim.odometry[:, 3:8]]
    robot = DiffDrive(E.AGV.wheel_radius_left, E.AGV.wheel_radius_right, E.AGV.wheel_base, E.AGV.ticks_per_rev)
    return m, lidar, sim, od, TrackerSettings(robot=robot, systematic=0.03)


def _errors(rows, truth):
    out = []
    for r, t in zip(rows, truth):
        e = r.pose - t[1:]
        out.append((r.status, math.hypot(e[0], e[1]), abs((e[2] + math.pi) % (2 * math.pi) - math.pi)))
    return out


def test_hall_names_its_reflectors_and_keeps_the_aisle_clear():
    sc = E.tour(3.0 * math.sqrt(50), 1, 2.0)
    m, cl = E.hall(50, 10, 1, sc.path)
    assert list(m.ids[:2]) == ["R001", "R002"] and len(m.ids) == 50 and len(cl) == 10
    p = np.r_[sc.path, sc.path[:1]]
    aisle = np.concatenate([np.linspace(a, b, 200) for a, b in zip(p[:-1], p[1:])])
    obst = np.r_[m.beacon_xy, [(c.x, c.y) for c in cl]]
    assert np.hypot(aisle[:, None, 0] - obst[None, :, 0], aisle[:, None, 1] - obst[None, :, 1]).min() > 0.65
    assert sorted({c.radius < 0.05 for c in cl}) == [False, True]   # rack legs and pillars


def test_tracking_at_3_5_m_s_applies_the_odometry_and_stays_within_5_cm():
    # 17.5 cm per 20 Hz scan: the odometry used to be refused as a jump above 3 m/s, and the tracker
    # then made ok rows 0.1-0.9 m off on 2-3 chance pairs
    m, lidar, sim, od, st = _drive(3.5)
    assert np.hypot(*np.diff(sim.truth[:, 1:3], axis=0).T).max() > 0.16
    tr = Tracker(m, lidar, st, odometry=od, initial_pose=sim.truth[0, 1:])
    rows = [tr.step(s) for s in sim.scans]
    assert tr.odometry.n_jumps == 0
    errs = _errors(rows, sim.truth)
    assert all(st_ == "ok" for st_, _, _ in errs)
    assert max(d for _, d, _ in errs) < 0.05 and max(a for _, _, a in errs) < math.radians(3)
    assert all(r.n_beacons >= 10 for r in rows)


@pytest.mark.parametrize("offset", [(0.15, 0.0, 0.0), (0.0, 0.18, 0.0), (0.12, 0.0, 0.02)])
def test_a_prediction_off_by_15_cm_never_gives_an_ok_row_on_chance_pairs(offset):
    # a confident prior (sigma 2 cm) 12-18 cm off, as a fast robot's prediction without its odometry:
    # the gate pairs 2-4 of ~29 detections by chance (before: ok rows 10-17 cm off on them); the
    # scan's global identification finds the pose that explains the others (relocalized)
    m, lidar, sim, od, st = _drive(1.0, seconds=0.5)
    start = sim.truth[0, 1:] + np.array(offset)
    tr = Tracker(m, lidar, st, odometry=od, initial_pose=start, initial_cov=np.diag([4e-4, 4e-4, 1e-4]))
    rows = [tr.step(s) for s in sim.scans]
    errs = _errors(rows, sim.truth)
    assert all(d < 0.05 for s_, d, _ in errs if s_ == "ok")
    assert "relocalized" in rows[0].event and rows[0].n_beacons >= 20
    assert all(s_ == "ok" for s_, _, _ in errs)


def test_contradiction_rule():
    assert Tracker._contradicted(2, 22) and Tracker._contradicted(4, 26)
    assert not Tracker._contradicted(20, 26)     # most explained
    assert not Tracker._contradicted(1, 3)       # fewer than 3 unexplained
    assert not Tracker._contradicted(5, 10)      # half explained
