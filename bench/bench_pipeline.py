"""Benchmark: the full single-scan pipeline (normalise, detect, identify, solve with covariance; no prior)
on simulated SimTwo scans, compiled batch against a plain-numpy implementation of the same steps.

    python -m bench.bench_pipeline [--scans N] [--numpy-scans M]

Scans: ``beaconloc.sim.simulator`` (World.from_map('robot-at-factory-lite') with 10 clutter objects: 5
maps.Cylinder of other radii, 5 maps.Box), the ``simtwo`` LiDAR preset with its range noise and -1 for
no return, robot poses uniform over the field (clear of the clutter) with uniform headings.
The compiled side is ``ScanLocalizer.localize_batch`` (``beaconloc::localize_batch``: one call, loop in
C++, single core) configured as the CLI does (``beaconloc.pipeline.localizer.Localizer``). The numpy side does the
same steps scan by scan: normalise (vectorised), runs + known-radius Gauss-Newton circle fit
(vectorised inside a run), global identification (every observation pair x consistent map pair ->
two-point fix -> vectorised gate -> pose Gauss-Newton with covariance), and the pose's refinement on
every ray of the identified beacons (vectorised Gauss-Newton); it leaves out the C++ pipeline's
re-scoring of the hypotheses with the scan's negative information (visibility.hpp), a small step.
Prints median us/scan of each and the ratio, plus how often both give the same fix, and the cost of one
``Localizer.localize`` call per scan from Python.
bench/bench_pipeline_core.cpp times the C++ stages one by one and checks results before/after.
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from beaconloc.model.maps import Box, Cylinder, load_map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.detect import DetectorConfig
from beaconloc.pipeline.localizer import Localizer
from beaconloc.sim.simulator import World, simulate_scan
from bench.bench_detect import numpy_detect

CLUTTER = [Cylinder(0.30, -0.30, 0.02), Cylinder(-0.45, 0.25, 0.10), Cylinder(0.55, 0.35, 0.03),
           Cylinder(-0.60, -0.40, 0.15), Cylinder(0.05, 0.45, 0.08),
           Box(-0.20, -0.35, 0.20, 0.10), Box(0.40, -0.05, 0.10, 0.30, 0.5), Box(-0.70, 0.45, 0.10, 0.10),
           Box(0.70, -0.45, 0.15, 0.05, 0.3), Box(0.10, 0.10, 0.05, 0.05, 0.8)]


def make_scans(n_scans: int, seed: int = 0):
    """(lidar, map, truth poses (N, 3), raw ranges (N, n_rays)) from the simulator."""
    m = load_map("robot-at-factory-lite")
    lidar = lidar_preset("simtwo")
    world = World.from_map(m, clutter=CLUTTER)
    rng = np.random.default_rng(seed)
    poses, scans = [], []
    while len(poses) < n_scans:
        p = np.array([rng.uniform(-0.80, 0.80), rng.uniform(-0.55, 0.55), rng.uniform(-math.pi, math.pi)])
        clear = all(math.hypot(p[0] - o.x, p[1] - o.y) >
                    (o.radius if isinstance(o, Cylinder) else 0.5 * math.hypot(o.width, o.height)) + 0.12
                    for o in CLUTTER)
        if not clear:
            continue
        scan, _ = simulate_scan(world, lidar, p, rng=rng)
        poses.append(p)
        scans.append(scan.ranges)
    return lidar, m, np.array(poses), np.ascontiguousarray(np.array(scans, dtype=float))


# ---------------------------------------------------------------------------------------------------
# plain numpy implementation of the same steps

def np_detect(z, angles, cfg: DetectorConfig):
    """Beacon centres (k, 2), their covariances (k, 2, 2) in the laser frame and each one's ray indices,
    from normalised ranges z: bench_detect's plain-numpy detector."""
    return numpy_detect(z, angles, cfg, range_max=np.inf, full=True)


