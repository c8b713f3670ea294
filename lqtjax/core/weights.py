"""Weights of the performance index (12): Q on the tracking error, P on the control, S terminal."""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core.dtypes import check_dtype


class Weights(NamedTuple):
    """Weights of J = 1/2 e(t_f)' S e(t_f) + 1/2 int (e' Q e + u' P u) dt, eq. (12).

    Each field is a scalar (a multiple of the identity), a vector (a diagonal) or a full matrix.

    Attributes:
        Q: ``()``, ``(p,)`` or ``(p, p)``; symmetric positive semidefinite, on the error e = r - y.
        P: ``()``, ``(m,)`` or ``(m, m)``; symmetric positive definite, on the control u.
        S: ``()``, ``(p,)``, ``(p, p)`` or ``None`` (zero); symmetric positive semidefinite, on
            the terminal error e(t_f).
    """

    Q: ArrayLike
    P: ArrayLike
    S: ArrayLike | None = None


def weight_matrix(w: ArrayLike | None, size: int, name: str, dtype, xp=jnp) -> Array:
    """Expand a scalar / diagonal / full weight to a ``(size, size)`` matrix of ``dtype``.

    ``xp``: ``jax.numpy`` (default, traceable) or ``numpy`` (on the host, for concrete weights:
    no device work; the same values).

    Raises:
        ValueError: if ``w`` has any other shape; the message names ``name``.
        TypeError: if ``w`` is not real numeric data (bool, string, object, complex,
            float16/bfloat16), see :func:`lqtjax.core.dtypes.check_dtype`.
    """
    if w is None:
        return xp.zeros((size, size), dtype)
    check_dtype(f"weights.{name}", w)
    w = xp.asarray(w, dtype)
    if w.ndim == 0:
        return w * xp.eye(size, dtype=dtype)
    if w.shape == (size,):
        return xp.diag(w)
    if w.shape == (size, size):
        return w
    raise ValueError(
        f"weights.{name} must be a scalar, a ({size},) diagonal or a ({size}, {size}) matrix, "
        f"got shape {w.shape}"
    )


def as_matrices(weights: Weights, n_outputs: int, n_inputs: int, dtype, xp=jnp) -> Weights:
    """Return ``Weights`` whose fields are full matrices: Q, S ``(p, p)`` and P ``(m, m)``.

    ``xp``: as in :func:`weight_matrix`.
    """
    if not isinstance(weights, Weights):
        hint = (" (a tuple: use lqtjax.Weights(*weights))" if isinstance(weights, tuple) else
                "; build one with lqtjax.Weights(Q, P, S)")
        raise TypeError(f"weights must be an lqtjax.Weights, got {type(weights).__name__}{hint}")
    return Weights(
        Q=weight_matrix(weights.Q, n_outputs, "Q", dtype, xp),
        P=weight_matrix(weights.P, n_inputs, "P", dtype, xp),
        S=weight_matrix(weights.S, n_outputs, "S", dtype, xp),
    )
