"""Sensor models: 2D LiDAR geometry, timing, no-return encoding and range noise.

A LiDAR scan has ``n_rays`` rays; ray ``i`` points at ``angle_min + i * angle_increment`` (rad,
counter-clockwise, in the laser frame) and is measured at ``i * time_increment`` seconds after the
scan stamp, with ``time_increment = scan_period / n_rays`` (rays one after another over the period).
``T_base_laser = (x, y, yaw)`` is the laser's mounting on the robot base. Returns outside
``[range_min, range_max]`` are not returns; a sensor writes ``no_return`` (e.g. -1 for SimTwo, 0 for
YDLIDAR, +inf in a ROS LaserScan) where it saw nothing.

Range noise (metres, std):  sigma(r) = constant + proportional * r + exp_scale * exp(exp_rate * r).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class RangeNoise:
    """Range-noise standard deviation sigma(r) = constant + proportional*r + exp_scale*exp(exp_rate*r)."""

    constant: float = 0.0
    proportional: float = 0.0
    exp_scale: float = 0.0
    exp_rate: float = 0.0

    def sigma(self, r):
        r = np.asarray(r, dtype=float)
        s = self.constant + self.proportional * r
        if self.exp_scale:
            s = s + self.exp_scale * np.exp(self.exp_rate * r)
        return s

    @property
    def is_zero(self) -> bool:
        return self.constant == 0 and self.proportional == 0 and self.exp_scale == 0

    @classmethod
    def simtwo(cls) -> "RangeNoise":
        """SimTwo Robot Factory script's model: sigma(d) = 0.001524 exp(1.3103 d)."""
        return cls(exp_scale=0.001524, exp_rate=1.3103)

    @classmethod
    def parse(cls, text: str) -> "RangeNoise":
        """Parse ``none``, ``simtwo``, ``const:S``, ``prop:K`` or ``const:S,prop:K`` (metres)."""
        text = text.strip().lower()
        if text in ("none", "0", ""):
            return cls()
        if text == "simtwo":
            return cls.simtwo()
        kw = {}
        for part in text.split(","):
            key, _, val = part.partition(":")
            key = {"const": "constant", "constant": "constant", "prop": "proportional",
                   "proportional": "proportional"}.get(key.strip())
            if key is None:
                raise ValueError(f"unknown noise term in {text!r}: expected none, simtwo, const:S, prop:K")
            try:
                v = float(val)
            except ValueError:
                v = math.nan
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"noise {text!r}: {part.strip()!r}: expected a finite number >= 0 after the ':'")
            kw[key] = v
        return cls(**kw)


@dataclass(frozen=True)
class LidarModel:
    """A 2D scanning LiDAR: ray fan, range limits, timing, mounting, no-return value and noise."""

    name: str
    n_rays: int
    angle_min: float
    angle_increment: float
    range_min: float
    range_max: float
    scan_period: float
    no_return: float = math.inf
    T_base_laser: tuple = (0.0, 0.0, 0.0)
    noise: RangeNoise = field(default_factory=RangeNoise)
    has_intensity: bool = False

    @property
    def time_increment(self) -> float:
        """Time between rays (s): the period over the rays of a full-circle fan; for a partial fan
        (Hokuyo) the period over a full revolution of rays of this increment."""
        if self.full_circle:
            return self.scan_period / self.n_rays
        return self.scan_period * abs(self.angle_increment) / (2 * math.pi)

    @property
    def angle_max(self) -> float:
        return self.angle_min + (self.n_rays - 1) * self.angle_increment

    def angles(self) -> np.ndarray:
        """Ray angles in the laser frame (rad)."""
        return self.angle_min + self.angle_increment * np.arange(self.n_rays)

    def ray_times(self) -> np.ndarray:
        """Ray times after the scan stamp (s)."""
        return self.time_increment * np.arange(self.n_rays)

    @property
    def full_circle(self) -> bool:
        inc = abs(self.angle_increment)
        return inc * self.n_rays >= 2 * math.pi - 1.5 * inc

    def with_(self, **changes) -> "LidarModel":
        return replace(self, **changes)


def _simtwo() -> LidarModel:
    # SimTwo ranger2d: ray i at -180 + i * 360/359 deg (rays 0 and 359 both point backwards).
    return LidarModel("simtwo", 360, -math.pi, 2 * math.pi / 359, 0.0, 6.0, 0.2, no_return=-1.0,
                      noise=RangeNoise.simtwo())


def _ydlidar_x4() -> LidarModel:
    # ~5 kHz sampling at ~7 Hz: about 720 samples a revolution; 0 = no return.
    n = 720
    return LidarModel("ydlidar-x4", n, -math.pi, 2 * math.pi / n, 0.12, 10.0, 1.0 / 7.0, no_return=0.0,
                      noise=RangeNoise(constant=0.002, proportional=0.002))


def _hokuyo_270() -> LidarModel:
    # 1081 rays of 0.25 deg over 270 deg, 40 Hz-class timing (0.05 s a revolution of which 3/4 is used).
    return LidarModel("hokuyo-270", 1081, -0.75 * math.pi, math.radians(0.25), 0.02, 30.0, 0.05,
                      no_return=math.inf, noise=RangeNoise(constant=0.01), has_intensity=True)


LIDAR_PRESETS = {"simtwo": _simtwo, "ydlidar-x4": _ydlidar_x4, "hokuyo-270": _hokuyo_270}


def lidar_preset(name: str) -> LidarModel:
    """A LiDAR model by preset name (``simtwo``, ``ydlidar-x4``, ``hokuyo-270``)."""
    try:
        return LIDAR_PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown LiDAR preset {name!r}; choose one of {', '.join(LIDAR_PRESETS)}") from None


#: T_base_laser of the thesis's SimTwo robot: the LiDAR turned by pi, so that its ray 0 points along
#: the robot's +x (the ``simtwo`` preset's mounting in the thesis's scene, ``beaconloc thesis`` and
#: ``beaconloc simtwo``).
THESIS_T_BASE_LASER = (0.0, 0.0, math.pi)
