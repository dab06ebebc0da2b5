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
its documented refusals, so catching it there does not hide bugs. Any other
exception is a bug and keeps its traceback. Set ``AVSAT_TRACEBACK=1`` to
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

import argparse
import importlib.util
import inspect
import math
import os
import re
import sys
from collections import Counter
from concurrent.futures import Future
from pathlib import Path

import numpy as np

from . import __version__, scenarios

__all__ = ["FREQUENCY_RANGE_HZ", "MAX_AMPLITUDE", "MAX_FREQUENCIES", "MAX_JOBS",
           "MAX_LOOP_VALUE", "MAX_PERIODS", "MAX_RATIO", "MAX_TABLE_POINTS",
           "build_parser", "load_model", "main"]

#: Most frequencies of ``avsat response`` and ``avsat platoon``.
MAX_FREQUENCIES = 1000
#: Most rows of a table of ``avsat df`` (amplitudes, frequencies).
MAX_TABLE_POINTS = 10_000
#: Frequencies [Hz] the CLI accepts (car following lives in 0.01-1 Hz).
FREQUENCY_RANGE_HZ = (1e-3, 100.0)
#: Largest leader amplitude R [m].
MAX_AMPLITUDE = 1e6
#: Largest ``--max-ratio`` of ``avsat df``.
MAX_RATIO = 1e6
#: Largest simulation budget ``--max-periods``.
MAX_PERIODS = 100_000
#: Most worker processes ``--jobs``.
MAX_JOBS = 64
#: Largest magnitude of a loop flag that is a gain or a time [1/s^2, 1/s, -,
#: s], and of a finite limit or speed [m/s^2, m/s, m/s^3]: beyond them the
#: loop's matrices overflow, and no vehicle is near.
MAX_LOOP_VALUE = 1e6


class UsageError(Exception):
    """Input the command cannot use: one line on stderr, exit status 2."""


class _Refusal(Exception):
    """A library refusal while computing (ValueError or NotImplementedError)."""


# -- argument parsing ----------------------------------------------------------

# Negative numbers in every spelling float() takes (-3, -1e3, -.5, -inf), so
# that ``--accel-limits -inf 2`` reads two values, not an option "-inf".
# None of avsat's options looks like a number, so nothing is shadowed.
_NEGATIVE_NUMBER = re.compile(
    r"^-(\d+\.?\d*([eE][-+]?\d+)?|\.\d+([eE][-+]?\d+)?|inf(inity)?|nan)$",
    re.IGNORECASE)


class _Parser(argparse.ArgumentParser):
    """`argparse.ArgumentParser` with one-line errors and negative numbers."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message):
        # One line (argparse would print the usage first): the command, the
        # message, and where to read more.
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _number(text):
    """A real number, infinities allowed (limits), NaN refused."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if math.isnan(value):
        raise argparse.ArgumentTypeError("must be a number, got NaN")
    return value


def _loop_value(text):
    """A loop flag's value: a number (a limit may be infinite) of at most
    `MAX_LOOP_VALUE` in magnitude when finite. Signs are the model's to check
    (its message names the parameter)."""
    value = _number(text)
    if math.isfinite(value) and abs(value) > MAX_LOOP_VALUE:
        raise argparse.ArgumentTypeError(
            f"must be at most {MAX_LOOP_VALUE:g} in magnitude (the CLI's budget), "
            f"got {text}")
    return value


