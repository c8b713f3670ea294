"""The parabolic-blend baseline (Craig's via points), against closed forms derived here."""

import math

import jax.numpy as jnp
import numpy as np
import pytest

from lqtjax.paper import baseline as Bl

# straight, then a symmetric 90° corner between two interior segments, then straight:
# (0,0) -> (1,0) -> (2,0) -> (2,1) -> (2,2), each 1 m, at 1 m/s: via times 0, 1, 2, 3, 4 s
L_PATH = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 2.0]])
A_MAX, DT, N = 4.0, 1e-3, 4500


@pytest.fixture(scope="module")
def traj():
    return Bl.parabolic_blend(L_PATH, A_MAX, DT, N, speed=1.0)


@pytest.fixture(scope="module")
def plan():
    return Bl.blend_plan(L_PATH, A_MAX, speed=1.0)


def _in_blend(t, plan, ax):
    """Samples inside some blend of axis ``ax`` (closed windows)."""
    via, tb = plan.via_times, plan.blend_times[:, ax]
    windows = [(0.0, tb[0]), (via[-1] - tb[-1], via[-1])]
    windows += [(via[k] - tb[k] / 2, via[k] + tb[k] / 2) for k in range(1, len(via) - 1)]
    return np.any([(t >= lo - 1e-12) & (t <= hi + 1e-12) for lo, hi in windows], axis=0)


def test_shapes_and_dtypes(traj):
    assert traj.t.shape == (N + 1,) and traj.q.shape == traj.qd.shape == traj.qdd.shape == (
        N + 1,
        2,
    )
    assert traj.q.dtype == jnp.float64
    t32 = Bl.parabolic_blend(L_PATH.astype(np.float32), A_MAX, 0.01, 450, speed=1.0)
    assert t32.q.dtype == jnp.float32


def test_acceleration_bound_and_bang(traj, plan):
    qdd = np.asarray(traj.qdd)
    assert np.all(np.abs(qdd) <= A_MAX * (1 + 1e-12))
    assert set(np.unique(np.abs(qdd)).round(12)) <= {0.0, A_MAX}


def test_c1_and_consistent_integrals(traj):
    _t, q, qd, _qdd = (np.asarray(x) for x in traj)
    # continuous velocity: a jump would exceed the acceleration bound between samples
    assert np.max(np.abs(np.diff(qd, axis=0))) <= A_MAX * DT * (1 + 1e-9)
    # q is the integral of qd, qd the integral of qdd (trapezoid is exact for linear qd; the
    # switching samples of piecewise-constant qdd cost at most A_MAX * DT per switch)
    q_int = q[0] + np.concatenate([[0 * q[0]], np.cumsum((qd[1:] + qd[:-1]) / 2 * DT, axis=0)])
    np.testing.assert_allclose(q_int, q, atol=20 * A_MAX * DT**2)
    qd_fd = np.diff(q, axis=0) / DT
    np.testing.assert_allclose(qd_fd, (qd[1:] + qd[:-1]) / 2, atol=A_MAX * DT)


def test_start_and_end_at_rest(traj):
    q, qd = np.asarray(traj.q), np.asarray(traj.qd)
    np.testing.assert_allclose(q[0], L_PATH[0], atol=1e-15)
    np.testing.assert_allclose(qd[0], 0.0, atol=1e-15)
    end = round(4.0 / DT)
    np.testing.assert_allclose(q[end:], np.broadcast_to(L_PATH[-1], q[end:].shape), atol=1e-12)
    np.testing.assert_allclose(qd[end:], 0.0, atol=1e-12)


