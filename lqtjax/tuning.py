"""Tuning the LQT weights by gradient descent through closed-loop rollouts.

The paper sets its weights by hand (§5: ``q_ii = 1e4, p_ii = 1``; §6: ``Q = Kp^2, P = 1``). Here
they are tuned: the per-axis log-weights (:class:`TuningParams`) go through ``lqt.solve``
(15)-(19), the sampled law (13) and a batch of simulated rollouts into a scalar loss
(:class:`Objective`: tracking error, effort and smooth penalties on the actuator limits), and
``optax`` descends its gradient.

A *problem* is a small NamedTuple of pure functions (:class:`TuningProblem`, optax-style), made
by a factory for each plant:

* :func:`linear_problem` -- no MJX: the ideal closed loop of a linear model is the optimal
  trajectory (19) itself (the double integrator (3)-(4) for computed torque); fast starts.
* :func:`computed_torque_problem` -- an MJX arm under computed torque, joint (2) or task space
  (§5), with joint torque limits.
* :func:`hydraulic_problem` -- an MJX hydraulic arm (5)-(6) under independent joint P control
  (47) with the LQT feedforward of the simplified model (39)-(43), with valve and pressure limits.

:func:`tune` runs the optimiser (jit-compiled step, forward or reverse mode, early stopping,
history); :func:`evaluate` and :func:`compare` score weights on held-out references.
:func:`tune`, :func:`value_and_grad` and :func:`evaluate` are the entry points that jit (cached
per problem, mask and shapes); the problems' functions are pure and never jit.

Example (the §5 arm, torque limits, forward mode chosen for 2 trainable weights)::

    plant = lqt.mjx_plants.computed_torque_plant("two_link", space="task")
    problem = tuning.computed_torque_problem(plant, tau_max=(20.0, 5.0))
    only_q = tuning.TuningParams(log_q=True, log_p=False)   # Q/P is all that matters
    res = tuning.tune(problem, problem.init(), train, steps=50, trainable=only_q)
    tuning.compare(problem, held_out, {"paper": problem.init(), "tuned": res})
"""

from __future__ import annotations

import functools
import hashlib
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array
from jax.flatten_util import ravel_pytree
from jax.typing import ArrayLike

from lqtjax.solve import solve
from lqtjax.systems import LinearSystem, double_integrator
from lqtjax.weights import Weights

#: ``mode="auto"`` uses forward mode (``jax.jacfwd``) up to this many trainable scalars, reverse
#: mode (``jax.grad``) above. Forward mode costs one primal plus one tangent per parameter and
#: stores nothing; reverse mode costs a fixed multiple of the primal and stores the rollout.
#: Measured on the 2-link MJX arm (8 references, 2 s at 1 kHz, float64, 2 CPU cores): jacfwd
#: 0.32 / 0.61 / 0.88 / 2.5 s for 4 / 8 / 16 / 32 parameters, grad 0.97 s; compile 23 s vs 38 s.
FORWARD_MAX_PARAMS = 16
MODES = ("auto", "forward", "reverse")
#: The hand-set weights of §5: ``q_ii = 1e4, p_ii = 1, s_ii = 0`` (a 10 rad/s closed loop).
PAPER_WEIGHTS = Weights(Q=1e4, P=1.0)


# ----------------------------------------------------------------------------- parameters
class TuningParams(NamedTuple):
    """Per-axis log-weights, so that every weight stays positive (a pytree; tune any subset).

    Attributes:
        log_q: ``(p,)`` log of diag Q (12), one per tracked coordinate.
        log_p: ``(m,)`` log of diag P. The LQT solution depends on the weights only through
            ``Q / P`` and ``S / P``, so ``log_q`` and ``log_p`` are redundant: freeze one.
        log_s: ``(p,)`` log of diag S, or None (S = 0, not tuned).
        log_kp: ``(nv,)`` log of the P-controller gains Kp (hydraulic laws), or None.
    """

    log_q: Array
    log_p: Array
    log_s: Array | None = None
    log_kp: Array | None = None


def _diag(w, size: int, name: str, dtype=None) -> Array:
    w = jnp.asarray(w, jnp.result_type(float) if dtype is None else dtype)
    if w.ndim == 2 and w.shape == (size, size):
        if not np.allclose(np.asarray(w), np.diag(np.diag(np.asarray(w)))):
            raise ValueError(f"weights.{name} must be diagonal to be tuned per axis")
        w = jnp.diag(w)
    if w.ndim > 1 or w.shape not in ((), (size,)):
        raise ValueError(f"weights.{name} must be a scalar or a ({size},) diagonal, got {w.shape}")
    if not np.all(np.asarray(w) > 0):
        raise ValueError(f"weights.{name} must be positive to take its log, got {w}")
    return jnp.log(jnp.broadcast_to(w, (size,)))


