"""evaluate: matching, interpolation with unwrapping, hand-computed statistics, NEES, outputs, CLI."""
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from beaconloc.io.formats import PosesWriter, write_truth
from beaconloc.jobs.cli import app
from beaconloc.jobs.evaluate import (
    CHI2_3DOF_95,
    ErrorStats,
    evaluate,
    truth_at,
    wrap_angle,
    write_figures,
)


def poses(rows):
    """rows: (stamp, x, y, theta, status[, var]) -> the dict read_poses returns."""
    n = len(rows)
    d = {c: np.full(n, np.nan) for c in ("stamp", "x", "y", "theta", "var_x", "var_y", "var_theta")}
    d["status"] = np.array([r[4] for r in rows])
    d["n_beacons"] = np.zeros(n, dtype=int)
    for k, r in enumerate(rows):
        d["stamp"][k] = r[0]
        if r[4] != "no_fix":
            d["x"][k], d["y"][k], d["theta"][k] = r[1:4]
        if len(r) > 5:
            d["var_x"][k], d["var_y"][k], d["var_theta"][k] = r[5]
    return d


LINE = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0], [2.0, 2.0, 0.0, 0.0], [3.0, 3.0, 0.0, 0.0]])


def test_wrap_angle():
    np.testing.assert_allclose(wrap_angle([0.0, math.pi, -math.pi, 3 * math.pi, 2 * math.pi + 0.1, -0.1]),
                               [0.0, math.pi, math.pi, math.pi, 0.1, -0.1], atol=1e-12)


def test_hand_computed_statistics():
    # position errors 0.03, 0.04 (3-4-5 triangle -> 0.05), 0.0; heading errors 0.1, -0.2, 0.0
    r = evaluate(poses([(0.0, 0.03, 0.0, 0.1, "ok"), (1.0, 1.03, 0.04, -0.2, "ok"),
                        (2.0, 2.0, 0.0, 0.0, "ambiguous"), (3.0, 0, 0, 0, "no_fix")]), LINE)
    np.testing.assert_allclose(r.position_error[:3], [0.03, 0.05, 0.0], atol=1e-12)
    assert math.isnan(r.position_error[3])
    assert r.position.n == 3
    assert r.position.rmse == pytest.approx(math.sqrt((0.03**2 + 0.05**2) / 3))
    assert r.position.median == pytest.approx(0.03) and r.position.max == pytest.approx(0.05)
    assert r.position.mean == pytest.approx(0.08 / 3)
    np.testing.assert_allclose(r.heading_error[:3], [0.1, -0.2, 0.0], atol=1e-12)
    assert r.heading.rmse == pytest.approx(math.sqrt(0.05 / 3)) and r.heading.max == pytest.approx(0.2)
    assert r.status_counts() == {"ok": 2, "ambiguous": 1, "no_fix": 1}
    assert r.status_share() == {"ok": 0.5, "ambiguous": 0.25, "no_fix": 0.25}
    assert r.n_unmatched == 0
    assert r.by_status["ok"]["position"].n == 2 and r.by_status["ambiguous"]["position"].max == 0.0


def test_linear_interpolation_and_tolerance():
    truth = np.array([[0.0, 0.0, 0.0, 0.0], [1.0, 1.0, 2.0, 1.0]])
    vals, m = truth_at(truth, [0.25, 0.5, 0.75, -0.05, 1.04, 1.2], max_dt=0.3)
    np.testing.assert_allclose(vals[[0, 2]], [[0.25, 0.5, 0.25], [0.75, 1.5, 0.75]])
    assert np.isnan(vals[1]).all()  # 0.5 s from both samples: unmatched, no value
    # just outside the span: the end sample, no extrapolation
    np.testing.assert_allclose(vals[3], [0, 0, 0])
    np.testing.assert_allclose(vals[4], [1, 2, 1])
    assert m.tolist() == [True, False, True, True, True, True]  # 0.5 is 0.5 s from both samples
    vals, m = truth_at(truth, [0.5, 1.2], max_dt=0.5)
    assert m.tolist() == [True, True]
    np.testing.assert_allclose(vals, [[0.5, 1.0, 0.5], [1, 2, 1]])


