"""Direct XCDR1 encoders and decoders of the node's per-scan messages (``struct``, no IDL machinery).

The ``cyclonedds`` package serialises an IDL struct field by field in Python: 100-200 us for a
PoseWithCovarianceStamped, a TFMessage or an Odometry, 130 us to read a 360-ray LaserScan - about
0.5 ms of every scan's path. These functions produce and read the same bytes in 5-20 us:

    encode_pose(PoseWithCovarianceStamped_) -> bytes     encode_tf(TFMessage_) -> bytes
    decode(data, type) -> the message                    (LaserScan_, Odometry_, TFMessage_; any other
                                                           type, or a big-endian / XCDR2 sample, goes to
                                                           ``type.deserialize``)

Layout (``ros2_msgs`` docstring): a 4-byte encapsulation header ``00 01 00 00`` (CDR little endian),
then the fields in order, each aligned to its own size (at most 8) counted from the end of the header;
a string is a uint32 length including the NUL, its UTF-8 bytes and the NUL; a sequence a uint32 count
and its elements. ``tests/test_ros2.py`` checks each encoder byte for byte against ``serialize()`` and
each decoder against ``deserialize()`` on random messages.

:class:`RawIO` writes bytes and takes samples through ``cyclonedds``' C layer (``ddspy_write`` /
``ddspy_take``, what ``DataWriter.write`` and ``DataReader.take`` call after and before their own
serialisation); where that layer differs (another ``cyclonedds`` version) it falls back to the
public ``write`` / ``take`` with the same messages.
"""
from __future__ import annotations

import struct

from beaconloc.live import ros2_msgs as M

__all__ = ["encode_pose", "encode_tf", "decode", "RawIO", "HEADER"]

#: The encapsulation header of a little-endian XCDR1 sample.
HEADER = b"\x00\x01\x00\x00"

_U32 = struct.Struct("<I")
_I32U32 = struct.Struct("<iI")
_F7 = struct.Struct("<7f")        # LaserScan's angle_min .. range_max
_D7 = struct.Struct("<7d")        # Pose: position x, y, z, orientation x, y, z, w
_D36 = struct.Struct("<36d")      # a 6x6 covariance
_D6 = struct.Struct("<6d")        # Twist: linear, angular


class _Out:
    """A little-endian CDR buffer; offsets count from the end of the encapsulation header."""

    __slots__ = ("parts", "n")

    def __init__(self):
        self.parts, self.n = [HEADER], 0

    def _align(self, k: int) -> None:
        pad = -self.n % k
        if pad:
            self.parts.append(b"\x00" * pad)
            self.n += pad

    def put(self, st: struct.Struct, align: int, *values) -> None:
        self._align(align)
        self.parts.append(st.pack(*values))
        self.n += st.size

    def string(self, s: str) -> None:
        b = s.encode("utf-8") + b"\x00"
        self.put(_U32, 4, len(b))
        self.parts.append(b)
        self.n += len(b)

    def header(self, h) -> None:
        self.put(_I32U32, 4, h.stamp.sec, h.stamp.nanosec)
        self.string(h.frame_id)

    def bytes(self) -> bytes:
        out = b"".join(self.parts)
        return out + b"\x00" * (-len(out) % 4)   # DataWriter.write pads the sample to 4 bytes


def encode_pose(msg) -> bytes:
    """geometry_msgs/PoseWithCovarianceStamped as XCDR1 (the bytes of ``msg.serialize()``)."""
    o = _Out()
    o.header(msg.header)
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    o.put(_D7, 8, p.x, p.y, p.z, q.x, q.y, q.z, q.w)
    o.put(_D36, 8, *msg.pose.covariance)
    return o.bytes()


def encode_tf(msg) -> bytes:
    """tf2_msgs/TFMessage as XCDR1 (the bytes of ``msg.serialize()``)."""
    o = _Out()
    o.put(_U32, 4, len(msg.transforms))
    for t in msg.transforms:
        o.header(t.header)
        o.string(t.child_frame_id)
        tr, q = t.transform.translation, t.transform.rotation
        o.put(_D7, 8, tr.x, tr.y, tr.z, q.x, q.y, q.z, q.w)
    return o.bytes()


class _In:
    """Reads a little-endian CDR sample (``data`` with its header); ``struct.error`` past the end."""

    __slots__ = ("d", "i")

    def __init__(self, data: bytes):
        self.d, self.i = data, 4

    def get(self, st: struct.Struct, align: int):
        self.i += -(self.i - 4) % align
        v = st.unpack_from(self.d, self.i)
        self.i += st.size
        return v

    def string(self) -> str:
        (n,) = self.get(_U32, 4)
        if n < 1 or self.i + n > len(self.d):
            raise struct.error("bad string length")
        s = self.d[self.i:self.i + n - 1].decode("utf-8")
        self.i += n
        return s

    def header(self):
        sec, nsec = self.get(_I32U32, 4)
        return M.Header_(stamp=M.Time_(sec=sec, nanosec=nsec), frame_id=self.string())

    def floats(self) -> list:
        (n,) = self.get(_U32, 4)
        if self.i + 4 * n > len(self.d):
            raise struct.error("sequence past the end")
        v = list(struct.unpack_from(f"<{n}f", self.d, self.i))
        self.i += 4 * n
        return v


