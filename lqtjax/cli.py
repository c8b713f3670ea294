"""The ``lqtjax`` command line and its file formats.

``lqtjax generate``   solve a batch of references (a built-in §5 batch, or an ``.npz`` file) and
                      write ``trajectories.npz`` plus a PNG preview.
``lqtjax reproduce``  run the paper reproduction (``experiments/reproduce_paper.py``, on the
                      linear models) and its MJX counterpart (``experiments/mjx_paper.py``).

Every output file is written atomically (temporary file in the same folder, then ``os.replace``),
so an interrupted run never leaves a partly written file.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DEFAULT_DT = 1e-3


def builtin_references(dt: float = DEFAULT_DT):
    """The built-in batch of §5 references: lines joined to circular arcs at unit speed.

    Sixteen variants of :func:`lqtjax.references.lines_and_arcs` (radius 0.3-0.6 m, side
    length 0.25 or 0.5 m, sharp corner at 0.8 or 1.0 s), held for 1 s after the slowest ends.

    Returns:
        ``(16, N+1, 2)`` positions [m] on the grid ``k * dt``.
    """
    import jax.numpy as jnp

    from lqtjax import references

    variants = [(r, b, tc) for r in (0.3, 0.4, 0.5, 0.6) for b in (0.25, 0.5) for tc in (0.8, 1.0)]
    ends = [references.lines_and_arcs_events(radius=r, side_length=b, corner_time=tc).end
            for r, b, tc in variants]
    n_steps = int(np.ceil((max(ends) + 1.0) / dt))
    return jnp.stack([references.lines_and_arcs(dt, n_steps, radius=r, side_length=b,
                                                corner_time=tc) for r, b, tc in variants])


def load_references(path: Path):
    """Read ``reference (..., N+1, p)`` (and optionally ``dt``, ``x0``) from an ``.npz`` file."""
    try:
        data = np.load(path)
    except (OSError, ValueError) as err:
        raise ValueError(f"--input {path}: cannot read it as an .npz file ({err})") from None
    if "reference" not in data:
        raise ValueError(f"--input {path}: needs an array named 'reference' of shape "
                         f"(..., N+1, p); found {sorted(data.files)}")
    ref = data["reference"]
    dt = float(data["dt"]) if "dt" in data else None
    x0 = data["x0"] if "x0" in data else None
    return ref, dt, x0


def _atomic_write(path: Path, write, mode: str = "wb") -> Path:
    """Write ``path`` through ``write(file)`` into a temporary file, then rename it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def save_npz(path: Path, **arrays) -> Path:
    """Write an ``.npz`` atomically; returns ``path``."""
    return _atomic_write(path, lambda f: np.savez(f, **arrays))


def save_json(path: Path, obj) -> Path:
    """Write ``obj`` as indented JSON atomically (NumPy scalars as floats); returns ``path``."""
    return _atomic_write(path, lambda f: json.dump(obj, f, indent=2, default=float), mode="w")


