"""The ``lqtjax`` command line and its file formats.

``lqtjax generate``   solve a batch of references (the built-in §5 batch, timed waypoints in
                      CSV/JSON/NPZ, or dense references in an ``.npz``) and write
                      ``trajectories.npz``, ``metadata.json``, PNG previews and per-path
                      exports (formats: :mod:`lqtjax.formats`).
``lqtjax tune``       tune the LQT weights from a TOML/JSON config (:mod:`lqtjax.tuning.command`).
``lqtjax reproduce``  run the paper reproduction (:mod:`lqtjax.paper.linear`, on the linear
                      models) and its MJX counterpart (:mod:`lqtjax.paper.mjx`).

``generate`` checks everything it can before it solves or writes anything (the input file, the
shapes, ``--out``, an estimate of the memory the solve needs), and writes its outputs together
through :class:`lqtjax.io.AtomicFiles`: an interrupted or failed run leaves the old files as they
were and no temporaries. Exit codes: 0 success, 2 bad input or other error (a one-line message),
130 interrupted (SIGINT), 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from lqtjax.io import AtomicFiles, exit_on_signals, save_json, save_npz  # noqa: F401 (experiments/)

DEFAULT_DT = 1e-3
MAX_AXES = 64  # more reference axes than this is almost surely a transposed array
PREVIEW_REFERENCES = 4
PREVIEW_AXES = 8
GiB = 2**30
EXIT_ERROR, EXIT_INTERRUPTED = 2, 130  # and 143 on SIGTERM (lqtjax.io.exit_on_signals)
OUTPUTS = ("trajectories.npz", "metadata.json", "preview.png", "overview.png")


def builtin_references(dt: float = DEFAULT_DT):
    """The built-in batch of §5 references: lines joined to circular arcs at unit speed.

    Sixteen variants of :func:`lqtjax.references.lines_and_arcs` (radius 0.3-0.6 m, side
    length 0.25 or 0.5 m, sharp corner at 0.8 or 1.0 s), held for 1 s after the slowest ends.

    Returns:
        ``(16, N+1, 2)`` positions [m] on the grid ``k * dt``.
    """
    import jax.numpy as jnp

    from lqtjax import references

    variants = [(r, b, tc) for r in (0.3, 0.4, 0.5, 0.6) for b in (0.25, 0.5) for tc in (0.8, 1.0)]
    ends = [references.lines_and_arcs_events(radius=r, side_length=b, corner_time=tc).end
            for r, b, tc in variants]
    n_steps = int(np.ceil((max(ends) + 1.0) / dt))
    return jnp.stack([references.lines_and_arcs(dt, n_steps, radius=r, side_length=b,
                                                corner_time=tc) for r, b, tc in variants])


# --- input -----------------------------------------------------------------------------------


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


# --- resources -------------------------------------------------------------------------------


def solve_memory_bytes(batch: int, samples: int, n: int, m: int, p: int, itemsize: int,
                       method: str = "continuous") -> int:
    """Estimate of the peak memory [bytes] of ``lqt.solve`` and of this command's copies.

    Calibrated on peak RSS of the XLA CPU backend (float32 and float64, p = 2 and 4, B = 1 and
    64, N = 1e5 and 5e5): per time step about 80 n^2 numbers for ``"continuous"`` (the Riccati
    solution and its midpoints, the gains, the adjoint and forward step maps, intermediates) and
    40 n^2 for ``"discrete"``; per reference and step about 4 (2n + m + p) (x, h, u, y and their
    batch-last copies); plus the float64 reference held here. A safety factor of 1.5 on top.
    """
    per_step = (80 if method == "continuous" else 40) * n * n
    per_reference_step = 4 * (2 * n + m + p)
    numbers = samples * (per_step + batch * per_reference_step)
    return int(1.5 * (numbers * itemsize + 2 * batch * samples * p * 8))


def default_memory_budget() -> int:
    """A quarter of the physical memory, or 4 GiB where it cannot be read."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        return 4 * GiB
    return total // 4 if total > 0 else 4 * GiB


