"""``lqtjax reproduce`` from an installed package: the studies resolve without a checkout."""

import ast
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

_PROBE = """
import json, sys
import lqtjax.cli as cli
args = cli.build_parser().parse_args(["reproduce", "--only", "paper", "--out", "out"])
from lqtjax import paper
study = paper.load_study(args.only)
print(json.dumps({"func": args.func.__module__, "study": study.__file__,
                  "run": callable(study.run),
                  "experiments": sorted(m for m in sys.modules if m.split(".")[0] == "experiments"),
                  "path": sys.path}))
"""


def test_reproduce_resolves_from_installed_copy(tmp_path):
    site = tmp_path / "site"
    shutil.copytree(ROOT / "lqtjax", site / "lqtjax",
                    ignore=shutil.ignore_patterns("__pycache__"))  # the package, nothing else
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {"PYTHONPATH": str(site), "PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"}
    proc = subprocess.run([sys.executable, "-c", _PROBE], cwd=work, env=env, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["func"] == "lqtjax.cli.reproduce"
    assert Path(got["study"]).resolve() == (site / "lqtjax" / "paper" / "linear.py").resolve()
    assert got["run"] and got["experiments"] == []
    assert str(ROOT) not in got["path"]  # the checkout was not reachable


def test_unknown_study_names_the_choices():
    from lqtjax import paper

    with pytest.raises(ValueError, match=r"study must be one of .*'mjx'.*'paper'.*got 'fig9'"):
        paper.load_study("fig9")


@pytest.mark.parametrize("path", sorted((ROOT / "experiments").glob("*.py")), ids=lambda p: p.name)
def test_no_experiment_imports_the_cli(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            names = [node.module or ""] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        assert not any(n == "lqtjax.cli" for n in names), f"{path.name}:{node.lineno}"
