"""Beacon survey (issue 17): beacons found, clutter rejected, accuracy against the truth and the solver's own
covariance, the map file written and read back, a known map kept (moved, missing, new), bad input."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

pytest.importorskip("gtsam", reason="the survey needs GTSAM (pip install -e '.[survey]')")

from typer.testing import CliRunner  # noqa: E402

from beaconloc.jobs.cli import app  # noqa: E402
from beaconloc.model.maps import Cylinder, load_map, map_from_dict  # noqa: E402
from beaconloc.model.sensors import RangeNoise, lidar_preset  # noqa: E402
from beaconloc.pipeline.survey import CHI2_2DOF_999, SurveySettings, survey  # noqa: E402
from beaconloc.sim.robot import DiffDriveRobot, OdometryErrors  # noqa: E402
from beaconloc.sim.scenarios import PathFollow, run  # noqa: E402
from beaconloc.sim.simulate import write_recording  # noqa: E402
from beaconloc.sim.simulator import World  # noqa: E402

R = 0.04
#: a 7 m x 5 m hall: 8 reflectors, 2 clutter cylinders of other radii (2.5 and 7 cm)
BEACONS = [(1.0, 1.0), (3.5, 0.6), (6.0, 1.2), (6.3, 3.8), (3.6, 4.4), (0.8, 4.0), (2.2, 2.6), (4.9, 2.4)]
CLUTTER = [Cylinder(2.3, 1.3, 0.025), Cylinder(4.8, 3.6, 0.07)]
PATH = np.array([[1.6, 1.8], [5.4, 1.8], [5.4, 3.2], [1.6, 3.2]])


def hall(beacons=BEACONS) -> "object":
    return map_from_dict({"name": "hall", "beacons": [{"id": i + 1, "x": x, "y": y, "radius": R}
                                                      for i, (x, y) in enumerate(beacons)],
                          "field": {"x_min": 0, "x_max": 7, "y_min": 0, "y_max": 5},
                          "walls": [[0, 0, 7, 0], [7, 0, 7, 5], [7, 5, 0, 5], [0, 5, 0, 0]]})


@pytest.fixture(scope="module")
def drive():
    """A 16 s loop with the Hokuyo preset at 1 cm noise and mildly wrong wheel odometry."""
    m = hall()
    lidar = lidar_preset("hokuyo-270").with_(noise=RangeNoise(constant=0.01), scan_period=0.1)
    world = World.from_map(m, include_walls=True, clutter=CLUTTER)
    robot = DiffDriveRobot(errors=OdometryErrors(radius_scale_left=1.002, wheel_base_scale=1.01))
    sim = run(world, lidar, robot, PathFollow(PATH, closed=True, speed=0.5, lookahead=0.3), seconds=16.0, seed=3)
    odom = np.column_stack([sim.odometry[:, 0], sim.odometry[:, 3:8]])
    return m, sim, lidar, odom


def _errors(res, m):
    """(found pairs of (surveyed, true index), errors (n, 2))."""
    pairs = []
    for b in res.beacons:
        d = np.hypot(m.beacon_xy[:, 0] - b.x, m.beacon_xy[:, 1] - b.y)
        if d.min() < 0.1:
            pairs.append((b, int(d.argmin())))
    err = np.array([[b.x - m.beacons[i].x, b.y - m.beacons[i].y] for b, i in pairs])
    return pairs, err


def test_survey_finds_every_reflector_and_rejects_clutter(drive):
    m, sim, lidar, odom = drive
    res = survey(sim.scans, odom, lidar, SurveySettings(radius=R), initial_pose=sim.truth[0, 1:])
    pairs, err = _errors(res, m)
    assert sorted(i for _, i in pairs) == list(range(len(BEACONS)))       # every reflector, once
    assert len(res.beacons) == len(BEACONS)                               # no phantom (clutter rejected)
    for c in CLUTTER:
        assert min(math.hypot(b.x - c.x, b.y - c.y) for b in res.beacons) > 0.3
    assert float(np.sqrt(np.mean(np.sum(err ** 2, 1)))) < 0.005
    # the covariance is a promise: no truth far outside its 99.9 % ellipse
    nees = [e @ np.linalg.solve(b.cov, e) for (b, _), e in zip(pairs, err)]
    assert max(nees) < 3 * CHI2_2DOF_999
    assert [b.id for b in sorted(res.beacons, key=lambda b: (round(b.x, 3), round(b.y, 3)))] == \
        [f"S{k:03d}" for k in range(1, len(BEACONS) + 1)]
    assert all(b.sightings >= 5 and b.status == "new" for b in res.beacons)
    # the solved trajectory follows the truth
    e = res.poses[:, 1:3] - sim.truth[:, 1:3]
    assert float(np.sqrt(np.nanmean(np.sum(e ** 2, 1)))) < 0.01


def test_known_map_reports_moved_missing_new_and_one_moved_does_not_bend_the_others(drive):
    m, sim, lidar, odom = drive
    known = [list(p) for p in BEACONS[:-1]]          # beacon 8 is not in the known map: new
    known[2] = [6.0, 1.23]                           # beacon 3 stands 3 cm from where the known map says: moved
    known.append([3.4, 2.4])                         # a known beacon that is not there (in clear view): missing
    km = hall(known)
    res = survey(sim.scans, odom, lidar, SurveySettings(radius=R), known=km)
    by_id = {b.id: b for b in res.beacons}
    assert sorted(b.id for b in res.moved) == ["3"]
    mv = by_id["3"]
    assert mv.displacement[1] == pytest.approx(-0.03, abs=0.005) and mv.mahalanobis > 4
    assert [x.id for x in res.missing] == ["8"]
    assert [b.id for b in res.new] == ["S001"] and abs(by_id["S001"].x - 4.9) < 0.01
    kept = [b for b in res.beacons if b.status == "kept"]
    assert len(kept) == 6
    for b in kept:      # robust anchoring: the others stay where they are
        i = int(b.id) - 1
        assert math.hypot(b.x - BEACONS[i][0], b.y - BEACONS[i][1]) < 0.005


def test_cli_writes_the_map_file_and_it_loads(drive, tmp_path):
    m, sim, lidar, odom = drive
    rec = tmp_path / "rec"
    write_recording(sim, rec)
    out = tmp_path / "MAP.yaml"
    x, y, th = (float(v) for v in sim.truth[0, 1:])
    r = CliRunner().invoke(app, ["survey", str(rec), "--radius", str(R), "--out", str(out), "--initial-pose",
                                 f"{x!r},{y!r},{th!r}", "--range-sigma", "0.01"])
    assert r.exit_code == 0, r.output
    doc = yaml.safe_load(out.read_text())
    ids = [b["id"] for b in doc["beacons"]]
    assert ids == [f"S{k:03d}" for k in range(1, len(BEACONS) + 1)]
    for b in doc["beacons"]:
        xx, xy, yy = b["cov"]
        assert 0 < xx < 1e-3 and 0 < yy < 1e-3 and xy * xy < xx * yy     # the frame's uncertainty included
        assert b["sightings"] >= 5 and b["radius"] == R
    f = doc["field"]
    px, py = sim.truth[:, 1], sim.truth[:, 2]
    assert f["x_min"] == pytest.approx(px.min() - 0.5, abs=0.02) and f["y_max"] == pytest.approx(py.max() + 0.5, abs=0.02)
    assert (tmp_path / "survey.png").stat().st_size > 10_000
    # anchored to the true map, every beacon keeps its id (the S001 map of a plain survey loads too: test_cli_mount_...)
    out2 = tmp_path / "KEPT.yaml"
    known = tmp_path / "known.yaml"
    known.write_text(yaml.safe_dump({"beacons": [{"id": i + 1, "x": bx, "y": by, "radius": R}
                                                 for i, (bx, by) in enumerate(BEACONS)]}))
    r = CliRunner().invoke(app, ["survey", str(rec), "--radius", str(R), "--out", str(out2), "--map", str(known),
                                 "--range-sigma", "0.01", "--no-plot"])
    assert r.exit_code == 0, r.output
    loaded = load_map(out2)
    assert len(loaded.beacons) == len(BEACONS)
    assert np.abs(loaded.beacon_xy - np.array(BEACONS)).max() < 0.005


def test_cli_bad_input_is_one_line(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["survey", str(tmp_path / "nope"), "--radius", "0.04", "--out", str(tmp_path / "m.yaml")])
    assert r.exit_code == 2 and "give exactly one of --initial-pose" in r.output
    r = runner.invoke(app, ["survey", str(tmp_path / "nope"), "--radius", "-1", "--out", str(tmp_path / "m.yaml"),
                            "--initial-pose", "0,0,0"])
    assert r.exit_code == 2 and "--radius: expected a finite number >= 0" in r.output
    r = runner.invoke(app, ["survey", str(tmp_path / "nope"), "--radius", "0.04", "--out", str(tmp_path / "m.yaml"),
                            "--initial-pose", "0,0,0"])
    assert r.exit_code == 2 and "no such file or folder" in r.output and "Traceback" not in r.output
    with pytest.raises(ValueError, match="flat reflectors"):
        SurveySettings(radius=0.0)


def test_frame_jacobian_is_the_rigid_motion_of_the_map():
    """d L / d delta against finite differences of L' = T0 Exp(delta) T0^-1 L (hand-checkable at theta 0:
    a turn about the start moves a point 2 m ahead sideways by 2 m per rad)."""
    from beaconloc.pipeline.survey import _compose, _frame_jacobian, _inverse

    assert np.allclose(_frame_jacobian(np.zeros(3), [2.0, 0.0]), [[1, 0, 0], [0, 1, 2]])
    T0, L = np.array([1.0, -2.0, 0.7]), np.array([4.0, 3.0])
    J = _frame_jacobian(T0, L)
    for i in range(3):
        d = np.zeros(3)
        d[i] = 1e-6
        p = _compose(_inverse(T0), [*L, 0.0])
        moved = _compose(_compose(T0, d), p)[:2]       # a small delta: Exp(delta) ~ the pose delta
        assert np.allclose((moved - L) / 1e-6, J[:, i], atol=1e-4)


def test_frame_uncertainty_is_in_every_beacons_covariance(drive):
    """The frame is the initial pose; the first scan's deskew odometry makes it uncertain: cov = the
    shape's (cov_shape, frame exact) + J Q J^T, and the truth lies inside every 99.9 % ellipse."""
    from beaconloc.pipeline.survey import _frame_jacobian

    m, sim, lidar, odom = drive
    res = survey(sim.scans, odom, lidar, SurveySettings(radius=R), initial_pose=sim.truth[0, 1:])
    sig = np.array(res.stats["frame_sigma"])
    assert sig[2] > 1e-4                                  # the robot moves during the first sweep
    Q = np.diag(sig ** 2)
    for b in res.beacons:
        J = _frame_jacobian(sim.truth[0, 1:], [b.x, b.y])
        assert np.allclose(b.cov, b.cov_shape + J @ Q @ J.T, rtol=1e-9, atol=1e-15)
    pairs, err = _errors(res, m)
    nees = [e @ np.linalg.solve(b.cov, e) for (b, _), e in zip(pairs, err)]
    assert max(nees) < CHI2_2DOF_999


