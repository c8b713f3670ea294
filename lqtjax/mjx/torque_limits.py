"""Hard joint-torque limits for MJX arms under joint-space computed torque.

The route is the **inverse-dynamics linearisation along the plan** (issue 11, item 4), not the
tuning penalties. Under computed torque (2) the LQT plant is one double integrator per joint,
``u`` the commanded joint acceleration, and the torque the law applies at sample ``k`` is

    tau_k = M(q_k) u_k + b(q_k, q'_k)        (b: Coriolis, centrifugal, gravity, less passive)

with ``M`` and ``b`` of the law's (nominal) model, taken from the plant's own ``evaluate`` (so
exactly the torque a rollout applies). ``|tau_k| <= tau_max`` is a polytope in ``u_k`` that
moves with the state; :func:`lqtjax.constrained.solve_constrained` needs constant rows, so the
rows are ``z_k = Mbar u_k`` with one constant matrix ``Mbar`` (default the identity: a box on
``u``; ``Mbar="mass"``: ``M`` at the mean reference configuration of the batch), and the
per-step bounds are an inner box of the polytope in ``z``: with ``E_k = M_k Mbar^-1`` the
torque is ``E_k (z_k - c_k)``, ``c_k = -Mbar M_k^-1 b_k`` (the zero-torque command), and the box
``|z_k - c_k| <= a_k`` holds ``|tau_k| <= tau_max`` when ``|E_k| a_k <= (1 - margin) tau_max``
(row sums). ``a_k = s_k w_k``, ``s_k`` the largest such factor, ``w_k`` the demand of the current
plan ``|z_k - c_k|`` (at least ``0.2 tau_max``; ``box="uniform"``: ``w = tau_max``): near ``E_k =
I`` the box is the whole polytope less the margin; it is never empty (``z = c_k`` coasts at
zero torque). On the held-out paths of ``experiments/torque_limits.py --variants``, demand-
shaped boxes on ``u`` held the limit on every path of both arms (2-link, 3-joint with
gravity) in one outer iteration. The mass-matrix rows track closer but leave 2 of 8 paths of
the 3-joint arm over the limit: its waist inertia varies 15-fold with the reach, and one
constant ``Mbar`` fits it badly. Uniform boxes on ``u`` left 3 of 16 paths of the 2-link arm
at ``max_iter``.

:func:`plan` iterates: unconstrained discrete LQT -> ``M_k, b_k`` along the current plan ->
bounds -> constrained solve (warm-started) -> ``M_k, b_k`` along the new plan, until the
torque of the plan, evaluated at its own states, is within ``tau_max`` (a path is accepted at
the first outer iteration where it is, and kept). What is guaranteed is that torque: at the
samples ``t_k = k period`` of the planned (ZOH, double-integrator) trajectory. Not guaranteed:
the torque between samples (``u`` held while ``q, q'`` move), and the torque a rollout applies,
where the tracking feedback ``G_k (y_k - x_k)`` adds to the plan's ``u`` (see
``experiments/torque_limits.py`` for both, measured).

Timing: without terminal rows the problem always has a solution (coasting is within any limit)
and the plan simply lags the reference where the limits bind. With ``arrival=tol`` the plan
must end at the last reference sample and at rest (:func:`lqtjax.constrained.arrival`); a path
whose arrival cannot be met inside the torque boxes (the OSQP infeasibility certificate of the
constrained solve) is reported ``status == TIMING`` and not iterated further: the timing is
too fast for the limits (or for the boxes, which are inner approximations). Re-plan it
slower: ``scale > 1`` keeps the samples and stretches the period to ``scale * period``; the
smallest feasible ``scale`` from a few tries or a bisection (a time-scaling search over the
outer iterations is not built in).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax import constrained as C
from lqtjax.core.solve import solve
from lqtjax.core.weights import Weights
from lqtjax.mjx.control import tracking_system
from lqtjax.mjx.plants import AffineController, ComputedTorquePlant, PlantState, substeps

WITHIN, NOT_CONVERGED, TIMING = 0, 1, 2
STATUS_NAMES = {WITHIN: "within the torque limits",
                NOT_CONVERGED: "over the limit after max_outer iterations",
                TIMING: "arrival infeasible inside the torque boxes (slow the timing down)"}
#: ADMM settings of the inner solves: bound-relative tolerance 1e-4 (well inside the margin).
SETTINGS = C.Settings(eps_abs=1e-4, eps_rel=1e-4, max_iter=4000)


class TorquePlan(NamedTuple):
    """Result of :func:`plan` (leading ``...`` = the batch of references).

    Attributes:
        x: ``(..., N+1, 2 nv)`` planned state ``[q; q']`` at ``t_k = k scale period``.
        u: ``(..., N+1, nv)`` planned joint acceleration command (``u_N = u_{N-1}``).
        tau: ``(..., N+1, nv)`` the torque ``M(q_k) u_k + b(q_k, q'_k)`` of the plan.
        ratio: ``(...,)`` ``max_{k<N},i |tau_ki| / tau_max_i`` of the plan (the commanded
            samples; ``tau_N`` repeats ``u_{N-1}`` at ``x_N``).
        ratio_unconstrained: ``(...,)`` the same for the unconstrained LQT.
        feasible: ``(...,)`` bool: ``ratio <= 1`` (and arrival met, with ``arrival``).
        status: ``(...,)`` ``WITHIN``, ``NOT_CONVERGED`` or ``TIMING``.
        outer: ``(...,)`` outer iterations (constrained solves) the path needed (0: the
            unconstrained LQT was within the limits).
        admm_iterations: ``(...,)`` ADMM iterations, summed over the path's constrained solves.
        lower, upper: ``(..., N, nv)`` the final bounds on ``z_k = Mbar u_k``.
        Mbar: ``(nv, nv)`` the constant row matrix.
        gains: ``(N+1, nv, 2 nv)`` feedback gains ``G_k`` of the unconstrained discrete LQT
            (same weights), for tracking the plan (:func:`controller`).
        scale: the time scale used (the period was ``scale * period``).
    """

    x: Array
    u: Array
    tau: Array
    ratio: Array
    ratio_unconstrained: Array
    feasible: Array
    status: Array
    outer: Array
    admm_iterations: Array
    lower: Array
    upper: Array
    Mbar: Array
    gains: Array
    scale: float


def status_messages(status: ArrayLike) -> list[str]:
    """Readable names of the distinct status codes present in ``status``."""
    return C.status_messages(status, STATUS_NAMES)


def mass_and_bias(plant: ComputedTorquePlant, q: Array, qd: Array) -> tuple[Array, Array]:
    """``(M (nv, nv), b (nv,))`` of the plant's torque law ``tau = M u + b`` at ``(q, q')``.

    Read off the plant's own ``evaluate`` (one MJX evaluation, linearised in the command
    ``u``, in which the law is affine), so it is the torque a rollout applies: the nominal
    model's mass matrix and its bias ``qfrc_bias - qfrc_passive``. One configuration; vmap for
    a trajectory or a batch.
    """
    nv = plant.model.nv
    q, qd = jnp.asarray(q), jnp.asarray(qd)
    state = PlantState(q, qd, jnp.zeros((0,), q.dtype))
    gain = jnp.zeros((nv, 2 * nv), q.dtype)

    def tau(u):
        return plant.evaluate(state, gain, u, u, jnp.asarray(True))[0][5]

    b, lin = jax.linearize(tau, jnp.zeros((nv,), q.dtype))
    return jax.vmap(lin, out_axes=1)(jnp.eye(nv, dtype=q.dtype)), b


def _along(plant, x):
    """``M (..., K, nv, nv)``, ``b (..., K, nv)`` along states ``x (..., K, 2 nv)``."""
    nv = plant.model.nv
    flat = x.reshape(-1, 2 * nv)
    M, b = jax.vmap(lambda s: mass_and_bias(plant, s[:nv], s[nv:]))(flat)
    return M.reshape(*x.shape[:-1], nv, nv), b.reshape(*x.shape[:-1], nv)


def torque(M: Array, b: Array, u: Array) -> Array:
    """``tau = M u + b``: ``M (..., nv, nv)``, ``b (..., nv)``, ``u (..., nv)``."""
    return jnp.einsum("...ij,...j->...i", M, u) + b


def torque_box(M: Array, b: Array, Mbar: Array, tau_max: Array, margin: float,
               want: Array | None = None, floor: float = 0.2) -> tuple[Array, Array]:
    """Inner box ``lo <= Mbar u <= hi`` of the torque polytope ``|M u + b| <= tau_max``.

    Args:
        M: ``(..., nv, nv)`` mass matrices, ``b``: ``(..., nv)`` bias torques.
        Mbar: ``(nv, nv)`` the constant row matrix (invertible).
        tau_max: ``(nv,)`` positive limits.
        margin: the box holds ``|tau| <= (1 - margin) tau_max``.
        want: optional ``(..., nv)`` demanded ``Mbar u`` (e.g. the current plan's): the
            half-widths are then shaped ``w = max(|want - c|, floor tau_max)`` instead of
            ``w = tau_max``, so a joint that needs little room leaves it to the others.
        floor: smallest share of ``tau_max`` in ``w``, relative.

    Returns:
        ``(lo, hi)``, each ``(..., nv)``: centre ``c = -Mbar M^-1 b`` (zero torque),
        half-widths ``s w`` with ``s`` the largest factor for which ``|M Mbar^-1| s w <= (1 -
        margin) tau_max`` row by row (``|tau| <= (1 - margin) tau_max`` on the whole box).
    """
    E = jnp.swapaxes(jnp.linalg.solve(Mbar.T, jnp.swapaxes(M, -1, -2)), -1, -2)  # M Mbar^-1
    c = -jnp.einsum("ij,...j->...i", Mbar, jnp.linalg.solve(M, b[..., None])[..., 0])
    w = jnp.broadcast_to(tau_max, c.shape)
    if want is not None:  # half-widths shaped by the demand |z_want - c|, at least floor tau_max
        w = jnp.maximum(jnp.abs(want - c), floor * tau_max)
    s = jnp.min((1 - margin) * tau_max / jnp.einsum("...ij,...j->...i", jnp.abs(E), w), axis=-1)
    a = s[..., None] * w
    return c - a, c + a


def sample_torque(plant: ComputedTorquePlant, x: ArrayLike, u: ArrayLike) -> Array:
    """The torque ``M(q_k) u_k + b(q_k, q'_k)`` ``(..., K, nv)`` of a plan at its samples:
    ``x (..., K, 2 nv)`` states ``[q; q']``, ``u (..., K, nv)`` joint accelerations."""
    x, u = jnp.asarray(x), jnp.asarray(u)
    return torque(*_along(plant, x), u)


def held_torque(plant: ComputedTorquePlant, x: ArrayLike, u: ArrayLike, period: float) -> Array:
    """The torque of a plan between its samples, on the plant grid, ``u_k`` held.

    The plan's exact ZOH motion over ``[t_k, t_k + period)``, at ``tau = j plant.dt``:
    ``q = q_k + tau q'_k + tau^2 / 2 u_k``, ``q' = q'_k + tau u_k``, torque ``M(q) u_k + b(q, q')``
    (what the computed-torque law applies if the arm follows the plan exactly).

    Args:
        plant: joint-space computed-torque plant.
        x: ``(..., N+1, 2 nv)`` planned states at the samples. u: ``(..., N+1, nv)``.
        period: sample period [s], a multiple of ``plant.dt``.

    Returns:
        ``(..., N * period / plant.dt, nv)`` torques (row ``k n + j``: sample ``k``, substep
        ``j``).
    """
    x, u = jnp.asarray(x), jnp.asarray(u)
    nv, n_sub = plant.model.nv, substeps(period, plant.dt)
    tj = plant.dt * jnp.arange(n_sub, dtype=x.dtype)[:, None]
    q, qd, uk = x[..., :-1, None, :nv], x[..., :-1, None, nv:], u[..., :-1, None, :]
    xs = jnp.concatenate([q + tj * qd + 0.5 * tj**2 * uk, qd + tj * uk], axis=-1)
    M, b = _along(plant, xs)
    tau = torque(M, b, jnp.broadcast_to(uk, xs[..., :nv].shape))
    return tau.reshape(*tau.shape[:-3], -1, nv)


def _ratio(tau, tau_max):
    return jnp.max(jnp.abs(tau) / tau_max, axis=(-2, -1))


def _check(plant, reference, tau_max, margin, max_outer, box):
    if not isinstance(plant, ComputedTorquePlant) or plant.space != "joint":
        what = type(plant).__name__ + (f" space={plant.space!r}" if hasattr(plant, "space") else "")
        raise ValueError("plant must be a computed_torque_plant with space='joint' (the torque "
                         f"is M(q) u + b(q, q') with u the joint acceleration), got {what}")
    nv = plant.model.nv
    if reference.ndim < 2 or reference.shape[-1] != nv or reference.shape[-2] < 2:
        raise ValueError(f"reference must have shape (..., N+1, {nv}) joint positions (the arm "
                         f"has nv={nv}), got {reference.shape}")
    declared = plant.limits.tau_max if plant.limits else None
    if tau_max is None:
        tau_max = declared if declared is not None else (np.inf,) * nv
    t = np.broadcast_to(np.asarray(tau_max, float), (nv,)) if np.ndim(tau_max) <= 1 else None
    if t is None or not np.all((t > 0) & np.isfinite(t)):
        raise ValueError(f"tau_max must be positive and finite, a scalar or ({nv},) per joint "
                         f"(the model declares {declared}); got {tau_max!r}")
    if not 0 <= margin < 1:
        raise ValueError(f"margin must be in [0, 1), got {margin!r}")
    if isinstance(max_outer, bool) or not isinstance(max_outer, int) or max_outer < 1:
        raise ValueError(f"max_outer must be a positive int, got {max_outer!r}")
    if box not in ("demand", "uniform"):
        raise ValueError(f"box must be 'demand' or 'uniform', got {box!r}")
    return t


def _initial_state(r, q0, qd0):
    q0 = r[..., 0, :] if q0 is None else jnp.broadcast_to(jnp.asarray(q0, r.dtype),
                                                          r[..., 0, :].shape)
    qd0 = jnp.zeros_like(q0) if qd0 is None else jnp.broadcast_to(jnp.asarray(qd0, r.dtype),
                                                                 q0.shape)
    return jnp.concatenate([q0, qd0], axis=-1)


def _row_matrix(plant, r, Mbar):
    nv = r.shape[-1]
    if Mbar is None:
        return jnp.eye(nv, dtype=r.dtype)
    if isinstance(Mbar, str):
        if Mbar != "mass":
            raise ValueError(f"Mbar must be None, 'mass' or an ({nv}, {nv}) matrix, got {Mbar!r}")
        qm = jnp.mean(r.reshape(-1, nv), axis=0)
        return mass_and_bias(plant, qm, jnp.zeros_like(qm))[0]
    Mbar = jnp.asarray(Mbar, r.dtype)
    if Mbar.shape != (nv, nv) or not np.all(np.isfinite(np.asarray(Mbar))) or \
            np.linalg.matrix_rank(np.asarray(Mbar)) < nv:
        raise ValueError(f"Mbar must be an invertible ({nv}, {nv}) matrix, got shape "
                         f"{Mbar.shape}")
    return Mbar


class _Outer(NamedTuple):
    """Per-path bookkeeping of the outer iterations (numpy, ``(B,)`` each)."""

    done: np.ndarray
    outer: np.ndarray
    admm: np.ndarray
    timing: np.ndarray


def plan(plant: ComputedTorquePlant, weights: Weights, reference: ArrayLike, period: float,
         tau_max: ArrayLike | None = None, q0: ArrayLike | None = None,
         qd0: ArrayLike | None = None, *, margin: float = 0.03, max_outer: int = 6,
         Mbar: ArrayLike | str | None = None, box: str = "demand", arrival: float | None = None,
         scale: float = 1.0, settings: C.Settings = SETTINGS) -> TorquePlan:
    """Discrete LQT of joint references under hard torque limits ``|tau_i| <= tau_max_i``.

    Args:
        plant: a :func:`lqtjax.mjx.plants.computed_torque_plant` with ``space="joint"``.
        weights: ``Weights(Q, P, S)`` per joint, as for ``lqt.solve(method="discrete")``.
        reference: ``(..., N+1, nv)`` joint positions [rad] at ``k * period``.
        period: controller period [s].
        tau_max: ``()`` or ``(nv,)`` limits [N m]; default the model's (``plant.limits``).
        q0, qd0: ``(..., nv)`` initial joint state; default ``reference[..., 0, :]`` at rest.
        margin: relative margin of the boxes (they hold ``(1 - margin) tau_max`` along the
            linearisation; it absorbs the change of ``M, b`` from one iteration to the next).
        max_outer: most constrained solves per path.
        Mbar: ``(nv, nv)`` row matrix; default (None) the identity: boxes on the joint
            accelerations; ``"mass"``: the mass matrix at the mean reference configuration.
        box: ``"demand"``: half-widths shaped by the current plan's ``|Mbar u_k - c_k|`` (at
            least 0.2 ``tau_max``; :func:`torque_box`); ``"uniform"``: ``s_k tau_max``.
        arrival: if given, the plan must end at ``reference[..., -1, :]`` and at rest within
            this tolerance (position [rad] and velocity [rad/s]).
        scale: period factor: the reference's samples are ``scale * period`` apart.
        settings: ADMM :class:`lqtjax.constrained.Settings`.

    Returns:
        :class:`TorquePlan`. Not jitted as a whole: each step (the solves, the MJX
        evaluations) compiles once per shape; a Python loop runs the outer iterations.
    """
    dtype = plant.data.qpos.dtype
    r = jnp.asarray(reference, dtype)
    t_max = jnp.asarray(_check(plant, r, tau_max, margin, max_outer, box), dtype)
    nv, dt = plant.model.nv, float(period) * float(scale)
    x0, system = _initial_state(r, q0, qd0), tracking_system(plant)
    Mbar = _row_matrix(plant, r, Mbar)
    term = None if arrival is None else C.arrival(system, r, arrival)
    ev = partial(_evaluate, plant, Mbar, t_max, jnp.asarray(margin, dtype), box=box)
    sol0 = solve(system, weights, r, dt, x0, method="discrete")
    tau, ratio0, lo, hi = ev(sol0.x, sol0.u)
    best = dict(x=sol0.x, u=sol0.u, tau=tau, ratio=ratio0, lower=lo, upper=hi)
    shape = ratio0.shape
    st = _Outer(np.asarray(ratio0 <= 1.0) & (arrival is None), np.zeros(shape, int),
                np.zeros(shape, int), np.zeros(shape, bool))
    warm = None
    for i in range(1, max_outer + 1):
        if (st.done | st.timing).all():
            break
        limits = C.Limits(jnp.zeros((nv, 2 * nv), dtype), Mbar, lo, hi)
        sol = C.solve_constrained(system, weights, r, dt, limits, x0, terminal=term,
                                  warm_start=warm, settings=settings)
        warm = sol.warm
        tau, ratio, lo, hi = ev(sol.x, sol.u)
        st, best = _update(st, best, i, sol, arrival is not None,
                           dict(x=sol.x, u=sol.u, tau=tau, ratio=ratio, lower=limits.lower,
                                upper=limits.upper))
    status = np.where(st.done, WITHIN, np.where(st.timing, TIMING, NOT_CONVERGED))
    return TorquePlan(best["x"], best["u"], best["tau"], best["ratio"], ratio0,
                      jnp.asarray(st.done), jnp.asarray(status), jnp.asarray(st.outer),
                      jnp.asarray(st.admm), best["lower"], best["upper"], Mbar, sol0.G,
                      float(scale))


def _update(st: _Outer, best: dict, i: int, sol, arrival: bool, new: dict):
    """Paths not yet accepted (nor found timing-infeasible) take the new solve; those within
    the limits are accepted."""
    todo = ~(st.done | st.timing)
    arrived = np.asarray(sol.status == C.SOLVED) if arrival else True
    accept = todo & np.asarray(new["ratio"] <= 1.0) & arrived
    best = {k: _where(todo, new[k], v) for k, v in best.items()}
    return _Outer(st.done | accept, np.where(todo, i, st.outer),
                  st.admm + np.where(todo, np.asarray(sol.iterations), 0),
                  np.where(todo, np.asarray(sol.status == C.PRIMAL_INFEASIBLE), st.timing)), best


def controller(tp: TorquePlan, period: float) -> AffineController:
    """The sampled law ``u_k = G_k y_k + f_k`` that tracks the plan, ``f_k = u_k - G_k x_k``
    (``G`` of the unconstrained LQT): on the plan it commands the plan's ``u`` exactly; off it
    the feedback ``G_k (y_k - x_k)`` adds torque that the limits do not cover. ``period`` as
    given to :func:`plan` (the controller runs at ``tp.scale * period``)."""
    return AffineController.from_trajectory(tp.gains, tp.x, tp.u, tp.scale * float(period))


def _where(mask, new, old):
    m = jnp.asarray(mask).reshape(mask.shape + (1,) * (new.ndim - mask.ndim))
    return jnp.where(m, new, old)


@partial(jax.jit, static_argnames=("box",))
def _evaluate(plant, Mbar, t_max, margin, x, u, box):
    """Torque ``(..., N+1, nv)`` and its ratio along ``(x, u)``, and the next bounds."""
    M, b = _along(plant, x)
    tau = torque(M, b, u)  # = sample_torque(plant, x, u)
    want = None if box == "uniform" else u[..., :-1, :] @ Mbar.T
    lo, hi = torque_box(M[..., :-1, :, :], b[..., :-1, :], Mbar, t_max, margin, want)
    return tau, _ratio(tau[..., :-1, :], t_max), lo, hi  # k < N: the commanded samples
