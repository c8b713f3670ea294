"""Small nonlinear plants as step functions ``step(x, u) -> x_next`` for :func:`lqtjax.ilqt`.

Written in JAX (no MJX), each integrated by one classical RK4 step of ``dt`` with the input held
(zero-order hold); they keep the dtype of ``x``. For tests, examples and the comparison with
trajax (``experiments/ilqt_vs_trajax.py``); the MJX arms' step functions live in
:mod:`lqtjax.mjx`.

- :func:`pendulum`: ``x = (theta, omega)`` [rad, rad/s], ``u = (torque,)`` [N m];
  ``m l^2 theta'' = u - b theta' - m g l sin(theta)`` (theta from hanging down).
- :func:`two_link_arm`: a planar 2-link arm in a vertical plane, ``x = (q1, q2, dq1, dq2)``,
  ``u = (tau1, tau2)``; ``M(q) q'' + c(q, q') + G(q) = tau`` with point-mass-and-inertia links
  (Spong, Hutchinson & Vidyasagar, "Robot modeling and control", section 7.4). ``q1`` from the
  horizontal, ``q2`` relative to link 1.
"""

from __future__ import annotations

import jax.numpy as jnp


def _rk4(rhs, x, u, dt):
    k1 = rhs(x, u)
    k2 = rhs(x + 0.5 * dt * k1, u)
    k3 = rhs(x + 0.5 * dt * k2, u)
    k4 = rhs(x + dt * k3, u)
    return x + (dt / 6) * (k1 + 2 * k2 + 2 * k3 + k4)


def pendulum(dt: float, *, mass: float = 1.0, length: float = 1.0, damping: float = 0.1,
             gravity: float = 9.81):
    """The pendulum's step ``(x (2,), u (1,)) -> x_next (2,)`` (module docstring)."""
    inertia = mass * length ** 2

    def rhs(x, u):
        theta, omega = x[0], x[1]
        acc = (u[0] - damping * omega - mass * gravity * length * jnp.sin(theta)) / inertia
        return jnp.stack([omega, acc])

    def step(x, u):
        return _rk4(rhs, x, u, dt)

    return step


def two_link_arm(dt: float, *, masses=(1.0, 1.0), lengths=(1.0, 1.0), inertias=(0.1, 0.1),
                 gravity: float = 9.81):
    """The 2-link arm's step ``(x (4,), u (2,)) -> x_next (4,)`` (module docstring); the links'
    centres of mass at half length."""
    (m1, m2), (l1, l2), (I1, I2) = masses, lengths, inertias
    c1, c2 = l1 / 2, l2 / 2

    def rhs(x, u):
        q1, q2, dq1, dq2 = x[0], x[1], x[2], x[3]
        cos2, h = jnp.cos(q2), m2 * l1 * c2 * jnp.sin(q2)
        M11 = m1 * c1 ** 2 + m2 * (l1 ** 2 + c2 ** 2 + 2 * l1 * c2 * cos2) + I1 + I2
        M12 = m2 * (c2 ** 2 + l1 * c2 * cos2) + I2
        M22 = m2 * c2 ** 2 + I2
        g1 = (m1 * c1 + m2 * l1) * gravity * jnp.cos(q1) + m2 * c2 * gravity * jnp.cos(q1 + q2)
        g2 = m2 * c2 * gravity * jnp.cos(q1 + q2)
        b1 = u[0] + h * dq2 * (2 * dq1 + dq2) - g1  # tau - c(q, q') - G(q)
        b2 = u[1] - h * dq1 ** 2 - g2
        det = M11 * M22 - M12 ** 2
        return jnp.stack([dq1, dq2, (M22 * b1 - M12 * b2) / det, (M11 * b2 - M12 * b1) / det])

    def step(x, u):
        return _rk4(rhs, x, u, dt)

    return step
