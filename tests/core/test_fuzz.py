"""Property-based fuzzing of ``lqt.solve`` against the independent oracles in tests/oracles.py.

Every draw is classified (see ``classify``):
  ok                   agrees with the oracle within TOL
  wrong                finite but disagrees
  silent_nan           returned non-finite values without raising
  justified_rejection  ValueError matching an entry of JUSTIFIED_REJECTIONS (a genuine numerical
                       limit of the chosen method), under that entry's condition
  false_rejection      any other ValueError/TypeError on a valid problem
The suite fails on wrong, silent_nan and false_rejection.

Profiles (hypothesis, derandomised): ``LQTJAX_FUZZ=fast`` (default, ~30 s on 2 cores) and
``LQTJAX_FUZZ=long`` (``make fuzz``: 11,000 discrete and 1,200 continuous examples, each with
BATCH references). ``LQTJAX_FUZZ_COLLECT=1`` records every example and fails once at the end
(``test_zz_fuzz_summary``) so the counts are complete; ``LQTJAX_FUZZ_REPORT=path`` writes the
summary JSON (counts per class and error vs rho*dt per (method, horizon)).
``LQTJAX_FUZZ_TERMINAL=zero`` makes the infinite-horizon oracle use h_N = 0 (the pre-fix code).

Regression cases from the issue: ``test_regression_*`` (pytest -k regression).
"""

import itertools
import json
import math
import os
import re
from collections import Counter, defaultdict

import hypothesis
import jax
import numpy as np
import oracles as O
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import lqtjax as lqt

pytestmark = pytest.mark.fuzz

PROFILE = os.environ.get("LQTJAX_FUZZ", "fast")
COLLECT = os.environ.get("LQTJAX_FUZZ_COLLECT", "") not in ("", "0")
TERMINAL = os.environ.get("LQTJAX_FUZZ_TERMINAL", "steady")  # "zero": pre-fix h_N = 0
# "i/k": shard i of k (0-based) runs 1/k of the profile's examples, drawn with its own seed from
# every k-th (shape, N, dt) configuration (so each process compiles only its own shapes): k
# processes (`make fuzz-parallel`) cover the long profile; each writes its own report
SHARD = os.environ.get("LQTJAX_FUZZ_SHARD", "")
BATCH = 2  # references per solve (one compile, one Riccati pass, BATCH oracle solves)

# examples per (method, horizon) test; totals: fast 30 discrete / 14 continuous. The fast
# profile's derandomised draws (checked with a probe of the draws): the 15 discrete ones reach all
# three _FAST_CONFIGS (a stiff (3, 2, 2) draw, rho dt = 30), every reference kind, zero and
# huge S; the 7 continuous ones every config and reference kind and the solve_ivp oracle
# (rho dt > BVP_MAX_RHO_DT)
EXAMPLES = {
    "fast": {"discrete": 15, "continuous": 7},
    "medium": {"discrete": 400, "continuous": 60},
    "long": {"discrete": 5500, "continuous": 600},  # infinite draws that fail
    # valid_infinite are skipped, so the counted totals stay above 10,000 and 1,000
}[PROFILE]
# (n, m, p), N, dt: a small set, so the jit cache (keyed on shapes and dt) is reused
_FAST_CONFIGS = [((1, 1, 1), 20, 1e-3), ((2, 1, 1), 30, 1e-2), ((3, 2, 2), 40, 5e-2)]
_LONG_CONFIGS = [(s, N, dt) for s in [(1, 1, 1), (2, 1, 1), (3, 2, 2), (4, 2, 1), (6, 3, 3)]
                 for N in (10, 100, 400) for dt in (1e-4, 1e-3, 1e-2, 5e-2)]
CONFIGS = _FAST_CONFIGS if PROFILE == "fast" else _LONG_CONFIGS
if SHARD:
    _i, _k = (int(v) for v in SHARD.split("/"))
    CONFIGS = CONFIGS[_i % len(CONFIGS)::_k] or CONFIGS[_i % len(CONFIGS):][:1]

TOL = {"discrete": 1e-8, "continuous": 1e-8}  # relative (max-norm) on u, x and |J|
# Absolute floor of the relative errors: a control that is zero (Q = S = 0) is matched by any
# rounding-level answer (the oracles themselves return 1e-15 there).
FLOOR = 1e-6


def tolerance(method, rec):
    """TOL, widened by the conditioning of the terminal control.

    With a terminal weight S large against P the last samples' control is a huge gain times a
    small terminal error: its condition number grows like the terminal closed-loop rate times
    dt (``rho_f_dt``, up to 1e9 in the draws). The two independent oracles disagree by up to
    7e-6 at rho_f_dt = 6e8; the tolerance grows with sqrt(rho_f_dt) above 1.
    """
    return TOL[method] * max(1.0, rec["rho_f_dt"]) ** 0.5
