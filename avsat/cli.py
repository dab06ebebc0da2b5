"""The ``avsat`` command."""

import argparse
import sys

import numpy as np

from . import __version__, scenarios

__all__ = ["main"]


def _df_command(args, out):
    model = scenarios.default_model(accel=True, velocity=True)
    sats = (("accel", model.accel_saturation, "m/s^2"),
            ("velocity", model.velocity_saturation, "m/s"))
    print(f"# avsat {__version__}: seed default model {model!r}", file=out)
    print("\n## Describing functions N(B) against input amplitude B", file=out)
    for label, sat, unit in sats:
        amplitudes = np.linspace(0, args.max_ratio * sat.linear_amplitude,
                                 args.amplitudes)
        print(f"\n{label} saturation, limits [{sat.lower:g}, {sat.upper:g}] {unit}",
              file=out)
        print(f"{'B [' + unit + ']':>14} {'B/bound':>8} {'N(B)':>9} "
              f"{'dN/dB':>10} {'regime':>7}", file=out)
        for amp, gain, slope, regime in zip(
                amplitudes, sat.describing_function(amplitudes),
                sat.describing_function_derivative(amplitudes),
                sat.regime(amplitudes), strict=True):
            print(f"{amp:14.3f} {amp / sat.linear_amplitude:8.3f} {gain:9.5f} "
                  f"{slope:10.5f} {regime:>7}", file=out)
    freq = np.linspace(args.fmin, args.fmax, args.frequencies)
    response = model.linear_frequency_response(2 * np.pi * freq)
    print("\n## Linear frequency response T(jw) = p / p_lead (no limits)", file=out)
    print(f"{'f [Hz]':>8} {'w [rad/s]':>10} {'|T|':>9} {'angle T [deg]':>14}",
          file=out)
    phase = np.degrees(np.unwrap(np.angle(response)))
    for f, value, ph in zip(freq, response, phase, strict=True):
        print(f"{f:8.3f} {2 * np.pi * f:10.4f} {abs(value):9.5f} {ph:14.3f}",
              file=out)
    return 0


def _reproduce_command(args, out):
    from .reproduce import reproduce

    summary = reproduce(args.out, quick=args.quick, only=args.only, pdf=args.pdf,
                        jobs=args.jobs, progress=True)
    print(f"wrote {len(summary['figures'])} figure(s), summary.json and summary.md "
          f"to {args.out} in {summary['seconds']:.1f} s", file=out)
    return 0


def _platoon_command(args, out):
    from concurrent.futures import ProcessPoolExecutor

    from .platoon_response import profile_plot, profile_table

    quick = {"truck": 6, "unstable": 5, "mixed": 6}
    num = args.frequencies or (quick[args.scenario] if args.quick else None)
    platoon, omega, amplitude = scenarios.platoon_scenario(args.scenario, num=num)
    print(f"# avsat {__version__}: platoon scenario {args.scenario!r}, "
          f"{platoon.n_vehicles} vehicle(s), {omega.size} frequencies", file=out)
    for k, model in enumerate(platoon.models, start=1):
        print(f"vehicle {k}: {model!r}", file=out)
    sim_options = {"max_periods": args.max_periods}
    if args.quick:
        sim_options.update(steps_per_period=64, rtol=1e-4)
    pool = ProcessPoolExecutor(args.jobs) if args.jobs and args.jobs > 1 else None
    try:
        profiles = [platoon.amplitude_profile(
            omega, amplitude, method=method, executor=pool,
            **(sim_options if method == "simulation" else {}))
            for method in args.methods]
    finally:
        if pool is not None:
            pool.shutdown()
    print("", file=out)
    print(profile_table(profiles), file=out)
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        cplt = profile_plot(profiles, title=f"platoon scenario {args.scenario!r}")
        cplt.figure.savefig(args.plot, dpi=120)
        print(f"\nwrote {args.plot}", file=out)
    return 0


#: Single-vehicle scenarios of `avsat response`: model factory, default R [m].
_RESPONSE_SCENARIOS = {
    "control": (lambda: scenarios.default_model(accel=True), 20.0),
    "state": (lambda: scenarios.default_model(velocity=True), 40.0),
    "both": (lambda: scenarios.default_model(accel=True, velocity=True), 20.0),
    "misjudged": (scenarios.misjudged_model, scenarios.misjudged_amplitude()),
}


