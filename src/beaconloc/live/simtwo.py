"""SimTwo UDP bridge: sweep packet formats, the pose reply line, a UDP server and a replay client.

SimTwo (see ``reference/simtwo.md``) has no fixed packet format: each scene's script builds one and
sends it with ``WriteUDPData(ip, port, text)``.  A ``PacketFormat`` describes one (chosen by name with
``packet_format``):

- ``thesis``: text, line 1 ``lidar``, line 2 the ranges joined by ``,`` (a trailing ``,`` is allowed,
  as the thesis's ``PrepareLaserSweepPackage`` writes one), values like ``%.4g``, -1 = no return.
- ``lines``: text lines (``\\r\\n`` or ``\\n``) named by ``fields``, default
  ``header, ranges, encoders, truth, trailer``: ranges separated by spaces, encoder counts
  ``u1 .. un`` (``n_encoders``, None = any), ground truth ``x y theta`` (m, m, rad), free header and
  trailer lines (checked only when ``strict_header``).  Drop ``encoders`` / ``truth`` from ``fields``
  when the script does not send them.
- ``binary``: bytes ``H A 1`` then one uint16 little-endian per ray, millimetres, 0 = no return.

The number of rays must equal the configured LiDAR's (default the ``simtwo`` preset: 360 rays, ray
``i`` at -pi + i * 2pi/359 rad, counter-clockwise, in SimTwo ray order).  Any reading <= 0 is "no
return" (SimTwo's noise moves -1 away from exactly -1); in a ``Sweep`` no return is NaN.

``PacketFormat.parse(packet) -> Sweep(ranges, encoders or None, truth or None)`` raises
``PacketError`` on anything malformed (undecodable text, wrong line or ray count, non-numeric or
non-finite values, a wrong header, odd or truncated binary).  ``PacketFormat.encode(sweep)`` is its
inverse (for tests, replays and benchmarks).

The reply is one text line ``x y theta status n_beacons`` (metres, radians; status ``ok``,
``ambiguous`` or ``no_fix``; for ``no_fix`` the pose fields are ``nan``; more fields may follow).

``SimTwoBridge`` serves UDP: each datagram is parsed, turned into a ``Scan`` of the configured
LiDAR model (stamped with the receive time) and passed to
``localize_callback(scan, encoders or None, truth or None) -> PoseReply``; the reply line is sent to
``reply_to`` (default: the sender).  Malformed packets and callback failures are counted and logged,
never raised.  ``ReplayClient`` sends packets and collects the replies.
"""
from __future__ import annotations

import argparse
import collections
import logging
import math
import re
import socket
import threading
import time
from dataclasses import dataclass, replace
from typing import Callable, List, Optional, Sequence, Tuple

import numpy as np

from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel, lidar_preset

log = logging.getLogger(__name__)

DEFAULT_PORT = 9810
BINARY_MAGIC = b"HA1"
STATUSES = ("ok", "ambiguous", "no_fix")
TEXT_FIELDS = ("header", "ranges", "encoders", "truth", "trailer")

_NUMERIC_LINE = re.compile(r"[0-9eE+\-.,\s]*\Z")  # digits, signs, exponents, separators only


class PacketError(ValueError):
    """A malformed SimTwo packet (the message says what is wrong)."""


@dataclass
class Sweep:
    """One SimTwo sweep: ``ranges`` (m, NaN = no return, SimTwo ray order), optional wheel
    ``encoders`` (counts as sent) and optional ground truth ``truth = (x, y, theta)`` (m, m, rad)."""

    ranges: np.ndarray
    encoders: Optional[np.ndarray] = None
    truth: Optional[Tuple[float, float, float]] = None

    def to_scan(self, model: LidarModel, stamp: float) -> Scan:
        if self.ranges.size != model.n_rays:
            raise PacketError(f"{self.ranges.size} ranges for a {model.n_rays}-ray LiDAR")
        return Scan.from_model(model, stamp, self.ranges)


