"""Pose-graph least squares over a stretch of epochs: poses linked by velocity odometry, beacon ranges
(and bearings) as robust factors. The range-only tracker's start-up, recovery and live fixed-lag window
(``observations.ObservationTracker``; ``marginalize_first``) and the UWB evaluation's oracles use it.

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

__all__ = ["MotionNoise", "RangeMixture", "increments", "WindowResult", "solve_window", "marginalize_first",
           "initial_guesses",
           "mixture_weights", "burst_weights", "robust_weights", "marginals", "DriveResult", "smooth_drive"]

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
    sample's (before the first: the first). Vectorised over the epochs (one pass per sub-step)."""
    t_odo = np.asarray(t_odo, float)
    v = np.asarray(v, float)
    omega = np.asarray(omega, float)
    stamps = np.asarray(stamps, float)
    K = stamps.size
    U = np.zeros((max(K - 1, 0), 3))
    C = np.zeros((max(K - 1, 0), 3, 3))
    if K < 2:
        return U, C
    inner = t_odo[(t_odo > stamps[0]) & (t_odo < stamps[-1])]
    edges = np.unique(np.concatenate([stamps, inner]))
    a, b = edges[:-1], edges[1:]
    k = np.clip(np.searchsorted(stamps, a, side="right") - 1, 0, K - 2)
    j = np.maximum(np.searchsorted(t_odo, a, side="right") - 1, 0)
    first = np.searchsorted(k, np.arange(K - 1), side="left")
    rank = np.arange(a.size) - first[k]
    for r in range(int(rank.max()) + 1):
        m = rank == r
        kk = k[m]
        U[kk], C[kk] = _steps(U[kk], C[kk], v[j[m]], omega[j[m]], b[m] - a[m], noise)
    return U, C


def _steps(u, P, v, w, dt, noise: MotionNoise):
    """Velocity steps (m of them) from relative poses u (m, 3) with covariances P (m, 3, 3): the midpoint
    rule on (d, a) = (v dt, w dt), noise var(d), var(a) from ``MotionNoise``."""
    d = v * dt
    a = w * dt
    c = np.cos(u[:, 2] + a / 2)
    s = np.sin(u[:, 2] + a / 2)
    un = np.column_stack([u[:, 0] + d * c, u[:, 1] + d * s, u[:, 2] + a])
    m = len(d)
    F = np.zeros((m, 3, 3))
    F[:, 0, 0] = F[:, 1, 1] = F[:, 2, 2] = 1.0
    F[:, 0, 2] = -d * s
    F[:, 1, 2] = d * c
    G = np.zeros((m, 3, 2))
    G[:, 0, 0], G[:, 0, 1] = c, -d * s / 2
    G[:, 1, 0], G[:, 1, 1] = s, d * c / 2
    G[:, 2, 1] = 1.0
    dist = np.abs(d)
    var_d = noise.sigma_v ** 2 * dt + noise.k_d * dist
    var_a = noise.sigma_omega ** 2 * dt + noise.k_theta_d * dist + noise.k_theta_a * np.abs(a)
    GQG = G[:, :, 0, None] * G[:, None, :, 0] * var_d[:, None, None] + \
        G[:, :, 1, None] * G[:, None, :, 1] * var_a[:, None, None]
    return un, F @ P @ np.transpose(F, (0, 2, 1)) + GQG


def _compose(x, u):
    c, s = math.cos(x[2]), math.sin(x[2])
    return np.array([x[0] + c * u[0] - s * u[1], x[1] + s * u[0] + c * u[1], x[2] + u[2]])


@dataclass
class WindowResult:
    """poses (K, 3); cov_last (3, 3): marginal covariance of the last pose; cost: the mixture's negative
    log-likelihood plus half the odometry chi-square; w (n,): LOS weight per measurement factor;
    nlos (n,): NLOS probability; chi2_los: sum of w e^2 / s^2; n_eff: sum of w; odo_chi2: odometry
    factors' chi-square (3 (K-1) expected when mu is right); converged: the last step was small;
    cov (K, 3, 3): every pose's marginal covariance (``solve_window(all_marginals=True)``, else None)."""

    poses: np.ndarray
    cov_last: np.ndarray
    cost: float
    w: np.ndarray
    nlos: np.ndarray
    chi2_los: float
    n_eff: float
    odo_chi2: float
    converged: bool
    cov: np.ndarray | None = None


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


