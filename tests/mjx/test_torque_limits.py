"""Hard torque limits (lqtjax.mjx.torque_limits) and the per-step bounds of lqtjax.constrained they
use: against the dense interior-point QP of test_constrained, and against MuJoCo's own inverse
dynamics (``mujoco.mj_inverse``, C, not MJX) of the planned trajectory."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from test_constrained import TIGHT, _dense_qp, _sine_case, full

import lqtjax as lqt
from lqtjax import constrained as C
from lqtjax.mjx import plants as mp
from lqtjax.mjx import torque_limits as TL

TAU_MAX = np.array([25.0, 6.0])
DT = 0.01


def _time_varying(limits, N):
    """|v| <= 0.5 (as before) and |a| <= 3 + 2 sin(0.7 k): bounds (N+1, 2)."""
    k = np.arange(N + 1)
    hi = np.stack([np.full(N + 1, 0.5), 3.0 + 2.0 * np.sin(0.7 * k)], axis=1)
    return limits._replace(lower=jnp.asarray(-hi), upper=jnp.asarray(hi))


def test_time_varying_bounds_equal_dense_qp():
    system, W, ref, dt, limits = _sine_case()
    N = ref.shape[0] - 1
    tv = _time_varying(limits, N)
    sol = C.solve_constrained(system, W, ref, dt, tv, settings=TIGHT)
    x, u = _dense_qp(system, W, np.asarray(ref), np.zeros(2), dt, tv)
    assert int(sol.status) == C.SOLVED and bool(sol.feasible)
    hi = np.asarray(tv.upper)[:N, 1]
    assert np.any(np.isclose(np.abs(u[:, 0]), hi, rtol=1e-6) & (hi < 2.0))  # a tight step binds
    np.testing.assert_allclose(sol.u[:-1], u, atol=1e-6 * np.abs(u).max())
    np.testing.assert_allclose(sol.x, x, atol=1e-6 * np.abs(x).max())
    # per path: path 0 the time-varying bounds, path 1 the constant ones, in one batched call
    both = jnp.stack([tv.upper, jnp.broadcast_to(limits.upper, tv.upper.shape)])
    sol2 = C.solve_constrained(system, W, jnp.stack([ref, ref]), dt,
                               tv._replace(lower=-both, upper=both), settings=TIGHT)
    const = C.solve_constrained(system, W, ref, dt, limits, settings=TIGHT)
    np.testing.assert_allclose(sol2.u[0], sol.u, atol=1e-6 * np.abs(u).max())
    np.testing.assert_allclose(sol2.u[1], const.u, atol=1e-6 * np.abs(u).max())
    with pytest.raises(ValueError, match=r"limits.upper per step must have shape \(\.\.\., 14 or"):
        C.solve_constrained(system, W, ref, dt, tv._replace(upper=tv.upper[:5]))


@pytest.mark.parametrize("want", [False, True])
def test_torque_box_corners_hold_the_limit(want):
    """Every corner of the box (the extremes of an affine map on it) within (1 - margin) tau_max;
    the box touches that limit; a box 1 % wider would not hold."""
    rng = np.random.default_rng(0)
    A = rng.normal(size=(50, 3, 3))
    M = A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(3)
    b, tau_max, margin = rng.normal(size=(50, 3)) * 3, np.array([5.0, 2.0, 1.0]), 0.05
    Mbar = M.mean(0) if want else np.eye(3)
    demand = rng.normal(size=(50, 3)) * 4 if want else None
    lo, hi = (np.asarray(a) for a in TL.torque_box(jnp.asarray(M), jnp.asarray(b),
                                                      jnp.asarray(Mbar), jnp.asarray(tau_max),
                                                      margin, demand))
    corners = np.array(np.meshgrid(*[[0, 1]] * 3)).reshape(3, -1).T  # (8, 3)
    for grow, holds in ((1.0, True), (1.01, False)):
        c, h = (lo + hi) / 2, grow * (hi - lo) / 2
        z = c[:, None] + (2 * corners[None] - 1) * h[:, None]  # (50, 8, 3) = Mbar u
        u = np.linalg.solve(Mbar, np.swapaxes(z, 1, 2))  # (50, 3, 8)
        r = np.abs(np.swapaxes(M @ u, 1, 2) + b[:, None]) / tau_max
        worst = r.max(axis=(1, 2))
        assert np.all(worst <= (1 - margin) * (1 + 1e-12)) == holds
    np.testing.assert_allclose(worst / 1.01, 1 - margin, rtol=1e-9)  # each box touches


def _inverse_dynamics(x, u):
    """MuJoCo's (C) ``qfrc_inverse`` along states ``x (K, 4)`` and accelerations ``u (K, 2)``."""
    m = lqt.mjx_load.load_model("two_link")
    d = mujoco.MjData(m)
    out = []
    for xk, uk in zip(np.asarray(x), np.asarray(u), strict=True):
        d.qpos[:], d.qvel[:], d.qacc[:] = xk[:2], xk[2:], uk
        mujoco.mj_inverse(m, d)
        out.append(d.qfrc_inverse.copy())
    return np.array(out)


