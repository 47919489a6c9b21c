"""The seed thesis's localization method, reimplemented as a baseline (reference/thesis.md).

It is kept to reproduce the thesis's numbers on our simulator and to show what beaconloc fixes;
never use it for real work. Per sweep of the 360-ray SimTwo ranger (ray 0 along the robot's +x,
readings <= 0 = none):
  1. runs of consecutive returns are beacons; a run wrapping from the last ray to the first is
     merged into the first ("fifth beacon");
  2. per run: range = mean reading + rb (rb = beacon radius), bearing = mean ray index taken as
     degrees (the true spacing is 360/359 deg);
  3. heading = the simulator's ground truth (the thesis's theta update starts from it and never moves
     for a static robot);
  4. identification: the first run's world position from the previous pose picks one of four fixed
     orders by quadrant;
  5. position: x from the bilaterations B1-B2 and B3-B4 and the diagonal solution, y from B2-B3,
     B4-B1 and the diagonal solution, each averaged (eqs. 3.22-3.46).
"""
from __future__ import annotations

import math

import numpy as np

#: The thesis's beacons B1..B4.
SEED_BEACONS = np.array([[0.90, 0.65], [-0.90, 0.65], [-0.90, -0.65], [0.90, -0.65]])


def seed_runs(ranges) -> list[tuple[float, float]]:
    """(mean range, mean index in degrees) per run of positive readings, wrap-around merged."""
    r = np.asarray(ranges, float)
    n = r.size
    valid = np.isfinite(r) & (r > 0)
    runs: list[list[int]] = []
    for k in range(1, n):  # the seed's loop never looks at ray 0
        if valid[k] and (k == 1 or not valid[k - 1] or not runs):
            runs.append([k])
        elif valid[k]:
            runs[-1].append(k)
    if len(runs) >= 2 and runs[0][0] == 1 and runs[-1][-1] == n - 1:
        last = runs.pop()
        runs[0] = [k - 360 for k in last] + runs[0]  # angle - 360 for the wrapped part
    out = []
    for run in runs:
        idx = np.array(run)
        out.append((float(np.mean(r[idx % n])), float(np.mean(idx))))
    return out


def seed_localize(ranges, theta_true: float, prev_xy=(0.0, 0.0), rb: float = 0.05):
    """The seed's pose (x, y, theta) from one sweep, or None when it does not see four beacons.
    Returns (pose, beacons_world (4, 2) in found order)."""
    runs = seed_runs(ranges)
    if len(runs) != 4:
        return None
    th = theta_true
    d = np.array([m + rb for m, _ in runs])
    phi = np.radians([a for _, a in runs])
    bw = np.column_stack([prev_xy[0] + d * np.cos(th + phi), prev_xy[1] + d * np.sin(th + phi)])
    x0, y0 = bw[0]
    start = {(True, True): 0, (False, True): 1, (False, False): 2, (True, False): 3}[(x0 > 0, y0 > 0)]
    order = [(start + k) % 4 for k in range(4)]  # beacon index of found run k
    dist = np.empty(4)
    for k, j in enumerate(order):
        dist[j] = d[k]
    a = 2 * SEED_BEACONS[:, 0]
    b = 2 * SEED_BEACONS[:, 1]
    c = dist ** 2 - SEED_BEACONS[:, 0] ** 2 - SEED_BEACONS[:, 1] ** 2
    a1, a2, a3, a4 = a
    b1, b2, b3, b4 = b
    c1, c2, c3, c4 = c
    x12 = (c2 - c1) / (a1 - a2)
    x34 = (c4 - c3) / (a3 - a4)
    y23 = (c3 - c2) / (b2 - b3)
    y41 = (c1 - c4) / (b4 - b1)
    xd = ((c4 - c2) * (b1 - b3) - (c3 - c1) * (b2 - b4)) / ((a3 - a1) * (b2 - b4) - (a4 - a2) * (b1 - b3))
    yd = ((c4 - c2) * (a1 - a3) - (c3 - c1) * (a2 - a4)) / ((b3 - b1) * (a2 - a4) - (b4 - b2) * (a1 - a3))
    pose = np.array([(x12 + x34 + xd) / 3, (y23 + y41 + yd) / 3, math.remainder(th, 2 * math.pi)])
    return pose, bw
