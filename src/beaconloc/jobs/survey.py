"""The ``survey`` job: a recording with wheel odometry -> a beacon map (MAP.yaml) and survey.png.

MAP.yaml is a map file of the contract (DESIGN.md): ``beacons`` with ``id`` (text), ``x``, ``y``,
``radius``, ``cov: [xx, xy, yy]`` (m^2, the solver's marginal) and ``sightings`` (scans the beacon was
detected in), plus ``status`` (new / kept / moved) and, for a known beacon, ``known: [x, y]``,
``displacement`` (m) and ``sigmas`` (its Mahalanobis distance); ``field`` = the drive's bounding box
grown by ``FIELD_MARGIN``; ``missing`` = known beacons in clear view but never seen; ``survey`` = the
run's summary. New beacons are ``S001``, ``S002``, ... (by position); known ones keep their ids.
"""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from beaconloc.io.recording import RecordingError
from beaconloc.io.sources import lidar_for, read_recording
from beaconloc.jobs.localize import _describe_gate, resolve_frames, resolve_intensity_gate
from beaconloc.model.maps import load_map
from beaconloc.pipeline.survey import SurveySettings, survey

#: m: the field is the drive's bounding box grown by this
FIELD_MARGIN = 0.5


@dataclass
class SurveyJob:
    source: Path
    radius: float
    out: Path
    initial_pose: Optional[tuple] = None
    known_map: Optional[str] = None
    laser_mount: Optional[tuple] = None      # None: from /tf (base frame -> the scans' frame), else (0, 0, 0)
    range_sigma: Optional[float] = None
    min_intensity: Optional[float] = None    # None: learned from the first scans (jobs.localize.resolve_intensity_gate)
    base_frame: Optional[str] = None
    odom_frame: Optional[str] = None
    max_range: Optional[float] = None
    scan_topic: Optional[str] = None
    odom_topic: Optional[str] = None
    scan_period: Optional[float] = None
    odom_error: float = 0.02
    plot: bool = True
    progress: bool = True


def _num(v: float) -> str:
    return repr(round(float(v), 9))


def _text(s: str) -> str:
    """``s`` as a YAML scalar: plain when it is letters, digits, '_' or '-' (an id like 105 or S001 reads
    back as written: a loader that keeps ids as text keeps the node's text), else quoted."""
    s = str(s)
    if re.fullmatch(r"[A-Za-z0-9_-]+", s) and s.lower() not in ("true", "false", "yes", "no", "on", "off", "null", "y", "n"):
        return s
    return json.dumps(s)


def write_map_yaml(path: Path, result, name: str, field: tuple, walls=None, summary: Optional[dict] = None) -> Path:
    """The surveyed map as YAML (module docstring); ids quoted so that they stay text."""
    lines = [f"name: {_text(name)}", "beacons:"]
    for b in result.beacons:
        c = b.cov
        item = (f"  - {{id: {_text(b.id)}, x: {_num(b.x)}, y: {_num(b.y)}, radius: {_num(b.radius)}, "
                f"cov: [{float(c[0, 0]):.6g}, {float(c[0, 1]):.6g}, {float(c[1, 1]):.6g}], sightings: {int(b.sightings)}, "
                f"status: {b.status}")
        if b.known is not None:
            item += (f", known: [{_num(b.known[0])}, {_num(b.known[1])}], displacement: "
                     f"{float(np.hypot(*b.displacement)):.6g}, sigmas: {b.mahalanobis:.3g}")
        lines.append(item + "}")
    x0, x1, y0, y1 = field
    lines.append(f"field: {{x_min: {_num(x0)}, x_max: {_num(x1)}, y_min: {_num(y0)}, y_max: {_num(y1)}}}")
    if walls is not None and len(walls):
        lines.append("walls:")
        lines += [f"  - [{', '.join(_num(v) for v in w)}]" for w in walls]
    if result.missing:
        lines.append("missing:   # known beacons in clear view that were never seen")
        lines += [f"  - {{id: {_text(m.id)}, x: {_num(m.x)}, y: {_num(m.y)}, radius: {_num(m.radius)}, "
                  f"in_view: {m.n_view}}}" for m in result.missing]
    if summary:
        lines.append("survey:")
        lines += [f"  {k}: {json.dumps(v)}" for k, v in summary.items()]
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n", encoding="utf-8")
    tmp.replace(path)
    return path


