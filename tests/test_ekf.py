"""Tests of beaconloc.pipeline.ekf: odometry prediction, gated joint update, consistency, boundary checks."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.pipeline.ekf import (
    DiffDrive,
    Ekf,
    ObsStatus,
    OdometryNoise,
    chi2_gate,
    make_observations,
    predict_observations,
)
from bench.bench_ekf import (
    BEACONS,
    MOUNT,
    make_sequence,
    numpy_predict_arcs,
    numpy_update,
)


def test_predict_ticks_hand_computed():
    robot = DiffDrive(wheel_radius_left=0.03, wheel_radius_right=0.03, wheel_base=0.2, ticks_per_rev=1000)
    ekf = Ekf([1.0, 2.0, 0.5], np.zeros(3), robot=robot)
    tick = 2 * math.pi * 0.03 / 1000
    assert ekf.predict_ticks(500, 700)
    dl, dr = 500 * tick, 700 * tick
    d, dth = (dl + dr) / 2, (dr - dl) / 0.2
    a = 0.5 + dth / 2
    np.testing.assert_allclose(ekf.pose, [1 + d * math.cos(a), 2 + d * math.sin(a), 0.5 + dth], atol=1e-14)
    assert np.all(np.linalg.eigvalsh(ekf.cov) >= 0)
    assert ekf.cov[2, 2] > 0


def test_nonfinite_odometry_refused_state_unchanged():
    ekf = Ekf([0, 0, 0], [1e-4, 1e-4, 1e-4])
    before = ekf.pose.copy(), ekf.cov.copy()
    assert not ekf.predict_ticks(float("nan"), 3)
    assert not ekf.predict_arcs(0.1, float("inf"))
    assert not ekf.predict_velocity(0.1, 0.0, -1.0)
    np.testing.assert_array_equal(ekf.pose, before[0])
    np.testing.assert_array_equal(ekf.cov, before[1])


def test_velocity_prediction_moves_along_heading():
    ekf = Ekf([0, 0, math.pi / 2], np.zeros((3, 3)))
    assert ekf.predict_velocity(0.5, 0.0, 2.0)
    np.testing.assert_allclose(ekf.pose, [0, 1.0, math.pi / 2], atol=1e-12)
    # Along the heading (y): sigma_v^2 dt. Across (x): the turn error at the midpoint, (d/2)^2 sigma_omega^2 dt.
    assert ekf.cov[1, 1] == pytest.approx(0.02 ** 2 * 2.0)
    assert ekf.cov[0, 0] == pytest.approx(0.25 * 0.02 ** 2 * 2.0)
    assert ekf.cov[2, 2] == pytest.approx(0.02 ** 2 * 2.0)


def test_batch_matches_plain_numpy_ekf():
    arcs, obs, lms = make_sequence(300, seed=3)
    obs[50, 2, 0] += 0.4  # an outlier that both must gate
    x0, P0 = np.array([0.0, -0.3, 0.0]), np.diag([4e-4, 4e-4, 4e-4])
    ekf = Ekf(x0, P0, odometry_noise=OdometryNoise(2e-4, 2e-4, 0.0))
    poses, covs, nis, status, ok = ekf.run_arcs(arcs, obs, lms, MOUNT, 9.21)
    assert ok.all()
    assert status[50, 2] == ObsStatus.GATED
    x, P = x0, P0
    b = DiffDrive().wheel_base
    for k in range(300):
        x, P = numpy_predict_arcs(x, P, arcs[k, 0], arcs[k, 1], b, 2e-4, 2e-4)
        x, P, nis_ref, used = numpy_update(x, P, obs[k], lms[k], MOUNT, 9.21)
        np.testing.assert_allclose(nis[k], nis_ref, rtol=1e-8, atol=1e-10)
        np.testing.assert_array_equal(status[k] == ObsStatus.USED, used)
    np.testing.assert_allclose(poses[-1], x, atol=1e-10)
    np.testing.assert_allclose(covs[-1], P, atol=1e-14)
    np.testing.assert_allclose(ekf.pose, poses[-1])


def test_monte_carlo_nees_and_error_bounded():
    runs, steps = 30, 200
    nees = np.zeros(steps)
    for run in range(runs):
        arcs, obs, lms = make_sequence(steps, seed=100 + run)
        obs[np.arange(steps) % 4 != 3] = np.nan  # observations every 4th step only
        truth = _truth(arcs.shape[0])
        rng = np.random.default_rng(run)
        ekf = Ekf(np.array([0.0, -0.3, 0.0]) + 0.02 * rng.standard_normal(3), np.diag([4e-4] * 3),
                  odometry_noise=OdometryNoise(2e-4, 2e-4, 0.0))
        poses, covs, *_ = ekf.run_arcs(arcs, obs, np.where(np.isnan(obs[..., :2]), np.nan, lms), MOUNT, 16.0)
        e = poses - truth
        e[:, 2] = (e[:, 2] + np.pi) % (2 * np.pi) - np.pi
        nees += np.einsum("ki,ki->k", e, np.linalg.solve(covs, e[..., None])[..., 0]) / runs
        assert np.max(np.hypot(e[:, 0], e[:, 1])) < 0.08
    lo, hi = chi2_gate(0.975, 3 * runs) / runs, chi2_gate(0.025, 3 * runs) / runs
    assert np.mean((nees >= lo) & (nees <= hi)) >= 0.85, (lo, hi, nees.mean())


def _truth(steps):
    """The noise-free path of bench.bench_ekf.make_sequence."""
    b = DiffDrive().wheel_base
    x = np.array([0.0, -0.3, 0.0])
    out = np.empty((steps, 3))
    for i in range(steps):
        dl, dr = 0.008 + 0.002 * np.sin(0.03 * i), 0.0105
        d, dth = 0.5 * (dl + dr), (dr - dl) / b
        a = x[2] + 0.5 * dth
        x = np.array([x[0] + d * np.cos(a), x[1] + d * np.sin(a), (x[2] + dth + np.pi) % (2 * np.pi) - np.pi])
        out[i] = x
    return out


def test_update_statuses_and_nis():
    truth = np.array([0.1, 0.0, 0.2])
    z, _ = predict_observations(truth, MOUNT, BEACONS)
    obs = make_observations(z[:, 0], z[:, 1], 0.01, 0.01)
    obs[1, 0] += 0.5                      # outlier -> gated
    obs = np.vstack([obs, [np.nan, np.nan, 1e-4, 0, 1e-4]])  # nothing measured -> invalid
    lms = np.vstack([BEACONS, [0.0, 0.0]])
    ekf = Ekf(truth + [0.02, -0.01, 0.01], [4e-4, 4e-4, 4e-4])
    r = ekf.update(obs, lms, MOUNT, gate=chi2_gate(0.01))
    assert r.n_used == 3 and r.n_rejected == 1 and r.n_invalid == 1
    assert list(r.status) == [0, 1, 0, 0, 2]
    assert r.nis[1] > 9.21 and np.isnan(r.nis[4])
    assert np.linalg.norm(ekf.pose[:2] - truth[:2]) < 0.01


def test_shape_and_value_errors():
    with pytest.raises(ValueError, match="3 numbers"):
        Ekf([0, 0], np.eye(3))
    with pytest.raises(ValueError, match="finite"):
        Ekf([0, 0, np.nan], np.eye(3))
    with pytest.raises(ValueError, match=r"\(3, 3\)"):
        Ekf([0, 0, 0], np.eye(2))
    with pytest.raises(ValueError, match="symmetric"):
        Ekf([0, 0, 0], -np.eye(3))
    ekf = Ekf([0, 0, 0], np.eye(3) * 1e-2)
    with pytest.raises(ValueError, match=r"\(n, 5\)"):
        ekf.update(np.zeros((2, 4)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="landmarks"):
        ekf.update(np.zeros((2, 5)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="gate"):
        ekf.update(np.zeros((0, 5)), np.zeros((0, 2)), gate=-1)
    with pytest.raises(ValueError, match="wheel_base"):
        DiffDrive(wheel_base=0.0)
    with pytest.raises(ValueError, match="arcs"):
        ekf.run_arcs(np.zeros((3, 3)), np.zeros((3, 1, 5)), np.zeros((3, 1, 2)))
    assert ekf.update(np.zeros((0, 5)), np.zeros((0, 2))).n_used == 0


finite_or_bad = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                          st.floats(min_value=-10, max_value=10))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(*[finite_or_bad] * 7), min_size=0, max_size=6),
       st.tuples(finite_or_bad, finite_or_bad))
def test_arbitrary_input_never_corrupts_state(rows, ticks):
    ekf = Ekf([0.1, 0.2, 0.3], [1e-3, 1e-3, 1e-3])
    ekf.predict_ticks(*ticks)
    a = np.array(rows, dtype=float).reshape(-1, 7)
    ekf.update(a[:, :5], a[:, 5:7], MOUNT, 9.21)
    assert np.all(np.isfinite(ekf.pose)) and np.all(np.isfinite(ekf.cov))
    P = ekf.cov
    assert np.allclose(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) >= -1e-9 * max(1.0, np.abs(P).max()))  # PSD up to rounding
