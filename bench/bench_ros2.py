"""Benchmark of ``beaconloc ros2`` over loopback DDS: latency in the node's own timing, accuracy and covariance.

``python -m bench.bench_ros2 [--seconds S] [--realtime-priority N] [--cpu-affinity CPUS]``. The node runs as ``beaconloc ros2`` in a subprocess on a
random domain id; this process is the ROS 2 side (scans best effort, odometry, TF, as drivers publish them,
paced in real time) and reads back the poses. Two runs:

- static: 60 held-out static poses of ``robot-at-factory-lite-asym5``, laser mounted (0.05, -0.02, pi) on
  /tf_static, ``--tracker none``, 20 Hz;
- drive: a figure eight of ``S`` s (default 20) with scans at 20 Hz and nav_msgs/Odometry at 50 Hz, the
  default tracker (the EKF once odometry arrives).

Columns: scans published / answered by the node / poses received; the node's latency p50 and p99 (from the
wake-up that found the scan ready to the pose and map -> odom written) and its wait for odometry (p99);
``cpu50`` / ``cpu99``: the node thread's CPU time over the same span (the latency minus the time other
processes held the core: on a loaded machine the tail of the latency is the scheduler's, not the node's);
position and heading error p95 against the truth; first, the machine's own tail (:func:`machine_jitter`: a
fixed workload the size of the node's median scan, its p99 against its p50) and its cold start
(:func:`machine_cold`: numpy-heavy code after a 50 ms pause against the same code again at once); ``out99.9``: the share of poses whose truth lies outside
the 99.9 % ellipsoid of the reported (x, y, yaw) covariance (chi-square 3 dof, 16.27), expected 0.1 %;
``steal %``: the share of the machine's time a hypervisor took its cores during the run (:func:`host_steal`):
on a virtual machine the tail follows it (``bench_ros2_tail`` takes the slow scans apart).
"""
from __future__ import annotations

import argparse
import math
import os
import random
import re
import subprocess
import sys
import time

import numpy as np

from beaconloc.live import ros2_msgs as M
from beaconloc.live.ros2 import LOOPBACK_XML, _compose, _invert
from beaconloc.model.maps import load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.sim.scenarios import run, static_poses
from beaconloc.sim.simulator import World

ASYM5 = "robot-at-factory-lite-asym5"
CHI2_3_999 = 16.266


