"""The compiled fix terms (``beaconloc/fix_terms.hpp``: the variance factor and the scan-skew model of a
single-scan fix, one call with the fix) equal their Python reference in
``beaconloc.pipeline.localizer`` (``fix_residuals``, ``variance_factor``, ``skew_sensitivity``,
``detection_times``; ``Localizer.terms_in_core = False``) to rounding, on a few hundred simulated scans:
robots standing and moving, single scans with the speed bound (``--tracker none``), with a prior and a
velocity estimate (``--tracker prior``), the covariance scaled or not, noise matching the model or 3x it."""
import math

import numpy as np
import pytest

from beaconloc.jobs.demo import DEMO_MAP, simulate_demo
from beaconloc.model.maps import load_map
from beaconloc.model.sensors import RangeNoise, lidar_preset
from beaconloc.pipeline.localizer import Localizer, LocalizerSettings
from beaconloc.sim.simulator import World, simulate_scan

REL = 1e-12


def _close(a, b, what: str) -> None:
    """a equals b to REL relative to b's largest magnitude (a matrix's small entries are sums of large terms)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert a.shape == b.shape, what
    scale = max(float(np.abs(b).max()), 1e-300)
    assert float(np.abs(a - b).max()) <= REL * scale, f"{what}: {a.tolist()} != {b.tolist()}"


def _same_fix(loc: Localizer, scan, **kw) -> tuple:
    """The fix of `scan` with the terms in the core and in Python, checked equal field by field; returns
    (has residuals with k > 1, has skew, has a nonzero deskew shift)."""
    loc.terms_in_core = True
    c = loc.localize(scan, **kw)
    loc.terms_in_core = False
    p = loc.localize(scan, **kw)
    loc.terms_in_core = True
    assert (c.status, c.source, c.n_beacons, c.n_hypotheses, c.n_detections) == \
        (p.status, p.source, p.n_beacons, p.n_hypotheses, p.n_detections)
    np.testing.assert_array_equal(c.beacon_of_detection, p.beacon_of_detection)
    if p.status == "no_fix":
        assert np.isnan(c.pose).all() and np.isnan(c.cov).all()
        assert c.skew_gain is None and c.velocity is None and c.variance_factor == 1.0
        return False, False, False
    _close(c.pose[:2], p.pose[:2], "pose xy")
    assert abs(math.remainder(c.pose[2] - p.pose[2], 2 * math.pi)) <= REL * max(abs(p.pose[2]), 1.0), "theta"
    _close(c.cov, p.cov, "cov")
    assert c.variance_factor == pytest.approx(p.variance_factor, rel=REL, abs=0)
    assert len(c.residuals) == 4 and [type(v) for v in c.residuals] == [type(v) for v in p.residuals]
    for i, (a, b) in enumerate(zip(c.residuals, p.residuals)):
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=REL, abs=1e-300), f"residuals[{i}]"
    assert c.velocity == p.velocity
    assert (c.skew_gain is None) == (p.skew_gain is None)
    if p.skew_gain is not None:
        _close(c.skew_gain, p.skew_gain, "G")
        assert c.skew_shift.shape == (3,)
        _close(c.skew_shift, p.skew_shift, "dpose") if np.any(p.skew_shift) else \
            np.testing.assert_array_equal(c.skew_shift, 0.0)
        _close(c.skew_cov, p.skew_cov, "G S_u G^T") if np.any(p.skew_cov) else \
            np.testing.assert_array_equal(c.skew_cov, 0.0)
    return p.variance_factor > 1.0, p.skew_gain is not None, p.skew_shift is not None and bool(np.any(p.skew_shift))


def _arc(p0, v: float, w: float, t0: float):
    """Poses (n, 3) at times (n,) of a base moving at constant (v, w) from p0 at t0 (the exact arc)."""
    def at(t):
        dt = np.asarray(t, float) - t0
        th = p0[2] + w * dt
        if abs(w) < 1e-12:
            return np.column_stack([p0[0] + v * dt * math.cos(p0[2]), p0[1] + v * dt * math.sin(p0[2]), th])
        return np.column_stack([p0[0] + v / w * (np.sin(th) - math.sin(p0[2])),
                                p0[1] - v / w * (np.cos(th) - math.cos(p0[2])), th])
    return at


def test_core_fix_terms_equal_the_python_reference_on_single_scans():
    m = load_map("robot-at-factory-lite-asym5")
    lid = lidar_preset("simtwo").with_(noise=RangeNoise(constant=0.005))
    world = World.from_map(m)
    locs = [Localizer(m, lid), Localizer(m, lid, LocalizerSettings(scale_covariance=False)),
            Localizer(m, lid, LocalizerSettings(max_speed=0.0, max_omega=0.0))]
    rng = np.random.default_rng(11)
    counts = np.zeros(3, int)
    n = 0
    for i in range(120):
        p = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.4, 0.4), rng.uniform(-math.pi, math.pi)])
        moving = i % 2 == 1
        v, w = (rng.uniform(-0.5, 0.5), rng.uniform(-1.0, 1.0)) if moving else (0.0, 0.0)
        truth_lidar = lid.with_(noise=RangeNoise(constant=0.005 * (3.0 if i % 3 == 0 else 1.0)))
        scan, _ = simulate_scan(world, truth_lidar, _arc(p, v, w, 0.0) if moving else p, rng=rng)
        u = (v + rng.normal(0, 0.02), w + rng.normal(0, 0.05))
        S_u = np.diag([0.02 ** 2, 0.05 ** 2])
        for loc in locs:
            for kw in ({}, dict(prior=p, velocity=u, velocity_cov=S_u), dict(prior=p, velocity=(0.0, 0.0))):
                counts += _same_fix(loc, scan, **kw)
                n += 1
    # every branch was exercised: k > 1, the skew term, a deskew shift
    assert n == 1080 and counts[0] >= 30 and counts[1] >= 500 and counts[2] >= 100, counts.tolist()


@pytest.mark.parametrize("carry_prior", [False, True])
def test_core_fix_terms_equal_the_python_reference_on_a_moving_drive(carry_prior):
    sim = simulate_demo(seconds=30.0, seed=4)
    m = load_map(DEMO_MAP)
    core = Localizer(m, sim.lidar)
    ref = Localizer(m, sim.lidar)
    ref.terms_in_core = False
    start = sim.truth[0, 1:4] if carry_prior else None   # the demo's symmetric layout needs it
    fc = list(core.localize_sequence(sim.scans, initial_pose=start, carry_prior=carry_prior))
    fp = list(ref.localize_sequence(sim.scans, initial_pose=start, carry_prior=carry_prior))
    assert len(fc) == len(fp) == len(sim.scans) >= 140
    shifted = fixed = joint = unknown = 0
    for c, p in zip(fc, fp):
        assert c.status == p.status and c.velocity == p.velocity
        assert (c.motion_velocity is None) == (p.motion_velocity is None)
        if c.motion_velocity is not None:
            _close(np.array(c.motion_velocity), np.array(p.motion_velocity), "joint fit's u")
        if p.status == "no_fix":
            continue
        fixed += 1
        _close(c.pose[:2], p.pose[:2], "pose xy")
        _close(c.cov, p.cov, "cov")
        assert c.variance_factor == pytest.approx(p.variance_factor, rel=REL, abs=0)
        shifted += p.skew_shift is not None and bool(np.any(p.skew_shift))
        joint += p.motion_velocity is not None
        unknown += p.velocity is None
    # --tracker prior deskews by the previous fixes' velocity; a fix with no velocity yet (and every fix of
    # --tracker none) is shifted only by the joint pose-velocity fit, on most scans of this moving drive
    assert fixed >= 100 and shifted >= 10, (fixed, shifted)
    assert 10 <= joint <= unknown and (carry_prior or joint == shifted), (joint, unknown, shifted)


def test_prior_covariance_symmetry_check_is_numpys_allclose():
    from beaconloc.pipeline.localizer import _symmetric
    rng = np.random.default_rng(5)
    for _ in range(2000):
        a = rng.normal(size=(3, 3)) * 10.0 ** rng.integers(-6, 3)
        a = a + a.T
        i, j = rng.integers(0, 3, 2)
        a[i, j] += rng.choice([0.0, 1e-13, 1e-12, 2e-12, 1e-10, 1e-9, 1e-8]) * (1 + abs(a[j, i]))
        assert _symmetric(a.ravel().tolist()) == np.allclose(a, a.T, rtol=1e-9, atol=1e-12)