BVP_MAX_RHO_DT = 3.0  # above this the exact BVP loses digits (exp(H dt)); use solve_ivp (Radau)

# (method, message pattern, condition on the draw's metrics, why it is a genuine limit)
JUSTIFIED_REJECTIONS = [
    ("continuous", r"too large for method='continuous'", lambda m: m["rho_dt"] >= 1.0,
     "dt beyond the continuous scheme's stability/conditioning limit (rho*dt >= 1)"),
    ("continuous", r"produced non-finite values",
     lambda m: max(m["rho_dt"], m["rho_f_dt"]) >= 1.0,
     "overflow of the continuous scheme on a stiff draw (rho*dt or rho_f*dt >= 1)"),
]
BAD = ("wrong", "silent_nan", "false_rejection")  # "ok_ill_conditioned": see classify
RECORDS: list[dict] = []


# ----------------------------------------------------------------------------- draws
def _psd(rng, k, rank, scale):
    L = rng.standard_normal((k, rank))
    return scale * (L @ L.T) / max(rank, 1)


def _system(rng, kind, n, m, p, a_scale):
    if kind == "chain":  # integrator chain with random damping
        A = np.diag(np.ones(n - 1), 1)
        A[-1] = -np.abs(rng.standard_normal(n)) * rng.uniform(0, 1)
        B = np.zeros((n, m))
        B[-1] = rng.standard_normal(m)
        B[:, 1:] += 0.1 * rng.standard_normal((n, m - 1))
        A, B = A * a_scale, B * a_scale
    else:
        A = a_scale * rng.standard_normal((n, n)) / math.sqrt(n)
        B = a_scale * rng.standard_normal((n, m))
    D = rng.standard_normal((p, n))
    return A, B, D


def _reference(rng, kind, N, p, dt):
    t = dt * np.arange(N + 1)
    tf = t[-1]
    if kind == "constant":
        return np.broadcast_to(rng.standard_normal(p), (N + 1, p)).copy()
    if kind == "pwlinear":  # a few random knots, straight lines in between
        k = rng.integers(2, 6)
        knots = np.sort(np.concatenate([[0.0, tf], rng.uniform(0, tf, k)]))
        vals = rng.standard_normal((knots.size, p))
        return np.stack([np.interp(t, knots, vals[:, j]) for j in range(p)], axis=1)
    if kind == "walk":  # a new slope every sample
        return np.cumsum(rng.standard_normal((N + 1, p)), axis=0) / math.sqrt(N)
    w = rng.uniform(0.2, 3.0, (3, p)) * 2 * np.pi / tf  # smooth: sum of sinusoids
    ph = rng.uniform(0, 2 * np.pi, (3, p))
    return np.sum(np.sin(w[None] * t[:, None, None] + ph[None]), axis=1) / 3


@st.composite
def problems(draw, horizon):
    cfg = draw(st.sampled_from(CONFIGS))
    (n, m, p), N, dt = cfg
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    a_scale = 10 ** draw(st.floats(-1, 1.5))
    qp = 10 ** draw(st.floats(-4, 8))  # weight scale ratio q/p
    s_ratio = draw(st.sampled_from([0.0, 1e-2, 1.0, 1e2, 1e4]))
    A, B, D = _system(rng, draw(st.sampled_from(["random", "chain"])), n, m, p, a_scale)
    P = _psd(rng, m, m, 1.0) + 0.1 * np.eye(m)
    p_scale = 10 ** rng.uniform(-3, 2)
    P *= p_scale
    q_rank = p if horizon == "infinite" else int(rng.integers(0, p + 1))
    Q = _psd(rng, p, q_rank, qp * p_scale) if q_rank else np.zeros((p, p))
    S = _psd(rng, p, int(rng.integers(1, p + 1)), s_ratio * qp * p_scale)
    rkind = draw(st.sampled_from(["constant", "pwlinear", "walk", "smooth"]))
    r = np.stack([_reference(rng, rkind, N, p, dt) for _ in range(BATCH)])
    x0 = rng.standard_normal((BATCH, n)) * draw(st.sampled_from([0.0, 1.0]))
    return {"A": A, "B": B, "D": D, "Q": Q, "P": P, "S": S, "r": r, "x0": x0, "dt": dt,
            "cfg": cfg, "seed": seed, "qp": qp, "rkind": rkind}


