"""The tracker's per-step speed-ups give the numbers of the plain-numpy code they replaced.

Each ``_ref_*`` below is the code as it was before the speed-up (kept here as the reference): the
rays' chi-square ring with numpy reductions, ``_relative`` and ``OdometryTrack.pose_at`` with numpy on one pose pair, ``as_pose`` through
numpy's checks, ``_inflate`` with copies; ``Tracker._fused = False``: the deskew, the prediction's Q_sys
and each hypothesis's inflate -> associate -> update -> condition as separate numpy / compiled calls
instead of one compiled call each (beaconloc/tracker_step.hpp). Property tests compare each with its replacement on random
input, and a simulated 20 Hz drive runs the tracker with all references patched in against the tracker
as it is: every row (pose, full covariance, beacons used, noise and covariance scales) equal to 1e-12.
"""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.model.maps import load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline import ekf as ekf_mod
from beaconloc.pipeline import tracker as T
from beaconloc.pipeline.ekf import Ekf
from beaconloc.sim.scenarios import run
from beaconloc.sim.simulator import World


def _ref_learn_rays(self, det):
    k = np.maximum(np.asarray(det.n_points, float) - 2.0, 0.0)
    rms = np.asarray(det.rms_residual, float)
    good = np.isfinite(rms) & (k > 0)
    if not good.any():
        return
    self._rays[self._n_rays % self._rays.shape[0]] = (float(np.sum(rms[good] ** 2 * k[good])), float(k[good].sum()))
    self._n_rays += 1
    self.noise_scale = max(self._lambda_rays(), 1.0)


def _ref_relative(a, b):
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    dx, dy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, b[..., 2] - a[..., 2]], axis=-1)


def _ref_pose_at(self, t):
    t = np.asarray(t, float)
    self.columns()
    if t.size == 0:
        return np.zeros(t.shape + (3,))
    lo, hi = np.searchsorted(self.t, [np.nanmin(t), np.nanmax(t)])
    a, b = max(int(lo) - 1, 0), min(int(hi) + 1, self.t.size)
    return np.stack([np.interp(t, self.t[a:b], c[a:b]) for c in self._cols], axis=-1)


