"""The passes of the time-varying discrete LQT for one problem (no batch axes).

The problem, its recursions and their derivation are in :mod:`lqtjax.core.tv`; here each pass
is one ``lax.scan`` with a small step, written as its equation:

- :func:`riccati_pass`: reverse scan of the Riccati recursion in Joseph form, ``R_k``, the
  feedback gain ``K_k`` and ``M_k = P_k + B_k' R_{k+1} B_k``; per plant, shared by every
  reference of that plant.
- :func:`affine_pass`: reverse scan of the affine (adjoint) term ``h_k`` and the feedforward
  ``k_k``; per reference (it carries ``r``, ``c`` and ``u_ref``).
- :func:`forward_pass`: the closed-loop rollout ``u_k = K_k x_k + k_k``,
  ``x_{k+1} = A_k x_k + B_k u_k + c_k``.
- :func:`cost`: ``J`` evaluated along the rollout (a sum of nonnegative terms).

Every array carries its time axis first; the step matrices are small (n, m, p of a few), so the
products are broadcast sums (:func:`lqtjax.core.linalg.mm`, :func:`mv`) that XLA fuses into the
scan body, where a ``dot`` is a kernel call per product: the three passes of n = 4, m = 2,
N = 60 on the 2-core CPU, float64, ran 0.27 -> 0.12 ms for one plant and 21.6 -> 18.3 ms for
256 plants under ``vmap`` (medians of 15, interleaved; same results to 5e-14). The solves with
``M_k`` are :func:`lqtjax.core.linalg.spd_solve`, an unrolled Cholesky factorisation that fuses
into the scan body (a library Cholesky there is one kernel call per step: about 150 us on an
H100, by ``spd_solve``'s docstring).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax.core.linalg import mm, spd_solve


class TVGains(NamedTuple):
    """The backward Riccati pass of one plant.

    Attributes:
        R: ``(N+1, n, n)`` Riccati matrices ``R_0 .. R_N`` (``V_k(x) = 1/2 x'R_k x + h_k'x``).
        K: ``(N, m, n)`` feedback gains of ``u_k = K_k x_k + k_k``.
        M: ``(N, m, m)`` ``M_k = P_k + B_k' R_{k+1} B_k`` (symmetrised), SPD when P_k is.
    """

    R: Array
    K: Array
    M: Array


def mv(M: Array, v: Array) -> Array:
    """``M (i, j) @ v (j,)`` as a broadcast sum (fuses in a scan body; see ``linalg.mm``)."""
    return jnp.sum(M * v[..., None, :], axis=-1)


def sym(X: Array) -> Array:
    """``(X + X') / 2`` over the last two axes."""
    return 0.5 * (X + jnp.swapaxes(X, -1, -2))


def riccati_pass(A: Array, B: Array, W: Array, P: Array, R_N: Array) -> TVGains:
    """Reverse Riccati recursion (module docstring of :mod:`lqtjax.core.tv`, (R)).

    Args:
        A: ``(N, n, n)``; B: ``(N, n, m)``.
        W: ``(N, n, n)`` state weights ``D_k' Q_k D_k``.
        P: ``(N, m, m)`` control weights.
        R_N: ``(n, n)`` terminal ``D_N' S_N D_N``.

    Returns:
        :class:`TVGains`.
    """

    def step(R1, xs):
        A_k, B_k, W_k, P_k = xs
        BR = mm(B_k.T, R1)
        M = sym(P_k + mm(BR, B_k))
        K = -spd_solve(M, mm(BR, A_k))
        Acl = A_k + mm(B_k, K)
        R = sym(W_k + mm(mm(K.T, P_k), K) + mm(mm(Acl.T, R1), Acl))  # Joseph form: PSD
        return R, (R1, K, M)

    R_0, (R_next, K, M) = jax.lax.scan(step, sym(R_N), (A, B, W, P), reverse=True)
    return TVGains(R=jnp.concatenate([R_0[None], R_next]), K=K, M=M)


def affine_pass(A: Array, B: Array, c: Array, w: Array, P: Array, u_ref: Array,
                gains: TVGains, h_N: Array) -> tuple[Array, Array]:
    """Reverse recursion of the affine term and the feedforward ((h), (k) of :mod:`~.tv`).

    Args:
        A, B, P: as in :func:`riccati_pass`.
        c: ``(N, n)`` affine term of the dynamics.
        w: ``(N, n)`` linear state cost ``-D_k' Q_k r_k``.
        u_ref: ``(N, m)`` control reference.
        gains: the Riccati pass of this plant.
        h_N: ``(n,)`` terminal ``-D_N' S_N r_N``.

    Returns:
        ``(h (N+1, n), k (N, m))``.
    """

    def step(h1, xs):
        A_k, B_k, c_k, w_k, P_k, ur_k, R1, M = xs
        lam_c = mv(R1, c_k) + h1  # costate at k+1 of the uncontrolled step
        k_k = -spd_solve(M, (mv(B_k.T, lam_c) - mv(P_k, ur_k))[:, None])[:, 0]
        h = w_k + mv(A_k.T, mv(R1, mv(B_k, k_k)) + lam_c)
        return h, (h1, k_k)

    xs = (A, B, c, w, P, u_ref, gains.R[1:], gains.M)
    h_0, (h_next, k) = jax.lax.scan(step, h_N, xs, reverse=True)
    return jnp.concatenate([h_0[None], h_next]), k


def forward_pass(A: Array, B: Array, c: Array, K: Array, k: Array,
                 x0: Array) -> tuple[Array, Array]:
    """Closed-loop rollout: ``(x (N+1, n), u (N, m))`` from ``x0 (n,)``."""

    def step(x, xs):
        A_k, B_k, c_k, K_k, k_k = xs
        u = mv(K_k, x) + k_k
        x1 = mv(A_k, x) + mv(B_k, u) + c_k
        return x1, (x1, u)

    _, (x_next, u) = jax.lax.scan(step, x0, (A, B, c, K, k))
    return jnp.concatenate([x0[None], x_next]), u


def cost(D: Array, Q: Array, P: Array, S_N: Array, r: Array, u_ref: Array, x: Array,
         u: Array) -> Array:
    """``J = 1/2 sum_{k<N} (e_k'Q_k e_k + v_k'P_k v_k) + 1/2 e_N'S_N e_N``, ``()``.

    ``e_k = D_k x_k - r_k``, ``v_k = u_k - u_ref_k``; ``D (N+1, p, n)``, ``Q (N, p, p)``,
    ``P (N, m, m)``, ``S_N (p, p)``, ``r (N+1, p)``, ``u_ref``, ``u (N, m)``, ``x (N+1, n)``.
    """
    e = jnp.einsum("kpn,kn->kp", D, x) - r
    v = u - u_ref
    running = (jnp.einsum("ki,kij,kj->", e[:-1], Q, e[:-1])
               + jnp.einsum("ki,kij,kj->", v, P, v))
    return 0.5 * (running + e[-1] @ S_N @ e[-1])
