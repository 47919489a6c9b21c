"""YDLIDAR X4: serial protocol, incremental packet parser, revolution -> Scan, and a pyserial driver.

Wire format (UART 128000 8N1, little-endian; see ``reference/ydlidar-x4.md``)
-----------------------------------------------------------------------------
Commands are two bytes ``A5 cc``: ``CMD_START`` (A5 60), ``CMD_STOP`` (A5 65, no reply),
``CMD_DEVICE_INFO`` (A5 90), ``CMD_HEALTH`` (A5 91), ``CMD_RESTART`` (A5 80).

A reply starts with a 7-byte header ``A5 5A | L (uint32) | type``: content length ``L & 0x3FFFFFFF``,
mode ``L >> 30`` (0 single, 1 continuous).  Device info: type 0x04, 20 bytes = model (u8),
firmware major (u8), firmware minor (u8), hardware (u8), serial number (16 bytes).  Health: type 0x06,
3 bytes = status (0 ok, 1 warning, 2 error), error code (u16).  Start scan: ``A5 5A 05 00 00 40 81``
and then a continuous stream of scan packets.

A scan packet is ``PH (AA 55) | CT (u8) | LSN (u8) | FSA (u16) | LSA (u16) | CS (u16) | S_1..S_LSN (u16)``:

- ``CT & 1 == 1``: a *zero packet*, the first packet of a new revolution (``LSN == 1``).
- ``CS == PH ^ FSA ^ LSA ^ (LSN << 8 | CT) ^ S_1 ^ ... ^ S_LSN`` (XOR of 16-bit words, PH = 0x55AA).
- distance ``d_i = S_i / 4`` mm; ``d_i == 0`` is "no return".
- start / end angle ``a_F = (FSA >> 1) / 64``, ``a_L = (LSA >> 1) / 64`` deg (bit 0 of FSA/LSA is a
  check bit, written as 1 by the device and ignored here).
- sample ``i`` (0-based) lies at ``a_F + i * diff / (LSN - 1)`` with ``diff = (a_L - a_F) mod 360``;
  for ``LSN == 1`` at ``a_F``.  For ``d_i != 0`` the correction
  ``c_i = atan(21.8 * (155.3 - d_i) / (155.3 * d_i))`` (converted to degrees) is added; the result
  is taken modulo 360.  These *raw* angles grow **clockwise**.

Conversion to the project's scan (``beaconloc.model.scan.Scan``, counter-clockwise, radians): a sample at
raw angle ``a`` (deg) lies at ``phi = angle_offset - radians(a)`` in the laser frame (the vendor ROS
driver's ``360 - a``; ``angle_offset = pi`` reproduces its optional 180 deg mounting flip; the
robot mounting itself belongs in ``LidarModel.T_base_laser``).

``revolution_to_scan`` resamples one revolution onto the fixed angle grid of a ``LidarModel`` (the
``ydlidar-x4`` preset: 720 rays from -pi, 0.5 deg): each grid ray takes the range of the sample
nearest to it in angle (no-return samples included, placed like a return from range_max, so object
edges are not widened) if that sample lies within ``max_gap`` rays (default 1.0) of the ray, else
"no return" (+inf).  The grid is a resampling: exact per-sample geometry is available from
``revolution_points``.  Samples are measured clockwise starting at the zero packet, so the Scan's
uniform ``time_increment`` is only an approximation of each ray's time (the revolution stamp is exact
to the host's receive time of the zero packet).
"""
from __future__ import annotations

import logging
import math
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable, Iterator, List, Optional, Sequence

import numpy as np

from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel, lidar_preset

log = logging.getLogger(__name__)

BAUDRATE = 128000

CMD_START = b"\xa5\x60"
CMD_STOP = b"\xa5\x65"
CMD_DEVICE_INFO = b"\xa5\x90"
CMD_HEALTH = b"\xa5\x91"
CMD_RESTART = b"\xa5\x80"

REPLY_SYNC = b"\xa5\x5a"
REPLY_HEADER_LEN = 7
TYPE_DEVICE_INFO = 0x04
TYPE_HEALTH = 0x06
TYPE_SCAN = 0x81
SCAN_REPLY_HEADER = b"\xa5\x5a\x05\x00\x00\x40\x81"
_REPLY_CONTENT_LEN = {TYPE_DEVICE_INFO: 20, TYPE_HEALTH: 3}

PACKET_SYNC = b"\xaa\x55"
PH_WORD = 0x55AA
PACKET_HEADER_LEN = 10
MAX_LSN = 255
MAX_PACKET_LEN = PACKET_HEADER_LEN + 2 * MAX_LSN

_HDR = struct.Struct("<BBHHH")  # CT, LSN, FSA, LSA, CS (after the 2 sync bytes)


class X4Error(RuntimeError):
    """A protocol or device error (bad reply, no data, device reports an error)."""


# ----------------------------------------------------------------------------------------------
# Packet encoding and single-packet decoding
# ----------------------------------------------------------------------------------------------

def angle_to_word(angle_deg: float) -> int:
    """FSA/LSA word for an angle in degrees (taken modulo 360, 1/64 deg steps, check bit 0 set)."""
    if not math.isfinite(angle_deg):
        raise ValueError(f"angle must be finite, got {angle_deg}")
    q = int(round((angle_deg % 360.0) * 64.0)) % (360 * 64)
    return (q << 1) | 1


