"""The ROS 2 messages the ``beaconloc ros2`` node speaks, as Cyclone DDS IDL structs (no ROS needed).

Each class is the DDS type that ``rmw_cyclonedds_cpp`` uses for a ROS 2 message: ROS type
``<pkg>/msg/<Name>`` is the DDS type ``<pkg>::msg::dds_::<Name>_`` (``typename`` below, dots for
``::``), a *final* struct with no key, encoded as XCDR1 (plain CDR, little endian, 4-byte
encapsulation header ``00 01 00 00``). The fields, their order and their IDL types follow the ``.msg``
files of ROS 2 Humble (``rosbags``' ``Stores.ROS2_HUMBLE``; ``tests/test_ros2.py`` checks every one
byte for byte against ``rosbags``' CDR). ROS ``byte``/``uint8`` is ``uint8``, ``float32``/``float64`` are
IDL ``float``/``double``, ``string`` is an unbounded string, ``T[]`` a sequence and ``T[N]`` an array.

These layouts are those of Humble, Iron and Jazzy alike (``rosbags``' Jazzy store has the same fields);
Foxy and Galactic (end of life) had a ``visualization_msgs/Marker`` without the texture and mesh-file
fields and do not read these markers.

Helpers: :func:`stamp_of` (Time_ -> seconds), :func:`time_msg` (seconds -> Time_), :func:`yaw_of`
(Quaternion_ -> yaw), :func:`quaternion` (yaw -> Quaternion_).
"""

import math
from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int32, int64, sequence, uint8, uint32, uint64

__all__ = ["Time_", "Duration_", "Header_", "ColorRGBA_", "LaserScan_", "Point_", "Vector3_", "Quaternion_",
           "Pose_", "PoseArray_", "PoseWithCovariance_", "PoseWithCovarianceStamped_", "Twist_", "TwistWithCovariance_",
           "Transform_", "TransformStamped_", "TFMessage_", "Odometry_", "Marker_", "MarkerArray_",
           "CompressedImage_", "UVCoordinate_", "MeshFile_", "KeyValue_",
           "DiagnosticStatus_", "DiagnosticArray_", "ROS_TYPES", "stamp_of", "time_msg",
           "yaw_of", "quaternion", "GID_BYTES", "gid_bytes", "discovery_types",
           "EmptyRequest_", "EmptyResponse_", "SetInitialPoseRequest_", "SetInitialPoseResponse_"]


def _t(pkg: str, name: str) -> str:
    return f"{pkg}.msg.dds_.{name}_"


@dataclass
class Time_(IdlStruct, typename=_t("builtin_interfaces", "Time")):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Duration_(IdlStruct, typename=_t("builtin_interfaces", "Duration")):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header_(IdlStruct, typename=_t("std_msgs", "Header")):
    stamp: Time_ = field(default_factory=Time_)
    frame_id: str = ""


@dataclass
class ColorRGBA_(IdlStruct, typename=_t("std_msgs", "ColorRGBA")):
    r: float32 = 0.0
    g: float32 = 0.0
    b: float32 = 0.0
    a: float32 = 0.0


@dataclass
class LaserScan_(IdlStruct, typename=_t("sensor_msgs", "LaserScan")):
    header: Header_ = field(default_factory=Header_)
    angle_min: float32 = 0.0
    angle_max: float32 = 0.0
    angle_increment: float32 = 0.0
    time_increment: float32 = 0.0
    scan_time: float32 = 0.0
    range_min: float32 = 0.0
    range_max: float32 = 0.0
    ranges: sequence[float32] = field(default_factory=list)
    intensities: sequence[float32] = field(default_factory=list)


@dataclass
class CompressedImage_(IdlStruct, typename=_t("sensor_msgs", "CompressedImage")):
    header: Header_ = field(default_factory=Header_)
    format: str = ""
    data: sequence[uint8] = field(default_factory=list)


