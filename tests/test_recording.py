"""Recordings: write -> read round trips in every container, topic selection, bad input."""
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from beaconloc.io.recording import (
    LASER_SCAN,
    ODOMETRY,
    RecordingError,
    RecordingWriter,
    open_recording,
)
from beaconloc.model.scan import Scan

F32 = np.float32
N = 6
BASE_STAMP = 1_700_000_000.25  # a unix time: sec does not fit float32, fraction must survive
RAW = np.array([1.0, 0.0, -1.0, np.nan, 65.534, 2.5, np.inf, 0.05, 31.0, 7.125])  # mixed no-return codes
INTENS = np.arange(RAW.size, dtype=float) * 10.5
THETAS = [math.pi, -math.pi + 1e-7, math.pi - 1e-7, 0.0, 2.0, -2.5]  # near +-pi and ordinary


def make_scan(k):
    return Scan(stamp=BASE_STAMP + 0.1 * k, ranges=RAW * (1 + 0.01 * k) if k else RAW,
                angle_min=-2.356, angle_increment=0.00436, range_min=0.1, range_max=30.0,
                time_increment=1.7e-5, scan_time=0.1, intensities=INTENS, frame_id="laser_frame")


def write_all(path, storage):
    with RecordingWriter(path, storage) as w:
        for k in range(N):
            s = BASE_STAMP + 0.1 * k
            w.write_scan("/scan", make_scan(k))
            w.write_odometry("/odom", s + 0.01, (0.5 * k, -0.25 * k, THETAS[k]), 0.2 * k, -0.3,
                             cov_pose=np.array([[1e-4, 2e-5, 0], [2e-5, 3e-4, 1e-6], [0, 1e-6, 5e-3]]) * (k + 1))
            w.write_ground_truth("/ground_truth", s, 1.0 + k, 2.0, THETAS[-1 - k])
    return path


@pytest.fixture(scope="session")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    out = {"mcap": write_all(d / "run_mcap", "mcap"),
            "sqlite3": write_all(d / "run_sqlite", "sqlite3"),
            "ros1": write_all(d / "run.bag", "ros1")}
    (out["mcap_file"],) = sorted(out["mcap"].glob("*.mcap"))  # the bare storage file inside the folder
    return out


@pytest.fixture(params=["mcap", "mcap_file", "sqlite3", "ros1"])
def rec(request, bags):
    p = bags[request.param]
    assert p.exists(), f"expected container {p}"
    with open_recording(p) as r:
        yield r


def test_topics(rec):
    assert rec.topics() == {"/scan": LASER_SCAN, "/odom": ODOMETRY, "/ground_truth": ODOMETRY}
    assert rec.message_count("/scan") == N


def test_scan_round_trip_every_field(rec):
    scans = list(rec.scans())  # the one LaserScan topic is found without naming it
    assert len(scans) == N
    for k, s in enumerate(scans):
        src = make_scan(k)
        # stamp: integer sec + nanosec; float64 resolution at 1.7e9 s is 2.4e-7 s
        assert s.stamp == pytest.approx(src.stamp, abs=5e-7)
        assert s.frame_id == "laser_frame"
        # message fields are float32
        assert s.angle_min == float(F32(src.angle_min))
        assert s.angle_increment == float(F32(src.angle_increment))
        assert s.range_min == float(F32(0.1)) and s.range_max == float(F32(30.0))
        assert s.time_increment == float(F32(1.7e-5)) and s.scan_time == float(F32(0.1))
        # every no-return encoding (0, -1, NaN, Hokuyo 65.534, inf, < range_min, > range_max) -> +inf
        want = src.normalized_ranges()
        miss = np.isnan(want)
        assert miss.sum() == 7
        assert np.all(np.isposinf(s.ranges[miss]))
        np.testing.assert_array_equal(s.ranges[~miss], want[~miss].astype(F32).astype(float))
        nr = s.normalized_ranges()
        np.testing.assert_array_equal(np.isnan(nr), miss)
        np.testing.assert_allclose(nr[~miss], want[~miss], rtol=1e-7)
        np.testing.assert_array_equal(s.intensities, INTENS.astype(F32))
        np.testing.assert_allclose(s.angles()[-1], src.angles()[-1], atol=1e-5)


