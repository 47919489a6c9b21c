"""``--tracker none`` (every scan on its own) against ``--tracker prior`` (the previous fix as the next
prior): a teleported robot, the CLI's config record and the options' rules."""
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

import beaconloc as bl
from beaconloc.io.formats import read_poses
from beaconloc.jobs.cli import app
from evaluations.eval_teleport import MAP, session

runner = CliRunner()


@pytest.fixture(scope="module")
def teleport(tmp_path_factory):
    """30 scans of the five-beacon layout with 4 clutter objects, each at an independent random pose."""
    return session(seed=3, n_poses=30, n_clutter=4, folder=tmp_path_factory.mktemp("teleport"))


def _wrong_and_ok(poses, truth):
    wrong = ok = 0
    for k, st in enumerate(poses["status"]):
        if st != "ok":
            continue
        ok += 1
        d = math.hypot(poses["x"][k] - truth[k, 1], poses["y"][k] - truth[k, 2])
        wrong += d > 0.05
    return wrong, ok


def test_none_localizes_a_teleported_robot_scan_by_scan(teleport, tmp_path):
    path, truth, seen = teleport
    out = {}
    for mode in ("none", "prior"):
        res = runner.invoke(app, ["localize", str(path), "--map", MAP, "--lidar", "simtwo", "--tracker", mode,
                                  "--out", str(tmp_path / f"{mode}.csv")])
        assert res.exit_code == 0, res.output
        out[mode] = read_poses(tmp_path / f"{mode}.csv")
        assert json.loads((tmp_path / f"{mode}.config.json").read_text())["tracker"] == mode
    wrong, ok = _wrong_and_ok(out["none"], truth)
    assert wrong == 0
    # every scan that sees three or more beacons identifies one pose on its own (measured: 30 of 30 here)
    n3 = int(np.sum(seen >= 3))
    ok3 = sum(1 for k, st in enumerate(out["none"]["status"]) if st == "ok" and seen[k] >= 3)
    assert n3 >= 25 and ok3 >= n3 - 1
    # each row of `none` is the scan localized alone: the API's answer with no prior
    src = bl.read_recording(path)
    loc = bl.Localizer(bl.load_map(MAP), bl.lidar_for(src.first, preset="simtwo"))
    alone = [loc.localize(s) for s in src.scans()]
    assert [f.status for f in alone] == list(out["none"]["status"])
    got = np.column_stack([out["none"][c] for c in ("x", "y", "theta")])
    want = np.array([f.pose for f in alone])
    ok_rows = np.array([f.status != "no_fix" for f in alone])
    np.testing.assert_allclose(got[ok_rows], want[ok_rows], atol=1e-9)  # POSES.csv keeps 9+ digits


def test_carry_prior_false_is_each_scan_alone(teleport):
    path, _, _ = teleport
    src = bl.read_recording(path)
    loc = bl.Localizer(bl.load_map(MAP), bl.lidar_for(src.first, preset="simtwo"))
    seq = list(loc.localize_sequence(src.scans(), carry_prior=False))
    alone = [loc.localize(s) for s in src.scans()]
    assert [f.status for f in seq] == [f.status for f in alone]
    for a, b in zip(seq, alone):
        np.testing.assert_array_equal(a.pose, b.pose)
    with pytest.raises(ValueError, match="carry_prior=True"):
        list(loc.localize_sequence(src.scans(), initial_pose=(0, 0, 0), carry_prior=False))


def test_none_with_an_initial_pose_is_an_error(teleport, tmp_path):
    path, _, _ = teleport
    res = runner.invoke(app, ["localize", str(path), "--map", MAP, "--tracker", "none", "--initial-pose", "0,0,0",
                              "--out", str(tmp_path / "p.csv")])
    assert res.exit_code == 2
    assert "--tracker none uses none (use --tracker prior or ekf)" in res.output
    assert not (tmp_path / "p.csv").exists()


def test_an_unknown_tracker_names_the_choices(teleport, tmp_path):
    path, _, _ = teleport
    res = runner.invoke(app, ["localize", str(path), "--map", MAP, "--tracker", "kalman", "--out", str(tmp_path / "p.csv")])
    assert res.exit_code == 2
    assert "expected one of none, prior, ekf, got 'kalman'" in res.output
