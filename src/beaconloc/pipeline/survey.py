"""Beacon survey: the reflector map from a drive with wheel odometry, as one batch least-squares problem.

Symbols (metres, radians, seconds; REP-103)
    T_map_base_k  the robot base pose at scan k's stamp t_k;  T_base_laser  the laser mount (known)
    X_k           T_map_base_k T_base_laser: the laser pose, the graph's pose variable (the mount is
                  rigid, so the odometry between laser poses is exact: T_base_laser^-1 delta_k T_base_laser)
    T_odom_base(t) the wheel odometry, interpolated (heading unwrapped); delta_ab = T_odom_base(t_a)^-1
                  T_odom_base(t_b) the increment between two scans
    L_j           beacon j's centre in the map frame
    z_kj          a detection: range r and bearing phi of the circle fit's centre in the laser frame at
                  t_k (deskewed by the odometry from the detection's own time), covariance Sigma_kj (2x2)
                  from the fit (beaconloc.pipeline.detect)
Odometry noise of an increment over a path of length s, an absolute turn a and a time dt (base frame,
tangent order x, y, theta):  var_along = (e s)^2 + k s + (q_p^2) dt,  var_across = var_along + (s^2 / 4)
var_theta,  var_theta = (e a)^2 + k_theta s + q_theta^2 dt; e = ``odom_error`` (systematic share), k =
``odom_slip`` (m^2/m), k_theta = ``odom_turn_slip`` (rad^2/m), q_p / q_theta a random walk that keeps a
standstill from being certain. In laser coordinates the covariance is Ad(T_base_laser^-1) Q Ad^T.

Odometry calibration (``calibrate_odometry``): c = (c_s, c_k, c_t), constant over the drive, a variable of the
problem with prior N(0, diag(``calibration_sigma``)^2): the increment delta over path s becomes delta(c):
heading d_theta (1 + c_t) + c_k s, translation (1 + c_s) times delta's turned by half the added heading
(_calibrated_increment). It absorbs the systematic wheel errors (wheel radii: c_s, c_k; wheel base: c_t)
whose effect the per-increment noise Q treats as independent though it accumulates. Off by default:
measured, it estimates the simulated wheel errors (tests) but changes neither the hall200 survey (shape
RMSE 2.50 mm, 4 % outside the 99.9 % ellipse, with or without) nor the NAV350 one, and costs 1.5-2x the
solve time (a Python factor per increment); the solved c is in ``stats['odometry_calibration']``.

The problem:  min over X, L (, c) of  sum_k |Log(delta_l(c)^-1 X_k^-1 X_k+1)|^2_Q  +  sum_kj rho(|z_kj - h(X_k, L_j)|^2_Sigma)
               + the frame: a prior on X_0 from ``initial_pose`` (sigma 1e-6: it defines the map frame), or
                 priors on the known beacons (robust anchors, ``known``), rho = Huber (``huber`` sigmas);
solved by Levenberg-Marquardt (GTSAM), the beacons' covariances from its marginals at the solution,
plus the effect of a range error beta common to every detection (the detector's residual bias after its
bias correction: RMS ~0.4 mm over 1-14 m in bench/mc_detect_bias.py, up to +0.9 mm with two rays), which
no number of sightings averages out and which scales the map about its frame (a beacon 40 m from the
start moves ~6.5 mm per mm of beta): beta ~ N(0, ``range_bias_sigma``^2) is a consider parameter, each
beacon's covariance gains sigma_beta^2 s_j s_j^T, s_j = d l_j / d beta from a second solve with every
range longer by ``range_bias_step`` (_range_bias_sensitivity; 0 sigma: none).

Steps
    1. detect   cylinders of ``radius`` (or flat reflectors: radius 0 and ``min_intensity``) in every
                scan, up to ``max_range``; each detection deskewed to its scan's stamp by the odometry
    2. associate without ids, scan by scan (a front end): the pose predicted by the odometry and
                corrected by an iterated EKF update on the beacons already seen ``established`` times; a
                detection joins the nearest beacon within the 2-dof chi-square gate (``gate``) of their
                combined covariance (detection, pose, beacon), each beacon at most once a scan; the rest
                start new candidates. Candidates never seen in the same scan and within ``merge_distance``
                and the gate of each other are merged.
       A standstill at the start (the commissioning engineer's way: the robot stands at the start pose
                for a few seconds): the scans from the first while the odometry (at each stamp and the end of
                its sweep) stays within ``standstill_tolerance`` of the first scan's are all key scans and
                share the first scan's pose variable (no motion between them, none over their sweeps):
                their detections of a beacon count as one sighting (_Batch: the rays fall on it at the same
                places in each, so their error is common), and the frame is exact (_frame_cov).
    3. solve    the batch problem over the candidates seen at least ``min_sightings`` times
    4. reject   a candidate whose sightings disagree with each other (their chi-square per degree of
                freedom beyond both its 1e-6 tail and ``max_residual_ratio`` times the median of all:
                clutter of another radius, whose fitted centre moves with the viewpoint), or that was seen in
                fewer than ``min_seen_ratio`` of the scans that had it in clear view (the scan's ray towards
                it reaches its surface or passes through where it should stand; an occluded one is not in
                view), or in fewer than ``min_seen_ratio`` of the scans that had it in clear view nearer than
                its median detection range (_near_views: a glint, bright from a few viewpoints only);
                repeat 3-4 until nothing more is rejected
    5. known map (``known``): each known beacon is an anchor, prior N(known position, its cov or
                ``anchor_sigma``^2 I) with a Cauchy loss (a moved one does not bend the others); after the
                robust solve, an anchor whose data-only position (the marginal with its own prior divided
                out, exact for the linearised problem) is farther than the 99.9 % chi-square gate of 2 dof is
                ``moved``: its prior is dropped and the problem solved again. A known beacon never seen
                but in clear view in ``min_views_missing`` scans or more is ``missing``; one that was
                missing with a new beacon of its radius within ``max_move`` is ``moved`` there.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Iterable, Optional

import numpy as np

from beaconloc import _core
from beaconloc.model.maps import Map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel
from beaconloc.pipeline.detect import DetectorConfig, detect
from beaconloc.pipeline.tracker import OdometryTrack

__all__ = ["SurveySettings", "SurveyedBeacon", "MissingBeacon", "Candidate", "SurveyResult", "survey",
           "GTSAM_MISSING", "chi2_quantile"]

#: The message when GTSAM (``pip install beaconloc[survey]``) is not installed.
GTSAM_MISSING = "the survey needs GTSAM: pip install 'gtsam>=4.2' (or the extra: pip install -e '.[survey]')"

#: 2-dof chi-square 99.9 % quantile (-2 ln 0.001): the gate of 'moved' and of a 99.9 % ellipse.
CHI2_2DOF_999 = -2.0 * math.log(1e-3)


def chi2_quantile(p_tail: float, dof) -> np.ndarray:
    """Approximate upper quantile of chi-square with ``dof`` degrees of freedom at tail ``p_tail``
    (Wilson-Hilferty; exact -2 ln p for 2 dof)."""
    dof = np.maximum(np.asarray(dof, float), 1.0)
    # normal quantile of the upper tail (Acklam-free: bisection-free rational approximation of Abramowitz-Stegun 26.2.23)
    t = math.sqrt(-2.0 * math.log(p_tail))
    z = t - (2.515517 + 0.802853 * t + 0.010328 * t * t) / (1 + 1.432788 * t + 0.189269 * t * t + 0.001308 * t ** 3)
    h = 2.0 / (9.0 * dof)
    q = dof * (1.0 - h + z * np.sqrt(h)) ** 3
    return np.where(dof == 2.0, -2.0 * math.log(p_tail), q)


@dataclass
class SurveySettings:
    """Tuning of the survey (module docstring). Lengths in metres, angles in radians."""

    radius: float = 0.05
    min_intensity: float = 0.0
    max_range: Optional[float] = None        # detections farther are not used (default min(range_max, 15 m))
    odom_error: float = 0.02                 # e: systematic odometry share of each increment
    odom_slip: float = 1e-4                  # k: m^2 per metre travelled
    odom_turn_slip: float = 4e-4             # k_theta: rad^2 per metre travelled
    random_walk_position: float = 0.002      # q_p: m / sqrt(s)
    random_walk_heading: float = 0.002       # q_theta: rad / sqrt(s)
    gate: float = 18.42                      # 2-dof chi-square gate of the association (1e-4 tail)
    established: int = 3                     # sightings before a candidate corrects the front end's pose
    min_sightings: int = 5
    min_seen_ratio: float = 0.5
    max_residual_ratio: float = 4.0
    merge_distance: Optional[float] = None   # default max(2 R, 0.05 m)
    huber: float = 2.5
    anchor_sigma: float = 0.005              # known beacons without a cov in their map
    max_move: float = 1.0
    radius_tolerance: float = 0.01           # a candidate whose sightings say radius R +- more is another object
    max_sigma: float = 0.02                  # a candidate located worse than this (largest std, front end) is dropped
    min_views_missing: int = 10
    max_iterations: int = 100
    key_distance: float = 0.1                # a key scan every key_distance m / key_turn rad / key_interval s
    key_turn: float = math.radians(5.0)
    key_interval: float = 1.0
    standstill_tolerance: float = 1e-4       # odometry motion (m, rad) below which the start is a standstill
    calibrate_odometry: bool = False         # the odometry's systematic errors c as variables (module docstring)
    calibration_sigma: tuple = (0.02, 0.02, 0.05)   # prior std of c: scale, curvature (rad/m), turn scale
    range_bias_sigma: float = 0.0005         # sigma_beta: a range error common to all detections (consider
                                             # parameter, module docstring; 0: none, also for a noise-free LiDAR)
    range_bias_step: float = 0.001           # the range offset of the sensitivity solve (the problem is linear in it)

    def __post_init__(self):
        for name in ("radius", "min_intensity", "odom_error", "odom_slip", "odom_turn_slip", "random_walk_position",
                     "random_walk_heading", "min_seen_ratio", "max_move", "radius_tolerance", "key_distance", "key_turn",
                     "key_interval", "standstill_tolerance", "range_bias_sigma"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {v!r}")
        for name in ("gate", "huber", "anchor_sigma", "max_residual_ratio", "max_sigma", "range_bias_step"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}: expected a finite number > 0, got {v!r}")
        if self.max_range is not None and not (math.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"max_range: expected a finite number > 0, got {self.max_range!r}")
        if self.radius == 0 and self.min_intensity <= 0:
            raise ValueError("radius 0 (flat reflectors) needs min_intensity > 0: geometry alone cannot tell a "
                             "flat reflector from a wall")


@dataclass
class SurveyedBeacon:
    """A beacon of the surveyed map: ``id`` (text), centre (x, y), ``radius``, ``cov`` (2, 2) in the map
    frame from the solver (with ``initial_pose``: the frame's own uncertainty included, _frame_cov),
    ``cov_shape`` (2, 2) the same with the frame exact (the uncertainty of the map's shape: relative to
    the first pose, or to the anchors), ``sightings`` (scans it was detected in), ``n_view`` (scans that had it in clear view),
    ``status`` new / kept / moved; for a known beacon ``known`` (x, y) and ``displacement`` (2,) = the
    data-only position minus the known one, ``mahalanobis`` its distance in sigmas (sqrt of d^T C^-1 d,
    C = data-only cov + known cov)."""

    id: str
    x: float
    y: float
    radius: float
    cov: np.ndarray
    sightings: int
    n_view: int = 0
    status: str = "new"
    known: Optional[tuple] = None
    displacement: Optional[np.ndarray] = None
    mahalanobis: float = math.nan
    cov_shape: Optional[np.ndarray] = None


@dataclass
class MissingBeacon:
    """A known beacon never detected: ``n_view`` scans had it in clear view; ``missing`` when they
    were at least ``min_views_missing`` (else it was not in view: kept unverified)."""

    id: str
    x: float
    y: float
    radius: float
    n_view: int
    missing: bool


@dataclass
class Candidate:
    """A rejected candidate: its centre, sightings, scans in clear view, and why."""

    x: float
    y: float
    sightings: int
    n_view: int
    reason: str


@dataclass
class SurveyResult:
    beacons: list
    unobserved: list                   # MissingBeacon rows (missing or not in view)
    rejected: list                     # Candidate rows
    poses: np.ndarray                  # (K, 4) [stamp, x, y, theta] T_map_base at every scan (solved or bridged)
    solved: np.ndarray                 # (K,) bool: the scan's pose is a variable of the batch problem
    frame: str                         # 'initial-pose' or 'known-map'
    stats: dict = field(default_factory=dict)

    @property
    def missing(self) -> list:
        return [m for m in self.unobserved if m.missing]

    @property
    def moved(self) -> list:
        return [b for b in self.beacons if b.status == "moved"]

    @property
    def new(self) -> list:
        return [b for b in self.beacons if b.status == "new"]


# --------------------------------------------------------------------------------------- SE(2) helpers

def _compose(a, b):
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]])


def _inverse(a):
    c, s = math.cos(a[2]), math.sin(a[2])
    return np.array([-c * a[0] - s * a[1], s * a[0] - c * a[1], -a[2]])


def _between(a, b):
    return _compose(_inverse(a), b)


def _wrap(a):
    return (np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi


def _adjoint(p):
    """Ad(p) of SE(2), tangent order (x, y, theta): xi' = Ad xi for p Exp(xi) p^-1 = Exp(xi')."""
    c, s = math.cos(p[2]), math.sin(p[2])
    return np.array([[c, -s, p[1]], [s, c, -p[0]], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------------------- front end

def default_max_range(lidar: LidarModel, st: SurveySettings) -> float:
    """Farthest detection used: where a cylinder of radius R spans 5 rays (2 with an intensity gate, which
    rejects clutter by itself), at most the LiDAR's range_max and 15 m; flat reflectors: 15 m."""
    cap = min(float(lidar.range_max), 15.0)
    if st.radius <= 0:
        return cap
    rays = 2.0 if st.min_intensity > 0 else 5.0
    return min(cap, st.radius / math.sin(min(0.5 * rays * abs(lidar.angle_increment), 1.5)))


