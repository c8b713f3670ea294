"""``lqt.solve``: the entry point that joins the Riccati, adjoint and forward passes."""

from __future__ import annotations

import functools
from collections import OrderedDict
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.core import validation as V
from lqtjax.core.adjoint import terminal_adjoint, terminal_step
from lqtjax.core.decouple import Group, find_blocks, group_blocks, solve_blocks
from lqtjax.core.riccati import RiccatiSolution, riccati_pass
from lqtjax.core.schemes import SCHEMES, Gains, Model
from lqtjax.core.solution import (  # noqa: F401 (re-exported: lqtjax.core.solve's names)
    OUTPUTS,
    STATUS_ARE_UNCERTIFIED,
    STATUS_MESSAGES,
    STATUS_MODEL_NONFINITE,
    STATUS_REFERENCE_NONFINITE,
    STATUS_RESULT_NONFINITE,
    STATUS_WEIGHTS_INVALID,
    STATUS_X0_NONFINITE,
    Solution,
    check,
    feedforward,
    status_messages,
)
from lqtjax.core.step_maps import StepMaps, broadcast_maps, step_maps
from lqtjax.core.strategies import STRATEGIES, Blocked, Parallel, Sequential
from lqtjax.core.sweep import backward_sweep, chunk_for, forward_sweep, staged, sweep_matrices
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights, as_matrices


def _finite_rows(a: Array) -> Array:
    """``(N+1, k, B) -> (B,)``: whether every entry of each reference is finite."""
    return jnp.all(jnp.isfinite(a), axis=(0, 1))


@functools.partial(jax.jit, static_argnames=("dt", "method", "horizon", "strategy", "outputs",
                                             "blocks"))
def _solve(system, W, reference, x0, *, dt, method, horizon, strategy, outputs, blocks=None):
    """The compiled solve: full matrices ``system``, ``W`` in the solve's dtype; ``reference``
    and ``x0`` (``None``: zeros) converted to it here; ``blocks``: the groups of
    :mod:`lqtjax.core.decouple` (``None``: one coupled problem)."""
    dtype = system.A.dtype
    reference = jnp.asarray(reference, dtype)
    x0 = jnp.zeros((system.n_states,), dtype) if x0 is None else jnp.asarray(x0, dtype)
    one = functools.partial(_solve_traced, dt=dt, method=method, horizon=horizon,
                            strategy=strategy, outputs=outputs)
    if blocks is None:
        return one(system, W, reference, x0)
    sol = solve_blocks(one, blocks, system, W, reference, x0)
    return block_status(sol, *model_status(system, W))


def block_status(sol: Solution, model_ok, model_bits) -> Solution:
    """A decoupled solution's status with the plant and weight checks of the whole problem
    (``model_status``: a block is judged at its own size)."""
    keep = (STATUS_REFERENCE_NONFINITE | STATUS_X0_NONFINITE
            | jnp.where(model_ok, STATUS_ARE_UNCERTIFIED | STATUS_RESULT_NONFINITE, 0))
    return sol._replace(status=((sol.status & keep) | model_bits).astype(jnp.int32))


def model_status(system, W):
    """``(model_ok, bits)``: whether the plant and weights are finite, and their status bits."""
    model_ok = jnp.all(jnp.array([jnp.all(jnp.isfinite(a)) for a in (*system, *W)]))
    weights_ok = (V.weight_diagnostics(W.P, definite=True, xp=jnp).ok
                  & V.weight_diagnostics(W.Q, definite=False, xp=jnp).ok
                  & V.weight_diagnostics(W.S, definite=False, xp=jnp).ok)
    bits = (jnp.where(model_ok, 0, STATUS_MODEL_NONFINITE)
            | jnp.where(weights_ok | ~model_ok, 0, STATUS_WEIGHTS_INVALID))
    return model_ok, bits


