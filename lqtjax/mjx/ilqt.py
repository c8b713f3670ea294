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

**The hydraulic arm** (:func:`hydraulic_step`): ``x = [q; q'; p_L]`` ``(3 nv,)`` with the load
pressures (5)-(6), ``u`` the valve commands ``(nv,)``, the arithmetic of
:class:`~lqtjax.mjx.plants.HydraulicPlant`'s rollout (its ``evaluate`` and ``integrate``).
:func:`hydraulic_warm_start` takes the valve commands that a §6 controller (P feedback plus the
feedforward of the linear servo model's LQT plan, :func:`lqtjax.mjx.control.servo_controller`)
applies in its own MJX rollout: replayed open loop through :func:`hydraulic_step` they give that
rollout again, so iLQT starts from the linear law's trajectory on the arm (its cost at
iteration 0 is the law's). Valve limits go to ``lqt.ilqt`` as ``u_limits=valve_limits(plant)``
with ``hydraulic_step(plant, period, saturate=False)``::

    plant = mp.hydraulic_plant("hydraulic_arm", site=None, u_max=1.0)
    ctrl = mc.servo_controller(plant, r_fine, law="lqt_simplified", period=0.01)
    v0 = mi.hydraulic_warm_start(plant, ctrl, r_fine[0])       # (N, 3) valve commands
    x0 = mi.hydraulic_state(plant, r_fine[0])                  # (9,), holding pressures
    step = mi.hydraulic_step(plant, 0.01, saturate=False)      # build once
    sol = lqt.ilqt(step, lqt.Weights(Q=0.01 * kp**2, P=0.01, S=None), r_fine[::10], x0, v0,
                   output=mi.joint_output(plant), u_limits=mi.valve_limits(plant))
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.mjx.load import ModelLike
from lqtjax.mjx.plants import (
    AffineController,
    HydraulicPlant,
    MJXPlant,
    PlantState,
    computed_torque_plant,
    rollout,
    substeps,
)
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
    """``D = [I 0]``: the joint positions of the state (``ilqt``'s ``output``): ``(nv, 2 nv)``
    for ``x = [q; q']`` (:func:`torque_step`), ``(nv, 3 nv)`` for a hydraulic plant's ``x = [q;
    q'; p_L]`` (:func:`hydraulic_step`)."""
    nv = _arm(arm)[0].nv
    return jnp.eye(nv, (3 if isinstance(arm, HydraulicPlant) else 2) * nv)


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


# ------------------------------------------------------------------------------ hydraulics
def _hydraulic(plant, what: str = "plant") -> HydraulicPlant:
    if not isinstance(plant, HydraulicPlant):
        raise ValueError(f"{what} must be a lqtjax.mjx.plants.hydraulic_plant, got "
                         f"{type(plant).__name__}")
    return plant


def hydraulic_step(plant: HydraulicPlant, period: float | None = None, *,
                   saturate: bool = True) -> Callable[[Array, Array], Array]:
    """``step(x (3 nv,), u (nv,)) -> x_next (3 nv,)``: ``period / dt`` steps of a hydraulic arm.

    ``x = [q; q'; p_L]`` (joint positions, velocities, load pressures (5)-(6)); ``u`` the valve
    commands, held over the period. Each step is the plant's own ``evaluate`` (MJX forward pass,
    ``tau = D_m p_L``, the valve clipped at ``u_max``) and ``integrate`` (Euler for the arm, the
    exact exponential step of (5)): :func:`lqtjax.mjx.plants.rollout` of the same held commands
    gives the same numbers.

    Args:
        plant: a :func:`lqtjax.mjx.plants.hydraulic_plant` (its model, servo parameters, ``dt``
            and ``u_max``; ``site=None`` saves the site's kinematics, which the step does not
            use).
        period: the plan's step in s, a positive multiple of ``plant.dt`` (default ``dt``).
        saturate: clip ``u`` at the plant's ``u_max`` as its rollout does. ``False`` leaves the
            clip out: pass it with ``lqt.ilqt(..., u_limits=valve_limits(plant))``, whose
            iterates stay inside the limits, where both agree; at a limit the clip's derivative
            is JAX's tie value 0.5, which would halve the valve's effect in the linearisation.

    Returns:
        The step function, computing in the plant's dtype promoted with ``x``'s (a float64
        plant steps a float32 ``x`` in float64; ``lqt.ilqt`` casts back). Build it once per
        plant and period and pass the same object to every :func:`lqtjax.ilqt` call: the
        compiled solve is keyed on it.

    Raises:
        ValueError: ``plant`` not a hydraulic plant, ``period`` not a positive multiple of
            ``dt``; the step itself: ``x`` not ``(3 nv,)`` or ``u`` not ``(nv,)``.
    """
    plant = _hydraulic(plant)
    if not saturate and plant.u_max is not None:
        plant = dataclasses.replace(plant, u_max=None)
    n_sub = 1 if period is None else substeps(period, plant.dt)
    nv = plant.model.nv
    m, n_meas, _ = plant.io_shape()

    def step(x: Array, u: Array) -> Array:
        if jnp.shape(x) != (3 * nv,) or jnp.shape(u) != (nv,):
            raise ValueError(f"hydraulic step: x must have shape ({3 * nv},) ([q; q'; p_L] of "
                             f"the {nv}-joint arm) and u ({nv},) (valve commands), got "
                             f"{jnp.shape(x)} and {jnp.shape(u)}")
        dtype = jnp.promote_types(jnp.result_type(x), plant.data.qpos.dtype)  # the plant's
        x, u = jnp.asarray(x, dtype), jnp.asarray(u, dtype)
        gain = jnp.zeros((m, n_meas), dtype)  # u = 0 y + u: the command itself

        def one(_, s):
            _, qacc, v = plant.evaluate(s, gain, u, u, True)
            return plant.integrate(s, qacc, v)

        s = jax.lax.fori_loop(0, n_sub, one, PlantState(x[:nv], x[nv:2 * nv], x[2 * nv:]))
        return jnp.concatenate([s.q, s.qd, s.actuator])

    return step


def hydraulic_state(plant: HydraulicPlant, q: ArrayLike, qd: ArrayLike | None = None,
                    pressure: ArrayLike | None = None) -> Array:
    """``x = [q; q'; p_L]`` ``(..., 3 nv)`` of :func:`hydraulic_step` from joint states
    ``(..., nv)``.

    ``qd`` defaults to zeros, ``pressure`` to the holding pressure at ``(q, q')`` (the default of
    the plant's rollout, ``q''(0) = 0``).

    Raises:
        ValueError: ``plant`` not a hydraulic plant, or ``q``, ``qd``, ``pressure`` not
            ``(..., nv)``.
    """
    plant = _hydraulic(plant)
    nv, dtype = plant.model.nv, plant.data.qpos.dtype
    q = jnp.asarray(q, dtype)
    if q.ndim < 1 or q.shape[-1] != nv:
        raise ValueError(f"q must have shape (..., {nv}) (the arm has nv={nv}), got {q.shape}")
    qd = jnp.zeros_like(q) if qd is None else jnp.asarray(qd, dtype)
    for name, a in (("qd", qd), ("pressure", pressure)):
        if a is not None and jnp.shape(a) != q.shape:
            raise ValueError(f"{name} must have the shape of q {q.shape}, got {jnp.shape(a)}")

    p = None if pressure is None else jnp.asarray(pressure, dtype)
    return _initial_states(plant, q, qd, p)


def hydraulic_warm_start(plant: HydraulicPlant, controller: AffineController, q0: ArrayLike,
                         qd0: ArrayLike | None = None, pressure0: ArrayLike | None = None
                         ) -> Array:
    """The valve commands ``(Nc, nv)`` that ``controller`` applies in its MJX rollout.

    Args:
        plant: a :func:`lqtjax.mjx.plants.hydraulic_plant`.
        controller: the sampled law with gains ``(Nc+1, nv, n_meas)``, e.g. the §6 law of the
            linear servo model's LQT plan (:func:`lqtjax.mjx.control.servo_controller`:
            ``v_k = -Kp q_k + f_k``).
        q0, qd0, pressure0: ``(nv,)`` initial state, as :func:`lqtjax.mjx.plants.rollout`.

    Returns:
        ``v_k`` (clipped at ``u_max``, as applied), ``k < Nc``: through :func:`hydraulic_step`
        with ``controller.period`` from :func:`hydraulic_state` of the same initial state they
        reproduce the closed-loop rollout at the samples. One MJX rollout (jitted).

    Raises:
        ValueError / TypeError: a plant that is not hydraulic, shapes as
            :func:`lqtjax.mjx.plants.rollout`.
    """
    plant = _hydraulic(plant)
    if not isinstance(controller, AffineController):
        raise TypeError(f"controller must be an AffineController, got "
                        f"{type(controller).__name__}")
    n_sub = substeps(controller.period, plant.dt)
    out = _rollout(plant, controller, q0, qd0, pressure0)
    n = controller.feedforward.shape[0] - 1
    return out.u[: n * n_sub : n_sub]  # row j n_sub holds the command of sample j


def valve_limits(plant: HydraulicPlant) -> tuple[Array, Array] | None:
    """``(-u_max, u_max)``, each ``(nv,)``, the plant's valve limits for ``lqt.ilqt``'s
    ``u_limits`` (None where the plant has none)."""
    plant = _hydraulic(plant)
    if plant.u_max is None:
        return None
    hi = jnp.full((plant.model.nv,), plant.u_max, plant.data.qpos.dtype)
    return -hi, hi


@jax.jit
def _initial_states(plant: HydraulicPlant, q: Array, qd: Array, pressure: Array | None) -> Array:
    """:func:`hydraulic_state` of ``(..., nv)`` joint states (jitted as :data:`_sample_torque`)."""
    def one(q, qd, *p):
        s = plant.initial_state(q, qd, *(p or (None,)))
        return jnp.concatenate([s.q, s.qd, s.actuator])

    f, args = one, (q, qd) + (() if pressure is None else (pressure,))
    for _ in range(q.ndim - 1):
        f = jax.vmap(f)
    return f(*args)


#: jitted as :data:`_sample_torque`; ``jax.jit(mp.rollout)`` elsewhere shares its compiles
_rollout = jax.jit(rollout)