def test_interpolation_unwraps_heading_across_pi():
    truth = np.array([[0.0, 0, 0, math.pi - 0.1], [1.0, 0, 0, -math.pi + 0.1]])  # turning +0.2 rad through pi
    vals, m = truth_at(truth, [0.5, 0.25], max_dt=1.0)
    assert abs(wrap_angle(vals[0, 2] - math.pi)) < 1e-12  # not 0 (the naive average)
    assert vals[1, 2] == pytest.approx(math.pi - 0.05)
    r = evaluate(poses([(0.5, 0, 0, -math.pi + 0.01, "ok")]), truth, max_dt=1.0)
    assert r.heading_error[0] == pytest.approx(0.01, abs=1e-12)  # wrapped, not 2 pi - 0.01


def test_unmatched_rows_are_counted_and_excluded():
    r = evaluate(poses([(0.0, 0, 0, 0, "ok"), (10.0, 99, 99, 0, "ok"), (11.0, 0, 0, 0, "no_fix")]), LINE,
                 max_dt=0.05)
    assert r.n_unmatched == 2 and r.matched.tolist() == [True, False, False]
    assert r.position.n == 1 and r.position.max == 0.0


def test_nees_hand_computed():
    # errors (0.1, 0.2, 0.05) with variances (0.01, 0.04, 0.0025): NEES = 1 + 1 + 1 = 3
    r = evaluate(poses([(0.0, 0.1, 0.2, 0.05, "ok", (0.01, 0.04, 0.0025)),
                        (1.0, 1.0, 0.0, 0.0, "ok", (np.nan, 1, 1)),        # unknown variance: no NEES
                        (2.0, 2.3, 0.0, 0.0, "ok", (0.01, 1, 1))]), LINE)  # NEES = 9 > 7.815
    assert r.nees[0] == pytest.approx(3.0) and math.isnan(r.nees[1]) and r.nees[2] == pytest.approx(9.0)
    s = r.nees_summary()
    assert s["n"] == 2 and s["mean"] == pytest.approx(6.0) and s["share_below_chi2_95"] == 0.5
    assert CHI2_3DOF_95 == pytest.approx(7.8147, abs=1e-4)


def test_monte_carlo_rmse_and_consistency():
    rng = np.random.default_rng(7)
    n, sxy, sth = 4000, 0.01, 0.005
    t = np.arange(n) * 0.1
    truth = np.column_stack([t, np.cos(t), np.sin(t), wrap_angle(t + math.pi / 2)])
    rows = [(t[k], truth[k, 1] + rng.normal(0, sxy), truth[k, 2] + rng.normal(0, sxy),
             truth[k, 3] + rng.normal(0, sth), "ok", (sxy**2, sxy**2, sth**2)) for k in range(n)]
    r = evaluate(poses(rows), truth)
    assert r.position.rmse == pytest.approx(sxy * math.sqrt(2), rel=0.05)
    assert r.heading.rmse == pytest.approx(sth, rel=0.05)
    s = r.nees_summary()
    assert s["mean"] == pytest.approx(3.0, rel=0.07)
    assert s["share_below_chi2_95"] == pytest.approx(0.95, abs=0.015)
    # variances claimed 4x too small: NEES reveals the overconfidence
    rows_bad = [r_[:5] + ((sxy**2 / 4, sxy**2 / 4, sth**2 / 4),) for r_ in rows]
    assert evaluate(poses(rows_bad), truth).nees_summary()["mean"] == pytest.approx(12.0, rel=0.07)


def test_no_pose_rows_give_nan_stats_and_valid_json():
    r = evaluate(poses([(0.0, 0, 0, 0, "no_fix")]), LINE)
    assert r.position.n == 0 and math.isnan(r.position.rmse)
    d = json.loads(json.dumps(r.to_dict()))
    assert d["position_m"]["rmse"] is None and d["status_counts"]["no_fix"] == 1
    e = ErrorStats.of(np.array([]))
    assert e.n == 0


