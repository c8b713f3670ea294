"""lqtjax.laws and lqtjax.paper.plotting against closed forms and SciPy (independent references)."""

import math
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.linalg

import lqtjax as lqt
from lqtjax import laws
from lqtjax.paper import baseline as baselines
from lqtjax.paper import metrics, plotting
from lqtjax.paths import references as refs

DT = 1e-3


def _backward_ivp(M, c_of, t_grid, n):
    """Solve h' = M h + c(t) backward from h(t_f) = 0 with SciPy; h on ``t_grid``."""
    sol = scipy.integrate.solve_ivp(lambda t, h: M @ h + c_of(t), (t_grid[-1], t_grid[0]),
                                    np.zeros(n), method="DOP853", rtol=1e-11, atol=1e-12,
                                    dense_output=True, max_step=0.01)
    return sol.sol(t_grid).T


# ----------------------------------------------------------------------------- finite differences


def test_finite_differences_exact_on_quadratics():
    t = DT * np.arange(101)
    r = np.stack([3.0 * t**2 - t, -t + 0.5], axis=-1)
    v, a = laws.finite_differences(r, DT)
    np.testing.assert_allclose(v[1:-1], np.stack([6 * t - 1, -np.ones_like(t)], -1)[1:-1],
                               atol=1e-9)
    np.testing.assert_allclose(a[1:-1], np.tile([6.0, 0.0], (99, 1)), atol=1e-6)
    np.testing.assert_allclose(v[0], v[1])  # ends repeat their neighbour
    np.testing.assert_allclose(a[-1], a[-2])


def test_finite_differences_corner_spike():
    r = refs.sawtooth(DT, 2000, slope=1.0, amplitude=1.0, lead_in=0.5)  # +1 -> -1 at 1.5 s
    v, a = laws.finite_differences(r, DT)
    k = 1500
    assert float(v[k, 0]) == pytest.approx(0.0, abs=1e-9)  # average of the two slopes
    assert float(a[k, 0]) == pytest.approx(-2.0 / DT, rel=1e-9)  # Δv / dt
    assert float(jnp.abs(a[k + 5, 0])) < 1e-6


def test_finite_differences_rejects_short():
    with pytest.raises(ValueError, match="N >= 2"):
        laws.finite_differences(jnp.zeros((2, 1)), DT)


# ----------------------------------------------------------------------------- §4 laws


def test_simulate_affine_matches_expm_for_constant_law():
    sys_ = lqt.systems.double_integrator(1)
    G = np.array([[-4.0, -3.0]])
    f = np.array([2.0])
    n = 500
    x, u = laws.simulate_affine(sys_, np.broadcast_to(G, (n + 1, 1, 2)),
                                np.broadcast_to(f, (n + 1, 1)), jnp.array([1.0, 0.0]), DT)
    A, B = np.asarray(sys_.A), np.asarray(sys_.B)
    M = np.zeros((3, 3))
    M[:2, :2], M[:2, 2:] = A + B @ G, B @ f[:, None]
    ref = np.stack([(scipy.linalg.expm(M * DT * k) @ [1.0, 0.0, 1.0])[:2] for k in range(n + 1)])
    np.testing.assert_allclose(x, ref, atol=1e-11)
    np.testing.assert_allclose(u[:, 0], ref @ G[0] + f[0], atol=1e-10)


def test_simulate_affine_saturates():
    sys_ = lqt.systems.double_integrator(1)
    n = 100
    x, u = laws.simulate_affine(sys_, jnp.zeros((n + 1, 1, 2)), jnp.full((n + 1, 1), 5.0),
                                jnp.zeros(2), DT, u_limit=2.0)
    np.testing.assert_allclose(u, 2.0)
    assert float(x[-1, 1]) == pytest.approx(2.0 * n * DT, rel=1e-12)