def word_to_angle(word: int) -> float:
    """Degrees from an FSA/LSA word: (word >> 1) / 64."""
    return (word >> 1) / 64.0


def packet_checksum(ct: int, lsn: int, fsa: int, lsa: int, samples) -> int:
    """XOR of the 16-bit words PH, FSA, every S_i, (LSN << 8 | CT) and LSA."""
    s = np.asarray(samples, dtype=np.uint16)
    cs = PH_WORD ^ fsa ^ lsa ^ ((lsn << 8) | ct)
    if s.size:
        cs ^= int(np.bitwise_xor.reduce(s))
    return cs & 0xFFFF


def encode_packet(start_deg: float, end_deg: float, distances_mm: Sequence[float], zero: bool = False,
                  ct_high: int = 0) -> bytes:
    """One scan packet.  ``distances_mm`` are rounded to 1/4 mm (``S_i = round(4 d)``; 0 = no return);
    ``zero`` sets CT bit 0 (start of revolution); ``ct_high`` fills CT bits 1..7."""
    d = np.asarray(distances_mm, dtype=np.float64).reshape(-1)
    if not 1 <= d.size <= MAX_LSN:
        raise ValueError(f"a packet holds 1..{MAX_LSN} samples, got {d.size}")
    if not np.all(np.isfinite(d)) or np.any(d < 0) or np.any(d * 4 > 0xFFFF):
        raise ValueError("distances must be finite, >= 0 and < 16384 mm")
    if not 0 <= ct_high < 128:
        raise ValueError("ct_high must be in 0..127")
    s = np.round(d * 4.0).astype("<u2")
    ct = (ct_high << 1) | (1 if zero else 0)
    lsn = int(s.size)
    fsa, lsa = angle_to_word(start_deg), angle_to_word(end_deg)
    cs = packet_checksum(ct, lsn, fsa, lsa, s)
    return PACKET_SYNC + _HDR.pack(ct, lsn, fsa, lsa, cs) + s.tobytes()


def sample_angles(start_deg: float, end_deg: float, distances_mm, corrected: bool = True) -> np.ndarray:
    """Raw (clockwise) angles in degrees [0, 360) of the samples of one packet: interpolation from
    start to end modulo 360, plus the distance correction where ``d != 0``."""
    d = np.asarray(distances_mm, dtype=np.float64).reshape(-1)
    n = d.size
    diff = (end_deg - start_deg) % 360.0
    a = start_deg + (diff * np.arange(n) / (n - 1) if n > 1 else np.zeros(n))
    if corrected:
        a = a + angle_correction_deg(d)
    return np.mod(a, 360.0)


def angle_correction_deg(distances_mm) -> np.ndarray:
    """atan(21.8 (155.3 - d) / (155.3 d)) in degrees for d != 0 mm, 0 where d == 0."""
    d = np.asarray(distances_mm, dtype=np.float64)
    out = np.zeros_like(d)
    nz = d != 0
    out[nz] = np.degrees(np.arctan(21.8 * (155.3 - d[nz]) / (155.3 * d[nz])))
    return out


@dataclass
class X4Packet:
    """A decoded scan packet: raw fields plus distances (mm) and corrected raw angles (deg, clockwise)."""

    ct: int
    lsn: int
    fsa: int
    lsa: int
    cs: int
    samples: np.ndarray

    @property
    def is_zero(self) -> bool:
        return bool(self.ct & 1)

    @property
    def start_deg(self) -> float:
        return word_to_angle(self.fsa)

    @property
    def end_deg(self) -> float:
        return word_to_angle(self.lsa)

    @property
    def distances_mm(self) -> np.ndarray:
        return self.samples.astype(np.float64) / 4.0

    def angles_deg(self, corrected: bool = True) -> np.ndarray:
        return sample_angles(self.start_deg, self.end_deg, self.distances_mm, corrected)


def decode_packet(data: bytes) -> X4Packet:
    """Decode exactly one packet; raises ``X4Error`` on a bad sync, length, LSN or checksum."""
    data = bytes(data)
    if len(data) < PACKET_HEADER_LEN or data[:2] != PACKET_SYNC:
        raise X4Error("not a scan packet: needs AA 55 and a 10-byte header")
    ct, lsn, fsa, lsa, cs = _HDR.unpack_from(data, 2)
    if lsn == 0:
        raise X4Error("bad packet: LSN = 0")
    if len(data) != PACKET_HEADER_LEN + 2 * lsn:
        raise X4Error(f"bad packet: LSN = {lsn} needs {PACKET_HEADER_LEN + 2 * lsn} bytes, got {len(data)}")
    s = np.frombuffer(data, dtype="<u2", count=lsn, offset=PACKET_HEADER_LEN).copy()
    want = packet_checksum(ct, lsn, fsa, lsa, s)
    if want != cs:
        raise X4Error(f"bad packet: checksum {cs:#06x}, computed {want:#06x}")
    return X4Packet(ct, lsn, fsa, lsa, cs, s)


# ----------------------------------------------------------------------------------------------
# Synthetic streams (tests, benchmarks, fuzzing)
# ----------------------------------------------------------------------------------------------

