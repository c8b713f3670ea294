"""MJX plants against independent linear references (scipy), mjx.step, finite differences."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.integrate as si
import scipy.linalg as sl

from lqtjax.mjx import models as mjx_models
from lqtjax.mjx import plants as mp
from lqtjax.plants import systems

DT = 1e-3
KP, KD = 100.0, 20.0  # the paper's 10 rad/s closed loop (q11 = 1e4, p11 = 1)
PD = np.array([[-KP, 0.0, -KD, 0.0], [0.0, -KP, 0.0, -KD]])
rollout = jax.jit(mp.rollout)  # one jitted function: repeated shapes hit the cache


def _joint_ref(t):
    """A smooth joint reference, its velocity and acceleration, each ``(len(t), 2)``."""
    t = np.asarray(t)
    r = np.stack([0.3 + 0.2 * np.sin(2 * t), 1.0 + 0.1 * np.cos(3 * t)], -1)
    rd = np.stack([0.4 * np.cos(2 * t), -0.3 * np.sin(3 * t)], -1)
    rdd = np.stack([-0.8 * np.sin(2 * t), -0.9 * np.cos(3 * t)], -1)
    return r, rd, rdd


def _pd_controller(n, gains=PD, t=None, period=DT):
    """PD feedback plus acceleration feedforward of ``_joint_ref``: u = rdd + kp (r - q) + ..."""
    t = period * np.arange(n + 1) if t is None else t
    r, rd, rdd = _joint_ref(t)
    ff = rdd - np.einsum("mn,kn->km", gains, np.concatenate([r, rd], -1))
    return mp.AffineController(
        jnp.broadcast_to(jnp.asarray(gains), (n + 1, *gains.shape)), jnp.asarray(ff), period
    )


@pytest.fixture(scope="module")
def two_link():
    return mp.computed_torque_plant("two_link", dt=DT)


@pytest.fixture(scope="module")
def joint_run(two_link):
    ctrl = _pd_controller(1000)
    x0 = np.array([0.35, 0.95, 0.4, 0.0])
    return ctrl, x0, rollout(two_link, ctrl, x0[:2], x0[2:])


def test_joint_computed_torque_is_the_double_integrator(joint_run):
    ctrl, x0, out = joint_run
    n = ctrl.gains.shape[0] - 1
    assert out.q.shape == out.qd.shape == out.tau.shape == out.u.shape == (n + 1, 2)
    assert out.p.shape == (n + 1, 3) and out.pressure is None and out.q.dtype == jnp.float64
    np.testing.assert_allclose(out.t, DT * np.arange(n + 1), rtol=1e-12)
    # (a) the ideal loop discretised as MuJoCo integrates it (semi-implicit Euler, ZOH u): exact.
    x, qs = x0.copy(), [x0[:2]]
    for k in range(n):
        u = PD @ x + np.asarray(ctrl.feedforward[k])
        v = x[2:] + DT * u
        x = np.concatenate([x[:2] + DT * v, v])
        qs.append(x[:2])
    scale = np.max(np.abs(out.q))
    np.testing.assert_allclose(out.q, np.array(qs), rtol=0, atol=1e-10 * scale)
    # (b) the continuous-time ideal closed loop: O(dt) apart (Euler + zero-order hold).
    a = np.block([[np.zeros((2, 2)), np.eye(2)], [PD]])

    def rhs(t, x):
        r, rd, rdd = _joint_ref(t)
        return a @ x + np.concatenate([np.zeros(2), rdd + KP * r + KD * rd])

    ideal = si.solve_ivp(
        rhs, (0, out.t[-1]), x0, t_eval=np.asarray(out.t), rtol=1e-12, atol=1e-12, method="DOP853"
    ).y.T
    err = np.max(np.abs(out.q - ideal[:, :2])) / scale
    assert err < 0.5 * DT, err  # 8.2e-4, 4.1e-4, 2.0e-4 at dt = 2, 1, 0.5 ms: first order


def test_rollout_step_matches_mjx_step(two_link, joint_run):
    """Replaying the rollout's torques through mjx.step gives the same trajectory."""
    _, x0, out = joint_run
    m, d0 = two_link.model, two_link.data.replace(qpos=x0[:2], qvel=x0[2:])

    def step(d, tau):
        d = mp.mjx.step(m, d.replace(qfrc_applied=tau))
        return d, (d.qpos, d.qvel)

    _, (q, qd) = jax.jit(lambda d, tau: jax.lax.scan(step, d, tau))(d0, out.tau[:-1])
    np.testing.assert_allclose(q, out.q[1:], rtol=0, atol=1e-11)
    np.testing.assert_allclose(qd, out.qd[1:], rtol=0, atol=1e-10)


