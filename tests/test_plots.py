"""Tests of avsat.plots."""

import numpy as np
import pytest

from avsat.plots import df_curves_plot


def test_df_curves_plot_draws_the_df():
    cplt = df_curves_plot([1.0, 5.0], max_amplitude=10, num=51)
    lines = cplt.lines[0, 0]
    assert len(lines) == 2
    x, y = lines[0].get_data()
    assert x[-1] == 10 and y[0] == 1.0
    np.testing.assert_allclose(y[x <= 1.0], 1.0, rtol=0, atol=0)
    assert "m/s²" in cplt.axes[0, 0].get_xlabel()


@pytest.mark.parametrize("bounds", [[], [0.0], [-1.0, 2.0]])
def test_df_curves_plot_rejects_bad_bounds(bounds):
    with pytest.raises(ValueError, match="bounds"):
        df_curves_plot(bounds)
