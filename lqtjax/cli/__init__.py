"""The ``lqtjax`` command line: one module per subcommand, on top of everything else.

:mod:`~lqtjax.cli.parser` -- the parser and the entry point :func:`main`;
:mod:`~lqtjax.cli.generate` -- ``lqtjax generate`` (with :mod:`~lqtjax.cli.inputs`, reading and
checking the input, :mod:`~lqtjax.cli.memory`, the memory plan and chunking, and
:mod:`~lqtjax.cli.pipeline`, the file-free solve of a chunk, and :mod:`~lqtjax.cli.assemble`,
``trajectories.npz`` and the PNGs from one piece or from the joined chunks);
:mod:`~lqtjax.cli.tune` --
``lqtjax tune``; :mod:`~lqtjax.cli.reproduce` -- ``lqtjax reproduce``.

May import anything in lqtjax; nothing in lqtjax imports it (a test checks).
"""

from lqtjax.cli.parser import build_parser, main

__all__ = ["build_parser", "main"]
