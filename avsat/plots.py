"""Matplotlib figures of avsat's analyses.

Each function draws one kind of figure and returns a `control.ControlPlot`
(lines, axes, figure), like python-control's plotting functions.
"""

import numpy as np
from control import ControlPlot

from .nonlinear import Saturation

__all__ = [
    "df_curves_plot",
    "difference_maps_plot",
    "response_maps_plot",
    "saturation_onset",
]


def df_curves_plot(bounds, *, max_amplitude=None, num=400, ax=None, title=None):
    """DF of symmetric saturations against input amplitude (seed Section 3.2).

    Parameters
    ----------
    bounds : sequence of float
        Limits ``a_max = -a_min`` [m/s^2], one curve each.
    max_amplitude : float, optional
        Right end of the amplitude axis [m/s^2]; default 4 x the largest bound.
    num : int, optional
        Points per curve.
    ax : matplotlib.axes.Axes, optional
        Axes to draw on.
    title : str, optional
        Axes title.

    Returns
    -------
    control.ControlPlot

    Examples
    --------
    >>> cplt = df_curves_plot([1, 2, 5])
    >>> len(cplt.lines[0, 0])
    3
    """
    import matplotlib.pyplot as plt

    bounds = [float(b) for b in bounds]
    if not bounds or min(bounds) <= 0:
        raise ValueError("bounds must be a non-empty sequence of positive limits")
    if ax is None:
        _, ax = plt.subplots(figsize=(6.4, 4.2))
    amplitude = np.linspace(0, max_amplitude or 4 * max(bounds), num)
    lines = np.empty((1, 1), dtype=object)
    lines[0, 0] = []
    for bound in bounds:
        gain = Saturation(-bound, bound).describing_function(amplitude)
        lines[0, 0] += ax.plot(amplitude, gain,
                               label=f"a_max = -a_min = {bound:g} m/s²")
    ax.set_xlabel("input amplitude B_a  [m/s²]")
    ax.set_ylabel("describing function N(B_a)  [-]")
    ax.set_ylim(0, 1.05)
    ax.grid(True, alpha=0.3)
    legend = ax.legend(fontsize="small")
    ax.set_title(title or "DF of symmetric acceleration saturation")
    return ControlPlot(lines, np.array([[ax]]), ax.figure, legend=legend)


def _grid_edges(centres):
    """Cell edges around 1-D cell centres, for pcolormesh."""
    centres = np.asarray(centres, dtype=float)
    if centres.size == 1:
        return np.array([centres[0] - 0.5, centres[0] + 0.5])
    middle = (centres[1:] + centres[:-1]) / 2
    return np.concatenate([[2 * centres[0] - middle[0]], middle,
                           [2 * centres[-1] - middle[-1]]])


def _heatmap(ax, x, y, values, *, label, cmap, norm=None, vmin=None, vmax=None):
    """One heat map on ax with its colour bar; NaN cells are grey."""
    ax.set_facecolor("0.85")
    mesh = ax.pcolormesh(_grid_edges(x), _grid_edges(y), values, cmap=cmap,
                         norm=norm, vmin=None if norm else vmin,
                         vmax=None if norm else vmax, shading="flat",
                         rasterized=True)
    ax.figure.colorbar(mesh, ax=ax, label=label)
    return mesh


def saturation_onset(model, omega):
    """Leader amplitude R [m] at which the *linear* loop first reaches a limit.

    In the linear loop (saturations as unit gains) the input of each
    bounded saturation i is ``Y_i = y_i(j omega) R``, with ``y_i`` from the
    loop's view; its limit is reached at ``R = L_i / |y_i|`` (``L_i`` the
    nearer limit), and the onset is the smallest over the saturations. For
    the seed's loop ``y_a = (j omega)^2 T`` and ``y_v = j omega T``.

    Parameters
    ----------
    model : SaturatedLoop
        Any loop (e.g. a `CarFollowingModel`).
    omega : array_like
        Frequencies [rad/s], > 0.

    Returns
    -------
    ndarray
        R [m] per frequency (inf where no limit is finite).

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.plots import saturation_onset
    >>> from avsat.scenarios import default_model
    >>> r = saturation_onset(default_model(accel=True), [1.0])
    >>> bool(np.isclose(r[0], 5 / abs(default_model().linear_frequency_response(1.0))))
    True
    """
    from .response import _linear_phasors

    w = np.asarray(omega, dtype=float)
    view = model.view
    if view.m == 0:
        return np.full(w.shape, np.inf)
    _, y, _ = _linear_phasors(model, w.ravel())
    edges = np.array([sat.linear_amplitude for sat in view.saturation_objects])
    with np.errstate(divide="ignore"):
        onset = (edges[None, :] / np.abs(y)).min(axis=1)
    return onset.reshape(w.shape)


