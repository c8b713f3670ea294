"""The MJX plant protocol and bringing one's own robot: URDF, limits read from the model, the
timestep/integrator warning, the task Jacobian's rank, and constrained models (forward mode)."""

import dataclasses
import os
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from lqtjax import tuning as tn
from lqtjax.mjx import load as mjx_load
from lqtjax.mjx import models as mjx_models
from lqtjax.mjx import plants as mp

DT = 1e-3
KP, KD = 100.0, 20.0
PD = np.array([[-KP, 0.0, -KD, 0.0], [0.0, -KP, 0.0, -KD]])
rollout = jax.jit(mp.rollout)

_LINK = """  <link name="{name}">
    <inertial><origin xyz="{c} 0 0"/><mass value="{m}"/>
      <inertia ixx="0.002" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="{c} 0 0" rpy="0 1.5707963 0"/>
      <geometry><cylinder radius="0.03" length="{l}"/></geometry></collision>
  </link>
"""


def _urdf(elbow_limit: str = "") -> str:
    """A planar 2-link arm (links 0.7 m and 0.6 m, hinges about z) with primitive geoms; joint
    efforts 40 and 10 N m; the elbow ``revolute`` with ``elbow_limit`` or ``continuous``."""
    elbow = (f'type="revolute"><limit {elbow_limit} effort="10" velocity="5"/>' if elbow_limit
             else 'type="continuous"><limit effort="10" velocity="5"/>')
    return f"""<robot name="arm2">
  <link name="base"/>
{_LINK.format(name="upper", c=0.35, m=3.0, i=0.1225, l=0.7)}\
{_LINK.format(name="fore", c=0.3, m=2.0, i=0.06, l=0.6)}\
  <joint name="shoulder" type="continuous"><parent link="base"/><child link="upper"/>
    <axis xyz="0 0 1"/><limit effort="40" velocity="5"/></joint>
  <joint name="elbow" {elbow}<parent link="upper"/><child link="fore"/>
    <origin xyz="0.7 0 0"/><axis xyz="0 0 1"/></joint>
</robot>
"""


def _pd(n, gains=PD, target=(0.4, 1.1)):
    ff = -np.asarray(gains)[:, :2] @ np.asarray(target)
    return mp.AffineController(jnp.broadcast_to(jnp.asarray(gains), (n + 1, 2, 4)),
                               jnp.broadcast_to(jnp.asarray(ff), (n + 1, 2)), DT)


def _euler_double_integrator(x0, ctrl, n):
    """The ideal loop ``q'' = u`` as MuJoCo integrates it (semi-implicit Euler, held u)."""
    x, qs = np.array(x0, float), [np.array(x0[:2], float)]
    for k in range(n):
        u = np.asarray(ctrl.gains[k]) @ x + np.asarray(ctrl.feedforward[k])
        v = x[2:] + DT * u
        x = np.concatenate([x[:2] + DT * v, v])
        qs.append(x[:2])
    return np.array(qs)


# ----------------------------------------------------------------------------- URDF
def test_urdf_arm_is_the_double_integrator_under_computed_torque(tmp_path):
    path = tmp_path / "arm2.urdf"
    path.write_text(_urdf())
    plant = mp.computed_torque_plant(path, site=None, dt=DT)
    assert plant.model.nv == 2 and not plant.constrained and plant.dt == DT
    # URDF efforts become the torque limits; no joint range on continuous joints
    assert plant.limits.tau_max == (40.0, 10.0) and plant.limits.given("q_min") is None
    n, x0 = 300, np.array([0.1, 0.5, 0.0, 0.0])
    ctrl = _pd(n)
    out = rollout(plant, ctrl, x0[:2])
    np.testing.assert_allclose(out.q, _euler_double_integrator(x0, ctrl, n), atol=1e-10)
    # the arm is a real arm: configuration-dependent inertia, M(q) from MuJoCo's CPU model
    m = mjx_load.load_model(str(path))
    assert abs(mp.joint_inertia(m, [0, 0])[0] - mp.joint_inertia(m, [0, 1.5])[0]) > 0.1


def test_urdf_joint_range_is_read_and_makes_the_plant_constrained():
    plant = mp.computed_torque_plant(_urdf('lower="-0.5" upper="1.2"'), site=None, dt=DT)
    lim = plant.limits
    assert lim.q_min == (-np.inf, -0.5) and lim.q_max == (np.inf, 1.2)
    assert plant.constrained


