"""The EKF tracker's compiled per-scan steps against their plain-numpy twins (bench/bench_simtwo.py, the
tracker's code before the steps moved to C++): deskewed refit, odometry pose track, segment prediction;
plus the live bridge's scalar encoder step and covariance check, and bad input at the boundary."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc import _core
from beaconloc.live.run import (
    EncoderOdometry,
    LiveTracker,
    _cov_ok,
    simtwo_lidar,
    simulated_sweeps,
)
from beaconloc.model.maps import load_map
from beaconloc.model.scan import Scan
from beaconloc.pipeline.ekf import Ekf
from beaconloc.pipeline.tracker import OdometryTrack, Tracker, TrackerSettings
from beaconloc.sim.robot import integrate_arcs
from bench.bench_simtwo import (
    numpy_predict,
    numpy_refit,
    numpy_relative_poses,
    numpy_segments,
)

RECT = load_map("robot-at-factory-lite")
MODEL = simtwo_lidar()
FULL360 = simtwo_lidar(angle_increment=2 * math.pi / 360)


@pytest.fixture(scope="module")
def drive():
    sw, truth = simulated_sweeps(40, seed=3, with_encoders=True)
    return sw, truth


def _same_row(a, b):
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-18)


def test_refit_matches_numpy_on_a_drive(drive):
    """Every detection of a simulated drive (LiveTracker with encoders): the compiled refit gives the
    numpy twin's rows, and rejects the same runs."""
    sw, truth = drive
    lt = LiveTracker(RECT, MODEL, None, tuple(truth[0, 1:4]))
    tr = lt.tracker
    n_checked = n_ok = 0
    for k, s in enumerate(sw):
        scan = s.to_scan(MODEL, k * MODEL.scan_period)
        lt(scan, None, s.encoders)
        if len(tr.odometry) < 2:
            continue
        det, _ = tr.detect(scan)
        z = scan.normalized_ranges()
        _, times = tr._fan(scan)
        rel_rays = tr.odometry.relative_poses(scan.stamp, scan.stamp + times)
        rows, ok = tr._refit(scan, z, rel_rays, det)
        assert rows.shape == (len(det), 5) and ok.shape == (len(det),) and ok.dtype == bool
        for j in range(len(det)):
            ref = numpy_refit(scan, z, rel_rays, det.first_ray[j], det.last_ray[j], tr.T_base_laser,
                              tr._core_detector)
            assert ok[j] == (ref is not None)
            if ref is not None:
                _same_row(rows[j], ref)
                assert -math.pi <= rows[j, 1] < math.pi
                n_ok += 1
            n_checked += 1
        one, ok1 = tr._refit(scan, z, rel_rays, det, 0)
        assert one.shape == (1, 5) and ok1[0] == ok[0]
    assert n_checked > 100 and n_ok > 0.8 * n_checked


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 39), st.floats(-0.3, 0.3), st.floats(-3.0, 3.0), st.floats(-0.05, 0.05),
       st.integers(0, 2 ** 31 - 1), st.booleans())