def test_key_scans_thin_the_batch_and_keep_the_accuracy(drive):
    m, sim, lidar, odom = drive
    thin = survey(sim.scans, odom, lidar, SurveySettings(radius=R), initial_pose=sim.truth[0, 1:])
    full = survey(sim.scans, odom, lidar, SurveySettings(radius=R, key_distance=0.0, key_turn=0.0),
                  initial_pose=sim.truth[0, 1:])
    assert full.stats["key_scans"] == full.stats["scans"] == len(sim.scans)
    # 0.5 m/s, 10 Hz: a key scan every 10 cm is every second scan (or sooner on a turn)
    assert thin.stats["key_scans"] < 0.7 * len(sim.scans)
    assert thin.poses.shape == (len(sim.scans), 4) and thin.solved.sum() <= thin.stats["key_scans"]
    for res in (thin, full):
        pairs, err = _errors(res, m)
        assert len(pairs) == len(res.beacons) == len(BEACONS)
        assert float(np.sqrt(np.mean(np.sum(err ** 2, 1)))) < 0.005
    assert max(b.sightings for b in thin.beacons) <= thin.stats["key_scans"]


MOUNT = (0.15, -0.05, 0.3)


def test_cli_mount_and_odometry_from_tf_learned_gate_text_ids(tmp_path):
    """A recording with the mount only on /tf_static, the odometry only on /tf and no --min-intensity:
    the survey takes both from /tf and learns the gate; its S001... map loads with load_map."""
    from beaconloc.io.recording import RecordingWriter

    m = hall()
    lidar = lidar_preset("hokuyo-270").with_(noise=RangeNoise(constant=0.01), scan_period=0.1, T_base_laser=MOUNT)
    world = World.from_map(m, include_walls=True, clutter=CLUTTER)
    robot = DiffDriveRobot(errors=OdometryErrors(radius_scale_left=1.002, wheel_base_scale=1.01))
    sim = run(world, lidar, robot, PathFollow(PATH, closed=True, speed=0.5, lookahead=0.3), seconds=12.0, seed=4)
    rec = tmp_path / "drive.bag"
    with RecordingWriter(rec, "ros1") as w:
        w.write_transforms("/tf_static", sim.scans[0].stamp, [("base_link", "laser", *MOUNT)])
        for row in sim.odometry:
            w.write_transforms("/tf", row[0], [("odom", "base_link", row[3], row[4], row[5])])
        for scan in sim.scans:
            w.write_scan("/scan", scan, frame_id="laser")
    out = tmp_path / "MAP.yaml"
    x, y, th = (float(v) for v in sim.truth[0, 1:])
    r = CliRunner().invoke(app, ["survey", str(rec), "--radius", str(R), "--out", str(out), "--initial-pose",
                                 f"{x!r},{y!r},{th!r}", "--range-sigma", "0.01", "--no-plot"])
    assert r.exit_code == 0, r.output
    assert "(tf base_link->laser); odometry: tf odom->base_link; intensity gate" in r.output and "(auto:" in r.output
    doc = yaml.safe_load(out.read_text())
    assert doc["survey"]["laser_mount"] == pytest.approx(list(MOUNT), abs=1e-6)
    assert doc["survey"]["intensity_gate"] == "auto" and doc["survey"]["min_intensity"] > 1000
    loaded = load_map(out)
    assert [b.id for b in loaded.beacons] == [f"S{k:03d}" for k in range(1, len(BEACONS) + 1)]
    d = np.hypot(*(loaded.beacon_xy[:, None, :] - np.array(BEACONS)[None]).transpose(2, 0, 1)).min(1)
    assert d.max() < 0.01          # the 15 cm mount applied (the frame's error is part of this: < 1 cm here)


