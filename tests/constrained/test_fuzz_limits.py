"""Property-based fuzzing of ``lqt.constrained.solve_constrained`` on the random limit families
of issue 19 (item 1), against the dense QP (tests/dense_qp.py).

A draw is one batched solve at default ``Settings`` of ``BATCH`` paths: a plant (the double or
the triple integrator of ``lqt.systems``, 2, 3 or 6 axes), ``N`` steps of ``DT``, a dtype
(float64, float32; a pytest parameter) and, from the draw's seed, the limits
(``derivative_limits``: vmax in [0.5, 1.5], amax in [2, 6], jmax in [10, 40]) and per path 5
random waypoints in ``[-1, 1]^axes``, a path speed of 0.5-4x vmax (one speed in each of
``BATCH`` equal bins) and a start: at the origin at rest (as
``experiments/limits_convergence.py``), at rest on the first waypoint, or (not in the fast
profile) with one axis moving at 1.05-1.5x vmax, an infeasible QP (the velocity row of step 0
is fixed by x0). Q = 1e4, P = 1. Shapes are fixed per (plant, axes, N, dtype), so each
compiles once; the limits, paths and starts are data.

The oracle: per axis (the plants are one chain per axis, the weights diagonal and every limit
row on one axis, so the QP separates; ``test_the_oracle_separates_per_axis`` checks it), the
dense QP in u by an interior point method in float64, for the path's data cast to float64.

Properties, per path (``classify``):
  max_iter   a path whose QP is feasible stopped at max_iter (issue 19: zero at default settings)
  non_finite a path whose QP is feasible stopped on a non-finite iterate
  dishonest  ``violation`` differs from the violation recomputed here from x, u (numpy,
             float64); ``feasible`` differs from ``verdict(status, that violation)``; a SOLVED
             path fails the stopping rule recomputed here from x, u, z, y (the primal residual
             ``|C w - z|``, the dual residual ``|dJ/du + C'y|`` from the dense QP's matrices,
             OSQP's scales; a margin ``RESIDUAL_SLACK``); PRIMAL_INFEASIBLE on a feasible QP;
             a non-finite iterate not reported NON_FINITE; or an infeasible QP reported
             feasible
  wrong      reported feasible but a bound off by more than FEASIBLE_VIOLATION, or the cost
             more than ``COST_TOL`` (relative) from the QP optimum's, or a polished float64
             path's cost more than ``POLISHED_TOL`` above the optimum's
  no_oracle  honest as far as checked, but no cost check: the oracle's interior point broke
             down (its Newton matrix singular near a degenerate optimum), or N is beyond what
             the dense QP serves in a fuzz loop (``ORACLE_N``, ``ORACLE_MAX_N``; counted, not
             a failure)
  ok         otherwise

Profiles (``LQTJAX_FUZZ``, as tests/core/test_fuzz.py): ``fast`` (default; one float64 draw of
3 paths, the triple integrator with 3 axes, N = 100: the shapes test_convergence compiles; one
compile, float32 only from medium up), ``medium`` (every plant and axes at N = 100 and 200, 12
draws per dtype of 6 paths) and ``long`` (``make fuzz``: N = 100, 500, 1000, 2000, 60 draws
per dtype; the dense QP costs O(N^3) per axis: see ``ORACLE_N``).
``LQTJAX_FUZZ_COLLECT=1`` records every path and fails once at the end
(``test_zz_limits_summary``); ``LQTJAX_FUZZ_LIMITS_REPORT=path`` writes the summary JSON
(counts per class, per family the iterations, the polished share and the largest cost gap,
residual ratios and violations). ``LQTJAX_FUZZ_SHARD=i/k`` runs every k-th configuration
(``make fuzz-parallel``).
"""

import json
import os
from collections import Counter, defaultdict

import jax.numpy as jnp
import numpy as np
import pytest
from dense_qp import cost_gradient, qp_matrices, solve_qp, tracking_cost
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

