"""The MJX pipeline weights -> lqt.solve -> controller -> rollout, against independent references.

Ideal linear loops (lqt.solve itself, scipy matrix exponentials of (7)-(9)), finite differences,
loops of single rollouts. Bad inputs that tests/test_mjx_plants.py already covers (a missing
site, a period that is not a multiple of dt for ``rollout``, controller shapes) are not repeated.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sl

import lqtjax as lqt
from lqtjax import laws
from lqtjax.mjx import control as mc
from lqtjax.mjx import models as mjx_models
from lqtjax.mjx import plants as mp
from lqtjax.paths import references as refs

DT = 1e-3
W5 = lqt.Weights(Q=1e4, P=1.0)  # §5: q = 1e4, p = 1, s = 0
D_PATH = mjx_models.TWO_LINK_PATH  # the §5 "D" in the 2-link workspace (see there)
track = jax.jit(mc.lqt_track, static_argnames=("period", "method", "horizon"))
rollout = jax.jit(mp.rollout)


@pytest.fixture(scope="module")
def task_plant():
    return mp.computed_torque_plant("two_link", space="task", dt=DT)


def _euler_loop(sol, dt):
    """The ideal loop x' = A x + B u, u_k = G_k x_k + f_k held, integrated as MuJoCo does."""
    G, f = np.asarray(sol.G), np.asarray(lqt.feedforward(sol))
    x, xs = np.asarray(sol.x[0]), [np.asarray(sol.x[0])]
    for k in range(G.shape[0] - 1):
        u = G[k] @ x + f[k]
        v = x[2:] + dt * u  # semi-implicit Euler: velocity first,
        x = np.concatenate([x[:2] + dt * v, v])  # then position with the new velocity
        xs.append(x)
    return np.array(xs)


def test_task_space_rollout_reproduces_ideal_linear_loop(task_plant):
    n = 3200  # the motion ends at 3.07 s
    r = refs.lines_and_arcs(DT, n, **D_PATH)
    q0 = mjx_models.two_link_ik(r[0])
    sol, out = track(task_plant, W5, r, q0, period=DT, method="discrete")
    p = np.asarray(out.p[:, :2])
    assert p.shape == sol.y.shape == (n + 1, 2)
    np.testing.assert_allclose(out.p[:, 2], 0.0, atol=1e-12)
    assert np.min(np.abs(np.sin(out.q[:, 1]))) > 0.6  # far from the elbow singularity
    scale = np.ptp(np.asarray(r), axis=0).max()  # 1 m
    err = np.max(np.linalg.norm(p - np.asarray(sol.y), axis=1))
    # Measured at dt = 1 ms (0.5 ms): 4.5e-4 m (2.2e-4) discrete; 6.2e-4 m (3.1e-4) with
    # method="continuous" (not run here, to save a compile): first order in dt. MuJoCo's
    # semi-implicit Euler moves the position with the new velocity, q+ = q + dt q'+, i.e.
    # dt/2 (v+ - v) more per step than the exact zero-order hold: about dt/2 |v| (5e-4 m at
    # 1 m/s) once the velocity has changed; the continuous solution adds the zero-order hold of u
    # over each 1 ms sample. The integration runs in joint coordinates, so in task space the arm
    # is not exactly the Euler-integrated linear loop either (2.1e-4 m, also O(dt)); in joint
    # space it is, to rounding (test_mjx_plants.py::test_joint_computed_torque_is_the_double_
    # integrator; with lqt_track in joint space: 2e-16 rad).
    assert err < 1e-3 * scale, err
    assert np.max(np.linalg.norm(p - _euler_loop(sol, DT)[:, :2], axis=1)) < 3e-4 * scale
    # the controller applies (13): the held u equals the optimal u up to the same O(dt)
    assert np.max(np.abs(np.asarray(out.u - sol.u))) < 0.03 * np.max(np.abs(np.asarray(sol.u)))


def _third_order_loop(servo, ctrl, n_sub):
    """(7)-(9) stepped by its exact matrix exponential under the sampled law v = g z1 + f."""
    w, z, k = servo.omega_h, servo.zeta, servo.K
    aug = np.zeros((4, 4))
    aug[:3, :3] = [[0, 1, 0], [0, 0, 1], [0, -(w**2), -2 * z * w]]
    aug[2, 3] = k * w**2
    e = sl.expm(aug * DT)
    g, f = np.asarray(ctrl.gains[:, 0, 0]), np.asarray(ctrl.feedforward[:, 0])
    zz, out = np.zeros(3), [np.zeros(3)]
    for j in range(len(f) - 1):
        v = g[j] * zz[0] + f[j]
        for _ in range(n_sub):
            zz = e[:3, :3] @ zz + e[:3, 3] * v
            out.append(zz)
    return np.array(out)


