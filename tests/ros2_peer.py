"""A ROS 2 peer for the tests of ``beaconloc ros2``: a plain Cyclone DDS participant with its own message
definitions (written here from the ROS 2 ``.msg`` files, independent of ``beaconloc.live.ros2_msgs``), as a
LiDAR driver, an odometry node, a static TF broadcaster and a Nav2 consumer of the pose and map -> odom.

Loopback only (unicast discovery to 127.0.0.1), a domain id per test run."""
import math
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int32, int64, sequence, uint8, uint32, uint64
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

XML = ('<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
       '<AllowMulticast>false</AllowMulticast></General><Discovery><Peers><Peer address="127.0.0.1"/></Peers>'
       '<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>'
       '</Discovery></Domain></CycloneDDS>')


@dataclass
class Stamp(IdlStruct, typename="builtin_interfaces.msg.dds_.Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Hdr(IdlStruct, typename="std_msgs.msg.dds_.Header_"):
    stamp: Stamp
    frame_id: str


@dataclass
class Scan(IdlStruct, typename="sensor_msgs.msg.dds_.LaserScan_"):
    header: Hdr
    angle_min: float32
    angle_max: float32
    angle_increment: float32
    time_increment: float32
    scan_time: float32
    range_min: float32
    range_max: float32
    ranges: sequence[float32]
    intensities: sequence[float32]


@dataclass
class V3(IdlStruct, typename="geometry_msgs.msg.dds_.Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Pt(IdlStruct, typename="geometry_msgs.msg.dds_.Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quat(IdlStruct, typename="geometry_msgs.msg.dds_.Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Xform(IdlStruct, typename="geometry_msgs.msg.dds_.Transform_"):
    translation: V3
    rotation: Quat


@dataclass
class XformStamped(IdlStruct, typename="geometry_msgs.msg.dds_.TransformStamped_"):
    header: Hdr
    child_frame_id: str
    transform: Xform


@dataclass
class TF(IdlStruct, typename="tf2_msgs.msg.dds_.TFMessage_"):
    transforms: sequence[XformStamped]


@dataclass
class P(IdlStruct, typename="geometry_msgs.msg.dds_.Pose_"):
    position: Pt
    orientation: Quat


@dataclass
class PCov(IdlStruct, typename="geometry_msgs.msg.dds_.PoseWithCovariance_"):
    pose: P
    covariance: array[float64, 36]


@dataclass
class PCovStamped(IdlStruct, typename="geometry_msgs.msg.dds_.PoseWithCovarianceStamped_"):
    header: Hdr
    pose: PCov


@dataclass
class PArray(IdlStruct, typename="geometry_msgs.msg.dds_.PoseArray_"):
    header: Hdr
    poses: sequence[P]


@dataclass
class Tw(IdlStruct, typename="geometry_msgs.msg.dds_.Twist_"):
    linear: V3
    angular: V3


@dataclass
class TwCov(IdlStruct, typename="geometry_msgs.msg.dds_.TwistWithCovariance_"):
    twist: Tw
    covariance: array[float64, 36]


@dataclass
class Odom(IdlStruct, typename="nav_msgs.msg.dds_.Odometry_"):
    header: Hdr
    child_frame_id: str
    pose: PCov
    twist: TwCov


@dataclass
class KV(IdlStruct, typename="diagnostic_msgs.msg.dds_.KeyValue_"):
    key: str
    value: str


@dataclass
class DiagStatus(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticStatus_"):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KV]


@dataclass
class Diag(IdlStruct, typename="diagnostic_msgs.msg.dds_.DiagnosticArray_"):
    header: Hdr
    status: sequence[DiagStatus]


def stamp(t: float) -> Stamp:
    ns = int(round(t * 1e9))
    return Stamp(ns // 1_000_000_000, ns % 1_000_000_000)


def seconds(s: Stamp) -> float:
    return s.sec + s.nanosec * 1e-9


def quat(yaw: float) -> Quat:
    return Quat(0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))


def yaw(q: Quat) -> float:
    return math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))


def transform(parent: str, child: str, t: float, pose) -> XformStamped:
    return XformStamped(Hdr(stamp(t), parent), child, Xform(V3(pose[0], pose[1], 0.0), quat(pose[2])))


def odometry(t: float, pose, parent="odom", child="base_link") -> Odom:
    zero = [0.0] * 36
    return Odom(Hdr(stamp(t), parent), child, PCov(P(Pt(pose[0], pose[1], 0.0), quat(pose[2])), zero),
                TwCov(Tw(V3(0.0, 0.0, 0.0), V3(0.0, 0.0, 0.0)), zero))


def laser_scan(scan, t: float, frame: str = "laser") -> Scan:
    """A beaconloc.model.scan.Scan (the simulator's) as a LaserScan stamped ``t``."""
    n = len(scan.ranges)
    return Scan(Hdr(stamp(t), frame), scan.angle_min, scan.angle_min + (n - 1) * scan.angle_increment,
                scan.angle_increment, scan.time_increment, scan.scan_time, scan.range_min, scan.range_max,
                [float(r) for r in scan.ranges], [])


@dataclass
class Peer:
    """The ROS 2 side: writers of /scan (best effort, as drivers), /odom, /tf, /tf_static (transient local)
    and /initialpose; readers of /beaconloc/pose, /tf, /diagnostics and /beaconloc/hypotheses, the way Nav2
    and RViz read them."""

    domain_id: int
    received: dict = field(default_factory=lambda: {"pose": [], "tf": [], "diag": [], "hyp": []})

    def __post_init__(self):
        self.domain = Domain(self.domain_id, XML)
        dp = self.dp = DomainParticipant(self.domain_id)
        rel = Policy.Reliability.Reliable(duration(milliseconds=200))
        be = Policy.Reliability.BestEffort
        tl, vol = Policy.Durability.TransientLocal, Policy.Durability.Volatile
        kl = Policy.History.KeepLast
        self.w_scan = DataWriter(dp, Topic(dp, "rt/scan", Scan), Qos(be, vol, kl(5)))
        self.w_odom = DataWriter(dp, Topic(dp, "rt/odom", Odom), Qos(rel, vol, kl(50)))
        tf_topic = Topic(dp, "rt/tf", TF)
        self.w_tf = DataWriter(dp, tf_topic, Qos(rel, vol, kl(100)))
        self.w_tf_static = DataWriter(dp, Topic(dp, "rt/tf_static", TF), Qos(rel, tl, kl(1)))
        self.w_initial = DataWriter(dp, Topic(dp, "rt/initialpose", PCovStamped), Qos(rel, vol, kl(10)))
        # amcl_pose-style reader: reliable, transient local
        self.r_pose = DataReader(dp, Topic(dp, "rt/beaconloc/pose", PCovStamped), Qos(rel, tl, kl(1000)))
        self.r_tf = DataReader(dp, tf_topic, Qos(rel, vol, kl(1000)))
        self.r_diag = DataReader(dp, Topic(dp, "rt/diagnostics", Diag), Qos(rel, vol, kl(1000)))
        self.r_hyp = DataReader(dp, Topic(dp, "rt/beaconloc/hypotheses", PArray), Qos(rel, vol, kl(1000)))

    def wait_for_node(self, timeout: float = 15.0) -> bool:
        """Until the node's scan reader and pose writer are matched (discovery done)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.w_scan.get_matched_subscriptions() and self.r_pose.get_matched_publications() \
                    and self.w_tf_static.get_matched_subscriptions() and self.w_odom.get_matched_subscriptions():
                return True
            time.sleep(0.05)
        return False

    def drain(self) -> None:
        for key, r in (("pose", self.r_pose), ("tf", self.r_tf), ("diag", self.r_diag), ("hyp", self.r_hyp)):
            for s in r.take(N=1000):
                if s.sample_info.valid_data:
                    self.received[key].append(s)

    def collect(self, until, timeout: float) -> None:
        """Drain the readers until ``until(received)`` or ``timeout`` s."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.drain()
            if until(self.received):
                return
            time.sleep(0.02)


# ros_discovery_info (rmw_dds_common), as a ROS 2 graph cache reads it; Gid data is char[24] up to Humble,
# uint8[16] from Iron on: a layout per size.
def discovery_types(n: int):
    @dataclass
    class DGid(IdlStruct, typename="rmw_dds_common.msg.dds_.Gid_"):
        data: array[uint8, n]

    @dataclass
    class DNode(IdlStruct, typename="rmw_dds_common.msg.dds_.NodeEntitiesInfo_"):
        node_namespace: str
        node_name: str
        reader_gid_seq: sequence[DGid]
        writer_gid_seq: sequence[DGid]

    @dataclass
    class DParticipant(IdlStruct, typename="rmw_dds_common.msg.dds_.ParticipantEntitiesInfo_"):
        gid: DGid
        node_entities_info_seq: sequence[DNode]

    return DGid, DNode, DParticipant


def graph(domain_id: int, gid_bytes: int, timeout: float = 15.0, want: str = "beaconloc"):
    """What a ROS 2 graph cache would learn on ``domain_id``: the first ros_discovery_info sample naming node
    ``want``, and the DDS built-in topics' view of the participants, publications and subscriptions
    (GUID bytes -> (participant GUID bytes, topic name), participants: GUID bytes -> USER_DATA)."""
    from cyclonedds.builtin import (BuiltinDataReader, BuiltinTopicDcpsParticipant, BuiltinTopicDcpsPublication,
                                    BuiltinTopicDcpsSubscription)

    domain = Domain(domain_id, XML)  # noqa: F841 - the loopback configuration lives as long as this object
    dp = DomainParticipant(domain_id)
    _, _, DParticipant = discovery_types(gid_bytes)
    rel = Policy.Reliability.Reliable(duration(milliseconds=200))
    r = DataReader(dp, Topic(dp, "ros_discovery_info", DParticipant),
                   Qos(rel, Policy.Durability.TransientLocal, Policy.History.KeepLast(1)))
    rp = BuiltinDataReader(dp, BuiltinTopicDcpsParticipant)
    rw = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    rr = BuiltinDataReader(dp, BuiltinTopicDcpsSubscription)
    info, parts, pubs, subs = None, {}, {}, {}
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for s in r.take(N=100):
            if s.sample_info.valid_data and any(n.node_name == want for n in s.node_entities_info_seq):
                info = s
        for s in rp.take(N=1000):
            parts[s.key.bytes] = bytes(s.qos[Policy.Userdata].data) if Policy.Userdata in s.qos else b""
        for src, dst in ((rw, pubs), (rr, subs)):
            for s in src.take(N=1000):
                dst[s.key.bytes] = (s.participant_key.bytes, s.topic_name)
        if info is not None and info.gid.data and bytes(info.gid.data[:16]) in parts:
            mine = bytes(info.gid.data[:16])
            if sum(p == mine for p, _ in pubs.values()) >= 6 and sum(p == mine for p, _ in subs.values()) >= 5:
                break
        time.sleep(0.05)
    return info, parts, pubs, subs


# AMCL's services as rmw_cyclonedds_cpp carries them: rq/<name>Request, rr/<name>Reply; each sample is an
# 8-byte client GUID half and an int64 sequence number, then the message. (Member names must equal the node's:
# two Cyclone DDS Python participants exchange type information and match only assignable types; an
# rmw_cyclonedds_cpp peer sends none and matches on the type name.)
@dataclass
class EmptyReq(IdlStruct, typename="std_srvs.srv.dds_.Empty_Request_"):
    request_guid: uint64
    request_seq: int64
    structure_needs_at_least_one_member: uint8


@dataclass
class EmptyRep(IdlStruct, typename="std_srvs.srv.dds_.Empty_Response_"):
    request_guid: uint64
    request_seq: int64
    structure_needs_at_least_one_member: uint8


@dataclass
class InitialReq(IdlStruct, typename="nav2_msgs.srv.dds_.SetInitialPose_Request_"):
    request_guid: uint64
    request_seq: int64
    pose: PCovStamped


@dataclass
class InitialRep(IdlStruct, typename="nav2_msgs.srv.dds_.SetInitialPose_Response_"):
    request_guid: uint64
    request_seq: int64
    structure_needs_at_least_one_member: uint8


class ServiceClient:
    """A ROS 2 service client on ``dp`` (as rclcpp's over rmw_cyclonedds_cpp): ``call`` writes a request and
    waits for the reply that echoes its GUID half and sequence number."""

    def __init__(self, dp, name: str, req, rep, guid: int):
        qos = Qos(Policy.Reliability.Reliable(duration(milliseconds=200)), Policy.Durability.Volatile,
                  Policy.History.KeepLast(10))
        self.w = DataWriter(dp, Topic(dp, f"rq/{name}Request", req), qos)
        self.r = DataReader(dp, Topic(dp, f"rr/{name}Reply", rep), qos)
        self.req, self.guid, self.seq = req, guid, 0

    def ready(self) -> bool:
        return bool(self.w.get_matched_subscriptions()) and bool(self.r.get_matched_publications())

    def call(self, timeout: float = 5.0, **fields):
        self.seq += 1
        if "pose" in fields:
            self.w.write(self.req(self.guid, self.seq, fields["pose"]))
        else:
            self.w.write(self.req(self.guid, self.seq, 0))
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for s in self.r.take(N=10):
                if s.sample_info.valid_data and s.request_guid == self.guid and s.request_seq == self.seq:
                    return s
            time.sleep(0.01)
        return None
