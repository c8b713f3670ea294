"""File formats of ``lqtjax generate``: waypoint tables in, trajectories out.

**Waypoints** (one row per waypoint, rows of a path in time order):

* CSV: a header ``path_id,t,<coordinate names...>`` (``t`` optional: timing from ``--speed``;
  an optional ``dwell`` column [s]), then one row per waypoint. Any number of coordinates.
* JSON: a list of objects with the same keys (``[{"path_id": "a", "t": 0, "q0": 0.1}, ...]``),
  or ``{"waypoints": [...]}``.
* NPZ: ``path_id (W,)``, ``points (W, p)``, optional ``t (W,)``, ``dwell (W,)`` and
  ``axes (p,)`` (coordinate names).

Paths are ordered by first appearance of their ``path_id``. Errors are ``ValueError`` naming the
file, the row (CSV: the line of the file, the header being row 1; JSON: the item, from 1; NPZ:
the index, from 0) and the column.

**Outputs**: :func:`path_table` (per path: ``t``, reference, ``y``, ``x``, ``u``, ``f``, ``h``),
written as CSV (:func:`write_csv`) or JSON (:func:`write_json`); :func:`ros_table`, a
JointTrajectory-style table ``time_from_start, positions.*, velocities.*, accelerations.*``.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from lqtjax.paths.waypoints import WaypointPath

RESERVED = ("path_id", "t", "dwell")


class WaypointTable(NamedTuple):
    """Waypoint paths read from a file.

    Attributes:
        path_ids: ``B`` names, in order of first appearance.
        axes: ``p`` coordinate names.
        paths: ``B`` :class:`lqtjax.paths.waypoints.WaypointPath`.
        timed: whether the file has time stamps (a ``t`` column).
        interleaved: ``(path_id, row, previous path_id)`` for each path whose rows are not
            contiguous: the first of its rows that comes after another path's rows.
        rows: per path, the row labels of its waypoints (for messages).
    """

    path_ids: list[str]
    axes: list[str]
    paths: list[WaypointPath]
    timed: bool
    interleaved: tuple = ()
    rows: tuple = ()


def example_waypoints() -> Path:
    """The path of the example waypoint CSV shipped with the package (``lqtjax/files/data/``): three
    planar paths [m] with time stamps [s], of different durations."""
    return Path(__file__).resolve().parent / "data" / "example_waypoints.csv"


def sha256(path) -> str:
    """Hex SHA-256 digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _number(text, where: str) -> float:
    if isinstance(text, bool) or text is None:
        raise ValueError(f"{where}: expected a number, got {text!r}")
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise ValueError(f"{where}: expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{where}: expected a finite number, got {text!r}")
    return value


def _columns(names, where: str) -> list[str]:
    names = [str(c).strip() for c in names]
    dupes = sorted({c for c in names if names.count(c) > 1})
    if dupes:
        raise ValueError(f"{where}: column {dupes[0]!r} appears more than once")
    if "path_id" not in names:
        raise ValueError(f"{where}: needs a 'path_id' column (columns: path_id, t, coordinates"
                         f"...); found {names}")
    if "" in names:
        raise ValueError(f"{where}: column {names.index('') + 1} has no name")
    axes = [c for c in names if c not in RESERVED]
    if not axes:
        raise ValueError(f"{where}: no coordinate columns (columns: path_id, t, coordinates...); "
                         f"found {names}")
    return names


def _table(file: str, rows, columns: list[str], row_name) -> WaypointTable:
    """Group checked rows ``(row_label, {column: value})`` into paths."""
    axes = [c for c in columns if c not in RESERVED]
    timed, dwelled = "t" in columns, "dwell" in columns
    groups: dict[str, list] = {}
    interleaved, last = {}, None
    for label, row in rows:
        at = f"{file}: {row_name} {label}"
        values = [_number(row[c], f"{at}, column {c!r}") for c in axes]
        t = _number(row["t"], f"{at}, column 't'") if timed else None
        d = _number(row["dwell"], f"{at}, column 'dwell'") if dwelled else None
        if t is not None and t < 0:
            raise ValueError(f"{at}, column 't': time stamps must be >= 0 [s], got {t}")
        if d is not None and d < 0:
            raise ValueError(f"{at}, column 'dwell': must be >= 0 [s], got {d}")
        pid = str(row["path_id"]).strip()
        if not pid:
            raise ValueError(f"{at}, column 'path_id': empty")
        if pid in groups and pid != last and pid not in interleaved:
            interleaved[pid] = (pid, f"{row_name} {label}", last)
        last = pid
        group = groups.setdefault(pid, [])
        if timed and group and t <= group[-1][1]:
            raise ValueError(f"{at}, column 't': time stamps of path {pid!r} must increase, got "
                             f"{t} after {group[-1][1]} ({row_name} {group[-1][0]})")
        group.append((label, t, d, values))
    if not groups:
        raise ValueError(f"{file}: no waypoints (expected one row per waypoint after the header)")
    paths = []
    for group in groups.values():
        points = np.array([g[3] for g in group], np.float64)
        t = np.array([g[1] for g in group]) if timed else None
        d = np.array([g[2] for g in group]) if dwelled else None
        paths.append(WaypointPath(points, t, d))
    rows_of = tuple(tuple(f"{row_name} {g[0]}" for g in group) for group in groups.values())
    return WaypointTable(list(groups), axes, paths, timed, tuple(interleaved.values()), rows_of)


