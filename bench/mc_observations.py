"""Monte-Carlo accuracy of range-only / bearing-only / range+bearing localization from observations
(``beaconloc.pipeline.observations``) against the bound, and range-only tracking with the EKF.

    python -m bench.mc_observations [--trials 1000] [--seed 0]

Single epoch, robot-at-factory-lite-asym5 (5 beacons), pose (0.25, -0.15, 0.7), known ids: position
RMSE over ``trials`` noisy epochs against sigma_r * GDOP (range-only) or the Cramer-Rao bound
(``solvers.crlb``). Then a 12 s figure-eight drive (``scenarios.run``) with range-only observations
at 10 Hz (sigma 3 cm) and its velocity odometry: tracker none vs ekf (causal, --no-smooth, and smoothed),
after 6 s.
"""
from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np

from beaconloc.io.formats import (
    Epoch,
    read_poses,
    write_observations,
    write_odometry_csv,
)
from beaconloc.jobs.localize import LocalizeJob, run_localize
from beaconloc.model.maps import load_map
from beaconloc.pipeline import solvers
from beaconloc.pipeline.observations import ObservationLocalizer, ObservationSettings


def measure(pose, xy, rng, sr, sb):
    d = xy - pose[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    b = np.arctan2(d[:, 1], d[:, 0]) - pose[2]
    r = r + sr * rng.standard_normal(r.shape) if sr else np.full_like(r, np.nan)
    b = b + sb * rng.standard_normal(b.shape) if sb else np.full_like(b, np.nan)
    return r, np.arctan2(np.sin(b), np.cos(b))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    m = load_map("robot-at-factory-lite-asym5")
    pose = np.array([0.25, -0.15, 0.7])
    rng = np.random.default_rng(args.seed)
    for label, sr, sb in (("range-only", 0.03, None), ("bearing-only", None, 0.01), ("range+bearing", 0.02, 0.02)):
        loc = ObservationLocalizer(m, ObservationSettings(range_sigma=sr or 0.05, bearing_sigma=sb or 0.02))
        est = []
        for k in range(args.trials):
            r, b = measure(pose, m.beacon_xy, rng, sr, sb)
            est.append(loc.localize(Epoch(float(k), m.beacon_ids, r, b)).pose)
        est = np.array(est)
        rmse = math.sqrt(np.nanmean(np.sum((est[:, :2] - pose[:2]) ** 2, axis=1)))
        if sb is None:
            bound, name = sr * solvers.gdop(pose[:2], m.beacon_xy), "sigma*GDOP"
        else:
            bound, name = solvers.crlb(pose, m.beacon_xy, sigma_range=sr, sigma_bearing=sb).position_rmse, "CRLB"
        print(f"{label:14s} position RMSE {1e3 * rmse:6.2f} mm, {name} {1e3 * bound:6.2f} mm, ratio {rmse / bound:.3f}")

    from beaconloc.model.sensors import lidar_preset
    from beaconloc.sim.scenarios import run
    from beaconloc.sim.simulator import World

    sim = run(World.from_map(m), lidar_preset("simtwo").with_(scan_period=0.1), seconds=12.0, seed=args.seed)
    tmp = Path(tempfile.mkdtemp(prefix="mc_obs_"))
    epochs = []
    for t, x, y, th in sim.truth:
        r, b = measure(np.array([x, y, th]), m.beacon_xy, rng, 0.03, None)
        epochs.append(Epoch(t, m.beacon_ids, r, b))
    write_observations(tmp / "obs.csv", epochs)
    write_odometry_csv(tmp / "odom.csv", sim.odometry[:, [0, 6, 7]])
    for tracker, smooth, label in (("none", False, "none"), ("ekf", False, "ekf --no-smooth"), ("ekf", True, "ekf")):
        out = tmp / f"{tracker}{int(smooth)}.csv"
        job = LocalizeJob(source=tmp / "obs.csv", map_name=m.name, out=out, tracker=tracker,
                          odom_csv=tmp / "odom.csv", range_sigma=0.03, progress=False, smooth=smooth)
        run_localize(job)
        p = read_poses(out)
        late = p["stamp"] > 6.0
        tr = sim.truth[late]
        ex, ey = p["x"][late] - tr[:, 1], p["y"][late] - tr[:, 2]
        epos = np.hypot(ex, ey)
        eth = np.abs(np.arctan2(np.sin(p["theta"][late] - tr[:, 3]), np.cos(p["theta"][late] - tr[:, 3])))
        ok = p["status"][late] == "ok"
        vx, vy, cxy = p["var_x"][late], p["var_y"][late], np.nan_to_num(p["cov_xy"][late].astype(float))
        d2 = ((vy * ex ** 2 - 2 * cxy * ex * ey + vx * ey ** 2) / (vx * vy - cxy ** 2))[ok]  # the 2x2 ellipse
        print(f"range-only drive, tracker {label:15s}: position RMSE {1e3 * math.sqrt(np.mean(epos ** 2)):.1f} mm, "
              f"median heading error {math.degrees(np.median(eth)):.2f} deg, ok rows outside their 99.9 % "
              f"ellipse {100 * np.mean(d2 > 13.82):.1f} %"
              + (" (heading not observable: written as 0)" if tracker == "none" else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
