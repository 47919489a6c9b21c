"""Beacon detection in a LiDAR scan: runs of neighbouring returns, known-radius circle fit, clutter rejection.

Symbols (laser frame, metres, radians, counter-clockwise; the C++ header ``beaconloc/detect.hpp``
has the full model):

- ``z_k`` range of ray ``k`` (NaN = no return), ``u_k = (cos theta_k, sin theta_k)`` its direction;
- ``R`` beacon radius, ``c = (x, y)`` beacon centre; ``rho_k(c) = u_k.c - sqrt((u_k.c)^2 - |c|^2 + R^2)``;
- the fit minimises ``chi2 = sum_k (z_k - rho_k(c))^2 / sigma_k^2``, ``sigma_k = max(noise.sigma(z_k), min_sigma)``;
- ``cov_xy`` = Sigma_c ~ ``(J^T W J)^-1``; ``range = |c|``, ``bearing = atan2(y, x)``, ``cov`` their 2x2 covariance;
- ``W(r) = 2 asin(R / r)`` the angular width a cylinder subtends; runs far wider (walls, boxes, bigger
  cylinders) or narrower (legs; unless bordered by a closer return: ``occluded``) are rejected, as are
  runs with fewer than ``min_points`` returns, a chi2 beyond the chi-square quantile of
  ``dof = max(n - 2, 1)`` at ``max_residual`` sigmas (``rms_residual = sqrt(chi2 / dof)`` is reported) or, when ``min_intensity > 0``, a mean intensity below it.

A beacon straddling the seam of a full-circle fan (e.g. SimTwo's rays 359 and 0) is one run:
``first_ray > last_ray`` then.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from beaconloc import _core
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel, RangeNoise

__all__ = ["DetectorConfig", "Detections", "detect", "detect_batch", "normalize_ranges"]


@dataclass
class DetectorConfig:
    """Tuning of the detector (mirrors C++ ``beaconloc::DetectorConfig``).

    radius: beacon radius R (m), 0 = point / flat reflector. noise: range-noise model of one ray.
    min_sigma: floor of a ray's sigma (m). max_jump, jump_sigmas: neighbouring returns stay in one run
    when ``|dz| <= max_jump + jump_sigmas * sqrt(sigma_i^2 + sigma_j^2)``. max_gap: missing rays allowed
    inside a run. min_points: fewest returns of a beacon. max_residual: residual gate in sigmas
    (chi2 <= chi-square quantile of dof n - 2 at this normal quantile; 3 rejects 0.13 % of true beacons).
    width_tolerance: a run's span must lie in ``[(1-tol) W - 2 d, (1+tol) W + d]`` (d = ray spacing).
    reflector_width: widest flat reflector (radius 0 only, m). min_intensity: > 0 gates on the run's
    mean intensity. min_ray_intensity: > 0 drops rays dimmer than it before segmentation (a taped
    beacon standing in front of a wall at its own range is a run of its own). max_iterations:
    Gauss-Newton iterations. bias_correction: radius > 0: the centre with the fit's second-order range
    bias removed (the least-squares centre is up to ~sigma^2 / 2R short with few rays; ``detect.hpp``);
    off by default, on in the survey.
    """

    radius: float = 0.05
    noise: RangeNoise = field(default_factory=lambda: RangeNoise(constant=0.005))
    min_sigma: float = 0.001
    max_jump: float = 0.05
    jump_sigmas: float = 3.0
    max_gap: int = 1
    min_points: int = 2
    max_residual: float = 3.0
    width_tolerance: float = 0.5
    reflector_width: float = 0.10
    min_intensity: float = 0.0
    min_ray_intensity: float = 0.0
    max_iterations: int = 10
    bias_correction: bool = False

    @classmethod
    def for_lidar(cls, model: LidarModel, radius: float, max_range: float | None = None,
                  min_intensity: float = 0.0) -> "DetectorConfig":
        """Values for a sensor: its noise model; ``min_points`` ~60 % of the rays a beacon of this radius
        gives at ``max_range`` (default min(range_max, 4 m)), clipped to 2..5; ``max_gap`` 2 for fans
        finer than 0.5 deg (they drop more single rays), else 1; ``min_intensity`` gates both each ray
        (``min_ray_intensity``) and the run's mean."""
        if not (math.isfinite(radius) and radius >= 0):
            raise ValueError(f"radius must be finite and >= 0, got {radius}")
        inc = abs(model.angle_increment)
        far = min(model.range_max, 4.0) if max_range is None else float(max_range)
        if not (far > 0 and math.isfinite(far)):
            raise ValueError(f"max_range must be finite and > 0, got {max_range}")
        if radius > 0:
            expected = 2 * math.asin(min(1.0, radius / max(far, radius))) / inc
            min_points = int(min(5, max(2, math.floor(0.6 * expected))))
        else:
            min_points = 1
        return cls(radius=float(radius), noise=model.noise, min_points=min_points,
                   max_gap=2 if inc < math.radians(0.5) - 1e-12 else 1,
                   min_intensity=float(min_intensity), min_ray_intensity=float(min_intensity))

    def to_core(self) -> "_core.DetectorConfig":
        c = _core.DetectorConfig()
        for f in fields(self):
            if f.name == "noise":
                continue
            setattr(c, f.name, getattr(self, f.name))
        c.noise_constant = float(self.noise.constant)
        c.noise_proportional = float(self.noise.proportional)
        c.noise_exp_scale = float(self.noise.exp_scale)
        c.noise_exp_rate = float(self.noise.exp_rate)
        return c

    def to_dict(self) -> dict:
        return asdict(self)


