"""``lqtjax generate``: solve a batch of references and write trajectories, atomically.

The input comes through :mod:`lqtjax.cli.inputs`, the solve through :mod:`lqtjax.cli.pipeline`
(in one piece, or in chunks planned by :mod:`lqtjax.cli.memory` and run by :mod:`lqtjax.batch`),
the files through :mod:`lqtjax.files`. By default every path's exports run on past its last
waypoint until it is at rest there (:mod:`lqtjax.cli.rest`: the settle window, the tolerances
and the cut); ``--end moving`` stops them at the last waypoint.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from lqtjax.cli import assemble, limits, rest, retime
from lqtjax.cli import model as joint_model
from lqtjax.cli.inputs import DEFAULT_DT, check_dt, check_x0, read_inputs
from lqtjax.cli.memory import (
    _chunk_plan,
    _size,
    default_memory_budget,
    parse_size,
    solve_memory_bytes,
)
from lqtjax.files.atomic import AtomicFiles

OUTPUTS = ("trajectories.npz", "metadata.json", "preview.png", "overview.png")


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
    from lqtjax.cli.pipeline import per_axis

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
    rest.check_options(args)


EXPORTS = ("npz", "csv", "json", "ros")


def _weights(args, p: int, m: int) -> dict:
    from lqtjax.cli.pipeline import per_axis

    return {"q": per_axis(args.q, p, "--q"), "p": per_axis(args.p, m, "--p", positive=True),
            "s": per_axis(args.s, p, "--s")}


def _safe_names(ids: list[str]) -> list[str]:
    safe = ["".join(c if c.isalnum() or c in "-_." else "_" for c in i).strip(".") or "path"
            for i in ids]
    if len(set(safe)) < len(safe):
        return [f"{b:04d}_{s}" for b, s in enumerate(safe)]
    return safe


def _exports(out: Path, formats_: list[str], arrays: dict, point, names: dict, inputs) -> dict:
    """Per-path files: ``paths/<id>.csv|json`` and ``ros/<id>.csv``, all-or-nothing per folder."""
    from lqtjax.files import formats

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
                                               **rest.per_path(arrays, b),
                                               **retime.per_path(arrays, b),
                                               **formats.path_table(arrays, b, names)})
        written[kind] = str(folder)
    return written


def _earlier_run(out: Path) -> bool:
    """Whether ``out`` holds the outputs of an earlier ``lqtjax generate`` (its metadata.json)."""
    try:
        meta = json.loads((out / "metadata.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and "input" in meta and "plant" in meta


def remove_stale(out: Path, keep: dict[str, set[str]], *, chunked: bool,
                 joined: bool = False) -> list[str]:
    """Remove what an earlier run left in ``out`` that this run did not write; returns the
    names removed (relative to ``out``).

    ``keep`` maps the export folders (``paths``, ``ros``) to the file names this run wrote
    there. Only lqtjax's own outputs are touched: the per-path files (``*.csv``, ``*.json``) of
    ``paths/`` and ``ros/``, a chunked run's ``chunks/chunk_*.npz`` and ``manifest.json``, and,
    after a chunked run whose chunks were not joined (``joined``), the one-piece files
    (``trajectories.npz`` and the PNGs).
    """
    removed = []

    def rm(path: Path):
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            removed.append(str(path.relative_to(out)))

    for folder in ("paths", "ros"):
        if (out / folder).is_dir():
            for f in sorted((out / folder).iterdir()):
                if f.is_file() and f.suffix in (".csv", ".json") and f.name not in keep.get(
                        folder, set()):
                    rm(f)
            with contextlib.suppress(OSError):
                (out / folder).rmdir()  # only if empty
    if chunked and not joined:
        for name in ("trajectories.npz", "preview.png", "overview.png"):
            rm(out / name)
    elif not chunked:
        if (out / "chunks").is_dir():
            for f in sorted((out / "chunks").glob("chunk_*.npz")):
                rm(f)
            with contextlib.suppress(OSError):
                (out / "chunks").rmdir()
        rm(out / "manifest.json")
    return removed


def _generate(args) -> int:
    # everything that can be checked is checked before solving, and nothing is written before
    # the solve and the summary have succeeded
    from lqtjax.cli import pipeline

    _check_options(args)
    out = Path(args.out)
    check_out(out)
    earlier = _earlier_run(out)  # its leftovers are removed once this run's files are in place
    wanted = [f.strip() for f in args.format.split(",")]
    if not set(wanted) <= set(EXPORTS):
        raise ValueError(f"--format must be a comma-separated list of {EXPORTS}, got "
                         f"{args.format!r}")
    start = time.perf_counter()
    inputs = read_inputs(args)
    args.unit = args.unit or ("rad" if getattr(args, "model", None) else "m")
    model_warnings, from_model = joint_model.apply(args, inputs)
    if model_warnings or from_model:
        inputs = inputs._replace(source={
            **inputs.source, "warnings": inputs.source.get("warnings", []) + model_warnings,
            **({"limits_from_model": {"model": args.model, **from_model}} if from_model else {})})
    # with limits (given, or read from --model) the default method is the one they solve in
    args.method = args.method or ("discrete" if limits.given(args) else "continuous")
    for warning in inputs.source.get("warnings", []):  # also in the summary and metadata.json
        print(f"lqtjax generate: warning: {warning}", file=sys.stderr)
    dt, p = inputs.dt, inputs.reference.shape[-1]
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    plant = pipeline.plant(args.plant, inputs.axes, args.unit)
    n, m = plant.system.n_states, plant.system.n_inputs
    weights = _weights(args, p, m)
    settle = rest.plan(args, plant, weights, dt)  # None: --end moving
    timed = args.time_scale is not None  # the references are retimed after the limits are set
    if timed:
        retime.check(args, inputs)
    elif settle is not None:
        inputs = rest.extend(inputs, settle.steps)
    *batch, samples, p = inputs.reference.shape
    samples = retime.samples(args, inputs, settle) if timed else samples
    x0 = inputs.x0
    if x0 is not None:
        x0 = check_x0(x0, tuple(batch), n, f"--input {args.input}")
        x0 = np.broadcast_to(x0, (*batch, n)).reshape(-1, n)
    n_refs = math.prod(batch)
    need = solve_memory_bytes(n_refs, samples, n, m, p, 8 if args.x64 else 4, args.method)
    chunked = args.chunk_size is not None or need > args.max_memory
    if chunked:
        plan = _chunk_plan(args, n_refs, samples, n, m, p)  # raises if one reference is too big
        if timed:
            raise ValueError(f"--time-scale solves the batch in one piece: drop --chunk-size, or "
                             f"raise --max-memory (the solve needs {_size(need)})")
        if wanted != ["npz"]:
            raise ValueError(f"--format {args.format}: per-path exports need the whole batch in "
                             "memory; chunked runs write chunks/*.npz (read them with "
                             "lqt.batch.load_results), so use --format npz or raise --max-memory")
    read_s = time.perf_counter() - start

    import lqtjax as lqt
    from lqtjax.paths import trajectory as interpolate

    start = time.perf_counter()
    dtype = np.float64 if args.x64 else np.float32
    W = lqt.Weights(Q=weights["q"], P=weights["p"], S=weights["s"])
    limits.check_options(args)
    hard = limits.from_args(args, plant, p, m, dtype, dt)
    solver = pipeline.make_solver(plant, W, dt, method=args.method, horizon=args.horizon,
                                  dtype=dtype, limits=hard, max_deviation=args.max_deviation)
    timing = retime.solve(args, inputs, plant, W, hard, dtype, samples) if timed else None
    if timed:
        inputs = inputs._replace(reference=timing.reference, mask=timing.mask,
                                 length=timing.length)
    flat = inputs.reference.reshape(-1, samples, p)
    meta = pipeline.metadata(plant, inputs.axes, dt=dt, method=args.method, horizon=args.horizon,
                             weights=weights, n_samples=samples, source=inputs.source,
                             dtype=np.dtype(dtype).name,
                             extra={"path_ids": inputs.path_ids, "batch_shape": list(batch),
                                    **rest.settings(settle, plant)})
    if chunked:
        return _generate_chunked(args, out, solver, flat, x0, inputs, plan, meta, read_s, start,
                                 plant, settle, weights)
    res = solver.solve_chunk(flat, x0, timing.given if timed else None)
    res.update(timing.arrays if timed else {})
    shared = solver.shared()
    point = interpolate.at_samples(interpolate.Trajectory(
        shared["t"], res["x"], res["u"], res["du"], np.asarray(args.method == "discrete"),
        plant.system))
    solve_s = time.perf_counter() - start

    start = time.perf_counter()
    mask = inputs.mask.reshape(-1, samples)  # each path's own samples, to its last waypoint
    arrays = {"t": assemble.time_grid(dt, samples), **res, "G": shared["G"], "reference": flat,
              "mask": mask, "length": inputs.length.reshape(-1)}
    if settle is not None:  # the exports run on to rest
        arrays.update(rest.arrays(point, res, plant, flat, inputs.scale.reshape(-1),
                                  arrays["length"], dt))
        rest.record(meta, arrays, inputs.path_ids, settle)
    meta.update(retime.summary(args, res, inputs.path_ids) if timed else {})
    names = {"axes": inputs.axes, "states": plant.states, "inputs": plant.inputs}
    err = np.linalg.norm(res["y"] - flat, axis=-1)[mask]
    with AtomicFiles(out) as files:
        exports = _exports(out, wanted, arrays, point, names, inputs)
        with open(files.stage("trajectories.npz"), "wb") as f:
            assemble.save_trajectories(f, arrays, batch, plant, weights, args, meta)
        with open(files.stage("metadata.json"), "w") as f:
            json.dump(meta, f, indent=2)
        preview = assemble.save_plots(files, arrays, point, names, plant, inputs.path_ids)
    write_s = time.perf_counter() - start
    summary = {
        "source": inputs.source.get("path") or inputs.source["format"],
        "warnings": inputs.source.get("warnings", []) + meta.get("settle_warnings", []),
        **{k: inputs.source[k] for k in ("limits_from_model",) if k in inputs.source},
        "references": n_refs, "samples": samples, "axes": p, "axis_names": inputs.axes,
        "dt": dt, "plant": plant.name, "method": args.method, "horizon": args.horizon,
        **{k: v.tolist() for k, v in weights.items()},
        "read_seconds": round(read_s, 3), "solve_seconds_incl_compile": round(solve_s, 3),
        "write_seconds": round(write_s, 3),
        "max_path_error": float(err.max()), "rms_path_error": float(np.sqrt((err**2).mean())),
        "peak_control": float(np.abs(res["u"]).max()),
        **rest.summary(meta), **({"time_scale": meta["time_scale"]} if timed else {}),
        **(limits.summary(args, res, inputs.path_ids) if "feasible" in res else {}),
        "trajectories": str(out / "trajectories.npz"), "preview": str(out / "preview.png"),
        "preview_shows": preview, "exports": exports,
    }
    if earlier:
        names = _safe_names(inputs.path_ids)
        keep = {"paths": {n + s for n in names for f, s in (("csv", ".csv"), ("json", ".json"))
                          if f in wanted},
                "ros": {n + ".csv" for n in names} if "ros" in wanted else set()}
        summary["removed_from_earlier_run"] = remove_stale(out, keep, chunked=False)
    print(json.dumps(summary, indent=2))
    if "feasible" in res:
        limits.report(args, res)
    if "feasible" in res and not np.all(res["feasible"]):
        limits.report_not_feasible(res, inputs.path_ids, args)
        return limits.EXIT_NOT_FEASIBLE
    return 0


def _generate_chunked(args, out, solver, flat, x0, inputs, plan, meta, read_s, start, plant,
                      settle, weights):
    """The batch in chunks under ``out/chunks`` with a manifest; resumes an interrupted run.

    With ``--end rest`` each chunk finds where its paths come to rest, as the one-piece run
    does, from the chunk's own solution (the references do not interact). A finished run whose
    joined results fit in ``--max-memory`` also writes the one-piece files
    (:mod:`lqtjax.cli.assemble`)."""
    from lqtjax import batch as lqt_batch
    from lqtjax.paths import trajectory as interpolate

    earlier = _earlier_run(out)
    samples = flat.shape[1]
    mask = inputs.mask.reshape(-1, samples)
    length = inputs.length.reshape(-1)
    scale = inputs.scale.reshape(-1)
    # the row numbers: the float64 references and scales of a chunk's rows, as the one-piece
    # run has them (jax.device_put under sharding rounds floats to float32 without x64)
    extras = (np.arange(flat.shape[0]), mask, length) + (() if x0 is None else (x0,))

    def solve_chunk(refs, rows, mask_c, length_c, *x0_c):  # sharded over the local devices
        rows = np.asarray(rows)
        res = dict(solver.solve_chunk(refs, *x0_c))
        found = {"mask": np.asarray(mask_c), "length": np.asarray(length_c)}
        if settle is not None:
            point = interpolate.at_samples(interpolate.Trajectory(
                solver.shared()["t"], res["x"], res["u"], res["du"],
                np.asarray(args.method == "discrete"), plant.system))
            found = rest.arrays(point, res, plant, flat[rows], scale[rows], found["length"],
                                inputs.dt)
        return {**res, **solver.shared(), "t": assemble.time_grid(inputs.dt, samples),
                "reference": flat[rows], **found}

    out.mkdir(parents=True, exist_ok=True)
    manifest = lqt_batch.run_chunks(
        solve_chunk, flat, out, chunk_size=plan.chunk_size, metadata=meta, extras=extras,
        shared=("t", "G"), progress=not args.no_progress, shard=True,
        resume=not args.no_resume)
    solve_s = time.perf_counter() - start
    meta = dict(meta)  # the settings hashed into the digest, and now what came of them
    complete = bool(getattr(manifest, "complete", True))
    arrays, joined = None, {}
    if complete:
        arrays, joined = _join(out, args.max_memory)
    if settle is not None and complete:
        found = arrays or lqt_batch.load_results(out, ["settled", "settle_time", "rest_ratio"])
        rest.record(meta, found, inputs.path_ids, settle)
    with AtomicFiles(out) as files:
        with open(files.stage("metadata.json"), "w") as f:
            json.dump(meta, f, indent=2)
        if arrays is not None:  # the same one-piece files as a run in one piece
            with open(files.stage("trajectories.npz"), "wb") as f:
                assemble.save_trajectories(f, arrays, meta["batch_shape"], plant, weights, args,
                                           meta)
            point = assemble.first_paths(arrays, plant, args.method, 1)
            names = {"axes": inputs.axes, "states": plant.states, "inputs": plant.inputs}
            joined["preview_shows"] = assemble.save_plots(files, arrays, point, names, plant,
                                                          inputs.path_ids)
    if arrays is not None:
        err = np.linalg.norm(arrays["y"] - arrays["reference"], axis=-1)[mask]
        joined.update(max_path_error=float(err.max()),
                      rms_path_error=float(np.sqrt((err**2).mean())),
                      peak_control=float(np.abs(arrays["u"]).max()),
                      trajectories=str(out / "trajectories.npz"),
                      preview=str(out / "preview.png"))
    verdicts = None  # with limits: the per-path verdicts, as a one-piece run reports them
    if complete and limits.given(args):
        verdicts = arrays if arrays is not None else lqt_batch.load_results(
            out, ["feasible", "reason", "violation", "deviation", "iterations"])
    summary = {
        "source": inputs.source.get("path") or inputs.source["format"],
        "warnings": inputs.source.get("warnings", []) + meta.get("settle_warnings", []),
        **{k: inputs.source[k] for k in ("limits_from_model",) if k in inputs.source},
        **(limits.summary(args, verdicts, inputs.path_ids) if verdicts is not None else {}),
        "references": int(flat.shape[0]), "samples": samples, "chunked": True,
        "chunk_size": plan.chunk_size, "chunks": plan.n_chunks, "complete": complete,
        "read_seconds": round(read_s, 3), "solve_and_write_seconds": round(solve_s, 3),
        "results": str(out / "chunks"), "load_with": "lqtjax.batch.load_results(out)",
        **joined, **rest.summary(meta),
    }
    if earlier:
        summary["removed_from_earlier_run"] = remove_stale(out, {}, chunked=True,
                                                       joined=arrays is not None)
    print(json.dumps(summary, indent=2))
    if verdicts is not None:
        limits.report(args, verdicts)
    if verdicts is not None and not np.all(verdicts["feasible"]):
        limits.report_not_feasible(verdicts, inputs.path_ids, args)
        return limits.EXIT_NOT_FEASIBLE
    return 0


def _join(out: Path, budget: float) -> tuple[dict | None, dict]:
    """The chunks of a finished run joined, if they fit in ``budget`` bytes, else ``None`` and
    the summary's note why not."""
    from lqtjax import batch as lqt_batch

    need = assemble.joined_bytes(lqt_batch.read_manifest(out))
    if need > budget:
        return None, {"trajectories": None, "not_assembled": (
            f"the joined results ({_size(need)}) exceed --max-memory {_size(budget)}: no "
            "trajectories.npz or PNGs; read the chunks with lqtjax.batch.load_results(out)")}
    return lqt_batch.load_results(out), {}


