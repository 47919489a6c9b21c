"""Evaluation on the real Skoltech Eurobot 2018 Hokuyo recording (no ground truth: consistency checks).

    python -m bench.eval_skoltech --out out/skoltech [--data DIR] [--min-intensity I]
                                  [--range-sigma S] [--scan-period 0.1]

DIR (default: ``shared/data/skoltech-eurobot-2018`` beside the repository or above it) holds
``laser_scans1.npy`` and ``odom_coords1.npy`` (README there; never copied into the repository).
Prints a table and writes ``frames.csv`` and figures to ``--out``:

- beacons found per frame, with intensity gating and geometry only (no intensities, as on a cheap LiDAR);
  the gate is learned from the first 20 frames as ``localize`` does with no flag
  (:func:`beaconloc.pipeline.intensity.estimate_intensity_gate`) unless ``--min-intensity`` is given;
- fit residuals: per-ray range residuals ``e_k = z_k - rho_k(c)`` of the fitted circles over the
  still frames, and the range noise they imply, ``sigma_hat = sqrt(sum e_k^2 / sum (n - 2))``;
- the pose T_map_base over the still frames 0-44 (mean and standard deviation);
- the spin (frames 45-99): the base positions' mean and standard deviation, and a circle fitted to
  the laser's positions (its centre is the spin centre, its radius the laser's distance from it);
- the heading rate (deg per frame) against the wheel odometry's;
- the orange/green symmetry: the statuses on each side's map and on the group ``eurobot-2018``, and
  the largest distance of the green fix from the orange fix's 180-degree twin;
- scan skew: the spin re-solved with deskewed detections for several frame periods (10 Hz vs 20 Hz);
- the EKF tracker (when installed) with the wheel odometry (default and data-estimated error share)
  and without it.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from beaconloc.io.skoltech import (
    DEFAULT_FRAME_PERIOD,
    DEFAULT_REVOLUTION_PERIOD,
    RANGE_SIGMA,
    load_skoltech,
)
from beaconloc.io.sources import lidar_for
from beaconloc.pipeline.intensity import LEARN_SCANS, estimate_intensity_gate
from beaconloc.model.maps import load_map
from beaconloc.model.sensors import RangeNoise
from beaconloc.pipeline.localizer import Localizer, LocalizerSettings
from beaconloc.pipeline.sides import MAP_GROUPS, MapGroupLocalizer

T_BASE_LASER = (0.0, 0.06, math.pi / 2)
STILL = slice(0, 45)
SPIN = slice(45, 100)


def find_data(explicit: str | None = None) -> Path | None:
    """The data folder: ``explicit``, else ``shared/data/skoltech-eurobot-2018`` in an ancestor of
    this file's repository (``../shared/data`` in CI, ``/work/shared/data`` in the work tree)."""
    if explicit:
        p = Path(explicit)
        return p if (p / "laser_scans1.npy").is_file() else None
    here = Path(__file__).resolve().parent.parent
    for anc in [here, *here.parents]:
        p = anc / "shared" / "data" / "skoltech-eurobot-2018"
        if (p / "laser_scans1.npy").is_file():
            return p
    return None


def ray_residuals(scan, det, k: int, radius: float, min_ray_intensity: float) -> np.ndarray:
    """Range residuals z - rho(c) (m) of detection k's rays (the rays the detector used)."""
    a = scan.angles()
    z = scan.normalized_ranges()
    idx = np.arange(int(det.first_ray[k]), int(det.last_ray[k]) + 1)
    z = z[idx]
    keep = np.isfinite(z)
    if min_ray_intensity > 0:
        keep &= scan.intensities[idx] >= min_ray_intensity
    u = np.stack([np.cos(a[idx]), np.sin(a[idx])], 1)[keep]
    z = z[keep]
    c = np.array([det.x[k], det.y[k]])
    p = u @ c
    disc = p * p - c @ c + radius * radius
    rho = np.where(disc > 0, p - np.sqrt(np.maximum(disc, 0)), p)
    return z - rho