def _chol_inv(M):
    """N = L^-1 (3x3, lower) for the Cholesky factor L L^T = M of a symmetric positive definite 3x3 block,
    in plain floats (much faster than numpy on one 3x3): M^-1 = N^T N, M^-1 B = N^T (N B).
    LinAlgError when M is not numerically positive definite."""
    (a, b, c), (_, e, f), (_, _, i) = M.tolist()
    try:
        l11 = math.sqrt(a)
        l21, l31 = b / l11, c / l11
        l22 = math.sqrt(e - l21 * l21)
        l32 = (f - l31 * l21) / l22
        l33 = math.sqrt(i - l31 * l31 - l32 * l32)
        m11, m22, m33 = 1.0 / l11, 1.0 / l22, 1.0 / l33
    except (ValueError, ZeroDivisionError):
        raise np.linalg.LinAlgError("block not positive definite") from None
    m21 = -l21 * m11 * m22
    m32 = -l32 * m22 * m33
    m31 = -(l31 * m11 + l32 * m21) * m33
    return np.array([[m11, 0.0, 0.0], [m21, m22, 0.0], [m31, m32, m33]])


def _factor(D, Up):
    """Forward block elimination of the symmetric positive definite block-tridiagonal matrix (diagonal
    D (K, 3, 3), upper Up (K-1, 3, 3)): N (K, 3, 3) with N_k^T N_k = Dp_k^-1 for the eliminated blocks
    Dp_k = D_k - Up_k-1^T Dp_k-1^-1 Up_k-1, and Y (K-1, 3, 3) = N_k Up_k."""
    K = len(D)
    N = np.empty_like(D)
    Y = np.empty((max(K - 1, 0), 3, 3))
    N[0] = _chol_inv(D[0])
    for k in range(1, K):
        Y[k - 1] = N[k - 1] @ Up[k - 1]
        N[k] = _chol_inv(D[k] - Y[k - 1].T @ Y[k - 1])
    return N, Y


def _solve_tridiagonal(D, Up, g):
    """Solve the symmetric positive definite block-tridiagonal system (diagonal D (K,3,3), upper Up
    (K-1,3,3), rhs g (K,3)); returns x (K, 3) and the inverse of the last eliminated block (the last pose's
    marginal covariance)."""
    N, Y = _factor(D, Up)
    return _solve_factored(N, Y, g), N[-1].T @ N[-1]


def _solve_factored(N, Y, g):
    """x (K, 3) solving the system factored by ``_factor`` (N, Y) for the right side g (K, 3)."""
    K = len(N)
    h = np.empty_like(g)  # h_k = N_k gp_k, gp_k = g_k - Up_k-1^T Dp_k-1^-1 gp_k-1
    h[0] = N[0] @ g[0]
    for k in range(1, K):
        h[k] = N[k] @ (g[k] - Y[k - 1].T @ h[k - 1])
    x = np.empty_like(g)
    x[K - 1] = N[K - 1].T @ h[K - 1]
    for k in range(K - 2, -1, -1):
        x[k] = N[k].T @ (h[k] - Y[k] @ x[k + 1])
    return x


