"""Closed-loop simulation of the paper's laws on linear plants.

* :func:`simulate_affine` -- a time-varying affine state feedback ``u = G_k x + f_k`` on a
  continuous plant (RK4, G and f linear between samples), with optional saturation: the §4 loops.
* :func:`simulate_sampled` -- a sampled output-feedback law (:class:`SampledLaw`) with
  sample-and-hold and the exact zero-order-hold plant between fine steps: the §6 loops.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core.discretize import zoh
from lqtjax.core.numerics import rk4
from lqtjax.core.system import LinearSystem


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
