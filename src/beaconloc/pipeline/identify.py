"""Global beacon identification with no prior pose (algorithms.md section 4), numpy in and out.

Distances between observed beacon centres do not depend on the pose: every pair of observations
whose distance matches a map pair's (within ``k_sigma`` sigmas, sigma from the observations'
covariances plus ``sigma_floor``) fixes a pose in closed form (a proper rotation, never a mirror).
Poses outside the field are dropped; the others are refined on their inliers (Mahalanobis gating)
and scored ``n_matched - miss_penalty * n_missed`` (``n_missed``: beacons the pose predicts in clear
view of the sensor's fan that were not detected, when ``use_visibility``). Every hypothesis with the
best score and a cost within ``cost_margin`` of the best is returned, best first: more than one means
the layout is ambiguous (a rectangle gives 2, a square 4).

Observations are rows ``[range, bearing, var_range, cov_range_bearing, var_bearing]`` in the laser
frame (see :func:`beaconloc.pipeline.solvers.observation_array`); the pose is T_map_base.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional, Union

import numpy as np

from beaconloc import _core
from beaconloc.model.maps import Map
from beaconloc.pipeline.solvers import _pose3, observation_array

__all__ = ["IdentifyConfig", "Hypothesis", "identify_global"]


@dataclass(frozen=True)
class IdentifyConfig:
    """Tuning of :func:`identify_global` (mirrors ``beaconloc::IdentifyConfig``).

    ``field``: polygon (K, 2) the base can be in; None = the map's field (if any); an empty array =
    no field. Visibility (negative information): set ``use_visibility`` and the fan/range limits, or
    build the config with :meth:`for_lidar`."""

    k_sigma: float = 4.0
    sigma_floor: float = 0.01
    gate_chi2_2dof: float = 13.82
    gate_chi2_1dof: float = 10.83
    min_matched: int = 2
    merge_distance: float = 0.05
    merge_angle: float = 0.05
    cost_margin: float = 9.0
    report_all: bool = False
    field: Optional[np.ndarray] = None
    field_margin: float = 0.05
    use_visibility: bool = False
    fan_min: float = -math.pi
    fan_max: float = math.pi
    range_min: float = 0.0
    range_max: float = 1e9
    visibility_margin_angle: float = 0.05
    visibility_margin_range: float = 0.1
    miss_penalty: float = 1.0
    max_iterations: int = 30
    tolerance: float = 1e-9

    @classmethod
    def for_lidar(cls, lidar, **kw) -> "IdentifyConfig":
        """Visibility limits from a :class:`beaconloc.model.sensors.LidarModel` (fan, range_min/max)."""
        lo, hi = sorted((lidar.angle_min, lidar.angle_max))
        if lidar.full_circle:
            lo, hi = -math.pi, math.pi + 1e-9
        return cls(use_visibility=True, fan_min=lo, fan_max=hi, range_min=lidar.range_min,
                   range_max=lidar.range_max, **kw)


@dataclass(frozen=True)
class Hypothesis:
    """One pose hypothesis: T_map_base ``pose`` (3,), ``cov`` (3, 3), chi-square ``cost``,
    ``beacon_of_obs`` (N,) beacon index per observation (-1 = clutter), ``beacon_ids`` (N,) str the map's
    id of each (``""`` = clutter; for a map given as an array, the index as text)."""

    pose: np.ndarray
    cov: np.ndarray
    cost: float
    beacon_of_obs: np.ndarray
    beacon_ids: np.ndarray
    n_matched: int
    n_missed: int
    score: float


def _map_arrays(beacon_map) -> tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
    if isinstance(beacon_map, Map):
        b = np.column_stack([beacon_map.beacon_xy, beacon_map.beacon_radii])
        fld = None if beacon_map.field is None else np.asarray(beacon_map.field.polygon, float)
        return b, beacon_map.beacon_ids, fld
    a = np.asarray(beacon_map, dtype=float)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise ValueError(f"map: expected a beaconloc.model.maps.Map or beacons of shape (M, 2) / (M, 3) "
                         f"[x, y, radius], got shape {a.shape}")
    if a.shape[1] == 2:
        a = np.column_stack([a, np.zeros(len(a))])
    return a, np.arange(len(a)).astype(str), None


def _obs_rows(observations) -> np.ndarray:
    if isinstance(observations, tuple) and len(observations) == 3:
        obs = observation_array(*observations)
    else:
        obs = np.asarray(observations, dtype=float)
    if obs.ndim != 2 or obs.shape[1] != 5:
        raise ValueError("observations: expected rows [range, bearing, var_range, cov_range_bearing, "
                         f"var_bearing] of shape (N, 5) or a (ranges, bearings, cov) tuple, got shape {obs.shape}")
    return np.ascontiguousarray(obs)


def identify_global(observations, beacon_map: Union[Map, np.ndarray], T_base_laser=(0.0, 0.0, 0.0),
                    config: Optional[IdentifyConfig] = None) -> list[Hypothesis]:
    """Identify the observed beacons with no prior pose; hypotheses best first (empty = no fix).

    ``observations``: (N, 5) rows or a ``(ranges, bearings, cov)`` tuple; ``beacon_map``: a
    :class:`~beaconloc.model.maps.Map` (its field is used unless ``config.field`` is given) or an array
    (M, 2) / (M, 3)."""
    cfg = config or IdentifyConfig()
    obs = _obs_rows(observations)
    beacons, ids, map_field = _map_arrays(beacon_map)
    d = asdict(cfg)
    fld = d.pop("field")
    if fld is None:
        fld = map_field
    if fld is not None:
        fld = np.asarray(fld, dtype=float)
        if fld.size == 0:
            fld = None
        elif fld.ndim != 2 or fld.shape[1] != 2 or len(fld) < 3:
            raise ValueError(f"config.field: expected a polygon of shape (K >= 3, 2), got {fld.shape}")
    if fld is not None:
        d["field"] = np.ascontiguousarray(fld)
    raw = _core.identify_global(obs, np.ascontiguousarray(beacons), _pose3(T_base_laser, "T_base_laser"), d)
    out = []
    for h in raw:
        assign = np.asarray(h["beacon_of_obs"], dtype=int)
        out.append(Hypothesis(pose=h["pose"], cov=h["cov"], cost=float(h["cost"]), beacon_of_obs=assign,
                              beacon_ids=np.where(assign >= 0, ids[np.maximum(assign, 0)], ""),
                              n_matched=int(h["n_matched"]), n_missed=int(h["n_missed"]),
                              score=float(h["score"])))
    return out