def test_scan_arrays_batch_matches_scans(rec):
    b = rec.scan_arrays()
    scans = list(rec.scans())
    assert b["ranges"].shape == (N, RAW.size) and b["intensities"].shape == (N, RAW.size)
    np.testing.assert_array_equal(b["stamp"], [s.stamp for s in scans])
    np.testing.assert_array_equal(b["ranges"], np.stack([s.ranges for s in scans]))
    assert b["angle_increment"] == scans[0].angle_increment and b["frame_id"] == "laser_frame"


def test_scan_arrays_rejects_changing_geometry(tmp_path):
    p = tmp_path / "b"
    with RecordingWriter(p) as w:
        w.write_scan("/scan", make_scan(0))
        w.write_scan("/scan", Scan(stamp=BASE_STAMP + 1, ranges=[1.0, 2.0], angle_min=0, angle_increment=0.1,
                                   range_min=0.1, range_max=5))
    with open_recording(p) as r:
        with pytest.raises(RecordingError, match="changes the scan geometry"):
            r.scan_arrays()
        assert len(list(r.scans())) == 2


def test_stamps_increase_by_exactly_the_written_step(rec):
    stamps = np.array([s.stamp for s in rec.scans("/scan")])
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=5e-7)
    assert math.floor(stamps[0]) == 1_700_000_000


def test_odometry_round_trip(rec):
    odom, cov = rec.odometry(with_covariance=True)  # /ground_truth (frame map) is not odometry
    assert odom.shape == (N, 6) and cov.shape == (N, 3, 3)
    for k in range(N):
        assert odom[k, 0] == pytest.approx(BASE_STAMP + 0.1 * k + 0.01, abs=5e-7)
        assert odom[k, 1] == pytest.approx(0.5 * k, abs=1e-12)
        assert odom[k, 2] == pytest.approx(-0.25 * k, abs=1e-12)
        # heading compared on the circle: pi and -pi are the same heading
        d = math.remainder(odom[k, 3] - THETAS[k], 2 * math.pi)
        assert abs(d) < 1e-9
        assert -math.pi <= odom[k, 3] <= math.pi
        assert odom[k, 4] == pytest.approx(0.2 * k) and odom[k, 5] == pytest.approx(-0.3)
        np.testing.assert_allclose(cov[k], np.array([[1e-4, 2e-5, 0], [2e-5, 3e-4, 1e-6],
                                                     [0, 1e-6, 5e-3]]) * (k + 1), rtol=1e-12)
    # near +pi the reader must not jump to the other side by more than the written offset
    assert odom[2, 3] == pytest.approx(math.pi - 1e-7, abs=1e-9)
    assert odom[1, 3] == pytest.approx(-math.pi + 1e-7, abs=1e-9)


def test_ground_truth_round_trip(rec):
    gt = rec.ground_truth()
    assert gt.shape == (N, 4)
    np.testing.assert_allclose(gt[:, 1], 1.0 + np.arange(N))
    np.testing.assert_allclose(gt[:, 2], 2.0)
    for k in range(N):
        assert abs(math.remainder(gt[k, 3] - THETAS[-1 - k], 2 * math.pi)) < 1e-9
    np.testing.assert_array_equal(gt, rec.ground_truth("/ground_truth"))


def test_ros1_header_seq_counts_per_topic(bags):
    from rosbags.highlevel import AnyReader

    with AnyReader([bags["ros1"]]) as r:
        seqs = {}
        for conn, _t, raw in r.messages():
            msg = r.deserialize(raw, conn.msgtype)
            seqs.setdefault(conn.topic, []).append(msg.header.seq)
    assert seqs == {t: list(range(N)) for t in ("/scan", "/odom", "/ground_truth")}