def synth_stream(n_revolutions: int, scan_hz: float = 7.0, sample_hz: float = 5000.0,
                 samples_per_packet: int = 40, distance_fn: Optional[Callable] = None,
                 start_deg: float = 0.0) -> tuple:
    """A clean byte stream of ``n_revolutions`` full revolutions, as the X4 sends them.

    The motor turns at ``scan_hz``; samples are taken at ``sample_hz``; sample ``k`` is at the raw
    (uncorrected, clockwise) angle ``start_deg + 360 * scan_hz * k / sample_hz``.  Each wrap past 360
    starts a revolution with a zero packet (LSN 1), followed by packets of up to
    ``samples_per_packet`` samples that do not cross the next wrap.  ``distance_fn(raw_deg) -> mm``
    (vectorised; default 1000 + 500 sin) gives the distances.  A last zero packet closes the last
    revolution.  Returns ``(stream_bytes, packets)`` with ``packets`` the list of encoded packets.
    """
    if n_revolutions < 0 or scan_hz <= 0 or sample_hz <= 0 or not 1 <= samples_per_packet <= MAX_LSN:
        raise ValueError("bad synthetic stream parameters")
    if distance_fn is None:
        distance_fn = lambda a: 1000.0 + 500.0 * np.sin(np.radians(3 * a))  # noqa: E731
    step = 360.0 * scan_hz / sample_hz
    k_max = int(math.ceil((n_revolutions + 1) * 360.0 / step)) + 2
    u = start_deg + step * np.arange(k_max)              # unwrapped raw angle of sample k
    rev = np.floor(u / 360.0).astype(np.int64) - int(math.floor(start_deg / 360.0))
    raw = np.mod(u, 360.0)
    dist = np.asarray(distance_fn(raw), dtype=np.float64)
    bounds = np.searchsorted(rev, np.arange(n_revolutions + 2))  # first sample of each revolution
    packets: List[bytes] = []
    for r in range(n_revolutions + 1):
        a, b = int(bounds[r]), int(bounds[r + 1])
        if r == n_revolutions:
            b = a + 1  # the closing zero packet only
        packets.append(encode_packet(raw[a], raw[a], dist[a:a + 1], zero=True))
        for i in range(a + 1, b, samples_per_packet):
            j = min(i + samples_per_packet, b)
            packets.append(encode_packet(raw[i], raw[j - 1], dist[i:j]))
    return b"".join(packets), packets


def synth_world_stream(world, T_map_base, n_revolutions: int = 3, T_base_laser=(0.0, 0.0, 0.0),
                       angle_offset: float = 0.0, range_max: float = 10.0, noise_mm: float = 0.0,
                       seed: int = 0, **kw) -> tuple:
    """``synth_stream`` of a static X4 at ``T_map_base`` in a simulator ``world``
    (``beaconloc.sim.simulator.World``): each sample's distance is the ray cast along the direction the
    X4 reports for it, the corrected raw angle ``a + c(d)`` (laser frame ``angle_offset - radians(a + c)``),
    solved by fixed-point iteration on d; no hit within ``range_max`` m -> 0 (no return); ``noise_mm``
    adds N(0, noise_mm^2) to each return.  ``kw`` goes to ``synth_stream``."""
    from beaconloc.sim.simulator import compose

    T_map_laser = compose(np.asarray(T_map_base, float), np.asarray(T_base_laser, float))
    rng = np.random.default_rng(seed)

    def cast(raw_deg):
        raw = np.asarray(raw_deg, float)
        d = np.full(raw.size, 1000.0)
        poses = np.ascontiguousarray(np.broadcast_to(T_map_laser, (raw.size, 3)))
        for _ in range(6):
            c = angle_correction_deg(d)
            phi = angle_offset - np.radians(raw.reshape(-1) + c)
            r, _tags = world.cast_rays(poses, phi, range_max)
            hit = np.isfinite(r) & (r > 0)
            d = np.where(hit, np.asarray(r) * 1000.0, 1000.0 * range_max)
        # a sample whose cast direction and reported direction disagree (a beacon edge where the
        # iteration flips between hit and miss) is written as no return
        consistent = np.abs(angle_correction_deg(d) - c) < 1e-3
        out = np.where(hit & consistent, d + noise_mm * rng.standard_normal(d.shape), 0.0)
        return np.clip(out, 0.0, 16383.0).reshape(raw.shape)

    return synth_stream(n_revolutions, distance_fn=cast, **kw)


# ----------------------------------------------------------------------------------------------
# Incremental parser
# ----------------------------------------------------------------------------------------------

@dataclass
class X4Revolution:
    """One revolution: samples from one zero packet up to (not including) the next.

    ``angle_deg``: corrected raw angles (deg, clockwise, [0, 360)) in measurement order;
    ``angle_raw_deg``: the same before the distance correction; ``distance_mm``: S_i / 4 (0 = none);
    ``stamp``: the ``stamp`` passed to ``feed`` with the bytes that completed the zero packet;
    ``end_stamp``: the same for the next zero packet; ``n_packets``; ``dropped_packets``: bad packets
    seen while this revolution was being collected (a hole in it).
    """

    angle_deg: np.ndarray
    angle_raw_deg: np.ndarray
    distance_mm: np.ndarray
    stamp: Optional[float]
    end_stamp: Optional[float]
    n_packets: int
    dropped_packets: int = 0

    @property
    def n_samples(self) -> int:
        return int(self.distance_mm.size)

    @property
    def scan_time(self) -> Optional[float]:
        if self.stamp is None or self.end_stamp is None:
            return None
        return self.end_stamp - self.stamp


