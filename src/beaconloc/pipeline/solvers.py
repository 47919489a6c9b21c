"""Pose solvers and the Cramer-Rao bound (algorithms.md sections 2-3), numpy in and out.

Model (every solver estimates the robot base pose ``T_map_base = (x, y, theta)``)::

    T_map_laser = T_map_base * T_base_laser          (the sensor's mounting, known)
    t           = position of T_map_laser, theta_L its heading
    r_i         = |b_i - t|                          range to the centre of beacon b_i
    phi_i       = wrap(atan2(b_i - t) - theta_L)     bearing in the laser frame
    cost        = sum_i e_i^T Sigma_i^-1 e_i         e_i = (r_i, phi_i) measured - predicted (bearing wrapped)
    cov         = (J^T W J)^-1 at the solution        J through the mounting (chain rule)

Observations: ``ranges`` (N,), ``bearings`` (N,) (NaN = not measured), ``cov`` either (N, 2, 2) full
blocks ``[[var_r, cov_rb], [cov_rb, var_phi]]`` or (N, 2) variances ``[var_r, var_phi]``.
Shapes are checked here (ValueError); values (NaN variances, inf ranges, degenerate geometry) give
``ok = False``, never an exception from the core and never a garbage pose.
Batch forms take a leading problem axis P and loop in C++.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from beaconloc import _core
from beaconloc.model.sensors import RangeNoise

__all__ = [
    "PoseResult", "PoseBatch", "PositionResult", "TotalResult", "CrlbResult",
    "observation_array", "solve_pose", "solve_pose_batch", "closed_form_pose", "trilaterate",
    "trilaterate_batch", "total_triangulate", "total_triangulate_batch", "triangulate_ls",
    "triangulate_ls_batch", "crlb", "crlb_batch", "gdop",
]


@dataclass(frozen=True)
class PoseResult:
    """T_map_base ``pose`` (3,), its covariance ``cov`` (3, 3), ``ok``, chi-square ``cost``."""

    pose: np.ndarray
    cov: np.ndarray
    ok: bool
    cost: float
    iterations: int
    n_used: int


@dataclass(frozen=True)
class PoseBatch:
    """Batch results: pose (P, 3), cov (P, 3, 3), ok (P,) bool, cost (P,), iterations (P,), n_used (P,)."""

    pose: np.ndarray
    cov: np.ndarray
    ok: np.ndarray
    cost: np.ndarray
    iterations: np.ndarray
    n_used: np.ndarray

    def __len__(self) -> int:
        return len(self.ok)

    def __getitem__(self, k: int) -> PoseResult:
        return PoseResult(self.pose[k], self.cov[k], bool(self.ok[k]), float(self.cost[k]),
                          int(self.iterations[k]), int(self.n_used[k]))


@dataclass(frozen=True)
class PositionResult:
    """Sensor origin ``p`` (2,) in the map (or (P, 2) for a batch) and its covariance."""

    p: np.ndarray
    cov: np.ndarray
    ok: bool | np.ndarray
    cost: float | np.ndarray


@dataclass(frozen=True)
class TotalResult:
    """ToTal result: ``pose`` T_map_base, ``inv_abs_d`` = 1/|D| (large near the beacons' circle)."""

    pose: np.ndarray
    inv_abs_d: float | np.ndarray
    ok: bool | np.ndarray


@dataclass(frozen=True)
class CrlbResult:
    """Cramer-Rao bound: ``cov`` = inverse Fisher information of T_map_base; RMSE lower bounds."""

    cov: np.ndarray
    ok: bool | np.ndarray

    @property
    def position_rmse(self):
        """sqrt(cov_xx + cov_yy)."""
        c = np.asarray(self.cov)
        return np.sqrt(c[..., 0, 0] + c[..., 1, 1])

    @property
    def heading_rmse(self):
        """sqrt(cov_thth)."""
        return np.sqrt(np.asarray(self.cov)[..., 2, 2])


# ----------------------------------------------------------------------------- input checks

def _array(x, name: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{name}: expected an array of numbers ({e})") from None
    return a


def _pose3(x, name: str) -> np.ndarray:
    a = _array(x, name)
    if a.shape != (3,):
        raise ValueError(f"{name}: expected (x, y, theta) of shape (3,), got shape {a.shape}")
    return np.ascontiguousarray(a)


def observation_array(ranges, bearings, cov) -> np.ndarray:
    """Stack observations into rows [range, bearing, var_range, cov_range_bearing, var_bearing].

    ``ranges``, ``bearings``: (..., N); ``cov``: (..., N, 2, 2) or (..., N, 2) variances."""
    r = _array(ranges, "ranges")
    b = _array(bearings, "bearings")
    c = _array(cov, "cov")
    if r.ndim == 0 or r.shape != b.shape:
        raise ValueError(f"ranges and bearings: expected the same shape (..., N), got {r.shape} and {b.shape}")
    if c.shape == r.shape + (2, 2):
        vr, crb, vb = c[..., 0, 0], c[..., 0, 1], c[..., 1, 1]
        with np.errstate(invalid="ignore"):
            asym = ~np.isclose(c[..., 0, 1], c[..., 1, 0], rtol=1e-9, atol=1e-15) & np.isfinite(c[..., 0, 1])
        if np.any(asym):
            raise ValueError("cov: the 2x2 blocks must be symmetric")
    elif c.shape == r.shape + (2,):
        vr, vb = c[..., 0], c[..., 1]
        crb = np.zeros_like(vr)
    else:
        raise ValueError(f"cov: expected shape {r.shape + (2, 2)} or {r.shape + (2,)}, got {c.shape}")
    return np.ascontiguousarray(np.stack([r, b, vr, crb, vb], axis=-1))


def _beacons(beacons_xy, n: int, batch: Optional[int], name: str = "beacons_xy") -> np.ndarray:
    a = _array(beacons_xy, name)
    ok_shared = a.shape == (n, 2)
    ok_batch = batch is not None and a.shape == (batch, n, 2)
    if not (ok_shared or ok_batch):
        want = f"({n}, 2)" + (f" or ({batch}, {n}, 2)" if batch is not None else "")
        raise ValueError(f"{name}: expected shape {want} (one row per observation), got {a.shape}")
    return np.ascontiguousarray(a)


def _initial(initial, P: int) -> Optional[np.ndarray]:
    if initial is None:
        return None
    a = _array(initial, "initial")
    if a.shape == (3,) and P == 1:
        a = a[None]
    if a.shape != (P, 3):
        raise ValueError(f"initial: expected shape ({P}, 3), got {a.shape}")
    return np.ascontiguousarray(a)


def _batch(res) -> PoseBatch:
    pose, cov, ok, cost, it, used = res
    return PoseBatch(pose, cov, ok.astype(bool), cost, it, used)


# ----------------------------------------------------------------------------- solvers

def solve_pose(ranges, bearings, cov, beacons_xy, T_base_laser=(0.0, 0.0, 0.0), initial=None,
               max_iterations: int = 30, tolerance: float = 1e-9) -> PoseResult:
    """Weighted Gauss-Newton/LM on every range and bearing residual; see the module docstring.

    ``beacons_xy`` (N, 2): the beacon of each observation. ``initial`` None: closed form / ToTal /
    trilateration start. Range-only data (no bearing) gives ok=False: use :func:`trilaterate`."""
    obs = observation_array(ranges, bearings, cov)
    if obs.ndim != 2:
        raise ValueError(f"ranges: expected shape (N,), got {obs.shape[:-1]}; use solve_pose_batch for batches")
    b = _beacons(beacons_xy, obs.shape[0], None)
    return solve_pose_batch(obs[None], b, T_base_laser, None if initial is None else _initial(initial, 1),
                            max_iterations, tolerance)[0]


def solve_pose_batch(observations, beacons_xy, T_base_laser=(0.0, 0.0, 0.0), initial=None,
                     max_iterations: int = 30, tolerance: float = 1e-9) -> PoseBatch:
    """P problems at once: ``observations`` (P, N, 5) from :func:`observation_array` (rows with NaN
    range and bearing are padding), ``beacons_xy`` (N, 2) or (P, N, 2), ``initial`` (P, 3) or None."""
    obs = _array(observations, "observations")
    if obs.ndim != 3 or obs.shape[2] != 5:
        raise ValueError(f"observations: expected shape (P, N, 5), got {obs.shape}")
    P, N = obs.shape[:2]
    b = _beacons(beacons_xy, N, P)
    return _batch(_core.solve_pose_batch(np.ascontiguousarray(obs), b, _pose3(T_base_laser, "T_base_laser"),
                                         _initial(initial, P), int(max_iterations), float(tolerance)))


def closed_form_pose(ranges, bearings, beacons_xy, T_base_laser=(0.0, 0.0, 0.0)) -> PoseResult:
    """2-D Kabsch (no scale) from >= 2 range+bearing observations; cov is zero, cost in m^2."""
    r = _array(ranges, "ranges")
    obs = observation_array(r, bearings, np.ones(r.shape + (2,)))
    if obs.ndim != 2:
        raise ValueError(f"ranges: expected shape (N,), got {r.shape}")
    b = _beacons(beacons_xy, obs.shape[0], None)
    return _batch(_core.closed_form_batch(obs[None], b, _pose3(T_base_laser, "T_base_laser")))[0]


def trilaterate(ranges, beacons_xy, var_range=None, refine: bool = False, initial=None) -> PositionResult:
    """Position of the sensor origin in the map from N >= 3 ranges (heading is not observable).

    Linear least squares; with ``refine=True`` weighted Gauss-Newton (``var_range`` (N,) or scalar,
    default 1) with covariance. Collinear beacons -> ok=False. With the laser off the base centre the
    base position needs the heading: p_base = p - R(theta) T_base_laser[:2]."""
    del initial  # the linear solution is the start
    r = _array(ranges, "ranges")
    if r.ndim != 1:
        raise ValueError(f"ranges: expected shape (N,), got {r.shape}")
    v = np.ones_like(r) if var_range is None else np.broadcast_to(_array(var_range, "var_range"), r.shape)
    obs = observation_array(r, np.full_like(r, np.nan), np.stack([v, np.ones_like(r)], axis=-1))
    res = trilaterate_batch(obs[None], _beacons(beacons_xy, len(r), None), refine=refine)
    return PositionResult(res.p[0], res.cov[0], bool(res.ok[0]), float(res.cost[0]))


def trilaterate_batch(observations, beacons_xy, refine: bool = False) -> PositionResult:
    """P range-only problems: ``observations`` (P, N, 5) (bearings ignored); arrays out."""
    obs = _array(observations, "observations")
    if obs.ndim != 3 or obs.shape[2] != 5:
        raise ValueError(f"observations: expected shape (P, N, 5), got {obs.shape}")
    P, N = obs.shape[:2]
    p, cov, ok, cost = _core.trilaterate_batch(np.ascontiguousarray(obs), _beacons(beacons_xy, N, P), bool(refine))
    return PositionResult(p, cov, ok.astype(bool), cost)


def total_triangulate(bearings, beacons_xy, T_base_laser=(0.0, 0.0, 0.0)) -> TotalResult:
    """ToTal from three bearings (rad, laser frame) of three beacons (3, 2)."""
    a = _array(bearings, "bearings")
    if a.shape != (3,):
        raise ValueError(f"bearings: expected shape (3,), got {a.shape}")
    res = total_triangulate_batch(a[None], beacons_xy, T_base_laser)
    return TotalResult(res.pose[0], float(res.inv_abs_d[0]), bool(res.ok[0]))


def total_triangulate_batch(bearings, beacons_xy, T_base_laser=(0.0, 0.0, 0.0)) -> TotalResult:
    """P ToTal problems: bearings (P, 3), beacons (3, 2) or (P, 3, 2)."""
    a = _array(bearings, "bearings")
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"bearings: expected shape (P, 3), got {a.shape}")
    pose, inv_d, ok = _core.total_triangulate_batch(np.ascontiguousarray(a), _beacons(beacons_xy, 3, a.shape[0]),
                                                    _pose3(T_base_laser, "T_base_laser"))
    return TotalResult(pose, inv_d, ok.astype(bool))


def triangulate_ls(bearings, var_bearing, beacons_xy, T_base_laser=(0.0, 0.0, 0.0), initial=None,
                   max_iterations: int = 30, tolerance: float = 1e-9) -> PoseResult:
    """Bearing-only least squares, N >= 3 (start: ToTal on the best-conditioned triple)."""
    a = _array(bearings, "bearings")
    if a.ndim != 1:
        raise ValueError(f"bearings: expected shape (N,), got {a.shape}")
    v = np.broadcast_to(_array(var_bearing, "var_bearing"), a.shape)
    obs = observation_array(np.full_like(a, np.nan), a, np.stack([np.ones_like(a), v], axis=-1))
    return triangulate_ls_batch(obs[None], _beacons(beacons_xy, len(a), None), T_base_laser,
                                None if initial is None else _initial(initial, 1), max_iterations, tolerance)[0]


def triangulate_ls_batch(observations, beacons_xy, T_base_laser=(0.0, 0.0, 0.0), initial=None,
                         max_iterations: int = 30, tolerance: float = 1e-9) -> PoseBatch:
    """P bearing-only problems, observations (P, N, 5) (ranges ignored)."""
    obs = _array(observations, "observations")
    if obs.ndim != 3 or obs.shape[2] != 5:
        raise ValueError(f"observations: expected shape (P, N, 5), got {obs.shape}")
    P, N = obs.shape[:2]
    return _batch(_core.triangulate_ls_batch(np.ascontiguousarray(obs), _beacons(beacons_xy, N, P),
                                             _pose3(T_base_laser, "T_base_laser"), _initial(initial, P),
                                             int(max_iterations), float(tolerance)))


# ----------------------------------------------------------------------------- bounds

def _sigmas(sigma, P: int, N: int, name: str) -> np.ndarray:
    if sigma is None:
        return np.full((P, N), np.inf)
    s = _array(sigma, name)
    try:
        return np.ascontiguousarray(np.broadcast_to(s, (P, N)))
    except ValueError:
        raise ValueError(f"{name}: expected a scalar, ({N},) or ({P}, {N}), got shape {s.shape}") from None


def crlb_batch(poses, beacons_xy, T_base_laser=(0.0, 0.0, 0.0), sigma_range=None, sigma_bearing=None,
               noise: Optional[RangeNoise] = None) -> CrlbResult:
    """Cramer-Rao bound at P poses (P, 3) for beacons (N, 2).

    ``sigma_range`` / ``sigma_bearing``: scalar, (N,) or (P, N); None = not measured. ``noise``: a
    :class:`RangeNoise` evaluated at the true laser-to-beacon ranges (instead of sigma_range)."""
    X = _array(poses, "poses")
    if X.ndim != 2 or X.shape[1] != 3:
        raise ValueError(f"poses: expected shape (P, 3), got {X.shape}")
    b = _array(beacons_xy, "beacons_xy")
    if b.ndim != 2 or b.shape[1] != 2:
        raise ValueError(f"beacons_xy: expected shape (N, 2), got {b.shape}")
    T_bl = _pose3(T_base_laser, "T_base_laser")
    P, N = len(X), len(b)
    if noise is not None:
        if sigma_range is not None:
            raise ValueError("give sigma_range or noise, not both")
        c, s = np.cos(X[:, 2]), np.sin(X[:, 2])
        tx = X[:, 0] + c * T_bl[0] - s * T_bl[1]
        ty = X[:, 1] + s * T_bl[0] + c * T_bl[1]
        sr = noise.sigma(np.hypot(b[None, :, 0] - tx[:, None], b[None, :, 1] - ty[:, None]))
    else:
        sr = _sigmas(sigma_range, P, N, "sigma_range")
    sp = _sigmas(sigma_bearing, P, N, "sigma_bearing")
    cov, ok = _core.crlb_batch(np.ascontiguousarray(X), np.ascontiguousarray(b), T_bl,
                               np.ascontiguousarray(sr, dtype=float), sp)
    return CrlbResult(cov, ok.astype(bool))


def crlb(pose, beacons_xy, T_base_laser=(0.0, 0.0, 0.0), sigma_range=None, sigma_bearing=None,
         noise: Optional[RangeNoise] = None) -> CrlbResult:
    """Cramer-Rao bound of T_map_base at one pose; see :func:`crlb_batch`."""
    res = crlb_batch(_pose3(pose, "pose")[None], beacons_xy, T_base_laser, sigma_range, sigma_bearing, noise)
    return CrlbResult(res.cov[0], bool(res.ok[0]))


def gdop(points, beacons_xy) -> np.ndarray:
    """Range-only GDOP sqrt(tr((sum u u^T)^-1)) at points (P, 2) or (2,); NaN where singular."""
    p = _array(points, "points")
    single = p.shape == (2,)
    p = p[None] if single else p
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"points: expected shape (P, 2) or (2,), got {p.shape}")
    b = _array(beacons_xy, "beacons_xy")
    if b.ndim != 2 or b.shape[1] != 2:
        raise ValueError(f"beacons_xy: expected shape (N, 2), got {b.shape}")
    g = _core.gdop_batch(np.ascontiguousarray(p), np.ascontiguousarray(b))
    return float(g[0]) if single else g
