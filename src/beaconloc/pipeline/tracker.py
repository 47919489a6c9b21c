"""EKF tracking of T_map_base over a sequence of scans with wheel odometry (``localize --tracker ekf``).

Symbols (metres, radians, seconds; REP-103)
    T_map_base = (x, y, theta)   the state of each pose hypothesis, P its 3x3 covariance (beaconloc.pipeline.ekf.Ekf)
    T_odom_base(t)               the wheel odometry's pose, linearly interpolated between samples
                                 (heading unwrapped); only its increments are used
    delta_k                      T_odom_base(t_k)^-1 T_odom_base(t_k+1): the odometry increment of one
                                 segment between consecutive odometry samples or scan stamps
    d, dtheta                    arc length and turn of delta_k (the constant-curvature arc through it)
    d_l, d_r                     wheel arcs d -/+ dtheta b / 2 (b = ``settings.robot.wheel_base``)
    Q_wheel                      diag(k |d_l|, k |d_r|): the random wheel-slip model, k = ``odometry_noise.k_*``
                                 = ``robot.OdometryErrors.k_left/k_right`` (m^2/m)
    Q_sys                        diag((s |d|)^2, (s |dtheta|)^2) on (d, dtheta), s = ``systematic``:
                                 extra noise for the systematic errors (wheel-radius and wheel-base
                                 scale) a white-noise model cannot hold; s = 0.01 covers a wheel base 1 %
                                 off and a wheel radius 0.3 % off (``simulate.REALISTIC_ODOMETRY``); the
                                 error these cause is correlated along the drive, so it is bounded per
                                 scan interval (d, dtheta of the whole interval, not per odometry
                                 segment: k segments share one scale error) - the beacons remove it at
                                 every scan
    random walk                  with no usable odometry over dt: P += diag(q_p^2 dt, q_p^2 dt, q_th^2 dt),
                                 q_p = ``random_walk_position``, q_th = ``random_walk_heading``
    observations                 detections of the (deskewed) scan: range, bearing (laser frame) and
                                 their 2x2 covariance from the circle fit, plus the deskew's own error
                                 (the odometry error model over the detection's time offset tau:
                                 var_th = (k_l |d_l| + k_r |d_r|) / b^2 + (s dth)^2, var_t = (k_l |d_l| +
                                 k_r |d_r|) / 4 + (s |t|)^2 over the motion (t, dth) from the stamp to
                                 tau; var_bearing += var_th + var_t / r^2, var_range += var_t)
    deskew error                 the part of that error all detections of a scan share (a wrong odometry
                                 scale moves them all the same way) as one pose error delta ~ N(0,
                                 Q_delta), Q_delta = diag(var_t, var_t, var_th) averaged over the
                                 scan's detections: association and update run on y = x + delta (prior
                                 P + Q_delta), then x is conditioned on y: A = P (P + Q_delta)^-1, x+ =
                                 x + A (y+ - x), P+ = P - A P + A P_y+ A^T (treated as independent per
                                 detection, 24 detections made a 1.5 m/s drive 10-34 % inconsistent)
    lambda_r, lambda_S           adaptive noise (``adapt_noise``). lambda_r scales the measurement noise:
                                 every observation's 2x2 covariance R enters the update as lambda_r R,
                                 lambda_r the circle fits' own variance factor over the detections of the
                                 last ``noise_window / 5`` scans (chi2_r = sum rms_residual^2 (n_points -
                                 2), dof_r = sum (n_points - 2); chi2_r / dof_r when chi2_r exceeds its
                                 95 % quantile, else 1), known before the scan's association, so that a
                                 noisier sensor is not gated out. lambda_S scales the reported
                                 covariance (the row's, not the filter's: the estimate is unchanged):
                                 q_bar = mean (NIS_i / 2) / c_g over the last ``noise_window``
                                 observations the best hypothesis used (NIS_i against the prediction, 2
                                 dof), c_g = E[chi2_2 | chi2_2 < gate] / 2 (0.954 at the gate 9.21: the
                                 gate cuts the tail off); lambda_S = q_bar when 2 N q_bar exceeds the
                                 chi-square 95 % quantile of 2 N dof (N observations in the window), else
                                 1. Innovations larger than S = H P H^T + lambda_r R predicts come from
                                 the measurements or from the prediction (odometry worse than its model:
                                 scaling R alone would then trust the odometry more); either way the
                                 posterior is too small by about as much. Neither factor goes below 1.
                                 The row's ``noise_scale`` reports lambda_r, ``cov_scale`` lambda_S
    odometry scale               k_d, k_th (``estimate_scale``): the odometry's distance and turn scale,
                                 learned online. After each update of the only hypothesis (>= 2
                                 beacons used), the fixes' forward motion z_d and turn z_th since the
                                 last such posterior (<= 1 s before) are paired with the raw odometry's
                                 u_d, u_th over the same time; S_uu = sum u^2 / v, S_uz = sum u z / v
                                 (v: the two posteriors' variances plus the slip model), forgotten with
                                 exp(-dt / ``scale_tau``); a pair with (z - k u)^2 > 25 (v + (m u)^2),
                                 m = ``max_scale_error``, is not fed. k = (S_uz + w0) / (S_uu + w0),
                                 var_k = 1 / (S_uu + w0), w0 = 1 / ``scale_prior_sigma``^2 (the prior k ~
                                 N(1, sigma_0^2)); a k with |k - 1| > m keeps the last value. The
                                 prediction moves each filter by arc(d, dth)^-1 arc(k_d d, k_th dth) after
                                 the raw odometry, Q_sys uses (s^2 + var_k) on the scaled (d, dth), and
                                 the deskew's ray poses are scaled (x k_d, y k_d k_th, theta k_th)
    association                  joint compatibility at the predicted pose (beaconloc.pipeline.associate), gate =
                                 ``gate`` (2-dof chi-square, 9.21 = 1 % tail)
    gate failure of a hypothesis a scan with >= 2 detections of which fewer than 2 were used and at least
                                 2 unexplained ("good detections that keep failing the gates")

Life of the tracker
    start-up      with ``initial_pose``: one hypothesis, covariance diag(initial_sigma^2); without: the
                  first scan whose single-scan global identification (beaconloc.pipeline.identify) gives a pose
                  starts one EKF per hypothesis (up to ``max_hypotheses``); event ``init``
    hypotheses    each hypothesis is its own EKF, predicted and updated at every scan, with a score
                  accumulated since it was created: sum of the NIS of its used observations + ``gate``
                  per detection it does not explain + ``miss_penalty`` per beacon it predicts in clear
                  view (within ``visible_range``, in the fan) that was not seen + ``gate`` per beacon
                  it predicts where the scan sees through (while more than one hypothesis lives:
                  ``_n_seen_through``, the scan's own negative information; twins that explain the same
                  detections differ there). One that fails its gates
                  ``fail_scans`` scans in a row, whose score exceeds the best's by more than
                  ``drop_margin``, or whose position leaves the map's field (by more than
                  ``field_margin``) is dropped (event ``hypothesis_dropped``); two that meet
                  (within 5 cm and 0.05 rad) are merged. A layout with an exact symmetry that the field
                  shares (the ``robot-at-factory-lite`` rectangle: a half turn about the centre) keeps its
                  twin forever - no odometry or observation can tell them apart - and is reported as
                  ``ambiguous`` with ``n_hypotheses`` = 2; give an initial pose to resolve it.
    contradiction when the association of the only hypothesis leaves most detections (and at least 3)
                  unexplained, the scan's global identification (with the hypothesis as its prior's
                  gate) is asked: when it explains at least 2 detections more, the prediction was
                  wrong (a fast robot, odometry off) and its poses replace the hypothesis (event
                  ``relocalized``); otherwise the unexplained detections fit no pose (clutter) and the
                  association stands; when it finds no pose at all, nothing confirms the pairs: the
                  hypothesis is not updated (it coasts, counted as a gate failure) and the row is no_fix
    kidnapping    when the last hypothesis fails its gates ``fail_scans`` scans in a row the robot was
                  moved: global identification on the scan replaces it (event ``relocalized``); already
                  at its first failing scan when that scan identifies one pose from >= 3 beacons; with no
                  global fix the row is ``no_fix`` (event ``lost``) and identification is retried at
                  every scan
    coasting      with fewer than two beacons seen the pose coasts on odometry (one beacon still
                  updates), covariance growing; the row is ``no_fix`` once the position standard
                  deviation (square root of the largest eigenvalue of the 2x2 position covariance) passes
                  ``max_position_std`` (default 0.1 m). Tracking goes on; when a scan then gives a global
                  fix compatible with the coasting estimate (or any fix if none is) it re-initialises
                  the tracker (event ``relocalized``)
    no odometry   the prediction is the constant body velocity of the last two ``ok`` rows (when
                  there are such rows) plus the random walk, and deskew uses that velocity; after any
                  other row the velocity is forgotten and the random walk alone predicts
    deskew        the rays of every detected beacon are moved from the laser frame at their own times
                  (stamp + i * time_increment) into the laser frame at the stamp by the odometry's motion
                  and the beacon refitted on them (beaconloc.pipeline.deskew; :meth:`Tracker.detect` says why per
                  beacon and not the whole scan before detection); on by default (``deskew=None`` or
                  True) with odometry, or with the tracked velocity without it. The per-scan work runs
                  in C++: the rays' poses (beaconloc::relative_pose_track), the refit of every beacon
                  (beaconloc::refit_deskewed) and the prediction over the odometry segments
                  (beaconloc::predict_segments); their numpy twins are in bench/bench_simtwo.py. On
                  odometry the deskew with its error terms (beaconloc::deskew_detections), the
                  interval's prediction with Q_sys (beaconloc::predict_interval) and each hypothesis's
                  inflate -> associate -> update -> condition -> miss count (beaconloc::step_hypothesis)
                  are one compiled call each; ``Tracker._fused = False`` runs the same maths as the
                  separate calls (tests/test_tracker_reference.py compares the two).

Row of output (``TrackRow``): stamp, x, y, theta, var_x, var_y, var_theta, n_beacons, status,
n_hypotheses, event, cov_xy, cov_xtheta, cov_ytheta, noise_scale, cov_scale - exactly the POSES.csv columns of
DESIGN.md plus seven (formats.PosesWriter with
``extra_columns=TRACK_EXTRA_COLUMNS``; the three cov_* empty for no_fix). ``ok``: one hypothesis; ``ambiguous``: several, the row
holds the one with the smallest accumulated NIS; ``no_fix``: none, or the covariance bound passed.
``event``: empty, or ``;``-joined of ``init``, ``relocalized``, ``hypothesis_dropped``, ``lost``.

Bad input (each defined, none crashes or silently diverges)
    odometry shape            not (M, 6) [stamp, x, y, theta, v, omega] nor (M, 3) [stamp, v, omega]: ValueError
    NaN / inf values          the odometry row is dropped (``OdometryTrack.n_dropped``); bridged like a gap
    out-of-order stamps       ValueError naming the row (a merged or corrupt log; never re-sorted)
    duplicate stamps          the last sample of a run of equal stamps is kept
    gaps                      between odometry samples more than ``max_odom_gap`` (0.5 s) apart the
                              interpolated odometry increment is used and the random-walk noise of
                              the time spent in the gap is added
    jumps                     a segment implying more than ``max_speed`` (10 m/s: AGVs drive 5) or ``max_omega``
                              (20 rad/s) - an encoder glitch or a counter wrap-around read as a
                              jump, an odometry reset - is not applied: random-walk noise instead
                              (``OdometryTrack.n_jumps``). Encoder counters that wrap (16-bit) are
                              unwrapped by :func:`odometry_from_ticks` (``counter_bits=16``)
    scans without odometry    ``odometry=None`` or scans outside the odometry's time span: the tracked
                              constant velocity (if any) plus the random walk predicts and deskews
                              ("no odometry" above); rays after the odometry's last sample hold its
                              last pose
    scans out of order        a scan stamped before the previous one: ValueError
    scans with no returns     no detections: the pose coasts
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Iterator, Optional

import numpy as np

from beaconloc import _core
from beaconloc.model.maps import Map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel
from beaconloc.pipeline.associate import associate
from beaconloc.pipeline.detect import Detections, DetectorConfig
from beaconloc.pipeline.ekf import DiffDrive, Ekf, OdometryNoise, as_pose
from beaconloc.pipeline.identify import IdentifyConfig, identify_global
from beaconloc.pipeline.localizer import Localizer, LocalizerSettings, chi2_quantile

__all__ = ["COV_COLUMNS", "TrackerSettings", "TrackRow", "OdometryTrack", "Tracker", "track_recording",
           "odometry_from_ticks", "unwrap_counter", "TRACK_EXTRA_COLUMNS", "scan_observations"]

#: The pose covariance's off-diagonal terms as POSES.csv extra columns (``beaconloc evaluate`` then
#: judges each row against its full covariance).
COV_COLUMNS = ("cov_xy", "cov_xtheta", "cov_ytheta")
#: Columns after the nine POSES.csv columns.
TRACK_EXTRA_COLUMNS = ("n_hypotheses", "event") + COV_COLUMNS + ("noise_scale", "cov_scale")


def _wrap(a):
    return (np.asarray(a, float) + np.pi) % (2 * np.pi) - np.pi


def last_ray_time(stamp: float, time_increment: float, n_rays: int) -> float:
    """stamp + time_increment (n_rays - 1): the last ray's time, up to which the odometry must reach for the
    tracker to deskew a scan on it (else on the tracked velocity). A live feed waits for the odometry up to
    this same float (beaconloc.live.ros2), so the two decide alike to the last bit."""
    return stamp + time_increment * max(n_rays - 1, 0)


@dataclass
class TrackerSettings:
    """Tuning of the tracker; see the module docstring for each symbol."""

    robot: DiffDrive = field(default_factory=DiffDrive)
    odometry_noise: OdometryNoise = field(default_factory=lambda: OdometryNoise(k_left=2.5e-5, k_right=2.5e-5))
    systematic: float = 0.01
    random_walk_position: float = 0.1     # m / sqrt(s)
    random_walk_heading: float = 0.3      # rad / sqrt(s)
    gate: float = 9.21
    max_position_std: float = 0.1
    deskew: Optional[bool] = None         # None: on when odometry is given
    initial_sigma: tuple = (0.05, 0.05, 0.1)
    fail_scans: int = 2
    miss_penalty: float = 3.0             # score per beacon predicted in view but not seen
    visible_range: float = 3.0            # beacons beyond this are not expected to be seen (m)
    drop_margin: float = 12.0             # a hypothesis whose score exceeds the best's by this is dropped
    max_hypotheses: int = 8
    field_margin: float = 0.1
    max_odom_gap: float = 0.5
    max_speed: float = 10.0
    max_omega: float = 20.0
    velocity_tau: float = 0.5             # s: smoothing of the velocity tracked without odometry
    min_cov: tuple = (1e-6, 1e-6, 1e-5)   # floor added to a hypothesis from global identification
    adapt_noise: bool = True              # lambda: the measurement noise scaled to the innovations
    estimate_scale: bool = False          # k_d, k_th: the odometry's distance and turn scale learned online
                                          # (opt-in: on the fast hall drive it drifts, k_th 0.7; results.md)
    scale_tau: float = 30.0               # s: memory of the scale estimator (exponential forgetting)
    scale_prior_sigma: float = 0.1        # sigma_0: the prior k ~ N(1, sigma_0^2) of each scale
    max_scale_error: float = 0.5          # |k - 1| beyond this is not applied (a model error, not a scale)
    noise_window: int = 50                # observations in lambda's window
    localizer: Optional[LocalizerSettings] = None  # range_sigma override, min_intensity (as the single-scan Localizer)
    detector: Optional[DetectorConfig] = None   # None: the single-scan Localizer's (DetectorConfig.for_lidar)
    identify: Optional[IdentifyConfig] = None   # None: the single-scan Localizer's (IdentifyConfig.for_lidar)

    def __post_init__(self):
        for name in ("systematic", "random_walk_position", "random_walk_heading"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"TrackerSettings.{name} must be finite and >= 0, got {v!r}")
        for name in ("gate", "max_position_std", "max_odom_gap", "max_speed", "max_omega", "velocity_tau",
                     "scale_tau", "max_scale_error", "scale_prior_sigma"):
            v = float(getattr(self, name))
            if math.isnan(v) or v <= 0:
                raise ValueError(f"TrackerSettings.{name} must be > 0, got {v!r}")
        s = np.asarray(self.initial_sigma, float)
        if s.shape != (3,) or not np.all(np.isfinite(s) & (s > 0)):
            raise ValueError(f"TrackerSettings.initial_sigma must be 3 finite sigmas > 0, got {self.initial_sigma!r}")
        if int(self.fail_scans) < 1 or int(self.max_hypotheses) < 1:
            raise ValueError("TrackerSettings.fail_scans and max_hypotheses must be >= 1")
        if int(self.noise_window) < 2:
            raise ValueError(f"TrackerSettings.noise_window must be >= 2, got {self.noise_window!r}")


@dataclass
class TrackRow:
    """One output row (POSES.csv columns + n_hypotheses, event). Pose fields NaN for no_fix."""

    stamp: float
    x: float
    y: float
    theta: float
    var_x: float
    var_y: float
    var_theta: float
    n_beacons: int
    status: str
    n_hypotheses: int
    event: str = ""
    cov: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan), repr=False)
    n_detections: int = 0
    noise_scale: float = 1.0   # lambda_r of the update (module docstring)
    cov_scale: float = 1.0     # lambda_S: cov is the filter's covariance times it (module docstring)

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta])

    def as_poses_kwargs(self) -> dict:
        """Keyword arguments of ``formats.PosesWriter.write`` (declare TRACK_EXTRA_COLUMNS)."""
        return dict(stamp=self.stamp, x=self.x, y=self.y, theta=self.theta, var_x=self.var_x, var_y=self.var_y,
                    var_theta=self.var_theta, n_beacons=self.n_beacons, status=self.status,
                    n_hypotheses=self.n_hypotheses, event=self.event, noise_scale=self.noise_scale,
                    cov_scale=self.cov_scale,
                    **({} if self.status == "no_fix" else dict(cov_xy=float(self.cov[0, 1]),
                                                                cov_xtheta=float(self.cov[0, 2]),
                                                                cov_ytheta=float(self.cov[1, 2]))))


# ------------------------------------------------------------------------------------------------ odometry

def unwrap_counter(counts, bits: int = 16) -> np.ndarray:
    """Cumulative counts (int64) from a counter that wraps modulo 2**bits (each step taken as the
    shortest signed difference, i.e. |true step| < 2**(bits-1))."""
    c = np.asarray(counts).astype(np.int64).reshape(-1)
    if c.size == 0:
        return c
    m = 1 << int(bits)
    d = np.mod(np.diff(c), m)
    d = np.where(d >= m // 2, d - m, d)
    return np.concatenate([[c[0]], c[0] + np.cumsum(d)])


def odometry_from_ticks(stamps, ticks_left, ticks_right, robot: DiffDrive = DiffDrive(),
                        counter_bits: Optional[int] = None, start=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(M, 6) odometry [stamp, x, y, theta, v, omega] from encoder counts (midpoint rule, nominal
    geometry). ``counter_bits`` (e.g. 16): the counters wrap and are unwrapped first."""
    t = np.asarray(stamps, float).reshape(-1)
    tl = np.asarray(ticks_left).reshape(-1)
    tr = np.asarray(ticks_right).reshape(-1)
    if not (t.size == tl.size == tr.size):
        raise ValueError(f"stamps ({t.size}), ticks_left ({tl.size}) and ticks_right ({tr.size}) differ in length")
    if counter_bits is not None:
        tl, tr = unwrap_counter(tl, counter_bits), unwrap_counter(tr, counter_bits)
    dl = np.diff(tl.astype(float)) * robot.tick_left
    dr = np.diff(tr.astype(float)) * robot.tick_right
    d = 0.5 * (dl + dr)
    dth = (dr - dl) / robot.wheel_base
    x0, y0, th0 = (float(v) for v in start)
    th = th0 + np.concatenate([[0.0], np.cumsum(dth)])
    mid = th[:-1] + 0.5 * dth
    out = np.zeros((t.size, 6))
    out[:, 0] = t
    out[:, 1] = x0 + np.concatenate([[0.0], np.cumsum(d * np.cos(mid))])
    out[:, 2] = y0 + np.concatenate([[0.0], np.cumsum(d * np.sin(mid))])
    out[:, 3] = _wrap(th)
    with np.errstate(divide="ignore", invalid="ignore"):
        dt = np.diff(t)
        out[1:, 4] = np.where(dt > 0, d / dt, 0.0)
        out[1:, 5] = np.where(dt > 0, dth / dt, 0.0)
    return out