@dataclass
class X4Counters:
    """Parser counters: good packets; bad ones by reason (checksum; header: LSN 0 or a zero packet
    with LSN != 1; length: LSN runs into a later valid packet); ``garbage_bytes`` skipped (not part of
    a good packet); revolutions emitted; packets seen before the first zero packet; revolutions dropped
    for exceeding ``max_revolution_samples``."""

    good_packets: int = 0
    bad_checksum: int = 0
    bad_header: int = 0
    bad_length: int = 0
    garbage_bytes: int = 0
    revolutions: int = 0
    packets_before_first_zero: int = 0
    overflowed_revolutions: int = 0

    @property
    def bad_packets(self) -> int:
        return self.bad_checksum + self.bad_header + self.bad_length


class X4Parser:
    """Incremental X4 scan-stream parser: ``feed(bytes) -> list[X4Revolution]`` (complete ones).

    Resynchronises on AA 55: a candidate packet whose header is implausible (LSN 0, a zero packet
    with LSN != 1), whose checksum fails, or whose LSN claims more bytes than remain before a complete
    valid packet, is counted and dropped, and the search restarts two bytes after its sync (so a
    corrupted length can never swallow or stall the good packets after it).  The carry-over
    buffer never exceeds one maximal packet (520 bytes) and a revolution never exceeds
    ``max_revolution_samples`` (else it is dropped and counted), so memory stays bounded on garbage.
    Packets before the first zero packet belong to no complete revolution and are only counted.
    """

    def __init__(self, max_revolution_samples: int = 8192):
        self.counters = X4Counters()
        self.max_revolution_samples = int(max_revolution_samples)
        self._buf = b""
        self._rev_parts: List[tuple] = []  # (fsa_deg, lsa_deg, samples uint16 array)
        self._rev_samples = 0
        self._rev_stamp: Optional[float] = None
        self._rev_dropped = 0
        self._in_rev = False

    @property
    def buffered_bytes(self) -> int:
        return len(self._buf)

    @property
    def pending_samples(self) -> int:
        return self._rev_samples

    def reset(self) -> None:
        self._buf = b""
        self._rev_parts = []
        self._rev_samples = 0
        self._in_rev = False
        self._rev_dropped = 0

    def feed(self, data: bytes, stamp: Optional[float] = None) -> List[X4Revolution]:
        """Consume bytes; return the revolutions completed by them."""
        buf = self._buf + bytes(data) if self._buf else bytes(data)
        n = len(buf)
        i = 0
        out: List[X4Revolution] = []
        c = self.counters
        hdr = _HDR.unpack_from
        while True:
            j = buf.find(PACKET_SYNC, i)
            if j < 0:
                # keep a trailing AA: it may be the first half of a sync
                keep = n - 1 if n > i and buf[n - 1] == 0xAA else n
                c.garbage_bytes += keep - i
                i = keep
                break
            c.garbage_bytes += j - i
            i = j
            if n - i < PACKET_HEADER_LEN:
                break
            ct, lsn, fsa, lsa, cs = hdr(buf, i + 2)
            if lsn == 0 or ((ct & 1) and lsn != 1):
                c.bad_header += 1
                self._rev_dropped += 1
                c.garbage_bytes += 2
                i += 2
                continue
            end = i + PACKET_HEADER_LEN + 2 * lsn
            if end > n:
                # LSN against the remaining bytes: a complete valid packet starting inside the span
                # this one claims means its LSN is corrupt (or it was truncated): drop it now rather
                # than stall the good packets behind it until the claimed length has arrived.
                if _valid_packet_in(buf, i + 2, n):
                    c.bad_length += 1
                    self._rev_dropped += 1
                    c.garbage_bytes += 2
                    i += 2
                    continue
                break
            s = np.frombuffer(buf, dtype="<u2", count=lsn, offset=i + PACKET_HEADER_LEN)
            x = PH_WORD ^ fsa ^ lsa ^ ((lsn << 8) | ct) ^ int(np.bitwise_xor.reduce(s))
            if x != cs:
                c.bad_checksum += 1
                self._rev_dropped += 1
                c.garbage_bytes += 2
                i += 2
                continue
            c.good_packets += 1
            i = end
            if ct & 1:
                if self._in_rev:
                    rev = self._finish(stamp)
                    if rev is not None:
                        out.append(rev)
                self._in_rev = True
                self._rev_stamp = stamp
                self._rev_dropped = 0
            elif not self._in_rev:
                c.packets_before_first_zero += 1
                continue
            self._rev_parts.append(((fsa >> 1) / 64.0, (lsa >> 1) / 64.0, s))
            self._rev_samples += lsn
            if self._rev_samples > self.max_revolution_samples:
                c.overflowed_revolutions += 1
                self._rev_parts = []
                self._rev_samples = 0
                self._in_rev = False
        self._buf = buf[i:]
        return out

    def _finish(self, end_stamp) -> Optional[X4Revolution]:
        parts = self._rev_parts
        self._rev_parts = []
        self._rev_samples = 0
        if not parts:
            return None
        lsn = np.fromiter((p[2].size for p in parts), dtype=np.int64, count=len(parts))
        fsa = np.array([p[0] for p in parts])
        lsa = np.array([p[1] for p in parts])
        samples = np.concatenate([p[2] for p in parts])
        d = samples.astype(np.float64) * 0.25
        diff = np.mod(lsa - fsa, 360.0)
        step = np.where(lsn > 1, diff / np.maximum(lsn - 1, 1), 0.0)
        first = np.cumsum(lsn) - lsn
        idx = np.arange(samples.size) - np.repeat(first, lsn)
        raw = np.mod(np.repeat(fsa, lsn) + idx * np.repeat(step, lsn), 360.0)
        ang = np.mod(raw + angle_correction_deg(d), 360.0)
        self.counters.revolutions += 1
        return X4Revolution(ang, raw, d, self._rev_stamp, end_stamp, len(parts), self._rev_dropped)