@pytest.fixture(scope="module")
def still_drive():
    """1.5 s standing at the start pose (20 Hz scans), then 8 s of the loop, with slipping odometry."""
    m = hall()
    lidar = lidar_preset("hokuyo-270").with_(noise=RangeNoise(constant=0.01))
    world = World.from_map(m, include_walls=True, clutter=CLUTTER)
    robot = DiffDriveRobot(errors=OdometryErrors(k_left=2.5e-5, k_right=2.5e-5, radius_scale_left=1.003,
                                                 wheel_base_scale=1.01))
    sim = run(world, lidar, robot, PathFollow(PATH, closed=True, speed=0.5, lookahead=0.3, pause=1.5),
              seconds=9.5, seed=5)
    odom = np.column_stack([sim.odometry[:, 0], sim.odometry[:, 3:8]])
    return m, sim, lidar, odom


def test_pause_holds_the_start_pose_and_the_odometry():
    lidar = lidar_preset("hokuyo-270")
    sim = run(World.from_map(hall(), include_walls=True), lidar, DiffDriveRobot(errors=OdometryErrors(k_left=1e-4)),
              PathFollow(PATH, speed=0.5, pause=1.0), seconds=2.0, seed=1)
    still = sim.truth[:, 0] <= 1.0
    assert np.all(sim.truth[still, 1:] == sim.truth[0, 1:])
    assert not np.all(sim.truth[~still, 1:] == sim.truth[0, 1:])
    od = sim.odometry[sim.odometry[:, 0] <= 1.0]
    assert np.all(od[:, 3:6] == od[0, 3:6]) and np.all(od[:, 6:8] == 0)
    with pytest.raises(ValueError, match="pause must be a finite number >= 0"):
        PathFollow(PATH, pause=-1.0)