def _pbh_ok(A, B, discrete_dt=None, margin=1e-6):
    """(A, B) stabilisable by PBH with a margin (for detectability pass A', C')."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        unstable = lam.real >= -margin
        if unstable:
            M = np.hstack([A - lam * np.eye(n), B])
            sv = np.linalg.svd(M, compute_uv=False)
            if sv[-1] < 1e-6 * max(np.abs(M).max(), 1.0):
                return False
    return True


def valid_infinite(pr, method):
    A, B, D, Q, P = (pr[k] for k in "ABDQP")
    if not (_pbh_ok(A, B) and _pbh_ok(A.T, (D.T @ Q @ D).T)):
        return False
    try:
        if method == "discrete":
            O.dare_gain(A, B, D, Q, P, pr["dt"])
        else:
            O.care_gain(A, B, D, Q, P)
    except O.OracleError:
        return False
    return True


# ----------------------------------------------------------------------------- one run
def oracle(pr, method, horizon, b):
    args = (pr["A"], pr["B"], pr["D"], pr["Q"], pr["P"], pr["S"], pr["r"][b], pr["x0"][b],
            pr["dt"])
    if method == "discrete":
        if horizon == "finite":
            return O.discrete_kkt(*args)
        return O.discrete_dp(*args, horizon="infinite", terminal=TERMINAL)
    if pr["rho_dt"] <= BVP_MAX_RHO_DT:
        return O.continuous_bvp(*args, horizon=horizon, terminal=TERMINAL)
    return O.continuous_ivp(*args, horizon=horizon, terminal=TERMINAL)


def second_oracle(pr, method, horizon, b):
    """An independent second oracle for the same draw."""
    args = (pr["A"], pr["B"], pr["D"], pr["Q"], pr["P"], pr["S"], pr["r"][b], pr["x0"][b],
            pr["dt"])
    if method == "discrete":
        if horizon == "finite":
            return O.discrete_dp(*args)
        # the infinite horizon as the finite problem whose terminal cost is the exact
        # cost-to-go of the held reference (refined DARE X, steady adjoint h_N): a sparse KKT
        # solve, independent of the DP oracle's recursion
        X = O.dare_gain(*(pr[k] for k in "ABDQP"), pr["dt"])[0]
        hN = (O.steady_adjoint(*(pr[k] for k in "ABDQP"), pr["dt"], pr["r"][b][-1])
              if TERMINAL == "steady" else np.zeros(X.shape[0]))
        return O.discrete_kkt(*args, terminal=(X, hN))
    if pr["rho_dt"] <= BVP_MAX_RHO_DT:
        return O.continuous_ivp(*args, horizon=horizon, terminal=TERMINAL)
    return O.continuous_bvp(*args, horizon=horizon, terminal=TERMINAL)


def _errors(pr, method, u, x, J, refs):
    """Max relative errors (u, x, cost) of batch-first ``u, x, J`` against ``refs``."""
    eu = ex = ec = 0.0
    # u = -P^-1 B' λ: rounding in λ reaches u multiplied by |P^-1 B'|
    u_gain = max(1.0, float(np.abs(np.linalg.solve(pr["P"], pr["B"].T)).max()))
    for b, ref in enumerate(refs):
        ub = u[b, :-1] if method == "discrete" and u.shape[1] == ref.u.shape[0] + 1 else u[b]
        eu = max(eu, O.rel_err(ub, ref.u, FLOOR * u_gain))
        ex = max(ex, O.rel_err(x[b], ref.x, FLOOR))
        ec = max(ec, abs(float(J[b]) - ref.cost) / (abs(ref.cost) + 1e-14))
    return eu, ex, ec


SPREAD_FACTOR = 10.0  # ours may be off by this times the two oracles' disagreement


def metrics(pr):
    rho, rho_f = O.stiffness(*(pr[k] for k in "ABDQPS"))
    return {"rho_dt": rho * pr["dt"], "rho_f_dt": rho_f * pr["dt"]}


def cost_condition(pr, method, ref, b: int) -> float:
    """``max(1, (sum_k |dJ/dx_k| |x|_max + |dJ/du_k| |u|_max) / |J|)`` at the oracle's answer.

    The relative change of J when x and u move by a relative 1 (in max norm): the cost of a
    huge terminal weight is a difference of huge terms (a draw with S = 1e13: J = 87 with
    |D'S e_N| |x_N| = 1e14), so its relative error is that of x times this."""
    D, Q, P, S, dt = pr["D"], pr["Q"], pr["P"], pr["S"], pr["dt"]
    e = pr["r"][b] - ref.x @ D.T
    w = np.full(e.shape[0], dt)
    if method == "continuous":  # trapezoid weights of the oracle's quadrature, roughly
        w[0] = w[-1] = dt / 2
    else:
        w[-1] = 0.0
    gx = np.abs(w[:, None] * (e @ Q) @ D).sum() * np.abs(ref.x).max()
    gx += np.abs(D.T @ S @ e[-1]).sum() * np.abs(ref.x).max()
    u = ref.u[: e.shape[0] - (method == "discrete")]
    gu = np.abs(dt * u @ P).sum() * max(np.abs(u).max(), 1e-300)
    return max(1.0, (gx + gu) / max(abs(ref.cost), 1e-14))


def sensitivity(pr, method, horizon, refs_u, refs_x, refs_J):
    """How far the primary oracle moves when the data move by rounding: the largest error
    (as `_errors`) between its answer and its answers for ``S + 2p eps max|S| I`` and for A with
    each entry moved by 4 eps relative (seeded signs). An answer within SPREAD_FACTOR times this
    is the exact answer of data perturbed at the dtype's rounding (backward stable), so a draw
    whose answer such perturbations change beyond tol is ill-conditioned, not wrong: e.g.
    S with eigenvalues 2.4e-3 and 1.1e13 (the small one is S's own rounding), or a plant growing
    like exp(38) over the horizon."""
    eps = np.finfo(float).eps
    p = pr["S"].shape[0]
    sign = np.random.default_rng(pr["seed"] % 2**32).choice([-1.0, 1.0], pr["A"].shape)
    worst = 0.0
    for change in ({"S": pr["S"] + 2 * p * eps * np.abs(pr["S"]).max() * np.eye(p)},
                   {"A": pr["A"] * (1 + 4 * eps * sign)}):
        try:
            moved = [oracle({**pr, **change}, method, horizon, b) for b in range(BATCH)]
        except O.OracleError:
            continue
        worst = max(worst, *_errors(pr, method, refs_u, refs_x, refs_J, moved))
    return worst


_CLEAR_EVERY = 200  # compiled solves to keep: the long profile compiles thousands of them


def classify(pr, method, horizon):
    """Run lqt.solve on the draw and return its record (class, errors, stiffness)."""
    if len(RECORDS) % _CLEAR_EVERY == _CLEAR_EVERY - 1:
        # every compiled executable keeps its code mapped: a long run exhausted the process's
        # memory maps ("LLVM compilation error: Cannot allocate memory") after ~30 min
        jax.clear_caches()
    rec = {"method": method, "horizon": horizon, "cfg": str(pr["cfg"]), "seed": pr["seed"],
           "qp": pr["qp"], "rkind": pr["rkind"], **metrics(pr)}
    pr.update(rec)
    try:
        refs = [oracle(pr, method, horizon, b) for b in range(BATCH)]
    except O.OracleError:
        try:  # e.g. an exactly singular sparse KKT factor: the second oracle serves alone
            refs = [second_oracle(pr, method, horizon, b) for b in range(BATCH)]
            rec["oracle"] = "second"
        except O.OracleError:
            return None  # neither oracle can solve this draw: skip it
    try:
        sol = lqt.solve(lqt.LinearSystem(pr["A"], pr["B"], pr["D"]),
                        lqt.Weights(pr["Q"], pr["P"], pr["S"]), pr["r"], pr["dt"], pr["x0"],
                        method=method, horizon=horizon)
    except (ValueError, TypeError) as err:
        rec["message"] = str(err)[:300]
        rec["class"] = "false_rejection"
        for meth, pat, cond, _ in JUSTIFIED_REJECTIONS:
            if isinstance(err, ValueError) and meth == method and re.search(pat, str(err)) \
                    and cond(rec):
                rec["class"] = "justified_rejection"
        return rec
    u, x, J = np.asarray(sol.u), np.asarray(sol.x), np.asarray(sol.cost)
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(x)) and np.all(np.isfinite(J))):
        rec["class"] = "silent_nan"
        return rec
    eu, ex, ec = _errors(pr, method, u, x, J, refs)
    are_err = 0.0
    if horizon == "infinite":  # the constant Riccati solution is the stabilising ARE's
        A, B, D, Q, P = (pr[k] for k in "ABDQP")
        X = (O.dare_gain(A, B, D, Q, P, pr["dt"])[0] if method == "discrete"
             else O.care_gain(A, B, D, Q, P)[0])
        are_err = O.rel_err(np.asarray(sol.R[0]), X, 1e-10)
        ec = max(ec, are_err)
    # the cost is computed from x and u: its error is theirs times its condition number
    kappa = max(cost_condition(pr, method, ref, b) for b, ref in enumerate(refs))
    ec_run, ec = ec, max(ec / kappa, are_err)
    rec.update(err_u=eu, err_x=ex, err_cost=ec, err_cost_raw=ec_run, cost_cond=kappa)
    tol = tolerance(method, rec)
    rec["class"] = "ok" if max(eu, ex, ec) <= tol else "wrong"
    if rec["class"] == "wrong":
        # An ill-conditioned draw (an unstable plant over a long horizon, a near-singular terminal
        # transient) fixes u only to a few digits, and two independent oracles then disagree as
        # much as ours does: ours is wrong only beyond SPREAD_FACTOR times their disagreement.
        try:
            seconds = [second_oracle(pr, method, horizon, b) for b in range(BATCH)]
        except O.OracleError:
            seconds = [None]
        refs_u = np.stack([o.u for o in refs])
        refs_x = np.stack([o.x for o in refs])
        refs_J = np.array([o.cost for o in refs])
        spread, best = 0.0, max(eu, ex, ec)
        if all(o is not None for o in seconds):
            spread = max(_errors(pr, method, refs_u, refs_x, refs_J, seconds))
            err2 = max(*_errors(pr, method, u, x, J, seconds), are_err)
            best = min(best, err2)
            rec.update(oracle_spread=spread, err_second_oracle=err2)
        sens = sensitivity(pr, method, horizon, refs_u, refs_x, refs_J)
        rec["sensitivity"] = sens
        if best <= max(tol, SPREAD_FACTOR * max(spread, sens)):
            rec["class"] = "ok_ill_conditioned"
    return rec


