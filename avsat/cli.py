"""The ``avsat`` command.

Subcommands: ``df`` (tables of the saturation DFs and the linear response),
``response`` (one vehicle's frequency response by several methods),
``platoon`` (the amplitude along a string of vehicles) and ``reproduce``
(every figure of the seed's study).

The loop
--------
``df`` and ``response`` analyse one loop, and ``platoon`` may take one:

* a named scenario (``control``, ``state``, ``both``, ``misjudged``; the
  default is ``both``, the seed's default model with both limits);
* ``--model FILE.py:NAME``: your own loop, the object NAME in FILE.py (a
  `SaturatedLoop` or `CarFollowingModel`, or a function of no arguments
  returning one). The file is run as a module;
* loop flags (``--kd --kv --time-gap --accel-limits LO HI --velocity-limits
  LO HI --speed-limits VMIN VMAX --equilibrium-speed VE --delay
  --actuator-lag --feedforward --jerk-limits LO HI``). They change the
  parameters of the scenario's model, or of a `CarFollowingModel` loaded
  with ``--model``, through `CarFollowingModel.replace`; every other
  parameter keeps the scenario's value (so ``avsat response control
  --actuator-lag 0.5`` is the 'control' scenario with a lag). A limit may be
  ``inf`` or ``-inf`` (no limit). A general `SaturatedLoop` has no such
  parameters: edit its file instead.

With ``--model`` there is no scenario and so no default leader amplitude:
``response`` needs ``--amplitude``.

Errors and exit codes
---------------------
Input that cannot be used gets one line, ``avsat <command>: error: ...``,
on stderr and exit status 2, before anything is computed where it can be
checked beforehand: numbers out of range or beyond the budgets below, an
output path that cannot be written, a model file that does not load, a
method not defined for the loop. A method that refuses the loop while it
runs (the library raises `ValueError` or `NotImplementedError` for
settings it does not support, e.g. ``'df_approx'`` with both limits
finite) gets the same one line; the library raises `ValueError` only for
its documented refusals, so catching it there does not hide bugs. For a
general `SaturatedLoop` an AttributeError counts as a refusal too ("not
available for this loop yet"): methods not yet written for any loop read the
seed model's attributes. Any other exception is a bug and keeps its
traceback. Set ``AVSAT_TRACEBACK=1`` to
see the traceback of a refusal too.

Budgets: at most `MAX_FREQUENCIES` frequencies for ``response`` and
``platoon``, `MAX_TABLE_POINTS` rows per table of ``df``, frequencies in
`FREQUENCY_RANGE_HZ`, leader amplitudes up to `MAX_AMPLITUDE`, amplitude
ratios up to `MAX_RATIO`, simulations of 8 to `MAX_PERIODS` periods, at most
`MAX_JOBS` worker processes, loop flags of at most `MAX_LOOP_VALUE` in
magnitude (or infinite limits). The library itself has no such limits.

Progress of the long steps (simulations, sweeps, exact orbits, platoon
simulations) goes to stderr; ``--quiet`` silences it.

Examples
--------
>>> import io
>>> from avsat.cli import main
>>> out = io.StringIO()
>>> main(["df", "--amplitudes", "2", "--frequencies", "2"], out=out)
0
>>> "accel saturation, limits [-5, 5] m/s^2" in out.getvalue()
True
"""

import math
import sys

import numpy as np

from . import __version__, scenarios
from .cli_support import (
    _RESPONSE_SCENARIOS,
    FREQUENCY_RANGE_HZ,
    MAX_AMPLITUDE,
    MAX_FREQUENCIES,
    MAX_JOBS,
    MAX_LOOP_VALUE,
    MAX_PERIODS,
    MAX_RATIO,
    MAX_TABLE_POINTS,
    UsageError,
    _add_loop_arguments,
    _amplitude,
    _bounded,
    _count,
    _flag_changes,
    _flag_names,
    _frequencies,
    _frequency,
    _frequency_count,
    _integer,
    _jobs,
    _loop,
    _max_periods,
    _no_value_reason,
    _Parser,
    _plot_path,
    _pool,
    _progress_bar,
    _Refusal,
    _run,
    _save,
    _verdict_line,
    _with_progress,
    load_model,
)
from .progress import CountingExecutor

