"""Range-only (UWB) tracking: robust weights, recovery from a wrong heading, covariances that hold, the
window solver and the whole-drive smoother (beaconloc.pipeline.smoother), the localize job's
--smooth/--no-smooth and the single-epoch variance factor."""
import itertools
import json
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
    _normal_equations,
    _solve_tridiagonal,
    burst_weights,
    increments,
    marginals,
    mixture_weights,
    smooth_drive,
    solve_window,
)
from evaluations.eval_uwb import (
    ANCHORS,
    CHI2_2_999,
    MOTION,
    metrics,
    run_oracle,
    run_smoothed,
    run_tracker,
    simulate,
    uwb_map,
)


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
    # the whole-drive smoother from this causal pass: every row ok, consistent and better
    spose, scov, sstatus, info = run_smoothed(sim, tr)
    s_rmse, s_ok, s_out, _ = metrics(sim, spose, scov, sstatus)
    assert info["smoothed"] and s_ok > 0.97 and s_out <= 0.02
    assert s_rmse < 0.7 * np.sqrt(np.mean(err[ok] ** 2))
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


def _dense(D, U):
    K = len(D)
    H = np.zeros((3 * K, 3 * K))
    for k in range(K):
        H[3 * k:3 * k + 3, 3 * k:3 * k + 3] = D[k]
        if k < K - 1:
            H[3 * k:3 * k + 3, 3 * k + 3:3 * k + 6] = U[k]
            H[3 * k + 3:3 * k + 6, 3 * k:3 * k + 3] = U[k].T
    return H


def test_marginals_match_the_dense_inverse_on_a_real_pose_graph():
    """The per-pose and neighbour covariances of a range-only drive's information matrix (ill-conditioned:
    tight odometry, one range per pose) equal the dense inverse's blocks."""
    sim = simulate(2, seconds=4.0)
    st = sim["truth"][:, 0]
    U, C = increments(*sim["odometry"].T, st, MOTION)
    k_of = np.arange(st.size)
    D, Up, *_ = _normal_equations(sim["truth"][:, 1:4], U, np.linalg.inv(C), k_of, ANCHORS[sim["anchor"]],
                                  sim["range"], np.full(st.size, 1 / 0.05 ** 2), np.ones(st.size, bool))
    S, Cx = marginals(D, Up)
    Hi = np.linalg.inv(_dense(D, Up))
    for k in range(st.size):
        np.testing.assert_allclose(S[k], Hi[3 * k:3 * k + 3, 3 * k:3 * k + 3], rtol=1e-6, atol=1e-12)
        if k < st.size - 1:
            np.testing.assert_allclose(Cx[k], Hi[3 * k:3 * k + 3, 3 * k + 3:3 * k + 6], rtol=1e-6, atol=1e-12)


def test_burst_weights_equal_brute_force_over_every_state_sequence():
    """Two anchors' ranges: the forward-backward posteriors and likelihood equal the sums over all 2^m
    LOS/NLOS sequences of each anchor's chain, written out here from the docstring's model."""
    from beaconloc.pipeline.smoother import RangeMixture, _erf

    mix = RangeMixture()
    e = np.array([0.02, 0.31, 0.28, -0.05, 0.6, 0.33, 0.01])
    s = np.full(7, 0.1)
    t = np.array([0.0, 0.4, 0.8, 1.1, 0.2, 0.6, 1.0])
    g = np.array([0, 0, 0, 0, 1, 1, 1])
    w, wn, nll = burst_weights(e, s, t, g, mix, burst_s=2.0, p_nlos=0.2)
    p, po, B = 0.2, mix.p_outlier, mix.nlos_max
    for grp in (0, 1):
        i = np.flatnonzero(g == grp)
        z = e[i] / s[i]
        los = (1 - po) * np.exp(-z * z / 2) / (math.sqrt(2 * math.pi) * s[i])
        nl = (1 - po) * 0.5 * (_erf(z / math.sqrt(2)) - _erf((e[i] - B) / (s[i] * math.sqrt(2)))) / B
        u = po / (2 * mix.outlier_span)
        f = 1 - np.exp(-np.diff(t[i]) / (2.0 * (1 - p)))
        tot, pw, pn = 0.0, np.zeros(i.size), np.zeros(i.size)
        for seq in itertools.product((0, 1), repeat=i.size):
            pr = p if seq[0] else 1 - p
            for a, b2, ff in zip(seq[:-1], seq[1:], f):
                move = p * ff if a == 0 else (1 - p) * ff
                pr *= move if a != b2 else 1 - move
            em = [(nl[j] if st_ else los[j]) + u for j, st_ in enumerate(seq)]
            pr *= np.prod(em)
            tot += pr
            for j, st_ in enumerate(seq):
                if st_:
                    pn[j] += pr * nl[j] / em[j]
                else:
                    pw[j] += pr * los[j] / em[j]
        np.testing.assert_allclose(w[i], pw / tot, rtol=1e-9)
        np.testing.assert_allclose(wn[i], pn / tot, rtol=1e-9)
        np.testing.assert_allclose(nll[i].sum(), -math.log(tot), rtol=1e-9)
    # six ranges 2.7 sigma long in a row are a burst: NLOS by the chain, while each alone is a toss-up
    e6, s6, t6 = np.full(6, 0.27), np.full(6, 0.1), np.arange(6) * 0.4
    _, wn6, _ = burst_weights(e6, s6, t6, np.zeros(6, int), mix, burst_s=2.0, p_nlos=0.15)
    _, wn1, _ = mixture_weights(e6, s6, np.ones(6, bool), mix, np.full(6, 0.15))
    assert np.all(wn6 > 0.9) and np.all(wn1 < 0.5)


