"""The 2-D transform buffer (io/tf.py) against hand-computed compositions, and /tf read from recordings."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from beaconloc.io.recording import RecordingWriter, open_recording
from beaconloc.io.tf import (
    TFError,
    TransformBuffer,
    compose,
    invert,
    laser_mount_from_tf,
    odometry_from_poses,
    odometry_from_tf,
    pick_base_frame,
)

H = math.pi / 2


def test_compose_and_invert_by_hand():
    # base at (1, 2) turned 90 deg; laser 0.5 m ahead of the base, turned 90 deg more
    np.testing.assert_allclose(compose([1, 2, H], [0.5, 0, H]), [1, 2.5, math.pi], atol=1e-12)
    # T_a_b = (1, 0, 90 deg): a's origin is at -1 along b's x, i.e. T_b_a = R(-90 deg)(-1, 0) = (0, 1, -90 deg)
    np.testing.assert_allclose(invert([1, 0, H]), [0, 1, -H], atol=1e-12)
    np.testing.assert_allclose(compose([1, 0, H], invert([1, 0, H])), [0, 0, 0], atol=1e-12)


poses = st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-math.pi, math.pi))


@settings(max_examples=200, deadline=None)
@given(poses, poses, poses)
def test_composition_is_associative_and_inverse_undoes(a, b, c):
    left = compose(compose(a, b), c)
    right = compose(a, compose(b, c))
    np.testing.assert_allclose(left[:2], right[:2], atol=1e-9)
    assert abs(math.remainder(left[2] - right[2], 2 * math.pi)) < 1e-9
    back = compose(invert(a), compose(a, b))
    np.testing.assert_allclose(back[:2], b[:2], atol=1e-9)
    assert abs(math.remainder(back[2] - b[2], 2 * math.pi)) < 1e-9


def _tree():
    """odom -> base (moving), base -> mast (static), mast -> laser (static), odom -> map (odom is the
    parent of map, as in the NAV350 bag)."""
    b = TransformBuffer()
    b.add("odom", "base", 0.0, 0.0, 0.0, 0.0)
    b.add("odom", "base", 1.0, 1.0, 0.0, H)
    b.add("/base", "mast", 5.0, 0.2, 0.0, 0.0, static=True)  # leading slash: ROS 1 names
    b.add("mast", "laser", 5.0, 0.0, 0.1, math.pi, static=True)
    b.add("odom", "map", 0.0, 2.0, 0.0, H, static=True)
    return b


def test_chain_lookup_hand_computed():
    b = _tree()
    np.testing.assert_allclose(b.lookup("base", "laser"), [0.2, 0.1, math.pi], atol=1e-12)
    np.testing.assert_allclose(b.lookup("laser", "base"), invert([0.2, 0.1, math.pi]), atol=1e-12)
    # at t = 0.5: base halfway, (0.5, 0, 45 deg); laser = base * (0.2, 0.1, pi)
    c, s = math.cos(H / 2), math.sin(H / 2)
    want = [0.5 + 0.2 * c - 0.1 * s, 0.2 * s + 0.1 * c, H / 2 + math.pi - 2 * math.pi]
    np.testing.assert_allclose(b.lookup("odom", "laser", 0.5), want, atol=1e-12)
    # through the common ancestor odom, up an edge (map's parent is odom): T_map_base = T_odom_map^-1 T_odom_base
    # at t = 1: base at (1, 0, 90 deg) in odom, map at (2, 0, 90 deg) in odom -> base at (0, 1, 0) in map
    np.testing.assert_allclose(b.lookup("map", "base", 1.0), [0.0, 1.0, 0.0], atol=1e-12)
    assert b.is_static("base", "laser") and not b.is_static("map", "base")
    assert b.frames() == ["base", "laser", "map", "mast", "odom"]


def test_yaw_interpolates_along_the_short_arc_across_pi():
    b = TransformBuffer()
    b.add("odom", "base", 0.0, 0, 0, math.radians(170))
    b.add("odom", "base", 1.0, 0, 0, math.radians(-170))
    assert math.degrees(b.lookup("odom", "base", 0.5)[2]) == pytest.approx(180.0)
    assert math.degrees(b.lookup("odom", "base", 0.25)[2]) == pytest.approx(175.0)


def test_errors_name_the_frames():
    b = _tree()
    with pytest.raises(TFError, match="no extrapolation"):
        b.lookup("odom", "base", 1.5)
    np.testing.assert_allclose(b.lookup("odom", "base", 1.05, tolerance=0.1), [1, 0, H])
    with pytest.raises(TFError, match="no frame 'nowhere'.*frames: base, laser, map, mast, odom"):
        b.lookup("nowhere", "base", 0.5)
    b.add("world", "other", 0, 0, 0, 0)
    with pytest.raises(TFError, match="separate trees"):
        b.lookup("other", "base", 0.5)
    with pytest.raises(TFError, match="frame 'base' has two parents: 'odom' and 'world'"):
        b.add("world", "base", 0, 0, 0, 0)
    with pytest.raises(TFError, match="changes over time"):
        b.lookup("odom", "laser")
    with pytest.raises(TFError, match="not finite"):
        b.add("odom", "x", 0, math.nan, 0, 0)


def test_laser_mount_from_tf_static_repeated_and_moving():
    b = _tree()
    assert pick_base_frame(b, None) == "base_link"  # neither default present: named in the errors
    np.testing.assert_allclose(laser_mount_from_tf(b, "base", "laser"), [0.2, 0.1, math.pi], atol=1e-12)
    with pytest.raises(TFError, match="base frame 'base_link' to the scan frame 'laser'.*no frame 'base_link'"):
        laser_mount_from_tf(b, pick_base_frame(b, None), "laser")
    # a mount repeated on /tf (dynamic but constant), and one that moves
    r = TransformBuffer()
    for k in range(5):
        r.add("base_footprint", "nav", 0.1 * k, 0.194, 0.0, 0.0)
        r.add("base_footprint", "pan", 0.1 * k, 0.1, 0.0, 0.1 * k)
    assert pick_base_frame(r, None) == "base_footprint"
    np.testing.assert_allclose(laser_mount_from_tf(r, "base_footprint", "nav"), [0.194, 0, 0], atol=1e-12)
    with pytest.raises(TFError, match="moves during the recording.*--laser-mount"):
        laser_mount_from_tf(r, "base_footprint", "pan")


def test_odometry_from_poses_hand_computed():
    # 0.5 m ahead in 0.5 s while turning 0.1 rad, then a step sideways in the turned frame
    t = [0.0, 0.5, 1.0]
    p = [[0, 0, 0], [0.5, 0, 0.1], [0.5 - 0.2 * math.sin(0.1), 0.2 * math.cos(0.1), 0.1]]
    o = odometry_from_poses(t, p)
    np.testing.assert_allclose(o[:, :4], np.column_stack([t, p]))
    np.testing.assert_allclose(o[0, 4:], [1.0, 0.2], atol=1e-12)
    np.testing.assert_allclose(o[1, 4:], [0.0, 0.0], atol=1e-12)  # the sideways step: no forward motion
    np.testing.assert_allclose(o[2, 4:], o[1, 4:])


def test_odometry_from_tf_only_where_every_edge_is_known():
    b = TransformBuffer()
    for k in range(11):  # odom -> base at 10 Hz over 1 s, base -> wheel at 4 Hz from 0.25 s
        b.add("odom", "base", 0.1 * k, 0.1 * k, 0.0, 0.0)
    for k in range(1, 5):
        b.add("base", "wheel", 0.25 * k, 0.0, 0.0, 0.0)
    o = odometry_from_tf(b, "odom", "base")
    np.testing.assert_allclose(o[:, 0], np.arange(11) * 0.1)
    np.testing.assert_allclose(o[:, 1], np.arange(11) * 0.1)
    np.testing.assert_allclose(o[:, 4], 1.0)
    w = odometry_from_tf(b, "odom", "wheel")
    assert w[0, 0] == pytest.approx(0.25) and w[-1, 0] == pytest.approx(1.0)  # the span both edges cover
    assert odometry_from_tf(b, "nowhere", "base") is None
    b.add("odom", "fixed", 0, 1, 0, 0, static=True)
    assert odometry_from_tf(b, "odom", "fixed") is None  # a static chain is no odometry


@pytest.mark.parametrize("storage,name", [("mcap", "rec"), ("ros1", "rec.bag")])
def test_tf_and_tf_static_round_trip(tmp_path, storage, name):
    p = tmp_path / name
    with RecordingWriter(p, storage) as w:
        w.write_transforms("/tf_static", 1.0, [("base_footprint", "laser", 0.1, -0.05, H)])
        for k in range(5):
            w.write_transforms("/tf", 1.0 + 0.1 * k, [("odom", "base_footprint", 0.05 * k, 0.0, 0.02 * k),
                                                       ("odom", "map", 1.0, 2.0, -0.5)])
    with open_recording(p) as rec:
        assert rec.tf_topics() == ["/tf", "/tf_static"]
        buf = rec.transforms()
    assert buf.is_static("base_footprint", "laser")
    np.testing.assert_allclose(buf.lookup("base_footprint", "laser"), [0.1, -0.05, H], atol=1e-12)
    np.testing.assert_allclose(buf.lookup("odom", "base_footprint", 1.25), [0.125, 0, 0.05], atol=1e-12)
    np.testing.assert_allclose(buf.lookup("map", "odom", 1.2), invert([1.0, 2.0, -0.5]), atol=1e-12)
    o = odometry_from_tf(buf, "odom", "base_footprint")
    assert o.shape == (5, 6)
    np.testing.assert_allclose(o[:-1, 4], 0.5 * np.cos(0.02 * np.arange(4)) + 0.0, rtol=1e-3)
