"""The optimiser loop: jit-compiled optax steps, gradient mode, early stopping, evaluation."""

from __future__ import annotations

import functools
import hashlib
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array
from jax.flatten_util import ravel_pytree
from jax.typing import ArrayLike

from lqtjax.core.weights import Weights
from lqtjax.tuning._objective import (
    LossTerms,
    TuningParams,
    to_kp,
    to_weights,
)
from lqtjax.tuning._problems import (
    TuningProblem,
)

# ----------------------------------------------------------------------------- the optimiser
#: ``mode="auto"`` uses forward mode (``jax.jacfwd``) up to this many trainable scalars, reverse
#: mode (``jax.grad``) above. Forward mode costs one primal plus one tangent per parameter and
#: stores nothing; reverse mode costs a fixed multiple of the primal and stores the rollout.
#: Measured on the 2-link MJX arm (8 references, 2 s at 1 kHz, float64, 2 CPU cores): jacfwd
#: 0.32 / 0.61 / 0.88 / 2.5 s for 4 / 8 / 16 / 32 parameters, grad 0.97 s; compile 23 s vs 38 s.
FORWARD_MAX_PARAMS = 16
MODES = ("auto", "forward", "reverse")


class TuneResult(NamedTuple):
    """What :func:`tune` returns.

    Attributes:
        params: the best :class:`TuningParams` (lowest loss seen); weights: as ``lqt.Weights``;
        kp: its P gains (or None).
        history: :class:`LossTerms` of NumPy ``(steps_run,)`` arrays, row k at the parameters
            after k updates.
        best_step: the row of ``history`` that ``params`` come from; best_loss: its loss.
        final_params: the parameters after the last update (not evaluated).
        mode: ``"forward"`` or ``"reverse"``; status: ``"completed"``, ``"early_stopped"`` or
        ``"non_finite"``; seconds: wall time including compilation.
        train_digests: fingerprints of the training references (see :func:`evaluate`).
    """

    params: TuningParams
    weights: Weights
    kp: Array | None
    history: LossTerms
    best_step: int
    best_loss: float
    final_params: TuningParams
    mode: str
    status: str
    seconds: float
    train_digests: frozenset


