"""Bringing a robot into the MJX plants: MJCF or URDF models, their limits and settings.

* :func:`load_model` -- a built-in arm, an MJCF or URDF path, an XML string or an ``MjModel``
  (MuJoCo compiles URDF itself). The plants integrate with semi-implicit Euler at their own
  ``dt``; where the model says otherwise (``opt.timestep``, ``opt.integrator``) the plant's
  choice is used and a :class:`ModelSettingsWarning` says so, instead of replacing it silently.
* :func:`model_limits` -- the limits the model declares, per dof: actuator ``ctrlrange`` /
  ``forcerange`` (times the gear) and joint ``actuatorfrcrange`` as torque limits, the actuator
  ``ctrlrange`` as command limits, joint ``range`` as position limits. The plant factories use
  them for every limit that is not given.
* :func:`with_payload`, :func:`joint_inertia` -- a point mass at a site; ``diag M(q)``.
* :func:`angle_unit`, :func:`degree_range_warning` -- MuJoCo reads an MJCF's angles in degrees
  unless ``<compiler angle="radian"/>`` says otherwise: joint ranges written in radians then
  become 57 times narrower, which joint references then leave by far.
"""

from __future__ import annotations

import copy
import os
import warnings
import xml.etree.ElementTree as ET
from typing import NamedTuple

import mujoco
import numpy as np
from jax.typing import ArrayLike

from lqtjax.mjx import models as mjx_models

BUILTIN_MODELS = {
    "two_link": mjx_models.two_link_arm_xml,
    "hydraulic_arm": mjx_models.hydraulic_arm_xml,
    "hydraulic_hinge": mjx_models.hydraulic_hinge_xml,
}
#: The one integrator the plants implement (MuJoCo's semi-implicit Euler).
INTEGRATOR = mujoco.mjtIntegrator.mjINT_EULER

ModelLike = str | os.PathLike | mujoco.MjModel


class ModelSettingsWarning(UserWarning):
    """The model's ``opt.timestep`` or ``opt.integrator`` differs from the plant's (the plant's
    is used)."""


class ModelLimits(NamedTuple):
    """Limits declared by a model, one entry per dof (``inf`` / ``-inf`` where none is set).

    Attributes:
        tau_max: ``(nv,)`` joint torque (force) limit: the sum over the actuators that drive the
            joint of ``|gear| * min(|ctrlrange|)`` (control-limited) or ``|gear| *
            min(|forcerange|)`` (force-limited; the tighter of the two), capped by the joint's
            ``actuatorfrcrange`` (URDF ``effort``). Asymmetric ranges give the symmetric box
            inside them.
        ctrl_max: ``(nv,)`` ``min(|ctrlrange|)`` of the actuator on the joint (the valve command
            of a hydraulic arm).
        q_min, q_max: ``(nv,)`` joint ``range`` of limited joints.
    """

    tau_max: tuple[float, ...]
    ctrl_max: tuple[float, ...]
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]

    def given(self, name: str) -> np.ndarray | None:
        """The limit ``name`` as an array, or None when the model sets it for no dof."""
        v = np.asarray(getattr(self, name), float)
        return v if np.any(np.isfinite(v)) else None


def _source(model: ModelLike) -> tuple[mujoco.MjModel, str]:
    """The compiled model and its kind: ``"builtin"``, ``"urdf"`` or ``"mjcf"``."""
    if isinstance(model, mujoco.MjModel):
        return copy.deepcopy(model), "mjcf"
    if isinstance(model, str) and model in BUILTIN_MODELS:
        return mujoco.MjModel.from_xml_string(BUILTIN_MODELS[model]()), "builtin"
    if isinstance(model, str) and model.lstrip().startswith("<"):
        kind = "urdf" if "<robot" in model and "<mujoco" not in model else "mjcf"
        return mujoco.MjModel.from_xml_string(model), kind
    if isinstance(model, str | os.PathLike) and os.path.isfile(model):
        path = os.fspath(model)
        kind = "urdf" if path.lower().endswith(".urdf") else "mjcf"
        return mujoco.MjModel.from_xml_path(path), kind
    raise ValueError(
        f"model must be one of {sorted(BUILTIN_MODELS)}, an MJCF or URDF path or XML string, or "
        f"a mujoco.MjModel; got {model!r}"
    )