def test_laserscan_angle_max_and_log_time(bags):
    from rosbags.highlevel import AnyReader

    with AnyReader([bags["mcap"]]) as r:
        conns = [c for c in r.connections if c.topic == "/scan"]
        for k, (conn, t_ns, raw) in enumerate(r.messages(connections=conns)):
            m = r.deserialize(raw, conn.msgtype)
            assert m.angle_max == pytest.approx(-2.356 + 0.00436 * (RAW.size - 1), abs=1e-6)
            assert t_ns == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            assert m.ranges.dtype == np.float32


# -- topic selection --------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def two_scans(tmp_path_factory):
    p = tmp_path_factory.mktemp("two") / "bag"
    with RecordingWriter(p) as w:
        w.write_scan("/front/scan", make_scan(0))
        w.write_scan("/rear/scan", make_scan(1))
        w.write_odometry("/odom", 1.0, (0, 0, 0))
    return p


def test_several_scan_topics_need_a_choice(two_scans):
    with open_recording(two_scans) as r:
        with pytest.raises(RecordingError, match=r"several sensor_msgs/LaserScan topics.*/front/scan, /rear/scan"):
            r.scans()  # raised at the call, before iterating
        (s,) = list(r.scans("/rear/scan"))
        assert s.stamp == pytest.approx(make_scan(1).stamp, abs=5e-7)
        with pytest.raises(RecordingError, match=r"no topic '/scan'.*topics: /front/scan"):
            next(r.scans("/scan"))
        with pytest.raises(RecordingError, match=r"'/odom'.*is nav_msgs/msg/Odometry, expected sensor_msgs"):
            next(r.scans("/odom"))
        with pytest.raises(RecordingError, match=r"no .*Odometry.*PoseStamped.* topic in frame 'map'"):
            r.ground_truth()


def test_no_scan_topic(tmp_path):
    p = tmp_path / "odom_only"
    with RecordingWriter(p) as w:
        w.write_odometry("/odom", 1.0, (0, 0, 0))
    with open_recording(p) as r:
        with pytest.raises(RecordingError, match=r"no sensor_msgs/LaserScan topic in .*odom_only; topics: /odom"):
            list(r.scans())
        assert r.odometry().shape == (1, 6)


def test_two_odometry_topics_outside_map_need_a_choice(tmp_path):
    p = tmp_path / "b"
    with RecordingWriter(p) as w:
        w.write_odometry("/wheel", 1.0, (0, 0, 0))
        w.write_odometry("/visual", 1.0, (0, 0, 0))
    with open_recording(p) as r, pytest.raises(RecordingError, match="several.*/visual, /wheel"):
        r.odometry()


# -- bad input: reading ---------------------------------------------------------------------------
def test_missing_path(tmp_path):
    with pytest.raises(RecordingError, match="no such file or folder"):
        open_recording(tmp_path / "nope.mcap")


def test_folder_without_metadata(tmp_path):
    with pytest.raises(RecordingError, match="not a ROS 2 bag folder"):
        open_recording(tmp_path)


def test_unknown_suffix(tmp_path):
    p = tmp_path / "scan.csv"
    p.write_text("stamp\n")
    with pytest.raises(RecordingError, match="not a recording"):
        open_recording(p)


@pytest.mark.parametrize("name", ["junk.mcap", "junk.bag", "junk.db3"])
def test_garbage_files(tmp_path, name):
    p = tmp_path / name
    p.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(RecordingError, match="cannot open recording"):
        open_recording(p)


@pytest.mark.parametrize("which", ["mcap_file", "ros1"])
def test_truncated_recording(tmp_path, bags, which):
    src = bags[which]
    data = src.read_bytes()
    p = tmp_path / src.name
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError):
        with open_recording(p) as r:
            list(r.scans())


