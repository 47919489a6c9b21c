"""Beacon maps: the YAML format of DESIGN.md, validated, and the built-in maps.

A map file::

    name: my-field                      # optional
    beacons:                            # required, at least one; ids unique
      - {id: B1, x: 0.90, y: 0.65, radius: 0.05}  # metres; radius 0 = point or flat reflector
    field: {x_min: -0.85, x_max: 0.85, y_min: -0.6, y_max: 0.6}   # optional; or a polygon:
    # field: [[x, y], [x, y], [x, y], ...]
    walls: [[x1, y1, x2, y2], ...]      # optional segments
    objects:                            # optional other scene objects (clutter for the simulator)
      - {type: cylinder, x: 0.2, y: 0.1, radius: 0.08}
      - {type: box, x: -0.3, y: 0.2, width: 0.2, height: 0.1, yaw: 0.3}

``field`` is where the robot can be: pose hypotheses outside it are discarded.

Beacon ids are text, kept exactly as written in the file: ``B1``, ``NE``, ``R0001``, ``105`` (the text
"105"), ``007`` (stays "007", not 7), ``1.0`` (stays "1.0"). Any YAML scalar but a boolean or null; not
empty, no leading/trailing spaces, no control characters (an id must survive a CSV cell). The C++ core
and the pipeline work with beacon *indices* (position in ``beacons``); :meth:`Map.index_of` and
:attr:`Map.ids` translate at the edge, where ids are read or written.
"""
from __future__ import annotations

import math
import numbers
import re
from dataclasses import dataclass
from dataclasses import field as dc_field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml


class MapError(ValueError):
    """A map file or built-in name that cannot be used; the message names the file and the field."""


class UnknownBeaconId(ValueError, KeyError):
    """A beacon id that the map does not have (:meth:`Map.index_of`); the message names the id and the
    map's ids. Both a ValueError (bad input) and a KeyError (a failed lookup)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class Beacon:
    """A map beacon: ``id`` its name as written in the map (text; an int given here becomes its decimal
    text), centre (``x``, ``y``) and ``radius`` in metres (0 = a point or flat reflector)."""

    id: str
    x: float
    y: float
    radius: float = 0.0

    def __post_init__(self):
        if isinstance(self.id, numbers.Integral) and not isinstance(self.id, bool):
            object.__setattr__(self, "id", str(int(self.id)))
        elif not isinstance(self.id, str):
            raise TypeError(f"Beacon.id: expected text (or an integer), got {self.id!r}")


@dataclass(frozen=True)
class Cylinder:
    """A cylindrical scene object (clutter: a leg, a pole, a bin)."""

    x: float
    y: float
    radius: float


@dataclass(frozen=True)
class Box:
    """A rectangular scene object of size width (along its x) by height (along its y), turned by yaw."""

    x: float
    y: float
    width: float
    height: float
    yaw: float = 0.0

    def corners(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        hw, hh = self.width / 2, self.height / 2
        local = np.array([[hw, hh], [-hw, hh], [-hw, -hh], [hw, -hh]])
        return local @ np.array([[c, s], [-s, c]]) + [self.x, self.y]

    def segments(self) -> np.ndarray:
        """The four sides as (4, 4) segments [x1, y1, x2, y2]."""
        c = self.corners()
        return np.hstack([c, np.roll(c, -1, axis=0)])


@dataclass(frozen=True)
class Field:
    """The area the robot can be in, as a polygon (N, 2) in the map frame."""

    polygon: np.ndarray

    @classmethod
    def rectangle(cls, x_min, x_max, y_min, y_max) -> "Field":
        return cls(np.array([[x_min, y_min], [x_max, y_min], [x_max, y_max], [x_min, y_max]], float))

    def contains(self, x, y, margin: float = 0.0) -> np.ndarray:
        """True where (x, y) lies inside the polygon grown by ``margin`` metres (even-odd rule)."""
        if np.ndim(x) == 0 and np.ndim(y) == 0:
            return np.bool_(self._contains_point(float(x), float(y), float(margin)))
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        poly = self.polygon
        inside = np.zeros(np.broadcast(x, y).shape, bool)
        n = len(poly)
        for i in range(n):
            x1, y1 = poly[i]
            x2, y2 = poly[(i + 1) % n]
            crosses = (y1 > y) != (y2 > y)
            with np.errstate(divide="ignore", invalid="ignore"):
                xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
            inside ^= crosses & (x < xc)
        if margin > 0:
            inside |= self.distance_to_border(x, y) <= margin
        return inside

    def _contains_point(self, x: float, y: float, margin: float) -> bool:
        """Scalar form of :meth:`contains` (a tracker asks once per hypothesis and scan)."""
        poly = self.polygon.tolist()
        inside = False
        n = len(poly)
        for i in range(n):
            (x1, y1), (x2, y2) = poly[i], poly[(i + 1) % n]
            if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
                inside = not inside
        if inside or margin <= 0:
            return inside
        for i in range(n):
            (ax, ay), (bx, by) = poly[i], poly[(i + 1) % n]
            ex, ey = bx - ax, by - ay
            t = min(max(((x - ax) * ex + (y - ay) * ey) / max(ex * ex + ey * ey, 1e-300), 0.0), 1.0)
            if math.hypot(x - ax - t * ex, y - ay - t * ey) <= margin:
                return True
        return False

    def distance_to_border(self, x, y) -> np.ndarray:
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        poly = self.polygon
        d = np.full(np.broadcast(x, y).shape, np.inf)
        for i in range(len(poly)):
            a, b = poly[i], poly[(i + 1) % len(poly)]
            ab = b - a
            t = np.clip(((x - a[0]) * ab[0] + (y - a[1]) * ab[1]) / max(ab @ ab, 1e-300), 0, 1)
            d = np.minimum(d, np.hypot(x - a[0] - t * ab[0], y - a[1] - t * ab[1]))
        return d

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max)."""
        p = self.polygon
        return float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max())


