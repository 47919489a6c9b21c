"""Live localization: the bodies of ``beaconloc simtwo`` (UDP bridge) and ``beaconloc x4`` (serial LiDAR).

Both run the single-scan :class:`beaconloc.pipeline.localizer.Localizer` on each sweep with the previous ``ok``
fix as the prior (its covariance grown by the settings' motion uncertainty) - or, for SimTwo packets
that carry wheel encoder counts (``--tracker auto``), the EKF tracker (:class:`LiveTracker`) - write one POSES.csv row
per sweep (``beaconloc.io.formats.PosesWriter``, DESIGN.md's columns plus ``n_hypotheses,n_detections``
and, when the packets carry ground truth, ``x_true,y_true,theta_true``) and show a rich status line
on stderr.

:class:`LiveLocalizer` holds that state. Its ``tracker`` hook is ``tracker(scan, fix, odometry) -> Fix``
(called after each single-scan fix with the packet's encoder counts or None; the fix it returns is the
one written, replied and used as the next prior); a :class:`LiveTracker` replaces the single-scan step
altogether: the EKF with :class:`EncoderOdometry` integrating the counts.

``run_simtwo`` serves UDP (``beaconloc.live.simtwo.SimTwoBridge``) until Ctrl-C, ``max_packets`` packets
(good or malformed) or ``timeout`` seconds without a packet.  The reply is
``x y theta status n_beacons`` (pose of the robot base in the map frame).  Defaults reproduce the
thesis's scene: the Robot@Factory Lite map, the ``simtwo`` LiDAR turned by pi
(``sensors.THESIS_T_BASE_LASER``: ray 0 along the robot's +x) and the ``thesis`` text packet.

``run_x4`` reads a YDLIDAR X4 (``beaconloc.live.x4.X4Driver``), turns each revolution into a scan of the
``ydlidar-x4`` preset (``x4.revolution_to_scan``), localizes it and optionally records the scans to
MCAP (topic ``/scan``) for ``beaconloc localize``; it stops on Ctrl-C, after ``max_scans`` scans or
when the device is silent for ``idle_timeout`` seconds.  Bad bytes and packets are counted
(``X4Parser.counters``).
"""
from __future__ import annotations

import logging
import math
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Tuple

import numpy as np

from beaconloc.io.formats import PosesWriter
from beaconloc.model.maps import check_initial_pose, load_map
from beaconloc.model.scan import Scan
from beaconloc.model.sensors import LidarModel, lidar_preset
from beaconloc.pipeline.localizer import Fix, Localizer, LocalizerSettings, VelocityEstimate

log = logging.getLogger(__name__)

__all__ = ["LiveLocalizer", "PoseLog", "parse_host_port", "simtwo_lidar", "run_simtwo", "run_x4",
           "simulated_sweeps", "X4_TOPIC", "DEFAULT_MAP"]

DEFAULT_MAP = "robot-at-factory-lite"
X4_TOPIC = "/scan"
Tracker = Callable[[Scan, Fix, Optional[np.ndarray]], Fix]


def _cov_ok(cov) -> bool:
    """A 3x3 covariance: finite, symmetric (numpy.allclose(c, c.T, rtol=1e-9, atol=1e-15)) and positive
    semi-definite (smallest eigenvalue >= -1e-12 max(1, max |c_ij|)). Scalar fast path: a symmetrised
    matrix whose leading minors are all > 0 is positive definite; otherwise the eigenvalues decide."""
    c = np.asarray(cov, float)
    if c.shape != (3, 3):
        return False
    v = c.ravel().tolist()
    if not all(math.isfinite(e) for e in v):
        return False
    for i, j in ((1, 3), (2, 6), (5, 7)):      # (0, 1), (0, 2), (1, 2) against their mirror
        a, b = v[i], v[j]
        if not (abs(a - b) <= 1e-15 + 1e-9 * abs(b) and abs(b - a) <= 1e-15 + 1e-9 * abs(a)):
            return False
    s00, s11, s22 = v[0], v[4], v[8]
    s01, s02, s12 = 0.5 * (v[1] + v[3]), 0.5 * (v[2] + v[6]), 0.5 * (v[5] + v[7])
    m2 = s00 * s11 - s01 * s01
    m3 = s00 * (s11 * s22 - s12 * s12) - s01 * (s01 * s22 - s12 * s02) + s02 * (s01 * s12 - s11 * s02)
    if s00 > 0 and m2 > 0 and m3 > 0:
        return True
    return bool(np.linalg.eigvalsh(0.5 * (c + c.T)).min() >= -1e-12 * max(1.0, max(abs(e) for e in v)))