def test_corrupt_message_bytes(tmp_path):
    """A recording whose scan payloads are damaged: a clear error, never a crash or a garbage scan."""
    p = tmp_path / "b"
    with RecordingWriter(p) as w:
        w.write_scan("/scan", make_scan(0))
    from rosbags.rosbag2 import StoragePlugin, Writer

    q = tmp_path / "damaged"
    with open_recording(p) as r:
        conn0 = r._reader.connections[0]
        with Writer(q, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP) as w:
            c = w.add_connection("/scan", LASER_SCAN, msgdef=conn0.msgdef.data, rihs01=conn0.digest)
            w.write(c, 1, b"\x00\x01\x00\x00" + b"\xff" * 13)  # header claims a huge string
    with open_recording(q) as r, pytest.raises(RecordingError, match="cannot read topic '/scan'"):
        list(r.scans())


# -- bad input: writing ---------------------------------------------------------------------------
def test_writer_refuses_existing_path(bags):
    with pytest.raises(RecordingError, match="exists already"):
        RecordingWriter(bags["mcap"])


def test_writer_unknown_storage(tmp_path):
    with pytest.raises(RecordingError, match="unknown storage 'hdf5'"):
        RecordingWriter(tmp_path / "x", storage="hdf5")


@pytest.mark.parametrize("stamp", [math.nan, math.inf, -0.5, 2.0**33])
def test_writer_rejects_bad_stamps(tmp_path, stamp):
    with RecordingWriter(tmp_path / "b") as w:
        with pytest.raises(RecordingError, match="stamp"):
            w.write_odometry("/odom", stamp, (0, 0, 0))
        with pytest.raises(RecordingError, match="stamp"):
            w.write_scan("/scan", Scan(stamp=stamp, ranges=[1.0], angle_min=0, angle_increment=0.1,
                                       range_min=0.1, range_max=5))


def test_writer_rejects_bad_values(tmp_path):
    with RecordingWriter(tmp_path / "b") as w:
        with pytest.raises(RecordingError, match="3x3"):
            w.write_odometry("/odom", 1.0, (0, 0, 0), cov_pose=np.eye(2))
        with pytest.raises(RecordingError, match="finite"):
            w.write_odometry("/odom", 1.0, (0, 0, 0), cov_pose=np.full((3, 3), np.nan))
        with pytest.raises(RecordingError, match="theta must be finite"):
            w.write_ground_truth("/gt", 1.0, 0, 0, math.nan)
        with pytest.raises(RecordingError, match=r"\(x, y, theta\)"):
            w.write_odometry("/odom", 1.0, (0, 0))
        w.write_odometry("/odom", 1.0, (0, 0, 0))
        with pytest.raises(RecordingError, match="already carries nav_msgs/msg/Odometry"):
            w.write_scan("/odom", make_scan(0))
        with pytest.raises(RecordingError, match=r"\(M, 6\)"):
            w.write_odometry_array("/odom", np.zeros((3, 5)))


def test_writer_must_be_open(tmp_path):
    w = RecordingWriter(tmp_path / "b")
    with pytest.raises(RecordingError, match="not open"):
        w.write_odometry("/odom", 1.0, (0, 0, 0))


def test_error_inside_with_keeps_what_was_written(tmp_path):
    p = tmp_path / "b"
    with pytest.raises(ZeroDivisionError):
        with RecordingWriter(p) as w:
            w.write_odometry("/odom", 1.0, (1, 2, 3))
            1 / 0
    with open_recording(p) as r:
        np.testing.assert_allclose(r.odometry()[0, 1:3], [1, 2])


def test_batch_writers_match_single(tmp_path):
    odom = np.column_stack([np.arange(5) * 0.1 + 3, np.arange(5), -np.arange(5), np.linspace(-3, 3, 5),
                            np.ones(5), np.zeros(5)])
    truth = odom[:, :4]
    p = tmp_path / "b.bag"
    with RecordingWriter(p, "ros1") as w:
        w.write_odometry_array("/odom", odom)
        w.write_ground_truth_array("/ground_truth", truth)
    with open_recording(p) as r:
        np.testing.assert_allclose(r.odometry(), odom, atol=1e-9)
        np.testing.assert_allclose(r.ground_truth(), truth, atol=1e-9)


