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
from beaconloc.pipeline.intensity import LEARN_SCANS, estimate_intensity_gate
from beaconloc.pipeline.localizer import Localizer, LocalizerSettings
from beaconloc.pipeline.tracker import COV_COLUMNS
from beaconloc.pipeline.sides import MapGroupLocalizer, map_group_names

#: none: every scan on its own; prior: the previous ok fix is the next scan's prior (the thesis's way);
#: ekf: the odometry filter (pipeline/tracker.py).
TRACKERS = ("none", "prior", "ekf")


@dataclass
class LocalizeJob:
    source: Path
    map_name: str
    out: Path
    tracker: str = "prior"
    initial_pose: Optional[tuple] = None
    laser_mount: Optional[tuple] = None  # T_base_laser; None: from the recording's /tf, else (0, 0, 0)
    range_sigma: Optional[float] = None
    bearing_sigma: Optional[float] = None
    lidar: Optional[str] = None
    min_intensity: Optional[float] = None  # None: learned from the source's first scans; 0: off
    scan_topic: Optional[str] = None
    odom_topic: Optional[str] = None
    odom_csv: Optional[Path] = None
    scan_period: Optional[float] = None  # time between scans (s) for sources without stamps (.npy)
    odom_error: float = 0.01  # --tracker ekf: systematic odometry error share (TrackerSettings.systematic)
    base_frame: Optional[str] = None  # None: base_link, else base_footprint (io.tf.DEFAULT_BASE_FRAMES)
    odom_frame: Optional[str] = None  # None: odom
    smooth: bool = True  # observations CSV, --tracker ekf: smooth the whole drive after the causal filter
    lag: float = 0.0  # observations CSV, --tracker ekf --no-smooth: output lag (s) of the fixed-lag rows
    odom_noise: Optional[tuple] = None  # observations CSV, --tracker ekf: MotionNoise fields (2 or 5 numbers)
    max_speed: float = 0.5  # --tracker none / prior: LocalizerSettings.max_speed (m/s) when the velocity is unknown
    max_omega: float = 1.0  # LocalizerSettings.max_omega (rad/s)
    scan_stamp: str = "first"  # first / last / auto: what a scan's stamp marks (pipeline.scan_time)
    progress: bool = True
    counts: dict = field(default_factory=dict)


@dataclass
class Frames:
    """Where a job's laser mount and odometry come from (:func:`resolve_frames`).

    ``laser_mount``: T_base_laser (x, y, yaw); ``odometry``: (M, 6) [stamp, x, y, theta, v, omega] or
    (M, 3) [stamp, v, omega] (``--odom`` CSV), or None; ``*_source``: e.g. ``"--laser-mount"``,
    ``"tf base_footprint->laser"``, ``"default (0, 0, 0)"``; ``"--odom CSV"``, ``"topic /odom"``,
    ``"tf odom->base_footprint"``, ``"none"``."""

    laser_mount: tuple
    laser_mount_source: str
    odometry: Optional[object]
    odometry_source: str

    def as_config(self) -> dict:
        return {"laser_mount": [float(v) for v in self.laser_mount], "laser_mount_source": self.laser_mount_source,
                "odometry_source": self.odometry_source}


