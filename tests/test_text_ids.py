"""Beacon ids are text, kept as written (issue 16): maps, the observations CSV, the localizers' edge.

The C++ core and the pipeline work with beacon indices; ``Map.ids`` / ``Map.index_of`` translate where
ids are read or written. Every test here failed before text ids (``beacons[0].id: expected an integer``).
"""
from __future__ import annotations

import json
import string

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from beaconloc.io.formats import Epoch, read_observations, read_poses, write_observations
from beaconloc.jobs.cli import app
from beaconloc.model.maps import MapError, UnknownBeaconId, _MapLoader, load_map, map_from_dict
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import lidar_preset
from beaconloc.pipeline.localizer import Localizer
from beaconloc.pipeline.observations import ObservationLocalizer, ObservationSettings
from beaconloc.sim.simulator import World

ASYM5 = load_map("robot-at-factory-lite-asym5")
FIELD = "field: {x_min: -0.85, x_max: 0.85, y_min: -0.6, y_max: 0.6}\n"


def _map_yaml(ids, beacon_map=ASYM5, quote=False) -> str:
    """``beacon_map``'s beacons under the ids ``ids``, written plain (``007`` unquoted) unless ``quote``."""
    rows = "".join(f"  - {{id: {json.dumps(i) if quote else i}, x: {b.x!r}, y: {b.y!r}, radius: {b.radius!r}}}\n"
                   for i, b in zip(ids, beacon_map.beacons))
    return "beacons:\n" + rows + FIELD


def _write_map(tmp_path, name, ids, **kw):
    p = tmp_path / name
    p.write_text(_map_yaml(ids, **kw))
    return p


# -- the map ------------------------------------------------------------------------------------------
def test_ids_are_the_text_written(tmp_path):
    ids = ["B1", "NE", "007", "R001", "105"]
    m = load_map(_write_map(tmp_path, "named.yaml", ids))
    assert m.ids == tuple(ids) and m.beacon_ids.tolist() == ids
    assert all(type(b.id) is str for b in m.beacons)
    assert [m.index_of(i) for i in ids] == [0, 1, 2, 3, 4]
    # YAML would read 007 as 7 (octal), 105 as an int, 1.0 as a float, 0x1F as 31, 1e3 as 1000.0
    other = ["1.0", "0x1F", "1e3", "2001-12-14", "-3"]
    assert load_map(_write_map(tmp_path, "numeric.yaml", other)).ids == tuple(other)
    # the built-in maps' integer ids are their decimal text
    assert load_map("robot-at-factory-lite").ids == ("1", "2", "3", "4")
    assert load_map("robot-at-factory-lite").index_of(3) == 2


def test_quoted_and_plain_ids_are_the_same_text(tmp_path):
    assert load_map(_write_map(tmp_path, "q.yaml", ["105", "007", "B1", "true", "null"], quote=True)).ids == \
        ("105", "007", "B1", "true", "null")


@pytest.mark.parametrize("value, message", [
    ("true", "beacons[2].id: expected a text or number, got True"),
    ("no", "beacons[2].id: expected a text or number, got False"),
    ("null", "beacons[2].id: expected a text or number, got None"),
    ("~", "beacons[2].id: expected a text or number, got None"),
    ("[1, 2]", "beacons[2].id: expected a text or number, got list [1, 2]"),
    ("{a: 1}", "beacons[2].id: expected a text or number, got dict {'a': 1}"),
    ('""', "beacons[2].id: empty"),
    ('" B1"', "beacons[2].id: ' B1' has leading or trailing spaces"),
    ('"a\\tb"', "beacons[2].id: 'a\\tb' holds a control character"),
])
def test_bad_ids_name_the_entry(tmp_path, value, message):
    ids = ["B1", "B2", value, "B4", "B5"]
    p = _write_map(tmp_path, "bad.yaml", ids)
    with pytest.raises(MapError) as e:
        load_map(p)
    assert str(e.value) == f"{p}: {message}" or str(e.value).startswith(f"{p}: {message}")