# ----------------------------------------------------------------------------- limits
_ACTUATED = mjx_models.two_link_arm_xml().replace(
    '<joint name="elbow" axis="0 0 1"/>',
    '<joint name="elbow" axis="0 0 1" actuatorfrcrange="-2.5 2.5" actuatorfrclimited="true"/>',
).replace("</worldbody>", """</worldbody>
  <actuator>
    <motor joint="shoulder" gear="2" ctrllimited="true" ctrlrange="-10 12"/>
    <motor joint="elbow" gear="1" forcelimited="true" forcerange="-3 4"/>
  </actuator>""")


def test_limits_read_from_the_mjcf():
    plant = mp.computed_torque_plant(_ACTUATED)
    # shoulder: |gear| * min|ctrlrange| = 2 * 10; elbow: min(forcerange 3, actuatorfrcrange 2.5)
    assert plant.limits.tau_max == (20.0, 2.5)
    assert plant.limits.ctrl_max == (10.0, np.inf)
    # the tuning problem takes them when tau_max is not given ...
    assert tn.computed_torque_problem(plant).forward_only is False
    # ... and says what is missing when the model declares none
    with pytest.raises(ValueError, match=r"tau_max not given .* \[inf, inf\]"):
        tn.computed_torque_problem(mp.computed_torque_plant("two_link"))


def test_hydraulic_valve_limit_from_ctrlrange():
    xml = mjx_models.hydraulic_arm_xml().replace("</worldbody>", """</worldbody>
  <actuator>
    <general joint="waist" ctrllimited="true" ctrlrange="-0.8 0.8"/>
    <general joint="shoulder" ctrllimited="true" ctrlrange="-0.6 0.7"/>
    <general joint="elbow" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>""")
    assert mp.hydraulic_plant(xml).u_max == 0.6
    assert mp.hydraulic_plant(xml, u_max=2.0).u_max == 2.0  # given wins
    assert mp.hydraulic_plant().u_max is None  # the built-in arm declares none


# ----------------------------------------------------------------------------- settings
def test_timestep_and_integrator_mismatch_warn():
    xml = mjx_models.two_link_arm_xml(dt=0.002)
    with pytest.warns(mp.ModelSettingsWarning, match=r"timestep 0.002 s differs .* 0.001 s"):
        plant = mp.computed_torque_plant(xml, dt=1e-3)
    assert plant.dt == 1e-3
    rk4 = xml.replace('integrator="Euler"', 'integrator="RK4"')
    with pytest.warns(mp.ModelSettingsWarning, match="integrator mjINT_RK4 differs"):
        m = mjx_load.load_model(rk4)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert mp.computed_torque_plant(xml).dt == 0.002  # dt=None: the model's timestep
        assert mp.computed_torque_plant("two_link", dt=5e-4).dt == 5e-4  # built-in: no warning
        assert mp.computed_torque_plant(_urdf(), site=None, dt=1e-3).dt == 1e-3  # URDF: none


# ----------------------------------------------------------------------------- Jacobian rank
def test_task_jacobian_matches_the_closed_form():
    m = mjx_load.load_model("two_link")
    l1, l2, (q1, q2) = 0.7, 0.6, (0.3, 1.1)
    s1, c1, s12, c12 = np.sin(q1), np.cos(q1), np.sin(q1 + q2), np.cos(q1 + q2)
    exact = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
    np.testing.assert_allclose(mjx_load.task_jacobian(m, 0, (0, 1), [q1, q2]), exact, atol=1e-12)


def test_singular_task_jacobian_is_refused_naming_the_configuration():
    with pytest.raises(ValueError, match=r"singular at q_check q = \[0.3, 0.0\].*rank 1 < 2"):
        mp.computed_torque_plant("two_link", space="task", q_check=[0.3, 0.0])
    no_home = mjx_models.two_link_arm_xml().split("<keyframe>")[0] + "</mujoco>\n"
    with pytest.raises(ValueError, match=r"singular at qpos0 q = \[0.0, 0.0\]"):
        mp.computed_torque_plant(no_home, space="task")
    plant = mp.computed_torque_plant(no_home, space="task", q_check=[0.0, 1.0])
    assert plant.space == "task"  # the default keyframe 'home' of the built-in arm is regular


# ----------------------------------------------------------------------------- constraints
def _limited_elbow():
    xml = mjx_models.two_link_arm_xml().replace(
        '<joint name="elbow" axis="0 0 1"/>',
        '<joint name="elbow" axis="0 0 1" limited="true" range="0.5 1.4"/>')
    return mp.computed_torque_plant(xml, site=None)


def _ramp_refs(n):
    t = DT * np.arange(n + 1)
    return jnp.asarray(np.stack([0.2 + 0.3 * t, 1.0 + 0.5 * t], -1)[None])


