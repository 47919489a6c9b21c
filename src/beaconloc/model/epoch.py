"""One epoch of beacon observations (range-only UWB, bearing-only, or both): the observations CSV's
rows that share a stamp. The counterpart of :class:`beaconloc.model.scan.Scan` for sensors that report
beacons, not rays."""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Epoch", "beacon_id_text"]


def beacon_id_text(value) -> str:
    """One row's beacon id as text, ``""`` = unknown: a str is kept as given (stripped of surrounding
    spaces); for arrays of integer ids, an integer >= 0 (or an integral float) is its decimal text and a
    negative number or NaN/None is unknown. ValueError for anything else (a fraction, a boolean)."""
    if value is None:
        return ""
    if isinstance(value, str):
        return value.strip()
    if isinstance(value, (bool, np.bool_)):
        raise ValueError(f"beacon id: expected text or an integer, got {value!r}")
    if isinstance(value, numbers.Integral):
        return "" if value < 0 else str(int(value))
    if isinstance(value, numbers.Real):
        f = float(value)
        if math.isnan(f) or f < 0:
            return ""
        if f.is_integer():
            return str(int(f))
    raise ValueError(f"beacon id: expected text or an integer, got {value!r}")


@dataclass
class Epoch:
    """The measurements of one instant: for row ``i``, beacon id ``beacon[i]`` (text as in the map, ``""``
    = unknown; integers given here become their decimal text and -1 unknown), range ``range[i]`` (m) and
    bearing ``bearing[i]`` (rad, base frame), NaN = not measured; per-row sigmas ``range_sigma[i]``,
    ``bearing_sigma[i]`` (NaN = not given). ``source`` (a file) and ``line`` (its line per row, 0 =
    unknown) say where the rows came from, for error messages; a map's ids are looked up at the
    localizer (``ObservationLocalizer.beacon_index``)."""

    stamp: float
    beacon: np.ndarray
    range: np.ndarray
    bearing: np.ndarray
    range_sigma: np.ndarray = field(default=None)
    bearing_sigma: np.ndarray = field(default=None)
    source: str = ""
    line: np.ndarray = field(default=None)

    def __post_init__(self):
        raw = self.beacon.tolist() if isinstance(self.beacon, np.ndarray) else self.beacon
        if isinstance(raw, (str, numbers.Number)) or raw is None:
            raw = [raw]
        self.beacon = np.array([beacon_id_text(v) for v in raw], dtype=str).reshape(-1)
        n = self.beacon.size
        self.range = np.asarray(self.range, dtype=np.float64).reshape(-1)
        self.bearing = np.asarray(self.bearing, dtype=np.float64).reshape(-1)
        self.range_sigma = (np.full(n, np.nan) if self.range_sigma is None
                            else np.asarray(self.range_sigma, dtype=np.float64).reshape(-1))
        self.bearing_sigma = (np.full(n, np.nan) if self.bearing_sigma is None
                              else np.asarray(self.bearing_sigma, dtype=np.float64).reshape(-1))
        self.line = (np.zeros(n, dtype=np.int64) if self.line is None
                     else np.asarray(self.line, dtype=np.int64).reshape(-1))
        self.source = str(self.source)
        if not all(a.size == n for a in (self.range, self.bearing, self.range_sigma, self.bearing_sigma, self.line)):
            raise ValueError(f"epoch at {self.stamp}: beacon, range, bearing, sigmas and lines differ in length")

    @property
    def known(self) -> np.ndarray:
        """(n,) bool: rows that name their beacon."""
        return self.beacon != ""

    def where(self, i: int) -> str:
        """Where row ``i`` came from, for a message: ``obs.csv:7`` (else ``epoch at <stamp>``)."""
        if self.source and int(self.line[i]) > 0:
            return f"{self.source}:{int(self.line[i])}"
        return f"epoch at {self.stamp:g}"

    def __len__(self) -> int:
        return int(self.beacon.size)
