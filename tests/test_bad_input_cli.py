"""Bad input to the CLI and the Python API: a one-line ``error: ...`` naming the problem and a non-zero
exit (or a clear exception from the API), never a traceback, never a silently wrong result.

Every case here failed before its fix (a traceback, an error that did not name the problem, or a
wrong result). The files are made once per module in a temporary folder; ``{d}`` in an argument is
that folder.
"""
from __future__ import annotations

import dataclasses
import math
import struct
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from beaconloc.jobs.cli import app
from beaconloc.model.maps import MapError, load_map, map_from_dict

runner = CliRunner()

FIELD = "field: {x_min: -0.85, x_max: 0.85, y_min: -0.6, y_max: 0.6}\n"
FOUR = ("beacons:\n  - {id: 1, x: 0.9, y: 0.65, radius: 0.05}\n  - {id: 2, x: -0.9, y: 0.65, radius: 0.05}\n"
        "  - {id: 3, x: -0.9, y: -0.65, radius: 0.05}\n  - {id: 4, x: 0.9, y: -0.65, radius: 0.05}\n")
MAPS = {
    "one.yaml": "beacons:\n  - {id: 1, x: 0.9, y: 0.65, radius: 0.05}\n" + FIELD,
    "one_nofield.yaml": "beacons:\n  - {id: 1, x: 0.9, y: 0.65, radius: 0.05}\n",
    "nofield.yaml": FOUR,
    "mixed_radii.yaml": FOUR + "  - {id: 5, x: 0.0, y: 0.7, radius: 0.08}\n" + FIELD,
    "collinear.yaml": "beacons:\n  - {id: 1, x: 0, y: 0.65, radius: 0.05}\n  - {id: 2, x: 1, y: 0.65, radius: 0.05}\n",
    "tiny_field.yaml": FOUR + "field: {x_min: 0, x_max: 0.1, y_min: 0, y_max: 0.1}\n",
    "far_field.yaml": FOUR + "field: {x_min: 100, x_max: 101, y_min: 100, y_max: 101}\n",
    "coincident.yaml": FOUR + "  - {id: 5, x: 0.9, y: 0.65, radius: 0.05}\n" + FIELD,
    "overlapping.yaml": FOUR.replace("radius: 0.05", "radius: 1") + FIELD,
    "bool_id.yaml": FOUR + "  - {id: true, x: 0, y: 0.7, radius: 0.05}\n" + FIELD,
    "dup_id.yaml": FOUR + "  - {id: '2', x: 0, y: 0.7, radius: 0.05}\n" + FIELD,
    "flat_polygon.yaml": FOUR + "field: [[0, 0], [1, 1], [2, 2]]\n",
    "bad_wall.yaml": FOUR + FIELD + "walls: [[0, 0, 1]]\n",
    "bad_yaml.yaml": "beacons: [\n",
    "exponent.yaml": FOUR.replace("radius: 0.05", "radius: 5e-2") + FIELD,
}


