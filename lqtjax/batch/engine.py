"""Running a batch chunk by chunk into a folder, resuming; and reading the results back."""

from __future__ import annotations

import contextlib
import io as pyio
import json
import re
import shutil
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lqtjax.batch.manifest import (
    CHUNKS,
    FORMAT,
    FORMAT_VERSION,
    Manifest,
    as_manifest,
    canonical,
    chunk_name,
    describe,
    input_digest,
    intact,
    lock,
    manifest_name,
    merge,
    read_all,
    sha256_file,
    verified,
)
from lqtjax.batch.plan import positive_int
from lqtjax.batch.shard import shard_solve
from lqtjax.files import atomic as io


def _take(a, start: int, size: int, batch: int):
    """Rows ``[start, start + size)`` of ``a``, the rows past the batch repeating its last."""
    if start + size <= batch:
        return np.asarray(a[start:start + size])
    rows = np.asarray(a[start:batch])
    return np.concatenate([rows, np.repeat(rows[-1:], start + size - batch, axis=0)])


def _check_results(results, size: int, rows: int, shared, outputs: dict):
    """``solve_chunk``'s dict, trimmed to ``rows`` (but the ``shared`` arrays), and its
    description; checked against the earlier chunks' ``outputs``."""
    if not isinstance(results, Mapping) or not results:
        raise TypeError("solve_chunk must return a non-empty dict of arrays, got "
                        f"{type(results).__name__}")
    missing = sorted(set(shared) - set(results))
    if missing:
        raise ValueError(f"shared outputs {missing} are not among solve_chunk's results "
                         f"{sorted(results)}")
    arrays, found = {}, {}
    for name, value in results.items():
        if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", name):
            raise ValueError(f"solve_chunk result name {name!r}: must be an identifier")
        a = np.asarray(value)
        if name in shared:
            arrays[name] = a
            found[name] = {"shape": list(a.shape), "dtype": a.dtype.str, "shared": True}
            continue
        if a.ndim == 0 or a.shape[0] != size:
            raise ValueError(f"solve_chunk result {name!r} has shape {a.shape}: its leading "
                             f"axis must be the chunk's {size} references (or list it in "
                             "shared)")
        arrays[name] = a[:rows]
        found[name] = {"shape": list(a.shape[1:]), "dtype": a.dtype.str}
    if outputs and found != outputs:
        raise ValueError(f"solve_chunk returned {found}, unlike the earlier chunks' {outputs} "
                         "(same input, so the same outputs are expected)")
    return arrays, found


