"""``lqt.nonlinear`` (lqtjax/plants/nonlinear.py): the step functions conserve the energy that
is written here independently (link positions differentiated by JAX, not the plants' M(q))."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt

G = 9.81


def pendulum_energy(x, mass=1.0, length=1.0):
    return 0.5 * mass * length ** 2 * x[1] ** 2 - mass * G * length * jnp.cos(x[0])


def arm_energy(x, m=(1.0, 1.0), l1=1.0, inertia=(0.1, 0.1)):
    q, dq = x[:2], x[2:]
    c1, c2 = 0.5, 0.5

    def centres(q):  # centres of mass of link 1 and link 2 (q1 from the horizontal)
        p1 = c1 * jnp.array([jnp.cos(q[0]), jnp.sin(q[0])])
        p2 = (l1 * jnp.array([jnp.cos(q[0]), jnp.sin(q[0])])
              + c2 * jnp.array([jnp.cos(q[0] + q[1]), jnp.sin(q[0] + q[1])]))
        return p1, p2

    (p1, p2), (v1, v2) = jax.jvp(centres, (q,), (dq,))
    kinetic = 0.5 * (m[0] * v1 @ v1 + m[1] * v2 @ v2 + inertia[0] * dq[0] ** 2
                     + inertia[1] * (dq[0] + dq[1]) ** 2)
    return kinetic + G * (m[0] * p1[1] + m[1] * p2[1])


def _drift(make, energy, x0, m, dt, seconds=2.0):
    step = make(dt)
    xs = jax.lax.scan(lambda x, _: (step(x, jnp.zeros(m)), x), x0, None,
                      length=round(seconds / dt))[1]
    E = np.asarray(jax.vmap(energy)(xs))
    assert np.ptp(np.asarray(xs[:, 0])) > 0.5  # it did move
    return np.ptp(E) / np.abs(E).max()


@pytest.mark.parametrize("plant", ["pendulum", "arm"])
def test_unforced_motion_conserves_energy_to_fourth_order(plant):
    """The energy drift of RK4 falls ~16x when dt halves: the equations of motion are those of
    this energy (a wrong Coriolis or gravity term leaves a drift that does not vanish)."""
    if plant == "pendulum":
        args = (lambda dt: lqt.nonlinear.pendulum(dt, damping=0.0), pendulum_energy,
                jnp.array([2.0, 0.0]), 1)
    else:
        args = (lqt.nonlinear.two_link_arm, arm_energy, jnp.array([0.3, 1.0, 0.5, -1.0]), 2)
    coarse, fine = _drift(*args, 0.01), _drift(*args, 0.005)
    assert fine < 1e-5 and coarse / fine > 10