def gradient_mode(n_params: int, mode: str = "auto", forward_only: bool = False) -> str:
    """``"forward"`` or ``"reverse"`` for ``n_params`` trainable scalars (``mode="auto"``:
    forward up to :data:`FORWARD_MAX_PARAMS`, reverse above). ``forward_only`` (a problem on
    a constrained MJX plant, whose constraint solver reverse mode cannot differentiate):
    ``"auto"`` is always forward and ``"reverse"`` raises ValueError."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if forward_only and mode == "reverse":
        raise ValueError(
            "mode='reverse' cannot differentiate this problem: its MJX plant has constraints "
            "(joint limits or contacts) solved in a while_loop that reverse mode does not "
            "support; use mode='forward' or 'auto' (jax.jacfwd)")
    if mode == "auto":
        return "forward" if forward_only or n_params <= FORWARD_MAX_PARAMS else "reverse"
    return mode


def _mask(params, trainable) -> tuple[bool, ...]:
    leaves = jax.tree.leaves(params)
    if trainable is None:
        return (True,) * len(leaves)
    try:
        full = jax.tree.map(lambda t, p: jax.tree.map(lambda _: t, p), trainable, params)
    except (ValueError, TypeError) as err:
        raise ValueError(f"trainable must be a pytree of bools shaped like params (a prefix of "
                         f"{jax.tree.structure(params)}), got {trainable!r}") from err
    flags = jax.tree.leaves(full)
    if not all(isinstance(f, bool | np.bool_) for f in flags):
        raise ValueError(f"trainable must hold Python bools, got {trainable!r}")
    return tuple(bool(f) for f in flags)


def _split(leaves, mask):
    return ([x for x, m in zip(leaves, mask, strict=True) if m],
            [x for x, m in zip(leaves, mask, strict=True) if not m])


def _join(treedef, mask, train, frozen):
    it_t, it_f = iter(train), iter(frozen)
    return jax.tree.unflatten(treedef, [next(it_t) if m else next(it_f) for m in mask])


@functools.partial(jax.jit, static_argnames=("loss", "treedef", "mask", "mode"))
def _value_and_grad(train, frozen, references, *, loss, treedef, mask, mode):
    def f(tr):
        return loss(_join(treedef, mask, tr, frozen), references)

    if mode == "forward":  # one primal, one tangent per trainable scalar (vmapped)
        flat, unravel = ravel_pytree(train)

        def g(v):
            total, terms = f(unravel(v))
            return total, terms

        jac, terms = jax.jacfwd(g, has_aux=True)(flat)
        return terms, unravel(jac)
    (_, terms), grads = jax.value_and_grad(f, has_aux=True)(train)
    return terms, grads


@functools.partial(jax.jit, static_argnames=("optimizer",))
def _apply(grads, opt_state, train, *, optimizer):
    updates, opt_state = optimizer.update(grads, opt_state, train)
    return optax.apply_updates(train, updates), opt_state


class _Setup(NamedTuple):
    loss: Callable
    references: Array
    treedef: Any
    mask: tuple[bool, ...]
    train: list
    frozen: list
    mode: str


def _setup(problem, params, references, mode, trainable) -> _Setup:
    """Check the inputs of :func:`tune` / :func:`value_and_grad` and split the parameters."""
    loss, check = _loss_and_check(problem)
    references = _check_batch(references)
    if check is not None:
        check(params, references)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    mask = _mask(params, trainable)
    leaves, treedef = jax.tree.flatten(params)
    train, frozen = _split(leaves, mask)
    n_train = sum(int(np.size(x)) for x in train)
    if n_train == 0:
        raise ValueError("nothing to tune: trainable freezes every parameter")
    forward_only = bool(getattr(problem, "forward_only", False))
    return _Setup(loss, references, treedef, mask, train, frozen,
                  gradient_mode(n_train, mode, forward_only))


def value_and_grad(problem: TuningProblem | Callable, params: TuningParams,
                   references: ArrayLike, *, mode: str = "auto",
                   trainable=None) -> tuple[LossTerms, TuningParams]:
    """The loss terms and the gradient of ``total`` with respect to ``params`` (jit-compiled,
    the function :func:`tune` steps with). Frozen leaves get zero gradients.

    Args: as :func:`tune`.

    Returns:
        ``(LossTerms, grads)`` with ``grads`` shaped like ``params``.
    """
    st = _setup(problem, params, references, mode, trainable)
    terms, grads = _value_and_grad(st.train, st.frozen, st.references, loss=st.loss,
                                   treedef=st.treedef, mask=st.mask, mode=st.mode)
    zeros = [jnp.zeros_like(x) for x in st.frozen]
    return terms, _join(st.treedef, st.mask, grads, zeros)


@functools.lru_cache(maxsize=16)
def _adam(learning_rate: float) -> optax.GradientTransformation:
    return optax.adam(learning_rate)  # cached: the same optimiser hits the jit cache


def digests(references: ArrayLike) -> tuple[str, ...]:
    """A fingerprint (SHA-1 of the float64 samples) of each reference of a batch."""
    r = np.asarray(references, np.float64)
    return tuple(hashlib.sha1(np.ascontiguousarray(x).tobytes()).hexdigest() for x in r)


def _check_batch(references) -> Array:
    references = jnp.asarray(references)
    if references.ndim < 1 or references.shape[0] == 0:
        raise ValueError(f"references is an empty batch (shape {references.shape}); give B >= 1")
    return references


def _loss_and_check(problem):
    if isinstance(problem, TuningProblem):
        return problem.loss, problem.check
    if callable(problem):
        return problem, None
    raise ValueError(f"problem must be a TuningProblem or a loss function, got {problem!r}")


class _Progress:
    """tqdm if installed (and wanted), else a line every ``every`` steps; nothing if quiet."""

    def __init__(self, steps: int, progress: bool, every: int):
        self.bar, self.on, self.every = None, progress, max(int(every), 1)
        if progress:
            try:
                from tqdm import tqdm
            except ImportError:
                return
            self.bar = tqdm(total=steps, desc="tune", leave=True)

    def update(self, k: int, terms: LossTerms, best: float) -> None:
        if self.bar is not None:
            self.bar.set_postfix(loss=f"{float(terms.total):.4g}", best=f"{best:.4g}",
                                 refresh=False)
            self.bar.update(1)
        elif self.on and k % self.every == 0:
            print(f"step {k:5d}  loss {float(terms.total):.6g}  rms {float(terms.rms):.4g}  "
                  f"limit {float(terms.limit_ratio):.3f}  best {best:.6g}", flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def tune(problem: TuningProblem | Callable, params: TuningParams, references: ArrayLike, *,
         steps: int = 100, optimizer: optax.GradientTransformation | None = None,
         learning_rate: float = 0.05, mode: str = "auto", trainable=None,
         batch_size: int | None = None, seed: int = 0, patience: int | None = None,
         min_delta: float = 0.0, progress: bool = True, print_every: int = 10) -> TuneResult:
    """Minimise the problem's loss over the training ``references`` with optax.

    Each step evaluates the loss and its gradient at the current parameters (one jit-compiled
    function, cached across calls with the same problem, optimiser and mask) and applies one
    optimiser update. Deterministic: the same inputs and ``seed`` give the same history.

    Args:
        problem: a :class:`TuningProblem` (or a bare ``loss(params, references)``).
        params: the starting :class:`TuningParams` (e.g. ``problem.init()``, the paper's).
        references: ``(B, N+1, p)`` training references, ``B >= 1``.
        steps: maximum number of updates.
        optimizer: any ``optax.GradientTransformation`` (default ``optax.adam(learning_rate)``);
            ``optax.masked`` works too, but ``trainable`` also saves the gradient's cost.
        mode: ``"auto"`` (forward mode up to :data:`FORWARD_MAX_PARAMS` trainable scalars, else
            reverse; always forward for a problem with ``forward_only``, a constrained MJX
            plant), ``"forward"`` (``jax.jacfwd``) or ``"reverse"`` (``jax.grad``).
        trainable: a pytree prefix of ``params`` with bool leaves (e.g.
            ``TuningParams(log_q=True, log_p=False, log_s=None, log_kp=True)``); frozen leaves
            keep their values. Default: every leaf.
        batch_size: use a random minibatch of this many references per step (seeded); default
            the whole batch.
        seed: seed of the minibatch sampling.
        patience, min_delta: stop when the best loss has not improved by more than
            ``min_delta`` for ``patience`` steps (None: never).
        progress: show a tqdm bar if tqdm is installed, else print every ``print_every`` steps;
            False: quiet.

    Returns:
        :class:`TuneResult`.

    Raises:
        ValueError: on an unknown ``mode``, a ``trainable`` that does not match ``params``,
            nothing to train, a parameter pytree that does not fit the problem, an empty or
            misshapen batch, or a bad ``batch_size``.
    """
    start = time.perf_counter()
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    st = _setup(problem, params, references, mode, trainable)
    n_refs = st.references.shape[0]
    if batch_size is not None and not 1 <= batch_size <= n_refs:
        raise ValueError(f"batch_size must be an int in [1, {n_refs}], got {batch_size!r}")
    optimizer = _adam(float(learning_rate)) if optimizer is None else optimizer
    train, frozen = st.train, st.frozen
    opt_state = optimizer.init(train)
    key = jax.random.PRNGKey(seed)
    static = {"loss": st.loss, "treedef": st.treedef, "mask": st.mask, "mode": st.mode}
    rows, best, best_train, best_step, improved, status = [], math.inf, train, 0, 0, "completed"
    bar = _Progress(steps, progress, print_every)
    try:
        for k in range(steps):
            refs = st.references
            if batch_size is not None:  # a seeded minibatch of the training references
                perm = np.asarray(jax.random.permutation(jax.random.fold_in(key, k), n_refs))
                refs = refs[np.sort(perm[:batch_size])]
            terms, grads = _value_and_grad(train, frozen, refs, **static)
            terms = LossTerms(*(float(v) for v in terms))
            rows.append(terms)
            if not math.isfinite(terms.total):
                status = "non_finite"
                break
            if terms.total < best - min_delta:
                improved = k
            if terms.total < best:
                best, best_train, best_step = terms.total, train, k
            bar.update(k, terms, best)
            if patience is not None and k - improved >= patience:
                status = "early_stopped"
                break
            train, opt_state = _apply(grads, opt_state, train, optimizer=optimizer)
    finally:
        bar.close()
    best_params = _join(st.treedef, st.mask, best_train, frozen)
    history = LossTerms(*(np.asarray(col) for col in zip(*rows, strict=True))) if rows else \
        LossTerms(*(np.zeros(0) for _ in LossTerms._fields))
    return TuneResult(best_params, to_weights(best_params), to_kp(best_params), history,
                      best_step, best, _join(st.treedef, st.mask, train, frozen), st.mode,
                      status, time.perf_counter() - start, frozenset(digests(st.references)))


# ----------------------------------------------------------------------------- evaluation
@functools.partial(jax.jit, static_argnames=("loss",))
def _evaluate(params, references, *, loss):
    return loss(params, references)[1]


def evaluate(problem: TuningProblem | Callable, params: TuningParams | TuneResult,
             references: ArrayLike) -> LossTerms:
    """The loss terms of ``params`` on ``references`` (jit-compiled; Python floats).

    Given a :class:`TuneResult`, its tuned parameters are scored and the references must be
    held out: a reference that was in the training batch raises ValueError.
    """
    loss, check = _loss_and_check(problem)
    references = _check_batch(references)
    if isinstance(params, TuneResult):
        seen = [i for i, d in enumerate(digests(references)) if d in params.train_digests]
        if seen:
            raise ValueError(f"references {seen} were in the training batch; evaluate tuned "
                             "weights on held-out references")
        params = params.params
    if check is not None:
        check(params, references)
    return LossTerms(*(float(v) for v in _evaluate(params, references, loss=loss)))


def compare(problem: TuningProblem | Callable, references: ArrayLike,
            candidates: dict[str, TuningParams | TuneResult]) -> dict[str, LossTerms]:
    """:func:`evaluate` every candidate (e.g. ``{"paper": problem.init(), "tuned": result}``)
    on the same references under the same limits."""
    return {name: evaluate(problem, p, references) for name, p in candidates.items()}


def improvement(before: LossTerms, after: LossTerms) -> float:
    """Relative decrease of the total loss, ``1 - after.total / before.total``."""
    return 1.0 - after.total / before.total
