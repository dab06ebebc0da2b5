"""The documentation site's sources and its render check (.ci/render_check.py).

The site itself is built and opened in Chromium by ``.ci/run``; these tests
check what can go stale without the build noticing.
"""

import importlib.util
import os
import pkgutil
import re
import types
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest

import avsat

ROOT = Path(__file__).parent.parent


def _render_check():
    spec = importlib.util.spec_from_file_location(
        "render_check", ROOT / ".ci" / "render_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_api_reference_lists_every_submodule():
    listed = set(re.findall(r"^\s+(avsat(?:\.\w+)?)\s*$",
                            (ROOT / "docs" / "api.rst").read_text(), re.MULTILINE))
    modules = {f"avsat.{m.name}" for m in pkgutil.iter_modules(avsat.__path__)}
    assert listed == modules | {"avsat"}


def test_no_package_name_hides_a_submodule():
    # ``avsat.x`` must be the submodule x, for autosummary and for users alike
    hidden = [m.name for m in pkgutil.iter_modules(avsat.__path__)
              if hasattr(avsat, m.name)
              and not isinstance(getattr(avsat, m.name), types.ModuleType)]
    assert hidden == []


def test_notebook_pages_list_every_notebook():
    toctree = (ROOT / "docs" / "notebooks.md").read_text()
    for path in (ROOT / "notebooks").glob("*.ipynb"):
        assert f"notebooks/{path.stem}\n" in toctree
    assert (ROOT / "docs" / "notebooks").resolve() == (ROOT / "notebooks").resolve()


def _project_texts():
    """The project's text files, without build output and hidden folders."""
    skip = {"_build", "generated", "build", "dist", "__pycache__"}
    for folder, subfolders, files in os.walk(ROOT):
        subfolders[:] = [d for d in subfolders if not d.startswith(".")
                         and d not in skip and not d.endswith(".egg-info")]
        for name in files:
            if name.endswith((".py", ".md", ".rst", ".ipynb", ".toml", ".txt")):
                yield Path(folder) / name


# Modules whose owners reword their own references (issue 14): this set may
# only shrink, to empty.
def test_no_file_refers_to_the_outside_notes():
    needles = ("shared" + "/", "NOTES" + ".md")  # split: not to find this file
    offenders = {str(p.relative_to(ROOT)) for p in _project_texts()
                 if any(n in p.read_text(encoding="utf-8", errors="replace")
                        for n in needles)}
    assert offenders == set(), sorted(offenders)


@pytest.fixture
def render_check():
    return _render_check()


def _png(tmp_path, draw):
    fig = plt.figure(figsize=(4, 3), dpi=50)
    if draw:
        ax = fig.add_subplot()
        ax.plot(np.arange(10), np.arange(10) ** 2, color="tab:blue", linewidth=6)
        ax.set_title("a page")
    path = tmp_path / f"shot{int(draw)}.png"
    fig.savefig(path, facecolor="white")
    plt.close(fig)
    return path


def test_blank_screenshot_is_refused(tmp_path, render_check):
    assert render_check.screenshot_problems(_png(tmp_path, draw=True)) == []
    problems = render_check.screenshot_problems(_png(tmp_path, draw=False))
    assert len(problems) == 2
    assert "pixels are not white" in problems[0] and "coloured" in problems[1]


def test_dom_check_names_what_is_missing(render_check):
    dom = "<html><title>avsat</title><h1>avsat</h1><img src='a.png'></html>"
    assert render_check.dom_problems(dom, ("<h1>avsat",), 1) == []
    assert render_check.dom_problems(dom, ("Theory",), 2) == [
        "the page does not contain 'Theory'", "1 images, expected at least 2"]
