"""Regenerate the seed's study: every figure, plus a summary of the errors.

`reproduce` runs the registered figures in order, writes ``<name>.png`` (and
``.pdf`` on request) under the output folder, and writes ``summary.json``
and ``summary.md`` with each figure's settings and, where a simulation is
drawn, the max and median error of every theoretical method against it.
The settings come from `avsat.scenarios`; ``quick=True`` uses coarser grids.
"""

import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__, scenarios

__all__ = ["FIGURES", "check_output_folder", "reproduce"]


@dataclass
class Context:
    """What a figure function gets: the mode and a progress logger."""

    quick: bool
    log: object
    executor: object = None
    progress: bool = False


@dataclass
class FigureSpec:
    """A registered figure: ``function(ctx) -> (figure, summary entry)``."""

    name: str
    title: str
    function: object
    beyond_seed: bool = False


#: Registered figures, in the order they are made.
FIGURES = {}


def _figure(name, title, *, beyond_seed=False):
    def register(function):
        FIGURES[name] = FigureSpec(name, title, function, beyond_seed)
        return function
    return register


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if np.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


# -- shared pieces -------------------------------------------------------------

def _wrapped_degrees(values):
    return (np.degrees(values) + 180.0) % 360.0 - 180.0


def errors_against(reference, responses):
    """Max and median error of each response against a reference response.

    Parameters
    ----------
    reference : NonlinearFrequencyResponse
        Simulation or exact orbits; points without a value (NaN, or not
        converged) are left out.
    responses : dict of str to NonlinearFrequencyResponse
        On the same grid.

    Returns
    -------
    dict
        Per method: ``magnitude_max``, ``magnitude_median`` (absolute error of
        ``|F|``), ``phase_max_deg``, ``phase_median_deg`` (wrapped phase
        error) and ``points`` (how many were compared).
    """
    valid = (np.ones(reference.shape, dtype=bool) if reference.converged is None
             else reference.converged)
    return {name: _array_errors(reference.complex, valid, resp.complex)
            for name, resp in responses.items()}


def _array_errors(reference, valid, values):
    """`errors_against` for one method, on complex arrays and a mask."""
    ok = valid & np.isfinite(reference) & np.isfinite(values)
    mag = np.abs(np.abs(values[ok]) - np.abs(reference[ok]))
    phase = np.abs(_wrapped_degrees(np.angle(values[ok] / reference[ok])))
    out = {"points": int(ok.sum())}
    if ok.any():
        out.update(magnitude_max=float(mag.max()),
                   magnitude_median=float(np.median(mag)),
                   phase_max_deg=float(phase.max()),
                   phase_median_deg=float(np.median(phase)))
    return out


_LABELS = {"linear": "linear", "idf": "IDF", "didf": "bias-aware DF"}


def _simulate(ctx, model, omega, amplitude, **options):
    from .simulate import simulated_frequency_response

    # Quick mode settles to 1e-4 instead of 1e-5, on 128 steps per period
    # (about 1e-6 of F in steady state): plenty for a figure.
    options.setdefault("max_periods", 80 if ctx.quick else 400)
    options.setdefault("rtol", 1e-4 if ctx.quick else 1e-5)
    if ctx.quick:
        options.setdefault("steps_per_period", 128)
    return simulated_frequency_response(model, omega, amplitude,
                                        executor=ctx.executor,
                                        progress=ctx.progress, **options)


def _values_only(response, keep):
    """A copy of `response` with NaN outside `keep` and no convergence flags.

    `response_plot` would mark the points outside `keep` inside the data
    area; the figures here mark them in a band of their own (`_band_below`).
    """
    from .response import NonlinearFrequencyResponse

    return NonlinearFrequencyResponse(
        response.omega, response.amplitude, np.where(keep, response.complex, np.nan),
        method=response.method, label=response.label)


def _band_below(ax, x, *, label, fraction=0.1):
    """Mark `x` in a grey band added below the axis' data range.

    The band lies outside every value drawn and carries no tick, so the marks
    cannot be read as values; returns the marks' line (for a legend).
    """
    from matplotlib.transforms import blended_transform_factory

    low, high = ax.get_ylim()
    log = ax.get_yscale() == "log"
    forward, back = (np.log10, lambda v: 10.0**v) if log else (float, float)
    span = forward(high) - forward(low)
    bottom = back(forward(low) - fraction / (1 - fraction) * span)
    ticks = [t for t in ax.get_yticks() if low <= t <= high]
    ax.set_yticks(ticks)
    ax.set_ylim(bottom, high)
    ax.axhspan(bottom, low, color="0.9", zorder=0, linewidth=0)
    middle = back((forward(bottom) + forward(low)) / 2)
    line, = ax.plot(x, np.full(len(x), middle), linestyle="none", marker="x",
                    color="0.35", markersize=6, label=label)
    # the band's caption sits where the tick labels are, clear of the marks
    tr = blended_transform_factory(ax.transAxes, ax.transData)
    ax.text(-0.015, middle, "no value", transform=tr, ha="right", va="center",
            fontsize="x-small", color="0.35")
    return line


#: Legend entry of the triangles that mark stable IDF branches above the axis.
OFF_SCALE_LABEL = "IDF: other stable, above the axis (^ at the top edge)"


