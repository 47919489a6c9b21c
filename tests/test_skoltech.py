"""Skoltech Eurobot 2018 Hokuyo recordings: the reader, the .npy source, intensity segmentation, the
eurobot-2018 map group, and (when ../shared/data is present) the real recording's consistency targets."""
import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from typer.testing import CliRunner

from beaconloc.io.formats import read_poses
from beaconloc.io.skoltech import (
    ANGLE_INCREMENT,
    ANGLE_MIN,
    N_RAYS,
    SkoltechError,
    is_skoltech_array,
    load_skoltech,
    odometry_from_array,
    odometry_path_for,
    scans_from_array,
)
from beaconloc.io.sources import SourceError, read_recording
from beaconloc.jobs.cli import app
from beaconloc.model.maps import load_map
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.detect import DetectorConfig, detect
from beaconloc.pipeline.localizer import Fix
from beaconloc.pipeline.sides import map_group_names, merge_fixes

runner = CliRunner()
MOUNT = (0.0, 0.06, math.pi / 2)
MOUNT_ARG = "0,0.06,1.5707963"
ROOT = Path(__file__).resolve().parent.parent


def _data_dir():
    for anc in [ROOT, *ROOT.parents]:
        p = anc / "shared" / "data" / "skoltech-eurobot-2018"
        if (p / "laser_scans1.npy").is_file():
            return p
    return None


DATA = _data_dir()
needs_data = pytest.mark.skipif(DATA is None, reason="Skoltech recording not found: expected "
                                "shared/data/skoltech-eurobot-2018/laser_scans1.npy beside or above the repository")


# -- a synthetic recording in the same layout ----------------------------------------------------
def _angles():
    return ANGLE_MIN + ANGLE_INCREMENT * np.arange(N_RAYS)


def synth_scan(T_map_base, beacon_map, backing=True):
    """(1081, 2) [range mm, intensity] of the Eurobot field seen from T_map_base with the Skoltech
    mounting: beacons (intensity 9000), a dull board 3 cm behind each beacon's centre facing the laser
    (so the beacon's front is at the board's range: geometry cannot separate them), field walls
    (intensity 800) of a room around the field, 65533 where nothing is hit within 6.4 m."""
    x, y, th = T_map_base
    lx = x + math.cos(th) * MOUNT[0] - math.sin(th) * MOUNT[1]
    ly = y + math.sin(th) * MOUNT[0] + math.cos(th) * MOUNT[1]
    a = _angles() + th + MOUNT[2]
    u = np.stack([np.cos(a), np.sin(a)], 1)
    best = np.full(N_RAYS, np.inf)
    inten = np.zeros(N_RAYS)

    def hit(t, value):
        better = (t > 0) & (t < best)
        best[better] = t[better]
        inten[better] = value

    # the field's borders are below the laser's plane; a room's walls 0.5 m around it are not
    segs = [(-0.5, -0.5, 3.5, -0.5), (3.5, -0.5, 3.5, 2.5), (3.5, 2.5, -0.5, 2.5), (-0.5, 2.5, -0.5, -0.5)]
    for bx, by in beacon_map.beacon_xy:
        d = np.array([bx - lx, by - ly])
        n = d / np.linalg.norm(d)
        c = np.array([bx, by]) + 0.03 * n
        if backing:
            segs.append((c[0] - 0.2 * n[1], c[1] + 0.2 * n[0], c[0] + 0.2 * n[1], c[1] - 0.2 * n[0]))
    for x1, y1, x2, y2 in segs:
        ex, ey = x2 - x1, y2 - y1
        den = -u[:, 0] * ey + u[:, 1] * ex
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-(x1 - lx) * ey + (y1 - ly) * ex) / den
            v = (u[:, 0] * (y1 - ly) - u[:, 1] * (x1 - lx)) / den
        hit(np.where((v >= 0) & (v <= 1), t, np.inf), 800.0)
    for (bx, by), R in zip(beacon_map.beacon_xy, beacon_map.beacon_radii):
        p = u @ np.array([bx - lx, by - ly])
        disc = p * p - ((bx - lx) ** 2 + (by - ly) ** 2) + R * R
        with np.errstate(invalid="ignore"):
            t = np.where(disc >= 0, p - np.sqrt(np.maximum(disc, 0)), np.inf)
        hit(t, 9000.0)
    r_mm = np.round(best * 1000.0)
    none = ~np.isfinite(best) | (best > 6.4)
    r_mm[none] = 65533.0
    inten[none] = 0.0
    return np.stack([r_mm, inten], 1)


