"""The commands end to end, in-process: simulate -> localize -> evaluate, thesis, layout, bad input."""
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from beaconloc.io.formats import read_poses
from beaconloc.jobs.cli import app

runner = CliRunner()


def test_simulate_localize_evaluate(tmp_path):
    rec = tmp_path / "rec"
    r = runner.invoke(app, ["simulate", "--map", "robot-at-factory-lite-asym5", "--out", str(rec), "--seconds", "4",
                            "--clutter", "3", "--seed", "2"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "TRUTH.csv").is_file()
    poses = tmp_path / "POSES.csv"
    r = runner.invoke(app, ["localize", str(rec), "--map", "robot-at-factory-lite-asym5", "--out", str(poses)])
    assert r.exit_code == 0, r.output
    p = read_poses(poses)
    truth = np.loadtxt(tmp_path / "TRUTH.csv", delimiter=",", skiprows=1)
    assert len(p["stamp"]) == len(truth) == 20
    np.testing.assert_allclose(p["stamp"], truth[:, 0], atol=1e-6)
    assert (poses.with_suffix(".config.json")).is_file()
    r = runner.invoke(app, ["evaluate", str(poses), "--truth", str(tmp_path / "TRUTH.csv"), "--out",
                            str(tmp_path / "ev"), "--json"])
    assert r.exit_code == 0, r.output
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    # a moving robot without deskew: the rows it vouches for (ok) are off by centimetres at worst
    assert metrics["by_status"]["ok"]["position_m"]["max"] < 0.1
    assert metrics["status_counts"]["ok"] >= 10


@pytest.mark.parametrize("seed", [1, 3, 4])
def test_moving_robot_with_clutter_never_gets_a_confident_twin(tmp_path, seed):
    # A 10 s drive with clutter, single scans with the previous fix as the prior (--tracker prior). The
    # moving robot's skew can hide the true pose from the identification while the rectangle's
    # half-turned twin fits three beacons: such a pose, far outside the prior and explaining only part of
    # the scan, is ambiguous, never ok (each of these seeds had ok rows 1.4 m off before).
    rec = tmp_path / "rec"
    r = runner.invoke(app, ["simulate", "--map", "robot-at-factory-lite-asym5", "--out", str(rec), "--seconds", "10",
                            "--clutter", "3", "--seed", str(seed)])
    assert r.exit_code == 0, r.output
    poses = tmp_path / "POSES.csv"
    r = runner.invoke(app, ["localize", str(rec), "--map", "robot-at-factory-lite-asym5", "--out", str(poses)])
    assert r.exit_code == 0, r.output
    p = read_poses(poses)
    truth = np.loadtxt(tmp_path / "TRUTH.csv", delimiter=",", skiprows=1)
    ok = np.asarray(p["status"]) == "ok"
    err = np.hypot(p["x"] - truth[:, 1], p["y"] - truth[:, 2])
    assert ok.sum() >= 35
    assert err[ok].max() < 0.1, (np.asarray(p["stamp"])[ok][err[ok] > 0.1], err[ok].max())


def test_localize_bad_inputs(tmp_path):
    r = runner.invoke(app, ["localize", str(tmp_path / "missing"), "--map", "robot-at-factory-lite", "--out",
                            str(tmp_path / "p.csv")])
    assert r.exit_code == 2 and "no such file" in r.output
    r = runner.invoke(app, ["localize", str(tmp_path), "--map", "no-such-map", "--out", str(tmp_path / "p.csv")])
    assert r.exit_code == 2 and "unknown built-in map" in r.output
    r = runner.invoke(app, ["localize", str(tmp_path), "--map", "robot-at-factory-lite", "--out",
                            str(tmp_path / "p.csv"), "--initial-pose", "1,2"])
    assert r.exit_code == 2 and "three finite numbers" in r.output


def test_thesis_and_layout_commands(tmp_path):
    r = runner.invoke(app, ["thesis", "--out", str(tmp_path / "t"), "--trials", "3"])
    assert r.exit_code == 0, r.output
    for name in ("positions.csv", "beacons.csv", "positions_noisy.csv", "positions.png"):
        assert (tmp_path / "t" / name).is_file()
    r = runner.invoke(app, ["layout", "robot-at-factory-lite-asym5", "--step", "0.2", "--headings", "2", "--out",
                            str(tmp_path / "l")])
    assert r.exit_code == 0, r.output
    assert "ambiguous cells 0 of" in r.output
    rows = (tmp_path / "l" / "layout.csv").read_text().splitlines()
    assert rows[0] == "x,y,crlb_pos,crlb_theta,n_hypotheses" and len(rows) > 10


def test_localize_with_the_ekf_on_a_recording(tmp_path):
    rec = tmp_path / "rec"
    r = runner.invoke(app, ["simulate", "--map", "robot-at-factory-lite-asym5", "--out", str(rec), "--seconds", "6",
                            "--seed", "3"])
    assert r.exit_code == 0, r.output
    poses = tmp_path / "POSES.csv"
    r = runner.invoke(app, ["localize", str(rec), "--map", "robot-at-factory-lite-asym5", "--out", str(poses),
                            "--tracker", "ekf", "--odom-error", "0.02"])
    assert r.exit_code == 0, r.output
    p = read_poses(poses)
    truth = np.loadtxt(tmp_path / "TRUTH.csv", delimiter=",", skiprows=1)
    assert len(p["stamp"]) == len(truth) == 30 and "event" in p
    ok = p["status"] == "ok"
    assert ok.sum() >= 28
    err = np.hypot(p["x"][ok] - truth[ok, 1], p["y"][ok] - truth[ok, 2])
    assert err.max() < 0.02  # deskewed and fused: millimetres, against centimetres for single scans
    cfg = json.loads(poses.with_suffix(".config.json").read_text())
    assert cfg["tracker"] == "ekf" and cfg["odometry"] == "recording"
    r = runner.invoke(app, ["localize", str(rec), "--map", "robot-at-factory-lite-asym5", "--out", str(poses),
                            "--tracker", "ekf", "--odom-error", "-1"])
    assert r.exit_code == 2 and "--odom-error" in r.output
