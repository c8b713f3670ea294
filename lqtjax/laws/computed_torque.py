"""§4, computed torque: the plant is the double integrator (3)-(4), ``q'' = u``.

* :func:`acceleration_feedforward` -- (21)-(25), reference derivatives by
  :func:`finite_differences`;
* :func:`future_reference_feedforward` -- (33)-(38), ``lqt.solve`` on the double integrator;
* :func:`feedback_only` -- the same gains on the position error, no feedforward (a yardstick);
* :func:`closed_loop_poles`, :func:`bandwidth_3db` -- the loop's poles and -3 dB bandwidth.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core.solve import feedforward, solve
from lqtjax.core.weights import Weights
from lqtjax.laws.simulation import Response, _check_reference, _response, _start, simulate_affine
from lqtjax.plants.systems import (
    LinearSystem,
    acceleration_feedforward_error_form,
    double_integrator,
)

# ----------------------------------------------------------------------------- references


def finite_differences(reference: ArrayLike, dt: float) -> tuple[Array, Array]:
    """Velocity and acceleration of a sampled position reference, by finite differences.

    The paper's references are positions only (§5: "a velocity reference was not available");
    a law that needs ``r'`` or ``r''`` must difference the samples. Interior samples use central
    differences, ``v_k = (r_{k+1} - r_{k-1}) / (2 dt)`` and
    ``a_k = (r_{k+1} - 2 r_k + r_{k-1}) / dt^2``; the end samples repeat their neighbour's
    value. At a velocity jump ``Δv`` (a corner) this gives ``v = (v- + v+) / 2`` at the corner
    sample and a one-sample acceleration spike ``Δv / dt``: the impulse of the true ``r''``,
    whose height grows without bound as ``dt -> 0``.

    Args:
        reference: ``(..., N+1, p)`` samples at ``t_k = k dt``, N >= 2.
        dt: sample period [s].

    Returns:
        ``(velocity, acceleration)``, each ``(..., N+1, p)``.
    """
    r = jnp.asarray(reference)
    if r.ndim < 2 or r.shape[-2] < 3:
        raise ValueError(f"reference must have shape (..., N+1, p) with N >= 2, got {r.shape}")
    v = (r[..., 2:, :] - r[..., :-2, :]) / (2.0 * dt)
    a = (r[..., 2:, :] - 2.0 * r[..., 1:-1, :] + r[..., :-2, :]) / dt**2

    def pad(x):
        return jnp.concatenate([x[..., :1, :], x, x[..., -1:, :]], axis=-2)

    return pad(v), pad(a)


# ----------------------------------------------------------------------------- laws


def acceleration_feedforward(reference: ArrayLike, dt: float, weights: Weights,
                             x0: ArrayLike | None = None, *, horizon: str = "finite",
                             accel_limit: float | None = None) -> Response:
    """Computed torque with acceleration feedforward and LQ feedback, (21)-(25).

    ``u = q0'' + g1 Δq + g2 Δq'`` with ``Δq = q - q0``: the gains ``G = [g1, g2]`` (26)-(32) come
    from the Riccati pass of the error system (22) ``Δq'' = u`` (``lqt.solve`` on
    :func:`lqtjax.plants.systems.acceleration_feedforward_error_form` with a zero reference);
    ``q0'`` and
    ``q0''`` are :func:`finite_differences` of the sampled ``reference``. With exact derivatives
    the closed loop is (22) and tracks perfectly from a matching start; with a position-only
    reference that has corners the feedforward is a spike ``Δv / dt`` at every corner. The loop
    ``q'' = u`` is simulated by :func:`simulate_affine`.

    Args:
        reference: ``(N+1, dof)`` positions q0.
        dt: sample period [s].
        weights: ``Weights(Q, P, S)`` of (20) (per joint: scalars or ``(dof,)`` diagonals).
        x0: ``(2 dof,)`` initial ``[q; q']``; default at rest at ``reference[0]``.
        horizon: ``"finite"`` (time-varying gains) or ``"infinite"`` (constant gains).
        accel_limit: saturation of the plant input ``|q''_i| <= accel_limit`` (None: none).

    Returns:
        :class:`Response`.
    """
    r = _check_reference(reference)
    dof = r.shape[1]
    err = acceleration_feedforward_error_form(dof, r.dtype)
    G = solve(err, weights, jnp.zeros_like(r), dt, horizon=horizon).G  # (25)-(32)
    v, a = finite_differences(r, dt)
    x_ref = jnp.concatenate([r, v], axis=-1)
    f = a - jnp.einsum("kmn,kn->km", G, x_ref)  # u = q0'' + G (x - x_ref)  (21), (25)
    x, u = simulate_affine(err, G, f, _start(r, x0), dt, u_limit=accel_limit)
    return _response(err, dt, x, u, r)


def future_reference_feedforward(reference: ArrayLike, dt: float, weights: Weights,
                                 x0: ArrayLike | None = None, *, horizon: str = "finite",
                                 accel_limit: float | None = None) -> Response:
    """Computed torque with LQT feedforward from future references, (33)-(38).

    ``lqt.solve`` on the double integrator (33): ``u = G x - P^-1 B' h`` (34). Without
    ``accel_limit`` the response is the optimal trajectory (19) of the solve; with it, the law
    ``u = G x + f`` (``f = lqt.feedforward(sol)``) is simulated with a saturated input.

    Args: as :func:`acceleration_feedforward`.

    Returns:
        :class:`Response`.
    """
    r = _check_reference(reference)
    plant = double_integrator(r.shape[1], r.dtype)
    sol = solve(plant, weights, r, dt, _start(r, x0), horizon=horizon)
    if accel_limit is None:
        return _response(plant, dt, sol.x, sol.u, r)
    x, u = simulate_affine(plant, sol.G, feedforward(sol), sol.x[0], dt,
                           u_limit=accel_limit)
    return _response(plant, dt, x, u, r)


def feedback_only(reference: ArrayLike, dt: float, weights: Weights, x0: ArrayLike | None = None,
                  *, horizon: str = "finite") -> Response:
    """The LQ feedback of (34) on the position error alone: ``u = g1 (q - r) + g2 q'``.

    No feedforward of any kind; it reacts to a change of the reference only once it happened.

    Args: as :func:`acceleration_feedforward` (without ``accel_limit``).

    Returns:
        :class:`Response`.
    """
    r = _check_reference(reference)
    plant = double_integrator(r.shape[1], r.dtype)
    G = solve(plant, weights, jnp.zeros_like(r), dt, horizon=horizon).G
    x_ref = jnp.concatenate([r, jnp.zeros_like(r)], axis=-1)
    f = -jnp.einsum("kmn,kn->km", G, x_ref)
    x, u = simulate_affine(plant, G, f, _start(r, x0), dt)
    return _response(plant, dt, x, u, r)


# ----------------------------------------------------------------------------- bandwidth


def closed_loop_poles(system: LinearSystem, G: ArrayLike) -> np.ndarray:
    """Eigenvalues of ``A + B G`` for one constant gain ``G (m, n)`` [rad/s]."""
    A, B = np.asarray(system.A), np.asarray(system.B)
    return np.linalg.eigvals(A + B @ np.asarray(G))


def bandwidth_3db(system: LinearSystem, G: ArrayLike, w_max: float = 1e4) -> float:
    """-3 dB frequency [rad/s] of the loop ``u = G (x - D^+ r)`` from ``r`` to ``y``.

    ``T(s) = D (sI - A - B G)^-1 B (-G D^+)``; for a double integrator ``u = g1 (q - r) + g2 q'``
    (``T = -g1 / (s^2 - g2 s - g1)``), for the single integrator (39) with ``G = -Kp`` it is
    ``K Kp / (s + K Kp)``. Returns the lowest frequency where ``|T(jw)| = |T(0)| / sqrt(2)``
    (first output/reference channel), found on a log grid and refined by bisection.
    """
    A, B, D, G = (np.asarray(a, float) for a in (*system, G))
    Acl, Bin = A + B @ G, B @ (-G @ np.linalg.pinv(D))

    def mag(w):
        return abs((D @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - Acl, Bin))[0, 0])

    target = mag(0.0) / math.sqrt(2.0)
    grid = np.geomspace(1e-3, w_max, 2000)
    below = np.nonzero([mag(w) <= target for w in grid])[0]
    if below.size == 0:
        return math.inf
    lo, hi = (grid[below[0] - 1] if below[0] > 0 else 0.0), grid[below[0]]
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if mag(mid) <= target else (mid, hi)
    return float(hi)
