"""Decoupled plants: a block-diagonal problem solved as independent small problems.

A plant of one double integrator per joint with diagonal weights is ``dof`` independent problems
of ``n = 2`` each, not one of ``n = 2 dof``: the Riccati pass and the per-step products shrink
from ``O(n^3)`` and ``O(n^2)`` to ``dof`` times ``O(2^3)`` and ``O(2^2)``. This module finds the
blocks and runs them batched; :func:`lqtjax.solve` uses it with ``decouple="auto"`` or ``True``.

The blocks are the connected components of the *coupling graph*: one node per state, input and
output, and an edge for every nonzero entry of ``A`` (state-state), ``B`` (state-input), ``D``
(output-state), ``Q`` and ``S`` (output-output) and ``P`` (input-input). The optimal tracking
problem of a component does not depend on any other, so its ``x, u, y, h, R, G`` are the
component's entries of the coupled solution, its cost is a sum over the components, and the
off-block entries of ``R`` and ``G`` are zero. The order of states, inputs and outputs does not
matter (``x = [q1, q2, q1', q2']`` splits like ``[q1, q1', q2, q2']``), nor does ``x0``.

The graph is read from concrete matrices only. A weight given as a scalar or a diagonal vector
has no off-diagonal entry whatever its values, so it may be traced (``jax.grad`` or ``vmap``
over the weights keeps the decoupling); a traced full weight matrix counts as dense; a traced
plant gives no graph (``None``: the solve is coupled). A component without a state, an input or
an output is not a problem of its own: such components are merged into one, and that into the
smallest proper block if it still lacks one.

Blocks of one shape ``(n_b, m_b, p_b)`` form a :class:`Group` and are solved as one ``vmap``
over the block axis (the usual case, equal joints, is one group); the groups run one after the
other in the same compiled call.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lqtjax.core.system import LinearSystem
from lqtjax.core.weights import Weights


class Block(NamedTuple):
    """One independent subproblem: sorted indices into the full problem.

    Attributes:
        states: indices of its states (``n_b`` of ``n``).
        inputs: indices of its inputs (``m_b`` of ``m``).
        outputs: indices of its outputs (``p_b`` of ``p``).
    """

    states: tuple[int, ...]
    inputs: tuple[int, ...]
    outputs: tuple[int, ...]


class Group(NamedTuple):
    """``K`` blocks of one shape, solved as one ``vmap``; static (hashable) jit argument.

    Attributes:
        states: ``K`` tuples of ``n_b`` state indices.
        inputs: ``K`` tuples of ``m_b`` input indices.
        outputs: ``K`` tuples of ``p_b`` output indices.
    """

    states: tuple[tuple[int, ...], ...]
    inputs: tuple[tuple[int, ...], ...]
    outputs: tuple[tuple[int, ...], ...]


def _concrete(a):
    if isinstance(a, jax.core.Tracer):
        return None
    return np.asarray(a)


def _weight_edges(w, size: int) -> np.ndarray | None:
    """Off-diagonal pattern ``(size, size)`` bool of a weight as given (``None``: no edges)."""
    if w is None or np.ndim(w) < 2:  # zero, a multiple of I or a diagonal
        return None
    c = _concrete(w)
    if c is None or c.shape != (size, size):  # traced full matrix: dense (a bad shape errs later)
        return ~np.eye(size, dtype=bool)
    return c != 0


def _components(n_nodes: int, edges) -> np.ndarray:
    """Connected-component label of each node, ``(n_nodes,)`` int; ``edges`` index pairs."""
    parent = np.arange(n_nodes)

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in edges:
        ri, rj = root(i), root(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    return np.array([root(i) for i in range(n_nodes)])


def find_blocks(system: LinearSystem, weights: Weights) -> tuple[Block, ...] | None:
    """The independent subproblems of ``(system, weights)`` (module docstring).

    Args:
        system: ``LinearSystem`` ``A (n, n)``, ``B (n, m)``, ``D (p, n)``.
        weights: ``Weights`` as given to :func:`lqtjax.solve` (scalars, diagonals or matrices).

    Returns:
        the blocks, ordered by their first state (one block when nothing decouples), or
        ``None`` when a system matrix is traced (the graph cannot be read).
    """
    A, B, D = (_concrete(a) for a in system)
    if A is None or B is None or D is None:
        return None
    n, m, p = A.shape[0], B.shape[1], D.shape[0]
    node_s, node_u, node_y = np.arange(n), n + np.arange(m), n + m + np.arange(p)
    # edges as node pairs: (state, state), (state, input), (state, output)
    pairs = [np.argwhere(A != 0), np.argwhere(B != 0) + np.array([0, n]),
             np.argwhere(D.T != 0) + np.array([0, n + m])]
    for w, base, size in ((weights.Q, n + m, p), (weights.S, n + m, p), (weights.P, n, m)):
        edges = _weight_edges(w, size)
        if edges is not None:
            pairs.append(np.argwhere(edges) + base)
    label = _components(n + m + p, np.concatenate([q.reshape(-1, 2) for q in pairs]))
    comps = []
    for c in np.unique(label):
        comps.append(Block(*(tuple(int(i) for i in np.flatnonzero(label[nodes] == c))
                             for nodes in (node_s, node_u, node_y))))
    return _merge_degenerate(comps)


def _union(a: Block, b: Block) -> Block:
    return Block(*(tuple(sorted(x + y)) for x, y in zip(a, b, strict=True)))


def _merge_degenerate(comps: list[Block]) -> tuple[Block, ...]:
    """Merge components lacking a state, an input or an output (see the module docstring)."""
    proper = [c for c in comps if all(c)]
    rest = [c for c in comps if not all(c)]
    if rest:
        merged = rest[0]
        for c in rest[1:]:
            merged = _union(merged, c)
        if all(merged):
            proper.append(merged)
        elif proper:
            k = min(range(len(proper)), key=lambda i: sum(map(len, proper[i])))
            proper[k] = _union(proper[k], merged)
        else:
            proper = [merged]
    return tuple(sorted(proper, key=lambda b: b.states[0] if b.states else -1))


def group_blocks(blocks: tuple[Block, ...]) -> tuple[Group, ...]:
    """Blocks grouped by shape ``(n_b, m_b, p_b)``, in order of first appearance."""
    groups: dict[tuple[int, int, int], list[Block]] = {}
    for b in blocks:
        groups.setdefault(tuple(map(len, b)), []).append(b)
    return tuple(Group(*(tuple(b[i] for b in bs) for i in range(3))) for bs in groups.values())


def _sub(M, rows: np.ndarray, cols: np.ndarray):
    """``(K, r, c)`` submatrices ``M[rows[k]][:, cols[k]]``."""
    return M[rows[:, :, None], cols[:, None, :]]


def _block_problem(group: Group, system: LinearSystem, W: Weights):
    si, ii, oi = (np.asarray(ix) for ix in group)
    A, B, D = system
    sys_g = LinearSystem(_sub(A, si, si), _sub(B, si, ii), _sub(D, oi, si))
    W_g = Weights(_sub(W.Q, oi, oi), _sub(W.P, ii, ii), _sub(W.S, oi, oi))
    return sys_g, W_g, (si, ii, oi)


def _per_ref(part, index_parts):
    """Block results ``(K, ..., N+1, k_b)`` of each group -> the full ``(..., N+1, size)``."""
    cols, perm = [], []
    for a, ix in zip(part, index_parts, strict=True):
        a = jnp.moveaxis(a, 0, -2)  # (..., N+1, K, k_b)
        cols.append(a.reshape((*a.shape[:-2], a.shape[-2] * a.shape[-1])))
        perm.append(ix.ravel())
    inv = np.argsort(np.concatenate(perm))
    return jnp.concatenate(cols, axis=-1)[..., inv]


def _block_diagonal(part, rows, cols, shape, dtype):
    """``(K, N+1, r_b, c_b)`` blocks of each group -> ``(N+1, *shape)`` block-diagonal."""
    out = None
    for a, ri, ci in zip(part, rows, cols, strict=True):
        if out is None:
            out = jnp.zeros((a.shape[1], *shape), dtype)
        out = out.at[:, ri[:, :, None], ci[:, None, :]].set(jnp.moveaxis(a, 0, 1))
    return out


def block_problems(groups: tuple[Group, ...], system: LinearSystem, W: Weights):
    """Each group's stacked subproblem: ``[(system_g, W_g), ...]``, arrays ``(K, ...)``."""
    return [_block_problem(g, system, W)[:2] for g in groups]


