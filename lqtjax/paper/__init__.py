"""The paper's studies, installed with the package so ``lqtjax reproduce`` needs no checkout.

* :mod:`lqtjax.paper.linear` -- §5 (Figs 1-3), §6 (Figs 4-7) and the spline comparison (§7) on
  the linear models; ``run(out_dir) -> metrics``.
* :mod:`lqtjax.paper.mjx` -- the same experiments on MuJoCo (MJX) arms; needs ``mujoco-mjx``.

The study modules are imported only when run (the MJX one imports mujoco). :func:`add_parser`
and :func:`run_command` are the ``reproduce`` subcommand of :mod:`lqtjax.cli`.
"""

from __future__ import annotations

import importlib
import json
from pathlib import Path

#: study name -> module; each has ``run(out_dir) -> dict`` writing its figures and metrics.
STUDIES = {"paper": "lqtjax.paper.linear", "mjx": "lqtjax.paper.mjx"}


def load_study(name: str):
    """The module of study ``name`` (a key of :data:`STUDIES`)."""
    if name not in STUDIES:
        raise ValueError(f"study must be one of {sorted(STUDIES)}, got {name!r}")
    return importlib.import_module(STUDIES[name])


def run_studies(out_dir, only: str | None = None) -> dict:
    """Run every study (or ``only`` one) into ``out_dir``; returns ``{name: metrics}``."""
    names = list(STUDIES) if only is None else [only]
    modules = {name: load_study(name) for name in names}  # fail early if one cannot import
    return {name: module.run(Path(out_dir)) for name, module in modules.items()}


def add_parser(sub) -> None:
    """Add the ``reproduce`` subcommand to the ``argparse`` subparsers ``sub``."""
    rep = sub.add_parser("reproduce", help="reproduce the paper's Figures 1-7 and metrics")
    rep.add_argument("--out", default="results/paper", help="output folder (results/paper)")
    rep.add_argument("--only", choices=tuple(STUDIES), default=None,
                     help="run one study: 'paper' (linear models, Figs 1-7) or 'mjx' (MuJoCo "
                          "arms); default both")
    rep.set_defaults(func=run_command)


def run_command(args) -> int:
    """``lqtjax reproduce``: run the studies in float64, print their metrics as JSON."""
    import jax

    jax.config.update("jax_enable_x64", True)
    metrics = run_studies(args.out, args.only)
    print(json.dumps(metrics, indent=2, default=float))
    return 0
