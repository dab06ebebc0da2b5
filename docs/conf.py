"""Sphinx configuration of avsat's documentation site.

Build (from the repository's root, after ``pip install -e ".[docs]"``)::

    python -m sphinx -W --keep-going -b html docs docs/_build/html

Decisions:

- Nothing is fetched at build time: no intersphinx, the notebooks are
  rendered with their stored outputs (myst-nb with execution off; they are
  executed by ``python -m avsat.notebooks --execute``), and MathJax is served
  from the site itself (copied from the ``jupyter-server-mathjax`` package of
  the ``[docs]`` extra), so the pages typeset their equations offline too.
- The API reference is generated from the docstrings (autosummary and
  numpydoc): one page per name in ``avsat.__all__``, and one page per
  submodule with its docstring and the public names it does not share with
  the package (``docs/api.rst`` lists the submodules; a test checks that it
  lists every one).
- Docstrings are written to read well in ``help()``, where ``|F|`` is an
  absolute value. reStructuredText reads ``|F|`` as a substitution; one that
  no document defines is therefore rendered as the text ``|F|`` (the
  transform ``_AbsoluteValueBars``), never as an error. Every other
  docutils and Sphinx warning fails the build (``-W``).
- ``docs/notebooks`` is a link to ``notebooks/``: the notebooks stay where the
  README and the tests expect them.
"""

import shutil
import sys
from pathlib import Path

from docutils import nodes
from docutils.transforms import Transform

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS.parent))  # document this checkout's avsat

import avsat  # noqa: E402

project = "avsat"
author = "the avsat developers"
copyright = "2025, the avsat developers"
version = release = avsat.__version__

extensions = [
    "myst_nb",  # MyST markdown (.md) and notebooks (.ipynb)
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "**/.ipynb_checkpoints", "Thumbs.db", ".DS_Store"]
templates_path = ["_templates"]

# -- markdown and notebooks ---------------------------------------------------
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence"]
myst_heading_anchors = 3
myst_update_mathjax = False  # the MathJax 2 configuration below is the one
nb_execution_mode = "off"
nb_merge_streams = True

# -- API reference ------------------------------------------------------------
autosummary_generate = True
autosummary_ignore_module_all = False
autosummary_context = {"package_names": sorted(avsat.__all__)}
autodoc_default_options = {"show-inheritance": True}
autodoc_typehints = "none"  # numpydoc's Parameters sections say the types
numpydoc_show_class_members = False  # the class template lists the members
numpydoc_xref_param_type = False
default_role = "autolink"  # `name` links when it names a documented object

# -- HTML ---------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"avsat {release}"
html_static_path = []
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
    "secondary_sidebar_items": ["page-toc"],
}
html_show_sourcelink = False

# MathJax 2 from the jupyter-server-mathjax package, copied into the site.
_MATHJAX_DIR = "mathjax"
mathjax_path = f"{_MATHJAX_DIR}/MathJax.js?config=TeX-AMS-MML_HTMLorMML-full"
mathjax2_config = {
    "tex2jax": {"inlineMath": [["\\(", "\\)"]], "displayMath": [["\\[", "\\]"]],
                "processEscapes": True},
    "showMathMenu": False,
    # the package ships the STIX-Web fonts only (no TeX fonts)
    "HTML-CSS": {"availableFonts": [], "preferredFont": None,
                 "webFont": "STIX-Web", "imageFont": None},
}


def _copy_mathjax(app, exception):
    if exception is not None or app.builder.format != "html":
        return
    import jupyter_server_mathjax

    source = Path(jupyter_server_mathjax.__file__).parent / "static"
    shutil.copytree(source, Path(app.outdir) / "_static" / _MATHJAX_DIR,
                    dirs_exist_ok=True)


class _AbsoluteValueBars(Transform):
    """Render an undefined substitution ``|x|`` as the text ``|x|``."""

    # before docutils' Substitutions (220), after Sphinx's |version| (210)
    default_priority = 219

    def apply(self):
        defined = self.document.substitution_defs
        for reference in list(self.document.findall(nodes.substitution_reference)):
            if reference["refname"] not in defined:
                reference.replace_self(nodes.Text(f"|{reference.astext()}|"))


def setup(app):
    app.add_transform(_AbsoluteValueBars)
    app.connect("build-finished", _copy_mathjax)
