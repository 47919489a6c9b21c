"""Tracker.step per scan, in process: the EKF's share of the ROS 2 node's latency.

``python -m bench.bench_tracker [--seconds S] [--seed N] [--repeats R] [--period P]``: the drive of
``bench_ros2`` (``robot-at-factory-lite-asym5``, simtwo LiDAR at 20 Hz mounted (0, 0, pi), figure eight of
S s, wheel odometry) tracked from the start with the default TrackerSettings; each step timed in this
thread's CPU time (``time.thread_time``: on a shared machine the wall clock also counts the time other
processes hold the core). Prints per repeat the steps, p50 / mean / p99 in ms (the first 5 steps, which
warm the caches, left out) and the rows' ok count.

``--period P`` (s, default 0.05 = the node's 20 Hz): each scan is stepped after a pause of P s, as in the
node, which sleeps in its wait set between scans ("paced"), and then at once a second time on a twin
tracker fed the same inputs ("back to back"; the same rows, checked). The two lines differ by the cost of
a cold start: after a pause of a few ms or more the CPU's caches, branch predictors and TLB no longer hold
the step's code and data (other processes and the hypervisor ran in between), and the same step costs
about twice the CPU time (``docs/performance.md``). The paced figure is the one comparable with the
node's; ``--period 0`` runs only back to back.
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


def _line(name: str, dts: list, n_ok: int) -> str:
    d = np.array(dts[5:]) * 1e3
    return (f"{len(dts)} steps ({n_ok} ok), {name}: Tracker.step p50 {np.percentile(d, 50):.3f} ms, "
            f"mean {d.mean():.3f} ms, p99 {np.percentile(d, 99):.3f} ms (thread CPU time)")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the drive (s)")
    ap.add_argument("--seed", type=int, default=5, help="simulation seed (bench_ros2's drive: 5)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--period", type=float, default=0.05,
                    help="pause before each paced step (s; the node's scan period); 0: back to back only")
    a = ap.parse_args()
    m = load_map("robot-at-factory-lite-asym5")
    lidar = lidar_preset("simtwo").with_(scan_period=0.05, T_base_laser=(0.0, 0.0, math.pi))
    sim = run(World.from_map(m), lidar, seconds=a.seconds, seed=a.seed)
    odo = np.column_stack([sim.odometry[:, [0, 3, 4, 5]], np.zeros((len(sim.odometry), 2))])  # t, x, y, theta
    paced = a.period > 0
    for _ in range(a.repeats):
        warm = Tracker(m, lidar, TrackerSettings(), odometry=odo)
        cold = Tracker(m, lidar, TrackerSettings(), odometry=odo) if paced else None
        d_warm, d_cold, n_ok = [], [], 0
        for sc in sim.scans:
            if paced:
                time.sleep(a.period)
                t = time.thread_time()
                row_cold = cold.step(sc)
                d_cold.append(time.thread_time() - t)
            t = time.thread_time()
            row = warm.step(sc)
            d_warm.append(time.thread_time() - t)
            if paced and not (np.array_equal(row.pose, row_cold.pose, equal_nan=True) and row.status == row_cold.status):
                raise SystemExit(f"the twin trackers differ at {sc.stamp}: {row_cold.pose} vs {row.pose}")
            n_ok += row.status == "ok"
        if paced:
            print(_line(f"paced ({a.period * 1e3:g} ms pause before each, as in the node)", d_cold, n_ok), flush=True)
        print(_line("back to back" + (" (the same step again at once)" if paced else ""), d_warm, n_ok), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
