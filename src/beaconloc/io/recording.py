"""ROS recordings without ROS: write and read LiDAR scans, wheel odometry and ground truth.

Containers (all through the pure-Python ``rosbags`` package):

- ROS 2 bag folder (``metadata.yaml`` + storage file), MCAP storage by default, sqlite3 on request;
- a bare ``.mcap`` (or ``.db3``) storage file, e.g. the one inside a bag folder;
- a ROS 1 ``.bag`` file.

Messages (REP-103 frames, SI units):

- ``sensor_msgs/msg/LaserScan`` on a scan topic: ``header.stamp`` = time of ray 0; ray ``i`` at
  ``angle_min + i * angle_increment`` in the laser frame; ``ranges`` float32 with ``+inf`` = no
  return (every no-return encoding of :meth:`beaconloc.model.scan.Scan.normalized_ranges` is written as
  ``+inf``); ``intensities`` float32 (may be empty).
- ``nav_msgs/msg/Odometry`` for wheel odometry: ``pose.pose`` = ``T_odom_base`` (x, y, yaw as a
  quaternion about z) in ``header.frame_id`` (default ``odom``), ``twist.twist`` = body-frame velocity
  of ``child_frame_id`` (``linear.x`` = v in m/s, ``angular.z`` = omega in rad/s); the pose
  covariance (row-major 6x6 over x, y, z, roll, pitch, yaw) carries the 3x3 (x, y, yaw) block.
- ``nav_msgs/msg/Odometry`` in frame ``map`` for ground truth: ``T_map_base``.
- ``tf2_msgs/msg/TFMessage`` on ``/tf`` (dynamic) and ``/tf_static`` (static: valid at every time) for the
  frame tree (the laser mount T_base_laser, wheel odometry T_odom_base): :meth:`Recording.transforms`
  reads them into a :class:`beaconloc.io.tf.TransformBuffer` (planar: x, y, yaw).

Stamps are float seconds at the Python boundary and ``(sec, nanosec)`` in the messages; the bag's
log time of each message is its header stamp. Readers return messages in the recording's log-time
order (for recordings written here, the header-stamp order) with the header stamps.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np

from beaconloc.model.scan import Scan

__all__ = [
    "RecordingError", "RecordingWriter", "Recording", "open_recording",
    "LASER_SCAN", "ODOMETRY", "POSE_STAMPED", "POSE_COV_STAMPED", "TF_MESSAGE",
    "DEFAULT_SCAN_TOPIC", "DEFAULT_ODOM_TOPIC", "DEFAULT_GROUND_TRUTH_TOPIC",
]

LASER_SCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
#: Topics the simulator writes and the readers try first.
DEFAULT_SCAN_TOPIC = "/scan"
DEFAULT_ODOM_TOPIC = "/odom"
DEFAULT_GROUND_TRUTH_TOPIC = "/ground_truth"

_STORAGES = ("mcap", "sqlite3", "ros1")
_ROS2_SEC_MAX = 2**31 - 1  # builtin_interfaces/Time.sec is int32
_ROS1_SEC_MAX = 2**32 - 1  # ROS 1 time secs is uint32


class RecordingError(Exception):
    """A recording that cannot be written or read; the message names the path (and topic)."""


def _split_stamp(stamp: float, sec_max: int) -> Tuple[int, int]:
    """Float seconds -> (sec, nanosec), nanosec in [0, 1e9). Rejects NaN, inf, negative, too large."""
    s = float(stamp)
    if not math.isfinite(s) or s < 0.0:
        raise RecordingError(f"stamp must be finite and >= 0 s, got {stamp!r}")
    sec = int(math.floor(s))
    nsec = int(round((s - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec += 1
        nsec -= 1_000_000_000
    if sec > sec_max:
        raise RecordingError(f"stamp {stamp!r} s does not fit the message time (max {sec_max} s)")
    return sec, nsec


def _finite(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise RecordingError(f"{name} must be finite, got {value!r}")
    return v


def _cov6_from_cov3(cov3, name: str) -> np.ndarray:
    """3x3 covariance over (x, y, yaw) -> row-major 6x6 over (x, y, z, roll, pitch, yaw)."""
    out = np.zeros(36, dtype=np.float64)
    if cov3 is None:
        return out
    c = np.asarray(cov3, dtype=np.float64)
    if c.shape != (3, 3):
        raise RecordingError(f"{name} must be 3x3 over (x, y, theta), got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        raise RecordingError(f"{name} must be finite")
    idx = (0, 1, 5)
    for a in range(3):
        for b in range(3):
            out[6 * idx[a] + idx[b]] = c[a, b]
    return out


def _cov3_from_cov6(cov6) -> np.ndarray:
    c = np.asarray(cov6, dtype=np.float64).reshape(6, 6)
    idx = [0, 1, 5]
    return c[np.ix_(idx, idx)]


def _yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z, ZYX convention) of a unit quaternion, in (-pi, pi]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _register_tf_message(typestore) -> None:
    """Add ``tf2_msgs/msg/TFMessage`` to a rosbags typestore that lacks it (the ROS 1 Noetic store)."""
    if TF_MESSAGE not in typestore.types:
        from rosbags.typesys import get_types_from_msg

        typestore.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_MESSAGE))


class RecordingWriter:
    """Writes a recording: ``RecordingWriter(path, storage="mcap")`` as a context manager.

    ``storage``: ``"mcap"`` (ROS 2 bag folder with MCAP storage), ``"sqlite3"`` (ROS 2 bag folder,
    sqlite3 storage) or ``"ros1"`` (a ROS 1 ``.bag`` file; Header.seq counts per topic from 0).
    ``path`` must not exist. Message types are resolved once per topic (connections and classes are
    cached), so the per-message cost is building and serialising one message.
    """

    def __init__(self, path, storage: str = "mcap"):
        if storage not in _STORAGES:
            raise RecordingError(f"unknown storage {storage!r}; expected one of {', '.join(_STORAGES)}")
        self.path = Path(path)
        self.storage = storage
        if self.path.exists():
            raise RecordingError(f"{self.path} exists already; a recording is written to a new path")
        from rosbags.typesys import Stores, get_typestore

        self._ros1 = storage == "ros1"
        if self._ros1:
            from rosbags.rosbag1 import Writer as Writer1

            self._typestore = get_typestore(Stores.ROS1_NOETIC)
            self._writer = Writer1(self.path)
            self._serialize = self._typestore.serialize_ros1
            self._sec_max = _ROS1_SEC_MAX
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            self._typestore = get_typestore(Stores.ROS2_HUMBLE)
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self._writer = Writer2(self.path, version=Writer2.VERSION_LATEST, storage_plugin=plugin)
            self._serialize = self._typestore.serialize_cdr
            self._sec_max = _ROS2_SEC_MAX
        _register_tf_message(self._typestore)
        t = self._typestore.types
        self._Time = t["builtin_interfaces/msg/Time"]
        self._Header = t["std_msgs/msg/Header"]
        self._LaserScan = t[LASER_SCAN]
        self._Odometry = t[ODOMETRY]
        self._PoseWithCovariance = t["geometry_msgs/msg/PoseWithCovariance"]
        self._TwistWithCovariance = t["geometry_msgs/msg/TwistWithCovariance"]
        self._Pose = t["geometry_msgs/msg/Pose"]
        self._Twist = t["geometry_msgs/msg/Twist"]
        self._Point = t["geometry_msgs/msg/Point"]
        self._Quaternion = t["geometry_msgs/msg/Quaternion"]
        self._Vector3 = t["geometry_msgs/msg/Vector3"]
        self._zero_cov = np.zeros(36, dtype=np.float64)
        self._zero_vec = self._Vector3(x=0.0, y=0.0, z=0.0)
        self._connections: Dict[str, Tuple[object, str]] = {}
        self._seq: Dict[str, int] = {}
        self._open = False
        self._closed = False
        self.counts: Dict[str, int] = {}

    # -- lifecycle -------------------------------------------------------------------------------
    def open(self) -> "RecordingWriter":
        if self._open or self._closed:
            raise RecordingError(f"{self.path}: writer already opened")
        try:
            self._writer.open()
        except Exception as err:  # rosbags WriterError, OSError
            raise RecordingError(f"{self.path}: cannot create recording: {err}") from err
        self._open = True
        return self

    def close(self) -> None:
        if self._open and not self._closed:
            self._writer.close()
            self._closed = True
            self._open = False
            if self.storage == "mcap":
                for f in sorted(self.path.glob("*.mcap")):
                    add_mcap_crcs(f)

    def __enter__(self) -> "RecordingWriter":
        return self.open()

    def __exit__(self, exc_type, exc, tb) -> None:
        # Close on error too: what was written up to the error stays a valid recording.
        self.close()

    # -- internals -------------------------------------------------------------------------------
    def _connection(self, topic: str, msgtype: str):
        got = self._connections.get(topic)
        if got is not None:
            conn, have = got
            if have != msgtype:
                raise RecordingError(f"{self.path}: topic {topic!r} already carries {have}, not {msgtype}")
            return conn
        if not self._open:
            raise RecordingError(f"{self.path}: writer is not open (use it as a context manager)")
        if not isinstance(topic, str) or not topic:
            raise RecordingError(f"topic must be a non-empty string, got {topic!r}")
        conn = self._writer.add_connection(topic, msgtype, typestore=self._typestore)
        self._connections[topic] = (conn, msgtype)
        self._seq[topic] = 0
        self.counts[topic] = 0
        return conn

    def _header(self, topic: str, sec: int, nsec: int, frame_id: str):
        stamp = self._Time(sec=sec, nanosec=nsec)
        if self._ros1:
            seq = self._seq[topic]
            self._seq[topic] = seq + 1
            return self._Header(seq=seq, stamp=stamp, frame_id=frame_id)
        return self._Header(stamp=stamp, frame_id=frame_id)

    def _write(self, topic: str, conn, msg, msgtype: str, sec: int, nsec: int) -> None:
        self._writer.write(conn, sec * 1_000_000_000 + nsec, self._serialize(msg, msgtype))
        self.counts[topic] += 1

    # -- messages --------------------------------------------------------------------------------
    def write_scan(self, topic: str, scan: Scan, frame_id: Optional[str] = None) -> None:
        """One ``sensor_msgs/LaserScan`` from a :class:`~beaconloc.model.scan.Scan` (frame_id defaults to
        ``scan.frame_id``). No-return readings in any encoding are written as ``+inf``."""
        conn = self._connection(topic, LASER_SCAN)
        sec, nsec = _split_stamp(scan.stamp, self._sec_max)
        n = scan.n_rays
        a0 = _finite("angle_min", scan.angle_min)
        da = _finite("angle_increment", scan.angle_increment)
        rmin = float(scan.range_min)
        rmax = float(scan.range_max)
        if math.isnan(rmin) or math.isnan(rmax):
            raise RecordingError(f"scan at {scan.stamp}: range_min/range_max must not be NaN")
        ranges = scan.normalized_ranges().astype(np.float32)
        ranges[np.isnan(ranges)] = np.inf
        inten = np.ascontiguousarray(scan.intensities, dtype=np.float32)
        msg = self._LaserScan(
            header=self._header(topic, sec, nsec, frame_id if frame_id is not None else scan.frame_id),
            angle_min=a0, angle_max=a0 + da * (n - 1) if n > 0 else a0, angle_increment=da,
            time_increment=_finite("time_increment", scan.time_increment),
            scan_time=_finite("scan_time", scan.scan_time),
            range_min=rmin, range_max=rmax, ranges=ranges, intensities=inten)
        self._write(topic, conn, msg, LASER_SCAN, sec, nsec)

    def _odometry_msg(self, topic: str, sec: int, nsec: int, x, y, theta, v, omega, cov6,
                      frame_id: str, child_frame_id: str):
        h = 0.5 * theta
        pose = self._Pose(position=self._Point(x=x, y=y, z=0.0),
                          orientation=self._Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)))
        twist = self._Twist(linear=self._Vector3(x=v, y=0.0, z=0.0),
                            angular=self._Vector3(x=0.0, y=0.0, z=omega))
        return self._Odometry(
            header=self._header(topic, sec, nsec, frame_id), child_frame_id=child_frame_id,
            pose=self._PoseWithCovariance(pose=pose, covariance=cov6),
            twist=self._TwistWithCovariance(twist=twist, covariance=self._zero_cov))

    def write_odometry(self, topic: str, stamp: float, T_odom_base, v: float = 0.0, omega: float = 0.0,
                       cov_pose=None, frame_id: str = "odom", child_frame_id: str = "base_link") -> None:
        """One ``nav_msgs/Odometry``: ``T_odom_base`` = (x, y, theta) (m, m, rad), body velocity
        ``v`` (m/s, along base +x) and ``omega`` (rad/s); ``cov_pose`` a 3x3 over (x, y, theta) or None
        (zeros)."""
        conn = self._connection(topic, ODOMETRY)
        sec, nsec = _split_stamp(stamp, self._sec_max)
        if len(T_odom_base) != 3:
            raise RecordingError(f"T_odom_base must be (x, y, theta), got {T_odom_base!r}")
        x, y, th = (_finite(n, c) for n, c in zip(("x", "y", "theta"), T_odom_base))
        msg = self._odometry_msg(topic, sec, nsec, x, y, th, _finite("v", v), _finite("omega", omega),
                                 _cov6_from_cov3(cov_pose, "cov_pose"), frame_id, child_frame_id)
        self._write(topic, conn, msg, ODOMETRY, sec, nsec)

    def write_ground_truth(self, topic: str, stamp: float, x: float, y: float, theta: float,
                           frame_id: str = "map", child_frame_id: str = "base_link") -> None:
        """One ``nav_msgs/Odometry`` holding the true ``T_map_base`` (zero twist and covariance)."""
        conn = self._connection(topic, ODOMETRY)
        sec, nsec = _split_stamp(stamp, self._sec_max)
        msg = self._odometry_msg(topic, sec, nsec, _finite("x", x), _finite("y", y),
                                 _finite("theta", theta), 0.0, 0.0, self._zero_cov, frame_id,
                                 child_frame_id)
        self._write(topic, conn, msg, ODOMETRY, sec, nsec)

    def write_odometry_array(self, topic: str, odom, frame_id: str = "odom",
                             child_frame_id: str = "base_link") -> None:
        """Batch form of :meth:`write_odometry`: ``odom`` (M, 6) rows [stamp, x, y, theta, v, omega]."""
        a = np.asarray(odom, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 6:
            raise RecordingError(f"odometry must be (M, 6) [stamp, x, y, theta, v, omega], got {a.shape}")
        for row in a.tolist():
            self.write_odometry(topic, row[0], row[1:4], row[4], row[5], None, frame_id, child_frame_id)

    def write_transforms(self, topic: str, stamp: float, transforms) -> None:
        """One ``tf2_msgs/TFMessage`` (on ``/tf``, or ``/tf_static`` for static transforms):
        ``transforms`` a sequence of ``(parent, child, x, y, yaw)`` = T_parent_child, each stamped
        ``stamp`` (z = 0, the rotation a quaternion about z)."""
        conn = self._connection(topic, TF_MESSAGE)
        sec, nsec = _split_stamp(stamp, self._sec_max)
        t = self._typestore.types
        items = []
        for parent, child, x, y, yaw in transforms:
            h = 0.5 * _finite("yaw", yaw)
            tf = t["geometry_msgs/msg/Transform"](
                translation=self._Vector3(x=_finite("x", x), y=_finite("y", y), z=0.0),
                rotation=self._Quaternion(x=0.0, y=0.0, z=math.sin(h), w=math.cos(h)))
            items.append(t["geometry_msgs/msg/TransformStamped"](
                header=self._header(topic, sec, nsec, str(parent)), child_frame_id=str(child), transform=tf))
        self._write(topic, conn, t[TF_MESSAGE](transforms=items), TF_MESSAGE, sec, nsec)

    def write_ground_truth_array(self, topic: str, truth, frame_id: str = "map",
                                 child_frame_id: str = "base_link") -> None:
        """Batch form of :meth:`write_ground_truth`: ``truth`` (M, 4) rows [stamp, x, y, theta]."""
        a = np.asarray(truth, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != 4:
            raise RecordingError(f"ground truth must be (M, 4) [stamp, x, y, theta], got {a.shape}")
        for s, x, y, th in a.tolist():
            self.write_ground_truth(topic, s, x, y, th, frame_id, child_frame_id)


def _stamp_of(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


class Recording:
    """A recording opened for reading (see :func:`open_recording`). Use as a context manager or call
    :meth:`close`. Readers iterate the recording in log-time order."""

    def __init__(self, path):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        p = self.path
        if not p.exists():
            raise RecordingError(f"{p}: no such file or folder")
        if p.is_dir():
            if not (p / "metadata.yaml").is_file():
                raise RecordingError(f"{p}: not a ROS 2 bag folder (no metadata.yaml)")
        elif p.suffix not in (".mcap", ".db3", ".bag"):
            raise RecordingError(f"{p}: not a recording; expected a ROS 2 bag folder, a .mcap/.db3 file "
                                 "or a ROS 1 .bag")
        store = get_typestore(Stores.ROS1_NOETIC if p.suffix == ".bag" else Stores.ROS2_HUMBLE)
        _register_tf_message(store)
        try:
            self._reader = AnyReader([p], default_typestore=store)
            self._reader.open()
        except Exception as err:  # AnyReaderError, ReaderError, OSError, struct errors of corrupt files
            raise RecordingError(f"{p}: cannot open recording: {type(err).__name__}: {err}") from err
        self._topics: Dict[str, str] = {}
        for c in self._reader.connections:
            self._topics.setdefault(c.topic, c.msgtype)

    # -- lifecycle -------------------------------------------------------------------------------
    def close(self) -> None:
        if self._reader is not None and self._reader.stack is not None:
            self._reader.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    # -- topics ----------------------------------------------------------------------------------
    def topics(self) -> Dict[str, str]:
        """Topic name -> message type (e.g. ``sensor_msgs/msg/LaserScan``)."""
        return dict(self._topics)

    def message_count(self, topic: str) -> int:
        self._check_topic(topic, None)
        return sum(c.msgcount for c in self._reader.connections if c.topic == topic)

    def _topic_list(self) -> str:
        return ", ".join(f"{t} ({m})" for t, m in sorted(self._topics.items())) or "(none)"

    def _check_topic(self, topic: str, msgtypes: Optional[Sequence[str]]) -> str:
        if topic not in self._topics:
            raise RecordingError(f"no topic {topic!r} in {self.path}; topics: {self._topic_list()}")
        if msgtypes is not None and self._topics[topic] not in msgtypes:
            raise RecordingError(f"topic {topic!r} in {self.path} is {self._topics[topic]}, "
                                 f"expected {' or '.join(msgtypes)}")
        return topic

    def _pick(self, topic: Optional[str], msgtypes: Sequence[str], what: str,
              candidates: Optional[List[str]] = None, option: str = "topic") -> str:
        if topic is not None:
            return self._check_topic(topic, msgtypes)
        if candidates is None:
            candidates = sorted(t for t, m in self._topics.items() if m in msgtypes)
        if len(candidates) == 1:
            return candidates[0]
        names = " or ".join(m.replace("/msg/", "/") for m in msgtypes)
        if not candidates:
            raise RecordingError(f"no {names} topic{what} in {self.path}; topics: {self._topic_list()}")
        raise RecordingError(f"several {names} topics{what} in {self.path}: {', '.join(candidates)}; "
                             f"choose one with {option}=")

    def _messages(self, topic: str):
        conns = [c for c in self._reader.connections if c.topic == topic]
        n, last = 0, None
        try:
            for conn, t, raw in self._reader.messages(connections=conns):
                msg = self._reader.deserialize(raw, conn.msgtype)
                n, last = n + 1, t
                yield msg
        except RecordingError:
            raise
        except Exception as err:  # corrupt chunk (a CRC that does not match) or message
            where = (f"after message {n} (log time {last * 1e-9:.6f} s)" if n else "at its first message")
            hint = " - the file is corrupt: its checksum does not match" if "checksum" in str(err).lower() else ""
            raise RecordingError(f"{self.path}: cannot read topic {topic!r} {where}: "
                                 f"{type(err).__name__}: {err}{hint}") from err

    def _first_frame(self, topic: str) -> Optional[str]:
        for msg in self._messages(topic):
            return msg.header.frame_id
        return None

    # -- scans -----------------------------------------------------------------------------------
    def scans(self, topic: Optional[str] = None) -> Iterator[Scan]:
        """The LaserScans of ``topic`` (auto-detected when the recording has exactly one LaserScan
        topic) as :class:`~beaconloc.model.scan.Scan` in log-time order. Ranges are as recorded (``+inf`` =
        no return); ``Scan.normalized_ranges()`` gives NaN for every no-return."""
        topic = self._pick(topic, (LASER_SCAN,), "", option="scan topic")  # errors now, not at next()
        return self._iter_scans(topic)

    def _iter_scans(self, topic: str) -> Iterator[Scan]:
        for m in self._messages(topic):
            yield Scan(stamp=_stamp_of(m.header), ranges=m.ranges, angle_min=float(m.angle_min),
                       angle_increment=float(m.angle_increment), range_min=float(m.range_min),
                       range_max=float(m.range_max), time_increment=float(m.time_increment),
                       scan_time=float(m.scan_time), intensities=m.intensities,
                       frame_id=m.header.frame_id)

    def scan_arrays(self, topic: Optional[str] = None) -> Dict[str, object]:
        """Batch form of :meth:`scans` for recordings with a fixed scan geometry: ``stamp`` (M,),
        ``ranges`` (M, R) float64 as recorded, ``intensities`` (M, R) or (M, 0), ``frame_id`` and the
        geometry (``angle_min, angle_increment, range_min, range_max, time_increment, scan_time``) as
        floats. Raises :class:`RecordingError` when ray count, geometry or intensities change."""
        keys = ("angle_min", "angle_increment", "range_min", "range_max", "time_increment", "scan_time")
        stamps, ranges, inten = [], [], []
        first = None
        for s in self.scans(topic):
            geo = tuple(getattr(s, k) for k in keys) + (s.n_rays, s.intensities.size, s.frame_id)
            if first is None:
                first = geo
            elif geo != first:
                raise RecordingError(f"{self.path}: scan at {s.stamp:.9f} s changes the scan geometry "
                                     f"({dict(zip(keys + ('n_rays', 'n_intensities', 'frame_id'), geo))}); "
                                     "use scans() instead")
            stamps.append(s.stamp)
            ranges.append(s.ranges)
            inten.append(s.intensities)
        n_rays = first[len(keys)] if first else 0
        out: Dict[str, object] = {
            "stamp": np.array(stamps, dtype=np.float64),
            "ranges": np.array(ranges, dtype=np.float64).reshape(len(stamps), n_rays),
            "intensities": np.array(inten, dtype=np.float64).reshape(len(stamps), first[-2] if first else 0),
            "frame_id": first[-1] if first else "",
        }
        for i, k in enumerate(keys):
            out[k] = first[i] if first else math.nan
        return out

    # -- odometry / ground truth -----------------------------------------------------------------
    def _odometry_topics(self) -> List[str]:
        return sorted(t for t, m in self._topics.items() if m == ODOMETRY)

    def odometry(self, topic: Optional[str] = None, with_covariance: bool = False):
        """Wheel odometry as (M, 6) [stamp, x, y, theta, v, omega] from ``nav_msgs/Odometry``
        (theta = yaw of the quaternion, in (-pi, pi]; v = twist.linear.x; omega = twist.angular.z).
        Without ``topic``: the one Odometry topic, or, if several, the one whose frame is not ``map``
        (ground truth is in ``map``). ``with_covariance=True`` also returns the (M, 3, 3) pose
        covariance over (x, y, theta)."""
        if topic is None:
            cands = self._odometry_topics()
            if len(cands) > 1:
                cands = [t for t in cands if self._first_frame(t) != "map"]
            topic = self._pick(None, (ODOMETRY,), " (outside frame 'map')", candidates=cands,
                               option="odometry topic")
        else:
            self._check_topic(topic, (ODOMETRY,))
        rows, covs = [], []
        for m in self._messages(topic):
            p, q = m.pose.pose.position, m.pose.pose.orientation
            tw = m.twist.twist
            rows.append((_stamp_of(m.header), p.x, p.y, _yaw_from_quaternion(q.x, q.y, q.z, q.w),
                         tw.linear.x, tw.angular.z))
            if with_covariance:
                covs.append(_cov3_from_cov6(m.pose.covariance))
        out = np.array(rows, dtype=np.float64).reshape(-1, 6)
        if with_covariance:
            return out, np.array(covs, dtype=np.float64).reshape(-1, 3, 3)
        return out

    # -- transforms ------------------------------------------------------------------------------
    def tf_topics(self) -> List[str]:
        """The ``tf2_msgs/TFMessage`` topics (``/tf``, ``/tf_static``, namespaced ones), sorted."""
        return sorted(t for t, m in self._topics.items() if m == TF_MESSAGE)

    def transforms(self):
        """The recording's frame tree: every ``tf2_msgs/TFMessage`` topic read into a
        :class:`~beaconloc.io.tf.TransformBuffer`, a topic whose name ends in ``tf_static`` as static
        transforms (timeless), the others as time series at their header stamps. An empty buffer when
        there is no such topic. A bad transform (two parents for one frame, NaN) is a
        :class:`RecordingError` naming the topic."""
        from beaconloc.io.tf import TFError, TransformBuffer

        buf = TransformBuffer()
        for topic in self.tf_topics():
            static = topic.rstrip("/").endswith("tf_static")
            for m in self._messages(topic):
                for tr in m.transforms:
                    t, r = tr.transform.translation, tr.transform.rotation
                    try:
                        buf.add_quaternion(tr.header.frame_id, tr.child_frame_id, _stamp_of(tr.header),
                                           (t.x, t.y, t.z), (r.x, r.y, r.z, r.w), static=static)
                    except TFError as err:
                        raise RecordingError(f"{self.path}: topic {topic!r}: {err}") from None
        return buf

    def ground_truth(self, topic: Optional[str] = None) -> np.ndarray:
        """Ground truth ``T_map_base`` as (M, 4) [stamp, x, y, theta] from ``nav_msgs/Odometry``,
        ``geometry_msgs/PoseStamped`` or ``PoseWithCovarianceStamped``. Without ``topic``: the one
        such topic in frame ``map``."""
        types = (ODOMETRY, POSE_STAMPED, POSE_COV_STAMPED)
        if topic is None:
            cands = sorted(t for t, m in self._topics.items() if m in types)
            cands = [t for t in cands if self._first_frame(t) == "map"]
            topic = self._pick(None, types, " in frame 'map'", candidates=cands,
                               option="ground-truth topic")
        else:
            self._check_topic(topic, types)
        msgtype = self._topics[topic]
        rows = []
        for m in self._messages(topic):
            pose = m.pose if msgtype == POSE_STAMPED else m.pose.pose
            p, q = pose.position, pose.orientation
            rows.append((_stamp_of(m.header), p.x, p.y, _yaw_from_quaternion(q.x, q.y, q.z, q.w)))
        return np.array(rows, dtype=np.float64).reshape(-1, 4)


def open_recording(path) -> Recording:
    """Open a ROS 2 bag folder, a bare ``.mcap``/``.db3`` file or a ROS 1 ``.bag`` for reading.
    Raises :class:`RecordingError` for a missing path or something that is not a readable recording."""
    return Recording(path)



def add_mcap_crcs(path) -> None:
    """Rewrite an MCAP file with every CRC the format carries (each chunk's, the data section's and the
    summary's), through the ``mcap`` library: rosbags writes them as 0 ("not computed"), and a
    reader can then not tell a flipped byte from data. Schemas, channels (with their metadata, the
    ROS 2 QoS profiles) and messages are kept byte for byte, the messages in log-time order (topics interleaved, as rosbag2 writes them)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    p = Path(path)
    tmp = p.with_name(f".{p.name}.crc")
    with open(p, "rb") as src, open(tmp, "wb") as dst:
        reader = make_reader(src)
        header = reader.get_header()
        w = Writer(dst, chunk_size=1 << 18, compression=CompressionType.NONE, enable_crcs=True,
                   enable_data_crcs=True)  # 256 KiB chunks: a bad CRC is placed within ~100 scans
        w.start(profile=header.profile, library=header.library)
        schema_ids: Dict[int, int] = {}
        channel_ids: Dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=True):  # topics interleaved, as rosbag2 writes
            if channel.id not in channel_ids:
                sid = 0
                if schema is not None:
                    if schema.id not in schema_ids:
                        schema_ids[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
                    sid = schema_ids[schema.id]
                channel_ids[channel.id] = w.register_channel(channel.topic, channel.message_encoding, sid,
                                                             dict(channel.metadata))
            w.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        summary = reader.get_summary()
        for ch in (summary.channels.values() if summary else ()):  # channels without a message
            if ch.id not in channel_ids:
                sch = summary.schemas.get(ch.schema_id)
                sid = 0
                if sch is not None:
                    if sch.id not in schema_ids:
                        schema_ids[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                    sid = schema_ids[sch.id]
                channel_ids[ch.id] = w.register_channel(ch.topic, ch.message_encoding, sid, dict(ch.metadata))
        w.finish()
    os.replace(tmp, p)
