import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from beaconloc.model.sensors import RangeNoise
from beaconloc.pipeline import solvers
from tests._sim import ASYM5, RECT, ang_diff, predict, simulate

MOUNTS = [(0.0, 0.0, 0.0), (0.15, 0.0, 0.0), (0.0, 0.06, math.pi / 2)]


@pytest.mark.parametrize("mount", MOUNTS)
def test_solve_pose_noise_free_with_mounting(mount):
    truth = np.array([0.3, -0.2, 2.5])
    r, phi, cov = simulate(truth, mount, ASYM5, 0.005, 0.003)
    res = solvers.solve_pose(r, phi, cov, ASYM5, T_base_laser=mount)
    assert res.ok
    np.testing.assert_allclose(res.pose[:2], truth[:2], atol=1e-9)
    assert ang_diff(res.pose[2], truth[2]) < 1e-9
    assert res.cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(res.cov) > 0)
    assert res.n_used == 5 and res.cost < 1e-12
    # (N, 2) variances are the same as diagonal blocks
    res2 = solvers.solve_pose(r, phi, np.stack([cov[:, 0, 0], cov[:, 1, 1]], 1), ASYM5, T_base_laser=mount)
    np.testing.assert_allclose(res2.pose, res.pose, atol=1e-12)


def test_hand_computed_two_beacons():
    # robot at (1, 2) facing +y sees (1, 3) ahead at 1 m and (0, 2) to its left at 1 m
    res = solvers.solve_pose([1.0, 1.0], [0.0, math.pi / 2], np.full((2, 2), 1e-4), [[1, 3], [0, 2]])
    assert res.ok
    np.testing.assert_allclose(res.pose, [1.0, 2.0, math.pi / 2], atol=1e-12)
    cf = solvers.closed_form_pose([1.0, 1.0], [0.0, math.pi / 2], [[1, 3], [0, 2]])
    np.testing.assert_allclose(cf.pose, [1.0, 2.0, math.pi / 2], atol=1e-12)


def test_batch_matches_single_and_monte_carlo_reaches_crlb():
    rng = np.random.default_rng(0)
    truth = np.array([0.25, -0.15, 0.6])
    mount = (0.15, 0.0, 0.0)
    P, sr, sp = 1500, 0.005, 0.004
    r0, phi0 = predict(truth, mount, RECT)
    r = r0 + sr * rng.standard_normal((P, 4))
    phi = phi0 + sp * rng.standard_normal((P, 4))
    cov = np.broadcast_to(np.array([sr ** 2, sp ** 2]), (P, 4, 2))
    obs = solvers.observation_array(r, phi, cov)
    batch = solvers.solve_pose_batch(obs, RECT, mount)
    assert batch.ok.all() and batch.pose.shape == (P, 3)
    single = solvers.solve_pose(r[7], phi[7], cov[7], RECT, mount)
    np.testing.assert_allclose(single.pose, batch.pose[7], atol=1e-12)
    bound = solvers.crlb(truth, RECT, mount, sigma_range=sr, sigma_bearing=sp)
    assert bound.ok
    err = batch.pose[:, :2] - truth[:2]
    rmse_pos = np.sqrt(np.mean(np.sum(err ** 2, 1)))
    rmse_th = np.sqrt(np.mean(ang_diff(batch.pose[:, 2], truth[2]) ** 2))
    assert rmse_pos / bound.position_rmse == pytest.approx(1.0, abs=0.1)
    assert rmse_th / bound.heading_rmse == pytest.approx(1.0, abs=0.1)


def test_batch_with_initial_and_per_problem_beacons():
    truths = np.array([[0.1, 0.2, 0.3], [-0.4, 0.1, -2.0]])
    obs, bs = [], []
    for k, t in enumerate(truths):
        b = RECT if k == 0 else ASYM5[1:]
        r, phi, cov = simulate(t, (0, 0, 0), b, 0.005, 0.003)
        obs.append(solvers.observation_array(r, phi, cov))
        bs.append(b)
    res = solvers.solve_pose_batch(np.stack(obs), np.stack(bs), initial=truths + [0.05, -0.05, 0.1])
    assert res.ok.all()
    np.testing.assert_allclose(res.pose, truths, atol=1e-9)


def test_degenerate_and_bad_values_give_ok_false():
    r, phi, cov = simulate([0.1, 0.1, 0.1], (0, 0, 0), RECT, 0.005, 0.003)
    bad = cov.copy()
    bad[0, 0, 0] = np.nan
    assert not solvers.solve_pose(r, phi, bad, RECT).ok
    assert not solvers.solve_pose(np.where(np.arange(4) == 1, np.inf, r), phi, cov, RECT).ok
    assert not solvers.solve_pose(r, np.full(4, np.nan), cov, RECT).ok  # heading unobservable
    assert not solvers.solve_pose(r[:1], phi[:1], cov[:1], RECT[:1]).ok
    assert not solvers.solve_pose(r, phi, cov, RECT, initial=(np.nan, 0, 0)).ok
    res = solvers.solve_pose(r, phi, cov, RECT)
    assert res.ok


