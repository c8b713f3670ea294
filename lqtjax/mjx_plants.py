"""MJX plants under sampled affine controllers: computed torque (§2, §5), hydraulics (§2, §6).

The only lqtjax module that imports mujoco. A controller ``u_k = G_k y_k + f_k`` (the LQT law
(13) with ``f_k = u_k - G_k x_k``) is sampled every ``period`` and held (zero-order hold) while
the MuJoCo arm steps at the finer ``dt``:

* :func:`computed_torque_plant` -- electric drives under computed torque. Joint space, eq. (2):
  ``tau = M(q) u + c(q, q')``; task space (§5): ``tau = M J^-1 (u - J' q') + c``, with ``c`` the
  bias forces ``qfrc_bias`` less the passive forces (MuJoCo's ``M q'' + qfrc_bias = tau +
  qfrc_passive`` is (1) with ``n = qfrc_passive - qfrc_bias``). The law uses a *nominal* model;
  the plant may carry an extra ``payload``. This inner loop runs every ``dt`` with the held
  ``u``, so a matched plant is the double integrator (3)-(4) (or ``p'' = u``).
* :func:`hydraulic_plant` -- independent joint control of valve-driven joints, (5)-(6):
  ``tau = D_m p_L``, ``p_L' = C p_L + D q' + B u_v``, the load pressures integrated here beside
  MJX (MuJoCo actuators cannot carry the ``D q'`` term). For one rigid joint of inertia ``J``
  this is the third-order model (7)-(9) with ``omega_h^2 = -D_m D / J``,
  ``2 zeta omega_h = -C`` and ``K omega_h^2 = D_m B / J`` (so ``K = -B / D``).

One step = one MJX evaluation (``fwd_position``, ``fwd_velocity``, the torque law,
``fwd_acceleration``) and MuJoCo's semi-implicit Euler update ``q'+ = q' + dt q''``,
``q+ = q + dt q'+`` (identical to ``mjx.step`` for the same applied forces, with no joint
damping); the pressures take the exact exponential step of (5) with ``q'+`` held. Rollouts are
``lax.scan``s; they are jit-, vmap-, jvp- and grad-compatible (the library never jits for you).

Controllers from the paper's laws (the LQT solution, the §6 servo laws) are built by
:mod:`lqtjax.mjx_control`; the pipeline weights -> ``lqt.solve`` -> controller -> rollout ->
loss is differentiable end to end.

Contacts and joint limits in a user model add MuJoCo's constraint solver (a ``while_loop``),
which breaks reverse-mode gradients (``jax.grad``); forward mode still works. Only hinge and
slide joints are supported; actuators in a user model are ignored (torques go through
``qfrc_applied``).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import io
import os
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from lqtjax import laws, mjx_models, systems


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

BUILTIN_MODELS = {
    "two_link": mjx_models.two_link_arm_xml,
    "hydraulic_arm": mjx_models.hydraulic_arm_xml,
    "hydraulic_hinge": mjx_models.hydraulic_hinge_xml,
}
#: Illustrative TR400-like servos and P gains per joint (waist, shoulder, elbow): joint 1 is
#: ``laws.TR400_JOINT1`` (servo bandwidth ``K Kp = 18.5`` rad/s, as in §6); servos 2 and 3 are
#: stiffer (omega_h = 80 rad/s, ``K Kp = 25`` rad/s), "very stiff" in §6.
TR400_JOINTS = (
    laws.TR400_JOINT1,
    laws.ServoParams(omega_h=80.0, zeta=0.35, K=1.0, kp=25.0),
    laws.ServoParams(omega_h=80.0, zeta=0.35, K=1.0, kp=25.0),
)
#: ``(omega_h, zeta, K)`` of :data:`TR400_JOINTS`, each per joint: rad/s, -, rad/s per valve unit.
TR400_SERVOS = tuple(tuple(float(s[i]) for s in TR400_JOINTS) for i in range(3))

ModelLike = str | os.PathLike | mujoco.MjModel


def _pytree(data, meta):
    return partial(jax.tree_util.register_dataclass, data_fields=data, meta_fields=meta)


# --------------------------------------------------------------------------------- containers
@_pytree(["gains", "feedforward"], ["period"])
@dataclasses.dataclass(frozen=True)
class AffineController:
    """Sampled affine state feedback ``u = gains[k] @ y + feedforward[k]``, held for ``period`` s.

    ``k`` is the controller sample index (sample ``k`` at ``t = k * period``); ``y`` the measured
    state, ordered [positions; velocities; ...] as ``systems.double_integrator``: ``[q; q']``
    (joint-space computed torque), ``[p; p']`` (task space), ``q`` or ``[q; q'; q'']``
    (hydraulic). ``period`` is static (in the treedef): a batch of controllers vmaps with
    ``in_axes=0``, shared gains with ``in_axes=AffineController(None, 0, period)``.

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


class HydraulicParams(NamedTuple):
    """Per-joint load-pressure servo (5)-(6), each ``(nv,)``: ``p_L' = C p_L + D q' + B u_v``,
    ``tau = D_m p_L`` (``C < 0`` in 1/s, ``D < 0``, ``B > 0``, ``D_m > 0`` torque per pressure)."""

    C: Array
    D: Array
    B: Array
    D_m: Array


class Rollout(NamedTuple):
    """A simulated trajectory on the plant grid ``t = dt * arange(Nsteps + 1)``.

    Attributes:
        t: ``(Nsteps+1,)`` times in s.
        q, qd: ``(Nsteps+1, nv)`` joint positions and velocities.
        p, pd: ``(Nsteps+1, 3)`` world position and velocity of the plant's site (None without).
        u: ``(Nsteps+1, m)`` held controller output (transformed control, or valve command).
        tau: ``(Nsteps+1, nv)`` applied joint torques.
        pressure: ``(Nsteps+1, nv)`` load pressures (hydraulic plant; None otherwise).
    """

    t: Array
    q: Array
    qd: Array
    p: Array | None
    pd: Array | None
    u: Array
    tau: Array
    pressure: Array | None


@_pytree(
    ["model", "data", "nominal", "nominal_data"],
    ["dt", "space", "site", "task_axes", "constrained"],
)
@dataclasses.dataclass(frozen=True)
class ComputedTorquePlant:
    """A rigid arm under computed torque; the law uses ``nominal`` (None: the plant's model)."""

    model: mjx.Model
    data: mjx.Data
    nominal: mjx.Model | None
    nominal_data: mjx.Data | None
    dt: float
    space: str
    site: int
    task_axes: tuple[int, ...]
    constrained: bool


@_pytree(["model", "data", "params"], ["dt", "site", "measurement", "u_max", "constrained"])
@dataclasses.dataclass(frozen=True)
class HydraulicPlant:
    """A rigid arm with one load-pressure servo (5)-(6) per joint, under independent control."""

    model: mjx.Model
    data: mjx.Data
    params: HydraulicParams
    dt: float
    site: int
    measurement: str
    u_max: float | None
    constrained: bool


# ------------------------------------------------------------------------------ model loading
def load_model(model: ModelLike, dt: float | None = None) -> mujoco.MjModel:
    """A fresh ``MjModel`` from a built-in name (``BUILTIN_MODELS``), an MJCF path, an MJCF XML
    string or an ``MjModel`` (copied); ``opt.timestep`` is set to ``dt`` when given."""
    if isinstance(model, mujoco.MjModel):
        m = copy.deepcopy(model)
    elif isinstance(model, str) and model in BUILTIN_MODELS:
        m = mujoco.MjModel.from_xml_string(BUILTIN_MODELS[model]())
    elif isinstance(model, str) and model.lstrip().startswith("<"):
        m = mujoco.MjModel.from_xml_string(model)
    elif isinstance(model, str | os.PathLike) and os.path.isfile(model):
        m = mujoco.MjModel.from_xml_path(os.fspath(model))
    else:
        raise ValueError(
            f"model must be one of {sorted(BUILTIN_MODELS)}, an MJCF path or XML string, or a "
            f"mujoco.MjModel; got {model!r}"
        )
    if dt is not None:
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        m.opt.timestep = dt
    return m


def _site_id(m: mujoco.MjModel, site: str | None) -> int:
    if site is None:
        return -1
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    if sid < 0:
        names = [m.site(i).name for i in range(m.nsite)]
        raise ValueError(f"model has no site named {site!r} (sites: {names})")
    return sid


def with_payload(model: ModelLike, mass: float, site: str = "ee") -> mujoco.MjModel:
    """A copy of ``model`` with a point mass ``mass`` (kg) rigidly fixed at ``site``.

    The mass is merged into the site's body (mass, centre of mass, and the inertia tensor by the
    parallel-axis theorem, re-diagonalised into ``body_inertia``/``body_iquat``).
    """
    m = load_model(model)
    if mass < 0:
        raise ValueError(f"payload must be a non-negative mass in kg, got {mass!r}")
    if site is None:
        raise ValueError("a payload needs the site it is fixed at, got site=None")
    sid = _site_id(m, site)
    if mass == 0:
        return m
    b = m.site_bodyid[sid]
    m0, c0, s = m.body_mass[b], m.body_ipos[b].copy(), m.site_pos[sid].copy()
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.body_iquat[b])
    rot = rot.reshape(3, 3)
    total = m0 + mass
    com = (m0 * c0 + mass * s) / total

    def shift(r):
        return np.dot(r, r) * np.eye(3) - np.outer(r, r)

    inertia = rot @ np.diag(m.body_inertia[b]) @ rot.T + m0 * shift(c0 - com)
    inertia = inertia + mass * shift(s - com)
    evals, evecs = np.linalg.eigh(inertia)
    evecs[:, 2] *= np.sign(np.linalg.det(evecs))
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, evecs.flatten())
    m.body_mass[b], m.body_ipos[b], m.body_inertia[b], m.body_iquat[b] = total, com, evals, quat
    mujoco.mj_setConst(m, mujoco.MjData(m))
    return m