def _arc(d: float, dth: float) -> tuple:
    """The constant-curvature increment (dx, dy, dtheta) of arc length d turning by dth."""
    h = 0.5 * dth
    chord = d * (math.sin(h) / h if abs(h) > 1e-9 else 1.0)
    return chord * math.cos(h), chord * math.sin(h), dth


def _rescaled_arc(d: float, dth: float, kd: float, kt: float) -> tuple:
    """c = arc(d, dth)^-1 arc(k_d d, k_th dth) (robot frame, scalar maths): what the learned scale adds
    to the raw odometry's increment."""
    ax, ay, at = _arc(d, dth)
    bx, by, bt = _arc(kd * d, kt * dth)
    ca, sa = math.cos(at), math.sin(at)
    ex, ey = bx - ax, by - ay
    return ca * ex + sa * ey, -sa * ex + ca * ey, bt - at


def _move_and_inflate(e: Ekf, c, g1, qd: float, g2, qt: float) -> None:
    """x <- x c (c = (cx, cy, ctheta) in the robot frame, None: no move) and P <- F P F^T + qd g1 g1^T +
    qt g2 g2^T, F = d(x c)/dx = I + u e_3^T with u = (-dy, dx, 0), (dx, dy) = R(theta) (cx, cy); one
    reset, scalar maths (3x3)."""
    x, P = e.pose, e.cov.tolist()
    ux = uy = 0.0
    if c is not None:
        ct, st = math.cos(x[2]), math.sin(x[2])
        dx, dy = ct * c[0] - st * c[1], st * c[0] + ct * c[1]
        x = np.array([x[0] + dx, x[1] + dy, x[2] + c[2]])
        ux, uy = -dy, dx
    p3 = (P[0][2], P[1][2], P[2][2])
    u = (ux, uy, 0.0)
    out = [[P[i][j] + u[i] * p3[j] + p3[i] * u[j] + p3[2] * u[i] * u[j] + qd * g1[i] * g1[j]
            + qt * g2[i] * g2[j] for j in range(3)] for i in range(3)]
    e.reset(x, np.array(out))


