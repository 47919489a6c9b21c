"""The tracker's online odometry-scale estimate (tracker module docstring, "odometry scale"): a robot
whose wheel base is 25 % off (its odometry turns 1.25x or 0.8x too much) is tracked as well as one with
a calibrated odometry, and its covariance holds. Seeds 21-22 were never used while writing the estimator
(it was developed on a NAV350-like drive, evaluations in the report)."""
import math

import numpy as np
import pytest

from beaconloc.model.maps import load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.tracker import Tracker, TrackerSettings
from beaconloc.sim.robot import DiffDriveRobot, OdometryErrors
from beaconloc.sim.scenarios import figure_eight, run
from beaconloc.sim.simulator import World

MAP = load_map("robot-at-factory-lite-asym5")
LIDAR = lidar_preset("simtwo")


def _drive(wheel_base_scale: float, seed: int, estimate: bool):
    """Rows of a 30 s figure eight at 0.25 m/s tracked with the nominal geometry, and the tracker."""
    robot = DiffDriveRobot(errors=OdometryErrors(k_left=2.5e-5, k_right=2.5e-5, wheel_base_scale=wheel_base_scale))
    sim = run(World.from_map(MAP), LIDAR, robot, figure_eight(MAP.field, speed=0.25), seconds=30.0, seed=seed)
    od = sim.odometry
    tr = Tracker(MAP, LIDAR, TrackerSettings(estimate_scale=estimate), odometry=np.c_[od[:, 0], od[:, 3:8]],
                 initial_pose=sim.truth[0, 1:])
    err, outside, n_ok = [], 0, 0
    for scan, truth in zip(sim.scans, sim.truth):
        row = tr.step(scan)
        if row.status != "ok":
            continue
        n_ok += 1
        e = row.pose - truth[1:]
        e[2] = math.remainder(e[2], 2 * math.pi)
        err.append(e)
        outside += float(e @ np.linalg.solve(row.cov, e)) > 16.27   # 3-dof chi-square, 99.9 %
    e = np.array(err)
    return dict(n=len(sim.scans), ok=n_ok, rmse=math.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)),
                outside=outside / max(n_ok, 1), scale=tr.odometry_scale, scale_var=tr.odometry_scale_var)


@pytest.mark.parametrize("wheel_base_scale,seed", [(1.25, 21), (0.8, 22)])
def test_a_wrong_turn_scale_is_learned(wheel_base_scale, seed):
    """The true turn is the odometry's times b_nominal / b_true: the estimate finds it within 3 %, the
    distance scale stays 1 within 1 %; RMSE within 1.2x the calibrated robot's on the same seed, and no
    more than 2 % of the ok rows outside their 99.9 % ellipse."""
    bad = _drive(wheel_base_scale, seed, estimate=True)
    good = _drive(1.0, seed, estimate=True)
    k_d, k_t = bad["scale"]
    assert abs(k_t - 1.0 / wheel_base_scale) < 0.03, bad
    assert abs(k_d - 1.0) < 0.01, bad
    assert bad["ok"] >= 0.97 * bad["n"], bad
    assert bad["rmse"] <= 1.2 * good["rmse"], (bad, good)
    assert bad["outside"] <= 0.02, bad
    assert abs(good["scale"][1] - 1.0) < 0.03 and abs(good["scale"][0] - 1.0) < 0.01, good


def test_the_estimate_helps_against_not_learning():
    """Without the estimate, the same 25 % error costs accuracy (the tracker leans on relocalization)."""
    on = _drive(1.25, 23, estimate=True)
    off = _drive(1.25, 23, estimate=False)
    assert off["scale"] == (1.0, 1.0)
    assert on["rmse"] < off["rmse"], (on, off)
