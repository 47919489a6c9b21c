"""The ROS 2 node's per-scan messages: cyclonedds' IDL (de)serialisation against beaconloc.live.ros2_cdr.

``python -m bench.bench_ros2_codec [--n 2000]``: per message, microseconds per call (this thread's CPU
time) of ``msg.serialize()`` / ``Type.deserialize(bytes)`` and of ``ros2_cdr.encode_*`` / ``decode`` on
the same message (a pose with its covariance, a TFMessage of one transform, a 360-ray LaserScan and an
Odometry), after checking both give the same bytes / the same message.
"""
from __future__ import annotations

import argparse
import math
import time

from beaconloc.live import ros2_cdr as C
from beaconloc.live import ros2_msgs as M


def _us(f, n: int) -> float:
    t = time.thread_time()
    for _ in range(n):
        f()
    return (time.thread_time() - t) / n * 1e6


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=2000, help="calls per measurement")
    n = ap.parse_args().n
    cov = [0.0] * 36
    cov[0], cov[7], cov[35], cov[1], cov[6] = 1e-4, 2e-4, 1e-3, 1e-5, 1e-5
    pose = M.PoseWithCovarianceStamped_(M.Header_(M.time_msg(12.5), "map"),
                                        M.PoseWithCovariance_(M.Pose_(M.Point_(1.0, 2.0, 0.0), M.quaternion(0.3)), cov))
    tf = M.TFMessage_([M.TransformStamped_(M.Header_(M.time_msg(13.5), "map"), "odom",
                                           M.Transform_(M.Vector3_(1.0, 2.0, 0.0), M.quaternion(0.2)))])
    scan = M.LaserScan_(M.Header_(M.time_msg(1.0), "laser"), -math.pi, math.pi, 2 * math.pi / 360, 1e-4, 0.1, 0.1,
                        12.0, [1.5 + 0.01 * k for k in range(360)], [])
    odom = M.Odometry_(M.Header_(M.time_msg(1.0), "odom"), "base_link",
                       M.PoseWithCovariance_(M.Pose_(M.Point_(0.5, 0.1, 0.0), M.quaternion(0.1)), cov))
    print(f"{'message':32s} {'cyclonedds us':>13s} {'ros2_cdr us':>11s}")
    for name, msg, enc in (("PoseWithCovarianceStamped encode", pose, C.encode_pose), ("TFMessage encode", tf, C.encode_tf)):
        b = msg.serialize()
        assert enc(msg) == b + b"\x00" * (-len(b) % 4)
        print(f"{name:32s} {_us(msg.serialize, n):13.1f} {_us(lambda: enc(msg), n):11.1f}")
    for name, msg in (("LaserScan (360 rays) decode", scan), ("Odometry decode", odom), ("TFMessage decode", tf)):
        b, typ = msg.serialize(), type(msg)
        assert C.decode(b, typ) == typ.deserialize(b)
        print(f"{name:32s} {_us(lambda: typ.deserialize(b), n):13.1f} {_us(lambda: C.decode(b, typ), n):11.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
