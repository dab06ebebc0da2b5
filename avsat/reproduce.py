"""Regenerate the seed's study: every figure, plus a summary of the errors.

`reproduce` runs the registered figures in order, writes ``<name>.png`` (and
``.pdf`` on request) under the output folder, and writes ``summary.json``
and ``summary.md`` with each figure's settings and, where a simulation is
drawn, the max and median error of every theoretical method against it.
The settings come from `avsat.scenarios`; ``quick=True`` uses coarser grids.
"""

import json
import sys
import time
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


# -- figures ------------------------------------------------------------------

@_figure("df_curves", "DF of symmetric acceleration saturation (seed Section 3.2)")
def _df_curves(ctx):
    from .plots import df_curves_plot

    bounds = scenarios.DF_CURVE_BOUNDS
    cplt = df_curves_plot(bounds, num=200 if ctx.quick else 600,
                          title="Seed Fig. DF: symmetric acceleration saturation")
    return cplt.figure, {"settings": {"a_max": list(bounds)}}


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


def reproduce(out, *, quick=False, only=None, pdf=False, log=None, executor=None):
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
        Fan grid computations out.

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
    import matplotlib.pyplot as plt

    log = log or (lambda message: print(message, file=sys.stderr, flush=True))
    names = list(FIGURES) if only is None else list(only)
    unknown = [n for n in names if n not in FIGURES]
    if unknown:
        raise ValueError(f"unknown figure(s) {unknown}; choose from {list(FIGURES)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = Context(quick=quick, log=log, executor=executor)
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
