"""Execute the notebooks and record what produced their stored outputs.

The notebooks in ``notebooks/`` are committed *executed*, in full mode
(``AVSAT_QUICK`` unset), with their figures inline as PNG, so that a reader
who opens one on GitHub or on the documentation site sees its results. One
command regenerates every stored output, from the repository's root::

    python -m avsat.notebooks --execute            # all of notebooks/*.ipynb
    python -m avsat.notebooks --execute notebooks/04_string_stability.ipynb
    python -m avsat.notebooks --check              # stale or missing outputs?

Executing a notebook records, in each code cell's metadata, the SHA-256 of
the source that produced the cell's outputs (``cell.metadata["avsat"]
["source_sha256"]``), and in the notebook's metadata the mode it ran in
(``metadata["avsat"]["mode"]``). `notebook_problems` compares them: a cell
edited after the notebook was executed (in Jupyter too, which keeps the old
hash) makes the check, and ``tests/test_notebooks.py``, fail until the
notebooks are executed again by this command.

Decisions:

- The kernel imports the avsat that runs this command (its source folder is
  put first on the kernel's ``PYTHONPATH``), whatever the notebook's folder
  holds, so the outputs belong to the code under test.
- Figures are stored as PNG: the kernel runs matplotlib's inline backend even
  where ``MPLBACKEND`` names another one for scripts.
- No timing or kernel-session metadata is written, so that executing an
  unchanged notebook twice changes only what the computation changes.
- The hash covers the source only: outputs, not the library's version, are
  what the reader sees, and the library's tests guard the numbers.

nbclient and nbformat (in the ``[test]`` and ``[notebooks]`` extras) are
imported only when a notebook is read or run.
"""

import argparse
import hashlib
import os
import sys
from pathlib import Path

__all__ = [
    "MODES",
    "default_notebooks",
    "execute_notebook",
    "main",
    "notebook_problems",
    "source_hash",
]

#: The execution modes and the value of ``AVSAT_QUICK`` each one sets.
MODES = {"full": None, "quick": "1"}

_METADATA_KEY = "avsat"
_INLINE_BACKEND = "module://matplotlib_inline.backend_inline"


def source_hash(source):
    """SHA-256 (hex) of a code cell's source, as recorded after execution.

    Parameters
    ----------
    source : str or list of str
        The cell's source; a list of lines (nbformat's on-disk form) is
        joined first, so both forms of one source hash alike.

    Returns
    -------
    str
        64 hexadecimal digits.

    Examples
    --------
    >>> from avsat.notebooks import source_hash
    >>> source_hash("x = 1\\nprint(x)") == source_hash(["x = 1\\n", "print(x)"])
    True
    >>> len(source_hash(""))
    64
    """
    if not isinstance(source, str):
        source = "".join(source)
    return hashlib.sha256(source.encode("utf-8")).hexdigest()


def default_notebooks(folder=None):
    """The notebooks ``folder/*.ipynb``, sorted by name.

    Parameters
    ----------
    folder : path-like, optional
        Default: ``notebooks/`` beside the avsat package's folder (the
        repository's, for a source checkout or an editable install), or
        ``./notebooks`` when there is none.

    Returns
    -------
    list of pathlib.Path

    Examples
    --------
    >>> from avsat.notebooks import default_notebooks
    >>> [p.name for p in default_notebooks()][:1]
    ['01_describing_functions.ipynb']
    """
    if folder is None:
        folder = Path(__file__).resolve().parent.parent / "notebooks"
        if not folder.is_dir():
            folder = Path.cwd() / "notebooks"
    return sorted(Path(folder).glob("*.ipynb"))


