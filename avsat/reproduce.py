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

__all__ = ["FIGURES", "reproduce"]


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
    ref = reference.complex
    valid = np.isfinite(ref)
    if reference.converged is not None:
        valid &= reference.converged
    out = {}
    for name, resp in responses.items():
        ok = valid & np.isfinite(resp.complex)
        mag = np.abs(np.abs(resp.complex[ok]) - np.abs(ref[ok]))
        phase = np.abs(_wrapped_degrees(np.angle(resp.complex[ok] / ref[ok])))
        out[name] = {"points": int(ok.sum())}
        if ok.any():
            out[name].update(magnitude_max=float(mag.max()),
                             magnitude_median=float(np.median(mag)),
                             phase_max_deg=float(phase.max()),
                             phase_median_deg=float(np.median(phase)))
    return out


_LABELS = {"linear": "linear", "idf": "IDF", "didf": "bias-aware DF"}


def _simulate(ctx, model, omega, amplitude, **options):
    from .simulate import simulated_frequency_response

    # Quick mode settles to 1e-4 instead of 1e-5: plenty for a figure.
    options.setdefault("max_periods", 80 if ctx.quick else 400)
    options.setdefault("rtol", 1e-4 if ctx.quick else 1e-5)
    return simulated_frequency_response(model, omega, amplitude,
                                        executor=ctx.executor,
                                        progress=ctx.progress, **options)


def _panel_figure(ctx, model, amplitudes, labels, *, methods, title):
    """Four panels (magnitude over phase) of one saturation case."""
    import matplotlib.pyplot as plt

    from .response import frequency_response, response_plot

    n_theory, n_sim = (40, 4) if ctx.quick else (99, 21)
    theory_w = 2 * np.pi * np.linspace(0.01, 0.5, n_theory)
    sim_w = 2 * np.pi * np.linspace(0.01, 0.5, n_sim)
    amplitudes = np.asarray(amplitudes, dtype=float)
    curves = {m: frequency_response(model, theory_w, amplitudes, method=m)
              for m in methods}
    at_sim = {m: frequency_response(model, sim_w, amplitudes, method=m)
              for m in methods}
    sim = _simulate(ctx, model, sim_w, amplitudes)
    for method, curve in curves.items():
        curve.label = _LABELS.get(method, curve.label)
    fig, axes = plt.subplots(2, len(amplitudes), figsize=(4.2 * len(amplitudes), 6.4),
                             sharex=True, constrained_layout=True)
    legend = {}
    for j, label in enumerate(labels):
        response_plot([curves[m] for m in methods] + [sim], amplitude_index=j,
                      axes=[axes[0, j], axes[1, j]], threshold=False)
        axes[0, j].set_title(f"({'abcd'[j]}) {label}\nR = {amplitudes[j]:g} m",
                             fontsize="medium")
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
                          "frequency_hz": [0.01, 0.5, n_theory],
                          "simulation_frequency_hz": [0.01, 0.5, n_sim]},
             "errors": errors_against(sim, at_sim),
             "nonconverged_points": int((~sim.converged).sum()),
             "multivalued_frequencies": int(np.any(
                 at_sim["idf"].multivalued, axis=0).sum()) if "idf" in at_sim else 0}
    return fig, entry


# -- figures ------------------------------------------------------------------

