"""The plant as the solver sees it: ``x' = A x + B u``, ``y = D x`` (paper eqs. (10)-(11)).

The constructors of the paper's plants live in :mod:`lqtjax.plants.systems`; the solver never
needs to know which plant it is.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike


class LinearSystem(NamedTuple):
    """A linear plant ``x' = A x + B u``, ``y = D x`` (eqs. (10)-(11)).

    Attributes:
        A: ``(n, n)`` state matrix.
        B: ``(n, m)`` input matrix.
        D: ``(p, n)`` output matrix (the paper's name; often called C).
    """

    A: Array
    B: Array
    D: Array

    @property
    def n_states(self) -> int:
        return self.A.shape[-1]

    @property
    def n_inputs(self) -> int:
        return self.B.shape[-1]

    @property
    def n_outputs(self) -> int:
        return self.D.shape[-2]


def rest_state(system: LinearSystem, y0: ArrayLike) -> Array:
    """The minimum-norm state whose output is ``y0``: ``x0 = pinv(D) y0``.

    For the double integrator this is "at position ``y0``, at rest", a natural ``x0`` for a
    reference that starts at ``y0``.

    Args:
        system: the plant.
        y0: ``(..., p)`` output values.

    Returns:
        ``(..., n)`` states.
    """
    y0 = jnp.asarray(y0)
    p = system.n_outputs
    if y0.shape[-1:] != (p,):
        raise ValueError(
            f"y0 must have last axis of size {p} (the system has {p} outputs), got shape {y0.shape}"
        )
    return jnp.einsum("np,...p->...n", jnp.linalg.pinv(system.D), y0)
