"""The manifest of a batch run: the input digest, the list of finished chunks, the lock."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

FORMAT, FORMAT_VERSION = "lqtjax-batch", 1
CHUNKS = "chunks"
_MANIFEST = re.compile(r"manifest(\.(\d+)-of-(\d+))?\.json")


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


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"metadata must be JSON-serialisable, got {type(obj).__name__}: {obj!r}")


def canonical(metadata) -> str:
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
    h.update(canonical(metadata).encode())
    return h.hexdigest()


def manifest_name(index: int, count: int) -> str:
    return "manifest.json" if count == 1 else f"manifest.{index}-of-{count}.json"


def chunk_name(i: int) -> str:
    return f"chunk_{i:05d}.npz"


def sha256_file(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def read_all(out_dir: Path) -> dict[str, dict]:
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


def merge(out_dir: Path, manifests: dict[str, dict]) -> dict:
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


def as_manifest(out_dir: Path, data: dict, computed=()) -> Manifest:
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
    manifests = read_all(out_dir)
    if not manifests:
        raise ValueError(f"{out_dir}: no manifest.json (not the output folder of a batch run)")
    return as_manifest(out_dir, merge(out_dir, manifests))


@contextlib.contextmanager
def lock(out_dir: Path, manifest_name: str):
    """An advisory lock: a second writer of the same manifest is refused, not interleaved.

    The lock file ``.{manifest_name}.lock`` is removed when the run ends (while still locked);
    a writer that opened it just before is refused by the inode check, never let in on a
    removed file.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    path = out_dir / f".{manifest_name}.lock"
    busy = (f"{out_dir}: another run is writing {manifest_name} (locked); wait for it or use a "
            "new out_dir")
    with open(path, "a") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise ValueError(busy) from None
        try:
            try:
                same = os.stat(path).st_ino == os.fstat(f.fileno()).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the file we locked was removed by the run that just ended
                raise ValueError(busy)
            try:
                yield
            finally:
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def describe(a) -> dict:
    return {"shape": list(a.shape), "dtype": np.dtype(a.dtype).str}


def verified(out_dir: Path, candidates: dict[int, list[dict]]) -> dict[int, dict]:
    """For each listed chunk, the entry whose file is there with the recorded sha256."""
    good = {}
    for i, entries in candidates.items():
        entry = intact(out_dir, entries)
        if entry is not None:
            good[i] = entry
    return good


def intact(out_dir: Path, entries, keep: list | None = None) -> dict | None:
    """The first entry whose file has its recorded sha256 (its bytes appended to ``keep``)."""
    for entry in entries:
        with contextlib.suppress(OSError):
            data = (out_dir / entry["file"]).read_bytes()
            if hashlib.sha256(data).hexdigest() == entry["sha256"]:
                if keep is not None:
                    keep.append(data)
                return entry
    return None