import lqtjax as lqt
from lqtjax import constrained as C

pytestmark = pytest.mark.fuzz

PROFILE = os.environ.get("LQTJAX_FUZZ", "fast")
COLLECT = os.environ.get("LQTJAX_FUZZ_COLLECT", "") not in ("", "0")
SHARD = os.environ.get("LQTJAX_FUZZ_SHARD", "")
DT, W, N_WAYPOINTS = 0.01, lqt.Weights(Q=1e4, P=1.0), 5

_ALL = [(plant, axes) for plant in ("double", "triple") for axes in (2, 3, 6)]
CONFIGS = {  # (plant, axes, N) per dtype
    # the shapes of test_convergence's issue family (3 axes, triple, N = 100, 3 paths): its
    # compiled solves serve here (in one process, or from JAX's persistent cache)
    "fast": {"float64": [("triple", 3, 100)], "float32": []},
    "medium": {d: [(p, a, N) for p, a in _ALL for N in (100, 200)]
               for d in ("float64", "float32")},
    "long": {d: [(p, a, N) for p, a in _ALL for N in (100, 500, 1000, 2000)]
             for d in ("float64", "float32")},
}[PROFILE]
if SHARD:
    _i, _k = (int(v) for v in SHARD.split("/"))
    CONFIGS = {d: c[_i % len(c)::_k] or c[_i % len(c):][:1] for d, c in CONFIGS.items()}
EXAMPLES = {"fast": 1, "medium": 12, "long": 60}[PROFILE]  # draws per dtype
BATCH = {"fast": 3, "medium": 6, "long": 6}[PROFILE]
STARTS = ("origin", "rest") if PROFILE == "fast" else ("origin", "rest", "rest", "outside")

# A path stopped SOLVED meets |Cw - z| <= eps_abs + eps_rel scale_p and |dJ/du + C'y| <=
# eps_dual scale_d in the solver's dtype; recomputed here in float64 from the same x, u, z, y
# the residuals differ by the solver's rounding only (float64: ~1e-13 of the scales; float32:
# ~1e-6 of them, against tolerances of 1e-4 and 1e-3): a margin of 5 % (float64) and 50 %
# (float32) on each tolerance (medium profile: at most 0.69 (primal) and 0.86 (dual) of them)
RESIDUAL_SLACK = {"float64": 1.05, "float32": 1.5}
# The cost of a feasible path against the QP optimum's, relative (either side: the path may
# cross a bound by up to FEASIBLE_VIOLATION). The stopping rule leaves the primal residual at
# 1e-4 of the bounds and the dual residual at 1e-3 of the gradient's largest term; the cost
# error is first order in the primal residual (the multipliers times the bound error) and
# second order in the dual one. Measured (the medium profile, 24 draws, 114 solved paths):
# |gap| up to 2.5e-5 (float64) and 6.5e-5 (float32); the tolerances of
# test_convergence's families (1e-3, 3e-3) are kept, a 40x margin
COST_TOL = {"float64": 1e-3, "float32": 3e-3}
# A polished float64 path solves the equality-constrained QP of its guessed active set and
# meets the stopping rule: its cost at most POLISHED_TOL (relative) above the QP optimum's
# (medium profile: at most 2.4e-10 above, most below). Its bounds hold only to the primal
# tolerance (a row the guess left out may be crossed: up to 9.1e-7 seen), and it is not
# compared in u: on the flat directions of the cost the interior point (stopped at
# complementarity ~1e-15) is less accurate than the polished solution (2e-4 to 6e-4 of the
# peak of u apart at costs 5e-11 to 3e-9 *below* the oracle's)
POLISHED_TOL = 1e-8
VIOL_SAME = {"float64": 1e-9, "float32": 1e-5}  # sol.violation against the one recomputed here
# The dense QP's cost per axis and path (2-core CPU, loaded, one BLAS thread): the matrices
# and the interior point 0.8 + 6.3 s at N = 500, 5.2 + 49 s at N = 1000 (O(N^3)). Above
# ORACLE_N only the first path of a draw gets the checks that need the QP's matrices (the
# recomputed residuals, the cost), and above ORACLE_MAX_N none is solved (no cost check)
ORACLE_N, ORACLE_MAX_N = 500, 1000
BAD = ("max_iter", "non_finite", "dishonest", "wrong")
RECORDS: list[dict] = []