def _check(rec, pr=None):
    if rec is None:
        return
    RECORDS.append(rec)
    dump = os.environ.get("LQTJAX_FUZZ_DUMP")  # a folder: keep failing draws to replay them
    if dump and pr is not None and rec["class"] in BAD:
        import pickle

        os.makedirs(dump, exist_ok=True)
        name = f"{rec['method']}-{rec['horizon']}-{rec['seed']}-{len(RECORDS)}-{rec['class']}"
        with open(os.path.join(dump, name + ".pkl"),
                  "wb") as f:
            pickle.dump(pr, f)
    if not COLLECT:
        assert rec["class"] not in BAD, rec


def _shard() -> tuple[int, int] | None:
    if not SHARD:
        return None
    i, k = (int(v) for v in SHARD.split("/"))
    if not 0 <= i < k:
        raise ValueError(f"LQTJAX_FUZZ_SHARD must be 'i/k' with 0 <= i < k, got {SHARD!r}")
    return i, k


def _fuzz(method, test_id: int):
    """The settings (and, for a shard, the seed) of one fuzz test."""
    shard = _shard()
    count = EXAMPLES[method] if shard is None else -(-EXAMPLES[method] // shard[1])
    common = settings(max_examples=count, suppress_health_check=list(HealthCheck),
                      deadline=None, **({} if shard is None else {"derandomize": False}))

    def wrap(fn):
        fn = common(fn)
        return fn if shard is None else hypothesis.seed(1_000_003 * test_id + shard[0])(fn)

    return wrap


@pytest.mark.parametrize("horizon", ["finite", "infinite"])
def test_fuzz_discrete(horizon):
    @_fuzz("discrete", 0 if horizon == "finite" else 1)
    @given(pr=problems(horizon))
    def run(pr):
        if horizon == "infinite" and not valid_infinite(pr, "discrete"):
            return
        _check(classify(pr, "discrete", horizon), pr)

    run()


@pytest.mark.parametrize("horizon", ["finite", "infinite"])
def test_fuzz_continuous(horizon):
    @_fuzz("continuous", 2 if horizon == "finite" else 3)
    @given(pr=problems(horizon))
    def run(pr):
        if horizon == "infinite" and not valid_infinite(pr, "continuous"):
            return
        _check(classify(pr, "continuous", horizon), pr)

    run()


# ----------------------------------------------------------------------------- oracle checks
DI = (np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]), np.array([[1.0, 0.0]]))