def test_user_model_with_joint_limit_matches_mjx_step():
    """A user MJCF whose elbow hits a limit: the constraint solver path equals mjx.step (its
    while_loop rules out jax.grad; jax.jvp still works)."""
    xml = mjx_models.two_link_arm_xml().replace(
        '<joint name="elbow" axis="0 0 1"/>',
        '<joint name="elbow" axis="0 0 1" limited="true" range="0.5 1.2"/>',
    )
    plant = mp.computed_torque_plant(xml, site=None)
    assert plant.constrained
    n = 300
    ctrl = mp.AffineController(
        jnp.broadcast_to(jnp.asarray(PD), (n + 1, 2, 4)),
        jnp.broadcast_to(KP * jnp.array([0.3, 1.5]), (n + 1, 2)),
        DT,
    )
    q0 = jnp.array([0.3, 1.0])
    out = rollout(plant, ctrl, q0)
    assert out.p is None and np.max(out.q[:, 1]) < 1.25  # pushed to 1.5, stopped at 1.2 (soft)

    def step(d, tau):
        d = mp.mjx.step(plant.model, d.replace(qfrc_applied=tau))
        return d, d.qpos

    _, q = jax.jit(lambda d, tau: jax.lax.scan(step, d, tau))(
        plant.data.replace(qpos=q0), out.tau[:-1]
    )
    np.testing.assert_allclose(q, out.q[1:], rtol=0, atol=1e-10)


def test_task_space_circle_follows_ideal_loop():
    plant = mp.computed_torque_plant("two_link", space="task", dt=DT)
    n, rho, w, c = 1000, 0.1, 2.0, np.array([0.0, 0.75])
    t = DT * np.arange(n + 1)
    r = c + rho * np.stack([np.cos(w * t), np.sin(w * t)], -1)
    rd = rho * w * np.stack([-np.sin(w * t), np.cos(w * t)], -1)
    ff = -(w**2) * (r - c) + KP * r + KD * rd
    ctrl = mp.AffineController(jnp.broadcast_to(jnp.asarray(PD), (n + 1, 2, 4)), ff, DT)
    out = rollout(plant, ctrl, mjx_models.two_link_ik(r[0]))
    # ideal: e = p - r obeys e'' + KD e' + KP e = 0, e(0) = 0, e'(0) = -r'(0)
    a = np.array([[0.0, 1.0], [-KP, -KD]])
    e = np.stack([(sl.expm(a * tk) @ np.array([0.0, 1.0])) for tk in t])[:, 0]
    ideal = r - e[:, None] * rd[0]
    # Euler error O(dt): 1.4e-4 m (7e-4 of the diameter) during the start-up transient at
    # dt = 1 ms, 7.1e-5 m at 0.5 ms
    assert np.max(np.abs(out.p[:, :2] - ideal)) < 1e-3 * (2 * rho)
    np.testing.assert_allclose(out.p[:, 2], 0.0, atol=1e-12)


def test_site_bias_acceleration_matches_mj_jacdot():
    m = mp.load_model("hydraulic_arm")  # 3-D, two joint-axis directions
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    d.qpos[:], d.qvel[:] = rng.normal(size=m.nv), rng.normal(size=m.nv)
    mujoco.mj_forward(m, d)
    jdot = np.zeros((3, m.nv))
    mujoco.mj_jacDot(m, d, jdot, None, d.site_xpos[0], m.site_bodyid[0])
    plant = mp.computed_torque_plant(m, site="ee")
    q, qd = jnp.array(d.qpos), jnp.array(d.qvel)
    dx = jax.jit(mp._forward)(plant.model, plant.data, q, qd)
    got = mp._site_bias_acc(plant.model, dx, plant.site, qd)
    np.testing.assert_allclose(got, jdot @ d.qvel, rtol=1e-10, atol=1e-12)


