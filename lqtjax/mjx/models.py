"""MJCF models of the paper's manipulators, written for lqtjax (strings and geometry; no mujoco).

Every model is contact-free (``contype = conaffinity = 0``), has no joint limits, no joint damping,
no friction loss and no actuators: torques enter through ``qfrc_applied`` (see
:mod:`lqtjax.mjx.plants`). Inertias are given explicitly with ``<inertial>`` so that the numbers
below are the model, independent of geom shapes.

* :func:`two_link_arm_xml` -- planar 2-link arm of §5 (computed torque, eq. (2)).
  Both hinges are about ``z``; gravity is left on along ``-z``, perpendicular to the plane of
  motion, so it exerts no joint torque (``qfrc_bias`` has no gravity part) and the arm behaves
  exactly like a horizontal SCARA-type arm. The end effector is the site ``"ee"``.
* :func:`hydraulic_arm_xml` -- a 3-joint arm in the spirit of the Trallfa TR400 of §6:
  waist about ``z``, shoulder and elbow about horizontal ``y`` axes, gravity on. The upper arm
  and the forearm move in the vertical plane through the waist axis, so ``M[0, 1] = M[0, 2] = 0``
  and the inertia coupling is between joints 2 and 3 only.
* :func:`hydraulic_hinge_xml` -- one hinge about ``z`` with a given inertia, for checking the
  third-order joint model (7)-(9).
* :data:`TWO_LINK_PATH` / :func:`two_link_path` -- the §5 reference (Fig. 1) placed in the
  default 2-link arm's workspace.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from lqtjax.paths import references

#: ``references.lines_and_arcs`` keywords that place the §5 "D" in the default 2-link arm's
#: workspace: the paper's ``R = 0.5`` m, ``ds/dt = 1`` m/s and sharp corner at ``t = 1`` s, with
#: sides of 0.25 m (the paper gives none; 0.5 m would make the D 1 m tall, beyond the 1.3 m
#: reach). The D spans ``[-0.5, 0.5] x [0.45, 1.2]`` m: ``0.45 <= |p| <= 1.2`` m and
#: ``|sin q2| >= 0.63`` along it (elbow ``+1``), far from the singularity ``sin q2 = 0``.
TWO_LINK_PATH = {
    "radius": 0.5,
    "speed": 1.0,
    "corner_time": 1.0,
    "side_length": 0.25,
    "start": (-0.5, 0.45),
}

_HEADER = """<mujoco model="{name}">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{dt}" gravity="0 0 -9.81" integrator="Euler"/>
  <default>
    <joint type="hinge" limited="false" damping="0" armature="0" frictionloss="0"/>
    <geom contype="0" conaffinity="0" rgba="0.6 0.6 0.7 1"/>
  </default>
  <worldbody>