def solve_blocks(solve_one, groups: tuple[Group, ...], system: LinearSystem, W: Weights,
                 reference, x0):
    """Solve each group of blocks batched and assemble the full solution (traceable).

    Args:
        solve_one: ``(system, W, reference, x0) -> Solution`` of one coupled problem (full
            matrices, batch-first arrays), e.g. the traced core of :func:`lqtjax.solve`.
        groups: from :func:`group_blocks`; together they hold every index once.
        system: the full ``LinearSystem``; ``W`` the full ``Weights`` (matrices).
        reference: ``(..., N+1, p)``; ``x0``: ``(..., n)`` or ``(n,)``.

    Returns:
        ``Solution`` of the full problem: ``x, u, y, h`` per reference, ``G, R``
        block-diagonal, ``cost`` summed over the blocks and ``status`` OR-ed over them.
    """
    problems = block_problems(groups, system, W)

    def solve_group(i, r_g, x0_g):
        return jax.vmap(solve_one)(*problems[i], r_g, x0_g)

    return solve_groups(solve_group, groups, system.n_states, system.n_inputs, reference, x0)


def solve_groups(solve_group, groups: tuple[Group, ...], n: int, m: int, reference, x0):
    """Assemble the full solution from each group's (:func:`solve_blocks`; traceable).

    Args:
        solve_group: ``(i, r_g (K, ..., N+1, p_b), x0_g (K, ..., n_b)) -> Solution`` of
            group ``i``, batched over its ``K`` blocks.
        groups: from :func:`group_blocks`; ``n``, ``m``: the full problem's sizes.
        reference: ``(..., N+1, p)``; ``x0``: ``(..., n)`` or ``(n,)``.
    """
    x0 = jnp.broadcast_to(x0, (*reference.shape[:-2], n))
    sols, ix = [], []
    for i, g in enumerate(groups):
        si, ii, oi = (np.asarray(a) for a in g)
        r_g = jnp.moveaxis(reference[..., oi], -2, 0)  # (K, ..., N+1, p_b)
        x0_g = jnp.moveaxis(x0[..., si], -2, 0)  # (K, ..., n_b)
        sols.append(solve_group(i, r_g, x0_g))
        ix.append((si, ii, oi))
    si, ii, oi = zip(*ix, strict=True)
    first, dtype = sols[0], reference.dtype

    def field(name, how):
        parts = [getattr(s, name) for s in sols]
        return None if parts[0] is None else how(parts)

    def reduce(parts, op):
        out = None
        for a in parts:
            for k in range(a.shape[0]):
                out = a[k] if out is None else op(out, a[k])
        return out

    return first._replace(
        t=first.t[0],
        x=field("x", lambda ps: _per_ref(ps, si)),
        u=field("u", lambda ps: _per_ref(ps, ii)),
        y=field("y", lambda ps: _per_ref(ps, oi)),
        h=field("h", lambda ps: _per_ref(ps, si)),
        G=field("G", lambda ps: _block_diagonal(ps, ii, si, (m, n), dtype)),
        R=field("R", lambda ps: _block_diagonal(ps, si, si, (n, n), dtype)),
        cost=field("cost", lambda ps: reduce(ps, jnp.add)),
        status=field("status", lambda ps: reduce(ps, jnp.bitwise_or)),
    )
