"""Every notebook in notebooks/ runs top to bottom (in quick mode), and its
committed outputs are those of its current code (full mode, with figures)."""

import os
import sys
from pathlib import Path

# In the [test] extra: a missing one must fail the run, not skip it.
import nbclient
import nbformat
import pytest

from avsat.notebooks import execute_notebook, notebook_problems, source_hash

NOTEBOOKS = sorted((Path(__file__).parent.parent / "notebooks").glob("*.ipynb"))


@pytest.fixture(autouse=True)
def _kernel_environment(monkeypatch):
    # The 'python3' kernel spec runs `python` from PATH: make it this
    # interpreter, so the kernel sees the avsat under test.
    bindir = str(Path(sys.executable).parent)
    monkeypatch.setenv("PATH", bindir + os.pathsep + os.environ.get("PATH", ""))
    monkeypatch.setenv("AVSAT_QUICK", "1")
    monkeypatch.setenv("MPLBACKEND", "Agg")


def test_there_are_notebooks():
    assert NOTEBOOKS


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_notebook_runs(path):
    notebook = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(notebook, timeout=900, kernel_name="python3",
                                     resources={"metadata": {"path": str(path.parent)}})
    client.execute()
    errors = [out for cell in notebook.cells if cell.cell_type == "code"
              for out in cell.get("outputs", []) if out.output_type == "error"]
    assert not errors


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.name for p in NOTEBOOKS])
def test_committed_outputs_match_the_code(path):
    # After editing a notebook, regenerate its outputs from the repository's
    # root: python -m avsat.notebooks --execute notebooks/NAME.ipynb
    assert notebook_problems(path, mode="full") == []


def _executed_notebook():
    cells = [nbformat.v4.new_code_cell(source) for source in (
        "import matplotlib.pyplot as plt",
        "plt.plot([0, 1], [1, 0]);",
    )]
    return nbformat.v4.new_notebook(cells=cells)


def test_a_changed_cell_or_a_missing_image_is_found(tmp_path):
    path = tmp_path / "tiny.ipynb"
    nbformat.write(_executed_notebook(), path)
    executed = execute_notebook(path, mode="quick")
    assert notebook_problems(path, mode="quick") == []
    assert notebook_problems(path, mode="full") == ["executed in mode quick, not full"]
    recorded = executed.cells[1].metadata["avsat"]["source_sha256"]
    assert recorded == source_hash(executed.cells[1].source)
    executed.cells[1].source += "  # edited"
    assert notebook_problems(executed, mode="quick") == [
        "code cell 2 changed after its outputs were made"]
    executed.cells[1].outputs = []
    executed.cells[1].source = executed.cells[1].source.removesuffix("  # edited")
    assert notebook_problems(executed, mode="quick") == ["no PNG image is stored"]
