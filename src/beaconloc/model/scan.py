"""The scan: one LiDAR sweep as the pipeline carries it, and its normalisation at the input boundary.

``Scan`` mirrors sensor_msgs/LaserScan: ``stamp`` (s) is the time of ray 0; ray ``i`` is at
``angle_min + i * angle_increment`` (rad, laser frame, counter-clockwise) and measured at
``stamp + i * time_increment``; ``ranges`` (m) are as the source wrote them (any no-return
encoding); ``intensities`` may be empty. ``normalized_ranges`` turns every no-return encoding
(NaN, +-inf, 0, negative, outside [range_min, range_max], Hokuyo's 65.533-65.535 m error codes)
into NaN, the one "none" the rest of the pipeline knows.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from beaconloc.model.sensors import LidarModel, RangeNoise

#: Hokuyo URG/UTM error codes in metres (65533..65535 mm) - never a range.
HOKUYO_ERROR_MIN = 65.5325


@dataclass
class Scan:
    stamp: float
    ranges: np.ndarray
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    time_increment: float = 0.0
    scan_time: float = 0.0
    intensities: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame_id: str = "laser"

    def __post_init__(self):
        self.ranges = np.asarray(self.ranges, dtype=np.float64).reshape(-1)
        self.intensities = np.asarray(self.intensities, dtype=np.float64).reshape(-1)
        if self.intensities.size not in (0, self.ranges.size):
            raise ValueError(f"scan at {self.stamp}: {self.intensities.size} intensities for "
                             f"{self.ranges.size} ranges")

    @property
    def n_rays(self) -> int:
        return int(self.ranges.size)

    def angles(self) -> np.ndarray:
        return self.angle_min + self.angle_increment * np.arange(self.n_rays)

    def normalized_ranges(self) -> np.ndarray:
        """Ranges with every no-return encoding replaced by NaN."""
        return normalize_ranges(self.ranges, self.range_min, self.range_max)

    @classmethod
    def from_model(cls, model: LidarModel, stamp: float, ranges, intensities=None) -> "Scan":
        return cls(stamp=stamp, ranges=ranges, angle_min=model.angle_min,
                   angle_increment=model.angle_increment, range_min=model.range_min,
                   range_max=model.range_max, time_increment=model.time_increment,
                   scan_time=model.scan_period,
                   intensities=np.zeros(0) if intensities is None else intensities)


def normalize_ranges(ranges, range_min: float, range_max: float) -> np.ndarray:
    """NaN wherever a reading is not a return: non-finite, <= 0, outside [range_min, range_max],
    or a Hokuyo error code. Works on any shape."""
    r = np.array(ranges, dtype=np.float64, copy=True)
    lo = max(float(range_min), 0.0)
    hi = float(range_max) if math.isfinite(range_max) and range_max > 0 else np.inf
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(r) | (r <= 0.0) | (r < lo) | (r > hi) | (r >= HOKUYO_ERROR_MIN)
    r[bad] = np.nan
    return r


def lidar_from_scan(scan: Scan, laser_mount=(0.0, 0.0, 0.0), noise: RangeNoise | None = None,
                    name: str = "recording") -> LidarModel:
    """A LiDAR model from a scan's own geometry (a LaserScan carries it), with a mounting and noise.
    A geometry no fan can have (fewer than 3 rays, an angle increment of 0 or not finite, range_max
    <= range_min) is a ValueError naming the scan."""
    where = f"scan at {scan.stamp}" + (f" (frame {scan.frame_id!r})" if getattr(scan, "frame_id", "") else "")
    if scan.n_rays < 3:
        raise ValueError(f"{where}: {scan.n_rays} rays; a LaserScan needs at least 3 to localize from")
    if not (math.isfinite(scan.angle_min) and math.isfinite(scan.angle_increment) and scan.angle_increment != 0):
        raise ValueError(f"{where}: angle_min {scan.angle_min!r} and angle_increment {scan.angle_increment!r}: "
                         "expected finite angles and a non-zero increment")
    if not math.isfinite(scan.range_min) or math.isnan(scan.range_max) or \
            (scan.range_max > 0 and scan.range_max <= scan.range_min):
        raise ValueError(f"{where}: range_min {scan.range_min!r}, range_max {scan.range_max!r}: expected "
                         "a finite range_min below range_max")
    period = scan.scan_time if scan.scan_time > 0 else scan.time_increment * scan.n_rays
    return LidarModel(name, scan.n_rays, float(scan.angle_min), float(scan.angle_increment), float(scan.range_min),
                      float(scan.range_max) if scan.range_max > 0 else math.inf, float(period) if period > 0 else 0.1,
                      T_base_laser=tuple(float(v) for v in laser_mount),
                      noise=noise if noise is not None else RangeNoise(constant=0.01))
