"""Per-segment time scaling (lqtjax.constrained.segments): the retimed samples against the
host's waypoint sampler, the limits against finite differences of the samples, the deviation
against a polyline distance computed here, and the duration against ``time_scale``'s one
factor per path."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax import constrained as C
from lqtjax.paths import waypoints as host

VMAX, AMAX, JMAX = 1.0, 3.0, 30.0
WEIGHTS = lqt.Weights(Q=1e3, P=1e-3)
DEV = 0.05
# two slow segments (0.25 m in 1 s each) and a fast one (0.5 m in 0.25 s at vmax = 1: impossible)
FAST = (np.array([[0.0, 0.0], [0.25, 0.0], [0.25, 0.25], [0.75, 0.25]]),
        np.array([0, 1, 2, 2.25]))


def _polyline_distance(y, w):
    """max over the points y (K, p) of the distance to the polyline through w (W, p)."""
    a, d = w[:-1], np.diff(w, axis=0)
    dd = np.maximum((d * d).sum(-1), 1e-300)
    t = np.clip(((y[:, None] - a) * d).sum(-1) / dd, 0, 1)
    return np.sqrt(((y[:, None] - a - t[..., None] * d) ** 2).sum(-1)).min(1).max()


def _check_limits(y, dt, tol=1e-3):
    """The limits on finite differences of the written positions: the third difference is an
    average of the (piecewise constant) jerk, the second of the (piecewise linear)
    acceleration, the first of the velocity, which exceeds its sample values between the
    samples by at most jmax dt^2 / 8."""
    for order, bound in ((3, JMAX), (2, AMAX), (1, VMAX + JMAX * dt**2 / 8)):
        got = np.abs(np.diff(y, n=order, axis=0)).max() / dt**order
        assert got <= bound * (1 + tol), (order, got, bound)


def _case(dt):
    system = lqt.systems.triple_integrator(2)
    return system, C.derivative_limits(system, vmax=VMAX, amax=AMAX, jmax=JMAX)


def test_retime_and_resample_are_the_waypoint_lines():
    rng = np.random.default_rng(0)
    points = rng.standard_normal((5, 3))
    times = np.cumsum(rng.uniform(0.2, 1.0, 5)) - 0.1
    s = rng.uniform(1.0, 3.0, 4)
    tp = np.asarray(C.retime(times, s))
    want = np.concatenate([[times[0]], times[0] + np.cumsum(s * np.diff(times))])
    np.testing.assert_allclose(tp, want, rtol=1e-14)
    dt, N = 0.05, int(np.ceil(tp[-1] / 0.05)) + 7
    np.testing.assert_allclose(C.resample(tp, points, dt, N), host.sample(tp, points, dt, N),
                               rtol=0, atol=1e-12)


def test_bad_input_names_the_argument():
    system, limits = _case(0.1)
    w, t = FAST
    call = lambda **kw: C.segment_scale(system, WEIGHTS, kw.pop("w", w), kw.pop("t", t),  # noqa: E731
                                        0.1, limits, **kw)
    with pytest.raises(ValueError, match=r"s_max \(the bound of the factors\) must be .* >= 1, "
                                         r"got 0.5"):
        call(s_max=0.5)
    with pytest.raises(ValueError, match=r"times must increase along each path .* at path 0, "
                                         r"segment 1: t = 2 then 2"):
        call(t=np.array([[0, 2, 2, 4.5]]), w=w[None])
    with pytest.raises(ValueError, match=r"times must have shape \(\.\.\., W\) = \(4,\)"):
        call(t=t[:3])
    need = math.ceil(4.0 * t[-1] / 0.1 - 1e-9)  # the default s_max 4 x the path's end
    with pytest.raises(ValueError, match=rf"n_steps must be an int >= {need} .* got {need - 1}"):
        call(n_steps=need - 1)
    with pytest.raises(ValueError, match="waypoints must have shape"):
        call(w=w[:1], t=t[:1])


@pytest.mark.long  # the same checks through the CLI: tests/cli/test_time_scale.py (default)
def test_fast_segment_alone_is_slowed():
    """One segment timed far faster than the limits allow, the others slow: the factors slow
    it (and the neighbour across its corner) more than the first, the total is shorter than
    the one common factor for the path, and the written samples keep the limits, the
    deviation bound and the arrival at rest."""
    dt = 0.1
    system, limits = _case(dt)
    w, t = FAST
    res = C.segment_scale(system, WEIGHTS, w, t, dt, limits, max_deviation=DEV, s_max=3.0,
                          steps=5, rounds=6)
    sol = res.solution
    assert bool(sol.feasible) and int(sol.reason) == C.FEASIBLE
    s = np.asarray(res.factors)
    assert s[0] < s[2] and s[1] <= s[2]  # the fast segment and its corner's neighbour
    tp = np.asarray(res.times)
    np.testing.assert_allclose(tp, C.retime(t, s), rtol=1e-12)
    np.testing.assert_allclose(float(res.duration), tp[-1] - tp[0], rtol=1e-12)
    assert float(res.duration) < 0.95 * float(res.common) * (t[-1] - t[0])
    N = len(res.reference) - 1
    assert N == math.ceil(3.0 * t[-1] / dt - 1e-9)
    np.testing.assert_allclose(res.reference, host.sample(tp, w, dt, N), atol=1e-12)
    y = np.asarray(sol.y)
    _check_limits(y, dt)
    dev = _polyline_distance(y, w)
    assert dev <= DEV and np.isclose(float(res.deviation), dev, rtol=1e-6)
    k = int(res.end)
    assert k == math.ceil(tp[-1] / dt - 1e-9)
    assert np.abs(y[k:] - w[-1]).max() <= 2e-3  # at rest on the last waypoint from k_end


@pytest.mark.long
def test_one_factor_is_time_scale_s():
    """The search's common factor is time_scale's one factor for the path (within the
    bisection's step and the grid), and the per-segment total is shorter than it."""
    dt, s_max, steps = 0.1, 3.0, 5
    system, limits = _case(dt)
    w, t = FAST
    res = C.segment_scale(system, WEIGHTS, w, t, dt, limits, max_deviation=DEV, s_max=s_max,
                          steps=steps, rounds=6)
    n0 = host.steps_for(t[-1], dt)
    ref = host.sample(t, w, dt, n0)[None]
    one = C.time_scale(system, WEIGHTS, ref, dt, limits, lqt.rest_state(system, ref[:, 0]),
                       max_deviation=DEV, deviation="path", steps=steps, s_max=s_max)
    assert bool(one.feasible[0])
    step = s_max ** (2.0**-steps)
    assert float(one.scale[0]) / step**2 <= float(res.common) <= float(one.scale[0]) * step**2
    assert float(res.duration) < 0.95 * float(one.scale[0]) * n0 * dt


@pytest.mark.long
def test_equally_hard_segments_agree_with_one_factor():
    """There and back along one axis: the two segments are mirror images (time reversal), so
    the per-segment factors stay together, at time_scale's one factor within the bisection's
    tolerance (and the grid's step)."""
    dt, s_max, steps = 0.1, 3.0, 6
    system = lqt.systems.triple_integrator(1)
    limits = C.derivative_limits(system, vmax=VMAX, amax=AMAX, jmax=JMAX)
    w, t = np.array([[0.0], [1.0], [0.0]]), np.array([0.0, 0.8, 1.6])
    res = C.segment_scale(system, WEIGHTS, w, t, dt, limits, s_max=s_max, steps=steps,
                          rounds=6)
    assert bool(res.solution.feasible)
    n0 = host.steps_for(t[-1], dt)
    ref = host.sample(t, w, dt, n0)[None]
    one = C.time_scale(system, WEIGHTS, ref, dt, limits, lqt.rest_state(system, ref[:, 0]),
                       steps=steps, s_max=s_max)
    single = float(one.scale[0]) * t[-1]
    step = s_max ** (2.0**-steps)
    assert single / step - dt <= float(res.duration) <= single * step + dt
    _check_limits(np.asarray(res.solution.y), dt)


@pytest.mark.long
def test_batched_paths_have_their_own_factors():
    """A batch (vmap) gives each path its own factors: the same path alone and beside another
    gets the same factors; a path feasible as timed keeps factor 1."""
    dt = 0.1
    system, limits = _case(dt)
    w, t = FAST
    easy_w = np.array([[0.0, 0.0], [0.3, 0.0], [0.3, 0.3], [0.3, 0.3]])  # padded: W = 3 + 1
    easy_t = np.array([0.0, 2.0, 4.0, 4.0])
    both = C.segment_scale(system, WEIGHTS, np.stack([w, easy_w]), np.stack([t, easy_t]), dt,
                           limits, max_deviation=jnp.array([DEV, DEV]), s_max=3.0, steps=5,
                           rounds=6)
    alone = C.segment_scale(system, WEIGHTS, w, t, dt, limits, max_deviation=DEV, s_max=3.0,
                            steps=5, rounds=6)
    np.testing.assert_allclose(both.factors[0], alone.factors, rtol=1e-6)
    np.testing.assert_array_equal(both.factors[1], 1.0)
    assert np.all(both.solution.feasible)
    assert float(both.duration[1]) == 4.0


@pytest.mark.long
def test_float32_keeps_its_dtype():
    dt = 0.1
    system = lqt.systems.triple_integrator(2)
    system = lqt.LinearSystem(*(jnp.asarray(a, jnp.float32) for a in system))
    limits = C.derivative_limits(system, vmax=VMAX, amax=AMAX, jmax=JMAX)
    w, t = FAST
    res = C.segment_scale(system, WEIGHTS, jnp.asarray(w, jnp.float32), t, dt, limits,
                          max_deviation=DEV, s_max=3.0, steps=5, rounds=6)
    assert res.solution.y.dtype == jnp.float32 and res.factors.dtype == jnp.float32
    assert bool(res.solution.feasible)
    _check_limits(np.asarray(res.solution.y, np.float64), dt, tol=3e-3)
    assert _polyline_distance(np.asarray(res.solution.y, np.float64), w) <= DEV * (1 + 1e-5)