def joint_inertia(model: ModelLike, q: ArrayLike | None = None) -> np.ndarray:
    """Diagonal of ``M(q)`` (default ``q = qpos0``), ``(nv,)``: the inertia each servo sees."""
    m = load_model(model)
    d = mujoco.MjData(m)
    if q is not None:
        d.qpos[:] = np.asarray(q)
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return np.diag(full).copy()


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
    dt: float = 1e-3,
    task_axes: tuple[int, ...] | None = None,
) -> ComputedTorquePlant:
    """A rigid arm under computed torque, joint space (2) or task space (§5).

    Args:
        model: the arm (see :func:`load_model`); default the planar 2-link arm.
        space: ``"joint"`` (measured ``y = [q; q']``, ``(2 nv,)``, ``u`` ``(nv,)``) or ``"task"``
            (``y = [p; p']`` of the site along ``task_axes``, ``u`` the task acceleration).
        site: name of the end-effector site (required for task space; None: no ``p`` output).
        payload: extra point mass (kg) at ``site`` in the *plant* only (model mismatch).
        nominal: the controller's model (default: ``model`` without payload).
        dt: plant step in s.
        task_axes: world axes of ``p`` (default ``(0, 1)`` for ``nv == 2``, ``(0, 1, 2)`` for
            ``nv == 3``); the task Jacobian ``J`` must be square.
    """
    if space not in ("joint", "task"):
        raise ValueError(f"space must be 'joint' or 'task', got {space!r}")
    base = load_model(model, dt)
    if space == "task" and site is None:
        raise ValueError("task-space computed torque needs an end-effector site, got site=None")
    sid = _site_id(base, site)
    plant = with_payload(base, payload, site) if payload else base
    if task_axes is None:
        task_axes = {2: (0, 1), 3: (0, 1, 2)}.get(base.nv, ())
    task_axes = tuple(int(a) for a in task_axes)
    if space == "task" and len(task_axes) != base.nv:
        raise ValueError(f"task_axes {task_axes} must have nv = {base.nv} axes (square Jacobian)")
    mx, dx, constrained = _put(plant)
    nom = (None, None)
    if nominal is not None or payload:
        nom_m = load_model(base if nominal is None else nominal, dt)
        if nom_m.nv != base.nv or _site_id(nom_m, site) != sid:
            raise ValueError(
                f"nominal model must have the plant's nv={base.nv} and site {site!r} (id {sid}), "
                f"got nv={nom_m.nv}"
            )
        nom = _put(nom_m)[:2]
    return ComputedTorquePlant(mx, dx, *nom, float(dt), space, sid, task_axes, constrained)