__all__ = ["FREQUENCY_RANGE_HZ", "MAX_AMPLITUDE", "MAX_FREQUENCIES", "MAX_JOBS",
           "MAX_LOOP_VALUE", "MAX_PERIODS", "MAX_RATIO", "MAX_TABLE_POINTS",
           "UsageError", "build_parser", "load_model", "main"]

# -- the commands ----------------------------------------------------------------

def _saturation_tables(model):
    """(label, Saturation, unit) of each bounded saturation of the loop."""
    from .model import CarFollowingModel

    if isinstance(model, CarFollowingModel):
        named = (("accel", model.accel_saturation, "m/s^2"),
                 ("velocity", model.velocity_saturation, "m/s"),
                 ("jerk", model.jerk_saturation, "m/s^3"))
    else:
        named = tuple((f"{block.name} ({block.input})", block.saturation, "")
                      for block in model.saturation_blocks)
    return [(label, sat, unit) for label, sat, unit in named if sat.is_bounded]


def _df_command(args, out):
    model, label, _ = _loop(args)
    freq = _frequencies(args)
    tables = _saturation_tables(model)
    for name, sat, _ in tables:
        if not math.isfinite(args.max_ratio * sat.linear_amplitude):
            raise UsageError(f"--max-ratio {args.max_ratio:g} times the "
                             f"{name} bound overflows")
    response = _run("linear response", model.linear_frequency_response,
                    2 * np.pi * freq, model=model)
    if args.model is None and args.scenario is None and not _flag_changes(args):
        print(f"# avsat {__version__}: seed default model {model!r}", file=out)
    else:
        print(f"# avsat {__version__}: {label}, {model!r}", file=out)
    print("\n## Describing functions N(B) against input amplitude B", file=out)
    if not tables:
        print("\nno saturation of this loop has a finite limit: it is linear",
              file=out)
    for name, sat, unit in tables:
        amplitudes = np.linspace(0, args.max_ratio * sat.linear_amplitude,
                                 args.amplitudes)
        unit_text = f" {unit}" if unit else ""
        print(f"\n{name} saturation, limits [{sat.lower:g}, {sat.upper:g}]{unit_text}",
              file=out)
        print(f"{'B [' + (unit or '-') + ']':>14} {'B/bound':>8} {'N(B)':>9} "
              f"{'dN/dB':>10} {'regime':>7}", file=out)
        for amp, gain, slope, regime in zip(
                amplitudes, sat.describing_function(amplitudes),
                sat.describing_function_derivative(amplitudes),
                sat.regime(amplitudes), strict=True):
            print(f"{amp:14.3f} {amp / sat.linear_amplitude:8.3f} {gain:9.5f} "
                  f"{slope:10.5f} {regime:>7}", file=out)
    print("\n## Linear frequency response T(jw) = p / p_lead (no limits)", file=out)
    print(f"{'f [Hz]':>8} {'w [rad/s]':>10} {'|T|':>9} {'angle T [deg]':>14}",
          file=out)
    phase = np.degrees(np.unwrap(np.angle(response)))
    for f, value, ph in zip(freq, response, phase, strict=True):
        print(f"{f:8.3f} {2 * np.pi * f:10.4f} {abs(value):9.5f} {ph:14.3f}",
              file=out)
    return 0


