"""Pose-graph least squares over a stretch of epochs: poses linked by velocity odometry, beacon ranges
(and bearings) as robust factors. The range-only tracker's start-up and recovery
(``observations.ObservationTracker``) and the UWB evaluation's oracle use it.

Symbols
    X_k = (t_k, theta_k)     robot base pose at epoch k (k = 0..K-1) in the map frame
    u_k, C_k                 odometry increment from epoch k to k+1 in the frame of X_k (``increments``)
                             and its 3x3 covariance under the motion noise model (``MotionNoise``)
    odometry factor          e_k = [R(theta_k)^T (t_{k+1} - t_k) - u_k,xy ; wrap(theta_{k+1} - theta_k - u_k,theta)],
                             cost e_k^T (mu C_k)^-1 e_k  (mu: odometry noise scale, default 1)
    range factor             e_i = r_i - |b_i - t_k(i)|, standard deviation s_i = sqrt(lam) sigma_i
    bearing factor           e_i = wrap(phi_i - atan2(b_i - t_k(i)) + theta_k(i)), s_i as above
    mixture (``RangeMixture``) each range is LOS with e_i ~ N(0, s_i^2), NLOS with e_i = beta + N(0, s_i^2),
                             beta ~ U(0, nlos_max) (biased long), or a gross outlier (uniform over
                             +-outlier_span); a bearing is LOS or an outlier. The weight w_i of a factor is
                             its posterior LOS probability; Gauss-Newton on the weighted least squares with
                             weights re-computed each iteration is EM on this mixture (IRLS).
    cost                     the negative log-likelihood of the mixture plus the odometry factors' halves

The normal equations are block-tridiagonal (3x3 blocks: odometry links only neighbours), solved by
block elimination in O(K); the last pose's marginal covariance is the inverse of the last block after the
forward pass. No dependency beyond numpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["MotionNoise", "RangeMixture", "increments", "WindowResult", "solve_window", "initial_guesses",
           "mixture_weights"]

_SQRT2PI = math.sqrt(2 * math.pi)


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


@dataclass(frozen=True)
class MotionNoise:
    """Noise of velocity odometry (v, omega) held for dt, travelled distance d = |v| dt, turn a = |omega| dt:
    var(d) = sigma_v^2 dt + k_d d,  var(dtheta) = sigma_omega^2 dt + k_theta_d d + k_theta_a a.
    sigma_v (m/sqrt s), sigma_omega (rad/sqrt s), k_d (m^2 per m), k_theta_d (rad^2 per m: a small wheel
    base makes it large), k_theta_a (rad^2 per rad turned)."""

    sigma_v: float = 0.02
    sigma_omega: float = 0.02
    k_d: float = 0.0
    k_theta_d: float = 0.0
    k_theta_a: float = 0.0

    def __post_init__(self):
        for name in ("sigma_v", "sigma_omega", "k_d", "k_theta_d", "k_theta_a"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"MotionNoise.{name} must be a finite number >= 0, got {v!r}")

    def sigmas(self, v: float, omega: float, dt: float) -> tuple[float, float]:
        """Equivalent (sigma_v, sigma_omega) of one step for ``Ekf.predict_velocity`` (var = sigma^2 dt)."""
        if dt <= 0:
            return self.sigma_v, self.sigma_omega
        d = abs(v) * dt
        vd = self.sigma_v ** 2 * dt + self.k_d * d
        va = self.sigma_omega ** 2 * dt + self.k_theta_d * d + self.k_theta_a * abs(omega) * dt
        return math.sqrt(vd / dt), math.sqrt(va / dt)


@dataclass(frozen=True)
class RangeMixture:
    """p_nlos, p_outlier: prior shares of NLOS ranges and of gross outliers; nlos_max (m): largest NLOS
    bias; outlier_span (m or rad): half-width of the outliers' uniform density."""

    p_nlos: float = 0.15
    p_outlier: float = 0.01
    nlos_max: float = 2.5
    outlier_span: float = 5.0