class Core(NamedTuple):
    """What a solve derives from (plant, weights, dt, N) before it sees a reference.

    Attributes:
        model: the scheme's ``Model`` (plant, weights, element).
        ric: ``RiccatiSolution``, ``R (N+1, n, n)``.
        maps: ``StepMaps``, ``K = N`` (finite horizon) or ``K = 1`` (infinite: constant).
        gains: the scheme's ``Gains`` (``G (N+1, m, n)``, ...).
        model_ok: ``()`` bool, the plant and the weights are finite.
        model_bits: ``()`` int, their ``STATUS_*`` bits.
        sweep: for a strategy with ``sweeps`` (sequential), the stacked per-step matrices of
            :func:`lqtjax.core.sweep.sweep_matrices`; else ``None``.
    """

    model: Model
    ric: RiccatiSolution
    maps: StepMaps
    gains: Gains
    model_ok: Array
    model_bits: Array
    sweep: tuple | None = None


def prepare_core(system, W, n_steps: int, *, dt, method, horizon, strategy) -> Core:
    """The reference-independent half of a solve (traceable): element, Riccati pass, step maps
    and gains of ``system``, ``W`` (full matrices) on ``n_steps`` steps; ``strategy`` a name."""
    scheme, strat = SCHEMES[method], choose(strategy)
    model = scheme.prepare(system, W, dt)
    ric = riccati_pass(scheme, model, strat, n_steps, horizon)  # once for the whole batch
    maps = step_maps(model.element, ric.R[1:] if horizon == "finite" else ric.R[:1])
    gains = scheme.gains(model, ric.R)
    sweep = None
    if getattr(strat, "sweeps", False):
        sweep = sweep_matrices(scheme, model, gains,
                               maps if horizon == "finite" else broadcast_maps(maps, n_steps))
    return Core(model, ric, maps, gains, *model_status(system, W), sweep)


def solve_core(core: Core, reference, x0, *, dt, method, horizon, strategy, outputs):
    """The per-reference half of a solve (traceable): adjoint and forward passes, control,
    cost and status for ``reference (..., N+1, p)`` and ``x0 (n,)`` or ``(..., n)``.

    A strategy with ``sweeps = True`` (sequential) runs it as the two sweeps of
    :mod:`lqtjax.core.sweep`; the others stage by stage (:func:`lqtjax.core.sweep.staged`)."""
    batch_shape, n_steps = reference.shape[:-2], reference.shape[-2] - 1
    model, ric = core.model, core.ric
    n = model.system.n_states
    r = reference.reshape((-1, *reference.shape[-2:]))  # (B, N+1, p): the caller's layout
    x0 = jnp.broadcast_to(x0, (*batch_shape, n)).reshape((-1, n)).T  # (n, B)
    scheme, strat = SCHEMES[method], choose(strategy)
    maps = core.maps
    if horizon != "finite":
        maps = broadcast_maps(core.maps, n_steps)
        if getattr(strat, "constant_phi", False):  # a (1, n, n) Phi: read once, not N times
            maps = maps._replace(Phi=core.maps.Phi)
    want = set(outputs)
    tail = jnp.moveaxis(r[:, -2:], 0, -1)  # (2, p, B): r_{N-1}, r_N batch-last
    h_prev = terminal_step(model, tail) if horizon == "finite" else None
    h_N = terminal_adjoint(scheme, model, ric.R[0], tail[-1], horizon)
    if getattr(strat, "sweeps", False):
        T = chunk_for(want)
        mats = core.sweep or sweep_matrices(scheme, model, core.gains, maps)
        h0, hs, h = backward_sweep(mats[0], r, h_N, h_prev, public="h" in want, chunk=T)
        fields = forward_sweep(scheme, core, mats, r, x0, h0, hs, want, chunk=T)
        fields["h"] = h
    else:
        fields = staged(core, strat, scheme, maps, r, x0, h_N, h_prev, want)
    r_ok, x0_ok = fields.pop("r_ok"), _finite_rows(x0[None])
    out_ok = fields.pop("ok") & jnp.all(jnp.isfinite(ric.R))
    if "cost" in want:
        out_ok &= jnp.isfinite(fields["cost"])
    in_ok = r_ok & x0_ok & core.model_ok
    status = (jnp.where(r_ok, 0, STATUS_REFERENCE_NONFINITE)
              | jnp.where(x0_ok, 0, STATUS_X0_NONFINITE)
              | core.model_bits
              | jnp.where(ric.ok | ~in_ok, 0, STATUS_ARE_UNCERTIFIED)
              | jnp.where(out_ok | ~in_ok, 0, STATUS_RESULT_NONFINITE)).astype(jnp.int32)
    fields.update(G=core.gains.G, R=ric.R)

    def public(name):  # (B, N+1, k) -> (..., N+1, k); (B,) -> (...)
        a = fields[name]
        return a if name in ("G", "R") else a.reshape((*batch_shape, *a.shape[1:]))

    t = dt * jnp.arange(n_steps + 1, dtype=x0.dtype)
    return Solution(t=t, status=status.reshape(batch_shape),
                    **{name: (public(name) if name in want else None) for name in OUTPUTS})