def _plant(plant, axes, dtype):
    return (lqt.systems.triple_integrator(axes, dtype=dtype) if plant == "triple"
            else lqt.systems.double_integrator(axes, dtype=dtype))


def _waypoint_path(wp, speed, N):
    """Straight segments through ``wp (W, p)`` at constant path speed, then held (numpy: as
    ``lqt.references.waypoint_path``, without its eager JAX calls)."""
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))])
    s = np.clip(speed * DT * np.arange(N + 1), 0.0, cum[-1])
    return np.stack([np.interp(s, cum, wp[:, j]) for j in range(wp.shape[1])], axis=1)


def _limits(system, plant, lim):
    return C.derivative_limits(system, vmax=lim[0], amax=lim[1],
                               **({"jmax": lim[2]} if plant == "triple" else {}))


@st.composite
def draws(draw, dtype):
    plant, axes, N = draw(st.sampled_from(CONFIGS[dtype]))
    seed = draw(st.integers(0, 2**32 - 1))
    return {"plant": plant, "axes": axes, "N": N, "dtype": dtype, "seed": seed}


def make(d):
    """The draw's data (float64 numpy): limits ``(vmax, amax, jmax)``, references ``(B, N+1,
    axes)``, starts ``(B, n)``, speeds, start kinds."""
    rng = np.random.default_rng(d["seed"])
    plant, axes, N = d["plant"], d["axes"], d["N"]
    lim = (rng.uniform(0.5, 1.5), rng.uniform(2.0, 6.0), rng.uniform(10.0, 40.0))
    speeds = (np.arange(BATCH) + rng.uniform(0, 1, BATCH)) / BATCH * 3.5 + 0.5  # 0.5-4
    order = 3 if plant == "triple" else 2
    refs, x0s, kinds = [], [], []
    for b in range(BATCH):
        wp = rng.uniform(-1.0, 1.0, (N_WAYPOINTS, axes))
        refs.append(_waypoint_path(wp, speeds[b] * lim[0], N))
        kind = STARTS[rng.integers(len(STARTS))]
        x0 = np.zeros((order, axes))  # (derivative, axis), x = its rows concatenated
        if kind != "origin":
            x0[0] = wp[0]
        if kind == "outside":
            x0[1, rng.integers(axes)] = rng.choice([-1, 1]) * rng.uniform(1.05, 1.5) * lim[0]
        x0s.append(x0.ravel())
        kinds.append(kind)
    return lim, np.stack(refs), np.stack(x0s), speeds, kinds


def _per_axis(d, lim):
    """The one-axis plant and limits (float64) and the indices of axis i's states and rows."""
    plant, axes = d["plant"], d["axes"]
    sys1 = _plant(plant, 1, jnp.float64)
    lim1 = _limits(sys1, plant, lim)
    order = 3 if plant == "triple" else 2
    n_rows = lim1.Cx.shape[0]  # rows of one axis: v, a (, j); stage rows of the full problem
    n_final = order - 1  # rows with Cu = 0 (v (, a)) at k = N

    def index(i):
        return (np.arange(order) * axes + i, np.arange(n_rows) * axes + i,
                np.arange(n_final) * axes + i)

    return sys1, lim1, index


