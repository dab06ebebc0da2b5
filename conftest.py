"""Shared pytest set-up: a non-interactive matplotlib backend, numpy in doctests."""

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")


@pytest.fixture(autouse=True)
def _doctest_namespace(doctest_namespace):
    import control

    doctest_namespace["np"] = np
    doctest_namespace["ct"] = control


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt

    plt.close("all")
