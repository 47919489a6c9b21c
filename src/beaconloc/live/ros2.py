"""``beaconloc ros2``: a ROS 2 node over plain DDS (Cyclone DDS), a drop-in for Nav2's AMCL on beacon robots.

The node is a DDS participant speaking ROS 2's wire conventions (``rmw_cyclonedds_cpp``): topic ``/x`` is
the DDS topic ``rt/x``, the types are those of :mod:`beaconloc.live.ros2_msgs`. Per scan it localizes the
robot with the single-scan localizer or the EKF tracker and publishes what AMCL publishes.

Symbols (REP-103 / REP-105; metres, radians, seconds)
    T_a_b = (x, y, yaw)     frame b's pose in frame a (``header.frame_id -> child_frame_id`` of a transform)
    T_map_base              the fix of a scan at its stamp t (the first ray's time)
    T_odom_base(t)          odometry at t: ``/tf`` odom_frame -> base_frame, else ``/odom``, interpolated
                            (held for at most :data:`ODOM_HOLD` s past its last sample)
    T_map_odom              = T_map_base * T_odom_base(t)^-1, sent on ``/tf`` stamped t + transform_tolerance
    T_base_laser            the laser mount: ``/tf_static`` or ``/tf`` base_frame -> scan.header.frame_id,
                            else ``--laser-mount``; neither is an error naming both frames (the scan is
                            answered ``no_fix`` and the error shown in the status line and ``/diagnostics``)

Topics (QoS as ROS 2 drivers, tf2 and AMCL use them; ``docs/ros2.md``)
    in   scan_topic (sensor_msgs/LaserScan, best effort: matches best-effort and reliable drivers),
         odom_topic (nav_msgs/Odometry, best effort), /tf (reliable, depth 100), /tf_static (reliable,
         transient local), /initialpose (geometry_msgs/PoseWithCovarianceStamped, reliable)
    out  pose_topic (PoseWithCovarianceStamped, frame map_frame, stamp = the scan's; reliable, transient
         local, depth 1 like amcl_pose; only ``ok`` fixes), /tf (map_frame -> odom_frame, re-sent at every
         scan once known), /beaconloc/beacons (visualization_msgs/MarkerArray of the map's beacons,
         transient local), /beaconloc/detections (MarkerArray: the scan's detections in its frame),
         /beaconloc/hypotheses (PoseArray, map frame: the ok fix, or each pose of an ambiguous one),
         /diagnostics (diagnostic_msgs/DiagnosticArray: status ok/ambiguous/no_fix, beacons used, latency),
         services reinitialize_global_localization (std_srvs/Empty: forget the pose, localize globally) and
         set_initial_pose (nav2_msgs/SetInitialPose: as /initialpose), AMCL's two,
         ros_discovery_info (rmw_dds_common/ParticipantEntitiesInfo, no ``rt/`` prefix: the node's name and its
         readers and writers, for ``ros2 node list``; the Gid layout of ``ros_distro``)

Trackers: ``ekf`` (pipeline.tracker.Tracker fed T_odom_base), ``prior`` (single scans, the previous ``ok``
fix as the next prior), ``none`` (every scan on its own); default (``None``): ekf once odometry has arrived,
prior before. ``/initialpose`` restarts the tracker at that pose and covariance.

Network: with neither ``interface`` nor ``CYCLONEDDS_URI`` the participant is confined to loopback
(:data:`LOOPBACK_XML`: unicast discovery to 127.0.0.1, no multicast - ``lo`` has none here); a
``CYCLONEDDS_URI`` in the environment is used as it is; ``interface`` (name or address) binds that one
with Cyclone's default multicast discovery.

Latency: from the wake-up that found a scan ready to its pose and transform written (``time.perf_counter``).
A scan is ready when the odometry covers it - up to its last ray for the EKF, which deskews the sweep
with it; up to its stamp otherwise, for map -> odom - or when no odometry has been seen, or after
:data:`ODOM_WAIT` s; the wait is kept apart (``waits``; drivers stamp the first ray and publish after
the last, odometry at 50 Hz comes at most 20 ms after that).
"""
from __future__ import annotations

import logging
import math
import os
import re
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np

from beaconloc.io.tf import TFError, TransformBuffer, frame_name
from beaconloc.model.maps import check_initial_pose, load_map
from beaconloc.model.scan import Scan
from beaconloc.pipeline.localizer import Fix, Localizer, LocalizerSettings

log = logging.getLogger(__name__)

__all__ = ["Ros2Config", "Ros2Node", "Ros2Result", "TFError", "LOOPBACK_XML", "dds_config",
           "load_params", "run_ros2", "ODOM_HOLD", "TRACKERS"]

TRACKERS = ("ekf", "prior", "none")
#: What a LaserScan's header.stamp marks (``--scan-stamp``): ``first`` ray (sensor_msgs' convention) or ``last``.
SCAN_STAMPS = ("first", "last")
_NODE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_DISTRO = re.compile(r"[A-Za-z]+")
#: How long past its last sample odometry is held for a scan's T_odom_base (s): longer and map -> odom
#: would carry the robot's motion over the gap.
ODOM_HOLD = 0.1
#: How long a scan may wait for the odometry that covers it (s) before it is localized without.
ODOM_WAIT = 0.1
#: Seconds between two refreshes of the status line (rich's Live draws at 4 Hz).
STATUS_PERIOD = 0.25
#: Seconds of /tf history kept per frame (tf2's default buffer length).
TF_CACHE = 10.0

LOOPBACK_XML = ('<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/>'
                '</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery><Peers>'
                '<Peer address="127.0.0.1"/></Peers><ParticipantIndex>auto</ParticipantIndex>'
                '<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex></Discovery></Domain></CycloneDDS>')


def dds_config(interface: Optional[str] = None, environ=None) -> Tuple[Optional[str], str]:
    """(Cyclone DDS XML config or None for the environment's, a description). ``interface``: a network
    interface name (``eth0``) or address; none: ``CYCLONEDDS_URI`` when set, else loopback only."""
    env = os.environ if environ is None else environ
    if interface:
        import ipaddress

        try:
            ipaddress.ip_address(interface)
            attr = f'address="{interface}"'
        except ValueError:
            if not all(c.isalnum() or c in "-_.:@" for c in interface):
                raise ValueError(f"--interface: expected an interface name or address, got {interface!r}") from None
            attr = f'name="{interface}"'
        xml = (f'<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface {attr}/></Interfaces>'
               '</General></Domain></CycloneDDS>')
        return xml, f"interface {interface}"
    if env.get("CYCLONEDDS_URI"):
        return None, "CYCLONEDDS_URI"
    return LOOPBACK_XML, "loopback 127.0.0.1"


# ----------------------------------------------------------------------------------------------
# Transforms
# ----------------------------------------------------------------------------------------------

# A live stream's planar frame tree: beaconloc.io.tf.TransformBuffer with TF_CACHE s of history per edge
# and tf2's rule that a child's new parent replaces its edge.


def _name(frame: str) -> str:
    return frame_name(frame)


