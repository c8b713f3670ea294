"""lqtjax.paths.settle: the settle window, the scale L, and the first sample at rest, against
closed forms and hand-made signals (no solve)."""

import numpy as np
import pytest

from lqtjax.paths import settle
from lqtjax.plants import systems


@pytest.mark.parametrize("q, p", [(1e4, 1.0), (5e3, 1.0), (1.0, 1e-2)])
def test_slowest_decay_of_the_double_integrator(q, p):
    """LQR of q'' = u under q y^2 + p u^2: poles s^2 + sqrt(2) w s + w^2, w = (q/p)^(1/4)."""
    w = (q / p) ** 0.25
    sigma = settle.slowest_decay(systems.double_integrator(2), [q, 4 * q], [p, p])
    assert sigma == pytest.approx(w / np.sqrt(2), rel=1e-9)  # the slower axis
    assert settle.settle_window(systems.double_integrator(1), [q], [p]) == pytest.approx(
        settle.SETTLE_FACTOR * np.sqrt(2) / w, rel=1e-9)


def test_window_without_decay_is_capped():
    """An axis without tracking weight never decays: the window is MAX_WINDOW."""
    assert settle.slowest_decay(systems.double_integrator(2), [1e4, 0.0], [1.0, 1.0]) == 0.0
    assert settle.settle_window(systems.double_integrator(2), [1e4, 0.0], [1, 1]) == \
        settle.MAX_WINDOW


def test_scale():
    w = np.array([[0.0, 1.0], [0.5, -1.0], [0.2, 0.0]])
    assert settle.scale(w) == 2.0  # the larger of 0.5 and 2.0
    np.testing.assert_array_equal(settle.scale(np.stack([w, 2 * w])), [2.0, 4.0])
    assert settle.scale(np.array([[3.0, -4.0]])) == pytest.approx(4e-3)  # does not move
    assert settle.scale(np.zeros((2, 3))) == 1e-9


def test_output_derivatives_of_the_triple_integrator():
    """x = (q, q', q'') per axis (blocks): y' = q', y'' = q'', y''' = u."""
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(2, 5, 6)), rng.normal(size=(2, 5, 2))
    v, a, j = settle.output_derivatives(systems.triple_integrator(2), x, u, 3)
    np.testing.assert_array_equal(v, x[..., 2:4])
    np.testing.assert_array_equal(a, x[..., 4:6])
    np.testing.assert_array_equal(j, u)


def _decay(sigma, dt=1e-2, samples=400, e0=0.1):
    """y = w + e0 exp(-sigma t) on one axis, w = 1; speed and acceleration exact; the
    reference at w from sample 10 on."""
    e = e0 * np.exp(-sigma * dt * np.arange(samples))
    ref = np.ones((1, samples, 1))
    ref[0, :10] = 0.5
    return ref, (1.0 + e)[None, :, None], [(-sigma * e)[None, :, None],
                                           (sigma**2 * e)[None, :, None]]


def test_first_sample_at_rest_of_an_exponential():
    """L = 1: at rest once |e| <= 1e-3, |sigma e| <= 1e-3 and |sigma^2 e| <= 1e-2; with
    sigma = 5 the speed decides: e <= 2e-4, from t = ln(0.1 / 2e-4) / 5."""
    ref, y, d = _decay(5.0)
    rest = settle.at_rest(y, d, ref, [1.0], [11], 1e-2)
    k = int(np.ceil(np.log(0.1 / 2e-4) / 5.0 / 1e-2 - 1e-9))
    assert rest.settled[0] and rest.length[0] == k + 1
    assert rest.settle_time[0] == pytest.approx((k - 10) * 1e-2)
    assert rest.worst[0].max() <= 1.0


def test_at_rest_keeps_the_path_and_flags_a_moving_end():
    ref, y, d = _decay(5.0)
    # a path that ends with a dwell to sample 390: the export runs to its end, and the settle
    # time counts from the arrival at the last waypoint (sample 10)
    rest = settle.at_rest(y, d, ref, [1.0], [391], 1e-2)
    short = settle.at_rest(y, d, ref, [1.0], [11], 1e-2)
    assert rest.length[0] == 391 and rest.settle_time[0] == short.settle_time[0] > 0
    # a slow decay is not at rest by the end: all samples, nan, and the ratios say why
    ref, y, d = _decay(0.5)
    rest = settle.at_rest(y, d, ref, [1.0], [11], 1e-2)
    assert not rest.settled[0] and rest.length[0] == 400 and np.isnan(rest.settle_time[0])
    assert rest.worst[0, 1] > 1.0  # the speed


def test_at_rest_must_stay():
    """A sample that passes through the tolerances and leaves them again is not the cut."""
    y = np.zeros((1, 50, 1))
    y[0, 20] = 1.0  # away at sample 20, back at rest from 21 on
    ref = np.zeros((1, 50, 1))
    ref[0, :5] = -1.0  # arrives at sample 5
    rest = settle.at_rest(y, [], ref, [1.0], [5], 0.1)
    assert rest.length[0] == 22 and rest.settle_time[0] == pytest.approx(1.6)  # 21 - 5 samples


def test_arrival():
    ref = np.array([[0.0, 1.0, 2.0, 2.0, 2.0], [0.0, 2.0, 1.0, 2.0, 2.0], [1.0] * 5])[..., None]
    np.testing.assert_array_equal(settle.arrival(ref), [2, 3, 0])
