"""Single scans of a moving robot (issue 16, "Covariances that hold"): the scan skew model of
``beaconloc.pipeline.localizer`` (module docstring, "Scan skew"): the deskew by a velocity, the
unknown-velocity covariance and the joint pose-velocity fit of ``--tracker none`` and the velocity of
``--tracker prior``."""
import math

import numpy as np
import pytest

from beaconloc.model.maps import load_map
from beaconloc.pipeline.localizer import Fix, Localizer, LocalizerSettings, VelocityEstimate
from beaconloc.sim.simulate import SimulationSpec, make_lidar, run_spec

MAP = "robot-at-factory-lite-asym5"
CHI2_3_999 = 16.266


@pytest.fixture(scope="module")
def drive():
    m = load_map(MAP)
    return m, run_spec(SimulationSpec(map=m, lidar=make_lidar("simtwo"), seconds=10, seed=1, clutter=3))


def _truth_velocity(truth, i):
    """(v, omega) of the truth between rows i and i + 1 (the last row: between i - 1 and i)."""
    j = min(i + 1, len(truth) - 1)
    a, b = truth[j - 1], truth[j]
    dt = b[0] - a[0]
    c, s = math.cos(a[3]), math.sin(a[3])
    return (c * (b[1] - a[1]) + s * (b[2] - a[2])) / dt, math.remainder(b[3] - a[3], 2 * math.pi) / dt


def _errors(fixes, truth):
    """Position errors (m) and NEES of the ok fixes within 10 cm of the truth, and their count of ok."""
    d, q, n_ok = [], [], 0
    for f, t in zip(fixes, truth):
        if f.status != "ok":
            continue
        n_ok += 1
        e = np.array([f.pose[0] - t[1], f.pose[1] - t[2], math.remainder(f.pose[2] - t[3], 2 * math.pi)])
        q.append(float(e @ np.linalg.solve(f.cov, e)))
        if math.hypot(e[0], e[1]) <= 0.1:
            d.append(math.hypot(e[0], e[1]))
    return np.array(d), np.array(q), n_ok


#: the still fit with the skew of S_u in its covariance (no joint pose-velocity fit)
STILL_FIT = LocalizerSettings(motion_fit_lr=-1.0)


def test_deskew_by_the_true_velocity_removes_the_skew(drive):
    m, sim = drive
    loc, still = Localizer(m, sim.lidar), Localizer(m, sim.lidar, STILL_FIT)
    raw, desk = [], []
    for i, scan in enumerate(sim.scans):
        raw.append(still.localize(scan))
        desk.append(loc.localize(scan, velocity=_truth_velocity(sim.truth, i)))
    d_raw, _, _ = _errors(raw, sim.truth)
    d_desk, _, _ = _errors(desk, sim.truth)
    rmse = lambda d: math.sqrt(np.mean(d ** 2))
    # 0.25 m/s over a 0.2 s scan: about 3 cm of skew; deskewed by the truth's velocity, millimetres
    assert rmse(d_raw) > 0.02
    assert rmse(d_desk) < 0.2 * rmse(d_raw)
    # a velocity given without uncertainty adds none; the pose moved by exactly the shift reported
    f = desk[3]
    assert f.velocity is not None and np.allclose(f.skew_cov, 0.0)
    assert np.allclose(f.pose[:2], raw[3].pose[:2] + f.skew_shift[:2])


def test_unknown_velocity_covariance_holds_on_a_moving_drive(drive):
    """--tracker none with the still fit: no deskew; with the robot said to stand still most fixes lie
    outside their ellipse, with the default speed bounds (0.5 m/s, 1 rad/s) few do."""
    m, sim = drive
    still = list(Localizer(m, sim.lidar, LocalizerSettings(max_speed=0.0, max_omega=0.0))
                 .localize_sequence(sim.scans, carry_prior=False))
    moving = list(Localizer(m, sim.lidar, STILL_FIT).localize_sequence(sim.scans, carry_prior=False))
    _, q_still, _ = _errors(still, sim.truth)
    d, q, n_ok = _errors(moving, sim.truth)
    assert np.mean(q_still > CHI2_3_999) > 0.5
    assert np.mean(q > CHI2_3_999) <= 0.05
    # an unknown velocity enters the decision (docs/decisions.md, "Skew"), not the pose of a decision:
    # where both chose the same beacons, the pose is the same
    same = [(a, b) for a, b in zip(still, moving) if a.has_pose and b.has_pose
            and np.array_equal(a.beacon_of_detection, b.beacon_of_detection)]
    # where they differ, the moving scan's identification (skew-widened pair test) explains more detections
    differ = [(a, b) for a, b in zip(still, moving) if a.has_pose and b.has_pose
              and not np.array_equal(a.beacon_of_detection, b.beacon_of_detection)]
    assert len(same) > 0.5 * sum(a.has_pose for a in still)
    assert all(b.n_beacons > a.n_beacons for a, b in differ)
    assert sum(b.has_pose for b in moving) >= sum(a.has_pose for a in still)
    for a, b in same:
        assert np.allclose(a.pose, b.pose)
    # the covariance grew by G S_u G^T, S_u = diag(max_speed^2, max_omega^2) / 3
    f = next(f for f in moving if f.status == "ok")
    S_u = np.diag([0.5 ** 2 / 3, 1.0 ** 2 / 3])
    assert np.allclose(f.skew_cov, f.skew_gain @ S_u @ f.skew_gain.T)