def test_whole_drive_variance_components_recover_the_noise_scales():
    """Ranges 1.7x noisier than told (1.7 cm, lam = 2.9) and odometry twice as noisy as modelled (mu = 4): the
    smoother, started at the truth, estimates both within 20 % and its marginals then hold. (With one
    range per epoch the odometry has only ~8 of its 600 dof redundant: its scale is then loosely known.)"""
    rng = np.random.default_rng(5)
    sim = simulate(4, seconds=20.0)
    st = sim["truth"][:, 0]
    X = sim["truth"][:, 1:4]
    C = np.tile(np.diag([0.01, 0.01, 0.03]) ** 2, (st.size - 1, 1, 1))
    U = np.zeros((st.size - 1, 3))  # true increments + noise with covariance 4 C
    for k in range(len(U)):
        c, s_ = math.cos(X[k, 2]), math.sin(X[k, 2])
        d = X[k + 1, :2] - X[k, :2]
        U[k] = [c * d[0] + s_ * d[1], -s_ * d[0] + c * d[1], _wrap(X[k + 1, 2] - X[k, 2])]
        U[k] += 2 * np.sqrt(np.diag(C[k])) * rng.standard_normal(3)
    k_of = np.repeat(np.arange(st.size), 4)  # every anchor at every epoch: the odometry is redundant too
    lm = np.tile(ANCHORS, (st.size, 1))
    z = np.hypot(*(lm - X[k_of, :2]).T) + 0.017 * rng.standard_normal(k_of.size)
    res = smooth_drive(X, U, C, st, k_of, lm, z, np.full(z.size, 0.01), np.ones(z.size, bool),
                       np.tile(np.arange(4), st.size))
    assert abs(res.lam_range / 2.89 - 1) < 0.2 and abs(res.mu / 4 - 1) < 0.2
    assert np.all(res.w > 0.5)  # no NLOS here
    e = res.poses[:, :2] - X[:, :2]
    d2 = np.einsum("ki,kij,kj->k", e, np.linalg.inv(res.cov[:, :2, :2]), e)
    assert np.mean(d2 > CHI2_2_999) < 0.01


def test_smoothed_drive_near_the_oracle_consistent_from_the_first_epoch():
    sim = simulate(3, seconds=30.0)
    pose, cov, status, tr = run_tracker(sim, robust=True)
    spose, scov, sstatus, info = run_smoothed(sim, tr)
    rmse, share_ok, out, ok = metrics(sim, spose, scov, sstatus)
    c_rmse, *_ = metrics(sim, pose, cov, status)
    orc = run_oracle(sim)
    o_rmse, *_ = metrics(sim, orc, None, None, rows=ok)
    assert share_ok > 0.97 and out <= 0.02
    assert rmse <= 1.2 * o_rmse and rmse < 0.8 * c_rmse
    assert status[0] != "ok" and sstatus[0] == "ok"  # before the causal filter started: a pose now
    assert abs(info["range_noise_scale"] / (sim["sigma"] / 0.05) ** 2 - 1) < 0.25


def test_smoother_does_not_call_a_biased_stretch_ok():
    """Out of the model: anchor 2's ranges 0.3 m short for 10 s (a short range is no NLOS). Rows there are
    not ok, and the ok rows stay mostly within their ellipse."""
    sim = simulate(3, seconds=40.0)
    t = sim["truth"][:, 0]
    bad = (t > 15) & (t < 25) & (sim["anchor"] == 1)
    sim["range"] = np.where(bad, sim["range"] - 0.3, sim["range"])
    sim["epochs"] = [Epoch(float(a), [int(b) + 1], [float(r)], [np.nan])
                     for a, b, r in zip(t, sim["anchor"], sim["range"])]
    _, _, _, tr = run_tracker(sim, robust=True)
    spose, scov, sstatus, _ = run_smoothed(sim, tr)
    _, _, out, ok = metrics(sim, spose, scov, sstatus)
    stretch = (t > 17) & (t < 23)
    assert ok[stretch].mean() < 0.3 and ok[t < 10].mean() > 0.9
    assert out < 0.05


