"""The solution between its samples: a continuous-time trajectory from cubic Hermite pieces.

On each step ``[t_k, t_{k+1}]`` the state is the cubic Hermite interpolant of ``x_k, x_{k+1}``
with slopes ``x' = A x + B u`` at both ends, the interpolant whose midpoint is
:func:`lqtjax.core.numerics.hermite_mid` (the RK4 passes' midpoint): exact for cubics, error
``O(dt^4)``. The control is the Hermite interpolant of ``u_k, u_{k+1}`` with slopes ``u'``
(continuous method: ``u' = F λ'``, ``λ' = D'Q (r - D x) - A' λ``, ``λ = R x + h`` from the
Hamiltonian system of (15)-(19)); for the discrete method it is held over each step (zero-order
hold), and the slope at the right end of a step uses the held ``u_k``. Then

* position ``y(t) = D x(t)``,
* velocity ``y'(t) = D (A x(t) + B u(t))``,
* acceleration ``y''(t) = D (A x'(t) + B u'(t))``, ``x'(t) = A x(t) + B u(t)``,

continuous, equal to the solution's values at the samples.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights, as_matrices


class Trajectory(NamedTuple):
    """A solution as functions of continuous time (a pytree; :func:`evaluate` reads it).

    Attributes:
        t: ``(N+1,)`` sample times [s], uniform.
        x: ``(..., N+1, n)`` states at the samples.
        u: ``(..., N+1, m)`` controls at the samples.
        du: ``(..., N+1, m)`` control rates ``u'`` at the samples (zero for a held control).
        hold: ``()`` bool: the control is held over each step (``method="discrete"``).
        system: the plant ``(A, B, D)``.
    """

    t: Array
    x: Array
    u: Array
    du: Array
    hold: Array
    system: LinearSystem

    def __call__(self, t: ArrayLike) -> Point:
        """:func:`evaluate` at times ``t``."""
        return evaluate(self, t)


class Point(NamedTuple):
    """Position, velocity and acceleration of the output, and the state and control.

    Attributes: each ``(..., K, k)`` for ``K`` query times: ``position``, ``velocity``,
    ``acceleration`` (``k = p``), ``x`` (``n``), ``u`` (``m``).
    """

    position: Array
    velocity: Array
    acceleration: Array
    x: Array
    u: Array


def hermite(y0, y1, dy0, dy1, h, s):
    """Cubic Hermite interpolant on a step of length ``h`` at ``s in [0, 1]``, and its time
    derivative: ``(y(s), dy/dt(s))``. At ``s = 1/2`` it is :func:`lqtjax.core.numerics.hermite_mid`.
    """
    s2, s3 = s * s, s * s * s
    h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
    d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
    y = h00 * y0 + h10 * h * dy0 + h01 * y1 + h11 * h * dy1
    dy = (d00 * y0 + d01 * y1) / h + d10 * dy0 + d11 * dy1
    return y, dy


def _mv(M, v):
    return jnp.einsum("ij,...j->...i", M, v)


@jax.jit
def _rate(sol, system, W, reference):
    """``u'`` at the samples of a continuous solution: ``(..., N+1, m)``."""
    A, B, D = system
    R = jnp.broadcast_to(sol.R, (sol.t.shape[0], *sol.R.shape[-2:]))
    lam = jnp.einsum("kij,...kj->...ki", R, sol.x) + sol.h  # λ = R x + h
    e = reference - _mv(D, sol.x)
    dlam = _mv(D.T @ W.Q, e) - _mv(A.T, lam)  # λ' of the Hamiltonian system
    return _mv(-jnp.linalg.solve(W.P, B.T), dlam)  # u = F λ, F = -P^-1 B'