def response_maps_plot(responses, ratio, *, quantities=("magnitude", "phase"),
                       ylabel="R / a_bound  [-]", onset=None, titles=None,
                       share_scale=True, suptitle=None):
    """Heat maps of responses over (frequency, amplitude) (seed's sensitivity maps).

    Parameters
    ----------
    responses : list of NonlinearFrequencyResponse
        Each over the same amplitudes (rows) and frequencies (columns).
        One row of panels per response.
    ratio : array_like
        The amplitude axis to show, e.g. ``R / a_bound`` [-], one per row of
        the responses' grid.
    quantities : tuple of {'magnitude', 'phase'}
        Columns of panels: ``|F|`` [-] and ``angle F`` [deg].
    ylabel : str
        Label of the amplitude axis.
    onset : array_like, optional
        Amplitude (in `ratio` units) per frequency where the limits start to
        be reached; drawn as a red line.
    titles : list of str, optional
        One per response (default: its label).
    share_scale : bool
        Same colour scale for all panels of one quantity.
    suptitle : str, optional
        Figure title.

    Returns
    -------
    control.ControlPlot
        ``axes`` shaped (n_responses, n_quantities).
    """
    import matplotlib.pyplot as plt

    ratio = np.asarray(ratio, dtype=float)
    n_rows, n_cols = len(responses), len(quantities)
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(5.2 * n_cols, 3.9 * n_rows),
                             squeeze=False, constrained_layout=True)
    data = {q: [np.degrees(r.phase) if q == "phase" else r.magnitude
                for r in responses] for q in quantities}
    lines = np.empty((n_rows, n_cols), dtype=object)
    for j, quantity in enumerate(quantities):
        stack = np.concatenate([np.ravel(v) for v in data[quantity]])
        finite = stack[np.isfinite(stack)]
        vmin, vmax = ((finite.min(), finite.max()) if share_scale and finite.size
                      else (None, None))
        for i, resp in enumerate(responses):
            ax = axes[i, j]
            label = "|F|  [-]" if quantity == "magnitude" else "angle F  [deg]"
            cmap = "viridis" if quantity == "magnitude" else "magma"
            _heatmap(ax, resp.frequency_hz, ratio, data[quantity][i], label=label,
                     cmap=cmap, vmin=vmin, vmax=vmax)
            lines[i, j] = []
            if onset is not None:
                lines[i, j] += ax.plot(resp.frequency_hz, onset, color="red",
                                       linewidth=1.5,
                                       label="limits start to be reached "
                                             "(linear loop)")
                ax.set_ylim(ratio.min(), ratio.max())
            name = (titles[i] if titles else resp.label)
            ax.set_title(f"{name}: {'|F|' if quantity == 'magnitude' else 'angle F'}")
            ax.set_xlabel("frequency  [Hz]")
            ax.set_ylabel(ylabel)
    return _finish_maps(fig, axes, lines, onset is not None, suptitle)