def _parse_floats(line: str, what: str, comma: bool = False) -> np.ndarray:
    """Finite floats from one line: separated by commas (``comma``: exactly one between values,
    one trailing allowed, blanks around them ignored) or else by whitespace."""
    if not _NUMERIC_LINE.match(line):
        bad = next((ch for ch in line if not _NUMERIC_LINE.match(ch)), "?")
        raise PacketError(f"{what}: non-numeric character {bad!r}")
    if comma:
        tokens = line.split(",")
        if len(tokens) > 1 and not tokens[-1].strip():
            tokens.pop()  # a trailing separator
    else:
        if "," in line:
            raise PacketError(f"{what}: ',' in a space-separated list")
        tokens = line.split()
        if not tokens:
            raise PacketError(f"{what}: empty")
    try:  # float() ignores blanks around a value and rejects an empty one
        v = np.fromiter(map(float, tokens), dtype=np.float64, count=len(tokens))
    except ValueError as exc:
        if all(not t.strip() for t in tokens):
            raise PacketError(f"{what}: empty") from None
        if any(not t.strip() for t in tokens):
            raise PacketError(f"{what}: empty value between separators") from None
        raise PacketError(f"{what}: {exc}") from None
    if not np.all(np.isfinite(v)):
        raise PacketError(f"{what}: value out of range")
    return v


