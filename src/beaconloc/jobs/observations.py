"""The ``localize`` job for an observations CSV (range-only, bearing-only or mixed epochs): reads the
CSV and the odometry, runs :class:`beaconloc.pipeline.observations.ObservationLocalizer` (and the
tracker; with ``--tracker ekf`` and ``--smooth``, the default, then ``ObservationTracker.smooth`` over
the whole file), writes POSES.csv and its ``.config.json`` (``smoothing`` says which)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from beaconloc.io.formats import (
    PosesWriter,
    check_odometry_span,
    read_observations,
    read_odometry_csv,
)
from beaconloc.model.maps import check_initial_pose, load_map
from beaconloc.pipeline.observations import (
    _EXTRA,
    MODES,
    EpochFix,
    ObservationLocalizer,
    MotionNoise,
    ObservationSettings,
    ObservationTracker,
    RobustSettings,
)

__all__ = ["run_observations"]


#: the extra POSES columns: ``_EXTRA`` and the covariance's off-diagonal terms (``evaluate`` then uses the
#: full covariance; the heading terms are empty when the heading is not observed)
COLUMNS = _EXTRA + ("cov_xy", "cov_xtheta", "cov_ytheta")


def _write_fix(w: PosesWriter, fix: EpochFix) -> None:
    if not fix.has_pose:
        w.write(fix.stamp, status="no_fix", n_beacons=0, n_hypotheses=0, mode=fix.mode, theta_observed=0)
        return
    c = fix.cov
    th = fix.theta_observed and math.isfinite(c[2, 2])
    vt = float(c[2, 2]) if th else None
    w.write(fix.stamp, *fix.pose, float(c[0, 0]), float(c[1, 1]), vt, fix.n_beacons, fix.status,
            n_hypotheses=fix.n_hypotheses, mode=fix.mode, theta_observed=int(fix.theta_observed),
            cov_xy=float(c[0, 1]) if math.isfinite(c[0, 1]) else None,
            cov_xtheta=float(c[0, 2]) if th else None, cov_ytheta=float(c[1, 2]) if th else None)


def run_observations(job) -> str:
    """The ``localize`` job for an observations CSV (``job``: a ``localize_job.LocalizeJob``)."""
    if job.tracker not in ("none", "prior", "ekf"):
        raise ValueError(f"--tracker: expected none, prior or ekf, got {job.tracker!r}")

    m = load_map(job.map_name)
    check_initial_pose(m, job.initial_pose)
    kw = {}
    if job.range_sigma is not None:
        kw["range_sigma"] = job.range_sigma
    if getattr(job, "bearing_sigma", None) is not None:
        kw["bearing_sigma"] = job.bearing_sigma
    settings = ObservationSettings(**kw)
    epochs = read_observations(job.source)
    if not epochs:
        raise ValueError(f"{job.source}: no observation rows (only the header)")
    loc = ObservationLocalizer(m, settings)
    for e in epochs:  # ids and sigmas checked before anything is written
        loc.beacon_index(e)
    tracker = None
    if job.tracker == "ekf":
        if job.odom_csv is None:
            raise ValueError("--tracker ekf on an observations CSV needs --odom ODOM.csv (stamp,v,omega)")
        odometry = read_odometry_csv(job.odom_csv)
        check_odometry_span(job.odom_csv, odometry["stamp"], epochs[0].stamp, epochs[-1].stamp)
        noise = getattr(job, "odom_noise", None)
        motion = MotionNoise(*noise) if noise else MotionNoise()
        lag = float(getattr(job, "lag", 0.0) or 0.0)
        if not (math.isfinite(lag) and 0 <= lag <= 4.0):
            raise ValueError(f"--lag: expected seconds in [0, 4] (the fixed-lag window is 6 s), got {lag:g}")
        if lag > 0 and getattr(job, "smooth", True):
            raise ValueError("--lag delays the live rows of --no-smooth; with --smooth (the default) the whole "
                             "file is smoothed: add --no-smooth")
        tracker = ObservationTracker(loc, odometry, job.initial_pose, motion=motion,
                                     robust=RobustSettings(lag_s=lag))
    smooth = tracker is not None and getattr(job, "smooth", True)
    counts = {"ok": 0, "ambiguous": 0, "no_fix": 0}
    modes = {k: 0 for k in MODES}
    job.out.parent.mkdir(parents=True, exist_ok=True)
    prior = None if job.initial_pose is None else np.asarray(job.initial_pose, float)
    prior_cov = None if prior is None else np.diag([0.25 ** 2, 0.25 ** 2, 0.5 ** 2])
    motion = np.diag([settings.motion_sigma_xy ** 2] * 2 + [settings.motion_sigma_theta ** 2])
    theta_hint = 0.0 if prior is None else float(prior[2])
    fixes = []
    for e in epochs:
        fix = loc.localize(e, prior, prior_cov, theta_hint)
        if tracker is not None:
            fix = tracker.step(e, fix)
        if fix.status == "ok" and job.tracker != "none":  # none: every epoch on its own
            prior = fix.pose.copy()
            pc = np.nan_to_num(fix.cov, nan=0.0)
            if not fix.theta_observed:
                pc[2, 2] = math.pi ** 2
            prior_cov = pc + motion
            if fix.theta_observed:
                theta_hint = float(fix.pose[2])
        fixes.append(fix)
    smoothing = {"requested": bool(smooth), "smoothed": False}
    if smooth:
        fixes, sinfo = tracker.smooth(epochs, fixes)
        smoothing.update(sinfo)
    elif tracker is not None and tracker.rs.lag_s > 0:
        fixes = tracker.finish()
        smoothing["why"] = f"--no-smooth --lag {tracker.rs.lag_s:g}: the fixed-lag window's rows, {tracker.rs.lag_s:g} s late"
        smoothing["lag_s"] = tracker.rs.lag_s
    elif tracker is not None:
        smoothing["why"] = "--no-smooth: the causal filter's rows"
    with PosesWriter(job.out, extra_columns=COLUMNS) as w:
        for fix in fixes:
            counts[fix.status] += 1
            modes[fix.mode] += 1
            _write_fix(w, fix)
    config = {"map": m.name, "map_source": m.source, "beacon_ids": list(m.ids), "observations": {
        k: getattr(settings, k) for k in settings.__dataclass_fields__},
        "tracker": job.tracker, "modes": modes,
        **({"motion_noise": {k: getattr(tracker.motion, k) for k in tracker.motion.__dataclass_fields__},
            "smoothing": smoothing} if tracker is not None else {}),
        "job": {k: (str(v) if isinstance(v, Path) else v) for k, v in job.__dict__.items() if k != "counts"}}
    cfg_path = job.out.with_suffix(".config.json")
    cfg_path.write_text(json.dumps(config, indent=2, default=str))
    job.counts = counts
    n = sum(counts.values())
    how = ""
    if tracker is not None:
        if smoothing["smoothed"]:
            how = (f"; smoothed over the whole drive (range noise x{smoothing['range_noise_scale']:.2f}, "
                   f"odometry noise x{smoothing['odometry_noise_scale']:.2f}, NLOS share "
                   f"{smoothing['nlos_share']:.2f})")
        else:
            how = f"; causal filter ({smoothing.get('why', '')})"
    return (f"{n} epochs ({', '.join(f'{k} {v}' for k, v in modes.items() if v)}): ok {counts['ok']}, "
            f"ambiguous {counts['ambiguous']}, no_fix {counts['no_fix']}{how} -> {job.out} (config: {cfg_path})")
