"""A 2-D transform buffer for the frames of a recording's ``/tf`` and ``/tf_static`` (tf2 without ROS).

Symbols (REP-103 / REP-105):

    T_a_b = (x, y, yaw)     frame ``b``'s pose in frame ``a``: a point p_b in b is p_a = R(yaw) p_b + (x, y)
                            (metres, radians); the ``header.frame_id -> child_frame_id`` transform of a
                            ``geometry_msgs/TransformStamped`` is T_header_child
    compose(T_a_b, T_b_c)   = T_a_c = (R_ab t_bc + t_ab, yaw_ab + yaw_bc)
    invert(T_a_b)           = T_b_a = (-R_ab^T t_ab, -yaw_ab)
    edge                    one parent -> child link of the tree, each child having one parent (tf2's rule):
                            static (``/tf_static``: one value, valid at every time) or dynamic (a time series)
    lookup(target, source, t)  T_target_source at stamp ``t``: the edges from ``source`` and from ``target``
                            up to their lowest common ancestor, each at ``t``, composed

A dynamic edge at ``t`` is linearly interpolated between its two bracketing samples (x, y linearly; yaw
along the shorter arc); before its first or after its last sample it is an extrapolation, refused
(:class:`TFError`) unless it is within ``tolerance`` seconds of the span, when the end sample is used.
Only the planar part of each transform is kept: x, y of the translation and the yaw (rotation about z)
of the quaternion; z, roll and pitch are dropped (a 2-D LiDAR mounted level).

Frame names are compared without a leading ``/`` (ROS 1's ``/base_link`` is ``base_link``).

A recording's buffer keeps every sample and refuses a frame with two parents. A live stream's
(``TransformBuffer(cache_time=10, replace_parent=True)``, the ROS 2 node) keeps ``cache_time`` seconds of
each dynamic edge behind its newest sample, and a new parent replaces a child's edge, as tf2 does.
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Tuple

import numpy as np

__all__ = ["TFError", "TransformBuffer", "compose", "invert", "yaw_from_quaternion", "wrap",
           "laser_mount_from_tf", "odometry_from_tf", "pick_base_frame", "DEFAULT_BASE_FRAMES",
           "odometry_from_poses", "frame_name"]


class TFError(ValueError):
    """A transform that cannot be looked up (unknown frame, frames not connected, extrapolation)."""


def wrap(a):
    """Angles wrapped to (-pi, pi] (numpy arrays or floats)."""
    w = np.mod(np.asarray(a, dtype=np.float64) + np.pi, 2 * np.pi) - np.pi
    w = np.where(w == -np.pi, np.pi, w)
    return float(w) if w.ndim == 0 else w


def frame_name(name: str) -> str:
    """A frame id as tf2 compares it: without leading slashes."""
    return str(name).lstrip("/")


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Yaw (rotation about z, ZYX convention) of a unit quaternion, in (-pi, pi]."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def compose(a, b) -> np.ndarray:
    """T_a_c = T_a_b * T_b_c for ``a`` = T_a_b and ``b`` = T_b_c, each (3,) or (N, 3) [x, y, yaw]
    (broadcast); yaw wrapped to (-pi, pi]."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = a[..., 0] + c * b[..., 0] - s * b[..., 1]
    y = a[..., 1] + s * b[..., 0] + c * b[..., 1]
    return np.stack(np.broadcast_arrays(x, y, wrap(a[..., 2] + b[..., 2])), axis=-1)