class EncoderOdometry:
    """Cumulative wheel encoder counts of a differential drive -> T_odom_base, one sample at a time.

    ``counts[left]``, ``counts[right]``: encoder counts (ticks) of the left and right wheels; the arcs
    d_l, d_r = (delta counts) * 2 pi r / ticks_per_rev of the nominal ``robot`` (``beaconloc.pipeline.ekf.DiffDrive``)
    move the pose by the midpoint rule (``beaconloc.sim.robot.integrate_arcs``). ``counter_bits`` (e.g. 16):
    counters that wrap at 2^bits; a jump of more than half the range is taken as a wrap."""

    def __init__(self, robot=None, left: int = 0, right: int = 1, counter_bits: Optional[int] = None):
        from beaconloc.pipeline.ekf import DiffDrive

        self.robot = robot or DiffDrive()
        self.left, self.right = int(left), int(right)
        self.counter_bits = counter_bits
        self.last = None
        self.pose = np.zeros(3)

    def _delta(self, now: float, before: float) -> float:
        d = now - before
        if self.counter_bits:
            span = float(2 ** self.counter_bits)
            d = (d + span / 2) % span - span / 2
        return d

    def update(self, counts) -> Optional[np.ndarray]:
        """The odometry pose after these counts, or None when they are unusable (too few, not finite)."""
        c = np.asarray(counts, float).reshape(-1)
        if c.size <= max(self.left, self.right):
            return None
        now = (float(c[self.left]), float(c[self.right]))
        if not (math.isfinite(now[0]) and math.isfinite(now[1])):
            return None
        if self.last is not None:
            dl = self._delta(now[0], self.last[0]) * self.robot.tick_left
            dr = self._delta(now[1], self.last[1]) * self.robot.tick_right
            # one step of beaconloc.sim.robot.integrate_arcs (midpoint rule), in scalars
            x0, y0, th0 = (float(v) for v in self.pose)
            d, dth = 0.5 * (dl + dr), (dr - dl) / self.robot.wheel_base
            mid = th0 + 0.5 * dth
            w = (th0 + dth + math.pi) % (2 * math.pi)      # robot.wrap: (-pi, pi]
            w = (w + 2 * math.pi if w <= 0.0 else w) - math.pi
            self.pose = np.array([x0 + d * math.cos(mid), y0 + d * math.sin(mid), w])
        self.last = now
        return self.pose.copy()


class LiveTracker:
    """The EKF tracker (``beaconloc.pipeline.tracker.Tracker``) fed one scan at a time, with the wheel encoder
    counts that came with it (``EncoderOdometry``) or, without them, its constant-velocity model.
    The counts are taken as read at the end of the sweep (``stamp + scan_period``)."""

    def __init__(self, beacon_map, lidar: LidarModel, settings: Optional[LocalizerSettings] = None,
                 initial_pose=None, encoders: Optional[EncoderOdometry] = None, systematic: float = 0.01):
        from beaconloc.pipeline.tracker import OdometryTrack, Tracker, TrackerSettings

        self.encoders = encoders or EncoderOdometry()
        self.track = OdometryTrack(np.zeros((0, 6)))
        # the EKF's motion model on the same wheel geometry as the encoder odometry
        ts = TrackerSettings(localizer=settings or LocalizerSettings(), systematic=systematic,
                             robot=self.encoders.robot)
        self.tracker = Tracker(beacon_map, lidar, ts, odometry=self.track, initial_pose=initial_pose)
        self.period = float(lidar.scan_period)

    def __call__(self, scan: Scan, fix: Optional[Fix], odometry) -> Fix:
        if odometry is not None:
            pose = self.encoders.update(odometry)
            if pose is not None and (len(self.track) == 0 or scan.stamp + self.period >= self.track.t[-1]):
                self.track.append(scan.stamp + self.period, *pose)
        row = self.tracker.step(scan)
        ok = row.status != "no_fix"
        return Fix(row.stamp, row.pose if ok else np.full(3, np.nan), row.cov if ok else np.full((3, 3), np.nan),
                   row.status, int(row.n_beacons), int(row.n_hypotheses), int(row.n_detections),
                   "tracker", None, np.zeros(0, int))


