"""The paper's claims, asserted on simulated signals (§4, §5, §6, §7).

Each test states the claim it checks; the yardsticks are closed forms (the ARE gains, the ramp
lag (45)) or the other laws simulated on the same plant, never numbers read off the paper.
"""

import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax import laws
from lqtjax.paper import baseline as baselines
from lqtjax.paper import metrics
from lqtjax.paths import references as refs

DT = 1e-3
W5 = lqt.Weights(Q=1e4, P=1.0)  # §5: s = 0, p = 1, q = 1e4


# ----------------------------------------------------------------------------- §5


@pytest.fixture(scope="module")
def sec5():
    r = refs.lines_and_arcs(DT, 4500)
    plant = lqt.systems.double_integrator(2)
    sol = lqt.solve(plant, W5, r, DT, lqt.rest_state(plant, r[0]))
    lqt_law = laws.future_reference_feedforward(r, DT, W5)
    return r, plant, sol, lqt_law, laws.feedback_only(r, DT, W5)


def test_q1e4_p1_gives_10_rad_s_bandwidth(sec5):
    """§5: s = 0, p = 1, q = 1e4 'gave a closed loop bandwidth of 10 rad/s'.

    The long-horizon gains are the ARE's -sqrt(q/p) = -100 and -sqrt(2 sqrt(q/p)) = -sqrt(200).
    """
    _, plant, sol, _, _ = sec5
    G0 = np.asarray(sol.G[0])
    np.testing.assert_allclose(G0[:, :2], -100.0 * np.eye(2), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(G0[:, 2:], -math.sqrt(200.0) * np.eye(2), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(np.abs(laws.closed_loop_poles(plant, G0)), 10.0, rtol=1e-9)
    assert laws.bandwidth_3db(plant, G0) == pytest.approx(10.0, rel=1e-6)


def test_control_acts_before_the_corner(sec5):
    """§5/Fig. 3: the control accelerates the system before the change of reference at 1.0 s."""
    _, _, _, resp, fb = sec5
    k = round(0.9 / DT)
    u, t = np.asarray(resp.u), np.asarray(resp.t)
    turn = np.abs(t - 1.0) <= 0.5
    peak_y = np.max(np.abs(u[turn, 1]))
    assert u[k, 1] > 0.3 * peak_y  # towards +y, the direction of the turn
    assert u[k, 0] < -0.3 * np.max(np.abs(u[turn, 0]))  # and braking along x
    assert abs(float(fb.u[k, 1])) < 1e-12  # feedback alone: nothing happens before the corner
    assert np.all(np.abs(np.asarray(fb.u)[: round(1.0 / DT), 1]) < 1e-12)


def test_tracks_accurately_except_near_corners(sec5):
    """§5/Fig. 2: accurate tracking except near the corners, which are rounded."""
    r, _, _, resp, _ = sec5
    ev = refs.lines_and_arcs_events()
    t, y = np.asarray(resp.t), np.asarray(resp.y)
    dev = metrics.path_deviation(y, np.asarray(r)[::10])
    near = np.abs(t - ev.corner) <= 0.3
    away = np.asarray(refs.away_from(resp.t, np.asarray(ev), 0.3)) & (t < ev.end)
    assert dev[near].max() > 0.02  # rounded: visibly inside the corner
    assert dev[away].max() < 0.25 * dev[near].max()


# ----------------------------------------------------------------------------- §4


@pytest.fixture(scope="module")
def kinked():
    """1-D references with velocity jumps ±1 -> ∓1 (corners at 1.5 s, 3.5 s) at two sample rates."""
    def make(dt):
        return refs.sawtooth(dt, round(4.0 / dt), slope=1.0, amplitude=1.0, lead_in=0.5)
    return make


def test_acceleration_feedforward_fails_on_velocity_jumps(kinked):
    """§4: acceleration feedforward 'will not give satisfactory results' with discontinuities.

    Unconstrained, its finite-difference feedforward demands an acceleration Δv/dt that grows
    without bound as the sampling gets finer, where LQT's (33)-(38) stays put; with an actuator
    limit of twice LQT's peak acceleration its corner error is far larger than LQT's.
    """
    W = lqt.Weights(Q=1e4, P=1.0)
    peaks = {}
    for dt in (1e-3, 2e-3):
        r = kinked(dt)
        a = laws.acceleration_feedforward(r, dt, W)
        b = laws.future_reference_feedforward(r, dt, W)
        peaks[dt] = float(jnp.max(jnp.abs(a.u))), float(jnp.max(jnp.abs(b.u)))
    (a1, b1), (a2, b2) = peaks[1e-3], peaks[2e-3]
    assert a1 > 100 * b1
    assert a1 / a2 == pytest.approx(2.0, rel=0.05)  # ~ Δv / dt
    assert b1 == pytest.approx(b2, rel=0.01)
    r = kinked(1e-3)
    lim = 2.0 * b1
    a = laws.acceleration_feedforward(r, 1e-3, W, accel_limit=lim)
    b = laws.future_reference_feedforward(r, 1e-3, W, accel_limit=lim)
    ea, eb = float(jnp.max(jnp.abs(a.e))), float(jnp.max(jnp.abs(b.e)))
    assert ea > 1.5 * eb


# ----------------------------------------------------------------------------- §6


def _saw():
    n = 10000
    t = DT * np.arange(n + 1)
    r = np.asarray(refs.sawtooth(DT, n, slope=0.5, amplitude=0.5, lead_in=0.5))
    return t, np.where(t[:, None] >= 8.5, 0.0, r)  # ends at rest


CORNERS = (1.5, 3.5, 5.5, 7.5)


def _simulate(params):
    _, r = _saw()
    plant = laws.servo_plant(params)
    lag = 0.5 / params.bandwidth  # (45)
    out = {}
    for name, law in laws.hydraulic_laws(r, DT, params).items():
        s = laws.simulate_sampled(plant, law, r, DT, control_rate=100.0)
        out[name] = metrics.sawtooth_metrics(s.t, r, s.e, CORNERS, threshold=0.1 * lag, after=0.75)
    return lag, out


@pytest.fixture(scope="module")
def tr400():
    assert laws.TR400_JOINT1.bandwidth == pytest.approx(18.5)  # the paper's servo bandwidth
    assert 0.2 < laws.TR400_JOINT1.zeta < 0.7
    return _simulate(laws.TR400_JOINT1)


def test_p_feedback_ramp_lag_is_45(tr400):
    """§6/Fig. 4: P feedback leaves e = r' / (K Kp) on the ramps (45), within 2%."""
    lag, m = tr400
    assert m["p"]["ramp_error_rising"] == pytest.approx(lag, rel=0.02)
    assert m["p"]["ramp_error_falling"] == pytest.approx(-lag, rel=0.02)


def test_lqt_removes_the_lag_and_rounds_without_oscillation(tr400):
    """§6/Figs 6-7: LQT removes the steady-state error and rounds the corner; (46) oscillates."""
    lag, m = tr400
    for name in ("velocity_ff", "lqt_simplified", "lqt_full"):
        assert abs(m[name]["ramp_error_rising"]) < 0.02 * lag, name
        assert abs(m[name]["ramp_error_falling"]) < 0.02 * lag, name
    assert m["lqt_simplified"]["sign_changes_max"] == 0
    assert m["velocity_ff"]["sign_changes_max"] >= 3
    assert m["lqt_simplified"]["corner_error_peak"] < m["velocity_ff"]["corner_error_peak"]
    assert m["lqt_simplified"]["corner_error_peak"] < m["p"]["corner_error_peak"]


def test_full_model_h_no_worse_at_the_corners(tr400):
    """§6: the full-model h was 'better at the corner points', the same on ramps."""
    _, m = tr400
    full, simp = m["lqt_full"], m["lqt_simplified"]
    assert full["corner_error_peak"] <= simp["corner_error_peak"]
    assert full["sign_changes_max"] <= simp["sign_changes_max"]


@pytest.mark.parametrize("zeta", [0.25, 0.45])
def test_velocity_feedforward_oscillates_across_damping(zeta):
    """(46) oscillates at the corners more than LQT over the paper's 0.2 < zeta < 0.7."""
    params = laws.TR400_JOINT1._replace(zeta=zeta)
    lag, m = _simulate(params)
    assert abs(m["velocity_ff"]["ramp_error_rising"]) < 0.02 * lag
    assert m["velocity_ff"]["sign_changes_max"] > m["lqt_simplified"]["sign_changes_max"]


# ----------------------------------------------------------------------------- §7 splines


STRAIGHT = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0], [2.0, 2.0]])


