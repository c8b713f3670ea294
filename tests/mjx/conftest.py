"""tests/mjx: test_torque_limits.py reuses the dense QP of tests/constrained/test_constrained.py.

In the whole suite pytest's ``prepend`` import mode has already put tests/constrained on sys.path
when it collected that file; put it there too when tests/mjx runs alone."""

import sys
from pathlib import Path

_CONSTRAINED = str(Path(__file__).resolve().parent.parent / "constrained")
if _CONSTRAINED not in sys.path:
    sys.path.insert(0, _CONSTRAINED)
