"""iLQT through MJX: an arm driven by joint torques as a step function for :func:`lqtjax.ilqt`.

:func:`torque_step` turns an MJX arm into ``step(x, u) -> x_next`` with ``x = [q; q']``
``(2 nv,)`` and ``u`` the joint torques ``(nv,)``, applied through ``qfrc_applied`` (as every
plant of :mod:`lqtjax.mjx.plants` applies its torques) and held for ``period / dt`` calls of
``mjx.step`` (MuJoCo's semi-implicit Euler at the model's timestep). :func:`warm_start` turns a
computed-torque plan (joint accelerations of the double integrator (3)-(4), from
``lqt.solve(method="discrete")``) into torques by inverse dynamics along the plan, ``tau_k =
M(q_k) u_k + b(q_k, q'_k)`` (:func:`lqtjax.mjx.torque_limits.sample_torque`, the torque the
computed-torque law applies on the plan); iLQT starts from there.

The costs differ: the linear plan weights accelerations, ``u'P u``; iLQT on this step weights
torques, ``tau'P_tau tau``, ``tau = M(q) u + b``. The two optima coincide only where ``M`` and
``b`` are constant and ``P_tau = M^-T P M^-1`` (``experiments/ilqt_mjx.py`` measures how far
apart they are on the 2-link arm).

Example (2-link arm, plan step 10 ms, the arm at its 1 ms; ``r (N+1, 2)`` joint positions)::

    from lqtjax.mjx import control as mc, ilqt as mi, plants as mp
    plant = mp.computed_torque_plant("two_link")
    step = mi.torque_step(plant, period=0.01)                  # build once: ilqt keys on it
    x0 = jnp.concatenate([r[0], jnp.zeros(2)])
    sol0 = lqt.solve(mc.tracking_system(plant), lqt.Weights(Q=1e5, P=1.0), r, 0.01, x0,
                     method="discrete")                        # accelerations
    tau0 = mi.warm_start(plant, sol0.x, sol0.u)                # (N, 2) torques
    sol = lqt.ilqt(step, lqt.Weights(Q=0.01 * 1e5, P=0.01 * P_tau), r, x0, tau0,
                   output=mi.joint_output(plant))   # P_tau (2, 2); sol.u: torques, sol.status
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.mjx.load import ModelLike
from lqtjax.mjx.plants import MJXPlant, computed_torque_plant, substeps
from lqtjax.mjx.protocol import mjx
from lqtjax.mjx.torque_limits import sample_torque


def _arm(arm) -> tuple[mjx.Model, mjx.Data, float]:
    if isinstance(arm, MJXPlant):
        return arm.model, arm.data, float(arm.dt)
    plant = computed_torque_plant(arm, site=None)
    return plant.model, plant.data, float(plant.dt)


def torque_step(arm: MJXPlant | ModelLike, period: float | None = None
                ) -> Callable[[Array, Array], Array]:
    """``step(x (2 nv,), tau (nv,)) -> x_next (2 nv,)``: ``period / dt`` MJX steps, ``tau`` held.

    Args:
        arm: an MJX plant (its ``model``, the true arm with any payload, and ``dt``), or a
            model (:func:`lqtjax.mjx.load.load_model`: built-in name, MJCF, URDF, ``MjModel``).
        period: the plan's step in s, a positive multiple of the model's timestep ``dt``
            (default ``dt``: one ``mjx.step``).

    Returns:
        The step function, ``x = [q; q']``. Build it once per arm and period and pass the same
        object to every :func:`lqtjax.ilqt` call: the compiled solve is keyed on it. Joint
        limits or contacts make MJX solve constraints in a ``while_loop``: iLQT's forward-mode
        linearisation works through it, reverse mode (``jax.grad`` of the solution) does not.

    Raises:
        ValueError: ``period`` not a positive multiple of ``dt``.
    """
    model, data, dt = _arm(arm)
    n_sub = 1 if period is None else substeps(period, dt)
    nv = model.nv

    def step(x: Array, tau: Array) -> Array:
        d = data.replace(qpos=x[:nv], qvel=x[nv:], qfrc_applied=tau)
        d = jax.lax.fori_loop(0, n_sub, lambda _, d: mjx.step(model, d), d)
        return jnp.concatenate([d.qpos, d.qvel])

    return step


def joint_output(arm: MJXPlant | ModelLike) -> Array:
    """``D (nv, 2 nv) = [I 0]``: the joint positions of ``x = [q; q']`` (``ilqt``'s ``output``)."""
    nv = _arm(arm)[0].nv
    return jnp.eye(nv, 2 * nv)


def warm_start(plant: MJXPlant, x: ArrayLike, u: ArrayLike) -> Array:
    """Torques ``(..., N, nv)`` of a computed-torque plan by inverse dynamics along it.

    Args:
        plant: a joint-space :func:`lqtjax.mjx.plants.computed_torque_plant` (its nominal
            model, as the law's; the plant's own where it has none).
        x: ``(..., N+1, 2 nv)`` planned states ``[q; q']`` at the samples.
        u: ``(..., N+1, nv)`` or ``(..., N, nv)`` planned joint accelerations
            (``lqt.solve(method="discrete")``'s ``sol.u``: ``u_N`` repeats ``u_{N-1}``).

    Returns:
        ``tau_k = M(q_k) u_k + b(q_k, q'_k)``, ``k < N``: with one MJX step per sample it moves
        the arm's acceleration to the plan's ``u_k`` at every sample (the positions then drift
        from the plan's by the difference of Euler and the plan's zero-order hold; iLQT
        corrects that).

    Raises:
        ValueError: a plant that is not joint-space computed torque, or shapes that disagree.
    """
    if getattr(plant, "space", None) != "joint":
        raise ValueError("plant must be a computed_torque_plant with space='joint', got "
                         f"{type(plant).__name__}")
    x, u = jnp.asarray(x), jnp.asarray(u)
    nv = plant.model.nv
    if x.ndim < 2 or x.shape[-1] != 2 * nv:
        raise ValueError(f"x must have shape (..., N+1, {2 * nv}) (states [q; q'] of the "
                         f"{nv}-joint arm), got {x.shape}")
    n = x.shape[-2] - 1
    if u.shape[-1:] != (nv,) or u.shape[-2] not in (n, n + 1):
        raise ValueError(f"u must have shape (..., {n}, {nv}) or (..., {n + 1}, {nv}) (joint "
                         f"accelerations of the plan, x has N = {n}), got {u.shape}")
    return _sample_torque(plant, x[..., :n, :], u[..., :n, :])


#: jitted as ``torque_limits._evaluate`` is: MJX evaluated eagerly under ``vmap`` dispatches op
#: by op (N = 40 on a loaded CPU: 41 s eager, 6 s compiled).
_sample_torque = jax.jit(sample_torque)