def _valid_packet_in(buf: bytes, start: int, stop: int) -> bool:
    """True if a complete packet with a plausible header and a good checksum starts in buf[start:stop]."""
    j = buf.find(PACKET_SYNC, start, stop)
    while j >= 0:
        if stop - j >= PACKET_HEADER_LEN:
            ct, lsn, fsa, lsa, cs = _HDR.unpack_from(buf, j + 2)
            end = j + PACKET_HEADER_LEN + 2 * lsn
            if lsn and not ((ct & 1) and lsn != 1) and end <= stop:
                s = np.frombuffer(buf, dtype="<u2", count=lsn, offset=j + PACKET_HEADER_LEN)
                if PH_WORD ^ fsa ^ lsa ^ ((lsn << 8) | ct) ^ int(np.bitwise_xor.reduce(s)) == cs:
                    return True
        j = buf.find(PACKET_SYNC, j + 1, stop)
    return False


# ----------------------------------------------------------------------------------------------
# Revolution -> Scan
# ----------------------------------------------------------------------------------------------

def revolution_points(rev: X4Revolution, angle_offset: float = 0.0) -> tuple:
    """Exact per-sample geometry: ``(phi, r)`` with ``phi`` the counter-clockwise angle in the laser
    frame (rad, wrapped to [-pi, pi)) = ``angle_offset - radians(angle_deg)`` and ``r`` the range in
    metres (+inf where the X4 wrote 0), in measurement order."""
    phi = np.mod(angle_offset - np.radians(rev.angle_deg) + math.pi, 2 * math.pi) - math.pi
    r = rev.distance_mm / 1000.0
    r = np.where(rev.distance_mm > 0, r, np.inf)
    return phi, r


def revolution_to_scan(rev: X4Revolution, model: Optional[LidarModel] = None, stamp: Optional[float] = None,
                       angle_offset: float = 0.0, max_gap: float = 1.0,
                       no_return_mm: Optional[float] = None) -> Scan:
    """Resample a revolution onto ``model``'s angle grid (default the ``ydlidar-x4`` preset).

    Ray ``k`` (angle ``angle_min + k * angle_increment``) takes the range of the sample nearest in
    angle (+inf if that sample is a no-return, d == 0) if it lies within ``max_gap * |angle_increment|``;
    otherwise (a gap, e.g. a dropped packet) +inf.  For this placement only, a no-return sample is
    put where a return from ``no_return_mm`` (default the model's range_max) would be, i.e. its raw
    angle plus that distance's correction (about -7.9 deg at 10 m): the vendor leaves d == 0 samples
    uncorrected, which would interleave them with the returns that the correction shifts by ~7 deg.
    ``stamp`` defaults to ``rev.stamp`` (0.0 if unknown); ``scan_time`` is the measured revolution
    time when known and within [0.4, 2.5] x the model's period (bytes read in one burst give
    meaningless host stamps), else the model's period.
    """
    model = model or lidar_preset("ydlidar-x4")
    if model.n_rays < 1 or not math.isfinite(model.angle_increment) or model.angle_increment == 0:
        raise ValueError(f"LiDAR model {model.name!r} has no usable angle grid")
    phi, r = revolution_points(rev, angle_offset)
    none = rev.distance_mm == 0
    if np.any(none):
        ref = no_return_mm if no_return_mm is not None else 1000.0 * model.range_max
        if not (math.isfinite(ref) and ref > 0):
            raise ValueError(f"no_return_mm must be finite and > 0, got {ref}")
        shift = float(angle_correction_deg(np.array([ref]))[0])  # clockwise degrees
        phi = phi.copy()
        phi[none] = np.mod(phi[none] - math.radians(shift) + math.pi, 2 * math.pi) - math.pi
    ranges = np.full(model.n_rays, np.inf)
    if r.size:
        two_pi = 2 * math.pi
        p = np.mod(phi - model.angle_min, two_pi)  # sample angle relative to ray 0, [0, 2pi)
        order = np.argsort(p, kind="stable")
        p, rr = p[order], r[order]
        grid = np.mod(model.angles() - model.angle_min, two_pi)
        # nearest sample on the circle: the one at the searchsorted position or the one before
        pos = np.searchsorted(p, grid)
        hi = pos % p.size
        lo = (pos - 1) % p.size
        dhi = np.abs(np.mod(p[hi] - grid + math.pi, two_pi) - math.pi)
        dlo = np.abs(np.mod(p[lo] - grid + math.pi, two_pi) - math.pi)
        best = np.where(dlo <= dhi, lo, hi)
        take = np.minimum(dlo, dhi) <= max_gap * abs(model.angle_increment) + 1e-12
        ranges[take] = rr[best[take]]
    if stamp is None:
        stamp = rev.stamp if rev.stamp is not None else 0.0
    st = rev.scan_time  # host receive times: trusted only when plausible (not a buffered burst)
    plausible = st is not None and 0.4 * model.scan_period <= st <= 2.5 * model.scan_period
    scan_time = st if plausible else model.scan_period
    return Scan(stamp=float(stamp), ranges=ranges, angle_min=model.angle_min,
                angle_increment=model.angle_increment, range_min=model.range_min,
                range_max=model.range_max, time_increment=scan_time / model.n_rays,
                scan_time=scan_time, frame_id="laser")