def _solve_traced(system, W, reference, x0, *, dt, method, horizon, strategy, outputs):
    options = dict(dt=dt, method=method, horizon=horizon, strategy=strategy)
    core = prepare_core(system, W, reference.shape[-2] - 1, **options)
    return solve_core(core, reference, x0, outputs=outputs, **options)


def check_options(method, horizon, dt, strategy, decouple, outputs=None):
    """The options of ``solve`` (and ``lqt.prepare``): ``(dt as a float, canonical outputs)``."""
    dt = V.check_options(method, horizon, dt)
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    outputs = None if outputs is None else check_outputs(outputs)
    if not any(decouple is d for d in _DECOUPLE):
        raise ValueError(f"decouple must be one of {_DECOUPLE}, got {decouple!r}")
    return dt, outputs


def check_outputs(outputs) -> tuple[str, ...]:
    if isinstance(outputs, str):
        outputs = (outputs,)
    outputs = tuple(outputs)
    bad = [o for o in outputs if o not in OUTPUTS]
    if bad or not outputs:
        raise ValueError(f"outputs must be a non-empty tuple of names from {OUTPUTS}, got "
                         f"{outputs!r}")
    return tuple(o for o in OUTPUTS if o in outputs)  # canonical order: one compile per set


class _Prepared(NamedTuple):
    """What :func:`solve` derives from (system, weights, dt, options) once: see ``_prepare``."""

    system: LinearSystem  # full matrices in the solve's dtype (device arrays, or tracers)
    W: Weights  # full matrices
    blocks: tuple[Group, ...] | None  # lqtjax.core.decouple groups; None: solve coupled


# (system, weights, dtypes, options) -> (_Prepared, the keyed array objects): the eager checks
# and conversions of the small matrices, done once for repeated calls on the same inputs
_PREPARED: OrderedDict = OrderedDict()
_PREPARED_SIZE = 64
_DECOUPLE = ("auto", True, False)


_KINDS: dict[type, str] = {}  # input type -> how it is keyed (isinstance on ABCs is slow)


def _kind(a) -> str:
    t = type(a)
    kind = _KINDS.get(t)
    if kind is None:
        if isinstance(a, jax.core.Tracer):
            kind = "traced"
        elif isinstance(a, jax.Array):
            kind = "jax"
        elif isinstance(a, np.ndarray | np.generic):
            kind = "np"
        elif a is None or t in (float, int):
            kind = "py"
        else:
            kind = "other"
        _KINDS[t] = kind
    return kind


def _key_of(a):
    """A cache key for one small input, or ``None`` (not cacheable: traced, list, ...)."""
    kind = _kind(a)
    if kind == "jax":  # immutable; the entry keeps the object alive, so its id is not reused
        return id(a)
    if kind == "np":  # mutable: keyed on its bytes (tiny)
        return (a.dtype.str, a.shape, a.tobytes())
    if kind == "py":
        return (type(a), a)
    return None


def _dtype_key(a):
    if a is None:
        return None
    return a.dtype if _kind(a) in ("jax", "np", "traced") else False


def _cache_key(system, weights, reference, x0, options):
    if type(system) is not LinearSystem or type(weights) is not Weights:
        return None
    parts = tuple(_key_of(a) for a in (*system, *weights))
    arrays = (_dtype_key(reference), _dtype_key(x0))
    if any(k is None for k in parts) or any(a is False for a in arrays):
        return None
    return (parts, arrays, options, bool(jax.config.jax_enable_x64))