def _erf(x):
    """erf, vectorised (Abramowitz & Stegun 7.1.26, absolute error < 1.5e-7)."""
    x = np.asarray(x, float)
    a = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    y = 1.0 - (((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592) * t \
        * np.exp(-a * a)
    return np.sign(x) * y


def mixture_weights(e, s, is_range, mix: RangeMixture = RangeMixture(), p_nlos=None):
    """Posterior LOS probability w (n,), NLOS probability (n,) and the negative log-likelihood (n,) of
    residuals e = measured - predicted with LOS standard deviations s; ``is_range`` (n,) bool (bearings
    have no NLOS component); ``p_nlos`` (n,) overrides the prior NLOS share per factor."""
    e = np.asarray(e, float)
    s = np.asarray(s, float)
    pn = np.where(is_range, mix.p_nlos if p_nlos is None else p_nlos, 0.0)
    po = mix.p_outlier
    pl = 1.0 - pn - po
    z = e / s
    los = np.exp(-0.5 * z * z) / (_SQRT2PI * s)
    # U(0, B) convolved with N(0, s^2): (Phi((e) / s) - Phi((e - B) / s)) / B
    nl = 0.5 * (_erf(z / math.sqrt(2)) - _erf((e - mix.nlos_max) / (s * math.sqrt(2)))) / mix.nlos_max
    out = 1.0 / (2 * mix.outlier_span)
    tot = pl * los + pn * nl + po * out
    tot = np.maximum(tot, 1e-300)
    return pl * los / tot, pn * nl / tot, -np.log(tot)


def increments(t_odo, v, omega, stamps, noise: MotionNoise = MotionNoise()):
    """Odometry increments between consecutive ``stamps`` (K,): u (K-1, 3) in the frame of the earlier
    pose and covariances C (K-1, 3, 3). Odometry sample j's (v, omega) holds from its stamp to the next
    sample's (before the first: the first)."""
    t_odo = np.asarray(t_odo, float)
    v = np.asarray(v, float)
    omega = np.asarray(omega, float)
    stamps = np.asarray(stamps, float)
    K = stamps.size
    U = np.zeros((max(K - 1, 0), 3))
    C = np.zeros((max(K - 1, 0), 3, 3))
    for k in range(K - 1):
        t0, t1 = stamps[k], stamps[k + 1]
        cuts = t_odo[(t_odo > t0) & (t_odo < t1)]
        edges = np.concatenate([[t0], cuts, [t1]])
        u = np.zeros(3)
        P = np.zeros((3, 3))
        for a, b in zip(edges[:-1], edges[1:]):
            dt = b - a
            if dt <= 0:
                continue
            j = max(int(np.searchsorted(t_odo, a, side="right")) - 1, 0)
            u, P = _step(u, P, v[j], omega[j], dt, noise)
        U[k] = u
        C[k] = P
    return U, C


def _step(u, P, v, w, dt, noise: MotionNoise):
    """One velocity step from relative pose u (3,) with covariance P: the midpoint rule on (d, a)."""
    d = v * dt
    a = w * dt
    c = math.cos(u[2] + a / 2)
    s = math.sin(u[2] + a / 2)
    un = np.array([u[0] + d * c, u[1] + d * s, u[2] + a])
    F = np.array([[1.0, 0.0, -d * s], [0.0, 1.0, d * c], [0.0, 0.0, 1.0]])
    G = np.array([[c, -d * s / 2], [s, d * c / 2], [0.0, 1.0]])
    sv, sw = noise.sigmas(v, w, dt)
    Q = np.diag([sv * sv * dt, sw * sw * dt])
    return un, F @ P @ F.T + G @ Q @ G.T


def _compose(x, u):
    c, s = math.cos(x[2]), math.sin(x[2])
    return np.array([x[0] + c * u[0] - s * u[1], x[1] + s * u[0] + c * u[1], x[2] + u[2]])


@dataclass
class WindowResult:
    """poses (K, 3); cov_last (3, 3): marginal covariance of the last pose; cost: the mixture's negative
    log-likelihood plus half the odometry chi-square; w (n,): LOS weight per measurement factor;
    nlos (n,): NLOS probability; chi2_los: sum of w e^2 / s^2; n_eff: sum of w; odo_chi2: odometry
    factors' chi-square (3 (K-1) expected when mu is right); converged: the last step was small."""

    poses: np.ndarray
    cov_last: np.ndarray
    cost: float
    w: np.ndarray
    nlos: np.ndarray
    chi2_los: float
    n_eff: float
    odo_chi2: float
    converged: bool


def _residuals(X, k_of, lm, z, is_range):
    """Measurement residuals e (n,) and Jacobian rows J (n, 3) w.r.t. the pose X[k_of]."""
    d = lm - X[k_of, :2]
    r = np.hypot(d[:, 0], d[:, 1])
    r = np.maximum(r, 1e-9)
    e = np.where(is_range, z - r, _wrap(z - np.arctan2(d[:, 1], d[:, 0]) + X[k_of, 2]))
    J = np.zeros((len(z), 3))
    # e = z - h: de/dX = -dh/dX
    J[:, 0] = np.where(is_range, d[:, 0] / r, -d[:, 1] / r ** 2)
    J[:, 1] = np.where(is_range, d[:, 1] / r, d[:, 0] / r ** 2)
    J[:, 2] = np.where(is_range, 0.0, 1.0)
    return e, J


def _odo_residuals(X, U):
    """Odometry residuals (K-1, 3) and Jacobians A (w.r.t. X_k), B (w.r.t. X_{k+1}), both (K-1, 3, 3)."""
    th = X[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    dx = X[1:, 0] - X[:-1, 0]
    dy = X[1:, 1] - X[:-1, 1]
    e = np.empty((len(U), 3))
    e[:, 0] = c * dx + s * dy - U[:, 0]
    e[:, 1] = -s * dx + c * dy - U[:, 1]
    e[:, 2] = _wrap(X[1:, 2] - X[:-1, 2] - U[:, 2])
    A = np.zeros((len(U), 3, 3))
    B = np.zeros((len(U), 3, 3))
    A[:, 0, 0], A[:, 0, 1], A[:, 0, 2] = -c, -s, -s * dx + c * dy
    A[:, 1, 0], A[:, 1, 1], A[:, 1, 2] = s, -c, -c * dx - s * dy
    A[:, 2, 2] = -1.0
    B[:, 0, 0], B[:, 0, 1] = c, s
    B[:, 1, 0], B[:, 1, 1] = -s, c
    B[:, 2, 2] = 1.0
    return e, A, B


def _solve_tridiagonal(D, Up, g):
    """Solve the symmetric block-tridiagonal system (diagonal D (K,3,3), upper Up (K-1,3,3), rhs g (K,3));
    returns x (K, 3) and the inverse of the last eliminated block (the last pose's marginal covariance)."""
    K = len(D)
    Dp = np.empty_like(D)
    gp = np.empty_like(g)
    Dp[0] = D[0]
    gp[0] = g[0]
    for k in range(1, K):
        L = np.linalg.solve(Dp[k - 1], Up[k - 1]).T  # Up^T Dp^-1 (Dp symmetric)
        Dp[k] = D[k] - L @ Up[k - 1]
        gp[k] = g[k] - L @ gp[k - 1]
    x = np.empty_like(g)
    x[K - 1] = np.linalg.solve(Dp[K - 1], gp[K - 1])
    for k in range(K - 2, -1, -1):
        x[k] = np.linalg.solve(Dp[k], gp[k] - Up[k] @ x[k + 1])
    return x, np.linalg.inv(Dp[K - 1])


def solve_window(X0, U, C, k_of, lm, z, sigma, is_range, mix: RangeMixture = RangeMixture(), mu: float = 1.0,
                 prior=None, prior_cov=None, robust: bool = True, iterations: int = 15,
                 p_nlos=None) -> WindowResult:
    """Robust Gauss-Newton over K poses from X0 (K, 3): odometry U (K-1, 3), C (K-1, 3, 3) scaled by mu;
    measurements z (n,) of beacons lm (n, 2) at poses k_of (n,), LOS standard deviations sigma (n,),
    ``is_range`` (n,) bool. ``prior``/``prior_cov``: optional Gaussian on X_0. ``robust`` False: plain
    least squares (every weight 1). ``p_nlos``: per-factor prior NLOS share (None: the mixture's)."""
    X = np.array(X0, float)
    K = len(X)
    k_of = np.asarray(k_of, int)
    z = np.asarray(z, float)
    sigma = np.asarray(sigma, float)
    is_range = np.asarray(is_range, bool)
    lm = np.asarray(lm, float)
    W_odo = np.linalg.inv(np.asarray(C, float) * mu + np.eye(3) * 1e-12) if K > 1 else np.zeros((0, 3, 3))
    Wp = None if prior is None else np.linalg.inv(np.asarray(prior_cov, float))
    converged = False
    reg = np.eye(3) * 1e-9
    for it in range(iterations):
        e, J = _residuals(X, k_of, lm, z, is_range)
        if robust:
            w, _, _ = mixture_weights(e, sigma, is_range, mix, p_nlos)
        else:
            w = np.ones_like(e)
        wi = w / sigma ** 2
        D = np.zeros((K, 3, 3)) + reg
        g = np.zeros((K, 3))
        np.add.at(D, k_of, (wi[:, None, None] * J[:, :, None] * J[:, None, :]))
        np.add.at(g, k_of, -(wi * e)[:, None] * J)
        Up = np.zeros((max(K - 1, 0), 3, 3))
        if K > 1:
            eo, A, B = _odo_residuals(X, U)
            AtW = np.transpose(A, (0, 2, 1)) @ W_odo
            BtW = np.transpose(B, (0, 2, 1)) @ W_odo
            D[:-1] += AtW @ A
            D[1:] += BtW @ B
            Up[:] = AtW @ B
            g[:-1] -= (AtW @ eo[:, :, None])[:, :, 0]
            g[1:] -= (BtW @ eo[:, :, None])[:, :, 0]
        if Wp is not None:
            ep = X[0] - prior
            ep[2] = _wrap(ep[2])
            D[0] += Wp
            g[0] -= Wp @ ep
        try:
            dx, _ = _solve_tridiagonal(D, Up, g)
        except np.linalg.LinAlgError:
            break
        step = np.clip(dx, -0.5, 0.5)  # metres / radians: a trust bound for far starts
        X = X + step
        X[:, 2] = _wrap(X[:, 2])
        if np.max(np.abs(dx[:, :2])) < 1e-5 and np.max(np.abs(dx[:, 2])) < 1e-5:
            converged = True
            break
    # final weights, cost and the last pose's covariance at the solution
    e, J = _residuals(X, k_of, lm, z, is_range)
    if robust:
        w, nl, nll = mixture_weights(e, sigma, is_range, mix, p_nlos)
    else:
        w, nl, nll = np.ones_like(e), np.zeros_like(e), 0.5 * (e / sigma) ** 2
    wi = w / sigma ** 2
    D = np.zeros((K, 3, 3)) + reg
    np.add.at(D, k_of, (wi[:, None, None] * J[:, :, None] * J[:, None, :]))
    Up = np.zeros((max(K - 1, 0), 3, 3))
    odo_chi2 = 0.0
    if K > 1:
        eo, A, B = _odo_residuals(X, U)
        AtW = np.transpose(A, (0, 2, 1)) @ W_odo
        BtW = np.transpose(B, (0, 2, 1)) @ W_odo
        D[:-1] += AtW @ A
        D[1:] += BtW @ B
        Up[:] = AtW @ B
        odo_chi2 = float(np.einsum("ki,kij,kj->", eo, W_odo, eo))
    if Wp is not None:
        D[0] += Wp
    try:
        _, cov_last = _solve_tridiagonal(D, Up, np.zeros((K, 3)))
    except np.linalg.LinAlgError:
        cov_last = np.full((3, 3), np.inf)
    cost = float(np.sum(nll) + 0.5 * odo_chi2)
    return WindowResult(X, cov_last, cost, w, nl, float(np.sum(w * (e / sigma) ** 2)), float(np.sum(w)),
                        odo_chi2, converged)


def initial_guesses(U, k_of, lm, z, sigma, is_range, mix: RangeMixture = RangeMixture(), n_headings: int = 24,
                    iterations: int = 6):
    """Rigid-window starts: the window's poses dead-reckoned from the first by odometry, X_k = X_0 + U_0..k-1;
    for each of ``n_headings`` headings theta_0 the first position from linear trilateration over the
    moving anchors b_i - R(theta_0) q_k(i), then robust Gauss-Newton on (t_0, theta_0).
    Returns a list of (cost, X (K, 3)), best first. Only the range factors are used."""
    K = len(U) + 1
    q = np.zeros((K, 3))
    for k in range(K - 1):
        q[k + 1] = _compose(q[k], U[k])
    rr = np.asarray(is_range, bool)
    k_of = np.asarray(k_of, int)[rr]
    lm = np.asarray(lm, float)[rr]
    z = np.asarray(z, float)[rr]
    sigma = np.asarray(sigma, float)[rr]
    out = []
    if z.size < 4:
        return out
    qk = q[k_of]
    for th0 in np.linspace(-math.pi, math.pi, n_headings, endpoint=False):
        x = np.array([0.0, 0.0, th0])
        c, s = math.cos(th0), math.sin(th0)
        a = lm - np.column_stack([c * qk[:, 0] - s * qk[:, 1], s * qk[:, 0] + c * qk[:, 1]])
        # |a - t|^2 = z^2 -> linear after subtracting the mean equation
        aa = np.sum(a * a, axis=1)
        M = -2 * (a - a.mean(axis=0))
        rhs = (z ** 2 - np.mean(z ** 2)) - (aa - aa.mean())
        try:
            t, *_ = np.linalg.lstsq(M, rhs, rcond=None)
        except np.linalg.LinAlgError:
            continue
        x[:2] = t
        for _ in range(iterations):
            c, s = math.cos(x[2]), math.sin(x[2])
            p = np.column_stack([x[0] + c * qk[:, 0] - s * qk[:, 1], x[1] + s * qk[:, 0] + c * qk[:, 1]])
            d = lm - p
            r = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)
            e = z - r
            w, _, _ = mixture_weights(e, sigma, np.ones(z.size, bool), mix)
            # dp/dtheta = [-s qx - c qy, c qx - s qy]
            dpth = np.column_stack([-s * qk[:, 0] - c * qk[:, 1], c * qk[:, 0] - s * qk[:, 1]])
            J = np.column_stack([d[:, 0] / r, d[:, 1] / r, np.sum(d * dpth, axis=1) / r])
            wi = w / sigma ** 2
            H = J.T @ (wi[:, None] * J) + np.eye(3) * 1e-6
            dx = -np.linalg.solve(H, J.T @ (wi * e))
            x = x + np.clip(dx, -0.5, 0.5)
        c, s = math.cos(x[2]), math.sin(x[2])
        X = np.column_stack([x[0] + c * q[:, 0] - s * q[:, 1], x[1] + s * q[:, 0] + c * q[:, 1],
                             _wrap(x[2] + q[:, 2])])
        p = X[k_of, :2]
        e = z - np.hypot(*(lm - p).T)
        _, _, nll = mixture_weights(e, sigma, np.ones(z.size, bool), mix)
        out.append((float(np.sum(nll)), X))
    out.sort(key=lambda t: t[0])
    return out
