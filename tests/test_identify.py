import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from beaconloc.model.maps import load_map
from beaconloc.model.sensors import LidarModel
from beaconloc.pipeline.identify import IdentifyConfig, identify_global
from beaconloc.pipeline.solvers import observation_array
from tests._sim import ASYM5, ang_diff, simulate


def random_pose(rng):
    return np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.55, 0.55), rng.uniform(-math.pi, math.pi)])


def test_thesis_rectangle_is_ambiguous_two_ways():
    m = load_map("robot-at-factory-lite")
    rng = np.random.default_rng(0)
    for _ in range(30):
        truth = random_pose(rng)
        obs = simulate(truth, (0, 0, 0), m.beacon_xy, 0.005, 0.003, rng)
        hyps = identify_global(obs, m)
        assert len(hyps) == 2
        a, b = hyps
        assert ang_diff(a.pose[2], b.pose[2]) == pytest.approx(math.pi, abs=1e-6)
        np.testing.assert_allclose(a.pose[:2], -b.pose[:2], atol=1e-6)
        assert min(np.hypot(*(h.pose[:2] - truth[:2])) for h in hyps) < 0.02


def test_asym5_unique_correct_ids_with_mounting_and_shuffle():
    m = load_map("robot-at-factory-lite-asym5")
    rng = np.random.default_rng(1)
    mount = (0.15, 0.0, 0.0)
    for _ in range(50):
        truth = random_pose(rng)
        r, phi, cov = simulate(truth, mount, m.beacon_xy, 0.005, 0.003, rng)
        perm = rng.permutation(5)
        hyps = identify_global((r[perm], phi[perm], cov[perm]), m, T_base_laser=mount)
        assert len(hyps) == 1
        h = hyps[0]
        assert np.hypot(*(h.pose[:2] - truth[:2])) < 0.02 and ang_diff(h.pose[2], truth[2]) < 0.03
        np.testing.assert_array_equal(h.beacon_of_obs, perm)
        np.testing.assert_array_equal(h.beacon_ids, m.beacon_ids[perm])
        assert h.n_matched == 5 and h.cov.shape == (3, 3)


def test_clutter_is_labelled_minus_one():
    m = load_map("robot-at-factory-lite-asym5")
    rng = np.random.default_rng(2)
    truth = np.array([0.2, -0.3, 1.0])
    r, phi, cov = simulate(truth, (0, 0, 0), m.beacon_xy, 0.005, 0.003, rng)
    obs = observation_array(r, phi, cov)
    clutter = obs[:3].copy()
    clutter[:, 0] = [0.4, 0.9, 1.3]
    clutter[:, 1] = [0.3, -2.0, 2.9]
    hyps = identify_global(np.vstack([obs, clutter]), m)
    assert len(hyps) == 1
    np.testing.assert_array_equal(hyps[0].beacon_of_obs, [0, 1, 2, 3, 4, -1, -1, -1])
    np.testing.assert_array_equal(hyps[0].beacon_ids[5:], ["", "", ""])


def test_field_from_map_and_override():
    m = load_map("robot-at-factory-lite")
    truth = np.array([0.4, 0.1, -1.0])
    obs = simulate(truth, (0, 0, 0), m.beacon_xy, 0.005, 0.003, np.random.default_rng(3))
    assert len(identify_global(obs, m)) == 2
    half = np.array([[0.0, -0.6], [0.85, -0.6], [0.85, 0.6], [0.0, 0.6]])
    hyps = identify_global(obs, m, config=IdentifyConfig(field=half))
    assert len(hyps) == 1 and np.hypot(*(hyps[0].pose[:2] - truth[:2])) < 0.02
    # a plain array map has no field: both again
    assert len(identify_global(obs, m.beacon_xy)) == 2


def test_visibility_from_lidar_model():
    # A forward 180-degree fan at (0.5, 0, 0) sees only B1 and B4.
    m = load_map("robot-at-factory-lite-asym5")
    truth = np.array([0.5, 0.0, 0.0])
    r, phi, cov = simulate(truth, (0, 0, 0), m.beacon_xy, 0.005, 0.003, np.random.default_rng(4))
    seen = (r[[0, 3]], phi[[0, 3]], cov[[0, 3]])
    no_field = IdentifyConfig(field=np.zeros((0, 2)))
    assert len(identify_global(seen, m, config=no_field)) == 4
    lidar = LidarModel("front", 181, -math.pi / 2, math.pi / 180, 0.05, 6.0, 0.1)
    cfg = IdentifyConfig.for_lidar(lidar, field=np.zeros((0, 2)))
    hyps = identify_global(seen, m, config=cfg)
    assert len(hyps) == 2 and all(h.n_missed == 0 for h in hyps)
    assert min(np.hypot(*(h.pose[:2] - truth[:2])) for h in hyps) < 0.02


def test_empty_and_invalid_inputs():
    m = load_map("robot-at-factory-lite-asym5")
    assert identify_global(np.zeros((0, 5)), m) == []
    obs = observation_array(*simulate([0, 0, 0], (0, 0, 0), ASYM5, 0.005, 0.003)[:2],
                            np.tile([0.005 ** 2, 0.003 ** 2], (5, 1)))
    bad = obs.copy()
    bad[1, 2] = np.nan
    assert identify_global(bad, m) == []
    with pytest.raises(ValueError, match=r"\(N, 5\)"):
        identify_global(np.zeros((3, 4)), m)
    with pytest.raises(ValueError, match="map"):
        identify_global(obs, np.zeros((5, 4)))
    with pytest.raises(ValueError, match="config.field"):
        identify_global(obs, m, config=IdentifyConfig(field=np.zeros((2, 2))))
    with pytest.raises(ValueError, match="T_base_laser"):
        identify_global(obs, m, T_base_laser=(0, 0))


@settings(max_examples=100, deadline=None)
@given(arrays(np.float64, st.tuples(st.integers(0, 7), st.just(5)),
              elements=st.floats(allow_nan=True, allow_infinity=True, width=64)))
def test_arbitrary_observations_never_crash(obs):
    m = load_map("robot-at-factory-lite-asym5")
    for h in identify_global(obs, m):
        assert np.all(np.isfinite(h.pose))
        assert h.n_matched >= 2
        assert ((h.beacon_of_obs >= -1) & (h.beacon_of_obs < 5)).all()


@settings(max_examples=60, deadline=None)
@given(st.integers(3, 9), st.integers(0, 2 ** 32 - 1))
def test_random_layouts_truth_is_always_among_the_hypotheses(n_beacons, seed):
    rng = np.random.default_rng(seed)
    b = rng.uniform(-3, 3, (n_beacons, 2))
    d = np.hypot(*(b[:, None] - b[None]).transpose(2, 0, 1))
    if np.min(d[np.triu_indices(n_beacons, 1)]) < 0.3:
        return  # near-coincident beacons: not a layout anyone builds
    truth = np.array([*rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)])
    mount = (0.1, -0.05, 0.3)
    r, phi, cov = simulate(truth, mount, b, 0.003, 0.002, rng)
    perm = rng.permutation(n_beacons)
    hyps = identify_global((r[perm], phi[perm], cov[perm]), b, T_base_laser=mount)
    assert hyps, "no hypothesis for a fully observed layout"
    assert all(h.n_matched == n_beacons for h in hyps)
    errs = [np.hypot(*(h.pose[:2] - truth[:2])) + ang_diff(h.pose[2], truth[2]) for h in hyps]
    k = int(np.argmin(errs))
    assert errs[k] < 0.05
    np.testing.assert_array_equal(hyps[k].beacon_of_obs, perm)
