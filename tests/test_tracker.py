"""EKF tracker over scans: accuracy, consistency, start-up, symmetric layouts, kidnapping, coasting,
deskew, bad odometry input, POSES round trip."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.io.formats import PosesWriter, read_poses
from beaconloc.model.maps import load_map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.tracker import (
    TRACK_EXTRA_COLUMNS,
    OdometryTrack,
    Tracker,
    TrackerSettings,
    odometry_from_ticks,
    track_recording,
    unwrap_counter,
)
from beaconloc.sim.robot import DiffDriveRobot, OdometryErrors
from beaconloc.sim.scenarios import PathFollow, figure_eight, run
from beaconloc.sim.simulate import REALISTIC_ODOMETRY
from beaconloc.sim.simulator import World

RECT = load_map("robot-at-factory-lite")
ASYM = load_map("robot-at-factory-lite-asym5")
SIMTWO = lidar_preset("simtwo")


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def sim(m=RECT, seconds=10.0, seed=0, lidar=SIMTWO, errors=REALISTIC_ODOMETRY, scenario=None, world_map=None):
    world = World.from_map(world_map or m)
    return run(world, lidar, DiffDriveRobot(errors=errors), scenario or figure_eight(m.field), seconds=seconds,
               seed=seed)


def odo6(s):
    return s.odometry[:, [0, 3, 4, 5, 6, 7]]


def errors(rows, truth):
    P = np.array([r.pose for r in rows])
    e = np.hypot(P[:, 0] - truth[:, 0], P[:, 1] - truth[:, 1])
    return e, np.abs(wrap(P[:, 2] - truth[:, 2]))


def nees(rows, truth):
    out = []
    for r, t in zip(rows, truth):
        d = np.r_[r.x - t[0], r.y - t[1], wrap(r.theta - t[2])]
        out.append(d @ np.linalg.solve(r.cov, d))
    return np.array(out)


# ------------------------------------------------------------------------------------------ accuracy

@pytest.fixture(scope="module")
def drive():
    return sim(seconds=12.0, seed=3)


def test_tracks_with_initial_pose_accurately_and_consistently(drive):
    rows = list(track_recording(drive.scans, odo6(drive), RECT, SIMTWO, initial_pose=drive.truth[0, 1:]))
    assert len(rows) == len(drive.scans)
    assert [r.stamp for r in rows] == [s.stamp for s in drive.scans]
    assert all(r.status == "ok" and r.n_hypotheses == 1 for r in rows)
    assert rows[0].event == "init" or rows[0].event == ""
    e, eth = errors(rows, drive.truth[:, 1:])
    assert np.sqrt(np.mean(e ** 2)) < 0.004          # a few mm (CRLB ~1.5 mm)
    assert e.max() < 0.015
    assert np.sqrt(np.mean(eth ** 2)) < math.radians(0.5)
    n = nees(rows, drive.truth[:, 1:])
    assert 1.0 < n.mean() < 6.0                      # 3 for a consistent filter
    # better than the odometry alone
    od = odo6(drive)
    xo = np.interp(drive.truth[:, 0], od[:, 0], od[:, 1])
    yo = np.interp(drive.truth[:, 0], od[:, 0], od[:, 2])
    eo = np.hypot(xo - drive.truth[:, 1], yo - drive.truth[:, 2])
    assert np.sqrt(np.mean(e ** 2)) < 0.2 * np.sqrt(np.mean(eo ** 2))


def test_symmetric_layout_without_initial_pose_stays_ambiguous_with_the_twin(drive):
    rows = list(track_recording(drive.scans, odo6(drive), RECT, SIMTWO))
    assert rows[0].event == "init"
    assert all(r.status == "ambiguous" and r.n_hypotheses == 2 for r in rows[1:])
    truth = drive.truth[:, 1:]
    twin = np.column_stack([-truth[:, 0], -truth[:, 1], wrap(truth[:, 2] + np.pi)])
    e, eth = errors(rows, truth)
    et, etht = errors(rows, twin)
    assert np.all((np.minimum(e, et) < 0.02) & (np.minimum(eth, etht) < 0.05))


def test_asymmetric_layout_starts_from_global_identification():
    s = sim(ASYM, seconds=6.0, seed=1)
    rows = list(track_recording(s.scans, odo6(s), ASYM, SIMTWO))
    assert rows[0].event == "init"
    assert all(r.status == "ok" for r in rows)
    e, _ = errors(rows, s.truth[:, 1:])
    assert e.max() < 0.015


def test_wrong_initial_pose_is_relocalized():
    s = sim(ASYM, seconds=4.0, seed=2)
    start = s.truth[0, 1:] + np.array([0.5, -0.3, 1.5])
    rows = list(track_recording(s.scans, odo6(s), ASYM, SIMTWO, initial_pose=start))
    k = next(i for i, r in enumerate(rows) if "relocalized" in r.event)
    assert k <= 3
    e, _ = errors(rows[k:], s.truth[k:, 1:])
    assert e.max() < 0.015


# ------------------------------------------------------------------------------------------ kidnapping

def kidnap_run(seed=0, seconds=8.0, at=4.0, offset=(-0.9, 0.5, 2.0)):
    """Scans and odometry where the robot is carried at ``at`` s to another place: the odometry sees
    nothing (wheels do not turn), the scans see the new place."""
    m = ASYM
    a = sim(m, seconds=at, seed=seed)
    start_b = a.truth[-1, 1:] + np.asarray(offset)
    start_b[:2] = np.clip(start_b[:2], [-0.6, -0.4], [0.6, 0.4])
    sc = figure_eight(m.field)
    b_scn = PathFollow(sc.path, closed=True, speed=sc.speed, start=tuple(start_b))
    b = sim(m, seconds=seconds - at, seed=seed + 100, scenario=b_scn)
    period = SIMTWO.scan_period
    t_off = len(a.scans) * period
    scans = list(a.scans) + [Scan.from_model(SIMTWO, s.stamp + t_off, s.ranges) for s in b.scans]
    truth = np.vstack([a.truth[:, 1:], b.truth[:, 1:]])
    oa, ob = odo6(a), odo6(b)
    # b's odometry increments continued from a's last odometry pose, stamps shifted
    last = oa[-1]
    rel_th = last[3] - ob[0, 3]
    c, s_ = math.cos(rel_th), math.sin(rel_th)
    dx, dy = ob[:, 1] - ob[0, 1], ob[:, 2] - ob[0, 2]
    obb = ob.copy()
    obb[:, 0] += t_off
    obb[:, 1] = last[1] + c * dx - s_ * dy
    obb[:, 2] = last[2] + s_ * dx + c * dy
    obb[:, 3] = wrap(ob[:, 3] + rel_th)
    od = np.vstack([oa[oa[:, 0] < t_off - 1e-9], obb])
    return scans, od, truth, len(a.scans)


def test_kidnapping_is_detected_and_relocalized_within_three_scans():
    scans, od, truth, k0 = kidnap_run()
    rows = list(track_recording(scans, od, ASYM, SIMTWO, initial_pose=truth[0]))
    e, _ = errors(rows, truth)
    assert e[:k0].max() < 0.015
    reloc = [i for i, r in enumerate(rows) if "relocalized" in r.event]
    assert reloc and k0 <= reloc[0] < k0 + 3
    assert e[reloc[0]:].max() < 0.015
    assert all(r.status == "ok" for r in rows[reloc[0]:])


# ------------------------------------------------------------------------------------------ coasting

def blank(scan):
    return Scan.from_model(SIMTWO, scan.stamp, np.full(scan.n_rays, -1.0))


def test_coasting_grows_covariance_until_no_fix_then_recovers(drive):
    scans = list(drive.scans[:10]) + [blank(s) for s in drive.scans[10:40]] + list(drive.scans[40:])
    st_ = TrackerSettings(max_position_std=0.02)
    rows = list(track_recording(scans, odo6(drive), RECT, SIMTWO, st_, initial_pose=drive.truth[0, 1:]))
    det = np.array([np.linalg.det(r.cov) for r in rows])
    assert np.all(np.diff(det[10:40]) > 0)          # coasting: the covariance grows every scan (det F = 1)
    std = np.array([math.sqrt(np.linalg.eigvalsh(r.cov[:2, :2])[-1]) for r in rows])
    nofix = np.array([r.status == "no_fix" for r in rows])
    assert np.array_equal(nofix[10:40], std[10:40] > 0.02)   # no_fix exactly when the bound is passed
    assert rows[11].status == "ok" and rows[11].n_beacons == 0
    nf = [i for i in range(10, 40) if rows[i].status == "no_fix"]
    assert nf, "the covariance bound was never passed"
    assert all(rows[i].status == "no_fix" for i in range(nf[0], 40))
    assert all(np.isnan(rows[i].x) for i in nf)
    e, _ = errors(rows[42:], drive.truth[42:, 1:])
    assert all(r.status == "ok" for r in rows[42:]) and e.max() < 0.015


def test_single_beacon_still_updates(drive):
    """Scans that see only beacon B1 (the world has only it; the map has all four)."""
    one = load_map("robot-at-factory-lite")
    from beaconloc.model.maps import Map
    only_b1 = Map(beacons=one.beacons[:1], name="b1", field=one.field)
    s1 = sim(RECT, seconds=12.0, seed=3, world_map=only_b1)
    start = s1.truth[0, 1:]
    full = list(track_recording(s1.scans, odo6(s1), RECT, SIMTWO, initial_pose=start))
    none = list(track_recording([blank(s) for s in s1.scans], odo6(s1), RECT, SIMTWO, initial_pose=start))
    seen = [i for i, r in enumerate(full) if r.n_beacons == 1]
    assert len(seen) > 10
    tr_full = np.array([np.trace(r.cov) for r in full])
    tr_none = np.array([np.trace(r.cov) for r in none])
    assert tr_full[-1] < tr_none[-1]


def test_scans_without_odometry_use_a_random_walk():
    s = sim(ASYM, seconds=3.0, seed=4, scenario=None)
    rows = list(track_recording(s.scans, None, ASYM, SIMTWO))
    assert rows[0].event == "init"
    assert all(r.status == "ok" for r in rows)
    e, _ = errors(rows, s.truth[:, 1:])
    assert np.sqrt(np.mean(e ** 2)) < 0.05


# ------------------------------------------------------------------------------------------ deskew

def test_deskew_reduces_the_error_of_fast_turning_scans():
    x4 = lidar_preset("ydlidar-x4")
    m = RECT
    circ = np.c_[0.25 * np.cos(np.linspace(0, 2 * np.pi, 60, endpoint=False)),
                 0.25 * np.sin(np.linspace(0, 2 * np.pi, 60, endpoint=False))]
    scn = PathFollow(circ, closed=True, speed=0.5, lookahead=0.1, start=(0.25, 0.0, math.pi / 2))
    s = sim(m, seconds=4.0, seed=5, lidar=x4, errors=OdometryErrors(), scenario=scn)
    out = {}
    for d in (True, False):
        rows = list(track_recording(s.scans, odo6(s), m, x4, TrackerSettings(deskew=d), initial_pose=s.truth[0, 1:]))
        e, eth = errors(rows[3:], s.truth[3:, 1:])
        # a smeared scan that no pose explains any more is no fix: an infinite error for the comparison
        out[d] = tuple(float(np.sqrt(np.mean(x ** 2))) if np.isfinite(x).all() else math.inf for x in (e, eth))
    assert np.isfinite(out[True]).all()
    assert out[True][0] < 0.5 * out[False][0]
    assert out[True][1] < 0.5 * out[False][1]


# ------------------------------------------------------------------------------------------ odometry input

def test_odometry_track_integrates_velocities_along_exact_arcs():
    v, w = 0.2, 0.5
    t = np.arange(0, 2.01, 0.02)
    od = OdometryTrack(np.c_[t, np.full_like(t, v), np.full_like(t, w)])
    p = od.pose_at([2.0])[0]
    R = v / w
    assert p == pytest.approx([R * math.sin(w * 2.0), R * (1 - math.cos(w * 2.0)), w * 2.0], abs=1e-9)
    rel = od.relative_poses(1.0, [1.5])[0]
    assert rel == pytest.approx([R * math.sin(0.25), R * (1 - math.cos(0.25)), 0.25], abs=1e-9)


def test_odometry_bad_rows():
    t = np.arange(10) * 0.1
    good = np.c_[t, t * 0.1, np.zeros(10), np.zeros(10), np.full(10, 0.1), np.zeros(10)]
    with pytest.raises(ValueError, match="shape"):
        OdometryTrack(good[:, :4])
    back = good.copy()
    back[5, 0] = 0.2
    with pytest.raises(ValueError, match="backwards at row 5"):
        OdometryTrack(back)
    nan = good.copy()
    nan[3, 4] = np.nan
    od = OdometryTrack(nan)
    assert od.n_dropped == 1 and len(od) == 9
    dup = np.vstack([good[:4], good[3:4] + [0, 1.0, 0, 0, 0, 0], good[4:]])
    od = OdometryTrack(dup)
    assert len(od) == 10 and od.pose_at([0.3])[0][0] == pytest.approx(0.03 + 1.0)


def test_odometry_jump_is_not_applied_and_tracking_survives(drive):
    od = odo6(drive).copy()
    od[200:, 1] += 5.0        # an odometry jump of 5 m in one sample (a glitch)
    tr = Tracker(RECT, SIMTWO, odometry=od, initial_pose=drive.truth[0, 1:])
    rows = [tr.step(s) for s in drive.scans]
    assert tr.odometry.n_jumps >= 1
    e, _ = errors(rows, drive.truth[:, 1:])
    assert all(r.status == "ok" for r in rows) and e.max() < 0.02


def test_unwrap_16_bit_counters():
    true = np.array([0, 30000, 60000, 70000, 100000, 99000, 120000, 90000, 60000, 40000])
    wrapped = np.mod(true, 1 << 16)
    assert unwrap_counter(wrapped, 16).tolist() == true.tolist()
    rob = DiffDriveRobot()
    from beaconloc.pipeline.ekf import DiffDrive
    t = np.arange(true.size) * 0.5
    a = odometry_from_ticks(t, true, true + 100, DiffDrive(), None)
    b = odometry_from_ticks(t, wrapped, np.mod(true + 100, 1 << 16), DiffDrive(), counter_bits=16)
    assert np.allclose(a, b)
    del rob


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                                   st.integers(-5, 5)), min_size=6, max_size=6), max_size=12))
def test_odometry_arbitrary_input_is_accepted_or_rejected_cleanly(rows):
    a = np.array(rows, dtype=float).reshape(-1, 6)
    try:
        od = OdometryTrack(a)
    except ValueError:
        return
    assert np.all(np.isfinite(od.poses)) and np.all(np.diff(od.t) > 0)
    if len(od) >= 2:
        for dt, rel, spacing in od.segments(od.t[0], od.t[-1]):
            assert dt > 0 and np.all(np.isfinite(rel))


def test_scans_out_of_order_and_bad_settings(drive):
    tr = Tracker(RECT, SIMTWO, odometry=odo6(drive), initial_pose=drive.truth[0, 1:])
    tr.step(drive.scans[5])
    with pytest.raises(ValueError, match="before the previous"):
        tr.step(drive.scans[4])
    with pytest.raises(ValueError):
        TrackerSettings(max_position_std=0)
    with pytest.raises(ValueError):
        TrackerSettings(initial_sigma=(0.1, 0.1))
    with pytest.raises(ValueError):
        Tracker(RECT, SIMTWO, initial_pose=(0, 0, np.nan))


def test_rows_round_trip_through_poses_csv(drive, tmp_path):
    rows = list(track_recording(drive.scans[:20], odo6(drive), RECT, SIMTWO))
    p = tmp_path / "POSES.csv"
    with PosesWriter(p, extra_columns=TRACK_EXTRA_COLUMNS) as w:
        for r in rows:
            w.write(**r.as_poses_kwargs())
    back = read_poses(p)
    assert list(back)[:9] == ["stamp", "x", "y", "theta", "var_x", "var_y", "var_theta", "n_beacons", "status"]
    assert back["stamp"].tolist() == [r.stamp for r in rows]
    assert back["status"].tolist() == [r.status for r in rows]
    assert back["n_hypotheses"].tolist() == [r.n_hypotheses for r in rows]
    assert str(back["event"][0]) == "init"
    assert np.allclose(back["x"], [r.x for r in rows])


def test_velocity_odometry_from_csv_tracks(drive, tmp_path):
    from beaconloc.io.formats import odometry_from_csv, write_odometry_csv

    od = drive.odometry
    # v, omega hold from each stamp on: the simulator's are over the interval ending at the stamp
    vel = np.column_stack([od[:-1, 0], od[1:, 6], od[1:, 7]])
    p = tmp_path / "odom.csv"
    write_odometry_csv(p, vel)
    arr = odometry_from_csv(p)
    assert arr.shape == vel.shape and np.allclose(arr, vel)
    rows = list(track_recording(drive.scans, arr, RECT, SIMTWO, initial_pose=drive.truth[0, 1:]))
    e, eth = errors(rows, drive.truth[:, 1:])
    assert all(r.status == "ok" for r in rows)
    assert np.sqrt(np.mean(e ** 2)) < 0.004 and np.sqrt(np.mean(eth ** 2)) < math.radians(0.5)


def test_scan_of_another_lidar_is_rejected(drive):
    tr = Tracker(RECT, SIMTWO, odometry=odo6(drive))
    x4 = lidar_preset("ydlidar-x4")
    with pytest.raises(ValueError, match="rays"):
        tr.step(Scan.from_model(x4, 0.0, np.full(x4.n_rays, 1.0)))


def test_odometry_gap_inflates_the_covariance_and_tracking_survives(drive):
    od = odo6(drive)
    gap = od[(od[:, 0] < 4.0) | (od[:, 0] > 5.0)]          # 1 s without odometry samples
    full = list(track_recording(drive.scans, od, RECT, SIMTWO, initial_pose=drive.truth[0, 1:]))
    holed = list(track_recording(drive.scans, gap, RECT, SIMTWO, initial_pose=drive.truth[0, 1:]))
    k = int(np.searchsorted(drive.truth[:, 0], 4.5))
    blind = [blank(s) if 4.0 < s.stamp <= 5.0 else s for s in drive.scans]
    full_b = list(track_recording(blind, od, RECT, SIMTWO, initial_pose=drive.truth[0, 1:]))
    holed_b = list(track_recording(blind, gap, RECT, SIMTWO, initial_pose=drive.truth[0, 1:]))
    assert np.trace(holed_b[k].cov) > 2 * np.trace(full_b[k].cov)   # the gap's random walk
    e, _ = errors(holed, drive.truth[:, 1:])
    assert all(r.status == "ok" for r in holed) and e.max() < 0.015
    del full