def init_params(weights: Weights, n_outputs: int, n_inputs: int | None = None, *,
                kp: ArrayLike | None = None, n_joints: int | None = None,
                dtype=None) -> TuningParams:
    """:class:`TuningParams` from ``lqt.Weights`` (scalars, diagonals or diagonal matrices).

    Args:
        weights: ``Weights(Q, P, S)``; ``S = None`` gives ``log_s = None``.
        n_outputs: ``p`` (size of Q, S); n_inputs: ``m`` (size of P; default ``p``).
        kp: optional P gains (scalar or ``(n_joints,)``); n_joints: default ``n_outputs``.
        dtype: floating dtype (default JAX's default float).
    """
    m = n_outputs if n_inputs is None else n_inputs
    log_s = None if weights.S is None else _diag(weights.S, n_outputs, "S", dtype)
    log_kp = None if kp is None else _diag(kp, n_joints or n_outputs, "kp", dtype)
    return TuningParams(_diag(weights.Q, n_outputs, "Q", dtype), _diag(weights.P, m, "P", dtype),
                        log_s, log_kp)


def to_weights(params: TuningParams) -> Weights:
    """The ``lqt.Weights`` (diagonal vectors) of ``params``."""
    s = None if params.log_s is None else jnp.exp(params.log_s)
    return Weights(jnp.exp(params.log_q), jnp.exp(params.log_p), s)


def to_kp(params: TuningParams) -> Array | None:
    """The P gains ``Kp`` of ``params`` (None if it has none)."""
    return None if params.log_kp is None else jnp.exp(params.log_kp)


def _check_params(params, p: int, m: int, nv: int | None, where: str) -> None:
    """Shape checks (trace time): a clear error for a parameter pytree that does not fit."""
    if not isinstance(params, TuningParams):
        raise ValueError(f"params must be a lqtjax.tuning.TuningParams, got "
                         f"{type(params).__name__}")
    want = {"log_q": (p,), "log_p": (m,), "log_s": (p,), "log_kp": (nv,)}
    for name, shape in want.items():
        leaf = getattr(params, name)
        if name == "log_kp" and (leaf is None) != (nv is None):
            need = "needs params.log_kp" if nv is not None else "has no Kp: params.log_kp must be"
            raise ValueError(f"the {where} problem {need} {shape if nv else 'None'}")
        if leaf is not None and jnp.shape(leaf) != shape:
            raise ValueError(f"params.{name} must have shape {shape} for the {where} problem "
                             f"(p={p} outputs, m={m} inputs), got {jnp.shape(leaf)}")


# ----------------------------------------------------------------------------- the loss
class Objective(NamedTuple):
    """Weights and shape of the tuning loss (per reference, averaged over the batch).

    ``total = rms * RMS + peak * PEAK + effort * EFFORT + limits * PENALTY`` with

    * ``RMS`` -- root mean square over time of the tracking-error norm ``|r - y|`` (units of r);
    * ``PEAK`` -- a smooth peak of ``|r - y|``: the power mean ``(mean_t |e|^k)^(1/k)``,
      ``k = peak_order``, which lies between the RMS (``k = 2``) and the maximum (``k -> inf``)
      and is differentiable everywhere (a log-sum-exp would need a temperature in units of e);
    * ``EFFORT`` -- RMS of the control relative to its limit (torque / tau_max, valve / u_max;
      for an unlimited linear model the control itself);
    * ``PENALTY`` -- ``sum_i PEAK_t(phi(|x_i| / x_max_i - 1))`` summed over the limited
      signals and their components ``i``: the smooth peak (the same power mean) of the
      relative excess, ``phi(z) = softness * softplus(z / softness)`` a smooth ``max(z, 0)``.
      A peak, not a mean over time, so that a short violation costs as much in a long
      trajectory as in a short one. ``phi`` is a smooth hinge, linear above the limit, so the
      optimum does not creep over the limit as with a quadratic penalty; it is slightly
      positive below, which keeps a margin of a few ``softness``.

    The defaults suit tracking errors of millimetres to centimetres (metres or radians); the
    loss is in the units of the reference, the penalty is relative.
    """

    rms: float = 1.0
    peak: float = 1.0
    effort: float = 0.0
    limits: float = 3.0
    peak_order: float = 8.0
    softness: float = 0.02


class LossTerms(NamedTuple):
    """The loss and its parts (scalars; as ``(steps,)`` arrays in a history).

    Attributes:
        total: the loss. rms, peak, effort, penalty: the :class:`Objective` terms (unweighted).
        max_error: the largest ``|r - y|`` (hard maximum; diagnostic, not in ``total``).
        limit_ratio: the largest ``|x| / x_max`` over all limited signals (``<= 1``: within the
            limits; 0 without limits; diagnostic, not in ``total``).
    """

    total: Array
    rms: Array
    peak: Array
    effort: Array
    penalty: Array
    max_error: Array
    limit_ratio: Array


