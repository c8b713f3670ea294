"""Tuning problems: the loss of the LQT weights on a linear model or an MJX plant."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core.solve import solve
from lqtjax.core.weights import Weights
from lqtjax.plants.systems import LinearSystem, double_integrator
from lqtjax.tuning._objective import (
    PAPER_WEIGHTS,
    LossTerms,
    Objective,
    TuningParams,
    _check_params,
    init_params,
    loss_terms,
    to_kp,
    to_weights,
)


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
        forward_only: True when reverse mode cannot differentiate the loss (an MJX plant with
            joint limits or contacts): :func:`tune` then uses forward mode (``jax.jacfwd``).
    """

    init: Callable[[], TuningParams]
    loss: Callable[[TuningParams, Array], tuple[Array, LossTerms]]
    simulate: Callable[[TuningParams, Array], tuple[Any, Any]]
    controller: Callable[[TuningParams, Array], tuple[Any, Any, Any]]
    check: Callable[[TuningParams, Array], None]
    forward_only: bool = False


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


def _problem(init, p, m, nv, stride, where, controller, rollout, terms,
             forward_only: bool = False) -> TuningProblem:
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

    return TuningProblem(init, loss, simulate, control, check, forward_only)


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
    return mp.substeps(plant.dt if period is None else period, plant.dt)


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


def computed_torque_problem(plant, *, tau_max: ArrayLike | None = None, period: float | None = None,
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
        tau_max: joint torque limits [N m], scalar or ``(nv,)``; default the limits the
            plant's model declares (``plant.limits.tau_max``: actuator ``ctrlrange`` /
            ``forcerange`` times the gear, URDF ``effort``), which must cover every joint.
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
    from lqtjax.mjx import plants as mp

    if not isinstance(plant, mp.ComputedTorquePlant):
        raise ValueError(f"plant must be a computed_torque_plant, got {type(plant).__name__}")
    nv = plant.model.nv
    p = nv if plant.space == "joint" else len(plant.task_axes)
    stride, per = _stride(mp, plant, period), plant.dt if period is None else float(period)
    dtype = plant.data.qpos.dtype
    if tau_max is None:
        tau_max = np.asarray(plant.limits.tau_max if plant.limits else np.full(nv, np.inf))
        if not np.all(np.isfinite(tau_max)):
            raise ValueError(f"tau_max not given and the model declares no torque limit for "
                             f"every joint (limits read: {tau_max.tolist()}); pass tau_max or "
                             "add actuators with ctrlrange/forcerange")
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
    return _problem(init, p, p, None, stride, "computed-torque", controller, rollout, terms,
                    plant.constrained)


def hydraulic_problem(plant, *, period: float = 0.01, u_max: float | None = None,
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
        u_max: valve limit ``|u_v| <= u_max`` on the commanded (pre-saturation) valve signal;
            default the plant's ``u_max`` (given, or the model's actuator ``ctrlrange``), else 1.
        pressure_max: load-pressure limits (plant units), scalar or ``(nv,)``; default the
            model's torque limits over ``D_m`` where it declares them for every joint, else none.
        kp: the hand-set P gains of ``init`` (default ``bandwidth / K``: servo bandwidth
            ``K Kp = 18.5 rad/s`` as TR400 joint 1); ``init`` uses ``Q = Kp^2, P = 1``.
        objective: :class:`Objective`; method: as ``lqt.solve``.
        extend: as :func:`computed_torque_problem` (here the end effect is (43), ``h1(t_f) = 0``:
            the feedforward of (41) fades to 0 over ``1 / (K Kp)`` s before ``t_f``).
    """
    from lqtjax.mjx import plants as mp

    if not isinstance(plant, mp.HydraulicPlant) or plant.measurement != "position":
        raise ValueError("plant must be a hydraulic_plant with measurement='position'")
    nv, stride, per = plant.model.nv, _stride(mp, plant, period), float(period)
    dtype = plant.data.qpos.dtype
    K = jnp.asarray(-plant.params.B / plant.params.D, dtype)
    kp0 = _vec(bandwidth / K if kp is None else kp, nv, "kp", dtype)
    if u_max is None:
        u_max = 1.0 if plant.u_max is None else plant.u_max
    if pressure_max is None and plant.limits is not None:
        tau_lim = np.asarray(plant.limits.tau_max)
        if np.all(np.isfinite(tau_lim)):
            pressure_max = tau_lim / np.asarray(plant.params.D_m)
    p_lim = _vec(pressure_max, nv, "pressure_max", dtype)
    u_lim = _vec(u_max, nv, "u_max", dtype)
    system = LinearSystem(jnp.zeros((nv, nv), dtype), jnp.diag(K), jnp.eye(nv, dtype=dtype))

    def controller(params, r):
        rc = r[:, ::stride]
        sol = _solve_extended(system, params, rc, per, rc[:, 0], extend, method=method,
                              horizon="infinite_paper")  # (39)-(43)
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
    return _problem(init, nv, nv, nv, stride, "hydraulic", controller, rollout, terms,
                    plant.constrained)
