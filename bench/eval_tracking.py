"""Tracking evaluations of the EKF tracker (beaconloc.pipeline.tracker), each against its target:

  demo      the demo drive (beaconloc.jobs.demo, 60 s): EKF position and heading RMSE <= 0.8 x single scan
  hour      a one-hour simulated drive at 10 Hz (simtwo fan, demo path, realistic odometry): no
            divergence (max position error <= 5 x its RMSE), resident memory flat over the run
  deskew    0.5 m/s while turning at 2 rad/s with the ydlidar-x4 preset (7 Hz): single-scan error
            with deskew <= 1.2 x the error of the same poses scanned standing still (without too)
  kidnap    robot-at-factory-lite-asym5, the robot carried elsewhere: relocalized within 3 scans
  nees      Monte-Carlo consistency: the mean NEES over runs at each scan inside its 95 % band

    python -m bench.eval_tracking [--quick] [--only demo,hour,deskew,kidnap,nees]

Single core (the tracker is single-threaded; BLAS threads pinned to 1). ``--quick`` shortens every
evaluation (5 min instead of an hour, fewer Monte-Carlo runs) for CI.
"""
from __future__ import annotations

import argparse
import math
import os
import platform
import tempfile
import time
from dataclasses import replace

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np

from beaconloc.jobs.demo import demo_path, odometry6, run_demo, simulate_demo
from beaconloc.model.maps import load_map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.ekf import OdometryNoise, chi2_gate
from beaconloc.pipeline.identify import identify_global
from beaconloc.pipeline.tracker import Tracker, TrackerSettings, track_recording
from beaconloc.sim.robot import DiffDriveRobot, Trajectory, wrap
from beaconloc.sim.scenarios import PathFollow, drive, figure_eight, odometry_table, run
from beaconloc.sim.simulate import REALISTIC_ODOMETRY
from beaconloc.sim.simulator import World, compose, measure


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def _err(P, truth):
    e = np.hypot(P[:, 0] - truth[:, 0], P[:, 1] - truth[:, 1])
    return e, np.abs(wrap(P[:, 2] - truth[:, 2]))


def _rms(a):
    a = np.asarray(a)[np.isfinite(a)]
    return float(np.sqrt(np.mean(a ** 2))) if a.size else math.nan


# --------------------------------------------------------------------------------------------- demo

def eval_demo(quick: bool) -> bool:
    seconds = 30.0 if quick else 60.0
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        r = run_demo(d, seconds=seconds, seed=0, progress=False)
        dt = time.perf_counter() - t0
    e = r.method("EKF")
    print(f"[demo] {seconds:g} s drive, {r.n_scans} scans, whole demo in {dt:.1f} s")
    print(f"  {'method':40s} {'pos RMSE mm':>12s} {'pos max mm':>11s} {'head RMSE deg':>14s} {'scans w/ pose':>14s}")
    for m in r.methods:
        print(f"  {m.name:40s} {1000 * m.position_rmse:12.2f} {1000 * m.position_max:11.2f} "
              f"{math.degrees(m.heading_rmse):14.3f} {m.n_with_pose:>8d}/{m.n_scans}")
    print(f"  {'CRLB (one scan, every ray)':40s} {1000 * r.crlb_position_rmse:12.2f} {'':11s} "
          f"{math.degrees(r.crlb_heading_rmse):14.3f}")
    ok = True
    for name in ("single scan (ok rows)", "single scan, twin picked by the truth",
                 "single scan + deskew, twin picked by the truth"):
        s = r.method(name)
        rp, rh = e.position_rmse / s.position_rmse, e.heading_rmse / s.heading_rmse
        print(f"  EKF / {name}: position x{rp:.2f}, heading x{rh:.2f}")
        if name == "single scan (ok rows)":
            ok = rp <= 0.8 and rh <= 0.8
    print(f"  target (EKF <= 0.8 x single scan, position and heading): {'PASS' if ok else 'FAIL'}")
    return ok


# --------------------------------------------------------------------------------------------- hour

