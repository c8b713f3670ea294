"""Every file a subcommand writes has mode ``0o666 & ~umask`` (0644 under umask 022), as
``open`` would give it, and every folder it makes ``0o777 & ~umask``: generate in one piece
(with the per-path exports), generate in chunks, and tune. (``reproduce`` runs the paper's
studies, too long here; it writes through :func:`lqtjax.paper.plotting.save` and
:mod:`lqtjax.files.atomic`, tested in tests/paper/test_plotting.py and tests/cli/test_cli.py.)"""

import os

import pytest
from test_tune_cli import TINY

from lqtjax import cli
from lqtjax.files import formats


def _modes(folder, files=True):
    return {str(p.relative_to(folder)): p.stat().st_mode & 0o777
            for p in folder.rglob("*") if p.is_file() == files}


@pytest.mark.parametrize("mask", [0o022, 0o027])
def test_every_file_follows_the_umask(tmp_path, capsys, mask):
    waypoints = ["--input", str(formats.example_waypoints()), "--dt", "2e-2", "--no-progress"]
    (tmp_path / "tune.toml").write_text(TINY)
    runs = {
        "whole": ["generate", *waypoints, "--format", "npz,csv,json,ros"],
        "chunked": ["generate", *waypoints, "--chunk-size", "2"],
        "tune": ["tune", "--config", str(tmp_path / "tune.toml")],
    }
    old = os.umask(mask)
    try:
        for name, argv in runs.items():
            assert cli.main([*argv, "--out", str(tmp_path / name)]) == 0, name
    finally:
        os.umask(old)
    capsys.readouterr()
    for name in runs:
        modes = _modes(tmp_path / name)
        assert modes, name
        wrong = {f: oct(m) for f, m in modes.items() if m != 0o666 & ~mask}
        assert not wrong, f"{name}: {wrong} (want {oct(0o666 & ~mask)})"
        wrong = {f: oct(m) for f, m in _modes(tmp_path / name, files=False).items()
                 if m != 0o777 & ~mask}  # the folders made (paths/, ros/, chunks/)
        assert not wrong, f"{name}: folders {wrong} (want {oct(0o777 & ~mask)})"
    assert {"trajectories.npz", "preview.png", "overview.png", "manifest.json",
            "chunks/chunk_00000.npz"} <= set(_modes(tmp_path / "chunked"))
    assert {"paths", "ros"} <= {p.name for p in (tmp_path / "whole").iterdir()}
