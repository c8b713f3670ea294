"""The forward pass: the optimal trajectory (19), per reference.

``x_{k+1} = Phi_k x_k + fwd_h_k h_{k+1} + fwd_r_k [r_k; r_{k+1}]`` with the step matrices of
:mod:`lqtjax.core.step_maps`; the control (13) then follows from the scheme's gains.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from lqtjax.core.linalg import bmv


def forward_pass(strategy, maps, h: Array, reference: Array, x0: Array) -> Array:
    """Run (19) forward for a batch of references (batch-last).

    Args:
        strategy: a strategy of :mod:`lqtjax.core.strategies`.
        maps: ``StepMaps`` with ``K = N``.
        h: ``(N+1, n, B)`` adjoints.
        reference: ``(N+1, p, B)``.
        x0: ``(n, B)`` initial states.

    Returns:
        ``(N+1, n, B)`` states.
    """
    rr = jnp.concatenate([reference[:-1], reference[1:]], axis=1)
    d = bmv(maps.fwd_h, h[1:]) + bmv(maps.fwd_r, rr)
    return strategy.forward(maps.Phi, d, x0)