def test_refit_matches_numpy_under_arbitrary_motion(drive, k, v, omega, jitter, seed, to_seam):
    """Per-ray poses of any constant motion plus random per-ray heading jitter (non-monotonic runs), the
    sweep turned so that a beacon straddles the seam (to_seam): the compiled refit and the numpy twin agree
    on accept/reject and on the rows."""
    sw, _ = drive
    # the simtwo fan's last ray points where its first does (2 pi / 359): a seam run holds that direction
    # twice; a true 360-ray fan (2 pi / 360) wraps cleanly
    model = FULL360 if to_seam else MODEL
    scan = Scan.from_model(model, 0.0, sw[k].ranges)
    tr = Tracker(RECT, model, TrackerSettings())
    if to_seam:
        d0, _ = tr.detect(scan)
        if len(d0):
            mid = (int(d0.first_ray[0]) + int(d0.last_ray[0])) // 2
            scan.ranges = np.roll(scan.ranges, -mid)       # its middle ray becomes ray 0
            assert np.any(tr.detect(scan)[0].first_ray > tr.detect(scan)[0].last_ray)
    z = scan.normalized_ranges()
    _, times = tr._fan(scan)
    rel = _core.constant_velocity_poses(v, omega, np.ascontiguousarray(times))
    rel[:, 2] += np.random.default_rng(seed).normal(0.0, abs(jitter), len(rel))
    det, _ = tr.detect(scan)
    rows, ok = tr._refit(scan, z, rel, det)
    for j in range(len(det)):
        ref = numpy_refit(scan, z, rel, det.first_ray[j], det.last_ray[j], tr.T_base_laser, tr._core_detector)
        assert ok[j] == (ref is not None)
        if ref is not None:
            _same_row(rows[j], ref)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(0.001, 1.0), min_size=1, max_size=12),
       st.lists(st.floats(-5.0, 5.0), min_size=39, max_size=39),
       st.floats(-1.0, 8.0), st.lists(st.floats(-1.0, 8.0), min_size=0, max_size=8))
def test_relative_pose_track_matches_numpy(steps, vals, stamp, queries):
    t = np.concatenate([[0.0], np.cumsum(steps)])
    m = t.size
    cols = [np.ascontiguousarray(np.asarray(vals[i * 13:i * 13 + m], float)) for i in range(3)]
    if any(c.size != m for c in cols):
        return
    od = OdometryTrack(np.column_stack([t, cols[0], cols[1], np.zeros(m), np.zeros(m), np.zeros(m)]))
    od._cols = cols            # any (unwrapped) heading track
    got = od.relative_poses(stamp, queries)
    ref = numpy_relative_poses(t, cols, stamp, queries)
    assert got.shape == (len(queries), 3)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(_core.interpolate_pose_track(t, *cols, np.asarray(queries, float).reshape(-1)),
                               np.stack([np.interp(queries, t, c) for c in cols], -1).reshape(-1, 3), rtol=0,
                               atol=0)


def _odometry_with_gaps_and_jumps():
    """(M, 6) odometry of a turning drive sampled at 50 Hz with a 0.8 s gap and a 2 m glitch."""
    t = np.arange(0.0, 6.0, 0.02)
    t = t[(t < 2.0) | (t > 2.8)]
    th = 0.8 * np.sin(0.7 * t)
    x, y = 0.3 * t + 0.1 * np.sin(t), 0.2 * np.cos(0.5 * t)
    x[np.argmin(np.abs(t - 4.0))] += 2.0       # an encoder glitch: two jumps (there and back)
    return np.column_stack([t, x, y, th, np.zeros_like(t), np.zeros_like(t)])


