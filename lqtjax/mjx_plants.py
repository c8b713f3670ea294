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
  (:data:`TR400_JOINTS`, :class:`lqtjax.servos.ServoParams`), not with the laws.

One step = one MJX evaluation (``fwd_position``, ``fwd_velocity``, the torque law,
``fwd_acceleration``) and MuJoCo's semi-implicit Euler update ``q'+ = q' + dt q''``, ``q+ = q +
dt q'+`` (identical to ``mjx.step`` for the same applied forces, with no joint damping); the
pressures take the exact exponential step of (5) with ``q'+`` held. Rollouts are
``lax.scan``s; they are jit-, vmap-, jvp- and grad-compatible (the library never jits for you).

Models come through :mod:`lqtjax.mjx_load` (built-in, MJCF, URDF; limits read from the model;
a warning where its timestep or integrator differ). Contacts and joint limits add MuJoCo's
constraint solver (a ``while_loop``), which breaks reverse mode (``jax.grad``): such a plant
has ``constrained=True``, :func:`check_reverse_mode` raises a clear error, and the tuning
problems switch to forward mode. Only hinge and slide joints are supported; actuators in a
user model are ignored (torques go through ``qfrc_applied``) except for their limits.
Controllers from the paper's laws are built by :mod:`lqtjax.mjx_control`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from functools import partial
from typing import NamedTuple, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax import servos
from lqtjax.mjx_load import (  # noqa: F401 (re-exported: the model-loading API of the plants)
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
from lqtjax.servos import (  # noqa: F401 (re-exported: the servo parameters of the plants)
    HydraulicParams,
    hydraulic_params,
    third_order_params,
)


def _import_mjx():
    """Import ``mujoco.mjx`` without its two "Failed to import warp" prints (CPU/GPU JAX path)."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx
    for line in buf.getvalue().splitlines():
        if "import warp" not in line and "import mujoco_warp" not in line:
            print(line)
    return mjx


mjx = _import_mjx()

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


def _pytree(data, meta):
    return partial(jax.tree_util.register_dataclass, data_fields=data, meta_fields=meta)


# --------------------------------------------------------------------------------- containers
@_pytree(["gains", "feedforward"], ["period"])
@dataclasses.dataclass(frozen=True)
class AffineController:
    """Sampled affine state feedback ``u = gains[k] @ y + feedforward[k]``, held for ``period`` s.

    ``k`` is the controller sample index (sample ``k`` at ``t = k * period``); ``y`` the measured
    state of the plant (``plant.io_shape().measured``). ``period`` is static (in the treedef): a
    batch of controllers vmaps with ``in_axes=0``, shared gains with
    ``in_axes=AffineController(None, 0, period)``.

    Attributes:
        gains: ``(Nc+1, m, n_meas)`` feedback gains ``G_k``.
        feedforward: ``(Nc+1, m)`` feedforward ``f_k``.
        period: sample period in s; an integer multiple of the plant's ``dt``.
    """

    gains: Array
    feedforward: Array
    period: float

    @classmethod
    def from_trajectory(cls, gains: ArrayLike, x: ArrayLike, u: ArrayLike, period: float):
        """From an optimal trajectory, ``f_k = u_k - G_k x_k``: gains ``(N+1, m, n)``, ``x``
        ``(..., N+1, n)``, ``u`` ``(..., N+1, m)``, e.g. ``sol.G, sol.x, sol.u`` of ``solve``
        sampled every ``period`` (feedforward ``(..., N+1, m)``; gains are not broadcast)."""
        gains, x, u = jnp.asarray(gains), jnp.asarray(x), jnp.asarray(u)
        return cls(gains, u - jnp.einsum("kmn,...kn->...km", gains, x), float(period))


class IOShape(NamedTuple):
    """What a plant's controller sees: ``m`` outputs, the ``n_meas`` measured state ``measured``."""

    m: int
    n_meas: int
    measured: str


class PlantState(NamedTuple):
    """The state a rollout carries: joints ``q, qd`` ``(nv,)`` and the plant kind's own actuator
    state ``actuator`` ``(k,)`` (the load pressures of a hydraulic arm; ``(0,)`` if none)."""

    q: Array
    qd: Array
    actuator: Array


class Rollout(NamedTuple):
    """A simulated trajectory on the plant grid ``t = dt * arange(Nsteps + 1)``.

    Attributes:
        t: ``(Nsteps+1,)`` times in s.
        q, qd: ``(Nsteps+1, nv)`` joint positions and velocities.
        p, pd: ``(Nsteps+1, 3)`` world position and velocity of the plant's site (None without).
        u: ``(Nsteps+1, m)`` held controller output (transformed control, or valve command).
        tau: ``(Nsteps+1, nv)`` applied joint torques.
        actuator: ``(Nsteps+1, k)`` the plant's actuator state (``k = 0`` for computed torque).
    """

    t: Array
    q: Array
    qd: Array
    p: Array | None
    pd: Array | None
    u: Array
    tau: Array
    actuator: Array

    @property
    def pressure(self) -> Array | None:
        """The load pressures ``(Nsteps+1, nv)`` of a hydraulic arm (None without actuator
        state)."""
        return self.actuator if self.actuator.shape[-1] else None


@runtime_checkable
class MJXPlant(Protocol):
    """What :func:`rollout` needs from a plant kind (a frozen dataclass registered as a pytree).

    Attributes: ``model``/``data`` (``mjx.Model``/``mjx.Data``), ``dt`` (step in s), ``site``
    (end-effector site id, -1 for none), ``constrained`` (contacts or limits: no reverse mode).
    """

    model: mjx.Model
    data: mjx.Data
    dt: float
    site: int
    constrained: bool

    def io_shape(self) -> IOShape:
        """Controller outputs and measured state."""

    def initial_state(self, q0: Array, qd0: Array, actuator0: ArrayLike | None) -> PlantState:
        """The rollout's initial :class:`PlantState` (default actuator state when None)."""

    def evaluate(self, state: PlantState, gain: Array, feedforward: Array, u_held: Array,
                 sample: Array) -> tuple[tuple, Array, Array]:
        """One MJX evaluation: ``(Rollout row without t, qacc (nv,), u (m,))``; ``u`` is the new
        command ``gain @ y + feedforward`` where ``sample`` is True, else ``u_held``."""

    def integrate(self, state: PlantState, qacc: Array, u: Array) -> PlantState:
        """The state one step ``dt`` later."""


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
        model: the arm (see :func:`lqtjax.mjx_load.load_model`: built-in, MJCF, URDF);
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
        model: the arm (see :func:`lqtjax.mjx_load.load_model`); default the TR400-like arm.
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


# ------------------------------------------------------------------------------------ rollout
def substeps(period: float, dt: float) -> int:
    """Plant steps per controller period; ValueError unless ``period`` is a multiple of ``dt``."""
    ratio = float(period) / dt
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(ratio, 1.0):
        raise ValueError(
            f"controller period {period!r} s must be a positive integer multiple of the plant "
            f"step dt = {dt!r} s (period / dt = {ratio:.9g})"
        )
    return n


def check_reverse_mode(plant: MJXPlant, what: str = "reverse mode (jax.grad)") -> None:
    """ValueError when ``plant`` is constrained (contacts or joint limits): MJX's constraint
    solver is a ``while_loop``, which JAX cannot differentiate in reverse mode."""
    if plant.constrained:
        raise ValueError(
            f"{what} cannot differentiate this plant: its model has constraints (joint limits "
            "or contacts), solved by MJX in a while_loop that reverse mode does not support; "
            "use forward mode (jax.jacfwd / jax.jvp, tuning mode='forward' or 'auto')"
        )


def _check_shapes(plant: MJXPlant, controller: AffineController, q0: Array) -> None:
    nv = plant.model.nv
    m, n, what = plant.io_shape()
    g, f = jnp.shape(controller.gains), jnp.shape(controller.feedforward)
    if len(g) != 3 or g[1:] != (m, n):
        raise ValueError(
            f"controller gains must have shape (Nc+1, {m}, {n}) for this plant ({nv} joints, "
            f"measured state {what}), got {g}"
        )
    if f != (g[0], m):
        raise ValueError(f"controller feedforward must have shape ({g[0]}, {m}), got {f}")
    if jnp.shape(q0) != (nv,):
        raise ValueError(f"q0 must have shape ({nv},) (the arm has nv={nv}), got {jnp.shape(q0)}")


def rollout(
    plant: MJXPlant,
    controller: AffineController,
    q0: ArrayLike,
    qd0: ArrayLike | None = None,
    actuator0: ArrayLike | None = None,
    *,
    pressure0: ArrayLike | None = None,
) -> Rollout:
    """Simulate ``Nsteps = Nc * period / dt`` plant steps under the sampled controller.

    Sample ``k`` measures the state at ``t = k * period``, computes ``u_k = G_k y + f_k`` and
    holds it for ``period / dt`` steps; the last sample ``Nc`` is only reported (final row).

    Args:
        plant: any :class:`MJXPlant` (:func:`computed_torque_plant`, :func:`hydraulic_plant`).
        controller: ``AffineController`` with gains ``(Nc+1, m, n_meas)``.
        q0, qd0: ``(nv,)`` initial joint positions and velocities (default ``qd0 = 0``).
        actuator0: initial actuator state (hydraulic: the ``(nv,)`` load pressures, default the
            holding pressure at ``(q0, qd0)``, so that ``q''(0) = 0``); ``pressure0`` is the
            same argument by its hydraulic name.

    Returns:
        :class:`Rollout` with ``Nsteps + 1`` rows; dtype of the plant (follows ``jax_enable_x64``).
    """
    if not isinstance(plant, MJXPlant):
        raise TypeError(f"plant must implement mjx_plants.MJXPlant, got {type(plant).__name__}")
    dtype = plant.data.qpos.dtype
    q0 = jnp.asarray(q0, dtype)
    _check_shapes(plant, controller, q0)
    n_sub = substeps(controller.period, plant.dt)
    qd0 = jnp.zeros_like(q0) if qd0 is None else jnp.broadcast_to(jnp.asarray(qd0, dtype), q0.shape)
    state0 = plant.initial_state(q0, qd0, pressure0 if actuator0 is None else actuator0)
    gains, ff = controller.gains, controller.feedforward
    u0 = jnp.zeros(ff.shape[-1:], jnp.result_type(dtype, ff.dtype, gains.dtype))

    # Rematerialised under reverse mode: the backward pass recomputes each step from its carry
    # instead of storing the MJX intermediates (about 33 kB per step for the 2-link arm): the
    # gradient of a batch of 64 x 1000 steps runs 1.8x faster on CPU, and batches of 1024 fit.
    @jax.checkpoint
    def step(carry, xs):
        state, u_held = carry
        g, f, first = xs
        out, qacc, u = plant.evaluate(state, g, f, u_held, first)
        return (plant.integrate(state, qacc, u), u), out

    # One flat scan over all Nsteps + 1 rows (the last integration is discarded): a nested
    # sample/substep scan plus a separate final evaluation doubles the reverse-mode compile time.
    n_steps = n_sub * (gains.shape[0] - 1)
    xs = (
        jnp.repeat(gains, n_sub, axis=0)[: n_steps + 1],
        jnp.repeat(ff, n_sub, axis=0)[: n_steps + 1],
        jnp.arange(n_steps + 1) % n_sub == 0,
    )
    _, outs = jax.lax.scan(step, (state0, u0), xs)
    t = plant.dt * jnp.arange(n_steps + 1, dtype=dtype)
    return Rollout(t, *outs)
