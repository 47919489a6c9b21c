"""``Tracker.step`` measured inside the ROS 2 node: bench_ros2's drive with the node's steps timed in its process.

``python -m bench.bench_ros2_step [--seconds S] [--pause P]``. The node (``beaconloc ros2`` in a subprocess,
as bench_ros2 runs it) has ``Tracker.step`` wrapped (:data:`_WRAP`): per step the thread's CPU time,
``getrusage(RUSAGE_THREAD)`` minor page faults and involuntary context switches, and the garbage
collections that ran (``gc.callbacks``); the node also keeps the step's inputs (the Scan, and the length of
the append-only odometry track at that step: the track itself is saved once, at the end). This process then replays those inputs in a fresh tracker, in process, twice: back to
back, and with a ``P`` s pause before each step (default 0.05 s, the node's scan period). Prints the
node's summary line, the in-node figures and the two replays (first 5 steps left out).
"""
from __future__ import annotations

import argparse
import math
import os
import pickle
import random
import tempfile
import time

import numpy as np

import bench.bench_ros2 as B

#: Run in the node's process before the CLI: wraps Tracker.step and dumps the records to $BENCH_STEP_OUT.
_WRAP = r'''
import gc, os, pickle, resource, sys, time
from beaconloc.pipeline import tracker as T
rec, n_gc, step0, last = [], [0], T.Tracker.step, [None]
gc.callbacks.append(lambda phase, info: n_gc.__setitem__(0, n_gc[0] + (phase == "start")))
def step(self, scan):
    r0, g0 = resource.getrusage(resource.RUSAGE_THREAD), n_gc[0]
    t = time.thread_time()
    row = step0(self, scan)
    dt = time.thread_time() - t
    r1, od = resource.getrusage(resource.RUSAGE_THREAD), self.odometry
    rec.append((dt, r1.ru_minflt - r0.ru_minflt, r1.ru_nivcsw - r0.ru_nivcsw, n_gc[0] - g0, scan,
                len(od), float(od.t[0])))
    last[0] = od
    return row
T.Tracker.step = step
sys.argv = ["beaconloc"] + sys.argv[1:]
from beaconloc.jobs.cli import app
try:
    app()
except SystemExit:
    pass
with open(os.environ["BENCH_STEP_OUT"], "wb") as f:
    od = last[0]
    pickle.dump((rec, (od.t.copy(), [c.copy() for c in od.columns()])), f)
'''


def replay(rec, final, pause: float) -> np.ndarray:
    """The node's step inputs replayed in a fresh tracker -> CPU time per step (ms). ``final``: the node's
    odometry track at the end (stamps, [x, y, theta]), of which each step saw the first ``n`` samples."""
    from beaconloc.io.sources import lidar_for
    from beaconloc.model.maps import load_map
    from beaconloc.pipeline.localizer import LocalizerSettings
    from beaconloc.pipeline.tracker import OdometryTrack, Tracker, TrackerSettings

    lidar = lidar_for(rec[0][4], (0.0, 0.0, math.pi))
    track = OdometryTrack(np.zeros((0, 6)))
    tr = Tracker(load_map(B.ASYM5), lidar, TrackerSettings(localizer=LocalizerSettings(), systematic=0.01),
                 odometry=track)
    (t, cols), i, out = final, 0, []
    for *_, scan, n, t0 in rec:
        if t0 != t[0]:
            raise SystemExit("the node rebuilt its odometry track during the run: not replayable (shorter --seconds)")
        while i < n:
            track.append(t[i], cols[0][i], cols[1][i], cols[2][i])
            i += 1
        if pause:
            time.sleep(pause)
        t0 = time.thread_time()
        tr.step(scan)
        out.append(time.thread_time() - t0)
    return np.array(out[5:]) * 1e3


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the drive (s)")
    ap.add_argument("--pause", type=float, default=0.05, help="pause before each paced replay step (s)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out_path = os.path.join(tmp, "steps.pkl")

        B.NODE_LAUNCH[:] = ["-c", _WRAP]
        B.NODE_ENV["BENCH_STEP_OUT"] = out_path
        _, out, *_ = B.bench_drive(random.randint(1, 232), a.seconds)
        print(f"node: {out.strip()}")
        with open(out_path, "rb") as f:
            rec, final = pickle.load(f)
    dt = np.array([r[0] for r in rec[5:]]) * 1e3
    flt, ivc, ngc = (np.array([r[k] for r in rec[5:]]) for k in (1, 2, 3))
    pre = ivc > 0

    def pct(d):
        return f"p50 {np.percentile(d, 50):.3f} p99 {np.percentile(d, 99):.3f} ms" if d.size else "-"

    print(f"in the node: Tracker.step {pct(dt)} over {dt.size} steps; minor page faults {flt.mean():.2f} per step, "
          f"garbage collections during steps {int(ngc.sum())}; preempted steps (involuntary switch) {int(pre.sum())}: "
          f"{pct(dt[pre])}, the others {pct(dt[~pre])}")
    print(f"replayed in process, back to back: {pct(replay(rec, final, 0.0))}")
    print(f"replayed in process, {a.pause * 1e3:g} ms pause before each step: {pct(replay(rec, final, a.pause))}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