def test_lqt_nearly_agrees_with_splines_on_straight_lines():
    """§7: on straight-line references LQT 'produces almost the same result as splining and
    ideal feedforward'.

    Tolerance: 2 cm over 1 m segments, i.e. 2% of a segment and about half the corner cut of
    either method (3.5-4.5 cm): the two differ only in *how* they round a corner (an LQ
    filter's exponential blend versus a constant-acceleration parabola), not where they go.
    """
    n = 5000
    plain = laws.future_reference_feedforward(refs.waypoint_path(STRAIGHT, 1.0, DT, n), DT, W5)
    t = np.asarray(plain.t)
    via = np.asarray(refs.waypoint_times(STRAIGHT, 1.0))
    inner = np.min(np.abs(t[:, None] - via[None, 1:-1]), axis=1) <= 0.5
    a_max = float(np.max(np.abs(np.asarray(plain.u))[inner]))  # LQT's own corner acceleration
    spline = baselines.parabolic_blend(STRAIGHT, a_max, DT, n, speed=1.0)
    lq = laws.future_reference_feedforward(baselines.blend_lines(STRAIGHT, a_max, DT, n, speed=1.0),
                                           DT, W5)
    dist = np.linalg.norm(np.asarray(lq.y) - np.asarray(spline.q), axis=1)
    assert dist.max() < 0.02
    far = np.min(np.abs(t[:, None] - via[None, :]), axis=1) > 0.5
    assert dist[far].max() < 1e-3
    cut_l = metrics.path_deviation(np.asarray(lq.y), STRAIGHT).max()
    cut_s = metrics.path_deviation(np.asarray(spline.q), STRAIGHT).max()
    assert dist.max() < 0.5 * min(cut_l, cut_s)
    assert float(jnp.max(jnp.abs(lq.u))) < 1.5 * a_max