@dataclass
class _Track:
    """The front end's record of a scan."""

    stamp: float
    odom: np.ndarray       # T_odom_base at the stamp (3,), or NaN without odometry
    pose: np.ndarray       # front-end T_map_base (3,)
    sweep: float = 0.0     # s: the time from the stamp to the scan's last ray (time_increment * rays)
    key: bool = True       # a key scan (detected and associated); else its pose is the odometry's from the last


class _Landmarks:
    """Candidates in information form: Lambda (m, 2, 2), eta (m, 2); sightings counted; anchors kept."""

    def __init__(self):
        self.lam = np.zeros((0, 2, 2))
        self.eta = np.zeros((0, 2))
        self.n = np.zeros(0, int)
        self.known = np.zeros(0, int)   # index into the known map, -1 for none

    def __len__(self):
        return len(self.n)

    def add(self, p, cov, known=-1, count=1):
        info = np.linalg.inv(cov)
        self.lam = np.concatenate([self.lam, info[None]])
        self.eta = np.concatenate([self.eta, (info @ p)[None]])
        self.n = np.append(self.n, count)
        self.known = np.append(self.known, known)
        return len(self.n) - 1

    def xy(self):
        return np.linalg.solve(self.lam, self.eta[..., None])[..., 0] if len(self) else np.zeros((0, 2))

    def cov(self):
        return np.linalg.inv(self.lam) if len(self) else np.zeros((0, 2, 2))


def _odometry_noise(s: float, a: float, dt: float, st: SurveySettings) -> np.ndarray:
    """Q (3x3, base frame) of an increment over path length s, absolute turn a, time dt (module docstring)."""
    var_th = (st.odom_error * a) ** 2 + st.odom_turn_slip * s + st.random_walk_heading ** 2 * max(dt, 0.0) + 1e-12
    var_al = (st.odom_error * s) ** 2 + st.odom_slip * s + st.random_walk_position ** 2 * max(dt, 0.0) + 1e-12
    return np.diag([var_al, var_al + 0.25 * s * s * var_th, var_th])


def _polar_to_xy_cov(r, phi, c):
    """Cartesian covariance (k, 2, 2) of points at range r, bearing phi with (range, bearing) covariance c (k, 2, 2)."""
    J = np.empty((len(r), 2, 2))
    cp, sp = np.cos(phi), np.sin(phi)
    J[:, 0, 0], J[:, 0, 1] = cp, -r * sp
    J[:, 1, 0], J[:, 1, 1] = sp, r * cp
    return J @ c @ J.transpose(0, 2, 1)