# ----------------------------------------------------------------------------------------------
# Replies to commands
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DeviceInfo:
    """Device-info reply: model code, firmware major.minor, hardware version, 16-byte serial."""

    model: int
    firmware_major: int
    firmware_minor: int
    hardware: int
    serial: bytes

    @property
    def firmware(self) -> str:
        return f"{self.firmware_major}.{self.firmware_minor}"

    @property
    def serial_str(self) -> str:
        """The serial as the vendor SDK prints it: one hex digit per byte (bytes are 0..15)."""
        return "".join(f"{b:X}" if b < 16 else f"[{b:02X}]" for b in self.serial)

    @classmethod
    def from_bytes(cls, content: bytes) -> "DeviceInfo":
        if len(content) != 20:
            raise X4Error(f"device info needs 20 bytes, got {len(content)}")
        return cls(content[0], content[1], content[2], content[3], bytes(content[4:20]))

    def to_bytes(self) -> bytes:
        return bytes([self.model, self.firmware_major, self.firmware_minor, self.hardware]) + \
            bytes(self.serial).ljust(16, b"\0")[:16]


@dataclass(frozen=True)
class Health:
    """Health reply: status 0 ok, 1 warning, 2 error; a 16-bit error code."""

    status: int
    error_code: int

    STATUS_NAMES = {0: "ok", 1: "warning", 2: "error"}

    @property
    def status_name(self) -> str:
        return self.STATUS_NAMES.get(self.status, f"unknown({self.status})")

    @property
    def ok(self) -> bool:
        return self.status == 0

    @classmethod
    def from_bytes(cls, content: bytes) -> "Health":
        if len(content) != 3:
            raise X4Error(f"health needs 3 bytes, got {len(content)}")
        return cls(content[0], content[1] | (content[2] << 8))

    def to_bytes(self) -> bytes:
        return bytes([self.status]) + struct.pack("<H", self.error_code)


def encode_reply_header(length: int, mode: int, type_code: int) -> bytes:
    """``A5 5A | (mode << 30 | length) as uint32 LE | type``."""
    if not 0 <= length < (1 << 30) or mode not in (0, 1, 2, 3) or not 0 <= type_code < 256:
        raise ValueError("bad reply header fields")
    return REPLY_SYNC + struct.pack("<I", (mode << 30) | length) + bytes([type_code])


def encode_device_info_reply(info: DeviceInfo) -> bytes:
    return encode_reply_header(20, 0, TYPE_DEVICE_INFO) + info.to_bytes()


def encode_health_reply(health: Health) -> bytes:
    return encode_reply_header(3, 0, TYPE_HEALTH) + health.to_bytes()


@dataclass
class Reply:
    """A reply header (content length, mode, type) and, for single replies, its content."""

    length: int
    mode: int
    type_code: int
    content: bytes = b""


class ReplyScanner:
    """Finds command replies in a byte stream (``A5 5A`` headers), skipping anything else.

    A single-mode reply of a known type must have its documented length (20 for device info, 3 for
    health) or it is counted in ``bad`` and skipped; a continuous (scan) header ends ``feed`` and
    every byte after it is left in ``buf`` for the packet parser.  Otherwise the buffer is bounded.
    """

    MAX_BUFFER = 4096

    def __init__(self):
        self.buf = b""
        self.bad = 0

    def feed(self, data: bytes) -> List[Reply]:
        self.buf += bytes(data)
        out: List[Reply] = []
        while True:
            j = self.buf.find(REPLY_SYNC)
            if j < 0:
                self.buf = self.buf[-1:] if self.buf.endswith(b"\xa5") else b""
                break
            self.buf = self.buf[j:]
            if len(self.buf) < REPLY_HEADER_LEN:
                break
            (word,) = struct.unpack_from("<I", self.buf, 2)
            length, mode, tc = word & 0x3FFFFFFF, word >> 30, self.buf[6]
            if mode == 1:
                out.append(Reply(length, mode, tc))
                self.buf = self.buf[REPLY_HEADER_LEN:]
                return out  # a continuous stream follows: the caller takes all of self.buf
            want = _REPLY_CONTENT_LEN.get(tc)
            if mode != 0 or want is None or length != want:
                self.bad += 1
                self.buf = self.buf[2:]
                continue
            if len(self.buf) < REPLY_HEADER_LEN + length:
                break
            out.append(Reply(length, mode, tc, self.buf[REPLY_HEADER_LEN:REPLY_HEADER_LEN + length]))
            self.buf = self.buf[REPLY_HEADER_LEN + length:]
        if len(self.buf) > self.MAX_BUFFER:
            self.buf = self.buf[-REPLY_HEADER_LEN:]
        return out


