"""Figures of `avsat reproduce` beyond the seed's loop: actuator lag and jerk limits.

Registered into `avsat.reproduce.FIGURES` when `avsat.reproduce` is
imported. The figure ``actuator_lag_and_jerk`` asks what a first-order
actuator lag and a jerk limit do to the seed's conclusions, on the
linearly string-stable controller `avsat.scenarios.lagged_model`: maps of
``|F|`` by the linear method, the IDF and the exact periodic orbits (the
orbit reached from rest), with the points where saturation *amplifies*
(``|F_exact| > |T|``), where two stable orbits coexist, and where no stable
periodic orbit exists. Its summary entry tabulates the IDF and bias-aware DF
errors against the exact orbits for lagged, feed-forward, speed-limited and
jerk-limited loops (the README's table).
"""

import numpy as np

from . import scenarios
from .reproduce import _figure, errors_against

__all__ = ["GENERAL_LOOPS", "lag_rows"]

#: Relative margin above which ``|F_exact|`` counts as larger than ``|T|``
#: (the orbits are exact to ~1e-11; this keeps rounding out of the count).
AMPLIFY_MARGIN = 1e-6
#: The jerk limit of the figure's last row [m/s^3].
JERK_LIMITS = (-2.0, 2.0)


def lag_rows():
    """``[(label, model)]``: the rows (lags of `LAG_VALUES`, then a jerk limit)."""
    rows = [(f"tau_a = {lag:g} s", scenarios.lagged_model(lag))
            for lag in scenarios.LAG_VALUES]
    rows.append((f"tau_a = 0.5 s, |j| <= {JERK_LIMITS[1]:g} m/s^3",
                 scenarios.lagged_model(0.5, jerk_limits=JERK_LIMITS)))
    return rows


#: Loops of the error table only (not drawn): ``(label, keyword arguments of
#: `avsat.scenarios.lagged_model`)``.
GENERAL_LOOPS = (
    ("feed-forward 0.3, tau_a = 0.5 s", dict(actuator_lag=0.5, feedforward_gain=0.3)),
    ("tau_a = 0.5 s, v~ in [-6, 4] m/s", dict(actuator_lag=0.5,
                                                velocity_limits=(-6.0, 4.0))),
)


def _grid(ctx):
    n_freq, n_amp = (13, 11) if ctx.quick else (41, 33)
    freq = np.linspace(*scenarios.LAG_MAP_FREQUENCY_HZ, n_freq)
    amplitude = np.linspace(*scenarios.LAG_MAP_AMPLITUDE, n_amp)
    return freq, amplitude


def _maps(ctx, model, omega, amplitude, *, didf=True):
    """Linear, IDF, bias-aware DF (where defined) and exact responses on a grid."""
    from .orbits import periodic_orbit_response
    from .response import frequency_response

    out = {"linear": frequency_response(model, omega, amplitude, method="linear"),
           "idf": frequency_response(model, omega, amplitude, method="idf",
                                     executor=ctx.executor)}
    if didf:
        try:
            out["didf"] = frequency_response(model, omega, amplitude, method="didf",
                                             executor=ctx.executor)
        except ValueError as err:   # a DC balance that does not fix unique biases
            out["didf_undefined"] = str(err)
    out["exact"] = periodic_orbit_response(model, omega, amplitude,
                                           executor=ctx.executor)
    return out


def _classify(maps):
    """Boolean maps: amplifying, |F| > 1 where |T| < 1, coexisting, no orbit."""
    exact, linear = maps["exact"], maps["linear"]
    found = np.isfinite(exact.complex)
    with np.errstate(invalid="ignore"):
        amplifying = found & (exact.magnitude > linear.magnitude * (1 + AMPLIFY_MARGIN))
        misjudged = found & (exact.magnitude > 1) & (linear.magnitude < 1)
    return dict(amplifying=amplifying, misjudged=misjudged,
                coexisting=np.asarray(exact.multivalued, dtype=bool), missing=~found,
                marginal=found & np.asarray(exact.marginal, dtype=bool))