def load_model(model: ModelLike, dt: float | None = None, *, warn: bool = True) -> mujoco.MjModel:
    """A fresh ``MjModel`` set up for the plants: ``opt.timestep = dt`` and Euler integration.

    Args:
        model: a built-in name (:data:`BUILTIN_MODELS`), an MJCF or URDF path (``.urdf``), an
            XML string (``<mujoco>`` or ``<robot>``) or an ``MjModel`` (copied).
        dt: the plant step in s; None keeps the model's ``opt.timestep``.
        warn: warn (:class:`ModelSettingsWarning`) when an MJCF's timestep differs from ``dt``
            or its integrator is not Euler. URDF has no timestep, so only ``dt`` counts there.
    """
    m, kind = _source(model)
    if dt is not None:
        if not (isinstance(dt, int | float) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if warn and kind == "mjcf" and not np.isclose(m.opt.timestep, dt, rtol=1e-9, atol=0):
            warnings.warn(f"the model's timestep {m.opt.timestep!r} s differs from the plant's "
                          f"dt = {dt!r} s; the plant steps at dt", ModelSettingsWarning,
                          stacklevel=3)
        m.opt.timestep = dt
    if m.opt.integrator != INTEGRATOR:
        if warn:
            name = mujoco.mjtIntegrator(m.opt.integrator).name
            warnings.warn(f"the model's integrator {name} differs from the plant's semi-implicit "
                          "Euler (mjINT_EULER); the plant integrates with Euler",
                          ModelSettingsWarning, stacklevel=3)
        m.opt.integrator = INTEGRATOR
    return m


def model_limits(m: mujoco.MjModel) -> ModelLimits:
    """The limits ``m`` declares, per dof (see :class:`ModelLimits`); hinge and slide joints."""
    nv = m.nv
    tau, ctrl = np.zeros(nv), np.full(nv, np.inf)
    limited = np.zeros(nv, bool)
    for a in range(m.nu):
        if m.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT:
            continue
        dof = int(m.jnt_dofadr[m.actuator_trnid[a, 0]])
        gear = abs(float(m.actuator_gear[a, 0]))
        lim = np.inf
        if m.actuator_ctrllimited[a]:
            c = float(np.min(np.abs(m.actuator_ctrlrange[a])))
            ctrl[dof] = min(ctrl[dof], c)
            lim = gear * c
        if m.actuator_forcelimited[a]:
            lim = min(lim, gear * float(np.min(np.abs(m.actuator_forcerange[a]))))
        tau[dof] += lim
        limited[dof] = True
    tau[~limited] = np.inf
    qmin, qmax = np.full(nv, -np.inf), np.full(nv, np.inf)
    for j in range(m.njnt):
        dof = int(m.jnt_dofadr[j])
        if m.jnt_actfrclimited[j]:
            tau[dof] = min(tau[dof], float(np.min(np.abs(m.jnt_actfrcrange[j]))))
        if m.jnt_limited[j]:
            qmin[dof], qmax[dof] = (float(v) for v in m.jnt_range[j])
    return ModelLimits(*(tuple(float(v) for v in a) for a in (tau, ctrl, qmin, qmax)))


def site_id(m: mujoco.MjModel, site: str | None) -> int:
    """The id of the site named ``site`` (-1 for None); ValueError listing the sites."""
    if site is None:
        return -1
    sid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, site)
    if sid < 0:
        names = [m.site(i).name for i in range(m.nsite)]
        raise ValueError(f"model has no site named {site!r} (sites: {names}); pass site=None "
                         "for no end-effector output")
    return sid


def with_payload(model: ModelLike, mass: float, site: str = "ee") -> mujoco.MjModel:
    """A copy of ``model`` with a point mass ``mass`` (kg) rigidly fixed at ``site``.

    The mass is merged into the site's body (mass, centre of mass, and the inertia tensor by the
    parallel-axis theorem, re-diagonalised into ``body_inertia``/``body_iquat``).
    """
    m = load_model(model, warn=False)
    if mass < 0:
        raise ValueError(f"payload must be a non-negative mass in kg, got {mass!r}")
    if site is None:
        raise ValueError("a payload needs the site it is fixed at, got site=None")
    sid = site_id(m, site)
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
    m = load_model(model, warn=False)
    d = mujoco.MjData(m)
    if q is not None:
        d.qpos[:] = np.asarray(q)
    mujoco.mj_forward(m, d)
    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, full)
    return np.diag(full).copy()