def plot_survey(path: Path, result, field: tuple, known=None) -> Path:
    """survey.png: the trajectory, the beacons with their 3-sigma ellipses, the rejected candidates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 7))
    p = result.poses
    ax.plot(p[:, 1], p[:, 2], "-", color="0.6", lw=0.8, label="trajectory")
    if known is not None:
        ax.plot(known.beacon_xy[:, 0], known.beacon_xy[:, 1], "s", mfc="none", color="tab:blue", ms=9, label="known map")
    t = np.linspace(0, 2 * np.pi, 60)
    circle = np.stack([np.cos(t), np.sin(t)])
    colours = {"new": "tab:green", "kept": "tab:blue", "moved": "tab:orange"}
    for b in result.beacons:
        w, V = np.linalg.eigh(b.cov)
        scale = 1e3 if max(w) < 1e-5 else 1.0
        e = V @ (3 * np.sqrt(np.maximum(w, 0))[:, None] * circle) * scale
        ax.plot(b.x + e[0], b.y + e[1], "-", color=colours[b.status], lw=1)
        ax.plot(b.x, b.y, "o", color=colours[b.status], ms=4)
        ax.annotate(b.id, (b.x, b.y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    for st, c in colours.items():
        ax.plot([], [], "o-", color=c, label=f"{st} (3-sigma ellipse" + (", x1000 when < 3 mm)" if st == "new" else ")"))
    if result.rejected:
        r = np.array([[c.x, c.y] for c in result.rejected])
        ax.plot(r[:, 0], r[:, 1], "x", color="tab:red", ms=5, label=f"rejected candidates ({len(r)})")
    if result.missing:
        m = np.array([[b.x, b.y] for b in result.missing])
        ax.plot(m[:, 0], m[:, 1], "D", mfc="none", color="tab:red", ms=9, label="missing")
    x0, x1, y0, y1 = field
    ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], ":", color="k", lw=0.8, label="field")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"survey: {len(result.beacons)} beacons, {len(result.rejected)} candidates rejected")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run_survey(job: SurveyJob) -> str:
    """Run the job; returns a summary (several lines). Raises ValueError (naming the input) on bad input."""
    if (job.initial_pose is None) == (job.known_map is None):
        raise ValueError("give exactly one of --initial-pose X,Y,THETA (fixes the map frame at the start) and "
                         "--map KNOWN.yaml (its beacons anchor the frame)")
    if not (math.isfinite(job.radius) and job.radius >= 0):
        raise ValueError(f"--radius: expected a finite number >= 0 (m; 0 = flat reflectors), got {job.radius}")
    known = load_map(job.known_map) if job.known_map is not None else None
    try:
        src = read_recording(job.source, job.scan_topic, job.scan_period)
    except RecordingError as e:
        raise ValueError(str(e)) from None
    frames = resolve_frames(src, job.laser_mount, job.base_frame, job.odom_frame, job.odom_topic)
    odometry = frames.odometry
    if odometry is None or len(odometry) < 2:
        raise ValueError(f"{job.source}: no wheel odometry found (no nav_msgs/Odometry topic, no odom -> base "
                         "transform in /tf); the survey needs it (--odom-topic, --odom-frame / --base-frame name it)")
    model = lidar_for(src.first, frames.laser_mount, job.range_sigma, None, src.noise)
    gate = resolve_intensity_gate(job.min_intensity, src.scans)
    min_intensity = float(gate["min_intensity"] or 0.0)
    if job.radius == 0 and min_intensity <= 0:
        raise ValueError(f"--radius 0 (flat reflectors) needs an intensity gate: {_describe_gate(gate)}; give "
                         "--min-intensity")
    settings = SurveySettings(radius=float(job.radius), min_intensity=min_intensity,
                              max_range=job.max_range, odom_error=float(job.odom_error))
    localize_first = None
    known_cov = None
    if known is not None:
        from beaconloc.pipeline.localizer import Localizer, LocalizerSettings

        loc = Localizer(known, model, LocalizerSettings(range_sigma=job.range_sigma, min_intensity=min_intensity))

        def localize_first(scan):
            fix = loc.localize(scan)
            return fix.pose if fix.status == "ok" else None

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    with Progress(TextColumn("surveying"), BarColumn(), MofNCompleteColumn(), console=Console(stderr=True),
                  disable=not job.progress, transient=True) as bar:
        task = bar.add_task("scans", total=src.count)
        res = survey(src.scans(), odometry, model, settings, initial_pose=job.initial_pose, known=known,
                     known_cov=known_cov, localize_first=localize_first,
                     progress=lambda n: bar.advance(task, n))
    p = res.poses[np.all(np.isfinite(res.poses[:, 1:3]), axis=1)]
    field = (float(p[:, 1].min()) - FIELD_MARGIN, float(p[:, 1].max()) + FIELD_MARGIN,
             float(p[:, 2].min()) - FIELD_MARGIN, float(p[:, 2].max()) + FIELD_MARGIN)
    if known is not None and known.field is not None:
        kx0, kx1, ky0, ky1 = known.field.bounds
        field = (min(field[0], kx0), max(field[1], kx1), min(field[2], ky0), max(field[3], ky1))
    summary = {"source": str(job.source), "frame": res.frame, "radius": job.radius,
               "known_map": job.known_map, "new": [b.id for b in res.new], "moved": [b.id for b in res.moved],
               "missing": [m.id for m in res.missing], "rejected_candidates": len(res.rejected),
               "laser_mount": [round(float(v), 6) for v in frames.laser_mount],
               "laser_mount_source": frames.laser_mount_source, "odometry_source": frames.odometry_source,
               "min_intensity": min_intensity, "intensity_gate": gate["source"],
               "max_range": round(float(res.stats["max_range"]), 3), "key_scans": res.stats["key_scans"],
               "frame_sigma": res.stats["frame_sigma"],
               "scans": res.stats["scans"], "seconds": round(res.stats["seconds"], 3)}
    job.out.parent.mkdir(parents=True, exist_ok=True)
    write_map_yaml(job.out, res, f"survey of {Path(job.source).name}", field,
                   known.walls if known is not None else None, summary)
    files = [str(job.out)]
    if job.plot:
        files.append(str(plot_survey(job.out.with_name("survey.png"), res, field, known)))
    lines = [f"laser mount {', '.join(f'{v:g}' for v in frames.laser_mount)} ({frames.laser_mount_source}); "
             f"odometry: {frames.odometry_source}; {_describe_gate(gate)}; detections to {res.stats['max_range']:.2f} m",
             f"{res.stats['scans']} scans ({res.stats['key_scans']} key scans), {res.stats['detections']} detections: "
             f"{len(res.beacons)} beacons "
             f"({len(res.new)} new, {len(res.moved)} moved, "
             f"{sum(b.status == 'kept' for b in res.beacons)} kept), {len(res.missing)} missing, "
             f"{len(res.rejected)} candidates rejected, in {res.stats['seconds']:.1f} s"]
    for b in res.moved:
        lines.append(f"moved {b.id}: {1e3 * float(np.hypot(*b.displacement)):.1f} mm "
                     f"({b.mahalanobis:.1f} sigma) from ({b.known[0]:g}, {b.known[1]:g})")
    for m in res.missing:
        lines.append(f"missing {m.id} at ({m.x:g}, {m.y:g}): in clear view in {m.n_view} scans, never seen")
    lines.append("wrote " + ", ".join(files))
    return "\n".join(lines)
