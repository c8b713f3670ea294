"""References on the grid t_k = k dt, each checked against independent closed forms."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lqtjax.paths import references as R

# eager calls compile every primitive for every new shape; jit the samplers once per grid instead
wp = jax.jit(R.waypoint_path, static_argnums=(2, 3))
la = jax.jit(R.lines_and_arcs, static_argnums=(0, 1), static_argnames=("dtype",))
SQUARE = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])  # lengths 2, 1, 2


def _speeds(r, dt):
    return np.linalg.norm(np.diff(np.asarray(r), axis=0), axis=-1) / dt


# ----------------------------------------------------------------------------- grid


def test_times():
    t = R.times(0.1, 5)
    np.testing.assert_allclose(t, [0.0, 0.1, 0.2, 0.3, 0.4, 0.5], atol=1e-15)
    assert t.dtype == jnp.float64
    assert R.times(0.1, 5, dtype=jnp.float32).dtype == jnp.float32


@pytest.mark.parametrize("dt, n", [(0.0, 5), (-0.1, 5), (0.1, 0), (0.1, 2.5), (jnp.array(0.1), 5)])
def test_bad_grid(dt, n):
    with pytest.raises(ValueError, match=r"dt|n_steps"):
        R.times(dt, n)


def test_away_from():
    t = np.arange(11) * 0.1
    m = np.asarray(R.away_from(t, [0.5], 0.15))
    np.testing.assert_array_equal(m, np.abs(t - 0.5) > 0.15)
    assert bool(jnp.all(R.away_from(t, [], 1.0)))


# ----------------------------------------------------------------------------- waypoint paths


def test_waypoint_path_closed_form():
    dt, speed = 0.01, 2.0
    r = np.asarray(wp(SQUARE, speed, dt, 400))  # 4 s, motion ends at 5/2 s
    assert r.shape == (401, 2) and r.dtype == np.float64
    np.testing.assert_allclose(R.path_lengths(SQUARE), [0, 2, 3, 5], atol=1e-15)
    np.testing.assert_allclose(R.waypoint_times(SQUARE, speed), [0, 1, 1.5, 2.5], atol=1e-15)
    for k, w in zip([0, 100, 150, 250], SQUARE, strict=True):  # at the corner times
        np.testing.assert_allclose(r[k], w, atol=1e-12)
    np.testing.assert_allclose(r[250:], np.broadcast_to(SQUARE[-1], r[250:].shape), atol=1e-12)
    np.testing.assert_allclose(r[37], [0.74, 0.0], atol=1e-12)  # s = 0.74 on the first side
    np.testing.assert_allclose(r[130], [2.0, 0.6], atol=1e-12)  # s = 2.6 on the second
    np.testing.assert_allclose(r[200], [1.0, 1.0], atol=1e-12)  # s = 4.0 on the third


def test_waypoint_path_speed_on_straight_parts():
    dt, speed = 0.01, 0.8
    rng = np.random.default_rng(0)
    w = rng.uniform(-1, 1, (6, 3))
    r = wp(w, speed, dt, 1000)
    v = _speeds(r, dt)
    corners = np.asarray(R.waypoint_times(w, speed))
    tk = np.arange(1000) * dt
    # an interval [t_k, t_k+1] lies inside one segment iff no corner is strictly inside it
    straight = ~np.any(
        (corners[None, 1:] > tk[:, None] + 1e-9) & (corners[None, 1:] < tk[:, None] + dt - 1e-9),
        axis=1,
    )
    moving = tk + dt <= corners[-1] + 1e-9
    np.testing.assert_allclose(v[straight & moving], speed, rtol=1e-10)
    np.testing.assert_allclose(v[~moving & straight], 0.0, atol=1e-12)
    assert np.all(v <= speed * (1 + 1e-12))  # a chord across a corner is shorter than the arc


def test_waypoint_path_zero_length_segment_and_float32():
    w = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    r = np.asarray(wp(w, 1.0, 0.25, 10))
    assert np.all(np.isfinite(r))
    np.testing.assert_allclose(r[4], [1.0, 0.0])
    np.testing.assert_allclose(r[6], [1.0, 0.5])
    r32 = wp(w.astype(np.float32), 1.0, 0.25, 10)
    assert r32.dtype == jnp.float32
    np.testing.assert_allclose(r32, r, atol=1e-6)
    assert wp(np.array([[0, 0], [3, 4]]), 1.0, 1.0, 6).dtype == jnp.float64


def test_waypoint_path_vmap_equals_loop_and_jit():
    ws = jax.random.normal(jax.random.key(3), (5, 4, 2))
    speeds = jnp.linspace(0.5, 1.5, 5)
    f = jax.jit(jax.vmap(lambda w, s: R.waypoint_path(w, s, 0.05, 60)))
    batched = f(ws, speeds)
    loop = jnp.stack([wp(w, s, 0.05, 60) for w, s in zip(ws, speeds, strict=True)])
    assert batched.shape == (5, 61, 2)
    np.testing.assert_allclose(batched, loop, atol=1e-14)


@pytest.mark.parametrize(
    "w, speed, match",
    [
        (np.zeros(3), 1.0, r"shape \(W, p\)"),
        (np.zeros((1, 2)), 1.0, "at least 2 waypoints"),
        (np.zeros((2, 0)), 1.0, "at least one coordinate"),
        (SQUARE, 0.0, "speed"),
        (SQUARE, -1.0, "speed"),
        (SQUARE, np.ones(2), "speed must be a scalar"),
    ],
)
def test_waypoint_path_errors(w, speed, match):
    with pytest.raises(ValueError, match=match):
        R.waypoint_path(w, speed, 0.1, 10)


# ----------------------------------------------------------------------------- random paths


def test_random_waypoint_paths_reproducible():
    args = (3, 5, 2, 0.02, 200)
    f = jax.jit(R.random_waypoint_paths, static_argnums=(1, 2, 3, 4, 5))
    a = f(jax.random.key(7), *args, speed=0.5, extent=0.4)
    b = f(jax.random.key(7), *args, speed=0.5, extent=0.4)
    c = f(jax.random.key(8), *args, speed=0.5, extent=0.4)
    assert a.shape == (3, 201, 2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    w = R.random_waypoints(jax.random.key(7), 3, 5, 2, extent=0.4)
    loop = jnp.stack([wp(wi, 0.5, 0.02, 200) for wi in w])
    np.testing.assert_allclose(a, loop, atol=1e-14)
    np.testing.assert_allclose(a[:, 0], w[:, 0])


def test_random_waypoints_box_and_errors():
    w = R.random_waypoints(jax.random.key(0), 50, 4, 3, extent=0.2, center=[1.0, -1.0, 0.5])
    assert w.shape == (50, 4, 3)
    assert np.all(np.abs(np.asarray(w) - [1.0, -1.0, 0.5]) <= 0.2)
    with pytest.raises(ValueError, match="n_waypoints"):
        R.random_waypoints(jax.random.key(0), 2, 1, 2)
    with pytest.raises(ValueError, match="center"):
        R.random_waypoints(jax.random.key(0), 2, 3, 2, center=[0.0])
    with pytest.raises(ValueError, match="extent"):
        R.random_waypoints(jax.random.key(0), 2, 3, 2, extent=0.0)


# ----------------------------------------------------------------------------- §5 lines and arcs


def test_lines_and_arcs_events_closed_form():
    ev = R.lines_and_arcs_events()
    half = math.pi * 0.5  # half circle of radius 0.5
    np.testing.assert_allclose(ev, [0.0, 1.0, 1.5, 1.5 + half, 2.0 + half], atol=1e-15)
    ev2 = R.lines_and_arcs_events(
        radius=0.25, speed=2.0, corner_time=0.5, side_length=0.3, lead_in=0.2
    )
    # a = 2 * 0.5 = 1 m; lengths 1, 0.3, 0.25 pi, 0.3 at 2 m/s, shifted by 0.2 s
    np.testing.assert_allclose(
        ev2, 0.2 + np.cumsum([0, 1.0, 0.3, 0.25 * math.pi, 0.3]) / 2.0, atol=1e-15
    )


def test_lines_and_arcs_geometry():
    dt = 0.001
    start = np.array([-0.5, 0.35])
    r = np.asarray(la(dt, 4000, start=start))
    ev = R.lines_and_arcs_events()

    def at(t):
        return r[round(t / dt)] - start

    np.testing.assert_allclose(at(ev.corner), [1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(at(ev.line_to_arc), [1.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(at(1.5 + math.pi / 4), [0.5, 1.0], atol=1e-3)
    np.testing.assert_allclose(at(ev.end), [0.0, 0.0], atol=1e-12)  # the "D" closes
    np.testing.assert_allclose(
        r[round(ev.end / dt) :], np.broadcast_to(start, (430, 2)), atol=1e-12
    )  # holds
    t = np.arange(4001) * dt
    arc = (t > ev.line_to_arc) & (t < ev.arc_to_line)
    np.testing.assert_allclose(np.linalg.norm(r[arc] - start - [0.5, 0.5], axis=1), 0.5, atol=1e-12)
    assert np.all(r[arc, 1] - start[1] >= 0.5 - 1e-12)  # upper half circle
    # total length: sum of chords -> 2 + pi/2
    np.testing.assert_allclose(
        np.sum(np.linalg.norm(np.diff(r, axis=0), axis=1)), 2.0 + math.pi / 2, rtol=1e-6
    )
    # the claimed placement in a 0.3-1.4 m annulus
    rad = np.linalg.norm(r, axis=1)
    assert 0.35 - 1e-12 <= rad.min() and rad.max() <= 1.35 + 1e-12


def test_lines_and_arcs_speed_and_tangents():
    dt = 0.001
    r = np.asarray(la(dt, 3570))  # ends at 3.5708 s
    v = _speeds(r, dt)
    ev = R.lines_and_arcs_events()
    tk = np.arange(3570) * dt
    near_corner = np.abs(tk + dt / 2 - ev.corner) < dt
    # chords on the arc are 2R sin(dtheta/2) / dt ~ speed (1 - (dt/R)^2/24)
    np.testing.assert_allclose(v[~near_corner], 1.0, rtol=1e-6)

    def direction(t):
        k = round(t / dt)
        d = r[k + 1] - r[k]
        return d / np.linalg.norm(d)

    np.testing.assert_allclose(direction(0.5), [1, 0], atol=1e-12)
    np.testing.assert_allclose(direction(1.2), [0, 1], atol=1e-12)
    np.testing.assert_allclose(direction(3.3), [0, -1], atol=1e-12)
    # tangent transitions: directions just before and after agree (to O(dt / R))
    for te in (ev.line_to_arc, ev.arc_to_line):
        assert np.linalg.norm(direction(te - 2 * dt) - direction(te + dt)) < 10 * dt / 0.5
    # sharp corner: 90 degrees
    np.testing.assert_allclose(
        direction(ev.corner - 2 * dt) @ direction(ev.corner + dt), 0, atol=1e-12
    )


def test_lines_and_arcs_lead_in_and_params():
    r0 = la(0.01, 300)
    r1 = la(0.01, 350, lead_in=0.5, start=(1.0, 2.0))
    np.testing.assert_allclose(r1[:51], np.broadcast_to([1.0, 2.0], (51, 2)), atol=1e-12)
    np.testing.assert_allclose(r1[50:] - jnp.array([1.0, 2.0]), r0, atol=1e-12)
    r2 = R.lines_and_arcs(0.01, 200, radius=0.3, speed=2.0, corner_time=0.25, side_length=0.1)
    # corner at 0.25 s at x = a = 0.5; the arc centre is at (a - R, b) = (0.2, 0.1)
    np.testing.assert_allclose(r2[25], [0.5, 0.0], atol=1e-12)
    np.testing.assert_allclose(r2[30], [0.5, 0.1], atol=1e-12)
    assert R.lines_and_arcs(0.1, 4, dtype=jnp.float32).dtype == jnp.float32


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"radius": 0.0}, "radius"),
        ({"speed": -1.0}, "speed"),
        ({"corner_time": 0.0}, "corner_time"),
        ({"side_length": -0.1}, "side_length"),
        ({"lead_in": -1.0}, "lead_in"),
        ({"start": (0.0, 0.0, 0.0)}, "start"),
    ],
)
def test_lines_and_arcs_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        R.lines_and_arcs(0.01, 10, **kw)


# ----------------------------------------------------------------------------- §6 saw-tooth


def test_sawtooth():
    dt = 0.01
    r = np.asarray(R.sawtooth(dt, 1000))  # slope 0.5 rad/s, A = 0.5 rad, period 4 s
    assert r.shape == (1001, 1)
    r = r[:, 0]
    t = np.arange(1001) * dt
    assert r[0] == 0.0
    corners = R.sawtooth_corner_times(10.0)
    np.testing.assert_allclose(corners, [0, 1, 3, 5, 7, 9], atol=1e-15)
    np.testing.assert_allclose(
        r[[100, 300, 500, 700, 900]], [0.5, -0.5, 0.5, -0.5, 0.5], atol=1e-12
    )
    # period 4 A / slope = 4 s
    np.testing.assert_allclose(r[400:], r[:601], atol=1e-12)
    # slopes +-0.5 from finite differences on every interval without a corner
    slope = np.diff(r) / dt
    inner = ~np.any(
        np.abs(t[:-1, None] + dt / 2 - np.array(corners)[None, 1:]) < dt / 2 + 1e-9, axis=1
    )
    np.testing.assert_allclose(np.abs(slope[inner]), 0.5, rtol=1e-9)
    expected_sign = np.where(np.mod(t[:-1] + dt / 2 - 1.0, 4.0) < 2.0, -1.0, 1.0)
    np.testing.assert_array_equal(np.sign(slope[inner]), expected_sign[inner])


def test_sawtooth_params_and_errors():
    r = np.asarray(R.sawtooth(0.05, 100, slope=0.2, amplitude=0.1, lead_in=1.0))[:, 0]
    np.testing.assert_allclose(r[:21], 0.0)
    np.testing.assert_allclose(r[30], 0.1, atol=1e-12)  # peak after A / slope = 0.5 s
    np.testing.assert_allclose(
        R.sawtooth_corner_times(3.0, slope=0.2, amplitude=0.1, lead_in=1.0), [1.0, 1.5, 2.5]
    )
    with pytest.raises(ValueError, match="slope"):
        R.sawtooth(0.1, 10, slope=0.0)
    with pytest.raises(ValueError, match="amplitude"):
        R.sawtooth(0.1, 10, amplitude=-1.0)
