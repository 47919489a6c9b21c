"""A robot teleported between scans: independent scans at random poses (``localize --tracker none``).

Each session is a scene of the five-beacon layout (``robot-at-factory-lite-asym5``, no symmetry) with
``--clutter`` random objects (cylinders of other radii, boxes) and ``--poses`` robot poses drawn
uniformly over the field (clear of the objects by 15 cm) with uniform headings, one noisy scan each
(the ``simtwo`` LiDAR). The scans are written as a ROS 2 recording and read back as a user's would
(``beaconloc.read_recording``), then localized with ``--tracker none`` (every scan on its own) and, for
comparison, ``--tracker prior`` (the previous fix as the next prior: the wrong model for a teleported
robot). A row is
  correct    ok and within 5 cm / 3 deg of the truth,   wrong  ok and farther,   ambiguous, no_fix;
  seen       the scans counted: all, or those in which at least 3 beacons are hit by 2+ rays each;
  outside    a correct row whose truth lies outside its own 99.9 % covariance ellipsoid (3-DoF NEES
             above the chi-square 99.9 % quantile, 16.27).
Seeds 1-10 are the default; the README's table was made with them, no setting was tuned on them.

    python -m evaluations.eval_teleport [--sessions 10] [--poses 30] [--clutter 3-6] [--seed0 1]
"""
from __future__ import annotations

import argparse
import math
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

import beaconloc as bl
from beaconloc.sim.robot import DiffDriveRobot
from beaconloc.sim.scenarios import run, static_poses
from beaconloc.sim.simulate import make_lidar, random_clutter, write_recording
from beaconloc.sim.simulator import World

MAP = "robot-at-factory-lite-asym5"
CHI2_3_999 = 16.266


def _clear(x, y, clutter, margin=0.15) -> bool:
    for c in clutter:
        half = c.radius if hasattr(c, "radius") else math.hypot(c.width, c.height) / 2
        if math.hypot(x - c.x, y - c.y) < half + margin:
            return False
    return True


def session(seed: int, n_poses: int, n_clutter: int, folder: Path):
    """Write one session's recording; returns (path, truth (n, 4), beacons seen per scan (n,): those hit
    by at least two rays, the fewest the detector can fit)."""
    m = bl.load_map(MAP)
    lidar = make_lidar("simtwo")
    clutter = random_clutter(m, n_clutter, seed, field=m.field)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 11]))
    x0, x1, y0, y1 = m.field.bounds
    poses = []
    while len(poses) < n_poses:
        x, y = rng.uniform(x0, x1), rng.uniform(y0, y1)
        if m.field.contains(x, y) and _clear(x, y, clutter):
            poses.append((x, y, rng.uniform(-math.pi, math.pi)))
    sim = run(World.from_map(m, clutter=clutter), lidar, DiffDriveRobot(), static_poses(np.array(poses)),
              seed=seed)
    path = folder / f"teleport_{seed}.mcap"
    write_recording(sim, path)
    seen = np.array([len({int(v) for v in np.unique(row) if v >= 0 and np.sum(row == v) >= 2})
                     for row in np.asarray(sim.tags).reshape(len(sim.scans), -1)])
    return path, sim.truth, seen


def classify(fix, truth_row) -> tuple:
    if fix.status != "ok":
        return fix.status, None
    d = fix.pose - truth_row[1:4]
    d[2] = math.remainder(d[2], 2 * math.pi)
    if math.hypot(d[0], d[1]) > 0.05 or abs(d[2]) > math.radians(3):
        return "wrong", None
    return "correct", (d, float(d @ np.linalg.solve(fix.cov, d)))


def evaluate_session(path: Path, truth, seen, carry_prior: bool, min_seen: int) -> tuple:
    src = bl.read_recording(path)
    loc = bl.Localizer(bl.load_map(MAP), bl.lidar_for(src.first, preset="simtwo"))
    counts: Counter = Counter()
    errors, nees = [], []
    for k, fix in enumerate(loc.localize_sequence(src.scans(), carry_prior=carry_prior)):
        if seen[k] < min_seen:
            continue
        c, e = classify(fix, truth[k])
        counts[c] += 1
        if e is not None:
            errors.append(e[0])
            nees.append(e[1])
    return counts, errors, nees


def _range(text: str) -> list:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sessions", type=int, default=10)
    ap.add_argument("--poses", type=int, default=30)
    ap.add_argument("--clutter", default="3-6", help="objects per session: cycled through this range")
    ap.add_argument("--seed0", type=int, default=1)
    a = ap.parse_args(argv)
    clutters = _range(a.clutter)
    keys = [(mode, s) for s in (0, 3) for mode in ("none", "prior")]
    results = {k: [Counter(), [], []] for k in keys}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(a.sessions):
            seed = a.seed0 + i
            path, truth, seen = session(seed, a.poses, clutters[i % len(clutters)], Path(tmp))
            for mode, min_seen in keys:
                c, e, n = evaluate_session(path, truth, seen, mode == "prior", min_seen)
                results[mode, min_seen][0].update(c)
                results[mode, min_seen][1] += e
                results[mode, min_seen][2] += n
    print(f"{'tracker':8s} {'seen':>4s} {'scans':>5s} {'correct':>7s} {'wrong':>5s} {'ambiguous':>9s} {'no_fix':>6s} "
          f"{'ok %':>6s} {'pos RMSE':>9s} {'head RMSE':>9s} {'outside 99.9%':>13s}")
    bad = False
    for (mode, min_seen), (c, e, n) in results.items():
        total = sum(c.values())
        e = np.array(e).reshape(-1, 3)
        pos = math.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2)) * 1e3 if len(e) else math.nan
        head = math.degrees(math.sqrt(np.mean(e[:, 2] ** 2))) if len(e) else math.nan
        out = 100.0 * np.mean(np.array(n) > CHI2_3_999) if n else math.nan
        ok = 100.0 * (c["correct"] + c["wrong"]) / total
        print(f"{mode:8s} {'>=' + str(min_seen) if min_seen else 'all':>4s} {total:5d} {c['correct']:7d} {c['wrong']:5d} {c['ambiguous']:9d} {c['no_fix']:6d} "
              f"{ok:6.1f} {pos:7.2f}mm {head:7.3f}deg {out:12.1f}%")
        if mode == "none":  # the target: never wrong; >= 97 % ok where the scan sees >= 3 beacons
            bad |= c["wrong"] > 0 or (min_seen >= 3 and ok < 97.0)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
