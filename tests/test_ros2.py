"""``beaconloc ros2``: the messages byte for byte against rosbags' ROS 2 CDR, the transform cache, AMCL's
parameter file, and the node end to end against a ROS 2 peer (tests/ros2_peer.py: its own message
definitions) in this process while the node runs as ``beaconloc ros2`` in another, over loopback DDS on a
random domain id."""
import contextlib
import math
import os
import random
import subprocess
import sys
import time

import numpy as np
import pytest

cyclonedds = pytest.importorskip("cyclonedds", reason="the ros2 extra (cyclonedds) is not installed")

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from beaconloc.io.tf import TransformBuffer  # noqa: E402
from beaconloc.live import ros2  # noqa: E402
from beaconloc.live import ros2_msgs as M  # noqa: E402
from beaconloc.live.ros2 import (  # noqa: E402
    LOOPBACK_XML,
    Ros2Config,
    TFError,
    _compose,
    _invert,
    dds_config,
    load_params,
)
from beaconloc.model.maps import load_map  # noqa: E402
from beaconloc.model.scan import Scan  # noqa: E402
from beaconloc.model.sensors import lidar_preset  # noqa: E402
from beaconloc.sim.scenarios import run, static_poses  # noqa: E402
from beaconloc.sim.simulator import World  # noqa: E402

sys.path.insert(0, os.path.dirname(__file__))
import ros2_peer as rp  # noqa: E402

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
ASYM5 = "robot-at-factory-lite-asym5"

# ---------------------------------------------------------------------------------------- bytes on the wire
f32 = st.floats(width=32, allow_nan=False)
f64 = st.floats(allow_nan=False)
text = st.text(st.characters(min_codepoint=32, max_codepoint=0x7ff), max_size=12)
i32 = st.integers(-2 ** 31, 2 ** 31 - 1)
u32 = st.integers(0, 2 ** 32 - 1)


def _pair_time(sec, ns):
    return M.Time_(sec, ns), T["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns)


def _pair_header(sec, ns, frame):
    a, b = _pair_time(sec, ns)
    return M.Header_(a, frame), T["std_msgs/msg/Header"](stamp=b, frame_id=frame)


def _pose_pair(p):
    ours = M.Pose_(M.Point_(*p[:3]), M.Quaternion_(*p[3:]))
    theirs = T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                         orientation=T["geometry_msgs/msg/Quaternion"](x=p[3], y=p[4], z=p[5], w=p[6]))
    return ours, theirs


def _same(ours, theirs, typename):
    a = ours.serialize()
    b = bytes(STORE.serialize_cdr(theirs, typename))
    assert a == b, f"{typename}: cyclonedds {a.hex()} != rosbags {b.hex()}"
    assert a[:4] == b"\x00\x01\x00\x00"       # CDR little endian encapsulation header
    assert type(ours).deserialize(b) == ours   # and rosbags' bytes read back


@settings(max_examples=25, deadline=None)
@given(sec=i32, ns=u32, frame=text, vals=st.lists(f32, min_size=7, max_size=7),
       ranges=st.lists(f32, max_size=50), n_int=st.integers(0, 1))
def test_laserscan_bytes_match_rosbags(sec, ns, frame, vals, ranges, n_int):
    ours_h, theirs_h = _pair_header(sec, ns, frame)
    inten = ranges if n_int else []
    ours = M.LaserScan_(ours_h, *vals, ranges, inten)
    theirs = T["sensor_msgs/msg/LaserScan"](
        header=theirs_h, **dict(zip(["angle_min", "angle_max", "angle_increment", "time_increment", "scan_time",
                                     "range_min", "range_max"], vals)),
        ranges=np.array(ranges, np.float32), intensities=np.array(inten, np.float32))
    _same(ours, theirs, "sensor_msgs/msg/LaserScan")


@settings(max_examples=25, deadline=None)
@given(sec=i32, ns=u32, frame=text, child=text, p=st.lists(f64, min_size=7, max_size=7),
       cov=st.lists(f64, min_size=36, max_size=36), tw=st.lists(f64, min_size=6, max_size=6))
def test_pose_odometry_tf_bytes_match_rosbags(sec, ns, frame, child, p, cov, tw):
    oh, th = _pair_header(sec, ns, frame)
    op, tp = _pose_pair(p)
    ours = M.PoseWithCovarianceStamped_(oh, M.PoseWithCovariance_(op, cov))
    theirs = T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=th, pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=tp, covariance=np.array(cov)))
    _same(ours, theirs, "geometry_msgs/msg/PoseWithCovarianceStamped")
    _same(M.PoseArray_(oh, [op, op]), T["geometry_msgs/msg/PoseArray"](header=th, poses=[tp, tp]),
          "geometry_msgs/msg/PoseArray")
    _same(M.PoseArray_(oh, []), T["geometry_msgs/msg/PoseArray"](header=th, poses=[]), "geometry_msgs/msg/PoseArray")

    V = T["geometry_msgs/msg/Vector3"]
    otw = M.TwistWithCovariance_(M.Twist_(M.Vector3_(*tw[:3]), M.Vector3_(*tw[3:])), cov)
    ttw = T["geometry_msgs/msg/TwistWithCovariance"](
        twist=T["geometry_msgs/msg/Twist"](linear=V(x=tw[0], y=tw[1], z=tw[2]), angular=V(x=tw[3], y=tw[4], z=tw[5])),
        covariance=np.array(cov))
    _same(M.Odometry_(oh, child, M.PoseWithCovariance_(op, cov), otw),
          T["nav_msgs/msg/Odometry"](header=th, child_frame_id=child,
                                     pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=tp, covariance=np.array(cov)),
                                     twist=ttw), "nav_msgs/msg/Odometry")

    Q = T["geometry_msgs/msg/Quaternion"]
    ots = M.TransformStamped_(oh, child, M.Transform_(M.Vector3_(*p[:3]), M.Quaternion_(*p[3:])))
    tts = T["geometry_msgs/msg/TransformStamped"](
        header=th, child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](translation=V(x=p[0], y=p[1], z=p[2]),
                                                   rotation=Q(x=p[3], y=p[4], z=p[5], w=p[6])))
    _same(M.TFMessage_([ots, ots]), T["tf2_msgs/msg/TFMessage"](transforms=[tts, tts]), "tf2_msgs/msg/TFMessage")


@settings(max_examples=15, deadline=None)
@given(sec=i32, ns=u32, frame=text, ns_=text, ident=i32, typ=st.integers(0, 11), p=st.lists(f64, min_size=7, max_size=7),
       rgba=st.lists(f32, min_size=4, max_size=4), pts=st.lists(st.tuples(f64, f64, f64), max_size=4),
       txt=text, locked=st.booleans(), level=st.integers(0, 3), kv=st.lists(st.tuples(text, text), max_size=3))