@dataclass
class Point_(IdlStruct, typename=_t("geometry_msgs", "Point")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3_(IdlStruct, typename=_t("geometry_msgs", "Vector3")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion_(IdlStruct, typename=_t("geometry_msgs", "Quaternion")):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose_(IdlStruct, typename=_t("geometry_msgs", "Pose")):
    position: Point_ = field(default_factory=Point_)
    orientation: Quaternion_ = field(default_factory=Quaternion_)


@dataclass
class PoseArray_(IdlStruct, typename=_t("geometry_msgs", "PoseArray")):
    header: Header_ = field(default_factory=Header_)
    poses: sequence[Pose_] = field(default_factory=list)


@dataclass
class PoseWithCovariance_(IdlStruct, typename=_t("geometry_msgs", "PoseWithCovariance")):
    pose: Pose_ = field(default_factory=Pose_)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class PoseWithCovarianceStamped_(IdlStruct, typename=_t("geometry_msgs", "PoseWithCovarianceStamped")):
    header: Header_ = field(default_factory=Header_)
    pose: PoseWithCovariance_ = field(default_factory=PoseWithCovariance_)


@dataclass
class Twist_(IdlStruct, typename=_t("geometry_msgs", "Twist")):
    linear: Vector3_ = field(default_factory=Vector3_)
    angular: Vector3_ = field(default_factory=Vector3_)


@dataclass
class TwistWithCovariance_(IdlStruct, typename=_t("geometry_msgs", "TwistWithCovariance")):
    twist: Twist_ = field(default_factory=Twist_)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Transform_(IdlStruct, typename=_t("geometry_msgs", "Transform")):
    translation: Vector3_ = field(default_factory=Vector3_)
    rotation: Quaternion_ = field(default_factory=Quaternion_)


@dataclass
class TransformStamped_(IdlStruct, typename=_t("geometry_msgs", "TransformStamped")):
    header: Header_ = field(default_factory=Header_)
    child_frame_id: str = ""
    transform: Transform_ = field(default_factory=Transform_)


@dataclass
class TFMessage_(IdlStruct, typename=_t("tf2_msgs", "TFMessage")):
    transforms: sequence[TransformStamped_] = field(default_factory=list)


@dataclass
class Odometry_(IdlStruct, typename=_t("nav_msgs", "Odometry")):
    header: Header_ = field(default_factory=Header_)
    child_frame_id: str = ""
    pose: PoseWithCovariance_ = field(default_factory=PoseWithCovariance_)
    twist: TwistWithCovariance_ = field(default_factory=TwistWithCovariance_)


@dataclass
class UVCoordinate_(IdlStruct, typename=_t("visualization_msgs", "UVCoordinate")):
    u: float32 = 0.0
    v: float32 = 0.0


@dataclass
class MeshFile_(IdlStruct, typename=_t("visualization_msgs", "MeshFile")):
    filename: str = ""
    data: sequence[uint8] = field(default_factory=list)


@dataclass
class Marker_(IdlStruct, typename=_t("visualization_msgs", "Marker")):
    """visualization_msgs/Marker of Humble and later (texture and mesh-file fields included)."""
    header: Header_ = field(default_factory=Header_)
    ns: str = ""
    id: int32 = 0
    type: int32 = 0
    action: int32 = 0
    pose: Pose_ = field(default_factory=Pose_)
    scale: Vector3_ = field(default_factory=Vector3_)
    color: ColorRGBA_ = field(default_factory=ColorRGBA_)
    lifetime: Duration_ = field(default_factory=Duration_)
    frame_locked: bool = False
    points: sequence[Point_] = field(default_factory=list)
    colors: sequence[ColorRGBA_] = field(default_factory=list)
    texture_resource: str = ""
    texture: CompressedImage_ = field(default_factory=CompressedImage_)
    uv_coordinates: sequence[UVCoordinate_] = field(default_factory=list)
    text: str = ""
    mesh_resource: str = ""
    mesh_file: MeshFile_ = field(default_factory=MeshFile_)
    mesh_use_embedded_materials: bool = False


@dataclass
class MarkerArray_(IdlStruct, typename=_t("visualization_msgs", "MarkerArray")):
    markers: sequence[Marker_] = field(default_factory=list)


@dataclass
class KeyValue_(IdlStruct, typename=_t("diagnostic_msgs", "KeyValue")):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus_(IdlStruct, typename=_t("diagnostic_msgs", "DiagnosticStatus")):
    level: uint8 = 0          # OK=0, WARN=1, ERROR=2, STALE=3 (ROS "byte")
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue_] = field(default_factory=list)


@dataclass
class DiagnosticArray_(IdlStruct, typename=_t("diagnostic_msgs", "DiagnosticArray")):
    header: Header_ = field(default_factory=Header_)
    status: sequence[DiagnosticStatus_] = field(default_factory=list)


# Services, as rmw_cyclonedds_cpp carries them: a request goes on DDS topic ``rq/<service>Request`` and its
# reply on ``rr/<service>Reply``, types ``<pkg>::srv::dds_::<Srv>_Request_`` / ``_Response_``, each sample
# the message preceded by a header of two 8-byte fields: the last 8 bytes of the client's GUID
# (``request_guid``) and the request's sequence number (``request_seq``); the server echoes both in its
# reply, which is how the client matches it. An empty ROS message has one uint8 member.
def _s(pkg: str, name: str) -> str:
    return f"{pkg}.srv.dds_.{name}_"


@dataclass
class EmptyRequest_(IdlStruct, typename=_s("std_srvs", "Empty_Request")):
    request_guid: uint64 = 0
    request_seq: int64 = 0
    structure_needs_at_least_one_member: uint8 = 0


@dataclass
class EmptyResponse_(IdlStruct, typename=_s("std_srvs", "Empty_Response")):
    request_guid: uint64 = 0
    request_seq: int64 = 0
    structure_needs_at_least_one_member: uint8 = 0


@dataclass
class SetInitialPoseRequest_(IdlStruct, typename=_s("nav2_msgs", "SetInitialPose_Request")):
    request_guid: uint64 = 0
    request_seq: int64 = 0
    pose: PoseWithCovarianceStamped_ = field(default_factory=PoseWithCovarianceStamped_)


@dataclass
class SetInitialPoseResponse_(IdlStruct, typename=_s("nav2_msgs", "SetInitialPose_Response")):
    request_guid: uint64 = 0
    request_seq: int64 = 0
    structure_needs_at_least_one_member: uint8 = 0


#: ROS 2 type name -> class (the types the node reads or writes and their nested types).
ROS_TYPES = {
    "builtin_interfaces/msg/Time": Time_, "builtin_interfaces/msg/Duration": Duration_,
    "std_msgs/msg/Header": Header_, "std_msgs/msg/ColorRGBA": ColorRGBA_,
    "sensor_msgs/msg/LaserScan": LaserScan_,
    "geometry_msgs/msg/PoseWithCovarianceStamped": PoseWithCovarianceStamped_,
    "geometry_msgs/msg/PoseArray": PoseArray_,
    "geometry_msgs/msg/TransformStamped": TransformStamped_, "tf2_msgs/msg/TFMessage": TFMessage_,
    "nav_msgs/msg/Odometry": Odometry_, "visualization_msgs/msg/Marker": Marker_,
    "visualization_msgs/msg/MarkerArray": MarkerArray_, "diagnostic_msgs/msg/DiagnosticArray": DiagnosticArray_,
    "geometry_msgs/msg/Pose": Pose_, "geometry_msgs/msg/Point": Point_, "geometry_msgs/msg/Quaternion": Quaternion_,
    "geometry_msgs/msg/Vector3": Vector3_, "geometry_msgs/msg/Transform": Transform_,
    "geometry_msgs/msg/PoseWithCovariance": PoseWithCovariance_, "geometry_msgs/msg/Twist": Twist_,
    "geometry_msgs/msg/TwistWithCovariance": TwistWithCovariance_, "sensor_msgs/msg/CompressedImage": CompressedImage_,
    "visualization_msgs/msg/UVCoordinate": UVCoordinate_, "visualization_msgs/msg/MeshFile": MeshFile_,
    "diagnostic_msgs/msg/KeyValue": KeyValue_, "diagnostic_msgs/msg/DiagnosticStatus": DiagnosticStatus_,
}

#: The size of rmw_dds_common/msg/Gid's ``data`` (ROS ``char[N]``) by distribution: 24 bytes up to Humble,
#: 16 from Iron on (``rosbags``' Humble and Jazzy stores). The DDS type name is the same in both, so a node
#: must use the layout of the distribution it talks to.
GID_BYTES = {"foxy": 24, "galactic": 24, "humble": 24}
GID_BYTES_DEFAULT = 16   # iron, jazzy, kilted, lyrical, rolling


def gid_bytes(distro: str) -> int:
    """The Gid size (bytes) of ROS 2 distribution ``distro`` (a name such as ``humble`` or ``jazzy``)."""
    return GID_BYTES.get(distro.strip().lower(), GID_BYTES_DEFAULT)


_DISCOVERY = {}


def discovery_types(n_bytes: int):
    """``(Gid_, NodeEntitiesInfo_, ParticipantEntitiesInfo_)``: the rmw_dds_common messages of the
    ``ros_discovery_info`` topic, which names a participant's ROS nodes and their readers and writers for
    the ROS 2 graph (``ros2 node list``, ``ros2 node info``), with a Gid of ``n_bytes`` (16 or 24: see
    :data:`GID_BYTES`). A Gid is the DDS GUID (16 bytes) followed by zeros, as ``rmw_cyclonedds_cpp`` fills it."""
    if n_bytes not in (16, 24):
        raise ValueError(f"a Gid has 16 (Iron and later) or 24 (up to Humble) bytes, not {n_bytes}")
    if n_bytes in _DISCOVERY:
        return _DISCOVERY[n_bytes]

    @dataclass
    class Gid_(IdlStruct, typename=_t("rmw_dds_common", "Gid")):
        data: array[uint8, n_bytes] = field(default_factory=lambda: [0] * n_bytes)

    @dataclass
    class NodeEntitiesInfo_(IdlStruct, typename=_t("rmw_dds_common", "NodeEntitiesInfo")):
        node_namespace: str = "/"       # ROS: string<256>
        node_name: str = ""             # ROS: string<256>
        reader_gid_seq: sequence[Gid_] = field(default_factory=list)
        writer_gid_seq: sequence[Gid_] = field(default_factory=list)

    @dataclass
    class ParticipantEntitiesInfo_(IdlStruct, typename=_t("rmw_dds_common", "ParticipantEntitiesInfo")):
        gid: Gid_ = field(default_factory=Gid_)
        node_entities_info_seq: sequence[NodeEntitiesInfo_] = field(default_factory=list)

    _DISCOVERY[n_bytes] = (Gid_, NodeEntitiesInfo_, ParticipantEntitiesInfo_)
    return _DISCOVERY[n_bytes]


def stamp_of(t: Time_) -> float:
    """A builtin_interfaces/Time in seconds."""
    return float(t.sec) + 1e-9 * float(t.nanosec)


def time_msg(seconds: float) -> Time_:
    """Seconds -> builtin_interfaces/Time (nanoseconds rounded; negative times floor the seconds)."""
    ns = int(round(float(seconds) * 1e9))
    sec, nsec = divmod(ns, 1_000_000_000)
    return Time_(sec=int(sec), nanosec=int(nsec))


def yaw_of(q: Quaternion_) -> float:
    """Yaw (rotation about z) of a quaternion, in (-pi, pi]."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion(yaw: float) -> Quaternion_:
    """The rotation by ``yaw`` about z as a unit quaternion."""
    return Quaternion_(x=0.0, y=0.0, z=math.sin(0.5 * yaw), w=math.cos(0.5 * yaw))
