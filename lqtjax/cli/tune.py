"""``lqtjax tune --config tune.toml``: tune the LQT weights from a TOML (or JSON) file.

The config (every table optional but ``[references]`` needs ``file`` or the built-in paths)::

    [plant]
    kind = "computed_torque"     # "linear" (a double integrator per axis), "computed_torque",
                                 # "hydraulic"
    model = "two_link"           # MJX kinds: a built-in name, or an MJCF / URDF path
                                 # (relative to the config file)
    space = "task"               # computed_torque: "joint" or "task"
    dt = 0.001                   # plant step [s] (MJX: default the model's timestep)
    site = "ee"                  # MJX: the end-effector site ("" for none, e.g. a URDF)
    dof = 2                      # linear: axes
    method = "continuous"        # linear: lqt.solve's method ("discrete": exact ZOH)
    [limits]                     # each optional; MJX plants default to the model's limits
    tau_max = [25.0, 6.0]        # computed_torque: joint torques [N m]
    u_max = 8.0                  # linear: acceleration; hydraulic: valve command
    pressure_max = [150.0, 400.0, 150.0]   # hydraulic
    [references]
    file = "refs.npz"            # (B, N+1, p) 'reference' in .npz or .json; or else
    batch = 4                    # built-in random waypoint paths, at rest for `lead` samples
    n_steps = 1000
    seed = 0
    speed = 1.0
    extent = 0.25
    center = [0.0, 0.7]
    waypoints = 3
    lead = 200
    held_out = 1                 # the last references score paper vs tuned, not trained on
    [tune]
    steps = 50
    learning_rate = 0.05
    mode = "auto"                # "forward", "reverse" (constrained plants: forward)
    trainable = ["log_q"]        # default every parameter
    patience = 10
    [output]
    out = "results/tune"

Writes, together (:class:`lqtjax.files.atomic.AtomicFiles`) into ``out``: ``weights.json`` (the
tuned ``Q, P, S`` and ``Kp``, the paper's start, the held-out scores and the run's facts: the
limits applied, each with where it came from, and the warnings, e.g. an MJCF whose joint ranges
MuJoCo read in degrees while the references leave them by far),
``history.csv`` and ``history.json`` (the :class:`LossTerms` per step) and ``loss.png``.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

KINDS = ("linear", "computed_torque", "hydraulic")
_TABLES = {
    "plant": {"kind", "model", "space", "dt", "dof", "site", "period", "method"},
    "limits": {"tau_max", "u_max", "pressure_max"},
    "references": {"file", "batch", "n_steps", "seed", "speed", "extent", "center", "waypoints",
                   "lead", "held_out"},
    "tune": {"steps", "learning_rate", "mode", "trainable", "patience", "batch_size", "seed"},
    "output": {"out"},
}
_PARAMS = ("log_q", "log_p", "log_s", "log_kp")


def read_config(path) -> dict:
    """The config at ``path`` (``.json``: JSON, else TOML) as nested dicts; unknown tables or
    keys raise ValueError naming them."""
    path = Path(path)
    try:
        text = path.read_bytes()
        cfg = json.loads(text) if path.suffix.lower() == ".json" else tomllib.loads(text.decode())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path}: not valid {'JSON' if path.suffix == '.json' else 'TOML'}: "
                         f"{err}") from err
    if not isinstance(cfg, dict):
        raise ValueError(f"{path}: the config must be a table of tables, got {type(cfg).__name__}")
    for table, body in cfg.items():
        if table not in _TABLES or not isinstance(body, dict):
            raise ValueError(f"{path}: unknown table [{table}] (tables: {sorted(_TABLES)})")
        extra = sorted(set(body) - _TABLES[table])
        if extra:
            raise ValueError(f"{path}: unknown key(s) {extra} in [{table}] (known: "
                             f"{sorted(_TABLES[table])})")
    return cfg


def _get(cfg, table, key, default, types, path):
    value = cfg.get(table, {}).get(key, default)
    if value is not None and not isinstance(value, types):
        names = types.__name__ if isinstance(types, type) else "/".join(t.__name__ for t in types)
        raise ValueError(f"{path}: [{table}] {key} must be a {names}, got {value!r}")
    return value


def build_problem(cfg: dict, path: Path):
    """``(problem, plant description)`` from the ``[plant]`` and ``[limits]`` tables."""
    from lqtjax import tuning as tn

    num, vec = (int, float), (int, float, list)
    kind = _get(cfg, "plant", "kind", "linear", str, path)
    if kind not in KINDS:
        raise ValueError(f"{path}: [plant] kind must be one of {KINDS}, got {kind!r}")
    dt = _get(cfg, "plant", "dt", None, num, path)
    lim = {k: _get(cfg, "limits", k, None, vec, path) for k in _TABLES["limits"]}
    if kind == "linear":
        dof = _get(cfg, "plant", "dof", 2, int, path)
        method = _get(cfg, "plant", "method", "continuous", str, path)
        prob = tn.linear_problem(dt=1e-3 if dt is None else float(dt), dof=dof,
                                 u_max=lim["u_max"], extend=0.3, method=method)
        return prob, {"kind": kind, "dof": dof, "dt": 1e-3 if dt is None else float(dt),
                      "limits": _applied({"u_max": lim["u_max"]}, {})}
    from lqtjax.mjx import plants as mp

    model = _get(cfg, "plant", "model", None, str, path)
    if model is not None and model not in mp.BUILTIN_MODELS:
        model = str((path.parent / model).resolve())  # a file, relative to the config
        if not Path(model).is_file():
            raise ValueError(f"{path}: [plant] model {model!r} is neither a built-in "
                             f"{sorted(mp.BUILTIN_MODELS)} nor a file")
    dt = None if dt is None else float(dt)
    site = _get(cfg, "plant", "site", "ee", str, path) or None  # "": no end-effector site
    if kind == "computed_torque":
        space = _get(cfg, "plant", "space", "joint", str, path)
        plant = mp.computed_torque_plant(model or "two_link", space=space, dt=dt, site=site)
        prob = tn.computed_torque_problem(plant, tau_max=lim["tau_max"], extend=0.3)
    else:
        plant = mp.hydraulic_plant(model or "hydraulic_arm", dt=dt, site=site)
        period = _get(cfg, "plant", "period", 0.01, num, path)
        prob = tn.hydraulic_problem(plant, period=float(period), u_max=lim["u_max"],
                                    pressure_max=lim["pressure_max"], extend=0.3)
    read = plant.limits._asdict() if plant.limits is not None else {}
    wanted = ({"tau_max": lim["tau_max"]} if kind == "computed_torque" else
              {"u_max": lim["u_max"], "pressure_max": lim["pressure_max"]})
    return prob, {"kind": kind, "model": model or ("two_link" if kind == "computed_torque"
                                                   else "hydraulic_arm"),
                  "dt": plant.dt, "constrained": plant.constrained,
                  "limits": _applied(wanted, {"tau_max": read.get("tau_max")})}


def _applied(given: dict, from_model: dict) -> dict:
    """The limits a run applies, each with where it came from (the config, the model, none)."""
    out = {}
    for name, value in given.items():
        model = from_model.get(name)
        if value is not None:
            out[name] = {"value": _tolist(np.asarray(value, float)), "from": "config"}
        elif model is not None and np.all(np.isfinite(model)):
            out[name] = {"value": _tolist(np.asarray(model, float)), "from": "model"}
        else:
            out[name] = {"value": None, "from": "none"}
    return out


def _default_center(cfg, kind, p):
    if kind == "computed_torque" and cfg.get("plant", {}).get("space") == "task":
        return [0.0, 0.7] if p == 2 else [0.0] * p
    if kind == "hydraulic" and p == 3:
        return [0.0, 0.3, 0.4]
    return [0.5] * p if kind == "computed_torque" else [0.0] * p


def load_references(cfg: dict, path: Path, kind: str, p: int, dt: float) -> np.ndarray:
    """``(B, N+1, p)`` references: ``[references] file`` (.npz/.json key ``reference``) or the
    built-in random waypoint paths, each starting at rest (its first point held)."""
    import jax
    import jax.numpy as jnp

    import lqtjax as lqt

    file = _get(cfg, "references", "file", None, str, path)
    if file is not None:
        f = (path.parent / file).resolve()
        try:
            if f.suffix.lower() == ".json":
                data = json.loads(f.read_text())
                r = np.asarray(data["reference"] if isinstance(data, dict) else data, float)
            else:
                with np.load(f, allow_pickle=False) as data:
                    r = np.asarray(data["reference"], float)
        except (OSError, KeyError, ValueError, TypeError) as err:
            raise ValueError(f"{path}: [references] file {str(f)!r}: cannot read a 'reference' "
                             f"array ({type(err).__name__}: {err})") from err
        if r.ndim == 2:
            r = r[None]
        if r.ndim != 3 or r.shape[-1] != p:
            raise ValueError(f"{f}: 'reference' must have shape (B, N+1, {p}) for this plant, "
                             f"got {r.shape}")
        return r
    get = lambda k, d, t: _get(cfg, "references", k, d, t, path)  # noqa: E731
    num = (int, float)
    batch, n_steps, lead = get("batch", 4, int), get("n_steps", 1000, int), get("lead", 200, int)
    if not 0 <= lead < n_steps:
        raise ValueError(f"{path}: [references] lead must be in [0, n_steps = {n_steps}), got "
                         f"{lead}")
    center = get("center", _default_center(cfg, kind, p), list)
    if len(center) != p:
        raise ValueError(f"{path}: [references] center must have {p} coordinates, got {center}")
    r = lqt.references.random_waypoint_paths(
        jax.random.PRNGKey(get("seed", 0, int)), batch, get("waypoints", 3, int), p, dt,
        n_steps - lead, speed=float(get("speed", 1.0, num)), extent=float(get("extent", 0.25, num)),
        center=jnp.asarray(center, float))
    return np.asarray(jnp.concatenate([jnp.repeat(r[:, :1], lead, axis=1), r], axis=1))


def angle_warnings(cfg: dict, path: Path, plant: dict, refs) -> list[str]:
    """Warnings on the joint-space references against the model's joint ranges: an MJCF without
    ``<compiler angle="radian"/>`` whose ranges (read in degrees, MuJoCo's default) they leave
    by far (:func:`lqtjax.mjx.load.degree_range_warning`); otherwise every joint whose range
    they leave at all (:func:`lqtjax.cli.model.range_warnings`)."""
    if plant["kind"] != "computed_torque" or _get(cfg, "plant", "space", "joint", str,
                                                   path) != "joint":
        return []
    from lqtjax.mjx import load

    unit = load.angle_unit(plant["model"])
    if unit == "degree":
        warning = load.degree_range_warning(load.load_model(plant["model"], warn=False), unit,
                                            refs)
        return [] if warning is None else [warning]
    # radians (or a URDF, a built-in): any joint whose references leave its range
    from lqtjax.cli import model as joint_model

    if not isinstance(plant["model"], str | os.PathLike):
        return []
    r = np.asarray(refs, float).reshape(-1, *np.shape(refs)[-2:])
    jm = joint_model.mujoco_joints(str(plant["model"]))
    if len(jm.joints) != r.shape[-1]:  # joints that are not the references' axes
        return []
    return joint_model.range_warnings(jm, r, np.ones(r.shape[:2], bool),
                                      [str(b) for b in range(r.shape[0])],
                                      label="[plant] model")


def _trainable(cfg, path, init):
    from lqtjax import tuning as tn

    names = _get(cfg, "tune", "trainable", None, list, path)
    if names is None:
        return None
    bad = sorted(set(names) - set(_PARAMS))
    if bad:
        raise ValueError(f"{path}: [tune] trainable has unknown parameters {bad} (known: "
                         f"{list(_PARAMS)})")
    flags = {k: (k in names) if getattr(init, k) is not None else None for k in _PARAMS}
    return tn.TuningParams(**flags)


def _history_csv(history) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["step", *history._fields])
    for k, row in enumerate(zip(*history, strict=True)):
        w.writerow([k, *(repr(float(v)) for v in row)])
    return buf.getvalue()


def _plot_history(history, path) -> None:
    from lqtjax.paper import plotting

    fig, (a0, a1) = plotting.figure(2, figsize=(6.0, 5.0))
    steps = np.arange(len(history.total))
    a0.semilogy(steps, history.total, label="total")
    a0.semilogy(steps, history.rms, "--", label="RMS error")
    a0.semilogy(steps, history.peak, "-.", label="peak error")
    a0.set_ylabel("loss")
    a0.legend()
    a0.set_title("lqtjax tune: loss per step")
    a1.plot(steps, history.limit_ratio)
    a1.axhline(1.0, color="k", lw=0.8, ls=":")
    a1.set_ylabel("max |x| / x_max")
    a1.set_xlabel("step")
    plotting.save(fig, path)


def _tolist(x) -> Any:
    return None if x is None else np.asarray(x).tolist()


def _tune(tn, prob, init, train, cfg, path, progress):
    t = lambda k, d, ty: _get(cfg, "tune", k, d, ty, path)  # noqa: E731
    return tn.tune(prob, init, train, steps=t("steps", 50, int),
                    learning_rate=float(t("learning_rate", 0.05, (int, float))),
                    mode=t("mode", "auto", str), trainable=_trainable(cfg, path, init),
                    patience=t("patience", None, int), batch_size=t("batch_size", None, int),
                    seed=t("seed", 0, int), progress=progress)


def run_tune(config_path, out: str | None = None, *, progress: bool = True) -> dict:
    """Run ``lqtjax tune`` on the config at ``config_path``; returns the summary it writes to
    ``weights.json`` (``out`` overrides ``[output] out``)."""
    from lqtjax import tuning as tn
    from lqtjax.files.atomic import AtomicFiles

    path = Path(config_path)
    cfg = read_config(path)
    prob, plant = build_problem(cfg, path)
    init = prob.init()
    p = int(np.size(init.log_q))
    refs = load_references(cfg, path, plant["kind"], p, plant["dt"])
    held = _get(cfg, "references", "held_out", 0, int, path)
    if not 0 <= held < refs.shape[0]:
        raise ValueError(f"{path}: [references] held_out must be in [0, B = {refs.shape[0]}), "
                         f"got {held}")
    train, test = refs[: refs.shape[0] - held], refs[refs.shape[0] - held:]
    warnings = angle_warnings(cfg, path, plant, refs)
    for warning in warnings:  # also in the summary
        print(f"lqtjax tune: warning: {warning}", file=sys.stderr)
    with contextlib.redirect_stdout(sys.stderr):  # progress lines (no tqdm) off the JSON
        res = _tune(tn, prob, init, train, cfg, path, progress)
    w = res.weights
    summary = {
        "weights": {"Q": _tolist(w.Q), "P": _tolist(w.P), "S": _tolist(w.S), "Kp": _tolist(res.kp)},
        "initial": {"Q": _tolist(np.exp(init.log_q)), "P": _tolist(np.exp(init.log_p)),
                    "Kp": _tolist(None if init.log_kp is None else np.exp(init.log_kp))},
        "limits": plant.pop("limits"), "warnings": warnings,
        "plant": plant, "references": {"train": int(train.shape[0]), "held_out": int(held),
                                       "samples": int(refs.shape[1]), "axes": p},
        "best_step": int(res.best_step), "best_loss": float(res.best_loss), "mode": res.mode,
        "status": res.status, "steps_run": len(res.history.total),
        "seconds_incl_compile": round(res.seconds, 3), "config": str(path.resolve()),
    }
    if held:
        summary["held_out_loss"] = {"initial": tn.evaluate(prob, init, test)._asdict(),
                                    "tuned": tn.evaluate(prob, res, test)._asdict()}
    history = {k: np.asarray(v).tolist() for k, v in res.history._asdict().items()}
    folder = Path(out if out is not None else _get(cfg, "output", "out", "results/tune", str, path))
    with AtomicFiles(folder) as files:
        files.stage("weights.json").write_text(json.dumps(summary, indent=2, default=float))
        files.stage("history.json").write_text(json.dumps(history, indent=2))
        files.stage("history.csv").write_text(_history_csv(res.history))
        _plot_history(res.history, files.stage("loss.png"))
    summary["outputs"] = [str(folder / n) for n in
                          ("weights.json", "history.csv", "history.json", "loss.png")]
    return summary


def add_parser(sub) -> None:
    """Add the ``tune`` subcommand to the ``argparse`` subparsers ``sub``."""
    tune = sub.add_parser(
        "tune", help="tune the LQT weights by gradient descent (a TOML/JSON config)",
        description="Tune the LQT weights through closed-loop rollouts; the config keys are "
                    "documented in lqtjax.cli.tune.")
    tune.add_argument("--config", type=Path, required=True, help="tune.toml or tune.json")
    tune.add_argument("--out", default=None, help="output folder (default: [output] out, else "
                                                  "results/tune)")
    tune.add_argument("--quiet", action="store_true", help="no progress bar")
    tune.add_argument("--x64", action="store_true", help="tune in float64")
    tune.set_defaults(func=run_command)


def run_command(args) -> int:
    """``lqtjax tune``: print the summary as JSON; 0 on success."""
    if args.x64:
        import jax

        jax.config.update("jax_enable_x64", True)
    summary = run_tune(args.config, args.out, progress=not args.quiet)
    print(json.dumps(summary, indent=2, default=float))
    return 0