# ----------------------------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------------------------

class X4Driver:
    """A YDLIDAR X4 on any pyserial URL (device path, pseudo-terminal, ``loop://``, ``socket://``).

    ``open()`` / ``close()`` (or ``with``); ``device_info()``, ``health()``; ``start()`` switches the
    motor on (DTR high; if the port cannot do DTR - a pty says "Inappropriate ioctl for device" - it is
    noted in ``motor_control`` = False and ignored), sends A5 60 and waits for the scan reply header;
    ``scans()`` / ``revolutions()`` iterate, stamping each revolution with ``clock()`` at the read
    that completed its zero packet; ``stop()`` sends A5 65 and switches the motor off.  A device-info
    reply arriving unasked (the X4 sends one at power-on) is kept in ``last_device_info``.
    """

    def __init__(self, port_url: str, baudrate: int = BAUDRATE, timeout: float = 0.05,
                 model: Optional[LidarModel] = None, angle_offset: float = 0.0,
                 clock: Callable[[], float] = time.time, serial_factory=None):
        self.port_url = port_url
        self.baudrate = baudrate
        self.timeout = timeout
        self.model = model or lidar_preset("ydlidar-x4")
        self.angle_offset = angle_offset
        self.clock = clock
        self._factory = serial_factory
        self.ser = None
        self.parser = X4Parser()
        self.replies = ReplyScanner()
        self.last_device_info: Optional[DeviceInfo] = None
        self.last_health: Optional[Health] = None
        self.motor_control = True
        self.scanning = False
        self._pending: List[X4Revolution] = []
        self._stop = threading.Event()

    # -- port ------------------------------------------------------------------------------
    def open(self) -> "X4Driver":
        if self.ser is not None:
            return self
        factory = self._factory
        if factory is None:
            import serial  # pyserial, the `serial` extra

            factory = serial.serial_for_url
        self.ser = factory(self.port_url, baudrate=self.baudrate, timeout=self.timeout)
        return self

    def close(self) -> None:
        if self.ser is None:
            return
        try:
            if self.scanning:
                self.stop()
        except Exception as exc:  # closing must not raise over a dead port
            log.warning("X4 stop on close failed: %s", exc)
        try:
            self.ser.close()
        finally:
            self.ser = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    def _need(self):
        if self.ser is None:
            raise X4Error("port not open: call open() first")
        return self.ser

    def set_motor(self, on: bool) -> bool:
        """DTR high = motor on.  Returns False (and sets ``motor_control``) when DTR is unsupported."""
        ser = self._need()
        try:
            ser.dtr = bool(on)
            return True
        except (OSError, ValueError, NotImplementedError, AttributeError) as exc:
            # serial.SerialException is an OSError; a pty raises ENOTTY
            self._note_no_dtr(exc)
        return False

    def _note_no_dtr(self, exc):
        if self.motor_control:
            log.info("X4 on %s: no motor control via DTR (%s); continuing", self.port_url, exc)
        self.motor_control = False

    def _read_chunk(self) -> bytes:
        ser = self._need()
        n = getattr(ser, "in_waiting", 0) or 1
        return ser.read(max(1, min(n, 4096)))

    # -- commands ------------------------------------------------------------------------------
    def _command(self, cmd: bytes, reply_type: Optional[int], timeout: float):
        ser = self._need()
        ser.write(cmd)
        ser.flush()
        if reply_type is None:
            return None
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            chunk = self._read_chunk()
            if not chunk:
                continue
            found = None
            for rep in self.replies.feed(chunk):
                got = self._absorb(rep)
                if rep.type_code == reply_type and found is None:
                    found = got
            if found is not None:
                return found
        raise X4Error(f"no reply of type {reply_type:#04x} to {cmd.hex(' ')} within {timeout} s")

    def _absorb(self, rep: Reply):
        if rep.type_code == TYPE_DEVICE_INFO and rep.mode == 0:
            self.last_device_info = DeviceInfo.from_bytes(rep.content)
            return self.last_device_info
        if rep.type_code == TYPE_HEALTH and rep.mode == 0:
            self.last_health = Health.from_bytes(rep.content)
            return self.last_health
        return rep

    def device_info(self, timeout: float = 1.0) -> DeviceInfo:
        if self.scanning:
            raise X4Error("stop scanning before asking for device info")
        return self._command(CMD_DEVICE_INFO, TYPE_DEVICE_INFO, timeout)

    def health(self, timeout: float = 1.0) -> Health:
        if self.scanning:
            raise X4Error("stop scanning before asking for health")
        return self._command(CMD_HEALTH, TYPE_HEALTH, timeout)

    def start(self, timeout: float = 1.0) -> None:
        """Motor on, A5 60, wait for the scan header (``A5 5A 05 00 00 40 81``)."""
        self._need()
        self.set_motor(True)
        self.parser.reset()
        rep = self._command(CMD_START, TYPE_SCAN, timeout)
        if rep.mode != 1 or rep.length != 5:
            raise X4Error(f"unexpected scan reply header (length {rep.length}, mode {rep.mode})")
        rest, self.replies.buf = self.replies.buf, b""
        self._pending = self.parser.feed(rest, self.clock())
        self.scanning = True
        self._stop.clear()

    def stop(self) -> None:
        """A5 65 (no reply), motor off.  Safe to call from another thread to end ``scans()``."""
        self._stop.set()
        self.scanning = False
        if self.ser is not None:
            self.ser.write(CMD_STOP)
            self.ser.flush()
            self.set_motor(False)

    def restart(self) -> None:
        self._need().write(CMD_RESTART)
        self.scanning = False

    # -- streaming ---------------------------------------------------------------------------
    def revolutions(self, idle_timeout: float = 2.0) -> Iterator[X4Revolution]:
        """Complete revolutions until ``stop()``; raises ``X4Error`` after ``idle_timeout`` s without
        a byte."""
        if not self.scanning:
            raise X4Error("not scanning: call start() first")
        pending, self._pending = self._pending, []
        for rev in pending:
            yield rev
        last = time.monotonic()
        while not self._stop.is_set():
            chunk = self._read_chunk()
            now = time.monotonic()
            if not chunk:
                if now - last > idle_timeout:
                    raise X4Error(f"no data from {self.port_url} for {idle_timeout} s")
                continue
            last = now
            for rev in self.parser.feed(chunk, self.clock()):
                yield rev
                if self._stop.is_set():
                    return

    def scans(self, idle_timeout: float = 2.0) -> Iterator[Scan]:
        """``revolutions()`` resampled to ``self.model`` (see ``revolution_to_scan``)."""
        for rev in self.revolutions(idle_timeout):
            yield revolution_to_scan(rev, self.model, angle_offset=self.angle_offset)