def parse_size(text: str) -> float:
    """``--max-memory``: bytes, with an optional K/M/G/T suffix (binary, ``B``/``iB`` optional),
    or ``none`` for no limit."""
    t = text.strip().lower()
    if t in ("none", "off", "inf", "unlimited"):
        return math.inf
    for suffix in ("ib", "b"):
        t = t.removesuffix(suffix)
    scale = 1
    if t and t[-1] in "kmgt":
        scale, t = 1024 ** ("kmgt".index(t[-1]) + 1), t[:-1]
    try:
        value = float(t) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size like 4G, 512M or 1e9, or 'none'; "
                                         f"got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def _size(nbytes: float) -> str:
    return f"{nbytes / GiB:.2f} GiB" if nbytes >= GiB / 10 else f"{nbytes / 2**20:.1f} MiB"


def check_out(out: Path) -> None:
    """``--out`` must be (or become) a writable folder whose outputs are not folders."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    ancestor = out
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ValueError(f"--out {out}: {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: cannot write in {ancestor}")
    for name in OUTPUTS:
        if (out / name).exists() and not (out / name).is_file():
            raise ValueError(f"--out {out}: {out / name} exists and is not a file")
    for name in ("paths", "ros"):  # the per-path exports
        if (out / name).exists() and not (out / name).is_dir():
            raise ValueError(f"--out {out}: {out / name} exists and is not a folder")


def _check_options(args) -> None:
    """The options that need no input: weights (their count is checked later), times."""
    from lqtjax.pipeline import per_axis

    for name in ("q", "p", "s"):
        text = getattr(args, name)
        per_axis(text, len(str(text).split(",")), f"--{name}", positive=name == "p")
    if args.dt is not None:
        check_dt(args.dt, "--dt")
    for name in ("speed", "dwell", "hold"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and (v > 0 if name == "speed" else v >= 0)):
            raise ValueError(f"--{name} must be a finite number {'>' if name == 'speed' else '>='}"
                             f" 0, got {v}")


# --- preview ---------------------------------------------------------------------------------


def plot_overview(t, y, reference, path, *, title: str) -> str:
    """The first few responses (solid) and references (dashed); returns what was drawn.

    ``p == 2``: the xy paths (:func:`lqtjax.plotting.plot_xy_paths`); any other ``p``: each axis
    (the first ``PREVIEW_AXES``) against time, one panel per axis.
    """
    from lqtjax import plotting

    p = np.shape(y)[-1]
    y = np.asarray(y).reshape(-1, *np.shape(y)[-2:])[:PREVIEW_REFERENCES]
    ref = np.asarray(reference).reshape(-1, *np.shape(reference)[-2:])[:PREVIEW_REFERENCES]
    if p == 2:
        plotting.plot_xy_paths(y, references=ref, path=path, title=title)
        return "xy paths"
    rows = min(p, PREVIEW_AXES)
    fig, axes = plotting.figure(nrows=rows, figsize=(6.5, 1.0 + 1.4 * rows))
    t = np.asarray(t)
    for i, ax in enumerate(axes):
        for b in range(y.shape[0]):
            ax.plot(t, y[b, :, i], "-", lw=1.3, color=f"C{b}")
            ax.plot(t, ref[b, :, i], "--", lw=0.8, color=f"C{b}", alpha=0.7)
        ax.set_ylabel(f"axis {i}")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    plotting.save(fig, path)
    return f"each axis against time ({rows} of {p} axes)"


def plot_preview(point, t, reference, path, *, names: dict, units: dict, title: str) -> str:
    """The first path: position, velocity, acceleration and control against time
    (:func:`lqtjax.plotting.plot_path_preview`); returns what was drawn."""
    from lqtjax import plotting

    plotting.plot_path_preview(t, point.position, point.velocity, point.acceleration, point.u,
                               path, reference=reference, axes=names["axes"],
                               inputs=names["inputs"], units=units, title=title)
    return "position, velocity, acceleration and control of the first path"


# --- generate --------------------------------------------------------------------------------

EXPORTS = ("npz", "csv", "json", "ros")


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


def _waypoint_inputs(path: Path, suffix: str, args, data=None) -> Inputs:
    from lqtjax import formats, waypoints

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
              "dwell": args.dwell, "hold": args.hold}
    return Inputs(batch.reference, batch.mask, batch.length, dt, None, table.path_ids,
                  table.axes, source)


def read_inputs(args) -> Inputs:
    """The references of ``--input`` (dense ``.npz``, or waypoints in CSV/JSON/NPZ) or the
    built-in batch; ``ValueError`` naming the file, row and column on bad input."""
    from lqtjax import formats

    if args.input is None:
        dt = args.dt if args.dt is not None else DEFAULT_DT
        ref = np.asarray(builtin_references(dt), np.float64)
        source = {"path": None, "format": "built-in §5 batch (lines + circular arcs, unit speed)"}
        return Inputs(ref, np.ones(ref.shape[:-1], bool), np.full(ref.shape[0], ref.shape[1]),
                      dt, None, [str(b) for b in range(ref.shape[0])], ["x", "y"], source)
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
                  [str(b) for b in range(math.prod(batch))], axes, source)


def _weights(args, p: int, m: int) -> dict:
    from lqtjax.pipeline import per_axis

    return {"q": per_axis(args.q, p, "--q"), "p": per_axis(args.p, m, "--p", positive=True),
            "s": per_axis(args.s, p, "--s")}


LIMIT_OPTIONS = ("vmax", "amax", "jmax", "umax")


def _limits(args, plant, p: int, m: int, dtype):
    """``--vmax/--amax/--jmax`` (per output axis) and ``--umax`` (per input) as hard limits."""
    given = {k: getattr(args, k) for k in LIMIT_OPTIONS if getattr(args, k) is not None}
    if not given:
        return None
    import jax.numpy as jnp

    import lqtjax as lqt
    from lqtjax.pipeline import per_axis

    if args.method != "discrete" or args.horizon != "finite":
        raise ValueError(f"--{next(iter(given))}: hard limits are solved for --method discrete "
                         f"and --horizon finite, got --method {args.method} --horizon "
                         f"{args.horizon}")
    bounds = {k: per_axis(v, m if k == "umax" else p, f"--{k}", positive=True)
              for k, v in given.items()}
    system = lqt.LinearSystem(*(jnp.asarray(a, dtype) for a in plant.system))
    return lqt.constrained.derivative_limits(system, **bounds)


def _safe_names(ids: list[str]) -> list[str]:
    safe = ["".join(c if c.isalnum() or c in "-_." else "_" for c in i).strip(".") or "path"
            for i in ids]
    if len(set(safe)) < len(safe):
        return [f"{b:04d}_{s}" for b, s in enumerate(safe)]
    return safe


def _exports(out: Path, formats_: list[str], arrays: dict, point, names: dict, inputs) -> dict:
    """Per-path files: ``paths/<id>.csv|json`` and ``ros/<id>.csv``, all-or-nothing per folder."""
    from lqtjax import formats

    written = {}
    files_ = _safe_names(inputs.path_ids)
    for kind in ("csv", "json", "ros"):
        if kind not in formats_:
            continue
        folder = out / ("ros" if kind == "ros" else "paths")
        with AtomicFiles(folder) as files:
            for b, name in enumerate(files_):
                end = int(arrays["length"][b])
                suffix = ".json" if kind == "json" else ".csv"
                with open(files.stage(name + suffix), "w") as f:
                    if kind == "ros":
                        formats.write_csv(f, formats.ros_table(
                            arrays["t"][:end], point.position[b, :end], point.velocity[b, :end],
                            point.acceleration[b, :end], names["axes"]))
                    elif kind == "csv":
                        formats.write_csv(f, formats.path_table(arrays, b, names))
                    else:
                        formats.write_json(f, {"path_id": inputs.path_ids[b],
                                               **formats.path_table(arrays, b, names)})
        written[kind] = str(folder)
    return written


def _generate(args) -> int:
    # everything that can be checked is checked before solving, and nothing is written before
    # the solve and the summary have succeeded
    from lqtjax import pipeline

    _check_options(args)
    out = Path(args.out)
    check_out(out)
    wanted = [f.strip() for f in args.format.split(",")]
    if not set(wanted) <= set(EXPORTS):
        raise ValueError(f"--format must be a comma-separated list of {EXPORTS}, got "
                         f"{args.format!r}")
    start = time.perf_counter()
    inputs = read_inputs(args)
    reference, dt = inputs.reference, inputs.dt
    *batch, samples, p = reference.shape
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    plant = pipeline.plant(args.plant, inputs.axes, args.unit)
    n, m = plant.system.n_states, plant.system.n_inputs
    weights = _weights(args, p, m)
    x0 = inputs.x0
    if x0 is not None:
        x0 = check_x0(x0, tuple(batch), n, f"--input {args.input}")
        x0 = np.broadcast_to(x0, (*batch, n)).reshape(-1, n)
    n_refs = math.prod(batch)
    need = solve_memory_bytes(n_refs, samples, n, m, p, 8 if args.x64 else 4, args.method)
    chunked = args.chunk_size is not None or need > args.max_memory
    if chunked:
        plan = _chunk_plan(args, n_refs, samples, n, m, p)  # raises if one reference is too big
        if wanted != ["npz"]:
            raise ValueError(f"--format {args.format}: per-path exports need the whole batch in "
                             "memory; chunked runs write chunks/*.npz (read them with "
                             "lqt.batch.load_results), so use --format npz or raise --max-memory")
    read_s = time.perf_counter() - start

    import lqtjax as lqt
    from lqtjax import interpolate

    start = time.perf_counter()
    dtype = np.float64 if args.x64 else np.float32
    W = lqt.Weights(Q=weights["q"], P=weights["p"], S=weights["s"])
    solver = pipeline.make_solver(plant, W, dt, method=args.method, horizon=args.horizon,
                                  dtype=dtype, limits=_limits(args, plant, p, m, dtype))
    flat = reference.reshape(-1, samples, p)
    if chunked:
        meta = pipeline.metadata(plant, inputs.axes, dt=dt, method=args.method,
                                 horizon=args.horizon, weights=weights, n_samples=samples,
                                 source=inputs.source, dtype=np.dtype(dtype).name,
                                 extra={"path_ids": inputs.path_ids, "batch_shape": list(batch)})
        return _generate_chunked(args, out, solver, flat, x0, inputs, plan, meta, read_s, start)
    res = solver.solve_chunk(flat, x0)
    shared = solver.shared()
    point = interpolate.at_samples(interpolate.Trajectory(
        shared["t"], res["x"], res["u"], res["du"], np.asarray(args.method == "discrete"),
        plant.system))
    solve_s = time.perf_counter() - start

    start = time.perf_counter()
    mask = inputs.mask.reshape(-1, samples)
    arrays = {"t": dt * np.arange(samples), **res, "G": shared["G"], "reference": flat,
              "mask": mask, "length": inputs.length.reshape(-1)}
    names = {"axes": inputs.axes, "states": plant.states, "inputs": plant.inputs}
    meta = pipeline.metadata(plant, inputs.axes, dt=dt, method=args.method, horizon=args.horizon,
                             weights=weights, n_samples=samples, source=inputs.source,
                             dtype=np.dtype(dtype).name,
                             extra={"path_ids": inputs.path_ids, "batch_shape": list(batch)})
    err = np.linalg.norm(res["y"] - flat, axis=-1)[mask]
    title = f"LQT, {plant.name} plant: path {inputs.path_ids[0]}"
    with AtomicFiles(out) as files:
        exports = _exports(out, wanted, arrays, point, names, inputs)
        with open(files.stage("trajectories.npz"), "wb") as f:
            shaped = {k: (v.reshape((*batch, *v.shape[1:])) if k not in ("t", "G") else v)
                      for k, v in arrays.items()}
            np.savez(f, **shaped, A=np.asarray(plant.system.A), B=np.asarray(plant.system.B),
                     D=np.asarray(plant.system.D), q=weights["q"], p=weights["p"],
                     s=weights["s"], dt=dt, method=args.method, horizon=args.horizon,
                     metadata=json.dumps(meta))
        with open(files.stage("metadata.json"), "w") as f:
            json.dump(meta, f, indent=2)
        end = int(arrays["length"][0])  # the first path, without its padding
        first = type(point)(*(a[0, :end] for a in point))
        preview = plot_preview(first, arrays["t"][:end], flat[0, :end],
                               files.stage("preview.png"), names=names, units=plant.units,
                               title=title)
        plot_overview(shared["t"], res["y"], flat, files.stage("overview.png"),
                      title="LQT (solid) and references (dashed)")
    write_s = time.perf_counter() - start
    summary = {
        "source": inputs.source.get("path") or inputs.source["format"],
        "references": n_refs, "samples": samples, "axes": p, "axis_names": inputs.axes,
        "dt": dt, "plant": plant.name, "method": args.method, "horizon": args.horizon,
        **{k: v.tolist() for k, v in weights.items()},
        "read_seconds": round(read_s, 3), "solve_seconds_incl_compile": round(solve_s, 3),
        "write_seconds": round(write_s, 3),
        "max_path_error": float(err.max()), "rms_path_error": float(np.sqrt((err**2).mean())),
        "peak_control": float(np.abs(res["u"]).max()),
        **({"limits": {k: getattr(args, k) for k in LIMIT_OPTIONS if getattr(args, k)},
            "infeasible_paths": [inputs.path_ids[i] for i in np.flatnonzero(~res["feasible"])],
            "max_violation": float(res["violation"].max())} if "feasible" in res else {}),
        "trajectories": str(out / "trajectories.npz"), "preview": str(out / "preview.png"),
        "preview_shows": preview, "exports": exports,
    }
    print(json.dumps(summary, indent=2))
    return 0


def _chunk_plan(args, n_refs, samples, n, m, p):
    """Chunks for ``--chunk-size`` or, above ``--max-memory``, from the memory budget."""
    import jax

    from lqtjax import batch as lqt_batch

    n_devices = len(jax.local_devices())
    if args.chunk_size is not None:
        if args.chunk_size < 1:
            raise ValueError(f"--chunk-size must be a positive integer, got {args.chunk_size}")
        size = min(args.chunk_size, n_refs)
        return lqt_batch.ChunkPlan(size, -(-n_refs // size))
    fixed, per_ref = lqt_batch.solve_memory(samples, n, m, p, 8 if args.x64 else 4, args.method)
    try:
        return lqt_batch.plan_chunks(n_refs, per_ref, args.max_memory, n_devices=n_devices,
                                     fixed_bytes=fixed)
    except ValueError as err:
        where = f"--input {args.input}" if args.input is not None else "--dt"
        raise ValueError(
            f"{where}: one reference of {samples} samples x {p} axes does not fit --max-memory "
            f"{_size(args.max_memory)} ({err}): use fewer samples (a larger dt) or raise "
            "--max-memory") from None


def _generate_chunked(args, out, solver, flat, x0, inputs, plan, meta, read_s, start):
    """The batch in chunks under ``out/chunks`` with a manifest; resumes an interrupted run."""
    from lqtjax import batch as lqt_batch

    samples = flat.shape[1]
    mask = inputs.mask.reshape(-1, samples)
    length = inputs.length.reshape(-1)
    extras = (mask, length) if x0 is None else (mask, length, x0)

    def solve_chunk(refs, mask_c, length_c, *x0_c):  # refs: sharded over the local devices
        res = dict(solver.solve_chunk(refs, *x0_c))
        return {**res, **solver.shared(), "reference": np.asarray(refs),
                "mask": np.asarray(mask_c), "length": np.asarray(length_c)}

    out.mkdir(parents=True, exist_ok=True)
    manifest = lqt_batch.run_chunks(
        solve_chunk, flat, out, chunk_size=plan.chunk_size, metadata=meta, extras=extras,
        shared=("t", "G"), progress=not args.no_progress, shard=True,
        resume=not args.no_resume)
    solve_s = time.perf_counter() - start
    with AtomicFiles(out) as files:
        with open(files.stage("metadata.json"), "w") as f:
            json.dump(meta, f, indent=2)
    summary = {
        "source": inputs.source.get("path") or inputs.source["format"],
        "references": int(flat.shape[0]), "samples": samples, "chunked": True,
        "chunk_size": plan.chunk_size, "chunks": plan.n_chunks,
        "complete": bool(getattr(manifest, "complete", True)),
        "read_seconds": round(read_s, 3), "solve_and_write_seconds": round(solve_s, 3),
        "results": str(out / "chunks"), "load_with": "lqtjax.batch.load_results(out)",
    }
    print(json.dumps(summary, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from lqtjax import __version__

    parser = argparse.ArgumentParser(
        prog="lqtjax", description="Trajectories with gains and feedforward by linear quadratic "
        "optimal tracking (Egeland & Lunde): generate a batch, tune the weights, reproduce the "
        "paper.", epilog="Exit codes: 0 success, 2 bad input or other error, 130 interrupted "
        "(SIGINT), 143 terminated (SIGTERM).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="solve a batch of references and write trajectories")
    gen.add_argument("--input", type=Path, default=None,
                     help="waypoints (.csv, .json or .npz with columns path_id, t, coordinates"
                          "...) or dense references (.npz with 'reference' (..., N+1, p), "
                          "optional 'dt', 'x0'); default: the built-in §5 batch")
    gen.add_argument("--out", default="results", help="output folder (default: results)")
    gen.add_argument("--dt", type=float, default=None, help=f"sample period [s] ({DEFAULT_DT})")
    gen.add_argument("--speed", type=float, default=None,
                     help="time waypoints without a 't' column by their path length at this "
                          "speed [units/s]")
    gen.add_argument("--dwell", type=float, default=0.0,
                     help="stay this long [s] at every waypoint after the first (0; a 'dwell' "
                          "column sets it per waypoint)")
    gen.add_argument("--hold", type=float, default=0.0,
                     help="hold the last points this long [s] after the longest path ends (0)")
    gen.add_argument("--plant", default="double",
                     help="double (double integrator per axis, default), triple (jerk input: "
                          "continuous acceleration), hydraulic (the §6 servo per axis) or a "
                          "path to an .npz with A, B, D")
    gen.add_argument("--unit", default="m", help="unit of the positions, e.g. m or rad (m)")
    gen.add_argument("--q", default="1e4", help="tracking weight, one or one per output, e.g. "
                                                "1e4,1e4,5e3 (1e4)")
    gen.add_argument("--p", default="1", help="control weight, one or one per input (1)")
    gen.add_argument("--s", default="0", help="terminal weight, one or one per output (0)")
    gen.add_argument("--format", default="npz",
                     help="outputs besides trajectories.npz, comma separated: csv, json "
                          "(paths/<id>.csv|json per path), ros (ros/<id>.csv: time_from_start, "
                          "positions, velocities, accelerations) (npz)")
    gen.add_argument("--method", choices=("continuous", "discrete"), default="continuous")
    gen.add_argument("--horizon", choices=("finite", "infinite", "infinite_paper"),
                     default="finite")
    gen.add_argument("--x64", action="store_true", help="solve in float64")
    budget = default_memory_budget()
    gen.add_argument("--max-memory", type=parse_size, default=budget, metavar="SIZE",
                     help="memory budget of one solve, e.g. 8G or 'none'; a larger batch is "
                          "solved in chunks that fit (default: a quarter of physical memory, "
                          f"{_size(budget)})")
    for name, what in (("vmax", "velocity"), ("amax", "acceleration"), ("jmax", "jerk")):
        gen.add_argument(f"--{name}", default=None, metavar="LIMIT",
                         help=f"hard {what} limit, one or one per axis, e.g. 1,1,0.5 (needs "
                              "--method discrete; jerk needs --plant triple)")
    gen.add_argument("--umax", default=None, metavar="LIMIT",
                     help="hard limit on the input, one or one per input (--method discrete)")
    gen.add_argument("--chunk-size", type=int, default=None, metavar="B",
                     help="solve in chunks of B references under OUT/chunks with a manifest, "
                          "resumable (default: chunks only when the batch exceeds --max-memory)")
    gen.add_argument("--no-resume", action="store_true",
                     help="with chunks: start afresh instead of keeping finished chunks")
    gen.add_argument("--no-progress", action="store_true", help="no progress bar")
    gen.set_defaults(func=_generate)
    from lqtjax import paper  # reproduce: the studies ship in the package (lqtjax/paper/)
    from lqtjax.tuning import command as tune_command

    paper.add_parser(sub)
    tune_command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Console entry point ``lqtjax``: 0 on success, 2 on an error (one line on stderr).

    ``generate`` exits 130 on SIGINT and 143 on SIGTERM, with one line on stderr, at once and
    without its temporary files (:func:`lqtjax.io.exit_on_signals`); ``reproduce`` exits 130 on
    a ``KeyboardInterrupt``.
    """
    args = build_parser().parse_args(argv)
    prog = f"lqtjax {args.command}"
    guard = exit_on_signals(prog) if args.command == "generate" else contextlib.nullcontext()
    with guard:
        try:
            return args.func(args)
        except KeyboardInterrupt:
            print(f"{prog}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except (ValueError, TypeError, OSError) as err:
            print(f"{prog}: error: {err}", file=sys.stderr)
            return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