def test_segments_and_prediction_match_numpy():
    od = OdometryTrack(_odometry_with_gaps_and_jumps())
    # Q_sys is added per scan interval (test below), not per segment; the odometry-scale layer (its prior's
    # variance in Q_sys) is tested in test_odometry_scale.py
    s = TrackerSettings(systematic=0.0, estimate_scale=False)
    tr = Tracker(RECT, MODEL, s, odometry=od)
    starts = [(0.5, 1.0, 0.2), (0.6, 1.1, 0.25), (2.0, 0.5, -2.5)]
    cov = np.diag([1e-3, 2e-3, 1e-2])
    ours = [tr._new_ekf(p, cov) for p in starts]
    ref = [tr._new_ekf(p, cov) for p in starts]
    jumps = jumps_ref = 0
    stamps = np.arange(0.05, 5.9, 0.1)
    for t0, t1 in zip(stamps[:-1], stamps[1:]):
        seg = od.segments(t0, t1)
        seg_ref = numpy_segments(od.t, od.columns(), t0, t1)
        assert len(seg) == len(seg_ref)
        for (a, da, sa), (b, db, sb) in zip(seg, seg_ref):
            assert a == pytest.approx(b, rel=1e-15) and sa == sb
            np.testing.assert_allclose(da, db, rtol=1e-12, atol=1e-15)
        jumps += tr._predict_odometry(ours, t0, t1)
        jumps_ref += numpy_predict(ref, seg_ref, s)
        for e, f in zip(ours, ref):
            np.testing.assert_allclose(e.pose, f.pose, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(e.cov, f.cov, rtol=1e-10, atol=1e-18)
    assert jumps == jumps_ref == 2


def test_systematic_noise_is_per_interval_not_per_segment():
    """A straight 1 m drive in 10 odometry segments: Q_sys adds (s d)^2 along the heading once (the
    scale error is shared by the segments), not 10 (s d / 10)^2."""
    t = np.linspace(0.0, 1.0, 11)
    od = np.c_[t, t, np.zeros_like(t), np.zeros_like(t), np.ones_like(t), np.zeros_like(t)]
    cov = np.diag([1e-6, 1e-6, 1e-6])
    var = {}
    for sy in (0.0, 0.03):
        tr = Tracker(RECT, MODEL, TrackerSettings(systematic=sy, estimate_scale=False), odometry=od)
        e = tr._new_ekf((0.0, 0.0, 0.0), cov)
        tr._predict_odometry([e], 0.0, 1.0)
        var[sy] = e.cov[0, 0]
    assert var[0.03] - var[0.0] == pytest.approx(0.03 ** 2, rel=1e-9)


def test_tracker_predict_counts_jumps_once():
    od = OdometryTrack(_odometry_with_gaps_and_jumps())
    tr = Tracker(RECT, MODEL, TrackerSettings(), odometry=od, initial_pose=(0.5, 1.0, 0.2))
    tr.hyps.append(tr.hyps[0].__class__(tr._new_ekf((0.7, 1.0, 0.2), np.eye(3) * 1e-3)))
    tr._predict(0.0)
    tr._predict(5.5)
    assert od.n_jumps == 2


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=9, max_size=9), st.floats(-1e-6, 1e-6),
       st.sampled_from([1e-8, 1e-4, 1.0, 100.0]))
def test_cov_ok_matches_eigenvalue_check(a, shift, scale):
    A = np.asarray(a).reshape(3, 3)
    c = scale * (A @ A.T) + shift * np.eye(3)     # PSD, nearly singular, or slightly indefinite
    ref = bool(np.allclose(c, c.T, rtol=1e-9, atol=1e-15) and np.isfinite(c).all()
               and np.linalg.eigvalsh(0.5 * (c + c.T)).min() >= -1e-12 * max(1.0, float(np.abs(c).max())))
    assert _cov_ok(c) == ref


def test_cov_ok_bad_input():
    assert not _cov_ok(np.eye(2))
    assert not _cov_ok(np.full((3, 3), np.nan))
    c = np.eye(3)
    c[0, 1] = 1e-3                        # not symmetric
    assert not _cov_ok(c)
    assert not _cov_ok(-np.eye(3))
    assert _cov_ok(np.zeros((3, 3)))      # PSD (the fallback decides)


def test_encoder_step_matches_integrate_arcs():
    enc = EncoderOdometry(counter_bits=16)
    rng = np.random.default_rng(0)
    counts = np.cumsum(rng.integers(-40, 200, size=(50, 2)), axis=0) % 65536
    pose = np.zeros(3)
    r = enc.robot
    for k, c in enumerate(counts):
        got = enc.update([c[0], c[1], 0, 0])
        if k:
            d = [(c[i] - counts[k - 1][i] + 32768) % 65536 - 32768 for i in range(2)]
            pose = integrate_arcs(pose, [d[0] * r.tick_left], [d[1] * r.tick_right], r.wheel_base)[-1]
        np.testing.assert_allclose(got, pose, rtol=1e-13, atol=1e-15)
    assert enc.update([np.nan, 1.0]) is None and enc.update([1.0]) is None