def test_duplicate_ids_name_both_entries(tmp_path):
    p = _write_map(tmp_path, "map.yaml", ["B1", "B2", "B3", "B1", "B5"])
    with pytest.raises(MapError) as e:
        load_map(p)
    assert str(e.value) == f"{p}: beacons[3].id 'B1' repeats beacons[0].id"
    # 105 and "105" are one text; 007 and 7 are two
    with pytest.raises(MapError, match=r"beacons\[4\]\.id '105' repeats beacons\[1\]\.id"):
        map_from_dict(yaml.safe_load(_map_yaml(["A", "'105'", "C", "D", "105"])), "m.yaml")
    assert load_map(_write_map(tmp_path, "ok.yaml", ["007", "7", "07", "7.0", "B"])).ids == ("007", "7", "07", "7.0", "B")


def test_index_of_unknown_id_names_the_map():
    with pytest.raises(UnknownBeaconId) as e:
        ASYM5.index_of("B9")
    assert str(e.value) == "beacon id 'B9' is not in map 'robot-at-factory-lite-asym5' (ids 1, 2, 3, 4, 5)"
    assert isinstance(e.value, KeyError) and isinstance(e.value, ValueError)
    assert ASYM5.index_of("3.0") == 2 and ASYM5.index_of("03") == 2  # integer ids as spreadsheets write them


# -- the scan localizer: named ids change nothing but the names ---------------------------------------
@pytest.mark.parametrize("ids", [["B1", "B2", "B3", "B4", "R001"], ["NE", "NW", "SW", "SE", "007"]])
def test_named_map_localizes_exactly_as_the_integer_map(tmp_path, ids):
    named = load_map(_write_map(tmp_path, "named.yaml", ids))
    integer = load_map(_write_map(tmp_path, "integer.yaml", [1, 2, 3, 4, 5]))
    lidar = lidar_preset("simtwo")
    world = World.from_map(integer)
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(-0.6, 0.6, 12), rng.uniform(-0.4, 0.4, 12), rng.uniform(-3, 3, 12)])
    ranges = world.cast_scans(poses, lidar)[0]
    ranges = ranges + 0.002 * rng.standard_normal(ranges.shape)
    a, b = Localizer(named, lidar), Localizer(integer, lidar)
    n_ok = 0
    for k, r in enumerate(ranges):
        scan = Scan.from_model(lidar, float(k), r)
        fa, fb = a.localize(scan), b.localize(scan)
        assert fa.status == fb.status and fa.n_beacons == fb.n_beacons
        np.testing.assert_array_equal(fa.pose, fb.pose)
        np.testing.assert_array_equal(fa.cov, fb.cov)
        np.testing.assert_array_equal(fa.beacon_of_detection, fb.beacon_of_detection)
        n_ok += fa.status == "ok"
        if fa.status == "ok":
            assert np.hypot(*(fa.pose[:2] - poses[k, :2])) < 0.02
    assert n_ok >= 10
    assert World.from_map(named).beacon_ids.tolist() == ids
    cfg = a.resolved_config()
    assert cfg["beacon_ids"] == ids and json.loads(json.dumps(cfg, default=str))["beacon_ids"] == ids


def test_global_hypotheses_name_their_beacons(tmp_path):
    ids = ["B1", "NE", "007", "R001", "105"]
    named = load_map(_write_map(tmp_path, "named.yaml", ids))
    from beaconloc.pipeline.identify import identify_global

    pose = np.array([0.2, -0.1, 0.4])
    d = named.beacon_xy - pose[:2]
    perm = np.array([3, 0, 4, 1, 2])
    r = np.hypot(d[:, 0], d[:, 1])[perm]
    b = (np.arctan2(d[:, 1], d[:, 0]) - pose[2])[perm]
    obs = np.column_stack([r, np.arctan2(np.sin(b), np.cos(b)), np.full(5, 1e-6), np.zeros(5), np.full(5, 1e-6)])
    hyps = identify_global(obs, named)
    assert len(hyps) == 1
    assert hyps[0].beacon_of_obs.tolist() == perm.tolist()
    assert hyps[0].beacon_ids.tolist() == [ids[k] for k in perm]


# -- the observations CSV -----------------------------------------------------------------------------
UWB_IDS = ["NE", "NW", "SW", "SE", "007"]


