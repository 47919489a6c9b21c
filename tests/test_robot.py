"""Differential-drive robot: kinematics, encoders, odometry and its error models."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.sim.robot import (
    DiffDriveParams,
    DiffDriveRobot,
    OdometryErrors,
    arc_poses,
    integrate_arcs,
    wrap,
)
from beaconloc.sim.scenarios import PathFollow, drive, odometry_table

B = 0.186


def test_defaults_are_the_thesis_agv():
    p = DiffDriveParams()
    assert (p.wheel_radius_left, p.wheel_radius_right, p.wheel_base, p.ticks_per_rev) == \
        (0.06884 / 2, 0.06884 / 2, 0.186, 3840)
    assert p.tick_left == pytest.approx(2 * math.pi * 0.03442 / 3840)


@settings(max_examples=50, deadline=None)
@given(v=st.floats(-1, 1), w=st.floats(-5, 5), sl=st.floats(0.8, 1.2), sb=st.floats(0.8, 1.2))
def test_wheel_speeds_inverse_round_trip(v, w, sl, sb):
    robot = DiffDriveRobot().with_errors(radius_scale_left=sl, wheel_base_scale=sb)
    for params in (None, robot.true_params):
        wl, wr = robot.wheel_speeds(v, w, params)
        v2, w2 = robot.body_velocity(wl, wr, params)
        assert v2 == pytest.approx(v, abs=1e-12) and w2 == pytest.approx(w, abs=1e-12)


def test_wheel_speeds_hand_computed():
    r = DiffDriveRobot()
    wl, wr = r.wheel_speeds(0.0, 1.0)  # turn on the spot at 1 rad/s: wheels at -+ b/2 / radius
    assert wl == pytest.approx(-0.093 / 0.03442) and wr == pytest.approx(0.093 / 0.03442)


def test_integrate_arcs_midpoint_rule():
    P = integrate_arcs((1.0, 2.0, 0.0), [1.0], [1.0], B)
    np.testing.assert_allclose(P[-1], (2.0, 2.0, 0.0))
    q = B * math.pi / 4  # turn on the spot by +90 deg
    np.testing.assert_allclose(integrate_arcs((0, 0, 0), [-q], [q], B)[-1], (0, 0, math.pi / 2), atol=1e-15)
    # One midpoint step of an arc: heading change 0.2, chord along theta + 0.1.
    P = integrate_arcs((0, 0, 0), [0.5 - 0.1 * B], [0.5 + 0.1 * B], B)[-1]
    np.testing.assert_allclose(P, (0.5 * math.cos(0.1), 0.5 * math.sin(0.1), 0.2), atol=1e-15)


def test_exact_arc_quarter_circle():
    # Left wheel on radius R - b/2, right on R + b/2, quarter turn: end at (R, R), heading 90 deg.
    R = 0.5
    P = arc_poses(np.zeros(3), (R - B / 2) * math.pi / 2, (R + B / 2) * math.pi / 2, B)
    np.testing.assert_allclose(P, (R, R, math.pi / 2), atol=1e-12)


def test_parameter_validation():
    with pytest.raises(ValueError, match="wheel_base"):
        DiffDriveParams(wheel_base=0.0)
    with pytest.raises(ValueError, match="ticks_per_rev"):
        DiffDriveParams(ticks_per_rev=10.5)
    with pytest.raises(ValueError, match="k_left"):
        OdometryErrors(k_left=-1e-4)
    with pytest.raises(ValueError, match="wheel_base_scale"):
        OdometryErrors(wheel_base_scale=float("nan"))


def test_ticks_are_cumulative_floor_counts():
    r = DiffDriveRobot()
    t = r.ticks([0.0, 2 * math.pi, -1e-9, 2 * math.pi * 1.5 / 3840])
    assert t.dtype == np.int64 and list(t) == [0, 3840, -1, 1]


def _circle(radius=0.4, n=200):
    u = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return PathFollow(np.c_[radius * np.cos(u), radius * np.sin(u)], closed=True, speed=0.25)


def _unwrapped_heading(th):
    return np.unwrap(th)


def test_no_error_odometry_equals_truth_up_to_quantisation():
    robot = DiffDriveRobot()
    traj = drive(robot, _circle(), 20.0, np.random.default_rng(0))
    odo = odometry_table(robot, traj, 20.0, 50.0)
    truth = traj.pose_at(odo[:, 0])
    np.testing.assert_allclose(odo[0, 3:6], traj.poses[0])
    # Heading = tick difference * tick / b: at most one tick per wheel of error, never accumulating.
    assert np.abs(wrap(odo[:, 5] - truth[:, 2])).max() <= 2 * robot.params.tick_left / B + 1e-9
    assert np.hypot(*(odo[:, 3:5] - truth[:, :2]).T).max() < 2e-3
    # Measured velocities: speed 0.25 m/s on a circle of radius 0.4 m after the start transient.
    assert np.median(odo[100:, 6]) == pytest.approx(0.25, rel=0.02)
    assert np.median(odo[100:, 7]) == pytest.approx(0.25 / 0.4, rel=0.05)


def test_wheel_base_error_heading_drift_sign_and_size():
    """True b = 1.02 b_nominal: the odometry turns 1.02 times as much as the robot did."""
    robot = DiffDriveRobot().with_errors(wheel_base_scale=1.02)
    traj = drive(robot, _circle(), 20.0, np.random.default_rng(0))
    odo = odometry_table(robot, traj, 20.0, 50.0)
    true_turn = np.unwrap(traj.pose_at(odo[:, 0])[:, 2])
    odo_turn = np.unwrap(odo[:, 5])
    total_true, total_odo = true_turn[-1] - true_turn[0], odo_turn[-1] - odo_turn[0]
    assert total_true > 10  # about two laps counter-clockwise
    assert total_odo / total_true == pytest.approx(1.02, abs=1e-3)
    assert total_odo - total_true == pytest.approx(0.02 * total_true, rel=0.05)  # drift > 0 (left turns)


def test_radius_error_scales_distance():
    """True wheels 1% larger than nominal: the odometry under-reports distance by 1/1.01."""
    robot = DiffDriveRobot().with_errors(radius_scale_left=1.01, radius_scale_right=1.01)
    path = PathFollow(np.array([[0.0, 0.0], [2.0, 0.0]]), speed=0.25)
    traj = drive(robot, path, 6.0, np.random.default_rng(0))
    odo = odometry_table(robot, traj, 6.0, 50.0)
    true_x = traj.pose_at(6.0)[0]
    assert true_x > 1.4
    assert odo[-1, 3] == pytest.approx(true_x / 1.01, abs=2 * robot.params.tick_left)
    assert abs(odo[-1, 4]) < 1e-3 and abs(odo[-1, 5]) < 1e-3


def test_random_error_variance_grows_with_distance():
    """Slip e ~ N(0, k |d|) per wheel: the odometry heading error has variance (k_l D_l + k_r D_r) / b^2."""
    k = 1e-4
    robot = DiffDriveRobot().with_errors(k_left=k, k_right=k)
    path = PathFollow(np.array([[0.0, 0.0], [1.5, 0.0]]), speed=0.3)
    errs, pred = [], []
    for seed in range(150):
        traj = drive(robot, path, 4.0, np.random.default_rng(seed))
        odo = odometry_table(robot, traj, 4.0, 25.0)
        errs.append(wrap(odo[-1, 5] - traj.pose_at(4.0)[2]))
        pred.append(k * (np.abs(traj.d_l).sum() + np.abs(traj.d_r).sum()) / B**2)
    assert np.std(errs) == pytest.approx(math.sqrt(np.mean(pred)), rel=0.2)
    assert abs(np.mean(errs)) < 3 * math.sqrt(np.mean(pred) / 150)


def test_drive_is_deterministic_for_a_seed():
    robot = DiffDriveRobot().with_errors(k_left=1e-4, k_right=2e-4)
    a = drive(robot, _circle(), 3.0, np.random.default_rng(5))
    b = drive(robot, _circle(), 3.0, np.random.default_rng(5))
    c = drive(robot, _circle(), 3.0, np.random.default_rng(6))
    assert np.array_equal(a.poses, b.poses) and not np.array_equal(a.poses, c.poses)


def test_trajectory_is_continuous_and_clamped():
    traj = drive(DiffDriveRobot(), _circle(), 2.0, np.random.default_rng(0))
    t = np.linspace(0, 2.0, 2001)
    P = traj.pose_at(t)
    assert np.hypot(*np.diff(P[:, :2], axis=0).T).max() < 0.25 * 0.001 * 1.5  # speed * dt, with slack
    np.testing.assert_allclose(traj.pose_at(-1.0), traj.poses[0])
    np.testing.assert_allclose(traj.pose_at(99.0), traj.poses[-1], atol=1e-12)