def invert(a) -> np.ndarray:
    """T_b_a from T_a_b, (3,) or (N, 3)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a[..., 2]), np.sin(a[..., 2])
    x = -(c * a[..., 0] + s * a[..., 1])
    y = -(-s * a[..., 0] + c * a[..., 1])
    return np.stack([x, y, wrap(-a[..., 2])], axis=-1)


@dataclass
class _Edge:
    parent: str
    static: bool
    t: List[float] = field(default_factory=list)
    v: List[Tuple[float, float, float]] = field(default_factory=list)
    _arr: Optional[Tuple[np.ndarray, np.ndarray]] = None  # (stamps (K,), values (K, 3) yaw unwrapped), sorted

    def insert(self, stamp: float, vals: Tuple[float, float, float]) -> None:
        """Keep ``t`` sorted (a sample at a stamp already held replaces it: the last one wins)."""
        t = self.t
        if not t or stamp > t[-1]:
            t.append(stamp)
            self.v.append(vals)
            return
        i = bisect.bisect_left(t, stamp)
        if i < len(t) and t[i] == stamp:
            self.v[i] = vals
        else:
            t.insert(i, stamp)
            self.v.insert(i, vals)

    def arrays(self) -> Tuple[np.ndarray, np.ndarray]:
        """(stamps (K,), values (K, 3) with the yaw unwrapped), sorted, for vectorised lookups."""
        if self._arr is None:
            t = np.asarray(self.t, dtype=np.float64)
            v = np.asarray(self.v, dtype=np.float64).reshape(-1, 3).copy()
            v[:, 2] = np.unwrap(v[:, 2])
            self._arr = (t, v)
        return self._arr

    def at(self, child: str, stamp: float, tolerance: float) -> Tuple[float, float, float]:
        """The edge at one stamp, in pure Python (a live node's per-scan lookups): interpolated between
        the bracketing samples, the yaw along the shorter arc; the end sample within ``tolerance``."""
        t, v = self.t, self.v
        if self.static:
            return v[0]
        if stamp < t[0] - tolerance or stamp > t[-1] + tolerance:
            raise TFError(f"transform {self.parent} -> {child} is known from {t[0]:.6f} to {t[-1]:.6f} s, "
                          f"not at {stamp:.6f} s (no extrapolation)")
        if stamp <= t[0]:
            return v[0]
        if stamp >= t[-1]:
            return v[-1]
        i = bisect.bisect_right(t, stamp)
        a, b = v[i - 1], v[i]
        u = (stamp - t[i - 1]) / (t[i] - t[i - 1])
        return (a[0] + u * (b[0] - a[0]), a[1] + u * (b[1] - a[1]),
                math.remainder(a[2] + u * math.remainder(b[2] - a[2], 2 * math.pi), 2 * math.pi))


class TransformBuffer:
    """The planar frame tree of a recording (see the module docstring). Fill it with :meth:`add`, then
    :meth:`lookup` (one stamp) or :meth:`lookup_many` (an array of stamps)."""

    def __init__(self, cache_time: Optional[float] = None, replace_parent: bool = False):
        """``cache_time`` (s): keep only the samples of a dynamic edge within this of its newest (None: all);
        ``replace_parent``: a child's new parent replaces its edge (else a :class:`TFError`)."""
        if cache_time is not None and not (math.isfinite(cache_time) and cache_time > 0):
            raise ValueError(f"cache_time must be a positive number of seconds, got {cache_time!r}")
        self.cache_time = cache_time
        self.replace_parent = bool(replace_parent)
        self._edges: Dict[str, _Edge] = {}  # child -> its edge to the parent

    # -- filling -----------------------------------------------------------------------------------
    def add(self, parent: str, child: str, stamp: float, x: float, y: float, yaw: float,
            static: bool = False) -> None:
        """One sample of T_parent_child at ``stamp`` (s). A static sample replaces the edge's value (it
        holds at every time). A child frame has one parent: another parent is a :class:`TFError`."""
        parent, child = frame_name(parent), frame_name(child)
        if parent == child:
            raise TFError(f"transform from frame {parent!r} to itself")
        vals = (float(x), float(y), float(yaw))
        if not all(math.isfinite(v) for v in vals) or not math.isfinite(float(stamp)):
            raise TFError(f"transform {parent} -> {child} at {stamp!r} s is not finite: {vals}")
        e = self._edges.get(child)
        if e is None or (e.parent != parent and self.replace_parent):
            e = self._edges[child] = _Edge(parent, static)
        elif e.parent != parent:
            raise TFError(f"frame {child!r} has two parents: {e.parent!r} and {parent!r}")
        if static:
            e.static, e.t, e.v = True, [float(stamp)], [vals]
        elif not e.static:
            e.insert(float(stamp), vals)
            if self.cache_time is not None and e.t[0] < e.t[-1] - self.cache_time:
                del_to = bisect.bisect_left(e.t, e.t[-1] - self.cache_time)
                del e.t[:del_to], e.v[:del_to]
        e._arr = None

    def latest(self, parent: str, child: str) -> Optional[float]:
        """The newest sample's stamp of the edge ``parent -> child`` (inf when static; None: no such edge)."""
        e = self._edges.get(frame_name(child))
        if e is None or e.parent != frame_name(parent) or not e.t:
            return None
        return math.inf if e.static else e.t[-1]

    def add_quaternion(self, parent: str, child: str, stamp: float, translation, rotation,
                       static: bool = False) -> None:
        """:meth:`add` from a translation (x, y, z) and a unit quaternion (x, y, z, w)."""
        self.add(parent, child, stamp, translation[0], translation[1], yaw_from_quaternion(*rotation), static)

    # -- the tree ----------------------------------------------------------------------------------
    def frames(self) -> List[str]:
        """Every frame named in the buffer, sorted."""
        return sorted(set(self._edges) | {e.parent for e in self._edges.values()})

    def __contains__(self, frame: str) -> bool:
        f = frame_name(frame)
        return f in self._edges or any(e.parent == f for e in self._edges.values())

    def __len__(self) -> int:
        return len(self._edges)

    def parent(self, frame: str) -> Optional[str]:
        e = self._edges.get(frame_name(frame))
        return None if e is None else e.parent

    def is_static(self, parent: str, child: str) -> bool:
        """Whether the chain from ``parent`` down to ``child`` has only static edges."""
        return all(self._edges[c].static for c, _ in self._chain_edges(frame_name(parent), frame_name(child)))

    def _path_up(self, frame: str) -> List[str]:
        path, seen = [frame], {frame}
        while frame in self._edges:
            frame = self._edges[frame].parent
            if frame in seen:
                raise TFError(f"the frames form a loop through {frame!r}")
            path.append(frame)
            seen.add(frame)
        return path

    def _chain_edges(self, target: str, source: str) -> List[Tuple[str, int]]:
        """The edges from ``target`` to ``source``: (child, +1) to walk down (T_parent_child), (child, -1)
        to walk up (its inverse), in the order of composition."""
        for f in (target, source):
            if f not in self:
                raise TFError(f"no frame {f!r} in the transforms; frames: {', '.join(self.frames()) or '(none)'}")
        up_s, up_t = self._path_up(source), self._path_up(target)
        common = next((f for f in up_s if f in set(up_t)), None)
        if common is None:
            raise TFError(f"no transform between frames {target!r} and {source!r}: they are in separate trees "
                          f"(roots {up_t[-1]!r} and {up_s[-1]!r}); frames: {', '.join(self.frames())}")
        ups = [(c, -1) for c in up_t[:up_t.index(common)]]
        downs = [(c, +1) for c in reversed(up_s[:up_s.index(common)])]
        return ups + downs

    # -- lookups -----------------------------------------------------------------------------------
    def _edge_at(self, child: str, stamps: np.ndarray, tolerance: float) -> np.ndarray:
        e = self._edges[child]
        t, v = e.arrays()
        if e.static:
            return np.broadcast_to(v[0], (stamps.size, 3)).copy()
        lo, hi = stamps.min(), stamps.max()
        if lo < t[0] - tolerance or hi > t[-1] + tolerance:
            bad = lo if lo < t[0] - tolerance else hi
            raise TFError(f"transform {e.parent} -> {child} is known from {t[0]:.6f} to {t[-1]:.6f} s, "
                          f"not at {bad:.6f} s (no extrapolation)")
        out = np.column_stack([np.interp(stamps, t, v[:, k]) for k in range(3)])
        out[:, 2] = wrap(out[:, 2])
        return out

    def lookup_many(self, target: str, source: str, stamps, tolerance: float = 0.0) -> np.ndarray:
        """T_target_source at each of ``stamps`` (N,) -> (N, 3) [x, y, yaw]. ``tolerance`` (s): how far a
        stamp may lie outside a dynamic edge's samples (its end sample is then used)."""
        target, source = frame_name(target), frame_name(source)
        s = np.asarray(stamps, dtype=np.float64).reshape(-1)
        out = np.zeros((s.size, 3))
        if target == source:
            if target not in self:
                raise TFError(f"no frame {target!r} in the transforms; frames: {', '.join(self.frames()) or '(none)'}")
            return out
        if s.size == 0:
            return out
        if not np.all(np.isfinite(s)):
            raise TFError("lookup stamps must be finite")
        for child, sign in self._chain_edges(target, source):
            T = self._edge_at(child, s, tolerance)
            out = compose(out, T if sign > 0 else invert(T))
        return out

    def lookup(self, target: str, source: str, stamp: Optional[float] = None,
               tolerance: float = 0.0) -> np.ndarray:
        """T_target_source at ``stamp`` (3,). ``stamp=None`` only for a chain of static edges. (One stamp:
        the edges are interpolated in plain Python, a few microseconds; :meth:`lookup_many` for arrays.)"""
        if stamp is None:
            if not self.is_static(target, source):
                raise TFError(f"transform {frame_name(target)} -> {frame_name(source)} changes over time: "
                              "give a stamp")
            stamp = 0.0
        target, source = frame_name(target), frame_name(source)
        stamp = float(stamp)
        if not math.isfinite(stamp):
            raise TFError("lookup stamps must be finite")
        if target == source:
            if target not in self:
                raise TFError(f"no frame {target!r} in the transforms; frames: {', '.join(self.frames()) or '(none)'}")
            return np.zeros(3)
        x = y = yaw = 0.0
        for child, sign in self._chain_edges(target, source):
            ex, ey, eyaw = self._edges[child].at(child, stamp, tolerance)
            if sign < 0:  # the inverse of T_parent_child
                c, s = math.cos(eyaw), math.sin(eyaw)
                ex, ey, eyaw = -(c * ex + s * ey), s * ex - c * ey, -eyaw
            c, s = math.cos(yaw), math.sin(yaw)
            x, y, yaw = x + c * ex - s * ey, y + s * ex + c * ey, yaw + eyaw
        return np.array([x, y, float(wrap(yaw))])

    def samples(self, parent: str, child: str) -> Tuple[np.ndarray, np.ndarray]:
        """The stamps (K,) and values (K, 3) of the one dynamic edge ``parent -> child`` (yaw wrapped)."""
        parent, child = frame_name(parent), frame_name(child)
        e = self._edges.get(child)
        if e is None or e.parent != parent:
            raise TFError(f"no transform {parent} -> {child} recorded")
        t, v = e.arrays()
        v = v.copy()
        v[:, 2] = wrap(v[:, 2])
        return t.copy(), v

    def stamps_between(self, target: str, source: str) -> np.ndarray:
        """The sorted union of the sample stamps of the dynamic edges between two frames (empty when the
        chain is static): the stamps at which the chain changes."""
        chain = self._chain_edges(frame_name(target), frame_name(source))
        ts = [self._edges[c].arrays()[0] for c, _ in chain if not self._edges[c].static]
        return np.unique(np.concatenate(ts)) if ts else np.zeros(0)


def odometry_from_poses(stamps, poses) -> np.ndarray:
    """(M, 6) [stamp, x, y, theta, v, omega] from a pose track T_odom_base (M, 3) at ``stamps`` (M,):
    v = the forward displacement in the previous pose's frame / dt, omega = the heading change / dt, from
    each sample to the next (the last row repeats the one before; a single sample has zero velocity)."""
    t = np.asarray(stamps, dtype=np.float64).reshape(-1)
    p = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    out = np.zeros((t.size, 6))
    out[:, 0], out[:, 1:4] = t, p
    if t.size > 1:
        dt = np.diff(t)
        d = compose(invert(p[:-1]), p[1:])
        out[:-1, 4] = d[:, 0] / dt
        out[:-1, 5] = d[:, 2] / dt
        out[-1, 4:] = out[-2, 4:]
    return out


#: Base frames tried, in order, when none is named (REP-105's base_link, then the common base_footprint).
DEFAULT_BASE_FRAMES = ("base_link", "base_footprint")
#: Largest change of the laser mount over a recording still taken as one fixed mount (m, rad).
MOUNT_TOLERANCE = (1e-3, 1e-3)


def pick_base_frame(buf: TransformBuffer, base_frame: Optional[str]) -> str:
    """``base_frame`` when given, else the first of :data:`DEFAULT_BASE_FRAMES` in ``buf`` (else
    ``base_link``, for the error messages)."""
    if base_frame is not None:
        return frame_name(base_frame)
    return next((f for f in DEFAULT_BASE_FRAMES if f in buf), DEFAULT_BASE_FRAMES[0])


def laser_mount_from_tf(buf: TransformBuffer, base_frame: str, laser_frame: str) -> np.ndarray:
    """T_base_laser (3,) from the frame tree: static, or a dynamic chain that stays within
    :data:`MOUNT_TOLERANCE` over its samples (a mount repeated on ``/tf``; its mean is taken). A chain
    that moves more, or frames that are not connected, are a :class:`TFError` naming both frames."""
    base, laser = frame_name(base_frame), frame_name(laser_frame)
    missing = [f for f in (base, laser) if f not in buf]
    if missing:
        raise TFError(f"no transform from the base frame {base!r} to the scan frame {laser!r} in the "
                      f"recording's /tf: no frame {' or '.join(repr(m) for m in missing)}; "
                      f"frames: {', '.join(buf.frames()) or '(none)'}")
    try:
        stamps = buf.stamps_between(base, laser)
    except TFError as e:
        raise TFError(f"no transform from the base frame {base!r} to the scan frame {laser!r}: {e}") from None
    if stamps.size == 0:
        return buf.lookup(base, laser)
    T = buf.lookup_many(base, laser, stamps, tolerance=math.inf)
    spread_xy = float(np.max(np.hypot(*(T[:, :2] - T[0, :2]).T)))
    spread_yaw = float(np.max(np.abs(wrap(T[:, 2] - T[0, 2]))))
    if spread_xy > MOUNT_TOLERANCE[0] or spread_yaw > MOUNT_TOLERANCE[1]:
        raise TFError(f"the transform {base} -> {laser} moves during the recording (by {spread_xy:.4f} m, "
                      f"{math.degrees(spread_yaw):.3f} deg); beaconloc takes one fixed laser mount: give "
                      "--laser-mount")
    d = wrap(T[:, 2] - T[0, 2])
    return np.array([T[:, 0].mean(), T[:, 1].mean(), wrap(T[0, 2] + d.mean())])


def odometry_from_tf(buf: TransformBuffer, odom_frame: str, base_frame: str) -> Optional[np.ndarray]:
    """Wheel odometry T_odom_base over time from the frame tree as (M, 6) [stamp, x, y, theta, v, omega]
    (see :func:`odometry_from_poses`), sampled where the chain's dynamic edges have samples, inside the
    span where all of them are known. None when the two frames are not both in the tree or the chain
    between them never changes; a :class:`TFError` when they are not connected."""
    odom, base = frame_name(odom_frame), frame_name(base_frame)
    if odom not in buf or base not in buf or odom == base:
        return None
    chain = buf._chain_edges(odom, base)
    spans = [buf._edges[c].arrays()[0] for c, _ in chain if not buf._edges[c].static]
    if not spans:
        return None
    lo, hi = max(t[0] for t in spans), min(t[-1] for t in spans)
    stamps = np.unique(np.concatenate(spans))
    stamps = stamps[(stamps >= lo) & (stamps <= hi)]
    if stamps.size < 2:
        return None
    return odometry_from_poses(stamps, buf.lookup_many(odom, base, stamps))