TRUE_POSES = [(0.74, 1.078, math.radians(89.0)), (0.75, 1.09, math.radians(140.0)),
              (0.75, 1.09, math.radians(200.0))]


@pytest.fixture(scope="module")
def synth_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("skoltech")
    m = load_map("eurobot-2018-orange")
    scans = np.stack([synth_scan(p, m) for p in TRUE_POSES])
    np.save(d / "laser_scans7.npy", scans)
    yaw = np.array([0.3, 0.8, 1.3])  # under 45 deg a frame: recoverable from yaw mod pi/2
    np.save(d / "odom_coords7.npy", np.column_stack([[0.1, 0.1, 0.1], [0.4, 0.4, 0.4], np.mod(yaw, np.pi / 2)]))
    return d


# -- reader ---------------------------------------------------------------------------------------
def test_layout_recognised_and_converted():
    assert is_skoltech_array((100, 1081, 2), np.float64) and is_skoltech_array((1081, 2), np.float32)
    assert is_skoltech_array((3, 1081, 2), np.int32)
    assert not is_skoltech_array((100, 1080, 2), np.float64)
    assert not is_skoltech_array((100, 1081, 3), np.float64)
    assert not is_skoltech_array((1081, 2), np.bool_)
    a = np.zeros((2, N_RAYS, 2))
    a[:, :, 0] = 1234.0
    a[:, :, 1] = 800.0
    a[0, 540] = (2500.0, 9000.0)
    a[1, 10] = (65533.0, 0.0)
    a[1, 11] = (65532.9971, 0.0)   # as stored in the real file (float rounding)
    scans = scans_from_array(a, frame_period=0.05, start_stamp=2.0)
    s0, s1 = scans
    assert s0.n_rays == N_RAYS and s0.ranges[540] == pytest.approx(2.5) and s0.intensities[540] == 9000.0
    assert s0.angles()[540] == pytest.approx(0.0, abs=1e-12)
    assert s0.angles()[0] == pytest.approx(math.radians(-135)) and s0.angles()[-1] == pytest.approx(math.radians(135))
    assert (s0.stamp, s1.stamp) == (2.0, pytest.approx(2.05))
    assert np.isnan(s1.normalized_ranges()[[10, 11]]).all() and s1.normalized_ranges()[12] == pytest.approx(1.234)
    # 40 Hz mirror: 1440 steps of 0.25 deg per 25 ms
    assert s0.time_increment == pytest.approx(0.025 / 1440) and s0.scan_time == pytest.approx(0.025)


def test_reader_errors_name_the_problem(tmp_path):
    with pytest.raises(SkoltechError, match=r"shape \(N, 1081, 2\)"):
        scans_from_array(np.zeros((5, 1080, 2)))
    with pytest.raises(SkoltechError, match="frame_period"):
        scans_from_array(np.zeros((1, N_RAYS, 2)), frame_period=0.0)
    with pytest.raises(SkoltechError, match="frame_period"):
        scans_from_array(np.zeros((1, N_RAYS, 2)), frame_period=float("nan"))
    bad = tmp_path / "laser_scans1.npy"
    bad.write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(SkoltechError, match="laser_scans1.npy"):
        load_skoltech(bad)
    with pytest.raises(SourceError, match="laser_scans1.npy"):
        read_recording(bad)
    np.save(tmp_path / "other.npy", np.zeros((4, 3)))
    with pytest.raises(SourceError, match="other.npy"):
        read_recording(tmp_path / "other.npy")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(hnp.arrays(np.float64, st.tuples(st.integers(1, 2), st.just(N_RAYS), st.just(2)),
                  elements=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([65533.0, 0.0]))))
def test_reader_arbitrary_values(a):
    for s in scans_from_array(a):
        r = s.ranges
        assert r.shape == (N_RAYS,) and s.intensities.shape == (N_RAYS,)
        assert np.all(np.isinf(r) | ((r > 0) & (r < 65.533) & np.isfinite(r)))
        assert np.isfinite(s.intensities).all()
        z = s.normalized_ranges()
        assert np.all(np.isnan(z) | (z > 0))