_COLUMNS = ("range", "bearing", "cov", "x", "y", "cov_xy", "rms_residual", "width", "n_points",
            "first_ray", "last_ray", "mean_intensity", "time_offset", "quality", "occluded", "scan_index")


@dataclass
class Detections:
    """Detected beacons as numpy columns, one row per detection (laser frame).

    range, bearing: the centre (m, rad); cov (k, 2, 2): their covariance; x, y and cov_xy (k, 2, 2):
    the centre in Cartesian form; rms_residual, width (rad), n_points, first_ray, last_ray,
    mean_intensity, time_offset (s after the scan stamp), quality (0..1], occluded (bool),
    scan_index (the scan of a batch; 0 for one scan).
    """

    range: np.ndarray
    bearing: np.ndarray
    cov: np.ndarray
    x: np.ndarray
    y: np.ndarray
    cov_xy: np.ndarray
    rms_residual: np.ndarray
    width: np.ndarray
    n_points: np.ndarray
    first_ray: np.ndarray
    last_ray: np.ndarray
    mean_intensity: np.ndarray
    time_offset: np.ndarray
    quality: np.ndarray
    occluded: np.ndarray
    scan_index: np.ndarray

    @classmethod
    def _from_core(cls, packed) -> "Detections":
        """From the compiled side's packed buffers (floats, ints) (bindings' detection_columns): the
        columns are views of them (occluded a bool copy)."""
        f, i = packed
        k = i.size // 5
        f = np.asarray(f)
        i = np.asarray(i)
        return cls(range=f[0:k], bearing=f[k:2 * k], cov=f[2 * k:6 * k].reshape(k, 2, 2), x=f[6 * k:7 * k],
                   y=f[7 * k:8 * k], cov_xy=f[8 * k:12 * k].reshape(k, 2, 2), rms_residual=f[12 * k:13 * k],
                   width=f[13 * k:14 * k], n_points=i[0:k], first_ray=i[k:2 * k], last_ray=i[2 * k:3 * k],
                   mean_intensity=f[14 * k:15 * k], time_offset=f[15 * k:16 * k], quality=f[16 * k:17 * k],
                   occluded=i[3 * k:4 * k].astype(bool), scan_index=i[4 * k:5 * k])

    def __len__(self) -> int:
        return int(self.range.size)

    def for_scan(self, k: int) -> "Detections":
        """The detections of scan ``k`` of a batch."""
        m = self.scan_index == k
        return Detections(**{c: getattr(self, c)[m] for c in _COLUMNS})


