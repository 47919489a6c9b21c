"""YDLIDAR X4 protocol, parser, scan conversion and driver (pty and loop:// ports, no hardware)."""
import math
import os
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from beaconloc.live import x4
from beaconloc.live.x4 import (
    DeviceInfo,
    Health,
    ReplyScanner,
    X4Driver,
    X4Emulator,
    X4Error,
    X4Parser,
    X4Revolution,
    decode_packet,
    encode_packet,
    revolution_points,
    revolution_to_scan,
    synth_stream,
)
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import lidar_preset

try:
    import serial  # pyserial: the `serial` extra; only the port tests need it
except ImportError:  # pragma: no cover
    serial = None
needs_serial = pytest.mark.skipif(serial is None, reason="pyserial not installed")


def corr_deg(d):
    """The vendor's correction, restated: atan(21.8 (155.3 - d) / (155.3 d)) in degrees."""
    return math.degrees(math.atan(21.8 * (155.3 - d) / (155.3 * d)))


# ------------------------------------------------------------------------------------- fields

def test_angle_words_by_hand():
    assert x4.angle_to_word(90.0) == (90 * 64 << 1) | 1 == 11521
    assert x4.word_to_angle(11521) == 90.0
    assert x4.angle_to_word(360.0) == 1 and x4.angle_to_word(-1.0) == (359 * 64 << 1) | 1
    assert x4.word_to_angle(x4.angle_to_word(123.015625)) == 123.015625  # 1/64 deg steps
    with pytest.raises(ValueError):
        x4.angle_to_word(float("nan"))


def test_hand_built_packet_every_field():
    fsa, lsa = (10 * 64 << 1) | 1, (11 * 64 << 1) | 1       # 0x0501, 0x0581
    samples = [4000, 0, 2000]                                 # 1000 mm, none, 500 mm
    cs = 0x55AA ^ fsa ^ lsa ^ (3 << 8 | 0) ^ 4000 ^ 0 ^ 2000
    wire = bytes([0xAA, 0x55, 0x00, 0x03]) + struct.pack("<HHH", fsa, lsa, cs) + struct.pack("<3H", *samples)
    assert encode_packet(10.0, 11.0, [1000.0, 0.0, 500.0]) == wire
    p = decode_packet(wire)
    assert (p.ct, p.lsn, p.fsa, p.lsa, p.cs) == (0, 3, fsa, lsa, cs)
    assert not p.is_zero and p.start_deg == 10.0 and p.end_deg == 11.0
    assert p.distances_mm.tolist() == [1000.0, 0.0, 500.0]
    assert p.angles_deg(corrected=False).tolist() == [10.0, 10.5, 11.0]
    want = [10.0 + corr_deg(1000.0), 10.5, 11.0 + corr_deg(500.0)]
    np.testing.assert_allclose(p.angles_deg(), np.mod(want, 360.0), atol=1e-12)
    assert corr_deg(1000.0) == pytest.approx(-6.762, abs=1e-3)  # sign and size sanity


def test_angle_wraps_modulo_360_and_single_sample():
    p = decode_packet(encode_packet(359.0, 1.0, [0.0] * 5))
    assert p.angles_deg().tolist() == [359.0, 359.5, 0.0, 0.5, 1.0]
    z = decode_packet(encode_packet(42.5, 42.5, [155.3], zero=True, ct_high=5))
    assert z.is_zero and z.lsn == 1 and z.ct == (5 << 1) | 1
    # 155.3 mm is sent as 621/4 = 155.25 mm: a tiny positive correction (0 at exactly 155.3)
    assert z.distances_mm[0] == 155.25
    assert z.angles_deg()[0] == pytest.approx(42.5 + corr_deg(155.25), abs=1e-12)
    assert 0 < corr_deg(155.25) < 0.01
    # correction applied then wrapped: 0.1 deg + (about -6.8 deg) lands just below 360
    w = decode_packet(encode_packet(0.125, 0.125, [1000.0]))
    assert w.angles_deg()[0] == pytest.approx(360.0 + 0.125 + corr_deg(1000.0))