def _ekf_update(pose, P, obs, lm_xy, lm_cov, T_bl, iterations: int = 3):
    """Iterated EKF update of T_map_base (3,), P (3x3) with range/bearing rows obs (n, 5) of beacons at
    lm_xy (n, 2) with covariances lm_cov (n, 2, 2)."""
    x = pose.copy()
    n = len(obs)
    R = np.zeros((2 * n, 2 * n))
    for i in range(n):
        R[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[obs[i, 2], obs[i, 3]], [obs[i, 3], obs[i, 4]]]
    z = obs[:, :2].reshape(-1)
    for _ in range(iterations):
        c, s = math.cos(x[2]), math.sin(x[2])
        lx = x[0] + c * T_bl[0] - s * T_bl[1]
        ly = x[1] + s * T_bl[0] + c * T_bl[1]
        dx, dy = lm_xy[:, 0] - lx, lm_xy[:, 1] - ly
        r = np.hypot(dx, dy)
        r = np.maximum(r, 1e-6)
        h = np.column_stack([r, _wrap(np.arctan2(dy, dx) - x[2] - T_bl[2])]).reshape(-1)
        # d(lx, ly)/dtheta
        dlx, dly = -s * T_bl[0] - c * T_bl[1], c * T_bl[0] - s * T_bl[1]
        H = np.zeros((2 * n, 3))
        Hl = np.zeros((2 * n, 2))
        H[0::2, 0], H[0::2, 1] = -dx / r, -dy / r
        H[0::2, 2] = -(dx * dlx + dy * dly) / r
        H[1::2, 0], H[1::2, 1] = dy / r ** 2, -dx / r ** 2
        H[1::2, 2] = (dy * dlx - dx * dly) / r ** 2 - 1.0
        Hl[0::2, 0], Hl[0::2, 1] = dx / r, dy / r
        Hl[1::2, 0], Hl[1::2, 1] = -dy / r ** 2, dx / r ** 2
        Rl = R.copy()
        for i in range(n):
            Rl[2 * i:2 * i + 2, 2 * i:2 * i + 2] += Hl[2 * i:2 * i + 2] @ lm_cov[i] @ Hl[2 * i:2 * i + 2].T
        S = H @ P @ H.T + Rl
        K = np.linalg.solve(S, H @ P).T
        nu = z - h - H @ (pose - x)
        nu[1::2] = _wrap(nu[1::2])
        x_new = pose + K @ nu
        done = np.abs(x_new - x).max() < 1e-9
        x = x_new
        if done:
            break
    P_new = (np.eye(3) - K @ H) @ P
    return x, 0.5 * (P_new + P_new.T)


class _FrontEnd:
    def __init__(self, lidar: LidarModel, st: SurveySettings, odom: Optional[OdometryTrack], start_pose,
                 start_cov, known: Optional[Map], known_cov):
        self.lidar, self.st, self.odom = lidar, st, odom
        self.T_bl = np.asarray(lidar.T_base_laser, float)
        self.max_range = float(default_max_range(lidar, st) if st.max_range is None else st.max_range)
        self.detector = DetectorConfig.for_lidar(lidar, st.radius, max_range=self.max_range,
                                                 min_intensity=st.min_intensity)
        # hundreds of sightings a beacon: the fit's second-order range bias (~1 mm, common to every
        # sighting from one side) would outlast the averaging (docs/results.md, "A beacon survey")
        self.detector.bias_correction = not lidar.noise.is_zero
        self.lm = _Landmarks()
        if known is not None:
            for i, b in enumerate(known.beacons):
                self.lm.add(np.array([b.x, b.y]), known_cov[i], known=i, count=st.established)
        self.pose = None if start_pose is None else np.asarray(start_pose, float)
        self.P = np.asarray(start_cov, float) if start_cov is not None else np.diag([1e-8, 1e-8, 1e-10])
        self.tracks: list[_Track] = []
        self.sight_scan, self.sight_lm, self.sight_obs = [], [], []
        self.ranges: list = []   # normalised ranges per scan (float32) for the view test
        self.n_detections = 0
        self._prev_odom = None   # odometry and stamp of the last key scan (index _key)
        self._prev_stamp = None
        self._key = None
        self._last_odom = None   # odometry at the last scan
        self.path = [0.0]        # cumulative odometry path length / absolute turn; path[k + 1] at scan k
        self.turn = [0.0]
        self.standstill: list[int] = []   # the scans of the start's standstill (they share the first's pose)
        self._still = True       # the start's standstill may still go on
        self._still_odom = None

    def _deskewed(self, scan: Scan):
        det = detect(scan, config=self.detector)
        keep = det.range <= self.max_range
        if len(det) == 0 or not keep.any():
            return np.zeros((0, 5))
        c = det.cov[keep]
        obs = np.column_stack([det.range[keep], det.bearing[keep], c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]])
        if self.odom is not None and scan.time_increment:
            rel = self.odom.relative_poses(scan.stamp, scan.stamp + det.time_offset[keep])
            obs, _ = _core.deskew_observations(np.ascontiguousarray(obs), np.ascontiguousarray(rel), self.T_bl)
            obs = np.array(obs)
            # the odometry's own error over the motion from the stamp to the detection's time
            dist, turn = np.hypot(rel[:, 0], rel[:, 1]), np.abs(rel[:, 2])
            tau = np.abs(det.time_offset[keep])
            st = self.st
            var_th = (st.odom_error * turn) ** 2 + st.odom_turn_slip * dist + st.random_walk_heading ** 2 * tau
            var_t = (st.odom_error * dist) ** 2 + st.odom_slip * dist + st.random_walk_position ** 2 * tau
            obs[:, 4] += var_th + var_t / np.maximum(obs[:, 0], 0.05) ** 2
            obs[:, 2] += var_t
        return np.asarray(obs)

    def _is_key(self, stamp: float, k: int) -> bool:
        """Scan k is a key scan (detected, associated, a pose of the batch problem) when the odometry has
        moved ``key_distance`` or turned ``key_turn`` since the last key, or ``key_interval`` s passed;
        without odometry every scan is one."""
        st = self.st
        if self.odom is None or self._key is None:
            return True
        kk = self._key
        return (self.path[k + 1] - self.path[kk + 1] >= st.key_distance or self.turn[k + 1] - self.turn[kk + 1]
                >= st.key_turn or stamp - self._prev_stamp >= st.key_interval)

    def step(self, scan: Scan, initial_pose_fn=None):
        st = self.st
        k = len(self.tracks)
        sweep = abs(float(scan.time_increment or 0.0)) * len(scan.ranges)
        o = self.odom.pose_at(scan.stamp) if self.odom is not None else np.full(3, np.nan)
        s = a = 0.0
        if self._last_odom is not None and self.odom is not None:    # the path along the odometry, scan to scan
            dd = _between(self._last_odom, o)
            s, a = float(np.hypot(dd[0], dd[1])), abs(float(dd[2]))
        self._last_odom = o
        self.path.append(self.path[-1] + s)
        self.turn.append(self.turn[-1] + a)
        still = False
        if self._still and self.odom is not None and self.pose is not None:
            still = self._standstill(scan.stamp, sweep, o)
            if still and self.standstill:       # a later standstill scan: the first scan's pose, exactly
                self.ranges.append(scan.normalized_ranges().astype(np.float32))
                obs = self._deskewed(scan)
                self.n_detections += len(obs)
                self._prev_odom, self._prev_stamp, self._key = o, scan.stamp, k
                if len(obs):
                    self._associate(k, obs)
                self.tracks.append(_Track(scan.stamp, o, self.pose.copy(), sweep))
                self.standstill.append(k)
                return
        if self.pose is not None and not self._is_key(scan.stamp, k):   # between key scans: the odometry only
            d = _between(self._prev_odom, o) if self.odom is not None else np.zeros(3)
            self.tracks.append(_Track(scan.stamp, o, _compose(self.pose, d), sweep, key=False))
            self.ranges.append(None)
            return
        self.ranges.append(scan.normalized_ranges().astype(np.float32))
        obs = self._deskewed(scan)
        self.n_detections += len(obs)
        if self._prev_stamp is not None and self.odom is not None:    # the motion since the last key scan
            d = _between(self._prev_odom, o)
            s, a = self.path[k + 1] - self.path[self._key + 1], self.turn[k + 1] - self.turn[self._key + 1]
        else:
            d = np.zeros(3)
        dt = scan.stamp - self._prev_stamp if self._prev_stamp is not None else 0.0
        self._prev_odom, self._prev_stamp, self._key = o, scan.stamp, k
        if self.pose is None:   # known map, no initial pose: localize the first scans on the known map
            self.pose = initial_pose_fn(scan) if initial_pose_fn is not None else None
            if self.pose is None:
                self.tracks.append(_Track(scan.stamp, o, np.full(3, np.nan), sweep))
                return
            self.pose = np.asarray(self.pose, float)
            self.P = np.diag([0.05 ** 2, 0.05 ** 2, 0.02 ** 2])
        elif k > 0:
            Q = _odometry_noise(s, a, dt, st)
            if self.odom is None:
                Q = Q + np.diag([0.5 ** 2, 0.5 ** 2, 0.5 ** 2]) * max(dt, 0.0)
            c, si = math.cos(self.pose[2]), math.sin(self.pose[2])
            F = np.array([[1, 0, -si * d[0] - c * d[1]], [0, 1, c * d[0] - si * d[1]], [0, 0, 1]])
            G = np.array([[c, -si, 0], [si, c, 0], [0, 0, 1]])
            self.pose = _compose(self.pose, d)
            self.P = F @ self.P @ F.T + G @ Q @ G.T
        if still and self.pose is not None and not self.standstill and self.odom is not None:
            self._still_odom = o
            self.standstill.append(k)        # the first scan of a standstill: it starts one
        elif self.pose is not None:
            self._still = False
        if len(obs):
            self._associate(k, obs)
        self.tracks.append(_Track(scan.stamp, o, self.pose.copy(), sweep))

    def _standstill(self, stamp: float, sweep: float, o) -> bool:
        """The odometry at ``stamp`` and at the end of its sweep within ``standstill_tolerance`` of the
        standstill's first scan (or, for the first, of its own stamp); False ends the standstill."""
        ref = self._still_odom if self._still_odom is not None else o
        tol = self.st.standstill_tolerance
        for q in (o, self.odom.pose_at(stamp + sweep)):
            d = _between(ref, q)
            if not (np.all(np.isfinite(d)) and math.hypot(d[0], d[1]) <= tol and abs(float(_wrap(d[2]))) <= tol):
                self._still = False
                return False
        return True

    def _points(self, obs):
        """Detections as map points (n, 2) and covariances (n, 2, 2), pose uncertainty included."""
        x = self.pose
        L = _compose(x, self.T_bl)
        ang = L[2] + obs[:, 1]
        p = np.column_stack([L[0] + obs[:, 0] * np.cos(ang), L[1] + obs[:, 0] * np.sin(ang)])
        crb = np.empty((len(obs), 2, 2))
        crb[:, 0, 0], crb[:, 0, 1], crb[:, 1, 0], crb[:, 1, 1] = obs[:, 2], obs[:, 3], obs[:, 3], obs[:, 4]
        C = _polar_to_xy_cov(obs[:, 0], ang, crb)
        J = np.zeros((len(obs), 2, 3))
        J[:, 0, 0] = J[:, 1, 1] = 1.0
        J[:, 0, 2] = -(p[:, 1] - x[1])
        J[:, 1, 2] = p[:, 0] - x[0]
        return p, C + J @ self.P @ J.transpose(0, 2, 1)

    def _match(self, p, C):
        """Greedy nearest-neighbour assignment within the gate: (n,) landmark index or -1."""
        n = len(p)
        out = np.full(n, -1)
        if not len(self.lm):
            return out
        xy = self.lm.xy()
        near = np.nonzero(np.hypot(*(xy - self.pose[:2]).T) < self.max_range + 2.0)[0]
        if not near.size:
            return out
        cov = np.zeros((len(xy), 2, 2))
        cov[near] = np.linalg.inv(self.lm.lam[near])
        diff = p[:, None, :] - xy[None, near, :]
        S = C[:, None] + cov[None, near]
        det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
        d2 = (S[..., 1, 1] * diff[..., 0] ** 2 - 2 * S[..., 0, 1] * diff[..., 0] * diff[..., 1]
              + S[..., 0, 0] * diff[..., 1] ** 2) / det
        used = set()
        for flat in np.argsort(d2, axis=None):
            i, j = divmod(int(flat), near.size)
            if d2[i, j] > self.st.gate:
                break
            if out[i] >= 0 or near[j] in used:
                continue
            out[i] = near[j]
            used.add(int(near[j]))
        return out

    def _associate(self, k, obs):
        st = self.st
        p, C = self._points(obs)
        idx = self._match(p, C)
        est = (idx >= 0) & (self.lm.n[np.maximum(idx, 0)] >= st.established) if len(self.lm) else idx >= 0
        if np.count_nonzero(est):
            xy, cov = self.lm.xy(), self.lm.cov()
            self.pose, self.P = _ekf_update(self.pose, self.P, obs[est], xy[idx[est]], cov[idx[est]], self.T_bl)
            p, C = self._points(obs)
            idx2 = self._match(p, C)      # again at the corrected pose (a wrong pairing fails now)
            idx = idx2
        info = np.linalg.inv(C)
        for i in range(len(obs)):
            j = int(idx[i])
            if j < 0:
                j = self.lm.add(p[i], C[i])
            else:
                self.lm.lam[j] += info[i]
                self.lm.eta[j] += info[i] @ p[i]
                self.lm.n[j] += 1
            self.sight_scan.append(k)
            self.sight_lm.append(j)
            self.sight_obs.append(obs[i])