def test_markers_and_diagnostics_bytes_match_rosbags(sec, ns, frame, ns_, ident, typ, p, rgba, pts, txt, locked,
                                                     level, kv):
    oh, th = _pair_header(sec, ns, frame)
    op, tp = _pose_pair(p)
    od, td = _pair_time(sec, ns)
    P_, C_ = T["geometry_msgs/msg/Point"], T["std_msgs/msg/ColorRGBA"]
    ours = M.Marker_(header=oh, ns=ns_, id=ident, type=typ, action=0, pose=op, scale=M.Vector3_(*p[:3]),
                     color=M.ColorRGBA_(*rgba), lifetime=M.Duration_(od.sec, od.nanosec), frame_locked=locked,
                     points=[M.Point_(*q) for q in pts], colors=[M.ColorRGBA_(*rgba) for _ in pts], text=txt,
                     mesh_resource=txt)
    theirs = T["visualization_msgs/msg/Marker"](
        header=th, ns=ns_, id=ident, type=typ, action=0, pose=tp,
        scale=T["geometry_msgs/msg/Vector3"](x=p[0], y=p[1], z=p[2]), color=C_(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=sec, nanosec=ns), frame_locked=locked,
        points=[P_(x=q[0], y=q[1], z=q[2]) for q in pts],
        colors=[C_(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]) for _ in pts], texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""), format="",
            data=np.zeros(0, np.uint8)),
        uv_coordinates=[], text=txt, mesh_resource=txt,
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False)
    _same(M.MarkerArray_([ours, ours]), T["visualization_msgs/msg/MarkerArray"](markers=[theirs, theirs]),
          "visualization_msgs/msg/MarkerArray")
    KV = T["diagnostic_msgs/msg/KeyValue"]
    ostatus = M.DiagnosticStatus_(level, txt, ns_, frame, [M.KeyValue_(k, v) for k, v in kv])
    tstatus = T["diagnostic_msgs/msg/DiagnosticStatus"](level=level, name=txt, message=ns_, hardware_id=frame,
                                                         values=[KV(key=k, value=v) for k, v in kv])
    _same(M.DiagnosticArray_(oh, [ostatus]), T["diagnostic_msgs/msg/DiagnosticArray"](header=th, status=[tstatus]),
          "diagnostic_msgs/msg/DiagnosticArray")


def _padded(b: bytes) -> bytes:
    return b + b"\x00" * (-len(b) % 4)      # as DataWriter.write pads a sample


@settings(max_examples=40, deadline=None)
@given(sec=i32, ns=u32, frame=text, child=text, p=st.lists(f64, min_size=7, max_size=7),
       cov=st.lists(f64, min_size=36, max_size=36), tw=st.lists(f64, min_size=6, max_size=6), n_tf=st.integers(0, 3),
       vals=st.lists(f32, min_size=7, max_size=7), ranges=st.lists(f32, max_size=40), n_int=st.integers(0, 1))
def test_direct_cdr_codec_matches_cyclonedds_and_rosbags(sec, ns, frame, child, p, cov, tw, n_tf, vals, ranges, n_int):
    """ros2_cdr's encoders give rosbags' bytes (padded as DataWriter.write pads them) and its decoders
    the messages cyclonedds' deserialize gives, on every field."""
    from beaconloc.live import ros2_cdr as C

    oh, th = _pair_header(sec, ns, frame)
    op, tp = _pose_pair(p)
    pose = M.PoseWithCovarianceStamped_(oh, M.PoseWithCovariance_(op, cov))
    theirs = T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=th, pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=tp, covariance=np.array(cov)))
    assert C.encode_pose(pose) == _padded(bytes(STORE.serialize_cdr(theirs, "geometry_msgs/msg/PoseWithCovarianceStamped")))
    ts = M.TransformStamped_(oh, child, M.Transform_(M.Vector3_(*p[:3]), M.Quaternion_(*p[3:])))
    tfm = M.TFMessage_([ts] * n_tf)
    assert C.encode_tf(tfm) == _padded(tfm.serialize())
    assert C.decode(tfm.serialize(), M.TFMessage_) == tfm
    odom = M.Odometry_(oh, child, M.PoseWithCovariance_(op, cov),
                       M.TwistWithCovariance_(M.Twist_(M.Vector3_(*tw[:3]), M.Vector3_(*tw[3:])), cov[::-1]))
    assert C.decode(odom.serialize(), M.Odometry_) == odom
    scan = M.LaserScan_(oh, *vals, ranges, ranges if n_int else [])
    b = scan.serialize()
    assert C.decode(b, M.LaserScan_) == M.LaserScan_.deserialize(b)
    assert C.decode(_padded(b), M.LaserScan_) == M.LaserScan_.deserialize(b)


def test_direct_cdr_decoder_leaves_malformed_and_other_samples_to_cyclonedds():
    from beaconloc.live import ros2_cdr as C

    scan = M.LaserScan_(M.Header_(M.Time_(3, 5), "laser"), 0.0, 1.0, 0.5, 0.0, 0.1, 0.1, 8.0, [1.0, 2.0, 3.0], [])
    b = scan.serialize()
    assert C.decode(b, M.LaserScan_) == M.LaserScan_.deserialize(b)
    cut = b[:-12]     # the ranges' count promises more than the sample holds: cyclonedds' own error
    with pytest.raises(Exception) as direct:
        C.decode(cut, M.LaserScan_)
    with pytest.raises(Exception) as theirs:
        M.LaserScan_.deserialize(cut)
    assert type(direct.value) is type(theirs.value)
    ip = M.PoseWithCovarianceStamped_(M.Header_(M.Time_(1, 2), "map"))   # no direct decoder: deserialize
    assert C.decode(ip.serialize(), M.PoseWithCovarianceStamped_) == ip


def test_engine_carries_the_ekf_pose_over_to_a_new_engine():
    """A new LiDAR geometry or mount in EKF mode starts the next engine at the EKF's pose (it called the
    tracker's ``best`` property as a method: a TypeError that stopped the node)."""
    from beaconloc.pipeline.localizer import LocalizerSettings

    m = load_map(ASYM5)
    lidar = lidar_preset("simtwo")
    eng = ros2._Engine(m, lidar, LocalizerSettings(), "ekf", None, np.array([1.0, 0.5, 0.3]), None, 0.01)
    pose, cov = eng.last_pose()
    np.testing.assert_allclose(pose, [1.0, 0.5, 0.3])
    assert cov.shape == (3, 3) and np.all(np.diag(cov) > 0)
    eng.tracker.hyps = []
    assert eng.last_pose() is None


def test_engine_keeps_each_scans_detections_for_the_markers():
    """The EKF engine's detections (drawn on /beaconloc/detections) are the last stepped scan's, in the
    laser frame: one per beacon in view at the true pose's ranges; a scan that fails leaves none."""
    from beaconloc.pipeline.localizer import LocalizerSettings

    m = load_map(ASYM5)
    lidar = lidar_preset("simtwo").with_(T_base_laser=(0.0, 0.0, 0.0))
    truth = np.array([[0.6, 0.4, 0.3], [0.6, 0.4, 0.3]])
    sim = run(World.from_map(m), lidar, scenario=static_poses(truth), seed=4)
    eng = ros2._Engine(m, lidar, LocalizerSettings(), "ekf", None, truth[0], None, 0.01)
    for k, sc in enumerate(sim.scans):
        fix = eng.step(sc)
        det = eng.detections
        assert fix.status == "ok" and len(det) == fix.n_detections >= 3
        c, s_ = math.cos(truth[k, 2]), math.sin(truth[k, 2])
        laser = [(c * (b.x - truth[k, 0]) + s_ * (b.y - truth[k, 1]), -s_ * (b.x - truth[k, 0]) + c * (b.y - truth[k, 1]))
                 for b in m.beacons]
        for x, y in zip(det.x, det.y):    # each detection at a beacon's centre (radius and noise: < 5 cm)
            assert min(math.hypot(x - bx, y - by) for bx, by in laser) < 0.05
    with pytest.raises(ValueError):
        eng.step(sim.scans[0])          # before the previous scan: refused
    assert eng.detections is None


