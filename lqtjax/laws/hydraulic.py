"""§6, one hydraulic joint (7)-(9) under a sampled P controller that measures position only.

Every law is ``v_k = -Kp z1_k + f_k`` (a :class:`~lqtjax.laws.simulation.SampledLaw`):
:func:`p_feedback_law` (44), :func:`velocity_feedforward_law` (46), :func:`lqt_simplified_law`
(41)-(43) and :func:`lqt_full_model_law` (47) with the sub-optimal ``h`` of
:func:`closed_loop_adjoint`. The servo itself (:class:`lqtjax.plants.servos.ServoParams`) is plant
data.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core.numerics import ramp_step
from lqtjax.core.solve import Solution, solve
from lqtjax.core.weights import Weights, as_matrices
from lqtjax.laws.computed_torque import finite_differences
from lqtjax.laws.simulation import SampledLaw, _check_reference, _control_grid
from lqtjax.plants.servos import TR400_JOINT1, ServoParams, servo_plant
from lqtjax.plants.systems import LinearSystem, single_integrator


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
