"""The ``lqtjax`` command line and its file formats.

``lqtjax generate``   solve a batch of references (a built-in §5 batch, or an ``.npz`` file) and
                      write ``trajectories.npz`` plus a PNG preview.
``lqtjax tune``       tune the LQT weights from a TOML/JSON config (:mod:`lqtjax.tuning.command`).
``lqtjax reproduce``  run the paper reproduction (:mod:`lqtjax.paper.linear`, on the linear
                      models) and its MJX counterpart (:mod:`lqtjax.paper.mjx`).

``generate`` checks everything it can before it solves or writes anything (the input file, the
shapes, ``--out``, an estimate of the memory the solve needs), and writes its outputs together
through :class:`lqtjax.io.AtomicFiles`: an interrupted or failed run leaves the old files as they
were and no temporaries. Exit codes: 0 success, 2 bad input or other error (a one-line message),
130 interrupted (SIGINT), 143 terminated (SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from lqtjax.io import AtomicFiles, exit_on_signals, save_json, save_npz  # noqa: F401 (experiments/)

DEFAULT_DT = 1e-3
MAX_AXES = 64  # more reference axes than this is almost surely a transposed array
PREVIEW_REFERENCES = 4
PREVIEW_AXES = 8
GiB = 2**30
EXIT_ERROR, EXIT_INTERRUPTED = 2, 130  # and 143 on SIGTERM (lqtjax.io.exit_on_signals)
OUTPUTS = ("trajectories.npz", "preview.png")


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


# --- input -----------------------------------------------------------------------------------


def _read_npz(path: Path) -> dict:
    """The arrays of an ``.npz`` file, or a ``ValueError`` naming the file and the problem."""
    where = f"--input {path}"
    if not path.exists():
        raise ValueError(f"{where}: no such file")
    if not path.is_file():
        raise ValueError(f"{where}: not a file")
    try:
        data = np.load(path, allow_pickle=False)
    except EOFError:
        raise ValueError(f"{where}: the file is empty (expected an .npz from np.savez)") from None
    except Exception as err:  # BadZipFile (truncated), ValueError (not NumPy data), OSError, ...
        raise ValueError(f"{where}: cannot read it as an .npz file "
                         f"({type(err).__name__}: {err})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ValueError(f"{where}: holds a single array of shape {np.shape(data)} (an .npy file); "
                         "expected an .npz: np.savez(FILE, reference=..., dt=...)")
    try:
        with data:
            return {name: data[name] for name in data.files}
    except Exception as err:  # a damaged member (CRC, zlib, truncated), pickled objects, ...
        raise ValueError(f"{where}: cannot read its arrays ({type(err).__name__}: {err})") from None


def _real(a: np.ndarray, what: str) -> np.ndarray:
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{what} must hold real numbers, got dtype {a.dtype}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} contains NaN or inf")
    return a.astype(np.float64)


def check_reference(ref, where: str) -> np.ndarray:
    """Check ``reference (..., N+1, p)`` before anything is solved; return it as float64."""
    ref = np.asarray(ref)
    what = f"{where}: 'reference'"
    if ref.ndim < 2:
        hint = " (one axis: save reference[:, None])" if ref.ndim == 1 else ""
        raise ValueError(f"{what} must have shape (..., N+1, p), got {ref.shape}{hint}")
    samples, p = ref.shape[-2:]
    if ref.size == 0:
        raise ValueError(f"{what} is empty (shape {ref.shape}): it needs at least one reference "
                         "of at least 2 samples of at least 1 axis")
    if samples < 2:
        raise ValueError(f"{what} needs at least 2 samples along its time axis (the second "
                         f"last), got shape {ref.shape}")
    if p > MAX_AXES or p > samples:
        raise ValueError(
            f"{what} of shape {ref.shape} reads as N+1 = {samples} samples of p = {p} axes "
            f"(at most {MAX_AXES} axes, and no more axes than samples): is it transposed? The "
            "time axis must be the second last: save reference.swapaxes(-1, -2)")
    return _real(ref, what)


def check_dt(dt, what: str) -> float:
    """A positive finite sample period."""
    a = np.asarray(dt)
    real = np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)
    if a.ndim != 0 or not real:
        raise ValueError(f"{what} must be one positive number, got {a.dtype} of shape {a.shape}")
    value = float(a)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{what} must be a positive finite number, got {value}")
    return value


def check_x0(x0, batch: tuple, n: int, where: str) -> np.ndarray:
    """``x0`` of shape ``(n,)`` or broadcasting to ``batch + (n,)``."""
    x0 = np.asarray(x0)
    target = (*batch, n)
    try:
        ok = x0.shape[-1:] == (n,) and np.broadcast_shapes(x0.shape, target) == target
    except ValueError:
        ok = False
    if not ok:
        raise ValueError(f"{where}: 'x0' must have shape ({n},) or broadcast to {target} (the "
                         f"batch of the reference + n = {n} states), got {x0.shape}")
    return _real(x0, f"{where}: 'x0'")


def load_references(path):
    """Read and check ``reference (..., N+1, p)`` and the optional ``dt``, ``x0`` of an ``.npz``.

    Returns:
        ``(reference float64, dt or None, x0 or None)``; ``x0`` is checked against the double
        integrator of ``p`` axes (``n = 2p`` states).

    Raises:
        ValueError: naming the file and what is wrong with it.
    """
    path = Path(path)
    where = f"--input {path}"
    data = _read_npz(path)
    if "reference" not in data:
        raise ValueError(f"{where}: needs an array named 'reference' of shape (..., N+1, p); "
                         f"found {sorted(data)}")
    ref = check_reference(data["reference"], where)
    dt = check_dt(data["dt"], f"{where}: 'dt'") if "dt" in data else None
    x0 = check_x0(data["x0"], ref.shape[:-2], 2 * ref.shape[-1], where) if "x0" in data else None
    return ref, dt, x0


# --- resources -------------------------------------------------------------------------------


def solve_memory_bytes(batch: int, samples: int, n: int, m: int, p: int, itemsize: int,
                       method: str = "continuous") -> int:
    """Estimate of the peak memory [bytes] of ``lqt.solve`` and of this command's copies.

    Calibrated on peak RSS of the XLA CPU backend (float32 and float64, p = 2 and 4, B = 1 and
    64, N = 1e5 and 5e5): per time step about 80 n^2 numbers for ``"continuous"`` (the Riccati
    solution and its midpoints, the gains, the adjoint and forward step maps, intermediates) and
    40 n^2 for ``"discrete"``; per reference and step about 4 (2n + m + p) (x, h, u, y and their
    batch-last copies); plus the float64 reference held here. A safety factor of 1.5 on top.
    """
    per_step = (80 if method == "continuous" else 40) * n * n
    per_reference_step = 4 * (2 * n + m + p)
    numbers = samples * (per_step + batch * per_reference_step)
    return int(1.5 * (numbers * itemsize + 2 * batch * samples * p * 8))


def default_memory_budget() -> int:
    """A quarter of the physical memory, or 4 GiB where it cannot be read."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, OSError, ValueError):
        return 4 * GiB
    return total // 4 if total > 0 else 4 * GiB


