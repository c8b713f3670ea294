"""Cost of the chunked batch engine (``lqt.batch``) against one direct ``lqt.solve``.

Case: B random waypoint paths (6 waypoints, speed 1) of p axes, N steps of dt = 1e-3, the
double integrator per axis, q = 1e4, p = 1, x0 at rest, ``method="continuous"``, float64;
outputs x, u, y, h, cost (per reference) and G (shared).

For the direct solve and for each chunk size: wall time of the first run (compile included) and
of a second, warm run into a fresh folder; for the engine also the bytes written, a resume that
finds everything done (it re-hashes every chunk) and ``load_results``. "overhead" is the warm
engine time over the warm direct time.

Usage::

    python experiments/bench_batch.py [--batch 300] [--axes 6] [--steps 2000]
        [--chunks 300,64,16] [--out results/bench_batch.json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import lqtjax as lqt  # noqa: E402
from lqtjax import batch  # noqa: E402
from lqtjax.files.atomic import save_json  # noqa: E402

DT = 1e-3


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    if not isinstance(out, batch.Manifest):
        jax.block_until_ready(out)
    return time.perf_counter() - start, out


def run(n_refs: int, axes: int, steps: int, chunk_sizes: list[int]) -> dict:
    system, weights = lqt.systems.double_integrator(axes), lqt.Weights(Q=1e4, P=1.0)
    refs = np.asarray(lqt.references.random_waypoint_paths(
        jax.random.key(0), n_refs, 6, axes, DT, steps, extent=0.5), np.float64)
    x0 = np.asarray(lqt.rest_state(system, refs[:, 0]))
    outputs = ("x", "u", "y", "h", "G", "cost")

    def solve_chunk(r, x):
        sol = lqt.solve(system, weights, r, DT, x, outputs=outputs)
        return {k: getattr(sol, k) for k in outputs}

    def engine(folder, size):
        return batch.run_chunks(solve_chunk, refs, folder, chunk_size=size, metadata={},
                                extras=(x0,), shared=("G",), progress=False)

    report = {"batch": n_refs, "axes": axes, "samples": steps + 1, "dt": DT,
              "devices": len(jax.local_devices()), "platform": jax.default_backend()}
    first, _ = _timed(lambda: solve_chunk(refs, x0))
    warm, _ = _timed(lambda: solve_chunk(refs, x0))
    report["direct"] = {"first_s": round(first, 3), "warm_s": round(warm, 3)}
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch-"))
    try:
        for size in chunk_sizes:
            case = {}
            for label in ("first_s", "warm_s"):
                folder = tmp / f"{size}-{label}"
                t, m = _timed(lambda f=folder, c=size: engine(f, c))
                case[label] = round(t, 3)
            case["n_chunks"] = m.n_chunks
            case["bytes"] = sum(p.stat().st_size for p in (folder / "chunks").iterdir())
            case["resume_noop_s"] = round(_timed(lambda f=folder, c=size: engine(f, c))[0], 3)
            case["load_s"] = round(_timed(lambda f=folder: batch.load_results(f))[0], 3)
            case["overhead"] = round(case["warm_s"] / warm, 3)
            report[f"chunks_of_{size}"] = case
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return report


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=300)
    parser.add_argument("--axes", type=int, default=6)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--chunks", default="300,64,16")
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    report = run(args.batch, args.axes, args.steps, [int(c) for c in args.chunks.split(",")])
    print(json.dumps(report, indent=2))
    if args.out is not None:
        save_json(args.out, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