def test_short_segments_defeat_splines_not_lqt():
    """§1: blends fail when segments are too short for the acceleration; LQT still works."""
    short = np.array([[0.0, 0.0], [0.1, 0.0], [0.1, 0.1], [0.2, 0.1], [0.2, 0.2], [0.3, 0.2]])
    a_max, n = 3.5, 1500
    with pytest.raises(baselines.BlendInfeasibleError) as info:
        baselines.parabolic_blend(short, a_max, DT, n, speed=1.0)
    need = max(v.accel_needed for v in info.value.violations)
    assert need > 3 * a_max
    lq = laws.future_reference_feedforward(refs.waypoint_path(short, 1.0, DT, n), DT, W5)
    u = np.asarray(lq.u)
    assert np.all(np.isfinite(u))
    assert np.max(np.abs(u)) < need  # smooth, and gentler than the blends would have to be
    assert np.max(np.abs(np.diff(u, axis=0))) / DT < 200.0  # bounded jerk: u is continuous
    assert metrics.path_deviation(np.asarray(lq.y), short).max() < 0.05
    assert float(jnp.linalg.norm(lq.e[-1])) < 1e-3  # arrives


# ----------------------------------------------------------------------------- the script


@pytest.mark.slow
def test_reproduce_paper_run(tmp_path):
    from lqtjax.paper.linear import run

    m = run(tmp_path)
    on_disk = json.loads((tmp_path / "paper_metrics.json").read_text())
    assert on_disk == json.loads(json.dumps(m))  # the returned dict is what was written
    s5, s6, sp = on_disk["section5"], on_disk["section6"], on_disk["splines"]
    assert s5["bandwidth_rad_s_eigenvalues"] == pytest.approx(10.0, rel=1e-6)
    assert s5["control_y_at_0p9s_fraction_of_peak"] > 0.3
    assert set(s6["laws"]) == {"p", "velocity_ff", "lqt_simplified", "lqt_full"}
    for law in s6["laws"].values():
        assert {"ramp_error_rising", "corner_error_peak", "sign_changes_max"} <= set(law)
    assert s6["p_lag_relative_to_theory"] == pytest.approx(1.0, abs=0.02)
    assert sp["max_distance_m"] < 0.02 and sp["short_segments"]["spline_infeasible"]
    assert len(on_disk["figures"]) == 9
    for name in on_disk["figures"]:
        assert (tmp_path / name).read_bytes()[:4] == b"\x89PNG"
    assert on_disk["runtime_s"] < 120