def resolve_frames(src, laser_mount=None, base_frame: Optional[str] = None, odom_frame: Optional[str] = None,
                   odom_topic: Optional[str] = None, odom_csv: Optional[Path] = None,
                   need_odometry: bool = True) -> Frames:
    """The laser mount and the odometry of a scan source ``src`` (:class:`beaconloc.io.sources.ScanSource`).

    Mount: ``laser_mount`` when given; else, when the recording has ``/tf`` or ``/tf_static``, the
    transform from the base frame (``base_frame``, else ``base_link``, else ``base_footprint``) to the
    scans' ``header.frame_id``; else (0, 0, 0). Odometry (only when ``need_odometry``): the ``odom_csv``
    file; else ``odom_topic``; else the recording's Odometry topic; else ``odom_frame`` (default
    ``odom``) -> base frame from ``/tf``; else none. Raises ValueError naming the frames (and the
    recording's frames) when the scan frame has no transform to the base, or a named frame is missing."""
    from beaconloc.io.formats import odometry_from_csv
    from beaconloc.io.tf import TFError, laser_mount_from_tf, odometry_from_tf, pick_base_frame

    try:
        buf = src.transforms() if src.transforms is not None else None
    except RecordingError as e:
        raise ValueError(str(e)) from None
    if buf is not None and len(buf) == 0:
        buf = None
    base = pick_base_frame(buf, base_frame) if buf is not None else (base_frame or "base_link")
    laser = src.first.frame_id
    if laser_mount is not None:
        mount, mount_src = tuple(float(v) for v in laser_mount), "--laser-mount"
    elif buf is not None:
        try:
            mount = tuple(float(v) for v in laser_mount_from_tf(buf, base, laser))
        except TFError as e:
            raise ValueError(f"{src.path}: {e} (or give --laser-mount / --base-frame)") from None
        mount_src = f"tf {base}->{laser}"
    else:
        mount, mount_src = (0.0, 0.0, 0.0), "default (0, 0, 0): no /tf in the recording"
    odometry, odom_src = None, "none"
    if not need_odometry:
        odom_src = "none (not used)"
    elif odom_csv is not None:
        odometry = odometry_from_csv(odom_csv)
        check_odometry_span(odom_csv, odometry[:, 0], src.first.stamp)
        odom_src = f"--odom {odom_csv}"
    else:
        try:
            odometry = src.odometry(odom_topic)
        except RecordingError as e:
            raise ValueError(str(e)) from None
        if odometry is not None:
            odom_src = f"topic {odom_topic}" if odom_topic else "topic (the recording's nav_msgs/Odometry)"
        elif buf is not None:
            of = odom_frame or "odom"
            if odom_frame is not None and of not in buf:
                raise ValueError(f"{src.path}: --odom-frame {of!r} is not in the recording's /tf; frames: "
                                 f"{', '.join(buf.frames())}")
            try:
                odometry = odometry_from_tf(buf, of, base)
            except TFError as e:
                raise ValueError(f"{src.path}: odometry from /tf: {e}") from None
            if odometry is not None:
                odom_src = f"tf {of}->{base}"
    return Frames(mount, mount_src, odometry, odom_src)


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


def _track(job: LocalizeJob, m, model, settings: LocalizerSettings, src, counts: dict, frames: Frames) -> dict:
    """``--tracker ekf``: the recording's odometry topic (or ``--odom`` CSV) fused with the beacons."""
    from dataclasses import asdict

    from beaconloc.pipeline.tracker import (
        TRACK_EXTRA_COLUMNS,
        TrackerSettings,
        track_recording,
    )

    odometry = frames.odometry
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
            "odometry_source": frames.odometry_source,
            "settings": {k: (v if isinstance(v, (int, float, str, bool, type(None))) else str(v))
                         for k, v in asdict(tsettings).items()}}


def resolve_intensity_gate(min_intensity: Optional[float], scans) -> dict:
    """The intensity gate of a run: ``min_intensity`` given (> 0: ``"--min-intensity"``, 0: ``"off"``) or,
    when None, learned once from the source's first :data:`LEARN_SCANS` scans (``"auto"``, with the
    estimator's statistics; its threshold None = no gate). One gate per source, so every scan meets the
    same one. Returns ``{"min_intensity": float, "source": ..., ...}`` for POSES.config.json."""
    if min_intensity is not None:
        return {"min_intensity": float(min_intensity), "source": "--min-intensity" if min_intensity > 0 else "off"}
    gate = estimate_intensity_gate(scans(), LEARN_SCANS)
    return {"min_intensity": gate.min_intensity, "source": "auto", **gate.as_dict()}


def _describe_gate(g: dict) -> str:
    """The gate for the summary line, e.g. ``intensity gate 3006 (auto: 3.8 % of returns, 9.9x their median)``."""
    if g["source"] != "auto":
        return f"intensity gate {g['min_intensity']:g} ({g['source']})" if g["source"] != "off" else "intensity gate off"
    if g["threshold"] is None:
        return f"intensity gate off (auto: {g['reason']})"
    return (f"intensity gate {g['threshold']:.4g} (auto: {100 * g['high_share']:.1f} % of returns, "
            f"{g['ratio']:.1f}x their median)")