def run_chunks(solve_chunk: Callable[..., Mapping[str, Any]], references, out_dir, *,
               chunk_size: int, metadata: Mapping, extras: Sequence = (),
               shared: Sequence[str] = (), progress: bool = True, shard: bool = True,
               resume: bool = True, devices: Sequence | None = None,
               process_index: int | None = None, process_count: int | None = None) -> Manifest:
    """Solve ``references`` chunk by chunk into ``out_dir``, resuming an earlier run there.

    Every chunk has ``chunk_size`` references: the last is padded with copies of the last
    reference and trimmed on write, so one compiled ``solve_chunk`` serves all chunks (with
    ``shard``, every chunk is padded further to a multiple of the device count if need be).
    Signals: wrap the call in :func:`lqtjax.files.atomic.exit_on_signals` (the CLI does) for SIGINT
    to
    exit 130 and SIGTERM 143 at once, leaving the finished chunks and no temporaries; without
    it a ``KeyboardInterrupt`` unwinds and leaves the same.

    Args:
        solve_chunk: ``solve_chunk(refs, *extras) -> {name: array}``: ``refs (chunk_size, ...)``
            (NumPy, or with ``shard`` jax arrays sharded over the local devices by
            :func:`shard_solve`), each extra the same rows of ``extras``; every result has the
            chunk's references as its leading axis.
        references: ``(B, ...)``, e.g. ``(B, N+1, p)``; a NumPy array or a memory map (read one
            chunk at a time).
        out_dir: output folder (created).
        chunk_size: references per chunk (:func:`plan_chunks`).
        metadata: JSON-serialisable dict of everything else that sets the results; hashed into
            the input digest and written to the manifest.
        extras: per-reference arrays ``(B, ...)`` passed along, e.g. ``x0 (B, n)``.
        shared: names of results that are not per reference (``G``, ``t``): saved with every
            chunk untrimmed, returned once by :func:`load_results`.
        progress: a tqdm bar on stderr (only when stderr is a terminal).
        shard: run each chunk through :func:`shard_solve` over ``devices``.
        resume: keep the finished chunks of an earlier run of the same input; ``False`` starts
            afresh (deletes this process's chunk files; with several processes, use a new
            out_dir instead).
        devices: the devices to shard over (default ``jax.local_devices()``).
        process_index, process_count: this process among several (default
            ``jax.process_index()``, ``jax.process_count()``); process ``k`` computes chunks
            ``i = k (mod K)``.

    Returns:
        The :class:`Manifest` after the run (``complete`` once every process is done).

    Raises:
        ValueError: bad arguments; the folder holds a run of a different input (use a new
            out_dir or ``resume=False``), or of a larger chunk size (a smaller recorded one is
            kept); another run writes the same manifest; ``solve_chunk`` returned bad results.
    """
    out_dir = Path(out_dir)
    chunk_size = positive_int(chunk_size, "chunk_size")
    references = references if hasattr(references, "shape") else np.asarray(references)
    if references.ndim < 1 or references.shape[0] < 1:
        raise ValueError(f"references must have shape (B, ...) with B >= 1, got "
                         f"{references.shape}")
    batch = int(references.shape[0])
    extras = tuple(e if hasattr(e, "shape") else np.asarray(e) for e in extras)
    for i, e in enumerate(extras):
        if e.ndim < 1 or e.shape[0] != batch:
            raise ValueError(f"extras[{i}] must have the batch of {batch} references as its "
                             f"leading axis, got shape {e.shape}")
    index, count = _process(process_index, process_count)
    if shard:
        import jax

        devices = list(jax.local_devices() if devices is None else devices)
    if isinstance(shared, str) or not all(isinstance(k, str) for k in shared):
        raise TypeError(f"shared must be a sequence of output names, got {shared!r}")
    digest = input_digest(references, metadata, extras)
    metadata = json.loads(canonical(metadata))
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"out_dir {out_dir}: exists and is not a folder")
    (out_dir / CHUNKS).mkdir(parents=True, exist_ok=True)
    name = manifest_name(index, count)
    with lock(out_dir, name):
        old = read_all(out_dir)
        if count == 1:
            _remove_stale_temporaries(out_dir / CHUNKS)
        if old and resume:
            chunk_size, outputs, done = _resumable(out_dir, old, digest, batch, chunk_size,
                                                   metadata,
                                                   index, count)
        else:
            outputs, done = {}, {}
        n_chunks = -(-batch // chunk_size)
        mine = [i for i in range(n_chunks) if i % count == index]
        data = {"format": FORMAT, "version": FORMAT_VERSION, "digest": digest,
                "metadata": metadata, "batch": batch, "chunk_size": chunk_size,
                "n_chunks": n_chunks, "references": describe(references),
                "extras": [describe(e) for e in extras],
                "process": {"index": index, "count": count}, "outputs": outputs,
                "chunks": [done[i] for i in mine if i in done]}
        io.save_json(out_dir / name, data)
        if not (old and resume):
            _start_afresh(out_dir, mine, old, name, count)
        todo = [i for i in mine if i not in done]
        computed = _run(solve_chunk, references, extras, out_dir, name, data, todo,
                        shared=tuple(shared), devices=devices if shard else None,
                        progress=progress)
    return as_manifest(out_dir, merge(out_dir, read_all(out_dir)), computed)


def _resumable(out_dir: Path, old: dict, digest: str, batch: int, chunk_size: int,
               metadata: dict, index: int, count: int):
    """``(chunk_size, outputs, {i: entry})`` of the earlier run to resume: its chunk size and
    outputs, and this process's chunks whose files are intact; ``ValueError`` if it cannot be
    resumed."""
    view = merge(out_dir, old)
    if view["digest"] != digest or view["batch"] != batch:
        before = view.get("metadata") or {}
        changed = sorted(k for k in set(before) | set(metadata) if before.get(k) != metadata.get(k))
        what = (f"different settings ({', '.join(changed)} changed)" if changed else
                "a different input (references or per-reference extras)")
        raise ValueError(
            f"{out_dir}: holds the results of {what} (digest {view['digest'][:12]}, now "
            f"{digest[:12]}): use a new out_dir (--out), or start afresh with resume=False "
            "(--no-resume)")
    if view["chunk_size"] > chunk_size:
        raise ValueError(
            f"{out_dir}: was cut into chunks of {view['chunk_size']} references, more than the "
            f"{chunk_size} now planned: resume with a budget that holds {view['chunk_size']}, "
            "or start afresh with resume=False (--no-resume)")
    mine = {i: c for i, c in view["candidates"].items() if i % count == index}
    return view["chunk_size"], view["outputs"], verified(out_dir, mine)


def _remove_stale_temporaries(chunk_dir: Path) -> None:
    """The staging folders a killed run (SIGKILL) left behind; only one writer is here."""
    for path in chunk_dir.glob(".lqtjax-*.tmp"):
        shutil.rmtree(path, ignore_errors=True)


def _process(index, count) -> tuple[int, int]:
    if index is None or count is None:
        import jax

        index = jax.process_index() if index is None else index
        count = jax.process_count() if count is None else count
    count = positive_int(count, "process_count")
    if isinstance(index, bool) or not isinstance(index, int | np.integer) \
            or not 0 <= index < count:
        raise ValueError(f"process_index must be an integer in [0, {count}), got {index!r}")
    return int(index), count


def _start_afresh(out_dir: Path, mine, old: dict, name: str, count: int) -> None:
    """Forget an earlier run, once this run's empty manifest is written: delete this process's
    chunk files (all of them, and the other manifests, for a single process)."""
    if count == 1:
        for n in old:
            if n != name:
                with contextlib.suppress(FileNotFoundError):
                    (out_dir / n).unlink()
    mine = set(mine)
    for path in (out_dir / CHUNKS).glob("chunk_*.npz"):
        match = re.fullmatch(r"chunk_(\d+)\.npz", path.name)
        if match and (count == 1 or int(match[1]) in mine):
            path.unlink()


def _run(solve_chunk, references, extras, out_dir: Path, name: str, data: dict, todo, *,
         shared: tuple, devices, progress: bool) -> list[int]:
    """Compute the chunks ``todo``; ``devices`` None: unsharded."""
    from tqdm import tqdm

    size, batch = data["chunk_size"], data["batch"]
    padded = size if devices is None else -(-size // len(devices)) * len(devices)
    rows_of = {i: min(size, batch - i * size) for i in range(data["n_chunks"])}
    process = data["process"]
    mine = sum(r for i, r in rows_of.items() if i % process["count"] == process["index"])
    left = sum(rows_of[i] for i in todo)
    bar = tqdm(total=mine, initial=mine - left, unit="ref", desc="lqtjax", file=sys.stderr,
               dynamic_ncols=True, smoothing=0.1, disable=not (progress and sys.stderr.isatty()))
    computed = []
    with bar:
        for i in todo:
            start, rows = i * size, rows_of[i]
            args = [_take(a, start, padded, batch) for a in (references, *extras)]
            if devices is None:
                results = solve_chunk(*args)
            else:
                results = shard_solve(solve_chunk, *args, devices=devices)
            arrays, found = _check_results(results, padded, rows, shared, data["outputs"])
            data["outputs"] = found
            _publish(out_dir, name, data, i, start, rows, arrays)
            computed.append(i)
            bar.update(rows)
    return computed


def _publish(out_dir: Path, name: str, data: dict, i: int, start: int, rows: int,
             arrays: dict) -> None:
    """Write chunk ``i`` and list it in the manifest; signals wait for the two renames."""
    file = f"{CHUNKS}/{chunk_name(i)}"
    hold = contextlib.ExitStack()
    try:
        with io.AtomicFiles(out_dir / CHUNKS) as files:
            staged = files.stage(chunk_name(i))
            with open(staged, "wb") as f:
                np.savez(f, **arrays)
            sha = sha256_file(staged)
            hold.enter_context(io.signals_deferred())  # from the chunk's rename to the manifest's
        entry = {"index": i, "file": file, "start": start, "stop": start + rows, "sha256": sha}
        data["chunks"] = sorted([*data["chunks"], entry], key=lambda e: e["index"])
        io.save_json(out_dir / name, data)
    finally:
        hold.close()


def load_results(out_dir, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """The results of every chunk, joined in order: ``{name: (B, ...)}``; a ``shared`` output
    as it was saved (from the first chunk).

    Args:
        out_dir: the folder of :func:`run_chunks`.
        names: the outputs to load (default all).

    Raises:
        ValueError: no manifest, an unfinished run (naming the missing chunks), a chunk file
            missing or not matching its sha256, or an unknown name.
    """
    out_dir = Path(out_dir)
    manifests = read_all(out_dir)
    if not manifests:
        raise ValueError(f"{out_dir}: no manifest.json (not the output folder of a batch run)")
    view = merge(out_dir, manifests)
    m = as_manifest(out_dir, view)
    if not m.complete:
        missing = sorted(set(range(m.n_chunks)) - set(m.done))
        raise ValueError(f"{out_dir}: incomplete, {len(missing)} of {m.n_chunks} chunks missing "
                         f"(first {missing[:5]}): run it again to resume")
    names = list(m.outputs) if names is None else list(names)
    unknown = sorted(set(names) - set(m.outputs))
    if unknown:
        raise ValueError(f"names {unknown} are not among the outputs {sorted(m.outputs)}")
    out = {k: np.empty((m.batch, *m.outputs[k][0]), np.dtype(m.outputs[k][1]))
           for k in names if k not in m.shared}
    for i in m.done:
        data: list[bytes] = []
        entry = intact(out_dir, view["candidates"][i], data)
        if entry is None:
            path = out_dir / view["candidates"][i][0]["file"]
            raise ValueError(f"{path}: missing or damaged (sha256 differs from the manifest): "
                             "run it again to recompute the chunk")
        with np.load(pyio.BytesIO(data[0]), allow_pickle=False) as chunk:
            for k in names:
                if k not in m.shared:
                    out[k][entry["start"]:entry["stop"]] = chunk[k]
                elif k not in out:
                    out[k] = chunk[k]
    return {k: out[k] for k in names}