def test_linear_at_constant_speed_away_from_blends(traj, plan):
    t, q, qd = np.asarray(traj.t), np.asarray(traj.q), np.asarray(traj.qd)
    free = ~(_in_blend(t, plan, 0) | _in_blend(t, plan, 1))
    for seg in (1, 2):  # interior segments: exactly the requested speed along the segment
        on = free & (t > seg) & (t < seg + 1)
        assert on.sum() > 500
        v = (L_PATH[seg + 1] - L_PATH[seg]) / 1.0
        np.testing.assert_allclose(qd[on], np.broadcast_to(v, qd[on].shape), atol=1e-12)
        np.testing.assert_allclose(q[on], L_PATH[seg] + np.outer(t[on] - seg, v), atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(qd[on], axis=1), 1.0, atol=1e-12)
    # first segment: Craig's start blend t_0 = t_d - sqrt(t_d^2 - 2 d / a), v = d / (t_d - t_0/2)
    t0 = 1.0 - math.sqrt(1.0 - 2.0 / A_MAX)
    v0 = 1.0 / (1.0 - t0 / 2)
    on = free & (t < 1.0)
    np.testing.assert_allclose(qd[on, 0], v0, atol=1e-12)
    np.testing.assert_allclose(q[on, 0], v0 * (t[on] - t0 / 2), atol=1e-12)


def test_symmetric_corner_deviation(traj, plan):
    # At the 90° corner (2, 0), T = 2 s: x goes from v = 1 to 0 and y from 0 to v = 1, each
    # with constant acceleration of magnitude a over t_b = v / a centred on T. Along x, the blend
    # starts on the incoming line at x_c - v t_b / 2 and moves int_0^{t_b/2} (v - a s) ds =
    # v t_b / 2 - a t_b^2 / 8, so x(T) = x_c - a t_b^2 / 8; likewise y(T) = y_c + a t_b^2 / 8.
    v = 1.0
    tb = v / A_MAX
    dev = A_MAX * tb**2 / 8
    np.testing.assert_allclose(plan.blend_times[2], [tb, tb], atol=1e-15)
    k = round(2.0 / DT)
    q = np.asarray(traj.q)
    np.testing.assert_allclose(q[k], [2.0 - dev, dev], atol=1e-12)
    # the closest approach to the via point is that midpoint (symmetry about the bisector)
    dist = np.linalg.norm(q - [2.0, 0.0], axis=1)
    np.testing.assert_allclose(dist.min(), math.sqrt(2) * dev, rtol=1e-6)
    assert np.argmin(dist) == k


def test_every_via_point_deviation_formula(traj, plan):
    q = np.asarray(traj.q)
    for k in range(1, len(L_PATH) - 1):
        i = round(plan.via_times[k] / DT)
        expected = L_PATH[k] + plan.accels[k] * plan.blend_times[k] ** 2 / 8
        np.testing.assert_allclose(q[i], expected, atol=1e-12)


def test_single_segment_lspb():
    # textbook LSPB: t_b = t_d/2 - sqrt(a^2 t_d^2 - 4 a d) / (2 a), symmetric about t_d / 2
    d, td, a = 0.6, 1.0, 4.0
    tb = td / 2 - math.sqrt(a**2 * td**2 - 4 * a * d) / (2 * a)
    tr = Bl.parabolic_blend([[0.0], [d]], a, 0.001, 1200, segment_durations=[td])
    q, qd = np.asarray(tr.q)[:, 0], np.asarray(tr.qd)[:, 0]
    np.testing.assert_allclose(q[500], d / 2, atol=1e-12)
    np.testing.assert_allclose(qd.max(), a * tb, rtol=1e-12)
    np.testing.assert_allclose(q[1000:], d, atol=1e-12)
    np.testing.assert_allclose(q[::-1][200:1201], d - q[:1001], atol=1e-12)  # point symmetry


def test_segment_durations_equal_speed():
    a = Bl.parabolic_blend(L_PATH, A_MAX, 0.01, 450, speed=0.5 * 2)
    b = Bl.parabolic_blend(L_PATH, A_MAX, 0.01, 450, segment_durations=[1.0, 1.0, 1.0, 1.0])
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-14)


