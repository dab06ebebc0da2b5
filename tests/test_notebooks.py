"""Every notebook in notebooks/ runs top to bottom (in quick mode)."""

import os
import sys
from pathlib import Path

# In the [test] extra: a missing one must fail the run, not skip it.
import nbclient
import nbformat
import pytest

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
