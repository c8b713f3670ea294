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
:func:`lqtjax.files.atomic.exit_on_signals`), so an interrupted run never loses or repeats a chunk.
Only a
``SIGKILL`` (or a power cut) between the two renames can leave a chunk file that is not listed;
that chunk is computed again.

Layout of ``out_dir``::

    manifest.json                 # or manifest.{k}-of-{K}.json, one per process (multi-host)
    chunks/chunk_00000.npz        # results of references [0, chunk_size), trimmed
    chunks/chunk_00001.npz        # ...
    .manifest.json.lock           # an advisory lock while a run writes (removed at its end)

Several hosts (``jax.distributed``): call ``jax.distributed.initialize()`` yourself (lqtjax has
no scheduler of its own), then run the same :func:`run_chunks` in every process with one shared
``out_dir`` (a network file system). Process ``k`` of ``K`` (``jax.process_index()``,
``jax.process_count()``) computes the chunks ``i = k (mod K)``, shards each over its own local
devices, and writes ``manifest.{k}-of-{K}.json``; :func:`load_results` joins the manifests of
all processes. Runs with a different process count share the finished chunks.
"""

from lqtjax.batch.engine import load_results, run_chunks
from lqtjax.batch.manifest import Manifest, input_digest, read_manifest
from lqtjax.batch.plan import ChunkPlan, plan_chunks, solve_memory
from lqtjax.batch.shard import shard_solve

__all__ = [
    "ChunkPlan",
    "Manifest",
    "input_digest",
    "load_results",
    "plan_chunks",
    "read_manifest",
    "run_chunks",
    "shard_solve",
    "solve_memory",
]