"""

_FOOTER = """  </worldbody>
</mujoco>
"""


def _rod_inertia(mass: float, length: float, radius: float, axis: int) -> str:
    """Principal inertias of a solid cylinder of the given length along body ``axis``."""
    along = 0.5 * mass * radius**2
    across = mass * (3.0 * radius**2 + length**2) / 12.0
    diag = [across, across, across]
    diag[axis] = along
    return " ".join(f"{v:.10g}" for v in diag)


def two_link_arm_xml(
    l1: float = 0.7,
    l2: float = 0.6,
    m1: float = 3.0,
    m2: float = 2.0,
    payload: float = 0.0,
    dt: float = 1e-3,
) -> str:
    """The planar 2-link arm (§5): hinges ``shoulder`` and ``elbow`` about ``z``, site ``"ee"``.

    The links are uniform rods (radius 4 cm) along the body ``x`` axes, so at ``q = 0`` the arm is
    stretched along world ``x``; the end effector is at
    ``p = (l1 cos q1 + l2 cos(q1 + q2), l1 sin q1 + l2 sin(q1 + q2))`` in the plane ``z = 0``.
    Reach: ``|l1 - l2| <= |p| <= l1 + l2`` (0.1 m to 1.3 m by default); the Jacobian is singular at
    ``sin q2 = 0``. With the default links the box ``-0.6 <= x <= 0.6``, ``0.35 <= y <= 1.1``
    keeps ``|sin q2| >= 0.5`` (``0.35 <= |p| <= 1.25``); the §5 path :func:`two_link_path` spans
    ``[-0.5, 0.5] x [0.45, 1.2]`` (``|sin q2| >= 0.63``). The 1 m x 1 m "D" of
    ``references.lines_and_arcs``' defaults does not fit this arm; links of 1.0 m and 0.8 m hold
    ``-0.75 <= x <= 0.75``, ``0.5 <= y <= 1.5`` at ``|sin q2| >= 0.49``.
    The keyframe ``"home"`` (elbow at 90 degrees, ``q = (0, pi/2)``) is where a task-space plant
    checks the Jacobian's rank (see ``mjx_plants.computed_torque_plant``).

    Args:
        l1, l2: link lengths in m.
        m1, m2: link masses in kg.
        payload: optional point mass in kg at the ``"ee"`` site (a welded body named
            ``"payload"``); ``mjx_plants.with_payload`` does the same to a compiled model.
        dt: ``opt.timestep`` in s.

    Returns:
        MJCF XML string.
    """
    body = f"""    <body name="link1">
      <joint name="shoulder" axis="0 0 1"/>
      <inertial pos="{l1 / 2} 0 0" mass="{m1}" diaginertia="{_rod_inertia(m1, l1, 0.04, 0)}"/>
      <geom type="capsule" fromto="0 0 0 {l1} 0 0" size="0.04"/>
      <body name="link2" pos="{l1} 0 0">
        <joint name="elbow" axis="0 0 1"/>
        <inertial pos="{l2 / 2} 0 0" mass="{m2}" diaginertia="{_rod_inertia(m2, l2, 0.04, 0)}"/>
        <geom type="capsule" fromto="0 0 0 {l2} 0 0" size="0.035"/>
        <site name="ee" pos="{l2} 0 0" size="0.02"/>
{_payload_body(payload, f"{l2} 0 0")}      </body>
    </body>
"""
    home = '  <keyframe>\n    <key name="home" qpos="0 1.5707963267948966"/>\n  </keyframe>\n'
    return _HEADER.format(name="lqtjax_two_link", dt=dt) + body + _FOOTER.replace(
        "</mujoco>", home + "</mujoco>")


def hydraulic_arm_xml(
    column_height: float = 0.8,
    upper_arm: float = 0.9,
    forearm: float = 1.0,
    masses: tuple[float, float, float] = (40.0, 25.0, 15.0),
    payload: float = 0.0,
    dt: float = 1e-3,
) -> str:
    """A 3-joint hydraulic arm in the spirit of the Trallfa TR400 (§6); site ``"ee"`` at the wrist.

    Joints: ``waist`` about world ``z`` at the base; ``shoulder`` about ``y`` at the top of the
    column (height ``column_height``); ``elbow`` about ``y`` at the end of the upper arm. At
    ``q = 0`` the upper arm points up (``+z``) and the forearm points forward (``+x``), so the
    wrist is at ``(forearm, 0, column_height + upper_arm)``; positive shoulder/elbow angles tip
    the arm forward and down (right-hand rule about ``+y``). Gravity (``-z``) loads the shoulder
    and elbow, not the waist. The numbers are illustrative, not identified from a TR400.

    Args:
        column_height, upper_arm, forearm: lengths in m.
        masses: column, upper arm and forearm masses in kg (uniform cylinders).
        payload: optional point mass in kg at the wrist (spray gun).
        dt: ``opt.timestep`` in s.

    Returns:
        MJCF XML string.
    """
    mc, mu, mf = masses
    h, a, f = column_height, upper_arm, forearm
    body = f"""    <body name="column">
      <joint name="waist" axis="0 0 1"/>
      <inertial pos="0 0 {h / 2}" mass="{mc}" diaginertia="{_rod_inertia(mc, h, 0.15, 2)}"/>
      <geom type="cylinder" fromto="0 0 0 0 0 {h}" size="0.15"/>
      <body name="upper_arm" pos="0 0 {h}">
        <joint name="shoulder" axis="0 1 0"/>
        <inertial pos="0 0 {a / 2}" mass="{mu}" diaginertia="{_rod_inertia(mu, a, 0.08, 2)}"/>
        <geom type="capsule" fromto="0 0 0 0 0 {a}" size="0.08"/>
        <body name="forearm" pos="0 0 {a}">
          <joint name="elbow" axis="0 1 0"/>
          <inertial pos="{f / 2} 0 0" mass="{mf}" diaginertia="{_rod_inertia(mf, f, 0.06, 0)}"/>
          <geom type="capsule" fromto="0 0 0 {f} 0 0" size="0.06"/>
          <site name="ee" pos="{f} 0 0" size="0.03"/>
{_payload_body(payload, f"{f} 0 0")}        </body>
      </body>
    </body>