def _frame_cov(fe: _FrontEnd, st: SurveySettings) -> np.ndarray:
    """Covariance (3x3, base frame) of the prior on the first scan's pose when ``initial_pose`` defines
    the map frame. The frame is T_map_base at the first stamp, exactly; but the first scan's detections
    are brought to its stamp by the odometry over its sweep (deskew), and that odometry's error is common
    to all of them: it is an error of the whole scan's pose, not of each detection. Its share common to
    the detections (a random walk averaged over the sweep T has variance rate T / 3) is covered by the
    odometry noise Q over half the sweep (path s, turn a, time T / 2; module docstring). The solution is
    that of the pinned frame (the data do not see a rigid motion of everything); the beacons' covariances
    add J Q J^T (_frame_jacobian). Without odometry, without a sweep time (a scan taken at once) or at a
    standstill (the odometry still over the first scan's sweep): 1e-6 m, rad."""
    k0 = next(i for i, t in enumerate(fe.tracks) if np.all(np.isfinite(t.pose)))
    t = fe.tracks[k0]
    pinned = np.diag([1e-12, 1e-12, 1e-12])
    if fe.odom is None or t.sweep <= 0 or fe.standstill:   # a standstill: no motion over the sweep to deskew
        return pinned
    half = 0.5 * t.sweep
    d = fe.odom.relative_poses(t.stamp, np.array([t.stamp + half]))[0]
    return _odometry_noise(float(np.hypot(d[0], d[1])), abs(float(d[2])), half, st) + pinned


def _frame_jacobian(T0: np.ndarray, L: np.ndarray) -> np.ndarray:
    """d L / d delta (2x3): how a map point L moves when the frame's pose T0 (T_map_base) is perturbed
    to T0 Exp(delta) and everything surveyed moves rigidly with it (delta in the base frame: x, y, theta)."""
    c, s = math.cos(T0[2]), math.sin(T0[2])
    R = np.array([[c, -s], [s, c]])
    p = R.T @ (np.asarray(L, float) - T0[:2])
    return R @ np.array([[1.0, 0.0, -p[1]], [0.0, 1.0, p[0]]])


def _merge(fe: _FrontEnd, st: SurveySettings) -> np.ndarray:
    """Union of candidates within ``merge_distance`` and the gate of each other, never seen in the same
    scan; returns the representative of each candidate (m,)."""
    m = len(fe.lm)
    parent = np.arange(m)
    if m < 2:
        return parent
    xy = fe.lm.xy()
    dist = st.merge_distance if st.merge_distance is not None else max(2 * st.radius, 0.05)
    scans_of = [set() for _ in range(m)]
    for k, j in zip(fe.sight_scan, fe.sight_lm):
        scans_of[j].add(k)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    order = np.argsort(-fe.lm.n)
    for a in order:
        d = np.hypot(*(xy - xy[a]).T)
        for b in np.nonzero((d < dist) & (np.arange(m) != a))[0]:
            ra, rb = find(a), find(b)
            if ra == rb or (fe.lm.known[ra] >= 0 and fe.lm.known[rb] >= 0):
                continue
            keep, drop = (ra, rb) if (fe.lm.known[ra] >= 0 or fe.lm.n[ra] >= fe.lm.n[rb]) else (rb, ra)
            parent[drop] = keep
            scans_of[keep] |= scans_of[drop]
    return np.array([find(a) for a in range(m)])


# --------------------------------------------------------------------------------------- batch problem

def _import_gtsam():
    try:
        import gtsam
    except ImportError:
        raise RuntimeError(GTSAM_MISSING) from None
    return gtsam


def _calibrated_increment(d, s: float, c) -> np.ndarray:
    """The base-frame odometry increment d (3,) over path s corrected by c = (scale, curvature per metre,
    turn scale): heading d_theta (1 + c2) + c1 s, translation (1 + c0) times d's, turned by half the added
    heading (the chord of the arc)."""
    dth = c[2] * d[2] + c[1] * s
    h = 0.5 * dth
    ch, sh = math.cos(h), math.sin(h)
    k = 1.0 + c[0]
    return np.array([k * (ch * d[0] - sh * d[1]), k * (sh * d[0] + ch * d[1]), d[2] + dth])