def _rand(seed, n=3, m=2, p=2, N=40, s_scale=2.0):
    rng = np.random.default_rng(seed)
    A, B, D = (rng.standard_normal(s) for s in ((n, n), (n, m), (p, n)))
    L = rng.standard_normal((p, p))
    r = np.cumsum(rng.standard_normal((N + 1, p)), axis=0) * 0.1
    return A, B, D, L @ L.T + 0.1 * np.eye(p), 0.1 * np.eye(m), s_scale * np.eye(p), r, \
        rng.standard_normal(n)


def test_oracle_double_integrator_gain_closed_form():
    q, p = 1e4, 1.0
    _, G = O.care_gain(*DI, np.array([[q]]), np.array([[p]]))
    w = math.sqrt(q / p)
    np.testing.assert_allclose(G, [[-w, -math.sqrt(2 * w)]], rtol=1e-12)


def test_oracle_discrete_kkt_equals_dp_and_dense_qp():
    from exact import QP

    for seed in range(3):
        args = _rand(seed)
        k, d, q = O.discrete_kkt(*args, 0.01), O.discrete_dp(*args, 0.01), QP(*args, 0.01)
        assert O.rel_err(k.u, d.u) < 1e-12 and O.rel_err(k.u, q.U) < 1e-10
        assert O.rel_err(k.x, q.x) < 1e-10 and abs(k.cost - q.J) < 1e-10 * abs(q.J)


