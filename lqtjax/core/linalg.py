"""Linear time-varying recursions as matrices, and the batch-last products that apply them.

The adjoint and forward passes are linear recursions. Their step functions are written as the
paper's equations (an RK4 step of (17) or (19), or the discrete recursion); since a step is linear
in the state and the reference, its Jacobians at zero are exact matrices. They are computed once
per (plant, weights), outside the per-reference work, which leaves the scans one small
matrix-product per step.

Per-reference arrays are kept batch-last, ``(N+1, n, B)``, inside the passes: with the batch as
the contiguous axis, XLA's CPU loops vectorise over references (measured about 10x faster than
batch-first for n = 4 on a 2-core CPU). ``lqt.solve`` converts to the public batch-first layout.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def linear_maps(step, params, arg_sizes, dtype):
    """Matrices of ``step(params_k, *args)`` (linear in ``args``) for every k.

    Args:
        step: ``step(params, *args) -> (d,)``, linear in each of ``args``.
        params: pytree whose leaves carry a leading time axis ``(N, ...)``.
        arg_sizes: sizes of ``args`` (each a vector).
        dtype: dtype of the zero vectors the Jacobians are taken at.

    Returns:
        tuple of ``(N, d, size_i)`` matrices, one per argument.
    """
    zeros = tuple(jnp.zeros((s,), dtype) for s in arg_sizes)
    argnums = tuple(range(1, len(zeros) + 1))

    def maps_k(p):
        return jax.jacfwd(step, argnums=argnums)(p, *zeros)

    return jax.vmap(maps_k)(params)


def bmv(M, v):
    """Time-varying matrix times batch-last vectors: ``(K, i, j) x (K, j, B) -> (K, i, B)``.

    Written as a broadcast product and sum so that XLA fuses it with its producers (slices,
    concatenations) instead of materialising them.
    """
    return jnp.sum(M[..., None] * v[..., None, :, :], axis=-2)


def mm(a, b):
    """Small matrix product ``(..., i, j) x (..., j, k) -> (..., i, k)`` as a broadcast sum.

    Inside ``lax.scan`` bodies XLA's CPU backend fuses these into one loop per step, where a
    ``dot`` is a separate kernel call: 13x faster for the 4x4 RK4 Riccati step (3.9 ms vs
    51.6 ms for 4000 steps), 3x for 12x12 (measured on the 2-core CPU).
    """
    return jnp.sum(a[..., :, :, None] * b[..., None, :, :], axis=-2)


def mv(M, v):
    """Constant matrix times batch-last vectors: ``(i, j) x (..., j, B) -> (..., i, B)``.

    A broadcast product, not a dot, so that XLA fuses it (see :func:`bmv`).
    """
    return jnp.sum(M[:, :, None] * v[..., None, :, :], axis=-2)


def quad(M, v):
    """Quadratic forms ``v' M v`` of batch-last vectors: ``(i, i), (..., i, B) -> (..., B)``."""
    return jnp.sum(v * mv(M, v), axis=-2)


def spd_solve(M, B):
    """Solve ``M X = B`` for a small symmetric positive definite ``M (m, m)``, ``B (m, k)``.

    An unrolled Cholesky factorisation written with elementwise operations, for use inside
    ``lax.scan`` bodies: a library solve there is a separate kernel call per step (a cuSolver
    call on a GPU, about 150 us a step on an H100), this fuses. For ``m > 8`` it falls back to
    ``jnp.linalg.solve``.
    """
    if M.shape[-1] > 8:
        return jnp.linalg.solve(M, B)
    return unrolled_cholesky_solve(M, B)


def unrolled_cholesky_solve(M, B):
    """``M^-1 B`` by the unrolled Cholesky factorisation of :func:`spd_solve`, entry by entry:
    ``M[i, j]`` and ``B[i]`` may carry trailing axes (the lanes of
    :mod:`lqtjax.core.tv_passes`), so ``M (m, m, ...)``, ``B (m, ...)``; ``m`` small."""
    m = M.shape[0]
    L = [[None] * m for _ in range(m)]
    for j in range(m):
        L[j][j] = jnp.sqrt(M[j, j] - sum(L[j][k] ** 2 for k in range(j)))
        for i in range(j + 1, m):
            L[i][j] = (M[i, j] - sum(L[i][k] * L[j][k] for k in range(j))) / L[j][j]
    y = []
    for i in range(m):  # L y = B
        y.append((B[i] - sum(L[i][k] * y[k] for k in range(i))) / L[i][i])
    x = [None] * m
    for i in reversed(range(m)):  # L' x = y
        x[i] = (y[i] - sum(L[k][i] * x[k] for k in range(i + 1, m))) / L[i][i]
    return jnp.stack(x)