@pytest.mark.parametrize("mode", ["ekf", "prior", "none"])
def test_engine_hypotheses_of_an_ambiguous_fix_are_the_truth_and_its_twin(mode):
    """On the symmetric layout, with no initial pose, a scan is ambiguous in every mode and the engine's
    hypotheses (published on /beaconloc/hypotheses) are the true pose and its half-turn twin about the
    field's centre."""
    from beaconloc.pipeline.localizer import LocalizerSettings

    m = load_map("robot-at-factory-lite")
    lidar = lidar_preset("simtwo").with_(T_base_laser=(0.0, 0.0, 0.0))
    truth = (0.3, 0.2, 0.5)
    c = m.field.polygon.mean(0)
    twin = (2 * c[0] - truth[0], 2 * c[1] - truth[1], truth[2] + math.pi)
    sim = run(World.from_map(m), lidar, scenario=static_poses([truth], scans_per_pose=2), seed=3)
    eng = ros2._Engine(m, lidar, LocalizerSettings(), mode, None, None, None, 0.01)
    for sc in sim.scans:
        fix = eng.step(sc)
        assert fix.status == "ambiguous"
        hyps = sorted(eng.hypotheses(sc), key=lambda q: math.hypot(q[0] - truth[0], q[1] - truth[1]))
        assert len(hyps) == 2
        for g, want in zip(hyps, (truth, twin)):
            assert math.hypot(g[0] - want[0], g[1] - want[1]) < 0.01 and _ang(g[2] - want[2]) < math.radians(0.5)


def test_type_names_are_ros2_dds_names():
    for ros, cls in M.ROS_TYPES.items():
        pkg, _, name = ros.split("/")
        assert cls.__idl_typename__.replace(".", "::") == f"{pkg}::msg::dds_::{name}_", ros  # dots: "::" on the wire
        assert set(cls.__annotations__) == set(T[ros].__dataclass_fields__) - {
            k for k in T[ros].__dataclass_fields__ if k.isupper() or k == "__msgtype__"}, ros


@settings(max_examples=25, deadline=None)
@given(distro=st.sampled_from([("humble", Stores.ROS2_HUMBLE, 24), ("jazzy", Stores.ROS2_JAZZY, 16)]),
       gids=st.lists(st.binary(min_size=16, max_size=16), min_size=1, max_size=8),
       name=st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,12}", fullmatch=True), n_readers=st.integers(0, 7))
def test_discovery_info_bytes_match_rosbags(distro, gids, name, n_readers):
    """ros_discovery_info's ParticipantEntitiesInfo, byte for byte with rosbags' CDR of the same distribution:
    Humble's 24-byte Gid and Iron-and-later's 16-byte Gid (the DDS GUID, then zeros)."""
    label, store_id, n = distro
    store = get_typestore(store_id)
    t = store.types
    Gid, NodeInfo, PInfo = M.discovery_types(M.gid_bytes(label))
    assert len(Gid().data) == n
    pad = [0] * (n - 16)
    ours = PInfo(gid=Gid(list(gids[0]) + pad), node_entities_info_seq=[NodeInfo(
        node_namespace="/", node_name=name, reader_gid_seq=[Gid(list(g) + pad) for g in gids[:n_readers]],
        writer_gid_seq=[Gid(list(g) + pad) for g in gids[n_readers:]])])

    def tgid(g):
        return t["rmw_dds_common/msg/Gid"](data=np.frombuffer(bytes(g) + bytes(n - 16), np.uint8))

    theirs = t["rmw_dds_common/msg/ParticipantEntitiesInfo"](gid=tgid(gids[0]), node_entities_info_seq=[
        t["rmw_dds_common/msg/NodeEntitiesInfo"](node_namespace="/", node_name=name,
                                                 reader_gid_seq=[tgid(g) for g in gids[:n_readers]],
                                                 writer_gid_seq=[tgid(g) for g in gids[n_readers:]])])
    a = ours.serialize()
    b = bytes(store.serialize_cdr(theirs, "rmw_dds_common/msg/ParticipantEntitiesInfo"))
    assert a == b, f"{label}: cyclonedds {a.hex()} != rosbags {b.hex()}"
    assert PInfo.__idl_typename__.replace(".", "::") == "rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"


@settings(max_examples=25, deadline=None)
@given(guid=st.integers(0, 2 ** 64 - 1), seq=st.integers(-2 ** 63, 2 ** 63 - 1), sec=i32, ns=u32, frame=text,
       p=st.lists(f64, min_size=7, max_size=7), cov=st.lists(f64, min_size=36, max_size=36))
def test_service_bytes_are_rmw_cyclonedds_wrapped(guid, seq, sec, ns, frame, p, cov):
    """A service sample is the client's GUID half (uint64) and sequence number (int64), then the ROS message
    in plain CDR: set_initial_pose's request is that header then rosbags' PoseWithCovarianceStamped; an
    Empty request or reply is the header and one zero byte."""
    head = b"\x00\x01\x00\x00" + guid.to_bytes(8, "little") + seq.to_bytes(8, "little", signed=True)
    for cls in (M.EmptyRequest_, M.EmptyResponse_, M.SetInitialPoseResponse_):
        assert cls(request_guid=guid, request_seq=seq).serialize() == head + b"\x00"
    ours, theirs = _pose_pair(p)
    msg = M.PoseWithCovarianceStamped_(M.Header_(M.Time_(sec, ns), frame), M.PoseWithCovariance_(ours, cov))
    ref = T["geometry_msgs/msg/PoseWithCovarianceStamped"](
        header=_pair_header(sec, ns, frame)[1],
        pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=theirs, covariance=np.array(cov)))
    body = bytes(STORE.serialize_cdr(ref, "geometry_msgs/msg/PoseWithCovarianceStamped"))[4:]
    req = M.SetInitialPoseRequest_(request_guid=guid, request_seq=seq, pose=msg)
    assert req.serialize() == head + body
    assert M.SetInitialPoseRequest_.deserialize(head + body) == req
    assert M.SetInitialPoseRequest_.__idl_typename__.replace(".", "::") == "nav2_msgs::srv::dds_::SetInitialPose_Request_"


def test_gid_sizes_by_distribution():
    assert [M.gid_bytes(d) for d in ("foxy", "Humble", "iron", "jazzy", "kilted", "rolling")] == [24, 24, 16, 16, 16, 16]
    with pytest.raises(ValueError, match="16 .* or 24"):
        M.discovery_types(20)


def test_time_round_trip():
    for t in (0.0, 1.5, 1700000000.123456789, -0.25):
        m = M.time_msg(t)
        assert 0 <= m.nanosec < 10 ** 9 and abs(M.stamp_of(m) - t) < 1e-6
    assert M.time_msg(-0.25) == M.Time_(-1, 750_000_000)
    assert abs(M.yaw_of(M.quaternion(3.0)) - 3.0) < 1e-12