def _reproduce_command(args, out):
    from .reproduce import check_output_folder, reproduce

    try:
        check_output_folder(args.out)
    except ValueError as error:
        raise UsageError(f"--{error}") from None
    log = (lambda message: None) if args.quiet else None
    summary = reproduce(args.out, quick=args.quick, only=args.only, pdf=args.pdf,
                        jobs=args.jobs, progress=not args.quiet, log=log)
    print(f"wrote {len(summary['figures'])} figure(s), summary.json and summary.md "
          f"to {args.out} in {summary['seconds']:.1f} s", file=out)
    return 0


#: Methods of `avsat response` other than `frequency_response`'s, slowest last.
_SLOW_METHODS = ("orbit", "simulation")


def _response_methods(args):
    """The methods in the order they run: the analytic ones first (in the
    order asked), then the exact orbits, then simulation, so that a refusal
    comes before the long runs."""
    methods = list(dict.fromkeys(args.methods))
    return ([m for m in methods if m not in _SLOW_METHODS]
            + [m for m in _SLOW_METHODS if m in methods])


def _check_methods_defined(model, methods):
    """Refuse 'df_approx' before computing where it is undefined."""
    from .model import CarFollowingModel

    if "df_approx" not in methods or not isinstance(model, CarFollowingModel):
        return
    if model.accel_saturation.is_bounded and model.velocity_saturation.is_bounded:
        from .response import METHODS

        others = [m for m in (*METHODS, "orbit", "simulation") if m != "df_approx"]
        raise UsageError(
            f"--methods df_approx is undefined when both the acceleration and the "
            f"speed limits are finite (the seed excludes this case); for this loop "
            f"use {', '.join(others)}")


def _response_command(args, out):
    from .orbits import periodic_orbit_response
    from .response import frequency_response
    from .simulate import frequency_sweep, simulated_frequency_response

    model, label, default_amplitude = _loop(args)
    if args.amplitude is None and default_amplitude is None:
        raise UsageError("--amplitude R [m] is needed with --model (your loop has "
                         "no scenario, so no default leader amplitude)")
    amplitude = default_amplitude if args.amplitude is None else args.amplitude
    freq = _frequencies(args)
    omega = 2 * np.pi * freq
    _check_methods_defined(model, args.methods)
    plot = _plot_path(args.plot) if args.plot else None
    quiet = args.quiet
    pool = _pool(args.jobs)
    results = {}
    steps = _response_methods(args) + [f"sweep {d}" for d in args.sweep or ()]
    bar = _progress_bar(quiet or len(steps) < 2, len(steps), "avsat response")
    try:
        for step in steps:
            bar.set_description(f"avsat response: {step}")
            if step == "simulation":
                results[step] = _run(
                    "simulation", simulated_frequency_response, model, omega,
                    amplitude, model=model, backend=args.backend,
                    max_periods=args.max_periods, executor=pool,
                    **_with_progress(simulated_frequency_response, quiet, {}))
            elif step == "orbit":
                results[step] = _run_orbits(periodic_orbit_response, model, omega,
                                            amplitude, pool, quiet)
            elif step.startswith("sweep "):
                direction = step.split()[1]
                # one sweep is sequential in frequency: nothing to fan out
                results[step] = _run(
                    step, frequency_sweep, model, omega, amplitude, direction,
                    model=model, backend=args.backend, max_periods=args.max_periods,
                    **_with_progress(frequency_sweep, quiet, {}))
            else:
                results[step] = _run(step, frequency_response, model, omega,
                                     amplitude, model=model, method=step,
                                     executor=pool)
            bar.update()
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown()
    order = [*dict.fromkeys(args.methods), *(f"sweep {d}" for d in args.sweep or ())]
    results = {name: results[name] for name in order}
    print(f"# avsat {__version__}: {label}, {model!r}, R = {amplitude:g} m", file=out)
    header = f"{'f [Hz]':>8}" + "".join(f" {m + ' |F|':>16} {'deg':>8}"
                                        for m in results)
    if "simulation" in results:
        header += f" {'simulation kind':>16}"
    print(header, file=out)
    for i, f in enumerate(freq):
        row = f"{f:8.3f}"
        for resp in results.values():
            value = resp.complex[i]
            row += (f" {abs(value):16.5f} {np.degrees(resp.phase[i]):8.2f}"
                    if np.isfinite(value) else f" {'n/a':>16} {'':>8}")
        if "simulation" in results:
            row += f" {results['simulation'].kind[i]:>16}"
        print(row, file=out)
    for name, resp in results.items():
        print(_verdict_line(name, resp), file=out)
    if plot is not None:
        responses = list(results.values())
        cplt = responses[0].plot(*responses[1:])
        cplt.figure.suptitle(f"avsat response: {label}, R = {amplitude:g} m",
                             fontsize="medium")
        _save(cplt.figure, plot, out, dpi=130, bbox_inches="tight")
    return 0