def _scan_stream(world, lidar, traj, n_scans, rng, chunk=200):
    period = lidar.scan_period
    ray_t = lidar.ray_times()
    angles = lidar.angles()
    T_bl = np.asarray(lidar.T_base_laser, float)
    for k0 in range(0, n_scans, chunk):
        st = np.arange(k0, min(k0 + chunk, n_scans)) * period
        times = st[:, None] + ray_t[None, :]
        laser = compose(traj.pose_at(times.reshape(-1)), T_bl)
        true_r, tg = world.cast_rays(laser, np.tile(angles, len(st)), lidar.range_max)
        ranges, _, _ = measure(lidar, true_r.reshape(len(st), -1), tg.reshape(len(st), -1), rng)
        truth = traj.pose_at(st)
        for i, t in enumerate(st):
            yield Scan.from_model(lidar, float(t), ranges[i]), truth[i]


def eval_hour(quick: bool) -> bool:
    seconds = 300.0 if quick else 3600.0
    m = load_map("robot-at-factory-lite")
    lidar = lidar_preset("simtwo").with_(scan_period=0.1)
    robot = DiffDriveRobot(errors=REALISTIC_ODOMETRY)
    t0 = time.perf_counter()
    rng_m, rng_s = (np.random.default_rng(s) for s in np.random.SeedSequence(11).spawn(2))
    traj = drive(robot, demo_path(), seconds, rng_m)
    od = odometry_table(robot, traj, seconds, 50.0)[:, [0, 3, 4, 5, 6, 7]]
    t_sim = time.perf_counter() - t0
    n_scans = int(seconds / lidar.scan_period)
    world = World.from_map(m)
    tr = Tracker(m, lidar, odometry=od, initial_pose=traj.poses[0])
    sq = sqh = 0.0
    emax = 0.0
    n_ok = n = 0
    n_cov = n_out = 0      # ok rows with a covariance, and those outside their 99.9 % ellipse (3 dof)
    statuses = {}
    rss = []
    t0 = time.perf_counter()
    every = max(n_scans // 100, 1)       # RSS sampled at every 1 % of the run
    for k, (scan, truth) in enumerate(_scan_stream(world, lidar, traj, n_scans, rng_s)):
        row = tr.step(scan)
        statuses[row.status] = statuses.get(row.status, 0) + 1
        n += 1
        if row.status != "no_fix":
            e = math.hypot(row.x - truth[0], row.y - truth[1])
            eh = abs(float(wrap(row.theta - truth[2])))
            sq += e * e
            sqh += eh * eh
            emax = max(emax, e)
            n_ok += 1
            if row.status == "ok" and row.cov is not None:   # the covariance as a promise
                d = np.array([row.x - truth[0], row.y - truth[1], float(wrap(row.theta - truth[2]))])
                n_cov += 1
                n_out += float(d @ np.linalg.solve(np.asarray(row.cov, float), d)) > 16.266
        if (k + 1) % every == 0:
            rss.append((k + 1, _rss_mb()))
    t_track = time.perf_counter() - t0
    rmse = math.sqrt(sq / max(n_ok, 1))
    hrmse = math.sqrt(sqh / max(n_ok, 1))
    # growth: median RSS over the last 10 % of the run minus the median over 10-20 % (the median
    # absorbs the allocator's swings from the scan chunks in flight)
    vals = np.array([v for _, v in rss])
    q = max(len(vals) // 10, 1)
    growth = float(np.median(vals[-q:]) - np.median(vals[q:2 * q]))
    print(f"[hour] {seconds:g} s at 10 Hz: {n} scans, statuses {statuses}; drive+odometry simulated in {t_sim:.1f} s, "
          f"scans simulated and tracked in {t_track:.1f} s ({1e3 * t_track / n:.2f} ms/scan)")
    print(f"  position RMSE {1000 * rmse:.2f} mm, max {1000 * emax:.2f} mm (max/RMSE = {emax / rmse:.2f}); "
          f"heading RMSE {math.degrees(hrmse):.3f} deg; ok rows outside their 99.9 % ellipse "
          f"{100 * n_out / max(n_cov, 1):.2f} % ({int(n_out)} of {n_cov}; consistent: 0.1 %)")
    show = [rss[i] for i in np.linspace(0, len(rss) - 1, 6).astype(int)]
    print("  resident memory (scans done, MB): " + ", ".join(f"{k}: {v:.1f}" for k, v in show)
          + f"; min {vals.min():.1f}, max {vals.max():.1f}; growth (median of the last 10 % - median of "
          f"10-20 %) {growth:+.1f} MB")
    ok = emax <= 5 * rmse and growth < 5.0 and statuses.get("no_fix", 0) == 0
    print(f"  target (max <= 5 x RMSE, memory flat (< 5 MB growth), no no_fix): {'PASS' if ok else 'FAIL'}")
    return ok


# --------------------------------------------------------------------------------------------- deskew

def _constant_twist_trajectory(robot, v, omega, seconds, start, rng, rate=100.0):
    """The TRUE motion at constant commanded (v, omega) with the robot's true parameters and slip."""
    nom, tru, err = robot.params, robot.true_params, robot.errors
    wl, wr = robot.wheel_speeds(v, omega)
    n = int(math.ceil(seconds * rate))
    dt = 1.0 / rate
    dl = np.full(n, tru.wheel_radius_left * wl * dt)
    dr = np.full(n, tru.wheel_radius_right * wr * dt)
    z = rng.standard_normal((n, 2))
    dl += np.sqrt(err.k_left * np.abs(dl)) * z[:, 0]
    dr += np.sqrt(err.k_right * np.abs(dr)) * z[:, 1]
    from beaconloc.sim.robot import arc_poses
    poses = np.empty((n + 1, 3))
    poses[0] = start
    for k in range(n):
        poses[k + 1] = arc_poses(poses[k], dl[k], dr[k], tru.wheel_base)
    phi = np.zeros((n + 1, 2))
    phi[1:, 0] = np.cumsum(np.full(n, wl * dt))
    phi[1:, 1] = np.cumsum(np.full(n, wr * dt))
    del nom
    return Trajectory(0.0, dt, poses, dl, dr, tru.wheel_base, phi)


def _single_scan_errors(tr: Tracker, scans, truth, m):
    P = np.full((len(scans), 3), np.nan)
    for k, (s, t) in enumerate(zip(scans, truth)):
        _, obs = tr.detect(s)
        hyps = identify_global(obs, m, tr.T_base_laser, tr.identify_config) if len(obs) >= 2 else []
        if hyps:
            h = min(hyps, key=lambda h: math.hypot(h.pose[0] - t[0], h.pose[1] - t[1])
                    + abs(float(wrap(h.pose[2] - t[2]))))
            P[k] = h.pose
    e, eh = _err(P, truth)
    return _rms(e), _rms(eh), int(np.isfinite(P[:, 0]).sum())


def _deskew_case(errors, seconds, seed=5):
    m = load_map("robot-at-factory-lite")
    x4 = lidar_preset("ydlidar-x4")
    robot = DiffDriveRobot(errors=errors)
    v, omega = 0.5, 2.0
    rng_m, rng_s, rng_s2 = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    traj = _constant_twist_trajectory(robot, v, omega, seconds + 0.5, (0.25, 0.0, math.pi / 2), rng_m)
    od = odometry_table(robot, traj, seconds + 0.5, 50.0)[:, [0, 3, 4, 5, 6, 7]]
    world = World.from_map(m)
    n = int(seconds / x4.scan_period)
    moving = list(_scan_stream(world, x4, traj, n, rng_s))
    scans = [s for s, _ in moving]
    truth = np.array([t for _, t in moving])
    true_r, tags = world.cast_scans(truth, x4)
    ranges, _, _ = measure(x4, true_r, tags, rng_s2)
    still = [Scan.from_model(x4, s.stamp, ranges[k]) for k, s in enumerate(scans)]
    # the tracker's odometry model matches the odometry: exact odometry -> no slip, no systematic share
    base = (TrackerSettings(odometry_noise=OdometryNoise(k_left=0.0, k_right=0.0), systematic=0.0)
            if errors.is_zero else TrackerSettings())
    res = {}
    res["standing still"] = _single_scan_errors(Tracker(m, x4, replace(base, deskew=False)), still, truth, m)
    res["moving, deskew"] = _single_scan_errors(Tracker(m, x4, base, odometry=od), scans, truth, m)
    res["moving, no deskew"] = _single_scan_errors(Tracker(m, x4, replace(base, deskew=False), odometry=od),
                                                   scans, truth, m)
    for d in (True, False):
        rows = list(track_recording(scans, od, m, x4, replace(base, deskew=d), initial_pose=truth[0]))
        e, eh = _err(np.array([r.pose for r in rows]), truth)
        res[f"EKF, {'deskew' if d else 'no deskew'}"] = (_rms(e), _rms(eh), n)
    return res, n


def eval_deskew(quick: bool) -> bool:
    seconds = 5.0 if quick else 20.0
    from beaconloc.sim.robot import OdometryErrors
    ok = True
    for label, errors in (("exact odometry (no slip, no scale errors)", OdometryErrors()),
                          ("realistic odometry (simulate.REALISTIC_ODOMETRY)", REALISTIC_ODOMETRY)):
        res, n = _deskew_case(errors, seconds)
        print(f"[deskew] ydlidar-x4 (7 Hz, 720 rays), v = 0.5 m/s, omega = 2 rad/s, {n} scans, {label}")
        for k, (p, h, c) in res.items():
            print(f"  {k:30s}: position RMSE {1000 * p:7.2f} mm, heading RMSE {math.degrees(h):6.3f} deg"
                  + (f" ({c}/{n} fixes)" if not k.startswith("EKF") else ""))
        base = res["standing still"]
        rp = res["moving, deskew"][0] / base[0]
        rh = res["moving, deskew"][1] / base[1]
        rp0 = res["moving, no deskew"][0] / base[0]
        rh0 = res["moving, no deskew"][1] / base[1]
        print(f"  single scan, deskew / standing still: position x{rp:.2f}, heading x{rh:.2f}; "
              f"no deskew / standing still: position x{rp0:.2f}, heading x{rh0:.2f}")
        if errors.is_zero:
            ok = rp <= 1.2
            print(f"  target (position error with deskew <= 1.2 x standing still, exact odometry): "
                  f"{'PASS' if ok else 'FAIL'}")
    return ok


# --------------------------------------------------------------------------------------------- kidnap

def kidnap_run(m, lidar, seed, seconds, at, offset):
    """Scans, odometry and truth of a drive in which the robot is carried at ``at`` s by ``offset``
    (the odometry sees nothing: the wheels do not turn). Returns (scans, odometry (M, 6), truth, k0)."""
    robot = DiffDriveRobot(errors=REALISTIC_ODOMETRY)
    world = World.from_map(m)
    fe = figure_eight(m.field)
    a = run(world, lidar, robot, fe, seconds=at, seed=seed)
    start_b = a.truth[-1, 1:] + np.asarray(offset, float)
    start_b[:2] = np.clip(start_b[:2], [-0.6, -0.4], [0.6, 0.4])
    b = run(world, lidar, robot, PathFollow(fe.path, closed=True, speed=fe.speed, start=tuple(start_b)),
            seconds=seconds - at, seed=seed + 1000)
    t_off = len(a.scans) * lidar.scan_period
    scans = list(a.scans) + [Scan.from_model(lidar, s.stamp + t_off, s.ranges) for s in b.scans]
    truth = np.vstack([a.truth[:, 1:], b.truth[:, 1:]])
    oa, ob = odometry6(a), odometry6(b)
    last = oa[oa[:, 0] <= t_off][-1]
    rot = last[3] - ob[0, 3]
    c, s_ = math.cos(rot), math.sin(rot)
    dx, dy = ob[:, 1] - ob[0, 1], ob[:, 2] - ob[0, 2]
    obb = ob.copy()
    obb[:, 0] += t_off
    obb[:, 1] = last[1] + c * dx - s_ * dy
    obb[:, 2] = last[2] + s_ * dx + c * dy
    obb[:, 3] = wrap(ob[:, 3] + rot)
    od = np.vstack([oa[oa[:, 0] < t_off - 1e-9], obb])
    return scans, od, truth, len(a.scans)


def eval_kidnap(quick: bool) -> bool:
    m = load_map("robot-at-factory-lite-asym5")
    lidar = lidar_preset("simtwo")
    rng = np.random.default_rng(7)
    n_runs = 4 if quick else 20
    worst = 0
    results, single = [], []
    for i in range(n_runs):
        offset = (rng.uniform(-1.2, 1.2), rng.uniform(-0.8, 0.8), rng.uniform(-math.pi, math.pi))
        if math.hypot(offset[0], offset[1]) < 0.3:
            offset = (offset[0] + 0.5, offset[1], offset[2])
        scans, od, truth, k0 = kidnap_run(m, lidar, seed=i, seconds=8.0, at=4.0, offset=offset)
        rows = list(track_recording(scans, od, m, lidar, initial_pose=truth[0]))
        e, _ = _err(np.array([r.pose for r in rows]), truth)
        bad = np.nonzero(~(e < 0.02))[0]
        k_good = max(int(bad[-1]) + 1 if bad.size else 0, k0)   # from here on every row is within 2 cm
        relocalized = any("relocalized" in rows[k].event for k in range(k0, min(k_good + 1, len(rows))))
        n_scans = (k_good - k0 + 1) if (relocalized and k_good < len(rows)) else math.inf
        k_single = next((k for k in range(k_good, len(rows)) if rows[k].status == "ok"), None)
        single.append(math.inf if k_single is None else k_single - k0 + 1)
        worst = max(worst, n_scans)
        results.append(n_scans)
    print(f"[kidnap] robot-at-factory-lite-asym5, simtwo, {n_runs} kidnaps (random displacement and turn): scans "
          f"from the kidnap to the first row of the relocalized track (every row from there within 2 cm; 1 = the "
          f"first scan after the kidnap): {results}; worst {worst}; to a single hypothesis (status ok): {single}")
    ok = worst <= 3
    print(f"  target (relocalized within 3 scans, error < 2 cm after): {'PASS' if ok else 'FAIL'}")
    return ok


# --------------------------------------------------------------------------------------------- nees

def _nees_runs(m, lidar, n_runs: int, seconds: float, adapt: bool, true_lidar=None):
    """(NEES (runs, scans), position errors (runs, scans), 2-dof position NEES) of the tracker on the demo
    path; ``true_lidar``: simulate with this LiDAR's noise (default ``lidar``'s) while the tracker is told
    ``lidar``'s (the detector's residual gate opened, so that a noisier sensor's beacons are still found)."""
    settings = TrackerSettings(adapt_noise=adapt)
    if true_lidar is not None:
        from beaconloc.pipeline.detect import DetectorConfig
        settings = TrackerSettings(adapt_noise=adapt, detector=replace(
            DetectorConfig.for_lidar(lidar, float(m.beacon_radii[0])), max_residual=math.inf))
    N, E, N2 = [], [], []
    for i in range(n_runs):
        sim = simulate_demo(seconds, seed=100 + i, m=m, lidar=true_lidar or lidar)
        rows = list(track_recording(sim.scans, odometry6(sim), m, lidar, settings, initial_pose=sim.truth[0, 1:]))
        t = sim.truth[:, 1:]
        d = np.array([[r.x - tt[0], r.y - tt[1], float(wrap(r.theta - tt[2]))] for r, tt in zip(rows, t)])
        N.append([di @ np.linalg.solve(r.cov, di) for di, r in zip(d, rows)])
        N2.append([di[:2] @ np.linalg.solve(r.cov[:2, :2], di[:2]) for di, r in zip(d, rows)])
        E.append(np.hypot(d[:, 0], d[:, 1]))
    return np.array(N), np.array(E), np.array(N2)


def eval_nees(quick: bool) -> bool:
    n_runs = 10 if quick else 30
    seconds = 20.0
    m = load_map("robot-at-factory-lite")
    lidar = lidar_preset("simtwo")
    N, E, N2 = _nees_runs(m, lidar, n_runs, seconds, adapt=True)
    mean_t = N.mean(axis=0)
    lo, hi = chi2_gate(0.975, 3 * n_runs) / n_runs, chi2_gate(0.025, 3 * n_runs) / n_runs
    inside = float(np.mean((mean_t >= lo) & (mean_t <= hi)))
    print(f"[nees] {n_runs} Monte-Carlo runs of {seconds:g} s (demo path, realistic odometry, simtwo): mean NEES "
          f"{N.mean():.2f} (3 = consistent); per-scan run-average inside its 95 % band [{lo:.2f}, {hi:.2f}] at "
          f"{100 * inside:.0f} % of {N.shape[1]} scans; below the band {100 * np.mean(mean_t < lo):.0f} %, "
          f"above {100 * np.mean(mean_t > hi):.0f} %")
    k = N.size
    # Wilson-Hilferty for the chi-square(3k) quantiles
    dof = 3 * k
    wh = (lambda z: dof * (1 - 2 / (9 * dof) + z * math.sqrt(2 / (9 * dof))) ** 3 / k)
    lo_all, hi_all = wh(-1.959964), wh(1.959964)
    print(f"  mean NEES over all {k} samples {N.mean():.2f}, its 95 % band if the samples were independent (they are not: "
          f"consecutive scans are correlated) "
          f"[{lo_all:.2f}, {hi_all:.2f}]; per run: " + ", ".join(f"{v:.2f}" for v in N.mean(axis=1)))
    ok = lo_all <= N.mean() <= hi_all
    print(f"  target (the Monte-Carlo average NEES inside its 95 % band): {'PASS' if ok else 'FAIL'}; "
          f"per-scan averages inside their band at {100 * inside:.0f} % of scans (nominal 95 %)")
    # the covariance as a promise: share of rows outside their own 99.9 % ellipse, with and without the
    # adaptive measurement noise, for the given noise and a sensor 3x noisier than it is said to be
    print(f"  {'case':44s} {'pos RMSE mm':>11s} {'outside 99.9 % pose':>20s} {'position':>9s} {'mean NEES':>10s}")
    worst = 0.0
    nz = lidar.noise
    noisy = lidar.with_(noise=replace(nz, constant=3 * nz.constant, proportional=3 * nz.proportional,
                                      exp_scale=3 * nz.exp_scale))
    for label, true_lidar in (("given noise", None), ("3x the given noise", noisy)):
        for adapt in (False, True):
            if (label, adapt) == ("given noise", True):
                n3, e, n2 = N, E, N2
            else:
                n3, e, n2 = _nees_runs(m, lidar, n_runs, seconds, adapt, true_lidar)
            out3, out2 = float(np.mean(n3 > 16.266)), float(np.mean(n2 > 13.816))
            if adapt:
                worst = max(worst, out3)
            print(f"  {label + (', adaptive R' if adapt else ', R as given'):44s} {1e3 * _rms(e):11.2f} "
                  f"{100 * out3:19.2f}% {100 * out2:8.2f}% {n3.mean():10.2f}")
    print(f"  target (adaptive R: <= 2 % of rows outside their 99.9 % pose ellipse): "
          f"{'PASS' if worst <= 0.02 else 'FAIL'} (worst {100 * worst:.2f} %)")
    return ok and worst <= 0.02


EVALS = {"demo": eval_demo, "hour": eval_hour, "deskew": eval_deskew, "kidnap": eval_kidnap, "nees": eval_nees}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="CI-size runs")
    ap.add_argument("--only", default=",".join(EVALS), help="comma-separated subset of " + ",".join(EVALS))
    a = ap.parse_args(argv)
    print(f"eval_tracking on {platform.machine()} {platform.processor() or ''} python {platform.python_version()}"
          f"{' (quick)' if a.quick else ''}")
    ok = True
    for name in a.only.split(","):
        name = name.strip()
        if name not in EVALS:
            ap.error(f"unknown evaluation {name!r}")
        ok &= EVALS[name](a.quick)
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
