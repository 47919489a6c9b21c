"""EKF tracking of the robot base pose T_map_base = (x, y, theta) with differential-drive odometry
and range/bearing beacon observations (algorithms.md sections 2 and 5; C++: beaconloc/ekf.hpp).

Symbols
    x = (x, y, theta)   state: base pose in the map frame;  P its 3x3 covariance
    d_l, d_r            wheel arc lengths over one odometry step (m) = ticks * 2 pi r / ticks_per_rev
    b                   wheel base (m)
    prediction          midpoint rule x <- f(x, d_l, d_r);  P <- F P F^T + G Q G^T
    Q (wheel arcs)      diag(k_left |d_l| + var_floor, k_right |d_r| + var_floor)   (the simulator's model)
    Q (velocity)        diag(sigma_v^2 dt, sigma_omega^2 dt) on (d = v dt, dtheta = omega dt)
    T_base_laser        laser mounting; the observation of beacon centre c is, with T_map_laser = T_map_base * T_base_laser,
                        r = |c - t_laser|,  phi = wrap(atan2(c - t_laser) - theta_laser)
    observations        array (n, 5): range, bearing, var_range, cov_range_bearing, var_bearing
                        (NaN range = bearing only, NaN bearing = range only)
    NIS                 nu^T S^-1 nu with S = H P H^T + R; gated at gate (2-dof chi-square threshold,
                        1-dof observations at the same tail probability)

All accepted observations of one update enter a single joint update linearised at the prior (Joseph
form). Bad input never reaches the state: non-finite odometry -> the step is refused (returns False),
bad observations -> status ``invalid``; wrong shapes -> ValueError.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from beaconloc import _core

__all__ = ["DiffDrive", "OdometryNoise", "VelocityNoise", "ObsStatus", "UpdateResult", "Ekf",
           "make_observations", "as_pose", "as_cov", "as_observations"]


@dataclass(frozen=True)
class DiffDrive:
    """Differential-drive geometry (defaults: the Robot@Factory Lite robot of the thesis)."""

    wheel_radius_left: float = 0.06884 / 2
    wheel_radius_right: float = 0.06884 / 2
    wheel_base: float = 0.186
    ticks_per_rev: int = 3840

    def __post_init__(self):
        for name in ("wheel_radius_left", "wheel_radius_right", "wheel_base"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"DiffDrive.{name} must be finite and > 0, got {v!r}")
        if not (int(self.ticks_per_rev) == self.ticks_per_rev and self.ticks_per_rev > 0):
            raise ValueError(f"DiffDrive.ticks_per_rev must be a positive integer, got {self.ticks_per_rev!r}")

    @property
    def tick_left(self) -> float:
        """Arc length of one left-wheel tick (m)."""
        return 2 * math.pi * self.wheel_radius_left / self.ticks_per_rev

    @property
    def tick_right(self) -> float:
        return 2 * math.pi * self.wheel_radius_right / self.ticks_per_rev


@dataclass(frozen=True)
class OdometryNoise:
    """Wheel-arc noise: each wheel's arc error has variance k * |d| (k in m^2/m) plus var_floor (m^2) per step."""

    k_left: float = 1e-4
    k_right: float = 1e-4
    var_floor: float = 0.0


@dataclass(frozen=True)
class VelocityNoise:
    """Velocity-input noise: var(v dt) = sigma_v^2 dt, var(omega dt) = sigma_omega^2 dt
    (sigma_v in m/sqrt(s), sigma_omega in rad/sqrt(s))."""

    sigma_v: float = 0.02
    sigma_omega: float = 0.02


class ObsStatus(enum.IntEnum):
    USED = 0          #: passed its gate and entered the update
    GATED = 1         #: rejected by the chi-square gate
    INVALID = 2       #: bad values (non-finite, negative, non-PD covariance, nothing measured)
    UNASSOCIATED = 3  #: its landmark is NaN (no beacon assigned)


@dataclass
class UpdateResult:
    n_used: int
    nis: np.ndarray      #: (n,) NIS of each observation against the prior (NaN if invalid/unassociated)
    status: np.ndarray   #: (n,) int8, ObsStatus values

    @property
    def n_rejected(self) -> int:
        return int(np.count_nonzero(self.status == ObsStatus.GATED))

    @property
    def n_invalid(self) -> int:
        return int(np.count_nonzero(self.status == ObsStatus.INVALID))


