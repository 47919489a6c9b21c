"""Range-only (UWB) tracking: robust weights, recovery from a wrong heading, covariances that hold, the
window solver (beaconloc.pipeline.smoother) and the single-epoch variance factor."""
import math

import numpy as np

from beaconloc.model.epoch import Epoch
from beaconloc.model.maps import load_map
from beaconloc.pipeline.observations import (
    ObservationLocalizer,
    ObservationSettings,
    ObservationTracker,
    RobustSettings,
)
from beaconloc.pipeline.smoother import (
    MotionNoise,
    _solve_tridiagonal,
    increments,
    mixture_weights,
    solve_window,
)
from evaluations.eval_uwb import CHI2_2_999, metrics, run_oracle, run_tracker, simulate, uwb_map


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def test_mixture_weights_down_weight_a_long_nlos_range_not_a_good_one():
    e = np.array([0.02, -0.03, 1.0, -1.0])
    w, wn, _ = mixture_weights(e, np.full(4, 0.05), np.ones(4, bool))
    assert w[0] > 0.95 and w[1] > 0.95
    # 1 m long: NLOS; by hand wn = (0.15 / 2.5) / (0.15 / 2.5 + 0.01 / 10) = 0.9836
    assert w[2] < 1e-6 and abs(wn[2] - 0.06 / 0.061) < 1e-4
    assert w[3] < 1e-6 and wn[3] < 1e-6  # 1 m short: no NLOS explains it, an outlier


def _one_range_step(robust: bool, bias: float):
    """Tracker at the true pose (cov 5 cm, 0.05 rad), standing still, one range to anchor 2 with ``bias``."""
    m = uwb_map()
    loc = ObservationLocalizer(m, ObservationSettings(range_sigma=0.05))
    odom = {"stamp": np.array([0.0]), "v": np.array([0.0]), "omega": np.array([0.0])}
    truth = np.array([1.0, 1.2, 0.3])
    tr = ObservationTracker(loc, odom, initial_pose=truth, initial_cov=np.diag([0.05, 0.05, 0.05]) ** 2,
                            gate=math.inf, robust=RobustSettings(robust=robust))
    r = math.hypot(2.4 - truth[0], 0.0 - truth[1]) + bias
    e = Epoch(0.1, [2], [r], [np.nan])
    tr.t = 0.0
    f = tr.step(e, loc.localize(e))
    return np.hypot(*(f.pose[:2] - truth[:2]))


def test_a_1m_nlos_range_barely_moves_the_robust_filter():
    assert _one_range_step(robust=True, bias=1.0) < 0.002
    # the plain EKF (no gate) takes half of it: P = R, so the gain is 1/2 along the line of sight
    assert 0.45 < _one_range_step(robust=False, bias=1.0) < 0.55
    # a LOS range is used fully by both
    a, b = _one_range_step(True, 0.05), _one_range_step(False, 0.05)
    assert abs(a - b) < 0.003 and 0.02 < b < 0.03


def test_wrong_heading_start_recovers_and_is_never_confidently_wrong():
    sim = simulate(7, seconds=25.0)
    wrong = sim["truth"][0, 1:4] + [0.1, -0.1, math.pi / 2]  # a quarter turn off, and sure of it
    pose, cov, status, tr = run_tracker(sim, robust=True, initial_pose=wrong)
    t = sim["truth"]
    err = np.hypot(*(pose[:, :2] - t[:, 1:3]).T)
    assert tr.n_recoveries >= 1
    late = t[:, 0] > 8.0  # recovered within 80 epochs (8 s)
    ok = status == "ok"
    assert ok[late].mean() > 0.9
    assert np.sqrt(np.mean(err[late & ok] ** 2)) < 0.08
    assert np.median(np.abs(_wrap(pose[late & ok, 2] - t[late & ok, 3]))) < 0.15
    # ok rows, before and after the recovery, lie within their 99.9 % ellipse
    e = pose[ok, :2] - t[ok, 1:3]
    d2 = np.einsum("ki,kij,kj->k", e, np.linalg.inv(cov[ok, :2, :2]), e)
    assert np.mean(d2 > CHI2_2_999) < 0.03
    # the plain EKF started at the same wrong pose stays lost
    ppose, _, _, _ = run_tracker(sim, robust=False, initial_pose=wrong)
    assert np.sqrt(np.mean(np.sum((ppose[late, :2] - t[late, 1:3]) ** 2, axis=1))) > 0.2