def _kernel_environment(mode):
    """Environment of the kernel process: this avsat, this Python, PNG figures."""
    env = dict(os.environ)
    source_root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = os.pathsep.join(
        [source_root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    # the 'python3' kernel spec runs `python` from PATH: make it this one
    env["PATH"] = str(Path(sys.executable).parent) + os.pathsep + env.get("PATH", "")
    env["MPLBACKEND"] = _INLINE_BACKEND
    env.pop("AVSAT_QUICK", None)
    if MODES[mode] is not None:
        env["AVSAT_QUICK"] = MODES[mode]
    return env


def execute_notebook(path, *, mode="full", timeout=3600, write=True):
    """Execute one notebook top to bottom and record its cells' source hashes.

    Parameters
    ----------
    path : path-like
        The ``.ipynb`` file; its folder is the kernel's working directory.
    mode : {'full', 'quick'}
        ``'full'`` unsets ``AVSAT_QUICK`` (the committed outputs), ``'quick'``
        sets it to 1 (the test suite's coarse grids).
    timeout : float
        Seconds allowed for one cell [s].
    write : bool
        Write the executed notebook back to `path`.

    Returns
    -------
    nbformat.NotebookNode
        The executed notebook.

    Raises
    ------
    nbclient.exceptions.CellExecutionError
        When a cell raises; nothing is written then.
    ValueError
        For an unknown `mode`.
    """
    import nbclient
    import nbformat

    if mode not in MODES:
        raise ValueError(f"mode must be one of {sorted(MODES)}, got {mode!r}")
    path = Path(path)
    notebook = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(
        notebook, timeout=timeout, kernel_name="python3", record_timing=False,
        resources={"metadata": {"path": str(path.parent.resolve())}})
    client.execute(env=_kernel_environment(mode))
    for cell in notebook.cells:
        if cell.cell_type == "code":
            cell.metadata.pop("execution", None)
            cell.metadata[_METADATA_KEY] = {"source_sha256": source_hash(cell.source)}
    notebook.metadata[_METADATA_KEY] = {"mode": mode}
    if write:
        nbformat.write(notebook, path)
    return notebook


def notebook_problems(notebook, *, mode="full"):
    """What is wrong with a notebook's stored outputs, as sentences.

    Parameters
    ----------
    notebook : path-like or nbformat.NotebookNode
    mode : {'full', 'quick'}
        The mode its outputs must have been made in.

    Returns
    -------
    list of str
        Empty when every code cell's recorded hash matches its source, the
        cells ran in order with no error, the notebook was executed in `mode`,
        and it stores at least one PNG image.

    Examples
    --------
    >>> import nbformat
    >>> from avsat.notebooks import notebook_problems
    >>> nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("1 + 1")])
    >>> notebook_problems(nb)  # doctest: +NORMALIZE_WHITESPACE
    ['executed in mode None, not full',
     'code cell 1 was never executed by avsat.notebooks',
     'code cell 1 was not run in order (execution count None, expected 1)',
     'no PNG image is stored']
    """
    import nbformat

    if not isinstance(notebook, nbformat.NotebookNode):
        notebook = nbformat.read(Path(notebook), as_version=4)
    problems = []
    recorded_mode = notebook.metadata.get(_METADATA_KEY, {}).get("mode")
    if recorded_mode != mode:
        problems.append(f"executed in mode {recorded_mode}, not {mode}")
    code_cells = [c for c in notebook.cells if c.cell_type == "code"]
    images = 0
    for number, cell in enumerate(code_cells, start=1):
        recorded = cell.metadata.get(_METADATA_KEY, {}).get("source_sha256")
        if recorded is None:
            problems.append(f"code cell {number} was never executed by avsat.notebooks")
        elif recorded != source_hash(cell.source):
            problems.append(f"code cell {number} changed after its outputs were made")
        if cell.get("execution_count") != number:
            problems.append(f"code cell {number} was not run in order (execution "
                            f"count {cell.get('execution_count')}, expected {number})")
        for output in cell.get("outputs", []):
            if output.output_type == "error":
                problems.append(f"code cell {number} stores an error")
            images += "image/png" in output.get("data", {})
    if not images:
        problems.append("no PNG image is stored")
    return problems


def main(argv=None):
    """Command line: ``python -m avsat.notebooks --execute|--check [PATH ...]``.

    Parameters
    ----------
    argv : list of str, optional
        Arguments; default ``sys.argv[1:]``.

    Returns
    -------
    int
        Exit status: 0, or 1 when ``--check`` finds a problem.
    """
    parser = argparse.ArgumentParser(
        prog="python -m avsat.notebooks",
        description="Execute the notebooks and store their outputs, or check them.")
    action = parser.add_mutually_exclusive_group(required=True)
    action.add_argument("--execute", action="store_true",
                        help="execute and write back, with each cell's source hash")
    action.add_argument("--check", action="store_true",
                        help="report stale, unexecuted or image-less notebooks")
    parser.add_argument("paths", nargs="*", type=Path,
                        help="notebooks (default: every notebooks/*.ipynb)")
    parser.add_argument("--quick", action="store_true",
                        help="AVSAT_QUICK=1 (coarse grids; not for committing)")
    args = parser.parse_args(argv)
    paths = args.paths or default_notebooks()
    mode = "quick" if args.quick else "full"
    status = 0
    for path in paths:
        if args.execute:
            print(f"executing {path} ({mode})", file=sys.stderr, flush=True)
            execute_notebook(path, mode=mode)
        else:
            for problem in notebook_problems(path, mode=mode):
                print(f"{path}: {problem}")
                status = 1
    return status


if __name__ == "__main__":
    sys.exit(main())