def as_pose(value, name: str = "pose") -> np.ndarray:
    """A finite (3,) float array (x, y, theta) or ValueError."""
    if type(value) is np.ndarray and value.shape == (3,) and value.dtype == np.float64 and value.flags.c_contiguous:
        if not all(map(math.isfinite, value.tolist())):   # the common case without numpy's reductions
            raise ValueError(f"{name} must be finite, got {value.tolist()}")
        return value
    a = np.asarray(value, dtype=np.float64).reshape(-1) if np.ndim(value) <= 1 else None
    if a is None or a.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers (x, y, theta), got shape {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return np.ascontiguousarray(a)


def as_cov(value, name: str = "cov") -> np.ndarray:
    """A (3, 3) float array; a (3,) input is taken as the diagonal (variances)."""
    a = np.asarray(value, dtype=np.float64)
    if a.shape == (3,):
        a = np.diag(a)
    if a.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3) or (3,) variances, got {a.shape}")
    return np.ascontiguousarray(a)


def make_observations(ranges, bearings, range_sigma, bearing_sigma, cov_range_bearing=0.0) -> np.ndarray:
    """Observation rows (n, 5) from ranges and bearings (NaN = not measured) and their sigmas
    (scalars or per observation)."""
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    b = np.asarray(bearings, dtype=np.float64).reshape(-1)
    if r.shape != b.shape:
        raise ValueError(f"ranges {r.shape} and bearings {b.shape} must have the same length")
    out = np.empty((r.size, 5))
    out[:, 0] = r
    out[:, 1] = b
    out[:, 2] = np.broadcast_to(np.asarray(range_sigma, dtype=np.float64), r.shape) ** 2
    out[:, 3] = np.broadcast_to(np.asarray(cov_range_bearing, dtype=np.float64), r.shape)
    out[:, 4] = np.broadcast_to(np.asarray(bearing_sigma, dtype=np.float64), r.shape) ** 2
    return out


def as_observations(observations) -> np.ndarray:
    """Observation rows as a C-contiguous (n, 5) float array, or ValueError."""
    o = np.asarray(observations, dtype=np.float64)
    if o.ndim == 1 and o.size == 0:
        o = o.reshape(0, 5)
    if o.ndim != 2 or o.shape[1] != 5:
        raise ValueError("observations must have shape (n, 5): range, bearing, var_range, cov_range_bearing, "
                         f"var_bearing; got {o.shape}")
    return np.ascontiguousarray(o)


def _as_obs(observations, landmarks):
    o = as_observations(observations)
    lm = np.asarray(landmarks, dtype=np.float64)
    if lm.size == 0 and o.shape[0] == 0:
        lm = lm.reshape(0, 2)
    if lm.shape != (o.shape[0], 2):
        raise ValueError(f"landmarks must have shape ({o.shape[0]}, 2), one beacon centre per observation "
                         f"(NaN = not associated); got {lm.shape}")
    return o, np.ascontiguousarray(lm)


def _gate(gate) -> float:
    g = float(gate)
    if math.isnan(g) or g <= 0:
        raise ValueError(f"gate must be a chi-square threshold > 0 (e.g. 9.21) or inf, got {gate!r}")
    return g


