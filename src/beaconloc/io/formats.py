"""The CSV files of the user-facing contract (DESIGN.md): poses, ground truth, observations, odometry.

All files are UTF-8 (a BOM is accepted), comma-separated, one header line, one record per line;
blank lines are skipped; fields are stripped of surrounding spaces. Units: seconds, metres, radians.

- ``POSES.csv``: ``stamp,x,y,theta,var_x,var_y,var_theta,n_beacons,status`` exactly as the first nine
  columns (more may follow, e.g. ``n_hypotheses,event``); one row per input scan/epoch in input order.
  ``(x, y, theta)`` = ``T_map_base``; ``var_*`` its marginal variances (empty = unknown);
  ``n_beacons`` = beacons used; ``status`` in ``ok | ambiguous | no_fix``; a ``no_fix`` row has empty
  pose fields and an ``ok``/``ambiguous`` row has a finite pose.
- ``TRUTH.csv``: ``stamp,x,y,theta`` (true ``T_map_base``), stamps strictly increasing.
- Observations: ``stamp,beacon,range,bearing[,range_sigma,bearing_sigma]``; consecutive rows sharing a
  stamp form one epoch; ``beacon`` = the map's beacon id as text, exactly as the map writes it (``B1``,
  ``007``, ``105``; a cell holding a comma is quoted), empty = identity unknown (``""`` in
  :class:`Epoch`); ``range`` (m, > 0) or ``bearing`` (rad, in the robot base frame) empty = not measured (NaN),
  at least one of them per row; sigmas (> 0) empty or absent = NaN (use the configured default).
- Odometry: ``stamp,v,omega`` (body velocity, m/s and rad/s, holding from this stamp on).

Stamps: every reader rejects NaN/inf stamps and a stamp smaller than the one before it with a
:class:`FormatError`; files are never sorted, because POSES rows must stay in input order and a
decreasing stamp is the sign of a merged or corrupt file. TRUTH additionally rejects repeated stamps
(the truth at that instant would be ambiguous). Readers of TRUTH, observations and odometry locate
their columns by name (any order, extra columns ignored). Every error names file, line and column.

Writers write floats with ``repr`` (shortest exact round trip) and flush each POSES row.
"""
from __future__ import annotations

import csv
import io
import math
import os
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence

import numpy as np

from beaconloc.model.epoch import Epoch

__all__ = [
    "FormatError", "POSES_COLUMNS", "TRUTH_COLUMNS", "OBSERVATION_COLUMNS", "ODOMETRY_COLUMNS",
    "STATUSES", "PosesWriter", "write_poses", "read_poses", "write_truth", "read_truth", "Epoch",
    "read_observations", "write_observations", "read_odometry_csv", "write_odometry_csv",
]

POSES_COLUMNS = ("stamp", "x", "y", "theta", "var_x", "var_y", "var_theta", "n_beacons", "status")
TRUTH_COLUMNS = ("stamp", "x", "y", "theta")
OBSERVATION_COLUMNS = ("stamp", "beacon", "range", "bearing")
OBSERVATION_SIGMA_COLUMNS = ("range_sigma", "bearing_sigma")
ODOMETRY_COLUMNS = ("stamp", "v", "omega")
STATUSES = ("ok", "ambiguous", "no_fix")


class FormatError(ValueError):
    """A CSV file that does not follow its format. ``path``, ``line`` (1 = header; 0 = the file as a
    whole) and ``column`` (or None) locate the problem."""

    def __init__(self, path, line: int, column: Optional[str], message: str):
        self.path, self.line, self.column = str(path), line, column
        where = f"{path}:{line}" if line else f"{path}"
        col = f": column '{column}'" if column else ""
        super().__init__(f"{where}{col}: {message}")


# ------------------------------------------------------------------------------------------------
# reading helpers
# ------------------------------------------------------------------------------------------------
def _fmt(v) -> str:
    """A float as the shortest string that reads back exactly; NaN/None -> empty."""
    if v is None:
        return ""
    f = float(v)
    if math.isnan(f):
        return ""
    return repr(f)


