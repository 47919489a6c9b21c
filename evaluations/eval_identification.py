"""Global identification over the whole field: is the single-scan answer right, honest, or wrong?

For each layout, robot poses on a grid over the field (``--step``) at ``--headings`` headings, one
noisy scan each (the LiDAR preset's noise), no prior. A result is
  correct    status ok and the pose within 5 cm / 3 deg of the truth,
  ambiguous  status ambiguous (several poses fit equally: honest for a symmetric layout),
  wrong      status ok but the pose is elsewhere (a confident wrong answer: must never happen),
  no_fix     no pose.
With ``--clutter N`` the same is repeated with N random clutter objects (cylinders of other radii,
boxes) in the field; poses inside or within 15 cm of an object are skipped. Beside the counts: the
correct rows' position RMSE (mm) and the share of ok rows whose truth lies outside their own 99.9 %
pose ellipse (e^T P^-1 e > 16.27; a consistent covariance: 0.1 %).

    python -m evaluations.eval_identification [--step 0.1] [--headings 12] [--clutter 10] [--seed 0]
"""
from __future__ import annotations

import argparse
import math
from collections import Counter

import numpy as np

from beaconloc.jobs.evaluate import CHI2_3DOF_999
from beaconloc.model.maps import Box, Cylinder, load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.localizer import Localizer
from beaconloc.sim.simulate import random_clutter
from beaconloc.sim.simulator import World, simulate_scan


def classify(fix, pose) -> str:
    if fix.status == "no_fix":
        return "no_fix"
    if fix.status == "ambiguous":
        return "ambiguous"
    dp = math.hypot(fix.pose[0] - pose[0], fix.pose[1] - pose[1])
    dt = abs(math.remainder(fix.pose[2] - pose[2], 2 * math.pi))
    return "correct" if dp < 0.05 and dt < math.radians(3) else "wrong"


def _clear(pose, clutter, margin=0.15) -> bool:
    for c in clutter:
        if isinstance(c, Cylinder) and math.hypot(pose[0] - c.x, pose[1] - c.y) < c.radius + margin:
            return False
        if isinstance(c, Box) and math.hypot(pose[0] - c.x, pose[1] - c.y) < math.hypot(c.width, c.height) / 2 + margin:
            return False
    return True


def run(map_name: str, lidar_name: str, step: float, headings: int, n_clutter: int, seed: int,
        stats: Counter | None = None):
    """(counts of correct / ambiguous / wrong / no_fix, the wrong (truth, estimate) pairs); ``stats``
    (optional) receives ``outside`` (ok rows outside their 99.9 % ellipse) and ``sq_err`` (the correct
    rows' summed squared position error, m^2)."""
    stats = Counter() if stats is None else stats
    m = load_map(map_name)
    lid = lidar_preset(lidar_name)
    clutter = random_clutter(m, n_clutter, seed) if n_clutter else []
    world, loc = World.from_map(m, clutter=clutter), Localizer(m, lid)
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = m.field.bounds
    counts: Counter = Counter()
    wrong = []
    for x in np.arange(x0 + step / 2, x1, step):
        for y in np.arange(y0 + step / 2, y1, step):
            for h in np.arange(headings) * 2 * math.pi / headings:
                pose = np.array([x, y, h])
                if not _clear(pose, clutter):
                    continue
                fix = loc.localize(simulate_scan(world, lid, pose, rng=rng)[0])
                c = classify(fix, pose)
                counts[c] += 1
                if c in ("correct", "wrong"):
                    e = pose - fix.pose
                    e[2] = math.remainder(e[2], 2 * math.pi)
                    stats["outside"] += float(e @ np.linalg.solve(fix.cov, e)) > CHI2_3DOF_999
                    if c == "correct":
                        stats["sq_err"] += e[0] ** 2 + e[1] ** 2
                if c == "wrong":
                    wrong.append((pose, fix.pose))
    return counts, wrong


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--step", type=float, default=0.1)
    ap.add_argument("--headings", type=int, default=12)
    ap.add_argument("--clutter", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lidar", default="simtwo")
    args = ap.parse_args(argv)
    print(f"{'layout':32s} {'clutter':>7s} {'scans':>6s} {'correct':>8s} {'ambiguous':>9s} {'wrong':>6s} {'no_fix':>6s} "
          f"{'RMSE mm':>8s} {'outside 99.9 %':>14s}")
    any_wrong = False
    for name in ("robot-at-factory-lite-asym5", "robot-at-factory-lite"):
        for n_clutter in (0, args.clutter):
            stats: Counter = Counter()
            counts, wrong = run(name, args.lidar, args.step, args.headings, n_clutter, args.seed, stats)
            n = sum(counts.values())
            n_ok = counts["correct"] + counts["wrong"]
            rmse = 1e3 * math.sqrt(stats["sq_err"] / counts["correct"]) if counts["correct"] else math.nan
            out = 100.0 * stats["outside"] / n_ok if n_ok else math.nan
            print(f"{name:32s} {n_clutter:7d} {n:6d} {counts['correct']:8d} {counts['ambiguous']:9d} "
                  f"{counts['wrong']:6d} {counts['no_fix']:6d} {rmse:8.2f} {out:13.1f}%")
            for pose, est in wrong[:5]:
                print(f"   wrong: truth {np.round(pose, 3)} estimate {np.round(est, 3)}")
            any_wrong |= bool(wrong)
    return 1 if any_wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
