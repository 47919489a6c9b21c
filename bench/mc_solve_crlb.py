"""Monte-Carlo: Gauss-Newton pose error against the Cramer-Rao bound (algorithms.md section 3).

    python -m bench.mc_solve_crlb [--trials 5000]

For each case (layout, true pose, laser mounting, noise) it solves ``trials`` noisy scans with no
initial pose and prints the position / heading RMSE, the bound sqrt(tr J^-1) and their ratio
(1.00 = efficient), the share of solves that returned ok and the mean iteration count.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from beaconloc.pipeline import solvers

RECT = np.array([[0.90, 0.65], [-0.90, 0.65], [-0.90, -0.65], [0.90, -0.65]])
ASYM5 = np.vstack([RECT, [[0.35, 0.65]]])

CASES = [
    ("rectangle, laser (0.15, 0, 0)", RECT, (0.25, -0.15, 0.6), (0.15, 0.0, 0.0), 0.005, 0.004),
    ("asym5, laser (0, 0.06, pi/2)", ASYM5, (-0.5, 0.3, -2.0), (0.0, 0.06, math.pi / 2), 0.005, 0.004),
    ("rectangle, corner pose, 2 cm / 10 mrad", RECT, (0.75, 0.5, 2.5), (0.0, 0.0, 0.0), 0.02, 0.01),
]


def predict(T_map_base, T_base_laser, b):
    x, y, th = T_map_base
    lx, ly, lt = T_base_laser
    c, s = math.cos(th), math.sin(th)
    t = np.array([x + c * lx - s * ly, y + s * lx + c * ly])
    d = b - t
    phi = np.arctan2(d[:, 1], d[:, 0]) - (th + lt)
    return np.hypot(d[:, 0], d[:, 1]), np.arctan2(np.sin(phi), np.cos(phi))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    print(f"{'case':40s} {'ok':>6s} {'pos RMSE mm':>12s} {'bound mm':>9s} {'ratio':>6s} "
          f"{'hdg RMSE deg':>13s} {'bound deg':>10s} {'ratio':>6s} {'iter':>5s}")
    for name, b, truth, mount, sr, sp in CASES:
        truth = np.array(truth)
        r0, p0 = predict(truth, mount, b)
        P, N = args.trials, len(b)
        r = r0 + sr * rng.standard_normal((P, N))
        phi = p0 + sp * rng.standard_normal((P, N))
        obs = solvers.observation_array(r, phi, np.broadcast_to([sr ** 2, sp ** 2], (P, N, 2)))
        res = solvers.solve_pose_batch(obs, b, mount)
        bound = solvers.crlb(truth, b, mount, sigma_range=sr, sigma_bearing=sp)
        good = res.ok
        e = res.pose[good, :2] - truth[:2]
        dth = np.arctan2(np.sin(res.pose[good, 2] - truth[2]), np.cos(res.pose[good, 2] - truth[2]))
        rp, rt = np.sqrt(np.mean(np.sum(e ** 2, 1))), np.sqrt(np.mean(dth ** 2))
        print(f"{name:40s} {good.mean():6.3f} {rp * 1e3:12.3f} {bound.position_rmse * 1e3:9.3f} "
              f"{rp / bound.position_rmse:6.3f} {math.degrees(rt):13.4f} {math.degrees(bound.heading_rmse):10.4f} "
              f"{rt / bound.heading_rmse:6.3f} {res.iterations[good].mean():5.2f}")


if __name__ == "__main__":
    main()