class _Table:
    """A parsed CSV: header, and rows as (line number, fields)."""

    def __init__(self, path, required: Sequence[str], exact_prefix: bool = False):
        self.path = Path(path)
        try:
            data = self.path.read_bytes()
        except FileNotFoundError:
            raise FormatError(path, 0, None, "no such file") from None
        except OSError as err:
            raise FormatError(path, 0, None, f"cannot read: {err.strerror or err}") from None
        try:
            text = data.decode("utf-8-sig")
        except UnicodeDecodeError as err:
            line = data[: err.start].count(b"\n") + 1
            raise FormatError(path, line, None, f"not UTF-8 text (byte 0x{data[err.start]:02x})") from None
        if "\x00" in text:
            line = text[: text.index("\x00")].count("\n") + 1
            raise FormatError(path, line, None, "NUL byte in a text file")
        reader = csv.reader(io.StringIO(text, newline=""), skipinitialspace=True, strict=True)
        self.rows: List[tuple] = []
        header = None
        try:
            for fields in reader:
                if not fields or (len(fields) == 1 and not fields[0].strip()):
                    continue
                fields = [f.strip() for f in fields]
                if header is None:
                    header = fields
                    self.header_line = reader.line_num
                else:
                    self.rows.append((reader.line_num, fields))
        except csv.Error as err:
            raise FormatError(path, reader.line_num, None, f"malformed CSV: {err}") from None
        want = ",".join(required)
        if header is None:
            raise FormatError(path, 1, None, f"empty file; expected the header '{want}'")
        self.header = header
        if len(set(header)) != len(header):
            dup = sorted({h for h in header if header.count(h) > 1})
            raise FormatError(path, self.header_line, dup[0], "column appears more than once in the header")
        if exact_prefix:
            if tuple(header[: len(required)]) != tuple(required):
                raise FormatError(path, self.header_line, None,
                                  f"header must start with '{want}', got '{','.join(header)}'")
        else:
            missing = [c for c in required if c not in header]
            if missing:
                raise FormatError(path, self.header_line, missing[0],
                                  f"missing column(s) {', '.join(missing)}; header is '{','.join(header)}'")
        self.index = {h: i for i, h in enumerate(header)}
        for line, fields in self.rows:
            if len(fields) != len(header):
                raise FormatError(path, line, None,
                                  f"{len(fields)} fields for {len(header)} columns ({','.join(header)})")

    def error(self, line: int, column: Optional[str], message: str) -> FormatError:
        return FormatError(self.path, line, column, message)

    def get(self, fields, column: str) -> str:
        return fields[self.index[column]]

    def number(self, line, fields, column, *, allow_empty=False, finite=True, positive=False,
               nonneg=False) -> float:
        s = self.get(fields, column)
        if s == "":
            if allow_empty:
                return math.nan
            raise self.error(line, column, "empty value")
        try:
            v = float(s)
        except ValueError:
            raise self.error(line, column, f"not a number: {s!r}") from None
        if finite and not math.isfinite(v):
            raise self.error(line, column, f"not finite: {s!r}")
        if positive and not v > 0:
            raise self.error(line, column, f"must be > 0, got {s!r}")
        if nonneg and not v >= 0:
            raise self.error(line, column, f"must be >= 0, got {s!r}")
        return v

    def integer(self, line, fields, column, *, allow_empty=False, empty_value=-1) -> int:
        s = self.get(fields, column)
        if s == "":
            if allow_empty:
                return empty_value
            raise self.error(line, column, "empty value")
        try:
            v = int(s)
        except ValueError:
            try:  # "3.0", as pandas writes an integer column that has empty cells
                fv = float(s)
            except ValueError:
                fv = math.nan
            if not (math.isfinite(fv) and fv.is_integer()):
                raise self.error(line, column, f"not an integer: {s!r}") from None
            v = int(fv)
        if v < 0:
            raise self.error(line, column, f"must be >= 0, got {s!r}")
        return v

    def stamps(self, *, strict: bool = False) -> np.ndarray:
        out = np.empty(len(self.rows))
        prev = -math.inf
        for k, (line, fields) in enumerate(self.rows):
            s = self.number(line, fields, "stamp")
            if s < prev or (strict and s == prev):
                raise self.error(line, "stamp", f"stamp {self.get(fields, 'stamp')} "
                                 f"{'does not increase' if strict else 'decreases'} (previous row: {prev!r})")
            out[k] = prev = s
        return out