def _clip_other_branches(ax_magnitude, x, others, main_top, *, colour):
    """Cap the magnitude axis over the main curves; mark branches above it.

    ``others`` holds the magnitudes of the other stable branches at `x`;
    those off scale get a triangle at the top edge, with a legend entry of
    their own. Returns a note for the panel's title (how far off scale), or
    None if nothing is off scale.
    """
    from matplotlib.transforms import blended_transform_factory

    top = 1.3 * main_top
    high = others > top
    if not high.any():
        return None
    ax_magnitude.set_ylim(top=top)
    tr = blended_transform_factory(ax_magnitude.transData, ax_magnitude.transAxes)
    ax_magnitude.plot(x[high], np.full(high.sum(), 0.97), linestyle="none",
                      marker="^", color=colour, markersize=6, transform=tr,
                      clip_on=False, label=OFF_SCALE_LABEL)
    return f"^: off scale, |F| up to {others.max():.2g}"


def _multivalued_frequencies(response):
    """Per amplitude row, how many frequencies have several stable candidates."""
    return np.atleast_2d(response.multivalued).sum(axis=1)


def _panel_figure(ctx, model, amplitudes, labels, *, methods, title):
    """Four panels (magnitude over phase) of one saturation case."""
    import matplotlib.pyplot as plt

    from .response import _other_stable, frequency_response, response_plot

    n_theory, n_sim = (40, 4) if ctx.quick else (99, 21)
    theory_hz = scenarios.frequency_grid_hz(num=n_theory)
    sim_hz = scenarios.frequency_grid_hz(num=n_sim)
    theory_w, sim_w = 2 * np.pi * theory_hz, 2 * np.pi * sim_hz
    amplitudes = np.asarray(amplitudes, dtype=float)
    curves = {m: frequency_response(model, theory_w, amplitudes, method=m)
              for m in methods}
    at_sim = {m: frequency_response(model, sim_w, amplitudes, method=m)
              for m in methods}
    sim = _simulate(ctx, model, sim_w, amplitudes)
    for method, curve in curves.items():
        curve.label = _LABELS.get(method, curve.label)
    converged = np.atleast_2d(sim.converged)
    sim_values = _values_only(sim, sim.converged)
    fig, axes = plt.subplots(2, len(amplitudes), figsize=(4.2 * len(amplitudes), 6.4),
                             sharex=True, constrained_layout=True)
    legend, notes = {}, {}
    for j, label in enumerate(labels):
        drawn = [curves[m] for m in methods]
        if converged[j].any():
            drawn.append(sim_values)
        response_plot(drawn, amplitude_index=j, axes=[axes[0, j], axes[1, j]],
                      threshold=False)
        axes[0, j].set_title(f"({'abcd'[j]}) {label}\nR = {amplitudes[j]:g} m",
                             fontsize="medium")
        if "idf" in curves:
            main = [np.atleast_2d(curves[m].magnitude)[j] for m in methods]
            main.append(np.atleast_2d(sim_values.magnitude)[j])
            main_top = np.nanmax(np.concatenate(main))
            where, value = _other_stable(curves["idf"], j)
            note = _clip_other_branches(axes[0, j], theory_hz[where], np.abs(value),
                                        main_top, colour="tab:blue")
            if note:
                notes[label] = note
                axes[0, j].set_title(f"{axes[0, j].get_title()}\n{note}",
                                     fontsize="medium")
        if not converged[j].all():
            for ax in axes[:, j]:
                _band_below(ax, sim_hz[~converged[j]],
                            label="simulation not periodic (no value)")
        handles, names = axes[0, j].get_legend_handles_labels()
        legend.update(zip(names, handles, strict=True))
        axes[0, j].get_legend().remove()
        if j:
            axes[0, j].set_ylabel("")
            axes[1, j].set_ylabel("")
    fig.legend(list(legend.values()), list(legend), loc="outside lower center",
               ncols=len(legend), fontsize="small")
    fig.suptitle(title)
    entry = {"settings": {"model": repr(model), "R": amplitudes,
                          "panels": list(labels),
                          "frequency_hz": [theory_hz[0], theory_hz[-1], n_theory],
                          "simulation_frequency_hz": [sim_hz[0], sim_hz[-1], n_sim]},
             "errors": errors_against(sim, at_sim),
             "nonconverged_points": int((~converged).sum())}
    if "idf" in curves:
        entry.update(
            idf_multivalued_frequencies=_multivalued_frequencies(curves["idf"]),
            idf_multivalued_frequencies_at_simulation=_multivalued_frequencies(
                at_sim["idf"]),
            idf_no_stable_points=int(np.sum(curves["idf"].no_stable)))
        if notes:
            entry["off_scale_branches"] = notes
        if np.isfinite(model.velocity_saturation.linear_amplitude):
            entry["max_speed_amplitude_over_bound"] = (
                np.nanmax(np.atleast_2d(curves["idf"].velocity_amplitude), axis=1)
                / model.velocity_saturation.linear_amplitude)
    return fig, entry


# -- figures ------------------------------------------------------------------

@_figure("df_curves", "DF of symmetric acceleration saturation (seed Section 3.2)")
def _df_curves(ctx):
    from .plots import df_curves_plot

    bounds = scenarios.DF_CURVE_BOUNDS
    cplt = df_curves_plot(bounds, num=200 if ctx.quick else 600,
                          title="DF of symmetric acceleration saturation "
                                "(seed Section 3.2)")
    return cplt.figure, {"settings": {"a_max": list(bounds)}}


@_figure("control_saturation", "Control saturation only, four amplitudes "
                               "(seed Section 6.1)")
def _control_saturation(ctx):
    ratios = scenarios.ACCEL_RATIOS
    return _panel_figure(
        ctx, scenarios.default_model(accel=True),
        [r * scenarios.ACCEL_BOUND for r in ratios],
        [f"R/a_bound = {r:g}" for r in ratios],
        methods=("linear", "idf", "df_approx"),
        title="Acceleration saturation only (|a| <= 5 m/s²), default controller: "
              "linear, IDF, DF approximation and simulation")