# ---------------------------------------------------------------------------------------- transforms
def test_transform_cache_chain_and_interpolation():
    tf = TransformBuffer(cache_time=ros2.TF_CACHE, replace_parent=True)  # the node's buffer
    tf.add("base_link", "laser", 0.0, 0.1, 0.0, math.pi, static=True)
    tf.add("odom", "base_link", 10.0, 1.0, 0.0, 0.0)
    tf.add("odom", "base_link", 11.0, 2.0, 0.0, math.pi / 2)
    # halfway: (1.5, 0, pi/4); laser at +0.1 along the base's x, turned by pi
    b = tf.lookup("odom", "base_link", 10.5)
    assert np.allclose(b, [1.5, 0.0, math.pi / 4])
    L = tf.lookup("odom", "laser", 10.5)
    assert np.allclose(L, [1.5 + 0.1 * math.cos(math.pi / 4), 0.1 * math.sin(math.pi / 4), math.pi / 4 - math.pi])
    # the inverse direction
    assert np.allclose(_compose(tuple(tf.lookup("laser", "odom", 10.5)), tuple(L)), [0, 0, 0], atol=1e-12)
    assert np.allclose(tf.lookup("base_link", "laser", 123.0), [0.1, 0.0, math.pi])   # static: any time
    with pytest.raises(TFError, match="known from 10.000000 to 11.000000 s, not at 11.500000 s"):
        tf.lookup("odom", "base_link", 11.5)
    assert np.allclose(tf.lookup("odom", "base_link", 11.05, tolerance=0.1), [2.0, 0.0, math.pi / 2])
    with pytest.raises(TFError, match="no frame 'map'"):
        tf.lookup("map", "laser", 10.5)
    tf.add("world", "x", 0.0, 0, 0, 0, static=True)
    with pytest.raises(TFError, match="separate trees"):
        tf.lookup("odom", "x", 10.5)


def test_transform_cache_yaw_across_pi_and_pruning():
    tf = TransformBuffer(cache_time=1.0, replace_parent=True)
    tf.add("odom", "base", 0.0, 0, 0, math.pi - 0.1)
    tf.add("odom", "base", 1.0, 0, 0, -math.pi + 0.1)
    assert abs(abs(tf.lookup("odom", "base", 0.5)[2]) - math.pi) < 1e-12   # the short way round
    tf.add("odom", "base", 0.5, 0, 0, math.pi)   # out of order: inserted in place
    for k in range(2, 10):
        tf.add("odom", "base", float(k), k, 0, 0)
    with pytest.raises(TFError, match="known from 8.000000 to 9.000000 s"):
        tf.lookup("odom", "base", 5.0)
    assert not ros2._tf_add(tf, "odom", "base", 10.0, math.nan, 0, 0)
    assert tf.latest("odom", "base") == 9.0
    tf.add("map", "base", 9.5, 0, 0, 0)  # a new parent replaces the edge, as tf2 does
    assert tf.parent("base") == "map" and tf.latest("map", "base") == 9.5


