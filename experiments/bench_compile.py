"""Compile time a user waits for: the whole ``make demo`` run (``lqtjax generate`` on the
built-in example), counted from JAX's own compile log (issue 20, item 4).

Runs the ``lqtjax generate --out <tmp>`` command in a subprocess, cold (JAX's persistent
compilation cache off, so that every program is compiled), with ``JAX_LOG_COMPILES=1``, and
reads from its log the time spent tracing (``Finished tracing``), lowering to StableHLO
(``Finished jaxpr to MLIR module conversion``) and in XLA's backend compile (``Finished XLA
compilation``) beside the command's wall time, how many programs were compiled and the
largest compiles. Prints a table and writes JSON.

    python experiments/bench_compile.py [--out results/bench_compile.json] [-- generate options]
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
    ap.add_argument("generate", nargs="*", help="extra options for lqtjax generate (after --)")
    args = ap.parse_args(argv)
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


if __name__ == "__main__":
    sys.exit(main())
