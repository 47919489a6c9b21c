"""Frames from the recording: the laser mount and the odometry from /tf in ``localize``; ``evaluate
--align offset``; the real NAV350 recording (skipped when /work/shared/data is absent)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from beaconloc.io.formats import PosesWriter, read_poses, write_truth
from beaconloc.io.recording import RecordingWriter
from beaconloc.jobs.cli import app
from beaconloc.jobs.evaluate import evaluate, fit_offset
from beaconloc.model.maps import load_map
from beaconloc.sim.simulate import SimulationSpec, make_lidar, run_spec

ASYM5 = "robot-at-factory-lite-asym5"
MOUNT = (0.12, -0.04, 0.5)
runner = CliRunner()


@pytest.fixture(scope="module")
def tf_drive(tmp_path_factory):
    """A 4 s simulated drive written with the mount on /tf_static (base_footprint -> lidar) and the
    odometry only as /tf (odom -> base_footprint), no Odometry topic; ROS 1 bag."""
    d = tmp_path_factory.mktemp("tfdrive")
    sim = run_spec(SimulationSpec(map=load_map(ASYM5), lidar=make_lidar("simtwo", MOUNT), seconds=4.0, seed=3))
    p = d / "drive.bag"
    with RecordingWriter(p, "ros1") as w:
        w.write_transforms("/tf_static", sim.scans[0].stamp, [("base_footprint", "lidar", *MOUNT)])
        for row in sim.odometry:
            w.write_transforms("/tf", row[0], [("odom", "base_footprint", row[3], row[4], row[5])])
        for scan in sim.scans:
            w.write_scan("/scan", scan, frame_id="lidar")
    write_truth(d / "TRUTH.csv", sim.truth)
    return d, p, sim


def _localize(args):
    r = runner.invoke(app, ["localize", *map(str, args)])
    assert r.exit_code == 0, r.output
    return r.output


def test_mount_and_odometry_from_tf(tf_drive):
    d, bag, sim = tf_drive
    out = _localize([bag, "--map", ASYM5, "--tracker", "ekf", "--out", d / "P.csv"])
    assert "mount: tf base_footprint->lidar, odometry: tf odom->base_footprint" in out
    cfg = json.loads((d / "P.config.json").read_text())
    assert cfg["laser_mount_source"] == "tf base_footprint->lidar"
    assert cfg["odometry_source"] == "tf odom->base_footprint"
    np.testing.assert_allclose(cfg["laser_mount"], MOUNT, atol=1e-12)
    # the same as typing the mount by hand; the odometry from /tf is the simulator's
    _localize([bag, "--map", ASYM5, "--tracker", "ekf", "--laser-mount", ",".join(map(str, MOUNT)),
               "--out", d / "P_hand.csv"])
    a, b = read_poses(d / "P.csv"), read_poses(d / "P_hand.csv")
    assert list(a["status"]) == list(b["status"])
    np.testing.assert_allclose(a["x"], b["x"], atol=1e-9, equal_nan=True)
    assert json.loads((d / "P_hand.config.json").read_text())["laser_mount_source"] == "--laser-mount"
    ev = evaluate(d / "P.csv", d / "TRUTH.csv")
    assert ev.status_counts()["ok"] == len(sim.scans)
    assert ev.position.max < 0.01  # mm-level with the right mount (a wrong one is ~0.1 m off: below)


def test_no_mount_in_tf_is_an_error_naming_both_frames(tf_drive):
    d, bag, _ = tf_drive
    r = runner.invoke(app, ["localize", str(bag), "--map", ASYM5, "--base-frame", "base_link",
                            "--out", str(d / "E.csv")])
    assert r.exit_code == 2
    msg = " ".join(r.output.split())
    assert "no transform from the base frame 'base_link' to the scan frame 'lidar'" in msg
    assert "frames: base_footprint, lidar, odom" in msg
    r = runner.invoke(app, ["localize", str(bag), "--map", ASYM5, "--tracker", "ekf", "--odom-frame", "world",
                            "--out", str(d / "E.csv")])
    assert r.exit_code == 2 and "--odom-frame 'world' is not in the recording's /tf" in " ".join(r.output.split())


def test_without_tf_the_mount_is_the_default_and_said_so(tmp_path):
    sim = run_spec(SimulationSpec(map=load_map(ASYM5), lidar=make_lidar("simtwo", MOUNT), seconds=0.6, seed=1))
    p = tmp_path / "rec"
    with RecordingWriter(p) as w:
        for scan in sim.scans:
            w.write_scan("/scan", scan, frame_id="laser")
    write_truth(tmp_path / "TRUTH.csv", sim.truth)
    out = _localize([p, "--map", ASYM5, "--out", tmp_path / "P.csv"])
    assert "mount: default (0, 0, 0): no /tf in the recording" in out
    ev = evaluate(tmp_path / "P.csv", tmp_path / "TRUTH.csv")
    assert ev.position.n == 0 or ev.position.median > 0.05  # the unknown 0.13 m mount shows


def _poses_with_offset(tmp_path, D, noise=0.0, seed=0):
    """TRUTH (the other unit's reference point) and POSES (ours) related by T_map_theirs = T_map_ours D."""
    rng = np.random.default_rng(seed)
    n = 60
    t = np.arange(n) * 0.1
    ours = np.column_stack([np.cos(0.3 * t) * 2, np.sin(0.3 * t) * 2, np.mod(0.3 * t + math.pi, 2 * math.pi) - math.pi])
    c, s = np.cos(ours[:, 2]), np.sin(ours[:, 2])
    theirs = np.column_stack([ours[:, 0] + c * D[0] - s * D[1], ours[:, 1] + s * D[0] + c * D[1], ours[:, 2] + D[2]])
    theirs[:, 2] = np.mod(theirs[:, 2] + math.pi, 2 * math.pi) - math.pi
    est = ours + noise * rng.standard_normal(ours.shape)
    write_truth(tmp_path / "TRUTH.csv", np.column_stack([t, theirs]))
    with PosesWriter(tmp_path / "POSES.csv") as w:
        for k in range(n):
            w.write(t[k], *est[k], 1e-4, 1e-4, 1e-4, 4, "ok")
    return tmp_path / "POSES.csv", tmp_path / "TRUTH.csv"


def test_align_offset_recovers_a_known_offset_exactly(tmp_path):
    D = (0.09, -0.02, math.radians(0.5))
    poses, truth = _poses_with_offset(tmp_path, D)
    raw = evaluate(poses, truth)
    assert raw.position.rmse == pytest.approx(math.hypot(*D[:2]), rel=1e-6)  # before: the offset itself
    ev = evaluate(poses, truth, align="offset")
    a = ev.alignment
    np.testing.assert_allclose([a["dx"], a["dy"], a["dtheta"]], D, atol=1e-9)
    assert a["n"] == 60 and a["rows"] == "ok"
    assert ev.position.max < 1e-9 and ev.heading.max < 1e-9
    assert a["before_alignment"]["position_rmse_m"] == pytest.approx(math.hypot(*D[:2]), rel=1e-6)
    # by hand: one pose at the origin heading +y, theirs 1 m ahead -> (0, 1); dx = 1, dy = 0
    np.testing.assert_allclose(fit_offset([[0, 0, math.pi / 2]], [[0, 1, math.pi / 2]]), [1, 0, 0], atol=1e-12)


def test_align_offset_cli_prints_and_writes_it(tmp_path):
    D = (-0.05, 0.03, math.radians(-2.0))
    poses, truth = _poses_with_offset(tmp_path, D, noise=1e-3)
    r = runner.invoke(app, ["evaluate", str(poses), "--truth", str(truth), "--align", "offset"])
    assert r.exit_code == 0, r.output
    assert "T_ours_theirs dx -50." in " ".join(r.output.split())
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["alignment"]["dx"] == pytest.approx(-0.05, abs=1e-3)
    assert m["alignment"]["dtheta"] == pytest.approx(math.radians(-2.0), abs=1e-3)
    assert m["position_m"]["rmse"] < 3e-3  # the 1 mm noise per axis, carried by the 2 deg heading noise
    r = runner.invoke(app, ["evaluate", str(poses), "--truth", str(truth)])
    assert "alignment" not in json.loads((tmp_path / "metrics.json").read_text())  # no flag: no change
    r = runner.invoke(app, ["evaluate", str(poses), "--truth", str(truth), "--align", "similarity"])
    assert r.exit_code == 2 and "align: expected one of none, offset, offset+time, got 'similarity'" in r.output


def _circle(t):
    """A drive on a circle of 2 m at 0.3 rad/s (0.6 m/s), heading along the circle: (n, 3) poses."""
    return np.column_stack([2 * np.cos(0.3 * t), 2 * np.sin(0.3 * t), np.mod(0.3 * t + math.pi, 2 * math.pi) - math.pi])


def _figure_eight(t):
    """A figure eight (speed and turn rate vary: on a circle at constant speed a time offset is a
    constant robot-frame offset, and the two could not be told apart): (n, 3) poses."""
    x, y = 2 * np.cos(0.3 * t), np.sin(0.6 * t)
    return np.column_stack([x, y, np.arctan2(0.6 * np.cos(0.6 * t), -0.6 * np.sin(0.3 * t))])


def test_align_offset_time_recovers_a_known_time_offset_and_offset(tmp_path):
    D, tau = (0.09, -0.02, math.radians(0.5)), -0.0625
    t = np.arange(80) * 0.125
    tt = np.arange(-40, 880) * 0.0125                 # truth at 80 Hz over a longer span
    theirs = _figure_eight(tt)
    c, s = np.cos(theirs[:, 2]), np.sin(theirs[:, 2])
    theirs = np.column_stack([theirs[:, 0] + c * D[0] - s * D[1], theirs[:, 1] + s * D[0] + c * D[1],
                              np.mod(theirs[:, 2] + D[2] + math.pi, 2 * math.pi) - math.pi])
    write_truth(tmp_path / "TRUTH.csv", np.column_stack([tt, theirs]))
    ours = _figure_eight(t + tau)       # our row at s is their pose at s + tau
    with PosesWriter(tmp_path / "POSES.csv") as w:
        for k in range(t.size):
            w.write(t[k], *ours[k], 1e-6, 1e-6, 1e-6, 4, "ok")
    off = evaluate(tmp_path / "POSES.csv", tmp_path / "TRUTH.csv", align="offset")
    ev = evaluate(tmp_path / "POSES.csv", tmp_path / "TRUTH.csv", align="offset+time")
    a = ev.alignment
    assert a["time_offset"] == pytest.approx(tau, abs=2e-4)
    np.testing.assert_allclose([a["dx"], a["dy"], a["dtheta"]], D, atol=2e-4)
    # up to 50 mm of motion in 62.5 ms: the offset alone removes part of it (10 mm RMSE left), the time offset all
    assert off.position.rmse > 0.008 and ev.position.rmse < 1e-3


def test_truth_sigma_adds_the_references_covariance(tmp_path):
    t = np.arange(40) * 0.1
    truth = _circle(t)
    write_truth(tmp_path / "TRUTH.csv", np.column_stack([t, truth]))
    est = truth + np.array([0.01, 0.0, 0.0])
    with PosesWriter(tmp_path / "POSES.csv") as w:
        for k in range(t.size):
            w.write(t[k], *est[k], 1e-4, 1e-4, 1e-4, 4, "ok")
    plain = evaluate(tmp_path / "POSES.csv", tmp_path / "TRUTH.csv")
    ref = evaluate(tmp_path / "POSES.csv", tmp_path / "TRUTH.csv", truth_sigma=(0.004, 0.002, 0.05))
    # by hand, interior rows: |v| = 0.6 m/s, |omega| = 0.3 rad/s; var_x = 1e-4 + 0.004^2 + (0.05 * 0.6)^2
    k = 20
    assert ref.variance[k, 0] == pytest.approx(1e-4 + 0.004 ** 2 + (0.05 * 0.6) ** 2, rel=1e-3)
    assert ref.variance[k, 2] == pytest.approx(1e-4 + 0.002 ** 2 + (0.05 * 0.3) ** 2, rel=1e-3)
    assert plain.variance[k, 0] == pytest.approx(1e-4)
    assert ref.nees[k] == pytest.approx(0.01 ** 2 / ref.variance[k, 0], rel=1e-6)
    assert ref.consistency()["truth_sigma"] == [0.004, 0.002, 0.05]
    with pytest.raises(ValueError, match="truth_sigma: expected three finite numbers >= 0"):
        evaluate(tmp_path / "POSES.csv", tmp_path / "TRUTH.csv", truth_sigma=(0.004, -1, 0))
    r = runner.invoke(app, ["evaluate", str(tmp_path / "POSES.csv"), "--truth", str(tmp_path / "TRUTH.csv"),
                            "--truth-sigma", "0.004,x"])
    assert r.exit_code == 2 and "--truth-sigma: expected S_XY,S_THETA,S_T" in r.output
    r = runner.invoke(app, ["evaluate", str(tmp_path / "POSES.csv"), "--truth", str(tmp_path / "TRUTH.csv"),
                            "--truth-sigma", "0.004,0.002,0.05"])
    assert r.exit_code == 0 and "reference's covariance added" in " ".join(r.output.split())


NAV350 = Path("/work/shared/data/nav350-crob-lab/jarvis_circular_path_fast.bag")


@pytest.mark.skipif(not NAV350.exists(), reason=f"{NAV350} not present (real data, not shipped)")
def test_nav350_mount_and_odometry_from_tf(tmp_path):
    from evaluations.eval_nav350 import SCAN_TOPIC, derive_map, export_truth

    centres = derive_map(NAV350, tmp_path / "map.yaml")
    assert len(centres) == 6  # the 6 reflectors of the lab
    export_truth(NAV350, tmp_path / "TRUTH.csv")
    out = _localize([NAV350, "--map", tmp_path / "map.yaml", "--scan-topic", SCAN_TOPIC, "--min-intensity", "3",
                     "--tracker", "ekf", "--out", tmp_path / "P.csv"])
    cfg = json.loads((tmp_path / "P.config.json").read_text())
    assert cfg["laser_mount_source"] == "tf base_footprint->base_laser_navigation_link"
    assert cfg["odometry_source"] == "tf odom->base_footprint"
    np.testing.assert_allclose(cfg["laser_mount"], [0.194, 0.0, 0.0], atol=1e-9)
    assert "odometry: tf odom->base_footprint" in out
    ev = evaluate(tmp_path / "P.csv", tmp_path / "TRUTH.csv", align="offset")
    counts = ev.status_counts()
    assert counts["ok"] >= 0.9 * ev.n_rows
    # Bound: the NAV350's own pose scatters by several cm while moving (its README), the map is built
    # from its detections (cluster std 30-50 mm); after removing the constant offset the ok rows stay
    # within 40 mm RMSE and 0.15 m at worst, heading within 3 deg RMSE (measured: 20 mm, 62 mm, 1.6 deg).
    ok = ev.by_status["ok"]
    assert ok["position"].rmse < 0.04 and ok["position"].max < 0.15
    assert math.degrees(ok["heading"].rmse) < 3.0
