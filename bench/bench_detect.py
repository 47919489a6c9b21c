"""Benchmark: normalise + detect on SimTwo-like 360-ray scans with 4 beacons and clutter.

Compares the compiled batch (``beaconloc.pipeline.detect.detect_batch``, loop in C++) with a plain-numpy
implementation of the same steps (normalise, runs, seam join, width pre-check, known-radius
Gauss-Newton fit, residual / width gates) measured in the same run, single core.

    python -m bench.bench_detect [--scans N]
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.detect import DetectorConfig, detect, detect_batch


def make_scans(n_scans: int, seed: int = 0):
    """n_scans noisy SimTwo scans from the field centre: 4 corner beacons (R = 0.05 m), two boxes,
    a chair leg, walls 1.4 m away on three sides; SimTwo's -1 for no return."""
    model = lidar_preset("simtwo")
    a = model.angles()
    u = np.stack([np.cos(a), np.sin(a)], 1)
    z = np.full(a.size, np.inf)
    for cx, cy, R in [(0.9, 0.65, 0.05), (-0.9, 0.65, 0.05), (-0.9, -0.65, 0.05), (0.9, -0.65, 0.05),
                      (0.3, -0.5, 0.01)]:
        p = u @ np.array([cx, cy])
        d = p * p - (cx * cx + cy * cy) + R * R
        with np.errstate(invalid="ignore"):
            t = np.where(d >= 0, p - np.sqrt(np.maximum(d, 0)), np.inf)
        z = np.minimum(z, np.where(t > 0, t, np.inf))
    for x1, y1, x2, y2 in [(1.4, -1.0, 1.4, 1.0), (-1.4, 1.0, 1.4, 1.0), (-1.4, -1.0, -1.4, 1.0),
                           (-0.3, 0.4, -0.1, 0.4), (0.5, -0.1, 0.5, 0.15)]:
        ex, ey = x2 - x1, y2 - y1
        den = -u[:, 0] * ey + u[:, 1] * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-x1 * ey + y1 * ex) / den
            v = (u[:, 0] * y1 - u[:, 1] * x1) / den
        z = np.minimum(z, np.where((t > 0) & (v >= 0) & (v <= 1), t, np.inf))
    rng = np.random.default_rng(seed)
    noisy = z[None, :] + model.noise.sigma(np.where(np.isfinite(z), z, 0))[None, :] * rng.standard_normal(
        (n_scans, a.size))
    noisy[:, ~np.isfinite(z)] = -1.0
    return model, a, noisy