def test_prior_sequence_deskews_by_the_fixes_velocity(drive):
    m, sim = drive
    none = list(Localizer(m, sim.lidar, STILL_FIT).localize_sequence(sim.scans, carry_prior=False))
    prior = list(Localizer(m, sim.lidar).localize_sequence(sim.scans))
    d_none, _, _ = _errors(none, sim.truth)
    d, q, n_ok = _errors(prior, sim.truth)
    rmse = lambda d: math.sqrt(np.mean(d ** 2))
    assert rmse(d) < 0.6 * rmse(d_none)
    assert np.mean(q > CHI2_3_999) <= 0.05
    assert sum(f.velocity is not None for f in prior) > 0.7 * len(prior)


def _fix(stamp, pose, status="ok"):
    return Fix(stamp=stamp, pose=np.asarray(pose, float), cov=np.eye(3) * 1e-6, status=status, n_beacons=3,
               n_hypotheses=1, n_detections=3, source="prior")


def test_velocity_estimate_of_a_straight_drive_and_a_jump():
    ve = VelocityEstimate(LocalizerSettings())
    th = 0.3
    # 0.2 m/s straight along the heading th, fixes every 0.1 s: u = (0.2, 0) exactly
    for k in range(20):
        ve.update(_fix(0.1 * k, (0.02 * k * math.cos(th), 0.02 * k * math.sin(th), th)))
    u, S = ve.current()
    assert u == pytest.approx((0.2, 0.0), abs=1e-9)
    # the innovations were all 0: S_u has decayed from the speed bounds towards 0
    assert S[0, 0] < 0.5 ** 2 / 3 / 10
    # a no_fix row keeps u; a teleport (1 m in 0.1 s) is a jump, not a velocity: forgotten
    ve.update(_fix(2.0, (np.nan, np.nan, np.nan), status="no_fix"))
    assert ve.current()[0] == pytest.approx((0.2, 0.0), abs=1e-9)
    ve.update(_fix(2.1, (1.5, 1.0, th)))
    assert ve.current() == (None, None)
    # one difference is not a velocity yet (it could be a teleport): the next consistent one confirms it
    ve.update(_fix(2.2, (1.5 + 0.02 * math.cos(th), 1.0 + 0.02 * math.sin(th), th)))
    assert ve.current() == (None, None)
    ve.update(_fix(2.3, (1.5 + 0.04 * math.cos(th), 1.0 + 0.04 * math.sin(th), th)))
    assert ve.current()[0] == pytest.approx((0.2, 0.0), abs=1e-9)
    # a gap longer than max_gap forgets too
    ve.update(_fix(2.3 + 1.5, (2.0, 1.2, th)))
    assert ve.current() == (None, None)


def test_joint_fit_of_a_turning_scan_with_no_velocity(drive):
    """Seed 1, 6.6 s into the figure eight, turning at about -1.5 rad/s: the still fit of the scan (its
    skew only in the covariance) lands 9 cm off, inside its own ellipse; the joint pose-velocity fit
    (module docstring, "Scan skew") lands within a few mm, its velocity the turn, the truth inside its
    ellipse, the same beacons and status (the decision is unchanged)."""
    m, sim = drive
    scan, t = sim.scans[33], sim.truth[33]
    a = Localizer(m, sim.lidar, STILL_FIT).localize(scan)
    b = Localizer(m, sim.lidar).localize(scan)
    v_true, w_true = _truth_velocity(sim.truth, 33)
    off = lambda f: math.hypot(f.pose[0] - t[1], f.pose[1] - t[2])
    assert a.status == b.status == "ok" and np.array_equal(a.beacon_of_detection, b.beacon_of_detection)
    assert a.motion_velocity is None and off(a) > 0.08
    assert off(b) < 0.005
    v, w = b.motion_velocity
    assert abs(v - v_true) < 0.1 and abs(w - w_true) < 0.2 and w < -1.0
    e = np.array([b.pose[0] - t[1], b.pose[1] - t[2], math.remainder(b.pose[2] - t[3], 2 * math.pi)])
    assert float(e @ np.linalg.solve(b.cov, e)) < CHI2_3_999
    # the pose moved from the still fix by the shift reported, the covariance by skew_cov
    np.testing.assert_allclose(b.pose, a.pose - a.skew_shift + b.skew_shift, atol=1e-9)
    np.testing.assert_allclose(b.cov, a.cov - a.skew_cov + b.skew_cov, rtol=1e-9, atol=1e-15)