@pytest.mark.parametrize("mutate, msg", [
    (lambda b: b[:-1], "needs"),
    (lambda b: b + b"\0\0", "needs"),
    (lambda b: b[:10] + bytes([b[10] ^ 1]) + b[11:], "checksum"),
    (lambda b: b"\xab" + b[1:], "AA 55"),
    (lambda b: b[:3] + b"\0" + b[4:], "LSN = 0"),
])
def test_decode_packet_rejects(mutate, msg):
    good = encode_packet(5.0, 7.0, [100.0, 200.0])
    with pytest.raises(X4Error, match=msg):
        decode_packet(mutate(good))


def test_encode_rejects_bad_input():
    for bad in ([], [float("nan")], [-1.0], [20000.0], [1.0] * 256):
        with pytest.raises(ValueError):
            encode_packet(0.0, 1.0, bad)


# ------------------------------------------------------------------------------------- parser

def no_aa(a):
    """Distances (mm) whose 1/4-mm words contain no 0xAA byte (so no false sync inside samples)."""
    s = np.round(np.asarray(a) * 4).astype(np.int64)
    s = np.where((s & 0xFF) == 0xAA, s + 1, s)
    s = np.where(((s >> 8) & 0xFF) == 0xAA, s + 256, s)
    return s / 4.0


def dist_fn(a):
    return no_aa(800.0 + 600.0 * np.abs(np.sin(np.radians(2.0 * a))))


def feed_all(parser, data, chunk=None):
    revs = []
    if chunk is None:
        return parser.feed(data)
    for i in range(0, len(data), chunk):
        revs += parser.feed(data[i:i + chunk])
    return revs


def test_clean_stream_decodes_every_packet():
    stream, packets = synth_stream(4, distance_fn=dist_fn)
    p = X4Parser()
    revs = p.feed(stream, stamp=1.0)
    assert len(revs) == 4 and p.counters.good_packets == len(packets)
    assert p.counters.bad_packets == 0 and p.counters.garbage_bytes == 0
    n = sum(r.n_samples for r in revs)
    assert abs(n - 4 * 5000 / 7) <= 4  # ~714 samples a revolution at 5 kHz / 7 Hz
    for r in revs:
        assert r.dropped_packets == 0 and r.stamp == 1.0
        assert np.all((r.angle_deg >= 0) & (r.angle_deg < 360))
        # raw angles step ~0.504 deg clockwise (1/64 deg quantisation of FSA/LSA)
        steps = np.diff(r.angle_raw_deg)
        assert np.all(np.abs(steps - 360 * 7 / 5000) < 0.02)
    # the revolution equals its packets decoded one by one
    first = [decode_packet(b) for b in packets[:1 + math.ceil(713 / 40)]]
    assert first[0].is_zero
    d = np.concatenate([q.distances_mm for q in first])[:revs[0].n_samples]
    a = np.concatenate([q.angles_deg() for q in first])[:revs[0].n_samples]
    np.testing.assert_array_equal(revs[0].distance_mm, d)
    np.testing.assert_allclose(revs[0].angle_deg, a, atol=1e-9)


def test_byte_by_byte_equals_one_feed():
    stream, _ = synth_stream(2, distance_fn=dist_fn)
    a, b = X4Parser(), X4Parser()
    ra = a.feed(stream)
    rb = feed_all(b, stream, chunk=1)
    assert len(ra) == len(rb) == 2
    for u, v in zip(ra, rb):
        np.testing.assert_array_equal(u.distance_mm, v.distance_mm)
        np.testing.assert_array_equal(u.angle_deg, v.angle_deg)
    assert a.counters == b.counters


def corrupt_stream(packets, rng, n_flip, n_trunc, n_garbage):
    """Flip one sample byte in n_flip packets, truncate n_trunc packets, insert garbage (no 0xAA)
    after n_garbage packets.  Returns (stream, indices of intact packets, garbage byte count)."""
    idx = rng.permutation(np.arange(1, len(packets) - 1))
    flip, trunc = set(idx[:n_flip].tolist()), set(idx[n_flip:n_flip + n_trunc].tolist())
    garb = set(rng.choice(len(packets), n_garbage, replace=False).tolist())
    out, intact, n_garb = [], [], 0
    for i, pk in enumerate(packets):
        b = bytearray(pk)
        if i in flip:
            k = 10 + int(rng.integers(0, len(b) - 10))
            m = 0x01 if (b[k] ^ 0x01) != 0xAA else 0x02
            b[k] ^= m
        elif i in trunc:
            b = b[:int(rng.integers(4, len(b)))]
        else:
            intact.append(i)
        out.append(bytes(b))
        if i in garb:
            g = rng.integers(0, 256, int(rng.integers(1, 60))).astype(np.uint8)
            g[g == 0xAA] = 0xAB
            out.append(g.tobytes())
            n_garb += g.size
    return b"".join(out), intact, n_garb


