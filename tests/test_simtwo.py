"""SimTwo packet formats, the reply line, and the UDP bridge on 127.0.0.1 with fake localizers."""
import math
import socket
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.live.simtwo import (
    PacketError,
    PoseReply,
    ReplayClient,
    SimTwoBridge,
    Sweep,
    echo_truth_callback,
    packet_format,
)
from beaconloc.model.sensors import lidar_preset

N = 360


def ranges_fixture(seed=0):
    rng = np.random.default_rng(seed)
    r = np.round(rng.uniform(0.2, 5.5, N), 3)
    r[1::9] = np.nan
    return r


# ------------------------------------------------------------------------------------- formats

def test_thesis_by_hand():
    vals = ["1.5", "-1", "0.25", "-0.98"] + ["2"] * (N - 4)
    pkt = ("lidar\r\n" + ",".join(vals) + ",").encode()  # PrepareLaserSweepPackage's trailing ','
    sw = packet_format("thesis").parse(pkt)
    assert sw.ranges.shape == (N,) and sw.ranges[0] == 1.5 and sw.ranges[2] == 0.25
    assert math.isnan(sw.ranges[1]) and math.isnan(sw.ranges[3])  # -1 and a noisy -1: none
    assert sw.encoders is None and sw.truth is None
    assert packet_format("thesis").parse(pkt.replace(b"\r\n", b"\n")).ranges[4] == 2.0
    enc = packet_format("thesis").encode(Sweep(np.array([1.23456, np.nan] + [3.0] * (N - 2))))
    assert enc.startswith(b"lidar\r\n1.235,-1,3,3,")  # '%.4g'


def test_lines_by_hand_and_configurable_fields():
    pkt = ("S2\r\n" + " ".join(["0.5"] * N) + "\r\n10 -20 30 40\r\n0.5 -0.25 1.5708\r\nEND\r\n").encode()
    sw = packet_format("lines").parse(pkt)
    assert np.all(sw.ranges == 0.5)
    assert sw.encoders.tolist() == [10, -20, 30, 40] and sw.truth == (0.5, -0.25, 1.5708)
    f = packet_format("lines", fields=("header", "ranges", "truth"), n_encoders=None)
    sw = f.parse(("x\n" + " ".join(["1"] * N) + "\n1 2 3").encode())
    assert sw.encoders is None and sw.truth == (1.0, 2.0, 3.0)
    strict = packet_format("lines", strict_header=True, header="scan", trailer="done")
    with pytest.raises(PacketError, match="header"):
        strict.parse(pkt)


def test_binary_by_hand():
    mm = [1500, 0, 65535] + [250] * (N - 3)
    sw = packet_format("binary").parse(b"HA1" + struct.pack(f"<{N}H", *mm))
    assert sw.ranges[0] == 1.5 and math.isnan(sw.ranges[1]) and sw.ranges[2] == 65.535
    scan = sw.to_scan(lidar_preset("simtwo"), 1.0)
    assert math.isnan(scan.normalized_ranges()[2])  # beyond the 6 m range_max: not a return


@pytest.mark.parametrize("name", ["thesis", "lines", "binary"])
def test_encode_parse_roundtrip(name):
    f = packet_format(name)
    r = ranges_fixture()
    sw = Sweep(r, np.array([1.0, 2.0, -3.0, 4.0]), (0.1, -0.2, 3.0))
    back = f.parse(f.encode(sw))
    assert np.array_equal(np.isnan(back.ranges), np.isnan(r))
    tol = {"thesis": 5e-4 * 5.5, "lines": 1e-6, "binary": 5e-4}[name]
    assert np.nanmax(np.abs(back.ranges - r)) <= tol
    if name == "lines":
        assert back.encoders.tolist() == [1, 2, -3, 4] and back.truth == (0.1, -0.2, 3.0)


GOOD_LINES = ("h\n" + " ".join(["1"] * N) + "\n1 2 3 4\n0 0 0\nt\n")


