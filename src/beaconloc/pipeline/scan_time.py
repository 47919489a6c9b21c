"""When a scan was taken: the offset between a source's scan stamps and its odometry's clock.

The tracker reads a scan's stamp as the time of its first ray (``sensor_msgs/LaserScan``'s convention);
drivers also stamp the last ray or the time of receipt. ``--scan-stamp`` says which:

    first   offset 0 (the convention)
    last    offset = -(n - 1) dt_ray (n rays, dt_ray = ``time_increment``; ``scan_time`` when that is 0)
    auto    offset estimated from the data (:func:`estimate_time_offset`)

Every scan's stamp becomes ``stamp + offset`` before tracking (``jobs/localize.py``).
``learn_scan_offset`` runs ``passes`` tracker passes over the first ``max_scans`` scans, each on the
stamps shifted by the offset found so far, and adds up the offsets. The std is the last pass's: the
sum's error is the last pass's error (a first pass on stamps 0.2 s late is biased, +5.8 ms over
simulated drives, by fixes deskewed with the wrong odometry; the second is not, -0.4 +- 0.3 ms).

Symbols (metres, radians, seconds)
    t_i, z_i, C_i   a scan's stamp, its scan-only pose fix T_map_base (deskewed observations solved
                    alone, ``Tracker.scan_fix``) and the fix's covariance
    o(t)            the odometry's pose T_odom_base at t (interpolated)
    pair (i, j)     j = the first fix at least ``window`` after i (and at most 2 ``window``)
    a (+) b, a (-) b   pose composition; rel(a, b) = a^-1 b (heading wrapped)
    tau             the offset: a fix stamped t_i is the pose at t_i + tau
    r_ij(tau)       rel(z_i, z_j) - K rel(o(t_i + tau), o(t_j + tau)), K = diag(k_d, k_d, k_th): the
                    odometry's distance and turn scale fitted for each tau (weighted least squares with
                    the prior k ~ N(1, 0.1^2))
    W_ij            (J_i C_i J_i^T + J_j C_j J_j^T + Q_ij)^-1; J the Jacobians of rel(z_i, z_j) and
                    Q_ij = diag(w / 4 + (s d)^2, w / 4 + (s d)^2, w / b^2 + (s dth)^2) the odometry's error
                    over the pair as the tracker models it: wheel slip w = k (|d| + b |dth| / 2) (k =
                    ``k_wheel``, the two wheels' k summed; b = ``wheel_base``) and the systematic share s =
                    ``systematic`` (d, dth: the pair's odometry motion)
    J(tau)          sum over pairs of r^T W r; tau = its minimum on a grid of 4 ``step`` over
                    [-``search``, ``search``], then of ``step`` about that, refined by the parabola
                    through the three grid points around it (J is assumed to have one minimum). Pairs
                    with r^T W r > 25 at the first minimum are dropped and the grid searched again
                    about it (a bad fix is not evidence)
    s_jk            the block jackknife's standard error: the pairs cut into K = ``blocks`` runs in time
                    (at most n / 5 for n pairs), tau_k found without run k, s_jk^2 = (K - 1) / K
                    sum (tau_k - mean)^2. The pairs overlap in time and the odometry's errors over
                    overlapping pairs are correlated, so the curvature of J would promise too much (about
                    2x too small a std in simulation); a run of pairs (3 s of a 30 s drive) is nearly
                    independent of the others (neighbouring runs' shares of the error correlate ~0.1)
    std             the reported standard error: s_jk q / z, q = t_{K-1}(0.999) the two-sided 99.9 %
                    quantile of Student's t with K - 1 degrees of freedom, z = 3.29 the normal's: the std
                    of the normal whose 99.9 % interval is the jackknife's t interval (x 1.45 for K = 10).
                    s_jk is itself estimated from K numbers (relative error ~ 1 / sqrt(2 (K - 1)), 24 %
                    for K = 10) and most of the timing information comes from a few runs (the turns), so
                    error / s_jk is t-like: over 200 simulated drives its spread was 1.29 and 3 % had
                    |z| > 3; error / std: 0.89 and 0.5 % (``python -m bench.mc_scan_offset``). More,
                    shorter runs give s_jk more degrees of freedom but miss more of the correlation (the
                    wheel slip's effect on tau reaches beyond a run): no better (K = 20, 30 tried)
A time offset shows where the velocity changes: when the robot keeps a constant speed and turn rate, a
shifted trajectory is the same one moved rigidly, and J(tau) is flat (``std`` says so).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

SCAN_STAMPS = ("first", "last", "auto")


@dataclass(frozen=True)
class TimeOffset:
    """The offset added to every scan stamp (``offset``, s), how it was found (``mode``: first / last /
    auto) and, for auto, its standard error ``std`` (s), the pairs used ``n_pairs``, the fitted
    odometry scale ``scale`` (k_d, k_th) and the fixes it came from ``n_fixes``."""

    mode: str
    offset: float
    std: Optional[float] = None
    n_pairs: int = 0
    n_fixes: int = 0
    scale: Optional[tuple] = None
    reason: Optional[str] = None
    std_jackknife: Optional[float] = None
    blocks: int = 0

    def as_dict(self) -> dict:
        d = {"mode": self.mode, "offset": self.offset}
        if self.mode == "auto":
            d.update(std=self.std, n_pairs=self.n_pairs, n_fixes=self.n_fixes,
                     scale=None if self.scale is None else [float(v) for v in self.scale],
                     std_jackknife=self.std_jackknife, blocks=self.blocks)
            if self.reason:
                d["reason"] = self.reason
        return d

    def describe(self) -> str:
        """e.g. ``scan stamp auto: offset -124.1 ms (+- 4.0 ms, 190 pairs)``."""
        if self.mode != "auto":
            return f"scan stamp {self.mode}: offset {1e3 * self.offset:.1f} ms"
        if self.reason:
            return f"scan stamp auto: offset 0 ({self.reason})"
        return (f"scan stamp auto: offset {1e3 * self.offset:.1f} ms (+- {1e3 * self.std:.1f} ms, "
                f"{self.n_pairs} pairs)")


def last_ray_offset(scan) -> float:
    """-(n - 1) dt_ray of a scan stamped at its last ray (``scan_time`` when ``time_increment`` is 0).
    Raises ValueError when the scan has neither."""
    return sweep_offset(scan.n_rays, scan.time_increment, scan.scan_time)


def sweep_offset(n_rays: int, time_increment: float, scan_time: float) -> float:
    """:func:`last_ray_offset` of a scan given by its ray count and LaserScan's two timing fields."""
    if time_increment > 0:
        return -float(time_increment) * (n_rays - 1)
    if scan_time > 0 and n_rays > 0:
        return -float(scan_time) * (n_rays - 1) / n_rays
    raise ValueError("--scan-stamp last: the scans have neither time_increment nor scan_time")


