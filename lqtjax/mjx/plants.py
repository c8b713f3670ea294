"""MJX plants under sampled affine controllers: computed torque (§2, §5), hydraulics (§2, §6).

A controller ``u_k = G_k y_k + f_k`` (the LQT law (13) with ``f_k = u_k - G_k x_k``) is sampled
every ``period`` and held (zero-order hold) while the MuJoCo arm steps at the finer ``dt``.

**The plant protocol.** :func:`rollout` knows nothing of the plant kinds: every kind is one
class implementing :class:`MJXPlant` -- ``io_shape()`` (controller outputs and the measured
state), ``initial_state(q0, qd0, actuator0)``, ``evaluate(state, g, f, u_held, sample)`` (one
MJX evaluation: measure, command, joint torques, accelerations) and ``integrate(state, qacc,
u)`` (one step). A new arm is one new class (:class:`RigidArm` has the shared MJX steps):

* :class:`ComputedTorquePlant` (:func:`computed_torque_plant`) -- electric drives under computed
  torque. Joint space, eq. (2): ``tau = M(q) u + c(q, q')``; task space (§5): ``tau = M J^-1
  (u - J' q') + c``, with ``c`` the bias forces ``qfrc_bias`` less the passive forces (MuJoCo's
  ``M q'' + qfrc_bias = tau + qfrc_passive`` is (1) with ``n = qfrc_passive - qfrc_bias``). The
  law uses a *nominal* model; the plant may carry an extra ``payload``. This inner loop runs
  every ``dt`` with the held ``u``, so a matched plant is the double integrator (3)-(4).
* :class:`HydraulicPlant` (:func:`hydraulic_plant`) -- independent joint control of
  valve-driven joints, (5)-(6): ``tau = D_m p_L``, ``p_L' = C p_L + D q' + B u_v``, the load
  pressures (the plant's *actuator state*) integrated here beside MJX (MuJoCo actuators cannot
  carry the ``D q'`` term). For one rigid joint of inertia ``J`` this is the third-order model
  (7)-(9) with ``omega_h^2 = -D_m D / J``, ``2 zeta omega_h = -C`` and ``K omega_h^2 = D_m B /
  J`` (so ``K = -B / D``). Its servo parameters live here, with the plant
  (:data:`TR400_JOINTS`, :class:`lqtjax.plants.servos.ServoParams`), not with the laws.

One step = one MJX evaluation (``fwd_position``, ``fwd_velocity``, the torque law,
``fwd_acceleration``) and MuJoCo's semi-implicit Euler update ``q'+ = q' + dt q''``, ``q+ = q +
dt q'+`` (identical to ``mjx.step`` for the same applied forces, with no joint damping); the
pressures take the exact exponential step of (5) with ``q'+`` held. Rollouts are
``lax.scan``s; they are jit-, vmap-, jvp- and grad-compatible (the library never jits for you).

Models come through :mod:`lqtjax.mjx.load` (built-in, MJCF, URDF; limits read from the model;
a warning where its timestep or integrator differ). Contacts and joint limits add MuJoCo's
constraint solver (a ``while_loop``), which breaks reverse mode (``jax.grad``): such a plant
has ``constrained=True``, :func:`check_reverse_mode` raises a clear error, and the tuning
problems switch to forward mode. Only hinge and slide joints are supported; actuators in a
user model are ignored (torques go through ``qfrc_applied``) except for their limits.
Controllers from the paper's laws are built by :mod:`lqtjax.mjx.control`.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax.mjx.load import (  # noqa: F401 (re-exported: the model-loading API of the plants)
    BUILTIN_MODELS,
    ModelLike,
    ModelLimits,
    ModelSettingsWarning,
    check_task_jacobian,
    joint_inertia,
    load_model,
    model_limits,
    site_id,
    with_payload,
)
from lqtjax.mjx.protocol import (  # noqa: F401 (re-exported: the protocol of the plants)
    AffineController,
    IOShape,
    MJXPlant,
    PlantState,
    Rollout,
    _pytree,
    mjx,
)
from lqtjax.mjx.rollout import check_reverse_mode, rollout, substeps  # noqa: F401 (re-exported)
from lqtjax.plants import servos
from lqtjax.plants.servos import (  # noqa: F401 (re-exported: the servo parameters of the plants)
    HydraulicParams,
    hydraulic_params,
    third_order_params,
)

#: Illustrative TR400-like servos and P gains per joint (waist, shoulder, elbow): joint 1 is
#: ``servos.TR400_JOINT1`` (servo bandwidth ``K Kp = 18.5`` rad/s, as in §6); servos 2 and 3 are
#: stiffer (omega_h = 80 rad/s, ``K Kp = 25`` rad/s), "very stiff" in §6.
TR400_JOINTS = (
    servos.TR400_JOINT1,
    servos.ServoParams(omega_h=80.0, zeta=0.35, K=1.0, kp=25.0),
    servos.ServoParams(omega_h=80.0, zeta=0.35, K=1.0, kp=25.0),
)
#: ``(omega_h, zeta, K)`` of :data:`TR400_JOINTS`, each per joint: rad/s, -, rad/s per valve unit.
TR400_SERVOS = tuple(tuple(float(s[i]) for s in TR400_JOINTS) for i in range(3))


# --------------------------------------------------------------------- shared MJX evaluation
def _forward(m: mjx.Model, d: mjx.Data, q: Array, qd: Array) -> mjx.Data:
    return mjx.fwd_velocity(m, mjx.fwd_position(m, d.replace(qpos=q, qvel=qd)))


def _site(m: mjx.Model, d: mjx.Data, site: int, qd: Array):
    """Site position ``(3,)``, translational Jacobian ``(3, nv)`` and velocity ``(3,)``."""
    if site < 0:
        return None, None, None
    p = d.site_xpos[site]
    jac = mjx.jac(m, d, p, m.site_bodyid[site])[0].T
    return p, jac, jac @ qd


def _site_bias_acc(m: mjx.Model, d: mjx.Data, site: int, qd: Array) -> Array:
    """``J'(q) q'`` ``(3,)`` of the site from the velocity stage (``cdof_dot``, ``cvel``): the
    formula of ``mj_jacDot`` for hinge/slide joints, no extra kinematics pass."""
    body = int(m.site_bodyid[site])
    chain = [body]
    while chain[-1] > 0:
        chain.append(int(m.body_parentid[chain[-1]]))
    mask = np.isin(m.dof_bodyid, chain)  # the dofs that move the site's body (static)
    offset = d.site_xpos[site] - d.subtree_com[m.body_rootid[body]]
    vel = d.cvel[body][3:] - jnp.cross(offset, d.cvel[body][:3])  # site velocity
    cdd, cd = d.cdof_dot, d.cdof
    jdot = cdd[:, 3:] + jnp.cross(cdd[:, :3], offset) + jnp.cross(cd[:, :3], vel)
    return (jdot * mask[:, None]).T @ qd


class RigidArm:
    """A base for rigid-arm plant kinds: the MJX forward pass, the joint accelerations under
    applied torques and MuJoCo's Euler step (needs ``model``, ``data``, ``dt``, ``constrained``)."""

    def forward(self, q: Array, qd: Array) -> mjx.Data:
        """``fwd_position`` and ``fwd_velocity`` at ``(q, q')``."""
        return _forward(self.model, self.data, q, qd)

    def qacc(self, d: mjx.Data, tau: Array) -> Array:
        """Joint accelerations ``(nv,)`` under applied torques ``tau`` (constraints solved)."""
        d = mjx.fwd_acceleration(self.model, d.replace(qfrc_applied=tau))
        return mjx.solve(self.model, d).qacc if self.constrained else d.qacc_smooth

    def euler_joints(self, state: PlantState, qacc: Array) -> tuple[Array, Array]:
        """``(q+, q'+)``: ``q'+ = q' + dt q''``, ``q+ = q + dt q'+``."""
        qd = state.qd + self.dt * qacc  # semi-implicit Euler (MuJoCo's)
        return state.q + self.dt * qd, qd