class LiveLocalizer:
    """A stream of scans -> fixes; each ``ok`` fix (or the initial pose) is the prior of the next scan.

    ``tracker``: optional ``tracker(scan, fix, odometry) -> Fix`` hook (see the module docstring).
    A fix whose covariance is not finite and positive semi-definite is turned into ``no_fix`` (counted
    in ``bad_covariance``, logged): it would poison the next scan's prior gate."""

    def __init__(self, localizer: Localizer, initial_pose=None, tracker: Optional[Tracker] = None,
                 carry_prior: bool = True):
        self.localizer = localizer
        self.carry_prior = carry_prior  # False: every scan on its own (--tracker none)
        self.tracker = tracker
        self.prior = None if initial_pose is None else np.asarray(initial_pose, float).reshape(3)
        if self.prior is not None and not np.isfinite(self.prior).all():
            raise ValueError(f"initial pose must be finite, got {initial_pose!r}")
        self.prior_cov = None if self.prior is None else localizer.initial_prior_cov()
        self.bad_covariance = 0  # fixes dropped because their covariance was not finite / PSD
        # with a prior chain, the fixes' velocity deskews the next scan, as localize --tracker prior
        self.velocity = VelocityEstimate(localizer.settings) if carry_prior else None

    def step(self, scan: Scan, odometry: Optional[np.ndarray] = None) -> Fix:
        if isinstance(self.tracker, LiveTracker):   # the EKF does its own detection and association
            fix = self.tracker(scan, None, odometry)
        else:
            u, S_u = self.velocity.current() if self.velocity is not None else (None, None)
            fix = self.localizer.localize(scan, self.prior, self.prior_cov, u, S_u)
            if self.tracker is not None:
                fix = self.tracker(scan, fix, odometry)
        if fix.has_pose and not _cov_ok(fix.cov):
            # a pose whose covariance is not a covariance cannot be trusted (nor gate the next scan)
            self.bad_covariance += 1
            if self.bad_covariance <= 10:
                log.warning("scan at %.6f: %s fix with an invalid covariance (eigenvalues %s): written as no_fix",
                            fix.stamp, fix.status, np.linalg.eigvalsh(np.nan_to_num(fix.cov)).tolist())
            fix = Fix(fix.stamp, np.full(3, np.nan), np.full((3, 3), np.nan), "no_fix", 0, fix.n_hypotheses,
                      fix.n_detections, fix.source, fix.detections, fix.beacon_of_detection)
        if self.velocity is not None and not isinstance(self.tracker, LiveTracker):
            self.velocity.update(fix)
        if fix.status == "ok" and self.carry_prior:
            self.prior, self.prior_cov = fix.pose.copy(), fix.cov + self.localizer.motion_cov()
        return fix


class PoseLog:
    """POSES.csv rows for live fixes (``with_truth``: the ``x_true,y_true,theta_true`` columns)."""

    def __init__(self, path, with_truth: bool = False):
        self.with_truth = with_truth
        cols = ("n_hypotheses", "n_detections") + (("x_true", "y_true", "theta_true") if with_truth else ())
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.writer = PosesWriter(path, extra_columns=cols, atomic=False)  # rows visible as they come
        self.last_stamp = -math.inf

    def write(self, fix: Fix, truth: Optional[Tuple[float, float, float]] = None,
              stamp: Optional[float] = None) -> None:
        s = fix.stamp if stamp is None else stamp
        s = max(float(s), self.last_stamp)  # a host clock stepping back must not stop the log
        self.last_stamp = s
        extra = {"n_hypotheses": fix.n_hypotheses, "n_detections": fix.n_detections}
        if self.with_truth and truth is not None:
            extra.update(x_true=float(truth[0]), y_true=float(truth[1]), theta_true=float(truth[2]))
        if fix.has_pose:
            self.writer.write(s, *fix.pose, fix.cov[0, 0], fix.cov[1, 1], fix.cov[2, 2], fix.n_beacons,
                              fix.status, **extra)
        else:
            self.writer.write(s, status="no_fix", n_beacons=0, **extra)

    def close(self) -> None:
        self.writer.close()