def read_csv(path) -> WaypointTable:
    """Read a waypoint CSV (module docstring). Raises ``ValueError`` naming row and column."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as err:
        raise ValueError(f"{file}: not a text (UTF-8) file: {err}") from None
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        raise ValueError(f"{file}: the file is empty (expected a header path_id,t,...)")
    columns = _columns(header, f"{file}: row 1 (header)")

    def rows():
        for line, cells in enumerate(reader, start=2):
            if not cells or all(not c.strip() for c in cells):
                continue  # blank line
            if len(cells) != len(columns):
                raise ValueError(f"{file}: row {line}: {len(cells)} values for {len(columns)} "
                                 f"columns {columns}")
            yield line, dict(zip(columns, cells, strict=True))

    return _table(file, rows(), columns, "row")


def read_json(path) -> WaypointTable:
    """Read waypoint JSON: a list of row objects, or ``{"waypoints": [...]}``."""
    file = str(path)
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{file}: not valid JSON ({err})") from None
    if isinstance(data, dict) and "waypoints" in data:
        data = data["waypoints"]
    if not isinstance(data, list) or not data:
        raise ValueError(f"{file}: expected a non-empty list of waypoint objects (or "
                         "{\"waypoints\": [...]}) with keys path_id, t, coordinates...")
    if not all(isinstance(item, dict) for item in data):
        bad = next(i for i, item in enumerate(data, 1) if not isinstance(item, dict))
        raise ValueError(f"{file}: row {bad}: expected an object with keys path_id, t, "
                         f"coordinates..., got {type(data[bad - 1]).__name__}")
    columns = _columns(list(data[0]), f"{file}: row 1")

    def rows():
        for i, item in enumerate(data, start=1):
            missing = [c for c in columns if c not in item]
            extra = [c for c in item if c not in columns]
            if missing or extra:
                what = f"missing column {missing[0]!r}" if missing else \
                    f"unexpected column {extra[0]!r}"
                raise ValueError(f"{file}: row {i}: {what} (row 1 has {columns})")
            yield i, item

    return _table(file, rows(), columns, "row")


def read_npz_waypoints(path, data: dict) -> WaypointTable:
    """Waypoints from the arrays of an ``.npz`` (``path_id``, ``points``, optional ``t``,
    ``dwell``, ``axes``); rows are indices from 0."""
    file = str(path)
    pts = np.asarray(data["points"])
    if pts.ndim != 2 or pts.shape[0] == 0 or pts.shape[1] == 0:
        raise ValueError(f"{file}: 'points' must have shape (W, p), W, p >= 1, got {pts.shape}")
    W, p = pts.shape
    axes = [str(a) for a in data["axes"]] if "axes" in data else [f"q{i}" for i in range(p)]
    if len(axes) != p:
        raise ValueError(f"{file}: 'axes' has {len(axes)} names for p = {p} coordinates")
    columns = ["path_id", *[c for c in ("t", "dwell") if c in data], *axes]
    arrays = {"path_id": np.asarray(data["path_id"])}
    for c in ("t", "dwell"):
        if c in data:
            arrays[c] = np.asarray(data[c])
    for name, a in arrays.items():
        if a.shape != (W,):
            raise ValueError(f"{file}: {name!r} must have shape ({W},) (one per row of "
                             f"'points'), got {a.shape}")
    if pts.dtype.kind not in "iuf":
        raise ValueError(f"{file}: 'points' must hold real numbers, got dtype {pts.dtype}")

    def rows():
        for i in range(W):
            row = {name: a[i].item() for name, a in arrays.items()}
            row.update({axis: pts[i, j].item() for j, axis in enumerate(axes)})
            yield i, row

    return _table(file, rows(), _columns(columns, file), "row")


def read_system(path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A (n, n), B (n, m), D (p, n))`` from an ``.npz`` with ``A``, ``B`` and ``D`` (or ``C``).

    Raises:
        ValueError: naming the file, the array and the expected and actual shape.
    """
    file = f"--plant {path}"
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"{file}: no such file (or a plant name: double, triple, "
                         "hydraulic)") from None
    except Exception as err:
        raise ValueError(f"{file}: cannot read it as an .npz ({type(err).__name__}: {err})") \
            from None
    if "D" not in data and "C" in data:
        data["D"] = data["C"]
    missing = [k for k in ("A", "B", "D") if k not in data]
    if missing:
        raise ValueError(f"{file}: needs arrays A (n, n), B (n, m) and D (p, n) (or C); missing "
                         f"{missing}, found {sorted(data)}")
    A, B, D = (np.asarray(data[k]) for k in ("A", "B", "D"))
    for name, a in (("A", A), ("B", B), ("D", D)):
        if a.ndim != 2 or a.dtype.kind not in "iuf" or not np.all(np.isfinite(a)):
            raise ValueError(f"{file}: {name!r} must be a finite real matrix, got dtype "
                             f"{a.dtype}, shape {a.shape}")
    n = A.shape[0]
    if A.shape != (n, n) or B.shape[0] != n or D.shape[1] != n:
        raise ValueError(f"{file}: shapes must be A (n, n), B (n, m), D (p, n), got A {A.shape}, "
                         f"B {B.shape}, D {D.shape}")
    if "C" in data and not np.array_equal(np.asarray(data["C"]), D):
        raise ValueError(f"{file}: has both 'C' and 'D' and they differ (both name y = D x)")
    return A.astype(np.float64), B.astype(np.float64), D.astype(np.float64)