class Side:
    """The ROS 2 side on the node's own message types (the interop test uses independent ones)."""

    def __init__(self, domain: int):
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        self.domain = Domain(domain, LOOPBACK_XML)
        dp = self.dp = DomainParticipant(domain)
        rel = Policy.Reliability.Reliable(duration(milliseconds=200))
        be, tl, vol, kl = Policy.Reliability.BestEffort, Policy.Durability.TransientLocal, Policy.Durability.Volatile, \
            Policy.History.KeepLast
        self.scan = DataWriter(dp, Topic(dp, "rt/scan", M.LaserScan_), Qos(be, vol, kl(5)))
        self.odom = DataWriter(dp, Topic(dp, "rt/odom", M.Odometry_), Qos(rel, vol, kl(50)))
        self.tf = DataWriter(dp, Topic(dp, "rt/tf", M.TFMessage_), Qos(rel, vol, kl(100)))
        self.tf_static = DataWriter(dp, Topic(dp, "rt/tf_static", M.TFMessage_), Qos(rel, tl, kl(1)))
        self.pose = DataReader(dp, Topic(dp, "rt/beaconloc/pose", M.PoseWithCovarianceStamped_), Qos(rel, tl, kl(5000)))
        self.poses = []

    def wait(self, timeout=20.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.scan.get_matched_subscriptions() and self.pose.get_matched_publications() \
                    and self.odom.get_matched_subscriptions() and self.tf_static.get_matched_subscriptions():
                return True
            time.sleep(0.05)
        return False

    def drain(self):
        self.poses += [s for s in self.pose.take(N=1000) if s.sample_info.valid_data]


def _tf(parent, child, t, p):
    return M.TransformStamped_(M.Header_(M.time_msg(t), parent), child,
                               M.Transform_(M.Vector3_(p[0], p[1], 0.0), M.quaternion(p[2])))


def _scan(sc, t, frame="laser"):
    n = len(sc.ranges)
    return M.LaserScan_(M.Header_(M.time_msg(t), frame), sc.angle_min, sc.angle_min + (n - 1) * sc.angle_increment,
                        sc.angle_increment, sc.time_increment, sc.scan_time, sc.range_min, sc.range_max,
                        [float(r) for r in sc.ranges], [])


#: Extra options of every node this benchmark starts (``--realtime-priority N``, ``--cpu-affinity CPUS``).
NODE_ARGS: list = []
#: How the node's Python starts: the CLI module, or ``["-c", script]`` for a wrapper that instruments the
#: node's process before running the CLI (bench_ros2_step, bench_ros2_tail); NODE_ENV: variables added.
NODE_LAUNCH: list = ["-m", "beaconloc.jobs.cli"]
NODE_ENV: dict = {}


def _node(domain, *args):
    env = {k: v for k, v in os.environ.items() if k not in ("CYCLONEDDS_URI", "ROS_DOMAIN_ID")}
    env.update(NODE_ENV)
    return subprocess.Popen([sys.executable, *NODE_LAUNCH, "ros2", "--domain-id", str(domain),
                             "--no-status", "--timeout", "10", "--map", ASYM5, *NODE_ARGS, *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


def _score(poses, truth_of):
    e, out = [], 0
    for p in poses:
        tr = truth_of(M.stamp_of(p.header.stamp))
        if tr is None:
            continue
        est = np.array([p.pose.pose.position.x, p.pose.pose.position.y, M.yaw_of(p.pose.pose.orientation)])
        d = est - tr
        d[2] = math.remainder(d[2], 2 * math.pi)
        c = np.array(p.pose.covariance).reshape(6, 6)[np.ix_([0, 1, 5], [0, 1, 5])]
        out += float(d @ np.linalg.solve(c, d)) > CHI2_3_999
        e.append((math.hypot(d[0], d[1]), abs(d[2])))
    e = np.array(e).reshape(-1, 2)
    return e, out


def bench_static(domain):
    m = load_map(ASYM5)
    mount = (0.05, -0.02, math.pi)
    lidar = lidar_preset("simtwo").with_(T_base_laser=mount)
    rng = np.random.default_rng(7)
    lo, hi = m.field.polygon.min(0) + 0.15, m.field.polygon.max(0) - 0.15
    poses = np.c_[rng.uniform(lo[0], hi[0], 60), rng.uniform(lo[1], hi[1], 60), rng.uniform(-math.pi, math.pi, 60)]
    sim = run(World.from_map(m), lidar, scenario=static_poses(poses), seed=11)
    T_map_odom = (0.3, -0.2, 0.4)
    proc = _node(domain, "--tracker", "none", "--max-scans", "60")
    side = Side(domain)
    assert side.wait(), "node not discovered"
    side.tf_static.write(M.TFMessage_([_tf("base_link", "laser", 0.0, mount)]))
    t0 = 1000.0
    start = time.monotonic()
    for k, sc in enumerate(sim.scans):
        t = t0 + 0.05 * k
        side.tf.write(M.TFMessage_([_tf("odom", "base_link", t, _compose(_invert(T_map_odom), tuple(poses[k])))]))
        side.scan.write(_scan(sc, t))
        side.drain()
        time.sleep(max(0.0, start + 0.05 * (k + 1) - time.monotonic()))
    out, err = proc.communicate(timeout=30)
    time.sleep(0.2)
    side.drain()
    def truth_of(t):    # None: a pose of no scan sent here (another participant on the same domain)
        k = int(round((t - t0) / 0.05))
        return poses[k] if 0 <= k < len(poses) else None
    e, n_out = _score(side.poses, truth_of)
    return 60, out, e, n_out, len(side.poses)


def bench_drive(domain, seconds):
    m = load_map(ASYM5)
    lidar = lidar_preset("simtwo").with_(scan_period=0.05, T_base_laser=(0.0, 0.0, math.pi))
    sim = run(World.from_map(m), lidar, seconds=seconds, seed=5)
    n, odo = len(sim.scans), sim.odometry
    proc = _node(domain, "--max-scans", str(n), "--laser-mount", f"0,0,{math.pi}")
    side = Side(domain)
    assert side.wait(), "node not discovered"
    t0, j = 500.0, 0
    start = time.monotonic()
    for k, sc in enumerate(sim.scans):
        t_arrive = sim.truth[k, 0] + lidar.scan_period
        while j < len(odo) and odo[j, 0] <= t_arrive + 0.02:
            o = M.Odometry_(M.Header_(M.time_msg(t0 + odo[j, 0]), "odom"), "base_link")
            o.pose.pose.position.x, o.pose.pose.position.y = float(odo[j, 3]), float(odo[j, 4])
            o.pose.pose.orientation = M.quaternion(float(odo[j, 5]))
            side.odom.write(o)
            j += 1
        side.scan.write(_scan(sc, t0 + sim.truth[k, 0]))
        side.drain()
        time.sleep(max(0.0, start + t_arrive - time.monotonic()))
    out, err = proc.communicate(timeout=30)
    time.sleep(0.2)
    side.drain()

    def truth_of(t):
        k = int(round((t - t0) / lidar.scan_period))
        return sim.truth[k, 1:4] if 0 <= k < n else None
    e, n_out = _score(side.poses, truth_of)
    return n, out, e, n_out, len(side.poses)


def machine_jitter(ms: float = 2.0, n: int = 2000) -> tuple:
    """The machine's own tail: a fixed pure-Python workload of about ``ms`` ms (the node's median CPU time per
    scan) run ``n`` times in this thread, nothing else of ours running -> (CPU p50, p99, wall p50, p99) in ms.
    On a shared or virtual machine the p99 is several times the p50 (other processes, the hypervisor taking
    the core: counted in the thread's CPU time too), and no code of the node's can beat that floor."""
    def work(k):
        s = 0
        for i in range(k):
            s += i * i
        return s

    k, t = 1000, time.thread_time()
    work(k)
    k = max(1000, int(k * ms * 1e-3 / max(time.thread_time() - t, 1e-6)))
    cpu, wall = [], []
    for _ in range(n):
        t, w = time.thread_time(), time.perf_counter()
        work(k)
        cpu.append(time.thread_time() - t)
        wall.append(time.perf_counter() - w)
    c, w = np.array(cpu) * 1e3, np.array(wall) * 1e3
    return (np.percentile(c, 50), np.percentile(c, 99), np.percentile(w, 50), np.percentile(w, 99))


def machine_cold(pause: float = 0.05, n: int = 100) -> tuple:
    """The machine's cold start: a numpy-heavy workload of ~0.5 ms (many small calls, as a tracker step) run
    after a ``pause`` s sleep, then at once again, ``n`` times -> (CPU p50 after the pause, p50 at once) in ms.
    Here code that waited a scan period costs about twice its warm CPU time (caches, branch predictors and
    TLB refilled; a tight loop such as :func:`machine_jitter`'s does not show it): the node, which sleeps
    between scans, always runs cold, a benchmark looping back to back never does."""
    a = np.random.default_rng(0).random(500)

    def work():
        for _ in range(10):
            b = np.sort(a)
            c = np.cumsum(b)
            d = np.hypot(a, np.interp(a, b, c))
            f = np.stack([a, d])
            f.T @ f[:, :3]

    cold, warm = [], []
    for _ in range(n):
        time.sleep(pause)
        t0 = time.thread_time()
        work()
        t1 = time.thread_time()
        work()
        cold.append(t1 - t0)
        warm.append(time.thread_time() - t1)
    return np.percentile(cold, 50) * 1e3, np.percentile(warm, 50) * 1e3


def host_steal() -> tuple:
    """(steal ticks, all ticks) of this machine so far (/proc/stat's first line; (0, 0) where there is none):
    the time a hypervisor ran something else on the cores this machine thought it had."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (v[7], sum(v[:8])) if len(v) >= 8 else (0, 0)


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the drive (s)")
    ap.add_argument("--realtime-priority", type=int, default=None,
                    help="run the node with --realtime-priority N (SCHED_FIFO; needs the permission)")
    ap.add_argument("--cpu-affinity", default=None, help="run the node with --cpu-affinity CPUS")
    a = ap.parse_args()
    if a.realtime_priority is not None:
        NODE_ARGS.extend(["--realtime-priority", str(a.realtime_priority)])
    if a.cpu_affinity is not None:
        NODE_ARGS.extend(["--cpu-affinity", a.cpu_affinity])
    if NODE_ARGS:
        print(f"node: {' '.join(NODE_ARGS)}", flush=True)
    j = machine_jitter()
    print(f"machine: a fixed {j[0]:.2f} ms workload takes p99 {j[1]:.2f} ms of CPU time, {j[3]:.2f} ms wall "
          f"(p50 {j[2]:.2f} ms): the floor of any p99 here", flush=True)
    c = machine_cold()
    print(f"machine: numpy-heavy code after a 50 ms pause takes {c[0]:.2f} ms of CPU time, {c[1]:.2f} ms again at "
          f"once ({c[0] / c[1]:.1f}x): the node sleeps between scans and runs cold", flush=True)
    rows = []
    for name, fn in (("static", lambda d: bench_static(d)), ("drive", lambda d: bench_drive(d, a.seconds))):
        d = random.randint(1, 232)
        s0 = host_steal()
        n, out, e, n_out, n_poses = fn(d)
        s1 = host_steal()
        steal = 100.0 * (s1[0] - s0[0]) / max(s1[1] - s0[1], 1)
        mt = re.search(r"^(\d+) scans:.*latency p50 ([\d.]+) ms p99 ([\d.]+) ms \(waiting for odometry: p99 ([\d.]+) "
                       r"ms(?:; CPU time p50 ([\d.]+) ms p99 ([\d.]+) ms)?\)", out)
        if mt is None:
            print(f"{name}: node output not understood: {out!r}")
            return 1
        rows.append((name, n, int(mt.group(1)), n_poses, float(mt.group(2)), float(mt.group(3)), float(mt.group(4)),
                     np.percentile(e[:, 0], 95) * 1000 if len(e) else math.nan,
                     np.degrees(np.percentile(e[:, 1], 95)) if len(e) else math.nan,
                     100.0 * n_out / max(len(e), 1), float(mt.group(5) or math.nan), float(mt.group(6) or math.nan),
                     steal))
        print(f"{name}: {out.strip()}", flush=True)
    print(f"\n{'run':8s} {'sent':>5s} {'answered':>8s} {'poses':>5s} {'p50 ms':>7s} {'p99 ms':>7s} {'wait99':>7s} "
          f"{'pos95 mm':>8s} {'yaw95 deg':>9s} {'out99.9 %':>9s} {'cpu50 ms':>8s} {'cpu99 ms':>8s} {'steal %':>7s}")
    for r in rows:
        print(f"{r[0]:8s} {r[1]:5d} {r[2]:8d} {r[3]:5d} {r[4]:7.2f} {r[5]:7.2f} {r[6]:7.2f} {r[7]:8.2f} {r[8]:9.3f} "
              f"{r[9]:9.2f} {r[10]:8.2f} {r[11]:8.2f} {r[12]:7.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