def test_standstill_scans_share_the_start_pose_and_pin_the_frame(still_drive):
    m, sim, lidar, odom = still_drive
    st = SurveySettings(radius=R, odom_slip=1.25e-5, odom_turn_slip=2e-4)
    res = survey(sim.scans, odom, lidar, st, initial_pose=sim.truth[0, 1:])
    sweep = abs(lidar.time_increment) * lidar.n_rays
    n_still = int(np.sum(sim.truth[:, 0] + sweep < 1.5))     # every ray of these scans taken at rest
    assert res.stats["standstill_scans"] in (n_still, n_still + 1)
    assert max(res.stats["frame_sigma"]) < 1e-5                  # no motion to deskew: the frame is exact
    assert np.allclose(res.poses[:n_still, 1:], res.poses[0, 1:])
    pairs, err = _errors(res, m)
    assert len(pairs) == len(BEACONS) == len(res.beacons)
    assert float(np.sqrt(np.mean(np.sum(err ** 2, 1)))) < 0.003     # absolute, in the frame of the start pose
    nees = [e @ np.linalg.solve(b.cov, e) for (b, _), e in zip(pairs, err)]
    assert max(nees) < CHI2_2DOF_999
    # the same drive from a moving start: no standstill, the frame uncertain by the first sweep's odometry
    moving = [s for s, t in zip(sim.scans, sim.truth[:, 0]) if t >= 1.5]
    res2 = survey(moving, odom, lidar, st, initial_pose=sim.truth[sim.truth[:, 0] >= 1.5][0, 1:])
    assert res2.stats["standstill_scans"] == 0 and max(res2.stats["frame_sigma"]) > 1e-4