def _on_host(arrays) -> bool:
    """Whether every one of ``arrays`` is concrete (can be read on the host)."""
    for a in arrays:
        if isinstance(a, jax.core.Tracer):
            return False
        if isinstance(a, list | tuple) and not _on_host(a):
            return False
    return True


def _staged() -> bool:
    """Whether this call is being traced into a jaxpr (a caller's ``jit``): there even
    constants become tracers, so the value checks of the small matrices are left to
    ``Solution.status``, as for traced inputs."""
    return isinstance(jnp.zeros(()), jax.core.Tracer)


def _prepare(system, weights, reference, x0, dt, method, horizon, decouple):
    """Checks and conversions of a call (in the order the errors are documented).

    Concrete small matrices are converted and checked on the host (NumPy: no device work) and
    put on the device once; traced ones, or any under a caller's ``jit``, go through
    ``jax.numpy``.

    Returns:
        ``(_Prepared, reference, x0, cacheable)``, ``reference`` and ``x0`` as arrays (x0 may
        be ``None``); ``cacheable``: the result holds no tracer.
    """
    V.check_inputs(system, weights, reference, x0)
    V.check_system(system)
    if not isinstance(reference, jax.Array | np.ndarray):
        reference = jnp.asarray(reference)
    dtype = V.result_dtype(*system, *weights, reference, x0)
    host, system_c, W = _convert(system, weights, dtype)
    batch_shape, _ = V.check_reference(reference.shape, system_c.n_outputs, system_c.D.shape)
    if x0 is not None:
        if not isinstance(x0, jax.Array | np.ndarray):
            x0 = jnp.asarray(x0, dtype)
        V.check_x0(x0.shape, batch_shape, system_c.n_states)
    prep = _checked(system, weights, system_c, W, host, dtype, dt, method, horizon, decouple)
    return prep, reference, x0, host


def prepare_model(system, weights, dtype, dt, method, horizon, decouple):
    """The plant-and-weight part of ``_prepare`` (``lqt.prepare``: no reference yet).

    ``dtype``: the solve's dtype, or ``None`` for the promoted dtype of system and weights.

    Returns:
        ``_Prepared``.
    """
    V.check_inputs(system, weights, None)
    V.check_system(system)
    dtype = V.result_dtype(*system, *weights, None, None) if dtype is None else dtype
    host, system_c, W = _convert(system, weights, dtype)
    return _checked(system, weights, system_c, W, host, dtype, dt, method, horizon, decouple)


def _convert(system, weights, dtype):
    """``(host, system, W)``: full matrices in ``dtype``, NumPy where they are concrete."""
    host = _on_host((*system, *weights)) and not _staged()
    xp = np if host else jnp
    system_c = LinearSystem(*(xp.asarray(a, dtype) for a in system))
    W = as_matrices(weights, system_c.n_outputs, system_c.n_inputs, dtype, xp)
    return host, system_c, W


def _checked(system, weights, system_c, W, host, dtype, dt, method, horizon, decouple):
    """The value checks of the converted small matrices, the blocks, and the device copy."""
    V.check_values(system_c, W, None, None, dt, method, horizon)  # small matrices only
    blocks = _blocks(system, weights, dtype, decouple)
    if host:
        system_c, W = jax.device_put((system_c, W))
    return _Prepared(system_c, W, blocks)


def _host_pattern(a, dtype):
    """``a`` converted to ``dtype`` on the host (a float32 underflow to 0 decouples what the
    solve sees), or ``a`` itself when it is traced."""
    if isinstance(a, jax.core.Tracer):
        return a
    return np.asarray(a, dtype) if _on_host((a,)) else jnp.asarray(a)  # a list with tracers


