"""Input checks, loop loading and library calls of the ``avsat`` command.

The rules they implement (budgets, one-line errors with exit status 2, the
loop from a scenario, ``--model`` and the loop flags) are written down in
`avsat.cli`; this module is its machinery.
"""

import argparse
import importlib.util
import inspect
import math
import os
import re
import sys
from collections import Counter
from pathlib import Path

import numpy as np

from . import scenarios
from .progress import ProgressBar

__all__ = ["FREQUENCY_RANGE_HZ", "MAX_AMPLITUDE", "MAX_FREQUENCIES", "MAX_JOBS",
           "MAX_LOOP_VALUE", "MAX_PERIODS", "MAX_RATIO", "MAX_TABLE_POINTS",
           "UsageError", "load_model"]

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


def _bounded_count(text, limit, budget_note):
    """An integer >= 2 (kept for its message) and <= `limit`."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be >= 2, got {text}")
    if value > limit:
        raise argparse.ArgumentTypeError(
            f"must be <= {limit} ({budget_note}), got {text}")
    return value


def _count(text):
    """The tables' counts, within the CLI's budget."""
    return _bounded_count(text, MAX_TABLE_POINTS, "the CLI's budget")


def _frequency_count(text):
    return _bounded_count(text, MAX_FREQUENCIES,
                          "the CLI's budget; call the library for more")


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


def _progress_bar(quiet, total, desc, unit="step", *, ticking=False):
    """`avsat.progress.ProgressBar` on stderr, or nothing with --quiet."""
    return ProgressBar(total, desc, unit, enabled=not quiet, ticking=ticking)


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
