"""The seeded limited-path family shared by tests/constrained/test_lanes.py and
test_polish_warm.py."""

import jax
import jax.numpy as jnp

import lqtjax as lqt
from lqtjax import constrained as C


def family(B, N, dtype=jnp.float64, dt=0.02):
    """Paths of 2 axes at speeds 0.5-3x vmax (their solves take different iteration counts):
    ``(system, limits, r (B, N+1, 2), x0 (B, 6))`` for ``triple_integrator(2)``."""
    system = lqt.systems.triple_integrator(2, dtype=dtype)
    limits = C.derivative_limits(system, vmax=0.8, amax=3.0, jmax=20.0)
    speed = 0.8 * jnp.linspace(0.5, 3.0, B, dtype=dtype)
    w = lqt.references.random_waypoints(jax.random.PRNGKey(7), B, 4, 2, extent=0.3,
                                        dtype=dtype)
    r = jax.vmap(lambda w, v: lqt.references.waypoint_path(w, v, dt, N))(w, speed)
    x0 = jnp.zeros((B, system.n_states), dtype).at[:, :2].set(r[:, 0])
    return system, limits, r, x0
