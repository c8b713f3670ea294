"""How a batch is cut into chunks: the chunk size from a memory budget."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np


class ChunkPlan(NamedTuple):
    """How a batch is cut: ``n_chunks`` chunks of ``chunk_size`` references (the last padded)."""

    chunk_size: int
    n_chunks: int


def positive_int(value, what: str) -> int:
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
    batch = positive_int(batch, "batch")
    per_ref = positive_int(bytes_per_reference, "bytes_per_reference")
    n_devices = positive_int(n_devices, "n_devices")
    if isinstance(fixed_bytes, bool) or not isinstance(fixed_bytes, int | np.integer) \
            or fixed_bytes < 0:
        raise ValueError(f"fixed_bytes must be an integer >= 0, got {fixed_bytes!r}")
    budget = float(memory_budget)
    if not budget > 0:
        raise ValueError(f"memory_budget must be a positive number of bytes, got {memory_budget!r}")
    cap = -(-batch // n_devices) * n_devices
    if max_chunk_size is not None:
        limit = positive_int(max_chunk_size, "max_chunk_size") // n_devices * n_devices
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
        positive_int(value, what)
    if method not in ("continuous", "discrete"):
        raise ValueError(f"method must be 'continuous' or 'discrete', got {method!r}")
    per_step = (80 if method == "continuous" else 40) * n * n
    fixed = 1.5 * samples * per_step * itemsize
    per_reference = 1.5 * samples * (4 * (2 * n + m + p) * itemsize + 2 * p * 8)
    return math.ceil(fixed), math.ceil(per_reference)