# --- outputs ---------------------------------------------------------------------------------


def path_table(arrays: dict, b: int, names: dict) -> dict[str, np.ndarray]:
    """Columns of path ``b``: ``t``, ``reference.*``, ``y.*``, ``x.*``, ``u.*``, ``f.*``, ``h.*``.

    Args:
        arrays: ``t (N+1,)`` and ``reference, y, x, u, f, h`` each ``(B, N+1, k)``.
        b: the path. names: per array, the names of its last axis (``axes``, ``states``,
            ``inputs``).

    Returns:
        ordered ``{column name: (N+1,) values}`` (only up to the path's length if ``length`` is
        in ``arrays``).
    """
    end = int(arrays["length"][b]) if "length" in arrays else len(arrays["t"])
    cols = {"t": np.asarray(arrays["t"])[:end]}
    label = {"reference": "axes", "y": "axes", "x": "states", "h": "states", "u": "inputs",
             "f": "inputs"}
    for key in ("reference", "y", "x", "u", "f", "h"):
        if arrays.get(key) is None:
            continue
        a = np.asarray(arrays[key])[b, :end]
        for j, name in enumerate(names[label[key]]):
            cols[f"{key}.{name}"] = a[:, j]
    return cols


def ros_table(t, position, velocity, acceleration, axes) -> dict[str, np.ndarray]:
    """A JointTrajectory-style table: ``time_from_start``, then ``positions.<axis>``...,
    ``velocities.<axis>``..., ``accelerations.<axis>``... (each ``(K,)``).

    Args:
        t: ``(K,)`` [s]; position, velocity, acceleration: ``(K, p)``; axes: ``p`` names.
    """
    cols = {"time_from_start": np.asarray(t)}
    for field, a in (("positions", position), ("velocities", velocity),
                     ("accelerations", acceleration)):
        a = np.asarray(a)
        for j, name in enumerate(axes):
            cols[f"{field}.{name}"] = a[:, j]
    return cols


def _text(column: np.ndarray) -> list[str]:
    """Each value as the shortest text that reads back to it exactly in the column's own dtype
    (``0.005`` for a float32 0.005, not its 17-digit float64 expansion); integers as integers."""
    a = np.asarray(column)
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        a = a.astype(np.float64)
    if a.dtype.itemsize < 4 and np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float32)
    return [str(v) for v in a]  # numpy >= 2: str of a scalar is its shortest round-trip repr


def write_csv(f, columns: dict[str, np.ndarray]) -> None:
    """Write ``{name: (K,) values}`` as CSV to text ``f``: a header, then each value in the
    shortest form that reads back exactly in its column's dtype (float32 or float64)."""
    names = list(columns)
    texts = [_text(columns[c]) for c in names]
    f.write(",".join(names) + "\n")
    f.writelines(",".join(row) + "\n" for row in zip(*texts, strict=True))


def read_table_csv(path) -> dict[str, np.ndarray]:
    """Read back a CSV of :func:`write_csv`: ``{name: (K,) float64}``."""
    with open(path, newline="") as f:
        reader = csv.reader(f)
        names = next(reader)
        rows = np.array([[float(v) for v in row] for row in reader], np.float64)
    return {name: rows[:, j] for j, name in enumerate(names)}


def write_json(f, obj) -> None:
    """Write ``obj`` (NumPy arrays as nested lists) as JSON to text ``f``."""
    json.dump(obj, f, default=lambda a: np.asarray(a).tolist())
