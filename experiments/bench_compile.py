"""Compile time a user waits for: the whole ``make demo`` run (``lqtjax generate`` on the
built-in example), counted from JAX's own compile log (issue 20, item 4).

Runs the ``lqtjax generate --out <tmp>`` command in a subprocess, cold (JAX's persistent
compilation cache off, so that every program is compiled), with ``JAX_LOG_COMPILES=1``, and
reads from its log the time spent tracing (``Finished tracing``), lowering to StableHLO
(``Finished jaxpr to MLIR module conversion``) and in XLA's backend compile (``Finished XLA
compilation``) beside the command's wall time, how many programs were compiled and the
largest compiles. Prints a table and writes JSON.

``--strategies`` measures, in this process, the compile of ``lqt.solve`` per strategy instead:
``jax.jit(f).trace(...)``, ``.lower()`` and ``.compile()`` timed separately (caches cleared
before each), for a 2-DOF double integrator (``di``) and a coupled n = 4 plant (``coupled``),
per method, dtype and N, finite horizon, B = 1; ``parallel_assoc`` is the parallel strategy
with its Riccati pass as the ``lax.associative_scan`` it was before issue 20 (kept here as the
baseline of the same run); ``--grad`` times ``jax.grad`` of the summed cost w.r.t. the
reference instead of the solve. Rows are written to the JSON as they finish.

    python experiments/bench_compile.py [--out results/bench_compile.json] [-- generate options]
    python experiments/bench_compile.py --strategies [--plants di,coupled]
        [--methods continuous,discrete] [--dtypes float64,float32] [--steps 40,400,4000]
        [--names sequential,blocked,parallel,parallel_assoc] [--grad]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
PATTERNS = {
    "trace_s": re.compile(r"Finished tracing \S+ for jit in ([0-9.eE+-]+) sec"),
    "lower_s": re.compile(r"Finished jaxpr to MLIR module conversion \S+ in ([0-9.eE+-]+) sec"),
    "backend_compile_s": re.compile(r"Finished XLA compilation of (\S+) in ([0-9.eE+-]+) sec"),
}


def parse(log: str) -> dict:
    """Totals of the three phases, the number of backend compiles and the largest ones."""
    row = {k: 0.0 for k in PATTERNS}
    per_fun = collections.Counter()
    for line in log.splitlines():
        for key, pat in PATTERNS.items():
            m = pat.search(line)
            if m:
                sec = float(m.groups()[-1])
                row[key] += sec
                if key == "backend_compile_s":
                    per_fun[m.group(1)] += sec
    row["programs_compiled"] = sum(1 for line in log.splitlines()
                                   if PATTERNS["backend_compile_s"].search(line))
    row["largest_compiles_s"] = dict(per_fun.most_common(8))
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/bench_compile.json"))
    ap.add_argument("--strategies", action="store_true", help="the per-strategy grid instead")
    ap.add_argument("--plants", default="di,coupled")
    ap.add_argument("--methods", default="continuous,discrete")
    ap.add_argument("--dtypes", default="float64,float32")
    ap.add_argument("--steps", default="40,400,4000")
    ap.add_argument("--names", default="sequential,blocked,parallel,parallel_assoc")
    ap.add_argument("--grad", action="store_true")
    ap.add_argument("generate", nargs="*", help="extra options for lqtjax generate (after --)")
    args = ap.parse_args(argv)
    if args.strategies:
        return run_grid(args)
    env = dict(os.environ, JAX_LOG_COMPILES="1", JAX_ENABLE_COMPILATION_CACHE="false")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    env["PYTHONPATH"] = os.pathsep.join([str(HERE.parent), env.get("PYTHONPATH", "")])
    cli = Path(sys.executable).with_name("lqtjax")
    command = [str(cli)] if cli.exists() else [sys.executable, "-m", "lqtjax.cli"]
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        done = subprocess.run([*command, "generate", "--out", str(Path(tmp) / "results"),
                               *args.generate], capture_output=True, text=True, env=env)
        wall = time.perf_counter() - start
    if done.returncode != 0:
        print(done.stderr[-2000:], file=sys.stderr)
    row = {"case": "make demo (lqtjax generate, built-in example)",
           "exit_code": done.returncode, "wall_s": wall, **parse(done.stderr)}
    row["compile_share"] = (row["trace_s"] + row["lower_s"] + row["backend_compile_s"]) / wall
    report = {"python": sys.version.split()[0], "cpu_count": os.cpu_count(),
              "xla_flags": os.environ.get("XLA_FLAGS", ""), "rows": [row]}
    print(f"{'case':48s} {'wall s':>7s} {'trace s':>8s} {'lower s':>8s} {'compile s':>9s} "
          f"{'programs':>8s} {'share':>6s}")
    print(f"{row['case']:48s} {wall:7.1f} {row['trace_s']:8.1f} {row['lower_s']:8.1f} "
          f"{row['backend_compile_s']:9.1f} {row['programs_compiled']:8d} "
          f"{100 * row['compile_share']:5.0f}%")
    for name, sec in row["largest_compiles_s"].items():
        print(f"  backend compile {sec:6.2f} s  {name}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")
    return done.returncode


def _plant(kind, dtype):
    """``di``: two double integrators (n = 4, m = 2, p = 2); ``coupled``: a seeded Hurwitz
    n = 4 plant with m = p = 2."""
    import jax.numpy as jnp
    import numpy as np

    import lqtjax as lqt

    if kind == "di":
        A = np.kron(np.eye(2), [[0.0, 1.0], [0.0, 0.0]])
        B = np.kron(np.eye(2), [[0.0], [1.0]])
        D = np.kron(np.eye(2), [[1.0, 0.0]])
    else:
        rng = np.random.default_rng(0)
        M = rng.normal(size=(4, 4))
        A = M - (np.linalg.eigvals(M).real.max() + 0.5) * np.eye(4)
        B, D = rng.normal(size=(4, 2)), rng.normal(size=(2, 4))
    system = lqt.LinearSystem(*(jnp.asarray(a, dtype) for a in (A, B, D)))
    weights = lqt.Weights(*(jnp.asarray(w * np.eye(2), dtype) for w in (100.0, 1.0, 10.0)))
    return system, weights


def _assoc_riccati(self, element, R_final, n_steps):
    """The parallel Riccati pass before issue 20: ``lax.associative_scan`` of the elements."""
    import jax
    import jax.numpy as jnp

    from lqtjax.core.strategies import _combine_elements

    n = R_final.shape[0]
    C = element.Lc @ element.Lc.T
    zero = jnp.zeros((1, n, n), R_final.dtype)
    elems = tuple(jnp.concatenate([jnp.broadcast_to(a, (n_steps, n, n)), last])
                  for a, last in ((element.A, zero), (C, zero), (element.J, R_final[None])))
    _, _, R = jax.lax.associative_scan(lambda later, earlier: _combine_elements(earlier, later),
                                       elems, reverse=True)
    return R


def compile_times(plant, method, dtype, strategy, n_steps, grad=False) -> dict:
    """Trace, lower and backend-compile seconds of one ``lqt.solve`` (or its gradient)."""
    import jax
    import jax.numpy as jnp

    import lqtjax as lqt
    from lqtjax.core import strategies

    system, weights = _plant(plant, dtype)
    name = "parallel" if strategy == "parallel_assoc" else strategy

    def solve(r):
        return lqt.solve(system, weights, r, 0.01, method=method, strategy=name)

    f = jax.grad(lambda r: solve(r).cost.sum()) if grad else solve
    r = jnp.zeros((n_steps + 1, 2), dtype)
    saved = strategies.Parallel.riccati
    if strategy == "parallel_assoc":
        strategies.Parallel.riccati = _assoc_riccati
    try:
        jax.clear_caches()
        t0 = time.perf_counter()
        traced = jax.jit(f).trace(r)
        t1 = time.perf_counter()
        lowered = traced.lower()
        t2 = time.perf_counter()
        lowered.compile()
        t3 = time.perf_counter()
    finally:
        strategies.Parallel.riccati = saved
    return {"trace_s": t1 - t0, "lower_s": t2 - t1, "backend_compile_s": t3 - t2,
            "total_s": t3 - t0, "jaxpr_eqns": len(traced.jaxpr.eqns),
            "stablehlo_lines": lowered.as_text().count("\n")}


def run_grid(args) -> int:
    """The ``--strategies`` grid: a table, and the JSON rewritten after every row."""
    import jax

    jax.config.update("jax_enable_x64", True)
    rows = []
    report = {"python": sys.version.split()[0], "cpu_count": os.cpu_count(),
              "backend": jax.default_backend(), "jax": jax.__version__,
              "grad": args.grad, "rows": rows}
    print(f"{'plant':8s} {'method':10s} {'dtype':7s} {'strategy':14s} {'N':>5s} {'trace':>6s} "
          f"{'lower':>6s} {'compile':>7s} {'total':>6s} {'x seq':>6s}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for plant in args.plants.split(","):
        for method in args.methods.split(","):
            for dtype in args.dtypes.split(","):
                for n_steps in map(int, args.steps.split(",")):
                    base = None
                    for strategy in args.names.split(","):
                        t = compile_times(plant, method, dtype, strategy, n_steps, args.grad)
                        if strategy == "sequential":
                            base = t["total_s"]
                        t["vs_sequential"] = t["total_s"] / base if base else None
                        rows.append({"plant": plant, "method": method, "dtype": dtype,
                                     "strategy": strategy, "n_steps": n_steps, **t})
                        ratio = f"{t['vs_sequential']:6.2f}" if base else f"{'':6s}"
                        print(f"{plant:8s} {method:10s} {dtype:7s} {strategy:14s} {n_steps:5d} "
                              f"{t['trace_s']:6.2f} {t['lower_s']:6.2f} "
                              f"{t['backend_compile_s']:7.2f} {t['total_s']:6.2f} {ratio}",
                              flush=True)
                        args.out.write_text(json.dumps(report, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