def check_configuration(m: mujoco.MjModel, q: ArrayLike | None) -> tuple[np.ndarray, str]:
    """``(q, description)`` of the configuration a plant is checked at: ``q`` when given, else
    the keyframe ``"home"`` when the model has one, else ``qpos0``."""
    if q is not None:
        q = np.asarray(q, float)
        if q.shape != (m.nq,):
            raise ValueError(f"q_check must have shape ({m.nq},) (the model's nq), got {q.shape}")
        return q, "q_check"
    key = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_KEY, "home")
    if key >= 0:
        return m.key_qpos[key].copy(), "keyframe 'home'"
    return m.qpos0.copy(), "qpos0"


def task_jacobian(m: mujoco.MjModel, site: int, axes: tuple[int, ...], q: ArrayLike) -> np.ndarray:
    """The site's translational Jacobian at ``q`` along world ``axes``, ``(len(axes), nv)``."""
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(q)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    jac = np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jac, None, site)
    return jac[np.asarray(axes)]


def check_task_jacobian(m: mujoco.MjModel, site: int, axes: tuple[int, ...],
                        q: ArrayLike | None = None, rcond: float = 1e-6) -> None:
    """ValueError when the task Jacobian is rank deficient (``s_min <= rcond * s_max``) at the
    configuration of :func:`check_configuration`; the message names the configuration."""
    q, what = check_configuration(m, q)
    s = np.linalg.svd(task_jacobian(m, site, axes, q), compute_uv=False)
    if s[-1] <= rcond * max(s[0], np.finfo(float).tiny):
        raise ValueError(
            f"the task Jacobian of site {m.site(site).name!r} along axes {axes} is singular at "
            f"{what} q = {np.round(q, 6).tolist()} (singular values {np.round(s, 9).tolist()}, "
            f"rank {int(np.sum(s > rcond * s[0]))} < {len(axes)}); give q_check, or a keyframe "
            "'home', at a configuration away from the singularity, or other task_axes"
        )


def angle_unit(model) -> str | None:
    """The unit MuJoCo read an MJCF's angles in (joint ``range`` of hinges, ...): ``"radian"``
    or ``"degree"`` (MuJoCo's default, without ``<compiler angle="radian"/>``); None for a
    built-in, a URDF (always radians), an ``MjModel`` or an XML that does not parse here."""
    if not isinstance(model, str | os.PathLike) or model in BUILTIN_MODELS:
        return None
    try:
        if isinstance(model, str) and model.lstrip().startswith("<"):
            root = ET.fromstring(model)
        elif os.path.isfile(model) and not os.fspath(model).lower().endswith(".urdf"):
            root = ET.parse(model).getroot()
        else:
            return None
    except (ET.ParseError, OSError):
        return None
    if root.tag != "mujoco":
        return None
    units = [c.get("angle") for c in root.iter("compiler") if c.get("angle")]
    return units[-1] if units else "degree"


def degree_range_warning(m: mujoco.MjModel, unit: str | None, reference: ArrayLike) -> str | None:
    """A warning when an MJCF read in degrees (``unit``, :func:`angle_unit`) has hinge ranges
    that the joint-space ``reference`` ``(..., nq)`` [rad] leaves by far (by more than the
    range's width): ranges most likely written in radians. None otherwise."""
    r = np.asarray(reference, float)
    if unit != "degree" or m.nq != m.nv or r.shape[-1] != m.nq:
        return None
    far = []
    for j in range(m.njnt):
        if not m.jnt_limited[j] or m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        lo, hi = (float(v) for v in m.jnt_range[j])
        q = r[..., m.jnt_qposadr[j]]
        if max(lo - q.min(), q.max() - hi) > hi - lo:
            far.append(f"joint {m.joint(j).name or j!r}: range [{np.degrees(lo):.4g}, "
                       f"{np.degrees(hi):.4g}] deg = [{lo:.3g}, {hi:.3g}] rad, references "
                       f"[{q.min():.3g}, {q.max():.3g}] rad")
    if not far:
        return None
    return ("the MJCF has no <compiler angle=\"radian\"/>, so MuJoCo read its joint ranges in "
            "degrees (its default), and the references leave them by far: " + "; ".join(far)
            + "; if the ranges are in radians, add <compiler angle=\"radian\"/> to the model")
