"""Accuracy of estimated poses against ground truth: errors, summary table, metrics file, figures.

Symbols. Row ``k`` of POSES has stamp ``s_k``, status, and (for ``ok``/``ambiguous``) the estimate
``T_map_base_hat = (x_k, y_k, theta_k)`` with variances ``var_x, var_y, var_theta``. Ground truth is
a sequence ``(t_j, x_j, y_j, theta_j)`` with strictly increasing ``t_j``.

Matching. Row ``k`` is *matched* when the nearest truth stamp is within ``max_dt`` seconds of
``s_k``. The truth at ``s_k`` is then linearly interpolated between the two truth samples that
bracket ``s_k`` (heading unwrapped along the truth sequence, so the truth must not turn by pi or more
between samples), or is the end sample when ``s_k`` lies just outside the truth's span (no
extrapolation). Unmatched rows are counted and excluded from the errors.

Errors, over matched rows with a pose:
``e_pos = |(x_k, y_k) - (x_true, y_true)|`` (m), ``e_theta = wrap(theta_k - theta_true)`` in
(-pi, pi] (rad); for each, RMSE, mean, median, 95th percentile and max of the absolute value, over
all rows with a pose and separately per status. Consistency: where all three variances are > 0, the
(diagonal) normalised estimation error squared ``NEES = dx^2/var_x + dy^2/var_y + dtheta^2/var_theta``;
a consistent estimator has mean NEES ~ 3 and ~95 % of rows below the chi-square(3) 95 % quantile 7.815.

Alignment (``align="offset"``, ``evaluate --align offset``): when the truth is another unit's pose of
its own reference point (a SICK NAV350 reports its own, not the LaserScan's origin's), the two differ
by one constant transform in the robot frame, T_map_theirs = T_map_ours D with D = T_ours_theirs =
(dx, dy, dtheta). D is the least-squares fit over the matched ``ok`` rows (all matched rows with a pose
when none is ``ok``): dtheta = the circular mean of wrap(theta_true - theta_k), then
(dx, dy) = mean over rows of R(theta_k)^T (p_true - p_k) (the position residual p_k + R(theta_k) d -
p_true is linear in d, and the heading residual does not depend on d, so this is the exact minimiser of
the sum of squared position residuals at that dtheta). Every estimate is then replaced by T_map_ours D,
its variances carried along (var_x += (d x / d theta)^2 var_theta, likewise y), and the errors and
NEES are those of the aligned estimates; the errors before alignment stay in ``before_alignment``.
``align="offset+time"`` (``--align offset+time``) fits a constant time offset tau too: row k is compared
with the truth at s_k + tau (the two units stamp their sweeps differently, e.g. start against end of a
scan); tau minimises the mean squared position residual after the offset fit at that tau, over a grid
of ``TIME_OFFSET_STEP`` within +-``max_time_offset`` and then a golden-section search in the best
cell; ``alignment.time_offset`` reports it.

The reference's own uncertainty (``truth_sigma=(s_xy, s_theta, s_t)``, ``evaluate --truth-sigma``): the
truth is another estimator's output, not the truth. Its covariance, diag(s_xy^2 + (s_t |v|)^2, the
same, s_theta^2 + (s_t |omega|)^2) with (v, omega) the truth track's own speed and turn rate at the
row (finite differences), is added to each row's covariance before the consistency figures: the
difference of two independent estimates has the sum of their covariances. s_t is a timing uncertainty
(s) of the reference: a unit that fixes its pose over a sweep of T s is uncertain by about T / sqrt(12)
in time, centimetres at walking speed while its standing error is millimetres.

The covariance is a promise: over the ``ok`` rows, the share outside their own 99.9 % ellipse, pose (3
dof: ``e^T P^-1 e > 16.27``, e = (dx, dy, dtheta)) and position (2 dof: ``> 13.82``), should be about
0.1 %. P is the full covariance when POSES carries the extra columns ``cov_xy, cov_xtheta, cov_ytheta``
(else its diagonal; ``consistency.covariance`` says which).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

from beaconloc.io.formats import STATUSES, read_poses, read_truth

__all__ = ["ErrorStats", "EvaluationResult", "evaluate", "truth_at", "wrap_angle", "write_figures",
           "write_metrics", "write_errors_csv", "CHI2_3DOF_95", "CHI2_3DOF_999", "CHI2_2DOF_999", "fit_offset",
           "ALIGNMENTS", "fit_time_offset"]

#: ``evaluate(align=...)``: none, one constant offset T_ours_theirs in the robot frame, or that and a
#: constant time offset.
ALIGNMENTS = ("none", "offset", "offset+time")
#: grid step (s) of the time-offset search (then refined within the best cell).
TIME_OFFSET_STEP = 0.005

#: chi-square quantile, 3 degrees of freedom, 95 %.
CHI2_3DOF_95 = 7.814727903251178
#: chi-square quantiles at 99.9 %: 3 dof (pose ellipsoid), 2 dof (position ellipse).
CHI2_3DOF_999 = 16.26623619623813
CHI2_2DOF_999 = 13.815510557964274
COV_COLUMNS = ("cov_xy", "cov_xtheta", "cov_ytheta")


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    a = np.asarray(a, dtype=np.float64)
    w = np.mod(a + np.pi, 2 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


@dataclass
class ErrorStats:
    """Statistics of the absolute value of an error over ``n`` rows (NaN when ``n == 0``)."""

    n: int
    rmse: float
    mean: float
    median: float
    p95: float
    max: float

    @classmethod
    def of(cls, e: np.ndarray) -> "ErrorStats":
        a = np.abs(np.asarray(e, dtype=np.float64))
        a = a[np.isfinite(a)]
        if a.size == 0:
            return cls(0, *(math.nan,) * 5)
        return cls(int(a.size), float(np.sqrt(np.mean(a * a))), float(np.mean(a)), float(np.median(a)),
                   float(np.percentile(a, 95)), float(np.max(a)))


@dataclass
class EvaluationResult:
    """Per-row errors and their summary. Arrays have one entry per POSES row (NaN where the row has no
    pose or no matching truth)."""

    stamp: np.ndarray
    status: np.ndarray
    estimate: np.ndarray          # (N, 3) x, y, theta (NaN for no_fix)
    variance: np.ndarray          # (N, 3) var_x, var_y, var_theta
    truth: np.ndarray             # (N, 3) truth at the row's stamp (NaN when unmatched)
    matched: np.ndarray           # (N,) bool
    position_error: np.ndarray    # (N,) m
    heading_error: np.ndarray     # (N,) rad, signed, wrapped
    nees: np.ndarray              # (N,) diagonal NEES (NaN without variances)
    truth_track: np.ndarray       # (M, 4) the whole truth [stamp, x, y, theta]
    max_dt: float
    alignment: Optional[dict] = None  # align="offset": {dx, dy, dtheta, n, before_alignment: {...}}
    nees_pose: np.ndarray = None      # (N,) e^T P^-1 e, 3 dof (NaN without a covariance)
    nees_position: np.ndarray = None  # (N,) the same on (dx, dy), 2 dof
    full_covariance: bool = False     # P from the cov_* columns (else diagonal)
    truth_sigma: Optional[tuple] = None  # (s_xy, s_theta, s_t) of the reference, added to P (None: none)
    position: ErrorStats = field(init=False)
    heading: ErrorStats = field(init=False)
    by_status: Dict[str, Dict[str, ErrorStats]] = field(init=False)

    def __post_init__(self):
        if self.nees_pose is None:
            self.nees_pose = self.nees.copy()
        if self.nees_position is None:
            self.nees_position = np.full(self.nees.shape, np.nan)
        self.position = ErrorStats.of(self.position_error)
        self.heading = ErrorStats.of(self.heading_error)
        self.by_status = {}
        for st in ("ok", "ambiguous"):
            m = self.status == st
            if np.any(m):
                self.by_status[st] = {"position": ErrorStats.of(self.position_error[m]),
                                      "heading": ErrorStats.of(self.heading_error[m])}

    # -- counts ----------------------------------------------------------------------------------
    @property
    def n_rows(self) -> int:
        return int(self.stamp.size)

    @property
    def n_unmatched(self) -> int:
        return int(np.count_nonzero(~self.matched))

    def status_counts(self) -> Dict[str, int]:
        return {st: int(np.count_nonzero(self.status == st)) for st in STATUSES}

    def status_share(self) -> Dict[str, float]:
        n = max(self.n_rows, 1)
        return {st: c / n for st, c in self.status_counts().items()}

    def nees_summary(self) -> Dict[str, float]:
        v = self.nees[np.isfinite(self.nees)]
        if v.size == 0:
            return {"n": 0, "mean": math.nan, "share_below_chi2_95": math.nan}
        return {"n": int(v.size), "mean": float(np.mean(v)),
                "share_below_chi2_95": float(np.mean(v <= CHI2_3DOF_95))}

    def consistency(self) -> Dict[str, object]:
        """Over the ok rows with a covariance: their number, the share outside their 99.9 % pose
        ellipsoid (3 dof) and position ellipse (2 dof), the mean pose NEES (3 when consistent), and
        which covariance was used (``full`` / ``diagonal``)."""
        ok = self.status == "ok"
        p3, p2 = self.nees_pose[ok], self.nees_position[ok]
        p3, p2 = p3[np.isfinite(p3)], p2[np.isfinite(p2)]
        return {"n_ok": int(p3.size), "covariance": "full" if self.full_covariance else "diagonal",
                "share_outside_999_pose": float(np.mean(p3 > CHI2_3DOF_999)) if p3.size else math.nan,
                "share_outside_999_position": float(np.mean(p2 > CHI2_2DOF_999)) if p2.size else math.nan,
                "mean_nees_pose": float(np.mean(p3)) if p3.size else math.nan,
                "truth_sigma": None if self.truth_sigma is None else list(self.truth_sigma)}

    # -- output ----------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """JSON-ready summary (NaN written as null)."""
        def stats(s: ErrorStats) -> dict:
            return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in s.__dict__.items()}

        nees = {k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in self.nees_summary().items()}
        return {
            "n_rows": self.n_rows, "n_unmatched": self.n_unmatched, "max_dt": self.max_dt,
            "status_counts": self.status_counts(), "status_share": self.status_share(),
            "position_m": stats(self.position), "heading_rad": stats(self.heading),
            "by_status": {st: {"position_m": stats(d["position"]), "heading_rad": stats(d["heading"])}
                          for st, d in self.by_status.items()},
            "nees_diagonal": nees,
            **({"alignment": self.alignment} if self.alignment is not None else {}),
            "consistency": {k: (None if isinstance(v, float) and math.isnan(v) else v)
                            for k, v in self.consistency().items()},
        }

    def format_table(self):
        """A rich Table: position (mm) and heading (deg) errors, status shares, unmatched rows."""
        from rich.table import Table

        t = Table(title="beaconloc evaluate", show_lines=False)
        for col in ("rows", "n", "RMSE", "mean", "median", "p95", "max"):
            t.add_column(col, justify="right" if col != "rows" else "left")

        def add(label: str, s: ErrorStats, scale: float, unit: str) -> None:
            f = (lambda v: "-" if math.isnan(v) else f"{v * scale:.2f}")
            t.add_row(f"{label} [{unit}]", str(s.n), f(s.rmse), f(s.mean), f(s.median), f(s.p95), f(s.max))

        add("position, all with pose", self.position, 1e3, "mm")
        add("heading, all with pose", self.heading, 180 / math.pi, "deg")
        if "ambiguous" in self.by_status:
            for st, d in self.by_status.items():
                add(f"position, {st}", d["position"], 1e3, "mm")
                add(f"heading, {st}", d["heading"], 180 / math.pi, "deg")
        counts, share = self.status_counts(), self.status_share()
        caption = [", ".join(f"{st} {counts[st]} ({100 * share[st]:.1f} %)" for st in STATUSES),
                   f"{self.n_rows} rows, {self.n_unmatched} without truth within {self.max_dt:g} s"]
        nz = self.nees_summary()
        if nz["n"]:
            caption.append(f"NEES (diag., {nz['n']} rows): mean {nz['mean']:.2f} (consistent: 3), "
                           f"{100 * nz['share_below_chi2_95']:.1f} % below chi2(3) 95 % (consistent: 95 %)")
        if self.alignment is not None:
            a = self.alignment
            caption.append(f"aligned: errors after removing the offset T_ours_theirs dx {1e3 * a['dx']:.1f} mm, "
                           f"dy {1e3 * a['dy']:.1f} mm, dtheta {math.degrees(a['dtheta']):.3f} deg "
                           f"(least squares over {a['n']} {a['rows']} rows)"
                           + (f", time offset {1e3 * a['time_offset']:.1f} ms" if "time_offset" in a else ""))
        cz = self.consistency()
        if cz["n_ok"]:
            caption.append(f"ok rows outside their 99.9 % ellipse ({cz['covariance']} covariance, {cz['n_ok']} rows): "
                           f"pose {100 * cz['share_outside_999_pose']:.1f} %, position "
                           f"{100 * cz['share_outside_999_position']:.1f} % (consistent: 0.1 %); "
                           f"mean NEES {cz['mean_nees_pose']:.2f} (3)"
                           + ("" if self.truth_sigma is None else
                              f"; the reference's covariance added (s_xy {1e3 * self.truth_sigma[0]:g} mm, s_theta "
                              f"{self.truth_sigma[1]:g} rad, s_t {self.truth_sigma[2]:g} s)"))
        t.caption = "\n".join(caption)
        return t


def _truth_array(truth) -> np.ndarray:
    if isinstance(truth, (str, Path)):
        truth = read_truth(truth)
    if isinstance(truth, dict):
        a = np.column_stack([np.asarray(truth[c], dtype=np.float64).reshape(-1)
                             for c in ("stamp", "x", "y", "theta")])
    else:
        a = np.asarray(truth, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError(f"truth must be (M, 4) [stamp, x, y, theta], got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("truth must be finite")
    dt = np.diff(a[:, 0])
    if a.shape[0] and np.any(dt == 0):
        k = int(np.argmax(dt == 0))
        raise ValueError(f"truth: stamp {a[k, 0]:.9g} appears twice (rows {k + 1} and {k + 2}); one truth per instant")
    if a.shape[0] and np.any(dt < 0):
        raise ValueError("truth stamps must be strictly increasing")
    return a


def truth_at(truth, stamps, max_dt: float):
    """Truth (x, y, theta) at ``stamps`` and whether each was matched (see the module docstring).
    Returns ``(values (N, 3) with NaN where unmatched, matched (N,) bool)``."""
    a = _truth_array(truth)
    s = np.asarray(stamps, dtype=np.float64).reshape(-1)
    out = np.full((s.size, 3), np.nan)
    if a.shape[0] == 0 or s.size == 0:
        return out, np.zeros(s.size, dtype=bool)
    t = a[:, 0]
    j = np.clip(np.searchsorted(t, s), 1, max(t.size - 1, 1))
    if t.size == 1:
        dt = np.abs(s - t[0])
    else:
        dt = np.minimum(np.abs(s - t[j - 1]), np.abs(s - t[j]))
    matched = np.isfinite(s) & (dt <= max_dt)
    th = np.unwrap(a[:, 3])
    sc = np.clip(s, t[0], t[-1])  # no extrapolation: outside the span, the end sample
    with np.errstate(invalid="ignore"):
        vals = np.column_stack([np.interp(sc, t, a[:, 1]), np.interp(sc, t, a[:, 2]),
                                wrap_angle(np.interp(sc, t, th))])
    out[matched] = vals[matched]
    return out, matched


def fit_offset(estimate, truth) -> np.ndarray:
    """The constant robot-frame offset D = T_ours_theirs = (dx, dy, dtheta) that best maps the estimates
    ``estimate`` (N, 3) T_map_ours onto ``truth`` (N, 3) T_map_theirs (module docstring, Alignment)."""
    e = np.asarray(estimate, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(truth, dtype=np.float64).reshape(-1, 3)
    if e.shape[0] == 0:
        raise ValueError("align offset: no matched rows with a pose to fit the offset on")
    dth = wrap_angle(t[:, 2] - e[:, 2])
    dtheta = float(math.atan2(np.mean(np.sin(dth)), np.mean(np.cos(dth))))
    c, s_ = np.cos(e[:, 2]), np.sin(e[:, 2])
    rx, ry = t[:, 0] - e[:, 0], t[:, 1] - e[:, 1]
    return np.array([np.mean(c * rx + s_ * ry), np.mean(-s_ * rx + c * ry), dtheta])


def _apply_offset(est: np.ndarray, var: np.ndarray, D: np.ndarray):
    """Estimates T_map_ours D and their variances carried to the moved point (module docstring)."""
    c, s_ = np.cos(est[:, 2]), np.sin(est[:, 2])
    out = np.column_stack([est[:, 0] + c * D[0] - s_ * D[1], est[:, 1] + s_ * D[0] + c * D[1],
                           wrap_angle(est[:, 2] + D[2])])
    dxdth, dydth = -s_ * D[0] - c * D[1], c * D[0] - s_ * D[1]
    v = var.copy()
    v[:, 0] = var[:, 0] + dxdth ** 2 * var[:, 2]
    v[:, 1] = var[:, 1] + dydth ** 2 * var[:, 2]
    return out, v


def _offset_cost(est, track, stamp, rows, tau, max_dt) -> float:
    """Mean squared position residual (m^2) of the rows after the offset fit, truth at stamp + tau."""
    tr, m = truth_at(track, stamp + tau, max_dt)
    use = rows & m
    if use.sum() < 3:
        return math.inf
    D = fit_offset(est[use], tr[use])
    al, _ = _apply_offset(est[use], np.zeros((int(use.sum()), 3)), D)
    return float(np.mean(np.sum((al[:, :2] - tr[use, :2]) ** 2, axis=1)))


def fit_time_offset(est, track, stamp, rows, max_dt: float, max_time_offset: float) -> float:
    """tau (s) of ``align="offset+time"`` (module docstring): grid, then golden section in the best cell."""
    grid = np.arange(-max_time_offset, max_time_offset + 0.5 * TIME_OFFSET_STEP, TIME_OFFSET_STEP)
    costs = [_offset_cost(est, track, stamp, rows, float(t), max_dt) for t in grid]
    k = int(np.argmin(costs))
    if not math.isfinite(costs[k]):
        raise ValueError("align offset+time: fewer than 3 matched rows at every time offset")
    a, b = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, grid.size - 1)])
    g = (math.sqrt(5.0) - 1.0) / 2.0
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = _offset_cost(est, track, stamp, rows, c, max_dt), _offset_cost(est, track, stamp, rows, d, max_dt)
    while b - a > 1e-5:
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = _offset_cost(est, track, stamp, rows, c, max_dt)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = _offset_cost(est, track, stamp, rows, d, max_dt)
    t = 0.5 * (a + b)
    return t if _offset_cost(est, track, stamp, rows, t, max_dt) <= costs[k] else float(grid[k])


def _truth_rates(track: np.ndarray, stamps: np.ndarray) -> tuple:
    """|v| (m/s) and |omega| (rad/s) of the truth track at ``stamps`` (central finite differences,
    linearly interpolated; 0 for a track of fewer than two rows)."""
    if track.shape[0] < 2:
        z = np.zeros(stamps.size)
        return z, z
    t = track[:, 0]
    v = np.hypot(np.gradient(track[:, 1], t), np.gradient(track[:, 2], t))
    w = np.abs(np.gradient(np.unwrap(track[:, 3]), t))
    return np.interp(stamps, t, v), np.interp(stamps, t, w)


def _check_truth_sigma(truth_sigma) -> Optional[tuple]:
    if truth_sigma is None:
        return None
    ts = tuple(float(v) for v in truth_sigma)
    if len(ts) != 3 or not all(math.isfinite(v) and v >= 0 for v in ts):
        raise ValueError(f"truth_sigma: expected three finite numbers >= 0 (s_xy m, s_theta rad, s_t s), got {truth_sigma!r}")
    return ts


def evaluate(poses, truth, max_dt: float = 0.05, align: str = "none", truth_sigma=None,
             max_time_offset: float = 0.5) -> EvaluationResult:
    """Compare POSES (a path or the dict of :func:`beaconloc.io.formats.read_poses`) with truth (a path,
    a dict of ``stamp, x, y, theta`` or an (M, 4) array). ``max_dt`` (s): the largest distance from a
    row's stamp to the nearest truth stamp for the row to be matched. ``align``: ``"none"``,
    ``"offset"`` to fit and remove one constant robot-frame offset first, ``"offset+time"`` a constant
    time offset too (within +-``max_time_offset`` s). ``truth_sigma``: (s_xy, s_theta, s_t), the
    reference's own uncertainty, added to each row's covariance (module docstring)."""
    if align not in ALIGNMENTS:
        raise ValueError(f"align: expected one of {', '.join(ALIGNMENTS)}, got {align!r}")
    truth_sigma = _check_truth_sigma(truth_sigma)
    if not (math.isfinite(max_time_offset) and max_time_offset > 0):
        raise ValueError(f"max_time_offset must be a positive number of seconds, got {max_time_offset!r}")
    if not (isinstance(max_dt, (int, float)) and math.isfinite(max_dt) and max_dt >= 0):
        raise ValueError(f"max_dt must be a finite number >= 0, got {max_dt!r}")
    if isinstance(poses, (str, Path)):
        poses = read_poses(poses)
    for c in ("stamp", "x", "y", "theta", "status"):
        if c not in poses:
            raise ValueError(f"poses: missing column {c!r}")
    stamp = np.asarray(poses["stamp"], dtype=np.float64).reshape(-1)
    n = stamp.size
    uniq, first, counts = np.unique(stamp, return_index=True, return_counts=True)
    if np.any(counts > 1):
        k = int(np.argmax(counts > 1))
        rows = np.flatnonzero(stamp == uniq[k])[:3] + 1
        raise ValueError(f"poses: stamp {uniq[k]:.9g} appears {int(counts[k])} times (rows {', '.join(map(str, rows))}); "
                         "each row must be one scan or epoch, so errors could not be matched to the truth")
    status = np.asarray(poses["status"]).astype(str).reshape(-1)
    if status.size != n:
        raise ValueError("poses: status and stamp differ in length")
    bad = ~np.isin(status, STATUSES)
    if np.any(bad):
        raise ValueError(f"poses: unknown status {str(status[bad][0])!r}")
    est = np.column_stack([np.asarray(poses[c], dtype=np.float64).reshape(-1) for c in ("x", "y", "theta")])
    var = np.column_stack([np.asarray(poses.get(c, np.full(n, np.nan)), dtype=np.float64).reshape(-1)
                           for c in ("var_x", "var_y", "var_theta")])
    if est.shape != (n, 3) or var.shape != (n, 3):
        raise ValueError("poses: columns differ in length")
    has_pose = (status != "no_fix") & np.all(np.isfinite(est), axis=1)
    est[status == "no_fix"] = np.nan
    track = _truth_array(truth)
    tau = 0.0
    if align == "offset+time":
        ok_rows = has_pose & (status == "ok")
        tau = fit_time_offset(est, track, stamp, ok_rows if ok_rows.sum() >= 3 else has_pose, max_dt, max_time_offset)
    tr, matched = truth_at(track, stamp + tau, max_dt)
    use = has_pose & matched
    alignment = None
    if align in ("offset", "offset+time"):
        fit_rows = use & (status == "ok")
        rows = "ok"
        if not fit_rows.any():
            fit_rows, rows = use, "matched"
        D = fit_offset(est[fit_rows], tr[fit_rows])
        before = {"position_rmse_m": float(np.sqrt(np.mean(np.sum((est[use, :2] - tr[use, :2]) ** 2, axis=1)))),
                  "heading_rmse_rad": float(np.sqrt(np.mean(wrap_angle(est[use, 2] - tr[use, 2]) ** 2)))}
        est, var = _apply_offset(est, var, D)
        alignment = {"dx": float(D[0]), "dy": float(D[1]), "dtheta": float(D[2]), "n": int(fit_rows.sum()),
                     "rows": rows, "before_alignment": before}
        if align == "offset+time":
            alignment["time_offset"] = float(tau)
    if truth_sigma is not None:
        sv, sw = _truth_rates(track, stamp + tau)
        var = var.copy()
        var[:, 0] += truth_sigma[0] ** 2 + (truth_sigma[2] * sv) ** 2
        var[:, 1] += truth_sigma[0] ** 2 + (truth_sigma[2] * sv) ** 2
        var[:, 2] += truth_sigma[1] ** 2 + (truth_sigma[2] * sw) ** 2
    d = np.full((n, 3), np.nan)
    d[use, :2] = est[use, :2] - tr[use, :2]
    d[use, 2] = wrap_angle(est[use, 2] - tr[use, 2])
    pos_err = np.hypot(d[:, 0], d[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        ok_var = use & np.all(np.isfinite(var) & (var > 0), axis=1)
        nees = np.where(ok_var, np.sum(d * d / np.where(ok_var[:, None], var, 1.0), axis=1), np.nan)
    full = all(c in poses for c in COV_COLUMNS)
    P = np.zeros((n, 3, 3))
    P[:, [0, 1, 2], [0, 1, 2]] = var
    if full:
        for (i, j), c in zip(((0, 1), (0, 2), (1, 2)), COV_COLUMNS):
            P[:, i, j] = P[:, j, i] = np.asarray(poses[c], dtype=np.float64).reshape(-1)
    nees_pose, nees_pos = np.full(n, np.nan), np.full(n, np.nan)
    idx = np.nonzero(ok_var & np.all(np.isfinite(P.reshape(n, 9)), axis=1))[0]
    if idx.size:  # positive definite rows only (a singular one stays NaN)
        idx = idx[np.linalg.eigvalsh(P[idx]).min(axis=1) > 0]
    if idx.size:
        e = d[idx]
        nees_pose[idx] = np.einsum("ki,ki->k", e, np.linalg.solve(P[idx], e[..., None])[..., 0])
        nees_pos[idx] = np.einsum("ki,ki->k", e[:, :2], np.linalg.solve(P[idx, :2, :2], e[:, :2, None])[..., 0])
    return EvaluationResult(stamp=stamp, status=status, estimate=est, variance=var, truth=tr,
                            matched=matched, position_error=pos_err, heading_error=d[:, 2], nees=nees,
                            truth_track=track, max_dt=float(max_dt), alignment=alignment, nees_pose=nees_pose,
                            nees_position=nees_pos, full_covariance=full, truth_sigma=truth_sigma)


def write_metrics(result: EvaluationResult, path) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    return p


def write_errors_csv(result: EvaluationResult, path) -> Path:
    """Per-row errors: ``stamp,status,matched,x_true,y_true,theta_true,position_error,heading_error,nees``."""
    import csv

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    f = lambda v: "" if not math.isfinite(v) else repr(float(v))  # noqa: E731
    with open(p, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["stamp", "status", "matched", "x_true", "y_true", "theta_true", "position_error",
                    "heading_error", "nees"])
        for k in range(result.n_rows):
            w.writerow([f(result.stamp[k]), result.status[k], int(result.matched[k]),
                        *(f(v) for v in result.truth[k]), f(result.position_error[k]),
                        f(result.heading_error[k]), f(result.nees[k])])
    return p


def write_figures(result: EvaluationResult, out_dir) -> List[Path]:
    """``error_over_time.png`` (position error in mm and heading error in deg against time; no_fix
    rows marked along the time axis) and ``trajectory.png`` (truth against estimates, map frame).
    Uses matplotlib's Agg backend; returns the paths written."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.figure import Figure

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    s = result.stamp
    t0 = s[0] if s.size else 0.0
    ok = result.status == "ok"
    amb = result.status == "ambiguous"
    nofix = result.status == "no_fix"

    fig = Figure(figsize=(9, 5.5), layout="constrained")
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    for m, lab, c in ((ok, "ok", "tab:blue"), (amb, "ambiguous", "tab:orange")):
        if np.any(m):
            ax1.plot(s[m] - t0, 1e3 * result.position_error[m], ".", ms=3, color=c, label=lab)
            ax2.plot(s[m] - t0, np.degrees(result.heading_error[m]), ".", ms=3, color=c, label=lab)
    for ax in (ax1, ax2):
        if np.any(nofix):
            ax.plot(s[nofix] - t0, np.zeros(np.count_nonzero(nofix)), "|", color="tab:red", ms=8,
                    label="no_fix")
        ax.grid(True, alpha=0.3)
    ax1.set_ylabel("position error [mm]")
    ax2.set_ylabel("heading error [deg]")
    ax2.set_xlabel(f"time since first row [s] (t0 = {t0:.3f} s)")
    p = result.position
    ax1.set_title(f"RMSE {1e3 * p.rmse:.1f} mm, heading RMSE {math.degrees(result.heading.rmse):.2f} deg"
                  if p.n else "no rows with a pose and truth")
    if np.any(ok | amb | nofix):
        ax1.legend(loc="upper right", fontsize="small")
    paths.append(out / "error_over_time.png")
    fig.savefig(paths[-1], dpi=110)

    fig = Figure(figsize=(7, 6), layout="constrained")
    ax = fig.subplots()
    tr = result.truth_track
    if tr.shape[0]:
        ax.plot(tr[:, 1], tr[:, 2], "-", color="0.3", lw=1.2, label="truth")
    for m, lab, c in ((ok, "estimate (ok)", "tab:blue"), (amb, "estimate (ambiguous)", "tab:orange")):
        if np.any(m):
            ax.plot(result.estimate[m, 0], result.estimate[m, 1], ".", ms=3, color=c, label=lab)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m] (map)")
    ax.set_ylabel("y [m] (map)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    paths.append(out / "trajectory.png")
    fig.savefig(paths[-1], dpi=110)
    return paths
