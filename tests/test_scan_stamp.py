"""--scan-stamp first|last|auto: what a scan's stamp marks (beaconloc.pipeline.scan_time).

Simulated drives: robot-at-factory-lite-asym5, simtwo (360 rays, 5 Hz: the last ray 0.1994 s after the
first), a figure eight with wheel slip. The estimator was looked at on seeds 1-14 and 100-159
(bench/mc_scan_offset.py); the seeds here (31-43) are held out."""
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from beaconloc.io.formats import read_poses
from beaconloc.io.recording import RecordingWriter
from beaconloc.jobs.cli import app
from beaconloc.model.maps import load_map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.scan_time import Z_999, estimate_time_offset, last_ray_offset, learn_scan_offset, t_quantile
from beaconloc.pipeline.tracker import OdometryTrack, Tracker, TrackerSettings
from beaconloc.sim.robot import DiffDriveRobot, OdometryErrors
from beaconloc.sim.scenarios import figure_eight, run
from beaconloc.sim.simulator import World

ASYM5 = "robot-at-factory-lite-asym5"
runner = CliRunner()


def _scan(n=4, ti=0.01, st=0.0):
    return Scan(stamp=5.0, ranges=np.ones(n), angle_min=0.0, angle_increment=0.1, range_min=0.1, range_max=5.0,
                time_increment=ti, scan_time=st)


def test_last_ray_offset_by_hand():
    assert last_ray_offset(_scan(4, 0.01)) == pytest.approx(-0.03)
    assert last_ray_offset(_scan(4, 0.0, 0.2)) == pytest.approx(-0.15)   # scan_time / n per ray
    with pytest.raises(ValueError, match="neither time_increment nor scan_time"):
        last_ray_offset(_scan(4, 0.0, 0.0))


def test_t_quantile_against_the_tables():
    # Student's t two-sided quantiles (the printed tables: 0.999 -> 636.62, 31.599, 12.924, 4.781, 3.646)
    for nu, q in ((1, 636.619), (2, 31.599), (3, 12.924), (9, 4.781), (30, 3.646)):
        assert t_quantile(0.999, nu) == pytest.approx(q, abs=1e-3)
    assert t_quantile(0.95, 9) == pytest.approx(2.262, abs=1e-3)
    assert t_quantile(0.95, 4) == pytest.approx(2.776, abs=1e-3)
    assert t_quantile(0.999, 100000) == pytest.approx(Z_999, rel=1e-4)   # the normal's


def _odometry(t):
    """A drive whose turn rate changes (omega = 0.8 sin(0.7 t)) at 0.3 m/s, as exact odometry rows."""
    th = 0.8 / 0.7 * (1 - np.cos(0.7 * t))
    dt = np.diff(t, prepend=t[0])
    x = np.cumsum(0.3 * np.cos(th) * dt)
    y = np.cumsum(0.3 * np.sin(th) * dt)
    return np.c_[t, x, y, th, np.full_like(t, 0.3), 0.8 * np.sin(0.7 * t)]


def test_estimate_recovers_a_known_offset_from_exact_fixes():
    od = OdometryTrack(_odometry(np.arange(0.0, 40.0, 0.002)))
    stamps = np.arange(1.0, 39.0, 0.125)
    tau = -0.137
    rng = np.random.default_rng(0)
    C = np.diag([1e-6, 1e-6, 1e-6])
    poses = od.pose_at(stamps + tau) + rng.normal(0, 1e-3, (stamps.size, 3))
    off = estimate_time_offset(stamps, poses, np.repeat(C[None], stamps.size, 0), od, k_wheel=1e-6)
    assert off.offset == pytest.approx(tau, abs=0.002)
    assert 0 < off.std < 0.002 and off.n_pairs > 200
    assert off.scale == pytest.approx((1.0, 1.0), abs=0.01)
    # the std is the jackknife's t_{K-1} 99.9 % interval as a normal's: x 4.781 / 3.2905 for K = 10
    assert off.blocks == 10 and off.std == pytest.approx(off.std_jackknife * 4.7809 / 3.2905, rel=1e-4)


def test_estimate_without_enough_pairs_says_why():
    od = OdometryTrack(_odometry(np.arange(0.0, 10.0, 0.01)))
    stamps = np.arange(1.0, 3.0, 0.2)
    off = estimate_time_offset(stamps, od.pose_at(stamps), np.repeat(np.eye(3)[None] * 1e-6, stamps.size, 0), od)
    assert off.offset == 0.0 and "fewer than 20" in off.reason


def _drive(seed, seconds=30.0):
    M, L = load_map(ASYM5), lidar_preset("simtwo")
    sim = run(World.from_map(M), L, DiffDriveRobot(errors=OdometryErrors(k_left=2.5e-5, k_right=2.5e-5)),
              figure_eight(M.field), seconds=seconds, seed=seed)
    return M, L, sim, np.c_[sim.odometry[:, 0], sim.odometry[:, 3:8]]