# ----------------------------------------------------------------------------------------------
# A software X4 (tests, demos without hardware)
# ----------------------------------------------------------------------------------------------

class X4Emulator:
    """A software X4 on a file descriptor (the master side of a pseudo-terminal, or a socket's fd).

    Answers A5 90 (``info``), A5 91 (``health``) and A5 60 (scan header, then ``stream`` bytes
    repeated until A5 65); sends ``info`` unasked when started if ``power_on_info``.  ``bytes_per_s``
    paces the stream (None: as fast as the reader takes it).  ``start()`` runs it in a daemon thread;
    ``stop()`` ends it.  ``commands`` records every command received.
    """

    def __init__(self, fd: int, stream: bytes, info: Optional[DeviceInfo] = None,
                 health: Optional[Health] = None, power_on_info: bool = True,
                 bytes_per_s: Optional[float] = None, repeat: bool = True):
        self.fd = fd
        self.stream = bytes(stream)
        self.info = info or DeviceInfo(6, 1, 2, 3, bytes(range(16)))
        self.health = health or Health(0, 0)
        self.power_on_info = power_on_info
        self.bytes_per_s = bytes_per_s
        self.repeat = repeat
        self.commands: List[bytes] = []
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None

    def start(self) -> "X4Emulator":
        self._thread = threading.Thread(target=self._run, name="x4-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        import os
        import select

        out = bytearray(encode_device_info_reply(self.info) if self.power_on_info else b"")
        cmd = b""
        streaming = False
        pos = 0
        t0 = time.monotonic()
        sent_stream = 0
        while not self._stop.is_set():
            try:
                r, w, _ = select.select([self.fd], [self.fd] if (out or streaming) else [], [], 0.01)
            except (OSError, ValueError):
                return
            if r:
                try:
                    data = os.read(self.fd, 256)
                except OSError:
                    return
                cmd += data
                while len(cmd) >= 2:
                    j = cmd.find(b"\xa5")
                    if j < 0:
                        cmd = b""
                        break
                    c, cmd = cmd[j:j + 2], cmd[j + 2:]
                    if len(c) < 2:
                        cmd = c
                        break
                    self.commands.append(c)
                    if c == CMD_DEVICE_INFO:
                        out += encode_device_info_reply(self.info)
                    elif c == CMD_HEALTH:
                        out += encode_health_reply(self.health)
                    elif c == CMD_START:
                        out += SCAN_REPLY_HEADER
                        streaming, pos, t0, sent_stream = True, 0, time.monotonic(), 0
                    elif c == CMD_STOP:
                        streaming = False
            if streaming and len(out) < 1024 and self.stream:
                budget = 1024
                if self.bytes_per_s:
                    budget = min(budget, int((time.monotonic() - t0) * self.bytes_per_s) - sent_stream)
                if budget > 0:
                    piece = self.stream[pos:pos + budget]
                    pos += len(piece)
                    sent_stream += len(piece)
                    out += piece
                    if pos >= len(self.stream):
                        pos = 0
                        streaming = self.repeat
            if w and out:
                try:
                    n = os.write(self.fd, bytes(out[:1024]))
                except BlockingIOError:
                    n = 0
                except OSError:
                    return
                del out[:n]


__all__ = [
    "BAUDRATE", "CMD_START", "CMD_STOP", "CMD_DEVICE_INFO", "CMD_HEALTH", "CMD_RESTART",
    "SCAN_REPLY_HEADER", "X4Error", "X4Packet", "X4Revolution", "X4Counters", "X4Parser", "X4Driver",
    "DeviceInfo", "Health", "Reply", "ReplyScanner", "encode_packet", "decode_packet", "packet_checksum",
    "sample_angles", "angle_correction_deg", "angle_to_word", "word_to_angle", "synth_stream",
    "synth_world_stream",
    "revolution_to_scan", "revolution_points", "encode_reply_header", "encode_device_info_reply",
    "encode_health_reply", "X4Emulator",
]