def _normal_equations(X, U, W_odo, k_of, lm, z, wi, is_range, Wp=None, prior=None, reg=1e-9, prior_info=None):
    """Gauss-Newton normal equations at X: diagonal blocks D (K, 3, 3), upper blocks Up (K-1, 3, 3),
    gradient side g (K, 3) (the step solves H dx = g), measurement residuals e (n,) and Jacobian rows J
    (n, 3), odometry residuals eo (K-1, 3). ``wi`` (n,): weight / variance of each measurement factor.
    ``Wp``, ``prior``: a Gaussian on X_0 (information, mean); ``prior_info`` = (x0, L, b): a prior on X_0 in
    information form, cost 0.5 d^T L d - b^T d with d = X_0 - x0 (``marginalize_first``; L may be singular)."""
    K = len(X)
    e, J = _residuals(X, k_of, lm, z, is_range)
    D = np.zeros((K, 3, 3)) + np.eye(3) * reg
    g = np.zeros((K, 3))
    np.add.at(D, k_of, (wi[:, None, None] * J[:, :, None] * J[:, None, :]))
    np.add.at(g, k_of, -(wi * e)[:, None] * J)
    Up = np.zeros((max(K - 1, 0), 3, 3))
    eo = np.zeros((max(K - 1, 0), 3))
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
    if prior_info is not None:
        x0, L, b = prior_info
        d = X[0] - x0
        d[2] = _wrap(d[2])
        D[0] += L
        g[0] += b - L @ d
    return D, Up, g, e, J, eo


def robust_weights(e, s, is_range, mix: RangeMixture = RangeMixture(), p_nlos=None, t=None, group=None,
                   burst_s: float = 2.0):
    """LOS weight w, NLOS probability wn and negative log-likelihood nll (n,) of each factor: with ``t`` and
    ``group`` (the factors' stamps and anchors) the ranges by their anchor's burst chain
    (``burst_weights``, NLOS share ``p_nlos`` a scalar or None), else by ``mixture_weights``; bearings by
    ``mixture_weights`` (no NLOS component)."""
    if group is None:
        return mixture_weights(e, s, is_range, mix, p_nlos)
    is_range = np.asarray(is_range, bool)
    w = np.empty(len(e))
    wn = np.zeros(len(e))
    nll = np.empty(len(e))
    r = is_range
    if r.any():
        w[r], wn[r], nll[r] = burst_weights(e[r], s[r], np.asarray(t)[r], np.asarray(group)[r], mix, burst_s, p_nlos)
    if (~r).any():
        w[~r], wn[~r], nll[~r] = mixture_weights(e[~r], s[~r], r[~r], mix)
    return w, wn, nll


