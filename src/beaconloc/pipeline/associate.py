"""Gated joint association with a prior pose (tracking, or ``--initial-pose``): which map beacon
each observation is, or -1 (C++: beaconloc/associate.hpp).

For each (observation i, beacon j) the prediction h_j at the prior T_map_base (through T_base_laser)
gives the innovation nu_ij (bearing wrapped) and S_ij = H_j P H_j^T + R_i; a pair is individually
compatible when nu^T S^-1 nu passes the chi-square gate. The assignment is joint (joint compatibility
branch and bound): the hypothesis with the most pairs, no beacon used twice, whose stacked innovation
passes the joint gate with the shared pose error accounted for; ties go to the smallest joint NIS.
Up to ``max_passes`` relinearisations at the best hypothesis's MAP pose keep a large prior error from
rejecting the right answer. ``gate`` is the 2-dof chi-square threshold; k dof use the same tail.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from beaconloc import _core
from beaconloc.pipeline.ekf import _gate, as_cov, as_observations, as_pose

__all__ = ["Association", "associate", "beacon_xy"]


@dataclass
class Association:
    beacon: np.ndarray       #: (n,) int64: index into the beacons given, or -1
    nis: np.ndarray          #: (n,) individual NIS of each pair (NaN for -1)
    joint_nis: float
    dof: int
    nodes: int               #: search nodes visited
    budget_exhausted: bool   #: True: the search stopped at max_nodes (best hypothesis so far)
    ids: np.ndarray | None = None  #: (n,) str beacon ids (when beacons had ids), "" for none

    @property
    def n_paired(self) -> int:
        return int(np.count_nonzero(self.beacon >= 0))


def beacon_xy(beacons) -> tuple[np.ndarray, np.ndarray | None]:
    """(m, 2) beacon centres and their ids (str array, or None) from an (m, 2) array or objects with x, y
    (and id; an object without one has id "")."""
    if isinstance(beacons, np.ndarray) or (len(beacons) > 0 and not hasattr(beacons[0], "x")):
        xy = np.asarray(beacons, dtype=np.float64)
        if xy.size == 0:
            xy = xy.reshape(0, 2)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ValueError(f"beacons must have shape (m, 2) or be Beacon objects, got {xy.shape}")
        return np.ascontiguousarray(xy), None
    xy = np.array([[float(b.x), float(b.y)] for b in beacons], dtype=np.float64).reshape(-1, 2)
    ids = np.array([str(getattr(b, "id", "")) for b in beacons], dtype=str)
    return xy, ids


def associate(observations, beacons, T_map_base, cov, T_base_laser=(0.0, 0.0, 0.0), gate: float = 9.21,
              max_nodes: int = 200_000, max_passes: int = 4) -> Association:
    """Associate observations (n, 5) (see beaconloc.pipeline.ekf) to beacons given the prior pose and covariance."""
    xy, ids = beacon_xy(beacons)
    o = as_observations(observations)
    if int(max_nodes) < 1 or int(max_passes) < 1:
        raise ValueError("max_nodes and max_passes must be >= 1")
    idx, nis, joint, dof, nodes, exhausted = _core.associate_gated(
        o, xy, as_pose(T_map_base, "T_map_base"), as_cov(cov), as_pose(T_base_laser, "T_base_laser"),
        _gate(gate), int(max_nodes), int(max_passes))
    out_ids = None
    if ids is not None:
        out_ids = np.where(idx >= 0, ids[np.clip(idx, 0, max(len(ids) - 1, 0))] if len(ids) else "", "")
    return Association(idx, nis, float(joint), int(dof), int(nodes), bool(exhausted), out_ids)