def _errors(maps):
    """Linear, IDF and bias-aware DF errors against the exact orbits.

    Like for like: each method's primary value (the stable candidate of
    least amplitude) against the Floquet-stable orbit of least ``|F|``
    (`avsat.primary_orbit` with ``'smallest'``), at points where that orbit
    is not marginal.
    """
    from .orbits import primary_orbit
    from .response import NonlinearFrequencyResponse

    exact = maps["exact"]
    smallest = np.full(exact.shape, np.nan, dtype=complex)
    for i, row in enumerate(exact.candidates):
        for j, orbits in enumerate(row):
            orbit = primary_orbit(orbits or [], "smallest")
            if orbit is not None and not orbit.marginal:
                smallest[i, j] = orbit.response
    keep = np.isfinite(smallest)
    reference = NonlinearFrequencyResponse(exact.omega, exact.amplitude, smallest,
                                           method="orbit", converged=keep)
    methods = {name: maps[name] for name in ("linear", "idf", "didf") if name in maps}
    out = errors_against(reference, methods)
    if "didf_undefined" in maps:
        out["didf"] = {"points": 0, "undefined": maps["didf_undefined"]}
    return out


def _draw_row(axes, freq, amplitude, maps, marks, norm, label):
    from matplotlib.colors import TwoSlopeNorm

    from .plots import _heatmap

    exact, linear = maps["exact"].magnitude, maps["linear"].magnitude
    panels = (("linear |T|", linear, "viridis", norm, "|F|  [-]"),
              ("IDF |F| (circles: two stable candidates)", maps["idf"].magnitude,
               "viridis", norm, "|F|  [-]"),
              ("exact orbits |F|", exact, "viridis", norm, "|F|  [-]"),
              ("exact |F| - linear |T|", exact - linear, "RdBu_r",
               TwoSlopeNorm(0.0, -0.5, 0.5), "|F| - |T|  [-]"))
    for ax, (title, values, cmap, scale, bar) in zip(axes, panels, strict=True):
        _heatmap(ax, freq, amplitude, values, label=bar, cmap=cmap, norm=scale)
        if cmap == "viridis":
            finite = np.where(np.isfinite(values), values, np.nan)
            if np.nanmin(finite) < 1 < np.nanmax(finite):
                ax.contour(freq, amplitude, finite, levels=[1.0], colors="white",
                           linewidths=1.2)
        ax.set_title(title, fontsize="medium")
        ax.set_xlabel("frequency  [Hz]")
        ax.set_ylabel("R  [m]")
    axes[0].set_ylabel(f"{label}\nR  [m]")
    styles = {
        "amplifying": dict(marker="+", color="black", markersize=5,
                           label="saturation amplifies: |F| > |T|"),
        "coexisting": dict(marker="o", mfc="none", color="tab:orange", markersize=6,
                           markeredgewidth=1.5, label="two stable orbits coexist"),
        "idf_multivalued": dict(marker="o", mfc="none", color="tab:orange",
                                markersize=6, markeredgewidth=1.5,
                                label="two stable orbits coexist"),
        "missing": dict(marker="x", color="black", markersize=4,
                        label="no stable harmonic orbit (grey): period doubling"),
    }
    marks = dict(marks, idf_multivalued=np.asarray(maps["idf"].multivalued, bool))
    for ax, keys in ((axes[1], ("idf_multivalued",)),
                     (axes[2], ("coexisting", "missing")),
                     (axes[3], ("amplifying", "coexisting", "missing"))):
        for key in keys:
            rows, cols = np.nonzero(marks[key])
            if rows.size:   # an empty unclipped line breaks constrained layout
                ax.plot(freq[cols], amplitude[rows], linestyle="none",
                        clip_on=False, **styles[key])


def _count(mask):
    return int(np.count_nonzero(mask))


def _loop_summary(ctx, model, maps, marks):
    """What the summary says of every loop of the figure, drawn or table only."""
    return {"model": repr(model),
            "amplifying_points": _count(marks["amplifying"]),
            "coexisting_points": _count(marks["coexisting"]),
            **_coexistence_seen_by_idf(maps, marks),
            "points_without_stable_orbit": _missing_points(ctx, model, maps,
                                                           marks["missing"]),
            "marginal_points": _count(marks["marginal"]),
            "errors_against_exact_orbits": _errors(maps)}


def _coexistence_seen_by_idf(maps, marks):
    """Where the IDF has two stable candidates, against the exact coexistence."""
    idf = np.asarray(maps["idf"].multivalued, dtype=bool)
    exact = marks["coexisting"]
    return {"idf_coexisting_points": _count(idf),
            "coexisting_points_seen_by_idf": _count(idf & exact)}


#: Points without a stable harmonic orbit simulated per row (quick, full).
SIMULATED_MISSING = (3, 12)