def test_hydraulic_hinge_is_the_third_order_model():
    inertia, wh, zeta, k = 2.0, 50.0, 0.35, 1.5
    params = mp.hydraulic_params(wh, zeta, k, inertia, displacement=0.01)
    np.testing.assert_allclose(mp.third_order_params(params, inertia), (wh, zeta, k), rtol=1e-12)
    np.testing.assert_allclose(
        systems.load_pressure_to_servo(inertia, params.C, params.D, params.B, params.D_m),
        (wh, zeta, k),
        rtol=1e-12,
    )
    plant = mp.hydraulic_plant(
        mjx_models.hydraulic_hinge_xml(inertia), params, site=None, measurement="full", dt=DT
    )
    kp, step, period, nc = 18.5 / k, 0.2, 1e-2, 100  # 100 Hz sampling as on the TR400
    gains = np.array([[-kp, -0.02, -5e-4]])  # P on z1 plus small z2, z3 feedback, (1, 3)
    ctrl = mp.AffineController(
        jnp.broadcast_to(jnp.asarray(gains), (nc + 1, 1, 3)),
        jnp.full((nc + 1, 1), kp * step),
        period,
    )
    out = rollout(plant, ctrl, jnp.zeros(1))
    # reference: (7)-(9), exact discretisation over dt, the valve command held over the period
    a = np.array([[0, 1, 0], [0, 0, 1], [0, -(wh**2), -2 * zeta * wh]])
    aug = np.zeros((4, 4))
    aug[:3, :3], aug[2, 3] = a, k * wh**2
    e = sl.expm(aug * DT)
    z, zs = np.zeros(3), [np.zeros(3)]
    for _ in range(nc):
        v = gains[0] @ z + kp * step
        for _ in range(round(period / DT)):
            z = e[:3, :3] @ z + e[:3, 3] * v
            zs.append(z)
    zs = np.array(zs)
    assert np.max(np.abs(out.q[:, 0] - zs[:, 0])) < 1e-3 * step
    # velocities are staggered by half a step in semi-implicit Euler: O(dt) looser
    assert np.max(np.abs(out.qd[:, 0] - zs[:, 1])) < 3e-2 * np.max(np.abs(zs[:, 1]))
    np.testing.assert_allclose(out.tau, 0.01 * out.pressure, rtol=1e-12)
    assert abs(out.q[-1, 0] - step) < 1e-3 * step  # type-1 loop: no steady-state error


def test_hydraulic_arm_holds_and_saturates():
    plant = mp.hydraulic_plant(u_max=0.3, payload=2.0)
    nc, kp, k = 150, 12.0, mp.TR400_SERVOS[2][0]  # k: the waist servo's velocity gain K
    q0 = jnp.array([0.0, 0.3, 0.4])
    step = 0.5 * k / 1.5  # about 1 s of saturated slew for any K
    target = q0 + jnp.array([step, 0.0, 0.0])  # waist step, shoulder/elbow hold against gravity
    ctrl = mp.AffineController(
        jnp.broadcast_to(-kp * jnp.eye(3), (nc + 1, 3, 3)),
        jnp.broadcast_to(kp * target, (nc + 1, 3)),
        1e-2,
    )
    out = rollout(plant, ctrl, q0)
    assert out.pressure.shape == out.u.shape == (nc * 10 + 1, 3)
    assert np.max(np.abs(out.u)) <= 0.3 + 1e-12 and np.isclose(np.max(np.abs(out.u)), 0.3)
    # default initial pressures hold the arm: no acceleration in the first millisecond
    np.testing.assert_allclose(out.qd[1, 1:], 0.0, atol=1e-9)
    np.testing.assert_allclose(out.tau[0], plant.params.D_m * out.pressure[0], rtol=1e-12)
    # the waist slews at the saturated speed K u_max (0.3 rad/s for K = 1), then settles
    slew = (out.q[800, 0] - out.q[200, 0]) / 0.6
    assert abs(slew - k * 0.3) < 0.01 * k * 0.3, slew
    assert abs(out.q[-1, 0] - target[0]) < 0.01 and np.max(np.abs(out.q[:, 1:] - q0[1:])) < 0.05