def _run_orbits(function, model, omega, amplitude, pool, quiet):
    """Exact orbits, frequency by frequency on a bar (same values as one call)."""
    options = _with_progress(function, quiet, {})
    if "progress" in options or quiet:
        return _run("orbit", function, model, omega, amplitude, model=model,
                    executor=pool, **options)
    bar = _progress_bar(quiet, omega.size, "avsat response: orbit", unit="freq")
    try:
        executor = CountingExecutor(pool, bar)
        return _run("orbit", function, model, omega, amplitude, model=model,
                    executor=executor, chunk_size=1 if pool is None else None)
    finally:
        bar.close()


def _platoon(args):
    """(platoon, omega, amplitude, label) from a scenario or --model."""
    from .model import CarFollowingModel
    from .platoon import Platoon

    changes = _flag_changes(args)
    if args.model is not None:
        if args.scenario is not None:
            raise UsageError(f"give a scenario or --model, not both "
                             f"(got {args.scenario!r} and --model {args.model})")
        if args.amplitude is None:
            raise UsageError("--amplitude R [m] is needed with --model")
        model, label, _ = _loop(args)
        omega = 2 * np.pi * _frequencies(args)
        return (Platoon([model] * args.vehicles, name="model"), omega,
                args.amplitude, f"{args.vehicles} x {label}")
    if args.scenario is None:
        raise UsageError("name a platoon scenario (truck, unstable, mixed) or "
                         "give --model FILE.py:NAME")
    for option in ("amplitude", "fmin", "fmax"):
        if getattr(args, option) is not None:
            raise UsageError(f"--{option} goes with --model; the scenario "
                             f"{args.scenario!r} sets its own")
    quick = {"truck": 6, "unstable": 5, "mixed": 6}
    num = args.frequencies or (quick[args.scenario] if args.quick else None)
    platoon, omega, amplitude = scenarios.platoon_scenario(args.scenario, num=num)
    label = f"platoon scenario {args.scenario!r}"
    if changes:
        models = []
        for model in platoon.models:
            if not isinstance(model, CarFollowingModel):
                raise UsageError("loop flags change CarFollowingModel vehicles only")
            try:
                models.append(model.replace(**changes))
            except (TypeError, ValueError) as error:
                raise UsageError(f"loop flags: {error}") from None
        platoon = Platoon(models, name=platoon.name)
        label += " with " + ", ".join(_flag_names(args)) + " on every vehicle"
    return platoon, omega, amplitude, label


