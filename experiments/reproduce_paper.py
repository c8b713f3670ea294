"""Thin wrapper: the paper reproduction lives in :mod:`lqtjax.paper.linear` (installed with the
package, so ``lqtjax reproduce`` works without a checkout).

Usage: ``python -m experiments.reproduce_paper --out results/paper``.
"""

from lqtjax.paper.linear import main, run  # noqa: F401 (the entry points)

if __name__ == "__main__":
    main()