@pytest.mark.parametrize("horizon", ["finite", "infinite"])
@pytest.mark.parametrize("s_scale", [2.0, 1e4])  # 1e4: stiff terminal transient
def test_oracle_bvp_equals_solve_ivp(horizon, s_scale):
    args = _rand(7, N=30, s_scale=s_scale)
    b = O.continuous_bvp(*args, 0.01, horizon=horizon)
    c = O.continuous_ivp(*args, 0.01, horizon=horizon)
    assert O.rel_err(c.u, b.u) < 1e-8 and O.rel_err(c.x, b.x) < 1e-8
    assert abs(c.cost - b.cost) < 1e-8 * abs(b.cost)


def test_oracle_discrete_tends_to_continuous_first_order():
    errs = []
    for dt in (1e-2, 1e-3):
        N = round(1.0 / dt)
        r = np.sin(3 * dt * np.arange(N + 1))[:, None]
        w = (np.array([[100.0]]), np.array([[1.0]]), np.array([[10.0]]))
        d = O.discrete_dp(*DI, *w, r, np.zeros(2), dt)
        c = O.continuous_bvp(*DI, *w, r, np.zeros(2), dt)
        errs.append(O.rel_err(d.u, c.u[:-1]))
    assert 8 < errs[0] / errs[1] < 12  # O(dt)


def test_oracle_infinite_held_reference_is_steady():
    """With r held and x0 on it, the steady-state terminal adjoint keeps the plant at rest."""
    w = (np.array([[1e4]]), np.array([[1.0]]), np.zeros((1, 1)))
    r = np.ones((201, 1))
    for res in (O.discrete_dp(*DI, *w, r, np.array([1.0, 0.0]), 1e-3, horizon="infinite"),
                O.continuous_bvp(*DI, *w, r, np.array([1.0, 0.0]), 1e-3, horizon="infinite")):
        np.testing.assert_allclose(res.x[:, 0], 1.0, atol=1e-10)
        np.testing.assert_allclose(res.u, 0.0, atol=1e-8)


# ----------------------------------------------------------------------------- regressions
def _solve(A, B, D, Q, P, S, r, x0, dt, method, horizon):
    return lqt.solve(lqt.LinearSystem(A, B, D), lqt.Weights(Q, P, S), r, dt, x0,
                     method=method, horizon=horizon)


def test_regression_a_discrete_infinite_R_equals_dare():
    """Issue (a): discrete infinite R was 150x off SciPy's DARE solution."""
    A = np.array([[0.0, 1.0], [-0.01, -0.01]])
    B, D = np.array([[0.0], [1.0]]), np.array([[0.0, 1.0]])
    Q, P, S, dt = np.array([[1e4]]), np.array([[1e-2]]), np.zeros((1, 1)), 1e-3
    r, x0 = np.ones((201, 1)), np.zeros(2)
    sol = _solve(A, B, D, Q, P, S, r, x0, dt, "discrete", "infinite")
    X, *_ = O.dare_gain(A, B, D, Q, P, dt)
    assert O.rel_err(np.asarray(sol.R[0]), X) < 1e-8
    ref = O.discrete_dp(A, B, D, Q, P, S, r, x0, dt, horizon="infinite", terminal=TERMINAL)
    # u is ~1e-6 here (a velocity reference the plant cannot hold: staying put is optimal), the
    # difference of terms of ~500 through a closed-loop pole at 1 - 1e-8 (condition ~1e14):
    # u_0 = -8.0e-7 in 50-digit arithmetic; lqtjax and the oracle agree with it to < 1e-6.
    assert np.abs(np.asarray(sol.u)[:-1] - ref.u).max() < 1e-6
    assert np.abs(np.asarray(sol.x) - ref.x).max() < 1e-8  # x is ~1e-9: the plant stays put


