"""The intensity gate learned from the scans: retro-reflectors without a ``--min-intensity`` flag.

A retro-reflective beacon returns several times the intensity of everything else (Skoltech's Hokuyo:
median return ~800, beacons 9,000-10,600; a SICK NAV350: walls ~1, reflectors 5-7). When the
returns' intensities fall into such two classes, :func:`estimate_intensity_gate` finds the threshold
between them; otherwise it says why there is none and the detector stays geometry only.

Design point: one gate per source, learned once from its first scans (``LEARN_SCANS``), so every
scan of a recording meets the same gate and the threshold is written in the resolved config. A
running estimate would let the gate drift with what the robot happens to see.

The estimate, on ``l = ln(intensity)`` of the returns (finite range, finite intensity > 0):

1. a histogram of ``l`` with bins ``BIN_WIDTH`` wide (5 % in intensity), smoothed by a 5-bin
   triangle; ``m0`` = its highest bin, the background's mode;
2. for every bin ``t`` above ``m0``, the valley ratio ``q(t) = h(t) / max(h[t:])``: the density at
   ``t`` over the highest density above it. The split is the ``t`` of least ``q`` among those that
   leave a high class of ``MIN_HIGH_SHARE``..``MAX_HIGH_SHARE`` of the returns; the threshold is
   ``exp`` of the centre of the middle bin of the valley's floor (the bins around it with
   ``q <= FLOOR * q_min``: all of an empty gap). This is
   the deepest valley before a second mode; unlike Otsu's split it does not drift into the
   background's shoulder when the high class is a few per cent of the returns;
3. accepted only when the high class (returns >= threshold) is a small share of the returns
   (``MIN_HIGH_SHARE``..``MAX_HIGH_SHARE``), its median is at least ``MIN_RATIO`` times the
   median return, the valley is deep (``q <= MAX_VALLEY``) and its rays come in runs: at least
   ``MIN_CLUSTERED`` of them have a bright neighbouring ray (a beacon spans adjacent rays;
   specular glints are single rays).

Intensities absent, all zero, constant, too few (``MIN_RETURNS``) or not bimodal: no gate.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Iterable, Optional

import numpy as np

from beaconloc.model.scan import Scan

#: scans a source's gate is learned from (its first ones)
LEARN_SCANS = 20
#: fewest positive intensities of returns to estimate from
MIN_RETURNS = 200
#: histogram bin width in ln(intensity) (0.05 = 5 %); widened so that there are at most MAX_BINS bins
BIN_WIDTH = 0.05
MAX_BINS = 2000
#: the high class's share of the returns must lie in [MIN_HIGH_SHARE, MAX_HIGH_SHARE]
MIN_HIGH_SHARE = 0.002
MAX_HIGH_SHARE = 0.25
#: the high class's median over the median return, at least
MIN_RATIO = 3.0
#: the valley's floor: bins next to the deepest whose valley ratio is within FLOOR times its; the
#: threshold is the floor's middle (stable where the valley is broad and flat)
FLOOR = 1.5
#: smoothed density at the threshold over the high class's peak density, at most
MAX_VALLEY = 0.5
#: share of the high class's rays with a high neighbouring ray, at least
MIN_CLUSTERED = 0.5


@dataclass(frozen=True)
class IntensityGate:
    """What :func:`estimate_intensity_gate` found.

    threshold: the intensity the detector gates on (rays and a run's mean), None = no gate.
    reason: why there is no gate ("" when there is one). n_scans: scans looked at; n_returns: positive
    intensities of returns among them. median: their median. high_share: share of them >= the
    split; high_median: median of those; ratio: high_median / median; valley: the valley ratio q at
    the split; clustered: share of the high rays with a high neighbour. (NaN where not computed.)
    """

    threshold: Optional[float]
    reason: str
    n_scans: int = 0
    n_returns: int = 0
    median: float = math.nan
    high_share: float = math.nan
    high_median: float = math.nan
    ratio: float = math.nan
    valley: float = math.nan
    clustered: float = math.nan

    @property
    def min_intensity(self) -> float:
        """The detector's ``min_intensity``: the threshold, or 0 (geometry only)."""
        return 0.0 if self.threshold is None else float(self.threshold)

    def as_dict(self) -> dict:
        """JSON-ready: NaN statistics become None."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()}

    def describe(self) -> str:
        """One line for a summary, e.g. ``2790 (3.9 % of returns, 9.7x their median)``."""
        if self.threshold is None:
            return f"none ({self.reason})"
        return (f"{self.threshold:.4g} ({100 * self.high_share:.1f} % of returns, "
                f"{self.ratio:.1f}x their median)")


def _valley_split(h: np.ndarray) -> tuple[int, float]:
    """Bin index of the split in the smoothed histogram ``h`` (-1 if none) and its
    valley ratio q (see the module docstring)."""
    m0 = int(np.argmax(h))
    if m0 >= h.size - 1:
        return -1, math.nan
    above = np.maximum.accumulate(h[::-1])[::-1]  # above[t] = max(h[t:])
    tail = np.cumsum(h[::-1])[::-1] / max(h.sum(), 1e-300)  # share at or above bin t (smoothed)
    t = np.arange(m0 + 1, h.size)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(above[t] > 0, h[t] / above[t], np.inf)
    ok = (tail[t] >= MIN_HIGH_SHARE) & (tail[t] <= MAX_HIGH_SHARE) & np.isfinite(q)
    if not ok.any():
        return -1, math.nan
    q = np.where(ok, q, np.inf)
    best = float(q.min())
    i = j = int(np.argmin(q))
    floor = q <= FLOOR * best  # the valley's floor around its deepest bin (an empty gap: all of it)
    while i > 0 and floor[i - 1]:
        i -= 1
    while j + 1 < q.size and floor[j + 1]:
        j += 1
    return int(t[(i + j) // 2]), best


def estimate_intensity_gate(scans: Iterable[Scan], max_scans: int = LEARN_SCANS) -> IntensityGate:
    """The intensity gate of a source from its first ``max_scans`` scans (see the module docstring).
    Never raises on odd intensities (NaN, inf, negative, zero, absent): they only mean no gate."""
    per_scan = []  # (intensities of the scan, mask of rays that count)
    n_scans = 0
    for s in scans:
        if n_scans >= max_scans:
            break
        n_scans += 1
        inten = np.asarray(s.intensities, dtype=np.float64).reshape(-1)
        if inten.size == 0 or inten.size != s.n_rays:
            continue
        with np.errstate(invalid="ignore"):
            good = np.isfinite(s.normalized_ranges()) & np.isfinite(inten) & (inten > 0)
        per_scan.append((inten, good))
    if not per_scan:
        return IntensityGate(None, "no intensities", n_scans)
    v = np.concatenate([i[g] for i, g in per_scan])
    n = int(v.size)
    if n < MIN_RETURNS:
        return IntensityGate(None, f"{n} positive intensities of returns, fewer than {MIN_RETURNS}", n_scans, n)
    median = float(np.median(v))
    lv = np.log(v)
    lo, hi = float(lv.min()), float(lv.max())
    if not hi - lo > BIN_WIDTH:
        return IntensityGate(None, "intensities constant", n_scans, n, median)
    n_bins = int(min(MAX_BINS, math.ceil((hi - lo) / BIN_WIDTH)))
    counts, edges = np.histogram(lv, bins=n_bins, range=(lo, hi))
    kernel = np.array([1.0, 2.0, 3.0, 2.0, 1.0]) / 9.0
    h = np.convolve(counts.astype(np.float64), kernel, mode="same")
    k, q = _valley_split(h)
    if k < 0:
        return IntensityGate(None, "no second class of intensities", n_scans, n, median)
    thr = float(min(max(math.exp(0.5 * (edges[k] + edges[k + 1])), float(v.min())), float(v.max())))
    high = v >= thr
    share = float(high.mean())
    high_median = float(np.median(v[high])) if high.any() else math.nan
    ratio = high_median / median
    n_high = n_paired = 0
    for inten, good in per_scan:
        b = good & (inten >= thr)
        nb = np.zeros_like(b)
        nb[1:] |= b[:-1]
        nb[:-1] |= b[1:]
        n_high += int(b.sum())
        n_paired += int((b & nb).sum())
    clustered = n_paired / n_high if n_high else 0.0
    stats = dict(n_scans=n_scans, n_returns=n, median=median, high_share=share, high_median=high_median,
                 ratio=ratio, valley=q, clustered=clustered)
    reason = ""
    if not q <= MAX_VALLEY:
        reason = f"no valley between two classes (density ratio {q:.2f} > {MAX_VALLEY:g})"
    elif not ratio >= MIN_RATIO:
        reason = f"high class {ratio:.2g}x the median return, under {MIN_RATIO:g}x"
    elif not MIN_HIGH_SHARE <= share <= MAX_HIGH_SHARE:
        reason = f"high class {100 * share:.2g} % of returns, outside {100 * MIN_HIGH_SHARE:g}-{100 * MAX_HIGH_SHARE:g} %"
    elif not clustered >= MIN_CLUSTERED:
        reason = f"bright rays isolated ({100 * clustered:.0f} % with a bright neighbour, under {100 * MIN_CLUSTERED:g} %)"
    return IntensityGate(None if reason else thr, reason, **stats)


__all__ = ["IntensityGate", "estimate_intensity_gate", "LEARN_SCANS"]
