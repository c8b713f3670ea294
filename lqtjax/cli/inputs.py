"""Reading and checking the input of ``lqtjax generate``: waypoints, dense references, ``x0``.

Everything is checked before anything is solved or written; errors name the file, the row and
the column.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

DEFAULT_DT = 1e-3
MAX_AXES = 64  # more reference axes than this is almost surely a transposed array


def builtin_references(dt: float = DEFAULT_DT):
    """The built-in batch of §5 references: lines joined to circular arcs at unit speed.

    Sixteen variants of :func:`lqtjax.paths.references.lines_and_arcs` (radius 0.3-0.6 m, side
    length 0.25 or 0.5 m, sharp corner at 0.8 or 1.0 s), held for 1 s after the slowest ends.

    Returns:
        ``(16, N+1, 2)`` positions [m] on the grid ``k * dt``.
    """
    import jax.numpy as jnp

    from lqtjax.paths import references

    variants = [(r, b, tc) for r in (0.3, 0.4, 0.5, 0.6) for b in (0.25, 0.5) for tc in (0.8, 1.0)]
    ends = [references.lines_and_arcs_events(radius=r, side_length=b, corner_time=tc).end
            for r, b, tc in variants]
    n_steps = int(np.ceil((max(ends) + 1.0) / dt))
    return jnp.stack([references.lines_and_arcs(dt, n_steps, radius=r, side_length=b,
                                                corner_time=tc) for r, b, tc in variants])


def _read_npz(path: Path) -> dict:
    """The arrays of an ``.npz`` file, or a ``ValueError`` naming the file and the problem."""
    where = f"--input {path}"
    if not path.exists():
        raise ValueError(f"{where}: no such file")
    if not path.is_file():
        raise ValueError(f"{where}: not a file")
    try:
        data = np.load(path, allow_pickle=False)
    except EOFError:
        raise ValueError(f"{where}: the file is empty (expected an .npz from np.savez)") from None
    except Exception as err:  # BadZipFile (truncated), ValueError (not NumPy data), OSError, ...
        raise ValueError(f"{where}: cannot read it as an .npz file "
                         f"({type(err).__name__}: {err})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{where}: holds a single array of shape {np.shape(data)} (an .npy file); "
                         "expected an .npz: np.savez(FILE, reference=..., dt=...)")
    try:
        with data:
            return {name: data[name] for name in data.files}
    except Exception as err:  # a damaged member (CRC, zlib, truncated), pickled objects, ...
        raise ValueError(f"{where}: cannot read its arrays ({type(err).__name__}: {err})") from None


def _real(a: np.ndarray, what: str) -> np.ndarray:
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{what} must hold real numbers, got dtype {a.dtype}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contains NaN or inf")
    return a.astype(np.float64)


def check_reference(ref, where: str) -> np.ndarray:
    """Check ``reference (..., N+1, p)`` before anything is solved; return it as float64."""
    ref = np.asarray(ref)
    what = f"{where}: 'reference'"
    if ref.ndim < 2:
        hint = " (one axis: save reference[:, None])" if ref.ndim == 1 else ""
        raise ValueError(f"{what} must have shape (..., N+1, p), got {ref.shape}{hint}")
    samples, p = ref.shape[-2:]
    if ref.size == 0:
        raise ValueError(f"{what} is empty (shape {ref.shape}): it needs at least one reference "
                         "of at least 2 samples of at least 1 axis")
    if samples < 2:
        raise ValueError(f"{what} needs at least 2 samples along its time axis (the second "
                         f"last), got shape {ref.shape}")
    if p > MAX_AXES or p > samples:
        raise ValueError(
            f"{what} of shape {ref.shape} reads as N+1 = {samples} samples of p = {p} axes "
            f"(at most {MAX_AXES} axes, and no more axes than samples): is it transposed? The "
            "time axis must be the second last: save reference.swapaxes(-1, -2)")
    return _real(ref, what)


def check_dt(dt, what: str) -> float:
    """A positive finite sample period."""
    a = np.asarray(dt)
    real = np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    if a.ndim != 0 or not real:
        raise ValueError(f"{what} must be one positive number, got {a.dtype} of shape {a.shape}")
    value = float(a)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{what} must be a positive finite number, got {value}")
    return value


def check_x0(x0, batch: tuple, n: int, where: str) -> np.ndarray:
    """``x0`` of shape ``(n,)`` or broadcasting to ``batch + (n,)``."""
    x0 = np.asarray(x0)
    target = (*batch, n)
    try:
        ok = x0.shape[-1:] == (n,) and np.broadcast_shapes(x0.shape, target) == target
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{where}: 'x0' must have shape ({n},) or broadcast to {target} (the "
                         f"batch of the reference + n = {n} states), got {x0.shape}")
    return _real(x0, f"{where}: 'x0'")


def load_references(path, data: dict | None = None, *, check_x0_states: bool = True):
    """Read and check ``reference (..., N+1, p)`` and the optional ``dt``, ``x0`` of an ``.npz``.

    Args:
        path: the file. data: its arrays, if already read.
        check_x0_states: check ``x0`` against the double integrator of ``p`` axes (``n = 2p``
            states); otherwise only that it is real and finite (the caller knows ``n``).

    Returns:
        ``(reference float64, dt or None, x0 or None)``.

    Raises:
        ValueError: naming the file and what is wrong with it.
    """
    path = Path(path)
    where = f"--input {path}"
    data = _read_npz(path) if data is None else data
    if "reference" not in data:
        raise ValueError(f"{where}: needs an array named 'reference' of shape (..., N+1, p); "
                         f"found {sorted(data)}")
    ref = check_reference(data["reference"], where)
    dt = check_dt(data["dt"], f"{where}: 'dt'") if "dt" in data else None
    x0 = data.get("x0")
    if x0 is not None:
        x0 = (check_x0(x0, ref.shape[:-2], 2 * ref.shape[-1], where) if check_x0_states
              else _real(np.asarray(x0), f"{where}: 'x0'"))
    return ref, dt, x0


class Inputs(NamedTuple):
    """What ``generate`` solves: ``reference (..., N+1, p)`` float64 and its description."""

    reference: np.ndarray
    mask: np.ndarray  # (..., N+1) bool
    length: np.ndarray  # (...) int
    dt: float
    x0: np.ndarray | None
    path_ids: list[str]  # one per reference (flattened batch order)
    axes: list[str]
    source: dict
    scale: np.ndarray  # (...) float64: L of each path's waypoints (lqtjax.paths.settle.scale)
    # per path its polyline's (times (K,), points (K, p)) with dwells (lqtjax.paths.waypoints
    # .knots): what --time-scale retimes; None for dense references
    knots: list | None = None


def waypoint_warnings(table, dt: float, *, speed=None, dwell: float = 0.0) -> list[str]:
    """What is legal but suspicious in a waypoint table: a path of one waypoint (a typo in a
    ``path_id``?), rows of a path interleaved with another's, and a sample period longer than
    the shortest interval between two waypoints (the sampled reference may skip a waypoint)."""
    from lqtjax.paths import waypoints

    out = []
    rows = table.rows or tuple(() for _ in table.paths)
    for pid, path, labels in zip(table.path_ids, table.paths, rows, strict=True):
        if len(path.points) == 1:
            where = f" ({labels[0]})" if labels else ""
            out.append(f"path {pid!r} has a single waypoint{where}: it is held in place for the "
                       "whole horizon; a typo in its path_id?")
    for pid, label, previous in table.interleaved:
        out.append(f"the rows of path {pid!r} are interleaved with other paths ({label} follows "
                   f"path {previous!r}): paths are grouped by path_id in order of first "
                   "appearance; check the file's row order")
    gaps = []
    for pid, path in zip(table.path_ids, table.paths, strict=True):
        times, _ = waypoints.knots(path, speed=speed, dwell=dwell)
        d = np.diff(times)
        if np.any(d > 0):
            gaps.append((float(d[d > 0].min()), pid))
    if gaps and dt > min(gaps)[0] * (1 + 1e-9):
        gap, pid = min(gaps)
        out.append(f"--dt {dt:g} is longer than the shortest interval between waypoints "
                   f"({gap:g} s, path {pid!r}): the sampled reference may skip a waypoint; "
                   f"use --dt <= {gap:g}")
    return out


def _waypoint_inputs(path: Path, suffix: str, args, data=None) -> Inputs:
    from lqtjax.files import formats
    from lqtjax.paths import settle, waypoints

    read = {".csv": formats.read_csv, ".json": formats.read_json}.get(suffix)
    table = read(path) if read else formats.read_npz_waypoints(path, data)
    if table.timed and args.speed is not None:
        raise ValueError(f"--input {path}: has time stamps (a 't' column) and --speed was given: "
                         "use one of them (drop the column, or --speed)")
    if not table.timed and args.speed is None:
        raise ValueError(f"--input {path}: has no time stamps (no 't' column): pass --speed "
                         "(units per second) to time the paths by their lengths")
    dt = args.dt if args.dt is not None else DEFAULT_DT
    batch = waypoints.references(table.paths, dt, speed=args.speed, dwell=args.dwell,
                                 hold=args.hold)
    source = {"path": str(path), "format": suffix.lstrip(".") + " waypoints", "paths":
              len(table.paths), "waypoints": sum(len(p.points) for p in table.paths),
              "timing": "time stamps" if table.timed else f"speed {args.speed:g}",
              "dwell": args.dwell, "hold": args.hold,
              "warnings": waypoint_warnings(table, dt, speed=args.speed, dwell=args.dwell)}
    scale = np.array([settle.scale(p.points) for p in table.paths])
    knots = [waypoints.knots(p, speed=args.speed, dwell=args.dwell) for p in table.paths]
    return Inputs(batch.reference, batch.mask, batch.length, dt, None, table.path_ids,
                  table.axes, source, scale, knots)


def read_inputs(args) -> Inputs:
    """The references of ``--input`` (dense ``.npz``, or waypoints in CSV/JSON/NPZ) or the
    built-in batch; ``ValueError`` naming the file, row and column on bad input."""
    from lqtjax.files import formats

    if args.input is None:
        dt = args.dt if args.dt is not None else DEFAULT_DT
        ref = np.asarray(builtin_references(dt), np.float64)
        source = {"path": None, "format": "built-in §5 batch (lines + circular arcs, unit speed)"}
        return Inputs(ref, np.ones(ref.shape[:-1], bool), np.full(ref.shape[0], ref.shape[1]),
                      dt, None, [str(b) for b in range(ref.shape[0])], ["x", "y"], source,
                      _scales(ref))
    path = Path(args.input)
    suffix = path.suffix.lower()
    if suffix not in (".npz", ".csv", ".json"):
        hint = " (an .npy holds one array: np.savez(FILE, reference=..., dt=...))" if \
            suffix == ".npy" else ""
        raise ValueError(f"--input {path}: unknown format {suffix or '(no suffix)'!r}: expected "
                         ".csv or .json (waypoints), or .npz (waypoints or dense 'reference')"
                         + hint)
    if suffix != ".npz" and not path.is_file():
        raise ValueError(f"--input {path}: no such file")
    if suffix == ".npz":
        data = _read_npz(path)
        if "reference" not in data and "points" in data:
            inputs = _waypoint_inputs(path, suffix, args, data)
        else:
            inputs = _dense_inputs(path, args, data)
    else:
        inputs = _waypoint_inputs(path, suffix, args)
    inputs.source["sha256"] = formats.sha256(path)
    return inputs


def _dense_inputs(path: Path, args, data: dict) -> Inputs:
    ref, file_dt, x0 = load_references(path, data, check_x0_states=False)
    dt = args.dt if args.dt is not None else file_dt
    if dt is None:
        raise ValueError(f"--input {path}: has no 'dt': pass --dt")
    *batch, samples, p = ref.shape
    axes = [str(a) for a in data["axes"]] if "axes" in data else [f"q{i}" for i in range(p)]
    if len(axes) != p:
        raise ValueError(f"--input {path}: 'axes' has {len(axes)} names for p = {p}")
    length = np.full(tuple(batch), samples)
    source = {"path": str(path), "format": "npz dense references"}
    return Inputs(ref, np.ones(ref.shape[:-1], bool), length, dt, x0,
                  [str(b) for b in range(math.prod(batch))], axes, source, _scales(ref))


def _scales(ref: np.ndarray) -> np.ndarray:
    """``L`` of each dense reference ``(..., N+1, p)``: its samples are its waypoints."""
    from lqtjax.paths import settle

    return settle.scale(ref)