@pytest.mark.parametrize("chunk", [None, 7, 1000])
def test_corrupted_stream_every_good_packet_decoded_every_bad_counted(chunk):
    rng = np.random.default_rng(7)
    _, packets = synth_stream(6, distance_fn=dist_fn)
    stream, intact, n_garb = corrupt_stream(packets, rng, n_flip=9, n_trunc=5, n_garbage=20)
    p = X4Parser()
    revs = feed_all(p, stream, chunk)
    c = p.counters
    assert c.good_packets == len(intact)
    assert c.bad_packets == 9 + 5  # one rejection per damaged packet
    good_bytes = sum(len(packets[i]) for i in intact)
    assert c.garbage_bytes + good_bytes + p.buffered_bytes == len(stream)  # every byte accounted for
    assert c.garbage_bytes >= n_garb
    # the revolutions hold exactly what the intact packets alone give
    ref = X4Parser().feed(b"".join(packets[i] for i in intact))
    assert len(revs) == len(ref)
    for u, v in zip(revs, ref):
        np.testing.assert_array_equal(u.distance_mm, v.distance_mm)
        np.testing.assert_array_equal(u.angle_deg, v.angle_deg)
    assert sum(r.dropped_packets for r in revs) <= 14 and any(r.dropped_packets for r in revs)


@needs_serial
def test_loop_url_roundtrip_with_corruption():
    rng = np.random.default_rng(3)
    _, packets = synth_stream(2, distance_fn=dist_fn)
    stream, intact, _ = corrupt_stream(packets, rng, n_flip=3, n_trunc=2, n_garbage=5)
    port = serial.serial_for_url("loop://", timeout=0.01)
    p = X4Parser()
    revs = []
    for i in range(0, len(stream), 512):
        port.write(stream[i:i + 512])
        revs += p.feed(port.read(port.in_waiting))
    port.close()
    assert p.counters.good_packets == len(intact) and p.counters.bad_packets == 5
    assert len(revs) == len(X4Parser().feed(b"".join(packets[i] for i in intact)))


def test_lsn_larger_than_packet_does_not_swallow_next_packets():
    a = bytearray(encode_packet(1.0, 2.0, [300.0, 400.0]))
    a[3] = 200  # claims 200 samples: would cover everything after it
    rest = b"".join(encode_packet(3.0 + i, 3.5 + i, [500.0] * 4) for i in range(20))
    zero = encode_packet(0.0, 0.0, [100.0], zero=True)
    p = X4Parser()
    p.feed(zero + bytes(a) + rest + zero)
    assert p.counters.good_packets == 22 and p.counters.bad_packets == 1


def test_zero_packet_with_lsn_not_1_is_bad_header():
    bad = bytearray(encode_packet(0.0, 1.0, [100.0, 200.0]))
    bad[2] |= 1
    p = X4Parser()
    p.feed(bytes(bad))
    assert p.counters.bad_header == 1 and p.counters.good_packets == 0


def test_packets_before_first_zero_and_overflow_are_counted():
    body = encode_packet(1.0, 5.0, [300.0] * 40)
    p = X4Parser(max_revolution_samples=100)
    assert p.feed(body * 3) == []
    assert p.counters.packets_before_first_zero == 3
    zero = encode_packet(0.0, 0.0, [100.0], zero=True)
    assert p.feed(zero + body * 3 + zero) == []  # 121 samples > 100: dropped
    assert p.counters.overflowed_revolutions == 1 and p.pending_samples <= 100


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=3000), st.integers(1, 700))
def test_fuzz_random_bytes_bounded(data, chunk):
    p = X4Parser(max_revolution_samples=2000)
    for i in range(0, len(data), chunk):
        for r in p.feed(data[i:i + chunk]):
            assert r.n_samples <= 2000 and np.all((r.angle_deg >= 0) & (r.angle_deg < 360))
        assert p.buffered_bytes <= x4.MAX_PACKET_LEN and p.pending_samples <= 2000
    c = p.counters
    assert c.garbage_bytes + p.buffered_bytes <= len(data)