def _power_mean(e2: Array, order: float) -> Array:
    """``(mean_t e2^(k/2))^(1/k)`` per reference ``(B,)``; scaled by the (constant) maximum,
    which leaves value and gradient unchanged (1-homogeneous) and avoids under/overflow."""
    top = jax.lax.stop_gradient(jnp.max(e2, axis=-1, keepdims=True))
    top = jnp.where(top > 0, top, 1.0)
    mean = jnp.mean((e2 / top) ** (order / 2), axis=-1)
    safe = jnp.where(mean > 0, mean, 1.0)  # all zero (e.g. far below a limit): 0, gradient 0
    return jnp.where(mean > 0, jnp.sqrt(top[..., 0]) * safe ** (1 / order), 0.0)


def loss_terms(error: Array, limited, effort, objective: Objective | None = None) -> tuple:
    """The :class:`Objective` of a batch: ``(total, LossTerms)``.

    Args:
        error: ``(B, T, p)`` tracking errors ``r - y``.
        limited: sequence of ``(x (B, T', k), x_max (k,))``: signals with limits ``|x| <= x_max``.
        effort: sequence of ``(x (B, T', k), scale (k,))`` entering the effort term.
        objective: :class:`Objective`.
    """
    objective = Objective() if objective is None else objective
    e2 = jnp.sum(error**2, axis=-1)
    rms = jnp.mean(jnp.sqrt(jnp.mean(e2, axis=-1)))
    peak = jnp.mean(_power_mean(e2, objective.peak_order))
    zero = jnp.zeros((), error.dtype)
    eff, pen, ratio = zero, zero, zero
    for x, scale in effort:
        eff = eff + jnp.mean(jnp.sqrt(jnp.mean((x / scale) ** 2, axis=(-2, -1))))
    s = objective.softness
    for x, x_max in limited:
        z = jnp.abs(x) / x_max - 1.0
        excess = jnp.moveaxis(s * jax.nn.softplus(z / s), -1, -2)  # (B, k, T')
        pen = pen + jnp.mean(jnp.sum(_power_mean(excess**2, objective.peak_order), -1))
        ratio = jnp.maximum(ratio, jnp.max(z) + 1.0)
    total = objective.rms * rms + objective.peak * peak + objective.effort * eff
    total = total + objective.limits * pen
    terms = LossTerms(total, rms, peak, eff, pen, jnp.sqrt(jnp.max(e2)), ratio)
    return total, terms


class TuningProblem(NamedTuple):
    """A tuning problem: pure functions of ``(params, references)``; jit, vmap and grad compose.

    Attributes:
        init: ``() -> TuningParams``, the paper's hand-set parameters for this plant.
        loss: ``(params, references (B, N+1, p)) -> (total, LossTerms)``.
        simulate: ``(params, references) -> (Solution, Rollout | None)``: the LQT solution
            and the batched MJX rollout (None for a linear problem).
        controller: ``(params, references) -> (Solution, AffineController | None, q0)``: the
            LQT solution, the sampled law for ``mjx_plants.rollout`` (batched feedforward, shared
            gains) and the ``(B, nv)`` initial joint angles (None, None for a linear problem).
        check: ``(params, references) -> None``; raises ValueError for inputs that do not fit
            (called by :func:`tune` and :func:`evaluate` before they compile).
    """

    init: Callable[[], TuningParams]
    loss: Callable[[TuningParams, Array], tuple[Array, LossTerms]]
    simulate: Callable[[TuningParams, Array], tuple[Any, Any]]
    controller: Callable[[TuningParams, Array], tuple[Any, Any, Any]]
    check: Callable[[TuningParams, Array], None]


def _check_references(references, p: int, stride: int = 1) -> Array:
    r = jnp.asarray(references)
    if r.ndim != 3 or r.shape[-1] != p:
        raise ValueError(f"references must be a batch of shape (B, N+1, {p}), got {r.shape}")
    if r.shape[0] == 0:
        raise ValueError(f"references is an empty batch (shape {r.shape}); give B >= 1")
    n = r.shape[1] - 1
    if n < 1 or n % stride:
        raise ValueError(f"references have N = {n} plant steps; N must be a positive multiple "
                         f"of the {stride} plant steps per controller period")
    return r


def _problem(init, p, m, nv, stride, where, controller, rollout, terms) -> TuningProblem:
    def check(params, references):
        _check_params(params, p, m, nv, where)
        _check_references(references, p, stride)

    def control(params, references):
        check(params, references)
        return controller(params, references)

    def simulate(params, references):
        sol, ctrl, q0 = control(params, references)
        return sol, None if ctrl is None else rollout(ctrl, q0)

    def loss(params, references):
        return terms(params, references, *simulate(params, references))

    return TuningProblem(init, loss, simulate, control, check)


def _solve_extended(system, params, rc, dt, x0, extend: float, **kw):
    """``lqt.solve`` on ``rc (B, Nc+1, p)`` held at its last sample for ``extend`` s more, the
    solution cut back to ``Nc+1`` samples: the boundary conditions (16), (18) act after the end
    of the scored window, as for an arm that keeps holding the last point."""
    n, n_ext = rc.shape[1], round(extend / dt)
    if n_ext > 0:
        rc = jnp.concatenate([rc, jnp.repeat(rc[:, -1:], n_ext, axis=1)], axis=1)
    sol = solve(system, to_weights(params), rc, dt, x0, **kw)
    cut = {f: getattr(sol, f)[..., :n, :] for f in ("x", "u", "y", "h")}
    return sol._replace(t=sol.t[:n], G=sol.G[:n], R=sol.R[:n], **cut)