def _range_epochs(ids, xy, truth, rng, sigma=0.02):
    out = []
    for t, x, y in truth:
        d = xy - [x, y]
        r = np.hypot(d[:, 0], d[:, 1]) + sigma * rng.standard_normal(len(xy))
        out.append(Epoch(t, ids, r, np.full(len(xy), np.nan)))
    return out


def test_named_anchor_csv_round_trips_and_localizes(tmp_path):
    named = load_map(_write_map(tmp_path, "uwb.yaml", UWB_IDS))
    truth = np.column_stack([np.arange(20) * 0.1, np.linspace(-0.5, 0.5, 20), np.linspace(0.3, -0.3, 20)])
    epochs = _range_epochs(UWB_IDS, named.beacon_xy, truth, np.random.default_rng(7))
    write_observations(tmp_path / "obs.csv", epochs)
    text = (tmp_path / "obs.csv").read_text().splitlines()
    assert text[1].split(",")[1] == "NE" and text[5].split(",")[1] == "007"
    back = read_observations(tmp_path / "obs.csv")
    assert len(back) == 20 and all(e.beacon.tolist() == UWB_IDS for e in back)
    assert back[1].line.tolist() == [7, 8, 9, 10, 11]
    for a, b in zip(epochs, back):
        np.testing.assert_array_equal(a.range, b.range)
    # the same ranges under integer ids localize to the same poses
    integer = load_map(_write_map(tmp_path, "uwb_int.yaml", [1, 2, 3, 4, 5]))
    la = ObservationLocalizer(named, ObservationSettings(range_sigma=0.02))
    lb = ObservationLocalizer(integer, ObservationSettings(range_sigma=0.02))
    for e in back:
        fa = la.localize(e)
        fb = lb.localize(Epoch(e.stamp, [1, 2, 3, 4, 5], e.range, e.bearing))
        assert fa.status == fb.status == "ok" and fa.mode == "range_only"
        np.testing.assert_array_equal(fa.pose, fb.pose)
        np.testing.assert_array_equal(fa.beacon_index, [0, 1, 2, 3, 4])
    # and through the command line
    res = CliRunner().invoke(app, ["localize", str(tmp_path / "obs.csv"), "--map", str(tmp_path / "uwb.yaml"),
                                   "--out", str(tmp_path / "P.csv"), "--range-sigma", "0.02"])
    assert res.exit_code == 0, res.output
    p = read_poses(tmp_path / "P.csv")
    assert np.all(p["status"] == "ok")
    err = np.hypot(p["x"] - truth[:, 1], p["y"] - truth[:, 2])
    assert np.sqrt(np.mean(err ** 2)) < 0.05
    assert json.loads((tmp_path / "P.config.json").read_text())["beacon_ids"] == UWB_IDS


def test_unknown_id_names_the_csv_line_and_the_id(tmp_path):
    _write_map(tmp_path, "uwb.yaml", UWB_IDS)
    (tmp_path / "obs.csv").write_text("stamp,beacon,range,bearing\n0.0,NE,1.0,\n0.0,NW,1.2,\n0.0,SW,1.1,\n"
                                      "0.1,NE,1.0,\n0.1,B9,1.0,\n")
    res = CliRunner().invoke(app, ["localize", str(tmp_path / "obs.csv"), "--map", str(tmp_path / "uwb.yaml"),
                                   "--out", str(tmp_path / "P.csv")])
    assert res.exit_code == 2, res.output
    assert f"{tmp_path / 'obs.csv'}:6: column 'beacon': beacon id 'B9' is not in map 'uwb' " \
           "(ids NE, NW, SW, SE, 007)" in " ".join(res.output.split())
    assert "Traceback" not in res.output and not (tmp_path / "P.csv").exists()
    # 7 is not 007: ids compare as text
    (tmp_path / "obs7.csv").write_text("stamp,beacon,range,bearing\n0.0,7,1.0,\n")
    loc = ObservationLocalizer(load_map(tmp_path / "uwb.yaml"))
    with pytest.raises(ValueError, match=r"obs7\.csv:2: column 'beacon': beacon id '7' is not in map"):
        loc.beacon_index(read_observations(tmp_path / "obs7.csv")[0])
    (tmp_path / "twice.csv").write_text("stamp,beacon,range,bearing\n0.0,007,1.0,\n0.0,NE,1.0,\n0.0,007,2.0,\n")
    with pytest.raises(ValueError, match=r"twice\.csv:4: column 'beacon': beacon id '007' appears twice .*twice\.csv:2"):
        loc.beacon_index(read_observations(tmp_path / "twice.csv")[0])


