"""The locally optimal feedback of an :func:`lqtjax.ilqt` trajectory: ``K_k`` recomputed along it.

Around a trajectory ``(xbar, ubar)`` of ``x_{k+1} = f(x_k, u_k)`` (a converged iLQT solution),
the Gauss-Newton LQ model of the deviations ``dx_{k+1} = A_k dx_k + B_k du_k`` (``A_k = df/dx``,
``B_k = df/du`` at ``(xbar_k, ubar_k)``, ``C_k = dg/dx`` at ``xbar_k``) with the cost's quadratic
part ``1/2 sum_{k<N} (dx_k'C_k'Q_kC_k dx_k + du_k'P_k du_k) + 1/2 dx_N'C_N'S_N C_N dx_N`` has the
optimal policy ``du_k = K_k dx_k`` (its feedforward vanishes at an unconstrained optimum): the
time-varying LQR of the last Gauss-Newton step, so

    u_k = ubar_k + K_k (x_k - xbar_k)

is the locally optimal feedback law for the nonlinear plant (to first order in the deviation,
without the curvature of f and g). :func:`feedback_gains` computes ``K`` by one linearisation
(``jax.jacfwd``, ``vmap``-ed over time) and one Riccati pass (:func:`lqtjax.core.tv_passes.
riccati_pass`), the same ones as an iteration of ``lqt.ilqt``.

How it differs from ``ILQTSolution.K``: that is the gain of the *last iteration's* LQ step,
linearised at the iterate before its line search (the converged iterate itself only when the
last iteration made no step), and, with ``u_limits``, with zero rows for the inputs held at a
bound (:mod:`lqtjax.core.ilqt_limits`). :func:`feedback_gains` linearises at the trajectory
given and ignores any limits: the unconstrained LQR, whose command a limited plant then clips.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core import ilqt_steps as st
from lqtjax.core import tv
from lqtjax.core import validation as V
from lqtjax.core.ilqt import _weights
from lqtjax.core.ilqt_checks import check_ilqt
from lqtjax.core.weights import Weights


@functools.partial(jax.jit, static_argnames=("step", "output_fn"))
def _gains(step, output_fn, Q, P, S_N, D, x, u, mu):
    dtype = x.dtype

    def f(x, u):
        return jnp.asarray(step(x, u), dtype)

    g = None if output_fn is None else (lambda x: jnp.asarray(output_fn(x), dtype))

    def one(x, u):
        A, B, C = st.linearise(f, g, D, x, u)
        prob = st.Problem(Q, P, S_N, None, None, None, D)
        return st.gn_gains(A, B, C, prob, mu).K

    batch = x.shape[:-2]
    xf, uf = x.reshape((-1, *x.shape[-2:])), u.reshape((-1, *u.shape[-2:]))
    K = jax.vmap(one)(xf, uf)
    return K.reshape((*batch, *K.shape[1:]))


def feedback_gains(step, weights: Weights, x: ArrayLike, u: ArrayLike, *, output=None,
                   mu: float = 0.0) -> Array:
    """The feedback gains ``K (..., N, m, n)`` of the Gauss-Newton LQ model along ``(x, u)``.

    ``u_k + K_k (x_k' - x_k)`` is the locally optimal feedback around the trajectory for the
    plant ``step`` and the cost of :func:`lqtjax.ilqt` with ``weights`` (module docstring);
    the gains do not depend on the reference or ``u_ref``.

    Args:
        step: ``step(x (n,), u (m,)) -> x_next (n,)``, as for :func:`lqtjax.ilqt` (static).
        weights: ``lqt.Weights(Q, P, S)`` as for :func:`lqtjax.ilqt`, shared by the batch (no
            batch axes: Q a scalar, ``(p,)``, ``(p, p)``, ``(N, p, p)`` or ``(N+1, p, p)``; P
            a scalar, ``(m,)``, ``(m, m)`` or ``(N, m, m)``; S as Q without the time axis, or
            ``None``).
        x: ``(..., N+1, n)`` states of the trajectory (``ILQTSolution.x``).
        u: ``(..., N, m)`` its controls (``ILQTSolution.u``), the same batch axes.
        output: as for :func:`lqtjax.ilqt`: ``None`` (y = x), a ``(p, n)`` matrix D, or a
            function ``g(x (n,)) -> y (p,)`` (linearised along x).
        mu: Levenberg-Marquardt ``mu I`` added to ``P_k`` (``>= 0``; 0: the LQR of the cost).

    Returns:
        ``K (..., N, m, n)`` in the promoted dtype of ``x``, ``u`` and the weights.

    Raises:
        TypeError / ValueError: bad types or shapes, naming the argument (``x`` and ``u``
            whose batch axes or N differ, a step whose output is not ``(n,)``, a weight that
            does not fit, ``mu < 0``).
    """
    if not isinstance(weights, Weights):
        raise TypeError(f"weights must be an lqtjax.Weights, got {type(weights).__name__}")
    if not (isinstance(mu, int | float) and mu >= 0):
        raise ValueError(f"mu must be a number >= 0, got {mu!r}")
    sx, su = np.shape(x), np.shape(u)
    if len(sx) < 2 or 0 in sx[-2:]:
        tv.shape_error("x", "(..., N+1, n) (states of the trajectory)", sx)
    if len(su) < 2 or su[:-2] != sx[:-2] or su[-2] != sx[-2] - 1 or su[-1] == 0:
        want = ", ".join(str(d) for d in (*sx[:-2], sx[-2] - 1))
        tv.shape_error("u", f"({want}, m) (the batch axes of x {sx[:-2]}, N = {sx[-2] - 1} "
                       "steps)", su)
    if any(w is not None and np.ndim(w) > (2 if i == 2 else 3) for i, w in enumerate(weights)):
        raise ValueError("feedback_gains: weights must be shared by the batch (no batch axes), "
                         f"got shapes {[np.shape(w) for w in weights]}")
    D = None if output is None or callable(output) else output
    dtype = V.result_dtype(*weights, x, u, D, names=("weights.Q", "weights.P", "weights.S",
                                                        "x", "u", "output"))
    (N, m), n = su[-2:], sx[-1]
    if callable(output):
        out = jax.eval_shape(output, jax.ShapeDtypeStruct((n,), dtype))
        if not isinstance(out, jax.ShapeDtypeStruct) or len(out.shape) != 1:
            raise ValueError(f"output(x) must return an array of shape (p,), got "
                             f"{getattr(out, 'shape', type(out).__name__)}")
        p = out.shape[0]
    else:
        p = n if D is None else np.shape(D)[0]
    spec = lambda *s: jax.ShapeDtypeStruct(s, dtype)  # noqa: E731  (the checks use shapes)
    check_ilqt(step, weights, spec(N + 1, p), spec(n), spec(N, m), output, None, dtype)
    x, u = jnp.asarray(x, dtype), jnp.asarray(u, dtype)
    W = Weights(*(None if w is None else jnp.asarray(w, dtype) for w in weights))
    Q, P, S_N = _weights(W, N, m, p, dtype)
    if output is None:
        D = jnp.eye(n, dtype=dtype)
    elif D is not None:
        D = jnp.asarray(D, dtype)
    with jax.default_matmul_precision("highest"):
        return _gains(step, output if callable(output) else None, Q, P, S_N, D, x, u,
                      jnp.asarray(mu, dtype))