# ------------------------------------------------------------------------ computed torque
@_pytree(
    ["model", "data", "nominal", "nominal_data"],
    ["dt", "space", "site", "task_axes", "constrained", "limits"],
)
@dataclasses.dataclass(frozen=True)
class ComputedTorquePlant(RigidArm):
    """A rigid arm under computed torque; the law uses ``nominal`` (None: the plant's model).

    ``limits``: the model's :class:`ModelLimits` (torque limits from its actuators).
    """

    model: mjx.Model
    data: mjx.Data
    nominal: mjx.Model | None
    nominal_data: mjx.Data | None
    dt: float
    space: str
    site: int
    task_axes: tuple[int, ...]
    constrained: bool
    limits: ModelLimits | None = None

    def io_shape(self) -> IOShape:
        m = self.model.nv if self.space == "joint" else len(self.task_axes)
        return IOShape(m, 2 * m, "[q; q']" if self.space == "joint" else "[p; p']")

    def measure(self, d: mjx.Data, q: Array, qd: Array):
        """``(y (2 m,), p, J, p')``: the measured state ``[q; q']`` or ``[p; p']`` (task axes)."""
        p, jac, pd = _site(self.model, d, self.site, qd)
        if self.space == "joint":
            return jnp.concatenate([q, qd]), p, jac, pd
        ax = np.asarray(self.task_axes)
        return jnp.concatenate([p[ax], pd[ax]]), p, jac, pd

    def initial_state(self, q0, qd0, actuator0=None) -> PlantState:
        return PlantState(q0, qd0, jnp.zeros((0,), q0.dtype))

    def evaluate(self, state, gain, feedforward, u_held, sample):
        q, qd, act = state
        d = self.forward(q, qd)
        y, p, jac, pd = self.measure(d, q, qd)
        u = jnp.where(sample, gain @ y + feedforward, u_held)  # zero-order hold between samples
        mn, dn = self.model, d
        if self.nominal is not None:
            mn, dn = self.nominal, _forward(self.nominal, self.nominal_data, q, qd)
        acc = u  # (2): tau = M u + c
        if self.space == "task":  # §5: tau = M J^-1 (u - J' q') + c
            ax = np.asarray(self.task_axes)
            jn = (jac if self.nominal is None else _site(mn, dn, self.site, qd)[1])[ax]
            acc = jnp.linalg.solve(jn, u - _site_bias_acc(mn, dn, self.site, qd)[ax])
        tau = mjx.full_m(mn, dn) @ acc + dn.qfrc_bias - dn.qfrc_passive
        return (q, qd, p, pd, u, tau, act), self.qacc(d, tau), u

    def integrate(self, state, qacc, u) -> PlantState:
        return PlantState(*self.euler_joints(state, qacc), state.actuator)


