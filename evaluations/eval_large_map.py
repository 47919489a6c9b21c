"""Global identification in a large hall of reflectors (the AGV case): right, honest, and how fast?

A square hall of side 3 sqrt(N) m with N reflectors (R = 4 cm) at random positions (about one per 9 m^2),
its field the whole square, and a long-range scanner (``--lidar``, default the Hokuyo preset: 1081 rays
of 0.25 deg, 30 m). Robot poses uniform over the hall (at least 0.3 m from every reflector) with
uniform headings; one noisy scan each, no prior. A result is correct / ambiguous / wrong / no_fix as
in ``eval_identification`` (5 cm, 3 deg). Times are wall-clock per ``Localizer.localize`` call (one
core; the Python call included), median, 99th percentile and maximum over the scans; peak RSS is
the process's resident peak so far (ru_maxrss: the halls run in order, so each row includes the ones before).

``--tracking`` adds the tracking case with a prior: an AGV at 1.5 m/s, 20 Hz scans, worn-wheel odometry
(``evaluations.eval_fast_drive``'s hall, tour and EKF tracker) in a hall of 200 reflectors + 60 clutter
cylinders and in one of 20 reflectors + 6 clutter cylinders (the same drive, density and sensor; not the
same scans: the halls differ), ``--seconds`` each; per hall the time per ``Tracker.step`` (median, p99)
and the whole run's total divided by its scans, and the ratio of the two halls' whole-run costs.

    python -m evaluations.eval_large_map [--beacons 20,50,100,200,1000] [--scans 100] [--lidar hokuyo-270] [--seed 0]
    python -m evaluations.eval_large_map --beacons 10000 --scans 20   (about 40 s: the simulator's scans and the engine's pair table)
    python -m evaluations.eval_large_map --beacons "" --tracking [--seconds 20]
"""
from __future__ import annotations

import argparse
import math
import resource
import time
from collections import Counter

import numpy as np

from beaconloc.model.maps import Map, map_from_dict
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.localizer import Localizer
from beaconloc.sim.simulator import World, simulate_scan
from evaluations.eval_identification import classify

RADIUS = 0.04


def hall(n_beacons: int, seed: int) -> Map:
    """N reflectors uniform in a square of side 3 sqrt(N) m (at least 2 R + 5 cm apart)."""
    side = 3.0 * math.sqrt(n_beacons)
    rng = np.random.default_rng(np.random.SeedSequence([seed, n_beacons]))
    xy: list = []
    cells: dict = {}  # 1 m cells -> indices into xy (the spacing test only looks at the 3 x 3 around p)
    while len(xy) < n_beacons:
        p = rng.uniform(0.0, side, 2)
        cx, cy = int(p[0]), int(p[1])
        near = (k for i in (-1, 0, 1) for j in (-1, 0, 1) for k in cells.get((cx + i, cy + j), ()))
        if all(math.hypot(p[0] - xy[k][0], p[1] - xy[k][1]) > 2 * RADIUS + 0.05 for k in near):
            cells.setdefault((cx, cy), []).append(len(xy))
            xy.append(p)
    return map_from_dict({"name": f"hall-{n_beacons}",
                          "beacons": [{"id": i + 1, "x": float(x), "y": float(y), "radius": RADIUS}
                                      for i, (x, y) in enumerate(xy)],
                          "field": [[0, 0], [side, 0], [side, side], [0, side]]})