def normalize_ranges(ranges, range_min: float = 0.0, range_max: float = math.inf) -> np.ndarray:
    """Compiled twin of :func:`beaconloc.model.scan.normalize_ranges`: NaN wherever a reading is not a return."""
    r = np.ascontiguousarray(ranges, dtype=np.float64)
    return _core.normalize_ranges(r, float(range_min), float(range_max))


def _full_circle(angles: np.ndarray) -> bool:
    n = angles.size
    if n < 2:
        return False
    step = abs(float(angles[-1] - angles[0])) / (n - 1)
    return step * n >= 2 * math.pi - 1.5 * step


def _as_1d(name: str, a, n: int | None = None) -> np.ndarray:
    arr = np.ascontiguousarray(a, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    if n is not None and arr.size != n:
        raise ValueError(f"{name}: expected {n} values (one per ray), got {arr.size}")
    return arr


def _angles(angles, n: int) -> np.ndarray:
    if angles is None:
        raise ValueError("angles: required with a ranges array (one angle per ray)")
    a = _as_1d("angles", angles, n)
    if not np.all(np.isfinite(a)):
        raise ValueError("angles: must be finite")
    return a


def detect(scan, angles=None, intensities=None, times=None, config: DetectorConfig | None = None,
           full_circle: bool | None = None, range_min: float = 0.0,
           range_max: float = math.inf) -> Detections:
    """Beacons in one scan.

    ``scan`` is a :class:`~beaconloc.model.scan.Scan` (angles, intensities, ray times, limits and
    full_circle come from it) or a 1-D ranges array with ``angles`` (one per ray, monotonic; deskewed
    scans need not be uniform), optional ``intensities`` and per-ray ``times`` (s after the stamp).
    Ranges are normalised (every no-return encoding -> none) with ``range_min`` / ``range_max``.
    ``full_circle`` defaults to whether the fan covers 360 deg.
    """
    config = DetectorConfig() if config is None else config
    if isinstance(scan, Scan):
        z = scan.normalized_ranges()
        n = z.size
        a = scan.angles() if angles is None else _angles(angles, n)
        if intensities is None and scan.intensities.size:
            intensities = scan.intensities
        if times is None and scan.time_increment:
            times = scan.time_increment * np.arange(n)
    else:
        z = _as_1d("ranges", scan)
        n = z.size
        a = _angles(angles, n)
        z = _core.normalize_ranges(z, float(range_min), float(range_max))
    inten = None if intensities is None else _as_1d("intensities", intensities, n)
    t = None if times is None else _as_1d("times", times, n)
    fc = _full_circle(a) if full_circle is None else bool(full_circle)
    return Detections._from_core(_core.detect_beacons(z, a, inten, t, fc, config.to_core()))


def detect_batch(ranges, angles, intensities=None, times=None, config: DetectorConfig | None = None,
                 full_circle: bool | None = None, range_min: float = 0.0,
                 range_max: float = math.inf) -> Detections:
    """Beacons in many scans of one fan, looped in C++.

    ranges (N, n) raw (normalised with range_min / range_max in C++), angles (n,), intensities (N, n)
    or None, times (n,) shared or (N, n) per scan, or None. ``scan_index`` says which scan each row is from.
    """
    config = DetectorConfig() if config is None else config
    z = np.ascontiguousarray(ranges, dtype=np.float64)
    if z.ndim != 2:
        raise ValueError(f"ranges: expected shape (n_scans, n_rays), got {z.shape}")
    n = z.shape[1]
    a = _angles(angles, n)
    inten = None
    if intensities is not None:
        inten = np.ascontiguousarray(intensities, dtype=np.float64)
        if inten.shape != z.shape:
            raise ValueError(f"intensities: expected shape {z.shape}, got {inten.shape}")
    t = None
    if times is not None:
        t = np.ascontiguousarray(times, dtype=np.float64)
        if t.shape not in ((n,), z.shape):
            raise ValueError(f"times: expected shape ({n},) or {z.shape}, got {t.shape}")
    fc = _full_circle(a) if full_circle is None else bool(full_circle)
    return Detections._from_core(_core.detect_batch(z, a, inten, t, fc, float(range_min),
                                                    float(range_max), config.to_core()))
