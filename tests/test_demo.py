"""The demo job on a short drive: files, table, and the EKF beating the alternatives."""
import io
import math

import numpy as np
from rich.console import Console

from beaconloc.io.formats import read_poses, read_truth
from beaconloc.jobs.demo import demo_path, print_demo_table, run_demo
from beaconloc.model.maps import load_map


def test_demo_short_drive(tmp_path):
    r = run_demo(tmp_path, seconds=12.0, seed=1, progress=False)
    names = {f.name for f in r.files}
    for f in ("TRUTH.csv", "POSES_odometry.csv", "POSES_single_scan.csv", "POSES_ekf.csv", "trajectory.png",
              "errors.png", "results.json"):
        assert f in names and (tmp_path / f).stat().st_size > 0
    truth = read_truth(tmp_path / "TRUTH.csv")
    ekf = read_poses(tmp_path / "POSES_ekf.csv")
    assert len(truth["stamp"]) == r.n_scans == len(ekf["stamp"]) == 60
    assert np.array_equal(ekf["stamp"], truth["stamp"])
    assert "n_hypotheses" in ekf and "event" in ekf
    e, o = r.method("EKF"), r.method("odometry")
    sd = r.method("single scan + deskew, twin picked by the truth")
    assert e.n_with_pose == r.n_scans
    assert e.position_rmse < 0.8 * sd.position_rmse and e.position_rmse < 0.1 * o.position_rmse
    assert e.position_rmse >= 0.5 * r.crlb_position_rmse     # not below the bound by much (it is per scan)
    assert 0 < e.nees_mean < 10
    buf = io.StringIO()
    print_demo_table(r, Console(file=buf, width=160))
    out = buf.getvalue()
    assert "EKF" in out and "CRLB" in out and "single scan" in out


def test_demo_path_stays_in_the_field():
    m = load_map("robot-at-factory-lite")
    p = demo_path().path
    assert np.all(m.field.contains(p[:, 0], p[:, 1]))
    d = np.hypot(p[:, None, 0] - m.beacon_xy[None, :, 0], p[:, None, 1] - m.beacon_xy[None, :, 1]).min(axis=0)
    assert np.all(d < 0.35)                                   # passes close to every beacon


def test_demo_rejects_bad_duration(tmp_path):
    import pytest

    with pytest.raises(ValueError):
        run_demo(tmp_path, seconds=math.nan, progress=False)


def test_demo_writes_a_rerun_recording_when_rerun_is_installed(tmp_path):
    import pytest

    pytest.importorskip("rerun")
    r = run_demo(tmp_path, seconds=3.0, seed=2, progress=False)
    assert (tmp_path / "demo.rrd") in r.files and (tmp_path / "demo.rrd").stat().st_size > 1000
