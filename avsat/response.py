"""Amplitude-dependent frequency responses and their plots.

A `NonlinearFrequencyResponse` holds ``F = p / p_lead`` on a grid of
leader amplitudes R [m] and frequencies omega [rad/s], whichever method made
it (``'linear'``, ``'idf'``, ``'df_approx'``, ``'simulation'``, ...).
Arrays are shaped ``(n_amplitude, n_omega)``, squeezed to ``(n_omega,)``
when the amplitude is a scalar.
"""

import numpy as np
from control import ControlPlot

__all__ = ["NonlinearFrequencyResponse", "response_plot"]


def _nan_unwrap(phase):
    """Unwrap along the last axis, stepping over NaN entries."""
    phase = np.array(phase, dtype=float, copy=True)
    rows = phase.reshape(-1, phase.shape[-1]) if phase.ndim else phase.reshape(1, 1)
    for row in rows:
        finite = np.isfinite(row)
        if finite.any():
            row[finite] = np.unwrap(row[finite])
    return phase


class NonlinearFrequencyResponse:
    """Frequency response ``F(j omega; R)`` of a saturated car-following loop.

    Parameters
    ----------
    omega : array_like
        Frequencies [rad/s], 1-D.
    amplitude : float or array_like
        Leader amplitudes R [m], scalar or 1-D.
    response : array_like of complex
        F, shaped ``(n_amplitude, n_omega)`` (or ``(n_omega,)`` for a scalar
        amplitude). NaN marks a point without a value.
    method : str
        What produced it, e.g. ``'idf'`` or ``'simulation'``.
    candidates : nested list, optional
        Per point, the list of candidate solutions (same leading shape).
    multivalued : array_like of bool, optional
        Points with more than one stable solution.
    converged : array_like of bool, optional
        For simulations: points that reached a periodic steady state.
    model : CarFollowingModel, optional
        The model analysed.
    label : str, optional
        Legend label; defaults to `method`.
    **extra
        Further per-point arrays (e.g. ``thd``, ``periods``), stored as
        attributes and listed in `extra`.

    Attributes
    ----------
    complex : ndarray of complex
        F.
    magnitude : ndarray
        ``|F|``.
    phase : ndarray
        ``angle F`` [rad], unwrapped along omega.
    """

    def __init__(self, omega, amplitude, response, *, method, candidates=None,
                 multivalued=None, converged=None, model=None, label=None,
                 **extra):
        self.omega = np.atleast_1d(np.asarray(omega, dtype=float))
        if self.omega.ndim != 1:
            raise ValueError("omega must be 1-D")
        self.amplitude = np.asarray(amplitude, dtype=float)
        if self.amplitude.ndim > 1:
            raise ValueError("amplitude must be a scalar or 1-D")
        shape = ((self.omega.size,) if self.amplitude.ndim == 0
                 else (self.amplitude.size, self.omega.size))
        self.complex = np.asarray(response, dtype=complex).reshape(shape)
        self.magnitude = np.abs(self.complex)
        self.phase = _nan_unwrap(np.angle(self.complex))
        self.phase[~np.isfinite(self.complex)] = np.nan
        self.method = str(method)
        self.label = label or self.method
        self.candidates = candidates
        self.multivalued = (np.zeros(shape, dtype=bool) if multivalued is None
                            else np.asarray(multivalued, dtype=bool).reshape(shape))
        self.converged = (None if converged is None
                          else np.asarray(converged, dtype=bool).reshape(shape))
        self.model = model
        self.extra = tuple(sorted(extra))
        for key, value in extra.items():
            setattr(self, key, value)

    @property
    def frequency_hz(self):
        """Frequencies [Hz]."""
        return self.omega / (2 * np.pi)

    @property
    def shape(self):
        """Shape of the per-point arrays."""
        return self.complex.shape

    def __repr__(self):
        amp = (f"R={float(self.amplitude):g}" if self.amplitude.ndim == 0
               else f"{self.amplitude.size} amplitudes")
        return (f"<NonlinearFrequencyResponse method={self.method!r}, "
                f"{self.omega.size} frequencies, {amp}>")

    def plot(self, *others, **kwargs):
        """Plot magnitude and phase against frequency; see `response_plot`.

        Further responses given in `others` are overlaid.
        """
        return response_plot([self, *others], **kwargs)