def test_per_axis_acceleration():
    tr = Bl.parabolic_blend(L_PATH, [4.0, 8.0], 0.001, 4500, speed=1.0)
    qdd = np.abs(np.asarray(tr.qdd))
    assert qdd[:, 0].max() == 4.0 and qdd[:, 1].max() == 8.0


def test_too_short_segment_raises():
    w = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.05], [2.0, 0.05]])  # segment 1 lasts 0.05 s
    with pytest.raises(
        Bl.BlendInfeasibleError,
        match=r"segment 1 .*need .* s but the segment "
        r"lasts 0\.05 s",
    ) as info:
        Bl.parabolic_blend(w, A_MAX, 0.01, 300, speed=1.0)
    assert isinstance(info.value, ValueError)
    viol = info.value.violations
    assert {v.segment for v in viol} == {1}
    x = next(v for v in viol if v.axis == 0)
    # x: blends at via 1 (v_01 -> 0) and via 2 (0 -> v_23) need (v_01 / a + v_23 / a) / 2, where
    # the first and last lines (1 m each in 1 s) both move at 1 / (1 - t_0 / 2) by symmetry,
    # t_0 = 1 - sqrt(1 - 2 / a) (Craig's start blend)
    t0 = 1.0 - math.sqrt(1.0 - 2.0 / A_MAX)
    v01 = 1.0 / (1.0 - t0 / 2)
    np.testing.assert_allclose(x.time_needed, v01 / A_MAX, rtol=1e-12)
    assert x.time_available == pytest.approx(0.05)
    assert Bl.blend_violations(w, A_MAX, speed=1.0) == viol
    # the reported acceleration is the threshold
    a_need = max(v.accel_needed for v in viol)
    Bl.parabolic_blend(w, a_need * (1 + 1e-6), 0.01, 300, speed=1.0)
    with pytest.raises(Bl.BlendInfeasibleError):
        Bl.parabolic_blend(w, a_need * 0.99, 0.01, 300, speed=1.0)
    # check=False still samples Craig's formulas
    tr = Bl.parabolic_blend(w, A_MAX, 0.01, 300, speed=1.0, check=False)
    assert tr.q.shape == (301, 2)


def test_first_segment_too_short_reports_needed_acceleration():
    # start blend needs t_d^2 >= 2 d / a: 1 m in 0.5 s needs a >= 8 and more for the next blend
    w = [[0.0], [1.0], [0.0]]
    with pytest.raises(Bl.BlendInfeasibleError, match="segment 0") as info:
        Bl.parabolic_blend(w, 4.0, 0.01, 100, segment_durations=[0.5, 0.5])
    need = info.value.violations[0].accel_needed
    assert need > 8.0
    assert Bl.blend_violations(w, need * (1 + 1e-6), segment_durations=[0.5, 0.5]) == ()


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"waypoints": np.zeros(3)}, r"shape \(W, p\)"),
        ({"waypoints": np.zeros((1, 2))}, r"W >= 2"),
        ({"accel_max": 0.0}, "accel_max"),
        ({"accel_max": [1.0, 2.0, 3.0]}, "accel_max"),
        ({"speed": None}, "exactly one"),
        ({"segment_durations": [1.0, 1.0, 1.0, 1.0]}, "exactly one"),
        ({"speed": -1.0}, "speed"),
        ({"waypoints": np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]])}, "repeated"),
        ({"dt": 0.0}, "dt"),
        ({"n_steps": 0}, "n_steps"),
    ],
)
def test_bad_input(kw, match):
    args = {"waypoints": L_PATH, "accel_max": A_MAX, "dt": 0.01, "n_steps": 10, "speed": 1.0}
    args.update(kw)
    with pytest.raises(ValueError, match=match):
        Bl.parabolic_blend(**args)


def test_bad_segment_durations_shape():
    with pytest.raises(ValueError, match=r"segment_durations must have shape \(4,\)"):
        Bl.parabolic_blend(L_PATH, A_MAX, 0.01, 10, segment_durations=[1.0, 1.0])
