"""Amplitude-dependent frequency responses, string stability and plots.

A `NonlinearFrequencyResponse` holds ``F = p / p_lead`` on a grid of
leader amplitudes R [m] and frequencies omega [rad/s], whichever method made
it (``'linear'``, ``'idf'``, ``'df_approx'``, ``'simulation'``, ...).
Arrays are shaped ``(n_amplitude, n_omega)``, squeezed to ``(n_omega,)``
when the amplitude is a scalar.

`frequency_response` computes the describing-function methods and the linear one:

``'linear'``
    ``T(jw)`` with the exact delays (`SaturatedLoop.linear_frequency_response`).
    The response carries ``loop_stable`` (`avsat.linear_stability`): an
    unstable linear loop has no steady state, and `string_stability` says so.
``'idf'``
    The seed's method: all candidates of the harmonic balance
    (`avsat.oscillation_candidates`), each judged by its incremental-DF locus;
    the value at a point is its lowest-amplitude stable candidate.
``'didf'``
    The bias-aware harmonic balance (beyond the seed): the same solver and
    stability test as ``'idf'``, with each saturation's input carrying the
    bias that the DC balance of a periodic steady state gives it: the bias
    that zeroes its output's mean where integrators force that mean to
    zero (dual-input DF; derivation and stability rule in `avsat.didf`), and
    on other loops (e.g. a jerk limit behind the acceleration saturation)
    the solution of the coupled DC system in all the amplitudes
    (`avsat.dcbalance`). Candidates carry their biases (``input_biases``,
    one per saturation). Equal to ``'idf'`` where every bias is 0 (symmetric
    limits on a forced loop); closer to the exact orbits for asymmetric ones
    (the validation table is in the README, ``tests/test_didf.py`` and
    ``tests/test_dcbalance.py``).
``'df_approx'``
    This project's reading of the seed's "DF approximation" baseline
    (zhou2023data; theory page, section "DF approximation"): the saturation
    is put outside the loop, ``F = N(B_lin) T(jw)``, with ``B_lin`` the
    amplitude that enters the loop's one bounded saturation in the *linear*
    loop (``w^2 R |T|`` for the seed's acceleration, ``w R |T|`` for its
    speed). It keeps the linear phase and is undefined with more than one
    bounded saturation, as the seed says for both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from control import ControlPlot

from .balance import (
    N_SCAN,
    _check_amplitude,
    _check_omega,
    candidate_grid,
    candidates_from_fields,
    role_table,
)
from .budget import check_grid
from .parallel import map_chunks, map_columns
from .stability import MARGINAL_TOLERANCE, _loop_is_stable

if TYPE_CHECKING:
    from collections.abc import Sequence
    from concurrent.futures import Executor

    import numpy.typing as npt
    from matplotlib.axes import Axes

    from .loop import SaturatedLoop

__all__ = [
    "METHODS",
    "NonlinearFrequencyResponse",
    "StringStability",
    "frequency_response",
    "response_plot",
    "string_stability",
]

#: The methods of `frequency_response`.
METHODS = ("linear", "idf", "df_approx", "didf")


def _nan_unwrap(phase):
    """Unwrap along the last axis, stepping over NaN entries."""
    phase = np.array(phase, dtype=float, copy=True)
    if phase.ndim and np.isfinite(phase).all():
        return np.unwrap(phase, axis=-1)   # row by row, the same arithmetic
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

    Examples
    --------
    Usually made by `frequency_response`; here the default truck at two
    leader amplitudes, the second one beyond the acceleration limit:

    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True)
    >>> w = 2 * np.pi * np.array([0.1, 0.2, 0.3])
    >>> resp = frequency_response(model, w, [1.0, 40.0])
    >>> resp
    <NonlinearFrequencyResponse method='idf', 3 frequencies, 2 amplitudes>
    >>> resp.shape, resp.saturated.tolist()
    ((2, 3), [[False, False, False], [True, True, True]])
    >>> np.round(resp.magnitude, 3)
    array([[0.811, 0.709, 0.629],
           [0.403, 0.101, 0.045]])

    Any complex data can be wrapped, e.g. to plot it with the same styles:

    >>> lin = NonlinearFrequencyResponse(w, 1.0, model.linear_frequency_response(w),
    ...                                  method='linear')
    >>> bool(np.allclose(lin.complex, resp.complex[0], rtol=1e-12, atol=0))
    True
    >>> np.round(lin.frequency_hz, 3)
    array([0.1, 0.2, 0.3])
    """

    def __init__(
        self,
        omega: npt.ArrayLike,
        amplitude: npt.ArrayLike,
        response: npt.ArrayLike,
        *,
        method: str,
        candidates: list[Any] | None = None,
        multivalued: npt.ArrayLike | None = None,
        converged: npt.ArrayLike | None = None,
        model: SaturatedLoop | None = None,
        label: str | None = None,
        **extra: Any,
    ) -> None:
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
    def frequency_hz(self) -> npt.NDArray[np.float64]:
        """Frequencies [Hz]."""
        return self.omega / (2 * np.pi)

    @property
    def shape(self) -> tuple[int, ...]:
        """Shape of the per-point arrays."""
        return self.complex.shape

    def __repr__(self) -> str:
        amp = (f"R={float(self.amplitude):g}" if self.amplitude.ndim == 0
               else f"{self.amplitude.size} amplitudes")
        return (f"<NonlinearFrequencyResponse method={self.method!r}, "
                f"{self.omega.size} frequencies, {amp}>")

    def plot(
        self, *others: NonlinearFrequencyResponse, **kwargs: Any
    ) -> ControlPlot:
        """Plot magnitude and phase against frequency; see `response_plot`.

        Further responses given in `others` are overlaid.

        Examples
        --------
        >>> import numpy as np
        >>> from avsat.scenarios import default_model
        >>> model = default_model(accel=True)
        >>> w = 2 * np.pi * np.linspace(0.01, 0.5, 25)
        >>> idf = frequency_response(model, w, 40.0)
        >>> lin = frequency_response(model, w, 40.0, method='linear')
        >>> cplt = idf.plot(lin, title='R = 40 m')
        >>> [line.get_label() for line in cplt.lines[0, 0]]
        ['idf', 'linear']
        >>> cplt.axes[1, 0].get_xlabel()
        'frequency  [Hz]'
        """
        return response_plot([self, *others], **kwargs)

    def string_stability(self, *, tolerance: float = 1e-9) -> StringStability:
        """String-stability verdict ``max |F| <= 1``; see `string_stability`.

        Examples
        --------
        The misjudged truck of the seed's Section 6.5: string unstable by
        the linear response, string stable at its actual amplitude:

        >>> import numpy as np
        >>> from avsat.scenarios import misjudged_model, misjudged_amplitude
        >>> model, R = misjudged_model(), misjudged_amplitude()
        >>> w = 2 * np.pi * np.linspace(0.03, 0.5, 48)
        >>> verdict = frequency_response(model, w, R).string_stability()
        >>> bool(verdict), verdict.worst_amplitude == R
        (True, True)
        >>> bool(frequency_response(model, w, R, method='linear').string_stability())
        False
        """
        return string_stability(self, tolerance=tolerance)


