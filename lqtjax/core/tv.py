"""``lqt.solve_tv``: linear quadratic tracking of a time-varying discrete-time plant.

The building block of an iterative LQT (Gauss-Newton on ``x_{k+1} = f(x_k, u_k)``: linearise
along a trajectory, solve this problem, line search, repeat). The problem, for k = 0..N-1:

    x_{k+1} = A_k x_k + B_k u_k + c_k,      y_k = D_k x_k,      e_k = y_k - r_k,
    J = 1/2 sum_{k<N} (e_k' Q_k e_k + v_k' P_k v_k) + 1/2 e_N' S_N e_N,    v_k = u_k - u_ref_k,

with ``S_N = S`` (plus ``Q_N`` when Q is given at all N+1 samples). It is
``method="discrete"``'s problem of :func:`lqtjax.solve` with the step matrices free: for
``A_k = Ad``, ``B_k = Bd`` (:func:`lqtjax.zoh`), ``Q_k = dt Q``, ``P_k = dt P``, ``c = 0``,
``u_ref = 0`` both define the same ``J_d = 1/2 e_N'S e_N + dt/2 sum_{k<N} (e_k'Q e_k +
u_k'P u_k)`` (y_N weighted by S only) and the same solution (tests/core/test_tv.py).

The value function is ``V_k(x) = 1/2 x'R_k x + h_k'x + const``, the costate
``λ_k = R_k x_k + h_k``. From ``R_N = D_N'S_N D_N``, ``h_N = -D_N'S_N r_N`` backwards:

    (R)  M_k = P_k + B_k' R_{k+1} B_k              (solves: Cholesky, M_k is SPD),
         K_k = -M_k^-1 B_k' R_{k+1} A_k,
         R_k = D_k'Q_k D_k + K_k' P_k K_k + (A_k + B_k K_k)' R_{k+1} (A_k + B_k K_k)
    (k)  k_k = -M_k^-1 (B_k' (R_{k+1} c_k + h_{k+1}) - P_k u_ref_k)
    (h)  h_k = -D_k'Q_k r_k + A_k' (R_{k+1} (B_k k_k + c_k) + h_{k+1})

and forwards ``u_k = K_k x_k + k_k``, ``x_{k+1} = A_k x_k + B_k u_k + c_k`` from ``x_0``. (R) is
the Joseph form of ``R_k = D'QD + A'RA - A'RB M^-1 B'RA``: a sum of PSD terms, symmetrised each
step, so it stays PSD in rounding. (R) runs once per plant and is shared by the references of
that plant; (k)-(h) run per reference (:mod:`lqtjax.core.tv_passes`). J is evaluated along the
rollout.

Batches: every array may carry leading batch axes that broadcast together (the references'
``r (..., N+1, p)``, and a plant per path for an iterative LQT: ``A (..., N, n, n)``, ...); the
solve is ``vmap``-ed over the broadcast batch, and an input without batch axes is not copied.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core import tv_passes as tp
from lqtjax.core import validation as V
from lqtjax.core.solve import (
    STATUS_MODEL_NONFINITE,
    STATUS_REFERENCE_NONFINITE,
    STATUS_RESULT_NONFINITE,
    STATUS_WEIGHTS_INVALID,
    STATUS_X0_NONFINITE,
    status_messages,
)
from lqtjax.core.weights import Weights, weight_matrix


class TVSystem(NamedTuple):
    """A time-varying discrete plant ``x_{k+1} = A_k x_k + B_k u_k + c_k``, ``y_k = D_k x_k``.

    The time axis is explicit: ``A`` and ``B`` have one entry per step (N), ``D`` one per sample
    (N+1) when it varies. Leading batch axes (``...``) give one plant per path; they broadcast
    with the batch axes of the reference.

    Attributes:
        A: ``(..., N, n, n)`` state matrices A_0..A_{N-1}.
        B: ``(..., N, n, m)`` input matrices.
        D: ``(p, n)`` constant output matrix, or ``(..., N+1, p, n)`` one per sample.
        c: ``(..., N, n)`` affine terms of the dynamics, or ``None`` (zero).
    """

    A: ArrayLike
    B: ArrayLike
    D: ArrayLike
    c: ArrayLike | None = None


class TVSolution(NamedTuple):
    """The solution of :func:`solve_tv`. ``...`` is the broadcast batch shape of the inputs.

    Attributes:
        x: ``(..., N+1, n)`` optimal states x_0..x_N.
        u: ``(..., N, m)`` optimal controls u_0..u_{N-1} (``lqt.solve``'s discrete ``u`` has
            N+1 rows, its last repeating ``u_{N-1}``; here there is no u_N).
        y: ``(..., N+1, p)`` outputs D_k x_k.
        h: ``(..., N+1, n)`` affine term of the value function (costate ``R_k x_k + h_k``).
        K: ``(N, m, n)`` feedback gains of ``u_k = K_k x_k + k_k``; ``(..., N, m, n)`` when the
            plant (A, B or D) has batch axes.
        k: ``(..., N, m)`` feedforward.
        R: ``(N+1, n, n)`` Riccati matrices (``(..., N+1, n, n)`` for a batched plant).
        cost: ``(...)`` J per reference.
        status: ``(...)`` int32, 0 when every check passed, else an OR of the ``STATUS_*`` bits
            of :mod:`lqtjax.core.solve` (:func:`lqtjax.status_messages` explains them).
    """

    x: Array
    u: Array
    y: Array
    h: Array
    K: Array
    k: Array
    R: Array
    cost: Array
    status: Array


class _Dims(NamedTuple):
    N: int
    n: int
    m: int
    p: int
    batch: tuple  # the broadcast batch shape


def shape_error(name, expected, shape, why=""):
    raise ValueError(f"{name} must have shape {expected}, got {tuple(shape)}{why}")


def batch_axes(name, shape, tail, expected):
    """Check that ``shape`` ends in ``tail``; return its leading (batch) axes."""
    if len(shape) < len(tail) or tuple(shape[len(shape) - len(tail):]) != tail:
        shape_error(name, expected, shape)
    return tuple(shape[:len(shape) - len(tail)])


def check_weight_shape(name, shape, size, steps):
    """Q: ``()``, ``(p,)``, ``(p, p)`` or per step ``(s, p, p)`` for s in ``steps``."""
    ok = shape in ((), (size,), (size, size)) or (
        len(shape) == 3 and shape[0] in steps and shape[1:] == (size, size))
    if not ok:
        per = "".join(f" or ({s}, {size}, {size}) (per step)" for s in steps)
        shape_error(name, f"(), ({size},), ({size}, {size}){per}", shape)


def check_tv(system: TVSystem, weights: Weights, reference, x0, u_ref) -> _Dims:
    """Trace-time checks of :func:`solve_tv`'s arguments; the problem's sizes and batch shape.

    Raises:
        TypeError: ``system`` not a ``TVSystem``, ``weights`` not a ``Weights``, or a
            non-numeric/bool/complex/half-precision array.
        ValueError: a shape that does not fit (the message names the argument, the expected
            and the actual shape), or batch axes that do not broadcast.
    """
    if not isinstance(system, TVSystem):
        raise TypeError(f"system must be an lqtjax.TVSystem, got {type(system).__name__}")
    if not isinstance(weights, Weights):
        raise TypeError(f"weights must be an lqtjax.Weights, got {type(weights).__name__}")
    for name, a in (*zip(("system.A", "system.B", "system.D", "system.c"), system, strict=True),
                    *zip(("weights.Q", "weights.P", "weights.S"), weights, strict=True),
                    ("reference", reference), ("x0", x0), ("u_ref", u_ref)):
        V.check_dtype(name, a)
    sA, sB, sD = (np.shape(a) for a in system[:3])
    if len(sA) < 3 or sA[-1] != sA[-2] or sA[-1] == 0 or sA[-3] == 0:
        shape_error("system.A", "(..., N, n, n) with N, n >= 1", sA)
    N, n = sA[-3], sA[-1]
    if len(sB) < 3 or sB[-1] == 0:
        shape_error("system.B", f"(..., {N}, {n}, m) with m >= 1", sB)
    m = sB[-1]
    batches = {"system.A": sA[:-3],
               "system.B": batch_axes("system.B", sB, (N, n, m), f"(..., {N}, {n}, m)")}
    if len(sD) < 2 or sD[-1] != n or sD[-2] == 0:
        shape_error("system.D", f"(p, {n}) or (..., {N + 1}, p, {n}) with p >= 1", sD)
    p = sD[-2]
    if len(sD) > 2:
        batches["system.D"] = batch_axes("system.D", sD, (N + 1, p, n), f"({p}, {n}) or "
                                    f"(..., {N + 1}, {p}, {n}) (one per sample k = 0..N)")
    if system.c is not None:
        batches["system.c"] = batch_axes("system.c", np.shape(system.c), (N, n), f"(..., {N}, {n})")
    batches["reference"] = batch_axes("reference", np.shape(reference), (N + 1, p),
                                 f"(..., {N + 1}, {p}) (N+1 = {N + 1} samples of the {p} "
                                 f"outputs of D, as A has N = {N} steps)")
    if x0 is not None:
        batches["x0"] = batch_axes("x0", np.shape(x0), (n,), f"(..., {n})")
    if u_ref is not None:
        batches["u_ref"] = batch_axes("u_ref", np.shape(u_ref), (N, m), f"(..., {N}, {m})")
    check_weight_shape("weights.Q", np.shape(weights.Q), p, (N, N + 1))
    check_weight_shape("weights.P", np.shape(weights.P), m, (N,))
    if weights.S is not None:
        check_weight_shape("weights.S", np.shape(weights.S), p, ())
    try:
        batch = np.broadcast_shapes(*batches.values())
    except ValueError:
        got = ", ".join(f"{k} {v}" for k, v in batches.items())
        raise ValueError(f"the leading batch axes of the inputs must broadcast together, got "
                         f"{got}") from None
    return _Dims(N, n, m, p, tuple(batch))


def per_step(w, name, size, N, dtype):
    """``(N, size, size)`` running weights and the ``(size, size)`` weight at k = N (Q_N)."""
    w = jnp.asarray(w, dtype)
    if w.ndim == 3:
        return (w[:N], w[N]) if w.shape[0] == N + 1 else (w, jnp.zeros((size, size), dtype))
    W = weight_matrix(w, size, name, dtype)
    return jnp.broadcast_to(W, (N, size, size)), jnp.zeros((size, size), dtype)


def _one(A, B, c, D, r, x0, u_ref, Q, P, S_N, gains):
    """One problem (no batch axes; ``D (N+1, p, n)``); ``gains`` ``None``: run (R) here."""
    N = A.shape[0]
    if gains is None:
        gains = _gains(A, B, D, Q, P, S_N)
    w = -jnp.einsum("kpn,kpq,kq->kn", D[:N], Q, r[:N])  # -D_k' Q_k r_k
    h, k = tp.affine_pass(A, B, c, w, P, u_ref, gains, -D[N].T @ S_N @ r[N])
    x, u = tp.forward_pass(A, B, c, gains.K, k, x0)
    J = tp.cost(D, Q, P, S_N, r, u_ref, x, u)
    y = jnp.einsum("kpn,kn->kp", D, x)
    status = _status((A, B, c, D, Q, P, S_N), (r, u_ref), x0, (x, u, h, J, gains.R, gains.K),
                     Q, P, S_N)
    return TVSolution(x=x, u=u, y=y, h=h, K=gains.K, k=k, R=gains.R, cost=J, status=status)


def _finite(arrays):
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(a)) for a in arrays]))


def _status(model, refs, x0, results, Q, P, S_N):
    """The ``STATUS_*`` bits of one problem (as ``lqt.solve``'s)."""
    model_ok, r_ok, x0_ok = _finite(model), _finite(refs), _finite([x0])
    weights_ok = (jnp.all(V.weight_diagnostics(P, definite=True, xp=jnp).ok)
                  & jnp.all(V.weight_diagnostics(Q, definite=False, xp=jnp).ok)
                  & V.weight_diagnostics(S_N, definite=False, xp=jnp).ok)
    in_ok = model_ok & r_ok & x0_ok
    status = (jnp.where(r_ok, 0, STATUS_REFERENCE_NONFINITE)
              | jnp.where(x0_ok, 0, STATUS_X0_NONFINITE)
              | jnp.where(model_ok, 0, STATUS_MODEL_NONFINITE)
              | jnp.where(weights_ok | ~model_ok, 0, STATUS_WEIGHTS_INVALID)
              | jnp.where(_finite(results) | ~in_ok, 0, STATUS_RESULT_NONFINITE))
    return status.astype(jnp.int32)


def _flat(a, batch, core):
    """``(a (B, *core) or a, in_axis)``: ``a`` with its batch broadcast to ``batch`` and
    flattened, or ``a`` itself (axis ``None``) when it has no batch axes."""
    if a.ndim == core:
        return a, None
    a = jnp.broadcast_to(a, (*batch, *a.shape[a.ndim - core:]))
    return a.reshape((-1, *a.shape[len(batch):])), 0


def _gains(A, B, D, Q, P, S_N) -> tp.TVGains:
    """The Riccati pass (R) of one plant: ``D (N+1, p, n)``, ``Q (N, p, p)``."""
    N = A.shape[0]
    W = jnp.einsum("kpn,kpq,kqj->knj", D[:N], Q, D[:N])  # D_k' Q_k D_k
    return tp.riccati_pass(A, B, W, P, D[N].T @ S_N @ D[N])


_CORE = {"A": 3, "B": 3, "c": 2, "r": 2, "x0": 1, "u_ref": 2}  # trailing (non-batch) axes


@jax.jit
def _solve_tv(system, weights, reference, x0, u_ref):
    """The compiled solve: arrays in the solve's dtype, ``c``, ``x0``, ``u_ref`` filled in."""
    A, B, D, c = system
    N, m, p = A.shape[-3], B.shape[-1], D.shape[-2]
    dtype = A.dtype
    if D.ndim == 2:
        D = jnp.broadcast_to(D, (N + 1, *D.shape))
    inputs = {"A": A, "B": B, "c": c, "D": D, "r": reference, "x0": x0, "u_ref": u_ref}
    core = {**_CORE, "D": 3}
    batch = jnp.broadcast_shapes(*(a.shape[:a.ndim - core[k]] for k, a in inputs.items()))
    Q, Q_N = per_step(weights.Q, "Q", p, N, dtype)
    P, _ = per_step(weights.P, "P", m, N, dtype)
    S_N = weight_matrix(weights.S, p, "S", dtype) + Q_N
    if not batch:
        return _one(A, B, c, D, reference, x0, u_ref, Q, P, S_N, None)
    flat = {k: _flat(a, batch, core[k]) for k, a in inputs.items()}
    plant_batched = any(flat[k][1] is not None for k in ("A", "B", "D"))
    gains = None if plant_batched else _gains(A, B, D, Q, P, S_N)  # once for every reference
    order = ("A", "B", "c", "D", "r", "x0", "u_ref")
    sol = jax.vmap(_one, in_axes=(*(flat[k][1] for k in order), None, None, None, None))(
        *(flat[k][0] for k in order), Q, P, S_N, gains)
    sol = jax.tree.map(lambda a: a.reshape((*batch, *a.shape[1:])), sol)
    if not plant_batched:  # not broadcast over the references
        sol = sol._replace(K=gains.K, R=gains.R)
    return sol


def solve_tv(system: TVSystem, weights: Weights, reference: ArrayLike,
             x0: ArrayLike | None = None, *, u_ref: ArrayLike | None = None) -> TVSolution:
    """Linear quadratic tracking of a time-varying discrete plant (module docstring).

    Minimises ``J = 1/2 sum_{k<N} (e_k'Q_k e_k + (u_k - u_ref_k)'P_k (u_k - u_ref_k))
    + 1/2 e_N'S_N e_N``, ``e_k = D_k x_k - r_k``, subject to
    ``x_{k+1} = A_k x_k + B_k u_k + c_k``.

    Args:
        system: :class:`TVSystem`: ``A (..., N, n, n)``, ``B (..., N, n, m)``,
            ``D (p, n)`` or ``(..., N+1, p, n)``, ``c (..., N, n)`` or ``None``.
        weights: ``lqt.Weights(Q, P, S)``. Q: a scalar, ``(p,)`` diagonal or ``(p, p)``
            matrix for every step, or per step ``(N, p, p)`` (k < N) or ``(N+1, p, p)`` (its
            last entry adds to S at k = N). P: a scalar, ``(m,)``, ``(m, m)`` or per step
            ``(N, m, m)``. S: a scalar, ``(p,)``, ``(p, p)`` or ``None`` (zero). Weights carry
            no batch axes (``vmap`` for that).
        reference: ``(..., N+1, p)`` r_0..r_N.
        x0: ``(..., n)`` initial state, default zeros.
        u_ref: ``(..., N, m)`` control reference, default zeros.

    All leading batch axes (``...``) broadcast together; the solve is ``vmap``-ed over them.
    The Riccati pass runs once when A, B and D carry no batch axes, once per path otherwise.

    Returns:
        :class:`TVSolution`, in the promoted dtype of the inputs (float32 stays float32).

    Raises:
        TypeError / ValueError: on bad types or shapes (at trace time, also under ``jit``),
            naming the argument; and, for concrete inputs, when ``status`` is not 0
            (non-finite input or result, P not positive definite, Q or S not PSD). Under a
            caller's ``jit``/``vmap``/``grad`` nothing can raise: read ``sol.status`` (0 when
            every check passed) or pass the solution to :func:`lqtjax.check`.

    Compiled at its entry (``jax.jit``; a new shape or dtype compiles anew); differentiable
    with ``jax.grad``/``jax.jvp`` in every array argument.
    """
    N, n, m, _, _ = check_tv(system, weights, reference, x0, u_ref)
    names = ("system.A", "system.B", "system.D", "system.c", "weights.Q", "weights.P",
             "weights.S", "reference", "x0", "u_ref")
    dtype = V.result_dtype(*system, *weights, reference, x0, u_ref, names=names)
    A, B, D, c = (None if a is None else jnp.asarray(a, dtype) for a in system)
    c = jnp.zeros((N, n), dtype) if c is None else c
    x0 = jnp.zeros((n,), dtype) if x0 is None else jnp.asarray(x0, dtype)
    u_ref = jnp.zeros((N, m), dtype) if u_ref is None else jnp.asarray(u_ref, dtype)
    W = Weights(*(None if w is None else jnp.asarray(w, dtype) for w in weights))
    with jax.default_matmul_precision("highest"):  # as lqt.solve: no TF32 on GPUs
        sol = _solve_tv(TVSystem(A, B, D, c), W, jnp.asarray(reference, dtype), x0, u_ref)
    status = V.concrete(sol.status)
    if status is not None and status.any():
        raise ValueError("lqtjax.solve_tv: " + "; ".join(status_messages(status)))
    return sol
