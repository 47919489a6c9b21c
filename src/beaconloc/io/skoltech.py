"""Reader of the Skoltech Eurobot 2018 Hokuyo recordings (``laser_scans*.npy`` + ``odom_coords*.npy``).

Layout (the team's ``eurobot_tests`` files; see ``shared/data/skoltech-eurobot-2018/README.md``):

- scans: float (N, 1081, 2) or one scan (1081, 2); ``[..., 0]`` = range (mm, 1 mm quantised),
  ``[..., 1]`` = raw intensity. Beam ``i`` is at ``ANGLE_MIN + i * ANGLE_INCREMENT`` =
  -135 deg + 0.25 deg * i in the laser frame (beam 540 on the laser's +x, counter-clockwise).
  ``NO_RETURN_MM`` = 65533 (intensity 0) where the beam saw nothing.
- odometry: float (N, 3) ``[x (m), y (m), yaw (rad)]`` at the scans' instants, in the odometry frame;
  ``yaw`` is wrapped into [0, pi/2) and is unwrapped here with period pi/2 (valid while the robot
  turns less than 45 deg between two frames).

Timing is not recorded. Symbols of the resulting :class:`~beaconloc.model.scan.Scan`:

- ``frame_period`` (s, default ``DEFAULT_FRAME_PERIOD`` = 0.1, i.e. 10 Hz; ``localize
  --scan-period``): scan ``k`` has ``stamp = start_stamp + k * frame_period``. The README says 10 or
  20 Hz; the data prefer 10 Hz: deskewing the spin frames with the turn rate this period implies
  tightens the spin centre (std ~5 mm), 20 Hz over-corrects (~15 mm; ``bench/eval_skoltech.py``);
- ``revolution_period`` (s, default 0.025): the Hokuyo's mirror revolution (the 1081-beam,
  270-deg models turn at 40 Hz, the recording kept one scan in 2 or 4); it gives
  ``time_increment = revolution_period * 0.25 deg / 360 deg`` between beams and ``scan_time``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from beaconloc.model.scan import Scan

__all__ = ["ANGLE_MIN", "ANGLE_INCREMENT", "N_RAYS", "NO_RETURN_MM", "RANGE_MIN", "RANGE_MAX", "RANGE_SIGMA",
           "DEFAULT_FRAME_PERIOD", "DEFAULT_REVOLUTION_PERIOD", "SkoltechError", "SkoltechRecording",
           "is_skoltech_array", "scans_from_array", "odometry_from_array", "load_skoltech", "odometry_path_for"]

N_RAYS = 1081
ANGLE_MIN = math.radians(-135.0)
ANGLE_INCREMENT = math.radians(0.25)
NO_RETURN_MM = 65533.0
#: Range limits of the scans (m): the Hokuyo UST/UTM class (recorded returns lie in 0.59-6.4 m).
RANGE_MIN = 0.06
RANGE_MAX = 30.0
#: Range noise of one beam (m) for localizing these recordings: the RMS circle-fit residual of the
#: worse of the two beacons over the still frames 0-44 (11.8 mm; 9.8 mm pooled over both,
#: ``python -m bench.eval_skoltech``). The residuals are mostly systematic (the range profile of the
#: retro-reflective tape), so the per-beam sigma must cover the worse beacon: with 10 mm its fits
#: fail the detector's 3-sigma residual gate and two-beacon fixes fail the solver's consistency tests.
RANGE_SIGMA = 0.012
DEFAULT_FRAME_PERIOD = 0.1
DEFAULT_REVOLUTION_PERIOD = 0.025
YAW_PERIOD = math.pi / 2


class SkoltechError(ValueError):
    """A file that is not a Skoltech scans/odometry array; the message names the path."""


def is_skoltech_array(shape, dtype) -> bool:
    """Whether an array of this shape/dtype has the scans layout ((N,) 1081 x 2, real numbers)."""
    shape = tuple(shape)
    dt = np.dtype(dtype)
    real = np.issubdtype(dt, np.floating) or (np.issubdtype(dt, np.integer) and dt != np.bool_)
    return (real and len(shape) in (2, 3)
            and shape[-2:] == (N_RAYS, 2) and (len(shape) == 2 or shape[0] >= 1))


def _check_period(name: str, v: float) -> float:
    v = float(v)
    if not (math.isfinite(v) and v > 0):
        raise SkoltechError(f"{name} must be a positive number of seconds, got {v!r}")
    return v


def scans_from_array(a, frame_period: float = DEFAULT_FRAME_PERIOD, start_stamp: float = 0.0,
                     revolution_period: float = DEFAULT_REVOLUTION_PERIOD, where: str = "<array>") -> list[Scan]:
    """Scans (metres, intensities, stamps ``start_stamp + k * frame_period``) from a (N, 1081, 2) or
    (1081, 2) array. No-return beams (65533 mm and beyond, and anything non-finite or <= 0 m after the
    conversion) become +inf."""
    a = np.asarray(a)
    if not is_skoltech_array(a.shape, a.dtype):
        raise SkoltechError(f"{where}: expected a numeric array of shape (N, {N_RAYS}, 2) or ({N_RAYS}, 2) "
                            f"[range mm, intensity], got {a.dtype} {a.shape}")
    frame_period = _check_period("frame_period", frame_period)
    revolution_period = _check_period("revolution_period", revolution_period)
    if not math.isfinite(float(start_stamp)):
        raise SkoltechError(f"start_stamp must be finite, got {start_stamp!r}")
    a = a.reshape(-1, N_RAYS, 2).astype(np.float64, copy=False)
    r_mm = a[:, :, 0]
    inten = np.array(a[:, :, 1], dtype=np.float64)
    r_m = r_mm / 1000.0
    with np.errstate(invalid="ignore"):
        none = (~np.isfinite(r_m) | (r_m <= 0) | (np.abs(r_mm - NO_RETURN_MM) < 0.5) | (r_mm > NO_RETURN_MM))
    ranges = np.where(none, np.inf, r_m)
    inten[~np.isfinite(inten) | none] = 0.0
    dt = revolution_period * ANGLE_INCREMENT / (2 * math.pi)
    return [Scan(stamp=float(start_stamp) + k * frame_period, ranges=ranges[k], angle_min=ANGLE_MIN,
                 angle_increment=ANGLE_INCREMENT, range_min=RANGE_MIN, range_max=RANGE_MAX,
                 time_increment=dt, scan_time=revolution_period, intensities=inten[k], frame_id="laser")
            for k in range(ranges.shape[0])]


def odometry_from_array(o, stamps, where: str = "<array>") -> np.ndarray:
    """(N, 3) [x, y, yaw mod pi/2] -> (N, 6) [stamp, x, y, theta, v, omega] (the recording layout of
    :meth:`beaconloc.io.recording.Recording.odometry`): yaw unwrapped with period pi/2 then wrapped to
    (-pi, pi]; v (m/s, along the heading) and omega (rad/s) by backward differences (0 for the first row)."""
    o = np.asarray(o)
    stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
    if o.ndim != 2 or o.shape[1] != 3 or not np.issubdtype(o.dtype, np.number):
        raise SkoltechError(f"{where}: expected a numeric array of shape (N, 3) [x m, y m, yaw rad], "
                            f"got {o.dtype} {o.shape}")
    if o.shape[0] != stamps.size:
        raise SkoltechError(f"{where}: {o.shape[0]} odometry rows for {stamps.size} scans")
    o = o.astype(np.float64)
    if not np.isfinite(o).all():
        raise SkoltechError(f"{where}: odometry has non-finite values")
    yaw = np.unwrap(o[:, 2], period=YAW_PERIOD)
    theta = np.mod(yaw + math.pi, 2 * math.pi) - math.pi
    theta[theta == -math.pi] = math.pi
    v = np.zeros(len(o))
    w = np.zeros(len(o))
    if len(o) > 1:
        dt = np.diff(stamps)
        if not (dt > 0).all():
            raise SkoltechError(f"{where}: stamps must increase")
        d = np.diff(o[:, :2], axis=0)
        mid = yaw[:-1] + 0.5 * np.diff(yaw)
        v[1:] = (d[:, 0] * np.cos(mid) + d[:, 1] * np.sin(mid)) / dt
        w[1:] = np.diff(yaw) / dt
    return np.column_stack([stamps, o[:, 0], o[:, 1], theta, v, w])


def odometry_path_for(scans_path) -> Optional[Path]:
    """``odom_coordsK.npy`` beside ``laser_scansK.npy`` (None if the name does not follow the pattern)."""
    p = Path(scans_path)
    if not p.name.startswith("laser_scans"):
        return None
    return p.with_name("odom_coords" + p.name[len("laser_scans"):])


@dataclass
class SkoltechRecording:
    """A loaded recording: its scans and, when ``odom_coords*.npy`` is beside it, its odometry (N, 6)."""

    path: Path
    scans: list
    odometry: Optional[np.ndarray]
    odometry_path: Optional[Path]

    def __iter__(self) -> Iterator[Scan]:
        return iter(self.scans)

    def __len__(self) -> int:
        return len(self.scans)

    @property
    def ranges(self) -> np.ndarray:
        """(N, 1081) ranges (m, +inf = none)."""
        return np.stack([s.ranges for s in self.scans])

    @property
    def intensities(self) -> np.ndarray:
        return np.stack([s.intensities for s in self.scans])


def _load_npy(path: Path, what: str) -> np.ndarray:
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise SkoltechError(f"{path}: not a readable .npy {what} array ({e})") from None


def load_skoltech(path, frame_period: float = DEFAULT_FRAME_PERIOD, start_stamp: float = 0.0,
                  revolution_period: float = DEFAULT_REVOLUTION_PERIOD, odometry_path=None) -> SkoltechRecording:
    """Load ``laser_scans*.npy`` (and ``odom_coords*.npy`` beside it, or ``odometry_path``)."""
    p = Path(path)
    if not p.is_file():
        raise SkoltechError(f"{p}: no such file")
    scans = scans_from_array(_load_npy(p, "scans"), frame_period, start_stamp, revolution_period, where=str(p))
    op = Path(odometry_path) if odometry_path is not None else odometry_path_for(p)
    odom = None
    if op is not None and op.is_file():
        odom = odometry_from_array(_load_npy(op, "odometry"), [s.stamp for s in scans], where=str(op))
    elif odometry_path is not None:
        raise SkoltechError(f"{op}: no such file")
    else:
        op = None
    return SkoltechRecording(p, scans, odom, op)