def parse_host_port(text: str, what: str) -> Tuple[str, int]:
    """'HOST:PORT' (or ':PORT' / 'PORT' for 127.0.0.1) -> (host, port); ValueError if malformed."""
    host, sep, port = str(text).rpartition(":")
    if not sep:
        host, port = "", text
    try:
        p = int(port)
    except ValueError:
        p = -1
    if not 0 <= p <= 65535:
        raise ValueError(f"{what}: expected HOST:PORT with a port 0..65535, got {text!r}")
    return (host or "127.0.0.1", p)


def simtwo_lidar(preset: str = "simtwo", laser_mount=None, n_rays: Optional[int] = None,
                 angle_min: Optional[float] = None, angle_increment: Optional[float] = None) -> LidarModel:
    """The bridge's LiDAR: ``preset`` with the thesis's mounting (ray 0 along +x) unless
    ``laser_mount`` is given, and optional ray count / fan overrides for another ranger2d."""
    from beaconloc.model.sensors import THESIS_T_BASE_LASER

    model = lidar_preset(preset)
    mount = THESIS_T_BASE_LASER if laser_mount is None else tuple(float(v) for v in laser_mount)
    changes = {"T_base_laser": mount}
    if n_rays is not None:
        if not 3 <= int(n_rays) <= 65535:
            raise ValueError(f"--rays must be 3..65535, got {n_rays}")
        changes["n_rays"] = int(n_rays)
        if angle_increment is None and angle_min is None and preset == "simtwo":
            changes["angle_increment"] = 2 * math.pi / (int(n_rays) - 1)  # SimTwo: both ends point back
    if angle_min is not None:
        if not math.isfinite(angle_min):
            raise ValueError("--angle-min must be finite")
        changes["angle_min"] = float(angle_min)
    if angle_increment is not None:
        if not (math.isfinite(angle_increment) and angle_increment != 0):
            raise ValueError("--angle-increment must be finite and non-zero")
        changes["angle_increment"] = float(angle_increment)
    return model.with_(**changes)


class _NoLive:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, _renderable) -> None:
        pass


def _status_live(con, text: str, enabled: bool):
    """A rich Live status line on ``con`` (or a do-nothing stand-in when disabled)."""
    if not enabled:
        return _NoLive()
    from rich.live import Live
    from rich.text import Text

    return Live(Text(text), console=con, refresh_per_second=4, transient=False)


def _console():
    from rich.console import Console

    return Console(stderr=True)


@dataclass
class SimtwoResult:
    counters: dict
    latency_ms: dict
    rows: int
    out: Optional[Path]
    interrupted: bool = False
    summary: str = ""


def _fix_reply(fix: Fix):
    from beaconloc.live.simtwo import PoseReply

    if not fix.has_pose:
        return PoseReply.no_fix(0)
    return PoseReply(float(fix.pose[0]), float(fix.pose[1]), float(fix.pose[2]), fix.status, int(fix.n_beacons))