def test_odometry_unwrapped_with_period_quarter_turn():
    stamps = 0.1 * np.arange(40)
    yaw = 0.2 + 0.15 * np.arange(40)            # 8.6 deg per frame, 5.85 rad in all
    x = 0.3 + 0.01 * np.cos(yaw)
    y = 0.4 + 0.01 * np.sin(yaw)
    o = odometry_from_array(np.column_stack([x, y, np.mod(yaw, np.pi / 2)]), stamps)
    assert o.shape == (40, 6)
    np.testing.assert_allclose(np.unwrap(o[:, 3]), yaw, atol=1e-12)
    assert np.all((o[:, 3] > -np.pi) & (o[:, 3] <= np.pi))
    np.testing.assert_allclose(o[1:, 5], 1.5, atol=1e-9)          # omega = 0.15 rad / 0.1 s
    assert np.all(np.abs(o[1:, 4]) < 0.02)                          # turning in place: little forward speed
    with pytest.raises(SkoltechError, match="4 odometry rows for 3 scans"):
        odometry_from_array(np.zeros((4, 3)), [0, 1, 2])
    with pytest.raises(SkoltechError, match="non-finite"):
        odometry_from_array(np.full((2, 3), np.nan), [0, 1])
    assert odometry_path_for("/d/laser_scans1.npy") == Path("/d/odom_coords1.npy")
    assert odometry_path_for("/d/scan.npy") is None


# -- intensity segmentation -----------------------------------------------------------------------
def test_ray_intensity_gate_separates_beacon_from_board():
    m = load_map("eurobot-2018-orange")
    raw = synth_scan(TRUE_POSES[0], m)
    s = scans_from_array(raw)[0]
    hok = lidar_preset("hokuyo-270")
    cfg = DetectorConfig.for_lidar(hok, 0.048, min_intensity=3500.0)
    assert cfg.min_ray_intensity == 3500.0
    det = detect(s, config=cfg)
    assert len(det) == 2 and np.all(det.mean_intensity == 9000.0)
    # the same mean gate without the per-ray gate: the beacon is one run with its board, rejected
    assert len(detect(s, config=replace(cfg, min_ray_intensity=0.0))) == 0
    # predicted laser-frame ranges of the two visible beacons (B2, B3)
    x, y, th = TRUE_POSES[0]
    lx, ly = x - math.sin(th) * 0.06, y + math.cos(th) * 0.06
    want = sorted(math.hypot(bx - lx, by - ly) for bx, by in m.beacon_xy[1:])
    np.testing.assert_allclose(sorted(det.range), want, atol=0.003)


# -- the .npy source and the CLI ------------------------------------------------------------------
def test_npy_source_with_odometry(synth_files):
    src = read_recording(synth_files / "laser_scans7.npy", scan_period=0.2)
    assert src.count == 3 and [s.stamp for s in src.scans()] == pytest.approx([0.0, 0.2, 0.4])
    odo = src.odometry(None)
    assert odo.shape == (3, 6)
    np.testing.assert_allclose(odo[:, 0], [0.0, 0.2, 0.4])
    np.testing.assert_allclose(np.unwrap(odo[:, 3]), [0.3, 0.8, 1.3], atol=1e-9)
    np.testing.assert_allclose(odo[1:, 5], 0.5 / 0.2, atol=1e-9)


