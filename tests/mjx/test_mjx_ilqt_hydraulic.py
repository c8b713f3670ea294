"""iLQT on the MJX hydraulic arm (lqtjax/mjx/ilqt.py, hydraulic part): the step against the
plant's own rollout (``mp.rollout`` of the same held valve commands, open loop), the warm start
against the closed-loop rollout of the §6 law it comes from, the holding pressure against C
MuJoCo, bad input; long: ``lqt.ilqt`` through the step checked by ``jax.grad`` of the true cost
through ``mp.rollout`` (an independent path to the same cost)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import lqtjax as lqt
from lqtjax.core import ilqt as I
from lqtjax.mjx import control as mc
from lqtjax.mjx import ilqt as mi
from lqtjax.mjx import plants as mp

PERIOD, N = 0.003, 12  # 3 plant steps of 1 ms per command
N_SUB = 3
PLANT = mp.hydraulic_plant("hydraulic_arm", site=None, u_max=0.6)
FREE = mp.hydraulic_plant("hydraulic_arm", site=None)  # no valve limit
ROLL = jax.jit(mp.rollout)  # shares its compiles with hydraulic_warm_start's
STEP = jax.jit(mi.hydraulic_step(PLANT, PERIOD))


def _state(ro):
    """The rollout's states ``[q; q'; p_L]`` at the controller samples ``(N+1, 9)``."""
    return np.concatenate([ro.q, ro.qd, ro.actuator], -1)[::N_SUB]


def _open_loop(plant, v, q0, qd0, p0):
    """``mp.rollout`` with zero gains: the valve commands ``v (N, 3)`` held per period."""
    ff = jnp.concatenate([v, v[-1:]])
    ctrl = mp.AffineController(jnp.zeros((N + 1, 3, 3)), ff, PERIOD)
    return _state(ROLL(plant, ctrl, q0, qd0, p0))


def _replay(step, x0, v):
    xs = [jnp.asarray(x0)]
    for vk in v:
        xs.append(step(xs[-1], vk))
    return np.stack(xs)


def _close(got, want):
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max())


def test_step_equals_the_plants_rollout():
    """Random valve commands beyond the 0.6 limit, a moving start off the holding pressure:
    the step (clipped) against the plant's rollout (saturate=False: the long test)."""
    rng = np.random.default_rng(3)
    v = jnp.asarray(rng.uniform(-1.0, 1.0, (N, 3)))
    q0, qd0 = jnp.array([0.2, 0.5, -0.6]), jnp.array([0.3, -0.2, 0.4])
    p0 = jnp.array([5.0, 40.0, -60.0])
    x0 = mi.hydraulic_state(PLANT, q0, qd0, p0)
    np.testing.assert_array_equal(x0, np.concatenate([q0, qd0, p0]))
    want = _open_loop(PLANT, v, q0, qd0, p0)
    _close(_replay(STEP, x0, v), want)


def test_warm_start_reproduces_the_law_rollout():
    """The (41)-(43) law's commands in its MJX rollout, replayed open loop, give that rollout;
    they are its ``clip(-Kp q_k + f_k)`` at the samples."""
    t = PLANT.dt * np.arange(N * N_SUB + 1)
    r = np.stack([0.4 * t + 0.1, 0.3 + 0.2 * np.sin(20 * t), -0.5 - 8.0 * t], -1)
    ctrl = mc.servo_controller(PLANT, r, mp.TR400_JOINTS, "lqt_simplified", period=PERIOD)
    q0 = jnp.asarray(r[0])
    v0 = mi.hydraulic_warm_start(PLANT, ctrl, q0)
    assert v0.shape == (N, 3)
    ro = ROLL(PLANT, ctrl, q0, None, None)  # the call of hydraulic_warm_start: one compile
    x = _state(ro)
    demand = np.einsum("kij,kj->ki", ctrl.gains[:N], x[:N, :3]) + ctrl.feedforward[:N]
    assert np.abs(demand).max() > PLANT.u_max  # the clip is exercised
    np.testing.assert_allclose(v0, np.clip(demand, -0.6, 0.6), rtol=1e-12, atol=1e-12)
    x0 = mi.hydraulic_state(PLANT, q0)
    _close(_replay(STEP, x0, v0), x)


def test_holding_pressure_and_output():
    """hydraulic_state's default pressure holds the arm: C MuJoCo's qacc under tau = D_m p is 0;
    batched states; joint_output [I 0 0]; valve_limits."""
    q = np.array([[0.1, 0.7, -0.9], [0.0, -0.3, 0.4]])
    x = np.asarray(mi.hydraulic_state(PLANT, q))
    assert x.shape == (2, 9)
    m = mp.load_model("hydraulic_arm")
    d = mujoco.MjData(m)
    for xi in x:
        d.qpos[:], d.qvel[:] = xi[:3], xi[3:6]
        d.qfrc_applied[:] = np.asarray(PLANT.params.D_m) * xi[6:]
        mujoco.mj_forward(m, d)
        assert np.abs(d.qacc).max() < 1e-9 * np.abs(xi[6:]).max()
    np.testing.assert_array_equal(mi.joint_output(PLANT), np.eye(3, 9))
    lo, hi = mi.valve_limits(PLANT)
    np.testing.assert_array_equal(hi, [0.6] * 3)
    np.testing.assert_array_equal(lo, -hi)
    assert mi.valve_limits(FREE) is None


