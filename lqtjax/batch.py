"""Batches larger than memory: chunks of references through one solve, resumable and sharded.

:func:`plan_chunks` sizes a chunk from a memory budget; :func:`run_chunks` feeds the references
chunk by chunk to a function the caller supplies (typically ``lqt.solve`` with fixed plant and
weights), writes each chunk's results atomically to ``out_dir/chunks/chunk_{i:05d}.npz`` and
records it in ``out_dir/manifest.json``; :func:`load_results` joins the chunks again.
:func:`shard_solve` spreads one call over all local devices with ``jax.sharding``. Nothing here
knows about plants or weights: the core solve never sees a file.

Resume: the manifest holds a digest of the input (the references, the per-reference extras and
the caller's metadata); a second :func:`run_chunks` on the same ``out_dir`` checks it, keeps
every finished chunk whose file still has its recorded sha256, and computes only the others (a
missing or damaged chunk file is computed again). A different input is refused with a
``ValueError``. A chunk counts as finished once the manifest lists it; publishing the chunk file
and the manifest together is one block that SIGINT/SIGTERM wait for (under
:func:`lqtjax.io.exit_on_signals`), so an interrupted run never loses or repeats a chunk. Only a
``SIGKILL`` (or a power cut) between the two renames can leave a chunk file that is not listed;
that chunk is computed again.

Layout of ``out_dir``::

    manifest.json                 # or manifest.{k}-of-{K}.json, one per process (multi-host)
    chunks/chunk_00000.npz        # results of references [0, chunk_size), trimmed
    chunks/chunk_00001.npz        # ...
    .manifest.json.lock           # an advisory lock: one writer per manifest

Several hosts (``jax.distributed``): call ``jax.distributed.initialize()`` yourself (lqtjax has
no scheduler of its own), then run the same :func:`run_chunks` in every process with one shared
``out_dir`` (a network file system). Process ``k`` of ``K`` (``jax.process_index()``,
``jax.process_count()``) computes the chunks ``i = k (mod K)``, shards each over its own local
devices, and writes ``manifest.{k}-of-{K}.json``; :func:`load_results` joins the manifests of
all processes. Runs with a different process count share the finished chunks.
"""

from __future__ import annotations

import contextlib
import hashlib
import io as pyio
import json
import math
import re
import shutil
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from lqtjax import io

FORMAT, FORMAT_VERSION = "lqtjax-batch", 1
CHUNKS = "chunks"
_MANIFEST = re.compile(r"manifest(\.(\d+)-of-(\d+))?\.json")


class ChunkPlan(NamedTuple):
    """How a batch is cut: ``n_chunks`` chunks of ``chunk_size`` references (the last padded)."""

    chunk_size: int
    n_chunks: int


class Manifest(NamedTuple):
    """What one ``out_dir`` holds (from :func:`run_chunks` or :func:`read_manifest`).

    Attributes:
        out_dir: the folder.
        digest: sha256 (hex) of the input, :func:`input_digest`.
        metadata: the caller's metadata (JSON).
        batch: number of references.
        chunk_size, n_chunks: the cut, as in :class:`ChunkPlan`.
        outputs: ``{name: (shape, dtype string)}`` of the result arrays: the shape per
            reference, or the whole shape of a ``shared`` one.
        shared: the names of the outputs that are not per reference (e.g. the gains ``G``
            and the time grid ``t``, the same for every chunk).
        done: indices of the finished chunks (of every process), sorted.
        computed: indices of the chunks computed by this call (empty from ``read_manifest``).
        complete: all ``n_chunks`` chunks are finished.
    """

    out_dir: Path
    digest: str
    metadata: dict
    batch: int
    chunk_size: int
    n_chunks: int
    outputs: dict
    shared: tuple
    done: tuple
    computed: tuple
    complete: bool


# --- planning --------------------------------------------------------------------------------


