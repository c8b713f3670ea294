"""A warm start's early first polishing attempt (``Settings.polish_warm``, issue 19 item 3)
against the former schedule (``polish_warm=None``: the first attempt at ``polish_start``) on
the same seeded warm-started batches: the same statuses and verdicts, both within the stopping
tolerance of the dense QP (tests/dense_qp.py, an interior point method in numpy), fewer
iterations; and ``time_scale`` with and without it giving the same factors (its probes are the
warm-started solves)."""

import jax.numpy as jnp
import numpy as np
import pytest
from dense_qp import dense_qp
from limit_paths import family

import lqtjax as lqt
from lqtjax import constrained as C

W = lqt.Weights(Q=1e4, P=1.0)
DT = 0.02
EARLY = 10  # the early first attempt tested (the default, None, keeps polish_start)


@pytest.fixture(scope="module", params=[jnp.float64, jnp.float32], ids=["float64", "float32"])
def pair(request):
    """A cold solve, then the same paths 10 % slower (a time_scale probe), warm-started from
    it, with polish_warm off and at EARLY."""
    dtype = request.param
    system, limits, r, x0 = family(4, 40, dtype)
    cold = C.solve_constrained(system, W, r, DT, limits, x0)
    off, on = (C.solve_constrained(system, W, r, 1.1 * DT, limits, x0, warm_start=cold.warm,
                                   settings=C.Settings(polish_warm=flag))
               for flag in (None, EARLY))
    return dtype, (system, limits, r, x0), cold, off, on


@pytest.mark.long  # 16 s a dtype (three solves' compiles); the option is off by default
def test_polish_warm_agrees_with_the_admm_first_solve(pair):
    dtype, (_, _, r, x0), cold, off, on = pair
    assert np.any(np.asarray(cold.warm.y) != 0)  # a warm start with active rows
    np.testing.assert_array_equal(np.asarray(on.status), np.asarray(off.status))
    np.testing.assert_array_equal(np.asarray(on.feasible), np.asarray(off.feasible))
    assert np.all(np.asarray(on.status) == C.SOLVED)
    it_on, it_off = np.asarray(on.iterations), np.asarray(off.iterations)
    assert np.all(it_on <= it_off) and it_on.sum() < it_off.sum(), (it_on, it_off)
    assert np.any((it_on == EARLY) & np.asarray(on.polished))  # polished at the early attempt
    # both against the dense QP of each path at the slower period (the ADMM iterate to the
    # stopping tolerance, 1e-3 of the gradient: u within 2 % of the optimum's peak)
    f64 = lambda a: np.asarray(a, float)  # noqa: E731
    sys64 = lqt.systems.triple_integrator(2)
    lim64 = C.derivative_limits(sys64, vmax=0.8, amax=3.0, jmax=20.0)
    for b in range(r.shape[0]):
        _, u = dense_qp(sys64, W, f64(r[b]), f64(x0[b]), 1.1 * DT, lim64)
        peak = np.abs(u).max()
        for sol in (off, on):
            np.testing.assert_allclose(f64(sol.u[b, :-1]), u, atol=2e-2 * peak)
        if bool(on.polished[b]) and dtype == jnp.float64:  # polished: the optimum to rounding
            np.testing.assert_allclose(f64(on.u[b, :-1]), u, atol=1e-6 * peak)


@pytest.mark.long
def test_a_cold_start_is_not_polished_early():
    """Zero multipliers (a cold start) are no active-set guess: the first attempt stays at
    polish_start, so polish_warm changes nothing there (bit for bit)."""
    system, limits, r, x0 = family(4, 40)
    a, b = (C.solve_constrained(system, W, r, DT, limits, x0,
                                settings=C.Settings(polish_warm=flag)) for flag in (None, 0))
    np.testing.assert_array_equal(np.asarray(a.iterations), np.asarray(b.iterations))
    np.testing.assert_array_equal(np.asarray(a.x), np.asarray(b.x))


@pytest.mark.long
def test_time_scale_with_polish_warm_gives_the_same_factors():
    """A seeded batch: time_scale (compacted) with polish_warm on and off gives the same
    factors and verdicts (its probes after the first are warm-started)."""
    system, limits, r, x0 = family(4, 40)
    kw = dict(max_deviation=0.05, deviation="path", steps=3, s_max=4.0)
    a, b = (C.time_scale(system, W, r, DT, limits, x0,
                         settings=C.Settings(max_iter=2000, polish_warm=flag), **kw)
            for flag in (None, EARLY))
    assert len(set(np.asarray(a.scale).tolist())) > 1  # paths of their own factors
    np.testing.assert_allclose(np.asarray(b.scale), np.asarray(a.scale), rtol=1e-12)
    np.testing.assert_array_equal(np.asarray(b.feasible), np.asarray(a.feasible))
    np.testing.assert_array_equal(np.asarray(b.reason), np.asarray(a.reason))
    np.testing.assert_allclose(np.asarray(b.y), np.asarray(a.y), rtol=0,
                               atol=1e-3 * float(np.abs(np.asarray(r)).max()))


@pytest.mark.parametrize("bad", [-10, 5, True, 2.0])
def test_bad_polish_warm(bad):
    system, limits, r, x0 = family(1, 10)
    with pytest.raises(ValueError, match=r"settings\.polish_warm must be None or a non-negative "
                                         r"multiple of check_every \(10\)"):
        C.solve_constrained(system, W, r, DT, limits, x0, settings=C.Settings(polish_warm=bad))