_STYLES = {
    "linear": dict(color="tab:orange", linestyle="--"),
    "idf": dict(color="tab:blue", linestyle="-"),
    "didf": dict(color="tab:purple", linestyle="-."),
    "df_approx": dict(color="tab:green", linestyle=":"),
    "simulation": dict(color="tab:red", linestyle="none", marker="o",
                       markersize=4, markerfacecolor="none"),
    "orbit": dict(color="black", linestyle="none", marker="x", markersize=4),
}
#: Frequency sweeps (`frequency_sweep`, label 'sweep up' / 'sweep down'): each
#: direction its own marker, so that a hysteresis loop shows.
_SWEEP_STYLES = {
    "sweep up": dict(color="tab:brown", linestyle="none", marker="^", markersize=5,
                     markerfacecolor="none"),
    "sweep down": dict(color="tab:pink", linestyle="none", marker="v", markersize=5,
                       markerfacecolor="none"),
}


def _style_of(resp):
    for label, style in _SWEEP_STYLES.items():
        if str(resp.label).startswith(label):
            return dict(style)
    return dict(_STYLES.get(resp.method, {}))


def _other_stable(resp, row):
    """Indices and F of stable candidates other than the value shown, per row."""
    cands = resp.candidates
    if cands is None:
        return np.empty(0, dtype=int), np.empty(0, dtype=complex)
    if resp.amplitude.ndim:
        cands = cands[row]
    shown = np.atleast_2d(resp.complex)[row]
    index, value = [], []
    for j, point in enumerate(cands):
        for cand in point or ():
            if getattr(cand, "stable", False) and cand.response != shown[j]:
                index.append(j)
                value.append(cand.response)
    return np.asarray(index, dtype=int), np.asarray(value, dtype=complex)


def _flag_row(resp, name, row):
    flags = getattr(resp, name, None)
    if flags is None:
        return None
    return np.atleast_2d(np.asarray(flags, dtype=bool))[row]


