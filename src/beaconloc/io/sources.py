"""Scan sources for ``localize``: ROS recordings (ROS 2 bag folder, bare .mcap/.db3, ROS 1 .bag), and
numpy scan arrays (``.npy``: the Skoltech Eurobot layout, :mod:`beaconloc.io.skoltech`).

``read_recording(path)`` gives a :class:`ScanSource`: the scans in order, their count when known, the
recording's odometry (for tracking) and a LiDAR model for the scans' geometry. The LiDAR's noise is,
in this order: ``--range-sigma`` (constant), a named preset's, the source's own (Skoltech .npy:
:data:`beaconloc.io.skoltech.RANGE_SIGMA`), the preset whose geometry the scans match (ray count and
increment), else 1 cm constant.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Optional

import numpy as np

from beaconloc.io.recording import RecordingError, open_recording
from beaconloc.model.scan import Scan, lidar_from_scan
from beaconloc.model.sensors import LIDAR_PRESETS, LidarModel, RangeNoise, lidar_preset


class SourceError(ValueError):
    """A source that cannot be read as scans; the message names the path."""


@dataclass
class ScanSource:
    path: Path
    scans: Callable[[], Iterator[Scan]]   # a fresh iterator of the scans, in order
    count: Optional[int]
    odometry: Callable[[Optional[str]], Optional[np.ndarray]]  # (M, 6) [stamp, x, y, theta, v, omega] or None
    first: Scan
    noise: Optional[RangeNoise] = None  # the source's own range-noise model (None: see lidar_for)
    transforms: Optional[Callable[[], object]] = None  # the recording's /tf + /tf_static (io.tf.TransformBuffer)


def matching_preset(scan: Scan) -> Optional[LidarModel]:
    """The LiDAR preset with this scan's ray count and angle increment, if any."""
    for name in LIDAR_PRESETS:
        p = lidar_preset(name)
        if p.n_rays == scan.n_rays and abs(p.angle_increment - scan.angle_increment) < 1e-6:
            return p
    return None


def lidar_for(scan: Scan, laser_mount=(0.0, 0.0, 0.0), range_sigma: float | None = None,
              preset: str | None = None, source_noise: RangeNoise | None = None) -> LidarModel:
    """The LiDAR model localize uses for scans like ``scan`` (geometry from the scan itself); noise:
    ``range_sigma``, else the ``preset``'s, else ``source_noise`` (a source that knows its sensor),
    else the matching preset's, else 1 cm."""
    if range_sigma is not None:
        noise = RangeNoise(constant=range_sigma)
        name = "recording"
    elif preset is None and source_noise is not None:
        noise = source_noise
        name = "recording"
    else:
        p = lidar_preset(preset) if preset else matching_preset(scan)
        noise = p.noise if p is not None else RangeNoise(constant=0.01)
        name = p.name if p is not None else "recording"
    return lidar_from_scan(scan, laser_mount, noise, name)


def _open_npy(p: Path, scan_period: float | None) -> ScanSource:
    """A ``.npy`` scans array (Skoltech layout, recognised from shape/dtype; odometry from the
    ``odom_coords*.npy`` beside it). ``scan_period`` (s) spaces the stamps (default 0.1 s)."""
    from beaconloc.io.skoltech import (
        DEFAULT_FRAME_PERIOD,
        RANGE_SIGMA,
        SkoltechError,
        load_skoltech,
    )

    try:
        rec = load_skoltech(p, DEFAULT_FRAME_PERIOD if scan_period is None else scan_period)
    except SkoltechError as e:
        raise SourceError(str(e)) from None
    if not rec.scans:
        raise SourceError(f"{p}: no scans")
    odom = rec.odometry
    return ScanSource(p, lambda: iter(rec.scans), len(rec.scans), lambda topic=None: odom, rec.scans[0],
                      noise=RangeNoise(constant=RANGE_SIGMA))


def read_recording(path, scan_topic: str | None = None, scan_period: float | None = None) -> ScanSource:
    """The scans of ``path``; ``scan_period`` (s) is the time between scans for sources that do not
    record stamps (``.npy``), ignored otherwise."""
    p = Path(path)
    if not p.exists():
        raise SourceError(f"{p}: no such file or folder")
    if p.is_file() and p.suffix.lower() == ".npy":
        return _open_npy(p, scan_period)
    try:
        rec = open_recording(p)
        topics = rec.topics()
        it = rec.scans(scan_topic)
        first = next(it, None)
    except RecordingError as e:
        raise SourceError(str(e)) from None
    if first is None:
        raise SourceError(f"{p}: the scan topic has no messages")
    chosen = scan_topic or next(t for t, ty in topics.items() if ty == "sensor_msgs/msg/LaserScan")

    def scans() -> Iterator[Scan]:
        return rec.scans(scan_topic)

    def odometry(topic: str | None = None):
        try:
            return rec.odometry(topic)
        except RecordingError:
            if topic is not None:
                raise
            return None

    return ScanSource(p, scans, rec.message_count(chosen), odometry, first, transforms=rec.transforms)


__all__ = ["ScanSource", "SourceError", "read_recording", "lidar_for", "matching_preset"]
