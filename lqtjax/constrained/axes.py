"""Separable constrained problems: one ADMM per axis, the axes as extra lanes of the batch.

A chain of integrators per axis with diagonal weights and limit rows that each touch one axis
(:func:`derivative_limits`, :func:`arrival`) is ``K`` independent problems of ``n = 2`` or ``3``
states, not one of ``2K`` or ``3K``: the w-step's Riccati pass and products shrink from
``O(n^3)`` to ``K O(n_b^3)`` a step, and each axis runs its own ADMM, with its own ρ rung and
stopping test, as one more lane of the vmapped batch (``B K`` lanes).

The blocks are those of :func:`lqtjax.core.decouple.find_blocks` (plant and weights); the
problem separates along them when, in addition, every limit row (``Cx``, ``Cu``) and every
terminal row (``C``) has its nonzero entries within one block. The structure is read from
concrete arrays only (:func:`plan`); a traced plant, weight matrix, limit or terminal row gives
no plan (the solve is coupled).

The rows are split *after* :func:`lqtjax.constrained.factor._rows` scaled them, so each axis
solves exactly the scaled rows of the coupled problem (the terminal rows' scale is a mean over
all rows) with the same per-row ρ (its curvature ``a' H^-1 a`` is block-local), and the
splitting variables ``z, y`` mean the same in both: a warm start passes between the two. Blocks
of one shape form a group; a group whose blocks have identical (scaled) matrices shares one
factorisation, else the factorisation is vmapped over the blocks
(:func:`lqtjax.constrained.admm._core_axes`).

Each axis keeps its own ρ rung and iteration count, but stops under its *path's* stopping
test: the OSQP tolerances are relative to scales (the largest row value, the largest term of
the reduced gradient) that the coupled solve takes over all axes, and so does each axis here
(a ``pmax`` over the axes of a path; an axis that has stopped keeps its last scales). An axis
with small gradients would otherwise be held to a tolerance far below its path's, which
float32 may not reach. So the decoupled solve stops where the coupled one would, on the same
test of the full problem.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lqtjax.constrained.factor import _Rows
from lqtjax.core.decouple import find_blocks
from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights


class AxisGroup(NamedTuple):
    """``K`` blocks of one shape (index arrays into the full problem, ``(K, size)`` int).

    Attributes:
        ids: ``(K,)`` the blocks' positions in :attr:`Plan.n_blocks` order.
        states, inputs, outputs: ``(K, n_b)``, ``(K, m_b)``, ``(K, p_b)``.
        stage: ``(K, c_b)`` the limit rows of each block.
        final: ``(K, c_Nb)`` the final rows (``_Rows.CN``: limit rows with ``Cu = 0``, then
            terminal rows) of each block.
    """

    ids: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    outputs: np.ndarray
    stage: np.ndarray
    final: np.ndarray


class Plan(NamedTuple):
    """How a separable problem splits: its groups and the number of blocks."""

    groups: tuple[AxisGroup, ...]
    n_blocks: int


def _concrete(a):
    return None if isinstance(a, jax.core.Tracer) else np.asarray(a)


def check_decouple(decouple) -> None:
    if not (decouple is True or decouple is False or (isinstance(decouple, str) and
                                                       decouple == "auto")):
        raise ValueError(f"decouple must be 'auto', True or False, got {decouple!r}")


def choose(system: LinearSystem, weights: Weights, limits, terminal, decouple) -> Plan | None:
    """The split for ``decouple`` (``"auto"``, True, False; ``None``: solve coupled)."""
    if decouple is False:
        return None
    split = plan(system, weights, limits.Cx, limits.Cu, None if terminal is None else terminal.C)
    if isinstance(split, str):
        if decouple is True:
            raise ValueError(f"decouple=True, but the problem does not separate into axes: "
                             f"{split}; pass decouple='auto' or False")
        return None
    return split


def _row_blocks(M, owner: np.ndarray):
    """The block of each row of ``M (r, size)`` (``owner (size,)`` block per column), or the
    first row that touches no block or several: ``(blocks (r,), None)`` / ``(None, row)``."""
    out = []
    for i, row in enumerate(M):
        touched = np.unique(owner[np.flatnonzero(row != 0)])
        if touched.size != 1:
            return None, (i, touched.size)
        out.append(int(touched[0]))
    return np.array(out, int), None


def plan(system: LinearSystem, weights: Weights, Cx, Cu, terminal_C) -> Plan | str:
    """The split of a problem along its blocks, or the reason it does not separate.

    Args:
        system: ``A (n, n)``, ``B (n, m)``, ``D (p, n)``; ``weights`` as given by the user.
        Cx, Cu: ``(c, n)``, ``(c, m)`` the limit rows; ``terminal_C`` ``(t, n)`` or None.

    Returns:
        a :class:`Plan`, or a ``str`` saying why the problem does not separate.
    """
    blocks = find_blocks(system, weights)
    if blocks is None:
        return "the system matrices are traced (the block structure cannot be read)"
    if len(blocks) == 1:
        return ("the nonzero entries of A, B, D, Q, P, S connect every state, input and output "
                "(lqtjax.core.decouple.find_blocks gives one block)")
    Cx, Cu = _concrete(Cx), _concrete(Cu)
    Ct = None if terminal_C is None else _concrete(terminal_C)
    if Cx is None or Cu is None or (terminal_C is not None and Ct is None):
        return "the limit or terminal rows are traced"
    n, m = Cx.shape[1], Cu.shape[1]
    own_x, own_u = np.full(n, -1), np.full(m, -1)
    for k, b in enumerate(blocks):
        own_x[list(b.states)], own_u[list(b.inputs)] = k, k
    stage, bad = _row_blocks(np.concatenate([Cx, Cu], 1), np.concatenate([own_x, own_u]))
    if bad is not None:
        return f"limit row {bad[0]} touches {bad[1]} blocks of the plant (not one)"
    final = stage[~np.any(Cu != 0, axis=1)]
    if Ct is not None:
        term, bad = _row_blocks(Ct, own_x)
        if bad is not None:
            return f"terminal row {bad[0]} touches {bad[1]} blocks of the plant (not one)"
        final = np.concatenate([final, term])
    return _group(blocks, stage, final)


def _group(blocks, stage, final) -> Plan | str:
    keyed: dict[tuple, list[int]] = {}
    for k, b in enumerate(blocks):
        c, cN = int(np.sum(stage == k)), int(np.sum(final == k))
        if c == 0:
            return f"block {k} (states {list(b.states)}) has no limit row"
        keyed.setdefault((*map(len, b), c, cN), []).append(k)
    groups = []
    for ids in keyed.values():
        pick = [[np.array(b.states), np.array(b.inputs), np.array(b.outputs),
                 np.flatnonzero(stage == k), np.flatnonzero(final == k)]
                for k, b in ((k, blocks[k]) for k in ids)]
        groups.append(AxisGroup(np.array(ids), *(np.stack([q[i] for q in pick]).astype(int)
                                                 for i in range(5))))
    return Plan(tuple(groups), len(blocks))


def _sub(M, rows, cols):
    """``(K, r, c)`` submatrices ``M[rows[k]][:, cols[k]]`` (``M (R, C)``)."""
    return M[rows[:, :, None], cols[:, None, :]]


def _lanes(a, ix):
    """``a (B, ..., size)`` -> ``(K, B, ..., size_b)``: the columns ``ix (K, size_b)``."""
    return jnp.moveaxis(a[..., ix], -2, 0)


def split(g: AxisGroup, system, W, rows: _Rows, r, x0, tgtN, warm):
    """The group's ``K`` problems, batch-second: ``(system, W, rows, r, x0, tgtN, warm)`` with
    matrices ``(K, ...)`` and per-lane arrays ``(K, B, ...)`` (``warm.rung (B, n_blocks)``)."""
    si, ii, oi, ci, fi = g.states, g.inputs, g.outputs, g.stage, g.final
    A, Bm, D = system
    sys_g = LinearSystem(_sub(A, si, si), _sub(Bm, si, ii), _sub(D, oi, si))
    W_g = Weights(_sub(W.Q, oi, oi), _sub(W.P, ii, ii), _sub(W.S, oi, oi))
    rows_g = _Rows(_sub(rows.Cx, ci, si), _sub(rows.Cu, ci, ii), _lanes(rows.lo, ci),
                   _lanes(rows.hi, ci), _sub(rows.CN, fi, si), _lanes(rows.loN, fi),
                   _lanes(rows.hiN, fi), rows.sN[fi], rows.relN[fi], rows.termN[fi])
    warm_g = warm._replace(z=_lanes(warm.z, ci), y=_lanes(warm.y, ci), zN=_lanes(warm.zN, fi),
                           yN=_lanes(warm.yN, fi), rung=jnp.moveaxis(warm.rung[:, g.ids], 1, 0))
    return (sys_g, W_g, rows_g, _lanes(r, oi), _lanes(x0, si), _lanes(tgtN, fi), warm_g)


def identical(tree) -> bool:
    """Every ``(K, ...)`` leaf equal along its first axis (concrete leaves only): the group's
    axes can share one factorisation."""
    for a in jax.tree.leaves(tree):
        c = _concrete(a)
        if c is None or not np.all(c == c[:1]):
            return False
    return True


def _columns(parts, index):
    """Per-group ``(K, B, ..., size_b)`` -> the full ``(B, ..., size)`` in original order."""
    cols = []
    for a in parts:
        a = jnp.moveaxis(a, 0, -2)
        cols.append(a.reshape((*a.shape[:-2], a.shape[-2] * a.shape[-1])))
    inv = np.argsort(np.concatenate([ix.ravel() for ix in index]))
    return jnp.concatenate(cols, axis=-1)[..., inv]


def merge(p: Plan, results):
    """The groups' ``(_Iterate, violation)`` (leading ``(K, B)``) as one of the full problem:
    ``x, u`` and the splitting variables in the original order, ``rung (B, n_blocks)``;
    status, iterations, residuals and violation the worst over the axes (status codes rank
    SOLVED < MAX_ITER < PRIMAL_INFEASIBLE < NON_FINITE: the maximum)."""
    outs, viols = zip(*results, strict=True)
    gs = p.groups
    col = lambda name, sub, index: _columns(  # noqa: E731
        [getattr(sub(o), name) for o in outs], [getattr(g, index) for g in gs])
    worst = lambda parts: jnp.max(jnp.concatenate(parts), axis=0)  # noqa: E731
    rung = _columns([o.warm.rung[..., None] for o in outs], [g.ids[:, None] for g in gs])
    warm = outs[0].warm._replace(
        z=col("z", lambda o: o.warm, "stage"), y=col("y", lambda o: o.warm, "stage"),
        zN=col("zN", lambda o: o.warm, "final"), yN=col("yN", lambda o: o.warm, "final"),
        rung=rung)
    out = outs[0]._replace(
        warm=warm, x=col("x", lambda o: o, "states"), u=col("u", lambda o: o, "inputs"),
        it=worst([o.it for o in outs]), status=worst([o.status for o in outs]),
        prim=worst([o.prim for o in outs]), dual=worst([o.dual for o in outs]), aa=None,
        polished=worst([o.polished for o in outs]))
    return out, worst(list(viols))