@settings(max_examples=100, deadline=None)
@given(a=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3), b=st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3))
def test_compose_invert_on_floats_match_the_tf_module(a, b):
    from beaconloc.io.tf import compose, invert

    np.testing.assert_allclose(_compose(a, b), compose(a, b), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(_invert(a), invert(a), rtol=1e-12, atol=1e-9)
    assert -math.pi < _compose(a, b)[2] <= math.pi and -math.pi < _invert(a)[2] <= math.pi


def test_compose_invert():
    a = (1.0, 2.0, 0.7)
    assert np.allclose(_compose(a, _invert(a)), [0, 0, 0], atol=1e-12)
    assert np.allclose(_compose((1, 0, math.pi / 2), (1, 0, 0)), [1, 1, math.pi / 2])


# ---------------------------------------------------------------------------------------- configuration
def test_amcl_params_file(tmp_path):
    p = tmp_path / "nav2_params.yaml"
    p.write_text("""
amcl:
  ros__parameters:
    use_sim_time: false
    alpha1: 0.2
    max_particles: 2000
    base_frame_id: "base_footprint"
    global_frame_id: "world"
    odom_frame_id: "odom_wheels"
    scan_topic: scan_front
    transform_tolerance: 0.5
    tf_broadcast: true
    set_initial_pose: true
    initial_pose: {x: 0.25, y: -0.5, z: 0.0, yaw: 1.5}
    laser_mount: [0.1, 0.0, 3.14159]
bt_navigator:
  ros__parameters: {default_server_timeout: 20}
""")
    values, ignored = load_params(p)
    assert values == {"base_frame": "base_footprint", "map_frame": "world", "odom_frame": "odom_wheels",
                      "scan_topic": "/scan_front", "transform_tolerance": 0.5, "tf_broadcast": True,
                      "initial_pose": (0.25, -0.5, 1.5), "laser_mount": (0.1, 0.0, 3.14159)}
    assert ignored == ["use_sim_time", "alpha1", "max_particles"]
    cfg = Ros2Config(**values).check()
    assert cfg.map_frame == "world"

    p.write_text("amcl:\n  ros__parameters:\n    transform_tolerance: soon\n")
    with pytest.raises(ValueError, match=r"nav2_params.yaml: amcl.ros__parameters.transform_tolerance: expected a "
                                         r"number, got 'soon'"):
        load_params(p)
    p.write_text("beaconloc:\n  ros__parameters:\n    base_frame: x\n")
    with pytest.raises(ValueError, match=r"beaconloc.ros__parameters.base_frame: unknown parameter"):
        load_params(p)
    p.write_text("amcl: [\n")
    with pytest.raises(ValueError, match=r"nav2_params.yaml: not YAML"):
        load_params(p)
    with pytest.raises(ValueError, match=r"--params .*missing.yaml: No such file"):
        load_params(tmp_path / "missing.yaml")


def test_config_checks():
    with pytest.raises(ValueError, match=r"--domain-id: expected 0..232"):
        Ros2Config(domain_id=233).check()
    with pytest.raises(ValueError, match="--tracker none uses none"):
        Ros2Config(tracker="none", initial_pose=(0, 0, 0)).check()
    with pytest.raises(ValueError, match="--map-frame 'odom' must differ"):
        Ros2Config(map_frame="odom").check()
    with pytest.raises(ValueError, match="--transform-tolerance"):
        Ros2Config(transform_tolerance=-1).check()


def test_dds_config_loopback_env_interface():
    xml, what = dds_config(None, environ={})
    assert xml == LOOPBACK_XML and '<NetworkInterface address="127.0.0.1"/>' in xml and what.startswith("loopback")
    assert dds_config(None, environ={"CYCLONEDDS_URI": "file:///etc/cyclone.xml"}) == (None, "CYCLONEDDS_URI")
    xml, _ = dds_config("eth0", environ={"CYCLONEDDS_URI": "x"})
    assert '<NetworkInterface name="eth0"/>' in xml
    assert '<NetworkInterface address="10.0.0.5"/>' in dds_config("10.0.0.5", environ={})[0]
    with pytest.raises(ValueError, match="--interface"):
        dds_config('eth0"/><x', environ={})


# ---------------------------------------------------------------------------------------- end to end
def _node(domain: int, *args, timeout: float = 20.0):
    env = dict(os.environ)
    env.pop("CYCLONEDDS_URI", None)
    env.pop("ROS_DOMAIN_ID", None)
    return subprocess.Popen([sys.executable, "-m", "beaconloc.jobs.cli", "ros2", "--domain-id", str(domain),
                             "--no-status", "--timeout", str(timeout), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)


@contextlib.contextmanager
def _running(proc):
    """The node's process, killed on the way out if it has not stopped (a failed assertion, a timeout)."""
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()


def _finish(proc, timeout=30):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"the node did not stop: {err[-2000:]}")
    assert proc.returncode == 0, err[-2000:]
    return out, err


def _domain() -> int:
    return random.Random(os.getpid() ^ time.time_ns()).randint(1, 232)


def _ang(a):
    return abs(math.remainder(a, 2 * math.pi))


def test_static_held_out_poses_against_a_ros2_peer():
    """60 scans at 60 held-out static poses (teleported: --tracker none), laser mounted off-centre and turned
    by pi on /tf_static, odom -> base_link on /tf with map -> odom fixed: the poses and map -> odom that come
    back have the right frame and stamp and are within 1 cm / 0.5 deg (and map -> odom within 1 cm)."""
    d = _domain()
    m = load_map(ASYM5)
    mount = (0.05, -0.02, math.pi)
    lidar = lidar_preset("simtwo").with_(T_base_laser=mount)
    rng = np.random.default_rng(7)
    lo, hi = m.field.polygon.min(0) + 0.15, m.field.polygon.max(0) - 0.15
    poses = np.c_[rng.uniform(lo[0], hi[0], 60), rng.uniform(lo[1], hi[1], 60), rng.uniform(-math.pi, math.pi, 60)]
    sim = run(World.from_map(m), lidar, scenario=static_poses(poses), seed=11)
    T_map_odom = (0.3, -0.2, 0.4)
    proc = _node(d, "--map", ASYM5, "--tracker", "none", "--max-scans", "60", "--transform-tolerance", "0.2")
    peer = rp.Peer(d)
    with _running(proc):
        assert peer.wait_for_node(20), "the node was not discovered on loopback"
        peer.w_tf_static.write(rp.TF([rp.transform("base_link", "laser", 0.0, mount)]))
        t0 = 1000.0
        stamps = t0 + 0.05 * np.arange(60)
        for k, sc in enumerate(sim.scans):
            peer.w_tf.write(rp.TF([rp.transform("odom", "base_link", stamps[k],
                                                _compose(_invert(T_map_odom), tuple(poses[k])))]))
            peer.w_scan.write(rp.laser_scan(sc, stamps[k]))
            time.sleep(0.03)
            peer.drain()
        peer.collect(lambda r: len(r["pose"]) >= 60, 5)
        out, err = _finish(proc)
    assert out.startswith("60 scans:"), out + err
    good = 0
    for p in peer.received["pose"]:
        t = rp.seconds(p.header.stamp)
        k = int(round((t - t0) / 0.05))
        e = math.hypot(p.pose.pose.position.x - poses[k, 0], p.pose.pose.position.y - poses[k, 1])
        eth = _ang(rp.yaw(p.pose.pose.orientation) - poses[k, 2])
        good += p.header.frame_id == "map" and p.header.stamp == rp.stamp(stamps[k]) and e < 0.01 \
            and math.degrees(eth) < 0.5
        cov = np.array(p.pose.covariance).reshape(6, 6)
        assert cov[0, 0] > 0 and cov[1, 1] > 0 and cov[5, 5] > 0 and cov[2, 2] == 0
    assert good >= 40, f"{good} of {len(peer.received['pose'])} poses right"
    tfs = [x for s in peer.received["tf"] for x in s.transforms if x.header.frame_id == "map"]
    assert len(tfs) >= 40 and all(x.child_frame_id == "odom" for x in tfs)
    right = sum(math.hypot(x.transform.translation.x - T_map_odom[0], x.transform.translation.y - T_map_odom[1]) < 0.01
                and _ang(rp.yaw(x.transform.rotation) - T_map_odom[2]) < math.radians(0.5) for x in tfs)
    assert right >= 40, f"map -> odom right in {right} of {len(tfs)}"
    # future-dated by the transform tolerance, as AMCL does
    tstamps = {round(rp.seconds(x.header.stamp) - 0.2, 6) for x in tfs}
    assert tstamps <= {round(s, 6) for s in stamps}
    diag = peer.received["diag"][-1].status[0]
    vals = {kv.key: kv.value for kv in diag.values}
    assert diag.name == "beaconloc: localization" and vals["tracker"] == "none" and int(vals["beacons_used"]) >= 3


def test_drive_at_20_hz_with_odometry_no_scan_dropped():
    """A robot driving a figure eight, scans at 20 Hz (best effort) and nav_msgs/Odometry at 50 Hz published in
    real time: the node (default tracker: the EKF once odometry arrives) answers every scan."""
    d = _domain()
    m = load_map(ASYM5)
    lidar = lidar_preset("simtwo").with_(scan_period=0.05, T_base_laser=(0.0, 0.0, math.pi))
    sim = run(World.from_map(m), lidar, seconds=4.05, seed=5)
    n = len(sim.scans)
    odo = sim.odometry     # stamp, ticks_left, ticks_right, x, y, theta, v, omega
    proc = _node(d, "--map", ASYM5, "--max-scans", str(n), "--laser-mount", "0,0,3.141592653589793")
    peer = rp.Peer(d)
    t0 = 500.0
    with _running(proc):
        assert peer.wait_for_node(20), "the node was not discovered on loopback"
        j = 0
        start = time.monotonic()
        for k, sc in enumerate(sim.scans):
            t_arrive = sim.truth[k, 0] + lidar.scan_period   # a sweep goes out when it is complete
            t_odom = t_arrive + 0.02                         # odometry at 50 Hz runs on
            while j < len(odo) and odo[j, 0] <= t_odom:
                peer.w_odom.write(rp.odometry(t0 + odo[j, 0], odo[j, 3:6]))
                j += 1
            peer.w_scan.write(rp.laser_scan(sc, t0 + sim.truth[k, 0]))
            peer.drain()
            delay = start + t_arrive - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        peer.collect(lambda r: len(r["pose"]) >= n - 5, 5)
        out, err = _finish(proc)
    assert out.startswith(f"{n} scans:"), out + err     # every scan answered: none dropped
    got = {p.header.stamp.sec * 10 ** 9 + p.header.stamp.nanosec: p for p in peer.received["pose"]}
    errs = []
    for k in range(n):
        p = got.get(rp.stamp(t0 + sim.truth[k, 0]).sec * 10 ** 9 + rp.stamp(t0 + sim.truth[k, 0]).nanosec)
        if p is not None:
            errs.append((math.hypot(p.pose.pose.position.x - sim.truth[k, 1], p.pose.pose.position.y - sim.truth[k, 2]),
                         _ang(rp.yaw(p.pose.pose.orientation) - sim.truth[k, 3])))
    errs = np.array(errs)
    assert len(errs) >= n - 3, f"{len(errs)} poses for {n} scans: {out}"
    assert np.percentile(errs[:, 0], 95) < 0.01 and np.degrees(np.percentile(errs[:, 1], 95)) < 0.5, errs.max(0)
    vals = {kv.key: kv.value for kv in peer.received["diag"][-1].status[0].values}
    assert vals["tracker"] == "ekf"
    # map -> odom: the pose composed with the odometry's inverse at the scan's stamp
    tfs = [x for s in peer.received["tf"] for x in s.transforms if x.header.frame_id == "map"]
    assert len(tfs) >= n - 3
    for x in tfs[5:]:
        ts = rp.seconds(x.header.stamp) - 1.0 - t0      # default tolerance 1 s
        k = int(round(ts / lidar.scan_period))
        odom_k = [np.interp(sim.truth[k, 0], odo[:, 0], odo[:, c]) for c in (3, 4, 5)]
        truth = _compose(tuple(sim.truth[k, 1:4]), _invert(tuple(odom_k)))
        assert math.hypot(x.transform.translation.x - truth[0], x.transform.translation.y - truth[1]) < 0.02


def test_missing_laser_mount_is_an_error_naming_the_frames():
    d = _domain()
    m = load_map(ASYM5)
    lidar = lidar_preset("simtwo")
    sim = run(World.from_map(m), lidar, scenario=static_poses([[0.1, 0.1, 0.2]]), seed=1)
    proc = _node(d, "--map", ASYM5, "--max-scans", "3")
    peer = rp.Peer(d)
    with _running(proc):
        assert peer.wait_for_node(20)
        for k in range(3):
            peer.w_scan.write(rp.laser_scan(sim.scans[0], 10.0 + k, frame="front_laser"))
            time.sleep(0.1)
        peer.collect(lambda r: len(r["diag"]) >= 1, 3)
        out, err = _finish(proc)
    assert "no_fix 3" in out and "no_laser_mount 3" in out
    msg = "no transform base_link -> front_laser on /tf_static or /tf"
    assert msg in out and "--laser-mount" in out
    d0 = peer.received["diag"][0].status[0]
    assert d0.level == 2 and msg in d0.message and not peer.received["pose"]


def test_initialpose_resolves_a_symmetric_layout():
    """robot-at-factory-lite has a half-turn symmetry: without a prior the fixes are ambiguous and no pose is
    published; RViz's /initialpose near the truth makes them ok, at the true pose rather than its twin."""
    d = _domain()
    m = load_map("robot-at-factory-lite")
    truth = (0.3, 0.2, 0.5)
    sim = run(World.from_map(m), lidar_preset("simtwo"), scenario=static_poses([truth], scans_per_pose=8), seed=2)
    proc = _node(d, "--map", "robot-at-factory-lite", "--tracker", "prior", "--max-scans", "8", "--laser-mount", "0,0,0")
    peer = rp.Peer(d)
    with _running(proc):
        assert peer.wait_for_node(20)
        for k in range(3):
            peer.w_scan.write(rp.laser_scan(sim.scans[k], 20.0 + 0.2 * k))
            time.sleep(0.1)
        peer.collect(lambda r: bool(r["diag"]) and len(r["hyp"]) >= 3, 3)
        assert not peer.received["pose"] and peer.received["diag"][0].status[0].message == "ambiguous"
        # the candidates on /beaconloc/hypotheses: the truth and its half-turn twin about the field's centre
        c = m.field.polygon.mean(0)
        twin = (2 * c[0] - truth[0], 2 * c[1] - truth[1], truth[2] + math.pi)
        for h in peer.received["hyp"][:3]:
            assert h.header.frame_id == "map" and len(h.poses) == 2
            got = sorted(((p.position.x, p.position.y, rp.yaw(p.orientation)) for p in h.poses),
                         key=lambda q: math.hypot(q[0] - truth[0], q[1] - truth[1]))
            for g, want in zip(got, (truth, twin)):
                assert math.hypot(g[0] - want[0], g[1] - want[1]) < 0.01 and _ang(g[2] - want[2]) < math.radians(0.5)
        cov = [0.0] * 36
        cov[0] = cov[7] = 0.1 ** 2
        cov[35] = 0.2 ** 2
        peer.w_initial.write(rp.PCovStamped(rp.Hdr(rp.stamp(20.5), "map"),
                                            rp.PCov(rp.P(rp.Pt(0.35, 0.15, 0.0), rp.quat(0.6)), cov)))
        time.sleep(0.3)
        for k in range(3, 8):
            peer.w_scan.write(rp.laser_scan(sim.scans[k], 20.0 + 0.2 * k))
            time.sleep(0.1)
        peer.collect(lambda r: len(r["pose"]) >= 5, 3)
        out, err = _finish(proc)
    assert "ambiguous 3" in out and "ok 5" in out, out
    assert [len(h.poses) for h in peer.received["hyp"][-5:]] == [1] * 5    # resolved: the fix alone
    for p in peer.received["pose"]:
        assert math.hypot(p.pose.pose.position.x - truth[0], p.pose.pose.position.y - truth[1]) < 0.01
        assert _ang(rp.yaw(p.pose.pose.orientation) - truth[2]) < math.radians(0.5)


@pytest.mark.parametrize("distro,n", [("humble", 24), ("jazzy", 16)])
def test_the_node_is_named_in_the_ros2_graph(distro, n):
    """ros_discovery_info names node ``beaconloc`` in namespace ``/`` with the participant's GUID and exactly
    the GUIDs of the readers and writers the DDS built-in topics show for that participant (so ``ros2 node
    list`` / ``ros2 node info`` see it), in the Gid layout of the distribution asked for; the participant
    carries rmw_cyclonedds's USER_DATA ``enclave=/;``."""
    d = _domain()
    proc = _node(d, "--map", ASYM5, "--timeout", "6", "--ros-distro", distro, timeout=6)
    with _running(proc):
        info, parts, pubs, subs = rp.graph(d, n, timeout=20)
        out, err = _finish(proc)
    assert info is not None, "no ros_discovery_info naming beaconloc"
    assert len(info.gid.data) == n and list(info.gid.data[16:]) == [0] * (n - 16)
    me = bytes(info.gid.data[:16])
    assert parts.get(me) == b"enclave=/;", parts.get(me)
    (node,) = info.node_entities_info_seq
    assert (node.node_namespace, node.node_name) == ("/", "beaconloc")
    readers = {bytes(g.data[:16]) for g in node.reader_gid_seq}
    writers = {bytes(g.data[:16]) for g in node.writer_gid_seq}
    assert readers == {k for k, (p, _) in subs.items() if p == me}
    assert writers == {k for k, (p, t) in pubs.items() if p == me and t != "ros_discovery_info"}
    assert {subs[k][1] for k in readers} == {"rt/scan", "rt/odom", "rt/tf", "rt/tf_static", "rt/initialpose",
                                             "rq/reinitialize_global_localizationRequest",
                                             "rq/set_initial_poseRequest"}
    assert {pubs[k][1] for k in writers} == {"rt/beaconloc/pose", "rt/tf", "rt/beaconloc/beacons",
                                            "rt/beaconloc/detections", "rt/beaconloc/hypotheses", "rt/diagnostics",
                                            "rr/reinitialize_global_localizationReply", "rr/set_initial_poseReply"}


def test_node_name_and_distro_checks():
    with pytest.raises(ValueError, match="--node-name: a ROS node name"):
        Ros2Config(node_name="my-node").check()
    with pytest.raises(ValueError, match="--ros-distro: expected a distribution name"):
        Ros2Config(ros_distro="humble 2").check()


def test_amcl_services_set_the_pose_and_reinitialize():
    """On the symmetric robot-at-factory-lite: scans are ambiguous with no prior; the set_initial_pose service
    (as Nav2 calls AMCL's) near the truth makes them ok at the true pose; reinitialize_global_localization
    forgets it, and they are ambiguous again. Each call is answered with its own GUID half and sequence."""
    d = _domain()
    m = load_map("robot-at-factory-lite")
    truth = (0.3, 0.2, 0.5)
    sim = run(World.from_map(m), lidar_preset("simtwo"), scenario=static_poses([truth], scans_per_pose=9), seed=3)
    proc = _node(d, "--map", "robot-at-factory-lite", "--tracker", "prior", "--max-scans", "9", "--laser-mount", "0,0,0")
    peer = rp.Peer(d)
    guid = 0x1122334455667788
    set_pose = rp.ServiceClient(peer.dp, "set_initial_pose", rp.InitialReq, rp.InitialRep, guid)
    reinit = rp.ServiceClient(peer.dp, "reinitialize_global_localization", rp.EmptyReq, rp.EmptyRep, guid + 1)
    statuses = []

    def send(ks):
        for k in ks:
            n = len(peer.received["diag"])
            peer.w_scan.write(rp.laser_scan(sim.scans[k], 30.0 + 0.2 * k))
            peer.collect(lambda r: len(r["diag"]) > n, 3)
            statuses.append(peer.received["diag"][-1].status[0].message)

    with _running(proc):
        assert peer.wait_for_node(20)
        end = time.monotonic() + 10
        while not (set_pose.ready() and reinit.ready()) and time.monotonic() < end:
            time.sleep(0.05)
        send(range(3))
        cov = [0.0] * 36
        cov[0] = cov[7] = 0.1 ** 2
        cov[35] = 0.2 ** 2
        rep = set_pose.call(pose=rp.PCovStamped(rp.Hdr(rp.stamp(30.5), "map"),
                                                rp.PCov(rp.P(rp.Pt(0.35, 0.15, 0.0), rp.quat(0.6)), cov)))
        assert rep is not None and (rep.request_guid, rep.request_seq) == (guid, 1), "set_initial_pose not answered"
        send(range(3, 6))
        rep = reinit.call()
        assert rep is not None and (rep.request_guid, rep.request_seq) == (guid + 1, 1), "reinitialize_global_localization not answered"
        send(range(6, 9))
        out, err = _finish(proc)
    assert statuses == ["ambiguous"] * 3 + ["ok"] * 3 + ["ambiguous"] * 3, statuses
    assert len(peer.received["pose"]) == 3
    for p in peer.received["pose"]:
        assert math.hypot(p.pose.pose.position.x - truth[0], p.pose.pose.position.y - truth[1]) < 0.01


def test_scans_stamped_at_their_last_ray():
    """A driver stamping each scan at its last ray (``--scan-stamp last``) and one known to stamp 30 ms late
    (``--scan-offset``): the poses come back stamped at the first ray's time (within 1 us: LaserScan's
    time_increment is a float32) and right."""
    d = _domain()
    m = load_map(ASYM5)
    rng = np.random.default_rng(3)
    lo, hi = m.field.polygon.min(0) + 0.2, m.field.polygon.max(0) - 0.2
    poses = np.c_[rng.uniform(lo[0], hi[0], 6), rng.uniform(lo[1], hi[1], 6), rng.uniform(-math.pi, math.pi, 6)]
    sim = run(World.from_map(m), lidar_preset("simtwo"), scenario=static_poses(poses), seed=4)
    sweep = sim.scans[0].time_increment * (len(sim.scans[0].ranges) - 1)
    assert sweep > 0.1
    proc = _node(d, "--map", ASYM5, "--tracker", "none", "--max-scans", "6", "--laser-mount", "0,0,0",
                 "--scan-stamp", "last", "--scan-offset", "-0.03")
    peer = rp.Peer(d)
    firsts = 500.0 + 0.5 * np.arange(6)
    with _running(proc):
        assert peer.wait_for_node(20)
        for k, sc in enumerate(sim.scans):
            peer.w_scan.write(rp.laser_scan(sc, firsts[k] + sweep + 0.03))   # stamped 30 ms after its last ray
            time.sleep(0.1)
        peer.collect(lambda r: len(r["pose"]) >= 6, 5)
        out, err = _finish(proc)
    got = sorted(peer.received["pose"], key=lambda p: rp.seconds(p.header.stamp))
    assert len(got) == 6, out + err
    for k, p in enumerate(got):
        want = rp.stamp(firsts[k])
        assert abs((p.header.stamp.sec - want.sec) * 1e9 + p.header.stamp.nanosec - want.nanosec) <= 1000, (p.header.stamp, want)
        assert math.hypot(p.pose.pose.position.x - poses[k, 0], p.pose.pose.position.y - poses[k, 1]) < 0.01


def test_scan_stamp_checks():
    with pytest.raises(ValueError, match="--scan-stamp: expected one of first, last"):
        Ros2Config(scan_stamp="auto").check()
    with pytest.raises(ValueError, match="--scan-offset: expected seconds within"):
        Ros2Config(scan_offset=2.0).check()


def test_realtime_priority_checks_and_refusal(tmp_path, monkeypatch):
    for bad in (0, 100, True, 5.0, "50"):
        with pytest.raises(ValueError, match=r"--realtime-priority: expected a SCHED_FIFO priority 1..99"):
            Ros2Config(realtime_priority=bad).check()
    p = tmp_path / "p.yaml"
    p.write_text("beaconloc:\n  ros__parameters:\n    realtime_priority: 40\n")
    assert load_params(p) == ({"realtime_priority": 40}, [])
    p.write_text("beaconloc:\n  ros__parameters:\n    realtime_priority: 40.5\n")
    with pytest.raises(ValueError, match=r"realtime_priority: expected a whole number, got 40.5"):
        load_params(p)
    import beaconloc.live.ros2 as R

    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")
    monkeypatch.setattr(R.os, "sched_setscheduler", refuse)
    with pytest.raises(ValueError, match=r"--realtime-priority 30: the system refused SCHED_FIFO .*rtprio.*"
                                         r"`chrt -f 30`"):
        R.set_realtime(30)


def _per_thread(pid: int, f) -> dict:
    """{thread id: f(thread id)} for the threads of process ``pid`` (one that ends meanwhile left out)."""
    out = {}
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(t)] = f(int(t))
        except ProcessLookupError:
            pass
    return out