def solve_window(X0, U, C, k_of, lm, z, sigma, is_range, mix: RangeMixture = RangeMixture(), mu: float = 1.0,
                 prior=None, prior_cov=None, robust: bool = True, iterations: int = 15,
                 p_nlos=None, t=None, group=None, burst_s: float = 2.0, all_marginals: bool = False,
                 tol: float = 1e-5, prior_info=None, relinearise: bool = True,
                 marginals_from: int = 0) -> WindowResult:
    """Robust Gauss-Newton over K poses from X0 (K, 3): odometry U (K-1, 3), C (K-1, 3, 3) scaled by mu;
    measurements z (n,) of beacons lm (n, 2) at poses k_of (n,), LOS standard deviations sigma (n,),
    ``is_range`` (n,) bool. ``prior``/``prior_cov``: optional Gaussian on X_0. ``robust`` False: plain
    least squares (every weight 1). ``p_nlos``: per-factor prior NLOS share (None: the mixture's).
    ``t``, ``group`` (n,): the factors' stamps and anchors: the ranges are weighted by their anchor's
    NLOS burst chain (``robust_weights``; ``p_nlos`` then a scalar or None). ``all_marginals``: also every
    pose's marginal covariance (``WindowResult.cov``). ``tol``: the step (m, rad) below which it stops.
    ``prior_info``: a prior on X_0 in information form (``marginalize_first``), beside or instead of ``prior``.
    ``relinearise`` False: the weights, cost and covariances returned are those of the last iteration's
    linearisation (before its step; one factorisation fewer: the live window, warm-started each epoch);
    then ``marginals_from``: ``cov`` only for the poses from that index on (NaN before)."""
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
    last = None  # the last iteration's (N, Y, e, w, nl, nll, eo) for relinearise=False
    for it in range(iterations):
        e, _ = _residuals(X, k_of, lm, z, is_range)
        if robust:
            w, nl, nll = robust_weights(e, sigma, is_range, mix, p_nlos, t, group, burst_s)
        else:
            w, nl, nll = np.ones_like(e), np.zeros_like(e), 0.5 * (e / sigma) ** 2
        D, Up, g, _, _, eo = _normal_equations(X, U, W_odo, k_of, lm, z, w / sigma ** 2, is_range, Wp, prior,
                                               prior_info=prior_info)
        try:
            N, Y = _factor(D, Up)
        except np.linalg.LinAlgError:
            break
        dx = _solve_factored(N, Y, g)
        last = (N, Y, e, w, nl, nll, eo)
        step = np.clip(dx, -0.5, 0.5)  # metres / radians: a trust bound for far starts
        X = X + step
        X[:, 2] = _wrap(X[:, 2])
        if np.max(np.abs(dx)) < tol:
            converged = True
            break
    if not relinearise and last is not None:
        N, Y, e, w, nl, nll, eo = last
        odo_chi2 = float(np.einsum("ki,kij,kj->", eo, W_odo, eo)) if K > 1 else 0.0
        cov_all = _marginals_factored(N, Y, marginals_from)[0] if all_marginals else None
        cov_last = cov_all[-1] if all_marginals else N[-1].T @ N[-1]
        cost = float(np.sum(nll) + 0.5 * odo_chi2)
        return WindowResult(X, cov_last, cost, w, nl, float(np.sum(w * (e / sigma) ** 2)), float(np.sum(w)),
                            odo_chi2, converged, cov_all)
    # final weights, cost and the last pose's covariance at the solution
    e, J = _residuals(X, k_of, lm, z, is_range)
    if robust:
        w, nl, nll = robust_weights(e, sigma, is_range, mix, p_nlos, t, group, burst_s)
    else:
        w, nl, nll = np.ones_like(e), np.zeros_like(e), 0.5 * (e / sigma) ** 2
    D, Up, _, _, _, eo = _normal_equations(X, U, W_odo, k_of, lm, z, w / sigma ** 2, is_range, Wp, prior,
                                          prior_info=prior_info)
    odo_chi2 = float(np.einsum("ki,kij,kj->", eo, W_odo, eo)) if K > 1 else 0.0
    cov_all = None
    try:
        if all_marginals:
            cov_all, _ = marginals(D, Up)
            cov_last = cov_all[-1]
        else:
            _, cov_last = _solve_tridiagonal(D, Up, np.zeros((K, 3)))
    except np.linalg.LinAlgError:
        cov_last = np.full((3, 3), np.inf)
        cov_all = None if cov_all is None else np.full((K, 3, 3), np.inf)
    cost = float(np.sum(nll) + 0.5 * odo_chi2)
    return WindowResult(X, cov_last, cost, w, nl, float(np.sum(w * (e / sigma) ** 2)), float(np.sum(w)),
                        odo_chi2, converged, cov_all)


def marginalize_first(X, u0, C0, lm, z, sigma, is_range, w, mu: float = 1.0, prior_info=None):
    """Fixed-lag marginalisation: the prior on pose X[1] that replaces pose X[0] (X: (2, 3), the current
    estimates), its measurement factors (beacons lm (n, 2), values z (n,), LOS standard deviations sigma
    (n,), ``is_range`` (n,), LOS weights w (n,) kept from the last solve), the odometry factor u0 (3,) with
    covariance mu C0 (3, 3) from X[0] to X[1], and X[0]'s own prior ``prior_info`` (information form, as
    returned here; None: none). Linearised at X: the quadratic cost in (X_0, X_1) with blocks D_00, D_01,
    D_11 and gradient side g (``_normal_equations``), X_0 eliminated: information L = D_11 - D_01^T D_00^-1
    D_01, side b = g_1 - D_01^T D_00^-1 g_0. Returns (X[1], L (3, 3), b (3,)): the cost 0.5 d^T L d - b^T d
    in d = X_1 - X[1] (L is singular while the dropped factors do not fix X_1: one range fixes one
    direction). LinAlgError when D_00 is singular."""
    X = np.asarray(X, float)[:2]
    n = len(z)
    W_odo = np.linalg.inv(np.asarray(C0, float)[None] * mu + np.eye(3) * 1e-12)
    sig = np.asarray(sigma, float)
    D, Up, g, *_ = _normal_equations(X, np.asarray(u0, float)[None], W_odo, np.zeros(n, int),
                                     np.asarray(lm, float).reshape(-1, 2), np.asarray(z, float),
                                     np.asarray(w, float) / sig ** 2, np.asarray(is_range, bool), reg=0.0,
                                     prior_info=prior_info)
    A = np.linalg.solve(D[0], np.column_stack([Up[0], g[0]]))
    L = D[1] - Up[0].T @ A[:, :3]
    b = g[1] - Up[0].T @ A[:, 3]
    return X[1].copy(), 0.5 * (L + L.T), b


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