def circle_fit(xy: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kasa) circle fit: centre (2,), radius."""
    A = np.column_stack([2 * xy, np.ones(len(xy))])
    b = (xy ** 2).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    c = sol[:2]
    return c, float(math.sqrt(max(sol[2] + c @ c, 0.0)))


def laser_xy(poses: np.ndarray) -> np.ndarray:
    mx, my, _ = T_BASE_LASER
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.column_stack([poses[:, 0] + c * mx - s * my, poses[:, 1] + s * mx + c * my])


def deskewed_poses(fixes, scans, beacon_map, frame_period: float, revolution_period: float) -> np.ndarray:
    """Re-solve each fix after deskewing its detections (scan skew model).

    The Hokuyo's beam i is measured ``t_i = i * revolution_period * 0.25 deg / 360 deg`` after the
    scan's first beam; with the body turning at ``omega_k = wrap(theta_{k+1} - theta_{k-1}) / (2 T)``
    (T = ``frame_period``, theta from the fixes themselves; one-sided at the ends, v = 0: the robot
    spins in place) each detection is moved into the laser frame at the stamp
    (:func:`beaconloc.pipeline.deskew.deskew_observations`) and the pose re-solved on the same association.
    Returns (N, 3) poses (NaN where the fix had none)."""
    from beaconloc.pipeline.deskew import deskew_observations
    from beaconloc.pipeline.solvers import solve_pose

    n = len(fixes)
    th = np.array([f.pose[2] for f in fixes])
    has = np.array([f.has_pose for f in fixes])
    out = np.full((n, 3), np.nan)
    dt_ray = revolution_period * scans[0].angle_increment / (2 * math.pi)
    for k, f in enumerate(fixes):
        if not has[k]:
            continue
        lo = k - 1 if k > 0 and has[k - 1] else k
        hi = k + 1 if k + 1 < n and has[k + 1] else k
        omega = 0.0 if hi == lo else math.remainder(th[hi] - th[lo], 2 * math.pi) / ((hi - lo) * frame_period)
        d = f.detections
        used = f.beacon_of_detection >= 0
        obs = np.column_stack([d.range, d.bearing, d.cov[:, 0, 0], d.cov[:, 0, 1], d.cov[:, 1, 1]])[used]
        ray = np.round((d.bearing[used] - scans[k].angle_min) / scans[k].angle_increment)
        moved, _ = deskew_observations(obs, T_BASE_LASER, times=ray * dt_ray, v=0.0, omega=omega)
        b = beacon_map.beacon_xy[f.beacon_of_detection[used]]
        cov = np.stack([np.column_stack([moved[:, 2], moved[:, 3]]), np.column_stack([moved[:, 3], moved[:, 4]])], 1)
        r = solve_pose(moved[:, 0], moved[:, 1], cov, b, T_BASE_LASER, initial=f.pose)
        if r.ok:
            out[k] = r.pose
    return out


def run_sequence(loc: Localizer, scans) -> list:
    return list(loc.localize_sequence(scans))


def still_consistency(poses, covs, status) -> dict:
    """The covariance as a promise on the still frames 0-44, whose pose is constant but unknown: their
    mean is the truth. Over the ``ok`` rows among them: the share outside their own 99.9 % ellipse, pose
    (3 dof, e^T P^-1 e > 16.27) and position (2 dof, > 13.82), the mean pose NEES, and the position
    RMSE about the mean (mm). (The mean's own error, 1/sqrt(n) of the spread, is neglected.)"""
    P = np.asarray(poses, float)[STILL]
    C = np.asarray(covs, float)[STILL]
    ok = (np.asarray(status)[STILL] == "ok") & np.all(np.isfinite(P), axis=1)
    P, C = P[ok], C[ok]
    if len(P) < 2:
        return dict(n=int(len(P)), out_pose=math.nan, out_position=math.nan, nees=math.nan, rmse_mm=math.nan)
    th = np.unwrap(P[:, 2])
    e = np.column_stack([P[:, 0] - P[:, 0].mean(), P[:, 1] - P[:, 1].mean(), th - th.mean()])
    q3 = np.einsum("ki,ki->k", e, np.linalg.solve(C, e[..., None])[..., 0])
    q2 = np.einsum("ki,ki->k", e[:, :2], np.linalg.solve(C[:, :2, :2], e[:, :2, None])[..., 0])
    return dict(n=int(len(P)), out_pose=float(np.mean(q3 > 16.266)), out_position=float(np.mean(q2 > 13.816)),
                nees=float(np.mean(q3)), rmse_mm=float(1e3 * np.sqrt(np.mean(e[:, 0] ** 2 + e[:, 1] ** 2))))


def format_consistency(label: str, c: dict) -> str:
    return (f"  {label:52s} {c['n']:3d} ok, position RMSE {c['rmse_mm']:.2f} mm, outside 99.9 %: pose "
            f"{100 * c['out_pose']:.1f} %, position {100 * c['out_position']:.1f} %; mean NEES {c['nees']:.2f}")


def arrays(fixes) -> dict:
    return dict(pose=np.array([f.pose for f in fixes]), status=np.array([f.status for f in fixes]),
                n_beacons=np.array([f.n_beacons for f in fixes]), n_det=np.array([f.n_detections for f in fixes]),
                n_hyp=np.array([f.n_hypotheses for f in fixes]))


def evaluate(data: Path, min_intensity: float | None = None, range_sigma: float | None = None,
             scan_period: float = DEFAULT_FRAME_PERIOD) -> dict:
    """``min_intensity`` None: the gate learned from the first frames, as ``localize`` with no flag."""
    rec = load_skoltech(data / "laser_scans1.npy", frame_period=scan_period)
    scans = rec.scans
    gate_source = "--min-intensity"
    if min_intensity is None:
        min_intensity, gate_source = estimate_intensity_gate(iter(scans), LEARN_SCANS).min_intensity, "auto"
    orange = load_map("eurobot-2018-orange")
    radius = float(orange.beacon_radii[0])
    model = lidar_for(scans[0], T_BASE_LASER, range_sigma, source_noise=RangeNoise(constant=RANGE_SIGMA))
    res: dict = {"n_frames": len(scans), "lidar_noise": model.noise, "min_intensity": min_intensity,
                 "gate_source": gate_source}

    loc_i = Localizer(orange, model, LocalizerSettings(range_sigma=range_sigma, min_intensity=min_intensity))
    loc_g = Localizer(orange, model, LocalizerSettings(range_sigma=range_sigma))
    fi, fg = run_sequence(loc_i, scans), run_sequence(loc_g, scans)
    A, G = arrays(fi), arrays(fg)
    res["intensity"], res["geometry"] = A, G
    res["fixes_intensity"] = fi

    # Residuals of the associated detections (intensity run), per beacon id, still frames.
    per_beacon: dict = {}
    all_e, dof = [], 0
    for k in range(STILL.start, STILL.stop):
        f = fi[k]
        if not f.has_pose:
            continue
        for j, b in enumerate(f.beacon_of_detection):
            if b < 0:
                continue
            e = ray_residuals(scans[k], f.detections, j, radius, loc_i.detector_config.min_ray_intensity)
            per_beacon.setdefault(int(orange.beacon_ids[b]), []).append(e)
            all_e.append(e)
            dof += max(e.size - 2, 1)
    # Distances between the beacon centres seen in one scan (every frame), against the map's.
    pairs: dict = {}
    for f in fi:
        used = np.flatnonzero(f.beacon_of_detection >= 0) if f.has_pose else []
        d = f.detections
        for i in range(len(used)):
            for j in range(i + 1, len(used)):
                a_, b_ = used[i], used[j]
                ids = tuple(sorted(int(orange.beacon_ids[f.beacon_of_detection[q]]) for q in (a_, b_)))
                mp = float(np.linalg.norm(np.subtract(*orange.beacon_xy[f.beacon_of_detection[[a_, b_]]])))
                pairs.setdefault(ids, ([], mp))[0].append(math.hypot(d.x[a_] - d.x[b_], d.y[a_] - d.y[b_]))
    res["spacing"] = {k: dict(n=len(v), measured=float(np.mean(v)), std=float(np.std(v, ddof=1)) if len(v) > 1 else 0.0,
                              map=mp) for k, (v, mp) in sorted(pairs.items())}
    e = np.concatenate(all_e) if all_e else np.zeros(0)
    res["sigma_hat"] = float(math.sqrt((e ** 2).sum() / dof)) if dof else math.nan
    res["sigma_hat_per_beacon"] = {b: float(math.sqrt(sum((x ** 2).sum() for x in v) /
                                                     sum(max(x.size - 2, 1) for x in v))) for b, v in per_beacon.items()}
    res["rms_residual_sigmas"] = np.concatenate([f.detections.rms_residual[f.beacon_of_detection >= 0]
                                                 for f in fi if f.has_pose])
    res["residuals_still"] = e

    P = A["pose"]
    has = A["status"] != "no_fix"
    still = np.zeros(len(scans), bool)
    still[STILL] = True
    spin = np.zeros(len(scans), bool)
    spin[SPIN] = True
    ps = P[still & has]
    th = np.unwrap(ps[:, 2])
    res["still"] = dict(n=len(ps), mean=(ps[:, 0].mean(), ps[:, 1].mean(), float(np.mean(th))),
                        std=(ps[:, 0].std(ddof=1), ps[:, 1].std(ddof=1), float(np.std(th, ddof=1))))
    pp = P[spin & has]
    lc, lr = circle_fit(laser_xy(pp))
    res["spin"] = dict(n=len(pp), mean=pp[:, :2].mean(0), std=pp[:, :2].std(0, ddof=1),
                       centre_dist_std=float(np.std(np.hypot(*(pp[:, :2] - pp[:, :2].mean(0)).T), ddof=1)),
                       laser_circle_centre=lc, laser_circle_radius=lr,
                       base_from_circle_std=pp[:, :2].std(0, ddof=1))

    # Scan skew: re-solve with deskewed detections for the chosen frame period and its alternative.
    res["deskew"] = {}
    for T in sorted({scan_period, 0.2, 0.133, 0.1, 0.08, 0.05}, reverse=True):
        D = deskewed_poses(fi, scans, orange, T, DEFAULT_REVOLUTION_PERIOD)
        ok_d = np.isfinite(D[:, 0])
        ds, dp = D[spin & ok_d], D[still & ok_d]
        res["deskew"][T] = dict(spin_std=ds[:, :2].std(0, ddof=1), still_std=dp[:, :2].std(0, ddof=1),
                                spin_mean=ds[:, :2].mean(0), poses=D)

    # Heading rate against odometry over the spin frames (consecutive frames both fixed).
    k = np.arange(len(scans))
    ok_pairs = [i for i in k[SPIN][:-1] if has[i] and has[i + 1]]
    d_scan = np.array([math.remainder(P[i + 1, 2] - P[i, 2], 2 * math.pi) for i in ok_pairs])
    if rec.odometry is not None:
        yaw_odo = np.unwrap(rec.odometry[:, 3])
        d_odo = np.array([yaw_odo[i + 1] - yaw_odo[i] for i in ok_pairs])
    else:
        d_odo = np.full(len(ok_pairs), np.nan)
    res["rate"] = dict(pairs=len(ok_pairs), scan_mean=float(np.degrees(d_scan.mean())),
                       scan_std=float(np.degrees(d_scan.std(ddof=1))), odo_mean=float(np.degrees(d_odo.mean())),
                       odo_std=float(np.degrees(d_odo.std(ddof=1))),
                       total_scan=float(np.degrees(d_scan.sum())), total_odo=float(np.degrees(d_odo.sum())),
                       ratio=float(d_odo.sum() / d_scan.sum()), d_scan=d_scan, d_odo=d_odo, pairs_idx=ok_pairs,
                       corr=float(np.corrcoef(d_scan, d_odo)[0, 1]) if len(ok_pairs) > 2 else math.nan)
    res["odometry"] = rec.odometry

    # Symmetry: green map alone, and the group (side unknown).
    green = load_map("eurobot-2018-green")
    fgreen = run_sequence(Localizer(green, model, LocalizerSettings(range_sigma=range_sigma,
                                                                    min_intensity=min_intensity)), scans)
    Gr = arrays(fgreen)
    fx = orange.field
    x0, x1, y0, y1 = fx.bounds
    W, H = x0 + x1, y0 + y1
    both = has & (Gr["status"] != "no_fix")
    twin = np.column_stack([W - P[:, 0], H - P[:, 1]])
    twin_err = np.hypot(*(Gr["pose"][:, :2] - twin).T)[both]
    twin_th = np.abs(np.remainder(Gr["pose"][:, 2] - P[:, 2] - math.pi + math.pi, 2 * math.pi) - math.pi)[both]
    grp = MapGroupLocalizer([orange, green], model, LocalizerSettings(range_sigma=range_sigma,
                                                                      min_intensity=min_intensity))
    gfix = list(grp.localize_sequence(scans))
    res["symmetry"] = dict(
        orange=_counts(A["status"]), green=_counts(Gr["status"]),
        group=_counts(np.array([g.fix.status for g in gfix])),
        orange_ambiguous_frames=[int(i) for i in np.flatnonzero(A["status"] == "ambiguous")],
        single_scan_ambiguous=None, twin_max_mm=float(1e3 * twin_err.max()) if twin_err.size else math.nan,
        twin_max_deg=float(np.degrees(twin_th.max())) if twin_th.size else math.nan,
        group_name=next(iter(MAP_GROUPS)))
    # Single scans with no prior on the orange map: the isosceles layout is ambiguous from some views.
    single = loc_i.localize_batch(rec.ranges, rec.intensities)
    res["symmetry"]["single_scan"] = _counts(single["status"])
    res["single_scan_status"] = single["status"]
    res["green"] = Gr
    # The covariance as a promise (still frames, their mean as the truth): with and without the variance factor.
    loc_n = Localizer(orange, model, LocalizerSettings(range_sigma=range_sigma, min_intensity=min_intensity,
                                                       scale_covariance=False))
    fn = run_sequence(loc_n, scans)
    res["consistency"] = {
        "single scan, covariance as fitted": still_consistency([f.pose for f in fn], [f.cov for f in fn],
                                                              [f.status for f in fn]),
        "single scan, times its variance factor": still_consistency([f.pose for f in fi], [f.cov for f in fi],
                                                                   [f.status for f in fi])}
    res["variance_factor_still"] = float(np.median([f.variance_factor for f in fi[STILL] if f.status == "ok"]))
    return res


def ekf_runs(data: Path, r: dict, min_intensity: float, range_sigma: float | None, scan_period: float) -> dict | None:
    """The EKF tracker (:func:`beaconloc.pipeline.tracker.track_recording`, the engine of ``--tracker ekf``) on the
    recording, three ways: wheel odometry with the tracker's default systematic share (0.01), wheel
    odometry with the share estimated from this recording, ``s_hat = rms(dtheta_odo - dtheta_scan) /
    rms(dtheta_scan)`` over the spin's frame pairs (the odometry is ~25 % short in rotation and jittery), and
    no odometry (constant velocity of the last fixes, random-walk heading 3 rad/sqrt(s) for a robot
    spinning at ~3 rad/s). None when the tracker is not installed."""
    try:
        from beaconloc.pipeline.tracker import TrackerSettings, track_recording
    except ImportError:
        return None
    rec = load_skoltech(data / "laser_scans1.npy", frame_period=scan_period)
    orange = load_map("eurobot-2018-orange")
    model = lidar_for(rec.scans[0], T_BASE_LASER, range_sigma, source_noise=RangeNoise(constant=RANGE_SIGMA))
    ra = r["rate"]
    s_hat = float(np.sqrt(np.mean((ra["d_odo"] - ra["d_scan"]) ** 2)) / np.sqrt(np.mean(ra["d_scan"] ** 2)))
    loc = LocalizerSettings(range_sigma=range_sigma, min_intensity=min_intensity)
    runs = {"odometry, systematic 0.01 (default)": (rec.odometry, TrackerSettings(localizer=loc)),
            f"odometry, systematic {s_hat:.2f} (estimated)": (rec.odometry, TrackerSettings(localizer=loc,
                                                                                            systematic=s_hat)),
            "no odometry": (None, TrackerSettings(localizer=loc, random_walk_heading=3.0)),
            "odometry, systematic 0.01, R as given (no adaptation)": (rec.odometry, TrackerSettings(
                localizer=loc, adapt_noise=False))}
    out = {"s_hat": s_hat, "runs": {}}
    k = np.arange(len(rec.scans))
    for name, (odo, ts) in runs.items():
        rows = list(track_recording(rec.scans, odo, orange, model, ts))
        st = np.array([row.status for row in rows])
        P = np.array([row.pose for row in rows], float)
        has = st != "no_fix"
        sp, still = P[(k >= SPIN.start) & has], P[(k < STILL.stop) & has]
        out["runs"][name] = dict(counts=_counts(st), relocalized=sum(row.event == "relocalized" for row in rows),
                                 spin_mean=sp[:, :2].mean(0), spin_std=sp[:, :2].std(0, ddof=1),
                                 still_mean=still[:, :2].mean(0), still_std=still[:, :2].std(0, ddof=1),
                                 still_theta_std=float(np.std(np.unwrap(still[:, 2]), ddof=1)), poses=P, status=st,
                                 # frames 1-43: without the start-up scan and frame 44, where the odometry
                                 # already turns (+1.3 deg) while the scans still see the robot stand
                                 inner_std=P[1:44, :2].std(0, ddof=1),
                                 inner_theta_std=float(np.std(np.unwrap(P[1:44, 2]), ddof=1)),
                                 consistency=still_consistency(P, np.array([row.cov for row in rows]), st),
                                 noise_scale=float(np.median([row.noise_scale for row in rows])))
    return out


def format_ekf(e: dict | None) -> str:
    if e is None:
        return "EKF: beaconloc.pipeline.tracker is not installed; the spin figures above are single-scan"
    lines = [f"EKF tracker (beaconloc.pipeline.tracker.track_recording), odometry error share estimated s_hat = {e['s_hat']:.2f}:"]
    for name, v in e["runs"].items():
        lines.append(f"  {name:38s} {v['counts']}, relocalized {v['relocalized']}; still std x "
                     f"{1e3 * v['still_std'][0]:.2f} mm, y {1e3 * v['still_std'][1]:.2f} mm, theta "
                     f"{math.degrees(v['still_theta_std']):.3f} deg (mean {1e3 * v['still_mean'][0]:.1f}, "
                     f"{1e3 * v['still_mean'][1]:.1f}; frames 1-43: {1e3 * v['inner_std'][0]:.2f}, {1e3 * v['inner_std'][1]:.2f} mm, "
                     f"{math.degrees(v['inner_theta_std']):.3f} deg); spin base std x {1e3 * v['spin_std'][0]:.1f} mm, "
                     f"y {1e3 * v['spin_std'][1]:.1f} mm (mean {1e3 * v['spin_mean'][0]:.1f}, {1e3 * v['spin_mean'][1]:.1f})")
    lines.append("Consistency on the still frames 0-44 (their mean as the truth):")
    for name, v in e["runs"].items():
        lines.append(format_consistency(f"EKF, {name} (median lambda {v['noise_scale']:.2f})", v["consistency"]))
    return "\n".join(lines)


def _counts(status) -> dict:
    return {s: int(np.sum(np.asarray(status) == s)) for s in ("ok", "ambiguous", "no_fix")}


def format_report(r: dict) -> str:
    A, G = r["intensity"], r["geometry"]
    st, sp, ra, sy = r["still"], r["spin"], r["rate"], r["symmetry"]
    nb = lambda X, m: np.bincount(X["n_beacons"][m], minlength=4)[:4]  # noqa: E731
    still = np.zeros(r["n_frames"], bool)
    still[STILL] = True
    spin = ~still
    lines = [
        f"Skoltech Eurobot 2018, laser_scans1.npy: {r['n_frames']} frames; map eurobot-2018-orange, "
        f"T_base_laser {T_BASE_LASER[0]:g},{T_BASE_LASER[1]:g},{T_BASE_LASER[2]:.4f}; range noise {r['lidar_noise']}",
        "",
        f"{'':34s}{'ok':>6s}{'ambig':>7s}{'no_fix':>8s}   beacons 0/1/2/3 still | spin",
        f"{'intensity gate ' + format(r['min_intensity'], '.4g') + ' (' + r['gate_source'] + ')':34s}{_counts(A['status'])['ok']:6d}"
        f"{_counts(A['status'])['ambiguous']:7d}{_counts(A['status'])['no_fix']:8d}   "
        f"{'/'.join(map(str, nb(A, still)))} | {'/'.join(map(str, nb(A, spin)))}",
        f"{'geometry only (no intensity)':34s}{_counts(G['status'])['ok']:6d}{_counts(G['status'])['ambiguous']:7d}"
        f"{_counts(G['status'])['no_fix']:8d}   {'/'.join(map(str, nb(G, still)))} | {'/'.join(map(str, nb(G, spin)))}",
    ]
    hg = G["status"] != "no_fix"
    hi = A["status"] != "no_fix"
    both = hg & hi
    agree = np.hypot(*(G["pose"][both, :2] - A["pose"][both, :2]).T) < 0.05
    lines.append(f"  geometry-only poses within 5 cm of the intensity-gated pose: {int(agree.sum())} of {int(hg.sum())}")
    lines += [
        "",
        f"fit residuals (still frames): range noise sigma_hat {1e3 * r['sigma_hat']:.1f} mm over "
        f"{r['residuals_still'].size} rays; per beacon "
        + ", ".join(f"id {b}: {1e3 * s:.1f} mm" for b, s in sorted(r['sigma_hat_per_beacon'].items()))
        + f"; detector rms residual (sigmas) median {np.median(r['rms_residual_sigmas']):.2f}",
        "beacon spacing measured in one scan against the map: " + "; ".join(
            f"ids {a}-{b}: {1e3 * v['measured']:.1f} +- {1e3 * v['std']:.1f} mm ({v['n']} scans), map {1e3 * v['map']:.1f}"
            for (a, b), v in r["spacing"].items()),
        f"still frames 0-44 ({st['n']} poses): mean x {1e3 * st['mean'][0]:.1f} mm, y {1e3 * st['mean'][1]:.1f} mm, "
        f"theta {math.degrees(st['mean'][2]):.2f} deg; std x {1e3 * st['std'][0]:.2f} mm, y {1e3 * st['std'][1]:.2f} mm, "
        f"theta {math.degrees(st['std'][2]):.3f} deg",
        f"spin frames 45-99 ({sp['n']} poses, single scan + previous fix as prior): base mean "
        f"({1e3 * sp['mean'][0]:.1f}, {1e3 * sp['mean'][1]:.1f}) mm, std x {1e3 * sp['std'][0]:.1f} mm, "
        f"y {1e3 * sp['std'][1]:.1f} mm; laser circle centre ({1e3 * sp['laser_circle_centre'][0]:.1f}, "
        f"{1e3 * sp['laser_circle_centre'][1]:.1f}) mm, radius {1e3 * sp['laser_circle_radius']:.1f} mm "
        f"(mounting: 60 mm)",
        *[f"  deskewed (frame period {T:g} s, revolution {DEFAULT_REVOLUTION_PERIOD:g} s): spin base std x "
          f"{1e3 * v['spin_std'][0]:.1f} mm, y {1e3 * v['spin_std'][1]:.1f} mm, mean ({1e3 * v['spin_mean'][0]:.1f}, "
          f"{1e3 * v['spin_mean'][1]:.1f}) mm; still std x {1e3 * v['still_std'][0]:.2f}, y {1e3 * v['still_std'][1]:.2f} mm"
          for T, v in r["deskew"].items()],
        f"heading rate over {ra['pairs']} frame pairs: scans {ra['scan_mean']:.2f} +- {ra['scan_std']:.2f} deg/frame, "
        f"odometry {ra['odo_mean']:.2f} +- {ra['odo_std']:.2f} deg/frame; totals {ra['total_scan']:.0f} vs "
        f"{ra['total_odo']:.0f} deg (odometry / scans = {ra['ratio']:.3f}); frame-to-frame correlation {ra['corr']:.2f}",
        "",
        f"symmetry: orange map {sy['orange']}, green map {sy['green']}, group {sy['group_name']} (side unknown) "
        f"{sy['group']}",
        f"  green fix vs the orange fix's 180-deg twin: max {sy['twin_max_mm']:.2e} mm, {sy['twin_max_deg']:.2e} deg",
        f"  orange map, every scan alone (no prior): {sy['single_scan']}",
    ]
    return "\n".join(lines)


def write_outputs(r: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    out.mkdir(parents=True, exist_ok=True)
    A, G = r["intensity"], r["geometry"]
    k = np.arange(r["n_frames"])
    paths = []
    p = out / "frames.csv"
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "x", "y", "theta", "status", "n_beacons", "n_detections", "geo_x", "geo_y", "geo_theta",
                    "geo_status", "geo_n_beacons", "single_scan_status"])
        for i in k:
            w.writerow([i, *A["pose"][i], A["status"][i], A["n_beacons"][i], A["n_det"][i], *G["pose"][i],
                        G["status"][i], G["n_beacons"][i], r["single_scan_status"][i]])
    paths.append(p)

    fig = Figure(figsize=(10, 4), layout="constrained")
    ax1, ax2 = fig.subplots(1, 2)
    m = load_map("eurobot-2018-orange")
    ax1.plot(*m.beacon_xy.T, "o", color="tab:orange", label="orange beacons")
    gm = load_map("eurobot-2018-green")
    ax1.plot(*gm.beacon_xy.T, "o", color="tab:green", label="green beacons")
    ax1.add_patch(__import__("matplotlib.patches", fromlist=["Rectangle"]).Rectangle((0, 0), 3, 2, fill=False))
    hi = A["status"] != "no_fix"
    ax1.plot(A["pose"][hi, 0], A["pose"][hi, 1], ".", ms=4, label="base (intensity)")
    hg = G["status"] != "no_fix"
    ax1.plot(G["pose"][hg, 0], G["pose"][hg, 1], "x", ms=4, color="0.5", label="base (geometry only)")
    ax1.set_aspect("equal")
    ax1.set_xlabel("x (m)")
    ax1.set_ylabel("y (m)")
    ax1.legend(fontsize=7)
    ax1.set_title("poses, map frame")
    P = A["pose"][hi]
    ax2.plot(1e3 * P[:, 0], 1e3 * P[:, 1], ".-", lw=0.5, ms=4)
    L = laser_xy(P[k[hi] >= 45])
    ax2.plot(1e3 * L[:, 0], 1e3 * L[:, 1], ".", ms=3, color="tab:red", label="laser (spin)")
    c, rr = r["spin"]["laser_circle_centre"], r["spin"]["laser_circle_radius"]
    t = np.linspace(0, 2 * np.pi, 200)
    ax2.plot(1e3 * (c[0] + rr * np.cos(t)), 1e3 * (c[1] + rr * np.sin(t)), "--", color="tab:red", lw=0.8)
    ax2.set_aspect("equal")
    ax2.set_xlabel("x (mm)")
    ax2.set_ylabel("y (mm)")
    ax2.legend(fontsize=7)
    ax2.set_title("base and laser positions (zoom)")
    p = out / "poses.png"
    fig.savefig(p, dpi=120)
    paths.append(p)

    fig = Figure(figsize=(9, 6), layout="constrained")
    ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
    ax1.plot(k, A["n_beacons"], "o-", ms=3, label="beacons used (intensity)")
    ax1.plot(k, G["n_beacons"], "x", ms=3, color="0.5", label="beacons used (geometry only)")
    ax1.set_ylabel("beacons")
    ax1.legend(fontsize=7)
    th = np.where(hi, A["pose"][:, 2], np.nan)
    ax2.plot(k, np.degrees(th), ".", ms=4)
    ax2.set_ylabel("theta (deg)")
    ra = r["rate"]
    ax3.plot(np.array(ra["pairs_idx"]) + 1, np.degrees(ra["d_scan"]), ".-", label="scans")
    ax3.plot(np.array(ra["pairs_idx"]) + 1, np.degrees(ra["d_odo"]), ".-", label="wheel odometry")
    ax3.set_ylabel("dtheta (deg/frame)")
    ax3.set_xlabel("frame")
    ax3.legend(fontsize=7)
    p = out / "over_frames.png"
    fig.savefig(p, dpi=120)
    paths.append(p)

    fig = Figure(figsize=(5, 3.5), layout="constrained")
    ax = fig.subplots()
    ax.hist(1e3 * r["residuals_still"], bins=40)
    ax.set_xlabel("range residual z - rho(c) (mm), still frames")
    ax.set_title(f"sigma_hat {1e3 * r['sigma_hat']:.1f} mm")
    p = out / "residuals.png"
    fig.savefig(p, dpi=120)
    paths.append(p)
    return paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="folder for frames.csv and the figures")
    ap.add_argument("--data", default=None, help="folder with laser_scans1.npy and odom_coords1.npy")
    ap.add_argument("--min-intensity", type=float, default=None,
                    help="intensity gate; default: learned from the first 20 frames (as localize with no flag)")
    ap.add_argument("--range-sigma", type=float, default=None, help="range noise (m); default: beaconloc.io.skoltech.RANGE_SIGMA")
    ap.add_argument("--scan-period", type=float, default=DEFAULT_FRAME_PERIOD, help="time between frames (s)")
    a = ap.parse_args(argv)
    data = find_data(a.data)
    if data is None:
        print("Skoltech data not found (looked for shared/data/skoltech-eurobot-2018 above the repository; "
              "give --data DIR)", file=sys.stderr)
        return 2
    r = evaluate(data, a.min_intensity, a.range_sigma, a.scan_period)
    print(format_report(r))
    print(f"Consistency on the still frames 0-44 (their mean as the truth; median variance factor "
          f"{r['variance_factor_still']:.2f}):")
    for name, c in r["consistency"].items():
        print(format_consistency(name, c))
    e = ekf_runs(data, r, r["min_intensity"], a.range_sigma, a.scan_period)
    print(format_ekf(e))
    paths = write_outputs(r, Path(a.out))
    print("wrote " + ", ".join(str(p) for p in paths), file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