ONLY_Q = tn.TuningParams(log_q=True, log_p=False, log_s=None, log_kp=None)


def test_constrained_plant_switches_to_forward_mode():
    """Reverse mode cannot pass MJX's constraint solver (a while_loop): reverse is refused with
    a clear error before anything compiles, and auto picks forward mode whatever the size."""
    plant = _limited_elbow()
    assert plant.constrained
    with pytest.raises(ValueError, match="has constraints"):
        mp.check_reverse_mode(plant)
    mp.check_reverse_mode(mp.computed_torque_plant("two_link"))  # unconstrained: fine
    prob = tn.computed_torque_problem(plant, tau_max=50.0, extend=0.0)
    assert prob.forward_only
    refs, params = _ramp_refs(20), prob.init()
    with pytest.raises(ValueError, match="mode='reverse' cannot differentiate"):
        tn.value_and_grad(prob, params, refs, mode="reverse", trainable=ONLY_Q)
    from lqtjax.tuning._loop import _setup

    assert _setup(prob, params, refs, "auto", None).mode == "forward"  # 4 params: forward
    assert tn.gradient_mode(tn.FORWARD_MAX_PARAMS + 1, "auto", forward_only=True) == "forward"
    assert tn.gradient_mode(tn.FORWARD_MAX_PARAMS + 1, "auto") == "reverse"


@pytest.mark.skipif(not os.environ.get("LQTJAX_SLOW_MJX"), reason="LQTJAX_SLOW_MJX=1 (~100 s)")
def test_constrained_plant_forward_gradient_matches_finite_differences():
    """End to end: the automatic forward-mode gradient through the constraint solver matches
    central finite differences."""
    prob = tn.computed_torque_problem(_limited_elbow(), tau_max=50.0, extend=0.0)
    refs, params = _ramp_refs(60), prob.init()
    _, grads = tn.value_and_grad(prob, params, refs, trainable=ONLY_Q)
    loss = jax.jit(lambda p: prob.loss(p, refs)[0])
    eps = 1e-4
    step = jnp.zeros_like(params.log_q).at[0].set(eps)
    fd = (loss(params._replace(log_q=params.log_q + step))
          - loss(params._replace(log_q=params.log_q - step))) / (2 * eps)
    assert abs(fd) > 1e-9
    np.testing.assert_allclose(grads.log_q[0], fd, rtol=1e-4)


# ----------------------------------------------------------------------------- the protocol
@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _DirectTorque(mp.RigidArm):
    """A third plant kind, written outside mjx_plants: the controller commands joint torques
    ``tau = G [q; q'] + f`` directly (no model inversion)."""

    model: mp.mjx.Model
    data: mp.mjx.Data
    dt: float = dataclasses.field(metadata={"static": True})
    site: int = dataclasses.field(default=-1, metadata={"static": True})
    constrained: bool = dataclasses.field(default=False, metadata={"static": True})

    def io_shape(self):
        return mp.IOShape(self.model.nv, 2 * self.model.nv, "[q; q']")

    def initial_state(self, q0, qd0, actuator0=None):
        return mp.PlantState(q0, qd0, jnp.zeros((0,), q0.dtype))

    def evaluate(self, state, gain, feedforward, u_held, sample):
        d = self.forward(state.q, state.qd)
        u = jnp.where(sample, gain @ jnp.concatenate([state.q, state.qd]) + feedforward, u_held)
        return (state.q, state.qd, None, None, u, u, state.actuator), self.qacc(d, u), u

    def integrate(self, state, qacc, u):
        return mp.PlantState(*self.euler_joints(state, qacc), state.actuator)


def test_a_new_plant_kind_needs_no_change_to_rollout():
    m = mjx_load.load_model("two_link")
    mx = mp.mjx.put_model(m)
    plant = _DirectTorque(mx, mp.mjx.make_data(mx), DT)
    assert isinstance(plant, mp.MJXPlant)
    n = 50
    out = rollout(plant, _pd(n, gains=PD / 10), jnp.array([0.3, 1.0]))
    assert out.pressure is None and out.actuator.shape == (n + 1, 0)
    d = mujoco.MjData(m)  # the same torques through MuJoCo's own (CPU) mj_step
    d.qpos[:] = [0.3, 1.0]
    q = []
    for tau in np.asarray(out.tau[:-1]):
        d.qfrc_applied[:] = tau
        mujoco.mj_step(m, d)
        q.append(d.qpos.copy())
    np.testing.assert_allclose(np.array(q), out.q[1:], atol=1e-11)
    with pytest.raises(TypeError, match=r"must implement mjx_plants\.MJXPlant"):
        mp.rollout(object(), _pd(n), jnp.zeros(2))