def _vec(x, size: int, name: str, dtype) -> Array | None:
    if x is None:
        return None
    v = jnp.asarray(x, dtype)
    if v.shape not in ((), (size,)) or not np.all(np.asarray(v) > 0):
        raise ValueError(f"{name} must be positive, a scalar or ({size},), got {x!r}")
    return jnp.broadcast_to(v, (size,))


def linear_problem(system: LinearSystem | None = None, *, dt: float, dof: int = 2,
                   u_max: ArrayLike | None = None, objective: Objective | None = None,
                   horizon: str = "finite", method: str = "continuous", extend: float = 0.0,
                   paper: Weights = PAPER_WEIGHTS) -> TuningProblem:
    """The ideal closed loop of a linear model: the optimal trajectory (19) from ``lqt.solve``.

    No MJX; the computed-torque arm with an exact model is the double integrator (3)-(4)
    (``system=None``: ``double_integrator(dof)``), so this gives fast starts. The trajectory
    starts at rest at the first reference sample (``lqt.rest_state``).

    Args:
        system: the linear model (default the double integrator).
        dt: reference sample period [s].
        dof: joints/axes of the default double integrator.
        u_max: optional limit on ``|u|`` (accelerations for computed torque), scalar or ``(m,)``.
        objective: :class:`Objective`; horizon, method: as ``lqt.solve``.
        extend: solve on the references held at their last sample this much longer [s] and
            score the given window only (removes the end effect of (16), (18) from the loss).
        paper: the hand-set weights returned by ``init`` (default §5: q = 1e4, p = 1).
    """
    system = double_integrator(dof) if system is None else system
    p, m = system.n_outputs, system.n_inputs
    u_lim = _vec(u_max, m, "u_max", system.A.dtype)

    def controller(params, r):
        x0 = jnp.einsum("np,bp->bn", jnp.linalg.pinv(system.D), r[:, 0])
        sol = _solve_extended(system, params, r, dt, x0, extend, method=method, horizon=horizon)
        return sol, None, None

    def terms(params, r, sol, _):
        lim = [] if u_lim is None else [(sol.u, u_lim)]
        return loss_terms(r - sol.y, lim, [(sol.u, 1.0 if u_lim is None else u_lim)], objective)

    init = functools.partial(init_params, paper, p, m, dtype=system.A.dtype)
    return _problem(init, p, m, None, 1, "linear", controller, None, terms)


# ----------------------------------------------------------------------------- MJX problems
def _stride(mp, plant, period) -> int:
    return mp._substeps(plant.dt if period is None else period, plant.dt)


def _batched_rollout(mp, plant, ctrl, q0):
    """One rollout per reference: batched feedforward and ``q0``, shared gains."""
    axes = mp.AffineController(None, 0, ctrl.period)
    return jax.vmap(lambda c, q: mp.rollout(plant, c, q), in_axes=(axes, 0))(ctrl, q0)