def _mass_and_bias(m, q, qd):
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = q, qd
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return full, d.qfrc_bias.copy()


def test_payload_mismatch(joint_run):
    xml_model = mujoco.MjModel.from_xml_string(mjx_models.two_link_arm_xml(payload=0.8))
    edited = mp.with_payload("two_link", 0.8)
    for q in ([0.3, 1.0], [-1.2, 2.0]):
        want, got = (
            _mass_and_bias(xml_model, q, [0.7, -0.4]),
            _mass_and_bias(edited, q, [0.7, -0.4]),
        )
        np.testing.assert_allclose(got[0], want[0], rtol=1e-8)
        np.testing.assert_allclose(got[1], want[1], rtol=1e-8)
    plant = mp.computed_torque_plant("two_link", payload=0.8)
    assert plant.model.body_mass[2] == pytest.approx(plant.nominal.body_mass[2] + 0.8)
    ctrl, x0, matched = joint_run
    out = rollout(plant, ctrl, x0[:2], x0[2:])
    # the law uses the nominal (payload-free) model ...
    m_nom, c_nom = _mass_and_bias(mp.load_model("two_link"), x0[:2], x0[2:])
    np.testing.assert_allclose(out.tau[0], m_nom @ out.u[0] + c_nom, rtol=1e-10)
    # ... so the heavier plant lags the double integrator
    assert 1e-3 < np.max(np.abs(out.q - matched.q)) < 0.1


