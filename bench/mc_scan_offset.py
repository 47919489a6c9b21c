"""Monte-Carlo of ``--scan-stamp auto``: is the learned offset's reported standard error a promise kept?

    python -m bench.mc_scan_offset [--seeds 200-299] [--stamp last|first|both] [--seconds 30] [--csv F]

Each seed simulates the drive of tests/test_scan_stamp.py (robot-at-factory-lite-asym5, simtwo: 360 rays
at 5 Hz, a figure eight at 0.25 m/s with wheel slip k = 2.5e-5 m per wheel, 30 s) and runs
``learn_scan_offset`` (two tracker passes, ``TrackerSettings()``) on its scans stamped at the last ray
(the offset to learn: -(n - 1) dt_ray = -199.4 ms) or at the first (truth 0).

Per run: e = offset - truth, s = the reported std, z = e / s. Reported over the runs: the mean and the
spread (std across runs) of e, its RMSE, the mean s, the spread of z and its RMS, and the fractions with
|z| > 2, > 3, > 3.29 (a Gaussian z: 4.6 %, 0.27 %, 0.1 %), max |z|. ``s_jk`` is the block jackknife's own
std (``TimeOffset.std_jackknife``; the reported std before the small-sample factor) and its z the same
way. Seeds 1-14 and 100-159 were looked at while choosing the estimator; 31-43 are the tests'; 200-299
were held out (run once before the change, once after), 300-499 too (run once after). About 0.4 s a
run."""
from __future__ import annotations

import argparse
import math
from dataclasses import replace

import numpy as np

from beaconloc.model.maps import load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.scan_time import last_ray_offset, learn_scan_offset
from beaconloc.pipeline.tracker import TrackerSettings
from beaconloc.sim.robot import DiffDriveRobot, OdometryErrors
from beaconloc.sim.scenarios import figure_eight, run
from beaconloc.sim.simulator import World

MAP = "robot-at-factory-lite-asym5"


def one(seed: int, stamp: str, seconds: float = 30.0) -> dict:
    """The run of one seed with scans stamped at their ``stamp`` ray: truth, estimate, std(s)."""
    M, L = load_map(MAP), lidar_preset("simtwo")
    sim = run(World.from_map(M), L, DiffDriveRobot(errors=OdometryErrors(k_left=2.5e-5, k_right=2.5e-5)),
              figure_eight(M.field), seconds=seconds, seed=seed)
    od = np.c_[sim.odometry[:, 0], sim.odometry[:, 3:8]]
    late = -last_ray_offset(sim.scans[0]) if stamp == "last" else 0.0
    scans = [replace(s, stamp=s.stamp + late) for s in sim.scans]
    off = learn_scan_offset(scans, od, M, L, TrackerSettings())
    jk = getattr(off, "std_jackknife", None)
    return dict(seed=seed, stamp=stamp, truth=-late, offset=off.offset, std=off.std,
                std_jk=off.std if jk is None else jk, n_pairs=off.n_pairs, reason=off.reason)


def summary(rows: list) -> str:
    """The lines of the report over ``rows`` (runs with a std)."""
    rows = [r for r in rows if r["std"]]
    e = 1e3 * np.array([r["offset"] - r["truth"] for r in rows])
    out = [f"{len(rows)} runs: error mean {e.mean():+.2f} ms, spread {e.std(ddof=1):.2f} ms, "
           f"RMSE {math.sqrt(np.mean(e ** 2)):.2f} ms"]
    for key, name in (("std", "reported std"), ("std_jk", "jackknife std")):
        s = 1e3 * np.array([r[key] for r in rows])
        z = e / s
        a = np.abs(z)
        out.append(f"  {name:13s} mean {s.mean():.2f} ms (rms {math.sqrt(np.mean(s ** 2)):.2f}); z spread "
                   f"{z.std(ddof=1):.2f}, rms {math.sqrt(np.mean(z ** 2)):.2f}; |z| > 2: "
                   f"{100 * np.mean(a > 2):.1f} %, > 3: {100 * np.mean(a > 3):.1f} %, > 3.29: "
                   f"{100 * np.mean(a > 3.29):.1f} %, max {a.max():.2f}")
    return "\n".join(out)


def _seeds(text: str) -> list:
    a, _, b = text.partition("-")
    return list(range(int(a), int(b or a) + 1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="200-299", help="first-last (inclusive)")
    ap.add_argument("--stamp", default="both", choices=("last", "first", "both"))
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--csv", default=None, help="write the per-run rows here")
    ap.add_argument("--quiet", action="store_true", help="no per-run lines")
    a = ap.parse_args(argv)
    stamps = ("last", "first") if a.stamp == "both" else (a.stamp,)
    rows = []
    for stamp in stamps:
        for seed in _seeds(a.seeds):
            r = one(seed, stamp, a.seconds)
            rows.append(r)
            if not a.quiet:
                z = (r["offset"] - r["truth"]) / r["std"] if r["std"] else float("nan")
                print(f"{stamp:5s} seed {seed:4d}: offset {1e3 * r['offset']:8.2f} ms (truth "
                      f"{1e3 * r['truth']:7.2f}), std {1e3 * (r['std'] or 0):.2f} (jackknife "
                      f"{1e3 * (r['std_jk'] or 0):.2f}), z {z:+.2f}, {r['n_pairs']} pairs", flush=True)
    for stamp in stamps:
        print(f"-- stamped at the {stamp} ray:\n" + summary([r for r in rows if r["stamp"] == stamp]))
    if len(stamps) > 1:
        print("-- both:\n" + summary(rows))
    if a.csv:
        import csv
        with open(a.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


if __name__ == "__main__":
    main()
