"""GPU self-check of ``strategy="fused"`` (the Pallas kernels of ``lqtjax.core.fused``).

One run validates and measures the kernels on the GPU (jax, numpy and this checkout only):

1. **Passes.** ``Fused.backward``/``forward`` against ``Sequential``'s ``lax.scan`` on random
   data, ``n = 12`` (6 DOF), N = 4000, B = 1, 1024, 16384: time-varying ``Phi_k = 0.999 Q_k``
   (random orthogonal, so rounding errors neither grow nor decay) and constant ``Phi``. Errors
   ``max |a - b| / max |b|`` of float32 fused against float64 sequential (goal 1e-5) and of
   float64 fused against float64 sequential; times (median of repeats, jitted) of fused and
   sequential float32 backward, and the floor: a jitted elementwise kernel that reads ``c`` and
   writes an array the size of ``h``. At the largest B, a sweep of ``block`` x ``num_warps`` x
   ``chunk`` (time steps per loop iteration).
2. **Solve.** ``lqt.solve`` inside the caller's ``jax.jit`` (``bench_solve.bench_case``, all
   outputs, continuous, finite horizon, the benchmark problem of ``bench_solve``), float32, for
   sequential, parallel and fused: time, floor and ratio; and the fused float32 error in u and x
   against float64 sequential on the first ``min(B, 64)`` references.

Usage::

    python experiments/check_pallas_gpu.py [--out results/check_pallas_gpu.json] [--quick]

``--quick``: tiny sizes (runs on CPU, the kernels interpreted).
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from bench_solve import DT, bench_case, machine_info, problem, save_json, timed  # noqa: E402

import lqtjax as lqt  # noqa: E402
from lqtjax.core.fused import DEFAULT_BLOCK, Fused  # noqa: E402
from lqtjax.core.strategies import Sequential  # noqa: E402

FULL = dict(batches=(1, 1024, 16384), n_steps=4000, dof=6, repeats=5,
            blocks=(64, 128, 256, 512), warps=(2, 4), chunks=(1, 8, 16))
QUICK = dict(batches=(1, 9, 40), n_steps=200, dof=6, repeats=2, blocks=(8, 32), warps=(4,),
             chunks=(1, 4))


def rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def pass_data(n_steps, n, batch, seed=0):
    """float64 ``Phi (N, n, n)`` = 0.999 x random orthogonal, ``c (N, n, B)``, ``s (n, B)``."""
    rng = np.random.default_rng(seed)
    Qs, _ = np.linalg.qr(rng.standard_normal((n_steps, n, n)))
    return (0.999 * Qs, 1e-2 * rng.standard_normal((n_steps, n, batch)),
            rng.standard_normal((n, batch)))


def both_passes(strategy):
    return jax.jit(lambda P, c, s: (strategy.backward(P, c, s), strategy.forward(P, c, s)))


def check_passes(batch, n_steps, n, repeats):
    """Errors and times of the fused passes at one batch size, both kinds of Phi."""
    Phi, c, s = pass_data(n_steps, n, batch)
    fused_bwd, seq_bwd = jax.jit(Fused().backward), jax.jit(Sequential().backward)
    floor = jax.jit(lambda c, s: jnp.concatenate([2.0 * c + 1.0, s[None]]))
    rows = []
    for kind in ("varying", "constant"):
        P = Phi if kind == "varying" else Phi[:1]
        P_seq = np.broadcast_to(P, Phi.shape)
        ref = both_passes(Sequential())(*(jnp.asarray(a) for a in (P_seq, c, s)))
        f64 = both_passes(Fused())(*(jnp.asarray(a) for a in (P, c, s)))
        f32_args = [jnp.asarray(a, jnp.float32) for a in (P, c, s)]
        f32 = both_passes(Fused())(*f32_args)
        row = {"part": "passes", "batch": batch, "N": n_steps, "n": n, "phi": kind,
               "block": DEFAULT_BLOCK,
               "err_f32_vs_f64_h": rel(f32[0], ref[0]), "err_f32_vs_f64_x": rel(f32[1], ref[1]),
               "err_f64_vs_f64_h": rel(f64[0], ref[0]), "err_f64_vs_f64_x": rel(f64[1], ref[1])}
        del ref, f64, f32
        seq_args = [jnp.asarray(a, jnp.float32) for a in (P_seq, c, s)]
        row["fused_bwd_s"] = timed(lambda a=f32_args: fused_bwd(*a), repeats)[1]
        row["seq_bwd_s"] = timed(lambda a=seq_args: seq_bwd(*a), repeats)[1]
        row["floor_s"] = timed(lambda a=f32_args: floor(a[1], a[2]), repeats)[1]
        row["fused_x_floor"] = row["fused_bwd_s"] / row["floor_s"]
        rows.append(row)
        print(f"passes B={batch:6d} N={n_steps} n={n} Phi {kind:8s}: f32 vs f64 h "
              f"{row['err_f32_vs_f64_h']:.1e} x {row['err_f32_vs_f64_x']:.1e}; f64 h "
              f"{row['err_f64_vs_f64_h']:.1e} x {row['err_f64_vs_f64_x']:.1e}; backward fused "
              f"{1e3 * row['fused_bwd_s']:.3f} ms, sequential {1e3 * row['seq_bwd_s']:.3f} ms, "
              f"floor {1e3 * row['floor_s']:.3f} ms ({row['fused_x_floor']:.1f}x)", flush=True)
    return rows


def sweep(batch, n_steps, n, blocks, warps, chunks, repeats):
    """Backward time, constant Phi, float32, per (block, num_warps, chunk)."""
    Phi, c, s = pass_data(n_steps, n, batch)
    args = [jnp.asarray(a, jnp.float32) for a in (Phi[:1], c, s)]
    rows = []
    for block, nw, chunk in itertools.product(blocks, warps, chunks):
        row = {"part": "sweep", "batch": batch, "N": n_steps, "n": n, "block": block,
               "num_warps": nw, "chunk": chunk}
        try:
            fn = jax.jit(Fused(block=block, num_warps=nw, chunk=chunk).backward)
            row["fused_bwd_s"] = timed(lambda f=fn: f(*args), repeats)[1]
            msg = f"{1e3 * row['fused_bwd_s']:.3f} ms"
        except Exception as err:  # a configuration Triton refuses: note it, go on
            row["error"] = f"{type(err).__name__}: {err}"[:500]
            msg = row["error"][:200]
        rows.append(row)
        print(f"sweep B={batch} block={block:4d} num_warps={nw} chunk={chunk:2d}: {msg}",
              flush=True)
    return rows


def check_solve(batch, n_steps, dof, repeats, floors):
    """``lqt.solve`` under jit per strategy (float32), and fused's error vs float64."""
    rows = []
    for strategy in ("sequential", "parallel", "fused"):
        try:
            row, sol = bench_case("fused_chk", batch, dof, jnp.float32, "continuous", strategy,
                                  repeats, floors, n_steps=n_steps, call="jit")
        except Exception as err:
            rows.append({"part": "solve", "batch": batch, "strategy": strategy,
                         "error": f"{type(err).__name__}: {err}"[:2000]})
            print(f"solve B={batch} {strategy}: FAILED {rows[-1]['error'][:300]}", flush=True)
            continue
        row["part"] = "solve"
        if strategy == "fused":
            k = min(batch, 64)
            system, weights, ref, x0 = problem(batch, dof, jnp.float64, n_steps)
            base = lqt.solve(system, weights, ref[:k], DT, x0[:k], strategy="sequential",
                             outputs=("x", "u"))
            row["err_u_vs_f64_seq"] = rel(sol.u[:k], base.u)
            row["err_x_vs_f64_seq"] = rel(sol.x[:k], base.x)
            row["err_refs"] = k
        del sol
        rows.append(row)
        extra = (f"; u err vs f64 sequential {row['err_u_vs_f64_seq']:.1e}, x "
                 f"{row['err_x_vs_f64_seq']:.1e}" if strategy == "fused" else "")
        print(f"solve B={batch:6d} N={n_steps} {dof} DOF {strategy:10s} jit: "
              f"{1e3 * row['run_s']:.3f} ms, floor {1e3 * row['floor_s']:.3f} ms "
              f"({row['ratio_to_floor']:.1f}x), compile {row['compile_s']:.1f} s{extra}",
              flush=True)
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/check_pallas_gpu.json")
    parser.add_argument("--quick", action="store_true", help="tiny sizes (CPU)")
    parser.add_argument("--skip", default="", help="comma-separated: passes,sweep,solve")
    args = parser.parse_args(argv)
    cfg, skip = (QUICK if args.quick else FULL), set(args.skip.split(","))
    t0 = time.perf_counter()
    info = machine_info()
    print(info, flush=True)
    n, N, reps = 2 * cfg["dof"], cfg["n_steps"], cfg["repeats"]
    rows, floors = [], {}
    for batch in cfg["batches"]:
        if "passes" not in skip:
            rows += check_passes(batch, N, n, reps)
    if "sweep" not in skip:
        rows += sweep(cfg["batches"][-1], N, n, cfg["blocks"], cfg["warps"], cfg["chunks"], reps)
    for batch in cfg["batches"]:
        if "solve" not in skip:
            rows += check_solve(batch, N, cfg["dof"], reps, floors)
    worst = max((r.get(k, 0.0) for r in rows for k in ("err_f32_vs_f64_h", "err_f32_vs_f64_x",
                                                         "err_u_vs_f64_seq")), default=0.0)
    report = {"machine": info, "device_kind": info["device_kind"], "quick": args.quick,
              "config": {k: list(v) if isinstance(v, tuple) else v for k, v in cfg.items()},
              "rows": rows, "worst_f32_err": worst, "goal_f32_err": 1e-5,
              "wall_s": time.perf_counter() - t0}
    out = save_json(Path(args.out), report)
    print(f"worst float32 error {worst:.2e} (goal 1e-5): {'OK' if worst <= 1e-5 else 'MISSED'}; "
          f"wrote {out} in {report['wall_s']:.0f} s on {info['device_kind']}")


if __name__ == "__main__":
    main()
