"""Controllers for the MJX plants: the LQT solution and the paper's §6 laws as sampled laws.

* :func:`lqt_controller` / :func:`lqt_track` -- the §5 pipeline for computed torque: weights ->
  ``lqt.solve`` on the double integrator the loop makes of the arm (:func:`tracking_system`) ->
  ``AffineController`` -> ``mjx_plants.rollout``; differentiable end to end.
* :func:`servo_controller` -- the §6 laws of :mod:`lqtjax.laws` on every joint of the hydraulic
  arm (P gain on the measured q, feedforward from h or r).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from jax import Array
from jax.typing import ArrayLike

from lqtjax import laws
from lqtjax.core.solve import Solution, feedforward, solve
from lqtjax.core.weights import Weights
from lqtjax.mjx.plants import (
    TR400_JOINTS,
    AffineController,
    ComputedTorquePlant,
    HydraulicPlant,
    ModelLike,
    Rollout,
    load_model,
    rollout,
    substeps,
)
from lqtjax.plants import systems

#: The §6 laws of :mod:`lqtjax.laws` that :func:`servo_controller` applies to every joint.
SERVO_LAWS = {
    "p": "(44) P feedback",
    "velocity_ff": "(46) P feedback + velocity feedforward",
    "lqt_simplified": "(41)-(43) P feedback + LQT feedforward, simplified model (39)",
    "lqt_full": "(47) P feedback + sub-optimal h of the full model (7)-(9)",
}


def joint_dof(model: ModelLike, joint: str) -> int:
    """The dof index (column of ``q``) of the hinge or slide joint named ``joint``."""
    m = load_model(model)
    jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
    if jid < 0:
        names = [m.joint(i).name for i in range(m.njnt)]
        raise ValueError(f"model has no joint named {joint!r} (joints: {names})")
    return int(m.jnt_dofadr[jid])


def _check_reference(plant, reference: Array, what: str) -> None:
    m = plant.io_shape().m
    if reference.ndim != 2 or reference.shape[1] != m:
        coords = f"task axes {plant.task_axes}" if getattr(plant, "space", "") == "task" else "q"
        raise ValueError(
            f"{what} must have shape (N+1, {m}) for this arm ({plant.model.nv} joints, tracked "
            f"coordinates {coords}; vmap for a batch), got {reference.shape}"
        )


def tracking_system(plant: ComputedTorquePlant) -> systems.LinearSystem:
    """The linear model (3)-(4) the computed-torque loop makes of the arm: one double
    integrator per joint (``space="joint"``) or task axis (``"task"``), state ``[y; y']``."""
    return systems.double_integrator(plant.io_shape().m)


def tracking_state(plant: ComputedTorquePlant, q: ArrayLike, qd: ArrayLike | None = None) -> Array:
    """The state ``[y; y']`` ``(2 m,)`` of :func:`tracking_system` at the joint state ``(q, q')``:
    ``[q; q']`` in joint space, ``[p; J q']`` along ``task_axes`` in task space."""
    dtype = plant.data.qpos.dtype
    q = jnp.asarray(q, dtype)
    qd = jnp.zeros_like(q) if qd is None else jnp.asarray(qd, dtype)
    return plant.measure(plant.forward(q, qd), q, qd)[0]


def lqt_controller(sol: Solution, period: float, *, stride: int = 1) -> AffineController:
    """The sampled LQT law ``u_k = G_k x_k + f_k`` (13), ``f = u - G x``, of one solution.

    ``sol`` from ``lqt.solve`` on :func:`tracking_system` (gains ``(N+1, m, n)``, trajectory
    ``(..., N+1, n)``). With ``method="discrete"`` (the exact zero-order-hold problem, the natural
    choice for a sampled controller) ``sol.G[N]`` and ``sol.u[N]`` repeat sample ``N-1``; the
    controller's last sample then gives ``u_N = u_{N-1} + G_{N-1} (y_N - x_N)``, which only
    :func:`rollout`'s final row reports (the horizon ends there). ``stride > 1`` samples a
    solution computed on a finer grid (``period = stride * dt`` of the solve; N must be a
    multiple of ``stride``) -- sensible for ``method="continuous"`` only.
    """
    n = sol.G.shape[0] - 1
    if not isinstance(stride, int) or stride < 1 or n % stride:
        raise ValueError(f"stride must be a positive int dividing N = {n}, got {stride!r}")
    ff = feedforward(sol)[..., ::stride, :]
    return AffineController(sol.G[::stride], ff, float(period))


def lqt_track(
    plant: ComputedTorquePlant,
    weights: Weights,
    reference: ArrayLike,
    q0: ArrayLike,
    qd0: ArrayLike | None = None,
    *,
    period: float,
    method: str = "discrete",
    horizon: str = "finite",
) -> tuple[Solution, Rollout]:
    """The §5 pipeline: ``lqt.solve`` -> :func:`lqt_controller` -> :func:`rollout`.

    The solve runs on the controller grid ``t_k = k * period`` from the measured initial state
    (:func:`tracking_state` of ``(q0, qd0)``); the arm steps at ``plant.dt``. Differentiable in
    ``weights`` and ``reference`` (jit, vmap, grad and jvp compose; vmap for a batch).

    Args:
        plant: a :func:`computed_torque_plant` (joint or task space).
        weights: ``Weights(Q, P, S)`` per tracked coordinate (scalars or ``(m,)`` diagonals).
        reference: ``(N+1, m)`` samples of the tracked coordinates at ``k * period``.
        q0, qd0: ``(nv,)`` initial joint state.
        period: controller period in s, an integer multiple of ``plant.dt``.
        method, horizon: as ``lqt.solve``.

    Returns:
        ``(sol, out)``: the ideal linear solution (``N+1`` samples) and the MJX
        :class:`Rollout` (``N period / dt + 1`` rows; sample ``k`` is row ``k period / dt``).
    """
    if not isinstance(plant, ComputedTorquePlant):
        raise TypeError(f"lqt_track needs a computed_torque_plant, got {type(plant).__name__}")
    substeps(period, plant.dt)
    reference = jnp.asarray(reference)
    _check_reference(plant, reference, "reference")
    x0 = tracking_state(plant, q0, qd0)
    sol = solve(tracking_system(plant), weights, reference, float(period), x0, method=method,
                horizon=horizon)
    return sol, rollout(plant, lqt_controller(sol, period), q0, qd0)


def controller_from_laws(joint_laws, period: float) -> AffineController:
    """The arm's independent-joint controller from one ``laws.SampledLaw`` per joint (feedback
    ``(1, 1)``, feedforward ``(M+1, 1)``), given as a sequence or stacked (``(nv, 1, 1)``,
    ``(nv, M+1, 1)``): diagonal gains ``(M+1, nv, nv)`` on ``q``, feedforward ``(M+1, nv)``."""
    if isinstance(joint_laws, laws.SampledLaw):  # stacked along a leading joint axis
        fb, ff = joint_laws.feedback.reshape(-1), joint_laws.feedforward[..., 0].T
    else:
        fb = jnp.stack([jnp.reshape(law.feedback, ()) for law in joint_laws])
        ff = jnp.concatenate([jnp.reshape(law.feedforward, (-1, 1)) for law in joint_laws], 1)
    gains = jnp.broadcast_to(jnp.diag(fb), (ff.shape[0], fb.shape[0], fb.shape[0]))
    return AffineController(gains, ff, float(period))


def servo_controller(
    plant: HydraulicPlant,
    reference: ArrayLike,
    servos=TR400_JOINTS,
    law: str = "lqt_simplified",
    *,
    period: float = 1e-2,
    weights: Weights | None = None,
) -> AffineController:
    """Independent joint control (§6) of every joint of a hydraulic arm: ``v_i = -Kp_i q_i + f_i``.

    Each joint ``i`` gets the :mod:`lqtjax.laws` law ``law`` (see :data:`SERVO_LAWS`) for its own
    servo ``servos[i]`` (``laws.ServoParams``: ``omega_h, zeta, K`` of (7)-(9) and ``kp``) and
    reference column; the gains act on the measured ``q`` only, the feedforward comes from ``h``
    (LQT laws) or ``r, r'`` (P laws). The controller knows nothing of the coupling, gravity or
    the configuration-dependent inertia that :func:`rollout` simulates.

    Args:
        plant: a :func:`hydraulic_plant` with ``measurement="position"``.
        reference: ``(N+1, nv)`` joint references on the plant grid ``k * plant.dt``.
        servos: ``nv`` ``laws.ServoParams``, the design model of each joint.
        law: a key of :data:`SERVO_LAWS`.
        period: controller period in s (the TR400's 100 Hz: 0.01), a multiple of ``plant.dt``
            that divides the reference's duration.
        weights: optional (40) weights ``Q, P`` (scalars or ``(nv,)``); every law then uses
            ``Kp_i = sqrt(Q_i / P_i)``, the ARE gain of (39)-(40) (the laws depend on the
            weights only through this ratio; ``Q = Kp^2, P = 1`` is the paper's choice).
            Default: the ``kp`` of ``servos``.

    Returns:
        :class:`AffineController` with gains ``(M+1, nv, nv)``, ``M = N dt / period``.
    """
    if not isinstance(plant, HydraulicPlant) or plant.measurement != "position":
        raise ValueError("servo_controller needs a hydraulic_plant with measurement='position'")
    if law not in SERVO_LAWS:
        raise ValueError(f"law must be one of {sorted(SERVO_LAWS)}, got {law!r}")
    nv, r = plant.model.nv, jnp.asarray(reference)
    _check_reference(plant, r, "reference")
    if len(servos) != nv:
        raise ValueError(f"servos must give one laws.ServoParams per joint ({nv}), got {servos!r}")
    substeps(period, plant.dt)
    servos = laws.ServoParams(*(jnp.asarray([s[i] for s in servos], r.dtype) for i in range(4)))
    if weights is not None:
        if any(jnp.ndim(w) > 1 for w in weights[:2]):
            raise ValueError(f"weights.Q and weights.P must be scalars or ({nv},) per joint")
        ratio = jnp.broadcast_to(jnp.asarray(weights.Q) / jnp.asarray(weights.P), (nv,))
        servos = servos._replace(kp=jnp.sqrt(ratio))
    dt, kw = plant.dt, {"control_rate": 1.0 / period}
    make = {
        "p": lambda r, s: laws.p_feedback_law(r, dt, s.kp, **kw),
        "velocity_ff": lambda r, s: laws.velocity_feedforward_law(r, dt, s.kp, s.K, **kw),
        "lqt_simplified": lambda r, s: laws.lqt_simplified_law(r, dt, s.kp, s.K, **kw),
        "lqt_full": lambda r, s: laws.lqt_full_model_law(r, dt, s, **kw),
    }[law]
    # one trace for all joints (vmapped over the joint axis), not one per joint
    joint_laws = jax.vmap(make, in_axes=(1, 0))(r[:, :, None], servos)
    return controller_from_laws(joint_laws, period)