def test_value_errors(two_link):
    ctrl = _pd_controller(10)
    with pytest.raises(ValueError, match="integer multiple"):
        mp.rollout(two_link, mp.AffineController(ctrl.gains, ctrl.feedforward, 1.5e-3), [0, 1])
    with pytest.raises(ValueError, match=r"gains must have shape \(Nc\+1, 2, 4\)"):
        mp.rollout(
            two_link, mp.AffineController(ctrl.gains[:, :, :3], ctrl.feedforward, DT), [0, 1]
        )
    with pytest.raises(ValueError, match="feedforward"):
        mp.rollout(two_link, mp.AffineController(ctrl.gains, ctrl.feedforward[:, :1], DT), [0, 1])
    with pytest.raises(ValueError, match="q0 must have shape"):
        mp.rollout(two_link, ctrl, [0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match="no site named 'tool'"):
        mp.computed_torque_plant("two_link", site="tool")
    with pytest.raises(ValueError, match="needs an end-effector site"):
        mp.computed_torque_plant("two_link", space="task", site=None)
    with pytest.raises(ValueError, match="space must be"):
        mp.computed_torque_plant("two_link", space="cartesian")
    with pytest.raises(ValueError, match="model must be"):
        mp.computed_torque_plant("no_such_arm")
    with pytest.raises(ValueError, match="payload needs the site"):
        mp.computed_torque_plant("two_link", site=None, payload=1.0)
    with pytest.raises(ValueError, match="nominal model"):
        mp.computed_torque_plant("two_link", nominal="hydraulic_arm")
    hyd = mp.hydraulic_plant()
    with pytest.raises(ValueError, match=r"gains must have shape \(Nc\+1, 3, 3\)"):
        mp.rollout(hyd, ctrl, jnp.zeros(3))


@pytest.mark.slow
def test_grad_and_jvp_match_finite_differences(two_link):
    n = 300
    t = DT * np.arange(n + 1)
    r, _, _ = _joint_ref(t)
    base = PD / KP  # u = kp (r - q) - (kd/kp) kp q'

    def loss(kp):
        ctrl = mp.AffineController(
            jnp.broadcast_to(kp * base, (n + 1, 2, 4)), -kp * jnp.asarray(r) @ base[:, :2].T, DT
        )
        out = mp.rollout(two_link, ctrl, r[0] + 0.05)
        return jnp.mean(jnp.sum((out.q - r) ** 2, -1))

    kp, eps = 50.0, 1e-3
    jvp = jax.jit(lambda k: jax.jvp(loss, (k,), (1.0,)))  # its primal gives the differences
    fd = (jvp(kp + eps)[0] - jvp(kp - eps)[0]) / (2 * eps)
    g = jax.jit(jax.grad(loss))(kp)
    _, tangent = jvp(kp)
    np.testing.assert_allclose(g, fd, rtol=1e-4)
    np.testing.assert_allclose(tangent, fd, rtol=1e-4)
    assert abs(fd) > 1e-7  # not a vacuous zero


def test_vmap_over_controllers_and_states_equals_loop(two_link, joint_run):
    ctrl0, _, _ = joint_run
    scales = jnp.array([0.5, 1.0, 2.0])
    batch = jax.tree.map(lambda a: jnp.stack([s * a for s in scales]), ctrl0)
    q0s = jnp.array([[0.35, 0.95], [0.2, 1.2], [0.5, 0.8]])
    outs = jax.jit(jax.vmap(mp.rollout, in_axes=(None, 0, 0)))(two_link, batch, q0s)
    assert outs.q.shape == (3, 1001, 2)
    for i in range(3):
        one = rollout(two_link, jax.tree.map(lambda a, i=i: a[i], batch), q0s[i])
        np.testing.assert_allclose(outs.q[i], one.q, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(outs.tau[i], one.tau, rtol=1e-10, atol=1e-10)


def test_float32_follows_the_x64_flag(joint_run):
    ctrl64, x0, out64 = joint_run
    with jax.enable_x64(False):
        plant = mp.computed_torque_plant("two_link", dt=DT)
        ctrl = jax.tree.map(lambda a: jnp.asarray(a, jnp.float32), ctrl64)
        out = jax.jit(mp.rollout)(plant, ctrl, x0[:2].astype(np.float32), x0[2:].astype(np.float32))
        assert out.q.dtype == out.tau.dtype == out.t.dtype == jnp.float32
    np.testing.assert_allclose(out.q, out64.q, atol=1e-4)


def test_helpers():
    q = mjx_models.two_link_ik(np.array([0.3, 0.8]))
    m = mp.load_model("two_link")
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(q)
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.site_xpos[0, :2], [0.3, 0.8], atol=1e-12)
    g = np.random.default_rng(0).normal(size=(5, 2, 4))
    x, u = np.ones((5, 4)), np.zeros((5, 2))
    ctrl = mp.AffineController.from_trajectory(g, x, u, DT)
    np.testing.assert_allclose(np.einsum("kmn,kn->km", g, x) + ctrl.feedforward, u, atol=1e-12)
    np.testing.assert_allclose(mp.joint_inertia("hydraulic_hinge"), [1.0])


def test_angle_unit_and_the_degree_range_warning(tmp_path):
    """MuJoCo's default angle unit for MJCF is degrees; URDF and the built-ins give None."""
    from lqtjax.mjx import load

    body = ('<worldbody><body><joint name="j" type="hinge" range="-90 90" limited="true"/>'
            '<geom type="sphere" size="0.1" mass="1"/></body></worldbody>')
    mjcf = f"<mujoco>{body}</mujoco>"
    assert load.angle_unit(mjcf) == "degree"
    assert load.angle_unit(f'<mujoco><compiler angle="radian"/>{body}</mujoco>') == "radian"
    (tmp_path / "a.urdf").write_text("<robot name='r'><link name='l'/></robot>")
    assert load.angle_unit(tmp_path / "a.urdf") is None and load.angle_unit("two_link") is None
    m = load.load_model(mjcf, warn=False)  # +-90 deg = +-1.57 rad: references of 2 rad are near
    assert load.degree_range_warning(m, "degree", np.full((1, 5, 1), 2.0)) is None
    far = load.degree_range_warning(m, "degree", np.full((1, 5, 1), 5.0))
    assert far is not None and "joint 'j'" in far
    assert load.degree_range_warning(m, "radian", np.full((1, 5, 1), 5.0)) is None