def _t_coverage(x: float, nu: int) -> float:
    """P(|T| < x) for Student's T with ``nu`` >= 1 (integer) degrees of freedom (the closed forms in
    theta = atan(x / sqrt(nu)): odd nu (2 / pi)(theta + sin theta sum), even nu sin theta sum)."""
    th = math.atan2(x, math.sqrt(nu))
    c2, term, acc = math.cos(th) ** 2, 1.0, 0.0
    if nu % 2:
        if nu > 1:
            term = math.cos(th)
            acc = term
            for k in range(3, nu - 1, 2):
                term *= c2 * (k - 1) / k
                acc += term
        return 2.0 / math.pi * (th + math.sin(th) * acc)
    acc = 1.0
    for k in range(2, nu - 1, 2):
        term *= c2 * (k - 1) / k
        acc += term
    return math.sin(th) * acc


def t_quantile(coverage: float, nu: int) -> float:
    """x with P(|T| < x) = ``coverage`` for Student's T with ``nu`` degrees of freedom (bisection)."""
    lo, hi = 0.0, 1.0
    while _t_coverage(hi, nu) < coverage:
        lo, hi = hi, 2.0 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _t_coverage(mid, nu) < coverage else (lo, mid)
        if hi - lo < 1e-12 * hi:
            break
    return 0.5 * (lo + hi)


Z_999 = 3.2905267314918945   # the normal's two-sided 99.9 % quantile