class Ekf:
    """EKF on T_map_base; numpy in and out. See the module docstring for the model."""

    def __init__(self, pose, cov, odometry_noise: OdometryNoise = OdometryNoise(),
                 velocity_noise: VelocityNoise = VelocityNoise(), robot: DiffDrive = DiffDrive()):
        self.odometry_noise = odometry_noise
        self.velocity_noise = velocity_noise
        self.robot = robot
        self._ekf = _core.Ekf(as_pose(pose), as_cov(cov))

    @property
    def core(self):
        """The compiled ``_core.Ekf`` (for batch calls such as ``_core.predict_track``)."""
        return self._ekf

    @property
    def pose(self) -> np.ndarray:
        """(3,) T_map_base = (x, y, theta), theta in (-pi, pi]."""
        return self._ekf.pose

    @property
    def cov(self) -> np.ndarray:
        """(3, 3) covariance of (x, y, theta)."""
        return self._ekf.cov

    def reset(self, pose, cov) -> None:
        self._ekf.reset(as_pose(pose), as_cov(cov))

    def predict_arcs(self, d_left: float, d_right: float, wheel_base: float | None = None) -> bool:
        """Odometry step from wheel arcs (m). False (state unchanged) if an arc is not finite."""
        n = self.odometry_noise
        b = self.robot.wheel_base if wheel_base is None else float(wheel_base)
        return self._ekf.predict_arcs(float(d_left), float(d_right), b, n.k_left, n.k_right, n.var_floor)

    def predict_ticks(self, d_ticks_left, d_ticks_right, robot: DiffDrive | None = None) -> bool:
        """Odometry step from encoder tick increments (counts since the last step)."""
        robot = self.robot if robot is None else robot
        dl = float(d_ticks_left) * robot.tick_left
        dr = float(d_ticks_right) * robot.tick_right
        return self.predict_arcs(dl, dr, robot.wheel_base)

    def predict_velocity(self, v: float, omega: float, dt: float) -> bool:
        """Velocity step (v m/s, omega rad/s held for dt s). False if not finite or dt < 0."""
        n = self.velocity_noise
        return self._ekf.predict_velocity(float(v), float(omega), float(dt), n.sigma_v, n.sigma_omega)

    def update(self, observations, landmarks, T_base_laser=(0.0, 0.0, 0.0), gate: float = 9.21) -> UpdateResult:
        """Gated joint update with observations (n, 5) of the beacon centres landmarks (n, 2)."""
        o, lm = _as_obs(observations, landmarks)
        used, nis, status = self._ekf.update(o, lm, as_pose(T_base_laser, "T_base_laser"), _gate(gate))
        return UpdateResult(int(used), nis, status)

    def run_arcs(self, arcs, observations, landmarks, T_base_laser=(0.0, 0.0, 0.0), gate: float = 9.21):
        """Batch: for each step k, predict_arcs(*arcs[k]) then update(observations[k], landmarks[k]).

        arcs (K, 2); observations (K, M, 5); landmarks (K, M, 2) with NaN rows as padding.
        Returns (poses (K, 3), covs (K, 3, 3), nis (K, M), status (K, M), predict_ok (K,)).
        """
        a = np.ascontiguousarray(np.asarray(arcs, dtype=np.float64))
        if a.ndim != 2 or a.shape[1] != 2:
            raise ValueError(f"arcs must have shape (K, 2), got {a.shape}")
        o = np.ascontiguousarray(np.asarray(observations, dtype=np.float64))
        lm = np.ascontiguousarray(np.asarray(landmarks, dtype=np.float64))
        K = a.shape[0]
        if o.ndim != 3 or o.shape[0] != K or o.shape[2] != 5:
            raise ValueError(f"observations must have shape ({K}, M, 5), got {o.shape}")
        if lm.shape != (K, o.shape[1], 2):
            raise ValueError(f"landmarks must have shape ({K}, {o.shape[1]}, 2), got {lm.shape}")
        n = self.odometry_noise
        return self._ekf.run_arcs(a, o, lm, self.robot.wheel_base, n.k_left, n.k_right, n.var_floor,
                                  as_pose(T_base_laser, "T_base_laser"), _gate(gate))


def predict_observations(T_map_base, T_base_laser, landmarks):
    """Predicted (range, bearing) (n, 2) of beacon centres (n, 2) and the Jacobians (n, 2, 3)."""
    lm = np.ascontiguousarray(np.asarray(landmarks, dtype=np.float64))
    if lm.ndim != 2 or lm.shape[1] != 2:
        raise ValueError(f"landmarks must have shape (n, 2), got {lm.shape}")
    return _core.predict_observations(as_pose(T_map_base, "T_map_base"), as_pose(T_base_laser, "T_base_laser"), lm)


def chi2_gate(tail: float = 0.01, dof: int = 2) -> float:
    """The chi-square threshold with upper-tail probability ``tail`` for ``dof`` degrees of freedom
    (``chi2_gate(0.01)`` = 9.21, the default gate)."""
    if not (0 < tail < 1):
        raise ValueError(f"tail must be in (0, 1), got {tail!r}")
    if int(dof) != dof or dof < 1:
        raise ValueError(f"dof must be a positive integer, got {dof!r}")
    return _core.chi2_quantile_upper(int(dof), float(tail))


__all__ += ["predict_observations", "chi2_gate"]