@dataclass(frozen=True)
class Map:
    """Beacons, the field the robot can be in, walls (K, 4) and other scene objects."""

    beacons: tuple[Beacon, ...]
    name: str = "map"
    field: Field | None = None
    walls: np.ndarray = dc_field(default_factory=lambda: np.zeros((0, 4)))
    objects: tuple = ()
    source: str = "<memory>"

    @property
    def beacon_xy(self) -> np.ndarray:
        """(N, 2) beacon centres."""
        return np.array([[b.x, b.y] for b in self.beacons], float)

    @property
    def beacon_radii(self) -> np.ndarray:
        return np.array([b.radius for b in self.beacons], float)

    @property
    def ids(self) -> tuple[str, ...]:
        """The beacon ids as written, in map order: ``ids[k]`` names beacon index ``k``."""
        return tuple(b.id for b in self.beacons)

    @property
    def beacon_ids(self) -> np.ndarray:
        """:attr:`ids` as a numpy str array (index it with beacon indices)."""
        return np.array(self.ids, dtype=str)

    def index_of(self, beacon_id) -> int:
        """The beacon index of ``beacon_id`` (text as in the map; an int means its decimal text). A text
        that is not an id but reads as an integer (``3.0``, ``+3``, ``03``) matches the id written as that
        integer (``3``) when the map has one: how integer ids come out of spreadsheets.
        :class:`UnknownBeaconId` naming the map and its ids when none matches."""
        k = self._index_of_id.get(beacon_id if isinstance(beacon_id, str) else _int_text(beacon_id))
        if k is None and isinstance(beacon_id, str):
            alt = _int_text(beacon_id)
            k = None if alt is None else self._index_of_id.get(alt)
        if k is None:
            raise UnknownBeaconId(f"beacon id {str(beacon_id)!r} is not in map {self.name!r} (ids {self.ids_text()})")
        return k

    def ids_text(self, limit: int = 12) -> str:
        """The ids for a message: ``B1, B2, B3`` (the first ``limit``, then ``... (N in all)``)."""
        ids = self.ids
        head = ", ".join(ids[:limit])
        return head if len(ids) <= limit else f"{head}, ... ({len(ids)} in all)"

    @property
    def _index_of_id(self) -> dict:
        d = self.__dict__.get("_index_cache")
        if d is None:
            d = {b.id: k for k, b in enumerate(self.beacons)}
            object.__setattr__(self, "_index_cache", d)
        return d

    def bounds(self, pad: float = 0.0) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) around the field and the beacons."""
        pts = [self.beacon_xy]
        if self.field is not None:
            pts.append(self.field.polygon)
        if len(self.walls):
            pts.append(self.walls.reshape(-1, 2))
        p = np.vstack(pts)
        return (p[:, 0].min() - pad, p[:, 0].max() + pad, p[:, 1].min() - pad, p[:, 1].max() + pad)


BUILTIN_MAPS = ("robot-at-factory-lite", "robot-at-factory-lite-asym5", "eurobot-2018-orange",
                "eurobot-2018-green")


def _num(value: Any, where: str, src: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MapError(f"{src}: {where}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise MapError(f"{src}: {where}: expected a finite number, got {value!r}")
    return v


def _field_from(raw: Any, src: str) -> Field:
    if isinstance(raw, dict):
        keys = ("x_min", "x_max", "y_min", "y_max")
        for k in keys:
            if k not in raw:
                raise MapError(f"{src}: field.{k}: missing")
        v = {k: _num(raw[k], f"field.{k}", src) for k in keys}
        if v["x_min"] >= v["x_max"] or v["y_min"] >= v["y_max"]:
            raise MapError(f"{src}: field: x_min < x_max and y_min < y_max required, got {raw}")
        return Field.rectangle(v["x_min"], v["x_max"], v["y_min"], v["y_max"])
    if isinstance(raw, list):
        if len(raw) < 3:
            raise MapError(f"{src}: field: a polygon needs at least 3 vertices, got {len(raw)}")
        pts = []
        for i, p in enumerate(raw):
            if not isinstance(p, (list, tuple)) or len(p) != 2:
                raise MapError(f"{src}: field[{i}]: expected [x, y], got {p!r}")
            pts.append([_num(p[0], f"field[{i}][0]", src), _num(p[1], f"field[{i}][1]", src)])
        poly = np.array(pts, float)
        area = 0.5 * float(np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]))
        if not abs(area) > 0:
            raise MapError(f"{src}: field: the polygon encloses no area (its vertices are on a line, repeated or "
                           "it crosses itself into cancelling halves)")
        return Field(poly)
    raise MapError(f"{src}: field: expected {{x_min, x_max, y_min, y_max}} or a list of [x, y], got {raw!r}")


def _object_from(raw: Any, i: int, src: str):
    where = f"objects[{i}]"
    if not isinstance(raw, dict):
        raise MapError(f"{src}: {where}: expected a mapping, got {raw!r}")
    kind = raw.get("type")
    def need(key):
        if key not in raw:
            raise MapError(f"{src}: {where}.{key}: missing")
        return _num(raw[key], f"{where}.{key}", src)
    if kind == "cylinder":
        r = need("radius")
        if r <= 0:
            raise MapError(f"{src}: {where}.radius: must be positive, got {r}")
        return Cylinder(need("x"), need("y"), r)
    if kind == "box":
        w, h = need("width"), need("height")
        if w <= 0 or h <= 0:
            raise MapError(f"{src}: {where}: width and height must be positive")
        yaw = _num(raw.get("yaw", 0.0), f"{where}.yaw", src)
        return Box(need("x"), need("y"), w, h, yaw)
    raise MapError(f"{src}: {where}.type: expected 'cylinder' or 'box', got {kind!r}")


def _int_text(value) -> str | None:
    """The decimal text of an integer given as an int, an integral float or a numeral text
    (``"3.0"`` -> ``"3"``); None when ``value`` is no integer."""
    if isinstance(value, bool):
        return None
    if isinstance(value, numbers.Integral):
        return str(int(value))
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return str(int(f)) if math.isfinite(f) and f.is_integer() else None


def _id_text(value: Any, where: str, src: str) -> str:
    """A beacon id as text (module docstring); MapError naming ``where`` for anything else."""
    if isinstance(value, bool) or value is None:
        raise MapError(f"{src}: {where}: expected a text or number, got {value!r} (quote it to use it as a name)")
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):  # only from a dict built in Python: YAML gives the text
        raise MapError(f"{src}: {where}: expected a text or an integer, got the float {value!r} (give its text)")
    if not isinstance(value, str):
        raise MapError(f"{src}: {where}: expected a text or number, got {type(value).__name__} {value!r}")
    if value == "":
        raise MapError(f"{src}: {where}: empty (an empty id means 'unknown' in an observations CSV)")
    if value != value.strip():
        raise MapError(f"{src}: {where}: {value!r} has leading or trailing spaces")
    if any(not c.isprintable() for c in value):
        raise MapError(f"{src}: {where}: {value!r} holds a control character")
    return value


def _check_apart(beacons: list, src: str) -> None:
    """Two beacons may not overlap: centres at least r_i + r_j apart, and never the same point."""
    if len(beacons) < 2:
        return
    xy = np.array([[b.x, b.y] for b in beacons], float)
    r = np.array([b.radius for b in beacons], float)
    n = len(beacons)
    step = max(1, (1 << 20) // n)  # rows of the distance matrix per block (8 MB an array; 10,000 beacons: 2.4 GB at once)
    for i0 in range(0, n, step):
        rows = slice(i0, min(n, i0 + step))
        d = np.hypot(xy[rows, None, 0] - xy[None, :, 0], xy[rows, None, 1] - xy[None, :, 1])
        bad = (d < r[rows, None] + r[None, :]) | (d == 0)
        k = np.arange(rows.stop - i0)
        bad[k, k + i0] = False  # (the diagonal)
        if bad.any():  # the first pair in row order, as over the whole matrix
            a, j = (int(v) for v in np.argwhere(bad)[0])
            i = i0 + a
            raise MapError(f"{src}: beacons[{j}]: overlaps beacons[{i}] (ids {beacons[j].id!r} and {beacons[i].id!r}: "
                           f"centres {d[a, j]:.4g} m apart, radii {r[i]:g} + {r[j]:g} m)")


def map_from_dict(data: Any, source: str = "<memory>") -> Map:
    """Validate a parsed map document; every error names ``source`` and the offending field."""
    src = source
    if not isinstance(data, dict):
        raise MapError(f"{src}: expected a mapping with a 'beacons' list at the top level")
    if "beacons" not in data:
        raise MapError(f"{src}: beacons: missing")
    raw_beacons = data["beacons"]
    if not isinstance(raw_beacons, list) or not raw_beacons:
        raise MapError(f"{src}: beacons: expected a non-empty list of {{id, x, y, radius}}")
    beacons, seen = [], {}
    for i, b in enumerate(raw_beacons):
        where = f"beacons[{i}]"
        if not isinstance(b, dict):
            raise MapError(f"{src}: {where}: expected a mapping {{id, x, y, radius}}, got {b!r}")
        for k in ("id", "x", "y"):
            if k not in b:
                raise MapError(f"{src}: {where}.{k}: missing")
        bid = _id_text(b["id"], f"{where}.id", src)
        if bid in seen:
            raise MapError(f"{src}: {where}.id {bid!r} repeats beacons[{seen[bid]}].id")
        seen[bid] = i
        radius = _num(b.get("radius", 0.0), f"{where}.radius", src)
        if radius < 0:
            raise MapError(f"{src}: {where}.radius: must be >= 0, got {radius}")
        beacons.append(Beacon(bid, _num(b["x"], f"{where}.x", src), _num(b["y"], f"{where}.y", src), radius))
    _check_apart(beacons, src)
    fld = _field_from(data["field"], src) if data.get("field") is not None else None
    walls = np.zeros((0, 4))
    if data.get("walls") is not None:
        if not isinstance(data["walls"], list):
            raise MapError(f"{src}: walls: expected a list of [x1, y1, x2, y2]")
        rows = []
        for i, w in enumerate(data["walls"]):
            if not isinstance(w, (list, tuple)) or len(w) != 4:
                raise MapError(f"{src}: walls[{i}]: expected [x1, y1, x2, y2], got {w!r}")
            rows.append([_num(v, f"walls[{i}][{j}]", src) for j, v in enumerate(w)])
        walls = np.array(rows, float).reshape(-1, 4)
    objects = ()
    if data.get("objects") is not None:
        if not isinstance(data["objects"], list):
            raise MapError(f"{src}: objects: expected a list")
        objects = tuple(_object_from(o, i, src) for i, o in enumerate(data["objects"]))
    name = data.get("name", Path(source).stem if source != "<memory>" else "map")
    return Map(tuple(beacons), str(name), fld, walls, objects, source)


class _MapLoader(yaml.SafeLoader):
    """yaml.SafeLoader that also reads YAML 1.2 floats without a dot (``1e-3``, ``-2E+1``), which YAML 1.1
    (PyYAML) would otherwise load as strings and the map would reject as 'expected a number', and
    that keeps the value of every ``id`` key as the text written (``007`` stays ``"007"``, ``105``
    becomes ``"105"``); a boolean or null ``id`` stays what it is, for map_from_dict to reject."""

    def construct_mapping(self, node, deep=False):
        mapping = super().construct_mapping(node, deep=deep)
        for key_node, value_node in node.value:  # merged (<<) keys are already flattened in
            if (isinstance(key_node, yaml.ScalarNode) and key_node.value == "id"
                    and isinstance(value_node, yaml.ScalarNode)
                    and value_node.tag not in ("tag:yaml.org,2002:bool", "tag:yaml.org,2002:null")):
                mapping["id"] = value_node.value
        return mapping


_MapLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"))


def load_map(name_or_path: str | Path) -> Map:
    """Load a built-in map by name (see ``BUILTIN_MAPS``) or a YAML map file by path."""
    text_name = str(name_or_path)
    path = Path(text_name)
    if text_name in BUILTIN_MAPS:
        res = resources.files("beaconloc") / "data" / "maps" / f"{text_name}.yaml"
        return map_from_dict(yaml.load(res.read_text(), Loader=_MapLoader), f"built-in:{text_name}")
    if not path.suffix and not path.exists():
        raise MapError(f"{text_name}: unknown built-in map; choose one of {', '.join(BUILTIN_MAPS)} "
                       "or give the path of a YAML map file")
    if not path.is_file():
        raise MapError(f"{text_name}: no such map file")
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_MapLoader)
    except UnicodeDecodeError as e:
        raise MapError(f"{text_name}: not a YAML map file: not UTF-8 text (byte {e.object[e.start]:#04x} at "
                       f"offset {e.start})") from None
    except yaml.YAMLError as e:
        raise MapError(f"{text_name}: not valid YAML: {' '.join(str(e).split())}") from None
    except OSError as e:
        raise MapError(f"{text_name}: cannot read: {e.strerror or e}") from None
    return map_from_dict(data, text_name)


#: m: how far outside the map's field an --initial-pose may lie (check_initial_pose).
INITIAL_POSE_MARGIN = 0.5


def check_initial_pose(m, pose, what: str = "--initial-pose") -> None:
    """An initial pose more than INITIAL_POSE_MARGIN outside the map's field contradicts the map (often:
    millimetres given for metres, or another map's frame): a ValueError naming both. (Within the
    margin: a start pose typed by hand at the field's edge is used.)"""
    if pose is None or m.field is None:
        return
    x, y = float(pose[0]), float(pose[1])
    if not m.field.contains(x, y, margin=INITIAL_POSE_MARGIN):
        x0, x1, y0, y1 = m.field.bounds
        raise ValueError(f"{what}: ({x:g}, {y:g}) is outside the field of map {m.name!r} "
                         f"(x {x0:g}..{x1:g}, y {y0:g}..{y1:g} m); positions are in metres")
