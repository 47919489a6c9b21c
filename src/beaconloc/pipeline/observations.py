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
next, its noise from ``smoother.MotionNoise``); at each epoch one ``update`` with every row, each range /
bearing weighted by its LOS probability under a mixture (``RobustSettings``: LOS, NLOS biased long,
outlier; no hard gate), with the given variances scaled by a running estimate from the innovations.
The filter is lost (rows ``ambiguous``) when the recent ranges stop fitting; a robust pose-graph solve of
the last ``window_s`` seconds (``smoother.solve_window``) then re-initialises it, and also starts it
when no single epoch gives a fix (one range per epoch). Once started, a live fixed-lag smoother
(``RobustSettings.live_smoother``, ``_live_step``) re-solves the last ``live_window_s`` seconds at every
epoch (the robust factors of the offline smoother, the epochs that leave the window marginalised into an
information-form prior on its first pose, ``smoother.marginalize_first``); the row is its newest pose and
marginal, and the EKF restarts from them (its mixture weights and monitor see the smoother's
prediction). ``lag_s`` > 0 also writes each epoch's row ``lag_s`` seconds late from the same window
(``finish``). ``RobustSettings(robust=False)``: the plain EKF with the ``gate``. Rows of
unknown identity are associated to the beacon of smallest NIS ``nu^T (H P H^T + R)^-1 nu`` when it
passes the gate and the second best does not. The filter starts at ``--initial-pose`` (cov from the
localizer settings) or at the first ``ok`` single-epoch fix (range-only: heading 0 with variance pi^2).
Before it starts, rows are the single-epoch solution.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from collections import deque
from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from beaconloc.model.epoch import Epoch
from beaconloc.model.maps import Map
from beaconloc.pipeline import solvers
from beaconloc.pipeline.smoother import MotionNoise, RangeMixture, mixture_weights

__all__ = ["ObservationSettings", "EpochFix", "ObservationLocalizer", "ObservationTracker",
           "RobustSettings", "MotionNoise", "MODES"]