def _fifo_allowed() -> bool:
    """Whether this process may use SCHED_FIFO (root or an rtprio limit): probed on a short-lived thread."""
    import threading

    ok = []

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            ok.append(True)
        except (PermissionError, AttributeError, OSError):
            pass
    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return bool(ok)


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler") or not _fifo_allowed(),
                    reason="SCHED_FIFO is not permitted to this user here (needs CAP_SYS_NICE or an rtprio limit)")
def test_realtime_priority_puts_every_thread_of_the_node_under_sched_fifo():
    """--realtime-priority 7: the node's main thread and the Cyclone DDS threads it started (receive, timed
    events...) all run SCHED_FIFO at priority 7 while it answers scans, as under `chrt -f 7`."""
    d = _domain()
    m = load_map(ASYM5)
    lidar = lidar_preset("simtwo")
    sim = run(World.from_map(m), lidar, scenario=static_poses([[0.6, 0.4, 0.3]]), seed=2)
    proc = _node(d, "--map", ASYM5, "--tracker", "none", "--laser-mount", "0,0,0", "--max-scans", "4",
                 "--realtime-priority", "7")
    peer = rp.Peer(d)
    with _running(proc):
        assert peer.wait_for_node(20)
        policies = _per_thread(proc.pid, lambda t: (os.sched_getscheduler(t), os.sched_getparam(t).sched_priority))
        tids = list(policies)
        for k in range(4):
            peer.w_scan.write(rp.laser_scan(sim.scans[0], 20.0 + 0.1 * k))
            time.sleep(0.1)
        out, err = _finish(proc)
    assert len(tids) >= 3, "the DDS threads should be there"   # main + Cyclone's receive / event threads
    assert set(policies.values()) == {(os.SCHED_FIFO, 7)}, policies
    assert "4 scans: ok 4" in out