def np_gn(q, Sq, B, X, iters=6):
    """Pose Gauss-Newton on range+bearing of centres q (k, 2) with covariances Sq (k, 2, 2) in the laser
    frame, beacons B (k, 2); returns (pose, cov, cost)."""
    r = np.hypot(q[:, 0], q[:, 1])
    phi = np.arctan2(q[:, 1], q[:, 0])
    G = np.stack([np.stack([q[:, 0] / r, q[:, 1] / r], 1), np.stack([-q[:, 1] / r ** 2, q[:, 0] / r ** 2], 1)], 1)
    Wz = np.linalg.inv(G @ Sq @ G.transpose(0, 2, 1))  # information of (range, bearing)
    for _ in range(iters):
        d = B - X[:2]
        rr = np.hypot(d[:, 0], d[:, 1])
        e = np.stack([r - rr, np.angle(np.exp(1j * (phi - (np.arctan2(d[:, 1], d[:, 0]) - X[2]))))], 1)
        J = np.zeros((len(q), 2, 3))
        J[:, 0, 0], J[:, 0, 1] = -d[:, 0] / rr, -d[:, 1] / rr
        J[:, 1, 0], J[:, 1, 1], J[:, 1, 2] = d[:, 1] / rr ** 2, -d[:, 0] / rr ** 2, -1.0
        JW = J.transpose(0, 2, 1) @ Wz
        H = np.einsum("kij,kjl->il", JW, J)
        g = np.einsum("kij,kj->i", JW, e)
        X = X + np.linalg.solve(H, g)
    cost = float(np.einsum("ki,kij,kj->", e, Wz, e))
    return X, np.linalg.inv(H), cost


def np_refine(z, angles, rays, assign, B, R, cfg: DetectorConfig, X, iters=6):
    """Pose Gauss-Newton on every ray of the associated detections (laser at the base origin)."""
    k = np.concatenate([rays[d] for d in range(len(rays)) if assign[d] >= 0])
    c = np.concatenate([np.repeat(B[assign[d]][None], len(rays[d]), 0) for d in range(len(rays)) if assign[d] >= 0])
    zk, ak = z[k], angles[k]
    w = 1.0 / np.maximum(cfg.noise.sigma(zk), cfg.min_sigma) ** 2
    for _ in range(iters):
        phi = X[2] + ak
        ux, uy = np.cos(phi), np.sin(phi)
        dx, dy = c[:, 0] - X[0], c[:, 1] - X[1]
        s = ux * dx + uy * dy
        disc = s * s - (dx * dx + dy * dy) + R * R
        hit = disc > 0
        sq = np.sqrt(np.where(hit, disc, 1.0))
        e = np.where(hit, zk - (s - sq), 0.0)
        # d rho / d (x, y, theta): ds/dx = -ux, d|d|^2/dx = -2 dx, ds/dtheta = -uy dx + ux dy
        dsx, dsy, dst = -ux, -uy, -uy * dx + ux * dy
        J = np.stack([dsx - (s * dsx + dx) / sq, dsy - (s * dsy + dy) / sq, dst - s * dst / sq], 1)
        J = J * hit[:, None]
        JW = J * w[:, None]
        H = JW.T @ J
        step = np.linalg.solve(H, JW.T @ e)
        X = X + step
        if np.all(np.abs(step) < 1e-9):
            break
    return X, np.linalg.inv(H)


def np_identify(q, Sq, B, field, k_sigma=4.0, floor=0.01):
    """Global identification: best (score, cost) pose over every two-point fix; (pose, cov, n_hyp, assign)
    or None."""
    k = len(q)
    if k < 2:
        return None
    DB = np.hypot(*(B[:, None] - B[None]).transpose(2, 0, 1))
    hyps = []
    tried = set()
    for i in range(k):
        for j in range(i + 1, k):
            dq = q[j] - q[i]
            delta = math.hypot(*dq)
            u = dq / delta
            sigma = math.sqrt(u @ (Sq[i] + Sq[j]) @ u + floor ** 2)
            for m, n in zip(*np.nonzero(np.abs(DB - delta) <= k_sigma * sigma)):
                th = math.atan2(*(B[n] - B[m])[::-1]) - math.atan2(dq[1], dq[0])
                c, s = math.cos(th), math.sin(th)
                Rm = np.array([[c, -s], [s, c]])
                t = 0.5 * (B[m] + B[n]) - Rm @ (0.5 * (q[i] + q[j]))
                if not (field[0] - 0.05 <= t[0] <= field[1] + 0.05 and field[2] - 0.05 <= t[1] <= field[3] + 0.05):
                    continue
                p = q @ Rm.T + t
                d2 = np.sum((p[:, None] - B[None]) ** 2, -1)
                gate = k_sigma ** 2 * (np.trace(Sq, axis1=1, axis2=2) + 4 * floor ** 2)[:, None]
                ok = d2 <= gate
                assign = np.where(ok.any(1), np.argmin(np.where(ok, d2, np.inf), 1), -1)
                key = tuple(assign)
                if key in tried or (assign >= 0).sum() < 2 or len(set(assign[assign >= 0])) < (assign >= 0).sum():
                    continue
                tried.add(key)
                used = assign >= 0
                X, cov, cost = np_gn(q[used], Sq[used], B[assign[used]], np.array([t[0], t[1], th]))
                hyps.append((int(used.sum()), cost, X, cov, assign))
    if not hyps:
        return None
    best_n = max(h[0] for h in hyps)
    good = sorted((h for h in hyps if h[0] == best_n), key=lambda h: h[1])
    return good[0][2], good[0][3], len(good), good[0][4]