def parse_size(text: str) -> float:
    """``--max-memory``: bytes, with an optional K/M/G/T suffix (binary, ``B``/``iB`` optional),
    or ``none`` for no limit."""
    t = text.strip().lower()
    if t in ("none", "off", "inf", "unlimited"):
        return math.inf
    for suffix in ("ib", "b"):
        t = t.removesuffix(suffix)
    scale = 1
    if t and t[-1] in "kmgt":
        scale, t = 1024 ** ("kmgt".index(t[-1]) + 1), t[:-1]
    try:
        value = float(t) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a size like 4G, 512M or 1e9, or 'none'; "
                                         f"got {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def _size(nbytes: float) -> str:
    return f"{nbytes / GiB:.2f} GiB" if nbytes >= GiB / 10 else f"{nbytes / 2**20:.1f} MiB"


def check_out(out: Path) -> None:
    """``--out`` must be (or become) a writable folder whose outputs are not folders."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    ancestor = out
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise ValueError(f"--out {out}: {ancestor} is not a folder")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ValueError(f"--out {out}: cannot write in {ancestor}")
    for name in OUTPUTS:
        if (out / name).exists() and not (out / name).is_file():
            raise ValueError(f"--out {out}: {out / name} exists and is not a file")


def _check_options(args) -> None:
    for name, low, strict in (("q", 0.0, False), ("p", 0.0, True), ("s", 0.0, False)):
        v = getattr(args, name)
        if not math.isfinite(v) or v < low or (strict and v == low):
            raise ValueError(f"--{name} must be a finite number {'>' if strict else '>='} {low:g}, "
                             f"got {v}")
    if args.dt is not None:
        check_dt(args.dt, "--dt")


# --- preview ---------------------------------------------------------------------------------


def plot_preview(t, y, reference, path, *, title: str) -> str:
    """The first few responses (solid) and references (dashed); returns what was drawn.

    ``p == 2``: the xy paths (:func:`lqtjax.plotting.plot_xy_paths`); any other ``p``: each axis
    (the first ``PREVIEW_AXES``) against time, one panel per axis.
    """
    from lqtjax import plotting

    p = np.shape(y)[-1]
    y = np.asarray(y).reshape(-1, *np.shape(y)[-2:])[:PREVIEW_REFERENCES]
    ref = np.asarray(reference).reshape(-1, *np.shape(reference)[-2:])[:PREVIEW_REFERENCES]
    if p == 2:
        plotting.plot_xy_paths(y, references=ref, path=path, title=title)
        return "xy paths"
    rows = min(p, PREVIEW_AXES)
    fig, axes = plotting.figure(nrows=rows, figsize=(6.5, 1.0 + 1.4 * rows))
    t = np.asarray(t)
    for i, ax in enumerate(axes):
        for b in range(y.shape[0]):
            ax.plot(t, y[b, :, i], "-", lw=1.3, color=f"C{b}")
            ax.plot(t, ref[b, :, i], "--", lw=0.8, color=f"C{b}", alpha=0.7)
        ax.set_ylabel(f"axis {i}")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(title)
    plotting.save(fig, path)
    return f"each axis against time ({rows} of {p} axes)"


# --- generate --------------------------------------------------------------------------------


def _generate(args) -> int:
    # everything that can be checked is checked before solving, and nothing is written before
    # the solve and the summary have succeeded
    _check_options(args)
    out = Path(args.out)
    check_out(out)

    import jax

    if args.x64:
        jax.config.update("jax_enable_x64", True)
    import lqtjax as lqt

    if args.input is None:
        dt = args.dt if args.dt is not None else DEFAULT_DT
        reference, x0 = np.asarray(builtin_references(dt), np.float64), None
        source = "built-in §5 batch (lines + circular arcs, unit speed)"
    else:
        reference, file_dt, x0 = load_references(args.input)
        dt = args.dt if args.dt is not None else file_dt
        if dt is None:
            raise ValueError(f"--input {args.input}: has no 'dt': pass --dt")
        source = str(args.input)
    *batch, samples, p = reference.shape
    n_refs = math.prod(batch)
    need = solve_memory_bytes(n_refs, samples, 2 * p, p, p, 8 if args.x64 else 4, args.method)
    if need > args.max_memory:
        where = f"--input {args.input}" if args.input is not None else "--dt"
        raise ValueError(
            f"{where}: solving {n_refs} reference(s) of {samples} samples x {p} axes needs about "
            f"{_size(need)}, more than --max-memory {_size(args.max_memory)}: split the batch "
            "into smaller files, use fewer samples (a larger dt), or raise --max-memory")

    system = lqt.systems.double_integrator(p)
    weights = lqt.Weights(Q=args.q, P=args.p, S=args.s)
    if x0 is None:
        x0 = lqt.rest_state(system, reference[..., 0, :])  # at rest on r_0
    start = time.perf_counter()
    sol = lqt.solve(system, weights, reference, dt, x0, method=args.method, horizon=args.horizon)
    jax.block_until_ready(sol)
    elapsed = time.perf_counter() - start
    t, x, u, y, cost = (np.asarray(a) for a in (sol.t, sol.x, sol.u, sol.y, sol.cost))
    err = np.linalg.norm(y - reference.astype(y.dtype), axis=-1)
    title = f"LQT (solid) and references (dashed), q={args.q:g}"
    with AtomicFiles(out) as files:
        with open(files.stage("trajectories.npz"), "wb") as f:
            np.savez(f, t=t, x=x, u=u, y=y, reference=reference, cost=cost, q=args.q, p=args.p,
                     s=args.s, dt=dt, method=args.method, horizon=args.horizon)
        preview = plot_preview(t, y, reference, files.stage("preview.png"), title=title)
    summary = {
        "source": source, "references": n_refs, "samples": samples, "axes": p, "dt": dt,
        "method": args.method, "horizon": args.horizon, "q": args.q, "p": args.p, "s": args.s,
        "solve_seconds_incl_compile": round(elapsed, 3),
        "max_path_error": float(err.max()), "rms_path_error": float(np.sqrt((err**2).mean())),
        "peak_control": float(np.abs(u).max()),
        "trajectories": str(out / "trajectories.npz"), "preview": str(out / "preview.png"),
        "preview_shows": preview,
    }
    print(json.dumps(summary, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    from lqtjax import __version__

    parser = argparse.ArgumentParser(prog="lqtjax", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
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
    gen.add_argument("--horizon", choices=("finite", "infinite", "infinite_paper"),
                     default="finite")
    gen.add_argument("--x64", action="store_true", help="solve in float64")
    budget = default_memory_budget()
    gen.add_argument("--max-memory", type=parse_size, default=budget, metavar="SIZE",
                     help="refuse a solve estimated to need more memory than this, e.g. 8G or "
                          f"'none' (default: a quarter of physical memory, {_size(budget)})")
    gen.set_defaults(func=_generate)
    from lqtjax import paper  # reproduce: the studies ship in the package (lqtjax/paper/)
    from lqtjax.tuning import command as tune_command

    paper.add_parser(sub)
    tune_command.add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Console entry point ``lqtjax``: 0 on success, 2 on an error (one line on stderr).

    ``generate`` exits 130 on SIGINT and 143 on SIGTERM, with one line on stderr, at once and
    without its temporary files (:func:`lqtjax.io.exit_on_signals`); ``reproduce`` exits 130 on
    a ``KeyboardInterrupt``.
    """
    args = build_parser().parse_args(argv)
    prog = f"lqtjax {args.command}"
    guard = exit_on_signals(prog) if args.command == "generate" else contextlib.nullcontext()
    with guard:
        try:
            return args.func(args)
        except KeyboardInterrupt:
            print(f"{prog}: interrupted", file=sys.stderr)
            return EXIT_INTERRUPTED
        except (ValueError, TypeError, OSError) as err:
            print(f"{prog}: error: {err}", file=sys.stderr)
            return EXIT_ERROR


if __name__ == "__main__":
    sys.exit(main())