def hydraulic_params(
    omega_h: ArrayLike,
    zeta: ArrayLike,
    K: ArrayLike,
    inertia: ArrayLike,
    displacement: ArrayLike = 1.0,
) -> HydraulicParams:
    """Servo parameters (5)-(6) from the third-order joint model (7)-(9), per joint ``(nv,)``.

    ``C = -2 zeta omega_h``, ``D = -omega_h^2 J / D_m``, ``B = K omega_h^2 J / D_m`` with ``J``
    the joint inertia (e.g. :func:`joint_inertia`) and ``D_m`` the motor displacement (torque per
    unit pressure; the default 1 measures ``p_L`` in N m); :func:`systems.servo_to_load_pressure`
    per joint (its ``Dq, Kv`` are ``D, B`` here).
    """
    args = (omega_h, zeta, K, inertia, displacement)
    w, z, k, J, dm = jnp.broadcast_arrays(*(jnp.asarray(a, float) for a in args))
    return HydraulicParams(*systems.servo_to_load_pressure(w, z, k, J, dm), D_m=dm)


def third_order_params(params: HydraulicParams, inertia: ArrayLike) -> tuple[Array, Array, Array]:
    """Inverse of :func:`hydraulic_params`: ``(omega_h, zeta, K)`` of (7)-(9) for inertia ``J``."""
    w = jnp.sqrt(-params.D_m * params.D / jnp.asarray(inertia))
    return w, -params.C / (2.0 * w), -params.B / params.D


