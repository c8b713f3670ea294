"""Limits from derivative bounds, and the terminal rows of arrival at rest."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lqtjax.constrained.problem import Limits, Terminal
from lqtjax.core.system import LinearSystem


def _per_output(name, value, p, dtype):
    v = np.broadcast_to(np.asarray(value, dtype=float), (p,)) if np.ndim(value) <= 1 else None
    if v is None or np.any(~(v > 0)):
        raise ValueError(f"{name} must be positive, a scalar or ({p},) per output; got {value!r}")
    return jnp.asarray(v, dtype)


def derivative_limits(system: LinearSystem, *, vmax=None, amax=None, jmax=None,
                      umax=None, dt: float | None = None) -> Limits:
    """Symmetric limits on the output's 1st/2nd/3rd time derivatives and on u, per axis.

    The i-th derivative of ``y = D x`` is ``D A^i x + D A^{i-1} B u`` when the Markov parameters
    ``D A^j B`` vanish for ``j < i - 1`` (a chain of integrators: velocity and acceleration for
    the double integrator, where acceleration is u; also jerk for a triple integrator).

    Args:
        system: the plant.
        vmax, amax, jmax: ``()`` or ``(p,)`` positive bounds on ``|y'|``, ``|y''|``, ``|y'''|``.
        umax: ``()`` or ``(m,)`` positive bound on ``|u|``.
        dt: the sample period, to hold the limits **between the samples** too. Under a
            zero-order hold the derivative of order ``r`` (the relative degree: jerk for the
            triple integrator) is constant on each interval, order ``r - 1`` linear (its
            extremes are at the samples) and order ``r - 2`` quadratic: between two samples it
            exceeds the larger of its two sample values by at most ``b_r dt^2 / 8``
            (``b_r`` the bound of order ``r``). With ``dt``, the bound of order ``r - 2`` is
            tightened by that much, so the continuous-time ZOH trajectory keeps it (the
            triple integrator's velocity: ``vmax - jmax dt^2 / 8``). Needs the bound of order
            ``r``; without ``dt`` (default) the limits hold at the samples.

    Returns:
        :class:`Limits` with one row per bounded axis.

    Raises:
        ValueError: a derivative that depends on derivatives of u (relative degree too low:
            e.g. jerk of the double integrator), or a non-positive bound.
    """
    A, B, D = (np.asarray(a, dtype=float) for a in system)
    n, m, p = A.shape[0], B.shape[1], D.shape[0]
    dtype = jnp.result_type(*system, float)
    rows_x, rows_u, bounds, orders = [], [], [], []
    for i, (name, bound) in enumerate((("vmax", vmax), ("amax", amax), ("jmax", jmax)), 1):
        if bound is None:
            continue
        b = _per_output(name, bound, p, dtype)
        for j in range(i - 1):
            markov = D @ np.linalg.matrix_power(A, j) @ B
            if np.any(np.abs(markov) > 1e-12 * max(1.0, np.abs(markov).max())):
                raise ValueError(f"{name}: derivative {i} of the output depends on derivative "
                                 f"{i - 1 - j} of u (D A^{j} B != 0); use a plant with more "
                                 f"integrators (state {n}, input {m})")
        rows_x.append(D @ np.linalg.matrix_power(A, i))
        rows_u.append(D @ np.linalg.matrix_power(A, i - 1) @ B)
        bounds.append(b)
        orders.append(i)
    if dt is not None:
        bounds = _between_samples(A, B, D, dt, bounds, orders)
    if umax is not None:
        rows_x.append(np.zeros((m, n)))
        rows_u.append(np.eye(m))
        bounds.append(_per_output("umax", umax, m, dtype))
    if not bounds:
        raise ValueError("derivative_limits needs at least one of vmax, amax, jmax, umax")
    b = jnp.concatenate(bounds)
    return Limits(jnp.asarray(np.concatenate(rows_x), dtype),
                  jnp.asarray(np.concatenate(rows_u), dtype), -b, b)


def _relative_degree(A, B, D) -> int:
    n = A.shape[0]
    for r in range(1, n + 1):
        markov = D @ np.linalg.matrix_power(A, r - 1) @ B
        if np.any(np.abs(markov) > 1e-12 * max(1.0, np.abs(markov).max())):
            return r
    return n + 1


def _between_samples(A, B, D, dt, bounds, orders):
    """Tighten the bound of order ``r - 2`` by ``b_r dt^2 / 8`` (see :func:`derivative_limits`)."""
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not dt > 0:
        raise ValueError(f"dt must be a positive float, got {dt!r}")
    r = _relative_degree(A, B, D)
    if r - 2 not in orders:
        return bounds
    names = {1: "vmax", 2: "amax", 3: "jmax"}
    if r not in orders:
        raise ValueError(f"dt: holding {names.get(r - 2, r - 2)} between the samples needs the "
                         f"bound of derivative {r} ({names.get(r, 'its limit')}), not given")
    lo, hi = orders.index(r - 2), orders.index(r)
    tight = bounds[lo] - bounds[hi] * dt**2 / 8
    if np.any(~(np.asarray(tight) > 0)):
        raise ValueError(f"dt = {dt}: {names[r - 2]} {np.asarray(bounds[lo]).tolist()} leaves "
                         f"no room for the excursion between samples ({names[r]} dt^2 / 8 = "
                         f"{(np.asarray(bounds[hi]) * dt**2 / 8).tolist()}); use a smaller dt")
    return [tight if i == lo else b for i, b in enumerate(bounds)]


def arrival(system: LinearSystem, reference: ArrayLike, tol=1e-3, order: int | None = None
            ) -> Terminal:
    """Terminal rows "at ``r_N`` and at rest": ``|D A^i x_N - [r_N if i = 0 else 0]| <= tol``.

    Args:
        system: the plant.
        reference: ``(..., N+1, p)``; its last sample is the target.
        tol: ``()`` or ``(order + 1,)`` tolerance per derivative (position, velocity, ...).
        order: derivatives held at zero; default ``n // p - 1`` (a chain of integrators).

    Returns:
        :class:`Terminal` with ``(order + 1) p`` rows.
    """
    A, D = np.asarray(system.A, dtype=float), np.asarray(system.D, dtype=float)
    p, n = D.shape
    order = n // p - 1 if order is None else order
    dtype = jnp.result_type(*system, float)
    tol = np.broadcast_to(np.asarray(tol, dtype=float), (order + 1,))
    if np.any(~(tol > 0)):
        raise ValueError(f"tol must be positive, got {tol.tolist()}")
    C = np.concatenate([D @ np.linalg.matrix_power(A, i) for i in range(order + 1)])
    rN = jnp.asarray(reference, dtype)[..., -1, :]
    target = jnp.concatenate([rN] + [jnp.zeros_like(rN)] * order, axis=-1)
    t = jnp.asarray(np.repeat(tol, p), dtype)
    return Terminal(jnp.asarray(C, dtype), target, -t, t)
