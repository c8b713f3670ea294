"""The ``lqtjax`` command line and its file formats.

``lqtjax generate``   solve a batch of references (the built-in §5 batch, timed waypoints in
                      CSV/JSON/NPZ, or dense references in an ``.npz``) and write
                      ``trajectories.npz``, ``metadata.json``, PNG previews and per-path
                      exports (formats: :mod:`lqtjax.files.formats`).
``lqtjax tune``       tune the LQT weights from a TOML/JSON config (:mod:`lqtjax.cli.tune`).
``lqtjax reproduce``  run the paper reproduction (:mod:`lqtjax.paper.linear`, on the linear
                      models) and its MJX counterpart (:mod:`lqtjax.paper.mjx`).

``generate`` checks everything it can before it solves or writes anything (the input file, the
shapes, ``--out``, an estimate of the memory the solve needs), and writes its outputs together
through :class:`lqtjax.files.atomic.AtomicFiles`: an interrupted or failed run leaves the old files
as they
were and no temporaries. Exit codes: 0 success, 2 bad input or other error (a one-line message),
130 interrupted (SIGINT), 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import sys

from lqtjax import __version__
from lqtjax.cli import generate, reproduce, tune
from lqtjax.files.atomic import exit_on_signals

EXIT_ERROR, EXIT_INTERRUPTED = 2, 130  # and 143 on SIGTERM (lqtjax.files.atomic.exit_on_signals)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="lqtjax", description="Trajectories with gains and feedforward by linear quadratic "
        "optimal tracking (Egeland & Lunde): generate a batch, tune the weights, reproduce the "
        "paper.", epilog="Exit codes: 0 success, 2 bad input or other error, 3 generate with "
        "limits: some paths not feasible (files written, marked in the summary; 'generate "
        "--time-scale' slows them until they are), 130 interrupted (SIGINT), 143 terminated "
        "(SIGTERM).")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    generate.add_parser(sub)
    reproduce.add_parser(sub)
    tune.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Console entry point ``lqtjax``: 0 on success, 2 on an error (one line on stderr).

    Every subcommand exits 130 on SIGINT and 143 on SIGTERM, with one line on stderr, at once
    (also while XLA computes) and without its temporary files
    (:func:`lqtjax.files.atomic.exit_on_signals`).
    """
    args = build_parser().parse_args(argv)
    prog = f"lqtjax {args.command}"
    with exit_on_signals(prog):
        try:
            return args.func(args)
        except KeyboardInterrupt:
            print(f"{prog}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except (ValueError, TypeError, OSError) as err:
            print(f"{prog}: error: {err}", file=sys.stderr)
            return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