def response_plot(
    responses: NonlinearFrequencyResponse | Sequence[NonlinearFrequencyResponse],
    *,
    hz: bool = True,
    amplitude_index: int | None = None,
    axes: Sequence[Axes] | npt.NDArray[np.object_] | None = None,
    title: str | None = None,
    threshold: bool = True,
    branches: bool = True,
) -> ControlPlot:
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
    branches : bool, optional
        Where a response holds several stable candidates (``multivalued``),
        draw the ones not shown by the line as hollow markers in its colour:
        the other stable branches of a jump resonance.

    Returns
    -------
    control.ControlPlot
        With ``lines`` shaped (2, 1) (lists of Line2D) and ``axes`` (2, 1).

    Notes
    -----
    Points of a simulation that did not converge, and points of an
    ``'idf'`` response without any stable candidate (``no_stable``), are
    drawn as grey crosses along the bottom of the magnitude axis and the top
    of the phase axis, never as values. Points whose value is marginal
    (``marginal``: an exact orbit with a Floquet multiplier on the unit
    circle, or an IDF candidate on the stability boundary) get a hollow grey
    diamond on the line, labelled "marginal (need not settle)".

    Examples
    --------
    >>> import numpy as np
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
        style = _style_of(resp)
        for count, i in enumerate(rows):
            label = resp.label if count == 0 else None
            if len(rows) > 1 and resp.amplitude.ndim:
                label = f"{resp.label}, R={resp.amplitude[i]:g} m"
            drawn = axes[0].plot(x, mags[i], label=label, **style)
            lines[0, 0] += drawn
            lines[1, 0] += axes[1].plot(x, phases[i], **style)
            if branches:
                j, value = _other_stable(resp, i)
                if j.size:
                    # put the other branch's phase on the line's 2 pi sheet
                    degrees = np.degrees(np.angle(value))
                    ref = np.where(np.isfinite(phases[i][j]), phases[i][j], degrees)
                    degrees += 360 * np.round((ref - degrees) / 360)
                    marks = dict(linestyle="none", marker="o", markersize=4,
                                 markerfacecolor="none",
                                 color=drawn[0].get_color())
                    lines[0, 0] += axes[0].plot(
                        x[j], np.abs(value), **marks,
                        label=f"{resp.label}: other stable" if count == 0 else None)
                    lines[1, 0] += axes[1].plot(x[j], degrees, **marks)
            marginal = _flag_row(resp, "marginal", i)
            if marginal is not None and marginal.any():
                # a marginal steady state is no plain one: the loop need not
                # settle there, so it is marked on the line
                for ax, y in ((axes[0], mags[i]), (axes[1], phases[i])):
                    lines[0 if ax is axes[0] else 1, 0] += ax.plot(
                        x[marginal], y[marginal], linestyle="none", marker="D",
                        markersize=6, markerfacecolor="none", color="0.3",
                        label=("marginal (need not settle)"
                               if ax is axes[0] and count == 0 else None))
            for name, text, invert in (("converged", "not converged", True),
                                       ("no_stable", "no stable candidate", False)):
                flags = _flag_row(resp, name, i)
                if flags is None:
                    continue
                bad = ~flags if invert else flags
                if bad.any():
                    for ax, y in ((axes[0], 0.03), (axes[1], 0.97)):
                        tr = blended_transform_factory(ax.transData, ax.transAxes)
                        lines[0 if ax is axes[0] else 1, 0] += ax.plot(
                            x[bad], np.full(bad.sum(), y), transform=tr,
                            linestyle="none", marker="x", color="0.4",
                            label=(text if ax is axes[0] and count == 0 else None))
    if threshold:
        axes[0].axhline(1.0, color="0.6", linewidth=0.8, zorder=0)
    axes[0].set_ylabel("|F| = |p / p_lead|  [-]")
    axes[1].set_ylabel("angle F  [deg]")
    axes[1].set_xlabel("frequency  [Hz]" if hz else "frequency  [rad/s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    # beside the axes, not over the markers
    legend = axes[0].legend(fontsize="small", loc="upper left",
                            bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    if title:
        fig.suptitle(title)
    return ControlPlot(lines, axes.reshape(2, 1), fig, legend=legend)


# --------------------------------------------------------------------------
# frequency_response


def _linear_phasors(model, omega):
    """Per unit R in the linear loop: T, the saturation inputs Y, role signals.

    Computed at the distinct frequencies only (a grid repeats each one per
    amplitude). T is the output ``p``'s phasor, delays closed exactly, as
    `SaturatedLoop.linear_frequency_response` gives it.
    """
    view = model.view
    roles = role_table(model, view)
    signals = tuple(dict.fromkeys(["p"] + [roles[r][0] for r in ("accel", "velocity")
                                           if roles[r][0] is not None]))
    unique, inverse = np.unique(omega, return_inverse=True)
    G = view.frequency_matrices(unique, outputs=signals)
    W = view.leader_vector(G.s)
    yw = np.einsum("kij,kj->ki", G.yw, W)
    y = (np.linalg.solve(np.eye(view.m) - G.yu, yw[:, :, None])[:, :, 0] if view.m
         else yw)
    z = np.einsum("kij,kj->ki", G.zw, W) + np.einsum("kij,kj->ki", G.zu, y)
    role = {}
    for name in ("accel", "velocity"):
        signal = roles[name][0]
        role[name] = (z[inverse, signals.index(signal)] if signal is not None
                      else np.full(omega.size, np.nan))
    return z[inverse, 0], y[inverse], role


def _explicit_points(omega, amplitude, model, method):
    """'linear' and 'df_approx' at the points of one chunk, with the saturation flag.

    Returns ``(F, B_a, B_v, saturated)`` per point: B_a and B_v the
    amplitudes of the 'accel' and 'velocity' role signals in the linear
    loop; saturated when any bounded saturation's input exceeds its linear
    range there.
    """
    columns = _explicit_arrays(omega, amplitude, model, method)
    return list(zip(*(columns[key].tolist() for key in _EXPLICIT_COLUMNS),
                    strict=True))


_EXPLICIT_COLUMNS = ("response", "accel_amplitude", "velocity_amplitude", "saturated")


def _explicit_arrays(omega, amplitude, model, method):
    """`_explicit_points` as columns (`_EXPLICIT_COLUMNS`), for `map_columns`."""
    t, y, role = _linear_phasors(model, omega)
    view = model.view
    reach = amplitude[:, None] * np.abs(y)
    if method == "df_approx" and view.m == 1:
        # the one bounded saturation, outside the loop (theory page, "DF approximation")
        t = t * view.saturation_objects[0].describing_function(reach[:, 0])
    edges = np.array([sat.linear_amplitude for sat in view.saturation_objects])
    saturated = (reach > edges).any(axis=1) if view.m else np.zeros(omega.size, bool)
    accel = amplitude * np.abs(role["accel"])
    velocity = amplitude * np.abs(role["velocity"])
    return dict(zip(_EXPLICIT_COLUMNS, (t, accel, velocity, saturated), strict=True))


def _idf_chunk(omega, amplitude, model, options):
    """'idf' or 'didf' at the points of one chunk: every candidate of every point."""
    fields, unbounded = candidate_grid(model, omega, amplitude, **options)
    lists = candidates_from_fields(omega, amplitude, fields)
    return list(zip(lists, unbounded.tolist(), fields["incomplete"].tolist(),
                    strict=True))


def frequency_response(
    model: SaturatedLoop,
    omega: npt.ArrayLike,
    amplitude: npt.ArrayLike,
    *,
    method: str = "idf",
    executor: Executor | None = None,
    chunk_size: int | None = None,
    n_scan: int = N_SCAN,
    marginal_tolerance: float = MARGINAL_TOLERANCE,
    max_points: float | None = None,
) -> NonlinearFrequencyResponse:
    """Amplitude-dependent frequency response ``F = p / p_lead`` of the AV loop.

    Parameters
    ----------
    model : SaturatedLoop or CarFollowingModel
        The AV loop: its blocks, saturations and delays (`avsat.SaturatedLoop`,
        of which the seed's `avsat.CarFollowingModel` is one). F is its
        ``p / p_lead`` for the leader ``p_lead = R sin(omega t)``.
    omega : float or array_like
        Frequencies [rad/s], 1-D, finite and > 0.
    amplitude : float or array_like
        Leader amplitudes R [m], scalar or 1-D, finite and >= 0.
    method : {'idf', 'didf', 'linear', 'df_approx'}
        - ``'idf'``: the harmonic balance with each saturation replaced by
          its describing function, every root, with the incremental-DF
          stability verdict (`avsat.oscillation_candidates`);
        - ``'didf'``: the same with bias-aware DFs, for asymmetric limits:
          each saturation's input carries the bias that the loop's DC balance
          gives it (the one that zeroes its output's mean where integrators
          force that mean to zero; on other loops, e.g. with a jerk limit, the
          solution of the coupled DC system of `avsat.dcbalance`);
        - ``'linear'``: the transfer function ``T(j omega)``, every
          saturation a unit gain, delays exact;
        - ``'df_approx'``: this project's reading of the seed's
          DF-approximation baseline, ``T(j omega)`` times the DF of the one
          bounded saturation at its linear input amplitude; defined only
          where one saturation is bounded.
    executor : concurrent.futures.Executor, optional
        Fan the grid out with `avsat.parallel.map_chunks`; the result is
        identical to the serial run (every point depends only on itself).
    chunk_size : int, optional
        Grid points per chunk (default: all in one without an executor).
    n_scan, marginal_tolerance : optional
        Passed to the harmonic-balance solver (``'idf'`` and ``'didf'``);
        see `avsat.oscillation_candidates`.
    max_points : float, optional
        Budget of the grid ``n_amplitude x n_omega`` in IDF points (default
        `avsat.budget.MAX_GRID_POINTS`, 200 000; a linear point weighs 1/32):
        a larger grid is refused before anything is computed, with its
        estimated time and memory. ``math.inf`` for none.

    Returns
    -------
    NonlinearFrequencyResponse
        Shaped ``(n_amplitude, n_omega)``, squeezed to ``(n_omega,)`` for a
        scalar amplitude. With ``'idf'`` the value at a point is its stable
        candidate of least amplitude; NaN where no candidate is stable
        (flag ``no_stable``) or no bound exists (flag ``unbounded``).
        ``candidates`` holds the `OscillationCandidate` list of each point
        (nested lists shaped like the grid) and ``multivalued`` marks points
        with more than one stable candidate. Extra per-point arrays, for all
        methods: ``accel_amplitude`` and ``velocity_amplitude`` (B_a [m/s^2]
        and B_v [m/s] of the value shown; for ``'linear'`` and
        ``'df_approx'`` those of the linear loop) and ``saturated`` (a limit
        is reached there). ``'idf'`` and ``'didf'`` add ``n_candidates``,
        ``n_stable``, ``marginal`` (the value's candidate is marginal),
        ``no_stable``, ``unbounded`` and ``incomplete`` (the general solver's
        index check failed there: a root may be missing); ``'didf'`` also
        ``accel_bias`` [m/s^2], ``velocity_bias`` [m/s] and
        ``position_offset`` [m] of the value shown (means of a_cmd, v~ and
        p). ``'linear'`` and ``'df_approx'`` add ``loop_stable`` (a bool:
        the linear loop is stable, `avsat.linear_stability`).

    Raises
    ------
    ValueError
        For an unknown method (the message lists the valid ones), invalid
        or empty omega or amplitude, a grid past `max_points`, or
        ``'df_approx'`` with more than one bounded saturation (both, for the
        seed's loop).

    Notes
    -----
    **Saturation can raise |F| just past its onset.** For the seed's loop,
    with ``N = N_a N_v`` the DF at a point, the ``'idf'`` value is
    ``F = N D Q / (w^2 (N c - 1))`` and the linear response T is the same
    with ``N = 1`` (``D = exp(-jwd)``, ``Q = k1 + j w k2``; c from
    `avsat.balance.loop_coefficients`), so

        ``F / T = (c - 1) / (c - 1/N)``.

    The two differ only in the real number, 1 or ``1/N >= 1``, taken from
    c. Hence ``|F| > |T|`` exactly where ``Re c > 1`` and
    ``N > 1 / (2 Re c - 1)``, where ``1/N`` lies nearer to ``Re c`` than 1
    does: a lower N moves the quasi-linear loop ``s^2 - N k3 s + N k1``
    (without delay) towards resonance at w, its natural frequency
    ``sqrt(N k1)`` falling towards w and its damping ratio
    ``-k3 sqrt(N / k1) / 2`` falling with N. Since N falls from 1 at the
    onset, this is a narrow band of frequencies starting at the onset.
    Where ``Im c > 0`` (always without delay: ``Im c = -k3 / w``) the phase
    of F is below that of T at every saturated point.

    Measured for the seed's default model (tests/test_response.py checks
    the criterion point by point): on the seed's 50-point grid (0.01 Hz
    steps) the excess is at most 1.80 % (acceleration limit, R = 2.7
    a_bound, 0.11-0.12 Hz) and 1.57 % (speed limit only; 1.55 % at
    R = 2.7 v_bound, 0.07-0.09 Hz). Sampled finely (0.00025 Hz, R/bound in
    [1, 30]) it reaches 8.6 % (acceleration: R = 7.6 a_bound at 0.067 Hz;
    speed: R = 3.1 v_bound at 0.071 Hz; both limits: 5.7 %), in bands at
    most 0.015 Hz (acceleration) and 0.030 Hz (speed) wide.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> model = default_model(accel=True, velocity=True)
    >>> w = 2 * np.pi * np.linspace(0.1, 0.5, 5)
    >>> idf = frequency_response(model, w, [0.5, 20.0])
    >>> idf.shape
    (2, 5)
    >>> bool(np.allclose(idf.complex[0], model.linear_frequency_response(w),
    ...                  rtol=1e-12, atol=0))
    True
    >>> bool(np.all(idf.magnitude[1] < abs(model.linear_frequency_response(w))))
    True
    >>> frequency_response(model, w, 20.0, method='linear').shape
    (5,)

    Speeds in [0, 20] m/s at v_e = 18 m/s (v~ in [-18, 2] m/s): the speed
    is held at 20 m/s most of the time, so the unsaturated speed state v~
    winds up to a large mean, and the response is far smaller than the
    seed's DF says (the exact orbit has ``|F| = 0.297``):

    >>> from avsat import CarFollowingModel
    >>> fast = CarFollowingModel.from_speed_limits(
    ...     1, 2, 1, speed_limits=(0, 20), equilibrium_speed=18)
    >>> w = 2 * np.pi * np.array([0.1])
    >>> idf = frequency_response(fast, w, 20.0, method='idf')
    >>> didf = frequency_response(fast, w, 20.0, method='didf')
    >>> round(float(idf.magnitude[0]), 3), round(float(didf.magnitude[0]), 3)
    (0.842, 0.303)
    >>> round(float(didf.velocity_bias[0]), 2)    # mean of v~ [m/s]
    45.87
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}; "
                         f"got {method!r}")
    w = np.atleast_1d(_check_omega(omega))
    r = _check_amplitude(amplitude)
    amplitudes = np.atleast_1d(r)
    check_grid(w.size * amplitudes.size, method, max_points=max_points)
    if method == "df_approx" and model.view.m > 1:
        raise ValueError(
            "method='df_approx' is undefined with both saturations finite (the "
            f"seed excludes this case; this loop bounds {model.view.m}: "
            f"{', '.join(model.view.saturation_names)}); use method='idf'")
    grid_r, grid_w = np.meshgrid(amplitudes, w, indexing="ij")
    shape = grid_r.shape
    flat = [grid_w.ravel(), grid_r.ravel()]
    if method in ("idf", "didf"):
        options = dict(n_scan=n_scan, marginal_tolerance=marginal_tolerance,
                       describing="df" if method == "idf" else "bias_aware")
        points = map_chunks(_idf_chunk, flat, executor=executor,
                            chunk_size=chunk_size, args=(model, options))
        fields = _assemble_idf(points, shape, biases=method == "didf")
    else:
        columns = map_columns(_explicit_arrays, flat, executor=executor,
                              chunk_size=chunk_size, args=(model, method))
        fields = {key: value.reshape(shape) for key, value in columns.items()}
        fields.update(candidates=None, multivalued=np.zeros(shape, dtype=bool))
    if r.ndim == 0:
        fields = {k: (v[0] if v is not None else None) for k, v in fields.items()}
    if method in ("linear", "df_approx"):
        fields["loop_stable"] = _loop_is_stable(model)
    label = "DF approx. (our reading)" if method == "df_approx" else None
    response = fields.pop("response")
    candidates = fields.pop("candidates")
    multivalued = fields.pop("multivalued")
    return NonlinearFrequencyResponse(
        w, r, response, method=method, candidates=candidates,
        multivalued=multivalued, model=model, label=label, **fields)


_BIAS_FIELDS = ("accel_bias", "velocity_bias", "position_offset")


def _saturated(candidate):
    """Whether a candidate reaches a limit of any of its saturations."""
    regimes = getattr(candidate, "regimes", ())
    if regimes:
        return any(regime != "linear" for regime in regimes)
    return (candidate.accel_regime, candidate.velocity_regime) != ("linear", "linear")


def _assemble_idf(points, shape, *, biases=False):
    """Per-point candidate lists -> primary values and flags (grid arrays)."""
    n = len(points)
    bias = {name: np.full(n, np.nan) for name in (_BIAS_FIELDS if biases else ())}
    response = np.full(n, np.nan + 0j)
    accel = np.full(n, np.nan)
    velocity = np.full(n, np.nan)
    counts = np.zeros(n, dtype=int)
    stable_counts = np.zeros(n, dtype=int)
    marginal = np.zeros(n, dtype=bool)
    saturated = np.zeros(n, dtype=bool)
    unbounded = np.zeros(n, dtype=bool)
    incomplete = np.zeros(n, dtype=bool)
    candidates = np.empty(n, dtype=object)
    for i, (cands, no_bound, partial) in enumerate(points):
        candidates[i] = cands
        unbounded[i] = no_bound
        incomplete[i] = partial
        counts[i] = len(cands)
        stable = [c for c in cands if c.stable]
        stable_counts[i] = len(stable)
        if stable:
            # candidates come sorted by amplitude: the first stable one
            best = stable[0]
            response[i] = best.response
            accel[i] = best.accel_amplitude
            velocity[i] = best.velocity_amplitude
            marginal[i] = best.marginal
            for name, values in bias.items():
                values[i] = getattr(best, name)
            saturated[i] = _saturated(best)
    grid = {name: value.reshape(shape) for name, value in dict(
        response=response, accel_amplitude=accel, velocity_amplitude=velocity,
        n_candidates=counts, n_stable=stable_counts, marginal=marginal,
        saturated=saturated, unbounded=unbounded, incomplete=incomplete,
        no_stable=(stable_counts == 0) & ~unbounded,
        multivalued=stable_counts > 1, **bias).items()}
    grid["candidates"] = candidates.reshape(shape).tolist()
    return grid


# --------------------------------------------------------------------------
# string stability


class _Verdict:
    """What every string-stability verdict has: truth value and worst
    frequency in Hz, from its ``stable`` and ``worst_omega`` fields."""

    __slots__ = ()

    @property
    def worst_frequency_hz(self) -> float:
        """`worst_omega` in [Hz]."""
        return self.worst_omega / (2 * np.pi)

    def __bool__(self) -> bool:
        return self.stable


def _is_branch(candidate):
    """Whether a point's candidate is a steady state the loop may sit in.

    IDF candidates and exact orbits carry ``stable``; a marginal orbit
    (a Floquet multiplier on the unit circle) counts too, flagged, since it
    is what `avsat.primary_orbit` may report. A simulated steady state
    (`avsat.SimulatedSteadyState`) was reached, so it counts.
    """
    return bool(getattr(candidate, "stable", True) or getattr(candidate, "marginal",
                                                              False))


def _branches(response):
    """Every known steady state of every point.

    Records ``(|F|, index, branch, marginal, shown)``:

    `index` is the grid index (row, column) of the 2-D view, `branch` the
    position in that point's `candidates` list (None for the value shown
    when it has no candidate list), `shown` whether it is the response's
    value there. The value shown comes first at each point, so that a tie
    is reported on it.
    """
    values = np.atleast_2d(response.complex)
    shown_marginal = getattr(response, "marginal", None)
    shown_marginal = (np.zeros(values.shape, dtype=bool) if shown_marginal is None
                      else np.atleast_2d(np.asarray(shown_marginal, dtype=bool)))
    cands = response.candidates
    records = []
    for index in np.ndindex(values.shape):
        value = values[index]
        point = None
        if cands is not None:
            point = (cands[index[0]][index[1]] if response.amplitude.ndim
                     else cands[index[1]])
        point = list(point or ())
        shown_branch = next((k for k, c in enumerate(point)
                             if np.isfinite(value) and c.response == value), None)
        if np.isfinite(value):
            records.append((float(np.abs(value)), index, shown_branch,
                            bool(shown_marginal[index]), True))
        for k, cand in enumerate(point):
            if k == shown_branch or not _is_branch(cand):
                continue
            if np.isfinite(cand.response):
                records.append((float(np.abs(cand.response)), index, k,
                                bool(getattr(cand, "marginal", False)), False))
    return records


def _check_tolerance(tolerance):
    """The slack of a verdict: a real number, finite and >= 0."""
    if isinstance(tolerance, bool) or not isinstance(
            tolerance, (int, float, np.integer, np.floating)):
        raise ValueError(f"tolerance must be a real number >= 0, got {tolerance!r}")
    tol = float(tolerance)
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"tolerance must be finite and >= 0, got {tolerance!r}")
    return tol


#: What a verdict says where its worst value is a marginal steady state.
MARGINAL_NOTE = "marginal: the loop need not settle here"


@dataclass(frozen=True)
class StringStability(_Verdict):
    """Verdict ``max |F| <= 1`` over a frequency response.

    Attributes
    ----------
    stable : bool
        ``max |F| <= 1 + tolerance`` over the defined points.
    max_magnitude : float
        The largest ``|F|`` [-].
    worst_omega : float
        Where it occurs [rad/s].
    worst_amplitude : float
        At which leader amplitude R [m].
    method : str
        The method of the response.
    tolerance : float
    undefined : int
        Points without a value (NaN), left out of the verdict.
    reason : str
        Why the verdict is what it is when it is not the magnitude test
        alone: ``'the loop is unstable: no steady state'`` for a linear or
        DF-approximation response of an unstable loop; empty otherwise.
    branch : int or None
        Where the worst value lies in the point's `candidates` list (the
        IDF candidate, exact orbit or simulated steady state), None for a
        response without candidates.
    shown : bool
        The worst value is the one the response shows at that point (its
        primary value); False when another stable branch is worse.
    marginal : bool
        The worst value is a marginal steady state (a Floquet multiplier or
        the incremental locus on the stability boundary): the loop need not
        settle there, so it is no plain steady state.
    marginal_points : int
        Points at which some branch of the verdict is marginal.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import default_model
    >>> w = 2 * np.pi * np.linspace(0.01, 0.5, 50)
    >>> verdict = frequency_response(default_model(), w, 1.0,
    ...                              method='linear').string_stability()
    >>> verdict.stable, round(verdict.max_magnitude, 4)
    (True, 0.9942)
    """

    stable: bool
    max_magnitude: float
    worst_omega: float
    worst_amplitude: float
    method: str
    tolerance: float
    undefined: int
    reason: str = ""
    branch: int | None = None
    shown: bool = True
    marginal: bool = False
    marginal_points: int = 0

    def __repr__(self) -> str:
        verdict = "string stable" if self.stable else "string UNSTABLE"
        note = (f"; {self.undefined} point(s) without a value left out"
                if self.undefined else "")
        if not self.shown:
            note += (f"; worst branch: candidates[{self.branch}], not the value "
                     "shown")
        if self.marginal:
            note += f"; {MARGINAL_NOTE}"
        elif self.marginal_points:
            note += (f"; marginal at {self.marginal_points} point(s): the loop "
                     "need not settle there")
        if self.reason:
            note += f"; {self.reason}"
        return (f"<StringStability {self.method!r}: {verdict}, max |F| = "
                f"{self.max_magnitude:.4g} at {self.worst_frequency_hz:.4g} Hz, "
                f"R = {self.worst_amplitude:.4g} m{note}>")


def string_stability(
    response: NonlinearFrequencyResponse, *, tolerance: float = 1e-9
) -> StringStability:
    """String-stability verdict of a response: ``max |F| <= 1``.

    The criterion of the seed's Section 6.5 over the response's whole grid
    of frequencies and amplitudes, and over every steady state known at
    each point: the value shown and every other stable branch in its
    `candidates` (the stable IDF candidates of ``'idf'`` and ``'didf'``, the
    stable and marginal exact orbits of ``'orbit'``, the steady states of a
    simulation run with ``initial_state='candidates'``). A string is stable
    only if none of them amplifies; the verdict says which branch is the
    worst, as `avsat.PlatoonResponse.string_stability` does for a platoon.

    Parameters
    ----------
    response : NonlinearFrequencyResponse
    tolerance : float, optional
        Slack on the threshold, for round-off (``|T(0)| = 1`` exactly);
        finite and >= 0.

    Returns
    -------
    StringStability
        Truthy when string stable. A response that carries
        ``loop_stable=False`` (``'linear'`` and ``'df_approx'`` of a loop
        whose linear mode is unstable, `avsat.linear_stability`) is never
        called stable: the loop has no steady state to be string stable in
        (``reason`` says so). A worst value that is marginal is flagged
        (``marginal``, and the text "marginal: the loop need not settle
        here").

    Raises
    ------
    ValueError
        If the response has no finite value at all, or for a negative or
        non-finite `tolerance`.

    Examples
    --------
    >>> import numpy as np
    >>> from avsat.scenarios import misjudged_model, misjudged_amplitude
    >>> model = misjudged_model()
    >>> w = 2 * np.pi * np.linspace(0.03, 0.5, 48)
    >>> string_stability(frequency_response(model, w, misjudged_amplitude(),
    ...                                     method='linear'))
    <StringStability 'linear': string UNSTABLE, max |F| = 1.435 at 0.13 Hz, R = 190 m>
    >>> bool(string_stability(frequency_response(model, w, misjudged_amplitude())))
    True

    In a jump resonance the worst branch need not be the value shown (the
    stable candidate of least amplitude): at R = 1.8 m and 0.1 Hz the
    misjudged truck has two stable candidates, and the verdict takes the
    larger one, which a downward frequency sweep follows:

    >>> idf = frequency_response(model, 2 * np.pi * np.array([0.08, 0.1]), 1.8)
    >>> verdict = string_stability(idf)
    >>> round(verdict.max_magnitude, 3), verdict.shown, verdict.branch
    (1.774, False, 2)
    """
    tol = _check_tolerance(tolerance)
    records = _branches(response)
    magnitude = np.atleast_2d(response.magnitude)
    finite = np.isfinite(magnitude)
    if not records:
        raise ValueError("the response has no finite value")
    # the first record of greatest |F|: the value shown wins a tie
    worst_value, index, branch, marginal, is_shown = max(records,
                                                         key=lambda rec: rec[0])
    amplitudes = np.atleast_1d(response.amplitude)
    worst = float(worst_value)
    loop_stable = getattr(response, "loop_stable", True)
    reason = "" if loop_stable else "the loop is unstable: no steady state"
    marginal_points = len({rec[1] for rec in records if rec[3]})
    return StringStability(
        stable=bool(worst <= 1 + tol) and bool(loop_stable), max_magnitude=worst,
        worst_omega=float(response.omega[index[1]]),
        worst_amplitude=float(amplitudes[index[0]]), method=response.method,
        tolerance=tol, undefined=int((~finite).sum()), reason=reason,
        branch=branch, shown=bool(is_shown), marginal=bool(marginal),
        marginal_points=marginal_points)