MODES = ("range_bearing", "range_only", "bearing_only")
_EXTRA = ("n_hypotheses", "mode", "theta_observed")
_CHI2_1_MEDIAN = 0.454936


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
    variance_window: how many recent redundant fixes (dof > 0) pool the a posteriori variance factor
    s0^2 = sum cost / sum dof (0 = off); an epoch whose own cost is beyond the 99.9 % chi-square quantile
    (scaled by s0^2) is left out of the pool. A fix's covariance is multiplied by max(1, s0^2, its own
    cost / dof when it is such an outlier); the pool counts once it holds ``variance_min_dof`` dof.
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
    variance_window: int = 50
    variance_min_dof: int = 20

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
        self._vf: deque = deque(maxlen=max(int(self.settings.variance_window), 1))  # (cost, dof)

    @property
    def variance_factor(self) -> float:
        """The pooled a posteriori variance factor s0^2 (1 until the pool holds enough dof)."""
        if not self._vf:
            return 1.0
        a = np.array(self._vf, float)
        if a[:, 1].sum() < self.settings.variance_min_dof:
            return 1.0
        return max(1.0, float(a[:, 0].sum() / a[:, 1].sum()))

    def _scale_cov(self, cov: np.ndarray, cost: float, dof: int) -> np.ndarray:
        """Multiply a fix's covariance by the variance factor (see ``ObservationSettings``); pools its cost."""
        if self.settings.variance_window <= 0 or dof <= 0 or not math.isfinite(cost):
            return cov
        f = self.variance_factor
        own = cost / dof
        if cost > f * _chi2(dof, 1e-3):
            f = max(f, own)
        else:
            self._vf.append((cost, dof))
        return cov * f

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
        c = cov[k].copy()
        if status == "ok":
            c = self._scale_cov(c, float(cost[k]), m - unknowns)
        return EpochFix(float(epoch.stamp), pose[k].copy(), c, status, n, int(idx.size), mode,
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


@dataclass(frozen=True)
class RobustSettings:
    """The tracker's robust update, noise adaptation, consistency monitor and window recovery.

    robust: False = a plain EKF (every associated row used with its given sigma, no gate, no recovery).
    mixture: the per-range model (``smoother.RangeMixture``: LOS / NLOS biased long / outlier).
    min_weight: a range or bearing whose LOS probability is below it does not enter the update.
    noise_window: how many recent LOS-classified components estimate the noise scale lam (the factor on
        the given variances: median(nu^2 / (H P H^T + lam R)) = 0.455, the chi-square(1) median), clipped
        to [1, max_scale]; ``min_noise_samples`` before it is used.
    monitor_window, lost_outliers, lost_share: the filter is lost (rows ``ambiguous``) when, among the last
        ``monitor_window`` ranges, ``lost_outliers`` are gross outliers (no LOS or NLOS explanation) or a
        share ``lost_share`` is not LOS, or the NIS of the last ``nis_window`` LOS ranges sums beyond its
        99.9 % chi-square quantile.
    window_s: seconds of history the window solver uses; check_every: epochs between window checks of a
        tracking filter (1 while lost); heading_std_max (rad), position_std_max (m): the window's last pose
        must be at least that well determined; basin_margin: the cost gap (negative log-likelihood) to the
        best different solution of the window for it to be unambiguous; min_ranges: LOS ranges needed,
        from >= 3 anchors.
    burst_s, smooth_rounds, adapt_odometry, local_s: the offline smoother (``ObservationTracker.smooth``):
        mean NLOS burst (s) of its per-anchor LOS/NLOS chain (``smoother.burst_weights``), rounds of
        noise-scale (variance component) estimation, whether the odometry's noise scale is estimated
        too (else the given ``MotionNoise`` holds), and the half-width (s) of the stretch around each pose
        whose ranges must fit for the pose to be ``ok``.
    live_smoother, live_window_s, live_iterations, lag_s: the live fixed-lag smoother
        (``ObservationTracker._live_step``): the last ``live_window_s`` seconds of epochs re-solved at every
        epoch with the offline smoother's robust factors, older epochs marginalised into a prior, at most
        ``live_iterations`` Gauss-Newton steps, the range-noise scale by variance components over the
        window. It runs when ``live_smoother`` (the live rows are then its newest pose) or ``lag_s`` > 0:
        row k is then its estimate of epoch k once the epochs up to ``lag_s`` seconds later are in
        (``ObservationTracker.finish``).
    """

    robust: bool = True
    mixture: RangeMixture = RangeMixture()
    min_weight: float = 0.02
    noise_window: int = 60
    min_noise_samples: int = 20
    max_scale: float = 100.0
    monitor_window: int = 20
    lost_outliers: int = 3
    lost_share: float = 0.6
    nis_window: int = 10
    window_s: float = 6.0
    check_every: int = 10
    heading_std_max: float = 0.3
    position_std_max: float = 0.3
    basin_margin: float = 5.0
    min_ranges: int = 10
    burst_s: float = 2.0
    smooth_rounds: int = 6
    adapt_odometry: bool = True
    local_s: float = 3.0
    live_smoother: bool = True
    live_window_s: float = 6.0
    live_iterations: int = 1
    lag_s: float = 0.0

    def __post_init__(self):
        if not (math.isfinite(self.lag_s) and 0 <= self.lag_s < self.live_window_s - 1.0):
            raise ValueError(f"lag_s must be in [0, live_window_s - 1) = [0, {self.live_window_s - 1.0:g}), "
                             f"got {self.lag_s!r}")


class ObservationTracker:
    """EKF over the epochs with velocity odometry (see the module docstring).

    ``odometry``: dict with ``stamp, v, omega`` arrays (``formats.read_odometry_csv``); ``motion``: the
    odometry's noise (``smoother.MotionNoise``); ``robust``: ``RobustSettings``."""

    def __init__(self, localizer: ObservationLocalizer, odometry: dict, initial_pose=None,
                 initial_cov=None, gate: float = 9.21, motion: MotionNoise | None = None,
                 robust: RobustSettings | None = None):
        from beaconloc.pipeline.ekf import Ekf

        self.loc = localizer
        self.t_odo = np.asarray(odometry["stamp"], float)
        self.v = np.asarray(odometry["v"], float)
        self.w = np.asarray(odometry["omega"], float)
        if self.t_odo.size == 0:
            raise ValueError("odometry CSV has no rows")
        self.gate = float(gate)
        self.motion = motion or MotionNoise()
        self.rs = robust or RobustSettings()
        self._Ekf = Ekf
        self.ekf = None
        self.t = None
        self.heading_known = False
        self.lost = False
        self.lam = {True: 1.0, False: 1.0}  # noise scale of ranges (True) and bearings (False)
        self._noise = {True: deque(maxlen=self.rs.noise_window), False: deque(maxlen=self.rs.noise_window)}
        self._monitor: deque = deque(maxlen=self.rs.monitor_window)  # per range: 0 LOS, 1 NLOS, 2 outlier
        self._nis: deque = deque(maxlen=self.rs.nis_window)  # NIS of the recent LOS ranges (NaN: not LOS)
        self._hist: deque = deque()  # [stamp, lm (n, 2), z (n,), sigma (n,), is_range (n,), rows' beacons,
        #                               ekf pose or None, beacon per factor (n,), epoch number]
        self._p_nlos = np.full(len(self.loc.xy), self.rs.mixture.p_nlos)  # per beacon, follows bursts
        self._since_check = 0
        self.n_recoveries = 0
        self._k = -1  # epochs stepped, minus one
        self.lagged: List[Optional[EpochFix]] = []  # per epoch: the row delayed by lag_s (``finish``)
        self._live: deque = deque()  # the live window's entries (``_live_entry``)
        self._live_prior = None  # (x0, L, b): the prior on the live window's first pose (information form)
        self._live_res = None  # its last solution (``smoother.WindowResult``)
        self._live_good = False
        self._lam_live = None  # the live window's range-noise scale (variance components), None: not yet
        self._emitted = -1  # the last epoch written into ``lagged``
        self.why = ""  # why the last window solution was not used (diagnostics)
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
            sv, sw = self.motion.sigmas(self.v[k], self.w[k], b - a)
            self.ekf.core.predict_velocity(float(self.v[k]), float(self.w[k]), float(b - a), sv, sw)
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

    # -- the robust update ------------------------------------------------------------------------
    def _robust_update(self, obs: np.ndarray, idx: np.ndarray) -> int:
        """Mixture-weighted update of the rows with a beacon: each range / bearing component's LOS
        probability w (innovation against the prior, S = H P H^T + lam R) divides its variance; below
        ``min_weight`` it is left out. Feeds the noise estimate and the monitor. Returns components used."""
        from beaconloc.pipeline.ekf import predict_observations

        rs = self.rs
        use = np.flatnonzero(idx >= 0)
        if use.size == 0:
            return 0
        zhat, H = predict_observations(self.ekf.pose, (0.0, 0.0, 0.0), self.loc.xy[idx[use]])
        P = self.ekf.cov
        o = obs[use].copy()
        o[:, 3] = 0.0
        n_used = 0
        for r, i in enumerate(use):
            for comp, is_range in ((0, True), (1, False)):
                if not np.isfinite(o[r, comp]):
                    continue
                var_col = 2 if is_range else 4
                h = H[r, comp]
                hph = float(h @ P @ h)
                R = float(obs[i, var_col])
                nu = float(o[r, comp] - zhat[r, comp])
                if not is_range:
                    nu = float(_wrap(nu))
                S = hph + self.lam[is_range] * R
                pn = self._p_nlos[idx[i]] if is_range else 0.0
                w, wn, _ = mixture_weights(np.array([nu]), np.array([math.sqrt(S)]), np.array([is_range]),
                                           rs.mixture, np.array([pn]))
                w, wn = float(w[0]), float(wn[0])
                if is_range:
                    self._monitor.append(0 if w >= 0.5 else (1 if wn >= 0.5 else 2))
                    self._nis.append(min(nu * nu / S, 25.0) if w >= 0.5 else math.nan)
                    # NLOS comes in bursts: the next range of this anchor starts from this one's posterior
                    self._p_nlos[idx[i]] = min(0.8, rs.mixture.p_nlos + 0.7 * wn)
                if w >= 0.5:
                    self._noise[is_range].append((nu * nu, hph, R))
                if w < rs.min_weight:
                    o[r, comp] = np.nan
                else:
                    o[r, var_col] = self.lam[is_range] * R / w
                    n_used += 1
        keep = np.isfinite(o[:, 0]) | np.isfinite(o[:, 1])
        if keep.any():
            self.ekf.update(o[keep], self.loc.xy[idx[use][keep]], gate=math.inf)
        for is_range in (True, False):
            self._update_scale(is_range)
        return n_used

    def _update_scale(self, is_range: bool) -> None:
        """lam with median(nu^2 / (hph + lam R)) = 0.455 over the recent LOS components, in [1, max_scale]."""
        d = self._noise[is_range]
        if len(d) < self.rs.min_noise_samples:
            return
        a = np.array(d)
        nu2, hph, R = a[:, 0], a[:, 1], a[:, 2]
        med = _CHI2_1_MEDIAN
        lo, hi = 1.0, self.rs.max_scale
        if np.median(nu2 / (hph + lo * R)) <= med:
            self.lam[is_range] = lo
            return
        for _ in range(30):
            mid = math.sqrt(lo * hi)
            if np.median(nu2 / (hph + mid * R)) > med:
                lo = mid
            else:
                hi = mid
        self.lam[is_range] = hi

    def _is_lost(self) -> bool:
        nis = np.array(self._nis, float)
        nis = nis[np.isfinite(nis)]
        if nis.size >= self.rs.nis_window // 2 and nis.sum() > _chi2(nis.size, 1e-3):
            return True  # the LOS ranges, taken together, do not fit the state
        m = np.array(self._monitor, int)
        if m.size < self.rs.monitor_window // 2:
            return False
        return bool(np.sum(m == 2) >= self.rs.lost_outliers or np.mean(m != 0) >= self.rs.lost_share)

    # -- the window solver ------------------------------------------------------------------------
    def _remember(self, stamp: float, obs: np.ndarray, idx: np.ndarray) -> None:
        lm, z, sg, isr, grp = [], [], [], [], []
        for i in np.flatnonzero(idx >= 0):
            for comp, var_col, is_range in ((0, 2, True), (1, 4, False)):
                if np.isfinite(obs[i, comp]):
                    lm.append(self.loc.xy[idx[i]])
                    z.append(obs[i, comp])
                    sg.append(math.sqrt(obs[i, var_col]))
                    isr.append(is_range)
                    grp.append(int(idx[i]))
        self._hist.append([stamp, np.array(lm, float).reshape(-1, 2), np.array(z, float), np.array(sg, float),
                           np.array(isr, bool), idx[idx >= 0].copy(), None, np.array(grp, int), self._k])
        while self._hist and self._hist[0][0] < stamp - self.rs.window_s:
            self._hist.popleft()

    def _window(self, use_grid: bool):
        """Solve the recent epochs' poses; returns (pose (3,), cov (3, 3)) of the last epoch when the
        solution is unambiguous, consistent and well determined, else None."""
        from beaconloc.pipeline.smoother import increments, initial_guesses, solve_window

        rs = self.rs
        H = [h for h in self._hist if h[2].size]
        if len(H) < 2:
            return None
        stamps = np.array([h[0] for h in self._hist])
        k_of = np.concatenate([np.full(h[2].size, k, int) for k, h in enumerate(self._hist)])
        lm = np.concatenate([h[1] for h in self._hist])
        z = np.concatenate([h[2] for h in self._hist])
        isr = np.concatenate([h[4] for h in self._hist])
        sig = np.concatenate([h[3] for h in self._hist]) * np.sqrt(np.where(isr, self.lam[True], self.lam[False]))
        if int(np.sum(isr)) < rs.min_ranges:
            return None
        bursts = {"t": stamps[k_of], "group": np.concatenate([h[7] for h in self._hist]), "burst_s": rs.burst_s}
        U, C = increments(self.t_odo, self.v, self.w, stamps, self.motion)
        starts = []
        if all(h[6] is not None for h in self._hist):
            starts.append(np.array([h[6] for h in self._hist]))
        if use_grid or not starts:
            starts += [X for _, X in initial_guesses(U, k_of, lm, z, sig, isr, rs.mixture)[:3]]
        sols = []
        for X0 in starts:
            res = solve_window(X0, U, C, k_of, lm, z, sig, isr, rs.mixture, **bursts)
            sols.append(res)
        if not sols:
            return None
        sols.sort(key=lambda r: r.cost)
        best = sols[0]
        # the window's own a posteriori variance factor on the ranges' noise (the given sigma may be low)
        scale = 1.0
        for _ in range(3):
            f = best.chi2_los / max(best.n_eff - 3.0, 1.0)
            if f < 1.2 or scale * f > rs.max_scale:
                break
            scale *= f
            sig = sig * math.sqrt(f)
            sols = sorted((solve_window(r.poses, U, C, k_of, lm, z, sig, isr, rs.mixture, **bursts) for r in sols),
                          key=lambda r: r.cost)
            best = sols[0]
        for other in sols[1:]:  # a different solution nearly as likely: ambiguous
            d = other.poses[-1] - best.poses[-1]
            if (np.hypot(d[0], d[1]) > 0.1 or abs(_wrap(d[2])) > 0.2) and other.cost - best.cost < rs.basin_margin:
                self.why = "ambiguous"
                return None
        good = best.w >= 0.5
        anchors = {tuple(p) for p in np.round(lm[good & isr], 6)}
        if int(np.sum(good & isr)) < rs.min_ranges or len(anchors) < 3:
            self.why = "few ranges"
            return None
        if best.chi2_los > _chi2(max(int(round(best.n_eff)), 1), 1e-3):
            self.why = f"chi2 {best.chi2_los:.1f} n {best.n_eff:.1f}"
            return None
        cov = best.cov_last
        if not np.all(np.isfinite(cov)) or cov[2, 2] > rs.heading_std_max ** 2 or \
                cov[0, 0] + cov[1, 1] > rs.position_std_max ** 2:
            self.why = f"std {np.sqrt(np.diag(cov))}"
            return None
        self.why = "ok"
        if len(self._noise[True]) < rs.min_noise_samples:
            self.lam[True] = min(max(self.lam[True], self.lam[True] * scale), rs.max_scale)
            # no noise scale learned yet: the window's own, from few dof, is uncertain; the covariance
            # takes its 95 % upper bound (chi-square / its lower 5 % quantile)
            dof = max(int(round(best.n_eff)) - 3, 1)
            cov = cov * max(1.0, best.chi2_los / _chi2(dof, 0.95))
        for h, X in zip(self._hist, best.poses):  # later checks start from this solution
            h[6] = X.copy()
        return best.poses[-1].copy(), 0.5 * (cov + cov.T)

    def _check(self, force_grid: bool):
        """Window check: re-initialise the filter from the window when it is lost or disagrees with it."""
        self._since_check = 0
        saved = [None if h[6] is None else h[6].copy() for h in self._hist]
        sol = self._window(use_grid=force_grid or self.lost)
        if sol is None:
            return False
        pose, cov = sol
        d = pose - self.ekf.pose
        d[2] = _wrap(d[2])
        S = self.ekf.cov + cov
        try:
            d2 = float(d @ np.linalg.solve(S, d))
        except np.linalg.LinAlgError:
            d2 = math.inf
        if not (self.lost or d2 > _chi2(3, 1e-3)):
            for h, X in zip(self._hist, saved):  # the filter stands: keep its own track as the next start
                h[6] = X
            return False
        self.ekf.reset(pose, cov + np.eye(3) * 1e-9)
        self.n_recoveries += 1
        self.heading_known = True
        self._monitor.clear()
        self._nis.clear()
        self.lost = False
        return True

    def step(self, epoch: Epoch, single: EpochFix) -> EpochFix:
        """Advance to ``epoch`` and update; ``single`` is that epoch's single-epoch fix. Returns the
        epoch's live row (no later epoch used); with ``RobustSettings.lag_s`` the delayed rows collect in
        ``lagged`` (see ``finish``)."""
        self._k += 1
        self.lagged.append(None)
        fix = self._step(epoch, single)
        if self.lagged[self._k] is None:
            self.lagged[self._k] = fix
        return fix

    def finish(self) -> List[EpochFix]:
        """The rows delayed by ``lag_s`` (``RobustSettings``), one per epoch stepped: row k is the fixed-lag
        window's estimate of epoch k once the first epoch ``lag_s`` seconds after it was processed (the
        last ``lag_s`` seconds of a drive: from the final window); rows the live window never held are the
        live rows. With ``lag_s`` 0 (or no live window) these are the live rows."""
        if self.rs.lag_s > 0 and self._live_res is not None:
            self._emit(math.inf)
        return list(self.lagged)

    @property
    def _windowed(self) -> bool:
        """Whether the live fixed-lag window runs (``live_smoother`` or a ``lag_s``; robust only)."""
        return self.rs.robust and (self.rs.live_smoother or self.rs.lag_s > 0)

    def _step(self, epoch: Epoch, single: EpochFix) -> EpochFix:
        obs = self.loc.rows(epoch)
        known = self.loc.beacon_index(epoch)
        rs = self.rs
        if self.ekf is None:
            if rs.robust and np.all(known >= 0):
                self._remember(float(epoch.stamp), obs, known)
            if single.status == "ok":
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
            if not rs.robust:
                return single
            self._since_check += 1
            if self._since_check < rs.check_every // 2:
                return single
            self._since_check = 0
            sol = self._window(use_grid=True)
            if sol is None:
                return single
            self.ekf = self._Ekf(sol[0], sol[1] + np.eye(3) * 1e-9)
            self.heading_known = True
            self.t = float(epoch.stamp)
            self._hist[-1][6] = self.ekf.pose.copy()
            if self._windowed:
                self._live_restart()
            return EpochFix(float(epoch.stamp), self.ekf.pose.copy(), self.ekf.cov.copy(), "ok",
                            len(epoch), 1, self.loc.mode_of(obs), True, known)
        self._predict_to(float(epoch.stamp))
        idx = self._associate(obs, known)
        use = idx >= 0
        n_used = 0
        if not rs.robust:
            if use.any():
                n_used = self.ekf.update(obs[use], self.loc.xy[idx[use]], gate=self.gate).n_used
        else:
            before = (self.ekf.pose.copy(), self.ekf.cov.copy())
            n_used = self._robust_update(obs, idx)
            self._remember(float(epoch.stamp), obs, idx)
            self._hist[-1][6] = self.ekf.pose.copy()
            self.lost = self.lost or self._is_lost()
            self._since_check += 1
            recovered = False
            if self.lost or self._since_check >= rs.check_every:
                if self._check(force_grid=False):
                    self._hist[-1][6] = self.ekf.pose.copy()
                    recovered = True
            if self._windowed:
                self._live_step(before, recovered)
        if n_used and self.loc.mode_of(obs[use]) != "range_only":
            self.heading_known = True
        cov = self.ekf.cov.copy()
        if cov[2, 2] < (0.5) ** 2:
            self.heading_known = True
        status = "ambiguous" if self.lost else "ok"
        if self._windowed and self._live_res is not None:
            if not self._live_good:
                status = "ambiguous"
            if rs.lag_s > 0:
                self._emit(float(epoch.stamp) - rs.lag_s, status)
        return EpochFix(float(epoch.stamp), self.ekf.pose.copy(), cov, status, int(n_used), 1,
                        self.loc.mode_of(obs), bool(self.heading_known), idx)

    # -- the live fixed-lag smoother --------------------------------------------------------------
    def _live_entry(self, h, X, u=None, C=None) -> list:
        """A live-window entry from a history entry ``h`` (``_remember``): [stamp, lm, z, sigma, is_range,
        beacon per factor, pose estimate X (3,), LOS weights (n,) or None, odometry increment from the
        previous entry u (3,) and its covariance C (3, 3) (None for the first), epoch number]."""
        return [h[0], h[1], h[2], h[3], h[4], h[7], np.array(X, float), None, u, C, h[8]]

    def _live_restart(self) -> None:
        """(Re)start the live window from the recovery window's solution (every ``_hist`` pose set), no prior."""
        from beaconloc.pipeline.smoother import increments

        H = [h for h in self._hist if h[6] is not None]
        stamps = np.array([h[0] for h in H])
        U, C = increments(self.t_odo, self.v, self.w, stamps, self.motion)
        self._live = deque(self._live_entry(h, h[6], None if j == 0 else U[j - 1], None if j == 0 else C[j - 1])
                           for j, h in enumerate(H))
        self._live_prior = None
        self._live_res = None

    def _live_step(self, before, recovered: bool) -> None:
        """One epoch of the live fixed-lag smoother: the newest epoch (its factors from ``_hist``) joins the
        window (started from the filter's updated pose), epochs older than ``live_window_s`` are
        marginalised into a Gaussian prior on the first pose kept (``smoother.marginalize_first``, their
        weights frozen), and the window is re-solved with the robust factors of the offline smoother
        (``solve_window``: per-anchor LOS / NLOS burst chains, noise scaled by lam), warm-started, at most
        ``live_iterations`` Gauss-Newton steps. The filter is then set to the newest pose and its marginal.
        ``before``: the filter's (pose, cov) before this epoch's update (the prior of a window started
        here); ``recovered``: the window check just re-initialised the filter (restart from its window)."""
        from beaconloc.pipeline.smoother import _residuals, increments, marginalize_first, solve_window

        rs = self.rs
        h = self._hist[-1]
        stamp = float(h[0])
        if recovered:
            self._live_restart()
        elif not self._live:
            self._live = deque([self._live_entry(h, before[0])])
            self._live_prior = (before[0].copy(), np.linalg.inv(before[1]), np.zeros(3))
        else:
            prev = self._live[-1]
            U, C = increments(self.t_odo, self.v, self.w, np.array([prev[0], stamp]), self.motion)
            self._live.append(self._live_entry(h, self.ekf.pose, U[0], C[0]))
        if self._lam_live is None:
            self._lam_live = self.lam[True]
        lam = {True: self._lam_live, False: self.lam[False]}
        while len(self._live) > 2 and self._live[0][0] < stamp - rs.live_window_s:
            a, b = self._live[0], self._live[1]
            sig = a[3] * np.sqrt(np.where(a[4], lam[True], lam[False]))
            w = np.ones(a[2].size) if a[7] is None else a[7]
            try:
                self._live_prior = marginalize_first(np.array([a[6], b[6]]), b[8], b[9], a[1], a[2], sig, a[4],
                                                     w, 1.0, self._live_prior)
            except np.linalg.LinAlgError:
                self._live_prior = None
            self._live.popleft()
        L = self._live
        k_of = np.concatenate([np.full(e[2].size, j, int) for j, e in enumerate(L)])
        lm = np.concatenate([e[1] for e in L]).reshape(-1, 2)
        z = np.concatenate([e[2] for e in L])
        isr = np.concatenate([e[4] for e in L]).astype(bool)
        sig = np.concatenate([e[3] for e in L]) * np.sqrt(np.where(isr, lam[True], lam[False]))
        grp = np.concatenate([e[5] for e in L])
        stamps = np.array([e[0] for e in L])
        U = np.array([e[8] for e in list(L)[1:]], float).reshape(-1, 3)
        C = np.array([e[9] for e in list(L)[1:]], float).reshape(-1, 3, 3)
        X0 = np.array([e[6] for e in L])
        self._live_good = False
        if self._live_prior is None and int(np.sum(isr)) < rs.min_ranges:
            self._live_res = None
            return
        # every pose's marginal for the noise estimate every ``check_every`` epochs (and while it is being
        # learned), else only the newest pose's and those of the epochs whose lagged row is not yet written
        vce = self._k % rs.check_every == 0 or len(self._noise[True]) < rs.min_noise_samples
        start = len(L) - 1
        if rs.lag_s > 0:
            start = min([j for j, e in enumerate(L) if e[10] > self._emitted] + [start])
        res = solve_window(X0, U, C, k_of, lm, z, sig, isr, rs.mixture, prior_info=self._live_prior,
                           iterations=rs.live_iterations, t=stamps[k_of], group=grp, burst_s=rs.burst_s,
                           all_marginals=True, tol=1e-4, relinearise=False,
                           marginals_from=0 if vce else start)
        if not (np.all(np.isfinite(res.poses)) and np.all(np.isfinite(res.cov[start:]))):
            self._live_res = None
            return
        n = np.cumsum([0] + [e[2].size for e in L])
        for j, e in enumerate(L):
            e[6] = res.poses[j].copy()
            e[7] = res.w[n[j]:n[j + 1]].copy()
        # the range-noise scale by variance components over the window (as the offline smoother): each
        # range's redundancy r_i = w_i (1 - w_i J_i S_k J_i^T / s_i^2), lam *= sum w chi^2 / sum r
        f = 1.0
        red = 0.0
        if vce:
            ev, J = _residuals(res.poses, k_of, lm, z, isr)
            hat = (res.w / sig ** 2) * np.einsum("ni,nij,nj->n", J, res.cov[k_of], J)
            red = float(np.sum((res.w * (1 - hat))[isr]))
        if red >= rs.min_noise_samples / 2:
            new_lam = float(np.clip(self._lam_live * np.sum((res.w * (ev / sig) ** 2)[isr]) / red, 1.0,
                                    rs.max_scale))
            f = new_lam / self._lam_live
            self._lam_live = new_lam
        if len(self._noise[True]) < rs.min_noise_samples:
            # no noise scale learned yet: the window's own variance factor, its 95 % upper bound
            dof = max(int(round(res.n_eff)) - 3, 1)
            f = max(f, res.chi2_los / _chi2(dof, 0.95))
        res.cov = res.cov * max(f, 1e-3)
        cov = res.cov[-1]
        self._live_res = res
        self._live_good = bool(cov[0, 0] + cov[1, 1] <= rs.position_std_max ** 2)
        self.ekf.reset(res.poses[-1], 0.5 * (cov + cov.T) + np.eye(3) * 1e-9)
        self._hist[-1][6] = self.ekf.pose.copy()

    def _emit(self, upto: float, status: Optional[str] = None) -> None:
        """Write the window's estimate (and marginal) of every epoch at or before ``upto`` not yet written
        into ``lagged`` (``status``: the current live status; None: each epoch's live status)."""
        res = self._live_res
        if res is None or res.cov is None:
            return
        for j, e in enumerate(self._live):
            k = e[10]
            if k <= self._emitted or e[0] > upto + 1e-9 or k >= len(self.lagged) or self.lagged[k] is None:
                continue
            f = self.lagged[k]
            st = f.status if status is None else status
            if st == "ok" and res.cov[j, 0, 0] + res.cov[j, 1, 1] > self.rs.position_std_max ** 2:
                st = "ambiguous"
            th = bool(f.theta_observed or res.cov[j, 2, 2] < self.rs.heading_std_max ** 2)
            self.lagged[k] = dataclasses.replace(f, pose=res.poses[j].copy(), cov=res.cov[j].copy(), status=st,
                                                 theta_observed=th)
            self._emitted = k

    # -- offline: the whole drive -----------------------------------------------------------------
    def smooth(self, epochs: List[Epoch], fixes: List[EpochFix]):
        """Offline smoothing of a whole drive after the causal pass (``step`` over every epoch gave
        ``fixes``): a robust pose graph over all epochs (``smoother.smooth_drive``: odometry factors, every
        range / bearing with its anchor's NLOS burst chain, noise scales of ranges, bearings and odometry
        estimated from the residuals), started from the causal ``ok`` poses with heading (the gaps
        dead-reckoned by odometry from both sides). A pose is ``ok`` when its marginal is well determined
        (``position_std_max``, ``heading_std_max`` only for ``theta_observed``) and the ranges within
        ``local_s`` seconds fit it (their weighted chi-square within its 99.9 % quantile); else
        ``ambiguous``. Returns (fixes, info): info says whether it smoothed, why not, and the estimates."""
        from beaconloc.pipeline.smoother import increments, smooth_drive

        rs = self.rs
        K = len(epochs)
        stamps = np.array([float(e.stamp) for e in epochs])
        info = {"smoothed": False}
        if K < 2 or np.any(np.diff(stamps) <= 0):
            info["why"] = "fewer than 2 epochs" if K < 2 else "epoch stamps not increasing"
            return fixes, info
        k_of, lm, z, sg, isr, grp, idxs = [], [], [], [], [], [], []
        for k, (e, f) in enumerate(zip(epochs, fixes)):
            obs = self.loc.rows(e)
            idx = self.loc.beacon_index(e)
            if f.beacon_index is not None and len(f.beacon_index) == len(idx):
                idx = np.where(idx >= 0, idx, f.beacon_index)
            idxs.append(idx)
            for i in np.flatnonzero(idx >= 0):
                for comp, var_col, is_range in ((0, 2, True), (1, 4, False)):
                    if np.isfinite(obs[i, comp]):
                        k_of.append(k)
                        lm.append(self.loc.xy[idx[i]])
                        z.append(obs[i, comp])
                        sg.append(math.sqrt(obs[i, var_col]))
                        isr.append(is_range)
                        grp.append(int(idx[i]))
        anchor = np.array([f.status == "ok" and f.theta_observed and np.all(np.isfinite(f.pose)) for f in fixes])
        if not anchor.any() or len(z) < 3:
            info["why"] = "no causal fix with a heading" if not anchor.any() else "fewer than 3 measurements"
            return fixes, info
        U, C = increments(self.t_odo, self.v, self.w, stamps, self.motion)
        X0 = self._dead_reckon_gaps(np.array([f.pose for f in fixes], float), anchor, U)
        k_of = np.array(k_of, int)
        isr = np.array(isr, bool)
        try:
            res = smooth_drive(X0, U, C, stamps, k_of, np.array(lm, float).reshape(-1, 2), np.array(z, float),
                               np.array(sg, float), isr, np.array(grp, int), rs.mixture, burst_s=rs.burst_s,
                               lam=(self.lam[True], self.lam[False]), vce_rounds=rs.smooth_rounds,
                               lam_bounds=(1.0, rs.max_scale),
                               mu_bounds=(1e-2, 1e2) if rs.adapt_odometry else (1.0, 1.0), robust=rs.robust)
        except np.linalg.LinAlgError:
            info["why"] = "the drive's pose graph is singular"
            return fixes, info
        # the local check: the weighted chi-square of the measurements within local_s of each pose
        t_f = stamps[k_of]
        chi2 = res.w * res.chi ** 2
        order = np.argsort(t_f, kind="stable")
        cs = np.concatenate([[0.0], np.cumsum(chi2[order])])
        cw = np.concatenate([[0.0], np.cumsum(res.w[order])])
        lo = np.searchsorted(t_f[order], stamps - rs.local_s, side="left")
        hi = np.searchsorted(t_f[order], stamps + rs.local_s, side="right")
        loc_chi2, loc_n = cs[hi] - cs[lo], cw[hi] - cw[lo]
        # ... and per anchor, their mean: (sum w chi)^2 / sum w, chi-square(1) for unbiased ranges
        bias = np.zeros(K)
        grp_a = np.array(grp, int)
        for gval in np.unique(grp_a[isr]):
            sel = np.flatnonzero(isr & (grp_a == gval))
            sel = sel[np.argsort(t_f[sel], kind="stable")]
            c1 = np.concatenate([[0.0], np.cumsum(res.w[sel] * res.chi[sel])])
            c0 = np.concatenate([[0.0], np.cumsum(res.w[sel])])
            lo = np.searchsorted(t_f[sel], stamps - rs.local_s, side="left")
            hi = np.searchsorted(t_f[sel], stamps + rs.local_s, side="right")
            n_w = c0[hi] - c0[lo]
            bias = np.maximum(bias, np.where(n_w >= 3, (c1[hi] - c1[lo]) ** 2 / np.maximum(n_w, 1e-9), 0.0))
        out = []
        n_ok = 0
        for k, (e, f) in enumerate(zip(epochs, fixes)):
            P = res.cov[k]
            pose = res.poses[k]
            theta_obs = bool(P[2, 2] < rs.heading_std_max ** 2)
            sel = k_of == k
            n_used = int(np.sum(res.w[sel] >= 0.5))
            n_loc = max(int(round(loc_n[k])), 1)
            fits = loc_n[k] >= 3 and loc_chi2[k] <= _chi2(n_loc, 1e-3) and bias[k] <= _chi2(1, 1e-3)
            good = bool(np.all(np.isfinite(P)) and P[0, 0] + P[1, 1] <= rs.position_std_max ** 2 and fits)
            status = "ok" if good else "ambiguous"
            n_ok += good
            obs = self.loc.rows(e)
            out.append(EpochFix(float(e.stamp), pose.copy(), P.copy(), status, n_used, 1, self.loc.mode_of(obs),
                                theta_obs, idxs[k]))
        info = {"smoothed": True, "ok": n_ok, "range_noise_scale": res.lam_range,
                "bearing_noise_scale": res.lam_bearing, "odometry_noise_scale": res.mu,
                "nlos_share": res.p_nlos, "rounds": res.rounds, "converged": bool(res.converged)}
        self.smoothed = res
        return out, info

    @staticmethod
    def _dead_reckon_gaps(X: np.ndarray, anchor: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Poses (K, 3): X where ``anchor``, elsewhere odometry ``U`` composed forward from the previous
        anchor and backward from the next, blended linearly in the epoch index."""
        from beaconloc.pipeline.smoother import _compose

        K = len(X)
        fw = np.full((K, 3), np.nan)
        bw = np.full((K, 3), np.nan)
        ia = np.full(K, -1)
        ib = np.full(K, -1)
        for k in range(K):
            if anchor[k]:
                fw[k], ia[k] = X[k], k
            elif k and ia[k - 1] >= 0:
                fw[k], ia[k] = _compose(fw[k - 1], U[k - 1]), ia[k - 1]
        for k in range(K - 1, -1, -1):
            if anchor[k]:
                bw[k], ib[k] = X[k], k
            elif k < K - 1 and ib[k + 1] >= 0:
                u = U[k]
                th = bw[k + 1, 2] - u[2]
                c, s = math.cos(th), math.sin(th)
                bw[k] = [bw[k + 1, 0] - c * u[0] + s * u[1], bw[k + 1, 1] - s * u[0] - c * u[1], th]
                ib[k] = ib[k + 1]
        out = np.where(np.isfinite(fw), fw, bw)
        both = (ia >= 0) & (ib >= 0) & ~anchor
        if both.any():
            k = np.flatnonzero(both)
            a = ((k - ia[k]) / (ib[k] - ia[k]))[:, None]
            d = bw[k] - fw[k]
            d[:, 2] = _wrap(d[:, 2])
            out[k] = fw[k] + a * d
        out[:, 2] = _wrap(out[:, 2])
        return out
