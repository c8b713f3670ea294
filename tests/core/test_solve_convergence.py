"""method="discrete" (exact ZOH, rectangle-rule cost) converges to method="continuous" as dt -> 0.

Same horizon and same continuous reference (straight lines with corners on every grid), the
double integrator of §5 (q = 1e4, p = 1, s = 0). The continuous solution at dt = 1e-3 is accurate
to ~1e-9 (tests/test_solve_continuous.py); the discrete one differs from it at first order.
"""

import numpy as np
import pytest

import lqtjax as lqt

T_F = 1.6
KNOTS = [0.0, 0.3, 0.8, 1.2, 1.5, 2.0]  # corners on multiples of 4 ms
VALUES = [[0.0, 0.0], [0.3, 0.0], [0.3, 0.5], [-0.1, 0.7], [0.0, 0.2], [0.0, 0.2]]
DTS = (4e-3, 2e-3, 1e-3)
SYSTEM = lqt.systems.double_integrator(2)
W = lqt.Weights(1e4, 1.0, 0.0)


def reference(dt):
    t = dt * np.arange(round(T_F / dt) + 1)
    return np.stack([np.interp(t, KNOTS, np.asarray(VALUES)[:, i]) for i in range(2)], -1)


@pytest.fixture(scope="module")
def errors():
    dt_ref = DTS[-1]
    cont = lqt.solve(SYSTEM, W, reference(dt_ref), dt_ref, method="continuous")
    u_c, x_c, J_c = np.asarray(cont.u), np.asarray(cont.x), float(cont.cost)
    out = {"u": [], "x": [], "J": []}
    for dt in DTS:
        disc = lqt.solve(SYSTEM, W, reference(dt), dt, method="discrete")
        stride = round(dt / dt_ref)
        # the discrete control is held over [t_k, t_k + dt): compare on [0, t_f)
        out["u"].append(np.abs(np.asarray(disc.u)[:-1] - u_c[:-1:stride]).max()
                        / np.abs(u_c).max())
        out["x"].append(np.abs(np.asarray(disc.x) - x_c[::stride]).max() / np.abs(x_c).max())
        out["J"].append(abs(float(disc.cost) - J_c) / J_c)
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("what", ["u", "x", "J"])
def test_first_order_convergence(errors, what):
    e = errors[what]
    ratios = e[:-1] / e[1:]
    assert np.all(ratios >= 1.8), (what, e, ratios)
    assert e[-1] < 0.05, (what, e)
