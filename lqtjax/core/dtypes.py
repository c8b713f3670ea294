"""dtype checks of the solver's inputs, and the dtype a solve runs in (float32 or float64).

Run on dtypes only, so they fire at trace time too; :mod:`lqtjax.core.weights` and
:mod:`lqtjax.core.validation` both use them (kept apart so that neither imports the other).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# the arguments result_dtype receives from lqtjax.solve, by count (weights a Weights or not)
_SOLVE_ARGS = {8: ("system.A", "system.B", "system.D", "weights.Q", "weights.P", "weights.S",
                   "reference", "x0"),
               5: ("system.A", "system.B", "system.D", "reference", "x0")}


def _dtype_of(name: str, x):
    """The dtype ``x`` will have as an array, without converting tracers or raising JAX errors."""
    if hasattr(x, "dtype"):  # NumPy/JAX arrays and scalars, tracers, foreign array types
        try:
            return np.dtype(x.dtype)
        except TypeError:
            pass
    try:
        return np.asarray(x).dtype
    except jax.errors.TracerArrayConversionError:  # a list holding tracers
        return np.dtype(jnp.asarray(x).dtype)
    except ValueError as e:  # ragged nested lists
        raise ValueError(
            f"{name} must be an array or a nested list of equal-length rows, got a ragged "
            f"{type(x).__name__} ({str(e).split('. ')[-1].strip()})"
        ) from None


def check_dtype(name: str, x) -> None:
    """Check that ``x`` is real numeric data usable by the solver; names ``name`` on failure.

    Accepts float32/float64 and integer arrays, Python numbers, lists and tuples of numbers.
    Runs on dtypes only, so it also fires at trace time.

    Raises:
        TypeError: bool, string, object or other non-numeric data; float16/bfloat16 (or smaller)
            floats; complex data.
    """
    if x is None:
        return
    dtype = _dtype_of(name, x)
    what = ("a tracer" if isinstance(x, jax.core.Tracer) else
            "an array" if isinstance(x, np.ndarray | jax.Array) else f"a {type(x).__name__}")
    if dtype == np.bool_:
        raise TypeError(
            f"{name} must hold real numbers, got {what} of dtype bool; convert it explicitly, "
            "e.g. np.asarray(..., dtype=float), if the 0/1 values are meant"
        )
    if jnp.issubdtype(dtype, jnp.floating):
        if dtype.itemsize < 4:
            raise TypeError(
                f"{name} has dtype {dtype}: lqtjax.solve needs float32 or float64 (half "
                "precision is too coarse for the Riccati equation); convert it with "
                ".astype(np.float32)"
            )
        return
    if jnp.issubdtype(dtype, jnp.integer):
        return
    if jnp.issubdtype(dtype, jnp.complexfloating):
        raise TypeError(
            f"inputs must be real: {name} has dtype {dtype} (system, weights, reference, x0); "
            "pass its real part (np.real) if the imaginary part is zero"
        )
    shown = repr(x) if len(repr(x)) <= 40 else repr(x)[:37] + "..."
    remedy = ("convert it with float(...)" if isinstance(x, str | bytes) else
              "convert it with np.asarray(..., dtype=float)")
    raise TypeError(
        f"{name} must be a real number or a numeric array (float32, float64 or integer), got "
        f"{what} of dtype {dtype}: {shown}; {remedy}"
    )


def result_dtype(*arrays, names=None):
    """The floating dtype the solve runs in: the inputs' promoted dtype (default float if int).

    Each input is first checked with :func:`check_dtype`. ``names`` label the inputs in error
    messages; by default they are inferred from ``lqtjax.solve``'s call
    ``result_dtype(*system, *weights, reference, x0)`` (8 inputs, or 5 when ``weights`` is not a
    ``Weights``).
    """
    if names is None:
        names = _SOLVE_ARGS.get(len(arrays), tuple(f"input {i}" for i in range(len(arrays))))
    for name, a in zip(names, arrays, strict=True):
        check_dtype(name, a)
    # lists and Python numbers are weakly typed: they follow the arrays' dtype
    arrays = [a for a in arrays if a is not None and not isinstance(a, list | tuple)]
    dtype = jnp.result_type(*arrays)
    if jnp.issubdtype(dtype, jnp.complexfloating):
        raise TypeError(f"inputs must be real, got dtype {dtype} (system, weights, reference, x0)")
    if not jnp.issubdtype(dtype, jnp.floating):
        dtype = jnp.result_type(float)
    return dtype