def _generate(args) -> int:
    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import lqtjax as lqt

    if args.input is None:
        dt = args.dt if args.dt is not None else DEFAULT_DT
        reference, x0 = builtin_references(dt), None
        source = "built-in §5 batch (lines + circular arcs, unit speed)"
    else:
        reference, file_dt, x0 = load_references(args.input)
        dt = args.dt if args.dt is not None else file_dt
        if dt is None:
            raise ValueError(f"--input {args.input} has no 'dt': pass --dt")
        source = str(args.input)
    system = lqt.systems.double_integrator(int(np.shape(reference)[-1]))
    weights = lqt.Weights(Q=args.q, P=args.p, S=args.s)
    if x0 is None:
        x0 = lqt.rest_state(system, np.asarray(reference)[..., 0, :])  # at rest on r_0
    start = time.perf_counter()
    sol = lqt.solve(system, weights, reference, dt, x0, method=args.method, horizon=args.horizon)
    jax.block_until_ready(sol)
    elapsed = time.perf_counter() - start
    out = Path(args.out)
    npz = save_npz(out / "trajectories.npz", t=sol.t, x=sol.x, u=sol.u, y=sol.y,
                   reference=np.asarray(reference), cost=sol.cost, q=args.q, p=args.p, s=args.s,
                   dt=dt, method=args.method, horizon=args.horizon)
    from lqtjax import plotting

    png = plotting.plot_xy_paths(np.asarray(sol.y)[:4], references=np.asarray(reference)[:4],
                                 path=out / "preview.png",
                                 title=f"LQT (solid) and references (dashed), q={args.q:g}")
    err = np.linalg.norm(np.asarray(sol.y) - np.asarray(reference), axis=-1)
    summary = {
        "source": source, "references": int(np.prod(np.shape(reference)[:-2])),
        "samples": int(np.shape(reference)[-2]), "dt": dt, "method": args.method,
        "horizon": args.horizon, "q": args.q, "p": args.p, "s": args.s,
        "solve_seconds_incl_compile": round(elapsed, 3),
        "max_path_error": float(err.max()), "rms_path_error": float(np.sqrt((err**2).mean())),
        "peak_control": float(np.abs(np.asarray(sol.u)).max()),
        "trajectories": str(npz), "preview": str(png),
    }
    print(json.dumps(summary, indent=2))
    return 0


def _find_experiment(name: str) -> Path:
    for root in (Path(__file__).resolve().parents[1], Path.cwd()):
        candidate = root / "experiments" / name
        if candidate.exists():
            return candidate
    raise FileNotFoundError(f"experiments/{name} not found next to the lqtjax package or in the "
                            "current folder: run from a checkout of the lqtjax repository")


EXPERIMENTS = {"paper": "reproduce_paper.py", "mjx": "mjx_paper.py"}


def _load_experiment(name: str):
    path = _find_experiment(EXPERIMENTS[name])
    spec = importlib.util.spec_from_file_location(f"lqtjax_experiment_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _reproduce(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    names = list(EXPERIMENTS) if args.only is None else [args.only]
    modules = {name: _load_experiment(name) for name in names}  # fail early if one is missing
    metrics = {name: module.run(Path(args.out)) for name, module in modules.items()}
    print(json.dumps(metrics, indent=2, default=float))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lqtjax", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="solve a batch of references and write trajectories")
    gen.add_argument("--input", type=Path, default=None,
                     help=".npz with 'reference' (..., N+1, p), optional 'dt' and 'x0'; "
                          "default: the built-in §5 batch")
    gen.add_argument("--out", default="results", help="output folder (default: results)")
    gen.add_argument("--dt", type=float, default=None, help=f"sample period [s] ({DEFAULT_DT})")
    gen.add_argument("--q", type=float, default=1e4, help="tracking weight q (1e4)")
    gen.add_argument("--p", type=float, default=1.0, help="control weight p (1)")
    gen.add_argument("--s", type=float, default=0.0, help="terminal weight s (0)")
    gen.add_argument("--method", choices=("continuous", "discrete"), default="continuous")
    gen.add_argument("--horizon", choices=("finite", "infinite"), default="finite")
    gen.add_argument("--x64", action="store_true", help="solve in float64")
    gen.set_defaults(func=_generate)
    rep = sub.add_parser("reproduce", help="reproduce the paper's Figures 1-7 and metrics")
    rep.add_argument("--out", default="results/paper", help="output folder (results/paper)")
    rep.add_argument("--only", choices=tuple(EXPERIMENTS), default=None,
                     help="run one study: 'paper' (linear models, Figs 1-7) or 'mjx' (MuJoCo "
                          "arms); default both")
    rep.set_defaults(func=_reproduce)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Console entry point ``lqtjax``."""
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (ValueError, TypeError, FileNotFoundError) as err:
        print(f"lqtjax {args.command}: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
