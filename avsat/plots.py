"""Matplotlib figures of avsat's analyses.

Each function draws one kind of figure and returns a `control.ControlPlot`
(lines, axes, figure), like python-control's plotting functions.
"""

import numpy as np
from control import ControlPlot

from .nonlinear import Saturation

__all__ = ["df_curves_plot"]


def df_curves_plot(bounds, *, max_amplitude=None, num=400, ax=None, title=None):
    """DF of symmetric saturations against input amplitude (seed Fig. DF curves).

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