NAV350_BAG = "/work/shared/data/nav350-crob-lab/jarvis_circular_path_fast.bag"


@pytest.mark.skipif(not __import__("os").path.exists(NAV350_BAG), reason=f"{NAV350_BAG} not present (real data)")
def test_nav350_keeps_its_six_reflectors_and_drops_the_glints(tmp_path):
    """The real NAV350 drive: all 6 reflectors of its own detections found (within 5 cm after the rigid
    alignment); the weak spots on the far wall seen only from a few viewpoints (6 sightings, in 3 of
    41-59 scans that had them in clear view nearer than their median range) are rejected as glints."""
    from evaluations.eval_survey_nav350 import run as run_nav350

    r = run_nav350(NAV350_BAG, tmp_path)
    res = r["result"]
    assert len(r["rows"]) == 6 and r["aligned_rms"] < 0.05
    assert len(r["extra"]) <= 1
    assert sum("median detection range" in c.reason for c in res.rejected) >= 2


def test_the_batch_solves_the_odometry_calibration(drive):
    """The fixture's robot: left wheel 0.2 % large, wheel base b 1 % long. The true motion is then the
    odometry's path scaled by 1.001, its heading change by 1 / 1.01, plus -0.002 / b rad per metre
    (the larger left wheel curves it right): the survey's calibration c (scale, curvature per metre,
    turn scale) comes out near (0.001, -0.002 / b, 1 / 1.01 - 1)."""
    m, sim, lidar, odom = drive
    res = survey(sim.scans, odom, lidar, SurveySettings(radius=R, calibrate_odometry=True),
                 initial_pose=sim.truth[0, 1:])
    b = DiffDriveRobot().params.wheel_base
    c = res.stats["odometry_calibration"]
    assert c[0] == pytest.approx(0.001, abs=0.002)
    assert c[1] == pytest.approx(-0.002 / b, abs=0.003)
    assert c[2] == pytest.approx(1 / 1.01 - 1, abs=0.003)
    off = survey(sim.scans, odom, lidar, SurveySettings(radius=R), initial_pose=sim.truth[0, 1:])
    assert off.stats["odometry_calibration"] is None


def test_a_common_range_error_widens_each_beacon_along_its_line_of_sight():
    """From one pose at rest (a standstill survey, the pose pinned by the frame), a range offset beta common
    to every detection moves each beacon by beta along the unit vector u from the laser to it: the consider
    term adds exactly sigma_beta^2 u u^T to its covariance (and to its shape covariance)."""
    lidar = lidar_preset("hokuyo-270").with_(noise=RangeNoise(constant=0.01))
    world = World.from_map(hall(), include_walls=True, clutter=CLUTTER)
    sim = run(world, lidar, DiffDriveRobot(), PathFollow(PATH, closed=True, speed=0.5, pause=1.5), seconds=1.0,
              seed=5)
    odom = np.column_stack([sim.odometry[:, 0], sim.odometry[:, 3:8]])
    sig = 0.002
    res = [survey(sim.scans, odom, lidar, SurveySettings(radius=R, range_bias_sigma=s), initial_pose=sim.truth[0, 1:])
           for s in (0.0, sig)]
    assert res[0].stats["standstill_scans"] == len(sim.scans) and len(res[0].beacons) >= 6
    p = sim.truth[0, 1:3]
    for a, b in zip(*(r.beacons for r in res)):
        assert (a.x, a.y) == (b.x, b.y)                      # the positions are not touched
        u = np.array([a.x - p[0], a.y - p[1]]) / math.hypot(a.x - p[0], a.y - p[1])
        assert np.allclose((b.cov - a.cov) / sig ** 2, np.outer(u, u), atol=1e-3)
        assert np.allclose(b.cov_shape - a.cov_shape, b.cov - a.cov)
    with pytest.raises(ValueError, match="range_bias_sigma: expected a finite number >= 0"):
        SurveySettings(range_bias_sigma=-1e-3)