def _finite(text):
    value = _number(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def _bounded(low, high, *, unit=""):
    """An argparse type: a finite number in (low, high]."""
    def check(text):
        value = _finite(text)
        if not value > low:
            raise argparse.ArgumentTypeError(f"must be > {low:g}, got {text}")
        if not value <= high:
            raise argparse.ArgumentTypeError(
                f"must be <= {high:g}{unit} (the CLI's budget), got {text}")
        return value
    return check


_positive_float = _bounded(0.0, math.inf)


def _integer(low, high):
    """An argparse type: an integer in [low, high]."""
    def check(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be an integer, got {text!r}") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"must be an integer >= {low} and <= {high}, got {text}")
        return value
    return check


def _count(text):
    # The tables' counts: >= 2 (kept for its message), within the budget.
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2, got {text}")
    if value > MAX_TABLE_POINTS:
        raise argparse.ArgumentTypeError(
            f"must be <= {MAX_TABLE_POINTS} (the CLI's budget), got {text}")
    return value


def _frequency_count(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2, got {text}")
    if value > MAX_FREQUENCIES:
        raise argparse.ArgumentTypeError(
            f"must be <= {MAX_FREQUENCIES} (the CLI's budget; call the library "
            f"for more), got {text}")
    return value


def _frequency(text):
    value = _positive_float(text) if _finite(text) <= 0 else _finite(text)
    low, high = FREQUENCY_RANGE_HZ
    if not low <= value <= high:
        raise argparse.ArgumentTypeError(
            f"must be in [{low:g}, {high:g}] Hz (the CLI's range), got {text}")
    return value



_amplitude = _bounded(0.0, MAX_AMPLITUDE, unit=" m")
_max_periods = _integer(8, MAX_PERIODS)
_jobs = _integer(1, MAX_JOBS)


# -- the loop ------------------------------------------------------------------

#: Single-vehicle scenarios: model factory, default R [m], description.
_RESPONSE_SCENARIOS = {
    "control": (lambda: scenarios.default_model(accel=True), 20.0),
    "state": (lambda: scenarios.default_model(velocity=True), 40.0),
    "both": (lambda: scenarios.default_model(accel=True, velocity=True), 20.0),
    "misjudged": (scenarios.misjudged_model, scenarios.misjudged_amplitude()),
}

#: Loop flags: (flag, dest, CarFollowingModel keyword, nargs, help).
_LOOP_FLAGS = (
    ("--kd", "kd", "kd", None, "spacing gain kd [1/s^2]"),
    ("--kv", "kv", "kv", None, "speed-difference gain kv [1/s]"),
    ("--time-gap", "time_gap", "time_gap", None, "time gap tau [s]"),
    ("--accel-limits", "accel_limits", "accel_limits", 2,
     "acceleration limits LO HI [m/s^2] (inf for none)"),
    ("--velocity-limits", "velocity_limits", "velocity_limits", 2,
     "limits LO HI of the oscillatory speed v~ [m/s]"),
    ("--speed-limits", "speed_limits", None, 2,
     "absolute speed limits VMIN VMAX [m/s], with --equilibrium-speed"),
    ("--equilibrium-speed", "equilibrium_speed", None, None,
     "equilibrium speed v_e [m/s], with --speed-limits"),
    ("--delay", "delay", "actuation_delay", None, "actuation delay [s]"),
    ("--actuator-lag", "actuator_lag", "actuator_lag", None,
     "first-order actuator lag tau_a [s]"),
    ("--feedforward", "feedforward", "feedforward_gain", None,
     "feed-forward gain on the leader's acceleration [-]"),
    ("--jerk-limits", "jerk_limits", "jerk_limits", 2,
     "jerk limits LO HI [m/s^3] (need --actuator-lag > 0)"),
)


def _add_loop_arguments(parser, *, scenario_choices=None, what="the loop"):
    if scenario_choices is not None:
        parser.add_argument("scenario", nargs="?", choices=scenario_choices,
                            help="named scenario (default: both)")
    group = parser.add_argument_group(
        "loop", f"{what}: --model or a scenario, changed by the loop flags "
                "(see 'The loop' in the module help, python -m pydoc avsat.cli)")
    group.add_argument("--model", metavar="FILE.py:NAME",
                       help="your own loop: NAME (a SaturatedLoop or "
                            "CarFollowingModel, or a function returning one) "
                            "in FILE.py")
    for flag, dest, _, nargs, text in _LOOP_FLAGS:
        metavar = ("LO", "HI") if nargs == 2 else None
        if flag == "--speed-limits":
            metavar = ("VMIN", "VMAX")
        group.add_argument(flag, dest=dest, type=_loop_value, nargs=nargs,
                           metavar=metavar, default=None, help=text)


def _flag_changes(args):
    """The CarFollowingModel keywords that the loop flags set."""
    changes = {keyword: (tuple(value) if isinstance(value, list) else value)
               for flag, dest, keyword, _, _ in _LOOP_FLAGS
               if keyword and (value := getattr(args, dest)) is not None}
    speed, v_e = args.speed_limits, args.equilibrium_speed
    if (speed is None) != (v_e is None):
        raise UsageError("--speed-limits and --equilibrium-speed go together")
    if speed is not None:
        if "velocity_limits" in changes:
            raise UsageError("give --velocity-limits or --speed-limits with "
                             "--equilibrium-speed, not both")
        from .model import CarFollowingModel

        try:
            probe = CarFollowingModel.from_speed_limits(
                1.0, 1.0, 1.0, speed_limits=tuple(speed), equilibrium_speed=v_e)
        except (TypeError, ValueError) as error:
            raise UsageError(f"--speed-limits/--equilibrium-speed: {error}") from None
        sat = probe.velocity_saturation
        changes["velocity_limits"] = (sat.lower, sat.upper)
    return changes


def _flag_names(args):
    return [flag for flag, dest, *_ in _LOOP_FLAGS if getattr(args, dest) is not None]


def load_model(spec):
    """The loop named by ``FILE.py:NAME`` (the ``--model`` option).

    Parameters
    ----------
    spec : str
        A path to a Python file, a colon, and the name of an object in it:
        a `SaturatedLoop` (a `CarFollowingModel` is one), or a function of
        no arguments that returns one.

    Returns
    -------
    SaturatedLoop

    Raises
    ------
    UsageError
        In one line: the spec is malformed, the file is missing or does not
        run (with the error and its line), the name is missing, or the object
        is not a loop.
    """
    from .loop import SaturatedLoop

    path, sep, name = spec.rpartition(":")
    if not sep or not path or not name:
        raise UsageError(f"--model must be FILE.py:NAME, got {spec!r}")
    file = Path(path)
    if not file.is_file():
        raise UsageError(f"--model: no such file {path!r}")
    module_name = "avsat_user_model_" + re.sub(r"\W", "_", file.stem)
    module_spec = importlib.util.spec_from_file_location(module_name, file)
    if module_spec is None or module_spec.loader is None:
        raise UsageError(f"--model: cannot load {path!r} as Python")
    module = importlib.util.module_from_spec(module_spec)
    # Registered so that the loop pickles for worker processes.
    sys.modules[module_name] = module
    try:
        module_spec.loader.exec_module(module)
    except Exception as error:  # the user's file: report it, in one line
        raise UsageError(f"--model: running {path} raised "
                         f"{_describe_error(error, file)}") from None
    if not hasattr(module, name):
        raise UsageError(f"--model: {path} defines no {name!r}")
    value = getattr(module, name)
    if callable(value) and not isinstance(value, SaturatedLoop):
        try:
            value = value()
        except Exception as error:  # the user's function: one line
            raise UsageError(f"--model: {name}() raised "
                             f"{_describe_error(error, file)}") from None
    if not isinstance(value, SaturatedLoop):
        raise UsageError(f"--model: {name} in {path} is a {type(value).__name__}, "
                         "not a SaturatedLoop (or a function returning one)")
    return value


def _describe_error(error, file):
    """``Type: message (file:line)``, the line the innermost frame in `file`."""
    import traceback

    where = ""
    for frame in traceback.extract_tb(error.__traceback__):
        if Path(frame.filename).resolve() == file.resolve():
            where = f" ({file}:{frame.lineno})"
    if isinstance(error, SyntaxError) and error.lineno:
        where = f" ({file}:{error.lineno})"
    message = str(error).splitlines()[0] if str(error) else ""
    return f"{type(error).__name__}: {message}{where}"


def _loop(args, default_scenario="both"):
    """(model, label, default amplitude or None) from scenario/--model/flags."""
    from .model import CarFollowingModel

    scenario = getattr(args, "scenario", None)
    if args.model is not None:
        if scenario is not None:
            raise UsageError(f"give a scenario or --model, not both "
                             f"(got {scenario!r} and --model {args.model})")
        model, label, amplitude = load_model(args.model), f"--model {args.model}", None
    else:
        scenario = scenario or default_scenario
        factory, amplitude = _RESPONSE_SCENARIOS[scenario]
        model, label = factory(), f"{scenario!r} scenario"
    changes = _flag_changes(args)
    if changes:
        if not isinstance(model, CarFollowingModel):
            raise UsageError(
                f"{', '.join(_flag_names(args))}: loop flags change a "
                f"CarFollowingModel's parameters; {args.model} is a "
                f"{type(model).__name__}: change it in its file")
        try:
            model = model.replace(**changes)
        except (TypeError, ValueError) as error:
            raise UsageError(f"loop flags: {error}") from None
        label += " with " + ", ".join(_flag_names(args))
    return model, label, amplitude


# -- output paths ----------------------------------------------------------------

def _plot_path(text):
    """Check a ``--plot`` path before computing; return the file to write.

    A path without a suffix gets ``.png`` (as matplotlib would add) and the
    message names the file written. The folder must exist: a typo in it is
    refused rather than created.
    """
    from matplotlib.backend_bases import FigureCanvasBase

    path = Path(text)
    if path.is_dir():
        raise UsageError(f"--plot: {text!r} is a folder; give a file name, e.g. "
                         f"{str(path / 'plot.png')!r}")
    formats = FigureCanvasBase.get_supported_filetypes()
    if not path.suffix:
        path = path.with_name(path.name + ".png")
    elif path.suffix[1:].lower() not in formats:
        raise UsageError(f"--plot: unknown format {path.suffix!r}; use one of "
                         + ", ".join("." + f for f in sorted(formats)))
    folder = path.parent
    if not folder.is_dir():
        raise UsageError(f"--plot: folder {str(folder)!r} does not exist")
    _check_writable(path, "--plot")
    return path


def _check_writable(path, option):
    """Refuse a file that cannot be written, without leaving one behind."""
    if path.exists():
        if not path.is_file() or not os.access(path, os.W_OK):
            raise UsageError(f"{option}: cannot write {str(path)!r}")
        return
    try:
        with open(path, "xb"):
            pass
    except OSError as error:
        raise UsageError(f"{option}: cannot write {str(path)!r}: "
                         f"{error.strerror or error}") from None
    path.unlink()


def _save(figure, path, out, **options):
    try:
        figure.savefig(path, **options)
    except OSError as error:
        raise UsageError(f"could not write {str(path)!r}: "
                         f"{error.strerror or error}") from None
    print(f"wrote {path}", file=out)


# -- running the library -------------------------------------------------------

def _accepts(function, keyword):
    try:
        return keyword in inspect.signature(function).parameters
    except (TypeError, ValueError):
        return False


def _with_progress(function, quiet, options):
    """`options` plus ``progress=not quiet`` where `function` takes it."""
    if _accepts(function, "progress"):
        return {**options, "progress": not quiet}
    return options


def _run(label, function, *args, model=None, **kwargs):
    """Call the library; its refusals (ValueError, NotImplementedError) -> _Refusal.

    AttributeError counts as a refusal only for a general `SaturatedLoop`:
    methods not yet written for any loop read the seed model's attributes.
    """
    from .model import CarFollowingModel

    refusals = (ValueError, NotImplementedError)
    if model is not None and not isinstance(model, CarFollowingModel):
        refusals += (AttributeError,)
    try:
        return function(*args, **kwargs)
    except refusals as error:
        if os.environ.get("AVSAT_TRACEBACK"):
            raise
        if isinstance(error, AttributeError):
            message = f"not available for this loop yet ({error})"
        else:
            message = str(error).splitlines()[0] if str(error) else type(error).__name__
        raise _Refusal(f"{label}: {message}") from None


class _ProgressBar:
    """A tqdm bar on stderr, or nothing with --quiet."""

    def __init__(self, quiet, total, desc, unit="step"):
        self._bar = None
        if not quiet:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=desc, unit=unit, file=sys.stderr,
                             leave=True, dynamic_ncols=True)

    def update(self, count=1):
        if self._bar is not None:
            self._bar.update(count)

    def set_description(self, text):
        if self._bar is not None:
            self._bar.set_description(text)

    def close(self):
        if self._bar is not None:
            self._bar.close()


class _CountingExecutor:
    """An executor (a pool, or inline) whose finished chunks advance a bar.

    The library's grid functions fan out through ``executor.submit``;
    without a pool each chunk runs at once, in this process, so the result
    is the serial one (`avsat.parallel.map_chunks` gives identical results
    with any executor).
    """

    def __init__(self, pool, bar, workers=1):
        self._pool, self._bar = pool, bar
        self._max_workers = getattr(pool, "_max_workers", None) or workers

    def submit(self, function, *args, **kwargs):
        if self._pool is not None:
            future = self._pool.submit(function, *args, **kwargs)
        else:
            future = Future()
            try:
                future.set_result(function(*args, **kwargs))
            except BaseException as error:
                future.set_exception(error)
        size = len(args[0]) if args and hasattr(args[0], "__len__") else 1
        future.add_done_callback(lambda _future: self._bar.update(size))
        return future


def _pool(jobs):
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(jobs) if jobs and jobs > 1 else None


def _frequencies(args):
    if args.fmin >= args.fmax:
        raise UsageError("--fmin must be below --fmax")
    return np.linspace(args.fmin, args.fmax, args.frequencies)


def _no_value_reason(response):
    """Why a response has no finite value, in a few words."""
    kind = getattr(response, "kind", None)
    if kind is not None:
        counts = Counter(np.asarray(kind).ravel().tolist())
        return ", ".join(f"{k}" if n == np.asarray(kind).size else f"{k} at {n}"
                         for k, n in counts.items())
    for flag, words in (("no_stable", "no stable candidate"),
                        ("unbounded", "no bounded candidate")):
        values = getattr(response, flag, None)
        if values is not None and np.any(values):
            return words
    return "no finite value"


def _verdict_line(name, response):
    if not np.any(np.isfinite(response.complex)):
        return f"{name}: no verdict ({_no_value_reason(response)})"
    return f"{name}: {response.string_stability()!r}"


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
    bar = _ProgressBar(quiet or len(steps) < 2, len(steps), "avsat response")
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
    bar = _ProgressBar(quiet, omega.size, "avsat response: orbit", unit="freq")
    try:
        executor = _CountingExecutor(pool, bar)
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
    try:
        for method in methods:
            options = sim_options if method == "simulation" else {}
            options = _with_progress(platoon.amplitude_profile, quiet, options)
            if method == "simulation" and "progress" not in options and not quiet:
                profiles[method] = _platoon_simulation(platoon, omega, amplitude,
                                                       options, pool)
            else:
                profiles[method] = _run(method, platoon.amplitude_profile, omega,
                                        amplitude, method=method, executor=pool,
                                        model=platoon.models[0], **options)
    finally:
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
    """The platoon's simulation with a bar over its frequency chunks."""
    bar = _ProgressBar(False, omega.size, "avsat platoon: simulation", unit="freq")
    try:
        # With a pool the library's chunks (one per worker) report as they
        # finish; serially about eight chunks keep the batches large (a
        # chunk's result does not depend on its batch: same values).
        executor = _CountingExecutor(pool, bar)
        chunk_size = None if pool is not None else max(1, -(-omega.size // 8))
        return _run("simulation", platoon.amplitude_profile, omega, amplitude,
                    method="simulation", executor=executor, chunk_size=chunk_size,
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
                    help="number of amplitudes per table (default 13)")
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
    plat.add_argument("scenario", nargs="?", choices=sorted(scenarios.PLATOON_SCENARIOS))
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
    return parser


def _add_frequency_arguments(parser, fmin, fmax, count, count_type):
    low, high = FREQUENCY_RANGE_HZ
    parser.add_argument("--fmin", type=_frequency, default=fmin,
                        help=f"lowest frequency [Hz] (default {fmin:g}; "
                             f"{low:g} to {high:g})")
    parser.add_argument("--fmax", type=_frequency, default=fmax,
                        help=f"highest frequency [Hz] (default {fmax:g})")
    parser.add_argument("--frequencies", type=count_type, default=count,
                        help=f"number of frequencies (default {count})")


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