def run_simtwo(map_name: str = DEFAULT_MAP, lidar: Optional[LidarModel] = None, fmt="thesis",
               listen: Tuple[str, int] = ("127.0.0.1", 9810), reply_to: Optional[Tuple[str, int]] = None,
               initial_pose=None, out: Optional[Path] = None, max_packets: Optional[int] = None,
               timeout: Optional[float] = None, settings: Optional[LocalizerSettings] = None,
               tracker: Optional[Tracker] = None, status: bool = True,
               on_ready: Optional[Callable[[Tuple[str, int]], None]] = None, tracker_mode: str = "prior",
               clock: str = "receive", odom_error: float = 0.01,
               encoders: Optional[EncoderOdometry] = None) -> SimtwoResult:
    """Serve the SimTwo bridge with the real localizer (see the module docstring).

    ``tracker_mode``: ``prior`` (single scans, the previous fix as prior), ``none`` (every sweep on its
    own, nothing carried over), ``ekf`` (``LiveTracker``: the
    EKF with the packets' wheel encoders when they carry them, else its constant-velocity model) or
    ``auto`` (ekf when the packet format has an encoder line). ``clock``: ``receive`` stamps a sweep
    with the host clock at arrival minus one scan period (the sweep was measured before it was sent);
    ``sweeps`` with packet count x scan period (a simulator not running in real time, replays)."""
    from rich.text import Text

    from beaconloc.live.simtwo import SimTwoBridge, packet_format

    if max_packets is not None and max_packets < 1:
        raise ValueError(f"--max-packets must be at least 1, got {max_packets}")
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        raise ValueError(f"--timeout must be a positive number of seconds, got {timeout}")
    m = load_map(map_name)
    check_initial_pose(m, initial_pose)
    model = lidar or simtwo_lidar()
    pf = packet_format(fmt, n_rays=model.n_rays) if isinstance(fmt, str) else fmt
    if tracker_mode not in ("none", "prior", "ekf", "auto"):
        raise ValueError(f"--tracker: expected auto, ekf, prior or none, got {tracker_mode!r}")
    if clock not in ("receive", "sweeps"):
        raise ValueError(f"--clock: expected receive or sweeps, got {clock!r}")
    if not (odom_error >= 0):
        raise ValueError(f"--odom-error must be >= 0, got {odom_error}")
    use_ekf = tracker is None and (tracker_mode == "ekf" or (tracker_mode == "auto" and "encoders" in pf.fields))
    if use_ekf:
        tracker = LiveTracker(m, model, settings, initial_pose, encoders, systematic=odom_error)
    if tracker_mode == "none" and initial_pose is not None:
        raise ValueError("--initial-pose is a prior carried into the stream; --tracker none uses none "
                         "(use --tracker prior, ekf or auto)")
    live_loc = LiveLocalizer(Localizer(m, model, settings), initial_pose, tracker,
                             carry_prior=tracker_mode != "none")
    period = float(model.scan_period)
    if clock == "sweeps":
        n_sweeps = [0]

        def bridge_clock() -> float:
            n_sweeps[0] += 1
            return (n_sweeps[0] - 1) * period
    else:
        def bridge_clock() -> float:
            return time.time() - period
    plog = PoseLog(out, with_truth="truth" in pf.fields) if out is not None else None

    def localize(scan, encoders, truth):
        try:
            fix = live_loc.step(scan, encoders)
        except Exception:
            if plog is not None:  # one row per answered sweep, even when the localizer failed
                plog.write(Fix(scan.stamp, np.full(3, np.nan), np.full((3, 3), np.nan), "no_fix", 0, 0, 0,
                               "none"), truth)
            raise
        if plog is not None:
            plog.write(fix, truth)
        return _fix_reply(fix)

    bridge = SimTwoBridge(localize, fmt=pf, model=model, listen=listen, reply_to=reply_to, clock=bridge_clock)
    con = _console()
    addr = bridge.address
    con.print(f"SimTwo bridge: {pf.name} packets of {model.n_rays} rays on {addr[0]}:{addr[1]}, map {m.name}, "
              f"T_base_laser {tuple(round(v, 6) for v in model.T_base_laser)}"
              + (f", replies to {reply_to[0]}:{reply_to[1]}" if reply_to else "") + " (Ctrl-C stops)",
              highlight=False)
    interrupted = False
    try:  # from the bridge's start on: a Ctrl-C as soon as it answers is a clean stop
        bridge.start()
        if on_ready is not None:
            on_ready(addr)
        last_n, last_t = 0, time.monotonic()
        with _status_live(con, bridge.status_line(), status) as live:
            while True:
                time.sleep(0.05)  # few wake-ups: the bridge thread keeps the GIL to itself
                now = time.monotonic()
                n = bridge.counters.packets
                if n != last_n:
                    last_n, last_t = n, now
                if max_packets is not None and n >= max_packets:
                    break
                if timeout is not None and now - last_t >= timeout:
                    break
                live.update(Text(bridge.status_line()))
            bridge.stop()
            live.update(Text(bridge.status_line()))
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bridge.close()
        if plog is not None:
            plog.close()
    c = bridge.counters
    lat = np.asarray(bridge.latencies) * 1e3
    latency = ({"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
                "max": float(lat.max())} if lat.size else {})
    summary = (f"{c.packets} packets: {c.fixes} fixes ({c.ambiguous} ambiguous), {c.no_fix} no_fix, "
               f"{c.rejected} rejected" + (f" (last: {bridge.last_rejection})" if c.rejected else "")
               + (f", {c.callback_errors} localizer errors" if c.callback_errors else "")
               + (f", {live_loc.bad_covariance} fixes dropped (invalid covariance)" if live_loc.bad_covariance else "")
               + (f"; latency p50 {latency['p50']:.2f} ms p99 {latency['p99']:.2f} ms" if latency else "")
               + (f" -> {out}" if out is not None else ""))
    return SimtwoResult(dict(c.__dict__), latency, plog.writer.n_rows if plog else 0, out, interrupted, summary)


