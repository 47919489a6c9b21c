"""Single-scan localization: the facade over the compiled pipeline (``beaconloc/pipeline.hpp``).

One scan in, one :class:`Fix` out: the ranges are normalised, beacons detected (known-radius circle
fit, clutter rejected), associated to the map's beacons and the pose T_map_base = (x, y, theta)
solved by weighted Gauss-Newton with its covariance:

- with a prior (``--initial-pose``, or the previous scan's fix in a sequence) the detections are
  associated jointly inside a chi-square gate around the prior;
- otherwise (or when the prior explains fewer than two detections) beacons are identified with no
  prior: ``status`` is ``ok`` when one pose explains the scan best, ``ambiguous`` when several poses
  explain it equally well (a symmetric layout: the row holds the best, ``n_hypotheses`` counts them),
  ``no_fix`` when no pose can be fixed (fewer than two beacons, nothing consistent).

Covariance and its a posteriori variance factor. The compiled side returns the covariance C0 =
(J^T W J)^-1 of the fit on every beacon ray, with the weights W = 1 / sigma_k^2 of the given range noise.
A real sensor is noisier than its datasheet and a real map is mis-measured by millimetres, so C0 alone
is too small; the fix reports ``cov = k * C0`` with the variance factor k >= 1 estimated from the
scan's own residuals at two levels (:func:`variance_factor`):

- rays: chi2_r = sum over the used beacons' circle fits of rms_residual^2 (n_points - 2), with
  dof_r = sum (n_points - 2) (each fit has 2 unknowns); it measures the range noise on the rays;
- beacons: chi2_b = sum_j e_j^T C_j^-1 e_j over the used detections, e_j = (range, bearing) of the
  detected centre minus its prediction from the fixed pose and the map, C_j the centre's covariance
  from its circle fit; dof_b = 2 n - 3 (n beacons, 3 pose unknowns); it measures what the rays cannot:
  map errors and errors shared by a beacon's rays.

Each level is tested first (the global model test): its factor is 1 unless its chi-square exceeds the
chi-square quantile ``1 - alpha`` of its dof, so that on residuals consistent with the model the
covariance is left exactly as the fit gives it. A failed ray test gives k_r = chi2_r / dof_r; a failed
beacon test (of chi2_b / k_r) gives k = k_r (nu0 + chi2_b / k_r) / (nu0 + dof_b): the scan's factor
shrunk towards k_r by a prior worth nu0 = ``prior_dof`` degrees of freedom, since two or three beacons
(dof_b = 1 or 3) estimate a variance poorly. Never below 1: a lucky scan does not shrink the
covariance below what the given noise promises.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Iterable, Iterator, Optional

import numpy as np

from beaconloc import _core
from beaconloc.model.maps import Map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel, RangeNoise
from beaconloc.pipeline.detect import Detections, DetectorConfig
from beaconloc.pipeline.identify import IdentifyConfig

STATUS_NAMES = ("ok", "ambiguous", "no_fix")

#: Significance of the variance factor's global tests (module docstring).
VARIANCE_TEST_ALPHA = 0.05
#: Degrees of freedom of the prior on the beacon-level factor (module docstring: nu0).
VARIANCE_PRIOR_DOF = 3.0

_Z_OF_ALPHA = {0.05: 1.6448536269514722, 0.01: 2.3263478740408408, 0.001: 3.090232306167813}


def chi2_quantile(p: float, dof: float) -> float:
    """Chi-square quantile of ``dof`` degrees of freedom at probability p (Wilson-Hilferty: dof (1 -
    h + z sqrt(h))^3, h = 2 / (9 dof), z the normal quantile of p; within 3 % for dof >= 1)."""
    if not (0.0 < p < 1.0) or not dof > 0:
        raise ValueError(f"chi2_quantile: need 0 < p < 1 and dof > 0, got p={p!r}, dof={dof!r}")
    z = _Z_OF_ALPHA.get(round(1.0 - p, 12))
    if z is None:
        from statistics import NormalDist
        z = NormalDist().inv_cdf(p)
    h = 2.0 / (9.0 * dof)
    t = 1.0 - h + z * math.sqrt(h)
    return dof * t ** 3 if t > 0 else 0.0


def variance_factor(chi2_rays: float, dof_rays: float, chi2_beacons: float, dof_beacons: float,
                    alpha: float = VARIANCE_TEST_ALPHA, prior_dof: float = VARIANCE_PRIOR_DOF) -> float:
    """The a posteriori variance factor k >= 1 of a fix (module docstring): ray level chi2_rays with
    dof_rays, beacon level chi2_beacons with dof_beacons (dof <= 0: that level has no redundancy)."""
    k_r = 1.0
    if dof_rays > 0 and math.isfinite(chi2_rays) and chi2_rays > chi2_quantile(1.0 - alpha, dof_rays):
        k_r = chi2_rays / dof_rays
    k = k_r
    if dof_beacons > 0 and math.isfinite(chi2_beacons):
        t = chi2_beacons / k_r
        if t > chi2_quantile(1.0 - alpha, dof_beacons):
            k = k_r * (prior_dof + t) / (prior_dof + dof_beacons)
    return max(k, 1.0)


def fix_residuals(pose, detections, beacon_of_detection, beacon_xy, beacon_radii, T_base_laser) -> tuple:
    """(chi2_rays, dof_rays, chi2_beacons, dof_beacons) of a fix (module docstring) from its detections
    (:class:`Detections`), their beacon indices (-1: unused) and the map's beacons (M, 2) / radii (M,)."""
    x, y, th = (float(v) for v in pose)
    mx, my, myaw = (float(v) for v in T_base_laser)
    c, s = math.cos(th), math.sin(th)
    ox, oy, phi = x + c * mx - s * my, y + s * mx + c * my, th + myaw
    chi2_r = dof_r = chi2_b = 0.0
    n = 0
    # plain Python floats: a scan has a handful of detections, and numpy's per-element indexing would
    # cost more than the arithmetic
    used = [(d, int(j)) for d, j in enumerate(np.asarray(beacon_of_detection).tolist()) if j >= 0]
    if not used:
        return chi2_r, dof_r, chi2_b, -3
    rng, brg = detections.range.tolist(), detections.bearing.tolist()
    cov = np.asarray(detections.cov).reshape(-1, 4).tolist()
    rms, npts = detections.rms_residual.tolist(), detections.n_points.tolist()
    bxy, brad = beacon_xy.tolist(), np.asarray(beacon_radii).tolist()
    for d, j in used:
        n += 1
        if brad[j] > 0:
            k = max(int(npts[d]) - 2, 0)
            chi2_r += rms[d] ** 2 * k
            dof_r += k
        dx, dy = bxy[j][0] - ox, bxy[j][1] - oy
        er = rng[d] - math.hypot(dx, dy)
        eb = math.remainder(brg[d] - (math.atan2(dy, dx) - phi), 2 * math.pi)
        a, b, _, cc = cov[d]
        det = a * cc - b * b
        if not det > 0:
            return chi2_r, dof_r, math.nan, 0
        chi2_b += (cc * er * er - 2 * b * er * eb + a * eb * eb) / det
    return chi2_r, dof_r, chi2_b, 2 * n - 3
