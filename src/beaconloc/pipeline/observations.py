"""Range-only (UWB anchors), bearing-only (infrared beacons, camera) and mixed localization from an
observations CSV (DESIGN.md: ``stamp,beacon,range,bearing[,range_sigma,bearing_sigma]``).

Symbols
    T_map_base = (x, y, theta)   robot base pose in the map frame (the sensor is at the base: the CSV's
                                 bearings are in the base frame, ``T_base_laser = 0``)
    b_j                          centre of map beacon j;  r_i, phi_i  range / bearing of row i
    r_i   = |b_j - t| + N(0, s_r^2)                    s_r: the row's range_sigma, else ``--range-sigma``
    phi_i = wrap(atan2(b_j - t) - theta) + N(0, s_b^2) s_b: the row's bearing_sigma, else ``--bearing-sigma``
    epoch                        the rows sharing one stamp

Single-epoch solution (``tracker none``), chosen by what the epoch measured:
    range+bearing   (the epoch has some range and some bearing, on the same rows or not; >= 3 measured
                    values in all) ``solvers.solve_pose`` (weighted Gauss-Newton, closed-form start,
                    covariance)
    range-only      ``solvers.trilaterate(refine=True)`` (>= 3 ranges): position and its covariance.
                    The heading is not observable: ``theta`` is written as the last known heading (the
                    previous fix's, else the initial pose's, else 0) with ``var_theta`` empty and
                    ``theta_observed = 0`` (POSES.csv needs a number in ``theta``; ignore heading errors
                    of such rows). With ``--tracker ekf`` the heading becomes observable through motion.
    bearing-only    ``solvers.triangulate_ls`` (>= 3 bearings; start: ToTal on the best triple).
Beacon identities: known ids (text, as the map writes them) are looked up in the map
(``Map.index_of``; an id not in the map is an error naming the CSV line); from there on the rows carry
map beacon indices. Unknown ids
(empty ``beacon``): when every unknown row has both range and bearing, ``identify.identify_global``;
otherwise every injective assignment of the unknown rows to the map beacons not named by a known row
is solved in one batch (at most ``max_assignments``, default 50,000) and the assignments whose pose lies
in the map's field and whose chi-square cost is within the ``fit_tail`` quantile (dof = constraints -
unknowns; a cost floor of ``fit_floor`` when dof = 0) fit. One fit -> ``ok``; several (distinct poses)
-> ``ambiguous`` (the best, or the one nearest the previous fix when only one lies within its gate,
is written; ``n_hypotheses`` counts them). With exactly as many constraints as unknowns (three bearings,
three ranges) every assignment fits exactly and only the field can tell them apart: expect
``ambiguous``. Rows that are clutter (matching no beacon) are not supported with unknown ids.

Tracking (``tracker ekf``, odometry CSV ``stamp,v,omega``): ``ekf.Ekf``; between epochs
``predict_velocity`` with the odometry's piecewise-constant (v, omega) (each sample holds until the
next); at each epoch one gated ``update`` with every row (range-only, bearing-only or both). Rows of
unknown identity are associated to the beacon of smallest NIS ``nu^T (H P H^T + R)^-1 nu`` when it
passes the gate and the second best does not. The filter starts at ``--initial-pose`` (cov from the
localizer settings) or at the first ``ok`` single-epoch fix (range-only: heading 0 with variance pi^2).
Before it starts, rows are the single-epoch solution.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from beaconloc.model.epoch import Epoch
from beaconloc.model.maps import Map
from beaconloc.pipeline import solvers

__all__ = ["ObservationSettings", "EpochFix", "ObservationLocalizer", "ObservationTracker",
           "MODES"]

MODES = ("range_bearing", "range_only", "bearing_only")
_EXTRA = ("n_hypotheses", "mode", "theta_observed")


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def _chi2(dof: int, tail: float) -> float:
    from beaconloc.pipeline.ekf import chi2_gate

    return chi2_gate(tail, dof)


@dataclass(frozen=True)
class ObservationSettings:
    """range_sigma (m), bearing_sigma (rad): noise of rows that carry no sigma of their own.
    fit_tail: upper-tail probability of the chi-square test an unknown-id assignment must pass.
    fit_floor: cost accepted when the fit has no redundancy (dof 0; numerically ~0 for any exact fit).
    field_margin (m): how far outside the map's field a hypothesis may lie.
    max_assignments: the most unknown-id assignments tried in one epoch (more -> ValueError).
    prior_gate: chi-square (3 dof) gate of a hypothesis around the previous fix (ambiguity resolution).
    motion_sigma_xy (m), motion_sigma_theta (rad): uncertainty added to the previous fix per epoch.
    """

    range_sigma: float = 0.05
    bearing_sigma: float = 0.02
    fit_tail: float = 1e-3
    fit_floor: float = 1e-6
    field_margin: float = 0.05
    max_assignments: int = 50_000
    prior_gate: float = 16.27
    motion_sigma_xy: float = 0.15
    motion_sigma_theta: float = 0.5

    def __post_init__(self):
        for name in ("range_sigma", "bearing_sigma", "fit_floor", "prior_gate", "motion_sigma_xy",
                     "motion_sigma_theta"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if not 0 < self.fit_tail < 1:
            raise ValueError(f"fit_tail must be in (0, 1), got {self.fit_tail!r}")
        if self.field_margin < 0 or int(self.max_assignments) < 1:
            raise ValueError("field_margin must be >= 0 and max_assignments >= 1")


@dataclass
class EpochFix:
    """One epoch's result: T_map_base ``pose`` (3,), ``cov`` (3, 3) (NaN theta variance when the heading
    is not observed), ``status`` ok/ambiguous/no_fix, beacons used, hypotheses that fit, ``mode`` (one of
    MODES) and ``theta_observed``; ``beacon_index`` (n,) map beacon index per row (-1 = none)."""

    stamp: float
    pose: np.ndarray
    cov: np.ndarray
    status: str
    n_beacons: int
    n_hypotheses: int
    mode: str
    theta_observed: bool
    beacon_index: np.ndarray

    @property
    def has_pose(self) -> bool:
        return self.status != "no_fix"


class ObservationLocalizer:
    """Single-epoch localizer for one map (see the module docstring)."""

    def __init__(self, beacon_map: Map, settings: ObservationSettings | None = None):
        if len(beacon_map.beacons) < 2:
            raise ValueError(f"{beacon_map.source}: a map needs at least 2 beacons")
        self.map = beacon_map
        self.settings = settings or ObservationSettings()
        self.xy = np.ascontiguousarray(beacon_map.beacon_xy, float)
        self.ids = beacon_map.ids

    # -- input ------------------------------------------------------------------------------------
    def beacon_index(self, epoch: Epoch) -> np.ndarray:
        """Map beacon index per row (-1 = unknown id), from the rows' text ids (``Map.index_of``);
        ValueError naming the row's CSV line (else the epoch's stamp) for an id the map does not have
        and for one beacon named twice in an epoch."""
        out = np.full(len(epoch), -1, int)
        first = {}
        for i, b in enumerate(epoch.beacon.tolist()):
            if b == "":
                continue
            try:
                k = self.map.index_of(b)
            except KeyError as err:
                raise ValueError(f"{epoch.where(i)}: column 'beacon': {err}") from None
            if k in first:
                j = first[k]
                raise ValueError(f"{epoch.where(i)}: column 'beacon': beacon id {b!r} appears twice in the epoch "
                                 f"at {epoch.stamp:g} (also {epoch.where(j) if epoch.line[j] else f'row {j}'})")
            first[k] = i
            out[i] = k
        return out

    def rows(self, epoch: Epoch) -> np.ndarray:
        """Observation rows (n, 5) [range, bearing, var_r, 0, var_b], the sigmas filled in."""
        s = self.settings
        rs = np.where(np.isfinite(epoch.range_sigma), epoch.range_sigma, s.range_sigma)
        bs = np.where(np.isfinite(epoch.bearing_sigma), epoch.bearing_sigma, s.bearing_sigma)
        obs = np.zeros((len(epoch), 5))
        obs[:, 0] = epoch.range
        obs[:, 1] = epoch.bearing
        obs[:, 2] = rs ** 2
        obs[:, 4] = bs ** 2
        return obs

    @staticmethod
    def mode_of(obs: np.ndarray) -> str:
        has_r = np.isfinite(obs[:, 0])
        has_b = np.isfinite(obs[:, 1])
        if not has_b.any():
            return "range_only"
        if not has_r.any():
            return "bearing_only"
        return "range_bearing"

    # -- solving ----------------------------------------------------------------------------------
    def _solve_batch(self, obs: np.ndarray, lm: np.ndarray, mode: str, theta0: float):
        """P problems with the same rows ``obs`` (n, 5) and beacons ``lm`` (P, n, 2): pose (P, 3),
        cov (P, 3, 3), ok (P,), cost (P,)."""
        P = lm.shape[0]
        O = np.ascontiguousarray(np.broadcast_to(obs, (P,) + obs.shape))
        L = np.ascontiguousarray(lm)
        if mode == "range_only":
            res = solvers.trilaterate_batch(O, L, refine=True)
            pose = np.column_stack([res.p, np.full(P, theta0)])
            cov = np.full((P, 3, 3), np.nan)
            cov[:, :2, :2] = res.cov
            cov[:, 2, :2] = cov[:, :2, 2] = 0.0
            return pose, cov, np.asarray(res.ok, bool), np.asarray(res.cost, float)
        if mode == "bearing_only":
            res = solvers.triangulate_ls_batch(O, L)
        else:
            res = solvers.solve_pose_batch(O, L)
        return res.pose, res.cov, res.ok, res.cost

    def _n_constraints(self, obs: np.ndarray) -> tuple[int, int]:
        m = int(np.isfinite(obs[:, 0]).sum() + np.isfinite(obs[:, 1]).sum())
        unknowns = 2 if self.mode_of(obs) == "range_only" else 3
        return m, unknowns

    def _in_field(self, pose: np.ndarray) -> np.ndarray:
        f = self.map.field
        if f is None:
            return np.ones(len(pose), bool)
        return np.asarray(f.contains(pose[:, 0], pose[:, 1], margin=self.settings.field_margin), bool)

    def _assignments(self, known: np.ndarray) -> np.ndarray:
        """Every injective completion (A, n) of the per-row beacon indices ``known`` (-1 = unknown)."""
        unknown = np.flatnonzero(known < 0)
        free = [k for k in range(len(self.ids)) if k not in set(known[known >= 0].tolist())]
        if len(unknown) > len(free):
            return np.zeros((0, known.size), int)
        count = math.perm(len(free), len(unknown))
        if count > self.settings.max_assignments:
            raise ValueError(f"{len(unknown)} rows of unknown identity and {len(free)} candidate beacons: "
                             f"{count} assignments, more than max_assignments={self.settings.max_assignments}")
        perms = np.array(list(itertools.permutations(free, len(unknown))), int).reshape(count, len(unknown))
        out = np.broadcast_to(known, (count, known.size)).copy()
        out[:, unknown] = perms
        return out

    def localize(self, epoch: Epoch, prior=None, prior_cov=None, theta_hint: float = 0.0) -> EpochFix:
        """Localize one epoch. ``prior`` (3,) / ``prior_cov`` (3, 3): the previous fix (resolves an
        ambiguity when only one hypothesis lies within ``prior_gate``); ``theta_hint``: heading written
        for a range-only fix."""
        known = self.beacon_index(epoch)
        obs = self.rows(epoch)
        mode = self.mode_of(obs)
        n = len(epoch)
        m, unknowns = self._n_constraints(obs)
        none = EpochFix(float(epoch.stamp), np.full(3, np.nan), np.full((3, 3), np.nan), "no_fix", 0, 0, mode,
                        False, np.full(n, -1, int))
        if m < unknowns or n == 0:
            return none
        if mode == "range_only" and n < 3:
            return none  # two ranges: two mirror positions
        if mode == "bearing_only" and n < 3:
            return none
        if mode == "range_bearing" and np.all(known >= 0):
            cand = known[None]
        elif mode == "range_bearing" and np.all(np.isfinite(obs[:, :2])) and np.all(known < 0):
            return self._identify(epoch, obs, mode, prior, prior_cov)
        else:
            cand = known[None] if np.all(known >= 0) else self._assignments(known)
            if len(cand) == 0:
                return none
        pose, cov, ok, cost = self._solve_batch(obs, self.xy[cand], mode, theta_hint)
        good = ok & np.all(np.isfinite(pose), axis=1)
        if len(cand) > 1:  # unknown ids: the assignment must fit
            dof = m - unknowns
            thr = _chi2(dof, self.settings.fit_tail) if dof > 0 else self.settings.fit_floor
            good &= (cost <= thr) & self._in_field(pose)
        idx = np.flatnonzero(good)
        if idx.size == 0:
            return none
        idx = idx[np.argsort(cost[idx], kind="stable")]
        idx = self._distinct(pose, idx, mode)
        best = self._pick(pose, cov, idx, prior, prior_cov, mode)
        status = "ok" if idx.size == 1 or best is not None else "ambiguous"
        k = best if best is not None else idx[0]
        return EpochFix(float(epoch.stamp), pose[k].copy(), cov[k].copy(), status, n, int(idx.size), mode,
                        mode != "range_only", cand[k].copy())

    def _identify(self, epoch, obs, mode, prior, prior_cov) -> EpochFix:
        from beaconloc.pipeline.identify import IdentifyConfig, identify_global

        fld = None if self.map.field is None else np.asarray(self.map.field.polygon, float)
        cfg = IdentifyConfig(field=fld if fld is not None else np.zeros((0, 2)),
                             field_margin=self.settings.field_margin)
        hyps = identify_global(obs, self.map, config=cfg)
        n = len(epoch)
        if not hyps:
            return EpochFix(float(epoch.stamp), np.full(3, np.nan), np.full((3, 3), np.nan), "no_fix", 0, 0, mode,
                            False, np.full(n, -1, int))
        pose = np.array([h.pose for h in hyps], float)
        cov = np.array([h.cov for h in hyps], float)
        idx = np.arange(len(hyps))
        best = self._pick(pose, cov, idx, prior, prior_cov, mode)
        status = "ok" if len(hyps) == 1 or best is not None else "ambiguous"
        h = hyps[best if best is not None else 0]
        return EpochFix(float(epoch.stamp), np.asarray(h.pose, float).copy(), np.asarray(h.cov, float).copy(),
                        status, int(h.n_matched), len(hyps), mode, True, np.asarray(h.beacon_of_obs, int).copy())

    def _distinct(self, pose, idx, mode, tol_xy: float = 0.02, tol_theta: float = 0.02) -> np.ndarray:
        keep: List[int] = []
        for k in idx:
            same = False
            for j in keep:
                if np.hypot(*(pose[k, :2] - pose[j, :2])) < tol_xy and (
                        mode == "range_only" or abs(_wrap(pose[k, 2] - pose[j, 2])) < tol_theta):
                    same = True
                    break
            if not same:
                keep.append(int(k))
        return np.array(keep, int)

    def _pick(self, pose, cov, idx, prior, prior_cov, mode) -> Optional[int]:
        """The only hypothesis within the prior gate, else None."""
        if prior is None or idx.size < 2:
            return None
        prior = np.asarray(prior, float)
        S = np.asarray(prior_cov, float) + np.nan_to_num(cov[idx], nan=0.0)
        d = pose[idx] - prior
        d[:, 2] = _wrap(d[:, 2])
        if mode == "range_only":
            d2 = np.array([d[i, :2] @ np.linalg.solve(S[i, :2, :2], d[i, :2]) for i in range(idx.size)])
        else:
            d2 = np.array([d[i] @ np.linalg.solve(S[i], d[i]) for i in range(idx.size)])
        inside = np.flatnonzero(d2 <= self.settings.prior_gate)
        return int(idx[inside[0]]) if inside.size == 1 else None


class ObservationTracker:
    """EKF over the epochs with velocity odometry (see the module docstring).

    ``odometry``: dict with ``stamp, v, omega`` arrays (``formats.read_odometry_csv``)."""

    def __init__(self, localizer: ObservationLocalizer, odometry: dict, initial_pose=None,
                 initial_cov=None, gate: float = 9.21):
        from beaconloc.pipeline.ekf import Ekf

        self.loc = localizer
        self.t_odo = np.asarray(odometry["stamp"], float)
        self.v = np.asarray(odometry["v"], float)
        self.w = np.asarray(odometry["omega"], float)
        if self.t_odo.size == 0:
            raise ValueError("odometry CSV has no rows")
        self.gate = float(gate)
        self._Ekf = Ekf
        self.ekf = None
        self.t = None
        self.heading_known = False
        if initial_pose is not None:
            c = np.diag([0.25 ** 2, 0.25 ** 2, 0.5 ** 2]) if initial_cov is None else initial_cov
            self.ekf = Ekf(initial_pose, c)
            self.heading_known = True

    def _predict_to(self, t: float) -> None:
        if self.t is None:
            self.t = t
            return
        t0 = self.t
        if t <= t0:
            return
        # (v, omega) of sample k holds from its stamp to the next sample's; before the first, the first
        cuts = self.t_odo[(self.t_odo > t0) & (self.t_odo < t)]
        edges = np.concatenate([[t0], cuts, [t]])
        for a, b in zip(edges[:-1], edges[1:]):
            if b <= a:
                continue
            k = max(int(np.searchsorted(self.t_odo, a, side="right")) - 1, 0)
            self.ekf.predict_velocity(self.v[k], self.w[k], b - a)
        self.t = t

    def _associate(self, obs: np.ndarray, known: np.ndarray) -> np.ndarray:
        from beaconloc.pipeline.ekf import predict_observations

        idx = known.copy()
        if np.all(idx >= 0):
            return idx
        z, H = predict_observations(self.ekf.pose, (0.0, 0.0, 0.0), self.loc.xy)
        P = self.ekf.cov
        taken = set(idx[idx >= 0].tolist())
        for i in np.flatnonzero(idx < 0):
            meas = np.isfinite(obs[i, :2])
            R = np.diag([obs[i, 2], obs[i, 4]])[np.ix_(meas, meas)]
            nis = np.full(len(self.loc.xy), np.inf)
            for j in range(len(self.loc.xy)):
                if j in taken:
                    continue
                nu = obs[i, :2] - z[j]
                nu[1] = _wrap(nu[1])
                Hj = H[j][meas]
                S = Hj @ P @ Hj.T + R
                nis[j] = float(nu[meas] @ np.linalg.solve(S, nu[meas]))
            order = np.argsort(nis)
            g = self.gate if meas.sum() == 2 else _chi2(1, 0.01)
            if nis[order[0]] <= g and (len(order) < 2 or nis[order[1]] > g):
                idx[i] = order[0]
                taken.add(int(order[0]))
        return idx

    def step(self, epoch: Epoch, single: EpochFix) -> EpochFix:
        """Advance to ``epoch`` and update; ``single`` is that epoch's single-epoch fix."""
        if self.ekf is None:
            if single.status != "ok":
                return single
            pose = single.pose.copy()
            cov = single.cov.copy()
            if not single.theta_observed:
                pose[2] = 0.0
                cov[2, :] = cov[:, 2] = 0.0
                cov[2, 2] = math.pi ** 2
            self.ekf = self._Ekf(pose, cov + np.eye(3) * 1e-9)
            self.heading_known = single.theta_observed
            self.t = float(epoch.stamp)
            return single
        self._predict_to(float(epoch.stamp))
        obs = self.loc.rows(epoch)
        known = self.loc.beacon_index(epoch)
        idx = self._associate(obs, known)
        use = idx >= 0
        n_used = 0
        if use.any():
            res = self.ekf.update(obs[use], self.loc.xy[idx[use]], gate=self.gate)
            n_used = res.n_used
        if n_used and self.loc.mode_of(obs[use]) != "range_only":
            self.heading_known = True
        cov = self.ekf.cov.copy()
        if cov[2, 2] < (0.5) ** 2:
            self.heading_known = True
        return EpochFix(float(epoch.stamp), self.ekf.pose.copy(), cov, "ok", int(n_used), 1,
                        self.loc.mode_of(obs), bool(self.heading_known), idx)