def _response_command(args, out):
    from concurrent.futures import ProcessPoolExecutor

    from .orbits import periodic_orbit_response
    from .response import frequency_response
    from .simulate import frequency_sweep, simulated_frequency_response

    factory, default_amplitude = _RESPONSE_SCENARIOS[args.scenario]
    model = factory()
    amplitude = default_amplitude if args.amplitude is None else args.amplitude
    freq = np.linspace(args.fmin, args.fmax, args.frequencies)
    omega = 2 * np.pi * freq
    print(f"# avsat {__version__}: {args.scenario!r} scenario, {model!r}, "
          f"R = {amplitude:g} m", file=out)
    pool = ProcessPoolExecutor(args.jobs) if args.jobs and args.jobs > 1 else None
    results = {}
    try:
        for method in args.methods:
            if method == "simulation":
                results[method] = simulated_frequency_response(
                    model, omega, amplitude, backend=args.backend,
                    max_periods=args.max_periods, executor=pool, progress=True)
            elif method == "orbit":
                results[method] = periodic_orbit_response(model, omega, amplitude,
                                                          executor=pool)
            else:
                results[method] = frequency_response(model, omega, amplitude,
                                                     method=method, executor=pool)
        for direction in args.sweep or ():
            # one sweep is sequential in frequency: nothing to fan out
            results[f"sweep {direction}"] = frequency_sweep(
                model, omega, amplitude, direction, backend=args.backend,
                max_periods=args.max_periods, progress=True)
    finally:
        if pool is not None:
            pool.shutdown()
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
        print(f"{name}: {resp.string_stability()!r}", file=out)
    if args.plot:
        cplt = next(iter(results.values())).plot(*list(results.values())[1:])
        cplt.figure.savefig(args.plot, dpi=130, bbox_inches="tight")
        print(f"wrote {args.plot}", file=out)
    return 0


def _positive_float(text):
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def _count(text):
    value = int(text)
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2, got {text}")
    return value