def test_future_reference_feedforward_is_the_optimal_trajectory():
    r = refs.lines_and_arcs(DT, 1800)
    W = lqt.Weights(Q=1e4, P=1.0)
    resp = laws.future_reference_feedforward(r, DT, W)
    plant = lqt.systems.double_integrator(2)
    sol = lqt.solve(plant, W, r, DT, lqt.rest_state(plant, r[0]))
    np.testing.assert_allclose(resp.x, sol.x, atol=1e-12)
    np.testing.assert_allclose(resp.e, r - sol.y, atol=1e-12)
    # the same law applied as affine feedback u = G x + f reproduces it (a saturation never hit)
    big = laws.future_reference_feedforward(r, DT, W, accel_limit=1e9)
    np.testing.assert_allclose(big.x, sol.x, atol=2e-5)
    np.testing.assert_allclose(big.u, sol.u, atol=2e-4)


@pytest.mark.parametrize(("q", "p"), [(1e4, 1.0), (4e4, 4.0)])
def test_acceleration_feedforward_gains_and_smooth_tracking(q, p):
    """(25)-(32): t_f -> oo gains -sqrt(q/p), -sqrt(2 sqrt(q/p)); exact tracking of a smooth r."""
    n = 3000
    t = DT * np.arange(n + 1)
    r = np.sin(2.0 * t)[:, None]
    W = lqt.Weights(Q=q, P=p)
    G = lqt.solve(lqt.systems.acceleration_feedforward_error_form(1), W, np.zeros_like(r),
                  DT).G
    np.testing.assert_allclose(G[0, 0], [-math.sqrt(q / p), -math.sqrt(2 * math.sqrt(q / p))],
                               rtol=1e-9)
    x0 = jnp.array([0.0, 2.0])  # on the reference
    resp = laws.acceleration_feedforward(r, DT, W, x0)
    # only finite-difference errors, O(dt^2), left uncorrected as the gains fade near t_f (S = 0)
    assert float(jnp.max(jnp.abs(resp.e))) < 1e-5


def test_feedback_only_has_the_pd_ramp_lag():
    """u = g1 (q - r) + g2 q' on a ramp lags by v g2 / g1 = v sqrt(2) / 10 for q = 1e4."""
    n = 3000
    r = (DT * np.arange(n + 1))[:, None]
    resp = laws.feedback_only(r, DT, lqt.Weights(Q=1e4, P=1.0), jnp.array([0.0, 1.0]),
                              horizon="infinite")
    assert float(resp.e[-1, 0]) == pytest.approx(math.sqrt(2) / 10, rel=1e-6)


def test_bandwidth_and_poles():
    G = jnp.array([[-100.0, -math.sqrt(200.0)]])
    di = lqt.systems.double_integrator(1)
    np.testing.assert_allclose(np.abs(laws.closed_loop_poles(di, G)), 10.0, rtol=1e-12)
    assert laws.bandwidth_3db(di, G) == pytest.approx(10.0, rel=1e-9)  # Butterworth
    # an underdamped loop: w_3dB = wn sqrt(1 - 2z^2 + sqrt(4z^4 - 4z^2 + 2))
    wn, z = 5.0, 0.2
    G2 = jnp.array([[-(wn**2), -2 * z * wn]])
    expect = wn * math.sqrt(1 - 2 * z**2 + math.sqrt(4 * z**4 - 4 * z**2 + 2))
    assert laws.bandwidth_3db(di, G2) == pytest.approx(expect, rel=1e-9)
    assert laws.bandwidth_3db(lqt.systems.single_integrator(2.0), [[-9.25]]) == pytest.approx(
        18.5, rel=1e-9)


# ----------------------------------------------------------------------------- §6 laws


@pytest.fixture(scope="module")
def saw():
    """A 4 s saw-tooth at 1 ms, corners at 1.5 and 3.5 s, held at 0 from 4.5 s; 5 s long."""
    n = 5000
    t = DT * np.arange(n + 1)
    r = np.asarray(refs.sawtooth(DT, n, slope=0.5, amplitude=0.5, lead_in=0.5))
    return t, np.where(t[:, None] >= 4.5, 0.0, r)