_CLEAN, _ = synth_stream(2, distance_fn=dist_fn)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.integers(0, len(_CLEAN) - 1), st.integers(0, 255),
                          st.sampled_from(["set", "del", "ins"])), max_size=30),
       st.integers(1, 900))
def test_fuzz_mutated_streams(edits, chunk):
    b = bytearray(_CLEAN)
    for pos, val, op in edits:
        pos = min(pos, len(b) - 1)
        if op == "set":
            b[pos] = val
        elif op == "del":
            del b[pos]
        else:
            b.insert(pos, val)
    p = X4Parser()
    n = 0
    for i in range(0, len(b), chunk):
        for r in p.feed(bytes(b[i:i + chunk])):
            n += 1
            assert np.all(np.isfinite(r.angle_deg)) and np.all(r.distance_mm >= 0)
        assert p.buffered_bytes <= x4.MAX_PACKET_LEN
    if not edits:
        assert n == 2 and p.counters.bad_packets == 0


# ------------------------------------------------------------------------------------- scan

def make_rev(angle_deg, dist_mm):
    a = np.asarray(angle_deg, float)
    return X4Revolution(a, a.copy(), np.asarray(dist_mm, float), 5.0, 5.0 + 1 / 7.0, 1)


def test_revolution_points_counter_clockwise():
    phi, r = revolution_points(make_rev([0.0, 90.0, 180.0, 270.0], [1000, 0, 2000, 3000]))
    np.testing.assert_allclose(phi, [0.0, -math.pi / 2, -math.pi, math.pi / 2], atol=1e-12)
    assert r[0] == 1.0 and math.isinf(r[1]) and r[2] == 2.0 and r[3] == 3.0
    phi, _ = revolution_points(make_rev([0.0], [1000]), angle_offset=math.pi)  # the 180 deg flip
    assert phi[0] == pytest.approx(-math.pi)


def test_revolution_to_scan_grid_exact_and_gap():
    k = np.arange(720)
    d = 500.0 + k  # distinct ranges
    rev = make_rev(0.5 * k, d)
    scan = revolution_to_scan(rev)
    m = lidar_preset("ydlidar-x4")
    assert isinstance(scan, Scan) and scan.n_rays == m.n_rays == 720
    assert scan.angle_min == m.angle_min and scan.angle_increment == m.angle_increment
    # raw clockwise a_k -> ccw -a_k -> ray index (360 - k) mod 720
    np.testing.assert_allclose(scan.ranges[(360 - k) % 720], d / 1000.0)
    assert scan.stamp == 5.0 and scan.scan_time == pytest.approx(1 / 7.0)
    # a hole of 40 samples (a dropped packet) -> no return away from its edges
    keep = (k < 100) | (k >= 140)
    s2 = revolution_to_scan(make_rev(0.5 * k[keep], d[keep]))
    gap_rays = (360 - np.arange(101, 139)) % 720
    assert np.all(np.isinf(s2.ranges[gap_rays]))
    assert np.isnan(s2.normalized_ranges()[gap_rays]).all()


