"""Trace-time checks of :func:`lqtjax.ilqt`'s arguments (shapes only: they fire under ``jit``).

The step and output functions are checked by ``jax.eval_shape`` on the state's and input's
shapes, so a step that returns the wrong shape is a ``ValueError`` naming it before anything
compiles.
"""

from __future__ import annotations

import jax
import numpy as np

from lqtjax.core import tv
from lqtjax.core.weights import Weights


def _shape_of(fn, *args):
    """The ``jax.eval_shape`` of ``fn(*args)``: a shape tuple, or the type when not one array."""
    out = jax.eval_shape(fn, *args)
    return tuple(out.shape) if isinstance(out, jax.ShapeDtypeStruct) else type(out).__name__


def _weight_batch(name, shape, size, steps):
    """The batch axes of a weight: those before a per-step ``(s, k, k)`` (Q, P) or before a
    ``(k, k)`` matrix (S, no time axis); none for the shapes of :func:`lqtjax.solve_tv`."""
    core = 3 if steps else 2
    if len(shape) > core:
        tail = tuple(shape[-core:])
        if tail[-2:] != (size, size) or (steps and tail[0] not in steps):
            per = " or ".join(f"(..., {s}, {size}, {size})" for s in steps)
            tv.shape_error(name, f"{per or f'(..., {size}, {size})'} (weights per path)", shape)
        return tuple(shape[:-core])
    tv.check_weight_shape(name, shape, size, steps)
    return ()


def check_ilqt(step, weights, reference, x0, u_init, output, u_ref, dtype) -> tuple:
    """Trace-time checks of :func:`ilqt`'s arguments; the broadcast batch shape.

    Raises:
        TypeError: ``step`` or ``output`` not callable where one is needed, ``weights`` not a
            ``Weights``.
        ValueError: a shape that does not fit, naming the argument and the expected and actual
            shapes: among them ``step(x, u)`` not returning one array of x's shape ``(n,)``.
    """
    if not callable(step):
        raise TypeError(f"step must be a function step(x, u) -> x_next, got {type(step).__name__}")
    if not isinstance(weights, Weights):
        raise TypeError(f"weights must be an lqtjax.Weights, got {type(weights).__name__}")
    sx, su, sr = np.shape(x0), np.shape(u_init), np.shape(reference)
    if len(sx) < 1 or sx[-1] == 0:
        tv.shape_error("x0", "(..., n) with n >= 1", sx)
    if len(su) < 2 or 0 in su[-2:]:
        tv.shape_error("u_init", "(..., N, m) with N, m >= 1", su)
    n, (N, m) = sx[-1], su[-2:]
    x_s, u_s = jax.ShapeDtypeStruct((n,), dtype), jax.ShapeDtypeStruct((m,), dtype)
    got = _shape_of(step, x_s, u_s)
    if got != (n,):
        raise ValueError(f"step(x, u) must return the next state, an array of shape ({n},) (x0 "
                         f"has {n} states, u_init {m} inputs), got {got}")
    if output is None:
        p = n
    elif callable(output):
        p = sr[-1] if sr else 0
        got = _shape_of(output, x_s)
        if got != (p,):
            raise ValueError(f"output(x) must return an array of shape ({p},) (the reference has "
                             f"{p} outputs), got {got}")
    else:
        if np.ndim(output) != 2 or np.shape(output)[1] != n or np.shape(output)[0] == 0:
            tv.shape_error("output", f"(p, {n}) (a linear output y = D x), or a function",
                           np.shape(output))
        p = np.shape(output)[0]
    batches = {"reference": tv.batch_axes("reference", sr, (N + 1, p), f"(..., {N + 1}, {p}) (N+1 "
                                     f"samples, as u_init has N = {N} steps, of {p} outputs)"),
               "x0": sx[:-1], "u_init": su[:-2]}
    if u_ref is not None:
        batches["u_ref"] = tv.batch_axes("u_ref", np.shape(u_ref), (N, m), f"(..., {N}, {m})")
    batches["weights.Q"] = _weight_batch("weights.Q", np.shape(weights.Q), p, (N, N + 1))
    batches["weights.P"] = _weight_batch("weights.P", np.shape(weights.P), m, (N,))
    if weights.S is not None:
        batches["weights.S"] = _weight_batch("weights.S", np.shape(weights.S), p, ())
    try:
        return tuple(np.broadcast_shapes(*batches.values()))
    except ValueError:
        got = ", ".join(f"{k} {v}" for k, v in batches.items())
        raise ValueError(f"the leading batch axes of the inputs must broadcast together, got "
                         f"{got}") from None