def test_cli_localize_synthetic(synth_files, tmp_path):
    out = tmp_path / "P.csv"
    r = runner.invoke(app, ["localize", str(synth_files / "laser_scans7.npy"), "--map", "eurobot-2018-orange",
                            "--laser-mount", MOUNT_ARG, "--tracker", "prior", "--min-intensity", "3500", "--out", str(out)])
    assert r.exit_code == 0, r.output
    p = read_poses(out)
    assert len(p["stamp"]) == 3 and list(p["status"]) == ["ok"] * 3
    truth = np.array(TRUE_POSES)
    assert np.hypot(p["x"] - truth[:, 0], p["y"] - truth[:, 1]).max() < 0.005
    assert np.abs(np.angle(np.exp(1j * (p["theta"] - truth[:, 2])))).max() < math.radians(0.3)
    # geometry only (--min-intensity 0): each beacon is one run with its board (too wide for a beacon):
    # no fix, not a wrong one
    out2 = tmp_path / "G.csv"
    r = runner.invoke(app, ["localize", str(synth_files / "laser_scans7.npy"), "--map", "eurobot-2018-orange",
                            "--laser-mount", MOUNT_ARG, "--min-intensity", "0", "--out", str(out2)])
    assert r.exit_code == 0, r.output
    assert "intensity gate off" in r.output
    g = read_poses(out2)
    assert len(g["stamp"]) == 3 and list(g["status"]) == ["no_fix"] * 3
    # no flag: the gate is learned from the scans (beacons 9000, the rest 800) and gives the same fixes
    out4 = tmp_path / "A.csv"
    r = runner.invoke(app, ["localize", str(synth_files / "laser_scans7.npy"), "--map", "eurobot-2018-orange",
                            "--laser-mount", MOUNT_ARG, "--out", str(out4)])
    assert r.exit_code == 0, r.output
    gate = json.loads(out4.with_suffix(".config.json").read_text())["intensity_gate"]
    assert gate["source"] == "auto" and 800 < gate["min_intensity"] < 9000
    assert f"intensity gate {gate['threshold']:.4g} (auto:" in r.output
    a = read_poses(out4)
    assert list(a["status"]) == ["ok"] * 3
    np.testing.assert_allclose(np.c_[a["x"], a["y"], a["theta"]], np.c_[p["x"], p["y"], p["theta"]], atol=1e-9)
    # side unknown: the eurobot-2018 group reports every fix ambiguous, naming both sides
    out3 = tmp_path / "S.csv"
    r = runner.invoke(app, ["localize", str(synth_files / "laser_scans7.npy"), "--map", "eurobot-2018",
                            "--laser-mount", MOUNT_ARG, "--min-intensity", "3500", "--out", str(out3)])
    assert r.exit_code == 0, r.output
    text = out3.read_text().splitlines()
    assert text[0].endswith(",side") and all(",ambiguous," in row for row in text[1:])
    assert all(row.endswith("eurobot-2018-orange|eurobot-2018-green") for row in text[1:])
    s = read_poses(out3)
    np.testing.assert_allclose(s["x"], p["x"], atol=1e-9)    # the row holds the default (first) side


def test_cli_bad_scan_period(synth_files, tmp_path):
    r = runner.invoke(app, ["localize", str(synth_files / "laser_scans7.npy"), "--map", "eurobot-2018-orange",
                            "--scan-period", "-1", "--out", str(tmp_path / "p.csv")])
    assert r.exit_code == 2 and "frame_period must be a positive" in r.output


# -- map groups -----------------------------------------------------------------------------------
def _fix(status, nb, nh=1, x=0.0):
    pose = np.full(3, np.nan) if status == "no_fix" else np.array([x, 0.0, 0.0])
    return Fix(0.0, pose, np.eye(3), status, nb, nh, nb, "global")


def test_merge_fixes_rules():
    names = ["a", "b"]
    g = merge_fixes([_fix("ok", 2, x=1.0), _fix("ok", 2, x=2.0)], names)
    assert (g.fix.status, g.fix.n_hypotheses, g.side, g.fix.pose[0]) == ("ambiguous", 2, "a|b", 1.0)
    g = merge_fixes([_fix("ok", 2), _fix("ok", 3, x=5.0)], names)
    assert (g.fix.status, g.side, g.fix.pose[0]) == ("ok", "b", 5.0)
    g = merge_fixes([_fix("no_fix", 0), _fix("ambiguous", 2, nh=2)], names)
    assert (g.fix.status, g.fix.n_hypotheses, g.side) == ("ambiguous", 2, "b")
    g = merge_fixes([_fix("no_fix", 0), _fix("no_fix", 0)], names)
    assert g.fix.status == "no_fix" and g.side == ""
    assert map_group_names("eurobot-2018") == ("eurobot-2018-orange", "eurobot-2018-green")
    assert map_group_names("a, b") == ("a", "b") and map_group_names("robot-at-factory-lite") is None
    with pytest.raises(ValueError, match="comma-separated"):
        map_group_names("a,,b")


# -- the real recording ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def real_dir(tmp_path_factory):
    if DATA is None:
        pytest.skip("Skoltech recording not found")
    return tmp_path_factory.mktemp("real")