"""
    return _HEADER.format(name="lqtjax_hydraulic_arm", dt=dt) + body + _FOOTER


def hydraulic_hinge_xml(inertia: float = 1.0, dt: float = 1e-3) -> str:
    """One hinge about ``z`` whose rotor has moment of inertia ``inertia`` (kg m^2) about the axis.

    No gravity torque (axis parallel to gravity), no bias forces: ``M = [[inertia]]``, ``c = 0``,
    so a load-pressure actuator on it is exactly the third-order model (7)-(9).
    """
    body = f"""    <body name="rotor">
      <joint name="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="{inertia} {inertia} {inertia}"/>
      <geom type="cylinder" fromto="0 0 -0.05 0 0 0.05" size="0.2"/>
      <site name="ee" pos="0.2 0 0" size="0.02"/>
    </body>
"""
    return _HEADER.format(name="lqtjax_hydraulic_hinge", dt=dt) + body + _FOOTER


def _payload_body(mass: float, pos: str) -> str:
    if mass == 0.0:
        return ""
    if mass < 0.0:
        raise ValueError(f"payload must be a non-negative mass in kg, got {mass!r}")
    return (
        f'        <body name="payload" pos="{pos}">\n'
        f'          <inertial pos="0 0 0" mass="{mass}" diaginertia="1e-9 1e-9 1e-9"/>\n'
        f"        </body>\n"
    )


def two_link_ik(p: ArrayLike, l1: float = 0.7, l2: float = 0.6, elbow: int = 1) -> Array:
    """Joint angles ``(..., 2)`` of the 2-link arm with end effector at ``p`` ``(..., 2)``.

    ``elbow = +1`` gives ``q2 > 0`` (elbow to the right of the base-to-hand line), ``-1`` the
    mirror. NaN outside the reachable annulus ``|l1 - l2| <= |p| <= l1 + l2``.
    """
    p = jnp.asarray(p)
    x, y = p[..., 0], p[..., 1]
    c2 = (x**2 + y**2 - l1**2 - l2**2) / (2.0 * l1 * l2)
    q2 = elbow * jnp.arccos(jnp.where(jnp.abs(c2) <= 1.0, c2, jnp.nan))
    q1 = jnp.arctan2(y, x) - jnp.arctan2(l2 * jnp.sin(q2), l1 + l2 * jnp.cos(q2))
    return jnp.stack([q1, q2], axis=-1)


def two_link_path(dt: float, n_steps: int, **overrides) -> Array:
    """The §5 lines-and-arc reference placed by :data:`TWO_LINK_PATH`, ``(n_steps+1, 2)`` in m;
    the motion ends at ``t = 1 + 0.25 + pi/2 + 0.25 = 3.07`` s (``overrides`` replace keys)."""
    return references.lines_and_arcs(dt, n_steps, **{**TWO_LINK_PATH, **overrides})
