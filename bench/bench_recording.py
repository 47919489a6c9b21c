"""Benchmark: writing and reading a simulator-sized recording (LaserScan + Odometry + ground truth).

    python -m bench.bench_recording [--scans N] [--rays R]

Writes N LaserScans (R rays) + N Odometry + N ground-truth messages with
:class:`beaconloc.io.recording.RecordingWriter` (MCAP), reads the scans and odometry back, and prints
messages per second. Baseline, measured in the same run on the first N/10 scans: the plain rosbags
recipe that looks up the message classes in the typestore for every message and serialises with
``typestore.serialize_cdr`` (what a first implementation typically does). Single process, one core.
"""
from __future__ import annotations

import argparse
import math
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from beaconloc.io.recording import RecordingWriter, open_recording
from beaconloc.model.scan import Scan


def _inputs(n: int, rays: int):
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 8.0, size=rays)
    t = 0.1 * np.arange(n)
    return t, base, rng


def write_beaconloc(path: Path, n: int, rays: int) -> float:
    t, base, rng = _inputs(n, rays)
    inc = 2 * math.pi / rays
    t0 = time.perf_counter()
    with RecordingWriter(path) as w:
        for k in range(n):
            s = Scan(stamp=float(t[k]), ranges=base, angle_min=-math.pi, angle_increment=inc,
                     range_min=0.1, range_max=10.0, time_increment=0.1 / rays, scan_time=0.1)
            w.write_scan("/scan", s, "laser")
            w.write_odometry("/odom", float(t[k]), (0.01 * k, 0.0, 0.001 * k), 0.1, 0.01)
            w.write_ground_truth("/ground_truth", float(t[k]), 0.01 * k, 0.0, 0.001 * k)
    return time.perf_counter() - t0


def write_naive(path: Path, n: int, rays: int) -> float:
    """Baseline: per-message typestore lookups, Python-level range conversion."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    t, base, rng = _inputs(n, rays)
    inc = 2 * math.pi / rays
    t0 = time.perf_counter()
    ts = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(path, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP) as w:
        cs = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        co = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=ts)
        cg = w.add_connection("/ground_truth", "nav_msgs/msg/Odometry", typestore=ts)
        for k in range(n):
            stamp = float(t[k])
            sec = int(stamp)
            nsec = int(round((stamp - sec) * 1e9))
            T = ts.types
            ranges = np.array([r if 0.1 <= r <= 10.0 else math.inf for r in base], dtype=np.float32)
            hdr = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                          frame_id="laser")
            msg = T["sensor_msgs/msg/LaserScan"](
                header=hdr, angle_min=-math.pi, angle_max=-math.pi + inc * (rays - 1), angle_increment=inc,
                time_increment=0.1 / rays, scan_time=0.1, range_min=0.1, range_max=10.0, ranges=ranges,
                intensities=np.zeros(0, np.float32))
            w.write(cs, sec * 10**9 + nsec, ts.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))
            for conn, frame in ((co, "odom"), (cg, "map")):
                th = 0.001 * k
                od = T["nav_msgs/msg/Odometry"](
                    header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                                    frame_id=frame),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=T["geometry_msgs/msg/Pose"](
                            position=T["geometry_msgs/msg/Point"](x=0.01 * k, y=0.0, z=0.0),
                            orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(th / 2),
                                                                          w=math.cos(th / 2))),
                        covariance=np.zeros(36)),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](linear=T["geometry_msgs/msg/Vector3"](x=0.1, y=0.0, z=0.0),
                                                           angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.01)),
                        covariance=np.zeros(36)))
                w.write(conn, sec * 10**9 + nsec, ts.serialize_cdr(od, "nav_msgs/msg/Odometry"))
    return time.perf_counter() - t0


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=36000)
    ap.add_argument("--rays", type=int, default=360)
    a = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_recording_"))
    try:
        n, nb = a.scans, max(1, a.scans // 10)
        t_ours = write_beaconloc(tmp / "ours", n, a.rays)
        t_naive = write_naive(tmp / "naive", nb, a.rays)
        t_ours_small = write_beaconloc(tmp / "ours_small", nb, a.rays)
        size = sum(f.stat().st_size for f in (tmp / "ours").iterdir())
        t0 = time.perf_counter()
        with open_recording(tmp / "ours") as rec:
            n_read = sum(1 for _ in rec.scans())
            odom = rec.odometry("/odom")
        t_read = time.perf_counter() - t0
        assert n_read == n and odom.shape == (n, 6)
        print(f"write {3 * n} messages ({n} scans x {a.rays} rays + {n} odom + {n} truth): "
              f"{t_ours:.2f} s, {3 * n / t_ours:,.0f} msgs/s, {size / 1e6:.1f} MB")
        print(f"baseline (per-message typestore lookups), {3 * nb} messages: {t_naive:.2f} s, "
              f"{3 * nb / t_naive:,.0f} msgs/s; beaconloc on the same {3 * nb}: {t_ours_small:.2f} s; "
              f"ratio {t_naive / t_ours_small:.2f}x")
        print(f"read back {n} scans + {n} odometry: {t_read:.2f} s, {2 * n / t_read:,.0f} msgs/s")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