def _scan(r: _In):
    h = r.header()
    a = r.get(_F7, 4)
    return M.LaserScan_(header=h, angle_min=a[0], angle_max=a[1], angle_increment=a[2], time_increment=a[3],
                        scan_time=a[4], range_min=a[5], range_max=a[6], ranges=r.floats(), intensities=r.floats())


def _pose_cov(r: _In):
    v = r.get(_D7, 8)
    return M.PoseWithCovariance_(pose=M.Pose_(position=M.Point_(v[0], v[1], v[2]),
                                              orientation=M.Quaternion_(v[3], v[4], v[5], v[6])),
                                 covariance=list(r.get(_D36, 8)))


def _odom(r: _In):
    h = r.header()
    child = r.string()
    pose = _pose_cov(r)
    t = r.get(_D6, 8)
    return M.Odometry_(header=h, child_frame_id=child, pose=pose,
                       twist=M.TwistWithCovariance_(twist=M.Twist_(linear=M.Vector3_(t[0], t[1], t[2]),
                                                                   angular=M.Vector3_(t[3], t[4], t[5])),
                                                    covariance=list(r.get(_D36, 8))))


def _tf(r: _In):
    (n,) = r.get(_U32, 4)
    out = []
    for _ in range(n):
        h = r.header()
        child = r.string()
        v = r.get(_D7, 8)
        out.append(M.TransformStamped_(header=h, child_frame_id=child,
                                       transform=M.Transform_(translation=M.Vector3_(v[0], v[1], v[2]),
                                                              rotation=M.Quaternion_(v[3], v[4], v[5], v[6]))))
    return M.TFMessage_(transforms=out)


_DECODERS = {M.LaserScan_: _scan, M.Odometry_: _odom, M.TFMessage_: _tf}


def decode(data: bytes, typ):
    """The message of type ``typ`` in the sample ``data`` (with its encapsulation header): the direct
    decoder for a little-endian XCDR1 LaserScan_, Odometry_ or TFMessage_, else (or when the direct
    decoder finds the sample malformed) ``typ.deserialize(data)``, with its own errors."""
    f = _DECODERS.get(typ)
    if f is not None and data[:2] == HEADER[:2]:
        try:
            return f(_In(data))
        except (struct.error, UnicodeDecodeError):
            pass
    return typ.deserialize(data)


class RawIO:
    """Writes encoded bytes and takes raw samples through ``cyclonedds``' C layer (module docstring);
    ``ok`` False: that layer is not the one expected and the public API is used."""

    #: The cyclonedds releases whose C layer this was checked against (tests/test_ros2.py); on any other
    #: release the public API is used, so a changed private call can never put wrong bytes on the wire.
    CHECKED = ("11.",)

    def __init__(self):
        from importlib.metadata import PackageNotFoundError, version

        self.ok = False
        try:
            checked = version("cyclonedds").startswith(self.CHECKED)
        except PackageNotFoundError:
            checked = False
        if not checked:
            return
        try:
            from cyclonedds.pub import ddspy_write
            from cyclonedds.sub import ddspy_take
            self._write, self._take, self.ok = ddspy_write, ddspy_take, True
        except ImportError:
            self.ok = False

    def write(self, writer, msg, encode) -> None:
        """``writer.write(msg)`` with ``encode(msg)``'s bytes."""
        if self.ok:
            try:
                ret = self._write(writer._ref, encode(msg))
            except (AttributeError, TypeError):
                self.ok = False
            else:
                if ret < 0:
                    from cyclonedds.core import DDSException
                    raise DDSException(ret, f"Occurred while writing sample in {writer!r}")
                return
        writer.write(msg)

    def take(self, reader, typ, n: int = 256) -> list:
        """Up to ``n`` valid samples of ``reader`` decoded by :func:`decode` (``reader.take`` else)."""
        if self.ok:
            from cyclonedds.core import InstanceState, SampleState, ViewState
            try:
                ret = self._take(reader._ref, SampleState.Any | ViewState.Any | InstanceState.Any, n)
            except (AttributeError, TypeError):
                self.ok = False
            else:
                if isinstance(ret, int):
                    from cyclonedds.core import DDSException
                    raise DDSException(ret, f"Occurred while taking data in {reader!r}")
                return [decode(data, typ) for data, info in ret if info.valid_data]
        return [s for s in reader.take(N=n) if getattr(s, "sample_info", None) is None or s.sample_info.valid_data]