def _calibrated_between(g, d, s: float, T_bl):
    """GTSAM CustomFactor error on (X_a, X_b, c): Log(m(c)^-1 X_a^-1 X_b), m(c) the calibrated increment in
    laser coordinates (T_base_laser^-1 d(c) T_base_laser); Jacobians as GTSAM's BetweenFactor (X_a:
    -Ad(h^-1), X_b: I) and, for c, by forward differences."""
    Tbl, Tbl_inv = g.Pose2(*T_bl), g.Pose2(*_inverse(T_bl))
    d = np.asarray(d, float)

    def err(c, hx):
        return g.Pose2.Logmap(Tbl_inv.compose(g.Pose2(*_calibrated_increment(d, s, c))).compose(Tbl).between(hx))

    def f(this, v, H):
        keys = this.keys()
        xa, xb, c = v.atPose2(keys[0]), v.atPose2(keys[1]), v.atVector(keys[2])
        hx = xa.between(xb)
        e = err(c, hx)
        if H is not None:
            H[0] = -hx.inverse().AdjointMap()
            H[1] = np.eye(3)
            J = np.empty((3, 3))
            for i in range(3):
                cc = np.array(c, float)
                cc[i] += 1e-7
                J[:, i] = (err(cc, hx) - e) / 1e-7
            H[2] = J
        return e
    return f


class _Batch:
    """The batch problem over the key scans (scans with a sighting of an included candidate)."""

    def __init__(self, fe: _FrontEnd, st: SurveySettings, scan_k, lm_j, obs, included, frame_prior, anchors):
        self.gtsam = g = _import_gtsam()
        self.fe, self.st = fe, st
        self.T_bl = fe.T_bl
        T_bl = g.Pose2(*fe.T_bl)
        self.T_bl_g = T_bl
        use = np.isin(lm_j, included)
        alias = _standstill_alias(fe)
        self.scan_k, self.lm_j, self.obs = alias[scan_k[use]], lm_j[use], obs[use].copy()
        if fe.standstill:
            # a standstill's scans see a beacon through the same rays from the same place: the fit's error
            # from where the few rays fall on it (bearing) and its bias (range: the fitted centre ~1 mm
            # nearer at 1 cm noise) are common to them and do not average out. Its n sightings there count
            # as one (each covariance times n): the frame's beacons no surer than one scan makes them.
            # (Measured, hall30 held-out seeds: counted as n, 9/150 truths outside their 99.9 % ellipse;
            # as one in bearing only, 26/150; as one, 0/150.)
            still = self.scan_k == fe.standstill[0]
            n_j = np.bincount(self.lm_j[still], minlength=len(fe.lm))
            self.obs[still, 2:5] *= n_j[self.lm_j[still]][:, None]
        keys = np.unique(self.scan_k)
        first_pose = next(i for i, t in enumerate(fe.tracks) if np.all(np.isfinite(t.pose)))
        if frame_prior is not None:
            keys = np.union1d(keys, [first_pose])
        self.keys = keys
        self.included = np.asarray(included)
        graph = g.NonlinearFactorGraph()
        values = g.Values()
        X, Lk = (lambda k: g.symbol("x", int(k))), (lambda j: g.symbol("l", int(j)))
        self.X, self.L = X, Lk
        Ad = _adjoint(_inverse(fe.T_bl))
        has_odom = fe.odom is not None
        self.C = g.symbol("c", 0)
        self.calibrated = has_odom and st.calibrate_odometry and len(keys) > 1
        if self.calibrated:
            values.insert(self.C, np.zeros(3))
            graph.add(g.PriorFactorVector(self.C, np.zeros(3), g.noiseModel.Diagonal.Sigmas(
                np.asarray(st.calibration_sigma, float))))
        for a, k in enumerate(keys):
            pose = fe.tracks[k].pose
            values.insert(X(k), g.Pose2(*_compose(pose, fe.T_bl)))
            if a == 0:
                continue
            kp = keys[a - 1]
            ta, tb = fe.tracks[kp], fe.tracks[k]
            t_a = fe.tracks[fe.standstill[-1]].stamp if fe.standstill and kp == fe.standstill[0] else ta.stamp
            if has_odom:
                d = _between(ta.odom, tb.odom)
                s, turn = fe.path[k + 1] - fe.path[kp + 1], fe.turn[k + 1] - fe.turn[kp + 1]
                Q = _odometry_noise(s, turn, tb.stamp - t_a, st)
            else:
                d = np.zeros(3)
                Q = _odometry_noise(0, 0, tb.stamp - ta.stamp, st) + np.eye(3) * 0.25 * (tb.stamp - ta.stamp) + 1e-6
            noise = g.noiseModel.Gaussian.Covariance(Ad @ Q @ Ad.T)
            if has_odom and st.calibrate_odometry:
                graph.add(g.CustomFactor(noise, [X(kp), X(k), self.C], _calibrated_between(g, d, s, fe.T_bl)))
                continue
            dl = _compose(_compose(_inverse(fe.T_bl), d), fe.T_bl)
            graph.add(g.BetweenFactorPose2(X(kp), X(k), g.Pose2(*dl), noise))
        if frame_prior is not None:
            pose0, cov0 = frame_prior
            graph.add(g.PriorFactorPose2(X(first_pose), g.Pose2(*_compose(pose0, fe.T_bl)),
                                         g.noiseModel.Gaussian.Covariance(_adjoint(_inverse(fe.T_bl)) @ cov0
                                                                          @ _adjoint(_inverse(fe.T_bl)).T)))
        xy = fe.lm.xy()
        for j in included:
            values.insert(Lk(j), g.Point2(*xy[j]))
        huber = g.noiseModel.mEstimator.Huber.Create(st.huber)
        for k, j, o in zip(self.scan_k, self.lm_j, self.obs):
            cov = np.array([[o[4], o[3]], [o[3], o[2]]])   # gtsam order: bearing, range
            graph.add(g.BearingRangeFactor2D(X(k), Lk(j), g.Rot2(float(o[1])), float(o[0]),
                                             g.noiseModel.Robust.Create(huber, g.noiseModel.Gaussian.Covariance(cov))))
        self.graph, self.values = graph, values
        self.anchor_factors = {}
        self.anchors = anchors or {}
        for j, (kxy, kcov, robust) in self.anchors.items():
            self._add_anchor(j, kxy, kcov, robust)

    def calibration(self):
        """The solved odometry calibration c (3,): scale, curvature (rad/m), turn scale; None without."""
        return np.asarray(self.result.atVector(self.C), float) if self.calibrated else None

    def _add_anchor(self, j, kxy, kcov, robust):
        g = self.gtsam
        noise = g.noiseModel.Gaussian.Covariance(kcov)
        if robust:
            noise = g.noiseModel.Robust.Create(g.noiseModel.mEstimator.Cauchy.Create(1.0), noise)
        self.anchor_factors[j] = self.graph.size()
        self.graph.add(g.PriorFactorPoint2(self.L(j), g.Point2(*kxy), noise))

    def solve(self):
        g = self.gtsam
        params = g.LevenbergMarquardtParams()
        params.setMaxIterations(self.st.max_iterations)
        params.setRelativeErrorTol(1e-7)
        params.setAbsoluteErrorTol(1e-12)
        opt = g.LevenbergMarquardtOptimizer(self.graph, self.values, params)
        self.result = opt.optimize()
        self.iterations = opt.iterations()
        self.error = self.graph.error(self.result)
        return self.result

    def landmark_xy(self):
        return {int(j): np.asarray(self.result.atPoint2(self.L(j)), float) for j in self.included}

    def marginals(self):
        g = self.gtsam
        m = g.Marginals(self.graph, self.result)
        return {int(j): np.asarray(m.marginalCovariance(self.L(j))) for j in self.included}

    def laser_poses(self):
        return {int(k): np.array([self.result.atPose2(self.X(k)).x(), self.result.atPose2(self.X(k)).y(),
                                  self.result.atPose2(self.X(k)).theta()]) for k in self.keys}

    def radius_offsets(self):
        """Per included candidate (delta, sigma_delta): the weighted least-squares fit of its sightings'
        map-frame centres p_k = c - delta u_k (u_k the unit vector from the laser to it): a cylinder of
        radius R + delta fitted with radius R shows its centre delta nearer to the sensor from every side."""
        P = self.laser_poses()
        lp = np.array([P[int(k)] for k in self.scan_k]).reshape(-1, 3)
        ang = lp[:, 2] + self.obs[:, 1]
        u = np.column_stack([np.cos(ang), np.sin(ang)])
        p = lp[:, :2] + self.obs[:, :1] * u
        crb = np.empty((len(self.obs), 2, 2))
        crb[:, 0, 0], crb[:, 0, 1], crb[:, 1, 0], crb[:, 1, 1] = self.obs[:, 2], self.obs[:, 3], self.obs[:, 3], self.obs[:, 4]
        W = np.linalg.inv(_polar_to_xy_cov(self.obs[:, 0], ang, crb))
        A = np.zeros((len(self.obs), 2, 3))
        A[:, 0, 0] = A[:, 1, 1] = 1.0
        A[:, :, 2] = -u
        AtW = A.transpose(0, 2, 1) @ W
        idx = np.searchsorted(self.included, self.lm_j)
        N = np.zeros((len(self.included), 3, 3))
        b = np.zeros((len(self.included), 3))
        np.add.at(N, idx, AtW @ A)
        np.add.at(b, idx, (AtW @ p[..., None])[..., 0])
        out = {}
        for q, j in enumerate(self.included):
            try:
                C = np.linalg.inv(N[q])
            except np.linalg.LinAlgError:
                out[int(j)] = (0.0, math.inf)
                continue
            out[int(j)] = (float((C @ b[q])[2]), float(math.sqrt(max(C[2, 2], 0.0))))
        return out

    def local_cov(self):
        """Per included candidate: the covariance (2, 2) of its position from its own sightings with the
        solved laser poses held fixed (how well the data locate it relative to the drive, without the
        frame's uncertainty): the inverse of the sum of its sightings' Cartesian information."""
        P = self.laser_poses()
        lp = np.array([P[int(k)] for k in self.scan_k]).reshape(-1, 3)
        ang = lp[:, 2] + self.obs[:, 1]
        crb = np.empty((len(self.obs), 2, 2))
        crb[:, 0, 0], crb[:, 0, 1], crb[:, 1, 0], crb[:, 1, 1] = self.obs[:, 2], self.obs[:, 3], self.obs[:, 3], self.obs[:, 4]
        W = np.linalg.inv(_polar_to_xy_cov(self.obs[:, 0], ang, crb))
        N = np.zeros((len(self.included), 2, 2))
        np.add.at(N, np.searchsorted(self.included, self.lm_j), W)
        return {int(j): np.linalg.pinv(N[q]) for q, j in enumerate(self.included)}

    def residual_chi2(self):
        """Per included candidate: sum of whitened squared residuals of its sightings and their count."""
        P = self.laser_poses()
        L = self.landmark_xy()
        lp = np.array([P[int(k)] for k in self.scan_k])
        lx = np.array([L[int(j)] for j in self.lm_j])
        dx, dy = lx[:, 0] - lp[:, 0], lx[:, 1] - lp[:, 1]
        e_r = self.obs[:, 0] - np.hypot(dx, dy)
        e_b = _wrap(self.obs[:, 1] - (np.arctan2(dy, dx) - lp[:, 2]))
        a, b, c = self.obs[:, 2], self.obs[:, 3], self.obs[:, 4]
        det = a * c - b * b
        chi = (c * e_r ** 2 - 2 * b * e_r * e_b + a * e_b ** 2) / det
        out = {}
        for j in self.included:
            m = self.lm_j == j
            out[int(j)] = (float(chi[m].sum()), int(m.sum()))
        return out