def _blocks(system, weights, dtype, decouple):
    """The decoupled groups for ``decouple`` (``None``: solve coupled); see ``solve``."""
    if decouple is False:
        return None
    pattern = LinearSystem(*(_host_pattern(a, dtype) for a in system))
    blocks = find_blocks(pattern, Weights(*(None if w is None else _host_pattern(w, dtype)
                                            for w in weights)))
    if decouple is True and blocks is None:
        raise ValueError("decouple=True needs concrete system matrices (the block structure is "
                         "read from their nonzero entries), got traced ones; pass "
                         "decouple='auto' to solve coupled under a transformation, or close "
                         "over the system instead of passing it as an argument")
    if decouple is True and len(blocks) == 1:
        n, m, p = (np.shape(system.B)[0], np.shape(system.B)[1], np.shape(system.D)[0])
        raise ValueError(f"decouple=True, but the problem (n={n}, m={m}, p={p}) does not "
                         "decouple: the nonzero entries of A, B, D, Q, P, S connect every "
                         "state, input and output (lqtjax.core.decouple.find_blocks gives one "
                         "block); pass decouple='auto' or False")
    return None if blocks is None or len(blocks) == 1 else group_blocks(blocks)


def _prepared(system, weights, reference, x0, dt, method, horizon, decouple):
    """``_prepare``, cached on the small inputs (their ids or bytes), dtypes and options."""
    key = _cache_key(system, weights, reference, x0, (dt, method, horizon, decouple))
    hit = None if key is None else _PREPARED.get(key)
    if hit is None:
        prep, reference, x0, cacheable = _prepare(system, weights, reference, x0, dt, method,
                                                  horizon, decouple)
        if key is not None and cacheable:
            _PREPARED[key] = (prep, (*system, *weights))
            while len(_PREPARED) > _PREPARED_SIZE:
                _PREPARED.popitem(last=False)
        return prep, reference, x0
    _PREPARED.move_to_end(key)
    prep = hit[0]
    batch_shape, _ = V.check_reference(reference.shape, prep.system.n_outputs,
                                       prep.system.D.shape)
    if x0 is not None:
        V.check_x0(x0.shape, batch_shape, prep.system.n_states)
    return prep, reference, x0


