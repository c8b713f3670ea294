"""Compile time a user waits for: the whole ``make demo`` run (``lqtjax generate`` on the
built-in example), counted by JAX's own monitoring events (issue 20, item 4).

Runs ``lqtjax generate --out <tmp>`` in this process, cold (JAX's persistent compilation cache
off, so that every program is compiled), with a listener on ``jax.monitoring``'s duration
events, and reports the wall time of the run beside the time spent tracing
(``jaxpr_trace_duration``), lowering to StableHLO (``jaxpr_to_mlir_module_duration``) and in
XLA's backend compile (``backend_compile_duration``), and how many programs were compiled.
Prints a table and writes JSON.

The test suite's compile share is measured the same way per test file by a pytest plugin (see
the issue-17 notes in ``experiments/README.md``); it is not rerun here (about 10 minutes).

    python experiments/bench_compile.py [--out results/bench_compile.json] [-- generate options]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
EVENTS = {
    "trace_s": "/jax/core/compile/jaxpr_trace_duration",
    "lower_s": "/jax/core/compile/jaxpr_to_mlir_module_duration",
    "backend_compile_s": "/jax/core/compile/backend_compile_duration",
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("results/bench_compile.json"))
    ap.add_argument("generate", nargs="*", help="extra options for lqtjax generate (after --)")
    args = ap.parse_args(argv)
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)  # cold: compile every program
    sys.path.insert(0, str(HERE.parent))
    import jax
    import jax.monitoring as mon

    jax.config.update("jax_enable_compilation_cache", False)
    totals, counts, per_fun = collections.Counter(), collections.Counter(), collections.Counter()

    def listen(event, duration, fun_name=None, **_):
        totals[event] += duration
        counts[event] += 1
        if event == EVENTS["backend_compile_s"]:
            per_fun[str(fun_name)] += duration

    mon.register_event_duration_secs_listener(listen)
    from lqtjax.cli import main as cli_main

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        code = cli_main(["generate", "--out", str(Path(tmp) / "results"), *args.generate])
        wall = time.perf_counter() - start
    row = {"case": "make demo (lqtjax generate, built-in example)", "exit_code": code,
           "wall_s": wall, "programs_compiled": counts[EVENTS["backend_compile_s"]],
           **{k: totals[v] for k, v in EVENTS.items()}}
    row["compile_share"] = (row["trace_s"] + row["lower_s"] + row["backend_compile_s"]) / wall
    row["largest_compiles_s"] = dict(per_fun.most_common(8))
    report = {"jax": jax.__version__, "backend": jax.default_backend(),
              "xla_flags": os.environ.get("XLA_FLAGS", ""), "cpu_count": os.cpu_count(),
              "rows": [row]}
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
    return code


if __name__ == "__main__":
    sys.exit(main())
