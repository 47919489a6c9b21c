import pytest

from beaconloc.model.maps import BUILTIN_MAPS, MapError, load_map, map_from_dict


def test_builtin_raf_lite():
    m = load_map("robot-at-factory-lite")
    assert [(b.id, b.x, b.y, b.radius) for b in m.beacons] == [
        ("1", 0.90, 0.65, 0.05), ("2", -0.90, 0.65, 0.05), ("3", -0.90, -0.65, 0.05), ("4", 0.90, -0.65, 0.05)]
    assert m.field.bounds == (-0.85, 0.85, -0.60, 0.60)
    assert m.walls.shape == (4, 4)


def test_all_builtins_load():
    for name in BUILTIN_MAPS:
        assert len(load_map(name).beacons) >= 3


def test_green_is_orange_turned_180():
    o, g = load_map("eurobot-2018-orange"), load_map("eurobot-2018-green")
    for bo, bg in zip(o.beacons, g.beacons):
        assert (round(3.0 - bo.x, 9), round(2.0 - bo.y, 9)) == (round(bg.x, 9), round(bg.y, 9))


@pytest.mark.parametrize("doc, field", [
    ({}, "beacons: missing"),
    ({"beacons": []}, "beacons: expected a non-empty list"),
    ({"beacons": [{"id": 1, "x": 0, "y": 0}, {"id": 1, "x": 1, "y": 0}]}, "beacons[1].id '1' repeats beacons[0].id"),
    ({"beacons": [{"id": 1, "x": "abc", "y": 0}]}, "beacons[0].x: expected a number"),
    ({"beacons": [{"id": 1, "x": 0}]}, "beacons[0].y: missing"),
    ({"beacons": [{"id": 1, "x": 0, "y": 0, "radius": -0.1}]}, "beacons[0].radius: must be >= 0"),
    ({"beacons": [{"id": 1, "x": 0, "y": 0}], "field": {"x_min": 0}}, "field.x_max: missing"),
    ({"beacons": [{"id": 1, "x": 0, "y": 0}], "walls": [[0, 0, 1]]}, "walls[0]: expected [x1, y1, x2, y2]"),
])
def test_bad_maps_name_file_and_field(doc, field):
    with pytest.raises(MapError) as e:
        map_from_dict(doc, "bad.yaml")
    assert str(e.value).startswith("bad.yaml: ")
    assert field in str(e.value)


def test_bad_map_file(tmp_path):
    p = tmp_path / "m.yaml"
    p.write_text("beacons:\n  - {id: 1, x: 0.1, y: nope}\n")
    with pytest.raises(MapError, match=r"m.yaml: beacons\[0\].y: expected a number"):
        load_map(p)
    with pytest.raises(MapError, match="unknown built-in map"):
        load_map("no-such-field")
    with pytest.raises(MapError, match="no such map file"):
        load_map(tmp_path / "missing.yaml")


def test_field_contains():
    f = load_map("robot-at-factory-lite").field
    assert f.contains(0.0, 0.0) and not f.contains(0.9, 0.0)
    assert f.contains(0.86, 0.0, margin=0.02)


def test_field_contains_scalar_matches_vector():
    import numpy as np

    f = load_map("eurobot-2018-orange").field
    P = np.random.default_rng(0).uniform(-0.5, 3.5, (2000, 2))
    for margin in (0.0, 0.05, 0.4):
        vec = f.contains(P[:, 0], P[:, 1], margin=margin)
        assert [bool(f.contains(x, y, margin=margin)) for x, y in P] == vec.tolist()