def _platoon_command(args, out):
    from .platoon_response import profile_plot, profile_table

    platoon, omega, amplitude, label = _platoon(args)
    for model in platoon.models:
        _check_methods_defined(model, args.methods)
    plot = _plot_path(args.plot) if args.plot else None
    sim_options = {"max_periods": args.max_periods}
    if args.quick:
        sim_options.update(steps_per_period=64, rtol=1e-4)
    quiet = args.quiet
    pool = _pool(args.jobs)
    profiles = {}
    methods = sorted(dict.fromkeys(args.methods), key=lambda m: m == "simulation")
    # One bar over the methods that redraws every second (the cascade of a
    # long string and a serial simulation report nothing until they end).
    bar = _progress_bar(quiet, len(methods), "avsat platoon", unit="method",
                       ticking=True)
    try:
        for method in methods:
            bar.set_description(f"avsat platoon: {method}")
            options = sim_options if method == "simulation" else {}
            options = _with_progress(platoon.amplitude_profile, quiet, options)
            if (method == "simulation" and pool is not None
                    and "progress" not in options and not quiet):
                profiles[method] = _platoon_simulation(platoon, omega, amplitude,
                                                       options, pool)
            else:
                profiles[method] = _run(method, platoon.amplitude_profile, omega,
                                        amplitude, method=method, executor=pool,
                                        model=platoon.models[0], **options)
            bar.update()
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown()
    profiles = [profiles[m] for m in dict.fromkeys(args.methods)]
    shown = [p for p in profiles if np.any(np.isfinite(p.amplitude))]
    print(f"# avsat {__version__}: {label}, {platoon.n_vehicles} vehicle(s), "
          f"{omega.size} frequencies", file=out)
    for k, model in enumerate(platoon.models, start=1):
        print(f"vehicle {k}: {model!r}", file=out)
    print("", file=out)
    if shown:
        print(profile_table(shown), file=out)
    for p in profiles:
        if p not in shown:
            print(f"{p.label}: no verdict ({_no_value_reason(p)})", file=out)
    if plot is not None and shown:
        cplt = profile_plot(shown, title=label)
        _save(cplt.figure, plot, out, dpi=120)
    elif plot is not None:
        print(f"no plot: no method has a value ({plot} not written)", file=out)
    return 0


def _platoon_simulation(platoon, omega, amplitude, options, pool):
    """The platoon's simulation on a pool, its chunks (one per worker)
    advancing a bar as they finish (serially the string is one batch over
    all frequencies: cutting it would cost more steps' overhead)."""
    bar = _progress_bar(False, omega.size, "avsat platoon: simulation", unit="freq")
    try:
        return _run("simulation", platoon.amplitude_profile, omega, amplitude,
                    method="simulation", executor=CountingExecutor(pool, bar),
                    model=platoon.models[0], **options)
    finally:
        bar.close()


# -- the parser --------------------------------------------------------------------