def _without_crcs(path: Path) -> bytes:
    """The MCAP file's bytes rewritten with every CRC 0 ("not computed")."""
    import io

    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    with open(path, "rb") as fh:
        r = make_reader(fh)
        w = Writer(buf, compression=CompressionType.NONE, enable_crcs=False)
        w.start(profile=r.get_header().profile, library="test")
        sch, chs = {}, {}
        for s, c, m in r.iter_messages():
            if c.id not in chs:
                if s.id not in sch:
                    sch[s.id] = w.register_schema(s.name, s.encoding, s.data)
                chs[c.id] = w.register_channel(c.topic, c.message_encoding, sch[s.id], dict(c.metadata))
            w.add_message(chs[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return buf.getvalue()


def _mid_recording_corruption(rec: Path) -> Path:
    """A copy of the recording's .mcap whose second or later LaserScan has a ranges length of 2^32 - 1:
    it opens (the first scan reads) but a later message cannot be decoded."""
    from beaconloc.io.sources import read_recording

    mcap = next(rec.glob("*.mcap"))
    data = _without_crcs(mcap)  # as writers that compute no CRC leave it: only decoding can fail
    n_rays = read_recording(rec).first.n_rays
    marks = [i for i in range(len(data) - 4) if data[i:i + 4] == struct.pack("<I", n_rays)]
    out = rec.parent / "corrupt.mcap"
    for i in marks:
        b = bytearray(data)
        b[i:i + 4] = b"\xff\xff\xff\xff"
        out.write_bytes(bytes(b))
        try:
            src = read_recording(out)
        except ValueError:
            continue
        try:
            sum(1 for _ in src.scans())
        except Exception:
            return out
    raise AssertionError("could not make a recording corrupt past its first scan")


@pytest.fixture(scope="module")
def d(tmp_path_factory) -> Path:
    from beaconloc.sim.simulate import (
        SimulationSpec,
        make_lidar,
        run_spec,
        write_recording,
    )

    root = tmp_path_factory.mktemp("bad")
    for name, text in MAPS.items():
        (root / name).write_text(text)
    (root / "garbage.yaml").write_bytes(bytes(range(256)) * 8)
    (root / "garbage.csv").write_bytes(b"\xff\xfe" + bytes(range(128, 256)) * 8)
    (root / "file.txt").write_text("a file, not a folder\n")
    (root / "folder").mkdir()
    (root / "same_point_path.csv").write_text("x,y\n0.1,0.1\n0.1,0.1\n")
    (root / "obs_header_only.csv").write_text("stamp,beacon,range,bearing\n")
    (root / "odom_header_only.csv").write_text("stamp,v,omega\n")
    (root / "odom_later.csv").write_text("stamp,v,omega\n50,0,0\n51,0.1,0\n")
    (root / "obs_one_epoch.csv").write_text("stamp,beacon,range,bearing\n0,1,1.0,0.1\n0,2,1.2,-0.5\n0,3,1.1,2.0\n")
    sim = run_spec(SimulationSpec(map=load_map("robot-at-factory-lite"), lidar=make_lidar("simtwo"), seconds=1.0))
    write_recording(sim, root / "rec")
    write_recording(dataclasses.replace(sim, scans=[dataclasses.replace(sc, angle_increment=0.0) for sc in sim.scans]),
                    root / "rec_increment_0")
    write_recording(dataclasses.replace(sim, scans=[dataclasses.replace(sc, ranges=sc.ranges[:1]) for sc in sim.scans]),
                    root / "rec_one_ray")
    sim.write_truth_csv(root / "TRUTH.csv")
    _mid_recording_corruption(root / "rec")
    r = runner.invoke(app, ["localize", str(root / "rec"), "--map", "robot-at-factory-lite", "--out",
                            str(root / "POSES.csv")])
    assert r.exit_code == 0, r.output
    truth = (root / "TRUTH.csv").read_text().splitlines()
    (root / "truth_header_only.csv").write_text(truth[0] + "\n")
    later = [truth[0]] + [",".join([str(float(l.split(",")[0]) + 100.0)] + l.split(",")[1:]) for l in truth[1:]]
    (root / "truth_later.csv").write_text("\n".join(later) + "\n")
    (root / "poses_header_only.csv").write_text((root / "POSES.csv").read_text().splitlines()[0] + "\n")
    return root


def _clean_error(r, needle: str) -> str:
    """The run failed with exit code 2, one ``error:`` line containing ``needle``, no traceback."""
    out = r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), f"uncaught {r.exception!r}\n{out}"
    assert "Traceback" not in out, out
    assert r.exit_code == 2, out
    lines = [ln for ln in out.splitlines() if ln.strip()]
    errors = [k for k, ln in enumerate(lines) if ln.startswith("error: ")]
    assert len(errors) == 1 and errors[0] == len(lines) - 1, out  # one line, the last thing printed
    assert needle in lines[-1], out
    return lines[-1]


M = "robot-at-factory-lite"
CASES = {
    # layout: maps it cannot study, grids it cannot build, an --out it cannot write
    "layout-one-beacon": (["layout", "{d}/one.yaml", "--step", "0.3", "--headings", "1", "--out", "{d}/lo"],
                          "at least 2 beacons"),
    "layout-mixed-radii": (["layout", "{d}/mixed_radii.yaml", "--step", "0.3", "--out", "{d}/lo"], "several radii"),
    "layout-field-smaller-than-step": (["layout", "{d}/tiny_field.yaml", "--step", "0.3", "--out", "{d}/lo"],
                                       "holds no grid cell"),
    "layout-no-field-beacons-on-a-line": (["layout", "{d}/collinear.yaml", "--step", "0.3", "--out", "{d}/lo"],
                                          "holds no grid cell"),
    "layout-step-inf": (["layout", M, "--step", "inf", "--out", "{d}/lo"], "--step"),
    "layout-step-tiny": (["layout", M, "--step", "1e-9", "--out", "{d}/lo"], "too many"),
    "layout-out-is-a-file": (["layout", M, "--step", "0.4", "--headings", "1", "--out", "{d}/file.txt"], "--out"),
    # maps: every reader error names the file and the field
    "map-bad-wall-shows-the-expected-form": (["layout", "{d}/bad_wall.yaml"], "expected [x1, y1, x2, y2]"),
    "map-binary-garbage-names-the-file": (["layout", "{d}/garbage.yaml"], "garbage.yaml: not a YAML map file"),
    "map-invalid-yaml-on-one-line": (["layout", "{d}/bad_yaml.yaml"], "bad_yaml.yaml: not valid YAML"),
    "map-coincident-beacons": (["layout", "{d}/coincident.yaml"], "beacons[4]: overlaps beacons[0]"),
    "map-overlapping-beacons": (["localize", "{d}/rec", "--map", "{d}/overlapping.yaml", "--out", "{d}/p.csv"],
                                "overlaps"),
    "map-id-boolean": (["localize", "{d}/rec", "--map", "{d}/bool_id.yaml", "--out", "{d}/p.csv"],
                       "beacons[4].id: expected a text or number, got True"),
    "map-id-repeated": (["layout", "{d}/dup_id.yaml"], "beacons[4].id '2' repeats beacons[1].id"),
    "map-polygon-without-area": (["layout", "{d}/flat_polygon.yaml"], "encloses no area"),
    # simulate
    "simulate-one-beacon-no-field": (["simulate", "--map", "{d}/one_nofield.yaml", "--out", "{d}/s1"],
                                     "span no area"),
    "simulate-truth-is-a-folder": (["simulate", "--out", "{d}/s2", "--seconds", "0.4", "--truth", "{d}/folder"],
                                   "--truth"),
    "simulate-noise-nan": (["simulate", "--out", "{d}/s3", "--noise", "const:nan"], "expected a finite number >= 0"),
    "simulate-noise-negative": (["simulate", "--out", "{d}/s3", "--noise", "const:-1"], "expected a finite number >= 0"),
    "simulate-noise-not-a-number": (["simulate", "--out", "{d}/s3", "--noise", "prop:abc"], "'prop:abc'"),
    "simulate-clutter-negative": (["simulate", "--out", "{d}/s3", "--clutter", "-1"], "--clutter"),
    "simulate-path-binary-garbage": (["simulate", "--out", "{d}/s3", "--scenario", "path", "--path",
                                      "{d}/garbage.csv"], "garbage.csv: not UTF-8"),
    "simulate-path-of-zero-length": (["simulate", "--out", "{d}/s3", "--scenario", "path", "--path",
                                      "{d}/same_point_path.csv"], "zero length"),
    # localize
    "localize-corrupt-message-mid-recording": (["localize", "{d}/corrupt.mcap", "--map", M, "--out", "{d}/p.csv"],
                                               "cannot read topic '/scan'"),
    "localize-scans-with-angle-increment-0": (["localize", "{d}/rec_increment_0", "--map", M, "--out", "{d}/p.csv"],
                                               "non-zero increment"),
    "localize-scans-of-one-ray": (["localize", "{d}/rec_one_ray", "--map", M, "--out", "{d}/p.csv"],
                                  "needs at least 3"),
    "localize-out-is-the-source": (["localize", "{d}/obs_one_epoch.csv", "--map", M, "--out",
                                    "{d}/obs_one_epoch.csv"], "would overwrite it"),
    "localize-out-is-the-odometry": (["localize", "{d}/obs_one_epoch.csv", "--map", M, "--tracker", "ekf", "--odom",
                                      "{d}/odom_later.csv", "--out", "{d}/odom_later.csv"], "is the --odom file"),
    "localize-out-is-a-folder": (["localize", "{d}/rec", "--map", M, "--out", "{d}/folder"], "is a folder"),
    "localize-out-under-a-file": (["localize", "{d}/rec", "--map", M, "--out", "{d}/file.txt/p.csv"], "--out"),
    "localize-min-intensity-negative": (["localize", "{d}/rec", "--map", M, "--out", "{d}/p.csv",
                                         "--min-intensity", "-1"], "--min-intensity"),
    "localize-initial-pose-outside-the-field": (["localize", "{d}/rec", "--map", M, "--out", "{d}/p.csv",
                                                 "--initial-pose", "500,300,0"], "outside the field"),
    "localize-observations-initial-pose-outside": (["localize", "{d}/obs_one_epoch.csv", "--map", M, "--out",
                                                    "{d}/p.csv", "--initial-pose", "-20,0,0"], "outside the field"),
    "localize-ekf-odometry-without-rows": (["localize", "{d}/rec", "--map", M, "--out", "{d}/p.csv", "--tracker",
                                            "ekf", "--odom", "{d}/odom_header_only.csv"], "no odometry rows"),
    "localize-observations-odometry-without-rows": (["localize", "{d}/obs_one_epoch.csv", "--map", M, "--out",
                                                     "{d}/p.csv", "--tracker", "ekf", "--odom",
                                                     "{d}/odom_header_only.csv"], "odom_header_only.csv: no odometry"),
    "localize-observations-odometry-of-another-time": (["localize", "{d}/obs_one_epoch.csv", "--map", M, "--out",
                                                        "{d}/p.csv", "--tracker", "ekf", "--odom",
                                                        "{d}/odom_later.csv"], "outside the measurements'"),
    "localize-observations-without-rows": (["localize", "{d}/obs_header_only.csv", "--map", M, "--out",
                                            "{d}/p.csv"], "no observation rows"),
    # evaluate
    "evaluate-no-overlap-in-time": (["evaluate", "{d}/POSES.csv", "--truth", "{d}/truth_later.csv", "--out",
                                     "{d}/ev"], "has a truth stamp within --max-dt"),
    "evaluate-truth-without-rows": (["evaluate", "{d}/POSES.csv", "--truth", "{d}/truth_header_only.csv", "--out",
                                     "{d}/ev"], "no truth rows"),
    "evaluate-poses-without-rows": (["evaluate", "{d}/poses_header_only.csv", "--truth", "{d}/TRUTH.csv", "--out",
                                     "{d}/ev"], "no rows to evaluate"),
    "evaluate-out-is-a-file": (["evaluate", "{d}/POSES.csv", "--truth", "{d}/TRUTH.csv", "--out", "{d}/file.txt"],
                               "--out"),
    # demo, thesis
    "demo-seconds-inf": (["demo", "--seconds", "inf", "--out", "{d}/demo"], "--seconds"),
    "demo-out-is-a-file": (["demo", "--seconds", "0.5", "--out", "{d}/file.txt"], "--out"),
    "thesis-out-is-a-file": (["thesis", "--trials", "1", "--out", "{d}/file.txt"], "--out"),
    # the live commands: argument validation only (no hardware, no packets)
    "simtwo-out-is-a-folder": (["simtwo", "--listen", "127.0.0.1:0", "--timeout", "0.1", "--no-status", "--out",
                                "{d}/folder"], "--out"),
    "x4-idle-timeout-zero": (["x4", "--port", "loop://", "--idle-timeout", "0", "--no-status"], "--idle-timeout"),
    "x4-angle-offset-nan": (["x4", "--port", "loop://", "--angle-offset", "nan", "--no-status"], "--angle-offset"),
    "x4-initial-pose-outside-the-field": (["x4", "--port", "loop://", "--no-status", "--initial-pose", "500,0,0"],
                                          "outside the field"),
    "simtwo-initial-pose-outside-the-field": (["simtwo", "--listen", "127.0.0.1:0", "--timeout", "0.1", "--no-status",
                                               "--initial-pose", "0,-300,0"], "outside the field"),
    "x4-out-is-a-folder": (["x4", "--port", "loop://", "--no-status", "--out", "{d}/folder"], "--out"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_bad_input_gives_one_error_line(d, name):
    args, needle = CASES[name]
    r = runner.invoke(app, [a.replace("{d}", str(d)) for a in args])
    _clean_error(r, needle)


def test_simulate_a_map_without_field_drives_inside_the_beacons(d):
    """No ``field:``: the robot drives inside the beacons' bounding box (less their radius), and the
    recording localizes like any other."""
    r = runner.invoke(app, ["simulate", "--map", str(d / "nofield.yaml"), "--out", str(d / "nf" / "rec"),
                            "--seconds", "2", "--scenario", "random-waypoints"])
    assert r.exit_code == 0, r.output
    assert "has no field" in r.output
    truth = np.loadtxt(d / "nf" / "TRUTH.csv", delimiter=",", skiprows=1)
    assert len(truth) == 10
    assert np.all(np.abs(truth[:, 1]) < 0.9 - 0.05) and np.all(np.abs(truth[:, 2]) < 0.65 - 0.05)
    r = runner.invoke(app, ["localize", str(d / "nf" / "rec"), "--map", str(d / "nofield.yaml"), "--out",
                            str(d / "nf" / "POSES.csv")])
    assert r.exit_code == 0 and "10 scans" in r.output, r.output


def test_layout_where_nothing_is_observable_says_so(d):
    r = runner.invoke(app, ["layout", str(d / "far_field.yaml"), "--step", "0.3", "--headings", "1", "--out",
                            str(d / "lo_far")])
    assert r.exit_code == 0, r.output
    assert "not observable in any cell" in r.output and "Traceback" not in r.output


def test_map_numbers_with_an_exponent_and_no_dot(d):
    """YAML 1.2 floats such as ``5e-2`` are numbers (PyYAML's YAML 1.1 reads them as strings)."""
    m = load_map(d / "exponent.yaml")
    assert m.beacon_radii.tolist() == [0.05] * 4
    r = runner.invoke(app, ["layout", str(d / "exponent.yaml"), "--step", "0.4", "--headings", "1", "--out",
                            str(d / "lo_exp")])
    assert r.exit_code == 0, r.output


# -- the Python API ------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def loc_and_scan():
    from beaconloc.model.sensors import lidar_preset
    from beaconloc.pipeline.localizer import Localizer
    from beaconloc.sim.simulator import World, simulate_scan

    m, lidar = load_map(M), lidar_preset("simtwo")
    scan = simulate_scan(World.from_map(m), lidar, np.array([0.2, 0.1, 0.5]), rng=np.random.default_rng(0))[0]
    return Localizer(m, lidar), scan


def test_localize_rejects_what_is_not_a_scan(loc_and_scan):
    loc, scan = loc_and_scan
    with pytest.raises(TypeError, match="expected a beaconloc.model.scan.Scan"):
        loc.localize(scan.ranges)


@pytest.mark.parametrize("prior,prior_cov,match", [
    ([0.2, 0.1], None, r"prior: expected 3 values"),
    ([0.2, 0.1, 0.5], np.eye(2), r"prior_cov: expected shape \(3, 3\)"),
    ([0.2, 0.1, 0.5], np.ones(9), r"prior_cov: expected shape \(3, 3\)"),
])
def test_localize_prior_shapes(loc_and_scan, prior, prior_cov, match):
    loc, scan = loc_and_scan
    with pytest.raises(ValueError, match=match):
        loc.localize(scan, prior=prior, prior_cov=prior_cov)


def test_localize_prior_cov_semi_definite_still_works(loc_and_scan):
    """A prior with an exact heading (variance 0) is valid input, as before."""
    loc, scan = loc_and_scan
    fix = loc.localize(scan, prior=[0.21, 0.1, 0.5], prior_cov=np.diag([0.01, 0.01, 0.0]))
    assert fix.status == "ok" and np.hypot(*(fix.pose[:2] - [0.2, 0.1])) < 0.01


GOOD_OBS = [1.0, 0.1, 1e-4, 0.0, 1e-4]


@pytest.mark.parametrize("obs,match", [
    (np.ones(10), r"expected shape \(N, 5\)"),          # was silently reshaped to two observations
    (np.ones((3, 4)), r"expected shape \(N, 5\)"),
    ([GOOD_OBS, [math.nan, 0.1, 1e-4, 0.0, 1e-4]], "finite"),
    ([GOOD_OBS, [1.0, 0.1, 0.0, 0.0, 1e-4]], r"observations\[1\]: need range > 0 and a positive definite"),
    ([GOOD_OBS, [-1.0, 0.1, 1e-4, 0.0, 1e-4]], r"observations\[1\]"),
    ([GOOD_OBS, [1.0, 0.1, 1e-4, 1e-3, 1e-4]], r"observations\[1\]"),  # |cov| > sqrt(var_r var_b)
])
def test_global_hypotheses_checks_observations(loc_and_scan, obs, match):
    loc, scan = loc_and_scan
    with pytest.raises(ValueError, match=match):
        loc.global_hypotheses(scan, obs)


def test_global_hypotheses_one_row_as_a_vector(loc_and_scan):
    loc, scan = loc_and_scan
    assert loc.global_hypotheses(scan, GOOD_OBS) == loc.global_hypotheses(scan, [GOOD_OBS])


def test_map_from_dict_ids():
    m = map_from_dict({"beacons": [{"id": np.int64(3), "x": 0, "y": 0}, {"id": 2 ** 70, "x": 1, "y": 0}]})
    assert m.beacon_ids.tolist() == ["3", str(2 ** 70)] and type(m.beacons[0].id) is str
    with pytest.raises(MapError, match=r"beacons\[0\]\.id: expected a text or an integer, got the float 1.5"):
        map_from_dict({"beacons": [{"id": 1.5, "x": 0, "y": 0}]})


def test_map_overlap_check_in_blocks():
    """A large map's overlap check runs over blocks of rows (model.maps._check_apart: 3,000 beacons are
    ~350 rows a block): the first overlapping pair in row order is named, also across blocks."""
    xy = [{"id": i, "x": float(i % 60), "y": float(i // 60), "radius": 0.1} for i in range(3000)]
    xy[2500] = dict(xy[2500], x=xy[700]["x"] + 0.05, y=xy[700]["y"])  # overlaps 700 (another block)
    xy[2900] = dict(xy[2900], x=xy[2600]["x"], y=xy[2600]["y"] + 0.1)  # a later pair: not the one named
    with pytest.raises(MapError, match=r"beacons\[2500\]: overlaps beacons\[700\] \(ids '2500' and '700': centres 0.05 m"):
        map_from_dict({"beacons": xy})
    assert len(map_from_dict({"beacons": xy[:2500]}).beacons) == 2500


def test_map_from_dict_geometry():
    with pytest.raises(MapError, match=r"beacons\[1\]: overlaps beacons\[0\]"):
        map_from_dict({"beacons": [{"id": 1, "x": 0, "y": 0, "radius": 0.1}, {"id": 2, "x": 0.15, "y": 0, "radius": 0.1}]})
    with pytest.raises(MapError, match="overlaps"):  # two point reflectors at one place
        map_from_dict({"beacons": [{"id": 1, "x": 0, "y": 0}, {"id": 2, "x": 0, "y": 0}]})
    for poly in ([[0, 0], [1, 0], [0, 0]], [[0, 0], [2, 2], [0, 2], [2, 0]]):
        with pytest.raises(MapError, match="encloses no area"):
            map_from_dict({"beacons": [{"id": 1, "x": 0, "y": 0}], "field": poly})
    # touching beacons are fine, and so is a clockwise polygon
    m = map_from_dict({"beacons": [{"id": 1, "x": 0, "y": 0, "radius": 0.1}, {"id": 2, "x": 0.2, "y": 0, "radius": 0.1}],
                       "field": [[0, 0], [0, 1], [1, 1], [1, 0]]})
    assert len(m.beacons) == 2 and m.field.contains(0.5, 0.5)


def test_scenarios_without_a_field():
    from beaconloc.model.sensors import RangeNoise
    from beaconloc.sim.scenarios import figure_eight
    from beaconloc.sim.simulate import drive_field

    with pytest.raises(ValueError, match="field: none given"):
        figure_eight(None)
    with pytest.raises(ValueError, match="expected a finite number >= 0"):
        RangeNoise.parse("const:inf")
    m = map_from_dict(yaml.safe_load(FOUR))
    assert drive_field(m).bounds == pytest.approx((-0.85, 0.85, -0.6, 0.6))


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-3, 2 ** 40), st.floats(allow_nan=True),
                     st.text(max_size=4))
_beacon = st.dictionaries(st.sampled_from(["id", "x", "y", "radius"]), _scalars, max_size=4)
_docs = st.one_of(_scalars, st.fixed_dictionaries({"beacons": st.one_of(_scalars, st.lists(_beacon, max_size=4))},
                                                  optional={"field": st.one_of(_scalars, st.lists(
                                                      st.lists(_scalars, max_size=3), max_size=5)),
                                                      "walls": st.one_of(_scalars, st.lists(
                                                          st.lists(_scalars, max_size=5), max_size=3))}))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_docs)
def test_map_from_dict_arbitrary_documents(doc):
    """Anything parsed from YAML: a Map whose numbers are all finite, or a MapError; nothing else."""
    try:
        m = map_from_dict(doc, "fuzz.yaml")
    except MapError as e:
        assert str(e).startswith("fuzz.yaml: ")
        return
    assert len(m.beacons) >= 1 and np.isfinite(m.beacon_xy).all() and (m.beacon_radii >= 0).all()
    assert len(set(m.beacon_ids.tolist())) == len(m.beacons)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=300))
def test_load_map_arbitrary_bytes(tmp_path, data):
    p = tmp_path / "fuzz.yaml"
    p.write_bytes(data)
    try:
        load_map(p)
    except MapError as e:
        assert str(e).startswith(f"{p}: ") and "\n" not in str(e)


@pytest.mark.parametrize("change,match", [
    ({"n_rays": 1}, "n_rays must be an integer >= 3"),
    ({"angle_increment": 0.0}, "non-zero increment"),            # was a ZeroDivisionError
    ({"angle_increment": math.nan}, "non-zero increment"),       # was 'cannot convert float NaN to integer'
    ({"range_min": 5.0, "range_max": 1.0}, "range_min below range_max"),
    ({"T_base_laser": (math.nan, 0.0, 0.0)}, "T_base_laser"),    # was accepted: every pose NaN-shifted
])
def test_localizer_rejects_impossible_lidars(change, match):
    from beaconloc.model.sensors import lidar_preset
    from beaconloc.pipeline.localizer import Localizer

    with pytest.raises(ValueError, match=match):
        Localizer(load_map(M), lidar_preset("simtwo").with_(**change))


def test_initial_pose_at_the_field_edge_is_used_far_outside_is_an_error():
    from beaconloc.model.maps import INITIAL_POSE_MARGIN, check_initial_pose

    m = load_map("robot-at-factory-lite")
    x0, x1, y0, y1 = m.field.bounds
    check_initial_pose(m, (x1 + 0.8 * INITIAL_POSE_MARGIN, 0.5 * (y0 + y1), 0.0))  # typed by hand at the edge
    with pytest.raises(ValueError, match="outside the field"):
        check_initial_pose(m, (x1 + 1.2 * INITIAL_POSE_MARGIN, 0.5 * (y0 + y1), 0.0))
    with pytest.raises(ValueError, match="outside the field"):
        check_initial_pose(m, (900.0, 650.0, 0.0))  # millimetres for metres