def test_bad_input():
    ct = mp.computed_torque_plant("two_link", site=None)
    with pytest.raises(ValueError, match=r"plant must be a lqtjax\.mjx\.plants\.hydraulic_plant"):
        mi.hydraulic_step(ct)
    with pytest.raises(ValueError, match="multiple of the plant step"):
        mi.hydraulic_step(PLANT, 0.0025)
    step = mi.hydraulic_step(PLANT)
    with pytest.raises(ValueError, match=r"x must have shape \(9,\).*got \(6,\) and \(3,\)"):
        jax.eval_shape(step, jnp.zeros(6), jnp.zeros(3))
    with pytest.raises(ValueError, match=r"u \(3,\) \(valve commands\), got \(9,\) and \(2,\)"):
        step(jnp.zeros(9), jnp.zeros(2))
    with pytest.raises(ValueError, match=r"x must have shape \(9,\)"):
        lqt.ilqt(step, lqt.Weights(1.0, 1.0), jnp.zeros((4, 3)), jnp.zeros(6), jnp.zeros((3, 3)),
                 output=jnp.eye(3, 6))
    with pytest.raises(ValueError, match=r"q must have shape \(\.\.\., 3\)"):
        mi.hydraulic_state(PLANT, np.zeros(2))
    with pytest.raises(ValueError, match="pressure must have the shape of q"):
        mi.hydraulic_state(PLANT, np.zeros(3), pressure=np.zeros(2))
    with pytest.raises(TypeError, match="controller must be an AffineController"):
        mi.hydraulic_warm_start(PLANT, np.zeros((N + 1, 3)), np.zeros(3))
    with pytest.raises(ValueError, match="plant must be"):
        mi.valve_limits(ct)


def _true_cost(plant, W, r, q0):
    """J(v) of ``lqt.ilqt``'s definition through ``mp.rollout`` (open loop, clipped valve)."""
    def J(v):
        ff = jnp.concatenate([v, v[-1:]])
        ctrl = mp.AffineController(jnp.zeros((N + 1, 3, 3)), ff, PERIOD)
        e = mp.rollout(plant, ctrl, q0).q[::N_SUB] - r
        return 0.5 * (jnp.sum(W.Q * e[:-1] ** 2) + jnp.sum(W.P * v**2))

    return J


@pytest.mark.long  # several minutes cold on a loaded 2-core CPU (ilqt's MJX compiles)
def test_ilqt_on_the_hydraulic_arm():
    """From the (41)-(43) warm start, with and without valve limits: status 0, the cost below
    the warm start's and equal to the rollout's; without limits the gradient of the rollout's
    cost vanishes (relative to the warm start's); with them every input is in the box and the
    projected gradient vanishes; the unclipped step (saturate=False) meets the clipped plant's
    rollout there; float32 gives float32 near the float64 optimum."""
    t = PLANT.dt * np.arange(N * N_SUB + 1)
    r = np.stack([0.1 + 2.0 * t, 0.3 + 0.1 * np.sin(30 * t), -0.5 - 6.0 * t], -1)
    kp = jnp.asarray([s.kp for s in mp.TR400_JOINTS])
    W = lqt.Weights(Q=PERIOD * kp**2, P=PERIOD * jnp.ones(3), S=None)
    rc, q0 = jnp.asarray(r[::N_SUB]), jnp.asarray(r[0])
    x0 = mi.hydraulic_state(PLANT, q0)
    D = mi.joint_output(PLANT)
    free_step = mi.hydraulic_step(FREE, PERIOD)
    sols = {}
    for plant, limits in ((FREE, None), (PLANT, mi.valve_limits(PLANT))):
        ctrl = mc.servo_controller(plant, r, mp.TR400_JOINTS, "lqt_simplified", period=PERIOD)
        v0 = mi.hydraulic_warm_start(plant, ctrl, q0)
        step = free_step if limits is None else mi.hydraulic_step(plant, PERIOD, saturate=False)
        sol = sols[plant.u_max] = lqt.ilqt(step, W, rc, x0, v0, output=D, u_limits=limits)
        assert int(sol.status) == I.CONVERGED, sol.status
        # the gradient through the plant without the clip (every iterate is inside the box;
        # at a limit the clip's derivative is JAX's tie value 0.5, not the one-sided 1)
        J = jax.jit(jax.value_and_grad(_true_cost(FREE, W, rc, q0)))
        J0, g0 = J(v0)
        J1, g1 = J(sol.u)
        assert float(J1) < float(J0)
        np.testing.assert_allclose(float(J1), float(sol.cost), rtol=1e-10)
        np.testing.assert_allclose(float(jax.jit(_true_cost(plant, W, rc, q0))(sol.u)),
                                   float(sol.cost), rtol=1e-10)  # the clipped plant agrees
        if limits is None:
            assert float(jnp.linalg.norm(g1)) < 1e-6 * float(jnp.linalg.norm(g0))
        else:
            u = np.asarray(sol.u)
            assert np.all(np.abs(u) <= plant.u_max)
            assert np.any(np.isclose(np.abs(u), plant.u_max))  # a limit is active
            g = np.asarray(g1)
            proj = np.where((u >= plant.u_max) & (g < 0) | (u <= -plant.u_max) & (g > 0), 0, g)
            assert np.linalg.norm(proj) < 1e-6 * float(jnp.linalg.norm(g0))
    f32 = lambda a: None if a is None else jnp.asarray(a, jnp.float32)  # noqa: E731
    s32 = lqt.ilqt(free_step, lqt.Weights(*map(f32, W)), f32(rc), f32(x0), f32(v0),
                   output=f32(D))
    assert s32.u.dtype == jnp.float32 and int(s32.status) in (I.CONVERGED, I.MAX_ITER)
    np.testing.assert_allclose(float(s32.cost), float(sols[None].cost), rtol=1e-3)