def test_odom_base_prefers_tf_and_names_what_is_missing():
    """map -> odom's odometry: /tf's odom -> base_link when /tf has it, else /odom's (held ODOM_HOLD s past
    its last sample); neither: None and a no_odom error naming the missing frame."""
    node = ros2.Ros2Node(Ros2Config(map=ASYM5))
    assert node._odom_base(5.0) is None
    assert node.errors == {"no_odom": 1}
    assert "no odom -> base_link at the scan's stamp 5.000000 s on /tf or /odom (no frame 'odom' in the " \
           "transforms; frames: (none)): map -> odom not updated" == node.last_error
    node.odom.add("odom", "base_link", 4.9, 1.0, 2.0, 0.5)
    node.odom.add("odom", "base_link", 5.1, 1.2, 2.0, 0.5)
    np.testing.assert_allclose(node._odom_base(5.0), [1.1, 2.0, 0.5], atol=1e-12)
    assert node._odom_base(5.25) is None and "known from 4.900000 to 5.100000 s" in node.last_error
    node.tf.add("odom", "base_link", 5.0, -3.0, 0.0, 0.0)   # /tf has it too: the tree Nav2 uses wins
    np.testing.assert_allclose(node._odom_base(5.0), [-3.0, 0.0, 0.0], atol=1e-12)
    node2 = ros2.Ros2Node(Ros2Config(map=ASYM5))
    node2.tf.add("odom", "chassis", 5.0, 0.0, 0.0, 0.0)
    assert node2._odom_base(5.0) is None
    assert "(no frame 'base_link' in the transforms; frames: chassis, odom)" in node2.last_error