def marginals(D, Up):
    """Per-pose marginal covariances of the block-tridiagonal information matrix (diagonal D (K, 3, 3),
    upper Up (K-1, 3, 3)): S (K, 3, 3) with S_k = cov(X_k) and Cx (K-1, 3, 3) with Cx_k = cov(X_k, X_k+1).
    Forward elimination Dp_k = D_k - Up_k-1^T Dp_k-1^-1 Up_k-1, then backward S_K-1 = Dp_K-1^-1,
    G_k = Dp_k^-1 Up_k, Cx_k = -G_k S_k+1, S_k = Dp_k^-1 + G_k S_k+1 G_k^T. O(K)."""
    return _marginals_factored(*_factor(D, Up))


def _marginals_factored(N, Y, start: int = 0):
    """``marginals`` of the matrix factored by ``_factor`` (N, Y); with ``start`` only S_k for k >= start
    (the backward pass stops there; the rest NaN)."""
    K = len(N)
    S = np.full_like(N, np.nan)
    Cx = np.empty((max(K - 1, 0), 3, 3))
    S[K - 1] = N[K - 1].T @ N[K - 1]
    for k in range(K - 2, max(int(start), 0) - 1, -1):
        G = N[k].T @ Y[k]
        Cx[k] = -G @ S[k + 1]
        S[k] = N[k].T @ N[k] + G @ S[k + 1] @ G.T
    S = 0.5 * (S + np.transpose(S, (0, 2, 1)))
    return S, Cx


def burst_weights(e, s, t, group, mix: RangeMixture = RangeMixture(), burst_s: float = 2.0, p_nlos=None):
    """Range factors' LOS / NLOS posteriors when NLOS comes in bursts: per ``group`` (an anchor), the ranges
    in time order ``t`` follow a two-state hidden Markov chain (LOS, NLOS) with stationary NLOS share
    p = ``p_nlos`` (default ``mix.p_nlos``) and mean burst ``burst_s`` seconds: over a gap dt the chain leaves
    LOS with probability p (1 - exp(-dt / (burst_s (1 - p)))) and NLOS with (1 - p) (the same factor).
    Emissions: LOS (1 - po) N(e; 0, s^2) + po U, NLOS (1 - po) NL(e) + po U (``mixture_weights``'
    components, po = ``mix.p_outlier``, U the outliers' uniform density). Forward-backward gives, per range,
    w = P(LOS and not an outlier | all of its anchor's ranges), wn likewise for NLOS, and nll (n,) whose
    sum is -log p(ranges). Returns (w, wn, nll)."""
    e = np.asarray(e, float)
    s = np.asarray(s, float)
    t = np.asarray(t, float)
    group = np.asarray(group)
    p = float(mix.p_nlos if p_nlos is None else p_nlos)
    po = mix.p_outlier
    z = e / s
    los = np.exp(-0.5 * z * z) / (_SQRT2PI * s)
    nl = 0.5 * (_erf(z / math.sqrt(2)) - _erf((e - mix.nlos_max) / (s * math.sqrt(2)))) / mix.nlos_max
    u = 1.0 / (2 * mix.outlier_span)
    EL = (1 - po) * los + po * u
    EN = (1 - po) * nl + po * u
    w = np.zeros(e.size)
    wn = np.zeros(e.size)
    nll = np.zeros(e.size)
    rate = 1.0 / (burst_s * (1 - p))  # a + b of the two-state chain
    for gval in np.unique(group):
        idx = np.flatnonzero(group == gval)
        idx = idx[np.argsort(t[idx], kind="stable")]
        m = idx.size
        dt = np.diff(t[idx])
        f = 1.0 - np.exp(-rate * np.maximum(dt, 0.0))
        ln = (p * f).tolist()  # P(LOS -> NLOS) over each gap
        nl_ = ((1 - p) * f).tolist()  # P(NLOS -> LOS)
        el, en = EL[idx].tolist(), EN[idx].tolist()
        a, cl, bb = [None] * m, [0.0] * m, [(1.0, 1.0)] * m
        pl, pn = 1.0 - p, p
        for i in range(m):  # forward, scaled: a_i = P(state_i | ranges up to i)
            if i:
                al, an = a[i - 1]
                pl, pn = al * (1 - ln[i - 1]) + an * nl_[i - 1], al * ln[i - 1] + an * (1 - nl_[i - 1])
            vl, vn = pl * el[i], pn * en[i]
            ci = max(vl + vn, 1e-300)
            cl[i] = ci
            a[i] = (vl / ci, vn / ci)
        bl, bn = 1.0, 1.0
        for i in range(m - 2, -1, -1):  # backward, with the forward scales
            ql, qn = el[i + 1] * bl, en[i + 1] * bn
            bl, bn = ((1 - ln[i]) * ql + ln[i] * qn) / cl[i + 1], (nl_[i] * ql + (1 - nl_[i]) * qn) / cl[i + 1]
            bb[i] = (bl, bn)
        c = np.array(cl)
        gam = np.array(a) * np.array(bb)
        gam /= np.maximum(gam.sum(axis=1, keepdims=True), 1e-300)
        w[idx] = gam[:, 0] * (1 - po) * los[idx] / np.maximum(EL[idx], 1e-300)
        wn[idx] = gam[:, 1] * (1 - po) * nl[idx] / np.maximum(EN[idx], 1e-300)
        nll[idx] = -np.log(c)
    return w, wn, nll


