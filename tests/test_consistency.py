"""The covariance as a promise (issue 16): the a posteriori variance factor of a single-scan fix
(``beaconloc.pipeline.localizer.variance_factor``) and the tracker's adaptive measurement noise
(``TrackerSettings.adapt_noise``) are 1 on data that matches the given noise and grow to a known
injected noise 3x the given sigma."""
import math
from dataclasses import replace

import numpy as np
import pytest

from beaconloc.jobs.demo import odometry6, simulate_demo
from beaconloc.model.maps import load_map
from beaconloc.model.sensors import RangeNoise, lidar_preset
from beaconloc.pipeline.detect import DetectorConfig
from beaconloc.pipeline.localizer import Localizer, LocalizerSettings, chi2_quantile, variance_factor
from beaconloc.pipeline.tracker import TrackerSettings, track_recording
from beaconloc.sim.simulator import World, simulate_scan


def _binomial_tail(n: int, p: float, k: int) -> float:
    """P(X >= k) for X ~ Binomial(n, p)."""
    return 1.0 - sum(math.comb(n, i) * p ** i * (1 - p) ** (n - i) for i in range(k))


def _max_outside(n: int, p: float = 0.001, alpha: float = 1e-3) -> int:
    """The largest count of rows outside their 99.9 % ellipse that a consistent covariance gives with
    probability >= 1 - alpha (the binomial bound the Monte-Carlo is judged against)."""
    k = 0
    while _binomial_tail(n, p, k + 1) > alpha:
        k += 1
    return k


def test_chi2_quantile_matches_tables():
    # chi-square 95 % quantiles from tables: dof 1 3.841, 3 7.815, 10 18.307, 50 67.505
    for dof, q in ((1, 3.841), (3, 7.815), (10, 18.307), (50, 67.505)):
        assert chi2_quantile(0.95, dof) == pytest.approx(q, rel=0.03)


def test_variance_factor_is_one_when_residuals_fit_and_the_estimate_beyond():
    # residuals at their expectation (chi2 = dof) pass both tests: exactly 1
    assert variance_factor(40.0, 40, 3.0, 3) == 1.0
    # below expectation: never deflated
    assert variance_factor(10.0, 40, 0.5, 3) == 1.0
    # rays 9x their expectation, beacons consistent with that: k = chi2_r / dof_r
    assert variance_factor(360.0, 40, 27.0, 3) == pytest.approx(9.0)
    # rays fine, the beacons 20 on 1 dof (map error): shrunk by the prior nu0 = 3, (3 + 20) / (3 + 1)
    assert variance_factor(40.0, 40, 20.0, 1) == pytest.approx(23.0 / 4.0)
    # no redundancy at a level: that level does not count
    assert variance_factor(0.0, 0, 0.0, 0) == 1.0


def _single_scans(noise_scale: float, n: int = 200, seed: int = 3):
    m = load_map("robot-at-factory-lite-asym5")
    lid = lidar_preset("simtwo").with_(noise=RangeNoise(constant=0.005))
    truth_lidar = lid.with_(noise=RangeNoise(constant=0.005 * noise_scale))
    det = replace(DetectorConfig.for_lidar(lid, float(m.beacon_radii[0])), max_residual=math.inf)
    world = World.from_map(m)
    # a robot standing still (no skew term): the variance factor alone
    locs = [Localizer(m, lid, LocalizerSettings(scale_covariance=on, max_speed=0.0, max_omega=0.0), detector=det)
            for on in (False, True)]
    rng = np.random.default_rng(seed)
    k, out = [], [0, 0]
    for _ in range(n):
        p = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4), rng.uniform(-math.pi, math.pi)])
        scan, _ = simulate_scan(world, truth_lidar, p, rng=rng)
        for i, loc in enumerate(locs):
            f = loc.localize(scan, prior=p)
            assert f.status == "ok"
            e = f.pose - p
            e[2] = math.remainder(e[2], 2 * math.pi)
            out[i] += float(e @ np.linalg.solve(f.cov, e)) > 16.266
            if i == 1:
                k.append(f.variance_factor)
    return np.array(k), out


def test_single_scan_variance_factor_is_one_on_consistent_data():
    k, out = _single_scans(1.0)
    assert np.median(k) == 1.0                   # most scans pass both tests: untouched
    assert 1.0 <= k.mean() < 1.3                 # the rest fluctuate a little above 1
    assert out[1] <= out[0]                      # never less covered than the fit's own covariance


def test_single_scan_variance_factor_matches_an_injected_noise_3x():
    k, out = _single_scans(3.0)
    # the variance (not the sigma) is 9x the given one
    assert 7.0 < np.median(k) < 12.0
    # the fit's covariance leaves most scans outside their 99.9 % ellipse; scaled, few
    assert out[0] > 80 and out[1] < 25