def _wrap1(a: float) -> float:
    """One angle wrapped to (-pi, pi] (beaconloc.io.tf.wrap on a float)."""
    w = (a + math.pi) % (2 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


def _compose(a, b) -> Tuple[float, float, float]:
    """T_a_c = T_a_b * T_b_c of two (x, y, yaw) (beaconloc.io.tf.compose on floats: numpy's per-call
    overhead on 3-vectors was 0.1 ms of each scan's path)."""
    ax, ay, at = (float(v) for v in a)
    bx, by, bt = (float(v) for v in b)
    c, s = math.cos(at), math.sin(at)
    return ax + c * bx - s * by, ay + s * bx + c * by, _wrap1(at + bt)


def _invert(a) -> Tuple[float, float, float]:
    """T_b_a from T_a_b (beaconloc.io.tf.invert on floats)."""
    ax, ay, at = (float(v) for v in a)
    c, s = math.cos(at), math.sin(at)
    return -(c * ax + s * ay), -(-s * ax + c * ay), _wrap1(-at)


def _tf_add(buf: TransformBuffer, parent, child, stamp, x, y, yaw, static: bool = False) -> bool:
    """:meth:`TransformBuffer.add`, False (nothing added) for a sample it refuses (not finite, a frame to itself)."""
    try:
        buf.add(parent, child, stamp, x, y, yaw, static)
    except TFError:
        return False
    return True


# ----------------------------------------------------------------------------------------------
# Configuration: options and AMCL's parameter file
# ----------------------------------------------------------------------------------------------

@dataclass
class Ros2Config:
    """The node's settings (CLI options; :func:`load_params` maps AMCL's parameter names onto them)."""

    map: str = "robot-at-factory-lite"
    domain_id: int = 0
    scan_topic: str = "/scan"
    odom_topic: str = "/odom"
    pose_topic: str = "/beaconloc/pose"
    beacons_topic: str = "/beaconloc/beacons"
    detections_topic: str = "/beaconloc/detections"
    hypotheses_topic: str = "/beaconloc/hypotheses"
    base_frame: str = "base_link"
    odom_frame: str = "odom"
    map_frame: str = "map"
    tracker: Optional[str] = None            # ekf | prior | none; None: ekf with odometry, else prior
    initial_pose: Optional[tuple] = None     # (x, y, yaw) in map_frame
    laser_mount: Optional[tuple] = None      # T_base_laser when /tf has none
    transform_tolerance: float = 1.0         # s: map -> odom is future-dated by this (AMCL's meaning)
    tf_broadcast: bool = True
    interface: Optional[str] = None
    range_sigma: Optional[float] = None
    lidar: Optional[str] = None              # LiDAR preset for the noise model (default: matched to the scan)
    odom_error: float = 0.01                 # EKF: systematic odometry error share
    node_name: str = "beaconloc"             # the ROS node name announced on ros_discovery_info
    scan_stamp: str = "first"                # what a LaserScan's stamp marks: its first ray (ROS) or its last
    scan_offset: float = 0.0                 # s added to every scan stamp after that (a driver's known delay)
    ros_distro: Optional[str] = None         # its Gid layout (humble: 24 bytes, later: 16); None: $ROS_DISTRO
    realtime_priority: Optional[int] = None  # SCHED_FIFO priority 1..99 of the node's threads; None: as started
    cpu_affinity: Optional[tuple] = None     # the CPUs the node's threads may run on; None: as started

    def check(self) -> "Ros2Config":
        if not (isinstance(self.domain_id, int) and 0 <= self.domain_id <= 232):
            raise ValueError(f"--domain-id: expected 0..232 (ROS 2's range), got {self.domain_id!r}")
        if self.tracker is not None and self.tracker not in TRACKERS:
            raise ValueError(f"--tracker: expected one of {', '.join(TRACKERS)}, got {self.tracker!r}")
        if self.tracker == "none" and self.initial_pose is not None:
            raise ValueError("--initial-pose is a prior carried into the stream; --tracker none uses none "
                             "(use --tracker prior or ekf)")
        if not (math.isfinite(self.transform_tolerance) and self.transform_tolerance >= 0):
            raise ValueError(f"--transform-tolerance: expected seconds >= 0, got {self.transform_tolerance}")
        if not (math.isfinite(self.odom_error) and self.odom_error >= 0):
            raise ValueError(f"--odom-error must be >= 0, got {self.odom_error}")
        for name in ("scan_topic", "odom_topic", "pose_topic"):
            v = getattr(self, name)
            if not v or any(c.isspace() for c in v) or v.strip("/") == "":
                raise ValueError(f"--{name.replace('_', '-')}: not a topic name: {v!r}")
        for name in ("base_frame", "odom_frame", "map_frame"):
            if not _name(getattr(self, name)):
                raise ValueError(f"--{name.replace('_', '-')}: empty frame name")
        if _name(self.map_frame) in (_name(self.odom_frame), _name(self.base_frame)):
            raise ValueError(f"--map-frame {self.map_frame!r} must differ from the odom and base frames")
        if not _NODE_NAME.fullmatch(self.node_name or ""):
            raise ValueError(f"--node-name: a ROS node name is letters, digits and underscores, not starting "
                             f"with a digit; got {self.node_name!r}")
        if self.scan_stamp not in SCAN_STAMPS:
            raise ValueError(f"--scan-stamp: expected one of {', '.join(SCAN_STAMPS)} (auto is for recordings: "
                             f"localize --scan-stamp auto learns the offset to give here), got {self.scan_stamp!r}")
        if not (math.isfinite(self.scan_offset) and abs(self.scan_offset) <= 1.0):
            raise ValueError(f"--scan-offset: expected seconds within +-1, got {self.scan_offset}")
        if self.ros_distro is not None and not _DISTRO.fullmatch(self.ros_distro):
            raise ValueError(f"--ros-distro: expected a distribution name such as humble or jazzy, "
                             f"got {self.ros_distro!r}")
        p = self.realtime_priority
        if p is not None and not (isinstance(p, int) and not isinstance(p, bool) and 1 <= p <= 99):
            raise ValueError(f"--realtime-priority: expected a SCHED_FIFO priority 1..99, got {p!r}")
        c = self.cpu_affinity
        if c is not None and (not c or not all(isinstance(k, int) and not isinstance(k, bool) and k >= 0 for k in c)):
            raise ValueError(f"--cpu-affinity: expected CPU numbers such as 1 or 2,3, got {c!r}")
        for name in ("initial_pose", "laser_mount"):
            v = getattr(self, name)
            if v is not None and (len(v) != 3 or not all(math.isfinite(float(e)) for e in v)):
                raise ValueError(f"--{name.replace('_', '-')}: expected X,Y,YAW (three finite numbers), got {v!r}")
        return self


#: AMCL parameter -> Ros2Config field (same meaning); initial_pose.{x,y,yaw} with set_initial_pose.
AMCL_PARAMS = {"base_frame_id": "base_frame", "odom_frame_id": "odom_frame", "global_frame_id": "map_frame",
               "scan_topic": "scan_topic", "transform_tolerance": "transform_tolerance",
               "tf_broadcast": "tf_broadcast"}
#: beaconloc's own parameters accepted in the same file.
OWN_PARAMS = {"map", "tracker", "laser_mount", "odom_topic", "pose_topic", "domain_id", "range_sigma", "lidar",
              "odom_error", "interface", "node_name", "ros_distro", "scan_stamp", "scan_offset", "realtime_priority",
              "cpu_affinity"}


def load_params(path) -> Tuple[dict, List[str]]:
    """A ROS 2 parameter YAML (``node: {ros__parameters: {...}}``, e.g. Nav2's nav2_params.yaml: its
    ``amcl`` section, else ``beaconloc``, else ``/**``, else the only node) or a flat mapping -> (Ros2Config
    field values, AMCL parameter names ignored because they have no meaning here). Bad YAML, a value of
    the wrong type or an unknown name that is not AMCL's is a ValueError naming the file and key."""
    import yaml

    p = Path(path)
    try:
        doc = yaml.safe_load(p.read_text())
    except OSError as e:
        raise ValueError(f"--params {p}: {e.strerror or e}") from None
    except yaml.YAMLError as e:
        raise ValueError(f"--params {p}: not YAML: {str(e).splitlines()[0]}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"--params {p}: expected a mapping of parameters, got {type(doc).__name__}")
    nodes = {k: v for k, v in doc.items() if isinstance(v, dict) and "ros__parameters" in v}
    if nodes:
        key = next((k for k in ("amcl", "beaconloc", "/**") if k in nodes), None)
        if key is None:
            if len(nodes) != 1:
                raise ValueError(f"--params {p}: no amcl or beaconloc node among {', '.join(map(str, nodes))}")
            key = next(iter(nodes))
        params = nodes[key]["ros__parameters"] or {}
        where = f"{p}: {key}.ros__parameters"
    else:
        params, where = doc, str(p)
    if not isinstance(params, dict):
        raise ValueError(f"--params {where}: expected a mapping")
    out, ignored = {}, []
    types = {f.name: f.type for f in fields(Ros2Config)}

    def num(k, v, integer=False):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
            raise ValueError(f"--params {where}.{k}: expected a {'whole ' if integer else ''}number, got {v!r}")
        return int(v) if integer else float(v)

    for k, v in params.items():
        if k in AMCL_PARAMS or k in OWN_PARAMS:
            name = AMCL_PARAMS.get(k, k)
            t = str(types[name])
            if name == "transform_tolerance" or name in ("range_sigma", "odom_error", "scan_offset"):
                v = num(k, v)
            elif name in ("domain_id", "realtime_priority"):
                v = num(k, v, integer=True)
            elif name == "tf_broadcast":
                if not isinstance(v, bool):
                    raise ValueError(f"--params {where}.{k}: expected true or false, got {v!r}")
            elif name == "cpu_affinity":
                v = [v] if isinstance(v, int) and not isinstance(v, bool) else v
                if not isinstance(v, (list, tuple)):
                    raise ValueError(f"--params {where}.{k}: expected a list of CPU numbers, got {v!r}")
                v = tuple(num(k, e, integer=True) for e in v)
            elif name == "laser_mount":
                if not (isinstance(v, (list, tuple)) and len(v) == 3):
                    raise ValueError(f"--params {where}.{k}: expected [x, y, yaw], got {v!r}")
                v = tuple(num(k, e) for e in v)
            elif "str" in t:
                if not isinstance(v, str):
                    raise ValueError(f"--params {where}.{k}: expected a string, got {v!r}")
            out[name] = v
        elif k in ("set_initial_pose", "initial_pose"):
            continue
        elif k in _AMCL_OTHER:
            ignored.append(k)
        else:
            raise ValueError(f"--params {where}.{k}: unknown parameter (AMCL's names with the same meaning: "
                             f"{', '.join(sorted(AMCL_PARAMS))}, set_initial_pose, initial_pose; beaconloc's: "
                             f"{', '.join(sorted(OWN_PARAMS))})")
    if params.get("set_initial_pose", False):
        ip = params.get("initial_pose") or {}
        if not isinstance(ip, dict):
            raise ValueError(f"--params {where}.initial_pose: expected a mapping x, y, z, yaw")
        out["initial_pose"] = tuple(num(f"initial_pose.{c}", ip.get(c, 0.0)) for c in ("x", "y", "yaw"))
    if "scan_topic" in out and not out["scan_topic"].startswith("/"):
        out["scan_topic"] = "/" + out["scan_topic"]   # AMCL's relative "scan" in the root namespace
    return out, ignored


#: Parameters of nav2_amcl that mean nothing to a beacon localizer (particles, laser and motion models).
_AMCL_OTHER = {"alpha1", "alpha2", "alpha3", "alpha4", "alpha5", "beam_skip_distance", "beam_skip_error_threshold",
               "beam_skip_threshold", "do_beamskip", "lambda_short", "laser_likelihood_max_dist", "laser_max_range",
               "laser_min_range", "laser_model_type", "max_beams", "max_particles", "min_particles",
               "pf_err", "pf_z", "recovery_alpha_fast", "recovery_alpha_slow", "resample_interval",
               "robot_model_type", "save_pose_rate", "sigma_hit", "update_min_a", "update_min_d", "z_hit",
               "z_max", "z_rand", "z_short", "use_sim_time", "always_reset_initial_pose", "first_map_only",
               "map_topic", "bond_disable_heartbeat_timeout", "introspection_mode"}


# ----------------------------------------------------------------------------------------------
# The localization engine behind the node
# ----------------------------------------------------------------------------------------------

class _Engine:
    """One LiDAR geometry + mount: the tracker (``ekf``) or the single-scan localizer (``prior``/``none``)."""

    def __init__(self, m, lidar, settings: LocalizerSettings, mode: str, odometry, initial_pose, initial_cov,
                 odom_error: float):
        from beaconloc.live.run import LiveLocalizer

        self.mode, self.lidar, self.map = mode, lidar, m
        self.detections = None
        if mode == "ekf":
            from beaconloc.pipeline.tracker import Tracker, TrackerSettings

            ts = TrackerSettings(localizer=settings, systematic=odom_error)
            self.tracker = Tracker(m, lidar, ts, odometry=odometry, initial_pose=initial_pose, initial_cov=initial_cov)
        else:
            self.live = LiveLocalizer(Localizer(m, lidar, settings), initial_pose, carry_prior=mode == "prior")
            if initial_pose is not None and initial_cov is not None:
                self.live.prior_cov = np.asarray(initial_cov, float)

    def step(self, scan: Scan) -> Fix:
        from beaconloc.live.run import _cov_ok

        if self.mode != "ekf":
            fix = self.live.step(scan)
            self.detections = fix.detections
            return fix
        self.detections = None
        row = self.tracker.step(scan)
        self.detections = self.tracker.last_detections    # for the markers
        ok = row.status != "no_fix" and _cov_ok(row.cov) and np.isfinite(row.pose).all()
        return Fix(row.stamp, row.pose if ok else np.full(3, np.nan), row.cov if ok else np.full((3, 3), np.nan),
                   row.status if ok else "no_fix", int(row.n_beacons) if ok else 0, int(row.n_hypotheses),
                   int(row.n_detections), "tracker")

    def hypotheses(self, scan: Optional[Scan]) -> list:
        """The poses (x, y, yaw) of an ambiguous fix's hypotheses, best first: the EKF's tracked ones, or
        for a single scan (``scan``) its global identification on the last fix's detections."""
        if self.mode == "ekf":
            return [h.ekf.pose for h in self.tracker.hyps]
        det = self.detections
        if scan is None or det is None or len(det) < 2:
            return []
        from beaconloc.pipeline.tracker import scan_observations

        try:
            return [h.pose for h in self.live.localizer.global_hypotheses(scan, scan_observations(det))]
        except ValueError:   # detections no identification takes (not finite): none to show
            return []

    def last_pose(self):
        if self.mode == "ekf":
            b = self.tracker.best     # (pose, cov) of the best hypothesis, or None (a property)
            return None if b is None else (b[0].copy(), b[1].copy())
        return None if self.live.prior is None else (self.live.prior.copy(), self.live.prior_cov.copy())


# ----------------------------------------------------------------------------------------------
# The node
# ----------------------------------------------------------------------------------------------

@dataclass
class Ros2Result:
    scans: int
    counts: dict
    latency_ms: dict
    interrupted: bool = False
    summary: str = ""
    errors: dict = field(default_factory=dict)


def _cov6(cov3: np.ndarray) -> List[float]:
    """The 6x6 row-major covariance of (x, y, z, roll, pitch, yaw) holding the 3x3 of (x, y, yaw)."""
    c = [0.0] * 36
    idx = (0, 1, 5)
    for i in range(3):
        for j in range(3):
            c[6 * idx[i] + idx[j]] = float(cov3[i, j])
    return c


def _cov3(cov6) -> np.ndarray:
    idx = (0, 1, 5)
    return np.array([[float(cov6[6 * i + j]) for j in idx] for i in idx])


class Ros2Node:
    """The node (module docstring). ``open()``, then ``spin_once()`` until done, then ``close()``;
    :func:`run_ros2` does it with the status line."""

    def __init__(self, cfg: Ros2Config, settings: Optional[LocalizerSettings] = None):
        self.cfg = cfg.check()
        self.map = load_map(cfg.map)
        check_initial_pose(self.map, cfg.initial_pose)
        self.settings = settings or LocalizerSettings(range_sigma=cfg.range_sigma)
        self.tf = TransformBuffer(cache_time=TF_CACHE, replace_parent=True)
        self.odom = TransformBuffer(cache_time=TF_CACHE, replace_parent=True)  # /odom: header.frame_id -> child_frame_id
        self.odom_source: Optional[str] = None   # 'odom' or 'tf': the one feeding the EKF
        from beaconloc.pipeline.tracker import OdometryTrack

        self.track = OdometryTrack(np.zeros((0, 6)))  # T_odom_base samples fed live (the EKF's odometry)
        self.engine: Optional[_Engine] = None
        self._engine_key = None
        self.initial = None if cfg.initial_pose is None else (np.asarray(cfg.initial_pose, float), None)
        self.counts = {"ok": 0, "ambiguous": 0, "no_fix": 0}
        self.errors: Dict[str, int] = {}
        self.last_error = ""
        self.latencies: List[float] = []       # s: from a scan's being ready (arrived, odometry in) to its pose out
        self.setups: List[float] = []         # s: the same for the scans that built a localizer (not in latencies)
        self.waits: List[float] = []           # s: from a scan's arrival to its being ready (waiting for odometry)
        self.cpu: List[float] = []             # s: this thread's CPU time over each latency (the rest: other processes ran)
        self._pending: list = []               # (LaserScan_, arrival, first ray's Time_) waiting for odometry
        self.n_scans = 0
        self.last_fix: Optional[Fix] = None
        self.last_tf: Optional[np.ndarray] = None  # T_map_odom
        self._last_diag = -math.inf
        self._last_status = None
        self.mode = cfg.tracker
        self.config_source = ""
        self._opened = False

    # -- DDS -------------------------------------------------------------------------------------
    def open(self) -> "Ros2Node":
        from cyclonedds.core import (
            InstanceState,
            Policy,
            Qos,
            ReadCondition,
            SampleState,
            ViewState,
            WaitSet,
        )
        from cyclonedds.domain import Domain, DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        from beaconloc.live import ros2_msgs as M

        xml, self.config_source = dds_config(self.cfg.interface)
        self._domain = Domain(self.cfg.domain_id, xml) if xml is not None else None
        # USER_DATA "enclave=/;" as rmw_cyclonedds_cpp announces its participants (the ROS 2 graph reads it)
        dp = self.participant = DomainParticipant(self.cfg.domain_id, qos=Qos(Policy.Userdata(b"enclave=/;")))

        def topic(name, typ):
            return Topic(dp, "rt/" + name.lstrip("/"), typ)

        rel = Policy.Reliability.Reliable(duration(milliseconds=100))
        be = Policy.Reliability.BestEffort
        vol, tl = Policy.Durability.Volatile, Policy.Durability.TransientLocal
        keep = Policy.History.KeepLast
        self._readers = {
            "scan": DataReader(dp, topic(self.cfg.scan_topic, M.LaserScan_), Qos(be, vol, keep(20))),
            "odom": DataReader(dp, topic(self.cfg.odom_topic, M.Odometry_), Qos(be, vol, keep(200))),
            # /tf without this participant's own map -> odom (each would be read back and decoded to be skipped)
            "tf": DataReader(dp, topic("/tf", M.TFMessage_), Qos(rel, vol, keep(100), Policy.IgnoreLocal.Participant)),
            "tf_static": DataReader(dp, topic("/tf_static", M.TFMessage_), Qos(rel, tl, keep(100))),
            "initialpose": DataReader(dp, topic("/initialpose", M.PoseWithCovarianceStamped_), Qos(rel, vol, keep(10))),
        }
        # AMCL's two services (rmw_cyclonedds_cpp's request/reply topics; services QoS: reliable, volatile, 10)
        srv = Qos(rel, vol, keep(10))
        self._services = {}
        for name, req, rep in (("reinitialize_global_localization", M.EmptyRequest_, M.EmptyResponse_),
                               ("set_initial_pose", M.SetInitialPoseRequest_, M.SetInitialPoseResponse_)):
            self._readers[name] = DataReader(dp, Topic(dp, f"rq/{name}Request", req), srv)
            self._services[name] = (DataWriter(dp, Topic(dp, f"rr/{name}Reply", rep), srv), rep)
        self._w_pose = DataWriter(dp, topic(self.cfg.pose_topic, M.PoseWithCovarianceStamped_), Qos(rel, tl, keep(1)))
        self._w_tf = DataWriter(dp, topic("/tf", M.TFMessage_), Qos(rel, vol, keep(100)))
        self._w_beacons = DataWriter(dp, topic(self.cfg.beacons_topic, M.MarkerArray_), Qos(rel, tl, keep(1)))
        self._w_det = DataWriter(dp, topic(self.cfg.detections_topic, M.MarkerArray_), Qos(rel, vol, keep(5)))
        self._w_hyp = DataWriter(dp, topic(self.cfg.hypotheses_topic, M.PoseArray_), Qos(rel, vol, keep(1)))
        self._w_diag = DataWriter(dp, topic("/diagnostics", M.DiagnosticArray_), Qos(rel, vol, keep(10)))
        self._types = {"scan": M.LaserScan_, "odom": M.Odometry_, "tf": M.TFMessage_, "tf_static": M.TFMessage_,
                       "initialpose": M.PoseWithCovarianceStamped_,
                       "reinitialize_global_localization": M.EmptyRequest_,
                       "set_initial_pose": M.SetInitialPoseRequest_}
        from beaconloc.live import ros2_cdr

        self._cdr, self._raw = ros2_cdr, ros2_cdr.RawIO()
        self._announce(dp, Topic, DataWriter, Qos(rel, tl, keep(1)))
        self._ws = WaitSet(dp)
        mask = SampleState.Any | ViewState.Any | InstanceState.Any
        self._conds = [ReadCondition(r, mask) for r in self._readers.values()]
        for c in self._conds:
            self._ws.attach(c)
        self._duration = duration
        self.M = M
        self._opened = True
        self._publish_beacons()
        return self

    def _announce(self, dp, Topic, DataWriter, qos) -> None:
        """Name this participant's node on ``ros_discovery_info`` (rmw_dds_common/ParticipantEntitiesInfo:
        the participant's Gid, the node's name and namespace and the Gids of its readers and writers), as
        every ROS 2 participant does, so that ``ros2 node list`` and ``ros2 node info`` show it. The topic has
        no ``rt/`` prefix; QoS reliable, transient local, depth 1 (``rmw_cyclonedds_cpp``)."""
        from beaconloc.live import ros2_msgs as M

        distro = self.cfg.ros_distro or os.environ.get("ROS_DISTRO", "").strip() or "jazzy"
        Gid, NodeInfo, ParticipantInfo = M.discovery_types(M.gid_bytes(distro))
        n = len(Gid().data)

        def gid(entity):
            return Gid(data=list(entity.guid.bytes) + [0] * (n - 16))

        self.discovery_info = ParticipantInfo(gid=gid(dp), node_entities_info_seq=[NodeInfo(
            node_namespace="/", node_name=self.cfg.node_name,
            reader_gid_seq=[gid(r) for r in self._readers.values()],
            writer_gid_seq=[gid(w) for w in (self._w_pose, self._w_tf, self._w_beacons, self._w_det, self._w_hyp,
                                              self._w_diag,
                                              *(w for w, _ in self._services.values()))])])
        self._w_discovery = DataWriter(dp, Topic(dp, "ros_discovery_info", ParticipantInfo), qos)
        self._w_discovery.write(self.discovery_info)

    def close(self) -> None:
        if not self._opened:
            return
        self._opened = False
        for w in (self._w_pose, self._w_tf):   # the last pose and map -> odom delivered (reliable) before leaving
            try:
                w.wait_for_acks(self._duration(seconds=0.25))
            except Exception:   # no reader, or one gone: nothing to wait for
                pass
        try:
            for c in self._conds:
                self._ws.detach(c)
        except Exception:   # the participant is going away anyway
            pass
        self._readers = {}
        self._ws = self._conds = None
        self._w_pose = self._w_tf = self._w_beacons = self._w_det = self._w_hyp = self._w_diag = None
        self._w_discovery = None
        self._services = {}
        self.participant = self._domain = None

    def matched(self) -> Dict[str, int]:
        """Writers matched by each reader (scan, odom, tf, ...)."""
        out = {}
        for k, r in self._readers.items():
            try:
                out[k] = len(r.get_matched_publications())
            except Exception:
                out[k] = -1
        return out

    def _take(self, name: str) -> list:
        """The valid samples waiting on reader ``name``, decoded (ros2_cdr: direct XCDR1 decoders)."""
        return self._raw.take(self._readers[name], self._types[name])

    def spin_once(self, timeout: float = 0.1) -> int:
        """Wait up to ``timeout`` s for data, handle all of it; the number of scans answered. A scan waits
        (at most :data:`ODOM_WAIT` s) for the odometry that covers it (see :meth:`_ready`)."""
        self._ws.wait(self._duration(seconds=min(timeout, 0.005) if self._pending else timeout))
        woke, self._woke_cpu = time.perf_counter(), time.thread_time()
        for msg in self._take("tf_static"):
            self._on_tf(msg, static=True)
        for msg in self._take("tf"):
            self._on_tf(msg, static=False)
        for msg in self._take("odom"):
            self._on_odom(msg)
        for msg in self._take("initialpose"):
            self._on_initialpose(msg)
        for msg in self._take("set_initial_pose"):
            self._on_initialpose(msg.pose, "set_initial_pose")
            self._reply("set_initial_pose", msg)
        for msg in self._take("reinitialize_global_localization"):
            self._reinitialize()
            self._reply("reinitialize_global_localization", msg)
        scans = self._take("scan")
        scans.sort(key=lambda m: (m.header.stamp.sec, m.header.stamp.nanosec))
        self._pending.extend((m, woke, self._first_ray_stamp(m)) for m in scans)
        done = 0
        while self._pending:
            msg, arrived, first = self._pending[0]
            if not self._ready(msg, first) and woke - arrived < ODOM_WAIT:
                break
            self._pending.pop(0)
            self.waits.append(woke - arrived)
            self._on_scan(msg, woke, first)
            done += 1
        return done

    def _ready(self, msg, first) -> bool:
        """Whether the odometry covers the scan (``first``: its first ray's time): up to its last ray for the
        EKF, which deskews the sweep with it (``tracker.last_ray_time``, the same float the tracker tests: a
        scan answered as soon as it is ready is deskewed on the odometry, not on the tracked velocity),
        up to its first ray otherwise (map -> odom); always when no odometry has been seen."""
        from beaconloc.live.ros2_msgs import stamp_of
        from beaconloc.pipeline.tracker import last_ray_time

        if self.odom_source is None or not len(self.track):
            return True
        t = stamp_of(first)
        if (self.cfg.tracker or "ekf") == "ekf" and msg.time_increment > 0:
            return self.track.t[-1] >= last_ray_time(t, float(msg.time_increment), len(msg.ranges))
        return self.track.t[-1] >= t - 1e-6

    # -- inputs ----------------------------------------------------------------------------------
    def _error(self, kind: str, message: str) -> None:
        n = self.errors[kind] = self.errors.get(kind, 0) + 1
        self.last_error = message
        if n <= 3 or n % 100 == 0:
            log.warning("%s (%d times)", message, n)

    def _on_tf(self, msg, static: bool) -> None:
        from beaconloc.live.ros2_msgs import stamp_of, yaw_of

        odom, base = _name(self.cfg.odom_frame), _name(self.cfg.base_frame)
        for t in msg.transforms:
            parent, child = _name(t.header.frame_id), _name(t.child_frame_id)
            if parent == _name(self.cfg.map_frame) and child == odom:
                continue   # our own map -> odom coming back
            tr, q = t.transform.translation, t.transform.rotation
            stamp, yaw = stamp_of(t.header.stamp), yaw_of(q)
            if not _tf_add(self.tf, parent, child, stamp, tr.x, tr.y, yaw, static):
                self._error("bad_tf", f"/tf{'_static' if static else ''}: transform {parent} -> {child} not usable")
                continue
            if not static and parent == odom and child == base:
                self._odometry_sample("tf", stamp, tr.x, tr.y, yaw)

    def _on_odom(self, msg) -> None:
        from beaconloc.live.ros2_msgs import stamp_of, yaw_of

        p = msg.pose.pose
        stamp, yaw = stamp_of(msg.header.stamp), yaw_of(p.orientation)
        parent = _name(msg.header.frame_id) or _name(self.cfg.odom_frame)
        child = _name(msg.child_frame_id) or _name(self.cfg.base_frame)
        if not _tf_add(self.odom, parent, child, stamp, p.position.x, p.position.y, yaw):
            self._error("bad_odom", f"{self.cfg.odom_topic}: odometry at {stamp:.6f} s not usable")
            return
        self._odometry_sample("odom", stamp, p.position.x, p.position.y, yaw)

    def _odometry_sample(self, source: str, stamp, x, y, yaw) -> None:
        from beaconloc.pipeline.tracker import OdometryTrack

        if self.odom_source is None:
            self.odom_source = source
        if source != self.odom_source:
            return
        if len(self.track) and stamp < self.track.t[-1]:
            self._error("odom_out_of_order", f"odometry from {source} at {stamp:.6f} s is older than the last")
            return
        self.track.append(stamp, x, y, yaw)
        if len(self.track) > 4096:   # bounded memory: keep the last TF_CACHE s of samples
            t = self.track.t
            keep = t >= t[-1] - TF_CACHE
            cols = [c[keep] for c in self.track.columns()]
            self.track = OdometryTrack(np.column_stack([t[keep], *cols, np.zeros((int(keep.sum()), 2))]))
            if self.engine is not None and self.engine.mode == "ekf":
                self.engine.tracker.odometry = self.track

    def _reply(self, service: str, request) -> None:
        """Answer a service request: the reply carries the request's client GUID half and sequence number."""
        writer, reply = self._services[service]
        writer.write(reply(request_guid=request.request_guid, request_seq=request.request_seq))

    def _reinitialize(self) -> None:
        """``reinitialize_global_localization`` (AMCL's service): forget the pose; the next scan is localized
        globally, with no prior (until then map -> odom keeps its last value)."""
        self.initial = None
        self.engine, self._engine_key = None, None
        log.info("global localization reinitialized")

    def _on_initialpose(self, msg, source: str = "/initialpose") -> None:
        """RViz's ``/initialpose`` or the ``set_initial_pose`` service (a PoseWithCovarianceStamped in the map
        frame): restart the tracker at that pose, with its covariance when it is a usable one."""
        from beaconloc.live.ros2_msgs import yaw_of

        frame = _name(msg.header.frame_id)
        if frame not in ("", _name(self.cfg.map_frame)):
            self._error("initialpose_frame", f"{source} in frame {frame!r}, not {self.cfg.map_frame!r}: ignored")
            return
        p = msg.pose.pose
        pose = np.array([p.position.x, p.position.y, yaw_of(p.orientation)])
        cov = _cov3(msg.pose.covariance)
        from beaconloc.live.run import _cov_ok

        if not np.isfinite(pose).all():
            self._error("initialpose_bad", f"{source}: pose not finite: ignored")
            return
        if not (_cov_ok(cov) and np.all(np.diag(cov) > 0)):
            cov = None
        if self.mode == "none" or self.cfg.tracker == "none":
            self._error("initialpose_none", f"{source} ignored: --tracker none carries no prior")
            return
        self.initial = (pose, cov)
        self.engine, self._engine_key = None, None   # restart at the given pose with the next scan
        log.info("initial pose %s from %s", pose.round(4).tolist(), source)

    # -- a scan ----------------------------------------------------------------------------------
    def _mount(self, frame: str, stamp: float) -> Optional[tuple]:
        base = _name(self.cfg.base_frame)
        if frame == base:
            return (0.0, 0.0, 0.0)
        try:
            return tuple(float(v) for v in self.tf.lookup(base, frame, stamp, tolerance=math.inf))
        except TFError as e:
            if self.cfg.laser_mount is not None:
                return tuple(float(v) for v in self.cfg.laser_mount)
            self._error("no_laser_mount", f"no laser mount: no transform {base} -> {frame} on /tf_static or /tf "
                        f"({e}) and no --laser-mount; publish it or give --laser-mount X,Y,YAW")
            return None

    def _odom_base(self, stamp: float) -> Optional[np.ndarray]:
        odom, base = _name(self.cfg.odom_frame), _name(self.cfg.base_frame)
        if odom == base:
            return np.zeros(3)
        why = None    # the first lookup error of a buffer holding both frames, else /tf's missing frame
        for buf in (self.tf, self.odom):    # /tf first: the tree Nav2 uses
            if base not in buf or odom not in buf:   # (without raising and catching a TFError per scan)
                continue
            try:
                return buf.lookup(odom, base, stamp, tolerance=ODOM_HOLD)
            except TFError as e:
                why = why or str(e)
        if why is None:
            why = (f"no frame {odom if odom not in self.tf else base!r} in the transforms; frames: "
                   f"{', '.join(self.tf.frames()) or '(none)'}")
        self._error("no_odom", f"no {odom} -> {base} at the scan's stamp {stamp:.6f} s on /tf or "
                    f"{self.cfg.odom_topic} ({why}): map -> odom not updated")
        return None

    def _engine_for(self, scan: Scan, mount) -> _Engine:
        from beaconloc.io.sources import lidar_for

        key = (scan.n_rays, scan.angle_min, scan.angle_increment, scan.range_min, scan.range_max,
               scan.time_increment, scan.scan_time, tuple(round(v, 6) for v in mount))
        mode = self.cfg.tracker or ("ekf" if len(self.track) >= 2 else "prior")
        if self.engine is not None and key == self._engine_key and mode == self.engine.mode:
            return self.engine
        start = self.initial
        if start is None and self.engine is not None:
            start = self.engine.last_pose()   # a new geometry, mount or mode: carry the pose over
        if mode == "none":
            start = None
        lidar = lidar_for(scan, mount, self.cfg.range_sigma, self.cfg.lidar)
        self.engine = _Engine(self.map, lidar, self.settings, mode, self.track if mode == "ekf" else None,
                              None if start is None else start[0], None if start is None else start[1],
                              self.cfg.odom_error)
        self.initial = None
        self._engine_key, self.mode = key, mode
        return self.engine

    def _first_ray_stamp(self, msg):
        """The scan's first ray's time as a Time_ (the pose and TF are stamped with it, to the nanosecond):
        its stamp, moved back by the sweep with ``--scan-stamp last`` (``pipeline.scan_time.sweep_offset``; a
        scan with no timing fields is an error counted and shown, and moved by ``--scan-offset`` alone),
        then by ``--scan-offset``."""
        off = self.cfg.scan_offset
        if self.cfg.scan_stamp == "last":
            from beaconloc.pipeline.scan_time import sweep_offset

            try:
                off += sweep_offset(len(msg.ranges), msg.time_increment, msg.scan_time)
            except ValueError as e:
                self._error("scan_stamp", f"{self.cfg.scan_topic}: {e}")
        shift = int(round(off * 1e9))
        if not shift:
            return msg.header.stamp
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec + shift
        return self.M.Time_(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def _on_scan(self, msg, woke: float, stamp_msg) -> None:
        """Localize one scan (``stamp_msg``: its first ray's time, :meth:`_first_ray_stamp`) and publish."""
        from beaconloc.live.ros2_msgs import stamp_of

        M = self.M
        stamp = stamp_of(stamp_msg)
        frame = _name(msg.header.frame_id)
        self.n_scans += 1
        fix, built, scan = None, False, None
        try:
            scan = Scan(stamp, np.asarray(msg.ranges, np.float32), float(msg.angle_min), float(msg.angle_increment),
                        float(msg.range_min), float(msg.range_max), float(msg.time_increment), float(msg.scan_time),
                        np.asarray(msg.intensities, np.float32), frame or "laser")
            mount = self._mount(frame, stamp)
            if mount is not None:
                engine = self.engine
                fix = self._engine_for(scan, mount).step(scan)
                built = self.engine is not engine
        except ValueError as e:   # a scan no LiDAR can produce, out of order, ...
            self._error("bad_scan", f"{self.cfg.scan_topic}: scan at {stamp:.6f} s: {e}")
        if fix is None:
            fix = Fix(stamp, np.full(3, np.nan), np.full((3, 3), np.nan), "no_fix", 0, 0, 0, "none")
        self.counts[fix.status] += 1
        self.last_fix = fix
        out = []
        if fix.status == "ok":
            pose = M.PoseWithCovarianceStamped_(
                header=M.Header_(stamp=stamp_msg, frame_id=self.cfg.map_frame),
                pose=M.PoseWithCovariance_(pose=M.Pose_(position=M.Point_(float(fix.pose[0]), float(fix.pose[1]), 0.0),
                                                        orientation=M.quaternion(float(fix.pose[2]))),
                                           covariance=_cov6(fix.cov)))
            self._raw.write(self._w_pose, pose, self._cdr.encode_pose)
            T_odom_base = self._odom_base(stamp)
            if T_odom_base is not None:
                self.last_tf = np.array(_compose(tuple(fix.pose), _invert(tuple(T_odom_base))))
        if self.cfg.tf_broadcast and self.last_tf is not None:
            t = self.last_tf
            out.append(M.TransformStamped_(
                header=M.Header_(stamp=M.time_msg(stamp + self.cfg.transform_tolerance), frame_id=self.cfg.map_frame),
                child_frame_id=self.cfg.odom_frame,
                transform=M.Transform_(translation=M.Vector3_(float(t[0]), float(t[1]), 0.0),
                                       rotation=M.quaternion(float(t[2])))))
            self._raw.write(self._w_tf, M.TFMessage_(transforms=out), self._cdr.encode_tf)
        if built:     # the scan that built the localizer for this LiDAR (once, and after /initialpose)
            self.setups.append(time.perf_counter() - woke)
        else:
            self.latencies.append(time.perf_counter() - woke)
            self.cpu.append(time.thread_time() - self._woke_cpu)
        if len(self.latencies) > 100000:
            del self.latencies[:50000], self.waits[:50000], self.cpu[:50000]
        self._publish_detections(msg, fix)
        self._publish_hypotheses(stamp_msg, fix, scan)
        self._publish_diagnostics(stamp_msg, fix)

    # -- markers and diagnostics -----------------------------------------------------------------
    def _publish_beacons(self) -> None:
        M = self.M
        markers = []
        for k, b in enumerate(self.map.beacons):
            d = max(2 * float(b.radius), 0.02)
            markers.append(M.Marker_(header=M.Header_(frame_id=self.cfg.map_frame), ns="beacons", id=int(b.id),
                                     type=3, action=0,  # CYLINDER, ADD
                                     pose=M.Pose_(position=M.Point_(float(b.x), float(b.y), 0.25)),
                                     scale=M.Vector3_(d, d, 0.5), color=M.ColorRGBA_(0.1, 0.6, 1.0, 0.8)))
            markers.append(M.Marker_(header=M.Header_(frame_id=self.cfg.map_frame), ns="beacon_ids", id=int(b.id),
                                     type=9, action=0, text=str(b.id),   # TEXT_VIEW_FACING
                                     pose=M.Pose_(position=M.Point_(float(b.x), float(b.y), 0.6)),
                                     scale=M.Vector3_(0.0, 0.0, 0.15), color=M.ColorRGBA_(1.0, 1.0, 1.0, 1.0)))
        self._w_beacons.write(M.MarkerArray_(markers=markers))

    def _publish_detections(self, msg, fix: Fix) -> None:
        M = self.M
        det = self.engine.detections if self.engine is not None else None
        pts = [] if det is None else [M.Point_(float(x), float(y), 0.0) for x, y in zip(det.x, det.y)]
        marker = M.Marker_(header=M.Header_(stamp=msg.header.stamp, frame_id=msg.header.frame_id), ns="detections",
                           id=0, type=7, action=0,   # SPHERE_LIST, ADD
                           pose=M.Pose_(), scale=M.Vector3_(0.08, 0.08, 0.08),
                           color=M.ColorRGBA_(1.0, 0.5, 0.0, 1.0) if fix.status == "ok" else M.ColorRGBA_(1.0, 0.0, 0.0, 1.0),
                           points=pts)
        self._w_det.write(M.MarkerArray_(markers=[marker]))

    def _publish_hypotheses(self, stamp_msg, fix: Fix, scan: Optional[Scan]) -> None:
        """The scan's candidate poses T_map_base on ``hypotheses_topic`` (geometry_msgs/PoseArray in the map
        frame, AMCL's particle cloud for beacons): ``ok``: the fix; ``ambiguous``: every pose that explains
        the scan as well (the EKF's hypotheses; for single scans, the scan's global identification:
        ``scan``: the scan, None when it could not be read), so RViz shows where "2D Pose Estimate" should point;
        ``no_fix``: none."""
        M = self.M
        poses = []
        if fix.status == "ok":
            poses = [fix.pose]
        elif fix.status == "ambiguous" and self.engine is not None:
            poses = self.engine.hypotheses(scan)
        self._w_hyp.write(M.PoseArray_(header=M.Header_(stamp=stamp_msg, frame_id=self.cfg.map_frame), poses=[
            M.Pose_(position=M.Point_(float(p[0]), float(p[1]), 0.0), orientation=M.quaternion(float(p[2])))
            for p in poses]))

    def _publish_diagnostics(self, stamp_msg, fix: Fix) -> None:
        M = self.M
        now = time.monotonic()
        if fix.status == self._last_status and now - self._last_diag < 1.0:
            return
        self._last_diag, self._last_status = now, fix.status
        lat = self.latency_ms()
        level = {"ok": 0, "ambiguous": 1, "no_fix": 2}[fix.status]
        message = fix.status if fix.status != "no_fix" or not self.last_error else f"no_fix: {self.last_error}"
        values = [("status", fix.status), ("beacons_used", str(fix.n_beacons)),
                  ("detections", str(fix.n_detections)), ("hypotheses", str(fix.n_hypotheses)),
                  ("tracker", str(self.mode)), ("scans", str(self.n_scans))] + \
                 [(k, str(v)) for k, v in self.counts.items()] + \
                 [("latency_ms_last", f"{lat.get('last', math.nan):.3f}"), ("latency_ms_p99", f"{lat.get('p99', math.nan):.3f}")]
        st = M.DiagnosticStatus_(level=level, name="beaconloc: localization", message=message,
                                 hardware_id=self.map.name, values=[M.KeyValue_(k, v) for k, v in values])
        self._w_diag.write(M.DiagnosticArray_(header=M.Header_(stamp=stamp_msg), status=[st]))

    def latency_ms(self) -> dict:
        if not self.latencies:
            return {}
        lat = np.asarray(self.latencies[-10000:]) * 1e3
        wait = np.asarray(self.waits[-10000:]) * 1e3
        cpu = np.asarray(self.cpu[-10000:]) * 1e3
        return {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)), "max": float(lat.max()),
                "last": float(lat[-1]), "wait_p99": float(np.percentile(wait, 99)) if wait.size else 0.0,
                "cpu_p50": float(np.percentile(cpu, 50)) if cpu.size else math.nan,
                "cpu_p99": float(np.percentile(cpu, 99)) if cpu.size else math.nan}

    def status_line(self) -> str:
        c, lat = self.counts, self.latency_ms()
        f = self.last_fix
        pose = "-" if f is None or not f.has_pose else f"{f.pose[0]:.3f},{f.pose[1]:.3f},{f.pose[2]:.3f}"
        return (f"scans={self.n_scans} ok={c['ok']} ambiguous={c['ambiguous']} no_fix={c['no_fix']} "
                f"tracker={self.mode or '-'} last={pose}"
                + (f" p99={lat['p99']:.2f}ms" if lat else "")
                + (f" error: {self.last_error}" if self.last_error and (f is None or f.status == "no_fix") else ""))


def _threads() -> List[int]:
    """The thread ids of this process (Linux: /proc/self/task; elsewhere just this one, 0)."""
    try:
        return [int(t) for t in os.listdir("/proc/self/task")]
    except OSError:
        return [0]


def _for_each_thread(get, put, put_back):
    """``put(tid)`` on every thread of this process (a thread that ended meanwhile skipped) -> a function
    that gives each changed thread still running its setting ``get(tid)`` had before (``put_back(tid,
    value)``). A PermissionError undoes the threads already changed and propagates."""
    old = {}

    def undo() -> None:
        for tid, v in old.items():
            try:
                put_back(tid, v)
            except OSError:
                pass
    try:
        for tid in _threads():
            try:
                before = get(tid)
                put(tid)
            except ProcessLookupError:
                continue
            old[tid] = before
    except PermissionError:
        undo()
        raise
    return undo


def set_realtime(priority: int):
    """Put every thread of this process under SCHED_FIFO at ``priority`` (1..99), as ``chrt -a -f`` does;
    threads started afterwards (Cyclone DDS's receive and timer threads, created when the node opens)
    inherit it. A scan then preempts every ordinary process at once instead of queueing behind them on a
    busy computer (the LiDAR driver, Nav2, a compiler). Returns a function that puts the threads back.
    Refused (no CAP_SYS_NICE and no rtprio limit), or not Linux: ValueError saying how to permit it,
    nothing changed."""
    if not hasattr(os, "sched_setscheduler"):
        raise ValueError("--realtime-priority: SCHED_FIFO is a Linux scheduling policy; not available here")
    try:
        return _for_each_thread(lambda t: (os.sched_getscheduler(t), os.sched_getparam(t).sched_priority),
                                lambda t: os.sched_setscheduler(t, os.SCHED_FIFO, os.sched_param(priority)),
                                lambda t, v: os.sched_setscheduler(t, v[0], os.sched_param(v[1])))
    except PermissionError:
        raise ValueError(f"--realtime-priority {priority}: the system refused SCHED_FIFO (it needs CAP_SYS_NICE "
                         f"or an rtprio limit of at least {priority}: `ulimit -r`, a line `<user> - rtprio 98` in "
                         f"/etc/security/limits.conf; or start the node under `chrt -f {priority}`)") from None


def set_affinity(cpus):
    """Pin every thread of this process to the CPUs ``cpus`` (as ``taskset -a -p``); threads started
    afterwards inherit it. A node kept on one core finds its code and data still in that core's caches
    at the next scan. Returns a function that puts the threads back. A CPU this process may not use
    (``os.sched_getaffinity``: cgroup, container), or not Linux: ValueError naming the allowed ones,
    nothing changed."""
    if not hasattr(os, "sched_setaffinity"):
        raise ValueError("--cpu-affinity: CPU affinity is set through Linux's sched_setaffinity; not available here")
    want, allowed = set(cpus), os.sched_getaffinity(0)
    if not want <= allowed:
        raise ValueError(f"--cpu-affinity: CPU {', '.join(map(str, sorted(want - allowed)))} not available to this "
                         f"process (it may use {', '.join(map(str, sorted(allowed)))})")
    return _for_each_thread(os.sched_getaffinity, lambda t: os.sched_setaffinity(t, want), os.sched_setaffinity)


def run_ros2(cfg: Ros2Config, status: bool = True, max_scans: Optional[int] = None,
             timeout: Optional[float] = None, settings: Optional[LocalizerSettings] = None,
             on_ready=None) -> Ros2Result:
    """Run the node until Ctrl-C, ``max_scans`` scans or ``timeout`` s without a scan (from the start or the last)."""
    from rich.text import Text

    from beaconloc.live.run import _console, _status_live

    if max_scans is not None and max_scans < 1:
        raise ValueError(f"--max-scans must be at least 1, got {max_scans}")
    if timeout is not None and not (math.isfinite(timeout) and timeout > 0):
        raise ValueError(f"--timeout must be a positive number of seconds, got {timeout}")
    node = Ros2Node(cfg, settings)
    con = _console()
    interrupted = False
    # before open(): Cyclone's threads, started there, inherit the policy (as under chrt)
    undo = []     # put the threads back afterwards (in-process callers keep their own scheduling)
    try:
        if cfg.cpu_affinity is not None:
            undo.append(set_affinity(cfg.cpu_affinity))
        if cfg.realtime_priority is not None:
            undo.append(set_realtime(cfg.realtime_priority))
    except ValueError:
        for f in reversed(undo):
            f()
        raise
    try:
        node.open()
        con.print(f"ROS 2 node on DDS domain {cfg.domain_id} ({node.config_source}): {cfg.scan_topic} -> "
                  f"{cfg.pose_topic} + /tf {cfg.map_frame} -> {cfg.odom_frame}, map {node.map.name} (Ctrl-C stops)",
                  highlight=False)
        if on_ready is not None:
            on_ready(node)
        last = shown = time.monotonic()
        with _status_live(con, node.status_line(), status) as live:
            while True:
                n = node.spin_once(0.1)
                now = time.monotonic()
                if n:
                    last = now
                    if status and now - shown >= STATUS_PERIOD:   # percentiles over 10,000 scans: not per scan
                        shown = now
                        live.update(Text(node.status_line()))
                if max_scans is not None and node.n_scans >= max_scans:
                    break
                if timeout is not None and now - last >= timeout:
                    break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        node.close()
        for f in reversed(undo):
            f()
    c, lat = node.counts, node.latency_ms()
    summary = (f"{node.n_scans} scans: ok {c['ok']}, ambiguous {c['ambiguous']}, no_fix {c['no_fix']}"
               + (f"; latency p50 {lat['p50']:.2f} ms p99 {lat['p99']:.2f} ms (waiting for odometry: p99 "
                  f"{lat['wait_p99']:.2f} ms; CPU time p50 {lat['cpu_p50']:.2f} ms p99 {lat['cpu_p99']:.2f} ms)"
                  if lat else "")
               + (f"; set-up {max(node.setups) * 1e3:.1f} ms on {len(node.setups)} scan(s)" if node.setups else "")
               + ("; " + ", ".join(f"{k} {v}" for k, v in sorted(node.errors.items())) if node.errors else "")
               + (f" (last: {node.last_error})" if node.last_error else ""))
    return Ros2Result(node.n_scans, dict(c), lat, interrupted, summary, dict(node.errors))