def hydraulic_plant(
    model: ModelLike = "hydraulic_arm",
    params: HydraulicParams | None = None,
    *,
    measurement: str = "position",
    u_max: float | None = None,
    payload: float = 0.0,
    site: str | None = "ee",
    dt: float = 1e-3,
) -> HydraulicPlant:
    """A hydraulic arm under independent joint control (§6); the controller output is ``u_v``.

    Args:
        model: the arm (see :func:`load_model`); default the TR400-like 3-joint arm.
        params: servo parameters; default ``TR400_SERVOS`` with the inertias ``diag M(qpos0)``
            of the payload-free model.
        measurement: ``"position"`` (``y = q``, ``(nv,)``) or ``"full"`` (``y = [q; q'; q'']``,
            ``(3 nv,)``, the states ``z1, z2, z3`` of (7)-(9) for every joint).
        u_max: valve saturation ``|u_v| <= u_max`` (None: none).
        payload: extra point mass (kg) at ``site``.
        site: end-effector site for the ``p`` output (None: none).
        dt: plant step in s.
    """
    if measurement not in ("position", "full"):
        raise ValueError(f"measurement must be 'position' or 'full', got {measurement!r}")
    if u_max is not None and not u_max > 0:
        raise ValueError(f"u_max must be positive or None, got {u_max!r}")
    base = load_model(model, dt)
    sid = _site_id(base, site)
    if params is None:
        if base.nv != 3:
            raise ValueError(f"default TR400_SERVOS are for 3 joints; the model has nv={base.nv}")
        params = hydraulic_params(*TR400_SERVOS, joint_inertia(base))
    params = HydraulicParams(*(jnp.broadcast_to(jnp.asarray(a, float), (base.nv,)) for a in params))
    mx, dx, constrained = _put(with_payload(base, payload, site) if payload else base)
    u_max = None if u_max is None else float(u_max)
    return HydraulicPlant(mx, dx, params, float(dt), sid, measurement, u_max, constrained)