@dataclass(frozen=True)
class PacketFormat:
    """How one SimTwo scene packs a sweep (see the module docstring).

    ``kind``: ``text`` or ``binary``; ``n_rays``: rays per sweep; for text: ``fields`` (line names,
    in order, from ``header, ranges, encoders, truth, trailer``), ``range_sep`` (``,`` or ``" "``),
    ``header`` / ``trailer`` (written by ``encode``; required on parse when ``strict_header``),
    ``n_encoders`` (None = any count), ``float_format`` for ranges, ``line_end`` for ``encode``.
    """

    name: str
    kind: str = "text"
    n_rays: int = 360
    fields: Tuple[str, ...] = ("header", "ranges")
    range_sep: str = ","
    header: str = "lidar"
    trailer: str = "end"
    strict_header: bool = True
    n_encoders: Optional[int] = 4
    float_format: str = "%.4g"
    line_end: str = "\r\n"

    def __post_init__(self):
        if self.kind not in ("text", "binary"):
            raise ValueError(f"packet format kind must be text or binary, got {self.kind!r}")
        if not 1 <= self.n_rays <= 65535:
            raise ValueError(f"n_rays must be 1..65535, got {self.n_rays}")
        if self.kind == "text":
            unknown = [f for f in self.fields if f not in TEXT_FIELDS]
            if unknown or "ranges" not in self.fields or len(set(self.fields)) != len(self.fields):
                raise ValueError(f"text fields must name each of {TEXT_FIELDS} at most once and include "
                                 f"'ranges', got {self.fields}")
            if self.range_sep not in (",", " "):
                raise ValueError("range_sep must be ',' or ' '")

    def with_(self, **changes) -> "PacketFormat":
        return replace(self, **changes)

    # -- parse -------------------------------------------------------------------------------
    def parse(self, packet: bytes) -> Sweep:
        """The sweep in ``packet``; ``PacketError`` if it is malformed."""
        if not isinstance(packet, (bytes, bytearray, memoryview)):
            raise PacketError(f"a packet is bytes, got {type(packet).__name__}")
        packet = bytes(packet)
        if self.kind == "binary":
            return self._parse_binary(packet)
        return self._parse_text(packet)

    def _parse_binary(self, packet: bytes) -> Sweep:
        if not packet.startswith(BINARY_MAGIC):
            raise PacketError(f"binary packet must start with {BINARY_MAGIC!r}, got {packet[:3]!r}")
        body = len(packet) - len(BINARY_MAGIC)
        if body != 2 * self.n_rays:
            raise PacketError(f"binary packet has {body} bytes after the magic, expected "
                              f"{2 * self.n_rays} ({self.n_rays} rays)")
        mm = np.frombuffer(packet, dtype="<u2", offset=len(BINARY_MAGIC), count=self.n_rays)
        r = mm.astype(np.float64) / 1000.0
        r[mm == 0] = np.nan
        return Sweep(r)

    def _parse_text(self, packet: bytes) -> Sweep:
        try:
            text = packet.decode("ascii")
        except UnicodeDecodeError as exc:
            raise PacketError(f"text packet is not ASCII (byte {exc.start})") from None
        lines = [ln[:-1] if ln.endswith("\r") else ln for ln in text.split("\n")]
        if len(lines) > 1 and lines[-1] == "":
            lines.pop()  # a final line end
        if len(lines) != len(self.fields):
            raise PacketError(f"{len(lines)} lines, expected {len(self.fields)} ({', '.join(self.fields)})")
        ranges = encoders = truth = None
        for name, line in zip(self.fields, lines):
            if name in ("header", "trailer"):
                want = self.header if name == "header" else self.trailer
                if self.strict_header and line.strip() != want:
                    raise PacketError(f"{name} line {line[:20]!r}, expected {want!r}")
            elif name == "ranges":
                ranges = _parse_floats(line, "ranges", comma=self.range_sep == ",")
                if ranges.size != self.n_rays:
                    raise PacketError(f"{ranges.size} ranges, expected {self.n_rays}")
                ranges[ranges <= 0.0] = np.nan
            elif name == "encoders":
                encoders = _parse_floats(line, "encoders")
                if self.n_encoders is not None and encoders.size != self.n_encoders:
                    raise PacketError(f"{encoders.size} encoder counts, expected {self.n_encoders}")
            elif name == "truth":
                t = _parse_floats(line, "truth")
                if t.size != 3:
                    raise PacketError(f"truth needs 3 values (x y theta), got {t.size}")
                truth = (float(t[0]), float(t[1]), float(t[2]))
        return Sweep(ranges, encoders, truth)

    # -- encode ------------------------------------------------------------------------------
    def encode(self, sweep: Sweep) -> bytes:
        """The packet a SimTwo script would send for ``sweep`` (no return -> -1 / 0 mm)."""
        r = np.asarray(sweep.ranges, dtype=np.float64).reshape(-1)
        if r.size != self.n_rays:
            raise ValueError(f"{r.size} ranges for a {self.n_rays}-ray format")
        none = ~np.isfinite(r) | (r <= 0)
        if self.kind == "binary":
            mm = np.where(none, 0, np.round(np.where(none, 0, r) * 1000.0))
            if np.any(mm > 65535) or np.any((~none) & (mm < 1)):
                raise ValueError("binary ranges must be 0.001..65.535 m")
            return BINARY_MAGIC + mm.astype("<u2").tobytes()
        lines = []
        for name in self.fields:
            if name == "header":
                lines.append(self.header)
            elif name == "trailer":
                lines.append(self.trailer)
            elif name == "ranges":
                ff = self.float_format
                lines.append(self.range_sep.join("-1" if n else ff % v for v, n in zip(r.tolist(), none)))
            elif name == "encoders":
                if sweep.encoders is None:
                    raise ValueError(f"format {self.name!r} needs encoder counts")
                e = np.asarray(sweep.encoders, dtype=np.float64).reshape(-1)
                lines.append(" ".join("%d" % v if float(v).is_integer() else "%.9g" % v for v in e))
            elif name == "truth":
                if sweep.truth is None:
                    raise ValueError(f"format {self.name!r} needs a ground-truth pose")
                lines.append(" ".join("%.6f" % v for v in sweep.truth))
        return self.line_end.join(lines).encode("ascii")


def packet_format(name: str, n_rays: int = 360, **overrides) -> PacketFormat:
    """A packet format by name: ``thesis``, ``lines`` or ``binary`` (fields overridable)."""
    presets = {
        "thesis": dict(kind="text", fields=("header", "ranges"), range_sep=",", header="lidar",
                       strict_header=True, float_format="%.4g"),
        "lines": dict(kind="text", fields=TEXT_FIELDS, range_sep=" ", header="sweep", trailer="end",
                      strict_header=False, n_encoders=4, float_format="%.6g"),
        "binary": dict(kind="binary"),
    }
    if name not in presets:
        raise ValueError(f"unknown SimTwo packet format {name!r}; choose one of {', '.join(presets)}")
    kw = dict(presets[name])
    kw.update(overrides)
    return PacketFormat(name=name, n_rays=n_rays, **kw)