def add_parser(sub) -> None:
    """Add the ``generate`` subcommand to the ``argparse`` subparsers ``sub``."""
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
    gen.add_argument("--end", choices=rest.ENDS, default="rest",
                     help="rest (default): each path's exports run on past its last waypoint "
                          "until the robot is at rest on it: on every axis position within "
                          "1e-3 L, speed 1e-3 L/s, acceleration 1e-2 L/s^2 and, for --plant "
                          "triple, jerk 1e-1 L/s^3 (L: the largest max - min over the axes of "
                          "the path's waypoints), solved over a settle window held at the "
                          "last waypoint (settle_time per path in the npz, JSON and summary); "
                          "moving: stop at the last waypoint, moving (as before)")
    gen.add_argument("--settle-window", type=float, default=None, metavar="SECONDS",
                     help="with --end rest: the window after the longest path (and --hold) "
                          "ends (default: 15 / the slowest decay rate of the closed loop, at "
                          "most 60 s)")
    gen.add_argument("--plant", default="double",
                     help="double (double integrator per axis, default), triple (jerk input: "
                          "continuous acceleration), hydraulic (the §6 servo per axis) or a "
                          "path to an .npz with A, B, D")
    gen.add_argument("--model", default=None, metavar="URDF|MJCF|NAME",
                     help="a robot whose joints are the axes (joint space, radians): warns of "
                          "references outside its joint ranges, and a URDF's joint velocity "
                          "limits are the default --vmax")
    gen.add_argument("--unit", default=None,
                     help="unit of the positions, e.g. m or rad (m; rad with --model)")
    gen.add_argument("--q", default="1e4", help="tracking weight, one or one per output, e.g. "
                                                "1e4,1e4,5e3 (1e4)")
    gen.add_argument("--p", default="1", help="control weight, one or one per input (1)")
    gen.add_argument("--s", default="0", help="terminal weight, one or one per output (0)")
    gen.add_argument("--format", default="npz",
                     help="outputs besides trajectories.npz, comma separated: csv, json "
                          "(paths/<id>.csv|json per path), ros (ros/<id>.csv: time_from_start, "
                          "positions, velocities, accelerations) (npz)")
    gen.add_argument("--method", choices=("continuous", "discrete"), default=None,
                     help="continuous (default) or discrete (ZOH; the default with limits)")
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
                         help=f"hard {what} limit, one or one per axis, e.g. 1,1,0.5 (solved "
                              "with --method discrete; jerk needs --plant triple)")
    gen.add_argument("--umax", default=None, metavar="LIMIT",
                     help="hard limit on the input, one or one per input (--method discrete)")
    gen.add_argument("--max-deviation", type=float, default=None, metavar="D",
                     help="with limits: a path whose largest distance to its waypoint polyline "
                          f"exceeds D (position units) is not feasible (default "
                          f"{limits.DEVIATION_SHARE:g} of the path's extent); paths not "
                          f"feasible exit {limits.EXIT_NOT_FEASIBLE}")
    gen.add_argument("--time-scale", type=float, nargs="?", const=retime.DEFAULT_S_MAX,
                     default=None, metavar="S_MAX",
                     help="with limits and waypoints: slow each segment of each path by its "
                          "own smallest feasible factor, at most S_MAX (default "
                          f"{retime.DEFAULT_S_MAX:g}); the factors (time_scale), retimed "
                          "waypoint times and duration per path go into the npz, JSON exports "
                          "and summary (one t grid: shorter paths rest at their end)")
    gen.add_argument("--chunk-size", type=int, default=None, metavar="B",
                     help="solve in chunks of B references under OUT/chunks with a manifest, "
                          "resumable, then join them into trajectories.npz if that fits "
                          "--max-memory (default: chunks only when the batch exceeds "
                          "--max-memory)")
    gen.add_argument("--no-resume", action="store_true",
                     help="with chunks: start afresh instead of keeping finished chunks")
    gen.add_argument("--no-progress", action="store_true", help="no progress bar")
    gen.set_defaults(func=_generate)