# ---------------------------------------------------------------------------------- one step
def _forward(m: mjx.Model, d: mjx.Data, q: Array, qd: Array) -> mjx.Data:
    return mjx.fwd_velocity(m, mjx.fwd_position(m, d.replace(qpos=q, qvel=qd)))


def _qacc(plant, d: mjx.Data, tau: Array) -> Array:
    """Joint accelerations of the plant under applied torques ``tau`` (the MJX forward pass)."""
    d = mjx.fwd_acceleration(plant.model, d.replace(qfrc_applied=tau))
    return mjx.solve(plant.model, d).qacc if plant.constrained else d.qacc_smooth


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


def _ct_eval(plant: ComputedTorquePlant, state, g, f, u_held, first):
    q, qd, _ = state
    d = _forward(plant.model, plant.data, q, qd)
    p, jac, pd = _site(plant.model, d, plant.site, qd)
    ax = np.asarray(plant.task_axes)
    y = jnp.concatenate([q, qd] if plant.space == "joint" else [p[ax], pd[ax]])
    u = jnp.where(first, g @ y + f, u_held)  # zero-order hold between samples
    mn, dn = plant.model, d
    if plant.nominal is not None:
        mn, dn = plant.nominal, _forward(plant.nominal, plant.nominal_data, q, qd)
    acc = u  # (2): tau = M u + c
    if plant.space == "task":  # §5: tau = M J^-1 (u - J' q') + c
        jn = (jac if plant.nominal is None else _site(mn, dn, plant.site, qd)[1])[ax]
        acc = jnp.linalg.solve(jn, u - _site_bias_acc(mn, dn, plant.site, qd)[ax])
    tau = mjx.full_m(mn, dn) @ acc + dn.qfrc_bias - dn.qfrc_passive
    return (q, qd, p, pd, u, tau, None), _qacc(plant, d, tau), u


def _hyd_eval(plant: HydraulicPlant, state, g, f, u_held, first):
    q, qd, pressure = state
    d = _forward(plant.model, plant.data, q, qd)
    p, _, pd = _site(plant.model, d, plant.site, qd)
    tau = plant.params.D_m * pressure  # (6)
    qacc = _qacc(plant, d, tau)
    y = q if plant.measurement == "position" else jnp.concatenate([q, qd, qacc])
    u = g @ y + f
    if plant.u_max is not None:
        u = jnp.clip(u, -plant.u_max, plant.u_max)
    u = jnp.where(first, u, u_held)
    return (q, qd, p, pd, u, tau, pressure), qacc, u


def _integrate(plant, state, qacc: Array, u: Array):
    """Semi-implicit Euler (MuJoCo's) for the arm; exact exponential step of (5) with ``q'+``."""
    q, qd, pressure = state
    qd = qd + plant.dt * qacc
    q = q + plant.dt * qd
    if pressure is not None:
        prm = plant.params
        x = prm.C * plant.dt
        small = jnp.abs(x) < 1e-6
        phi = jnp.where(small, 1.0 + 0.5 * x, jnp.expm1(x) / jnp.where(small, 1.0, x))
        pressure = jnp.exp(x) * pressure + plant.dt * phi * (prm.D * qd + prm.B * u)
    return q, qd, pressure


# ------------------------------------------------------------------------------------ rollout
def _substeps(period: float, dt: float) -> int:
    ratio = float(period) / dt
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(ratio, 1.0):
        raise ValueError(
            f"controller period {period!r} s must be a positive integer multiple of the plant "
            f"step dt = {dt!r} s (period / dt = {ratio:.9g})"
        )
    return n


