"""The ``localize`` job: a source of scans -> poses -> POSES.csv (+ the resolved config beside it)."""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from beaconloc.io.formats import PosesWriter, check_odometry_span
from beaconloc.io.recording import RecordingError
from beaconloc.io.sources import lidar_for, read_recording
from beaconloc.model.maps import check_initial_pose, load_map
from beaconloc.pipeline.localizer import Localizer, LocalizerSettings
from beaconloc.pipeline.tracker import COV_COLUMNS
from beaconloc.pipeline.sides import MapGroupLocalizer, map_group_names

TRACKERS = ("none", "ekf")


@dataclass
class LocalizeJob:
    source: Path
    map_name: str
    out: Path
    tracker: str = "none"
    initial_pose: Optional[tuple] = None
    laser_mount: tuple = (0.0, 0.0, 0.0)
    range_sigma: Optional[float] = None
    bearing_sigma: Optional[float] = None
    lidar: Optional[str] = None
    min_intensity: float = 0.0
    scan_topic: Optional[str] = None
    odom_topic: Optional[str] = None
    odom_csv: Optional[Path] = None
    scan_period: Optional[float] = None  # time between scans (s) for sources without stamps (.npy)
    odom_error: float = 0.01  # --tracker ekf: systematic odometry error share (TrackerSettings.systematic)
    progress: bool = True
    counts: dict = field(default_factory=dict)


def _progress(enabled: bool, total):
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn("localizing"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                    console=Console(stderr=True), disable=not enabled, transient=True)


def _track(job: LocalizeJob, m, model, settings: LocalizerSettings, src, counts: dict) -> dict:
    """``--tracker ekf``: the recording's odometry topic (or ``--odom`` CSV) fused with the beacons."""
    from dataclasses import asdict

    from beaconloc.io.formats import odometry_from_csv
    from beaconloc.pipeline.tracker import (
        TRACK_EXTRA_COLUMNS,
        TrackerSettings,
        track_recording,
    )

    if job.odom_csv is not None:
        odometry = odometry_from_csv(job.odom_csv)
        check_odometry_span(job.odom_csv, odometry[:, 0], src.first.stamp)
    else:
        try:
            odometry = src.odometry(job.odom_topic)
        except RecordingError as e:
            raise ValueError(str(e)) from None
    if not (job.odom_error >= 0):
        raise ValueError(f"--odom-error must be >= 0, got {job.odom_error}")
    tsettings = TrackerSettings(localizer=settings, systematic=job.odom_error)
    with PosesWriter(job.out, extra_columns=TRACK_EXTRA_COLUMNS) as w, _progress(job.progress, src.count) as bar:
        task = bar.add_task("scans", total=src.count)
        for row in track_recording(src.scans(), odometry, m, model, tsettings, job.initial_pose):
            counts[row.status] += 1
            w.write(**row.as_poses_kwargs())
            bar.advance(task)
    return {"map": m.name, "map_source": m.source, "tracker": "ekf",
            "odometry": "csv" if job.odom_csv is not None else ("none" if odometry is None else "recording"),
            "settings": {k: (v if isinstance(v, (int, float, str, bool, type(None))) else str(v))
                         for k, v in asdict(tsettings).items()}}


def run_localize(job: LocalizeJob) -> str:
    """Run the job; returns a one-line summary. Raises ValueError (with the path named) on bad input."""
    if job.tracker not in TRACKERS:
        raise ValueError(f"--tracker: expected one of {', '.join(TRACKERS)}, got {job.tracker!r}")
    if Path(job.source).suffix.lower() == ".csv":  # an observations CSV (range-only / bearing-only / both)
        from beaconloc.jobs.observations import run_observations

        return run_observations(job)
    group = map_group_names(job.map_name)  # e.g. eurobot-2018: the robot is on one of these maps
    m = load_map(group[0] if group else job.map_name)
    check_initial_pose(m, job.initial_pose)
    try:
        src = read_recording(job.source, job.scan_topic, job.scan_period)
    except RecordingError as e:
        raise ValueError(str(e)) from None
    model = lidar_for(src.first, job.laser_mount, job.range_sigma, job.lidar, src.noise)
    settings = LocalizerSettings(range_sigma=job.range_sigma, min_intensity=job.min_intensity)
    counts = {"ok": 0, "ambiguous": 0, "no_fix": 0}
    job.out.parent.mkdir(parents=True, exist_ok=True)
    if job.tracker == "none":
        loc = MapGroupLocalizer.from_names(group, model, settings) if group else Localizer(m, model, settings)
        config = loc.resolved_config()
        extra = ("n_hypotheses", "n_detections") + COV_COLUMNS + ("variance_factor",) + (("side",) if group else ())
        with PosesWriter(job.out, extra_columns=extra) as w, \
                _progress(job.progress, src.count) as bar:
            task = bar.add_task("scans", total=src.count)
            for fix in loc.localize_sequence(src.scans(), job.initial_pose):
                side = {}
                if group:
                    side = {"side": fix.side}
                    fix = fix.fix
                counts[fix.status] += 1
                if fix.has_pose:
                    w.write(fix.stamp, *fix.pose, fix.cov[0, 0], fix.cov[1, 1], fix.cov[2, 2], fix.n_beacons,
                            fix.status, n_hypotheses=fix.n_hypotheses, n_detections=fix.n_detections, **side,
                            cov_xy=fix.cov[0, 1], cov_xtheta=fix.cov[0, 2], cov_ytheta=fix.cov[1, 2],
                            variance_factor=fix.variance_factor)
                else:
                    w.write(fix.stamp, status="no_fix", n_beacons=0, n_hypotheses=0, n_detections=fix.n_detections,
                            **side)
                bar.advance(task)
    else:
        config = _track(job, m, model, settings, src, counts)
    config["job"] = {k: (str(v) if isinstance(v, Path) else v) for k, v in job.__dict__.items() if k != "counts"}
    cfg_path = job.out.with_suffix(".config.json")
    cfg_path.write_text(json.dumps(config, indent=2, default=str))
    job.counts = counts
    n = sum(counts.values())
    return (f"{n} scans: ok {counts['ok']}, ambiguous {counts['ambiguous']}, no_fix {counts['no_fix']} "
            f"-> {job.out} (config: {cfg_path})")
