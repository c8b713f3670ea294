"""Tuning parameters (log-weights) and the loss terms of a batch of closed-loop signals."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core.weights import Weights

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