def _relative(a, b):
    """T_a^-1 T_b for poses (..., 3) (heading not wrapped)."""
    if np.ndim(a) == 1 and np.ndim(b) == 1:    # one pair (the prediction's, the row's): floats
        (ax, ay, at), (bx, by, bt) = np.asarray(a, float).tolist(), np.asarray(b, float).tolist()
        c, s = math.cos(at), math.sin(at)
        dx, dy = bx - ax, by - ay
        return np.array([c * dx + s * dy, -s * dx + c * dy, bt - at])
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, b[..., 2] - a[..., 2]], axis=-1)


class OdometryTrack:
    """Cleaned odometry as a pose track T_odom_base(t) (see the module docstring for the rules).

    ``odometry``: (M, 6) [stamp, x, y, theta, v, omega] (poses used; v, omega only checked) or (M, 3)
    [stamp, v, omega] (each velocity held from its stamp to the next, integrated along exact arcs)."""

    def __init__(self, odometry):
        a = np.asarray(odometry, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] not in (3, 6):
            raise ValueError("odometry must have shape (M, 6) [stamp, x, y, theta, v, omega] or (M, 3) "
                             f"[stamp, v, omega], got {a.shape}")
        finite = np.all(np.isfinite(a), axis=1)
        self.n_dropped = int(np.count_nonzero(~finite))
        a = a[finite]
        if len(a) >= 2:
            back = np.nonzero(np.diff(a[:, 0]) < 0)[0]
            if back.size:
                i = int(back[0]) + 1
                raise ValueError(f"odometry stamps go backwards at row {i} ({a[i, 0]!r} after {a[i - 1, 0]!r}): "
                                 "out-of-order samples are not re-sorted")
            keep = np.concatenate([np.diff(a[:, 0]) > 0, [True]])   # last of a run of equal stamps
            a = a[keep]
        self.velocity_input = a.shape[1] == 3
        self.t = np.ascontiguousarray(a[:, 0])
        if self.velocity_input:
            v, w = a[:, 1], a[:, 2]
            poses = np.zeros((len(a), 3))
            for k in range(1, len(a)):
                dt = self.t[k] - self.t[k - 1]
                th = poses[k - 1, 2]
                dth = w[k - 1] * dt
                chord = v[k - 1] * dt * (np.sinc(dth / (2 * np.pi)))
                poses[k] = poses[k - 1] + (chord * math.cos(th + 0.5 * dth), chord * math.sin(th + 0.5 * dth), dth)
            self.poses = poses
        else:
            p = a[:, 1:4].copy()
            p[:, 2] = np.unwrap(p[:, 2])
            self.poses = p
        self.n_jumps = 0
        self._cols = None
        self._cap = 0   # > 0 once append() keeps growable column buffers

    def append(self, stamp: float, x: float, y: float, theta: float) -> bool:
        """Add one pose sample T_odom_base at ``stamp`` (live odometry: encoders integrated by the
        caller). Same rules as the constructor: a non-finite sample is dropped (False), a stamp before
        the last is a ValueError, an equal stamp replaces the last sample; the heading is unwrapped."""
        if self.velocity_input:
            raise ValueError("append() takes pose samples; this track was built from (stamp, v, omega)")
        vals = (float(stamp), float(x), float(y), float(theta))
        if not all(math.isfinite(v) for v in vals):
            self.n_dropped += 1
            return False
        n = int(self.t.size)
        if n and vals[0] < self.t[-1]:
            raise ValueError(f"odometry stamp {vals[0]!r} is before the last one {self.t[-1]!r}: samples must be in order")
        if self._cap == 0:  # move to growable buffers, amortised O(1) per sample
            self._cap = max(64, 2 * n)
            self._bt = np.empty(self._cap)
            self._bc = [np.empty(self._cap) for _ in range(3)]
            self._bt[:n] = self.t
            for k in range(3):
                self._bc[k][:n] = self.poses[:, k] if n else []
        th = vals[3]
        if n:
            last = self._bc[2][n - 1]
            th = last + math.remainder(th - last, 2 * math.pi)
        if n and vals[0] == self.t[-1]:
            n -= 1                       # the last of a run of equal stamps is kept
        elif n == self._cap:
            self._cap *= 2
            self._bt = np.resize(self._bt, self._cap)
            self._bc = [np.resize(c, self._cap) for c in self._bc]
        self._bt[n] = vals[0]
        self._bc[0][n], self._bc[1][n], self._bc[2][n] = vals[1], vals[2], th
        n += 1
        self.t = self._bt[:n]
        self._cols = [c[:n] for c in self._bc]
        self.poses = None  # after append() the samples live in the column buffers (pose_at reads them)
        return True

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def span(self) -> tuple[float, float]:
        return (float(self.t[0]), float(self.t[-1])) if len(self) else (math.nan, math.nan)

    def covers(self, t0: float, t1: float) -> bool:
        return len(self) >= 2 and self.t[0] <= t0 and t1 <= self.t[-1]

    def columns(self) -> list:
        """The samples' x, y, theta (theta unwrapped) as three contiguous (M,) arrays."""
        if self._cols is None:     # contiguous columns: np.interp would copy a strided column per call
            self._cols = [np.ascontiguousarray(self.poses[:, k]) for k in range(3)]
        return self._cols

    def pose_at(self, t) -> np.ndarray:
        """Interpolated T_odom_base at times t (held at the ends), heading unwrapped."""
        t = np.asarray(t, float)
        self.columns()
        if t.size == 0:
            return np.zeros(t.shape + (3,))
        t_lo, t_hi = t.min(), t.max()     # nanmin / nanmax cost 4x more; they are needed only with a NaN
        if math.isnan(t_lo):
            t_lo, t_hi = np.nanmin(t), np.nanmax(t)
        lo, hi = np.searchsorted(self.t, [t_lo, t_hi])
        a, b = max(int(lo) - 1, 0), min(int(hi) + 1, self.t.size)     # the samples around the queries
        return np.stack([np.interp(t, self.t[a:b], c[a:b]) for c in self._cols], axis=-1)

    def segments(self, t0: float, t1: float):
        """The increments between t0 and t1: a list of (dt, delta (3,), spacing) over the odometry samples
        inside; spacing = the time between the two odometry samples that bracket the segment (knots: t0, the
        samples in (t0, t1], t1; C++ beaconloc::odometry_segments, which the tracker's prediction runs on)."""
        if len(self) < 2:
            raise ValueError("odometry segments need at least two odometry samples")
        seg = _core.odometry_segments(self.t, *self.columns(), float(t0), float(t1))
        return [(r[0], r[1:4], r[4]) for r in seg]

    def relative_poses(self, stamp: float, times) -> np.ndarray:
        """T_odom_base(stamp)^-1 T_odom_base(t) for each t (n, 3), held at the ends of the span (heading
        difference wrapped to [-pi, pi); C++ beaconloc::relative_pose_track)."""
        if len(self) < 1:
            raise ValueError("relative poses need at least one odometry sample")
        q = np.ascontiguousarray(np.asarray(times, dtype=np.float64).reshape(-1))
        return _core.relative_pose_track(self.t, *self.columns(), float(stamp), q)