def test_regression_b_continuous_finite_terminal_weight():
    """Issue (b): u[-1] came out -2548 and the cost 12230 (correct: 0.0113 and 2.476e-5)."""
    A = np.array([[0.0, 1.0], [-0.0657, -0.0769]])
    B, D = np.array([[1.6088], [1.6434]]), np.array([[1.0, 0.0]])
    Q, P, S, dt, N = np.array([[3734.0]]), np.array([[2.261]]), np.array([[891.8]]), 0.0017, 222
    r, x0 = np.ones((N + 1, 1)), np.array([1.0, 0.0])
    sol = _solve(A, B, D, Q, P, S, r, x0, dt, "continuous", "finite")
    ref = O.continuous_bvp(A, B, D, Q, P, S, r, x0, dt)
    assert abs(ref.u[-1, 0] - 0.0113) < 1e-4 and abs(ref.cost - 2.4756e-5) < 1e-8
    assert O.rel_err(np.asarray(sol.u), ref.u) < 1e-6
    assert abs(float(sol.cost) - ref.cost) < 1e-6 * ref.cost


@pytest.mark.parametrize("method", ["discrete", "continuous"])
def test_regression_c_infinite_held_reference_keeps_tracking(method):
    """Issue (c): with r held at 1, y(t_f) fell to 0.5 and |u| reached 16 (h_N = 0)."""
    Q, P, S, dt, N = np.array([[1e4]]), np.array([[1.0]]), np.zeros((1, 1)), 1e-3, 3000
    r, x0 = np.ones((N + 1, 1)), np.array([1.0, 0.0])
    sol = _solve(*DI, Q, P, S, r, x0, dt, method, "infinite")
    assert abs(float(sol.y[-1, 0]) - 1.0) < 1e-6
    assert float(np.max(np.abs(sol.u))) < 1e-4


def test_regression_d_continuous_huge_weight_ratio():
    """Issue (d): q/p = 1e12, continuous: u was percent-level off."""
    Q, P, S, dt, N = np.array([[1e12]]), np.array([[1.0]]), np.zeros((1, 1)), 5e-4, 300
    t = dt * np.arange(N + 1)
    r, x0 = np.minimum(2 * t / t[-1], 1.0)[:, None], np.zeros(2)
    sol = _solve(*DI, Q, P, S, r, x0, dt, "continuous", "finite")
    ref = O.continuous_bvp(*DI, Q, P, S, r, x0, dt)
    assert O.rel_err(np.asarray(sol.u), ref.u) < 1e-6
    assert abs(float(sol.cost) - ref.cost) < 1e-6 * ref.cost


# ----------------------------------------------------------------------------- summary
RHO_BINS = [0.0, 1e-3, 1e-2, 1e-1, 0.3, 1.0, 3.0, 10.0, math.inf]


def summarise(records):
    """Counts per class and error-vs-rho*dt (and rho_f*dt) tables per (method, horizon)."""
    out = {}
    groups = defaultdict(list)
    for rec in records:
        groups[f"{rec['method']}/{rec['horizon']}"].append(rec)
    for key, recs in sorted(groups.items()):
        tables = {}
        for col in ("rho_dt", "rho_f_dt"):
            rows = []
            for lo, hi in itertools.pairwise(RHO_BINS):
                sel = [r for r in recs if lo <= r[col] < hi]
                errs = [max(r["err_u"], r["err_x"], r["err_cost"]) for r in sel if "err_u" in r]
                rows.append({"bin": [lo, hi], "n": len(sel),
                             "classes": dict(Counter(r["class"] for r in sel)),
                             "max_err": max(errs) if errs else None,
                             "median_err": float(np.median(errs)) if errs else None})
            tables[col] = rows
        worst = sorted((r for r in recs if "err_u" in r),
                       key=lambda r: -max(r["err_u"], r["err_x"], r["err_cost"]))[:5]
        out[key] = {"counts": dict(Counter(r["class"] for r in recs)), "by": tables,
                    "worst": worst,
                    "rejections": [r for r in recs if "rejection" in r["class"]][:10]}
    return out


def test_zz_fuzz_summary():
    """Print (and with LQTJAX_FUZZ_REPORT, write) the summary; in collect mode fail on BAD."""
    summary = summarise(RECORDS)
    report = {"profile": PROFILE, "shard": SHARD or None, "terminal": TERMINAL, "batch": BATCH,
              "tol": TOL, "examples": len(RECORDS), "summary": summary,
              "justified_rejections": [j[3] for j in JUSTIFIED_REJECTIONS]}
    if SHARD:  # every record, for tests/fuzz_merge.py
        report["records"] = RECORDS
    path = os.environ.get("LQTJAX_FUZZ_REPORT")
    if path:
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        with open(path, "w") as f:
            json.dump(report, f, indent=1, default=str)
    for key, s in summary.items():
        print(key, s["counts"])
    if COLLECT:
        bad = Counter(r["class"] for r in RECORDS if r["class"] in BAD)
        assert not bad, {k: s["counts"] for k, s in summary.items()}