@dataclass
class DriveResult:
    """The whole drive's smoothed solution (``smooth_drive``). poses (K, 3); cov (K, 3, 3): per-pose
    marginal covariance under the estimated noise scales; w, nlos (n,): each factor's LOS / NLOS
    posterior; chi (n,): its normalised residual e / s (s: the scaled LOS sigma); lam_range,
    lam_bearing: the factors on the given range / bearing variances, mu: on the odometry covariances
    (variance component estimates); odo_chi (K-1,): each odometry factor's chi-square under mu C;
    p_nlos: the estimated NLOS share; rounds: variance-estimation rounds; converged: the last
    Gauss-Newton step was small."""

    poses: np.ndarray
    cov: np.ndarray
    w: np.ndarray
    nlos: np.ndarray
    chi: np.ndarray
    lam_range: float
    lam_bearing: float
    mu: float
    odo_chi: np.ndarray
    p_nlos: float
    rounds: int
    converged: bool


def smooth_drive(X0, U, C, stamps, k_of, lm, z, sigma, is_range, group, mix: RangeMixture = RangeMixture(),
                 burst_s: float = 2.0, lam=(1.0, 1.0), mu: float = 1.0, iterations: int = 25,
                 vce_rounds: int = 6, lam_bounds=(1.0, 100.0), mu_bounds=(0.01, 100.0),
                 robust: bool = True) -> DriveResult:
    """Robust pose graph over a whole drive of K poses from X0 (K, 3) at ``stamps`` (K,): odometry U, C
    (``increments``), measurements as in ``solve_window`` plus ``group`` (n,): the anchor of each factor
    (ranges of one anchor share an NLOS burst chain, ``burst_weights``; bearings use ``mixture_weights``).

    Each round runs Gauss-Newton with the weights recomputed every iteration (EM / IRLS), then
    re-estimates the noise scales by variance components: with the marginals S, each measurement factor's
    redundancy r_i = w_i (1 - w_i J_i S_k J_i^T / s_i^2) and each odometry factor's
    r_k = 3 - tr(W_k [A_k B_k] S_k:k+1 [A_k B_k]^T); a group's scale is multiplied by
    sum(chi-square) / sum(r) of its factors (ranges and bearings clipped to ``lam_bounds``, the odometry
    to ``mu_bounds``), and the NLOS share by the mean NLOS posterior. Stops when the scales change < 2 %.
    ``robust`` False: every weight 1 and no re-estimation (plain least squares)."""
    X = np.array(X0, float)
    K = len(X)
    stamps = np.asarray(stamps, float)
    k_of = np.asarray(k_of, int)
    z = np.asarray(z, float)
    sigma = np.asarray(sigma, float)
    isr = np.asarray(is_range, bool)
    lm = np.asarray(lm, float)
    group = np.asarray(group)
    C = np.asarray(C, float)
    t_f = stamps[k_of]
    lam_r, lam_b = (float(v) for v in lam)
    mu = float(mu)
    p = mix.p_nlos
    converged = False
    rounds = 0

    def weights(e, s):
        if not robust:
            return np.ones_like(e), np.zeros_like(e)
        w, wn, _ = robust_weights(e, s, isr, mix, p, t_f, group, burst_s)
        return w, wn

    for rounds in range(1, (vce_rounds if robust else 0) + 2):
        s = sigma * np.sqrt(np.where(isr, lam_r, lam_b))
        W_odo = np.linalg.inv(C * mu + np.eye(3) * 1e-12) if K > 1 else np.zeros((0, 3, 3))
        converged = False
        for _ in range(iterations):
            e, _ = _residuals(X, k_of, lm, z, isr)
            w, _ = weights(e, s)
            D, Up, g, *_ = _normal_equations(X, U, W_odo, k_of, lm, z, w / s ** 2, isr)
            try:
                dx, _ = _solve_tridiagonal(D, Up, g)
            except np.linalg.LinAlgError:
                break
            X = X + np.clip(dx, -0.5, 0.5)
            X[:, 2] = _wrap(X[:, 2])
            if np.max(np.abs(dx)) < 1e-6:
                converged = True
                break
        e, _ = _residuals(X, k_of, lm, z, isr)
        w, wn = weights(e, s)
        D, Up, _, e, J, eo = _normal_equations(X, U, W_odo, k_of, lm, z, w / s ** 2, isr)
        S, Cx = marginals(D, Up)
        if not robust or rounds == vce_rounds + 1:
            break
        # variance components
        h = (w / s ** 2) * np.einsum("ni,nij,nj->n", J, S[k_of], J)
        r = w * (1 - h)
        chi2 = w * (e / s) ** 2
        new = []
        for sel, old in ((isr, lam_r), (~isr, lam_b)):
            if sel.any() and r[sel].sum() > 1.0:
                new.append(float(np.clip(old * chi2[sel].sum() / r[sel].sum(), *lam_bounds)))
            else:
                new.append(old)
        mu_new = mu
        if K > 1:
            _, A, B = _odo_residuals(X, U)
            AB = np.concatenate([A, B], axis=2)  # (K-1, 3, 6)
            Sj = np.empty((K - 1, 6, 6))
            Sj[:, :3, :3] = S[:-1]
            Sj[:, 3:, 3:] = S[1:]
            Sj[:, :3, 3:] = Cx
            Sj[:, 3:, :3] = np.transpose(Cx, (0, 2, 1))
            ho = np.einsum("kij,kjl,kml,kim->k", W_odo, AB, Sj, AB)
            ro = 3.0 - ho
            chi2o = np.einsum("ki,kij,kj->k", eo, W_odo, eo)
            if ro.sum() > 1.0:
                mu_new = float(np.clip(mu * chi2o.sum() / ro.sum(), *mu_bounds))
        p_new = float(np.clip(np.mean(wn[isr]) if isr.any() else p, 0.02, 0.5))
        change = max(abs(new[0] / lam_r - 1), abs(new[1] / lam_b - 1), abs(mu_new / mu - 1))
        lam_r, lam_b, mu, p = new[0], new[1], mu_new, p_new
        if change < 0.02:
            # one more solve at the final scales (the loop's last round)
            vce_rounds = rounds
    odo_chi = np.einsum("ki,kij,kj->k", eo, W_odo, eo) if K > 1 else np.zeros(0)
    return DriveResult(X, S, w, wn, e / s, lam_r, lam_b, mu, odo_chi, p, rounds, converged)