# ----------------------------------------------------------------------------------------------
# X4
# ----------------------------------------------------------------------------------------------

@dataclass
class X4Result:
    scans: int
    counts: dict
    parser: dict
    out: Optional[Path]
    record: Optional[Path]
    interrupted: bool = False
    summary: str = ""
    fixes: list = field(default_factory=list)


class _McapRecorder:
    """``/scan`` to MCAP: a path ending in ``.mcap`` becomes one bare MCAP file (readable by
    ``beaconloc localize``); any other path a ROS 2 bag folder."""

    def __init__(self, path: Path):
        from beaconloc.io.recording import RecordingWriter

        self.path = Path(path)
        if self.path.exists():
            raise ValueError(f"{self.path}: already exists; choose a new path for the recording")
        self.bare = self.path.suffix.lower() == ".mcap"
        self.folder = self.path.with_name(self.path.name + ".tmpbag") if self.bare else self.path
        if self.folder.exists():
            raise ValueError(f"{self.folder}: already exists")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.w = RecordingWriter(self.folder, storage="mcap").open()

    def write(self, scan: Scan) -> None:
        self.w.write_scan(X4_TOPIC, scan, frame_id="laser")

    def close(self) -> None:
        self.w.close()
        if self.bare and self.folder.exists():
            files = sorted(self.folder.glob("*.mcap"))
            if len(files) == 1:
                files[0].replace(self.path)
                shutil.rmtree(self.folder)
            else:
                log.warning("recording left as the bag folder %s", self.folder)