# ----------------------------------------------------------------------------- long-profile finds
# Draws of the long profile (tests/fuzz_regressions.npz, saved from LQTJAX_FUZZ_DUMP pickles).
def _saved(name):
    data = np.load(os.path.join(os.path.dirname(__file__), "fuzz_regressions.npz"))
    pr = {k: data[f"{name}/{k}"] for k in ("A", "B", "D", "Q", "P", "S", "r", "x0")}
    pr.update(dt=float(data[f"{name}/dt"]), cfg="saved", seed=0, qp=1.0, rkind="saved")
    return pr


# parallel compiles for ~30 s on 2 cores: in the longer profiles only
@pytest.mark.parametrize("strategy", ["sequential", "blocked"]
                         + ([] if PROFILE == "fast" else ["parallel"]))
def test_regression_e_stiff_terminal_unstable_plant_is_solved(strategy):
    """Q = 0, rank-1 S on a plant with open-loop rate 3/s over 4 s: the pass from D'SD
    overflowed (a false rejection); the PSD fallback solves it. The draw is ill-conditioned
    (the states S does not weigh grow freely: the two oracles' x differ by 0.9), u is not."""
    pr = _saved("stiff_terminal_unstable")
    sol = lqt.solve(lqt.LinearSystem(pr["A"], pr["B"], pr["D"]),
                    lqt.Weights(pr["Q"], pr["P"], pr["S"]), pr["r"], pr["dt"], pr["x0"],
                    method="discrete", strategy=strategy)
    ref = O.discrete_kkt(*(pr[k] for k in "ABDQPS"), pr["r"][0], pr["x0"][0], pr["dt"])
    assert np.all(np.isfinite(np.asarray(sol.u)))
    u_gain = max(1.0, float(np.abs(np.linalg.solve(pr["P"], pr["B"].T)).max()))
    assert O.rel_err(np.asarray(sol.u[0])[:-1], ref.u, FLOOR * u_gain) < 1e-3
    if strategy == "sequential":
        assert classify(pr, "discrete", "finite")["class"] in ("ok", "ok_ill_conditioned")


def test_regression_f_steady_adjoint_with_high_gains():
    """q/p = 3e5, rho dt = 3660: the steady adjoint solved with I + C X lost 1e-7 in u;
    through I - Acl = -((Ad - I) + Bd G) it agrees with both oracles to 1e-13."""
    pr = _saved("steady_adjoint_high_gain")
    rec = classify(pr, "discrete", "infinite")
    assert rec["class"] == "ok" and max(rec["err_u"], rec["err_x"]) < 1e-11, rec


def test_regression_g_oracle_dare_refined_near_unit_pole():
    """SciPy's DARE was 2.6e-6 off (residual 1.4e-10) with a closed-loop pole at 1 - 1e-4;
    the oracle's Newton-Hewer refinement and lqtjax agree to 2e-12."""
    pr = _saved("slow_pole_dare")
    A, B, D, Q, P, dt = (*(pr[k] for k in "ABDQP"), pr["dt"])
    X = O.dare_gain(A, B, D, Q, P, dt)[0]
    sol = lqt.solve(lqt.LinearSystem(A, B, D), lqt.Weights(Q, P, pr["S"]), pr["r"], dt,
                    pr["x0"], method="discrete", horizon="infinite", outputs=("R",))
    assert O.rel_err(np.asarray(sol.R[0]), X, 1e-300) < 1e-11  # was 2.6e-6 against raw SciPy


@pytest.mark.parametrize("name, bound", [("stiff_terminal_last_control", 1e-10),
                                         ("stiff_terminal_growing_plant", 1e-4)])
def test_regression_h_stiff_terminal_first_adjoint_step(name, bound):
    """S = 5e10 against P = 1.8 (rho_f dt = 1.4e9), and S = 4e4 on a plant growing like
    exp(38) over the horizon: h_{N-1} = Phi'h_N with Phi = (I + C R_N)^-1 A formed by
    cancellation put 1e-7 into every h_k and the last control 1e-3 (relative) off; computed by
    push-through (lqtjax.core.adjoint.terminal_step) u matches both oracles to 4e-12 and 7e-6."""
    rec = classify(_saved(name), "discrete", "finite")
    assert rec["class"] == "ok" and rec["err_u"] < bound, rec