@settings(max_examples=60, deadline=None)
@given(stamp=st.floats(5.0, 50.0), dt=st.floats(1e-5, 1e-3), n=st.integers(3, 2000),
       end=st.sampled_from(["last_ray", "scan_time", "just_before", "later"]))
def test_a_scan_ready_for_the_ekf_is_deskewed_on_the_odometry(stamp, dt, n, end):
    """The node answers an EKF scan once the odometry reaches its last ray; the tracker then deskews it on
    that odometry, not on the tracked velocity, whatever the float32 rounding of LaserScan's timing fields
    (a scan ready by the node's test and not by the tracker's was deskewed by velocity: 91 of 400 in
    bench_ros2's drive when answered as soon as its odometry arrived)."""
    from beaconloc.pipeline.tracker import last_ray_time

    ti, scan_time = float(np.float32(dt)), float(np.float32(dt * n))
    stamp = M.stamp_of(M.time_msg(stamp))    # as the node reads it back: whole nanoseconds
    node = ros2.Ros2Node(Ros2Config(map=ASYM5, laser_mount=(0.0, 0.0, 0.0)))
    node.odom_source = "odom"
    t_last = {"last_ray": last_ray_time(stamp, ti, n), "scan_time": stamp + scan_time,
              "just_before": math.nextafter(last_ray_time(stamp, ti, n), 0.0), "later": stamp + scan_time + 0.02}[end]
    for t in (stamp - 0.04, stamp - 0.02, t_last):
        node.track.append(t, 0.1 * t, 0.0, 0.0)
    msg = M.LaserScan_(M.Header_(M.time_msg(stamp), "laser"), -math.pi, -math.pi + (n - 1) * 2 * math.pi / n,
                       2 * math.pi / n, ti, scan_time, 0.05, 10.0, [5.0] * n, [])
    first = msg.header.stamp
    scan = Scan(M.stamp_of(first), np.full(n, 5.0, np.float32), msg.angle_min, msg.angle_increment, 0.05, 10.0,
                ti, scan_time, np.zeros(0, np.float32), "laser")
    tracker = node._engine_for(scan, (0.0, 0.0, 0.0)).tracker
    tracker._velocity = (0.1, 0.0)     # the branch that falls back to the velocity when the odometry is short
    assert node._ready(msg, first) == tracker._deskew_on_odometry(scan) == (end != "just_before")


def test_cpu_affinity_option_checks(tmp_path):
    from beaconloc.jobs.cli import parse_cpus

    assert parse_cpus("1") == (1,) and parse_cpus("0-2,5") == (0, 1, 2, 5) and parse_cpus("2,2-3") == (2, 3)
    import typer

    for bad in ("", "a", "3-1", "-1", "1,,2"):
        with pytest.raises(typer.Exit):
            parse_cpus(bad)
    for bad in ((), (-1,), (1.0,), (True,)):
        with pytest.raises(ValueError, match=r"--cpu-affinity: expected CPU numbers"):
            Ros2Config(cpu_affinity=bad).check()
    p = tmp_path / "p.yaml"
    p.write_text("beaconloc:\n  ros__parameters:\n    cpu_affinity: [0, 1]\n")
    assert load_params(p) == ({"cpu_affinity": (0, 1)}, [])
    p.write_text("beaconloc:\n  ros__parameters:\n    cpu_affinity: 1\n")
    assert load_params(p) == ({"cpu_affinity": (1,)}, [])
    with pytest.raises(ValueError, match=r"--cpu-affinity: CPU 4096 not available to this process \(it may use "):
        ros2.set_affinity((4096,))


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is Linux's")
def test_cpu_affinity_keeps_every_thread_of_the_node_on_the_given_cpu():
    """--cpu-affinity C: the main thread and the Cyclone DDS threads it started all run on CPU C only."""
    cpu = max(os.sched_getaffinity(0))
    d = _domain()
    m = load_map(ASYM5)
    sim = run(World.from_map(m), lidar_preset("simtwo"), scenario=static_poses([[0.6, 0.4, 0.3]]), seed=2)
    proc = _node(d, "--map", ASYM5, "--tracker", "none", "--laser-mount", "0,0,0", "--max-scans", "2",
                 "--cpu-affinity", str(cpu))
    peer = rp.Peer(d)
    with _running(proc):
        assert peer.wait_for_node(20)
        sets = _per_thread(proc.pid, os.sched_getaffinity)
        for k in range(2):
            peer.w_scan.write(rp.laser_scan(sim.scans[0], 30.0 + 0.1 * k))
            time.sleep(0.1)
        out, err = _finish(proc)
    assert len(sets) >= 3 and all(s == {cpu} for s in sets.values()), sets
    assert "2 scans: ok 2" in out


def _without_sys_nice() -> list:
    """A command prefix that runs a program without the right to real-time scheduling: as root,
    ``setpriv`` drops CAP_SYS_NICE (the rtprio limit here is 0); a user who may not use SCHED_FIFO needs
    none; None when neither applies."""
    import shutil

    if os.geteuid() == 0:
        return ["setpriv", "--bounding-set", "-sys_nice"] if shutil.which("setpriv") else None
    return [] if not _fifo_allowed() else None


@pytest.mark.skipif(not hasattr(os, "sched_setscheduler") or _without_sys_nice() is None,
                    reason="no way here to run the node without the right to SCHED_FIFO (setpriv)")
def test_realtime_priority_refused_is_a_one_line_error_from_the_cli():
    """Without CAP_SYS_NICE or an rtprio limit, `beaconloc ros2 --realtime-priority 20` stops at once with
    exit code 2 and says how to permit it (no traceback, no node left running)."""
    env = {k: v for k, v in os.environ.items() if k not in ("CYCLONEDDS_URI", "ROS_DOMAIN_ID")}
    p = subprocess.run(_without_sys_nice() + [sys.executable, "-m", "beaconloc.jobs.cli", "ros2", "--map", ASYM5,
                                              "--domain-id", str(_domain()), "--no-status", "--timeout", "5",
                                              "--realtime-priority", "20"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "--realtime-priority 20: the system refused SCHED_FIFO" in p.stderr and "chrt -f 20" in p.stderr
    assert "Traceback" not in p.stderr