def numpy_detect(z_raw, angles, cfg: DetectorConfig, range_min=0.0, range_max=6.0, full=False):
    """The same steps in plain numpy (vectorised inside a run; Python loop over runs and iterations).
    Beacon centres (k, 2) in the laser frame; with ``full`` also their covariances (k, 2, 2) and each
    one's ray indices (what the pipeline baseline of bench_pipeline needs)."""
    z = z_raw.astype(np.float64, copy=True)
    with np.errstate(invalid="ignore"):
        z[~np.isfinite(z) | (z <= 0) | (z < range_min) | (z > range_max) | (z >= 65.5325)] = np.nan
    n = z.size
    idx = np.flatnonzero(~np.isnan(z))
    if idx.size == 0:
        return (np.zeros((0, 2)), np.zeros((0, 2, 2)), []) if full else np.zeros((0, 2))
    zi = z[idx]
    sig = np.maximum(cfg.noise.sigma(zi), cfg.min_sigma)
    dz = np.abs(np.diff(zi))
    thr = cfg.max_jump + cfg.jump_sigmas * np.sqrt(sig[1:] ** 2 + sig[:-1] ** 2)
    brk = (np.diff(idx) - 1 > cfg.max_gap) | (dz > thr)
    starts = np.r_[0, np.flatnonzero(brk) + 1]
    ends = np.r_[starts[1:], idx.size]
    runs = [np.arange(s, e) for s, e in zip(starts, ends)]
    if len(runs) >= 2:
        gap = (n - 1 - idx[runs[-1][-1]]) + idx[runs[0][0]]
        j = abs(zi[runs[-1][-1]] - zi[runs[0][0]])
        jt = cfg.max_jump + cfg.jump_sigmas * math.hypot(sig[runs[-1][-1]], sig[runs[0][0]])
        if gap <= cfg.max_gap and j <= jt:
            runs = [np.r_[runs[-1], runs[0]]] + runs[1:-1]
    R, tol = cfg.radius, cfg.width_tolerance
    spacing = abs(angles[-1] - angles[0]) / (n - 1)
    out, covs, rays = [], [], []
    for k in runs:
        if k.size < cfg.min_points:
            continue
        th = angles[idx[k]]
        span = abs(np.unwrap(th)[-1] - np.unwrap(th)[0])
        r0 = zi[k].min() + R
        if span > (1 + tol) * 2 * math.asin(min(1.0, R / r0)) + 2 * spacing:
            continue
        ux, uy, zk, w = np.cos(th), np.sin(th), zi[k], 1.0 / sig[k] ** 2

        def pass_(c):
            a = ux * c[0] + uy * c[1]
            disc = a * a - c @ c + R * R
            hit = disc > 0
            s = np.sqrt(np.where(hit, disc, 0.0))
            rho = np.where(hit, a - s, a)
            inv = np.where(hit, 1.0 / np.maximum(s, 0.05 * R), 0.0)
            gx = ux - (a * ux - c[0]) * inv
            gy = uy - (a * uy - c[1]) * inv
            e = zk - rho
            J = np.stack([gx, gy], 1)
            return float(w @ (e * e)), (J * w[:, None]).T @ J, (J * w[:, None]).T @ e

        mu = np.array([(zk * ux).mean(), (zk * uy).mean()])
        v = np.array([ux.sum(), uy.sum()]) / np.hypot(ux.sum(), uy.sum())
        pv, pp = float(mu @ v), float(np.mean(zk * zk))
        q = pv * pv - pp + R * R
        c = (pv + math.sqrt(q)) * v if q >= 0 else mu + R * v
        chi, H, b = pass_(c)
        for _ in range(cfg.max_iterations):
            step = np.linalg.solve(H, b)
            if step @ b < 1e-6:  # predicted chi2 decrease statistically nil
                c = c + step
                break
            for _h in range(8):
                chi2, H2, b2 = pass_(c + step)
                if chi2 <= chi * (1 + 1e-12) + 1e-300:
                    c, chi, H, b = c + step, chi2, H2, b2
                    break
                step = step * 0.5
            else:
                break
            if np.hypot(*step) < 1e-9:
                break
        dof = max(k.size - 2, 1)
        h = 2 / (9 * dof)
        if chi > dof * (1 - h + cfg.max_residual * math.sqrt(h)) ** 3:
            continue
        r = math.hypot(*c)
        if r <= R:
            continue
        W = 2 * math.asin(R / r)
        first, last, zmin = idx[k[0]], idx[k[-1]], zk.min()
        occluded = any(not np.isnan(z[j % n]) and z[j % n] < zmin for j in (first - 1, last + 1))
        if span > (1 + tol) * W + spacing or (not occluded and span < (1 - tol) * W - 2 * spacing):
            continue
        d = (math.atan2(c[1], c[0]) - angles[first] + math.pi) % (2 * math.pi) - math.pi
        if d < -0.5 * W - spacing or d > span + 0.5 * W + spacing:
            continue
        _, H, _ = pass_(c)  # the covariance at the solution, as the compiled detector computes it
        covs.append(np.linalg.inv(H))
        out.append(c)
        rays.append(idx[k])
    if full:
        return np.array(out).reshape(-1, 2), np.array(covs).reshape(-1, 2, 2), rays
    return np.array(out).reshape(-1, 2)


def best_of(fn, repeats=3):
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=20000, help="scans for the compiled batch")
    ap.add_argument("--numpy-scans", type=int, default=200, help="scans for the numpy baseline")
    args = ap.parse_args(argv)
    model, a, scans = make_scans(args.scans)
    cfg = DetectorConfig.for_lidar(model, 0.05)

    res = detect_batch(scans, a, config=cfg, range_max=model.range_max)
    per_scan = np.bincount(res.scan_index, minlength=args.scans)
    t_cpp = best_of(lambda: detect_batch(scans, a, config=cfg, range_max=model.range_max)) / args.scans

    m = min(args.numpy_scans, args.scans)
    ref = [numpy_detect(scans[i], a, cfg, range_max=model.range_max) for i in range(m)]
    t_np = best_of(lambda: [numpy_detect(scans[i], a, cfg, range_max=model.range_max) for i in range(m)], 1) / m
    t_single = best_of(lambda: [detect(scans[i], a, config=cfg, range_max=model.range_max)
                                for i in range(m)]) / m

    # Same steps, same answers.
    worst = 0.0
    for i in range(m):
        sub = res.for_scan(i)
        mine = np.stack([sub.x, sub.y], 1)
        assert mine.shape == ref[i].shape, (i, mine.shape, ref[i].shape)
        if mine.size:
            worst = max(worst, float(np.max(np.abs(mine - ref[i]))))
    print(f"scene: SimTwo 360 rays, 4 beacons + clutter; detections/scan: mean {per_scan.mean():.2f} "
          f"(min {per_scan.min()}, max {per_scan.max()}); C++ vs numpy centres agree to {worst:.1e} m")
    print(f"C++ detect_batch   : {t_cpp * 1e6:8.2f} us/scan  ({args.scans} scans, normalise + detect)")
    print(f"C++ detect (1 call): {t_single * 1e6:8.2f} us/scan  (Python call overhead included)")
    print(f"numpy baseline     : {t_np * 1e6:8.2f} us/scan  ({m} scans)")
    print(f"ratio numpy / C++ batch: {t_np / t_cpp:.0f}x")


if __name__ == "__main__":
    main()