def _open_for_write(path):
    p = Path(path)
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    return open(p, "w", newline="", encoding="utf-8")


def _columns_of(data, names: Sequence[str], what: str) -> List[np.ndarray]:
    """Columns from a dict of arrays or an (N, len(names)) array."""
    if isinstance(data, dict):
        missing = [n for n in names if n not in data]
        if missing:
            raise ValueError(f"{what}: missing {', '.join(missing)}")
        cols = [np.asarray(data[n], dtype=np.float64).reshape(-1) for n in names]
    else:
        a = np.asarray(data, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != len(names):
            raise ValueError(f"{what} must be (N, {len(names)}) [{', '.join(names)}], got shape {a.shape}")
        cols = [a[:, i] for i in range(len(names))]
    n = cols[0].size
    if any(c.size != n for c in cols):
        raise ValueError(f"{what}: columns of different lengths")
    return cols


def _check_stamps_for_write(stamp: np.ndarray, what: str, strict: bool = False) -> None:
    if not np.all(np.isfinite(stamp)):
        raise ValueError(f"{what}: stamps must be finite")
    d = np.diff(stamp)
    if np.any(d < 0) or (strict and np.any(d == 0)):
        raise ValueError(f"{what}: stamps must be {'strictly increasing' if strict else 'non-decreasing'}")


# ------------------------------------------------------------------------------------------------
# POSES.csv
# ------------------------------------------------------------------------------------------------
def _status_name(status) -> str:
    if isinstance(status, str):
        if status in STATUSES:
            return status
    else:
        try:
            i = int(status)  # FixStatus-like enums and ints: ok=0, ambiguous=1, no_fix=2
        except (TypeError, ValueError):
            i = -1
        if 0 <= i < len(STATUSES):
            return STATUSES[i]
    raise ValueError(f"status must be one of {', '.join(STATUSES)} (or 0/1/2), got {status!r}")


class PosesWriter:
    """Streams ``POSES.csv`` row by row (each row flushed, so a crash or Ctrl-C keeps what was done).

    ``PosesWriter(path, extra_columns=("n_hypotheses", "event"))`` as a context manager; then
    ``write(stamp, x, y, theta, var_x, var_y, var_theta, n_beacons, status, **extra)``. For ``no_fix``
    the pose and variances are written empty whatever is passed; for ``ok``/``ambiguous`` the pose must
    be finite and variances finite and >= 0 or None/NaN (unknown). Extra columns not given are empty.
    """

    def __init__(self, path, extra_columns: Sequence[str] = (), atomic: bool = True):
        """``atomic``: rows go to a hidden ``.NAME.partial`` beside ``path``, renamed to ``path`` when the
        writer is closed without an exception (a failed or killed run leaves no POSES.csv that looks
        complete; an existing one is replaced only by a complete one). ``atomic=False``: rows appear in
        ``path`` as they are written (live logs)."""
        self.path = Path(path)
        self.extra_columns = tuple(extra_columns)
        bad = [c for c in self.extra_columns if c in POSES_COLUMNS or not c or "," in c]
        if bad or len(set(self.extra_columns)) != len(self.extra_columns):
            raise ValueError(f"bad extra columns {self.extra_columns!r}")
        self._target = self.path.with_name(f".{self.path.name}.partial") if atomic else self.path
        self._f = _open_for_write(self._target)
        self._w = csv.writer(self._f, lineterminator="\n")
        self._w.writerow(POSES_COLUMNS + self.extra_columns)
        self._f.flush()
        self._last = -math.inf
        self.n_rows = 0

    def write(self, stamp, x=None, y=None, theta=None, var_x=None, var_y=None, var_theta=None,
              n_beacons: int = 0, status="ok", **extra) -> None:
        if self._f.closed:
            raise ValueError(f"{self.path}: writer is closed")
        st = _status_name(status)
        s = float(stamp)
        if not math.isfinite(s):
            raise ValueError(f"stamp must be finite, got {stamp!r}")
        if s < self._last:
            raise ValueError(f"stamp {s!r} is before the previous row's {self._last!r}")
        nb = int(n_beacons)
        if nb < 0:
            raise ValueError(f"n_beacons must be >= 0, got {n_beacons!r}")
        unknown = [k for k in extra if k not in self.extra_columns]
        if unknown:
            raise ValueError(f"unknown extra column(s) {unknown}; declared: {self.extra_columns}")
        if st == "no_fix":
            pose = [""] * 6
        else:
            p = [float(v) if v is not None else math.nan for v in (x, y, theta)]
            if not all(math.isfinite(v) for v in p):
                raise ValueError(f"status {st} needs a finite pose, got ({x!r}, {y!r}, {theta!r})")
            var = [float(v) if v is not None else math.nan for v in (var_x, var_y, var_theta)]
            if any(math.isinf(v) or v < 0 for v in var):
                raise ValueError(f"variances must be finite and >= 0 (or None), got {var}")
            pose = [_fmt(v) for v in p + var]
        row = [_fmt(s)] + pose + [str(nb), st]
        for c in self.extra_columns:
            v = extra.get(c)
            row.append("" if v is None else (_fmt(v) if isinstance(v, (float, np.floating)) else str(v)))
        self._w.writerow(row)
        self._f.flush()
        self._last = s
        self.n_rows += 1

    def close(self) -> None:
        """Finish the file (atomic: rename the partial file to ``path``)."""
        if not self._f.closed:
            self._f.close()
            if self._target != self.path:
                os.replace(self._target, self.path)

    def abort(self) -> None:
        """Give the file up (atomic: the partial file is removed, ``path`` is left as it was)."""
        if not self._f.closed:
            self._f.close()
            if self._target != self.path:
                self._target.unlink(missing_ok=True)

    def __enter__(self) -> "PosesWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def write_poses(path, poses: Dict[str, Sequence], extra_columns: Sequence[str] = ()) -> None:
    """Write a whole POSES.csv from a dict of columns (as :func:`read_poses` returns)."""
    n = len(poses["stamp"])
    with PosesWriter(path, extra_columns) as w:
        for k in range(n):
            w.write(poses["stamp"][k], *(poses[c][k] for c in POSES_COLUMNS[1:7]),
                    n_beacons=poses["n_beacons"][k], status=poses["status"][k],
                    **{c: poses[c][k] for c in extra_columns if c in poses})


def _extra_column(values: List[str]) -> np.ndarray:
    """An extra POSES column: float64 when every non-empty value is a number (empty -> NaN), else str."""
    try:
        return np.array([float(v) if v != "" else math.nan for v in values], dtype=np.float64)
    except ValueError:
        return np.array(values, dtype=str)


def read_poses(path) -> Dict[str, np.ndarray]:
    """Read POSES.csv into a dict of arrays: ``stamp, x, y, theta, var_x, var_y, var_theta`` float64
    (NaN = empty), ``n_beacons`` int64, ``status`` str, and each extra column (float64 if numeric, else
    str). Raises :class:`FormatError` for any departure from the format."""
    t = _Table(path, POSES_COLUMNS, exact_prefix=True)
    n = len(t.rows)
    out: Dict[str, np.ndarray] = {"stamp": t.stamps()}
    pose = np.full((n, 6), np.nan)
    nb = np.zeros(n, dtype=np.int64)
    status = []
    for k, (line, f) in enumerate(t.rows):
        st = t.get(f, "status")
        if st not in STATUSES:
            raise t.error(line, "status", f"must be one of {', '.join(STATUSES)}, got {st!r}")
        status.append(st)
        nb[k] = t.integer(line, f, "n_beacons")
        if st == "no_fix":
            for c in POSES_COLUMNS[1:7]:
                if t.get(f, c) != "":
                    raise t.error(line, c, "must be empty in a no_fix row")
        else:
            for i, c in enumerate(POSES_COLUMNS[1:4]):
                pose[k, i] = t.number(line, f, c)
            for i, c in enumerate(POSES_COLUMNS[4:7]):
                pose[k, 3 + i] = t.number(line, f, c, allow_empty=True, nonneg=True)
    for i, c in enumerate(POSES_COLUMNS[1:7]):
        out[c] = pose[:, i].copy()
    out["n_beacons"] = nb
    out["status"] = np.array(status, dtype="<U9").reshape(n)
    for c in t.header[len(POSES_COLUMNS):]:
        out[c] = _extra_column([t.get(f, c) for _, f in t.rows])
    return out


# ------------------------------------------------------------------------------------------------
# TRUTH.csv and odometry CSV (simple numeric tables)
# ------------------------------------------------------------------------------------------------
def _write_numeric(path, names: Sequence[str], cols: List[np.ndarray]) -> None:
    with _open_for_write(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(names)
        for row in zip(*(c.tolist() for c in cols)):
            w.writerow([_fmt(v) for v in row])


def _read_numeric(path, names: Sequence[str], strict_stamps: bool) -> Dict[str, np.ndarray]:
    t = _Table(path, names)
    out = {"stamp": t.stamps(strict=strict_stamps)}
    for c in names[1:]:
        out[c] = np.array([t.number(line, f, c) for line, f in t.rows], dtype=np.float64)
    return out


def write_truth(path, truth) -> None:
    """Write TRUTH.csv from an (N, 4) array [stamp, x, y, theta] or a dict of those columns."""
    cols = _columns_of(truth, TRUTH_COLUMNS, "truth")
    if not all(np.all(np.isfinite(c)) for c in cols):
        raise ValueError("truth: values must be finite")
    _check_stamps_for_write(cols[0], "truth", strict=True)
    _write_numeric(path, TRUTH_COLUMNS, cols)


def read_truth(path) -> Dict[str, np.ndarray]:
    """Read TRUTH.csv into ``{stamp, x, y, theta}`` float64 arrays (stamps strictly increasing)."""
    return _read_numeric(path, TRUTH_COLUMNS, strict_stamps=True)


def write_odometry_csv(path, odom) -> None:
    """Write an odometry CSV from an (N, 3) array [stamp, v, omega] or a dict of those columns."""
    cols = _columns_of(odom, ODOMETRY_COLUMNS, "odometry")
    if not all(np.all(np.isfinite(c)) for c in cols):
        raise ValueError("odometry: values must be finite")
    _check_stamps_for_write(cols[0], "odometry")
    _write_numeric(path, ODOMETRY_COLUMNS, cols)


def read_odometry_csv(path) -> Dict[str, np.ndarray]:
    """Read an odometry CSV into ``{stamp, v, omega}`` float64 arrays (stamps non-decreasing)."""
    return _read_numeric(path, ODOMETRY_COLUMNS, strict_stamps=False)


# ------------------------------------------------------------------------------------------------
# Observations CSV
# ------------------------------------------------------------------------------------------------
def read_observations(path) -> List[Epoch]:
    """Read an observations CSV into a list of :class:`Epoch` in file order (consecutive rows with the
    same stamp form one epoch). Beacon ids stay text (``""`` = unknown); each epoch carries the file as
    ``source`` and every row's line, so that a map lookup (``ObservationLocalizer.beacon_index``) can
    name the line of an id the map does not have."""
    t = _Table(path, OBSERVATION_COLUMNS)
    stamps = t.stamps()
    has_rs = "range_sigma" in t.index
    has_bs = "bearing_sigma" in t.index
    epochs: List[Epoch] = []
    cur: Optional[list] = None
    for k, (line, f) in enumerate(t.rows):
        bid = t.get(f, "beacon")
        r = t.number(line, f, "range", allow_empty=True, positive=True)
        b = t.number(line, f, "bearing", allow_empty=True)
        if math.isnan(r) and math.isnan(b):
            raise t.error(line, None, "neither range nor bearing measured")
        rs = t.number(line, f, "range_sigma", allow_empty=True, positive=True) if has_rs else math.nan
        bs = t.number(line, f, "bearing_sigma", allow_empty=True, positive=True) if has_bs else math.nan
        if cur is None or stamps[k] != cur[0]:
            cur = [stamps[k], [], [], [], [], [], []]
            epochs.append(cur)  # type: ignore[arg-type]
        for lst, v in zip(cur[1:], (bid, r, b, rs, bs, line)):
            lst.append(v)
    return [Epoch(e[0], *e[1:6], source=str(path), line=e[6]) for e in epochs]  # type: ignore[index]


def write_observations(path, epochs: Iterable[Epoch]) -> None:
    """Write an observations CSV; the sigma columns are written when any epoch carries a sigma.
    Epochs must have non-decreasing stamps and distinct consecutive stamps (else they would merge)."""
    epochs = list(epochs)
    with_sigma = any(np.any(np.isfinite(e.range_sigma)) or np.any(np.isfinite(e.bearing_sigma))
                     for e in epochs)
    prev = -math.inf
    for e in epochs:
        s = float(e.stamp)
        if not math.isfinite(s) or s <= prev:
            raise ValueError(f"epoch stamps must be finite and increasing, got {s!r} after {prev!r}")
        prev = s
        if len(e) == 0:
            raise ValueError(f"epoch at {s}: an observations CSV cannot hold an empty epoch")
        bad = [v for v in e.beacon.tolist() if any(not c.isprintable() for c in v)]
        if bad:
            raise ValueError(f"epoch at {s}: beacon id {bad[0]!r} holds a control character")
        both_nan = np.isnan(e.range) & np.isnan(e.bearing)
        if np.any(both_nan):
            raise ValueError(f"epoch at {s}: a row with neither range nor bearing")
        if np.any(np.isinf(e.range)) or np.any(np.isinf(e.bearing)) or np.any(e.range <= 0):
            raise ValueError(f"epoch at {s}: ranges must be > 0 and finite, bearings finite (or NaN)")
        for sig in (e.range_sigma, e.bearing_sigma):
            if np.any(np.isinf(sig)) or np.any(sig <= 0):
                raise ValueError(f"epoch at {s}: sigmas must be finite and > 0 (or NaN)")
    names = OBSERVATION_COLUMNS + (OBSERVATION_SIGMA_COLUMNS if with_sigma else ())
    with _open_for_write(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(names)
        for e in epochs:
            st = _fmt(e.stamp)
            for i in range(len(e)):
                row = [st, str(e.beacon[i]), _fmt(e.range[i]),
                       _fmt(e.bearing[i])]
                if with_sigma:
                    row += [_fmt(e.range_sigma[i]), _fmt(e.bearing_sigma[i])]
                w.writerow(row)


def check_odometry_span(path, odom_stamps, first: float, last: float | None = None) -> None:
    """An ``--odom`` CSV that cannot drive the tracker over the measurements ``first``..``last`` is a
    ValueError naming the file, instead of a track silently run without it: no rows; a log of several
    rows that ends before the first measurement; rows that all start after the last measurement
    (another clock, another drive). ``last`` None: not known yet. (One row before the measurements
    is a velocity held from its stamp on: valid.)"""
    t = np.asarray(odom_stamps, float).reshape(-1)
    if t.size == 0:
        raise ValueError(f"{path}: no odometry rows (only the header)")
    if (t.size > 1 and t[-1] < first) or (last is not None and t[0] > last):
        span = f"{first:.6g}" + (f"..{last:.6g}" if last is not None else " onwards")
        raise ValueError(f"{path}: its stamps span {t[0]:.6g}..{t[-1]:.6g} s, outside the measurements' "
                         f"{span} s (another clock or another drive?)")


def odometry_from_csv(path) -> np.ndarray:
    """(M, 3) [stamp, v, omega] from an odometry CSV (``formats.read_odometry_csv``: FormatError on a
    malformed file), ready for :func:`track_recording`."""
    d = read_odometry_csv(path)
    return np.column_stack([d["stamp"], d["v"], d["omega"]]).reshape(-1, 3)