def _violation(limits, x, u):
    """Largest bound violation of ``x (N+1, n)``, ``u (N, m)`` relative to each row's bound
    (float64), and the rows ``z (N, c)``, ``zN`` and scales (the largest finite |bound|)."""
    Cx, Cu, lo, hi = (np.asarray(a, float) for a in limits)
    s = np.maximum(np.abs(lo), np.abs(hi))
    z = x[:-1] @ Cx.T + u @ Cu.T
    state = ~np.any(Cu != 0, axis=1)
    zN = Cx[state] @ x[-1]
    out = max(np.max(np.maximum(np.maximum(lo - z, z - hi), 0.0) / s),
              np.max(np.maximum(np.maximum(lo[state] - zN, zN - hi[state]), 0.0) / s[state]))
    return float(out), z / s, zN / s[state], s, state


def _residuals(d, lim, sol, b, x, u, qps, z_s, zN_s, s, state):
    """The stopping rule's residuals recomputed in float64: ``(prim / eps_p, dual / eps_d)``."""
    st_ = C.DEFAULT_SETTINGS
    wz, wy = np.asarray(sol.warm.z[b], float), np.asarray(sol.warm.y[b], float)
    wzN, wyN = np.asarray(sol.warm.zN[b], float), np.asarray(sol.warm.yN[b], float)
    prim = max(np.abs(z_s - wz).max(), np.abs(zN_s - wzN).max())
    scale_p = max(np.abs(z_s).max(), np.abs(zN_s).max(), np.abs(wz).max(), np.abs(wzN).max())
    _, _, index = _per_axis(d, lim)
    dual = big_pu = big_state = big_y = 0.0
    yN_s = wyN / s[state]
    for i, qp in enumerate(qps):
        states, rows, final = index(i)
        grad, pu = cost_gradient(qp, x[:, states], u[:, i:i + 1])
        y_vec = np.concatenate([(wy[:, rows] / s[rows]).ravel(), yN_s[final]])
        gy = qp.Ac.T @ y_vec
        dual = max(dual, np.abs(grad + gy).max())
        big_pu, big_state = max(big_pu, np.abs(pu).max()), max(big_state,
                                                                np.abs(grad - pu).max())
        big_y = max(big_y, np.abs(gy).max())
    eps_p = st_.eps_abs + st_.eps_rel * scale_p
    eps_d = st_.eps_dual * max(big_pu, big_state, big_y)
    return prim / eps_p, dual / max(eps_d, 1e-300)