# ----------------------------------------------------------------------------------------------
# Reply line
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PoseReply:
    """What the localizer answers for one sweep: the robot base in the map frame ``(x, y, theta)``
    (m, m, rad), ``status`` (ok / ambiguous / no_fix), beacons used, and extra fields for the line."""

    x: float
    y: float
    theta: float
    status: str
    n_beacons: int = 0
    extra: Tuple = ()

    @classmethod
    def no_fix(cls, n_beacons: int = 0) -> "PoseReply":
        return cls(math.nan, math.nan, math.nan, "no_fix", n_beacons)

    def to_line(self) -> bytes:
        """``x y theta status n_beacons [extra ...]\\n``; ValueError on an unknown status or a fix
        with a non-finite pose."""
        if self.status not in STATUSES:
            raise ValueError(f"status must be one of {STATUSES}, got {self.status!r}")
        if self.status == "no_fix":
            pose = "nan nan nan"
        else:
            if not all(math.isfinite(v) for v in (self.x, self.y, self.theta)):
                raise ValueError(f"a {self.status} reply needs a finite pose, got {self.x, self.y, self.theta}")
            pose = f"{self.x:.6f} {self.y:.6f} {self.theta:.6f}"
        parts = [pose, self.status, str(int(self.n_beacons))] + [str(e) for e in self.extra]
        line = " ".join(parts)
        if "\n" in line or "\r" in line:
            raise ValueError("reply fields must not contain line breaks")
        return (line + "\n").encode("ascii")

    @classmethod
    def parse(cls, line: bytes) -> "PoseReply":
        """Inverse of ``to_line`` (extra fields kept as strings); PacketError if malformed."""
        try:
            parts = bytes(line).decode("ascii").strip().split()
        except UnicodeDecodeError:
            raise PacketError("reply is not ASCII") from None
        if len(parts) < 4:
            raise PacketError(f"reply needs at least 'x y theta status', got {parts}")
        if parts[3] not in STATUSES:
            raise PacketError(f"reply status {parts[3]!r} not in {STATUSES}")
        try:
            x, y, th = (float(p) for p in parts[:3])
            nb = int(parts[4]) if len(parts) > 4 else 0
        except ValueError as exc:
            raise PacketError(f"reply: {exc}") from None
        return cls(x, y, th, parts[3], nb, tuple(parts[5:]))


# ----------------------------------------------------------------------------------------------
# Bridge server
# ----------------------------------------------------------------------------------------------

LocalizeCallback = Callable[[Scan, Optional[np.ndarray], Optional[Tuple[float, float, float]]], PoseReply]


@dataclass
class BridgeCounters:
    """``packets`` received; ``rejected`` malformed; ``fixes`` replies with status ok or ambiguous
    (``ambiguous`` of them), ``no_fix``; ``callback_errors`` (callback raised or returned junk: answered
    no_fix); ``replies`` sent; ``send_errors``."""

    packets: int = 0
    rejected: int = 0
    fixes: int = 0
    ambiguous: int = 0
    no_fix: int = 0
    callback_errors: int = 0
    replies: int = 0
    send_errors: int = 0


