"""lqtjax.paper.plotting: figures are written atomically with an ordinary file's mode."""

import os

import numpy as np
import pytest

from lqtjax.files.atomic import umask
from lqtjax.paper import plotting


@pytest.mark.parametrize("mask", [0o022, 0o077])
def test_png_mode_follows_the_umask(tmp_path, mask):
    old = os.umask(mask)
    try:
        t = np.linspace(0.0, 1.0, 11)
        path = plotting.plot_xy({"a": np.stack([t, t**2], -1)}, tmp_path / "f.png")
        assert umask() == mask
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask
    assert [p.name for p in tmp_path.iterdir()] == ["f.png"]  # no temporary left