def run_x4(port: str, map_name: str = DEFAULT_MAP, out: Optional[Path] = None, record: Optional[Path] = None,
           laser_mount=(0.0, 0.0, 0.0), initial_pose=None, max_scans: Optional[int] = None,
           angle_offset: float = 0.0, idle_timeout: float = 2.0, settings: Optional[LocalizerSettings] = None,
           tracker: Optional[Tracker] = None, status: bool = True, serial_factory=None,
           keep_fixes: bool = False) -> X4Result:
    """Live localization from a YDLIDAR X4 on ``port`` (see the module docstring)."""
    from rich.text import Text

    from beaconloc.live.x4 import X4Driver, X4Error, revolution_to_scan

    if max_scans is not None and max_scans < 1:
        raise ValueError(f"--max-scans must be at least 1, got {max_scans}")
    m = load_map(map_name)
    check_initial_pose(m, initial_pose)
    model = lidar_preset("ydlidar-x4").with_(T_base_laser=tuple(float(v) for v in laser_mount))
    live_loc = LiveLocalizer(Localizer(m, model, settings), initial_pose, tracker)
    con = _console()
    drv = X4Driver(port, model=model, angle_offset=angle_offset, serial_factory=serial_factory)
    counts = {"ok": 0, "ambiguous": 0, "no_fix": 0}
    plog = rec = None
    interrupted = False
    n = 0
    fixes = []
    last_pose = "-"

    def line() -> str:
        pc = drv.parser.counters
        return (f"scans={n} ok={counts['ok']} ambiguous={counts['ambiguous']} no_fix={counts['no_fix']} "
                f"bad_packets={pc.bad_packets} garbage_bytes={pc.garbage_bytes} last={last_pose}")

    try:
        drv.open()
        plog = PoseLog(out) if out is not None else None
        rec = _McapRecorder(record) if record is not None else None
        drv.start()
        con.print(f"X4 on {port}: map {m.name}, T_base_laser {tuple(model.T_base_laser)}"
                  + (f", recording {record}" if record else "") + " (Ctrl-C stops)", highlight=False)
        with _status_live(con, line(), status) as live:
            for rev in drv.revolutions(idle_timeout=idle_timeout):
                scan = revolution_to_scan(rev, model, angle_offset=angle_offset)
                if rec is not None:
                    rec.write(scan)
                fix = live_loc.step(scan)
                n += 1
                counts[fix.status] += 1
                if fix.has_pose:
                    last_pose = f"{fix.pose[0]:.3f},{fix.pose[1]:.3f},{fix.pose[2]:.3f}"
                if plog is not None:
                    plog.write(fix)
                if keep_fixes:
                    fixes.append(fix)
                live.update(Text(line()))
                if max_scans is not None and n >= max_scans:
                    break
    except KeyboardInterrupt:
        interrupted = True
    except X4Error as e:
        raise ValueError(f"X4 on {port}: {e}") from None
    except OSError as e:  # serial.SerialException is an OSError: a missing or busy device
        raise ValueError(f"X4 on {port}: {e}") from None
    finally:
        try:
            drv.close()
        finally:
            if plog is not None:
                plog.close()
            if rec is not None:
                rec.close()
    pc = drv.parser.counters
    parser = dict(pc.__dict__, bad_packets=pc.bad_packets)
    summary = (f"{n} scans: ok {counts['ok']}, ambiguous {counts['ambiguous']}, no_fix {counts['no_fix']}; "
               f"bad packets {pc.bad_packets}, garbage bytes {pc.garbage_bytes}"
               + (f", {live_loc.bad_covariance} fixes dropped (invalid covariance)" if live_loc.bad_covariance else "")
               + (f" -> {out}" if out is not None else "") + (f", recorded {record}" if record else ""))
    return X4Result(n, counts, parser, out, record, interrupted, summary, fixes)


# ----------------------------------------------------------------------------------------------
# Simulated sweeps (benchmarks, tests, demos without SimTwo)
# ----------------------------------------------------------------------------------------------

def simulated_sweeps(n: int, map_name: str = DEFAULT_MAP, lidar: Optional[LidarModel] = None,
                     seconds: Optional[float] = None, seed: int = 0, with_encoders: bool = False):
    """``n`` sweeps of a robot driving a figure eight in the map's field, simulated by
    ``beaconloc.sim.scenarios.run`` with the LiDAR's noise: a list of ``simtwo.Sweep`` (ranges in SimTwo's
    ray order, NaN = no return, ``truth`` = T_map_base at the sweep's stamp) and the (n, 4) truth.
    ``with_encoders``: each sweep carries the cumulative wheel encoder counts ``[left, right, 0, 0]``
    (realistic odometry errors) read at the end of the sweep, as a SimTwo script sends them."""
    from beaconloc.live.simtwo import Sweep
    from beaconloc.sim.scenarios import run
    from beaconloc.sim.simulator import World

    model = lidar or simtwo_lidar()
    m = load_map(map_name)
    secs = seconds if seconds is not None else (n + 1) * model.scan_period
    from beaconloc.sim.robot import DiffDriveRobot
    from beaconloc.sim.simulate import REALISTIC_ODOMETRY

    sim = run(World.from_map(m), model, DiffDriveRobot(errors=REALISTIC_ODOMETRY), seconds=secs, seed=seed)
    if len(sim.scans) < n:
        raise ValueError(f"simulated {len(sim.scans)} sweeps, asked for {n}")
    out = []
    for k in range(n):
        r = np.asarray(sim.scans[k].ranges, float).copy()
        r[~np.isfinite(r) | (r <= 0)] = np.nan
        truth = tuple(float(v) for v in sim.truth[k, 1:4])
        enc = None
        if with_encoders:
            t_end = sim.truth[k, 0] + model.scan_period
            enc = np.array([np.interp(t_end, sim.odometry[:, 0], sim.odometry[:, 1]),
                            np.interp(t_end, sim.odometry[:, 0], sim.odometry[:, 2]), 0.0, 0.0]).round()
        out.append(Sweep(r, enc, truth))
    return out, sim.truth[:n]
