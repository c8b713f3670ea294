"""A prepared plan: the reference-independent half of ``lqt.solve``, computed once, reused.

``lqt.solve`` runs two halves in one compiled call: what depends only on the plant, the
weights, ``dt``, ``N`` and the options (the scheme's element, the Riccati pass, the step maps
of (17)/(19), the gains (14)), and what depends on the reference (the adjoint and forward
passes, the control, the cost, the status). :func:`prepare` runs the first half and returns it
as a :class:`Plan`; :func:`solve_plan` runs only the second, so a loop over references (a
controller re-planning, a data set generated in chunks) pays for the Riccati pass once::

    plan = lqt.prepare(system, lqt.Weights(Q=1e4), dt=1e-3, n_steps=4000)
    sol = lqt.solve_plan(plan, reference, x0)  # reference (..., 4001, p)

Both halves are the functions ``lqt.solve`` itself composes
(:func:`lqtjax.core.solve.prepare_core`, :func:`lqtjax.core.solve.solve_core`), so a plan's
solution is bitwise the one of ``lqt.solve`` with the same arguments (tested for both methods,
every horizon and strategy, batch shapes, x0 shapes and decoupled plants).

A ``Plan`` is a pytree: its arrays (plant, weights, element, ``R``, step maps, gains) are
leaves, its options (``dt``, ``n_steps``, method, horizon, strategy, dtype, decoupled blocks)
static metadata. It can be passed into and returned from the caller's ``jit``, and
differentiated: ``jax.grad`` of a loss of ``solve_plan(prepare(system, weights(q), ...), r)``
flows through ``prepare`` to the weights.
"""

from __future__ import annotations

import dataclasses
import functools
import operator

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from lqtjax.core import solve as S
from lqtjax.core import validation as V
from lqtjax.core.decouple import Group, block_problems, solve_groups
from lqtjax.core.solution import (
    OUTPUTS,
    STATUS_ARE_UNCERTIFIED,
    STATUS_RESULT_NONFINITE,
    Solution,
    status_messages,
)
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights


@functools.partial(jax.tree_util.register_dataclass,
                   data_fields=["system", "weights", "cores"],
                   meta_fields=["dt", "n_steps", "method", "horizon", "strategy", "dtype",
                                "blocks"])
@dataclasses.dataclass(frozen=True)
class Plan:
    """What :func:`prepare` computed: everything of a solve but the per-reference passes.

    Attributes:
        system: ``LinearSystem`` ``A (n, n)``, ``B (n, m)``, ``D (p, n)`` in the plan's dtype.
        weights: ``Weights`` of full matrices ``Q (p, p)``, ``P (m, m)``, ``S (p, p)``.
        cores: one :class:`lqtjax.core.solve.Core` (the element, ``R (N+1, n, n)``, the step
            maps, the gains, the plant and weight status) for a coupled plan; for a decoupled
            one, one ``Core`` per group of ``blocks``, each with a leading axis of its ``K``
            blocks.
        dt: sample period [s] (static).
        n_steps: N, the references' ``N+1`` samples (static).
        method, horizon: as in ``lqt.solve`` (static).
        strategy: the strategy's name, ``"auto"`` resolved at :func:`prepare` (static).
        dtype: the dtype's name, e.g. ``"float64"`` (static).
        blocks: the groups of :mod:`lqtjax.core.decouple`, ``None`` when coupled (static).
    """

    system: LinearSystem
    weights: Weights
    cores: tuple
    dt: float
    n_steps: int
    method: str
    horizon: str
    strategy: str
    dtype: str
    blocks: tuple[Group, ...] | None = None

    def solve(self, reference: ArrayLike, x0: ArrayLike | None = None, *,
              outputs: tuple[str, ...] = OUTPUTS) -> Solution:
        """``solve_plan(self, reference, x0, outputs=outputs)``: see :func:`solve_plan`."""
        return solve_plan(self, reference, x0, outputs=outputs)

    @property
    def R(self):
        """``(N+1, n, n)`` the Riccati solution (block-diagonal for a decoupled plan)."""
        return self.cores[0].ric.R if self.blocks is None else self._assembled("R")

    @property
    def G(self):
        """``(N+1, m, n)`` the feedback gains (14)."""
        return self.cores[0].gains.G if self.blocks is None else self._assembled("G")

    def _assembled(self, name: str):
        """A decoupled plan's full ``R`` or ``G``, put together by one :func:`solve_plan`."""
        zeros = jnp.zeros((self.n_steps + 1, self.system.n_outputs))
        return getattr(solve_plan(self, zeros, outputs=(name,)), name)


