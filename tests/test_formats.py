"""CSV formats: exact headers, round trips (hypothesis), and FormatError naming file, line, column."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from beaconloc.io.formats import (
    POSES_COLUMNS,
    Epoch,
    FormatError,
    PosesWriter,
    read_observations,
    read_odometry_csv,
    read_poses,
    read_truth,
    write_observations,
    write_odometry_csv,
    write_poses,
    write_truth,
)

HS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
finite = st.floats(-1e6, 1e6, allow_nan=False)


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


# -- POSES.csv ----------------------------------------------------------------------------------------
def test_poses_header_and_rows_exact(tmp_path):
    p = tmp_path / "out" / "POSES.csv"  # parent folder is created
    with PosesWriter(p, extra_columns=("n_hypotheses", "event")) as w:
        w.write(0.5, 1.25, -0.5, 3.0, 1e-4, 2e-4, 3e-4, 4, "ok", n_hypotheses=1)
        w.write(0.6, None, None, None, None, None, None, 1, "no_fix", event="lost")
        w.write(0.7, 1.0, 2.0, -1.0, None, None, None, 3, "ambiguous", n_hypotheses=2)
        w.write(0.8, 9, 9, 9, 1, 1, 1, 0, 2)  # FixStatus as int: 2 = no_fix, pose ignored
    lines = p.read_text().splitlines()
    assert lines[0] == ",".join(POSES_COLUMNS) + ",n_hypotheses,event"
    assert lines[1] == "0.5,1.25,-0.5,3.0,0.0001,0.0002,0.0003,4,ok,1,"
    assert lines[2] == "0.6,,,,,,,1,no_fix,,lost"
    assert lines[3] == "0.7,1.0,2.0,-1.0,,,,3,ambiguous,2,"
    assert lines[4] == "0.8,,,,,,,0,no_fix,,"
    d = read_poses(p)
    np.testing.assert_array_equal(d["stamp"], [0.5, 0.6, 0.7, 0.8])
    assert list(d["status"]) == ["ok", "no_fix", "ambiguous", "no_fix"]
    assert d["n_beacons"].dtype == np.int64 and list(d["n_beacons"]) == [4, 1, 3, 0]
    assert d["x"][0] == 1.25 and math.isnan(d["x"][1]) and math.isnan(d["var_x"][2])
    np.testing.assert_array_equal(d["n_hypotheses"][[0, 2]], [1.0, 2.0])  # numeric extra -> float
    assert list(d["event"]) == ["", "lost", "", ""]                      # text extra -> str


def test_poses_flushed_row_by_row(tmp_path):
    p = tmp_path / "POSES.csv"
    w = PosesWriter(p, atomic=False)
    w.write(1.0, 0, 0, 0, 0, 0, 0, 2, "ok")
    assert len(read_poses(p)["stamp"]) == 1  # readable before close (a live log)
    w.close()
    q = tmp_path / "Q.csv"
    w = PosesWriter(q)  # atomic: rows flushed to the hidden partial file, renamed on close
    w.write(1.0, 0, 0, 0, 0, 0, 0, 2, "ok")
    assert not q.exists() and len(read_poses(tmp_path / ".Q.csv.partial")["stamp"]) == 1
    w.close()
    assert len(read_poses(q)["stamp"]) == 1 and not (tmp_path / ".Q.csv.partial").exists()
    with pytest.raises(ValueError, match="closed"):
        w.write(2.0, 0, 0, 0, 0, 0, 0, 2, "ok")


def test_poses_writer_rejects_bad_rows(tmp_path):
    with PosesWriter(tmp_path / "P.csv", extra_columns=("event",)) as w:
        with pytest.raises(ValueError, match="finite pose"):
            w.write(1.0, math.nan, 0, 0, status="ok")
        with pytest.raises(ValueError, match="status must be"):
            w.write(1.0, 0, 0, 0, status="good")
        with pytest.raises(ValueError, match="variances"):
            w.write(1.0, 0, 0, 0, -1.0, 0, 0, status="ok")
        with pytest.raises(ValueError, match="unknown extra column"):
            w.write(1.0, 0, 0, 0, status="ok", colour="red")
        w.write(2.0, 0, 0, 0, status="ok")
        with pytest.raises(ValueError, match="before the previous"):
            w.write(1.5, 0, 0, 0, status="ok")
    with pytest.raises(ValueError, match="bad extra columns"):
        PosesWriter(tmp_path / "Q.csv", extra_columns=("x",))


pose_row = st.tuples(finite, finite, finite, st.floats(-math.pi, math.pi),
                     st.one_of(st.none(), st.floats(0, 1e3)), st.floats(0, 1e3), st.floats(0, 1e3),
                     st.integers(0, 500), st.sampled_from(["ok", "ambiguous", "no_fix"]))


@HS
@given(rows=st.lists(pose_row, max_size=30))
def test_poses_round_trip(tmp_path, rows):
    rows = sorted(rows, key=lambda r: r[0])
    p = tmp_path / "P.csv"
    with PosesWriter(p) as w:
        for r in rows:
            w.write(*r)
    d = read_poses(p)
    assert d["stamp"].size == len(rows)
    for k, (s, x, y, th, vx, vy, vth, nb, status) in enumerate(rows):
        assert d["stamp"][k] == s and d["status"][k] == status and d["n_beacons"][k] == nb
        if status == "no_fix":
            assert all(math.isnan(d[c][k]) for c in POSES_COLUMNS[1:7])
        else:  # exact: floats are written with repr
            assert (d["x"][k], d["y"][k], d["theta"][k]) == (x, y, th)
            assert (math.isnan(d["var_x"][k]) if vx is None else d["var_x"][k] == vx)
            assert (d["var_y"][k], d["var_theta"][k]) == (vy, vth)
    # write_poses from the dict reproduces the same file
    q = tmp_path / "Q.csv"
    write_poses(q, d)
    assert q.read_text() == p.read_text()


BAD_POSES = [
    ("stamp,x,y,theta\n", 1, None, "header must start with"),
    ("x,stamp,y,theta,var_x,var_y,var_theta,n_beacons,status\n", 1, None, "header must start with"),
    ("", 1, None, "empty file"),
    (",".join(POSES_COLUMNS) + "\n1,0,0,0,,,,3,ok\n2,0,0,0,,,,3\n", 3, None, "8 fields for 9 columns"),
    (",".join(POSES_COLUMNS) + "\n1,0,0,0,,,,3,good\n", 2, "status", "must be one of"),
    (",".join(POSES_COLUMNS) + "\n1,0,zero,0,,,,3,ok\n", 2, "y", "not a number: 'zero'"),
    (",".join(POSES_COLUMNS) + "\n1,0,nan,0,,,,3,ok\n", 2, "y", "not finite"),
    (",".join(POSES_COLUMNS) + "\n1,0,,0,,,,3,ok\n", 2, "y", "empty value"),
    (",".join(POSES_COLUMNS) + "\nnan,0,0,0,,,,3,ok\n", 2, "stamp", "not finite"),
    (",".join(POSES_COLUMNS) + "\n2,0,0,0,,,,3,ok\n\n1,0,0,0,,,,3,ok\n", 4, "stamp", "decreases"),
    (",".join(POSES_COLUMNS) + "\n1,0,0,0,-1,,,3,ok\n", 2, "var_x", ">= 0"),
    (",".join(POSES_COLUMNS) + "\n1,0,0,0,,,,-3,ok\n", 2, "n_beacons", ">= 0"),
    (",".join(POSES_COLUMNS) + "\n1,0,0,0,,,,3.5,ok\n", 2, "n_beacons", "not an integer"),
    (",".join(POSES_COLUMNS) + "\n1,0,,,,,,0,no_fix\n", 2, "x", "must be empty in a no_fix row"),
    (",".join(POSES_COLUMNS) + ",event,event\n", 1, "event", "more than once"),
    (",".join(POSES_COLUMNS) + '\n1,0,0,0,,,,3,"ok\n', 2, None, "malformed CSV"),
]


@pytest.mark.parametrize("text,line,column,msg", BAD_POSES)
def test_poses_errors_name_file_line_column(tmp_path, text, line, column, msg):
    p = write(tmp_path, "POSES.csv", text)
    with pytest.raises(FormatError, match=msg) as ei:
        read_poses(p)
    e = ei.value
    assert (e.path, e.line, e.column) == (str(p), line, column)
    assert str(e).startswith(f"{p}:{line}")
    if column:
        assert f"column '{column}'" in str(e)


def test_missing_file_and_bad_bytes(tmp_path):
    with pytest.raises(FormatError, match="no such file"):
        read_truth(tmp_path / "nope.csv")
    p = tmp_path / "T.csv"
    p.write_bytes(b"stamp,x,y,theta\n1,2,3,4\n5,\xff\xfe,1,1\n")
    with pytest.raises(FormatError, match="not UTF-8") as ei:
        read_truth(p)
    assert ei.value.line == 3
    p.write_bytes(b"stamp,x,y,theta\n1,2,3,4\n\n5,6\x00,1,1\n")
    with pytest.raises(FormatError, match="NUL") as ei:
        read_truth(p)
    assert ei.value.line == 4


def test_bom_whitespace_and_header_only(tmp_path):
    p = tmp_path / "T.csv"
    p.write_bytes("\ufeffstamp, x, y, theta\r\n 1.0 , 2 ,3,4\r\n".encode())
    d = read_truth(p)
    assert d["stamp"].tolist() == [1.0] and d["theta"].tolist() == [4.0]
    p.write_text(",".join(POSES_COLUMNS) + "\n")
    d = read_poses(p)
    assert d["stamp"].shape == (0,) and d["status"].shape == (0,)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=300), prefix=st.sampled_from([b"", b"stamp,x,y,theta\n",
                                                             (",".join(POSES_COLUMNS) + "\n").encode(),
                                                             b"stamp,beacon,range,bearing\n"]))
def test_fuzz_readers_raise_only_format_error(tmp_path, data, prefix):
    p = tmp_path / "f.csv"
    p.write_bytes(prefix + data)
    for reader in (read_poses, read_truth, read_observations, read_odometry_csv):
        try:
            reader(p)
        except FormatError as e:
            assert str(p) in str(e)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cells=st.lists(st.lists(st.sampled_from(["", "1", "-2", "0", "nan", "inf", "x", "3.5", "1e400", " 7 "]),
                               min_size=4, max_size=4), max_size=6))
def test_fuzz_observations_cells(tmp_path, cells):
    p = tmp_path / "o.csv"
    p.write_text("stamp,beacon,range,bearing\n" + "".join(",".join(c) + "\n" for c in cells))
    try:
        epochs = read_observations(p)
    except FormatError:
        return
    for e in epochs:  # whatever parsed satisfies the format's invariants
        assert math.isfinite(e.stamp)
        assert all(v == v.strip() for v in e.beacon.tolist())  # ids are text, as written
        assert np.all(np.isnan(e.range) | (e.range > 0)) and not np.any(np.isinf(e.range))
        assert not np.any(np.isnan(e.range) & np.isnan(e.bearing))


# -- TRUTH.csv and odometry ------------------------------------------------------------------------------
@HS
@given(rows=st.lists(st.tuples(finite, finite, finite), max_size=30), step=st.floats(1e-6, 10.0))
def test_truth_and_odometry_round_trip(tmp_path, rows, step):
    stamps = 1000.0 + step * np.arange(len(rows))
    a = np.column_stack([stamps, np.array(rows).reshape(-1, 3)]) if rows else np.zeros((0, 4))
    write_truth(tmp_path / "T.csv", a)
    d = read_truth(tmp_path / "T.csv")
    np.testing.assert_array_equal(np.column_stack([d[c] for c in ("stamp", "x", "y", "theta")]).reshape(-1, 4), a)
    write_odometry_csv(tmp_path / "O.csv", a[:, :3])
    o = read_odometry_csv(tmp_path / "O.csv")
    np.testing.assert_array_equal(o["v"], a[:, 1])
    np.testing.assert_array_equal(o["omega"], a[:, 2])


def test_truth_columns_by_name_any_order_extra_ignored(tmp_path):
    p = write(tmp_path, "T.csv", "theta,z,stamp,y,x\n0.5,9,1.0,2,3\n")
    d = read_truth(p)
    assert (d["stamp"][0], d["x"][0], d["y"][0], d["theta"][0]) == (1.0, 3.0, 2.0, 0.5)


@pytest.mark.parametrize("text,line,column,msg", [
    ("stamp,x,y\n1,2,3\n", 1, "theta", "missing column"),
    ("stamp,x,y,theta\n1,2,3,4\n1,2,3,4\n", 3, "stamp", "does not increase"),
    ("stamp,x,y,theta\n1,2,3,4\n0.5,2,3,4\n", 3, "stamp", "does not increase"),
    ("stamp,x,y,theta\n1,2,3,inf\n", 2, "theta", "not finite"),
])
def test_truth_errors(tmp_path, text, line, column, msg):
    p = write(tmp_path, "T.csv", text)
    with pytest.raises(FormatError, match=msg) as ei:
        read_truth(p)
    assert (ei.value.line, ei.value.column) == (line, column)


def test_odometry_allows_repeated_stamps_but_not_decreasing(tmp_path):
    d = read_odometry_csv(write(tmp_path, "O.csv", "stamp,v,omega\n1,0.1,0\n1,0.2,0\n2,0,0.5\n"))
    assert d["v"].tolist() == [0.1, 0.2, 0.0]
    with pytest.raises(FormatError, match="O2.csv:3: column 'stamp'"):
        read_odometry_csv(write(tmp_path, "O2.csv", "stamp,v,omega\n1,0.1,0\n0.9,0.2,0\n"))
    with pytest.raises(FormatError, match="column 'omega'.*missing"):
        read_odometry_csv(write(tmp_path, "O3.csv", "stamp,v\n1,0.1\n"))


def test_writers_reject_bad_arrays(tmp_path):
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        write_truth(tmp_path / "T.csv", np.zeros((3, 3)))
    with pytest.raises(ValueError, match="strictly increasing"):
        write_truth(tmp_path / "T.csv", np.array([[1, 0, 0, 0], [1, 0, 0, 0.0]]))
    with pytest.raises(ValueError, match="finite"):
        write_odometry_csv(tmp_path / "O.csv", np.array([[1, np.nan, 0.0]]))
    with pytest.raises(ValueError, match="missing omega"):
        write_odometry_csv(tmp_path / "O.csv", {"stamp": [1.0], "v": [0.0]})


# -- Observations CSV ------------------------------------------------------------------------------------
def test_observations_epochs_unknown_ids_and_missing_values(tmp_path):
    p = write(tmp_path, "obs.csv",
              "stamp,beacon,range,bearing,range_sigma,bearing_sigma\n"
              "0.1,1,2.5,0.3,0.01,\n"
              "0.1,,3.0,,,\n"           # unknown identity, range only
              "0.1,4,,-1.2,,0.002\n"    # bearing only
              "0.2,2.0,1.0,0.0,,\n")    # "2.0" as pandas writes ids: kept as written
    e = read_observations(p)
    assert [x.stamp for x in e] == [0.1, 0.2] and [len(x) for x in e] == [3, 1]
    assert e[0].beacon.tolist() == ["1", "", "4"] and e[1].beacon.tolist() == ["2.0"]
    assert e[0].source == str(p) and e[0].line.tolist() == [2, 3, 4] and e[1].line.tolist() == [5]
    np.testing.assert_array_equal(e[0].range, [2.5, 3.0, np.nan])
    np.testing.assert_array_equal(e[0].bearing, [0.3, np.nan, -1.2])
    np.testing.assert_array_equal(e[0].range_sigma, [0.01, np.nan, np.nan])
    np.testing.assert_array_equal(e[0].bearing_sigma, [np.nan, np.nan, 0.002])


def test_observations_without_sigma_columns(tmp_path):
    e = read_observations(write(tmp_path, "o.csv", "stamp,beacon,range,bearing\n5,0,1,0\n"))
    assert np.isnan(e[0].range_sigma).all() and np.isnan(e[0].bearing_sigma).all()


@pytest.mark.parametrize("row,column,msg", [
    ("1,1,,", None, "neither range nor bearing"),
    ("1,1,0,0.1", "range", "> 0"),
    ("1,1,-2,0.1", "range", "> 0"),
    ("1,1,2,inf", "bearing", "not finite"),
    ("1,1,2,0.1,0,", "range_sigma", "> 0"),
])
def test_observations_errors(tmp_path, row, column, msg):
    p = write(tmp_path, "o.csv", "stamp,beacon,range,bearing,range_sigma,bearing_sigma\n0.5,1,1,0,,\n"
              + row + (",," if row.count(",") == 3 else "") + "\n")
    with pytest.raises(FormatError, match=msg) as ei:
        read_observations(p)
    assert (ei.value.line, ei.value.column) == (3, column)


obs_row = st.tuples(st.integers(-1, 50), st.one_of(st.just(math.nan), st.floats(1e-3, 100)),
                    st.one_of(st.just(math.nan), st.floats(-math.pi, math.pi)),
                    st.one_of(st.just(math.nan), st.floats(1e-6, 1)),
                    st.one_of(st.just(math.nan), st.floats(1e-6, 1))
                    ).filter(lambda r: not (math.isnan(r[1]) and math.isnan(r[2])))


@HS
@given(epochs=st.lists(st.lists(obs_row, min_size=1, max_size=5), max_size=8), t0=st.floats(0, 1e9))
def test_observations_round_trip(tmp_path, epochs, t0):
    src = [Epoch(t0 + k * 0.25, *(np.array(c) for c in zip(*rows))) for k, rows in enumerate(epochs)]
    write_observations(tmp_path / "o.csv", src)
    got = read_observations(tmp_path / "o.csv")
    assert len(got) == len(src)
    for a, b in zip(src, got):
        assert a.stamp == b.stamp
        for f in ("beacon", "range", "bearing", "range_sigma", "bearing_sigma"):
            np.testing.assert_array_equal(getattr(a, f), getattr(b, f))


def test_write_observations_rejects_bad_epochs(tmp_path):
    with pytest.raises(ValueError, match="increasing"):
        write_observations(tmp_path / "o.csv", [Epoch(1.0, [1], [1.0], [0.0]), Epoch(1.0, [2], [1.0], [0.0])])
    with pytest.raises(ValueError, match="neither range nor bearing"):
        write_observations(tmp_path / "o.csv", [Epoch(1.0, [1], [np.nan], [np.nan])])
    with pytest.raises(ValueError, match="differ in length"):
        Epoch(1.0, [1, 2], [1.0], [0.0])