@_figure("state_saturation", "State (speed) saturation only, four amplitudes "
                             "(seed Section 6.1)")
def _state_saturation(ctx):
    ratios = scenarios.VELOCITY_RATIOS
    return _panel_figure(
        ctx, scenarios.default_model(velocity=True),
        [r * scenarios.VELOCITY_BOUND for r in ratios],
        [f"R/v~_bound = {r:g}" for r in ratios],
        methods=("linear", "idf", "df_approx"),
        title="Speed saturation only (v in [0, 20] m/s at v_e = 10 m/s), default "
              "controller: linear, IDF, DF approximation and simulation")


@_figure("both_saturations", "Both saturations, four amplitudes (seed Section 6.3)")
def _both_saturations(ctx):
    ratios = scenarios.BOTH_RATIOS
    fig, entry = _panel_figure(
        ctx, scenarios.default_model(accel=True, velocity=True),
        [a * scenarios.ACCEL_BOUND for a, _ in ratios],
        [f"R/a_bound = {a:g}, R/v~_bound = {v:g}" for a, v in ratios],
        methods=("linear", "idf"),
        title="Both saturations, default controller: linear, IDF and simulation")
    # At the seed's settings the speed limit hardly acts, so this figure looks
    # like control_saturation; say so with the number that shows it.
    reach = float(np.max(entry["max_speed_amplitude_over_bound"]))
    note = (f"the speed input v~ reaches at most {reach:.2f} x its limit "
            f"{scenarios.VELOCITY_BOUND:g} m/s (IDF, all panels)")
    if reach <= 1:
        note += ": the speed limit never acts, this figure equals control_saturation"
    elif reach < 1.2:
        note += ": the speed limit barely acts, this figure nearly equals " \
                "control_saturation"
    entry["speed_limit_note"] = note
    fig.suptitle(f"Both saturations, default controller: linear, IDF and simulation"
                 f"\n({entry['speed_limit_note']})")
    return fig, entry


def _sensitivity_grid(ctx):
    """(model, omega, ratio, R) of the seed's sensitivity maps (Section 6.4)."""
    model = scenarios.default_model(accel=True, velocity=True)
    n_freq, n_ratio = (21, 17) if ctx.quick else (81, 81)
    freq = np.linspace(*scenarios.SENSITIVITY_FREQUENCY_HZ, n_freq)
    ratio = np.linspace(*scenarios.SENSITIVITY_RATIO, n_ratio)
    return model, 2 * np.pi * freq, ratio, ratio * scenarios.ACCEL_BOUND


def _linear_and_idf_maps(ctx):
    from .response import frequency_response

    model, omega, ratio, amplitude = _sensitivity_grid(ctx)
    linear = frequency_response(model, omega, amplitude, method="linear")
    idf = frequency_response(model, omega, amplitude, method="idf",
                             executor=ctx.executor)
    return model, omega, ratio, linear, idf


def _map_settings(model, omega, ratio):
    return {"model": repr(model),
            "frequency_hz": [float(omega[0] / (2 * np.pi)),
                             float(omega[-1] / (2 * np.pi)), len(omega)],
            "R_over_a_bound": [float(ratio[0]), float(ratio[-1]), len(ratio)]}


@_figure("sensitivity_maps", "Sensitivity maps, linear vs IDF (seed Section 6.4)")
def _sensitivity_maps(ctx):
    from .plots import response_maps_plot, saturation_onset

    model, omega, ratio, linear, idf = _linear_and_idf_maps(ctx)
    onset = saturation_onset(model, omega) / scenarios.ACCEL_BOUND
    cplt = response_maps_plot(
        [linear, idf], ratio, onset=onset, titles=["linear", "IDF"],
        suptitle="Both saturations (|a| <= 5 m/s², |v~| <= 10 m/s), default "
                 "controller: linear vs IDF frequency response")
    entry = {"settings": _map_settings(model, omega, ratio),
             "idf_multivalued_frequencies": int(np.any(idf.multivalued, axis=0).sum()),
             "idf_multivalued_points": int(idf.multivalued.sum()),
             "no_stable_points": int(np.sum(idf.no_stable))}
    return cplt.figure, entry


@_figure("difference_maps", "Linear minus IDF, with the onset of saturation "
                            "(seed Section 6.4)")
def _difference_maps(ctx):
    from .plots import difference_maps_plot, saturation_onset

    model, omega, ratio, linear, idf = _linear_and_idf_maps(ctx)
    onset = saturation_onset(model, omega) / scenarios.ACCEL_BOUND
    cplt = difference_maps_plot(
        linear, idf, ratio, onset=onset,
        suptitle="Frequency-response differences |F|_lin - |F|_IDF and "
                 "angle F_lin - angle F_IDF (both saturations)")
    diff = linear.magnitude - idf.magnitude
    entry = {"settings": _map_settings(model, omega, ratio),
             "max_magnitude_overestimate": float(np.nanmax(diff)),
             "max_phase_difference_deg": float(np.nanmax(np.abs(np.degrees(
                 np.angle(linear.complex / idf.complex)))))}
    return cplt.figure, entry


@_figure("misjudged_string_stability", "Misjudged string stability of the linear "
                                       "method (seed Section 6.5)")