@pytest.mark.parametrize("name, pkt, msg", [
    ("thesis", b"lidar\n" + b",".join([b"1"] * (N - 1)), "359 ranges"),
    ("thesis", b"lidar\n" + b",".join([b"1"] * (N + 1)), "361 ranges"),
    ("thesis", b"laser\n" + b",".join([b"1"] * N), "header"),
    ("thesis", b"lidar", "1 lines"),
    ("thesis", b"", "1 lines"),
    ("thesis", b"lidar\n" + b",".join([b"abc"] * N), "non-numeric"),
    ("thesis", b"lidar\n" + b",".join([b"nan"] * N), "non-numeric"),
    ("thesis", b"lidar\n" + b",".join([b"inf"] * N), "non-numeric"),
    ("thesis", b"lidar\n" + b",".join([b"1_0"] * N), "non-numeric"),
    ("thesis", b"lidar\n" + b",".join([b"1e999"] * N), "out of range"),
    ("thesis", b"lidar\n" + b",".join([b"1e"] * N), "could not convert"),
    ("thesis", b"lidar\n" + b"1,,2" + b",1" * (N - 2), "empty value"),
    ("thesis", b"lidar\n\xff\xfe", "ASCII"),
    ("thesis", b"lidar\n" + b",".join([b"1"] * N) + b"\nextra", "3 lines"),
    ("lines", GOOD_LINES.replace("1 2 3 4", "1 2 3").encode(), "3 encoder"),
    ("lines", GOOD_LINES.replace("0 0 0", "0 0").encode(), "truth needs 3"),
    ("lines", GOOD_LINES.replace("\nt\n", "\n").encode(), "4 lines"),
    ("lines", GOOD_LINES.replace(" ".join(["1"] * N), ",".join(["1"] * N)).encode(), "','"),
    ("lines", GOOD_LINES.replace("1 2 3 4", "").encode(), "encoders: empty"),
    ("binary", b"HA1" + b"\0" * (2 * N - 1), "719 bytes"),
    ("binary", b"HA1" + b"\0" * (2 * N + 2), "722 bytes"),
    ("binary", b"HA1", "0 bytes"),
    ("binary", b"HB1" + b"\0" * (2 * N), "must start"),
    ("binary", b"", "must start"),
])
def test_malformed_packets_raise_packet_error(name, pkt, msg):
    with pytest.raises(PacketError, match=msg):
        packet_format(name).parse(pkt)


def test_format_config_errors():
    with pytest.raises(ValueError, match="unknown SimTwo packet format"):
        packet_format("json")
    with pytest.raises(ValueError, match="ranges"):
        packet_format("lines", fields=("header", "trailer"))
    with pytest.raises(ValueError):
        packet_format("lines", fields=("header", "ranges", "ranges"))
    with pytest.raises(PacketError):
        packet_format("thesis").parse("lidar\n1")  # str, not bytes
    with pytest.raises(ValueError, match="needs encoder"):
        packet_format("lines").encode(Sweep(np.ones(N)))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=1200), st.sampled_from(["thesis", "lines", "binary"]))
def test_fuzz_parse_only_packet_error(data, name):
    f = packet_format(name)
    try:
        sw = f.parse(data)
    except PacketError:
        return
    assert sw.ranges.shape == (N,) and not np.any(sw.ranges <= 0)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.one_of(st.floats(0.001, 65.0), st.just(-1.0), st.just(0.0)), min_size=N, max_size=N),
       st.sampled_from(["thesis", "lines", "binary"]), st.integers(0, 2000), st.integers(0, 255))
def test_fuzz_mutated_packets(vals, name, pos, byte):
    f = packet_format(name, n_encoders=None, fields=("header", "ranges", "trailer")) if name == "lines" \
        else packet_format(name)
    pkt = bytearray(f.encode(Sweep(np.array(vals))))
    back = f.parse(bytes(pkt))
    assert np.array_equal(np.isnan(back.ranges), np.array(vals) <= 0)
    pkt[pos % len(pkt)] = byte
    try:
        sw = f.parse(bytes(pkt))
        assert sw.ranges.shape == (N,)
    except PacketError:
        pass


