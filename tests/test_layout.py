"""The layout stays the architecture: layers point down, no import circles, no stray modules.

The import graph is read from the source (every ``import``, also inside functions), so a lazy
import counts as an edge too.
"""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "lqtjax"

# layer of each subpackage; a module may import its own subpackage and lower layers only
LAYERS = {
    "core": 0,
    "plants": 1, "paths": 1, "constrained": 1,
    "mjx": 2, "laws": 2, "files": 2, "batch": 2,
    "tuning": 3, "paper": 3,
    "cli": 4,
}
FACADE = "lqtjax"  # lqtjax/__init__.py: re-exports only; layer >= 3 modules may import it


def _modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        parts = path.relative_to(PKG.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The lqtjax modules that ``name`` imports (resolved to modules, not names in them)."""
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = name.split(".") if is_pkg else name.split(".")[:-1]
                pkg = pkg[: len(pkg) - node.level + 1]
                base = ".".join(pkg + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                       for a in node.names]
        else:
            continue
        out |= {t for t in targets if t.split(".")[0] == "lqtjax" and t != name}
    return out


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.get(parts[1]) if len(parts) > 1 else None


def test_top_level_holds_only_the_subpackages():
    top = sorted(p.name for p in PKG.iterdir() if p.name != "__pycache__")
    assert top == sorted([*LAYERS, "__init__.py"]), top


def test_every_module_belongs_to_a_layer():
    assert all(_layer(m) is not None for m in MODULES if m != FACADE)


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != FACADE))
def test_imports_point_down(module):
    own = _layer(module)
    for target in sorted(GRAPH[module]):
        if target == FACADE:
            assert own >= LAYERS["tuning"], f"{module} imports the facade lqtjax"
            continue
        assert _layer(target) <= own, (
            f"{module} (layer {own}) imports {target} (layer {_layer(target)}): layers point down")


def test_no_import_circles():
    """No cycle among the modules (Tarjan's strongly connected components)."""
    index, low, stack, on, cycles = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH.get(v, ()):
            if w not in MODULES:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert cycles == []


def test_facade_imports_nothing_above_layer_2_eagerly():
    """``import lqtjax`` loads the core and the layers up to files/laws, never MJX, CLI or
    tuning (those are lazy attributes)."""
    tree = ast.parse((PKG / "__init__.py").read_text())
    eager = set()
    for node in tree.body:  # module level only: __getattr__'s imports are lazy
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("lqtjax"):
            eager |= {node.module} | {f"{node.module}.{a.name}" for a in node.names}
    eager = {m for m in eager if m in MODULES}
    assert not {m for m in eager if m.startswith(("lqtjax.mjx", "lqtjax.cli", "lqtjax.tuning"))}


def test_the_graph_is_read():
    """The reader sees the edges it must (a reader that finds none would pass everything)."""
    assert "lqtjax.core.riccati" in GRAPH["lqtjax.core.solve"]
    assert "lqtjax.core.fused" in GRAPH["lqtjax.core.solve"]  # a lazy import counts
    assert "lqtjax.mjx.plants" in GRAPH["lqtjax.mjx.control"]


def test_no_module_is_much_over_400_lines():
    long = {m: n for m, p in MODULES.items() if (n := len(p.read_text().splitlines())) > 500}
    assert long == {}


def test_old_module_paths_still_import(recwarn):
    import lqtjax

    for old, new in lqtjax._MOVED.items():
        if new.startswith(("lqtjax.mjx", "lqtjax.cli.tune")):
            continue  # need mujoco / optax: covered by tests/mjx
        import importlib

        assert importlib.import_module(old) is importlib.import_module(new)
    assert callable(lqtjax.solve) and callable(lqtjax.zoh)  # no alias shadows a function
