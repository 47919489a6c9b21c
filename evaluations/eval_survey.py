"""Beacon survey in simulated halls: found, missing, phantom, accuracy against the truth and the solver's own bound.

A rectangular hall (walls on its border) with N reflectors (cylinders, R = 4 cm, at least 1 m apart,
uniform) and C clutter cylinders whose radii differ from R by 2-8 cm; the ``hokuyo-270`` LiDAR (1081
rays of 0.25 deg, 30 m, 20 Hz) with range noise ``--sigma`` (default 1 cm); reflectors bright
(intensity ~9000), everything else dull (~800); a differential-drive robot driving a covering survey
route (``survey_route``: rows <= 12 m apart along the hall, jittered per seed) at ``--speed`` for
``--seconds`` (after ``--standstill`` s standing at the start pose, scans averaged into the frame; 0: the
robot starts moving at the first scan) with odometry errors (``--odometry``: realistic = 5 mm slip per metre per wheel, wheel
base 1 % and a wheel 0.3 % off; bad = 4x the slip, wheel base 3 %, a wheel 1 %; none). The survey is
run as ``beaconloc survey`` runs it: the intensity gate learned from the first scans, the frame fixed
by the true start pose (``--initial-pose``), the odometry noise told the simulated slip.

Scored per run:
    found / missing     true reflectors with a surveyed beacon within 10 cm / without
    phantom             surveyed beacons with no true reflector within 10 cm (clutter kept, or a duplicate)
    RMSE                of the found beacons' positions against the truth (mm), in the map frame the
                        initial pose defines (absolute); shape: after the best rigid alignment of the
                        surveyed beacons onto the true ones (the map's shape alone; what localize sees)
    bound               sqrt(mean trace cov): the RMSE the solver's own covariances predict (absolute:
                        they include the frame's uncertainty)
    outside 99.9 %      share of found beacons whose truth lies outside their 99.9 % ellipse
                        ((e^T C^-1 e) > 13.82), absolute; a consistent covariance gives about 0.1 % (the
                        beacons of one run share the frame's error: the share is pooled over seeds)
    localize            position RMSE of single-scan fixes (no prior, ``Localizer.localize``) at 100 random
                        static poses of the hall (``--test-poses``) on the true map and on the surveyed
                        map moved by the same rigid alignment (the frame's offset removed: a site's map
                        frame is the surveyed one), over the poses all maps fix ``ok``; the ratio
                        surveyed / true (target <= 1.3); also on the unaligned map
    time                the survey's wall time (front end, batch solve, marginals)

Seeds: ``--seeds`` (default 0, the one tuned on) and ``--held-out`` (default 1-5 for hall30, 1-2 for
hall200: never looked at while tuning), reported separately.

    python -m evaluations.eval_survey [--runs hall30,hall200] [--seconds 60,600] [--seeds 0] [--held-out 1,2,3,4,5]
                                      [--odometry realistic|bad|none] [--standstill 3,0]
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from beaconloc.model.maps import Cylinder, Map, map_from_dict
from beaconloc.model.sensors import RangeNoise, lidar_preset
from beaconloc.pipeline.intensity import estimate_intensity_gate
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
          scan_period: float | None = None, standstill: float = 0.0):
    """The survey drive: ``standstill`` s at the start pose (wheels at rest), then ``seconds`` of the route."""
    lidar = lidar_preset("hokuyo-270").with_(noise=RangeNoise(constant=sigma))
    if scan_period is not None:
        lidar = lidar.with_(scan_period=scan_period)
    world = World.from_map(m, include_walls=True, clutter=clutter)
    path = PathFollow(survey_route(m, clutter, seed), closed=True, speed=speed, lookahead=0.3, pause=standstill)
    robot = DiffDriveRobot(errors=ODOMETRY[odometry])
    sim = run(world, lidar, robot, path, seconds=standstill + seconds, seed=seed, odom_rate=50.0)
    return sim, lidar


def _greedy(xy: np.ndarray, txy: np.ndarray, tol: float) -> list:
    """Greedy nearest pairs (surveyed index, true index) of points xy (n, 2) and txy (m, 2) within ``tol``."""
    d = np.hypot(xy[:, None, 0] - txy[None, :, 0], xy[:, None, 1] - txy[None, :, 1])
    pairs, used_a, used_b = [], set(), set()
    for flat in np.argsort(d, axis=None):
        a, i = divmod(int(flat), d.shape[1])
        if d[a, i] >= tol:
            break
        if a in used_a or i in used_b:
            continue
        used_a.add(a)
        used_b.add(i)
        pairs.append((a, i))
    return pairs


def match(result, truth: Map, tol: float = 0.1, coarse: float = 0.5):
    """Surveyed beacons paired with true ones: list of (surveyed, true index). The map frame's own error
    (its offset, growing with the distance from the start) is removed first: coarse pairs within
    ``coarse`` fix the best rigid alignment, then pairs within ``tol`` after it (reflectors stand >= 1 m
    apart, so the coarse pairs are unambiguous)."""
    txy = truth.beacon_xy
    xy = np.array([[b.x, b.y] for b in result.beacons]).reshape(-1, 2)
    if not len(xy):
        return []
    pairs = _greedy(xy, txy, coarse)
    for _ in range(2):
        if len(pairs) < 3:
            break
        R, t = rigid_fit(xy[[a for a, _ in pairs]], txy[[i for _, i in pairs]])
        pairs = _greedy(xy @ R.T + t, txy, tol)
    return [(result.beacons[a], i) for a, i in pairs]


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
                rejected=len(result.rejected), _err=err, _shape=shape, _nees=nees)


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
             speed: float = 0.5, scan_period: float | None = None, settings: SurveySettings | None = None,
             standstill: float = 0.0) -> dict:
    w, h, n, c = RUNS[name]
    truth, clutter = make_hall(w, h, n, c, seed)
    t0 = time.perf_counter()
    sim, lidar = drive(truth, clutter, seconds, seed, odometry, sigma, speed, scan_period, standstill)
    t_sim = time.perf_counter() - t0
    od = sim.odometry
    odom = np.column_stack([od[:, 0], od[:, 3:8]])
    k, b = ODOMETRY[odometry].k_left, DiffDriveRobot().params.wheel_base
    # the odometry noise model told the simulated robot's slip (per wheel k: along k d / 2, heading 2 k d / b^2)
    gate = estimate_intensity_gate(sim.scans)       # as the CLI: the gate learned from the first scans
    st = settings or SurveySettings(radius=RADIUS, min_intensity=float(gate.min_intensity or 0.0),
                                    odom_slip=max(k / 2, 1e-6), odom_turn_slip=max(2 * k / b ** 2, 1e-6))
    res = survey(sim.scans, odom, lidar, st, initial_pose=sim.truth[0, 1:])
    out = dict(case=name, seconds=seconds, standstill=standstill, odometry=odometry, scans=len(sim.scans), sim_s=t_sim, **score(res, truth))
    out.update({k: res.stats[k] for k in ("seconds", "seconds_front_end", "seconds_solve", "seconds_marginals",
                                          "factors", "key_scans", "rounds", "candidates",
                                          "standstill_scans")})
    traj_err = res.poses[:, 1:3] - sim.truth[:, 1:3]
    out["trajectory_rmse_mm"] = 1e3 * float(np.sqrt(np.nanmean(np.sum(traj_err ** 2, 1))))
    if test_poses:
        out.update(localize_compare(truth, clutter, {"surveyed": surveyed_map(res, truth),
                                                     "aligned": surveyed_map(res, truth, align=True)},
                                    lidar, test_poses, seed))
    out["_result"] = res
    out["_truth"] = truth
    return out


HELD_OUT = {"hall30": "1,2,3,4,5", "hall200": "1,2"}

_ROW = ("{case:8s} {seed:>4} {found:>4}/{true:<4} {missing:>4} {phantom:>4} {rmse_mm:8.2f} {shape_rmse_mm:7.2f} "
        "{bound_mm:7.2f} {outside:>7} {loc_true_mm:7.2f} {loc_aligned_mm:7.2f} {loc_aligned_ratio:6.2f} "
        "{loc_surveyed_ratio:7.2f} {seconds:6.1f}")
_HEAD = ("case     seed found/N miss phan  RMSE mm shape mm bound mm out99.9 loc true loc surv  ratio "
         "unalign  time s")


def _summary(rows: list) -> dict:
    """Pooled over runs: found/true, phantoms, RMSE over all found beacons, share outside, median ratio."""
    err = np.concatenate([r["_err"] for r in rows])
    shape = np.concatenate([r["_shape"] for r in rows])
    nees = np.concatenate([r["_nees"] for r in rows])
    return dict(found=sum(r["found"] for r in rows), true=sum(r["true"] for r in rows),
                missing=sum(r["missing"] for r in rows), phantom=sum(r["phantom"] for r in rows),
                rmse_mm=1e3 * float(np.sqrt(np.mean(np.sum(err ** 2, 1)))),
                shape_rmse_mm=1e3 * float(np.sqrt(np.mean(np.sum(shape ** 2, 1)))),
                bound_mm=float(np.sqrt(np.mean([r["bound_mm"] ** 2 for r in rows]))),
                outside=f"{int(np.sum(nees > CHI2_2DOF_999))}/{len(nees)}",
                loc_true_mm=float(np.median([r.get("loc_true_mm", math.nan) for r in rows])),
                loc_aligned_mm=float(np.median([r.get("loc_aligned_mm", math.nan) for r in rows])),
                loc_aligned_ratio=float(np.median([r.get("loc_aligned_ratio", math.nan) for r in rows])),
                loc_surveyed_ratio=float(np.median([r.get("loc_surveyed_ratio", math.nan) for r in rows])),
                seconds=float(np.max([r["seconds"] for r in rows])))


def _fmt(case, seed, r: dict) -> str:
    v = {k: r.get(k, math.nan) for k in ("found", "true", "missing", "phantom", "rmse_mm", "shape_rmse_mm",
                                          "bound_mm", "loc_true_mm", "loc_aligned_mm", "loc_aligned_ratio",
                                          "loc_surveyed_ratio", "seconds")}
    out = r["outside"] if "outside" in r else f"{int(np.sum(r['_nees'] > CHI2_2DOF_999))}/{len(r['_nees'])}"
    return _ROW.format(case=case, seed=seed, outside=out, **v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default="hall30,hall200")
    ap.add_argument("--seconds", default="60,600", help="drive length per run (comma list, one per run)")
    ap.add_argument("--seeds", default="0", help="seeds tuned on (comma list)")
    ap.add_argument("--held-out", default=None, help="held-out seeds (comma list; default per run: "
                                                     + ", ".join(f"{k} {v}" for k, v in HELD_OUT.items()) + ")")
    ap.add_argument("--odometry", default="realistic", choices=sorted(ODOMETRY))
    ap.add_argument("--sigma", type=float, default=0.01)
    ap.add_argument("--speed", type=float, default=0.5)
    ap.add_argument("--test-poses", type=int, default=100)
    ap.add_argument("--standstill", default="3,0", help="seconds standing still at the start pose before the "
                                                       "drive (comma list: one row set each; 0 = a moving start)")
    a = ap.parse_args(argv)
    names = a.runs.split(",")
    secs = [float(s) for s in a.seconds.split(",")]
    secs = secs + [secs[-1]] * (len(names) - len(secs))
    fail = 0
    print(f"odometry {a.odometry}, LiDAR sigma {1e3 * a.sigma:g} mm, speed {a.speed:g} m/s")
    print(_HEAD)
    for name, s in zip(names, secs):
        for still in [float(x) for x in a.standstill.split(",") if x.strip()]:
            start = f"{still:g} s standstill" if still > 0 else "moving start"
            for label, seeds in (("tuned", a.seeds), ("held-out", a.held_out or HELD_OUT.get(name, ""))):
                rows = []
                for seed in [int(x) for x in seeds.split(",") if x.strip()]:
                    r = run_case(name, s, seed, a.odometry, a.sigma, a.test_poses, a.speed, standstill=still)
                    rows.append(r)
                    print(_fmt(name, seed, r) + f"   {start}", flush=True)
                    fail |= int(r["missing"] > 0 or r["phantom"] > 0)
                if len(rows) > 1:
                    print(_fmt(name, label[:4], _summary(rows)) + f"   <- {label} seeds pooled ({start}, {s:g} s drives)")
    return fail


if __name__ == "__main__":
    raise SystemExit(main())