def test_compiled_steps_reject_bad_input():
    t = np.array([0.0, 1.0])
    cols = [np.zeros(2)] * 3
    with pytest.raises(ValueError, match="same length"):
        _core.relative_pose_track(t, np.zeros(3), cols[1], cols[2], 0.0, np.zeros(1))
    with pytest.raises(ValueError, match="at least one"):
        _core.relative_pose_track(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0), 0.0, np.zeros(1))
    with pytest.raises(ValueError, match="at least one"):
        OdometryTrack(np.zeros((0, 6))).relative_poses(0.0, [0.1])
    with pytest.raises(ValueError, match="two"):
        OdometryTrack(np.zeros((1, 6))).segments(0.0, 1.0)
    with pytest.raises(ValueError, match="two samples"):
        _core.predict_track([], np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1), 0.0, 1.0, 0.186, 1e-4, 1e-4,
                            0.0, 0.01, 0.1, 0.3, 0.5, 3.0, 20.0)
    with pytest.raises(Exception):
        _core.predict_track(["not an ekf"], t, *cols, 0.0, 1.0, 0.186, 1e-4, 1e-4, 0.0, 0.01, 0.1, 0.3, 0.5, 3.0, 20.0)
    e = Ekf((0, 0, 0), np.eye(3) * 1e-3)
    with pytest.raises(ValueError, match="finite and >= 0"):
        _core.predict_track([e.core], t, *cols, 0.0, 1.0, 0.186, 1e-4, 1e-4, 0.0, -0.01, 0.1, 0.3, 0.5, 3.0, 20.0)
    tr = Tracker(RECT, MODEL, TrackerSettings())
    z = np.full(360, np.nan)
    rel = np.zeros((360, 3))
    one = np.array([5], np.int32)
    with pytest.raises(ValueError, match="rel_rays"):
        _core.refit_deskewed(z, None, -math.pi, 0.0175, rel[:10], tr.T_base_laser, tr._core_detector, one, one)
    with pytest.raises(ValueError, match="outside the scan"):
        _core.refit_deskewed(z, None, -math.pi, 0.0175, rel, tr.T_base_laser, tr._core_detector,
                             np.array([360], np.int32), one)
    with pytest.raises(ValueError, match="same length"):
        _core.refit_deskewed(z, None, -math.pi, 0.0175, rel, tr.T_base_laser, tr._core_detector, one,
                             np.zeros(2, np.int32))
    with pytest.raises(ValueError, match="non-zero"):
        _core.refit_deskewed(z, None, -math.pi, 0.0, rel, tr.T_base_laser, tr._core_detector, one, one)
    rows, ok = _core.refit_deskewed(z, None, -math.pi, 0.0175, rel, tr.T_base_laser, tr._core_detector, one, one)
    assert rows.shape == (1, 5) and not ok[0]          # no returns: no beacon, the fallback stays


def test_refit_across_the_seam_without_motion_is_the_raw_fit(drive):
    """A beacon turned onto the seam of a true 360-ray fan (first_ray > last_ray), no motion: the refit is
    accepted, equals the numpy twin, and gives the raw detection's range and bearing."""
    sw, _ = drive
    tr = Tracker(RECT, FULL360, TrackerSettings())
    n_seam = 0
    for k in range(0, 40, 4):
        scan = Scan.from_model(FULL360, 0.0, sw[k].ranges)
        d0, _ = tr.detect(scan)
        mid = (int(d0.first_ray[0]) + int(d0.last_ray[0])) // 2
        scan.ranges = np.roll(scan.ranges, -mid)
        det, _ = tr.detect(scan)
        z = scan.normalized_ranges()
        rel = np.zeros((scan.n_rays, 3))
        rows, ok = tr._refit(scan, z, rel, det)
        for j in np.nonzero(det.first_ray > det.last_ray)[0]:
            ref = numpy_refit(scan, z, rel, det.first_ray[j], det.last_ray[j], tr.T_base_laser, tr._core_detector)
            assert ok[j] and ref is not None
            _same_row(rows[j], ref)
            assert rows[j, 0] == pytest.approx(det.range[j], abs=1e-9)
            assert abs(math.remainder(rows[j, 1] - det.bearing[j], 2 * math.pi)) < 1e-9
            n_seam += 1
    assert n_seam >= 8
