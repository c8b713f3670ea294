"""The package surface: every public name resolves, and the core imports without MJX/plotting."""

import subprocess
import sys

import lqtjax as lqt


def test_all_names_resolve():
    for name in lqt.__all__:
        assert getattr(lqt, name) is not None, name


def test_core_import_is_light():
    heavy = "('mujoco', 'matplotlib', 'scipy', 'optax')"
    code = f"import sys, lqtjax; print(sorted(m for m in {heavy} if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
