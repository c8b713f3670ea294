"""Strategies: how the recursions run. Independent of the scheme (any scheme, any strategy).

Three recursions make a solve, all in the form a scheme's :class:`lqtjax.schemes.Element` gives:

- the Riccati recursion ``R_k = J + A' R_{k+1} (I + C R_{k+1})^-1 A`` backward from ``R_N``
  (shared by the batch);
- the adjoint ``h_k = Phi_k h_{k+1} + c_k`` backward from ``h_N`` (per reference);
- the trajectory ``x_{k+1} = Phi_k x_k + d_k`` forward from ``x_0`` (per reference).

:class:`Sequential` runs them as ``lax.scan`` (N dependent steps: the least work, best on a CPU).
:class:`Parallel` runs them as ``lax.associative_scan`` (O(log N) depth: best on a GPU): the
Riccati recursion by composing elements (Särkkä & García-Fernández, "Temporal parallelization of
dynamic programming and linear quadratic control", IEEE TAC 2023), the affine recursions by
composing affine maps, whose matrix products are shared by the batch. Both return the same
arrays (tested against each other). Per-reference arrays are batch-last, ``(N+1, n, B)``.

Adding a strategy means adding one class here with the three methods.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax._affine import mm, spd_solve

STRATEGIES = ("sequential", "parallel", "auto")


def _sym(X):
    return 0.5 * (X + jnp.swapaxes(X, -1, -2))


def riccati_step(element, R_next: Array) -> Array:
    """``R_k = J + A' R (I + C R)^-1 A`` with ``C = Lc Lc'``, written with one SPD solve.

    ``(I + C R)^-1 = I - Lc (I + Lc' R Lc)^-1 Lc' R``: the solve is of a symmetric matrix
    ``>= I`` (an unrolled Cholesky that fuses inside a scan, see ``lqtjax._affine.spd_solve``).
    """
    A, Lc, J = element.A, element.Lc, element.J
    RL = mm(R_next, Lc)
    S = jnp.eye(Lc.shape[1], dtype=Lc.dtype) + mm(Lc.T, RL)
    RA = mm(R_next, A)
    T = spd_solve(S, mm(RL.T, A))  # (q, n)
    return _sym(J + mm(A.T, RA - mm(RL, T)))


class Sequential:
    """``lax.scan`` over time: N dependent steps, O(N) work."""

    name = "sequential"

    def riccati(self, element, R_final: Array, n_steps: int) -> Array:
        """``(N+1, n, n)`` R_k backward from ``R_final``."""
        def step(R_next, _):
            R = riccati_step(element, R_next)
            return R, R

        _, R_head = jax.lax.scan(step, R_final, None, length=n_steps, reverse=True)
        return jnp.concatenate([R_head, R_final[None]], axis=0)

    def backward(self, Phi: Array, c: Array, h_final: Array) -> Array:
        """``h_k = Phi[k] h_{k+1} + c[k]``: ``Phi (N, n, n)``, ``c (N, n, B)``, ``h_N (n, B)``."""
        def step(h_next, xs):
            P, ck = xs
            h = mm(P, h_next) + ck
            return h, h

        _, h_head = jax.lax.scan(step, h_final, (Phi, c), reverse=True)
        return jnp.concatenate([h_head, h_final[None]], axis=0)

    def forward(self, Phi: Array, d: Array, x0: Array) -> Array:
        """``x_{k+1} = Phi[k] x_k + d[k]``: ``Phi (N, n, n)``, ``d (N, n, B)``, ``x0 (n, B)``."""
        def step(x, xs):
            P, dk = xs
            x_next = mm(P, x) + dk
            return x_next, x_next

        _, x_tail = jax.lax.scan(step, x0, (Phi, d))
        return jnp.concatenate([x0[None], x_tail], axis=0)


def _combine_elements(e_i, e_j):
    """Element of steps i then j (i earlier): Särkkä & García-Fernández, Lemma (A, C, J part)."""
    A_i, C_i, J_i = e_i
    A_j, C_j, J_j = e_j
    n = A_i.shape[-1]
    W = jnp.eye(n, dtype=A_i.dtype) + C_i @ J_j
    K = jnp.linalg.solve(W, jnp.concatenate([A_i, C_i @ jnp.swapaxes(A_j, -1, -2)], axis=-1))
    WA, WCA = K[..., :n], K[..., n:]
    A_ij = A_j @ WA
    C_ij = _sym(A_j @ WCA + C_j)
    J_ij = _sym(jnp.swapaxes(A_i, -1, -2) @ J_j @ WA + J_i)
    return A_ij, C_ij, J_ij


class Parallel:
    """``lax.associative_scan`` over time: O(log N) depth, O(N log N) work at most."""

    name = "parallel"

    def riccati(self, element, R_final: Array, n_steps: int) -> Array:
        n = R_final.shape[0]
        C = element.Lc @ element.Lc.T
        A = jnp.broadcast_to(element.A, (n_steps, n, n))
        Cs = jnp.broadcast_to(C, (n_steps, n, n))
        Js = jnp.broadcast_to(element.J, (n_steps, n, n))
        zero = jnp.zeros((1, n, n), R_final.dtype)
        elems = (jnp.concatenate([A, zero]), jnp.concatenate([Cs, zero]),
                 jnp.concatenate([Js, R_final[None]]))

        def combine(later, earlier):  # reverse scan: fn(later suffix, earlier element)
            return _combine_elements(earlier, later)

        _, _, R = jax.lax.associative_scan(combine, elems, reverse=True)
        return R

    def backward(self, Phi: Array, c: Array, h_final: Array) -> Array:
        n = Phi.shape[-1]
        Ph = jnp.concatenate([Phi, jnp.zeros((1, n, n), Phi.dtype)])
        cs = jnp.concatenate([c, h_final[None]])

        def combine(e2, e1):  # reverse scan: fn(later e2, earlier e1); h = P1 (P2 h + c2) + c1
            P1, c1 = e1
            P2, c2 = e2
            return P1 @ P2, P1 @ c2 + c1

        _, h = jax.lax.associative_scan(combine, (Ph, cs), reverse=True)
        return h

    def forward(self, Phi: Array, d: Array, x0: Array) -> Array:
        n = Phi.shape[-1]
        Ph = jnp.concatenate([jnp.zeros((1, n, n), Phi.dtype), Phi])
        ds = jnp.concatenate([x0[None], d])

        def combine(e1, e2):  # e1 earlier, e2 later: x = P2 (P1 x + d1) + d2
            P1, d1 = e1
            P2, d2 = e2
            return P2 @ P1, P2 @ d1 + d2

        _, x = jax.lax.associative_scan(combine, (Ph, ds))
        return x


def choose(strategy: str):
    """The strategy object for ``strategy`` (``"auto"``: parallel on GPU/TPU, else sequential).

    The crossover was measured with ``experiments/bench_solve.py`` (README, "Strategies").
    """
    if strategy == "auto":
        strategy = "sequential" if jax.default_backend() == "cpu" else "parallel"
    return {"sequential": Sequential(), "parallel": Parallel()}[strategy]
