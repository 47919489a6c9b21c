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

from beaconloc.sensors import LidarModel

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