def _io_shape(plant) -> tuple[int, int, str]:
    """``(m, n_meas, name of the measured state)`` of the plant's controller."""
    nv = plant.model.nv
    if isinstance(plant, ComputedTorquePlant):
        m = nv if plant.space == "joint" else len(plant.task_axes)
        return m, 2 * m, "[q; q']" if plant.space == "joint" else "[p; p']"
    if plant.measurement == "position":
        return nv, nv, "q"
    return nv, 3 * nv, "[q; q'; q'']"


def _check_shapes(plant, controller: AffineController, q0: Array) -> None:
    nv = plant.model.nv
    m, n, what = _io_shape(plant)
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
    plant: ComputedTorquePlant | HydraulicPlant,
    controller: AffineController,
    q0: ArrayLike,
    qd0: ArrayLike | None = None,
    pressure0: ArrayLike | None = None,
) -> Rollout:
    """Simulate ``Nsteps = Nc * period / dt`` plant steps under the sampled controller.

    Sample ``k`` measures the state at ``t = k * period``, computes ``u_k = G_k y + f_k`` and
    holds it for ``period / dt`` steps; the last sample ``Nc`` is only reported (final row).

    Args:
        plant: from :func:`computed_torque_plant` or :func:`hydraulic_plant`.
        controller: ``AffineController`` with gains ``(Nc+1, m, n_meas)``.
        q0, qd0: ``(nv,)`` initial joint positions and velocities (default ``qd0 = 0``).
        pressure0: ``(nv,)`` initial load pressures (hydraulic); default the holding pressure
            ``(qfrc_bias - qfrc_passive) / D_m`` at ``(q0, qd0)``, so that ``q''(0) = 0``.

    Returns:
        :class:`Rollout` with ``Nsteps + 1`` rows; dtype of the plant (follows ``jax_enable_x64``).
    """
    dtype = plant.data.qpos.dtype
    q0 = jnp.asarray(q0, dtype)
    _check_shapes(plant, controller, q0)
    n_sub = _substeps(controller.period, plant.dt)
    qd0 = jnp.zeros_like(q0) if qd0 is None else jnp.broadcast_to(jnp.asarray(qd0, dtype), q0.shape)
    if isinstance(plant, HydraulicPlant):
        evaluate = partial(_hyd_eval, plant)
        if pressure0 is None:
            d0 = _forward(plant.model, plant.data, q0, qd0)
            pressure0 = (d0.qfrc_bias - d0.qfrc_passive) / plant.params.D_m
        pressure0 = jnp.broadcast_to(jnp.asarray(pressure0, dtype), q0.shape)
    else:
        evaluate, pressure0 = partial(_ct_eval, plant), None
    gains, ff = controller.gains, controller.feedforward
    u0 = jnp.zeros(ff.shape[-1:], jnp.result_type(dtype, ff.dtype, gains.dtype))

    # Rematerialised under reverse mode: the backward pass recomputes each step from its carry
    # instead of storing the MJX intermediates (about 33 kB per step for the 2-link arm): the
    # gradient of a batch of 64 x 1000 steps runs 1.8x faster on CPU, and batches of 1024 fit.
    @jax.checkpoint
    def step(carry, xs):
        state, u_held = carry
        g, f, first = xs
        out, qacc, u = evaluate(state, g, f, u_held, first)
        return (_integrate(plant, state, qacc, u), u), out

    # One flat scan over all Nsteps + 1 rows (the last integration is discarded): a nested
    # sample/substep scan plus a separate final evaluation doubles the reverse-mode compile time.
    n_steps = n_sub * (gains.shape[0] - 1)
    xs = (
        jnp.repeat(gains, n_sub, axis=0)[: n_steps + 1],
        jnp.repeat(ff, n_sub, axis=0)[: n_steps + 1],
        jnp.arange(n_steps + 1) % n_sub == 0,
    )
    _, outs = jax.lax.scan(step, ((q0, qd0, pressure0), u0), xs)
    t = plant.dt * jnp.arange(n_steps + 1, dtype=dtype)
    return Rollout(t, *outs)
