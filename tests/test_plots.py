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


def test_saturation_onset_is_where_the_linear_loop_reaches_a_limit():
    from avsat.plots import saturation_onset
    from avsat.scenarios import default_model

    model = default_model(accel=True, velocity=True)
    w = 2 * np.pi * np.linspace(0.05, 0.5, 10)
    onset = saturation_onset(model, w)
    gain = np.abs(model.linear_frequency_response(w))
    accel, speed = w**2 * gain * onset, w * gain * onset
    # at the onset one of the two linear amplitudes sits exactly on its bound
    hit = np.isclose(accel, 5.0, rtol=1e-12, atol=0) | np.isclose(speed, 10.0,
                                                                   rtol=1e-12, atol=0)
    assert hit.all()
    assert np.all(accel <= 5.0 * (1 + 1e-12)) and np.all(speed <= 10.0 * (1 + 1e-12))
    assert np.all(np.isinf(saturation_onset(default_model(), w)))


def test_response_and_difference_maps():
    from avsat import frequency_response
    from avsat.plots import difference_maps_plot, response_maps_plot
    from avsat.scenarios import default_model

    model = default_model(accel=True, velocity=True)
    w = 2 * np.pi * np.linspace(0.1, 0.5, 6)
    ratio = np.linspace(0, 8, 5)
    linear = frequency_response(model, w, 5 * ratio, method="linear")
    idf = frequency_response(model, w, 5 * ratio)
    cplt = response_maps_plot([linear, idf], ratio, onset=np.ones(6))
    assert cplt.axes.shape == (2, 2)
    cplt = difference_maps_plot(linear, idf, ratio, onset=np.ones(6))
    assert cplt.axes.shape == (1, 2)
    mesh = cplt.axes[0, 0].collections[0]
    np.testing.assert_allclose(mesh.get_array().reshape(5, 6),
                               linear.magnitude - idf.magnitude, rtol=0, atol=1e-15)


def test_map_legends_name_the_onset_line_off_the_cells():
    from avsat import frequency_response
    from avsat.plots import difference_maps_plot, response_maps_plot
    from avsat.scenarios import default_model

    model = default_model(accel=True, velocity=True)
    w = 2 * np.pi * np.linspace(0.1, 0.5, 4)
    ratio = np.linspace(0, 8, 3)
    linear = frequency_response(model, w, 5 * ratio, method="linear")
    idf = frequency_response(model, w, 5 * ratio)
    for cplt in (response_maps_plot([linear, idf], ratio, onset=np.ones(4)),
                 difference_maps_plot(linear, idf, ratio, onset=np.ones(4))):
        # a figure legend, not one drawn over an axes' cells
        assert all(ax.get_legend() is None for ax in cplt.axes.flat)
        (legend,) = cplt.figure.legends
        assert [t.get_text() for t in legend.get_texts()] == [
            "limits start to be reached (linear loop)"]


@pytest.mark.parametrize("onset", [
    np.linspace(3.1, 0.2, 21) ** 2 / 3.1,   # steep, like the seed's map
    np.full(21, 6.0),                       # a wide unsaturated region
    np.full(21, 0.3),                       # hugging the axis: no room
], ids=["steep", "wide", "no room"])
def test_limits_not_reached_label_stays_clear_of_the_onset_line(onset):
    from avsat import NonlinearFrequencyResponse
    from avsat.plots import difference_maps_plot

    w = 2 * np.pi * np.linspace(0.1, 0.5, 21)
    ratio = np.linspace(0, 8, 9)
    ones = np.ones((9, 21), dtype=complex)
    first = NonlinearFrequencyResponse(w, 5 * ratio, ones, method="linear")
    second = NonlinearFrequencyResponse(w, 5 * ratio, 0.9 * ones, method="idf")
    cplt = difference_maps_plot(first, second, ratio, onset=onset)
    cplt.figure.canvas.draw()
    renderer = cplt.figure.canvas.get_renderer()
    for ax in cplt.axes.flat:
        (label,) = [t for t in ax.texts if t.get_text().startswith("limits not")]
        patch = label.get_bbox_patch()
        box = (patch or label).get_window_extent(renderer)
        (x0, y0), (x1, y1) = ax.transData.inverted().transform(box.get_points())
        if label.get_transform() == ax.transData:
            # inside the map: the line runs above the whole box
            x = w / (2 * np.pi)
            inside = (x >= x0) & (x <= x1)
            over = np.concatenate([np.interp([x0, x1], x, onset), onset[inside]])
            assert np.all(over > y1) and y0 >= 0
        else:
            # no room below the line: the label sits under the axes
            assert y1 < ax.get_ylim()[0] and "below the red line" in label.get_text()
