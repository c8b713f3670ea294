"""The memory plan of ``lqtjax generate``: the bytes one solve needs, the budget, the chunks."""

from __future__ import annotations

import argparse
import math
import os

GiB = 2**30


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