def _tracker_rows(noise_scale: float, adapt: bool, runs: int = 4, seconds: float = 10.0):
    m = load_map("robot-at-factory-lite")
    lidar = lidar_preset("simtwo")
    nz = lidar.noise
    truth_lidar = lidar.with_(noise=replace(nz, constant=noise_scale * nz.constant,
                                            proportional=noise_scale * nz.proportional,
                                            exp_scale=noise_scale * nz.exp_scale))
    # a noisier sensor than said: the detector's residual gate opened, or it would reject its beacons
    det = replace(DetectorConfig.for_lidar(lidar, float(m.beacon_radii[0])), max_residual=math.inf) \
        if noise_scale != 1.0 else None
    settings = TrackerSettings(adapt_noise=adapt, detector=det)
    q, lam, err = [], [], []
    for i in range(runs):
        sim = simulate_demo(seconds, seed=200 + i, m=m, lidar=truth_lidar)
        rows = list(track_recording(sim.scans, odometry6(sim), m, lidar, settings, initial_pose=sim.truth[0, 1:]))
        for r, t in zip(rows, sim.truth[:, 1:]):
            assert r.status == "ok" or not adapt     # R as given, a 3x noisier sensor loses the track
            if r.status != "ok":
                continue
            e = np.array([r.x - t[0], r.y - t[1], math.remainder(r.theta - t[2], 2 * math.pi)])
            q.append(float(e @ np.linalg.solve(r.cov, e)))
            lam.append(r.noise_scale)
            err.append(math.hypot(e[0], e[1]))
    return np.array(q), np.array(lam), np.array(err)


def test_tracker_noise_scale_is_one_on_consistent_data():
    q, lam, _ = _tracker_rows(1.0, adapt=True)
    assert np.mean(lam == 1.0) > 0.8
    assert np.count_nonzero(q > 16.266) <= _max_outside(q.size)


def test_tracker_noise_scale_grows_to_an_injected_noise_3x_and_holds_its_promise():
    q0, _, e0 = _tracker_rows(3.0, adapt=False, runs=1)
    q, lam, e = _tracker_rows(3.0, adapt=True)
    assert np.mean(q0 > 16.266) > 0.2             # R as given: the covariance is far too small
    assert 6.0 < np.median(lam[len(lam) // 4:]) < 13.0   # lambda ~ 9 = 3^2 after its start-up
    assert np.count_nonzero(q > 16.266) <= _max_outside(q.size)
    assert np.sqrt(np.mean(e ** 2)) < 0.01         # and the tracker keeps the pose (mm level)


def test_single_scan_covariance_holds_with_grazing_rays():
    # The fit's own covariance (no variance factor) with the exact noise, 10 mm on every ray: rays that
    # graze their beacon make the linearised covariance too tight (4.5 % of fixes outside their 99.9 %
    # ellipse before the second-order term of cpp/src/refine.cpp; 0.75 % with it, at 60 poses x 40).
    m = load_map("robot-at-factory-lite-asym5")
    lid = lidar_preset("simtwo").with_(noise=RangeNoise(constant=0.01))
    det = replace(DetectorConfig.for_lidar(lid, float(m.beacon_radii[0])), max_residual=math.inf)
    world = World.from_map(m)
    loc = Localizer(m, lid, LocalizerSettings(scale_covariance=False, max_speed=0.0, max_omega=0.0), detector=det)
    rng = np.random.default_rng(11)
    q = []
    for _ in range(50):
        p = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4), rng.uniform(-math.pi, math.pi)])
        for _ in range(16):
            scan, _ = simulate_scan(world, lid, p, rng=rng)
            f = loc.localize(scan, prior=p)
            if f.status != "ok":                     # (1 in ~2,000 at this noise: no fix)
                continue
            e = p - f.pose
            e[2] = math.remainder(e[2], 2 * math.pi)
            q.append(float(e @ np.linalg.solve(f.cov, e)))
    q = np.array(q)
    assert q.size >= 790
    assert np.mean(q > 16.266) <= 0.02                  # the target, on the fit's covariance alone
    assert 2.5 < np.mean(np.sort(q)[:int(0.99 * q.size)]) < 3.4   # and not bought by inflating it: NEES ~ 3


def test_a_ray_at_the_tangent_does_not_make_a_fix_uninformative():
    """Regression: two scans of eval_identification's asym5 grid (seed 0, scans 397 and 1713) had a ray
    microns from a beacon's tangent; its uncapped second-order variance made the fix's covariance
    uninformative, so the scan had no fix. The term is capped at R^2 (cpp/src/refine.cpp)."""
    m = load_map("robot-at-factory-lite-asym5")
    lid = lidar_preset("simtwo")
    world, loc = World.from_map(m), Localizer(m, lid)
    rng = np.random.default_rng(0)
    x0, x1, y0, y1 = m.field.bounds
    k, fixes = 0, {}
    for x in np.arange(x0 + 0.05, x1, 0.1):
        for y in np.arange(y0 + 0.05, y1, 0.1):
            for h in np.arange(12) * 2 * math.pi / 12:
                pose = np.array([x, y, h])
                scan, _ = simulate_scan(world, lid, pose, rng=rng)
                if k in (397, 1713):
                    fixes[k] = (pose, loc.localize(scan))
                k += 1
                if k > 1713:
                    break
    for pose, f in fixes.values():
        assert f.status == "ok" and np.hypot(*(f.pose[:2] - pose[:2])) < 0.005
        # informative, though pessimistic: the sandwich covariance of a fit that still trusts the
        # grazing ray (up to 0.7 m position sigma for errors under 1 mm, on these 2 of the grid's 2448
        # fixes; every other fix of the grid has a position sigma under 1 cm, median 1.04 mm)
        assert np.all(np.isfinite(f.cov)) and np.linalg.eigvalsh(f.cov).min() > 0 and f.cov[2, 2] < 0.04
