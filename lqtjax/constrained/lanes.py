"""Batched ADMM solves that leave their finished paths behind (issue 19, item 2).

Under ``vmap`` a ``lax.while_loop`` runs until its slowest lane: a batch of B paths costs B
times its slowest path's iterations, whatever the others need (``experiments/bench_limits.py``,
B = 64: median 50 iterations, largest 1190). Here the loop of
:func:`lqtjax.constrained.iteration._path_solve` runs in pieces (its ``resume`` and ``rounds``:
a *round* is ADMM checks up to the next polishing point, then one polishing attempt; without
polishing, one check), and a batch runs ``chunk`` rounds at a time (without polishing,
``polish_every`` iterations' worth of checks): after each chunk the unfinished paths are
gathered into the smallest slice of a fixed menu of sizes (``B``, then ``B / 4``, ``B / 16``,
... down to ``min_lanes``: static shapes, each compiled once) that holds them, and only that
slice runs on; the results are scattered back. A path runs the operations of ``_path_solve``
in the same order (the rounds of a chunk stop on the same tests; the loop is the same code),
so each path's result is that of the uncompacted solve up to rounding (another compilation of
the same operations; a polishing attempt is a threshold test, so a path may stop one round
earlier or later on the same solution, ``tests/constrained/test_lanes.py``). Paths may run on
different factorisations (``f_index``: ``time_scale``'s factor per path) and a subset may be
solved alone (``active``).

The cost is one host round trip per chunk (the count of unfinished paths picks the slice) and
a gather and a scatter of the iterate (its Anderson memory included) per chunk.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from lqtjax.constrained.iteration import _parts, _path_solve, _start
from lqtjax.constrained.problem import SOLVED, Settings

__all__ = ["sizes", "solve_lanes"]


def _take(tree, idx):
    return jax.tree.map(lambda a: a[idx], tree)


@partial(jax.jit, static_argnames=("settings",))
def _init(f, rows, data, warm, active, settings):
    """The start of every path; a path not ``active`` starts finished (``SOLVED``) and never
    moves (its result is the start: the caller ignores it)."""
    N, m = data[0].shape[1] - 1, rows.Cu.shape[1]
    g = jax.tree.map(lambda a: a[0], f)  # the shapes only
    c = jax.vmap(lambda x0, w: _start(g, settings, x0, N, m, w))(data[1], warm)
    return c._replace(status=jnp.where(active, c.status, SOLVED).astype(jnp.int32))


@partial(jax.jit, static_argnames=("settings", "rounds"), donate_argnums=(5,))
def _chunk(f, rows, W, D, data, state, idx, settings, rounds):
    """``rounds`` rounds of the paths ``idx (S,)`` (finished ones do not move), scattered back
    into ``state``; path ``i`` on the factor ``f[data.f_index[i]]``."""
    def one(f, d, c):
        r, x0, tgt, b, dt, _ = d
        return _path_solve(f, rows, W, D, dt, settings, r, x0, tgt, c.warm, b, resume=c,
                           rounds=rounds)[0]

    d = _take(data, idx)
    sub = jax.vmap(one)(_take(f, d[5]), d, _take(state, idx))
    return jax.tree.map(lambda a, b: a.at[idx].set(b), state, sub)


@partial(jax.jit, static_argnames=("settings",))
def _finish(f, rows, W, D, data, state, settings):
    def one(f, d, c):
        r, x0, tgt, b, dt, _ = d
        return _parts(f, rows, W, D, dt, settings, r, x0, tgt, b)[3](c)

    return jax.vmap(one)(_take(f, data[5]), data, state)


def sizes(B: int, min_lanes: int = 8, shrink: int = 4) -> tuple[int, ...]:
    """The slice sizes of a batch of ``B``: ``B``, ``B // shrink``, ... while ``>= min_lanes``
    (largest first)."""
    out = [B]
    while out[-1] // shrink >= min_lanes:
        out.append(out[-1] // shrink)
    return tuple(out)


def solve_lanes(f, rows, W, D, dt, settings: Settings, r, x0, tgtN, warm, bounds, *,
                f_index=None, active=None, chunk: int = 1, min_lanes: int = 8,
                shrink: int = 4, stats: list | None = None):
    """The batched ADMM of ``_path_solve`` over B paths, compacting the unfinished ones.

    Args:
        f: the factorisations (:class:`lqtjax.constrained.factor._Factor`), a leading axis of
            ``V`` of them; path ``i`` runs on ``f[f_index[i]]``.
        rows: the scaled rows (bounds unused: ``bounds`` per path); ``W``, ``D``: the cost
            and the output matrix; ``dt``: the period, ``()`` or one per path ``(B,)`` (that of
            the path's factorisation).
        settings: :class:`Settings` (``unrolled`` is not supported: use ``_path_solve``).
        r: ``(B, N+1, p)``; ``x0 (B, n)``; ``tgtN (B, c_N)``; ``warm``: a batched
            :class:`WarmStart`; ``bounds``: ``(lo (B, N, c), hi, loN (B, c_N), hiN)``.
        f_index: ``(B,)`` int, default all 0; ``active``: ``(B,)`` bool, the paths to solve
            (default all; the others come back as they started, marked ``SOLVED``: ignore them).
        chunk: rounds between compactions (a round: ADMM up to the next polishing point and
            one attempt; without polishing, ``polish_every`` iterations); ``min_lanes``: the
            smallest slice; ``shrink``: the ratio of the slice sizes (:func:`sizes`).
        stats: if a list, one ``(slice size, unfinished paths)`` is appended per chunk.

    Returns:
        ``(_Iterate, violation)`` batched, as ``vmap(_path_solve)``.
    """
    if settings.unrolled:
        raise ValueError("solve_lanes runs the while_loop solve; settings.unrolled must be False")
    B = r.shape[0]
    f_index = jnp.zeros((B,), jnp.int32) if f_index is None else jnp.asarray(f_index, jnp.int32)
    active = np.ones((B,), bool) if active is None else np.asarray(active, bool)
    data = (r, x0, tgtN, bounds, jnp.broadcast_to(jnp.asarray(dt, r.dtype), (B,)), f_index)
    state = _init(f, rows, data, warm, jnp.asarray(active), settings)
    menu = sizes(B, min(min_lanes, B), shrink)
    # a round: up to the next polishing point (polish_every iterations), or one check
    rounds = chunk if settings.polish else chunk * max(1, settings.polish_every
                                                       // settings.check_every)
    running = active
    while True:
        todo = np.flatnonzero(running)
        if todo.size == 0:
            break
        S = min(s for s in menu if s >= todo.size)
        rest = np.setdiff1d(np.arange(B), todo)[:S - todo.size]  # finished: they do not move
        idx = jnp.asarray(np.concatenate([todo, rest]).astype(np.int32))
        if stats is not None:
            stats.append((S, int(todo.size)))
        state = _chunk(f, rows, W, D, data, state, idx, settings, rounds)
        running = np.asarray(state.status) < 0
    return state, _finish(f, rows, W, D, data, state, settings)