def test_joint_fit_on_a_moving_drive_and_a_still_robot(drive):
    """--tracker none on the drive: with the joint fit most ok rows within 1 cm (the still fit: none)
    and the position RMSE less than 0.4 times the still fit's (1.2 against 4.1 cm; the scans below the
    ratio's bound keep the still fit), the covariance holding; a robot standing
    still in the same place and heading gets exactly the still fit (the likelihood ratio stays below
    its bound: module docstring, "Scan skew")."""
    m, sim = drive
    still_fit = list(Localizer(m, sim.lidar, STILL_FIT).localize_sequence(sim.scans, carry_prior=False))
    joint = list(Localizer(m, sim.lidar).localize_sequence(sim.scans, carry_prior=False))
    d0, _, _ = _errors(still_fit, sim.truth)
    d, q, n_ok = _errors(joint, sim.truth)
    assert len(d) == n_ok and math.sqrt(np.mean(d ** 2)) < 0.4 * math.sqrt(np.mean(d0 ** 2))
    assert math.sqrt(np.mean(d0 ** 2)) > 0.03 and np.mean(d0 < 0.01) < 0.05 and np.mean(d < 0.01) > 0.75
    assert np.mean(q > CHI2_3_999) <= 0.01
    assert sum(f.motion_velocity is not None for f in joint) > 0.8 * n_ok
    from beaconloc.sim.simulator import World, simulate_scan
    world, rng = World.from_map(m), np.random.default_rng(5)
    loc, ref = Localizer(m, sim.lidar), Localizer(m, sim.lidar, STILL_FIT)
    for t in sim.truth[::5]:
        scan = simulate_scan(world, sim.lidar, np.array(t[1:4]), rng=rng)[0]
        a, b = loc.localize(scan), ref.localize(scan)
        assert a.motion_velocity is None and a.status == b.status
        if a.has_pose:
            np.testing.assert_array_equal(a.pose, b.pose)
            np.testing.assert_array_equal(a.cov, b.cov)


def test_settings_reject_negative_speed_bounds():
    with pytest.raises(ValueError, match="max_speed must be finite and >= 0"):
        LocalizerSettings(max_speed=-1.0)
    with pytest.raises(ValueError, match="velocity_tau must be positive"):
        LocalizerSettings(velocity_tau=0.0)
    with pytest.raises(ValueError, match="max_angular_acceleration must be finite and >= 0"):
        LocalizerSettings(max_angular_acceleration=-1.0)
    with pytest.raises(ValueError, match="motion_fit_lr must be finite"):
        LocalizerSettings(motion_fit_lr=math.nan)


def test_sweep_motion_in_the_decision_keeps_a_skewed_twin_from_ok():
    """A skewed scan in clutter (seed 1, 3 objects, 3.8 s into the figure eight, turning at 0.4 rad/s):
    the true pose's pair distances are broken by the sweep, the half-turned twin fits 3 of 4 beacons.
    Decided as a still scan it is a confident wrong pose; with the sweep's motion allowed for
    (docs/decisions.md, "Skew and the status") the identification's pair test gets the detections'
    skew share and the true pose, explaining all 4 detections, wins."""
    m = load_map("robot-at-factory-lite-asym5")
    sim = run_spec(SimulationSpec(map=m, lidar=make_lidar("simtwo"), seconds=4.0, seed=1, clutter=3))
    scan, truth = sim.scans[19], sim.truth[19]
    still = Localizer(m, sim.lidar, LocalizerSettings(max_speed=0.0, max_omega=0.0)).localize(scan)
    moving = Localizer(m, sim.lidar).localize(scan)
    off = lambda f: math.hypot(f.pose[0] - truth[1], f.pose[1] - truth[2])
    assert still.status == "ok" and off(still) > 1.0
    assert moving.status == "ok" and moving.n_beacons == 4 and off(moving) < 0.05


def test_still_scans_in_clutter_decided_as_with_no_motion_allowance():
    """A scan taken standing still, judged with the default unknown-velocity allowance (max_speed,
    max_omega), gets the decision and pose of the still-scan path (max_speed = max_omega = 0): the
    moving search runs only when the still one gives up on its costs. Round 2 widened every detection
    of such scans and let a clutter object in: at these poses next to 10 clutter objects it reported
    ok with the heading 0.07 rad off (eval_identification)."""
    from beaconloc.model.sensors import lidar_preset
    from beaconloc.sim.simulate import random_clutter
    from beaconloc.sim.simulator import World, simulate_scan

    m, lid = load_map(MAP), lidar_preset("simtwo")
    world = World.from_map(m, clutter=random_clutter(m, 10, 0))
    moving, still = Localizer(m, lid), Localizer(m, lid, LocalizerSettings(max_speed=0.0, max_omega=0.0))
    rng = np.random.default_rng(3)
    n_ok = 0
    for x, y in ((-0.8, -0.55), (-0.7, -0.55), (-0.7, -0.45), (-0.6, -0.55)):
        for h in np.arange(12) * math.pi / 6:
            scan = simulate_scan(world, lid, np.array([x, y, h]), rng=rng)[0]
            a, b = moving.localize(scan), still.localize(scan)
            assert a.status == b.status
            if b.has_pose:
                np.testing.assert_array_equal(a.pose, b.pose)
            if a.status == "ok":
                n_ok += 1
                assert abs(math.remainder(a.pose[2] - h, 2 * math.pi)) < math.radians(3)
    assert n_ok > 0