def _inverse_kinematics(mp, plant, target: Array, q_guess: Array, iters: int = 60) -> Array:
    """Joint angles ``(nv,)`` that put the site at ``target`` (task axes), from ``q_guess``:
    damped least-squares steps with the site Jacobian from MJX, towards a target that moves
    from the guess's site position to ``target`` over the first half of the iterations (a
    homotopy that keeps Newton away from the singularities a direct jump may cross)."""
    m, ax, body = plant.model, np.asarray(plant.task_axes), plant.model.site_bodyid[plant.site]
    eye = jnp.eye(len(ax), dtype=target.dtype)

    def site(q):
        d = mp.mjx.fwd_position(m, plant.data.replace(qpos=q))
        p = d.site_xpos[plant.site]
        return p[ax], mp.mjx.jac(m, d, p, body)[0].T[ax]

    def step(q, k):
        goal = start + jnp.minimum(1.0, (k + 1) / (iters // 2)) * (target - start)
        p, jac = site(q)
        dq = jac.T @ jnp.linalg.solve(jac @ jac.T + 1e-4 * eye, goal - p)
        return q + jnp.clip(dq, -0.3, 0.3), None

    start = site(q_guess)[0]
    q = jax.lax.scan(step, q_guess, jnp.arange(iters, dtype=target.dtype))[0]
    return jax.lax.stop_gradient(q)


def computed_torque_problem(plant, *, tau_max: ArrayLike, period: float | None = None,
                            objective: Objective | None = None, horizon: str = "finite",
                            method: str = "discrete", extend: float = 0.5,
                            q_guess: ArrayLike | None = None,
                            paper: Weights = PAPER_WEIGHTS) -> TuningProblem:
    """Tune the LQT law (33)-(38) on an MJX arm under computed torque, with torque limits.

    For each reference (tracked coordinates on the plant grid ``k * plant.dt``): ``lqt.solve``
    on the double integrator (3)-(4) per joint or task axis, on the controller grid
    ``k * period`` from rest at ``r_0``; the sampled law ``u_k = G_k y_k + f_k`` (13) with
    ``f = u - G x``; an MJX rollout from rest at ``r_0`` (inverse kinematics in task space);
    the loss on ``e = r - y`` and on the joint torques against ``|tau_i| <= tau_max_i``.

    Args:
        plant: from ``mjx_plants.computed_torque_plant`` (``space="joint"`` or ``"task"``).
        tau_max: joint torque limits [N m], scalar or ``(nv,)``.
        period: controller period (default ``plant.dt``), a multiple of ``plant.dt``.
        objective: :class:`Objective`; horizon, method: as ``lqt.solve`` (``"discrete"``: the
            exact zero-order-hold problem of the sampled law).
        extend: the LQT is solved on the references held at their last sample ``extend`` s
            longer (the arm goes on holding the end point), the rollout and the loss cover the
            given window only: the end effect of (16), (18) (gains and feedforward fading out
            at ``t_f``) stays out of the loss.
        q_guess: ``(nv,)`` start of the inverse kinematics (task space; default
            ``qpos0 + 0.5`` rad: away from the stretched-out singularity).
        paper: the hand-set weights returned by ``init`` (§5: q = 1e4, p = 1).
    """
    from lqtjax import mjx_plants as mp

    if not isinstance(plant, mp.ComputedTorquePlant):
        raise ValueError(f"plant must be a computed_torque_plant, got {type(plant).__name__}")
    nv = plant.model.nv
    p = nv if plant.space == "joint" else len(plant.task_axes)
    stride, per = _stride(mp, plant, period), plant.dt if period is None else float(period)
    dtype = plant.data.qpos.dtype
    tau_lim = _vec(tau_max, nv, "tau_max", dtype)
    guess = plant.model.qpos0 + 0.5 if q_guess is None else jnp.asarray(q_guess, dtype)
    ax = np.asarray(plant.task_axes)
    system = double_integrator(p, dtype)

    def controller(params, r):
        rc = r[:, ::stride]
        x0 = jnp.concatenate([rc[:, 0], jnp.zeros_like(rc[:, 0])], axis=-1)  # at rest at r_0
        sol = _solve_extended(system, params, rc, per, x0, extend, method=method,
                              horizon=horizon)
        ctrl = mp.AffineController.from_trajectory(sol.G, sol.x, sol.u, per)  # (13)
        if plant.space == "joint":
            return sol, ctrl, r[:, 0]
        return sol, ctrl, jax.vmap(lambda t: _inverse_kinematics(mp, plant, t, guess))(r[:, 0])

    def terms(params, r, sol, out):
        y = out.q if plant.space == "joint" else out.p[..., ax]
        return loss_terms(r - y, [(out.tau, tau_lim)], [(out.tau, tau_lim)], objective)

    init = functools.partial(init_params, paper, p, p, dtype=dtype)
    rollout = functools.partial(_batched_rollout, mp, plant)
    return _problem(init, p, p, None, stride, "computed-torque", controller, rollout, terms)


def hydraulic_problem(plant, *, period: float = 0.01, u_max: float = 1.0,
                      pressure_max: ArrayLike | None = None, kp: ArrayLike | None = None,
                      objective: Objective | None = None, method: str = "continuous",
                      extend: float = 0.5, bandwidth: float = 18.5) -> TuningProblem:
    """Tune P feedback plus LQT feedforward on an MJX hydraulic arm, with valve/pressure limits.

    Independent joint control (§6) measuring joint positions only: ``v_k = -Kp q_k + f_k``
    (47), ``f = u* + Kp x*`` with ``(x*, u*)`` the LQT solution of the simplified model (39)
    ``z' = K v`` per joint, infinite horizon (40), on the controller grid. With the paper's
    ``Q = Kp^2, P = 1`` the LQT gain is ``-Kp`` and ``f = -K h1``: exactly (41)-(43). Tuned,
    Q/P shapes the planned trajectory (corner rounding) and Kp the feedback, separately.

    Args:
        plant: from ``mjx_plants.hydraulic_plant`` with ``measurement="position"``; ``K`` of
            (39) per joint is ``-B / D`` of its servo parameters.
        period: controller period [s] (the TR400: 100 Hz), a multiple of ``plant.dt``.
        u_max: valve limit ``|u_v| <= u_max`` on the commanded (pre-saturation) valve signal.
        pressure_max: optional load-pressure limits (plant units), scalar or ``(nv,)``.
        kp: the hand-set P gains of ``init`` (default ``bandwidth / K``: servo bandwidth
            ``K Kp = 18.5 rad/s`` as TR400 joint 1); ``init`` uses ``Q = Kp^2, P = 1``.
        objective: :class:`Objective`; method: as ``lqt.solve``.
        extend: as :func:`computed_torque_problem` (here the end effect is (43), ``h1(t_f) = 0``:
            the feedforward of (41) fades to 0 over ``1 / (K Kp)`` s before ``t_f``).
    """
    from lqtjax import mjx_plants as mp

    if not isinstance(plant, mp.HydraulicPlant) or plant.measurement != "position":
        raise ValueError("plant must be a hydraulic_plant with measurement='position'")
    nv, stride, per = plant.model.nv, _stride(mp, plant, period), float(period)
    dtype = plant.data.qpos.dtype
    K = jnp.asarray(-plant.params.B / plant.params.D, dtype)
    kp0 = _vec(bandwidth / K if kp is None else kp, nv, "kp", dtype)
    p_lim = _vec(pressure_max, nv, "pressure_max", dtype)
    u_lim = _vec(u_max, nv, "u_max", dtype)
    system = LinearSystem(jnp.zeros((nv, nv), dtype), jnp.diag(K), jnp.eye(nv, dtype=dtype))

    def controller(params, r):
        rc = r[:, ::stride]
        sol = _solve_extended(system, params, rc, per, rc[:, 0], extend, method=method,
                              horizon="infinite")  # (39)-(43)
        gains = jnp.broadcast_to(-jnp.diag(to_kp(params)), (rc.shape[1], nv, nv))  # (47)
        return sol, mp.AffineController.from_trajectory(gains, sol.x, sol.u, per), r[:, 0]

    def terms(params, r, sol, out):
        ff = sol.u + to_kp(params) * sol.x  # f = u* + Kp x*
        valve = ff - to_kp(params) * out.q[:, ::stride]  # commanded, before any saturation
        lim = [(valve, u_lim)] + ([] if p_lim is None else [(out.pressure, p_lim)])
        return loss_terms(r - out.q, lim, [(valve, u_lim)], objective)

    def init():
        return init_params(Weights(kp0**2, 1.0), nv, nv, kp=kp0, dtype=dtype)

    rollout = functools.partial(_batched_rollout, mp, plant)
    return _problem(init, nv, nv, nv, stride, "hydraulic", controller, rollout, terms)


# ----------------------------------------------------------------------------- the optimiser
class TuneResult(NamedTuple):
    """What :func:`tune` returns.

    Attributes:
        params: the best :class:`TuningParams` (lowest loss seen); weights: as ``lqt.Weights``;
        kp: its P gains (or None).
        history: :class:`LossTerms` of NumPy ``(steps_run,)`` arrays, row k at the parameters
            after k updates.
        best_step: the row of ``history`` that ``params`` come from; best_loss: its loss.
        final_params: the parameters after the last update (not evaluated).
        mode: ``"forward"`` or ``"reverse"``; status: ``"completed"``, ``"early_stopped"`` or
        ``"non_finite"``; seconds: wall time including compilation.
        train_digests: fingerprints of the training references (see :func:`evaluate`).
    """

    params: TuningParams
    weights: Weights
    kp: Array | None
    history: LossTerms
    best_step: int
    best_loss: float
    final_params: TuningParams
    mode: str
    status: str
    seconds: float
    train_digests: frozenset


def gradient_mode(n_params: int, mode: str = "auto") -> str:
    """``"forward"`` or ``"reverse"`` for ``n_params`` trainable scalars (``mode="auto"``:
    forward up to :data:`FORWARD_MAX_PARAMS`, reverse above)."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if mode == "auto":
        return "forward" if n_params <= FORWARD_MAX_PARAMS else "reverse"
    return mode


def _mask(params, trainable) -> tuple[bool, ...]:
    leaves = jax.tree.leaves(params)
    if trainable is None:
        return (True,) * len(leaves)
    try:
        full = jax.tree.map(lambda t, p: jax.tree.map(lambda _: t, p), trainable, params)
    except (ValueError, TypeError) as err:
        raise ValueError(f"trainable must be a pytree of bools shaped like params (a prefix of "
                         f"{jax.tree.structure(params)}), got {trainable!r}") from err
    flags = jax.tree.leaves(full)
    if not all(isinstance(f, bool | np.bool_) for f in flags):
        raise ValueError(f"trainable must hold Python bools, got {trainable!r}")
    return tuple(bool(f) for f in flags)


def _split(leaves, mask):
    return ([x for x, m in zip(leaves, mask, strict=True) if m],
            [x for x, m in zip(leaves, mask, strict=True) if not m])


def _join(treedef, mask, train, frozen):
    it_t, it_f = iter(train), iter(frozen)
    return jax.tree.unflatten(treedef, [next(it_t) if m else next(it_f) for m in mask])


@functools.partial(jax.jit, static_argnames=("loss", "treedef", "mask", "mode"))
def _value_and_grad(train, frozen, references, *, loss, treedef, mask, mode):
    def f(tr):
        return loss(_join(treedef, mask, tr, frozen), references)

    if mode == "forward":  # one primal, one tangent per trainable scalar (vmapped)
        flat, unravel = ravel_pytree(train)

        def g(v):
            total, terms = f(unravel(v))
            return total, terms

        jac, terms = jax.jacfwd(g, has_aux=True)(flat)
        return terms, unravel(jac)
    (_, terms), grads = jax.value_and_grad(f, has_aux=True)(train)
    return terms, grads


@functools.partial(jax.jit, static_argnames=("optimizer",))
def _apply(grads, opt_state, train, *, optimizer):
    updates, opt_state = optimizer.update(grads, opt_state, train)
    return optax.apply_updates(train, updates), opt_state


class _Setup(NamedTuple):
    loss: Callable
    references: Array
    treedef: Any
    mask: tuple[bool, ...]
    train: list
    frozen: list
    mode: str


def _setup(problem, params, references, mode, trainable) -> _Setup:
    """Check the inputs of :func:`tune` / :func:`value_and_grad` and split the parameters."""
    loss, check = _loss_and_check(problem)
    references = _check_batch(references)
    if check is not None:
        check(params, references)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    mask = _mask(params, trainable)
    leaves, treedef = jax.tree.flatten(params)
    train, frozen = _split(leaves, mask)
    n_train = sum(int(np.size(x)) for x in train)
    if n_train == 0:
        raise ValueError("nothing to tune: trainable freezes every parameter")
    return _Setup(loss, references, treedef, mask, train, frozen, gradient_mode(n_train, mode))


def value_and_grad(problem: TuningProblem | Callable, params: TuningParams,
                   references: ArrayLike, *, mode: str = "auto",
                   trainable=None) -> tuple[LossTerms, TuningParams]:
    """The loss terms and the gradient of ``total`` with respect to ``params`` (jit-compiled,
    the function :func:`tune` steps with). Frozen leaves get zero gradients.

    Args: as :func:`tune`.

    Returns:
        ``(LossTerms, grads)`` with ``grads`` shaped like ``params``.
    """
    st = _setup(problem, params, references, mode, trainable)
    terms, grads = _value_and_grad(st.train, st.frozen, st.references, loss=st.loss,
                                   treedef=st.treedef, mask=st.mask, mode=st.mode)
    zeros = [jnp.zeros_like(x) for x in st.frozen]
    return terms, _join(st.treedef, st.mask, grads, zeros)


@functools.lru_cache(maxsize=16)
def _adam(learning_rate: float) -> optax.GradientTransformation:
    return optax.adam(learning_rate)  # cached: the same optimiser hits the jit cache


def digests(references: ArrayLike) -> tuple[str, ...]:
    """A fingerprint (SHA-1 of the float64 samples) of each reference of a batch."""
    r = np.asarray(references, np.float64)
    return tuple(hashlib.sha1(np.ascontiguousarray(x).tobytes()).hexdigest() for x in r)


def _check_batch(references) -> Array:
    references = jnp.asarray(references)
    if references.ndim < 1 or references.shape[0] == 0:
        raise ValueError(f"references is an empty batch (shape {references.shape}); give B >= 1")
    return references


def _loss_and_check(problem):
    if isinstance(problem, TuningProblem):
        return problem.loss, problem.check
    if callable(problem):
        return problem, None
    raise ValueError(f"problem must be a TuningProblem or a loss function, got {problem!r}")


class _Progress:
    """tqdm if installed (and wanted), else a line every ``every`` steps; nothing if quiet."""

    def __init__(self, steps: int, progress: bool, every: int):
        self.bar, self.on, self.every = None, progress, max(int(every), 1)
        if progress:
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self.bar = tqdm(total=steps, desc="tune", leave=True)

    def update(self, k: int, terms: LossTerms, best: float) -> None:
        if self.bar is not None:
            self.bar.set_postfix(loss=f"{float(terms.total):.4g}", best=f"{best:.4g}",
                                 refresh=False)
            self.bar.update(1)
        elif self.on and k % self.every == 0:
            print(f"step {k:5d}  loss {float(terms.total):.6g}  rms {float(terms.rms):.4g}  "
                  f"limit {float(terms.limit_ratio):.3f}  best {best:.6g}", flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def tune(problem: TuningProblem | Callable, params: TuningParams, references: ArrayLike, *,
         steps: int = 100, optimizer: optax.GradientTransformation | None = None,
         learning_rate: float = 0.05, mode: str = "auto", trainable=None,
         batch_size: int | None = None, seed: int = 0, patience: int | None = None,
         min_delta: float = 0.0, progress: bool = True, print_every: int = 10) -> TuneResult:
    """Minimise the problem's loss over the training ``references`` with optax.

    Each step evaluates the loss and its gradient at the current parameters (one jit-compiled
    function, cached across calls with the same problem, optimiser and mask) and applies one
    optimiser update. Deterministic: the same inputs and ``seed`` give the same history.

    Args:
        problem: a :class:`TuningProblem` (or a bare ``loss(params, references)``).
        params: the starting :class:`TuningParams` (e.g. ``problem.init()``, the paper's).
        references: ``(B, N+1, p)`` training references, ``B >= 1``.
        steps: maximum number of updates.
        optimizer: any ``optax.GradientTransformation`` (default ``optax.adam(learning_rate)``);
            ``optax.masked`` works too, but ``trainable`` also saves the gradient's cost.
        mode: ``"auto"`` (forward mode up to :data:`FORWARD_MAX_PARAMS` trainable scalars, else
            reverse), ``"forward"`` (``jax.jacfwd``) or ``"reverse"`` (``jax.grad``).
        trainable: a pytree prefix of ``params`` with bool leaves (e.g.
            ``TuningParams(log_q=True, log_p=False, log_s=None, log_kp=True)``); frozen leaves
            keep their values. Default: every leaf.
        batch_size: use a random minibatch of this many references per step (seeded); default
            the whole batch.
        seed: seed of the minibatch sampling.
        patience, min_delta: stop when the best loss has not improved by more than
            ``min_delta`` for ``patience`` steps (None: never).
        progress: show a tqdm bar if tqdm is installed, else print every ``print_every`` steps;
            False: quiet.

    Returns:
        :class:`TuneResult`.

    Raises:
        ValueError: on an unknown ``mode``, a ``trainable`` that does not match ``params``,
            nothing to train, a parameter pytree that does not fit the problem, an empty or
            misshapen batch, or a bad ``batch_size``.
    """
    start = time.perf_counter()
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    st = _setup(problem, params, references, mode, trainable)
    n_refs = st.references.shape[0]
    if batch_size is not None and not 1 <= batch_size <= n_refs:
        raise ValueError(f"batch_size must be an int in [1, {n_refs}], got {batch_size!r}")
    optimizer = _adam(float(learning_rate)) if optimizer is None else optimizer
    train, frozen = st.train, st.frozen
    opt_state = optimizer.init(train)
    key = jax.random.PRNGKey(seed)
    static = {"loss": st.loss, "treedef": st.treedef, "mask": st.mask, "mode": st.mode}
    rows, best, best_train, best_step, improved, status = [], math.inf, train, 0, 0, "completed"
    bar = _Progress(steps, progress, print_every)
    try:
        for k in range(steps):
            refs = st.references
            if batch_size is not None:  # a seeded minibatch of the training references
                perm = np.asarray(jax.random.permutation(jax.random.fold_in(key, k), n_refs))
                refs = refs[np.sort(perm[:batch_size])]
            terms, grads = _value_and_grad(train, frozen, refs, **static)
            terms = LossTerms(*(float(v) for v in terms))
            rows.append(terms)
            if not math.isfinite(terms.total):
                status = "non_finite"
                break
            if terms.total < best - min_delta:
                improved = k
            if terms.total < best:
                best, best_train, best_step = terms.total, train, k
            bar.update(k, terms, best)
            if patience is not None and k - improved >= patience:
                status = "early_stopped"
                break
            train, opt_state = _apply(grads, opt_state, train, optimizer=optimizer)
    finally:
        bar.close()
    best_params = _join(st.treedef, st.mask, best_train, frozen)
    history = LossTerms(*(np.asarray(col) for col in zip(*rows, strict=True))) if rows else \
        LossTerms(*(np.zeros(0) for _ in LossTerms._fields))
    return TuneResult(best_params, to_weights(best_params), to_kp(best_params), history,
                      best_step, best, _join(st.treedef, st.mask, train, frozen), st.mode,
                      status, time.perf_counter() - start, frozenset(digests(st.references)))


# ----------------------------------------------------------------------------- evaluation
@functools.partial(jax.jit, static_argnames=("loss",))
def _evaluate(params, references, *, loss):
    return loss(params, references)[1]


def evaluate(problem: TuningProblem | Callable, params: TuningParams | TuneResult,
             references: ArrayLike) -> LossTerms:
    """The loss terms of ``params`` on ``references`` (jit-compiled; Python floats).

    Given a :class:`TuneResult`, its tuned parameters are scored and the references must be
    held out: a reference that was in the training batch raises ValueError.
    """
    loss, check = _loss_and_check(problem)
    references = _check_batch(references)
    if isinstance(params, TuneResult):
        seen = [i for i, d in enumerate(digests(references)) if d in params.train_digests]
        if seen:
            raise ValueError(f"references {seen} were in the training batch; evaluate tuned "
                             "weights on held-out references")
        params = params.params
    if check is not None:
        check(params, references)
    return LossTerms(*(float(v) for v in _evaluate(params, references, loss=loss)))


def compare(problem: TuningProblem | Callable, references: ArrayLike,
            candidates: dict[str, TuningParams | TuneResult]) -> dict[str, LossTerms]:
    """:func:`evaluate` every candidate (e.g. ``{"paper": problem.init(), "tuned": result}``)
    on the same references under the same limits."""
    return {name: evaluate(problem, p, references) for name, p in candidates.items()}


def improvement(before: LossTerms, after: LossTerms) -> float:
    """Relative decrease of the total loss, ``1 - after.total / before.total``."""
    return 1.0 - after.total / before.total
