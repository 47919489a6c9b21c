"""Ray-casting throughput: the C++ batch calls vs a plain-numpy vectorised ray caster, same run, one core.

Scene: 4 beacons (Robot@Factory Lite corners), 4 walls around them, 10 clutter objects in the field
(5 cylinders, 5 boxes = 20 segments); a 360-ray SimTwo fan; random robot poses in the field.

    python -m bench.bench_raycast [--batch 2000] [--repeat 10] [--numpy-scans 50] [--no-hour]

Prints scans/s of ``_core.cast_scans`` (fast path, static poses), of ``_core.cast_rays`` (general path,
one pose per ray) and of ``simulator.reference_cast_rays`` (numpy), the ratios, the largest range
difference between them, and the wall time of a one-hour 10 Hz drive (``scenarios.run``).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # single core: no BLAS helper threads
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import platform
import time

import numpy as np

from beaconloc import _core
from beaconloc.model.maps import Box, load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.sim.simulator import World, reference_cast_rays


def bench_scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    beacons = np.array([[0.9, 0.65, 0.05, 0], [-0.9, 0.65, 0.05, 1], [-0.9, -0.65, 0.05, 2],
                        [0.9, -0.65, 0.05, 3]])
    walls = np.array([[-1.2, -1.0, 1.2, -1.0], [1.2, -1.0, 1.2, 1.0], [1.2, 1.0, -1.2, 1.0],
                      [-1.2, 1.0, -1.2, -1.0]])
    cyl = np.c_[rng.uniform([-0.7, -0.5], [0.7, 0.5], (5, 2)), np.full(5, 0.04), np.full(5, -2)]
    segs = [np.c_[walls, np.full(4, -1)]]
    for x, y, yaw in rng.uniform([-0.7, -0.5, -np.pi], [0.7, 0.5, np.pi], (5, 3)):
        segs.append(np.c_[Box(x, y, 0.10, 0.06, yaw).segments(), np.full(4, -2)])
    return np.vstack([beacons, cyl]), np.vstack(segs)


def random_poses(n, seed=1):
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-0.8, 0.8, n), rng.uniform(-0.55, 0.55, n), rng.uniform(-np.pi, np.pi, n)]


def timed(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return out, float(np.median(times)), float(np.min(times))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=2000, help="scans per C++ batch call")
    ap.add_argument("--repeat", type=int, default=10, help="timed calls per measurement")
    ap.add_argument("--numpy-scans", type=int, default=50, help="scans per numpy call")
    ap.add_argument("--no-hour", action="store_true", help="skip the one-hour scenario run")
    a = ap.parse_args(argv)

    C, S = bench_scene()
    lidar = lidar_preset("simtwo")
    n = lidar.n_rays
    fan = (float(lidar.angle_min), float(lidar.angle_increment), n)
    P = random_poses(a.batch)
    print(f"machine: {platform.machine()} {platform.processor() or ''} python {platform.python_version()} "
          f"numpy {np.__version__}; scene: {len(C)} circles, {len(S)} segments; {n} rays")

    (r_fast, t_fast), med, best = timed(lambda: _core.cast_scans(C, S, P, *fan, 6.0), a.repeat)
    fast = a.batch / med
    print(f"C++ cast_scans (fast path)   : {fast:12,.0f} scans/s  (median of {a.repeat} calls of "
          f"{a.batch} scans; best {a.batch / best:,.0f})")

    m = max(1, min(a.numpy_scans, a.batch))
    laser = np.repeat(P[:m], n, axis=0)
    angles = np.tile(lidar.angles(), m)
    (r_gen, t_gen), med_g, _ = timed(lambda: _core.cast_rays(C, S, laser, angles, 6.0), a.repeat)
    general = m / med_g
    (r_np, t_np), med_np, _ = timed(lambda: reference_cast_rays(C, S, laser, angles, 6.0),
                                    max(2, a.repeat // 3))
    numpy_rate = m / med_np
    print(f"C++ cast_rays (general path) : {general:12,.0f} scans/s  (one pose per ray, {m} scans a call)")
    print(f"numpy reference_cast_rays    : {numpy_rate:12,.0f} scans/s  ({m} scans a call)")
    print(f"ratio fast path / numpy      : {fast / numpy_rate:12.1f} x")
    print(f"ratio general path / numpy   : {general / numpy_rate:12.1f} x")
    rf = r_fast[:m].reshape(-1)
    fin = np.isfinite(rf)
    agree_inf = np.array_equal(fin, np.isfinite(r_np)) and np.array_equal(fin, np.isfinite(r_gen))
    diff = max(np.abs(rf[fin] - r_np[fin]).max(initial=0), np.abs(rf[fin] - r_gen[fin]).max(initial=0))
    print(f"agreement                    : same hits {agree_inf}, max |range diff| {diff:.2e} m, "
          f"same tags {np.mean(t_fast[:m].reshape(-1) == t_np):.4%}")

    if not a.no_hour:
        from beaconloc.sim.robot import DiffDriveRobot
        from beaconloc.sim.scenarios import figure_eight, run
        m_raf = load_map("robot-at-factory-lite")
        world = World.from_map(m_raf)
        lid = lidar.with_(scan_period=0.1)
        robot = DiffDriveRobot().with_errors(k_left=1e-5, k_right=1e-5, wheel_base_scale=1.01)
        t = time.perf_counter()
        res = run(world, lid, robot, figure_eight(m_raf.field), seconds=3600.0, seed=0, odom_rate=50.0)
        dt = time.perf_counter() - t
        print(f"scenarios.run one hour @10 Hz: {len(res.scans):,} scans, {len(res.odometry):,} odometry rows "
              f"in {dt:.1f} s ({len(res.scans) / dt:,.0f} simulated scans/s, moving, per-ray poses)")


if __name__ == "__main__":
    main()