# -- arbitrary ranges --------------------------------------------------------------------------------
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(ranges=st.lists(st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32),
                                 st.sampled_from([0.0, -1.0, 65.533, 65.535])), min_size=0, max_size=40),
       stamp=st.floats(0, 2.0**31 - 2, allow_nan=False))
def test_arbitrary_ranges_round_trip(tmp_path_factory, ranges, stamp):
    p = tmp_path_factory.mktemp("h") / "b.bag"
    src = Scan(stamp=stamp, ranges=ranges, angle_min=-1.0, angle_increment=0.01, range_min=0.05, range_max=40.0)
    with RecordingWriter(p, "ros1") as w:
        w.write_scan("/scan", src)
    with open_recording(p) as r:
        (s,) = list(r.scans())
    want = src.normalized_ranges()
    got = s.normalized_ranges()
    assert s.n_rays == len(ranges)
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    ok = ~np.isnan(want)
    np.testing.assert_array_equal(got[ok], want[ok].astype(F32))
    assert np.all(np.isposinf(s.ranges[~ok]))
    assert abs(s.stamp - stamp) <= 1e-9 * max(1.0, stamp) + 1e-9
    shutil.rmtree(p.parent, ignore_errors=True)


# -- real data: a Hokuyo recording of Eurobot beacons (read from the shared folder, never copied) -------
def _skoltech_file():
    """shared/data beside (or above) the repository: the CI clone has its own copy of shared/ beside it."""
    root = Path(__file__).resolve().parent.parent
    for anc in [root, *root.parents]:
        f = anc / "shared" / "data" / "skoltech-eurobot-2018" / "laser_scans1.npy"
        if f.is_file():
            return f
    return root.parent / "shared" / "data" / "skoltech-eurobot-2018" / "laser_scans1.npy"


SKOLTECH = _skoltech_file()


@pytest.mark.skipif(not SKOLTECH.is_file(), reason=f"real-data fixture {SKOLTECH} not present")
@pytest.mark.parametrize("storage,name", [("mcap", "bag"), ("ros1", "scans.bag")])
def test_real_hokuyo_scans_round_trip(tmp_path, storage, name):
    raw = np.load(SKOLTECH)[:20]  # (scans, 1081 beams, [range mm, intensity])
    n_beams = raw.shape[1]
    with RecordingWriter(tmp_path / name, storage) as w:
        for k in range(raw.shape[0]):
            w.write_scan("/scan", Scan(stamp=100.0 + 0.05 * k, ranges=raw[k, :, 0] / 1000.0,
                                       angle_min=math.radians(-135), angle_increment=math.radians(0.25),
                                       range_min=0.02, range_max=30.0, time_increment=2.5e-2 / 1440,
                                       scan_time=0.025, intensities=raw[k, :, 1], frame_id="laser"))
    with open_recording(tmp_path / name) as r:
        b = r.scan_arrays()
    assert b["ranges"].shape == (20, n_beams)
    no_return = raw[:20, :, 0] >= 65532.5  # Hokuyo error code 65533 mm (stored as 65532.997)
    assert no_return.any() and (~no_return).any()
    np.testing.assert_array_equal(np.isposinf(b["ranges"]), no_return)
    np.testing.assert_allclose(b["ranges"][~no_return], raw[:20, :, 0][~no_return] / 1000.0, rtol=1e-7)
    np.testing.assert_array_equal(b["intensities"], raw[:20, :, 1].astype(np.float32))
    assert b["angle_min"] + b["angle_increment"] * 540 == pytest.approx(0.0, abs=1e-5)  # beam 540 along +x