@pytest.fixture(scope="module")
def hinge():
    """A rotor of 2 kg m^2 with servo (omega_h, zeta, K) = (50, 0.35, 1.0), D_m = 0.01 m^3/rad:
    hydraulic_params maps (7)-(9) to (5)-(6) as C = -2 zeta omega_h = -35 1/s, D = -omega_h^2
    J / D_m = -5e5, B = K omega_h^2 J / D_m = 5e5 (p_L in Pa, tau = D_m p_L)."""
    servo, inertia = laws.TR400_JOINT1, 2.0
    params = mp.hydraulic_params(servo.omega_h, servo.zeta, servo.K, inertia, displacement=0.01)
    np.testing.assert_allclose(params[:3], (-35.0, -5e5, 5e5), rtol=1e-12)
    plant = mp.hydraulic_plant(mjx_models.hydraulic_hinge_xml(inertia), params, site=None, dt=DT)
    return servo, plant


@pytest.mark.parametrize(
    ("reference", "law"),
    [
        ("step", "p"),  # the P law's code path; the saw-tooth runs the other three
        ("sawtooth", "velocity_ff"),
        ("sawtooth", "lqt_simplified"),
        ("sawtooth", "lqt_full"),
    ],
)
def test_hydraulic_hinge_matches_third_order_model(hinge, reference, law):
    servo, plant = hinge
    n = 3000
    if reference == "step":
        r = jnp.full((n + 1, 1), 0.2).at[:100].set(0.0)
    else:
        r = refs.sawtooth(DT, n, slope=0.5, amplitude=0.5, lead_in=0.2)
    ctrl = mc.servo_controller(plant, r, [servo], law, period=1e-2)
    out = rollout(plant, ctrl, jnp.zeros(1), pressure0=jnp.zeros(1))
    z = _third_order_loop(servo, ctrl, 10)
    scale = float(jnp.max(jnp.abs(r)))
    err = np.max(np.abs(np.asarray(out.q[:, 0]) - z[:, 0]))
    # measured: 2.2e-4 (step), 1.0e-5 (p, lqt_simplified) to 1.4e-4 (lqt_full) of the amplitude
    # (saw-tooth; its P case was dropped: the step case runs that law's code): semi-implicit
    # Euler of the rotor against the exact exponential
    assert err < 1e-3 * scale, err
    assert np.max(np.abs(np.asarray(out.q[:, 0] - r[:, 0]))) > 10 * err  # not vacuous


def _task_loss(task_plant, r, q0):
    def loss(theta):  # theta = [log q_x, log q_y, log p_x, log p_y]
        w = lqt.Weights(Q=jnp.exp(theta[:2]), P=jnp.exp(theta[2:]))
        _, out = mc.lqt_track(task_plant, w, r, q0, period=DT)
        e = out.p[:, :2] - r
        return jnp.mean(jnp.sum(e**2, -1)) + 1e-7 * jnp.mean(jnp.sum(out.u**2, -1))

    return loss


def _check_derivatives(loss, theta, eps=1e-4):
    """Reverse mode (jax.grad) and forward mode (jax.jvp) against central differences along two
    random directions (grad . v and the jvp's tangent against the difference of the primal);
    the differences reuse the jitted jvp's primal output (two compiles in all)."""
    jvp = jax.jit(lambda th, v: jax.jvp(loss, (th,), (v,)))
    dirs = np.random.default_rng(0).normal(size=(2, len(theta)))
    fd = np.array(
        [(jvp(theta + eps * v, v)[0] - jvp(theta - eps * v, v)[0]) / (2 * eps) for v in dirs]
    )
    value, fwd = zip(*(jvp(theta, v) for v in dirs), strict=True)
    g = np.asarray(jax.jit(jax.grad(loss))(theta))
    # every weight matters (grad checked against the differences below)
    assert np.min(np.abs(g)) > 1e-6 * abs(float(value[0])), g
    assert np.min(np.abs(fd)) > 1e-6 * abs(float(value[0]))  # not a vacuous zero
    # measured: 2.7e-9 (computed-torque arm), 4.3e-9 (hydraulic arm) relative to the central
    # differences; grad and jvp agree to 1e-13
    np.testing.assert_allclose(dirs @ g, fd, rtol=1e-4)
    np.testing.assert_allclose(np.array(fwd), fd, rtol=1e-4)


@pytest.mark.slow
def test_task_space_gradient_wrt_weights_matches_finite_differences(task_plant):
    r = refs.lines_and_arcs(DT, 1500, **D_PATH)[800:1101]  # 0.3 s around the corner at 1 s
    q0 = mjx_models.two_link_ik(r[0] + jnp.array([0.01, -0.01]))
    theta = jnp.array([np.log(1e4), np.log(4e3), 0.0, 0.2])
    _check_derivatives(_task_loss(task_plant, r, q0), theta)


