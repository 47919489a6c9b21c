"""Range-only / bearing-only / mixed localization from the observations CSV (beaconloc.pipeline.observations)."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from beaconloc.io.formats import (
    Epoch,
    FormatError,
    read_poses,
    write_observations,
    write_odometry_csv,
)
from beaconloc.jobs.localize import LocalizeJob, run_localize
from beaconloc.model.maps import load_map
from beaconloc.pipeline import solvers
from beaconloc.pipeline.observations import ObservationLocalizer, ObservationSettings

ASYM5 = load_map("robot-at-factory-lite-asym5")
RECT = load_map("robot-at-factory-lite")


def _measure(pose, beacons_xy, rng, sr=None, sb=None):
    """True range and base-frame bearing of each beacon, with N(0, s^2) noise (None: not measured)."""
    d = np.asarray(beacons_xy) - np.asarray(pose[:2])
    r = np.hypot(d[:, 0], d[:, 1])
    b = np.arctan2(d[:, 1], d[:, 0]) - pose[2]
    r = r + sr * rng.standard_normal(r.shape) if sr is not None else np.full_like(r, np.nan)
    b = b + sb * rng.standard_normal(b.shape) if sb is not None else np.full_like(b, np.nan)
    return r, np.arctan2(np.sin(b), np.cos(b))


def _wrap(a):
    return np.arctan2(np.sin(a), np.cos(a))


def _mc(loc, pose, n, sr, sb, ids=None, seed=0):
    rng = np.random.default_rng(seed)
    ids = ASYM5.beacon_ids if ids is None else ids
    fixes = []
    for k in range(n):
        r, b = _measure(pose, ASYM5.beacon_xy, rng, sr, sb)
        fixes.append(loc.localize(Epoch(float(k), ids, r, b)))
    return fixes


POSE = np.array([0.25, -0.15, 0.7])


def test_range_only_known_ids_reaches_the_gdop_bound():
    sr = 0.03
    loc = ObservationLocalizer(ASYM5, ObservationSettings(range_sigma=sr))
    fixes = _mc(loc, POSE, 300, sr, None)
    assert all(f.status == "ok" and f.mode == "range_only" and not f.theta_observed for f in fixes)
    est = np.array([f.pose for f in fixes])
    rmse = math.sqrt(np.mean(np.sum((est[:, :2] - POSE[:2]) ** 2, axis=1)))
    bound = sr * solvers.gdop(POSE[:2], ASYM5.beacon_xy)  # position RMSE of the efficient estimator
    assert 0.7 * bound < rmse < 1.3 * bound
    assert np.all(est[:, 2] == 0.0)  # heading not observable: the hint (0), variance unknown
    assert all(np.isnan(f.cov[2, 2]) for f in fixes)
    # its covariance is consistent: mean predicted position variance ~ the observed one
    pred = np.mean([f.cov[0, 0] + f.cov[1, 1] for f in fixes])
    assert 0.6 < pred / rmse ** 2 < 1.6


def test_bearing_only_known_ids_reaches_the_crlb():
    sb = 0.01
    loc = ObservationLocalizer(ASYM5, ObservationSettings(bearing_sigma=sb))
    fixes = _mc(loc, POSE, 300, None, sb, seed=1)
    assert all(f.status == "ok" and f.mode == "bearing_only" and f.theta_observed for f in fixes)
    est = np.array([f.pose for f in fixes])
    crlb = solvers.crlb(POSE, ASYM5.beacon_xy, sigma_bearing=sb)
    rmse = math.sqrt(np.mean(np.sum((est[:, :2] - POSE[:2]) ** 2, axis=1)))
    rmse_th = math.sqrt(np.mean(_wrap(est[:, 2] - POSE[2]) ** 2))
    assert crlb.ok
    assert 0.7 * crlb.position_rmse < rmse < 1.3 * crlb.position_rmse
    assert 0.7 * crlb.heading_rmse < rmse_th < 1.3 * crlb.heading_rmse


def test_range_and_bearing_known_ids_reaches_the_crlb():
    sr, sb = 0.02, 0.02
    loc = ObservationLocalizer(ASYM5, ObservationSettings(range_sigma=sr, bearing_sigma=sb))
    fixes = _mc(loc, POSE, 300, sr, sb, seed=2)
    est = np.array([f.pose for f in fixes])
    crlb = solvers.crlb(POSE, ASYM5.beacon_xy, sigma_range=sr, sigma_bearing=sb)
    rmse = math.sqrt(np.mean(np.sum((est[:, :2] - POSE[:2]) ** 2, axis=1)))
    assert all(f.status == "ok" and f.mode == "range_bearing" for f in fixes)
    assert 0.7 * crlb.position_rmse < rmse < 1.3 * crlb.position_rmse


def test_too_few_measurements_is_no_fix():
    loc = ObservationLocalizer(ASYM5)
    rng = np.random.default_rng(0)
    r, b = _measure(POSE, ASYM5.beacon_xy[:2], rng, 0.01, None)
    assert loc.localize(Epoch(0.0, ASYM5.beacon_ids[:2], r, b)).status == "no_fix"  # two ranges: mirror twins
    r, b = _measure(POSE, ASYM5.beacon_xy[:2], rng, None, 0.01)
    assert loc.localize(Epoch(0.0, ASYM5.beacon_ids[:2], r, b)).status == "no_fix"  # two bearings
    r, b = _measure(POSE, ASYM5.beacon_xy[:1], rng, 0.01, 0.01)
    assert loc.localize(Epoch(0.0, ASYM5.beacon_ids[:1], r, b)).status == "no_fix"  # one range+bearing
    r, b = _measure(POSE, ASYM5.beacon_xy[:2], rng, 0.01, 0.01)
    f = loc.localize(Epoch(0.0, ASYM5.beacon_ids[:2], r, b))  # two range+bearing: fixed
    assert f.status == "ok" and np.hypot(*(f.pose[:2] - POSE[:2])) < 0.05


def test_unknown_ids_bearing_only_identified_with_redundancy():
    sb = 0.005
    loc = ObservationLocalizer(ASYM5, ObservationSettings(bearing_sigma=sb))
    rng = np.random.default_rng(3)
    for pose in ([0.25, -0.15, 0.7], [-0.5, 0.3, -2.0], [0.6, 0.4, 3.0]):
        pose = np.array(pose)
        r, b = _measure(pose, ASYM5.beacon_xy, rng, None, sb)
        perm = rng.permutation(5)
        f = loc.localize(Epoch(0.0, -np.ones(5), r[perm], b[perm]))
        assert f.status == "ok" and f.n_hypotheses == 1
        np.testing.assert_array_equal(f.beacon_index, perm)
        assert np.hypot(*(f.pose[:2] - pose[:2])) < 0.05 and abs(_wrap(f.pose[2] - pose[2])) < 0.05


def test_unknown_ids_three_bearings_is_ambiguous_not_a_silent_guess():
    loc = ObservationLocalizer(ASYM5, ObservationSettings(bearing_sigma=0.005))
    r, b = _measure(POSE, ASYM5.beacon_xy[:3], np.random.default_rng(4), None, 0.005)
    f = loc.localize(Epoch(0.0, -np.ones(3), r, b))
    assert f.status == "ambiguous" and f.n_hypotheses > 1  # three bearings fit any three beacons exactly
    # the previous fix picks the right one
    f2 = loc.localize(Epoch(0.0, -np.ones(3), r, b), prior=POSE + [0.05, -0.03, 0.05],
                      prior_cov=np.diag([0.1 ** 2, 0.1 ** 2, 0.2 ** 2]))
    if f2.status == "ok":
        assert np.hypot(*(f2.pose[:2] - POSE[:2])) < 0.05
        np.testing.assert_array_equal(f2.beacon_index, [0, 1, 2])
    else:
        assert f2.status == "ambiguous"


def test_unknown_ids_range_only_with_known_anchor_ids_mixed():
    """Two rows named, three unknown: only the unknown ones are enumerated."""
    sr = 0.005
    loc = ObservationLocalizer(ASYM5, ObservationSettings(range_sigma=sr))
    r, b = _measure(POSE, ASYM5.beacon_xy, np.random.default_rng(5), sr, None)
    ids = np.array([1, 2, -1, -1, -1])
    f = loc.localize(Epoch(0.0, ids, r, b))
    assert f.status in ("ok", "ambiguous")
    assert f.n_hypotheses <= math.perm(3, 3)
    if f.status == "ok":
        np.testing.assert_array_equal(f.beacon_index, [0, 1, 2, 3, 4])
        assert np.hypot(*(f.pose[:2] - POSE[:2])) < 0.02


def test_unknown_ids_range_bearing_uses_global_identification():
    sr, sb = 0.01, 0.01
    loc = ObservationLocalizer(ASYM5, ObservationSettings(range_sigma=sr, bearing_sigma=sb))
    r, b = _measure(POSE, ASYM5.beacon_xy, np.random.default_rng(6), sr, sb)
    f = loc.localize(Epoch(0.0, -np.ones(5), r[::-1], b[::-1]))
    assert f.status == "ok" and np.hypot(*(f.pose[:2] - POSE[:2])) < 0.03
    np.testing.assert_array_equal(f.beacon_index, [4, 3, 2, 1, 0])
    # the rectangle: two poses explain the same epoch; the prior resolves it
    rect = ObservationLocalizer(RECT, ObservationSettings(range_sigma=sr, bearing_sigma=sb))
    r, b = _measure(POSE, RECT.beacon_xy, np.random.default_rng(7), sr, sb)
    amb = rect.localize(Epoch(0.0, -np.ones(4), r, b))
    assert amb.status == "ambiguous" and amb.n_hypotheses == 2
    res = rect.localize(Epoch(0.0, -np.ones(4), r, b), prior=POSE, prior_cov=np.diag([0.1, 0.1, 0.3]) ** 2)
    assert res.status == "ok" and np.hypot(*(res.pose[:2] - POSE[:2])) < 0.03


def test_mixed_epoch_rows_with_only_a_range_or_only_a_bearing():
    sr, sb = 0.01, 0.005
    loc = ObservationLocalizer(ASYM5, ObservationSettings(range_sigma=sr, bearing_sigma=sb))
    r, b = _measure(POSE, ASYM5.beacon_xy, np.random.default_rng(8), sr, sb)
    r[[0, 1]] = np.nan  # rows 0, 1 bearing only; 2, 3 range only; 4 both
    b[[2, 3]] = np.nan
    for ids in (ASYM5.beacon_ids, -np.ones(5)):
        f = loc.localize(Epoch(0.0, ids, r, b))
        assert f.status == "ok" and f.mode == "range_bearing" and f.theta_observed
        np.testing.assert_array_equal(f.beacon_index, [0, 1, 2, 3, 4])
        assert np.hypot(*(f.pose[:2] - POSE[:2])) < 0.03 and abs(_wrap(f.pose[2] - POSE[2])) < 0.03


def test_too_many_unknown_assignments_is_an_error():
    loc = ObservationLocalizer(ASYM5, ObservationSettings(max_assignments=10))
    r, b = _measure(POSE, ASYM5.beacon_xy, np.random.default_rng(0), None, 0.01)
    with pytest.raises(ValueError, match="max_assignments"):
        loc.localize(Epoch(0.0, -np.ones(5), r, b))


def test_bad_ids_are_clear_errors():
    loc = ObservationLocalizer(ASYM5)
    with pytest.raises(ValueError, match="epoch at 1.5: column 'beacon': beacon id '9' is not in map"):
        loc.beacon_index(Epoch(1.5, [1, 9], [1.0, 1.0], [np.nan, np.nan]))
    with pytest.raises(ValueError, match="appears twice"):
        loc.beacon_index(Epoch(1.5, [1, 1], [1.0, 1.0], [np.nan, np.nan]))
    with pytest.raises(ValueError, match="range_sigma"):
        ObservationSettings(range_sigma=-1.0)
    with pytest.raises(ValueError, match="bearing_sigma"):
        ObservationSettings(bearing_sigma=float("nan"))


# ------------------------------------------------------------------------------ the localize job

def _drive(seconds=12.0, seed=0):
    from beaconloc.model.sensors import lidar_preset
    from beaconloc.sim.scenarios import run
    from beaconloc.sim.simulator import World

    sim = run(World.from_map(ASYM5), lidar_preset("simtwo").with_(scan_period=0.1), seconds=seconds, seed=seed)
    return sim.truth, sim.odometry


def _epochs(truth, rng, sr=None, sb=None, unknown=False, rows=None):
    out = []
    for t, x, y, th in truth:
        r, b = _measure(np.array([x, y, th]), ASYM5.beacon_xy, rng, sr, sb)
        ids = -np.ones(5, int) if unknown else ASYM5.beacon_ids
        k = slice(None) if rows is None else rows
        out.append(Epoch(t, ids[k], r[k], b[k]))
    return out


def test_localize_job_range_only_with_ekf_recovers_the_heading(tmp_path):
    truth, odom = _drive()
    rng = np.random.default_rng(10)
    write_observations(tmp_path / "obs.csv", _epochs(truth, rng, sr=0.03))
    write_odometry_csv(tmp_path / "odom.csv", odom[:, [0, 6, 7]])
    job = LocalizeJob(source=tmp_path / "obs.csv", map_name=ASYM5.name, out=tmp_path / "P.csv", tracker="ekf",
                      odom_csv=tmp_path / "odom.csv", range_sigma=0.03, progress=False)
    summary = run_localize(job)
    assert "range_only" in summary
    p = read_poses(tmp_path / "P.csv")
    assert len(p["stamp"]) == len(truth)
    np.testing.assert_allclose(p["stamp"], truth[:, 0])
    late = p["stamp"] > 6.0  # once the drive has made the heading observable
    assert np.all(p["status"][late] == "ok") and np.all(p["theta_observed"][late] == 1)
    eth = np.abs(_wrap(p["theta"][late] - truth[late, 3]))
    epos = np.hypot(p["x"][late] - truth[late, 1], p["y"][late] - truth[late, 2])
    assert np.median(eth) < 0.1 and np.median(epos) < 0.03
    # the filter beats the single-epoch trilateration
    job2 = LocalizeJob(source=tmp_path / "obs.csv", map_name=ASYM5.name, out=tmp_path / "P2.csv", range_sigma=0.03,
                       progress=False)
    run_localize(job2)
    q = read_poses(tmp_path / "P2.csv")
    assert np.all(np.isnan(q["var_theta"])) and np.all(q["theta_observed"] == 0)
    e2 = np.hypot(q["x"][late] - truth[late, 1], q["y"][late] - truth[late, 2])
    assert np.sqrt(np.mean(epos ** 2)) < np.sqrt(np.mean(e2 ** 2))


def test_localize_job_bearing_only_unknown_ids_and_cli(tmp_path):
    from typer.testing import CliRunner

    from beaconloc.jobs.cli import app

    truth, _ = _drive(seconds=3.0)
    rng = np.random.default_rng(11)
    write_observations(tmp_path / "obs.csv", _epochs(truth, rng, sb=0.004, unknown=True))
    res = CliRunner().invoke(app, ["localize", str(tmp_path / "obs.csv"), "--map", ASYM5.name, "--out",
                                   str(tmp_path / "P.csv"), "--bearing-sigma", "0.004"])
    assert res.exit_code == 0, res.output
    p = read_poses(tmp_path / "P.csv")
    ok = p["status"] == "ok"
    assert ok.mean() > 0.9
    e = np.hypot(p["x"][ok] - truth[ok, 1], p["y"][ok] - truth[ok, 2])
    assert np.median(e) < 0.02
    assert (tmp_path / "P.config.json").is_file()


def test_localize_job_errors(tmp_path):
    from typer.testing import CliRunner

    from beaconloc.jobs.cli import app

    good = "stamp,beacon,range,bearing\n0.0,1,1.0,\n"
    cases = {
        "missing_col.csv": ("stamp,beacon,range\n0,1,1.0\n", "bearing"),
        "bad_range.csv": ("stamp,beacon,range,bearing\n0,1,abc,\n", "range"),
        "neg_range.csv": ("stamp,beacon,range,bearing\n0,1,-1.0,\n", "range"),
        "empty_row.csv": ("stamp,beacon,range,bearing\n0,1,,\n", "neither"),
        "bad_id.csv": ("stamp,beacon,range,bearing\n0,77,1.0,\n", "bad_id.csv:2: column 'beacon': beacon id '77' is not in map"),
    }
    for name, (text, needle) in cases.items():
        (tmp_path / name).write_text(text)
        res = CliRunner().invoke(app, ["localize", str(tmp_path / name), "--map", ASYM5.name, "--out",
                                       str(tmp_path / "o.csv")])
        assert res.exit_code == 2, (name, res.output)
        assert needle in res.output, (name, res.output)
    (tmp_path / "ok.csv").write_text(good)
    res = CliRunner().invoke(app, ["localize", str(tmp_path / "ok.csv"), "--map", ASYM5.name, "--out",
                                   str(tmp_path / "o.csv"), "--tracker", "ekf"])
    assert res.exit_code == 2 and "--odom" in res.output
    res = CliRunner().invoke(app, ["localize", str(tmp_path / "ok.csv"), "--map", ASYM5.name, "--out",
                                   str(tmp_path / "o.csv"), "--bearing-sigma", "-1"])
    assert res.exit_code == 2 and "bearing_sigma" in res.output


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.sampled_from(["0", "0.1", "0.2", "x", "nan", ""]),
                          st.sampled_from(["", "1", "2", "3", "4", "5", "9", "-3", "a"]),
                          st.sampled_from(["", "0.8", "1.2", "-1", "inf", "1e400", "zz"]),
                          st.sampled_from(["", "0.3", "-2.9", "nan", "1,2"])), min_size=1, max_size=12))
def test_arbitrary_rows_give_a_result_or_a_clear_error(tmp_path_factory, rows):
    d = tmp_path_factory.mktemp("fuzz")
    text = "stamp,beacon,range,bearing\n" + "".join(",".join(r) + "\n" for r in rows)
    (d / "obs.csv").write_text(text)
    job = LocalizeJob(source=d / "obs.csv", map_name=ASYM5.name, out=d / "P.csv", progress=False)
    try:
        run_localize(job)
    except (FormatError, ValueError) as e:
        assert str(e)
        return
    p = read_poses(d / "P.csv")
    assert set(p["status"]) <= {"ok", "ambiguous", "no_fix"}
    for k in np.flatnonzero(p["status"] != "no_fix"):
        assert np.isfinite(p["x"][k]) and np.isfinite(p["y"][k])