_STYLES = {
    "linear": dict(color="tab:orange", linestyle="--"),
    "idf": dict(color="tab:blue", linestyle="-"),
    "didf": dict(color="tab:purple", linestyle="-."),
    "df_approx": dict(color="tab:green", linestyle=":"),
    "simulation": dict(color="tab:red", linestyle="none", marker="o",
                       markersize=4, markerfacecolor="none"),
    "orbit": dict(color="black", linestyle="none", marker="x", markersize=4),
}


def response_plot(responses, *, hz=True, amplitude_index=None, axes=None,
                  title=None, threshold=True):
    """Bode-style magnitude and phase plot of one or more responses.

    Parameters
    ----------
    responses : NonlinearFrequencyResponse or list of them
        Overlaid on the same axes; each gets the style of its method.
    hz : bool, optional
        Frequency axis in Hz (default) or rad/s.
    amplitude_index : int, optional
        For responses over several amplitudes, the row to draw; default all.
    axes : array of 2 matplotlib Axes, optional
        Magnitude and phase axes to draw on; new ones by default.
    title : str, optional
        Figure title.
    threshold : bool, optional
        Draw the string-stability threshold ``|F| = 1``.

    Returns
    -------
    control.ControlPlot
        With ``lines`` shaped (2, 1) (lists of Line2D) and ``axes`` (2, 1).

    Notes
    -----
    Points of a simulation that did not converge are drawn as grey crosses
    along the bottom of the magnitude axis and the top of the phase axis,
    never as values.

    Examples
    --------
    >>> from avsat import CarFollowingModel
    >>> m = CarFollowingModel(1, 2, 1)
    >>> w = np.linspace(0.1, 3, 50)
    >>> r = NonlinearFrequencyResponse(w, 1.0, m.linear_frequency_response(w),
    ...                                method='linear')
    >>> cplt = r.plot()
    >>> cplt.axes.shape
    (2, 1)
    """
    import matplotlib.pyplot as plt
    from matplotlib.transforms import blended_transform_factory

    if isinstance(responses, NonlinearFrequencyResponse):
        responses = [responses]
    if axes is None:
        fig, axes = plt.subplots(2, 1, sharex=True, figsize=(6.4, 5.6))
    axes = np.asarray(axes).reshape(2)
    fig = axes[0].figure
    lines = np.empty((2, 1), dtype=object)
    lines[0, 0], lines[1, 0] = [], []
    for resp in responses:
        x = resp.frequency_hz if hz else resp.omega
        mags = np.atleast_2d(resp.magnitude)
        phases = np.atleast_2d(np.degrees(resp.phase))
        rows = range(mags.shape[0]) if amplitude_index is None else [amplitude_index]
        style = dict(_STYLES.get(resp.method, {}))
        for count, i in enumerate(rows):
            label = resp.label if count == 0 else None
            if len(rows) > 1 and resp.amplitude.ndim:
                label = f"{resp.label}, R={resp.amplitude[i]:g} m"
            lines[0, 0] += axes[0].plot(x, mags[i], label=label, **style)
            lines[1, 0] += axes[1].plot(x, phases[i], **style)
            if resp.converged is not None:
                bad = ~np.atleast_2d(resp.converged)[i]
                if bad.any():
                    for ax, y in ((axes[0], 0.03), (axes[1], 0.97)):
                        tr = blended_transform_factory(ax.transData, ax.transAxes)
                        lines[0 if ax is axes[0] else 1, 0] += ax.plot(
                            x[bad], np.full(bad.sum(), y), transform=tr,
                            linestyle="none", marker="x", color="0.4",
                            label=("not converged" if ax is axes[0] and count == 0
                                   else None))
    if threshold:
        axes[0].axhline(1.0, color="0.6", linewidth=0.8, zorder=0)
    axes[0].set_ylabel("|F| = |p / p_lead|  [-]")
    axes[1].set_ylabel("angle F  [deg]")
    axes[1].set_xlabel("frequency  [Hz]" if hz else "frequency  [rad/s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    legend = axes[0].legend(fontsize="small")
    if title:
        fig.suptitle(title)
    return ControlPlot(lines, axes.reshape(2, 1), fig, legend=legend)