# ------------------------------------------------------------------------------------- reply line

def test_reply_line():
    line = PoseReply(0.5, -0.25, 1.0, "ok", 4, ("seq=3",)).to_line()
    assert line == b"0.500000 -0.250000 1.000000 ok 4 seq=3\n"
    assert PoseReply.parse(line) == PoseReply(0.5, -0.25, 1.0, "ok", 4, ("seq=3",))
    nf = PoseReply.no_fix(2).to_line()
    assert nf == b"nan nan nan no_fix 2\n"
    back = PoseReply.parse(nf)
    assert back.status == "no_fix" and math.isnan(back.x)
    with pytest.raises(ValueError, match="status"):
        PoseReply(0, 0, 0, "great").to_line()
    with pytest.raises(ValueError, match="finite"):
        PoseReply(math.nan, 0, 0, "ok").to_line()
    for bad in (b"1 2 ok", b"1 2 3 fine", b"a b c ok", b"\xff"):
        with pytest.raises(PacketError):
            PoseReply.parse(bad)


# ------------------------------------------------------------------------------------- bridge

def fake_localize(scan, encoders, truth):
    """Reports what it was given: x = range of ray 0, y = valid rays, theta = truth theta or
    angle_min; n_beacons = number of encoders."""
    r = scan.normalized_ranges()
    x = float(r[0]) if np.isfinite(r[0]) else -1.0
    th = truth[2] if truth is not None else scan.angle_min
    return PoseReply(x, float(np.isfinite(r).sum()), th, "ok" if x > 0 else "ambiguous",
                     0 if encoders is None else int(encoders.size))


@pytest.fixture
def bridge_factory():
    made = []

    def make(fmt, **kw):
        b = SimTwoBridge(kw.pop("cb", fake_localize), fmt=fmt, listen=("127.0.0.1", 0), **kw).start()
        made.append(b)
        return b

    yield make
    for b in made:
        b.close()


@pytest.mark.parametrize("name", ["thesis", "lines", "binary"])
def test_bridge_roundtrip_each_format(bridge_factory, name):
    b = bridge_factory(name)
    f = packet_format(name)
    seen = []
    b.on_pose = lambda scan, rep: seen.append((scan.angle_min, scan.angle_increment, scan.n_rays))
    with ReplayClient(b.address, timeout=2.0) as c:
        for k in range(5):
            r = ranges_fixture(k)
            r[0] = np.nan if k == 2 else r[0]
            rep, rtt = c.request(f.encode(Sweep(r, np.arange(4.0), (0.0, 0.0, 0.1 * k))))
            assert rep is not None and rtt > 0
            valid = int(np.isfinite(r).sum())
            assert rep.y == valid
            if k == 2:
                assert rep.status == "ambiguous" and rep.x == -1.0
            else:
                assert rep.status == "ok" and rep.x == pytest.approx(r[0], abs=3e-3)
            if name == "lines":
                assert rep.theta == pytest.approx(0.1 * k) and rep.n_beacons == 4
            else:
                assert rep.theta == pytest.approx(-math.pi) and rep.n_beacons == 0
    b.stop()  # counters are final once the loop has ended
    assert b.counters.packets == 5 and b.counters.fixes == 5 and b.counters.ambiguous == 1
    assert b.counters.replies == 5 and b.counters.rejected == 0 and len(b.latencies) == 5
    assert seen[0] == (-math.pi, 2 * math.pi / 359, 360)  # SimTwo ray geometry


