"""Where the ROS 2 node's slow scans lose their time: bench_ros2's drive with each scan's window taken apart.

``python -m bench.bench_ros2_tail [--runs R] [--seconds S] [--realtime-priority N] [--cpu-affinity CPUS]``. The node
(``beaconloc ros2`` in a subprocess, as ``bench_ros2`` runs it) has its scan handler wrapped
(:data:`_WRAP`); over each scan's latency window (from the wake-up that found the scan to the pose and
``map -> odom`` written, the node's own figure) it records:

- ``cpu``: the thread's CPU time (``/proc/thread-self/schedstat``, field 1);
- ``queued``: the time the thread was runnable but waited for a core behind other threads of this machine
  (schedstat field 2, the run-queue delay): what ``--realtime-priority`` removes;
- ``steal``: the host's steal ticks on the vCPU(s) the thread ran on (``/proc/stat``'s per-CPU lines,
  column 8, and ``/proc/thread-self/stat`` field 39 at both ends of the window; 10 ms ticks: time
  the hypervisor ran something else on the core this machine thought it had). A guest counts stolen time
  as the running thread's CPU time, so a window hit by the host shows a large ``cpu`` with no switch.

Prints per run the node's summary, then the scans slower than 10 ms with the share of each cause, the p99
over the scans the host left alone (no steal tick during their window; a tick is 10 ms, so shorter steals
still hide among them), and the machine's steal share over the run.
"""
from __future__ import annotations

import argparse
import os
import pickle
import random
import tempfile

import numpy as np

import bench.bench_ros2 as B

#: Run in the node's process before the CLI: wraps the wait set and the scan handler, dumps the records.
_WRAP = r'''
import os, pickle, sys, time
from beaconloc.live import ros2 as R
rec, cur = [], {}
def snap():
    with open("/proc/thread-self/schedstat") as f:
        a = f.read().split()
    with open("/proc/thread-self/stat") as f:
        cpu = int(f.read().rsplit(")", 1)[1].split()[36])     # field 39: the CPU it last ran on
    with open("/proc/stat") as f:
        steal = [int(l.split()[8]) for l in f if l.startswith("cpu") and l[3].isdigit()]
    return (int(a[0]) * 1e-9, int(a[1]) * 1e-9, steal, cpu)
open0 = R.Ros2Node.open
def open_(self):
    out = open0(self)
    ws = self._ws
    class W:
        def wait(s, d):
            r = ws.wait(d)
            cur["start"] = snap()
            return r
        def __getattr__(s, k):
            return getattr(ws, k)
    self._ws = W()
    return out
R.Ros2Node.open = open_
det0 = R.Ros2Node._publish_detections
def publish_detections(self, msg, fix):    # called right after the latency is taken
    cur["end"] = snap()
    det0(self, msg, fix)
R.Ros2Node._publish_detections = publish_detections
on0 = R.Ros2Node._on_scan
def on_scan(self, msg, woke, first):
    n = len(self.latencies)
    on0(self, msg, woke, first)
    if len(self.latencies) > n:
        a, b = cur["start"], cur["end"]
        cpus = {a[3], b[3]}     # the vCPUs the thread ran on at the start and the end of the window
        rec.append((self.latencies[-1], b[0] - a[0], b[1] - a[1], sum(b[2][c] - a[2][c] for c in cpus)))
R.Ros2Node._on_scan = on_scan
sys.argv = ["beaconloc"] + sys.argv[1:]
from beaconloc.jobs.cli import app
try:
    app()
except SystemExit:
    pass
with open(os.environ["BENCH_TAIL_OUT"], "wb") as f:
    pickle.dump(rec, f)
'''


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each drive (s)")
    ap.add_argument("--realtime-priority", type=int, default=None, help="the node's --realtime-priority")
    ap.add_argument("--cpu-affinity", default=None, help="the node's --cpu-affinity")
    a = ap.parse_args()
    extra = ([] if a.realtime_priority is None else ["--realtime-priority", str(a.realtime_priority)]) + \
        ([] if a.cpu_affinity is None else ["--cpu-affinity", a.cpu_affinity])
    with tempfile.TemporaryDirectory() as tmp:
        out_path = os.path.join(tmp, "tail.pkl")

        B.NODE_LAUNCH[:] = ["-c", _WRAP]
        B.NODE_ENV["BENCH_TAIL_OUT"] = out_path
        B.NODE_ARGS[:] = extra
        for run in range(a.runs):
            s0 = B.host_steal()
            _, out, *_ = B.bench_drive(random.randint(1, 232), a.seconds)
            s1 = B.host_steal()
            with open(out_path, "rb") as f:
                rec = np.array(pickle.load(f)).reshape(-1, 4)
            lat, cpu, queued, steal = rec[:, 0] * 1e3, rec[:, 1] * 1e3, rec[:, 2] * 1e3, rec[:, 3]
            slow = lat > 10.0
            hit = steal > 0
            print(f"run {run + 1}{' (' + ' '.join(extra) + ')' if extra else ''}: {out.strip()}")
            print(f"  window p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms over {lat.size} "
                  f"scans; CPU p50 {np.percentile(cpu, 50):.2f} ms; queued behind other threads p50 "
                  f"{np.percentile(queued, 50):.2f} p99 {np.percentile(queued, 99):.2f} ms; machine steal "
                  f"{100.0 * (s1[0] - s0[0]) / max(s1[1] - s0[1], 1):.1f} % of the run")
            print(f"  slower than 10 ms: {int(slow.sum())} scans; of these {int((slow & hit).sum())} with a host "
                  f"steal tick in their window, {int((slow & ~hit & (queued > 5.0)).sum())} queued > 5 ms behind "
                  f"this machine's threads (no steal tick), {int((slow & ~hit & (queued <= 5.0)).sum())} neither")
            lo = lat[~hit]
            print(f"  the {lo.size} scans with no steal tick: p50 {np.percentile(lo, 50):.2f} ms, p99 "
                  f"{np.percentile(lo, 99):.2f} ms; the {int(hit.sum())} with one: p50 "
                  f"{np.percentile(lat[hit], 50) if hit.any() else float('nan'):.2f} ms", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