def _write_drive(tmp_path, seed=3, seconds=20.0):
    from beaconloc.io.formats import write_observations, write_odometry_csv

    sim = simulate(seed, seconds)
    (tmp_path / "uwb.yaml").write_text("name: uwb\nbeacons:\n" + "".join(
        f"  - {{id: {i + 1}, x: {x}, y: {y}, radius: 0.0}}\n" for i, (x, y) in enumerate(ANCHORS)) +
        "field: {x_min: 0.0, x_max: 2.4, y_min: 0.0, y_max: 2.4}\n")
    write_observations(tmp_path / "obs.csv", sim["epochs"])
    write_odometry_csv(tmp_path / "odom.csv", sim["odometry"])
    return sim


def test_localize_job_smooths_a_file_by_default_and_no_smooth_keeps_the_causal_rows(tmp_path):
    from typer.testing import CliRunner

    from beaconloc.io.formats import read_poses
    from beaconloc.jobs.cli import app

    sim = _write_drive(tmp_path)
    noise = f"{MOTION.sigma_v},{MOTION.sigma_omega},{MOTION.k_d},{MOTION.k_theta_d},{MOTION.k_theta_a}"
    rmse = {}
    for flag in ("--smooth", "--no-smooth"):
        out = tmp_path / f"P{flag}.csv"
        r = CliRunner().invoke(app, ["localize", str(tmp_path / "obs.csv"), "--map", str(tmp_path / "uwb.yaml"),
                                     "--out", str(out), "--tracker", "ekf", "--odom", str(tmp_path / "odom.csv"),
                                     "--odom-noise", noise, flag])
        assert r.exit_code == 0, r.output
        cfg = json.loads(out.with_suffix(".config.json").read_text())
        assert cfg["smoothing"]["requested"] == (flag == "--smooth")
        assert cfg["smoothing"]["smoothed"] == (flag == "--smooth")
        assert cfg["motion_noise"]["k_theta_d"] == MOTION.k_theta_d
        assert ("smoothed over the whole drive" in r.output) == (flag == "--smooth")
        p = read_poses(out)
        ok = p["status"] == "ok"
        e = np.hypot(p["x"][ok] - sim["truth"][ok, 1], p["y"][ok] - sim["truth"][ok, 2])
        rmse[flag] = math.sqrt(np.mean(e ** 2))
        if flag == "--smooth":
            assert ok.mean() > 0.97 and cfg["smoothing"]["range_noise_scale"] > 1.0
    assert rmse["--smooth"] < 0.8 * rmse["--no-smooth"]
    base = ["localize", str(tmp_path / "obs.csv"), "--map", str(tmp_path / "uwb.yaml"), "--tracker", "ekf",
            "--odom", str(tmp_path / "odom.csv"), "--odom-noise", noise]
    r = CliRunner().invoke(app, base + ["--out", str(tmp_path / "L.csv"), "--no-smooth", "--lag", "1"])
    assert r.exit_code == 0, r.output
    cfg = json.loads((tmp_path / "L.config.json").read_text())
    assert cfg["smoothing"]["lag_s"] == 1.0 and not cfg["smoothing"]["smoothed"]
    p = read_poses(tmp_path / "L.csv")
    ok = p["status"] == "ok"
    e = np.hypot(p["x"][ok] - sim["truth"][ok, 1], p["y"][ok] - sim["truth"][ok, 2])
    assert math.sqrt(np.mean(e ** 2)) < rmse["--no-smooth"]
    r = CliRunner().invoke(app, base + ["--out", str(tmp_path / "M.csv"), "--lag", "1"])
    assert r.exit_code == 2
    assert "--lag delays the live rows of --no-smooth; with --smooth (the default) the whole file is smoothed: " \
           "add --no-smooth" in r.output
    r = CliRunner().invoke(app, base + ["--out", str(tmp_path / "M.csv"), "--no-smooth", "--lag", "9"])
    assert r.exit_code == 2 and "--lag: expected seconds in [0, 4] (the fixed-lag window is 6 s), got 9" in r.output
    r = CliRunner().invoke(app, ["localize", str(tmp_path / "obs.csv"), "--map", str(tmp_path / "uwb.yaml"),
                                 "--out", str(tmp_path / "x.csv"), "--tracker", "ekf", "--odom",
                                 str(tmp_path / "odom.csv"), "--odom-noise", "0.02,-1"])
    assert r.exit_code == 2
    assert "--odom-noise: expected SIGMA_V,SIGMA_OMEGA or SIGMA_V,SIGMA_OMEGA,K_D,K_THETA_D,K_THETA_A " \
           "(numbers >= 0), got '0.02,-1'" in r.output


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