def _misjudged(ctx):
    from .orbits import periodic_orbit_response
    from .response import frequency_response, response_plot

    model, amplitude = scenarios.misjudged_model(), scenarios.misjudged_amplitude()
    n_theory, n_sim = (40, 5) if ctx.quick else (99, 13)
    theory_hz = scenarios.frequency_grid_hz(num=n_theory)
    sim_hz = scenarios.frequency_grid_hz(*scenarios.MISJUDGED_SIMULATION_FREQUENCY_HZ,
                                         num=n_sim)
    theory_w, sim_w = 2 * np.pi * theory_hz, 2 * np.pi * sim_hz
    methods = ("linear", "idf")
    curves = {m: frequency_response(model, theory_w, amplitude, method=m)
              for m in methods}
    at_sim = {m: frequency_response(model, sim_w, amplitude, method=m)
              for m in methods}
    # The seed draws a DF approximation too, although the truck has both
    # limits; our reading of that baseline is undefined with two saturations,
    # so it is drawn for the speed limit alone (the one reached everywhere).
    speed_only = model.replace(accel_limits=(-np.inf, np.inf))
    df_label = "DF approx. (speed limit only)"
    df_curve = frequency_response(speed_only, theory_w, amplitude, method="df_approx")
    df_curve.label = df_label
    at_sim[df_label] = frequency_response(speed_only, sim_w, amplitude,
                                          method="df_approx")
    sim = _simulate(ctx, model, sim_w, amplitude,
                    max_periods=40 if ctx.quick else 300)
    exact = periodic_orbit_response(model, sim_w, amplitude, executor=ctx.executor)
    curves["idf"].label = "IDF"
    drawn = [curves["linear"], curves["idf"], df_curve]
    if sim.converged.any():
        drawn.append(_values_only(sim, sim.converged))
    cplt = response_plot(drawn)
    ax_mag, ax_phase = cplt.axes[0, 0], cplt.axes[1, 0]
    ax_mag.set_yscale("log")
    # Filled diamonds: not to be confused with the crosses of the points
    # where the simulation has no value.
    orbit_style = dict(linestyle="none", marker="D", markersize=5, color="black",
                       zorder=3)
    ax_mag.plot(exact.frequency_hz, exact.magnitude, label="exact periodic orbit",
                **orbit_style)
    ax_phase.plot(exact.frequency_hz, np.degrees(exact.phase), **orbit_style)
    if not sim.converged.all():
        label = ("simulation not periodic within the budget (no value)"
                 if sim.converged.any() else
                 "simulation: not periodic at any point (no value)")
        for ax in (ax_mag, ax_phase):
            _band_below(ax, sim_hz[~sim.converged], label=label)
    cplt.figure.set_size_inches(10, 6.4)
    ax_mag.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize="small")
    slow = exact.max_multiplier[np.isfinite(exact.max_multiplier)]
    if slow.size:
        ax_phase.annotate(
            f"Simulation from rest: not periodic within the budget.\n"
            f"The exact orbits attract only with Floquet multipliers\n"
            f"|mu| = {slow.min():.3f} ... {slow.max():.4f} per period (1: neutral;\n"
            f"speed windup), too slowly to settle.",
            xy=(1.02, 0.5), xycoords="axes fraction", fontsize="small",
            va="center")
    # The verdict over the figure's own grid, and from the first frequency
    # where the limits are reached at every point: the lowest frequencies,
    # where no limit is reached, decide it (README, "The misjudged truck").
    from .response import string_stability

    verdicts = {}
    for label, keep in ((f"{theory_hz[0]:g}-{theory_hz[-1]:g} Hz", theory_hz > 0),
                        (f"{sim_hz[0]:g}-{theory_hz[-1]:g} Hz",
                         theory_hz >= sim_hz[0] - 1e-12)):
        verdict = string_stability(frequency_response(model, theory_w[keep],
                                                      amplitude, method="idf"))
        verdicts[label] = verdict
    lines = [f"IDF over {label}: {'string stable' if v.stable else 'string UNSTABLE'}, "
             f"max |F| = {v.max_magnitude:.3f} at {v.worst_frequency_hz:.3g} Hz"
             for label, v in verdicts.items()]
    ax_mag.annotate("\n".join(lines), xy=(1.02, 0.02), xycoords="axes fraction",
                    fontsize="small", va="bottom")
    cplt.figure.suptitle(
        "Linearly string-unstable truck (tau = 0.4 s, kd = 1, kv = 0.4; |a| <= 1 "
        f"m/s², v~ in [-10, 10] m/s)\nleader R = {amplitude:.2f} m at every "
        "frequency; line: |F| = 1")
    linear_unstable = curves["linear"].magnitude > 1
    entry = {"settings": {"model": repr(model), "R": amplitude,
                          "frequency_hz": [theory_hz[0], theory_hz[-1], n_theory],
                          "simulation_frequency_hz": [sim_hz[0], sim_hz[-1], n_sim]},
             "errors": errors_against(sim, at_sim),
             "errors_against_exact_orbits": errors_against(exact, at_sim),
             "exact_orbit_max_multiplier": exact.max_multiplier,
             "nonconverged_points": int((~sim.converged).sum()),
             "nonconverged_frequencies_hz": sim_hz[~sim.converged].round(4).tolist(),
             "idf_multivalued_frequencies": int(curves["idf"].multivalued.sum()),
             "idf_multivalued_frequencies_at_simulation": int(
                 at_sim["idf"].multivalued.sum()),
             "idf_no_stable_points": int(np.sum(curves["idf"].no_stable)),
             "linear_string_unstable_up_to_hz": float(
                 theory_hz[linear_unstable].max())
             if linear_unstable.any() else None,
             "idf_max_magnitude": float(np.nanmax(curves["idf"].magnitude)),
             "idf_verdicts": {label: str(v) for label, v in verdicts.items()},
             "exact_orbit_max_magnitude": float(np.nanmax(exact.magnitude))}
    return cplt.figure, entry