SOURCE_NAMES = ("none", "prior", "global")


@dataclass(frozen=True)
class LocalizerSettings:
    """Tuning of the single-scan localizer (written beside results as the resolved config).

    range_sigma: constant range noise (m) replacing the LiDAR model's (None = the model's).
    min_intensity: > 0 keeps only beacons whose mean return intensity reaches it (retro-reflectors).
    prior_sigma_xy, prior_sigma_theta: 1-sigma uncertainty of an ``--initial-pose`` (m, rad).
    motion_sigma_xy, motion_sigma_theta: uncertainty added to the previous fix per scan when it is
    used as the prior of the next scan with no odometry (m, rad).
    prior_gate_chi2: 2-dof chi-square gate of the association with a prior (13.82 = 99.9 %).
    min_beacons: fewest beacons for a fix (2: range+bearing to two beacons fix the pose).
    max_prior_sigma_theta: in a sequence, a prior whose heading uncertainty grows past this (rad) after
    scans without a fix is dropped: it could no longer tell a symmetric layout's twins apart.
    scale_covariance: report the covariance times its a posteriori variance factor (module docstring);
    False: the fit's covariance from the given range noise alone.
    """

    range_sigma: Optional[float] = None
    min_intensity: float = 0.0
    prior_sigma_xy: float = 0.25
    prior_sigma_theta: float = 0.5
    motion_sigma_xy: float = 0.15
    motion_sigma_theta: float = 0.5
    prior_gate_chi2: float = 13.82
    min_beacons: int = 2
    max_prior_sigma_theta: float = math.pi / 2
    scale_covariance: bool = True

    def __post_init__(self):
        if self.range_sigma is not None and not (math.isfinite(self.range_sigma) and self.range_sigma > 0):
            raise ValueError(f"range_sigma must be a positive number of metres, got {self.range_sigma!r}")
        for name in ("prior_sigma_xy", "prior_sigma_theta", "motion_sigma_xy", "motion_sigma_theta",
                     "prior_gate_chi2", "max_prior_sigma_theta"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        if int(self.min_beacons) < 2:
            raise ValueError("min_beacons must be at least 2")


@dataclass
class Fix:
    """One scan's result: T_map_base ``pose`` (3,) (NaN when no_fix), covariance ``cov`` (3, 3) (already
    times ``variance_factor``), ``status`` ok/ambiguous/no_fix, beacons used, hypotheses counted, and
    what the scan showed."""

    stamp: float
    pose: np.ndarray
    cov: np.ndarray
    status: str
    n_beacons: int
    n_hypotheses: int
    n_detections: int
    source: str
    detections: Optional[Detections] = None
    beacon_of_detection: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    variance_factor: float = 1.0    # k: cov = k * the fit's covariance (module docstring)
    residuals: tuple = (0.0, 0, 0.0, 0)   # (chi2_rays, dof_rays, chi2_beacons, dof_beacons) behind k

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def has_pose(self) -> bool:
        return self.status != "no_fix"


def _positive_definite(c: list) -> bool:
    """The symmetrised 3x3 matrix c (9 floats, row-major) has a Cholesky factor (every pivot > 0)."""
    a00, a01, a02 = c[0], 0.5 * (c[1] + c[3]), 0.5 * (c[2] + c[6])
    a11, a12, a22 = c[4], 0.5 * (c[5] + c[7]), c[8]
    if not a00 > 0:
        return False
    l10, l20 = a01 / a00, a02 / a00
    d1 = a11 - l10 * a01
    if not d1 > 0:
        return False
    l21 = (a12 - l20 * a01) / d1
    return a22 - l20 * a02 - l21 * (a12 - l20 * a01) > 0


def _pose_or_nan(d: dict) -> tuple[np.ndarray, np.ndarray]:
    """The fix's pose (3,) and covariance (3, 3), or NaN for both when there is no fix, a value is not
    finite or the covariance is not positive semi-definite (the compiled side already guarantees it;
    checked again here, the eigenvalues only when the cheap Cholesky test fails)."""
    x, y, th = d["x"], d["y"], d["theta"]
    cov = np.asarray(d["cov"], float).reshape(3, 3)
    c = cov.ravel().tolist()
    if d["status"] == 2 or not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)) \
            or not all(math.isfinite(v) for v in c) \
            or not (_positive_definite(c) or np.linalg.eigvalsh(0.5 * (cov + cov.T)).min() >= 0):
        return np.full(3, np.nan), np.full((3, 3), np.nan)
    return np.array([x, y, th], float), cov