def _rmse_mm(M, L, od, scans, truth):
    """Position RMSE of the tracker's rows against the truth at each row's stamp (the truth's stamps are
    the first rays'; linear between them): a wrong stamp counts, as it does for whoever uses the row."""
    tr = Tracker(M, L, TrackerSettings(), odometry=od)
    rows = [tr.step(s) for s in scans]
    t = np.array([r.stamp for r in rows])
    P = np.array([r.pose for r in rows])
    T = np.c_[np.interp(t, truth[:, 0], truth[:, 1]), np.interp(t, truth[:, 0], truth[:, 2])]
    inside = (t >= truth[0, 0]) & (t <= truth[-1, 0])
    return 1e3 * math.sqrt(np.nanmean(np.sum((P[inside, :2] - T[inside]) ** 2, axis=1)))


def test_scans_stamped_at_the_last_ray_give_back_the_first_ray_result():
    M, L, sim, od = _drive(31)
    late = -last_ray_offset(sim.scans[0])             # 0.1994 s
    last = [replace(s, stamp=s.stamp + late) for s in sim.scans]
    off = learn_scan_offset(last, od, M, L, TrackerSettings())
    # 30 s of a wheel-slipping drive: the estimate's spread over seeds is about 5 ms (its std ~6 ms)
    assert off.offset == pytest.approx(-late, abs=0.025), off
    assert abs(off.offset + late) < 4 * off.std and off.std < 0.01
    first = _rmse_mm(M, L, od, sim.scans, sim.truth)
    raw = _rmse_mm(M, L, od, last, sim.truth)
    fixed = _rmse_mm(M, L, od, [replace(s, stamp=s.stamp + off.offset) for s in last], sim.truth)
    # back to the millimetre level: what is left is the stamp's error times the speed (0.25 m/s)
    assert fixed <= first + 2.0, (first, fixed, raw)
    assert raw > 10 * first, (first, fixed, raw)


def test_scans_stamped_at_the_first_ray_keep_them():
    M, L, sim, od = _drive(32)
    off0 = learn_scan_offset(sim.scans, od, M, L, TrackerSettings())
    assert abs(off0.offset) < 0.025 and abs(off0.offset) < 4 * off0.std, off0


def test_the_std_covers_the_spread_over_held_out_drives():
    """Ten drives (seeds 34-43, not looked at before this test) stamped at the last ray: the RMS of the
    reported std is at least the estimates' RMS error against the truth and no error is beyond the
    99.9 % interval (|z| < 3.29). The jackknife's own std (the reported one before) is about 13 % short
    of the spread over 200 drives (bench/mc_scan_offset.py: RMSE 4.5 ms, its RMS 4.0 ms)."""
    e, s, s_jk = [], [], []
    for seed in range(34, 44):
        M, L, sim, od = _drive(seed)
        late = -last_ray_offset(sim.scans[0])
        off = learn_scan_offset([replace(x, stamp=x.stamp + late) for x in sim.scans], od, M, L, TrackerSettings())
        e.append(off.offset + late)
        s.append(off.std)
        s_jk.append(off.std_jackknife)
    e, s, s_jk = map(np.array, (e, s, s_jk))
    rmse, rms = math.sqrt(np.mean(e ** 2)), math.sqrt(np.mean(s ** 2))
    assert rmse < 0.01, e
    assert rms >= rmse, (rmse, rms, e, s)
    assert np.all(np.abs(e) < Z_999 * s), e / s
    np.testing.assert_allclose(s / s_jk, t_quantile(0.999, 9) / Z_999)


@pytest.fixture(scope="module")
def late_bag(tmp_path_factory):
    """A 30 s drive as a ROS 1 bag (odometry on /tf) whose scans are stamped at their last ray, and the
    same with first-ray stamps."""
    d = tmp_path_factory.mktemp("scanstamp")
    M, L, sim, od = _drive(33)
    late = -last_ray_offset(sim.scans[0])
    paths = {}
    for name, shift in (("first", 0.0), ("last", late)):
        p = paths[name] = d / f"{name}.bag"
        with RecordingWriter(p, "ros1") as w:
            w.write_transforms("/tf_static", 0.0, [("base_footprint", "lidar", 0.0, 0.0, 0.0)])
            r0 = sim.odometry[0]   # standing for 1 s before the drive: the first scan is inside the odometry
            w.write_transforms("/tf", r0[0], [("odom", "base_footprint", r0[3], r0[4], r0[5])])
            for row in sim.odometry:
                w.write_transforms("/tf", row[0] + 1.0, [("odom", "base_footprint", row[3], row[4], row[5])])
            for scan in sim.scans:
                w.write_scan("/scan", replace(scan, stamp=scan.stamp + 1.0 + shift), frame_id="lidar")
    return d, paths, late


def _localize(*args):
    r = runner.invoke(app, ["localize", *map(str, args)])
    assert r.exit_code == 0, r.output
    return r.output