@pytest.mark.parametrize("call, msg", [
    (lambda: solvers.solve_pose([1, 2], [0, 1, 2], np.ones((2, 2)), RECT[:2]), "same shape"),
    (lambda: solvers.solve_pose([1, 2], [0, 1], np.ones((3, 2)), RECT[:2]), "cov: expected shape"),
    (lambda: solvers.solve_pose([1, 2], [0, 1], np.ones((2, 2)), RECT), r"beacons_xy: expected shape \(2, 2\)"),
    (lambda: solvers.solve_pose([1, 2], [0, 1], np.ones((2, 2)), RECT[:2], T_base_laser=(0, 0)), "T_base_laser"),
    (lambda: solvers.solve_pose([1, 2], [0, 1], np.ones((2, 2)), RECT[:2], initial=(0, 0)), "initial"),
    (lambda: solvers.solve_pose_batch(np.ones((2, 3, 4)), RECT[:3]), r"\(P, N, 5\)"),
    (lambda: solvers.total_triangulate([0, 1], RECT[:3]), r"bearings: expected shape \(3,\)"),
    (lambda: solvers.crlb([0, 0, 0], RECT, sigma_range=[1, 2]), "sigma_range"),
    (lambda: solvers.gdop([[0, 0, 0]], RECT), "points"),
    (lambda: solvers.solve_pose(["a", "b"], [0, 1], np.ones((2, 2)), RECT[:2]), "ranges"),
])
def test_shape_errors(call, msg):
    with pytest.raises(ValueError, match=msg):
        call()


def test_total_and_triangulate_ls_against_truth():
    rng = np.random.default_rng(1)
    for _ in range(20):
        truth = np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.55, 0.55), rng.uniform(-math.pi, math.pi)])
        mount = (0.0, 0.06, math.pi / 2)
        r, phi = predict(truth, mount, ASYM5)
        t = solvers.total_triangulate(phi[[0, 2, 4]], ASYM5[[0, 2, 4]], mount)
        assert t.ok and t.inv_abs_d > 0
        np.testing.assert_allclose(t.pose[:2], truth[:2], atol=1e-8)
        ls = solvers.triangulate_ls(phi, 1e-6, ASYM5, mount)
        assert ls.ok
        np.testing.assert_allclose(ls.pose[:2], truth[:2], atol=1e-8)
    batch = solvers.total_triangulate_batch(np.zeros((2, 3)), RECT[:3])  # equal bearings: no solution
    assert not batch.ok.any()


def test_trilaterate_and_gdop():
    r = np.hypot(*(RECT - [0.2, 0.1]).T)
    t = solvers.trilaterate(r, RECT)
    assert t.ok
    np.testing.assert_allclose(t.p, [0.2, 0.1], atol=1e-12)
    g = solvers.trilaterate(r, RECT, var_range=1e-4, refine=True)
    assert g.ok and g.cov[0, 0] > 0
    # the range-only bound is sigma * GDOP
    assert math.sqrt(np.trace(g.cov)) == pytest.approx(0.01 * solvers.gdop([0.2, 0.1], RECT), rel=1e-9)
    assert not solvers.trilaterate([1, 2, 3], [[0, 0], [1, 1], [2, 2]]).ok  # collinear
    assert math.isnan(solvers.gdop([0.5, 0], [[0, 0], [1, 0]]))


def test_crlb_noise_model_and_rmse_helpers():
    pose = np.array([0.1, -0.2, 0.4])
    noise = RangeNoise.simtwo()
    b = solvers.crlb(pose, RECT, (0.0, 0.0, 0.0), noise=noise, sigma_bearing=0.002)
    r, _ = predict(pose, (0, 0, 0), RECT)
    b2 = solvers.crlb(pose, RECT, sigma_range=noise.sigma(r), sigma_bearing=0.002)
    np.testing.assert_allclose(b.cov, b2.cov, rtol=1e-12)
    assert b.position_rmse == pytest.approx(math.sqrt(b.cov[0, 0] + b.cov[1, 1]))
    assert b.heading_rmse == pytest.approx(math.sqrt(b.cov[2, 2]))
    assert not solvers.crlb(pose, RECT, sigma_range=0.01).ok  # no bearing: heading not observable
    assert not solvers.crlb(pose, RECT, sigma_range=0.0, sigma_bearing=0.01).ok
    many = solvers.crlb_batch(np.tile(pose, (5, 1)), RECT, sigma_range=0.01, sigma_bearing=0.002)
    assert many.ok.all() and many.position_rmse.shape == (5,)


finite_or_not = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=150, deadline=None)
@given(arrays(np.float64, (4, 5), elements=finite_or_not), arrays(np.float64, (4, 2), elements=finite_or_not))
def test_arbitrary_input_never_crashes_and_ok_means_finite(obs, beacons):
    res = solvers.solve_pose_batch(obs[None], beacons)
    if res.ok[0]:
        assert np.all(np.isfinite(res.pose[0])) and np.all(np.isfinite(res.cov[0]))
        assert res.cost[0] >= 0
    tri = solvers.trilaterate_batch(obs[None], beacons, refine=True)
    if tri.ok[0]:
        assert np.all(np.isfinite(tri.p[0]))
    tl = solvers.triangulate_ls_batch(obs[None], beacons)
    if tl.ok[0]:
        assert np.all(np.isfinite(tl.pose[0]))


@settings(max_examples=80, deadline=None)
@given(st.integers(2, 8), st.integers(0, 2 ** 32 - 1))
def test_random_layouts_noise_free_recovery(n, seed):
    rng = np.random.default_rng(seed)
    b = rng.uniform(-5, 5, (n, 2))
    truth = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-math.pi, math.pi)])
    mount = tuple(rng.uniform(-0.2, 0.2, 2)) + (rng.uniform(-math.pi, math.pi),)
    r, phi = predict(truth, mount, b)
    if r.min() < 0.05 or np.ptp(b, axis=0).max() < 0.1:
        return
    res = solvers.solve_pose(r, phi, np.tile([1e-4, 1e-6], (n, 1)), b, T_base_laser=mount)
    assert res.ok
    np.testing.assert_allclose(res.pose[:2], truth[:2], atol=1e-7)
    assert ang_diff(res.pose[2], truth[2]) < 1e-7