def _joint_references(n, dt):
    """A saw-tooth on the waist, smooth motions of shoulder and elbow, ``(n+1, 3)``."""
    t = dt * jnp.arange(n + 1)
    bump = 0.5 * (1 - jnp.cos(2 * jnp.pi * jnp.clip(t / (n * dt), 0, 1)))
    saw = refs.sawtooth(dt, n, slope=0.5, amplitude=0.1, lead_in=0.1)[:, 0]
    return jnp.stack([saw, 0.3 * bump, -0.4 * bump], -1)


@pytest.fixture(scope="module")
def arm():
    return mp.hydraulic_plant("hydraulic_arm", site=None, dt=DT)  # no site: a cheaper compile


@pytest.mark.long  # 170 s; the hydraulic tuning gradient of tests/tuning stays in the default
def test_hydraulic_gradient_wrt_weights_matches_finite_differences(arm):
    r = _joint_references(400, DT)

    def loss(theta):  # theta = [log q_1..3, log p_1..3] of (40); Kp_i = sqrt(q_i / p_i)
        w = lqt.Weights(Q=jnp.exp(theta[:3]), P=jnp.exp(theta[3:]))
        ctrl = mc.servo_controller(arm, r, mp.TR400_JOINTS, "lqt_simplified", weights=w)
        out = mp.rollout(arm, ctrl, r[0])
        return jnp.mean(jnp.sum((out.q - r) ** 2, -1))

    kp = np.array([s.kp for s in mp.TR400_JOINTS])
    theta = jnp.concatenate([jnp.log(kp**2), jnp.array([0.1, -0.1, 0.0])])
    _check_derivatives(loss, theta)


def test_vmap_over_references_equals_loop(task_plant):
    n, shifts = 3200, jnp.array([[0.0, 0.0], [0.05, -0.03], [-0.04, 0.06]])
    rs = refs.lines_and_arcs(DT, n, **D_PATH)[None] + shifts[:, None]
    q0s = mjx_models.two_link_ik(rs[:, 0])

    def one(r, q):
        return mc.lqt_track(task_plant, W5, r, q, period=DT, method="discrete")

    sols, outs = jax.jit(jax.vmap(one))(rs, q0s)
    assert outs.p.shape == (3, n + 1, 3) and sols.G.shape == (3, n + 1, 2, 4)
    for i in range(3):  # the same shapes as the first test: cached
        sol, single = track(task_plant, W5, rs[i], q0s[i], period=DT, method="discrete")
        np.testing.assert_allclose(outs.p[i], single.p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(sols.u[i], sol.u, rtol=1e-10, atol=1e-10)


def test_bad_inputs(task_plant, arm):
    r = refs.lines_and_arcs(DT, 20, **D_PATH)
    q0 = mjx_models.two_link_ik(r[0])
    with pytest.raises(ValueError, match="no joint named 'wrist'"):
        mc.joint_dof("two_link", "wrist")
    assert mc.joint_dof("hydraulic_arm", "elbow") == 2
    with pytest.raises(ValueError, match=r"reference must have shape \(N\+1, 2\) for this arm"):
        mc.lqt_track(task_plant, W5, jnp.zeros((21, 3)), q0, period=DT)
    with pytest.raises(ValueError, match=r"reference must have shape \(N\+1, 3\) for this arm"):
        mc.servo_controller(arm, jnp.zeros((101, 1)))
    with pytest.raises(ValueError, match=r"one laws\.ServoParams per joint"):
        mc.servo_controller(arm, jnp.zeros((101, 3)), mp.TR400_JOINTS[:2])
    with pytest.raises(ValueError, match="integer multiple of the plant step"):
        mc.lqt_track(task_plant, W5, r, q0, period=1.5e-3)
    with pytest.raises(ValueError, match="integer multiple of the plant step"):
        mc.servo_controller(arm, jnp.zeros((101, 3)), period=1.05e-2)
    with pytest.raises(ValueError, match="law must be one of"):
        mc.servo_controller(arm, jnp.zeros((101, 3)), law="pid")
    with pytest.raises(ValueError, match="measurement='position'"):
        mc.servo_controller(mp.hydraulic_plant(measurement="full"), jnp.zeros((101, 3)))
    with pytest.raises(TypeError, match="needs a computed_torque_plant"):
        mc.lqt_track(arm, W5, jnp.zeros((21, 3)), jnp.zeros(3), period=DT)
    sol = lqt.solve(mc.tracking_system(task_plant), W5, r, DT)
    with pytest.raises(ValueError, match="stride must be a positive int dividing N = 20"):
        mc.lqt_controller(sol, 3 * DT, stride=3)
    coarse = mc.lqt_controller(sol, 5 * DT, stride=5)
    assert coarse.gains.shape == (5, 2, 4) and coarse.feedforward.shape == (5, 2)