def classify(d, lim, r, x0, sol, b, kind):
    """The record of path ``b`` of a draw's solve (see the module docstring)."""
    dtype = d["dtype"]
    status, feasible = int(sol.status[b]), bool(sol.feasible[b])
    rec = {"family": f"{d['plant']}/{d['axes']}/{d['N']}/{dtype}", "seed": d["seed"], "b": b,
           "start": kind, "status": status, "feasible": feasible,
           "iterations": int(sol.iterations[b]), "polished": bool(sol.polished[b])}
    x, u = np.asarray(sol.x[b], float), np.asarray(sol.u[b], float)[:-1]
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(u))) or status == C.NON_FINITE:
        rec["class"] = ("dishonest" if feasible or status != C.NON_FINITE else
                        "ok" if kind == "outside" else "non_finite")
        rec["why"] = "non-finite iterate"
        return rec
    system64 = _plant(d["plant"], d["axes"], jnp.float64)
    limits64 = _limits(system64, d["plant"], lim)
    viol, z_s, zN_s, s, state = _violation(limits64, x, u)
    rec["violation"] = viol
    why = []
    if abs(viol - float(sol.violation[b])) > VIOL_SAME[dtype]:
        why.append(f"violation {float(sol.violation[b]):.3e}, recomputed {viol:.3e}")
    near = abs(viol - C.FEASIBLE_VIOLATION) <= VIOL_SAME[dtype]  # rounding decides the verdict
    if not near and feasible != bool(C.verdict(status, viol)[0]):
        why.append(f"feasible {feasible} but verdict(status {status}, {viol:.3e}) disagrees")
    if kind == "outside":  # an infeasible QP
        rec["class"] = "dishonest" if feasible or why else "ok"
        rec["why"] = "; ".join(why or (["an infeasible QP reported feasible"] if feasible
                                       else []))
        return rec
    if status == C.PRIMAL_INFEASIBLE:
        why.append("primal infeasibility certificate on a feasible QP")
    if d["N"] > ORACLE_N and b > 0:  # the cheap checks only (see ORACLE_N)
        rec["class"] = ("dishonest" if why else "max_iter" if status == C.MAX_ITER else
                        "no_oracle")
        if why:
            rec["why"] = "; ".join(why)
        return rec
    sys1, lim1, index = _per_axis(d, lim)
    qps = [qp_matrices(sys1, W, r[:, i:i + 1], x0[index(i)[0]], DT, lim1)
           for i in range(d["axes"])]
    if status == C.SOLVED:
        rp, rd = _residuals(d, lim, sol, b, x, u, qps, z_s, zN_s, s, state)
        rec.update(prim_ratio=rp, dual_ratio=rd)
        if max(rp, rd) > RESIDUAL_SLACK[dtype]:
            why.append(f"SOLVED but the recomputed residuals are {rp:.3g} (primal), {rd:.3g} "
                       f"(dual) times their tolerances")
    if why:
        rec.update({"class": "dishonest", "why": "; ".join(why)})
        return rec
    if status == C.MAX_ITER:
        rec["class"] = "max_iter"
        return rec
    if d["N"] > ORACLE_MAX_N:
        rec["class"] = "no_oracle"
        return rec
    try:
        u_qp = np.concatenate([solve_qp(qp)[1] for qp in qps], axis=1)
    except np.linalg.LinAlgError:  # the interior point broke down (a degenerate active set)
        rec["class"] = "no_oracle"
        return rec
    J, J_qp = tracking_cost(system64, W, r, x0, DT, u), sum(
        tracking_cost(sys1, W, r[:, i:i + 1], x0[index(i)[0]], DT, u_qp[:, i:i + 1])
        for i in range(d["axes"]))
    u_err = float(np.abs(u - u_qp).max() / max(np.abs(u_qp).max(), 1e-300))
    rec.update(cost_gap=(J - J_qp) / J_qp, u_err=u_err)
    wrong = []
    if feasible and viol > C.FEASIBLE_VIOLATION + VIOL_SAME[dtype]:
        wrong.append(f"feasible with violation {viol:.3e}")
    if feasible and abs(J - J_qp) > COST_TOL[dtype] * J_qp:
        wrong.append(f"cost {J:.6g} against the QP's {J_qp:.6g}")
    if feasible and rec["polished"] and dtype == "float64" and J > (1 + POLISHED_TOL) * J_qp:
        wrong.append(f"polished: cost {rec['cost_gap']:.2e} (relative) above the QP "
                     "optimum's")
    rec["class"] = "wrong" if wrong else "ok"
    if wrong:
        rec["why"] = "; ".join(wrong)
    return rec


def _check(rec):
    RECORDS.append(rec)
    if not COLLECT:
        assert rec["class"] not in BAD, rec


def run_draw(d):
    """Solve one draw's batch and classify each path."""
    dtype = jnp.dtype(d["dtype"])
    lim, r, x0, _, kinds = make(d)
    system = _plant(d["plant"], d["axes"], dtype)
    sol = C.solve_constrained(system, W, jnp.asarray(r, dtype), DT,
                              _limits(system, d["plant"], lim), jnp.asarray(x0, dtype))
    return [classify(d, lim, r[b], x0[b], sol, b, kinds[b]) for b in range(BATCH)]


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_fuzz_limits(dtype):
    if not CONFIGS[dtype]:
        pytest.skip(f"no {dtype} draws in the {PROFILE} profile (LQTJAX_FUZZ=medium or long)")
    # no shrinking: a draw is a seed (its data come from numpy), a smaller seed is no simpler
    @settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=list(HealthCheck),
              phases=(Phase.explicit, Phase.generate))
    @given(d=draws(dtype))
    def run(d):
        for rec in run_draw(d):
            _check(rec)

    run()


