"""The scan's own negative information between twin hypotheses (Tracker._n_seen_through).

A kidnap on robot-at-factory-lite-asym5 (the case of ``bench.eval_tracking`` kidnap run 6): after the
relocalization two hypotheses explain the same 3-4 detections equally well (their NIS sums tie); only
the fifth beacon tells them apart: the wrong one puts it 1.42 m away where the scan reads no return."""
import math

import numpy as np

from bench.eval_tracking import kidnap_run
from beaconloc import _core
from beaconloc.model.maps import load_map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.tracker import Tracker, TrackerSettings, _Hyp


def test_the_twin_that_puts_a_beacon_where_the_scan_sees_through_loses():
    m, lidar = load_map("robot-at-factory-lite-asym5"), lidar_preset("simtwo")
    scans, od, truth, k0 = kidnap_run(m, lidar, seed=5, seconds=6.0, at=4.0,
                                      offset=(0.12839364497878192, 0.7928004534950284, 1.838849070774832))
    s = TrackerSettings()
    tr = Tracker(m, lidar, s, odometry=od, initial_pose=truth[0])
    for k, scan in enumerate(scans):
        row = tr.step(scan)
        if k == k0 + 2:     # two hypotheses, 4 detections each explains
            assert len(tr.hyps) == 2
            err = [math.hypot(*(h.ekf.pose[:2] - truth[k, :2])) for h in tr.hyps]
            right, wrong = (tr.hyps[0], tr.hyps[1]) if err[0] < err[1] else (tr.hyps[1], tr.hyps[0])
            assert min(err) < 0.02 < 1.0 < max(err)
            assert right.n_used == wrong.n_used == 4
            check = tr._check_scan(scan)
            assert tr._n_seen_through(right, [], check) < tr._n_seen_through(wrong, [], check)
            assert wrong.score - right.score >= s.gate - 1.0     # NIS sums within 1 of each other
            assert math.hypot(row.x - truth[k, 0], row.y - truth[k, 1]) < 0.02   # the row reports the right one
        if k > k0 + 2:
            break


def test_a_beacon_hidden_behind_something_closer_is_not_seen_through():
    m, lidar = load_map("robot-at-factory-lite-asym5"), lidar_preset("simtwo")
    tr = Tracker(m, lidar, TrackerSettings())
    pose = np.array([0.0, 0.0, 0.0])
    h = _Hyp(tr._new_ekf(pose, np.eye(3) * 1e-6))
    pr, _ = _core.predict_observations(pose, tr.T_base_laser, tr.beacons_xy)
    k = np.rint((pr[:, 1] - lidar.angle_min) / lidar.angle_increment).astype(int) % lidar.n_rays

    def scan_with(z):
        return Scan(stamp=0.0, ranges=z, angle_min=lidar.angle_min, angle_increment=lidar.angle_increment,
                    range_min=lidar.range_min, range_max=lidar.range_max)
    vis = (pr[:, 0] >= lidar.range_min + 0.05) & (pr[:, 0] <= min(lidar.range_max, tr.settings.visible_range))
    n_vis = int(np.count_nonzero(vis))
    assert n_vis >= 3
    free = np.full(lidar.n_rays, np.inf)                       # nothing anywhere: every beacon seen through
    assert tr._n_seen_through(h, [], scan_with(free)) == n_vis
    blocked = np.full(lidar.n_rays, 0.2)                       # a wall 0.2 m away hides them all
    assert tr._n_seen_through(h, [], scan_with(blocked)) == 0
    z = free.copy()
    for j in np.nonzero(vis)[0]:                               # each beacon's return where it should be
        w = 3
        z[(k[j] + np.arange(-w, w + 1)) % lidar.n_rays] = pr[j, 0] - 0.03
    assert tr._n_seen_through(h, [], scan_with(z)) == 0
    assert tr._n_seen_through(h, [int(np.nonzero(vis)[0][0])], scan_with(free)) == n_vis - 1   # used: not counted
