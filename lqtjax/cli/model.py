"""``lqtjax generate --model``: a robot whose joints are the plan's axes (joint space).

The model (a URDF or MJCF file, or a built-in arm name) gives, per axis:

* the joint's **range**: a warning (stderr, summary, metadata.json) names every joint whose
  references leave it, by how much and on which paths; an MJCF read in degrees adds the hint of
  :func:`lqtjax.mjx.load.degree_range_warning`;
* a URDF's **velocity limit** (``<limit velocity=...>``; MuJoCo ignores it, so it is read from
  the URDF itself): the default ``--vmax`` when ``--vmax`` is not given and every axis's joint
  has one (> 0). That limit, like any limit read from a model, is announced as a warning and
  written in the summary (``limits_from_model``).

Axes map to joints by name when every waypoint column is a joint's name, else in order when the
counts agree (a URDF's movable joints in file order; an MJCF's joints in MuJoCo's order);
otherwise a ValueError names both lists. Positions are radians (metres for prismatic joints).
"""

from __future__ import annotations

import math
import os
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import numpy as np

__all__ = ["JointModel", "apply", "load", "mujoco_joints", "range_warnings", "read_urdf"]

MOVABLE = ("revolute", "continuous", "prismatic")
RANGE_TOLERANCE = 1e-6  # [rad or m]: references within this of a range end are inside it


class JointModel(NamedTuple):
    """The model's joints used as axes, in axis order."""

    name: str  # the --model argument
    kind: str  # "urdf", "mjcf" or "builtin"
    joints: list[str]
    lower: np.ndarray  # (p,) float64, -inf where unlimited
    upper: np.ndarray  # (p,) float64, +inf where unlimited
    velocity: np.ndarray  # (p,) float64, nan where not given (only URDFs give it)
    degree_hint: str | None  # an MJCF read in degrees whose ranges the references leave by far


def read_urdf(path: str | os.PathLike) -> list[dict]:
    """The movable joints of a URDF in file order: ``name``, ``type``, ``lower``, ``upper``
    (``-inf``/``inf`` for continuous joints or no ``<limit>``), ``velocity`` (nan if absent)."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as err:
        raise ValueError(f"--model {path}: cannot read the URDF: {err}") from None
    if root.tag != "robot":
        raise ValueError(f"--model {path}: not a URDF (root element <{root.tag}>, expected "
                         "<robot>)")
    out = []
    for j in root.iter("joint"):
        kind = j.get("type", "")
        if kind not in MOVABLE:
            continue
        lim = j.find("limit")

        def num(key, default, lim=lim, j=j):
            text = None if lim is None else lim.get(key)
            if text is None:
                return default
            try:
                return float(text)
            except ValueError:
                raise ValueError(f"--model {path}: joint {j.get('name')!r}: limit {key}="
                                 f"{text!r} is not a number") from None

        lo, hi = (-math.inf, math.inf) if kind == "continuous" else (num("lower", -math.inf),
                                                                       num("upper", math.inf))
        out.append({"name": j.get("name", f"joint{len(out)}"), "type": kind, "lower": lo,
                    "upper": hi, "velocity": num("velocity", math.nan)})
    return out


def _mujoco_joints(spec: str) -> tuple[list[dict], str, object]:
    """An MJCF's or built-in's joints (MuJoCo's order) and its kind, and the MjModel."""
    import mujoco

    from lqtjax.mjx import load as mload

    m = mload.load_model(spec, warn=False)
    kind = "builtin" if spec in mload.BUILTIN_MODELS else "mjcf"
    out = []
    for j in range(m.njnt):
        if int(m.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE),
                                      int(mujoco.mjtJoint.mjJNT_SLIDE)):
            continue
        lo, hi = (float(v) for v in m.jnt_range[j]) if m.jnt_limited[j] else (-math.inf,
                                                                               math.inf)
        out.append({"name": m.joint(j).name or f"joint{j}", "lower": lo, "upper": hi,
                    "velocity": math.nan, "qpos": int(m.jnt_qposadr[j])})
    return out, kind, m


def mujoco_joints(spec: str) -> JointModel:
    """Every hinge and slide joint of ``spec`` (MJCF, URDF or built-in) in MuJoCo's order (that
    of ``qpos`` for such arms), with the ranges MuJoCo compiled; no velocity limits."""
    joints, kind, _ = _mujoco_joints(spec)
    return JointModel(str(spec), "urdf" if str(spec).lower().endswith(".urdf") else kind,
                      [j["name"] for j in joints], np.array([j["lower"] for j in joints], float),
                      np.array([j["upper"] for j in joints], float),
                      np.full(len(joints), np.nan), None)


