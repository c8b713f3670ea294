"""The notebooks run top to bottom on CPU (nbclient, headless), and are committed without outputs.

The kernel is this interpreter (the project's venv): a ``python3`` kernelspec pointing at
``sys.executable`` is installed into a temporary ``JUPYTER_PATH``, and the first cell executed
checks ``sys.executable``. Each notebook runs in a temporary working directory and writes its
results under ``LQTJAX_NOTEBOOK_OUT`` there.
"""

import json
import sys
import time
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
# 02 and 03 (the tuning notebooks, 2-4 min each on 2 cores) run in make test-long; the default
# suite runs 01 and checks the tuning they show in tests/tuning (gradients against finite
# differences, the optax loop) and tests/cli/test_tune_cli.py
NAMES = ["01_batch_trajectories",
         pytest.param("02_tune_computed_torque", marks=pytest.mark.long),
         pytest.param("03_tune_hydraulic", marks=pytest.mark.long)]


@pytest.fixture(scope="module")
def jupyter_path(tmp_path_factory):
    root = tmp_path_factory.mktemp("jupyter")
    spec = root / "kernels" / "python3"
    spec.mkdir(parents=True)
    argv = [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"]
    (spec / "kernel.json").write_text(json.dumps(
        {"argv": argv, "display_name": "Python 3 (lqtjax venv)", "language": "python"}))
    return root


def test_notebooks_are_committed_without_outputs():
    for name in (n if isinstance(n, str) else n.values[0] for n in NAMES):
        nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
        nbformat.validate(nb)
        assert nb.metadata["kernelspec"]["name"] == "python3"
        assert any(c.cell_type == "markdown" for c in nb.cells)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, name


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_notebook_runs(name, jupyter_path, tmp_path, monkeypatch):
    monkeypatch.setenv("JUPYTER_PATH", str(jupyter_path))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("LQTJAX_NOTEBOOK_OUT", str(tmp_path / "results"))
    # 02 and 03 read it in their first code cell: a few tuning steps on shorter references (the
    # same cells, compiles and plots; by default a user gets the full run)
    monkeypatch.setenv("LQTJAX_NOTEBOOK_QUICK", "1")
    monkeypatch.delenv("JAX_ENABLE_X64", raising=False)
    nb = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    check = f"import sys\nassert sys.executable == {sys.executable!r}, sys.executable"
    nb.cells.insert(0, nbformat.v4.new_code_cell(check))
    client = NotebookClient(nb, kernel_name="python3", timeout=600,
                            resources={"metadata": {"path": str(tmp_path)}})
    start = time.perf_counter()
    client.execute()  # raises CellExecutionError on the first failing cell
    print(f"\n{name}: {time.perf_counter() - start:.1f} s")
    written = sorted(p.name for p in (tmp_path / "results").iterdir())
    assert any(p.endswith(".png") for p in written) and any(p.endswith(".npz") for p in written)
