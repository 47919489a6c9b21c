"""Beacon survey in simulated halls: found, missing, phantom, accuracy against the truth and the solver's own bound.

A rectangular hall (walls on its border) with N reflectors (cylinders, R = 4 cm, at least 1 m apart,
uniform) and C clutter cylinders whose radii differ from R by 2-8 cm; the ``hokuyo-270`` LiDAR (1081
rays of 0.25 deg, 30 m, 20 Hz) with range noise ``--sigma`` (default 1 cm); a differential-drive robot
driving random waypoints at ``--speed`` for ``--seconds`` with odometry errors (``--odometry``:
realistic = 5 mm slip per metre per wheel, wheel base 1 % and a wheel 0.3 % off; bad = 4x the slip,
wheel base 3 %, a wheel 1 %). The survey starts from the true start pose (``--initial-pose``).

Scored per run:
    found / missing     true reflectors with a surveyed beacon within 10 cm / without
    phantom             surveyed beacons with no true reflector within 10 cm (clutter kept, or a duplicate)
    RMSE                of the found beacons' positions against the truth (mm), in the map frame the
                        initial pose defines; and after the best rigid alignment (the map's shape alone)
    bound               sqrt(mean trace cov): the RMSE the solver's own covariances predict
    outside 99.9 %      share of found beacons whose truth lies outside their 99.9 % ellipse
                        ((e^T C^-1 e) > 13.82); a consistent covariance gives about 0.1 %
    localize            position RMSE of single-scan fixes (no prior, ``Localizer.localize``) at 100 random
                        static poses of the hall (``--test-poses``), on the surveyed map and on the true
                        map, over the poses both fix ``ok``; the ratio surveyed / true (target <= 1.3)
    time                the survey's wall time (front end, batch solve, marginals)

    python -m evaluations.eval_survey [--runs hall30,hall200] [--seconds 60] [--seed 0] [--odometry realistic|bad]
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from beaconloc.model.maps import Cylinder, Map, map_from_dict
from beaconloc.model.sensors import RangeNoise, lidar_preset
from beaconloc.pipeline.localizer import Localizer
from beaconloc.pipeline.survey import CHI2_2DOF_999, SurveySettings, survey
from beaconloc.sim.robot import DiffDriveRobot, OdometryErrors
from beaconloc.sim.scenarios import PathFollow, run
from beaconloc.sim.simulator import World

RADIUS = 0.04
ODOMETRY = {
    "realistic": OdometryErrors(k_left=2.5e-5, k_right=2.5e-5, radius_scale_left=1.003, wheel_base_scale=1.01),
    "bad": OdometryErrors(k_left=1e-4, k_right=1e-4, radius_scale_left=1.01, wheel_base_scale=1.03),
    "none": OdometryErrors(),
}
RUNS = {"hall30": (20.0, 12.0, 30, 10), "hall200": (42.0, 42.0, 200, 50)}


def make_hall(width: float, height: float, n_reflectors: int, n_clutter: int, seed: int):
    """(true Map with walls and field, clutter cylinders): reflectors >= 1 m apart and >= 0.3 m from the walls."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, n_reflectors, 11]))
    pts: list = []
    while len(pts) < n_reflectors:
        p = rng.uniform([0.3, 0.3], [width - 0.3, height - 0.3])
        if all(math.hypot(*(p - q)) >= 1.0 for q in pts):
            pts.append(p)
    clutter = []
    while len(clutter) < n_clutter:
        p = rng.uniform([0.5, 0.5], [width - 0.5, height - 0.5])
        r = RADIUS + rng.choice([-1, 1]) * rng.uniform(0.02, 0.08)
        if r < 0.015:
            continue
        if all(math.hypot(*(p - q)) >= 0.8 for q in pts) and all(math.hypot(p[0] - c.x, p[1] - c.y) >= 0.8
                                                               for c in clutter):
            clutter.append(Cylinder(float(p[0]), float(p[1]), float(r)))
    w, h = width, height
    m = map_from_dict({"name": f"hall-{n_reflectors}",
                       "beacons": [{"id": i + 1, "x": float(x), "y": float(y), "radius": RADIUS}
                                   for i, (x, y) in enumerate(pts)],
                       "field": {"x_min": 0.0, "x_max": w, "y_min": 0.0, "y_max": h},
                       "walls": [[0, 0, w, 0], [w, 0, w, h], [w, h, 0, h], [0, h, 0, 0]]})
    return m, clutter


def _clear(p, q, obstacles, margin: float) -> bool:
    """Segment p-q at least ``margin`` from every obstacle centre (n, 2) (radius included in margin)."""
    d = q - p
    L2 = float(d @ d)
    t = np.clip(((obstacles - p) @ d) / max(L2, 1e-12), 0, 1)
    close = p + t[:, None] * d
    return bool(np.all(np.hypot(*(obstacles - close).T) >= margin))