# ------------------------------------------------------------------------------------------------ tracker

@dataclass
class _Hyp:
    ekf: Ekf
    fails: int = 0
    score: float = 0.0      # accumulated NIS + unexplained-detection penalty (smaller = better)
    n_used: int = 0


def _truncated_chi2_2_mean(gate: float) -> float:
    """E[X | X < gate] for X chi-square with 2 dof: (2 - (gate + 2) e^(-gate/2)) / (1 - e^(-gate/2))."""
    e = math.exp(-0.5 * gate)
    return (2.0 - (gate + 2.0) * e) / (1.0 - e)


def scan_observations(det: Detections) -> np.ndarray:
    """Observation rows (k, 5) from detections (laser frame)."""
    if len(det) == 0:
        return np.zeros((0, 5))
    # the compiled detector's covariances are symmetric by construction: no need to re-validate them
    c = det.cov
    return np.column_stack([det.range, det.bearing, c[:, 0, 0], c[:, 0, 1], c[:, 1, 1]])


class Tracker:
    """Multi-hypothesis EKF tracker over scans; see the module docstring.

    ``map``: a :class:`beaconloc.model.maps.Map`; ``lidar``: its LidarModel (fan, noise, T_base_laser);
    ``odometry``: (M, 6) / (M, 3) array, an :class:`OdometryTrack`, or None."""

    #: True: the deskew of a scan on the odometry and each hypothesis's inflate -> associate -> update ->
    #: condition -> miss count run as one compiled call each (beaconloc/tracker_step.hpp); False: the
    #: same maths as separate numpy and compiled calls (the reference tests/test_tracker_reference.py
    #: compares the rows with).
    _fused = True

    def __init__(self, map: Map, lidar: LidarModel, settings: Optional[TrackerSettings] = None,
                 odometry=None, initial_pose=None, initial_cov=None):
        self.map = map
        self.lidar = lidar
        self.settings = s = settings or TrackerSettings()
        self.odometry = None if odometry is None else (odometry if isinstance(odometry, OdometryTrack)
                                                       else OdometryTrack(odometry))
        self.deskew = True if s.deskew is None else bool(s.deskew)
        self._velocity = None          # (v, omega) from the last two ok rows, used with no odometry
        self._last_ok = None           # (stamp, pose) of the last ok row
        # The single-scan localizer validates the map and resolves the detector / identification
        # settings (noise override, intensity gate) exactly as the single-scan localizer does.
        self.localizer = Localizer(map, lidar, s.localizer, detector=s.detector, identify=s.identify)
        self.detector_config = self.localizer.detector_config
        self._core_detector = self.detector_config.to_core()
        self.identify_config = self.localizer.identify_config
        self.T_base_laser = as_pose(lidar.T_base_laser, "T_base_laser")
        self.beacons_xy = np.ascontiguousarray(map.beacon_xy)
        self._radii = np.asarray(map.beacon_radii, float).tolist()
        self.hyps: list[_Hyp] = []
        self.last_detections: Optional[Detections] = None   # the last stepped scan's (for markers, plots)
        self.t: Optional[float] = None
        self._started = False
        self._fan_cache = None         # ((angle_min, increment, time_increment, n), angles, times)
        self.noise_scale = 1.0         # lambda_r (module docstring)
        self.cov_scale = 1.0           # lambda_S
        self._q = np.zeros(max(int(s.noise_window), 2))   # ring of NIS_i / 2
        self._n_q = 0                  # q_i seen so far (the ring holds the last noise_window)
        self._c_gate = _truncated_chi2_2_mean(s.gate) / 2.0
        self._rays = np.zeros((max(int(s.noise_window) // 5, 1), 2))   # ring of the scans' (chi2_r, dof_r)
        self._n_rays = 0
        self.odometry_scale = (1.0, 1.0)   # (k_d, k_th) applied to the odometry (module docstring)
        self.odometry_scale_var = (0.0, 0.0)   # their variances (added to Q_sys)
        self._scale_sums = [0.0, 0.0, 0.0, 0.0]   # S_dd, S_dz, S_tt, S_tz (forgotten, weighted)
        self._scale_anchor = None          # (stamp, pose, var_theta, var_xy, odometry pose) (_anchor)
        self._odom_at = None               # (t, odometry pose at t): the last one the prediction computed
        if s.estimate_scale and self.odometry is not None:
            self._apply_scale()            # the prior: k = 1, var = sigma_0^2
        if initial_pose is not None:
            cov = np.diag(np.asarray(s.initial_sigma, float) ** 2) if initial_cov is None else initial_cov
            self.hyps = [_Hyp(self._new_ekf(as_pose(initial_pose, "initial_pose"), cov))]

    # -- helpers ---------------------------------------------------------------------------------
    def _new_ekf(self, pose, cov) -> Ekf:
        return Ekf(pose, cov, odometry_noise=self.settings.odometry_noise, robot=self.settings.robot)

    def _random_walk(self, h: _Hyp, dt: float) -> None:
        s = self.settings
        _core.add_random_walk(h.ekf.core, s.random_walk_position, s.random_walk_heading, float(dt))

    def _predict(self, t1: float) -> None:
        if self.t is None:
            self.t = t1
            return
        t0 = self.t
        self.t = t1
        if t1 <= t0 or not self.hyps:
            return
        od = self.odometry
        if od is None or not od.covers(t0, t1):
            for h in self.hyps:
                if self._velocity is not None:
                    h.ekf.predict_velocity(self._velocity[0], self._velocity[1], t1 - t0)
                self._random_walk(h, t1 - t0)
            return
        od.n_jumps += self._predict_odometry([h.ekf for h in self.hyps], t0, t1)

    def _predict_odometry(self, ekfs, t0: float, t1: float) -> int:
        """Predict each Ekf from t0 to t1 along the odometry's segments (module docstring: wheel arcs,
        Q_sys, gaps, jumps), all segments x filters in C++ (beaconloc::predict_segments). Returns the
        number of segments not applied as jumps."""
        s, od = self.settings, self.odometry
        nz = s.odometry_noise
        if self._fused:    # the same maths in one compiled call (beaconloc::predict_interval)
            kd, kt = self.odometry_scale
            vd, vt = self.odometry_scale_var
            jumps, at = _core.tracker_predict([e.core for e in ekfs], od.t, *od.columns(), float(t0), float(t1),
                                              s.robot.wheel_base, nz.k_left, nz.k_right, nz.var_floor,
                                              s.random_walk_position, s.random_walk_heading, s.max_odom_gap,
                                              s.max_speed, s.max_omega, s.systematic, kd, kt, vd, vt)
            if at is not None:
                self._odom_at = (t1, at)
            return int(jumps)
        th0 = [float(e.pose[2]) for e in ekfs]
        jumps, _ = _core.predict_track([e.core for e in ekfs], od.t, *od.columns(), float(t0), float(t1),
                                       s.robot.wheel_base, nz.k_left, nz.k_right, nz.var_floor, 0.0,
                                       s.random_walk_position, s.random_walk_heading, s.max_odom_gap,
                                       s.max_speed, s.max_omega)
        kd, kt = self.odometry_scale
        scaled = kd != 1.0 or kt != 1.0
        if s.systematic > 0 or scaled or any(v > 0 for v in self.odometry_scale_var):
            # Q_sys on the whole interval's arc, not per odometry segment: a scale error is the same on
            # every segment, so k segments of d / k each err by s d together, not by s d / sqrt(k)
            (x0, y0, a0), (x1, y1, a1) = od.pose_at(np.array([t0, t1])).tolist()
            self._odom_at = (t1, (x1, y1, a1))
            c0, s0 = math.cos(a0), math.sin(a0)
            rx, ry = c0 * (x1 - x0) + s0 * (y1 - y0), -s0 * (x1 - x0) + c0 * (y1 - y0)
            dth = a1 - a0
            half = 0.5 * dth
            chord = math.hypot(rx, ry)
            d = math.copysign(chord * (half / math.sin(half) if abs(half) > 1e-9 else 1.0), rx)
            if math.isfinite(d) and chord / (t1 - t0) <= s.max_speed and abs(dth) / (t1 - t0) <= s.max_omega:
                c = None
                if scaled:   # the learned scale: move each filter by arc(d, dth)^-1 arc(k_d d, k_th dth)
                    c = _rescaled_arc(d, dth, kd, kt)
                    d, dth, half = kd * d, kt * dth, 0.5 * kt * dth
                vd, vt = self.odometry_scale_var
                qd, qt = (s.systematic ** 2 + vd) * d * d, (s.systematic ** 2 + vt) * dth * dth
                for e, th in zip(ekfs, th0):
                    # G = d(pose)/d(d, dth) at the arc's mid heading (th0: the heading before the move)
                    ca, sa = math.cos(th + half), math.sin(th + half)
                    _move_and_inflate(e, c, (ca, sa, 0.0), qd, (-0.5 * d * sa, 0.5 * d * ca, 1.0), qt)
        return int(jumps)

    def _odom_pose(self, t: float):
        """The odometry's pose at t as a tuple (the prediction's when it computed that one), None when the
        odometry does not cover t."""
        c = self._odom_at
        if c is not None and c[0] == t:
            return c[1]
        if not self.odometry.covers(t, t):
            return None
        p = tuple(self.odometry.pose_at(np.array([t]))[0].tolist())
        self._odom_at = (t, p)
        return p

    def _anchor(self, stamp: float, h: _Hyp) -> tuple:
        """(stamp, pose, var_theta, var_x + var_y, odometry pose) of a posterior, in Python floats."""
        P = h.ekf.cov.tolist()
        return stamp, h.ekf.pose.tolist(), P[2][2], P[0][0] + P[1][1], self._odom_pose(stamp)

    def _learn_scale(self, stamp: float) -> None:
        """Feed the odometry-scale estimator with the posterior of the only hypothesis (module docstring,
        "odometry scale"): the fixes' turn and forward motion since the last anchor against the raw
        odometry's over the same time (scalar maths)."""
        s = self.settings
        h = self.hyps[0] if len(self.hyps) == 1 else None
        if h is None or h.n_used < 2 or self._position_std(h) > s.max_position_std:
            self._scale_anchor = None
            return
        a, self._scale_anchor = self._scale_anchor, self._anchor(stamp, h)
        b_ = self._scale_anchor
        if a is None or not (0.0 < stamp - a[0] <= 1.0) or a[4] is None or b_[4] is None:
            return
        (xa, ya, th_a), (xb, yb, th_b) = a[4], b_[4]
        u_t = th_b - th_a                                   # raw odometry turn (unwrapped)
        u_d = math.cos(th_a) * (xb - xa) + math.sin(th_a) * (yb - ya)
        pa, pb = a[1], b_[1]
        c0, s0 = math.cos(pa[2]), math.sin(pa[2])
        z_t = math.remainder(pb[2] - pa[2], 2 * math.pi)   # the fixes' turn
        z_d = c0 * (pb[0] - pa[0]) + s0 * (pb[1] - pa[1])
        nz, b = s.odometry_noise, s.robot.wheel_base
        slip = (nz.k_left + nz.k_right) * (abs(u_d) + 0.5 * b * abs(u_t))
        v_t = a[2] + b_[2] + slip / b ** 2
        v_d = 0.5 * (a[3] + b_[3]) + 0.25 * slip
        lam = math.exp(-(stamp - a[0]) / s.scale_tau)
        S = self._scale_sums
        kd, kt = self.odometry_scale
        m = s.max_scale_error
        for i, (u, z, v, k) in enumerate(((u_d, z_d, v_d, kd), (u_t, z_t, v_t, kt))):
            S[2 * i] *= lam
            S[2 * i + 1] *= lam
            if (z - k * u) ** 2 <= 25.0 * (v + (m * u) ** 2):   # a gross error (a bad fix) is not fed
                S[2 * i] += u * u / v
                S[2 * i + 1] += u * z / v
        self._apply_scale()

    def _apply_scale(self) -> None:
        """k = (S_uz + 1 / sigma_0^2) / (S_uu + 1 / sigma_0^2), var = 1 / (S_uu + 1 / sigma_0^2): the sums
        with the prior k ~ N(1, sigma_0^2) (sigma_0 = ``scale_prior_sigma``, never forgotten); a k further
        than ``max_scale_error`` from 1 keeps the last estimate."""
        s, S = self.settings, self._scale_sums
        w0 = 1.0 / s.scale_prior_sigma ** 2
        est, var = list(self.odometry_scale), list(self.odometry_scale_var)
        for i in range(2):
            k = (S[2 * i + 1] + w0) / (S[2 * i] + w0)
            if abs(k - 1.0) <= s.max_scale_error:
                est[i], var[i] = k, 1.0 / (S[2 * i] + w0)
        self.odometry_scale, self.odometry_scale_var = tuple(est), tuple(var)

    def _fan(self, scan: Scan):
        """The scan's ray angles and ray times after the stamp (n,), cached for a fan seen before."""
        key = (float(scan.angle_min), float(scan.angle_increment), float(scan.time_increment), scan.n_rays)
        if self._fan_cache is None or self._fan_cache[0] != key:
            k = np.arange(scan.n_rays)
            self._fan_cache = (key, np.ascontiguousarray(scan.angle_min + scan.angle_increment * k),
                               np.ascontiguousarray(scan.time_increment * k))
        return self._fan_cache[1], self._fan_cache[2]

    def _deskew_on_odometry(self, scan: Scan) -> bool:
        """True when :meth:`_ray_poses` takes the scan's ray poses from the odometry."""
        od = self.odometry
        if not (self.deskew and scan.time_increment > 0) or od is None or not od.covers(scan.stamp, scan.stamp):
            return False
        return self._velocity is None or od.covers(scan.stamp, last_ray_time(scan.stamp, scan.time_increment,
                                                                              scan.n_rays))

    def _ray_poses(self, scan: Scan, times) -> Optional[np.ndarray]:
        """Base poses at stamp + times relative to the base at the stamp (n, 3), from the odometry when
        it covers the scan, else from the tracked constant velocity, else None (no deskew)."""
        if not (self.deskew and scan.time_increment > 0):
            return None
        t_end = last_ray_time(scan.stamp, scan.time_increment, scan.n_rays)
        if self.odometry is not None and self.odometry.covers(scan.stamp, scan.stamp):
            if self.odometry.covers(scan.stamp, t_end) or self._velocity is None:
                rel = self.odometry.relative_poses(scan.stamp, scan.stamp + np.asarray(times, float))
                kd, kt = self.odometry_scale
                if kd != 1.0 or kt != 1.0:   # the learned scale, to first order in the sweep's turn
                    rel = rel * np.array([kd, kd * kt, kt])
                return rel
        if self._velocity is not None:
            return _core.constant_velocity_poses(self._velocity[0], self._velocity[1],
                                                 np.ascontiguousarray(times, dtype=float))
        return None

    def _refit(self, scan: Scan, z, rel_rays: np.ndarray, det: Detections, j=None) -> np.ndarray:
        """Detections refitted on their own rays deskewed into the stamp laser frame: rows (k, 5) and ok (k,)
        bool (False: the deskewed run is not a clean single detection, keep the fallback). ``rel_rays`` (n, 3):
        every ray's base pose relative to the base at the stamp (``_ray_poses`` of the scan's ray times);
        ``j``: only that detection (rows (1, 5)). The compiled ``beaconloc::refit_deskewed`` per detection:
        the run's rays deskewed (``deskew_scan_poses``), their angles unwrapped about the first and checked
        monotonic, padded with a no-return ray on each side and detected again (exactly one detection)."""
        first = np.ascontiguousarray(det.first_ray, dtype=np.int32)
        last = np.ascontiguousarray(det.last_ray, dtype=np.int32)
        if j is not None:
            first, last = first[j:j + 1], last[j:j + 1]
        ii = (np.ascontiguousarray(scan.intensities, dtype=np.float64) if scan.intensities.size == scan.n_rays
              else None)  # for an intensity-gated detector
        rows, ok = _core.refit_deskewed(z, ii, float(scan.angle_min), float(scan.angle_increment),
                                        np.ascontiguousarray(rel_rays, dtype=np.float64), self.T_base_laser,
                                        self._core_detector, first, last)
        return rows, ok.astype(bool)

    def detect(self, scan: Scan):
        """Detections of a scan and their observation rows (k, 5) in the laser frame at the stamp.

        Deskew (when on, and the odometry covers the scan or a tracked velocity exists): each detected
        beacon's rays are moved from the laser frame at their own times (stamp + i * time_increment)
        into the laser frame at the stamp (``beaconloc.pipeline.deskew.deskew_scan_poses``) and the circle is
        refitted on them; a run whose deskewed rays do not give one clean detection falls back to moving
        the detection as a whole at its time (``deskew_observations``, covariance carried along).
        Deskewing every ray of the scan before detection would reorder the fan at depth edges (a near
        beacon against a far background shifts by a different angle) and at the seam of a full circle,
        and run segmentation needs the rays in order; runs are found on the raw scan (the motion over a
        beacon's few rays does not split or merge runs), then fitted on deskewed rays.
        The deskewed rows get the odometry's own error over their time offset (module docstring)."""
        # beaconloc.pipeline.detect.detect(scan, ...) with the scan normalised once (the compiled twin of
        # Scan.normalized_ranges) and the fan cached
        z = _core.normalize_ranges(np.ascontiguousarray(scan.ranges, dtype=np.float64), float(scan.range_min),
                                   float(scan.range_max))
        angles, times = self._fan(scan)
        ii = np.ascontiguousarray(scan.intensities, dtype=np.float64) if scan.intensities.size else None
        det = Detections._from_core(_core.detect_beacons(z, angles, ii, times if scan.time_increment else None,
                                                         bool(self.lidar.full_circle), self._core_detector))
        obs = scan_observations(det)
        if not len(obs):
            return det, obs
        if self._fused and self._deskew_on_odometry(scan):
            # the common path in one compiled call (beaconloc::deskew_detections): the same rows as below
            od, (kd, kt) = self.odometry, self.odometry_scale
            st, nz = self.settings, self.settings.odometry_noise
            obs, rel_rays, qt, qth = _core.tracker_deskew(
                z, ii if ii is not None and ii.size == scan.n_rays else None, float(scan.angle_min),
                float(scan.angle_increment), times, od.t, *od.columns(), float(scan.stamp), kd, kt, obs,
                det.time_offset, np.ascontiguousarray(det.first_ray, dtype=np.int32),
                np.ascontiguousarray(det.last_ray, dtype=np.int32), self.T_base_laser, self._core_detector, True,
                st.robot.wheel_base, nz.k_left, nz.k_right, st.systematic)
            self._rel_rays = (scan.stamp, rel_rays)
            self._shared = (scan.stamp, qt, qth)
            return det, obs
        rel = self._ray_poses(scan, det.time_offset)
        if rel is None:
            return det, obs
        obs, _ = _core.deskew_observations(obs, rel, self.T_base_laser)   # (k, 5) and (k, 3): shapes known
        rel_rays = self._ray_poses(scan, times)       # every ray's pose once, not per beacon
        self._rel_rays = (scan.stamp, rel_rays)       # for the scan check of _global (_check_scan)
        if rel_rays is not None:
            rows, ok = self._refit(scan, z, rel_rays, det)
            obs[ok] = rows[ok]
        # The motion between the stamp and a detection's time has the errors of the prediction model:
        # wheel slip (k |d_l|, k |d_r|) and the systematic share s. With var_th = (k_l |d_l| + k_r |d_r|)
        # / b^2 + (s dth)^2 and var_t = (k_l |d_l| + k_r |d_r|) / 4 + (s |t|)^2: var_bearing += var_th +
        # var_t / r^2, var_range += var_t for each detection's own part, and the part all detections of
        # the scan share (a wrong odometry scale moves every deskewed detection the same way) as one
        # pose error delta of the scan, Q_delta = diag(var_t, var_t, var_th) at the detections' mean
        # motion, that :meth:`step` conditions on (module docstring, "deskew error").
        st, nz, b = self.settings, self.settings.odometry_noise, self.settings.robot.wheel_base
        dist = np.hypot(rel[:, 0], rel[:, 1])
        dl, dr = np.abs(dist - 0.5 * b * rel[:, 2]), np.abs(dist + 0.5 * b * rel[:, 2])
        slip = nz.k_left * dl + nz.k_right * dr
        var_th = slip / b ** 2 + (st.systematic * rel[:, 2]) ** 2
        var_t = 0.25 * slip + (st.systematic * dist) ** 2
        r2 = np.maximum(obs[:, 0], 0.05) ** 2
        obs[:, 4] += var_th + var_t / r2
        obs[:, 2] += var_t
        self._shared = (scan.stamp, float(var_t.sum() / var_t.size), float(var_th.sum() / var_th.size))  # np.mean
        return det, obs

    def _global(self, obs: np.ndarray, scan: Scan, prior: Optional[_Hyp] = None) -> list[_Hyp]:
        """Hypotheses of the scan's (deskewed) observations that two kinds of negative information both
        accept: the identification's own (a beacon predicted in clear view but not detected counts
        against a pose) and the scan's (``Localizer.global_hypotheses``: a pose that predicts a beacon
        where the scan sees through is dropped, one hidden behind something closer is not held
        against it). The first alone trusts the map to be free of occluders, the second alone lets a
        cluttered field hide every beacon a wrong pose predicts; none in common: no fix this scan."""
        if len(obs) < 2:
            return []
        by_map = identify_global(obs, self.map, self.T_base_laser, self.identify_config)
        by_scan = self.localizer.global_hypotheses(self._check_scan(scan), obs)
        # a pose that leaves most of the scan's detections unexplained is one the tracking would call
        # contradicted at once (_contradicted): no start for a track either
        hyps = [h for h in by_map
                if not self._contradicted(int(h.n_matched), len(obs))
                and any(math.hypot(h.pose[0] - g.pose[0], h.pose[1] - g.pose[1]) < 0.05
                        and abs(_wrap(h.pose[2] - g.pose[2])) < 0.05 for g in by_scan)]
        floor = np.diag(np.asarray(self.settings.min_cov, float))
        out = [_Hyp(self._new_ekf(h.pose, h.cov * self.noise_scale + floor), n_used=h.n_matched)
               for h in hyps[: self.settings.max_hypotheses]]
        if prior is not None and out:
            P = prior.ekf.cov
            near = []
            for h in out:
                e = h.ekf.pose - prior.ekf.pose
                e[2] = _wrap(e[2])
                try:
                    m = float(e @ np.linalg.solve(P + h.ekf.cov, e))
                except np.linalg.LinAlgError:
                    m = math.inf
                if m < 16.27:   # chi-square 3 dof, 0.1 % tail
                    near.append(h)
            if near:
                out = near
        return out

    @staticmethod
    def _contradicted(paired: int, n: int) -> bool:
        """True when an association of ``paired`` of ``n`` detections leaves most of them (and at least
        three) unexplained: the prediction may be off and the pairs chance matches."""
        return n - paired >= 3 and n - paired > paired

    def _check_scan(self, scan: Scan) -> Scan:
        """The scan as its negative information should see it: each return moved into the laser frame
        at the stamp (the rays' poses of :meth:`detect`) and binned to the nearest ray of the fan, the
        nearest return per ray. A ray that no return lands on keeps its own no-return, or, when it had a
        return, reads as blocked (range_min): never a seen-through place the motion made up. Without ray
        poses (no deskew) the scan itself. The raw scan of a fast robot holds each beacon where the robot
        was when a ray swept it (17 cm apart over a 3.5 m/s fan), so the far beacons a pose predicts
        between the detected ones look seen through and the right pose would be dropped."""
        cached = getattr(self, "_rel_rays", None)
        if cached is None or cached[0] != scan.stamp or cached[1] is None:
            return scan
        z = scan.normalized_ranges()
        angles, _ = self._fan(scan)
        ret = np.isfinite(z)
        r, a = _core.deskew_scan_poses(np.where(ret, z, 0.0), angles, cached[1], self.T_base_laser)
        k = np.rint((np.asarray(a) - scan.angle_min) / scan.angle_increment)
        keep = ret & np.isfinite(k) & (k >= 0) & (k < scan.n_rays)
        landed = np.full(scan.n_rays, np.inf)
        np.minimum.at(landed, k[keep].astype(np.int64), np.asarray(r)[keep])
        out = np.where(np.isfinite(landed), landed, np.where(ret, max(float(scan.range_min), 1e-3), np.inf))
        return Scan(stamp=scan.stamp, ranges=out, angle_min=scan.angle_min, angle_increment=scan.angle_increment,
                    range_min=scan.range_min, range_max=scan.range_max, time_increment=scan.time_increment,
                    scan_time=scan.scan_time)

    def _position_std(self, h: _Hyp) -> float:
        """sqrt of the largest eigenvalue of the 2x2 position covariance (closed form)."""
        c = h.ekf.cov.tolist()
        a, d, b = c[0][0], c[1][1], 0.5 * (c[0][1] + c[1][0])
        lam = 0.5 * (a + d) + math.hypot(0.5 * (a - d), b)
        return math.sqrt(max(lam, 0.0))

    def _n_missed(self, h: _Hyp, seen) -> int:
        """Beacons the hypothesis predicts in clear view (range within [range_min, min(range_max,
        visible_range)], inside the fan) that no detection was used for (negative information)."""
        pr, _ = _core.predict_observations(h.ekf.pose, self.T_base_laser, self.beacons_xy)  # all finite, shaped
        r, b = pr[:, 0], pr[:, 1]
        vis = (r >= self.lidar.range_min + 0.05) & (r <= min(self.lidar.range_max, self.settings.visible_range))
        if not self.lidar.full_circle:
            lo, hi = sorted((self.lidar.angle_min, self.lidar.angle_max))
            vis &= (b >= lo + 0.05) & (b <= hi - 0.05)
        vis[np.asarray(seen, int)] = False
        return int(np.count_nonzero(vis))

    def _n_seen_through(self, h: _Hyp, seen, check: Scan) -> int:
        """Beacons the hypothesis predicts in clear view (as :meth:`_n_missed`), not used, where every ray
        of ``check`` (the deskewed scan, :meth:`_check_scan`) inside the beacon's width (at least three
        rays: a narrower beacon may fall between two) reads no return or a range beyond the beacon's
        centre + 0.1 m: the scan sees through where the hypothesis puts a beacon. A beacon hidden behind
        something closer is not counted."""
        pr, _ = _core.predict_observations(h.ekf.pose, self.T_base_laser, self.beacons_xy)
        r, b = pr[:, 0], pr[:, 1]
        lid = self.lidar
        vis = (r >= lid.range_min + 0.05) & (r <= min(lid.range_max, self.settings.visible_range))
        if not lid.full_circle:
            lo, hi = sorted((lid.angle_min, lid.angle_max))
            vis &= (b >= lo + 0.05) & (b <= hi - 0.05)
        vis[np.asarray(seen, int)] = False
        if not vis.any():
            return 0
        z = check.normalized_ranges()
        radii = self._radii
        inc, n = abs(check.angle_increment), check.n_rays
        count = 0
        for j in np.nonzero(vis)[0]:
            half = math.asin(min(1.0, radii[j] / r[j])) if radii[j] > 0 else 0.0
            w = int(half / inc - 0.5)      # rays 0, +-1, .., +-w fall inside the beacon's width
            if w < 1:                      # under three rays: it may fall between two, no evidence
                continue
            k0 = (b[j] - check.angle_min) / check.angle_increment
            ks = np.arange(int(round(k0)) - w, int(round(k0)) + w + 1)
            ks = np.mod(ks, n) if lid.full_circle else ks[(ks >= 0) & (ks < n)]
            if ks.size == 0:
                continue
            zz = z[ks]
            if np.all(~np.isfinite(zz) | (zz > r[j] + 0.1)):
                count += 1
        return count

    def _inside(self, h: _Hyp) -> bool:
        f = self.map.field
        if f is None:
            return True
        x, y, _ = h.ekf.pose.tolist()
        return bool(f.contains(x, y, margin=self.settings.field_margin))

    # -- one scan --------------------------------------------------------------------------------
    def step(self, scan: Scan) -> TrackRow:
        """Predict to the scan's stamp, detect, associate, update; one output row."""
        stamp = float(scan.stamp)
        if not math.isfinite(stamp):
            raise ValueError(f"scan stamp must be finite, got {scan.stamp!r}")
        if self.t is not None and stamp < self.t:
            raise ValueError(f"scan at {stamp!r} is before the previous one at {self.t!r}: scans must be in order")
        self.localizer._check_scan(scan)    # ray count and fan must match the LiDAR model: ValueError
        s = self.settings
        self._fix_obs = None
        self.last_detections = None
        self._predict(stamp)
        det, obs = self.detect(scan)
        self.last_detections = det
        if s.adapt_noise and len(det):
            self._learn_rays(det)
        if self.noise_scale != 1.0 and len(obs):
            obs = obs.copy()
            obs[:, 2:5] *= self.noise_scale
        events = []
        if not self.hyps:
            self.hyps = self._global(obs, scan)
            if self.hyps:
                events.append("init" if not self._started else "relocalized")
                self._started = True
            return self._row(stamp, events, len(det), fresh=True)
        if not self._started:
            events.append("init")     # the first scan of a tracker started at an initial pose
            self._started = True
        n = len(obs)
        nis_of = {}
        check = None        # the scan as negative information sees it (_check_scan), when needed
        shared = self._shared_q(stamp) if n else None
        view = self._view() if n and self._fused else None
        for h in self.hyps:
            missed = None
            r = None
            if n and self._fused:   # inflate, associate, update, condition, miss count: one compiled call
                r = _core.tracker_step_hypothesis(h.ekf.core, obs, self.beacons_xy, self.T_base_laser, s.gate,
                                                  shared is not None, *(self._shared[1:] if shared is not None
                                                                          else (0.0, 0.0)),
                                                  len(self.hyps) == 1, *view)
            if r is not None and not r[0]:
                _, _, used, used_nis, missed, lm, used_ok, nis_used, seen = r
                if len(self.hyps) == 1:
                    self._fix_obs = (stamp, obs, lm, used_ok)
                h.score += used_nis + s.gate * (n - used)
                nis_of[id(h)] = nis_used
            elif n:
                # r: contradicted in the compiled call, the filter left inflated as _inflate leaves it
                prior = self._inflate(h, shared) if r is None else (None if shared is None else (r[2], r[3], shared))
                a = associate(obs, self.beacons_xy, h.ekf.pose, h.ekf.cov, self.T_base_laser, s.gate)
                if len(self.hyps) == 1 and self._contradicted(int(np.count_nonzero(a.beacon >= 0)), n):
                    # most detections fail the gate: a tracking failure when the scan explains more
                    # elsewhere (module docstring, "contradiction")
                    new = self._global(obs, scan, prior=h)
                    if new and max(g.n_used for g in new) >= int(np.count_nonzero(a.beacon >= 0)) + 2:
                        self.hyps = new
                        events.append("relocalized")
                        return self._row(stamp, events, len(det), fresh=True)
                    if not new:   # nothing in the scan confirms the pairs: coast, no fix this scan
                        h.fails += 1
                        h.n_used = 0
                        return self._row(stamp, events, len(det), unconfirmed=True)
                lm = np.full((n, 2), np.nan)
                ok = a.beacon >= 0
                lm[ok] = self.beacons_xy[a.beacon[ok]]
                res = h.ekf.update(obs, lm, self.T_base_laser, s.gate)
                if len(self.hyps) == 1:   # the scan's own evidence, for a scan-only pose fix (scan_fix)
                    self._fix_obs = (stamp, obs, lm, res.status == 0)
                self._condition(h, prior)
                used = res.n_used
                used_nis = np.where((res.status == 0) & ~np.isnan(res.nis), res.nis, 0.0)   # np.nansum's terms
                h.score += float(used_nis.sum()) + s.gate * (n - used)
                seen = a.beacon[(a.beacon >= 0) & (res.status == 0)]
                nis_of[id(h)] = res.nis[res.status == 0]
            else:
                used = 0
                seen = np.zeros(0, int)
            h.score += s.miss_penalty * (self._n_missed(h, seen) if missed is None else missed)
            if len(self.hyps) > 1:
                if check is None:
                    check = self._check_scan(scan)
                h.score += s.gate * self._n_seen_through(h, seen, check)
            h.n_used = used
            failed = n >= 2 and used < 2 and (n - used) >= 2
            h.fails = h.fails + 1 if failed else 0
        if s.adapt_noise and nis_of:
            self._learn_noise(nis_of.get(id(min(self.hyps, key=lambda h: h.score)), ()))
        # drop, merge, relocalize
        best_score = min(h.score for h in self.hyps)
        keep = [h for h in self.hyps if h.fails < s.fail_scans and self._inside(h)
                and h.score - best_score <= s.drop_margin]
        if len(self.hyps) == 1 and keep and keep[0].fails == 1 and n >= 3:
            # the first failing scan of the only hypothesis: relocalize at once when the scan alone
            # identifies a single pose from >= 3 beacons (strong evidence the robot was moved)
            new = self._global(obs, scan)
            if len(new) == 1 and new[0].n_used >= 3:
                self.hyps = new
                events.append("relocalized")
                return self._row(stamp, events, len(det), fresh=True)
        if not keep:
            new = self._global(obs, scan)
            self.hyps = new
            events.append("relocalized" if new else "lost")
            return self._row(stamp, events, len(det), fresh=True)
        if len(keep) < len(self.hyps):
            events.append("hypothesis_dropped")
        merged: list[_Hyp] = []
        for h in sorted(keep, key=lambda h: h.score):
            if not any(np.hypot(*(h.ekf.pose[:2] - g.ekf.pose[:2])) < 0.05
                       and abs(_wrap(h.ekf.pose[2] - g.ekf.pose[2])) < 0.05 for g in merged):
                merged.append(h)
        if len(merged) < len(keep) and "hypothesis_dropped" not in events:
            events.append("hypothesis_dropped")
        self.hyps = merged
        best = self.hyps[0]
        if self._position_std(best) > s.max_position_std and n >= 2:
            new = self._global(obs, scan, prior=best if len(self.hyps) == 1 else None)
            if new:
                self.hyps = new
                events.append("relocalized")
                return self._row(stamp, events, len(det), fresh=True)
        if s.estimate_scale and self.odometry is not None:
            self._learn_scale(stamp)
        return self._row(stamp, events, len(det))

    def scan_fix(self):
        """The last scan's own pose fix (stamp, pose (3,), cov (3, 3)): its deskewed observations that
        updated the only hypothesis (>= 2), solved alone (Gauss-Newton from the posterior); None when that
        scan did not update a single hypothesis or the solve failed."""
        f = getattr(self, "_fix_obs", None)
        if f is None or not self.hyps or int(np.count_nonzero(f[3])) < 2:
            return None
        obs, lm = f[1][f[3]], f[2][f[3]]
        from beaconloc.pipeline.solvers import solve_pose_batch

        r = solve_pose_batch(obs[None], lm[None], self.T_base_laser, self.hyps[0].ekf.pose[None])
        if not r.ok[0] or not np.all(np.isfinite(r.cov[0])):
            return None
        return f[0], r.pose[0], r.cov[0]

    def _view(self) -> tuple:
        """The clear-view bounds of :meth:`_n_missed` (range_lo, range_hi, full_circle, bearing_lo, bearing_hi)."""
        lid = self.lidar
        lo, hi = sorted((lid.angle_min, lid.angle_max))
        return (lid.range_min + 0.05, min(lid.range_max, self.settings.visible_range), bool(lid.full_circle),
                lo + 0.05, hi - 0.05)

    def _shared_q(self, stamp: float) -> Optional[np.ndarray]:
        """Q_delta (3x3, map frame) of the scan at ``stamp`` (its deskew error shared by all detections), or
        None without deskew."""
        sh = getattr(self, "_shared", None)
        if sh is None or sh[0] != stamp or not (sh[1] > 0 or sh[2] > 0):
            return None
        return np.diag([sh[1], sh[1], sh[2]])

    @staticmethod
    def _inflate(h: _Hyp, Q: Optional[np.ndarray]):
        """Set the hypothesis to the prior of y = x + delta (pose P + Q_delta) for association and update;
        returns (x, P, Q) to condition on afterwards, or None."""
        if Q is None:
            return None
        x, P = h.ekf.pose, h.ekf.cov      # fresh arrays from the compiled filter (no copy needed)
        h.ekf.reset(x, P + Q)
        return x, P, Q

    @staticmethod
    def _condition(h: _Hyp, prior) -> None:
        """The posterior of x from the updated y (module docstring, "deskew error"): with A = P (P + Q)^-1,
        x+ = x + A (y+ - x), P+ = P - A P + A P_y A^T (exact for the linear-Gaussian y = x + delta)."""
        if prior is None:
            return
        x, P, Q = prior
        y, Py = h.ekf.pose, h.ekf.cov
        try:
            A = np.linalg.solve(P + Q, P).T      # P (P + Q)^-1, both symmetric
        except np.linalg.LinAlgError:
            return
        e = y - x
        e[2] = _wrap(e[2])
        xp = x + A @ e
        xp[2] = _wrap(xp[2])
        Pp = P - A @ P + A @ Py @ A.T
        h.ekf.reset(xp, 0.5 * (Pp + Pp.T))

    def _lambda_rays(self) -> float:
        """lambda_r of the module docstring from the ring of the last scans' ray chi-squares."""
        m = min(self._n_rays, self._rays.shape[0])
        chi2, dof = self._rays[:m].sum(axis=0).tolist() if m else (0.0, 0.0)
        return chi2 / dof if dof > 0 and chi2 > chi2_quantile(0.95, dof) else 1.0

    def _learn_rays(self, det: Detections) -> None:
        """Add a scan's circle-fit chi-squares to the ring and raise lambda to lambda_r."""
        chi2 = dof = 0.0
        good = False
        for n_pts, rms in zip(np.asarray(det.n_points, float).tolist(), np.asarray(det.rms_residual, float).tolist()):
            k = max(n_pts - 2.0, 0.0)
            if math.isfinite(rms) and k > 0:
                chi2, dof, good = chi2 + rms ** 2 * k, dof + k, True
        if not good:
            return
        self._rays[self._n_rays % self._rays.shape[0]] = (chi2, dof)
        self._n_rays += 1
        self.noise_scale = max(self._lambda_rays(), 1.0)

    def _learn_noise(self, nis) -> None:
        """Add the best hypothesis's used NIS values to lambda_S's window and re-estimate lambda_S (module
        docstring)."""
        w = self._q.size
        for v in (nis.tolist() if isinstance(nis, np.ndarray) else nis):
            if math.isfinite(v):
                self._q[self._n_q % w] = 0.5 * v
                self._n_q += 1
        m = min(self._n_q, w)
        if m < 10:
            return
        q_bar = sum(self._q[:m].tolist()) / m / self._c_gate     # np.mean, on floats
        self.cov_scale = max(q_bar if 2 * m * q_bar > chi2_quantile(0.95, 2 * m) else 1.0, 1.0)

    def _row(self, stamp, events, n_det, fresh=False, unconfirmed=False) -> TrackRow:
        ev = ";".join(dict.fromkeys(events))
        if unconfirmed or (fresh and len(self.hyps) != 1):
            self._scale_anchor = None     # no pose to learn the odometry scale from
        elif fresh:                       # a new pose: the next increment starts from it, not across the jump
            h = self.hyps[0]
            self._scale_anchor = self._anchor(stamp, h) if self.odometry is not None else None
        if not self.hyps:
            return TrackRow(stamp, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, 0, "no_fix", 0, ev,
                            n_detections=n_det)
        if fresh:
            for h in self.hyps:
                h.score = 0.0
        best = min(self.hyps, key=lambda h: h.score)
        p, c = best.ekf.pose, best.ekf.cov * self.cov_scale
        nh = len(self.hyps)
        status = "ok" if nh == 1 else "ambiguous"
        if self._position_std(best) > self.settings.max_position_std or unconfirmed:
            status = "no_fix"
        if status == "ok" and not fresh:
            if self._last_ok is not None and stamp - self._last_ok[0] > 1e-6:
                dt = stamp - self._last_ok[0]
                rel = _relative(self._last_ok[1], p)
                rx, ry, rt = rel.tolist()
                v = (math.copysign(math.hypot(rx, ry), rx) / dt, ((rt + math.pi) % (2 * math.pi) - math.pi) / dt)
                if self._velocity is not None:
                    # exponential smoothing over velocity_tau: the difference of two noisy poses is a noisy
                    # velocity, and it deskews the next scan, whose pose gives the next difference: unsmoothed,
                    # that loop amplifies the noise into an oscillation (v and omega alternating scan by scan)
                    a = 1.0 - math.exp(-dt / self.settings.velocity_tau)
                    v = (self._velocity[0] + a * (v[0] - self._velocity[0]),
                         self._velocity[1] + a * (v[1] - self._velocity[1]))
                self._velocity = v
            self._last_ok = (stamp, p.copy())
        else:
            self._last_ok, self._velocity = None, None
        if status == "no_fix":
            return TrackRow(stamp, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, best.n_used,
                            "no_fix", nh, ev, cov=c, n_detections=n_det, noise_scale=self.noise_scale,
                            cov_scale=self.cov_scale)
        (px, py, pt), cl = p.tolist(), c.tolist()
        return TrackRow(stamp, px, py, pt, cl[0][0], cl[1][1], cl[2][2], int(best.n_used), status, nh, ev, cov=c, n_detections=n_det, noise_scale=self.noise_scale,
                        cov_scale=self.cov_scale)

    @property
    def best(self):
        """(pose, cov) of the best hypothesis, or None."""
        if not self.hyps:
            return None
        h = min(self.hyps, key=lambda h: h.score)
        return h.ekf.pose, h.ekf.cov


def track_recording(scans: Iterable[Scan], odometry, map: Map, lidar: LidarModel,
                    settings: Optional[TrackerSettings] = None, initial_pose=None) -> Iterator[TrackRow]:
    """Track a sequence of scans (one :class:`TrackRow` per scan, in input order).

    ``odometry``: (M, 6) [stamp, x, y, theta, v, omega] (``Recording.odometry()``), (M, 3) [stamp, v, omega]
    (odometry CSV) or None. ``lidar``: the LidarModel whose mounting (T_base_laser), fan and noise
    apply to the scans. Write rows with ``formats.PosesWriter(path, extra_columns=TRACK_EXTRA_COLUMNS)``
    and ``writer.write(**row.as_poses_kwargs())``."""
    tr = Tracker(map, lidar, settings, odometry=odometry, initial_pose=initial_pose)
    for scan in scans:
        yield tr.step(scan)
