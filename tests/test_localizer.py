"""The single-scan pipeline end to end: simulator -> Localizer -> pose, status, errors."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.model.maps import Box, Cylinder, load_map, map_from_dict
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import RangeNoise, lidar_preset
from beaconloc.pipeline.localizer import Localizer, LocalizerSettings
from beaconloc.sim.simulator import World, simulate_scan


def _poses(rng, n, m):
    x0, x1, y0, y1 = m.field.bounds
    return np.column_stack([rng.uniform(x0 + 0.1, x1 - 0.1, n), rng.uniform(y0 + 0.1, y1 - 0.1, n),
                            rng.uniform(-math.pi, math.pi, n)])


def _err(a, b):
    return math.hypot(a[0] - b[0], a[1] - b[1]), abs(math.remainder(a[2] - b[2], 2 * math.pi))


def test_noise_free_asymmetric_layout_is_exact_and_unique():
    m = load_map("robot-at-factory-lite-asym5")
    lid = lidar_preset("simtwo").with_(noise=RangeNoise())
    world, loc = World.from_map(m), Localizer(m, lid)
    for pose in _poses(np.random.default_rng(3), 40, m):
        fix = loc.localize(simulate_scan(world, lid, pose, rng=0)[0])
        assert fix.status == "ok" and fix.n_hypotheses == 1
        dp, dt = _err(fix.pose, pose)
        assert dp < 1e-6 and dt < 1e-6


def test_symmetric_rectangle_is_ambiguous_until_a_prior_resolves_it():
    m = load_map("robot-at-factory-lite")
    lid = lidar_preset("simtwo")
    world, loc = World.from_map(m), Localizer(m, lid)
    rng = np.random.default_rng(5)
    for pose in _poses(rng, 20, m):
        scan = simulate_scan(world, lid, pose, rng=rng)[0]
        fix = loc.localize(scan)
        assert fix.status == "ambiguous" and fix.n_hypotheses == 2
        # the row holds one of the two twins, each a proper pose explaining the scan
        twin = np.array([-pose[0], -pose[1], pose[2] + math.pi])
        assert min(_err(fix.pose, pose)[0], _err(fix.pose, twin)[0]) < 0.02
        prior = pose + rng.normal(0, [0.1, 0.1, 0.3])
        fixed = loc.localize(scan, prior=prior)
        assert fixed.status == "ok"
        dp, dt = _err(fixed.pose, pose)
        assert dp < 0.01 and dt < math.radians(1)


def test_clutter_never_gives_a_confident_wrong_pose():
    m0 = load_map("robot-at-factory-lite-asym5")
    clutter = [Cylinder(0.3, 0.2, 0.12), Cylinder(-0.4, -0.1, 0.02), Box(0.0, -0.3, 0.15, 0.1, 0.4),
               Box(-0.5, 0.35, 0.05, 0.05, 0.0)]
    lid = lidar_preset("simtwo")
    world, loc = World.from_map(m0, clutter=clutter), Localizer(m0, lid)
    rng = np.random.default_rng(11)
    n_ok = n = 0
    for pose in _poses(rng, 60, m0):
        if min(math.hypot(pose[0] - c.x, pose[1] - c.y) for c in clutter) < 0.2:
            continue
        n += 1
        fix = loc.localize(simulate_scan(world, lid, pose, rng=rng)[0])
        # where clutter hides the fifth beacon the rest is a rectangle: ambiguous is the honest answer
        assert fix.status in ("ok", "ambiguous")
        if fix.status == "ok":
            n_ok += 1
            dp, dt = _err(fix.pose, pose)
            assert dp < 0.03 and dt < math.radians(2), (pose, fix.pose)
    assert n_ok >= 0.6 * n


def test_laser_mount_is_applied():
    m = load_map("robot-at-factory-lite-asym5")
    lid = lidar_preset("simtwo").with_(T_base_laser=(0.15, 0.02, math.pi / 2), noise=RangeNoise())
    world, loc = World.from_map(m), Localizer(m, lid)
    pose = np.array([0.2, -0.1, 0.7])
    fix = loc.localize(simulate_scan(world, lid, pose, rng=0)[0])
    assert fix.status == "ok"
    assert _err(fix.pose, pose)[0] < 1e-6


def test_bad_input_errors_and_no_fix():
    m = load_map("robot-at-factory-lite")
    lid = lidar_preset("simtwo")
    loc = Localizer(m, lid)
    empty = Scan.from_model(lid, 1.0, np.full(lid.n_rays, -1.0))
    fix = loc.localize(empty)
    assert fix.status == "no_fix" and np.isnan(fix.pose).all() and fix.n_beacons == 0
    with pytest.raises(ValueError, match="rays"):
        loc.localize(Scan.from_model(lid.with_(n_rays=100), 0.0, np.ones(100)))
    with pytest.raises(ValueError, match="finite"):
        loc.localize(empty, prior=[0.0, math.nan, 0.0])
    with pytest.raises(ValueError, match="at least 2 beacons"):
        Localizer(map_from_dict({"beacons": [{"id": 1, "x": 0, "y": 0, "radius": 0.05}]}), lid)
    with pytest.raises(ValueError, match="range_sigma"):
        LocalizerSettings(range_sigma=-1.0)
    with pytest.raises(ValueError, match="shape"):
        loc.localize_batch(np.zeros((3, 10)))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.sampled_from([-1.0, 0.0, 65.533, 0.9, 1.0, 1.1])), min_size=360, max_size=360),
       st.one_of(st.none(), st.tuples(st.floats(-2, 2), st.floats(-2, 2), st.floats(-7, 7))))
def test_random_scans_and_priors_never_crash_nor_ok_with_nonfinite_pose(ranges, prior):
    m = load_map("robot-at-factory-lite")
    loc = Localizer(m, lidar_preset("simtwo"))
    fix = loc.localize(Scan.from_model(loc.lidar, 0.0, np.array(ranges)), prior=prior)
    assert fix.status in ("ok", "ambiguous", "no_fix")
    if fix.status != "no_fix":
        assert np.isfinite(fix.pose).all() and np.isfinite(fix.cov).all()


def test_batch_equals_single_calls():
    m = load_map("robot-at-factory-lite-asym5")
    lid = lidar_preset("simtwo")
    world, loc = World.from_map(m), Localizer(m, lid)
    rng = np.random.default_rng(2)
    scans = [simulate_scan(world, lid, p, rng=rng)[0] for p in _poses(rng, 10, m)]
    batch = loc.localize_batch(np.array([s.ranges for s in scans]))
    for k, s in enumerate(scans):
        f = loc.localize(s)
        assert batch["status"][k] == f.status
        np.testing.assert_allclose(batch["pose"][k], f.pose, atol=1e-12)


def test_sequence_covariances_stay_valid_on_a_moving_robot():
    """Regression: a two-beacon fix from grazing rays once gave an indefinite covariance (sweep 357)."""
    from beaconloc.live import run as live

    sweeps, truth = live.simulated_sweeps(400, seed=0)
    model = live.simtwo_lidar()
    loc = Localizer(load_map("robot-at-factory-lite"), model)
    scans = [Scan.from_model(model, k * model.scan_period, s.ranges) for k, s in enumerate(sweeps)]
    n_ok = 0
    for k, fix in enumerate(loc.localize_sequence(scans, initial_pose=truth[0, 1:4])):
        if fix.has_pose:
            assert np.linalg.eigvalsh(0.5 * (fix.cov + fix.cov.T)).min() > 0
            assert np.allclose(fix.cov, fix.cov.T)
        if fix.status == "ok":
            n_ok += 1
            # skewed scans of a moving robot (no deskew without odometry): centimetres, never the twin
            assert math.hypot(*(fix.pose[:2] - truth[k, 1:3])) < 0.15
    assert n_ok > 25


def test_pose_or_nan_checks_the_covariance():
    """A fix's covariance must be finite and positive semi-definite, else the fix reads as none."""
    from beaconloc.pipeline.localizer import _pose_or_nan

    def fix(cov, status=0, pose=(0.1, -0.2, 0.3)):
        return {"x": pose[0], "y": pose[1], "theta": pose[2], "status": status, "cov": np.asarray(cov, float)}

    good = np.array([[4e-6, 1e-6, 0.0], [1e-6, 3e-6, 2e-7], [0.0, 2e-7, 1e-5]])
    pose, cov = _pose_or_nan(fix(good))
    np.testing.assert_array_equal(pose, [0.1, -0.2, 0.3])
    np.testing.assert_array_equal(cov, good)
    assert np.isfinite(_pose_or_nan(fix(np.diag([1e-6, 1e-6, 0.0])))[0]).all()  # singular PSD: kept
    for bad in (np.diag([1e-6, -1e-9, 1e-6]),                                     # a negative variance
                np.array([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),     # indefinite
                np.diag([1e-6, np.nan, 1e-6]), np.diag([np.inf, 1e-6, 1e-6])):
        pose, cov = _pose_or_nan(fix(bad))
        assert np.isnan(pose).all() and np.isnan(cov).all()
    assert np.isnan(_pose_or_nan(fix(good, status=2))[0]).all()
    assert np.isnan(_pose_or_nan(fix(good, pose=(0.0, math.inf, 0.0)))[0]).all()