@pytest.fixture(scope="module")
def real_runs(real_dir):
    d = real_dir
    out = {}
    for key, extra in (("geometry", ["--min-intensity", "0"]), ("intensity", ["--min-intensity", "3500"]), ("auto", []),
                       ("group", ["--min-intensity", "3500", "--map", "eurobot-2018"])):
        args = ["localize", str(DATA / "laser_scans1.npy"), "--map", "eurobot-2018-orange", "--laser-mount",
                MOUNT_ARG, "--tracker", "prior", "--out", str(d / f"{key}.csv")] + extra
        if key == "group":
            args[args.index("eurobot-2018-orange")] = "eurobot-2018"
            args = args[:-2]
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
        out[key] = read_poses(d / f"{key}.csv")
    return out


@needs_data
def test_real_one_row_per_frame_and_coverage(real_runs):
    for key, p in real_runs.items():
        assert len(p["stamp"]) == 100, key
        np.testing.assert_allclose(np.diff(p["stamp"]), 0.1, atol=1e-9)
        has = p["status"] != "no_fix"
        for v in ("var_x", "var_y", "var_theta"):
            assert np.all(np.isfinite(p[v][has]) & (p[v][has] >= 0)), key
    assert np.sum(real_runs["intensity"]["status"] != "no_fix") >= 99
    assert np.sum(real_runs["geometry"]["status"] != "no_fix") <= 50   # beacons stand at their boards' range


@needs_data
def test_real_no_flag_learns_the_gate(real_runs, real_dir):
    """No --min-intensity: the gate learned from the first 20 frames does as well as --min-intensity 3500."""
    p = real_runs["auto"]
    assert list(p["status"]) == ["ok"] * 100
    x, y, th = p["x"][:45], p["y"][:45], np.unwrap(p["theta"][:45])
    assert x.std(ddof=1) <= 0.002 and y.std(ddof=1) <= 0.002 and np.degrees(th.std(ddof=1)) <= 0.11
    assert abs(x.mean() - 0.740) < 0.02 and abs(y.mean() - 1.078) < 0.01 and abs(np.degrees(th.mean()) - 89) < 1.0
    gate = json.loads((real_dir / "auto.config.json").read_text())["intensity_gate"]
    assert gate["source"] == "auto" and gate["n_scans"] == 20 and gate["reason"] == ""
    assert 1500 < gate["min_intensity"] == gate["threshold"] < 7000   # median return ~800, beacons 9000-10600
    assert gate["ratio"] > 5 and gate["high_share"] < 0.1
    cfg = json.loads((real_dir / "intensity.config.json").read_text())
    assert cfg["intensity_gate"] == {"min_intensity": 3500.0, "source": "--min-intensity"}
    assert json.loads((real_dir / "geometry.config.json").read_text())["intensity_gate"]["source"] == "off"


@needs_data
def test_real_still_frames(real_runs):
    p = real_runs["intensity"]
    has = p["status"][:45] != "no_fix"
    x, y, th = p["x"][:45][has], p["y"][:45][has], np.unwrap(p["theta"][:45][has])
    assert x.std(ddof=1) <= 0.004 and y.std(ddof=1) <= 0.004 and np.degrees(th.std(ddof=1)) <= 0.15
    # the README's independent fit: near (740, 1078) mm, heading ~89 deg
    assert abs(x.mean() - 0.740) < 0.02 and abs(y.mean() - 1.078) < 0.01 and abs(np.degrees(th.mean()) - 89) < 1.0


@needs_data
def test_real_side_ambiguity_reported(real_runs):
    o, g = real_runs["intensity"], real_runs["group"]
    assert np.sum(o["status"] == "ok") >= 95          # the orange map alone: the twin is outside the field
    fixed = g["status"] != "no_fix"
    assert set(g["status"][fixed]) == {"ambiguous"} and np.all(g["n_hypotheses"][fixed] >= 2)
    np.testing.assert_allclose(g["x"][fixed], o["x"][fixed], atol=1e-9)


