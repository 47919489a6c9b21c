"""Localization when the robot is on one of several maps the beacons cannot tell apart (Eurobot sides).

A Eurobot field has one beacon layout per team colour; the green layout is the orange one turned
180 deg about the field centre and the field is the same rectangle, so every orange pose
``(x, y, theta)`` has a green twin ``(W - x, H - y, theta + pi)`` (W x H the field) that explains the
same scan exactly as well. A map group localizes each scan on every map of the group (each map with
its own prior chain, as :meth:`beaconloc.pipeline.localizer.Localizer.localize_sequence`) and merges:

- the maps with a pose and the most beacons are the candidates (a map explaining fewer beacons loses);
- one candidate: its fix as it is, ``side`` = that map's name;
- several: ``status = ambiguous``, the row holds the first candidate's pose (the group's order: the
  default side first), ``n_hypotheses`` = the candidates' hypotheses summed, ``side`` = their names
  joined with ``|``.

``--map eurobot-2018`` (the group :data:`MAP_GROUPS`) or any comma-separated list of maps gives this.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Iterable, Iterator, Optional, Sequence

import numpy as np

from beaconloc.model.maps import Map, load_map
from beaconloc.model.sensors import LidarModel
from beaconloc.pipeline.localizer import Fix, Localizer, LocalizerSettings, VelocityEstimate

__all__ = ["MAP_GROUPS", "GroupFix", "MapGroupLocalizer", "map_group_names", "merge_fixes"]

#: Named groups of maps: the robot is on exactly one of them, which is not known.
MAP_GROUPS = {"eurobot-2018": ("eurobot-2018-orange", "eurobot-2018-green")}


def map_group_names(spec: str) -> Optional[tuple]:
    """The maps of a group spec (a :data:`MAP_GROUPS` name or ``A,B,...``), None for a single map."""
    if spec in MAP_GROUPS:
        return MAP_GROUPS[spec]
    if "," in spec:
        names = tuple(s.strip() for s in spec.split(","))
        if any(not s for s in names) or len(names) < 2:
            raise ValueError(f"--map {spec!r}: expected comma-separated map names")
        return names
    return None


@dataclass
class GroupFix:
    """The merged fix and each map's own fix (``per_map``, in the group's order)."""

    fix: Fix
    side: str            # the map the pose is on; several names joined with '|' when ambiguous
    per_map: list


def merge_fixes(fixes: Sequence[Fix], names: Sequence[str]) -> GroupFix:
    """Merge one scan's fixes on the maps ``names`` (see the module docstring)."""
    with_pose = [i for i, f in enumerate(fixes) if f.has_pose]
    if not with_pose:
        return GroupFix(fixes[0], "", list(fixes))
    most = max(fixes[i].n_beacons for i in with_pose)
    cand = [i for i in with_pose if fixes[i].n_beacons == most]
    best = fixes[cand[0]]
    if len(cand) == 1:
        return GroupFix(best, names[cand[0]], list(fixes))
    n_h = sum(max(1, fixes[i].n_hypotheses) for i in cand)
    merged = replace(best, status="ambiguous", n_hypotheses=n_h)
    return GroupFix(merged, "|".join(names[i] for i in cand), list(fixes))


class MapGroupLocalizer:
    """Single-scan localization on a group of maps (the robot is on one of them)."""

    def __init__(self, maps: Sequence[Map], lidar: LidarModel, settings: LocalizerSettings | None = None):
        if len(maps) < 2:
            raise ValueError("a map group needs at least 2 maps")
        self.maps = list(maps)
        self.names = [m.name for m in self.maps]
        self.localizers = [Localizer(m, lidar, settings) for m in self.maps]

    @classmethod
    def from_names(cls, names: Iterable[str], lidar: LidarModel, settings: LocalizerSettings | None = None):
        return cls([load_map(n) for n in names], lidar, settings)

    def localize(self, scan, priors=None, prior_covs=None) -> GroupFix:
        """One scan; ``priors`` / ``prior_covs``: one per map (or None)."""
        k = len(self.localizers)
        priors = [None] * k if priors is None else list(priors)
        prior_covs = [None] * k if prior_covs is None else list(prior_covs)
        fixes = [loc.localize(scan, p, c) for loc, p, c in zip(self.localizers, priors, prior_covs)]
        return merge_fixes(fixes, self.names)

    def localize_sequence(self, scans: Iterable, initial_pose=None, carry_prior: bool = True) -> Iterator[GroupFix]:
        """Scans in order, each map with its own prior chain started at ``initial_pose`` (field frame,
        shared by the maps). A prior does not name the side: name it by passing that side's map alone.
        ``carry_prior=False``: every scan on its own (``initial_pose`` must be None)."""
        if not carry_prior:
            if initial_pose is not None:
                raise ValueError("an initial pose is a prior carried into the sequence: it needs carry_prior=True")
            for scan in scans:
                yield self.localize(scan)
            return
        k = len(self.localizers)
        p0 = None if initial_pose is None else np.asarray(initial_pose, float).reshape(3)
        priors = [p0] * k
        covs = [None if p0 is None else loc.initial_prior_cov() for loc in self.localizers]
        vels = [VelocityEstimate(loc.settings) for loc in self.localizers]   # each map's own, as its prior
        for scan in scans:
            fixes = []
            for i, loc in enumerate(self.localizers):
                f = loc.localize(scan, priors[i], covs[i], *vels[i].current())
                vels[i].update(f)
                if f.status == "ok":
                    priors[i], covs[i] = f.pose, f.cov + loc.motion_cov()
                fixes.append(f)
            yield merge_fixes(fixes, self.names)

    def resolved_config(self) -> dict:
        cfg = self.localizers[0].resolved_config()
        cfg["map"] = ",".join(self.names)
        cfg["map_source"] = [m.source for m in self.maps]
        return cfg