def _check_lidar(lidar: LidarModel) -> None:
    """A ValueError naming the field for a LiDAR model no scan can come from (checked before the
    compiled side divides by the increment or casts NaN to a ray count)."""
    if not isinstance(lidar, LidarModel):
        raise TypeError(f"lidar: expected a beaconloc.model.sensors.LidarModel, got {type(lidar).__name__}")
    if int(lidar.n_rays) != lidar.n_rays or lidar.n_rays < 3:
        raise ValueError(f"lidar {lidar.name!r}: n_rays must be an integer >= 3, got {lidar.n_rays!r}")
    if not (math.isfinite(lidar.angle_min) and math.isfinite(lidar.angle_increment) and lidar.angle_increment != 0):
        raise ValueError(f"lidar {lidar.name!r}: angle_min {lidar.angle_min!r}, angle_increment "
                         f"{lidar.angle_increment!r}: expected finite angles and a non-zero increment")
    if not math.isfinite(lidar.range_min) or not lidar.range_max > lidar.range_min:
        raise ValueError(f"lidar {lidar.name!r}: range_min {lidar.range_min!r}, range_max {lidar.range_max!r}: "
                         "expected a finite range_min below range_max (inf allowed)")
    mount = tuple(lidar.T_base_laser)
    if len(mount) != 3 or not all(math.isfinite(float(v)) for v in mount):
        raise ValueError(f"lidar {lidar.name!r}: T_base_laser must be three finite numbers (x, y, yaw), got {mount!r}")