def _direction_of_travel(ax, locus, *, arrows=4, colour="tab:blue"):
    """Arrows along a closed locus in the direction of increasing theta, and a
    dot at theta = 0, each with a legend entry."""
    from matplotlib.lines import Line2D

    size = len(locus)
    for k in range(arrows):
        i = (size * (2 * k + 1)) // (2 * arrows)
        ax.annotate("", xy=(locus[i + 1].real, locus[i + 1].imag),
                    xytext=(locus[i - 1].real, locus[i - 1].imag),
                    arrowprops=dict(arrowstyle="-|>", color=colour, lw=1.2,
                                    mutation_scale=16, shrinkA=0, shrinkB=0))
    ax.plot(locus[0].real, locus[0].imag, marker="o", color=colour,
            linestyle="none", markersize=5, label="theta = 0")
    ax.add_line(Line2D([], [], color=colour, marker=r"$\rightarrow$",
                       markersize=12, linestyle="none",
                       label="direction of increasing theta"))


@_figure("locus_examples", "Incremental loci: a stable and an unstable candidate "
                           "(seed Section 5.3)")
def _locus_examples(ctx):
    import matplotlib.pyplot as plt

    from .balance import oscillation_candidates
    from .stability import incremental_locus, locus_plot

    model, omega, amplitude = scenarios.jump_resonance()
    candidates = oscillation_candidates(model, omega, amplitude)
    stable = next(c for c in reversed(candidates) if c.stable)
    unstable = next(c for c in candidates if not c.stable)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True)
    theta = np.linspace(0, np.pi, 400 if ctx.quick else 2000)
    for ax, cand, tag in ((axes[0], stable, "(a) stable"),
                          (axes[1], unstable, "(b) unstable")):
        locus_plot(model, cand, ax=ax, theta=theta,
                   title=f"{tag}: B_a = {cand.accel_amplitude:.3g} m/s², "
                         f"winding number {cand.winding_number}")
        _direction_of_travel(ax, incremental_locus(model, cand, theta))
        # below the axes: inside, the legend covers the locus or -1
        ax.get_legend().remove()
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.13), ncols=2,
                  fontsize="small")
    fig.suptitle(f"Open-loop incremental locus T_o(jw; theta), theta in [0, pi]: "
                 f"misjudged truck at {omega / (2 * np.pi):.2g} Hz, R = {amplitude} m")
    entry = {"settings": {"model": repr(model), "frequency_hz": omega / (2 * np.pi),
                          "R": amplitude},
             "candidates": [{"accel_amplitude": c.accel_amplitude,
                             "stable": c.stable, "marginal": c.marginal,
                             "winding_number": c.winding_number,
                             "magnitude": abs(c.response)} for c in candidates]}
    return fig, entry


def _error_grid(ctx, n_quick, n_full):
    """Frequencies [Hz] and R / a_bound of an error map: figure 5's range."""
    n_freq, n_ratio = n_quick if ctx.quick else n_full
    return (np.linspace(*scenarios.SENSITIVITY_FREQUENCY_HZ, n_freq),
            np.linspace(*scenarios.SENSITIVITY_RATIO, n_ratio))


def _error_maps(model, freq, ratio, maps, *, marks, suptitle):
    """Two diverging heat maps (|F| and phase errors) over figure 5's range.

    `maps` is ``[(values, colour-bar label), ...]``; `marks` is a list of
    ``(mask, style, label)`` drawn on both maps. The legend sits below the
    maps, off the cells.
    """
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    from .plots import _heatmap, saturation_onset

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    # the onset on a fine grid, not on the map's (possibly coarse) columns
    fine_hz = np.linspace(*scenarios.SENSITIVITY_FREQUENCY_HZ, 200)
    onset = saturation_onset(model, 2 * np.pi * fine_hz) / scenarios.ACCEL_BOUND
    legend = {}
    for ax, (values, name) in zip(axes, maps, strict=True):
        finite = values[np.isfinite(values)]
        span = max(float(np.abs(finite).max()) if finite.size else 1.0, 1e-9)
        _heatmap(ax, freq, ratio, values, label=name, cmap="RdBu_r",
                 norm=TwoSlopeNorm(0, -span, span))
        ax.plot(fine_hz, onset, color="red", linewidth=1.5,
                label="limits start to be reached (linear loop)")
        for mask, style, label in marks:
            rows, cols = np.nonzero(mask)
            if rows.size:
                ax.plot(freq[cols], ratio[rows], linestyle="none", label=label,
                        clip_on=False, **style)
        ax.set_ylim(*scenarios.SENSITIVITY_RATIO)
        ax.set_xlabel("frequency  [Hz]")
        ax.set_ylabel("R / a_bound  [-]")
        ax.set_title(name.split("  ")[0])
        handles, names = ax.get_legend_handles_labels()
        legend.update(zip(names, handles, strict=True))
    fig.legend(list(legend.values()), list(legend), loc="outside lower center",
               ncols=len(legend), fontsize="small")
    fig.suptitle(suptitle)
    return fig


@_figure("idf_error_map", "Beyond the seed: where the IDF method can be trusted "
                          "(error against simulation)", beyond_seed=True)