# ------------------------------------------------------------------------------ hydraulics
@_pytree(["model", "data", "params"],
         ["dt", "site", "measurement", "u_max", "constrained", "limits"])
@dataclasses.dataclass(frozen=True)
class HydraulicPlant(RigidArm):
    """A rigid arm with one load-pressure servo (5)-(6) per joint, under independent control."""

    model: mjx.Model
    data: mjx.Data
    params: HydraulicParams
    dt: float
    site: int
    measurement: str
    u_max: float | None
    constrained: bool
    limits: ModelLimits | None = None

    def io_shape(self) -> IOShape:
        nv = self.model.nv
        if self.measurement == "position":
            return IOShape(nv, nv, "q")
        return IOShape(nv, 3 * nv, "[q; q'; q'']")

    def initial_state(self, q0, qd0, actuator0=None) -> PlantState:
        """Default pressures: the holding pressure ``(qfrc_bias - qfrc_passive) / D_m``."""
        if actuator0 is None:
            d0 = self.forward(q0, qd0)
            actuator0 = (d0.qfrc_bias - d0.qfrc_passive) / self.params.D_m
        return PlantState(q0, qd0, jnp.broadcast_to(jnp.asarray(actuator0, q0.dtype), q0.shape))

    def evaluate(self, state, gain, feedforward, u_held, sample):
        q, qd, pressure = state
        d = self.forward(q, qd)
        p, _, pd = _site(self.model, d, self.site, qd)
        tau = self.params.D_m * pressure  # (6)
        qacc = self.qacc(d, tau)
        y = q if self.measurement == "position" else jnp.concatenate([q, qd, qacc])
        u = gain @ y + feedforward
        if self.u_max is not None:
            u = jnp.clip(u, -self.u_max, self.u_max)
        u = jnp.where(sample, u, u_held)
        return (q, qd, p, pd, u, tau, pressure), qacc, u

    def integrate(self, state, qacc, u) -> PlantState:
        """Euler for the arm; the exact exponential step of (5) with ``q'+`` held."""
        q, qd = self.euler_joints(state, qacc)
        prm = self.params
        x = prm.C * self.dt
        small = jnp.abs(x) < 1e-6
        phi = jnp.where(small, 1.0 + 0.5 * x, jnp.expm1(x) / jnp.where(small, 1.0, x))
        pressure = jnp.exp(x) * state.actuator + self.dt * phi * (prm.D * qd + prm.B * u)
        return PlantState(q, qd, pressure)


# ---------------------------------------------------------------------------------- factories
def _put(m: mujoco.MjModel) -> tuple[mjx.Model, mjx.Data, bool]:
    if m.nq != m.nv or np.any(m.jnt_type < int(mujoco.mjtJoint.mjJNT_SLIDE)):
        raise ValueError("only hinge and slide joints are supported (no free or ball joints)")
    mx = mjx.put_model(m)
    dx = mjx.make_data(mx)
    efc = getattr(getattr(dx, "_impl", None), "efc_J", None)  # static constraint rows (private)
    return mx, dx, efc is None or efc.shape[0] > 0