def build_parser():
    """The argument parser (exposed for documentation and tests)."""
    parser = argparse.ArgumentParser(
        prog="avsat",
        description="Nonlinear oscillatory response of automated-vehicle "
                    "car-following with acceleration and speed limits.")
    parser.add_argument("--version", action="version",
                        version=f"avsat {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    df = sub.add_parser(
        "df", help="tables of the saturation DFs and the linear response",
        description="Print, for the seed's default model (tau=1 s, kd=1, kv=2; "
                    "a in [-5, 5] m/s^2, oscillatory speed in [-10, 10] m/s), the "
                    "describing functions of both saturations against input "
                    "amplitude and the linear frequency response.")
    df.add_argument("--amplitudes", type=_count, default=13,
                    help="number of amplitudes per table (default 13)")
    df.add_argument("--max-ratio", type=_positive_float, default=4.0,
                    help="largest amplitude over the bound (default 4)")
    df.add_argument("--fmin", type=_positive_float, default=0.01,
                    help="lowest frequency [Hz] (default 0.01)")
    df.add_argument("--fmax", type=_positive_float, default=0.5,
                    help="highest frequency [Hz] (default 0.5)")
    df.add_argument("--frequencies", type=_count, default=50,
                    help="number of frequencies (default 50)")
    df.set_defaults(handler=_df_command)

    from .reproduce import FIGURES

    rep = sub.add_parser(
        "reproduce", help="regenerate every figure of the seed's study",
        description="Write every figure of the seed's Sections 3 and 6 (and "
                    "avsat's extensions) as PNG under --out, with summary.json "
                    "and summary.md. Progress goes to stderr. Figures: "
                    + ", ".join(FIGURES) + ".")
    rep.add_argument("--out", default="reproduce-out",
                     help="output folder (default ./reproduce-out)")
    rep.add_argument("--quick", action="store_true",
                     help="coarser grids and shorter simulations")
    rep.add_argument("--only", nargs="+", metavar="NAME", choices=list(FIGURES),
                     help="make only these figures")
    rep.add_argument("--pdf", action="store_true", help="also write PDF files")
    rep.add_argument("--jobs", type=int, default=None,
                     help="worker processes (default: all CPUs; 1: none)")
    rep.set_defaults(handler=_reproduce_command)

    from .response import METHODS

    resp = sub.add_parser(
        "response", help="frequency response of one vehicle by several methods",
        description="F = p / p_lead of one of the seed's single-vehicle "
                    "scenarios ('control': |a| <= 5 m/s^2; 'state': speeds in "
                    "[0, 20] m/s at v_e = 10 m/s; 'both'; 'misjudged': the "
                    "linearly string-unstable truck) at one leader amplitude, by "
                    "the methods asked, including 'simulation' (progress on "
                    "stderr) and 'orbit' (exact periodic orbits); --sweep adds "
                    "simulated slow frequency sweeps.")
    resp.add_argument("scenario", choices=sorted(_RESPONSE_SCENARIOS))
    resp.add_argument("--amplitude", type=_positive_float, default=None,
                      help="leader amplitude R [m] (default: the scenario's)")
    resp.add_argument("--methods", nargs="+", default=["linear", "idf"],
                      choices=[*METHODS, "simulation", "orbit"],
                      help="methods to compare (default: linear idf)")
    resp.add_argument("--fmin", type=_positive_float, default=0.02,
                      help="lowest frequency [Hz] (default 0.02)")
    resp.add_argument("--fmax", type=_positive_float, default=0.5,
                      help="highest frequency [Hz] (default 0.5)")
    resp.add_argument("--frequencies", type=_count, default=25,
                      help="number of frequencies (default 25)")
    resp.add_argument("--sweep", nargs="+", choices=["up", "down"], default=None,
                      metavar="{up,down}",
                      help="also simulate a slow sweep up and/or down in "
                           "frequency, each frequency starting from the last "
                           "one's state (shows jump-resonance hysteresis)")
    resp.add_argument("--backend", choices=["fast", "control"], default="fast",
                      help="simulation backend (default fast)")
    resp.add_argument("--max-periods", type=int, default=400,
                      help="simulation: period budget per point (default 400)")
    resp.add_argument("--jobs", type=int, default=None,
                      help="worker processes (default: none)")
    resp.add_argument("--plot", metavar="FILE", help="also save a Bode-style plot")
    resp.set_defaults(handler=_response_command)

    plat = sub.add_parser(
        "platoon", help="amplitude along a platoon: DF cascade and simulation",
        description="Each vehicle's oscillation amplitude in one of the platoon "
                    "scenarios, by the methods asked: 'truck' (the seed's "
                    "automated truck, |a| <= 1 m/s^2, behind a car oscillating "
                    "with 3 m/s^2), 'unstable' (ten linearly string-unstable "
                    "trucks behind a 1 m leader) or 'mixed' (cars, a truck, a "
                    "bus, heterogeneous limits and a delay). Prints the last "
                    "vehicle's amplitude against frequency, the string-stability "
                    "verdicts and the profile along the string where the first "
                    "method amplifies most.")
    plat.add_argument("scenario", choices=sorted(scenarios.PLATOON_SCENARIOS))
    plat.add_argument("--methods", nargs="+", default=["linear", "idf"],
                      choices=[*METHODS, "simulation"],
                      help="methods to compare (default: linear idf)")
    plat.add_argument("--frequencies", type=_count, default=None,
                      help="number of frequencies (default: the scenario's)")
    plat.add_argument("--quick", action="store_true",
                      help="few frequencies, coarser simulation (64 steps per "
                           "period, rtol 1e-4)")
    plat.add_argument("--max-periods", type=int, default=200,
                      help="simulation: period budget per frequency (default 200)")
    plat.add_argument("--jobs", type=int, default=None,
                      help="worker processes (default: none)")
    plat.add_argument("--plot", metavar="FILE", help="also save the profile plot")
    plat.set_defaults(handler=_platoon_command)
    return parser


def main(argv=None, out=None):
    """Entry point of the ``avsat`` command; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "fmin", 0) >= getattr(args, "fmax", 1):
        parser.error("--fmin must be below --fmax")
    return args.handler(args, out or sys.stdout)


if __name__ == "__main__":
    sys.exit(main())
