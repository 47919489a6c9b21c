"""Single scans of a moving robot with clutter (``localize --tracker prior`` / ``none``): never a confident
wrong pose, and covariances that hold?

Drives of ``--seconds`` on the five-beacon layout (figure eight at 0.25 m/s, the simtwo LiDAR at 5 Hz,
``--clutter`` random objects in the field), one per seed, in two modes (``Localizer.localize_sequence``):
  prior   each scan with the previous ``ok`` fix as its prior, deskewed by the velocity of the previous
          fixes, its uncertainty in the covariance (``VelocityEstimate``);
  none    every scan on its own: not deskewed (a single scan has no velocity), the skew of a speed up to
          the settings' max_speed / max_omega (0.5 m/s, 1 rad/s) in the covariance.
A row is
  correct    status ok and within 10 cm of the truth,
  wrong      status ok and farther (a confident wrong pose, typically the rectangle's half-turned twin),
  ambiguous, no_fix.
The static-scan evaluation (``eval_identification``) cannot see skew; this one can. Beside them, over
the correct rows: the position RMSE (mm), and the share of the ok rows whose truth lies outside their
own 99.9 % pose ellipse (e^T P^-1 e > 16.27; a consistent covariance: 0.1 %).

    python -m evaluations.eval_moving_drives [--seeds 1-8] [--clutter 3,6] [--seconds 10] [--map NAME]
"""
from __future__ import annotations

import argparse
import math
from collections import Counter

import numpy as np

from beaconloc.jobs.evaluate import CHI2_3DOF_999
from beaconloc.model.maps import load_map
from beaconloc.pipeline.localizer import Localizer, LocalizerSettings
from beaconloc.sim.simulate import SimulationSpec, make_lidar, run_spec


MODES = ("prior", "none")


def run(map_name: str, seed: int, n_clutter: int, seconds: float, mode: str = "prior",
        settings: LocalizerSettings | None = None) -> Counter:
    m = load_map(map_name)
    sim = run_spec(SimulationSpec(map=m, lidar=make_lidar("simtwo"), seconds=seconds, seed=seed, clutter=n_clutter))
    loc = Localizer(m, sim.lidar, settings)
    truth = {round(float(t[0]), 6): t for t in sim.truth}
    counts: Counter = Counter()
    for fix in loc.localize_sequence(sim.scans, carry_prior=mode == "prior"):
        if fix.status != "ok":
            counts[fix.status] += 1
            continue
        t = truth[round(float(fix.stamp), 6)]
        e = np.array([t[1] - fix.pose[0], t[2] - fix.pose[1], math.remainder(t[3] - fix.pose[2], 2 * math.pi)])
        d = math.hypot(e[0], e[1])
        counts["correct" if d <= 0.10 else "wrong"] += 1
        counts["outside"] += float(e @ np.linalg.solve(fix.cov, e)) > CHI2_3DOF_999
        if d <= 0.10:
            counts["sq_err"] += d * d
    return counts


def _rmse_mm(k: Counter) -> float:
    return 1e3 * math.sqrt(k["sq_err"] / k["correct"]) if k["correct"] else math.nan


def _outside(k: Counter) -> float:
    n_ok = k["correct"] + k["wrong"]
    return 100.0 * k["outside"] / n_ok if n_ok else math.nan


def _seeds(text: str) -> list:
    if "-" in text:
        a, b = (int(v) for v in text.split("-"))
        return list(range(a, b + 1))
    return [int(v) for v in text.split(",")]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="1-8")
    ap.add_argument("--clutter", default="3,6")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--map", default="robot-at-factory-lite-asym5")
    ap.add_argument("--modes", default=",".join(MODES), help="prior, none or both (comma-separated)")
    ap.add_argument("--max-speed", type=float, default=None, help="LocalizerSettings.max_speed (m/s)")
    ap.add_argument("--max-omega", type=float, default=None, help="LocalizerSettings.max_omega (rad/s)")
    a = ap.parse_args(argv)
    kw = {k: v for k, v in (("max_speed", a.max_speed), ("max_omega", a.max_omega)) if v is not None}
    settings = LocalizerSettings(**kw)
    modes = [v for v in a.modes.split(",") if v]
    totals = {mode: Counter() for mode in modes}
    print(f"{'mode':>5} {'seed':>4} {'clutter':>7} {'correct':>7} {'wrong':>5} {'ambiguous':>9} {'no_fix':>6} "
          f"{'RMSE mm':>8} {'outside 99.9 %':>14}")
    for mode in modes:
        for c in (int(v) for v in a.clutter.split(",")):
            for s in _seeds(a.seeds):
                k = run(a.map, s, c, a.seconds, mode, settings)
                totals[mode].update(k)
                print(f"{mode:>5} {s:>4} {c:>7} {k['correct']:>7} {k['wrong']:>5} {k['ambiguous']:>9} {k['no_fix']:>6} "
                      f"{_rmse_mm(k):8.2f} {_outside(k):13.1f}%")
    for mode, total in totals.items():
        n_ok = total["correct"] + total["wrong"]
        n = sum(total[k] for k in ("correct", "wrong", "ambiguous", "no_fix"))
        print(f"{mode}: {n} scans, ok {n_ok} (wrong {total['wrong']}), ambiguous {total['ambiguous']}, "
              f"no_fix {total['no_fix']}; correct rows' position RMSE {_rmse_mm(total):.2f} mm, ok rows outside "
              f"their 99.9 % ellipse {_outside(total):.1f} % (consistent: 0.1 %)")
    return 1 if any(t["wrong"] for t in totals.values()) else 0


if __name__ == "__main__":
    raise SystemExit(main())
