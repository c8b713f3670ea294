"""The passes of the time-varying discrete LQT, for one problem or for a batch in lanes.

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

Layouts (the passes' ``layout`` argument, one set of equations for both):

- :data:`ONE`: one problem, ``A (N, n, n)``, ``x (N+1, n)``, ... (no batch axes; ``vmap`` it).
- :data:`LANES`: a batch of L problems with the batch as the *last* axis of every array,
  ``A (N, n, n, L)``, ``x (N+1, n, L)``, ``h_N (n, L)``; an array shared by every problem may
  carry a lane axis of size 1 (it broadcasts). Each small product is a broadcast sum over
  rows and columns with the L lanes contiguous, which XLA:CPU vectorises over the problems;
  under ``vmap`` the batch is the leading axis and each step's products run over axes of
  length n (:mod:`lqtjax.core.ilqt_batch` measures both).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax.core import linalg


class Layout(NamedTuple):
    """The small products of a pass's step in one layout (module docstring).

    Attributes:
        mm: matrix product of the step's matrices.
        mv: matrix times vector.
        T: transpose of a matrix.
        solve: ``M^-1 X`` for a symmetric positive definite ``M (m, m[, L])``,
            ``X (m, k[, L])``.
    """

    mm: Callable
    mv: Callable
    T: Callable
    solve: Callable


def mv(M: Array, v: Array) -> Array:
    """``M (i, j) @ v (j,)`` as a broadcast sum (fuses in a scan body; see ``linalg.mm``)."""
    return jnp.sum(M * v[..., None, :], axis=-1)


def lane_mm(a: Array, b: Array) -> Array:
    """``(..., i, k, L) x (..., k, j, L) -> (..., i, j, L)``, lane by lane (a broadcast sum)."""
    return jnp.sum(a[..., :, :, None, :] * b[..., None, :, :, :], axis=-3)


def lane_mv(M: Array, v: Array) -> Array:
    """``(..., i, j, L) x (..., j, L) -> (..., i, L)``, lane by lane (a broadcast sum)."""
    return jnp.sum(M * v[..., None, :, :], axis=-2)


def lane_T(a: Array) -> Array:
    """The transpose of each lane's matrix: ``(..., i, j, L) -> (..., j, i, L)``."""
    return jnp.swapaxes(a, -2, -3)


def lane_solve(M: Array, X: Array) -> Array:
    """``M^-1 X`` lane by lane, ``M (m, m, L)`` SPD, ``X (m, k, L)``: the unrolled Cholesky
    factorisation of ``linalg.spd_solve`` (:func:`linalg.unrolled_cholesky_solve`) on the
    lanes' ``(L,)`` entries (elementwise, so it fuses); a library solve for m > 8."""
    m = M.shape[0]
    if m > 8:
        out = jnp.linalg.solve(jnp.moveaxis(M, -1, 0), jnp.moveaxis(X, -1, 0))
        return jnp.moveaxis(out, 0, -1)
    return linalg.unrolled_cholesky_solve(M, X)


ONE = Layout(mm=linalg.mm, mv=mv, T=lambda a: a.T, solve=linalg.spd_solve)
LANES = Layout(mm=lane_mm, mv=lane_mv, T=lane_T, solve=lane_solve)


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


def sym(X: Array, layout: Layout = ONE) -> Array:
    """``(X + X') / 2`` of each matrix."""
    return 0.5 * (X + layout.T(X))


def riccati_pass(A: Array, B: Array, W: Array, P: Array, R_N: Array,
                 layout: Layout = ONE) -> TVGains:
    """Reverse Riccati recursion (module docstring of :mod:`lqtjax.core.tv`, (R)).

    Args:
        A: ``(N, n, n)``; B: ``(N, n, m)``.
        W: ``(N, n, n)`` state weights ``D_k' Q_k D_k``.
        P: ``(N, m, m)`` control weights.
        R_N: ``(n, n)`` terminal ``D_N' S_N D_N``.
        layout: :data:`ONE`, or :data:`LANES` (every shape above with a last lane axis).

    Returns:
        :class:`TVGains` (lanes last with :data:`LANES`).
    """
    mm, T = layout.mm, layout.T

    def step(R1, xs):
        A_k, B_k, W_k, P_k = xs
        BR = mm(T(B_k), R1)
        M = sym(P_k + mm(BR, B_k), layout)
        K = -layout.solve(M, mm(BR, A_k))
        Acl = A_k + mm(B_k, K)
        R = sym(W_k + mm(mm(T(K), P_k), K) + mm(mm(T(Acl), R1), Acl), layout)  # Joseph: PSD
        return R, (R1, K, M)

    R_N = jnp.broadcast_to(R_N, A.shape[1:])  # lanes: the carry has each (R_N may be shared)
    R_0, (R_next, K, M) = jax.lax.scan(step, sym(R_N, layout), (A, B, W, P), reverse=True)
    return TVGains(R=jnp.concatenate([R_0[None], R_next]), K=K, M=M)


def affine_pass(A: Array, B: Array, c: Array | None, w: Array, P: Array, u_ref: Array,
                gains: TVGains, h_N: Array, layout: Layout = ONE) -> tuple[Array, Array]:
    """Reverse recursion of the affine term and the feedforward ((h), (k) of :mod:`~.tv`).

    Args:
        A, B, P: as in :func:`riccati_pass`.
        c: ``(N, n)`` affine term of the dynamics, or ``None`` (zero: the same numbers).
        w: ``(N, n)`` linear state cost ``-D_k' Q_k r_k``.
        u_ref: ``(N, m)`` control reference.
        gains: the Riccati pass of this plant.
        h_N: ``(n,)`` terminal ``-D_N' S_N r_N``.
        layout: :data:`ONE`, or :data:`LANES` (every shape above with a last lane axis).

    Returns:
        ``(h (N+1, n), k (N, m))``.
    """
    mv, T = layout.mv, layout.T

    def step(h1, xs):
        A_k, B_k, c_k, w_k, P_k, ur_k, R1, M = xs
        lam_c = h1 if c_k is None else mv(R1, c_k) + h1  # costate at k+1, uncontrolled step
        k_k = -layout.solve(M, (mv(T(B_k), lam_c) - mv(P_k, ur_k))[:, None])[:, 0]
        h = w_k + mv(T(A_k), mv(R1, mv(B_k, k_k)) + lam_c)
        return h, (h1, k_k)

    xs = (A, B, c, w, P, u_ref, gains.R[1:], gains.M)
    h_0, (h_next, k) = jax.lax.scan(step, h_N, xs, reverse=True)
    return jnp.concatenate([h_0[None], h_next]), k


def forward_pass(A: Array, B: Array, c: Array | None, K: Array, k: Array,
                 x0: Array, layout: Layout = ONE) -> tuple[Array, Array]:
    """Closed-loop rollout: ``(x (N+1, n), u (N, m))`` from ``x0 (n,)`` (``c`` ``None``: zero;
    ``layout`` as in :func:`affine_pass`)."""
    mv = layout.mv

    def step(x, xs):
        A_k, B_k, c_k, K_k, k_k = xs
        u = mv(K_k, x) + k_k
        x1 = mv(A_k, x) + mv(B_k, u)
        x1 = x1 if c_k is None else x1 + c_k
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