def test_simplified_adjoint_is_42(saw):
    """lqt.solve on (39) with Q = Kp^2, P = 1: G = -Kp and h1 solves (42)-(43)."""
    t, r = saw
    kp, K = 18.5, 1.3
    sol = laws.simplified_adjoint(r, DT, kp, K)
    np.testing.assert_allclose(sol.G, -kp, rtol=1e-10)
    np.testing.assert_allclose(sol.R, kp / K, rtol=1e-10)  # ARE: R^2 K^2 = Kp^2
    h_ref = _backward_ivp(np.array([[K * kp]]),  # (42): h1' = K Kp h1 + Kp^2 r
                          lambda s: np.array([kp**2 * np.interp(s, t, r[:, 0])]), t, 1)
    np.testing.assert_allclose(sol.h, h_ref, atol=1e-7 * kp)
    law = laws.lqt_simplified_law(r, DT, kp, K)
    np.testing.assert_allclose(law.feedforward, -K * np.asarray(sol.h)[::10], rtol=1e-12)  # (41)
    np.testing.assert_allclose(law.feedback, [[-kp]])


def test_closed_loop_adjoint_matches_scipy(saw):
    t, r = saw
    P = laws.ServoParams(omega_h=40.0, zeta=0.5, K=1.0, kp=18.5)
    plant = laws.servo_plant(P)
    A, B, D = (np.asarray(a) for a in plant)
    gain = -P.kp * D
    h = laws.closed_loop_adjoint(plant, gain, lqt.Weights(Q=P.kp**2, P=1.0), r, DT)
    Acl = A + B @ gain
    h_ref = _backward_ivp(-Acl.T, lambda s: D.T[:, 0] * P.kp**2 * np.interp(s, t, r[:, 0]), t, 3)
    np.testing.assert_allclose(h, h_ref, atol=1e-6 * np.abs(h_ref).max())


def test_full_model_law_on_a_ramp_and_in_the_fast_limit():
    n = 6000
    t = DT * np.arange(n + 1)
    r = 0.5 * t[:, None]
    P = laws.TR400_JOINT1
    ff = np.asarray(laws.lqt_full_model_law(r, DT, P).feedforward)[:, 0]
    tc = t[::10]
    mid = (tc > 1.0) & (tc < 4.0)  # away from both ends (h(t_f) = 0)
    np.testing.assert_allclose(ff[mid], P.kp * 0.5 * tc[mid] + 0.5 / P.K, rtol=1e-6)  # Kp r + r'/K
    # omega_h -> oo: the full model tends to (39) and its h to (42)'s
    saw = np.asarray(refs.sawtooth(DT, 3000, slope=0.5, amplitude=0.5, lead_in=0.5))
    ff_simp = np.asarray(laws.lqt_simplified_law(saw, DT, 18.5, 1.0).feedforward)

    def gap(omega_h):
        fast = laws.ServoParams(omega_h=omega_h, zeta=0.7, K=1.0, kp=18.5)
        return np.max(np.abs(np.asarray(laws.lqt_full_model_law(saw, DT, fast).feedforward)
                             - ff_simp))

    g200, g400 = gap(200.0), gap(400.0)
    assert g400 < 0.6 * g200  # O(1 / omega_h)
    assert g400 < 0.03 * np.max(np.abs(ff_simp))


def test_velocity_feedforward_law(saw):
    t, r = saw
    law = laws.velocity_feedforward_law(r, DT, 18.5, 2.0)
    tc, rc = t[::10], r[::10, 0]
    rising = (tc > 0.6) & (tc < 1.4)
    np.testing.assert_allclose(law.feedforward[rising, 0], 18.5 * rc[rising] + 0.5 / 2.0,
                               rtol=1e-9)
    p = laws.p_feedback_law(r, DT, 18.5)
    np.testing.assert_allclose(p.feedforward[:, 0], 18.5 * rc)


def test_hydraulic_laws_names(saw):
    _, r = saw
    assert set(laws.hydraulic_laws(r, DT)) == {"p", "velocity_ff", "lqt_simplified", "lqt_full"}


# ----------------------------------------------------------------------------- sampled control