def build_parser():
    """The argument parser (exposed for documentation and tests)."""
    parser = _Parser(
        prog="avsat",
        description="Nonlinear oscillatory response of automated-vehicle "
                    "car-following with acceleration and speed limits.")
    parser.add_argument("--version", action="version",
                        version=f"avsat {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    df = sub.add_parser(
        "df", help="tables of the saturation DFs and the linear response",
        description="Print the describing functions of the loop's saturations "
                    "against input amplitude and the linear frequency response. "
                    "By default the seed's default model (tau=1 s, kd=1, kv=2; "
                    "a in [-5, 5] m/s^2, oscillatory speed in [-10, 10] m/s); "
                    "a scenario, --model or the loop flags choose another loop.")
    _add_loop_arguments(df, scenario_choices=sorted(_RESPONSE_SCENARIOS))
    df.add_argument("--amplitudes", type=_count, default=13,
                    help="number of amplitudes per table (default 13, at most "
                         f"{MAX_TABLE_POINTS})")
    df.add_argument("--max-ratio", type=_bounded(0.0, MAX_RATIO), default=4.0,
                    help=f"largest amplitude over the bound (default 4, at most "
                         f"{MAX_RATIO:g})")
    _add_frequency_arguments(df, 0.01, 0.5, 50, _count)
    df.set_defaults(handler=_df_command)

    from .reproduce import FIGURES

    rep = sub.add_parser(
        "reproduce", help="regenerate every figure of the seed's study",
        description="Write every figure of the seed's Sections 3 and 6 (and "
                    "avsat's extensions) as PNG under --out, with summary.json "
                    "and summary.md. Progress goes to stderr. Figures: "
                    + ", ".join(FIGURES) + ".")
    rep.add_argument("--out", default="reproduce-out",
                     help="output folder (default ./reproduce-out), created if "
                          "missing; checked before anything is computed")
    rep.add_argument("--quick", action="store_true",
                     help="coarser grids and shorter simulations")
    rep.add_argument("--only", nargs="+", metavar="NAME", choices=list(FIGURES),
                     help="make only these figures")
    rep.add_argument("--pdf", action="store_true", help="also write PDF files")
    rep.add_argument("--jobs", type=_jobs, default=None,
                     help="worker processes (default: all CPUs; 1: none)")
    rep.add_argument("--quiet", action="store_true", help="no progress on stderr")
    rep.set_defaults(handler=_reproduce_command)

    from .response import METHODS

    resp = sub.add_parser(
        "response", help="frequency response of one vehicle by several methods",
        description="F = p / p_lead of one loop at one leader amplitude, by the "
                    "methods asked, including 'simulation' and 'orbit' (exact "
                    "periodic orbits); --sweep adds simulated slow frequency "
                    "sweeps. The loop: a scenario ('control': |a| <= 5 m/s^2; "
                    "'state': speeds in [0, 20] m/s at v_e = 10 m/s; 'both', the "
                    "default; 'misjudged': the linearly string-unstable truck), "
                    "--model FILE.py:NAME, changed by the loop flags. Progress "
                    "on stderr (--quiet: none).")
    _add_loop_arguments(resp, scenario_choices=sorted(_RESPONSE_SCENARIOS))
    resp.add_argument("--amplitude", type=_amplitude, default=None,
                      help="leader amplitude R [m] (default: the scenario's; "
                           f"at most {MAX_AMPLITUDE:g})")
    resp.add_argument("--methods", nargs="+", default=["linear", "idf"],
                      choices=[*METHODS, "simulation", "orbit"],
                      help="methods to compare (default: linear idf)")
    _add_frequency_arguments(resp, 0.02, 0.5, 25, _frequency_count)
    resp.add_argument("--sweep", nargs="+", choices=["up", "down"], default=None,
                      metavar="{up,down}",
                      help="also simulate a slow sweep up and/or down in "
                           "frequency, each frequency starting from the last "
                           "one's state (shows jump-resonance hysteresis)")
    resp.add_argument("--backend", choices=["fast", "control"], default="fast",
                      help="simulation backend (default fast)")
    resp.add_argument("--max-periods", type=_max_periods, default=400,
                      help="simulation: period budget per point (default 400, "
                           f"8 to {MAX_PERIODS})")
    resp.add_argument("--jobs", type=_jobs, default=None,
                      help="worker processes (default: none)")
    resp.add_argument("--plot", metavar="FILE",
                      help="also save a Bode-style plot (format from the suffix, "
                           "default .png)")
    resp.add_argument("--quiet", action="store_true", help="no progress on stderr")
    resp.set_defaults(handler=_response_command)

    plat = sub.add_parser(
        "platoon", help="amplitude along a platoon: DF cascade and simulation",
        description="Each vehicle's oscillation amplitude in one of the platoon "
                    "scenarios, by the methods asked: 'truck' (the seed's "
                    "automated truck, |a| <= 1 m/s^2, behind a car oscillating "
                    "with 3 m/s^2), 'unstable' (ten linearly string-unstable "
                    "trucks behind a 1 m leader) or 'mixed' (cars, a truck, a "
                    "bus, heterogeneous limits and a delay); or --vehicles "
                    "copies of your own loop (--model, with --amplitude and "
                    "the frequency range). Loop flags change every vehicle. "
                    "Prints the last vehicle's amplitude against frequency, the "
                    "string-stability verdicts and the profile along the string "
                    "where the first method amplifies most.")
    plat.add_argument("scenario", nargs="?",
                      choices=sorted(scenarios.PLATOON_SCENARIOS))
    _add_loop_arguments(plat, what="the vehicles")
    plat.add_argument("--vehicles", type=_integer(1, 100), default=5,
                      help="with --model: number of vehicles (default 5)")
    plat.add_argument("--amplitude", type=_amplitude, default=None,
                      help="with --model: leader amplitude R [m]")
    plat.add_argument("--methods", nargs="+", default=["linear", "idf"],
                      choices=[*METHODS, "simulation"],
                      help="methods to compare (default: linear idf)")
    plat.add_argument("--fmin", type=_frequency, default=None,
                      help="with --model: lowest frequency [Hz] (default 0.02)")
    plat.add_argument("--fmax", type=_frequency, default=None,
                      help="with --model: highest frequency [Hz] (default 0.5)")
    plat.add_argument("--frequencies", type=_frequency_count, default=None,
                      help="number of frequencies (default: the scenario's; 25 "
                           f"with --model; at most {MAX_FREQUENCIES})")
    plat.add_argument("--quick", action="store_true",
                      help="few frequencies, coarser simulation (64 steps per "
                           "period, rtol 1e-4)")
    plat.add_argument("--max-periods", type=_max_periods, default=200,
                      help="simulation: period budget per frequency (default "
                           f"200, 8 to {MAX_PERIODS})")
    plat.add_argument("--jobs", type=_jobs, default=None,
                      help="worker processes (default: none)")
    plat.add_argument("--plot", metavar="FILE", help="also save the profile plot")
    plat.add_argument("--quiet", action="store_true", help="no progress on stderr")
    plat.set_defaults(handler=_platoon_command)

    sub.add_parser(
        "notebooks", add_help=False,
        help="execute the notebooks and store their outputs, or check them",
        description="avsat notebooks --execute|--check [--quick] [PATH ...]: "
                    "python -m avsat.notebooks under the avsat command")
    return parser