def _missing_points(ctx, model, maps, missing):
    """What the points without a stable harmonic orbit do.

    For each: whether an orbit there loses stability through a real
    multiplier below -1 (period doubling, invisible to the DF's
    forcing-frequency test), and, on a sample, the kind of steady state a
    simulation from rest reaches.
    """
    from .simulate import simulated_frequency_response

    exact = maps["exact"]
    rows, cols = np.nonzero(missing)
    doubling = 0
    for i, j in zip(rows, cols, strict=True):
        orbits = exact.candidates[i][j] or ()
        doubling += any(any(mu.real < -1 and abs(mu.imag) < 1e-9
                            for mu in orbit.floquet_multipliers) for orbit in orbits)
    out = {"points": int(rows.size), "with_period_doubling_orbit": int(doubling)}
    count = SIMULATED_MISSING[0 if ctx.quick else 1]
    if rows.size and count:
        pick = np.linspace(0, rows.size - 1, min(count, rows.size)).astype(int)
        kinds = {}
        for k in pick:
            sim = simulated_frequency_response(
                model, exact.omega[cols[k]:cols[k] + 1], exact.amplitude[rows[k]],
                max_periods=80 if ctx.quick else 400)
            kind = str(sim.kind.ravel()[0])
            order = int(sim.subharmonic_order.ravel()[0])
            label = f"subharmonic of order {order}" if kind == "subharmonic" else kind
            kinds[label] = kinds.get(label, 0) + 1
        out["simulated_from_rest"] = kinds
    return out


@_figure("actuator_lag_and_jerk", "Beyond the seed: what actuator lag and jerk "
                                  "limits do to the seed's conclusions",
         beyond_seed=True)
def _actuator_lag_and_jerk(ctx):
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    freq, amplitude = _grid(ctx)
    omega = 2 * np.pi * freq
    rows = lag_rows()
    fig, axes = plt.subplots(len(rows), 4, figsize=(20, 4.3 * len(rows)),
                             constrained_layout=True, squeeze=False)
    norm = Normalize(0.0, 1.5)
    entry = {"settings": {
        "model": repr(scenarios.lagged_model(0.0)),
        "frequency_hz": [float(freq[0]), float(freq[-1]), len(freq)],
        "R_m": [float(amplitude[0]), float(amplitude[-1]), len(amplitude)],
        "exact": "the orbit reached from rest (periodic_orbit_response, "
                 "primary='rest')",
        "errors": "each method's stable candidate of least amplitude against the "
                  "Floquet-stable exact orbit of least |F|, at points where that "
                  "orbit is not marginal"}, "rows": {}}
    for row_axes, (label, model) in zip(axes, rows, strict=True):
        ctx.log(f"  {label}")
        maps = _maps(ctx, model, omega, amplitude)
        marks = _classify(maps)
        _draw_row(row_axes, freq, amplitude, maps, marks, norm, label)
        excess = maps["exact"].magnitude - maps["linear"].magnitude
        entry["rows"][label] = {
            "max_linear_magnitude": float(np.nanmax(maps["linear"].magnitude)),
            "max_exact_magnitude": float(np.nanmax(maps["exact"].magnitude)),
            "max_exact_minus_linear": float(np.nanmax(excess)),
            "exact_above_one_where_linear_below": _count(marks["misjudged"]),
            **_loop_summary(ctx, model, maps, marks)}
    handles, names = [], []
    for ax in axes[:, 3]:
        more, more_names = ax.get_legend_handles_labels()
        for handle, name in zip(more, more_names, strict=True):
            if name not in names:
                handles.append(handle)
                names.append(name)
    fig.legend(handles, names, loc="outside lower center", ncols=len(names),
               fontsize="small")
    fig.suptitle(
        "kd = 0.8, kv = 1.0, time gap 1.2 s, a in [-3, 2] m/s^2, linearly string "
        "stable (|T| < 1). Past the onset of the limits the exact orbit reached "
        "from rest has |F| > |T|, and with a lag |F| > 1 (white line: |F| = 1);\n"
        "the lag widens the band of coexisting orbits (the IDF predicts them, and "
        "more), and a jerk limit makes the harmonic orbit period-double just past "
        "its onset",
        fontsize="large")
    entry["other_loops"] = {}
    for label, options in GENERAL_LOOPS:
        ctx.log(f"  {label} (table only)")
        model = scenarios.lagged_model(**options)
        maps = _maps(ctx, model, omega, amplitude)
        marks = _classify(maps)
        entry["other_loops"][label] = _loop_summary(ctx, model, maps, marks)
    return fig, entry