def _idf_error_map(ctx):
    from .response import frequency_response

    model = scenarios.default_model(accel=True, velocity=True)
    freq, ratio = _error_grid(ctx, (3, 5), (21, 21))
    omega, amplitude = 2 * np.pi * freq, ratio * scenarios.ACCEL_BOUND
    idf = frequency_response(model, omega, amplitude, method="idf")
    # R = 0 has no F = p / p_lead to simulate (0 / 0); its limit is the
    # linear loop, so that row is compared with the transfer function T.
    simulated = amplitude > 0
    sim = _simulate(ctx, model, omega, amplitude[simulated])
    reference = np.empty(idf.shape, dtype=complex)
    reference[simulated] = sim.complex
    reference[~simulated] = model.linear_frequency_response(omega)
    valid = np.ones(idf.shape, dtype=bool)
    valid[simulated] = sim.converged
    magnitude, phase = _error_values(idf.complex, reference, valid)
    not_periodic = ~valid
    fig = _error_maps(
        model, freq, ratio,
        [(magnitude, "|F|_IDF - |F|_sim  [-]"),
         (phase, "angle F_IDF - angle F_sim  [deg]")],
        marks=[(not_periodic, dict(marker="x", color="black", markersize=5),
                "simulation not periodic: not compared")],
        suptitle="Error of the IDF method against simulation, both saturations, "
                 "default controller\n(row R = 0: the loop is linear there, the IDF "
                 "is compared with its transfer function T)")
    linear_row = _array_errors(reference[~simulated], np.ones(omega.size, bool),
                               idf.complex[~simulated])
    entry = {"settings": {**_map_settings(model, omega, ratio),
                          "simulated_rows": "R / a_bound > 0; R = 0 against T"},
             "errors": errors_against(sim, {"idf": _rows(idf, simulated)}),
             "errors_against_linear_at_R0": {"idf": linear_row},
             "nonconverged_points": int(not_periodic.sum()),
             "idf_multivalued_frequencies": int(np.any(idf.multivalued, axis=0).sum()),
             "idf_multivalued_points": int(idf.multivalued.sum())}
    return fig, entry