def _add_frequency_arguments(parser, fmin, fmax, count, count_type):
    low, high = FREQUENCY_RANGE_HZ
    parser.add_argument("--fmin", type=_frequency, default=fmin,
                        help=f"lowest frequency [Hz] (default {fmin:g}; "
                             f"{low:g} to {high:g})")
    parser.add_argument("--fmax", type=_frequency, default=fmax,
                        help=f"highest frequency [Hz] (default {fmax:g})")
    budget = MAX_FREQUENCIES if count_type is _frequency_count else MAX_TABLE_POINTS
    parser.add_argument("--frequencies", type=count_type, default=count,
                        help=f"number of frequencies (default {count}, at most "
                             f"{budget})")


def main(argv=None, out=None):
    """Entry point of the ``avsat`` command; returns the exit status.

    Parameters
    ----------
    argv : list of str, optional
        The arguments (default ``sys.argv[1:]``).
    out : file, optional
        Where the tables go (default stdout); progress and errors go to
        stderr.

    Returns
    -------
    int
        0 on success. Input that cannot be used exits with status 2 and one
        line on stderr (`SystemExit`, as argparse does).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["notebooks"]:
        # its options are python -m avsat.notebooks's own (argparse cannot
        # hand a subcommand's leading options on as a remainder)
        from .notebooks import main as notebooks_main

        return notebooks_main(argv[1:])
    parser = build_parser()
    args = parser.parse_args(argv)
    subparser = parser._subparsers._group_actions[0].choices[args.command]
    if args.command == "platoon":
        # A scenario sets its own frequencies (given ones are refused in
        # _platoon); a loop of your own gets these defaults.
        if args.model is not None:
            args.fmin = 0.02 if args.fmin is None else args.fmin
            args.fmax = 0.5 if args.fmax is None else args.fmax
            args.frequencies = args.frequencies or 25
    try:
        return args.handler(args, out or sys.stdout)
    except (UsageError, _Refusal) as error:
        subparser.error(str(error))


if __name__ == "__main__":
    sys.exit(main())