# --------------------------------------------------------------------------------------- negative information

def _near_views(fe: _FrontEnd, batch: _Batch, poses: np.ndarray, included, pts: np.ndarray, st: SurveySettings):
    """Per included candidate (near_seen, near_view, r_med) (each (n,)): r_med the median range of its
    sightings, near_seen its sightings in distinct scans at most r_med away, near_view the scans that had it
    in clear view at most r_med away. A reflector is detected in nearly every scan nearer than where it is
    usually detected from; a glint (a spot of a wall or a machine bright only from a few angles) is not,
    even when it was seen often enough to pass the view test over the detection range."""
    n = len(included)
    near_seen, r_med = np.zeros(n, int), np.zeros(n)
    for q, j in enumerate(included):
        m = batch.lm_j == j
        r = batch.obs[m, 0]
        if not r.size:
            continue
        r_med[q] = float(np.median(r))
        near_seen[q] = len(np.unique(batch.scan_k[m][r <= r_med[q]]))
    near_view = _view_counts(fe, poses, pts, np.full(n, st.radius), view_range=r_med)
    if fe.standstill:   # a standstill's scans count as one view (its sightings share one pose variable)
        still = _view_counts(fe, poses, pts, np.full(n, st.radius), view_range=r_med, scans=fe.standstill)
        near_view = near_view - still + np.minimum(still, 1)
    return near_seen, near_view, r_med


def _view_counts(fe: _FrontEnd, poses: np.ndarray, points: np.ndarray, radii: np.ndarray,
                 view_range=None, scans=None) -> np.ndarray:
    """How many scans had each point (n, 2) in clear view (module docstring, step 4), at base poses (K, 3);
    ``view_range`` (n,): count only the scans whose laser is nearer than that to the point (default: where
    a cylinder of its radius spans one more ray than detection needs, at most ``max_range``); ``scans``: only
    these scan indices (default all)."""
    lid = fe.lidar
    n_rays = lid.n_rays
    inc = lid.angle_increment
    counts = np.zeros(len(points), int)
    if not len(points):
        return counts
    min_pts = max(fe.detector.min_points, 1)
    view = np.full(len(points), fe.max_range)
    pos = radii > 0
    view[pos] = np.minimum(view[pos], 0.8 * radii[pos] / math.sin(min(0.5 * (min_pts + 1) * abs(inc), 1.5)))
    if view_range is not None:
        view = np.asarray(view_range, float)
    full = lid.full_circle
    for k in (range(len(poses)) if scans is None else scans):
        pose = poses[k]
        if fe.ranges[k] is None or not np.all(np.isfinite(pose)):
            continue
        L = _compose(pose, fe.T_bl)
        d = points - L[:2]
        r = np.hypot(d[:, 0], d[:, 1])
        cand = np.nonzero((r < view) & (r > radii + 0.05))[0]
        if not cand.size:
            continue
        phi = np.arctan2(d[cand, 1], d[cand, 0]) - L[2]
        i = np.rint(_wrap(phi - lid.angle_min) / inc) if full else np.rint((_wrap(phi - lid.angle_min - math.pi)
                                                                             + math.pi) / inc)
        i = i.astype(int)
        if full:
            i %= n_rays
            ok = np.ones(cand.size, bool)
        else:
            ok = (i >= 0) & (i < n_rays)
            i = np.clip(i, 0, n_rays - 1)
        z = fe.ranges[k][i].astype(float)
        surface = r[cand] - radii[cand]
        tol = np.maximum(0.05, 3 * lid.noise.sigma(surface))
        occluded = np.isfinite(z) & (z < surface - tol)
        counts[cand[ok & ~occluded]] += 1
    return counts


# --------------------------------------------------------------------------------------- the survey

def _range_bias_sensitivity(batch: "_Batch", fe, st: SurveySettings, scan_k, lm_j, obs, included, frame_prior,
                            anchors) -> dict:
    """s_j = d l_j / d beta (2,) per included beacon j: the solved positions' shift per metre of a range
    offset beta common to every detection, by solving again (from ``batch``'s solution) with every range
    longer by ``range_bias_step`` (module docstring)."""
    shifted = np.array(obs, float, copy=True)
    shifted[:, 0] += st.range_bias_step
    b2 = _Batch(fe, st, scan_k, lm_j, shifted, included, frame_prior, anchors)
    b2.values = batch.result
    b2.solve()
    xy0, xy1 = batch.landmark_xy(), b2.landmark_xy()
    return {j: (xy1[j] - xy0[j]) / st.range_bias_step for j in xy0}


