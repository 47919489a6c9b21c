"""One epoch of beacon observations (range-only UWB, bearing-only, or both): the observations CSV's
rows that share a stamp. The counterpart of :class:`beaconloc.model.scan.Scan` for sensors that report
beacons, not rays."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Epoch"]


@dataclass
class Epoch:
    """The measurements of one instant: for row ``i``, beacon id ``beacon[i]`` (-1 = unknown), range
    ``range[i]`` (m) and bearing ``bearing[i]`` (rad, base frame), NaN = not measured; per-row sigmas
    ``range_sigma[i]``, ``bearing_sigma[i]`` (NaN = not given)."""

    stamp: float
    beacon: np.ndarray
    range: np.ndarray
    bearing: np.ndarray
    range_sigma: np.ndarray = field(default=None)
    bearing_sigma: np.ndarray = field(default=None)

    def __post_init__(self):
        self.beacon = np.asarray(self.beacon, dtype=np.int64).reshape(-1)
        n = self.beacon.size
        self.range = np.asarray(self.range, dtype=np.float64).reshape(-1)
        self.bearing = np.asarray(self.bearing, dtype=np.float64).reshape(-1)
        self.range_sigma = (np.full(n, np.nan) if self.range_sigma is None
                            else np.asarray(self.range_sigma, dtype=np.float64).reshape(-1))
        self.bearing_sigma = (np.full(n, np.nan) if self.bearing_sigma is None
                              else np.asarray(self.bearing_sigma, dtype=np.float64).reshape(-1))
        if not all(a.size == n for a in (self.range, self.bearing, self.range_sigma, self.bearing_sigma)):
            raise ValueError(f"epoch at {self.stamp}: beacon, range, bearing and sigmas differ in length")

    def __len__(self) -> int:
        return int(self.beacon.size)
