"""One call of a batched function with the batch sharded over the local devices."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np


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
