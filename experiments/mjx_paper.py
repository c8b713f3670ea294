"""Thin wrapper: the MJX study lives in :mod:`lqtjax.paper.mjx` (installed with the package, so
``lqtjax reproduce --only mjx`` works without a checkout).

Usage: ``python -m experiments.mjx_paper --out results/mjx``.
"""

from lqtjax.paper.mjx import main, run  # noqa: F401 (the entry points)

if __name__ == "__main__":
    main()