def _ref_as_pose(value, name="pose"):
    a = np.asarray(value, dtype=np.float64).reshape(-1) if np.ndim(value) <= 1 else None
    if a is None or a.shape != (3,):
        raise ValueError(f"{name} must be 3 numbers (x, y, theta), got shape {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return np.ascontiguousarray(a)


def _ref_inflate(h, Q):
    if Q is None:
        return None
    x, P = h.ekf.pose.copy(), h.ekf.cov.copy()
    h.ekf.reset(x, P + Q)
    return x, P, Q


pose = st.lists(st.floats(-50.0, 50.0), min_size=3, max_size=3)


@settings(max_examples=60, deadline=None)
@given(a=pose, b=pose)
def test_relative_of_one_pair_matches_numpy(a, b):
    np.testing.assert_allclose(T._relative(np.array(a), np.array(b)), _ref_relative(np.array(a), np.array(b)),
                               rtol=1e-13, atol=1e-12)


@pytest.mark.filterwarnings("ignore:All-NaN slice")     # all queries NaN: both warn, both give NaN
@settings(max_examples=60, deadline=None)
@given(q=st.lists(st.one_of(st.floats(-1.0, 12.0), st.just(math.nan)), min_size=1, max_size=4))
def test_pose_at_matches_the_nanmin_reference(q):
    t = np.linspace(0.0, 10.0, 41)
    od = T.OdometryTrack(np.column_stack([t, np.sin(t), np.cos(t), 0.3 * t, 0 * t, 0 * t]))
    got, ref = od.pose_at(np.array(q)), _ref_pose_at(od, np.array(q))
    np.testing.assert_array_equal(got, ref)


@pytest.mark.parametrize("value", [np.array([1.0, 2.0, 3.0]), [1, 2, 3], (0.5, -1.0, 2.0), np.array([1.0, math.nan, 0.0]),
                                   np.array([1.0, 2.0]), np.arange(6.0)[::2], np.array([1, 2, 3], np.int32)])
def test_as_pose_fast_path_same_results_and_errors(value):
    try:
        ref = _ref_as_pose(value, "T_base_laser")
    except ValueError as e:
        with pytest.raises(ValueError, match=f"^{__import__('re').escape(str(e))}$"):
            ekf_mod.as_pose(value, "T_base_laser")
        return
    np.testing.assert_array_equal(ekf_mod.as_pose(value, "T_base_laser"), ref)


def _drive_rows(seed: int, seconds: float):
    m = load_map("robot-at-factory-lite-asym5")
    lidar = lidar_preset("simtwo").with_(scan_period=0.05, T_base_laser=(0.0, 0.0, math.pi))
    sim = run(World.from_map(m), lidar, seconds=seconds, seed=seed)
    odo = np.column_stack([sim.odometry[:, [0, 3, 4, 5]], np.zeros((len(sim.odometry), 2))])
    tr = T.Tracker(m, lidar, T.TrackerSettings(), odometry=odo)
    return [tr.step(sc) for sc in sim.scans]


def test_tracker_rows_equal_the_reference_code_on_a_drive(monkeypatch):
    fast = _drive_rows(5, 6.0)
    with monkeypatch.context() as mp:
        mp.setattr(T.Tracker, "_inflate", staticmethod(_ref_inflate))
        mp.setattr(T.Tracker, "_learn_rays", _ref_learn_rays)
        mp.setattr(T.OdometryTrack, "pose_at", _ref_pose_at)
        mp.setattr(T, "_relative", _ref_relative)
        mp.setattr(ekf_mod, "as_pose", _ref_as_pose)
        mp.setattr(T, "as_pose", _ref_as_pose)
        mp.setattr(T.Tracker, "_fused", False)     # the per-step maths as numpy + small compiled calls
        ref = _drive_rows(5, 6.0)
    assert len(fast) == len(ref) == 120
    assert sum(r.status == "ok" for r in fast) >= 100      # a real tracking run, not rows of no_fix
    for a, b in zip(fast, ref):
        assert (a.status, a.n_beacons, a.n_hypotheses, a.event) == (b.status, b.n_beacons, b.n_hypotheses, b.event)
        np.testing.assert_allclose(a.pose, b.pose, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-10, atol=1e-15)
        assert abs(a.noise_scale - b.noise_scale) <= 1e-12 and abs(a.cov_scale - b.cov_scale) <= 1e-12


def _rows(map_name: str, seed: int, seconds: float, fused: bool, odometry: bool = True, **settings):
    m = load_map(map_name)
    lidar = lidar_preset("simtwo").with_(scan_period=0.05, T_base_laser=(0.0, 0.0, math.pi))
    sim = run(World.from_map(m), lidar, seconds=seconds, seed=seed)
    odo = np.column_stack([sim.odometry[:, [0, 3, 4, 5]], np.zeros((len(sim.odometry), 2))]) if odometry else None
    tr = T.Tracker(m, lidar, T.TrackerSettings(**settings), odometry=odo)
    old = T.Tracker._fused
    T.Tracker._fused = fused
    try:
        out = []
        for sc in sim.scans:     # each row with its hypotheses' poses and scores, in pose order
            row = tr.step(sc)
            hyps = sorted(((h.ekf.pose.tolist(), h.score) for h in tr.hyps), key=lambda p: p[0])
            out.append((row, hyps))
        return out
    finally:
        T.Tracker._fused = old


@pytest.mark.parametrize("map_name, seed, odometry, settings", [
    ("robot-at-factory-lite-asym5", 7, True, {}),                          # held out (seed 5 was compared while writing)
    ("robot-at-factory-lite-asym5", 11, True, {"estimate_scale": True}),  # the learned scale moves the prediction
    ("robot-at-factory-lite-asym5", 7, False, {}),                         # no odometry: velocity deskew, fused update
    ("robot-at-factory-lite", 3, True, {}),                                # the symmetric field: two hypotheses
])
def test_fused_step_gives_the_rows_of_the_numpy_path(map_name, seed, odometry, settings):
    fast = _rows(map_name, seed, 5.0, True, odometry, **settings)
    ref = _rows(map_name, seed, 5.0, False, odometry, **settings)
    assert sum(r.status != "no_fix" for r, _ in fast) >= 80     # tracking, not rows of no_fix
    if map_name == "robot-at-factory-lite":
        assert any(r.n_hypotheses == 2 for r, _ in fast)         # the multi-hypothesis path ran
    for (a, ha), (b, hb) in zip(fast, ref):
        assert (a.status, a.n_beacons, a.n_hypotheses, a.event, a.n_detections) == \
            (b.status, b.n_beacons, b.n_hypotheses, b.event, b.n_detections)
        assert len(ha) == len(hb)
        for (pa, sa), (pb, sb) in zip(ha, hb):
            np.testing.assert_allclose(pa, pb, rtol=1e-12, atol=1e-12)
            assert abs(sa - sb) <= 1e-9 * max(1.0, abs(sb))
        if a.status == "ambiguous":
            continue     # exact twins (a symmetric field) tie in score: rounding picks the row's one
        np.testing.assert_allclose(a.pose, b.pose, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a.cov, b.cov, rtol=1e-10, atol=1e-15)
        assert abs(a.noise_scale - b.noise_scale) <= 1e-12 and abs(a.cov_scale - b.cov_scale) <= 1e-12