@_figure("df_curves", "DF of symmetric acceleration saturation (seed Section 3.2)")
def _df_curves(ctx):
    from .plots import df_curves_plot

    bounds = scenarios.DF_CURVE_BOUNDS
    cplt = df_curves_plot(bounds, num=200 if ctx.quick else 600,
                          title="Seed Fig. DF: symmetric acceleration saturation")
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
    return _panel_figure(
        ctx, scenarios.default_model(accel=True, velocity=True),
        [a * scenarios.ACCEL_BOUND for a, _ in ratios],
        [f"R/a_bound = {a:g}, R/v~_bound = {v:g}" for a, v in ratios],
        methods=("linear", "idf"),
        title="Both saturations, default controller: linear, IDF and simulation")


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
             "multivalued_frequencies": int(np.any(idf.multivalued, axis=0).sum()),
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
    from .response import frequency_response, response_plot

    model, amplitude = scenarios.misjudged_model(), scenarios.misjudged_amplitude()
    n_theory, n_sim = (40, 5) if ctx.quick else (99, 13)
    theory_w = 2 * np.pi * np.linspace(0.01, 0.5, n_theory)
    sim_w = 2 * np.pi * np.linspace(0.02, 0.5, n_sim)
    methods = ("linear", "idf")
    curves = {m: frequency_response(model, theory_w, amplitude, method=m)
              for m in methods}
    at_sim = {m: frequency_response(model, sim_w, amplitude, method=m)
              for m in methods}
    # The seed draws a DF approximation too, although the truck has both
    # limits; our reading of that baseline is undefined with two saturations,
    # so it is drawn for the speed limit alone (the one reached everywhere).
    speed_only = model.replace(accel_limits=(-np.inf, np.inf))
    df_curve = frequency_response(speed_only, theory_w, amplitude,
                                  method="df_approx")
    df_curve.label = "DF approx. (speed limit only)"
    sim = _simulate(ctx, model, sim_w, amplitude,
                    max_periods=40 if ctx.quick else 300)
    from .orbits import periodic_orbit_response

    exact = periodic_orbit_response(model, sim_w, amplitude, executor=ctx.executor)
    exact.label = "exact periodic orbit"
    curves["idf"].label = "IDF"
    cplt = response_plot([curves["linear"], curves["idf"], df_curve, sim, exact])
    cplt.axes[0, 0].set_yscale("log")
    cplt.figure.set_size_inches(10, 6.4)
    cplt.axes[0, 0].legend(loc="upper left", bbox_to_anchor=(1.02, 1.0),
                           fontsize="small")
    slow = exact.max_multiplier[np.isfinite(exact.max_multiplier)]
    if slow.size:
        cplt.axes[1, 0].annotate(
            f"Simulation from rest: not periodic within the budget.\n"
            f"The exact orbits attract only with Floquet multipliers\n"
            f"|mu| = {slow.min():.3f} ... {slow.max():.4f} per period (1: neutral;\n"
            f"speed windup), too slowly to settle.",
            xy=(1.02, 0.5), xycoords="axes fraction", fontsize="small",
            va="center")
    cplt.figure.suptitle(
        "Linearly string-unstable truck (tau = 0.4 s, kd = 1, kv = 0.4; |a| <= 1 "
        f"m/s², v~ in [-10, 10] m/s)\nleader R = {amplitude:.2f} m at every "
        "frequency; line: |F| = 1")
    linear_unstable = curves["linear"].magnitude > 1
    entry = {"settings": {"model": repr(model), "R": amplitude,
                          "simulation_frequency_hz": [0.02, 0.5, n_sim]},
             "errors": errors_against(sim, at_sim),
             "errors_against_exact_orbits": errors_against(exact, at_sim),
             "exact_orbit_max_multiplier": exact.max_multiplier,
             "nonconverged_points": int((~sim.converged).sum()),
             "nonconverged_frequencies_hz": (sim_w[~sim.converged]
                                             / (2 * np.pi)).round(4).tolist(),
             "linear_string_unstable_up_to_hz": float(
                 theory_w[linear_unstable].max() / (2 * np.pi))
             if linear_unstable.any() else None,
             "idf_max_magnitude": float(np.nanmax(curves["idf"].magnitude)),
             "exact_orbit_max_magnitude": float(np.nanmax(exact.magnitude))}
    return cplt.figure, entry


@_figure("locus_examples", "Incremental loci: a stable and an unstable candidate "
                           "(seed Section 5.3)")
def _locus_examples(ctx):
    import matplotlib.pyplot as plt

    from .balance import oscillation_candidates
    from .stability import locus_plot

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
    fig.suptitle(f"Open-loop incremental locus T_o(jw; theta), theta in [0, pi]: "
                 f"misjudged truck at {omega / (2 * np.pi):.2g} Hz, R = {amplitude} m")
    entry = {"settings": {"model": repr(model), "frequency_hz": omega / (2 * np.pi),
                          "R": amplitude},
             "candidates": [{"accel_amplitude": c.accel_amplitude,
                             "stable": c.stable, "marginal": c.marginal,
                             "winding_number": c.winding_number,
                             "magnitude": abs(c.response)} for c in candidates]}
    return fig, entry


