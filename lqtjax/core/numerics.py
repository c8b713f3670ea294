"""Numerical building blocks shared by the passes and the laws: RK4, Hermite midpoints, exact steps.

- :func:`rk4` and :func:`hermite_mid`: classical RK4 and its 4th-order midpoint interpolant (the
  sampled-control simulations in :mod:`lqtjax.laws` use them).
- :func:`ramp_step`: the exact step of a linear time-invariant ODE ``z' = M z + E r(t)`` driven
  by a reference that is a straight line between two samples (the convention of ``lqt.solve``),
  read off one matrix exponential (Van Loan's block trick).
- :func:`gramian`: the exact integral of a quadratic form along such a step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array


def rk4(f0, fm, f1, y, h):
    """One classical RK4 step of ``y' = f(t, y)`` given ``f`` at the start, middle and end."""
    k1 = f0(y)
    k2 = fm(y + 0.5 * h * k1)
    k3 = fm(y + 0.5 * h * k2)
    k4 = f1(y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def hermite_mid(y0, y1, dy0, dy1, h):
    """Cubic Hermite interpolant at the midpoint of a step of length ``h`` (error O(h^4))."""
    return 0.5 * (y0 + y1) + (h / 8.0) * (dy0 - dy1)


def balance(M: Array, sweeps: int = 12) -> Array:
    """Power-of-2 diagonal ``d`` with ``diag(d)^-1 M diag(d)`` balanced (Parlett-Reinsch).

    Rows and columns of the scaled matrix get comparable norms; scaling by powers of 2 is exact,
    so ``expm(M) = diag(d) expm(diag(d)^-1 M diag(d)) diag(d)^-1`` loses nothing. The
    Hamiltonians of tracking problems with large weight ratios (q/p = 1e12) have entries 12
    decades apart but eigenvalues near (q/p)^(1/4); unbalanced, their exponential overflows.

    Returns:
        ``(d,)`` scaling, without gradient (the result of a similarity does not depend on it).
    """
    M = jax.lax.stop_gradient(M)
    A = jnp.abs(M) * (1.0 - jnp.eye(M.shape[0], dtype=M.dtype))
    tiny = jnp.finfo(M.dtype).tiny

    def sweep(_, d):
        S = A * d[None, :] / d[:, None]
        c, r = S.sum(axis=0), S.sum(axis=1)  # column and row norms (1-norm)
        ok = (c > tiny) & (r > tiny)
        f = jnp.exp2(jnp.round(0.5 * jnp.log2(jnp.where(ok, r / jnp.where(ok, c, 1.0), 1.0))))
        return d * f

    return jax.lax.fori_loop(0, sweeps, sweep, jnp.ones(M.shape[0], M.dtype))


_PADE13 = (64764752532480000.0, 32382376266240000.0, 7771770303897600.0, 1187353796428800.0,
           129060195264000.0, 10559470521600.0, 670442572800.0, 33522128640.0, 1323241920.0,
           40840800.0, 960960.0, 16380.0, 182.0, 1.0)
_THETA13 = 5.371920351148152
_MAX_SQUARINGS = 48


def expm(M: Array) -> Array:
    """Matrix exponential: Padé 13 with scaling and squaring (Higham 2005), compact to compile.

    ``jax.scipy.linalg.expm`` traces five Padé degrees and selects one; this traces one, and the
    squarings as a masked loop of fixed length (no data-dependent control flow: differentiable
    in both modes). Accurate to rounding for ``||M||_1`` up to ``5.37 * 2**48``.

    Args:
        M: ``(d, d)``.

    Returns:
        ``(d, d)``.
    """
    b = _PADE13
    norm = jnp.max(jnp.sum(jnp.abs(M), axis=0))
    s = jnp.clip(jnp.ceil(jnp.log2(jnp.maximum(norm, 1e-30) / _THETA13)), 0, _MAX_SQUARINGS)
    s = jax.lax.stop_gradient(s)
    A = M / jnp.exp2(s)
    eye = jnp.eye(M.shape[0], dtype=M.dtype)
    A2 = A @ A
    A4 = A2 @ A2
    A6 = A4 @ A2
    U = A @ (A6 @ (b[13] * A6 + b[11] * A4 + b[9] * A2) + b[7] * A6 + b[5] * A4 + b[3] * A2
             + b[1] * eye)
    V = A6 @ (b[12] * A6 + b[10] * A4 + b[8] * A2) + b[6] * A6 + b[4] * A4 + b[2] * A2 \
        + b[0] * eye
    X = jnp.linalg.solve(V - U, V + U)

    def square(i, X):
        return jnp.where(i < s, X @ X, X)

    return jax.lax.fori_loop(0, _MAX_SQUARINGS, square, X)


def expm_balanced(M: Array) -> Array:
    """``expm(M)`` after a power-of-2 diagonal balancing (:func:`balance`)."""
    d = balance(M)
    return d[:, None] * expm(M * d[None, :] / d[:, None]) / d[None, :]


def ramp_generator(M: Array, E: Array, dt: float) -> Array:
    """``dt`` times the generator of ``w = [z; r(t); Δr]`` for ``z' = M z + E r(t)``.

    ``r(t) = r_k + (t - t_k)/dt Δr`` on ``[t_k, t_k + dt]`` with ``Δr = r_{k+1} - r_k``, so
    ``r' = Δr / dt`` and ``Δr' = 0``. Carrying ``Δr`` rather than the slope keeps every block of
    the exponential of the same order in ``dt`` (no division by ``dt`` afterwards).

    Args:
        M: ``(d, d)``. E: ``(d, p)``. dt: step [s].

    Returns:
        ``(d + 2p, d + 2p)``.
    """
    d, p = E.shape
    F = jnp.zeros((d + 2 * p, d + 2 * p), M.dtype)
    F = F.at[:d, :d].set(M * dt).at[:d, d:d + p].set(E * dt)
    return F.at[d:d + p, d + p:].set(jnp.eye(p, dtype=M.dtype))


def ramp_step(M: Array, E: Array, dt: float) -> tuple[Array, Array]:
    """Exact step of ``z' = M z + E r(t)`` over ``dt`` with ``r`` a straight line.

    ``z_{k+1} = Phi z_k + Gam [r_k; r_{k+1}]`` (a negative ``dt`` steps backward).

    Args:
        M: ``(d, d)``. E: ``(d, p)``. dt: step [s].

    Returns:
        ``(Phi (d, d), Gam (d, 2p))``.
    """
    d, p = E.shape
    X = expm_balanced(ramp_generator(M, E, dt))
    Phi, Xr, Xd = X[:d, :d], X[:d, d:d + p], X[:d, d + p:]
    return Phi, jnp.concatenate([Xr - Xd, Xd], axis=1)  # r_k Xr + (r_{k+1} - r_k) Xd


def gramian(F: Array, M: Array) -> Array:
    """``int_0^1 exp(F s)' M exp(F s) ds`` (Van Loan), for a generator already scaled by dt.

    Args:
        F: ``(d, d)`` ``dt`` times the generator. M: ``(d, d)`` symmetric.

    Returns:
        ``(d, d)`` symmetric; multiply by ``dt`` for the integral over ``[0, dt]``.
    """
    d = F.shape[0]
    scale = jnp.max(jnp.abs(M))  # linear in M: keep the block's norm that of F
    scale = jnp.where(scale > 0, scale, 1.0)
    block = jnp.zeros((2 * d, 2 * d), F.dtype)
    block = block.at[:d, :d].set(-F.T).at[:d, d:].set(M / scale).at[d:, d:].set(F)
    X = expm_balanced(block)
    W = X[d:, d:].T @ X[:d, d:]
    return (0.5 * scale) * (W + W.T)


def psd_factor(W: Array) -> Array:
    """A factor ``L`` with ``L L' = W`` for a symmetric PSD ``W (d, d)``.

    Pivoted outer-product Cholesky of the Jacobi-scaled matrix ``C = s W s``,
    ``s = diag(W)^-1/2`` (scale-invariant: the weights of positions and velocities may be
    decades apart): each step takes the largest remaining scaled pivot, and stops contributing
    once that pivot is at rounding level (``d eps``), so a semidefinite ``W`` is fine. Unlike an
    eigendecomposition it has finite derivatives at repeated eigenvalues, so ``jax.grad``
    through a solve stays finite (the pivot order carries no derivative).

    Returns:
        ``(d, d)`` (columns in pivot order, not triangular).
    """
    W = jnp.asarray(W)
    d = W.shape[0]
    W = 0.5 * (W + W.T)
    diag = jnp.diagonal(W)
    pos = diag > jnp.finfo(W.dtype).tiny
    s = jnp.where(pos, 1.0 / jnp.sqrt(jnp.where(pos, diag, 1.0)), 0.0)
    C = s[:, None] * W * s[None, :]
    floor = d * jnp.finfo(W.dtype).eps

    def step(j, carry):
        Cr, L = carry
        res = jnp.diagonal(Cr)
        i = jnp.argmax(jax.lax.stop_gradient(res))
        piv = Cr[i, i]
        good = piv > floor
        col = jnp.where(good, Cr[:, i] / jnp.sqrt(jnp.where(good, piv, 1.0)), 0.0)
        return Cr - col[:, None] * col[None, :], L.at[:, j].set(col)

    _, L = jax.lax.fori_loop(0, d, step, (C, jnp.zeros_like(W)))
    return jnp.where(pos, 1.0 / jnp.where(pos, s, 1.0), 0.0)[:, None] * L
