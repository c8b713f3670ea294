"""Closed-loop rollouts of any :class:`~lqtjax.mjx.protocol.MJXPlant` under a sampled controller.

:func:`rollout` is one ``lax.scan`` over the plant grid (jit-, vmap-, jvp- and grad-compatible;
the library never jits for you); it knows nothing of the plant kinds.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.mjx.protocol import AffineController, MJXPlant, Rollout


# ------------------------------------------------------------------------------------ rollout
def substeps(period: float, dt: float) -> int:
    """Plant steps per controller period; ValueError unless ``period`` is a multiple of ``dt``."""
    ratio = float(period) / dt
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(ratio, 1.0):
        raise ValueError(
            f"controller period {period!r} s must be a positive integer multiple of the plant "
            f"step dt = {dt!r} s (period / dt = {ratio:.9g})"
        )
    return n


def check_reverse_mode(plant: MJXPlant, what: str = "reverse mode (jax.grad)") -> None:
    """ValueError when ``plant`` is constrained (contacts or joint limits): MJX's constraint
    solver is a ``while_loop``, which JAX cannot differentiate in reverse mode."""
    if plant.constrained:
        raise ValueError(
            f"{what} cannot differentiate this plant: its model has constraints (joint limits "
            "or contacts), solved by MJX in a while_loop that reverse mode does not support; "
            "use forward mode (jax.jacfwd / jax.jvp, tuning mode='forward' or 'auto')"
        )


def _check_shapes(plant: MJXPlant, controller: AffineController, q0: Array) -> None:
    nv = plant.model.nv
    m, n, what = plant.io_shape()
    g, f = jnp.shape(controller.gains), jnp.shape(controller.feedforward)
    if len(g) != 3 or g[1:] != (m, n):
        raise ValueError(
            f"controller gains must have shape (Nc+1, {m}, {n}) for this plant ({nv} joints, "
            f"measured state {what}), got {g}"
        )
    if f != (g[0], m):
        raise ValueError(f"controller feedforward must have shape ({g[0]}, {m}), got {f}")
    if jnp.shape(q0) != (nv,):
        raise ValueError(f"q0 must have shape ({nv},) (the arm has nv={nv}), got {jnp.shape(q0)}")


def rollout(
    plant: MJXPlant,
    controller: AffineController,
    q0: ArrayLike,
    qd0: ArrayLike | None = None,
    actuator0: ArrayLike | None = None,
    *,
    pressure0: ArrayLike | None = None,
) -> Rollout:
    """Simulate ``Nsteps = Nc * period / dt`` plant steps under the sampled controller.

    Sample ``k`` measures the state at ``t = k * period``, computes ``u_k = G_k y + f_k`` and
    holds it for ``period / dt`` steps; the last sample ``Nc`` is only reported (final row).

    Args:
        plant: any :class:`MJXPlant` (:func:`computed_torque_plant`, :func:`hydraulic_plant`).
        controller: ``AffineController`` with gains ``(Nc+1, m, n_meas)``.
        q0, qd0: ``(nv,)`` initial joint positions and velocities (default ``qd0 = 0``).
        actuator0: initial actuator state (hydraulic: the ``(nv,)`` load pressures, default the
            holding pressure at ``(q0, qd0)``, so that ``q''(0) = 0``); ``pressure0`` is the
            same argument by its hydraulic name.

    Returns:
        :class:`Rollout` with ``Nsteps + 1`` rows; dtype of the plant (follows ``jax_enable_x64``).
    """
    if not isinstance(plant, MJXPlant):
        raise TypeError(f"plant must implement mjx_plants.MJXPlant, got {type(plant).__name__}")
    dtype = plant.data.qpos.dtype
    q0 = jnp.asarray(q0, dtype)
    _check_shapes(plant, controller, q0)
    n_sub = substeps(controller.period, plant.dt)
    qd0 = jnp.zeros_like(q0) if qd0 is None else jnp.broadcast_to(jnp.asarray(qd0, dtype), q0.shape)
    state0 = plant.initial_state(q0, qd0, pressure0 if actuator0 is None else actuator0)
    gains, ff = controller.gains, controller.feedforward
    u0 = jnp.zeros(ff.shape[-1:], jnp.result_type(dtype, ff.dtype, gains.dtype))

    # Rematerialised under reverse mode: the backward pass recomputes each step from its carry
    # instead of storing the MJX intermediates (about 33 kB per step for the 2-link arm): the
    # gradient of a batch of 64 x 1000 steps runs 1.8x faster on CPU, and batches of 1024 fit.
    @jax.checkpoint
    def step(carry, xs):
        state, u_held = carry
        g, f, first = xs
        out, qacc, u = plant.evaluate(state, g, f, u_held, first)
        return (plant.integrate(state, qacc, u), u), out

    # One flat scan over all Nsteps + 1 rows (the last integration is discarded): a nested
    # sample/substep scan plus a separate final evaluation doubles the reverse-mode compile time.
    n_steps = n_sub * (gains.shape[0] - 1)
    xs = (
        jnp.repeat(gains, n_sub, axis=0)[: n_steps + 1],
        jnp.repeat(ff, n_sub, axis=0)[: n_steps + 1],
        jnp.arange(n_steps + 1) % n_sub == 0,
    )
    _, outs = jax.lax.scan(step, (state0, u0), xs)
    t = plant.dt * jnp.arange(n_steps + 1, dtype=dtype)
    return Rollout(t, *outs)