class Localizer:
    """Single-scan localizer for one map and one LiDAR (its geometry, mounting and noise)."""

    def __init__(self, beacon_map: Map, lidar: LidarModel, settings: LocalizerSettings | None = None,
                 detector: DetectorConfig | None = None, identify: IdentifyConfig | None = None):
        _check_lidar(lidar)
        self.map = beacon_map
        self.settings = settings or LocalizerSettings()
        if self.settings.range_sigma is not None:
            lidar = lidar.with_(noise=RangeNoise(constant=self.settings.range_sigma))
        elif lidar.noise.is_zero:
            lidar = lidar.with_(noise=RangeNoise(constant=0.001))  # noise-free data: weights need a scale
        self.lidar = lidar
        if len(beacon_map.beacons) < 2:
            raise ValueError(f"{beacon_map.source}: a map needs at least 2 beacons to localize")
        radii = np.unique(beacon_map.beacon_radii)
        if radii.size != 1:
            raise ValueError(f"{beacon_map.source}: beacons of several radii ({', '.join(f'{r:g}' for r in radii)}) "
                             "are not supported by the single-scan detector yet")
        self.detector_config = detector or DetectorConfig.for_lidar(lidar, float(radii[0]),
                                                                    min_intensity=self.settings.min_intensity)
        self.identify_config = identify or IdentifyConfig.for_lidar(lidar)
        ident = asdict(self.identify_config)
        fld = ident.pop("field")
        if fld is None and beacon_map.field is not None:
            fld = beacon_map.field.polygon
        if fld is not None and np.asarray(fld).size:
            ident["field"] = np.ascontiguousarray(np.asarray(fld, float))
        mx, my, myaw = (float(v) for v in lidar.T_base_laser)
        geometry = dict(n_rays=lidar.n_rays, angle_min=lidar.angle_min, angle_increment=lidar.angle_increment,
                        range_min=lidar.range_min, range_max=lidar.range_max, mount_x=mx, mount_y=my, mount_yaw=myaw)
        # the core names beacons by index; the map's (text) ids stay here
        beacons = np.column_stack([np.arange(len(beacon_map.beacons)), beacon_map.beacon_xy,
                                   beacon_map.beacon_radii]).astype(float)
        self._beacon_xy = np.asarray(beacon_map.beacon_xy, float)
        self._beacon_radii = np.asarray(beacon_map.beacon_radii, float)
        self._core = _core.ScanLocalizer(geometry, self.detector_config.to_core(), ident,
                                         np.ascontiguousarray(beacons), float(self.settings.prior_gate_chi2),
                                         int(self.settings.min_beacons))

    # -- priors -----------------------------------------------------------------------------------
    def initial_prior_cov(self) -> np.ndarray:
        s = self.settings
        return np.diag([s.prior_sigma_xy ** 2, s.prior_sigma_xy ** 2, s.prior_sigma_theta ** 2])

    def motion_cov(self) -> np.ndarray:
        s = self.settings
        return np.diag([s.motion_sigma_xy ** 2, s.motion_sigma_xy ** 2, s.motion_sigma_theta ** 2])

    # -- one scan ---------------------------------------------------------------------------------
    def _check_scan(self, scan: Scan) -> None:
        if not isinstance(scan, Scan):
            raise TypeError(f"scan: expected a beaconloc.model.scan.Scan, got {type(scan).__name__} "
                            "(for an array of ranges use Scan.from_model(lidar, stamp, ranges) or localize_batch)")
        if scan.n_rays != self.lidar.n_rays:
            raise ValueError(f"scan at {scan.stamp}: {scan.n_rays} rays, the LiDAR model has {self.lidar.n_rays}")
        if abs(scan.angle_min - self.lidar.angle_min) > 1e-6 or \
                abs(scan.angle_increment - self.lidar.angle_increment) > 1e-9:
            raise ValueError(f"scan at {scan.stamp}: angles ({scan.angle_min}, {scan.angle_increment}) differ from "
                             f"the LiDAR model's ({self.lidar.angle_min}, {self.lidar.angle_increment})")

    def localize(self, scan: Scan, prior=None, prior_cov=None) -> Fix:
        """Localize one scan; ``prior`` (3,) T_map_base with ``prior_cov`` (3, 3) (default: the
        initial-pose uncertainty of the settings)."""
        self._check_scan(scan)
        ranges = np.ascontiguousarray(scan.ranges, float)
        inten = None
        if self.detector_config.min_intensity > 0:
            if scan.intensities.size != scan.n_rays:
                raise ValueError(f"scan at {scan.stamp}: intensity gating asked for, but the scan has no intensities")
            inten = np.ascontiguousarray(scan.intensities, float)
        if prior is not None:
            prior = np.asarray(prior, float)
            if prior.size != 3:
                raise ValueError(f"prior: expected 3 values (x, y, theta), got shape {prior.shape}")
            prior = prior.reshape(3)
            if not np.isfinite(prior).all():
                raise ValueError(f"prior pose must be finite, got {prior}")
            prior_cov = self.initial_prior_cov() if prior_cov is None else np.asarray(prior_cov, float)
            if prior_cov.shape != (3, 3):
                raise ValueError(f"prior_cov: expected shape (3, 3), got {prior_cov.shape}")
            if not np.isfinite(prior_cov).all():
                raise ValueError("prior covariance must be finite")
            if not np.allclose(prior_cov, prior_cov.T, rtol=1e-9, atol=1e-12) or not (
                    _positive_definite(prior_cov.ravel().tolist())
                    or np.linalg.eigvalsh(0.5 * (prior_cov + prior_cov.T)).min() >= 0):
                raise ValueError(f"prior covariance must be symmetric positive semi-definite, got {prior_cov.tolist()}")
            prior_cov = np.ascontiguousarray(prior_cov)
        d = self._core.localize(ranges, inten, prior, prior_cov)
        pose, cov = _pose_or_nan(d)
        status = STATUS_NAMES[d["status"]] if np.isfinite(pose).all() else "no_fix"
        det = Detections._from_core(d["detections"])
        assoc = np.asarray(d["beacon_of_detection"], int)
        k, res = 1.0, (0.0, 0, 0.0, 0)
        if status != "no_fix" and self.settings.scale_covariance:
            res = fix_residuals(pose, det, assoc, self._beacon_xy, self._beacon_radii, self.lidar.T_base_laser)
            k = variance_factor(*res)
            if k != 1.0:
                cov = cov * k
        return Fix(stamp=float(scan.stamp), pose=pose, cov=cov, status=status,
                   n_beacons=int(d["n_beacons"]) if status != "no_fix" else 0, n_hypotheses=int(d["n_hypotheses"]),
                   n_detections=int(d["n_detections"]), source=SOURCE_NAMES[d["source"]],
                   detections=det, beacon_of_detection=assoc, variance_factor=k, residuals=res)

    def global_hypotheses(self, scan: Scan, observations) -> list:
        """Global identification of ``observations`` (N, 5) rows [range, bearing, var_range,
        cov_range_bearing, var_bearing] seen in ``scan`` (e.g. its detections after deskew), re-scored
        with the scan's own negative information; :class:`beaconloc.pipeline.identify.Hypothesis` list, best
        first (empty: none). Every hypothesis returned is equally good."""
        from beaconloc.pipeline.identify import Hypothesis

        self._check_scan(scan)
        obs = np.asarray(observations, float)
        if obs.ndim == 1 and obs.size == 5:
            obs = obs[None]
        if obs.ndim != 2 or obs.shape[1] != 5:
            raise ValueError(f"observations: expected shape (N, 5) [range, bearing, var_range, cov_range_bearing, "
                             f"var_bearing], got {obs.shape}")
        if not np.isfinite(obs).all():
            raise ValueError("observations: every value must be finite")
        r, vr, crb, vb = obs[:, 0], obs[:, 2], obs[:, 3], obs[:, 4]
        bad = ~((r > 0) & (vr > 0) & (vb > 0) & (vr * vb - crb * crb > 0))
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"observations[{i}]: need range > 0 and a positive definite (range, bearing) "
                             f"covariance, got {obs[i].tolist()}")
        obs = np.ascontiguousarray(obs)
        ids = self.map.beacon_ids
        out = []
        inten = None
        if scan.intensities.size == scan.n_rays:
            inten = np.ascontiguousarray(scan.intensities, float)
        for h in self._core.global_hypotheses(np.ascontiguousarray(scan.ranges, float), obs, inten):
            b = np.asarray(h["beacon_of_obs"], int)
            out.append(Hypothesis(pose=np.asarray(h["pose"], float), cov=np.asarray(h["cov"], float),
                                  cost=float(h["cost"]), beacon_of_obs=b,
                                  beacon_ids=np.where(b >= 0, ids[np.maximum(b, 0)], ""),
                                  n_matched=int(h["n_matched"]), n_missed=int(h["n_missed"]),
                                  score=float(h["n_matched"] - h["n_missed"])))
        return out

    def localize_batch(self, ranges, intensities=None) -> dict:
        """Many scans (N, n_rays), each with no prior: dict of pose (N,3), cov (N,3,3), status (N,) str,
        n_beacons, n_hypotheses, n_detections."""
        r = np.ascontiguousarray(np.asarray(ranges, float))
        if r.ndim != 2 or r.shape[1] != self.lidar.n_rays:
            raise ValueError(f"ranges: expected shape (N, {self.lidar.n_rays}), got {r.shape}")
        inten = None
        if self.detector_config.min_intensity > 0:
            if intensities is None:
                raise ValueError("intensity gating asked for, but no intensities given")
            inten = np.ascontiguousarray(np.asarray(intensities, float))
        d = self._core.localize_batch(r, inten)
        status = np.asarray(d["status"])
        pose = np.asarray(d["pose"]).copy()
        cov = np.asarray(d["cov"]).copy()
        pose[status == 2] = np.nan
        cov[status == 2] = np.nan
        return dict(pose=pose, cov=cov, status=np.array(STATUS_NAMES)[status], n_beacons=np.asarray(d["n_beacons"]),
                    n_hypotheses=np.asarray(d["n_hypotheses"]), n_detections=np.asarray(d["n_detections"]))

    # -- a sequence -------------------------------------------------------------------------------
    def localize_sequence(self, scans: Iterable[Scan], initial_pose=None, carry_prior: bool = True) -> Iterator[Fix]:
        """Localize scans in order (``localize --tracker prior``); each ``ok`` fix (or the initial pose) is
        the prior of the next scan, its covariance grown by the settings' motion uncertainty for every
        scan since. An ambiguous fix is never used as a prior: the ambiguity stays until a prior resolves
        it. ``carry_prior=False`` (``--tracker none``): every scan on its own, nothing carried from one
        scan to the next (``initial_pose`` must then be None)."""
        if not carry_prior:
            if initial_pose is not None:
                raise ValueError("an initial pose is a prior carried into the sequence: it needs carry_prior=True "
                                 "(--tracker prior or ekf)")
            for scan in scans:
                yield self.localize(scan)
            return
        prior = None if initial_pose is None else np.asarray(initial_pose, float).reshape(3)
        prior_cov = None if prior is None else self.initial_prior_cov()
        for scan in scans:
            fix = self.localize(scan, prior, prior_cov)
            if fix.status == "ok":
                prior, prior_cov = fix.pose, fix.cov + self.motion_cov()
            elif prior is not None:
                prior_cov = prior_cov + self.motion_cov()  # the prior ages with every scan without a fix
                if prior_cov[2, 2] > self.settings.max_prior_sigma_theta ** 2:
                    prior, prior_cov = None, None  # too old to tell a symmetric twin apart: let it go
            yield fix

    def resolved_config(self) -> dict:
        """Everything that shaped the results, for writing beside them."""
        return {"map": self.map.name, "map_source": self.map.source, "beacon_ids": list(self.map.ids),
                "lidar": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.lidar).items()},
                "settings": asdict(self.settings), "detector": self.detector_config.to_dict(),
                "identify": {k: (v.tolist() if isinstance(v, np.ndarray) else v)
                             for k, v in asdict(self.identify_config).items()}}


__all__ = ["Localizer", "LocalizerSettings", "Fix", "STATUS_NAMES", "variance_factor", "fix_residuals",
           "chi2_quantile"]