def _positive_int(value, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


def plan_chunks(batch: int, bytes_per_reference: int, memory_budget: float, *,
                n_devices: int = 1, fixed_bytes: int = 0,
                max_chunk_size: int | None = None) -> ChunkPlan:
    """The largest chunk that fits ``memory_budget``, a multiple of ``n_devices``.

    A chunk of ``c`` references needs ``fixed_bytes + c * bytes_per_reference`` (the budget is
    for the whole chunk, all devices together: its results are gathered on the host).
    ``chunk_size`` is the largest multiple of ``n_devices`` within the budget, at most
    ``batch`` rounded up to a multiple of ``n_devices`` (and at most ``max_chunk_size``, e.g. for
    finer resume points); ``n_chunks = ceil(batch / chunk_size)``.

    Args:
        batch: number of references (>= 1).
        bytes_per_reference: memory [bytes] one more reference in a chunk costs (>= 1).
        memory_budget: [bytes]; ``math.inf`` for no limit.
        n_devices: devices each chunk is sharded over (``len(jax.local_devices())``).
        fixed_bytes: memory [bytes] a chunk needs whatever its size (the shared Riccati pass).
        max_chunk_size: an upper bound, rounded down to a multiple of ``n_devices``.

    Raises:
        ValueError: on a bad argument, or when the budget does not hold one reference per
            device (naming what it holds and what is needed).
    """
    batch = _positive_int(batch, "batch")
    per_ref = _positive_int(bytes_per_reference, "bytes_per_reference")
    n_devices = _positive_int(n_devices, "n_devices")
    if isinstance(fixed_bytes, bool) or not isinstance(fixed_bytes, int | np.integer) \
            or fixed_bytes < 0:
        raise ValueError(f"fixed_bytes must be an integer >= 0, got {fixed_bytes!r}")
    budget = float(memory_budget)
    if not budget > 0:
        raise ValueError(f"memory_budget must be a positive number of bytes, got {memory_budget!r}")
    cap = -(-batch // n_devices) * n_devices
    if max_chunk_size is not None:
        limit = _positive_int(max_chunk_size, "max_chunk_size") // n_devices * n_devices
        if limit == 0:
            raise ValueError(f"max_chunk_size {max_chunk_size} is below n_devices {n_devices}: "
                             "a chunk holds at least one reference per device")
        cap = min(cap, limit)
    fits = cap if math.isinf(budget) else int(max(budget - fixed_bytes, 0) // per_ref)
    chunk = min(cap, fits // n_devices * n_devices)
    if chunk == 0:
        need = fixed_bytes + n_devices * per_ref
        one = "one reference" if n_devices == 1 else f"one reference per device ({n_devices})"
        raise ValueError(
            f"memory_budget {budget:.4g} bytes holds {fits} reference(s), but a chunk needs "
            f"{one}: {need} bytes ({fixed_bytes} fixed + {per_ref} per reference); raise the "
            "budget, use fewer samples, or shard over fewer devices")
    return ChunkPlan(chunk, -(-batch // chunk))


def solve_memory(samples: int, n: int, m: int, p: int, itemsize: int,
                 method: str = "continuous") -> tuple[int, int]:
    """Estimated memory [bytes] of ``lqt.solve`` on a chunk: ``(fixed_bytes,
    bytes_per_reference)`` for :func:`plan_chunks`.

    The calibration of the CLI's estimate (peak RSS of the XLA CPU backend, float32 and
    float64, p = 2 and 4, B = 1 and 64, N = 1e5 and 5e5): per time step about 80 n^2 numbers
    shared by the chunk for ``"continuous"`` (Riccati solution and midpoints, gains, step maps)
    and 40 n^2 for ``"discrete"``; per reference and step 4 (2n + m + p) numbers (x, h, u, y and
    their batch-last copies) and two float64 copies of the reference; a safety factor of 1.5.

    Args:
        samples: N + 1. n, m, p: states, inputs, outputs of the plant. itemsize: 4 or 8.
    """
    for value, what in ((samples, "samples"), (n, "n"), (m, "m"), (p, "p"),
                        (itemsize, "itemsize")):
        _positive_int(value, what)
    if method not in ("continuous", "discrete"):
        raise ValueError(f"method must be 'continuous' or 'discrete', got {method!r}")
    per_step = (80 if method == "continuous" else 40) * n * n
    fixed = 1.5 * samples * per_step * itemsize
    per_reference = 1.5 * samples * (4 * (2 * n + m + p) * itemsize + 2 * p * 8)
    return math.ceil(fixed), math.ceil(per_reference)


# --- the input digest ------------------------------------------------------------------------


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"metadata must be JSON-serialisable, got {type(obj).__name__}: {obj!r}")


def _canonical(metadata) -> str:
    if not isinstance(metadata, Mapping):
        raise TypeError(f"metadata must be a dict, got {type(metadata).__name__}")
    return json.dumps(dict(metadata), sort_keys=True, default=_json_default,
                      separators=(",", ":"), allow_nan=True)


def input_digest(references, metadata: Mapping, extras: Sequence = ()) -> str:
    """sha256 (hex) of the references, the per-reference extras and the metadata.

    Each array enters with its dtype and shape, then its bytes in C order (read in slices of
    the leading axis, so a memory-mapped array is never loaded whole); the metadata as sorted,
    compact JSON. Put into ``metadata`` everything else that changes the results (plant,
    weights, dt, method, version) and nothing that does not (timestamps, paths).
    """
    h = hashlib.sha256(f"{FORMAT}/{FORMAT_VERSION}\n".encode())
    for a in (references, *extras):
        a = a if hasattr(a, "shape") and hasattr(a, "dtype") else np.asarray(a)
        h.update(f"{np.dtype(a.dtype).str}{tuple(a.shape)}\n".encode())
        if a.ndim == 0:
            h.update(np.ascontiguousarray(a).tobytes())
            continue
        step = max(1, (1 << 26) // max(1, a[:1].nbytes))  # slices of about 64 MiB
        for start in range(0, a.shape[0], step):
            h.update(np.ascontiguousarray(a[start:start + step]).tobytes())
    h.update(_canonical(metadata).encode())
    return h.hexdigest()


# --- the manifest ----------------------------------------------------------------------------


def _manifest_name(index: int, count: int) -> str:
    return "manifest.json" if count == 1 else f"manifest.{index}-of-{count}.json"


def _chunk_name(i: int) -> str:
    return f"chunk_{i:05d}.npz"


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _read_manifests(out_dir: Path) -> dict[str, dict]:
    """Every manifest file of ``out_dir`` by name (unreadable ones raise, naming the file)."""
    found = {}
    if not out_dir.is_dir():
        return found
    for path in sorted(out_dir.iterdir()):
        if not _MANIFEST.fullmatch(path.name):
            continue
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            raise ValueError(f"{path}: cannot read the manifest ({type(err).__name__}: {err}); "
                             "use a new out_dir or start afresh (resume=False)") from None
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{path}: not an lqtjax batch manifest")
        if data.get("version") != FORMAT_VERSION:
            raise ValueError(f"{path}: manifest version {data.get('version')}, this lqtjax "
                             f"reads version {FORMAT_VERSION}")
        found[path.name] = data
    return found


def _merge(out_dir: Path, manifests: dict[str, dict]) -> dict:
    """One view of several manifests of the same input: their chunks joined.

    ``candidates`` holds every listed entry of each chunk index (a chunk recomputed by a later
    run may be listed twice, by an old manifest too); ``chunks`` the first of each.
    """
    first_name, first = next(iter(manifests.items()))
    candidates: dict[int, list[dict]] = {}
    for name, data in manifests.items():
        for key in ("digest", "batch", "chunk_size"):
            if data[key] != first[key]:
                raise ValueError(f"{out_dir}: {name} and {first_name} disagree on {key} "
                                 f"({data[key]!r} vs {first[key]!r}): two runs wrote here")
        for entry in data["chunks"]:
            candidates.setdefault(int(entry["index"]), []).append(entry)
    outputs = next((d["outputs"] for d in manifests.values() if d["outputs"]), {})
    return {**first, "chunks": [candidates[i][0] for i in sorted(candidates)],
            "candidates": candidates, "outputs": outputs}


def _as_manifest(out_dir: Path, data: dict, computed=()) -> Manifest:
    done = tuple(int(e["index"]) for e in data["chunks"])
    outputs = {k: (tuple(v["shape"]), v["dtype"]) for k, v in data["outputs"].items()}
    shared = tuple(k for k, v in data["outputs"].items() if v.get("shared"))
    return Manifest(out_dir, data["digest"], data["metadata"], data["batch"], data["chunk_size"],
                    data["n_chunks"], outputs, shared, done, tuple(computed),
                    len(done) == data["n_chunks"])


def read_manifest(out_dir) -> Manifest:
    """The :class:`Manifest` of ``out_dir`` (all processes' manifests joined); ``ValueError``
    if there is none."""
    out_dir = Path(out_dir)
    manifests = _read_manifests(out_dir)
    if not manifests:
        raise ValueError(f"{out_dir}: no manifest.json (not the output folder of a batch run)")
    return _as_manifest(out_dir, _merge(out_dir, manifests))


@contextlib.contextmanager
def _lock(out_dir: Path, manifest_name: str):
    """An advisory lock: a second writer of the same manifest is refused, not interleaved."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    path = out_dir / f".{manifest_name}.lock"
    with open(path, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(f"{out_dir}: another run is writing {manifest_name} (locked); wait "
                             "for it or use a new out_dir") from None
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


# --- running ---------------------------------------------------------------------------------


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
    Signals: wrap the call in :func:`lqtjax.io.exit_on_signals` (the CLI does) for SIGINT to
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
    chunk_size = _positive_int(chunk_size, "chunk_size")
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
    metadata = json.loads(_canonical(metadata))
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"out_dir {out_dir}: exists and is not a folder")
    (out_dir / CHUNKS).mkdir(parents=True, exist_ok=True)
    name = _manifest_name(index, count)
    with _lock(out_dir, name):
        old = _read_manifests(out_dir)
        if count == 1:
            _remove_stale_temporaries(out_dir / CHUNKS)
        if old and resume:
            chunk_size, outputs, done = _resumable(out_dir, old, digest, batch, chunk_size,
                                                   index, count)
        else:
            outputs, done = {}, {}
        n_chunks = -(-batch // chunk_size)
        mine = [i for i in range(n_chunks) if i % count == index]
        data = {"format": FORMAT, "version": FORMAT_VERSION, "digest": digest,
                "metadata": metadata, "batch": batch, "chunk_size": chunk_size,
                "n_chunks": n_chunks, "references": _describe(references),
                "extras": [_describe(e) for e in extras],
                "process": {"index": index, "count": count}, "outputs": outputs,
                "chunks": [done[i] for i in mine if i in done]}
        io.save_json(out_dir / name, data)
        if not (old and resume):
            _start_afresh(out_dir, mine, old, name, count)
        todo = [i for i in mine if i not in done]
        computed = _run(solve_chunk, references, extras, out_dir, name, data, todo,
                        shared=tuple(shared), devices=devices if shard else None,
                        progress=progress)
    return _as_manifest(out_dir, _merge(out_dir, _read_manifests(out_dir)), computed)


def _resumable(out_dir: Path, old: dict, digest: str, batch: int, chunk_size: int,
               index: int, count: int):
    """``(chunk_size, outputs, {i: entry})`` of the earlier run to resume: its chunk size and
    outputs, and this process's chunks whose files are intact; ``ValueError`` if it cannot be
    resumed."""
    view = _merge(out_dir, old)
    if view["digest"] != digest or view["batch"] != batch:
        raise ValueError(
            f"{out_dir}: holds the results of a different input (digest {view['digest'][:12]}, "
            f"this input {digest[:12]}): use a new out_dir (--out), or start afresh with "
            "resume=False (--no-resume)")
    if view["chunk_size"] > chunk_size:
        raise ValueError(
            f"{out_dir}: was cut into chunks of {view['chunk_size']} references, more than the "
            f"{chunk_size} now planned: resume with a budget that holds {view['chunk_size']}, "
            "or start afresh with resume=False (--no-resume)")
    mine = {i: c for i, c in view["candidates"].items() if i % count == index}
    return view["chunk_size"], view["outputs"], _verified(out_dir, mine)


def _remove_stale_temporaries(chunk_dir: Path) -> None:
    """The staging folders a killed run (SIGKILL) left behind; only one writer is here."""
    for path in chunk_dir.glob(".lqtjax-*.tmp"):
        shutil.rmtree(path, ignore_errors=True)


def _process(index, count) -> tuple[int, int]:
    if index is None or count is None:
        import jax

        index = jax.process_index() if index is None else index
        count = jax.process_count() if count is None else count
    count = _positive_int(count, "process_count")
    if isinstance(index, bool) or not isinstance(index, int | np.integer) \
            or not 0 <= index < count:
        raise ValueError(f"process_index must be an integer in [0, {count}), got {index!r}")
    return int(index), count


def _describe(a) -> dict:
    return {"shape": list(a.shape), "dtype": np.dtype(a.dtype).str}


def _verified(out_dir: Path, candidates: dict[int, list[dict]]) -> dict[int, dict]:
    """For each listed chunk, the entry whose file is there with the recorded sha256."""
    good = {}
    for i, entries in candidates.items():
        entry = _intact(out_dir, entries)
        if entry is not None:
            good[i] = entry
    return good


def _intact(out_dir: Path, entries, keep: list | None = None) -> dict | None:
    """The first entry whose file has its recorded sha256 (its bytes appended to ``keep``)."""
    for entry in entries:
        with contextlib.suppress(OSError):
            data = (out_dir / entry["file"]).read_bytes()
            if hashlib.sha256(data).hexdigest() == entry["sha256"]:
                if keep is not None:
                    keep.append(data)
                return entry
    return None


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
    file = f"{CHUNKS}/{_chunk_name(i)}"
    hold = contextlib.ExitStack()
    try:
        with io.AtomicFiles(out_dir / CHUNKS) as files:
            staged = files.stage(_chunk_name(i))
            with open(staged, "wb") as f:
                np.savez(f, **arrays)
            sha = _sha256(staged)
            hold.enter_context(io.signals_deferred())  # from the chunk's rename to the manifest's
        entry = {"index": i, "file": file, "start": start, "stop": start + rows, "sha256": sha}
        data["chunks"] = sorted([*data["chunks"], entry], key=lambda e: e["index"])
        io.save_json(out_dir / name, data)
    finally:
        hold.close()


# --- reading ---------------------------------------------------------------------------------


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
    manifests = _read_manifests(out_dir)
    if not manifests:
        raise ValueError(f"{out_dir}: no manifest.json (not the output folder of a batch run)")
    view = _merge(out_dir, manifests)
    m = _as_manifest(out_dir, view)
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
        entry = _intact(out_dir, view["candidates"][i], data)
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


# --- sharding --------------------------------------------------------------------------------


def shard_solve(fn: Callable, *arrays, devices: Sequence | None = None):
    """``fn(*arrays)`` with every array split along its leading (batch) axis over ``devices``.

    The arrays are padded to a multiple of the device count (copies of the last row), placed
    with ``NamedSharding(Mesh(devices, ("batch",)), PartitionSpec("batch"))`` and passed to
    ``fn``, which jax then runs data-parallel (a jitted ``fn`` such as ``lqt.solve`` keeps the
    batch sharded through its passes; shared parts like the Riccati pass are replicated). Every
    leaf of the result whose leading axis is the padded batch is trimmed back.

    Args:
        fn: a function of arrays batched over their leading axis.
        arrays: ``(B, ...)`` each, the same B.
        devices: default ``jax.local_devices()`` (this process's devices only: each host of a
            multi-host run shards its own chunks).

    Returns:
        ``fn``'s result with the padding trimmed (a leaf that is not batched but whose leading
        axis happens to equal the padded batch would be trimmed too: with B a multiple of the
        device count nothing is padded or trimmed).
    """
    import jax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    if not arrays:
        raise ValueError("shard_solve needs at least one array to shard")
    devices = list(jax.local_devices() if devices is None else devices)
    if not devices:
        raise ValueError("devices is empty")
    arrays = [a if hasattr(a, "shape") else np.asarray(a) for a in arrays]
    batch = arrays[0].shape[0] if arrays[0].ndim else None
    for i, a in enumerate(arrays):
        if a.ndim == 0 or a.shape[0] != batch or batch == 0:
            raise ValueError(f"shard_solve: every array needs the same non-empty leading "
                             f"(batch) axis; arrays[{i}] has shape {a.shape}, arrays[0] "
                             f"{arrays[0].shape}")
    padded = batch + (-batch % len(devices))
    if padded != batch:
        rows = np.minimum(np.arange(padded), batch - 1)
        arrays = [a[rows] for a in arrays]
    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
    result = fn(*(jax.device_put(a, sharding) for a in arrays))
    if padded == batch:
        return result
    return jax.tree.map(lambda y: y[:batch] if getattr(y, "ndim", 0) and y.shape[0] == padded
                        else y, result)