class SimTwoBridge:
    """UDP server between a SimTwo script and a localizer callback (see the module docstring).

    ``serve()`` runs the loop in the calling thread until ``stop()``; ``start()`` runs it in a thread.
    ``latencies`` keeps the last 100k packet-in to reply-out times (s, from ``recvfrom`` returning to
    ``sendto`` returning).  ``on_pose(scan, reply)`` is called after each answered sweep (logging);
    its errors are logged and ignored.  ``reply_on_reject`` answers a malformed packet with
    ``nan nan nan no_fix 0 rejected`` instead of silence.
    """

    def __init__(self, localize_callback: LocalizeCallback, fmt="thesis", model: Optional[LidarModel] = None,
                 listen: Tuple[str, int] = ("127.0.0.1", DEFAULT_PORT),
                 reply_to: Optional[Tuple[str, int]] = None,
                 on_pose: Optional[Callable[[Scan, PoseReply], None]] = None,
                 reply_on_reject: bool = False, clock: Callable[[], float] = time.time,
                 poll_timeout: float = 0.05, rcvbuf: int = 1 << 21):
        self.model = model or lidar_preset("simtwo")
        self.fmt = packet_format(fmt, n_rays=self.model.n_rays) if isinstance(fmt, str) else fmt
        if self.fmt.n_rays != self.model.n_rays:
            raise ValueError(f"packet format {self.fmt.name!r} has {self.fmt.n_rays} rays, LiDAR model "
                             f"{self.model.name!r} {self.model.n_rays}")
        self.localize = localize_callback
        self.on_pose = on_pose
        self.reply_to = reply_to
        self.reply_on_reject = reply_on_reject
        self.clock = clock
        self.counters = BridgeCounters()
        self.latencies: collections.deque = collections.deque(maxlen=100_000)
        self.last_reply: Optional[PoseReply] = None
        self.last_rejection: str = ""
        self._stop = threading.Event()
        self._thread: Optional[threading.Thread] = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass
        self.sock.bind(listen)
        self.sock.settimeout(poll_timeout)

    @property
    def address(self) -> Tuple[str, int]:
        return self.sock.getsockname()

    def handle(self, packet: bytes) -> Optional[bytes]:
        """Process one datagram; the reply bytes, or None for a rejected packet (when not answered)."""
        c = self.counters
        c.packets += 1
        stamp = self.clock()
        try:
            sweep = self.fmt.parse(packet)
            scan = sweep.to_scan(self.model, stamp)
        except PacketError as exc:
            c.rejected += 1
            self.last_rejection = str(exc)
            if c.rejected <= 10 or c.rejected % 1000 == 0:
                log.warning("SimTwo bridge: rejected packet #%d (%d bytes): %s", c.rejected, len(packet), exc)
            return b"nan nan nan no_fix 0 rejected\n" if self.reply_on_reject else None
        try:
            reply = self.localize(scan, sweep.encoders, sweep.truth)
            if not isinstance(reply, PoseReply):
                raise TypeError(f"localize callback returned {type(reply).__name__}, not PoseReply")
            line = reply.to_line()
        except Exception as exc:  # a failing localizer must not take the bridge down
            c.callback_errors += 1
            if c.callback_errors <= 10 or c.callback_errors % 1000 == 0:
                log.error("SimTwo bridge: localize callback failed (#%d): %r", c.callback_errors, exc)
            reply = PoseReply.no_fix()
            line = reply.to_line()
        if reply.status == "no_fix":
            c.no_fix += 1
        else:
            c.fixes += 1
            c.ambiguous += reply.status == "ambiguous"
        self.last_reply = reply
        if self.on_pose is not None:
            try:
                self.on_pose(scan, reply)
            except Exception as exc:
                log.error("SimTwo bridge: on_pose failed: %r", exc)
        return line

    def serve(self) -> None:
        """Receive, answer, repeat until ``stop()``."""
        sock = self.sock
        while not self._stop.is_set():
            try:
                packet, addr = sock.recvfrom(65536)
            except socket.timeout:
                continue
            except OSError as exc:
                if self._stop.is_set():
                    break
                log.error("SimTwo bridge: receive failed: %s", exc)
                continue
            t_in = time.perf_counter()
            line = self.handle(packet)
            if line is None:
                continue
            try:
                sock.sendto(line, self.reply_to or addr)
                self.counters.replies += 1
                self.latencies.append(time.perf_counter() - t_in)
            except OSError as exc:
                self.counters.send_errors += 1
                log.warning("SimTwo bridge: reply to %s failed: %s", self.reply_to or addr, exc)

    def start(self) -> "SimTwoBridge":
        self._stop.clear()
        self._thread = threading.Thread(target=self.serve, name="simtwo-bridge", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def close(self) -> None:
        self.stop()
        self.sock.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    def status_line(self) -> str:
        c = self.counters
        last = self.last_reply
        pose = "-" if last is None or last.status == "no_fix" else f"{last.x:.3f},{last.y:.3f},{last.theta:.3f}"
        lat = ""
        if self.latencies:
            a = np.asarray(self.latencies) * 1e3
            lat = f" p50={np.percentile(a, 50):.2f}ms p99={np.percentile(a, 99):.2f}ms"
        return (f"packets={c.packets} fixes={c.fixes} ambiguous={c.ambiguous} no_fix={c.no_fix} "
                f"rejected={c.rejected} errors={c.callback_errors} replies={c.replies} last={pose}{lat}")


# ----------------------------------------------------------------------------------------------
# Replay client
# ----------------------------------------------------------------------------------------------

class ReplayClient:
    """Plays SimTwo's side: sends packets to a bridge and collects the reply lines.

    ``request(packet)`` sends one and waits up to ``timeout`` for the reply: ``(PoseReply or None,
    round-trip s)``; stale replies left from earlier timeouts are drained first (``stale``).
    ``replay(packets, rate_hz)`` does that for each packet, paced at ``rate_hz`` (None: back to back).
    ``send(packet)`` sends without waiting (for packets that get no answer).
    """

    def __init__(self, target: Tuple[str, int] = ("127.0.0.1", DEFAULT_PORT),
                 bind: Tuple[str, int] = ("127.0.0.1", 0), timeout: float = 1.0):
        self.target = target
        self.timeout = timeout
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(bind)
        self.stale = 0
        self.lost = 0
        self.bad_replies = 0

    @property
    def address(self) -> Tuple[str, int]:
        return self.sock.getsockname()

    def send(self, packet: bytes) -> None:
        self.sock.sendto(packet, self.target)

    def _drain(self) -> None:
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recvfrom(65536)
                self.stale += 1
        except (BlockingIOError, InterruptedError):
            pass
        finally:
            self.sock.setblocking(True)

    def recv_reply(self, timeout: Optional[float] = None) -> Optional[PoseReply]:
        self.sock.settimeout(self.timeout if timeout is None else timeout)
        try:
            data, _ = self.sock.recvfrom(65536)
        except socket.timeout:
            return None
        try:
            return PoseReply.parse(data)
        except PacketError:
            self.bad_replies += 1
            return None

    def request(self, packet: bytes) -> Tuple[Optional[PoseReply], float]:
        self._drain()
        t0 = time.perf_counter()
        self.send(packet)
        rep = self.recv_reply()
        rtt = time.perf_counter() - t0
        if rep is None:
            self.lost += 1
        return rep, rtt

    def replay(self, packets: Sequence[bytes], rate_hz: Optional[float] = None) -> List[Tuple[Optional[PoseReply], float]]:
        out = []
        t_next = time.perf_counter()
        for p in packets:
            if rate_hz:
                dt = t_next - time.perf_counter()
                if dt > 0:
                    time.sleep(dt)
                t_next += 1.0 / rate_hz
            out.append(self.request(p))
        return out

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------------------------
# A stand-alone bridge for checking a SimTwo script's packets (no localizer: echoes ground truth)
# ----------------------------------------------------------------------------------------------

def echo_truth_callback(scan: Scan, encoders, truth) -> PoseReply:
    """A stand-in localizer: answers the packet's ground truth as the pose (``no_fix`` without one).
    For checking a scene's packets and the script's reply parsing, not for localization."""
    if truth is None:
        return PoseReply.no_fix()
    n = int(np.count_nonzero(np.isfinite(scan.normalized_ranges())))
    return PoseReply(truth[0], truth[1], truth[2], "ok", 0, (f"rays={n}",))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m beaconloc.live.simtwo",
                                 description="SimTwo UDP bridge with a ground-truth echo callback "
                                             "(checks a scene's packets; no localizer)")
    ap.add_argument("--format", default="thesis", choices=["thesis", "lines", "binary"])
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, default=DEFAULT_PORT)
    ap.add_argument("--status-every", type=float, default=2.0, help="seconds between status lines")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    bridge = SimTwoBridge(echo_truth_callback, fmt=args.format, listen=(args.host, args.port))
    print(f"SimTwo bridge ({args.format}) listening on {bridge.address[0]}:{bridge.address[1]}", flush=True)
    bridge.start()
    try:
        while True:
            time.sleep(args.status_every)
            print(bridge.status_line(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        bridge.close()
    return 0


__all__ = ["PacketError", "Sweep", "PacketFormat", "packet_format", "PoseReply", "BridgeCounters",
           "SimTwoBridge", "ReplayClient", "echo_truth_callback", "DEFAULT_PORT", "BINARY_MAGIC"]

if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
