"""Tracker.step per scan, in process: the EKF's share of the ROS 2 node's latency.

``python -m bench.bench_tracker [--seconds S] [--seed N] [--repeats R]``: the drive of ``bench_ros2``
(``robot-at-factory-lite-asym5``, simtwo LiDAR at 20 Hz mounted (0, 0, pi), figure eight of S s, wheel
odometry) tracked from the start with the default TrackerSettings; each step timed in this thread's CPU time
(``time.thread_time``: on a shared machine the wall clock also counts the time other processes hold the
core). Prints per repeat the steps, p50 / mean / p99 in ms (the first 5 steps, which warm the caches, left
out) and the rows' ok count.
"""
from __future__ import annotations

import argparse
import math
import os
import time

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # single core
    os.environ.setdefault(_v, "1")

import numpy as np

from beaconloc.model.maps import load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.tracker import Tracker, TrackerSettings
from beaconloc.sim.scenarios import run
from beaconloc.sim.simulator import World


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the drive (s)")
    ap.add_argument("--seed", type=int, default=5, help="simulation seed (bench_ros2's drive: 5)")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    m = load_map("robot-at-factory-lite-asym5")
    lidar = lidar_preset("simtwo").with_(scan_period=0.05, T_base_laser=(0.0, 0.0, math.pi))
    sim = run(World.from_map(m), lidar, seconds=a.seconds, seed=a.seed)
    odo = np.column_stack([sim.odometry[:, [0, 3, 4, 5]], np.zeros((len(sim.odometry), 2))])  # t, x, y, theta
    for _ in range(a.repeats):
        tr = Tracker(m, lidar, TrackerSettings(), odometry=odo)
        dts, n_ok = [], 0
        for sc in sim.scans:
            t = time.thread_time()
            row = tr.step(sc)
            dts.append(time.thread_time() - t)
            n_ok += row.status == "ok"
        d = np.array(dts[5:]) * 1e3
        print(f"{len(dts)} steps ({n_ok} ok): Tracker.step p50 {np.percentile(d, 50):.3f} ms, mean {d.mean():.3f} ms, "
              f"p99 {np.percentile(d, 99):.3f} ms (thread CPU time)", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