def _options(plan: Plan) -> dict:
    return dict(dt=plan.dt, method=plan.method, horizon=plan.horizon, strategy=plan.strategy)


@functools.partial(jax.jit, static_argnames=("dt", "n_steps", "method", "horizon", "strategy",
                                             "blocks"))
def _prepare(system, W, *, dt, n_steps, method, horizon, strategy, blocks):
    """The compiled first half: ``(cores, status)`` of a :class:`Plan` (full matrices in its
    dtype; ``status``: :func:`plan_status`, computed in the same call)."""
    one = functools.partial(S.prepare_core, n_steps=n_steps, dt=dt, method=method,
                            horizon=horizon, strategy=strategy)
    if blocks is None:
        cores = (one(system, W),)
    else:
        cores = tuple(jax.vmap(one)(sys_g, W_g)
                      for sys_g, W_g in block_problems(blocks, system, W))
    return cores, _status(system, W, cores, blocks)


def _resolve_dtype(dtype):
    if dtype is None:
        return None
    dtype = jax.dtypes.canonicalize_dtype(np.dtype(dtype))
    if dtype not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise TypeError(f"dtype must be float32 or float64 (float64 needs jax_enable_x64), "
                        f"got {dtype}")
    return dtype


def _check_steps(n_steps) -> int:
    if isinstance(n_steps, bool) or not isinstance(n_steps, int | np.integer):
        raise TypeError(f"n_steps must be a Python int (static: the references' N), got "
                        f"{n_steps!r} ({type(n_steps).__name__})")
    if n_steps < 1:
        raise ValueError(f"n_steps must be >= 1 (references of N+1 >= 2 samples), got {n_steps}")
    return int(n_steps)


def plan_status(plan: Plan):
    """``()`` int32: the ``STATUS_*`` bits every reference solved with ``plan`` carries from
    the plant and the weights (non-finite or invalid; ARE not certified; ``R`` not finite)."""
    return _status(plan.system, plan.weights, plan.cores, plan.blocks)


def _status(system, W, cores, blocks):
    if blocks is None:
        model_ok, bits = cores[0].model_ok, cores[0].model_bits
    else:  # the whole problem's checks, as lqt.solve's (a block is judged at its own size)
        model_ok, bits = S.model_status(system, W)
    are_ok = functools.reduce(operator.and_, [jnp.all(c.ric.ok) for c in cores])
    r_ok = functools.reduce(operator.and_, [jnp.all(jnp.isfinite(c.ric.R)) for c in cores])
    return (bits | jnp.where(are_ok | ~model_ok, 0, STATUS_ARE_UNCERTIFIED)
            | jnp.where(r_ok | ~model_ok, 0, STATUS_RESULT_NONFINITE)).astype(jnp.int32)


def prepare(system: LinearSystem, weights: Weights, dt: float, n_steps: int, *,
            method: str = "continuous", horizon: str = "finite", strategy: str = "auto",
            dtype=None, decouple: str | bool = False) -> Plan:
    """Prepare the solves of every reference of ``n_steps + 1`` samples for one problem.

    Runs, once, the part of :func:`lqtjax.solve` that does not depend on the reference: the
    eager checks of the plant and the weights, the scheme's element (matrix exponentials,
    factorisations), the Riccati pass (15)-(16) (or the ARE), the step maps of (17)/(19) and
    the gains (14). :func:`solve_plan` then runs only the per-reference passes.

    Args:
        system, weights, dt, method, horizon, strategy, decouple: as in :func:`lqtjax.solve`
            (``strategy="auto"`` is resolved here, for the backend of this call).
        n_steps: N; every reference given to :func:`solve_plan` is ``(..., N+1, p)``.
        dtype: the dtype of the solves (float32 or float64); ``None``: the promoted dtype of
            ``system`` and ``weights`` (references and x0 are converted to it).

    Returns:
        a :class:`Plan` (a pytree).

    Raises:
        ValueError / TypeError: as :func:`lqtjax.solve` for the plant, the weights and the
            options (also a bad ``n_steps``); for concrete inputs also when a check of
            ``Solution.status`` that depends on them alone fails (non-finite or invalid
            weights, uncertified ARE solution, non-finite ``R``). Under the caller's ``jit``
            nothing value-dependent raises: the bits come with every ``solve_plan`` status.

    ``prepare`` is jit-compiled at its entry (one compile per shape, dtype and static option)
    and works under the caller's ``jit``, ``vmap`` and ``grad``.
    """
    dt, _ = S.check_options(method, horizon, dt, strategy, decouple)
    n_steps = _check_steps(n_steps)
    prep = S.prepare_model(system, weights, _resolve_dtype(dtype), dt, method, horizon,
                           decouple)
    strategy = S.choose(strategy).name
    with jax.default_matmul_precision("highest"):  # as lqt.solve (no TF32 on GPUs)
        cores, status = _prepare(prep.system, prep.W, dt=dt, n_steps=n_steps, method=method,
                                 horizon=horizon, strategy=strategy, blocks=prep.blocks)
    plan = Plan(prep.system, prep.W, cores, dt, n_steps, method, horizon, strategy,
                jnp.dtype(prep.system.A.dtype).name, prep.blocks)
    status = V.concrete(status)  # the one read-back: a few bytes
    if status is not None and status.any():
        raise ValueError(f"lqtjax.prepare (method={method!r}, horizon={horizon!r}, dt={dt}): "
                         + "; ".join(status_messages(status)))
    return plan