def waypoints(m: Map, clutter, n: int, seed: int, margin: float = 0.5) -> np.ndarray:
    """A closed tour of ``n`` random waypoints 1 m inside the walls whose legs pass ``margin`` from every object."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 5]))
    x0, x1, y0, y1 = m.field.bounds
    obst = np.vstack([m.beacon_xy, np.array([[c.x, c.y] for c in clutter]).reshape(-1, 2)])
    pts = []
    tries = 0
    while len(pts) < n and tries < 100000:
        tries += 1
        p = rng.uniform([x0 + 1, y0 + 1], [x1 - 1, y1 - 1])
        if np.hypot(*(obst - p).T).min() < margin:
            continue
        if pts and (math.hypot(*(p - pts[-1])) < 2.0 or not _clear(pts[-1], p, obst, margin)):
            continue
        if len(pts) == n - 1 and not _clear(p, pts[0], obst, margin):
            continue
        pts.append(p)
    return np.array(pts)


#: m: the rows of a survey route are at most this far apart (a 4 cm reflector is detected to ~9 m)
ROW_SPACING = 12.0


def survey_route(m: Map, clutter, seed: int, margin: float = 0.5, step: float = 3.0, jitter: float = 0.75) -> np.ndarray:
    """A closed survey route that covers the hall, as an integrator drives one: ceil(height / ROW_SPACING)
    rows along the hall's x axis, driven back and forth (boustrophedon; a single row out and back), a
    waypoint every ``step`` m jittered by up to ``jitter`` m (random per seed; more where an object blocks
    the way), every leg ``margin`` from every object."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 7]))
    x0, x1, y0, y1 = m.field.bounds
    obst = np.vstack([m.beacon_xy, np.array([[c.x, c.y] for c in clutter]).reshape(-1, 2)])
    n_rows = max(1, math.ceil((y1 - y0) / ROW_SPACING))
    ys = y0 + (np.arange(n_rows) + 0.5) * (y1 - y0) / n_rows
    xs = np.linspace(x0 + 1.5, x1 - 1.5, max(2, int(round((x1 - x0 - 3.0) / step)) + 1))
    rows = [(y, xs if i % 2 == 0 else xs[::-1]) for i, y in enumerate(ys)]
    if n_rows == 1:
        rows.append((ys[0], xs[::-1][1:-1]))
    pts: list = []
    for y, row in rows:
        for x in row:
            for attempt in range(3000):     # the jitter grows when an object blocks the way
                p = np.array([x, y]) + rng.uniform(-1, 1, 2) * jitter * (1 + attempt / 300)
                p = np.clip(p, [x0 + 1, y0 + 1], [x1 - 1, y1 - 1])
                if np.hypot(*(obst - p).T).min() >= margin and (not pts or _clear(pts[-1], p, obst, margin)):
                    pts.append(p)
                    break
    return np.array(pts)


def drive(m: Map, clutter, seconds: float, seed: int, odometry: str, sigma: float, speed: float = 0.5,
          scan_period: float | None = None):
    lidar = lidar_preset("hokuyo-270").with_(noise=RangeNoise(constant=sigma))
    if scan_period is not None:
        lidar = lidar.with_(scan_period=scan_period)
    world = World.from_map(m, include_walls=True, clutter=clutter)
    path = PathFollow(survey_route(m, clutter, seed), closed=True, speed=speed, lookahead=0.3)
    robot = DiffDriveRobot(errors=ODOMETRY[odometry])
    sim = run(world, lidar, robot, path, seconds=seconds, seed=seed, odom_rate=50.0)
    return sim, lidar


def match(result, truth: Map, tol: float = 0.1):
    """Greedy nearest matching of surveyed beacons to true ones within ``tol``: list of (surveyed, true index)."""
    txy = truth.beacon_xy
    pairs, used = [], set()
    cand = []
    for b in result.beacons:
        d = np.hypot(txy[:, 0] - b.x, txy[:, 1] - b.y)
        for i in np.nonzero(d < tol)[0]:
            cand.append((float(d[i]), b, int(i)))
    cand.sort(key=lambda t: t[0])
    taken = set()
    for d, b, i in cand:
        if i in used or id(b) in taken:
            continue
        used.add(i)
        taken.add(id(b))
        pairs.append((b, i))
    return pairs