def test_sampled_p_loop_on_single_integrator_is_the_discrete_recursion():
    """z_{k+1} = z_k + K T Kp (r_k - z_k) at the 100 Hz instants, straight lines in between."""
    K, kp, T = 1.0, 18.5, 0.01
    n = 2000
    t = DT * np.arange(n + 1)
    r = np.asarray(refs.sawtooth(DT, n, slope=0.5, amplitude=0.5, lead_in=0.2))
    plant = lqt.systems.single_integrator(K)
    law = laws.p_feedback_law(r, DT, kp, control_rate=100.0)
    s = laws.simulate_sampled(plant, law, r, DT, control_rate=100.0)
    rc = r[::10, 0]
    z = np.zeros(rc.size)
    for k in range(rc.size - 1):
        z[k + 1] = z[k] + K * T * kp * (rc[k] - z[k])
    np.testing.assert_allclose(np.asarray(s.z)[::10, 0], z, atol=1e-12)
    v = kp * (rc - z)
    np.testing.assert_allclose(np.asarray(s.v)[::10, 0], v, atol=1e-12)
    j = 10 * 57 + 4  # inside a hold: z grows linearly with slope K v_k
    assert float(s.z[j, 0]) == pytest.approx(z[57] + K * v[57] * 4 * DT, abs=1e-12)
    np.testing.assert_allclose(s.e[:, 0], r[:, 0] - np.asarray(s.z)[:, 0])
    np.testing.assert_allclose(s.t, t)