def test_cli_scan_stamp_last_and_auto(late_bag):
    d, paths, late = late_bag
    _localize(paths["first"], "--map", ASYM5, "--tracker", "ekf", "--out", d / "A.csv")
    out = _localize(paths["last"], "--map", ASYM5, "--tracker", "ekf", "--scan-stamp", "last", "--out", d / "B.csv")
    assert "scan stamp last: offset -199.4 ms" in out
    a, b = read_poses(d / "A.csv"), read_poses(d / "B.csv")
    np.testing.assert_allclose(b["stamp"], a["stamp"], atol=1e-6)
    # the same rows (but the last: its sweep ends at the odometry's last sample, stamps are in whole ns)
    np.testing.assert_allclose(b["x"][:-1], a["x"][:-1], atol=1e-6, equal_nan=True)
    np.testing.assert_allclose(b["x"], a["x"], atol=1e-3, equal_nan=True)
    cfg = json.loads((d / "B.config.json").read_text())["scan_stamp"]
    assert cfg["mode"] == "last" and cfg["offset"] == pytest.approx(-late, abs=1e-8)   # float32 in the bag
    out = _localize(paths["last"], "--map", ASYM5, "--tracker", "none", "--scan-stamp", "auto", "--out", d / "C.csv")
    assert "scan stamp auto: offset" in out
    cfg = json.loads((d / "C.config.json").read_text())["scan_stamp"]
    assert cfg["mode"] == "auto" and cfg["offset"] == pytest.approx(-late, abs=0.02) and cfg["n_pairs"] > 120
    c = read_poses(d / "C.csv")
    np.testing.assert_allclose(c["stamp"], np.asarray(a["stamp"]) + late + cfg["offset"], atol=1e-6)


def test_cli_scan_stamp_bad_values(late_bag, tmp_path):
    d, paths, _ = late_bag
    r = runner.invoke(app, ["localize", str(paths["first"]), "--map", ASYM5, "--scan-stamp", "middle",
                            "--out", str(tmp_path / "P.csv")])
    assert r.exit_code != 0
    assert "--scan-stamp: expected one of first, last, auto, got 'middle'" in r.output
    obs = tmp_path / "obs.csv"
    obs.write_text("stamp,anchor,range\n0.0,1,1.0\n")
    r = runner.invoke(app, ["localize", str(obs), "--map", ASYM5, "--scan-stamp", "last",
                            "--out", str(tmp_path / "Q.csv")])
    assert r.exit_code != 0
    assert "--scan-stamp last: for LiDAR scans" in r.output and "Traceback" not in r.output


NAV350 = Path("/work/shared/data/nav350-crob-lab/jarvis_circular_path_fast.bag")


def test_nav350_scans_are_stamped_after_their_sweep_and_a_weak_relocalization_is_refused(tmp_path):
    """The real NAV350 drive: the driver stamps each LaserScan about 0.17 s after its first ray (one
    0.125 s sweep and the transfer). With deskew off the scans are smeared and the tracker relocalizes
    often; a global hypothesis that leaves most detections unexplained (2 of 5) is no longer taken (it
    put 11 ok rows 7-12 m off; now 4, 2 of 4 detections explained: not "most")."""
    if not NAV350.exists():
        pytest.skip(f"{NAV350} not found (the shared data)")
    from evaluations.eval_nav350 import SCAN_TOPIC, TRUTH_TOPIC, derive_map
    from beaconloc.io.recording import open_recording
    from beaconloc.io.sources import lidar_for, read_recording
    from beaconloc.jobs.localize import resolve_frames
    from beaconloc.pipeline.localizer import LocalizerSettings

    derive_map(NAV350, tmp_path / "map.yaml")
    M = load_map(str(tmp_path / "map.yaml"))
    src = read_recording(NAV350, SCAN_TOPIC)
    fr = resolve_frames(src, need_odometry=True)
    L = lidar_for(src.first, fr.laser_mount)
    s = TrackerSettings(localizer=LocalizerSettings(min_intensity=3.0))
    off = learn_scan_offset(src.scans, fr.odometry, M, L, s)
    assert -0.2 < off.offset < -0.14 and off.std < 0.02, off
    with open_recording(NAV350) as rec:
        truth = rec.ground_truth(TRUTH_TOPIC)
    tr = Tracker(M, L, replace(s, deskew=False), odometry=fr.odometry)
    rows = [tr.step(replace(sc, stamp=sc.stamp + off.offset)) for sc in src.scans()]
    ok = [r for r in rows if r.status == "ok"]
    t = np.array([r.stamp for r in ok])
    e = np.hypot(np.array([r.x for r in ok]) - np.interp(t, truth[:, 0], truth[:, 1]),
                 np.array([r.y for r in ok]) - np.interp(t, truth[:, 0], truth[:, 2]))
    assert np.count_nonzero(e > 0.3) <= 4, np.round(e[e > 0.3], 2)