def run(n_beacons: int, n_scans: int, lidar_name: str, seed: int) -> dict:
    m = hall(n_beacons, seed)
    lid = lidar_preset(lidar_name)
    world, loc = World.from_map(m), Localizer(m, lid)
    rng = np.random.default_rng(np.random.SeedSequence([seed, n_beacons, 1]))
    side = float(m.field.bounds[1])
    counts: Counter = Counter()
    times, n_det = [], []
    while len(times) < n_scans:
        pose = np.array([rng.uniform(0.5, side - 0.5), rng.uniform(0.5, side - 0.5), rng.uniform(-math.pi, math.pi)])
        if np.hypot(*(m.beacon_xy - pose[:2]).T).min() < 0.3:
            continue
        scan = simulate_scan(world, lid, pose, rng=rng)[0]
        t0 = time.perf_counter()
        fix = loc.localize(scan)
        times.append(time.perf_counter() - t0)
        kind = classify(fix, pose)
        counts[kind] += 1
        n_det.append(fix.n_detections)
        if fix.status == "ok":  # correct rows' RMSE; ok rows outside their own 99.9 % ellipse
            e = fix.pose - pose
            e[2] = math.remainder(e[2], 2 * math.pi)
            counts["outside"] += float(e @ np.linalg.solve(fix.cov, e)) > 16.266
            counts["sq_err"] += float(e[0] ** 2 + e[1] ** 2) if kind == "correct" else 0.0
    t = np.asarray(times) * 1e3
    return dict(beacons=n_beacons, side=side, scans=n_scans, detections=float(np.mean(n_det)), counts=counts,
                rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, median_ms=float(np.median(t)), p99_ms=float(np.quantile(t, 0.99)), max_ms=float(t.max()))


def tracking(seconds: float, seed: int) -> int:
    """The tracking case (module docstring): prints one row per hall and the whole-run cost ratio."""
    from evaluations.eval_fast_drive import hall as clutter_hall, run_case, tour
    print(f"{'tracking':>22} {'rows':>5} {'ok':>5} {'wrong':>5} {'med':>7} {'p99':>7} {'whole run':>10}")
    per_scan, wrong = {}, 0
    for nb, nc in ((20, 6), (200, 60)):
        sc = tour(3.0 * math.sqrt(nb), seed, 1.5)
        m, clutter = clutter_hall(nb, nc, seed, sc.path)
        r = run_case(m, clutter, sc, 20.0, seed, seconds)
        t = r["times"]
        per_scan[nb] = float(t.sum()) / len(t)
        wrong += r["wrong"]
        print(f"{nb:>4} refl + {nc:>2} clutter {r['rows']:>5} {r['ok']:>5} {r['wrong']:>5} {np.median(t):>5.2f}ms "
              f"{np.quantile(t, 0.99):>5.1f}ms {per_scan[nb]:>6.2f}ms/scan")
    print(f"whole-run cost 200 / 20 reflectors: {per_scan[200] / per_scan[20]:.2f}x")
    return wrong


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--beacons", default="20,50,100,200,1000", help="comma-separated hall sizes (reflectors)")
    ap.add_argument("--scans", type=int, default=100)
    ap.add_argument("--lidar", default="hokuyo-270")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tracking", action="store_true", help="also the tracking case with a prior (docstring)")
    ap.add_argument("--seconds", type=float, default=20.0, help="--tracking: seconds of drive per hall")
    a = ap.parse_args(argv)
    print(f"{'beacons':>7} {'hall':>8} {'scans':>5} {'det/scan':>8} {'correct':>7} {'ambig':>5} {'wrong':>5} "
          f"{'no_fix':>6} {'RMSE':>8} {'outside':>7} {'median':>8} {'p99':>8} {'max':>8} {'peak RSS':>9}")
    wrong = 0
    for nb in (int(v) for v in a.beacons.split(",") if v.strip()):
        r = run(nb, a.scans, a.lidar, a.seed)
        c = r["counts"]
        wrong += c["wrong"]
        print(f"{nb:>7} {r['side']:>6.1f} m {r['scans']:>5} {r['detections']:>8.1f} {c['correct']:>7} "
              f"{c['ambiguous']:>5} {c['wrong']:>5} {c['no_fix']:>6} "
              f"{1e3 * math.sqrt(c['sq_err'] / max(c['correct'], 1)):>6.2f}mm "
              f"{100 * c['outside'] / max(c['correct'] + c['wrong'], 1):>6.1f}% {r['median_ms']:>6.2f}ms {r['p99_ms']:>6.1f}ms "
              f"{r['max_ms']:>6.1f}ms {r['rss_mb']:>6.0f} MB", flush=True)
    if a.tracking:
        wrong += tracking(a.seconds, a.seed + 1)
    return 1 if wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