def test_sampled_fine_integration_matches_scipy_expm():
    P = laws.TR400_JOINT1
    plant = laws.servo_plant(P)
    A, B = np.asarray(plant.A), np.asarray(plant.B)
    n, s = 600, 10
    rng = np.random.default_rng(0)
    ff = rng.standard_normal((n // s + 1, 1))
    law = laws.SampledLaw(jnp.zeros((1, 1)), jnp.asarray(ff))  # open loop: held inputs
    z0 = np.array([0.1, -0.2, 3.0])
    out = laws.simulate_sampled(plant, law, np.zeros((n + 1, 1)), DT, x0=z0)
    M = np.zeros((4, 4))
    M[:3, :3], M[:3, 3:] = A, B
    E = scipy.linalg.expm(M * DT)
    z, ref = z0.copy(), [z0]
    for j in range(n):
        z = E[:3, :3] @ z + E[:3, 3:] @ ff[j // s]
        ref.append(z)
    np.testing.assert_allclose(out.z, np.array(ref), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(out.v[:-1, 0], np.repeat(ff[:-1, 0], s))


def test_simulate_sampled_checks():
    r = np.zeros((101, 1))
    plant = lqt.systems.single_integrator(1.0)
    law = laws.p_feedback_law(r, DT, 1.0)
    with pytest.raises(ValueError, match="control_rate"):
        laws.simulate_sampled(plant, law, r, DT, control_rate=300.0)
    with pytest.raises(ValueError, match="multiple"):
        laws.p_feedback_law(np.zeros((105, 1)), DT, 1.0)
    with pytest.raises(ValueError, match="control samples"):
        laws.simulate_sampled(plant, laws.SampledLaw(law.feedback, law.feedforward[:-1]), r, DT)


def test_float32_stays_float32():
    r = jnp.zeros((201, 1), jnp.float32)
    plant = lqt.systems.single_integrator(1.0, dtype=jnp.float32)
    s = laws.simulate_sampled(plant, laws.p_feedback_law(r, DT, 2.0), r, DT)
    assert s.z.dtype == s.v.dtype == s.e.dtype == jnp.float32


# ----------------------------------------------------------------------------- measures


def test_sign_changes_hysteresis():
    e = np.array([0.0, 0.5, 2.0, 0.5, -0.5, 0.5, -2.0, -0.5, 2.0, 0.0])
    assert metrics.sign_changes(e, 1.0) == 2  # +2 -> -2 -> +2; the ±0.5 wiggles do not count
    assert metrics.sign_changes(e, 0.1) == 4  # + - + - + with the ±0.5 swings
    assert metrics.sign_changes(np.zeros(5), 0.1) == 0


def test_corner_oscillations_and_sawtooth_metrics():
    t = DT * np.arange(4001)
    r = np.asarray(refs.sawtooth(DT, 4000, slope=0.5, amplitude=0.5, lead_in=0.5))[:, 0]
    lag = 0.02 * np.sign(np.gradient(r, t))  # a P-like lag that flips at the corner (1.5 s)
    ring = 0.01 * np.exp(-5 * (t - 1.5)) * np.sin(40 * (t - 1.5)) * (t >= 1.5)
    m = metrics.sawtooth_metrics(t, r, lag + ring, [1.5], threshold=1e-3, margin=0.3)
    assert m["ramp_error_rising"] == pytest.approx(0.02)
    assert m["ramp_error_falling"] == pytest.approx(-0.02, abs=2e-4)
    assert m["sign_changes_per_corner"] == [1]
    m2 = metrics.sawtooth_metrics(t, r, ring, [1.5], threshold=1e-3, margin=0.3)
    assert m2["sign_changes_max"] > 3
    assert m2["corner_error_peak"] == pytest.approx(np.abs(ring).max())


def test_path_deviation():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    pts = np.array([[0.5, 0.2], [1.3, 0.5], [2.0, 2.0], [0.9, 0.1]])
    np.testing.assert_allclose(metrics.path_deviation(pts, square),
                               [0.2, 0.3, math.sqrt(2.0), 0.1], atol=1e-12)


def test_blend_lines_are_the_splines_lines():
    wp = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [2.0, 1.0]])
    a, n = 4.0, 4000
    lines = np.asarray(baselines.blend_lines(wp, a, DT, n, speed=1.0))
    spline = baselines.parabolic_blend(wp, a, DT, n, speed=1.0)
    plan = baselines.blend_plan(wp, a, speed=1.0)
    t = DT * np.arange(n + 1)
    # outside the blends the spline is its lines; the lines pass the vias at the via times
    windows = [(plan.via_times[k] - 0.5 * plan.blend_times[k].max() - 2 * DT,
                plan.via_times[k] + 0.5 * plan.blend_times[k].max() + 2 * DT)
               for k in range(1, 3)]
    windows += [(0.0, plan.blend_times[0].max() + 2 * DT),
                (plan.via_times[-1] - plan.blend_times[-1].max() - 2 * DT, 9.0)]
    out = ~np.any([(t >= lo) & (t <= hi) for lo, hi in windows], axis=0)
    np.testing.assert_allclose(lines[out], np.asarray(spline.q)[out], atol=1e-9)
    for k in (1, 2):
        np.testing.assert_allclose(lines[round(plan.via_times[k] / DT)], wp[k], atol=1e-9)
    np.testing.assert_allclose(lines[-1], wp[-1])


# ----------------------------------------------------------------------------- plotting


def test_plotting_is_lazy():
    code = ("import sys, lqtjax, lqtjax.laws, lqtjax.paper.plotting; "
            "print('matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_plots_write_pngs(tmp_path):
    t = DT * np.arange(101)
    xy = np.stack([t, t**2], -1)
    paths = [
        plotting.plot_xy({"a": xy, "b": xy + 0.1}, tmp_path / "xy.png", title="x",
                         marks={"corner": xy[50]}),
        plotting.plot_controls(t, xy, tmp_path / "u.png", events=[0.05]),
        plotting.plot_joint_tracking(t, t, t**2, tmp_path / "sub" / "j.png", corners=[0.05],
                                     window=(0.0, 0.08)),
        plotting.plot_xy_paths(np.stack([xy, xy * 2]), np.stack([xy, xy]), tmp_path / "p.png"),
    ]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(f.name for f in tmp_path.rglob("*") if f.is_file()) == [
        "j.png", "p.png", "u.png", "xy.png"]  # no temporary files left behind
    with pytest.raises(ValueError, match="shape"):
        plotting.plot_xy_paths(np.zeros((3, 4)), path=tmp_path / "bad.png")
    with pytest.raises(ValueError, match="path"):
        plotting.plot_xy_paths(np.stack([xy]))