def _relative(a, b):
    """rel(a, b) = a^-1 b for (..., 3) poses, heading wrapped."""
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    dth = np.remainder(b[..., 2] - a[..., 2] + np.pi, 2 * np.pi) - np.pi
    return np.stack([c * dx + s * dy, -s * dx + c * dy, dth], axis=-1)


def _pairs(t: np.ndarray, window: float) -> tuple:
    """(i, j): j the first fix at least ``window`` after i, at most 2 ``window``."""
    j = np.searchsorted(t, t + window)
    keep = j < t.size
    i, j = np.nonzero(keep)[0], j[keep]
    keep = t[j] - t[i] <= 2 * window
    return i[keep], j[keep]


def estimate_time_offset(stamps, poses, covs, odometry, window: float = 1.0, search: float = 0.5,
                         step: float = 0.005, k_wheel: float = 5e-5, wheel_base: float = 0.5,
                         systematic: float = 0.01, blocks: int = 10, min_pairs: int = 20) -> TimeOffset:
    """tau of the fixes (``stamps`` (N,), ``poses`` (N, 3), ``covs`` (N, 3, 3)) against ``odometry`` (an
    object with ``pose_at(t)`` and ``covers(t0, t1)``, e.g. ``tracker.OdometryTrack``); see the module
    docstring. Fewer than ``min_pairs`` pairs: offset 0 with the reason."""
    t = np.asarray(stamps, float)
    z = np.asarray(poses, float).reshape(-1, 3)
    C = np.asarray(covs, float).reshape(-1, 3, 3)
    order = np.argsort(t, kind="stable")
    t, z, C = t[order], z[order], C[order]
    cov_ok = np.array([odometry.covers(float(tk) - search, float(tk) + search) for tk in t], bool) if t.size else t
    t, z, C = t[cov_ok], z[cov_ok], C[cov_ok]
    i, j = _pairs(t, window)
    if i.size < min_pairs:
        return TimeOffset("auto", 0.0, None, int(i.size), int(t.size), None,
                          f"{i.size} fix pairs {window:g} s apart, fewer than {min_pairs}")
    zr = _relative(z[i], z[j])                               # (P, 3)
    # covariance of rel(z_i, z_j): J_i C_i J_i^T + J_j C_j J_j^T
    c, s = np.cos(z[i, 2]), np.sin(z[i, 2])
    R = np.zeros((i.size, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1], R[:, 2, 2] = c, s, -s, c, 1.0
    Ji = -R
    Ji[:, 0, 2], Ji[:, 1, 2] = zr[:, 1], -zr[:, 0]
    S = Ji @ C[i] @ Ji.transpose(0, 2, 1) + R @ C[j] @ R.transpose(0, 2, 1)
    o0 = _relative(odometry.pose_at(t[i]), odometry.pose_at(t[j]))
    d, dth = np.hypot(o0[:, 0], o0[:, 1]), np.abs(o0[:, 2])
    slip = k_wheel * (d + 0.5 * wheel_base * dth) + 1e-8
    S[:, 0, 0] += 0.25 * slip + (systematic * d) ** 2
    S[:, 1, 1] += 0.25 * slip + (systematic * d) ** 2
    S[:, 2, 2] += slip / wheel_base ** 2 + (systematic * dth) ** 2
    W = np.linalg.inv(S)
    w0 = 1.0 / 0.1 ** 2                                      # the scale prior k ~ N(1, 0.1^2)

    def cost(tau: float, keep):
        o = _relative(odometry.pose_at(t[i] + tau), odometry.pose_at(t[j] + tau))[keep]
        Wk, zk = W[keep], zr[keep]
        A = np.zeros((o.shape[0], 3, 2))
        A[:, 0, 0], A[:, 1, 0], A[:, 2, 1] = o[:, 0], o[:, 1], o[:, 2]
        At = A.transpose(0, 2, 1)
        N = np.einsum("pab,pbc,pcd->ad", At, Wk, A) + w0 * np.eye(2)
        b = np.einsum("pab,pbc,pc->a", At, Wk, zk) + w0
        k = np.linalg.solve(N, b)
        r = zk - A @ k
        chi = np.einsum("pa,pab,pb->p", r, Wk, r)
        return float(chi.sum() + w0 * float(np.sum((k - 1.0) ** 2))), chi, k

    coarse = 4 * step

    def search_min(keep, around=None):
        """The grid minimum of J refined by a parabola: a coarse grid (4 ``step``) over the whole search
        (or 3 coarse steps about ``around``), then ``step`` about the coarse minimum."""
        lo, hi = (-search, search) if around is None else (around - 3 * coarse, around + 3 * coarse)
        for h in (coarse, step):
            grid = np.arange(lo, hi + 0.5 * h, h)
            J = np.array([cost(float(g), keep)[0] for g in grid])
            m = int(np.argmin(J))
            tau = float(grid[m])
            lo, hi = tau - coarse, tau + coarse
        if 0 < m < grid.size - 1:
            den = J[m - 1] - 2 * J[m] + J[m + 1]
            if den > 0:
                tau -= 0.5 * step * (J[m + 1] - J[m - 1]) / den
        return tau

    keep = np.ones(i.size, bool)
    tau = search_min(keep)
    chi = cost(tau, keep)[1]
    if np.count_nonzero(chi <= 25.0) >= min_pairs:
        keep = chi <= 25.0
        tau = search_min(keep, tau)
    k = cost(tau, keep)[2]
    n = int(np.count_nonzero(keep))
    K = max(2, min(int(blocks), n // 5))
    run = np.minimum((np.arange(i.size) * K) // i.size, K - 1)
    taus = np.array([search_min(keep & (run != b), tau) for b in range(K)])
    s_jk = math.sqrt((K - 1) / K * float(np.sum((taus - taus.mean()) ** 2)))
    std = s_jk * t_quantile(0.999, K - 1) / Z_999
    return TimeOffset("auto", float(tau), float(std), n, int(t.size), (float(k[0]), float(k[1])),
                      std_jackknife=float(s_jk), blocks=int(K))


def learn_scan_offset(scans, odometry, map, lidar, settings=None, max_scans: int = 600, passes: int = 2,
                      **kwargs) -> TimeOffset:
    """``--scan-stamp auto``: a tracker run over the first ``max_scans`` scans gives the scan-only fixes
    (``Tracker.scan_fix``), :func:`estimate_time_offset` their offset to ``odometry`` ((M, 6) / (M, 3)
    array); ``passes`` times, each on the scans shifted by the offsets found so far (a tracker fed wrong
    stamps predicts worse and loses fixes; the second pass sees the scans as they will be tracked).
    ``scans``: a sequence, or a callable giving a fresh iterator. No odometry: offset 0 with the reason."""
    from dataclasses import replace

    from beaconloc.pipeline.tracker import OdometryTrack, Tracker

    if odometry is None:
        return TimeOffset("auto", 0.0, None, reason="no odometry to estimate the scan stamps' offset against")
    od = odometry if isinstance(odometry, OdometryTrack) else OdometryTrack(odometry)
    total, res = 0.0, None
    for _ in range(max(1, int(passes))):
        tr = Tracker(map, lidar, settings, odometry=od)
        s = tr.settings
        kw = {"k_wheel": s.odometry_noise.k_left + s.odometry_noise.k_right, "wheel_base": s.robot.wheel_base,
              "systematic": s.systematic, **kwargs}
        fixes = []
        for k, scan in enumerate(scans() if callable(scans) else scans):
            if k >= max_scans:
                break
            row = tr.step(replace(scan, stamp=scan.stamp + total) if total else scan)
            f = tr.scan_fix() if row.status == "ok" else None
            if f is not None:
                fixes.append(f)
        if not fixes:
            return TimeOffset("auto", 0.0, None, reason="no scan gave a fix")
        r = estimate_time_offset([f[0] for f in fixes], [f[1] for f in fixes], [f[2] for f in fixes], od, **kw)
        if r.reason:
            return r if res is None else res
        total += r.offset
        res = replace(r, offset=total)
    return res


__all__ = ["SCAN_STAMPS", "TimeOffset", "last_ray_offset", "sweep_offset", "estimate_time_offset",
           "learn_scan_offset", "t_quantile"]