def test_revolution_to_scan_no_return_and_range_limits():
    rev = make_rev([10.0, 10.5, 11.0], [0.0, 50.0, 2000.0])
    # no_return_mm = 155.3: zero correction, so the no-return sample stays at its raw 10 deg
    s = revolution_to_scan(rev, stamp=9.0, no_return_mm=155.3)
    i10 = int(round((math.radians(-10.0) - s.angle_min) / s.angle_increment))
    assert math.isinf(s.ranges[i10])             # 0 mm -> no return
    nr = s.normalized_ranges()
    assert math.isnan(nr[i10 - 1])               # 0.05 m < range_min 0.12 -> not a return
    assert nr[i10 - 2] == 2.0 and s.stamp == 9.0
    # rays one increment beyond the fan's ends take the end samples (max_gap = 1 ray): 2.0 and none
    assert s.ranges[i10 - 3] == 2.0 and math.isinf(s.ranges[i10 + 1])
    assert np.isfinite(s.ranges).sum() == 3
    tight = revolution_to_scan(rev, max_gap=0.4, no_return_mm=155.3)
    assert np.isfinite(tight.ranges).sum() == 2 and math.isinf(tight.ranges[i10 - 3])
    # default: the no-return is placed like a 10 m return (raw 10 + corr(10 m) ~ 2.1 deg clockwise),
    # so ray -10 deg now takes the neighbouring 10.5 deg sample
    assert corr_deg(10000.0) == pytest.approx(-7.868, abs=0.001)
    d = revolution_to_scan(rev)
    assert d.ranges[i10] == 0.05 and np.isfinite(d.ranges).sum() == 4
    with pytest.raises(ValueError, match="no_return_mm"):
        revolution_to_scan(rev, no_return_mm=0.0)


def test_end_to_end_stream_to_scan_geometry():
    """A wall-free scene: a constant 1 m circle; after correction + ccw conversion every ray ~1 m."""
    stream, _ = synth_stream(1, distance_fn=lambda a: np.full_like(a, 1000.0))
    rev = X4Parser().feed(stream)[0]
    s = revolution_to_scan(rev)
    assert np.all(s.ranges == 1.0)


def test_end_to_end_object_lands_where_the_conventions_put_it():
    """An object seen at raw (clockwise, uncorrected) 325..335 deg, 1500 mm: the correction moves it
    by corr(1500) (about -7.2 deg) and the ccw conversion puts it at 360 - a, i.e. 32.2..42.2 deg."""
    stream, _ = synth_stream(1, distance_fn=lambda a: np.where((a >= 325) & (a <= 335), 1500.0, 0.0))
    s = revolution_to_scan(X4Parser().feed(stream)[0])
    hit = np.degrees(s.angles()[np.isfinite(s.ranges)])
    want_lo, want_hi = -(335 + corr_deg(1500.0)) + 360, -(325 + corr_deg(1500.0)) + 360
    assert want_lo == pytest.approx(32.17, abs=0.01)
    assert hit.min() >= want_lo - 0.51 and hit.max() <= want_hi + 0.51
    assert hit.max() - hit.min() >= 10 - 1.0
    assert np.all(s.ranges[np.isfinite(s.ranges)] == 1.5)


# ------------------------------------------------------------------------------------- replies

def test_replies_roundtrip_and_scanner():
    info = DeviceInfo(6, 1, 5, 2, bytes([2, 0, 2, 3] + [1] * 12))
    assert x4.encode_device_info_reply(info)[:7] == bytes.fromhex("a55a1400000004")
    assert x4.encode_health_reply(Health(2, 0x1234)) == bytes.fromhex("a55a0300000006") + b"\x02\x34\x12"
    assert x4.encode_reply_header(5, 1, 0x81) == x4.SCAN_REPLY_HEADER
    sc = ReplyScanner()
    wire = (b"\x01\x02junk" + x4.encode_device_info_reply(info) + bytes.fromhex("a55a0700000006") +
            x4.encode_health_reply(Health(1, 7)) + x4.SCAN_REPLY_HEADER + b"\xaa\x55rest")
    reps = []
    for i in range(len(wire)):
        reps += sc.feed(wire[i:i + 1])
    assert [r.type_code for r in reps] == [0x04, 0x06, 0x81]
    assert DeviceInfo.from_bytes(reps[0].content) == info and info.firmware == "1.5"
    assert info.serial_str == "2023" + "1" * 12
    h = Health.from_bytes(reps[1].content)
    assert (h.status, h.error_code, h.status_name, h.ok) == (1, 7, "warning", False)
    assert sc.bad == 1  # the health header with a wrong length
    assert (reps[2].mode, reps[2].length) == (1, 5)
    with pytest.raises(X4Error):
        Health.from_bytes(b"\0")


def test_scan_header_keeps_every_following_byte():
    stream, _ = synth_stream(3, distance_fn=dist_fn)
    sc = ReplyScanner()
    reps = sc.feed(b"\x00" * 9000 + x4.SCAN_REPLY_HEADER + stream)
    assert [r.type_code for r in reps] == [0x81] and sc.buf == stream