def test_integer_ids_keep_working(tmp_path):
    """Old-style epochs (int arrays, -1 = unknown) and CSVs (``2.0`` as pandas writes ids) still match."""
    loc = ObservationLocalizer(ASYM5)
    e = Epoch(0.0, np.array([1, -1, 5]), [1.0, 1.0, 1.0], [np.nan] * 3)
    assert e.beacon.tolist() == ["1", "", "5"]
    assert loc.beacon_index(e).tolist() == [0, -1, 4]
    (tmp_path / "o.csv").write_text("stamp,beacon,range,bearing\n0,2.0,1.0,\n0,,1.0,\n0,4,1.0,\n")
    e = read_observations(tmp_path / "o.csv")[0]
    assert e.beacon.tolist() == ["2.0", "", "4"] and loc.beacon_index(e).tolist() == [1, -1, 3]


# -- property: any id string round-trips through the map YAML and the observations CSV -----------------
_id_chars = st.characters(blacklist_categories=("Cc", "Cf", "Cs", "Co", "Cn", "Zl", "Zp"))
_ids = st.text(_id_chars, min_size=1, max_size=8).filter(lambda s: s == s.strip() and s.isprintable())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ids=st.lists(_ids, min_size=3, max_size=6, unique=True), seed=st.integers(0, 2 ** 16))
def test_any_id_round_trips_through_map_and_csv(tmp_path, ids, seed):
    rng = np.random.default_rng(seed)
    xy = np.column_stack([np.arange(len(ids)) * 1.0, rng.uniform(-1, 1, len(ids))])
    doc = {"beacons": [{"id": i, "x": float(x), "y": float(y), "radius": 0.0} for i, (x, y) in zip(ids, xy)]}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(doc, allow_unicode=True), encoding="utf-8")
    m = load_map(tmp_path / "m.yaml")
    assert m.ids == tuple(ids)
    order = rng.permutation(len(ids))
    known = rng.random(len(ids)) < 0.8
    rows = [ids[k] if known[j] else "" for j, k in enumerate(order)]
    epochs = [Epoch(0.5, rows, rng.uniform(0.1, 5, len(ids)), np.full(len(ids), np.nan)),
              Epoch(1.5, [ids[0]], [1.0], [0.25])]
    write_observations(tmp_path / "o.csv", epochs)
    back = read_observations(tmp_path / "o.csv")
    assert [e.beacon.tolist() for e in back] == [rows, [ids[0]]]
    np.testing.assert_array_equal(back[0].range, epochs[0].range)
    idx = ObservationLocalizer(m).beacon_index(back[0])
    assert idx.tolist() == [int(k) if known[j] else -1 for j, k in enumerate(order)]


@settings(max_examples=100, deadline=None)
@given(ids=st.lists(st.text(string.ascii_letters + string.digits + "_-.+", min_size=1, max_size=6)
                    .filter(lambda s: s[0] not in "-"), min_size=2, max_size=5, unique=True))
def test_plain_ids_keep_their_text(ids):
    """Written without quotes (whatever YAML would make of them: ints, floats, octals), ids stay the text."""
    text = "beacons:\n" + "".join(f"  - {{id: {i}, x: {k}, y: 0}}\n" for k, i in enumerate(ids))
    try:
        m = map_from_dict(yaml.load(text, Loader=_MapLoader), "p.yaml")
    except MapError as e:  # only an id YAML reads as a boolean or null (e.g. 'no', 'Null')
        assert "expected a text or number, got" in str(e) and ("True" in str(e) or "False" in str(e)
                                                               or "None" in str(e))
        return
    assert m.ids == tuple(ids)
