"""The paper's control laws, and the closed loops they make with their plants.

§4, computed torque (the plant is the double integrator (3)-(4), ``q'' = u``):

* :func:`acceleration_feedforward` -- (21)-(25): ``u = q0'' + g1 Δq + g2 Δq'`` with the gains of
  the Riccati pass of the error system (22) and the reference velocity and acceleration taken by
  finite differences of the sampled position reference (:func:`finite_differences`).
* :func:`future_reference_feedforward` -- (33)-(38): ``lqt.solve`` on the double integrator,
  ``u = G x - P^-1 B' h``.
* :func:`feedback_only` -- the same gains on the position error, no feedforward (a yardstick).

§6, one hydraulic joint (the third-order plant (7)-(9)) under a sampled controller that measures
position only (the TR400's 100 Hz P controller); every law is ``v_k = -Kp z1_k + f_k``:

* :func:`p_feedback_law` -- (44), ``f = Kp r``;
* :func:`velocity_feedforward_law` -- (46), ``f = Kp r + r' / K``;
* :func:`lqt_simplified_law` -- (41)-(43), ``f = -K h1`` from ``lqt.solve`` on (39);
* :func:`lqt_full_model_law` -- (47) with the sub-optimal ``h`` of the adjoint of the full model
  (7)-(9) closed by (47) (:func:`closed_loop_adjoint`).

:func:`simulate_sampled` runs a law on a plant with sample-and-hold and an exact zero-order-hold
plant between fine steps. The paper's measures of the simulated signals (ramp lag, corner
error, oscillation, path deviation) are in :mod:`lqtjax.metrics`.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.discretize import zoh
from lqtjax.numerics import ramp_step, rk4
from lqtjax.solve import Solution, feedforward, solve
from lqtjax.systems import (
    LinearSystem,
    acceleration_feedforward_error_form,
    double_integrator,
    hydraulic_servo,
    single_integrator,
)
from lqtjax.weights import Weights, as_matrices

# ----------------------------------------------------------------------------- references


def finite_differences(reference: ArrayLike, dt: float) -> tuple[Array, Array]:
    """Velocity and acceleration of a sampled position reference, by finite differences.

    The paper's references are positions only (§5: "a velocity reference was not available");
    a law that needs ``r'`` or ``r''`` must difference the samples. Interior samples use central
    differences, ``v_k = (r_{k+1} - r_{k-1}) / (2 dt)`` and
    ``a_k = (r_{k+1} - 2 r_k + r_{k-1}) / dt^2``; the end samples repeat their neighbour's
    value. At a velocity jump ``Δv`` (a corner) this gives ``v = (v- + v+) / 2`` at the corner
    sample and a one-sample acceleration spike ``Δv / dt``: the impulse of the true ``r''``,
    whose height grows without bound as ``dt -> 0``.

    Args:
        reference: ``(..., N+1, p)`` samples at ``t_k = k dt``, N >= 2.
        dt: sample period [s].

    Returns:
        ``(velocity, acceleration)``, each ``(..., N+1, p)``.
    """
    r = jnp.asarray(reference)
    if r.ndim < 2 or r.shape[-2] < 3:
        raise ValueError(f"reference must have shape (..., N+1, p) with N >= 2, got {r.shape}")
    v = (r[..., 2:, :] - r[..., :-2, :]) / (2.0 * dt)
    a = (r[..., 2:, :] - 2.0 * r[..., 1:-1, :] + r[..., :-2, :]) / dt**2

    def pad(x):
        return jnp.concatenate([x[..., :1, :], x, x[..., -1:, :]], axis=-2)

    return pad(v), pad(a)


# ----------------------------------------------------------------------------- §4 computed torque


class Response(NamedTuple):
    """A closed-loop response on the grid ``t_k = k dt``.

    Attributes:
        t: ``(N+1,)`` times [s].
        x: ``(N+1, n)`` plant state (double integrator: ``[q; q']``).
        u: ``(N+1, m)`` plant input (computed torque: the acceleration ``q''``).
        y: ``(N+1, p)`` output ``D x``.
        e: ``(N+1, p)`` tracking error ``r - y``.
    """

    t: Array
    x: Array
    u: Array
    y: Array
    e: Array


@functools.partial(jax.jit, static_argnames=("dt",))
def _affine_loop(A, B, G, f, x0, u_limit, *, dt):
    """RK4 of ``x' = A x + B sat(G(t) x + f(t))``, with G and f linear between the samples."""

    def u_of(Gk, fk, x):
        return jnp.clip(Gk @ x + fk, -u_limit, u_limit)

    def rhs(Gk, fk):
        return lambda x: A @ x + B @ u_of(Gk, fk, x)

    def step(x, k):
        G0, G1, f0, f1 = k
        Gm, fm = 0.5 * (G0 + G1), 0.5 * (f0 + f1)
        x1 = rk4(rhs(G0, f0), rhs(Gm, fm), rhs(G1, f1), x, dt)
        return x1, x1

    _, xs = jax.lax.scan(step, x0, (G[:-1], G[1:], f[:-1], f[1:]))
    x = jnp.concatenate([x0[None], xs], axis=0)
    u = jax.vmap(u_of)(G, f, x)
    return x, u


def simulate_affine(system: LinearSystem, G: ArrayLike, f: ArrayLike, x0: ArrayLike, dt: float,
                    *, u_limit: float | None = None) -> tuple[Array, Array]:
    """Simulate the time-varying affine state feedback ``u = G_k x + f_k`` on a linear plant.

    Continuous time, classical RK4 with step ``dt``; between samples G and f are straight lines
    (the convention of ``lqt.solve`` for the reference). With ``u_limit`` the input saturates at
    ``±u_limit`` per component (an actuator's acceleration limit).

    Args:
        system: the plant.
        G: ``(N+1, m, n)`` gains; f: ``(N+1, m)`` feedforward; x0: ``(n,)`` initial state.
        dt: step [s]; u_limit: saturation level (None: none).

    Returns:
        ``(x (N+1, n), u (N+1, m))``.
    """
    G, f = jnp.asarray(G), jnp.asarray(f)
    lim = jnp.inf if u_limit is None else float(u_limit)
    A, B = (jnp.asarray(a, f.dtype) for a in system[:2])
    x0, lim = jnp.asarray(x0, f.dtype), jnp.asarray(lim, f.dtype)
    return _affine_loop(A, B, G, f, x0, lim, dt=float(dt))


def _response(system, dt, x, u, reference) -> Response:
    y = x @ system.D.T
    return Response(dt * jnp.arange(x.shape[0], dtype=x.dtype), x, u, y, reference - y)


def _start(reference, x0):
    if x0 is None:  # at rest at the first reference sample
        return jnp.concatenate([reference[0], jnp.zeros_like(reference[0])])
    return jnp.asarray(x0, reference.dtype)


def _check_reference(reference):
    r = jnp.asarray(reference)
    if r.ndim != 2:
        raise ValueError(f"reference must have shape (N+1, p) (one reference), got {r.shape}")
    return r if jnp.issubdtype(r.dtype, jnp.inexact) else r.astype(jnp.result_type(float))


def acceleration_feedforward(reference: ArrayLike, dt: float, weights: Weights,
                             x0: ArrayLike | None = None, *, horizon: str = "finite",
                             accel_limit: float | None = None) -> Response:
    """Computed torque with acceleration feedforward and LQ feedback, (21)-(25).

    ``u = q0'' + g1 Δq + g2 Δq'`` with ``Δq = q - q0``: the gains ``G = [g1, g2]`` (26)-(32) come
    from the Riccati pass of the error system (22) ``Δq'' = u`` (``lqt.solve`` on
    :func:`lqtjax.systems.acceleration_feedforward_error_form` with a zero reference); ``q0'`` and
    ``q0''`` are :func:`finite_differences` of the sampled ``reference``. With exact derivatives
    the closed loop is (22) and tracks perfectly from a matching start; with a position-only
    reference that has corners the feedforward is a spike ``Δv / dt`` at every corner. The loop
    ``q'' = u`` is simulated by :func:`simulate_affine`.

    Args:
        reference: ``(N+1, dof)`` positions q0.
        dt: sample period [s].
        weights: ``Weights(Q, P, S)`` of (20) (per joint: scalars or ``(dof,)`` diagonals).
        x0: ``(2 dof,)`` initial ``[q; q']``; default at rest at ``reference[0]``.
        horizon: ``"finite"`` (time-varying gains) or ``"infinite"`` (constant gains).
        accel_limit: saturation of the plant input ``|q''_i| <= accel_limit`` (None: none).

    Returns:
        :class:`Response`.
    """
    r = _check_reference(reference)
    dof = r.shape[1]
    err = acceleration_feedforward_error_form(dof, r.dtype)
    G = solve(err, weights, jnp.zeros_like(r), dt, horizon=horizon).G  # (25)-(32)
    v, a = finite_differences(r, dt)
    x_ref = jnp.concatenate([r, v], axis=-1)
    f = a - jnp.einsum("kmn,kn->km", G, x_ref)  # u = q0'' + G (x - x_ref)  (21), (25)
    x, u = simulate_affine(err, G, f, _start(r, x0), dt, u_limit=accel_limit)
    return _response(err, dt, x, u, r)


def future_reference_feedforward(reference: ArrayLike, dt: float, weights: Weights,
                                 x0: ArrayLike | None = None, *, horizon: str = "finite",
                                 accel_limit: float | None = None) -> Response:
    """Computed torque with LQT feedforward from future references, (33)-(38).

    ``lqt.solve`` on the double integrator (33): ``u = G x - P^-1 B' h`` (34). Without
    ``accel_limit`` the response is the optimal trajectory (19) of the solve; with it, the law
    ``u = G x + f`` (``f = lqt.feedforward(sol)``) is simulated with a saturated input.

    Args: as :func:`acceleration_feedforward`.

    Returns:
        :class:`Response`.
    """
    r = _check_reference(reference)
    plant = double_integrator(r.shape[1], r.dtype)
    sol = solve(plant, weights, r, dt, _start(r, x0), horizon=horizon)
    if accel_limit is None:
        return _response(plant, dt, sol.x, sol.u, r)
    x, u = simulate_affine(plant, sol.G, feedforward(sol), sol.x[0], dt,
                           u_limit=accel_limit)
    return _response(plant, dt, x, u, r)


def feedback_only(reference: ArrayLike, dt: float, weights: Weights, x0: ArrayLike | None = None,
                  *, horizon: str = "finite") -> Response:
    """The LQ feedback of (34) on the position error alone: ``u = g1 (q - r) + g2 q'``.

    No feedforward of any kind; it reacts to a change of the reference only once it happened.

    Args: as :func:`acceleration_feedforward` (without ``accel_limit``).

    Returns:
        :class:`Response`.
    """
    r = _check_reference(reference)
    plant = double_integrator(r.shape[1], r.dtype)
    G = solve(plant, weights, jnp.zeros_like(r), dt, horizon=horizon).G
    x_ref = jnp.concatenate([r, jnp.zeros_like(r)], axis=-1)
    f = -jnp.einsum("kmn,kn->km", G, x_ref)
    x, u = simulate_affine(plant, G, f, _start(r, x0), dt)
    return _response(plant, dt, x, u, r)


# ----------------------------------------------------------------------------- bandwidth


def closed_loop_poles(system: LinearSystem, G: ArrayLike) -> np.ndarray:
    """Eigenvalues of ``A + B G`` for one constant gain ``G (m, n)`` [rad/s]."""
    A, B = np.asarray(system.A), np.asarray(system.B)
    return np.linalg.eigvals(A + B @ np.asarray(G))


def bandwidth_3db(system: LinearSystem, G: ArrayLike, w_max: float = 1e4) -> float:
    """-3 dB frequency [rad/s] of the loop ``u = G (x - D^+ r)`` from ``r`` to ``y``.

    ``T(s) = D (sI - A - B G)^-1 B (-G D^+)``; for a double integrator ``u = g1 (q - r) + g2 q'``
    (``T = -g1 / (s^2 - g2 s - g1)``), for the single integrator (39) with ``G = -Kp`` it is
    ``K Kp / (s + K Kp)``. Returns the lowest frequency where ``|T(jw)| = |T(0)| / sqrt(2)``
    (first output/reference channel), found on a log grid and refined by bisection.
    """
    A, B, D, G = (np.asarray(a, float) for a in (*system, G))
    Acl, Bin = A + B @ G, B @ (-G @ np.linalg.pinv(D))

    def mag(w):
        return abs((D @ np.linalg.solve(1j * w * np.eye(A.shape[0]) - Acl, Bin))[0, 0])

    target = mag(0.0) / math.sqrt(2.0)
    grid = np.geomspace(1e-3, w_max, 2000)
    below = np.nonzero([mag(w) <= target for w in grid])[0]
    if below.size == 0:
        return math.inf
    lo, hi = (grid[below[0] - 1] if below[0] > 0 else 0.0), grid[below[0]]
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if mag(mid) <= target else (mid, hi)
    return float(hi)


# ----------------------------------------------------------------------------- §6 hydraulic joint


class ServoParams(NamedTuple):
    """One hydraulic joint (7)-(9) and its P controller.

    Attributes:
        omega_h: hydraulic resonance [rad/s]; zeta: relative damping [-];
        K: velocity gain [rad/s per valve unit]; kp: position gain [valve unit per rad].
    """

    omega_h: float
    zeta: float
    K: float
    kp: float

    @property
    def bandwidth(self) -> float:
        """The servo bandwidth ``K Kp`` [rad/s] of the simplified model (39) under (44)."""
        return self.K * self.kp


# TR400 joint 1 as used here. The paper gives only the servo bandwidth K Kp = 18.5 rad/s and the
# range 0.2 < zeta < 0.7. K = 1 puts the gain in Kp = 18.5. omega_h = 50 rad/s and zeta = 0.35
# keep the third-order P loop stable with margin (Routh: 2 zeta omega_h = 35 > K Kp = 18.5, also
# under the 100 Hz sample-and-hold) while leaving a lightly damped hydraulic mode (about
# -6.2 ± 44j rad/s, damping ratio 0.14, sampled) for a step in the command to excite.
TR400_JOINT1 = ServoParams(omega_h=50.0, zeta=0.35, K=1.0, kp=18.5)


def servo_plant(params: ServoParams, dtype=None) -> LinearSystem:
    """The full third-order joint (7)-(9) of ``params``."""
    return hydraulic_servo(params.omega_h, params.zeta, params.K, dtype)


class SampledLaw(NamedTuple):
    """A sampled output-feedback law ``v_k = feedback @ y_k + feedforward_k``.

    Attributes:
        feedback: ``(m, p)`` gain on the measured output (the P controller: ``[[-Kp]]``).
        feedforward: ``(M+1, m)`` feedforward at the control instants ``k / control_rate``.
    """

    feedback: Array
    feedforward: Array


def _substeps(dt: float, control_rate: float) -> int:
    s = 1.0 / (control_rate * dt)
    if not s >= 1.0 or abs(s - round(s)) > 1e-9 * s:
        raise ValueError(
            f"1 / (control_rate * dt) must be a positive integer (control samples on the fine "
            f"grid), got control_rate={control_rate!r}, dt={dt!r}"
        )
    return round(s)


def _control_grid(reference, dt, control_rate):
    r = _check_reference(reference)
    s = _substeps(dt, control_rate)
    if (r.shape[0] - 1) % s:
        raise ValueError(
            f"reference has N = {r.shape[0] - 1} fine steps, not a multiple of the {s} fine "
            f"steps per control period"
        )
    return r, s


def _p_law(kp, ff, dtype):
    return SampledLaw(jnp.full((1, 1), -kp, dtype), jnp.asarray(ff, dtype))


def p_feedback_law(reference: ArrayLike, dt: float, kp: float, *,
                   control_rate: float = 100.0) -> SampledLaw:
    """Proportional feedback (44): ``v = Kp (r - z1)``.

    Args:
        reference: ``(N+1, 1)`` joint reference on the fine grid ``t_j = j dt``.
        dt: fine step [s]; ``1 / (control_rate dt)`` must be an integer dividing N.
        kp: position gain Kp; control_rate: controller sampling frequency [Hz].

    Returns:
        :class:`SampledLaw`.
    """
    r, s = _control_grid(reference, dt, control_rate)
    return _p_law(kp, kp * r[::s], r.dtype)


def velocity_feedforward_law(reference: ArrayLike, dt: float, kp: float, K: float, *,
                             control_rate: float = 100.0) -> SampledLaw:
    """P feedback with velocity feedforward (46): ``v = Kp (r - z1) + r' / K``.

    ``r'`` is the central difference of the reference at the control samples (the 100 Hz
    reference the controller holds, :func:`finite_differences`); at a corner of the saw-tooth the
    feedforward steps by ``2 |r'| / K`` within one control period.

    Args: as :func:`p_feedback_law`, plus ``K`` the velocity gain of (39).
    """
    r, s = _control_grid(reference, dt, control_rate)
    rc = r[::s]
    v, _ = finite_differences(rc, s * dt)
    return _p_law(kp, kp * rc + v / K, r.dtype)


def simplified_adjoint(reference: ArrayLike, dt: float, kp: float, K: float) -> Solution:
    """The LQT problem (39)-(40) of the simplified joint: ``lqt.solve`` with Q = Kp^2, P = 1.

    Infinite horizon (40): the gain is the ARE gain ``G = -Kp`` and ``h`` solves (42)
    ``h1' = K Kp h1 + Kp^2 r`` backward from (43) ``h1(t_f) = 0``.

    Returns:
        the ``Solution`` on the fine grid of ``reference`` ``(N+1, 1)``.
    """
    r = _check_reference(reference)
    return solve(single_integrator(K, r.dtype), Weights(Q=kp**2, P=1.0), r, dt,
                 horizon="infinite_paper")


def lqt_simplified_law(reference: ArrayLike, dt: float, kp: float, K: float, *,
                       control_rate: float = 100.0) -> SampledLaw:
    """LQT on the simplified model (39), applied with the P controller: (41)-(43).

    ``v = -Kp z1 - K h1``, with ``h1`` from :func:`simplified_adjoint` computed off-line on the
    fine grid and sampled at the control instants.

    Args: as :func:`velocity_feedforward_law`.
    """
    r, s = _control_grid(reference, dt, control_rate)
    h1 = simplified_adjoint(r, dt, kp, K).h[::s]
    return _p_law(kp, -K * h1, r.dtype)  # (41)


def closed_loop_adjoint(system: LinearSystem, gain: ArrayLike, weights: Weights,
                        reference: ArrayLike, dt: float) -> Array:
    """The adjoint (17)-(18) of a plant under a *given* state feedback ``u = gain x``.

    Linear quadratic tracking needs ``A + B G`` in (17) with the optimal G; for a feedback that
    was not designed by (15) (the P controller (47)) the same backward pass with ``A + B gain``
    gives the sub-optimal ``h`` of §6: ``h' = -(A + B gain)' h + D' Q r``,
    ``h(t_f) = -D' S r(t_f)`` (zero for ``S = None``, (43)), solved exactly for r linear
    between samples (one matrix exponential per problem, as ``lqt.solve`` does).
    The feedforward is then ``-P^-1 B' h``, and, the loop being linear and time invariant, the
    output from it is ``Q T(s) T(-s)`` applied to r (T from the feedforward to y): a zero-phase
    filter of the reference.

    Args:
        system: the plant; gain: ``(m, n)`` constant feedback; weights: ``Weights(Q, P, S)``;
        reference: ``(N+1, p)``; dt: step [s].

    Returns:
        ``(N+1, n)`` h on the grid.
    """
    r = _check_reference(reference)
    sys_ = LinearSystem(*(jnp.asarray(a, r.dtype) for a in system))
    W = as_matrices(weights, sys_.n_outputs, sys_.n_inputs, r.dtype)
    Acl = sys_.A + sys_.B @ jnp.asarray(gain, r.dtype)
    # exact backward step of h' = -Acl' h + D'Q r with r linear between samples
    Phi, Gam = ramp_step(-Acl.T, sys_.D.T @ W.Q, -float(dt))
    p = r.shape[1]
    Gb = jnp.concatenate([Gam[:, p:], Gam[:, :p]], axis=1)  # on [r_k; r_{k+1}]
    h_final = -sys_.D.T @ W.S @ r[-1]  # (18)

    def step(h_next, rr):
        h = Phi @ h_next + Gb @ rr
        return h, h

    rr = jnp.concatenate([r[:-1], r[1:]], axis=1)
    _, h_head = jax.lax.scan(step, h_final, rr, reverse=True)
    return jnp.concatenate([h_head, h_final[None]])  # (17)-(18)


def lqt_full_model_law(reference: ArrayLike, dt: float, params: ServoParams, *,
                       control_rate: float = 100.0) -> SampledLaw:
    """P feedback (47) ``u_fb = -Kp z1`` with feedforward from the full model (7)-(9).

    The sub-optimal ``h`` is :func:`closed_loop_adjoint` of (7)-(9) under (47), i.e. (17) with
    ``A + B G`` replaced by ``A - B Kp D``, with the weights of (40) (Q = Kp^2, P = 1) and
    ``h(t_f) = 0``; the feedforward is ``-P^-1 B' h = -K omega_h^2 h3``. On a ramp it equals
    (41)'s, ``Kp r + r' / K`` (no lag); as ``omega_h -> oo`` it tends to (41)'s everywhere.

    The output it produces is ``Kp^2 |T(jw)|^2 r`` (T: feedforward -> z1 through the P loop), a
    zero-phase filter: corners are rounded symmetrically and with less error than (41), but where
    the P loop's hydraulic mode is lightly damped, ``|T|^2`` peaks there and the error ripples at
    that frequency before and after a corner (small for zeta = 0.35, omega_h = 50 rad/s; clear
    ringing for zeta = 0.25).

    Args: as :func:`p_feedback_law`, with the joint's ``params``.
    """
    r, s = _control_grid(reference, dt, control_rate)
    plant = servo_plant(params, r.dtype)
    gain = -params.kp * plant.D  # (47)
    h = closed_loop_adjoint(plant, gain, Weights(Q=params.kp**2, P=1.0), r, dt)
    return _p_law(params.kp, -(h @ plant.B)[::s], r.dtype)


def hydraulic_laws(reference: ArrayLike, dt: float, params: ServoParams = TR400_JOINT1, *,
                   control_rate: float = 100.0) -> dict[str, SampledLaw]:
    """The four §6 laws for one joint: ``{"p", "velocity_ff", "lqt_simplified", "lqt_full"}``."""
    kw = {"control_rate": control_rate}
    return {
        "p": p_feedback_law(reference, dt, params.kp, **kw),
        "velocity_ff": velocity_feedforward_law(reference, dt, params.kp, params.K, **kw),
        "lqt_simplified": lqt_simplified_law(reference, dt, params.kp, params.K, **kw),
        "lqt_full": lqt_full_model_law(reference, dt, params, **kw),
    }


class SampledResponse(NamedTuple):
    """A sampled-control simulation on the fine grid ``t_j = j dt``.

    Attributes:
        t: ``(N+1,)`` [s]; z: ``(N+1, n)`` plant state; v: ``(N+1, m)`` held command;
        e: ``(N+1, p)`` error ``r - D z``.
    """

    t: Array
    z: Array
    v: Array
    e: Array


@functools.partial(jax.jit, static_argnames=("substeps",))
def _sampled_loop(Ad, Bd, D, Kfb, ff, z0, *, substeps):
    def control_step(z, ffk):
        v = Kfb @ (D @ z) + ffk  # measure, compute, hold

        def fine(zz, _):
            zz = Ad @ zz + Bd @ v  # exact ZOH over one fine step
            return zz, zz

        z_end, zs = jax.lax.scan(fine, z, None, length=substeps)
        return z_end, (zs, jnp.broadcast_to(v, (substeps, v.shape[0])))

    z_end, (zs, vs) = jax.lax.scan(control_step, z0, ff[:-1])
    n, m = z0.shape[0], ff.shape[1]
    v_last = Kfb @ (D @ z_end) + ff[-1]
    z = jnp.concatenate([z0[None], zs.reshape(-1, n)], axis=0)
    v = jnp.concatenate([vs.reshape(-1, m), v_last[None]], axis=0)
    return z, v


def simulate_sampled(plant: LinearSystem, law: SampledLaw, reference: ArrayLike, dt: float, *,
                     control_rate: float = 100.0, x0: ArrayLike | None = None) -> SampledResponse:
    """A sampled controller on a continuous linear plant: sample-and-hold, exact ZOH in between.

    At each control instant ``t_k = k / control_rate`` the output ``y_k = D z(t_k)`` is measured
    and ``v_k = law.feedback @ y_k + law.feedforward[k]`` is applied (no computation delay) and
    held until the next instant. The plant is advanced on the fine grid by its exact
    zero-order-hold map ``z_{j+1} = Ad z_j + Bd v`` (``lqtjax.zoh``, one matrix exponential):
    exact for a linear plant with an input constant over the fine step.

    Args:
        plant: ``LinearSystem``.
        law: :class:`SampledLaw` with ``M + 1`` control samples, ``M = N / substeps``.
        reference: ``(N+1, p)`` reference on the fine grid (for the error).
        dt: fine step [s]; ``1 / (control_rate dt)`` fine steps per control period.
        control_rate: controller frequency [Hz] (the TR400: 100 Hz).
        x0: ``(n,)`` initial state; default zero.

    Returns:
        :class:`SampledResponse`.
    """
    r, s = _control_grid(reference, dt, control_rate)
    M = (r.shape[0] - 1) // s
    if law.feedforward.shape[0] != M + 1:
        raise ValueError(
            f"law.feedforward has {law.feedforward.shape[0]} samples, but the reference has "
            f"{M + 1} control samples at {control_rate} Hz"
        )
    A, B, D = (jnp.asarray(a, r.dtype) for a in plant)
    Ad, Bd = zoh(A, B, float(dt))
    z0 = jnp.zeros((A.shape[0],), r.dtype) if x0 is None else jnp.asarray(x0, r.dtype)
    z, v = _sampled_loop(Ad, Bd, D, jnp.asarray(law.feedback, r.dtype),
                         jnp.asarray(law.feedforward, r.dtype), z0, substeps=s)
    t = dt * jnp.arange(r.shape[0], dtype=r.dtype)
    return SampledResponse(t, z, v, r - z @ D.T)