def np_pipeline(z_raw, angles, cfg, lidar, B, field):
    """normalise -> detect -> identify -> solve with covariance -> refine on the rays."""
    z = np.where((z_raw >= max(lidar.range_min, 1e-300)) & (z_raw <= lidar.range_max), z_raw, np.nan)
    q, Sq, rays = np_detect(z, angles, cfg)
    fix = np_identify(q, Sq, B, field)
    if fix is None:
        return None
    X, cov = np_refine(z, angles, rays, fix[3], B, cfg.radius, cfg, fix[0])
    return X, cov, fix[2]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scans", type=int, default=2000, help="scans for the compiled batch")
    ap.add_argument("--numpy-scans", type=int, default=100, help="scans for the numpy implementation")
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args(argv)
    lidar, m, truth, scans = make_scans(args.scans)
    B = m.beacon_xy
    field_poly = np.ascontiguousarray(m.field.polygon, dtype=float)
    fx0, fx1 = field_poly[:, 0].min(), field_poly[:, 0].max()
    fy0, fy1 = field_poly[:, 1].min(), field_poly[:, 1].max()
    loc = Localizer(m, lidar)  # the CLI's configuration: DetectorConfig / IdentifyConfig.for_lidar, the map's field
    core = loc._core  # _core.ScanLocalizer: localize_batch is beaconloc::localize_batch, one call
    cfg = loc.detector_config  # the numpy side detects with the same configuration

    def run_cpp(s=scans):
        return core.localize_batch(s, None)

    res = run_cpp()
    ts = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        run_cpp()
        ts.append((time.perf_counter() - t0) / args.scans)
    t_cpp = float(np.median(ts))

    # One Localizer.localize call per scan (what a Python loop over a live stream pays: the call and
    # the Fix it returns included), minimum over the repeats of the mean over 300 scans
    one = [Scan.from_model(lidar, 0.0, scans[i]) for i in range(min(300, args.scans))]
    to = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        for sc in one:
            loc.localize(sc)
        to.append((time.perf_counter() - t0) / len(one))
    t_one = float(np.min(to))

    M = min(args.numpy_scans, args.scans)
    angles = lidar.angles()
    ref = [np_pipeline(scans[i], angles, cfg, lidar, B, (fx0, fx1, fy0, fy1)) for i in range(M)]
    tn = []
    for _ in range(max(1, args.repeats // 3)):
        t0 = time.perf_counter()
        for i in range(M):
            np_pipeline(scans[i], angles, cfg, lidar, B, (fx0, fx1, fy0, fy1))
        tn.append((time.perf_counter() - t0) / M)
    t_np = float(np.median(tn))

    status = res["status"]
    fix = status != 2
    err = np.hypot(*(res["pose"][:, :2] - truth[:, :2]).T)
    twin = np.hypot(*(res["pose"][:, :2] + truth[:, :2]).T)  # the rectangle's half-turned twin
    good = fix & (np.minimum(err, twin) < 0.05)
    agree = 0
    both = 0
    for i in range(M):
        if ref[i] is None or not fix[i]:
            continue
        both += 1
        p = ref[i][0]
        d = min(math.hypot(*(p[:2] - res["pose"][i, :2])), math.hypot(*(p[:2] + res["pose"][i, :2])))
        agree += d < 0.01
    print(f"scene: {lidar.name} {lidar.n_rays} rays, robot-at-factory-lite (4 beacons R = 0.05) + {len(CLUTTER)} "
          f"clutter objects, {args.scans} random poses")
    print(f"C++ fixes: {fix.mean() * 100:.1f} % of scans ({np.mean(status == 1) * 100:.1f} % ambiguous: the "
          f"rectangle's twin), {good.sum()} within 5 cm of the truth or its twin; "
          f"{res['n_detections'].mean():.2f} detections/scan")
    print(f"numpy vs C++: both fixed {both} of {M} scans, same pose (or twin) within 1 cm in {agree}")
    print(f"C++ localize_batch : {t_cpp * 1e6:9.2f} us/scan (median of {args.repeats} runs over {args.scans} scans)")
    print(f"Localizer.localize : {t_one * 1e6:9.2f} us/scan (one Python call per scan, {len(one)} scans)")
    print(f"numpy pipeline     : {t_np * 1e6:9.2f} us/scan ({M} scans)")
    print(f"ratio numpy / C++  : {t_np / t_cpp:9.0f}x")


if __name__ == "__main__":
    main()