def rigid_align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a (n, 2) moved by the rigid motion that best fits it onto b (2-D Kabsch)."""
    ca, cb = a.mean(0), b.mean(0)
    A, B = a - ca, b - cb
    th = math.atan2(float(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0])), float(np.sum(A * B)))
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return A @ R.T + cb


def score(result, truth: Map) -> dict:
    pairs = match(result, truth)
    found = len(pairs)
    err = np.array([[b.x - truth.beacons[i].x, b.y - truth.beacons[i].y] for b, i in pairs]).reshape(-1, 2)
    cov = np.array([b.cov for b, _ in pairs]).reshape(-1, 2, 2)
    nees = np.einsum("ij,ij->i", err, np.linalg.solve(cov, err[..., None])[..., 0]) if found else np.zeros(0)
    est = np.array([[b.x, b.y] for b, _ in pairs]).reshape(-1, 2)
    tru = np.array([[truth.beacons[i].x, truth.beacons[i].y] for _, i in pairs]).reshape(-1, 2)
    shape = rigid_align(est, tru) - tru if found >= 2 else err
    return dict(true=len(truth.beacons), surveyed=len(result.beacons), found=found,
                missing=len(truth.beacons) - found, phantom=len(result.beacons) - found,
                rmse_mm=1e3 * float(np.sqrt(np.mean(np.sum(err ** 2, 1)))) if found else math.nan,
                max_mm=1e3 * float(np.max(np.hypot(*err.T))) if found else math.nan,
                shape_rmse_mm=1e3 * float(np.sqrt(np.mean(np.sum(shape ** 2, 1)))) if found else math.nan,
                bound_mm=1e3 * float(np.sqrt(np.mean(cov[:, 0, 0] + cov[:, 1, 1]))) if found else math.nan,
                outside_999=float(np.mean(nees > CHI2_2DOF_999)) if found else math.nan,
                mean_nees=float(np.mean(nees)) if found else math.nan,
                rejected=len(result.rejected))


def rigid_fit(a: np.ndarray, b: np.ndarray):
    """(R (2, 2), t (2,)): the rigid motion x -> R x + t that best fits points a (n, 2) onto b (2-D Kabsch)."""
    ca, cb = a.mean(0), b.mean(0)
    A, B = a - ca, b - cb
    th = math.atan2(float(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0])), float(np.sum(A * B)))
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    return R, cb - R @ ca


def surveyed_map(result, truth: Map, align: bool = False) -> Map:
    """The survey's beacons as a Map with the true map's field; ``align``: moved by the rigid motion
    that best fits the found beacons onto their true positions (the map's frame offset removed, its
    shape kept: what ``localize`` sees when the map frame is defined by the surveyed beacons)."""
    xy = np.array([[b.x, b.y] for b in result.beacons]).reshape(-1, 2)
    pairs = match(result, truth)
    if align and len(pairs) >= 2:
        R, t = rigid_fit(np.array([[b.x, b.y] for b, _ in pairs]),
                         np.array([[truth.beacons[i].x, truth.beacons[i].y] for _, i in pairs]))
        xy = xy @ R.T + t
    x0, x1, y0, y1 = truth.field.bounds
    return map_from_dict({"name": "surveyed",
                          "beacons": [{"id": b.id, "x": float(p[0]), "y": float(p[1]), "radius": b.radius}
                                      for b, p in zip(result.beacons, xy)],
                          "field": {"x_min": x0, "x_max": x1, "y_min": y0, "y_max": y1}})


def localize_compare(truth: Map, clutter, maps: dict, lidar, n_poses: int, seed: int) -> dict:
    """Single-scan fixes at random static poses on the true map and each of ``maps`` (name -> Map;
    module docstring): ``loc_<name>_mm`` over the poses every map fixes ``ok``, ``loc_<name>_ratio``."""
    world = World.from_map(truth, include_walls=True, clutter=clutter)
    rng = np.random.default_rng(np.random.SeedSequence([seed, 99]))
    x0, x1, y0, y1 = truth.field.bounds
    obst = np.vstack([truth.beacon_xy, np.array([[c.x, c.y] for c in clutter]).reshape(-1, 2)])
    poses = []
    while len(poses) < n_poses:
        p = np.array([rng.uniform(x0 + 0.5, x1 - 0.5), rng.uniform(y0 + 0.5, y1 - 0.5), rng.uniform(-math.pi, math.pi)])
        if np.hypot(*(obst - p[:2]).T).min() > 0.4:
            poses.append(p)
    from beaconloc.sim.simulator import simulate_scan
    scans = [simulate_scan(world, lidar, p, rng=rng)[0] for p in poses]
    out = {}
    errs = {}
    for name, m in [("true", truth)] + list(maps.items()):
        loc = Localizer(m, lidar)
        e = []
        for s, p in zip(scans, poses):
            f = loc.localize(s)
            e.append(math.hypot(f.pose[0] - p[0], f.pose[1] - p[1]) if f.status == "ok" else math.nan)
        errs[name] = np.array(e)
    both = np.all([np.isfinite(e) for e in errs.values()], axis=0)
    for name in errs:
        out[f"loc_{name}_ok"] = int(np.isfinite(errs[name]).sum())
        out[f"loc_{name}_mm"] = 1e3 * float(np.sqrt(np.mean(errs[name][both] ** 2))) if both.any() else math.nan
    for name in maps:
        out[f"loc_{name}_ratio"] = out[f"loc_{name}_mm"] / out["loc_true_mm"] if both.any() else math.nan
    return out


def run_case(name: str, seconds: float, seed: int, odometry: str, sigma: float, test_poses: int,
             speed: float = 0.5, scan_period: float | None = None, settings: SurveySettings | None = None) -> dict:
    w, h, n, c = RUNS[name]
    truth, clutter = make_hall(w, h, n, c, seed)
    t0 = time.perf_counter()
    sim, lidar = drive(truth, clutter, seconds, seed, odometry, sigma, speed, scan_period)
    t_sim = time.perf_counter() - t0
    od = sim.odometry
    odom = np.column_stack([od[:, 0], od[:, 3:8]])
    k, b = ODOMETRY[odometry].k_left, DiffDriveRobot().params.wheel_base
    # the odometry noise model told the simulated robot's slip (per wheel k: along k d / 2, heading 2 k d / b^2)
    st = settings or SurveySettings(radius=RADIUS, odom_slip=max(k / 2, 1e-6), odom_turn_slip=max(2 * k / b ** 2, 1e-6))
    res = survey(sim.scans, odom, lidar, st, initial_pose=sim.truth[0, 1:])
    out = dict(case=name, seconds=seconds, odometry=odometry, scans=len(sim.scans), sim_s=t_sim, **score(res, truth))
    out.update({k: res.stats[k] for k in ("seconds", "seconds_front_end", "seconds_solve", "seconds_marginals",
                                          "factors", "key_scans", "rounds", "candidates")})
    traj_err = res.poses[:, 1:3] - sim.truth[:, 1:3]
    out["trajectory_rmse_mm"] = 1e3 * float(np.sqrt(np.nanmean(np.sum(traj_err ** 2, 1))))
    if test_poses:
        out.update(localize_compare(truth, clutter, {"surveyed": surveyed_map(res, truth),
                                                     "aligned": surveyed_map(res, truth, align=True)},
                                    lidar, test_poses, seed))
    out["_result"] = res
    out["_truth"] = truth
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="hall30,hall200")
    ap.add_argument("--seconds", default="60,600", help="drive length per run (comma list, one per run)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--odometry", default="realistic", choices=sorted(ODOMETRY))
    ap.add_argument("--sigma", type=float, default=0.01)
    ap.add_argument("--speed", type=float, default=0.5)
    ap.add_argument("--test-poses", type=int, default=100)
    a = ap.parse_args(argv)
    names = a.runs.split(",")
    secs = [float(s) for s in a.seconds.split(",")]
    secs = secs + [secs[-1]] * (len(names) - len(secs))
    fail = 0
    for name, s in zip(names, secs):
        r = run_case(name, s, a.seed, a.odometry, a.sigma, a.test_poses, a.speed)
        print(f"{name}: {r['scans']} scans over {s:g} s, odometry {a.odometry}: found {r['found']}/{r['true']}, "
              f"missing {r['missing']}, phantom {r['phantom']} (rejected candidates {r['rejected']})")
        print(f"  beacon RMSE {r['rmse_mm']:.2f} mm (max {r['max_mm']:.2f}; shape after rigid alignment "
              f"{r['shape_rmse_mm']:.2f}), solver bound {r['bound_mm']:.2f} mm, truth outside 99.9 % ellipse "
              f"{100 * r['outside_999']:.1f} % (mean NEES {r['mean_nees']:.2f}, 2 expected)")
        print(f"  trajectory RMSE {r['trajectory_rmse_mm']:.2f} mm; survey {r['seconds']:.1f} s (front end "
              f"{r['seconds_front_end']:.1f}, solve {r['seconds_solve']:.1f}, marginals {r['seconds_marginals']:.1f}; "
              f"{r['factors']} factors, {r['key_scans']} poses, {r['rounds']} rounds); simulation {r['sim_s']:.1f} s")
        if "loc_ratio" in r:
            print(f"  localize ({a.test_poses} static poses, no prior): true map {r['loc_true_mm']:.2f} mm "
                  f"({r['loc_true_ok']} ok), surveyed map {r['loc_surveyed_mm']:.2f} mm ({r['loc_surveyed_ok']} ok): "
                  f"ratio {r['loc_ratio']:.2f}")
        fail |= int(r["missing"] > 0 or r["phantom"] > 0)
    return fail


if __name__ == "__main__":
    raise SystemExit(main())