def test_torque_bound_holds_by_inverse_dynamics():
    plant = mp.computed_torque_plant("two_link", space="joint")
    refs = lqt.references.random_waypoint_paths(jax.random.key(5), 2, 4, 2, DT, 120, speed=1.5,
                                                extent=0.8, center=jnp.array([0.3, 1.2]))
    W = lqt.Weights(Q=1e5, P=1.0)
    tp = TL.plan(plant, W, refs, DT, TAU_MAX)
    for i in range(2):  # first the independent check, then the plan's own report
        tau = _inverse_dynamics(tp.x[i, :-1], tp.u[i, :-1])
        ratio = np.abs(tau) / TAU_MAX
        assert ratio.max() <= 1.0 and ratio.max() > 0.8  # held, and used (inner boxes)
        np.testing.assert_allclose(tp.tau[i, :-1], tau, atol=1e-9 * np.abs(tau).max())
    assert np.all(tp.status == TL.WITHIN) and np.all(tp.feasible)
    assert np.all(tp.ratio_unconstrained > 1.3)  # the limits matter on both paths
    # the plan is the ZOH double integrator, starting at the reference, at rest
    Ad, Bd = (np.asarray(a) for a in lqt.zoh(*lqt.systems.double_integrator(2)[:2], DT))
    x, u = np.asarray(tp.x), np.asarray(tp.u)
    np.testing.assert_allclose(x[:, 1:], x[:, :-1] @ Ad.T + u[:, :-1] @ Bd.T, atol=1e-10)
    np.testing.assert_allclose(x[:, 0, :2], refs[:, 0])
    # tracking the plan on the matched MJX arm: at the samples the rollout applies the plan's
    # torque up to the feedback on the small Euler-vs-ZOH drift
    ctrl = TL.controller(tp, DT)
    out = mp.rollout(plant, mp.AffineController(ctrl.gains, ctrl.feedforward[0], DT), x[0, 0, :2])
    n_sub = mp.substeps(DT, plant.dt)
    err = np.abs(np.asarray(out.tau[:-1:n_sub]) - tp.tau[0, :-1]) / TAU_MAX
    assert err.max() < 0.02  # 0.004 measured


@full  # ~30 s on 2 cores: in make test-limits, out of the 15-minute default
def test_infeasible_timing_is_reported_and_a_slower_timing_is_feasible():
    plant = mp.computed_torque_plant("two_link", space="joint")
    # shoulder 1 rad in 0.4 s, rest to rest: |q1''| <= 25 N m / M11 (~2 kg m^2) needs >= 0.57 s
    ref = lqt.references.waypoint_path(jnp.array([[0.0, 1.2], [1.0, 1.2]]), 4.0, DT, 40)
    W = lqt.Weights(Q=1e4, P=1.0)
    fast = TL.plan(plant, W, ref, DT, TAU_MAX, arrival=1e-2)
    assert int(fast.status) == TL.TIMING and not bool(fast.feasible)
    assert TL.status_messages(fast.status) == [TL.STATUS_NAMES[TL.TIMING]]
    slow = TL.plan(plant, W, ref, DT, TAU_MAX, arrival=1e-2, scale=3.0)  # 1.2 s
    assert int(slow.status) == TL.WITHIN and float(slow.ratio) <= 1.0
    np.testing.assert_allclose(slow.x[-1], [1.0, 1.2, 0.0, 0.0], atol=1.01e-2)


def test_bad_input():
    plant = mp.computed_torque_plant("two_link", space="joint")
    ref = jnp.zeros((11, 2))
    W = lqt.Weights(Q=1.0, P=1.0)
    with pytest.raises(ValueError, match="tau_max must be positive and finite"):
        TL.plan(plant, W, ref, DT)  # the two-link model declares no limits
    with pytest.raises(ValueError, match="tau_max must be positive"):
        TL.plan(plant, W, ref, DT, (1.0, -1.0))
    with pytest.raises(ValueError, match=r"reference must have shape \(\.\.\., N\+1, 2\)"):
        TL.plan(plant, W, jnp.zeros((11, 3)), DT, TAU_MAX)
    with pytest.raises(ValueError, match="space='joint'"):
        TL.plan(mp.computed_torque_plant("two_link", space="task"), W, ref, DT, TAU_MAX)
    with pytest.raises(ValueError, match="margin"):
        TL.plan(plant, W, ref, DT, TAU_MAX, margin=1.0)
    with pytest.raises(ValueError, match="box"):
        TL.plan(plant, W, ref, DT, TAU_MAX, box="round")