def computed_torque_plant(
    model: ModelLike = "two_link",
    *,
    space: str = "joint",
    site: str | None = "ee",
    payload: float = 0.0,
    nominal: ModelLike | None = None,
    dt: float | None = None,
    task_axes: tuple[int, ...] | None = None,
    q_check: ArrayLike | None = None,
) -> ComputedTorquePlant:
    """A rigid arm under computed torque, joint space (2) or task space (§5).

    Args:
        model: the arm (see :func:`lqtjax.mjx.load.load_model`: built-in, MJCF, URDF);
            default the planar 2-link arm.
        space: ``"joint"`` (measured ``y = [q; q']``, ``(2 nv,)``, ``u`` ``(nv,)``) or ``"task"``
            (``y = [p; p']`` of the site along ``task_axes``, ``u`` the task acceleration).
        site: name of the end-effector site (required for task space; None: no ``p`` output).
        payload: extra point mass (kg) at ``site`` in the *plant* only (model mismatch).
        nominal: the controller's model (default: ``model`` without payload).
        dt: plant step in s (default the model's ``opt.timestep``, 1 ms for the built-ins).
        task_axes: world axes of ``p`` (default ``(0, 1)`` for ``nv == 2``, ``(0, 1, 2)`` for
            ``nv == 3``); the task Jacobian ``J`` must be square.
        q_check: task space: the configuration ``(nv,)`` where the Jacobian must have full
            rank (default the keyframe ``"home"``, else ``qpos0``); ValueError otherwise.
    """
    if space not in ("joint", "task"):
        raise ValueError(f"space must be 'joint' or 'task', got {space!r}")
    base = load_model(model, dt)
    dt = float(base.opt.timestep)
    if space == "task" and site is None:
        raise ValueError("task-space computed torque needs an end-effector site, got site=None")
    sid = site_id(base, site)
    plant = with_payload(base, payload, site) if payload else base
    if task_axes is None:
        task_axes = {2: (0, 1), 3: (0, 1, 2)}.get(base.nv, ())
    task_axes = tuple(int(a) for a in task_axes)
    if space == "task":
        if len(task_axes) != base.nv:
            raise ValueError(f"task_axes {task_axes} must have nv = {base.nv} axes (square "
                             "Jacobian)")
        check_task_jacobian(base, sid, task_axes, q_check)
    mx, dx, constrained = _put(plant)
    nom = (None, None)
    if nominal is not None or payload:
        nom_m = load_model(base if nominal is None else nominal, dt)
        if nom_m.nv != base.nv or site_id(nom_m, site) != sid:
            raise ValueError(
                f"nominal model must have the plant's nv={base.nv} and site {site!r} (id {sid}), "
                f"got nv={nom_m.nv}"
            )
        nom = _put(nom_m)[:2]
    return ComputedTorquePlant(mx, dx, *nom, dt, space, sid, task_axes, constrained,
                               model_limits(base))


def hydraulic_plant(
    model: ModelLike = "hydraulic_arm",
    params: HydraulicParams | None = None,
    *,
    measurement: str = "position",
    u_max: float | None = None,
    payload: float = 0.0,
    site: str | None = "ee",
    dt: float | None = None,
) -> HydraulicPlant:
    """A hydraulic arm under independent joint control (§6); the controller output is ``u_v``.

    Args:
        model: the arm (see :func:`lqtjax.mjx.load.load_model`); default the TR400-like arm.
        params: servo parameters; default ``TR400_SERVOS`` with the inertias ``diag M(qpos0)``
            of the payload-free model.
        measurement: ``"position"`` (``y = q``, ``(nv,)``) or ``"full"`` (``y = [q; q'; q'']``,
            ``(3 nv,)``, the states ``z1, z2, z3`` of (7)-(9) for every joint).
        u_max: valve saturation ``|u_v| <= u_max``; default the model's actuator ``ctrlrange``
            (the smallest over the joints) when every joint has one, else none.
        payload: extra point mass (kg) at ``site``.
        site: end-effector site for the ``p`` output (None: none).
        dt: plant step in s (default the model's ``opt.timestep``).
    """
    if measurement not in ("position", "full"):
        raise ValueError(f"measurement must be 'position' or 'full', got {measurement!r}")
    if u_max is not None and not u_max > 0:
        raise ValueError(f"u_max must be positive or None, got {u_max!r}")
    base = load_model(model, dt)
    dt, limits = float(base.opt.timestep), model_limits(base)
    sid = site_id(base, site)
    if params is None:
        if base.nv != 3:
            raise ValueError(f"default TR400_SERVOS are for 3 joints; the model has nv={base.nv}")
        params = hydraulic_params(*TR400_SERVOS, joint_inertia(base))
    params = HydraulicParams(*(jnp.broadcast_to(jnp.asarray(a, float), (base.nv,)) for a in params))
    mx, dx, constrained = _put(with_payload(base, payload, site) if payload else base)
    if u_max is None and np.all(np.isfinite(limits.ctrl_max)):
        u_max = min(limits.ctrl_max)
    u_max = None if u_max is None else float(u_max)
    return HydraulicPlant(mx, dx, params, dt, sid, measurement, u_max, constrained, limits)


