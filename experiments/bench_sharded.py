"""Sharded batch generation over the local devices: throughput, scaling, equality, first chunk.

The path ``lqtjax generate`` takes for a batch above its memory budget: ``lqt.batch.run_chunks``
with every chunk split over the devices by ``lqt.batch.shard_solve``. For each device count d
in ``--devices`` (each at most ``len(jax.local_devices())``) the same references are solved into
a fresh folder with the first d devices, twice: the first run includes compilation, the second
is warm (compiled executables are cached in the process). Reported per d:

- throughput (references per second, warm run) and the scaling efficiency against d = 1
  (``throughput_d / (d * throughput_1)``);
- time to the first output chunk (cold and warm): from the call until the first chunk file
  is published in the output folder;
- the memory floor per device: the bytes one chunk's share must read and write (reference in,
  outputs out), and, where the backend reports it, the device's peak bytes in use;
- equality: the largest difference of every output against the d = 1 run, relative to its
  largest magnitude (bit-for-bit is 0).

Case: B references of p axes (double integrator per axis, q = 1e4, p = 1, x0 at rest), N steps
of dt, ``method`` continuous by default, float32 by default, outputs ``--outputs``. The
references are smooth random sums of sinusoids written chunk by chunk to a memory map under
``--work`` (B = 131,072, N = 4000, 6 axes is 12.6 GB of float32), so they are never whole in
memory; the outputs go to disk chunk by chunk as in ``lqtjax generate``.

Usage (the issue's run on a multi-GPU host; about 40 GB of disk for outputs u only)::

    python experiments/bench_sharded.py --batch 131072 --steps 4000 --axes 6 \\
        --chunk-size 16384 --devices 1,2,4,8 --outputs u --work /tmp/sharded \\
        --out results/bench_sharded.json

On CPU, with forced host devices (a check of the code path, not of scaling)::

    XLA_FLAGS=--xla_force_host_platform_device_count=4 python experiments/bench_sharded.py \\
        --batch 512 --steps 400 --chunk-size 128 --devices 1,2,4
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import threading
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import lqtjax as lqt
from lqtjax import batch
from lqtjax.files.atomic import save_json


def write_references(path: Path, B: int, N: int, p: int, dt: float, dtype, rows: int = 4096,
                     seed: int = 0) -> np.memmap:
    """``(B, N+1, p)`` smooth references in a ``.npy`` memory map, written ``rows`` at a time."""
    ref = np.lib.format.open_memmap(path, mode="w+", dtype=dtype, shape=(B, N + 1, p))
    t = dt * np.arange(N + 1)
    rng = np.random.default_rng(seed)
    for start in range(0, B, rows):
        b = min(rows, B - start)
        w = rng.uniform(0.2, 2.0, (b, 1, p, 3))
        ph = rng.uniform(0, 2 * np.pi, (b, 1, p, 3))
        ref[start:start + b] = np.sin(w * t[None, :, None, None] + ph).sum(-1) / 3
    ref.flush()
    return ref


def plant(p: int, dtype):
    A = np.kron(np.eye(p), np.array([[0.0, 1.0], [0.0, 0.0]]))
    B = np.kron(np.eye(p), np.array([[0.0], [1.0]]))
    D = np.kron(np.eye(p), np.array([[1.0, 0.0]]))
    system = lqt.LinearSystem(*(np.asarray(a, dtype) for a in (A, B, D)))
    weights = lqt.Weights(*(np.asarray(a * np.eye(p), dtype) for a in (1e4, 1.0, 0.0)))
    return system, weights


def first_file_timer(folder: Path):
    """A thread noting when the first chunk file appears under ``folder``; returns (start, box)."""
    box: dict = {}
    stop = threading.Event()

    def watch(t0):
        while not stop.is_set():
            if any(folder.rglob("chunk_*.npz")):  # published (renamed into place) chunks
                box["first"] = time.perf_counter() - t0
                return
            time.sleep(0.005)

    t0 = time.perf_counter()
    th = threading.Thread(target=watch, args=(t0,), daemon=True)
    th.start()
    return t0, box, stop, th


def peak_bytes(devices) -> int | None:
    peaks = []
    for d in devices:
        stats = d.memory_stats() if hasattr(d, "memory_stats") else None
        if not stats or "peak_bytes_in_use" not in stats:
            return None
        peaks.append(int(stats["peak_bytes_in_use"]))
    return max(peaks)


def run_once(refs, folder: Path, devices, args, system, weights):
    shutil.rmtree(folder, ignore_errors=True)
    outputs = tuple(args.outputs.split(","))

    def solve_chunk(r):
        sol = lqt.solve(system, weights, r, args.dt, method=args.method, outputs=outputs)
        return {name: getattr(sol, name) for name in outputs}

    t0, box, stop, th = first_file_timer(folder)
    batch.run_chunks(solve_chunk, refs, folder, chunk_size=args.chunk_size,
                     metadata={"bench": "sharded", "devices": len(devices)}, progress=False,
                     shard=True, resume=False, devices=devices)
    wall = time.perf_counter() - t0
    stop.set()
    th.join()
    return wall, box.get("first")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--batch", type=int, default=512)
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--axes", type=int, default=6)
    ap.add_argument("--dt", type=float, default=1e-3)
    ap.add_argument("--chunk-size", type=int, default=128)
    ap.add_argument("--devices", default="1,2,4,8")
    ap.add_argument("--method", default="continuous", choices=("continuous", "discrete"))
    ap.add_argument("--dtype", default="float32", choices=("float32", "float64"))
    ap.add_argument("--outputs", default="u", help="comma-separated Solution fields to write")
    ap.add_argument("--work", default="/tmp/lqtjax-bench-sharded")
    ap.add_argument("--out", default="results/bench_sharded.json")
    args = ap.parse_args(argv)
    if args.dtype == "float64":
        jax.config.update("jax_enable_x64", True)
    dtype = np.dtype(args.dtype)
    local = jax.local_devices()
    counts = [d for d in (int(v) for v in args.devices.split(",")) if d <= len(local)]
    if not counts or counts[0] != 1:
        counts = [1] + [d for d in counts if d != 1]
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    refs = write_references(work / "references.npy", args.batch, args.steps, args.axes, args.dt,
                            dtype)
    system, weights = plant(args.axes, dtype)
    n, m, p = 2 * args.axes, args.axes, args.axes
    out_per_step = {"u": m, "x": n, "y": p, "h": n}
    bytes_ref = (args.steps + 1) * (p + sum(out_per_step.get(o, 0)
                                            for o in args.outputs.split(","))) * dtype.itemsize
    rows, base = [], None
    for d in counts:
        devices = local[:d]
        folder = work / f"out-{d}"
        cold, first_cold = run_once(refs, folder, devices, args, system, weights)
        warm, first_warm = run_once(refs, folder, devices, args, system, weights)
        res = batch.load_results(folder)
        if base is None:
            base = {k: np.asarray(v) for k, v in res.items()}
        diff = max(float(np.abs(np.asarray(res[k]) - base[k]).max()
                         / max(np.abs(base[k]).max(), 1e-300)) for k in base)
        share = -(-args.chunk_size // d)
        rows.append({"devices": d, "cold_s": cold, "warm_s": warm,
                     "throughput_refs_per_s": args.batch / warm,
                     "first_chunk_cold_s": first_cold, "first_chunk_warm_s": first_warm,
                     "floor_bytes_per_device_per_chunk": share * bytes_ref,
                     "peak_device_bytes": peak_bytes(devices),
                     "max_rel_diff_vs_1": diff})
        shutil.rmtree(folder, ignore_errors=True)
    t1 = rows[0]["throughput_refs_per_s"]
    for r in rows:
        r["scaling_efficiency"] = r["throughput_refs_per_s"] / (r["devices"] * t1)
    print(f"{'devices':>7} {'warm s':>8} {'refs/s':>10} {'eff':>5} {'1st chunk s':>11} "
          f"{'floor/dev MB':>12} {'peak MB':>8} {'max diff':>9}")
    for r in rows:
        peak = "-" if r["peak_device_bytes"] is None else f"{r['peak_device_bytes'] / 1e6:.0f}"
        print(f"{r['devices']:>7} {r['warm_s']:>8.2f} {r['throughput_refs_per_s']:>10.1f} "
              f"{r['scaling_efficiency']:>5.2f} {r['first_chunk_warm_s'] or float('nan'):>11.2f} "
              f"{r['floor_bytes_per_device_per_chunk'] / 1e6:>12.1f} {peak:>8} "
              f"{r['max_rel_diff_vs_1']:>9.1e}")
    report = {"config": vars(args), "backend": jax.default_backend(),
              "device_kind": local[0].device_kind, "local_devices": len(local),
              "jax": jax.__version__, "lqtjax": lqt.__version__, "rows": rows}
    save_json(Path(args.out), report)
    print(json.dumps({"wrote": args.out}))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
