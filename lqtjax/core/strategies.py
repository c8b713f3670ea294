"""Strategies: how the recursions run. Independent of the scheme (any scheme, any strategy).

Three recursions make a solve, all in the form a scheme's :class:`lqtjax.core.schemes.Element`
gives:

- the Riccati recursion ``R_k = J + A' R_{k+1} (I + C R_{k+1})^-1 A`` backward from ``R_N``
  (shared by the batch);
- the adjoint ``h_k = Phi_k h_{k+1} + c_k`` backward from ``h_N`` (per reference);
- the trajectory ``x_{k+1} = Phi_k x_k + d_k`` forward from ``x_0`` (per reference).

:class:`Sequential` runs them as ``lax.scan`` (N dependent steps: the least work, best on a CPU);
its ``sweeps = True`` makes ``lqtjax.core.solve.solve_core`` run the per-reference half as the
two sweeps of :mod:`lqtjax.core.sweep` (the control, outputs, cost and checks inside the passes).
:class:`Blocked` is the two-level form: blocks of ``L ~ sqrt(N)`` steps are composed by scans that
run all ``K = N / L`` blocks side by side, a short scan of ``K`` steps links the blocks, and a
last side-by-side scan fills every block in (``O(sqrt N)`` depth, about twice the work of
sequential; one traced scan body per level, so it compiles like sequential).
:class:`Parallel` runs them in O(log N) depth (best on a GPU): the Riccati recursion by
composing elements (Särkkä & García-Fernández, "Temporal parallelization of dynamic programming
and linear quadratic control", IEEE TAC 2023), as powers of the one constant element by repeated
squaring in a ``lax.scan`` over ``log2 N`` levels (one traced body: its compile does not grow
with N); the affine recursions as ``lax.associative_scan`` of affine maps, whose matrix products
are shared by the batch. Both return the same
arrays (tested against each other). Per-reference arrays are batch-last, ``(N+1, n, B)``.

:class:`lqtjax.core.fused.Fused` (``"fused"``) runs the two per-reference passes as Pallas
kernels (one kernel per pass on a GPU; interpreted, slowly, elsewhere) and the Riccati pass as
:class:`Sequential`; it is imported on first use.

Adding a strategy means adding one class here with the three methods. A strategy whose
``backward``/``forward`` accept a ``Phi`` of shape ``(1, n, n)`` (constant in time) says so with
``constant_phi = True``; the others get it broadcast to ``(N, n, n)``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax import Array

from lqtjax.core.linalg import mm, spd_solve

STRATEGIES = ("sequential", "parallel", "blocked", "fused", "auto")


def _sym(X):
    return 0.5 * (X + jnp.swapaxes(X, -1, -2))


def riccati_step(element, R_next: Array) -> Array:
    """``R_k = J + A' R (I + C R)^-1 A`` with ``C = Lc Lc'``, in Joseph form with one SPD solve.

    With the gain ``K = (I + Lc' R Lc)^-1 Lc' R`` (the solve is of a symmetric matrix ``>= I``:
    an unrolled Cholesky that fuses inside a scan, see ``lqtjax.core.linalg.spd_solve``),
    ``R (I + C R)^-1 = (I - Lc K)' R (I - Lc K) + K' K``: a sum of PSD terms, so rounding cannot
    make R indefinite. The shorter ``R - R Lc K`` cancels where R is huge along some directions
    (a stiff terminal weight on an unstable plant): it lost definiteness and overflowed within
    30 steps on a draw of the fuzz suite (Q = 0, S = 2.7e6, open-loop rate 6/s).
    """
    A, Lc, J = element.A, element.Lc, element.J
    n = A.shape[0]
    RL = mm(R_next, Lc)
    S = jnp.eye(Lc.shape[1], dtype=Lc.dtype) + mm(Lc.T, RL)
    K = spd_solve(S, RL.T)  # (q, n)
    M = mm(jnp.eye(n, dtype=A.dtype) - mm(Lc, K), A)  # (I - Lc K) A
    KA = mm(K, A)
    return _sym(J + mm(M.T, mm(R_next, M)) + mm(KA.T, KA))


class Sequential:
    """``lax.scan`` over time: N dependent steps, O(N) work.

    ``unroll``: the unroll factor of the per-reference scans (``backward``, ``forward``);
    ``experiments/bench_plan.py --unroll`` measures it.
    """

    name = "sequential"
    unroll = 1
    sweeps = True  # solve_core runs the per-reference half as lqtjax.core.sweep's two sweeps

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

        _, h_head = jax.lax.scan(step, h_final, (Phi, c), reverse=True, unroll=self.unroll)
        return jnp.concatenate([h_head, h_final[None]], axis=0)

    def forward(self, Phi: Array, d: Array, x0: Array) -> Array:
        """``x_{k+1} = Phi[k] x_k + d[k]``: ``Phi (N, n, n)``, ``d (N, n, B)``, ``x0 (n, B)``."""
        def step(x, xs):
            P, dk = xs
            x_next = mm(P, x) + dk
            return x_next, x_next

        _, x_tail = jax.lax.scan(step, x0, (Phi, d), unroll=self.unroll)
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
    """O(log N) depth: the Riccati pass by repeated squaring (``N/2 log2 N`` element
    applications), the affine passes by ``lax.associative_scan`` (O(N) work)."""

    name = "parallel"

    def riccati(self, element, R_final: Array, n_steps: int) -> Array:
        """``(N+1, n, n)`` R_k backward from ``R_final``, in ``L = bit_length(N)`` levels.

        The element is the same at every step, so R after ``m`` steps back from ``R_N`` is its
        power ``E^m`` applied to ``R_N``; the powers ``E^(2^j)`` come from repeated squaring
        (one ``lax.scan``). Level j, from the largest power down, knows R at the multiples of
        ``2^(j+1)`` and applies ``E^(2^j)`` to them, which gives the odd multiples of ``2^j``
        (the down-sweep of a tree scan). The large powers are so applied to ``R_N`` and the
        values near it, the small ones outermost: applying a large power to a value already
        rounded amplifies that rounding on an unstable plant (an earlier order lost 40x in u
        on the fuzz suite's stiff-terminal draw). Each level gathers and scatters a fixed
        ``2^(L-1)`` values (about ``N/2 log2 N`` applications in all; out-of-range ones are
        dropped), so the levels are one ``lax.scan`` body and the compile does not grow with
        N: ``lax.associative_scan`` unrolled ``2 log2 N`` levels of the combine and its LU
        solves (4.4 s of backend compile at N = 4000 on the 2-core CPU, twice per solve with
        the finite-horizon fallback of ``riccati_pass``).
        """
        n = R_final.shape[0]
        levels = max(1, n_steps.bit_length())  # 2^L > N: the buffer holds m = 0..2^L - 1
        size = 2 ** levels
        C = element.Lc @ element.Lc.T

        def square(E, _):
            return _combine_elements(E, E), E

        _, powers = jax.lax.scan(square, (element.A, C, element.J), None, length=levels)
        apply = jax.vmap(_apply_element, in_axes=(None, 0))
        i = jnp.arange(size // 2)

        def level(buf, xs):  # buf[m]: R after m steps back; known at the multiples of 2 s
            E, s = xs
            src = i * (2 * s)
            Y = apply(E, jnp.take(buf, src, axis=0, mode="clip"))
            return buf.at[src + s].set(Y, mode="drop"), None

        buf = jnp.broadcast_to(R_final, (size, n, n))
        buf, _ = jax.lax.scan(level, buf, (powers, 2 ** jnp.arange(levels)), reverse=True)
        return buf[n_steps::-1]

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


def block_shape(n_steps: int) -> tuple[int, int]:
    """``(L, K)``: block length ``ceil(sqrt(N))`` and block count ``ceil(N / L)`` (``K L >= N``)."""
    L = max(1, math.isqrt(max(n_steps - 1, 0)) + 1)
    return L, -(-n_steps // L)


def _to_blocks(a, K: int, L: int):
    """``(K L, ...) -> (L, K, ...)``: step l of every block side by side."""
    return jnp.swapaxes(a.reshape((K, L, *a.shape[1:])), 0, 1)


def _from_blocks(a):
    """``(L, K, ...) -> (K L, ...)``."""
    a = jnp.swapaxes(a, 0, 1)
    return a.reshape((-1, *a.shape[2:]))


def _pad_steps(Phi, v, total: int):
    """Append identity maps and zero offsets up to ``total`` steps (they leave the value as is)."""
    pad = total - Phi.shape[0]
    if pad == 0:
        return Phi, v
    n = Phi.shape[-1]
    eye = jnp.broadcast_to(jnp.eye(n, dtype=Phi.dtype), (pad, n, n))
    return (jnp.concatenate([Phi, eye]),
            jnp.concatenate([v, jnp.zeros((pad, *v.shape[1:]), v.dtype)]))


def _apply_element(e, R):
    """``J + A' R (I + C R)^-1 A``: the element ``e = (A, C, J)`` applied to a value ``R``."""
    zero = jnp.zeros_like(R)
    return _combine_elements(e, (zero, zero, R))[2]


class Blocked:
    """Two-level scans: ``O(sqrt N)`` sequential depth, blocks side by side (module docstring)."""

    name = "blocked"

    def riccati(self, element, R_final: Array, n_steps: int) -> Array:
        # the element is the same at every step, so every full block composes to the same
        # element E_L; the first block is extended backward past k = 0 to a full one (the
        # extra values are computed and dropped: the recursion stays bounded there)
        L, K = block_shape(n_steps)
        n = R_final.shape[0]
        C = element.Lc @ element.Lc.T
        step = (element.A, C, element.J)
        eye = jnp.eye(n, dtype=R_final.dtype)
        zero = jnp.zeros((n, n), R_final.dtype)

        def compose(E, _):  # E: the element of the later steps; prepend one step
            return _combine_elements(step, E), None

        E_L, _ = jax.lax.scan(compose, (eye, zero, zero), None, length=L)

        def link(R_next, _):  # block ends, backward: R at the start of each block
            R = _apply_element(E_L, R_next)
            return R, R_next

        _, ends = jax.lax.scan(link, R_final, None, length=K, reverse=True)  # (K, n, n)
        fill_step = jax.vmap(riccati_step, in_axes=(None, 0))

        def fill(R_next, _):
            R = fill_step(element, R_next)
            return R, R

        _, R_blocks = jax.lax.scan(fill, ends, None, length=L, reverse=True)  # (L, K, n, n)
        R_head = _from_blocks(R_blocks)[K * L - n_steps:]
        return jnp.concatenate([R_head, R_final[None]], axis=0)

    def backward(self, Phi: Array, c: Array, h_final: Array) -> Array:
        N = Phi.shape[0]
        L, K = block_shape(N)
        P, cb = (_to_blocks(a, K, L) for a in _pad_steps(Phi, c, K * L))  # (L, K, n, ·)
        n = Phi.shape[-1]

        def compose(carry, xs):  # block maps h_start = M h_end + m, built backward
            M, m = carry
            Pl, cl = xs
            return (mm(Pl, M), mm(Pl, m) + cl), None

        eye = jnp.broadcast_to(jnp.eye(n, dtype=Phi.dtype), (K, n, n))
        (M, m), _ = jax.lax.scan(compose, (eye, jnp.zeros_like(cb[0])), (P, cb), reverse=True)

        def link(h_next, xs):
            Mj, mj = xs
            return mm(Mj, h_next) + mj, h_next

        _, ends = jax.lax.scan(link, h_final, (M, m), reverse=True)  # (K, n, B): block ends

        def fill(h_next, xs):
            Pl, cl = xs
            h = mm(Pl, h_next) + cl
            return h, h

        _, h_blocks = jax.lax.scan(fill, ends, (P, cb), reverse=True)
        return jnp.concatenate([_from_blocks(h_blocks)[:N], h_final[None]], axis=0)

    def forward(self, Phi: Array, d: Array, x0: Array) -> Array:
        N = Phi.shape[0]
        L, K = block_shape(N)
        P, db = (_to_blocks(a, K, L) for a in _pad_steps(Phi, d, K * L))
        n = Phi.shape[-1]

        def compose(carry, xs):  # block maps x_end = M x_start + m
            M, m = carry
            Pl, dl = xs
            return (mm(Pl, M), mm(Pl, m) + dl), None

        eye = jnp.broadcast_to(jnp.eye(n, dtype=Phi.dtype), (K, n, n))
        (M, m), _ = jax.lax.scan(compose, (eye, jnp.zeros_like(db[0])), (P, db))

        def link(x, xs):
            Mj, mj = xs
            return mm(Mj, x) + mj, x

        _, starts = jax.lax.scan(link, x0, (M, m))  # (K, n, B): block starts

        def fill(x, xs):
            Pl, dl = xs
            x_next = mm(Pl, x) + dl
            return x_next, x_next

        _, x_blocks = jax.lax.scan(fill, starts, (P, db))
        return jnp.concatenate([x0[None], _from_blocks(x_blocks)[:N]], axis=0)