def test_fixed_lag_marginalisation_equals_the_full_batch():
    """A 3 s window slid over 15 s of LOS ranges, each dropped pose marginalised into the next one's prior
    (``marginalize_first``, information form: one range leaves a rank-1 prior), gives the full batch's
    newest pose and covariance (both non-robust, at the true sigma)."""
    from beaconloc.pipeline.smoother import marginalize_first

    sim = simulate(0, seconds=15.0)
    t = sim["truth"]
    U, C = increments(sim["odometry"][:, 0], sim["odometry"][:, 1], sim["odometry"][:, 2], t[:, 0], MOTION)
    los = ~sim["nlos"]
    an, z, sg = ANCHORS[sim["anchor"]], sim["range"], sim["sigma"]
    kk = np.flatnonzero(los)
    full = solve_window(t[:, 1:4], U, C, kk, an[kk], z[kk], np.full(kk.size, sg), np.ones(kk.size, bool),
                        robust=False, iterations=20)
    X = t[:, 1:4].copy()
    prior, a, n = None, 0, 30
    for k in range(1, len(t)):
        while k - a + 1 > n:
            sel = a + np.flatnonzero(los[a:a + 1])
            prior = marginalize_first(X[a:a + 2], U[a], C[a], an[sel], z[sel], np.full(sel.size, sg),
                                      np.ones(sel.size, bool), np.ones(sel.size), 1.0, prior)
            a += 1
        sel = a + np.flatnonzero(los[a:k + 1])
        res = solve_window(X[a:k + 1], U[a:k], C[a:k], sel - a, an[sel], z[sel], np.full(sel.size, sg),
                           np.ones(sel.size, bool), robust=False, iterations=10, prior_info=prior)
        X[a:k + 1] = res.poses
    assert np.hypot(*(res.poses[-1, :2] - full.poses[-1, :2])) < 2e-3
    assert abs(_wrap(res.poses[-1, 2] - full.poses[-1, 2])) < 5e-3
    assert np.allclose(res.cov_last, full.cov_last, rtol=0.05, atol=1e-6)


def test_partial_marginals_equal_the_full_ones():
    from beaconloc.pipeline.smoother import _factor, _marginals_factored

    rng = np.random.default_rng(1)
    K = 6
    B = rng.standard_normal((K, 3, 3))
    D = np.einsum("kij,klj->kil", B, B) + 4 * np.eye(3)
    Up = 0.3 * rng.standard_normal((K - 1, 3, 3))
    S, _ = marginals(D, Up)
    S2, _ = _marginals_factored(*_factor(D, Up), start=3)
    assert np.allclose(S2[3:], S[3:]) and np.all(np.isnan(S2[:3]))


def test_live_and_lagged_rows_are_causal_and_the_lag_helps():
    """The live row of epoch k is the same whether or not later epochs exist; the row delayed by lag_s uses
    the epochs up to lag_s after it and no more; over a drive the lagged rows are more accurate than the
    live ones, and both hold their 99.9 % ellipse."""
    sim = simulate(3, seconds=30.0)
    _, _, _, tr = run_tracker(sim, robust=True, lag_s=1.0)
    live, lagged = tr.fixes, tr.lagged
    k = 150  # 15 s: tracking
    cut = dict(sim, epochs=sim["epochs"][:k + 1])
    _, _, _, tr_cut = run_tracker(cut, robust=True, lag_s=1.0)
    assert np.allclose(tr_cut.fixes[k].pose, live[k].pose) and np.allclose(tr_cut.fixes[k].cov, live[k].cov)
    k_lag = k + 10  # the epoch 1 s after k: lagged row k is written when it comes in
    cut = dict(sim, epochs=sim["epochs"][:k_lag + 1])
    _, _, _, tr_cut = run_tracker(cut, robust=True, lag_s=1.0)
    assert np.allclose(tr_cut.lagged[k].pose, lagged[k].pose) and np.allclose(tr_cut.lagged[k].cov, lagged[k].cov)
    assert not np.allclose(tr_cut.lagged[k + 5].pose, lagged[k + 5].pose)  # less than 1 s of its future seen
    rows = {}
    for name, fx in (("live", live), ("lagged", lagged)):
        pose = np.array([f.pose for f in fx])
        cov = np.array([f.cov for f in fx])
        status = np.array([f.status for f in fx])
        rows[name] = metrics(sim, pose, cov, status)
        assert rows[name][1] > 0.9 and rows[name][2] <= 0.02
    assert rows["lagged"][0] < 0.85 * rows["live"][0]