@_figure("idf_error_map", "Beyond the seed: where the IDF method can be trusted "
                          "(error against simulation)", beyond_seed=True)
def _idf_error_map(ctx):
    import matplotlib.pyplot as plt

    from .plots import _heatmap, saturation_onset
    from .response import frequency_response

    model = scenarios.default_model(accel=True, velocity=True)
    n_freq, n_ratio = (4, 4) if ctx.quick else (21, 21)
    freq = np.linspace(*scenarios.SENSITIVITY_FREQUENCY_HZ, n_freq)
    ratio = np.linspace(0.5, scenarios.SENSITIVITY_RATIO[1], n_ratio)
    omega, amplitude = 2 * np.pi * freq, ratio * scenarios.ACCEL_BOUND
    idf = frequency_response(model, omega, amplitude, method="idf")
    sim = _simulate(ctx, model, omega, amplitude)
    magnitude = np.where(sim.converged, idf.magnitude - sim.magnitude, np.nan)
    with np.errstate(invalid="ignore"):
        phase = np.where(sim.converged,
                         _wrapped_degrees(np.angle(idf.complex / sim.complex)), np.nan)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3), constrained_layout=True)
    onset = saturation_onset(model, omega) / scenarios.ACCEL_BOUND
    from matplotlib.colors import TwoSlopeNorm
    for ax, values, name in ((axes[0], magnitude, "|F|_IDF - |F|_sim  [-]"),
                             (axes[1], phase, "angle F_IDF - angle F_sim  [deg]")):
        finite = values[np.isfinite(values)]
        span = max(float(np.abs(finite).max()) if finite.size else 1.0, 1e-9)
        _heatmap(ax, freq, ratio, values, label=name, cmap="RdBu_r",
                 norm=TwoSlopeNorm(0, -span, span))
        ax.plot(freq, onset, color="red", linewidth=1.5,
                label="limits start to be reached")
        bad = ~sim.converged
        if bad.any():
            rows, cols = np.nonzero(bad)
            ax.plot(freq[cols], ratio[rows], "kx", markersize=5,
                    label="simulation not periodic")
        ax.set_ylim(ratio[0] - (ratio[1] - ratio[0]) / 2,
                    ratio[-1] + (ratio[1] - ratio[0]) / 2)
        ax.set_xlabel("frequency  [Hz]")
        ax.set_ylabel("R / a_bound  [-]")
        ax.set_title(name.split("  ")[0])
    axes[0].legend(loc="upper right", fontsize="small")
    fig.suptitle("Error of the IDF method against simulation, both saturations, "
                 "default controller")
    entry = {"settings": _map_settings(model, omega, ratio),
             "errors": errors_against(sim, {"idf": idf}),
             "nonconverged_points": int((~sim.converged).sum()),
             "multivalued_frequencies": int(np.any(idf.multivalued, axis=0).sum())}
    return fig, entry


@_figure("idf_error_map_exact", "Beyond the seed: IDF error against exact periodic "
                                "orbits, sensitivity grid", beyond_seed=True)