def load(spec: str, axes: list[str], reference: np.ndarray) -> JointModel:
    """The joints of ``spec`` mapped to ``axes`` (see the module docstring); ``reference``
    ``(..., N+1, p)`` is used only for an MJCF's degree hint."""
    is_urdf = str(spec).lower().endswith(".urdf")
    if is_urdf or (os.sep in str(spec) or str(spec).endswith(".xml")):
        if not Path(spec).is_file():
            raise ValueError(f"--model {spec}: no such file")
    m, hint = None, None
    if is_urdf:
        joints, kind = read_urdf(spec), "urdf"
    else:
        try:
            joints, kind, m = _mujoco_joints(spec)
        except ImportError as err:
            raise ValueError(f"--model {spec}: reading an MJCF needs mujoco ({err}); a URDF "
                             "is read without it") from None
        except (ValueError, TypeError) as err:
            raise ValueError(f"--model {spec}: {err}") from None
    names = [j["name"] for j in joints]
    if set(axes) <= set(names) and len(set(axes)) == len(axes):
        picked = [joints[names.index(a)] for a in axes]
    elif len(axes) == len(joints):
        picked = joints
    else:
        raise ValueError(f"--model {spec}: its {len(joints)} movable joints {names} do not match "
                         f"the waypoints' {len(axes)} axes {list(axes)}: name the columns after "
                         "the joints or give one column per joint, in order")
    if m is not None:
        from lqtjax.mjx import load as mload

        qs = np.full((*reference.shape[:-1], m.nq), np.nan)
        for i, j in enumerate(picked):
            qs[..., j["qpos"]] = reference[..., i]
        if not np.isnan(qs).any():
            hint = mload.degree_range_warning(m, mload.angle_unit(spec), qs)
    return JointModel(str(spec), kind, [j["name"] for j in picked],
                      np.array([j["lower"] for j in picked], float),
                      np.array([j["upper"] for j in picked], float),
                      np.array([j["velocity"] for j in picked], float), hint)


def range_warnings(model: JointModel, reference: np.ndarray, mask: np.ndarray,
                   path_ids: list[str], unit: str = "rad", label: str | None = None) -> list[str]:
    """One warning per joint whose references ``(B, N+1, p)`` (their own samples, ``mask``
    ``(B, N+1)``) leave its range by more than :data:`RANGE_TOLERANCE`; ``label`` names the
    model in the message (default ``--model <name>``)."""
    label = label or f"--model {model.name}"
    out = []
    for i, joint in enumerate(model.joints):
        lo, hi = model.lower[i], model.upper[i]
        q = np.where(mask, reference[..., i], np.nan)
        below = np.nanmax(lo - q, axis=-1)  # (B,) by how much each path goes below
        above = np.nanmax(q - hi, axis=-1)
        worst = np.maximum(below, above)
        bad = np.flatnonzero(worst > RANGE_TOLERANCE)
        if bad.size == 0:
            continue
        ids = [path_ids[b] for b in bad[:5]] + (["..."] if bad.size > 5 else [])
        out.append(f"{label}: joint {joint!r} (axis {i}) has range [{lo:.6g}, "
                   f"{hi:.6g}] {unit}; the references of {bad.size} path(s) leave it by up to "
                   f"{float(worst.max()):.4g} {unit} (paths {', '.join(ids)})")
    if model.degree_hint:
        out.append(model.degree_hint)
    return out


def apply(args, inputs) -> tuple[list[str], dict]:
    """Read ``--model`` for ``generate``: the warnings, and the limits read from it (``{}``, or
    ``{"vmax": [...]}`` when it set ``args.vmax``). Without ``--model``: ``([], {})``."""
    if getattr(args, "model", None) is None:
        return [], {}
    flat = inputs.reference.reshape(-1, *inputs.reference.shape[-2:])
    model = load(args.model, list(inputs.axes), inputs.reference)
    warnings = range_warnings(model, flat, inputs.mask.reshape(flat.shape[:2]), inputs.path_ids,
                              args.unit)
    read = {}
    if args.vmax is None:
        v = model.velocity
        if np.all(np.isfinite(v) & (v > 0)):
            args.vmax = ",".join(repr(float(x)) for x in v)
            read["vmax"] = [float(x) for x in v]
            warnings.append(f"--vmax {args.vmax} read from --model {model.name} (the URDF's "
                            f"joint velocity limits of {', '.join(model.joints)}); pass --vmax "
                            "to set others")
        elif model.kind == "urdf":
            missing = [j for j, x in zip(model.joints, v, strict=True) if not (x > 0)]
            warnings.append(f"--model {model.name}: no velocity limit for joint(s) {missing}, so "
                            "no --vmax is read from it")
    return warnings, read