def test_no_start_pose_short_drive_consistent_and_far_better_than_the_plain_ekf():
    sim = simulate(3, seconds=30.0)
    pose, cov, status, tr = run_tracker(sim, robust=True)
    rmse, share_ok, out, ok = metrics(sim, pose, cov, status)
    assert share_ok > 0.85 and rmse < 0.06
    assert out <= 0.02
    assert np.all(status[~ok] != "ok")
    ppose, pcov, pstatus, _ = run_tracker(sim, robust=False, initial_pose=sim["truth"][0, 1:4])
    p_rmse, _, p_out, _ = metrics(sim, ppose, pcov, pstatus)
    assert p_rmse > 3 * rmse and p_out > 0.2
    # the tracker learned that the ranges are noisier than the 5 cm it was told
    assert tr.lam[True] > 1.0


def test_block_tridiagonal_solve_matches_dense():
    rng = np.random.default_rng(0)
    K = 7
    A = rng.standard_normal((3 * K, 3 * K)) * 0.1
    for i in range(3 * K):  # keep only the block tridiagonal band, then make it SPD
        for j in range(3 * K):
            if abs(i // 3 - j // 3) > 1:
                A[i, j] = 0
    H = A @ A.T
    for i in range(3 * K):
        for j in range(3 * K):
            if abs(i // 3 - j // 3) > 1:
                H[i, j] = 0
    H += np.eye(3 * K) * 3
    D = np.array([H[3 * k:3 * k + 3, 3 * k:3 * k + 3] for k in range(K)])
    U = np.array([H[3 * k:3 * k + 3, 3 * k + 3:3 * k + 6] for k in range(K - 1)])
    g = rng.standard_normal((K, 3))
    x, cov_last = _solve_tridiagonal(D, U, g)
    np.testing.assert_allclose(x.reshape(-1), np.linalg.solve(H, g.reshape(-1)), atol=1e-10)
    np.testing.assert_allclose(cov_last, np.linalg.inv(H)[-3:, -3:], atol=1e-10)


def test_window_solver_exact_on_noise_free_ranges_and_odometry():
    """A noise-free arc driven at (v, omega) = (0.2, 0.5): the window's poses are the truth, from a start
    0.3 m and 0.4 rad off."""
    stamps = np.arange(0.0, 4.0, 0.1)
    v, w = 0.2, 0.5
    x0 = np.array([0.8, 0.6, 0.2])
    th = x0[2] + w * stamps
    X = np.column_stack([x0[0] + v / w * (np.sin(th) - np.sin(x0[2])), x0[1] - v / w * (np.cos(th) - np.cos(x0[2])),
                         th])
    U, C = increments(np.array([0.0]), np.array([v]), np.array([w]), stamps, MotionNoise())
    anchors = np.array([[0.0, 0.0], [2.4, 0.0], [2.4, 2.4], [0.0, 2.4]])
    k_of = np.arange(stamps.size)
    lm = anchors[k_of % 4]
    z = np.hypot(*(lm - X[k_of, :2]).T)
    start = X + [0.3, -0.2, 0.4]
    res = solve_window(start, U, C, k_of, lm, z, np.full(z.size, 0.05), np.ones(z.size, bool), iterations=30)
    # the midpoint rule over 0.1 s steps of an arc errs by ~1e-6 m
    np.testing.assert_allclose(res.poses[:, :2], X[:, :2], atol=1e-4)
    np.testing.assert_allclose(_wrap(res.poses[:, 2] - X[:, 2]), 0.0, atol=1e-4)
    assert np.all(res.w > 0.99)


def test_oracle_of_the_evaluation_is_near_truth():
    sim = simulate(1, seconds=10.0)
    orc = run_oracle(sim)
    e = np.hypot(*(orc[:, :2] - sim["truth"][:, 1:3]).T)
    assert np.sqrt(np.mean(e ** 2)) < 0.05


def test_single_epoch_variance_factor_makes_the_covariance_hold():
    """Ranges 3x noisier than the given sigma: the pooled a posteriori variance factor restores the ellipse."""
    m = load_map("robot-at-factory-lite-asym5")
    pose = np.array([0.25, -0.15, 0.7])
    given, true = 0.03, 0.09
    rng = np.random.default_rng(2)
    out = {}
    for window in (0, 50):
        loc = ObservationLocalizer(m, ObservationSettings(range_sigma=given, variance_window=window))
        d2 = []
        for k in range(300):
            r = np.hypot(*(m.beacon_xy - pose[:2]).T) + true * rng.standard_normal(5)
            f = loc.localize(Epoch(float(k), m.beacon_ids, r, np.full(5, np.nan)))
            e = f.pose[:2] - pose[:2]
            d2.append(e @ np.linalg.solve(f.cov[:2, :2], e))
        out[window] = np.mean(np.array(d2[30:]) > CHI2_2_999)
        if window:
            assert 6.0 < loc.variance_factor < 12.0  # (0.09 / 0.03)^2 = 9
    assert out[0] > 0.2 and out[50] < 0.02