@functools.partial(jax.jit, static_argnames=("outputs",))
def _solve_plan(plan: Plan, reference, x0, *, outputs):
    """The compiled second half (see ``lqtjax.core.solve._solve``, which it mirrors)."""
    dtype = jnp.dtype(plan.dtype)
    reference = jnp.asarray(reference, dtype)
    n = plan.system.n_states
    x0 = jnp.zeros((n,), dtype) if x0 is None else jnp.asarray(x0, dtype)
    one = functools.partial(S.solve_core, outputs=outputs, **_options(plan))
    if plan.blocks is None:
        return one(plan.cores[0], reference, x0)

    def solve_group(i, r_g, x0_g):
        return jax.vmap(one)(plan.cores[i], r_g, x0_g)

    sol = solve_groups(solve_group, plan.blocks, n, plan.system.n_inputs, reference, x0)
    return S.block_status(sol, *S.model_status(plan.system, plan.weights))


def _check_reference(plan: Plan, reference) -> tuple:
    """The reference's shape against the plan's ``(..., N+1, p)``; returns the batch shape."""
    p = plan.system.n_outputs
    want = f"(..., {plan.n_steps + 1}, {p})"
    shape = tuple(np.shape(reference))
    if len(shape) < 2 or shape[-1] != p or shape[-2] != plan.n_steps + 1:
        raise ValueError(f"reference must have shape {want} for this plan (n_steps="
                         f"{plan.n_steps}, {p} outputs), got shape {shape}; prepare a plan "
                         "for this N with lqt.prepare(..., n_steps=N)")
    return shape[:-2]


def solve_plan(plan: Plan, reference: ArrayLike, x0: ArrayLike | None = None, *,
               outputs: tuple[str, ...] = OUTPUTS) -> Solution:
    """Solve the tracking problem of ``plan`` for ``reference``: the per-reference passes only.

    Args:
        plan: from :func:`prepare`.
        reference: ``(..., N+1, p)`` with ``N = plan.n_steps``; any leading batch axes.
        x0: ``(n,)`` or broadcastable to ``(..., n)``; default zeros.
        outputs: as in :func:`lqtjax.solve`.

    Returns:
        ``Solution``, bitwise equal to ``lqt.solve`` with the plan's arguments; ``status``
        carries the plan's bits (:func:`plan_status`) and this call's.

    Raises:
        TypeError: ``plan`` is not a :class:`Plan`; ``reference`` or ``x0`` of a bad dtype.
        ValueError: a shape that does not fit the plan (naming the argument, the expected and
            the actual shape), and, for concrete inputs, any failed check of ``sol.status``.

    ``solve_plan`` is jit-compiled at its entry (one compile per plan structure, shapes and
    ``outputs``); under the caller's ``jit`` it cannot raise on values: read ``sol.status``
    or call ``lqt.check``.
    """
    if not isinstance(plan, Plan):
        raise TypeError(f"plan must be an lqtjax Plan (from lqt.prepare), got "
                        f"{type(plan).__name__}; to solve from a system and weights use "
                        "lqt.solve")
    outputs = S.check_outputs(outputs)
    V.check_dtype("reference", reference)
    V.check_dtype("x0", x0)
    batch_shape = _check_reference(plan, reference)
    if x0 is not None:
        V.check_x0(tuple(np.shape(x0)), batch_shape, plan.system.n_states)
    with jax.default_matmul_precision("highest"):
        sol = _solve_plan(plan, reference, x0, outputs=outputs)
    status = V.concrete(sol.status)
    if status is not None and status.any():
        raise ValueError(f"lqtjax.solve_plan (method={plan.method!r}, horizon="
                         f"{plan.horizon!r}, dt={plan.dt}): "
                         + "; ".join(status_messages(status)))
    return sol