@settings(max_examples=150, deadline=None)
@given(st.lists(st.binary(max_size=600), max_size=12))
def test_fuzz_reply_scanner_bounded(chunks):
    sc = ReplyScanner()
    for ch in chunks:
        for r in sc.feed(ch):
            if r.mode == 1:
                return  # a stream follows: the driver hands the rest to X4Parser
            assert len(r.content) == {0x04: 20, 0x06: 3}[r.type_code]
        assert len(sc.buf) <= ReplyScanner.MAX_BUFFER


# ------------------------------------------------------------------------------------- driver

@pytest.fixture
def pty_device():
    master, slave = os.openpty()
    stream, _ = synth_stream(3, distance_fn=dist_fn)
    yield master, os.ttyname(slave), stream
    os.close(master)
    os.close(slave)


@needs_serial
def test_driver_on_pty_with_emulated_device(pty_device):
    master, path, stream = pty_device
    t = [100.0]

    def clock():
        t[0] += 0.01
        return t[0]

    drv = X4Driver(path, clock=clock).open()  # open first: pyserial flushes input on open
    emu = X4Emulator(master, stream, health=Health(0, 0), power_on_info=True).start()
    try:
        h = drv.health()
        assert h.ok
        assert drv.last_device_info is not None and drv.last_device_info.model == 6  # the unasked one
        info = drv.device_info()
        assert info.firmware == "1.2" and info.serial == bytes(range(16))
        drv.start()
        assert drv.motor_control is False  # pty: DTR ioctl fails, not fatal
        scans = []
        for s in drv.scans(idle_timeout=2.0):
            scans.append(s)
            if len(scans) == 5:
                break
        drv.stop()
        assert all(s.n_rays == 720 for s in scans)
        assert all(b.stamp >= a.stamp for a, b in zip(scans, scans[1:]))
        assert drv.parser.counters.bad_packets == 0
        assert drv.health().ok  # commands work again after stop (stale scan bytes are skipped)
        assert emu.commands[-3:] == [x4.CMD_START, x4.CMD_STOP, x4.CMD_HEALTH]
    finally:
        emu.stop()
        drv.close()


@needs_serial
def test_driver_on_loop_url():
    drv = X4Driver("loop://", timeout=0.01).open()
    stream, _ = synth_stream(2, distance_fn=dist_fn)
    info = DeviceInfo(6, 2, 0, 1, bytes(16))
    drv.ser.write(x4.encode_device_info_reply(info) + x4.SCAN_REPLY_HEADER + stream)
    drv.start()
    assert drv.motor_control is True and drv.last_device_info == info
    revs = list(r for _, r in zip(range(2), drv.revolutions(idle_timeout=0.5)))
    assert len(revs) == 2
    with pytest.raises(X4Error, match="stop scanning"):
        drv.health()
    drv.stop()
    drv.close()


@needs_serial
def test_driver_stop_from_another_thread_ends_scans(pty_device):
    import threading

    master, path, stream = pty_device
    drv = X4Driver(path).open()
    emu = X4Emulator(master, stream, power_on_info=False, bytes_per_s=50_000).start()
    try:
        drv.start()
        n = 0
        timer = threading.Timer(0.05, drv.stop)
        for _ in drv.scans(idle_timeout=2.0):
            n += 1
            if n == 2:
                timer.start()
        timer.join()
        assert n >= 2 and not drv.scanning  # the loop ended by itself after stop()
    finally:
        emu.stop()
        drv.close()


@needs_serial
def test_driver_errors():
    drv = X4Driver("loop://", timeout=0.01)
    with pytest.raises(X4Error, match="not open"):
        drv.health()
    drv.open()
    with pytest.raises(X4Error, match="not scanning"):
        next(drv.revolutions())
    with pytest.raises(X4Error, match="no reply"):
        drv.health(timeout=0.1)  # loop:// echoes A5 91: not a reply
    drv.ser.write(x4.SCAN_REPLY_HEADER)
    drv.start()
    with pytest.raises(X4Error, match="no data"):
        next(drv.revolutions(idle_timeout=0.1))
    drv.close()