def solve(system: LinearSystem, weights: Weights, reference: ArrayLike, dt: float,
          x0: ArrayLike | None = None, *, method: str = "continuous",
          horizon: str = "finite", strategy: str = "auto",
          outputs: tuple[str, ...] = OUTPUTS, decouple: str | bool = False) -> Solution:
    """Linear quadratic optimal tracking of sampled references (paper §3, eqs. (10)-(19)).

    Minimises J = 1/2 e(t_f)' S e(t_f) + 1/2 int (e' Q e + u' P u) dt with e = r - D x for
    x' = A x + B u. The Riccati pass runs once and is shared by every reference of the batch; the
    adjoint and forward passes run per reference (batched).

    Args:
        system: ``LinearSystem`` with ``A (n, n)``, ``B (n, m)``, ``D (p, n)``.
        weights: ``Weights(Q, P, S)``; each a scalar, a diagonal vector or a full matrix.
        reference: ``(..., N+1, p)`` samples r_k at t_k = k dt (straight lines in between for
            ``method="continuous"``); any number of leading batch axes; N >= 1.
        dt: sample period [s], a Python float (static: a new dt compiles anew).
        x0: initial state, ``(n,)`` or broadcastable to ``(..., n)``; default zeros.
        method: ``"continuous"`` (the paper's problem, solved exactly for r linear between the
            samples: x, u, h, R, G exact at the samples and J exact, for any dt up to the
            conditioning bound ``rho(H) dt <= schemes.CONTINUOUS_RHO_DT_MAX``) or
            ``"discrete"`` (exact zero-order-hold problem of a sampled controller, cost
            J_d = 1/2 e_N' S e_N + dt/2 sum_{k<N} (e_k' Q e_k + u_k' P u_k)).
        horizon: ``"finite"``; ``"infinite"``: the constant gain of the algebraic Riccati
            equation, with the reference continuing past t_f as held at ``r_N`` (the adjoint
            ends at its steady state, so a held reference is tracked to the end); or
            ``"infinite_paper"``: the same gain with the paper's ``h(t_f) = 0`` (43), which
            releases the reference near the end. S does not enter an infinite-horizon design but
            still enters ``cost``.
        strategy: ``"sequential"`` (``lax.scan``; the per-reference half as the two sweeps of
            :mod:`lqtjax.core.sweep`), ``"blocked"`` (two-level scans,
            O(sqrt N) depth, compiles like sequential), ``"parallel"``
            (``lax.associative_scan``, O(log N) depth), ``"fused"`` (the adjoint and forward
            passes as Pallas kernels, one per pass, for large batches on a GPU; interpreted,
            slowly, on other backends; reverse-mode derivatives only) or ``"auto"`` (README,
            "Strategies (measured)"). All give the same solution to rounding.
        outputs: the fields to compute, from ``("x", "u", "y", "h", "G", "R", "cost")``;
            the others are ``None`` (the cost and u cost extra work; ask only for what you use).
        decouple: ``False`` (default): solve the coupled problem. ``"auto"``: if the plant
            and the weights are block-diagonal (say a double integrator per joint with
            diagonal Q, P, S, in any order of the states), solve the blocks as independent
            small problems, batched, and assemble the same ``Solution``
            (:mod:`lqtjax.core.decouple`); the structure is read from the concrete matrices (a
            traced plant, or a traced full weight matrix, is solved coupled). ``True``: the
            same, but raise if the structure cannot be read or the problem does not
            decouple. Not the default: on a 2-core CPU at 6 DOF, N = 4000, float32 it was
            4.5x (continuous) and 3.7x (discrete) faster at B = 1, but at B = 1024 1.5x and
            0.86x (``experiments/bench_solve.py --sections decoupled``).

    Returns:
        ``Solution`` (shapes in its docstring), in the promoted dtype of the inputs.

    Raises:
        ValueError / TypeError: on bad shapes and dtypes (also at trace time under ``jit``),
            and, for concrete inputs, on bad values: P not symmetric positive definite, Q or S
            not symmetric positive semidefinite, (A, B) not stabilisable for an infinite
            horizon, dt beyond the continuous scheme's conditioning bound, and any failed
            device-side check of ``Solution.status`` (non-finite input or result, uncertified
            ARE solution). Under a user's ``jit``/``vmap``/``grad`` the value checks on traced
            arrays cannot raise: read ``sol.status`` or call :func:`check` on the result.

    ``solve`` is jit-compiled at its entry and works under ``jax.jit``, ``jax.vmap`` (over
    weights, systems or references) and ``jax.grad``/``jax.jvp``.
    """
    dt, outputs = check_options(method, horizon, dt, strategy, decouple, outputs)
    prep, reference, x0 = _prepared(system, weights, reference, x0, dt, method, horizon,
                                    decouple)
    # full float32 products on GPUs (no TF32); set around the call so that it keys the compile
    with jax.default_matmul_precision("highest"):
        sol = _solve(prep.system, prep.W, reference, x0, dt=dt, method=method,
                     horizon=horizon, strategy=strategy, outputs=outputs, blocks=prep.blocks)
    status = V.concrete(sol.status)  # the one read-back: a few bytes
    if status is not None and status.any():
        raise ValueError(f"lqtjax.solve (method={method!r}, horizon={horizon!r}, dt={dt}): "
                         + "; ".join(status_messages(status)))
    return sol


def choose(strategy: str):
    """The strategy object for ``strategy`` (``"auto"``: parallel on GPU/TPU, else sequential).

    ``"fused"`` runs its Pallas kernels compiled on a GPU and in interpret mode (exact, slow: for
    tests) on any other backend.

    ``"auto"`` follows the measurements of ``experiments/bench_gpu.py`` and
    ``experiments/bench_crossover.py`` (README, "Strategies (measured)"): on an H200, parallel
    was the fastest at every batch size and horizon measured (B = 1 to 16,384, N = 4000 and
    100,000); on a CPU, sequential (the least work) was the fastest at every size.
    """
    if strategy == "auto":
        strategy = "sequential" if jax.default_backend() == "cpu" else "parallel"
    if strategy == "fused":  # Pallas: imported only when asked for
        from lqtjax.core.fused import Fused  # Pallas: imported only when asked for
        return Fused()
    return {"sequential": Sequential(), "parallel": Parallel(), "blocked": Blocked()}[strategy]