def _error_values(theory, reference, keep):
    """``|F| - |F_ref|`` [-] and ``angle(F / F_ref)`` [deg] where `keep`, NaN
    elsewhere (the two maps of `_error_maps`)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        magnitude = np.where(keep, np.abs(theory) - np.abs(reference), np.nan)
        phase = np.where(keep, _wrapped_degrees(np.angle(theory / reference)), np.nan)
    return magnitude, phase


def _rows(response, keep):
    """The rows `keep` (amplitudes) of a 2-D response, as a response."""
    from .response import NonlinearFrequencyResponse

    return NonlinearFrequencyResponse(response.omega, response.amplitude[keep],
                                      response.complex[keep], method=response.method,
                                      label=response.label)


@_figure("idf_error_map_exact", "Beyond the seed: IDF error against exact periodic "
                                "orbits, sensitivity grid", beyond_seed=True)
def _idf_error_map_exact(ctx):
    from .orbits import periodic_orbit_response
    from .response import frequency_response

    model = scenarios.default_model(accel=True, velocity=True)
    freq, ratio = _error_grid(ctx, (11, 11), (41, 41))
    omega, amplitude = 2 * np.pi * freq, ratio * scenarios.ACCEL_BOUND
    idf = frequency_response(model, omega, amplitude, method="idf")
    # like for like: both take their stable solution of least |F|
    exact = periodic_orbit_response(model, omega, amplitude, primary="smallest",
                                    executor=ctx.executor)
    found = np.isfinite(exact.complex)
    # with primary='smallest' a point without a Floquet-stable orbit has no
    # value; tell those with neutral (windup) orbits from those with none
    any_neutral = np.array([[any(o.marginal for o in point or ()) for point in row]
                            for row in exact.candidates], dtype=bool)
    neutral = (found & exact.marginal) | (~found & any_neutral)
    trusted = found & ~exact.marginal
    missing = ~found & ~any_neutral
    magnitude, phase = _error_values(idf.complex, exact.complex, trusted)
    fig = _error_maps(
        model, freq, ratio,
        [(magnitude, "|F|_IDF - |F|_exact  [-]"),
         (phase, "angle F_IDF - angle F_exact  [deg]")],
        marks=[(neutral, dict(marker=".", color="black", markersize=2),
                "only neutral orbits (|mu| = 1, speed windup): not compared"),
               (missing, dict(marker="x", color="black", markersize=4),
                "no stable or neutral orbit found: not compared"),
               (exact.multivalued, dict(marker="o", mfc="none", color="black",
                                        markersize=5), "two stable orbits")],
        suptitle="Error of the IDF method against the exact periodic orbits "
                 "(Floquet-stable, least |F|), both saturations, default controller")
    entry = {"settings": _map_settings(model, omega, ratio),
             "errors_against_exact_orbits": errors_against(_masked(exact, trusted),
                                                           {"idf": idf}),
             "neutral_points": int(neutral.sum()),
             "points_without_orbit": int(missing.sum()),
             "points_with_two_stable_orbits": int(exact.multivalued.sum()),
             "idf_multivalued_frequencies": int(np.any(idf.multivalued, axis=0).sum()),
             "idf_multivalued_points": int(idf.multivalued.sum())}
    return fig, entry


def _masked(response, keep):
    """A copy of `response` whose points outside `keep` count as not converged."""
    from .response import NonlinearFrequencyResponse

    return NonlinearFrequencyResponse(
        response.omega, response.amplitude, np.where(keep, response.complex, np.nan),
        method=response.method, converged=keep)


@_figure("candidates_vs_orbits", "Beyond the seed: DF candidates against exact "
                                 "orbits at a jump resonance", beyond_seed=True)
def _candidates_vs_orbits(ctx):
    import matplotlib.pyplot as plt

    from .balance import oscillation_candidates
    from .orbits import match_candidates, periodic_orbits

    model, omega, amplitude = scenarios.jump_resonance()
    candidates = oscillation_candidates(model, omega, amplitude)
    orbits = periodic_orbits(model, omega, amplitude, candidates=candidates)
    pairs = match_candidates(candidates, orbits)
    period = 2 * np.pi / omega
    t = np.linspace(0, period, 200 if ctx.quick else 400)
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.8), constrained_layout=True)
    colours = ("tab:blue", "tab:red", "tab:green")
    entry_pairs = []
    for (cand, orbit), colour in zip(pairs, colours, strict=False):
        verdict = "stable" if cand.stable else "unstable"
        predicted_p = np.imag(cand.position_phasor * np.exp(1j * omega * t))
        predicted_a = cand.accel_amplitude * np.sin(omega * t + cand.accel_phase)
        label = f"DF: B_a = {cand.accel_amplitude:.2f} m/s², {verdict}"
        axes[0].plot(t, predicted_p, "--", color=colour, label=label)
        axes[1].plot(t, predicted_a, "--", color=colour)
        axes[2].plot(cand.response.real, cand.response.imag, "o", mfc="none",
                     color=colour, markersize=11)
        record = {"accel_amplitude": cand.accel_amplitude, "idf_stable": cand.stable,
                  "F_candidate": [cand.response.real, cand.response.imag]}
        if orbit is not None:
            sig = orbit.trajectory(t)
            floquet = ("Floquet-stable" if orbit.stable else
                       "neutral" if orbit.marginal else "Floquet-unstable")
            olabel = f"exact: max|mu| = {orbit.max_multiplier:.3f}, {floquet}"
            axes[0].plot(t, sig["p"], "-", color=colour, label=olabel)
            axes[1].plot(t, sig["a_cmd"], "-", color=colour)
            axes[2].plot(orbit.response.real, orbit.response.imag, "D",
                         color=colour, markersize=5)
            record.update(floquet_stable=orbit.stable, marginal=orbit.marginal,
                          max_multiplier=orbit.max_multiplier,
                          F_orbit=[orbit.response.real, orbit.response.imag])
        entry_pairs.append(record)
    for limit in (model.accel_saturation.lower, model.accel_saturation.upper):
        axes[1].axhline(limit, color="0.5", linewidth=0.8, linestyle=":")
    axes[0].set_ylabel("follower position p  [m]")
    axes[1].set_ylabel("commanded acceleration a_cmd  [m/s²]")
    for ax in axes[:2]:
        ax.set_xlabel("time in the leader's period  [s]")
        ax.grid(alpha=0.3)
    # the pairs' legend below the panels, where it covers no curve
    fig.legend(*axes[0].get_legend_handles_labels(), loc="outside lower center",
               ncols=3, fontsize="small")
    from matplotlib.lines import Line2D
    axes[2].legend(handles=[
        Line2D([], [], linestyle="none", marker="o", mfc="none", color="0.3",
               markersize=9, label="DF candidate"),
        Line2D([], [], linestyle="none", marker="D", color="0.3", markersize=5,
               label="exact periodic orbit")], fontsize="small", loc="best",
        title="colour: one candidate-orbit pair", title_fontsize="x-small")
    axes[2].set_xlabel("Re F")
    axes[2].set_ylabel("Im F")
    axes[2].grid(alpha=0.3)
    axes[2].set_title("F = p / p_lead (first harmonic)")
    axes[0].set_title("position: DF (dashed) vs exact orbit (solid)")
    axes[1].set_title("a_cmd; dotted: the limits ±1 m/s²")
    fig.suptitle(f"Jump resonance of the misjudged truck at {omega / (2 * np.pi):g} Hz,"
                 f" R = {amplitude} m: three DF candidates and the exact periodic "
                 "orbits")
    entry = {"settings": {"model": repr(model), "frequency_hz": omega / (2 * np.pi),
                          "R": amplitude}, "pairs": entry_pairs}
    return fig, entry


# -- driver -------------------------------------------------------------------

_TABLE_LABELS = {**_LABELS, "df_approx": "DF approx."}


def _rounded(value):
    """`value` (from summary.json) with floats to 4 significant digits."""
    if isinstance(value, float):
        return float(f"{value:.4g}")
    if isinstance(value, list):
        return [_rounded(v) for v in value]
    if isinstance(value, dict):
        return {k: _rounded(v) for k, v in value.items()}
    return value


_ERROR_COLUMNS = ("magnitude_max", "magnitude_median", "phase_max_deg",
                  "phase_median_deg")


def _error_table(key, errors):
    """Markdown lines of one errors dict (method -> errors_against entry)."""
    against = key.removeprefix("errors").removeprefix("_") or "simulation"
    against = against.removeprefix("against_").replace("_", " ")
    if not any(err.get("points") for err in errors.values()):
        return [f"Errors against {against}: none, no point of the {against} has a "
                "value (not periodic / not converged anywhere).", ""]
    lines = [f"Errors against {against}:", "",
             "| method | points | max abs error abs(F) | median abs error abs(F) "
             "| max phase error [deg] | median phase error [deg] |",
             "|---|---|---|---|---|---|"]
    for method, err in errors.items():
        cells = ["n/a" if err.get(k) is None else f"{err[k]:.4g}"
                 for k in _ERROR_COLUMNS]
        name = _TABLE_LABELS.get(method, method)
        lines.append(f"| {name} | {err.get('points', 0)} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _records_table(records):
    """A list of flat-ish dicts as a markdown table (one column per key)."""
    keys = list(dict.fromkeys(k for record in records for k in record))

    def cell(value):
        if isinstance(value, float):
            return f"{value:.4g}"
        if isinstance(value, (list, dict)):
            return json.dumps(_rounded(value))
        return "" if value is None else str(value)

    return (["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
            + ["| " + " | ".join(cell(r.get(k)) for k in keys) + " |"
               for r in records] + [""])


def _markdown(summary):
    """summary.md: every field of summary.json, errors and records as tables."""
    lines = [f"# avsat {summary['version']}: reproduction of the seed's study", "",
             f"Mode: {'quick' if summary['quick'] else 'full'}; "
             f"total time {summary['seconds']:.1f} s.", ""]
    for name, entry in summary["figures"].items():
        lines += [f"## {name}: {entry['title']}", "", f"![{name}]({name}.png)", "",
                  "Settings: `" + json.dumps(entry.get("settings", {})) + "`", ""]
        rest = []
        for key, value in entry.items():
            if key in ("title", "settings"):
                continue
            if key.startswith("errors") and isinstance(value, dict):
                lines += _error_table(key, value)
            elif (isinstance(value, list) and value
                  and all(isinstance(v, dict) for v in value)):
                lines += [f"{key.replace('_', ' ')}:", "", *_records_table(value)]
            elif isinstance(value, float):
                rest.append(f"- {key.replace('_', ' ')}: {value:.4g}")
            elif isinstance(value, (list, dict)):
                rest.append(f"- {key.replace('_', ' ')}: "
                            f"`{json.dumps(_rounded(value))}`")
            else:
                rest.append(f"- {key.replace('_', ' ')}: {value}")
        lines += [*rest, ""]
    return "\n".join(lines)


def check_output_folder(out):
    """Make sure `out` is a folder that files can be written to.

    Creates it (and its parents) if missing, and writes and removes a probe
    file, so that a bad path fails before anything is computed.

    Raises
    ------
    ValueError
        Naming `out`: it exists and is not a folder, or it cannot be created
        or written to.

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from avsat.reproduce import check_output_folder
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     check_output_folder(Path(folder) / "new")
    ...     (Path(folder) / "new").is_dir()
    True
    """
    import tempfile

    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"out {str(path)!r} exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as error:
        raise ValueError(f"out {str(path)!r} cannot be written to: "
                         f"{error.strerror or error}") from None


def reproduce(out, *, quick=False, only=None, pdf=False, log=None, executor=None,
              jobs=None, progress=False):
    """Make the figures of the seed's study under `out`.

    Parameters
    ----------
    out : str or Path
        Output folder; created if missing.
    quick : bool, optional
        Coarser grids and shorter simulations (for smoke tests and CI).
    only : sequence of str, optional
        Names of the figures to make (see `FIGURES`); default all.
    pdf : bool, optional
        Also write PDF files.
    log : callable, optional
        Progress messages; default prints to stderr.
    executor : concurrent.futures.Executor, optional
        Fan grid computations out. By default a process pool of `jobs`
        workers is used for the run.
    jobs : int, optional
        Worker processes when no executor is given (default: the number of
        CPUs; 1 runs everything in this process). Results do not depend on
        it.
    progress : bool, optional
        Also print the count of simulated cases done to stderr.

    Returns
    -------
    dict
        The summary written to ``summary.json``.

    Raises
    ------
    ValueError
        Before anything is computed: an unknown figure name, or an `out`
        that is not a folder that can be written (`check_output_folder`).

    Examples
    --------
    >>> import tempfile
    >>> from pathlib import Path
    >>> from avsat.reproduce import reproduce
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     summary = reproduce(folder, quick=True, only=["df_curves"], log=print)
    ...     sorted(p.name for p in Path(folder).iterdir())
    [df_curves] ...
    ['df_curves.png', 'summary.json', 'summary.md']
    """
    log = log or (lambda message: print(message, file=sys.stderr, flush=True))
    names = list(FIGURES) if only is None else list(only)
    unknown = [n for n in names if n not in FIGURES]
    if unknown:
        raise ValueError(f"unknown figure(s) {unknown}; choose from {list(FIGURES)}")
    check_output_folder(out)
    out = Path(out)
    if executor is None and (jobs or os.cpu_count() or 1) > 1:
        with ProcessPoolExecutor(jobs or os.cpu_count()) as pool:
            return _run(out, names, Context(quick, log, pool, progress), pdf)
    return _run(out, names, Context(quick, log, executor, progress), pdf)


def _run(out, names, ctx, pdf):
    import matplotlib.pyplot as plt

    quick, log = ctx.quick, ctx.log
    summary = {"version": __version__, "quick": quick, "figures": {}}
    start = time.perf_counter()
    for count, name in enumerate(names, 1):
        spec = FIGURES[name]
        tic = time.perf_counter()
        log(f"[{name}] ({count}/{len(names)}) {spec.title} ...")
        fig, entry = spec.function(ctx)
        fig.savefig(out / f"{name}.png", dpi=130, bbox_inches="tight")
        if pdf:
            fig.savefig(out / f"{name}.pdf", bbox_inches="tight")
        plt.close(fig)
        entry = {"title": spec.title, "beyond_seed": spec.beyond_seed, **entry,
                 "seconds": time.perf_counter() - tic}
        summary["figures"][name] = entry
        log(f"[{name}] done in {entry['seconds']:.1f} s")
    summary["seconds"] = time.perf_counter() - start
    summary = _jsonable(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "summary.md").write_text(_markdown(summary) + "\n")
    return summary


# Figures beyond the seed's loop register themselves in FIGURES on import.
from . import reproduce_general as _reproduce_general  # noqa: E402, F401