def survey(scans: Iterable[Scan], odometry, lidar: LidarModel, settings: Optional[SurveySettings] = None,
           initial_pose=None, known: Optional[Map] = None, known_cov=None, localize_first=None,
           progress=None) -> SurveyResult:
    """Survey the beacons of a drive (module docstring).

    ``scans``: the drive's scans in order; ``odometry``: (M, 6) [stamp, x, y, theta, v, omega] / (M, 3)
    [stamp, v, omega] array or an OdometryTrack (None: a random walk, much weaker); ``lidar``: fan,
    noise and T_base_laser. The frame: ``initial_pose`` (T_map_base of the first scan), or ``known``
    (a Map whose beacons anchor it; ``known_cov`` (N, 2, 2) their covariances, default anchor_sigma^2 I;
    ``localize_first(scan) -> pose or None`` gives the start pose on it). ``progress(n)`` is called per scan."""
    st = settings or SurveySettings()
    t0 = time.perf_counter()
    if initial_pose is None and known is None:
        raise ValueError("survey: give initial_pose (it fixes the map frame) or a known map")
    odom = None
    if odometry is not None:
        odom = odometry if isinstance(odometry, OdometryTrack) else OdometryTrack(odometry)
        if len(odom) < 2:
            odom = None
    if known is not None:
        kc = np.asarray(known_cov, float) if known_cov is not None else \
            np.repeat((np.eye(2) * st.anchor_sigma ** 2)[None], len(known.beacons), axis=0)
    else:
        kc = None
    if known is not None and initial_pose is None and localize_first is None:
        from beaconloc.pipeline.localizer import Localizer, LocalizerSettings

        loc = Localizer(known, lidar, LocalizerSettings(min_intensity=st.min_intensity))

        def localize_first(scan):
            fix = loc.localize(scan)
            return fix.pose if fix.status == "ok" else None
    fe = _FrontEnd(lidar, st, odom, initial_pose, None, known, kc)
    for scan in scans:
        fe.step(scan, localize_first)
        if progress is not None:
            progress(1)
    t_front = time.perf_counter()
    if not fe.tracks:
        raise ValueError("survey: no scans")
    if not any(np.all(np.isfinite(t.pose)) for t in fe.tracks):
        raise ValueError("survey: no scan could be localized on the known map (no start pose)")
    rep = _merge(fe, st)
    scan_k = np.asarray(fe.sight_scan, int)
    lm_j = rep[np.asarray(fe.sight_lm, int)] if fe.sight_lm else np.zeros(0, int)
    obs = np.asarray(fe.sight_obs, float).reshape(-1, 5)
    # recount after merging
    n_sight = np.bincount(lm_j, minlength=len(fe.lm)) if lm_j.size else np.zeros(len(fe.lm), int)
    is_rep = rep == np.arange(len(fe.lm))
    included = np.nonzero(is_rep & (n_sight >= st.min_sightings))[0]
    rejected: dict[int, str] = {int(j): f"seen in {n_sight[j]} scans (< {st.min_sightings})"
                                for j in np.nonzero(is_rep & (n_sight < st.min_sightings) & (n_sight > 0))[0]
                                if fe.lm.known[j] < 0}
    fcov = fe.lm.cov()
    fxy = fe.lm.xy()
    sig = np.sqrt(np.linalg.eigvalsh(fcov)[:, -1]) if len(fcov) else np.zeros(0)
    fposes = np.array([t.pose for t in fe.tracks])
    nv0 = _view_counts(fe, fposes, fxy[included], np.full(len(included), st.radius))
    keep = []
    for j, nv in zip(included, nv0):
        if fe.lm.known[j] >= 0:
            keep.append(j)
        elif sig[j] > st.max_sigma:
            rejected[int(j)] = f"located to {1e3 * sig[j]:.0f} mm only (> {1e3 * st.max_sigma:.0f} mm)"
        elif nv > 0 and n_sight[j] < st.min_seen_ratio * nv:
            rejected[int(j)] = f"seen in {n_sight[j]} of {nv} scans that had it in clear view"
        else:
            keep.append(j)
    included = np.array(keep, int)
    frame_prior = None
    if initial_pose is not None and known is None:
        frame_prior = (np.asarray(initial_pose, float), np.diag([1e-12, 1e-12, 1e-12]))
    elif initial_pose is not None:
        frame_prior = (np.asarray(initial_pose, float), np.diag([0.1, 0.1, 0.1]) ** 2)
    anchors = {}
    if known is not None:
        for j in included:
            if fe.lm.known[j] >= 0:
                i = int(fe.lm.known[j])
                anchors[int(j)] = (np.array([known.beacons[i].x, known.beacons[i].y]), kc[i], True)
        if len(anchors) < 2 and frame_prior is None:
            raise ValueError(f"survey: only {len(anchors)} beacon(s) of the known map {known.name!r} seen "
                             "(>= 2 needed to fix the frame); give --initial-pose as well")
    rounds = 0
    views = {}
    moved_anchor = set()
    while True:
        rounds += 1
        batch = _Batch(fe, st, scan_k, lm_j, obs, included, frame_prior, anchors)
        batch.solve()
        merged = _merge_solved(batch, fe, st)
        if merged and rounds <= 10:     # one beacon split in two by the front end: join them, solve again
            for drop, keep in merged:
                lm_j[lm_j == drop] = keep
                n_sight[keep] += n_sight[drop]
                n_sight[drop] = 0
            included = np.array([j for j in included if int(j) not in {d for d, _ in merged}])
            continue
        chi = batch.residual_chi2()
        ratios = np.array([c / max(2 * n - 2, 1) for c, n in chi.values()])
        med = float(np.median(ratios)) if ratios.size else 1.0
        bad = []
        for (j, (c, n)) in chi.items():
            dof = max(2 * n - 2, 1)
            limit = max(float(chi2_quantile(1e-6, dof)) / dof, st.max_residual_ratio * med)
            if c / dof > limit and fe.lm.known[j] < 0:
                bad.append(j)
                rejected[j] = f"sightings disagree (chi2/dof {c / dof:.1f} > {limit:.1f}): another shape or radius"
        for j, (dr, sd) in batch.radius_offsets().items():
            if j in bad or fe.lm.known[j] >= 0:
                continue
            if abs(dr) > max(st.radius_tolerance, 4 * sd):
                bad.append(j)
                rejected[j] = f"radius {st.radius + dr:.3f} m, not {st.radius:g} (+- {sd:.3f})"
        poses = _all_poses(fe, batch)
        xy = batch.landmark_xy()
        pts = np.array([xy[int(j)] for j in included]).reshape(-1, 2)
        nv = _view_counts(fe, poses, pts, np.full(len(included), st.radius))
        views = dict(zip((int(j) for j in included), nv))
        near_seen, near_view, r_med = _near_views(fe, batch, poses, included, pts, st)
        for q, j in enumerate(included):
            if int(j) in bad or fe.lm.known[j] >= 0:
                continue
            seen = n_sight[j]
            if views[int(j)] > 0 and seen < st.min_seen_ratio * views[int(j)]:
                bad.append(int(j))
                rejected[int(j)] = f"seen in {seen} of {views[int(j)]} scans that had it in clear view"
            elif near_view[q] > 0 and near_seen[q] < st.min_seen_ratio * near_view[q]:
                bad.append(int(j))
                rejected[int(j)] = (f"seen in {near_seen[q]} of {near_view[q]} scans that had it in clear view "
                                    f"within {r_med[q]:.1f} m (its median detection range)")
        newly_moved = []
        if known is not None:
            newly_moved = _moved_anchors(batch, anchors, moved_anchor)
        if not bad and not newly_moved:
            break
        included = np.array([j for j in included if int(j) not in bad])
        for j in newly_moved:
            moved_anchor.add(j)
            anchors.pop(j)
        if rounds > 10:
            break
    t_solve = time.perf_counter()
    # final robust anchors -> Gaussian for the covariance and the leave-one-out displacements
    if anchors:
        anchors = {j: (kxy, kcov, False) for j, (kxy, kcov, _) in anchors.items()}
        batch = _Batch(fe, st, scan_k, lm_j, obs, included, frame_prior, anchors)
        batch.solve()
        poses = _all_poses(fe, batch)
    xy = batch.landmark_xy()
    cov_rel = batch.marginals()
    if st.range_bias_sigma > 0 and not lidar.noise.is_zero:
        sens = _range_bias_sensitivity(batch, fe, st, scan_k, lm_j, obs, included, frame_prior, anchors)
        cov_rel = {j: c + st.range_bias_sigma ** 2 * np.outer(sens[j], sens[j]) for j, c in cov_rel.items()}
    cov = dict(cov_rel)
    frame_cov = None
    if initial_pose is not None and known is None:   # the frame's own uncertainty (_frame_cov), added rigidly
        frame_cov = _frame_cov(fe, st)
        T0 = np.asarray(initial_pose, float)
        for j, c in cov_rel.items():
            J = _frame_jacobian(T0, xy[j])
            cov[j] = c + J @ frame_cov @ J.T
    t_marg = time.perf_counter()
    beacons, cand_extra = [], []
    for j in included:
        j = int(j)
        beacons.append(SurveyedBeacon("", float(xy[j][0]), float(xy[j][1]), st.radius, cov[j], int(n_sight[j]),
                                      int(views.get(j, 0))))
        b = beacons[-1]
        b.cov_shape = cov_rel[j]
        if known is not None and fe.lm.known[j] >= 0:
            kb = known.beacons[int(fe.lm.known[j])]
            b.id, b.known, b.radius = str(kb.id), (kb.x, kb.y), kb.radius
            kxy = np.array([kb.x, kb.y])
            kcov = kc[int(fe.lm.known[j])]
            if j in anchors:    # divide its own prior out of the marginal: the data-only estimate
                Pi = np.linalg.inv(cov[j])
                Wk = np.linalg.inv(kcov)
                lam_d = Pi - Wk
                try:
                    cd = np.linalg.inv(lam_d)
                    md = cd @ (Pi @ xy[j] - Wk @ kxy)
                    ok = np.all(np.linalg.eigvalsh(lam_d) > 0)
                except np.linalg.LinAlgError:
                    ok = False
                if not ok:
                    md, cd = xy[j], cov[j]
            else:
                md, cd = xy[j], cov[j]
            disp = md - kxy
            C = cd + kcov
            b.displacement = disp
            b.mahalanobis = float(math.sqrt(max(disp @ np.linalg.solve(C, disp), 0.0)))
            b.status = "moved" if (j in moved_anchor or b.mahalanobis ** 2 > CHI2_2DOF_999) else "kept"
    local = batch.local_cov()
    for b, j in [(b, int(j)) for b, j in zip(list(beacons), included) if b.status == "new"]:
        # its sightings cannot locate it: not a beacon
        sd = float(math.sqrt(max(np.linalg.eigvalsh(local[j])[-1], 0.0)))
        if sd > st.max_sigma:
            beacons.remove(b)
            cand_extra.append(Candidate(b.x, b.y, b.sightings, b.n_view,
                                        f"located to {1e3 * sd:.0f} mm only (> {1e3 * st.max_sigma:.0f} mm)"))
    # known beacons never seen (or dropped): missing when in clear view often enough
    unobserved = []
    if known is not None:
        seen_known = {int(fe.lm.known[j]) for j in included if fe.lm.known[j] >= 0}
        rest = [i for i in range(len(known.beacons)) if i not in seen_known]
        pts = np.array([[known.beacons[i].x, known.beacons[i].y] for i in rest]).reshape(-1, 2)
        nv = _view_counts(fe, poses, pts, np.array([max(known.beacons[i].radius, 0.0) for i in rest]))
        for i, n in zip(rest, nv):
            kb = known.beacons[i]
            unobserved.append(MissingBeacon(str(kb.id), kb.x, kb.y, kb.radius, int(n), int(n) >= st.min_views_missing))
        # a missing beacon with a new one of its radius nearby: it moved there
        for mb in [m for m in unobserved if m.missing]:
            news = [b for b in beacons if b.status == "new" and abs(b.radius - mb.radius) <= 0.01 + 0.2 * mb.radius]
            if not news:
                continue
            d = [math.hypot(b.x - mb.x, b.y - mb.y) for b in news]
            q = int(np.argmin(d))
            if d[q] <= st.max_move:
                b = news[q]
                b.id, b.status, b.known = mb.id, "moved", (mb.x, mb.y)
                b.radius = mb.radius
                b.displacement = np.array([b.x - mb.x, b.y - mb.y])
                kcov = kc[next(i for i, kb in enumerate(known.beacons) if str(kb.id) == mb.id)]
                b.mahalanobis = float(math.sqrt(b.displacement @ np.linalg.solve(b.cov + kcov, b.displacement)))
                unobserved.remove(mb)
    new = [b for b in beacons if b.status == "new"]
    new.sort(key=lambda b: (round(b.x, 3), round(b.y, 3)))
    for n, b in enumerate(new, start=1):
        b.id = f"S{n:03d}"
    order = {str(kb.id): i for i, kb in enumerate(known.beacons)} if known is not None else {}
    beacons.sort(key=lambda b: (b.status == "new", order.get(b.id, 0), b.id))
    cand = []
    cxy = fe.lm.xy()
    for j, why in rejected.items():
        if j in {int(i) for i in included}:
            continue
        cand.append(Candidate(float(cxy[j][0]), float(cxy[j][1]), int(n_sight[j]), int(views.get(j, 0)), why))
    cand += cand_extra
    stats = dict(scans=len(fe.tracks), detections=fe.n_detections, sightings=int(len(scan_k)),
                 candidates=int(is_rep.sum()), key_scans=int(len(batch.keys)), factors=int(batch.graph.size()),
                 rounds=rounds, iterations=int(batch.iterations), standstill_scans=len(fe.standstill),
                 odometry_calibration=None if batch.calibration() is None else [float(v) for v in batch.calibration()], final_error=float(batch.error),
                 max_range=fe.max_range, min_points=int(fe.detector.min_points),
                 frame_sigma=None if frame_cov is None else [float(v) for v in np.sqrt(np.diag(frame_cov))],
                 seconds_front_end=t_front - t0, seconds_solve=t_solve - t_front, seconds_marginals=t_marg - t_solve,
                 seconds=time.perf_counter() - t0)
    solved = np.zeros(len(fe.tracks), bool)
    solved[batch.keys] = True
    stamps = np.array([t.stamp for t in fe.tracks])
    return SurveyResult(beacons, unobserved, cand, np.column_stack([stamps, poses]), solved,
                        "known-map" if known is not None else "initial-pose", stats)


