"""Differential-drive robot: kinematics, wheel encoders, and odometry with errors the user sets.

Symbols (metres, radians, seconds; poses T_map_base = (x, y, theta), REP-103)
  r_l, r_r        wheel radii;  b  wheel base (distance between the wheels' contact points)
  ppr             encoder ticks per wheel revolution
  phi_l, phi_r    cumulative wheel rotation angles;  w_l, w_r  wheel angular speeds (rad/s)
  d_l, d_r        arcs travelled by the wheels' contact points on the ground over a step
  v, omega        body velocities:  v = (w_l r_l + w_r r_r) / 2,  omega = (w_r r_r - w_l r_l) / b
  inverse         w_l = (v - omega b / 2) / r_l,   w_r = (v + omega b / 2) / r_r

The robot has NOMINAL parameters (``DiffDriveRobot.params``, what its odometry assumes; defaults = the
thesis AGV, mirroring ``beaconloc::DiffDriveParams``) and TRUE ones that differ by ``OdometryErrors``:
  systematic   r_l,true = s_l r_l,   r_r,true = s_r r_r,   b_true = s_b b        (scale factors)
  random       d = r_true * dphi + e,  e ~ N(0, k |r_true dphi|) per wheel and step (slip: the variance
               grows linearly with the distance travelled, independent of the step length)
  encoders     count the wheel rotation exactly, quantised: ticks = floor(phi ppr / (2 pi)), cumulative
  odometry     d_odo = dticks * 2 pi r_nominal / ppr, integrated with the nominal b by the midpoint rule
               of odometry.hpp:  d = (d_l + d_r)/2, dtheta = (d_r - d_l)/b,
               x += d cos(theta + dtheta/2), y += d sin(theta + dtheta/2), theta += dtheta
The true motion over a step of constant wheel speeds is the exact constant-curvature arc (``arc_poses``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np


def wrap(a):
    """Wrap angles to (-pi, pi]."""
    a = np.asarray(a, float)
    w = np.mod(a + np.pi, 2 * np.pi)
    w = np.where(w <= 0.0, w + 2 * np.pi, w) - np.pi
    return w if w.ndim else float(w)


def _finite_positive(name: str, v: float) -> float:
    v = float(v)
    if not math.isfinite(v) or v <= 0:
        raise ValueError(f"{name} must be a finite positive number, got {v!r}")
    return v


@dataclass(frozen=True)
class DiffDriveParams:
    """Wheel radii (m), wheel base (m) and encoder resolution; mirrors ``beaconloc::DiffDriveParams``."""

    wheel_radius_left: float = 0.06884 / 2.0
    wheel_radius_right: float = 0.06884 / 2.0
    wheel_base: float = 0.186
    ticks_per_rev: int = 3840

    def __post_init__(self):
        _finite_positive("wheel_radius_left", self.wheel_radius_left)
        _finite_positive("wheel_radius_right", self.wheel_radius_right)
        _finite_positive("wheel_base", self.wheel_base)
        if isinstance(self.ticks_per_rev, bool) or int(self.ticks_per_rev) != self.ticks_per_rev \
                or self.ticks_per_rev <= 0:
            raise ValueError(f"ticks_per_rev must be a positive integer, got {self.ticks_per_rev!r}")

    @property
    def tick_left(self) -> float:
        """Arc length of one tick of the left wheel (m)."""
        return 2.0 * math.pi * self.wheel_radius_left / self.ticks_per_rev

    @property
    def tick_right(self) -> float:
        return 2.0 * math.pi * self.wheel_radius_right / self.ticks_per_rev


@dataclass(frozen=True)
class OdometryErrors:
    """How the true robot differs from its nominal parameters (see the module docstring).

    k_left, k_right: slip variance per metre travelled of each wheel (m^2/m = m), >= 0.
    radius_scale_left/right, wheel_base_scale: true = scale * nominal, > 0 (1 = no systematic error).
    """

    k_left: float = 0.0
    k_right: float = 0.0
    radius_scale_left: float = 1.0
    radius_scale_right: float = 1.0
    wheel_base_scale: float = 1.0

    def __post_init__(self):
        for name in ("k_left", "k_right"):
            v = float(getattr(self, name))
            if not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be finite and >= 0, got {v!r}")
        for name in ("radius_scale_left", "radius_scale_right", "wheel_base_scale"):
            _finite_positive(name, getattr(self, name))

    @property
    def is_zero(self) -> bool:
        return (self.k_left == 0 and self.k_right == 0 and self.radius_scale_left == 1
                and self.radius_scale_right == 1 and self.wheel_base_scale == 1)


@dataclass(frozen=True)
class DiffDriveRobot:
    """A differential-drive robot: nominal parameters, odometry errors, wheel-speed limit (rad/s)."""

    params: DiffDriveParams = field(default_factory=DiffDriveParams)
    errors: OdometryErrors = field(default_factory=OdometryErrors)
    max_wheel_speed: float = 20.0

    def __post_init__(self):
        _finite_positive("max_wheel_speed", self.max_wheel_speed)

    @property
    def true_params(self) -> DiffDriveParams:
        p, e = self.params, self.errors
        return replace(p, wheel_radius_left=p.wheel_radius_left * e.radius_scale_left,
                       wheel_radius_right=p.wheel_radius_right * e.radius_scale_right,
                       wheel_base=p.wheel_base * e.wheel_base_scale)

    def with_errors(self, **changes) -> "DiffDriveRobot":
        return replace(self, errors=replace(self.errors, **changes))

    def wheel_speeds(self, v, omega, params: DiffDriveParams | None = None):
        """Wheel angular speeds (w_l, w_r) in rad/s that give body velocities (v, omega) (nominal params
        unless given)."""
        p = params or self.params
        v = np.asarray(v, float)
        omega = np.asarray(omega, float)
        half = 0.5 * p.wheel_base * omega
        return (v - half) / p.wheel_radius_left, (v + half) / p.wheel_radius_right

    def body_velocity(self, w_l, w_r, params: DiffDriveParams | None = None):
        """Body velocities (v, omega) from wheel angular speeds (nominal params unless given)."""
        p = params or self.params
        sl = np.asarray(w_l, float) * p.wheel_radius_left
        sr = np.asarray(w_r, float) * p.wheel_radius_right
        return 0.5 * (sl + sr), (sr - sl) / p.wheel_base

    def ticks(self, phi) -> np.ndarray:
        """Cumulative encoder counts (int64) of cumulative wheel angles phi (rad)."""
        phi = np.asarray(phi, float)
        return np.floor(phi * (self.params.ticks_per_rev / (2.0 * math.pi))).astype(np.int64)

    def odometry(self, ticks_left, ticks_right, start=(0.0, 0.0, 0.0)) -> np.ndarray:
        """Odometry poses (M, 3) in the odom frame from cumulative tick counts (M,), integrated by the
        midpoint rule with the NOMINAL parameters, starting at ``start`` (the pose of the first sample)."""
        return integrate_arcs(start, np.diff(np.asarray(ticks_left, float)) * self.params.tick_left,
                              np.diff(np.asarray(ticks_right, float)) * self.params.tick_right,
                              self.params.wheel_base)


def integrate_arcs(start, d_l, d_r, wheel_base: float) -> np.ndarray:
    """Poses (M + 1, 3) from ``start`` after successive wheel arcs d_l, d_r (M,), midpoint rule."""
    d_l = np.asarray(d_l, float).reshape(-1)
    d_r = np.asarray(d_r, float).reshape(-1)
    if d_l.shape != d_r.shape:
        raise ValueError(f"d_l and d_r differ in length: {d_l.size} vs {d_r.size}")
    x0, y0, th0 = (float(v) for v in start)
    d = 0.5 * (d_l + d_r)
    dth = (d_r - d_l) / wheel_base
    th = th0 + np.concatenate([[0.0], np.cumsum(dth)])
    mid = th[:-1] + 0.5 * dth
    out = np.empty((d.size + 1, 3))
    out[:, 0] = x0 + np.concatenate([[0.0], np.cumsum(d * np.cos(mid))])
    out[:, 1] = y0 + np.concatenate([[0.0], np.cumsum(d * np.sin(mid))])
    out[:, 2] = wrap(th)
    return out


def arc_poses(poses, d_l, d_r, wheel_base: float) -> np.ndarray:
    """Exact pose after each pose (..., 3) moves along the constant-curvature arc of wheel arcs d_l, d_r:
    dtheta = (d_r - d_l) / b, chord = d sin(dtheta/2) / (dtheta/2) along theta + dtheta/2."""
    poses = np.asarray(poses, float)
    d = 0.5 * (np.asarray(d_l, float) + np.asarray(d_r, float))
    dth = (np.asarray(d_r, float) - np.asarray(d_l, float)) / wheel_base
    chord = d * np.sinc(dth / (2.0 * np.pi))
    a = poses[..., 2] + 0.5 * dth
    out = np.empty(np.broadcast(poses[..., 0], d).shape + (3,))
    out[..., 0] = poses[..., 0] + chord * np.cos(a)
    out[..., 1] = poses[..., 1] + chord * np.sin(a)
    out[..., 2] = wrap(poses[..., 2] + dth)
    return out


@dataclass(frozen=True)
class Trajectory:
    """The TRUE motion as constant-curvature arcs: step j spans [t0 + j dt, t0 + (j+1) dt) and moves from
    ``poses[j]`` by ground arcs ``d_l[j], d_r[j]`` with the true wheel base; ``phi`` (J + 1, 2) holds the
    cumulative wheel angles (left, right) at the step boundaries, linear in time within a step."""

    t0: float
    dt: float
    poses: np.ndarray
    d_l: np.ndarray
    d_r: np.ndarray
    wheel_base: float
    phi: np.ndarray

    @property
    def t_end(self) -> float:
        return self.t0 + self.dt * len(self.d_l)

    def _locate(self, t):
        t = np.asarray(t, float)
        u = (t - self.t0) / self.dt
        j = np.clip(np.floor(u).astype(np.int64), 0, max(len(self.d_l) - 1, 0))
        f = np.clip(u - j, 0.0, 1.0)
        return j, f

    def pose_at(self, t) -> np.ndarray:
        """True poses (..., 3) at times t (clamped to [t0, t_end])."""
        if len(self.d_l) == 0:
            return np.broadcast_to(self.poses[0], np.shape(t) + (3,)).copy()
        j, f = self._locate(t)
        return arc_poses(self.poses[j], f * self.d_l[j], f * self.d_r[j], self.wheel_base)

    def wheel_angles_at(self, t) -> np.ndarray:
        """Cumulative wheel angles (..., 2) [phi_l, phi_r] at times t."""
        if len(self.d_l) == 0:
            return np.broadcast_to(self.phi[0], np.shape(t) + (2,)).copy()
        j, f = self._locate(t)
        return self.phi[j] + f[..., None] * (self.phi[j + 1] - self.phi[j])
