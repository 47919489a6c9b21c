"""Tests of beaconloc.pipeline.associate: gated joint (JCBB) association with a prior pose."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.model.maps import Beacon
from beaconloc.pipeline.associate import associate
from beaconloc.pipeline.ekf import make_observations, predict_observations

RECT = np.array([[-0.9, -0.65], [0.9, -0.65], [0.9, 0.65], [-0.9, 0.65]])


def observe(truth, beacons, mount=(0, 0, 0), sigma=0.01):
    z, _ = predict_observations(truth, mount, beacons)
    return make_observations(z[:, 0], z[:, 1], sigma, sigma)


def test_close_beacons_not_swapped_where_nearest_neighbour_would():
    beacons = np.array([[2.0, 0.0], [2.0, 0.1], [-1.0, 1.5], [-1.0, -1.5]])
    truth, prior = [0, 0, 0], [0, 0, 0.04]  # heading error 0.04 rad: 8 cm sideways at 2 m
    cov = np.diag([0.03 ** 2, 0.03 ** 2, 0.05 ** 2])
    obs = observe(truth, beacons)
    # Hand check of the premise: from the prior, A's observation is nearer (in NIS) to B.
    z_prior, _ = predict_observations(prior, (0, 0, 0), beacons[:2])
    assert abs(obs[0, 1] - z_prior[1, 1]) < abs(obs[0, 1] - z_prior[0, 1])
    alone = associate(obs[:1], beacons[:2], prior, cov, max_passes=1)
    assert alone.beacon.tolist() == [1]
    joint = associate(obs, beacons, prior, cov)
    assert joint.beacon.tolist() == [0, 1, 2, 3]
    assert joint.dof == 8 and not joint.budget_exhausted


def test_clutter_missing_beacon_and_ids():
    beacons = [Beacon(11, *RECT[0], 0.05), Beacon(12, *RECT[1], 0.05), Beacon(13, *RECT[2], 0.05),
               Beacon(14, *RECT[3], 0.05)]
    truth = np.array([-0.2, 0.15, -0.4])
    seen = np.array([RECT[1], [0.0, 0.0], RECT[3], RECT[2]])  # beacon 11 missing, clutter at the centre
    obs = observe(truth, seen, mount=(0.05, 0, 0))
    a = associate(obs, beacons, truth + [0.02, -0.015, 0.02], [0.03 ** 2] * 3, T_base_laser=(0.05, 0, 0))
    assert a.beacon.tolist() == [1, -1, 3, 2]
    assert a.ids.tolist() == ["12", "", "14", "13"]
    assert np.isnan(a.nis[1]) and a.n_paired == 3


def test_large_prior_unambiguous():
    beacons = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 3.0], [0.0, 2.0], [2.0, 3.5]])
    truth = np.array([1.5, 1.2, 2.0])
    order = [3, 0, 4, 2, 1]
    obs = observe(truth, beacons[order])
    a = associate(obs, beacons, truth + [0.25, -0.3, 0.2], [0.25, 0.25, 0.09])
    assert a.beacon.tolist() == order


def test_boundary_errors():
    obs = observe([0, 0, 0], RECT)
    with pytest.raises(ValueError, match=r"\(m, 2\)"):
        associate(obs, np.zeros((4, 3)), [0, 0, 0], np.eye(3))
    with pytest.raises(ValueError, match=r"\(n, 5\)"):
        associate(obs[:, :4], RECT, [0, 0, 0], np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        associate(obs, RECT, [0, np.inf, 0], np.eye(3))
    with pytest.raises(ValueError, match="covariance"):
        associate(obs, RECT, [0, 0, 0], -np.eye(3))
    with pytest.raises(ValueError, match="gate"):
        associate(obs, RECT, [0, 0, 0], np.eye(3), gate=float("nan"))
    assert associate(np.zeros((0, 5)), RECT, [0, 0, 0], np.eye(3)).beacon.size == 0
    assert associate(obs, np.zeros((0, 2)), [0, 0, 0], np.eye(3)).beacon.tolist() == [-1] * 4


@settings(max_examples=60, deadline=None)
@given(st.floats(-0.6, 0.6), st.floats(-0.4, 0.4), st.floats(-3.1, 3.1), st.permutations(range(4)),
       st.floats(-0.03, 0.03), st.floats(-0.03, 0.03))
def test_random_pose_and_order_recovered(x, y, th, perm, ex, eth):
    truth = np.array([x, y, th])
    obs = observe(truth, RECT[list(perm)], mount=(0.1, 0.0, 0.0))
    a = associate(obs, RECT, truth + [ex, -ex, eth], [0.04 ** 2] * 3, T_base_laser=(0.1, 0, 0))
    assert a.beacon.tolist() == list(perm)
