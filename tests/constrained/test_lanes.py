"""Compacted batched solves (lqtjax.constrained.lanes) against the plain ``vmap`` of the ADMM:
the same statuses, iterations and iterates per path (the oracle is the existing solve on the
same inputs), and ``time_scale`` / ``segment_scale`` with and without compaction giving the
same factors and verdicts (their solutions within the stopping tolerance: the compacted search
keeps the last feasible probe's solution where the former re-solves at its factors)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from limit_paths import family

import lqtjax as lqt
from lqtjax import constrained as C
from lqtjax.constrained import lanes
from lqtjax.constrained.admm import _bounds, _path_solve, _prepare, _rhos
from lqtjax.constrained.factor import _factor
from lqtjax.constrained.problem import cold_start

W = lqt.Weights(Q=1e4, P=1.0)


def _both(B, N, dtype, settings, min_lanes, shrink=2):
    system, limits, r, x0 = family(B, N, dtype)
    pr = _prepare(system, W, r, 0.02, limits, x0, None)
    dt = jnp.asarray(0.02, dtype)
    rho, rhoN = _rhos(pr.system, pr.W, pr.rows, dt, settings, N)
    f = _factor(pr.system, pr.W, pr.rows, rho, rhoN, dt, N)
    warm = cold_start(pr.rows, B, N, dtype, settings)
    with jax.default_matmul_precision("highest"):
        plain = jax.jit(jax.vmap(lambda r, x0, t, w, b: _path_solve(
            f, pr.rows, pr.W, pr.system.D, dt, settings, r, x0, t, w, b)))(
            pr.r, pr.x0, pr.tgtN, warm, _bounds(pr.rows))
        stats = []
        one = jax.tree.map(lambda a: a[None], f)  # a stack of one factorisation
        packed = lanes.solve_lanes(one, pr.rows, pr.W, pr.system.D, dt, settings, pr.r,
                                   pr.x0, pr.tgtN, warm, _bounds(pr.rows),
                                   min_lanes=min_lanes, shrink=shrink, stats=stats)
    return plain, packed, stats


def test_compacted_solve_is_the_vmapped_solve(dtype=jnp.float64):
    # a round every 10 iterations: the paths (20-50 iterations) leave at different rounds
    settings = C.Settings(max_iter=2000, polish_start=10, polish_every=10)
    (a, va), (b, vb), stats = _both(8, 40, dtype, settings, min_lanes=1)
    it = np.asarray(a.it)
    assert it.min() < it.max()  # the paths stop at different iterations
    assert min(s for s, _ in stats) < 8  # and the batch was compacted
    np.testing.assert_array_equal(np.asarray(b.status), np.asarray(a.status))
    # a polishing attempt accepted or not is a threshold test: rounding (another compilation
    # of the same operations) may move a path's stop by one round, not its solution
    assert np.abs(np.asarray(b.it) - it).max() <= settings.polish_every
    assert np.mean(np.asarray(b.it) == it) >= 0.5
    tol = 1e-7 if dtype == jnp.float64 else 1e-3
    scale = float(np.abs(np.asarray(a.x)).max())
    np.testing.assert_allclose(np.asarray(b.x), np.asarray(a.x), rtol=0, atol=tol * scale)
    np.testing.assert_allclose(np.asarray(vb), np.asarray(va), rtol=0, atol=tol)


def test_compacted_solve_float32_without_polishing():
    """float32, no polishing (rounds of ``polish_every`` iterations): the same statuses and
    solutions, and the stops within two rounds. The compacted slices of one path and the
    vmapped batch are separate compilations (XLA:CPU runs a loop whose state is under
    ``xla_cpu_small_while_loop_byte_threshold``, set by lqtjax/core/xla_flags.py, as one kernel:
    the one-path slices, not the batch), and float32 rounding moves a stop near the tolerance:
    measured 140 against 180 iterations on one path of four, x within 2.4e-5 of its scale."""
    settings = C.Settings(max_iter=2000, polish=False, polish_every=20)
    (a, _), (b, _), _ = _both(4, 30, jnp.float32, settings, min_lanes=1)
    assert a.x.dtype == b.x.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(b.status), np.asarray(a.status))
    it_a, it_b = np.asarray(a.it), np.asarray(b.it)
    assert np.abs(it_b - it_a).max() <= 2 * settings.polish_every, (it_b, it_a)
    assert np.mean(it_b == it_a) >= 0.5, (it_b, it_a)
    scale = float(np.abs(np.asarray(a.x)).max())
    np.testing.assert_allclose(np.asarray(b.x), np.asarray(a.x), rtol=0, atol=1e-4 * scale)


def test_sizes_and_bad_settings():
    assert lanes.sizes(1024) == (1024, 256, 64, 16)
    assert lanes.sizes(5) == (5,)
    assert lanes.sizes(8, min_lanes=2) == (8, 2)
    with pytest.raises(ValueError, match=r"settings\.unrolled must be False"):
        lanes.solve_lanes(None, None, None, None, 0.1, C.Settings(unrolled=True),
                          jnp.zeros((2, 3, 1)), None, None, None, None)


@pytest.mark.long
def test_time_scale_compacted_gives_the_same_factors():
    """A seeded batch: time_scale with compaction and with one vmap of the search gives the
    same factors (the same bisection), verdicts and samples."""
    system, limits, r, x0 = family(4, 40)
    kw = dict(max_deviation=0.05, deviation="path", steps=3, s_max=4.0,
              settings=C.Settings(max_iter=2000))
    a = C.time_scale(system, W, r, 0.02, limits, x0, compact=False, **kw)
    b = C.time_scale(system, W, r, 0.02, limits, x0, compact=True, **kw)
    assert len(set(np.asarray(a.scale).tolist())) > 1  # paths of their own factors
    np.testing.assert_allclose(np.asarray(b.scale), np.asarray(a.scale), rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(b.feasible), np.asarray(a.feasible))
    np.testing.assert_array_equal(np.asarray(b.reason), np.asarray(a.reason))
    np.testing.assert_allclose(np.asarray(b.y), np.asarray(a.y), rtol=0,
                               atol=1e-3 * float(np.abs(np.asarray(r)).max()))


@pytest.mark.long
def test_segment_scale_compacted_gives_the_same_factors():
    """A seeded batch of waypoint paths: segment_scale with compaction and with one vmap of
    the search gives the same factors, durations and verdicts."""
    system = lqt.systems.triple_integrator(2)
    limits = C.derivative_limits(system, vmax=1.0, amax=3.0, jmax=30.0)
    w = np.asarray(lqt.references.random_waypoints(jax.random.PRNGKey(3), 3, 4, 2,
                                                   extent=0.5))
    t = np.concatenate([np.zeros((3, 1)), np.cumsum(
        np.linalg.norm(np.diff(w, axis=1), axis=-1), axis=-1)], axis=-1) / 1.5
    kw = dict(max_deviation=0.05, s_max=3.0, steps=4, rounds=4)
    a = C.segment_scale(system, W, w, t, 0.05, limits, compact=False, **kw)
    b = C.segment_scale(system, W, w, t, 0.05, limits, compact=True, **kw)
    np.testing.assert_allclose(np.asarray(b.factors), np.asarray(a.factors), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(b.duration), np.asarray(a.duration), rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(b.solution.feasible),
                                  np.asarray(a.solution.feasible))
    # the kept probe's solution against a warm re-solve at the same factors: the same QP,
    # both within the stopping tolerance (1e-4 of the bounds)
    np.testing.assert_allclose(np.asarray(b.solution.y), np.asarray(a.solution.y), rtol=0,
                               atol=1e-3 * np.abs(w).max())