def resolve_scan_stamp(job: LocalizeJob, src, frames: Frames, m, model, settings: LocalizerSettings):
    """The offset added to every scan stamp (``--scan-stamp``, :mod:`beaconloc.pipeline.scan_time`) and the
    source with its scans shifted by it."""
    from dataclasses import replace

    from beaconloc.pipeline.scan_time import TimeOffset, last_ray_offset, learn_scan_offset
    from beaconloc.pipeline.tracker import TrackerSettings

    if job.scan_stamp == "first":
        return TimeOffset("first", 0.0), src
    if job.scan_stamp == "last":
        off = TimeOffset("last", last_ray_offset(src.first))
    else:
        off = learn_scan_offset(src.scans, frames.odometry, m, model,
                                TrackerSettings(localizer=settings, systematic=job.odom_error))
    if off.offset == 0.0:
        return off, src
    base = src.scans
    shifted = replace(src, scans=lambda: (replace(sc, stamp=sc.stamp + off.offset) for sc in base()),
                      first=replace(src.first, stamp=src.first.stamp + off.offset))
    return off, shifted


def run_localize(job: LocalizeJob) -> str:
    """Run the job; returns a one-line summary. Raises ValueError (with the path named) on bad input."""
    if job.tracker not in TRACKERS:
        raise ValueError(f"--tracker: expected one of {', '.join(TRACKERS)}, got {job.tracker!r}")
    from beaconloc.pipeline.scan_time import SCAN_STAMPS

    if job.scan_stamp not in SCAN_STAMPS:
        raise ValueError(f"--scan-stamp: expected one of {', '.join(SCAN_STAMPS)}, got {job.scan_stamp!r}")
    if job.tracker == "none" and job.initial_pose is not None:
        raise ValueError("--initial-pose is a prior carried into the sequence; --tracker none uses none "
                         "(use --tracker prior or ekf)")
    if Path(job.source).suffix.lower() == ".csv":  # an observations CSV (range-only / bearing-only / both)
        from beaconloc.jobs.observations import run_observations

        if job.scan_stamp != "first":
            raise ValueError(f"--scan-stamp {job.scan_stamp}: for LiDAR scans; {job.source} is an observations CSV")

        return run_observations(job)
    group = map_group_names(job.map_name)  # e.g. eurobot-2018: the robot is on one of these maps
    m = load_map(group[0] if group else job.map_name)
    check_initial_pose(m, job.initial_pose)
    try:
        src = read_recording(job.source, job.scan_topic, job.scan_period)
    except RecordingError as e:
        raise ValueError(str(e)) from None
    frames = resolve_frames(src, job.laser_mount, job.base_frame, job.odom_frame, job.odom_topic, job.odom_csv,
                            need_odometry=job.tracker == "ekf" or job.scan_stamp == "auto")
    model = lidar_for(src.first, frames.laser_mount, job.range_sigma, job.lidar, src.noise)
    gate = resolve_intensity_gate(job.min_intensity, src.scans)
    settings = LocalizerSettings(range_sigma=job.range_sigma, min_intensity=gate["min_intensity"],
                                 max_speed=job.max_speed, max_omega=job.max_omega)
    stamp_offset, src = resolve_scan_stamp(job, src, frames, m, model, settings)
    counts = {"ok": 0, "ambiguous": 0, "no_fix": 0}
    job.out.parent.mkdir(parents=True, exist_ok=True)
    if job.tracker in ("none", "prior"):
        loc = MapGroupLocalizer.from_names(group, model, settings) if group else Localizer(m, model, settings)
        config = loc.resolved_config()
        config["tracker"] = job.tracker
        extra = ("n_hypotheses", "n_detections") + COV_COLUMNS + ("variance_factor",) + (("side",) if group else ())
        with PosesWriter(job.out, extra_columns=extra) as w, \
                _progress(job.progress, src.count) as bar:
            task = bar.add_task("scans", total=src.count)
            for fix in loc.localize_sequence(src.scans(), job.initial_pose,
                                                 carry_prior=job.tracker == "prior"):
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
        config = _track(job, m, model, settings, src, counts, frames)
    config.update(frames.as_config())
    config["intensity_gate"] = gate
    config["scan_stamp"] = stamp_offset.as_dict()
    config["job"] = {k: (str(v) if isinstance(v, Path) else v) for k, v in job.__dict__.items() if k != "counts"}
    cfg_path = job.out.with_suffix(".config.json")
    cfg_path.write_text(json.dumps(config, indent=2, default=str))
    job.counts = counts
    n = sum(counts.values())
    return (f"{n} scans: ok {counts['ok']}, ambiguous {counts['ambiguous']}, no_fix {counts['no_fix']} "
            f"; {_describe_gate(gate)} -> {job.out} (config: {cfg_path}); mount: {frames.laser_mount_source}, "
            f"odometry: {frames.odometry_source}; {stamp_offset.describe()}")