def difference_maps_plot(first, second, ratio, *, onset=None, ylabel="R / a_bound  [-]",
                         labels=("lin", "IDF"), suptitle=None, phase_wrap=True):
    """Maps of ``|F|_1 - |F|_2`` and ``angle F_1 - angle F_2`` (seed's difference maps).

    The regions below and above the `onset` line (where the limits start to
    be reached) are labelled.

    Parameters
    ----------
    first, second : NonlinearFrequencyResponse
        On the same grid.
    ratio : array_like
        Amplitude axis values, one per grid row.
    onset : array_like, optional
        Onset of saturation per frequency, in `ratio` units.
    labels : (str, str)
        Subscripts of the two methods.
    phase_wrap : bool
        Wrap the phase difference into (-180, 180] deg.

    Returns
    -------
    control.ControlPlot
        ``axes`` shaped (1, 2).
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    ratio = np.asarray(ratio, dtype=float)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), squeeze=False,
                             constrained_layout=True)
    magnitude = first.magnitude - second.magnitude
    phase = np.degrees(np.angle(first.complex) - np.angle(second.complex)
                       if phase_wrap else first.phase - second.phase)
    if phase_wrap:
        phase = (phase + 180) % 360 - 180
    lines = np.empty((1, 2), dtype=object)
    x = first.frequency_hz
    for ax, values, name, unit in ((axes[0, 0], magnitude, "|F|", "[-]"),
                                   (axes[0, 1], phase, "angle F", "[deg]")):
        finite = values[np.isfinite(values)]
        span = max(abs(finite.min()), abs(finite.max()), 1e-12) if finite.size else 1
        _heatmap(ax, x, ratio, values, label=f"{name}_{labels[0]} - {name}_{labels[1]}"
                 f"  {unit}", cmap="RdBu_r", norm=TwoSlopeNorm(0, -span, span))
        lines[0, 0 if name == "|F|" else 1] = []
        if onset is not None:
            lines[0, 0 if name == "|F|" else 1] += ax.plot(
                x, onset, color="red", linewidth=1.5,
                label="limits start to be reached (linear loop)")
            ax.set_ylim(ratio.min(), ratio.max())
            ax.text(x[len(x) // 2], 0.8 * ratio.max(), "limits reached",
                    ha="center", va="center", fontsize=9,
                    bbox=dict(facecolor="white", alpha=0.7, edgecolor="none"))
        ax.set_title(f"{name}_{labels[0]} - {name}_{labels[1]}")
        ax.set_xlabel("frequency  [Hz]")
        ax.set_ylabel(ylabel)
    cplt = _finish_maps(fig, axes, lines, onset is not None, suptitle)
    if onset is not None:
        for ax in axes.flat:
            _label_below_onset(ax, x, np.asarray(onset, dtype=float),
                               "limits not\nreached")
    return cplt


def _label_below_onset(ax, x, onset, text):
    """Put `text` in a box wholly below the onset line, clear of it.

    The box is tried at the bottom of the axes at each frequency of `x`, left
    aligned, then with a smaller font; the first place where the line stays
    above the box over the box's whole width is kept. Where no place is
    found (the onset hugs the axis), the label goes below the axes, next to
    the frequency axis, rather than over the line.
    """
    low, high = ax.get_ylim()
    margin = 0.02 * (high - low)
    finite = np.isfinite(onset)
    line_x, line_y = x[finite], onset[finite]
    ax.figure.canvas.draw()  # the layout sets the axes' size, hence the box's
    renderer = ax.figure.canvas.get_renderer()
    to_data = ax.transData.inverted()
    for fontsize in (9, 8, 7):
        for start in x:
            label = ax.text(start, low + margin, text, ha="left", va="bottom",
                            fontsize=fontsize,
                            bbox=dict(facecolor="white", alpha=0.7, edgecolor="none"))
            # the box's padding: matplotlib's default, 0.3 x the font size [pt]
            pad = 0.3 * fontsize * ax.figure.dpi / 72
            (x0, y0), (x1, y1) = to_data.transform(
                label.get_window_extent(renderer).padded(pad).get_points())
            inside = (line_x >= x0) & (line_x <= x1)
            over = np.concatenate([np.interp([x0, x1], line_x, line_y),
                                   line_y[inside]])
            if (x1 <= ax.get_xlim()[1] and y0 >= low
                    and np.all(over > y1 + margin)):
                return label
            label.remove()
    return ax.text(0.0, -0.16, text.replace("\n", " ") + " below the red line",
                   transform=ax.transAxes, ha="left", va="top", fontsize=8)


def _finish_maps(fig, axes, lines, onset_drawn, suptitle):
    """The `ControlPlot` of a grid of maps, the onset line's legend below them
    (on them it would hide cells)."""
    legend = None
    if onset_drawn:
        legend = fig.legend(handles=lines[0, 0], loc="outside lower center",
                            fontsize="small")
    if suptitle:
        fig.suptitle(suptitle)
    return ControlPlot(lines, axes, fig, legend=legend)