def test_bad_inputs():
    with pytest.raises(ValueError, match="strictly increasing"):
        evaluate(poses([(0.0, 0, 0, 0, "ok")]), LINE[::-1])
    with pytest.raises(ValueError, match="max_dt"):
        evaluate(poses([(0.0, 0, 0, 0, "ok")]), LINE, max_dt=-1)
    with pytest.raises(ValueError, match=r"\(M, 4\)"):
        evaluate(poses([(0.0, 0, 0, 0, "ok")]), LINE[:, :3])
    d = poses([(0.0, 0, 0, 0, "ok")])
    del d["theta"]
    with pytest.raises(ValueError, match="missing column 'theta'"):
        evaluate(d, LINE)
    d = poses([(0.0, 0, 0, 0, "ok")])
    d["status"] = np.array(["fine"])
    with pytest.raises(ValueError, match="unknown status 'fine'"):
        evaluate(d, LINE)


def test_figures_and_table(tmp_path):
    r = evaluate(poses([(0.0, 0.03, 0.0, 0.1, "ok"), (1.0, 1.0, 0.0, 0.0, "ambiguous"),
                        (2.0, 0, 0, 0, "no_fix")]), LINE)
    paths = write_figures(r, tmp_path / "figs")
    assert [p.name for p in paths] == ["error_over_time.png", "trajectory.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000
    from rich.console import Console

    c = Console(record=True, width=120)
    c.print(r.format_table())
    text = c.export_text()
    assert "30.00" in text       # the 30 mm max position error, in mm
    assert "ambiguous 1 (33.3 %)" in text and "no_fix 1 (33.3 %)" in text


def _files(tmp_path):
    p = tmp_path / "run" / "POSES.csv"
    with PosesWriter(p) as w:
        w.write(0.0, 0.0, 0.004, 0.0, 1e-4, 1e-4, 1e-4, 3, "ok")
        w.write(1.0, 1.0, -0.003, 0.01, 1e-4, 1e-4, 1e-4, 3, "ok")
        w.write(2.0, None, None, None, None, None, None, 1, "no_fix")
    write_truth(tmp_path / "TRUTH.csv", LINE)
    return p, tmp_path / "TRUTH.csv"


def test_cli_evaluate_writes_metrics_and_figures(tmp_path):
    p, t = _files(tmp_path)
    res = CliRunner().invoke(app, ["evaluate", str(p), "--truth", str(t), "--out", str(tmp_path / "ev")])
    assert res.exit_code == 0, res.output
    assert "position, all with pose" in res.stdout and "RMSE" in res.stdout
    m = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert m["position_m"]["max"] == pytest.approx(0.004) and m["position_m"]["n"] == 2
    assert m["heading_rad"]["max"] == pytest.approx(0.01) and m["status_counts"]["no_fix"] == 1
    for name in ("error_over_time.png", "trajectory.png", "errors.csv"):
        assert (tmp_path / "ev" / name).stat().st_size > 0
    lines = (tmp_path / "ev" / "errors.csv").read_text().splitlines()
    assert lines[0].startswith("stamp,status,matched") and len(lines) == 4


def test_cli_evaluate_default_out_and_json(tmp_path):
    p, t = _files(tmp_path)
    res = CliRunner().invoke(app, ["evaluate", str(p), "--truth", str(t), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["n_rows"] == 3
    assert (p.parent / "metrics.json").is_file()  # beside POSES.csv


def test_cli_evaluate_bad_file_is_a_clear_error(tmp_path):
    p, t = _files(tmp_path)
    p.write_text(p.read_text() + "1.5,0,0,0,,,,3,ok\n")  # stamp goes back
    res = CliRunner().invoke(app, ["evaluate", str(p), "--truth", str(t)])
    assert res.exit_code == 2
    assert f"{p}:5: column 'stamp'" in res.output.replace("\n", "")