def _idf_error_map_exact(ctx):
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    from .orbits import periodic_orbit_response
    from .plots import _heatmap, saturation_onset
    from .response import frequency_response

    model = scenarios.default_model(accel=True, velocity=True)
    n = 11 if ctx.quick else 41
    freq = np.linspace(*scenarios.SENSITIVITY_FREQUENCY_HZ, n)
    ratio = np.linspace(*scenarios.SENSITIVITY_RATIO, n)
    omega, amplitude = 2 * np.pi * freq, ratio * scenarios.ACCEL_BOUND
    idf = frequency_response(model, omega, amplitude, method="idf")
    # like for like: both take their stable solution of least |F|
    exact = periodic_orbit_response(model, omega, amplitude, primary="smallest",
                                    executor=ctx.executor)
    trusted = np.isfinite(exact.complex) & ~exact.marginal
    magnitude = np.where(trusted, idf.magnitude - exact.magnitude, np.nan)
    with np.errstate(invalid="ignore"):
        phase = np.where(trusted, _wrapped_degrees(np.angle(idf.complex
                                                            / exact.complex)), np.nan)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.3), constrained_layout=True)
    onset = saturation_onset(model, omega) / scenarios.ACCEL_BOUND
    for ax, values, name in ((axes[0], magnitude, "|F|_IDF - |F|_exact  [-]"),
                             (axes[1], phase, "angle F_IDF - angle F_exact  [deg]")):
        finite = values[np.isfinite(values)]
        span = max(float(np.abs(finite).max()) if finite.size else 1.0, 1e-9)
        _heatmap(ax, freq, ratio, values, label=name, cmap="RdBu_r",
                 norm=TwoSlopeNorm(0, -span, span))
        ax.plot(freq, onset, color="red", linewidth=1.5,
                label="limits start to be reached")
        rows, cols = np.nonzero(~trusted)
        ax.plot(freq[cols], ratio[rows], "k.", markersize=2,
                label="no Floquet-stable orbit, only neutral ones\n"
                      "(|mu| = 1, speed windup): not compared")
        rows, cols = np.nonzero(exact.multivalued)
        ax.plot(freq[cols], ratio[rows], "o", mfc="none", color="black",
                markersize=5, label="two stable orbits")
        ax.set_ylim(ratio[0], ratio[-1])
        ax.set_xlabel("frequency  [Hz]")
        ax.set_ylabel("R / a_bound  [-]")
        ax.set_title(name.split("  ")[0])
    axes[0].legend(loc="upper right", fontsize="small")
    fig.suptitle("Error of the IDF method against the exact periodic orbits "
                 "(Floquet-stable, least |F|), both saturations")
    entry = {"settings": _map_settings(model, omega, ratio),
             "errors": errors_against(_masked(exact, trusted), {"idf": idf}),
             "neutral_points": int((~trusted).sum()),
             "points_with_two_stable_orbits": int(exact.multivalued.sum()),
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
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.4), constrained_layout=True)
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
                     color=colour, markersize=9, label=label)
        record = {"accel_amplitude": cand.accel_amplitude, "idf_stable": cand.stable,
                  "F_candidate": [cand.response.real, cand.response.imag]}
        if orbit is not None:
            sig = orbit.trajectory(t)
            floquet = ("Floquet-stable" if orbit.stable else
                       "neutral" if orbit.marginal else "Floquet-unstable")
            olabel = f"exact: max|mu| = {orbit.max_multiplier:.3f}, {floquet}"
            axes[0].plot(t, sig["p"], "-", color=colour, label=olabel)
            axes[1].plot(t, sig["a_cmd"], "-", color=colour)
            axes[2].plot(orbit.response.real, orbit.response.imag, "x",
                         color=colour, markersize=9, label=olabel)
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
    axes[0].legend(fontsize="x-small", loc="lower left")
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

def _markdown(summary):
    lines = [f"# avsat {summary['version']}: reproduction of the seed's study", "",
             f"Mode: {'quick' if summary['quick'] else 'full'}; "
             f"total time {summary['seconds']:.1f} s.", ""]
    for name, entry in summary["figures"].items():
        lines += [f"## {name}: {entry['title']}", "",
                  f"![{name}]({name}.png)", "",
                  "Settings: `" + json.dumps(entry.get("settings", {})) + "`", ""]
        errors = entry.get("errors")
        if errors:
            lines += ["| method | max abs error abs(F) | median abs error abs(F) "
                      "| max phase error [deg] | median phase error [deg] |",
                      "|---|---|---|---|---|"]
            for method, err in errors.items():
                cells = [err.get(k) for k in ("magnitude_max", "magnitude_median",
                                              "phase_max_deg", "phase_median_deg")]
                lines.append(f"| {method} | " + " | ".join(
                    "n/a" if c is None else f"{c:.4g}" for c in cells) + " |")
            lines.append("")
        for key in ("multivalued_frequencies", "nonconverged_points"):
            if key in entry:
                lines.append(f"- {key.replace('_', ' ')}: {entry[key]}")
        if any(k in entry for k in ("multivalued_frequencies", "nonconverged_points")):
            lines.append("")
    return "\n".join(lines)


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

    Examples
    --------
    >>> import tempfile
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
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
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