def _merge_solved(batch: _Batch, fe: _FrontEnd, st: SurveySettings) -> list:
    """(drop, keep) pairs of included candidates whose solved positions lie within ``merge_distance``
    of each other and that were never seen in the same scan: one beacon the front end split (its early
    estimate too far from its later one). The one with more sightings (or the known one) is kept."""
    inc = [int(j) for j in batch.included]
    if len(inc) < 2:
        return []
    xy = batch.landmark_xy()
    P = np.array([xy[j] for j in inc])
    dist = st.merge_distance if st.merge_distance is not None else max(2 * st.radius, 0.05)
    d = np.hypot(P[:, None, 0] - P[None, :, 0], P[:, None, 1] - P[None, :, 1])
    close = np.argwhere(np.triu(d < dist, 1))
    if not len(close):
        return []
    scans = {j: set(batch.scan_k[batch.lm_j == j].tolist()) for j in {inc[a] for a, b in close} | {inc[b] for a, b in close}}
    count = {j: len(v) for j, v in scans.items()}
    out, used = [], set()
    for a, b in sorted(close.tolist(), key=lambda ab: d[ab[0], ab[1]]):
        ja, jb = inc[a], inc[b]
        if ja in used or jb in used or scans[ja] & scans[jb] or (fe.lm.known[ja] >= 0 and fe.lm.known[jb] >= 0):
            continue
        keep, drop = (ja, jb) if (fe.lm.known[ja] >= 0 or (fe.lm.known[jb] < 0 and count[ja] >= count[jb])) else (jb, ja)
        out.append((drop, keep))
        used |= {ja, jb}
    return out


def _moved_anchors(batch: _Batch, anchors: dict, already: set) -> list:
    """Anchors whose data-only position lies beyond the 99.9 % gate of their known one (robust solve)."""
    if not anchors:
        return []
    cov = batch.marginals()
    xy = batch.landmark_xy()
    out = []
    worst = None
    for j, (kxy, kcov, _) in anchors.items():
        # with the Cauchy loss the prior's weight at the solution is w = 1 / (1 + e^2), e its whitened residual
        e2 = float((xy[j] - kxy) @ np.linalg.solve(kcov, xy[j] - kxy))
        w = 1.0 / (1.0 + e2)
        Pi = np.linalg.inv(cov[j])
        lam_d = Pi - w * np.linalg.inv(kcov)
        if np.any(np.linalg.eigvalsh(lam_d) <= 0):
            continue
        cd = np.linalg.inv(lam_d)
        md = cd @ (Pi @ xy[j] - w * np.linalg.solve(kcov, kxy))
        d = md - kxy
        m2 = float(d @ np.linalg.solve(cd + kcov, d))
        if m2 > CHI2_2DOF_999 and (worst is None or m2 > worst[1]):
            worst = (j, m2)
    if worst is not None and len(anchors) > 2:
        out.append(worst[0])     # one at a time: the worst, then solve again
    return out


def _standstill_alias(fe: _FrontEnd) -> np.ndarray:
    """(K,) the pose variable of each scan: its own index, or the standstill's first scan."""
    alias = np.arange(max(len(fe.tracks), 1))
    if fe.standstill:
        alias[fe.standstill] = fe.standstill[0]
    return alias


def _all_poses(fe: _FrontEnd, batch: _Batch) -> np.ndarray:
    """T_map_base (K, 3) at every scan: the solved key poses (a standstill's scans: its first's), other
    scans bridged from the nearest earlier key by the front end's relative motion."""
    lp = batch.laser_poses()
    inv_bl = _inverse(fe.T_bl)
    out = np.full((len(fe.tracks), 3), np.nan)
    last_key = None
    alias = _standstill_alias(fe)
    for k, t in enumerate(fe.tracks):
        if k in lp or alias[k] in lp:
            out[k] = _compose(lp[int(alias[k])], inv_bl)
            last_key = k
        elif last_key is not None and np.all(np.isfinite(t.pose)):
            rel = _between(fe.tracks[last_key].pose, t.pose)
            out[k] = _compose(out[last_key], rel)
        elif np.all(np.isfinite(t.pose)):
            out[k] = t.pose
    out[:, 2] = _wrap(out[:, 2])
    return out
