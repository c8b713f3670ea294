"""Exact zero-order-hold discretisation of (10) for sampled controllers."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from lqtjax.core.numerics import expm_balanced


def zoh(A: Array, B: Array, dt: float) -> tuple[Array, Array]:
    """Zero-order-hold equivalent of ``x' = A x + B u`` with ``u`` held over each step of ``dt``.

    ``x_{k+1} = Ad x_k + Bd u_k`` with ``Ad = exp(A dt)`` and ``Bd = int_0^dt exp(A s) ds B``,
    both read off one matrix exponential of the block matrix ``[[A, B], [0, 0]] dt``.

    Args:
        A: ``(n, n)``.
        B: ``(n, m)``.
        dt: sample period [s].

    Returns:
        ``(Ad (n, n), Bd (n, m))``.
    """
    n, m = B.shape
    block = jnp.zeros((n + m, n + m), A.dtype).at[:n, :n].set(A).at[:n, n:].set(B)
    E = expm_balanced(block * dt)
    return E[:n, :n], E[:n, n:]