def test_the_oracle_separates_per_axis():
    """The per-axis dense QPs of a 2-axis triple-integrator path (N = 60, the draw's fastest,
    velocity, acceleration and jerk limits active) equal the coupled dense QP of the whole
    path: the separation the oracle relies on."""
    d = {"plant": "triple", "axes": 2, "N": 60, "dtype": "float64", "seed": 0}
    lim, r, x0, _, _ = make(d)
    system = _plant("triple", 2, jnp.float64)
    x_full, u_full = solve_qp(qp_matrices(system, W, r[-1], x0[-1], DT,
                                          _limits(system, "triple", lim)))
    sys1, lim1, index = _per_axis(d, lim)
    for i in range(2):
        states = index(i)[0]
        x1, u1 = solve_qp(qp_matrices(sys1, W, r[-1][:, i:i + 1], x0[-1][states], DT, lim1))
        np.testing.assert_allclose(u1[:, 0], u_full[:, i], atol=1e-7 * np.abs(u_full).max())
        np.testing.assert_allclose(x1, x_full[:, states], atol=1e-7 * np.abs(x_full).max())
    peaks = [np.abs(x_full[:, 2:4]).max() / lim[0], np.abs(x_full[:, 4:]).max() / lim[1],
             np.abs(u_full).max() / lim[2]]
    assert min(peaks) > 0.999, peaks  # every limit is active


def summarise(records):
    """Counts per class, and per family the iterations (of the feasible QPs), polished share,
    largest cost gap, residual ratios and violation."""
    fam = defaultdict(list)
    for rec in records:
        fam[rec["family"]].append(rec)

    def top(recs, key, f=max):
        vals = [abs(r[key]) for r in recs if key in r]
        return f(vals) if vals else None

    out = {}
    for key, recs in sorted(fam.items()):
        # the iteration goal is on feasible QPs: the infeasible starts' certificates apart
        it = np.array([r["iterations"] for r in recs if r["start"] != "outside"] or [0])
        out[key] = {"paths": len(recs), "classes": dict(Counter(r["class"] for r in recs)),
                    "statuses": dict(Counter(C.STATUS_NAMES[r["status"]] for r in recs)),
                    "median_it": float(np.median(it)), "p99_it": float(np.percentile(it, 99)),
                    "max_it": int(it.max()), "polished": float(np.mean([r["polished"]
                                                                        for r in recs])),
                    "max_cost_gap": top(recs, "cost_gap"), "max_u_err": top(recs, "u_err"),
                    "max_prim_ratio": top(recs, "prim_ratio"),
                    "max_dual_ratio": top(recs, "dual_ratio"),
                    "max_violation_feasible": top([r for r in recs if r["feasible"]],
                                                  "violation")}
    return out


def test_zz_limits_summary():
    """Print (and with LQTJAX_FUZZ_LIMITS_REPORT, write) the summary; in collect mode fail on
    BAD."""
    summary = summarise(RECORDS)
    draws_run = len({(r["family"], r["seed"]) for r in RECORDS})
    report = {"suite": "limits", "profile": PROFILE, "shard": SHARD or None, "batch": BATCH,
              "draws": draws_run, "paths": len(RECORDS),
              "counts": dict(Counter(r["class"] for r in RECORDS)), "summary": summary,
              "bad": [r for r in RECORDS if r["class"] in BAD][:20],
              "cost_tol": COST_TOL, "residual_slack": RESIDUAL_SLACK}
    if SHARD:
        report["records"] = RECORDS
    path = os.environ.get("LQTJAX_FUZZ_LIMITS_REPORT")
    if path:
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        with open(path, "w") as f:
            json.dump(report, f, indent=1, default=str)
    print(f"limits fuzz: {draws_run} draws, {len(RECORDS)} paths, {report['counts']}")
    if COLLECT:
        assert not any(r["class"] in BAD for r in RECORDS), report["counts"]