def from_solution(sol, system: LinearSystem, weights: Weights | None = None,
                  reference: ArrayLike | None = None, *, method: str = "continuous",
                  dt: float | None = None) -> Trajectory:
    """The continuous-time trajectory of ``sol = lqt.solve(system, weights, reference, ...)``.

    With ``method="discrete"`` the pieces are the exact zero-order-hold trajectory wherever it
    is a cubic in time (a chain of at most three integrators per axis, as
    ``systems.double_integrator`` / ``triple_integrator``): the Hermite cubic matches it at both
    ends with both slopes. So the limits of a :func:`lqtjax.constrained.solve_constrained`
    solution (a ``ConstrainedSolution``, which has no ``t``: pass ``dt``) hold between the
    samples as they do for the ZOH states (see ``derivative_limits(dt=)``).

    Args:
        sol: a ``Solution`` with ``x`` and ``u`` (and, for ``method="continuous"``, ``h`` and
            ``R``), or a ``ConstrainedSolution`` (``method="discrete"`` and ``dt``).
        system: the plant it was solved for.
        weights: its weights (continuous only: for ``u'``).
        reference: ``(..., N+1, p)`` its reference (continuous only).
        method: the ``method`` of the solve.
        dt: the sample period, for a solution without ``t`` (a time-scaled constrained
            solution: ``dt`` times its ``scale``, one path at a time).

    Returns:
        :class:`Trajectory`.
    """
    A, B, D = (jnp.asarray(a, sol.x.dtype) for a in system)
    system = LinearSystem(A, B, D)
    t = getattr(sol, "t", None)
    if t is None:
        if dt is None or not dt > 0:
            raise ValueError(f"dt must be a positive sample period for a solution without t "
                             f"({type(sol).__name__}), got {dt!r}")
        t = dt * jnp.arange(sol.x.shape[-2], dtype=sol.x.dtype)
    if method == "discrete":
        du = jnp.zeros_like(sol.u)
        return Trajectory(t, sol.x, sol.u, du, jnp.asarray(True), system)
    if method != "continuous":
        raise ValueError(f"method must be 'continuous' or 'discrete', got {method!r}")
    if weights is None or reference is None or sol.h is None or sol.R is None:
        raise ValueError("method='continuous' needs weights, reference and a solution with h "
                         "and R (the control rate u' comes from the costate)")
    W = as_matrices(weights, system.n_outputs, system.n_inputs, sol.x.dtype)
    part = sol._replace(y=None, G=None, cost=None, status=None)
    du = _rate(part, system, W, jnp.asarray(reference, sol.x.dtype))
    return Trajectory(t, sol.x, sol.u, du, jnp.asarray(False), system)


@jax.jit
def evaluate(traj: Trajectory, t: ArrayLike) -> Point:
    """Position, velocity and acceleration at times ``t`` (jit-compiled: one compile per shape).

    Args:
        traj: a :class:`Trajectory`.
        t: ``(K,)`` times [s]; clipped to ``[t_0, t_N]``.

    Returns:
        :class:`Point`, each field ``(..., K, k)``.
    """
    A, B, D = traj.system
    t = jnp.atleast_1d(jnp.asarray(t, traj.x.dtype))
    n_steps = traj.t.shape[0] - 1
    dt = traj.t[1] - traj.t[0]
    tc = jnp.clip(t, traj.t[0], traj.t[-1])
    k = jnp.clip(jnp.floor((tc - traj.t[0]) / dt).astype(jnp.int32), 0, n_steps - 1)
    s = ((tc - traj.t[k]) / dt)[:, None]
    x0, x1 = traj.x[..., k, :], traj.x[..., k + 1, :]
    u0, u1 = traj.u[..., k, :], traj.u[..., k + 1, :]
    g0, g1 = traj.du[..., k, :], traj.du[..., k + 1, :]
    u1 = jnp.where(traj.hold, u0, u1)  # zero-order hold: u_k over the whole step
    x, _ = hermite(x0, x1, _mv(A, x0) + _mv(B, u0), _mv(A, x1) + _mv(B, u1), dt, s)
    uh, duh = hermite(u0, u1, g0, g1, dt, s)
    u = jnp.where(traj.hold, u0, uh)
    du = jnp.where(traj.hold, 0.0, duh)
    xd = _mv(A, x) + _mv(B, u)
    xdd = _mv(A, xd) + _mv(B, du)
    return Point(_mv(D, x), _mv(D, xd), _mv(D, xdd), x, u)


def at_samples(traj: Trajectory) -> Point:
    """:func:`evaluate` at the sample times ``traj.t``, in NumPy (no compile; for writers).

    At ``t_k``: ``x_k``, ``u_k``, ``y' = D (A x_k + B u_k)``, ``y'' = D (A x'_k + B u'_k)``
    (``u' = 0`` for a held control).

    Returns:
        :class:`Point` of NumPy arrays, each ``(..., N+1, k)``.
    """
    A, B, D = (np.asarray(a) for a in traj.system)
    x, u = np.asarray(traj.x), np.asarray(traj.u)
    du = np.zeros_like(u) if bool(traj.hold) else np.asarray(traj.du)

    def mv(M, v):
        return np.einsum("ij,...j->...i", M, v)

    xd = mv(A, x) + mv(B, u)
    return Point(mv(D, x), mv(D, xd), mv(D, mv(A, xd) + mv(B, du)), x, u)
