"""The paper's studies, installed with the package so ``lqtjax reproduce`` needs no checkout.

* :mod:`lqtjax.paper.linear` -- §5 (Figs 1-3), §6 (Figs 4-7) and the spline comparison (§7) on
  the linear models; ``run(out_dir) -> metrics``.
* :mod:`lqtjax.paper.mjx` -- the same experiments on MuJoCo (MJX) arms; needs ``mujoco-mjx``.

The study modules are imported only when run (the MJX one imports mujoco). The ``reproduce``
subcommand (:mod:`lqtjax.cli.reproduce`) calls :func:`run_studies`.
"""

from __future__ import annotations

import importlib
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