def malformed(rng, good: bytes) -> bytes:
    """A thesis packet that is malformed for sure: junk, cut to under half, a '#' in the ranges line,
    an extra line, or the header alone."""
    kind = rng.integers(0, 5)
    if kind == 0:
        return b"#" + rng.integers(0, 256, int(rng.integers(0, 800))).astype(np.uint8).tobytes()
    if kind == 1:
        return good[:int(rng.integers(0, len(good) // 2))]
    if kind == 2:
        b = bytearray(good)
        b[int(rng.integers(7, len(b)))] = ord("#")
        return bytes(b)
    if kind == 3:
        return good + b"\n1"
    return b"lidar"


def test_bridge_malformed_interleaved_every_good_answered_every_bad_counted(bridge_factory):
    b = bridge_factory("thesis")
    f = packet_format("thesis")
    rng = np.random.default_rng(1)
    good = [f.encode(Sweep(ranges_fixture(k))) for k in range(4)]
    n_good = n_bad = 0
    with ReplayClient(b.address, timeout=2.0) as c:
        for k in range(100):
            for _ in range(10):
                c.send(malformed(rng, good[k % 4]))
                n_bad += 1
            rep, _ = c.request(good[k % 4])
            assert rep is not None and rep.status == "ok"
            n_good += 1
    b.stop()
    assert b.counters.rejected == n_bad == 1000
    assert b.counters.packets == n_good + n_bad and b.counters.replies == n_good == 100
    assert c.lost == 0 and c.stale == 0
    assert b.last_rejection
    assert "rejected=1000" in b.status_line() and "replies=100" in b.status_line()


def test_bridge_callback_failures_answer_no_fix(bridge_factory):
    calls = []

    def bad(scan, enc, truth):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("solver blew up")
        if len(calls) == 2:
            return (1, 2, 3)  # not a PoseReply
        return PoseReply(math.inf, 0, 0, "ok")  # a fix with a non-finite pose

    b = bridge_factory("binary", cb=bad)
    pkt = packet_format("binary").encode(Sweep(ranges_fixture()))
    with ReplayClient(b.address, timeout=2.0) as c:
        reps = [c.request(pkt)[0] for _ in range(3)]
    b.stop()
    assert all(r.status == "no_fix" for r in reps)
    assert b.counters.callback_errors == 3 and b.counters.no_fix == 3 and b.counters.fixes == 0


def test_bridge_reply_to_and_reject_reply(bridge_factory):
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(2.0)
    b = bridge_factory("lines", cb=echo_truth_callback, reply_to=sink.getsockname(), reply_on_reject=True)
    f = packet_format("lines")
    with ReplayClient(b.address, timeout=0.2) as c:
        c.send(f.encode(Sweep(ranges_fixture(), np.zeros(4), (0.3, -0.4, 0.5))))
        rep = PoseReply.parse(sink.recv(1000))
        assert (rep.x, rep.y, rep.theta, rep.status) == (0.3, -0.4, 0.5, "ok")
        assert rep.extra == (f"rays={int(np.isfinite(ranges_fixture()).sum())}",)
        c.send(b"garbage")
        rej = PoseReply.parse(sink.recv(1000))
        assert rej.status == "no_fix" and rej.extra == ("rejected",)
        assert c.recv_reply(timeout=0.05) is None  # nothing went back to the sender
    sink.close()


def test_bridge_model_mismatch_and_custom_geometry():
    with pytest.raises(ValueError, match="rays"):
        SimTwoBridge(fake_localize, fmt=packet_format("thesis", n_rays=180), listen=("127.0.0.1", 0))
    m = lidar_preset("simtwo").with_(n_rays=180, angle_min=-math.pi / 2, angle_increment=math.pi / 179,
                                     T_base_laser=(0.15, 0.0, 0.0))
    got = []
    with SimTwoBridge(lambda s, e, t: got.append(s) or PoseReply.no_fix(), fmt="binary", model=m,
                      listen=("127.0.0.1", 0)) as b, ReplayClient(b.address, timeout=2.0) as c:
        rep, _ = c.request(b"HA1" + b"\x10\x00" * 180)
        assert rep.status == "no_fix"
        with pytest.raises(PacketError):
            b.fmt.parse(b"HA1" + b"\x10\x00" * 360)
    assert got[0].n_rays == 180 and got[0].angle_min == -math.pi / 2 and got[0].ranges[0] == 0.016
