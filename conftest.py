"""Shared pytest set-up: a non-interactive matplotlib backend, figures closed.

Doctests get no names from here: every docstring example imports what it
uses, so that it runs as written when pasted into Python.
"""

import matplotlib
import pytest

matplotlib.use("Agg")


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")