@needs_data
def test_real_eval_script(tmp_path):
    from bench.eval_skoltech import evaluate, format_report, write_outputs

    r = evaluate(DATA, 3500.0)
    text = format_report(r)
    assert "still frames 0-44" in text and "symmetry" in text
    assert 0.005 < r["sigma_hat"] < 0.012 and r["symmetry"]["twin_max_mm"] < 1e-3
    assert abs(r["spacing"][(2, 3)]["measured"] - 1.9) < 0.02 and r["spacing"][(2, 3)]["n"] >= 45
    # deskew at the default 10 Hz tightens the spin; 20 Hz over-corrects
    d = r["deskew"]
    assert max(d[0.1]["spin_std"]) < 0.008 < max(d[0.05]["spin_std"])
    assert 0.6 < r["rate"]["ratio"] < 0.9            # the README: ~690 deg of odometry against ~905 seen
    paths = write_outputs(r, tmp_path / "ev")
    assert all(p.is_file() and p.stat().st_size > 0 for p in paths)


def test_source_noise_precedence(synth_files):
    from beaconloc.io.skoltech import RANGE_SIGMA
    from beaconloc.io.sources import lidar_for

    src = read_recording(synth_files / "laser_scans7.npy")
    assert src.noise.constant == RANGE_SIGMA
    assert lidar_for(src.first, MOUNT, None, None, src.noise).noise.constant == RANGE_SIGMA
    assert lidar_for(src.first, MOUNT, 0.03, None, src.noise).noise.constant == 0.03          # --range-sigma
    assert lidar_for(src.first, MOUNT, None, "hokuyo-270", src.noise).noise.constant == 0.01  # --lidar preset
    assert lidar_for(src.first, MOUNT).noise.constant == 0.01                                  # matching preset


@needs_data
def test_real_single_scans(tmp_path):
    """The two single-scan files: three beacons in view (a fix on all three) and one (no fix)."""
    rows = {}
    for name in ("sim_bag_scan", "pf_scan"):
        out = tmp_path / f"{name}.csv"
        r = runner.invoke(app, ["localize", str(DATA / f"{name}.npy"), "--map", "eurobot-2018-orange",
                                "--laser-mount", MOUNT_ARG, "--min-intensity", "3500", "--out", str(out)])
        assert r.exit_code == 0, r.output
        rows[name] = read_poses(out)
    a, b = rows["sim_bag_scan"], rows["pf_scan"]
    assert list(a["status"]) == ["ok"] and a["n_beacons"][0] == 3
    assert 0 < a["x"][0] < 3 and 0 < a["y"][0] < 2
    assert list(b["status"]) == ["no_fix"] and b["n_detections"][0] == 1


@needs_data
def test_real_ekf_spin_centre():
    """The tracker with the recording's odometry, its error share estimated from the data: every frame
    fixed and the spinning robot's centre within 10 mm (standard deviation)."""
    pytest.importorskip("beaconloc.pipeline.tracker")
    from bench.eval_skoltech import ekf_runs, evaluate

    r = evaluate(DATA, 3500.0)
    e = ekf_runs(DATA, r, 3500.0, None, 0.1)
    assert 0.2 < e["s_hat"] < 0.7
    est = next(v for k, v in e["runs"].items() if "estimated" in k)
    assert est["counts"]["no_fix"] == 0 and est["counts"]["ok"] >= 99
    assert max(est["spin_std"]) <= 0.010
    assert max(est["inner_std"]) <= 0.004 and np.degrees(est["inner_theta_std"]) <= 0.15


def test_tracker_with_intensity_gate_synthetic(tmp_path):
    """The tracker's deskew refit keeps the rays' intensities (an intensity-gated detector needs them):
    a robot standing still, odometry standing still, the refit runs on every beacon."""
    tracker = pytest.importorskip("beaconloc.pipeline.tracker")
    from beaconloc.io.sources import lidar_for
    from beaconloc.pipeline.localizer import LocalizerSettings

    m = load_map("eurobot-2018-orange")
    pose = TRUE_POSES[0]
    np.save(tmp_path / "laser_scans2.npy", np.stack([synth_scan(pose, m)] * 4))
    np.save(tmp_path / "odom_coords2.npy", np.tile([0.1, 0.2, 0.3], (4, 1)))
    src = read_recording(tmp_path / "laser_scans2.npy")
    model = lidar_for(src.first, MOUNT, None, None, src.noise)
    ts = tracker.TrackerSettings(localizer=LocalizerSettings(min_intensity=3500.0))
    rows = list(tracker.track_recording(src.scans(), src.odometry(None), m, model, ts))
    assert [r.status for r in rows] == ["ok"] * 4
    assert max(math.hypot(r.x - pose[0], r.y - pose[1]) for r in rows) < 0.003
