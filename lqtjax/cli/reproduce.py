"""``lqtjax reproduce``: the paper's studies (:mod:`lqtjax.paper`) from the command line."""

from __future__ import annotations

import json

from lqtjax.paper import STUDIES, run_studies


def add_parser(sub) -> None:
    """Add the ``reproduce`` subcommand to the ``argparse`` subparsers ``sub``."""
    rep = sub.add_parser("reproduce", help="reproduce the paper's Figures 1-7, the spline "
                         "comparison (Figures 8-9) and their metrics")
    rep.add_argument("--out", default="results/paper", help="output folder (results/paper)")
    rep.add_argument("--only", choices=tuple(STUDIES), default=None,
                     help="run one study: 'paper' (linear models, Figs 1-9) or 'mjx' (MuJoCo "
                          "arms); default both")
    rep.set_defaults(func=run_command)


def run_command(args) -> int:
    """``lqtjax reproduce``: run the studies in float64, print their metrics as JSON."""
    import jax

    jax.config.update("jax_enable_x64", True)
    metrics = run_studies(args.out, args.only)
    print(json.dumps(metrics, indent=2, default=float))
    return 0
